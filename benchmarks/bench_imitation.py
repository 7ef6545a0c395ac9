"""The oracle as a teacher (issue 16): re-planning MPC against the open-loop plan, and imitation learners.

Run: ``python benchmarks/bench_imitation.py [--sections mpc,learners] [--mpc-seeds 3] [--every 30,90] [--quick]
[--out DIR]``; the tasks section from a leaderboard entry: ``... --sections tasks --entry ENTRY.json``.

``mpc``: ``oracle-mpc`` (re-plan every K steps from the env's state, ``OraclePolicy.replan``) on the first dev
seeds of ``random``; each run's reset is the ``oracle-fast`` plan, so the open-loop J (its planned J, equal to
the executed one to 1e-6) and the time to plan it come from the same run.

``learners``: the imitation recipes of ``hyperparams/ppo.yml`` (``baselines.training.imitation``), each trained
with ``--seeds`` through ``train.py`` in ``ROOT/<task>/<recipe>/seed<S>`` (resumable, as ``bench_recipes``; the
demonstrations must exist: ``python demos.py ...``, their cost is reported apart). Every run's dev-selected model
plays the task's test seeds; scores s = (J̄_greedy − J̄) / (J̄_greedy − J̄_oracle) with the suite's references,
IQM and mean with 95 % bootstrap intervals over runs. The chain is reported step by step: the imitation error
on held-out teacher states, the cloned policy's J against the teacher's (``oracle-fast``, played here on the
same test seeds), what each DAgger round recovers (dev J) and what PPO fine-tuning keeps or loses (dev J at its
start, best, end). Figure: ``docs/img/imitation.png``. ``--quick`` (CI): bc_oracle and dagger_oracle on the
sample demonstrations, tiny fits, one seed, 4 test seeds.

``ablation``: a dev-seed ablation of what the student sees on one task (``--task``, ``--learners``, ``--seeds``;
the runs trained beforehand, e.g. by ``train.py --recipe bc_oracle_acc``): per learner its imitation errors and
dev J against greedy's on the same dev seeds, from each run's evaluations.json; nothing is played on test seeds.

``tasks``: one learner (``--entry-recipe``, default ``kickstart_oracle``) on every task of the suite, the runs
of the leaderboard entry (``ROOT/<task>/<recipe>/seed<S>``, trained beforehand: the queue in
``docs/imitation.md``): per task its test scores with intervals over runs, and the chain step by step (the
clone's dev J, fine-tuning's start, best and end) against greedy on the same dev seeds. Figure:
``docs/img/imitation_tasks.png``. Scoring replays every run on every test seed (as long as the entry's own
evaluation); ``--entry ENTRY.json`` reads the same numbers from a leaderboard entry instead, for a few
CPU-seconds: each run's test J from its ``episodes``, its chain and training from the ``evaluations.json`` of
its model directory (``artefacts``, hashes checked), its training seed and recipe from the model's args.json;
``--root`` and ``--seeds`` are then unused, and the table says which entry (and code commit) it was read from.

``residual``: the residual learner without a teacher (``ppo-residual``), read from its leaderboard entry
(``--residual-entry``, default ``leaderboard/entries/ppo-residual.json``) as ``tasks --entry`` reads the student's:
per task its test scores with intervals over runs, its base's settings, and each run's dev J from the untrained
policy (which plays its base, ``greedy-obs``) to the best (the kept model, at which agent-step) and the end, against
greedy on the same dev seeds. Figure: ``docs/img/residual_tasks.png``. Nothing is replayed.

``choice``: the per-task recipe choice of a composed entry (``--choice-entry``, default
``leaderboard/entries/student-residual.json``) among candidate recipes (``--candidates``: ``label=pattern`` pairs,
the pattern a run directory with ``{seed}`` and ``{task}``, e.g. ``leaderboard/models/student/seed{seed}/{task}``),
over ``--seeds``: per task each candidate's runs' dev J (untrained or clone, best, end) from their evaluations.json,
the candidate with the lowest mean best dev J (the dev seeds choose), and the composed entry's test scores, whose
models must be the chosen candidate's runs (the same evaluations.json). With ``--choice-paired ENTRY`` (e.g. the
heuristic a residual corrects) it adds, per task, the entry's J minus that entry's on the same test seeds: the mean
over seeds of the runs' mean difference, a 95 % bootstrap interval over test seeds, and the share of (run, seed)
episodes where the entry is lower. Figure: ``docs/img/choice_tasks.png``. Nothing is replayed.

``chain``: the teacher chain of one task step by step, over variants trained beforehand (``--task``,
``--variants``: ``label=pattern`` pairs as ``--candidates``, each over ``--seeds`` or its own ``@S+S`` after the
pattern): per variant its demonstrations (episodes
fitted, the teacher's planning), the clone's imitation error on held-out teacher states and its dev J, on how many
dev seeds the clone beats greedy and its worst dev episode against greedy's (the tail that sinks the mean), DAgger's
dev J by round, and fine-tuning's dev J from its start to its best and end, from each run's evaluations.json. Each
task keeps its own table (``results["chain"][task]``). Figure: ``docs/img/chain_<task>.png``. Nothing is replayed.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(HERE))

from report import add_output_args, measured, parse_sections, provenance, publish  # noqa: E402

from baselines.leaderboard.suite import load_suite  # noqa: E402

SECTIONS = ("mpc", "learners", "ablation", "tasks", "residual", "choice", "chain")
FIGURE = ROOT / "docs" / "img" / "imitation.png"
TASKS_FIGURE = ROOT / "docs" / "img" / "imitation_tasks.png"
RESIDUAL_FIGURE = ROOT / "docs" / "img" / "residual_tasks.png"
RESIDUAL_ENTRY = ROOT / "leaderboard" / "entries" / "ppo-residual.json"
CHOICE_FIGURE = ROOT / "docs" / "img" / "choice_tasks.png"
CHOICE_ENTRY = ROOT / "leaderboard" / "entries" / "student-residual.json"
LEARNERS = ("bc_oracle", "bc_oracle_acc", "bc_oracle_hist", "dagger_oracle", "kickstart_oracle",
            "kickstart_oracle_long", "kickstart_oracle_hist")


def teacher_test_j(suite: str, task: str, seeds: list[int], teacher: str = "oracle-fast",
                   metrics: str | None = None) -> list[float]:
    """The teacher's hard J on ``seeds`` of ``suite``'s ``task`` (fixed start).

    Played here, or read from ``metrics``: a ``benchmarks/oracle_seeds.py`` metrics.json of the same policy and
    scenario (checked) holding every seed.
    """
    from baselines.evaluation.registry import make_policy
    from baselines.evaluation.rollout import run_episode

    cfg = load_suite(suite).task(task).config
    if metrics is not None:
        m = json.loads(Path(metrics).read_text())
        by_seed = {e["seed"]: e["J_hard"] for e in m["episodes"]}
        if m["policy"] != teacher or m["scenario"] != cfg.name or not set(seeds) <= set(by_seed):
            raise ValueError(f"--teacher-metrics={metrics!r} does not hold {teacher} on {cfg.name} seeds "
                             f"{seeds[0]}..{seeds[-1]}")
        return [by_seed[s] for s in seeds]
    pol = make_policy(teacher, progress=False)
    return [run_episode(cfg, pol, s)[0].metrics()["J_hard"] for s in seeds]


def chain(run: Path) -> dict[str, Any]:
    """One run's imitation statistics and dev-seed curve, from its evaluations.json (the curve alone, and the
    residual base's settings, for a run trained without a teacher)."""
    ev = json.loads((run / "evaluations.json").read_text())
    im = ev.get("imitation")
    curve = [[h["timesteps"], h["J_mean"]] for h in ev["history"]]
    if not im:
        args = json.loads((run / "args.json").read_text())
        return {"method": None, "dev_curve": curve, "residual": args.get("residual")}
    out = {"method": im.get("method"), "train_mse": im["bc"]["train_mse"], "held_out_mse": im["bc"]["held_out_mse"],
           "bc_dev_J": im["bc"]["dev_J"], "teacher_J_held_out": im.get("teacher_J_held_out"),
           "demo_teacher_s": im["demo_teacher_s"], "demo_episodes": im["demo_episodes"], "label_s": im["label_s"],
           "fit_s": im["fit_s"], "dev_curve": curve}
    if "dagger" in im:
        out["dagger"] = [{k: r[k] for k in ("round", "student_J", "dev_J", "label_mse_before", "held_out_mse")}
                         for r in im["dagger"]["rounds"]]
        out["kept_round"] = im["dagger"]["kept_round"]
    return out


