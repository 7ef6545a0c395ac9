"""Single-agent Gymnasium view of the game: joint observation and joint action as flat Boxes."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from pe_env.config import make_config
from pe_env.env import PursuitEvasionEnv

__all__ = ["JointPursuitEvasionEnv"]


class JointPursuitEvasionEnv(gym.Env):
    """The whole team as one Gymnasium agent (centralised control).

    Observation: the N agents' observations concatenated in agent order, ``Box`` of shape (N·D,).
    Action: the N agents' actions concatenated, ``Box(-1, 1, (2N,), float32)``. Reward: the team
    reward. ``truncated`` is True at tf; ``terminated`` is always False. Arguments as
    ``pe_env.parallel_env``; ``self.par_env`` is the wrapped ParallelEnv (``.privileged`` etc.).
    """

    metadata = PursuitEvasionEnv.metadata

    def __init__(self, scenario: str = "paper", render_mode: str | None = None, **overrides: Any) -> None:
        self.par_env = PursuitEvasionEnv(make_config(scenario, **overrides), render_mode=render_mode)
        self.render_mode = render_mode
        agents = self.par_env.possible_agents
        obs = self.par_env.observation_space(agents[0])
        n = len(agents)
        self.observation_space = gym.spaces.Box(np.tile(obs.low, n), np.tile(obs.high, n), dtype=np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, shape=(2 * n,), dtype=np.float32)

    def _flat(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        return np.concatenate([obs[a] for a in self.par_env.possible_agents])

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        obs, infos = self.par_env.reset(seed=seed, options=options)
        return self._flat(obs), infos[self.par_env.possible_agents[0]]

    def step(self, action: np.ndarray):
        agents = self.par_env.possible_agents
        act = np.asarray(action, dtype=np.float32)
        if act.shape != self.action_space.shape:
            raise ValueError(f"action must have shape {self.action_space.shape}, got {act.shape}")
        obs, rew, term, trunc, infos = self.par_env.step(dict(zip(agents, act.reshape(len(agents), 2))))
        a0 = agents[0]
        return self._flat(obs), float(rew[a0]), bool(term[a0]), bool(trunc[a0]), infos[a0]

    def render(self):
        return self.par_env.render()

    def close(self) -> None:
        self.par_env.close()
