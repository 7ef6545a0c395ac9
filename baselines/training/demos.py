"""``demos.py``: a teacher's (the oracle's) episodes on train seeds, stored as a Minari dataset.

Minari is Farama's offline-RL format; the episodes are played through the Gymnasium wrapper
(``pe_env/PursuitEvasion-v0``, the whole team as one agent), so a dataset holds, per episode, the joint
observations (T+1, N·D), the teacher's joint actions (T, 2N) as the env received them (float32), the team
rewards (T,), terminations and truncations (T,) and the env's infos (T+1 arrays, the reset's first), with
the episode's reset seed in its metadata (the seed redraws the targets: ``env.reset(seed=seed)``).

Layout of ``--out`` (default ``runs/demos/<scenario>/<teacher>``):

- ``shards/<id>/``: one Minari dataset per block of ``--shard`` seeds, written by a worker process; a shard
  counts once its ``shard.json`` (seeds, J, the teacher's diagnostics, seconds) is written, so an
  interrupted build resumes at the first missing shard.
- ``pe_env/<scenario>/<teacher>-v<ENV_VERSION>/``: the combined dataset
  (``minari.MinariDataset(path / "data")``, or ``minari.load_dataset`` with ``MINARI_DATASETS_PATH=OUT``).
- ``manifest.json``: the config, the teacher and its arguments, the code commit the build began at, the seeds,
  each episode's J and the demonstration cost (teacher seconds summed over episodes, and the build's wall time).

``load_demonstrations(OUT)`` reads it back as arrays (``TeacherEpisodes``). Nothing is downloaded: Minari
runs offline here.
"""

from __future__ import annotations

import json
import os
import shutil
import sys
import time
from collections.abc import Iterator
from concurrent.futures import ProcessPoolExecutor, as_completed
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from baselines.cli import UsageError, parse_args, parse_config, parse_json_object, run_cli
from pe_env.config import SCENARIOS, PEConfig

__all__ = ["DemoArgs", "TeacherEpisodes", "build_demonstrations", "dataset_id", "load_demonstrations", "main"]

MANIFEST = "manifest.json"


@dataclass(frozen=True)
class DemoArgs:
    """Play a teacher policy on train seeds and store its episodes as a Minari dataset (resumable)."""

    scenario: str = field(default="small", metadata={"help": "scenario name", "choices": sorted(SCENARIOS)})
    teacher: str = field(default="oracle", metadata={"help": "registered policy that plays the episodes"})
    teacher_kwargs: str = field(default="{}", metadata={"help": "JSON object of the teacher's arguments"})
    first_seed: int = field(default=0, metadata={"help": "first reset seed (train seeds: 0-9999)", "min": 0})
    episodes: int = field(default=200, metadata={"help": "number of episodes (seeds first_seed upward)", "min": 1})
    shard: int = field(default=25, metadata={"help": "episodes per shard (the unit of work and of resuming)",
                                             "min": 1})
    workers: int = field(default=1, metadata={"help": "worker processes (one thread each)", "min": 1})
    out: str | None = field(default=None, metadata={
        "help": "directory; default runs/demos/<scenario>/<teacher> (<teacher>-dart<noise> with --noise)"})
    overwrite: bool = field(default=False, metadata={
        "help": "start again: clear an --out that holds another build (other scenario, teacher or arguments)"})
    progress: bool = field(default=True, metadata={"help": "show a progress bar over episodes"})
    noise: float = field(default=0.0, metadata={
        "help": "DART: the std of Gaussian noise added to the teacher's actions before the env gets them (action "
                "units, clipped to [-1, 1]; seeded by the episode's seed); the dataset's labels stay the teacher's "
                "clean actions (infos['teacher_action']). 0: the teacher's own path", "min": 0.0})


def dataset_id(scenario: str, teacher: str) -> str:
    """The Minari id of a combined dataset: ``pe_env/<scenario>/<teacher>-v<ENV_VERSION>``."""
    from pe_env.env import ENV_VERSION

    return f"pe_env/{scenario}/{teacher}-v{ENV_VERSION}"


