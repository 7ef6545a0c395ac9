"""Submitting an entry to the board: verify it, copy it and its artefacts in, rebuild, report its scores.

``submit`` re-runs every episode of the entry from its artefacts (``entries.verify_entry``), copies the
entry to ``<entries>/<name>.json``, each artefact's hashed files to ``<entries>/../models/<name>/run<k>/
[<task>]`` (the entry's artefact paths rewritten to point there, hashes unchanged) and an outside
policy's hashed code to ``<entries>/../policies/<name>/`` (``method.code.path``, from where the board
imports it: no ``PYTHONPATH`` needed once submitted), refuses anything that would replace another entry,
its models, its code or its module name, and rebuilds the board. What it writes is what an outside
group's pull request holds.
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path
from typing import Any

from baselines.files import write_atomic
from baselines.leaderboard.entries import EntryError, load_entry, policy_source, verify_entry
from baselines.leaderboard.site import fixed, page_name
from baselines.leaderboard.suite import DEFAULT_SUITE

__all__ = ["format_scores", "rank_of", "submit"]


def _slug(name: str) -> str:
    return page_name("entry", name)[len("entry-"):-len(".html")]


def _fmt(agg: dict[str, Any] | None, nd: int = 3) -> str:
    if not agg:
        return "–"
    if agg.get("ci") is None:
        return fixed(agg["point"], nd)
    return f"{fixed(agg['point'], nd)} [{fixed(agg['ci'][0], nd)}, {fixed(agg['ci'][1], nd)}]"


def rank_of(payload: dict[str, Any], name: str) -> tuple[int, int, int, int] | None:
    """(rank overall, ranked entries, rank in its track, ranked entries in the track) by IQM; None if unranked."""
    ranked = sorted((m for m in payload["methods"] if m["ranked"]), key=lambda m: (-m["IQM"]["point"], m["name"]))
    me = next((m for m in ranked if m["name"] == name), None)
    if me is None:
        return None
    track = [m for m in ranked if m["track"] == me["track"]]
    return ranked.index(me) + 1, len(ranked), track.index(me) + 1, len(track)


def format_scores(method: dict[str, Any], ranked_tasks: list[str],
                  rank: tuple[int, int, int, int] | None = None) -> str:
    """The lines that report an entry's scores: the aggregates with intervals and unit, per-task s, its rank."""
    lines = []
    if method.get("ranked"):
        lines.append(f"  IQM {_fmt(method['IQM'])}, mean {_fmt(method['mean'])}, optimality gap "
                     f"{_fmt(method['optimality_gap'])} (95 % CI over {method['ci_unit']}; ranked tasks "
                     f"{', '.join(ranked_tasks)})")
    else:
        missing = [t for t in ranked_tasks if t not in method["per_task"]]
        lines.append(f"  not ranked: it leaves out the ranked task{'s' if len(missing) > 1 else ''} "
                     f"{', '.join(missing)}")
    per_task = method["per_task"]
    lines.append("  per task: " + ", ".join(
        f"{t} s = {p['score']:.3f} (J̄ {p['J_hard_mean']:.2f})" if p["ranked"] else f"{t} J̄ {p['J_hard_mean']:.2f}"
        for t, p in per_task.items()))
    if rank is not None:
        lines.append(f"  rank {rank[0]} of {rank[1]} ranked entries by IQM; {rank[2]} of {rank[3]} on the "
                     f"{method['track']} track")
    return "\n".join(lines)


def submit(entry_path: str | Path, entries_dir: str | Path, out: str | Path, readme: str | Path | None = None,
           suite_name: str = DEFAULT_SUITE, workers: int | None = None, backend: str = "process",
           address: str | None = None) -> dict[str, Any]:
    """Verify the entry at ``entry_path``, copy it and its artefacts into the board, rebuild it.

    Args:
        entry_path: the entry file (its artefact paths relative to it).
        entries_dir: the board's entries folder; models go to its sibling ``models/``.
        out: the folder ``build`` writes (LEADERBOARD.md, leaderboard.json; figures/ and site/ in
            ``board_folder(out)``).
        readme: passed to ``build``.
        suite_name: the board's suite; an entry made on another is refused.
        workers, backend, address: see ``jobs.run_jobs``.

    Returns:
        The rebuilt board's payload.

    Raises:
        EntryError: the entry does not validate or verify, or its name, file or models are taken.
    """
    from baselines.leaderboard.build import build

    src = Path(entry_path)
    entry = load_entry(src, suite_name)
    if entry["evaluation"]["suite"] != suite_name:
        raise EntryError(f"field evaluation.suite: entry made on {entry['evaluation']['suite']}, this board runs "
                         f"{suite_name}; accepted: an entry evaluated on {suite_name} (--suite)")
    name = entry["method"]["name"]
    entries_dir = Path(entries_dir)
    dest = entries_dir / f"{_slug(name)}.json"
    models = entries_dir.parent / "models" / _slug(name)
    code = entry["method"].get("code")
    kept = entries_dir.parent / "policies" / _slug(name)
    if dest.exists():
        raise EntryError(f"{dest} exists: the board already holds an entry of that name; accepted: an entry with "
                         "another method.name")
    for other in sorted(entries_dir.glob("*.json")):
        method = json.loads(other.read_text()).get("method", {})
        if method.get("name") == name:
            raise EntryError(f"method.name {name!r} is taken by {other}; accepted: a name no entry on the board has")
        theirs = method.get("code", {})
        if code and theirs.get("module") == code["module"] and theirs.get("sha256") != code["sha256"]:
            raise EntryError(f"method.code.module {code['module']!r} is the module of {other}'s policy, with other "
                             "files; accepted: another top-level module name (one process imports one of them)")
    if entry["artefacts"] and models.exists():
        raise EntryError(f"{models} exists: another entry's models; accepted: an entry with another method.name")
    if code and kept.exists():
        raise EntryError(f"{kept} exists: another entry's code; accepted: an entry with another method.name")
    mismatch = verify_entry(src, workers=workers, backend=backend, address=address)
    if mismatch:
        raise EntryError(f"entry {src} does not verify: {mismatch}")
    base = src.resolve().parent
    copied, made = [], [d for d in (models, kept) if not d.exists()]
    try:
        if code:  # the files whose hashes the entry holds, from where the policy was imported
            code_base = policy_source(entry["method"]["policy"])[1]
            for file in sorted(code["sha256"]):
                target = kept / file
                target.parent.mkdir(parents=True, exist_ok=True)
                shutil.copy2(code_base / file, target)
                copied.append(target)
            code["path"] = Path(os.path.relpath(kept, entries_dir)).as_posix()
        for art in entry["artefacts"]:
            rel = Path(f"run{art['run']}") / (art["task"] or "")
            for file in sorted(art["sha256"]):
                target = models / rel / file
                target.parent.mkdir(parents=True, exist_ok=True)
                shutil.copy2(base / art["path"] / file, target)
                copied.append(target)
            art["path"] = Path(os.path.relpath(models / rel, entries_dir)).as_posix()
        entries_dir.mkdir(parents=True, exist_ok=True)
        write_atomic(dest, json.dumps(entry, indent=1, sort_keys=True) + "\n")
        copied.append(dest)
        load_entry(dest, suite_name)  # the copied artefacts' hashes, at their new place
        # Rebuilding the board is what a submission asks for: its outputs are replaced, never the entries.
        return build(entries_dir, out, readme=readme, suite_name=suite_name, overwrite=True)
    except Exception:
        for path in copied:
            path.unlink(missing_ok=True)
        for folder in made:
            if folder.exists():
                shutil.rmtree(folder)
        raise
