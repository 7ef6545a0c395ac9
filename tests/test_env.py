"""The env against the Farama checkers, plus episode end, rendering, bad input and a fuzz."""

from __future__ import annotations

import math
import warnings

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

import pe_env
from pe_env.gym_wrapper import JointPursuitEvasionEnv

with warnings.catch_warnings():
    # pettingzoo.test imports its deprecated old-style environment modules.
    warnings.simplefilter("ignore", DeprecationWarning)
    from pettingzoo.test import api_test, parallel_api_test, parallel_seed_test


@pytest.fixture
def no_warnings():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        yield


@pytest.mark.parametrize("scenario", ["paper", "small"])
def test_parallel_api(scenario, no_warnings):
    parallel_api_test(pe_env.parallel_env(scenario), num_cycles=400)


def test_parallel_seed(no_warnings):
    parallel_seed_test(lambda: pe_env.parallel_env("random"))


def test_aec_api(no_warnings):
    api_test(pe_env.env("small"), num_cycles=300)


def test_gymnasium_and_sb3_check_env(no_warnings):
    env = gymnasium.make("pe_env/PursuitEvasion-v0", scenario="small")
    gym_check_env(env.unwrapped)
    sb3_check_env(JointPursuitEvasionEnv("small"))


def test_spaces_are_built_once_and_bounded():
    env = pe_env.parallel_env("paper")
    for agent in env.possible_agents:
        assert env.observation_space(agent) is env.observation_space(agent)
        assert env.action_space(agent) is env.action_space(agent)
        box = env.observation_space(agent)
        assert box.dtype == np.float32 and np.all(np.isfinite(box.low)) and np.all(np.isfinite(box.high))
    assert env.observation_space("agent_0").shape == (3 + 4 * 4 + 2 * 3 + 4 * 2,)


def test_truncation_at_tf_and_step_after_end():
    env = pe_env.parallel_env("small")
    env.reset(seed=3)
    cfg = env.config
    steps = 0
    while env.agents and steps < cfg.n_steps + 5:
        _, _, term, trunc, infos = env.step({a: np.zeros(2, np.float32) for a in env.agents})
        steps += 1
        assert not any(term.values())
        assert all(v == (steps == cfg.n_steps) for v in trunc.values())
    assert steps == cfg.n_steps and env.agents == []
    assert math.isclose(infos["agent_0"]["t"], cfg.tf)
    with pytest.raises(RuntimeError, match="reset"):
        env.step({})


def test_reset_options_set_positions_and_targets():
    env = pe_env.parallel_env("random")
    pos = np.array([[0.1, 0.2], [-0.5, 0.5], [1.0, -1.0], [0.0, 0.0]])
    a, b, c = np.zeros((4, 2)), np.ones((4, 2)) * 0.1, np.full((4, 2), -0.3)
    obs, _ = env.reset(seed=1, options={"initial_positions": pos, "target_a": a, "target_b": b, "target_c": c})
    np.testing.assert_allclose(env.positions, pos)
    np.testing.assert_allclose(env.privileged.target_c, c)
    np.testing.assert_allclose(obs["agent_1"][:2], pos[1], rtol=1e-6)
    np.testing.assert_allclose(obs["agent_0"][3:5], c[0] - pos[0], rtol=1e-6)


def test_render_rgb_array():
    env = pe_env.parallel_env("paper", render_mode="rgb_array")
    env.reset(seed=0)
    first = env.render()
    assert first.dtype == np.uint8 and first.ndim == 3 and first.shape[2] == 3
    for _ in range(5):
        env.step({a: env.action_space(a).sample() for a in env.agents})
    frame = env.render()
    assert frame.shape == first.shape
    assert not np.array_equal(frame, first)
    assert frame.std() > 5  # something is drawn
    env.close()
    env.close()


def test_render_without_mode_warns_and_returns_none():
    env = pe_env.parallel_env("small")
    env.reset(seed=0)
    with pytest.warns(UserWarning, match="render_mode"):
        assert env.render() is None


@pytest.mark.parametrize(
    "bad",
    [np.zeros(3), np.array([np.nan, 0.0]), np.array([np.inf, 0.0]), np.array([1.5, 0.0])],
    ids=["shape", "nan", "inf", "range"],
)
def test_bad_actions_raise(bad):
    env = pe_env.parallel_env("small")
    env.reset(seed=0)
    actions = {a: np.zeros(2, np.float32) for a in env.agents}
    actions["agent_0"] = bad
    with pytest.raises(ValueError, match="actions"):
        env.step(actions)


def test_unknown_or_missing_agent_keys_raise():
    env = pe_env.parallel_env("small")
    env.reset(seed=0)
    with pytest.raises(ValueError, match="keys"):
        env.step({"agent_0": np.zeros(2), "agent_1": np.zeros(2), "agent_9": np.zeros(2)})
    with pytest.raises(ValueError, match="keys"):
        env.step({"agent_0": np.zeros(2)})


