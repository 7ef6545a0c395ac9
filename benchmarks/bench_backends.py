"""Training throughput of every ``train.py`` backend on one task, side by side: SB3, RLlib (1, 2 runners), BenchMARL.

Run: ``python benchmarks/bench_backends.py [--scenario random] [--n-envs 16] [--iterations 2] [--rounds 1]
[--sweep 16,64,256,1024] [--rllib-python PY] [--benchmarl-python PY] [--quick] [--out DIR]``.
The backends need different virtual envs (ray[rllib] pins an older gymnasium, BenchMARL an older torchrl), so
each side runs in a child process of its interpreter (``--rllib-python``, ``--benchmarl-python``; default this
one; a backend whose interpreter lacks it is an error naming the flag). Every side collects the same iteration,
``--n-envs`` game copies × the scenario's ``n_steps`` (``ppo.yml``) env-steps, and trains on it with its own
shipped settings (SB3 and RLlib: ``ppo.yml``'s epochs and minibatch; BenchMARL: ``benchmarl.yml``'s). Each rate
is over ``--iterations`` timed iterations (collection + update) after a warm-up one, the best of interleaved
``--rounds``, and each round's ratio to SB3's rate in the same round is reported beside it; start-up (building
the learner, Ray's start) is reported apart. One env-step moves every agent.
For BenchMARL the script also splits each timed iteration into collection (the collector stepping the
batched env with the policy) and update (the PPO epochs), from callbacks at the end of each.

The sweep (``--sweep``, in the BenchMARL interpreter) measures the batched TorchRL env alone
(``pe_env.torchrl_env``, with the BenchMARL task's settings: no infos) at each B, random actions
through ``step_and_maybe_reset`` over whole episodes, beside the numpy ``BatchedPursuitEvasion`` it wraps.

Results go to ``benchmarks/results/bench_backends.json`` and the table in ``docs/results.md``; ``--out DIR``
writes ``DIR/bench_backends.json`` only. ``--quick`` (CI) runs one iteration on ``small`` with 2 copies, and a
sweep of B = 2, 16 over one episode each.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from report import add_output_args, check_at_least, measured, provenance, publish  # noqa: E402

from pe_env.config import make_config  # noqa: E402

SIDES = {"sb3": "SB3 (train.py, PEVecEnv)", "rllib1": "RLlib, 1 env runner", "rllib2": "RLlib, 2 env runners",
         "mappo": "BenchMARL MAPPO", "ippo": "BenchMARL IPPO"}
# Which interpreter flag each side runs under.
_PYTHON = {"sb3": "python", "rllib1": "rllib_python", "rllib2": "rllib_python", "mappo": "benchmarl_python",
           "ippo": "benchmarl_python"}
_VERSIONS = {"sb3": ("stable_baselines3", "torch"), "rllib1": ("ray", "torch"), "rllib2": ("ray", "torch"),
             "mappo": ("benchmarl", "torchrl", "torch"), "ippo": ("benchmarl", "torchrl", "torch"),
             "sweep": ("torchrl", "torch")}


def _sizes(text: str) -> list[int]:
    """The B values of ``--sweep`` ("16,64"; "" for none)."""
    return [int(v) for v in text.split(",") if v]


def sb3_side(scenario: str, n_envs: int, iterations: int) -> dict[str, float]:
    from bench_rllib import sb3_rate

    from baselines.training.rundir import TrainArgs

    t0 = time.perf_counter()
    row = sb3_rate(TrainArgs(scenario=scenario, n_envs=n_envs, progress_bar=False), iterations)
    return {**row, "startup_s": 0.0, "wall_s": time.perf_counter() - t0}


def rllib_side(scenario: str, n_envs: int, iterations: int, runners: int) -> dict[str, float]:
    from bench_rllib import rllib_rate

    from baselines.training.rundir import TrainArgs

    t0 = time.perf_counter()
    row = rllib_rate(TrainArgs(scenario=scenario, n_envs=n_envs, progress_bar=False), runners, iterations)
    return {**row, "wall_s": time.perf_counter() - t0}


def _clock():
    """A BenchMARL callback recording when each iteration's collection (``collected``) and update (``ends``) end."""
    from benchmarl.experiment.callback import Callback

    class Clock(Callback):
        def __init__(self) -> None:
            super().__init__()
            self.collected: list[float] = []
            self.ends: list[float] = []

        def on_batch_collected(self, batch) -> None:
            self.collected.append(time.perf_counter())

        def on_train_end(self, training_td, group: str) -> None:
            self.ends.append(time.perf_counter())

        def __reduce__(self):
            # BenchMARL pickles its callbacks into config.pkl; the clock is not part of the experiment.
            return (Callback, ())

    return Clock()


