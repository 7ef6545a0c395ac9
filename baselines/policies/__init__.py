"""Policies: the interface (``base.Policy``), trivial references, heuristics, oracles and PPO."""
