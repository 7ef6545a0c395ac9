"""pe_env as a BenchMARL task: ``PursuitEvasionTask(name="small", config={"scenario": "small"})``.

The class lives in the package (not in a script's ``__main__``), so the ``config.pkl`` BenchMARL writes
beside its checkpoints unpickles from any working directory. It depends on pe_env and BenchMARL only,
so the policy adapter (``baselines.policies.benchmarl``) and the training driver
(``baselines.training.benchmarl``) both build on it. Needs the ``benchmarl`` extra, in its own virtual
env (BenchMARL 1.5 needs torchrl < 0.12; docs/clients.md).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from benchmarl.environments.pettingzoo.common import PettingZooClass
from torchrl.envs import ClipTransform, EnvBase, RewardScaling, Transform
from torchrl.envs.libs.pettingzoo import PettingZooWrapper

import pe_env

__all__ = ["GROUP", "PursuitEvasionTask"]

# TorchRL's PettingZooWrapper puts pe_env's agents (all alike) in one group of this name.
GROUP = "agent"


class PursuitEvasionTask(PettingZooClass):
    """pe_env's ParallelEnv through TorchRL's ``PettingZooWrapper``, with the global state for critics.

    Args (of ``TaskClass``):
        name: a label for BenchMARL's experiment names (e.g. the scenario).
        config: ``pe_env.parallel_env`` arguments: ``scenario`` and any ``PEConfig`` overrides.
        reward_scale: the factor on the team reward the learner sees (> 0; 1 keeps the env's reward).

    Seeds: the k-th game copy an env factory (``get_env_fun``) builds is seeded with ``seed + k`` and
    continues its own generator, so the copies of a run play different games (BenchMARL hands every
    copy the same seed). TorchRL's wrapper spends that seeded reset on building its specs, so a copy's
    first played episode is its generator's second. Actions: the env accepts [-1, 1] only; the env's
    transform clips what the policy sends into that box (an unbounded Normal's samples, a TanhNormal's
    rounding), while the policy's log-probabilities stay those of the unclipped sample, as in SB3 and RLlib.

    Raises:
        TypeError, ValueError: ``config`` is not a valid scenario and overrides, or ``reward_scale`` is not
            positive (checked at once).
    """

    def __init__(self, name: str, config: dict[str, Any], reward_scale: float = 1.0) -> None:
        super().__init__(name=name, config=config)
        if not (reward_scale > 0 and reward_scale < float("inf")):
            raise ValueError(f"reward_scale={reward_scale!r} is invalid; accepted: a finite number > 0")
        self.game = pe_env.make_config(**self.config)
        self.reward_scale = float(reward_scale)

    def get_env_fun(self, num_envs: int, continuous_actions: bool, seed: int | None,
                    device) -> Callable[[], EnvBase]:
        config, copies = dict(self.config), iter(range(1 << 62))

        def make() -> EnvBase:
            copy_seed = None if seed is None else seed + next(copies)
            return PettingZooWrapper(pe_env.parallel_env(**config), return_state=True, seed=copy_seed, device=device)

        return make

    def get_env_transforms(self, env: EnvBase) -> list[Transform]:
        key = (GROUP, "action")
        out: list[Transform] = [ClipTransform(in_keys_inv=[key], out_keys_inv=[key], low=-1.0, high=1.0)]
        if self.reward_scale != 1.0:
            out.append(RewardScaling(loc=0.0, scale=self.reward_scale, in_keys=[(GROUP, "reward")]))
        return out

    def supports_continuous_actions(self) -> bool:
        return True

    def supports_discrete_actions(self) -> bool:
        return False

    def has_state(self) -> bool:
        return True

    def has_render(self, env: EnvBase) -> bool:
        return False

    def max_steps(self, env: EnvBase) -> int:
        return self.game.n_steps

    @staticmethod
    def env_name() -> str:
        return "pe_env"

    def __getstate__(self) -> dict[str, Any]:
        # The config is re-derived on unpickling, so a pickle never carries a stale copy of it.
        return {"name": self.name, "config": self.config, "reward_scale": self.reward_scale}

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__init__(state["name"], state["config"], state.get("reward_scale", 1.0))