def benchmarl_side(scenario: str, n_envs: int, iterations: int, algorithm: str) -> dict[str, float]:
    """Env-steps/s of BenchMARL's ``algorithm`` with ``benchmarl.yml``'s settings, after a warm-up iteration."""
    import tempfile

    import torch

    from baselines.training.benchmarl import DEFAULT_HYPERPARAMS, benchmarl_settings, build_experiment
    from baselines.training.rundir import load_hyperparams

    torch.set_num_threads(1)
    cfg = make_config(scenario)
    hp = {**load_hyperparams(DEFAULT_HYPERPARAMS, scenario), "n_envs": n_envs,
          "n_steps": int(load_hyperparams(None, scenario)["n_steps"])}
    settings = benchmarl_settings(hp, cfg.n_agents, (iterations + 1) * n_envs * hp["n_steps"] * cfg.n_agents)

    clock = _clock()
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as folder:
        experiment = build_experiment(cfg, algorithm, settings, 0, Path(folder), [clock])
        startup = time.perf_counter() - t0
        experiment.run()
    frames = settings["frames_per_iteration"] * iterations
    # Timed iteration i (after the warm-up one) collects from the previous update's end to its batch, then updates.
    collect = [c - e for c, e in zip(clock.collected[1:], clock.ends[:-1])]
    update = [e - c for c, e in zip(clock.collected[1:], clock.ends[1:])]
    return {"env_steps_per_s": frames / (clock.ends[-1] - clock.ends[0]), "startup_s": startup,
            "sample_env_steps_per_s": settings["frames_per_iteration"] * len(collect) / sum(collect),
            "collection_s": sum(collect) / len(collect), "update_s": sum(update) / len(update),
            "wall_s": time.perf_counter() - t0}


