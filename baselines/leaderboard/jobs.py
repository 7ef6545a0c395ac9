"""Evaluation jobs (task, policy, run, seed) and the backends that run them: serial, local processes, Ray.

An episode is a pure function of its job: the seed list is fixed before anything is dispatched,
results come back keyed by job and are sorted by (task, run, seed), so every per-episode number is
bitwise the same whatever the backend or the number of workers. Workers run one thread each
(BLAS, torch, CasADi), which is also what makes float results independent of the worker count.
"""

from __future__ import annotations

import json
import os
import sys
import time
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import ProcessPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from tqdm import tqdm

from baselines.evaluation.rollout import PolicyError
from baselines.policies.base import Policy

__all__ = ["BACKENDS", "RECORD_FIELDS", "RETRIES", "Job", "append_record", "check_jobs", "job_key", "job_of",
           "read_records", "run_job", "run_jobs"]

BACKENDS = ("process", "ray")
# A job whose worker process dies (killed, out of memory, os._exit) is run again up to this many times, on
# Ray and in the process pool alike; an episode is a pure function of its job, so the retried record is the same.
RETRIES = 3
# Per-episode fields kept in records: deterministic functions of the job (no wall times).
RECORD_FIELDS = ("J_hard", "J_smooth", "energy", "m_bar", "n_bar", "return")
_ORACLE_FIELDS = ("solver_status", "J_hard_planned", "el_residual", "ipopt_iterations", "best")


@dataclass(frozen=True)
class Job:
    """One episode to play.

    Attributes:
        task: task name in the suite.
        policy: a registered policy name or ``package.module:Class``.
        kwargs: JSON object of the policy's constructor arguments (``model`` included, if any).
        run: index of the training run (0 for policies with one run).
        seed: the env's reset seed.
        suite: the suite name.
        path: a folder put first on the import path before the policy is imported (a submitted entry's
            kept code, ``method.code.path``); "" for none.
    """

    task: str
    policy: str
    kwargs: str
    run: int
    seed: int
    suite: str
    path: str = ""


def job_key(rec: dict[str, Any]) -> tuple[str, int, int]:
    """Sort key of a record or job: (task, run, seed)."""
    return rec["task"], int(rec["run"]), int(rec["seed"])


_POLICIES: dict[tuple[str, str], Policy] = {}


def _single_thread() -> None:
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ[var] = "1"
    try:
        import torch
    except ImportError:
        return
    torch.set_num_threads(1)


def _policy(job: Job, built: dict[tuple[str, str], Policy]) -> Policy:
    """The job's policy (built once per (policy, kwargs) in ``built``), checked against its task's game.

    A policy that does not load or cannot play the task (e.g. a model trained on another game) is the
    entry's mistake, not a crash: a PolicyError of one line naming the job and its model, as evaluate mode
    gives.
    """
    from baselines.evaluation.registry import add_code_path, make_policy
    from baselines.leaderboard.suite import load_suite

    kwargs = json.loads(job.kwargs)
    where = (f"policy {job.policy!r} on task {job.task!r}, run {job.run}"
             + (f" (--model {kwargs['model']})" if "model" in kwargs else ""))
    key = (job.policy, job.kwargs)
    if key not in built:
        if job.path:
            add_code_path(job.path)
        try:
            built[key] = make_policy(job.policy, **kwargs)
        except Exception as err:  # a model that does not load: the loaders' messages name the file
            raise PolicyError(f"{where}: cannot load ({type(err).__name__}: {' '.join(str(err).split())})") \
                from None
    try:
        built[key].check_config(load_suite(job.suite).task(job.task).config)
    except ValueError as err:
        fix = ("; accepted: a model trained on the task's game (--model RUN with one subdirectory per task, "
               "RUN/<task>)") if "model" in kwargs else ""
        raise PolicyError(f"{where}: {' '.join(str(err).split())}{fix}") from None
    return built[key]


