"""The PPO recipes of issue 10: centralised critic, smooth-cost curriculum, previous action as memory."""

from __future__ import annotations

import json

import numpy as np
import pytest
import yaml

import pe_env
from baselines.policies.ppo import PPOPolicy, TeamActor, batched_hard_j, load_run
from baselines.training.curriculum import CurriculumSpec
from baselines.training.mappo import CentralCriticPolicy
from baselines.training.rundir import TrainArgs
from baselines.training.sb3 import build_model
from baselines.training.sb3_vec_env import PEVecEnv, SlotFeatures
from baselines.training.train import train
from pe_env.core import step_costs, trajectory_parts

SMALL = pe_env.make_config("small")
BLOCK = {"n_envs": 2, "n_timesteps": 1440, "policy": "MlpPolicy", "agent_ids": True, "sort_targets": "assigned",
         "reward": "difference", "critic": "state", "prev_action": True,
         "curriculum": {"alpha_start": 2.0, "alpha_end": 50.0, "smooth_fraction": 0.5},
         "normalize": {"norm_obs": True, "norm_reward": True}, "n_steps": 60, "batch_size": 120, "n_epochs": 2,
         "policy_kwargs": {"net_arch": {"pi": [16], "vf": [16]}}}


def _hyperparams(tmp_path, **changes) -> str:
    path = tmp_path / "hp.yml"
    path.write_text(yaml.safe_dump({"small": {**BLOCK, **changes}}))
    return str(path)


def test_critic_input_is_the_copys_state_and_the_actor_never_reads_it():
    venv = PEVecEnv(SMALL, 3, sort_targets="assigned", critic_state=True, prev_action=True)
    venv.seed(20)
    obs = venv.reset()
    d, n = venv.actor_dim, SMALL.n_agents
    assert obs.shape == (3 * n, d + venv.batched.state().shape[1])
    obs, *_ = venv.step(np.full((3 * n, 2), 0.3, np.float32))
    for k in range(3):  # copy k is the ParallelEnv reset with seed 20 + k, after the same step
        env = pe_env.PursuitEvasionEnv(SMALL)
        env.reset(seed=20 + k)
        env.step({a: np.full(2, 0.3, np.float32) for a in env.agents})
        for j in range(n):
            np.testing.assert_allclose(obs[k * n + j, d:], env.state(), atol=1e-6)
            np.testing.assert_array_equal(obs[k * n + j, d - n - 2:d - n], np.float32([0.3, 0.3]))  # previous action
    policy = CentralCriticPolicy(venv.observation_space, venv.action_space, lambda _: 1e-3, actor_dim=d,
                                 net_arch={"pi": [8], "vf": [8]})
    import torch

    x = torch.as_tensor(obs)
    noisy = x.clone()
    noisy[:, d:] = torch.randn_like(noisy[:, d:]) * 100
    with torch.no_grad():
        a, _ = policy.predict(x.numpy(), deterministic=True)
        b, _ = policy.predict(noisy.numpy(), deterministic=True)
        assert not torch.allclose(policy.predict_values(x), policy.predict_values(noisy))
    np.testing.assert_array_equal(a, b)
    with pytest.raises(ValueError, match="net_arch"):
        CentralCriticPolicy(venv.observation_space, venv.action_space, lambda _: 1e-3, actor_dim=d, net_arch=[8])


def test_smooth_cost_pays_the_surrogate_at_the_set_alpha():
    venv = PEVecEnv(SMALL, 2, reward="difference")
    venv.seed(5)
    venv.reset()
    x0 = venv.batched.positions
    venv.set_cost(7.0)
    act = np.full((2 * SMALL.n_agents, 2), -0.4, np.float32)
    _, rew, _, _ = venv.step(act)
    xs = np.stack([x0, venv.batched.positions], axis=1)  # (B, 2, N, 2)
    cfg = venv.config
    parts = trajectory_parts(cfg, xs, venv.batched._a, venv.batched._b, venv.batched._c, alpha=7.0)
    _, smooth = step_costs(cfg, parts)
    np.testing.assert_allclose(rew.reshape(2, -1), np.repeat(-smooth, SMALL.n_agents, axis=1), rtol=1e-5)
    venv.set_cost(None)
    _, rew_hard, _, info = venv.step(act)
    assert not np.allclose(rew_hard, rew)  # back on the (difference) hard reward
    with pytest.raises(ValueError, match="alpha"):
        venv.set_cost(-1.0)


