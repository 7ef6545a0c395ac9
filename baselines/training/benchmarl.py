"""``train.py --backend benchmarl``: BenchMARL's MAPPO or IPPO on pe_env (``baselines.benchmarl_task``).

Settings come from ``hyperparams/benchmarl.yml`` (scenario blocks; ``--recipe defaults`` is BenchMARL's
own). One iteration collects ``n_steps`` steps of each of the ``n_envs`` game copies; copy i starts
from seed S + i. The evaluation plays the dev seeds with the deterministic policy (``batched_hard_j``)
and keeps the best checkpoint; every iteration's diagnostics (entropy, the Gaussian's scale, how many
actions the clip touched, the losses) go to ``evaluations.json``, and training stops with an error at the
first non-finite loss or action rather than handing NaN to the env. Needs the ``benchmarl`` extra, in
its own virtual env.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import asdict, replace
from pathlib import Path
from typing import Any

from baselines.cli import UsageError, parse_config

try:
    from benchmarl.algorithms import IppoConfig, MappoConfig
    from benchmarl.experiment import Experiment, ExperimentConfig
    from benchmarl.experiment.callback import Callback
    from benchmarl.models.mlp import MlpConfig
    from torchrl.envs import ExcludeTransform
except ImportError as err:  # train.py imports this module only for --backend benchmarl
    raise UsageError(f"--backend benchmarl needs benchmarl ({type(err).__name__}: {err}); accepted: a virtual env "
                     "with the benchmarl extra (python -m venv .venv-benchmarl && . .venv-benchmarl/bin/activate && "
                     "pip install torch==2.13.0 && pip install -e \".[benchmarl]\" torch==2.13.0)") from None
from baselines.benchmarl_task import GROUP, PursuitEvasionTask, check_features
from baselines.leaderboard.suite import load_suite
from baselines.policies.benchmarl import BEST_CHECKPOINT, BenchmarlActor
from baselines.policies.ppo import batched_hard_j
from baselines.training.rundir import EVAL_SEED, TrainArgs, finish_run, load_hyperparams, prepare_run
from pe_env.torchrl_batched import REWARDS

__all__ = ["ALGORITHMS", "DEFAULT_HYPERPARAMS", "LR_SCHEDULES", "Diagnostics", "LinearLR", "benchmarl_settings",
           "build_experiment", "train_benchmarl"]

ALGORITHMS = {"mappo": MappoConfig, "ippo": IppoConfig}
DEFAULT_HYPERPARAMS = Path(__file__).resolve().parent / "hyperparams" / "benchmarl.yml"
# What MAPPO's and IPPO's losses never read of a stored step. Their batch processing computes the advantage, value
# target and value from the whole batch before it is stored; the "next" entries and the collector's trajectory ids
# only fed that, and the done flags, the episode return and the action distribution's parameters (Diagnostics reads
# these from the collected batch) are not read at all.
_UNREAD = ("next", "collector", "done", "terminated", "truncated", *((GROUP, k) for k in (
    "done", "terminated", "truncated", "episode_reward", "logits", "loc", "scale")))
_BLOCK_KEYS = ("n_envs", "n_steps", "n_timesteps", "reward", "reward_scale", "unit_box", "features",
               "normalize_advantage", "lr_schedule", "experiment", "algorithm", "model")
LR_SCHEDULES = ("constant", "linear")


def benchmarl_settings(hp: dict[str, Any], n_agents: int, total_timesteps: int) -> dict[str, Any]:
    """BenchMARL's settings from a ``benchmarl.yml`` block: iterations and the three config dicts' overrides.

    Raises:
        UsageError: an unknown key in the block or in one of its config dicts.
    """
    unknown = sorted(set(hp) - set(_BLOCK_KEYS))
    if unknown:
        raise UsageError(f"--hyperparams: unknown keys {unknown}; accepted: {list(_BLOCK_KEYS)}")
    try:
        features = check_features(hp.get("features"))
    except ValueError as err:
        raise UsageError(f"--hyperparams: {err}") from None
    reward = hp.get("reward", "team")
    if reward not in REWARDS:
        raise UsageError(f"--hyperparams: reward={reward!r} is invalid; accepted: {list(REWARDS)}")
    schedule = hp.get("lr_schedule", "constant")
    if schedule not in LR_SCHEDULES:
        raise UsageError(f"--hyperparams: lr_schedule={schedule!r} is invalid; accepted: {list(LR_SCHEDULES)}")
    n_envs, n_steps = int(hp["n_envs"]), int(hp["n_steps"])
    frames = n_envs * n_steps
    fields = {"experiment": ExperimentConfig, "algorithm": None, "model": MlpConfig}
    for key, cls in fields.items():
        bad = sorted(k for k in hp.get(key, {}) if cls is not None and k not in cls.__dataclass_fields__)
        if bad:
            raise UsageError(f"--hyperparams: unknown {key} keys {bad}; accepted: fields of {cls.__name__}")
    experiment = {**hp.get("experiment", {}), "on_policy_n_envs_per_worker": n_envs,
                  "on_policy_collected_frames_per_batch": frames,
                  "max_n_iters": max(1, math.ceil(total_timesteps / (frames * n_agents))), "max_n_frames": None}
    return {"frames_per_iteration": frames, "iterations": experiment["max_n_iters"],
            "reward_scale": float(hp.get("reward_scale", 1.0)), "unit_box": bool(hp.get("unit_box", False)),
            "features": dict(features), "reward": reward,
            "normalize_advantage": bool(hp.get("normalize_advantage", False)), "lr_schedule": schedule,
            "experiment": experiment,
            "algorithm": dict(hp.get("algorithm", {})), "model": dict(hp.get("model", {}))}


class LinearLR(Callback):
    """SB3's ``lin_<lr>`` schedule for BenchMARL: iteration k of n trains at lr · (1 − k / n), every optimizer."""

    def __init__(self, lr: float) -> None:
        super().__init__()
        self.lr = lr

    def __reduce__(self):
        return (LinearLR, (self.lr,))

    def on_batch_collected(self, batch) -> None:
        # Called after iteration k's collection and before its updates (n_iters_performed is still k).
        lr = self.lr * (1.0 - self.experiment.n_iters_performed / self.experiment.config.max_n_iters)
        for optimizers in self.experiment.optimizers.values():
            for optimizer in optimizers.values():
                for group in optimizer.param_groups:
                    group["lr"] = lr