def check_jobs(jobs: Iterable[Job]) -> None:
    """Build each distinct (policy, kwargs, task) of ``jobs`` once, here, before any episode is played.

    Raises:
        PolicyError: one line naming the first job whose policy does not load or cannot play its task.
    """
    seen = set()
    for job in jobs:
        if (job.policy, job.kwargs, job.task, job.path) not in seen:
            seen.add((job.policy, job.kwargs, job.task, job.path))
            _policy(job, {})  # a fresh policy per task: one that loads its model lazily loads the task's


def run_job(job: Job) -> dict[str, Any]:
    """Play one job's episode (fixed start) and return its record.

    The policy object is built once per (policy, kwargs) in each worker and reused, so planners keep
    their compiled problems across seeds.

    Returns:
        {task, policy, run, seed, J_hard, J_smooth, energy, m_bar, n_bar, return, wall_s, [oracle fields]}.
    """
    from baselines.evaluation.rollout import run_episode
    from baselines.leaderboard.suite import load_suite

    suite = load_suite(job.suite)
    cfg = suite.task(job.task).config
    policy = _policy(job, _POLICIES)
    t0 = time.perf_counter()
    record, _ = run_episode(cfg, policy, job.seed)
    metrics = record.metrics()
    out: dict[str, Any] = {"task": job.task, "policy": job.policy, "run": job.run, "seed": job.seed}
    out.update({k: float(metrics[k]) for k in RECORD_FIELDS})
    out.update({k: metrics[k] for k in _ORACLE_FIELDS if k in metrics})
    factor = suite.raw.get("fine_quadrature_factor")
    if factor:  # the suite reports each episode's J on a finer grid beside the env's (pe-bench-v2 on)
        out["J_hard_fine"] = record.j_hard_refined(int(factor))
    out["wall_s"] = time.perf_counter() - t0
    return out


def _process(jobs: list[Job], workers: int) -> Iterator[dict[str, Any]]:
    if workers == 1:
        _single_thread()
        for job in jobs:
            yield run_job(job)
        return
    todo, tries = list(jobs), dict.fromkeys(jobs, 0)
    while todo:
        # A dead worker breaks the whole pool: every job it had not finished is run again in a new one.
        with ProcessPoolExecutor(max_workers=workers, initializer=_single_thread) as pool:
            futures = {pool.submit(run_job, job): job for job in todo}
            broken = set()
            try:
                for fut in as_completed(futures):
                    try:
                        yield fut.result()
                    except BrokenProcessPool:
                        broken.add(futures[fut])
            except PolicyError as err:  # the worker's one line, without concurrent.futures' remote traceback
                pool.shutdown(wait=True, cancel_futures=True)
                raise PolicyError(str(err)) from None
        todo = [job for job in futures.values() if job in broken]  # in the order submitted
        # The pool hands out jobs in the order submitted, so the dead worker was playing one of the first
        # `workers` unfinished ones (which one, the pool cannot tell): those are retried, each at most RETRIES
        # times and named in one line each; the others had not started.
        playing = todo[:workers]
        for job in playing:
            tries[job] += 1
        over = [job for job in playing if tries[job] > RETRIES]
        if over:
            which = " or ".join(f"task {job.task!r}, run {job.run}, seed {job.seed}" for job in over)
            raise PolicyError(f"policy {over[0].policy!r} on {which}: the worker process playing "
                              f"{'it' if len(over) == 1 else 'one of them'} died {tries[over[0]]} times; accepted: "
                              f"at most {RETRIES} retries")
        for job in playing:
            model = json.loads(job.kwargs).get("model")
            tqdm.write(f"a worker process died: retry {tries[job]} of {RETRIES} of task {job.task!r}, run {job.run}, "
                       f"seed {job.seed}" + (f" (model {model})" if model else "")
                       + f", one of the {len(playing)} job(s) the pool was playing", file=sys.stderr)


