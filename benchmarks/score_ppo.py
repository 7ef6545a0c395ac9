"""Normalised score of a PPO run on held-out seeds: (J_greedy − J) / (J_greedy − J_oracle), hard J, per episode.

Run: ``python benchmarks/score_ppo.py --scenario random [--model RUN_DIR] [--episodes 50] [--seed 20000]
[--oracle-metrics DIR/metrics.json] [--oracle ''] [--extra greedy-avoid] [--out DIR] [--quick]``. Without
``--model`` the shipped model of the scenario is scored; ``--oracle ''`` tabulates J without the normalised
score. ``--out DIR`` writes the numbers to ``DIR/score_ppo.json``. ``--quick`` (CI) scores the shipped
leaderboard PPO run ``seed0`` on 4 episodes of the two-agent ``small`` scenario, with the oracle.
Every policy plays the same fixed-start episodes through ``baselines.evaluation.rollout.run_episode`` (what
``evaluate.py`` runs). The oracle is slow, so its per-episode J can be read from the ``metrics.json``
that ``evaluate.py --policy oracle --scenario S --episodes K --seed 20000 --out DIR`` writes; 0 is
greedy, 1 is the oracle. Seeds from 20 000 are held out: training uses seeds below 10 000 and model
selection 10 000 upward.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
from tqdm import tqdm

from baselines.evaluation.registry import make_policy
from baselines.evaluation.rollout import run_episode
from baselines.files import write_atomic
from baselines.training.rundir import TEST_SEED
from pe_env.config import make_config

# J is O(10..100); an oracle that returns the greedy plan ties greedy to rounding, and a ratio over a
# rounding-sized gap means nothing.
GAP_TOL = 1e-3
QUICK_MODEL = Path(__file__).resolve().parents[1] / "leaderboard" / "models" / "ppo" / "seed0" / "small"


def hard_j(policy_name: str, scenario: str, seeds: list[int], **kwargs) -> np.ndarray:
    """(K,) hard J of a registered policy on ``seeds`` (fixed start)."""
    cfg = make_config(scenario)
    policy = make_policy(policy_name, **kwargs)
    return np.array([run_episode(cfg, policy, s)[0].metrics()["J_hard"] for s in tqdm(seeds, desc=policy_name)])


def interval_estimates(score: np.ndarray, reps: int = 20_000) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """(IQM, lower, upper) and (mean, lower, upper) of per-episode scores, rliable's bootstrap CIs.

    The episodes are the bootstrap's runs of one task, so the interval is over held-out episodes.
    """
    from rliable import library as rly
    from rliable import metrics

    def agg(s: np.ndarray) -> np.ndarray:
        return np.array([metrics.aggregate_iqm(s), metrics.aggregate_mean(s)])

    point, ci = rly.get_interval_estimates({"ppo": score[:, None]}, agg, reps=reps)
    return tuple((float(point["ppo"][k]), float(ci["ppo"][0, k]), float(ci["ppo"][1, k])) for k in range(2))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--scenario", default="random")
    parser.add_argument("--model", default=None, help="run directory (default: the shipped model)")
    parser.add_argument("--episodes", type=int, default=50)
    parser.add_argument("--seed", type=int, default=TEST_SEED, help="first held-out seed")
    parser.add_argument("--baseline", default="greedy", help="the policy that scores 0")
    parser.add_argument("--oracle", default="oracle", help="the policy that scores 1 ('' to skip the score)")
    parser.add_argument("--extra", default="", help="comma-separated policies to tabulate as well")
    parser.add_argument("--oracle-metrics", default=None, help="metrics.json of evaluate.py for the oracle")
    parser.add_argument("--reps", type=int, default=20_000, help="bootstrap replicates of the intervals")
    parser.add_argument("--out", default=None, help="directory for score_ppo.json")
    parser.add_argument("--quick", action="store_true", help="4 episodes of small, 1000 replicates (CI)")
    a = parser.parse_args()
    if a.quick:
        a.scenario, a.episodes, a.reps, a.model = "small", 4, 1000, a.model or str(QUICK_MODEL)
    if a.episodes < 1 or a.seed < 0 or a.reps < 1:
        parser.error(f"--episodes={a.episodes} / --seed={a.seed} / --reps={a.reps} is invalid; accepted: "
                     "episodes >= 1, seed >= 0, reps >= 1")
    seeds = list(range(a.seed, a.seed + a.episodes))
    j = {"ppo": hard_j("ppo", a.scenario, seeds, **({"model": a.model} if a.model else {})),
         a.baseline: hard_j(a.baseline, a.scenario, seeds)}
    for name in [n for n in a.extra.split(",") if n]:
        j[name] = hard_j(name, a.scenario, seeds)
    if a.oracle and a.oracle_metrics:
        rows = {r["seed"]: r["J_hard"] for r in json.load(open(a.oracle_metrics))["episodes"]}
        missing = sorted(set(seeds) - set(rows))
        if missing:
            raise ValueError(f"--oracle-metrics lacks seeds {missing[:5]}...; rerun evaluate.py on these seeds")
        j[a.oracle] = np.array([rows[s] for s in seeds])
    elif a.oracle:
        j[a.oracle] = hard_j(a.oracle, a.scenario, seeds)
    results = {"scenario": a.scenario, "seeds": seeds, "model": a.model or "shipped", "quick": a.quick,
               "J_hard": {name: {"mean": float(v.mean()), "std": float(v.std(ddof=1)) if len(v) > 1 else 0.0,
                                 "episodes": v.tolist()} for name, v in j.items()}}
    print(f"scenario={a.scenario} (fixed start), seeds {seeds[0]}..{seeds[-1]}, model={a.model or 'shipped'}")
    print(f"{'policy':<14} {'mean J_hard':>12} {'std':>8} {'ppo better':>11}")
    for name, v in j.items():
        better = "-" if name == "ppo" else f"{np.mean(j['ppo'] < v):.0%}"
        print(f"{name:<14} {v.mean():>12.2f} {results['J_hard'][name]['std']:>8.2f} {better:>11}")
    if a.oracle:
        results["score"] = normalised_score(j, a.baseline, a.oracle, a.reps)
    else:
        print("normalised score not computed (no oracle)")
    if a.out:
        path = Path(a.out) / "score_ppo.json"
        write_atomic(path, json.dumps(results, indent=1) + "\n")
        print(f"saved {path}")


def normalised_score(j: dict[str, np.ndarray], baseline: str, oracle: str, reps: int) -> dict:
    """Per-episode (J_baseline − J_ppo) / (J_baseline − J_oracle) where the gap exceeds GAP_TOL, and its intervals."""
    gap = j[baseline] - j[oracle]
    ok = gap > GAP_TOL
    if not ok.any():
        raise SystemExit(f"score_ppo.py: the {oracle} beats {baseline} by more than {GAP_TOL} on no episode: "
                         "the normalised score is undefined; play more episodes")
    score = (j[baseline][ok] - j["ppo"][ok]) / gap[ok]
    print(f"normalised score (0 = {baseline}, 1 = {oracle}) over {ok.sum()} episodes with J_{baseline} > "
          f"J_{oracle}: mean {score.mean():.3f}, median {np.median(score):.3f}")
    iqm, mean = interval_estimates(score, reps)
    print(f"rliable, 95 % stratified-bootstrap intervals over episodes: IQM {iqm[0]:.3f} [{iqm[1]:.3f}, {iqm[2]:.3f}], "
          f"mean {mean[0]:.3f} [{mean[1]:.3f}, {mean[2]:.3f}]")
    if (~ok).any():
        print(f"skipped {int((~ok).sum())} episode(s) where the {oracle} did not beat {baseline} by more than "
              f"{GAP_TOL} (the oracle keeps the greedy plan when it finds nothing better: the ratio is undefined)")
    return {"episodes": int(ok.sum()), "skipped": int((~ok).sum()), "mean": float(score.mean()),
            "median": float(np.median(score)), "iqm": list(iqm), "mean_ci": list(mean), "reps": reps}


if __name__ == "__main__":
    main()
