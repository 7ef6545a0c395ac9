"""The policy interface every baseline, oracle and learned policy implements."""

from __future__ import annotations

import warnings
from abc import ABC, abstractmethod

import numpy as np

from pe_env.config import PEConfig
from pe_env.privileged import PrivilegedInfo, PublicInfo

__all__ = ["Policy", "check_trained_game"]


class Policy(ABC):
    """A team policy: reset with the env's privileged information, then act on observations.

    Subclasses set ``name`` and implement ``act``. Planners override ``reset`` (to plan) and, for
    the free-start problem, ``initial_positions``. ``track`` is the leaderboard track the policy
    competes in: "learned" (trained, acting on the agents' own observations; the default),
    "heuristic" (hand-written rules) or "planner" (policies that optimise the episode when they play). The
    track says how a policy acts, not what it knows: ``uses_privileged_info`` says whether the policy needs
    the episode's ``PrivilegedInfo`` (the targets' laws at reset, before any observation shows them, and the
    drawn start positions) beyond what the observations, with memory, and the public configuration carry; the
    leaderboard shows it beside every entry as its information ("privileged" or "observations"). The laws
    themselves follow from two consecutive observations (``pursuit.observed_laws``), so a planner on
    observations (``oracle-obs``) plans as the oracle does, one step later.
    The harness (``run_episode``) holds the class to it: a class that says False gets, at
    ``reset`` and ``initial_positions``, a ``PublicInfo`` (the public configuration, the observers' laws),
    and reaching for anything else ends the episode with a ``PolicyError`` naming the field. On the learned
    track such a class gets at ``reset`` not the episode's seed (from which the env would re-draw the laws)
    but a seed of its own, a one-way hash of it (``baselines.evaluation.rollout.own_seed``).
    """

    name: str = "policy"
    track: str = "learned"
    uses_privileged_info: bool = False

    def initial_positions(self, info: PrivilegedInfo | PublicInfo) -> np.ndarray | None:
        """Where the agents should start, for the free-start problem; None to keep the env's draw.

        Args:
            info: the episode's privileged information (targets drawn, start not yet chosen), or its
                public view for a policy that uses none.

        Returns:
            (N, 2) positions in km inside the arena, or None.
        """
        return None

    def check_config(self, config: PEConfig) -> None:  # noqa: B027 (optional hook)
        """Raise ValueError, naming why, when this policy cannot play ``config`` (e.g. a model's N, M, P)."""

    def reset(self, info: PrivilegedInfo | PublicInfo, seed: int | None = None) -> None:  # noqa: B027 (optional hook)
        """Start an episode whose laws and start positions are ``info``; ``seed`` seeds any randomness.

        A class that uses no privileged information gets the episode's public view (``PublicInfo``); on the
        learned track its ``seed`` is its own (a hash of the episode's), not the env's.
        """

    @abstractmethod
    def act(self, obs: np.ndarray, t: float) -> np.ndarray:
        """Actions for every agent.

        Args:
            obs: (N, D) float32 observations in agent order.
            t: current time in h.

        Returns:
            (N, 2) actions in [-1, 1].
        """

    def solve_info(self) -> dict[str, float]:
        """Diagnostics of the last reset (e.g. planning time, predicted J); empty by default."""
        return {}


def check_trained_game(trained: PEConfig, config: PEConfig, model: str, shape_only: bool = False) -> None:
    """A learned policy's check of the game it plays against the one its model was trained on.

    Args:
        trained: the config the model was trained on.
        config: the game to play.
        model: the model's path, for the messages.
        shape_only: only the shape check (``Policy.check_config``), no warning.

    Raises:
        ValueError: the agent, target or observer counts (N, M, P) differ: the inputs would not fit.
    """
    shape = (trained.n_agents, trained.n_targets, trained.n_observers)
    if shape != (config.n_agents, config.n_targets, config.n_observers):
        raise ValueError(f"the model in {model} was trained with (N, M, P) = {shape}; "
                         f"this game has {(config.n_agents, config.n_targets, config.n_observers)}")
    if not shape_only and trained.to_dict() | {"name": config.name} != config.to_dict():
        warnings.warn(f"the game differs from the one {model} was trained on ({trained.name!r})", stacklevel=3)
