"""Leaderboard entries: evaluate a policy on the suite's test seeds, write, validate and verify entry files.

An entry (``entry.schema.json``) holds the method, how it was trained, how it was evaluated, every
per-episode record and its artefacts (model directories with the SHA-256 of each file, paths relative
to the entry file). ``verify`` re-runs every episode from the artefacts and requires each per-episode
number to match.
"""

from __future__ import annotations

import hashlib
import json
import os
import platform
from functools import cache
from pathlib import Path
from typing import Any

from baselines.evaluation.provenance import git_commit, package_versions
from baselines.leaderboard.jobs import RECORD_FIELDS, Job, job_key, job_of, run_jobs
from baselines.leaderboard.references import load_references, policy_kwargs, ranking
from baselines.leaderboard.suite import DEFAULT_SUITE, Suite, load_suite

__all__ = ["MIN_RUNS", "SCHEMA_PATH", "EntryError", "evaluate_entry", "load_entry", "run_models", "validate_entry",
           "verify_entry"]

SCHEMA_PATH = Path(__file__).resolve().parent / "entry.schema.json"
MIN_RUNS = 5  # a learned method is at least this many independent training runs, unless provisional
VERIFY_TOL = 1e-9
CHECKPOINT_RULE = ("best_model.zip: the best of train.py's evaluations (every --eval-freq steps) on the first 20 "
                   "dev seeds")


class EntryError(ValueError):
    """A malformed, inconsistent or unverifiable entry; the message names the field or file."""


@cache
def _validator():
    import jsonschema

    schema = json.loads(SCHEMA_PATH.read_text())
    return jsonschema.Draft202012Validator(schema)


def _field(path) -> str:
    out = ""
    for p in path:
        out += f"[{p}]" if isinstance(p, int) else (f".{p}" if out else str(p))
    return out or "(entry)"


def hash_dir(path: Path) -> dict[str, str]:
    """SHA-256 of every file under ``path`` (relative POSIX names), sorted."""
    files = sorted(p for p in path.rglob("*") if p.is_file())
    return {p.relative_to(path).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest() for p in files}


def run_models(models: list[str], tasks: list[str]) -> list[dict[str, Any]]:
    """Artefacts of training runs: run k, per task ``models[k]/<task>`` when it exists, else ``models[k]``."""
    out = []
    for k, m in enumerate(models):
        root = Path(m)
        if not root.is_dir():
            raise EntryError(f"--model {m!r} is not a directory")
        per_task = {t: root / t for t in tasks if (root / t).is_dir()}
        if per_task and len(per_task) != len(tasks):
            missing = sorted(set(tasks) - set(per_task))
            raise EntryError(f"--model {m!r} has task subdirectories but none for {missing}")
        targets = per_task.items() if per_task else [(None, root)]
        out.extend({"run": k, "task": t, "path": p} for t, p in targets)
    return out


def _model_for(artefacts: list[dict[str, Any]], base: Path, run: int, task: str) -> str | None:
    for a in artefacts:
        if a["run"] == run and a["task"] in (None, task):
            return str((base / a["path"]).resolve())
    return None


def entry_jobs(entry: dict[str, Any], base: Path, tasks: list[str] | None = None) -> list[Job]:
    """The jobs that reproduce ``entry``'s episodes (optionally only ``tasks``), models from its artefacts."""
    method, ev = entry["method"], entry["evaluation"]
    jobs = []
    for rec in sorted(entry["episodes"], key=job_key):
        if tasks and rec["task"] not in tasks:
            continue
        kwargs = {**method["policy_kwargs"], **method.get("task_kwargs", {}).get(rec["task"], {})}
        model = _model_for(entry["artefacts"], base, rec["run"], rec["task"])
        if model is not None:
            kwargs["model"] = model
        jobs.append(job_of(rec["task"], method["policy"], kwargs, rec["run"], rec["seed"], ev["suite"]))
    return jobs


def _training_block(artefacts: list[dict[str, Any]]) -> dict[str, Any] | None:
    """The training block read from ``train.py`` run directories (args, hyperparameters, evaluations)."""
    runs = [a for a in artefacts if (a["path"] / "args.json").is_file() and (a["path"] / "evaluations.json").is_file()]
    if not runs or len(runs) != len(artefacts):
        return None
    steps, walls, seeds, hyper, modes = {}, [], set(), {}, set()
    for a in runs:
        args = json.loads((a["path"] / "args.json").read_text())
        ev = json.loads((a["path"] / "evaluations.json").read_text())
        key = f"{a['task'] or args['scenario']}"
        steps[key] = int(ev["total_timesteps"])
        walls.append({"run": a["run"], "task": key, "seconds": round(float(ev["train_seconds"]), 1)})
        seeds.add(int(args["seed"]))
        modes.add(args["mode"])
        hp_file = a["path"] / "hyperparams.json"
        if hp_file.is_file():
            hyper[key] = json.loads(hp_file.read_text())
    versions = {k: v for k, v in package_versions().items() if k in ("torch", "stable-baselines3", "python")}
    hardware = f"{os.cpu_count()}-core {platform.machine()} CPU, 1 torch thread (the machine that made the entry)"
    return {"algorithm": f"PPO ({', '.join(sorted(modes))} mode)", "framework": "stable-baselines3 (train.py)",
            "framework_versions": versions, "agent_steps_per_run": steps, "wall_time_s_per_run": walls,
            "hardware": hardware, "hyperparameters": hyper, "training_seeds": sorted(seeds)}


