"""``evaluate.py``: run a policy on seeds S, S+1, …, S+K−1 and report its metrics."""

from __future__ import annotations

import inspect
import json
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
from tqdm import tqdm

from baselines.cli import UsageError, parse_args, parse_config, parse_json_object, prepare_out, run_cli
from baselines.evaluation.provenance import git_commit
from baselines.evaluation.registry import POLICIES, make_policy, policy_class
from baselines.evaluation.rollout import EpisodeRecord, PolicyError, run_episode, write_metrics
from baselines.leaderboard.jobs import BACKENDS
from baselines.leaderboard.suite import DEFAULT_SUITE, load_suite
from baselines.policies.base import Policy
from pe_env.config import SCENARIOS, PEConfig

__all__ = ["EvalArgs", "evaluate", "format_table", "main"]

_COLUMNS = ("seed", "J_hard", "J_smooth", "energy", "m_bar", "n_bar", "solve_time")


@dataclass
class EvalArgs:
    """Evaluate a pe_env policy and print its metrics table, or enter, verify, submit and build the leaderboard.

    Without arguments: the oracle on the paper scenario, fixed start, seed 0 (on 2 cores: 32 s the first time, most
    of it compiling the oracle's derivatives, once per config; 6 s once they are cached).
    """

    policy: str = field(default="oracle", metadata={
        "help": f"policy: one of {', '.join(sorted(POLICIES))}, or package.module:Class (any Policy subclass)"})
    scenario: str = field(default="paper", metadata={"help": "scenario name", "choices": sorted(SCENARIOS)})
    episodes: int = field(default=1, metadata={"help": "number of episodes K", "min": 1})
    seed: int = field(default=0, metadata={
        "help": "first seed S (default 0, a training seed: train 0–9999, dev 10000–19999, test 20000 upward; "
                "report scores on test seeds)", "min": 0})
    out: str | None = field(default=None, metadata={
        "help": "directory for metrics.json and episode files (rendering the figures and GIF is the slow part); "
                "with --leaderboard the entry file; with --submit and --build-leaderboard the board's folder "
                "(default there: .)"})
    overwrite: bool = field(default=False, metadata={
        "help": "clear a non-empty --out directory first; with --leaderboard, --build-leaderboard and "
                "--build-references, replace the files they write"})
    free_start: bool = field(default=False, metadata={"help": "the policy chooses the start positions"})
    model: list[str] = field(default_factory=list, metadata={
        "help": "run directory of a trained model (ppo, or any policy taking model=); with --leaderboard once per "
                "training run, a run directory holding one subdirectory per task or one model for all tasks"})
    config: str | None = field(default=None, metadata={"help": "JSON object of PEConfig overrides"})
    policy_kwargs: str | None = field(default=None, metadata={
        "help": "JSON object of the policy's constructor arguments besides model (e.g. '{\"every\": 5}' for "
                "oracle-mpc); evaluate and --leaderboard (kept in the entry's method.policy_kwargs)"})
    leaderboard: bool = field(default=False, metadata={
        "help": "evaluate --policy on the suite's test seeds and write the leaderboard entry --out ENTRY.json"})
    tasks: str | None = field(default=None, metadata={
        "help": "comma-separated suite tasks (--leaderboard: leaving out a ranked task makes a partial entry, "
                "not ranked; --verify: only these)"})
    name: str | None = field(default=None, metadata={
        "help": "method name in the entry (default: a package.module:Class policy's name attribute, when it sets "
                "one; else --policy)"})
    description: str = field(default="", metadata={"help": "method description in the entry"})
    url: str = field(default="", metadata={"help": "method URL (code or paper) in the entry"})
    provisional: bool = field(default=False, metadata={
        "help": "allow a learned entry with fewer than 5 training runs (marked provisional)"})
    allow_dirty: bool = field(default=False, metadata={
        "help": "development only: --leaderboard from a checkout with uncommitted changes to tracked files (the "
                "entry's code_commit then ends in -dirty and does not reproduce it; without this flag only a "
                "provisional entry may)"})
    verify: str | None = field(default=None, metadata={
        "help": "re-run the entry from its artefacts; exit 0 when every per-episode number matches to 1e-6 relative "
                "(each record's own sums to 1e-9), else 1",
        "metavar": "ENTRY.json"})
    submit: str | None = field(default=None, metadata={
        "help": "verify the entry (re-run every episode), copy it, its artefacts and an outside policy's code into "
                "--entries and its siblings models/ and policies/, rebuild the board in --out (default .) and print "
                "the entry's scores and rank",
        "metavar": "ENTRY.json"})
    build_leaderboard: bool = field(default=False, metadata={
        "help": "write LEADERBOARD.md and leaderboard.json in --out, and figures/ and site/ beside them (in "
                "leaderboard/ when --out is the checkout's root) from --entries"})
    entries: str = field(default="leaderboard/entries", metadata={"help": "folder of entry files"})
    build_references: bool = field(default=False, metadata={
        "help": "compute the suite's reference episodes (resumable cache --cache), then write the references "
                "file and the reference entries in --entries (the oracle takes about a minute per episode)"})
    cache: str = field(default="runs/references", metadata={"help": "--build-references' resumable cache folder"})
    jobs_cache: str = field(default="runs/leaderboard-jobs", metadata={
        "help": "resumable per-episode cache folder of --leaderboard and --verify: a killed evaluation, run again, "
                "resumes and writes the same entry; a killed verify resumes and gives the same answer"})
    workers: int | None = field(default=None, metadata={
        "help": "worker processes (default: all cores)", "min": 1})
    backend: str = field(default="process", metadata={"help": "where jobs run", "choices": list(BACKENDS)})
    address: str | None = field(default=None, metadata={"help": "Ray cluster address (--backend ray)"})
    suite: str = field(default=DEFAULT_SUITE, metadata={"help": "benchmark suite"})

    GROUPS: ClassVar[dict[str, tuple[str, ...]]] = {
        "modes (at most one; without one: evaluate --policy on seeds S … S+K−1)": (
            "leaderboard", "verify", "submit", "build_leaderboard", "build_references"),
        "output (every mode)": ("out", "overwrite"),
        "evaluate (no mode)": ("policy", "policy_kwargs", "scenario", "episodes", "seed", "free_start", "model",
                               "config"),
        "entries (--leaderboard, --verify, --submit)": ("tasks", "name", "description", "url", "provisional",
                                                        "allow_dirty"),
        "the board (--submit, --build-leaderboard, --build-references)": ("entries", "cache", "suite"),
        "jobs (--leaderboard, --verify, --submit, --build-references)": ("workers", "backend", "address",
                                                                         "jobs_cache"),
    }
    EXAMPLES: ClassVar[str] = """
        examples, one per mode:
          python evaluate.py --policy greedy --scenario random --seed 20000 --episodes 50   # evaluate
          python evaluate.py --leaderboard --policy mypolicies:NearestTarget --out nearest.json
          python evaluate.py --verify leaderboard/entries/greedy.json --tasks small
          python evaluate.py --submit nearest.json
          python evaluate.py --build-leaderboard
          python evaluate.py --build-references --workers 2
        """


