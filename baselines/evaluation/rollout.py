"""Run a policy through the ParallelEnv and record the episode."""

from __future__ import annotations

import dataclasses
import hashlib
import json
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from baselines.evaluation.provenance import git_commit, package_versions
from baselines.files import atomic_path, write_atomic
from baselines.policies.base import Policy
from pe_env import core
from pe_env.config import PEConfig
from pe_env.env import PursuitEvasionEnv, check_actions
from pe_env.privileged import PrivilegedAccessError, PrivilegedInfo, PublicInfo

__all__ = ["EpisodeRecord", "PolicyError", "check_policy_action", "own_seed", "run_episode", "summarise",
           "write_metrics"]


class PolicyError(ValueError):
    """A policy returned an invalid action or reached for privileged information it does not get, or (in the
    leaderboard's jobs) does not load or cannot play the task, e.g. a model trained on another game.

    The one-line message names the policy, task, seed and step (or run and model), and the value or the field.
    """


def policy_label(policy: Policy) -> str:
    """The policy's name and class, ``'greedy' (baselines.policies.heuristics:GreedyPolicy)``."""
    cls = type(policy)
    return f"{policy.name!r} ({cls.__module__}:{cls.__qualname__})"


def check_policy_action(policy: Policy, action: object, cfg: PEConfig, seed: int, step: int) -> np.ndarray:
    """``policy.act``'s return value as an (N, 2) float array, or PolicyError naming what is wrong with it.

    Checked here, once for every caller of ``run_episode`` (the CLI, the leaderboard's workers), so the
    error blames the policy instead of surfacing as an env error about dict keys or a truncated ``zip``.
    """
    n = cfg.n_agents
    where = f"policy {policy_label(policy)} on task {cfg.name!r}, seed {seed}, step {step}"
    want = f"accepted: an ({n}, 2) float array, finite, in [-1, 1]"
    try:
        arr = np.asarray(action)
    except (ValueError, TypeError) as err:
        raise PolicyError(f"{where}: act returned {type(action).__name__} that is not an array ({err}); {want}") \
            from None
    def shown() -> str:  # formatted only for a refusal: array2string on every step is a sixth of an episode
        return " ".join(np.array2string(arr, precision=4, threshold=8, separator=",").split())

    if arr.dtype.kind not in "fiu":
        raise PolicyError(f"{where}: act returned dtype {arr.dtype} ({shown()}); {want}")
    if arr.shape != (n, 2):
        raise PolicyError(f"{where}: act returned shape {arr.shape} ({shown()}); {want}")
    try:
        return check_actions(arr.astype(float), n)
    except ValueError:
        bad = "NaN or inf" if not np.all(np.isfinite(arr)) else f"max |a| = {np.abs(arr).max():.6g}"
        raise PolicyError(f"{where}: act returned {bad} ({shown()}); {want}") from None


@dataclass
class EpisodeRecord:
    """One executed episode.

    Arrays: t (T+1,) h; agent_pos (T+1, N, 2) km; actions (T, N, 2) executed velocities in km/h;
    rewards (T,) team rewards; target_a/b/c (M, 2); observer_pos, boresight (T+1, P, 2);
    parts: per-step cost parts (T,) arrays from the env's infos.
    """

    seed: int
    config: PEConfig
    t: np.ndarray
    agent_pos: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    target_a: np.ndarray
    target_b: np.ndarray
    target_c: np.ndarray
    observer_pos: np.ndarray
    boresight: np.ndarray
    parts: dict[str, np.ndarray]
    solve_info: dict[str, float] = field(default_factory=dict)

    def metrics(self) -> dict[str, float]:
        """seed, J_hard, J_smooth (α = config.alpha), energy E, m̄, n̄ (hard), plus solve diagnostics."""
        h = self.config.horizon
        p = self.parts
        out = {
            "seed": int(self.seed),
            "J_hard": float(p["cost_hard"].sum()),
            "J_smooth": float(p["cost_smooth"].sum()),
            "energy": float(p["energy"].sum()),
            "m_bar": float(p["missed_hard"].sum() / h),
            "n_bar": float(p["detect_hard"].sum() / h),
            "return": float(self.rewards.sum()),
        }
        return {**out, **self.solve_info}

    def j_hard_refined(self, factor: int) -> float:
        """The executed trajectory's hard J (10) with ``factor`` × the env's quadrature points per step.

        The same positions and piecewise-constant velocities, integrated on a finer grid: how much of the
        score comes from the env's sampling of the beams and discs between its quadrature points.
        """
        if isinstance(factor, bool) or not isinstance(factor, int) or factor < 1:
            raise ValueError(f"factor={factor!r} is invalid; accepted: an integer >= 1")
        fine = dataclasses.replace(self.config, quadrature_points=factor * self.config.quadrature_points)
        parts = core.trajectory_parts(fine, self.agent_pos, self.target_a, self.target_b, self.target_c)
        return float(core.step_costs(fine, parts)[0].sum())

    def save_npz(self, path: str | Path) -> None:
        """Write the episode in the documented ``episode_<seed>.npz`` format."""
        with atomic_path(path) as tmp:
            np.savez_compressed(
                tmp, t=self.t, agent_pos=self.agent_pos, actions=self.actions, rewards=self.rewards,
                target_a=self.target_a, target_b=self.target_b, target_c=self.target_c,
                observer_pos=self.observer_pos, boresight=self.boresight, config=np.array(self.config.to_json()),
            )


