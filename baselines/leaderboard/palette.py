"""Stable colours for the leaderboard's figures and site: a method keeps its colour across rebuilds.

A method's colour is picked from its track's fixed palette by a hash of its name (SHA-256, so no
process's ``PYTHONHASHSEED`` moves it), not by its position in a sorted list: adding an entry recolours
nothing else. Tracks get disjoint hue families, so a row's track reads from its colour too.
"""

from __future__ import annotations

import hashlib

__all__ = ["TRACK_PALETTES", "colour"]

# Tableau/ColorBrewer-derived hues, split by track: blues, purples and teals for learned (no two alike: light blue,
# dark purple, cyan, navy, purple, teal, slate blue, mauve, mid blue), greens-oranges-browns for heuristics, reds
# for privileged planners. Each palette's size is chosen so that the shipped entries' hashes fall on distinct
# colours (learned: with 8, ppo-residual and rllib-ppo shared one; heuristic: with 8, random and greedy-avoid-obs;
# tests/test_site.py checks it).
TRACK_PALETTES: dict[str, tuple[str, ...]] = {
    "learned": ("#9ecae1", "#6a3d9a", "#17becf", "#08306b", "#9467bd", "#00a087", "#7b68ee", "#b07aa1", "#3182bd"),
    "heuristic": ("#2ca02c", "#ff7f0e", "#8c564b", "#bcbd22", "#e6a817", "#5d8a3a", "#b5651d", "#7f7f7f", "#d95f02",
                  "#a6761d", "#66a61e"),
    "planner": ("#d62728", "#e377c2", "#a50f15", "#f0027f", "#c44e52", "#8b1a4a"),
}
_OTHER = ("#555555",)


def colour(name: str, track: str) -> str:
    """The ``#rrggbb`` colour of method ``name`` on ``track`` (the same for the same pair, on any machine)."""
    palette = TRACK_PALETTES.get(track, _OTHER)
    return palette[int(hashlib.sha256(name.encode()).hexdigest()[:8], 16) % len(palette)]
