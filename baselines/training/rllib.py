"""``train.py --backend rllib``: PPO on Ray RLlib's new API stack, one policy shared by every agent.

The env reaches RLlib through ``ParallelPettingZooEnv`` (``SeededCopyEnv``). Seeds as the SB3 path's: game
copy i of the run (over every env runner) starts from seed S + i and continues its own generator; the
evaluation plays the dev seeds with the deterministic policy (``batched_hard_j``). Hyperparameters come
from the same YAML block as SB3's where RLlib has the same knob (``rllib_settings``); VecNormalize becomes
fixed maps (the observation box onto [-1, 1], a constant reward factor), the block's ``target_acc`` gives the
module the targets' accelerations read from two frames (``ObservationReader``), and the other SB3-only features
(observation features, per-agent credit, warm start) are not applied and ``hyperparams.json`` lists them.
Needs the ``rllib`` extra, in its own virtual env (ray[rllib] pins an older gymnasium).
"""

from __future__ import annotations

import json
import math
import random
import time
from dataclasses import asdict, replace
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from baselines.cli import UsageError, parse_config
from baselines.files import write_atomic

try:
    from ray.rllib.env.wrappers.pettingzoo_env import ParallelPettingZooEnv
except ImportError as err:  # train.py imports this module only for --backend rllib
    raise UsageError(f"--backend rllib needs ray[rllib] ({type(err).__name__}: {err}); accepted: a virtual env with "
                     "the rllib extra (python -m venv .venv-rllib && . .venv-rllib/bin/activate && pip install "
                     "torch==2.13.0 && pip install -e \".[rllib]\")") from None
from baselines.policies.ppo import batched_hard_j
from baselines.policies.rllib import MODULE_ID, ModuleActor, input_bounds, module_dir, policy_input, reader
from baselines.training.rundir import EVAL_SEED, TrainArgs, finish_run, load_hyperparams, prepare_run, resumed_args
from pe_env.config import PEConfig
from pe_env.env import PursuitEvasionEnv

__all__ = ["SeededCopyEnv", "build_algo", "rllib_settings", "train_rllib"]

# Keys of an SB3 hyperparameter block that rllib_settings maps; any other is listed as not applied.
_APPLIED = ("n_envs", "n_timesteps", "policy", "n_steps", "batch_size", "n_epochs", "gamma", "gae_lambda",
            "learning_rate", "clip_range", "ent_coef", "vf_coef", "max_grad_norm", "normalize", "target_acc")
_APPLIED_POLICY_KWARGS = ("net_arch", "activation_fn", "log_std_init")
# The learner's per-iteration statistics kept in evaluations.json's train_returns (RLlib's names).
_LEARNER_STATS = ("policy_loss", "vf_loss", "entropy", "vf_explained_var", "gradients_default_optimizer_global_norm",
                  "default_optimizer_learning_rate")
# The learner's reward factor where SB3's block normalises the reward (VecNormalize's running scale has no RLlib
# knob): BenchMARL's shipped reward_scale (benchmarl.yml), which took its value loss to the policy's order.
NORM_REWARD_SCALE = 0.05
# The resume point: the last checkpoint's name, the sampling env runners' state and the training loop's.
RESUME_FILE = Path("checkpoints") / "resume.pkl"
# What an env runner carries from one sample() to the next besides its module and connectors (which RLlib's
# checkpoint holds) and its vector env (the game copies mid-episode with their generators, the autoreset flags):
# RLlib's episode chunks, the connector output cached for the next forward pass, the episodes its metrics count.
_RUNNER_STATE = ("_ongoing_episodes", "_cached_to_module", "_needs_initial_reset", "_shared_data",
                 "_ongoing_episodes_for_metrics", "_done_episodes_for_metrics")


