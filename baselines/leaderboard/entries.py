"""Leaderboard entries: evaluate a policy on the suite's test seeds, write, validate and verify entry files.

An entry (``entry.schema.json``) holds the method, how it was trained, how it was evaluated, every
per-episode record and its artefacts (model directories with the SHA-256 of each file, paths relative
to the entry file), and for an outside policy the SHA-256 of its code. An entry is trusted only for what
is re-derived: loading one recomputes every field that decides rank or status (track, privileged
information, reference status, run count, provisional, partial, suite, seeds, artefact and code hashes)
and refuses it, naming the field, where the file disagrees. ``verify`` then checks each record's internal
consistency, re-runs a sample of the episodes from the artefacts, then the rest, and requires each
per-episode number to match.
"""

from __future__ import annotations

import hashlib
import importlib
import inspect
import json
import math
import os
import platform
import sys
from collections.abc import Iterator
from functools import cache
from importlib import metadata
from pathlib import Path
from typing import Any

from baselines.evaluation.provenance import git_commit, package_versions
from baselines.files import write_atomic
from baselines.leaderboard.jobs import (
    RECORD_FIELDS,
    Job,
    append_record,
    check_jobs,
    job_key,
    job_of,
    read_records,
    run_jobs,
)
from baselines.leaderboard.references import load_references, policy_kwargs, ranking
from baselines.leaderboard.suite import DEFAULT_SUITE, SUITE_HASHES, Suite, canonical_hash, load_suite

__all__ = ["INFORMATION", "MIN_RUNS", "SCHEMA_PATH", "EntryError", "default_name", "evaluate_entry", "information",
           "load_entry", "policy_code", "run_models", "validate_entry", "verify_entry"]

SCHEMA_PATH = Path(__file__).resolve().parent / "entry.schema.json"
MIN_RUNS = 5  # a learned method is at least this many independent training runs, unless provisional
VERIFY_TOL = 1e-9  # a record against its own sums (J_hard = its parts, the return = -J): exact arithmetic
# A re-run episode against its record. float32 networks (SB3, BenchMARL) round differently on another CPU's SIMD
# kernels: the shipped PPO entry, made on an earlier session's machine, re-runs on an AMD EPYC to 1.6e-8 relative in
# its worst number (float64 heuristics: exactly). 1e-6 leaves that a 60x margin and catches any edit the board shows.
RERUN_TOL = 1e-6
VERIFY_SAMPLE = 8  # episodes --verify re-runs before the rest, spread over the entry's tasks and runs
PROJECT_PACKAGES = ("baselines", "pe_env")  # code identified by the entry's code_commit, not hashed
MAX_ENTRY_BYTES = 64 * 2**20
CHECKPOINT_RULE = ("best_model.zip: the best of train.py's evaluations (every --eval-freq steps) on the first 20 "
                   "dev seeds")
# The same rule for the other train.py backends, naming the file each keeps; None: model folders train.py did not
# write (no args.json), whose checkpoint the entrant chose.
CHECKPOINT_RULES = {"sb3": CHECKPOINT_RULE, "rllib": CHECKPOINT_RULE.replace("best_model.zip", "best_module/"),
                    "benchmarl": CHECKPOINT_RULE.replace("best_model.zip", "checkpoints/best.pt"),
                    None: "the entrant's: the models were not written by train.py (no args.json in their folders)"}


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


def policy_code(policy: str) -> dict[str, Any] | None:
    """The identity of an outside policy's code: its top-level module and the SHA-256 of its ``.py`` files.

    ``package.module:Class`` hashes every ``.py`` file of the top-level package (names relative to the
    package's parent), ``module:Class`` its one file. None for the project's own policies (registered
    names, ``baselines``/``pe_env`` modules), which the entry's ``code_commit`` identifies.

    Raises:
        ValueError: the policy does not import (``registry.policy_class``'s message).
    """
    source = policy_source(policy)
    return None if source is None else source[0]


