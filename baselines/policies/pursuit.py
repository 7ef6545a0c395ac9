"""Pursuit geometry shared by the heuristics and the learned policies' inputs.

The Hungarian agent-to-target assignment and the pursuit velocities of the greedy heuristic, the targets'
accelerations and laws (33) as the observations show them, and the greedy rule on those observed laws
(``greedy_actions``: no privileged information). All are functions of arrays with leading batch axes.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
from scipy.optimize import linear_sum_assignment

from pe_env.config import PEConfig
from pe_env.core import exogenous, quadrature_times, running_cost, step_integrals, target_positions
from pe_env.observation import observation_slots, slot_slice

__all__ = ["HOLD", "LEAD", "AvoidGrids", "assign_targets", "avoid_actions", "avoid_candidates", "avoid_velocities",
           "check_pursuit_settings", "greedy_actions", "greedy_velocities", "observed_laws", "polar_grid",
           "pursuit_velocities", "target_accelerations"]

# Greedy's default settings (``GreedyPolicy``, ``GreedyObsPolicy``, ``greedy_actions``): the assignment's look-ahead
# in h and the fraction of r inside which an agent stops closing in.
LEAD = 1.0 / 120.0
HOLD = 0.8


@dataclasses.dataclass(frozen=True)
class AvoidGrids:
    """greedy-avoid's candidate grids and look-ahead (``GreedyAvoidPolicy``'s arguments), validated once.

    Attributes:
        headings: headings of the velocity grid, an integer >= 1.
        speeds: speeds of the velocity grid as fractions of max_speed, each in (0, 1].
        offsets: radii of the offset grid as fractions of r, each in (0, 1] (the centre is always in).
        offset_headings: headings of the offset grid, an integer >= 1.
        lookahead: look-ahead in h (> 0), or None for half a boresight turn π/ω.
        lookahead_points: quadrature points per step in the look-ahead, an integer >= 1.
    """

    headings: int = 16
    speeds: tuple[float, ...] = (0.1, 0.25, 0.5, 1.0)
    offsets: tuple[float, ...] = (0.45, 0.9)
    offset_headings: int = 12
    lookahead: float | None = None
    lookahead_points: int = 2

    def __post_init__(self) -> None:
        for name in ("headings", "offset_headings", "lookahead_points"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"{name}={value!r} is invalid; accepted: an integer >= 1")
        if not self.speeds or not all(0 < s <= 1 for s in self.speeds):
            raise ValueError(f"speeds={self.speeds!r} is invalid; accepted: fractions of max_speed in (0, 1]")
        if not all(0 < o <= 1 for o in self.offsets):
            raise ValueError(f"offsets={self.offsets!r} is invalid; accepted: fractions of r in (0, 1]")
        if self.lookahead is not None and not self.lookahead > 0:
            raise ValueError(f"lookahead={self.lookahead!r} is invalid; accepted: a number > 0 h, or None")

    def velocity_grid(self) -> np.ndarray:
        """(G, 2) velocities as fractions of max_speed."""
        return polar_grid(self.speeds, self.headings)

    def offset_grid(self) -> np.ndarray:
        """(K, 2) offsets from the target as fractions of r, the centre first."""
        return np.concatenate([np.zeros((1, 2)), polar_grid(self.offsets, self.offset_headings)])

    def steps(self, cfg: PEConfig) -> int:
        """The look-ahead in steps: ``lookahead``, or half a boresight turn π/ω (the horizon if ω = 0)."""
        half_turn = math.pi / abs(cfg.boresight_rate) if cfg.boresight_rate else cfg.horizon
        return max(1, math.ceil((self.lookahead or half_turn) / cfg.dt - 1e-9))

    def ahead(self, cfg: PEConfig) -> PEConfig:
        """The game with the look-ahead's quadrature points."""
        return dataclasses.replace(cfg, quadrature_points=self.lookahead_points)


