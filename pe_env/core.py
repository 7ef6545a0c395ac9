"""Pure, batch-first physics and cost of the game, on numpy arrays or torch tensors.

Every function takes arrays with arbitrary leading batch axes ``...`` and returns arrays; nothing here
holds state or loops over agents, targets, observers or batch copies. Shapes: agents ``x`` (..., N, 2)
km, targets' coefficients ``a, b, c`` (..., M, 2), times ``t`` (...) h. Equation numbers are the
paper's (see SPEC.md for the corrections applied).

Two backends, one code: each function reads its array module from its inputs (``_ops``), numpy unless
one of them is a ``torch.Tensor``, and then returns tensors of the inputs' dtype and device. Times and
other non-array arguments may be Python numbers; numpy arrays and tensors may not be mixed. The torch
path has no in-place update, so autograd differentiates every function (the smooth counts and costs are
smooth in x, v and the actions). The numpy path updates fresh temporaries in place (``_NumpyOps.iadd``
and friends): the same equations, fewer megabyte-sized temporaries at large batches. Both lay large
pairwise differences out batch-last (``_pairwise_diff``); on torch a large tensor's reduction over a short
axis adds its slices (``_TorchOps._fold``), which beats torch's reduction kernels there. Neither changes
a value beyond rounding: numpy's results are the same as before torch was a backend, bit for bit.

The smooth-surrogate functions (``sigmoid``, ``coverage_margins``, ``sector_margins``,
``missed_smooth``, ``detections_smooth``) use only arithmetic, ``tanh``, ``sqrt``, ``sum`` and
``prod``, so they also evaluate on numpy object arrays of CasADi symbols: the oracle builds its NLP
from these very functions.
"""

from __future__ import annotations

import functools
import math
import operator
import sys
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np

from pe_env.config import PEConfig

if TYPE_CHECKING:
    import torch

    Array = np.ndarray | torch.Tensor

__all__ = [
    "AgentParts",
    "StepParts",
    "advance",
    "agent_detections_hard",
    "apply_action",
    "boresights",
    "count_gradients",
    "counts",
    "coverage_margins",
    "detections_hard",
    "detections_smooth",
    "exogenous",
    "missed_hard",
    "missed_smooth",
    "observer_positions",
    "quadrature_times",
    "running_cost",
    "step_costs",
    "sector_margins",
    "sigmoid",
    "sigmoid_grad",
    "sole_coverage_hard",
    "step_integrals",
    "target_extent",
    "target_positions",
    "target_velocities",
    "trajectory_parts",
]


# --- the two array backends --------------------------------------------------------------------


class _NumpyOps:
    """The array operations the core uses, on numpy (also on object arrays of CasADi symbols)."""

    # staticmethod: numpy's Python-level functions would otherwise bind to the instance as methods.
    tanh, sqrt, cos, sin = (staticmethod(f) for f in (np.tanh, np.sqrt, np.cos, np.sin))
    stack, moveaxis, broadcast_to, ones_like = (staticmethod(f) for f in (np.stack, np.moveaxis, np.broadcast_to,
                                                                          np.ones_like))
    # The ufuncs' own reduce: ndarray.sum adds a Python wrapper that costs more than the work at env sizes.
    sum, prod, all = (staticmethod(f) for f in (np.add.reduce, np.multiply.reduce, np.logical_and.reduce))

    # u + w, u − w, u · w in place: u is always a fresh temporary here (fewer megabyte-sized ones at large B).
    # operator's in-place functions run them without a Python frame of their own (a step makes dozens).
    iadd, isub, imul = (staticmethod(f) for f in (operator.iadd, operator.isub, operator.imul))

    @staticmethod
    def tanh_step(u: np.ndarray) -> np.ndarray:
        """(1 + tanh u) / 2, in place on the fresh tanh."""
        h = np.tanh(u)
        h += 1.0
        h *= 0.5
        return h

    @staticmethod
    def count(mask: np.ndarray, axis: int | tuple[int, ...], like: np.ndarray) -> np.ndarray:
        """Number of True entries along ``axis``, as floats."""
        return np.add.reduce(mask, axis, dtype=float)

    @staticmethod
    def asarray(u: Any, like: Any = None) -> np.ndarray:
        """u as a float array."""
        return np.asarray(u, dtype=float)

    @staticmethod
    def arange(start: int, stop: int, like: Any = None) -> np.ndarray:
        """start, …, stop − 1."""
        return np.arange(start, stop)

    @staticmethod
    def clip(u: np.ndarray, low: float, high: float | None) -> np.ndarray:
        """u clipped to [low, high] (no upper bound for None); np.clip is slower at env sizes."""
        u = np.maximum(u, low)
        return u if high is None else np.minimum(u, high)

    @staticmethod
    def cumprod(u: np.ndarray, axis: int) -> np.ndarray:
        """Running product along ``axis``."""
        return np.cumprod(u, axis=axis)

    @staticmethod
    def flip(u: np.ndarray, axis: int) -> np.ndarray:
        """u reversed along ``axis``."""
        return np.flip(u, axis)

    @staticmethod
    def concat(us: Sequence[np.ndarray], axis: int) -> np.ndarray:
        """us joined along ``axis``."""
        return np.concatenate(us, axis=axis)


