"""B independent copies of the game stepped as torch tensors on any device, on the same pure core as the numpy env.

Needs torch; ``import pe_env`` does not import it (``pe_env.torch_batched_env(...)`` does, when called).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import torch

from pe_env.batched import BatchedCopies
from pe_env.config import PEConfig
from pe_env.core import advance, boresights, observer_positions, quadrature_times, target_positions, target_velocities
from pe_env.env import check_actions, step_info
from pe_env.observation import encode_observations, encode_state
from pe_env.privileged import PrivilegedInfo

__all__ = ["DTYPES", "TorchBatchedPursuitEvasion"]

DTYPES = (torch.float64, torch.float32)


class TorchBatchedPursuitEvasion(BatchedCopies):
    """B copies of ``PursuitEvasionEnv`` with tensor-in, tensor-out steps on ``device``: ``BatchedPursuitEvasion``'s
    semantics, every equation from ``pe_env.core`` on its torch path.

    Seeds, resets and clocks are ``BatchedPursuitEvasion``'s (``BatchedCopies``): copy i draws its episodes from
    ``numpy.random.default_rng(s + i)`` on the CPU, so with the same seed both envs play the same episodes, and
    copy i reproduces ``PursuitEvasionEnv.reset(seed=s + i)``. Host-to-device copies: the tables of the world
    that does not depend on the copies (times, observers, boresights over ``config.n_steps`` steps, once), each
    reset's drawn episodes, and in each step its (B,) truncation flags and the core's quadrature offsets (Q,); a
    step reads back one number, the largest |action| (the range check).

    In float64 on the CPU every number equals the numpy env's to 1e-9 (``tests/test_batched_torch.py``);
    float32 rounds margins near the sensors' edges, so a hard count can differ there.

    The env does not detach: actions that require grad give observations, infos (``cost_smooth`` among them)
    and positions differentiable through the steps since the last reset (the positions carry the graph on to
    the next step). Step under ``torch.no_grad()`` for plain rollouts.

    Args:
        config: the game.
        num_envs: B, in [1, 1e6].
        device: where the state and every output live (``torch.device`` or its name).
        dtype: ``torch.float64`` (the numpy env's numbers) or ``torch.float32``: the state's, the rewards' and
            the infos' dtype.
        smooth_infos: as ``BatchedPursuitEvasion``.
        agent_parts: as ``BatchedPursuitEvasion``: (B, N) per-agent parts in the infos.

    Attributes:
        obs_low, obs_high: (D,) float32 numpy per-agent observation bounds (as the ParallelEnv's Box).
    """

    def __init__(self, config: PEConfig, num_envs: int, device: torch.device | str = "cpu",
                 dtype: torch.dtype = torch.float64, smooth_infos: bool = True, agent_parts: bool = False) -> None:
        if dtype not in DTYPES:
            raise ValueError(f"dtype={dtype!r} is invalid; accepted: {list(DTYPES)}")
        super().__init__(config, num_envs, smooth_infos, agent_parts)
        self.device, self.dtype = torch.device(device), dtype
        self._x = torch.zeros(self.num_envs, config.n_agents, 2, dtype=dtype, device=self.device)
        self._a: torch.Tensor | None = None
        self._world_now: tuple[torch.Tensor, ...] | None = None  # the world at the copies' time, until they move on
        # The world but the targets does not depend on the copies: tabulated once, at the numpy env's times t0 + k dt.
        tk = config.t0 + config.dt * np.arange(config.n_steps + 1)
        self._tk, self._tq = (self._tensor(u) for u in (tk, quadrature_times(config, tk[:-1])))  # (T+1,), (T, Q)
        self._obs_world = (observer_positions(config, self._tk), boresights(config, self._tk))  # (T+1, P, 2) each
        # (T, Q, P, 2) each, stored quadrature point fastest: the memory order of core's batch-last pairwise
        # differences, so that torch iterates their products with the boresights in that one order (2× faster).
        self._quad_world = tuple(u.permute(0, 2, 3, 1).contiguous().permute(0, 3, 1, 2) for u in
                                 (observer_positions(config, self._tq), boresights(config, self._tq)))

    def _tensor(self, u: np.ndarray) -> torch.Tensor:
        """A numpy array as a tensor of the env's dtype on its device."""
        return torch.as_tensor(u, dtype=self.dtype, device=self.device)

    def _index(self) -> int | torch.Tensor:
        """The copies' step index into the tables: an int in sync (the usual case), else a (B,) tensor."""
        k = self._step_index()
        return k if isinstance(k, int) else torch.as_tensor(k, device=self.device)

    @property
    def t(self) -> torch.Tensor:
        """(B,) current times in h."""
        return self._tensor(self.config.t0 + self._k * self.config.dt)

    @property
    def truncated(self) -> torch.Tensor:
        """(B,) bool: copy i has reached tf (its episode is over until it is reset)."""
        return torch.as_tensor(self._k >= self.config.n_steps, device=self.device)

    @property
    def positions(self) -> torch.Tensor:
        """(B, N, 2) agents' positions in km (a copy)."""
        return self._x.clone()

    def detach(self) -> None:
        """Cut the autograd graph at the current state: what the env returns from now on is differentiable only
        through the actions it gets from now on (truncated backpropagation through time, e.g. short windows)."""
        self._x = self._x.detach()

    def privileged(self, i: int) -> PrivilegedInfo:
        """Copy i's privileged information as numpy arrays (see ``PursuitEvasionEnv.privileged``)."""
        a, b, c, x0 = (u[i].detach().cpu().numpy().astype(float) for u in (self._a, self._b, self._c, self._x0))
        return PrivilegedInfo(self.config, a, b, c, x0)

    def reset(
        self, seed: int | Sequence[int] | None = None, options: Sequence[dict[str, Any] | None] | None = None,
        mask: np.ndarray | torch.Tensor | None = None,
    ) -> torch.Tensor:
        """Start a new episode in every copy, or in the copies ``mask`` selects (``BatchedPursuitEvasion.reset``).

        Args:
            seed, options: as ``BatchedPursuitEvasion.reset``.
            mask: None (every copy) or a (B,) bool array or tensor (on any device): the copies that start anew.

        Returns:
            (B, N, D) float32 observations of every copy, on ``device``.
        """
        if isinstance(mask, torch.Tensor):
            mask = mask.cpu().numpy()
        idx, drawn = self._draw(seed, options, mask)
        if drawn is not None:
            x0, a, b, c = (self._tensor(u) for u in drawn)
            if idx.size == self.num_envs:
                self._x0, self._a, self._b, self._c = x0, a, b, c
                self._x = x0.clone()
            else:  # out of place: the old state may carry an autograd graph
                restart = torch.as_tensor(idx, device=self.device)
                self._x0, self._a, self._b, self._c, self._x = (
                    old.index_copy(0, restart, new) for old, new in
                    ((self._x0, x0), (self._a, a), (self._b, b), (self._c, c), (self._x, x0)))
            self._world_now = None
        return self.observe()

    def _current_world(self) -> tuple[torch.Tensor, ...]:
        """(t (B,) or (), ξ (B, M, 2), dξ/dt (B, M, 2), s, b ((B,) or (), P, 2)) at the copies' time, once per step."""
        if self._world_now is None:
            k = self._index()
            t = self._tk[k]
            a, b = self._a, self._b
            self._world_now = (t, target_positions(a, b, self._c, t), target_velocities(a, b, t),
                               *(u[k] for u in self._obs_world))
        return self._world_now

    def observe(self) -> torch.Tensor:
        """(B, N, D) float32 observations of the current state."""
        t, *world = self._current_world()
        return encode_observations(self.config, t, self._x, *world)

    def state(self) -> torch.Tensor:
        """(B, S) float32 global states."""
        t, xi, xi_dot, s, bk = self._current_world()
        return encode_state(self.config, t, self._x, xi, xi_dot, 2.0 * self._a, s, bk)

    def step(self, actions: torch.Tensor | np.ndarray) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor,
                                                                 dict[str, torch.Tensor]]:
        """Advance every copy by one control step.

        Args:
            actions: (B, N, 2) actions in [-1, 1], a tensor (any device and floating dtype) or an array.

        Returns:
            (observations (B, N, D) float32, team rewards (B,), truncated (B,) bool (True for the copies now
            at tf), infos: the step's cost parts as (B,) tensors, as in the ParallelEnv's infos, plus the (B, N)
            per-agent parts with ``agent_parts``); all on ``device``, rewards and infos in ``dtype``.
        """
        self._check_steppable()
        act = check_actions(torch.as_tensor(actions, device=self.device).to(self.dtype), self.config.n_agents)
        if act.shape[0] != self.num_envs:
            raise ValueError(f"actions must have shape ({self.num_envs}, {self.config.n_agents}, 2), got "
                             f"{tuple(act.shape)}")
        k = self._index()
        tq = self._tq[k]  # (Q,) shared by every copy, or (B, Q)
        xi_q = target_positions(self._a[:, None], self._b[:, None], self._c[:, None], tq)  # (B, Q, M, 2)
        world = (xi_q, *(u[k] for u in self._quad_world))
        self._x, _, parts = advance(self.config, self._x, act, *world, smooth=self.smooth_infos,
                                    agents=self.agent_parts)
        self._k += 1
        self._world_now = None
        info = step_info(self.config, parts)
        reward = -info["cost_hard" if self.config.indicator == "hard" else "cost_smooth"]
        return self.observe(), reward, self.truncated, info
