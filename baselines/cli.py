"""Dataclass-driven argparse: one dataclass of arguments per CLI is the single source of truth."""

from __future__ import annotations

import argparse
import dataclasses
import typing
from typing import Any, TypeVar

__all__ = ["parse_args"]

T = TypeVar("T")


def parse_args(cls: type[T], argv: list[str] | None = None, description: str | None = None) -> T:
    """Parse ``argv`` into an instance of the dataclass ``cls``.

    Each field becomes ``--field-name``; its type gives the parser, its default the default, and
    ``field(metadata={"help": ...})`` the help text. bool fields become on/off flags.
    """
    parser = argparse.ArgumentParser(description=description or cls.__doc__,
                                     formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        flag = "--" + f.name.replace("_", "-")
        kind: Any = hints[f.name]
        helptext = f.metadata.get("help", "")
        choices = f.metadata.get("choices")
        if kind is bool:
            parser.add_argument(flag, action=argparse.BooleanOptionalAction, default=f.default, help=helptext)
            continue
        args = typing.get_args(kind)
        if args and type(None) in args:
            kind = next(a for a in args if a is not type(None))
        parser.add_argument(flag, type=kind, default=f.default, help=helptext, choices=choices)
    return cls(**vars(parser.parse_args(argv)))