def run_learners(suite: str, root: Path, task: str, learners: list[str], seeds: list[int], timesteps: int,
                 eval_freq: int, dev_episodes: int, test_seeds: int | None, hyperparams: str | None = None,
                 n_envs: int | None = None, teacher_metrics: str | None = None) -> dict[str, Any]:
    """Train what is missing, score every run on the test seeds, gather each run's chain."""
    from bench_recipes import compare, run_dir, train_one

    for recipe in learners:
        for s in seeds:
            secs = train_one(run_dir(root, task, recipe, s), task, recipe, s, timesteps, eval_freq, n_envs,
                             dev_episodes, hyperparams)
            print(f"{recipe} seed {s}: {secs:.0f} s of training", flush=True)
    res = compare(root, task, learners, seeds, test_seeds, suite)
    for recipe, rec in res["recipes"].items():
        for r in rec["runs"]:
            r["chain"] = chain(run_dir(root, task, recipe, r["seed"]))
    t = load_suite(suite).task(task)
    n = res["test_seeds"]
    res["teacher_test"] = {"teacher": "oracle-fast",
                           "J": teacher_test_j(suite, task, list(range(t.test.first, t.test.first + n)),
                                               metrics=teacher_metrics), "source": teacher_metrics or "played"}
    res["suite"] = suite
    res["teacher_test"]["J_mean"] = float(np.mean(res["teacher_test"]["J"]))
    res.update({"timesteps": timesteps, "dev_episodes": dev_episodes, "seeds": seeds})
    return res


def render_learners(r: dict[str, Any]) -> list[str]:
    """The learners' table and the chain's table."""
    ref, teach = r["references_test"], r["teacher_test"]
    lines = [f"Imitation learners on `{r['task']}` ({len(r['seeds'])} training seeds each; scores on {r['test_seeds']} "
             f"test seeds of {r['suite']}, s = (J̄_greedy − J̄) / (J̄_greedy − J̄_oracle) with its greedy "
             f"{ref['greedy']:.2f} and "
             f"oracle {ref['oracle']:.2f}; the teacher `{teach['teacher']}` scores J̄ {teach['J_mean']:.2f} on the same "
             f"seeds; model selection on {r['dev_episodes']} dev seeds; intervals: 95 % bootstrap over runs). "
             f"{measured(r)}:", "",
             "| learner | runs | test J̄ per run | mean s [95 % CI] | IQM s [95 % CI] | train s/run | teacher s "
             "(demos, labels) |", "|---|---|---|---|---|---|---|"]
    for name in r["order"]:
        rec = r["recipes"][name]
        js = ", ".join(f"{x['test_J_mean']:.1f}" for x in rec["runs"])
        demo = rec["runs"][0]["chain"]["demo_teacher_s"]
        label = np.mean([x["chain"]["label_s"] for x in rec["runs"]])
        lines.append(f"| {name} | {len(rec['runs'])} | {js} | {rec['mean']:.3f} [{rec['mean_ci'][0]:.3f}, "
                     f"{rec['mean_ci'][1]:.3f}] | {rec['IQM']:.3f} [{rec['IQM_ci'][0]:.3f}, {rec['IQM_ci'][1]:.3f}] | "
                     f"{np.mean([x['train_seconds'] for x in rec['runs']]):.0f} | {demo:.0f} + {label:.0f} |")
    lines += ["", "Where the chain breaks (means over runs; MSE of the actor's mean action against the teacher's, "
              "actions in [-1, 1]²; dev J on the dev seeds):", "",
              "| learner | fit MSE | held-out teacher-state MSE | dev J after BC | DAgger dev J by round | "
              "fine-tuning dev J: start → best → end |", "|---|---|---|---|---|---|"]
    for name in r["order"]:
        runs = [x["chain"] for x in r["recipes"][name]["runs"]]
        dag = "—"
        if runs[0].get("dagger"):
            k = len(runs[0]["dagger"])
            dag = " → ".join(f"{np.mean([c['dagger'][i]['dev_J'] for c in runs]):.1f}" for i in range(k))
        ft = "—"
        if runs[0]["method"] == "kickstart":
            curves = [np.array(c["dev_curve"])[:, 1] for c in runs]
            ft = (f"{np.mean([c[0] for c in curves]):.1f} → {np.mean([c.min() for c in curves]):.1f} → "
                  f"{np.mean([c[-1] for c in curves]):.1f}")
        lines.append(f"| {name} | {np.mean([c['train_mse'] for c in runs]):.4f} | "
                     f"{np.mean([c['held_out_mse'] for c in runs]):.4f} | "
                     f"{np.mean([c['bc_dev_J'] for c in runs]):.1f} | {dag} | {ft} |")
    lines += ["", f"Figure: `docs/img/{FIGURE.name}`."]
    return lines


