"""``train.py``: PPO (Stable-Baselines3) on pe_env in the rl-baselines3-zoo style.

Seeds: training copy i starts from seed S + i (S = ``--seed``, i < number of copies) and continues its
own generator; the periodic evaluation plays the fixed seeds ``EVAL_SEED`` .. ``EVAL_SEED + E − 1``
(E = ``--eval-episodes``), and reported scores use held-out seeds from ``TEST_SEED`` up, so training,
model selection and testing never share an episode.
"""

from __future__ import annotations

import json
import shutil
import time
import warnings
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from baselines.cli import UsageError, parse_args, parse_config, prepare_out, run_cli
from baselines.leaderboard.suite import load_suite
from baselines.policies.ppo import MODES, TeamActor, batched_hard_j, critic_width, shipped_model_dir
from baselines.training.sb3_vec_env import SlotFeatures
from pe_env.config import SCENARIOS, PEConfig

__all__ = ["EVAL_SEED", "TEST_SEED", "TrainArgs", "build_model", "finish_run", "main", "recipe_names", "train"]

# The default suite's seed sets: training copies draw from ``train``, model selection uses ``dev``.
EVAL_SEED = load_suite().seed_sets["dev"].first
TEST_SEED = load_suite().seed_sets["test"].first
SHIPPED_FILES = ("best_model.zip", "best_vecnormalize.pkl", "config.json", "args.json", "hyperparams.json",
                 "evaluations.json", "training_curve.png")
DEFAULT_HYPERPARAMS = Path(__file__).resolve().parent / "hyperparams" / "ppo.yml"
# Keys of a hyperparameter block that are not PPO's own arguments.
_ENV_KEYS = ("n_envs", "n_timesteps", "policy", "normalize", "agent_ids", "sort_targets", "claims", "reward", "bc",
             "prev_action", "critic", "curriculum")
CRITICS = ("own", "state")
RECIPES_KEY = "recipes"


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
        "help": "checkpoint every this many timesteps", "min": 1})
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
                "(needs the rllib extra, in its own virtual env: baselines.training.rllib)",
        "choices": ["sb3", "rllib"]})
    num_env_runners: int = field(default=1, metadata={
        "help": "rllib: Ray actors sampling episodes (0: sample in the learner's process)", "min": 0})
    address: str | None = field(default=None, metadata={
        "help": "rllib: Ray cluster to join (e.g. auto, or ray://HOST:10001); default a local Ray on this machine"})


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


def _schedule(value: Any) -> Any:
    """A float, or "lin_X": linear decay from X to 0 over training (the zoo's notation)."""
    if isinstance(value, str) and value.startswith("lin_"):
        start = float(value[4:])
        return lambda progress_remaining: progress_remaining * start
    return float(value)


def _policy_kwargs(raw: dict[str, Any] | None) -> dict[str, Any]:
    import torch

    kwargs = dict(raw or {})
    if "activation_fn" in kwargs:
        acts = {"tanh": torch.nn.Tanh, "relu": torch.nn.ReLU, "elu": torch.nn.ELU}
        name = kwargs["activation_fn"]
        if name not in acts:
            raise ValueError(f"activation_fn={name!r} is invalid; accepted: {sorted(acts)}")
        kwargs["activation_fn"] = acts[name]
    return kwargs


def make_train_env(cfg: PEConfig, mode: str, n_envs: int, seed: int, features: SlotFeatures,
                   norm: dict[str, Any], gamma: float, reward: str = "team", critic_state: bool = False):
    """The training VecEnv (B copies, seeds S + i), wrapped in VecNormalize.

    ``reward`` and ``critic_state`` (each slot's input ends with its copy's global state) as ``PEVecEnv``'s.
    """
    from stable_baselines3.common.vec_env import VecNormalize

    if mode == "shared":
        from baselines.training.sb3_vec_env import PEVecEnv

        venv = PEVecEnv(cfg, n_envs, agent_ids=features.agent_ids, sort_targets=features.sort_targets,
                        claims=features.claims, reward=reward, prev_action=features.prev_action,
                        critic_state=critic_state)
    else:
        if reward != "team" or critic_state or features.prev_action:
            raise ValueError(f"reward={reward!r}, critic_state={critic_state}, prev_action={features.prev_action} "
                             "is invalid for mode='centralised'; accepted: reward='team', critic 'own', no "
                             "prev_action (the team policy already sees everything)")
        from stable_baselines3.common.env_util import make_vec_env

        from pe_env import GYM_ID

        overrides = {k: v for k, v in cfg.to_dict().items() if k != "name"}
        venv = make_vec_env(GYM_ID, n_envs=n_envs, seed=seed, env_kwargs={"scenario": cfg.name, **overrides})
    venv.seed(seed)
    return VecNormalize(venv, gamma=gamma, **norm)