class _TorchOps:
    """The same operations on torch tensors, none in place (autograd follows every one)."""

    def __init__(self) -> None:
        import torch

        self.torch = torch
        self.tanh, self.sqrt, self.cos, self.sin = torch.tanh, torch.sqrt, torch.cos, torch.sin
        self.moveaxis, self.cumprod, self.ones_like = torch.movedim, torch.cumprod, torch.ones_like

    # A reduction over an axis this short (agents, targets, observers, quadrature points) that is not the innermost
    # in memory, of a tensor this large, adds (multiplies, ands) its slices: torch's reduction kernels run 2-3×
    # slower there. Smaller tensors and innermost axes keep torch's kernels (the slices' overhead would dominate).
    _SHORT, _FOLD_MIN = 16, 2**16

    def _fold(self, u: torch.Tensor, axis: int | tuple[int, ...], op: Any, reduce: Any,
              keepdims: bool = False) -> torch.Tensor:
        """u reduced along ``axis`` by the binary ``op`` (short axes) or ``reduce(u, axis, keepdims)`` (long ones)."""
        for a in sorted((ax % u.ndim for ax in ((axis,) if isinstance(axis, int) else axis)), reverse=True):
            if 0 < u.shape[a] <= self._SHORT and u.stride(a) != 1 and u.numel() >= self._FOLD_MIN:
                u = functools.reduce(op, u.unbind(a))
                u = u.unsqueeze(a) if keepdims else u
            else:
                u = reduce(u, a, keepdims)
        return u

    def tanh_step(self, u: torch.Tensor) -> torch.Tensor:
        """(1 + tanh u) / 2 as the logistic function of 2u, which torch fuses (4× faster than tanh on the CPU)."""
        return self.torch.sigmoid(2.0 * u)

    # Out of place: u + w, u − w, u · w.
    iadd, isub, imul = (staticmethod(f) for f in (operator.add, operator.sub, operator.mul))

    def flip(self, u: torch.Tensor, axis: int) -> torch.Tensor:
        return self.torch.flip(u, (axis,))


    def stack(self, us: Sequence[torch.Tensor], axis: int) -> torch.Tensor:
        return self.torch.stack(list(us), dim=axis)

    def concat(self, us: Sequence[torch.Tensor], axis: int) -> torch.Tensor:
        return self.torch.cat(list(us), dim=axis)

    def sum(self, u: torch.Tensor, axis: int | tuple[int, ...], keepdims: bool = False) -> torch.Tensor:
        """Sum along ``axis`` (of bools: an int64 count, as torch.sum)."""
        u = u.long() if u.dtype == self.torch.bool else u
        return self._fold(u, axis, operator.add, self.torch.sum, keepdims)

    def prod(self, u: torch.Tensor, axis: int) -> torch.Tensor:
        return self._fold(u, axis, operator.mul, self.torch.prod)

    def all(self, mask: torch.Tensor, axis: int) -> torch.Tensor:
        return self._fold(mask, axis, operator.and_, self.torch.all)

    def count(self, mask: torch.Tensor, axis: int | tuple[int, ...], like: torch.Tensor) -> torch.Tensor:
        return self.sum(mask.to(self._float(like)), axis)

    def broadcast_to(self, u: torch.Tensor, shape: tuple[int, ...]) -> torch.Tensor:
        return u.broadcast_to(tuple(shape))

    def clip(self, u: torch.Tensor, low: float, high: float | None) -> torch.Tensor:
        return self.torch.clamp(u, min=low, max=high)

    def _float(self, like: Any) -> torch.dtype:
        """like's dtype if it is a floating tensor, else torch's default float dtype."""
        if isinstance(like, self.torch.Tensor) and like.is_floating_point():
            return like.dtype
        return self.torch.get_default_dtype()

    def asarray(self, u: Any, like: Any = None) -> torch.Tensor:
        """u as a floating tensor on like's device (a floating tensor u is returned as it is)."""
        if isinstance(u, self.torch.Tensor):
            return u if u.is_floating_point() else u.to(self._float(like))
        device = like.device if isinstance(like, self.torch.Tensor) else None
        # torch.tensor copies, so numpy's read-only arrays (cfg.quadrature_offsets) convert without a warning.
        return self.torch.tensor(np.asarray(u), dtype=self._float(like), device=device)

    def arange(self, start: int, stop: int, like: Any = None) -> torch.Tensor:
        device = like.device if isinstance(like, self.torch.Tensor) else None
        return self.torch.arange(start, stop, dtype=self._float(like), device=device)


