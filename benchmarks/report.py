"""Docs tables from benchmark results: each script saves ``benchmarks/results/<name>.json`` and renders it.

``python benchmarks/report.py`` re-renders every saved result into its ``<!-- bench:<name> -->`` block of
``docs/results.md``, so the measured tables in the docs always come from a results file. A script whose
tables sit in several places of the docs renders a dict {block name: markdown} instead of one string. A run
with ``--out DIR`` (CI, trials) writes ``DIR/<name>.json`` only and leaves the repo's results and docs alone.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import platform
import shlex
import sys
from datetime import date
from pathlib import Path
from typing import Any

from baselines.files import write_atomic

Markdown = str | dict[str, str]  # one block's text, or {block name: text} for a script with several blocks

HERE = Path(__file__).resolve().parent
RESULTS = HERE / "results"
DOC = HERE.parent / "docs" / "results.md"


def provenance(script: str, argv: list[str]) -> dict[str, Any]:
    """Date, machine, load average at the start and command line of a benchmark run, for its results file."""
    return {"date": date.today().isoformat(), "load_average": [round(v, 2) for v in os.getloadavg()],
            "machine": f"{os.cpu_count()}-core {platform.machine()} ({platform.python_version()})",
            "command": shlex.join(["python", f"benchmarks/{script}", *argv])}


def measured(r: dict[str, Any]) -> str:
    """The opening of a docs table: when, where and how a results dict was measured (from :func:`provenance`)."""
    load = " ".join(f"{v:.2f}" for v in r["load_average"])
    return f"Measured {r['date']} on {r['machine']} (load average {load} at the start), `{r['command']}`"


def add_output_args(parser: argparse.ArgumentParser, name: str, quick: str) -> None:
    """A script's ``--quick`` (help ``quick``) and ``--out`` flags, the two :func:`publish` takes."""
    parser.add_argument("--quick", action="store_true", help=quick)
    parser.add_argument("--out", default=None, help=f"directory for {name}.json only (default: benchmarks/results and "
                        "docs/results.md)")


def check_at_least(parser: argparse.ArgumentParser, values: dict[str, int], low: int = 1) -> None:
    """End in ``parser.error`` naming the first flag of ``values`` ({flag: value}) whose value is below ``low``."""
    for flag, value in values.items():
        if value < low:
            parser.error(f"argument {flag}: invalid value {value}; accepted: an integer >= {low}")


def parse_sections(parser: argparse.ArgumentParser, value: str, known: tuple[str, ...] | list[str]) -> list[str]:
    """The sections named by ``--sections`` (comma-separated); an unknown or empty one ends in ``parser.error``."""
    sections = [s for s in value.split(",") if s]
    if not sections or any(s not in known for s in sections):
        parser.error(f"argument --sections: invalid value {value!r}; accepted: a comma-separated subset of "
                     f"{','.join(known)}")
    return sections


def save(name: str, results: dict[str, Any], markdown: Markdown, doc: Path = DOC) -> Path:
    """Write ``results`` to ``results/<name>.json`` and ``markdown`` into the doc's ``bench:<name>`` block(s)."""
    path = _write_json(RESULTS / f"{name}.json", results)
    write_blocks(doc, name, markdown)
    return path


def publish(name: str, results: dict[str, Any], markdown: Markdown, out: str | None, quick: bool) -> Path | None:
    """Save a script's results: to ``out/<name>.json`` only if ``out`` is given, else with :func:`save`.

    A quick run without ``out`` is not saved: its numbers are a smoke test, not a measurement, and
    must not replace the docs' table.
    """
    if out is not None:
        path = _write_json(Path(out) / f"{name}.json", results)
    elif quick:
        return None
    else:
        path = save(name, results, markdown)
    print(f"saved {path}")
    return path


def _write_json(path: Path, results: dict[str, Any]) -> Path:
    return write_atomic(path, json.dumps(results, indent=1, sort_keys=True) + "\n")


def write_block(doc: Path, name: str, markdown: str) -> None:
    """Replace the text between ``<!-- bench:name -->`` and ``<!-- /bench:name -->`` in ``doc`` (appended if absent)."""
    start, end = f"<!-- bench:{name} -->", f"<!-- /bench:{name} -->"
    text = doc.read_text() if doc.exists() else ""
    if start in text and end in text:
        head, rest = text.split(start, 1)
        text = f"{head}{start}\n{markdown.strip()}\n{end}{rest.split(end, 1)[1]}"
    else:
        text = f"{text.rstrip()}\n\n{start}\n{markdown.strip()}\n{end}\n"
    write_atomic(doc, text)


def write_blocks(doc: Path, name: str, markdown: Markdown) -> None:
    """Write one script's rendering: a string into block ``name``, a dict into each of its blocks."""
    for block, text in ({name: markdown} if isinstance(markdown, str) else markdown).items():
        write_block(doc, block, text)


def main() -> None:
    """Re-render every ``results/<name>.json`` whose script ``<name>.py`` defines ``render(results)``."""
    for path in sorted(RESULTS.glob("*.json")):
        script = HERE / f"{path.stem}.py"
        spec = importlib.util.spec_from_file_location(path.stem, script)
        if spec is None or spec.loader is None or not script.exists():
            print(f"{path.name}: no script {script.name}; skipped", file=sys.stderr)
            continue
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
        if not hasattr(module, "render"):
            print(f"{path.name}: {script.name} has no render(); skipped", file=sys.stderr)
            continue
        write_blocks(DOC, path.stem, module.render(json.loads(path.read_text())))
        print(f"rendered {path.name} into {DOC}")


if __name__ == "__main__":
    main()