def build_model(args: TrainArgs, run_dir: Path | None = None):
    """(PPO model, its VecNormalize env, the config, the resolved hyperparameters) for ``args``."""
    import torch
    from stable_baselines3 import PPO

    torch.set_num_threads(1)
    if args.mode not in MODES:
        raise ValueError(f"mode={args.mode!r} is invalid; accepted: {MODES}")
    hp = load_hyperparams(args.hyperparams, args.scenario, args.recipe)
    n_envs = int(hp["n_envs"] if args.n_envs is None else args.n_envs)
    if n_envs < 1:
        raise ValueError(f"n_envs={n_envs} is invalid; accepted: an integer >= 1")
    load_suite().check_training_seeds(args.seed, n_envs)
    cfg = parse_config(args.scenario, args.config)
    shared = args.mode == "shared"
    critic = str(hp.get("critic", "own"))
    if critic not in CRITICS:
        raise ValueError(f"critic={critic!r} is invalid; accepted: {CRITICS}")
    features = SlotFeatures(cfg, bool(hp.get("agent_ids", True)), hp.get("sort_targets", False),
                            bool(hp.get("claims", False)), bool(hp.get("prev_action", False)) and shared)
    if not shared and (critic != "own" or hp.get("curriculum")):
        warnings.warn("critic, curriculum and prev_action are shared-mode settings; the centralised policy ignores "
                      "them", stacklevel=2)
        critic = "own"
    ppo_kw = {k: v for k, v in hp.items() if k not in _ENV_KEYS}
    gamma = float(ppo_kw.get("gamma", 0.99))
    reward = str(hp.get("reward", "team"))
    if args.mode == "centralised" and reward != "team":
        # The hyperparameter block serves both modes; a per-agent reward has no meaning for one team agent.
        warnings.warn(f"reward={reward!r} is a shared-mode setting; the centralised policy trains on the team reward",
                      stacklevel=2)
        reward = "team"
    env = make_train_env(cfg, args.mode, n_envs, args.seed, features, dict(hp.get("normalize", {})), gamma, reward,
                         critic_state=critic == "state")
    for key in ("learning_rate", "clip_range"):
        if key in ppo_kw:
            ppo_kw[key] = _schedule(ppo_kw[key])
    ppo_kw["policy_kwargs"] = _policy_kwargs(ppo_kw.get("policy_kwargs"))
    policy = hp.get("policy", "MlpPolicy")
    if critic == "state":
        from baselines.training.mappo import CentralCriticPolicy

        policy = CentralCriticPolicy
        ppo_kw["policy_kwargs"]["actor_dim"] = env.venv.actor_dim
    model = PPO(policy, env, seed=args.seed, device=args.device, verbose=args.verbose,
                tensorboard_log=str(run_dir / "tb") if run_dir else None, **ppo_kw)
    resolved = {**hp, "n_envs": n_envs, "agent_ids": features.agent_ids, "sort_targets": features.sort_targets,
                "claims": features.claims, "reward": reward, "prev_action": features.prev_action, "critic": critic}
    if shared and hp.get("curriculum"):
        from baselines.training.curriculum import CurriculumSpec

        resolved["curriculum"] = asdict(CurriculumSpec.from_dict(dict(hp["curriculum"])))
    else:
        resolved.pop("curriculum", None)
    return model, env, cfg, resolved


def _eval_callback(cfg: PEConfig, args: TrainArgs, features: SlotFeatures, run_dir: Path, env, critic: str):
    from stable_baselines3.common.callbacks import BaseCallback

    critic_dim = critic_width(cfg, critic)

    class HardJEval(BaseCallback):
        """Every ``eval_freq`` timesteps: hard J on the evaluation seeds; keep the best model."""

        def __init__(self) -> None:
            super().__init__()
            self.history: list[dict[str, Any]] = []
            self._next = 0

        def evaluate(self) -> None:
            actor = TeamActor(self.model, env.normalize_obs, args.mode, features, critic_dim)
            j = batched_hard_j(actor, cfg, EVAL_SEED, args.eval_episodes)
            rec = {"timesteps": int(self.num_timesteps), "wall_s": time.perf_counter() - self._t0,
                   "J_mean": float(j.mean()), "J_std": float(j.std()), "J": j.tolist()}
            self.history.append(rec)
            self.logger.record("eval/J_hard_mean", rec["J_mean"])
            if rec["J_mean"] <= min(h["J_mean"] for h in self.history):
                self.model.save(run_dir / "best_model.zip")
                env.save(run_dir / "best_vecnormalize.pkl")
            (run_dir / "evaluations.json").write_text(json.dumps({"eval_seed": EVAL_SEED, "history": self.history}))

        def _on_training_start(self) -> None:
            self._t0 = time.perf_counter()
            if args.eval_freq > 0:
                self.evaluate()
                self._next = self.num_timesteps + args.eval_freq

        def _on_step(self) -> bool:
            if args.eval_freq > 0 and self.num_timesteps >= self._next:
                self.evaluate()
                self._next += args.eval_freq
            return True

        def _on_training_end(self) -> None:
            if not self.history or self.history[-1]["timesteps"] != self.num_timesteps:
                self.evaluate()

    return HardJEval()