_NUMPY = _NumpyOps()


@functools.cache
def _torch_ops() -> _TorchOps:
    return _TorchOps()


# Types that are never tensors: numpy arrays and scalars, Python numbers.
_PLAIN = frozenset({np.ndarray, np.float64, float, int})


def _ops(names: str, *arrays: Any) -> _NumpyOps | _TorchOps:
    """The backend of ``arrays`` (named by the space-separated ``names``): torch if any is a tensor, else numpy.

    Raises TypeError naming the numpy arrays passed beside tensors (Python and numpy scalars may be mixed in).
    """
    torch = sys.modules.get("torch")  # not imported: no tensor can have been passed
    if torch is None:
        return _NUMPY
    tensor = torch.Tensor
    for u in arrays:  # stops at the first tensor; numpy's own types skip the (slower) isinstance check
        if type(u) not in _PLAIN and isinstance(u, tensor):
            break
    else:
        return _NUMPY
    if np.ndarray in map(type, arrays):
        mixed = [n for n, u in zip(names.split(), arrays) if isinstance(u, np.ndarray)]
        raise TypeError(f"{', '.join(mixed)} must be a torch.Tensor like the other arrays (got numpy arrays)")
    return _torch_ops()


# --- motion laws -------------------------------------------------------------------------------


def target_positions(a: Array, b: Array, c: Array, t: Array | float) -> Array:
    """Targets' positions ξ_j(t) = a_j t² + b_j t + c_j, eq. (33).

    Args:
        a, b, c: (..., M, 2) coefficients in km/h², km/h, km.
        t: (...) times in h.

    Returns:
        (..., M, 2) positions in km.
    """
    xp = _ops("a b c t", a, b, c, t)
    tt = xp.asarray(t, a)[..., None, None]
    return (a * tt + b) * tt + c


def target_velocities(a: Array, b: Array, t: Array | float) -> Array:
    """Targets' velocities dξ_j/dt = 2 a_j t + b_j (derivative of eq. 33), (..., M, 2) km/h."""
    xp = _ops("a b t", a, b, t)
    return 2.0 * a * xp.asarray(t, a)[..., None, None] + b


def target_extent(a: np.ndarray, b: np.ndarray, c: np.ndarray, t0: float, tf: float) -> tuple[float, float]:
    """Largest |coordinate| (km) and |velocity component| (km/h) of targets (33) over [t0, tf]; numpy only.

    Exact: a quadratic's extremes lie at the end points or at its vertex; its derivative is linear.
    """
    with np.errstate(divide="ignore", invalid="ignore"):
        vertex = np.where(a != 0, -b / (2 * np.where(a != 0, a, 1.0)), t0)
    ts = np.stack([np.full_like(a, t0), np.full_like(a, tf), np.clip(vertex, t0, tf)])
    pos = (a * ts + b) * ts + c
    vel = 2 * a * ts[:2] + b
    return float(np.max(np.abs(pos))), float(np.max(np.abs(vel)))


def observer_positions(cfg: PEConfig, t: Array | float) -> Array:
    """Observers' positions s_k(t) = S [cos(Ωt + 2πk/P), sin(Ωt + 2πk/P)], k = 1..P, eq. (34).

    Args:
        cfg: the game.
        t: (...) times in h.

    Returns:
        (..., P, 2) positions in km.
    """
    xp = _ops("t", t)
    t = xp.asarray(t, t)
    k = xp.arange(1, cfg.n_observers + 1, like=t)
    phase = cfg.observer_path_rate * t[..., None] + 2 * math.pi * k / cfg.n_observers
    return cfg.observer_path_radius * xp.stack([xp.cos(phase), xp.sin(phase)], -1)


