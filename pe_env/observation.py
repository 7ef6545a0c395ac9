"""Pure, batch-first encoding of the agents' observations and the global state, with their bounds."""

from __future__ import annotations

import functools
import sys
from types import ModuleType
from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np

from pe_env.config import PEConfig

if TYPE_CHECKING:
    import torch

__all__ = [
    "Slot", "encode_observations", "encode_state", "observation_slots", "slot_bounds", "slot_slice", "state_slots",
    "to_unit_box", "unit_box_bounds", "observation_unit_map",
]

# float32 rounding of a difference can overshoot an exact bound by an ulp.
_SLACK = 1e-5


def _torch_of(u: object) -> ModuleType | None:
    """The torch module if u is a torch tensor, else None (torch is not imported for numpy inputs)."""
    torch = sys.modules.get("torch")
    return torch if torch is not None and isinstance(u, torch.Tensor) else None


class Slot(NamedTuple):
    """One named block of an observation or state vector."""

    name: str
    size: int
    low: float
    high: float
    unit: str
    meaning: str


def observation_slots(cfg: PEConfig) -> list[Slot]:
    """The per-agent observation layout, in order (the env docstring's table)."""
    n, m, p = cfg.n_agents, cfg.n_targets, cfg.n_observers
    arena = cfg.arena_half
    tb, vb = cfg.target_bound + arena, cfg.target_speed_bound
    ob = cfg.observer_path_radius + arena
    return [
        Slot("own_position", 2, -arena, arena, "km", "x_i"),
        Slot("time_left", 1, 0.0, cfg.horizon, "h", "tf − t"),
        Slot("target_rel_pos", 2 * m, -tb, tb, "km", "ξ_j − x_i, j = 1..M"),
        Slot("agent_rel_pos", 2 * (n - 1), -2 * arena, 2 * arena, "km", "x_k − x_i, k ≠ i in index order"),
        Slot("observer_rel_pos", 2 * p, -ob, ob, "km", "s_k − x_i, k = 1..P"),
        Slot("target_vel", 2 * m, -vb, vb, "km/h", "dξ_j/dt, j = 1..M"),
        Slot("boresight", 2 * p, -1.0, 1.0, "1", "b_k, k = 1..P"),
    ]


def slot_slice(slots: list[Slot], name: str) -> slice:
    """Where the slot called ``name`` sits in the vector laid out as ``slots``."""
    start = 0
    for slot in slots:
        if slot.name == name:
            return slice(start, start + slot.size)
        start += slot.size
    raise ValueError(f"slot={name!r} is invalid; accepted: {[sl.name for sl in slots]}")


def state_slots(cfg: PEConfig) -> list[Slot]:
    """The global state layout, in order."""
    n, m, p = cfg.n_agents, cfg.n_targets, cfg.n_observers
    s = cfg.observer_path_radius
    # dξ/dt is linear in t and bounded by target_speed_bound at t0 and tf, so |2a| ≤ 2 bound / (tf − t0).
    acc = 2.0 * cfg.target_speed_bound / abs(cfg.tf - cfg.t0)
    return [
        Slot("time", 1, min(cfg.t0, cfg.tf), max(cfg.t0, cfg.tf), "h", "t"),
        Slot("agent_pos", 2 * n, -cfg.arena_half, cfg.arena_half, "km", "x_i"),
        Slot("target_pos", 2 * m, -cfg.target_bound, cfg.target_bound, "km", "ξ_j"),
        Slot("target_vel", 2 * m, -cfg.target_speed_bound, cfg.target_speed_bound, "km/h", "dξ_j/dt"),
        Slot("target_acc", 2 * m, -acc, acc, "km/h²", "d²ξ_j/dt²"),
        Slot("observer_pos", 2 * p, -s, s, "km", "s_k"),
        Slot("boresight", 2 * p, -1.0, 1.0, "1", "b_k"),
    ]