class SeededCopyEnv(ParallelPettingZooEnv):
    """pe_env as RLlib steps it: one game copy, whose first reset uses the run's seed for that copy.

    ``env_config``: ``config`` (a PEConfig dict), ``seed`` (S), ``copies_per_runner`` (B/K) and, optionally,
    ``unit_box`` (the learner sees the observations mapped onto [-1, 1] from their box, ``policy_input``),
    ``target_acc`` (it sees each observation with the targets' accelerations, read from it and the copy's previous
    one by the env's own ``ObservationReader``, forgotten at every reset: 0 at an episode's first step) and
    ``reward_scale`` (the factor on the rewards it sees; J is scored on the env's own cost). RLlib would
    seed env runner w's copy i with S + w + i, which overlap across runners; copy (w − 1)·B/K + i of the
    run takes S + (w − 1)·B/K + i instead, as SB3's copies do.

    Agents are named by their index 0 … N − 1 (the env's ``agent_i``). RLlib walks each episode's agents as a
    set, and a set of strings iterates in the order of the process's string hashes (``PYTHONHASHSEED``, random
    per process): with the env's names, which agent got which sampled action, and so the whole run, changed
    from one process to the next. A set of small integers iterates in their order.
    """

    def __init__(self, env_config: Any) -> None:
        cfg = PEConfig(**env_config["config"])
        super().__init__(PursuitEvasionEnv(cfg))
        self._names = list(self.par_env.possible_agents)  # index i -> the env's name
        self._index = {name: i for i, name in enumerate(self._names)}
        ids = list(range(len(self._names)))
        self._agent_ids, self.agents, self.possible_agents = set(ids), ids.copy(), ids.copy()
        # Worker 0 is the local runner: it samples only when there are no remote ones.
        copy = (max(env_config.worker_index, 1) - 1) * env_config["copies_per_runner"] + env_config.vector_index
        self._first_seed: int | None = env_config["seed"] + copy
        unit_box, target_acc = bool(env_config.get("unit_box", False)), bool(env_config.get("target_acc", False))
        self._input = policy_input(cfg, unit_box, target_acc)
        self._reader = reader(cfg, target_acc)  # this copy's previous observation (target_acc)
        self._scale = float(env_config.get("reward_scale", 1.0))
        box = self.par_env.observation_space(self._names[0])
        if self._input is not None:
            box = gym.spaces.Box(*input_bounds(cfg, unit_box, target_acc), dtype=np.float32)
        self.observation_spaces = {i: box for i in ids}
        self.action_spaces = {i: self.par_env.action_space(name) for i, name in enumerate(self._names)}
        self.observation_space = gym.spaces.Dict(self.observation_spaces)
        self.action_space = gym.spaces.Dict(self.action_spaces)

    def _indexed(self, per_name: dict[str, Any]) -> dict[Any, Any]:
        return {self._index.get(k, k): v for k, v in per_name.items()}

    def _seen(self, obs: dict[str, np.ndarray]) -> dict[int, np.ndarray]:
        if self._input is None or not obs:
            return self._indexed(obs)
        names = [n for n in self._names if n in obs]
        team = np.stack([obs[n] for n in names])
        # One call for the team; with a reader every agent is in every step's observations (pe_env's are).
        mapped = self._input(team) if self._reader is None else self._input(team, self._reader.read(team))
        return {self._index[n]: row for n, row in zip(names, mapped, strict=True)}

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        first, self._first_seed = self._first_seed, None
        if self._reader is not None:
            self._reader.reset()
        obs, info = self.par_env.reset(seed=first if first is not None else seed, options=options)
        return self._seen(obs), self._indexed(info or {})

    def step(self, action_dict):
        obs, rew, terminated, truncated, info = self.par_env.step(
            {self._names[i]: a for i, a in action_dict.items()})
        terminated, truncated = self._indexed(terminated), self._indexed(truncated)
        terminated["__all__"], truncated["__all__"] = all(terminated.values()), all(truncated.values())
        return (self._seen(obs), {self._index[n]: r * self._scale for n, r in rew.items()}, terminated,
                truncated, self._indexed(info))


def _start(value: Any) -> float:
    """A float, or the start value of the zoo's "lin_X"."""
    return float(value[4:]) if isinstance(value, str) and value.startswith("lin_") else float(value)


