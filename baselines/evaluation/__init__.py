"""Evaluation: the policy registry, the episode runner, figures and ``evaluate.py``'s logic."""
