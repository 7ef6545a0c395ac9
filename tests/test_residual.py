"""Greedy from the observations alone (``greedy-obs``) and the residual student built on it."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import pe_env
from baselines.evaluation.registry import make_policy
from baselines.evaluation.rollout import run_episode
from baselines.policies.features import SlotFeatures
from baselines.policies.heuristics import GreedyPolicy
from baselines.policies.ppo import TeamActor, batched_hard_j
from baselines.policies.pursuit import greedy_actions, observed_laws
from baselines.training.demos import load_demonstrations
from baselines.training.imitation import teacher_slots
from baselines.training.sb3_vec_env import PEVecEnv
from pe_env.env import PursuitEvasionEnv

SMALL = pe_env.make_config("small")
SAMPLE = Path(__file__).resolve().parent / "data" / "demos_small"


def _team(obs: dict, env: PursuitEvasionEnv) -> np.ndarray:
    return np.stack([obs[a] for a in env.possible_agents])


@pytest.mark.parametrize("scenario", ["small", "random"])
def test_observed_laws_are_the_targets_laws_from_the_second_step(scenario):
    cfg = pe_env.make_config(scenario)
    env = PursuitEvasionEnv(cfg)
    prev, _ = env.reset(seed=10003)
    prev = _team(prev, env)
    a0, _, _, _ = observed_laws(cfg, prev, None)
    assert np.array_equal(a0, np.zeros_like(a0))  # nothing to tell the acceleration from at the first step
    info = env.privileged
    for _ in range(3):
        obs, *_ = env.step({a: np.zeros(2, np.float32) for a in env.possible_agents})
        obs = _team(obs, env)
        a, b, c, t = observed_laws(cfg, obs, prev)
        assert t == pytest.approx(env.t, abs=1e-5)
        # float32 observations: the velocity difference over dt carries their rounding
        assert np.allclose(a, info.target_a, atol=2e-3 * max(1.0, np.abs(info.target_a).max()))
        assert np.allclose(pe_env.core.target_positions(a, b, c, env.t), info.target_positions(env.t), atol=1e-4)
        prev = obs


def test_greedy_actions_are_greedys_on_the_true_laws_and_batch_like_one_team():
    """From the second step the observed laws give greedy's (hysteresis-free) actions; B teams = one at a time."""
    env = PursuitEvasionEnv(SMALL)
    greedy = GreedyPolicy(hysteresis=0.0)
    teams, prevs, agree = [], [], 0
    for seed in (10000, 10001, 10002):
        obs, _ = env.reset(seed=seed)
        greedy.reset(env.privileged)
        prev = None
        for _ in range(6):  # a few steps per episode
            o = _team(obs, env)
            mine, _ = greedy_actions(SMALL, o, prev)
            theirs = greedy.act(o, env.t)
            if prev is not None:
                agree += np.allclose(mine, theirs, atol=1e-3)
                teams.append(o)
                prevs.append(prev)
            prev = o
            obs, *_ = env.step(dict(zip(env.possible_agents, mine)))
    assert agree == len(teams)
    batched, assignment = greedy_actions(SMALL, np.stack(teams), np.stack(prevs))
    assert batched.shape == (len(teams), SMALL.n_agents, 2) and batched.dtype == np.float32
    assert assignment.shape == (len(teams), SMALL.n_agents)
    assert np.array_equal(batched, np.stack([greedy_actions(SMALL, o, p)[0] for o, p in zip(teams, prevs)]))


def test_the_base_with_hysteresis_keeps_greedys_assignment_and_batches_like_one_team():
    """With hysteresis the observation-only base carries the assignment as ``GreedyPolicy`` does: from the same
    assignment on the same step it keeps or switches as greedy does (the laws it sees are greedy's from the
    second step), and B teams stepped together carry B assignments, each as if alone."""
    cfg = SMALL
    env = PursuitEvasionEnv(cfg)
    teams, prevs, currents, mine_all, switched = [], [], [], [], 0
    for seed in (10000, 10001):
        obs, _ = env.reset(seed=seed)
        greedy = GreedyPolicy(hysteresis=0.4)
        greedy.reset(env.privileged)
        prev = current = None
        for _ in range(cfg.n_steps):  # one episode (30 steps); greedy switches at steps 18 and 11
            o = _team(obs, env)
            before = None if greedy._assignment is None else greedy._assignment.copy()
            theirs = greedy.act(o, env.t)
            if prev is not None:
                mine, current = greedy_actions(cfg, o, prev, current=before, hysteresis=0.4)
                assert np.array_equal(current, greedy._assignment)
                assert np.allclose(mine, theirs, atol=1e-3)
                switched += int(before is not None and not np.array_equal(current, before))
                teams.append(o)
                prevs.append(prev)
                currents.append(before)
                mine_all.append(current)
            prev = o
            obs, *_ = env.step(dict(zip(env.possible_agents, theirs)))
    assert switched > 0  # the assignment does change now and then, and the base follows greedy there too
    _, batched = greedy_actions(cfg, np.stack(teams[1:]), np.stack(prevs[1:]), current=np.stack(currents[1:]),
                                hysteresis=0.4)
    assert np.array_equal(batched, np.stack(mine_all[1:]))


