"""Stable colours for the leaderboard's figures and site: a method keeps its colour across rebuilds.

A method's colour is picked from its track's fixed palette by a hash of its name (SHA-256, so no
process's ``PYTHONHASHSEED`` moves it), not by its position in a sorted list: adding an entry recolours
nothing else. Tracks get disjoint hue families, so a row's track reads from its colour too.
"""

from __future__ import annotations

import hashlib

__all__ = ["TRACK_PALETTES", "colour"]

# Tableau/ColorBrewer-derived hues, split by track: blues, purples and teals for learned, greens, oranges, browns and
# grey for heuristics, reds for planners. Each palette's size is chosen so that the shipped entries' hashes
# fall on distinct slots (and oracle-obs's on a free one of the heuristic and planner palettes), and the slots they
# fall on hold colours at least 25 apart in CIELAB (ΔE*76) from every other shipped entry's, on any track
# (tests/test_site.py checks both). The slot comments name the entry whose hash picks it.
TRACK_PALETTES: dict[str, tuple[str, ...]] = {
    "learned": ("#b39ddb",  # student-residual
                "#3949ab",
                "#17becf",  # benchmarl-ippo
                "#9ecae1",  # ppo-residual
                "#304ffe",  # student-obs
                "#1f77b4",  # ppo
                "#80cbc4",
                "#006064",
                "#5e35b1",  # student
                "#0d47a1",
                "#283593",
                "#00897b",  # rllib-ppo
                "#9575cd",
                "#004d40",
                "#aa00ff",
                "#08306b"),  # benchmarl-mappo
    "heuristic": ("#7f7f7f",  # random
                  "#e6ab02",
                  "#5d4037",
                  "#ff7f0e",  # greedy-avoid
                  "#8c564b",  # stationary
                  "#1b5e20",  # greedy-obs
                  "#bcbd22",  # oracle-obs, were it heuristic
                  "#fdae6b",  # greedy-avoid-obs
                  "#2ca02c"),  # greedy
    "planner": ("#e377c2",  # oracle-obs
                "#8b0000",
                "#d62728"),  # oracle
}
_OTHER = ("#555555",)


def colour(name: str, track: str) -> str:
    """The ``#rrggbb`` colour of method ``name`` on ``track`` (the same for the same pair, on any machine)."""
    palette = TRACK_PALETTES.get(track, _OTHER)
    return palette[int(hashlib.sha256(name.encode()).hexdigest()[:8], 16) % len(palette)]
