"""The learning curve of the observation-only student (issue 38): dev J and imitation error against demonstrations.

Run: ``python benchmarks/bench_curve.py --task small [--counts 125,500,1000,1900] [--learners bc_obs,dagger_obs]
[--at-max bc_obs_dart,kickstart_obs_bc] [--seeds 0,1,2] [--root runs/curve] [--quick] [--out DIR]``.

Each learner is a recipe of ``hyperparams/ppo.yml`` (``bc_obs``, ``dagger_obs``: the ``oracle-obs`` teacher, whose
laws the student reads back from the same observations, and the student's ``target_acc`` input). For every count N
of fitted demonstrations the recipe is written with ``imitation.episodes = N`` into ``ROOT/hp/<recipe>_n<N>.yml``
and trained with each seed through ``train.py`` (``bench_recipes.train_one``: a child process, resumable: a finished
run is kept) in ``ROOT/<task>/<recipe>_n<N>/seed<S>``. The held-out episodes (the scenario's ``demos.held_out``, the
last ones of the set) are the same for every N. Read back from each run's evaluations.json: the clone's error on
fitted and held-out teacher states (MSE of the actor's mean against the teacher's action), its dev J (the dev seeds
select: nothing here is played on test seeds), DAgger's dev J by round, and the fit's and the labels' seconds.
References on the same dev seeds: ``greedy-avoid-obs`` (the best hand-written rule without privileged information)
and the teacher. ``--at-max`` recipes are trained at the largest count only (a DART set beside the demonstrations,
a PPO fine-tune with ``--ppo-steps`` agent-steps and a dev evaluation every ``--eval-freq``): their dev J is the
best evaluation's, the clone's before PPO beside it. Figure: ``docs/img/learning_curve_<task>.png``.
``--quick`` (CI): the six-episode sample set,
counts 2 and 5, tiny fits, one seed.
"""

from __future__ import annotations

import argparse
import copy
import json
import sys
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(HERE))

from report import add_output_args, measured, provenance, publish  # noqa: E402

HYPERPARAMS = ROOT / "baselines" / "training" / "hyperparams" / "ppo.yml"
FIGURE = ROOT / "docs" / "img" / "learning_curve_{task}.png"
REFERENCES = ("greedy-avoid-obs", "oracle-obs")


def curve_hyperparams(table: dict[str, Any], learners: list[str], counts: list[int]) -> dict[str, Any]:
    """The hyperparameter table with one recipe ``<learner>_n<N>`` per learner and count: ``imitation.episodes = N``."""
    out = copy.deepcopy(table)
    for name in learners:
        if "imitation" not in table["recipes"][name]:
            raise ValueError(f"--learners: {name!r} has no imitation block; accepted: an imitation recipe")
        for n in counts:
            recipe = copy.deepcopy(table["recipes"][name])
            recipe["imitation"]["episodes"] = int(n)
            out["recipes"][f"{name}_n{n}"] = recipe
    return out


def run_stats(run: Path) -> dict[str, Any]:
    """One finished run's imitation statistics (evaluations.json): errors, dev J (clone, DAgger rounds), seconds."""
    ev = json.loads((run / "evaluations.json").read_text())
    im = ev["imitation"]
    rec = {"train_mse": im["bc"]["train_mse"], "held_out_mse": im["bc"]["held_out_mse"], "bc_dev_J": im["bc"]["dev_J"],
           "dev_J": im["bc"]["dev_J"], "fit_s": im["fit_s"], "label_s": im["label_s"],
           "demo_episodes": im["demo_episodes"], "teacher_J_held_out": im.get("teacher_J_held_out"),
           "extra_episodes": sum(x["episodes"] for x in im.get("extra_demos", [])),
           "ppo_steps": ev["total_timesteps"], "train_s": ev["train_seconds"]}
    if "dagger" in im:
        rounds = im["dagger"]["rounds"]
        kept = im["dagger"]["kept_round"]
        rec["dagger_dev_J"] = [r["dev_J"] for r in rounds]
        rec["dagger_held_out_mse"] = [r["held_out_mse"] for r in rounds]
        rec["kept_round"] = kept
        rec["dev_J"] = rec["bc_dev_J"] if kept == 0 else rounds[kept - 1]["dev_J"]
        rec["held_out_mse"] = im["bc"]["held_out_mse"] if kept == 0 else rounds[kept - 1]["held_out_mse"]
    if ev["total_timesteps"] > 0:  # a PPO fine-tune: the best dev evaluation is the model kept
        rec["dev_J"] = min(h["J_mean"] for h in ev["history"])
    return rec


