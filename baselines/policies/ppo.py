"""The ``ppo`` policy: a PPO model trained by ``train.py``, loaded from its run directory."""

from __future__ import annotations

import json
import pickle
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from baselines.policies.base import Policy, check_trained_game
from baselines.policies.features import ObservationReader, SlotFeatures
from pe_env.batched import BatchedPursuitEvasion
from pe_env.config import PEConfig
from pe_env.observation import state_slots
from pe_env.privileged import PublicInfo

__all__ = ["MODES", "PPOPolicy", "ResidualPPOPolicy", "ResidualStudentPolicy", "StudentPolicy", "TeamActor",
           "batched_hard_j", "critic_width", "load_run", "shipped_model_dir"]

MODES = ("shared", "centralised")


def critic_width(cfg: PEConfig, critic: str) -> int:
    """S, the width of the global state appended to each slot for a ``critic: state`` recipe; 0 for ``own``."""
    return sum(sl.size for sl in state_slots(cfg)) if critic == "state" else 0


def shipped_model_dir(scenario: str, family: str = "") -> Path:
    """Run directory of the model shipped with the package for ``scenario``.

    ``baselines/models/<scenario>`` for plain PPO, ``baselines/models/<family>/<scenario>`` for another family of
    runs (the oracle's students: ``student``).
    """
    root = Path(__file__).resolve().parents[1] / "models"
    return (root / family if family else root) / scenario


class TeamActor:
    """Maps a batch of teams' raw observations to the model's deterministic actions.

    Args:
        model: an SB3 algorithm (or anything with ``predict(obs, deterministic=True)``).
        normalize: the run's observation normaliser (``VecNormalize.normalize_obs``), or None.
        mode: "shared" (one slot per agent) or "centralised" (one slot per team, joint obs/action).
        features: shared mode's map from observations (B, N, D) to slot inputs (B, N, D'), as the
            training VecEnv's ``SlotFeatures``; None for the raw observations.
        critic_dim: S, the width of the global state a centralised critic was trained on
            (``PEVecEnv(critic_state=True)``). Its actor never reads it, so it is fed zeros: the
            actions depend on the agents' own observations only.

    With ``features.prev_action`` (``target_acc``, ``residual``) the actor remembers its last actions
    (observations); ``reset()`` clears them at the start of an episode. With ``features.residual`` the model's
    output is a correction to the observation-only greedy (or greedy-avoid) action (``SlotFeatures.compose``).
    """

    def __init__(self, model, normalize: Callable[[np.ndarray], np.ndarray] | None, mode: str,
                 features: SlotFeatures | None = None, critic_dim: int = 0) -> None:
        if mode not in MODES:
            raise ValueError(f"mode={mode!r} is invalid; accepted: {MODES}")
        self.model, self.normalize, self.mode, self.features = model, normalize, mode, features
        self.critic_dim = int(critic_dim)
        self._prev: np.ndarray | None = None
        self.reader = ObservationReader(features.cfg) if features else None  # the previous observation
        self._assignment: np.ndarray | None = None  # the residual base's assignment (its hysteresis)

    def reset(self) -> None:
        """Forget the previous actions, observations and base assignment (a new episode starts)."""
        self._prev = self._assignment = None
        if self.reader is not None:
            self.reader.reset()

    def _predict(self, x: np.ndarray) -> np.ndarray:
        """The deterministic actions (S, 2) of slot inputs ``x`` (S, D').

        An SB3 policy is called as its ``predict`` does, less the per-call ``set_training_mode`` walk over the
        modules (a third of an evaluation episode's time): the same numbers, as the policies here have no
        dropout or batch norm (``tests/test_ppo.py`` checks the two agree).
        """
        from stable_baselines3.common.policies import BasePolicy

        policy = getattr(self.model, "policy", None)
        if not isinstance(policy, BasePolicy) or policy.training:
            return self.model.predict(x, deterministic=True)[0]
        import torch

        with torch.no_grad():
            return policy._predict(torch.as_tensor(x, device=policy.device), deterministic=True).cpu().numpy()

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        """Actions (B, N, 2) in [-1, 1] for observations (B, N, D) float32."""
        b, n, _ = obs.shape
        base = prev_obs = None
        if self.mode == "shared" and self.features:
            prev_obs = self.reader.read(obs)
            base, self._assignment = self.features.base(obs, prev_obs, self._assignment)
        if self.mode == "shared":
            x = (self.features(obs, self._prev, prev_obs, base) if self.features else obs).reshape(b * n, -1)
            if self.critic_dim:
                x = np.concatenate([x, np.zeros((b * n, self.critic_dim), np.float32)], axis=-1)
        else:
            x = obs.reshape(b, -1)
        if self.normalize is not None:
            x = self.normalize(x)
        act = self._predict(x)
        act = SlotFeatures.compose(np.clip(act.reshape(b, n, 2), -1.0, 1.0), base)
        self._prev = act.astype(np.float32)
        return act