def rllib_settings(hp: dict[str, Any], n_agents: int, total_timesteps: int, num_env_runners: int) -> dict[str, Any]:
    """RLlib's PPO settings from an SB3 hyperparameter block.

    One iteration collects ``n_steps`` steps of each of the ``n_envs`` game copies (n_steps·n_envs
    env-steps, N agent-steps each), as one SB3 rollout does; the copies are split evenly over the env
    runners. ``total_timesteps`` counts agent-steps, as SB3's shared mode does.

    Raises:
        UsageError: ``n_envs`` is not a multiple of ``num_env_runners``.
    """
    n_envs, runners = int(hp["n_envs"]), max(num_env_runners, 1)
    if n_envs % runners:
        raise UsageError(f"--n-envs={n_envs} is invalid with --num-env-runners={num_env_runners}; accepted: a "
                         "multiple of the number of env runners (each runs the same number of game copies)")
    n_steps = int(hp.get("n_steps", 2048))
    batch = n_steps * n_envs
    env_steps = math.ceil(total_timesteps / n_agents)
    lr = hp.get("learning_rate", 3e-4)
    policy_kwargs = hp.get("policy_kwargs") or {}
    net = policy_kwargs.get("net_arch", [64, 64])
    norm = hp.get("normalize") or {}
    return {
        "iterations": max(1, math.ceil(env_steps / batch)), "copies_per_runner": n_envs // runners,
        "rollout_fragment_length": n_steps, "train_batch_size_per_learner": batch,
        # RLlib caps a minibatch (agent-steps) at the train batch's env-steps.
        "minibatch_size": min(int(hp.get("batch_size", 64)), batch),
        "num_epochs": int(hp.get("n_epochs", 10)), "gamma": float(hp.get("gamma", 0.99)),
        "lambda_": float(hp.get("gae_lambda", 0.95)), "clip_param": _start(hp.get("clip_range", 0.2)),
        "entropy_coeff": float(hp.get("ent_coef", 0.0)), "vf_loss_coeff": float(hp.get("vf_coef", 0.5)),
        "grad_clip": float(hp.get("max_grad_norm", 0.5)),
        # "lin_X": piecewise linear from X at the first env-step to 0 at the last, as SB3's schedule.
        "lr": [[0, _start(lr)], [env_steps, 0.0]] if isinstance(lr, str) and lr.startswith("lin_") else float(lr),
        # RLlib's value network (not shared, as SB3's pi and vf) repeats the policy's sizes.
        "fcnet_hiddens": list(net["pi"] if isinstance(net, dict) else net),
        "fcnet_activation": policy_kwargs.get("activation_fn", "tanh"),
        # SB3's state-independent log σ and its start value (RLlib's free_log_std starts at 0: σ = 1).
        "log_std_init": float(policy_kwargs.get("log_std_init", 0.0)),
        # VecNormalize's running statistics become fixed maps: the observation box onto [-1, 1], a reward factor.
        "unit_box": bool(norm.get("norm_obs", False)),
        "reward_scale": NORM_REWARD_SCALE if norm.get("norm_reward", False) else 1.0,
        # The targets' accelerations read from two frames (SlotFeatures' target_acc): only when on, so the settings
        # of a run without them read as before the key existed (hyperparams.json, --resume).
        **({"target_acc": True} if hp.get("target_acc", False) else {}),
        "not_applied": sorted([k for k in hp if k not in _APPLIED and k != "policy_kwargs"]
                              + [f"policy_kwargs.{k}" for k in policy_kwargs if k not in _APPLIED_POLICY_KWARGS]),
    }