def warm_start(model, env, cfg: PEConfig, features: SlotFeatures, hp: dict[str, Any],
               args: TrainArgs) -> dict[str, float]:
    """Behaviour-clone the ``bc`` block's expert into the model (``baselines.training.warmstart``) before PPO.

    The demonstrations use the seeds right after the training copies' (S + B …), below the
    evaluation seeds. Returns the fit's statistics and its wall time.
    """
    from baselines.training.warmstart import BCSpec, Demonstrations, behaviour_clone, collect_demonstrations

    if args.mode != "shared" or features.prev_action or hp.get("critic", "own") != "own":
        raise ValueError("bc needs mode='shared', no prev_action and critic 'own' (the demonstrations are the "
                         "per-agent observations)")
    spec = BCSpec(**hp["bc"])
    first = args.seed + hp["n_envs"]
    rounds = spec.dagger_iterations + 1
    if first + rounds * spec.episodes > EVAL_SEED:
        raise ValueError(f"bc.episodes={spec.episodes} × {rounds} rounds is invalid with seed={args.seed}, "
                         f"n_envs={hp['n_envs']}; accepted: seed + n_envs + episodes·rounds <= {EVAL_SEED}")
    t0, reward, gamma = time.perf_counter(), hp.get("reward", "team"), float(hp.get("gamma", 0.99))
    demos = collect_demonstrations(cfg, spec.expert, spec.episodes, first, features, reward)
    stats = behaviour_clone(model, env, demos, spec, gamma, args.seed)
    expert_j, learner_j = float(demos.j_hard.mean()), []
    for k in range(1, rounds):
        actor = TeamActor(model, env.normalize_obs, "shared", features)
        new = collect_demonstrations(cfg, spec.expert, spec.episodes, first + k * spec.episodes, features, reward,
                                     actor)
        learner_j.append(float(new.j_hard.mean()))
        demos = Demonstrations(*(np.concatenate([getattr(demos, f), getattr(new, f)], axis=1 if f != "j_hard" else 0)
                                 for f in ("obs", "actions", "rewards", "j_hard")))
        stats = behaviour_clone(model, env, demos, spec, gamma, args.seed + k, update_normaliser=False)
    return {**stats, "bc_expert_J": expert_j, "dagger_learner_J": learner_j, "bc_seconds": time.perf_counter() - t0}


def reference_scores(cfg: PEConfig, names: list[str], episodes: int) -> dict[str, dict[str, Any]]:
    """Mean hard J of registered reference policies on the evaluation seeds; a note for missing ones."""
    from baselines.evaluation.registry import POLICIES, make_policy
    from baselines.evaluation.rollout import run_episode

    out: dict[str, dict[str, Any]] = {}
    for name in names:
        if name not in POLICIES:
            out[name] = {"note": f"policy {name!r} is not registered; line skipped"}
            continue
        try:
            policy = make_policy(name)
        except ImportError as err:
            out[name] = {"note": f"policy {name!r} could not be loaded ({err}); line skipped"}
            continue
        j = [run_episode(cfg, policy, EVAL_SEED + k)[0].metrics()["J_hard"] for k in range(episodes)]
        out[name] = {"J_mean": float(np.mean(j)), "J": j}
    return out