def boresights(cfg: PEConfig, t: Array | float) -> Array:
    """Boresight unit vectors b_k(t) = [cos ωt, sin ωt], in phase for every k, eq. (35); (..., P, 2)."""
    xp = _ops("t", t)
    phase = cfg.boresight_rate * xp.asarray(t, t)
    b = xp.stack([xp.cos(phase), xp.sin(phase)], -1)[..., None, :]
    return xp.broadcast_to(b, tuple(b.shape[:-2]) + (cfg.n_observers, 2))


# --- indicators --------------------------------------------------------------------------------


def sigmoid(z: Array, alpha: Array | float) -> Array:
    """Smooth Heaviside h(ζ) = 1 / (1 + exp(−αζ)), eq. (27), in the overflow-free tanh form (h = (1 + tanh(αζ/2))/2)."""
    return _ops("z alpha", z, alpha).tanh_step((0.5 * alpha) * z)


def sigmoid_grad(z: Array, alpha: Array | float) -> Array:
    """h'(ζ) = α h(ζ) (1 − h(ζ)), eq. (28)."""
    th = _ops("z alpha", z, alpha).tanh(0.5 * alpha * z)
    return 0.25 * alpha * (1.0 - th * th)


# Above this many elements, pairwise differences are formed in batch-last memory order.
_BATCH_LAST_MIN = 256


def _pairwise_diff(xp: _NumpyOps | _TorchOps, u: Array, w: Array) -> Array:
    """All differences u_i − w_j: (..., N) and (..., K) → (..., N, K).

    Coordinates are passed separately because numpy reductions over a trailing axis of size 2 are
    slow. For large batches the result is laid out batch-last in memory (a transposed view): the
    inner loops of this subtraction and of the later products and reductions over N and K then
    run over the whole batch instead of over N or K elements (on numpy and on torch, whose
    elementwise kernels follow the inputs' memory order). The values are identical.
    """
    if xp is _NUMPY:
        if max(u.size, w.size) < _BATCH_LAST_MIN or u.dtype == object or w.dtype == object:
            return u[..., :, None] - w[..., None, :]
        lead = np.broadcast_shapes(u.shape[:-1], w.shape[:-1])
        size = math.prod(lead)
        ut = np.ascontiguousarray(np.broadcast_to(u, lead + u.shape[-1:]).reshape(size, -1).T)
        wt = np.ascontiguousarray(np.broadcast_to(w, lead + w.shape[-1:]).reshape(size, -1).T)
        return (ut[:, None, :] - wt[None, :, :]).transpose(2, 0, 1).reshape(lead + (u.shape[-1], w.shape[-1]))
    if max(u.numel(), w.numel()) < _BATCH_LAST_MIN:
        return u[..., :, None] - w[..., None, :]
    lead = np.broadcast_shapes(tuple(u.shape[:-1]), tuple(w.shape[:-1]))  # torch.broadcast_shapes is slow Python
    size = math.prod(lead)
    ut, wt = (v.broadcast_to(lead + v.shape[-1:]).movedim(-1, 0).reshape(-1, size).contiguous() for v in (u, w))
    return (ut[:, None, :] - wt[None, :, :]).permute(2, 0, 1).reshape(lead + (u.shape[-1], w.shape[-1]))


def coverage_margins(x: Array, xi: Array, r: float) -> Array:
    """Coverage margins z_ij = ||x_i − ξ_j||² − r², the argument of H in eq. (22).

    Target j is inside agent i's disc (1) iff z_ij <= 0.

    Args:
        x: (..., N, 2) agents in km.
        xi: (..., M, 2) targets in km.
        r: agent FOV radius in km.

    Returns:
        (..., N, M) margins in km².
    """
    xp = _ops("x xi", x, xi)
    dx = _pairwise_diff(xp, x[..., 0], xi[..., 0])
    dy = _pairwise_diff(xp, x[..., 1], xi[..., 1])
    return xp.isub(xp.iadd(xp.imul(dx, dx), xp.imul(dy, dy)), r * r)


