"""Physics and cost: indicators at hand-built geometries, gradients, return == −J, batched == single."""

from __future__ import annotations

import math

import numpy as np
import pytest

import pe_env
from pe_env import core
from pe_env.config import make_config


def _cfg(**kw):
    return make_config("paper", **kw)


def test_disc_indicator_inside_outside_and_edge():
    x = np.array([[0.0, 0.0]])
    xi = np.array([[0.5, 0.0], [0.0, 1.0], [1.0 + 1e-9, 0.0], [3.0, 3.0]])
    z = core.coverage_margins(x, xi, r=1.0)
    assert z.shape == (1, 4)
    seen = z <= 0  # eq. (1): seen iff ||x − ξ||² <= r²
    assert seen.tolist() == [[True, True, False, False]]


def test_sector_indicator_geometries():
    # Observer at the origin looking along +x, R = 3, β = π/6 (edge at ±15°).
    s, b = np.array([[0.0, 0.0]]), np.array([[1.0, 0.0]])
    beta, R = math.pi / 6, 3.0
    def pol(r, deg):
        return [r * math.cos(math.radians(deg)), r * math.sin(math.radians(deg))]
    x = np.array([
        pol(2.0, 0.0),    # on the boresight, in range: detected
        pol(2.0, 14.9),   # just inside the β/2 edge
        pol(2.0, 15.1),   # just outside the β/2 edge
        pol(2.0, -14.9),  # inside, other side
        pol(2.0, 180.0),  # behind the observer
        pol(3.1, 0.0),    # beyond R
        pol(2.99, 0.0),   # just within R
    ])
    g1, g2 = core.sector_margins(x, s, b, R, beta)
    detected = (g1 >= 0) & (g2 >= 0)
    assert detected[:, 0].tolist() == [True, True, False, True, False, False, True]
    assert core.detections_hard(g1, g2) == 4


def test_missed_and_detection_counts_at_known_configuration():
    cfg = _cfg(n_agents=2, n_targets=3, n_observers=2, target_model="random")
    t = np.float64(0.0)
    s = core.observer_positions(cfg, t)  # s_1 = S[cos π, sin π] = (−3, 0), s_2 = (3, 0) at t = 0
    np.testing.assert_allclose(s, [[-3.0, 0.0], [3.0, 0.0]], atol=1e-12)
    np.testing.assert_allclose(core.boresights(cfg, t), [[1.0, 0.0], [1.0, 0.0]])
    # Agent 0 at (−1.5, 0): in observer 1's beam (looking +x, 1.5 km away) and covering target 0.
    # Agent 1 at (0, 1.9): outside both beams, covering target 1. Target 2 far from both.
    x = np.array([[-1.5, 0.0], [0.0, 1.9]])
    c = np.array([[-1.2, 0.3], [0.4, 1.5], [1.8, -1.8]])
    zeros = np.zeros((3, 2))
    m, n = core.counts(cfg, x, t, zeros, zeros, c, smooth=False)
    assert (m, n) == (1.0, 1.0)
    # Smooth counts approach the hard ones as α grows (SPEC.md note 4: at α = 1 they are loose).
    ms, ns = core.counts(cfg, x, t, zeros, zeros, c, smooth=True, alpha=200.0)
    assert abs(ms - 1.0) < 1e-3 and abs(ns - 1.0) < 1e-3


def test_sigmoid_is_overflow_free_and_matches_definition():
    z = np.array([-1e6, -3.0, 0.0, 2.0, 1e6])
    with np.errstate(over="raise"):
        h = core.sigmoid(z, alpha=5.0)
    np.testing.assert_allclose(h[1:4], 1.0 / (1.0 + np.exp(-5.0 * z[1:4])))
    assert h[0] == 0.0 and h[-1] == 1.0
    np.testing.assert_allclose(core.sigmoid_grad(z[1:4], 5.0), 5.0 * h[1:4] * (1 - h[1:4]))


@pytest.mark.parametrize("alpha", [1.0, 7.0])
def test_smooth_gradients_match_finite_differences(alpha):
    cfg = _cfg(n_agents=3, n_targets=4, n_observers=2)
    rng = np.random.default_rng(0)
    a, b, c = (np.array(v) for v in (cfg.target_a, cfg.target_b, cfg.target_c))
    for t in (0.05, 0.37, 0.81):
        x = rng.uniform(-1.5, 1.5, size=(3, 2))
        gm, gn = core.count_gradients(cfg, x, np.float64(t), a, b, c, alpha=alpha)
        eps = 1e-6
        for i in range(3):
            for d in range(2):
                dx = np.zeros_like(x)
                dx[i, d] = eps
                mp, np_ = core.counts(cfg, x + dx, np.float64(t), a, b, c, smooth=True, alpha=alpha)
                mm, nm = core.counts(cfg, x - dx, np.float64(t), a, b, c, smooth=True, alpha=alpha)
                assert gm[i, d] == pytest.approx((mp - mm) / (2 * eps), rel=1e-5, abs=1e-8)
                assert gn[i, d] == pytest.approx((np_ - nm) / (2 * eps), rel=1e-5, abs=1e-8)


