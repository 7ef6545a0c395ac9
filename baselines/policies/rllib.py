"""The ``rllib`` policy: the shared PPO module of a ``train.py --backend rllib`` run, loaded from its run directory.

Needs ``ray[rllib]`` (the ``rllib`` extra, in its own virtual env: it pins an older gymnasium).
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

import numpy as np

from baselines.policies.base import Policy, check_trained_game
from pe_env.config import PEConfig
from pe_env.observation import observation_unit_map
from pe_env.privileged import PublicInfo

__all__ = ["MODULE_ID", "ModuleActor", "RLlibPolicy", "module_dir", "policy_input"]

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


def policy_input(cfg: PEConfig, unit_box: bool) -> Callable[[np.ndarray], np.ndarray] | None:
    """What the module sees of (..., N, D) float32 observations: mapped onto [-1, 1] from their box
    (``to_unit_box``) when the run's settings say ``unit_box``; None when it sees them unchanged."""
    return observation_unit_map(cfg) if unit_box else None


class ModuleActor:
    """Maps a batch of teams' observations to an RLlib module's deterministic actions.

    Args:
        module: a torch RLModule (the run's shared one); every agent's observation goes through it.
        obs_map: the run's ``policy_input`` (None: the module sees the observations unchanged).
    """

    def __init__(self, module, obs_map: Callable[[np.ndarray], np.ndarray] | None = None) -> None:
        self.module, self.obs_map = module, obs_map
        self._dist = module.get_inference_action_dist_cls()

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        """Actions (B, N, 2) in [-1, 1] for observations (B, N, D) float32."""
        import torch

        if self.obs_map is not None:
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
        # Runs before 2026-12-22 have no unit_box setting: their module saw the observations unchanged.
        unit_box = json.loads((run / "hyperparams.json").read_text()).get("unit_box", False)
        self._actor = ModuleActor(RLModule.from_checkpoint(path), policy_input(self._cfg, unit_box))

    def check_config(self, config: PEConfig) -> None:
        check_trained_game(self._cfg, config, self._run, shape_only=True)

    def reset(self, info: PublicInfo, seed: int | None = None) -> None:
        check_trained_game(self._cfg, info.config, self._run)

    def act(self, obs: np.ndarray, t: float) -> np.ndarray:
        return self._actor(np.asarray(obs, dtype=np.float32)[None])[0]