def evaluate_entry(policy: str, models: list[str], out: str | Path, tasks: list[str] | None = None,
                   name: str | None = None, description: str = "", url: str = "", provisional: bool = False,
                   policy_kwargs: dict[str, Any] | None = None, workers: int | None = None, backend: str = "process",
                   address: str | None = None, suite_name: str = DEFAULT_SUITE,
                   training: dict[str, Any] | None = None) -> dict[str, Any]:
    """Evaluate ``policy`` (one run per model directory, or one run without models) and write the entry.

    Args:
        policy: registered name or ``package.module:Class``.
        models: training runs' directories (``--model``), one per run; empty for policies without one.
        out: the entry file to write.
        tasks: a subset of the suite's tasks (a partial entry, not ranked); default all.
        name, description, url: the method's metadata (name defaults to ``policy``).
        provisional: allow a learned entry with fewer than ``MIN_RUNS`` runs (shown as provisional).
        policy_kwargs: constructor arguments besides ``model``.
        workers, backend, address: see ``jobs.run_jobs``.
        suite_name: the suite.
        training: the training block; default read from ``train.py`` run directories.

    Returns:
        The entry as written.
    """
    from baselines.evaluation.registry import policy_class

    suite = load_suite(suite_name)
    cls = policy_class(policy)
    tasks = tasks or list(suite.tasks)
    for t in tasks:
        suite.task(t)
    runs = max(1, len(models))
    if cls.track == "learned" and runs < MIN_RUNS and not provisional:
        raise EntryError(f"a learned entry needs at least {MIN_RUNS} training runs (--model, one per run), got "
                         f"{len(models)}; pass --provisional to enter it as provisional")
    out = Path(out)
    base = out.resolve().parent
    runs_found = run_models(models, tasks)
    artefacts = [{"run": a["run"], "task": a["task"], "path": _relative(a["path"].resolve(), base),
                  "sha256": hash_dir(a["path"])} for a in runs_found]
    kwargs = dict(policy_kwargs or {})
    jobs = []
    for run in range(runs):
        for task in tasks:
            model = _model_for(artefacts, base, run, task)
            kw = {**kwargs, "model": model} if model is not None else kwargs
            jobs.extend(job_of(task, policy, kw, run, s, suite.name) for s in suite.task(task).test.seeds)
    records = run_jobs(jobs, workers=workers, backend=backend, address=address, desc=f"{policy} episodes")
    episodes = [{k: r[k] for k in ("task", "run", "seed", *RECORD_FIELDS)} for r in records]
    entry = {
        "schema_version": 1,
        "method": {"name": name or policy, "track": cls.track, "description": description, "url": url,
                   "code_commit": git_commit(), "uses_privileged_info": cls.uses_privileged_info,
                   "policy": policy, "policy_kwargs": kwargs},
        "training": training if training is not None else _training_block(runs_found),
        "evaluation": _evaluation_block(suite, tasks, runs, provisional, bool(models)),
        "episodes": episodes,
        "artefacts": artefacts,
    }
    validate_entry(entry, base)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(entry, indent=1, sort_keys=True) + "\n")
    return entry


def _evaluation_block(suite: Suite, tasks: list[str], runs: int, provisional: bool, has_models: bool) -> dict:
    return {"suite": suite.name, "suite_sha256": suite.sha256, "env_version": suite.env_version, "seed_set": "test",
            "tasks": list(tasks), "runs": runs, "deterministic": True,
            "checkpoint_rule": CHECKPOINT_RULE if has_models else "none (no trained model)",
            "partial": not set(ranking(suite, load_references(suite))[1]) <= set(tasks), "provisional": provisional,
            "pe_env_version": package_versions().get("pe_env", "unknown"), "package_versions": package_versions()}


def _relative(path: Path, base: Path) -> str:
    return Path(os.path.relpath(path, base)).as_posix()