def sector_margins(x: Array, s: Array, b: Array, R: float, beta: float) -> tuple[Array, Array]:
    """Range and angle margins of the observers' sectors, the arguments of H in eq. (23).

    Agent i is inside observer k's sector (3) iff both margins are >= 0:
    g_range = R² − ||x_i − s_k||², g_angle = b_k·(x_i − s_k) − ||x_i − s_k|| cos(β/2).

    Args:
        x: (..., N, 2) agents in km.
        s: (..., P, 2) observers in km.
        b: (..., P, 2) boresight unit vectors.
        R: observer FOV radius in km.
        beta: full aperture in rad (β/2 is used, SPEC.md inconsistency 1).

    Returns:
        (g_range (..., N, P) in km², g_angle (..., N, P) in km).
    """
    xp = _ops("x s b", x, s, b)
    dx = _pairwise_diff(xp, x[..., 0], s[..., 0])
    dy = _pairwise_diff(xp, x[..., 1], s[..., 1])
    g_angle = xp.iadd(b[..., None, :, 0] * dx, b[..., None, :, 1] * dy)
    d2 = xp.iadd(xp.imul(dx, dx), xp.imul(dy, dy))  # ||x_i − s_k||² (numpy: in dx's memory)
    return R * R - d2, xp.isub(g_angle, xp.sqrt(d2) * math.cos(0.5 * beta))


def missed_hard(z: Array) -> Array:
    """Missed targets m = Σ_j Π_i [1 − 1_{S_i}(ξ_j)], eqs. (1)–(2); z: (..., N, M) margins → (...)."""
    xp = _ops("z", z)
    return xp.count(xp.all(z > 0, -2), -1, like=z)


def missed_smooth(z: Array, alpha: Array | float) -> Array:
    """Smooth missed targets m = Σ_j Π_i h(z_ij), eq. (29); (..., N, M) → (...)."""
    xp = _ops("z alpha", z, alpha)
    return xp.sum(xp.prod(sigmoid(z, alpha), -2), -1)


def detections_hard(g_range: Array, g_angle: Array) -> Array:
    """Detections n = Σ_i Σ_k 1_{K_k}(x_i), eqs. (3)–(4); margins (..., N, P) → (...)."""
    return _ops("g_range g_angle", g_range, g_angle).sum(agent_detections_hard(g_range, g_angle), -1)


def agent_detections_hard(g_range: Array, g_angle: Array) -> Array:
    """Each agent's share of (4), Σ_k 1_{K_k}(x_i), eq. (3); margins (..., N, P) → (..., N)."""
    return _ops("g_range g_angle", g_range, g_angle).count((g_range >= 0) & (g_angle >= 0), -1, like=g_range)


def sole_coverage_hard(z: Array) -> Array:
    """Targets that only agent i sees: m_{−i} − m, eq. (2) with agent i removed minus eq. (2).

    This is agent i's marginal contribution to coverage (its difference, or counterfactual, credit).

    Args:
        z: (..., N, M) coverage margins (``coverage_margins``).

    Returns:
        (..., N) counts.
    """
    xp = _ops("z", z)
    seen = ~(z > 0)  # eq. (1)
    return xp.count(seen & (xp.sum(seen, -2, keepdims=True) == 1), -1, like=z)


def detections_smooth(
    g_range: Array, g_angle: Array, alpha: Array | float, alpha_angle: Array | float | None = None
) -> Array:
    """Smooth detections n = Σ_k Σ_i h(g_range) h(g_angle), eq. (30); (..., N, P) → (...).

    ``alpha_angle`` (default ``alpha``) is the steepness of the angle factor alone: a solver can sharpen
    the beam's edges while the range factor stays wide enough to pull agents out of range.
    """
    alpha_angle = alpha if alpha_angle is None else alpha_angle
    xp = _ops("g_range g_angle", g_range, g_angle)
    return xp.sum(sigmoid(g_range, alpha) * sigmoid(g_angle, alpha_angle), (-2, -1))


