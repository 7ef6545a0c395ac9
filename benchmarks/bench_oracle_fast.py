"""The fast oracle (``oracle-fast``) beside the default ``OraclePolicy``, measured in one process run.

Run: ``python benchmarks/bench_oracle_fast.py [--sections profile,random,paper,workers,large,arena]
[--seeds 50] [--old-seeds 3] [--quick] [--out DIR]``. Sections:

- ``profile``: one ``random`` episode (test seed 20000) with each oracle, where its time goes;
- ``random``: ``random`` test seeds 20000.. with the fast oracle (J against the shipped pe-bench-v1
  references of the default oracle and greedy on the same seeds), and the default oracle re-run on
  the first ``--old-seeds`` of them beside it for the time ratio;
- ``paper``: the paper's free-start problem, each oracle built and solved from scratch (start-up
  included, compiled libraries cached);
- ``workers``: the fast oracle with ``workers`` = 1 and 2 on one ``random`` seed (same plan);
- ``large``: N = M = 16, P = 4, seeds 0–4, the fast oracle with ``LARGE`` against greedy;
- ``arena``: the paper's problem with the arena widened to 8 km, then also without the speed limit
  and on a twice finer grid (the SPEC reference's looser problem);
- ``scaling``: N = M = 4, 8, 16, 32 (P = 2, 2, 4, 4, L = 4 sqrt(N / 4) km, S = R = 0.75 L, seed 0),
  the fast oracle (``LARGE_SETTINGS`` from N = 16, -O0 at N = 8) against greedy.

Times are wall seconds on this shared machine (one core per episode unless ``workers``); every J is
the env's executed hard return. Results go to ``benchmarks/results/bench_oracle_fast.json`` and the
``bench:bench_oracle_fast`` block of ``docs/results.md``; ``--out DIR`` writes ``DIR`` only.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from report import check_at_least, parse_sections, provenance, publish  # noqa: E402

from baselines.evaluation.registry import make_policy  # noqa: E402
from baselines.evaluation.rollout import run_episode  # noqa: E402
from baselines.policies.oracle import LARGE_SETTINGS, FastOraclePolicy, OraclePolicy  # noqa: E402
from pe_env import make_config  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
SECTIONS = ("profile", "random", "paper", "workers", "large", "arena", "scaling")
# The default oracle as the pe-bench-v1 suite runs it (its references were made with these).
OLD = {"threads": 1, "progress": False}
FAST = {"progress": False}
LARGE = {"progress": False, **LARGE_SETTINGS}
_KEEP = ("J_hard", "J_hard_planned", "J_smooth", "el_residual", "ipopt_iterations", "best", "solver_status",
         "build_s", "ipopt_s", "eval_nlp_hess_l_s", "eval_nlp_grad_f_s", "eval_nlp_f_s", "compiled")


def _references() -> dict[str, dict[int, float]]:
    refs = json.loads((ROOT / "baselines/leaderboard/references/pe-bench-v1.json").read_text())["policies"]
    return {p: {r["seed"]: r["J_hard"] for r in refs[p]["random"]} for p in ("oracle", "greedy")}


def _episode(cfg, make, seed: int, free_start: bool = False) -> dict[str, Any]:
    """One episode of the policy ``make()``, wall time from that call on (an NLP built there included)."""
    t0 = time.perf_counter()
    pol = make()
    rec, _ = run_episode(cfg, pol, seed, free_start=free_start)
    m = rec.metrics()
    out = {k: m[k] for k in _KEEP if k in m}
    out["wall_s"] = time.perf_counter() - t0
    return out


def bench_profile(quick: bool) -> dict:
    cfg = make_config("small" if quick else "random")
    return {"seed": 20000, "old": _episode(cfg, lambda: OraclePolicy(**OLD), 20000),
            "fast": _episode(cfg, lambda: FastOraclePolicy(**FAST), 20000)}


def bench_random(seeds: int, old_seeds: int, quick: bool) -> dict:
    cfg = make_config("small" if quick else "random")
    refs = _references() if not quick else {"oracle": {}, "greedy": {}}
    fast = FastOraclePolicy(**FAST)
    greedy = make_policy("greedy")
    rows = []
    for k, seed in enumerate(range(20000, 20000 + seeds)):
        row = {"seed": seed, "fast": _episode(cfg, lambda: fast, seed)}
        row["greedy"] = refs["greedy"].get(seed) or run_episode(cfg, greedy, seed)[0].metrics()["J_hard"]
        row["old_shipped"] = refs["oracle"].get(seed)
        if k < old_seeds:
            row["old"] = _episode(cfg, lambda: OraclePolicy(**OLD), seed)
        rows.append(row)
        print(f"seed {seed}: fast {row['fast']['J_hard']:.3f} ({row['fast']['wall_s']:.1f} s), greedy "
              f"{row['greedy']:.3f}, old {row.get('old', {}).get('J_hard', row['old_shipped'])}", flush=True)
    fast_j = np.array([r["fast"]["J_hard"] for r in rows])
    greedy_j = np.array([r["greedy"] for r in rows])
    old_rows = [r for r in rows if "old" in r]
    out = {"rows": rows, "n": len(rows), "fast_mean": float(fast_j.mean()), "greedy_mean": float(greedy_j.mean()),
           "fast_vs_greedy": float(fast_j.mean() / greedy_j.mean()),
           "worse_than_greedy": int(np.sum(fast_j > greedy_j + 1e-9)),
           "fast_wall_mean": float(np.mean([r["fast"]["wall_s"] for r in rows])),
           "max_planned_gap": float(max(abs(r["fast"]["J_hard"] - r["fast"]["J_hard_planned"]) for r in rows))}
    if all(r["old_shipped"] is not None for r in rows):
        out["old_shipped_mean"] = float(np.mean([r["old_shipped"] for r in rows]))
    if old_rows:
        old_w = np.array([r["old"]["wall_s"] for r in old_rows])
        new_w = np.array([r["fast"]["wall_s"] for r in old_rows])
        out.update({"paired_n": len(old_rows), "paired_old_wall": float(old_w.mean()),
                    "paired_fast_wall": float(new_w.mean()), "paired_ratio": float(old_w.sum() / new_w.sum())})
    return out


def bench_paper(quick: bool) -> dict:
    cfg = make_config("small" if quick else "paper")
    pool = FastOraclePolicy(**FAST, workers=2)
    try:
        return {"old": _episode(cfg, lambda: OraclePolicy(**OLD), 0, True),
                "fast": _episode(cfg, lambda: FastOraclePolicy(**FAST), 0, True),
                "fast_workers2": _episode(cfg, lambda: pool, 0, True)}
    finally:
        pool.close()


def bench_workers(quick: bool) -> dict:
    cfg = make_config("small" if quick else "random")
    plans, out = {}, {}
    for k in (1, 2):
        pol = FastOraclePolicy(**FAST, workers=k)
        out[f"workers{k}"] = _episode(cfg, lambda: pol, 20000)  # noqa: B023 (called at once)
        plans[k] = pol.plan
        pol.close()
    out["same_plan"] = bool(np.array_equal(plans[1], plans[2]))
    return out


def bench_large(quick: bool) -> dict:
    kw = {"tf": 0.05} if quick else {}
    cfg = make_config("large", **kw)
    # Quick: CasADi's VM, no compile (a CI machine starts with an empty cache).
    settings = {**LARGE, "max_iter": 2, "stage_iter": 1, "compiled": False} if quick else LARGE
    fast = FastOraclePolicy(**settings)  # one policy for every seed: seed 0's wall time includes the NLP build
    rows = []
    for seed in range(1 if quick else 5):
        g = run_episode(cfg, make_policy("greedy"), seed)[0].metrics()["J_hard"]
        row = {"seed": seed, "greedy": g, "fast": _episode(cfg, lambda: fast, seed)}
        rows.append(row)
        print(f"large seed {seed}: fast {row['fast']['J_hard']:.2f} greedy {g:.2f} ({row['fast']['wall_s']:.1f} s)",
              flush=True)
    ratio = [r["fast"]["J_hard"] / r["greedy"] for r in rows]
    return {"rows": rows, "settings": {k: v for k, v in settings.items() if k != "progress"},
            "ratio_mean": float(np.mean(ratio)), "ratio_max": float(np.max(ratio)),
            "wall_max": float(max(r["fast"]["wall_s"] for r in rows))}


ARENA_CASES = {"env arena (4 km)": {}, "arena 8 km": {"arena_size": 8.0},
               "arena 8 km, no speed limit": {"arena_size": 8.0, "max_speed": 1000.0},
               "arena 8 km, no speed limit, dt / 2": {"arena_size": 8.0, "max_speed": 1000.0, "dt": 1.0 / 720}}


def bench_arena(quick: bool) -> dict:
    base = "small" if quick else "paper"
    out = {}
    for name, kw in list(ARENA_CASES.items())[:2] if quick else ARENA_CASES.items():
        cfg = make_config(base, **kw)
        out[name] = {"config": kw, **_episode(cfg, lambda: FastOraclePolicy(**FAST), 0, True)}
        print(f"{name}: {out[name]['J_hard']:.2f} ({out[name]['wall_s']:.1f} s)", flush=True)
    return out


def bench_scaling(quick: bool) -> dict:
    rows = []
    for n in (2,) if quick else (4, 8, 16, 32):
        p, L = (2 if n <= 8 else 4), 4.0 * math.sqrt(n / 4)
        cfg = make_config("random", n_agents=n, n_targets=n, n_observers=p, workspace_size=L,
                          observer_path_radius=0.75 * L, observer_range=0.75 * L)
        # -O3 only where its compile is short (N = 4); from LARGE_AGENTS (16) the policy's large="auto"
        # adds LARGE_SETTINGS (the coarse Hessian, -O0) itself.
        settings = {**FAST, **({} if n <= 4 else {"opt_level": 0})}
        g = run_episode(cfg, make_policy("greedy"), 0)[0].metrics()["J_hard"]
        row = {"n": n, "p": p, "L": L, "greedy": g,
               "fast": _episode(cfg, lambda s=settings: FastOraclePolicy(**s), 0)}
        rows.append(row)
        print(f"N={n}: fast {row['fast']['J_hard']:.2f} greedy {g:.2f} ({row['fast']['wall_s']:.1f} s)", flush=True)
    return {"rows": rows}


def _cell(x: Any, fmt: str = ".2f") -> str:
    return "–" if x is None else format(x, fmt)


def render(r: dict) -> str:
    """The docs tables of a results dict."""
    lines = [f"Measured {r['date']} on {r['machine']}, load average {r['load_average'][0]} at the start, "
             f"`{r['command']}`; one core per episode unless marked, compiled libraries already cached.", ""]
    prof = r.get("profile")
    if prof:
        lines += ["One `random` episode (test seed 20000), where the time goes (seconds):", "",
                  "| oracle | J hard | IPOPT iterations | wall | NLP build | in IPOPT | Hessian evals | "
                  "gradient evals | objective evals | EL residual |", "|---|---|---|---|---|---|---|---|---|---|"]
        for name in ("old", "fast"):
            m = prof[name]
            lines.append(f"| {'default `OraclePolicy`' if name == 'old' else '`oracle-fast`'} | {m['J_hard']:.2f} | "
                         f"{m['ipopt_iterations']} | {m['wall_s']:.1f} | {m['build_s']:.1f} | {m['ipopt_s']:.1f} | "
                         f"{m.get('eval_nlp_hess_l_s', 0):.1f} | {m.get('eval_nlp_grad_f_s', 0):.1f} | "
                         f"{m.get('eval_nlp_f_s', 0):.1f} | {m['el_residual']:.1e} |")
        lines.append("")
    rnd = r.get("random")
    if rnd:
        lines += [f"`random`, fixed start, test seeds 20000–{20000 + rnd['n'] - 1}:", "",
                  "| | `oracle-fast` | default oracle (shipped references) | greedy |", "|---|---|---|---|",
                  f"| mean J hard | **{rnd['fast_mean']:.2f}** ({rnd['fast_vs_greedy']:.3f} × greedy) | "
                  f"{_cell(rnd.get('old_shipped_mean'))} | {rnd['greedy_mean']:.2f} |",
                  f"| seeds worse than greedy | {rnd['worse_than_greedy']} / {rnd['n']} | | |",
                  f"| mean wall s per episode | {rnd['fast_wall_mean']:.1f} | | |", ""]
        if "paired_n" in rnd:
            lines += [f"Side by side on the first {rnd['paired_n']} seeds (same process): default oracle "
                      f"{rnd['paired_old_wall']:.1f} s, `oracle-fast` {rnd['paired_fast_wall']:.1f} s per episode, "
                      f"**{rnd['paired_ratio']:.1f}×** faster. Executed J equals planned J to "
                      f"{rnd['max_planned_gap']:.1e}.", ""]
    pap = r.get("paper")
    if pap:
        lines += ["Paper scenario, free start, built and solved from scratch (start-up included):", "",
                  "| oracle | J hard | IPOPT iterations | wall s |", "|---|---|---|---|"]
        for name, label in (("old", "default `OraclePolicy`"), ("fast", "`oracle-fast`"),
                            ("fast_workers2", "`oracle-fast`, `workers=2`")):
            m = pap[name]
            lines.append(f"| {label} | {m['J_hard']:.2f} | {m['ipopt_iterations']} | {m['wall_s']:.1f} |")
        lines.append("")
    wk = r.get("workers")
    if wk:
        lines += [f"`workers`: one `random` episode (seed 20000), `oracle-fast` with 1 / 2 processes: "
                  f"{wk['workers1']['wall_s']:.1f} s / {wk['workers2']['wall_s']:.1f} s (worker start-up included), "
                  f"same plan: {wk['same_plan']}.", ""]
    lg = r.get("large")
    if lg:
        lines += [f"`large` (N = M = 16, P = 4), fixed start, `oracle-fast` with "
                  f"`{json.dumps(lg['settings'], sort_keys=True)}`:", "",
                  "| seed | greedy | `oracle-fast` | × greedy | wall s | IPOPT iterations |",
                  "|---|---|---|---|---|---|"]
        for row in lg["rows"]:
            m = row["fast"]
            lines.append(f"| {row['seed']} | {row['greedy']:.2f} | {m['J_hard']:.2f} | "
                         f"{m['J_hard'] / row['greedy']:.3f} | {m['wall_s']:.1f} | {m['ipopt_iterations']} |")
        lines += ["", f"Mean {lg['ratio_mean']:.3f} × greedy (worst seed {lg['ratio_max']:.3f}), slowest episode "
                  f"{lg['wall_max']:.1f} s.", ""]
    ar = r.get("arena")
    if ar:
        lines += ["Paper scenario, free start, `oracle-fast` on looser problems (the SPEC's reference: no arena, "
                  "no speed limit, 400 steps):", "", "| problem | J hard | wall s |", "|---|---|---|"]
        for name in (n for n in ARENA_CASES if n in ar):  # the results file's keys are sorted
            m = ar[name]
            lines.append(f"| {name} | {m['J_hard']:.2f} | {m['wall_s']:.1f} |")
        lines.append("")
    sc = r.get("scaling")
    if sc:
        lines += ["Scaling, `random` targets, fixed start, seed 0 (wall time includes building the NLP, and "
                  "compiling it where its library was not cached yet):", "",
                  "| N = M | P | L km | greedy | `oracle-fast` | × greedy | NLP build s | wall s | IPOPT iterations |",
                  "|---|---|---|---|---|---|---|---|---|"]
        for row in sc["rows"]:
            m = row["fast"]
            lines.append(f"| {row['n']} | {row['p']} | {row['L']:.2f} | {row['greedy']:.2f} | {m['J_hard']:.2f} | "
                         f"{m['J_hard'] / row['greedy']:.3f} | {m['build_s']:.1f} | {m['wall_s']:.1f} | "
                         f"{m['ipopt_iterations']} |")
    return "\n".join(lines).rstrip()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sections", default=",".join(SECTIONS), help=f"comma-separated subset of {SECTIONS}")
    parser.add_argument("--seeds", type=int, default=50, help="random test seeds for the fast oracle")
    parser.add_argument("--old-seeds", type=int, default=3, help="of those, re-run with the default oracle")
    parser.add_argument("--quick", action="store_true", help="the small game, one or two seeds (CI)")
    parser.add_argument("--out", default=None, help="directory for bench_oracle_fast.json (default: "
                        "benchmarks/results and the docs' table)")
    a = parser.parse_args()
    sections = parse_sections(parser, a.sections, SECTIONS)
    check_at_least(parser, {"--seeds": a.seeds})
    check_at_least(parser, {"--old-seeds": a.old_seeds}, 0)
    seeds, old_seeds = (2, 1) if a.quick else (a.seeds, min(a.old_seeds, a.seeds))
    results: dict[str, Any] = {**provenance("bench_oracle_fast.py", sys.argv[1:]), "quick": a.quick}
    for name in sections:
        print(f"## {name}", flush=True)
        if name == "random":
            results[name] = bench_random(seeds, old_seeds, a.quick)
        else:
            results[name] = globals()[f"bench_{name}"](a.quick)
    table = render(results)
    print(table)
    publish("bench_oracle_fast", results, table, a.out, a.quick)


if __name__ == "__main__":
    main()
