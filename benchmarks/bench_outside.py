"""Do the outside learners learn? BenchMARL's MAPPO and IPPO and RLlib's PPO runs of ``train.py``, read back.

Run: ``python benchmarks/bench_outside.py [--root runs/bm24] [--tasks small] [--algorithms mappo,ippo]
[--seeds 0] [--quick] [--out DIR]`` (an algorithm's own seeds: ``--algorithms mappo,mappo_lr_decay@0+100+200``;
one task's only: ``small/mappo_lr_decay@0+100+200``).

Reads the finished run directories ``ROOT/<task>/<algorithm>/seed<S>`` (trained beforehand, e.g.
``train.py --backend benchmarl --algorithm mappo --scenario small --total-timesteps 2000000 --eval-freq 100000
--references greedy --out runs/bm24/small/mappo/seed0``; ``train.py --backend rllib``'s runs under the algorithm
``rllib``; nothing is trained or played here) and reports, per
run, the dev J along training against greedy's on the same dev seeds, and the health of the action
distribution from the per-iteration diagnostics (``evaluations.json``'s ``train_returns``): its scale, the
share of saturated actions, the PPO clip fraction and KL, and whether any logged value was non-finite. An
``--algorithms`` item is an algorithm (its shipped settings) or ``<algorithm>_<recipe>`` (``train.py --recipe``,
e.g. ``mappo_lr_decay``); with several seeds of one, a second table gives each variant's means and spread over
seeds. A run whose directory is gone but which the saved results (``benchmarks/results/bench_outside.json``)
hold is taken from them, marked with the date it was read; failing that, a bare algorithm's run is read from the
model its board entry ships (``leaderboard/models/benchmarl-<algorithm>/seed<S>/<task>``, ``rllib-ppo`` for
``rllib``), whose evaluations.json is the run's own. Table: ``docs/results.md``; figure:
``docs/img/benchmarl_curves.png``. ``--quick`` (CI) reads the shipped provisional BenchMARL runs instead
(``leaderboard/models/benchmarl-<algorithm>/seed0/small``).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(HERE))

from report import add_output_args, measured, provenance, publish  # noqa: E402

FIGURE = ROOT / "docs" / "img" / "benchmarl_curves.png"
SAVED = HERE / "results" / "bench_outside.json"


def read_run(run: Path) -> dict[str, Any]:
    """One run's dev curve, greedy's dev J and its diagnostics' summary, from ``run/evaluations.json``."""
    path = run / "evaluations.json"
    if not path.is_file():
        raise SystemExit(f"--root: {run} has no evaluations.json; train it first (docs/clients.md)")
    ev = json.loads(path.read_text())
    tr = ev["train_returns"]
    finite = all(math.isfinite(v) for it in tr for v in it.values() if isinstance(v, float))
    done = run / ".done"  # the training queue's record: wall seconds and the load average at the end
    curve = [[h["timesteps"], h["J_mean"]] for h in ev["history"]]
    js = np.array([c[1] for c in curve])
    return {"curve": curve, "J_start": float(js[0]), "J_best": float(js.min()), "J_end": float(js[-1]),
            "best_at": int(curve[int(js.argmin())][0]),
            "greedy_dev_J": ev.get("references", {}).get("greedy", {}).get("J_mean"),
            "timesteps": ev["total_timesteps"], "train_seconds": ev["train_seconds"],
            "queue_record": done.read_text().strip() if done.is_file() else None,
            # RLlib's runs before 2026-12-22 logged no scale
            "scale": [[it["timesteps"], it["scale_mean"]] for it in tr if "scale_mean" in it],
            # runs of issue 19's settings logged no saturation
            "saturated_max": max((it["action_saturated_fraction"] for it in tr if "action_saturated_fraction" in it),
                                 default=None),
            # RLlib logs neither (its PPO reports no clip fraction, and its loss here has no KL term).
            "clip_fraction_last": _last(tr, "clip_fraction"), "kl_last": _last(tr, "kl_approx"), "finite": finite}


def _last(tr: list[dict[str, Any]], key: str) -> float | None:
    """The mean of ``key`` over the last 50 iterations; None when the learner did not log it."""
    values = [it[key] for it in tr[-50:] if key in it]
    return float(np.mean(values)) if values else None