def plot_curve(history: list[dict[str, Any]], refs: dict[str, dict[str, Any]], path: Path, title: str) -> None:
    """Evaluation hard J against timesteps (mean ± std) with the reference policies as horizontal lines."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ts = np.array([h["timesteps"] for h in history], dtype=float)
    mean = np.array([h["J_mean"] for h in history])
    std = np.array([h["J_std"] for h in history])
    fig, ax = plt.subplots(figsize=(6.4, 4.0), dpi=120)
    ax.plot(ts, mean, "o-", ms=3, label="PPO (deterministic)")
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
    fig.savefig(path)
    plt.close(fig)


def _prepare_run(args: TrainArgs) -> Path:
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
    import torch

    try:
        torch.device(args.device)
    except RuntimeError:
        raise UsageError(f"--device={args.device!r} is not a torch device; accepted: e.g. cpu, cuda, cuda:0") from None
    # Last, so that a refused flag never costs the user the contents of --out.
    return prepare_out(args.out or f"runs/ppo_{args.scenario}_{args.mode}_seed{args.seed}", args.overwrite)


def train(args: TrainArgs) -> Path:
    """Train, evaluate and write the run directory; returns its path.

    The run directory holds config.json, args.json, hyperparams.json, model.zip, vecnormalize.pkl,
    best_model.zip, best_vecnormalize.pkl, evaluations.json, checkpoints/, tb/ (TensorBoard) and
    training_curve.png.

    Raises:
        UsageError: an argument is refused (before any work starts), naming its flag; among them an
            ``out`` that is a file, or a non-empty directory without ``overwrite``.
    """
    if args.backend == "rllib":
        from baselines.training.rllib import train_rllib

        return train_rllib(args)
    if args.num_env_runners != 1 or args.address is not None:
        raise UsageError(f"--num-env-runners={args.num_env_runners} / --address={args.address!r} is invalid with "
                         "--backend sb3; accepted: these flags with --backend rllib only")
    from stable_baselines3.common.callbacks import CallbackList, CheckpointCallback

    run_dir = _prepare_run(args)
    model, env, cfg, hp = build_model(args, run_dir)
    total = int(float(hp["n_timesteps"] if args.total_timesteps is None else args.total_timesteps))
    features = SlotFeatures(cfg, hp["agent_ids"], hp["sort_targets"], hp["claims"], hp["prev_action"])
    bc_stats = warm_start(model, env, cfg, features, hp, args) if hp.get("bc") else {}
    (run_dir / "config.json").write_text(cfg.to_json())
    (run_dir / "args.json").write_text(json.dumps({**asdict(args), "total_timesteps": total,
                                                   "n_envs": hp["n_envs"], "agent_ids": hp["agent_ids"],
                                                   "sort_targets": hp["sort_targets"], "claims": hp["claims"],
                                                   "prev_action": hp["prev_action"], "critic": hp["critic"]},
                                                  indent=2))
    (run_dir / "hyperparams.json").write_text(json.dumps(hp, indent=2, default=str))
    evaluator = _eval_callback(cfg, args, features, run_dir, env, hp["critic"])
    ckpt = CheckpointCallback(save_freq=max(1, args.checkpoint_freq // env.num_envs),
                              save_path=str(run_dir / "checkpoints"), name_prefix="ppo", save_vecnormalize=True)
    callbacks = [evaluator, ckpt]
    curriculum = None
    if "curriculum" in hp:
        from baselines.training.curriculum import CurriculumSpec, curriculum_callback

        curriculum = curriculum_callback(CurriculumSpec(**hp["curriculum"]), total)
        callbacks.insert(0, curriculum)  # before the evaluation, so each rollout's cost is set first
    t0 = time.perf_counter()
    model.learn(total_timesteps=total, callback=CallbackList(callbacks), progress_bar=args.progress_bar,
                tb_log_name="ppo")
    train_s = time.perf_counter() - t0
    model.save(run_dir / "model.zip")
    env.save(run_dir / "vecnormalize.pkl")
    if not (run_dir / "best_model.zip").exists():
        model.save(run_dir / "best_model.zip")
        env.save(run_dir / "best_vecnormalize.pkl")
    (run_dir / "evaluations.json").write_text(json.dumps({
        "eval_seed": EVAL_SEED, "train_seconds": train_s, "total_timesteps": total, "history": evaluator.history,
        "warm_start": bc_stats, "references": {},
        "curriculum": None if curriculum is None else curriculum.history}, indent=2))
    finish_run(run_dir, [n for n in args.references.split(",") if n])
    env.close()
    if args.ship:
        ship(run_dir, shipped_model_dir(args.scenario))
    return run_dir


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
    (run_dir / "evaluations.json").write_text(json.dumps(ev, indent=2))
    plot_curve(ev["history"], ev["references"], run_dir / "training_curve.png",
               f"PPO ({args['mode']}) on '{args['scenario']}', {args['eval_episodes']} evaluation seeds from "
               f"{EVAL_SEED}")


def ship(run_dir: Path, dest: Path) -> None:
    """Replace ``dest``'s model files with a run's small files (best model, statistics, config, args, curve).

    Prints what it replaces first. The old files go even where the run lacks one, so that ``dest``
    never mixes two runs.
    """
    old = [name for name in SHIPPED_FILES if (dest / name).is_file()]
    print(f"replacing {dest} (files: {', '.join(old)})" if old else f"shipping to {dest} (new)")
    dest.mkdir(parents=True, exist_ok=True)
    for name in old:
        (dest / name).unlink()
    for name in SHIPPED_FILES:
        if (run_dir / name).is_file():
            shutil.copy2(run_dir / name, dest / name)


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