def counts(
    cfg: PEConfig, x: Array, t: Array | float, a: Array, b: Array, c: Array,
    smooth: bool, alpha: Array | float | None = None,
) -> tuple[Array, Array]:
    """Missed targets m(t) and detections n(t) at agent positions x and times t.

    Args:
        cfg: the game.
        x: (..., N, 2) agents in km.
        t: (...) times in h.
        a, b, c: (..., M, 2) target coefficients (broadcast against the leading axes).
        smooth: sigmoid surrogate (29)–(30) if True, hard counts (2), (4) if False.
        alpha: sigmoid steepness; defaults to cfg.alpha.

    Returns:
        (m (...), n (...)).
    """
    alpha = cfg.alpha if alpha is None else alpha
    t = _ops("x t a b c", x, t, a, b, c).asarray(t, x)
    z = coverage_margins(x, target_positions(a, b, c, t), cfg.agent_range)
    g1, g2 = sector_margins(x, observer_positions(cfg, t), boresights(cfg, t), cfg.observer_range,
                            cfg.observer_aperture)
    if smooth:
        return missed_smooth(z, alpha), detections_smooth(g1, g2, alpha)
    return missed_hard(z), detections_hard(g1, g2)


def _exclusive_prod(xp: _NumpyOps | _TorchOps, h: Array, axis: int) -> Array:
    """Π_{i≠l} h_i along ``axis`` for every l, without dividing (h may underflow to 0)."""
    h = xp.moveaxis(h, axis, -1)
    ones = xp.ones_like(h[..., :1])
    left = xp.cumprod(xp.concat([ones, h[..., :-1]], -1), -1)
    right = xp.flip(xp.cumprod(xp.concat([ones, xp.flip(h, -1)[..., :-1]], -1), -1), -1)
    return xp.moveaxis(left * right, -1, axis)


def count_gradients(
    cfg: PEConfig, x: Array, t: Array | float, a: Array, b: Array, c: Array,
    alpha: float | None = None,
) -> tuple[Array, Array]:
    """Analytic gradients of the smooth counts with respect to each agent, eqs. (31)–(32).

    Eq. (31) is written Π_{i≠l} h instead of (h'/h) Π_i h (the same value, no division). Eq. (32) is
    implemented as the exact derivative of (30): the paper's factor 2 on its second term and its
    cos β are typos (the angle margin's gradient is b_k − cos(β/2) (x_l − s_k)/||x_l − s_k||).

    Args, shapes: as ``counts``.

    Returns:
        (∇m (..., N, 2) in 1/km, ∇n (..., N, 2) in 1/km).
    """
    alpha = cfg.alpha if alpha is None else alpha
    xp = _ops("x t a b c", x, t, a, b, c)
    t = xp.asarray(t, x)
    xi = target_positions(a, b, c, t)
    z = coverage_margins(x, xi, cfg.agent_range)
    w = sigmoid_grad(z, alpha) * _exclusive_prod(xp, sigmoid(z, alpha), axis=-2)  # (..., N, M)
    grad_m = 2.0 * xp.sum(w[..., None] * (x[..., :, None, :] - xi[..., None, :, :]), -2)  # eq. (31)

    s, bk = observer_positions(cfg, t), boresights(cfg, t)
    g1, g2 = sector_margins(x, s, bk, cfg.observer_range, cfg.observer_aperture)
    d = x[..., :, None, :] - s[..., None, :, :]
    rho = xp.sqrt(xp.sum(d * d, -1, keepdims=True))
    dg1 = -2.0 * d
    dg2 = bk[..., None, :, :] - math.cos(0.5 * cfg.observer_aperture) * d / rho
    h1, h2 = sigmoid(g1, alpha)[..., None], sigmoid(g2, alpha)[..., None]
    grad_n = xp.sum(sigmoid_grad(g1, alpha)[..., None] * h2 * dg1  # eq. (32)
                    + h1 * sigmoid_grad(g2, alpha)[..., None] * dg2, -2)
    return grad_m, grad_n


# --- agents' motion and the cost ---------------------------------------------------------------


def apply_action(cfg: PEConfig, x: Array, action: Array) -> tuple[Array, Array]:
    """Advance agents by one control step.

    The action a ∈ [-1, 1]² is projected onto the unit disc and scaled by ``max_speed`` to the
    commanded velocity. The end point is clipped to the arena (the agent stops at the wall); the
    executed velocity, the one that is charged, is the clipped displacement over dt.

    Args:
        cfg: the game.
        x: (..., N, 2) positions in km.
        action: (..., N, 2) actions in [-1, 1].

    Returns:
        (new positions (..., N, 2) km, executed velocities (..., N, 2) km/h).
    """
    xp = _ops("x action", x, action)
    # max(||a||, 1) as sqrt(max(||a||², 1)): the same number, and no infinite derivative of sqrt at a = 0.
    norm = xp.sqrt(xp.clip(action[..., :1] ** 2 + action[..., 1:] ** 2, 1.0, None))
    v_cmd = cfg.max_speed * action / norm
    h = cfg.arena_half
    x_new = xp.clip(x + v_cmd * cfg.dt, -h, h)
    return x_new, (x_new - x) / cfg.dt


