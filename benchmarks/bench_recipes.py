"""PPO recipes compared over training seeds (issue 10): curves on the dev seeds, scores on the test seeds.

Run: ``python benchmarks/bench_recipes.py [--scenario random] [--recipes baseline,mappo,...] [--seeds 0,100,200]
[--timesteps N] [--parallel K] [--root runs/recipes] [--quick] [--out DIR]``.

A recipe is a name, or ``NAME@STEPS`` for a budget other than ``--timesteps`` (to see whether more steps
help). Each (recipe, training seed) is one ``train.py`` run in ``ROOT/<scenario>/<recipe>/seed<S>``; finished runs are
kept, so an interrupted comparison resumes where it stopped. ``baseline`` is the shipped recipe
(``hyperparams/ppo.yml``), the others are its ``recipes`` entries. Every run's dev-selected best model
(``best_model.zip``) then plays the suite's test seeds of the task, and its oracle-normalised score
s = (J̄_greedy − J̄) / (J̄_greedy − J̄_oracle) comes from the shipped references. Per recipe: the mean and IQM
of s over runs with 95 % bootstrap intervals over runs, and the probability that a run of the recipe beats
a baseline run. The figure (``docs/img/ppo_recipes.png``) has the dev-seed curves (mean over seeds, band
min–max) with greedy and greedy-avoid on the same dev seeds, and each run's test score against the greedy
(0), greedy-avoid and oracle (1) references of the same test seeds. ``--quick`` (CI): 2 tiny runs of two
recipes on ``small`` in a temporary root.
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(HERE))

from report import provenance, publish  # noqa: E402

from baselines.files import atomic_path  # noqa: E402
from baselines.leaderboard.references import load_references, ranking  # noqa: E402
from baselines.leaderboard.stats import interval_estimates, normalised, poi_interval  # noqa: E402
from baselines.leaderboard.suite import Suite, load_suite  # noqa: E402
from baselines.training.rundir import load_hyperparams  # noqa: E402

BASELINE = "baseline"
REPS, BOOT_SEED = 20_000, 0
FIGURE = ROOT / "docs" / "img" / "ppo_recipes.png"
# The references are black lines told apart by their dashes, so no colour is shared with a recipe.
REFERENCE_STYLES = (("greedy", "--"), ("greedy-avoid", ":"), ("oracle", "-."))


def recipes_available() -> list[str]:
    """``baseline`` and every recipe of the shipped hyperparameter file."""
    from baselines.training.rundir import recipe_names

    return [BASELINE, *recipe_names()]


def parse_recipe(spec: str, timesteps: int) -> tuple[str, int]:
    """(recipe name, agent-steps) of ``NAME`` (``timesteps`` steps) or ``NAME@STEPS``."""
    name, _, steps = spec.partition("@")
    return name, int(steps) if steps else timesteps


def run_dir(root: Path, scenario: str, recipe: str, seed: int) -> Path:
    """Where one training run lives."""
    return root / scenario / recipe / f"seed{seed}"


def _finished(run: Path) -> bool:
    ev = run / "evaluations.json"
    return ev.is_file() and "train_seconds" in json.loads(ev.read_text())


def train_one(run: Path, scenario: str, recipe: str, seed: int, timesteps: int, eval_freq: int,
              n_envs: int | None, episodes: int, hyperparams: str | None = None) -> float:
    """Train one run in a child ``train.py`` (log in ``run.log`` beside it); its training seconds.

    ``hyperparams``: another hyperparameter file than the shipped one (``train.py --hyperparams``).
    """
    if _finished(run):
        return json.loads((run / "evaluations.json").read_text())["train_seconds"]
    cmd = [sys.executable, str(ROOT / "train.py"), "--scenario", scenario, "--seed", str(seed), "--out", str(run),
           "--overwrite", "--total-timesteps", str(timesteps), "--eval-freq", str(eval_freq),
           "--checkpoint-freq", str(10 * timesteps), "--references", "", "--no-progress-bar",
           "--eval-episodes", str(episodes)]
    if recipe != BASELINE:
        cmd += ["--recipe", recipe]
    if n_envs is not None:
        cmd += ["--n-envs", str(n_envs)]
    if hyperparams is not None:
        cmd += ["--hyperparams", hyperparams]
    run.parent.mkdir(parents=True, exist_ok=True)
    log = run.parent / f"{run.name}.log"
    with log.open("w") as fh:
        res = subprocess.run(cmd, stdout=fh, stderr=subprocess.STDOUT, cwd=ROOT)
    if res.returncode != 0:
        raise RuntimeError(f"train.py failed for {recipe} seed {seed} (exit {res.returncode}); see {log}:\n"
                           + "\n".join(log.read_text().splitlines()[-15:]))
    return json.loads((run / "evaluations.json").read_text())["train_seconds"]


def test_scores(run: Path, task: str, seeds: int | None, suite_name: str | None = None) -> np.ndarray:
    """Hard J of a run's dev-selected best model on the task's test seeds (the first ``seeds`` of them).

    ``suite_name``: the suite whose task and seeds are played (default ``DEFAULT_SUITE``).
    """
    from baselines.policies.ppo import batched_hard_j, load_run

    suite = load_suite(*([suite_name] if suite_name else []))
    t = suite.task(task)
    actor, _, _ = load_run(run, "best")
    return batched_hard_j(actor, t.config, t.test.first, seeds or t.test.count)


def dev_references(cfg, names: list[str], episodes: int) -> dict[str, Any]:
    """Mean hard J of reference policies on the dev seeds the training curves use.

    The heuristics are played here. The oracle (about a minute an episode) is taken from the shipped model's
    ``evaluations.json`` (``train.finish_run``'s references) when that file scored the same dev seeds and its
    greedy J matches the one played here, i.e. the same episodes; its entry says so.
    """
    from baselines.policies.ppo import shipped_model_dir
    from baselines.training.rundir import EVAL_SEED, reference_scores

    out: dict[str, Any] = {n: r["J_mean"] for n, r in reference_scores(cfg, names, episodes).items() if "J_mean" in r}
    shipped = shipped_model_dir(cfg.name) / "evaluations.json"
    if shipped.is_file():
        ev = json.loads(shipped.read_text())
        refs = ev.get("references", {})
        same = (ev.get("eval_seed") == EVAL_SEED and len(refs.get("oracle", {}).get("J", [])) == episodes
                and abs(refs.get("greedy", {}).get("J_mean", np.nan) - out.get("greedy", np.nan)) < 1e-9)
        if same:
            out["oracle"] = refs["oracle"]["J_mean"]
            out["oracle_source"] = str(shipped.relative_to(ROOT))
    return out


def task_references(suite: Suite, scenario: str, test_seeds: int | None) -> dict[str, Any]:
    """A task's header: ranked or not, the test seeds scored and the references' mean hard J on them.

    ``test_seeds``: the first this many of the task's test seeds (default all).
    """
    refs = load_references(suite)
    _, ranked, _ = ranking(suite, refs)
    n = test_seeds or suite.task(scenario).test.count
    ref_j = {p: float(np.mean([r["J_hard"] for r in refs["policies"][p][scenario]][:n])) for p in suite.references}
    return {"task": scenario, "ranked": scenario in ranked, "test_seeds": n, "references_test": ref_j}


def run_record(seed: int, run: Path, j: np.ndarray, references: dict[str, float]) -> dict[str, Any]:
    """One run's row: its training (``run``'s evaluations.json) and its score s on the test seeds' hard J ``j``."""
    ev = json.loads((run / "evaluations.json").read_text())
    return {"seed": seed, "train_seconds": ev["train_seconds"], "timesteps": ev["total_timesteps"],
            "test_J_mean": float(np.mean(j)),
            "score": float(normalised(np.mean(j), references["greedy"], references["oracle"])),
            "curve": [[h["timesteps"], h["J_mean"]] for h in ev["history"]]}