def reference_entry(suite: Suite, policy: str, records: dict[str, list[dict[str, Any]]],
                    versions: dict[str, str]) -> dict[str, Any]:
    """The entry of a suite reference policy, made from the shipped references' records."""
    from baselines.evaluation.registry import policy_class

    registered = suite.reference_policy(policy)
    cls = policy_class(registered)
    task_kwargs = {t: kw for t in suite.tasks if (kw := policy_kwargs(suite, t, policy))}
    doc = (cls.__doc__ or "").strip().splitlines()[0]
    episodes = [{k: r[k] for k in ("task", "run", "seed", *RECORD_FIELDS)} for t in suite.tasks for r in records[t]]
    ev = _evaluation_block(suite, list(suite.tasks), 1, False, False)
    ev["package_versions"] = versions
    ev["pe_env_version"] = versions.get("pe_env", "unknown")
    return {
        "schema_version": 1,
        "method": {"name": policy, "track": cls.track, "description": doc, "url": "", "code_commit": git_commit(),
                   "uses_privileged_info": cls.uses_privileged_info, "policy": registered, "policy_kwargs": {},
                   "task_kwargs": task_kwargs, "reference": True},
        "training": None, "evaluation": ev, "episodes": episodes, "artefacts": [],
    }


def load_entry(path: str | Path) -> dict[str, Any]:
    """Read and validate the entry file ``path``; EntryError naming the file and field otherwise."""
    path = Path(path)
    if not path.is_file():
        raise EntryError(f"entry {str(path)!r} is not a file")
    try:
        entry = json.loads(path.read_text())
    except json.JSONDecodeError as err:
        raise EntryError(f"entry {path}: not JSON ({err})") from err
    try:
        validate_entry(entry, path.resolve().parent)
    except EntryError as err:
        raise EntryError(f"entry {path}: {err}") from err
    return entry


def validate_entry(entry: Any, base: Path) -> None:
    """Check ``entry`` against the schema, the suite version, its episodes' coverage and its artefacts' hashes.

    Raises:
        EntryError: naming the first offending field, both suite versions, or the artefact file.
    """
    errors = sorted(_validator().iter_errors(entry), key=lambda e: list(e.absolute_path))
    if errors:
        err = errors[0]
        raise EntryError(f"field {_field(err.absolute_path)}: {err.message}")
    ev, method = entry["evaluation"], entry["method"]
    try:
        suite = load_suite(ev["suite"])
    except ValueError as err:
        raise EntryError(f"field evaluation.suite: entry made on suite {ev['suite']!r}, this leaderboard runs "
                         f"{DEFAULT_SUITE} ({err})") from err
    if ev["suite_sha256"] != suite.sha256 or ev["env_version"] != suite.env_version:
        raise EntryError(f"field evaluation.suite_sha256: entry made on {ev['suite']} sha256 {ev['suite_sha256'][:12]} "
                         f"(env v{ev['env_version']}); this suite is {suite.name} sha256 {suite.sha256[:12]} "
                         f"(env v{suite.env_version})")
    if method["track"] == "learned" and ev["runs"] < MIN_RUNS and not ev["provisional"]:
        raise EntryError(f"field evaluation.runs: a learned entry needs at least {MIN_RUNS} runs, got {ev['runs']}; "
                         "mark it provisional")
    want = {(t, r, s) for t in ev["tasks"] for r in range(ev["runs"]) for s in suite.task(t).test.seeds}
    have = [job_key(e) for e in entry["episodes"]]
    if len(have) != len(set(have)) or set(have) != want:
        extra, missing = sorted(set(have) - want), sorted(want - set(have))
        raise EntryError(f"field episodes: must hold each (task, run, test seed) of evaluation.tasks once; "
                         f"missing {missing[:3]}, unexpected {extra[:3]}, duplicates {len(have) - len(set(have))}")
    for i, art in enumerate(entry["artefacts"]):
        root = base / art["path"]
        if not root.is_dir():
            raise EntryError(f"field artefacts[{i}].path: {art['path']!r} is not a directory next to the entry")
        actual = hash_dir(root)
        for name, digest in art["sha256"].items():
            if actual.get(name) != digest:
                raise EntryError(f"field artefacts[{i}].sha256: {art['path']}/{name} has sha256 "
                                 f"{actual.get(name, 'missing')[:12]}, the entry says {digest[:12]}")


def verify_entry(path: str | Path, tasks: list[str] | None = None, workers: int | None = None,
                 backend: str = "process", address: str | None = None) -> str | None:
    """Re-run every episode of the entry at ``path`` (optionally only ``tasks``) from its artefacts.

    Returns:
        None when every per-episode number matches to ``VERIFY_TOL`` (relative to max(1, |value|)),
        else a one-line description of the first mismatch.
    """
    path = Path(path)
    entry = load_entry(path)
    jobs = entry_jobs(entry, path.resolve().parent, tasks)
    records = {job_key(r): r for r in run_jobs(jobs, workers=workers, backend=backend, address=address,
                                                desc="verifying")}
    for rec in sorted(entry["episodes"], key=job_key):
        if job_key(rec) not in records:
            continue
        new = records[job_key(rec)]
        for k in RECORD_FIELDS:
            if abs(new[k] - rec[k]) > VERIFY_TOL * max(1.0, abs(rec[k])):
                return (f"task {rec['task']} run {rec['run']} seed {rec['seed']}: {k} = {new[k]!r} re-run, "
                        f"{rec[k]!r} in the entry")
    return None
