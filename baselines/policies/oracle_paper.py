"""``oracle-paper``: the paper's method as written, an initial value problem solved by shooting.

The extremals obey the Euler–Lagrange equation (17),
ẍ_i = [w_m ∇_i m + w_n ∇_i n] / (2 κ w_E (tf − t0)), with the smooth counts' gradients (31)–(32)
at cfg.alpha (``core.count_gradients``). Free start (the paper's problem): the IVP (20)–(21) starts
from rest, x_i(t0) = x_i*, ẋ_i(t0) = 0, and the unknowns are the initial positions x*. Fixed start
(the benchmark): x(t0) is given by the env, so the unknowns become the initial velocities ẋ(t0);
the natural boundary condition ẋ(t0) = 0 of (19) no longer applies (only ẋ(tf) = 0 would, and the
shooting method, like the paper's, does not enforce it).

The IVP is integrated with classical RK4 (``substeps`` per control step). The executed plan is the
IVP trajectory sampled at the env's step times and tracked through the env's own motion law
(``core.apply_action``): the action of step k is (x_ivp(t_{k+1}) − x_k) / (dt · max_speed), which the
env projects onto the speed disc and whose end point it clips to the arena. Where the IVP moves faster
than max_speed or leaves the arena, the executed motion departs from it (and catches up when it can);
``solve_info()`` reports the IVP's top speed and the largest departure. Each candidate is scored by
its executed J with the env's functions; x* (or ẋ(t0)) is optimised by L-BFGS-B from several starts
with forward-difference gradients (all 2N + 1 shots integrated as one batch). The objective is the
paper's smooth J at cfg.alpha by default. SPEC.md point 3: the IVP from rest is unstable, so this
is a reproduction, not a competitor.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np
from scipy.optimize import minimize
from tqdm import tqdm

from baselines.policies.oracle import PlannedPolicy
from pe_env import core
from pe_env.config import PEConfig
from pe_env.privileged import PrivilegedInfo

__all__ = ["OraclePaperPolicy", "el_acceleration", "integrate_el", "track"]


def el_acceleration(cfg: PEConfig, x: np.ndarray, t: float, a: np.ndarray, b: np.ndarray, c: np.ndarray,
                    alpha: float | None = None) -> np.ndarray:
    """Right-hand side of the Euler–Lagrange equation (17), with gradients (31)–(32).

    Args:
        cfg: the game.
        x: (..., N, 2) positions, km.
        t: time, h.
        a, b, c: (M, 2) target coefficients.
        alpha: sigmoid steepness; defaults to cfg.alpha.

    Returns:
        (..., N, 2) accelerations, km/h².
    """
    grad_m, grad_n = core.count_gradients(cfg, x, t, a, b, c, alpha)
    return (cfg.w_missed * grad_m + cfg.w_detect * grad_n) / (2 * cfg.power_coeff * cfg.w_energy * cfg.horizon)


def integrate_el(cfg: PEConfig, x0: np.ndarray, v0: np.ndarray, a: np.ndarray, b: np.ndarray, c: np.ndarray,
                 substeps: int = 2) -> tuple[np.ndarray, np.ndarray]:
    """Integrate (17) from x(t0) = x0, ẋ(t0) = v0 with RK4, ``substeps`` steps per control step.

    Args:
        cfg: the game.
        x0, v0: (..., N, 2) initial positions (km) and velocities (km/h).
        a, b, c: (M, 2) target coefficients.
        substeps: RK4 steps per control step dt, >= 1.

    Returns:
        (positions (..., T+1, N, 2) km, velocities (..., T+1, N, 2) km/h) at the step boundaries.
    """
    if isinstance(substeps, bool) or not isinstance(substeps, (int, np.integer)) or substeps < 1:
        raise ValueError(f"substeps={substeps!r} is invalid; accepted: an integer >= 1")
    h = cfg.dt / substeps
    x, v = np.array(x0, dtype=float), np.array(v0, dtype=float)
    xs, vs = [x], [v]
    for k in range(cfg.n_steps):
        for s in range(substeps):
            t = cfg.t0 + k * cfg.dt + s * h
            a1 = el_acceleration(cfg, x, t, a, b, c)
            a2 = el_acceleration(cfg, x + 0.5 * h * v, t + 0.5 * h, a, b, c)
            a3 = el_acceleration(cfg, x + 0.5 * h * v + 0.25 * h * h * a1, t + 0.5 * h, a, b, c)
            a4 = el_acceleration(cfg, x + h * v + 0.5 * h * h * a2, t + h, a, b, c)
            x, v = x + h * v + h * h / 6 * (a1 + a2 + a3), v + h / 6 * (a1 + 2 * a2 + 2 * a3 + a4)
        xs.append(x)
        vs.append(v)
    return np.stack(xs, axis=-3), np.stack(vs, axis=-3)


def track(cfg: PEConfig, path: np.ndarray) -> np.ndarray:
    """Follow ``path`` (..., T+1, N, 2) from path[..., 0] through the env's motion law; executed positions."""
    xs = [np.clip(path[..., 0, :, :], -cfg.arena_half, cfg.arena_half)]
    for k in range(cfg.n_steps):
        act = (path[..., k + 1, :, :] - xs[-1]) / (cfg.dt * cfg.max_speed)
        xs.append(core.apply_action(cfg, xs[-1], act)[0])
    return np.stack(xs, axis=-3)


