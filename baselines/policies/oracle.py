"""The default oracle: direct transcription of the variational problem, solved with CasADi + IPOPT.

The decision variables are the agents' positions at the env's step boundaries, xs (T+1, N, 2); the
velocity over step k is (xs[k+1] − xs[k]) / dt, exactly what the env executes. The cost is the env's
own step cost, built from the ``pe_env.core`` functions evaluated on CasADi symbols: the exact energy
of a constant-velocity step (7)–(9) plus the midpoint quadrature of the smooth counts (29), (30) at the
env's ``quadrature_times``, weighted as in (10)–(12). Targets, observers and boresights at the
quadrature times are numbers (``core.exogenous``). Constraints: ||v||² <= max_speed² on every step and
every agent, positions inside the arena.

Stationarity of this NLP is the discrete Euler–Lagrange equation: with J_d = Σ_k L_d(x_k, x_{k+1}),
∂J_d/∂x_k = D2 L_d(x_{k−1}, x_k) + D1 L_d(x_k, x_{k+1}) = 0 at interior nodes (the discretisation
of (13)–(17)) and D1 L_d(x_0, x_1) = 0, D2 L_d(x_{T−1}, x_T) = 0 at the ends (the natural boundary
conditions (15)–(16), (19); the first drops out when x_0 is fixed). Active speed or arena constraints
add their multipliers (KKT). ``solve_info()["el_residual"]`` is the infinity norm of the gradient of
the NLP's Lagrangian over the free variables at the returned solution (NaN when the kept plan is a
start that no IPOPT stage improved).

Continuation on α drives the smooth surrogate towards the hard indicators (1)–(4); each stage is
warm-started from the previous one. Each factor has its own steepness (``DEFAULT_ALPHAS``): the beam's
angular edge sharpens before the range factor, which is kept wide until the end. Several starts are solved
(targets assigned by the Hungarian method and pursued, random assignments, the greedy heuristic,
optionally the paper's IVP solution); every stage's solution of every start, and each start itself, is
executed with ``core.apply_action`` and scored with ``core.trajectory_parts`` + ``core.step_costs``;
the plan kept is the one with the lowest executed hard J. If IPOPT fails on a stage (or raises), that
stage is skipped, the best feasible candidate so far is kept and ``solve_info()["solver_status"]``
says so; a plan is never returned without its executed score.

``FastOraclePolicy`` ("oracle", the best solver; the pe-bench-v2 reference) solves the same NLP with
``FAST_SETTINGS``: the speed constraints' curvature with clipped multipliers, MUMPS ordered by METIS,
derivatives compiled at -O3, one more continuation stage (about 8x faster per episode and a lower J,
docs/oracles.md), and ``LARGE_SETTINGS`` from 16 agents. ``OracleV1Policy`` ("oracle-v1") is the solver
frozen in the pe-bench-v1 references, with its settings pinned in ``V1_SETTINGS``. ``workers=K`` solves the
starts and the continued chains in K processes with the same plan.

``OraclePolicy.replan`` plans the rest of an episode from any state (step k, positions x_k) on the same
compiled NLP, the executed past pinned; ``MPCOraclePolicy`` ("oracle-mpc") re-plans every K steps from the
env's state (docs/imitation.md).
"""

from __future__ import annotations

import hashlib
import multiprocessing as mp
import os
import shutil
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np
import scipy.sparse as sp
from scipy.optimize import linear_sum_assignment
from tqdm import tqdm

from baselines.policies.base import Policy
from pe_env import core
from pe_env.config import PEConfig
from pe_env.observation import observation_slots, slot_slice
from pe_env.privileged import PrivilegedInfo, PublicInfo

__all__ = ["DEFAULT_ALPHAS", "FAST_SETTINGS", "LARGE_AGENTS", "LARGE_SETTINGS", "V1_SETTINGS", "FastOraclePolicy",
           "MPCOraclePolicy", "OraclePolicy", "OracleV1Policy", "PlannedPolicy", "Transcription", "execute_plan",
           "plan_actions", "score_plan"]

_CONVERGED = ("Solve_Succeeded", "Solved_To_Acceptable_Level")
# A stage stopped at its iteration or time limit still gives a usable (scored) iterate for the next stage.
_USABLE = _CONVERGED + ("Maximum_Iterations_Exceeded", "Maximum_CpuTime_Exceeded")
# Continuation (coverage, detection range, detection angle): the beam's edge sharpens first while the
# range factor stays wide, so the gradient still pulls agents out of range at the moments a beam passes;
# a sharp range factor has no gradient a few metres inside R. Measured against the uniform 1 → 100
# schedule in the README.
DEFAULT_ALPHAS = (1.0, (1.0, 1.0, 3.0), (1.0, 1.0, 10.0), (3.0, 1.0, 30.0), (10.0, 1.0, 100.0), (30.0, 3.0, 100.0),
                  (100.0, 3.0, 100.0))
# The settings of ``FastOraclePolicy``: the same NLP, solved about 8x faster (docs/oracles.md); pinned
# again, key by key, in pe-bench-v2's suite file, so editing them here cannot move its references.
# One stage beyond the default schedule, (300, 10, 300): the kept plan is the best of every stage, so it
# can only lower J (paper free start 24.53 -> 24.00, +2.5 s).
FAST_SETTINGS: dict[str, Any] = {"clip_multipliers": True, "opt_level": 3, "threads": 1,
                                 "alphas": (*DEFAULT_ALPHAS, (300.0, 10.0, 300.0)),
                                 "ipopt_options": {"mumps_pivot_order": 5}}  # 5: METIS, 4x faster than auto
# ``FastOraclePolicy(**LARGE_SETTINGS)`` for N >= 16 (measured on `large` in docs/results.md): the dense
# (4N)² per-step Hessian dominates, so it models the cost at 2 of the quadrature points (-O0: an -O3
# compile of its 0.28 M instructions at N = 16 takes minutes); the greedy start, four stages, capped.
LARGE_SETTINGS: dict[str, Any] = {"starts": ("greedy",), "hessian_points": 2, "opt_level": 0,
                                  "alphas": (1.0, (1.0, 1.0, 10.0), (10.0, 1.0, 100.0), (100.0, 3.0, 100.0)),
                                  "max_iter": 12, "stage_iter": 8}
LARGE_AGENTS = 16  # FastOraclePolicy's large="auto" adds LARGE_SETTINGS from this many agents
# ``OracleV1Policy``: the solver whose plans are frozen in the pe-bench-v1 references (OraclePolicy's defaults
# when they were made), pinned here so that v1 still verifies whatever OraclePolicy's defaults become.
V1_SETTINGS: dict[str, Any] = {"alphas": DEFAULT_ALPHAS, "starts": ("assign", "greedy"), "n_random": 1,
                               "n_continue": 2, "continue_tol": 0.05, "max_iter": 150, "stage_iter": 150,
                               "ipopt_options": {}, "compiled": True, "opt_level": 0, "clip_multipliers": False,
                               "hessian_points": None}
_MAX_AGENTS = 64  # the per-step Hessian is dense (4N)²: beyond this the NLP is impractical on a CPU
# gcc -O0 compiles about 15 k SX instructions a second; beyond this the compile outlasts the time it saves.
_COMPILE_MAX_INSTRUCTIONS = 400_000


# --- executing and scoring a plan with the env's own functions ---------------------------------


def plan_actions(cfg: PEConfig, xs: np.ndarray) -> np.ndarray:
    """Actions that make the env move through the planned positions.

    Args:
        cfg: the game.
        xs: (..., T+1, N, 2) planned positions at the step boundaries, km.

    Returns:
        (..., T, N, 2) actions (planned velocity / max_speed); the env projects them onto the unit disc.
    """
    return (xs[..., 1:, :, :] - xs[..., :-1, :, :]) / (cfg.dt * cfg.max_speed)


def execute_plan(cfg: PEConfig, xs: np.ndarray) -> np.ndarray:
    """The positions the env actually visits when fed ``plan_actions(cfg, xs)`` from xs[0].

    Uses ``core.apply_action`` (speed disc and arena clipping), so a plan that violates either limit
    is replaced by what would really happen.

    Args:
        cfg: the game.
        xs: (..., T+1, N, 2) planned positions, km.

    Returns:
        (..., T+1, N, 2) executed positions, km.
    """
    act = plan_actions(cfg, xs)
    out = [xs[..., 0, :, :]]
    for k in range(act.shape[-3]):
        out.append(core.apply_action(cfg, out[-1], np.clip(act[..., k, :, :], -1.0, 1.0))[0])
    return np.stack(out, axis=-3)


