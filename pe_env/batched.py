"""B independent copies of the game stepped in one numpy call, on the same pure core."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from pe_env.config import PEConfig
from pe_env.core import (
    advance,
    boresights,
    observer_positions,
    quadrature_times,
    target_positions,
    target_velocities,
)
from pe_env.env import check_actions, reset_options, step_info
from pe_env.observation import encode_observations, encode_state, observation_slots, slot_bounds
from pe_env.privileged import PrivilegedInfo

__all__ = ["BatchedCopies", "BatchedPursuitEvasion"]


class BatchedCopies:
    """What the numpy and the torch batched envs share: the game, B, each copy's generator and clock, and resets' draws.

    Copy i has its own ``numpy.random.Generator``; ``seed(s)`` (or ``reset(seed=s)``) gives copy i the generator
    ``numpy.random.default_rng(s + i)``, so both envs draw copy i's episodes as ``PursuitEvasionEnv.reset(seed=s + i)``
    does, on the CPU. The clocks are host-side integers (the step index of each copy), so no device is read to
    know the time.

    Args:
        config: the game.
        num_envs: B, an integer in [1, 1e6].
        smooth_infos: also integrate the smooth-indicator parts for the infos (always, with the smooth indicator).
        agent_parts: also split each step's hard parts by agent (``core.step_integrals``).
    """

    def __init__(self, config: PEConfig, num_envs: int, smooth_infos: bool = True, agent_parts: bool = False) -> None:
        if not isinstance(num_envs, (int, np.integer)) or not 1 <= num_envs <= 1_000_000:
            raise ValueError(f"num_envs={num_envs!r} is invalid; accepted: an integer in [1, 1e6]")
        self.config = config
        self.num_envs = int(num_envs)
        self.smooth_infos = bool(smooth_infos) or config.indicator == "smooth"
        self.agent_parts = bool(agent_parts)
        self.obs_low, self.obs_high = slot_bounds(observation_slots(config))
        self._rngs = [np.random.default_rng() for _ in range(self.num_envs)]
        self._k = np.zeros(self.num_envs, dtype=np.int64)
        self._started = False

    def _step_index(self) -> int | np.ndarray:
        """The copies' step index: an int while every copy is at the same step (the usual case), else (B,) ints."""
        return int(self._k[0]) if (self._k == self._k[0]).all() else self._k

    def seed(self, seed: int | Sequence[int] | None = None) -> None:
        """Give copy i a new generator: seed + i for an int, seed[i] for B ints, fresh entropy for None.

        The generators draw each copy's next episodes; nothing else changes until the next reset.
        """
        self._rngs = [np.random.default_rng(s) for s in self._seeds(seed)]

    def _seeds(self, seed: int | Sequence[int] | None) -> list[int | None]:
        """Copy i's seed: seed + i, seed[i], or None (fresh entropy); ValueError for a wrong count."""
        b = self.num_envs
        if seed is None:
            return [None] * b
        seeds = [int(seed) + i for i in range(b)] if np.isscalar(seed) else [int(s) for s in seed]
        if len(seeds) != b:
            raise ValueError(f"seed must be an int or {b} ints, got {len(seeds)}")
        return seeds

    def _draw(
        self, seed: int | Sequence[int] | None, options: Sequence[dict[str, Any] | None] | None,
        mask: np.ndarray | None,
    ) -> tuple[np.ndarray, tuple[np.ndarray, ...] | None]:
        """The copies a reset restarts and their new episodes, drawn from their generators; their clocks restart.

        Arguments as ``BatchedPursuitEvasion.reset``. Returns (the restarted copies' indices (K,), their
        (x0 (K, N, 2), a, b, c (K, M, 2)) stacked, or None for K = 0).
        """
        b = self.num_envs
        if mask is None:
            idx = np.arange(b)
        else:
            mask = np.asarray(mask)
            if mask.shape != (b,) or mask.dtype != bool:
                raise ValueError(f"mask must be None or a ({b},) bool array, got {mask.dtype} {mask.shape}")
            idx = np.flatnonzero(mask)
            if not self._started and idx.size < b:
                raise RuntimeError("reset(mask=...) before the first reset of every copy; call reset() first")
        if options is not None and len(options) != b:
            raise ValueError(f"options must be None or {b} dicts, got {len(options)}")
        if seed is not None:
            seeds = self._seeds(seed)
            for i in idx:  # B generators, one per copy (numpy has no batched Generator)
                self._rngs[i] = np.random.default_rng(seeds[i])
        draws = [reset_options(self.config, self._rngs[i], None if options is None else options[i]) for i in idx]
        self._k[idx] = 0
        self._started = True
        return idx, (tuple(np.stack(d) for d in zip(*draws)) if draws else None)

    def _check_steppable(self) -> None:
        """RuntimeError if a copy has not started or is at tf."""
        done = self._k >= self.config.n_steps
        if not self._started or done.any():
            raise RuntimeError(f"step() called on finished or unstarted episodes (copies "
                               f"{np.flatnonzero(done).tolist()[:10]} at tf); call reset() first")


