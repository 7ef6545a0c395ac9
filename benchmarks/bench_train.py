"""PPO training throughput (agent-steps/s): our VecEnv vs MPE2's simple_spread_v3 through SuperSuit.

Run: ``python benchmarks/bench_train.py [--copies 16] [--iterations 4] [--rounds 3]``. All sides run
SB3 PPO with the same settings (MlpPolicy, n_steps, batch_size, n_epochs) and the same number of slots
(copies × 4 agents; simple_spread with N = 4, continuous actions), in this one process, interleaved over
rounds; the best round of each is reported (the machine is shared and noisy). One slot-step is one
agent-step. Ours runs twice: plain (team reward, raw observations) and with the shipped recipe's
inputs and reward (``baselines/training/hyperparams/ppo.yml``). SuperSuit's SB3 VecEnv has no ``seed``
method, so ``PPO(..., seed=0)`` fails on it: the peer is built without a seed (ours with ``seed=0``).
"""

from __future__ import annotations

import argparse
import time

import torch

import pe_env
from baselines.training.sb3_vec_env import PEVecEnv

N_AGENTS = 4


def ours(copies: int):
    return PEVecEnv(pe_env.make_config("random"), copies), {"seed": 0}


def ours_recipe(copies: int):
    """The shipped training recipe's inputs and reward: assigned target order, agent index, difference reward."""
    return PEVecEnv(pe_env.make_config("random"), copies, agent_ids=True, sort_targets="assigned",
                    reward="difference"), {"seed": 0}


def simple_spread(copies: int):
    import supersuit as ss
    from mpe2 import simple_spread_v3

    par = simple_spread_v3.parallel_env(N=N_AGENTS, continuous_actions=True)
    venv = ss.concat_vec_envs_v1(ss.pettingzoo_env_to_vec_env_v1(par), copies, num_cpus=0,
                                 base_class="stable_baselines3")
    return venv, {}


def rate(build, copies: int, iterations: int, ppo_kw: dict) -> float:
    """Agent-steps per second of ``iterations`` PPO iterations (rollout + update), after one warm-up."""
    from stable_baselines3 import PPO

    venv, seed_kw = build(copies)
    model = PPO("MlpPolicy", venv, **ppo_kw, **seed_kw)
    per_iter = model.n_steps * venv.num_envs
    model.learn(per_iter)
    t0 = time.perf_counter()
    model.learn(per_iter * iterations, reset_num_timesteps=False)
    out = per_iter * iterations / (time.perf_counter() - t0)
    venv.close()
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--copies", type=int, default=16, help="game copies per side (slots = 4 × copies)")
    parser.add_argument("--iterations", type=int, default=4, help="timed PPO iterations per round")
    parser.add_argument("--rounds", type=int, default=3, help="interleaved rounds (best one reported)")
    parser.add_argument("--n-steps", type=int, default=128)
    parser.add_argument("--batch-size", type=int, default=1024)
    parser.add_argument("--n-epochs", type=int, default=4)
    a = parser.parse_args()
    torch.set_num_threads(1)
    ppo_kw = {"n_steps": a.n_steps, "batch_size": a.batch_size, "n_epochs": a.n_epochs, "device": "cpu"}
    sides = {"pe_env PEVecEnv (random scenario)": ours, "MPE2 simple_spread_v3 + SuperSuit": simple_spread,
             "pe_env PEVecEnv, shipped recipe": ours_recipe}
    best = dict.fromkeys(sides, 0.0)
    for _ in range(a.rounds):
        for name, build in sides.items():
            best[name] = max(best[name], rate(build, a.copies, a.iterations, ppo_kw))
    slots = a.copies * N_AGENTS
    print(f"SB3 PPO throughput, {slots} slots ({a.copies} copies × {N_AGENTS} agents), n_steps={a.n_steps}, "
          f"batch_size={a.batch_size}, n_epochs={a.n_epochs}, best of {a.rounds} rounds, 1 torch thread")
    print(f"{'environment':<40} {'agent-steps/s':>14}")
    for name, r in best.items():
        print(f"{name:<40} {r:>14.0f}")
    ours_r, peer_r, recipe_r = best.values()
    print(f"ratio ours / peer: {ours_r / peer_r:.2f}; shipped recipe / peer: {recipe_r / peer_r:.2f}")


if __name__ == "__main__":
    main()