def score_plan(cfg: PEConfig, xs: np.ndarray, a: np.ndarray, b: np.ndarray, c: np.ndarray) -> tuple[float, float]:
    """(J hard, J smooth at cfg.alpha) of positions xs (T+1, N, 2), with the env's cost functions."""
    cost_hard, cost_smooth = core.step_costs(cfg, core.trajectory_parts(cfg, xs, a, b, c))
    return float(cost_hard.sum()), float(cost_smooth.sum())


def pursuit_plan(cfg: PEConfig, x0: np.ndarray, targets: np.ndarray, a: np.ndarray, b: np.ndarray,
                 c: np.ndarray) -> np.ndarray:
    """Agents start at x0 (N, 2) and each chases target ``targets[i]`` at full speed, then rides it.

    Rolled out with ``core.apply_action``, so the result (T+1, N, 2) is feasible.
    """
    tk = cfg.t0 + cfg.dt * np.arange(cfg.n_steps + 1)
    xi = core.target_positions(a, b, c, tk)[:, targets]  # (T+1, N, 2)
    xs = [np.asarray(x0, dtype=float)]
    for k in range(cfg.n_steps):
        xs.append(core.apply_action(cfg, xs[-1], (xi[k + 1] - xs[-1]) / (cfg.dt * cfg.max_speed))[0])
    return np.stack(xs)


