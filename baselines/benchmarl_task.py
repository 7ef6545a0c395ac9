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

import numpy as np
from benchmarl.environments.common import TaskClass
from torchrl.data import Composite
from torchrl.envs import ClipTransform, EnvBase, RewardScaling, Transform

import pe_env
from baselines.policies.features import TARGET_ORDERS, ObservationReader, SlotFeatures
from pe_env.observation import observation_slots, slot_bounds, to_unit_box
from pe_env.torchrl_batched import REWARDS, PursuitEvasionTorchRLEnv

__all__ = ["FEATURE_KEYS", "GROUP", "PursuitEvasionTask", "check_features"]

# The agents' group (all alike). The name TorchRL's PettingZooWrapper gave it, which the task used before it
# was batched: the shipped BenchMARL models' weights are stored under it.
GROUP = "agent"
# SlotFeatures' inputs (baselines.policies.features) that the observations alone give: a step's (agent_ids,
# sort_targets, claims) and, read with the one before it by ObservationReader, the targets' accelerations
# (target_acc). Not the history of the team's own actions (prev_action) nor the residual's base (residual).
FEATURE_KEYS = ("agent_ids", "sort_targets", "claims", "target_acc")
_BOOL_KEYS = ("agent_ids", "claims", "target_acc")


def check_features(features: Any) -> dict[str, Any]:
    """``features`` as a dict of ``FEATURE_KEYS``; ValueError naming what is wrong (the accepted values) otherwise."""
    accepted = (f"a mapping of {list(FEATURE_KEYS)}: agent_ids, claims and target_acc booleans, sort_targets one of "
                f"{list(TARGET_ORDERS)}")
    if features is None:
        return {}
    if not isinstance(features, dict):
        raise ValueError(f"features={features!r} is invalid; accepted: {accepted}")
    # The others (previous action, residual) need the team's own history.
    unknown = sorted(set(features) - set(FEATURE_KEYS))
    bad = [k for k in _BOOL_KEYS if k in features and not isinstance(features[k], bool)]
    if unknown or bad or features.get("sort_targets", "index") not in TARGET_ORDERS:
        raise ValueError(f"features has unknown keys {unknown}" if unknown else f"features={features!r} is invalid"
                         f"; accepted: {accepted}")
    return dict(features)


