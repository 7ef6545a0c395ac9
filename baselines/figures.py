"""Figures of an episode: the paper's Figs. 3–5 and an animated GIF (filled in by the oracle work)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from baselines.rollout import EpisodeRecord

__all__ = ["write_episode_figures"]


def write_episode_figures(record: EpisodeRecord, frames: list[np.ndarray], out: Path) -> None:
    """Write the episode's figures under ``out`` (currently none)."""