def assign_targets(cfg: PEConfig, x0: np.ndarray, xi0: np.ndarray) -> np.ndarray:
    """Hungarian assignment of agents x0 (N, 2) to targets xi0 (M, 2) by distance; (N,) target indices.

    With N > M the targets are repeated, so every agent gets one.
    """
    reps = -(-cfg.n_agents // cfg.n_targets)
    cand = np.tile(np.arange(cfg.n_targets), reps)
    dist = np.linalg.norm(x0[:, None, :] - xi0[cand][None, :, :], axis=-1)
    rows, cols = linear_sum_assignment(dist)
    return cand[cols[np.argsort(rows)]]


class PlannedPolicy(Policy):
    """A policy that replays a plan xs (T+1, N, 2): action = planned velocity / max_speed of the current step."""

    track = "planner"
    uses_privileged_info = True  # plans from the targets' laws and the observers' schedule

    def __init__(self) -> None:
        self._xs: np.ndarray | None = None
        self._cfg: PEConfig | None = None
        self._info: dict[str, Any] = {}

    def act(self, obs: np.ndarray, t: float) -> np.ndarray:
        if self._xs is None or self._cfg is None:
            raise RuntimeError(f"{self.name}: act() called before reset()")
        k = int(round((t - self._cfg.t0) / self._cfg.dt))
        if not 0 <= k < self._cfg.n_steps:
            raise ValueError(f"t={t} h is outside the planned horizon [{self._cfg.t0}, {self._cfg.tf}) h")
        act = plan_actions(self._cfg, self._xs[k:k + 2])[0]
        return np.clip(act, -1.0, 1.0).astype(np.float32)

    def solve_info(self) -> dict[str, Any]:
        return dict(self._info)

    @property
    def plan(self) -> np.ndarray | None:
        """The last plan (T+1, N, 2) in km, or None before the first reset."""
        return None if self._xs is None else self._xs.copy()


# --- the NLP -----------------------------------------------------------------------------------


def _symbols(name: str, shape: tuple[int, ...]) -> tuple[ca.SX, np.ndarray]:
    """A CasADi SX column and the same symbols as a numpy object array of ``shape``."""
    col = ca.SX.sym(name, int(np.prod(shape)))
    return col, np.array([col[i] for i in range(col.numel())], dtype=object).reshape(shape)


def _cache_dir() -> Path:
    """Where compiled step functions are kept: $PE_ENV_CACHE or ~/.cache/pe_env, subfolder oracle."""
    return Path(os.environ.get("PE_ENV_CACHE", Path.home() / ".cache" / "pe_env")) / "oracle"


def compile_functions(funcs: list[ca.Function], compiler: str = "gcc", opt_level: int = 0,
                      label: str = "") -> list[ca.Function] | None:
    """The same Functions as C code compiled to a shared library (cached on disk by a hash of the code).

    CasADi's SX virtual machine spends most of an IPOPT iteration evaluating the per-step Hessian;
    compiled code evaluates it several times faster. The library is keyed by the generated source, so
    a changed config or cost builds a new one; it is written under a temporary name and renamed,
    so concurrent processes never load a half-written file.

    Args:
        funcs: CasADi Functions (any names, unique).
        compiler: the C compiler's command.
        opt_level: the compiler's optimisation level, 0..3 (``-O0``..``-O3``; part of the cache key).
            Higher levels take several times longer to compile (once) and evaluate about twice as fast;
            without fast-math they compute the same numbers bitwise.
        label: the game the Functions are of, named in the one line on stderr that a compile (not a cached
            library) prints first.

    Returns:
        The compiled Functions in the same order (``ca.external``), or None when no compiler is found
        or compiling fails (the caller keeps the SX virtual machine).
    """
    if shutil.which(compiler) is None:
        return None
    with tempfile.TemporaryDirectory() as tmp:
        cg = ca.CodeGenerator("oracle_step.c", {"with_header": False})
        for f in funcs:
            cg.add(f)
        cg.generate(tmp + os.sep)
        src = Path(tmp, "oracle_step.c").read_bytes()
        cache = _cache_dir()
        flag = f"-O{opt_level}"
        # -O0 libraries keep the key of the source alone (the caches built before levels existed).
        key = src if opt_level == 0 else src + flag.encode()
        lib = cache / f"oracle_{hashlib.sha256(key).hexdigest()[:24]}.so"
        if not lib.exists():
            tqdm.write(f"compiling the oracle's derivatives{f' for {label}' if label else ''} with {compiler} {flag} "
                       f"(about 25 s at -O3, once per config; cached in {cache})", file=sys.stderr)
            cache.mkdir(parents=True, exist_ok=True)
            part = cache / f"{lib.name}.{os.getpid()}.part"
            try:
                subprocess.run([compiler, flag, "-fPIC", "-shared", str(Path(tmp, "oracle_step.c")), "-o", str(part)],
                               check=True, capture_output=True, timeout=600)
            except (subprocess.SubprocessError, OSError):
                part.unlink(missing_ok=True)
                return None
            os.replace(part, lib)
    return [ca.external(f.name(), str(lib)) for f in funcs]


class Transcription:
    """The direct-transcription NLP of one game config (the world enters as a parameter).

    Variables: vec of X (2N, T+1), X[:, k] = xs[k].ravel(), i.e. x = xs.ravel(). Parameters:
    p = [α_cover, α_range, α_angle, vec(W)]: the sigmoid steepness of each factor of (29)–(30), and
    W (nw, T) the world at each step's quadrature times (targets, observers,
    boresights). The Hessian of the Lagrangian is exact and assembled from the mapped (4N)² per-step
    Hessians plus the speed constraints' constant ones; the gradient likewise from the per-step ones.
    With ``compiled`` (and a C compiler on the PATH) the per-step cost, gradient and Hessian are
    compiled C (``compile_functions`` at ``opt_level``, cached on disk) instead of CasADi's SX virtual
    machine, for steps of at most ``_COMPILE_MAX_INSTRUCTIONS``; ``self.compiled`` says which one runs.

    With ``clip_multipliers`` the speed constraints enter the Hessian with their multipliers clipped at
    zero, max(λ, 0) ∇²g. They are upper bounds, so λ >= 0 at every KKT point and the Hessian there is
    the exact one; between KKT points IPOPT's estimates of λ can be negative, and −|λ| 2/dt² (about
    −2.6e5 |λ| at 10 s steps) makes the Hessian indefinite: IPOPT then regularises it by 1e3 to 1e20
    and creeps (150 iterations where 11 converge, measured in docs/oracles.md).

    With ``hessian_points`` (fewer than the env's quadrature points) the Hessian is that of the cost
    integrated at that many of the points: a model of the curvature, several times cheaper at large N,
    while the objective, the gradient and hence every KKT point stay the env's.
    """

    def __init__(self, cfg: PEConfig, ipopt_options: dict[str, Any] | None = None, threads: int = 1,
                 max_iter: int = 150, stage_iter: int = 150, compiled: bool = True, opt_level: int = 0,
                 clip_multipliers: bool = False, hessian_points: int | None = None) -> None:
        N, M, P, Q, T = cfg.n_agents, cfg.n_targets, cfg.n_observers, cfg.quadrature_points, cfg.n_steps
        if N > _MAX_AGENTS:
            raise ValueError(f"n_agents={N} is too large for the oracle; accepted: 1..{_MAX_AGENTS}")
        self.cfg = cfg
        # One step, built from the env's functions on symbols.
        z_col, z = _symbols("z", (2, N, 2))
        w_col, _ = _symbols("w", (Q * (M + 2 * P) * 2,))
        # Steepness per factor: coverage (29), detection range and detection angle (30).
        al = ca.SX.sym("alpha", 3)
        # (1,) object arrays broadcast where a bare SX would not.
        a_cover, a_range, a_angle = (np.array([al[i]], dtype=object) for i in range(3))
        xi_q = np.array([w_col[i] for i in range(Q * M * 2)], dtype=object).reshape(Q, M, 2)
        s_q = np.array([w_col[Q * M * 2 + i] for i in range(Q * P * 2)], dtype=object).reshape(Q, P, 2)
        b_q = np.array([w_col[Q * (M + P) * 2 + i] for i in range(Q * P * 2)], dtype=object).reshape(Q, P, 2)
        x_k, v = z[0], (z[1] - z[0]) / cfg.dt
        tau = core.quadrature_times(cfg, 0.0)  # offsets of the quadrature points inside a step, h
        energy = cfg.power_coeff * cfg.dt * (v * v).sum()  # eqs. (7)–(9), exact for a constant velocity

        def step_cost(q: np.ndarray) -> ca.SX:
            """The step's cost (10)–(12) with the counts integrated at the quadrature points q only."""
            x_q = x_k[None] + v[None] * tau[q, None, None]
            zc = core.coverage_margins(x_q, xi_q[q], cfg.agent_range)
            g1, g2 = core.sector_margins(x_q, s_q[q], b_q[q], cfg.observer_range, cfg.observer_aperture)
            w_q = cfg.dt / len(q)
            missed = w_q * core.missed_smooth(zc, a_cover).sum()  # ∫ m dt, eq. (29), midpoint rule
            detect = w_q * core.detections_smooth(g1, g2, a_range, a_angle).sum()  # ∫ n dt, eq. (30)
            return core.running_cost(cfg, energy, missed, detect)  # eqs. (10)–(12)

        cost = step_cost(np.arange(Q))
        if hessian_points is not None and hessian_points < Q:
            # The midpoints of hessian_points equal sub-intervals, rounded down to the env's points. Only
            # the full cost's gradient is needed (ca.hessian's is this same ca.gradient), not its Hessian.
            q = ((np.arange(hessian_points) + 0.5) * Q // hessian_points).astype(int)
            grad_step, hess_step = ca.gradient(cost, z_col), ca.hessian(step_cost(q), z_col)[0]
        else:
            hess_step, grad_step = ca.hessian(cost, z_col)
        # The objective stays SX (CasADi differentiates it once, for the final multipliers); the
        # functions IPOPT calls every iteration may be compiled, which have no derivatives.
        step = ca.Function("oracle_step", [z_col, w_col, al], [cost])
        step_fg = ca.Function("oracle_step_fg", [z_col, w_col, al], [cost, grad_step])
        step_h = ca.Function("oracle_step_h", [z_col, w_col, al], [ca.densify(hess_step)])
        self.compiled = False
        if compiled and step_h.n_instructions() <= _COMPILE_MAX_INSTRUCTIONS:
            funcs = compile_functions([step_fg, step_h], opt_level=opt_level, label=cfg.name)
            if funcs is not None:
                (step_fg, step_h), self.compiled = funcs, True

        mode = ("thread", threads) if threads > 1 else ("serial",)
        n, nw, ng = 2 * N * (T + 1), w_col.numel(), N * T
        xv, pv = ca.MX.sym("x", n), ca.MX.sym("p", 3 + nw * T)
        X = ca.reshape(xv, 2 * N, T + 1)
        Zk = ca.vertcat(X[:, :-1], X[:, 1:])
        Wk = ca.reshape(pv[3:], nw, T)
        f = ca.sum2(step.map(T, *mode)(Zk, Wk, pv[:3]))
        cost_k, grad_k = step_fg.map(T, *mode)(Zk, Wk, pv[:3])
        zero = ca.MX.zeros(2 * N, 1)  # step k's gradient lands on X[:, k] (first half) and X[:, k + 1]
        grad_f = ca.vec(ca.horzcat(grad_k[:2 * N, :], zero) + ca.horzcat(zero, grad_k[2 * N:, :]))
        V2 = ((X[:, 1:] - X[:, :-1]) / cfg.dt) ** 2
        g = ca.vec(V2[0::2, :] + V2[1::2, :])  # index k N + i: agent i's squared speed on step k
        self.n, self.ng, self.nw = n, ng, nw
        self._grad_f = ca.Function("nlp_grad_f", [xv, pv], [ca.sum2(cost_k), grad_f])
        self._jac_g = ca.Function("jac_g", [xv, pv], [ca.jacobian(g, xv)])

        # Exact Hessian of the Lagrangian, upper triangle, assembled by one constant sparse map.
        B = 4 * N
        a_idx, b_idx = np.triu_indices(B)
        k_idx = np.repeat(np.arange(T), a_idx.size)
        rows, cols = 2 * N * k_idx + np.tile(a_idx, T), 2 * N * k_idx + np.tile(b_idx, T)
        src = (k_idx * B + np.tile(b_idx, T)) * B + np.tile(a_idx, T)  # vec index in the (B, B T) map output
        kk, ii, cc = np.meshgrid(np.arange(T), np.arange(N), np.arange(2), indexing="ij")
        kk, ii, cc = kk.ravel(), ii.ravel(), cc.ravel()
        r0 = 2 * N * kk + 2 * ii + cc  # coordinate at step start; r0 + 2N at step end
        lam = kk * N + ii
        coef = 2.0 / cfg.dt**2
        c_rows = np.concatenate([r0, r0 + 2 * N, r0])
        c_cols = np.concatenate([r0, r0 + 2 * N, r0 + 2 * N])
        c_val = np.concatenate([np.full(r0.size, coef), np.full(r0.size, coef), np.full(r0.size, -coef)])
        c_src = np.concatenate([lam, lam, lam])
        key = np.concatenate([cols, c_cols]) * n + np.concatenate([rows, c_rows])
        uniq, inv = np.unique(key, return_inverse=True)  # sorted by (col, row): CasADi's CSC order
        u_rows, u_cols = (uniq % n).astype(int), (uniq // n).astype(int)
        S_f = sp.csc_matrix((np.ones(src.size), (inv[:src.size], src)), shape=(uniq.size, B * B * T))
        S_g = sp.csc_matrix((c_val, (inv[src.size:], c_src)), shape=(uniq.size, ng))
        lam_f, lam_g = ca.MX.sym("lam_f"), ca.MX.sym("lam_g", ng)
        Hblocks = step_h.map(T, *mode)(Zk, Wk, pv[:3])
        lam_h = ca.fmax(lam_g, 0) if clip_multipliers else lam_g
        nz = lam_f * ca.mtimes(ca.DM(S_f), ca.vec(Hblocks)) + ca.mtimes(ca.DM(S_g), lam_h)
        hess_sp = ca.Sparsity.triplet(n, n, u_rows.tolist(), u_cols.tolist())
        hess_lag = ca.Function("nlp_hess_l", [xv, pv, lam_f, lam_g], [ca.MX(hess_sp, nz)])

        base = {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes", "ipopt.bound_relax_factor": 0.0,
                "ipopt.tol": 1e-6, "ipopt.acceptable_tol": 1e-4, "hess_lag": hess_lag, "grad_f": self._grad_f,
                "error_on_fail": False}
        user = {f"ipopt.{k}": v for k, v in (ipopt_options or {}).items()}
        nlp = {"x": xv, "p": pv, "f": f, "g": g}
        self.cold = ca.nlpsol("oracle_cold", "ipopt", nlp, {"ipopt.max_iter": max_iter, **base, **user})
        warm = {"ipopt.warm_start_init_point": "yes", "ipopt.mu_init": 1e-4, "ipopt.warm_start_bound_push": 1e-9,
                "ipopt.warm_start_mult_bound_push": 1e-9, "ipopt.warm_start_slack_bound_push": 1e-9}
        self.warm = ca.nlpsol("oracle_warm", "ipopt", nlp, {"ipopt.max_iter": stage_iter, **base, **warm, **user})

    def world(self, a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
        """vec(W): targets, observers, boresights at every step's quadrature times (``core.exogenous``)."""
        cfg, T = self.cfg, self.cfg.n_steps
        tq = core.quadrature_times(cfg, cfg.t0 + cfg.dt * np.arange(T))
        xi_q, s_q, b_q = core.exogenous(cfg, tq, a, b, c)
        return np.concatenate([xi_q.reshape(T, -1), s_q.reshape(T, -1), b_q.reshape(T, -1)], axis=1).ravel()

    def el_residual(self, x: np.ndarray, p: np.ndarray, lam_g: np.ndarray, free: np.ndarray) -> float:
        """Infinity norm over the free variables of ∇f + J_gᵀ λ_g + λ_x, the discrete EL residual.

        λ_x is recovered from the bound activity: at a variable on an arena bound its multiplier
        takes whatever sign the bound allows, elsewhere it is zero.
        Returns:
            The residual in units of J per km.
        """
        grad = np.asarray(self._grad_f(x, p)[1]).ravel() + np.asarray(self._jac_g(x, p).T @ lam_g).ravel()
        h = self.cfg.arena_half
        # Within 1 mm of a wall counts as on it: IPOPT's interior iterates stop about μ/λ_x inside
        # (1e-7 km measured), where a 1e-7 tolerance turned the wall's multiplier into a residual of 0.8.
        at_lo, at_hi = x <= -h + 1e-6, x >= h - 1e-6
        # A bound multiplier can absorb a push outwards only: grad > 0 at the lower, < 0 at the upper bound.
        grad = np.where(at_lo & (grad > 0), 0.0, grad)
        grad = np.where(at_hi & (grad < 0), 0.0, grad)
        return float(np.abs(grad[free]).max()) if free.any() else 0.0


# --- the policy --------------------------------------------------------------------------------


@dataclass
class _Problem:
    """One episode's NLP data shared by every stage: the schedule, the world, bounds (picklable)."""

    alphas: np.ndarray
    world: np.ndarray
    lbx: np.ndarray
    ubx: np.ndarray
    ubg: float

    def p(self, k: int) -> np.ndarray:
        """The NLP parameter vector of stage k."""
        return np.concatenate([self.alphas[k], self.world])


@dataclass
class _StageOut:
    """What one IPOPT stage returned (``error`` set when IPOPT or CasADi raised)."""

    label: str
    k: int
    alpha: str
    status: str = ""
    iterations: int = 0
    x: np.ndarray | None = None
    lam_x: np.ndarray | None = None
    lam_g: np.ndarray | None = None
    f: float = np.nan
    error: str | None = None
    wall: float = 0.0  # seconds in IPOPT, function evaluations included
    evals: dict[str, float] = field(default_factory=dict)  # seconds in each NLP function (CasADi's t_wall_*)

    @property
    def usable(self) -> bool:
        """Whether a later stage can start from this one and its point can be scored."""
        return self.error is None and self.status in _USABLE and bool(np.all(np.isfinite(self.x)))


def _run_chain(nlp: Transcription, solve: _Problem, ks: tuple[int, ...], state: tuple,
               on_stage: Any = None) -> list[_StageOut]:
    """Stages ``ks`` in turn from ``state`` = (label, x, lam_x, lam_g), each warm-started from the last.

    The chain ends at the first stage that raised, failed or returned a non-finite point.
    """
    label, x, lam_x, lam_g = state
    outs = []
    for k in ks:
        out = _StageOut(label, k, _alpha_label(solve.alphas[k]))
        outs.append(out)
        solver = nlp.cold if lam_x is None else nlp.warm
        kwargs = {"lam_x0": lam_x, "lam_g0": lam_g} if lam_x is not None else {}
        t0 = time.perf_counter()
        try:
            sol = solver(x0=x, p=solve.p(k), lbx=solve.lbx, ubx=solve.ubx, lbg=-np.inf, ubg=solve.ubg, **kwargs)
            stats = solver.stats()
        except RuntimeError as err:
            out.error = str(err).splitlines()[0][:60]
        else:
            out.wall = time.perf_counter() - t0
            out.evals = {name[7:]: float(v) for name, v in stats.items() if name.startswith("t_wall_nlp_")}
            out.status, out.iterations = stats.get("return_status", "unknown"), int(stats.get("iter_count", 0))
            out.x, out.lam_x = np.asarray(sol["x"]).ravel(), np.asarray(sol["lam_x"]).ravel()
            out.lam_g, out.f = np.asarray(sol["lam_g"]).ravel(), float(sol["f"])
        if on_stage is not None:
            on_stage(out)
        if not out.usable:
            break
        x, lam_x, lam_g = out.x, out.lam_x, out.lam_g
    return outs


_WORKER_NLP: dict[str, Transcription] = {}  # a worker process's NLPs, built once per (config, settings)


def _remote_chain(cfg: PEConfig, settings: tuple, solve: _Problem, ks: tuple[int, ...],
                  state: tuple) -> list[_StageOut]:
    """``_run_chain`` in a worker process, with that process's own (cached) NLP of ``cfg``."""
    key = repr((cfg, settings))
    if key not in _WORKER_NLP:
        _WORKER_NLP[key] = Transcription(cfg, *settings)
    return _run_chain(_WORKER_NLP[key], solve, ks, state)


@dataclass
class _Candidate:
    xs: np.ndarray
    j_hard: float
    j_smooth: float
    label: str


@dataclass
class _Run:
    best: _Candidate | None = None
    stage1_smooth: float = np.inf
    statuses: list[str] = field(default_factory=list)
    iterations: int = 0
    el_residual: float = np.nan
    ipopt_s: float = 0.0
    evals: dict[str, float] = field(default_factory=dict)
    warm: tuple | None = None  # (x, lam_x, lam_g) of the stage that gave ``best``; None for a start

    def offer(self, cand: _Candidate) -> bool:
        if self.best is None or cand.j_hard < self.best.j_hard:
            self.best = cand
            return True
        return False


class OraclePolicy(PlannedPolicy):
    """Direct-transcription oracle (see the module docstring): plans with IPOPT, then replays the plan.

    Args:
        alphas: the continuation schedule of sigmoid steepness, each > 0: a number sets all three
            factors' steepness, a triple (coverage (29), detection range, detection angle (30)) sets
            each; non-decreasing factor by factor.
        starts: start kinds among "assign" (Hungarian assignment, pursue and ride), "random"
            (``n_random`` random assignments; free start: from random positions), "greedy" (the greedy
            heuristic's executed trajectory; skipped with a note if ``baselines.policies.heuristics`` is missing),
            "paper" (the paper's IVP method, ``OraclePaperPolicy``).
        n_random: number of "random" starts.
        n_continue: at most this many starts, those with the lowest first-stage objective, go through
            the rest of the continuation (every start's first-stage solution is a candidate).
        continue_tol: only first-stage optima within this relative gap of the best one are continued,
            and one that is the same optimum as a continued one (same objective to 1e-6 relative and
            positions within 1e-3 km) is not continued twice.
        max_iter: IPOPT iteration limit of the first stage.
        stage_iter: IPOPT iteration limit of each continuation stage.
        ipopt_options: extra IPOPT options (without the "ipopt." prefix).
        progress: show a tqdm bar over starts × stages.
        compiled: evaluate the per-step cost derivatives as compiled C (needs gcc; falls back to
            CasADi's virtual machine without one, ``solve_info()["compiled"]`` says which ran).
        threads: CasADi threads evaluating the per-step cost and Hessian maps.
        seed: default seed of the random starts (``reset``'s seed wins when given).
        opt_level: gcc optimisation level 0..3 of the compiled derivatives (same numbers, see
            ``compile_functions``).
        clip_multipliers: the speed constraints' curvature enters the Hessian as max(λ, 0) ∇²g (exact
            at every KKT point; see ``Transcription``).
        hessian_points: the Hessian models the cost at this many of the env's quadrature points
            (None: all; see ``Transcription``); the objective and gradient always use all.
        workers: processes solving the starts (phase 1) and the continued chains (phase 2) side by
            side; 1 solves here. The plan is the same for every value (each chain is solved alone,
            the results are combined in a fixed order). The pool lives until ``close()``.
    """

    name = "oracle"
    _START_KINDS = ("assign", "random", "greedy", "paper")
    _held = 0  # steps the team stands at its start before the plan moves it (``ObsOraclePolicy``: 1)

    def __init__(self, alphas: tuple[float | tuple[float, float, float], ...] = DEFAULT_ALPHAS,
                 starts: tuple[str, ...] = ("assign", "greedy"), n_random: int = 1,
                 n_continue: int = 2, continue_tol: float = 0.05, max_iter: int = 150, stage_iter: int = 150,
                 ipopt_options: dict[str, Any] | None = None, progress: bool = True, threads: int = 2,
                 seed: int = 0, compiled: bool = True, opt_level: int = 0, clip_multipliers: bool = False,
                 hessian_points: int | None = None, workers: int = 1) -> None:
        super().__init__()
        try:
            sched = np.array([np.broadcast_to(np.asarray(a, dtype=float), (3,)) for a in alphas])
        except (TypeError, ValueError):
            sched = np.empty((0, 3))
        if (not len(sched) or not np.all(np.isfinite(sched)) or np.any(sched <= 0)
                or np.any(np.diff(sched, axis=0) < 0)):
            raise ValueError(f"alphas={alphas!r} is invalid; accepted: a non-empty sequence of numbers > 0 or "
                             "triples of them, non-decreasing")
        bad = [s for s in starts if s not in self._START_KINDS]
        if not starts or bad:
            raise ValueError(f"starts={starts!r} is invalid; accepted: a non-empty subset of {self._START_KINDS}")
        for key, val, lo in (("n_random", n_random, 0), ("n_continue", n_continue, 1), ("max_iter", max_iter, 1),
                             ("stage_iter", stage_iter, 1),
                             ("threads", threads, 1), ("workers", workers, 1)):
            if isinstance(val, bool) or not isinstance(val, (int, np.integer)) or val < lo:
                raise ValueError(f"{key}={val!r} is invalid; accepted: an integer >= {lo}")
        if hessian_points is not None and (isinstance(hessian_points, bool)
                                           or not isinstance(hessian_points, (int, np.integer)) or hessian_points < 1):
            raise ValueError(f"hessian_points={hessian_points!r} is invalid; accepted: None or an integer >= 1")
        if isinstance(opt_level, bool) or opt_level not in (0, 1, 2, 3):
            raise ValueError(f"opt_level={opt_level!r} is invalid; accepted: 0, 1, 2 or 3")
        self.alphas, self.starts, self.n_random = sched, tuple(starts), int(n_random)
        if not np.isfinite(continue_tol) or continue_tol < 0:
            raise ValueError(f"continue_tol={continue_tol!r} is invalid; accepted: a number >= 0")
        self.max_iter, self.stage_iter, self.n_continue = int(max_iter), int(stage_iter), int(n_continue)
        self.continue_tol = float(continue_tol)
        self.ipopt_options, self.progress, self.seed = dict(ipopt_options or {}), progress, seed
        self.threads, self.compiled = int(threads), bool(compiled)
        self.opt_level, self.clip_multipliers = int(opt_level), bool(clip_multipliers)
        self.hessian_points = None if hessian_points is None else int(hessian_points)
        self.workers, self._pool = int(workers), None
        self._nlp: Transcription | None = None
        self._free_plan: tuple[tuple[bytes, ...], np.ndarray, dict[str, Any]] | None = None
        self._warm: tuple | None = None  # the kept stage's (x, lam_x, lam_g), for re-planning
        self._plan_key: tuple[bytes, ...] | None = None  # the episode the current plan belongs to

    # -- Policy interface

    def initial_positions(self, info: PrivilegedInfo) -> np.ndarray:
        xs, meta = self._solve(info, fixed_start=None, seed=self.seed)
        self._free_plan = (self._key(info), xs, meta, self._warm)
        return xs[0].copy()

    def reset(self, info: PrivilegedInfo, seed: int | None = None) -> None:
        cached = self._free_plan
        self._cfg = info.config
        if cached is not None and cached[0] == self._key(info) and np.allclose(cached[1][0], info.initial_positions):
            self._xs, self._info, self._warm = cached[1], cached[2], cached[3]
        else:
            self._xs, self._info = self._solve(info, fixed_start=info.initial_positions,
                                               seed=self.seed if seed is None else seed, held=self._held)
        self._free_plan = None
        self._plan_key = self._key(info)

    # -- planning

    @staticmethod
    def _key(info: PrivilegedInfo) -> tuple[bytes, ...]:
        return tuple(np.asarray(v, dtype=float).tobytes() for v in (info.target_a, info.target_b, info.target_c))

    def transcription(self, cfg: PEConfig) -> Transcription:
        """The (cached) NLP of ``cfg``; built once per config."""
        if self._nlp is None or self._nlp.cfg != cfg:
            self._nlp = Transcription(cfg, *self._settings())
        return self._nlp

    def _start_plans(self, info: PrivilegedInfo, fixed_start: np.ndarray | None,
                     rng: np.random.Generator) -> tuple[list[tuple[str, np.ndarray]], list[str]]:
        cfg = info.config
        a, b, c = info.target_a, info.target_b, info.target_c
        h = cfg.arena_half
        xi0 = core.target_positions(a, b, c, np.asarray(cfg.t0))
        plans, notes = [], []
        for kind in self.starts:
            if kind == "assign":
                on_targets = np.clip(xi0[np.arange(cfg.n_agents) % cfg.n_targets], -h, h)
                x0 = fixed_start if fixed_start is not None else on_targets
                plans.append(("assign", pursuit_plan(cfg, x0, assign_targets(cfg, x0, xi0), a, b, c)))
            elif kind == "random":
                for r in range(self.n_random):
                    x0 = fixed_start if fixed_start is not None else rng.uniform(-h, h, size=(cfg.n_agents, 2))
                    targets = rng.permutation(np.tile(np.arange(cfg.n_targets), -(-cfg.n_agents // cfg.n_targets)))
                    plans.append((f"random{r}", pursuit_plan(cfg, x0, targets[:cfg.n_agents], a, b, c)))
            elif kind == "greedy":
                xs = _greedy_plan(info, fixed_start)
                if xs is None:
                    notes.append("greedy start skipped: baselines.policies.heuristics is not available")
                else:
                    plans.append(("greedy", xs))
            else:
                from baselines.policies.oracle_paper import OraclePaperPolicy

                paper = OraclePaperPolicy(n_starts=4, max_iter=15, progress=False, seed=int(rng.integers(1 << 31)))
                xs, _ = paper.solve(info, fixed_start=fixed_start)
                plans.append(("paper", xs))
        return plans, notes

    def _to_continue(self, firsts: list[tuple[float, str, tuple]], n_cont: int) -> list[tuple[float, str, tuple]]:
        """The first-stage optima worth continuing: the best, then distinct ones within ``continue_tol``."""
        kept: list[tuple[float, str, tuple]] = []
        for f, label, state in sorted(firsts, key=lambda r: r[0]):
            if kept and (len(kept) == n_cont or f > kept[0][0] + self.continue_tol * abs(kept[0][0])):
                break
            same = any(abs(f - g) <= 1e-6 * abs(g) and np.abs(state[0] - s[0]).max() <= 1e-3 for g, _, s in kept)
            if not same:
                kept.append((f, label, state))
        return kept

    def _settings(self) -> tuple:
        """What a worker process needs to build this policy's NLP (picklable)."""
        return (self.ipopt_options, self.threads, self.max_iter, self.stage_iter, self.compiled, self.opt_level,
                self.clip_multipliers, self.hessian_points)

    def _chains(self, cfg: PEConfig, chains: list[tuple[tuple[int, ...], tuple]], solve: _Problem,
                on_stage: Any) -> list[list[_StageOut]]:
        """Run every chain (stage indices, start state) here or on the worker pool; results in input order."""
        if self.workers == 1 or len(chains) == 1:
            nlp = self.transcription(cfg)
            return [_run_chain(nlp, solve, ks, state, on_stage) for ks, state in chains]
        if self._pool is None:
            # spawn, not fork: the parent may run threads (torch, OpenMP) that a fork would copy mid-lock.
            self._pool = ProcessPoolExecutor(max_workers=self.workers, mp_context=mp.get_context("spawn"))
        futures = [self._pool.submit(_remote_chain, cfg, self._settings(), solve, ks, state) for ks, state in chains]
        outs = []
        for fut in futures:
            outs.append(fut.result())
            for out in outs[-1]:
                on_stage(out)
        return outs

    def close(self) -> None:
        """Stop the worker processes (``workers`` > 1); a later solve starts new ones."""
        if self._pool is not None:
            self._pool.shutdown()
            self._pool = None

    def __getstate__(self) -> dict[str, Any]:
        # A process pool does not pickle; a copy starts its own when it first solves.
        return {**self.__dict__, "_pool": None}

    def replan(self, info: PrivilegedInfo, k: int, x_k: np.ndarray, past: np.ndarray | None = None,
               stages: int = 2) -> np.ndarray:
        """Plan the rest of the episode from positions ``x_k`` at step k, warm-started from the current plan.

        The full-horizon NLP is reused: nodes x_0..x_k are pinned (lbx = ubx; their cost is a constant of
        the problem, their speed constraints are dropped) and the last ``stages`` stages of the
        continuation run from the current plan's remainder shifted by x_k − plan[k] (clipped to the arena),
        with the kept stage's multipliers when there are any. Candidates are that shifted remainder itself
        and every usable stage, each executed from x_k with ``core.apply_action`` and scored over the whole
        horizon with ``score_plan`` (the pinned past included); the one with the lowest hard J is kept and
        becomes the plan ``act`` replays. At k = 0 from the plan's own start the shifted remainder is the
        plan, so a replan never worsens it. If every stage fails the shifted remainder is kept and
        ``solve_info()["solver_status"]`` starts with "fallback".

        Args:
            info: the episode whose plan this policy holds (``reset`` first).
            k: the step, 0 <= k < T (time t0 + k dt).
            x_k: (N, 2) positions at step k, km, inside the arena.
            past: (k, N, 2) positions at steps 0..k−1, km (what was executed); default the current plan's.
            stages: how many of the last continuation stages run, 1..len(alphas).

        Returns:
            (T+1, N, 2) positions: the past, x_k, then the executed remainder of the kept plan, km.

        Raises:
            RuntimeError: no plan of this episode (``reset(info)`` was not called for it).
            ValueError: k, x_k, past or stages out of range (the message names it).
        """
        t_start = time.perf_counter()
        cfg = info.config
        T, N = cfg.n_steps, cfg.n_agents
        if self._xs is None or self._cfg != cfg or self._plan_key != self._key(info):
            raise RuntimeError(f"{self.name}: replan() needs this episode's plan; call reset(info) first")
        if isinstance(k, bool) or not isinstance(k, (int, np.integer)) or not 0 <= k < T:
            raise ValueError(f"k={k!r} is invalid; accepted: an integer in [0, {T - 1}]")
        if isinstance(stages, bool) or not isinstance(stages, (int, np.integer)) or not 1 <= stages <= len(self.alphas):
            raise ValueError(f"stages={stages!r} is invalid; accepted: an integer in [1, {len(self.alphas)}]")
        x_k = np.asarray(x_k, dtype=float)
        cfg.check_in_arena(x_k, "x_k")
        plan = self._xs
        past = plan[:k].copy() if past is None else np.asarray(past, dtype=float)
        if past.shape != (k, N, 2) or not np.all(np.isfinite(past)):
            raise ValueError(f"past must be a finite ({k}, {N}, 2) array (positions at steps 0..k−1), "
                             f"got shape {past.shape}")
        a, b, c = info.target_a, info.target_b, info.target_c
        nlp = self.transcription(cfg)
        h, nf = cfg.arena_half, 2 * N * (k + 1)
        head = np.concatenate([past, x_k[None]])  # (k+1, N, 2), pinned

        def full(rest: np.ndarray) -> np.ndarray:
            """The pinned head and the remainder ``rest`` (T−k+1, N, 2) as executed from x_k."""
            return np.concatenate([head, execute_plan(cfg, np.concatenate([x_k[None], rest[1:]]))[1:]])

        lbx, ubx = np.full(nlp.n, -h), np.full(nlp.n, h)
        lbx[:nf] = ubx[:nf] = head.ravel()
        free = np.ones(nlp.n, dtype=bool)
        free[:nf] = False
        ubg = np.full(nlp.ng, cfg.max_speed**2 * (1.0 - 1e-6))
        ubg[:k * N] = np.inf  # steps before k join pinned nodes: nothing to constrain
        solve = _Problem(self.alphas, nlp.world(a, b, c), lbx, ubx, ubg)
        shifted = np.clip(plan[k:] + (x_k - plan[k]), -h, h)
        run = _Run()
        start = full(shifted)
        j_shifted = score_plan(cfg, start, a, b, c)
        run.offer(_Candidate(start, *j_shifted, label="shifted/start"))
        x0 = np.concatenate([head.ravel(), shifted[1:].ravel()])
        lam_x = lam_g = None
        if self._warm is not None:
            lam_x, lam_g = np.zeros(nlp.n), self._warm[2].copy()
            lam_g[:k * N] = 0.0
        ks = tuple(range(len(self.alphas) - stages, len(self.alphas)))
        for out in self._chains(cfg, [(ks, ("shifted", x0, lam_x, lam_g))], solve, lambda out: None)[0]:
            if out.error is not None:
                run.statuses.append(f"shifted@{out.alpha}:error:{out.error}")
                continue
            run.iterations += out.iterations
            run.ipopt_s += out.wall
            run.statuses.append(f"shifted@{out.alpha}:{out.status}")
            if not out.usable:
                continue
            xs = full(out.x.reshape(T + 1, N, 2)[k:])
            if run.offer(_Candidate(xs, *score_plan(cfg, xs, a, b, c), label=f"shifted@{out.alpha}")):
                run.el_residual = nlp.el_residual(out.x, solve.p(out.k), out.lam_g, free)
                run.warm = (out.x, out.lam_x, out.lam_g)
        best = run.best
        failed = [s for s in run.statuses if not s.endswith(_USABLE)]
        if len(failed) == len(run.statuses):
            status = "fallback: every stage failed; the shifted plan is replayed"
        elif best.label.endswith("/start"):
            status = "ok (no stage improved on the shifted plan; it is replayed)"
        elif failed:
            status = f"partial: {len(failed)} stage(s) failed, best feasible solution kept"
        else:
            status = "ok"
        if best.label != "shifted/start":
            self._warm = run.warm
        self._xs = best.xs
        self._info = {"J_hard_planned": best.j_hard, "J_smooth_planned": best.j_smooth, "el_residual": run.el_residual,
                      "ipopt_iterations": run.iterations, "best": best.label, "solver_status": status,
                      "stage_statuses": ";".join(run.statuses), "replan_k": int(k),
                      "J_hard_shifted": j_shifted[0], "oracle_time": time.perf_counter() - t_start,
                      "ipopt_s": run.ipopt_s}
        return best.xs.copy()

    def _solve(self, info: PrivilegedInfo, fixed_start: np.ndarray | None, seed: int,
               held: int = 0) -> tuple[np.ndarray, dict]:
        """The plan (T+1, N, 2) and its diagnostics; ``held`` steps at ``fixed_start`` first (nodes 0..held pinned to
        it, every start delayed by as many steps)."""
        t_start = time.perf_counter()
        cfg = info.config
        a, b, c = info.target_a, info.target_b, info.target_c
        nlp = self.transcription(cfg)
        build_s = time.perf_counter() - t_start  # building the NLP (and compiling it) the first time
        rng = np.random.default_rng(seed)
        plans, notes = self._start_plans(info, fixed_start, rng)
        h, n = cfg.arena_half, nlp.n
        lbx, ubx = np.full(n, -h), np.full(n, h)
        free = np.ones(n, dtype=bool)
        pin = 2 * cfg.n_agents * (1 + held)
        if fixed_start is not None:
            lbx[:pin] = ubx[:pin] = np.tile(np.asarray(fixed_start, dtype=float).ravel(), 1 + held)
            free[:pin] = False
        ubg = cfg.max_speed**2 * (1.0 - 1e-6)  # a hair inside the disc: the env never has to project
        world = nlp.world(a, b, c)
        solve = _Problem(self.alphas, world, lbx, ubx, ubg)
        run = _Run()
        n_cont = min(self.n_continue, len(plans))
        bar = tqdm(total=len(plans) + n_cont * (len(self.alphas) - 1), desc="oracle stages",
                   disable=not self.progress, leave=False)

        def on_stage(out: _StageOut) -> None:
            bar.set_description(f"oracle: {out.label} start, stage {out.k + 1}/{len(self.alphas)} (α {out.alpha})")
            bar.update(1)

        def account(out: _StageOut) -> tuple | None:
            """Record one stage's outcome; its (x, lam_x, lam_g, f) when usable, else None."""
            if out.error is not None:  # IPOPT or CasADi raised: keep what we have, say so
                run.statuses.append(f"{out.label}@{out.alpha}:error:{out.error}")
                return None
            run.iterations += out.iterations
            run.ipopt_s += out.wall
            for name, sec in out.evals.items():
                run.evals[name] = run.evals.get(name, 0.0) + sec
            run.statuses.append(f"{out.label}@{out.alpha}:{out.status}")
            if not out.usable:
                return None  # a failed stage ends this start; its earlier candidates stand
            xs = execute_plan(cfg, out.x.reshape(cfg.n_steps + 1, cfg.n_agents, 2))
            jh, js = score_plan(cfg, xs, a, b, c)
            if out.k == 0:
                run.stage1_smooth = min(run.stage1_smooth, js)
            if run.offer(_Candidate(xs, jh, js, label=f"{out.label}@{out.alpha}")):
                run.el_residual = nlp.el_residual(out.x, solve.p(out.k), out.lam_g, free)
                run.warm = (out.x, out.lam_x, out.lam_g)
            return out.x, out.lam_x, out.lam_g, out.f

        # Phase 1: the first stage from every start. Phase 2: continuation from the best surrogate optima.
        # Each chain of stages is solved on its own (here or on a worker); accounting runs afterwards in
        # the order of the starts, so the plan does not depend on ``workers``.
        starts = []
        for label, xs0 in plans:
            if held:  # the start as it would go after standing still for the held steps
                xs0 = np.concatenate([np.repeat(xs0[:1], held, axis=0), xs0[:len(xs0) - held]])
            run.offer(_Candidate(xs0, *score_plan(cfg, xs0, a, b, c), label=f"{label}/start"))
            x = np.clip(xs0.ravel(), -h, h)
            if fixed_start is not None:
                x[:pin] = lbx[:pin]
            starts.append(((0,), (label, x, None, None)))
        firsts = []
        for chain in self._chains(cfg, starts, solve, on_stage):
            out = account(chain[0])
            if out is not None:
                firsts.append((out[3], chain[0].label, out[:3]))
        later = tuple(range(1, len(self.alphas)))
        conts = [(later, (label, *state)) for _, label, state in self._to_continue(firsts, n_cont)]
        for chain in self._chains(cfg, conts, solve, on_stage) if later else []:
            for out in chain:  # a chain already ends at its first unusable stage
                account(out)
        # Continuations that stop early or merge leave planned stages unrun: the bar ends at what ran.
        bar.total = bar.n
        bar.set_description("oracle: done")
        bar.close()
        best = run.best
        ok = sum(s.endswith(_CONVERGED) for s in run.statuses)
        failed = [s for s in run.statuses if not s.endswith(_USABLE)]
        if best.label.endswith("/start"):
            status = "fallback: no IPOPT stage improved on the starts; the best executed start is replayed"
        elif failed:
            status = f"partial: {len(failed)} stage(s) failed, best feasible solution kept"
        else:
            status = "ok" if ok == len(run.statuses) else "ok (some stages stopped at their iteration or time limit)"
        meta = {
            "J_hard_planned": best.j_hard, "J_smooth_planned": best.j_smooth,
            "J_smooth_stage1": run.stage1_smooth, "el_residual": run.el_residual,
            "ipopt_iterations": run.iterations, "n_starts": len(plans), "best": best.label,
            "solver_status": status, "stage_statuses": ";".join(run.statuses), "notes": ";".join(notes),
            "oracle_time": time.perf_counter() - t_start, "compiled": nlp.compiled,
            # Where the time went (seconds, summed over stages; with workers, CPU-side sums, not wall):
            # IPOPT calls in all, and the NLP functions inside them (nlp_hess_l, nlp_grad_f, nlp_f, ...).
            "build_s": build_s, "ipopt_s": run.ipopt_s, **{f"eval_{k}_s": v for k, v in sorted(run.evals.items())},
        }
        self._warm = None if best.label.endswith("/start") else run.warm
        return best.xs, meta


def _alpha_label(alpha: np.ndarray) -> str:
    """A stage's steepness for labels: one number when the three factors agree, else a/b/c."""
    return f"{alpha[0]:g}" if np.all(alpha == alpha[0]) else "/".join(f"{a:g}" for a in alpha)


def _greedy_plan(info: PrivilegedInfo, fixed_start: np.ndarray | None) -> np.ndarray | None:
    """The greedy heuristic's executed positions (T+1, N, 2) on this episode, or None if it is not installed."""
    try:  # a sibling policy, not the registry above this layer (pe_env <- policies <- evaluation)
        from baselines.policies.heuristics import GreedyPolicy

        greedy = GreedyPolicy()
    except ImportError:
        return None
    from pe_env.env import PursuitEvasionEnv

    cfg = info.config
    env = PursuitEvasionEnv(cfg)
    options = {"target_a": info.target_a, "target_b": info.target_b, "target_c": info.target_c}
    if fixed_start is not None:
        options["initial_positions"] = fixed_start
    else:
        xi0 = core.target_positions(info.target_a, info.target_b, info.target_c, np.asarray(cfg.t0))
        options["initial_positions"] = np.clip(xi0[np.arange(cfg.n_agents) % cfg.n_targets],
                                               -cfg.arena_half, cfg.arena_half)
    obs, _ = env.reset(seed=0, options=options)
    greedy.reset(env.privileged, seed=0)
    xs = [env.positions]
    while env.agents:
        act = greedy.act(np.stack([obs[k] for k in env.possible_agents]), env.t)
        obs, *_ = env.step(dict(zip(env.possible_agents, act)))
        xs.append(env.positions)
    return np.stack(xs)


class FastOraclePolicy(OraclePolicy):
    """The best oracle, pe-bench-v2's reference: ``OraclePolicy`` with ``FAST_SETTINGS``; keyword arguments win.

    The speed constraints' curvature enters the Hessian with multipliers clipped at zero, MUMPS
    orders by METIS, the derivatives are compiled at -O3 (about 25 s once per config, cached), and
    the continuation has one stage more, (300, 10, 300).
    ``ipopt_options`` given here are merged over the preset's.

    Args:
        large: add ``LARGE_SETTINGS`` under the keyword arguments: True, False, or "auto" (default):
            for games of at least ``LARGE_AGENTS`` agents, chosen when an episode starts, so that
            ``evaluate.py --policy oracle --scenario large`` runs in seconds rather than hours.
        **kwargs: ``OraclePolicy`` arguments.
    """

    name = "oracle"

    def __init__(self, large: bool | str = "auto", **kwargs: Any) -> None:
        if large not in (True, False, "auto"):
            raise ValueError(f"large={large!r} is invalid; accepted: True, False or 'auto'")
        self._large, self._kwargs, self._preset = large, dict(kwargs), None
        self._configure(large is True)

    def _configure(self, large: bool) -> None:
        """(Re)build the settings with or without ``LARGE_SETTINGS`` when that choice changes."""
        if self._preset == large:
            return
        if self._preset is not None:
            self.close()
        kwargs = dict(self._kwargs)
        ipopt = {**FAST_SETTINGS["ipopt_options"], **(kwargs.pop("ipopt_options", None) or {})}
        OraclePolicy.__init__(self, **{**FAST_SETTINGS, **(LARGE_SETTINGS if large else {}), **kwargs,
                                       "ipopt_options": ipopt})
        self._preset = large

    def _size(self, cfg: PEConfig) -> None:
        if self._large == "auto":
            self._configure(cfg.n_agents >= LARGE_AGENTS)

    def initial_positions(self, info: PrivilegedInfo) -> np.ndarray:
        self._size(info.config)
        return super().initial_positions(info)

    def reset(self, info: PrivilegedInfo, seed: int | None = None) -> None:
        self._size(info.config)
        super().reset(info, seed)


class OracleV1Policy(OraclePolicy):
    """The direct-transcription oracle as pe-bench-v1 froze it: ``OraclePolicy`` with ``V1_SETTINGS``.

    Keyword arguments override the settings (the suite's own, threads and progress, do not move the plan).
    """

    name = "oracle-v1"

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**{**V1_SETTINGS, **kwargs})


class MPCOraclePolicy(FastOraclePolicy):
    """``oracle-mpc``: the ``oracle-fast`` plan, re-planned every ``every`` steps from the state the env is in.

    A receding-horizon privileged policy: at reset it plans the episode as ``oracle-fast``; at steps
    k = every, 2·every, ... it plans the rest of the episode again from the agents' positions
    (``OraclePolicy.replan``, the last ``stages`` stages, warm-started from the plan it holds) and
    replays that plan. The positions come from the observations' ``own_position`` (float32); where they
    agree with the plan's node to 1e-4 km (the plan was executed, up to float32 actions) the plan's
    float64 node is used. Every replan keeps the best of its candidates and the current plan's remainder
    is one of them, so on an unperturbed episode the executed J never exceeds the open-loop plan's.

    Args:
        every: re-plan every this many steps, >= 1.
        stages: continuation stages per replan (see ``OraclePolicy.replan``).
        **kwargs: ``FastOraclePolicy`` arguments.
    """

    name = "oracle-mpc"

    def __init__(self, every: int = 10, stages: int = 2, **kwargs: Any) -> None:
        if isinstance(every, bool) or not isinstance(every, (int, np.integer)) or every < 1:
            raise ValueError(f"every={every!r} is invalid; accepted: an integer >= 1")
        super().__init__(**kwargs)
        if isinstance(stages, bool) or not isinstance(stages, (int, np.integer)) or not 1 <= stages <= len(self.alphas):
            raise ValueError(f"stages={stages!r} is invalid; accepted: an integer in [1, {len(self.alphas)}]")
        self.every, self.stages = int(every), int(stages)
        self._episode: PrivilegedInfo | None = None
        self._first: dict[str, Any] = {}
        self._replans: list[dict[str, Any]] = []

    def reset(self, info: PrivilegedInfo, seed: int | None = None) -> None:
        super().reset(info, seed)
        self._episode, self._first, self._replans = info, dict(self._info), []

    def act(self, obs: np.ndarray, t: float) -> np.ndarray:
        cfg = self._cfg
        if self._xs is None or cfg is None or self._episode is None:
            raise RuntimeError(f"{self.name}: act() called before reset()")
        k = int(round((t - cfg.t0) / cfg.dt))
        if 0 < k < cfg.n_steps and k % self.every == 0 and (not self._replans or self._replans[-1]["replan_k"] != k):
            seen = np.asarray(obs, dtype=float)[:, slot_slice(observation_slots(cfg), "own_position")]
            x_k = np.where(np.abs(seen - self._xs[k]) <= 1e-4, self._xs[k], seen)
            self.replan(self._episode, k, np.clip(x_k, -cfg.arena_half, cfg.arena_half), stages=self.stages)
            self._replans.append(dict(self._info))
        return super().act(obs, t)

    def solve_info(self) -> dict[str, Any]:
        """The reset's diagnostics, with the last plan's J, the replans' count, time and statuses, and ``planning_s``:
        the seconds of the first plan and every replan."""
        info = dict(self._first)
        if self._replans:
            last = self._replans[-1]
            info.update({"J_hard_planned": last["J_hard_planned"], "J_smooth_planned": last["J_smooth_planned"],
                         "J_hard_open_loop": self._first["J_hard_planned"]})
        replan_s = sum(r["oracle_time"] for r in self._replans)
        info.update({"mpc_replans": len(self._replans), "mpc_replan_s": replan_s,
                     "planning_s": self._first.get("oracle_time", 0.0) + replan_s,
                     "mpc_statuses": ";".join(f"{r['replan_k']}:{r['solver_status'].split(':')[0]}"
                                              for r in self._replans)})
        return info


class ObsOraclePolicy(MPCOraclePolicy):
    """``oracle-obs``: ``oracle-mpc`` on the targets' laws read back from the observations; no privileged field.

    The quadratic laws (33) follow from two consecutive observations (``pursuit.observed_laws``): the
    positions and velocities seen at step 1 and the velocity change since step 0, which is 2a. So the team
    stands still for step 0 (the only step without those laws), then plans the episode with ``oracle`` on
    the read-back laws from the observed start, its first step pinned to that standing step (nodes 0 and 1
    at the start, every start delayed by one step), and from there re-plans every ``every`` steps from the
    observed positions as ``oracle-mpc`` does. It reads ``info.config`` and the observations only
    (``uses_privileged_info = False``): the observation-only planner, the teacher whose student sees what it sees.

    Args:
        every: re-plan every this many steps, >= 1 (more than the episode's steps: never).
        stages: continuation stages per periodic replan (see ``OraclePolicy.replan``).
        **kwargs: ``FastOraclePolicy`` arguments.
    """

    name = "oracle-obs"
    uses_privileged_info = False
    _held = 1

    def reset(self, info: PublicInfo, seed: int | None = None) -> None:
        self._cfg, self._seed = info.config, seed
        self._xs = self._episode = self._first_obs = None
        self._first, self._replans = {}, []

    def initial_positions(self, info: PublicInfo) -> None:
        return None  # the task places the team; this planner does not choose the start

    def act(self, obs: np.ndarray, t: float) -> np.ndarray:
        cfg = self._cfg
        if cfg is None:
            raise RuntimeError(f"{self.name}: act() called before reset()")
        obs = np.asarray(obs, dtype=np.float32)
        k = int(round((t - cfg.t0) / cfg.dt))
        if self._episode is None:
            if k == 0:  # the laws need a second frame: stand still (zero velocity) for the first step
                self._first_obs = obs
                return np.zeros((cfg.n_agents, 2), np.float32)
            if self._first_obs is None or k != 1:
                raise RuntimeError(f"{self.name}: act() must be called from the episode's first step (got step {k})")
            self._plan_from_observations(obs)
        return super().act(obs, t)

    def _plan_from_observations(self, obs: np.ndarray) -> None:
        """Read the laws from steps 0 and 1 and plan the episode from the start the team stood at."""
        cfg, pos = self._cfg, slot_slice(observation_slots(self._cfg), "own_position")
        from baselines.policies.pursuit import observed_laws  # a sibling module, imported where it is used

        a, b, c, _ = observed_laws(cfg, obs, self._first_obs)
        x0 = np.clip(np.asarray(self._first_obs, dtype=float)[:, pos], -cfg.arena_half, cfg.arena_half)
        MPCOraclePolicy.reset(self, PrivilegedInfo(config=cfg, target_a=a, target_b=b, target_c=c,
                                                   initial_positions=x0), self._seed)

    def solve_info(self) -> dict[str, Any]:
        """``oracle-mpc``'s diagnostics (empty before the plan at step 1); ``oracle_time`` is the first plan's."""
        return super().solve_info() if self._first else {}
