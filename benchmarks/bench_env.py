"""Env-steps per second with random actions: our ParallelEnv and batched env vs MPE2's simple_tag_v3.

Run: ``python benchmarks/bench_env.py [--seconds 3] [--rounds 3]``. Every measurement runs in this one
process, interleaved over rounds; the best round of each is reported (the machine is shared and noisy).
Rates are per CPU second of this process (numpy runs single-threaded here: OPENBLAS/OMP threads are
not used by elementwise ufuncs).
Peak memory of the B = 1024 batched env is measured with tracemalloc (numpy reports its buffers).
Each configuration runs twice, in two child processes: with glibc's default allocator settings and with
its trim/mmap thresholds raised (see TUNED_MALLOC); peer and pe_env share the process in both.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time
import tracemalloc
from collections.abc import Callable

import numpy as np

import pe_env


def _rate(step: Callable[[], int], seconds: float) -> float:
    """Env-steps per CPU second of repeated ``step()`` calls (each returns the env-steps it made).

    CPU time of this process, not wall time: other jobs on the shared machine then distort the
    ratios less. Everything here is single-threaded.
    """
    n, t0 = 0, time.process_time()
    while time.process_time() - t0 < seconds:
        n += step()
    return n / (time.process_time() - t0)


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
        state["done"] = env.step(acts)[2]
        return num_envs

    return step


def mpe_stepper() -> Callable[[], int]:
    from mpe2 import simple_tag_v3

    env = simple_tag_v3.parallel_env(num_good=1, num_adversaries=3, num_obstacles=2, continuous_actions=True)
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


def measure(seconds: float, rounds: int) -> dict[str, float]:
    """Best env-steps per CPU second of every case, interleaved over rounds, in this process."""
    cases = {
        "MPE2 simple_tag_v3 (peer)": mpe_stepper(),
        "pe_env ParallelEnv, paper": parallel_stepper("paper"),
        "pe_env batched B=1, paper": batched_stepper("paper", 1),
        "pe_env batched B=64, paper": batched_stepper("paper", 64),
        "pe_env batched B=1024, paper": batched_stepper("paper", 1024),
        "  same, smooth_infos=False": batched_stepper("paper", 1024, smooth_infos=False),
    }
    best = dict.fromkeys(cases, 0.0)
    for _ in range(rounds):
        for name, step in cases.items():
            best[name] = max(best[name], _rate(step, seconds))
    best["peak_mb"] = batched_peak_mb("paper", 1024)
    best["max_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    return best


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seconds", type=float, default=3.0, help="seconds per measurement")
    parser.add_argument("--rounds", type=int, default=3, help="interleaved rounds; the best is kept")
    parser.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        print(json.dumps(measure(args.seconds, args.rounds)))
        return
    runs = {}
    for label, extra in (("glibc defaults", {}), ("tuned malloc", TUNED_MALLOC)):
        out = subprocess.run([sys.executable, __file__, "--child", "--seconds", str(args.seconds),
                              "--rounds", str(args.rounds)], env={**os.environ, **extra},
                             capture_output=True, text=True, check=True).stdout
        runs[label] = json.loads(out.strip().splitlines()[-1])
    labels = list(runs)
    names = [k for k in runs[labels[0]] if k not in ("peak_mb", "max_rss_mb")]
    peer = "MPE2 simple_tag_v3 (peer)"
    head = "".join(f" | {lab + ': steps/s':>24} | {'× MPE2':>6}" for lab in labels)
    print(f"| {'case (random actions)':<30}{head} |")
    print("|" + "---|" * (1 + 2 * len(labels)))
    for name in names:
        cells = "".join(f" | {runs[lab][name]:>24,.0f} | {runs[lab][name] / runs[lab][peer]:>6.1f}" for lab in labels)
        print(f"| {name.strip():<30}{cells} |")
    for lab in labels:
        print(f"\n{lab}: batched B=1024 peak traced memory {runs[lab]['peak_mb']:.1f} MB, "
              f"process max RSS {runs[lab]['max_rss_mb']:.0f} MB")
    print(f"tuned malloc: {' '.join(f'{k}={v}' for k, v in TUNED_MALLOC.items())}")


if __name__ == "__main__":
    main()