def format_table(rows: list[dict[str, float]]) -> str:
    """A fixed-width table of per-episode metrics with a mean ± std footer."""
    cols = [c for c in _COLUMNS if all(c in r for r in rows)]
    lines = ["  ".join(f"{c:>10}" for c in cols)]
    for r in rows:
        lines.append("  ".join(f"{r[c]:>10d}" if c == "seed" else f"{r[c]:>10.3f}" for c in cols))
    if len(rows) > 1:
        lines.append("-" * len(lines[0]))
        stats = {c: np.array([r[c] for r in rows], dtype=float) for c in cols}
        lines.append("  ".join(f"{'mean':>10}" if c == "seed" else f"{stats[c].mean():>10.3f}" for c in cols))
        lines.append("  ".join(f"{'std':>10}" if c == "seed" else f"{stats[c].std(ddof=1):>10.3f}" for c in cols))
    return "\n".join(lines)


def _takes_model(cls: type[Policy]) -> bool:
    return "model" in inspect.signature(cls.__init__).parameters


def _policy_kwargs(args: EvalArgs, cls: type[Policy]) -> dict[str, Any]:
    """``--policy-kwargs`` as a dict that ``cls``'s constructor takes; UsageError naming the flag otherwise."""
    if args.policy_kwargs is None:
        return {}
    kwargs = parse_json_object(args.policy_kwargs, "--policy-kwargs")
    flag = f"--policy-kwargs={args.policy_kwargs!r}"
    if "model" in kwargs:
        raise UsageError(f"{flag} names model; accepted: the other constructor arguments (the model is --model)")
    try:
        inspect.signature(cls).bind_partial(**kwargs)
    except TypeError as err:
        names = [n for n in inspect.signature(cls).parameters if n not in ("self", "model")]
        raise UsageError(f"{flag}: {err}; accepted: a JSON object of {args.policy}'s arguments {names}") from None
    return kwargs


