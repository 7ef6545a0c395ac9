"""Env-steps per second with random actions: our ParallelEnv and batched env vs MPE2's simple_tag_v4.

Run: ``python benchmarks/bench_env.py [--seconds 3] [--rounds 3] [--quick] [--out DIR]``. Every
measurement runs in this one process, interleaved over rounds; the best round of each is reported (the
machine is shared and noisy). Rates are per CPU second of this process (numpy runs single-threaded
here: OPENBLAS/OMP threads are not used by elementwise ufuncs).
Peak memory of the B = 1024 batched env is measured with tracemalloc (numpy reports its buffers).
Each configuration runs twice, in two child processes: with glibc's default allocator settings and with
its trim/mmap thresholds raised (see TUNED_MALLOC); peer and pe_env share the process in both.

The B sweep (``--sweep``, default 16 … 4096) steps the torch batched env (``pe_env.batched_torch``, float64 and
float32, torch on one thread as numpy) beside the numpy batched env at each B, on the paper's game, in the same
processes after the cases above (torch is imported only then, so those cases run as without it). Its rates are
per CPU second too; on a CUDA device (when torch sees one) per wall second, synchronised after every step;
without one that column says so.

Results go to ``benchmarks/results/bench_env.json`` and the tables in ``docs/results.md``; ``--out DIR``
writes ``DIR/bench_env.json`` only. ``--quick`` (CI) measures each case for a fraction of a second, and sweeps
B = 16, 1024.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import resource
import subprocess
import sys
import time
import tracemalloc
from collections.abc import Callable
from importlib.metadata import version
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from report import add_output_args, measured, provenance, publish  # noqa: E402

import pe_env  # noqa: E402

PEER = "MPE2 simple_tag_v4 (peer)"
# The guide's targets, as multiples of the peer's rate.
TARGETS = {"pe_env ParallelEnv, paper": 4, "pe_env batched B=1024, paper": 100}
SWEEP, QUICK_SWEEP = "16,64,256,1024,4096", "16,1024"
# The sweep's columns: the numpy batched env, then the torch one per dtype and device (issue 40's target: the torch
# env on the CPU at least as fast as numpy's from B = 1024 up).
NUMPY, TORCH_CPU, GPU = "numpy", ("torch float64 CPU", "torch float32 CPU"), ("torch float64 GPU", "torch float32 GPU")
TORCH_TARGET_B = 1024

def _rate(step: Callable[[], int], seconds: float, clock: Callable[[], float] = time.process_time) -> float:
    """Env-steps per second of ``clock`` of repeated ``step()`` calls (each returns the env-steps it made).

    CPU time of this process by default, not wall time: other jobs on the shared machine then distort the
    ratios less. Everything on the CPU here is single-threaded.
    """
    n, t0 = 0, clock()
    while clock() - t0 < seconds:
        n += step()
    return n / (clock() - t0)


def parallel_stepper(scenario: str) -> Callable[[], int]:
    env = pe_env.parallel_env(scenario)
    rng = np.random.default_rng(0)
    env.reset(seed=0)

    def step() -> int:
        if not env.agents:
            env.reset()
        acts = rng.uniform(-1, 1, size=(len(env.agents), 2)).astype(np.float32)
        env.step(dict(zip(env.agents, acts)))
        return 1

    return step


def batched_stepper(scenario: str, num_envs: int, smooth_infos: bool = True) -> Callable[[], int]:
    cfg = pe_env.make_config(scenario)
    env = pe_env.BatchedPursuitEvasion(cfg, num_envs, smooth_infos=smooth_infos)
    rng = np.random.default_rng(0)
    env.reset(seed=0)
    state = {"done": False}

    def step() -> int:
        if state["done"]:
            env.reset()
        acts = rng.uniform(-1, 1, size=(num_envs, cfg.n_agents, 2))
        state["done"] = env.step(acts)[2].all()
        return num_envs

    return step


def torch_batched_stepper(scenario: str, num_envs: int, dtype: str, device: str) -> Callable[[], int]:
    """Random actions through ``TorchBatchedPursuitEvasion`` (drawn on the device).

    The episode's end is read from the step's truncation flags, as ``batched_stepper`` does; on a GPU that read
    waits for the step, so a wall-clock rate times whole steps.
    """
    import torch

    env = pe_env.torch_batched_env(scenario, num_envs, device=device, dtype=getattr(torch, dtype))
    cfg = env.config
    gen = torch.Generator(device).manual_seed(0)
    env.reset(seed=0)
    state = {"done": False}

    def step() -> int:
        if state["done"]:
            env.reset()
        acts = torch.rand(num_envs, cfg.n_agents, 2, generator=gen, device=device, dtype=env.dtype) * 2 - 1
        state["done"] = bool(env.step(acts)[2].all())
        return num_envs

    return step


def mpe_stepper() -> Callable[[], int]:
    # simple_tag_v4 takes v3's arguments; what it adds (partial observability, curriculum) is off by default.
    from mpe2 import simple_tag_v4

    env = simple_tag_v4.parallel_env(num_good=1, num_adversaries=3, num_obstacles=2, continuous_actions=True)
    rng = np.random.default_rng(0)
    env.reset(seed=0)

    def step() -> int:
        if not env.agents:
            env.reset()
        env.step({a: rng.uniform(0, 1, size=env.action_space(a).shape).astype(np.float32) for a in env.agents})
        return 1

    return step


def batched_peak_mb(scenario: str, num_envs: int, steps: int = 50) -> float:
    """Peak traced memory (MB) of building, resetting and stepping the batched env."""
    tracemalloc.start()
    step = batched_stepper(scenario, num_envs)
    for _ in range(steps):
        step()
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    return peak / 2**20


# glibc returns freed heap tops to the OS above a dynamic threshold (about 2 × the largest array freed),
# so a batched step's megabyte-sized temporaries are page-faulted in again at every step. Raising the
# thresholds keeps that memory mapped; it changes nothing else and applies to the peer alike.
TUNED_MALLOC = {"MALLOC_MMAP_THRESHOLD_": str(256 * 2**20), "MALLOC_TRIM_THRESHOLD_": str(1024 * 2**20)}
MALLOC_ENV = {"glibc defaults": {}, "tuned malloc": TUNED_MALLOC}
LABELS = tuple(MALLOC_ENV)


def measure(seconds: float, rounds: int, peak_steps: int, sweep: list[int]) -> dict[str, Any]:
    """Best env-steps per CPU second of every case, interleaved over rounds, in this process; then the B sweep."""
    cases = {
        PEER: mpe_stepper(),
        "pe_env ParallelEnv, paper": parallel_stepper("paper"),
        "pe_env batched B=1, paper": batched_stepper("paper", 1),
        "pe_env batched B=64, paper": batched_stepper("paper", 64),
        "pe_env batched B=1024, paper": batched_stepper("paper", 1024),
        "pe_env batched B=1024, smooth_infos=False": batched_stepper("paper", 1024, smooth_infos=False),
    }
    best = dict.fromkeys(cases, 0.0)
    for _ in range(rounds):
        for name, step in cases.items():
            best[name] = max(best[name], _rate(step, seconds))
    best["peak_mb"] = batched_peak_mb("paper", 1024, peak_steps)
    best["max_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    best["sweep"] = measure_sweep(seconds, rounds, sweep)
    return best


def gpu_status() -> str | None:
    """None when torch sees a CUDA device, else why the sweep's GPU column is skipped."""
    import torch

    return None if torch.cuda.is_available() else "skipped: no CUDA device (torch.cuda.is_available() is False)"


