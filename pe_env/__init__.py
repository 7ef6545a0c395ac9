"""pe_env: multi-agent pursuit-evasion surveillance games as PettingZoo environments."""

from __future__ import annotations

from typing import Any

import gymnasium
from pettingzoo.utils.conversions import parallel_to_aec

from pe_env.batched import BatchedPursuitEvasion
from pe_env.config import SCENARIOS, PEConfig, make_config
from pe_env.env import ENV_VERSION, PursuitEvasionEnv
from pe_env.privileged import PrivilegedInfo

__all__ = [
    "ENV_VERSION",
    "SCENARIOS",
    "BatchedPursuitEvasion",
    "PEConfig",
    "PrivilegedInfo",
    "PursuitEvasionEnv",
    "env",
    "make_config",
    "parallel_env",
    "torch_batched_env",
    "torchrl_env",
]
__version__ = "0.1.0"

GYM_ID = f"pe_env/PursuitEvasion-v{ENV_VERSION}"


def parallel_env(scenario: str = "paper", render_mode: str | None = None, **overrides: Any) -> PursuitEvasionEnv:
    """The game as a PettingZoo ParallelEnv; see ``PursuitEvasionEnv`` for the spec sheet.

    Args:
        scenario: a name in ``SCENARIOS``.
        render_mode: None or "rgb_array".
        **overrides: ``PEConfig`` fields; unknown keys raise TypeError, bad values ValueError.
    """
    return PursuitEvasionEnv(make_config(scenario, **overrides), render_mode=render_mode)


def torch_batched_env(scenario: str = "paper", num_envs: int = 1, device: Any = "cpu", dtype: Any = None,
                      **overrides: Any):
    """B copies of the game stepped as torch tensors on ``device`` (``batched_torch.TorchBatchedPursuitEvasion``).

    Needs torch; imported here, on the call, so that ``import pe_env`` never loads it. ``dtype``: None
    (``torch.float64``, the numpy env's numbers) or ``torch.float32``. With the same seed it plays
    ``BatchedPursuitEvasion(make_config(scenario, **overrides), num_envs)``'s episodes.
    """
    import torch

    from pe_env.batched_torch import TorchBatchedPursuitEvasion

    return TorchBatchedPursuitEvasion(make_config(scenario, **overrides), num_envs, device=device,
                                      dtype=torch.float64 if dtype is None else dtype)


def torchrl_env(scenario: str = "paper", num_envs: int = 1, device: Any = "cpu", seed: int | None = None,
                backend: str = "numpy", **overrides: Any):
    """The game as a batched TorchRL env, ``batch_size [num_envs]`` (``torchrl_batched.PursuitEvasionTorchRLEnv``).

    Needs torchrl (the ``torchrl`` extra); imported here, on the call, so that ``import pe_env`` never loads
    torch. Copy i of ``seed`` s plays ``parallel_env(scenario, **overrides).reset(seed=s + i)``'s episodes.
    ``backend="torch"`` steps the game as tensors on ``device`` (``torch_batched_env``), "numpy" on the CPU.
    """
    from pe_env.torchrl_batched import PursuitEvasionTorchRLEnv

    return PursuitEvasionTorchRLEnv(make_config(scenario, **overrides), num_envs=num_envs, device=device, seed=seed,
                                    backend=backend)


def env(scenario: str = "paper", render_mode: str | None = None, **overrides: Any):
    """The game in PettingZoo's AEC form (``parallel_to_aec`` of ``parallel_env``)."""
    return parallel_to_aec(parallel_env(scenario, render_mode=render_mode, **overrides))


if GYM_ID not in gymnasium.registry:
    gymnasium.register(id=GYM_ID, entry_point="pe_env.gym_wrapper:JointPursuitEvasionEnv",
                       max_episode_steps=None)
