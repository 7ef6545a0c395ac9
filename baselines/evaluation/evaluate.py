"""``evaluate.py``: run a policy on seeds S, S+1, …, S+K−1 and report its metrics."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from tqdm import tqdm

from baselines.cli import parse_args
from baselines.evaluation.registry import POLICIES, make_policy
from baselines.evaluation.rollout import EpisodeRecord, run_episode, write_metrics
from pe_env.config import SCENARIOS, make_config

__all__ = ["EvalArgs", "evaluate", "format_table", "main"]

_COLUMNS = ("seed", "J_hard", "J_smooth", "energy", "m_bar", "n_bar", "solve_time")


@dataclass
class EvalArgs:
    """Evaluate a pe_env policy on consecutive seeds and print its metrics table."""

    policy: str = field(default="oracle", metadata={"help": "policy name", "choices": sorted(POLICIES)})
    scenario: str = field(default="paper", metadata={"help": "scenario name", "choices": sorted(SCENARIOS)})
    episodes: int = field(default=1, metadata={"help": "number of episodes K"})
    seed: int = field(default=0, metadata={"help": "first seed S"})
    out: str | None = field(default=None, metadata={"help": "directory for metrics.json and episode files"})
    free_start: bool = field(default=False, metadata={"help": "the policy chooses the start positions"})
    model: str | None = field(default=None, metadata={"help": "run directory of a trained model (ppo)"})
    config: str | None = field(default=None, metadata={"help": "JSON object of PEConfig overrides"})


def format_table(rows: list[dict[str, float]]) -> str:
    """A fixed-width table of per-episode metrics with a mean ± std footer."""
    cols = [c for c in _COLUMNS if all(c in r for r in rows)]
    lines = ["  ".join(f"{c:>10}" for c in cols)]
    for r in rows:
        lines.append("  ".join(f"{r[c]:>10d}" if c == "seed" else f"{r[c]:>10.3f}" for c in cols))
    if len(rows) > 1:
        lines.append("-" * len(lines[0]))
        stats = {c: np.array([r[c] for r in rows], dtype=float) for c in cols}
        lines.append("  ".join(f"{'mean':>10}" if c == "seed" else f"{stats[c].mean():>10.3f}" for c in cols))
        lines.append("  ".join(f"{'std':>10}" if c == "seed" else f"{stats[c].std(ddof=1):>10.3f}" for c in cols))
    return "\n".join(lines)


def evaluate(args: EvalArgs) -> list[EpisodeRecord]:
    """Run ``args.policy`` for ``args.episodes`` episodes; write files under ``args.out`` if set."""
    overrides = json.loads(args.config) if args.config else {}
    cfg = make_config(args.scenario, **overrides)
    kwargs = {"model": args.model} if args.model else {}
    policy = make_policy(args.policy, **kwargs)
    out = Path(args.out) if args.out else None
    if out:
        out.mkdir(parents=True, exist_ok=True)
    records = []
    for seed in tqdm(range(args.seed, args.seed + args.episodes), desc=f"{args.policy} episodes",
                     disable=args.episodes < 2):
        record, frames = run_episode(cfg, policy, seed, free_start=args.free_start, render=out is not None)
        records.append(record)
        if out:
            record.save_npz(out / f"episode_{seed}.npz")
            write_episode_figures(record, frames, out)
    if out:
        write_metrics(records, out / "metrics.json", extra={"policy": args.policy, "scenario": args.scenario,
                                                          "free_start": args.free_start,
                                                          "config": cfg.to_dict()})
    return records


def write_episode_figures(record: EpisodeRecord, frames: list[np.ndarray], out: Path) -> None:
    """Figures of one episode (paper's Figs. 3–5 and a GIF); see ``baselines.evaluation.figures``."""
    from baselines.evaluation.figures import write_episode_figures as write

    write(record, frames, out)


def main(argv: list[str] | None = None) -> None:
    """Entry point of ``evaluate.py``."""
    args = parse_args(EvalArgs, argv)
    records = evaluate(args)
    mode = "free start" if args.free_start else "fixed start"
    print(f"policy={args.policy} scenario={args.scenario} ({mode}), {len(records)} episode(s)")
    print(format_table([r.metrics() for r in records]))
