"""The ``rllib`` policy: the shared PPO module of a ``train.py --backend rllib`` run, loaded from its run directory.

Needs ``ray[rllib]`` (the ``rllib`` extra, in its own virtual env: it pins an older gymnasium).
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

import numpy as np

from baselines.policies.base import Policy, check_trained_game
from baselines.policies.features import ObservationReader, SlotFeatures
from pe_env.config import PEConfig
from pe_env.observation import observation_slots, observation_unit_map, slot_bounds, to_unit_box, unit_box_bounds
from pe_env.privileged import PublicInfo

__all__ = ["MODULE_ID", "ModuleActor", "RLlibPolicy", "input_bounds", "module_dir", "policy_input", "reader"]

# The one policy every agent maps to (parameter sharing).
MODULE_ID = "shared"
_MODULE_DIRS = {"best": Path("best_module"),
                "final": Path("checkpoint") / "learner_group" / "learner" / "rl_module" / MODULE_ID}


def module_dir(run_dir: str | Path, which: str = "best") -> Path:
    """Where a run keeps its RLModule: "best" (best on the evaluation seeds) or "final" (the algorithm checkpoint's)."""
    if which not in _MODULE_DIRS:
        raise ValueError(f"which={which!r} is invalid; accepted: {sorted(_MODULE_DIRS)}")
    # Absolute: Ray saves and loads through pyarrow's filesystems, which refuse a relative path (pyarrow >= 26).
    return Path(run_dir).resolve() / _MODULE_DIRS[which]


def _slot_features(cfg: PEConfig) -> SlotFeatures:
    """The input with ``target_acc``: the observation, then the targets' accelerations in index order (no other
    slot feature: the RLlib path applies none of SB3's others)."""
    return SlotFeatures(cfg, agent_ids=False, target_acc=True)


def input_bounds(cfg: PEConfig, unit_box: bool, target_acc: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """The (D',) low and high bounds of what the module sees (``policy_input``): its observation space."""
    low, high = slot_bounds(observation_slots(cfg))
    if target_acc:
        low, high = _slot_features(cfg).bounds(low, high)
    return unit_box_bounds(low, high) if unit_box else (low, high)


def policy_input(cfg: PEConfig, unit_box: bool, target_acc: bool = False) -> Callable[..., np.ndarray] | None:
    """What the module sees of (..., N, D) float32 observations: mapped onto [-1, 1] from their box
    (``to_unit_box``) when the run's settings say ``unit_box``; None when it sees them unchanged.

    With ``target_acc`` (the settings' key, from the block's) the observation comes with the targets' accelerations
    (``SlotFeatures(target_acc=True)``, before the unit box), and the map is called as ``f(obs, prev_obs)`` with the
    observations a step before (None at the first step), which an ``ObservationReader`` keeps (``reader``).
    """
    if not target_acc:
        return observation_unit_map(cfg) if unit_box else None
    slots = _slot_features(cfg)
    box = slots.bounds(*slot_bounds(observation_slots(cfg)))

    def seen(obs: np.ndarray, prev_obs: np.ndarray | None = None) -> np.ndarray:
        x = slots(obs, prev_obs=prev_obs)
        return to_unit_box(x, *box) if unit_box else x

    return seen


def reader(cfg: PEConfig, target_acc: bool = False) -> ObservationReader | None:
    """A fresh reader of the observation stream when the module's input reads two frames (``target_acc``), else
    None: the env's (``SeededCopyEnv``) at training, the player's (``ModuleActor``) at play."""
    return ObservationReader(cfg) if target_acc else None


class ModuleActor:
    """Maps a batch of teams' observations to an RLlib module's deterministic actions.

    Args:
        module: a torch RLModule (the run's shared one); every agent's observation goes through it.
        obs_map: the run's ``policy_input`` (None: the module sees the observations unchanged).
        reader: the actor's own ``ObservationReader`` with ``target_acc`` (``reader``): ``obs_map`` then gets each
            call's observations with the ones a call before, and ``reset`` (an episode's start) forgets them.
    """

    def __init__(self, module, obs_map: Callable[..., np.ndarray] | None = None,
                 reader: ObservationReader | None = None) -> None:
        self.module, self.obs_map, self.reader = module, obs_map, reader
        self._dist = module.get_inference_action_dist_cls()

    def reset(self) -> None:
        """A new episode starts for every team: forget the previous observations (the reader's)."""
        if self.reader is not None:
            self.reader.reset()

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        """Actions (B, N, 2) in [-1, 1] for observations (B, N, D) float32."""
        import torch

        if self.reader is not None:
            obs = self.obs_map(obs, self.reader.read(obs))
        elif self.obs_map is not None:
            obs = self.obs_map(obs)
        b, n, d = obs.shape
        with torch.no_grad():
            out = self.module.forward_inference({"obs": torch.as_tensor(obs.reshape(b * n, d), dtype=torch.float32)})
            act = self._dist.from_logits(out["action_dist_inputs"]).to_deterministic().sample().numpy()
        # The Gaussian's mean can leave the box, and the env refuses actions outside [-1, 1].
        return np.clip(act.reshape(b, n, 2), -1.0, 1.0)


class RLlibPolicy(Policy):
    """A PPO team policy trained with RLlib (one module shared by the agents), deterministic actions.

    Args:
        model: a run directory written by ``train.py --backend rllib`` (required: no model is shipped).
        which: "best" or "final" module of the run (see ``module_dir``).

    Raises:
        ValueError: no ``model``, ray[rllib] missing, or not such a run directory.
    """

    name = "rllib"
    track = "learned"

    def __init__(self, model: str | None = None, which: str = "best") -> None:
        if model is None:
            raise ValueError("the rllib policy needs --model RUN_DIR (model= in Python), a train.py --backend "
                             "rllib run directory; none is shipped")
        try:
            from ray.rllib.core.rl_module.rl_module import RLModule
        except ImportError as err:
            raise ValueError(f"the rllib policy needs ray[rllib] ({type(err).__name__}: {err}): run it in the "
                             "virtual env with the rllib extra (docs/rllib.md)") from None
        run = Path(model)
        path = module_dir(run, which)
        if not path.is_dir():
            raise ValueError(f"model={str(run)!r} is not a train.py --backend rllib run directory: "
                             f"{_MODULE_DIRS[which]}/ is missing")
        self._run = str(run)
        self._cfg = PEConfig(**json.loads((run / "config.json").read_text()))
        # Runs before 2026-12-22 have no unit_box setting: their module saw the observations unchanged; runs
        # without target_acc (every run before it existed) see no accelerations.
        settings = json.loads((run / "hyperparams.json").read_text())
        unit_box, target_acc = settings.get("unit_box", False), bool(settings.get("target_acc", False))
        self._actor = ModuleActor(RLModule.from_checkpoint(path), policy_input(self._cfg, unit_box, target_acc),
                                  reader(self._cfg, target_acc))

    def check_config(self, config: PEConfig) -> None:
        check_trained_game(self._cfg, config, self._run, shape_only=True)

    def reset(self, info: PublicInfo, seed: int | None = None) -> None:
        check_trained_game(self._cfg, info.config, self._run)
        self._actor.reset()

    def act(self, obs: np.ndarray, t: float) -> np.ndarray:
        return self._actor(np.asarray(obs, dtype=np.float32)[None])[0]