def over_runs(runs: list[dict[str, Any]]) -> dict[str, Any]:
    """A recipe's record: its runs (``run_record``), mean and IQM of their s with 95 % bootstrap intervals."""
    point, ci = interval_estimates([np.array([r["score"] for r in runs])], REPS, BOOT_SEED)
    return {"runs": runs, "mean": float(point[1]), "mean_ci": ci[:, 1].tolist(), "IQM": float(point[0]),
            "IQM_ci": ci[:, 0].tolist()}


def compare(root: Path, scenario: str, recipes: list[str], seeds: list[int], test_seeds: int | None,
            suite_name: str | None = None) -> dict[str, Any]:
    """Score every finished run and aggregate per recipe (see the module docstring), on ``suite_name``'s task."""
    suite = load_suite(*([suite_name] if suite_name else []))
    out: dict[str, Any] = {**task_references(suite, scenario, test_seeds), "recipes": {}, "order": []}
    scores: dict[str, np.ndarray] = {}
    for recipe in recipes:
        runs = []
        for s in seeds:
            run = run_dir(root, scenario, recipe, s)
            if _finished(run):
                j = test_scores(run, scenario, out["test_seeds"], suite.name)
                runs.append(run_record(s, run, j, out["references_test"]))
        if not runs:
            continue
        out["recipes"][recipe] = over_runs(runs)
        scores[recipe] = np.array([r["score"] for r in runs])
        out["order"].append(recipe)  # the results file sorts its keys; tables and figure keep the command's order
    for recipe, s in scores.items():
        if recipe != BASELINE and BASELINE in scores:
            p, ci = poi_interval([s], [scores[BASELINE]], REPS // 10, BOOT_SEED)
            out["recipes"][recipe]["P_beats_baseline"] = [p, *ci.tolist()]
    out["bootstrap"] = {"reps": REPS, "seed": BOOT_SEED, "unit": "training runs"}
    return out


def plot(results: dict[str, Any], path: Path) -> None:
    """Dev-seed curves and test-seed scores per recipe (see the module docstring)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax, bx) = plt.subplots(1, 2, figsize=(11, 4.2), dpi=120, gridspec_kw={"width_ratios": [3, 2]})
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    names = results["order"]
    for k, name in enumerate(names):
        rec, c = results["recipes"][name], colors[k % len(colors)]
        steps = sorted({t for r in rec["runs"] for t, _ in r["curve"]})
        curves = [dict(map(tuple, r["curve"])) for r in rec["runs"]]
        ts = [t for t in steps if all(t in cv for cv in curves)]
        j = np.array([[cv[t] for t in ts] for cv in curves])
        ax.plot(ts, j.mean(axis=0), "o-", ms=3, color=c, label=f"{name} ({len(curves)} seeds)")
        ax.fill_between(ts, j.min(axis=0), j.max(axis=0), color=c, alpha=0.15)
        sc = [r["score"] for r in rec["runs"]]
        bx.plot(np.full(len(sc), k), sc, "o", color=c, alpha=0.7)
        bx.errorbar(k + 0.2, rec["mean"], yerr=np.abs(np.array(rec["mean_ci"])[:, None] - rec["mean"]), fmt="s",
                    color=c, capsize=3)
    for name, ls in REFERENCE_STYLES:
        j = results.get("references_dev", {}).get(name)
        if j is not None:
            ax.axhline(j, color="k", ls=ls, lw=1, label=f"{name} ({j:.1f})")
    ax.set_xlabel("agent-steps")
    ax.set_ylabel(f"hard J, {results['dev_episodes']} dev seeds (lower is better)")
    ax.set_title(f"'{results['task']}': evaluation during training (band: min–max over seeds)", fontsize=9)
    ax.legend(fontsize=7)
    ref = results["references_test"]
    g, o = ref["greedy"], ref["oracle"]
    for name, ls in REFERENCE_STYLES:
        bx.axhline(float(normalised(ref[name], g, o)), color="k", ls=ls, lw=1, label=name)
    bx.set_xticks(range(len(names)), names, rotation=20, fontsize=7)
    bx.set_ylabel("s = (J̄_greedy − J̄) / (J̄_greedy − J̄_oracle)")
    bx.set_title(f"{results['test_seeds']} test seeds: runs (dots), mean and 95 % CI over runs", fontsize=9)
    bx.legend(fontsize=7)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp)
    plt.close(fig)


def render(results: dict[str, Any]) -> str:
    """The docs table of a results file."""
    ref = results["references_test"]
    lines = [f"PPO recipes on `{results['task']}` ({results['timesteps']:,} agent-steps per run unless the recipe "
             f"says @steps; scores on "
             f"{results['test_seeds']} test seeds, s = (J̄_greedy − J̄) / (J̄_greedy − J̄_oracle) with greedy "
             f"{ref['greedy']:.2f}, oracle {ref['oracle']:.2f}; best model on the dev seeds; intervals: 95 % "
             f"bootstrap over runs, {results['bootstrap']['reps']:,} replicates, seed {results['bootstrap']['seed']}; "
             f"{results['machine']}, `{results['command']}`):", "",
             "| recipe | runs | test J̄ per run | mean s [95 % CI] | IQM s [95 % CI] | P(beats baseline) "
             "| train s/run |",
             "|---|---|---|---|---|---|---|"]
    for name in results["order"]:
        rec = results["recipes"][name]
        js = ", ".join(f"{r['test_J_mean']:.1f}" for r in rec["runs"])
        poi = rec.get("P_beats_baseline")
        poi_s = f"{poi[0]:.2f} [{poi[1]:.2f}, {poi[2]:.2f}]" if poi else "—"
        lines.append(f"| {name} | {len(rec['runs'])} | {js} | {rec['mean']:.3f} [{rec['mean_ci'][0]:.3f}, "
                     f"{rec['mean_ci'][1]:.3f}] | {rec['IQM']:.3f} [{rec['IQM_ci'][0]:.3f}, {rec['IQM_ci'][1]:.3f}] "
                     f"| {poi_s} | {np.mean([r['train_seconds'] for r in rec['runs']]):.0f} |")
    dev = results.get("references_dev", {})
    dev_s = ", ".join(f"{n} {dev[n]:.2f}" for n in ("greedy", "greedy-avoid", "oracle") if n in dev)
    src = f" (the oracle's from `{dev['oracle_source']}`, same seeds)" if "oracle_source" in dev else ""
    lines += ["", f"greedy-avoid scores {normalised(ref['greedy-avoid'], ref['greedy'], ref['oracle']):.3f} on "
              f"the same test seeds. On the {results['dev_episodes']} dev seeds of the curves: {dev_s}{src}. "
              "Figure: `docs/img/ppo_recipes.png`."]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    """Entry point: train what is missing, score, write results, docs table and figure."""
    known = recipes_available()
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="random")
    parser.add_argument("--recipes", default=",".join(known))
    parser.add_argument("--seeds", default="0,100,200")
    parser.add_argument("--timesteps", type=int, default=4_000_000)
    parser.add_argument("--eval-freq", type=int, default=500_000)
    parser.add_argument("--parallel", type=int, default=2)
    parser.add_argument("--root", default=str(ROOT / "runs" / "recipes"))
    parser.add_argument("--quick", action="store_true", help="two tiny runs of two recipes on small (CI)")
    parser.add_argument("--out", default=None, help="write the results JSON here only (docs untouched)")
    a = parser.parse_args(argv)
    argv_used = sys.argv[1:] if argv is None else argv
    recipes = [r for r in a.recipes.split(",") if r]
    try:
        bad = [r for r in recipes if parse_recipe(r, 1)[0] not in known or parse_recipe(r, 1)[1] < 1]
    except ValueError:
        bad = recipes
    if bad or not recipes:
        parser.error(f"--recipes={a.recipes!r} is invalid; accepted: a comma-separated subset of {known}, each "
                     "optionally NAME@STEPS (an integer >= 1)")
    suite = load_suite()
    if a.scenario not in suite.tasks:
        parser.error(f"--scenario={a.scenario!r} is invalid; accepted: one of {sorted(suite.tasks)}")
    try:
        seeds = [int(s) for s in a.seeds.split(",") if s]
        for s in seeds:
            suite.check_training_seeds(s, int(load_hyperparams(None, a.scenario)["n_envs"]))
    except ValueError as err:
        parser.error(f"--seeds={a.seeds!r} is invalid: {err}")
    if a.parallel < 1 or a.timesteps < 1:
        parser.error(f"--parallel={a.parallel} / --timesteps={a.timesteps} is invalid; accepted: integers >= 1")
    n_envs, test_seeds, episodes = None, None, 20
    if a.quick:
        a.scenario, recipes, seeds, a.timesteps, a.eval_freq, n_envs, test_seeds, episodes = (
            "small", recipes[:2], seeds[:1], 480, 240, 2, 4, 4)
        a.root = tempfile.mkdtemp(prefix="bench_recipes_")
    root = Path(a.root)
    jobs = [(r, *parse_recipe(r, a.timesteps), s) for r in recipes for s in seeds]
    t0 = time.perf_counter()
    with ThreadPoolExecutor(a.parallel) as pool:
        futures = {pool.submit(train_one, run_dir(root, a.scenario, spec, s), a.scenario, name, s, steps,
                               a.eval_freq, n_envs, episodes): (spec, s) for spec, name, steps, s in jobs}
        for f in futures:
            print(f"{futures[f][0]} seed {futures[f][1]}: {f.result():.0f} s of training", flush=True)
    results = {**provenance("bench_recipes.py", argv_used), "quick": a.quick, "timesteps": a.timesteps,
               "wall_s": time.perf_counter() - t0,
               **compare(root, a.scenario, recipes, seeds, test_seeds)}
    from pe_env.config import make_config

    results["dev_episodes"] = episodes
    results["references_dev"] = dev_references(make_config(a.scenario), ["greedy", "greedy-avoid"], episodes)
    if a.quick:
        shutil.rmtree(root)
    print(render(results))
    if publish("bench_recipes", results, render(results), a.out, a.quick) and a.out is None:
        plot(results, FIGURE)


if __name__ == "__main__":
    main()