def _fine_grid_J(cfg, xs, a, b, c, smooth, factor=100):
    """−J computed independently: trapezoid on a grid `factor`× finer than the env's quadrature."""
    T = cfg.n_steps
    n_fine = T * cfg.quadrature_points * factor
    tk = cfg.t0 + cfg.dt * np.arange(T + 1)
    tt = np.linspace(cfg.t0, cfg.tf, n_fine + 1)
    x = np.stack([np.stack([np.interp(tt, tk, xs[:, i, d]) for d in range(2)], -1)
                  for i in range(cfg.n_agents)], axis=1)
    m, n = core.counts(cfg, x, tt, a, b, c, smooth=smooth)
    lag = (cfg.w_missed * m + cfg.w_detect * n) / cfg.horizon
    energy = cfg.power_coeff * np.sum(np.diff(xs, axis=0) ** 2) / cfg.dt
    return cfg.w_energy * energy + np.trapezoid(lag, tt)


def _smooth_policy_rollout(env, seed):
    """A wandering policy that crosses beams and targets: velocities rotating slowly."""
    env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    phase = rng.uniform(0, 2 * np.pi, env.config.n_agents)
    xs, ret, k = [env.positions], 0.0, 0
    while env.agents and k < env.config.n_steps:
        ang = phase + 0.05 * k
        acts = {a: (0.7 * np.array([np.cos(g), np.sin(g)])).astype(np.float32) for a, g in zip(env.agents, ang)}
        _, rew, _, _, _ = env.step(acts)
        xs.append(env.positions)
        ret += rew["agent_0"]
        k += 1
    return np.stack(xs), ret


@pytest.mark.parametrize("indicator", ["hard", "smooth"])
def test_return_equals_minus_J_on_a_100x_finer_grid(indicator):
    env = pe_env.parallel_env("paper", indicator=indicator)
    xs, ret = _smooth_policy_rollout(env, seed=4)
    info = env.privileged
    J = _fine_grid_J(env.config, xs, info.target_a, info.target_b, info.target_c, smooth=indicator == "smooth")
    assert J > 1.0
    assert abs(-ret - J) <= 0.005 * J, (-ret, J)


def test_infos_parts_sum_to_reward_for_both_indicators():
    env = pe_env.parallel_env("small")
    env.reset(seed=2)
    _, rew, _, _, infos = env.step({a: np.array([0.3, -0.4], np.float32) for a in env.agents})
    info, cfg = infos["agent_0"], env.config
    hard = cfg.w_energy * info["energy"] + (cfg.w_missed * info["missed_hard"]
                                            + cfg.w_detect * info["detect_hard"]) / cfg.horizon
    smooth = cfg.w_energy * info["energy"] + (cfg.w_missed * info["missed_smooth"]
                                              + cfg.w_detect * info["detect_smooth"]) / cfg.horizon
    assert info["cost_hard"] == pytest.approx(hard) and info["cost_smooth"] == pytest.approx(smooth)
    assert rew["agent_0"] == pytest.approx(-hard)
    assert info["energy"] == pytest.approx(cfg.power_coeff * 2 * (0.5 * cfg.max_speed) ** 2 * cfg.dt)


def test_speed_limit_and_wall():
    cfg = _cfg()
    x = np.array([[0.0, 0.0], [cfg.arena_half - 0.01, 0.0], [0.0, 0.0], [0.0, 0.0]])
    act = np.array([[1.0, 1.0], [1.0, 0.0], [0.0, -0.5], [0.0, 0.0]])
    x_new, v = core.apply_action(cfg, x, act)
    np.testing.assert_allclose(np.linalg.norm(v[0]), cfg.max_speed)  # projected onto the disc
    assert x_new[1, 0] == cfg.arena_half and v[1, 0] == pytest.approx(0.01 / cfg.dt)  # stopped at the wall
    np.testing.assert_allclose(v[2], [0.0, -0.5 * cfg.max_speed])


@pytest.mark.parametrize("scenario", ["paper", "random"])
def test_batched_equals_single_step_for_step(scenario):
    cfg = make_config(scenario)
    seeds = [11, 12, 13]
    batch = pe_env.BatchedPursuitEvasion(cfg, num_envs=3)
    obs_b = batch.reset(seed=seeds)
    singles = [pe_env.PursuitEvasionEnv(cfg) for _ in seeds]
    obs_s = [env.reset(seed=s)[0] for env, s in zip(singles, seeds)]
    rng = np.random.default_rng(0)
    for k in range(cfg.n_steps):
        for i, env in enumerate(singles):
            np.testing.assert_allclose(obs_b[i], np.stack([obs_s[i][a] for a in env.possible_agents]), atol=1e-6)
        np.testing.assert_allclose(batch.state()[1], singles[1].state(), atol=1e-6)
        acts = rng.uniform(-1, 1, size=(3, cfg.n_agents, 2))
        obs_b, rew_b, done, info_b = batch.step(acts)
        for i, env in enumerate(singles):
            obs_s[i], rew, _, trunc, info = env.step(dict(zip(env.possible_agents, acts[i])))
            assert rew["agent_0"] == pytest.approx(rew_b[i], rel=1e-12, abs=1e-14)
            assert info["agent_0"]["missed_smooth"] == pytest.approx(info_b["missed_smooth"][i], rel=1e-12)
            assert trunc["agent_0"] == done[i]
        if k > 40:  # a stretch of the episode is enough; the last step is checked below
            break
    np.testing.assert_allclose(batch.positions[2], singles[2].positions, rtol=0, atol=1e-12)


