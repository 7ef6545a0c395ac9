"""The two trivial reference policies: zero velocity and uniform random actions."""

from __future__ import annotations

import numpy as np

from baselines.policies.base import Policy
from pe_env.privileged import PublicInfo

__all__ = ["RandomPolicy", "StationaryPolicy"]


class StationaryPolicy(Policy):
    """Every agent stays where it is (zero velocity)."""

    name = "stationary"
    track = "heuristic"

    def act(self, obs: np.ndarray, t: float) -> np.ndarray:
        return np.zeros((obs.shape[0], 2), dtype=np.float32)


class RandomPolicy(Policy):
    """I.i.d. uniform actions in [-1, 1]², from a generator seeded at reset."""

    name = "random"
    track = "heuristic"

    def __init__(self) -> None:
        self._rng = np.random.default_rng()

    def reset(self, info: PublicInfo, seed: int | None = None) -> None:
        self._rng = np.random.default_rng(seed)

    def act(self, obs: np.ndarray, t: float) -> np.ndarray:
        return self._rng.uniform(-1.0, 1.0, size=(obs.shape[0], 2)).astype(np.float32)
