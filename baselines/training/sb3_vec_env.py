"""Stable-Baselines3 ``VecEnv`` over ``pe_env.BatchedPursuitEvasion`` with parameter sharing.

Every (env copy, agent) pair is one SB3 slot: slot ``i * N + j`` is agent j of copy i, so one policy
is trained on all agents' experience. No SuperSuit: its SB3 path fails with ``PPO(..., seed=0)``.
"""

from __future__ import annotations

import time
from collections.abc import Iterable, Sequence
from dataclasses import replace
from typing import Any

import gymnasium as gym
import numpy as np
from scipy.optimize import linear_sum_assignment
from stable_baselines3.common.vec_env.base_vec_env import VecEnv, VecEnvIndices, VecEnvObs, VecEnvStepReturn

from pe_env.batched import BatchedPursuitEvasion
from pe_env.config import PEConfig
from pe_env.core import running_cost
from pe_env.observation import observation_slots, slot_bounds, slot_slice, state_slots

REWARDS = ("team", "difference")

TARGET_ORDERS = ("index", "nearest", "assigned")

__all__ = ["REWARDS", "TARGET_ORDERS", "PEVecEnv", "SlotFeatures", "add_agent_ids", "assigned_target",
           "slot_rewards", "sort_targets", "target_claims"]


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
    if order not in TARGET_ORDERS[1:]:
        raise ValueError(f"order={order!r} is invalid; accepted: {TARGET_ORDERS[1:]}")
    slots, m = observation_slots(cfg), cfg.n_targets
    pos_at, vel_at = slot_slice(slots, "target_rel_pos"), slot_slice(slots, "target_vel")
    rel = obs[..., pos_at].reshape(obs.shape[:-1] + (m, 2))
    vel = obs[..., vel_at].reshape(obs.shape[:-1] + (m, 2))
    key = np.einsum("...mk,...mk->...m", rel, rel)
    if order == "assigned":
        key = np.where(np.arange(m) == assigned_target(cfg, obs)[..., None], -1.0, key)
    idx = np.argsort(key, axis=-1, kind="stable")[..., None]
    out = obs.copy()
    out[..., pos_at] = np.take_along_axis(rel, idx, axis=-2).reshape(obs.shape[:-1] + (2 * m,))
    out[..., vel_at] = np.take_along_axis(vel, idx, axis=-2).reshape(obs.shape[:-1] + (2 * m,))
    return out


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


def slot_rewards(cfg: PEConfig, reward: str, team: np.ndarray, info: dict[str, np.ndarray]) -> np.ndarray:
    """Every slot's reward for one step of B copies (``PEVecEnv``'s ``reward`` modes).

    Args:
        cfg: the game.
        reward: "team" or "difference".
        team: (B,) team rewards of the step.
        info: the batched env's step infos (with ``agent_parts`` for "difference").

    Returns:
        (B·N,) rewards, slot i·N + j = agent j of copy i.
    """
    if reward == "difference":
        # running_cost with the coverage term negated: agent i is credited with the targets only it sees.
        cost_i = running_cost(cfg, info["agent_energy"], -info["agent_sole_coverage"], info["agent_detect"])
        return -cost_i.reshape(-1)
    return np.repeat(team, cfg.n_agents)