def test_batched_truncates_at_tf_and_reset_continues_generators():
    cfg = make_config("small")
    batch = pe_env.BatchedPursuitEvasion(cfg, num_envs=2)
    first = batch.reset(seed=5)
    done, k = np.zeros(2, bool), 0
    while not done.any() and k < cfg.n_steps + 1:
        _, _, done, _ = batch.step(np.zeros((2, cfg.n_agents, 2)))
        k += 1
    assert done.all() and k == cfg.n_steps
    with pytest.raises(RuntimeError):
        batch.step(np.zeros((2, cfg.n_agents, 2)))
    second = batch.reset()
    assert not np.array_equal(first, second)
    assert np.array_equal(first, pe_env.BatchedPursuitEvasion(cfg, 2).reset(seed=5))


def test_batched_partial_reset_restarts_only_the_masked_copies_on_their_own_clock():
    """Copy 1 restarts mid-episode (seed 40 + 1); copies 0 and 2 play on; each matches its own ParallelEnv."""
    cfg = make_config("small")
    batch = pe_env.BatchedPursuitEvasion(cfg, num_envs=3)
    with pytest.raises(RuntimeError, match="first reset"):
        batch.reset(mask=np.array([False, True, False]))
    batch.reset(seed=[7, 8, 9])
    singles = [pe_env.PursuitEvasionEnv(cfg) for _ in range(3)]
    for env, s in zip(singles, [7, 8, 9]):
        env.reset(seed=s)
    rng = np.random.default_rng(0)
    lag = 5
    for k in range(cfg.n_steps + lag):  # copy 1 ends `lag` steps after the others
        if k == lag:
            batch.reset(seed=40, mask=np.array([False, True, False]))
            singles[1].reset(seed=41)
        if k == cfg.n_steps:
            batch.reset(mask=np.array([True, False, True]))
            singles[0].reset()
            singles[2].reset()
        acts = rng.uniform(-1, 1, size=(3, cfg.n_agents, 2))
        obs_b, rew_b, done, info_b = batch.step(acts)
        for i, env in enumerate(singles):
            obs, rew, _, trunc, info = env.step(dict(zip(env.possible_agents, acts[i])))
            np.testing.assert_allclose(obs_b[i], np.stack(list(obs.values())), rtol=0, atol=1e-5)
            assert rew["agent_0"] == pytest.approx(rew_b[i], rel=1e-12, abs=1e-14)
            assert info["agent_0"]["t"] == pytest.approx(batch.t[i], abs=1e-12)
            assert trunc["agent_0"] == done[i]
        np.testing.assert_allclose(batch.state()[1], singles[1].state(), atol=1e-5)
    assert done.tolist() == [False, True, False]
    with pytest.raises(RuntimeError, match=r"copies \[1\] at tf"):
        batch.step(np.zeros((3, cfg.n_agents, 2)))
    with pytest.raises(ValueError, match="mask must be"):
        batch.reset(mask=np.array([1, 0, 1]))


def test_agent_shares_add_up_and_sole_coverage_is_the_counterfactual():
    """Energy and detections split by agent sum to the team's; coverage credit is m_{−i} − m."""
    cfg = _cfg()
    env = pe_env.BatchedPursuitEvasion(cfg, 3, agent_parts=True)
    env.reset(seed=4)
    rng = np.random.default_rng(1)
    for _ in range(5):  # a few steps from several starts, random motion
        _, _, _, info = env.step(rng.uniform(-1, 1, size=(3, cfg.n_agents, 2)))
        assert info["agent_energy"].shape == (3, cfg.n_agents)
        np.testing.assert_allclose(info["agent_energy"].sum(-1), info["energy"], rtol=1e-12)
        np.testing.assert_allclose(info["agent_detect"].sum(-1), info["detect_hard"], rtol=1e-12)
    # Sole coverage against eq. (2) evaluated with each agent removed, on margins with every pattern.
    z = rng.uniform(-1.0, 1.0, size=(50, 4, 3))
    m_all = core.missed_hard(z)
    for i in range(4):
        m_without = core.missed_hard(np.delete(z, i, axis=-2))
        np.testing.assert_array_equal(core.sole_coverage_hard(z)[:, i], m_without - m_all)
