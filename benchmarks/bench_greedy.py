"""Greedy's settings swept on the dev seeds: the tuned zero of pe-bench-v2.

Run: ``python benchmarks/bench_greedy.py [--suite pe-bench-v2] [--seeds K] [--workers K] [--quick] [--out DIR]``.

A coordinate sweep per task on the task's dev seeds (never its test seeds): first ``hold`` × ``leash``,
then ``lead`` at the best pair, then ``hysteresis`` at the best triple (``GreedyPolicy``'s four knobs).
The setting with the lowest mean hard J on the dev seeds is the task's choice; the suite freezes it in
``tasks.<task>.greedy`` and the rendered table says whether the frozen settings are the sweep's choice.
``--quick`` (CI) sweeps two values of ``hold`` on two dev seeds of ``small``. Results go to
``benchmarks/results/bench_greedy.json`` and the ``bench:bench_greedy`` block of ``docs/results.md``;
``--out DIR`` writes ``DIR/bench_greedy.json`` only.
"""

from __future__ import annotations

import argparse
import itertools
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

from report import add_output_args, check_at_least, measured, provenance, publish  # noqa: E402

from baselines.leaderboard.jobs import job_of, run_jobs  # noqa: E402
from baselines.leaderboard.suite import DEFAULT_SUITE, load_suite  # noqa: E402

DEFAULT = {"hold": 0.8, "leash": True, "lead": 1.0 / 120.0, "hysteresis": 0.2}  # GreedyPolicy's defaults
# The sweep's coordinates, in order: each stage varies its knobs around the best setting so far.
STAGES: tuple[dict[str, tuple], ...] = (
    {"hold": (0.6, 0.8, 0.9, 1.0), "leash": (True, False)},
    {"lead": (0.0, 1.0 / 120.0, 1.0 / 60.0)},
    {"hysteresis": (0.1, 0.2, 0.4)},
)
QUICK_STAGES: tuple[dict[str, tuple], ...] = ({"hold": (0.8, 0.9)},)


def _grid(base: dict[str, Any], stage: dict[str, tuple]) -> list[dict[str, Any]]:
    return [{**base, **dict(zip(stage, values))} for values in itertools.product(*stage.values())]


def _key(setting: dict[str, Any]) -> str:
    return json.dumps(setting, sort_keys=True)


def sweep(suite_name: str, tasks: list[str], seeds: int | None, workers: int | None,
          stages: tuple[dict[str, tuple], ...]) -> dict[str, Any]:
    """Per task: every setting tried with its hard J per dev seed, and the chosen setting."""
    suite = load_suite(suite_name)
    out: dict[str, Any] = {}
    for task in tasks:
        dev = list(suite.task(task).dev.seeds)[:seeds]
        tried: dict[str, dict[str, Any]] = {}
        best = dict(DEFAULT)
        for k, stage in enumerate(stages):
            todo = [s for s in _grid(best, stage) if _key(s) not in tried]
            # A job's run index tells the settings apart in the sorted records.
            jobs = [job_of(task, "greedy", s, i, seed, suite.name) for i, s in enumerate(todo) for seed in dev]
            recs = run_jobs(jobs, workers=workers, desc=f"greedy sweep, {task}, stage {k + 1}/{len(stages)}")
            for i, s in enumerate(todo):
                tried[_key(s)] = {"setting": s, "stage": k + 1, "J": [r["J_hard"] for r in recs if r["run"] == i]}
            best = min((tried[_key(s)] for s in _grid(best, stage)), key=lambda r: np.mean(r["J"]))["setting"]
        out[task] = {"dev_seeds": [dev[0], dev[-1]], "tried": list(tried.values()), "chosen": best}
    return out


def _fmt(setting: dict[str, Any]) -> str:
    return ", ".join(f"{k} {v:.4g}" if isinstance(v, float) else f"{k} {v}" for k, v in sorted(setting.items()))


def render(r: dict[str, Any]) -> str:
    """The docs table: per task, the default and chosen settings' dev J and the frozen settings."""
    suite = load_suite(r["suite"])
    lines = [f"{measured(r)}; dev seeds only, the test seeds are never played here.", "",
             "| task | dev seeds | settings tried | default J (mean ± s.e.) | chosen J | better on | chosen settings "
             "| frozen in the suite |", "|---|---|---|---|---|---|---|---|"]
    for task, t in r["tasks"].items():
        by = {_key(x["setting"]): np.array(x["J"]) for x in t["tried"]}
        d, c = by[_key(DEFAULT)], by[_key(t["chosen"])]
        frozen = suite.task(task).reference_kwargs.get("greedy")
        same = "yes" if frozen is not None and {**DEFAULT, **frozen} == t["chosen"] else f"no ({frozen})"
        lines.append(f"| {task} | {t['dev_seeds'][0]}–{t['dev_seeds'][1]} | {len(t['tried'])} | "
                     f"{d.mean():.2f} ± {d.std(ddof=1) / np.sqrt(d.size):.2f} | "
                     f"{c.mean():.2f} ± {c.std(ddof=1) / np.sqrt(c.size):.2f} | "
                     f"{int((c < d - 1e-9).sum())}/{c.size} | {_fmt(t['chosen'])} | {same} |")
    lines += ["", "Every setting tried, mean hard J on the dev seeds (stage 1: hold × leash, 2: lead, 3: hysteresis):",
              "",
              "| task | stage | settings | mean J |", "|---|---|---|---|"]
    for task, t in r["tasks"].items():
        for x in sorted(t["tried"], key=lambda x: (x["stage"], np.mean(x["J"]))):
            lines.append(f"| {task} | {x['stage']} | {_fmt(x['setting'])} | {np.mean(x['J']):.2f} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    """Sweep greedy's settings on the dev seeds and save the results."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--suite", default=DEFAULT_SUITE, help="benchmark suite")
    parser.add_argument("--seeds", type=int, default=None, help="first K dev seeds of each task (default: all)")
    parser.add_argument("--workers", type=int, default=None, help="worker processes (default: all cores)")
    add_output_args(parser, "bench_greedy", "two hold values on two dev seeds of small (CI)")
    args = parser.parse_args(argv)
    check_at_least(parser, {k: v for k, v in (("--seeds", args.seeds), ("--workers", args.workers)) if v is not None})
    suite = load_suite(args.suite)
    tasks = ["small"] if args.quick else list(suite.tasks)
    seeds = 2 if args.quick else args.seeds
    results = {**provenance("bench_greedy.py", sys.argv[1:] if argv is None else argv), "suite": suite.name,
               "tasks": sweep(suite.name, tasks, seeds, args.workers, QUICK_STAGES if args.quick else STAGES)}
    for task, t in results["tasks"].items():
        print(f"{task}: chosen {_fmt(t['chosen'])}")
    publish("bench_greedy", results, render(results), args.out, args.quick)


if __name__ == "__main__":
    main()
