"""Reference policies and the shipped PPO entry on the suite's test seeds, read from the shipped files.

Run: ``python benchmarks/bench_references.py [--sections ...] [--quick] [--out DIR]``.

- ``references``: stationary, random, greedy, greedy-avoid and oracle per task, summarised from the shipped
  references (``baselines/leaderboard/references/<suite>.json``; nothing is re-run, the oracle's take most
  of an hour): hard J, E, m̄, n̄, episodes won, tied and lost against greedy on the same seed, wall time per
  episode, and (from pe-bench-v2 on) the hard J of the same trajectories on a 10× finer quadrature;
- ``ppo``: the shipped PPO entry (``leaderboard/entries/ppo.json``, every run's test episodes) per task,
  with the aggregates and intervals of ``leaderboard.json``, which must agree with the entry.

Greedy's settings are chosen on the dev seeds by ``bench_greedy.py``, never here on the test seeds. Both
sections read files and are always whole (``--quick`` is accepted for CI and changes nothing). Results go
to ``benchmarks/results/bench_references.json`` and two blocks of ``docs/results.md`` (heuristics and
PPO); ``--out DIR`` writes ``DIR/bench_references.json`` only.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(HERE))

from report import add_output_args, parse_sections, provenance, publish  # noqa: E402

from baselines.leaderboard.references import REFERENCES_DIR, load_references, ranking  # noqa: E402
from baselines.leaderboard.stats import normalised  # noqa: E402
from baselines.leaderboard.suite import load_suite  # noqa: E402

SECTIONS = ("references", "ppo")
PPO_ENTRY = ROOT / "leaderboard" / "entries" / "ppo.json"
LEADERBOARD = ROOT / "leaderboard.json"
# Hard J is O(10..1000); the oracle replaying greedy's plan matches it to replay rounding (< 1e-7).
TIE_TOL = 1e-6
# leaderboard.json rounds its numbers to 6 decimals.
AGREE_TOL = 2e-6


def _against(j: np.ndarray, j_greedy: np.ndarray) -> list[int]:
    """[won, tied, lost] of episodes ``j`` against greedy's ``j_greedy`` on the same seeds."""
    d = j - j_greedy
    return [int((d < -TIE_TOL).sum()), int((abs(d) <= TIE_TOL).sum()), int((d > TIE_TOL).sum())]


def _metrics(recs: list[dict[str, Any]], greedy_j: dict[int, float]) -> dict[str, Any]:
    j = np.array([r["J_hard"] for r in recs])
    fine = {"J_hard_fine_mean": float(np.mean([r["J_hard_fine"] for r in recs]))} if "J_hard_fine" in recs[0] else {}
    return {"episodes": len(recs), "J_hard_mean": float(j.mean()), "J_hard_sd": float(j.std(ddof=1)),
            **{f"{k}_mean": float(np.mean([r[k] for r in recs])) for k in ("energy", "m_bar", "n_bar")},
            "vs_greedy": _against(j, np.array([greedy_j[r["seed"]] for r in recs])), **fine}


def _greedy_j(refs: dict[str, Any], task: str) -> dict[int, float]:
    return {r["seed"]: r["J_hard"] for r in refs["policies"]["greedy"][task]}


def summarise_references() -> dict[str, Any]:
    """Per task and reference policy: the shipped references' metrics, wins against greedy and wall time."""
    suite = load_suite()
    refs = load_references(suite)
    _, ranked, unranked = ranking(suite, refs)
    tasks = []
    for task in suite.tasks:
        greedy = _greedy_j(refs, task)
        policies = [{"policy": p, **_metrics(refs["policies"][p][task], greedy),
                     "wall_s_per_episode": refs["wall_s"][p][task] / len(refs["policies"][p][task])}
                    for p in suite.references]
        oracle_excess = [r["J_hard"] - greedy[r["seed"]] for r in refs["policies"]["oracle"][task]]
        seeds = suite.task(task).test
        tasks.append({"task": task, "seeds": [seeds.first, seeds.last], "policies": policies,
                      "oracle_worst_excess_over_greedy": float(max(oracle_excess)), "ranked": task in ranked,
                      "why_not_ranked": unranked.get(task)})
    return {"suite": suite.name, "file": str((REFERENCES_DIR / f"{suite.name}.json").relative_to(ROOT)),
            "versions": refs["versions"], "tasks": tasks}