def render(r: dict[str, Any]) -> str:
    """The docs table of the runs."""
    lines = [f"BenchMARL runs with the shipped settings (`benchmarl.yml`; `<algorithm>_<recipe>`: its `--recipe`) "
             f"and RLlib's PPO runs (`rllib`: `ppo.yml`'s block as RLlib maps it; its scale is the free Gaussian σ "
             f"before the clip), read from their run directories (a date: read then, from the saved results); dev J on "
             f"20 dev seeds, greedy played on the same seeds; the action scale is the policy's mean Gaussian scale "
             f"(pre-tanh) per iteration; clip fraction and KL: means over the last 50 iterations. {measured(r)}:", "",
             "| task | algorithm | seed | agent-steps | train s (load) | dev J: start → best (at) → end | greedy dev J "
             "| scale: start → end | max saturated | clip fraction, KL (end) | all finite |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for x in r["runs"]:
        load = x["queue_record"].split("load ")[-1] if x["queue_record"] else "–"
        g = f"{x['greedy_dev_J']:.1f}" if x["greedy_dev_J"] is not None else "–"
        sat = f"{x['saturated_max']:.3f}" if x["saturated_max"] is not None else "–"
        seed = f"{x['seed']} ({x['read']})" if x.get("read") else f"{x['seed']}"
        scale = f"{x['scale'][0][1]:.3f} → {x['scale'][-1][1]:.3f}" if x["scale"] else "–"
        lines.append(f"| {x['task']} | {x['algorithm']} | {seed} | {x['timesteps']:,} | "
                     f"{x['train_seconds']:.0f} ({load}) | {x['J_start']:.1f} → {x['J_best']:.1f} "
                     f"({x['best_at'] / 1e6:.1f} M) → {x['J_end']:.1f} | {g} | {scale} | {sat} | "
                     f"{_fmt(x['clip_fraction_last'], 3)}, {_fmt(x['kl_last'], 4)} | "
                     f"{'yes' if x['finite'] else 'NO'} |")
    variants = _variants(r["runs"])
    if any(len(v) > 1 for v in variants.values()):
        lines += ["", "Per variant, means ± sd over its seeds (dev J: the best evaluation and the last):", "",
                  "| task | variant | seeds | dev J best | dev J end | scale end | clip fraction (end) |",
                  "|---|---|---|---|---|---|---|"]
        for (task, alg), xs in variants.items():
            scale = _spread([x["scale"][-1][1] if x["scale"] else None for x in xs], 3)
            lines.append(f"| {task} | {alg} | {len(xs)} | {_spread([x['J_best'] for x in xs])} | "
                         f"{_spread([x['J_end'] for x in xs])} | {scale} | "
                         f"{_spread([x['clip_fraction_last'] for x in xs], 3)} |")
    lines += ["", f"Figure: `docs/img/{FIGURE.name}`."]
    return "\n".join(lines)


def _fmt(value: float | None, nd: int) -> str:
    """A logged number, or a dash where the learner did not log it."""
    return "–" if value is None else f"{value:.{nd}f}"


def _spread(values: list[float | None], nd: int = 1) -> str:
    """Mean ± sample sd (the value alone for one; a dash where the learner did not log it)."""
    if any(v is None for v in values):
        return "–"
    if len(values) == 1:
        return f"{values[0]:.{nd}f}"
    return f"{np.mean(values):.{nd}f} ± {np.std(values, ddof=1):.{nd}f}"


def _variants(runs: list[dict[str, Any]]) -> dict[tuple[str, str], list[dict[str, Any]]]:
    """The runs grouped by (task, algorithm or algorithm_recipe), in their order."""
    out: dict[tuple[str, str], list[dict[str, Any]]] = {}
    for x in runs:
        out.setdefault((x["task"], x["algorithm"]), []).append(x)
    return out


def plot(r: dict[str, Any], path: Path) -> None:
    """Per task: dev J along training against greedy's (left), the action scale (right)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    tasks = sorted({x["task"] for x in r["runs"]})
    fig, axes = plt.subplots(len(tasks), 2, figsize=(12, 4.0 * len(tasks)), dpi=120, squeeze=False)
    for (ax, bx), task in zip(axes, tasks):
        runs = [x for x in r["runs"] if x["task"] == task]
        # One colour per variant, one line style per seed of it, so that a variant's seeds read as one group.
        variants = list(dict.fromkeys(x["algorithm"] for x in runs))
        styles = ("-", "--", ":", "-.")
        for x in runs:
            cur, sc = np.array(x["curve"]), np.array(x["scale"])
            seeds = [y["seed"] for y in runs if y["algorithm"] == x["algorithm"]]
            k = seeds.index(x["seed"])
            # One legend entry per variant (its seeds differ by line style).
            label = f"{x['algorithm']} ({len(seeds)} seed{'s' * (len(seeds) > 1)})" if k == 0 else None
            look = {"color": f"C{variants.index(x['algorithm']) % 10}", "ls": styles[k % len(styles)], "lw": 1}
            ax.plot(cur[:, 0] / 1e6, cur[:, 1], marker="o", ms=2, label=label, **look)
            if len(sc):
                bx.plot(sc[:, 0] / 1e6, sc[:, 1], label=label, **look)
        # Greedy as each run's training played it (the BenchMARL and RLlib runs used different greedy settings).
        for i, g in enumerate(sorted({x["greedy_dev_J"] for x in runs if x["greedy_dev_J"] is not None})):
            ax.axhline(g, color="k", ls=("--", ":")[i % 2], lw=1, label=f"greedy ({g:.1f})")
        ax.set_title(f"{task}: dev J (20 dev seeds)", fontsize=9)
        ax.set_xlabel("agent-steps (M)")
        ax.set_ylabel("hard J (lower is better)")
        bx.set_yscale("log")
        bx.set_title(f"{task}: the policy's mean action scale", fontsize=9)
        bx.set_xlabel("agent-steps (M)")
        bx.set_ylabel("scale (BenchMARL: pre-tanh; RLlib: σ)")
        bx.legend(*ax.get_legend_handles_labels(), fontsize=7, loc="upper left", bbox_to_anchor=(1.02, 1.0))
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)


def main(argv: list[str] | None = None) -> None:
    """Entry point: read the runs, save the results, the docs block and the figure."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--root", default=str(ROOT / "runs" / "bm24"), help="folder of <task>/<algorithm>/seed<S>")
    parser.add_argument("--tasks", default="small", help="comma-separated tasks")
    parser.add_argument("--algorithms", default="mappo,ippo", help="comma-separated BenchMARL algorithms (or "
                        "rllib: RLlib's PPO), each bare (shipped settings) or <algorithm>_<recipe> (the run "
                        "directory's name), optionally with its own seeds: mappo_lr_decay@0+100+200")
    parser.add_argument("--seeds", default="0", help="comma-separated training seeds")
    add_output_args(parser, "bench_outside", "read the shipped provisional BenchMARL runs of small (CI)")
    a = parser.parse_args(argv)
    try:
        seeds = [int(s) for s in a.seeds.split(",") if s]
    except ValueError:
        parser.error(f"argument --seeds: invalid value {a.seeds!r}; accepted: comma-separated integers")
    if a.quick:
        a.tasks, seeds = "small", [0]

    def shipped(task: str, alg: str, seed: int) -> Path:
        entry = "rllib-ppo" if alg == "rllib" else f"benchmarl-{alg}"
        return ROOT / "leaderboard" / "models" / entry / f"seed{seed}" / task

    def where(task: str, alg: str, seed: int) -> Path:
        return shipped(task, alg, seed) if a.quick else Path(a.root) / task / alg / f"seed{seed}"

    saved = {} if a.quick or not SAVED.is_file() else json.loads(SAVED.read_text())
    kept = {(x["task"], x["algorithm"], x["seed"]): {**x, "read": x.get("read") or saved["date"]}
            for x in saved.get("runs", [])}
    tasks = [t for t in a.tasks.split(",") if t]
    # (task or None: every --tasks, algorithm or algorithm_recipe, its seeds: its own after "@", else --seeds)
    variants = []
    for item in (x for x in a.algorithms.split(",") if x):
        task, _, rest = item.rpartition("/")
        alg, _, own = rest.partition("@")
        if task and task not in tasks:
            parser.error(f"argument --algorithms: item {item!r} names task {task!r}; accepted: one of --tasks {tasks}")
        try:
            variants.append((task or None, alg, [int(s) for s in own.split("+")] if own else seeds))
        except ValueError:
            parser.error(f"argument --algorithms: invalid item {item!r}; accepted: [TASK/]NAME or [TASK/]NAME@S1+S2 "
                         "(integer seeds)")
    runs, seen = [], set()
    for t in tasks:
        for only, alg, alg_seeds in variants:
            for s in alg_seeds if only in (None, t) else []:
                if (t, alg, s) in seen:  # twice would count the run twice in its variant's means
                    parser.error(f"argument --algorithms: run {alg} seed {s} on {t} is named twice; accepted: each "
                                 "run once")
                seen.add((t, alg, s))
                run = where(t, alg, s)
                if not (run / "evaluations.json").is_file() and (t, alg, s) in kept:
                    print(f"{run}: gone; taken from {SAVED.name} ({kept[t, alg, s]['read']})", file=sys.stderr)
                    runs.append(kept[t, alg, s])
                    continue
                if not (run / "evaluations.json").is_file() and (shipped(t, alg, s) / "evaluations.json").is_file():
                    print(f"{run}: gone; read from {shipped(t, alg, s)}", file=sys.stderr)
                    run = shipped(t, alg, s)
                runs.append({"task": t, "algorithm": alg, "seed": s, **read_run(run)})
    if not runs:
        parser.error("--tasks, --algorithms and --seeds name no run")
    results = {**provenance("bench_outside.py", sys.argv[1:] if argv is None else argv), "runs": runs}
    print(render(results))
    if publish("bench_outside", results, render(results), a.out, a.quick) and a.out is None:
        plot(results, FIGURE)


if __name__ == "__main__":
    main()