def policy_source(policy: str) -> tuple[dict[str, Any], Path] | None:
    """``policy_code``'s identity and the folder its file names are relative to (the one to import from)."""
    from baselines.evaluation.registry import POLICIES, policy_class

    cls = policy_class(policy)
    top = cls.__module__.split(".")[0]
    if policy in POLICIES or top in PROJECT_PACKAGES:
        return None
    mod = sys.modules.get(top) or importlib.import_module(top)
    if getattr(mod, "__path__", None):  # a package: all of it can run
        root = Path(list(mod.__path__)[0])
        files = sorted(p for p in root.rglob("*.py") if p.is_file())
        base = root.parent
    else:
        files = [Path(inspect.getfile(mod))]
        base = files[0].parent
    code = {"module": top, "sha256": {p.relative_to(base).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
                                      for p in files}}
    return code, base


def code_path(entry: dict[str, Any], base: Path) -> str:
    """The folder that holds the entry's kept policy code (``method.code.path``, relative to ``base``), or ""."""
    rel = entry["method"].get("code", {}).get("path")
    return str((base / rel).resolve()) if rel else ""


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
        jobs.append(job_of(rec["task"], method["policy"], kwargs, rec["run"], rec["seed"], ev["suite"],
                           code_path(entry, base)))
    return jobs


# train.py --backend -> (the framework's name in an entry, the packages whose versions it records).
FRAMEWORKS = {"sb3": ("stable-baselines3 (train.py)", ("stable-baselines3", "torch")),
              "rllib": ("ray[rllib] (train.py --backend rllib)", ("ray", "torch")),
              "benchmarl": ("BenchMARL (train.py --backend benchmarl)",
                            ("benchmarl", "torchrl", "tensordict", "torch"))}


def _algorithm(args: dict[str, Any]) -> str:
    backend = args.get("backend", "sb3")
    if backend == "benchmarl":
        return f"{args['algorithm'].upper()} (BenchMARL, one group of agents)"
    return f"PPO ({args['mode']} mode)" if backend == "sb3" else "PPO (one module shared by every agent)"


# The information column, apart from the track (how a policy acts): what the policy reads when it plays.
INFORMATION = {
    "observations": "observations: the agents' observations, with memory, and the public configuration (the "
                    "targets' laws follow from two consecutive observations)",
    "privileged": "privileged: the episode's PrivilegedInfo at reset (the targets' laws before any observation "
                  "shows them, the drawn start positions)",
}


def information(method: dict[str, Any]) -> str:
    """An entry's information, as the board shows it: "privileged" or "observations" (``INFORMATION``)."""
    return "privileged" if method["uses_privileged_info"] else "observations"


def teacher_label(training: dict[str, Any] | None) -> str | None:
    """What an entry was trained with, as the board shows it: its teacher's name (``training.teacher``), with the
    tasks it taught when it taught some only ("oracle-fast (small)"); "none" without one; None if untrained."""
    if training is None:
        return None
    teacher, taught = training.get("teacher"), sorted(training.get("demonstrations") or {})
    if not teacher:
        return "none"
    trained = training.get("agent_steps_per_run") or {}
    return teacher if not taught or set(taught) >= set(trained) else f"{teacher} ({', '.join(taught)})"


