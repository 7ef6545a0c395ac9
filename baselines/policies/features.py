"""The inputs of learned policies built from the agents' own observations (no privileged information).

``SlotFeatures`` maps a team's observations to each agent's policy input: the observation with its target
blocks reordered (``sort_targets``: nearest first, or the agent's Hungarian-assigned target first), and
optionally target claims, the previous action, a one-frame history of the targets' velocities (their
accelerations) and the one-hot agent index. Policies (``baselines.policies.ppo``) and training
(``baselines.training``) both import it from here.
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import linear_sum_assignment

from baselines.policies.pursuit import (
    HOLD,
    LEAD,
    avoid_actions,
    check_pursuit_settings,
    greedy_actions,
    target_accelerations,
)
from pe_env.config import PEConfig
from pe_env.observation import observation_slots, slot_slice, state_slots

TARGET_ORDERS = ("index", "nearest", "assigned")

__all__ = ["RESIDUAL_KEYS", "TARGET_ORDERS", "ObservationReader", "SlotFeatures", "add_agent_ids", "assigned_target",
           "claims_bound", "residual_settings", "sort_targets", "target_accelerations", "target_claims", "target_order"]

# The residual base's settings (``greedy_actions``'s): look-ahead h, hold fraction of r, hysteresis km, leash; and
# avoid: play greedy-avoid's rule on them (``avoid_actions``) instead of greedy's.
RESIDUAL_KEYS = ("lead", "hold", "hysteresis", "leash", "avoid")


def residual_settings(residual: bool | dict | None) -> dict | None:
    """The residual base's settings from a recipe's ``residual`` value: None for no residual (False, None), greedy's
    defaults without hysteresis for True (``greedy-obs``), or those defaults updated by a mapping of
    ``RESIDUAL_KEYS``; ValueError naming an unknown key or a value out of range. ``avoid`` is in the result only
    when true."""
    if residual is None or residual is False:
        return None
    out = {"lead": LEAD, "hold": HOLD, "hysteresis": 0.0, "leash": True, "avoid": False}
    if residual is not True:
        if not isinstance(residual, dict):
            raise ValueError(f"residual={residual!r} is invalid; accepted: a bool or a mapping of {RESIDUAL_KEYS}")
        unknown = sorted(set(residual) - set(RESIDUAL_KEYS))
        if unknown:
            raise ValueError(f"residual has unknown keys {unknown}; accepted: {RESIDUAL_KEYS}")
        out.update(residual)
    for key in ("leash", "avoid"):
        if not isinstance(out[key], (bool, np.bool_)):
            raise ValueError(f"residual {key}={out[key]!r} is invalid; accepted: true or false")
    # "avoid" only when on: the settings of a greedy base read as before it existed (run directories, --resume)
    out = {"lead": float(out["lead"]), "hold": float(out["hold"]), "hysteresis": float(out["hysteresis"]),
           "leash": bool(out["leash"]), **({"avoid": True} if out["avoid"] else {})}
    check_pursuit_settings(out["lead"], out["hold"], out["hysteresis"])
    return out


def add_agent_ids(obs: np.ndarray) -> np.ndarray:
    """Append each agent's one-hot index to its observation.

    A shared policy sees only egocentric, permutation-free inputs; the index lets the agents of one
    team split the work (which target each one follows) without separate networks.

    Args:
        obs: (..., N, D) float32 observations.

    Returns:
        (..., N, D + N) float32.
    """
    n = obs.shape[-2]
    ids = np.broadcast_to(np.eye(n, dtype=np.float32), obs.shape[:-2] + (n, n))
    return np.concatenate([obs, ids], axis=-1)


def assigned_target(cfg: PEConfig, obs: np.ndarray) -> np.ndarray:
    """The target each agent gets in the team's Hungarian assignment, from its own observation.

    Agent i rebuilds the (N, M) agent–target distances from its target and teammate blocks and solves
    the assignment that minimises the total distance (``scipy.optimize.linear_sum_assignment``, the
    greedy heuristic's rule). Every agent solves the same problem, so the team agrees on who takes
    which target without communicating. With N > M an unassigned agent gets its nearest target.

    Args:
        cfg: the game.
        obs: (..., N, D) observations (targets in index order).

    Returns:
        (..., N) target indices.
    """
    slots, m, n = observation_slots(cfg), cfg.n_targets, cfg.n_agents
    rel_t = obs[..., slot_slice(slots, "target_rel_pos")].reshape((-1, 1, m, 2)).astype(float)
    if n == 1:
        return np.argmin(np.linalg.norm(rel_t[:, 0], axis=-1), axis=-1).reshape(obs.shape[:-1])
    rel_a = obs[..., slot_slice(slots, "agent_rel_pos")].reshape((-1, n - 1, 1, 2)).astype(float)
    # Row 0: the agent itself; rows 1..N−1: its teammates (targets minus teammate, both self-relative).
    dist = np.linalg.norm(np.concatenate([rel_t, rel_t - rel_a], axis=1), axis=-1)  # (K, N, M)
    out = np.argmin(dist[:, 0], axis=-1)
    for k in range(dist.shape[0]):  # one small assignment per agent; scipy has no batched solver
        rows, cols = linear_sum_assignment(dist[k])
        if rows.size and rows[0] == 0:
            out[k] = cols[0]
    return out.reshape(obs.shape[:-1])


def target_order(cfg: PEConfig, obs: np.ndarray, order: str = "nearest") -> np.ndarray:
    """The permutation of each agent's target blocks that ``sort_targets`` applies, (..., N, M) indices."""
    if order not in TARGET_ORDERS[1:]:
        raise ValueError(f"order={order!r} is invalid; accepted: {TARGET_ORDERS[1:]}")
    m = cfg.n_targets
    rel = obs[..., slot_slice(observation_slots(cfg), "target_rel_pos")].reshape(obs.shape[:-1] + (m, 2))
    key = np.einsum("...mk,...mk->...m", rel, rel)
    if order == "assigned":
        key = np.where(np.arange(m) == assigned_target(cfg, obs)[..., None], -1.0, key)
    return np.argsort(key, axis=-1, kind="stable")


def sort_targets(cfg: PEConfig, obs: np.ndarray, order: str = "nearest") -> np.ndarray:
    """Reorder each agent's target blocks (relative position and velocity together).

    The raw layout lists targets by index. "nearest": nearest first, so "the nearest target" is always
    the first block, which a shared policy learns far faster than picking the right block out of M.
    "assigned": the agent's target in the team's Hungarian assignment first (``assigned_target``),
    the others nearest first, so the agents split the targets from the first update on. Nothing is
    lost: the blocks are permuted, not dropped.

    Args:
        cfg: the game (for the layout, ``pe_env.observation.observation_slots``).
        obs: (..., N, D) float32 observations.
        order: "nearest" or "assigned".

    Returns:
        (..., N, D) float32, a copy.
    """
    idx = target_order(cfg, obs, order)[..., None]
    slots, m = observation_slots(cfg), cfg.n_targets
    pos_at, vel_at = slot_slice(slots, "target_rel_pos"), slot_slice(slots, "target_vel")
    rel = obs[..., pos_at].reshape(obs.shape[:-1] + (m, 2))
    vel = obs[..., vel_at].reshape(obs.shape[:-1] + (m, 2))
    out = obs.copy()
    out[..., pos_at] = np.take_along_axis(rel, idx, axis=-2).reshape(obs.shape[:-1] + (2 * m,))
    out[..., vel_at] = np.take_along_axis(vel, idx, axis=-2).reshape(obs.shape[:-1] + (2 * m,))
    return out


def acceleration_bound(cfg: PEConfig) -> float:
    """Largest |d²ξ/dt²| component of any target, km/h² (the state's ``target_acc`` bound), with float32 slack."""
    bound = next(sl.high for sl in state_slots(cfg) if sl.name == "target_acc")
    return 1.01 * bound + 1e-3


def claims_bound(cfg: PEConfig) -> float:
    """Largest |claim| of ``target_claims``: the diagonal of the box holding agents and targets, in km."""
    return float(2.0 * np.sqrt(2.0) * (cfg.target_bound + cfg.arena_half))


def target_claims(cfg: PEConfig, obs: np.ndarray) -> np.ndarray:
    """How much closer each agent is to each target than its nearest teammate, in km.

    claim_ij = min_{k≠i} ||ξ_j − x_k|| − ||ξ_j − x_i||, from the agent's own observation (the target
    and teammate blocks). Positive: agent i is the nearest agent to target j. This is the quantity a
    team needs to split the targets (greedy's assignment works on the same distances); given to the
    shared policy, it need not learn the pairwise geometry. With N = 1 every claim is ``claims_bound``.

    Args:
        cfg: the game.
        obs: (..., N, D) observations (targets in whatever order the blocks are in).

    Returns:
        (..., N, M) float32, in the order of the target blocks.
    """
    slots, m, n = observation_slots(cfg), cfg.n_targets, cfg.n_agents
    rel_t = obs[..., slot_slice(slots, "target_rel_pos")].reshape(obs.shape[:-1] + (m, 2))
    own = np.linalg.norm(rel_t, axis=-1)
    if n == 1:
        return np.full(own.shape, claims_bound(cfg), dtype=np.float32)
    rel_a = obs[..., slot_slice(slots, "agent_rel_pos")].reshape(obs.shape[:-1] + (n - 1, 2))
    others = np.linalg.norm(rel_t[..., :, None, :] - rel_a[..., None, :, :], axis=-1).min(axis=-1)
    return (others - own).astype(np.float32)


class ObservationReader:
    """The one stateful reader of an observation stream that every learner uses, at training and at play.

    For B teams stepping together it keeps the previous observation, so that each new observation comes
    with the frame before it: the targets' accelerations (``target_accelerations``, 2a of eq. 33 exactly up to
    the float32 of the observations) follow from the two, and are 0 at an episode's first step. It keeps
    nothing of the team's own actions, so a clone cannot learn to copy itself through it. ``SlotFeatures``
    turns (observation, previous observation) into a policy's input. Teams that restart on their own (a
    batched env's partial reset) go through ``restart``.

    Args:
        cfg: the game.
    """

    def __init__(self, cfg: PEConfig) -> None:
        self.cfg = cfg
        self._prev: np.ndarray | None = None
        self._before: np.ndarray | None = None  # what the last read returned with _prev (None: a first step)

    def reset(self) -> None:
        """A new episode starts for every team: forget the previous observation."""
        self._prev = self._before = None

    def read(self, obs: np.ndarray) -> np.ndarray | None:
        """Take the teams' observations (..., N, D) now; return the ones a step before (None at the first step)."""
        prev, self._prev = self._prev, np.array(obs, dtype=np.float32)  # a copy: the caller may reuse its array
        self._before = prev
        return prev

    def restart(self, obs: np.ndarray, mask: np.ndarray | None = None) -> np.ndarray | None:
        """Teams restart: every one (``mask`` None or all true), or those of a (B,) bool ``mask`` while the others
        play on, as a batched env's partial reset does.

        ``obs`` (B, N, D) holds the restarted teams' first observations and the others' current ones, handed again
        unchanged. Returns the previous observations to pair with ``obs``: None when every team restarts (as
        ``reset`` then ``read``); else the restarted teams' own observations (no change: accelerations 0, as at a
        first step) and, for the others, the frame that came before their current one (what the last ``read``
        returned with it), so their inputs are the ones they had. The next ``read`` pairs each team's next
        observation with ``obs``.
        """
        obs = np.array(obs, dtype=np.float32)
        if mask is None or np.all(mask):
            self._prev, self._before = obs, None
            return None
        mask = np.asarray(mask, dtype=bool).reshape(obs.shape[0])
        # Without a frame before (the others at their own first step, or nothing read yet) no change either.
        before = obs.copy() if self._before is None else self._before.copy()
        before[mask] = obs[mask]
        self._prev, self._before = obs, before
        return before

    def accelerations(self, obs: np.ndarray, prev: np.ndarray | None) -> np.ndarray:
        """(..., N, M, 2) targets' accelerations in km/h² seen between ``prev`` and ``obs`` (zeros without ``prev``)."""
        return target_accelerations(self.cfg, obs, prev)


class SlotFeatures:
    """The policy input of every agent built from the env's observations (shared mode).

    Order: the observation (target blocks in the ``sort_targets`` order), then the M target claims
    (``target_claims``, same target order) if ``claims``, then the agent's previous action (zeros at
    the first step) if ``prev_action``, then the targets' accelerations from the previous observation
    (``target_accelerations``, same target order, zeros at the first step) if ``target_acc``, then the
    observation-only greedy's action (``pursuit.greedy_actions``; greedy-avoid's, ``pursuit.avoid_actions``, with
    the residual's ``avoid``) if ``residual``, then the one-hot agent index if ``agent_ids``.

    With ``residual`` the policy's output is a correction δ to that greedy action: the env gets
    ``compose(δ, base)`` = clip(base + δ, −1, 1) (``base`` computes it), so a policy that outputs 0 plays
    ``greedy-obs`` (``greedy-avoid-obs``'s rule with ``avoid``) with the base's settings (residual policy learning:
    Silver et al. 2018, Johannink et al. 2019). With hysteresis the base keeps the team's assignment from step to
    step: ``base`` takes and returns it, as callers carry the previous observation.

    Args:
        cfg: the game.
        agent_ids: append the one-hot agent index (``add_agent_ids``).
        sort_targets: the order of the target blocks (``sort_targets``): "index" (as observed),
            "nearest" or "assigned"; False and True mean "index" and "nearest".
        claims: append the target claims.
        prev_action: append the agent's previous action in [-1, 1]: one step of memory, so a
            policy can hold a plan (a heading, a speed) from step to step.
        target_acc: append the targets' accelerations seen over the last step (a one-frame history
            of the observation): a planner's action depends on where the targets will be.
        residual: act as a correction to the observation-only greedy action, which is appended to the input:
            False, True (greedy's defaults, no hysteresis) or a mapping of the base's settings
            (``residual_settings``); ``self.residual`` holds the resolved mapping, or None.
    """

    def __init__(self, cfg: PEConfig, agent_ids: bool = True, sort_targets: bool | str = False,
                 claims: bool = False, prev_action: bool = False, target_acc: bool = False,
                 residual: bool | dict = False) -> None:
        order = {False: "index", True: "nearest"}.get(sort_targets, sort_targets) \
            if isinstance(sort_targets, (bool, np.bool_)) else sort_targets
        if order not in TARGET_ORDERS:
            raise ValueError(f"sort_targets={sort_targets!r} is invalid; accepted: {TARGET_ORDERS} or a bool")
        self.cfg, self.agent_ids, self.sort_targets, self.claims = cfg, bool(agent_ids), order, bool(claims)
        self.prev_action, self.target_acc = bool(prev_action), bool(target_acc)
        self.residual = residual_settings(residual)

    @property
    def needs_history(self) -> bool:
        """Whether the input uses the previous step (its action or its observation)."""
        return self.prev_action or self.target_acc or self.residual is not None

    def base(self, obs: np.ndarray, prev_obs: np.ndarray | None,
             assignment: np.ndarray | None = None) -> tuple[np.ndarray | None, np.ndarray | None]:
        """The residual's base action (..., N, 2) in [-1, 1] and the team's assignment (..., N) it used
        (``pursuit.greedy_actions``, or ``pursuit.avoid_actions`` with ``avoid``; ``assignment`` the one returned a
        step before, None at the first step); (None, None) without ``residual``."""
        if self.residual is None:
            return None, None
        r = self.residual
        rule = avoid_actions if r.get("avoid", False) else greedy_actions
        return rule(self.cfg, obs, prev_obs, r["lead"], r["hold"], r["leash"], assignment, r["hysteresis"])[:2]

    @staticmethod
    def compose(delta: np.ndarray, base: np.ndarray | None) -> np.ndarray:
        """The env's action from the policy's output: ``delta`` itself, or clip(base + delta, −1, 1) with a base."""
        return delta if base is None else np.clip(base + delta, -1.0, 1.0)

    def __call__(self, obs: np.ndarray, prev_action: np.ndarray | None = None,
                 prev_obs: np.ndarray | None = None, base: np.ndarray | None = None) -> np.ndarray:
        """(..., N, D) observations, (..., N, 2) previous actions and (..., N, D) previous observations (None:
        the first step) → (..., N, D') float32. ``base``: the residual's base action (``base(obs, prev_obs,
        assignment)``), required with ``residual``: only the caller knows the assignment of the step before."""
        raw = obs
        if self.sort_targets != "index":
            idx = target_order(self.cfg, obs, self.sort_targets)
            obs = sort_targets(self.cfg, obs, self.sort_targets)
        if self.claims:
            obs = np.concatenate([obs, target_claims(self.cfg, obs)], axis=-1)
        if self.prev_action:
            prev = np.zeros(obs.shape[:-1] + (2,), np.float32) if prev_action is None else prev_action
            obs = np.concatenate([obs, np.asarray(prev, np.float32)], axis=-1)
        if self.target_acc:
            acc = target_accelerations(self.cfg, raw, prev_obs)
            if self.sort_targets != "index":
                acc = np.take_along_axis(acc, idx[..., None], axis=-2)
            obs = np.concatenate([obs, acc.reshape(acc.shape[:-2] + (-1,))], axis=-1)
        if self.residual is not None:
            if base is None:
                raise ValueError("base=None is invalid with residual; accepted: the (..., N, 2) actions of base()")
            obs = np.concatenate([obs, base], axis=-1)
        return add_agent_ids(obs) if self.agent_ids else obs

    def bounds(self, low: np.ndarray, high: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(D',) bounds of the inputs given the observation bounds (D,); sorting keeps them."""
        lows, highs = [low], [high]
        if self.claims:
            c = np.full(self.cfg.n_targets, claims_bound(self.cfg), np.float32)
            lows.append(-c)
            highs.append(c)
        if self.prev_action:
            lows.append(-np.ones(2, np.float32))
            highs.append(np.ones(2, np.float32))
        if self.target_acc:
            acc = np.full(2 * self.cfg.n_targets, acceleration_bound(self.cfg), np.float32)
            lows.append(-acc)
            highs.append(acc)
        if self.residual is not None:
            lows.append(-np.ones(2, np.float32))
            highs.append(np.ones(2, np.float32))
        if self.agent_ids:
            lows.append(np.zeros(self.cfg.n_agents, np.float32))
            highs.append(np.ones(self.cfg.n_agents, np.float32))
        return np.concatenate(lows), np.concatenate(highs)
