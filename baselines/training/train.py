"""``train.py``: picks the training backend (``--backend``); each one writes the same run directory.

The backends are siblings: ``baselines.training.sb3`` (Stable-Baselines3 PPO, the default),
``baselines.training.rllib`` (RLlib PPO), ``baselines.training.benchmarl`` (BenchMARL's MAPPO or IPPO) and
``baselines.training.apg`` (a policy trained through the game, on the torch env).
They share ``baselines.training.rundir``: the arguments (``TrainArgs``), their checks, the seed sets, the
hyperparameter files and the finish (reference scores, the training curve). RLlib and BenchMARL need
their own virtual envs, so their modules are imported only when picked.
"""

from __future__ import annotations

import json
from pathlib import Path

from baselines.cli import parse_args, run_cli
from baselines.training.rundir import EVAL_SEED, TEST_SEED, TrainArgs, finish_run, recipe_names, resume_backend
from baselines.training.sb3 import build_model, train_sb3

__all__ = ["EVAL_SEED", "TEST_SEED", "TrainArgs", "build_model", "finish_run", "main", "recipe_names", "train"]


def train(args: TrainArgs) -> Path:
    """Train with ``args.backend``, evaluate on the dev seeds and write the run directory; returns its path.

    Raises:
        UsageError: an argument is refused (before any work starts), naming its flag.
    """
    # A resumed run keeps its own backend (its args.json); --backend beside --resume is refused as any other flag.
    backend = resume_backend(args) if args.resume else args.backend
    if backend == "rllib":
        from baselines.training.rllib import train_rllib

        return train_rllib(args)
    if backend == "benchmarl":
        from baselines.training.benchmarl import train_benchmarl

        return train_benchmarl(args)
    if backend == "apg":
        from baselines.training.apg import train_apg

        return train_apg(args)
    return train_sb3(args)


def main(argv: list[str] | None = None) -> None:
    """Entry point of ``train.py``: a refused argument ends in one line on stderr and exit code 2."""
    run_cli("train.py", lambda: _report(train(parse_args(TrainArgs, argv))))


def _report(run_dir: Path) -> None:
    """Print the run directory, the training time and the final and best evaluation J."""
    hist = json.loads((run_dir / "evaluations.json").read_text())
    last = hist["history"][-1] if hist["history"] else None
    msg = f"run directory: {run_dir} ({hist['train_seconds']:.0f} s of training)"
    if last:
        best = min(h["J_mean"] for h in hist["history"])
        msg += f"; final eval J_hard {last['J_mean']:.2f}, best {best:.2f}"
    print(msg)