def _policy(args: EvalArgs, cfg: PEConfig) -> Policy:
    """The policy of ``args``, loaded and checked against ``cfg``; UsageError naming the flag otherwise."""
    try:
        cls = policy_class(args.policy)
    except ValueError as err:
        raise UsageError(f"--policy: {err}") from None
    kwargs = _policy_kwargs(args, cls)
    if args.model and not _takes_model(cls):
        raise UsageError(f"--model is invalid for --policy={args.policy!r}; accepted: a policy that loads a model "
                         f"(one whose constructor takes model=, e.g. ppo)")
    if len(args.model) > 1:
        raise UsageError(f"--model was given {len(args.model)} times; accepted: once (several runs need --leaderboard)")
    if args.free_start and cls.initial_positions is Policy.initial_positions:
        raise UsageError(f"--free-start is invalid for --policy={args.policy!r}; accepted: a policy that chooses "
                         "start positions (oracle, oracle-paper)")
    if args.model:
        model = Path(args.model[0])
        if not model.is_dir():
            raise UsageError(f"--model={args.model[0]!r} is not a directory; accepted: a train.py run directory")
    # Without --model, what fails to load or to fit the game is the policy's own (e.g. shipped) model.
    flag = f"--model={args.model[0]!r}" if args.model else f"--policy={args.policy!r}"
    if kwargs:
        flag = f"--policy-kwargs={args.policy_kwargs!r}"
    try:
        policy = make_policy(args.policy, **kwargs, **({"model": args.model[0]} if args.model else {}))
    except Exception as err:  # a model file that does not load: the loaders' messages name the file
        raise UsageError(f"{flag}: cannot load ({type(err).__name__}: {' '.join(str(err).split())})") from None
    try:
        policy.check_config(cfg)
    except ValueError as err:
        raise UsageError(f"{flag}: {' '.join(str(err).split())}") from None
    return policy


def evaluate(args: EvalArgs) -> list[EpisodeRecord]:
    """Run ``args.policy`` for ``args.episodes`` episodes; write files under ``args.out`` if set."""
    cfg = parse_config(args.scenario, args.config)
    policy = _policy(args, cfg)
    out = prepare_out(args.out, args.overwrite) if args.out else None
    records = []
    for seed in tqdm(range(args.seed, args.seed + args.episodes), desc=f"{args.policy} episodes",
                     disable=args.episodes < 2):
        record, frames = run_episode(cfg, policy, seed, free_start=args.free_start, render=out is not None)
        records.append(record)
        if out:
            record.save_npz(out / f"episode_{seed}.npz")
            tqdm.write(f"seed {seed}: J_hard {record.metrics()['J_hard']:.3f}; rendering figures and GIF "
                       "(the slow part of --out)")
            write_episode_figures(record, frames, out)
    if out:
        write_metrics(records, out / "metrics.json", extra={"policy": args.policy, "scenario": args.scenario,
                                                          "free_start": args.free_start,
                                                          "config": cfg.to_dict()})
    return records


def write_episode_figures(record: EpisodeRecord, frames: list[np.ndarray], out: Path) -> None:
    """Figures of one episode (paper's Figs. 3–5 and a GIF); see ``baselines.evaluation.figures``."""
    from baselines.evaluation.figures import write_episode_figures as write

    write(record, frames, out)


def _tasks(args: EvalArgs) -> list[str] | None:
    if not args.tasks:
        return None
    tasks = [t for t in args.tasks.split(",") if t]
    suite = load_suite(args.suite)
    bad = [t for t in tasks if t not in suite.tasks]
    if bad:
        raise UsageError(f"--tasks={args.tasks!r} names unknown tasks {bad}; accepted: {sorted(suite.tasks)}")
    return tasks


