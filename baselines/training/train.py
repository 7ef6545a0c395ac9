"""``train.py``: PPO (Stable-Baselines3) on pe_env in the rl-baselines3-zoo style.

Seeds: training copy i starts from seed S + i (S = ``--seed``, i < number of copies) and continues its
own generator; the periodic evaluation plays the fixed seeds ``EVAL_SEED`` .. ``EVAL_SEED + E − 1``
(E = ``--eval-episodes``), and reported scores use held-out seeds from ``TEST_SEED`` up, so training,
model selection and testing never share an episode.
"""

from __future__ import annotations

import json
import random
import shutil
import time
import warnings
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
import yaml

from baselines.cli import UsageError, parse_args, parse_config, prepare_out, run_cli
from baselines.files import atomic_path, write_atomic
from baselines.leaderboard.suite import load_suite
from baselines.policies.features import SlotFeatures
from baselines.policies.ppo import MODES, TeamActor, batched_hard_j, critic_width, shipped_model_dir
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
             "prev_action", "critic", "curriculum", "target_acc", "imitation", "demos")
CRITICS = ("own", "state")
RECIPES_KEY = "recipes"
RESUME_FILE = Path("checkpoints") / "resume.pt"
# The SB3 model's state between two rollouts besides its parameters and optimiser (saved with get_parameters).
_SB3_STATE = ("num_timesteps", "_n_updates", "_last_obs", "_last_episode_starts", "_last_original_obs",
              "_current_progress_remaining", "_episode_num", "ep_info_buffer", "ep_success_buffer")
# Flags --resume accepts besides itself: how the run is shown, not what it computes.
_RESUME_FLAGS = ("resume", "progress_bar", "verbose")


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
        "help": "checkpoint every this many timesteps (SB3's checkpoints/ppo_*_steps.zip, and the resume point "
                "checkpoints/resume.pt that --resume continues from)", "min": 1})
    resume: str | None = field(default=None, metadata={
        "help": "RUN_DIR of a killed run: continue it from its last resume point (model, optimiser, VecNormalize, "
                "the env copies, RNG states, curriculum, evaluations), ending as if never killed; the other flags "
                "come from RUN_DIR/args.json"})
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
                "--algorithm (needs the benchmarl extra, in its own virtual env: baselines.training.benchmarl)",
        "choices": ["sb3", "rllib", "benchmarl"]})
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
    }
    EXAMPLES: ClassVar[str] = """
        examples, one per mode:
          python train.py --scenario small --total-timesteps 200000 --eval-freq 50000 --out runs/small
          python train.py --scenario small --mode centralised --total-timesteps 200000 --out runs/small_team
          python train.py --scenario random --recipe mappo --out runs/random_mappo
          python train.py --scenario random --seed 0 --ship   # replaces the packaged baselines/models/random
          python train.py --resume runs/small   # continues a killed run from its last resume point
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
                        critic_state=critic_state, target_acc=features.target_acc)
    else:
        if reward != "team" or critic_state or features.needs_history:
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
                            bool(hp.get("claims", False)), bool(hp.get("prev_action", False)) and shared,
                            bool(hp.get("target_acc", False)) and shared)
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
                "claims": features.claims, "reward": reward, "prev_action": features.prev_action, "critic": critic,
                "target_acc": features.target_acc}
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
            self._restored = False

        def state(self) -> dict[str, Any]:
            """What a resumed run needs: the evaluations so far and the next one's timestep."""
            return {"history": self.history, "next": self._next}

        def restore(self, state: dict[str, Any]) -> None:
            self.history, self._next, self._restored = list(state["history"]), int(state["next"]), True

        def evaluate(self) -> None:
            actor = TeamActor(self.model, env.normalize_obs, args.mode, features, critic_dim)
            j = batched_hard_j(actor, cfg, EVAL_SEED, args.eval_episodes)
            rec = {"timesteps": int(self.num_timesteps), "wall_s": time.perf_counter() - self._t0,
                   "J_mean": float(j.mean()), "J_std": float(j.std()), "J": j.tolist()}
            self.history.append(rec)
            self.logger.record("eval/J_hard_mean", rec["J_mean"])
            if rec["J_mean"] <= min(h["J_mean"] for h in self.history):
                save_model(self.model, env, run_dir, "best_")
            write_atomic(run_dir / "evaluations.json", json.dumps({"eval_seed": EVAL_SEED, "history": self.history}))

        def _on_training_start(self) -> None:
            self._t0 = time.perf_counter()
            if args.eval_freq > 0 and not self._restored:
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

    if args.mode != "shared" or features.needs_history or hp.get("critic", "own") != "own":
        raise ValueError("bc needs mode='shared', no prev_action or target_acc and critic 'own' (the demonstrations "
                         "are the per-agent observations)")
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


