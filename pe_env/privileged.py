"""The privileged information an env exposes to planners and analysis tools."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pe_env.config import PEConfig
from pe_env.core import boresights, observer_positions, target_positions, target_velocities

__all__ = ["PrivilegedInfo"]


@dataclass(frozen=True)
class PrivilegedInfo:
    """Everything the game's laws need, for the current episode.

    Attributes:
        config: the resolved game configuration.
        target_a, target_b, target_c: (M, 2) coefficients of eq. (33), km/h², km/h, km.
        initial_positions: (N, 2) agents' positions at t0, km.
    """

    config: PEConfig
    target_a: np.ndarray
    target_b: np.ndarray
    target_c: np.ndarray
    initial_positions: np.ndarray

    def step_times(self) -> np.ndarray:
        """(T+1,) step boundaries t0 + k dt in h."""
        cfg = self.config
        return cfg.t0 + cfg.dt * np.arange(cfg.n_steps + 1)

    def target_positions(self, t: np.ndarray) -> np.ndarray:
        """(..., M, 2) targets' positions at times t (...), eq. (33)."""
        return target_positions(self.target_a, self.target_b, self.target_c, t)

    def target_velocities(self, t: np.ndarray) -> np.ndarray:
        """(..., M, 2) targets' velocities at times t (...)."""
        return target_velocities(self.target_a, self.target_b, t)

    def observer_positions(self, t: np.ndarray) -> np.ndarray:
        """(..., P, 2) observers' positions at times t (...), eq. (34)."""
        return observer_positions(self.config, t)

    def boresights(self, t: np.ndarray) -> np.ndarray:
        """(..., P, 2) boresight unit vectors at times t (...), eq. (35)."""
        return boresights(self.config, t)
