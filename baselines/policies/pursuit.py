"""Pursuit geometry shared by the heuristics and the learned policies' inputs.

The Hungarian agent-to-target assignment and the pursuit velocities of the greedy heuristic, the targets'
accelerations and laws (33) as the observations show them, and the greedy rule on those observed laws
(``greedy_actions``: no privileged information). All are functions of arrays with leading batch axes.
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import linear_sum_assignment

from pe_env.config import PEConfig
from pe_env.core import target_positions
from pe_env.observation import observation_slots, slot_slice

__all__ = ["HOLD", "LEAD", "assign_targets", "check_pursuit_settings", "greedy_actions", "observed_laws",
           "pursuit_velocities", "target_accelerations"]

# Greedy's default settings (``GreedyPolicy``, ``GreedyObsPolicy``, ``greedy_actions``): the assignment's look-ahead
# in h and the fraction of r inside which an agent stops closing in.
LEAD = 1.0 / 120.0
HOLD = 0.8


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
    a, b, c, t = observed_laws(cfg, obs, prev_obs)
    x = obs[..., slot_slice(observation_slots(cfg), "own_position")].astype(float)
    ahead = target_positions(a, b, c, np.minimum(t + lead, cfg.tf))
    dist = np.linalg.norm(x[..., :, None, :] - ahead[..., None, :, :], axis=-1)  # (..., N, M)
    flat = dist.reshape((-1,) + dist.shape[-2:])
    if current is not None and np.shape(current) != dist.shape[:-1]:
        raise ValueError(f"current has shape {np.shape(current)}; accepted: {dist.shape[:-1]} (one target per agent)")
    now = [None] * len(flat) if current is None else np.asarray(current).reshape(len(flat), -1)
    # scipy has no batched assignment solver: one small problem per team
    j = np.stack([assign_targets(d, cfg.agent_range, k, hysteresis) for d, k in zip(flat, now)]).reshape(
        dist.shape[:-1])
    pick = [np.take_along_axis(k, j[..., None], axis=-2) for k in (a, b, c)]
    v = pursuit_velocities(cfg, x, t, *pick, hold * cfg.agent_range, leash)
    return np.clip(v / cfg.max_speed, -1.0, 1.0).astype(np.float32), j
