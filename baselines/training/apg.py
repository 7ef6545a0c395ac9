"""``train.py --backend apg``: a policy trained through the game (analytic policy gradients).

A deterministic shared MLP (``baselines.policies.apg.ActorNet``) acts for every agent on its ``SlotFeatures``
input. B game copies step as tensors (``pe_env.batched_torch.TorchBatchedPursuitEvasion``), which do not detach:
the smooth step cost ``info["cost_smooth"]``, eqs. (27)–(30) integrated as (12), is differentiable in the actions,
and summed over the horizon it is the smooth J of eq. (10). Each iteration backpropagates it into the net's
parameters (Adam, the gradient's norm clipped). α of the smooth indicators rises on a schedule, the oracle's
continuation (``baselines.policies.oracle``) done by gradient descent: the env pays the smooth cost at the α of its
config (``PEConfig.alpha``), so the schedule swaps ``env.config`` for ``replace(config, alpha=α)``, as
``PEVecEnv.set_cost`` does.

Variants (``hyperparams/apg.yml``):

- ``window``: None backpropagates through whole episodes; h > 0 plays short windows of h steps (SHAC, Xu et al.
  2022): the graph is cut after each window, whose cost is bootstrapped by a learned critic V(s) of the global
  state (training only; the actor reads observations), fitted on the windows' returns.
- ``obs_grad``: follow the gradient through the policy's input as well (the observations depend on the agents'
  positions), or only through the dynamics.
- ``warm_start``: the actor starts from a run directory (an SB3 student's actor where the shapes match, or another
  APG run), or from a clone of a heuristic's actions fitted first.

Every iteration's smooth J is the one at its α; model selection plays the hard J on the dev seeds through the numpy
env (``batched_hard_j``), as the other backends do. Seeds: copy i starts from seed S + i and continues its own
generator (``baselines.training.rundir``).
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch
import yaml

from baselines.cli import UsageError, parse_config
from baselines.files import atomic_path, write_atomic
from baselines.policies.apg import FEATURE_KEYS, MODEL_FILES, ActorNet, APGActor, make_features
from baselines.policies.features import SlotFeatures, target_order
from baselines.policies.ppo import batched_hard_j
from baselines.training.curriculum import CurriculumSpec
from baselines.training.rundir import (
    EVAL_SEED,
    TrainArgs,
    check_device,
    finish_run,
    load_hyperparams,
    prepare_run,
    resumed_args,
)
from pe_env.batched_torch import TorchBatchedPursuitEvasion
from pe_env.config import PEConfig
from pe_env.observation import observation_slots, slot_bounds, slot_slice, state_slots

__all__ = ["DEFAULT_HYPERPARAMS", "RESUME_FILE", "APGSpec", "CriticNet", "apg_spec", "episode_smooth_cost",
           "play_window", "train_apg"]

DEFAULT_HYPERPARAMS = Path(__file__).resolve().parent / "hyperparams" / "apg.yml"
RESUME_FILE = Path("checkpoints") / "resume.pt"
_BLOCK_KEYS = ("n_envs", "iterations", "net", "features", "alpha", "learning_rate", "max_grad_norm", "window",
               "gamma", "critic", "obs_grad", "warm_start", "dtype")
_DTYPES = {"float32": torch.float32, "float64": torch.float64}
_CLONE_KEYS = ("clone", "episodes", "epochs", "batch_size", "learning_rate")


@dataclass(frozen=True)
class APGSpec:
    """An APG run's settings, checked (``apg_spec`` builds it from a block of ``hyperparams/apg.yml``).

    Attributes:
        n_envs: B, the game copies of a batch (training seeds S .. S + B − 1).
        iterations: gradient steps of the actor; each plays one window (a whole episode without ``window``).
        width, depth: the actor's hidden units per layer and hidden layers (tanh).
        features: ``SlotFeatures`` settings (``FEATURE_KEYS``): agent_ids, sort_targets, claims, target_acc.
        alpha_start, alpha_end: α of the smooth indicators (27) at the first iteration and from the end of the ramp
            on, 1/km (α_end ≥ α_start > 0).
        alpha_ramp: share of the iterations over which α rises geometrically (the oracle's continuation), in (0, 1].
        learning_rate: the actor's Adam step size.
        max_grad_norm: the bound of the actor gradient's norm (clipped to it).
        window: h ≥ 1, steps per window (SHAC); a window ends at the latest at its episode's end, so h ≥ T plays
            whole episodes (with a critic that never bootstraps); None: whole episodes, no critic.
        gamma: discount of the window's costs and of its bootstrap, in (0, 1]; 1 is the game's own objective (10).
        critic: the value net of the windows: width, depth, learning_rate, epochs (full-batch fits per window).
        obs_grad: follow the gradient through the policy's input (the observation block; claims are then refused).
        warm_start: None, {"run": RUN_DIR} or {"clone": POLICY, "episodes", "epochs", "batch_size",
            "learning_rate"}.
        dtype: the torch env's dtype, "float32" or "float64".
    """

    n_envs: int = 32
    iterations: int = 300
    width: int = 128
    depth: int = 2
    features: dict[str, Any] = field(default_factory=lambda: {"agent_ids": True, "sort_targets": "index",
                                                              "claims": False, "target_acc": True})
    alpha_start: float = 3.0
    alpha_end: float = 100.0
    alpha_ramp: float = 1.0
    learning_rate: float = 1e-3
    max_grad_norm: float = 1.0
    window: int | None = None
    gamma: float = 1.0
    critic: dict[str, Any] = field(default_factory=lambda: {"width": 128, "depth": 2, "learning_rate": 1e-3,
                                                            "epochs": 4})
    obs_grad: bool = True
    warm_start: dict[str, Any] | None = None
    dtype: str = "float32"

    def alpha_at(self, iteration: int) -> float:
        """α at ``iteration`` (0-based): geometric from alpha_start to alpha_end over the ramp, then held."""
        progress = min(iteration / max(1.0, self.alpha_ramp * (self.iterations - 1)), 1.0)
        return float(CurriculumSpec(self.alpha_start, self.alpha_end, 1.0).alpha_at(progress))

    def window_steps(self, cfg: PEConfig) -> int:
        """Steps of a full window: min(h, T), or T without windows."""
        return cfg.n_steps if self.window is None else min(self.window, cfg.n_steps)


def _integer(hp: dict[str, Any], key: str, low: int, high: int, name: str | None = None) -> int:
    val = hp[key]
    if isinstance(val, bool) or not isinstance(val, (int, np.integer)) or not low <= val <= high:
        raise ValueError(f"{name or key}={val!r} is invalid; accepted: an integer in [{low}, {high:g}]")
    return int(val)


def _number(hp: dict[str, Any], key: str, low: float, high: float, name: str | None = None,
            low_open: bool = True) -> float:
    val = hp[key]
    ok = not isinstance(val, bool) and isinstance(val, (int, float)) and math.isfinite(val) \
        and (val > low if low_open else val >= low) and val <= high
    if not ok:
        bracket = "(" if low_open else "["
        raise ValueError(f"{name or key}={val!r} is invalid; accepted: a number in {bracket}{low:g}, {high:g}]")
    return float(val)


def _mapping(hp: dict[str, Any], key: str, known: tuple[str, ...]) -> dict[str, Any]:
    val = hp.get(key) or {}
    if not isinstance(val, dict):
        raise ValueError(f"{key}={val!r} is invalid; accepted: a mapping of {list(known)}")
    unknown = sorted(set(val) - set(known))
    if unknown:
        raise ValueError(f"{key} has unknown keys {unknown}; accepted: {list(known)}")
    return dict(val)


def apg_spec(hp: dict[str, Any], cfg: PEConfig) -> APGSpec:
    """The checked settings of a hyperparameter block for the game ``cfg``.

    Raises:
        ValueError: (one line) an unknown key, or a value out of its range, named with the accepted range.
    """
    unknown = sorted(set(hp) - set(_BLOCK_KEYS))
    if unknown:
        raise ValueError(f"unknown keys {unknown}; accepted: {list(_BLOCK_KEYS)}")
    d = APGSpec()
    full = {**asdict(d), **{k: v for k, v in hp.items() if k not in ("net", "alpha", "features", "critic")}}
    net = _mapping(hp, "net", ("width", "depth"))
    alpha = _mapping(hp, "alpha", ("start", "end", "ramp"))
    feats = {**d.features, **_mapping(hp, "features", FEATURE_KEYS)}
    critic = {**d.critic, **_mapping(hp, "critic", tuple(d.critic))}
    out: dict[str, Any] = {
        "n_envs": _integer(full, "n_envs", 1, 100_000),
        "iterations": _integer(full, "iterations", 1, 10_000_000),
        "width": _integer({"w": net.get("width", d.width)}, "w", 1, 4096, "net.width"),
        "depth": _integer({"d": net.get("depth", d.depth)}, "d", 1, 16, "net.depth"),
        "learning_rate": _number(full, "learning_rate", 0.0, 1.0),
        "max_grad_norm": _number(full, "max_grad_norm", 0.0, 1e9),
        "gamma": _number(full, "gamma", 0.0, 1.0),
    }
    start = _number({"a": alpha.get("start", d.alpha_start)}, "a", 0.0, 1e6, "alpha.start")
    out.update(alpha_start=start,
               alpha_end=_number({"a": alpha.get("end", d.alpha_end)}, "a", start, 1e6, "alpha.end", low_open=False),
               alpha_ramp=_number({"a": alpha.get("ramp", d.alpha_ramp)}, "a", 0.0, 1.0, "alpha.ramp"))
    window = full["window"]
    out["window"] = None if window is None else _integer(full, "window", 1, 1_000_000)
    out["critic"] = {"width": _integer(critic, "width", 1, 4096, "critic.width"),
                     "depth": _integer(critic, "depth", 1, 16, "critic.depth"),
                     "learning_rate": _number(critic, "learning_rate", 0.0, 1.0, "critic.learning_rate"),
                     "epochs": _integer(critic, "epochs", 1, 10_000, "critic.epochs")}
    for key in ("agent_ids", "claims", "target_acc"):
        if not isinstance(feats[key], bool):
            raise ValueError(f"features.{key}={feats[key]!r} is invalid; accepted: true or false")
    try:
        make_features(cfg, feats)
    except ValueError as err:
        raise ValueError(f"features.{err}") from None
    out["features"] = feats
    if not isinstance(full["obs_grad"], bool):
        raise ValueError(f"obs_grad={full['obs_grad']!r} is invalid; accepted: true or false")
    out["obs_grad"] = full["obs_grad"]
    if full["dtype"] not in _DTYPES:
        raise ValueError(f"dtype={full['dtype']!r} is invalid; accepted: {sorted(_DTYPES)}")
    out["dtype"] = full["dtype"]
    out["warm_start"] = _warm_start_spec(full["warm_start"])
    spec = APGSpec(**out)
    _check_obs_grad(spec)
    return spec


def _check_obs_grad(spec: APGSpec) -> None:
    if spec.obs_grad and spec.features["claims"]:
        raise ValueError("obs_grad=True is invalid with features.claims=True; accepted: obs_grad false, or claims "
                         "false (the gradient through the input follows the observation block only)")


def _warm_start_spec(raw: Any) -> dict[str, Any] | None:
    """The checked ``warm_start`` value: None, {"run": path} or a clone's settings with their defaults."""
    if raw is None:
        return None
    if not isinstance(raw, dict) or not (set(raw) == {"run"} or "clone" in raw):
        raise ValueError(f"warm_start={raw!r} is invalid; accepted: null, {{run: RUN_DIR}} or {{clone: POLICY, "
                         "episodes, epochs, batch_size, learning_rate}}")
    if "run" in raw:
        if not isinstance(raw["run"], str) or not raw["run"]:
            raise ValueError(f"warm_start.run={raw['run']!r} is invalid; accepted: a run directory's path")
        return {"run": raw["run"]}
    unknown = sorted(set(raw) - set(_CLONE_KEYS))
    if unknown:
        raise ValueError(f"warm_start has unknown keys {unknown}; accepted: {list(_CLONE_KEYS)} or run")
    from baselines.evaluation.registry import POLICIES

    clone = {"episodes": 32, "epochs": 100, "batch_size": 4096, "learning_rate": 1e-3, **raw}
    if clone["clone"] not in POLICIES:
        raise ValueError(f"warm_start.clone={clone['clone']!r} is invalid; accepted: a registered policy "
                         f"({', '.join(sorted(POLICIES))})")
    return {"clone": clone["clone"],
            "episodes": _integer(clone, "episodes", 1, 10_000, "warm_start.episodes"),
            "epochs": _integer(clone, "epochs", 1, 100_000, "warm_start.epochs"),
            "batch_size": _integer(clone, "batch_size", 1, 10_000_000, "warm_start.batch_size"),
            "learning_rate": _number(clone, "learning_rate", 0.0, 1.0, "warm_start.learning_rate")}


class CriticNet(torch.nn.Module):
    """V(s): the smooth cost-to-go of a copy's global state (``env.state()``), for the windows' bootstrap.

    The state is mapped onto [−1, 1] by its bounds (``state_slots``); the output is in units of ``out_scale``, set
    from the first window's returns (0 until then: V = 0), so the net sees targets of order 1.

    Shapes: ``forward`` maps (..., S) float32 states to (...) costs, in J's units.
    """

    def __init__(self, cfg: PEConfig, width: int, depth: int) -> None:
        super().__init__()
        low, high = slot_bounds(state_slots(cfg))
        self.register_buffer("shift", torch.as_tensor((low + high) / 2))
        self.register_buffer("scale", torch.as_tensor((high - low) / 2))
        self.register_buffer("out_scale", torch.zeros(()))
        layers: list[torch.nn.Module] = []
        for k in range(depth):
            layers += [torch.nn.Linear(low.size if k == 0 else width, width), torch.nn.Tanh()]
        self.net = torch.nn.Sequential(*layers, torch.nn.Linear(width, 1))

    def forward(self, s: torch.Tensor) -> torch.Tensor:
        """(..., S) → (...) cost-to-go."""
        return self.out_scale * self.net((s - self.shift) / self.scale)[..., 0]


def _actor_net(cfg: PEConfig, features: SlotFeatures, spec: APGSpec) -> ActorNet:
    """A fresh actor whose inputs are mapped onto [−1, 1] by their bounds (``SlotFeatures.bounds``)."""
    low, high = features.bounds(*slot_bounds(observation_slots(cfg)))
    return ActorNet(low.size, spec.width, spec.depth, (low + high) / 2, np.maximum((high - low) / 2, 1e-6))


def _observation_block(features: SlotFeatures, obs: torch.Tensor, obs_np: np.ndarray) -> torch.Tensor:
    """(B, N, D) the observation block of the policy's input as a function of ``obs`` that autograd follows.

    It is ``obs`` itself, or with ``sort_targets`` its target blocks (relative positions and velocities) in the order
    ``features.sort_targets`` puts them (``target_order``, piecewise constant in the positions, so not
    differentiated).
    """
    if features.sort_targets == "index":
        return obs
    cfg = features.cfg
    idx = target_order(cfg, obs_np, features.sort_targets)  # (B, N, M)
    cols = np.broadcast_to(np.arange(obs_np.shape[-1]), obs_np.shape).copy()
    for name in ("target_rel_pos", "target_vel"):
        at = slot_slice(observation_slots(cfg), name)
        cols[..., at] = at.start + (2 * idx[..., None] + np.arange(2)).reshape(idx.shape[:-1] + (-1,))
    return torch.gather(obs, -1, torch.as_tensor(cols, device=obs.device))


def _act(net: ActorNet, actor: APGActor, obs: torch.Tensor, obs_grad: bool) -> torch.Tensor:
    """(B, N, 2) actions of observations (B, N, D) on the env's device; differentiable in ``net``'s parameters, and
    with ``obs_grad`` in ``obs`` (straight through: the input's value is ``SlotFeatures``', its derivative with
    respect to ``obs`` that of its observation block)."""
    obs_np = obs.detach().cpu().numpy()
    x = torch.as_tensor(actor.inputs(obs_np), device=obs.device)
    if obs_grad and obs.requires_grad:
        block = _observation_block(actor.features, obs, obs_np)
        x = x + torch.nn.functional.pad(block - block.detach(), (0, x.shape[-1] - block.shape[-1]))
    return net(x)


def play_window(env: TorchBatchedPursuitEvasion, net: ActorNet, actor: APGActor, obs: torch.Tensor, steps: int,
                obs_grad: bool, states: bool = False) -> tuple[torch.Tensor, torch.Tensor | None, torch.Tensor]:
    """Play ``steps`` steps of every copy with the net, keeping the graph.

    Args:
        env: the torch env, its copies at the same step with at least ``steps`` steps left.
        net: the shared actor.
        actor: its observation reader and ``SlotFeatures`` (``APGActor``), the frame before remembered.
        obs: (B, N, D) the copies' observations now.
        steps: h, the steps to play.
        obs_grad: follow the gradient through the policy's input (``_act``).
        states: also return the global states.

    Returns:
        (smooth step costs (h, B), ∫L dt of eqs. (12), (27)–(30) at the env's α, differentiable in the net's
        parameters; the global states (h + 1, B, S) at the window's steps, or None; the observations after it).
    """
    costs, seen = [], [env.state()] if states else None
    for _ in range(steps):
        obs, _, _, info = env.step(_act(net, actor, obs, obs_grad))
        costs.append(info["cost_smooth"])
        if states:
            seen.append(env.state())
    return torch.stack(costs), None if seen is None else torch.stack(seen), obs


def episode_smooth_cost(net: ActorNet, features: SlotFeatures, seed: int, num_envs: int, alpha: float,
                        obs_grad: bool = True, device: str = "cpu", dtype: torch.dtype = torch.float64) -> torch.Tensor:
    """The smooth J of eq. (10) with the counts (29)–(30) at ``alpha``, of whole episodes played by the net.

    Copies seeded seed .. seed + num_envs − 1 (the numpy env's episodes of those seeds), differentiable in the net's
    parameters.

    Returns:
        (num_envs,) smooth J, in J's units.
    """
    env = TorchBatchedPursuitEvasion(replace(features.cfg, alpha=float(alpha)), num_envs, device=device, dtype=dtype)
    costs, _, _ = play_window(env, net, APGActor(net, features), env.reset(seed=seed), features.cfg.n_steps, obs_grad)
    return costs.sum(0)


def _window_returns(costs: torch.Tensor, tail: torch.Tensor, gamma: float) -> torch.Tensor:
    """(h, B) discounted returns to the window's end, G_t = Σ_{k≥t} γ^{k−t} c_k + γ^{h−t} tail, from the step costs
    (h, B) and the bootstrap (B,) at the window's end (0 where the episode ended)."""
    out, acc = [], tail
    for c in reversed(costs.unbind(0)):
        acc = c + gamma * acc
        out.append(acc)
    return torch.stack(out[::-1])


def _fit_critic(critic: CriticNet, opt: torch.optim.Optimizer, states: torch.Tensor, returns: torch.Tensor,
                epochs: int) -> float:
    """Fit V(s_t) to the window's returns G_t (full batch, ``epochs`` Adam steps); the last loss, in units of
    ``out_scale``²."""
    s, g = states.detach().reshape(-1, states.shape[-1]), returns.detach().reshape(-1).to(states.dtype)
    if float(critic.out_scale) == 0.0:
        critic.out_scale.fill_(float(g.abs().mean()) + 1e-6)
    loss = torch.zeros(())
    for _ in range(epochs):
        loss = torch.mean(((critic(s) - g) / critic.out_scale) ** 2)
        opt.zero_grad()
        loss.backward()
        opt.step()
    return loss.item()


def _check(args: TrainArgs) -> None:
    """Refuse the flags the APG path does not take, naming them."""
    if args.mode != "shared":
        raise UsageError(f"--mode={args.mode!r} is invalid with --backend apg; accepted: shared (one net acts for "
                         "every agent)")
    if args.ship:
        raise UsageError("--ship is invalid with --backend apg; accepted: --backend sb3 (the packaged models are "
                         "SB3's)")
    if args.num_env_runners != 1 or args.address is not None:
        raise UsageError(f"--num-env-runners={args.num_env_runners} / --address={args.address!r} is invalid with "
                         "--backend apg; accepted: these flags with --backend rllib only")


def _settings(args: TrainArgs, cfg: PEConfig) -> APGSpec:
    """The run's checked settings (``--n-envs`` and ``--total-timesteps`` over the block's); UsageError naming
    --hyperparams or --recipe."""
    try:
        hp = load_hyperparams(args.hyperparams, args.scenario, args.recipe)
    except (OSError, yaml.YAMLError, ValueError, TypeError) as err:
        flag = f"--recipe={args.recipe!r}" if str(err).startswith("recipe=") else f"--hyperparams={args.hyperparams!r}"
        raise UsageError(f"{flag}: {' '.join(str(err).split())}; accepted: a YAML file of apg blocks keyed by "
                         "scenario") from None
    if args.n_envs is not None:
        hp["n_envs"] = args.n_envs
    try:
        spec = apg_spec(hp, cfg)
    except ValueError as err:
        flag = f"--recipe={args.recipe!r}" if args.recipe else f"--hyperparams={args.hyperparams!r}"
        raise UsageError(f"{flag}: {err}") from None
    if args.total_timesteps is not None:  # agent-steps, rounded up to whole iterations
        per = spec.n_envs * spec.window_steps(cfg) * cfg.n_agents
        spec = replace(spec, iterations=max(1, math.ceil(args.total_timesteps / per)))
    return spec


def _warm_from_run(path: Path, cfg: PEConfig, spec: APGSpec) -> tuple[APGSpec, ActorNet | None, dict[str, Any]]:
    """The warm start's features and actor from a run directory: an APG run's actor as it is, or an SB3 PPO run's
    actor (its policy net and action net) copied layer by layer where the shapes match, its observation
    normalisation (VecNormalize's mean, variance and clip) as the input's shift, scale and clip.

    The run's feature settings replace the block's, so that each input means what it meant to the run, and so do
    its hidden layers' width and depth when they are all alike. The SB3 actor's mean is clipped into [−1, 1] where
    this one's is squashed by tanh, so the start plays tanh of the run's mean.

    Raises:
        ValueError: not a shared-mode run on this game's shapes, or one whose input the APG actor cannot read
            (a centralised critic's state, the previous action, a residual base).
    """
    args_file = path / "args.json"
    if not args_file.is_file():
        raise ValueError(f"warm_start.run={str(path)!r} is not a train.py run directory (no args.json)")
    run_args = json.loads(args_file.read_text())
    run_cfg = PEConfig(**json.loads((path / "config.json").read_text()))
    if (run_cfg.n_agents, run_cfg.n_targets, run_cfg.n_observers) != (cfg.n_agents, cfg.n_targets, cfg.n_observers):
        raise ValueError(f"warm_start.run={str(path)!r} was trained with (N, M, P) = "
                         f"{(run_cfg.n_agents, run_cfg.n_targets, run_cfg.n_observers)}; accepted: this game's")
    if (path / MODEL_FILES["best"]).is_file():
        net = ActorNet.from_saved(torch.load(path / MODEL_FILES["best"], map_location="cpu", weights_only=True))
        feats = {k: run_args[k] for k in FEATURE_KEYS}
        return replace(spec, features=feats, width=net.width, depth=net.depth), net, {"warm_start": str(path)}
    bad = [k for k, ok in (("mode", run_args.get("mode") == "shared"), ("critic", run_args.get("critic") == "own"),
                           ("prev_action", not run_args.get("prev_action")), ("residual", not run_args.get("residual")))
           if not ok]
    if bad or not (path / "best_model.zip").is_file():
        raise ValueError(f"warm_start.run={str(path)!r} is invalid ({', '.join(bad) or 'no best_model.zip'}); "
                         "accepted: an APG run, or an SB3 run of mode shared, critic own, no prev_action or residual")
    import pickle

    from stable_baselines3 import PPO

    feats = {"agent_ids": bool(run_args.get("agent_ids", False)), "sort_targets": run_args.get("sort_targets", False),
             "claims": bool(run_args.get("claims", False)), "target_acc": bool(run_args.get("target_acc", False))}
    sd = PPO.load(path / "best_model.zip", device="cpu").policy.state_dict()
    hidden = [v.shape[0] for k, v in sd.items() if k.startswith("mlp_extractor.policy_net.") and k.endswith("weight")]
    # The run's hidden layers when they are alike (an ActorNet's are), so that every layer can be copied.
    spec = replace(spec, features=feats, **({"width": hidden[0], "depth": len(hidden)} if len(set(hidden)) == 1
                                            else {}))
    _check_obs_grad(spec)
    net = _actor_net(cfg, make_features(cfg, feats), spec)
    norm = path / "best_vecnormalize.pkl"
    if norm.is_file():
        vn = pickle.loads(norm.read_bytes())
        if vn.norm_obs:
            net.shift.copy_(torch.as_tensor(vn.obs_rms.mean, dtype=torch.float32))
            net.scale.copy_(torch.as_tensor(np.sqrt(vn.obs_rms.var + vn.epsilon), dtype=torch.float32))
            net.clip = float(vn.clip_obs)
    mine = net.state_dict()
    copied, skipped = [], []
    for key, value in sd.items():
        name = key.replace("mlp_extractor.policy_net.", "body.").replace("action_net.", "head.")
        if name in mine and name not in ("shift", "scale") and mine[name].shape == value.shape:
            mine[name] = value.float()
            copied.append(name)
        elif key.startswith(("mlp_extractor.policy_net.", "action_net.")):
            skipped.append(name)
    net.load_state_dict(mine)
    return spec, net, {"warm_start": str(path), "copied": copied, "skipped": skipped}


def _clone(net: ActorNet, features: SlotFeatures, ws: dict[str, Any], seed: int) -> dict[str, Any]:
    """Fit the actor to a registered policy's actions on its own episodes (MSE, Adam, minibatches).

    The episodes are ``collect_demonstrations``' (the numpy env, seeds ``seed`` ..), their raw observations turned
    into the actor's inputs with the frame before (``APGActor.inputs``). Returns the fit's statistics.
    """
    from baselines.training.warmstart import collect_demonstrations

    cfg = features.cfg
    t0, e, n = time.perf_counter(), ws["episodes"], cfg.n_agents
    raw = SlotFeatures(cfg, agent_ids=False)  # the observation as it is
    demos = collect_demonstrations(cfg, ws["clone"], e, seed, raw, "team")
    reader = APGActor(net, features)
    x = np.stack([reader.inputs(o.reshape(e, n, -1)) for o in demos.obs]).reshape(-1, net.in_dim)
    data = torch.as_tensor(x), torch.as_tensor(demos.actions.reshape(-1, 2))
    opt = torch.optim.Adam(net.parameters(), lr=ws["learning_rate"])
    gen = torch.Generator().manual_seed(seed)
    loss = torch.zeros(())
    for _ in range(ws["epochs"]):
        for idx in torch.randperm(len(x), generator=gen).split(ws["batch_size"]):
            loss = torch.nn.functional.mse_loss(net(data[0][idx]), data[1][idx])
            opt.zero_grad()
            loss.backward()
            opt.step()
    return {"warm_start": f"clone of {ws['clone']}", "clone_expert_J": float(demos.j_hard.mean()),
            "clone_mse": loss.item(), "clone_seconds": time.perf_counter() - t0}


def _save(net: ActorNet, path: Path) -> None:
    with atomic_path(path) as tmp:
        torch.save({"spec": net.spec(), "state_dict": {k: v.detach().cpu() for k, v in net.state_dict().items()}}, tmp)


class _Run:
    """The state of an APG run between two iterations: nets, optimisers, the env mid-episode, the records."""

    def __init__(self, cfg: PEConfig, spec: APGSpec, net: ActorNet, device: torch.device, seed: int) -> None:
        self.cfg, self.spec, self.device = cfg, spec, device
        self.features = make_features(cfg, spec.features)
        self.net = net.to(device)
        self.opt = torch.optim.Adam(self.net.parameters(), lr=spec.learning_rate)
        self.critic = None if spec.window is None else CriticNet(cfg, spec.critic["width"], spec.critic["depth"]).to(
            device)
        self.critic_opt = None if self.critic is None else torch.optim.Adam(
            self.critic.parameters(), lr=spec.critic["learning_rate"])
        self.env = TorchBatchedPursuitEvasion(cfg, spec.n_envs, device=device, dtype=_DTYPES[spec.dtype])
        self.actor = APGActor(self.net, self.features)
        self.obs = self.env.reset(seed=seed)
        self.iteration = self.timesteps = self.k = 0  # self.k: the copies' step in their episode
        self.history: list[dict[str, Any]] = []
        self.iterations: list[dict[str, Any]] = []

    def state(self) -> dict[str, Any]:
        """What ``restore`` needs to go on as if never stopped."""
        return {"iteration": self.iteration, "timesteps": self.timesteps, "k": self.k, "net": self.net.state_dict(),
                "opt": self.opt.state_dict(), "critic": None if self.critic is None else self.critic.state_dict(),
                "critic_opt": None if self.critic_opt is None else self.critic_opt.state_dict(), "env": self.env,
                "reader": self.actor.reader, "obs": self.obs, "history": self.history, "iterations": self.iterations,
                "rng": torch.get_rng_state()}

    def restore(self, state: dict[str, Any]) -> None:
        self.iteration, self.timesteps, self.k = state["iteration"], state["timesteps"], state["k"]
        self.net.load_state_dict(state["net"])
        self.opt.load_state_dict(state["opt"])
        if self.critic is not None:
            self.critic.load_state_dict(state["critic"])
            self.critic_opt.load_state_dict(state["critic_opt"])
        self.env, self.actor.reader, self.obs = state["env"], state["reader"], state["obs"]
        self.history, self.iterations = list(state["history"]), list(state["iterations"])
        torch.set_rng_state(state["rng"])

    def step(self) -> dict[str, Any]:
        """One iteration: play a window at this iteration's α, one Adam step of the actor (and fits of the critic)."""
        spec, env = self.spec, self.env
        alpha = spec.alpha_at(self.iteration)
        env.config = replace(self.cfg, alpha=alpha)  # the smooth cost at α (as PEVecEnv.set_cost)
        left = self.cfg.n_steps - self.k
        steps = min(spec.window_steps(self.cfg), left)
        done = steps == left
        costs, states, obs = play_window(env, self.net, self.actor, self.obs, steps, spec.obs_grad,
                                         states=self.critic is not None)
        tail = torch.zeros_like(costs[0])
        if self.critic is not None and not done:
            tail = self.critic(states[-1]).to(costs.dtype)  # V(s_h): differentiable in the positions
        returns = _window_returns(costs, tail, spec.gamma)
        loss = returns[0].mean()
        self.opt.zero_grad()
        loss.backward()
        grad = float(torch.nn.utils.clip_grad_norm_(self.net.parameters(), spec.max_grad_norm))
        if not math.isfinite(grad):
            raise ValueError(f"iteration {self.iteration + 1}: the actor's gradient is not finite (training "
                             "diverged); stopped")
        self.opt.step()
        rec = {"iteration": self.iteration + 1, "alpha": alpha, "steps": steps,
               "smooth_cost_mean": float(costs.detach().sum(0).mean()), "grad_norm": grad}
        if self.critic is not None:
            rec["critic_loss"] = _fit_critic(self.critic, self.critic_opt, states[:-1], returns, spec.critic["epochs"])
        env.detach()
        self.k = 0 if done else self.k + steps
        if done:
            self.obs = env.reset()  # each copy's next episode from its own generator
            self.actor.reset()
        else:
            self.obs = obs.detach()
        self.iteration += 1
        self.timesteps += spec.n_envs * steps * self.cfg.n_agents
        return {**rec, "timesteps": self.timesteps}

    def evaluate(self, episodes: int, wall_s: float) -> dict[str, Any]:
        """The hard J on the dev seeds through the numpy env (``batched_hard_j``)."""
        j = batched_hard_j(APGActor(self.net, self.features), self.cfg, EVAL_SEED, episodes)
        rec = {"timesteps": self.timesteps, "iteration": self.iteration, "wall_s": wall_s, "J_mean": float(j.mean()),
               "J_std": float(j.std()), "J": j.tolist()}
        self.history.append(rec)
        return rec


def _write_evaluations(run_dir: Path, run: _Run, extra: dict[str, Any] | None = None) -> None:
    write_atomic(run_dir / "evaluations.json", json.dumps({"eval_seed": EVAL_SEED, "history": run.history,
                                                           "iterations": run.iterations, **(extra or {})}, indent=1))


def train_apg(args: TrainArgs) -> Path:
    """Train the APG actor, select it on the dev seeds and write the run directory; returns its path.

    The run directory holds config.json, args.json (with the features), hyperparams.json (the resolved settings),
    model.pt, best_model.pt (best hard J on the dev seeds), evaluations.json (``history``: timesteps, iteration,
    wall_s, J_mean on the dev seeds; ``iterations``: each iteration's α, smooth cost, gradient norm), checkpoints/
    resume.pt (every ``--checkpoint-freq`` agent-steps, rounded to whole iterations) and training_curve.png.

    Raises:
        UsageError: an argument or hyperparameter is refused (before any work starts), naming it.
        ValueError: training diverged (a non-finite gradient), naming the iteration.
    """
    from tqdm import tqdm

    torch.set_num_threads(1)
    resume = None
    if args.resume:
        args = resumed_args(args, RESUME_FILE)
        check_device(args.device)
        run_dir = Path(args.out)
        resume = torch.load(run_dir / RESUME_FILE, weights_only=False)
    _check(args)
    args = replace(args, hyperparams=args.hyperparams or str(DEFAULT_HYPERPARAMS),
                   out=args.out or f"runs/apg_{args.scenario}_seed{args.seed}")
    cfg = parse_config(args.scenario, args.config)
    warm: dict[str, Any] = {}
    net = None
    if resume is not None:  # the run's own settings, as resolved when it started
        spec = APGSpec(**json.loads((run_dir / "hyperparams.json").read_text()))
    else:
        spec = _settings(args, cfg)
        ws = spec.warm_start or {}
        if "run" in ws:
            try:
                spec, net, warm = _warm_from_run(Path(ws["run"].format(scenario=args.scenario)), cfg, spec)
            except (ValueError, OSError) as err:
                raise UsageError(f"--hyperparams={args.hyperparams!r}: {err}") from None
        if "clone" in ws and args.seed + spec.n_envs + ws["episodes"] > EVAL_SEED:
            raise UsageError(f"--hyperparams={args.hyperparams!r}: warm_start.episodes={ws['episodes']} is invalid "
                             f"with --seed={args.seed} and {spec.n_envs} copies; accepted: seed + n_envs + episodes "
                             f"<= {EVAL_SEED}")
        run_dir = prepare_run(replace(args, n_envs=spec.n_envs))  # last check: it may clear --out
    features = make_features(cfg, spec.features)
    torch.manual_seed(args.seed)  # the nets' initialisation (a resumed run restores its generator's state)
    if net is None:
        net = _actor_net(cfg, features, spec)
    if resume is None and "clone" in (spec.warm_start or {}):
        warm = _clone(net, features, spec.warm_start, args.seed + spec.n_envs)
    device = torch.device(args.device)
    run = _Run(cfg, spec, net, device, args.seed)
    per = spec.n_envs * spec.window_steps(cfg) * cfg.n_agents
    eval_every = 0 if args.eval_freq == 0 else max(1, round(args.eval_freq / per))
    ckpt_every = max(1, round(args.checkpoint_freq / per))
    if resume is None:
        write_atomic(run_dir / "config.json", cfg.to_json())
        write_atomic(run_dir / "args.json", json.dumps({**asdict(args), "out": str(run_dir), "backend": "apg",
                                                        "n_envs": spec.n_envs, "iterations": spec.iterations,
                                                        **spec.features}, indent=2))
        write_atomic(run_dir / "hyperparams.json", json.dumps(asdict(spec), indent=2))
        before = 0.0
    else:
        run.restore(resume)
        warm, before = resume["warm"], resume["train_seconds"]
    t0 = time.perf_counter()

    def wall() -> float:
        return before + time.perf_counter() - t0

    def evaluate() -> None:
        rec = run.evaluate(args.eval_episodes, wall())
        if rec["J_mean"] <= min(h["J_mean"] for h in run.history):
            _save(run.net, run_dir / MODEL_FILES["best"])
        _write_evaluations(run_dir, run, {"warm_start": warm})

    if resume is None and eval_every:
        evaluate()
    bar = tqdm(total=spec.iterations, initial=run.iteration, desc="apg", disable=not args.progress_bar)
    while run.iteration < spec.iterations:
        rec = run.step()
        run.iterations.append({**rec, "wall_s": wall()})
        bar.update(1)
        bar.set_postfix(alpha=f"{rec['alpha']:.3g}", J_smooth=f"{rec['smooth_cost_mean']:.2f}")
        last = run.iteration == spec.iterations
        if (eval_every and run.iteration % eval_every == 0) or last:
            evaluate()
        if run.iteration % ckpt_every == 0 and not last:
            (run_dir / RESUME_FILE).parent.mkdir(exist_ok=True)
            with atomic_path(run_dir / RESUME_FILE) as tmp:
                torch.save({**run.state(), "warm": warm, "train_seconds": wall()}, tmp)
    bar.close()
    _save(run.net, run_dir / MODEL_FILES["final"])
    _write_evaluations(run_dir, run, {"train_seconds": wall(), "total_timesteps": run.timesteps,
                                      "warm_start": warm, "references": {}})
    finish_run(run_dir, [n for n in args.references.split(",") if n])
    return run_dir