def sweep_side(scenario: str, sizes: list[int], env_steps: int) -> dict[str, dict[str, float]]:
    """Env-steps/s of the batched TorchRL env alone and of the numpy env it wraps, at each B in ``sizes``.

    Random actions over whole episodes (resets included), at least ``env_steps`` env-steps per B, stepped as a
    collector does (``step_and_maybe_reset``); per CPU second of this process (single-threaded: 1 torch
    thread), so other jobs on a shared machine distort it less than wall time. The TorchRL env has the
    BenchMARL task's settings (no infos, and none of the smooth parts computed).
    """
    import numpy as np
    import torch

    from pe_env.batched import BatchedPursuitEvasion
    from pe_env.torchrl_batched import PursuitEvasionTorchRLEnv

    torch.set_num_threads(1)
    cfg = make_config(scenario)
    out = {}
    for b in sizes:
        episodes = max(1, -(-env_steps // (b * cfg.n_steps)))
        env = PursuitEvasionTorchRLEnv(cfg, num_envs=b, seed=0, smooth_infos=False, infos=False)
        shape = (b, cfg.n_agents, 2)

        def policy(td):
            return td.set(("agents", "action"), torch.rand(td.batch_size + (cfg.n_agents, 2)) * 2.0 - 1.0)

        t0 = time.process_time()
        td = env.reset()
        for _ in range(episodes * cfg.n_steps):  # a collector's loop, without its storage
            _, td = env.step_and_maybe_reset(policy(td))
        torchrl_rate = episodes * b * cfg.n_steps / (time.process_time() - t0)
        raw, rng = BatchedPursuitEvasion(cfg, b, smooth_infos=False), np.random.default_rng(0)
        t0 = time.process_time()
        for _ in range(episodes):
            raw.reset(seed=0)
            for _ in range(cfg.n_steps):
                raw.step(rng.uniform(-1.0, 1.0, size=shape))
        numpy_rate = episodes * b * cfg.n_steps / (time.process_time() - t0)
        out[str(b)] = {"torchrl_env_steps_per_s": torchrl_rate, "numpy_env_steps_per_s": numpy_rate,
                       "env_steps": episodes * b * cfg.n_steps}
    return out


def run_child(side: str, python: str, a: argparse.Namespace) -> dict:
    """One side's measurement in a child process of ``python``; its last stdout line is the JSON row.

    A side whose backend is missing ends the script (naming the flag); one that fails at run time (e.g.
    Ray's start-up timing out on a loaded machine) comes back as ``{"error": its last line}``, shown in the table.
    """
    cmd = [python, __file__, "--child", side, "--scenario", a.scenario, "--n-envs", str(a.n_envs), "--iterations",
           str(a.iterations), "--sweep", a.sweep, *(["--quick"] if a.quick else [])]
    proc = subprocess.run(cmd, capture_output=True, text=True, check=False)
    if proc.returncode != 0:
        tail = proc.stderr.strip().splitlines()[-1] if proc.stderr.strip() else "no output"
        if "ModuleNotFoundError" in tail or "needs" in tail:
            raise SystemExit(f"bench_backends.py: {SIDES.get(side, side)} failed under {python} ({tail}); accepted: "
                             "an interpreter with the backend installed "
                             f"(--{_PYTHON.get(side, 'benchmarl_python').replace('_', '-')})")
        return {"error": tail}
    return json.loads(proc.stdout.strip().splitlines()[-1])


def child(side: str, a: argparse.Namespace) -> None:
    """Measure ``side`` in this process and print its row (with the versions it ran) as one JSON line."""
    if side == "sweep":
        row = {"sizes": sweep_side(a.scenario, _sizes(a.sweep), 2_000 if a.quick else 200_000)}
    elif side == "sb3":
        row = sb3_side(a.scenario, a.n_envs, a.iterations)
    elif side.startswith("rllib"):
        row = rllib_side(a.scenario, a.n_envs, a.iterations, int(side[-1]))
    else:
        row = benchmarl_side(a.scenario, a.n_envs, a.iterations, side)
    versions = {}
    for name in _VERSIONS[side]:
        try:
            versions[name] = version(name)
        except PackageNotFoundError:
            continue
    print(json.dumps({**row, "versions": versions}))


def _paired(r: dict, name: str) -> str:
    """Each round's rate of ``name`` over SB3's in the same round ("0.91, 1.03"; "—" when a round failed or the
    results predate the per-round record): interleaved rounds share the machine's load, so their ratio is paired."""
    ours = (r.get("per_round") or {}).get(name)
    sb3 = (r.get("per_round") or {}).get(SIDES["sb3"])
    if not ours or not sb3 or None in ours or None in sb3:
        return "—"
    return ", ".join(f"{x / b:.2f}" for x, b in zip(ours, sb3))


def render(r: dict) -> str:
    """The docs table of a results dict."""
    rows = r["rows"]
    base = rows.get(SIDES["sb3"], {}).get("env_steps_per_s")
    lines = [f"{measured(r)}: every backend on `{r['scenario']}` ({r['n_agents']} agents), {r['n_envs']} game copies "
             f"× {r['n_steps']} steps an iteration, each with its own shipped settings, {r['iterations']} timed "
             f"iterations after a warm-up one, best of {r['rounds']} interleaved rounds, 1 torch thread in the "
             "learner:", "",
             "| backend | versions | env-steps/s | agent-steps/s | × SB3 | × SB3, each round | start-up (s) |",
             "|---|---|---|---|---|---|---|"]
    for name in SIDES.values():
        if name not in rows:
            continue
        row = rows[name]
        if "error" in row:
            lines.append(f"| {name} | — | failed: {row['error']} | — | — | — | — |")
            continue
        versions = ", ".join(f"{k} {v}" for k, v in sorted(row["versions"].items()))
        ratio = "—" if base is None else f"{row['env_steps_per_s'] / base:.2f}"
        lines.append(f"| {name} | {versions} | {row['env_steps_per_s']:,.0f} | "
                     f"{row['env_steps_per_s'] * r['n_agents']:,.0f} | {ratio} | {_paired(r, name)} | "
                     f"{row['startup_s']:.0f} |")
    split = [(name, rows[name]) for name in (SIDES["mappo"], SIDES["ippo"]) if "collection_s" in rows.get(name, {})]
    if split:
        lines += ["", "Where a timed BenchMARL iteration's time goes (callbacks at the end of its collection and of "
                  "its update):", "", "| backend | collection (s) | update (s) | collection share | collection "
                  "alone (env-steps/s) |", "|---|---|---|---|---|"]
        for name, row in split:
            c, u = row["collection_s"], row["update_s"]
            lines.append(f"| {name} | {c:.2f} | {u:.2f} | {c / (c + u):.0%} | {row['sample_env_steps_per_s']:,.0f} |")
    sweep = (r.get("sweep") or {}).get("sizes")
    if (r.get("sweep") or {}).get("error"):
        lines += ["", f"The batched TorchRL env alone: failed ({r['sweep']['error']})."]
    if sweep:
        versions = ", ".join(f"{k} {v}" for k, v in sorted(r["sweep"]["versions"].items()))
        lines += ["", f"The batched TorchRL env alone (`pe_env.torchrl_env`, the BenchMARL task's settings: no "
                  f"infos; {versions}) against the numpy `BatchedPursuitEvasion` it wraps, random actions over "
                  "whole episodes through `step_and_maybe_reset`, per CPU second, 1 torch thread:", "",
                  "| B | TorchRL env (env-steps/s) | numpy env (env-steps/s) | TorchRL / numpy |", "|---|---|---|---|"]
        for b, row in sweep.items():
            t, n = row["torchrl_env_steps_per_s"], row["numpy_env_steps_per_s"]
            lines.append(f"| {b} | {t:,.0f} | {n:,.0f} | {t / n:.2f} |")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--scenario", default="random", help="scenario (its ppo.yml n_steps sets the iteration)")
    parser.add_argument("--n-envs", type=int, default=16, help="game copies on every side")
    parser.add_argument("--iterations", type=int, default=2, help="timed iterations per side")
    parser.add_argument("--rounds", type=int, default=1, help="interleaved rounds (best one reported)")
    parser.add_argument("--sides", default=",".join(SIDES), help=f"comma-separated subset of {','.join(SIDES)}")
    parser.add_argument("--sweep", default="16,64,256,1024", help="batch sizes B of the batched TorchRL env alone, "
                        "comma-separated ('' for none; in the --benchmarl-python interpreter)")
    parser.add_argument("--rllib-python", default=sys.executable, help="interpreter with the rllib extra")
    parser.add_argument("--benchmarl-python", default=sys.executable, help="interpreter with the benchmarl extra")
    parser.add_argument("--child", default=None, help=argparse.SUPPRESS)
    add_output_args(parser, "bench_backends", quick="small, 2 copies, one round of one iteration (CI)")
    a = parser.parse_args()
    if a.child is not None:
        child(a.child, a)
        return
    if a.quick:
        a.scenario, a.n_envs, a.iterations, a.rounds, a.sweep = "small", 2, 1, 1, "2,16"
    check_at_least(parser, {"--n-envs": a.n_envs, "--iterations": a.iterations, "--rounds": a.rounds})
    try:
        sizes = _sizes(a.sweep)
    except ValueError:
        sizes = [0]
    if any(not 1 <= b <= 1_000_000 for b in sizes):
        parser.error(f"argument --sweep: invalid value {a.sweep!r}; accepted: comma-separated integers in [1, 1e6], "
                     "or ''")
    sides = [s for s in a.sides.split(",") if s]
    if not sides or any(s not in SIDES for s in sides):
        parser.error(f"argument --sides: invalid value {a.sides!r}; accepted: a comma-separated subset of "
                     f"{','.join(SIDES)}")
    if any(s.startswith("rllib") for s in sides) and a.n_envs % 2:
        parser.error(f"argument --n-envs: invalid value {a.n_envs}; accepted: an even number (2 env runners)")
    pythons = {"python": sys.executable, "rllib_python": a.rllib_python, "benchmarl_python": a.benchmarl_python}
    rows: dict[str, dict] = {}
    per_round: dict[str, list[float | None]] = {SIDES[side]: [] for side in sides}
    for _ in range(a.rounds):
        for side in sides:
            row = run_child(side, pythons[_PYTHON[side]], a)
            print(f"{SIDES[side]}: {row.get('env_steps_per_s', row.get('error'))}", flush=True)
            per_round[SIDES[side]].append(row.get("env_steps_per_s"))
            # A failed round (no rate) counts below any measured one.
            if SIDES[side] not in rows or row.get("env_steps_per_s", -1.0) > rows[SIDES[side]].get("env_steps_per_s",
                                                                                                     -1.0):
                rows[SIDES[side]] = row
    sweep = None
    if sizes:
        sweep = run_child("sweep", a.benchmarl_python, a)
        print(f"batched TorchRL env alone: {sweep.get('sizes', sweep.get('error'))}", flush=True)
    from baselines.training.rundir import load_hyperparams

    results = {**provenance("bench_backends.py", sys.argv[1:]), "quick": a.quick, "scenario": a.scenario,
               "n_agents": make_config(a.scenario).n_agents, "n_envs": a.n_envs,
               "n_steps": int(load_hyperparams(None, a.scenario)["n_steps"]), "iterations": a.iterations,
               "rounds": a.rounds, "rows": rows, "per_round": per_round, "sweep": sweep}
    table = render(results)
    print(table)
    publish("bench_backends", results, table, a.out, a.quick)


if __name__ == "__main__":
    main()