def _ray(jobs: list[Job], workers: int, address: str | None) -> Iterator[dict[str, Any]]:
    try:
        import ray
    except ImportError as err:
        raise ValueError("backend='ray' needs Ray: pip install 'pe_env[ray]'") from err
    if not ray.is_initialized():
        ray.init(address=address, num_cpus=None if address else workers, include_dashboard=False,
                 log_to_driver=False, runtime_env={"env_vars": {"OMP_NUM_THREADS": "1"}})

    @ray.remote(num_cpus=1, max_retries=RETRIES)
    def remote(job: Job) -> dict[str, Any]:
        _single_thread()
        return run_job(job)

    pending = [remote.remote(job) for job in jobs]
    while pending:
        done, pending = ray.wait(pending, num_returns=1)
        try:
            rec = ray.get(done[0])
        except ray.exceptions.RayTaskError as err:
            for ref in pending:
                ray.cancel(ref)
            if isinstance(err.cause, PolicyError):
                raise PolicyError(str(err.cause)) from None
            raise
        yield rec


def run_jobs(jobs: Iterable[Job], workers: int | None = None, backend: str = "process", address: str | None = None,
             on_record: Callable[[dict[str, Any]], None] | None = None, desc: str = "episodes") -> list[dict[str, Any]]:
    """Run ``jobs`` and return their records sorted by (policy, task, run, seed).

    Args:
        jobs: the episodes, dispatched in this order (the result's order does not depend on it).
        workers: local worker processes (default: all cores); for Ray, the CPUs of a local cluster.
        backend: "process" (local processes; 1 worker runs in this process) or "ray".
        address: Ray cluster address (``ray start --head`` prints it); None starts a local one.
        on_record: called with each record as it arrives (e.g. to append it to a resumable cache).
        desc: progress bar label.
    """
    jobs = list(jobs)
    workers = workers or os.cpu_count() or 1
    if not isinstance(workers, int) or workers < 1:
        raise ValueError(f"workers={workers!r} is invalid; accepted: an integer >= 1")
    if backend not in BACKENDS:
        raise ValueError(f"backend={backend!r} is invalid; accepted: {BACKENDS}")
    stream = _process(jobs, workers) if backend == "process" else _ray(jobs, workers, address)
    records = []
    with tqdm(stream, total=len(jobs), desc=desc, disable=not jobs) as bar:  # closed before an error's line
        for rec in bar:
            records.append(rec)
            if on_record is not None:
                on_record(rec)
    return sorted(records, key=lambda r: (r["policy"], *job_key(r)))


def job_of(task: str, policy: str, kwargs: dict[str, Any], run: int, seed: int, suite: str, path: str = "") -> Job:
    """A ``Job`` with ``kwargs`` serialised canonically."""
    return Job(task, policy, json.dumps(kwargs, sort_keys=True), run, seed, suite, path)


def append_record(path: str | Path, rec: dict[str, Any]) -> None:
    """Append ``rec`` as one JSON line to the cache file ``path``, on disk before this returns.

    A line torn by an earlier kill is closed first, so that the new record starts a line of its own.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("ab+") as fh:
        end = fh.seek(0, os.SEEK_END)
        torn = False
        if end:
            fh.seek(end - 1)
            torn = fh.read(1) != b"\n"
        fh.write((b"\n" if torn else b"") + (json.dumps(rec, sort_keys=True) + "\n").encode())
        fh.flush()
        os.fsync(fh.fileno())


def read_records(path: str | Path) -> list[dict[str, Any]]:
    """The records of a cache file written by ``append_record``; [] when it does not exist.

    A line torn by a kill (not JSON) is left out: its job runs again.
    """
    path = Path(path)
    if not path.exists():
        return []
    out = []
    for line in path.read_text(errors="replace").splitlines():
        try:
            rec = json.loads(line)
        except json.JSONDecodeError:
            continue
        if isinstance(rec, dict):
            out.append(rec)
    return out