def check_pursuit_settings(lead: float, hold: float, hysteresis: float = 0.0) -> None:
    """ValueError naming the setting unless ``lead`` >= 0 h, ``hold`` is a fraction of r in (0, 1] and
    ``hysteresis`` >= 0 km."""
    if not hysteresis >= 0:
        raise ValueError(f"hysteresis={hysteresis!r} is invalid; accepted: a number >= 0 km")
    if not lead >= 0:
        raise ValueError(f"lead={lead!r} is invalid; accepted: a number >= 0 h")
    if not 0 < hold <= 1:
        raise ValueError(f"hold={hold!r} is invalid; accepted: (0, 1] (fraction of r)")


def assign_targets(
    dist: np.ndarray, r: float, current: np.ndarray | None = None, hysteresis: float = 0.0
) -> np.ndarray:
    """Agent → target assignment by the Hungarian method, with hysteresis against the current one.

    Each target gets at most one primary agent (minimum total distance; with N < M some targets get
    none). Agents left over (N > M) help too: a second Hungarian round sends them to the nearest
    targets, preferring targets whose primary agent does not yet have them within ``r``.

    Args:
        dist: (N, M) agent–target distances in km.
        r: agent FOV radius in km (decides which targets count as covered).
        current: (N,) previous assignment (target index per agent), or None.
        hysteresis: km of total-distance gain a new primary assignment must bring to replace ``current``.

    Returns:
        (N,) target index per agent.
    """
    n, m = dist.shape
    rows, cols = linear_sum_assignment(dist)
    if current is not None and len(np.unique(current[rows])) == len(rows):
        # Keep the current pairing of the primary agents unless switching saves more than the margin.
        if dist[rows, current[rows]].sum() <= dist[rows, cols].sum() + hysteresis:
            cols = current[rows]
    out = np.empty(n, dtype=int)
    out[rows] = cols
    free = np.setdiff1d(np.arange(n), rows)
    # Extra agents: cover gaps first (a target whose primary agent is outside r costs less to help).
    primary_gap = np.full(m, np.inf)
    primary_gap[cols] = dist[rows, cols]
    uncovered_bonus = np.where(primary_gap > r, 0.0, 2.0 * float(dist.max(initial=0.0)) + r)
    while free.size:
        # Each round lets every target take one more helper; the loop runs ceil((N − M) / M) times.
        cost = dist[free] + uncovered_bonus[None, :]
        f_rows, f_cols = linear_sum_assignment(cost)
        out[free[f_rows]] = f_cols
        free = np.delete(free, f_rows)
    return out


def pursuit_velocities(
    cfg: PEConfig, x: np.ndarray, t: float | np.ndarray, a: np.ndarray, b: np.ndarray, c: np.ndarray, hold: float,
    leash: bool = False, iterations: int = 6,
) -> np.ndarray:
    """Velocities that pursue one target per agent within the speed limit, without overshooting.

    Far from its target an agent heads at full speed for the intercept point ξ(t + T), with T the
    fixed point of T = ||ξ(t + T) − x|| / v_max (a few iterations). Once the target's end-of-step
    position is within ``hold`` km the agent copies the target's displacement over the step (exact for
    the quadratic law, eq. 33), which keeps their offset fixed; in between it stops ``hold`` km short.
    With ``leash`` the agent stands still instead while the target is within ``hold`` and, beyond,
    only closes back to ``hold``: it follows like a dog on a leash and lets the target cross its disc.

    Args:
        cfg: the game.
        x: (..., N, 2) agents in km.
        t: (...) current time in h (a float for one team).
        a, b, c: (..., N, 2) coefficients of each agent's target, eq. (33).
        hold: distance in km at which pursuit turns into velocity matching; in (0, r].
        leash: stand still inside ``hold`` instead of matching the target's velocity.
        iterations: fixed-point iterations of the intercept time.

    Returns:
        (..., N, 2) velocities in km/h with norm <= max_speed.
    """
    vmax, dt = cfg.max_speed, cfg.dt
    t = np.asarray(t, dtype=float)
    xi_now = target_positions(a, b, c, t)
    xi_next = target_positions(a, b, c, t + dt)
    gap = xi_next - x
    gap_norm = np.linalg.norm(gap, axis=-1, keepdims=True)
    t_hit = np.full(x.shape[:-1], dt)
    left = np.maximum(cfg.tf - t, dt)[..., None]
    for _ in range(iterations):
        aim = target_positions(a[..., None, :], b[..., None, :], c[..., None, :], t[..., None] + t_hit)[..., 0, :]
        t_hit = np.clip(np.linalg.norm(aim - x, axis=-1) / vmax, dt, left)
    aim = target_positions(a[..., None, :], b[..., None, :], c[..., None, :], t[..., None] + t_hit)[..., 0, :]
    heading = aim - x
    heading = heading / np.maximum(np.linalg.norm(heading, axis=-1, keepdims=True), 1e-12)
    # Stop `hold` short of the end-of-step target position when that is reachable within this step.
    short = np.maximum(gap_norm - hold, 0.0) / dt
    approach = np.where(short < vmax, gap / np.maximum(gap_norm, 1e-12) * short, vmax * heading)
    match = (xi_next - xi_now) / dt
    v = np.where(gap_norm <= hold, 0.0 if leash else match, approach)
    speed = np.linalg.norm(v, axis=-1, keepdims=True)
    return v * np.minimum(1.0, vmax / np.maximum(speed, 1e-12))