def summarise_ppo() -> dict[str, Any]:
    """The shipped PPO entry per task, checked against ``leaderboard.json``, with its aggregates."""
    suite = load_suite()
    refs = load_references(suite)
    means, _, _ = ranking(suite, refs)
    zero, one = suite.anchors
    entry = json.loads(PPO_ENTRY.read_text())
    board = json.loads(LEADERBOARD.read_text())
    row = next(m for m in board["methods"] if m["file"] == PPO_ENTRY.name)
    tasks = []
    for task in entry["evaluation"]["tasks"]:
        recs = [r for r in entry["episodes"] if r["task"] == task]
        runs = sorted({r["run"] for r in recs})
        run_j = [float(np.mean([r["J_hard"] for r in recs if r["run"] == k])) for k in runs]
        m = _metrics(recs, _greedy_j(refs, task))
        score = float(normalised(m["J_hard_mean"], means[task][zero], means[task][one]))
        published = row["per_task"][task]
        for ours, theirs in ((m["J_hard_mean"], published["J_hard_mean"]), (score, published["score"])):
            if abs(ours - theirs) > AGREE_TOL * max(1.0, abs(theirs)):
                raise ValueError(f"{LEADERBOARD.name} disagrees with {PPO_ENTRY.name} on {task} ({theirs} vs {ours}); "
                                 "rebuild it: python evaluate.py --build-leaderboard")
        seeds = suite.task(task).test
        tasks.append({"task": task, **m, "seeds": [seeds.first, seeds.last], "runs": len(runs), "score": score,
                      "run_J_hard_means": run_j,
                      "run_scores": [float(normalised(j, means[task][zero], means[task][one])) for j in run_j]})
    return {"entry": str(PPO_ENTRY.relative_to(ROOT)), "code_commit": entry["method"]["code_commit"],
            "description": entry["method"]["description"], "tasks": tasks,
            "aggregates": {k: row[k] for k in ("IQM", "mean", "optimality_gap", "P(>greedy)")},
            "ci_unit": row["ci_unit"], "bootstrap": board["bootstrap"]}


def _gap(m: dict[str, Any]) -> float:
    """How much higher, in %, the mean hard J is on the 10× finer quadrature than on the env's."""
    return 100 * (m["J_hard_fine_mean"] / m["J_hard_mean"] - 1)


def _wlt(x: list[int]) -> str:
    return "/".join(map(str, x))


def _ci(agg: dict[str, Any]) -> str:
    lo, hi = agg["ci"] if agg["ci"] else (None, None)
    return f"{agg['point']:.3f}" + (f" [{lo:.3f}, {hi:.3f}]" if lo is not None else "")


def _render_heuristics(r: dict[str, Any]) -> str:
    lines = []
    if "references" in r:
        x = r["references"]
        v = x["versions"]
        fine = "J_hard_fine_mean" in x["tasks"][0]["policies"][0]
        lines += [f"Summarised {r['date']} by `{r['command']}` from the shipped references `{x['file']}` "
                  f"(suite `{x['suite']}`, pe_env {v['pe_env']}, numpy {v['numpy']}, casadi {v['casadi']}), "
                  "every task's test seeds, fixed start. Hard J: mean ± sd over seeds; E, m̄, n̄: means; "
                  f"vs greedy: episodes won / tied (|ΔJ| ≤ {TIE_TOL:g}) / lost against greedy on the same seed; "
                  "s / episode: the references' per-episode wall times averaged (2 worker processes on the "
                  "shared 2-core machine that made them, so upper bounds).", "",
                  "| task (test seeds) | policy | J hard | E | m̄ | n̄ | vs greedy (won/tied/lost) | s / episode |"
                  + (" J hard, 10× finer quadrature (gap) |" if fine else ""),
                  "|---|---|---|---|---|---|---|---|" + ("---|" if fine else "")]
        # Lists keep the suite's order of tasks and policies through the results file's sorted keys.
        for t in x["tasks"]:
            best = min(t["policies"], key=lambda m: m["J_hard_mean"])["policy"]
            for m in t["policies"]:
                p, j = m["policy"], f"{m['J_hard_mean']:.2f} ± {m['J_hard_sd']:.2f}"
                lines.append(f"| {t['task']} ({t['seeds'][0]}–{t['seeds'][1]}) | {p} | "
                             f"{f'**{j}**' if p == best else j} | "
                             f"{m['energy_mean']:.1f} | {m['m_bar_mean']:.3f} | {m['n_bar_mean']:.3f} | "
                             f"{'–' if p == 'greedy' else _wlt(m['vs_greedy'])} | {m['wall_s_per_episode']:.3f} |"
                             + (f" {m['J_hard_fine_mean']:.2f} ({_gap(m):+.2f} %) |" if fine else ""))
        worst = ", ".join(f"{t['task']} {t['oracle_worst_excess_over_greedy']:+.1e}" for t in x["tasks"])
        lines += ["", f"The oracle's worst seed against greedy (J_oracle − J_greedy, per task): {worst}; where it "
                  "ties, it replays the greedy start it was given."]
        lines += ["", _render_oracle_targets(x)]
        not_ranked = [f"`{t['task']}` ({t['why_not_ranked']})" for t in x["tasks"] if not t["ranked"]]
        if not_ranked:
            lines.append(f"Not ranked on the leaderboard: {'; '.join(not_ranked)}.")
    return "\n".join(lines)


