"""Policy names → factories; ``evaluate.py --policy NAME`` and the leaderboard use this table."""

from __future__ import annotations

import importlib
from typing import Any

from baselines.policies.base import Policy

__all__ = ["POLICIES", "make_policy"]

# name -> "module:Class"; imported lazily so optional dependencies load only when used.
POLICIES: dict[str, str] = {
    "stationary": "baselines.policies.simple:StationaryPolicy",
    "random": "baselines.policies.simple:RandomPolicy",
    "oracle": "baselines.policies.oracle:OraclePolicy",
    "oracle-paper": "baselines.policies.oracle_paper:OraclePaperPolicy",
    "ppo": "baselines.policies.ppo:PPOPolicy",
    "greedy": "baselines.policies.heuristics:GreedyPolicy",
    "greedy-avoid": "baselines.policies.heuristics:GreedyAvoidPolicy",
}


def make_policy(name: str, **kwargs: Any) -> Policy:
    """Instantiate the policy registered as ``name`` with ``kwargs``."""
    if name not in POLICIES:
        raise ValueError(f"policy={name!r} is invalid; accepted: {sorted(POLICIES)}")
    module, cls = POLICIES[name].split(":")
    return getattr(importlib.import_module(module), cls)(**kwargs)