def test_greedy_obs_uses_no_privileged_information_and_plays_as_greedy():
    seeds = range(10000, 10006)
    obs_j = [run_episode(SMALL, make_policy("greedy-obs"), s)[0].metrics()["J_hard"] for s in seeds]
    j = [run_episode(SMALL, make_policy("greedy"), s)[0].metrics()["J_hard"] for s in seeds]
    # it plays through the harness's PublicInfo guard; its J is greedy's within a few percent on average
    assert abs(np.mean(obs_j) - np.mean(j)) < 0.05 * np.mean(j), (obs_j, j)


class _Zero:
    """A model whose every output is 0: the residual actor then plays its base."""

    def predict(self, x, deterministic=True):
        return np.zeros((x.shape[0], 2), np.float32), None


@pytest.mark.parametrize("residual", [True, {"lead": 1 / 60, "hold": 0.6, "hysteresis": 0.4}],
                         ids=["defaults", "hysteresis"])
def test_zero_residual_plays_greedy_obs_in_the_training_env_and_the_actor(residual):
    seeds = [10000, 10001]
    feats = SlotFeatures(SMALL, sort_targets="assigned", residual=residual)
    kwargs = {} if residual is True else residual
    harness = [run_episode(SMALL, make_policy("greedy-obs", **kwargs), s)[0].metrics()["J_hard"] for s in seeds]
    actor_j = batched_hard_j(TeamActor(_Zero(), None, "shared", feats), SMALL, seeds[0], len(seeds))
    assert np.allclose(actor_j, harness, rtol=1e-9)
    venv = PEVecEnv(SMALL, len(seeds), sort_targets="assigned", residual=residual)
    assert venv.observation_space.shape == (feats.bounds(venv.batched.obs_low, venv.batched.obs_high)[0].size,)
    venv.seed(seeds[0])
    x = venv.reset()
    assert x.shape == venv.observation_space.shape[:0] + (venv.num_envs,) + venv.observation_space.shape
    j = np.zeros(len(seeds))
    for _ in range(SMALL.n_steps):  # one episode
        venv.step_async(np.zeros((venv.num_envs, 2), np.float32))
        _, _, dones, infos = venv.step_wait()
        j += np.array([infos[k * SMALL.n_agents]["cost_hard"] for k in range(len(seeds))])
    assert dones.all() and np.allclose(j, harness, rtol=1e-9)


def test_residual_demonstrations_are_the_teachers_corrections_to_the_base():
    data = load_demonstrations(SAMPLE).subset(slice(0, 2))
    plain = teacher_slots(data, SlotFeatures(SMALL, sort_targets="assigned"), "team")
    feats = SlotFeatures(SMALL, sort_targets="assigned", residual=True)
    res = teacher_slots(data, feats, "team")
    n = SMALL.n_agents
    # the base action sits just before the one-hot index in every input
    base = res.obs[..., -n - 2:-n]
    assert np.allclose(res.actions + base, plain.actions, atol=1e-6)
    assert np.abs(res.actions - plain.actions).max() > 0.1  # the base is not zero
    assert np.allclose(res.j_hard, plain.j_hard)
    tuned = teacher_slots(data, SlotFeatures(SMALL, sort_targets="assigned", residual={"hysteresis": 0.4}), "team")
    assert np.allclose(tuned.actions + tuned.obs[..., -n - 2:-n], plain.actions, atol=1e-6)