def _render_oracle_targets(x: dict[str, Any]) -> str:
    """The oracle against greedy per task, and what the whole reference build cost, from the references."""
    by = {t["task"]: {m["policy"]: m for m in t["policies"]} for t in x["tasks"]}
    rows = []
    for task, m in by.items():
        o, g = m["oracle"], m["greedy"]
        rows.append(f"{task} {o['J_hard_mean'] / g['J_hard_mean']:.3f} × greedy (lost on {o['vs_greedy'][2]} of "
                    f"{o['episodes']} seeds, {o['wall_s_per_episode']:.1f} s an episode)")
    total = sum(m["wall_s_per_episode"] * m["episodes"] for t in by.values() for m in t.values())
    return (f"The oracle's mean J against the suite's greedy, per task: {'; '.join(rows)}. The per-episode "
            "times include nothing of the NLP's build and compile, paid once per worker and game (about 25 s at "
            "-O3 for N = 4, a few seconds at -O0 for `large`). The per-episode wall times of all reference "
            f"episodes add up to {total / 60:.0f} minutes ({total / 120:.0f} on 2 workers), measured on whatever "
            "load the machine had while they ran.")


def _render_ppo(r: dict[str, Any]) -> str:
    x = r["ppo"]
    b, a = x["bootstrap"], x["aggregates"]
    lines = [f"Summarised {r['date']} by `{r['command']}` from the shipped entry `{x['entry']}` (code "
             f"`{x['code_commit'][:10]}`: {x['description']}): every run's best model (selected on dev seeds) on "
             "each task's test seeds. J hard: mean ± sd over all runs' episodes; s = (J̄_greedy − J̄) / "
             "(J̄_greedy − J̄_oracle) with the references' means (greedy 0, oracle 1); vs greedy: episodes won / "
             "tied / lost against greedy on the same seed.", "",
             "| task (test seeds) | runs × episodes | J hard | J̄ per run (min–max) | s | s per run (min–max) | "
             "vs greedy (won/tied/lost) |", "|---|---|---|---|---|---|---|"]
    for t in x["tasks"]:
        lines.append(f"| {t['task']} ({t['seeds'][0]}–{t['seeds'][1]}) | {t['runs']} × {t['episodes'] // t['runs']} | "
                     f"{t['J_hard_mean']:.2f} ± {t['J_hard_sd']:.2f} | {min(t['run_J_hard_means']):.2f}–"
                     f"{max(t['run_J_hard_means']):.2f} | {t['score']:.3f} | {min(t['run_scores']):.3f} to "
                     f"{max(t['run_scores']):.3f} | {_wlt(t['vs_greedy'])} |")
    lines += ["", f"Over the ranked tasks (from `leaderboard.json`; 95 % stratified bootstrap over {x['ci_unit']}, "
              f"{b['reps']} replicates, seed {b['seed']}): IQM {_ci(a['IQM'])}, mean {_ci(a['mean'])}, optimality "
              f"gap {_ci(a['optimality_gap'])}, P(> greedy) {_ci(a['P(>greedy)'])}."]
    return "\n".join(lines)


def render(r: dict[str, Any]) -> dict[str, str]:
    """The docs blocks of a results dict: the heuristics tables and PPO's scores, for the sections it holds."""
    blocks = {}
    if "references" in r:
        blocks["bench_references"] = _render_heuristics(r)
    if "ppo" in r:
        blocks["bench_references_ppo"] = _render_ppo(r)
    return blocks


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sections", default=",".join(SECTIONS), help=f"comma-separated subset of {SECTIONS}")
    add_output_args(parser, "bench_references", quick="the same run (every section reads files); for CI")
    a = parser.parse_args()
    sections = parse_sections(parser, a.sections, SECTIONS)
    results: dict[str, Any] = {**provenance("bench_references.py", sys.argv[1:]), "quick": a.quick}
    if "references" in sections:
        results["references"] = summarise_references()
    if "ppo" in sections:
        results["ppo"] = summarise_ppo()
    blocks = render(results)
    print("\n\n".join(blocks.values()))
    publish("bench_references", results, blocks, a.out, a.quick)


if __name__ == "__main__":
    main()