class PursuitEvasionTask(TaskClass):
    """pe_env as one batched TorchRL env (``pe_env.torchrl_env``), as BenchMARL's VMAS tasks are.

    ``get_env_fun(num_envs, ...)`` returns an env with ``batch_size [num_envs]``, so BenchMARL's collector
    steps every game copy in one numpy call (no ``SerialEnv`` of single games); the global state feeds
    MAPPO's critic.

    Args (of ``TaskClass``):
        name: a label for BenchMARL's experiment names (e.g. the scenario).
        config: ``pe_env.parallel_env`` arguments: ``scenario`` and any ``PEConfig`` overrides.
        reward_scale: the factor on the team reward the learner sees (> 0; 1 keeps the env's reward).
        unit_box: the learner sees the observation and the state mapped onto [-1, 1] from their boxes
            (``PursuitEvasionTorchRLEnv(unit_box=True)``); ``policy_input`` applies the same map for evaluation.
        features: what the policy sees besides the observation, from the observations alone: a mapping of
            ``SlotFeatures``' keys ``FEATURE_KEYS`` (``agent_ids``, ``sort_targets``, ``claims``, and ``target_acc``:
            the targets' accelerations, read from each copy's observation and the one before it by an
            ``ObservationReader``, 0 at a copy's first step), each off unless given; None or {} is the observation as
            the env gives it. Applied before ``unit_box``, in training (each env keeps its own reader, restarted
            per copy where a copy restarts) and in ``policy_input`` alike (given the previous observation, which
            the player's own reader keeps: ``reader``).
        reward: what each agent is paid: "team" (the team reward) or "difference" (its difference reward, as SB3's
            ``reward: difference``; ``PursuitEvasionTorchRLEnv``). J is scored on the team's cost either way.

    Seeds: game copy k of an env built with ``seed`` S plays ``parallel_env(...).reset(seed=S + k)``'s
    episodes, then continues its own generator (BenchMARL would give every copy the same seed). Actions:
    the env accepts [-1, 1] only; the env's transform clips what the policy sends into that box (an
    unbounded Normal's samples, a TanhNormal's rounding), while the policy's log-probabilities stay those
    of the unclipped sample, as in SB3 and RLlib.

    Raises:
        TypeError, ValueError: ``config`` is not a valid scenario and overrides, ``reward_scale`` is not
            positive, or ``features`` holds a key outside ``FEATURE_KEYS`` or a bad value (checked at once).
    """

    def __init__(self, name: str, config: dict[str, Any], reward_scale: float = 1.0, unit_box: bool = False,
                 features: dict[str, Any] | None = None, reward: str = "team") -> None:
        super().__init__(name=name, config=config)
        if not (reward_scale > 0 and reward_scale < float("inf")):
            raise ValueError(f"reward_scale={reward_scale!r} is invalid; accepted: a finite number > 0")
        self.game = pe_env.make_config(**self.config)
        self.reward_scale, self.unit_box = float(reward_scale), bool(unit_box)
        if reward not in REWARDS:
            raise ValueError(f"reward={reward!r} is invalid; accepted: {list(REWARDS)}")
        if reward == "difference" and self.game.indicator != "hard":
            raise ValueError(f"reward='difference' needs indicator='hard', got {self.game.indicator!r}")
        self.reward = reward
        self.features = check_features(features)
        self._slots = None
        if self.features:
            self._slots = SlotFeatures(self.game, **{"agent_ids": False, **self.features})
        low, high = slot_bounds(observation_slots(self.game))
        self._obs_box = (low, high) if self._slots is None else self._slots.bounds(low, high)

    def get_env_fun(self, num_envs: int, continuous_actions: bool, seed: int | None,
                    device) -> Callable[[], EnvBase]:
        game, unit_box, slots, reward = self.game, self.unit_box, self._slots, self.reward
        box = None if slots is None else self._obs_box
        # BenchMARL trains on no infos (it drops the root "info" from its batches; only its csv logs showed their
        # means): none are reported, and the smooth-indicator parts, which double the cost of a step, not computed.
        # A reader per env built (the train and the evaluation envs step copies of their own).
        history = slots is not None and slots.target_acc
        return lambda: PursuitEvasionTorchRLEnv(game, num_envs=num_envs, device=device, seed=seed, group=GROUP,
                                                smooth_infos=False, unit_box=unit_box, infos=False,
                                                features=slots, features_bounds=box, reward=reward,
                                                reader=ObservationReader(game) if history else None)

    def reader(self) -> ObservationReader | None:
        """A fresh reader of the observation stream when the policy's input reads two frames (``target_acc``),
        else None: the env's at training, the player's at play (reset at every episode's start)."""
        return ObservationReader(self.game) if self._slots is not None and self._slots.target_acc else None

    def policy_input(self, obs: np.ndarray, prev_obs: np.ndarray | None = None) -> np.ndarray:
        """The policy's input for (..., N, D) float32 observations of the game and those a step before (None at the
        first step; read only with ``target_acc``, from a ``reader``): as the env hands them to it."""
        if self._slots is not None:
            obs = self._slots(obs, prev_obs=prev_obs)
        return to_unit_box(obs, *self._obs_box) if self.unit_box else obs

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

    def has_render(self, env: EnvBase) -> bool:
        return False

    def max_steps(self, env: EnvBase) -> int:
        return self.game.n_steps

    def group_map(self, env: EnvBase) -> dict[str, list[str]]:
        return {GROUP: [f"agent_{i}" for i in range(self.game.n_agents)]}

    def observation_spec(self, env: EnvBase) -> Composite:
        """The agents' observations, unbatched: ``{GROUP: {"observation": (N, D)}}``."""
        return Composite({GROUP: env.full_observation_spec_unbatched[GROUP].clone()})

    def state_spec(self, env: EnvBase) -> Composite:
        """The global state for centralised critics, unbatched: ``{"state": (S,)}``."""
        return Composite({"state": env.full_observation_spec_unbatched["state"].clone()})

    def info_spec(self, env: EnvBase) -> None:
        return None  # the env reports no infos to BenchMARL (get_env_fun)

    def action_spec(self, env: EnvBase) -> Composite:
        return env.full_action_spec_unbatched

    def action_mask_spec(self, env: EnvBase) -> None:
        return None

    @staticmethod
    def env_name() -> str:
        return "pe_env"

    def __getstate__(self) -> dict[str, Any]:
        # The config is re-derived on unpickling, so a pickle never carries a stale copy of it.
        return {"name": self.name, "config": self.config, "reward_scale": self.reward_scale, "unit_box": self.unit_box,
                "features": self.features, "reward": self.reward}

    def __setstate__(self, state: dict[str, Any]) -> None:
        # Pickles from before a key existed reload with its old behaviour.
        self.__init__(state["name"], state["config"], state.get("reward_scale", 1.0), state.get("unit_box", False),
                      state.get("features"), state.get("reward", "team"))
