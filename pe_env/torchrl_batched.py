"""pe_env as a native batched TorchRL environment: B game copies in one ``EnvBase``, stepped by
``BatchedPursuitEvasion`` (numpy, on the CPU) or by ``TorchBatchedPursuitEvasion`` (torch, on the env's device: no
numpy round trip).

Needs torchrl (the ``torchrl`` extra, or BenchMARL's pin); ``import pe_env`` does not import it
(``pe_env.torchrl_env(...)`` does, when called).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from pe_env.batched import BatchedPursuitEvasion
from pe_env.batched_torch import TorchBatchedPursuitEvasion
from pe_env.config import PEConfig, make_config
from pe_env.core import StepParts
from pe_env.env import REWARDS, difference_costs, step_info
from pe_env.observation import slot_bounds, state_slots, to_unit_box, unit_box_bounds

__all__ = ["BACKENDS", "DONE_KEYS", "REWARDS", "PursuitEvasionTorchRLEnv"]

# What steps the game: numpy on the CPU (the tensors copied to the device), or torch on the env's device.
BACKENDS = ("numpy", "torch")

DONE_KEYS = ("done", "terminated", "truncated")
# The per-agent (B, N) step parts of BatchedPursuitEvasion(agent_parts=True), which the difference reward reads.
AGENT_PARTS = ("agent_energy", "agent_sole_coverage", "agent_detect")


class PursuitEvasionTorchRLEnv(EnvBase):
    """B copies of the game as one TorchRL env with ``batch_size [B]``, stepped in one numpy or torch call.

    Keys (B copies, N agents, D observation and S state entries, all float32 unless stated):

    | key | shape | meaning |
    |---|---|---|
    | (group, "observation") | (B, N, D) | each agent's observation (the ParallelEnv's Box; D' with ``features``) |
    | (group, "action") | (B, N, 2) | actions in [-1, 1]; outside it, NaN or inf: ValueError |
    | (group, "reward") | (B, N, 1) | the team reward −∫L dt of the step, for every agent (``reward="team"``) |
    | (group, "done" / "terminated" / "truncated") | (B, N, 1) bool | per agent |
    | "done" / "terminated" / "truncated" | (B, 1) bool | per copy (truncated at tf; never terminated) |
    | "state" | (B, S) | the global state for centralised critics (``PursuitEvasionEnv.state()``) |
    | ("info", k) | (B,) float64 | the ParallelEnv's infos: the step's integrals, costs and ``t`` (h) (``infos=True``) |

    Seeds: ``set_seed(s)`` gives copy i the generator ``numpy.random.default_rng(s + i)``, so copy i plays
    ``PursuitEvasionEnv.reset(seed=s + i)``'s episodes; ``None`` draws fresh entropy. Resets: a ``"_reset"``
    (B, 1) or ``(group, "_reset")`` (B, N, 1) mask restarts only those copies (their agents restart together);
    the others play on, each copy on its own clock.

    Args:
        config: the game (default: the paper's).
        num_envs: B, in [1, 1e6].
        device: where the tensors live; with ``backend="torch"`` also where the game runs.
        seed: seeds the copies as ``set_seed`` (None: fresh entropy).
        group: the name of the agents' group.
        smooth_infos: also report the smooth-indicator parts (``BatchedPursuitEvasion``); False halves the
            cost of a step and drops ``missed_smooth``, ``detect_smooth`` and ``cost_smooth`` from the infos.
        unit_box: report the observation and the state mapped from their boxes onto [-1, 1]
            (``observation.to_unit_box``; the physical units' magnitudes, up to tens, saturate a tanh network).
        infos: report the infos under "info"; False leaves them out of the specs and of every step (a learner
            that never reads them, such as BenchMARL, then does not carry them through its collector).
        features: maps each step's (B, N, D) observations to (B, N, D') policy inputs (no state of its own: the same
            observations give the same inputs), applied before ``unit_box``; the key keeps its name, "observation".
            With ``reader``, called as ``features(obs, prev_obs=...)``.
        features_bounds: the (D',) low and high bounds of those inputs, for the spec and ``unit_box``; required
            with ``features``.
        reward: "team" (every agent gets the team reward) or "difference" (agent i gets its difference reward
            D_i = G − G_{−i}, ``env.difference_costs``; needs the hard indicator). J is the team's either way.
        backend: "numpy" (``BatchedPursuitEvasion`` on the CPU; its arrays become the env's tensors, copied to a
            device other than the CPU) or "torch" (``TorchBatchedPursuitEvasion`` in float64 on ``device``: every
            key is made there, with no numpy array in between; ``features`` then maps tensors to tensors). The
            same seeds play the same episodes on both, to 1e-9 in the infos (``tests/test_torchrl_env.py``).
        reader: the keeper of each copy's previous observation, for ``features`` that read two frames (the targets'
            accelerations): ``baselines.policies.features.ObservationReader(config)``, or an object with its ``read``
            and ``restart``. ``features`` then gets each step's observations with the ones a step before, and a
            reset restarts the reader's copies where it restarts the game's: None after a reset of every copy, a
            restarted copy's own first observation after a partial one (accelerations 0), the others' unchanged.
            Needs ``features`` and the numpy backend; one reader per env (it holds the env's copies).
    """

    def __init__(self, config: PEConfig | None = None, num_envs: int = 1, device: Any = "cpu",
                 seed: int | None = None, group: str = "agents", smooth_infos: bool = True,
                 unit_box: bool = False, infos: bool = True,
                 features: Callable[[np.ndarray], np.ndarray] | None = None,
                 features_bounds: tuple[np.ndarray, np.ndarray] | None = None, reward: str = "team",
                 backend: str = "numpy", reader: Any = None) -> None:
        cfg = config if config is not None else make_config("paper")
        if backend not in BACKENDS:
            raise ValueError(f"backend={backend!r} is invalid; accepted: {list(BACKENDS)}")
        if reward not in REWARDS:
            raise ValueError(f"reward={reward!r} is invalid; accepted: {list(REWARDS)}")
        if reward == "difference" and cfg.indicator != "hard":
            raise ValueError(f"reward='difference' needs indicator='hard', got {cfg.indicator!r} (the per-agent parts "
                             "are hard counts)")
        if (features is None) != (features_bounds is None):
            raise ValueError("features and features_bounds go together; accepted: both (a map of the (B, N, D) "
                             "observations and its (D',) low and high bounds) or neither")
        if reader is not None and (features is None or backend != "numpy"):
            raise ValueError("reader needs features and backend='numpy' (it keeps numpy observations); accepted: "
                             "reader=None, or features, features_bounds and the numpy backend with it")
        if features_bounds is not None:
            low, high = (np.asarray(v, dtype=np.float32) for v in features_bounds)
            if low.ndim != 1 or low.shape != high.shape or not (np.isfinite(low).all() and np.isfinite(high).all()
                                                                 and (low <= high).all()):
                raise ValueError(f"features_bounds of shapes {low.shape} and {high.shape} are invalid; accepted: two "
                                 "finite (D',) arrays with low <= high")
        parts = {"smooth_infos": smooth_infos, "agent_parts": reward == "difference"}
        self.batched = (BatchedPursuitEvasion(cfg, num_envs, **parts) if backend == "numpy" else
                        TorchBatchedPursuitEvasion(cfg, num_envs, device=device, **parts))
        self.reward_mode, self.backend = reward, backend
        if not isinstance(group, str) or not group or group in DONE_KEYS + ("state", "info", "_reset"):
            raise ValueError(f"group={group!r} is invalid; accepted: a non-empty name other than the root keys "
                             f"{list(DONE_KEYS + ('state', 'info'))}")
        super().__init__(device=device, batch_size=torch.Size([self.batched.num_envs]))
        self.config, self.group, self.unit_box, self.infos = cfg, group, bool(unit_box), bool(infos)
        b, n = self.batched.num_envs, cfg.n_agents
        self._info = self._zero_info()  # updated in place: EnvBase's (nn.Module's) __setattr__ is slow per step
        self.features, self.reader = features, reader
        self.obs_box = (self.batched.obs_low, self.batched.obs_high) if features_bounds is None else (low, high)
        self.state_box = slot_bounds(state_slots(cfg))
        boxes = [self.obs_box, self.state_box]
        if self.unit_box:  # the boxes' own images, with float32 rounding's slack
            boxes = [unit_box_bounds(*box) for box in boxes]
        (obs_low, obs_high), (st_low, st_high) = ((torch.as_tensor(v) for v in box) for box in boxes)
        dev = self.device
        info = Composite({k: Unbounded(shape=(b,), dtype=torch.float64, device=dev) for k in self._info},
                         shape=(b,), device=dev)
        self.full_observation_spec = Composite(
            {group: Composite(observation=Bounded(obs_low.expand(b, n, -1), obs_high.expand(b, n, -1),
                                                  shape=(b, n, obs_low.numel()), dtype=torch.float32, device=dev),
                              shape=(b, n), device=dev),
             "state": Bounded(st_low.expand(b, -1), st_high.expand(b, -1), shape=(b, st_low.numel()),
                              dtype=torch.float32, device=dev),
             **({"info": info} if self.infos else {})},
            shape=(b,), device=dev)
        self.full_action_spec = Composite(
            {group: Composite(action=Bounded(-1.0, 1.0, shape=(b, n, 2), dtype=torch.float32, device=dev),
                              shape=(b, n), device=dev)}, shape=(b,), device=dev)
        self.full_reward_spec = Composite(
            {group: Composite(reward=Unbounded(shape=(b, n, 1), dtype=torch.float32, device=dev), shape=(b, n),
                              device=dev)}, shape=(b,), device=dev)
        flags = {k: Categorical(2, shape=(b, 1), dtype=torch.bool, device=dev) for k in DONE_KEYS}
        agent_flags = {k: Categorical(2, shape=(b, n, 1), dtype=torch.bool, device=dev) for k in DONE_KEYS}
        self.full_done_spec = Composite({**flags, group: Composite(agent_flags, shape=(b, n), device=dev)},
                                        shape=(b,), device=dev)
        self.set_seed(seed)

    @staticmethod
    def _tensor(u: np.ndarray | torch.Tensor) -> torch.Tensor:
        """An array of the numpy backend as a CPU tensor (its memory), a tensor of the torch backend as it is."""
        return torch.from_numpy(u) if isinstance(u, np.ndarray) else u

    def _zero_info(self) -> dict[str, torch.Tensor]:
        """The infos of a step of length zero at t0 (as the ParallelEnv's reset infos), (B,) float64 each."""
        t = self._tensor(self.batched.t).to(torch.float64, copy=True)
        zero = torch.zeros_like(t)
        smooth = zero if self.batched.smooth_infos else None
        info = step_info(self.config, StepParts(zero, zero, zero, smooth, smooth))
        return {**{k: torch.as_tensor(v, dtype=torch.float64, device=t.device).broadcast_to(t.shape).clone()
                   for k, v in info.items()}, "t": t}

    @classmethod
    def _complete_done(cls, done_spec: Composite, data: TensorDictBase) -> TensorDictBase:
        # _step and _reset emit every done key at its spec's shape, so EnvBase's completion (a walk over the done
        # spec after every step and reset, to fill in missing keys) has nothing to add; it cost 7 % of a step.
        return data

    def _set_seed(self, seed: int | None) -> None:
        self.batched.seed(seed)

    def _output(self, obs: np.ndarray | torch.Tensor, reward: np.ndarray | torch.Tensor | None,
                prev_obs: np.ndarray | None = None) -> TensorDictBase:
        """The TensorDict of every copy's current observation, state, flags, infos and (after a step) reward;
        ``prev_obs``: the observations a step before, the reader's (None without one, or at a first step)."""
        b, n = self.batched.num_envs, self.config.n_agents
        state = self.batched.state()
        if self.features is not None:
            obs = self.features(obs) if self.reader is None else self.features(obs, prev_obs=prev_obs)
            obs = np.asarray(obs, dtype=np.float32) if self.backend == "numpy" else obs.to(torch.float32)
            if tuple(obs.shape) != (b, n, self.obs_box[0].size):
                raise ValueError(f"features returned shape {tuple(obs.shape)}; accepted: ({b}, {n}, "
                                 f"{self.obs_box[0].size}), the width of features_bounds")
        if self.unit_box:
            obs, state = to_unit_box(obs, *self.obs_box), to_unit_box(state, *self.state_box)
        # Flags and rewards for every agent, each in fresh memory (no two keys share it): (B, 1) → (B, N, 1), and
        # (B,) team rewards or (B, N) rewards of their own → (B, N, 1); numpy's small operations cost less than
        # torch's, so the numpy backend's are built there.
        ended = self.batched.truncated[:, None]
        if isinstance(ended, np.ndarray):
            flags = dict(zip(DONE_KEYS, (ended, np.zeros_like(ended), ended.copy())))
            agents = {k: np.repeat(v[:, None], n, axis=1) for k, v in flags.items()}
            if reward is not None:
                reward = reward.astype(np.float32)
                agents["reward"] = (np.repeat(reward[:, None, None], n, axis=1) if reward.ndim == 1
                                    else reward[..., None])
        else:
            flags = dict(zip(DONE_KEYS, (ended, torch.zeros_like(ended), ended.clone())))
            agents = {k: v[:, None].expand(b, n, 1).clone() for k, v in flags.items()}
            if reward is not None:
                reward = reward.to(torch.float32)
                agents["reward"] = (reward[:, None, None].expand(b, n, 1).clone() if reward.ndim == 1
                                    else reward[..., None])
        agents = {"observation": self._tensor(obs), **{k: self._tensor(v) for k, v in agents.items()}}
        # Every entry is a fresh tensor of its spec's shape and dtype, so the tree is built without TensorDict's
        # per-entry validation (_new_unsafe takes the batch sizes as torch.Size, as given). It carries the entries'
        # device, the env's (the numpy backend's CPU tensors are copied to it after): without it, EnvBase.step would
        # copy the whole tree to set it as "next".
        root = {k: self._tensor(v) for k, v in flags.items()}
        dev = root["done"].device
        new, size = TensorDict._new_unsafe, torch.Size([b])
        if self.infos:
            root["info"] = new(dict(self._info), batch_size=size, device=dev)
        group = new(agents, batch_size=torch.Size([b, n]), device=dev)
        out = new({self.group: group, "state": self._tensor(state), **root}, batch_size=size, device=dev)
        return out if self.device is None or self.device == dev else out.to(self.device)

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs: Any) -> TensorDictBase:
        mask = None
        if tensordict is not None:
            parts = [tensordict.get(k, None) for k in ("_reset", (self.group, "_reset"))]
            parts = [p.reshape(self.batched.num_envs, -1).any(-1) for p in parts if p is not None]
            if parts:
                mask = torch.stack(parts).any(0).cpu().numpy()
        obs = self.batched.reset(mask=None if mask is None or mask.all() else mask)
        fresh = self._zero_info()
        if mask is None:
            self._info.update(fresh)
        else:
            keep = torch.as_tensor(~mask, device=fresh["t"].device)
            self._info.update({k: torch.where(keep, self._info[k], v) for k, v in fresh.items()})
        prev = None if self.reader is None else self.reader.restart(obs, mask)
        return self._output(obs, None, prev)

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = tensordict.get((self.group, "action")).detach()
        obs, reward, _, info = self.batched.step(action.cpu().numpy() if self.backend == "numpy" else action)
        if self.reward_mode == "difference":
            reward = -difference_costs(self.config, info)
            info = {k: v for k, v in info.items() if k not in AGENT_PARTS}  # (B, N): not the infos' (B,)
        if self.infos:  # else never read
            self._info.update({k: self._tensor(v) for k, v in info.items()}, t=self._tensor(self.batched.t))
        return self._output(obs, reward, None if self.reader is None else self.reader.read(obs))