def _imitation(model, env, cfg: PEConfig, features: SlotFeatures, hp: dict[str, Any], args: TrainArgs,
               total: int) -> tuple[int, dict[str, Any], list]:
    """A recipe's ``imitation`` block (``baselines.training.imitation``): fit before PPO.

    Returns:
        (the PPO timesteps that follow: 0 for bc and dagger, the statistics, extra PPO callbacks).
    """
    from baselines.training.imitation import imitate, imitation_spec, kickstart_callback

    if args.mode != "shared" or hp.get("critic", "own") != "own" or hp.get("bc") or hp.get("curriculum"):
        raise ValueError("imitation needs mode='shared', critic 'own', and no bc or curriculum block")
    spec = imitation_spec(hp)

    def dev_j(m) -> float:
        return float(batched_hard_j(TeamActor(m, env.normalize_obs, "shared", features), cfg, EVAL_SEED,
                                    args.eval_episodes).mean())

    stats, data = imitate(model, env, cfg, features, hp, args.seed, dev_j)
    if spec.method != "kickstart":
        # No PPO follows: freeze the normaliser, so that the reset inside learn(0) (which evaluates and saves
        # the model) does not move the statistics the fit and its dev-seed selection used.
        env.training = False
        return 0, stats, []
    return total, stats, [kickstart_callback(spec, data, env, total, args.seed)]


def reference_scores(cfg: PEConfig, names: list[str], episodes: int) -> dict[str, dict[str, Any]]:
    """Mean hard J of registered reference policies on the evaluation seeds; a note for missing ones."""
    from baselines.evaluation.registry import POLICIES, make_policy
    from baselines.evaluation.rollout import run_episode

    out: dict[str, dict[str, Any]] = {}
    for name in names:
        if name not in POLICIES:
            raise ValueError(f"reference policy {name!r} is not registered; accepted: {sorted(POLICIES)}")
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
    with atomic_path(path) as tmp:
        fig.savefig(tmp)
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
    check_device(args.device)
    check_references(args.references)
    # Last, so that a refused flag never costs the user the contents of --out.
    return prepare_out(args.out or f"runs/ppo_{args.scenario}_{args.mode}_seed{args.seed}", args.overwrite)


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


def save_model(model, env, run_dir: Path, prefix: str = "") -> None:
    """``<prefix>model.zip`` and ``<prefix>vecnormalize.pkl`` in ``run_dir``, each written atomically."""
    with atomic_path(run_dir / f"{prefix}model.zip") as tmp:
        model.save(tmp)
    with atomic_path(run_dir / f"{prefix}vecnormalize.pkl") as tmp:
        env.save(tmp)


def _resumed_args(args: TrainArgs) -> tuple[TrainArgs, dict[str, Any]]:
    """The killed run's arguments (from its args.json) and its resume point; UsageError naming --resume."""
    import torch

    run_dir = Path(args.resume)
    defaults = TrainArgs()
    extra = [f.name for f in fields(TrainArgs) if f.name not in _RESUME_FLAGS
             and getattr(args, f.name) != getattr(defaults, f.name)]
    if extra:
        raise UsageError(f"--resume={args.resume!r} takes the run's own flags from its args.json; accepted: no other "
                         f"flags besides --progress-bar/--verbose (got --{extra[0].replace('_', '-')})")
    if not (run_dir / "args.json").is_file():
        raise UsageError(f"--resume={args.resume!r} is not a train.py run directory (no args.json)")
    ev = run_dir / "evaluations.json"
    if ev.is_file() and "train_seconds" in json.loads(ev.read_text()):
        raise UsageError(f"--resume={args.resume!r} finished already (evaluations.json has its training time)")
    if not (run_dir / RESUME_FILE).is_file():
        raise UsageError(f"--resume={args.resume!r} has no resume point {RESUME_FILE} (killed before the first "
                         "checkpoint, every --checkpoint-freq timesteps); accepted: a run that reached one")
    saved = json.loads((run_dir / "args.json").read_text())
    resumed = TrainArgs(**{f.name: saved[f.name] for f in fields(TrainArgs) if f.name in saved and
                           f.name not in _RESUME_FLAGS})
    resumed.out, resumed.resume = str(run_dir), args.resume
    resumed.progress_bar, resumed.verbose = args.progress_bar, args.verbose
    if resumed.backend != "sb3":
        raise UsageError(f"--resume={args.resume!r} is a --backend {resumed.backend} run; accepted: an sb3 run")
    check_device(resumed.device)
    return resumed, torch.load(run_dir / RESUME_FILE, weights_only=False)


