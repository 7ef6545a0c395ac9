"""Policies for pe_env behind one small interface, the episode runner and the evaluation CLI."""

from baselines.base import Policy
from baselines.registry import POLICIES, make_policy

__all__ = ["POLICIES", "Policy", "make_policy"]
