"""Pure, batch-first physics and cost of the game.

Every function takes arrays with arbitrary leading batch axes ``...`` and returns arrays; nothing here
holds state or loops over agents, targets, observers or batch copies. Shapes: agents ``x`` (..., N, 2)
km, targets' coefficients ``a, b, c`` (..., M, 2), times ``t`` (...) h. Equation numbers are the
paper's (see SPEC.md for the corrections applied).

The smooth-surrogate functions (``sigmoid``, ``coverage_margins``, ``sector_margins``,
``missed_smooth``, ``detections_smooth``) use only arithmetic, ``np.tanh``, ``np.sqrt``, ``sum`` and
``prod``, so they also evaluate on object arrays of CasADi symbols: the oracle builds its NLP from
these very functions.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from pe_env.config import PEConfig

__all__ = [
    "AgentParts",
    "StepParts",
    "advance",
    "agent_detections_hard",
    "apply_action",
    "boresights",
    "count_gradients",
    "counts",
    "coverage_margins",
    "detections_hard",
    "detections_smooth",
    "exogenous",
    "missed_hard",
    "missed_smooth",
    "observer_positions",
    "quadrature_times",
    "running_cost",
    "step_costs",
    "sector_margins",
    "sigmoid",
    "sigmoid_grad",
    "sole_coverage_hard",
    "step_integrals",
    "target_extent",
    "target_positions",
    "target_velocities",
    "trajectory_parts",
]


# --- motion laws -------------------------------------------------------------------------------


def target_positions(a: np.ndarray, b: np.ndarray, c: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Targets' positions ξ_j(t) = a_j t² + b_j t + c_j, eq. (33).

    Args:
        a, b, c: (..., M, 2) coefficients in km/h², km/h, km.
        t: (...) times in h.

    Returns:
        (..., M, 2) positions in km.
    """
    tt = np.asarray(t, dtype=float)[..., None, None]
    return (a * tt + b) * tt + c