class AgentParts(NamedTuple):
    """Each agent's share of a step's hard cost parts, each (..., N) shaped (``step_integrals``).

    Energy and detections are sums over agents, so their shares add up to the team's; coverage is not,
    and the share is the agent's marginal contribution (``sole_coverage_hard``).
    energy: κ ∫||ẋ_i||² dt, eqs. (7)–(9). sole_coverage: ∫ (m_{−i} − m) dt in h, the time-integrated
    number of targets only agent i sees, eq. (2). detect: ∫ Σ_k 1_{K_k}(x_i) dt in h, eqs. (3)–(4).
    """

    energy: Array
    sole_coverage: Array
    detect: Array


class StepParts(NamedTuple):
    """Integrals of the Lagrangian's parts over one or more steps, each (...) shaped.

    energy: κ Σ_i ∫||ẋ_i||² dt, eqs. (7)–(9). missed_*, detect_*: ∫ m dt and ∫ n dt in h, with the
    hard (2), (4) or smooth (29), (30) counts (the smooth ones None when not integrated). agents:
    the same hard parts split by agent (``AgentParts``), or None when not asked for. Arrays of the
    inputs' backend (numpy arrays or torch tensors).
    """

    energy: Array
    missed_hard: Array
    detect_hard: Array
    missed_smooth: Array | None
    detect_smooth: Array | None
    agents: AgentParts | None = None


def quadrature_times(cfg: PEConfig, t: Array | float) -> Array:
    """Midpoints of the ``cfg.quadrature_points`` sub-intervals of the steps starting at t.

    Args:
        cfg: the game.
        t: (...) step start times in h.

    Returns:
        (..., Q) times in h.
    """
    xp = _ops("t", t)
    t = xp.asarray(t, t)
    return t[..., None] + xp.asarray(cfg.quadrature_offsets, t)


def exogenous(cfg: PEConfig, t: Array | float, a: Array, b: Array, c: Array) -> tuple[Array, Array, Array]:
    """Targets, observers and boresights at times t: the parts of the world agents do not move.

    Args:
        cfg: the game.
        t: (*lead, *rest) times in h.
        a, b, c: (*lead, M, 2) target coefficients; ``lead`` is a prefix of t's shape.

    Returns:
        (ξ (*lead, *rest, M, 2) eq. 33, s (..., P, 2) eq. 34, b (..., P, 2) eq. 35).
    """
    t = _ops("t a b c", t, a, b, c).asarray(t, a)
    shape = tuple(a.shape[:-2]) + (1,) * (t.ndim - (a.ndim - 2)) + tuple(a.shape[-2:])
    xi = target_positions(a.reshape(shape), b.reshape(shape), c.reshape(shape), t)
    return xi, observer_positions(cfg, t), boresights(cfg, t)