def batched_hard_j(actor: Callable[[np.ndarray], np.ndarray], cfg: PEConfig, seed: int, episodes: int) -> np.ndarray:
    """Hard J of ``actor`` on seeds seed .. seed+episodes−1 (fixed start), all episodes in one batch.

    Copy i of the batched env reproduces ``PursuitEvasionEnv.reset(seed=seed + i)``, so these are the
    episodes ``evaluate.py --seed seed --episodes episodes`` plays.

    Returns:
        (episodes,) hard J, eq. (10).
    """
    env = BatchedPursuitEvasion(cfg, episodes, smooth_infos=False)
    obs = env.reset(seed=seed)
    if isinstance(actor, TeamActor) or callable(getattr(actor, "reset", None)):  # an actor with memory
        actor.reset()
    j = np.zeros(episodes)
    for _ in range(cfg.n_steps):
        obs, _, _, info = env.step(actor(obs))
        j += info["cost_hard"]
    return j


def load_run(run_dir: str | Path, which: str = "best", device: str = "cpu") -> tuple[TeamActor, PEConfig, dict]:
    """Load a ``train.py`` run: model, observation normalisation statistics, config and arguments.

    Args:
        run_dir: the run directory.
        which: "best" (best_model.zip + best_vecnormalize.pkl, chosen on the evaluation seeds) or
            "final" (model.zip + vecnormalize.pkl).
        device: torch device.

    Returns:
        (the actor, the run's config, the run's args dict).
    """
    from stable_baselines3 import PPO

    run = Path(run_dir)
    names = {"best": ("best_model.zip", "best_vecnormalize.pkl"), "final": ("model.zip", "vecnormalize.pkl")}
    if which not in names:
        raise ValueError(f"which={which!r} is invalid; accepted: {sorted(names)}")
    model_file, norm_file = (run / f for f in names[which])
    if not model_file.is_file():
        raise ValueError(f"model={str(run)!r} is not a train.py run directory: {model_file.name} is missing")
    args = _load_file(run / "args.json", lambda p: json.loads(p.read_text()))
    cfg = _load_file(run / "config.json", lambda p: PEConfig(**json.loads(p.read_text())))
    model = _load_file(model_file, lambda p: PPO.load(p, device=device))
    normalize = None
    if norm_file.is_file():
        normalize = _load_file(norm_file, lambda p: pickle.loads(p.read_bytes()).normalize_obs)
    features = SlotFeatures(cfg, args.get("agent_ids", False), args.get("sort_targets", False),
                            args.get("claims", False), args.get("prev_action", False), args.get("target_acc", False),
                            args.get("residual", False))
    return TeamActor(model, normalize, args["mode"], features, critic_width(cfg, args.get("critic", "own"))), cfg, args


def _load_file(path: Path, load: Callable[[Path], Any]) -> Any:
    """``load(path)``; ValueError naming the file when it is missing or damaged."""
    try:
        return load(path)
    except Exception as err:  # a damaged file fails with whatever its reader (zip, pickle, JSON, torch) raises
        raise ValueError(f"{path} cannot be loaded ({type(err).__name__}: {err})") from err