def _resume_point(path: Path, model, env, snapshot) -> Any:
    """A callback that writes the resume point at the start of a rollout every ``freq`` timesteps.

    At that moment the model has just been updated and the rollout buffer is empty, so the parameters,
    optimiser, VecNormalize, env copies (with their generators), the SB3 counters and last observation,
    the global RNG states and the callbacks' states (``snapshot()``) are the whole state of training.
    """
    import torch
    from stable_baselines3.common.callbacks import BaseCallback

    class ResumePoint(BaseCallback):
        def __init__(self, freq: int) -> None:
            super().__init__()
            self.freq, self.next = freq, freq

        def _on_rollout_start(self) -> None:
            if self.model.num_timesteps < self.next:
                return
            while self.next <= self.model.num_timesteps:
                self.next += self.freq
            state = {"params": model.get_parameters(), "sb3": {k: getattr(model, k, None) for k in _SB3_STATE},
                     "vecnormalize": env, "venv": env.venv, "returns": env.returns,
                     "rng": {"numpy": np.random.get_state(), "random": random.getstate(),  # noqa: NPY002
                             "torch": torch.get_rng_state()},
                     "resume_next": self.next, **snapshot()}
            with atomic_path(path) as tmp:
                torch.save(state, tmp)

        def _on_step(self) -> bool:
            return True

    return ResumePoint


def _restore(model, state: dict[str, Any]):
    """Put the resume point's parameters, optimiser, env and counters into ``model``; returns its VecNormalize."""
    model.set_parameters(state["params"], exact_match=True, device=model.device)
    env = state["vecnormalize"]
    env.set_venv(state["venv"])
    env.returns = state["returns"]
    model.set_env(env, force_reset=False)
    for k, v in state["sb3"].items():
        setattr(model, k, v)
    return env


def _restore_rng(rng: dict[str, Any]) -> None:
    import torch

    np.random.set_state(rng["numpy"])  # noqa: NPY002 (SB3 draws its minibatches from the global generator)
    random.setstate(rng["random"])
    torch.set_rng_state(rng["torch"])


