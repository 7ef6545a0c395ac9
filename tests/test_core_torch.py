"""The core on torch: float64 tensors give numpy's numbers, autograd gives the analytic gradients (eqs. 31–32)."""

from __future__ import annotations

import numpy as np
import pytest

from baselines.leaderboard.suite import load_suite
from baselines.policies.pursuit import greedy_actions
from pe_env import core
from pe_env.batched import BatchedPursuitEvasion
from pe_env.config import SCENARIOS, make_config

torch = pytest.importorskip("torch")

COPIES, STEPS = 3, 40  # each episode: this many copies, capped at this many steps


def _t(u: np.ndarray) -> torch.Tensor:
    return torch.tensor(u, dtype=torch.float64)


def _check_parts(want: core.StepParts, got: core.StepParts) -> None:
    """Every term of two StepParts (and of their AgentParts) agrees to 1e-9."""
    for name, w in want._asdict().items():
        g = getattr(got, name)
        if w is None:
            assert g is None, name
        elif name == "agents":
            for k, wa in w._asdict().items():
                np.testing.assert_allclose(getattr(g, k).numpy(), wa, rtol=0, atol=1e-9, err_msg=f"agents.{k}")
        else:
            assert isinstance(g, torch.Tensor) and g.dtype == torch.float64, name
            np.testing.assert_allclose(g.numpy(), w, rtol=0, atol=1e-9, err_msg=name)


def _replay(cfg, seed: int, policy: str) -> None:
    """Play the numpy batched env; at every step the torch core gives the same StepParts and positions.

    The torch agents are moved by the torch core alone (their own trajectory), from the same start and actions.
    """
    env = BatchedPursuitEvasion(cfg, COPIES, agent_parts=True)
    obs = env.reset(seed=seed)
    a, b, c = (_t(u) for u in (env._a, env._b, env._c))
    rng = np.random.default_rng(seed)
    x_torch, prev = _t(env.positions), None
    for _ in range(min(STEPS, cfg.n_steps)):
        if policy == "greedy":
            act = greedy_actions(cfg, obs, prev)[0].astype(float)
        else:  # uniform, with some still agents and some at full speed along a diagonal (the speed disc binds)
            act = rng.uniform(-1.0, 1.0, (COPIES, cfg.n_agents, 2))
            act[0, 0] = 0.0
            act[-1, -1] = 1.0
        x = env.positions
        tq = core.quadrature_times(cfg, env.t)  # (B, Q)
        world = core.exogenous(cfg, tq, env._a, env._b, env._c)
        want = core.advance(cfg, x, act, *world, agents=True)
        tq_t = core.quadrature_times(cfg, _t(env.t))
        world_t = core.exogenous(cfg, tq_t, a, b, c)
        for w, g in zip(world, world_t):
            np.testing.assert_allclose(g.numpy(), w, rtol=0, atol=1e-12)
        x_new, v, parts = core.advance(cfg, x_torch, _t(act), *world_t, agents=True)
        _check_parts(want[2], parts)
        np.testing.assert_allclose(v.numpy(), want[1], rtol=0, atol=1e-9)
        prev, (obs, _, _, info) = obs, env.step(act)
        np.testing.assert_allclose(x_new.numpy(), env.positions, rtol=0, atol=1e-9)
        cost_hard, cost_smooth = core.step_costs(cfg, parts)
        np.testing.assert_allclose(cost_hard.numpy(), info["cost_hard"], rtol=0, atol=1e-9)
        np.testing.assert_allclose(cost_smooth.numpy(), info["cost_smooth"], rtol=0, atol=1e-9)
        x_torch = x_new


@pytest.mark.parametrize("scenario", sorted(SCENARIOS))
def test_torch_float64_equals_numpy_on_random_episodes(scenario):
    _replay(make_config(scenario), seed=11, policy="random")


@pytest.mark.parametrize("task", ["paper", "random", "small"])
def test_torch_float64_equals_numpy_on_held_out_greedy_episodes(task):
    """Hidden-style episodes: a suite task's pinned game at its first test seed, greedy's play (agents on targets)."""
    spec = load_suite().task(task)
    _replay(spec.config, seed=spec.test.first, policy="greedy")


