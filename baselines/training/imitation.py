"""Learning from the oracle (issue 16): behaviour cloning, DAgger with the re-planning oracle, kickstarted PPO.

A recipe's ``imitation`` block (``ImitationSpec``) selects the learner; ``train.py --recipe NAME`` runs it in
place of plain PPO and writes the same run directory, so ``evaluate.py --policy ppo --model RUN`` and
``benchmarks/bench_recipes.py``-style scoring work unchanged. The student is the PPO model's
``ActorCriticPolicy`` on the recipe's ``SlotFeatures`` (the agent's own observation, target blocks in the
assigned order, plus the short history the recipe asks for); it never sees privileged information. The
teacher's privileged information enters training only through its actions (and its returns for the critic).

- ``bc``: fit the actor's mean to the teacher's actions and the critic to the normalised discounted returns
  on the demonstration set (``demos.py``; ``warmstart.behaviour_clone``), the first ``episodes`` episodes.
- ``dagger``: ``bc``, then ``rounds`` rounds of: the student drives ``round_episodes`` new train-seed
  episodes, the re-planning oracle (``oracle-mpc`` with ``every: 1``: ``OraclePolicy.replan`` from every
  state the student visits, the student's past pinned) labels each state, the fit goes on over all data so
  far. The round with the best dev-seed J is kept.
- ``kickstart``: ``bc`` (or ``dagger``, ``start``), then PPO from that actor and critic with exploration
  noise ``log_std``, and after every rollout ``bc_steps`` minibatch steps of w·MSE towards the teacher's
  actions on the imitation data, w decaying linearly from ``bc_weight`` to 0 over the first
  ``bc_decay_fraction`` of training (kickstarting / DAPG's decaying imitation term, as alternating steps).

The held-out episodes (the last ``held_out`` of the demonstration set, never fitted) give the imitation
error on teacher states; every learner's statistics go to ``evaluations.json`` under ``imitation``.
"""

from __future__ import annotations

import copy
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from baselines.policies.features import ObservationReader, SlotFeatures
from baselines.training.demos import TeacherEpisodes, load_demonstrations
from baselines.training.sb3_vec_env import slot_rewards
from baselines.training.warmstart import BCSpec, Demonstrations, behaviour_clone
from pe_env.batched import BatchedPursuitEvasion
from pe_env.config import PEConfig
from pe_env.privileged import PublicInfo

__all__ = ["METHODS", "ImitationSpec", "imitate", "imitation_error", "imitation_spec", "kickstart_callback",
           "teacher_slots"]

METHODS = ("bc", "dagger", "kickstart")