def _check_clean(args: EvalArgs, cls: type[Policy]) -> None:
    """Refuse ``--leaderboard`` from a checkout with uncommitted changes: the entry's ``code_commit`` would end in
    ``-dirty`` and not reproduce it. A provisional entry may, and so may ``--allow-dirty`` (development)."""
    from baselines.leaderboard.entries import MIN_RUNS

    commit = git_commit()
    provisional = cls.track == "learned" and args.provisional and max(1, len(args.model)) < MIN_RUNS
    if commit.endswith("-dirty") and not (provisional or args.allow_dirty):
        raise UsageError(f"--leaderboard: the checkout has uncommitted changes (code_commit {commit[:12]}…-dirty "
                         "would not reproduce the entry); accepted: a clean checkout (commit or stash first), a "
                         "--provisional learned entry, or --allow-dirty (development only)")


def _leaderboard(args: EvalArgs) -> None:
    from baselines.leaderboard.build import entry_scores
    from baselines.leaderboard.entries import EntryError, evaluate_entry
    from baselines.leaderboard.submit import format_scores

    if not args.out or not args.out.endswith(".json"):
        raise UsageError(f"--out={args.out!r} is invalid with --leaderboard; accepted: the entry file ENTRY.json")
    if Path(args.out).exists() and not args.overwrite:
        raise UsageError(f"--out={args.out!r} exists; accepted: a new file, or --overwrite to replace it")
    try:
        cls = policy_class(args.policy)
    except ValueError as err:
        raise UsageError(f"--policy: {err}") from None
    kwargs = _policy_kwargs(args, cls)
    tasks = _tasks(args)
    _check_clean(args, cls)
    try:
        entry = evaluate_entry(args.policy, args.model, args.out, tasks=tasks, name=args.name,
                               description=args.description, url=args.url, provisional=args.provisional,
                               policy_kwargs=kwargs,
                               workers=args.workers, backend=args.backend, address=args.address, suite_name=args.suite,
                               cache=args.jobs_cache)
    except EntryError as err:
        raise UsageError(str(err)) from None
    ev = entry["evaluation"]
    flags = [f for f in ("partial", "provisional") if ev[f]]
    print(f"wrote {args.out}: {entry['method']['name']} ({entry['method']['track']}), {ev['runs']} run(s) × "
          f"{len(entry['episodes']) // ev['runs']} test episodes on {', '.join(ev['tasks'])}"
          + (f" [{', '.join(flags)}]" if flags else ""))
    scores, ranked = entry_scores(args.out, args.suite)
    print(format_scores(scores, ranked))
    print(f"next: python evaluate.py --submit {args.out} (verifies it, adds it to the board, prints its rank)")


def _submit(args: EvalArgs) -> None:
    from baselines.leaderboard.build import board_folder
    from baselines.leaderboard.entries import EntryError
    from baselines.leaderboard.site import page_name
    from baselines.leaderboard.submit import format_scores, rank_of, submit

    out = Path(args.out or ".")
    if out.exists() and not out.is_dir():
        raise UsageError(f"--out={args.out!r} is a file; accepted: the board's folder (default .)")
    readme = out / "README.md" if (out / "README.md").is_file() else None
    try:
        payload = submit(args.submit, args.entries, out, readme=readme, suite_name=args.suite, workers=args.workers,
                         backend=args.backend, address=args.address)
    except EntryError as err:
        raise UsageError(f"--submit={args.submit!r}: {err}") from None
    name = json.loads(Path(args.submit).read_text())["method"]["name"]
    row = next(m for m in payload["methods"] if m["name"] == name)
    print(f"submitted {name}: every episode re-ran equal to 1e-6 relative; wrote {Path(args.entries) / row['file']}"
          + (f", its models under {Path(args.entries).parent / 'models'}" if row["artefacts"] else "")
          + (f", its code under {Path(args.entries).parent / 'policies'}" if row["method"].get("code") else "")
          + f"; rebuilt {out / 'LEADERBOARD.md'} and {board_folder(out) / 'site'}")
    print(format_scores(row, payload["ranked_tasks"], rank_of(payload, name)))
    print(f"  your row: {board_folder(out) / 'site' / page_name('entry', name)}")