def build_algo(cfg: PEConfig, settings: dict[str, Any], seed: int, num_env_runners: int):
    """The RLlib PPO algorithm for ``settings`` (``rllib_settings``); Ray must be initialised."""
    import torch
    from ray.rllib.algorithms.ppo import PPOConfig
    from ray.rllib.core.rl_module.default_model_config import DefaultModelConfig
    from ray.rllib.core.rl_module.multi_rl_module import MultiRLModuleSpec
    from ray.rllib.core.rl_module.rl_module import RLModuleSpec

    s = settings
    # DefaultModelConfig shares the encoder between policy and value by default: SB3's block has two networks.
    model = DefaultModelConfig(fcnet_hiddens=s["fcnet_hiddens"], fcnet_activation=s["fcnet_activation"],
                               vf_share_layers=False, free_log_std=True)
    config = (
        PPOConfig()
        # normalize_actions (RLlib's default) maps the Gaussian's sample into the Box and clips it there.
        .environment(SeededCopyEnv, env_config={"config": cfg.to_dict(), "seed": seed,
                                                "copies_per_runner": s["copies_per_runner"],
                                                "unit_box": s["unit_box"], "reward_scale": s["reward_scale"],
                                                **({"target_acc": True} if s.get("target_acc") else {})},
                     normalize_actions=True)
        .framework("torch")
        .env_runners(num_env_runners=num_env_runners, num_envs_per_env_runner=s["copies_per_runner"],
                     rollout_fragment_length=s["rollout_fragment_length"])
        .multi_agent(policies={MODULE_ID}, policy_mapping_fn=lambda agent_id, *args, **kwargs: MODULE_ID)
        .rl_module(rl_module_spec=MultiRLModuleSpec(rl_module_specs={MODULE_ID: RLModuleSpec(model_config=model)}))
        .training(train_batch_size_per_learner=s["train_batch_size_per_learner"], minibatch_size=s["minibatch_size"],
                  num_epochs=s["num_epochs"], gamma=s["gamma"], lambda_=s["lambda_"], clip_param=s["clip_param"],
                  entropy_coeff=s["entropy_coeff"], vf_loss_coeff=s["vf_loss_coeff"], grad_clip=s["grad_clip"],
                  lr=s["lr"],
                  # SB3 does not clip the value loss; RLlib's default (10) would, on returns of order 100.
                  vf_clip_param=float("inf"),
                  # Nor does it add a KL penalty (RLlib's default adds one, coefficient 0.2).
                  use_kl_loss=False)
        .debugging(seed=seed)
    )
    algo = config.build_algo()

    def start_log_std(learner) -> None:
        with torch.no_grad():
            learner.module[MODULE_ID].pi.log_std.fill_(s["log_std_init"])

    # The learner's module holds the weights; the env runners get them as after every update.
    algo.learner_group.foreach_learner(start_log_std)
    algo.env_runner_group.sync_weights(from_worker_or_learner_group=algo.learner_group, inference_only=True)
    return algo


def _rng_state() -> dict[str, Any]:
    """The process's global generators (RLlib's exploration samples from torch's; its minibatches shuffle)."""
    import torch

    return {"numpy": np.random.get_state(), "random": random.getstate(), "torch": torch.get_rng_state()}  # noqa: NPY002


def _set_rng_state(rng: dict[str, Any]) -> None:
    import torch

    np.random.set_state(rng["numpy"])  # noqa: NPY002
    random.setstate(rng["random"])
    torch.set_rng_state(rng["torch"])


def _runner_state(runner: Any) -> bytes:
    """One env runner's state between two iterations (``_RUNNER_STATE``, its metrics, its process's generators)."""
    from ray import cloudpickle

    # The vector env's make-functions are a generator spent at its construction, and not state.
    env = {k: v for k, v in vars(runner.env).items() if k != "env_fns"}
    return cloudpickle.dumps({"attrs": {k: getattr(runner, k) for k in _RUNNER_STATE}, "env": env,
                              "metrics": runner.metrics.get_state(), "rng": _rng_state()})


def _set_runner_state(runner: Any, blob: bytes) -> None:
    from ray import cloudpickle

    state = cloudpickle.loads(blob)
    for k, v in state["attrs"].items():
        setattr(runner, k, v)
    vars(runner.env).update(state["env"])
    runner.metrics.set_state(state["metrics"])
    _set_rng_state(state["rng"])


def _runner_states(algo: Any, num_env_runners: int) -> list[bytes]:
    """The sampling env runners' states: the local one without remote runners, else each remote one's."""
    if num_env_runners == 0:
        return [_runner_state(algo.env_runner)]
    return algo.env_runner_group.foreach_env_runner(_runner_state, local_env_runner=False)


def _set_runner_states(algo: Any, num_env_runners: int, blobs: list[bytes]) -> None:
    if num_env_runners == 0:
        _set_runner_state(algo.env_runner, blobs[0])
    else:
        algo.env_runner_group.foreach_env_runner(_set_runner_state, kwargs=[{"blob": b} for b in blobs],
                                                 local_env_runner=False)