class Diagnostics(Callback):
    """Each iteration: the policy's entropy, scale and clipped actions, the losses; evaluation on the dev seeds.

    Raises (from the iteration that shows it) ValueError at the first non-finite action or loss, so a
    diverged policy stops training with the iteration named instead of reaching the env.
    """

    def __init__(self, run_dir: Path, cfg, eval_every: int, eval_episodes: int) -> None:
        super().__init__()
        self.run_dir, self.cfg, self.eval_every, self.eval_episodes = run_dir, cfg, eval_every, eval_episodes
        self.history: list[dict[str, Any]] = []
        self.iterations: list[dict[str, Any]] = []
        self._next_eval, self._t0 = 0, time.perf_counter()

    def __reduce__(self):
        # BenchMARL pickles the callbacks into config.pkl; a reloaded experiment (the policy adapter) must not
        # evaluate or write into the run, so this one reloads as BenchMARL's do-nothing Callback.
        return (Callback, ())

    def agent_steps(self) -> int:
        return int(self.experiment.total_frames) * self.cfg.n_agents

    def on_batch_collected(self, batch) -> None:
        import torch

        act, scale = batch.get((GROUP, "action")), batch.get((GROUP, "scale"))
        if not torch.isfinite(act).all():
            raise ValueError(f"iteration {self.experiment.n_iters_performed + 1}: the policy sampled non-finite "
                             "actions (training diverged); stopped before they reach the env")
        self._collected = {"action_clipped_fraction": float((act.abs() >= 1.0).float().mean()),
                           # a TanhNormal's samples never leave the box; this share is near its edges
                           "action_saturated_fraction": float((act.abs() >= 0.99).float().mean()),
                           "scale_mean": float(scale.mean()), "scale_min": float(scale.min()),
                           "loc_abs_max": float(batch.get((GROUP, "loc")).abs().max()),
                           "log_prob_max": float(batch.get((GROUP, "log_prob")).max())}

    def on_train_end(self, training_td, group: str) -> None:
        means = {k: float(v.float().mean()) for k, v in training_td.items() if v.numel()}
        steps = self.agent_steps()
        # BenchMARL's mean return is of the scaled reward, over the episodes that ended in this iteration's batch: the
        # team's, or with reward difference the mean of the agents' own difference returns (logged under its name).
        ret = float(self.experiment.mean_return) / self.experiment.task.reward_scale
        key = "team_return_mean" if self.experiment.task.reward == "team" else "difference_return_mean"
        rec = {"iteration": self.experiment.n_iters_performed + 1, "timesteps": steps,
               "wall_s": time.perf_counter() - self._t0, key: ret if math.isfinite(ret) else None,
               **self._collected, **means}
        self.iterations.append(rec)
        bad = [k for k, v in means.items() if not math.isfinite(v)]
        self._write()
        if bad:
            raise ValueError(f"iteration {rec['iteration']}: non-finite {bad} (training diverged); stopped")
        last = rec["iteration"] == self.experiment.config.max_n_iters
        if (self.eval_every > 0 and steps >= self._next_eval) or last:
            self.evaluate(steps)
            while self._next_eval <= steps:
                self._next_eval += self.eval_every

    def evaluate(self, steps: int) -> None:
        import torch

        self.experiment.policy.eval()
        task = self.experiment.task
        actor = BenchmarlActor(self.experiment.policy, GROUP, task.policy_input, task.reader())
        j = batched_hard_j(actor, self.cfg, EVAL_SEED, self.eval_episodes)
        self.experiment.policy.train()
        self.history.append({"timesteps": steps, "wall_s": time.perf_counter() - self._t0, "J_mean": float(j.mean()),
                             "J_std": float(j.std()), "J": j.tolist()})
        if self.history[-1]["J_mean"] <= min(h["J_mean"] for h in self.history):
            folder = self.experiment.folder_name / "checkpoints"
            folder.mkdir(exist_ok=True)
            torch.save(self.experiment.state_dict(), folder / BEST_CHECKPOINT)
        self._write()

    def _write(self) -> None:
        # Rewritten every iteration, so a long run shows its progress (and a diverged one, where it went).
        path = self.run_dir / "evaluations.json"
        tmp = path.with_suffix(".tmp")
        tmp.write_text(json.dumps({"eval_seed": EVAL_SEED, "history": self.history, "train_returns": self.iterations},
                                  indent=1))
        tmp.replace(path)