def target_accelerations(cfg: PEConfig, obs: np.ndarray, prev_obs: np.ndarray | None) -> np.ndarray:
    """Each target's velocity change since the previous observation over dt, in index order, km/h².

    For the quadratic paths (33) this is d²ξ/dt² = 2a exactly: what one frame does not show. Zeros
    when there is no previous observation (the first step).

    Args:
        cfg: the game.
        obs, prev_obs: (..., N, D) observations now and one step before (or None).

    Returns:
        (..., N, M, 2) float32.
    """
    m, at = cfg.n_targets, slot_slice(observation_slots(cfg), "target_vel")
    if prev_obs is None:
        return np.zeros(obs.shape[:-1] + (m, 2), np.float32)
    acc = (obs[..., at].astype(float) - np.asarray(prev_obs)[..., at]) / cfg.dt
    return acc.reshape(obs.shape[:-1] + (m, 2)).astype(np.float32)


def observed_laws(cfg: PEConfig, obs: np.ndarray, prev_obs: np.ndarray | None) -> tuple[np.ndarray, ...]:
    """The targets' laws (33) as the team sees them: a, b, c rebuilt from two consecutive observations.

    Agent 0's observation gives each target's position ξ_j = x_0 + (ξ_j − x_0) and velocity ξ̇_j = 2a_j t + b_j
    at t = tf − time_left; the velocity change over the last step gives 2a_j (``target_accelerations``). So
    b_j = ξ̇_j − 2a_j t and c_j = ξ_j − a_j t² − b_j t: exact for the quadratic paths up to the float32 of the
    observation. Without a previous observation (the first step) a_j = 0.

    Args:
        cfg: the game.
        obs, prev_obs: (..., N, D) observations now and one step before (or None).

    Returns:
        (a, b, c), each (..., M, 2), in km/h², km/h and km, and t (...) in h.
    """
    slots, m = observation_slots(cfg), cfg.n_targets
    own = obs[..., 0, :].astype(float)
    t = cfg.tf - own[..., slot_slice(slots, "time_left")][..., 0]
    xi = own[..., None, slot_slice(slots, "own_position")] + own[..., slot_slice(slots, "target_rel_pos")].reshape(
        own.shape[:-1] + (m, 2))
    vel = own[..., slot_slice(slots, "target_vel")].reshape(own.shape[:-1] + (m, 2))
    a = 0.5 * target_accelerations(cfg, obs, prev_obs)[..., 0, :, :].astype(float)
    b = vel - 2.0 * a * t[..., None, None]
    c = xi - (a * t[..., None, None] + b) * t[..., None, None]
    return a, b, c, t


