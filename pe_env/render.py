"""Rendering: a matplotlib Figure on an Agg canvas, artists built once and updated in place."""

from __future__ import annotations

import math

import numpy as np

from pe_env.config import PEConfig
from pe_env.privileged import PrivilegedInfo

__all__ = ["Renderer", "disc_polygons", "sector_polygons"]

_TRAIL = 30  # steps of trail kept per agent and target
_ARC = 48  # polygon vertices per circle or sector arc
AGENT_COLOR, TARGET_COLOR, OBSERVER_COLOR = "tab:blue", "tab:red", "black"


def disc_polygons(centres: np.ndarray, radius: float) -> np.ndarray:
    """(K, 2) centres → (K, _ARC, 2) polygons approximating discs of ``radius``."""
    ang = np.linspace(0.0, 2 * math.pi, _ARC, endpoint=False)
    ring = radius * np.stack([np.cos(ang), np.sin(ang)], axis=-1)
    return centres[:, None, :] + ring[None]


def sector_polygons(apex: np.ndarray, direction: np.ndarray, radius: float, aperture: float) -> np.ndarray:
    """(K, 2) apexes and unit directions → (K, _ARC + 1, 2) sector polygons (apex first)."""
    heading = np.arctan2(direction[:, 1], direction[:, 0])
    ang = heading[:, None] + np.linspace(-0.5 * aperture, 0.5 * aperture, _ARC)[None]
    arc = apex[:, None, :] + radius * np.stack([np.cos(ang), np.sin(ang)], axis=-1)
    return np.concatenate([apex[:, None, :], arc], axis=1)


class Renderer:
    """Draws the region W, agents with FOV discs, targets, observers with sectors, and trails.

    Frames are uint8 (H, W, 3) of a constant size. matplotlib is imported lazily, here.
    """

    def __init__(self, cfg: PEConfig, size_px: int = 480) -> None:
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.collections import LineCollection, PolyCollection
        from matplotlib.figure import Figure
        from matplotlib.patches import Rectangle

        self.cfg = cfg
        dpi = 100
        self.fig = Figure(figsize=(size_px / dpi, size_px / dpi), dpi=dpi)
        self.canvas = FigureCanvasAgg(self.fig)
        ax = self.fig.add_axes((0.02, 0.02, 0.96, 0.92))
        extent = max(cfg.observer_path_radius, cfg.workspace_size / 2, cfg.arena_half) + 0.3
        ax.set_xlim(-extent, extent)
        ax.set_ylim(-extent, extent)
        ax.set_aspect("equal")
        ax.set_xticks([])
        ax.set_yticks([])
        half = cfg.workspace_size / 2
        ax.add_patch(Rectangle((-half, -half), 2 * half, 2 * half, fill=False, lw=1.2, ec="0.3"))
        self.sectors = PolyCollection([], facecolor=(0.2, 0.2, 0.2, 0.15), edgecolor="0.4", lw=0.6)
        self.discs = PolyCollection([], facecolor=(0.12, 0.47, 0.71, 0.12), edgecolor=AGENT_COLOR, lw=0.6)
        self.agent_trails = LineCollection([], colors=AGENT_COLOR, lw=1.0, alpha=0.7)
        self.target_trails = LineCollection([], colors=TARGET_COLOR, lw=1.0, alpha=0.7)
        for coll in (self.sectors, self.discs, self.agent_trails, self.target_trails):
            ax.add_collection(coll)
        (self.agent_pts,) = ax.plot([], [], "s", color=AGENT_COLOR, ms=6, label="agents")
        (self.target_pts,) = ax.plot([], [], "o", color=TARGET_COLOR, ms=5, label="targets")
        (self.observer_pts,) = ax.plot([], [], "^", color=OBSERVER_COLOR, ms=7, label="observers")
        ax.legend(loc="upper right", fontsize=7, framealpha=0.8)
        self.title = self.fig.suptitle("", fontsize=9)
        self._hist_agents: list[np.ndarray] = []
        self._hist_targets: list[np.ndarray] = []

    def reset(self) -> None:
        """Forget the trails (a new episode)."""
        self._hist_agents.clear()
        self._hist_targets.clear()

    def draw(self, t: float, x: np.ndarray, info: PrivilegedInfo) -> np.ndarray:
        """Render the scene at time t (h) with agents at x (N, 2) km; returns uint8 (H, W, 3)."""
        cfg = self.cfg
        xi = info.target_positions(np.float64(t))
        s = info.observer_positions(np.float64(t))
        b = info.boresights(np.float64(t))
        self._hist_agents = (self._hist_agents + [x.copy()])[-_TRAIL:]
        self._hist_targets = (self._hist_targets + [xi])[-_TRAIL:]
        self.agent_trails.set_segments(list(np.stack(self._hist_agents, axis=1)))
        self.target_trails.set_segments(list(np.stack(self._hist_targets, axis=1)))
        self.discs.set_verts(list(disc_polygons(x, cfg.agent_range)))
        self.sectors.set_verts(list(sector_polygons(s, b, cfg.observer_range, cfg.observer_aperture)))
        self.agent_pts.set_data(x[:, 0], x[:, 1])
        self.target_pts.set_data(xi[:, 0], xi[:, 1])
        self.observer_pts.set_data(s[:, 0], s[:, 1])
        self.title.set_text(f"t = {t * 60:5.1f} min")
        self.canvas.draw()
        return np.asarray(self.canvas.buffer_rgba())[..., :3].copy()

    def close(self) -> None:
        """Release the figure; calling it twice is harmless."""
        if self.fig is not None:
            self.fig.clear()
            self.fig = None
