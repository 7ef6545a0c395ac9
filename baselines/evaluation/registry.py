"""Policy names → factories; ``evaluate.py --policy NAME`` and the leaderboard use this table.

Besides the registered names, ``package.module:Class`` loads any importable ``Policy`` subclass, so an
outside policy needs no edit to the project.
"""

from __future__ import annotations

import importlib
import sys
from pathlib import Path
from typing import Any

from baselines.policies.base import Policy

__all__ = ["POLICIES", "add_code_path", "make_policy", "policy_class"]

# name -> "module:Class"; imported lazily so optional dependencies load only when used.
POLICIES: dict[str, str] = {
    "stationary": "baselines.policies.simple:StationaryPolicy",
    "random": "baselines.policies.simple:RandomPolicy",
    "oracle": "baselines.policies.oracle:FastOraclePolicy",
    "oracle-fast": "baselines.policies.oracle:FastOraclePolicy",  # the name "oracle" had before pe-bench-v2
    "oracle-v1": "baselines.policies.oracle:OracleV1Policy",
    "oracle-mpc": "baselines.policies.oracle:MPCOraclePolicy",
    "oracle-obs": "baselines.policies.oracle:ObsOraclePolicy",
    "oracle-paper": "baselines.policies.oracle_paper:OraclePaperPolicy",
    "ppo": "baselines.policies.ppo:PPOPolicy",
    "student": "baselines.policies.ppo:StudentPolicy",
    "ppo-residual": "baselines.policies.ppo:ResidualPPOPolicy",
    "student-residual": "baselines.policies.ppo:ResidualStudentPolicy",
    "rllib": "baselines.policies.rllib:RLlibPolicy",
    "apg": "baselines.policies.apg:APGPolicy",
    "benchmarl": "baselines.policies.benchmarl:BenchmarlPolicy",
    "greedy": "baselines.policies.heuristics:GreedyPolicy",
    "greedy-avoid": "baselines.policies.heuristics:GreedyAvoidPolicy",
    "greedy-obs": "baselines.policies.heuristics:GreedyObsPolicy",
    "greedy-avoid-obs": "baselines.policies.heuristics:GreedyAvoidObsPolicy",
}


def add_code_path(path: str | Path) -> None:
    """Put the folder ``path`` first on the import path (once): where a submitted entry keeps its policy's code."""
    folder = str(Path(path).resolve())
    if folder not in sys.path:
        sys.path.insert(0, folder)
        importlib.invalidate_caches()


def policy_class(name: str) -> type[Policy]:
    """The ``Policy`` subclass registered as ``name``, or named ``package.module:Class``.

    Raises:
        ValueError: (one line, naming ``name``) unknown name, module that does not import, missing
            class, or a class that is not a ``Policy`` subclass.
    """
    target = POLICIES.get(name, name)
    if ":" not in target:
        raise ValueError(f"policy={name!r} is invalid; accepted: {sorted(POLICIES)} or package.module:Class")
    module, _, attr = target.partition(":")
    try:
        obj = getattr(importlib.import_module(module), attr)
    except ImportError as err:
        raise ValueError(f"policy={name!r} does not import: {type(err).__name__}: {err}") from err
    except AttributeError as err:
        raise ValueError(f"policy={name!r} is invalid: module {module!r} has no attribute {attr!r}") from err
    if not (isinstance(obj, type) and issubclass(obj, Policy)):
        raise ValueError(f"policy={name!r} is invalid: {target} is not a subclass of baselines.policies.base.Policy")
    return obj


def make_policy(name: str, **kwargs: Any) -> Policy:
    """Instantiate the policy ``name`` (registered, or ``package.module:Class``) with ``kwargs``."""
    return policy_class(name)(**kwargs)