def test_trajectory_parts_and_count_gradients_equal_numpy():
    cfg = make_config("random")
    rng = np.random.default_rng(2)
    # A feasible trajectory: steps of at most max_speed · dt from a start in the arena.
    steps = rng.uniform(-0.7, 0.7, (2, 8, cfg.n_agents, 2)) * cfg.max_speed * cfg.dt
    xs = np.cumsum(np.concatenate([rng.uniform(-3.0, 3.0, (2, 1, cfg.n_agents, 2)), steps], axis=1), axis=1)
    a, b, c = (rng.normal(size=(2, cfg.n_targets, 2)) for _ in range(3))
    _check_parts(core.trajectory_parts(cfg, xs, a, b, c), core.trajectory_parts(cfg, *map(_t, (xs, a, b, c))))
    x, t = xs[:, 0], rng.uniform(cfg.t0, cfg.tf, 2)
    theirs = core.count_gradients(cfg, *map(_t, (x, t, a, b, c)))
    for want, got in zip(core.count_gradients(cfg, x, t, a, b, c), theirs):
        np.testing.assert_allclose(got.numpy(), want, rtol=0, atol=1e-9)
    # At the walls: agents within a step of the arena's edge, pushed out and along it.
    x = rng.uniform(cfg.arena_half - 0.02, cfg.arena_half, (50, cfg.n_agents, 2)) * rng.choice([-1, 1], (50, 1, 2))
    act = rng.uniform(-1.0, 1.0, x.shape)
    for want, got in zip(core.apply_action(cfg, x, act), core.apply_action(cfg, _t(x), _t(act))):
        np.testing.assert_allclose(got.numpy(), want, rtol=0, atol=1e-9)
    assert (np.abs(core.apply_action(cfg, x, act)[0]) == cfg.arena_half).any()  # some agents did stop at a wall


@pytest.mark.parametrize("alpha", [1.0, 7.0])
def test_autograd_of_smooth_counts_equals_count_gradients(alpha):
    """d m / d x and d n / d x by autograd through eqs. (29)–(30) equal eqs. (31)–(32) to 1e-6."""
    cfg = make_config("random")
    rng = np.random.default_rng(3)
    t = rng.uniform(cfg.t0, cfg.tf, 6)
    a, b, c = (rng.normal(scale=0.5, size=(6, cfg.n_targets, 2)) for _ in range(3))
    # Agents near targets and observers, where both counts change: the gradients are not all ~0.
    xi = core.target_positions(a, b, c, t)[:, : cfg.n_agents]
    s = core.observer_positions(cfg, t)[:, :1]
    x = np.where(np.arange(cfg.n_agents)[:, None] % 2 == 0, xi, 0.7 * s) + rng.normal(scale=0.6, size=xi.shape)
    grad_m, grad_n = core.count_gradients(cfg, x, t, a, b, c, alpha=alpha)
    assert np.abs(grad_m).max() > 1e-2 and np.abs(grad_n).max() > 1e-2
    xt = _t(x).requires_grad_(True)
    m, n = core.counts(cfg, xt, *map(_t, (t, a, b, c)), smooth=True, alpha=alpha)
    # The copies are independent, so the gradient of the sum over copies is each copy's own.
    (auto_m,) = torch.autograd.grad(m.sum(), xt)
    (auto_n,) = torch.autograd.grad(n.sum(), xt)
    np.testing.assert_allclose(auto_m.numpy(), grad_m, rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(auto_n.numpy(), grad_n, rtol=1e-6, atol=1e-6)


def test_gradcheck_smooth_step_cost():
    """torch.autograd.gradcheck on the smooth ∫L dt of one step (eq. 12) in the start positions and the actions."""
    cfg = make_config("small")
    spec = load_suite().task("small")
    env = BatchedPursuitEvasion(spec.config, 2)
    env.reset(seed=spec.test.first)
    world = core.exogenous(cfg, core.quadrature_times(cfg, _t(env.t)), *map(_t, (env._a, env._b, env._c)))
    rng = np.random.default_rng(4)
    # Inside the speed disc and away from the walls, where the step is smooth (the clips are kinks).
    x = _t(rng.uniform(-2.0, 2.0, (2, cfg.n_agents, 2))).requires_grad_(True)
    act = _t(rng.uniform(-0.6, 0.6, (2, cfg.n_agents, 2))).requires_grad_(True)

    def smooth_cost(x: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
        return core.step_costs(cfg, core.advance(cfg, x, act, *world, agents=True)[2])[1]

    assert torch.autograd.gradcheck(smooth_cost, (x, act))


def test_float32_and_zero_actions_keep_finite_gradients():
    cfg = make_config("paper")
    x = torch.zeros((2, cfg.n_agents, 2), dtype=torch.float32)
    act = torch.zeros_like(x, requires_grad=True)  # ||a|| = 0: the speed disc's sqrt must not give NaN
    t = torch.zeros(2)
    world = core.exogenous(cfg, core.quadrature_times(cfg, t), *(torch.full((2, cfg.n_targets, 2), 0.1) for _ in "abc"))
    parts = core.advance(cfg, x, act, *world)[2]
    assert parts.missed_smooth.dtype == torch.float32
    (g,) = torch.autograd.grad(core.step_costs(cfg, parts)[1].sum(), act)
    assert torch.isfinite(g).all()


def test_numpy_arrays_beside_tensors_are_refused_by_name():
    cfg = make_config("paper")
    x = torch.zeros((cfg.n_agents, 2), dtype=torch.float64)
    with pytest.raises(TypeError, match="^action must be a torch.Tensor"):
        core.apply_action(cfg, x, np.zeros((cfg.n_agents, 2)))