def _check(args: TrainArgs) -> None:
    """Refuse the flags the RLlib path does not take, naming them."""
    if args.mode != "shared":
        raise UsageError(f"--mode={args.mode!r} is invalid with --backend rllib; accepted: shared (one policy for "
                         "every agent)")
    if args.ship:
        raise UsageError("--ship is invalid with --backend rllib; accepted: --backend sb3 (the packaged models are "
                         "SB3's)")
    if args.device != "cpu":
        raise UsageError(f"--device={args.device!r} is invalid with --backend rllib; accepted: cpu")
    if args.recipe is not None:
        # A recipe's keys are the user's choice: one the RLlib path has no knob for is refused, not listed as
        # not applied (as the shipped block's SB3-only keys are).
        block = load_hyperparams(args.hyperparams, args.scenario)
        keys = {k: v for k, v in load_hyperparams(args.hyperparams, args.scenario, args.recipe).items()
                if k not in block or block[k] != v}
        bad = [k for k in keys if k not in _APPLIED and k != "policy_kwargs"]
        old_kwargs = block.get("policy_kwargs") or {}
        bad += [f"policy_kwargs.{k}" for k, v in (keys.get("policy_kwargs") or {}).items()
                if k not in _APPLIED_POLICY_KWARGS and old_kwargs.get(k, object()) != v]
        if bad:
            raise UsageError(f"--recipe={args.recipe!r} sets {sorted(bad)}, which --backend rllib does not apply; "
                             f"accepted: a recipe of {sorted(_APPLIED)} and policy_kwargs "
                             f"{sorted(_APPLIED_POLICY_KWARGS)}")


def _write_resume(path: Path, state: dict[str, Any]) -> None:
    from ray import cloudpickle

    write_atomic(path, cloudpickle.dumps(state))


def _load_resume(path: Path) -> dict[str, Any]:
    """The resume point ``_write_resume`` wrote."""
    from ray import cloudpickle

    return cloudpickle.loads(path.read_bytes())


