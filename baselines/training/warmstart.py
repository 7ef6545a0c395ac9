"""Behaviour-cloning warm start for PPO: imitate a heuristic, fit the critic to its returns, then train.

PPO from a random initialisation finds the lazy local optimum of this game (exploration noise costs
energy, so standing still is safe). Starting the actor from a demonstrator's behaviour and the critic
from that behaviour's returns lets PPO begin at the heuristic and improve on it. The demonstrations
are the expert's own episodes on training seeds (below the evaluation seeds); the actor learns them
from the observations alone (the expert's privileged knowledge of the targets' laws is not an input).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from tqdm import tqdm

from baselines.training.sb3_vec_env import SlotFeatures, slot_rewards
from pe_env.batched import BatchedPursuitEvasion
from pe_env.config import PEConfig

__all__ = ["BCSpec", "Demonstrations", "behaviour_clone", "collect_demonstrations"]


@dataclass(frozen=True)
class BCSpec:
    """Warm-start settings (the ``bc`` block of the hyperparameter file).

    Args:
        expert: registered policy name to imitate (e.g. "greedy-avoid").
        episodes: demonstration episodes (one batch of game copies).
        epochs: passes over the demonstrations.
        batch_size: minibatch size (slot-steps).
        learning_rate: Adam step size.
        vf_coef: weight of the critic's regression loss against the actor's.
        dagger_iterations: DAgger rounds after the first fit (Ross et al., 2011): the cloned actor
            drives a new batch of episodes, the expert labels the states it visits, and the fit goes on
            over all demonstrations so far. The expert is a feedback policy, so it can label any state;
            this corrects the drift of a purely cloned actor away from the states the expert visits.
    """

    expert: str = "greedy-avoid"
    episodes: int = 64
    epochs: int = 20
    batch_size: int = 4096
    learning_rate: float = 1e-3
    vf_coef: float = 0.5
    dagger_iterations: int = 0

    def __post_init__(self) -> None:
        for key in ("episodes", "epochs", "batch_size"):
            val = getattr(self, key)
            if isinstance(val, bool) or not isinstance(val, int) or val < 1:
                raise ValueError(f"bc.{key}={val!r} is invalid; accepted: an integer >= 1")
        if isinstance(self.dagger_iterations, bool) or not isinstance(self.dagger_iterations, int) \
                or self.dagger_iterations < 0:
            raise ValueError(f"bc.dagger_iterations={self.dagger_iterations!r} is invalid; accepted: an integer >= 0")
        for key in ("learning_rate", "vf_coef"):
            val = getattr(self, key)
            if not np.isfinite(val) or val <= 0:
                raise ValueError(f"bc.{key}={val!r} is invalid; accepted: a number > 0")


@dataclass
class Demonstrations:
    """An expert's episodes as SB3 slots: E copies × N agents, T steps.

    obs: (T, E·N, D') raw slot inputs (``SlotFeatures``); actions: (T, E·N, 2) in [-1, 1];
    rewards: (T, E·N) the training reward of each slot (``slot_rewards``); j_hard: (E,) the episodes' J.
    """

    obs: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    j_hard: np.ndarray


def collect_demonstrations(cfg: PEConfig, expert: str, episodes: int, seed: int, features: SlotFeatures,
                           reward: str, actor: Callable[[np.ndarray], np.ndarray] | None = None) -> Demonstrations:
    """Run copies seeded seed .. seed+episodes−1, label every state with ``expert``'s action and record
    what a PPO slot would see.

    Args:
        cfg: the game.
        expert: registered policy name.
        episodes: E, the number of episodes (run as one batch).
        seed: first seed.
        features: the slot input map of the training VecEnv.
        reward: "team" or "difference" (as ``PEVecEnv``'s).
        actor: who drives: None for the expert itself, else a map from observations (E, N, D) to
            actions (E, N, 2) (DAgger: the learner drives, the expert labels); rewards and J are the
            driver's.

    Returns:
        The demonstrations.
    """
    from baselines.evaluation.registry import make_policy

    env = BatchedPursuitEvasion(cfg, episodes, smooth_infos=False, agent_parts=reward == "difference")
    obs = env.reset(seed=seed)
    policies = [make_policy(expert) for _ in range(episodes)]
    for k, pol in enumerate(policies):
        pol.reset(env.privileged(k), seed=seed + k)
    rec_obs, rec_act, rec_rew = [], [], []
    j = np.zeros(episodes)
    for _ in tqdm(range(cfg.n_steps), desc=f"{expert} demonstrations", leave=False):
        t = float(env.t[0])
        act = np.stack([pol.act(o, t) for pol, o in zip(policies, obs)])  # each expert plans for its own copy
        rec_obs.append(features(obs).reshape(episodes * cfg.n_agents, -1))
        rec_act.append(act.reshape(-1, 2))
        obs, team, _, info = env.step(act if actor is None else actor(obs))
        rec_rew.append(slot_rewards(cfg, reward, team, info))
        j += info["cost_hard"]
    return Demonstrations(np.stack(rec_obs), np.stack(rec_act).astype(np.float32), np.stack(rec_rew), j)


def behaviour_clone(model: Any, env: Any, demos: Demonstrations, spec: BCSpec, gamma: float,
                    seed: int, update_normaliser: bool = True) -> dict[str, float]:
    """Fit ``model``'s actor mean to the expert's actions and its critic to the expert's returns.

    With ``update_normaliser`` the VecNormalize statistics are first updated with the demonstrations
    (observations, and the discounted returns that scale the reward; once, not again for DAgger's
    aggregated data), so the networks are fitted on exactly the inputs and
    reward scale PPO will then train on. The critic's targets are the normalised discounted returns
    to the end of each episode (the game ends by the time limit, where the value is zero).

    Args:
        model: an SB3 PPO with an ``ActorCriticPolicy``.
        env: its ``VecNormalize`` training env.
        demos: from ``collect_demonstrations``.
        spec: the settings.
        gamma: PPO's discount.
        seed: seeds the minibatch order.
        update_normaliser: feed the demonstrations to the VecNormalize statistics first.

    Returns:
        The last minibatch's actor and critic MSE.
    """
    import torch

    T, K, D = demos.obs.shape
    flat = demos.obs.reshape(T * K, D)
    if env.norm_obs and update_normaliser:
        env.obs_rms.update(flat)
    if env.norm_reward and update_normaliser:
        ret = np.zeros(K)
        for r in demos.rewards:  # VecNormalize's own running discounted return
            ret = ret * gamma + r
            env.ret_rms.update(ret)
    x = env.normalize_obs(flat).astype(np.float32)
    r = env.normalize_reward(demos.rewards) if env.norm_reward else demos.rewards
    g = np.zeros_like(r)
    acc = np.zeros(K)
    for t in range(T - 1, -1, -1):
        acc = r[t] + gamma * acc
        g[t] = acc
    policy = model.policy
    policy.set_training_mode(True)
    data = [torch.as_tensor(a, device=policy.device) for a in (x, demos.actions.reshape(T * K, 2),
                                                               g.reshape(T * K, 1).astype(np.float32))]
    opt = torch.optim.Adam(policy.parameters(), lr=spec.learning_rate)
    gen = torch.Generator().manual_seed(seed)
    n = T * K
    actor_loss = critic_loss = float("nan")
    for _ in tqdm(range(spec.epochs), desc="behaviour cloning", leave=False):
        for idx in torch.randperm(n, generator=gen).split(spec.batch_size):
            obs, act, ret = (d[idx] for d in data)
            feats = policy.extract_features(obs)
            pi_in, vf_in = feats if isinstance(feats, tuple) else (feats, feats)
            mean = policy.action_net(policy.mlp_extractor.forward_actor(pi_in))
            value = policy.value_net(policy.mlp_extractor.forward_critic(vf_in))
            a_loss = torch.nn.functional.mse_loss(mean, act)
            c_loss = torch.nn.functional.mse_loss(value, ret)
            opt.zero_grad()
            (a_loss + spec.vf_coef * c_loss).backward()
            opt.step()
            actor_loss, critic_loss = a_loss.item(), c_loss.item()
    policy.set_training_mode(False)
    return {"bc_actor_mse": actor_loss, "bc_critic_mse": critic_loss}