@dataclass(frozen=True)
class ImitationSpec:
    """The ``imitation`` block of a recipe (see the module docstring).

    Args:
        method: "bc", "dagger" or "kickstart".
        demos: the ``demos.py`` output directory; ``{scenario}`` is replaced by the scenario's name.
        episodes: demonstration episodes fitted (the first ones), or "all": every episode of the set but the
            held-out ones.
        held_out: the last episodes of the set, never fitted: the imitation error on teacher states.
        extra_demos: more ``demos.py`` sets fitted whole besides ``demos`` (``{scenario}`` replaced), e.g. a DART
            set (``demos.py --noise``): the teacher's clean labels on the states of its noise-injected executions.
        epochs, batch_size, learning_rate, vf_coef: the fit (``warmstart.BCSpec``).
        labeller: registered policy that labels the student's states (DAgger), with ``labeller_kwargs``.
        rounds: DAgger rounds.
        round_episodes: student episodes labelled per round.
        round_epochs: epochs of each round's fit over all data so far (it continues the previous fit); None:
            ``epochs``.
        first_label_seed: first train seed of the DAgger episodes (after the demonstrations' seeds).
        start: what kickstart starts from: "bc" or "dagger".
        log_std: the policy's log standard deviation for PPO (None: keep the recipe's ``log_std_init``).
        bc_weight: the imitation term's initial weight (kickstart).
        bc_decay_fraction: share of training over which that weight decays to 0, (0, 1].
        bc_steps: imitation minibatch steps after every rollout.
    """

    method: str
    demos: str = "runs/demos/{scenario}/oracle-fast"
    episodes: int | str = 400
    held_out: int = 50
    extra_demos: tuple[str, ...] = ()
    epochs: int = 30
    batch_size: int = 1024
    learning_rate: float = 1e-3
    vf_coef: float = 0.5
    labeller: str = "oracle-mpc"
    labeller_kwargs: dict | None = None
    rounds: int = 4
    round_episodes: int = 20
    round_epochs: int | None = None
    first_label_seed: int = 5000
    start: str = "bc"
    log_std: float | None = None
    bc_weight: float = 1.0
    bc_decay_fraction: float = 0.5
    bc_steps: int = 10

    def __post_init__(self) -> None:
        if isinstance(self.extra_demos, str) or not all(isinstance(p, str) for p in self.extra_demos):
            raise ValueError(f"imitation.extra_demos={self.extra_demos!r} is invalid; accepted: a list of demos.py "
                             "output directories")
        object.__setattr__(self, "extra_demos", tuple(self.extra_demos))
        if self.method not in METHODS:
            raise ValueError(f"imitation.method={self.method!r} is invalid; accepted: {METHODS}")
        if self.start not in ("bc", "dagger"):
            raise ValueError(f"imitation.start={self.start!r} is invalid; accepted: 'bc' or 'dagger'")
        if self.round_epochs is not None and (isinstance(self.round_epochs, bool) or not isinstance(
                self.round_epochs, int) or self.round_epochs < 1):
            raise ValueError(f"imitation.round_epochs={self.round_epochs!r} is invalid; accepted: None or an "
                             "integer >= 1")
        for key in ("episodes", "held_out", "rounds", "round_episodes", "bc_steps"):
            val = getattr(self, key)
            if key == "episodes" and val == "all":
                continue
            if isinstance(val, bool) or not isinstance(val, int) or val < (0 if key in ("held_out", "rounds") else 1):
                raise ValueError(f"imitation.{key}={val!r} is invalid; accepted: an integer >= "
                                 f"{0 if key in ('held_out', 'rounds') else 1}" + (" or 'all'" if key == "episodes"
                                                                                     else ""))
        if not 0 < self.bc_decay_fraction <= 1 or not self.bc_weight >= 0:
            raise ValueError(f"imitation.bc_decay_fraction={self.bc_decay_fraction!r} / bc_weight={self.bc_weight!r} "
                             "is invalid; accepted: a fraction in (0, 1] and a weight >= 0")
        BCSpec(expert="oracle", episodes=1, epochs=self.epochs, batch_size=self.batch_size,
               learning_rate=self.learning_rate, vf_coef=self.vf_coef)  # its checks

    def bc(self, epochs: int | None = None) -> BCSpec:
        """The fit's settings as ``warmstart.BCSpec`` (with ``epochs`` instead of the block's, if given)."""
        return BCSpec(expert="oracle", episodes=1 if self.episodes == "all" else self.episodes,
                      epochs=epochs or self.epochs,
                      batch_size=self.batch_size, learning_rate=self.learning_rate, vf_coef=self.vf_coef)


def imitation_spec(hp: dict[str, Any]) -> ImitationSpec:
    """A recipe's ``imitation`` block over the scenario block's ``demos`` mapping (the task's demonstration
    counts, ``episodes`` and ``held_out``; the recipe's own keys win)."""
    demos = dict(hp.get("demos") or {})
    unknown = set(demos) - {"episodes", "held_out"}
    if unknown:
        raise ValueError(f"demos={demos!r} is invalid: unknown keys {sorted(unknown)}; accepted: episodes, held_out")
    return ImitationSpec(**{**demos, **hp["imitation"]})