class SlotFeatures:
    """The policy input of every agent built from the env's observations (shared mode).

    Order: the observation (target blocks in the ``sort_targets`` order), then the M target claims
    (``target_claims``, same target order) if ``claims``, then the agent's previous action (zeros at
    the first step) if ``prev_action``, then the one-hot agent index if ``agent_ids``.

    Args:
        cfg: the game.
        agent_ids: append the one-hot agent index (``add_agent_ids``).
        sort_targets: the order of the target blocks (``sort_targets``): "index" (as observed),
            "nearest" or "assigned"; False and True mean "index" and "nearest".
        claims: append the target claims.
        prev_action: append the agent's previous action in [-1, 1]: one step of memory, so a
            policy can hold a plan (a heading, a speed) from step to step.
    """

    def __init__(self, cfg: PEConfig, agent_ids: bool = True, sort_targets: bool | str = False,
                 claims: bool = False, prev_action: bool = False) -> None:
        order = {False: "index", True: "nearest"}.get(sort_targets, sort_targets) \
            if isinstance(sort_targets, (bool, np.bool_)) else sort_targets
        if order not in TARGET_ORDERS:
            raise ValueError(f"sort_targets={sort_targets!r} is invalid; accepted: {TARGET_ORDERS} or a bool")
        self.cfg, self.agent_ids, self.sort_targets, self.claims = cfg, bool(agent_ids), order, bool(claims)
        self.prev_action = bool(prev_action)

    def __call__(self, obs: np.ndarray, prev_action: np.ndarray | None = None) -> np.ndarray:
        """(..., N, D) observations (and (..., N, 2) previous actions, None: zeros) → (..., N, D') float32."""
        if self.sort_targets != "index":
            obs = sort_targets(self.cfg, obs, self.sort_targets)
        if self.claims:
            obs = np.concatenate([obs, target_claims(self.cfg, obs)], axis=-1)
        if self.prev_action:
            prev = np.zeros(obs.shape[:-1] + (2,), np.float32) if prev_action is None else prev_action
            obs = np.concatenate([obs, np.asarray(prev, np.float32)], axis=-1)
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
        if self.agent_ids:
            lows.append(np.zeros(self.cfg.n_agents, np.float32))
            highs.append(np.ones(self.cfg.n_agents, np.float32))
        return np.concatenate(lows), np.concatenate(highs)