@contextmanager
def _datasets_root(path: Path) -> Iterator[None]:
    """Minari writes datasets under $MINARI_DATASETS_PATH: point it at ``path`` for the block."""
    old = os.environ.get("MINARI_DATASETS_PATH")
    os.environ["MINARI_DATASETS_PATH"] = str(path)
    try:
        yield
    finally:
        if old is None:
            os.environ.pop("MINARI_DATASETS_PATH", None)
        else:
            os.environ["MINARI_DATASETS_PATH"] = old


_TEACHERS: dict[str, Any] = {}  # a worker's teacher, built once (planners keep their compiled NLP)


def _teacher(name: str, kwargs: dict[str, Any]):
    from baselines.evaluation.registry import make_policy, policy_class
    from baselines.policies.oracle import OraclePolicy

    key = json.dumps([name, kwargs], sort_keys=True)
    if key not in _TEACHERS:
        quiet = {"progress": False} if issubclass(policy_class(name), OraclePolicy) else {}
        _TEACHERS[key] = make_policy(name, **{**quiet, **kwargs})
    return _TEACHERS[key]


def _play_shard(cfg_json: str, teacher: str, kwargs: dict[str, Any], seeds: list[int], shard_dir: str,
                shard_id: str, noise: float = 0.0) -> dict[str, Any]:
    """Play ``seeds`` with the teacher through the Gymnasium wrapper and write them as one Minari dataset.

    With ``noise`` > 0 (DART, Laskey et al. 2017) the env gets clip(teacher + N(0, noise²), −1, 1), so the
    episode leaves the teacher's path and a re-planning teacher labels states off it; the clean action is
    kept as the label in ``infos["teacher_action"]`` (zeros at the reset entry)."""
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(var, "1")
    import gymnasium as gym
    import minari
    from minari.data_collector import EpisodeBuffer

    from pe_env import GYM_ID
    from pe_env.privileged import PublicInfo

    cfg = PEConfig(**json.loads(cfg_json))
    overrides = {k: v for k, v in cfg.to_dict().items() if k != "name"}
    env = gym.make(GYM_ID, scenario=cfg.name, **overrides)
    par = env.unwrapped.par_env
    policy = _teacher(teacher, kwargs)
    n = cfg.n_agents
    buffers, episodes = [], []
    for seed in seeds:
        t0 = time.perf_counter()
        obs, info = env.reset(seed=seed)
        policy.reset(par.privileged if type(policy).uses_privileged_info else PublicInfo(cfg, f"teacher {teacher}"),
                     seed=seed)
        plan_s = time.perf_counter() - t0
        rng = np.random.default_rng([int(seed), 38])  # the noise of this episode, whatever the shard
        rec = {"observations": [obs], "actions": [], "rewards": [], "terminations": [], "truncations": [],
               "infos": {k: [v] for k, v in info.items()}}
        if noise:
            rec["infos"]["teacher_action"] = [np.zeros(2 * n, np.float32)]
        done = False
        while not done:
            label = np.asarray(policy.act(obs.reshape(n, -1), par.t), dtype=np.float32).reshape(-1)
            act = np.clip(label + noise * rng.standard_normal(label.shape), -1.0, 1.0).astype(np.float32) \
                if noise else label
            obs, rew, term, trunc, info = env.step(act)
            if noise:
                info = {**info, "teacher_action": label}
            for key, val in (("observations", obs), ("actions", act), ("rewards", rew), ("terminations", term),
                             ("truncations", trunc)):
                rec[key].append(val)
            for k, v in info.items():
                rec["infos"][k].append(v)
            done = term or trunc
        buffers.append(EpisodeBuffer(
            id=len(buffers), seed=seed, observations=np.stack(rec["observations"]),
            actions=np.stack(rec["actions"]), rewards=rec["rewards"], terminations=rec["terminations"],
            truncations=rec["truncations"], infos={k: np.asarray(v) for k, v in rec["infos"].items()}))
        diag = {k: v for k, v in policy.solve_info().items() if isinstance(v, (int, float, str))}
        episodes.append({"seed": int(seed), "J_hard": -float(np.sum(rec["rewards"])),
                         "teacher_s": float(diag.get("planning_s", plan_s)),
                         "episode_s": time.perf_counter() - t0,
                         **{k: diag[k] for k in ("J_hard_planned", "solver_status") if k in diag}})
    root = Path(shard_dir)
    with _datasets_root(root):
        import warnings

        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)  # Minari's reminders of optional metadata fields
            minari.create_dataset_from_buffers(shard_id, buffers, env=env, algorithm_name=teacher,
                                               author="pe_env demos.py", description=f"{teacher} on {cfg.name}")
    env.close()
    return {"seeds": [int(s) for s in seeds], "episodes": episodes}


