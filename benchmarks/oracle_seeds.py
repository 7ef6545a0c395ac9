"""Run one policy (default: the oracle) on a range of seeds, saving metrics.json after every episode.

The oracle takes about a minute per `random` episode on a 2-core CPU, so this is resumable: seeds
already in the output file are skipped. The file has the layout of ``evaluate.py``'s metrics.json, so
``benchmarks/score_ppo.py --oracle-metrics FILE`` reads it.

``python benchmarks/oracle_seeds.py --scenario random --seed 20000 --episodes 50 --out runs/oracle_random_20000``
(``--quick``, for CI: 2 episodes of the two-agent ``small`` scenario).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from tqdm import tqdm

from baselines.evaluation.registry import make_policy
from baselines.evaluation.rollout import run_episode
from baselines.files import write_atomic
from pe_env import make_config


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--policy", default="oracle")
    parser.add_argument("--scenario", default="random")
    parser.add_argument("--seed", type=int, default=20_000, help="first seed")
    parser.add_argument("--episodes", type=int, default=50)
    parser.add_argument("--out", required=True, help="directory; metrics.json is written there")
    parser.add_argument("--quick", action="store_true", help="2 episodes of the small scenario (CI)")
    a = parser.parse_args()
    if a.quick:
        a.scenario, a.episodes = "small", 2
    if a.episodes < 1 or a.seed < 0:
        parser.error(f"--episodes={a.episodes} / --seed={a.seed} is invalid; accepted: episodes >= 1, seed >= 0")
    path = Path(a.out) / "metrics.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    done = json.loads(path.read_text())["episodes"] if path.exists() else []
    have = {e["seed"] for e in done}
    cfg = make_config(a.scenario)
    for seed in tqdm(range(a.seed, a.seed + a.episodes), desc=f"{a.policy} on {a.scenario}"):
        if seed in have:
            continue
        kwargs = {"progress": False} if a.policy.startswith("oracle") else {}
        record, _ = run_episode(cfg, make_policy(a.policy, **kwargs), seed)
        done.append(record.metrics())
        write_atomic(path, json.dumps({"policy": a.policy, "scenario": a.scenario, "episodes": done}, indent=2))


if __name__ == "__main__":
    main()