def teacher_slots(data: TeacherEpisodes, features: SlotFeatures, reward: str) -> Demonstrations:
    """The teacher's episodes as PPO slots: (T, E·N, D') inputs, (T, E·N, 2) actions and the slots' rewards.

    With ``features.residual`` the actions are what the student outputs for them: the teacher's action minus
    the observation-only greedy action (``SlotFeatures.base``).

    The episodes are replayed in the batched env from their seeds with the stored actions: the training
    reward (``slot_rewards``, per agent for "difference") comes from the env, and the replay checks the
    dataset (its observations and J must come back).

    Raises:
        ValueError: the replay does not reproduce the stored observations or J.
    """
    cfg = data.config
    e, n = len(data.seeds), cfg.n_agents
    env = BatchedPursuitEvasion(cfg, e, smooth_infos=False, agent_parts=reward == "difference")
    obs = env.reset(seed=[int(s) for s in data.seeds])
    reader = ObservationReader(cfg)
    prev_act = assignment = None
    rec_x, rec_y, rec_r, j = [], [], [], np.zeros(e)
    for t in range(cfg.n_steps):
        if not np.allclose(obs, data.obs[:, t], atol=1e-4):
            raise ValueError(f"demonstrations of {data.teacher}: the replay leaves the stored observations at step {t}")
        prev_obs = reader.read(obs)
        base, assignment = features.base(obs, prev_obs, assignment)
        rec_x.append(features(obs, prev_act, prev_obs, base).reshape(e * n, -1))
        act, label = data.actions[:, t], data.labels[:, t]  # the label differs from the action in a DART set
        rec_y.append((label if base is None else label - base).reshape(e * n, 2))
        prev_act = act
        obs, team, _, info = env.step(act)
        rec_r.append(slot_rewards(cfg, reward, team, info))
        j += info["cost_hard"]
    if not np.allclose(j, data.j_hard, rtol=1e-9, atol=1e-9):
        raise ValueError(f"demonstrations of {data.teacher}: the replayed J differs from the stored J")
    return Demonstrations(np.stack(rec_x), np.stack(rec_y).astype(np.float32), np.stack(rec_r), j)


def imitation_error(model: Any, env: Any, demos: Demonstrations) -> float:
    """Mean squared error of the actor's mean action against the teacher's, over every slot-step of ``demos``."""
    import torch

    x = env.normalize_obs(demos.obs.reshape(-1, demos.obs.shape[-1])).astype(np.float32)
    with torch.no_grad():
        mean = model.policy.get_distribution(torch.as_tensor(x, device=model.policy.device)).distribution.mean
    return float(np.mean((mean.cpu().numpy().clip(-1, 1) - demos.actions.reshape(-1, 2)) ** 2))


def _concat(a: Demonstrations, b: Demonstrations) -> Demonstrations:
    return Demonstrations(*(np.concatenate([getattr(a, f), getattr(b, f)], axis=1 if f != "j_hard" else 0)
                            for f in ("obs", "actions", "rewards", "j_hard")))


def _privileged_in_training(teacher: str) -> str:
    """What the teacher's labels carry beyond the student's own inputs, for the run's training block."""
    from baselines.evaluation.registry import policy_class

    if policy_class(teacher).uses_privileged_info:
        return ("the teacher's actions (it plans from the targets' laws and the observers' schedule) and its returns "
                "for the critic")
    return (f"none beyond the observations: {teacher} plans from the targets' laws read back from two consecutive "
            "observations and the public configuration; its actions and returns are the labels")


def _dagger_round(cfg: PEConfig, actor: Any, labeller: Any, seeds: list[int], features: SlotFeatures,
                  reward: str) -> tuple[Demonstrations, float]:
    """The student drives ``seeds`` (one env each, in turn); the labeller labels every state. (data, label s)."""
    from pe_env.env import PursuitEvasionEnv

    env = PursuitEvasionEnv(cfg)
    batched = BatchedPursuitEvasion(cfg, 1, smooth_infos=False, agent_parts=reward == "difference")
    xs, acts, rews, js, label_s = [], [], [], [], 0.0
    for seed in tqdm(seeds, desc="DAgger: the student drives, the oracle labels", leave=False):
        obs_d, _ = env.reset(seed=seed)
        batched.reset(seed=seed)  # the same episode, for the per-agent rewards
        t0 = time.perf_counter()
        labeller.reset(env.privileged if type(labeller).uses_privileged_info
                       else PublicInfo(cfg, f"labeller {labeller.name}"), seed=seed)
        label_s += time.perf_counter() - t0
        actor.reset()
        reader = ObservationReader(cfg)
        prev_act = assignment = None
        ex, ea, er, j = [], [], [], 0.0
        while env.agents:
            obs = np.stack([obs_d[a] for a in env.possible_agents])
            t0 = time.perf_counter()
            label = labeller.act(obs, env.t)
            label_s += time.perf_counter() - t0
            prev_obs = reader.read(obs[None])
            base, assignment = features.base(obs[None], prev_obs, assignment)
            ex.append(features(obs[None], prev_act, prev_obs, base)[0])
            ea.append(label if base is None else label - base[0])
            act = actor(obs[None])[0]
            prev_act = act[None].astype(np.float32)
            obs_d, *_ = env.step(dict(zip(env.possible_agents, act)))
            _, team, _, info = batched.step(act[None])
            er.append(slot_rewards(cfg, reward, team, info))
            j += float(info["cost_hard"][0])
        xs.append(np.stack(ex))
        acts.append(np.stack(ea))
        rews.append(np.stack(er))
        js.append(j)
    # (T, N, ·) per episode → (T, E·N, ·)
    return Demonstrations(np.concatenate(xs, axis=1), np.concatenate(acts, axis=1).astype(np.float32),
                          np.concatenate(rews, axis=1), np.asarray(js)), label_s