class PPOPolicy(Policy):
    """A trained PPO team policy, deterministic actions.

    Args:
        model: a run directory written by ``train.py``; None loads the model shipped for the
            episode's scenario (``baselines/models/<scenario>``) at the first ``reset``.
        which: "best" or "final" checkpoint of the run (see ``load_run``).
    """

    name = "ppo"
    family = ""  # where the shipped models live (shipped_model_dir)

    def __init__(self, model: str | None = None, which: str = "best") -> None:
        self._run, self._which = model, which
        self._actor: TeamActor | None = None
        self._cfg: PEConfig | None = None
        if model is not None:
            self._load(Path(model))

    def _load(self, run: Path) -> None:
        self._actor, self._cfg, _ = load_run(run, self._which)
        self._run = str(run)

    def check_config(self, config: PEConfig) -> None:
        # Without model=, the model to check is the scenario's shipped one, so load it now rather than at reset.
        if self._actor is None:
            run = shipped_model_dir(config.name, self.family)
            if not run.is_dir():
                shipped = sorted(p.parent.name for p in run.parent.glob("*/best_model.zip"))
                raise ValueError(f"no shipped {self.name} model for scenario {config.name!r}; pass --model RUN_DIR "
                                 f"(model= in Python; shipped: {shipped})")
            self._load(run)
        check_trained_game(self._cfg, config, self._run, shape_only=True)

    def reset(self, info: PublicInfo, seed: int | None = None) -> None:
        self.check_config(info.config)
        check_trained_game(self._cfg, info.config, self._run)
        self._actor.reset()

    def act(self, obs: np.ndarray, t: float) -> np.ndarray:
        if self._actor is None:
            raise RuntimeError("act() called before reset()")
        return self._actor(np.asarray(obs, dtype=np.float32)[None])[0]


class StudentPolicy(PPOPolicy):
    """The oracle's student: PPO kickstarted from ``oracle-fast``'s demonstrations (``train.py --recipe
    kickstart_oracle``, ``baselines.training.imitation``), deterministic actions.

    It acts on the agents' observations only (learned track); the teacher's privileged information reached
    its training through the teacher's actions. Without ``model=`` it plays the model shipped for the episode's
    scenario, ``baselines/models/student/<scenario>`` (one run of the leaderboard entry ``student``).
    """

    name = "student"
    family = "student"


class ResidualPPOPolicy(PPOPolicy):
    """PPO that corrects the observation-only greedy action (``train.py --recipe ppo_residual``), deterministic.

    The model outputs δ and the agents act clip(``greedy-obs``'s action + δ, −1, 1) (``SlotFeatures.compose``);
    it sees the agents' observations only and was trained without a teacher (learned track). Without
    ``model=`` it plays the model shipped for the episode's scenario, ``baselines/models/ppo-residual/<scenario>``
    (one run of the leaderboard entry ``ppo-residual``).
    """

    name = "ppo-residual"
    family = "ppo-residual"


class ResidualStudentPolicy(PPOPolicy):
    """The leaderboard entry ``student-residual``: on each task, the run of the recipe that won on the dev
    seeds, between the oracle's students (kickstarted from ``oracle-fast``'s demonstrations), PPO correcting
    the observation-only greedy action (``ppo_residual_suite``) and PPO correcting ``greedy-avoid-obs``'s action
    (``ppo_residual_avoid``); deterministic. Each model's args.json says which it is, and the actor follows it
    (``load_run``).

    It acts on the agents' observations only (learned track); where a teacher trained it, its privileged
    information reached training through the teacher's actions only. Without ``model=`` it plays the model
    shipped for the episode's scenario, ``baselines/models/student-residual/<scenario>`` (one run of the entry;
    the choice: docs/results.md).
    """

    name = "student-residual"
    family = "student-residual"