class BatchedPursuitEvasion(BatchedCopies):
    """B copies of ``PursuitEvasionEnv`` with array-in, array-out steps.

    Copy i has its own ``numpy.random.Generator``; ``reset(seed=s)`` (or ``seed(s)`` before a reset)
    seeds copy i with s + i, so copy i reproduces ``PursuitEvasionEnv.reset(seed=s + i)`` step for step.
    Every copy has its own clock: ``reset(mask=...)`` starts new episodes in some copies while the others
    play on, and copy i truncates ``config.n_steps`` steps after its own reset (copies reset together
    truncate together).

    Args:
        config: the game.
        num_envs: B.
        smooth_infos: also integrate the smooth-indicator parts for the infos when the reward uses
            the hard indicator (as the ParallelEnv always does). False skips them (about half the cost
            of a step); the infos then hold the energy and hard parts only.
        agent_parts: also split each step's hard parts by agent (``core.step_integrals``): the
            infos gain ``agent_energy``, ``agent_sole_coverage`` and ``agent_detect``, (B, N) arrays,
            for per-agent (difference) credit in training.

    Attributes:
        obs_low, obs_high: (D,) float32 per-agent observation bounds (as the ParallelEnv's Box).

    Performance: a step's temporaries are megabytes at B ≈ 1000; glibc's default thresholds return
    them to the OS after every step. ``MALLOC_MMAP_THRESHOLD_=268435456
    MALLOC_TRIM_THRESHOLD_=1073741824`` in the process environment avoids that (about 1.4× faster at
    B = 1024, see ``benchmarks/bench_env.py``).
    """

    def __init__(self, config: PEConfig, num_envs: int, smooth_infos: bool = True, agent_parts: bool = False) -> None:
        super().__init__(config, num_envs, smooth_infos, agent_parts)
        self._x = np.zeros((self.num_envs, config.n_agents, 2))
        self._a: np.ndarray | None = None
        self._world_now: tuple[np.ndarray, ...] | None = None  # the world at the copies' time, until they move on

    @property
    def t(self) -> np.ndarray:
        """(B,) current times in h."""
        return self.config.t0 + self._k * self.config.dt

    @property
    def truncated(self) -> np.ndarray:
        """(B,) bool: copy i has reached tf (its episode is over until it is reset)."""
        return self._k >= self.config.n_steps

    def _now(self) -> float | np.ndarray:
        """The copies' time in h: a scalar while every copy is at the same step (the usual case), else (B,)."""
        return self.config.t0 + self._step_index() * self.config.dt

    def _world(self, t: np.ndarray) -> tuple[np.ndarray, ...]:
        """(ξ (B, M, 2), dξ/dt (B, M, 2), s (..., P, 2), b (..., P, 2)) at time t (a scalar or (B,))."""
        a, b = self._a, self._b
        return (target_positions(a, b, self._c, t), target_velocities(a, b, t), observer_positions(self.config, t),
                boresights(self.config, t))

    @property
    def positions(self) -> np.ndarray:
        """(B, N, 2) agents' positions in km (a copy)."""
        return self._x.copy()

    def privileged(self, i: int) -> PrivilegedInfo:
        """Copy i's privileged information (see ``PursuitEvasionEnv.privileged``)."""
        return PrivilegedInfo(self.config, self._a[i], self._b[i], self._c[i], self._x0[i])

    def reset(
        self, seed: int | Sequence[int] | None = None, options: Sequence[dict[str, Any] | None] | None = None,
        mask: np.ndarray | None = None,
    ) -> np.ndarray:
        """Start a new episode in every copy, or in the copies ``mask`` selects.

        Args:
            seed: None (continue each copy's generator), or as ``seed()`` (an int s: copy i gets s + i;
                or B ints); with ``mask``, only the selected copies are re-seeded.
            options: None or B option dicts, as ``PursuitEvasionEnv.reset`` takes (with ``mask``, the
                selected copies' entries are used).
            mask: None (every copy) or (B,) bool: the copies that start a new episode; the others keep
                their state and clock. The first reset must cover every copy.

        Returns:
            (B, N, D) float32 observations of every copy.
        """
        idx, drawn = self._draw(seed, options, mask)
        if drawn is None:
            return self.observe()
        x0, a, b, c = drawn
        if idx.size == self.num_envs:
            self._x0, self._a, self._b, self._c = x0, a, b, c
            self._x = x0.copy()
        else:
            self._x0[idx], self._a[idx], self._b[idx], self._c[idx], self._x[idx] = x0, a, b, c, x0
        self._world_now = None
        return self.observe()

    def _current_world(self) -> tuple[np.ndarray, ...]:
        """``_world`` at the copies' time, computed once between two steps or resets (observe and state share it)."""
        if self._world_now is None:
            self._world_now = self._world(self._now())
        return self._world_now

    def observe(self) -> np.ndarray:
        """(B, N, D) float32 observations of the current state."""
        return encode_observations(self.config, self.t, self._x, *self._current_world())

    def state(self) -> np.ndarray:
        """(B, S) float32 global states."""
        xi, xi_dot, s, bk = self._current_world()
        return encode_state(self.config, self.t, self._x, xi, xi_dot, 2.0 * self._a, s, bk)

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, dict[str, np.ndarray]]:
        """Advance every copy by one control step.

        Args:
            actions: (B, N, 2) actions in [-1, 1].

        Returns:
            (observations (B, N, D) float32, team rewards (B,), truncated (B,) bool (True for the copies
            now at tf), infos: the step's cost parts as (B,) arrays, as in the ParallelEnv's infos, plus
            the (B, N) per-agent parts with ``agent_parts``).
        """
        self._check_steppable()
        act = check_actions(actions, self.config.n_agents)
        if act.shape[0] != self.num_envs:
            raise ValueError(f"actions must have shape ({self.num_envs}, {self.config.n_agents}, 2), got {act.shape}")
        cfg = self.config
        tq = quadrature_times(cfg, self._now())  # (Q,) shared by every copy, or (B, Q)
        # Targets at (Q, B): the inner loop of the broadcast runs over the batch; then viewed as (B, Q).
        tq_qb = tq[:, None] if tq.ndim == 1 else tq.T
        xi_q = target_positions(self._a, self._b, self._c, tq_qb).transpose(1, 0, 2, 3)
        world = (xi_q, observer_positions(cfg, tq), boresights(cfg, tq))
        self._x, _, parts = advance(cfg, self._x, act, *world, smooth=self.smooth_infos, agents=self.agent_parts)
        self._k += 1
        self._world_now = None
        info = step_info(self.config, parts)
        reward = -info["cost_hard" if self.config.indicator == "hard" else "cost_smooth"]
        return self.observe(), reward, self.truncated, info
