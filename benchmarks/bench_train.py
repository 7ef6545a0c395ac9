"""PPO training throughput (agent-steps/s): our VecEnv vs MPE2's simple_spread_v4 through SuperSuit.

Run: ``python benchmarks/bench_train.py [--copies 16] [--iterations 4] [--rounds 3] [--quick] [--out DIR]``.
All sides run SB3 PPO with the same settings (MlpPolicy, n_steps, batch_size, n_epochs) and the same number of slots
(copies × 4 agents; simple_spread with N = 4, continuous actions), in this one process, interleaved over
rounds; the best round of each is reported (the machine is shared and noisy). One slot-step is one
agent-step. Ours runs twice: plain (team reward, raw observations) and with the shipped recipe's
inputs and reward (``baselines/training/hyperparams/ppo.yml``). SuperSuit's SB3 VecEnv has no ``seed``
method, so ``PPO(..., seed=0)`` fails on it: the peer is built without a seed (ours with ``seed=0``).

Results go to ``benchmarks/results/bench_train.json`` and the table in ``docs/results.md``; ``--out DIR``
writes ``DIR/bench_train.json`` only. ``--quick`` (CI) runs one short round on 2 copies.
"""

from __future__ import annotations

import argparse
import sys
import time
from importlib.metadata import version
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))

from report import add_output_args, check_at_least, measured, provenance, publish  # noqa: E402

import pe_env  # noqa: E402
from baselines.training.sb3_vec_env import PEVecEnv  # noqa: E402

N_AGENTS = 4
OURS, PEER, RECIPE = "pe_env PEVecEnv (random scenario)", "MPE2 simple_spread_v4 + SuperSuit", \
    "pe_env PEVecEnv, shipped recipe"
MAPPO = "pe_env PEVecEnv, mappo recipe (centralised critic)"
# The guide's target: our training throughput at least this multiple of the peer's.
TARGET = 4


def ours(copies: int):
    return PEVecEnv(pe_env.make_config("random"), copies), {"seed": 0}


def ours_recipe(copies: int):
    """The shipped training recipe's inputs and reward: assigned target order, agent index, difference reward."""
    return PEVecEnv(pe_env.make_config("random"), copies, agent_ids=True, sort_targets="assigned",
                    reward="difference"), {"seed": 0}


def ours_mappo(copies: int):
    """The mappo recipe: the shipped recipe's inputs plus env.state() per slot, read by the critic only."""
    from baselines.training.mappo import CentralCriticPolicy

    venv = PEVecEnv(pe_env.make_config("random"), copies, agent_ids=True, sort_targets="assigned",
                    reward="difference", critic_state=True)
    return venv, {"seed": 0, "policy": CentralCriticPolicy, "policy_kwargs": {"actor_dim": venv.actor_dim}}


def simple_spread(copies: int):
    # simple_spread_v4 takes v3's arguments; what it adds (partial observability, curriculum) is off by default.
    import supersuit as ss
    from mpe2 import simple_spread_v4

    par = simple_spread_v4.parallel_env(N=N_AGENTS, continuous_actions=True)
    venv = ss.concat_vec_envs_v1(ss.pettingzoo_env_to_vec_env_v1(par), copies, num_cpus=0,
                                 base_class="stable_baselines3")
    return venv, {}


def rate(build, copies: int, iterations: int, ppo_kw: dict) -> float:
    """Agent-steps per second of ``iterations`` PPO iterations (rollout + update), after one warm-up."""
    from stable_baselines3 import PPO

    venv, kw = build(copies)
    model = PPO(kw.pop("policy", "MlpPolicy"), venv, **ppo_kw, **kw)
    per_iter = model.n_steps * venv.num_envs
    model.learn(per_iter)
    t0 = time.perf_counter()
    model.learn(per_iter * iterations, reset_num_timesteps=False)
    out = per_iter * iterations / (time.perf_counter() - t0)
    venv.close()
    return out


def render(r: dict) -> str:
    """The docs table of a results dict."""
    p, best = r["ppo"], r["agent_steps_per_s"]
    lines = [f"{measured(r)}: "
             f"SB3 {r['versions']['stable_baselines3']} PPO, MlpPolicy, n_steps {p['n_steps']}, batch "
             f"{p['batch_size']}, {p['n_epochs']} epochs, {r['slots']} slots ({r['copies']} copies × {N_AGENTS} "
             f"agents) on every side, {r['iterations']} timed iterations, best of {r['rounds']} interleaved "
             f"rounds, one process, 1 torch thread; mpe2 {r['versions']['mpe2']}, SuperSuit "
             f"{r['versions']['supersuit']}:", "",
             "| environment | agent-steps/s | × peer |", "|---|---|---|"]
    ours_sides = [name for name in (OURS, RECIPE, MAPPO) if name in best]
    for name in (*ours_sides, PEER):
        lines.append(f"| {name} | {best[name]:,.0f} | {best[name] / best[PEER]:.2f} |")
    ratio = {name: best[name] / best[PEER] for name in ours_sides}
    met = "met" if min(ratio.values()) >= TARGET else "**not met**"
    mappo = f", {ratio[MAPPO]:.2f} with the mappo recipe's" if MAPPO in ratio else ""
    lines += ["", f"Ratio to the peer: {ratio[OURS]:.2f} (team reward, raw observations), {ratio[RECIPE]:.2f} with "
              f"the shipped recipe's inputs and reward{mappo}; target ≥ {TARGET}×: {met}."]
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--copies", type=int, default=16, help="game copies per side (slots = 4 × copies)")
    parser.add_argument("--iterations", type=int, default=4, help="timed PPO iterations per round")
    parser.add_argument("--rounds", type=int, default=3, help="interleaved rounds (best one reported)")
    parser.add_argument("--n-steps", type=int, default=128)
    parser.add_argument("--batch-size", type=int, default=1024)
    parser.add_argument("--n-epochs", type=int, default=4)
    add_output_args(parser, "bench_train", quick="2 copies, one round of one iteration of 16 steps (CI)")
    a = parser.parse_args()
    if a.quick:
        a.copies, a.iterations, a.rounds, a.n_steps, a.batch_size, a.n_epochs = 2, 1, 1, 16, 64, 1
    check_at_least(parser, {"--copies": a.copies, "--iterations": a.iterations, "--rounds": a.rounds,
                            "--n-steps": a.n_steps, "--batch-size": a.batch_size, "--n-epochs": a.n_epochs})
    torch.set_num_threads(1)
    ppo_kw = {"n_steps": a.n_steps, "batch_size": a.batch_size, "n_epochs": a.n_epochs, "device": "cpu"}
    sides = {OURS: ours, PEER: simple_spread, RECIPE: ours_recipe, MAPPO: ours_mappo}
    best = dict.fromkeys(sides, 0.0)
    for _ in range(a.rounds):
        for name, build in sides.items():
            best[name] = max(best[name], rate(build, a.copies, a.iterations, ppo_kw))
    results = {**provenance("bench_train.py", sys.argv[1:]), "quick": a.quick, "copies": a.copies,
               "slots": a.copies * N_AGENTS, "iterations": a.iterations, "rounds": a.rounds,
               "ppo": {k: v for k, v in ppo_kw.items() if k != "device"}, "agent_steps_per_s": best,
               "ratio_to_peer": {name: best[name] / best[PEER] for name in (OURS, RECIPE, MAPPO)},
               "versions": {m: version(m) for m in ("mpe2", "supersuit", "stable_baselines3", "torch")}}
    table = render(results)
    print(table)
    publish("bench_train", results, table, a.out, a.quick)


if __name__ == "__main__":
    main()
