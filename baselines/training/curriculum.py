"""The smooth-cost curriculum: train on the surrogate (27)–(30) with α raised, then on the hard cost.

The hard indicators (1)–(4) give a reward that is flat almost everywhere in the agents' positions;
the sigmoid surrogate at small α gives a gradient towards coverage and away from the beams. Raising
α geometrically over training is the oracle's continuation (``baselines.policies.oracle``) done by
RL; the last part of training (if any) pays the hard cost, which is what every evaluation scores.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Any

__all__ = ["CurriculumSpec", "curriculum_callback"]


@dataclass(frozen=True)
class CurriculumSpec:
    """The α schedule of the ``curriculum`` block of a hyperparameter file.

    Attributes:
        alpha_start: α at the start of training (> 0, 1/km like the margins it scales).
        alpha_end: α at the end of the smooth phase (≥ alpha_start).
        smooth_fraction: share of the training timesteps paid in the smooth cost, in (0, 1]; the rest
            pays the hard cost.
    """

    alpha_start: float = 1.0
    alpha_end: float = 100.0
    smooth_fraction: float = 0.5

    def __post_init__(self) -> None:
        if not (math.isfinite(self.alpha_start) and self.alpha_start > 0):
            raise ValueError(f"curriculum.alpha_start={self.alpha_start!r} is invalid; accepted: a finite number > 0")
        if not (math.isfinite(self.alpha_end) and self.alpha_end >= self.alpha_start):
            raise ValueError(f"curriculum.alpha_end={self.alpha_end!r} is invalid; accepted: a finite number >= "
                             f"alpha_start ({self.alpha_start})")
        if not 0 < self.smooth_fraction <= 1:
            raise ValueError(f"curriculum.smooth_fraction={self.smooth_fraction!r} is invalid; accepted: (0, 1]")

    @classmethod
    def from_dict(cls, raw: dict[str, Any]) -> CurriculumSpec:
        """Build from a YAML block; unknown keys raise ValueError naming them."""
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(raw) - known)
        if unknown:
            raise ValueError(f"curriculum keys {unknown} are unknown; accepted: {sorted(known)}")
        return cls(**{k: float(v) for k, v in raw.items()})

    def alpha_at(self, progress: float) -> float | None:
        """α at a training progress in [0, 1] (timesteps done / total), or None for the hard cost.

        Geometric from ``alpha_start`` to ``alpha_end`` over the smooth phase: equal ratios per unit of
        progress, as the oracle's stages (1, 10, 100) are.
        """
        if progress >= self.smooth_fraction and self.smooth_fraction < 1:
            return None
        frac = min(max(progress / self.smooth_fraction, 0.0), 1.0)
        return self.alpha_start * (self.alpha_end / self.alpha_start) ** frac


def curriculum_callback(spec: CurriculumSpec, total_timesteps: int):
    """An SB3 callback that sets the training env's cost (``PEVecEnv.set_cost``) before every rollout.

    Its ``history`` lists {"timesteps", "alpha"} (alpha None: hard) at every change.
    """
    from stable_baselines3.common.callbacks import BaseCallback

    class Curriculum(BaseCallback):
        def __init__(self) -> None:
            super().__init__()
            self.history: list[dict[str, Any]] = []

        def _on_rollout_start(self) -> None:
            alpha = spec.alpha_at(self.num_timesteps / total_timesteps)
            if not self.history or self.history[-1]["alpha"] != alpha:
                self.training_env.env_method("set_cost", alpha)
                self.history.append({"timesteps": int(self.num_timesteps), "alpha": alpha})
            self.logger.record("curriculum/alpha", 0.0 if alpha is None else alpha)

        def _on_step(self) -> bool:
            return True

    return Curriculum()