def imitate(model: Any, env: Any, cfg: PEConfig, features: SlotFeatures, hp: dict[str, Any], seed: int,
            eval_j: Any) -> tuple[dict[str, Any], Demonstrations]:
    """Run the imitation part of a recipe on ``model`` (the BC fit, DAgger's rounds), before any PPO.

    Args:
        model: the run's PPO model (its policy is fitted in place).
        env: its VecNormalize training env.
        cfg: the game.
        features: the run's slot inputs.
        hp: the resolved hyperparameters (with the ``imitation`` block).
        seed: the training seed (minibatch order).
        eval_j: a function of the model giving the mean hard J on the dev seeds (model selection).

    Returns:
        (statistics for ``evaluations.json``, the imitation data fitted: what kickstart's term pulls towards).
    """
    from baselines.evaluation.registry import make_policy
    from baselines.policies.ppo import TeamActor

    spec = imitation_spec(hp)
    path = Path(spec.demos.format(scenario=cfg.name))
    try:
        data = load_demonstrations(path)
    except ValueError as err:
        teacher = "oracle-obs" if "oracle-obs" in spec.demos else "oracle-fast"
        count = "N" if spec.episodes == "all" else spec.episodes + spec.held_out
        raise ValueError(f"{err}; build it with: python demos.py --scenario {cfg.name} --teacher {teacher} "
                         f"--episodes {count} --out {path}") from None
    if data.config.to_dict() | {"name": cfg.name} != cfg.to_dict():
        raise ValueError(f"the demonstrations in {path} were played on another game than {cfg.name!r}")
    n_fit = len(data.seeds) - spec.held_out if spec.episodes == "all" else spec.episodes
    if n_fit < 1 or len(data.seeds) < n_fit + spec.held_out:
        raise ValueError(f"imitation.episodes={spec.episodes} + held_out={spec.held_out} is invalid: {path} holds "
                         f"{len(data.seeds)} episodes")
    reward, gamma = str(hp.get("reward", "team")), float(hp.get("gamma", 0.99))
    t0 = time.perf_counter()
    fit = teacher_slots(data.subset(slice(0, n_fit)), features, reward)
    j_fit, extra = float(fit.j_hard.mean()), []
    for raw in spec.extra_demos:
        more_path = Path(raw.format(scenario=cfg.name))
        more = load_demonstrations(more_path)
        if more.config.to_dict() | {"name": cfg.name} != cfg.to_dict():
            raise ValueError(f"imitation.extra_demos: {more_path} was played on another game than {cfg.name!r}")
        fit = _concat(fit, teacher_slots(more, features, reward))
        extra.append({"demos": str(more_path), "teacher": more.teacher, "episodes": len(more.seeds),
                      "teacher_s": more.teacher_s})
    held = teacher_slots(data.subset(slice(len(data.seeds) - spec.held_out, None)), features, reward) \
        if spec.held_out else None
    stats: dict[str, Any] = {"method": spec.method, "teacher": data.teacher, "demos": str(path),
                             "demo_episodes": n_fit, "demo_teacher_s": data.teacher_s,
                             "teacher_J_fit": j_fit,
                             "privileged_in_training": _privileged_in_training(data.teacher),
                             **({"extra_demos": extra} if extra else {})}
    fit_stats = behaviour_clone(model, env, fit, spec.bc(), gamma, seed)
    stats["bc"] = {**fit_stats, "train_mse": imitation_error(model, env, fit),
                   "held_out_mse": imitation_error(model, env, held) if held else None, "dev_J": eval_j(model)}
    if held is not None:
        stats["teacher_J_held_out"] = float(held.j_hard.mean())
    label_s = 0.0
    if spec.method == "dagger" or (spec.method == "kickstart" and spec.start == "dagger"):
        labeller = make_policy(spec.labeller, **{"progress": False, **(spec.labeller_kwargs or {})})
        best = (stats["bc"]["dev_J"], copy.deepcopy(model.policy.state_dict()), 0)
        rounds = []
        for r in range(spec.rounds):
            first = spec.first_label_seed + r * spec.round_episodes
            actor = TeamActor(model, env.normalize_obs, "shared", features)
            new, secs = _dagger_round(cfg, actor, labeller, list(range(first, first + spec.round_episodes)),
                                      features, reward)
            label_s += secs
            # the student's own J on these episodes, and how far its actions are from the labels
            rec = {"round": r + 1, "student_J": float(new.j_hard.mean()), "label_mse_before": imitation_error(
                model, env, new)}
            fit = _concat(fit, new)
            behaviour_clone(model, env, fit, spec.bc(spec.round_epochs), gamma, seed + r + 1, update_normaliser=False)
            rec.update({"dev_J": eval_j(model), "held_out_mse": imitation_error(model, env, held) if held else None,
                        "label_s": secs, "pairs": int(fit.actions.shape[0] * fit.actions.shape[1])})
            rounds.append(rec)
            tqdm.write(f"DAgger round {r + 1}: student J {rec['student_J']:.2f} on its episodes, label MSE "
                       f"{rec['label_mse_before']:.4f} before the fit, dev J {rec['dev_J']:.2f}")
            if rec["dev_J"] < best[0]:
                best = (rec["dev_J"], copy.deepcopy(model.policy.state_dict()), r + 1)
        model.policy.load_state_dict(best[1])
        stats["dagger"] = {"rounds": rounds, "kept_round": best[2], "labeller": spec.labeller,
                           "labeller_kwargs": spec.labeller_kwargs or {}}
    if spec.method == "kickstart" and spec.log_std is not None:
        import torch

        with torch.no_grad():
            model.policy.log_std.fill_(float(spec.log_std))
    stats["label_s"] = label_s
    stats["fit_s"] = time.perf_counter() - t0 - label_s
    return stats, fit