def plot_learners(r: dict[str, Any], path: Path) -> None:
    """Test J per run beside the references and the teacher; dev J along DAgger's rounds and fine-tuning."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax, bx) = plt.subplots(1, 2, figsize=(11, 4.2), dpi=120)
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    ref = r["references_test"]
    for k, name in enumerate(r["order"]):
        rec, c = r["recipes"][name], colors[k % len(colors)]
        js = [x["test_J_mean"] for x in rec["runs"]]
        ax.plot(np.full(len(js), k), js, "o", color=c, alpha=0.8)
        for x in rec["runs"]:
            ch = x["chain"]
            if ch.get("dagger"):
                bx.plot([0] + [d["round"] for d in ch["dagger"]], [ch["bc_dev_J"]] + [d["dev_J"] for d in ch["dagger"]],
                        "o-", ms=3, color=c, alpha=0.7, label=name if x is rec["runs"][0] else None)
            elif ch["method"] == "kickstart":
                cur = np.array(ch["dev_curve"])
                steps = max(cur[-1, 0], 1.0)
                bx.plot(cur[:, 0] / steps * 4, cur[:, 1], "s-", ms=2, color=c, alpha=0.7,
                        label=f"{name} (x: PPO steps / {steps:.0f} × 4)" if x is rec["runs"][0] else None)
    for name, ls, j in (("greedy", "--", ref["greedy"]), ("greedy-avoid", ":", ref["greedy-avoid"]),
                        ("teacher " + r["teacher_test"]["teacher"], "-.", r["teacher_test"]["J_mean"])):
        ax.axhline(j, color="k", ls=ls, lw=1, label=f"{name} ({j:.1f})")
    ax.set_xticks(range(len(r["order"])), r["order"], rotation=15, fontsize=7)
    ax.set_ylabel(f"mean hard J on {r['test_seeds']} test seeds (lower is better)")
    ax.set_title(f"'{r['task']}': one dot per training run", fontsize=9)
    ax.legend(fontsize=7)
    bx.set_xlabel("DAgger round (0: the BC fit)")
    bx.set_ylabel(f"hard J, {r['dev_episodes']} dev seeds")
    bx.set_title("what DAgger recovers and fine-tuning keeps", fontsize=9)
    bx.legend(fontsize=7)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)


def run_ablation(root: Path, task: str, learners: list[str], seeds: list[int]) -> dict[str, Any]:
    """Each learner's finished runs on ``task``: imitation errors and dev J (evaluations.json), greedy's dev J."""
    from bench_recipes import run_dir

    out: dict[str, Any] = {"task": task, "seeds": seeds, "learners": {}}
    for name in learners:
        runs = []
        for s in seeds:
            run = run_dir(root, task, name, s)
            if not (run / "evaluations.json").is_file():
                raise SystemExit(f"--sections ablation: {run} has no evaluations.json; train it first "
                                 f"(python train.py --scenario {task} --recipe {name} --seed {s} --out {run})")
            ev = json.loads((run / "evaluations.json").read_text())
            runs.append({"seed": s, **chain(run), "dev_J": ev["history"][-1]["J_mean"],
                         "greedy_dev_J": ev.get("references", {}).get("greedy", {}).get("J_mean"),
                         "train_seconds": ev["train_seconds"]})
        out["learners"][name] = runs
    return out


def render_ablation(r: dict[str, Any]) -> list[str]:
    """The dev-seed ablation table: one row per learner, means over runs with their spread."""
    first = next(iter(r["learners"].values()))
    lines = [f"What the student sees, on `{r['task']}`'s dev seeds ({len(r['seeds'])} training seeds each; dev J on "
             f"20 dev seeds, greedy {first[0]['greedy_dev_J']:.1f} on the same seeds; MSE of the actor's mean "
             f"action against the teacher's, actions in [-1, 1]²; ± one standard deviation over runs). "
             f"{measured(r)}:", "",
             "| learner | fit MSE | held-out teacher-state MSE | dev J per run | dev J mean ± sd | fit s/run |",
             "|---|---|---|---|---|---|"]
    for name, runs in r["learners"].items():
        js = np.array([x["dev_J"] for x in runs])
        lines.append(f"| {name} | {np.mean([x['train_mse'] for x in runs]):.4f} | "
                     f"{np.mean([x['held_out_mse'] for x in runs]):.4f} | {', '.join(f'{j:.1f}' for j in js)} | "
                     f"{js.mean():.1f} ± {js.std(ddof=1) if len(js) > 1 else 0.0:.1f} | "
                     f"{np.mean([x['train_seconds'] for x in runs]):.0f} |")
    return lines


def _task_record(header: dict[str, Any], rec: dict[str, Any], runs: list[Path]) -> dict[str, Any]:
    """One task of the tasks section: the test scores over runs (``rec``) with each run's chain, from ``runs``."""
    greedy_dev = []
    for r, run in zip(rec["runs"], runs):
        r["chain"] = chain(run)
        ev = json.loads((run / "evaluations.json").read_text())
        greedy_dev.append(ev.get("references", {}).get("greedy", {}).get("J_mean"))
        done = run / ".done"  # the training queue's record: wall seconds and the load average at the end
        r["queue_record"] = done.read_text().strip() if done.is_file() else None
    return {**rec, "test_seeds": header["test_seeds"], "references_test": header["references_test"],
            "ranked": header["ranked"], "greedy_dev_J": greedy_dev[0]}


def run_tasks(suite: str, root: Path, recipe: str, seeds: list[int], tasks: list[str]) -> dict[str, Any]:
    """Every task's finished runs of ``recipe``: test scores (``bench_recipes.compare``), chain, dev greedy J."""
    from bench_recipes import compare, run_dir

    out: dict[str, Any] = {"recipe": recipe, "seeds": seeds, "suite": suite, "tasks": {}}
    for task in tasks:
        res = compare(root, task, [recipe], seeds, None, suite)
        if recipe in res["recipes"]:
            rec = res["recipes"][recipe]
            out["tasks"][task] = _task_record(res, rec, [run_dir(root, task, recipe, r["seed"]) for r in rec["runs"]])
    return out


def _load_entry(suite: str, entry: Path) -> dict[str, Any]:
    """The entry file, checked (``load_entry``) and made on ``suite``; ValueError otherwise."""
    from baselines.leaderboard.entries import load_entry

    e = load_entry(entry)
    if e["evaluation"]["suite"] != suite:
        raise ValueError(f"{entry} was evaluated on {e['evaluation']['suite']}, not {suite}; accepted: its suite "
                         "(--suite)")
    return e


def entry_task_runs(e: dict[str, Any], entry: Path, task: str, references: dict[str, float],
                    seeds: dict[int, int]) -> tuple[list[dict[str, Any]], list[Path]]:
    """One task of an entry, run by run: each run's record (``run_record``: its test J from the entry's episodes) and
    model directory. ``seeds`` (run -> training seed) is filled in and checked across tasks; ValueError when a run
    has no train.py model for the task, no episodes on it, or another training seed than on another task."""
    from bench_recipes import run_record

    if task not in e["evaluation"]["tasks"]:
        raise ValueError(f"{entry} covers the tasks {e['evaluation']['tasks']}, not {task}; accepted: its tasks")
    # An artefact without a task serves every task of its run (entries.run_models).
    models = {(a["run"], a["task"]): entry.resolve().parent / a["path"] for a in e["artefacts"]}
    runs, dirs = [], []
    for k in range(e["evaluation"]["runs"]):
        model = models.get((k, task), models.get((k, None)))
        if model is None or not (model / "evaluations.json").is_file():
            raise ValueError(f"{entry}: run {k} has no model directory with an evaluations.json for {task}; "
                             "accepted: an entry whose artefacts are train.py runs")
        seed = int(json.loads((model / "args.json").read_text())["seed"])
        if seeds.setdefault(k, seed) != seed:
            raise ValueError(f"{entry}: run {k} was trained with seed {seeds[k]} on one task and {seed} on {task}; "
                             "accepted: one training seed per run")
        j = np.array([x["J_hard"] for x in e["episodes"] if x["task"] == task and x["run"] == k])
        if not j.size:
            raise ValueError(f"{entry}: run {k} has no episodes on {task}; accepted: a complete entry")
        runs.append(run_record(seed, model, j, references))
        dirs.append(model)
    return runs, dirs


def run_tasks_entry(suite: str, entry: Path, tasks: list[str], recipe: str | None = None,
                    teacher: bool = True) -> dict[str, Any]:
    """The tasks section read from a leaderboard entry instead of played: the same statistics, nothing replayed.

    Each run's test J on a task is the entry's episodes; its chain, training and greedy's dev J come from the
    run's model directory (the entry's artefacts, hashes checked by ``load_entry``), its training seed and
    recipe from the model's args.json. ``recipe``: the recipe the runs must have been trained with (default:
    theirs); ``teacher``: whether they must have been trained from a teacher (an imitation recipe) or without one.
    ValueError (an ``EntryError`` for the entry itself) when the runs disagree or lack a model.
    """
    from bench_recipes import BASELINE, over_runs, task_references

    e = _load_entry(suite, entry)
    suite_tasks = load_suite(suite)
    shown = entry.resolve().relative_to(ROOT) if entry.resolve().is_relative_to(ROOT) else entry
    covered = [t for t in tasks if t in e["evaluation"]["tasks"]]
    if not covered:
        raise ValueError(f"{entry} covers the tasks {e['evaluation']['tasks']}, none of {tasks}; accepted: tasks "
                         "of the entry")
    seeds: dict[int, int] = {}
    recipes: set[str] = set()
    out: dict[str, Any] = {"suite": suite, "tasks": {}, "entry": str(shown), "entry_name": e["method"]["name"],
                           "code_commit": e["method"].get("code_commit") or None}
    for task in covered:
        header = task_references(suite_tasks, task, None)
        runs, dirs = entry_task_runs(e, entry, task, header["references_test"], seeds)
        for k, model in enumerate(dirs):
            if bool(json.loads((model / "evaluations.json").read_text()).get("imitation")) != teacher:
                raise ValueError(f"{entry}: run {k}'s model for {task} was {'not ' if teacher else ''}trained from a "
                                 f"teacher; accepted: an entry of {'an imitation' if teacher else 'a teacher-free'} "
                                 "recipe")
            recipes.add(json.loads((model / "args.json").read_text()).get("recipe") or BASELINE)
        out["tasks"][task] = _task_record(header, over_runs(runs), dirs)
    if len(recipes) > 1 or (recipe is not None and recipes != {recipe}):
        raise ValueError(f"{entry}: its runs were trained with the recipes {sorted(recipes)}; accepted: one recipe"
                         + (f", {recipe!r} (--entry-recipe)" if recipe is not None else ""))
    trained = (e.get("training") or {}).get("training_seeds")
    if trained is not None and sorted(set(seeds.values())) != sorted(trained):
        raise ValueError(f"{entry}: its models were trained with the seeds {sorted(set(seeds.values()))}, its "
                         f"training block says {trained}; accepted: the same seeds")
    out.update({"recipe": recipes.pop(), "seeds": [seeds[k] for k in sorted(seeds)]})
    return out


