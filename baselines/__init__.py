"""Policies for pe_env behind one small interface, the episode runner and the evaluation CLI."""

from baselines.evaluation.registry import POLICIES, make_policy
from baselines.policies.base import Policy

__all__ = ["POLICIES", "Policy", "make_policy"]
