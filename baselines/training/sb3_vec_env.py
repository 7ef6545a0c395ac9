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
from stable_baselines3.common.vec_env.base_vec_env import VecEnv, VecEnvIndices, VecEnvObs, VecEnvStepReturn

from baselines.policies.features import (
    TARGET_ORDERS,
    ObservationReader,
    SlotFeatures,
    add_agent_ids,
    assigned_target,
    sort_targets,
    target_claims,
)
from pe_env.batched import BatchedPursuitEvasion
from pe_env.config import PEConfig
from pe_env.env import REWARDS, difference_costs
from pe_env.observation import slot_bounds, state_slots

__all__ = ["REWARDS", "TARGET_ORDERS", "PEVecEnv", "SlotFeatures", "add_agent_ids", "assigned_target",
           "slot_rewards", "sort_targets", "target_claims"]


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
        return -difference_costs(cfg, info).reshape(-1)
    return np.repeat(team, cfg.n_agents)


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
        target_acc: append the targets' accelerations seen over the last step (``SlotFeatures``).
        critic_state: append the copy's global state to every slot's input (see above).
        residual: the slots' actions are corrections to the observation-only greedy (or greedy-avoid) action
            (``SlotFeatures``: a bool or the base's settings): the batched env steps with
            ``SlotFeatures.compose(action, base)``.
    """

    def __init__(self, config: PEConfig, num_copies: int, agent_ids: bool = True, sort_targets: bool | str = False,
                 claims: bool = False, reward: str = "team", render_mode: str | None = None,
                 smooth_infos: bool = False, prev_action: bool = False, critic_state: bool = False,
                 target_acc: bool = False, residual: bool | dict = False) -> None:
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
        self.features = SlotFeatures(config, agent_ids, sort_targets, claims, prev_action, target_acc, residual)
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
        self.reader = ObservationReader(config)  # the copies' last observations (target_acc, residual)
        self._base: np.ndarray | None = None  # the residual's base action of the current observations
        self._assignment: np.ndarray | None = None  # the base's agent-to-target assignment (its hysteresis)
        self._actions: np.ndarray | None = None
        self._renderer = None
        super().__init__(self.num_copies * self.n_agents, obs_space, act_space)
        self._episode_start = time.perf_counter()
        self._ret = np.zeros(self.num_copies)
        self._j_hard = np.zeros(self.num_copies)
        self._j_smooth = np.zeros(self.num_copies)

    def _slots(self, obs: np.ndarray) -> np.ndarray:
        """(B, N, D) → (B·N, D') slot observations."""
        prev_obs = self.reader.read(obs)
        self._base, self._assignment = self.features.base(obs, prev_obs, self._assignment)
        x = self.features(obs, self._prev, prev_obs, self._base)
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
        self._assignment = None
        self.reader.reset()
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
        self._actions = self.features.compose(act.reshape(self.num_copies, self.n_agents, 2), self._base)

    def step_wait(self) -> VecEnvStepReturn:
        if self._actions is None:
            raise RuntimeError("step_wait() called without step_async()")
        obs, reward, ended, info = self.batched.step(self._actions)
        truncated = bool(ended.all())  # every copy resets together here, so all end together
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
