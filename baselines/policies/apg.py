"""The ``apg`` policy: a deterministic shared MLP trained through the game (``train.py --backend apg``).

The net (``ActorNet``) maps every agent's ``SlotFeatures`` input to its action; ``APGActor`` runs it on the
observations of B teams (``ObservationReader`` keeps the frame before, for the read-back accelerations), and
``APGPolicy`` plays a run directory through the ``Policy`` interface. Training: ``baselines.training.apg``.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import torch

from baselines.policies.base import Policy, check_trained_game
from baselines.policies.features import ObservationReader, SlotFeatures
from pe_env.config import PEConfig
from pe_env.privileged import PublicInfo

__all__ = ["FEATURE_KEYS", "MODEL_FILES", "APGActor", "APGPolicy", "ActorNet", "load_apg_run", "make_features"]

# The SlotFeatures settings an APG run stores (its args.json) and its policy rebuilds.
FEATURE_KEYS = ("agent_ids", "sort_targets", "claims", "target_acc")
MODEL_FILES = {"best": "best_model.pt", "final": "model.pt"}


def make_features(cfg: PEConfig, settings: dict[str, Any]) -> SlotFeatures:
    """The ``SlotFeatures`` of a run's feature settings (``FEATURE_KEYS``; absent keys take their defaults)."""
    return SlotFeatures(cfg, bool(settings.get("agent_ids", True)), settings.get("sort_targets", "index"),
                        bool(settings.get("claims", False)), target_acc=bool(settings.get("target_acc", False)))


