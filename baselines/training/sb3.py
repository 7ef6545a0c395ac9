"""``train.py --backend sb3`` (the default): PPO (Stable-Baselines3) on pe_env in the rl-baselines3-zoo style.

Settings come from ``hyperparams/ppo.yml`` (scenario blocks and recipes); the run directory, its checks and
its finish are ``baselines.training.rundir``'s, shared with the RLlib and BenchMARL backends.
"""

from __future__ import annotations

import json
import random
import shutil
import time
import warnings
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np

from baselines.cli import UsageError, parse_config
from baselines.files import atomic_path, write_atomic
from baselines.leaderboard.suite import load_suite
from baselines.policies.features import SlotFeatures
from baselines.policies.ppo import MODES, TeamActor, batched_hard_j, critic_width, shipped_model_dir
from baselines.training.rundir import (
    EVAL_SEED,
    TrainArgs,
    check_device,
    finish_run,
    load_hyperparams,
    prepare_run,
    resumed_args,
)
from pe_env.config import PEConfig

__all__ = ["build_model", "make_train_env", "progress_bar", "save_model", "ship", "train_sb3", "warm_start"]

SHIPPED_FILES = ("best_model.zip", "best_vecnormalize.pkl", "config.json", "args.json", "hyperparams.json",
                 "evaluations.json", "training_curve.png")
# Keys of a hyperparameter block that are not PPO's own arguments.
_ENV_KEYS = ("n_envs", "n_timesteps", "policy", "normalize", "agent_ids", "sort_targets", "claims", "reward", "bc",
             "prev_action", "critic", "curriculum", "target_acc", "imitation", "demos", "residual")
CRITICS = ("own", "state")
RESUME_FILE = Path("checkpoints") / "resume.pt"
# The SB3 model's state between two rollouts besides its parameters and optimiser (saved with get_parameters).
_SB3_STATE = ("num_timesteps", "_n_updates", "_last_obs", "_last_episode_starts", "_last_original_obs",
              "_current_progress_remaining", "_episode_num", "ep_info_buffer", "ep_success_buffer")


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
                        critic_state=critic_state, target_acc=features.target_acc, residual=features.residual)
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
    residual = hp.get("residual", False) if shared else False
    if residual == "suite":
        # The suite's greedy settings for this game (public: the board's zero plays them), resolved here and
        # stored with the run, so the run's policy does not read the suite.
        suite = load_suite()
        task = next((t for t in suite.tasks.values() if t.config == cfg), None)
        if task is None:
            raise ValueError(f"residual='suite' needs a game that is a task of {suite.name}; accepted: "
                             f"--scenario one of {sorted(suite.tasks)} without --config overrides")
        residual = task.reference_kwargs.get("greedy", {})
    features = SlotFeatures(cfg, bool(hp.get("agent_ids", True)), hp.get("sort_targets", False),
                            bool(hp.get("claims", False)), bool(hp.get("prev_action", False)) and shared,
                            bool(hp.get("target_acc", False)) and shared, residual)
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
                "target_acc": features.target_acc,
                # False, not None, without a residual: the runs before the base's settings stored a bool
                "residual": features.residual or False}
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


def save_model(model, env, run_dir: Path, prefix: str = "") -> None:
    """``<prefix>model.zip`` and ``<prefix>vecnormalize.pkl`` in ``run_dir``, each written atomically."""
    with atomic_path(run_dir / f"{prefix}model.zip") as tmp:
        model.save(tmp)
    with atomic_path(run_dir / f"{prefix}vecnormalize.pkl") as tmp:
        env.save(tmp)


def _resumed_args(args: TrainArgs) -> tuple[TrainArgs, dict[str, Any]]:
    """The killed run's arguments (from its args.json) and its resume point; UsageError naming --resume."""
    import torch

    resumed = resumed_args(args, RESUME_FILE)
    check_device(resumed.device)
    return resumed, torch.load(Path(args.resume) / RESUME_FILE, weights_only=False)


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


def train_sb3(args: TrainArgs) -> Path:
    """Train SB3's PPO, evaluate and write the run directory; returns its path.

    The run directory holds config.json, args.json, hyperparams.json, model.zip, vecnormalize.pkl,
    best_model.zip, best_vecnormalize.pkl, evaluations.json, checkpoints/, tb/ (TensorBoard) and
    training_curve.png.

    Raises:
        UsageError: an argument is refused (before any work starts), naming its flag; among them an
            ``out`` that is a file, or a non-empty directory without ``overwrite``.
    """
    if args.num_env_runners != 1 or args.address is not None:
        raise UsageError(f"--num-env-runners={args.num_env_runners} / --address={args.address!r} is invalid with "
                         "--backend sb3; accepted: these flags with --backend rllib only")
    from stable_baselines3.common.callbacks import CallbackList, CheckpointCallback

    resume = None
    if args.resume:
        args, resume = _resumed_args(args)
        run_dir = Path(args.out)
    else:
        run_dir = prepare_run(args)
    model, env, cfg, hp = build_model(args, run_dir)
    total = int(float(hp["n_timesteps"] if args.total_timesteps is None else args.total_timesteps))
    features = SlotFeatures(cfg, hp["agent_ids"], hp["sort_targets"], hp["claims"], hp["prev_action"], hp["target_acc"],
                            hp["residual"])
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
                                                        "target_acc": hp["target_acc"], "residual": hp["residual"]},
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
    shown = [progress_bar()] if args.progress_bar else []  # not in callbacks: a resume point keeps their counters
    model.learn(total_timesteps=total - model.num_timesteps, callback=CallbackList([*callbacks, *shown]),
                tb_log_name="ppo", reset_num_timesteps=resume is None)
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


def progress_bar() -> Any:
    """SB3's progress bar with the agent-steps that will run as its total, not ``--total-timesteps``.

    PPO collects whole rollouts of ``n_steps`` × the vector env's slots, so a total between two rollouts runs to
    the next one: 200,000 on ``small`` (32 copies × 2 agents × 60 steps a rollout) runs 203,520.
    """
    from stable_baselines3.common.callbacks import ProgressBarCallback
    from tqdm import TqdmExperimentalWarning
    from tqdm.rich import tqdm

    class WholeRollouts(ProgressBarCallback):
        def _on_training_start(self) -> None:
            rollout = self.model.n_steps * self.training_env.num_envs
            left = self.locals["total_timesteps"] - self.model.num_timesteps
            with warnings.catch_warnings():  # SB3's own bar, the rich one, says it is experimental
                warnings.simplefilter("ignore", TqdmExperimentalWarning)
                self.pbar = tqdm(total=-(-left // rollout) * rollout)

    return WholeRollouts()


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
