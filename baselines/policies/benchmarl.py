"""The ``benchmarl`` policy: a BenchMARL experiment's actor (MAPPO, IPPO, ...) on pe_env, deterministic actions.

``--model`` is a BenchMARL experiment folder (the one holding ``config.pkl`` and ``checkpoints/``), or a
folder holding exactly one (a ``train.py --backend benchmarl`` run directory, or a ``save_folder``).
Needs the ``benchmarl`` extra, in its own virtual env (docs/clients.md).
"""

from __future__ import annotations

import json
import re
import tempfile
from collections.abc import Callable
from pathlib import Path

import numpy as np

from baselines.policies.base import Policy, check_trained_game
from pe_env.config import PEConfig
from pe_env.privileged import PublicInfo

__all__ = ["BEST_CHECKPOINT", "BenchmarlActor", "BenchmarlPolicy", "checkpoint_file", "experiment_dir",
           "load_experiment"]

# Written by train.py --backend benchmarl: the checkpoint best on the evaluation seeds.
BEST_CHECKPOINT = "best.pt"
_PERIODIC = re.compile(r"checkpoint_(\d+)\.pt")


def experiment_dir(path: str | Path) -> Path:
    """The BenchMARL experiment folder ``path`` is, or the only one it holds.

    Raises:
        ValueError: none, or several, found.
    """
    root = Path(path)
    if (root / "config.pkl").is_file():
        return root
    found = sorted(p.parent for p in root.glob("*/config.pkl"))
    if len(found) != 1:
        raise ValueError(f"model={str(root)!r} is not a BenchMARL experiment folder: it holds {len(found)} folders "
                         "with a config.pkl; accepted: an experiment folder, or a folder holding exactly one")
    return found[0]


def checkpoint_file(experiment: Path, which: str = "best") -> Path:
    """The checkpoint to load: "best" (``checkpoints/best.pt``, else the last one), or "final" (the last one).

    "The last one" is the ``checkpoint_<frames>.pt`` with the most frames (BenchMARL's own naming).

    Raises:
        ValueError: ``which`` unknown, or the experiment has no such checkpoint.
    """
    if which not in ("best", "final"):
        raise ValueError(f"which={which!r} is invalid; accepted: ['best', 'final']")
    folder = experiment / "checkpoints"
    if which == "best" and (folder / BEST_CHECKPOINT).is_file():
        return folder / BEST_CHECKPOINT
    periodic = sorted((int(m.group(1)), p) for p in folder.glob("checkpoint_*.pt")
                      if (m := _PERIODIC.fullmatch(p.name)))
    if not periodic:
        raise ValueError(f"model={str(experiment)!r} has no checkpoint: {folder} holds no {BEST_CHECKPOINT} or "
                         "checkpoint_<frames>.pt; set ExperimentConfig.checkpoint_interval or checkpoint_at_end")
    return periodic[-1][1]


def load_experiment(checkpoint: Path):
    """BenchMARL's experiment from ``checkpoint``, built in a scratch folder so the run's files stay untouched.

    BenchMARL writes ``config.pkl`` and its logs into the experiment folder whenever it builds one; the
    patch points that at a temporary folder, with no loggers and no evaluation.
    """
    from benchmarl.experiment import Experiment

    with tempfile.TemporaryDirectory(prefix="benchmarl-load-") as scratch:
        return Experiment.reload_from_file(str(checkpoint), experiment_patch={
            "save_folder": scratch, "loggers": [], "create_json": False, "evaluation": False,
            "restore_map_location": "cpu", "sampling_device": "cpu", "train_device": "cpu", "buffer_device": "cpu"})


