"""The hand-written base under a learned entry, and the entry's paired gain over it on the test seeds.

A residual learner (``residual`` in its run's args.json: ``baselines.policies.features.SlotFeatures``) outputs a
correction to a hand-written rule, so an output of 0 plays that rule. Its score is then the rule's plus what
learning adds, and the board shows the second part: per task, the mean over test seeds of the entry's J (mean over
its runs) minus the base's J on the same seed, with a 95 % percentile bootstrap interval over seeds. The base is
the board's heuristic entry that plays the residual's settings (``lead``, ``hold``, ``leash``, ``hysteresis`` and
the avoid rule); an observation-only entry is preferred where a privileged one plays the same rule.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["BASE_BOOTSTRAP", "paired_gain", "residual_settings_of", "rule_settings", "same_rule"]

# Over test seeds (100 or 200 per task): a fixed seed, so the board rebuilds byte for byte.
BASE_BOOTSTRAP = {"seed": 0, "reps": 10_000, "confidence": 0.95}
_KEYS = ("lead", "hold", "leash", "hysteresis")


def residual_settings_of(entry: dict[str, Any], entry_dir: Path, task: str) -> dict[str, Any] | None:
    """The residual base's settings of ``entry``'s runs on ``task`` (their args.json), None when not a residual.

    Raises:
        ValueError: the runs of one task keep different bases (the entry's gain would mix them).
    """
    found = []
    for art in entry.get("artefacts", []):
        args = entry_dir / art["path"] / "args.json"
        if art.get("task") == task and args.is_file():
            found.append(json.loads(args.read_text()).get("residual"))
    kinds = {json.dumps(r, sort_keys=True) for r in found}
    if len(kinds) > 1:
        raise ValueError(f"entry {entry['method']['name']!r}: its runs on {task} keep different residual bases "
                         f"{sorted(kinds)}")
    return found[0] if found and found[0] else None


def rule_settings(policy: str, kwargs: dict[str, Any]) -> dict[str, Any] | None:
    """The pursuit settings a registered greedy-family policy plays with ``kwargs``, None for any other policy."""
    from baselines.evaluation.registry import make_policy
    from baselines.policies.heuristics import GreedyAvoidPolicy, GreedyObsPolicy, GreedyPolicy

    pol = make_policy(policy, **kwargs)
    if not isinstance(pol, (GreedyPolicy, GreedyObsPolicy)):
        return None
    out = {k: getattr(pol, k) for k in _KEYS}
    return {"lead": float(out["lead"]), "hold": float(out["hold"]), "leash": bool(out["leash"]),
            "hysteresis": float(out["hysteresis"]), **({"avoid": True} if isinstance(pol, GreedyAvoidPolicy) else {})}


def same_rule(residual: dict[str, Any], rule: dict[str, Any]) -> bool:
    """Whether a residual's base settings and a heuristic's settings are one rule (floats to 1e-12)."""
    if bool(residual.get("avoid", False)) != bool(rule.get("avoid", False)):
        return False
    return all(abs(float(residual[k]) - float(rule[k])) <= 1e-12 if k != "leash" else bool(residual[k]) == rule[k]
               for k in _KEYS)


def paired_gain(j: np.ndarray, j_base: np.ndarray) -> dict[str, Any]:
    """ΔJ = the entry's J minus the base's, paired by seed: mean and 95 % percentile bootstrap interval over seeds.

    Args:
        j: (runs, seeds) the entry's hard J.
        j_base: (seeds,) the base's hard J on the same seeds, in the same order.

    Returns:
        {"delta": mean ΔJ, "ci": [lo, hi], "seeds": n}; negative: the entry is better (lower J).
    """
    d = np.asarray(j, dtype=float).mean(axis=0) - np.asarray(j_base, dtype=float)
    rng = np.random.default_rng(BASE_BOOTSTRAP["seed"])
    idx = rng.integers(0, d.size, size=(BASE_BOOTSTRAP["reps"], d.size))
    boot = d[idx].mean(axis=1)
    alpha = (1.0 - BASE_BOOTSTRAP["confidence"]) / 2
    lo, hi = np.quantile(boot, [alpha, 1.0 - alpha])
    return {"delta": float(d.mean()), "ci": [float(lo), float(hi)], "seeds": int(d.size)}