def _tasks_source(r: dict[str, Any]) -> str:
    """Where the tasks section's numbers come from: measured here, or read from a leaderboard entry."""
    if "entry" not in r:
        return measured(r)
    commit = f", made at commit `{r['code_commit']}`" if r.get("code_commit") else ""
    return (f"Read {r['date']} from the leaderboard entry `{r['entry']}` (its test episodes, and its models' "
            f"evaluations.json{commit}; nothing played), `{r['command']}`")


def render_tasks(r: dict[str, Any]) -> list[str]:
    """The per-task table of one learner, and where its chain stands on each task."""
    lines = [f"`{r['recipe']}` on every task of {r['suite']} ({len(r['seeds'])} training seeds; s on each task's test "
             "seeds with the suite's greedy and oracle references; 95 % bootstrap intervals over runs; dev J on 20 "
             f"dev seeds, greedy played on the same seeds). {_tasks_source(r)}:", "",
             "| task | runs | agent-steps/run | demos (episodes fitted, teacher s) | test J̄ per run | "
             "mean s [95 % CI] | IQM s [95 % CI] | dev J: greedy / clone / fine-tuning start → best → end | "
             "train s/run |",
             "|---|---|---|---|---|---|---|---|---|"]
    for task, rec in r["tasks"].items():
        ch = [x["chain"] for x in rec["runs"]]
        curves = [np.array(c["dev_curve"])[:, 1] for c in ch]
        js = ", ".join(f"{x['test_J_mean']:.1f}" for x in rec["runs"])
        lines.append(
            f"| {task} | {len(rec['runs'])} | {rec['runs'][0]['timesteps']:,} | "
            f"{ch[0]['demo_episodes']}, {ch[0]['demo_teacher_s']:.0f} | {js} | "
            f"{rec['mean']:.3f} [{rec['mean_ci'][0]:.3f}, {rec['mean_ci'][1]:.3f}] | "
            f"{rec['IQM']:.3f} [{rec['IQM_ci'][0]:.3f}, {rec['IQM_ci'][1]:.3f}] | "
            f"{rec['greedy_dev_J']:.1f} / {np.mean([c['bc_dev_J'] for c in ch]):.1f} / "
            f"{np.mean([c[0] for c in curves]):.1f} → {np.mean([c.min() for c in curves]):.1f} → "
            f"{np.mean([c[-1] for c in curves]):.1f} | {np.mean([x['train_seconds'] for x in rec['runs']]):.0f} |")
    lines += ["", f"Figure: `docs/img/{TASKS_FIGURE.name}`."]
    return lines


