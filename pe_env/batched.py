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

__all__ = ["BatchedPursuitEvasion"]


class BatchedPursuitEvasion:
    """B copies of ``PursuitEvasionEnv`` with array-in, array-out steps.

    Copy i has its own ``numpy.random.Generator``; ``reset(seed=s)`` seeds copy i with s + i, so copy
    i reproduces ``PursuitEvasionEnv.reset(seed=s + i)`` step for step. Every copy has the same
    horizon, so all copies truncate together after ``config.n_steps`` steps.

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
        if not isinstance(num_envs, (int, np.integer)) or not 1 <= num_envs <= 1_000_000:
            raise ValueError(f"num_envs={num_envs!r} is invalid; accepted: an integer in [1, 1e6]")
        self.config = config
        self.num_envs = int(num_envs)
        self.smooth_infos = bool(smooth_infos) or config.indicator == "smooth"
        self.agent_parts = bool(agent_parts)
        self.obs_low, self.obs_high = slot_bounds(observation_slots(config))
        self._rngs = [np.random.default_rng() for _ in range(self.num_envs)]
        self._k = 0
        self._x = np.zeros((self.num_envs, config.n_agents, 2))

    @property
    def t(self) -> np.ndarray:
        """(B,) current times in h."""
        return np.full(self.num_envs, self.config.t0 + self._k * self.config.dt)

    def _now(self) -> np.float64:
        return np.float64(self.config.t0 + self._k * self.config.dt)

    def _world(self, t: np.float64) -> tuple[np.ndarray, ...]:
        """(ξ (B, M, 2), dξ/dt (B, M, 2), s (P, 2), b (P, 2)) at the common time t."""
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
        self, seed: int | Sequence[int] | None = None, options: Sequence[dict[str, Any] | None] | None = None
    ) -> np.ndarray:
        """Start a new episode in every copy.

        Args:
            seed: None (continue each copy's generator), an int s (copy i gets s + i) or B ints.
            options: None or B option dicts, as ``PursuitEvasionEnv.reset`` takes.

        Returns:
            (B, N, D) float32 observations.
        """
        b = self.num_envs
        if seed is not None:
            seeds = [int(seed) + i for i in range(b)] if np.isscalar(seed) else [int(s) for s in seed]
            if len(seeds) != b:
                raise ValueError(f"seed must be an int or {b} ints, got {len(seeds)}")
            self._rngs = [np.random.default_rng(s) for s in seeds]
        if options is not None and len(options) != b:
            raise ValueError(f"options must be None or {b} dicts, got {len(options)}")
        draws = [reset_options(self.config, rng, None if options is None else options[i])
                 for i, rng in enumerate(self._rngs)]
        self._x0, self._a, self._b, self._c = (np.stack(d) for d in zip(*draws))
        self._x = self._x0.copy()
        self._k = 0
        return self.observe()

    def observe(self) -> np.ndarray:
        """(B, N, D) float32 observations of the current state."""
        return encode_observations(self.config, self.t, self._x, *self._world(self._now()))

    def state(self) -> np.ndarray:
        """(B, S) float32 global states."""
        xi, xi_dot, s, bk = self._world(self._now())
        return encode_state(self.config, self.t, self._x, xi, xi_dot, 2.0 * self._a, s, bk)

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, bool, dict[str, np.ndarray]]:
        """Advance every copy by one control step.

        Args:
            actions: (B, N, 2) actions in [-1, 1].

        Returns:
            (observations (B, N, D) float32, team rewards (B,), truncated (True at tf for every
            copy), infos: the step's cost parts as (B,) arrays, as in the ParallelEnv's infos, plus
            the (B, N) per-agent parts with ``agent_parts``).
        """
        if self._k >= self.config.n_steps:
            raise RuntimeError("step() called on finished episodes; call reset() first")
        act = check_actions(actions, self.config.n_agents)
        if act.shape[0] != self.num_envs:
            raise ValueError(f"actions must have shape ({self.num_envs}, {self.config.n_agents}, 2), got {act.shape}")
        cfg = self.config
        tq = quadrature_times(cfg, self._now())  # (Q,), shared by every copy
        # Targets at (Q, B): the inner loop of the broadcast runs over the batch; then viewed as (B, Q).
        xi_q = target_positions(self._a, self._b, self._c, tq[:, None]).transpose(1, 0, 2, 3)
        world = (xi_q, observer_positions(cfg, tq), boresights(cfg, tq))
        self._x, _, parts = advance(cfg, self._x, act, *world, smooth=self.smooth_infos, agents=self.agent_parts)
        self._k += 1
        info = step_info(self.config, parts)
        reward = -info["cost_hard" if self.config.indicator == "hard" else "cost_smooth"]
        return self.observe(), reward, self._k >= self.config.n_steps, info