@pytest.mark.parametrize(
    "override, match",
    [
        ({"n_agents": 0}, "n_agents"),
        ({"agent_range": -1.0}, "agent_range"),
        ({"observer_aperture": 4.0}, "observer_aperture"),
        ({"dt": 0.007}, "dt"),
        ({"tf": -1.0}, "tf"),
        ({"indicator": "soft"}, "indicator"),
        ({"max_speed": float("nan")}, "max_speed"),
        ({"quadrature_points": 0}, "quadrature_points"),
        ({"initial_positions": [[5.0, 0.0]] * 4}, "initial_positions"),
        ({"target_c": [[0.0, 0.0]] * 3}, "target_c"),
        ({"target_bound": 1.0}, "target"),
    ],
)
def test_invalid_config_values_raise(override, match):
    with pytest.raises(ValueError, match=match):
        pe_env.parallel_env("paper", **override)


def test_unknown_config_key_and_scenario_raise():
    with pytest.raises(TypeError, match="unknown config key"):
        pe_env.parallel_env("paper", n_agent=3)
    with pytest.raises(ValueError, match="scenario"):
        pe_env.parallel_env("nope")


def test_invalid_reset_options_raise():
    env = pe_env.parallel_env("paper")
    with pytest.raises(ValueError, match="initial_positions"):
        env.reset(options={"initial_positions": np.full((4, 2), 3.0)})
    with pytest.raises(ValueError, match="together"):
        env.reset(options={"target_a": np.zeros((4, 2))})
    with pytest.raises(ValueError, match="target_bound"):
        env.reset(options={"target_a": np.zeros((4, 2)), "target_b": np.zeros((4, 2)),
                           "target_c": np.full((4, 2), 9.0)})


def test_fuzz_no_nan_and_inside_spaces():
    rng = np.random.default_rng(12345)
    for episode in range(6):
        scenario = ["random", "small", "paper"][episode % 3]
        env = pe_env.parallel_env(scenario)
        obs, _ = env.reset(seed=int(rng.integers(1 << 31)))
        box = env.observation_space("agent_0")
        steps = 0
        while env.agents and steps < 400:
            # Extreme actions (corners, zeros) push agents against the arena walls.
            choice = rng.integers(3)
            acts = {a: (rng.uniform(-1, 1, 2) if choice == 0 else rng.choice([-1.0, 0.0, 1.0], 2)).astype(np.float32)
                    for a in env.agents}
            obs, rew, _, _, infos = env.step(acts)
            steps += 1
            for agent, o in obs.items():
                assert box.contains(o), (agent, o)
                assert math.isfinite(rew[agent]) and rew[agent] <= 0
                assert all(math.isfinite(v) for v in infos[agent].values())
            assert env.state_space.contains(env.state())
            assert np.all(np.abs(env.positions) <= env.config.arena_half + 1e-12)


def _key_types(info: dict) -> dict[str, type]:
    return {k: type(v) for k, v in info.items()}


def test_reset_infos_carry_the_step_infos_keys_and_types():
    # TorchRL's PettingZooWrapper builds its info specs from reset's infos and then fills them from step's.
    par = pe_env.parallel_env("small")
    _, reset_infos = par.reset(seed=0)
    _, _, _, _, step_infos = par.step({a: np.full(2, 0.5, np.float32) for a in par.agents})
    assert reset_infos.keys() == step_infos.keys() == set(par.possible_agents)
    for agent in par.possible_agents:
        assert _key_types(reset_infos[agent]) == _key_types(step_infos[agent])
        assert reset_infos[agent]["t"] == par.config.t0 and step_infos[agent]["t"] > par.config.t0
        assert all(v == 0.0 for k, v in reset_infos[agent].items() if k != "t")
    assert step_infos["agent_0"]["energy"] > 0.0

    aec = pe_env.env("small")
    aec.reset(seed=0)
    at_reset = {a: _key_types(aec.infos[a]) for a in aec.possible_agents}
    for _agent in aec.possible_agents:  # one full cycle: the parallel step runs at the last agent
        aec.step(np.zeros(2, np.float32))
    assert aec.infos["agent_0"]["t"] > par.config.t0
    assert at_reset == {a: _key_types(aec.infos[a]) for a in aec.possible_agents}

    gym_env = JointPursuitEvasionEnv("small")
    _, info0 = gym_env.reset(seed=0)
    _, _, _, _, info1 = gym_env.step(np.zeros(gym_env.action_space.shape, np.float32))
    assert _key_types(info0) == _key_types(info1) and set(info0) == set(step_infos["agent_0"])
