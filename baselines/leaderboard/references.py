"""Reference policies' per-episode results on every task's test seeds, shipped as data.

``generate`` plays the suite's reference policies (the oracle with the task's pinned settings) on
every test seed over any backend of ``jobs``, appending each record to a resumable cache
(``<cache>/<task>__<policy>.jsonl``; seeds already there are skipped), and writes the package data
file ``references/<suite>.json``. The leaderboard only ever reads that file: references are frozen
with the suite version and never recomputed on the fly.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from baselines.evaluation.provenance import package_versions
from baselines.files import write_atomic
from baselines.leaderboard.jobs import Job, append_record, job_key, job_of, read_records, run_jobs
from baselines.leaderboard.suite import DEFAULT_SUITE, Suite, load_suite

__all__ = ["REFERENCES_DIR", "generate", "load_references", "policy_kwargs", "ranking", "reference_jobs"]

REFERENCES_DIR = Path(__file__).resolve().parent / "references"


def policy_kwargs(suite: Suite, task: str, reference: str) -> dict[str, Any]:
    """Constructor arguments of a reference on ``task``, as the suite pins them (e.g. the oracle's settings)."""
    return dict(suite.task(task).reference_kwargs.get(reference, {}))


def reference_jobs(suite: Suite, tasks: list[str] | None = None, policies: list[str] | None = None,
                   seeds: int | None = None) -> list[Job]:
    """The reference jobs, cheap policies first, then the oracle task by task.

    Args:
        suite: the suite.
        tasks: task names (default: all).
        policies: reference policy names (default: the suite's).
        seeds: only the first this many test seeds of each task (default: all).
    """
    tasks = tasks or list(suite.tasks)
    policies = policies or list(suite.references)
    for p in policies:
        if p not in suite.references:
            raise ValueError(f"policy={p!r} is not a reference of {suite.name}; accepted: {list(suite.references)}")
    order = sorted(policies, key=lambda p: p == suite.anchors[1])
    jobs = []
    for ref in order:
        for task in tasks:
            for seed in list(suite.task(task).test.seeds)[:seeds]:
                jobs.append(job_of(task, suite.reference_policy(ref), policy_kwargs(suite, task, ref), 0, seed,
                                   suite.name))
    return jobs


def _cache_file(cache: Path, task: str, policy: str) -> Path:
    return cache / f"{task}__{policy}.jsonl"


def _read_cache(cache: Path, task: str, policy: str) -> dict[int, dict[str, Any]]:
    return {int(r["seed"]): r for r in read_records(_cache_file(cache, task, policy))}


def generate(cache: str | Path, suite_name: str = DEFAULT_SUITE, tasks: list[str] | None = None,
             policies: list[str] | None = None, workers: int | None = None, backend: str = "process",
             address: str | None = None, out: str | Path | None = None) -> Path | None:
    """Compute the missing reference episodes into ``cache``, then write the references file.

    The file is written only when every task × reference policy × test seed is in the cache.

    Returns:
        The path written (default ``references/<suite>.json``), or None while episodes are missing.
    """
    suite = load_suite(suite_name)
    cache = Path(cache)
    cache.mkdir(parents=True, exist_ok=True)
    versions = cache / "versions.json"  # of the machine that started the cache; a resumed run must match
    if not versions.exists():
        write_atomic(versions, json.dumps(package_versions(), sort_keys=True))
    elif json.loads(versions.read_text()) != package_versions():
        raise ValueError(f"cache {cache} was started with other package versions ({versions.read_text()}); "
                         "use a new cache directory")
    jobs = reference_jobs(suite, tasks, policies)
    # Cache files are named by reference, whichever registered policy plays it.
    ref_of = {suite.reference_policy(r): r for r in suite.references}
    done = {(t, p): set(_read_cache(cache, t, ref_of[p])) for t, p in {(j.task, j.policy) for j in jobs}}
    todo = [j for j in jobs if j.seed not in done[j.task, j.policy]]

    run_jobs(todo, workers=workers, backend=backend, address=address,
             on_record=lambda rec: append_record(_cache_file(cache, rec["task"], ref_of[rec["policy"]]), rec),
             desc="reference episodes")
    table: dict[str, dict[str, list[dict[str, Any]]]] = {}
    wall: dict[str, dict[str, float]] = {}
    for policy in suite.references:
        for task in suite.tasks.values():
            have = _read_cache(cache, task.name, policy)
            missing = [s for s in task.test.seeds if s not in have]
            if missing:
                return None
            recs = sorted((have[s] for s in task.test.seeds), key=job_key)
            wall.setdefault(policy, {})[task.name] = sum(r.pop("wall_s") for r in recs)
            for r in recs:
                r.pop("policy")
            table.setdefault(policy, {})[task.name] = recs
    payload = {"suite": suite.name, "suite_sha256": suite.sha256, "versions": json.loads(versions.read_text()),
               "oracle_settings": {t.name: t.oracle for t in suite.tasks.values()},
               **({"reference_kwargs": {t.name: t.reference_kwargs for t in suite.tasks.values()},
                   "reference_policies": suite.reference_policies} if "reference_policies" in suite.raw else {}),
               "wall_s": wall, "policies": table}
    path = Path(out) if out else REFERENCES_DIR / f"{suite.name}.json"
    write_atomic(path, json.dumps(payload, indent=1, sort_keys=True) + "\n")
    return path


def load_references(suite: Suite) -> dict[str, Any]:
    """The shipped references of ``suite``; ValueError when they were made for another suite content."""
    path = REFERENCES_DIR / f"{suite.name}.json"
    if not path.exists():
        raise ValueError(f"no references for suite {suite.name} at {path}; run python evaluate.py --build-references")
    data = json.loads(path.read_text())
    if data["suite_sha256"] != suite.sha256:
        raise ValueError(f"references {path} were made for another content of {suite.name} "
                         f"(sha256 {data['suite_sha256']}, suite {suite.sha256})")
    return data


def ranking(suite: Suite, refs: dict[str, Any]) -> tuple[dict[str, dict[str, float]], list[str], dict[str, str]]:
    """Reference means of hard J per task and policy, the ranked tasks, and why each other task is not ranked.

    A task is ranked when the oracle's mean J is at least ``suite.rank_min_gap`` × greedy's below greedy's.
    """
    zero, one = suite.anchors
    means = {t: {p: float(np.mean([r["J_hard"] for r in refs["policies"][p][t]])) for p in suite.references}
             for t in suite.tasks}
    ranked, unranked = [], {}
    for t in suite.tasks:
        gap = means[t][zero] - means[t][one]
        if gap >= suite.rank_min_gap * means[t][zero]:
            ranked.append(t)
        else:
            unranked[t] = (f"the oracle's mean J {means[t][one]:.2f} is {100 * gap / means[t][zero]:.1f} % below "
                           f"greedy's {means[t][zero]:.2f} (needs {100 * suite.rank_min_gap:.0f} %)")
    return means, ranked, unranked
