"""Leaderboard evaluation cost: references, one learned method's runs, the oracle references, Ray's start-up.

Run: ``python benchmarks/bench_leaderboard.py [--workers K] [--models RUN ...] [--sections ...] [--quick] [--out DIR]``.
Wall times of whole evaluations over the suite's test seeds on this machine, with ``--workers`` local
processes (default: all cores):

- ``references``: every non-oracle reference policy on every task and test seed (target ≤ 5 min);
- ``learned``: one learned method's runs (``--models``, default the shipped PPO entry's five) on its
  tasks (target ≤ 10 min);
- ``oracle``: the oracle references' cost, read from the shipped references file (they are not re-run);
- ``ray``: Ray's start-up (``ray.init`` and a first task) and the same jobs on Ray and on processes.

``--quick`` (CI) plays one seed of the ``small`` task and one run, and skips no section. Results go to
``benchmarks/results/bench_leaderboard.json`` and the table in ``docs/results.md``; ``--out DIR`` writes
``DIR/bench_leaderboard.json`` only.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from report import add_output_args, check_at_least, parse_sections, provenance, publish  # noqa: E402

from baselines.leaderboard.jobs import job_of, run_jobs  # noqa: E402
from baselines.leaderboard.references import load_references, reference_jobs  # noqa: E402
from baselines.leaderboard.suite import load_suite  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
SECTIONS = ("references", "learned", "oracle", "ray")
SHIPPED_PPO = ROOT / "leaderboard" / "models" / "ppo"


def bench_references(workers: int, seeds: int | None, tasks: list[str] | None) -> dict:
    suite = load_suite()
    policies = [p for p in suite.references if p != "oracle"]
    jobs = reference_jobs(suite, tasks=tasks, policies=policies, seeds=seeds)
    t0 = time.perf_counter()
    run_jobs(jobs, workers=workers, desc="non-oracle references")
    return {"episodes": len(jobs), "wall_s": time.perf_counter() - t0, "policies": policies, "target_s": 300}


def bench_learned(workers: int, models: list[str], seeds: int | None, tasks: list[str] | None) -> dict:
    suite = load_suite()
    jobs = []
    for run, model in enumerate(models):
        for task in tasks or suite.tasks:
            path = Path(model) / task
            if not path.is_dir():
                continue
            jobs += [job_of(task, "ppo", {"model": str(path)}, run, s, suite.name)
                     for s in list(suite.task(task).test.seeds)[:seeds]]
    t0 = time.perf_counter()
    run_jobs(jobs, workers=workers, desc="learned runs")
    return {"runs": len(models), "episodes": len(jobs), "wall_s": time.perf_counter() - t0, "target_s": 600}


def bench_oracle() -> dict:
    suite = load_suite()
    refs = load_references(suite)
    out = {}
    for task in suite.tasks:
        recs = refs["policies"]["oracle"][task]
        out[task] = {"episodes": len(recs), "cpu_s": refs["wall_s"]["oracle"][task],
                     "per_episode_s": refs["wall_s"]["oracle"][task] / len(recs)}
    return out


def bench_ray(workers: int, seeds: int) -> dict:
    import ray

    suite = load_suite()
    jobs = [job_of("small", "greedy", {}, 0, s, suite.name) for s in list(suite.task("small").test.seeds)[:seeds]]
    t0 = time.perf_counter()
    ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False)
    ray.get(ray.remote(lambda: 0).remote())
    start = time.perf_counter() - t0
    t0 = time.perf_counter()
    run_jobs(jobs, workers=workers, backend="ray", desc="ray, cold workers")
    cold = time.perf_counter() - t0
    t0 = time.perf_counter()
    run_jobs(jobs, workers=workers, backend="ray", desc="ray, warm workers")
    warm = time.perf_counter() - t0
    ray.shutdown()
    t0 = time.perf_counter()
    run_jobs(jobs, workers=workers, desc="processes")
    return {"startup_s": start, "jobs": len(jobs), "ray_cold_s": cold, "ray_warm_s": warm,
            "process_s": time.perf_counter() - t0,
            "ray_version": ray.__version__}


def render(r: dict) -> str:
    """The docs table of a results dict."""
    lines = [f"Measured {r['date']} on {r['machine']}, `{r['command']}` ({r['workers']} worker processes):", "",
             "| what | episodes | wall time | target |", "|---|---|---|---|"]
    if "references" in r:
        x = r["references"]
        lines.append(f"| non-oracle references ({', '.join(x['policies'])}), every task and test seed | "
                     f"{x['episodes']} | {x['wall_s']:.0f} s | ≤ {x['target_s']} s |")
    if "learned" in r:
        x = r["learned"]
        lines.append(f"| one learned method (PPO), {x['runs']} runs on its tasks | {x['episodes']} | "
                     f"{x['wall_s']:.0f} s | ≤ {x['target_s']} s |")
    if "oracle" in r:
        for task, x in r["oracle"].items():
            lines.append(f"| oracle references, {task} (per-episode wall times summed, from the references file) | "
                         f"{x['episodes']} | {x['cpu_s']:.0f} s ({x['per_episode_s']:.1f} s per episode) | – |")
    if "ray" in r:
        x = r["ray"]
        lines.append(f"| Ray {x['ray_version']} start-up (`ray.init` + first task) | – | {x['startup_s']:.1f} s | – |")
        lines.append(f"| greedy on `small`: Ray, first call (workers start) / Ray, again / processes | {x['jobs']} | "
                     f"{x['ray_cold_s']:.1f} s / {x['ray_warm_s']:.1f} s / {x['process_s']:.1f} s | – |")
    if "oracle" in r:
        lines += ["", "The oracle references ran once, with 2 workers while PPO training shared the two cores, so "
                  "their times are upper bounds; they are not re-run by this script."]
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    parser.add_argument("--models", action="append", default=None, help="a learned method's run directories")
    parser.add_argument("--sections", default=",".join(SECTIONS), help=f"comma-separated subset of {SECTIONS}")
    add_output_args(parser, "bench_leaderboard", quick="one seed of the small task, one run (CI)")
    a = parser.parse_args()
    sections = parse_sections(parser, a.sections, SECTIONS)
    check_at_least(parser, {"--workers": a.workers})
    seeds, tasks = (1, ["small"]) if a.quick else (None, None)
    models = a.models or sorted(str(p) for p in SHIPPED_PPO.glob("seed*") if p.is_dir())
    if a.quick:
        models = models[:1]
    results = {**provenance("bench_leaderboard.py", sys.argv[1:]), "workers": a.workers, "quick": a.quick}
    if "references" in sections:
        results["references"] = bench_references(a.workers, seeds, tasks)
    if "learned" in sections:
        if not models:
            parser.error(f"no learned runs: pass --models or ship {SHIPPED_PPO}")
        results["learned"] = bench_learned(a.workers, models, seeds, tasks)
    if "oracle" in sections:
        results["oracle"] = bench_oracle()
    if "ray" in sections:
        results["ray"] = bench_ray(a.workers, 4 if a.quick else 40)
    table = render(results)
    print(table)
    publish("bench_leaderboard", results, table, a.out, a.quick)


if __name__ == "__main__":
    main()
