"""Policy names → factories; ``evaluate.py --policy NAME`` and the leaderboard use this table."""

from __future__ import annotations

import importlib
from typing import Any

from baselines.base import Policy

__all__ = ["POLICIES", "make_policy"]

# name -> "module:Class"; imported lazily so optional dependencies load only when used.
POLICIES: dict[str, str] = {
    "stationary": "baselines.simple:StationaryPolicy",
    "random": "baselines.simple:RandomPolicy",
    "oracle": "baselines.oracle:OraclePolicy",
    "oracle-paper": "baselines.oracle_paper:OraclePaperPolicy",
    "ppo": "baselines.ppo:PPOPolicy",
    "greedy": "baselines.heuristics:GreedyPolicy",
    "greedy-avoid": "baselines.heuristics:GreedyAvoidPolicy",
}


def make_policy(name: str, **kwargs: Any) -> Policy:
    """Instantiate the policy registered as ``name`` with ``kwargs``."""
    if name not in POLICIES:
        raise ValueError(f"policy={name!r} is invalid; accepted: {sorted(POLICIES)}")
    module, cls = POLICIES[name].split(":")
    return getattr(importlib.import_module(module), cls)(**kwargs)
