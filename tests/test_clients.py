"""The env driven, unmodified, by the clients researchers bring: TorchRL (BenchMARL's env layer) and SuperSuit."""

from __future__ import annotations

import numpy as np
import supersuit as ss
import torch
from torchrl.envs.libs.pettingzoo import PettingZooWrapper
from torchrl.envs.utils import check_env_specs

import pe_env


def test_torchrl_pettingzoo_wrapper_specs_and_a_whole_episode():
    cfg = pe_env.make_config("small")
    env = PettingZooWrapper(pe_env.parallel_env("small"), return_state=True, seed=0)
    assert env.group_map == {"agent": list(env.possible_agents)}
    check_env_specs(env, seed=0)
    # Random actions from TorchRL's own action spec: the env refuses any outside [-1, 1].
    td = env.rollout(max_steps=cfg.n_steps + 5, break_when_any_done=True)
    nxt = td["next"]
    assert td.batch_size == (cfg.n_steps,)
    assert nxt["done"][:-1].sum() == 0 and bool(nxt["truncated"][-1])
    info = nxt["agent", "info"]
    torch.testing.assert_close(info["t"][-1], torch.full((cfg.n_agents,), cfg.tf, dtype=torch.float32))
    # The team reward is −∫L dt with the hard counts, as the infos report it.
    torch.testing.assert_close(nxt["agent", "reward"].squeeze(-1), -info["cost_hard"])
    assert float(info["energy"].sum()) > 0.0
    assert nxt["state"].shape == (cfg.n_steps, *env.observation_spec["state"].shape)


def test_supersuit_vector_env_steps_an_episode():
    cfg = pe_env.make_config("small")
    venv = ss.concat_vec_envs_v1(ss.pettingzoo_env_to_vec_env_v1(pe_env.parallel_env("small")), 2, num_cpus=0,
                                 base_class="gymnasium")
    n = 2 * cfg.n_agents  # two games' agents, one row each
    obs, infos = venv.reset(seed=0)
    assert obs.shape == (n, *venv.observation_space.shape) and len(infos) == n
    rng = np.random.default_rng(0)
    returns, steps, trunc = np.zeros(n), 0, np.zeros(n, dtype=bool)
    while not trunc.any() and steps < cfg.n_steps + 5:
        obs, rew, term, trunc, infos = venv.step(rng.uniform(-1, 1, (n, 2)).astype(np.float32))
        returns += rew
        steps += 1
        assert not term.any()
    assert steps == cfg.n_steps and trunc.all()
    assert all("terminal_observation" in info for info in infos)
    # Each game's agents share the team reward; the two games are seeded apart.
    per_game = returns.reshape(2, cfg.n_agents)
    np.testing.assert_array_equal(per_game, per_game[:, :1].repeat(cfg.n_agents, axis=1))
    assert np.all(per_game < 0) and per_game[0, 0] != per_game[1, 0]
    venv.close()
