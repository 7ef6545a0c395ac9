"""The run directory every ``train.py`` backend shares (SB3, RLlib, BenchMARL): the run's arguments, their
checks, the hyperparameter files, and the finish (reference scores on the dev seeds, the training curve).

Seeds: training copy i starts from seed S + i (S = ``--seed``, i < number of copies) and continues its
own generator; the periodic evaluation plays the fixed seeds ``EVAL_SEED`` .. ``EVAL_SEED + E − 1``
(E = ``--eval-episodes``), and reported scores use held-out seeds from ``TEST_SEED`` up, so training,
model selection and testing never share an episode.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
import yaml

from baselines.cli import UsageError, parse_config, prepare_out
from baselines.files import atomic_path, write_atomic
from baselines.leaderboard.suite import load_suite
from baselines.policies.ppo import MODES
from pe_env.config import SCENARIOS, PEConfig

__all__ = ["DEFAULT_HYPERPARAMS", "EVAL_SEED", "RECIPES_KEY", "TEST_SEED", "TrainArgs", "check_device",
           "check_references", "finish_run", "load_hyperparams", "plot_curve", "prepare_run", "recipe_names",
           "reference_scores", "resume_backend", "resumed_args"]

# The default suite's seed sets: training copies draw from ``train``, model selection uses ``dev``.
EVAL_SEED = load_suite().seed_sets["dev"].first
TEST_SEED = load_suite().seed_sets["test"].first
DEFAULT_HYPERPARAMS = Path(__file__).resolve().parent / "hyperparams" / "ppo.yml"
RECIPES_KEY = "recipes"
# Flags --resume accepts besides itself: how the run is shown, not what it computes.
RESUME_FLAGS = ("resume", "progress_bar", "verbose")
# The backends whose runs --resume continues, each from its own resume point.
RESUMABLE = ("sb3", "rllib", "apg")


def recipe_names(path: str | Path | None = None) -> list[str]:
    """The recipes of a hyperparameter file (default: the shipped one), in file order."""
    table = yaml.safe_load((Path(path) if path else DEFAULT_HYPERPARAMS).read_text())
    return list((table or {}).get(RECIPES_KEY, None) or {})


@dataclass
class TrainArgs:
    """Train PPO on a pe_env scenario and write a run directory (model, stats, config, evaluations, curve)."""

    scenario: str = field(default="random", metadata={"help": "scenario name", "choices": sorted(SCENARIOS)})
    mode: str = field(default="shared", metadata={
        "help": "shared: one policy for every agent (one SB3 slot per agent); centralised: one policy for "
                "the team (joint observation and action, Gymnasium wrapper)", "choices": list(MODES)})
    total_timesteps: int | None = field(default=None, metadata={
        "help": "SB3 timesteps (slot-steps: agent-steps in shared mode, team-steps in centralised); "
                "default n_timesteps of the hyperparameter file", "min": 1})
    n_envs: int | None = field(default=None, metadata={
        "help": "number of game copies B (shared mode trains B·N slots); default from the hyperparameter file",
        "min": 1})
    seed: int = field(default=0, metadata={"help": "training seed S: copy i starts from seed S + i", "min": 0})
    device: str = field(default="cpu", metadata={"help": "torch device"})
    hyperparams: str | None = field(default=None, metadata={
        "help": "YAML file of hyperparameters keyed by scenario; default baselines/training/hyperparams/ppo.yml"})
    recipe: str | None = field(default=None, metadata={
        "help": "a recipe of the hyperparameter file's 'recipes' mapping, applied over the scenario's block "
                f"(shipped: {', '.join(recipe_names())})"})
    out: str | None = field(default=None, metadata={
        "help": "run directory (new or empty, or with --overwrite); default runs/ppo_<scenario>_<mode>_seed<S>"})
    overwrite: bool = field(default=False, metadata={"help": "clear a non-empty --out directory first"})
    eval_freq: int = field(default=1_000_000, metadata={
        "help": "evaluate every this many timesteps (0: never)", "min": 0})
    eval_episodes: int = field(default=20, metadata={
        "help": f"evaluation episodes (seeds {EVAL_SEED} upward)", "min": 1})
    checkpoint_freq: int = field(default=5_000_000, metadata={
        "help": "checkpoint every this many timesteps (SB3: checkpoints/ppo_*_steps.zip and the resume point "
                "checkpoints/resume.pt; RLlib: checkpoints/iter_* and checkpoints/resume.pkl; APG: "
                "checkpoints/resume.pt, rounded to whole iterations), which --resume continues from", "min": 1})
    resume: str | None = field(default=None, metadata={
        "help": "RUN_DIR of a killed sb3, rllib or apg run: continue it from its last resume point (model, optimiser, "
                "normalisation, the env copies, RNG states, curriculum, evaluations), ending as if never killed; "
                "the other flags, and the backend, come from RUN_DIR/args.json"})
    config: str | None = field(default=None, metadata={"help": "JSON object of PEConfig overrides"})
    references: str = field(default="greedy,greedy-avoid", metadata={
        "help": "comma-separated policies whose mean J on the evaluation seeds is drawn on the curve ('' for "
                "none); add oracle for its line (about a minute per episode on a 2-core CPU)"})
    ship: bool = field(default=False, metadata={
        "help": "replace the model files in baselines/models/<scenario> (the packaged model) with the run's"})
    progress_bar: bool = field(default=True, metadata={"help": "show SB3's progress bar"})
    verbose: int = field(default=0, metadata={"help": "SB3 verbosity", "choices": [0, 1, 2]})
    backend: str = field(default="sb3", metadata={
        "help": "sb3: Stable-Baselines3 on this machine; rllib: RLlib PPO with one shared policy, on Ray "
                "(needs the rllib extra, in its own virtual env: baselines.training.rllib); benchmarl: BenchMARL's "
                "--algorithm (needs the benchmarl extra, in its own virtual env: baselines.training.benchmarl); apg: "
                "a deterministic shared MLP trained by backpropagating the smooth cost through the torch env "
                "(baselines.training.apg, hyperparams/apg.yml; --total-timesteps in agent-steps, rounded up to "
                "whole iterations)",
        "choices": ["sb3", "rllib", "benchmarl", "apg"]})
    algorithm: str = field(default="mappo", metadata={
        "help": "benchmarl: mappo (centralised critic on the global state) or ippo (each agent's own critic)",
        "choices": ["mappo", "ippo"]})
    num_env_runners: int = field(default=1, metadata={
        "help": "rllib: Ray actors sampling episodes (0: sample in the learner's process)", "min": 0})
    address: str | None = field(default=None, metadata={
        "help": "rllib: Ray cluster to join (e.g. auto, or ray://HOST:10001); default a local Ray on this machine"})

    GROUPS: ClassVar[dict[str, tuple[str, ...]]] = {
        "game and recipe": ("scenario", "mode", "config", "hyperparams", "recipe"),
        "training": ("backend", "total_timesteps", "n_envs", "seed", "device"),
        "evaluation and output": ("out", "overwrite", "resume", "eval_freq", "eval_episodes", "checkpoint_freq",
                                  "references", "ship", "progress_bar", "verbose"),
        "RLlib (--backend rllib)": ("num_env_runners", "address"),
        "BenchMARL (--backend benchmarl)": ("algorithm",),
    }
    EXAMPLES: ClassVar[str] = """
        examples, one per mode:
          python train.py --scenario small --total-timesteps 200000 --eval-freq 50000 --out runs/small
          python train.py --scenario small --mode centralised --total-timesteps 200000 --out runs/small_team
          python train.py --scenario random --recipe mappo --out runs/random_mappo
          python train.py --scenario random --seed 0 --ship   # replaces the packaged baselines/models/random
          python train.py --resume runs/small   # continues a killed run from its last resume point
          python train.py --backend apg --scenario small --out runs/small_apg   # trained through the game
          python train.py --backend rllib --scenario small --total-timesteps 200000 --num-env-runners 2 \\
              --out runs/small_rllib   # in the RLlib virtual env
        """


def load_hyperparams(path: str | Path | None, scenario: str, recipe: str | None = None) -> dict[str, Any]:
    """The hyperparameter block of ``scenario`` from a zoo-style YAML file, with a recipe's keys over it.

    Recipes live under the file's top-level ``recipes`` mapping (name → keys that replace the block's).
    """
    file = Path(path) if path else DEFAULT_HYPERPARAMS
    table = yaml.safe_load(file.read_text())
    if not isinstance(table, dict):
        raise ValueError(f"{file} is not a mapping; accepted: a YAML mapping of scenario names to blocks")
    recipes = table.pop(RECIPES_KEY, None) or {}
    if scenario not in table:
        raise ValueError(f"scenario={scenario!r} has no entry in {file}; accepted: {sorted(table)}")
    if recipe is not None and recipe not in recipes:
        raise ValueError(f"recipe={recipe!r} has no entry under {RECIPES_KEY!r} in {file}; accepted: {sorted(recipes)}")
    return {**table[scenario], **(recipes[recipe] if recipe else {})}


def prepare_run(args: TrainArgs) -> Path:
    """Check ``args`` before any work starts (UsageError naming the flag); the new or cleared run directory."""
    file = args.hyperparams or str(DEFAULT_HYPERPARAMS)
    try:
        hp = load_hyperparams(file, args.scenario, args.recipe)
    except OSError as err:
        raise UsageError(f"--hyperparams={file!r} cannot be read ({err.strerror}); accepted: a YAML file of "
                         "hyperparameter blocks keyed by scenario") from None
    except yaml.YAMLError as err:
        raise UsageError(f"--hyperparams={file!r} is not valid YAML ({' '.join(str(err).split())}); accepted: a "
                         "YAML file of hyperparameter blocks keyed by scenario") from None
    except (ValueError, TypeError) as err:
        flag = f"--recipe={args.recipe!r}" if str(err).startswith("recipe=") else f"--hyperparams={file!r}"
        raise UsageError(f"{flag}: {err}") from None
    parse_config(args.scenario, args.config)
    suite = load_suite()
    n_envs = hp["n_envs"] if args.n_envs is None else args.n_envs
    try:
        suite.check_training_seeds(args.seed, n_envs)
    except ValueError as err:
        raise UsageError(f"--seed={args.seed} with {n_envs} game copies (--n-envs): {err}") from None
    dev = suite.seed_sets["dev"]
    if not 1 <= args.eval_episodes <= dev.last - EVAL_SEED + 1:
        raise UsageError(f"--eval-episodes={args.eval_episodes} is invalid; accepted: an integer in "
                         f"[1, {dev.last - EVAL_SEED + 1}] (the evaluation plays the suite's dev seeds "
                         f"{EVAL_SEED}..{dev.last})")
    check_device(args.device)
    check_references(args.references)
    # Last, so that a refused flag never costs the user the contents of --out.
    return prepare_out(args.out or f"runs/ppo_{args.scenario}_{args.mode}_seed{args.seed}", args.overwrite)


def resume_backend(args: TrainArgs) -> str:
    """The backend of the run that ``--resume`` names, from its args.json; UsageError naming --resume."""
    path = Path(args.resume) / "args.json"
    if not path.is_file():
        raise UsageError(f"--resume={args.resume!r} is not a train.py run directory (no args.json)")
    backend = json.loads(path.read_text()).get("backend", "sb3")
    if backend not in RESUMABLE:
        raise UsageError(f"--resume={args.resume!r} is a --backend {backend} run; accepted: a run of "
                         f"--backend {' or '.join(RESUMABLE)}")
    return backend


def resumed_args(args: TrainArgs, resume_file: Path) -> TrainArgs:
    """The killed run's arguments, from RUN_DIR/args.json, with ``args``' display flags.

    ``resume_file`` is the backend's resume point, relative to the run directory.

    Raises:
        UsageError: naming --resume: other flags given, not a run directory, a finished run or no resume point.
    """
    run_dir = Path(args.resume)
    defaults = TrainArgs()
    extra = [f.name for f in fields(TrainArgs) if f.name not in RESUME_FLAGS
             and getattr(args, f.name) != getattr(defaults, f.name)]
    if extra:
        raise UsageError(f"--resume={args.resume!r} takes the run's own flags from its args.json; accepted: no other "
                         f"flags besides --progress-bar/--verbose (got --{extra[0].replace('_', '-')})")
    if not (run_dir / "args.json").is_file():
        raise UsageError(f"--resume={args.resume!r} is not a train.py run directory (no args.json)")
    ev = run_dir / "evaluations.json"
    if ev.is_file() and "train_seconds" in json.loads(ev.read_text()):
        raise UsageError(f"--resume={args.resume!r} finished already (evaluations.json has its training time)")
    if not (run_dir / resume_file).is_file():
        raise UsageError(f"--resume={args.resume!r} has no resume point {resume_file} (killed before the first "
                         "checkpoint, every --checkpoint-freq timesteps); accepted: a run that reached one")
    saved = json.loads((run_dir / "args.json").read_text())
    resumed = TrainArgs(**{f.name: saved[f.name] for f in fields(TrainArgs) if f.name in saved and
                           f.name not in RESUME_FLAGS})
    resumed.out, resumed.resume = str(run_dir), args.resume
    resumed.progress_bar, resumed.verbose = args.progress_bar, args.verbose
    return resumed


def check_device(device: str) -> None:
    """UsageError naming --device unless ``device`` is a torch device present on this machine."""
    import torch

    try:
        dev = torch.device(device)
    except RuntimeError:
        raise UsageError(f"--device={device!r} is not a torch device; accepted: e.g. cpu, cuda, cuda:0") from None
    try:
        torch.zeros(1, device=dev)  # the one check every backend answers: can a tensor live there
    except (RuntimeError, AssertionError) as err:
        n_cuda = torch.cuda.device_count()
        raise UsageError(f"--device={device!r} is not available on this machine ({' '.join(str(err).split())[:120]}); "
                         f"accepted: cpu{''.join(f', cuda:{i}' for i in range(n_cuda))}") from None
    if dev.type == "meta":
        raise UsageError(f"--device={device!r} holds no data; accepted: a device that computes, e.g. cpu")


def check_references(names: str) -> None:
    """UsageError naming --references unless every comma-separated name is a registered policy that imports."""
    from baselines.evaluation.registry import POLICIES, policy_class

    for name in (n for n in names.split(",") if n):
        if name not in POLICIES:
            raise UsageError(f"--references={names!r} names {name!r}, which is not a registered policy; accepted: "
                             f"comma-separated names from {', '.join(sorted(POLICIES))}, or ''")
        try:
            policy_class(name)
        except ValueError as err:
            raise UsageError(f"--references={names!r}: {err}") from None


def finish_run(run_dir: str | Path, references: list[str]) -> None:
    """Score the reference policies on the run's evaluation seeds and draw ``training_curve.png``.

    Safe to call again on a finished run (e.g. once the oracle is registered): the scores go into
    evaluations.json under "references" and the figure is redrawn.
    """
    run_dir = Path(run_dir)
    ev = json.loads((run_dir / "evaluations.json").read_text())
    args = json.loads((run_dir / "args.json").read_text())
    if not ev["history"]:
        return
    cfg = PEConfig(**json.loads((run_dir / "config.json").read_text()))
    ev["references"] = reference_scores(cfg, references, args["eval_episodes"])
    write_atomic(run_dir / "evaluations.json", json.dumps(ev, indent=2))
    learners = {"rllib": "RLlib PPO", "apg": "APG", "benchmarl": f"BenchMARL {str(args.get('algorithm', '')).upper()}"}
    learner = learners.get(args.get("backend", "sb3"), "PPO")
    plot_curve(ev["history"], ev["references"], run_dir / "training_curve.png",
               f"{learner} ({args['mode']}) on '{args['scenario']}', {args['eval_episodes']} evaluation seeds from "
               f"{EVAL_SEED}", learner)


def reference_scores(cfg: PEConfig, names: list[str], episodes: int) -> dict[str, dict[str, Any]]:
    """Mean hard J of registered reference policies on the evaluation seeds; a note for missing ones.

    On a game that is a task of the default suite a reference plays with the suite's settings for it (the board's
    tuned greedy, the pinned oracle), recorded under "kwargs"; elsewhere with its defaults.
    """
    from baselines.evaluation.registry import POLICIES, make_policy
    from baselines.evaluation.rollout import run_episode

    task = next((t for t in load_suite().tasks.values() if t.config == cfg), None)
    out: dict[str, dict[str, Any]] = {}
    for name in names:
        if name not in POLICIES:
            raise ValueError(f"reference policy {name!r} is not registered; accepted: {sorted(POLICIES)}")
        kwargs = dict(task.reference_kwargs.get(name, {})) if task is not None else {}
        try:
            policy = make_policy(name, **kwargs)
        except ImportError as err:
            out[name] = {"note": f"policy {name!r} could not be loaded ({err}); line skipped"}
            continue
        j = [run_episode(cfg, policy, EVAL_SEED + k)[0].metrics()["J_hard"] for k in range(episodes)]
        out[name] = {"J_mean": float(np.mean(j)), "J": j, "kwargs": kwargs}
    return out


def plot_curve(history: list[dict[str, Any]], refs: dict[str, dict[str, Any]], path: Path, title: str,
               learner: str = "PPO") -> None:
    """Evaluation hard J against timesteps (mean ± std) with the reference policies as horizontal lines."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ts = np.array([h["timesteps"] for h in history], dtype=float)
    mean = np.array([h["J_mean"] for h in history])
    std = np.array([h["J_std"] for h in history])
    fig, ax = plt.subplots(figsize=(6.4, 4.0), dpi=120)
    ax.plot(ts, mean, "o-", ms=3, label=f"{learner} (deterministic)")
    ax.fill_between(ts, mean - std, mean + std, alpha=0.2)
    notes = []
    for (name, ref), color in zip(refs.items(), ("tab:red", "tab:green", "tab:purple", "tab:brown")):
        if "J_mean" in ref:
            ax.axhline(ref["J_mean"], color=color, ls="--", label=f"{name} ({ref['J_mean']:.1f})")
        else:
            notes.append(ref["note"])
    ax.set_xlabel("timesteps (agent-steps)" if "shared" in title else "timesteps")
    ax.set_ylabel("hard J on evaluation seeds (lower is better)")
    ax.set_title(title, fontsize=9)
    if notes:
        ax.text(0.01, 0.01, "\n".join(notes), transform=ax.transAxes, fontsize=7, va="bottom")
    ax.legend(fontsize=8)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp)
    plt.close(fig)
