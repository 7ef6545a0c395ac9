"""The privileged information an env exposes to planners and analysis tools, and its public view."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pe_env.config import PEConfig
from pe_env.core import boresights, observer_positions, target_positions, target_velocities

__all__ = ["PRIVATE_FIELDS", "PrivilegedAccessError", "PrivilegedInfo", "PublicInfo"]


def _step_times(cfg: PEConfig) -> np.ndarray:
    return cfg.t0 + cfg.dt * np.arange(cfg.n_steps + 1)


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
        return _step_times(self.config)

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


# What a PrivilegedInfo holds that neither the observations nor the public configuration carry.
PRIVATE_FIELDS = {
    "target_a": "the targets' coefficients", "target_b": "the targets' coefficients",
    "target_c": "the targets' coefficients", "target_positions": "the targets' laws",
    "target_velocities": "the targets' laws", "initial_positions": "the episode's drawn start positions",
}


class PrivilegedAccessError(RuntimeError):
    """A policy without privileged information reached for a field of ``PrivilegedInfo`` it does not get."""


class PublicInfo:
    """What a policy that uses no privileged information gets at reset: the public game configuration.

    ``config`` is the task's configuration as published (a fixed-target task, such as the paper's,
    publishes its targets' laws there); ``step_times``, ``observer_positions`` and ``boresights`` follow
    from it. Every field of ``PRIVATE_FIELDS`` raises ``PrivilegedAccessError`` naming ``owner`` and the
    field, and the first such access stays in ``violation`` (so a policy that catches the error is still
    refused by the harness).
    """

    __slots__ = ("_config", "_owner", "violation")

    def __init__(self, config: PEConfig, owner: str) -> None:
        self._config = config
        self._owner = owner
        self.violation: str | None = None

    @property
    def config(self) -> PEConfig:
        """The public game configuration."""
        return self._config

    def step_times(self) -> np.ndarray:
        """(T+1,) step boundaries t0 + k dt in h."""
        return _step_times(self._config)

    def observer_positions(self, t: np.ndarray) -> np.ndarray:
        """(..., P, 2) observers' positions at times t (...), eq. (34)."""
        return observer_positions(self._config, t)

    def boresights(self, t: np.ndarray) -> np.ndarray:
        """(..., P, 2) boresight unit vectors at times t (...), eq. (35)."""
        return boresights(self._config, t)

    def __getattr__(self, name: str) -> object:
        if name in PRIVATE_FIELDS:
            msg = (f"{self._owner} says uses_privileged_info = False but read info.{name} "
                   f"({PRIVATE_FIELDS[name]}); accepted: info.config, info.step_times(), info.observer_positions(t), "
                   "info.boresights(t) and the observations, or uses_privileged_info = True")
            if self.violation is None:
                self.violation = msg
            raise PrivilegedAccessError(msg)
        raise AttributeError(f"{type(self).__name__!r} object has no attribute {name!r}")