def step_integrals(
    cfg: PEConfig, x: Array, v: Array, xi_q: Array, s_q: Array, b_q: Array,
    alpha: Array | float | None = None, smooth: bool = True, agents: bool = False,
) -> StepParts:
    """Integrate the Lagrangian's parts over one step for agents moving x + v (τ − t).

    Energy is exact for a constant velocity; m and n use the composite midpoint rule at the
    ``quadrature_times`` of the step, where the world is given (``exogenous``).

    Args:
        cfg: the game.
        x: (..., N, 2) positions at the step's start, km.
        v: (..., N, 2) velocities held over the step, km/h.
        xi_q: (..., Q, M, 2) targets at the step's quadrature times, km.
        s_q, b_q: (..., Q, P, 2) observers (km) and boresights there.
        alpha: sigmoid steepness for the smooth parts; defaults to cfg.alpha.
        smooth: also integrate the smooth counts (they cost about half the step); if False the
            smooth fields are None.
        agents: also split the hard parts by agent (``StepParts.agents``), from the same margins.

    Returns:
        StepParts with (...) shaped integrals.
    """
    xp = _ops("x v xi_q s_q b_q", x, v, xi_q, s_q, b_q)
    q = cfg.quadrature_points
    # Built quadrature-axis first, so the broadcast's inner loop runs over the whole batch.
    tau = xp.asarray(cfg.quadrature_offsets, x).reshape((q,) + (1,) * x.ndim)
    xq = xp.moveaxis(x + v * tau, 0, -3)
    z = coverage_margins(xq, xi_q, cfg.agent_range)
    g1, g2 = sector_margins(xq, s_q, b_q, cfg.observer_range, cfg.observer_aperture)
    alpha = cfg.alpha if alpha is None else alpha
    w = cfg.dt / q
    energy_i = cfg.power_coeff * cfg.dt * (v[..., 0] ** 2 + v[..., 1] ** 2)  # eqs. (7)–(9), per agent
    detect_i = agent_detections_hard(g1, g2)  # (..., Q, N)
    shares = AgentParts(energy=energy_i, sole_coverage=w * xp.sum(sole_coverage_hard(z), -2),
                        detect=w * xp.sum(detect_i, -2)) if agents else None
    return StepParts(
        energy=xp.sum(energy_i, -1),
        missed_hard=w * xp.sum(missed_hard(z), -1),
        detect_hard=w * xp.sum(detect_i, (-2, -1)),
        missed_smooth=w * xp.sum(missed_smooth(z, alpha), -1) if smooth else None,
        detect_smooth=w * xp.sum(detections_smooth(g1, g2, alpha), -1) if smooth else None,
        agents=shares,
    )


def running_cost(cfg: PEConfig, energy: Array | float, missed: Array | float, detect: Array | float) -> Array:
    """∫ L dt from its parts: w_E E + [w_m ∫m dt + w_n ∫n dt] / (tf − t0), eqs. (10)–(12)."""
    return cfg.w_energy * energy + (cfg.w_missed * missed + cfg.w_detect * detect) / cfg.horizon


def trajectory_parts(
    cfg: PEConfig, xs: Array, a: Array, b: Array, c: Array, alpha: Array | float | None = None,
) -> StepParts:
    """Per-step integrals of a whole piecewise-linear trajectory.

    Args:
        cfg: the game.
        xs: (..., T+1, N, 2) positions at the step boundaries t0 + k dt, km.
        a, b, c: (..., M, 2) target coefficients.
        alpha: sigmoid steepness for the smooth parts; defaults to cfg.alpha.

    Returns:
        StepParts of (..., T) arrays; summing over the last axis gives the episode's integrals.
    """
    xp = _ops("xs a b c", xs, a, b, c)
    T = xs.shape[-3] - 1
    tq = quadrature_times(cfg, cfg.t0 + cfg.dt * xp.arange(0, T, like=xs))  # (T, Q)
    xi_q, s_q, b_q = exogenous(cfg, xp.broadcast_to(tq, tuple(a.shape[:-2]) + tuple(tq.shape)), a, b, c)
    v = (xs[..., 1:, :, :] - xs[..., :-1, :, :]) / cfg.dt
    return step_integrals(cfg, xs[..., :-1, :, :], v, xi_q, s_q, b_q, alpha=alpha)


def advance(
    cfg: PEConfig, x: Array, action: Array, xi_q: Array, s_q: Array, b_q: Array,
    smooth: bool = True, agents: bool = False,
) -> tuple[Array, Array, StepParts]:
    """One control step of the game: move the agents (``apply_action``) and integrate the cost.

    Args:
        cfg: the game.
        x: (..., N, 2) positions, km.
        action: (..., N, 2) actions in [-1, 1].
        xi_q, s_q, b_q: the world at the step's quadrature times (see ``step_integrals``).
        smooth: also integrate the smooth counts (see ``step_integrals``).
        agents: also split the hard parts by agent (see ``step_integrals``).

    Returns:
        (new positions (..., N, 2), executed velocities (..., N, 2), the step's StepParts).
    """
    x_new, v = apply_action(cfg, x, action)
    return x_new, v, step_integrals(cfg, x, v, xi_q, s_q, b_q, smooth=smooth, agents=agents)


def step_costs(cfg: PEConfig, parts: StepParts) -> tuple[Array, Array | None]:
    """(∫L dt with hard counts, ∫L dt with smooth counts or None if not integrated), eq. (12)."""
    smooth = None if parts.missed_smooth is None else running_cost(
        cfg, parts.energy, parts.missed_smooth, parts.detect_smooth)
    return running_cost(cfg, parts.energy, parts.missed_hard, parts.detect_hard), smooth