def greedy_velocities(cfg: PEConfig, x: np.ndarray, t: float | np.ndarray, a: np.ndarray, b: np.ndarray,
                      c: np.ndarray, lead: float, hold: float, leash: bool, current: np.ndarray | None,
                      hysteresis: float) -> tuple[np.ndarray, np.ndarray, tuple[np.ndarray, ...]]:
    """Greedy's rule on the given laws: the Hungarian assignment of agents to the targets' positions ``lead`` h
    ahead, kept against ``current`` unless a new one saves more than ``hysteresis`` km (``assign_targets``), then
    ``pursuit_velocities`` towards the assigned targets.

    Args:
        cfg: the game.
        x: (..., N, 2) agents in km; t: (...) time in h (a float for one team).
        a, b, c: (..., M, 2) the targets' laws (33), km/h², km/h, km.
        lead, hold, leash: as ``GreedyPolicy``'s (lead in h, hold a fraction of r).
        current: (..., N) the assignment one step before, or None (the first step).
        hysteresis: km >= 0.

    Returns:
        ((..., N, 2) velocities in km/h, (..., N) the assignment, each agent's target's (a, b, c), (..., N, 2) each).
    """
    ahead = target_positions(a, b, c, np.minimum(t + lead, cfg.tf))
    dist = np.linalg.norm(x[..., :, None, :] - ahead[..., None, :, :], axis=-1)  # (..., N, M)
    flat = dist.reshape((-1,) + dist.shape[-2:])
    if current is not None and np.shape(current) != dist.shape[:-1]:
        raise ValueError(f"current has shape {np.shape(current)}; accepted: {dist.shape[:-1]} (one target per agent)")
    now = [None] * len(flat) if current is None else np.asarray(current).reshape(len(flat), -1)
    # scipy has no batched assignment solver: one small problem per team
    j = np.stack([assign_targets(d, cfg.agent_range, k, hysteresis) for d, k in zip(flat, now)]).reshape(
        dist.shape[:-1])
    pick = tuple(np.take_along_axis(k, j[..., None], axis=-2) for k in (a, b, c))
    return pursuit_velocities(cfg, x, t, *pick, hold * cfg.agent_range, leash), j, pick


def _observed_greedy(cfg: PEConfig, obs: np.ndarray, prev_obs: np.ndarray | None, lead: float, hold: float,
                     leash: bool, current: np.ndarray | None, hysteresis: float) -> tuple[np.ndarray, ...]:
    """``greedy_velocities`` on the observed laws: agents (..., N, 2) km, velocities (..., N, 2) km/h, the assignment
    (..., N), each agent's target's law a, b, c (..., N, 2) and the time t (...) h, from the observation."""
    a, b, c, t = observed_laws(cfg, obs, prev_obs)
    x = obs[..., slot_slice(observation_slots(cfg), "own_position")].astype(float)
    v, j, pick = greedy_velocities(cfg, x, t, a, b, c, lead, hold, leash, current, hysteresis)
    return x, v, j, *pick, t


