"""The interval plots' score axis, shared by the PNG figure (matplotlib) and the site's SVG.

Scores near greedy (0) and the oracle (1) are what the plots compare, but a row can lie far off (random
actions score about −10): a linear axis wide enough for it would squash the rest. So the axis is linear
on [−LINEAR, LINEAR] and logarithmic beyond (``squash``, continuous, as matplotlib's symlog), and each
panel's range is the least window ``WINDOWS`` widened to every interval it shows, with a margin. Every row's
interval is drawn, none is cut to an arrow; a row whose point lies on a logarithmic part (``far``) has its
value written beside it (``label``), being hard to read off there. Ticks are picked from 0, ±1, ±10, ±100, …
first, then ±2, ±5, ±20, …, then the halves of the linear part, so that no two are closer than a fraction of
the panel.

Raw J (the per-task plots) spans a decade and more on one task (the oracle near 50, random actions near 500):
its axis is logarithmic, from the value of 1, 1.5, 2, 3, 5, 7 × 10^k below the least mean to the one above the
largest mean + sd (``log_bounds``), ticked at those values between (``log_ticks``).
"""

from __future__ import annotations

import math
from collections.abc import Iterable

import numpy as np

__all__ = ["LINEAR", "WINDOWS", "far", "label", "log_bounds", "log_ticks", "squash", "tick_label", "ticks", "unsquash",
           "window"]

LINEAR = 1.5
# Each aggregate's least x range (around greedy = 0 and oracle = 1); the data widen it.
WINDOWS: dict[str, tuple[float, float]] = {"IQM": (-1.5, 1.5), "mean": (-1.5, 1.5), "optimality_gap": (-0.25, 2.5)}
_MARGIN = 0.04  # of the squashed span, each side


def squash(x: float | np.ndarray) -> np.ndarray:
    """The axis coordinate of score ``x``: ``x`` on [−LINEAR, LINEAR], ±LINEAR (1 + log10(|x| / LINEAR)) beyond."""
    x = np.asarray(x, dtype=float)
    far = LINEAR * (1.0 + np.log10(np.maximum(np.abs(x), LINEAR) / LINEAR))
    return np.where(np.abs(x) <= LINEAR, x, np.sign(x) * far)


def unsquash(y: float | np.ndarray) -> np.ndarray:
    """The score at axis coordinate ``y`` (``squash``'s inverse)."""
    y = np.asarray(y, dtype=float)
    far = LINEAR * 10.0 ** (np.maximum(np.abs(y), LINEAR) / LINEAR - 1.0)
    return np.where(np.abs(y) <= LINEAR, y, np.sign(y) * far)


def window(name: str, values: Iterable[float]) -> tuple[float, float]:
    """The score range of aggregate ``name``'s panel: ``WINDOWS[name]``, widened where ``values`` reach past it
    (with a margin of ``_MARGIN`` of the squashed span)."""
    base = [float(squash(v)) for v in WINDOWS[name]]
    data = [float(squash(v)) for v in values]
    if not data:
        return WINDOWS[name]
    pad = _MARGIN * (max(base[1], *data) - min(base[0], *data))
    return float(unsquash(min(base[0], min(data) - pad))), float(unsquash(max(base[1], max(data) + pad)))


def ticks(lo: float, hi: float, min_fraction: float = 0.12) -> list[float]:
    """Tick values on [lo, hi], no two closer than ``min_fraction`` of the squashed span, sorted."""
    a, b = float(squash(lo)), float(squash(hi))
    gap = min_fraction * (b - a)
    decades = range(1, max(1, math.ceil(math.log10(max(abs(lo), abs(hi), 1.0)))) + 1)
    candidates = [0.0, 1.0, -1.0, *(s * 10.0**e for e in decades for s in (1, -1))]
    candidates += [s * m * 10.0**e for e in range(decades.stop) for m in (2, 5) for s in (1, -1)]
    candidates += [k * 0.5 for k in range(-3, 4)]  # the linear part's halves, where there is room
    chosen: list[float] = []
    for t in candidates:
        if lo <= t <= hi and t not in chosen and all(abs(float(squash(t)) - float(squash(c))) >= gap for c in chosen):
            chosen.append(t)
    return sorted(chosen)


def _number(x: float) -> str:
    text = f"{x:.1f}"
    return ("0.0" if float(text) == 0.0 else text).replace("-", "\u2212")


def tick_label(t: float) -> str:
    """A tick's label: as few decimals as it needs (at most one), a minus sign for negatives."""
    return _number(t).removesuffix(".0")


def far(point: float) -> bool:
    """Whether ``point`` lies on a logarithmic part of the axis."""
    return abs(point) > LINEAR


def label(point: float, ci: list[float] | None) -> str:
    """``point [lo, hi]`` at one decimal, for a row on a logarithmic part."""
    return _number(point) + (f" [{_number(ci[0])}, {_number(ci[1])}]" if ci else "")


_LOG_STEPS = (1, 1.5, 2, 3, 5, 7)  # the values of a decade a raw-J axis starts, ends and is ticked at


def log_ticks(lo: float, hi: float) -> list[float]:
    """The ``_LOG_STEPS`` values of each decade in [lo, hi] (0 < lo < hi)."""
    k, out = math.floor(math.log10(lo)), []
    while 10 ** k <= hi:
        out += [float(m * 10 ** k) for m in _LOG_STEPS if lo <= m * 10 ** k <= hi]
        k += 1
    return out


def log_bounds(lo: float, hi: float) -> tuple[float, float]:
    """The ``_LOG_STEPS`` value at or below ``lo`` and the one at or above ``hi`` (0 < lo <= hi)."""
    k = math.floor(math.log10(lo))
    below = max(m * 10 ** j for j in (k - 1, k) for m in _LOG_STEPS if m * 10 ** j <= lo)
    k = math.floor(math.log10(hi))
    above = min(m * 10 ** j for j in (k, k + 1) for m in _LOG_STEPS if m * 10 ** j >= hi)
    return float(below), float(above)