def plot_tasks(r: dict[str, Any], path: Path, start: str = "the clone",
               title: str = "the oracle's student on every task") -> None:
    """Per task: each run's dev J along training (``start`` at 0) against greedy's dev J."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    tasks = list(r["tasks"])
    fig, axes = plt.subplots(1, len(tasks), figsize=(3.4 * len(tasks), 3.4), dpi=120, squeeze=False)
    for ax, task in zip(axes[0], tasks):
        rec = r["tasks"][task]
        for x in rec["runs"]:
            cur = np.array(x["chain"]["dev_curve"])
            ax.plot(cur[:, 0] / 1e6, cur[:, 1], "o-", ms=2, lw=1, alpha=0.8, label=f"seed {x['seed']}")
        ax.axhline(rec["greedy_dev_J"], color="k", ls="--", lw=1, label=f"greedy ({rec['greedy_dev_J']:.1f})")
        ax.set_title(f"{task}: s IQM {rec['IQM']:.2f} [{rec['IQM_ci'][0]:.2f}, {rec['IQM_ci'][1]:.2f}]", fontsize=9)
        ax.set_xlabel(f"PPO agent-steps (M); 0: {start}")
        ax.set_ylabel("hard J, dev seeds (lower is better)")
        ax.legend(fontsize=6)
    fig.suptitle(f"{r['recipe']}: {title}", fontsize=10)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)


def render_residual(r: dict[str, Any]) -> list[str]:
    """The residual learner's per-task table: test scores over runs, and its dev-seed curve from its base."""
    lines = [f"`{r['recipe']}` ({r['entry_name']}, no teacher) on every task of {r['suite']} ({len(r['seeds'])} "
             "training seeds; s on each task's test seeds with the suite's greedy and oracle references; 95 % "
             "bootstrap intervals over runs; dev J on 20 dev seeds, greedy played on the same seeds; at 0 agent-steps "
             f"the untrained policy, which plays its base). {_tasks_source(r)}:", "",
             "| task | runs | agent-steps/run | base (lead h, hold r, hysteresis km) | test J̄ per run | "
             "mean s [95 % CI] | IQM s [95 % CI] | dev J: greedy / base → best → end | runs kept at 0 | "
             "train s/run |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for task, rec in r["tasks"].items():
        ch = [x["chain"] for x in rec["runs"]]
        curves = [np.array(c["dev_curve"]) for c in ch]
        base = ch[0]["residual"]
        base = (("greedy-avoid: " if base.get("avoid") else "")
                + f"{base['lead']:.4f}, {base['hold']:.2f}, {base['hysteresis']:.2f}" if isinstance(base, dict)
                else "defaults, no hysteresis" if base else "no residual")
        kept0 = sum(int(c[:, 1].argmin() == 0) for c in curves)
        js = ", ".join(f"{x['test_J_mean']:.1f}" for x in rec["runs"])
        lines.append(
            f"| {task} | {len(rec['runs'])} | {rec['runs'][0]['timesteps']:,} | {base} | {js} | "
            f"{rec['mean']:.3f} [{rec['mean_ci'][0]:.3f}, {rec['mean_ci'][1]:.3f}] | "
            f"{rec['IQM']:.3f} [{rec['IQM_ci'][0]:.3f}, {rec['IQM_ci'][1]:.3f}] | "
            f"{rec['greedy_dev_J']:.1f} / {np.mean([c[0, 1] for c in curves]):.1f} → "
            f"{np.mean([c[:, 1].min() for c in curves]):.1f} → {np.mean([c[-1, 1] for c in curves]):.1f} | "
            f"{kept0} of {len(curves)} | {np.mean([x['train_seconds'] for x in rec['runs']]):.0f} |")
    lines += ["", f"Figure: `docs/img/{RESIDUAL_FIGURE.name}`."]
    return lines


def _dev_record(run: Path) -> dict[str, Any]:
    """One run's dev-seed record for the choice: recipe, budget, teacher or not, and its dev J curve."""
    ev = json.loads((run / "evaluations.json").read_text())
    args = json.loads((run / "args.json").read_text())
    curve = [h["J_mean"] for h in ev["history"]]
    return {"seed": int(args["seed"]), "recipe": args.get("recipe"), "timesteps": int(ev["total_timesteps"]),
            "teacher": (ev.get("imitation") or {}).get("teacher"), "start": curve[0], "best": min(curve),
            "end": curve[-1], "greedy_dev_J": ev.get("references", {}).get("greedy", {}).get("J_mean"),
            "history": ev["history"]}


def _same_files(a: Path, b: Path, names: tuple[str, ...] = ("evaluations.json", "args.json",
                                                                 "best_model.zip")) -> bool:
    """Whether two run directories hold the same bytes in ``names`` (those present in ``a``)."""
    present = [n for n in names if (a / n).is_file()]
    return bool(present) and all((b / n).is_file() and (a / n).read_bytes() == (b / n).read_bytes() for n in present)


def paired_difference(e: dict[str, Any], other: dict[str, Any], task: str) -> dict[str, Any]:
    """``e``'s hard J minus ``other``'s on the same test seeds of ``task``: per seed the mean over ``e``'s runs minus
    the mean over ``other``'s, its mean with a 95 % bootstrap interval over seeds, and the share of ``e``'s (run, seed)
    episodes below ``other``'s mean on that seed. ValueError when the two entries' seeds on ``task`` differ."""
    from bench_recipes import BOOT_SEED, REPS

    def per_seed(entry: dict[str, Any]) -> dict[int, list[float]]:
        out: dict[int, list[float]] = {}
        for x in entry["episodes"]:
            if x["task"] == task:
                out.setdefault(int(x["seed"]), []).append(float(x["J_hard"]))
        return out

    mine, theirs = per_seed(e), per_seed(other)
    if sorted(mine) != sorted(theirs) or not mine:
        raise ValueError(f"--choice-paired: {other['method']['name']}'s test seeds on {task} are not the entry's "
                         f"({len(theirs)} against {len(mine)}); accepted: an entry of the same suite and tasks")
    seeds = sorted(mine)
    ref = np.array([np.mean(theirs[sd]) for sd in seeds])
    d = np.array([np.mean(mine[sd]) for sd in seeds]) - ref
    rng = np.random.default_rng(BOOT_SEED)
    boot = d[rng.integers(0, d.size, (REPS, d.size))].mean(axis=1)
    below = np.mean([j < r for sd, r in zip(seeds, ref) for j in mine[sd]])
    return {"against": other["method"]["name"], "seeds": len(seeds), "mean": float(d.mean()),
            "ci": np.percentile(boot, [2.5, 97.5]).tolist(), "share_below": float(below)}


def run_choice(suite: str, entry: Path, candidates: dict[str, str], seeds: list[int],
               tasks: list[str], paired: Path | None = None) -> dict[str, Any]:
    """Per task: every candidate's runs on the dev seeds, the one with the lowest mean best dev J, and the composed
    ``entry``'s test scores.

    A candidate runs on a task with every seed of ``seeds`` or with none (it then does not compete there); a tie goes
    to the candidate named first. The entry's runs on a task must be the chosen candidate's, seed for seed (their
    evaluations.json, args.json and best_model.zip byte for byte). With ``paired`` (another entry of the suite), each
    task also gets ``paired_difference`` against it. ValueError otherwise, and for a candidate with no run on any
    task.
    """
    from bench_recipes import over_runs, task_references

    from baselines.leaderboard.build import entry_scores

    if len(seeds) < 2:
        raise ValueError(f"--seeds={seeds} is invalid for the choice; accepted: at least 2 training seeds")
    e = _load_entry(suite, entry)
    other = None if paired is None else _load_entry(suite, paired)
    suite_tasks = load_suite(suite)
    out: dict[str, Any] = {"suite": suite, "entry": str(entry.resolve().relative_to(ROOT)
                                                        if entry.resolve().is_relative_to(ROOT) else entry),
                           "entry_name": e["method"]["name"], "code_commit": e["method"].get("code_commit") or None,
                           "candidates": candidates, "seeds": seeds, "tasks": {}}
    used: set[str] = set()
    run_seeds: dict[int, int] = {}
    for task in tasks:
        cands: dict[str, Any] = {}
        dirs: dict[str, list[Path]] = {}
        for label, pattern in candidates.items():
            runs = [ROOT / pattern.format(seed=sd, task=task) for sd in seeds]
            found = [(r / "evaluations.json").is_file() for r in runs]
            if any(found) and not all(found):
                missing = [str(r) for r, f in zip(runs, found) if not f]
                raise ValueError(f"--candidates {label!r} has no finished run at {missing[0]} ({len(missing)} of "
                                 f"{len(runs)} missing on {task}); accepted: every seed of --seeds, or none on a task")
            if all(found):
                recs = [_dev_record(r) for r in runs]
                if [x["seed"] for x in recs] != seeds:
                    raise ValueError(f"--candidates {label!r}: its runs on {task} were trained with the seeds "
                                     f"{[x['seed'] for x in recs]}; accepted: those of --seeds, {seeds}")
                cands[label] = {"runs": [{k: v for k, v in x.items() if k != "history"} for x in recs],
                                "best_mean": float(np.mean([x["best"] for x in recs])),
                                "best_sd": float(np.std([x["best"] for x in recs], ddof=1))}
                dirs[label] = runs
                used.add(label)
        if not cands:
            raise ValueError(f"no candidate has a run on {task}; accepted: --candidates whose patterns name the runs")
        chosen = min(cands, key=lambda c: cands[c]["best_mean"])  # first named wins a tie
        header = task_references(suite_tasks, task, None)
        runs, models = entry_task_runs(e, entry, task, header["references_test"], run_seeds)
        if [x["seed"] for x in runs] != seeds:
            raise ValueError(f"{entry}: its runs on {task} were trained with the seeds {[x['seed'] for x in runs]}; "
                             f"accepted: those of --seeds, {seeds}")
        for k, (model, cand) in enumerate(zip(models, dirs[chosen])):
            if not _same_files(model, cand):
                raise ValueError(f"{entry}: run {k}'s model for {task} is not the chosen candidate {chosen!r}'s run "
                                 f"{cand}; accepted: the dev seeds' choice")
        out["tasks"][task] = {"candidates": cands, "chosen": chosen,
                              "greedy_dev_J": cands[chosen]["runs"][0]["greedy_dev_J"],  # as its training played it
                              "test": over_runs(runs)}
        if other is not None:
            out["tasks"][task]["paired"] = paired_difference(e, other, task)
    if unused := [c for c in candidates if c not in used]:
        raise ValueError(f"--candidates {unused[0]!r} names no run on any of the tasks {tasks}; accepted: patterns of "
                         "finished runs")
    scores, _ = entry_scores(entry, suite)
    out["aggregates"] = {k: scores[k] for k in ("IQM", "mean") if k in scores}
    return out


def render_choice(r: dict[str, Any]) -> list[str]:
    """The choice's table: per task each candidate's best dev J over runs, the chosen one, its test s."""
    labels = list(r["candidates"])
    against = next((x["paired"]["against"] for x in r["tasks"].values() if "paired" in x), None)
    lines = [f"The per-task recipe of `{r['entry_name']}`, chosen on the dev seeds ({len(r['seeds'])} training seeds "
             "per candidate; dev J on 20 dev seeds: the mean over runs of each run's best evaluation, ± one standard "
             "deviation; the lowest wins; greedy as the chosen runs' training played it on the same seeds; then s on "
             "the task's test seeds, 95 % bootstrap intervals over runs"
             + (f"; ΔJ against `{against}`: the entry's J (mean over its runs) minus `{against}`'s on the same test "
                "seed, averaged over the seeds, 95 % bootstrap interval over test seeds, negative where the entry is "
                f"better, and the share of the entry's episodes below `{against}`'s J on their seed" if against else "")
             + f"). {_tasks_source(r)}:", "",
             "| task | greedy (dev J) | " + " | ".join(f"{lb}: best dev J" for lb in labels)
             + " | chosen | test J̄ | test s [95 % CI] |" + (f" ΔJ against {against}, paired [95 % CI] | "
                                                              "episodes below it |" if against else ""),
             "|---|---|" + "---|" * len(labels) + "---|---|---|" + ("---|---|" if against else "")]
    for task, rec in r["tasks"].items():
        cells = [f"{rec['candidates'][lb]['best_mean']:.1f} ± {rec['candidates'][lb]['best_sd']:.1f}"
                 if lb in rec["candidates"] else "–" for lb in labels]
        cells = [f"**{c}**" if lb == rec["chosen"] else c for c, lb in zip(cells, labels)]
        t = rec["test"]
        greedy = f"{rec['greedy_dev_J']:.1f}" if rec["greedy_dev_J"] is not None else "–"
        lines.append(f"| {task} | {greedy} | " + " | ".join(cells) + f" | {rec['chosen']} | "
                     f"{np.mean([x['test_J_mean'] for x in t['runs']]):.2f} | "
                     f"{t['mean']:.3f} [{t['mean_ci'][0]:.3f}, {t['mean_ci'][1]:.3f}] |"
                     + (f" {rec['paired']['mean']:+.2f} [{rec['paired']['ci'][0]:+.2f}, {rec['paired']['ci'][1]:+.2f}]"
                        f" | {rec['paired']['share_below']:.0%} |" if against else ""))
    agg = r["aggregates"]
    if agg:
        lines += ["", "The entry over its tasks, as the board scores it: " + "; ".join(
            f"{k} {v['point']:.3f} [{v['ci'][0]:.3f}, {v['ci'][1]:.3f}]" for k, v in agg.items()) + "."]
    lines += ["", f"Figure: `docs/img/{CHOICE_FIGURE.name}`."]
    return lines


def plot_choice(r: dict[str, Any], path: Path) -> None:
    """Per task: each candidate's runs' best dev J (points) and mean (bar), greedy's dev J, the chosen one marked."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    tasks, labels = list(r["tasks"]), list(r["candidates"])
    fig, axes = plt.subplots(1, len(tasks), figsize=(3.4 * len(tasks), 3.6), dpi=120, squeeze=False)
    for ax, task in zip(axes[0], tasks):
        rec = r["tasks"][task]
        for i, lb in enumerate(labels):
            if lb not in rec["candidates"]:
                continue
            best = [x["best"] for x in rec["candidates"][lb]["runs"]]
            ax.bar(i, np.mean(best), color="C0" if lb == rec["chosen"] else "0.8", width=0.6)
            ax.plot(np.full(len(best), i), best, "k.", ms=4)
        if rec["greedy_dev_J"] is not None:
            ax.axhline(rec["greedy_dev_J"], color="k", ls="--", lw=1, label=f"greedy ({rec['greedy_dev_J']:.1f})")
            ax.legend(fontsize=6)
        vals = [x["best"] for c in rec["candidates"].values() for x in c["runs"]]
        vals += [rec["greedy_dev_J"]] if rec["greedy_dev_J"] is not None else []
        pad = 0.1 * (max(vals) - min(vals) + 1e-9)
        ax.set_ylim(min(vals) - pad, max(vals) + pad)
        ax.set_xticks(range(len(labels)), labels, rotation=30, ha="right", fontsize=7)
        t = rec["test"]
        ax.set_title(f"{task}: test s {t['mean']:.3f} [{t['mean_ci'][0]:.3f}, {t['mean_ci'][1]:.3f}]", fontsize=9)
        ax.set_ylabel("best dev J per run (lower is better)")
    fig.suptitle(f"{r['entry_name']}: the recipe per task, chosen on the dev seeds (blue)", fontsize=10)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)


def run_chain(task: str, variants: dict[str, str], seeds: list[int]) -> dict[str, Any]:
    """Per variant on ``task``: each run's chain (``chain``) and its start's dev episodes against greedy's. The start is
    the clone (or DAgger's kept round), or for a run trained without a teacher its untrained policy (a residual's
    base).

    ValueError for a variant without a finished run at every seed, a run trained with other seeds, or runs whose
    greedy reference was played on other dev seeds than the start's.
    """
    out: dict[str, Any] = {"task": task, "seeds": seeds, "variants": {}}
    for label, pattern in variants.items():
        pattern, _, own = pattern.partition("@")
        try:
            run_seeds = [int(x) for x in own.split("+")] if own else seeds
        except ValueError:
            raise ValueError(f"--variants {label!r}: seeds {own!r} are invalid; accepted: @S+S+... integers") from None
        runs = []
        for sd in run_seeds:
            run = ROOT / pattern.format(seed=sd, task=task)
            if not (run / "evaluations.json").is_file():
                raise ValueError(f"--variants {label!r} has no finished run at {run}; accepted: patterns of finished "
                                 "runs at every seed of --seeds")
            ev = json.loads((run / "evaluations.json").read_text())
            args = json.loads((run / "args.json").read_text())
            if int(args["seed"]) != sd:
                raise ValueError(f"--variants {label!r}: {run} was trained with seed {args['seed']}; accepted: {sd}")
            greedy = np.asarray(ev.get("references", {}).get("greedy", {}).get("J", []), dtype=float)
            clone = np.asarray(ev["history"][0]["J"], dtype=float)  # the clone, DAgger's kept round or the untrained
            if greedy.shape != clone.shape:
                raise ValueError(f"--variants {label!r}: {run} has no greedy reference on its dev seeds; accepted: "
                                 "runs trained with --references greedy")
            runs.append({"seed": sd, **chain(run), "recipe": args.get("recipe"),
                         "timesteps": int(ev["total_timesteps"]), "train_seconds": ev["train_seconds"],
                         "greedy_dev_J": float(greedy.mean()), "start_wins": int((clone < greedy).sum()),
                         "start_worst": float(clone.max()), "greedy_worst": float(greedy.max()),
                         "dev_episodes": int(clone.size)})
        out["variants"][label] = runs
    return out


def render_chain(r: dict[str, Any]) -> list[str]:
    """One task's chain table: a row per variant, means over runs (± one standard deviation where it matters)."""
    first = next(iter(r["variants"].values()))
    lines = [f"The teacher chain on `{r['task']}`, step by step on the dev seeds (training seeds per variant in "
             f"its runs column; dev J on {first[0]['dev_episodes']} dev seeds, greedy "
             f"{first[0]['greedy_dev_J']:.1f} on the same seeds; MSE of the actor's mean action against the teacher's, "
             "actions in [-1, 1]²; the start is the clone, DAgger's kept round, or without a teacher the untrained "
             "policy; means over runs). "
             f"{measured(r)}:", "",
             "| variant | runs (seeds) | demos fitted (the set's planning s) | held-out MSE | start dev J ± sd | "
             "start beats greedy on | start's worst dev episode (greedy's) | DAgger dev J by round (label s) | "
             "fine-tuning dev J: start → best → end | best ± sd | agent-steps | train s/run |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for label, runs in r["variants"].items():
        curves = [np.array(x["dev_curve"])[:, 1] for x in runs]
        starts = np.array([c[0] for c in curves])
        bests = np.array([c.min() for c in curves])
        sd = (lambda v: float(np.std(v, ddof=1)) if len(v) > 1 else 0.0)
        dag = "—"
        if runs[0].get("dagger"):
            k = min(len(x["dagger"]) for x in runs)
            dag = (" → ".join(f"{np.mean([x['dagger'][i]['dev_J'] for x in runs]):.1f}" for i in range(k))
                   + f" (kept {', '.join(str(x['kept_round']) for x in runs)}; "
                     f"{np.mean([x['label_s'] for x in runs]):.0f} s)")
        taught = runs[0]["method"] is not None
        lines.append(
            f"| {label} | {len(runs)} ({', '.join(str(x['seed']) for x in runs)}) | "
            + (f"{runs[0]['demo_episodes']} ({runs[0]['demo_teacher_s']:.0f} s) | "
               f"{np.mean([x['held_out_mse'] for x in runs]):.4f} | " if taught else "— (no teacher) | — | ")
            + f"{starts.mean():.1f} ± {sd(starts):.1f} | "
            f"{np.mean([x['start_wins'] for x in runs]):.1f} of {runs[0]['dev_episodes']} | "
            f"{np.mean([x['start_worst'] for x in runs]):.1f} ({runs[0]['greedy_worst']:.1f}) | {dag} | "
            f"{starts.mean():.1f} → {bests.mean():.1f} → {np.mean([c[-1] for c in curves]):.1f} | "
            f"{bests.mean():.1f} ± {sd(bests):.1f} | {runs[0]['timesteps']:,} | "
            f"{np.mean([x['train_seconds'] for x in runs]):.0f} |")
    lines += ["", f"Figure: `docs/img/chain_{r['task']}.png`."]
    return lines


def plot_chain(r: dict[str, Any], path: Path) -> None:
    """Each variant's dev J along fine-tuning (mean over runs, each run thin) against greedy's dev J."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.0), dpi=120)
    for i, (label, runs) in enumerate(r["variants"].items()):
        curves = [np.array(x["dev_curve"]) for x in runs]
        n = min(len(c) for c in curves)
        steps = curves[0][:n, 0] / 1e6
        for c in curves:
            ax.plot(c[:, 0] / 1e6, c[:, 1], color=f"C{i}", lw=0.6, alpha=0.4)
        ax.plot(steps, np.mean([c[:n, 1] for c in curves], axis=0), "o-", color=f"C{i}", ms=3, lw=1.6, label=label)
    g = next(iter(r["variants"].values()))[0]["greedy_dev_J"]
    ax.axhline(g, color="k", ls="--", lw=1, label=f"greedy ({g:.1f})")
    ax.set_xlabel("PPO agent-steps (M); 0: the clone, DAgger's kept round or the untrained policy")
    ax.set_ylabel("hard J, dev seeds (lower is better)")
    ax.set_title(f"the teacher chain on {r['task']} (thin: each run; thick: the mean over a variant's runs)",
                 fontsize=10)
    ax.legend(fontsize=7)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)


def run_mpc(task: str, seeds: list[int], every: list[int], suite: str | None = None) -> dict[str, Any]:
    """Open-loop ``oracle-fast`` and ``oracle-mpc`` (every K steps) on ``seeds`` of ``task``: J and seconds."""
    from baselines.evaluation.registry import make_policy
    from baselines.evaluation.rollout import run_episode

    cfg = load_suite(*([suite] if suite else [])).task(task).config
    rows = []
    for k in every:
        pol = make_policy("oracle-mpc", every=k, progress=False)
        for seed in seeds:
            t0 = time.perf_counter()
            rec, _ = run_episode(cfg, pol, seed)
            m = rec.metrics()
            rows.append({"every": k, "seed": seed, "J_open_loop": m["J_hard_open_loop"], "J_mpc": m["J_hard"],
                         "J_mpc_planned": m["J_hard_planned"], "plan_s": m["solve_time"],
                         "replan_s": m["mpc_replan_s"], "replans": m["mpc_replans"],
                         "episode_s": time.perf_counter() - t0, "statuses": m["mpc_statuses"]})
            print(f"mpc every {k} seed {seed}: open loop {m['J_hard_open_loop']:.3f}, mpc {m['J_hard']:.3f} "
                  f"({m['mpc_replans']} replans, {m['mpc_replan_s']:.1f} s)", flush=True)
    return {"task": task, "seeds": seeds, "every": every, "rows": rows}


def render_mpc(r: dict[str, Any]) -> list[str]:
    """The MPC table's lines."""
    lines = [f"`oracle-mpc` against its own open-loop `oracle-fast` plan on `{r['task']}`, dev seeds "
             f"{r['seeds'][0]}–{r['seeds'][-1]} (each replan: the last 2 continuation stages from the shifted "
             f"plan, pinned past). {measured(r)}:", "",
             "| re-plan every | J open loop (mean) | J mpc (mean) | mpc − open loop per seed | plan s | replans | "
             "replan s per episode |", "|---|---|---|---|---|---|---|"]
    for k in r["every"]:
        rows = [x for x in r["rows"] if x["every"] == k]
        gaps = ", ".join(f"{x['J_mpc'] - x['J_open_loop']:+.3f}" for x in rows)
        lines.append(f"| {k} steps | {np.mean([x['J_open_loop'] for x in rows]):.3f} | "
                     f"{np.mean([x['J_mpc'] for x in rows]):.3f} | {gaps} | "
                     f"{np.mean([x['plan_s'] for x in rows]):.1f} | {rows[0]['replans']} | "
                     f"{np.mean([x['replan_s'] for x in rows]):.1f} |")
    return lines


def render(results: dict[str, Any]) -> str:
    """The docs block of a results file."""
    lines = []
    if "mpc" in results:
        lines += render_mpc(results["mpc"]) + [""]
    if "learners" in results:
        lines += render_learners(results["learners"]) + [""]
    if "ablation" in results:
        lines += render_ablation(results["ablation"]) + [""]
    if "tasks" in results:
        lines += render_tasks(results["tasks"]) + [""]
    if "residual" in results:
        lines += render_residual(results["residual"]) + [""]
    if "choice" in results:
        lines += render_choice(results["choice"]) + [""]
    for task in results.get("chain", {}):
        lines += render_chain(results["chain"][task]) + [""]
    return "\n".join(lines)


def label_patterns(parser: argparse.ArgumentParser, flag: str, value: str | None,
                   fields: tuple[str, ...]) -> list[list[str]]:
    """``flag``'s comma-separated ``label=pattern`` pairs (distinct non-empty labels, each pattern holding every
    field of ``fields``); anything else ends in ``parser.error`` naming the flag."""
    pairs = [x.split("=", 1) for x in (value or "").split(",") if x]
    if (not pairs or any(len(x) != 2 or not x[0] or any(f not in x[1] for f in fields) for x in pairs)
            or len({x[0] for x in pairs}) != len(pairs)):
        parser.error(f"{flag}={value!r} is invalid; accepted: comma-separated label=pattern with distinct non-empty "
                     f"labels, each pattern with {' and '.join(fields)}")
    return pairs


def main(argv: list[str] | None = None) -> None:
    """Entry point: run the sections, save the results and the docs block."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sections", default=",".join(s for s in SECTIONS if s not in ("choice", "chain")),
                        help=f"comma-separated subset of {','.join(SECTIONS)} (default: all but choice and chain, "
                        "which need --candidates and --variants)")
    parser.add_argument("--mpc-task", default="random")
    parser.add_argument("--mpc-seeds", type=int, default=3, help="first dev seeds of --mpc-task")
    parser.add_argument("--every", default="30,90", help="oracle-mpc re-plan intervals, steps")
    parser.add_argument("--task", default="small", help="task of the learners")
    parser.add_argument("--learners", default=",".join(LEARNERS))
    parser.add_argument("--seeds", default="0,100,200", help="training seeds")
    parser.add_argument("--timesteps", type=int, default=500_000, help="PPO agent-steps of kickstart")
    parser.add_argument("--eval-freq", type=int, default=100_000)
    parser.add_argument("--root", default=str(ROOT / "runs" / "imitation"))
    parser.add_argument("--entry-recipe", default=None, help="the learner of the tasks section (default: "
                        "kickstart_oracle; with --entry, the recipe its runs were trained with)")
    parser.add_argument("--entry", default=None, help="leaderboard entry file: the tasks section read from its "
                        "episodes and models instead of replaying the runs of --root (--seeds unused)")
    parser.add_argument("--residual-entry", default=str(RESIDUAL_ENTRY), help="leaderboard entry the residual "
                        "section reads (a teacher-free recipe's runs)")
    parser.add_argument("--choice-entry", default=str(CHOICE_ENTRY), help="leaderboard entry the choice section "
                        "reads (composed per task from --candidates)")
    parser.add_argument("--choice-paired", default=None, help="another leaderboard entry of the suite: the choice "
                        "section adds the chosen entry's J minus its J on the same test seeds, per task")
    parser.add_argument("--candidates", default=None, help="the choice section's candidates: comma-separated "
                        "label=pattern, the pattern a run directory with {seed} and {task}")
    parser.add_argument("--variants", default=None, help="the chain section's variants of --task: comma-separated "
                        "label=pattern, the pattern a run directory with {seed} and {task}")
    parser.add_argument("--tasks", default="small,random,paper,large", help="tasks of the tasks, residual and choice "
                        "sections")
    parser.add_argument("--test-seeds", type=int, default=None, help="score on the first this many test seeds "
                        "(default: all of the task's)")
    parser.add_argument("--teacher-metrics", default=None, help="oracle_seeds.py metrics.json of the teacher on "
                        "the task's test seeds (else they are played here)")
    parser.add_argument("--suite", default=None, help="suite whose tasks, test seeds and references score the "
                        "learners (default: DEFAULT_SUITE)")
    add_output_args(parser, "bench_imitation", "one seed of small per section (CI)")
    a = parser.parse_args(argv)
    argv_used = sys.argv[1:] if argv is None else argv
    sections = parse_sections(parser, a.sections, SECTIONS)
    every = [int(k) for k in a.every.split(",") if k]
    if not every or min(every) < 1 or a.mpc_seeds < 1:
        parser.error(f"--every={a.every!r} / --mpc-seeds={a.mpc_seeds} is invalid; accepted: integers >= 1")
    learners = [x for x in a.learners.split(",") if x]
    from baselines.training.train import recipe_names

    if not learners or any(x not in recipe_names() for x in learners):
        parser.error(f"--learners={a.learners!r} is invalid; accepted: a comma-separated subset of {recipe_names()}")
    seeds = [int(x) for x in a.seeds.split(",") if x]
    hyperparams, n_envs, test_seeds, dev_episodes, tmp = None, None, a.test_seeds, 20, None
    if test_seeds is not None and test_seeds < 1:
        parser.error(f"--test-seeds={test_seeds} is invalid; accepted: an integer >= 1")
    if a.quick:
        import tempfile

        import yaml

        a.mpc_task, a.mpc_seeds, every = "small", 1, every[:1] if every[0] < 30 else [10]
        a.task, seeds, a.timesteps, a.eval_freq = "small", seeds[:1], 480, 240
        learners = [x for x in learners if x in ("bc_oracle", "dagger_oracle")] or learners[:1]
        n_envs, test_seeds, dev_episodes = 2, 4, 2
        tmp = Path(tempfile.mkdtemp(prefix="bench_imitation_"))
        a.root = str(tmp / "runs")
        table = yaml.safe_load((ROOT / "baselines" / "training" / "hyperparams" / "ppo.yml").read_text())
        fit = {"demos": str(ROOT / "tests" / "data" / "demos_small"), "episodes": 5, "held_out": 1, "epochs": 3,
               "rounds": 1, "round_episodes": 1}
        for name in learners:
            table["recipes"][name]["imitation"].update(fit)
            if table["recipes"][name]["imitation"]["method"] == "dagger":
                table["recipes"][name]["imitation"]["labeller_kwargs"].update(stages=2)
        hyperparams = str(tmp / "hp.yml")
        Path(hyperparams).write_text(yaml.safe_dump(table))
    try:
        suite = load_suite(*([a.suite] if a.suite else []))
    except ValueError as err:
        parser.error(f"--suite={a.suite!r}: {err}")
    tasks = [t for t in a.tasks.split(",") if t]
    if not tasks or any(t not in suite.tasks for t in tasks):
        parser.error(f"--tasks={a.tasks!r} is invalid; accepted: a comma-separated subset of {sorted(suite.tasks)}")
    if a.entry is not None and "tasks" not in sections:
        parser.error(f"--entry={a.entry!r} is read by the tasks section only; accepted: --sections with tasks")
    tasks_section = None
    if a.entry is not None and not a.quick:  # read before the other sections run, so a bad entry fails at once
        try:
            tasks_section = run_tasks_entry(suite.name, Path(a.entry), tasks, a.entry_recipe)
        except ValueError as err:  # EntryError included
            parser.error(f"--entry={a.entry!r}: {err}")
    residual_section = None
    if "residual" in sections and not a.quick:
        try:
            residual_section = run_tasks_entry(suite.name, Path(a.residual_entry), tasks, teacher=False)
        except ValueError as err:  # EntryError included
            parser.error(f"--residual-entry={a.residual_entry!r}: {err}")
    choice_section = None
    if a.candidates is not None and "choice" not in sections:
        parser.error(f"--candidates={a.candidates!r} is read by the choice section only; accepted: --sections with "
                     "choice")
    if a.choice_paired is not None and "choice" not in sections:
        parser.error(f"--choice-paired={a.choice_paired!r} is read by the choice section only; accepted: --sections "
                     "with choice")
    if "choice" in sections and not a.quick:
        pairs = label_patterns(parser, "--candidates", a.candidates, ("{seed}", "{task}"))
        try:
            choice_section = run_choice(suite.name, Path(a.choice_entry), dict(pairs), seeds, tasks,
                                        Path(a.choice_paired) if a.choice_paired else None)
        except ValueError as err:  # EntryError included
            parser.error(f"--choice-entry={a.choice_entry!r}: {err}")
    if a.variants is not None and "chain" not in sections:
        parser.error(f"--variants={a.variants!r} is read by the chain section only; accepted: --sections with chain")
    chain_section = None
    if "chain" in sections and not a.quick:
        pairs = label_patterns(parser, "--variants", a.variants, ("{seed}",))
        if a.task not in suite.tasks:
            parser.error(f"--task={a.task!r} is invalid; accepted: one of {sorted(suite.tasks)}")
        try:
            chain_section = run_chain(a.task, dict(pairs), seeds)
        except ValueError as err:
            parser.error(str(err))
    results: dict[str, Any] = {**provenance("bench_imitation.py", argv_used), "quick": a.quick, "suite": suite.name}
    saved = HERE / "results" / "bench_imitation.json"
    old: dict[str, Any] = {}
    if a.out is None and not a.quick and saved.is_file():
        # The sections not run now stay as they were measured (each keeps its own command and date).
        old = json.loads(saved.read_text())
        results.update({s: old[s] for s in SECTIONS if s not in sections and s in old})
    if "mpc" in sections:
        dev = suite.seed_sets["dev"].first
        results["mpc"] = {**run_mpc(a.mpc_task, list(range(dev, dev + a.mpc_seeds)), every, suite.name),
                          **provenance("bench_imitation.py", argv_used)}
    if "learners" in sections:
        results["learners"] = {**run_learners(suite.name, Path(a.root), a.task, learners, seeds, a.timesteps,
                                              a.eval_freq, dev_episodes, test_seeds, hyperparams, n_envs,
                                              None if a.quick else a.teacher_metrics),
                               **provenance("bench_imitation.py", argv_used)}
    if "ablation" in sections and not a.quick:
        results["ablation"] = {**run_ablation(Path(a.root), a.task, learners, seeds),
                               **provenance("bench_imitation.py", argv_used)}
    if "tasks" in sections and not a.quick:
        if tasks_section is None:
            tasks_section = run_tasks(suite.name, Path(a.root), a.entry_recipe or "kickstart_oracle", seeds, tasks)
        results["tasks"] = {**tasks_section, **provenance("bench_imitation.py", argv_used)}
    if residual_section is not None:
        results["residual"] = {**residual_section, **provenance("bench_imitation.py", argv_used)}
    if choice_section is not None:
        results["choice"] = {**choice_section, **provenance("bench_imitation.py", argv_used)}
    if chain_section is not None:  # one table per task: the other tasks' stay as they were measured
        results["chain"] = {**old.get("chain", {}),
                            a.task: {**chain_section, **provenance("bench_imitation.py", argv_used)}}
    if tmp is not None:
        import shutil

        shutil.rmtree(tmp)
    print(render(results))
    if publish("bench_imitation", results, render(results), a.out, a.quick) and a.out is None:
        if "learners" in sections:
            plot_learners(results["learners"], FIGURE)
        if "tasks" in sections:
            plot_tasks(results["tasks"], TASKS_FIGURE)
        if "residual" in sections and "residual" in results:
            plot_tasks(results["residual"], RESIDUAL_FIGURE, "the base", "PPO correcting greedy-obs, no teacher")
        if "choice" in sections and "choice" in results:
            plot_choice(results["choice"], CHOICE_FIGURE)
        if chain_section is not None:
            plot_chain(results["chain"][a.task], ROOT / "docs" / "img" / f"chain_{a.task}.png")


if __name__ == "__main__":
    main()