def build_experiment(cfg, algorithm: str, settings: dict[str, Any], seed: int, save_folder: Path,
                     callbacks: list | None = None, checkpoint_every: int = 0) -> Experiment:
    """BenchMARL's experiment for ``settings`` (``benchmarl_settings``): csv logs, checkpoints, absolute folder.

    Args:
        cfg: the game (its scenario and overrides make the task).
        algorithm: a key of ``ALGORITHMS``.
        checkpoint_every: frames between periodic checkpoints (0: only the final one).
    """
    overrides = {k: v for k, v in cfg.to_dict().items() if k != "name"}
    task = PursuitEvasionTask(name=cfg.name, config={"scenario": cfg.name, **overrides},
                              reward_scale=settings["reward_scale"], unit_box=settings.get("unit_box", False),
                              features=settings.get("features"), reward=settings.get("reward", "team"))
    config = ExperimentConfig.get_from_yaml()
    for key, value in {**settings["experiment"], "loggers": ["csv"], "create_json": False, "evaluation": False,
                       "render": False, "train_device": "cpu", "sampling_device": "cpu", "buffer_device": "cpu",
                       "save_folder": str(Path(save_folder).resolve()), "checkpoint_interval": checkpoint_every,
                       "checkpoint_at_end": True, "keep_checkpoints_num": None,
                       "exclude_buffer_from_checkpoint": True}.items():
        setattr(config, key, value)
    algo = ALGORITHMS[algorithm].get_from_yaml()
    for key, value in settings["algorithm"].items():
        if not hasattr(algo, key):
            raise UsageError(f"--hyperparams: unknown algorithm key {key!r} for {algorithm}")
        setattr(algo, key, value)
    model = MlpConfig.get_from_yaml()
    for key, value in settings["model"].items():
        setattr(model, key, value)
    callbacks = list(callbacks or [])
    if settings.get("lr_schedule", "constant") == "linear":
        callbacks.append(LinearLR(config.lr))
    experiment = Experiment(task=task, algorithm_config=algo, model_config=model, critic_model_config=model, seed=seed,
                            config=config, callbacks=callbacks)
    # BenchMARL's TransformedEnv around the task's env leaves its specs unlocked, and TorchRL then rebuilds its
    # step_mdp helper at every step (a fifth of the collection); nothing changes the specs after set-up.
    experiment.collector.env.set_spec_lock_(True)
    # BenchMARL builds MAPPO's and IPPO's losses with normalize_advantage=False and has no setting for it. Each
    # agent's advantages are standardised on their own (the advantage is (minibatch, N, 1): dim -2 is the agent).
    for loss in experiment.losses.values():
        loss.normalize_advantage = settings.get("normalize_advantage", False)
        loss.normalize_advantage_exclude_dims = (-2,)
    # Stored without what the losses never read, each minibatch gathers a quarter of the entries (2.1 -> 0.5 ms a
    # minibatch, 15 of them an iteration); the losses see the same tensors.
    for buffer in experiment.replay_buffers.values():
        buffer.append_transform(ExcludeTransform(*_UNREAD, inverse=True))
    return experiment