def measure_sweep(seconds: float, rounds: int, sweep: list[int]) -> dict[str, dict[str, float]]:
    """{B: {column: best env-steps per second}}: the numpy and torch batched envs on ``paper``, interleaved."""
    import torch

    torch.set_num_threads(1)  # as numpy's ufuncs
    columns: dict[str, tuple[str, str | None, Callable[[], float]]] = {NUMPY: ("numpy", None, time.process_time)}
    dtypes = ("float64", "float32")
    columns.update({name: ("cpu", dtype, time.process_time) for name, dtype in zip(TORCH_CPU, dtypes)})
    if gpu_status() is None:
        columns.update({name: ("cuda", dtype, time.perf_counter) for name, dtype in zip(GPU, dtypes)})
    cases = {(b, name): (batched_stepper("paper", b) if kind == "numpy" else
                         torch_batched_stepper("paper", b, dtype, kind), clock)
             for b in sweep for name, (kind, dtype, clock) in columns.items()}
    best = {str(b): dict.fromkeys(columns, 0.0) for b in sweep}
    for _ in range(rounds):
        for (b, name), (step, clock) in cases.items():
            best[str(b)][name] = max(best[str(b)][name], _rate(step, seconds, clock))
    return best


def run_child(label: str, seconds: float, rounds: int, peak_steps: int, sweep: str) -> dict[str, Any]:
    """``measure`` in a child process with ``label``'s allocator settings; its stderr is the error if it fails."""
    proc = subprocess.run([sys.executable, __file__, "--child", "--seconds", str(seconds), "--rounds", str(rounds),
                           "--peak-steps", str(peak_steps), "--sweep", sweep], env={**os.environ, **MALLOC_ENV[label]},
                          capture_output=True, text=True)
    if proc.returncode != 0:
        raise SystemExit(f"bench_env.py: the {label!r} child process failed (exit code {proc.returncode}):\n"
                         f"{proc.stderr.strip()}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def render_sweep(r: dict) -> list[str]:
    """The sweep's table: each B and allocator, every column's rate and its ratio to numpy's in the same process."""
    labels, runs = list(LABELS), r["runs"]
    columns = [c for c in runs[labels[0]]["sweep"][next(iter(runs[labels[0]]["sweep"]))] if c != NUMPY]
    head = "| B | allocator | numpy steps/s | " + " | ".join(f"{c} steps/s | × numpy" for c in columns)
    lines = ["", f"The torch batched env against the numpy one (`paper`, random actions; torch on one thread, as "
             f"numpy; env-steps per CPU second{', on the GPU per wall second' if r['gpu'] is None else ''}, best of "
             f"{r['rounds']} interleaved rounds of {r['seconds']:g} s, torch {r['versions']['torch']}):", "",
             head + (" | GPU |" if r["gpu"] else " |"),
             "|---|---|---|" + "---|---|" * len(columns) + ("---|" if r["gpu"] else "")]
    for b in runs[labels[0]]["sweep"]:
        for lab in labels:
            row = runs[lab]["sweep"][b]
            cells = " | ".join(f"{row[c]:,.0f} | {row[c] / row[NUMPY]:.2f}" for c in columns)
            lines.append(f"| {int(b):,} | {lab} | {row[NUMPY]:,.0f} | {cells} |" + (" skipped |" if r["gpu"] else ""))
    lines.append("")
    if r["gpu"]:
        lines.append(f"- GPU: {r['gpu']}.")
    for lab in labels:
        ratios = [row[TORCH_CPU[0]] / row[NUMPY] for b, row in runs[lab]["sweep"].items() if int(b) >= TORCH_TARGET_B]
        if ratios:
            met = "met" if min(ratios) >= 1 else "**not met**"
            lines.append(f"- {lab}: torch float64 on the CPU from B = {TORCH_TARGET_B:,} up at "
                         f"{min(ratios):.2f}–{max(ratios):.2f}× the numpy env; target ≥ 1×: {met}.")
    return lines


def render(r: dict) -> str:
    """The docs tables of a results dict (the sweep's when it was measured: older results have none)."""
    labels, runs = list(LABELS), r["runs"]
    lines = [f"{measured(r)}, "
             f"mpe2 {r['versions']['mpe2']}; env-steps per CPU second of the process, best of {r['rounds']} "
             f"interleaved rounds of {r['seconds']:g} s:", "",
             "| case (random actions) | " + " | ".join(f"{lab}: steps/s | × MPE2" for lab in labels) + " |",
             "|---|" + "---|---|" * len(labels)]
    for name in r["cases"]:
        cells = " | ".join(f"{runs[lab][name]:,.0f} | {runs[lab][name] / runs[lab][r['peer']]:.1f}" for lab in labels)
        lines.append(f"| {name} | {cells} |")
    lines.append("")
    lines += [f"- {lab}: peak traced memory of the B = 1024 batched env {runs[lab]['peak_mb']:.1f} MB (process max "
              f"RSS {runs[lab]['max_rss_mb']:.0f} MB; target < 500 MB)." for lab in labels]
    for name, target in TARGETS.items():
        ratios = [runs[lab][name] / runs[lab][r["peer"]] for lab in labels]
        met = [lab for lab, x in zip(labels, ratios) if x >= target]
        met = f"met with {' and '.join(met)}" if met else "**not met**"
        lines.append(f"- {name}: " + ", ".join(f"{x:.1f}× ({lab})" for x, lab in zip(ratios, labels))
                     + f" the peer; target ≥ {target}×: {met}.")
    lines.append(f"- tuned malloc: `{' '.join(f'{k}={v}' for k, v in r['tuned_malloc'].items())}`.")
    if "sweep" in r["runs"][labels[0]]:
        lines += render_sweep(r)
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seconds", type=float, default=3.0, help="seconds per measurement")
    parser.add_argument("--rounds", type=int, default=3, help="interleaved rounds; the best is kept")
    parser.add_argument("--peak-steps", type=int, default=50, help="steps of the batched env's memory measurement")
    parser.add_argument("--sweep", default=None, help=f"comma-separated B of the torch/numpy sweep (default {SWEEP}; "
                        f"--quick: {QUICK_SWEEP})")
    add_output_args(parser, "bench_env", quick="0.1 s per measurement, one round, 5 steps (CI)")
    parser.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.quick:
        args.seconds, args.rounds, args.peak_steps = 0.1, 1, 5
    args.sweep = args.sweep or (QUICK_SWEEP if args.quick else SWEEP)
    try:
        sweep = [int(b) for b in args.sweep.split(",")]
    except ValueError:
        sweep = []
    if not sweep or min(sweep) < 1:
        parser.error(f"--sweep={args.sweep!r} is invalid; accepted: comma-separated integers >= 1")
    if not (math.isfinite(args.seconds) and args.seconds > 0) or args.rounds < 1 or args.peak_steps < 1:
        parser.error(f"--seconds={args.seconds} / --rounds={args.rounds} / --peak-steps={args.peak_steps} is "
                     "invalid; accepted: seconds > 0, rounds >= 1, peak steps >= 1")
    if args.child:
        print(json.dumps(measure(args.seconds, args.rounds, args.peak_steps, sweep)))
        return
    results = {**provenance("bench_env.py", sys.argv[1:]), "quick": args.quick, "seconds": args.seconds,
               "rounds": args.rounds, "peer": PEER, "tuned_malloc": TUNED_MALLOC, "gpu": gpu_status(),
               "versions": {"mpe2": version("mpe2"), "pe_env": pe_env.__version__, "numpy": np.__version__,
                            "torch": version("torch")},
               "runs": {lab: run_child(lab, args.seconds, args.rounds, args.peak_steps, args.sweep) for lab in LABELS}}
    # The results file sorts its keys; the table keeps the cases in the order they were measured.
    results["cases"] = [k for k in results["runs"][LABELS[0]] if k not in ("peak_mb", "max_rss_mb", "sweep")]
    table = render(results)
    print(table)
    publish("bench_env", results, table, args.out, args.quick)


if __name__ == "__main__":
    main()
