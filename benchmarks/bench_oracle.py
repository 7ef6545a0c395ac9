"""Quality and speed of the oracles: paper scenario (free start), 20 random seeds (fixed start), scaling.

Run: ``python benchmarks/bench_oracle.py [--sections paper,ivp,random,scaling] [--seeds 20]
[--scaling 4,8,16] [--out DIR] [--quick]``. Times are wall seconds on this (shared) machine; each section
prints the load average when it starts. Every J is the env's executed return (hard counts unless
marked smooth); "planned" is the oracle's own prediction, computed with the same env functions.
``--quick`` (CI) runs every section on the two-agent ``small`` scenario with one seed and few iterations.
"""

from __future__ import annotations

import json
import math
import os
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from baselines.cli import UsageError, parse_args, run_cli
from baselines.evaluation.registry import make_policy
from baselines.evaluation.rollout import run_episode
from baselines.files import write_atomic
from baselines.policies.oracle import OraclePolicy
from baselines.policies.oracle_paper import OraclePaperPolicy
from pe_env import make_config

# Fewer iterations per continuation stage than the default, so 20 seeds fit a shared 2-core machine.
RANDOM_OPTIONS = {"starts": ("assign", "greedy"), "max_iter": 100, "stage_iter": 60}
SECTIONS = ("paper", "ivp", "random", "scaling")
IVP_RUNS = ((16, 20),)  # (n_starts, max_iter) of oracle-paper
# --quick shows that every section runs, in seconds: its numbers are not measurements.
QUICK = {"scenario": "small", "seeds": 1, "scaling": "2", "scaling_stage_cpu": 1.0, "ivp_runs": ((2, 2),)}


@dataclass
class BenchArgs:
    """Benchmark the oracle and oracle-paper policies."""

    sections: str = field(default="paper,ivp,random,scaling", metadata={"help": "comma-separated sections"})
    seeds: int = field(default=20, metadata={"help": "seeds 0..K-1 of the random scenario"})
    scaling: str = field(default="4,8,16", metadata={"help": "N = M values of the scaling table"})
    scaling_stage_cpu: float = field(default=20.0, metadata={"help": "IPOPT CPU-seconds cap per stage (scaling)"})
    out: str | None = field(default=None, metadata={"help": "directory for results.json"})
    quick: bool = field(default=False, metadata={"help": "every section on the small scenario, one seed (CI)"})


def _load() -> str:
    return "load average " + " ".join(f"{v:.2f}" for v in os.getloadavg())


def _row(cells: list, widths: list[int]) -> str:
    return "  ".join(f"{c:>{w}.3f}" if isinstance(c, float) else f"{str(c):>{w}}" for c, w in zip(cells, widths))


def _episode(cfg, policy, seed: int, free_start: bool) -> dict:
    t0 = time.perf_counter()
    rec, _ = run_episode(cfg, policy, seed, free_start=free_start)
    return {**rec.metrics(), "wall": time.perf_counter() - t0}


def paper(results: dict, scenario: str = "paper") -> None:
    print(f"\n## {scenario} scenario, free start ({_load()})")
    cfg = make_config(scenario)
    head = ["policy", "starts", "J_hard", "J_smooth", "planned_h", "stage1_sm", "EL_res", "iters", "wall_s"]
    widths = [13, 22, 8, 8, 9, 9, 8, 6, 7]
    print(_row(head, widths))
    for starts in (("assign",), ("assign", "greedy"), ("assign", "greedy", "random")):
        t0 = time.perf_counter()  # start-up included: the NLP is built inside this window
        m = _episode(cfg, OraclePolicy(starts=starts, progress=False), 0, True)
        m["wall"] = time.perf_counter() - t0
        results.setdefault("paper", []).append({"starts": list(starts), **m})
        print(_row(["oracle", "+".join(starts), m["J_hard"], m["J_smooth"], m["J_hard_planned"],
                    m["J_smooth_stage1"], m["el_residual"], m["ipopt_iterations"], m["wall"]], widths))
        print(f"    status: {m['solver_status']}; best: {m['best']}; compiled: {m['compiled']}")


def ivp(results: dict, scenario: str = "paper", runs: tuple[tuple[int, int], ...] = IVP_RUNS) -> None:
    print(f"\n## oracle-paper (IVP shooting), {scenario} scenario, free start ({_load()})")
    cfg = make_config(scenario)
    head = ["n_starts", "max_iter", "J_hard", "J_smooth", "planned_sm", "ivp_vmax", "track_err", "wall_s"]
    widths = [8, 8, 8, 8, 10, 8, 9, 7]
    print(_row(head, widths))
    for n_starts, max_iter in runs:
        m = _episode(cfg, OraclePaperPolicy(n_starts=n_starts, max_iter=max_iter, progress=False), 0, True)
        results.setdefault("ivp", []).append({"n_starts": n_starts, "max_iter": max_iter, **m})
        print(_row([n_starts, max_iter, m["J_hard"], m["J_smooth"], m["J_smooth_planned"], m["ivp_max_speed"],
                    m["tracking_error_max"], m["wall"]], widths))