def train_rllib(args: TrainArgs) -> Path:
    """Train with RLlib, evaluate on the dev seeds and write the run directory; returns its path.

    The run directory holds config.json, args.json, hyperparams.json (RLlib's settings), evaluations.json
    (as SB3's, plus per iteration ``train_returns``: the mean training return per team, as RLlib's episode
    return sums the agents', the policy's mean scale σ and the learner's losses, entropy, explained variance,
    gradient norm and learning rate), best_module/ (the RLModule best on the evaluation seeds), checkpoint/
    (the final algorithm), checkpoints/ (every ``checkpoint_freq`` agent-steps, with the resume point
    ``checkpoints/resume.pkl``) and training_curve.png. ``args.resume`` continues a killed run from its resume
    point: RLlib's checkpoint (module, optimiser, connectors, counters) plus what it leaves out, the env runners'
    game copies and episodes, the global generators and the loop's evaluations, so the run ends as if never
    killed. ``train_seconds`` then sums the run's pieces up to the resume point and after it.

    Raises:
        UsageError: an argument is refused (before any work starts), naming its flag.
    """
    import ray
    import torch

    resume = None
    if args.resume:
        args = resumed_args(args, RESUME_FILE)
        run_dir = Path(args.out)
        resume = _load_resume(run_dir / RESUME_FILE)
    _check(args)
    if resume is None:
        run_dir = prepare_run(replace(args, out=args.out or f"runs/rllib_{args.scenario}_seed{args.seed}"))
    hp = load_hyperparams(args.hyperparams, args.scenario, args.recipe)
    if args.n_envs is not None:
        hp["n_envs"] = args.n_envs
    cfg = parse_config(args.scenario, args.config)
    total = int(float(hp["n_timesteps"] if args.total_timesteps is None else args.total_timesteps))
    settings = rllib_settings(hp, cfg.n_agents, total, args.num_env_runners)
    if resume is None:
        write_atomic(run_dir / "config.json", cfg.to_json())
        write_atomic(run_dir / "args.json", json.dumps({**asdict(args), "out": str(run_dir), "total_timesteps": total,
                                                       "n_envs": int(hp["n_envs"])}, indent=2))
        write_atomic(run_dir / "hyperparams.json", json.dumps(settings, indent=2))
    elif json.loads((run_dir / "hyperparams.json").read_text()) != json.loads(json.dumps(settings)):
        raise UsageError(f"--resume={args.resume!r}: the settings this code builds from "
                         f"{args.hyperparams or 'ppo.yml'} differ from the run's hyperparams.json; accepted: a run "
                         "whose settings are unchanged")
    torch.set_num_threads(1)
    started = not ray.is_initialized()
    if started:
        ray.init(address=args.address, include_dashboard=False, log_to_driver=args.verbose > 0)
    algo = build_algo(cfg, settings, args.seed, args.num_env_runners)
    history: list[dict[str, Any]] = []
    returns: list[dict[str, float]] = []
    steps, next_eval, next_ckpt, first = 0, 0, args.checkpoint_freq, 0
    t0 = time.perf_counter()
    if resume is not None:
        algo.restore_from_path((run_dir / "checkpoints" / resume["checkpoint"]).resolve())
        _set_runner_states(algo, args.num_env_runners, resume["runners"])
        _set_rng_state(resume["rng"])
        history, returns = resume["history"], resume["returns"]
        steps, next_eval, next_ckpt, first = resume["steps"], resume["next_eval"], resume["next_ckpt"], resume["it"]
        t0 -= resume["train_seconds"]

    def evaluate(steps: int) -> None:
        target_acc = settings.get("target_acc", False)
        actor = ModuleActor(algo.get_module(MODULE_ID), policy_input(cfg, settings["unit_box"], target_acc),
                            reader(cfg, target_acc))
        j = batched_hard_j(actor, cfg, EVAL_SEED, args.eval_episodes)
        history.append({"timesteps": steps, "wall_s": time.perf_counter() - t0, "J_mean": float(j.mean()),
                        "J_std": float(j.std()), "J": j.tolist()})
        if history[-1]["J_mean"] <= min(h["J_mean"] for h in history):
            algo.get_module(MODULE_ID).save_to_path(module_dir(run_dir, "best"))

    for it in range(first, settings["iterations"]):
        if args.eval_freq > 0 and steps >= next_eval:
            evaluate(steps)
            next_eval += args.eval_freq
        result = algo.train()
        runners, learner = result["env_runners"], result.get("learners", {}).get(MODULE_ID, {})
        # Agent-steps, SB3's shared-mode timesteps: every agent acts at every env-step.
        steps = int(runners["num_env_steps_sampled_lifetime"]) * cfg.n_agents
        # RLlib reports NaN for both when no episode ended in the iteration's samples: None and 0 here, no NaN.
        ret, episodes = float(runners.get("episode_return_mean", math.nan)), float(runners.get("num_episodes", 0))
        returns.append({"iteration": it + 1, "timesteps": steps, "wall_s": time.perf_counter() - t0,
                        # Per team, in the env's units (the learner's rewards carry the reward factor).
                        "team_return_mean": ret / (cfg.n_agents * settings["reward_scale"])
                        if math.isfinite(ret) else None,
                        "episodes": int(episodes) if math.isfinite(episodes) else 0,
                        # The Gaussian's mean scale σ (the free log σ, the module the env runners act with).
                        "scale_mean": float(torch.exp(algo.get_module(MODULE_ID).pi.log_std.detach()).mean()),
                        **{k: float(learner[k]) for k in _LEARNER_STATS if k in learner}})
        if args.verbose:
            ret = returns[-1]["team_return_mean"]
            print(f"iteration {it + 1}/{settings['iterations']}: {steps} agent-steps, mean team return "
                  + ("– (no episode ended)" if ret is None else f"{ret:.2f}"))
        if steps >= next_ckpt:
            name = f"iter_{it + 1:05d}"
            algo.save_to_path((run_dir / "checkpoints" / name).resolve())
            next_ckpt += args.checkpoint_freq
            # Written after the checkpoint it names: a kill in between leaves the previous point whole.
            _write_resume(run_dir / RESUME_FILE, {
                "checkpoint": name, "it": it + 1, "steps": steps, "next_eval": next_eval, "next_ckpt": next_ckpt,
                "history": history, "returns": returns, "train_seconds": time.perf_counter() - t0,
                "runners": _runner_states(algo, args.num_env_runners), "rng": _rng_state()})
    train_s = time.perf_counter() - t0
    if not history or history[-1]["timesteps"] != steps:
        evaluate(steps)
    algo.save_to_path((run_dir / "checkpoint").resolve())  # absolute, as module_dir
    write_atomic(run_dir / "evaluations.json", json.dumps({
        "eval_seed": EVAL_SEED, "train_seconds": train_s, "total_timesteps": steps, "history": history,
        "train_returns": returns, "warm_start": {}, "references": {}}, indent=2))
    algo.stop()
    if started:
        ray.shutdown()
    finish_run(run_dir, [n for n in args.references.split(",") if n])
    return run_dir
