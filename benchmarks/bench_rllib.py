"""PPO training throughput (env-steps/s): ``train.py --backend rllib`` with 1 and 2 env runners against the SB3 path.

Run in the RLlib virtual env (``.venv-rllib``, the ``rllib`` extra; SB3 is in it too):
``python benchmarks/bench_rllib.py [--scenario random] [--runners 1,2] [--iterations 2] [--rounds 3] [--quick]
[--out DIR]``.
Both sides train on the same scenario with the same hyperparameter block (``ppo.yml``): n_steps × n_envs
env-steps per iteration, the same epochs and minibatch. SB3 is ``train.py``'s model (``build_model``: the
batched ``PEVecEnv``, one process); RLlib is ``baselines.training.rllib.build_algo`` (one
``ParallelPettingZooEnv`` per game copy, the copies split over the env runners, the learner in the driver).
Each rate is the timed iterations after one warm-up iteration (rollout + update), the best of interleaved
rounds (the machine is shared and noisy); RLlib's start-up (``ray.init`` and building the algorithm, the
best round's) is reported apart, and so is RLlib's sampling alone (one rollout of every runner, in
parallel). One env-step moves every agent once.

Results go to ``benchmarks/results/bench_rllib.json`` and the table in ``docs/results.md``; ``--out DIR``
writes ``DIR/bench_rllib.json`` only. ``--quick`` (CI) runs one iteration on ``small`` with 2 copies.
"""

from __future__ import annotations

import argparse
import sys
import time
from importlib.metadata import version
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from report import add_output_args, check_at_least, measured, provenance, publish  # noqa: E402

from baselines.training.rundir import TrainArgs, load_hyperparams  # noqa: E402
from baselines.training.sb3 import build_model  # noqa: E402
from pe_env.config import make_config  # noqa: E402

SB3 = "SB3 (train.py, PEVecEnv)"


def sb3_rate(args: TrainArgs, iterations: int) -> dict[str, float]:
    """Env-steps/s of SB3's PPO on ``args``' scenario, over ``iterations`` iterations after a warm-up one."""
    model, env, cfg, _ = build_model(args)
    per_iter = model.n_steps * env.num_envs  # SB3 timesteps: agent-steps in shared mode
    model.learn(per_iter)
    t0 = time.perf_counter()
    model.learn(per_iter * iterations, reset_num_timesteps=False)
    seconds = time.perf_counter() - t0
    env.close()
    return {"env_steps_per_s": per_iter * iterations / cfg.n_agents / seconds, "startup_s": 0.0,
            "sample_env_steps_per_s": None}


def rllib_rate(args: TrainArgs, runners: int, iterations: int) -> dict[str, float]:
    """Env-steps/s of RLlib's PPO with ``runners`` env runners, after a warm-up iteration; and its start-up."""
    import ray
    import torch

    from baselines.training.rllib import build_algo, rllib_settings

    torch.set_num_threads(1)
    cfg = make_config(args.scenario)
    hp = {**load_hyperparams(None, args.scenario), "n_envs": args.n_envs}
    settings = rllib_settings(hp, cfg.n_agents, 1, runners)
    t0 = time.perf_counter()
    ray.init(include_dashboard=False, log_to_driver=False)
    algo = build_algo(cfg, settings, 0, runners)
    startup = time.perf_counter() - t0
    algo.train()
    t0, steps = time.perf_counter(), 0
    for _ in range(iterations):
        steps += int(algo.train()["env_runners"]["num_env_steps_sampled"])
    seconds = time.perf_counter() - t0
    # Sampling alone (every runner one rollout, in parallel): the part more runners can speed up.
    t0 = time.perf_counter()
    batches = algo.env_runner_group.foreach_env_runner(lambda runner: runner.sample(), local_env_runner=runners == 0)
    sampled = sum(len(episode) for batch in batches for episode in batch)
    sample_rate = sampled / (time.perf_counter() - t0)
    algo.stop()
    ray.shutdown()
    return {"env_steps_per_s": steps / seconds, "startup_s": startup, "sample_env_steps_per_s": sample_rate}