class OraclePaperPolicy(PlannedPolicy):
    """The paper's IVP/shooting method (module docstring), replayed through the env.

    Args:
        n_starts: optimiser starts (the first rides the targets' initial positions or starts at rest).
        max_iter: L-BFGS-B iterations per start.
        substeps: RK4 steps per control step.
        objective: "smooth" (the paper's J at cfg.alpha) or "hard" executed J to minimise.
        progress: show a tqdm bar over starts.
        seed: default seed of the random starts (``reset``'s seed wins when given).
    """

    name = "oracle-paper"

    def __init__(self, n_starts: int = 8, max_iter: int = 20, substeps: int = 2, objective: str = "smooth",
                 progress: bool = True, seed: int = 0) -> None:
        super().__init__()
        for key, val in (("n_starts", n_starts), ("max_iter", max_iter), ("substeps", substeps)):
            if isinstance(val, bool) or not isinstance(val, (int, np.integer)) or val < 1:
                raise ValueError(f"{key}={val!r} is invalid; accepted: an integer >= 1")
        if objective not in ("smooth", "hard"):
            raise ValueError(f"objective={objective!r} is invalid; accepted: 'smooth' or 'hard'")
        self.n_starts, self.max_iter, self.substeps = int(n_starts), int(max_iter), int(substeps)
        self.objective, self.progress, self.seed = objective, progress, seed
        self._free: tuple[tuple[bytes, ...], np.ndarray, dict[str, Any]] | None = None
        self.ivp: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None  # (x(t0), ẋ(t0), IVP path) of the plan

    def initial_positions(self, info: PrivilegedInfo) -> np.ndarray:
        xs, meta = self.solve(info, fixed_start=None)
        self._free = (_key(info), xs, meta)
        return xs[0].copy()

    def reset(self, info: PrivilegedInfo, seed: int | None = None) -> None:
        self._cfg = info.config
        if self._free is not None and self._free[0] == _key(info) and np.allclose(self._free[1][0],
                                                                                   info.initial_positions):
            self._xs, self._info = self._free[1], self._free[2]
        else:
            self._xs, self._info = self.solve(info, fixed_start=info.initial_positions,
                                              seed=self.seed if seed is None else seed)
        self._free = None

    def solve(self, info: PrivilegedInfo, fixed_start: np.ndarray | None,
              seed: int | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        """Plan an episode: (executed positions (T+1, N, 2), diagnostics).

        Args:
            info: the episode's privileged information.
            fixed_start: (N, 2) given start (unknowns ẋ(t0)), or None for the free start (unknowns x*).
            seed: seed of the random starts; defaults to the constructor's.
        """
        t_start = time.perf_counter()
        cfg = info.config
        a, b, c = info.target_a, info.target_b, info.target_c
        N, h = cfg.n_agents, cfg.arena_half
        rng = np.random.default_rng(self.seed if seed is None else seed)
        xi0 = core.target_positions(a, b, c, np.asarray(cfg.t0))
        if fixed_start is None:
            lo, hi, eps = -h, h, 1e-4  # x* in km, inside the arena
            first = np.clip(xi0[np.arange(N) % cfg.n_targets], -h, h).ravel()

            def shots(u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
                return u.reshape(-1, N, 2), np.zeros((u.shape[0], N, 2))  # from rest, eqs. (20)–(21)
        else:
            x_fix = np.asarray(fixed_start, dtype=float)
            lo, hi, eps = -cfg.max_speed, cfg.max_speed, 1e-3  # ẋ(t0) in km/h
            first = np.zeros(2 * N)

            def shots(u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
                return np.broadcast_to(x_fix, (u.shape[0], N, 2)), u.reshape(-1, N, 2)

        col = 1 if self.objective == "smooth" else 0

        def run(u: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
            x0, v0 = shots(u)
            path, _ = integrate_el(cfg, x0, v0, a, b, c, self.substeps)
            xs = track(cfg, path)
            cost = core.step_costs(cfg, core.trajectory_parts(cfg, xs, a, b, c))
            return np.stack([cst.sum(-1) for cst in cost], axis=-1), xs, path

        def fun(u: np.ndarray) -> tuple[float, np.ndarray]:
            U = np.vstack([u, u + eps * np.eye(u.size)])
            j = run(U)[0][:, col]
            return float(j[0]), (j[1:] - j[0]) / eps

        starts = [first] + [rng.uniform(lo, hi, size=2 * N) for _ in range(self.n_starts - 1)]
        best_u, best_j, n_eval = first, np.inf, 0
        for u0 in tqdm(starts, desc="oracle-paper starts", disable=not self.progress, leave=False):
            res = minimize(fun, u0, jac=True, method="L-BFGS-B", bounds=[(lo, hi)] * u0.size,
                           options={"maxiter": self.max_iter})
            n_eval += int(res.nfev)
            if res.fun < best_j:
                best_u, best_j = res.x, float(res.fun)
        if not np.isfinite(best_j):
            raise RuntimeError("oracle-paper: every start gave a non-finite J (the IVP diverged)")
        scores, xs, path = run(best_u[None])
        x0, v0 = shots(best_u[None])
        self.ivp = (x0[0].copy(), v0[0].copy(), path[0])
        ivp_speed = np.linalg.norm(np.diff(path[0], axis=0) / cfg.dt, axis=-1).max()
        meta = {
            "J_hard_planned": float(scores[0, 0]), "J_smooth_planned": float(scores[0, 1]),
            "ivp_max_speed": float(ivp_speed), "tracking_error_max": float(np.abs(xs[0] - path[0]).max()),
            "shots": n_eval * (2 * N + 1), "solver_status": "ok", "oracle_time": time.perf_counter() - t_start,
        }
        return xs[0], meta


def _key(info: PrivilegedInfo) -> tuple[bytes, ...]:
    return tuple(np.asarray(v, dtype=float).tobytes() for v in (info.target_a, info.target_b, info.target_c))