def slot_bounds(slots: list[Slot]) -> tuple[np.ndarray, np.ndarray]:
    """Concatenated float32 (low, high) vectors of a layout, with an ulp-scale slack."""
    low = np.concatenate([np.full(sl.size, sl.low - _SLACK * max(1.0, abs(sl.low))) for sl in slots])
    high = np.concatenate([np.full(sl.size, sl.high + _SLACK * max(1.0, abs(sl.high))) for sl in slots])
    return low.astype(np.float32), high.astype(np.float32)


def to_unit_box(values: np.ndarray, low: np.ndarray, high: np.ndarray) -> np.ndarray:
    """The affine map of the box [low, high] onto [-1, 1], entry by entry (``slot_bounds``' vectors); float32.

    Args:
        values: (..., K) values in their physical units, a numpy array or a torch tensor.
        low, high: (K,) numpy arrays, the box's bounds (low < high).

    Returns:
        (..., K) float32 values of ``values``' backend (and device), in [-1, 1] for values inside the box.
    """
    mid, half = 0.5 * (high.astype(np.float64) + low), 0.5 * (high.astype(np.float64) - low)
    torch = _torch_of(values)
    if torch is not None:
        mid, half = (torch.as_tensor(u, device=values.device) for u in (mid, half))
        return ((values - mid) / half).to(torch.float32)
    return ((values - mid) / half).astype(np.float32)


def observation_unit_map(cfg: PEConfig) -> functools.partial:
    """``to_unit_box`` on (..., D) float32 observations of ``cfg``'s game, from their box (``observation_slots``)."""
    low, high = slot_bounds(observation_slots(cfg))
    return functools.partial(to_unit_box, low=low, high=high)