def _mean_sd(xs: list[float]) -> list[float]:
    a = np.asarray([x for x in xs if x is not None], dtype=float)
    return [float(a.mean()), float(a.std(ddof=1)) if len(a) > 1 else 0.0] if len(a) else [float("nan")] * 2


def dev_references(task: str, episodes: int, names: tuple[str, ...] = REFERENCES) -> dict[str, float]:
    """Mean hard J of the reference policies on the first ``episodes`` dev seeds (the seeds the runs select on)."""
    from baselines.evaluation.registry import make_policy, policy_class
    from baselines.evaluation.rollout import run_episode
    from baselines.leaderboard.suite import load_suite
    from baselines.policies.oracle import OraclePolicy

    t = load_suite().task(task)
    out = {}
    for name in names:
        kwargs = {"progress": False} if issubclass(policy_class(name), OraclePolicy) else {}
        pol = make_policy(name, **kwargs)
        out[name] = float(np.mean([run_episode(t.config, pol, s)[0].metrics()["J_hard"]
                                   for s in range(t.dev.first, t.dev.first + episodes)]))
    return out


def plot(results: dict[str, Any], path: Path) -> None:
    """Dev J and imitation error against the number of fitted demonstrations, a line per learner (±1 sd over seeds)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import matplotlib.ticker

    fig, (ax_j, ax_e) = plt.subplots(1, 2, figsize=(10, 4))
    colours = ("#0072b2", "#d55e00", "#009e73", "#cc79a7")
    for colour, (name, rows) in zip(colours, results["learners"].items()):
        n = [r["episodes"] for r in rows]
        j = np.array([r["dev_J"] for r in rows])
        ax_j.errorbar(n, j[:, 0], yerr=j[:, 1], marker="o", capsize=3, color=colour, label=name)
        e = np.array([r["held_out_mse"] for r in rows])
        ax_e.errorbar(n, e[:, 0], yerr=e[:, 1], marker="o", capsize=3, color=colour, label=f"{name}, held out")
        tr = np.array([r["train_mse"] for r in rows])
        ax_e.plot(n, tr[:, 0], ls="--", marker=".", color=colour, label=f"{name}, fitted")
    for (name, r), marker, colour in zip(results.get("at_max", {}).items(), ("D", "*", "s"), colours[1:]):
        ax_j.errorbar([r["episodes"]], [r["dev_J"][0]], yerr=[r["dev_J"][1]], marker=marker, ms=9, capsize=3,
                      color=colour, ls="none", label=f"{name} (at {r['episodes']})")
    for (name, j), ls in zip(results["references"].items(), (":", "-.")):
        ax_j.axhline(j, color="0.3", ls=ls, lw=1, label=f"{name} (dev J {j:.1f})")
    for ax in (ax_j, ax_e):
        ax.set_xscale("log")
        ax.set_xticks(results["counts"], [str(n) for n in results["counts"]])
        ax.xaxis.set_minor_locator(matplotlib.ticker.NullLocator())
        ax.set_xlabel("demonstrations fitted (episodes)")
        ax.grid(alpha=0.3)
    ax_j.set_ylabel(f"dev J, mean of {results['dev_episodes']} dev seeds (lower is better)")
    ax_e.set_ylabel("imitation error (MSE of the action)")
    ax_e.set_yscale("log")
    ax_j.legend(fontsize=8)
    ax_e.legend(fontsize=7)
    fig.suptitle(f"The student of oracle-obs on {results['task']}: {len(results['seeds'])} seeds per point")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)


def demo_sets(root: Path = ROOT / "runs" / "demos") -> list[dict[str, Any]]:
    """Every finished ``oracle-obs`` demonstration set under ``root`` (its manifest): size, teacher and cost."""
    sets = []
    for man_path in sorted(root.glob("*/oracle-obs*/manifest.json")):
        man = json.loads(man_path.read_text())
        if "dataset_id" not in man:  # a build still under way
            continue
        n = len(man["seeds"])
        sets.append({"path": man_path.parent.relative_to(ROOT).as_posix(), "task": man["config"]["name"],
                     "episodes": n, "first_seed": min(man["seeds"]), "teacher": man["teacher"],
                     "teacher_kwargs": man["teacher_kwargs"], "noise": man.get("noise", 0.0),
                     "teacher_s": man["teacher_s"], "teacher_s_per_episode": man["teacher_s"] / n,
                     "J_hard_mean": man["J_hard_mean"], "code_commit": man.get("code_commit")})
    return sets


def render(results: dict[str, Any]) -> dict[str, str]:
    """Each task's table in its own docs block ``bench_curve_<task>``, and the sets' in ``bench_curve_sets``."""
    blocks = {f"bench_curve_{task}": _render_task(r) for task, r in results["tasks"].items()}
    if results.get("sets"):
        lines = ["The demonstration sets (`demos.py`, train seeds; the teacher's planning seconds summed over "
                 "episodes, on the shared 2-core machine beside one other heavy process):", "",
                 "| set | task | episodes (seeds) | teacher arguments | DART noise | mean teacher J | planning s | "
                 "s per episode |", "|---|---|---|---|---|---|---|---|"]
        for d in results["sets"]:
            seeds = f"{d['first_seed']}–{d['first_seed'] + d['episodes'] - 1}"
            lines.append(f"| `{d['path']}` | `{d['task']}` | {d['episodes']} ({seeds}) | "
                         f"`{json.dumps(d['teacher_kwargs'], sort_keys=True)}` | {d['noise']:g} | "
                         f"{d['J_hard_mean']:.2f} | {d['teacher_s']:.0f} | {d['teacher_s_per_episode']:.2f} |")
        blocks["bench_curve_sets"] = "\n".join(lines)
    return blocks


def _render_task(results: dict[str, Any]) -> str:
    refs = ", ".join(f"`{k}` {v:.2f}" for k, v in results["references"].items())
    lines = [f"{measured(results)}. Task `{results['task']}`, seeds {results['seeds']}; the dev seeds' mean J "
             f"({results['dev_episodes']} episodes) of the references: {refs}. Demonstrations: "
             f"{results['demos']['episodes']} `{results['demos']['teacher']}` episodes, "
             f"{results['demos']['teacher_s_per_episode']:.2f} s of planning each.", "",
             "| learner | fitted | dev J (mean ± sd) | held-out MSE | fitted MSE | DAgger: dev J by round | fit s | "
             "label s |", "|---|---|---|---|---|---|---|---|"]
    for name, rows in results["learners"].items():
        for r in rows:
            rounds = " → ".join(f"{x:.1f}" for x in r["dagger_dev_J"]) if r.get("dagger_dev_J") else ""
            lines.append(f"| `{name}` | {r['episodes']} | {r['dev_J'][0]:.2f} ± {r['dev_J'][1]:.2f} | "
                         f"{r['held_out_mse'][0]:.4f} | {r['train_mse'][0]:.4f} | {rounds} | {r['fit_s']:.0f} | "
                         f"{r['label_s']:.0f} |")
    if results.get("at_max"):
        lines += ["", f"At the largest count ({max(results['counts'])} fitted), learners beside the curve: the dev J "
                      "is the best dev evaluation's (after PPO for a fine-tune), the clone's before it beside it.", "",
                  "| learner | fitted + extra | PPO agent-steps | dev J (mean ± sd) | clone's dev J | held-out MSE | "
                  "train s |", "|---|---|---|---|---|---|---|"]
        for name, r in results["at_max"].items():
            lines.append(f"| `{name}` | {r['episodes']} + {r['extra_episodes']} | {r['ppo_steps']:,} | "
                         f"{r['dev_J'][0]:.2f} ± {r['dev_J'][1]:.2f} | "
                         f"{r['bc_dev_J'][0]:.2f} ± {r['bc_dev_J'][1]:.2f} | "
                         f"{r['held_out_mse'][0]:.4f} | {r['train_s']:.0f} |")
    lines += ["", f"![learning curve on {results['task']}](img/learning_curve_{results['task']}.png)"]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    import yaml
    from bench_recipes import run_dir, train_one

    argv_used = sys.argv[1:] if argv is None else argv
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--task", default="small", help="a task of the suite (default: small)")
    parser.add_argument("--counts", default="125,500,1000,1900", help="numbers of fitted demonstrations")
    parser.add_argument("--learners", default="bc_obs,dagger_obs", help="imitation recipes of ppo.yml")
    parser.add_argument("--at-max", default="", help="recipes trained at the largest count only (DART, fine-tunes)")
    parser.add_argument("--ppo-steps", type=int, default=1_000_000, help="agent-steps of an --at-max PPO fine-tune")
    parser.add_argument("--eval-freq", type=int, default=100_000, help="dev evaluation interval of a fine-tune")
    parser.add_argument("--seeds", default="0,1,2", help="training seeds")
    parser.add_argument("--dev-episodes", type=int, default=50, help="dev seeds each run selects and is scored on")
    parser.add_argument("--root", default="runs/curve", help="where the runs live (resumable)")
    add_output_args(parser, "bench_curve", "CI smoke test: the sample set, counts 2 and 5, tiny fits, one seed")
    a = parser.parse_args(argv)
    try:
        counts = sorted({int(x) for x in a.counts.split(",") if x})
        seeds = [int(x) for x in a.seeds.split(",") if x]
    except ValueError:
        parser.error(f"--counts={a.counts!r} / --seeds={a.seeds!r} is invalid; accepted: comma-separated integers")
    if not counts or counts[0] < 1 or not seeds:
        parser.error(f"--counts={a.counts!r} is invalid; accepted: comma-separated integers >= 1 (and some --seeds)")
    if a.dev_episodes < 1:
        parser.error(f"--dev-episodes={a.dev_episodes} is invalid; accepted: an integer >= 1")
    table = yaml.safe_load(HYPERPARAMS.read_text())
    learners = [x for x in a.learners.split(",") if x]
    at_max = [x for x in a.at_max.split(",") if x]
    if not learners or any(x not in table["recipes"] for x in learners + at_max):
        parser.error(f"--learners={a.learners!r} is invalid; accepted: a comma-separated subset of "
                     f"{sorted(k for k, v in table['recipes'].items() if 'imitation' in v)}")
    root = Path(a.root)
    if a.quick:
        a.task, counts, seeds, a.dev_episodes = "small", [2, 5], seeds[:1], 2
        root = Path(tempfile.mkdtemp(prefix="bench_curve_")) / "runs"
        fit = {"demos": str(ROOT / "tests" / "data" / "demos_small"), "held_out": 1, "epochs": 3, "rounds": 1,
               "round_episodes": 1}
        for name in learners + at_max:
            table["recipes"][name]["imitation"].update(fit)
            if table["recipes"][name]["imitation"].get("extra_demos"):
                table["recipes"][name]["imitation"]["extra_demos"] = [fit["demos"]]
            if table["recipes"][name]["imitation"]["method"] in ("dagger", "kickstart"):
                table["recipes"][name]["imitation"]["labeller_kwargs"] = {"every": 10, "stages": 1}
    try:
        hp_table = curve_hyperparams(table, learners, counts)
        hp_table["recipes"].update(curve_hyperparams(table, at_max, counts[-1:])["recipes"])
    except ValueError as err:
        parser.error(str(err))
    hp_dir = root / "hp"
    hp_dir.mkdir(parents=True, exist_ok=True)
    hp_path = hp_dir / f"curve_{a.task}.yml"
    hp_path.write_text(yaml.safe_dump(hp_table, sort_keys=True))
    from tqdm import tqdm

    jobs = [(name, n, s) for name in learners for n in counts for s in seeds]
    jobs += [(name, counts[-1], s) for name in at_max for s in seeds]
    for name, n, s in tqdm(jobs, desc=f"learning curve on {a.task}"):
        ppo = name in at_max and hp_table["recipes"][f"{name}_n{n}"]["imitation"]["method"] == "kickstart"
        steps, freq = (a.ppo_steps if not a.quick else 960, a.eval_freq if not a.quick else 480) if ppo else (1, 0)
        train_one(run_dir(root, a.task, f"{name}_n{n}", s), a.task, f"{name}_n{n}", s, steps, freq,
                  2 if a.quick else None, a.dev_episodes, str(hp_path))
    results: dict[str, Any] = {**provenance("bench_curve.py", argv_used), "quick": a.quick, "task": a.task,
                               "seeds": seeds, "counts": counts, "dev_episodes": a.dev_episodes, "learners": {}}
    demos_path = Path(table["recipes"][learners[0]]["imitation"]["demos"].format(scenario=a.task))
    man = json.loads((demos_path / "manifest.json").read_text())
    results["demos"] = {"path": str(demos_path), "teacher": man["teacher"], "episodes": len(man["seeds"]),
                        "teacher_s": man["teacher_s"], "teacher_s_per_episode": man["teacher_s"] / len(man["seeds"]),
                        "J_hard_mean": man["J_hard_mean"]}
    for name in learners:
        rows = []
        for n in counts:
            stats = [run_stats(run_dir(root, a.task, f"{name}_n{n}", s)) for s in seeds]
            row = {"episodes": n, "runs": stats}
            for key in ("dev_J", "bc_dev_J", "held_out_mse", "train_mse"):
                row[key] = _mean_sd([x[key] for x in stats])
            row["fit_s"] = float(np.mean([x["fit_s"] for x in stats]))
            row["label_s"] = float(np.mean([x["label_s"] for x in stats]))
            if "dagger_dev_J" in stats[0]:
                row["dagger_dev_J"] = np.mean([x["dagger_dev_J"] for x in stats], axis=0).tolist()
            rows.append(row)
        results["learners"][name] = rows
    results["at_max"] = {}
    for name in at_max:
        stats = [run_stats(run_dir(root, a.task, f"{name}_n{counts[-1]}", s)) for s in seeds]
        row = {"episodes": counts[-1], "runs": stats, "extra_episodes": stats[0]["extra_episodes"],
               "ppo_steps": stats[0]["ppo_steps"], "train_s": float(np.mean([x["train_s"] for x in stats]))}
        for key in ("dev_J", "bc_dev_J", "held_out_mse", "train_mse"):
            row[key] = _mean_sd([x[key] for x in stats])
        results["at_max"][name] = row
    results["references"] = dev_references(a.task, a.dev_episodes, REFERENCES[:1] if a.quick else REFERENCES)
    # one results file for every task: a run on one task keeps the others' saved results
    saved = HERE / "results" / "bench_curve.json"
    tasks = json.loads(saved.read_text())["tasks"] if a.out is None and not a.quick and saved.is_file() else {}
    tasks[a.task] = results
    payload = {"tasks": tasks, "sets": [] if a.quick else demo_sets()}
    if publish("bench_curve", payload, render(payload), a.out, a.quick) and a.out is None:
        plot(results, Path(str(FIGURE).format(task=a.task)))
    elif a.out is not None:
        plot(results, Path(a.out) / f"learning_curve_{a.task}.png")


if __name__ == "__main__":
    main()