def train(args: TrainArgs) -> Path:
    """Train, evaluate and write the run directory; returns its path.

    The run directory holds config.json, args.json, hyperparams.json, model.zip, vecnormalize.pkl,
    best_model.zip, best_vecnormalize.pkl, evaluations.json, checkpoints/, tb/ (TensorBoard) and
    training_curve.png.

    Raises:
        UsageError: an argument is refused (before any work starts), naming its flag; among them an
            ``out`` that is a file, or a non-empty directory without ``overwrite``.
    """
    if args.resume and args.backend != "sb3":
        raise UsageError(f"--resume is invalid with --backend {args.backend}; accepted: --backend sb3 runs")
    if args.backend == "rllib":
        from baselines.training.rllib import train_rllib

        return train_rllib(args)
    if args.backend == "benchmarl":
        from baselines.training.benchmarl import train_benchmarl

        return train_benchmarl(args)
    if args.num_env_runners != 1 or args.address is not None:
        raise UsageError(f"--num-env-runners={args.num_env_runners} / --address={args.address!r} is invalid with "
                         "--backend sb3; accepted: these flags with --backend rllib only")
    from stable_baselines3.common.callbacks import CallbackList, CheckpointCallback

    resume = None
    if args.resume:
        args, resume = _resumed_args(args)
        run_dir = Path(args.out)
    else:
        run_dir = _prepare_run(args)
    model, env, cfg, hp = build_model(args, run_dir)
    total = int(float(hp["n_timesteps"] if args.total_timesteps is None else args.total_timesteps))
    features = SlotFeatures(cfg, hp["agent_ids"], hp["sort_targets"], hp["claims"], hp["prev_action"], hp["target_acc"])
    imitation, extra = {}, []
    if resume is None:
        bc_stats = warm_start(model, env, cfg, features, hp, args) if hp.get("bc") else {}
        if hp.get("imitation"):
            total, imitation, extra = _imitation(model, env, cfg, features, hp, args, total)
        write_atomic(run_dir / "config.json", cfg.to_json())
        write_atomic(run_dir / "args.json", json.dumps({**asdict(args), "total_timesteps": total,
                                                        "n_envs": hp["n_envs"], "agent_ids": hp["agent_ids"],
                                                        "sort_targets": hp["sort_targets"], "claims": hp["claims"],
                                                        "prev_action": hp["prev_action"], "critic": hp["critic"],
                                                        "target_acc": hp["target_acc"]},
                                                       indent=2))
        write_atomic(run_dir / "hyperparams.json", json.dumps(hp, indent=2, default=str))
    else:
        if hp.get("imitation"):
            raise UsageError(f"--resume={args.resume!r}: an imitation recipe does not resume (its fits are not "
                             "checkpointed); accepted: a PPO run, or run the recipe again")
        if json.loads((run_dir / "hyperparams.json").read_text()) != json.loads(json.dumps(hp, default=str)):
            raise UsageError(f"--resume={args.resume!r}: the hyperparameters of {args.hyperparams or 'ppo.yml'} "
                             "changed since the run started (hyperparams.json); accepted: the run's own")
        env = _restore(model, resume)
        bc_stats = resume["bc_stats"]
    evaluator = _eval_callback(cfg, args, features, run_dir, env, hp["critic"])
    ckpt = CheckpointCallback(save_freq=max(1, args.checkpoint_freq // env.num_envs),
                              save_path=str(run_dir / "checkpoints"), name_prefix="ppo", save_vecnormalize=True)
    callbacks = [evaluator, ckpt, *extra]
    curriculum = None
    if "curriculum" in hp:
        from baselines.training.curriculum import CurriculumSpec, curriculum_callback

        curriculum = curriculum_callback(CurriculumSpec(**hp["curriculum"]), total)
        callbacks.insert(0, curriculum)  # before the evaluation, so each rollout's cost is set first
    t0, before = time.perf_counter(), 0.0 if resume is None else resume["train_seconds"]

    def snapshot() -> dict[str, Any]:
        return {"eval": evaluator.state(), "curriculum": None if curriculum is None else curriculum.history,
                "n_calls": [c.n_calls for c in callbacks], "bc_stats": bc_stats,
                "train_seconds": before + time.perf_counter() - t0}

    point = _resume_point(run_dir / RESUME_FILE, model, env, snapshot)(args.checkpoint_freq)
    callbacks.append(point)
    if resume is not None:
        evaluator.restore(resume["eval"])
        if curriculum is not None:
            curriculum.history = list(resume["curriculum"])
        for c, n in zip(callbacks, resume["n_calls"]):
            c.n_calls = n
        point.next = resume["resume_next"]
        _restore_rng(resume["rng"])
    model.learn(total_timesteps=total - model.num_timesteps, callback=CallbackList(callbacks),
                progress_bar=args.progress_bar, tb_log_name="ppo", reset_num_timesteps=resume is None)
    # An imitation learner's training cost includes its fits (not the teacher's labelling, reported apart).
    train_s = before + time.perf_counter() - t0 + imitation.get("fit_s", 0.0)
    if extra:
        imitation["kickstart"] = {"timesteps_weight_loss": extra[0].history}
    save_model(model, env, run_dir)
    if not (run_dir / "best_model.zip").exists():
        save_model(model, env, run_dir, "best_")
    write_atomic(run_dir / "evaluations.json", json.dumps({
        "eval_seed": EVAL_SEED, "train_seconds": train_s, "total_timesteps": total, "history": evaluator.history,
        "warm_start": bc_stats, "imitation": imitation, "references": {},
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
    write_atomic(run_dir / "evaluations.json", json.dumps(ev, indent=2))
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
            with atomic_path(dest / name) as tmp:
                shutil.copy2(run_dir / name, tmp)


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