def _shard_id(scenario: str, teacher: str, first: int) -> str:
    return f"shards/{scenario}-{teacher}-seed{first:05d}-v0"


def build_demonstrations(args: DemoArgs) -> Path:
    """Play the missing shards (over ``args.workers`` processes), combine them and write the manifest.

    Returns:
        The output directory.

    Raises:
        UsageError: a bad argument (naming its flag), or an ``--out`` holding another build without
            ``--overwrite``.
    """
    from baselines.evaluation.registry import policy_class
    from baselines.leaderboard.suite import load_suite

    cfg = parse_config(args.scenario, None)
    try:
        policy_class(args.teacher)
    except ValueError as err:
        raise UsageError(f"--teacher={args.teacher!r}: {err}") from None
    kwargs = parse_json_object(args.teacher_kwargs, "--teacher-kwargs")
    train = load_suite().seed_sets["train"]
    if args.first_seed + args.episodes - 1 > train.last:
        raise UsageError(f"--first-seed={args.first_seed} with --episodes={args.episodes} is invalid; accepted: "
                         f"seeds within the train seeds {train.first}..{train.last}")
    default = f"runs/demos/{args.scenario}/{args.teacher}" + (f"-dart{args.noise:g}" if args.noise else "")
    out = Path(args.out or default).resolve()  # Minari wants absolute paths
    from baselines.evaluation.provenance import git_commit

    commit = git_commit()
    build = {"config": cfg.to_dict(), "teacher": args.teacher, "teacher_kwargs": kwargs, "shard": args.shard,
             **({"noise": args.noise} if args.noise else {})}
    manifest_path = out / MANIFEST
    if manifest_path.is_file():
        old = json.loads(manifest_path.read_text())
        if {k: old.get(k) for k in build} != build or old.get("noise", 0.0) != args.noise:
            if not args.overwrite:
                raise UsageError(f"--out={str(out)!r} holds another build ({old.get('teacher')} on "
                                 f"{old.get('config', {}).get('name')}); pass --overwrite to replace it")
            shutil.rmtree(out)
        elif old.get("code_commit", commit) != commit:
            print(f"demos.py: {out} was begun at commit {old['code_commit']}, this is {commit}: the new shards are "
                  "played by this code", file=sys.stderr)
    out.mkdir(parents=True, exist_ok=True)
    if not manifest_path.is_file():  # the commit the build began at, for the episodes it plays
        _write_json(manifest_path, {**build, "code_commit": commit, "seeds": [], "episodes": []})
    seeds = list(range(args.first_seed, args.first_seed + args.episodes))
    blocks = [seeds[i:i + args.shard] for i in range(0, len(seeds), args.shard)]
    done: dict[str, dict[str, Any]] = {}
    todo = []
    for block in blocks:
        sid = _shard_id(args.scenario, args.teacher, block[0])
        marker = out / sid / "shard.json"
        if marker.is_file() and json.loads(marker.read_text())["seeds"] == block:
            done[sid] = json.loads(marker.read_text())
        else:
            shutil.rmtree(out / sid, ignore_errors=True)  # a shard interrupted mid-write
            todo.append((sid, block))
    t0 = time.perf_counter()
    bar = tqdm(total=len(seeds), initial=sum(len(d["seeds"]) for d in done.values()),
               desc=f"{args.teacher} demonstrations on {args.scenario}", disable=not args.progress)
    cfg_json = cfg.to_json()

    def finish(sid: str, res: dict[str, Any]) -> None:
        res["wall_s"] = time.perf_counter() - t0
        _write_json(out / sid / "shard.json", res)
        done[sid] = res
        bar.update(len(res["seeds"]))

    if args.workers == 1:
        for sid, block in todo:
            finish(sid, _play_shard(cfg_json, args.teacher, kwargs, block, str(out), sid, args.noise))
    elif todo:
        import multiprocessing as mp

        with ProcessPoolExecutor(max_workers=args.workers, mp_context=mp.get_context("spawn")) as pool:
            futures = {pool.submit(_play_shard, cfg_json, args.teacher, kwargs, block, str(out), sid, args.noise): sid
                       for sid, block in todo}
            for fut in as_completed(futures):
                finish(futures[fut], fut.result())
    bar.close()
    episodes = sorted((e for d in done.values() for e in d["episodes"]), key=lambda e: e["seed"])
    _combine(out, cfg, args.teacher, [_shard_id(args.scenario, args.teacher, b[0]) for b in blocks])
    began = json.loads(manifest_path.read_text()).get("code_commit", commit)
    _write_json(manifest_path, {**build, "code_commit": began, "dataset_id": dataset_id(args.scenario, args.teacher),
                                "seeds": seeds, "episodes": episodes,
                                "teacher_s": float(sum(e["teacher_s"] for e in episodes)),
                                "episode_s": float(sum(e["episode_s"] for e in episodes)),
                                "J_hard_mean": float(np.mean([e["J_hard"] for e in episodes]))})
    return out