def target_velocities(a: np.ndarray, b: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Targets' velocities dξ_j/dt = 2 a_j t + b_j (derivative of eq. 33), (..., M, 2) km/h."""
    return 2.0 * a * np.asarray(t, dtype=float)[..., None, None] + b


def target_extent(a: np.ndarray, b: np.ndarray, c: np.ndarray, t0: float, tf: float) -> tuple[float, float]:
    """Largest |coordinate| (km) and |velocity component| (km/h) of targets (33) over [t0, tf].

    Exact: a quadratic's extremes lie at the end points or at its vertex; its derivative is linear.
    """
    with np.errstate(divide="ignore", invalid="ignore"):
        vertex = np.where(a != 0, -b / (2 * np.where(a != 0, a, 1.0)), t0)
    ts = np.stack([np.full_like(a, t0), np.full_like(a, tf), np.clip(vertex, t0, tf)])
    pos = (a * ts + b) * ts + c
    vel = 2 * a * ts[:2] + b
    return float(np.max(np.abs(pos))), float(np.max(np.abs(vel)))


def observer_positions(cfg: PEConfig, t: np.ndarray) -> np.ndarray:
    """Observers' positions s_k(t) = S [cos(Ωt + 2πk/P), sin(Ωt + 2πk/P)], k = 1..P, eq. (34).

    Args:
        cfg: the game.
        t: (...) times in h.

    Returns:
        (..., P, 2) positions in km.
    """
    k = np.arange(1, cfg.n_observers + 1)
    phase = cfg.observer_path_rate * np.asarray(t, dtype=float)[..., None] + 2 * math.pi * k / cfg.n_observers
    return cfg.observer_path_radius * np.stack([np.cos(phase), np.sin(phase)], axis=-1)


def boresights(cfg: PEConfig, t: np.ndarray) -> np.ndarray:
    """Boresight unit vectors b_k(t) = [cos ωt, sin ωt], in phase for every k, eq. (35); (..., P, 2)."""
    phase = cfg.boresight_rate * np.asarray(t, dtype=float)
    b = np.stack([np.cos(phase), np.sin(phase)], axis=-1)[..., None, :]
    return np.broadcast_to(b, b.shape[:-2] + (cfg.n_observers, 2))


# --- indicators --------------------------------------------------------------------------------


def sigmoid(z: np.ndarray, alpha: float) -> np.ndarray:
    """Smooth Heaviside h(ζ) = 1 / (1 + exp(−αζ)), eq. (27), in the overflow-free tanh form."""
    h = np.tanh((0.5 * alpha) * z)
    # In place on the fresh array: fewer megabyte-sized temporaries for large batches.
    h += 1.0
    h *= 0.5
    return h


def sigmoid_grad(z: np.ndarray, alpha: float) -> np.ndarray:
    """h'(ζ) = α h(ζ) (1 − h(ζ)), eq. (28)."""
    th = np.tanh(0.5 * alpha * z)
    return 0.25 * alpha * (1.0 - th * th)


# Above this many elements, pairwise differences are formed in batch-last memory order.
_BATCH_LAST_MIN = 256


def _pairwise_diff(u: np.ndarray, w: np.ndarray) -> np.ndarray:
    """All differences u_i − w_j: (..., N) and (..., K) → (..., N, K).

    Coordinates are passed separately because numpy reductions over a trailing axis of size 2 are
    slow. For large batches the result is laid out batch-last in memory (a transposed view): the
    inner loops of this subtraction and of the later products and reductions over N and K then
    run over the whole batch instead of over N or K elements. The values are identical.
    """
    if max(u.size, w.size) < _BATCH_LAST_MIN or u.dtype == object or w.dtype == object:
        return u[..., :, None] - w[..., None, :]
    lead = np.broadcast_shapes(u.shape[:-1], w.shape[:-1])
    size = math.prod(lead)
    ut = np.ascontiguousarray(np.broadcast_to(u, lead + u.shape[-1:]).reshape(size, -1).T)
    wt = np.ascontiguousarray(np.broadcast_to(w, lead + w.shape[-1:]).reshape(size, -1).T)
    return (ut[:, None, :] - wt[None, :, :]).transpose(2, 0, 1).reshape(lead + (u.shape[-1], w.shape[-1]))


def coverage_margins(x: np.ndarray, xi: np.ndarray, r: float) -> np.ndarray:
    """Coverage margins z_ij = ||x_i − ξ_j||² − r², the argument of H in eq. (22).

    Target j is inside agent i's disc (1) iff z_ij <= 0.

    Args:
        x: (..., N, 2) agents in km.
        xi: (..., M, 2) targets in km.
        r: agent FOV radius in km.

    Returns:
        (..., N, M) margins in km².
    """
    dx = _pairwise_diff(x[..., 0], xi[..., 0])
    dy = _pairwise_diff(x[..., 1], xi[..., 1])
    # In place on the fresh differences: fewer megabyte-sized temporaries for large batches.
    dx *= dx
    dy *= dy
    dx += dy
    dx -= r * r
    return dx


def sector_margins(
    x: np.ndarray, s: np.ndarray, b: np.ndarray, R: float, beta: float
) -> tuple[np.ndarray, np.ndarray]:
    """Range and angle margins of the observers' sectors, the arguments of H in eq. (23).

    Agent i is inside observer k's sector (3) iff both margins are >= 0:
    g_range = R² − ||x_i − s_k||², g_angle = b_k·(x_i − s_k) − ||x_i − s_k|| cos(β/2).

    Args:
        x: (..., N, 2) agents in km.
        s: (..., P, 2) observers in km.
        b: (..., P, 2) boresight unit vectors.
        R: observer FOV radius in km.
        beta: full aperture in rad (β/2 is used, SPEC.md inconsistency 1).

    Returns:
        (g_range (..., N, P) in km², g_angle (..., N, P) in km).
    """
    dx = _pairwise_diff(x[..., 0], s[..., 0])
    dy = _pairwise_diff(x[..., 1], s[..., 1])
    g_angle = b[..., None, :, 0] * dx
    g_angle += b[..., None, :, 1] * dy
    # In place on the fresh differences, as in coverage_margins: dx becomes ||x_i − s_k||².
    dx *= dx
    dy *= dy
    dx += dy
    g_angle -= np.sqrt(dx) * math.cos(0.5 * beta)
    return R * R - dx, g_angle


# The ufunc's own reduce: ndarray.sum adds a Python wrapper that costs more than the work at env sizes.
_sum = np.add.reduce


def missed_hard(z: np.ndarray) -> np.ndarray:
    """Missed targets m = Σ_j Π_i [1 − 1_{S_i}(ξ_j)], eqs. (1)–(2); z: (..., N, M) margins → (...)."""
    return _sum(np.logical_and.reduce(z > 0, axis=-2), -1, dtype=float)


def missed_smooth(z: np.ndarray, alpha: float) -> np.ndarray:
    """Smooth missed targets m = Σ_j Π_i h(z_ij), eq. (29); (..., N, M) → (...)."""
    return _sum(np.multiply.reduce(sigmoid(z, alpha), axis=-2), -1)


def detections_hard(g_range: np.ndarray, g_angle: np.ndarray) -> np.ndarray:
    """Detections n = Σ_i Σ_k 1_{K_k}(x_i), eqs. (3)–(4); margins (..., N, P) → (...)."""
    return _sum(agent_detections_hard(g_range, g_angle), -1)


def agent_detections_hard(g_range: np.ndarray, g_angle: np.ndarray) -> np.ndarray:
    """Each agent's share of (4), Σ_k 1_{K_k}(x_i), eq. (3); margins (..., N, P) → (..., N)."""
    return _sum((g_range >= 0) & (g_angle >= 0), -1, dtype=float)


def sole_coverage_hard(z: np.ndarray) -> np.ndarray:
    """Targets that only agent i sees: m_{−i} − m, eq. (2) with agent i removed minus eq. (2).

    This is agent i's marginal contribution to coverage (its difference, or counterfactual, credit).

    Args:
        z: (..., N, M) coverage margins (``coverage_margins``).

    Returns:
        (..., N) counts.
    """
    seen = ~(z > 0)  # eq. (1)
    return _sum(seen & (_sum(seen, -2, keepdims=True) == 1), -1, dtype=float)


def detections_smooth(
    g_range: np.ndarray, g_angle: np.ndarray, alpha: float, alpha_angle: float | None = None
) -> np.ndarray:
    """Smooth detections n = Σ_k Σ_i h(g_range) h(g_angle), eq. (30); (..., N, P) → (...).

    ``alpha_angle`` (default ``alpha``) is the steepness of the angle factor alone: a solver can sharpen
    the beam's edges while the range factor stays wide enough to pull agents out of range.
    """
    alpha_angle = alpha if alpha_angle is None else alpha_angle
    return _sum(sigmoid(g_range, alpha) * sigmoid(g_angle, alpha_angle), (-2, -1))


def counts(
    cfg: PEConfig, x: np.ndarray, t: np.ndarray, a: np.ndarray, b: np.ndarray, c: np.ndarray,
    smooth: bool, alpha: float | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Missed targets m(t) and detections n(t) at agent positions x and times t.

    Args:
        cfg: the game.
        x: (..., N, 2) agents in km.
        t: (...) times in h.
        a, b, c: (..., M, 2) target coefficients (broadcast against the leading axes).
        smooth: sigmoid surrogate (29)–(30) if True, hard counts (2), (4) if False.
        alpha: sigmoid steepness; defaults to cfg.alpha.

    Returns:
        (m (...), n (...)).
    """
    alpha = cfg.alpha if alpha is None else alpha
    z = coverage_margins(x, target_positions(a, b, c, t), cfg.agent_range)
    g1, g2 = sector_margins(x, observer_positions(cfg, t), boresights(cfg, t), cfg.observer_range,
                            cfg.observer_aperture)
    if smooth:
        return missed_smooth(z, alpha), detections_smooth(g1, g2, alpha)
    return missed_hard(z), detections_hard(g1, g2)


def _exclusive_prod(h: np.ndarray, axis: int) -> np.ndarray:
    """Π_{i≠l} h_i along ``axis`` for every l, without dividing (h may underflow to 0)."""
    h = np.moveaxis(h, axis, -1)
    ones = np.ones_like(h[..., :1])
    left = np.cumprod(np.concatenate([ones, h[..., :-1]], axis=-1), axis=-1)
    right = np.cumprod(np.concatenate([ones, h[..., :0:-1]], axis=-1), axis=-1)[..., ::-1]
    return np.moveaxis(left * right, -1, axis)


def count_gradients(
    cfg: PEConfig, x: np.ndarray, t: np.ndarray, a: np.ndarray, b: np.ndarray, c: np.ndarray,
    alpha: float | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Analytic gradients of the smooth counts with respect to each agent, eqs. (31)–(32).

    Eq. (31) is written Π_{i≠l} h instead of (h'/h) Π_i h (the same value, no division). Eq. (32) is
    implemented as the exact derivative of (30): the paper's factor 2 on its second term and its
    cos β are typos (the angle margin's gradient is b_k − cos(β/2) (x_l − s_k)/||x_l − s_k||).

    Returns:
        (∇m (..., N, 2), ∇n (..., N, 2)).
    """
    alpha = cfg.alpha if alpha is None else alpha
    xi = target_positions(a, b, c, t)
    z = coverage_margins(x, xi, cfg.agent_range)
    w = sigmoid_grad(z, alpha) * _exclusive_prod(sigmoid(z, alpha), axis=-2)  # (..., N, M)
    grad_m = 2.0 * (w[..., None] * (x[..., :, None, :] - xi[..., None, :, :])).sum(-2)

    s, bk = observer_positions(cfg, t), boresights(cfg, t)
    g1, g2 = sector_margins(x, s, bk, cfg.observer_range, cfg.observer_aperture)
    d = x[..., :, None, :] - s[..., None, :, :]
    rho = np.sqrt((d * d).sum(-1, keepdims=True))
    dg1 = -2.0 * d
    dg2 = bk[..., None, :, :] - math.cos(0.5 * cfg.observer_aperture) * d / rho
    h1, h2 = sigmoid(g1, alpha)[..., None], sigmoid(g2, alpha)[..., None]
    grad_n = (sigmoid_grad(g1, alpha)[..., None] * h2 * dg1
              + h1 * sigmoid_grad(g2, alpha)[..., None] * dg2).sum(-2)
    return grad_m, grad_n


# --- agents' motion and the cost ---------------------------------------------------------------


def apply_action(cfg: PEConfig, x: np.ndarray, action: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Advance agents by one control step.

    The action a ∈ [-1, 1]² is projected onto the unit disc and scaled by ``max_speed`` to the
    commanded velocity. The end point is clipped to the arena (the agent stops at the wall); the
    executed velocity, the one that is charged, is the clipped displacement over dt.

    Args:
        cfg: the game.
        x: (..., N, 2) positions in km.
        action: (..., N, 2) actions in [-1, 1].

    Returns:
        (new positions (..., N, 2) km, executed velocities (..., N, 2) km/h).
    """
    norm = np.sqrt(action[..., :1] ** 2 + action[..., 1:] ** 2)
    v_cmd = cfg.max_speed * action / np.maximum(norm, 1.0)
    h = cfg.arena_half
    x_new = np.minimum(np.maximum(x + v_cmd * cfg.dt, -h), h)
    return x_new, (x_new - x) / cfg.dt


class AgentParts(NamedTuple):
    """Each agent's share of a step's hard cost parts, each (..., N) shaped (``step_integrals``).

    Energy and detections are sums over agents, so their shares add up to the team's; coverage is not,
    and the share is the agent's marginal contribution (``sole_coverage_hard``).
    energy: κ ∫||ẋ_i||² dt, eqs. (7)–(9). sole_coverage: ∫ (m_{−i} − m) dt in h, the time-integrated
    number of targets only agent i sees, eq. (2). detect: ∫ Σ_k 1_{K_k}(x_i) dt in h, eqs. (3)–(4).
    """

    energy: np.ndarray
    sole_coverage: np.ndarray
    detect: np.ndarray


class StepParts(NamedTuple):
    """Integrals of the Lagrangian's parts over one or more steps, each (...) shaped.

    energy: κ Σ_i ∫||ẋ_i||² dt, eqs. (7)–(9). missed_*, detect_*: ∫ m dt and ∫ n dt in h, with the
    hard (2), (4) or smooth (29), (30) counts (the smooth ones None when not integrated). agents:
    the same hard parts split by agent (``AgentParts``), or None when not asked for.
    """

    energy: np.ndarray
    missed_hard: np.ndarray
    detect_hard: np.ndarray
    missed_smooth: np.ndarray | None
    detect_smooth: np.ndarray | None
    agents: AgentParts | None = None


def quadrature_times(cfg: PEConfig, t: np.ndarray) -> np.ndarray:
    """Midpoints of the ``cfg.quadrature_points`` sub-intervals of the steps starting at t.

    Args:
        cfg: the game.
        t: (...) step start times in h.

    Returns:
        (..., Q) times in h.
    """
    return np.asarray(t, dtype=float)[..., None] + cfg.quadrature_offsets


def exogenous(
    cfg: PEConfig, t: np.ndarray, a: np.ndarray, b: np.ndarray, c: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Targets, observers and boresights at times t: the parts of the world agents do not move.

    Args:
        cfg: the game.
        t: (*lead, *rest) times in h.
        a, b, c: (*lead, M, 2) target coefficients; ``lead`` is a prefix of t's shape.

    Returns:
        (ξ (*lead, *rest, M, 2) eq. 33, s (..., P, 2) eq. 34, b (..., P, 2) eq. 35).
    """
    t = np.asarray(t, dtype=float)
    shape = a.shape[:-2] + (1,) * (t.ndim - (a.ndim - 2)) + a.shape[-2:]
    xi = target_positions(a.reshape(shape), b.reshape(shape), c.reshape(shape), t)
    return xi, observer_positions(cfg, t), boresights(cfg, t)


def step_integrals(
    cfg: PEConfig, x: np.ndarray, v: np.ndarray, xi_q: np.ndarray, s_q: np.ndarray, b_q: np.ndarray,
    alpha: float | None = None, smooth: bool = True, agents: bool = False,
) -> StepParts:
    """Integrate the Lagrangian's parts over one step for agents moving x + v (τ − t).

    Energy is exact for a constant velocity; m and n use the composite midpoint rule at the
    ``quadrature_times`` of the step, where the world is given (``exogenous``).

    Args:
        cfg: the game.
        x: (..., N, 2) positions at the step's start, km.
        v: (..., N, 2) velocities held over the step, km/h.
        xi_q: (..., Q, M, 2) targets at the step's quadrature times, km.
        s_q, b_q: (..., Q, P, 2) observers (km) and boresights there.
        alpha: sigmoid steepness for the smooth parts; defaults to cfg.alpha.
        smooth: also integrate the smooth counts (they cost about half the step); if False the
            smooth fields are None.
        agents: also split the hard parts by agent (``StepParts.agents``), from the same margins.

    Returns:
        StepParts with (...) shaped integrals.
    """
    q = cfg.quadrature_points
    # Built quadrature-axis first, so the broadcast's inner loop runs over the whole batch.
    tau = cfg.quadrature_offsets.reshape((q,) + (1,) * x.ndim)
    xq = np.moveaxis(x + v * tau, 0, -3)
    z = coverage_margins(xq, xi_q, cfg.agent_range)
    g1, g2 = sector_margins(xq, s_q, b_q, cfg.observer_range, cfg.observer_aperture)
    alpha = cfg.alpha if alpha is None else alpha
    w = cfg.dt / q
    energy_i = cfg.power_coeff * cfg.dt * (v[..., 0] ** 2 + v[..., 1] ** 2)  # eqs. (7)–(9), per agent
    detect_i = agent_detections_hard(g1, g2)  # (..., Q, N)
    shares = AgentParts(energy=energy_i, sole_coverage=w * _sum(sole_coverage_hard(z), -2),
                        detect=w * _sum(detect_i, -2)) if agents else None
    return StepParts(
        energy=_sum(energy_i, -1),
        missed_hard=w * _sum(missed_hard(z), -1),
        detect_hard=w * _sum(detect_i, (-2, -1)),
        missed_smooth=w * _sum(missed_smooth(z, alpha), -1) if smooth else None,
        detect_smooth=w * _sum(detections_smooth(g1, g2, alpha), -1) if smooth else None,
        agents=shares,
    )


def running_cost(cfg: PEConfig, energy: np.ndarray, missed: np.ndarray, detect: np.ndarray) -> np.ndarray:
    """∫ L dt from its parts: w_E E + [w_m ∫m dt + w_n ∫n dt] / (tf − t0), eqs. (10)–(12)."""
    return cfg.w_energy * energy + (cfg.w_missed * missed + cfg.w_detect * detect) / cfg.horizon


def trajectory_parts(
    cfg: PEConfig, xs: np.ndarray, a: np.ndarray, b: np.ndarray, c: np.ndarray,
    alpha: float | None = None,
) -> StepParts:
    """Per-step integrals of a whole piecewise-linear trajectory.

    Args:
        cfg: the game.
        xs: (..., T+1, N, 2) positions at the step boundaries t0 + k dt, km.
        a, b, c: (..., M, 2) target coefficients.
        alpha: sigmoid steepness for the smooth parts; defaults to cfg.alpha.

    Returns:
        StepParts of (..., T) arrays; summing over the last axis gives the episode's integrals.
    """
    T = xs.shape[-3] - 1
    tq = quadrature_times(cfg, cfg.t0 + cfg.dt * np.arange(T))  # (T, Q)
    xi_q, s_q, b_q = exogenous(cfg, np.broadcast_to(tq, a.shape[:-2] + tq.shape), a, b, c)
    v = (xs[..., 1:, :, :] - xs[..., :-1, :, :]) / cfg.dt
    return step_integrals(cfg, xs[..., :-1, :, :], v, xi_q, s_q, b_q, alpha=alpha)


def advance(
    cfg: PEConfig, x: np.ndarray, action: np.ndarray, xi_q: np.ndarray, s_q: np.ndarray, b_q: np.ndarray,
    smooth: bool = True, agents: bool = False,
) -> tuple[np.ndarray, np.ndarray, StepParts]:
    """One control step of the game: move the agents (``apply_action``) and integrate the cost.

    Args:
        cfg: the game.
        x: (..., N, 2) positions, km.
        action: (..., N, 2) actions in [-1, 1].
        xi_q, s_q, b_q: the world at the step's quadrature times (see ``step_integrals``).
        smooth: also integrate the smooth counts (see ``step_integrals``).
        agents: also split the hard parts by agent (see ``step_integrals``).

    Returns:
        (new positions (..., N, 2), executed velocities (..., N, 2), the step's StepParts).
    """
    x_new, v = apply_action(cfg, x, action)
    return x_new, v, step_integrals(cfg, x, v, xi_q, s_q, b_q, smooth=smooth, agents=agents)


def step_costs(cfg: PEConfig, parts: StepParts) -> tuple[np.ndarray, np.ndarray | None]:
    """(∫L dt with hard counts, ∫L dt with smooth counts or None if not integrated), eq. (12)."""
    smooth = None if parts.missed_smooth is None else running_cost(
        cfg, parts.energy, parts.missed_smooth, parts.detect_smooth)
    return running_cost(cfg, parts.energy, parts.missed_hard, parts.detect_hard), smooth
