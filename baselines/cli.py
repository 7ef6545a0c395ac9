"""Dataclass-driven argparse: one dataclass of arguments per CLI is the single source of truth."""

from __future__ import annotations

import argparse
import dataclasses
import inspect
import json
import shutil
import sys
import typing
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

from pe_env.config import PEConfig, make_config

__all__ = ["UsageError", "parse_args", "parse_config", "parse_json_object", "prepare_out", "run_cli"]

T = TypeVar("T")


def parse_args(cls: type[T], argv: list[str] | None = None, description: str | None = None) -> T:
    """Parse ``argv`` into an instance of the dataclass ``cls``.

    Each field becomes ``--field-name``; its type gives the parser, its default the default, and
    ``field(metadata={"help": ...})`` the help text, ``metadata["min"]`` a lower bound checked after
    parsing, ``metadata["metavar"]`` the value's name in the help. A bool field that is off by default is
    a plain switch (``--flag``); one that is on by default also gets ``--no-flag``. ``list[str]`` fields
    take the flag once per value. Optional class attributes: ``GROUPS`` (help section title -> field
    names; the other fields go under "options") and ``EXAMPLES`` (text shown after the options).
    """
    parser = _Parser(description=inspect.cleandoc(description or cls.__doc__ or ""),
                     epilog=inspect.cleandoc(getattr(cls, "EXAMPLES", "")) or None, formatter_class=_HelpFormatter)
    hints = typing.get_type_hints(cls)
    groups = getattr(cls, "GROUPS", {})
    unknown = sorted({n for names in groups.values() for n in names} - {f.name for f in dataclasses.fields(cls)})
    if unknown:
        raise ValueError(f"{cls.__name__}.GROUPS names {unknown}, which are not fields of {cls.__name__}")
    section = {}
    for title, names in groups.items():
        group = parser.add_argument_group(title)
        section.update(dict.fromkeys(names, group))
    for f in dataclasses.fields(cls):
        flag = "--" + f.name.replace("_", "-")
        kind: Any = hints[f.name]
        helptext = f.metadata.get("help", "")
        choices = f.metadata.get("choices")
        target = section.get(f.name, parser)
        if kind is bool:
            action = argparse.BooleanOptionalAction if f.default else "store_true"
            target.add_argument(flag, action=action, default=f.default, help=helptext)
            continue
        if typing.get_origin(kind) is list:
            target.add_argument(flag, action="append", type=typing.get_args(kind)[0], default=None, help=helptext)
            continue
        args = typing.get_args(kind)
        if args and type(None) in args:
            kind = next(a for a in args if a is not type(None))
        target.add_argument(flag, type=kind, default=f.default, help=helptext, choices=choices,
                            metavar=f.metadata.get("metavar"))
    values = vars(parser.parse_args(argv))
    for f in dataclasses.fields(cls):
        if typing.get_origin(hints[f.name]) is list and values[f.name] is None:
            values[f.name] = f.default_factory() if f.default_factory is not dataclasses.MISSING else []
        low = f.metadata.get("min")
        if low is not None and values[f.name] is not None and values[f.name] < low:
            parser.error(f"argument --{f.name.replace('_', '-')}: invalid value {values[f.name]!r}; "
                         f"accepted: an integer >= {low}")
    return cls(**values)


class _HelpFormatter(argparse.RawDescriptionHelpFormatter):
    """Help with each flag's default appended once: not when the help already names it, nor when it is unset."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        default = action.default
        unset = default is None or default is False or default is argparse.SUPPRESS or default in ("", [])
        if "default" in text or unset or action.option_strings[0] == "-h":
            return text
        return f"{text} (default: {default})" if text else f"default: {default}"


class _Parser(argparse.ArgumentParser):
    """argparse, but a usage error is one line on stderr (exit code 2), without the usage block."""

    def error(self, message: str) -> typing.NoReturn:
        print(f"{self.prog}: error: {message}", file=sys.stderr)
        raise SystemExit(2)


class UsageError(Exception):
    """Bad command-line input; the message is one line naming the flag, the value and what is accepted."""


def run_cli(prog: str, main: Callable[[], None]) -> None:
    """Run ``main``; a ``UsageError`` ends in one line on stderr and exit code 2, without a traceback."""
    try:
        main()
    except UsageError as err:
        print(f"{prog}: error: {err}", file=sys.stderr)
        raise SystemExit(2) from None


def prepare_out(path: str, overwrite: bool, flag: str = "--out") -> Path:
    """A clean output directory: refuse a file, or a non-empty directory unless ``overwrite`` (which clears it)."""
    out = Path(path)
    if out.exists() and not out.is_dir():
        raise UsageError(f"{flag}={path!r} is a file; accepted: a directory (new, empty, or with --overwrite)")
    if out.is_dir() and any(out.iterdir()):
        if not overwrite:
            raise UsageError(f"{flag}={path!r} is a non-empty directory; accepted: a new or empty directory, "
                             "or pass --overwrite to clear it first")
        here = Path.cwd().resolve()
        if (out / ".git").exists() or out.resolve() in (here, *here.parents):
            raise UsageError(f"{flag}={path!r} holds the working directory or a git checkout; --overwrite clears "
                             "only an output folder")
        shutil.rmtree(out)
    out.mkdir(parents=True, exist_ok=True)
    return out


def parse_config(scenario: str, text: str | None, flag: str = "--config") -> PEConfig:
    """The scenario's config with the JSON object ``text`` of overrides; UsageError naming ``flag`` otherwise."""
    overrides = parse_json_object(text, flag) if text else {}
    try:
        return make_config(scenario, **overrides)
    except (TypeError, ValueError) as err:
        raise UsageError(f"{flag}={text!r}: {err}") from None


def parse_json_object(text: str, flag: str) -> dict[str, Any]:
    """``text`` parsed as a JSON object; UsageError naming ``flag`` otherwise."""
    try:
        value = json.loads(text)
    except json.JSONDecodeError as err:
        raise UsageError(f"{flag}={text!r} is not JSON ({err.msg}); accepted: a JSON object") from None
    if not isinstance(value, dict):
        raise UsageError(f"{flag}={text!r} is a JSON {type(value).__name__}; accepted: a JSON object") from None
    return value