class PEVecEnv(VecEnv):
    """B copies × N agents of the game as B·N SB3 slots sharing one policy.

    Observation of a slot: the agent's (D,) observation (target blocks in the ``sort_targets`` order,
    plus its target claims if ``claims`` and its one-hot index if ``agent_ids``; see ``SlotFeatures``);
    action: its (2,) action in [-1, 1]; reward (``reward``): "team", the team reward of its copy
    (−∫L dt over the step), or "difference", the agent's difference reward D_i = G − G_{−i}: the team
    reward minus the team reward had agent i not been there (Wolpert & Tumer's wonderful-life utility),
    i.e. −[w_E E_i + (w_n ∫ n_i dt − w_m ∫ (m_{−i} − m) dt) / (tf − t0)] (``core.step_integrals`` with ``agents``).
    Only agent i's actions move the G_{−i} part away, so D_i has the team reward's gradient in agent
    i's own actions without the noise of its teammates' costs. The episode statistics (``episode``,
    ``J_hard``) are the team's either way.
    All copies share one horizon, so every slot is done together after ``config.n_steps`` steps; the
    episode ends by the time limit, so infos carry ``terminal_observation`` and
    ``TimeLimit.truncated = True`` (SB3 bootstraps from the terminal value), plus an ``episode``
    record (return ``r``, length ``l``, wall time ``t``) and the episode's hard J (and smooth J if
    ``smooth_infos``).
    The copies are then reset automatically. ``seed(s)`` seeds copy i with s + i at the next reset.

    With ``critic_state``, every slot's input is ``[features, env.state() of its copy]`` for a
    centralised critic (``baselines.training.mappo.CentralCriticPolicy``, whose actor reads only the
    first ``actor_dim`` entries). ``set_cost(alpha)`` switches the reward to the smooth surrogate
    (27)–(30) at steepness α, paid as the team reward (the per-agent parts are hard counts), and
    ``set_cost(None)`` back to the hard cost; the episode records stay hard (``J_hard``).

    Args:
        config: the game.
        num_copies: B, the number of game copies.
        agent_ids: append the agent's one-hot index to its observation.
        sort_targets: the order of each agent's target blocks (see ``SlotFeatures``).
        claims: append each agent's target claims (``target_claims``).
        reward: "team" or "difference" (see above).
        render_mode: None or "rgb_array" (renders copy 0).
        smooth_infos: also integrate the smooth-indicator parts (for ``J_smooth`` in the episode-end
            infos); off by default since it doubles the cost of a step and the reward does not use it.
        prev_action: append each agent's previous action to its input (``SlotFeatures``).
        critic_state: append the copy's global state to every slot's input (see above).
    """

    def __init__(self, config: PEConfig, num_copies: int, agent_ids: bool = True, sort_targets: bool | str = False,
                 claims: bool = False, reward: str = "team", render_mode: str | None = None,
                 smooth_infos: bool = False, prev_action: bool = False, critic_state: bool = False) -> None:
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode={render_mode!r} is invalid; accepted: None or 'rgb_array'")
        if reward not in REWARDS:
            raise ValueError(f"reward={reward!r} is invalid; accepted: {REWARDS}")
        if reward == "difference" and config.indicator != "hard":
            raise ValueError("reward='difference' needs indicator='hard' (the per-agent parts are hard counts)")
        self.config, self.reward = config, reward
        self.batched = BatchedPursuitEvasion(config, num_copies, smooth_infos=smooth_infos,
                                             agent_parts=reward == "difference")
        self._smooth_infos = bool(smooth_infos)
        self.num_copies = self.batched.num_envs
        self.n_agents = config.n_agents
        self.features = SlotFeatures(config, agent_ids, sort_targets, claims, prev_action)
        self.render_mode = render_mode
        self.critic_state = bool(critic_state)
        low, high = self.features.bounds(self.batched.obs_low, self.batched.obs_high)
        self.actor_dim = low.size
        if self.critic_state:
            s_low, s_high = slot_bounds(state_slots(config))
            low, high = np.concatenate([low, s_low]), np.concatenate([high, s_high])
        obs_space = gym.spaces.Box(low, high, dtype=np.float32)
        act_space = gym.spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
        self._seed: int | None = None
        self._alpha: float | None = None
        self._prev = np.zeros((self.num_copies, self.n_agents, 2), np.float32)
        self._actions: np.ndarray | None = None
        self._renderer = None
        super().__init__(self.num_copies * self.n_agents, obs_space, act_space)
        self._episode_start = time.perf_counter()
        self._ret = np.zeros(self.num_copies)
        self._j_hard = np.zeros(self.num_copies)
        self._j_smooth = np.zeros(self.num_copies)

    def _slots(self, obs: np.ndarray) -> np.ndarray:
        """(B, N, D) → (B·N, D') slot observations."""
        x = self.features(obs, self._prev)
        if self.critic_state:
            state = np.repeat(self.batched.state()[:, None, :], self.n_agents, axis=1)
            x = np.concatenate([x, state], axis=-1)
        return x.reshape(self.num_envs, -1)

    def set_cost(self, alpha: float | None) -> None:
        """Pay the smooth cost (27)–(30) at steepness ``alpha`` (> 0) from the next step, or the hard cost (None)."""
        if alpha is not None and not (np.isfinite(alpha) and alpha > 0):
            raise ValueError(f"alpha={alpha!r} is invalid; accepted: a finite number > 0, or None for the hard cost")
        self._alpha = None if alpha is None else float(alpha)
        # The batched env integrates the smooth parts at its config's alpha; the reward here picks the indicator.
        cfg = self.config
        self.batched.config = cfg if alpha is None else replace(cfg, alpha=float(alpha))
        self.batched.smooth_infos = alpha is not None or self._smooth_infos

    def seed(self, seed: int | None = None) -> Sequence[int | None]:
        """Seed copy i with ``seed + i`` at the next reset; returns the seed of every slot's copy."""
        if seed is None:
            seed = int(np.random.default_rng().integers(0, 2**31 - 1))
        self._seed = int(seed)
        return [self._seed + i for i in range(self.num_copies) for _ in range(self.n_agents)]

    def reset(self) -> VecEnvObs:
        """Reset every copy (with the pending seed, if any) and return (B·N, D') observations."""
        obs = self.batched.reset(seed=self._seed)
        seeds = [None] * self.num_copies if self._seed is None else [self._seed + i for i in range(self.num_copies)]
        self._seed = None
        self._prev[:] = 0.0
        self._reset_stats()
        self.reset_infos = [{"t": self.config.t0, "copy_seed": seeds[k // self.n_agents]}
                            for k in range(self.num_envs)]
        if self._renderer is not None:
            self._renderer.reset()
        return self._slots(obs)

    def _reset_stats(self) -> None:
        self._ret[:] = 0.0
        self._j_hard[:] = 0.0
        self._j_smooth[:] = 0.0
        self._episode_start = time.perf_counter()

    def step_async(self, actions: np.ndarray) -> None:
        act = np.asarray(actions, dtype=float)
        if act.shape != (self.num_envs, 2):
            raise ValueError(f"actions must have shape ({self.num_envs}, 2), got {act.shape}")
        self._actions = act.reshape(self.num_copies, self.n_agents, 2)

    def step_wait(self) -> VecEnvStepReturn:
        if self._actions is None:
            raise RuntimeError("step_wait() called without step_async()")
        obs, reward, truncated, info = self.batched.step(self._actions)
        self._prev = self._actions.astype(np.float32)
        self._actions = None
        self._ret += reward
        self._j_hard += info["cost_hard"]
        if "cost_smooth" in info and self._smooth_infos:
            self._j_smooth += info["cost_smooth"]
        n = self.n_agents
        if self._alpha is None:
            rewards = slot_rewards(self.config, self.reward, reward, info).astype(np.float32)
        else:
            rewards = slot_rewards(self.config, "team", -info["cost_smooth"], info).astype(np.float32)
        dones = np.full(self.num_envs, truncated, dtype=bool)
        t = float(self.batched.t[0])
        infos: list[dict[str, Any]] = [{"t": t, "cost_hard": float(c)} for c in np.repeat(info["cost_hard"], n)]
        slot_obs = self._slots(obs)
        if truncated:
            length = self.config.n_steps
            wall = time.perf_counter() - self._episode_start
            for k, inf in enumerate(infos):
                c = k // n
                inf["terminal_observation"] = slot_obs[k]
                inf["TimeLimit.truncated"] = True
                inf["episode"] = {"r": float(self._ret[c]), "l": length, "t": wall}
                inf["J_hard"] = float(self._j_hard[c])
                if self._smooth_infos:
                    inf["J_smooth"] = float(self._j_smooth[c])
            slot_obs = self.reset()
        return slot_obs, rewards, dones, infos

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    def render(self, mode: str | None = None) -> np.ndarray | None:
        """An rgb_array frame of copy 0 (uint8 (H, W, 3)); None without a render_mode."""
        mode = mode or self.render_mode
        if mode is None:
            return None
        if mode != "rgb_array":
            raise ValueError(f"mode={mode!r} is invalid; accepted: 'rgb_array'")
        if self._renderer is None:
            from pe_env.render import Renderer

            self._renderer = Renderer(self.config)
        return self._renderer.draw(float(self.batched.t[0]), self.batched.positions[0], self.batched.privileged(0))

    def get_images(self) -> Sequence[np.ndarray | None]:
        """One frame per slot; the slots of one copy show the same scene, only copy 0 is drawn."""
        frame = self.render("rgb_array")
        return [frame if k < self.n_agents else None for k in range(self.num_envs)]

    # Every slot views the one shared batched env, so attributes and methods are resolved once on it
    # (or on this VecEnv) and the answer is repeated per requested slot.
    def _target(self, name: str) -> Any:
        if hasattr(self.batched, name):
            return self.batched
        if name in self.__dict__ or hasattr(type(self), name):
            return self
        raise AttributeError(f"neither PEVecEnv nor BatchedPursuitEvasion has attribute {name!r}")

    def _all(self, indices: VecEnvIndices) -> list[int]:
        idx = list(self._get_indices(indices))
        for i in idx:
            if not 0 <= i < self.num_envs:
                raise ValueError(f"indices must lie in [0, {self.num_envs}), got {i}")
        return idx

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        value = getattr(self._target(attr_name), attr_name)
        return [value for _ in self._all(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        idx = self._all(indices)
        if sorted(idx) != list(range(self.num_envs)):
            raise ValueError("set_attr: all slots share one batched env; indices must be None (every slot)")
        target = self.batched if hasattr(self.batched, attr_name) else self
        setattr(target, attr_name, value)

    def env_method(self, method_name: str, *method_args: Any, indices: VecEnvIndices = None,
                   **method_kwargs: Any) -> list[Any]:
        """Call the shared env's method once and return its result for each requested slot."""
        idx = self._all(indices)
        result = getattr(self._target(method_name), method_name)(*method_args, **method_kwargs)
        return [result for _ in idx]

    def env_is_wrapped(self, wrapper_class: type[gym.Wrapper], indices: VecEnvIndices = None) -> list[bool]:
        """No slot is a Gymnasium env, so none is wrapped."""
        return [False for _ in self._all(indices)]

    def _get_indices(self, indices: VecEnvIndices) -> Iterable[int]:
        if indices is None:
            return range(self.num_envs)
        if isinstance(indices, (int, np.integer)):
            return [int(indices)]
        return [int(i) for i in indices]