def render(r: dict) -> str:
    """The docs table of a results dict."""
    base = r["rows"][SB3]["env_steps_per_s"]
    lines = [f"{measured(r)}: "
             f"PPO on `{r['scenario']}` ({r['n_agents']} agents), {r['n_envs']} game copies × {r['n_steps']} steps "
             f"per iteration, {r['iterations']} timed iterations after a warm-up one, best of {r['rounds']} "
             f"interleaved rounds, 1 torch thread in the learner; ray {r['versions']['ray']}, SB3 "
             f"{r['versions']['stable_baselines3']}, torch {r['versions']['torch']}:", "",
             "| path | env-steps/s | × SB3 | sampling alone (env-steps/s) | start-up (s) |",
             "|---|---|---|---|---|"]
    # SB3 first, then RLlib by runners: the results file stores the rows sorted by name.
    for name in sorted(r["rows"], key=lambda name: (name != SB3, name)):
        row = r["rows"][name]
        sample = "—" if row.get("sample_env_steps_per_s") is None else f"{row['sample_env_steps_per_s']:,.0f}"
        lines.append(f"| {name} | {row['env_steps_per_s']:,.0f} | {row['env_steps_per_s'] / base:.2f} | {sample} | "
                     f"{row['startup_s']:.0f} |")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--scenario", default="random", help="scenario (its ppo.yml block sets the iteration)")
    parser.add_argument("--n-envs", type=int, default=None, help="game copies (default: the ppo.yml block's)")
    parser.add_argument("--runners", default="1,2", help="comma-separated numbers of RLlib env runners")
    parser.add_argument("--iterations", type=int, default=2, help="timed PPO iterations per path")
    parser.add_argument("--rounds", type=int, default=3, help="interleaved rounds (best one reported)")
    add_output_args(parser, "bench_rllib", quick="small, 2 copies, one round of one iteration, 1 env "
                    "runner (CI)")
    a = parser.parse_args()
    if a.quick:
        a.scenario, a.n_envs, a.iterations, a.rounds, a.runners = "small", 2, 1, 1, "1"
    try:
        runners = [int(k) for k in a.runners.split(",")]
    except ValueError:
        parser.error(f"argument --runners: invalid value {a.runners!r}; accepted: comma-separated integers >= 0")
    hp = load_hyperparams(None, a.scenario)
    n_envs = int(hp["n_envs"] if a.n_envs is None else a.n_envs)
    check_at_least(parser, {"--n-envs": n_envs, "--iterations": a.iterations, "--rounds": a.rounds})
    check_at_least(parser, {"--runners": min(runners)}, low=0)
    args = TrainArgs(scenario=a.scenario, n_envs=n_envs, progress_bar=False)
    sides = {SB3: lambda: sb3_rate(args, a.iterations)}
    for k in runners:
        sides[f"RLlib, {k} env runner{'s' if k != 1 else ''}"] = lambda k=k: rllib_rate(args, k, a.iterations)
    rows: dict[str, dict[str, float]] = {}
    for _ in range(a.rounds):
        for name, measure in sides.items():
            row = measure()
            if name not in rows or row["env_steps_per_s"] > rows[name]["env_steps_per_s"]:
                rows[name] = row
    results = {**provenance("bench_rllib.py", sys.argv[1:]), "quick": a.quick, "scenario": a.scenario,
               "n_agents": make_config(a.scenario).n_agents, "n_envs": n_envs, "n_steps": int(hp["n_steps"]),
               "iterations": a.iterations, "rounds": a.rounds, "rows": rows,
               "versions": {m: version(m) for m in ("ray", "stable_baselines3", "torch")}}
    table = render(results)
    print(table)
    publish("bench_rllib", results, table, a.out, a.quick)


if __name__ == "__main__":
    main()