def _verify(args: EvalArgs) -> None:
    from baselines.leaderboard.entries import RERUN_TOL, EntryError, verify_entry

    try:
        mismatch = verify_entry(args.verify, tasks=_tasks(args), workers=args.workers, backend=args.backend,
                                address=args.address, cache=args.jobs_cache)
    except EntryError as err:
        raise UsageError(str(err)) from None
    if mismatch:
        print(f"{args.verify}: MISMATCH at {mismatch}", file=sys.stderr)
        raise SystemExit(1)
    print(f"{args.verify}: every per-episode record matches (relative tolerance {RERUN_TOL:g})")


def _build(args: EvalArgs) -> None:
    from baselines.leaderboard.build import board_folder, build
    from baselines.leaderboard.entries import EntryError

    out = Path(args.out or ".")
    if out.exists() and not out.is_dir():
        raise UsageError(f"--out={args.out!r} is a file; accepted: a directory")
    readme = out / "README.md" if (out / "README.md").is_file() else None
    try:
        payload = build(args.entries, out, readme=readme, suite_name=args.suite, overwrite=args.overwrite)
    except FileExistsError as err:
        raise UsageError(f"--out={str(out)!r}: {err}".replace("overwrite=True (--overwrite)", "--overwrite")) \
            from None
    except EntryError as err:
        raise UsageError(str(err)) from None
    print(f"wrote {out / 'LEADERBOARD.md'}, {out / 'leaderboard.json'}, {board_folder(out) / 'figures'} and "
          f"{board_folder(out) / 'site'} "
          f"({len(payload['methods'])} entries; ranked tasks {', '.join(payload['ranked_tasks'])})")


def _references(args: EvalArgs) -> None:
    from baselines.leaderboard.build import reference_entry_paths, write_reference_entries
    from baselines.leaderboard.references import REFERENCES_DIR, generate

    targets = [REFERENCES_DIR / f"{args.suite}.json", *reference_entry_paths(args.entries, args.suite)]
    existing = [p for p in targets if p.exists()]
    if existing and not args.overwrite:
        raise UsageError(f"--build-references would replace {existing[0]} ({len(existing)} of {len(targets)} files "
                         "exist); accepted: --overwrite to replace them, or another --entries folder")
    path = generate(Path(args.cache) / args.suite, args.suite, tasks=_tasks(args), workers=args.workers,
                    backend=args.backend, address=args.address)
    if path is None:
        print(f"cache {args.cache} is incomplete (run again to resume); references not written")
        return
    written = write_reference_entries(args.entries, args.suite, overwrite=args.overwrite)
    print(f"wrote {path} and {', '.join(map(str, written))}")


def main(argv: list[str] | None = None) -> None:
    """Entry point of ``evaluate.py``."""
    run_cli("evaluate.py", lambda: _main(parse_args(EvalArgs, argv)))


def _main(args: EvalArgs) -> None:
    modes = [m for m in ("leaderboard", "verify", "submit", "build_leaderboard", "build_references")
             if getattr(args, m)]
    if len(modes) > 1:
        raise UsageError(f"--{modes[0].replace('_', '-')} and --{modes[1].replace('_', '-')} are exclusive; "
                         "accepted: one mode per call")
    try:
        if modes:
            {"leaderboard": _leaderboard, "verify": _verify, "submit": _submit, "build_leaderboard": _build,
             "build_references": _references}[modes[0]](args)
            return
        records = evaluate(args)
    except PolicyError as err:  # the policy's fault, named with its task, seed and step: a usage error
        raise UsageError(str(err)) from None
    mode = "free start" if args.free_start else "fixed start"
    print(f"policy={args.policy} scenario={args.scenario} ({mode}), {len(records)} episode(s)")
    print(format_table([r.metrics() for r in records]))
    built = [(r.seed, r.solve_info["build_s"]) for r in records if r.solve_info.get("build_s", 0.0) >= 1.0]
    for seed, seconds in built:  # the oracle's NLP is built (and compiled, once per config) at its first reset
        print(f"seed {seed}: solve_time includes {seconds:.1f} s of building the oracle's NLP (build_s in "
              "metrics.json; its compiled derivatives are cached on disk, so a second run builds faster)")