def test_curriculum_schedule_is_the_yaml_block(tmp_path):
    spec = CurriculumSpec.from_dict(BLOCK["curriculum"])
    assert spec.alpha_at(0.0) == 2.0 and spec.alpha_at(0.5) is None and spec.alpha_at(0.9) is None
    assert spec.alpha_at(0.25) == pytest.approx(10.0)  # geometric: sqrt(2 · 50)
    assert CurriculumSpec(smooth_fraction=1.0).alpha_at(1.0) == 100.0
    for bad in ({"alpha_start": 0}, {"alpha_end": 0.5}, {"smooth_fraction": 1.5}, {"alphas": 3}):
        with pytest.raises(ValueError, match="curriculum"):
            CurriculumSpec.from_dict(bad)
    run = train(TrainArgs(scenario="small", hyperparams=_hyperparams(tmp_path), eval_freq=0, references="",
                          out=str(tmp_path / "run"), progress_bar=False))
    ev = json.loads((run / "evaluations.json").read_text())
    total = ev["total_timesteps"]
    assert [h["timesteps"] for h in ev["curriculum"]] == list(range(0, total // 2 + 1, 240))
    for h in ev["curriculum"]:
        assert h["alpha"] == spec.alpha_at(h["timesteps"] / total)
    assert ev["curriculum"][-1]["alpha"] is None and ev["curriculum"][0]["alpha"] == 2.0


def test_recipes_of_the_shipped_file_apply_over_the_block():
    from baselines.cli import UsageError
    from baselines.training.rundir import load_hyperparams, prepare_run

    base = load_hyperparams(None, "random")
    cur = load_hyperparams(None, "random", "mappo_curriculum")
    assert cur["critic"] == "state" and CurriculumSpec.from_dict(cur["curriculum"]).alpha_end == 100.0
    assert {k: v for k, v in cur.items() if k not in ("critic", "curriculum")} == base
    with pytest.raises(UsageError, match=r"--recipe='nope'.*accepted: \[.*'mappo'"):
        prepare_run(TrainArgs(scenario="random", recipe="nope"))


def test_recipe_round_trip_and_equal_seeds_give_equal_training(tmp_path):
    hp = _hyperparams(tmp_path)
    runs = [train(TrainArgs(scenario="small", hyperparams=hp, eval_freq=0, references="", seed=s,
                            out=str(tmp_path / f"run{k}"), progress_bar=False)) for k, s in enumerate((0, 0, 1))]
    actors = [load_run(r, "final")[0] for r in runs]
    obs = pe_env.BatchedPursuitEvasion(SMALL, 4).reset(seed=20000)
    acts = [a(obs) for a in actors]
    np.testing.assert_array_equal(acts[0], acts[1])
    assert not np.array_equal(acts[0], acts[2])
    j = [batched_hard_j(a, SMALL, 20000, 4) for a in actors]
    np.testing.assert_array_equal(j[0], j[1])
    # The live model and the loaded run act alike, step after step (the remembered actions included).
    model, env, _, resolved = build_model(TrainArgs(scenario="small", hyperparams=hp, seed=0))
    assert isinstance(model.policy, CentralCriticPolicy)
    model.learn(240)
    (tmp_path / "live").mkdir()
    model.save(tmp_path / "live" / "model.zip")
    env.save(tmp_path / "live" / "vecnormalize.pkl")
    (tmp_path / "live" / "config.json").write_text(SMALL.to_json())
    (tmp_path / "live" / "args.json").write_text(json.dumps({"mode": "shared", **{
        k: resolved[k] for k in ("agent_ids", "sort_targets", "claims", "prev_action", "critic")}}))
    features = SlotFeatures(SMALL, True, "assigned", False, True)
    live = TeamActor(model, env.normalize_obs, "shared", features, env.observation_space.shape[0] - env.venv.actor_dim)
    loaded = load_run(tmp_path / "live", "final")[0]
    np.testing.assert_array_equal(batched_hard_j(live, SMALL, 20010, 3), batched_hard_j(loaded, SMALL, 20010, 3))
    # The evaluation policy forgets its remembered action at every reset: two plays of a seed agree.
    pol = PPOPolicy(str(runs[0]), which="final")
    from baselines.evaluation.rollout import run_episode

    first, second = (run_episode(SMALL, pol, seed=20001)[0].metrics()["J_hard"] for _ in range(2))
    assert first == second
