"""Start-state distributions: initial agent positions and the random target model."""

from __future__ import annotations

import numpy as np

from pe_env.config import PEConfig

__all__ = ["sample_initial_positions", "sample_targets"]


def sample_initial_positions(cfg: PEConfig, rng: np.random.Generator) -> np.ndarray:
    """Initial agent positions (N, 2) in km, as ``cfg.initial_positions`` says.

    "uniform" draws i.i.d. uniform points in the arena from ``rng``; "origin" puts every agent at
    (0, 0); an explicit array is returned as given.
    """
    if isinstance(cfg.initial_positions, str):
        if cfg.initial_positions == "origin":
            return np.zeros((cfg.n_agents, 2))
        h = cfg.arena_half
        return rng.uniform(-h, h, size=(cfg.n_agents, 2))
    return np.array(cfg.initial_positions, dtype=float)


def sample_targets(cfg: PEConfig, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Target coefficients (a, b, c), each (M, 2), of eq. (33).

    For the "random" model each target is the quadratic Bézier curve
    ξ(τ) = (1−τ)² P0 + 2τ(1−τ) P1 + τ² P2, τ = (t − t0)/(tf − t0), with control points i.i.d.
    uniform on [-ρL/2, ρL/2]²; the curve stays in their convex hull, hence inside W. Rewritten in t:
    a = (P0 − 2P1 + P2)/T², b = 2(P1 − P0)/T − 2 a t0, c = P0 − 2(P1 − P0) t0/T + a t0².
    """
    if cfg.target_model == "fixed":
        return (np.array(cfg.target_a, dtype=float), np.array(cfg.target_b, dtype=float),
                np.array(cfg.target_c, dtype=float))
    half = 0.5 * cfg.target_margin * cfg.workspace_size
    p0, p1, p2 = rng.uniform(-half, half, size=(3, cfg.n_targets, 2))
    T, t0 = cfg.horizon, cfg.t0
    a = (p0 - 2 * p1 + p2) / T**2
    b1 = 2 * (p1 - p0) / T
    return a, b1 - 2 * a * t0, p0 - b1 * t0 + a * t0**2