def unit_box_bounds(low: np.ndarray, high: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The box [low, high]'s own image under ``to_unit_box``, with float32 rounding's slack: (K,), (K,) float32."""
    return to_unit_box(low, low, high) - np.float32(1e-6), to_unit_box(high, low, high) + np.float32(1e-6)


@functools.cache
def _relative_index(n: int, m: int, p: int) -> np.ndarray:
    """(N, M + N−1 + P) rows into [ξ_1..ξ_M, x_1..x_N, s_1..s_P]: agent i's targets, others, observers."""
    idx = np.arange(n - 1)[None, :]
    others = idx + (idx >= np.arange(n)[:, None])
    targets, observers = np.arange(m), m + n + np.arange(p)
    return np.concatenate([np.broadcast_to(targets, (n, m)), m + others, np.broadcast_to(observers, (n, p))], axis=1)


def _as_complex(points: np.ndarray) -> np.ndarray:
    """(..., K, 2) float64 points → (..., K) complex128 view x + iy."""
    return np.ascontiguousarray(points, dtype=np.float64).view(np.complex128)[..., 0]


def encode_observations(
    cfg: PEConfig, t: np.ndarray, x: np.ndarray, xi: np.ndarray, xi_dot: np.ndarray, s: np.ndarray,
    bk: np.ndarray,
) -> np.ndarray:
    """Egocentric observation of every agent, laid out as ``observation_slots``.

    Args:
        cfg: the game.
        t: (...) time in h.
        x: (..., N, 2) agents in km.
        xi, xi_dot: (..., M, 2) targets' positions (km) and velocities (km/h).
        s, bk: (..., P, 2) observers' positions (km) and boresights; leading axes may be absent.

    All numpy arrays, or all torch tensors (t may then be a Python number): the torch path builds the same
    layout out of place (autograd follows it), on the inputs' device.

    Returns:
        (..., N, D) float32 observations (a numpy array, or a tensor).
    """
    n, m, p = cfg.n_agents, cfg.n_targets, cfg.n_observers
    torch = _torch_of(x)
    if torch is not None:
        return _encode_observations_torch(torch, cfg, t, x, xi, xi_dot, s, bk)
    lead = x.shape[:-2]
    if s.shape[:-2] != lead:  # the batched env shares one observer array between copies
        s = np.broadcast_to(s, lead + (p, 2))
    world = np.concatenate([xi, x, s], axis=-2)
    # One gather and one subtraction give every relative position (targets, other agents, observers).
    # Points are viewed as complex numbers (x + iy): the subtraction is the same, component by
    # component, but runs as one long inner loop instead of many of length 2.
    rel = np.take(_as_complex(world), _relative_index(n, m, p), axis=-1) - _as_complex(x)[..., None]
    k = 3 + 2 * rel.shape[-1]
    out = np.empty(lead + (n, k + 2 * (m + p)), dtype=np.float32)
    out[..., :2] = x
    out[..., 2] = (cfg.tf - np.asarray(t, dtype=float))[..., None]
    out[..., 3:k] = rel.view(np.float64)
    out[..., k:k + 2 * m] = xi_dot.reshape(lead + (1, 2 * m))
    out[..., k + 2 * m:] = bk.reshape(bk.shape[:-2] + (1, 2 * p))
    return out


@functools.cache
def _relative_index_on(n: int, m: int, p: int, device: torch.device) -> torch.Tensor:
    """``_relative_index`` as a long tensor on ``device``."""
    import torch

    return torch.as_tensor(_relative_index(n, m, p), device=device)


def _encode_observations_torch(
    torch: ModuleType, cfg: PEConfig, t: Any, x: torch.Tensor, xi: torch.Tensor, xi_dot: torch.Tensor,
    s: torch.Tensor, bk: torch.Tensor,
) -> torch.Tensor:
    """``encode_observations`` on tensors: the same gather and differences on complex views, joined by concatenation."""
    n, m, p = cfg.n_agents, cfg.n_targets, cfg.n_observers
    lead = tuple(x.shape[:-2])
    world = torch.view_as_complex(torch.cat([xi.expand(lead + (m, 2)), x, s.expand(lead + (p, 2))], -2))
    rel = world[..., _relative_index_on(n, m, p, x.device)] - torch.view_as_complex(x.contiguous())[..., None]
    rel = torch.view_as_real(rel)  # (..., N, M + N−1 + P, 2)
    left = cfg.tf - torch.as_tensor(t, dtype=x.dtype, device=x.device)
    return torch.cat([x, left[..., None, None].expand(lead + (n, 1)), rel.reshape(lead + (n, -1)),
                      xi_dot.reshape(lead + (1, 2 * m)).expand(lead + (n, 2 * m)),
                      bk.reshape(tuple(bk.shape[:-2]) + (1, 2 * p)).expand(lead + (n, 2 * p))], -1).to(torch.float32)


def _fill(out: np.ndarray, slots: list[Slot], values: list[np.ndarray]) -> np.ndarray:
    """Write each (..., K, 2) value, flattened to (..., 2K) and broadcast over out's leading axes, into its slot."""
    start = 0
    for slot, val in zip(slots, values):
        out[..., start:start + slot.size] = val.reshape(val.shape[:-2] + (-1,))
        start += slot.size
    return out


def encode_state(
    cfg: PEConfig, t: np.ndarray, x: np.ndarray, xi: np.ndarray, xi_dot: np.ndarray, xi_ddot: np.ndarray,
    s: np.ndarray, bk: np.ndarray,
) -> np.ndarray:
    """Global state laid out as ``state_slots``; (..., S) float32.

    Arguments as ``encode_observations`` (numpy arrays or torch tensors), plus ``xi_ddot`` (..., M, 2): the
    targets' accelerations 2 a_j in km/h² (second derivative of eq. 33), constant over an episode.
    """
    slots = state_slots(cfg)
    torch = _torch_of(x)
    if torch is not None:  # the same layout, out of place
        lead = tuple(x.shape[:-2])
        t = torch.as_tensor(t, dtype=x.dtype, device=x.device)[..., None].expand(lead + (1,))
        blocks = [t] + [v.reshape(tuple(v.shape[:-2]) + (-1,)).expand(lead + (sl.size,))
                        for sl, v in zip(slots[1:], (x, xi, xi_dot, xi_ddot, s, bk))]
        return torch.cat(blocks, -1).to(torch.float32)
    out = np.empty(x.shape[:-2] + (sum(sl.size for sl in slots),), dtype=np.float32)
    return _fill(out, slots, [np.asarray(t, dtype=float)[..., None, None], x, xi, xi_dot, xi_ddot, s, bk])