def greedy_actions(cfg: PEConfig, obs: np.ndarray, prev_obs: np.ndarray | None, lead: float = LEAD,
                   hold: float = HOLD, leash: bool = True, current: np.ndarray | None = None,
                   hysteresis: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """The greedy heuristic's actions from observations only (``greedy-obs``; the residual student's base).

    ``GreedyPolicy``'s rule on the laws of ``observed_laws`` instead of the privileged ones: each step, the
    Hungarian assignment of agents to the targets' positions ``lead`` h ahead, kept against ``current`` unless a
    new one saves more than ``hysteresis`` km (``assign_targets``), then ``pursuit_velocities`` towards the
    assigned targets. With ``current`` None and ``hysteresis`` 0 the rule keeps no state.

    Args:
        cfg: the game.
        obs, prev_obs: (..., N, D) observations now and one step before (or None: the first step).
        lead, hold, leash: as ``GreedyPolicy``'s (hold a fraction of r).
        current: (..., N) the assignment this function returned one step before, or None (the first step).
        hysteresis: as ``GreedyPolicy``'s, km >= 0.

    Returns:
        ((..., N, 2) float32 actions in [-1, 1] (velocity / max_speed), (..., N) the assignment: target indices).
    """
    _, v, j, *_ = _observed_greedy(cfg, obs, prev_obs, lead, hold, leash, current, hysteresis)
    return np.clip(v / cfg.max_speed, -1.0, 1.0).astype(np.float32), j


def polar_grid(radii: tuple[float, ...], headings: int) -> np.ndarray:
    """(len(radii) · headings, 2) points at the given radii (in the radii's units: fractions, here) and evenly spaced
    headings."""
    ang = 2 * math.pi * np.arange(headings) / headings
    unit = np.stack([np.cos(ang), np.sin(ang)], axis=-1)
    return (np.asarray(radii, dtype=float)[:, None, None] * unit[None]).reshape(-1, 2)


def avoid_candidates(cfg: PEConfig, x: np.ndarray, v_greedy: np.ndarray, xi: np.ndarray, vel_grid: np.ndarray,
                     off_grid: np.ndarray) -> np.ndarray:
    """greedy-avoid's candidate positions at the look-ahead's step boundaries.

    The greedy velocity held; standing still; the velocity grid held; and riding with the target while the
    agent–target offset moves in a straight line, over the first half of the look-ahead, from where it is to the
    offset grid (and to where it is).

    Args:
        cfg: the game.
        x: (..., N, 2) agents in km.
        v_greedy: (..., N, 2) greedy velocities in km/h.
        xi: (..., N, H+1, 2) each agent's target at the look-ahead's step boundaries, km.
        vel_grid: (G, 2) velocities as fractions of max_speed; off_grid: (K, 2) offsets as fractions of r.

    Returns:
        (..., N, C, H+1, 2) paths in km, clipped to the arena; candidate 0 is the greedy velocity.
    """
    lead, h = x.shape[:-1], xi.shape[-2] - 1
    tau = cfg.dt * np.arange(h + 1)
    vel = np.concatenate([v_greedy[..., None, :], np.zeros(lead + (1, 2)),
                          np.broadcast_to(cfg.max_speed * vel_grid, lead + vel_grid.shape)], axis=-2)
    held = x[..., None, None, :] + vel[..., :, None, :] * tau[:, None]  # (..., N, G+2, H+1, 2)
    o0 = x - xi[..., 0, :]  # (..., N, 2) current offset from the target
    goal = np.concatenate([o0[..., None, :], np.broadcast_to(cfg.agent_range * off_grid, lead + off_grid.shape)],
                          axis=-2)  # (..., N, K+1, 2)
    ramp = np.minimum(1.0, np.arange(h + 1) / max(1, h // 2))[:, None]  # (H+1, 1)
    riding = xi[..., None, :, :] + o0[..., None, None, :] + (goal - o0[..., None, :])[..., :, None, :] * ramp
    half = cfg.arena_half
    return np.clip(np.concatenate([held, riding], axis=-3), -half, half)


def avoid_velocities(cfg: PEConfig, ahead: PEConfig, x: np.ndarray, v_greedy: np.ndarray, a: np.ndarray,
                     b: np.ndarray, c: np.ndarray, t: float, steps: int, vel_grid: np.ndarray,
                     off_grid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """greedy-avoid's choice: per agent, the first step of the candidate path with the lowest look-ahead cost.

    Each path (``avoid_candidates``) is scored with the env's own step integrals and running cost (eqs. 7–12, hard
    counts) for that agent alone: its energy, whether its target is missed, and its detections by every observer's
    beam (eqs. 3–4, 34–35). A path that ends with the target out of reach adds the cost of closing the gap d at full
    speed (missed time τ = d / v_max, capped by the time left, and energy κ v_max² τ). Paths over the speed limit
    are dropped.

    Args:
        cfg: the game; ahead: the game with the look-ahead's quadrature points.
        x, v_greedy: (..., N, 2) agents (km) and their greedy velocities (km/h).
        a, b, c: (..., N, 2) each agent's target's law (33), km/h², km/h, km.
        t: the current time in h, shared by every team; steps: the look-ahead in steps (cut at tf).
        vel_grid, off_grid: as ``avoid_candidates``'.

    Returns:
        ((..., N, 2) velocities in km/h, (..., N) whether the greedy velocity scored as well as the best).
    """
    a, b, c = (k[..., None, :] for k in (a, b, c))  # (..., N, 1, 2): each agent's target, a set of one
    h = max(1, min(steps, round((cfg.tf - t) / cfg.dt)))
    xi = target_positions(a[..., None, :, :], b[..., None, :, :], c[..., None, :, :],
                          t + cfg.dt * np.arange(h + 1))[..., 0, :]  # (..., N, H+1, 2)
    xs = avoid_candidates(cfg, x, v_greedy, xi, vel_grid, off_grid)  # (..., N, C, H+1, 2)
    vs = (xs[..., 1:, :] - xs[..., :-1, :]) / cfg.dt  # (..., N, C, H, 2)
    tq = np.broadcast_to(quadrature_times(ahead, t + cfg.dt * np.arange(h)),
                         x.shape[:-1] + (h, ahead.quadrature_points))
    xi_q, s_q, b_q = exogenous(ahead, tq, a, b, c)  # (..., N, H, Q, 1, 2), (..., N, H, Q, P, 2)
    parts = step_integrals(ahead, xs[..., :-1, None, :], vs[..., None, :], xi_q[..., None, :, :, :, :],
                           s_q[..., None, :, :, :, :], b_q[..., None, :, :, :, :], smooth=False)  # (..., N, C, H)
    # Time to close the gap at full speed, capped by the time the game has left after the look-ahead.
    gap = np.maximum(np.linalg.norm(xs[..., -1, :] - xi[..., None, -1, :], axis=-1) - cfg.agent_range, 0.0)
    t_close = np.minimum(gap / cfg.max_speed, max(cfg.tf - t - cfg.dt * h, 0.0))
    score = running_cost(cfg, parts.energy.sum(-1) + cfg.power_coeff * cfg.max_speed ** 2 * t_close,
                         parts.missed_hard.sum(-1) + t_close, parts.detect_hard.sum(-1))  # (..., N, C)
    too_fast = (np.linalg.norm(vs, axis=-1) > cfg.max_speed * (1 + 1e-9)).any(-1)
    score = np.where(too_fast, np.inf, score)
    best = np.argmin(score, axis=-1)[..., None]  # (..., N, 1)
    v = np.take_along_axis(vs[..., 0, :], best[..., None], axis=-2)[..., 0, :]
    return v, score[..., 0] <= np.take_along_axis(score, best, axis=-1)[..., 0]


def avoid_actions(cfg: PEConfig, obs: np.ndarray, prev_obs: np.ndarray | None, lead: float = LEAD,
                  hold: float = HOLD, leash: bool = True, current: np.ndarray | None = None,
                  hysteresis: float = 0.0, grids: AvoidGrids = AvoidGrids()) -> tuple[np.ndarray, ...]:
    """greedy-avoid's rule from the observations only (``greedy-avoid-obs``, the avoid residual's base), batched.

    ``greedy_actions``' assignment and velocities on the observed laws and the observation's time, then
    ``avoid_velocities`` with ``grids``. Teams at different times (copies reset apart) are scored in one call per
    time. ``greedy-avoid-obs`` plays it with hysteresis 0.2 km (greedy-avoid's); the default here is greedy-obs' 0.

    Args:
        cfg: the game.
        obs, prev_obs: (..., N, D) observations now and one step before (or None: the first step).
        lead, hold, leash, hysteresis: as ``GreedyPolicy``'s (lead in h, hold a fraction of r, hysteresis in km).
        current: (..., N) the assignment this function returned one step before, or None (the first step).
        grids: the candidate grids and look-ahead.

    Returns:
        ((..., N, 2) float32 actions in [-1, 1], (..., N) the assignment, (..., N) whether the greedy velocity
        scored as well as the best).
    """
    x, v, j, a, b, c, t = _observed_greedy(cfg, obs, prev_obs, lead, hold, leash, current, hysteresis)
    ahead, steps, arrays = grids.ahead(cfg), grids.steps(cfg), (grids.velocity_grid(), grids.offset_grid())
    n = x.shape[-2]
    flat = [k.reshape(-1, n, 2) for k in (x, v, a, b, c)]
    times = np.asarray(t, dtype=float).reshape(-1)
    out, best = np.empty_like(flat[1]), np.empty(flat[1].shape[:-1], bool)
    for tk in np.unique(times):  # the copies of a vec env step together: one time, one call
        m = times == tk
        out[m], best[m] = avoid_velocities(cfg, ahead, *(k[m] for k in flat), float(tk), steps, *arrays)
    return (np.clip(out.reshape(v.shape) / cfg.max_speed, -1.0, 1.0).astype(np.float32), j,
            best.reshape(v.shape[:-1]))