def _check(args: TrainArgs) -> None:
    """Refuse the flags the BenchMARL path does not take, naming them."""
    if args.mode != "shared":
        raise UsageError(f"--mode={args.mode!r} is invalid with --backend benchmarl; accepted: shared (one group; "
                         "--algorithm picks MAPPO's centralised critic or IPPO's own)")
    if args.ship:
        raise UsageError("--ship is invalid with --backend benchmarl; accepted: --backend sb3 (the packaged models "
                         "are SB3's)")
    if args.device != "cpu":
        raise UsageError(f"--device={args.device!r} is invalid with --backend benchmarl; accepted: cpu")
    if args.algorithm not in ALGORITHMS:
        raise UsageError(f"--algorithm={args.algorithm!r} is invalid with --backend benchmarl; accepted: "
                         f"{sorted(ALGORITHMS)}")


def train_benchmarl(args: TrainArgs) -> Path:
    """Train with BenchMARL, evaluate on the dev seeds and write the run directory; returns its path.

    The run directory holds config.json, args.json, hyperparams.json (the settings BenchMARL got),
    evaluations.json (as SB3's, plus each iteration's diagnostics under ``train_returns``),
    training_curve.png and BenchMARL's experiment folder (config.pkl, csv logs, checkpoints/ with
    ``best.pt``, every ``--checkpoint-freq`` agent-steps' and the final one).

    Raises:
        UsageError: an argument is refused (before any work starts), naming its flag.
        ValueError: training diverged (a non-finite loss or action), naming the iteration.
    """
    import torch

    _check(args)
    args = replace(args, hyperparams=args.hyperparams or str(DEFAULT_HYPERPARAMS),
                   out=args.out or f"runs/benchmarl_{args.algorithm}_{args.scenario}_seed{args.seed}")
    run_dir = prepare_run(args)
    hp = load_hyperparams(args.hyperparams, args.scenario, args.recipe)
    if args.n_envs is not None:
        hp["n_envs"] = args.n_envs
    cfg = parse_config(args.scenario, args.config)
    load_suite().check_training_seeds(args.seed, int(hp["n_envs"]))
    total = int(float(hp["n_timesteps"] if args.total_timesteps is None else args.total_timesteps))
    settings = benchmarl_settings(hp, cfg.n_agents, total)
    frames = settings["frames_per_iteration"]
    (run_dir / "config.json").write_text(cfg.to_json())
    (run_dir / "args.json").write_text(json.dumps({**asdict(args), "out": str(run_dir), "total_timesteps": total,
                                                   "n_envs": int(hp["n_envs"])}, indent=2))
    (run_dir / "hyperparams.json").write_text(json.dumps(settings, indent=2))
    torch.set_num_threads(1)
    diag = Diagnostics(run_dir, cfg, args.eval_freq, args.eval_episodes)
    # Periodic checkpoints on whole iterations (BenchMARL's rule), the nearest to --checkpoint-freq agent-steps.
    every = max(1, round(args.checkpoint_freq / (frames * cfg.n_agents))) * frames
    experiment = build_experiment(cfg, args.algorithm, settings, args.seed, run_dir, [diag], every)
    if args.eval_freq > 0:
        diag.evaluate(0)
        diag._next_eval = args.eval_freq
    t0 = time.perf_counter()
    experiment.run()
    train_s = time.perf_counter() - t0
    ev = json.loads((run_dir / "evaluations.json").read_text())
    ev.update({"train_seconds": train_s, "total_timesteps": diag.agent_steps(), "warm_start": {}, "references": {}})
    (run_dir / "evaluations.json").write_text(json.dumps(ev, indent=2))
    finish_run(run_dir, [n for n in args.references.split(",") if n])
    return run_dir
