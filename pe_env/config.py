"""Game configuration: one frozen dataclass, validated once, and the named scenarios.

Every Table I parameter of the paper is a field (the docstring gives the paper's symbol and unit),
plus the environment's own settings (control step, speed limit, arena, indicator, quadrature, start
positions and target model). Lengths are in km, times in h, speeds in km/h.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

__all__ = ["PEConfig", "SCENARIOS", "make_config", "TABLE_II_A", "TABLE_II_B", "TABLE_II_C"]

# Table II of the paper: one row per target, columns (x, y).
TABLE_II_A = ((-0.831, -0.979), (-1.156, -0.534), (-2.003, 0.964), (0.520, -0.020))  # km/h²
TABLE_II_B = ((1.019, -0.798), (-0.715, -0.133), (-0.225, 1.351), (-0.035, -0.589))  # km/h
TABLE_II_C = ((-0.294, 2.526), (-1.120, 0.308), (1.655, -0.865), (-1.257, -0.848))  # km

_INDICATORS = ("hard", "smooth")
_TARGET_MODELS = ("fixed", "random")
_INIT_MODES = ("uniform", "origin")


def _pairs(value: Any, name: str, rows: int | None) -> tuple[tuple[float, float], ...]:
    arr = np.asarray(value, dtype=float)
    if arr.ndim != 2 or arr.shape[1] != 2 or (rows is not None and arr.shape[0] != rows):
        want = f"({rows}, 2)" if rows is not None else "(K, 2)"
        raise ValueError(f"{name} must have shape {want}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite, got {arr.tolist()}")
    return tuple((float(x), float(y)) for x, y in arr)


@dataclass(frozen=True)
class PEConfig:
    """All parameters of one pursuit-evasion surveillance game.

    Table I fields (paper symbol, unit):
        n_agents (N), n_targets (M), n_observers (P): counts, each >= 1.
        observer_range (R, km): radius of the observers' sector FOV.
        agent_range (r, km): radius of the agents' disc FOV.
        observer_path_radius (S, km): radius of the observers' circular path, eq. (34).
        workspace_size (L, km): side of the region of interest W = [-L/2, L/2]².
        observer_aperture (β, rad): full aperture of the sector, in (0, π); the half angle β/2 is
            used everywhere (SPEC.md, inconsistency 1).
        t0, tf (h): start and end of the game.
        power_coeff (κ, W/(km/h)²): energy coefficient, eq. (7).
        w_energy, w_missed, w_detect (w_E, w_m, w_n): objective weights, eq. (10).
        observer_path_rate (Ω, rad/h): observers' angular speed on their path, eq. (34).
        boresight_rate (ω, rad/h): boresights' angular speed, eq. (35).
        alpha (α): steepness of the sigmoid surrogate, eq. (27).

    Environment fields:
        dt (h): control step; the action (a velocity) is held over one step. The default of 10 s
            (360 steps per hour) lets an agent react to a beam: the 30° beam turning at ω = 24π rad/h
            sweeps past a point in about 25 s once every 5 minutes, so a 10 s step sees every
            passage in two or three decisions. (tf − t0)/dt must be an integer.
        max_speed (km/h): largest agent speed; actions in [-1, 1]² are scaled by it and projected
            onto the disc of that radius.
        arena_size (km): side of the square [-a/2, a/2]² that bounds the agents; None means L.
        indicator: "hard" (eqs. 1–4, the real problem, default) or "smooth" (eqs. 27–30) for the
            reward. Both are always reported in the infos.
        quadrature_points: midpoint sub-intervals per control step used to integrate m(t), n(t);
            the default 10 (1 s at the default dt) resolves the beam.
        initial_positions: "uniform" (uniform in the arena from the env's generator), "origin",
            or an explicit (N, 2) sequence in km.
        target_model: "fixed" (the coefficients target_a/b/c, eq. 33) or "random" (fresh targets at
            every reset: each target is a quadratic Bézier curve over [t0, tf] whose three control
            points are i.i.d. uniform on [-ρL/2, ρL/2]², ρ = target_margin; a Bézier curve stays in
            the convex hull of its control points, so every target stays inside W).
        target_a, target_b, target_c: (M, 2) coefficients of eq. (33), for target_model "fixed".
        target_margin (ρ): shrink factor of the random model's control-point square, in (0, 1].
        target_bound (km): every target coordinate must stay in [-bound, bound] over [t0, tf]
            (sets the observation bounds); None means L.
        target_speed_bound (km/h): every target velocity component must stay in
            [-bound, bound]; None means 4 L / (tf − t0).
    """

    n_agents: int = 4
    n_targets: int = 4
    n_observers: int = 2
    observer_range: float = 3.0
    agent_range: float = 1.0
    observer_path_radius: float = 3.0
    workspace_size: float = 4.0
    observer_aperture: float = math.pi / 6
    t0: float = 0.0
    tf: float = 1.0
    power_coeff: float = 1.0
    w_energy: float = 1.0
    w_missed: float = 100.0
    w_detect: float = 100.0
    observer_path_rate: float = 2 * math.pi
    boresight_rate: float = 24 * math.pi
    alpha: float = 1.0
    dt: float = 1.0 / 360.0
    max_speed: float = 10.0
    arena_size: float | None = None
    indicator: str = "hard"
    quadrature_points: int = 10
    initial_positions: Any = "uniform"
    target_model: str = "fixed"
    target_a: Any = TABLE_II_A
    target_b: Any = TABLE_II_B
    target_c: Any = TABLE_II_C
    target_margin: float = 0.9
    target_bound: float | None = None
    target_speed_bound: float | None = None
    name: str = field(default="custom", compare=False)

    def __post_init__(self) -> None:
        def bad(param: str, rng: str) -> ValueError:
            return ValueError(f"{param}={getattr(self, param)!r} is invalid; accepted: {rng}")

        for k in ("n_agents", "n_targets", "n_observers", "quadrature_points"):
            v = getattr(self, k)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or not 1 <= v <= 4096:
                raise bad(k, "an integer in [1, 4096]")
        positive = (
            "observer_range agent_range workspace_size power_coeff w_energy dt max_speed alpha"
        ).split()
        for k in positive:
            v = getattr(self, k)
            if not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
                raise bad(k, "a finite number > 0")
        for k in ("observer_path_radius", "w_missed", "w_detect"):
            v = getattr(self, k)
            if not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
                raise bad(k, "a finite number >= 0")
        for k in ("t0", "tf", "observer_path_rate", "boresight_rate"):
            v = getattr(self, k)
            if not isinstance(v, (int, float)) or not math.isfinite(v):
                raise bad(k, "a finite number")
        if not 0 < self.observer_aperture < math.pi:
            raise bad("observer_aperture", "(0, π) rad")
        if not self.tf > self.t0:
            raise bad("tf", f"a number > t0={self.t0}")
        steps = (self.tf - self.t0) / self.dt
        if abs(steps - round(steps)) > 1e-6 * max(1.0, steps) or round(steps) < 1:
            raise bad("dt", f"(0, tf − t0] dividing tf − t0 = {self.tf - self.t0} h exactly")
        if self.indicator not in _INDICATORS:
            raise bad("indicator", f"one of {_INDICATORS}")
        if self.target_model not in _TARGET_MODELS:
            raise bad("target_model", f"one of {_TARGET_MODELS}")
        if not 0 < self.target_margin <= 1:
            raise bad("target_margin", "(0, 1]")
        set_ = lambda k, v: object.__setattr__(self, k, v)  # noqa: E731  (frozen: resolve once)
        if self.arena_size is None:
            set_("arena_size", float(self.workspace_size))
        elif not isinstance(self.arena_size, (int, float)) or not 0 < self.arena_size < 1e6:
            raise bad("arena_size", "a number in (0, 1e6) km, or None for L")
        if self.target_bound is None:
            set_("target_bound", float(self.workspace_size))
        elif not isinstance(self.target_bound, (int, float)) or not self.target_bound > 0:
            raise bad("target_bound", "a number > 0 km, or None for L")
        if self.target_speed_bound is None:
            set_("target_speed_bound", 4.0 * self.workspace_size / (self.tf - self.t0))
        elif not isinstance(self.target_speed_bound, (int, float)) or not self.target_speed_bound > 0:
            raise bad("target_speed_bound", "a number > 0 km/h, or None for 4 L / (tf − t0)")
        if isinstance(self.initial_positions, str):
            if self.initial_positions not in _INIT_MODES:
                raise bad("initial_positions", f"one of {_INIT_MODES} or an (N, 2) array in km")
        else:
            pos = _pairs(self.initial_positions, "initial_positions", self.n_agents)
            set_("initial_positions", pos)
            self.check_in_arena(np.asarray(pos), "initial_positions")
        if self.target_model == "fixed":
            coeffs = [_pairs(getattr(self, k), k, self.n_targets) for k in self._coeff_keys()]
            for k, v in zip(self._coeff_keys(), coeffs):
                set_(k, v)
            self.check_targets(*(np.asarray(c) for c in coeffs), name="target_a/b/c")
        else:
            for k in self._coeff_keys():
                set_(k, None)
            # Bézier control points in [-ρL/2, ρL/2]² bound position by ρL/2 and speed by 2ρL/T.
            span = self.target_margin * self.workspace_size
            if span / 2 > self.target_bound or 2 * span / (self.tf - self.t0) > self.target_speed_bound:
                raise bad("target_margin", "a value whose random targets fit target_bound and target_speed_bound")

    @staticmethod
    def _coeff_keys() -> tuple[str, str, str]:
        return ("target_a", "target_b", "target_c")

    @functools.cached_property
    def n_steps(self) -> int:
        """Number of control steps T = (tf − t0) / dt."""
        return int(round((self.tf - self.t0) / self.dt))

    @functools.cached_property
    def quadrature_offsets(self) -> np.ndarray:
        """(Q,) midpoints of a step's quadrature sub-intervals, in h after the step's start."""
        q = self.quadrature_points
        offsets = (np.arange(q) + 0.5) * (self.dt / q)
        offsets.flags.writeable = False
        return offsets

    @functools.cached_property
    def horizon(self) -> float:
        """Game duration tf − t0 in h."""
        return self.tf - self.t0

    @functools.cached_property
    def arena_half(self) -> float:
        """Half side of the agents' arena in km."""
        return 0.5 * float(self.arena_size)

    def check_in_arena(self, pos: np.ndarray, name: str) -> None:
        """Raise ValueError unless every coordinate of ``pos`` lies in the arena."""
        h = self.arena_half
        if pos.shape != (self.n_agents, 2) or not np.all(np.isfinite(pos)):
            raise ValueError(f"{name} must be a finite ({self.n_agents}, 2) array, got shape {pos.shape}")
        if np.any(np.abs(pos) > h + 1e-9):
            raise ValueError(f"{name} must lie in the arena [-{h}, {h}]² km, got {pos.tolist()}")

    def check_targets(self, a: np.ndarray, b: np.ndarray, c: np.ndarray, name: str) -> None:
        """Raise ValueError unless targets (33) stay within the declared position/speed bounds."""
        from pe_env.core import target_extent

        for arr, key in ((a, "a"), (b, "b"), (c, "c")):
            if arr.shape != (self.n_targets, 2) or not np.all(np.isfinite(arr)):
                raise ValueError(f"{name}: target_{key} must be a finite ({self.n_targets}, 2) array")
        pos_max, vel_max = target_extent(a, b, c, self.t0, self.tf)
        if pos_max > self.target_bound + 1e-9:
            raise ValueError(
                f"{name}: targets reach |coordinate| = {pos_max:.4g} km; accepted range is "
                f"[-{self.target_bound}, {self.target_bound}] km (raise target_bound)"
            )
        if vel_max > self.target_speed_bound + 1e-9:
            raise ValueError(
                f"{name}: targets reach |velocity component| = {vel_max:.4g} km/h; accepted range "
                f"is [-{self.target_speed_bound}, {self.target_speed_bound}] km/h (raise target_speed_bound)"
            )

    def to_dict(self) -> dict[str, Any]:
        """The resolved configuration as JSON-ready builtins."""
        return json.loads(json.dumps(dataclasses.asdict(self)))

    def to_json(self) -> str:
        """The resolved configuration as a JSON string."""
        return json.dumps(self.to_dict(), sort_keys=True)


def _check_keys(overrides: dict[str, Any]) -> None:
    known = {f.name for f in dataclasses.fields(PEConfig)}
    unknown = sorted(set(overrides) - known)
    if unknown:
        raise TypeError(f"unknown config key(s) {unknown}; known keys: {sorted(known)}")


SCENARIOS: dict[str, dict[str, Any]] = {
    # Table I and Table II targets.
    "paper": {},
    # Table I with fresh random quadratic targets at every reset.
    "random": {"target_model": "random"},
    # Two agents, two targets, one observer, a quarter hour at 30 s steps: for tests and quick looks.
    "small": {
        "n_agents": 2, "n_targets": 2, "n_observers": 1, "tf": 0.25, "dt": 1.0 / 120.0,
        "target_model": "random",
    },
    # Four times the area: 16 agents, 16 targets, 4 observers, L = 8 km, S = R = 6 km.
    "large": {
        "n_agents": 16, "n_targets": 16, "n_observers": 4, "workspace_size": 8.0,
        "observer_path_radius": 6.0, "observer_range": 6.0, "target_model": "random",
    },
}


def make_config(scenario: str = "paper", **overrides: Any) -> PEConfig:
    """Build the validated config of a named scenario with optional overrides.

    Args:
        scenario: one of ``SCENARIOS`` ("paper", "random", "small", "large").
        **overrides: any ``PEConfig`` field; unknown keys raise TypeError.

    Returns:
        The frozen, resolved ``PEConfig``.
    """
    if scenario not in SCENARIOS:
        raise ValueError(f"scenario={scenario!r} is invalid; accepted: {sorted(SCENARIOS)}")
    _check_keys(overrides)
    params = {**SCENARIOS[scenario], **overrides}
    params.setdefault("name", scenario)
    return PEConfig(**params)