def run_episode(
    cfg: PEConfig, policy: Policy, seed: int, free_start: bool = False, render: bool = False
) -> tuple[EpisodeRecord, list[np.ndarray]]:
    """Play one episode of ``policy`` on a fresh env seeded with ``seed``.

    Args:
        cfg: the game.
        policy: the team policy.
        seed: the env's reset seed (it draws targets and, for fixed start, positions); a learned-track policy
            that uses no privileged information gets ``own_seed(seed)`` at reset instead.
        free_start: let the policy choose the initial positions (the paper's problem); the env is
            reset again with those positions and the same targets.
        render: also return the env's rgb_array frames, one per state.

    Returns:
        (the record, the frames (empty unless render)).
    """
    env = PursuitEvasionEnv(cfg, render_mode="rgb_array" if render else None)
    obs, _ = env.reset(seed=seed)
    info = env.privileged
    given = _given_info(policy, info)
    t_start = time.perf_counter()
    if free_start:
        x0 = _guarded(given, cfg, seed, "initial_positions", policy.initial_positions, given)
        if x0 is None:
            raise ValueError(f"policy {policy.name!r} does not choose start positions; drop --free-start")
        obs, _ = env.reset(options={"initial_positions": x0, "target_a": info.target_a,
                                    "target_b": info.target_b, "target_c": info.target_c})
        info = env.privileged
        given = _given_info(policy, info)
    _guarded(given, cfg, seed, "reset", policy.reset, given, _given_seed(policy, seed))
    solve_time = time.perf_counter() - t_start
    agents = env.possible_agents
    pos, acts, rews, frames = [env.positions], [], [], []
    parts: dict[str, list[float]] = {}
    if render:
        frames.append(env.render())
    while env.agents:
        action = _guarded(given, cfg, seed, f"step {len(acts)}", policy.act, np.stack([obs[a] for a in agents]),
                          env.t)
        action = check_policy_action(policy, action, cfg, seed, len(acts))
        obs, rew, _, _, infos = env.step(dict(zip(agents, action)))
        pos.append(env.positions)
        acts.append((pos[-1] - pos[-2]) / cfg.dt)
        rews.append(rew[agents[0]])
        for k, v in infos[agents[0]].items():
            parts.setdefault(k, []).append(v)
        if render:
            frames.append(env.render())
    env.close()
    t = info.step_times()
    record = EpisodeRecord(
        seed=seed, config=cfg, t=t, agent_pos=np.stack(pos), actions=np.stack(acts),
        rewards=np.asarray(rews), target_a=info.target_a, target_b=info.target_b, target_c=info.target_c,
        observer_pos=info.observer_positions(t), boresight=np.array(info.boresights(t)),
        parts={k: np.asarray(v) for k, v in parts.items()},
        solve_info={"solve_time": solve_time, **policy.solve_info()},
    )
    return record, frames


def _given_info(policy: Policy, info: PrivilegedInfo) -> PrivilegedInfo | PublicInfo:
    """``policy``'s info at reset: ``info`` if its class says it uses privileged information, else its public view."""
    return info if type(policy).uses_privileged_info else PublicInfo(info.config, f"policy {policy_label(policy)}")


def own_seed(seed: int) -> int:
    """The seed a learned-track policy without privileged information gets at reset, for its own randomness.

    The first 4 bytes of SHA-256 of the episode's seed (an integer in [0, 2**32)): the same episode gives the
    same seed, so runs reproduce and verify, but re-seeding the env with it draws another episode. (It is no
    secret: the test seeds are public, and a policy could search them, for the one whose hash this is or whose
    first observation matches its own; the outside code kept with an entry is there to be read.)
    """
    return int.from_bytes(hashlib.sha256(f"pe_env policy seed {int(seed)}".encode()).digest()[:4], "big")


def _given_seed(policy: Policy, seed: int) -> int:
    """``policy``'s seed at reset: the episode's, or ``own_seed`` of it for a learned one on the public view."""
    cls = type(policy)
    return own_seed(seed) if cls.track == "learned" and not cls.uses_privileged_info else seed


def _guarded(given: PrivilegedInfo | PublicInfo, cfg: PEConfig, seed: int, when: str, method: Callable[..., Any],
             *args: Any) -> Any:
    """``method(*args)``, a policy's; PolicyError when it reached for privileged information it does not get.

    The view keeps the first such access, so a policy that catches ``PrivilegedAccessError`` is refused too.
    """
    try:
        out = method(*args)
    except PrivilegedAccessError:
        out = None
    violation = getattr(given, "violation", None)
    if violation is not None:
        raise PolicyError(f"{violation} (task {cfg.name!r}, seed {seed}, {when})")
    return out


def write_metrics(records: list[EpisodeRecord], path: str | Path, extra: dict | None = None) -> None:
    """Write ``metrics.json``.

    Its keys: ``**extra``, "pe_env_version", "git_commit", "summary" (see ``summarise``) and
    "episodes" (the per-episode metrics).
    """
    episodes = [r.metrics() for r in records]
    payload = {**(extra or {}), "pe_env_version": package_versions().get("pe_env", "unknown"),
               "git_commit": git_commit(), "summary": summarise(episodes), "episodes": episodes}
    write_atomic(path, json.dumps(payload, indent=2))


def summarise(episodes: list[dict[str, Any]]) -> dict[str, dict[str, float | int | None]]:
    """{metric: {"mean", "std" (ddof=1; None with one episode), "n"}} over the episodes' numeric metrics.

    A metric counts when every episode has a number for it (bools and strings are not); the seed
    is left out, being a label.
    """
    names = [k for k in (episodes[0] if episodes else {}) if k != "seed" and all(_numeric(e.get(k)) for e in episodes)]
    out: dict[str, dict[str, float | int | None]] = {}
    for name in names:
        values = np.array([e[name] for e in episodes], dtype=float)
        out[name] = {"mean": float(values.mean()), "std": float(values.std(ddof=1)) if len(values) > 1 else None,
                     "n": len(values)}
    return out


def _numeric(value: Any) -> bool:
    return isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, bool)