def _training_block(artefacts: list[dict[str, Any]]) -> dict[str, Any] | None:
    """The training block read from ``train.py`` run directories (args, hyperparameters, evaluations)."""
    runs = [a for a in artefacts if (a["path"] / "args.json").is_file() and (a["path"] / "evaluations.json").is_file()]
    if not runs or len(runs) != len(artefacts):
        return None
    steps, walls, seeds, hyper, algorithms, backends, demos = {}, [], set(), {}, set(), set(), {}
    taught: dict[str, set[bool]] = {}  # per task: whether its runs were trained from a teacher
    teachers: set[str] = set()  # every run's teacher (demos keeps one record per task)
    for a in runs:
        args = json.loads((a["path"] / "args.json").read_text())
        ev = json.loads((a["path"] / "evaluations.json").read_text())
        key = f"{a['task'] or args['scenario']}"
        steps[key] = int(ev["total_timesteps"])
        walls.append({"run": a["run"], "task": key, "seconds": round(float(ev["train_seconds"]), 1)})
        seeds.add(int(args["seed"]))
        algorithms.add(_algorithm(args))
        backends.add(args.get("backend", "sb3"))
        taught.setdefault(key, set()).add(bool(ev.get("imitation")))
        if ev.get("imitation"):
            # A teacher's privileged information reached training (its actions): the board says which, and from what.
            im = ev["imitation"]
            teachers.add(im["teacher"])
            demos[key] = {"teacher": im["teacher"], "method": im["method"], "episodes": int(im["demo_episodes"]),
                          "teacher_s": round(float(im["demo_teacher_s"]), 1), "dataset": Path(im["demos"]).name}
        hp_file = a["path"] / "hyperparams.json"
        if hp_file.is_file():
            hyper[key] = json.loads(hp_file.read_text())
    if len(backends) != 1:
        raise EntryError(f"--model runs come from several train.py backends {sorted(backends)}; accepted: one")
    if mixed := sorted(t for t, v in taught.items() if len(v) > 1):
        raise EntryError(f"--model runs on {mixed[0]} were trained with a teacher and without one; accepted: every run "
                         "of a task trained the same way")
    if len(teachers) > 1:
        # One teacher or none; it may teach some tasks only (the demonstrations block names which, and the
        # board's teacher column says so), e.g. where its demonstrations won on the dev seeds.
        raise EntryError(f"--model runs were trained with teachers {sorted(teachers)} on the tasks {sorted(demos)} of "
                         f"{sorted(steps)}; accepted: one teacher, or none")
    framework, packages = FRAMEWORKS[backends.pop()]
    versions = {"python": platform.python_version()}
    for name in packages:
        try:
            versions[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            continue
    hardware = f"{os.cpu_count()}-core {platform.machine()} CPU, 1 torch thread (the machine that made the entry)"
    return {"algorithm": ", ".join(sorted(algorithms)), "framework": framework,
            "framework_versions": versions, "agent_steps_per_run": steps, "wall_time_s_per_run": walls,
            "hardware": hardware, "hyperparameters": hyper, "training_seeds": sorted(seeds),
            "teacher": teachers.pop() if teachers else None, "demonstrations": demos}


def default_name(policy: str, cls: type) -> str:
    """An entry's method name without ``--name``: the class's ``name`` for ``package.module:Class`` when the class
    sets one (not the base's "policy"), else ``policy`` itself (a registered name is kept as given)."""
    from baselines.evaluation.registry import POLICIES
    from baselines.policies.base import Policy

    return cls.name if policy not in POLICIES and cls.name != Policy.name else policy


def evaluate_entry(policy: str, models: list[str], out: str | Path, tasks: list[str] | None = None,
                   name: str | None = None, description: str = "", url: str = "", provisional: bool = False,
                   policy_kwargs: dict[str, Any] | None = None, workers: int | None = None, backend: str = "process",
                   address: str | None = None, suite_name: str = DEFAULT_SUITE,
                   training: dict[str, Any] | None = None, cache: str | Path | None = None) -> dict[str, Any]:
    """Evaluate ``policy`` (one run per model directory, or one run without models) and write the entry.

    Args:
        policy: registered name or ``package.module:Class``.
        models: training runs' directories (``--model``), one per run; empty for policies without one.
        out: the entry file to write (atomically).
        tasks: a subset of the suite's tasks (a partial entry, not ranked); default all.
        name, description, url: the method's metadata (name defaults to ``default_name``'s).
        provisional: allow a learned entry with fewer than ``MIN_RUNS`` runs (shown as provisional).
        policy_kwargs: constructor arguments besides ``model``.
        workers, backend, address: see ``jobs.run_jobs``.
        suite_name: the suite.
        training: the training block; default read from ``train.py`` run directories.
        cache: folder of the per-job cache: each record is appended to ``<cache>/<key>.jsonl`` as it
            arrives (key: a hash of the jobs, the artefacts' and the code's hashes, the commit and the
            package versions), so a killed evaluation re-run resumes and writes a byte-identical entry;
            the file is removed once the entry is written. None: no cache.

    Returns:
        The entry as written.
    """
    from baselines.evaluation.registry import policy_class

    suite = load_suite(suite_name)
    try:
        load_references(suite)  # needed for the entry's partial flag: checked before hours of episodes
    except ValueError as err:
        raise EntryError(str(err)) from None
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
    backends = {_backend(a["path"]) for a in runs_found}
    rule = CHECKPOINT_RULES.get(backends.pop(), CHECKPOINT_RULE) if len(backends) == 1 else CHECKPOINT_RULE
    artefacts = [{"run": a["run"], "task": a["task"], "path": _relative(a["path"].resolve(), base),
                  "sha256": hash_dir(a["path"])} for a in runs_found]
    kwargs = dict(policy_kwargs or {})
    jobs = []
    for run in range(runs):
        for task in tasks:
            model = _model_for(artefacts, base, run, task)
            kw = {**kwargs, "model": model} if model is not None else kwargs
            jobs.extend(job_of(task, policy, kw, run, s, suite.name) for s in suite.task(task).test.seeds)
    method = {"name": name or default_name(policy, cls), "track": cls.track, "description": description, "url": url,
              "code_commit": git_commit(), "uses_privileged_info": cls.uses_privileged_info,
              "policy": policy, "policy_kwargs": kwargs}
    code = policy_code(policy)
    if code is not None:
        method["code"] = code
    shown = ("name", "description", "url")  # the method's fields that no record depends on
    context = {"artefacts": artefacts, "method": {k: v for k, v in method.items() if k not in shown}}
    path = None if cache is None else _cache_path(cache, jobs, context)
    check_jobs(jobs)  # a model that does not fit a task's game: one line before any episode, not after hours
    [records] = _run_cached([jobs], path, workers=workers, backend=backend, address=address, desc=f"{policy} episodes")
    episodes = [{k: r[k] for k in ("task", "run", "seed", *RECORD_FIELDS)} for r in records]
    entry = {
        "schema_version": 1,
        "method": method,
        "training": training if training is not None else _training_block(runs_found),
        "evaluation": _evaluation_block(suite, tasks, runs, _is_provisional(cls.track, runs), bool(models), rule),
        "episodes": episodes,
        "artefacts": artefacts,
    }
    validate_entry(entry, base)
    write_atomic(out, json.dumps(entry, indent=1, sort_keys=True) + "\n")
    if path is not None:
        path.unlink(missing_ok=True)
    return entry


def _is_provisional(track: str, runs: int) -> bool:
    """An entry is provisional exactly when it is learned with fewer than ``MIN_RUNS`` runs."""
    return track == "learned" and runs < MIN_RUNS


def _project_code() -> str:
    """SHA-256 over every ``.py`` file of the project's packages: the code a ``-dirty`` commit does not pin."""
    files: dict[str, str] = {}
    for name in PROJECT_PACKAGES:
        root = Path(importlib.import_module(name).__file__).resolve().parent
        files.update({p.relative_to(root.parent).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
                      for p in sorted(root.rglob("*.py"))})
    return canonical_hash(files)


def _cache_path(cache: str | Path, jobs: list[Job], context: dict[str, Any]) -> Path:
    """The cache file in the folder ``cache`` of ``jobs`` under ``context`` (JSON: whatever else decides a record).

    Its name hashes both with the code (the commit, the project's ``.py`` files) and the package versions, so that
    a record is never read back under other jobs, inputs, code or versions.
    """
    key = canonical_hash({"jobs": [[j.task, j.policy, j.kwargs, j.run, j.seed, j.suite, j.path] for j in jobs],
                          "context": context, "commit": git_commit(), "code": _project_code(),
                          "versions": package_versions()})
    return Path(cache) / f"{key[:24]}.jsonl"


def _run_cached(stages: list[list[Job]], path: Path | None, **run: Any) -> Iterator[list[dict[str, Any]]]:
    """Each stage's records, sorted, as ``run_jobs`` gives them; a stage is played only when its records are asked for.

    With a cache file ``path`` (None: none), the jobs whose records it holds are not played again, and each new
    record is appended to it as it arrives; one line on stderr says how many were cached.
    """
    wanted = {job_key(j.__dict__) for part in stages for j in part}
    done = {job_key(r): r for r in read_records(path) if job_key(r) in wanted} if path is not None else {}
    if done:
        print(f"resuming from {path}: {len(done)} of {len(wanted)} episodes cached", file=sys.stderr)
    keep = None if path is None else lambda rec: append_record(path, rec)
    for part in stages:
        keys = [job_key(j.__dict__) for j in part]
        todo = [j for j, k in zip(part, keys) if k not in done]
        new = run_jobs(todo, on_record=keep, **run) if todo else []
        yield sorted([*(done[k] for k in keys if k in done), *new], key=lambda r: (r["policy"], *job_key(r)))


def _backend(path: Path) -> str | None:
    """The train.py backend of a run directory (args.json), None for a directory train.py did not write."""
    args = path / "args.json"
    return json.loads(args.read_text()).get("backend", "sb3") if args.is_file() else None


def _evaluation_block(suite: Suite, tasks: list[str], runs: int, provisional: bool, has_models: bool,
                      rule: str = CHECKPOINT_RULE) -> dict:
    return {"suite": suite.name, "suite_sha256": suite.sha256, "env_version": suite.env_version, "seed_set": "test",
            "tasks": list(tasks), "runs": runs, "deterministic": True,
            "checkpoint_rule": rule if has_models else "none (no trained model)",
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


def _strict_json(text: str) -> Any:
    """JSON without NaN, ±Infinity, numbers that overflow to inf, or an object with a key given twice."""
    def no_constant(name: str) -> None:
        raise ValueError(f"{name} is not a number JSON allows")

    def finite(text: str) -> float:
        value = float(text)
        if not math.isfinite(value):
            raise ValueError(f"{text[:20]} overflows a float")
        return value

    def unique(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
        keys = [k for k, _ in pairs]
        twice = sorted({k for k in keys if keys.count(k) > 1})
        if twice:
            raise ValueError(f"key {twice[0]!r} appears twice in one object")
        return dict(pairs)

    return json.loads(text, parse_constant=no_constant, parse_float=finite, object_pairs_hook=unique)


def load_entry(path: str | Path, suite_name: str | None = None) -> dict[str, Any]:
    """Read and validate the entry file ``path``; EntryError naming the file and field otherwise.

    Args:
        path: the entry file.
        suite_name: the suite the entry must be made on (a leaderboard's); None: the one it names.
    """
    path = Path(path)
    if not path.is_file():
        raise EntryError(f"entry {str(path)!r} is not a file")
    if path.stat().st_size > MAX_ENTRY_BYTES:
        raise EntryError(f"entry {path}: {path.stat().st_size} bytes; accepted: at most {MAX_ENTRY_BYTES}")
    try:
        entry = _strict_json(path.read_text())
    except (ValueError, RecursionError) as err:  # JSONDecodeError is a ValueError
        raise EntryError(f"entry {path}: not valid JSON ({' '.join(str(err).split())[:200]})") from None
    try:
        validate_entry(entry, path.resolve().parent)
        if suite_name is not None and entry["evaluation"]["suite"] != suite_name:
            raise EntryError(f"field evaluation.suite: {entry['evaluation']['suite']!r}; this leaderboard runs "
                             f"{suite_name!r}")
    except EntryError as err:
        raise EntryError(f"entry {path}: {err}") from None
    return entry


def _finite_numbers(x: Any, where: str = "") -> None:
    if isinstance(x, float) and not math.isfinite(x):
        raise EntryError(f"field {where or '(entry)'}: {x!r}; accepted: a finite number")
    if isinstance(x, dict):
        for k, v in x.items():
            _finite_numbers(v, f"{where}.{k}" if where else str(k))
    elif isinstance(x, list):
        for i, v in enumerate(x):
            _finite_numbers(v, f"{where}[{i}]")


def validate_entry(entry: Any, base: Path) -> None:
    """Check ``entry`` against the schema and re-derive every field that decides its rank or status.

    Re-derived: the suite (name, content hash, env version); track and privileged information (from the
    policy class); the outside policy's code hashes; runs (from the episodes and artefacts), provisional
    (learned with fewer than ``MIN_RUNS`` runs) and partial (a ranked task left out); the episodes (each
    task × run × test seed once, seeds ascending); the artefacts' hashes; reference status (only an entry
    equal to the one the shipped references give).

    Raises:
        EntryError: one line naming the first offending field, both suite versions, or the file.
    """
    _finite_numbers(entry)
    try:
        errors = sorted(_validator().iter_errors(entry), key=lambda e: [str(p) for p in e.absolute_path])
    except RecursionError:
        raise EntryError("field (entry): nested too deeply") from None
    if errors:
        err = errors[0]
        raise EntryError(f"field {_field(err.absolute_path)}: {' '.join(err.message.split())[:300]}")
    ev, method = entry["evaluation"], entry["method"]
    if ev["suite"] not in SUITE_HASHES:
        raise EntryError(f"field evaluation.suite: entry made on suite {ev['suite'][:80]!r}; accepted: "
                         f"{sorted(SUITE_HASHES)}")
    try:
        suite = load_suite(ev["suite"])
    except ValueError as err:
        raise EntryError(f"field evaluation.suite: {err}") from None
    if ev["suite_sha256"] != suite.sha256 or ev["env_version"] != suite.env_version:
        raise EntryError(f"field evaluation.suite_sha256: entry made on {ev['suite']} sha256 {ev['suite_sha256'][:12]} "
                         f"(env v{ev['env_version']}); this suite is {suite.name} sha256 {suite.sha256[:12]} "
                         f"(env v{suite.env_version})")
    unknown = [t for t in ev["tasks"] if t not in suite.tasks]
    if unknown:
        raise EntryError(f"field evaluation.tasks: {unknown[0][:80]!r} is not a task of {suite.name}; accepted: "
                         f"{sorted(suite.tasks)}")
    cls = _check_method(method, base)
    runs = _check_runs(entry, cls)
    _check_episodes(entry, suite)
    derived = {"provisional": _is_provisional(cls.track, runs),
               "partial": not set(ranking(suite, load_references(suite))[1]) <= set(ev["tasks"])}
    for key, value in derived.items():
        if ev[key] != value:
            why = {"provisional": f"a {cls.track} entry with {runs} run(s) is {'' if value else 'not '}provisional "
                                  f"(learned with fewer than {MIN_RUNS} runs)",
                   "partial": "partial means a ranked task is left out"}[key]
            if key == "provisional" and value:
                why = f"a learned entry needs at least {MIN_RUNS} runs, got {runs}; mark it provisional"
            raise EntryError(f"field evaluation.{key}: {ev[key]}, re-derived {value}: {why}")
    _check_artefacts(entry["artefacts"], base)
    if method.get("reference", False):
        _check_reference(entry, suite)


def _check_method(method: dict[str, Any], base: Path) -> type:
    """The entry's policy class, after checking the track, privileged-info and code fields against it.

    An entry whose ``method.code.path`` names the folder that keeps its code (``--submit`` writes it)
    imports the policy from there; any other outside policy is found on the import path (``PYTHONPATH``).
    """
    from baselines.evaluation.registry import add_code_path, policy_class

    kept = method.get("code", {}).get("path")
    if kept is not None:
        folder = base / kept
        if Path(kept).is_absolute() or not folder.is_dir():
            raise EntryError(f"field method.code.path: {kept[:200]!r} is not a folder next to the entry; accepted: "
                             "the folder --submit keeps the policy's code in (../policies/<name>)")
        add_code_path(folder)
    try:
        cls = policy_class(method["policy"])
        code = policy_code(method["policy"])
    except ValueError as err:
        raise EntryError(f"field method.policy: {' '.join(str(err).split())[:300]} (the track and privileged-info "
                         "fields are re-derived from the class: put its module on PYTHONPATH, or keep its code "
                         "with the entry through --submit)") from None
    for key, value in (("track", cls.track), ("uses_privileged_info", cls.uses_privileged_info)):
        if method[key] != value:
            raise EntryError(f"field method.{key}: {method[key]!r}, but {method['policy']} says {value!r}")
    said = method.get("code")
    if code is None and said is not None:
        raise EntryError(f"field method.code: {method['policy']} is the project's code (identified by "
                         "code_commit); accepted: no code field")
    if code is not None:
        if said is None:
            raise EntryError(f"field method.code: missing; an outside policy's entry holds the SHA-256 of its "
                             f"module's files ({sorted(code['sha256'])})")
        if said.get("module") != code["module"]:
            raise EntryError(f"field method.code.module: {said.get('module')!r}, the policy's module is "
                             f"{code['module']!r}")
        for name in sorted(set(code["sha256"]) | set(said.get("sha256", {}))):
            have, want = code["sha256"].get(name, "missing"), said.get("sha256", {}).get(name, "missing")
            if have != want:
                raise EntryError(f"field method.code.sha256: {name} has sha256 {have[:12]}, the entry says "
                                 f"{want[:12]} (the scored code changed)")
    return cls


def _check_runs(entry: dict[str, Any], cls: type) -> int:
    """evaluation.runs against the runs of the episodes and artefacts; distinct models for distinct runs."""
    runs = entry["evaluation"]["runs"]
    seen = sorted({e["run"] for e in entry["episodes"]})
    if seen != list(range(len(seen))) or len(seen) != runs:
        raise EntryError(f"field evaluation.runs: {runs}, but the episodes hold runs {seen[:6]}"
                         f"{' …' if len(seen) > 6 else ''}; accepted: runs 0 .. runs − 1")
    arts = entry["artefacts"]
    if arts:
        by_run: dict[int, list[str]] = {}
        for a in arts:
            by_run.setdefault(a["run"], []).append(canonical_hash(a["sha256"]))
        if sorted(by_run) != list(range(runs)):
            raise EntryError(f"field artefacts: models for runs {sorted(by_run)[:6]}; the entry has {runs} run(s): "
                             "accepted: each run's models")
        models = [tuple(sorted(h)) for h in by_run.values()]
        if cls.track == "learned" and len(set(models)) != len(models):
            raise EntryError("field artefacts: two runs have identical model files; accepted: one independent "
                             "training run per run")
    return runs


def _check_episodes(entry: dict[str, Any], suite: Suite) -> None:
    """Each (task, run, test seed) of the evaluation once, seeds ascending within a (task, run)."""
    ev = entry["evaluation"]
    want = {(t, r, s) for t in ev["tasks"] for r in range(ev["runs"]) for s in suite.task(t).test.seeds}
    have = [job_key(e) for e in entry["episodes"]]
    if len(have) != len(set(have)) or set(have) != want:
        extra, missing = sorted(set(have) - want), sorted(want - set(have))
        raise EntryError(f"field episodes: must hold each (task, run, test seed) of evaluation.tasks once; "
                         f"missing {missing[:3]}, unexpected {[(t[:40], r, s) for t, r, s in extra[:3]]}, "
                         f"duplicates {len(have) - len(set(have))}")
    last: dict[tuple[str, int], int] = {}
    for i, (t, r, s) in enumerate(have):
        if s <= last.get((t, r), -1):
            raise EntryError(f"field episodes[{i}].seed: {s} after seed {last[t, r]} of task {t} run {r}; accepted: "
                             "seeds in ascending order (as evaluated)")
        last[t, r] = s


def _check_artefacts(artefacts: list[dict[str, Any]], base: Path) -> None:
    for i, art in enumerate(artefacts):
        root = base / art["path"]
        try:
            is_dir = root.is_dir()
        except OSError:
            is_dir = False
        if not is_dir:
            raise EntryError(f"field artefacts[{i}].path: {art['path'][:200]!r} is not a directory next to the entry")
        for name, digest in art["sha256"].items():
            file = root / name
            if Path(name).is_absolute() or ".." in Path(name).parts or not file.is_file():
                actual = "missing"
            else:
                actual = hashlib.sha256(file.read_bytes()).hexdigest()
            if actual != digest:
                raise EntryError(f"field artefacts[{i}].sha256: {art['path']}/{name[:80]} has sha256 "
                                 f"{actual[:12]}, the entry says {digest[:12]}")


def _check_reference(entry: dict[str, Any], suite: Suite) -> None:
    """A reference entry must be the one ``reference_entry`` writes from the shipped references."""
    name, policy = entry["method"]["name"], entry["method"]["policy"]
    if name not in suite.references or suite.reference_policy(name) != policy:
        raise EntryError(f"field method.reference: {name!r} ({policy}) is not a reference of {suite.name} "
                         f"({', '.join(suite.references)}); submitted entries are never references")
    refs = load_references(suite)
    want = reference_entry(suite, name, refs["policies"][name], refs["versions"])
    for block in ("method", "training", "evaluation", "episodes", "artefacts"):
        have, expect = entry[block], want[block]
        if block == "method":
            have, expect = ({k: v for k, v in d.items() if k != "code_commit"} for d in (have, expect))
        if have != expect:
            raise EntryError(f"field method.reference: true, but the entry's {block} block does not match the "
                             f"suite's shipped references for {name}; submitted entries are never references")


def verify_entry(path: str | Path, tasks: list[str] | None = None, workers: int | None = None,
                 backend: str = "process", address: str | None = None,
                 episodes: set[tuple[str, int, int]] | None = None, cache: str | Path | None = None) -> str | None:
    """Re-run every episode of the entry at ``path`` (optionally only ``tasks``) from its artefacts.

    Cheap checks first, so that a tampered entry is refused early: each record's internal consistency
    (J_hard = w_E E + w_m m̄ + w_n n̄ and the return = −J of the task's indicator; no episode played), then a
    sample of ``VERIFY_SAMPLE`` episodes spread over the tasks and runs, then the rest.

    Args:
        episodes: only these (task, run, seed) episodes (a sample, e.g. CI's check that no entry rots);
            ValueError when one of them is not in the entry.
        cache: folder of the re-run cache: each re-run record is appended to ``<cache>/<key>.jsonl`` as it
            arrives (key: a hash of the entry file's bytes, the jobs re-run, the code and the package versions),
            so that a verify cut off and run again resumes and gives the same answer, a cached record compared
            exactly as a fresh one. The file is removed once there is an answer, a match or a mismatch (final
            for that key: a fixed entry has other bytes); only a cut-off verify leaves it. None: no cache.

    Returns:
        None when every re-run number matches its record to ``RERUN_TOL`` and every record its own sums to
        ``VERIFY_TOL`` (both relative to max(1, |value|)),
        else a one-line description of the first mismatch and of the stage that found it.
    """
    path = Path(path)
    entry = load_entry(path)
    jobs = entry_jobs(entry, path.resolve().parent, tasks)
    if episodes is not None:
        missing = set(episodes) - {(j.task, j.run, j.seed) for j in jobs}
        if missing:
            raise ValueError(f"episodes={sorted(missing)[:3]} are not in entry {path}")
        jobs = [j for j in jobs if (j.task, j.run, j.seed) in episodes]
    recorded = {job_key(rec): rec for rec in entry["episodes"]}
    suite = load_suite(entry["evaluation"]["suite"])
    for job in jobs:
        wrong = _inconsistency(recorded[job.task, job.run, job.seed], suite.task(job.task).config)
        if wrong is not None:
            return f"{wrong} (internal consistency: no episode re-run)"
    n = min(len(jobs), VERIFY_SAMPLE)
    picked = [jobs[round(i * (len(jobs) - 1) / max(1, n - 1))] for i in range(n)]  # distinct: the step is >= 1
    chosen = set(picked)
    rest = [j for j in jobs if j not in chosen]
    stages = [(f"the sample of {len(picked)} episodes re-run first", picked), (f"the other {len(rest)} episodes", rest)]
    file = None
    if cache is not None:  # the entry's bytes pin its artefacts' and its outside code's hashes, load_entry checked
        file = _cache_path(cache, jobs, {"entry_sha256": hashlib.sha256(path.read_bytes()).hexdigest()})
    mismatch = _first_mismatch(stages, recorded, file, workers=workers, backend=backend, address=address,
                               desc="verifying")
    if file is not None:
        file.unlink(missing_ok=True)
    return mismatch


def _first_mismatch(stages: list[tuple[str, list[Job]]], recorded: dict[tuple[str, int, int], dict[str, Any]],
                    file: Path | None, **run: Any) -> str | None:
    """The first re-run number that disagrees with its record, stage by stage (each named in the message)."""
    for (stage, _), records in zip(stages, _run_cached([part for _, part in stages], file, **run)):
        for new in records:
            rec = recorded[job_key(new)]
            for k in RECORD_FIELDS:
                if abs(new[k] - rec[k]) > RERUN_TOL * max(1.0, abs(rec[k])):
                    return (f"task {rec['task']} run {rec['run']} seed {rec['seed']}: {k} = {new[k]!r} re-run, "
                            f"{rec[k]!r} in the entry (found in {stage})")
    return None


def _inconsistency(rec: dict[str, Any], cfg: Any) -> str | None:
    """Where the record disagrees with itself: J_hard against its parts, the return against the task's J."""
    where = f"task {rec['task']} run {rec['run']} seed {rec['seed']}"
    parts = cfg.w_energy * rec["energy"] + cfg.w_missed * rec["m_bar"] + cfg.w_detect * rec["n_bar"]
    if abs(parts - rec["J_hard"]) > VERIFY_TOL * max(1.0, abs(rec["J_hard"])):
        return (f"{where}: J_hard = {rec['J_hard']!r} in the entry, but its parts give w_E E + w_m m_bar + w_n n_bar "
                f"= {parts!r}")
    key = "J_hard" if cfg.indicator == "hard" else "J_smooth"
    if abs(rec["return"] + rec[key]) > VERIFY_TOL * max(1.0, abs(rec[key])):
        return f"{where}: return = {rec['return']!r} in the entry, but {key} = {rec[key]!r} (the return is -{key})"
    return None