def test_residual_settings_are_checked_and_resolved_once():
    from baselines.policies.features import residual_settings
    from baselines.policies.pursuit import HOLD, LEAD

    assert residual_settings(False) is None and residual_settings(None) is None
    # a greedy base's settings read as before "avoid" existed (old run directories, --resume's comparison)
    assert residual_settings(True) == {"lead": LEAD, "hold": HOLD, "hysteresis": 0.0, "leash": True}
    assert residual_settings({"avoid": False}) == residual_settings(True)
    assert residual_settings({"hysteresis": 0.2})["hysteresis"] == 0.2
    assert residual_settings({"avoid": True})["avoid"] is True
    for key in ("avoid", "leash"):
        with pytest.raises(ValueError, match=f"residual {key}='yes' is invalid"):
            residual_settings({key: "yes"})
    with pytest.raises(ValueError, match="unknown keys"):
        residual_settings({"lag": 1.0})
    with pytest.raises(ValueError, match="hysteresis"):
        residual_settings({"hysteresis": -1.0})
    with pytest.raises(ValueError, match="hold"):
        SlotFeatures(SMALL, residual={"hold": 1.5})
    with pytest.raises(ValueError, match="base=None"):
        SlotFeatures(SMALL, residual=True)(np.zeros((1, SMALL.n_agents, 10), np.float32))


def test_the_suite_residual_recipe_takes_the_boards_greedy_settings_for_its_task():
    """``--recipe ppo_residual_suite``: the base plays the suite's tuned greedy for the task (stored with the run);
    a game that is no task of the suite is refused."""
    from baselines.leaderboard.suite import load_suite
    from baselines.training.rundir import TrainArgs
    from baselines.training.sb3 import build_model

    model, env, _, hp = build_model(TrainArgs(scenario="random", recipe="ppo_residual_suite", seed=0, n_envs=1))
    tuned = load_suite().task("random").reference_kwargs["greedy"]
    assert hp["residual"] == {k: tuned[k] for k in ("lead", "hold", "hysteresis", "leash")}
    assert env.venv.features.residual == hp["residual"] and hp["residual"]["hysteresis"] > 0
    with pytest.raises(ValueError, match="residual='suite' needs a game that is a task"):
        build_model(TrainArgs(scenario="random", recipe="ppo_residual_suite", seed=0, n_envs=1,
                              config='{"n_agents": 3}'))


def test_the_avoid_base_batches_like_one_team_and_its_zero_residual_plays_greedy_avoid_obs():
    """``avoid_actions`` on B teams is each team's alone, and a zero residual on it scores greedy-avoid-obs' J (which
    plays the same function) in the actor and in the training env."""
    from baselines.policies.heuristics import GreedyAvoidObsPolicy
    from baselines.policies.pursuit import avoid_actions

    cfg = pe_env.make_config("random")
    env = PursuitEvasionEnv(cfg)
    teams, prevs, currents = [], [], []
    for seed in (10000, 10001):
        obs, _ = env.reset(seed=seed)
        prev = current = None
        for _ in range(12):  # the first 12 of 360 steps
            o = _team(obs, env)
            act, new, _ = avoid_actions(cfg, o, prev, hysteresis=0.2, current=current)
            if current is not None:
                teams.append(o)
                prevs.append(prev)
                currents.append(current)
            prev, current = o, new
            obs, *_ = env.step(dict(zip(env.possible_agents, act)))
    batched = avoid_actions(cfg, np.stack(teams), np.stack(prevs), hysteresis=0.2, current=np.stack(currents))
    alone = [avoid_actions(cfg, o, p, hysteresis=0.2, current=k) for o, p, k in zip(teams, prevs, currents)]
    for got, want in zip(batched, zip(*alone)):
        assert np.array_equal(got, np.stack(want))

    residual = {"avoid": True, "hysteresis": 0.2}
    seeds = [10000, 10001]
    harness = [run_episode(SMALL, GreedyAvoidObsPolicy(hysteresis=0.2), s)[0].metrics()["J_hard"] for s in seeds]
    feats = SlotFeatures(SMALL, sort_targets="assigned", residual=residual)
    actor_j = batched_hard_j(TeamActor(_Zero(), None, "shared", feats), SMALL, seeds[0], len(seeds))
    assert np.allclose(actor_j, harness, rtol=1e-9)
    venv = PEVecEnv(SMALL, len(seeds), sort_targets="assigned", residual=residual)
    venv.seed(seeds[0])
    venv.reset()
    j = np.zeros(len(seeds))
    for _ in range(SMALL.n_steps):  # one episode
        venv.step_async(np.zeros((venv.num_envs, 2), np.float32))
        _, _, dones, infos = venv.step_wait()
        j += np.array([infos[k * SMALL.n_agents]["cost_hard"] for k in range(len(seeds))])
    assert dones.all() and np.allclose(j, harness, rtol=1e-9)