class BenchmarlActor:
    """Maps a batch of teams' observations to a BenchMARL policy's deterministic actions.

    Args:
        policy: the experiment's policy (``Experiment.policy``), a TensorDict module reading
            ``(group, "observation")`` and writing ``(group, "action")``.
        group: the agent group (pe_env's agents are one group).
        policy_input: maps the game's observations to the policy's input, as the task's env does
            (``PursuitEvasionTask.policy_input``); None passes them unchanged.
        reader: the actor's own ``ObservationReader`` when the input reads two frames (``PursuitEvasionTask.reader``,
            ``target_acc``): ``policy_input`` then gets each call's observations with the ones a call before, and
            ``reset`` (an episode's start) forgets them. None: each call's observations alone.
    """

    def __init__(self, policy, group: str, policy_input: Callable[..., np.ndarray] | None = None,
                 reader=None) -> None:
        self.policy, self.group, self.policy_input, self.reader = policy, group, policy_input, reader

    def reset(self) -> None:
        """A new episode starts for every team: forget the previous observations (the reader's)."""
        if self.reader is not None:
            self.reader.reset()

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        """Actions (B, N, 2) in [-1, 1] for observations (B, N, D) float32."""
        import torch
        from tensordict import TensorDict
        from torchrl.envs.utils import ExplorationType, set_exploration_type

        b = obs.shape[0]
        if self.reader is not None:
            obs = self.policy_input(obs, self.reader.read(obs))
        elif self.policy_input is not None:
            obs = self.policy_input(obs)
        td = TensorDict({self.group: TensorDict({"observation": torch.as_tensor(obs, dtype=torch.float32)},
                                                batch_size=obs.shape[:2])}, batch_size=[b])
        with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
            act = self.policy(td).get((self.group, "action")).numpy()
        if not np.isfinite(act).all():
            raise ValueError("the BenchMARL policy produced non-finite actions (its weights hold NaN: training "
                             "diverged); the env accepts finite actions only")
        # The Gaussian's mean can leave the box, and the env refuses actions outside [-1, 1].
        return np.clip(act, -1.0, 1.0)


class BenchmarlPolicy(Policy):
    """A team policy trained with BenchMARL (e.g. MAPPO or IPPO; one group, shared or not), deterministic actions.

    Args:
        model: a BenchMARL experiment folder, or a folder holding exactly one (see ``experiment_dir``).
        which: "best" or "final" checkpoint (see ``checkpoint_file``).

    Raises:
        ValueError: no ``model``, benchmarl missing, no experiment or checkpoint, or a task that is not pe_env's.
    """

    name = "benchmarl"
    track = "learned"

    def __init__(self, model: str | None = None, which: str = "best") -> None:
        if model is None:
            raise ValueError("the benchmarl policy needs --model RUN_DIR (model= in Python), a BenchMARL experiment "
                             "folder; none is shipped")
        try:
            from baselines.benchmarl_task import GROUP, PursuitEvasionTask
        except ImportError as err:
            raise ValueError(f"the benchmarl policy needs benchmarl ({type(err).__name__}: {err}): run it in the "
                             "virtual env with the benchmarl extra (docs/clients.md)") from None
        import torch

        torch.set_num_threads(1)
        folder = experiment_dir(model)
        experiment = load_experiment(checkpoint_file(folder, which))
        if not isinstance(experiment.task, PursuitEvasionTask):
            raise ValueError(f"model={model!r} was trained on {experiment.task!r}; accepted: a "
                             "baselines.benchmarl_task.PursuitEvasionTask experiment")
        self._run = str(model)
        self._cfg: PEConfig = experiment.task.game
        run_config = Path(model) / "config.json"
        if run_config.is_file():  # a train.py run: its config.json is the game it trained on, as for ppo and rllib
            self._cfg = PEConfig(**json.loads(run_config.read_text()))
        # With target_acc the actor keeps its own reader of the episode's observations, reset with the episode.
        self._actor = BenchmarlActor(experiment.policy, GROUP, experiment.task.policy_input, experiment.task.reader())

    def check_config(self, config: PEConfig) -> None:
        check_trained_game(self._cfg, config, self._run, shape_only=True)

    def reset(self, info: PublicInfo, seed: int | None = None) -> None:
        check_trained_game(self._cfg, info.config, self._run)
        self._actor.reset()

    def act(self, obs: np.ndarray, t: float) -> np.ndarray:
        return self._actor(np.asarray(obs, dtype=np.float32)[None])[0]