def _combine(out: Path, cfg: PEConfig, teacher: str, shard_ids: list[str]) -> None:
    """(Re)build the combined Minari dataset from the shards, in seed order.

    The episodes are copied into new buffers rather than through ``minari.combine_datasets``, which drops
    the episodes' seeds (Minari 0.5.4).
    """
    import warnings

    import gymnasium as gym
    import minari
    from minari.data_collector import EpisodeBuffer

    from pe_env import GYM_ID

    buffers = []
    for sid in shard_ids:
        ds = minari.MinariDataset(out / sid / "data")
        meta = list(ds.storage.get_episode_metadata(range(ds.total_episodes)))
        for ep, m in zip(ds.iterate_episodes(), meta):
            buffers.append(EpisodeBuffer(id=len(buffers), seed=int(m["seed"]), observations=ep.observations,
                                         actions=ep.actions, rewards=list(ep.rewards),
                                         terminations=list(ep.terminations), truncations=list(ep.truncations),
                                         infos=ep.infos))
    did = dataset_id(cfg.name, teacher)
    shutil.rmtree(out / did, ignore_errors=True)
    overrides = {k: v for k, v in cfg.to_dict().items() if k != "name"}
    env = gym.make(GYM_ID, scenario=cfg.name, **overrides)
    with _datasets_root(out), warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # Minari's reminders of optional metadata fields
        minari.create_dataset_from_buffers(did, buffers, env=env, algorithm_name=teacher, author="pe_env demos.py",
                                           description=f"{teacher} on {cfg.name}, train seeds")
    env.close()


