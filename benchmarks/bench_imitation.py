"""The oracle as a teacher (issue 16): re-planning MPC against the open-loop plan, and imitation learners.

Run: ``python benchmarks/bench_imitation.py [--sections mpc,learners] [--mpc-seeds 3] [--every 30,90] [--quick]
[--out DIR]``.

``mpc``: ``oracle-mpc`` (re-plan every K steps from the env's state, ``OraclePolicy.replan``) on the first dev
seeds of ``random``; each run's reset is the ``oracle-fast`` plan, so the open-loop J (its planned J, equal to
the executed one to 1e-6) and the time to plan it come from the same run. ``--quick`` (CI): one seed of
``small``.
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

SECTIONS = ("mpc", "learners")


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
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    """Entry point: run the sections, save the results and the docs block."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sections", default=",".join(SECTIONS))
    parser.add_argument("--mpc-task", default="random")
    parser.add_argument("--mpc-seeds", type=int, default=3, help="first dev seeds of --mpc-task")
    parser.add_argument("--every", default="30,90", help="oracle-mpc re-plan intervals, steps")
    add_output_args(parser, "bench_imitation", "one seed of small per section (CI)")
    a = parser.parse_args(argv)
    argv_used = sys.argv[1:] if argv is None else argv
    sections = parse_sections(parser, a.sections, SECTIONS)
    every = [int(k) for k in a.every.split(",") if k]
    if not every or min(every) < 1 or a.mpc_seeds < 1:
        parser.error(f"--every={a.every!r} / --mpc-seeds={a.mpc_seeds} is invalid; accepted: integers >= 1")
    if a.quick:
        a.mpc_task, a.mpc_seeds, every = "small", 1, every[:1] if every[0] < 30 else [10]
    suite = load_suite()
    results: dict[str, Any] = {**provenance("bench_imitation.py", argv_used), "quick": a.quick, "suite": suite.name}
    saved = HERE / "results" / "bench_imitation.json"
    if a.out is None and not a.quick and saved.is_file():
        # The sections not run now stay as they were measured (each keeps its own command and date).
        old = json.loads(saved.read_text())
        results.update({s: old[s] for s in SECTIONS if s not in sections and s in old})
    if "mpc" in sections:
        dev = suite.seed_sets["dev"].first
        results["mpc"] = {**run_mpc(a.mpc_task, list(range(dev, dev + a.mpc_seeds)), every),
                          **provenance("bench_imitation.py", argv_used)}
    print(render(results))
    publish("bench_imitation", results, render(results), a.out, a.quick)


if __name__ == "__main__":
    main()