class ActorNet(torch.nn.Module):
    """A deterministic MLP from one agent's input to its action, shared by every agent.

    a = tanh(W_out h_depth + b_out), h_k = tanh(W_k h_{k−1} + b_k), h_0 = clip((x − shift) / scale, −clip, clip):
    the input is mapped to about [−1, 1] (by the input's bounds, or a warm start's normalisation statistics), and
    every action lies in [−1, 1] by construction, so the env never refuses one and its gradient never vanishes at
    a clip.

    Args:
        in_dim: D', the width of the ``SlotFeatures`` input.
        width: hidden units per layer.
        depth: hidden layers, ≥ 1.
        shift, scale: (D',) input shift and scale (scale > 0), in the input's units.
        clip: bound of the normalised input.

    Shapes: ``forward`` maps (..., D') to (..., 2).
    """

    def __init__(self, in_dim: int, width: int, depth: int, shift: np.ndarray, scale: np.ndarray,
                 clip: float = 10.0) -> None:
        super().__init__()
        self.in_dim, self.width, self.depth, self.clip = int(in_dim), int(width), int(depth), float(clip)
        self.register_buffer("shift", torch.as_tensor(np.asarray(shift, np.float32)))
        self.register_buffer("scale", torch.as_tensor(np.asarray(scale, np.float32)))
        layers: list[torch.nn.Module] = []
        for k in range(self.depth):
            layers += [torch.nn.Linear(self.in_dim if k == 0 else self.width, self.width), torch.nn.Tanh()]
        self.body = torch.nn.Sequential(*layers)
        self.head = torch.nn.Linear(self.width, 2)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(..., D') inputs → (..., 2) actions in [−1, 1]."""
        h = torch.clamp((x - self.shift) / self.scale, -self.clip, self.clip)
        return torch.tanh(self.head(self.body(h)))

    def spec(self) -> dict[str, Any]:
        """The constructor's sizes (with ``state_dict()``, what rebuilds the net)."""
        return {"in_dim": self.in_dim, "width": self.width, "depth": self.depth, "clip": self.clip}

    @classmethod
    def from_saved(cls, saved: dict[str, Any]) -> ActorNet:
        """The net of a saved ``{"spec": ..., "state_dict": ...}`` (``baselines.training.apg``'s model files)."""
        sd = saved["state_dict"]
        net = cls(**saved["spec"], shift=sd["shift"].numpy(), scale=sd["scale"].numpy())
        net.load_state_dict(sd)
        return net


class APGActor:
    """B teams' raw observations → the net's actions, through ``ObservationReader`` and ``SlotFeatures``.

    It reads the observations only: the read-back accelerations come from the frame before, which ``reset()``
    forgets at an episode's start.

    Args:
        net: the shared actor.
        features: the map from observations (B, N, D) and the frame before to inputs (B, N, D').
    """

    def __init__(self, net: ActorNet, features: SlotFeatures) -> None:
        self.net, self.features = net, features
        self.reader = ObservationReader(features.cfg)

    def reset(self) -> None:
        """A new episode starts for every team."""
        self.reader.reset()

    def inputs(self, obs: np.ndarray) -> np.ndarray:
        """(B, N, D) float32 observations of this step → (B, N, D') float32 inputs (the frame before remembered)."""
        return self.features(obs, prev_obs=self.reader.read(obs))

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        """Actions (B, N, 2) in [−1, 1] for observations (B, N, D) float32."""
        x = torch.as_tensor(self.inputs(np.asarray(obs, np.float32)))
        with torch.no_grad():
            return self.net(x.to(self.net.shift.device)).double().cpu().numpy()


def load_apg_run(run_dir: str | Path, which: str = "best") -> tuple[APGActor, PEConfig, dict[str, Any]]:
    """Load a ``train.py --backend apg`` run: (its actor on the CPU, its game, its args.json).

    Args:
        run_dir: the run directory.
        which: "best" (``best_model.pt``, chosen on the dev seeds) or "final" (``model.pt``).

    Raises:
        ValueError: ``which`` unknown, or the directory is not an APG run (naming the missing or damaged file).
    """
    if which not in MODEL_FILES:
        raise ValueError(f"which={which!r} is invalid; accepted: {sorted(MODEL_FILES)}")
    run = Path(run_dir)
    path = run / MODEL_FILES[which]
    if not path.is_file():
        raise ValueError(f"model={str(run)!r} is not a train.py --backend apg run directory: {path.name} is missing")
    try:
        args = json.loads((run / "args.json").read_text())
        cfg = PEConfig(**json.loads((run / "config.json").read_text()))
        net = ActorNet.from_saved(torch.load(path, map_location="cpu", weights_only=True))
    except Exception as err:  # a damaged file fails with whatever its reader (JSON, torch) raises
        raise ValueError(f"{run} cannot be loaded ({type(err).__name__}: {err})") from err
    net.eval()
    return APGActor(net, make_features(cfg, args)), cfg, args


class APGPolicy(Policy):
    """A team policy trained by backpropagating the smooth cost (27)–(30) through the game; deterministic.

    It acts on the agents' observations only (learned track): every agent's input is its observation with the
    run's ``SlotFeatures`` (optionally the targets' accelerations read back from the frame before).

    Args:
        model: a run directory written by ``train.py --backend apg`` (required: no model is shipped).
        which: "best" or "final" model of the run (``load_apg_run``).

    Raises:
        ValueError: no ``model``, or not such a run directory.
    """

    name = "apg"
    track = "learned"
    uses_privileged_info = False

    def __init__(self, model: str | None = None, which: str = "best") -> None:
        if model is None:
            raise ValueError("the apg policy needs --model RUN_DIR (model= in Python), a train.py --backend apg run "
                             "directory; none is shipped")
        self._run = str(model)
        self._actor, self._cfg, _ = load_apg_run(model, which)

    def check_config(self, config: PEConfig) -> None:
        check_trained_game(self._cfg, config, self._run, shape_only=True)

    def reset(self, info: PublicInfo, seed: int | None = None) -> None:
        check_trained_game(self._cfg, info.config, self._run)
        self._actor.reset()

    def act(self, obs: np.ndarray, t: float) -> np.ndarray:
        return self._actor(np.asarray(obs, dtype=np.float32)[None])[0]