def _write_json(path: Path, data: dict[str, Any]) -> None:
    """Atomically: a temporary file renamed over ``path``."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + f".{os.getpid()}.part")
    tmp.write_text(json.dumps(data, indent=1))
    os.replace(tmp, path)


@dataclass
class TeacherEpisodes:
    """A demonstration set as arrays: E episodes of T steps, N agents, observations of width D.

    Attributes:
        config: the game they were played on.
        seeds: (E,) reset seeds.
        obs: (E, T+1, N, D) float32 observations (the last one after the final step).
        actions: (E, T, N, 2) float32 the teacher's actions.
        rewards: (E, T) team rewards.
        j_hard: (E,) the episodes' hard J (= −Σ rewards).
        labels: (E, T, N, 2) float32 the teacher's actions at the states visited: ``actions`` itself, except in
            a DART set (``noise`` > 0), where ``actions`` are what the env got and these the clean actions.
        teacher_s: seconds the teacher spent planning, summed over the episodes.
        teacher: the teacher's registered name.
    """

    config: PEConfig
    seeds: np.ndarray
    obs: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    j_hard: np.ndarray
    teacher_s: float
    teacher: str
    labels: np.ndarray | None = None

    def __post_init__(self) -> None:
        if self.labels is None:
            self.labels = self.actions

    def subset(self, index: np.ndarray | slice) -> TeacherEpisodes:
        """The episodes ``index`` (e.g. a split into fitting and held-out episodes)."""
        return TeacherEpisodes(self.config, self.seeds[index], self.obs[index], self.actions[index],
                               self.rewards[index], self.j_hard[index], self.teacher_s, self.teacher,
                               self.labels[index])


def load_demonstrations(path: str | Path) -> TeacherEpisodes:
    """Read a ``demos.py`` output directory (its manifest and combined Minari dataset) as arrays.

    Raises:
        ValueError: not a finished ``demos.py`` directory, or a dataset that does not match its manifest.
    """
    import minari

    out = Path(path).resolve()
    manifest_path = out / MANIFEST
    if not manifest_path.is_file():
        raise ValueError(f"demos={str(out)!r} is not a demos.py output directory: {MANIFEST} is missing")
    man = json.loads(manifest_path.read_text())
    if "dataset_id" not in man:
        raise ValueError(f"demos={str(out)!r} is a build still under way (its shards are not combined); run demos.py "
                         "again to finish it")
    cfg = PEConfig(**man["config"])
    ds = minari.MinariDataset(out / man["dataset_id"] / "data")
    n = cfg.n_agents
    seeds = [m["seed"] for m in ds.storage.get_episode_metadata(range(ds.total_episodes))]
    obs, act, lab, rew = [], [], [], []
    for ep in ds.iterate_episodes():
        obs.append(ep.observations.reshape(len(ep.observations), n, -1))
        act.append(ep.actions.reshape(len(ep.actions), n, 2))
        lab.append(ep.infos["teacher_action"][1:].reshape(len(ep.actions), n, 2) if "teacher_action" in ep.infos
                   else act[-1])
        rew.append(ep.rewards)
    order = np.argsort(seeds)
    seeds_arr = np.asarray(seeds)[order]
    if seeds_arr.tolist() != sorted(man["seeds"]):
        raise ValueError(f"demos={str(out)!r}: the dataset's seeds do not match its manifest")
    rewards = np.stack(rew)[order].astype(float)
    return TeacherEpisodes(cfg, seeds_arr, np.stack(obs)[order].astype(np.float32),
                           np.stack(act)[order].astype(np.float32), rewards, -rewards.sum(axis=1),
                           float(man["teacher_s"]), man["teacher"], np.stack(lab)[order].astype(np.float32))


def main(argv: list[str] | None = None) -> None:
    """Entry point of ``demos.py``: a refused argument ends in one line on stderr and exit code 2."""

    def run() -> None:
        out = build_demonstrations(parse_args(DemoArgs, argv))
        man = json.loads((out / MANIFEST).read_text())
        print(f"{len(man['seeds'])} episodes of {man['teacher']} in {out} (mean J {man['J_hard_mean']:.3f}, "
              f"{man['teacher_s']:.0f} s of planning); load with baselines.training.demos.load_demonstrations")

    run_cli("demos.py", run)