def random_seeds(results: dict, seeds: int, scenario: str = "random") -> None:
    print(f"\n## {scenario} scenario, fixed start, seeds 0..{seeds - 1}, oracle {RANDOM_OPTIONS} ({_load()})")
    cfg = make_config(scenario)
    oracle = OraclePolicy(progress=False, **RANDOM_OPTIONS)
    others = {"greedy": make_policy("greedy"), "stationary": make_policy("stationary"),
              "random": make_policy("random")}
    widths = [5, 9, 9, 11, 9, 8, 7]
    print(_row(["seed", "oracle", "greedy", "stationary", "random", "o/g", "wall_s"], widths))
    rows = []
    for seed in range(seeds):
        m = _episode(cfg, oracle, seed, False)
        j = {name: _episode(cfg, pol, seed, False)["J_hard"] for name, pol in others.items()}
        row = {"seed": seed, "oracle": m["J_hard"], **j, "wall": m["wall"], "planned": m["J_hard_planned"],
               "best": m["best"], "status": m["solver_status"]}
        rows.append(row)
        print(_row([seed, row["oracle"], j["greedy"], j["stationary"], j["random"], row["oracle"] / j["greedy"],
                    row["wall"]], widths))
    mean = {k: float(np.mean([r[k] for r in rows])) for k in ("oracle", "greedy", "stationary", "random", "wall")}
    worse = sum(r["oracle"] > r["greedy"] + 1e-9 for r in rows)
    print(_row(["mean", mean["oracle"], mean["greedy"], mean["stationary"], mean["random"],
                mean["oracle"] / mean["greedy"], mean["wall"]], widths))
    print(f"oracle worse than greedy on {worse}/{seeds} seeds; mean ratio {mean['oracle'] / mean['greedy']:.3f}; "
          f"max |executed - planned| / planned = "
          f"{max(abs(r['oracle'] - r['planned']) / r['planned'] for r in rows):.2e}")
    results["random"] = {"rows": rows, "mean": mean, "worse_than_greedy": worse}


def scaling(results: dict, sizes: list[int], stage_cpu: float, scenario: str = "random") -> None:
    print(f"\n## Scaling, random targets, fixed start seed 0, starts assign + greedy, "
          f"stage CPU cap {stage_cpu:g} s ({_load()})")
    widths = [4, 3, 6, 8, 8, 9, 6, 7, 24]
    print(_row(["N=M", "P", "L_km", "J_hard", "greedy", "planned", "iters", "wall_s", "status"], widths))
    for n in sizes:
        p = 2 if n <= 8 else 4
        L = 4.0 * math.sqrt(n / 4)  # area per agent of the paper's game, as in the "large" scenario
        cfg = make_config(scenario, n_agents=n, n_targets=n, n_observers=p, workspace_size=L,
                          observer_path_radius=0.75 * L, observer_range=0.75 * L)
        t0 = time.perf_counter()
        pol = OraclePolicy(progress=True, ipopt_options={"max_cpu_time": stage_cpu})
        m = _episode(cfg, pol, 0, False)
        m["wall"] = time.perf_counter() - t0
        g = _episode(cfg, make_policy("greedy"), 0, False)["J_hard"]
        results.setdefault("scaling", []).append({"n": n, "p": p, "L": L, "greedy": g, **m})
        print(_row([n, p, L, m["J_hard"], g, m["J_hard_planned"], m["ipopt_iterations"], m["wall"],
                    m["solver_status"][:24]], widths))


def main(argv: list[str] | None = None) -> None:
    args = parse_args(BenchArgs, argv)
    sections = args.sections.split(",")
    bad = [s for s in sections if s not in SECTIONS]
    if bad:
        raise UsageError(f"--sections={args.sections!r} names unknown sections {bad}; accepted: a comma-separated "
                         f"subset of {','.join(SECTIONS)}")
    if args.quick:
        args.seeds, args.scaling, args.scaling_stage_cpu = QUICK["seeds"], QUICK["scaling"], QUICK["scaling_stage_cpu"]
    scenario = QUICK["scenario"] if args.quick else None
    results: dict = {}
    if "paper" in sections:
        paper(results, scenario or "paper")
    if "ivp" in sections:
        ivp(results, scenario or "paper", QUICK["ivp_runs"] if args.quick else IVP_RUNS)
    if "random" in sections:
        random_seeds(results, args.seeds, scenario or "random")
    if "scaling" in sections:
        scaling(results, [int(s) for s in args.scaling.split(",")], args.scaling_stage_cpu, scenario or "random")
    if args.out:
        write_atomic(Path(args.out) / "results.json", json.dumps(results, indent=2, default=str))


if __name__ == "__main__":
    run_cli("bench_oracle.py", main)