def kickstart_callback(spec: ImitationSpec, data: Demonstrations, env: Any, total: int, seed: int):
    """After every PPO rollout: ``bc_steps`` minibatch steps of w·MSE(actor mean, teacher action), w decaying."""
    import torch
    from stable_baselines3.common.callbacks import BaseCallback

    x_raw = data.obs.reshape(-1, data.obs.shape[-1])
    y = torch.as_tensor(data.actions.reshape(-1, 2))

    class Kickstart(BaseCallback):
        def __init__(self) -> None:
            super().__init__()
            self.gen = torch.Generator().manual_seed(seed)
            self.history: list[list[float]] = []

        def _on_step(self) -> bool:
            return True

        def _on_rollout_end(self) -> None:
            w = spec.bc_weight * max(0.0, 1.0 - self.num_timesteps / (spec.bc_decay_fraction * total))
            if w <= 0:
                return
            policy = self.model.policy
            x = torch.as_tensor(env.normalize_obs(x_raw).astype(np.float32), device=policy.device)
            loss = torch.tensor(float("nan"))
            policy.set_training_mode(True)
            for _ in range(spec.bc_steps):
                idx = torch.randint(len(y), (spec.batch_size,), generator=self.gen)
                mean = policy.get_distribution(x[idx]).distribution.mean
                loss = w * torch.nn.functional.mse_loss(mean, y[idx].to(policy.device))
                policy.optimizer.zero_grad()
                loss.backward()
                torch.nn.utils.clip_grad_norm_(policy.parameters(), self.model.max_grad_norm)
                policy.optimizer.step()
            policy.set_training_mode(False)
            self.history.append([int(self.num_timesteps), w, float(loss.item())])

    return Kickstart()
