"""Build the leaderboard from the entries and the shipped references: LEADERBOARD.md, leaderboard.json, figures.

Everything is a function of the input files (entries, references, suite) and the fixed bootstrap
seed, so the same inputs give byte-identical outputs. Aggregates use the ranked tasks only: those on
which the oracle's mean J is at least ``rank_min_gap`` × greedy's below greedy's; the other tasks are
shown in raw J.
"""

from __future__ import annotations

import inspect
import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from baselines.evaluation.registry import policy_class
from baselines.files import atomic_path, write_atomic
from baselines.leaderboard import axis, stats
from baselines.leaderboard.bases import BASE_BOOTSTRAP, paired_gain, residual_settings_of, rule_settings, same_rule
from baselines.leaderboard.entries import EntryError, information, load_entry, reference_entry, teacher_label
from baselines.leaderboard.palette import colour
from baselines.leaderboard.references import load_references, ranking
from baselines.leaderboard.site import entries_label, find_archives, fixed, rank_order, write_site
from baselines.leaderboard.suite import DEFAULT_SUITE, Suite, load_suite

__all__ = ["BOOTSTRAP", "FIGURES", "Method", "board_folder", "build", "entry_scores", "outputs", "profile_figure",
           "reference_entry_paths", "refuse_existing", "write_reference_entries"]

# Published tables: rliable's default replicate counts; the seed is part of the output.
BOOTSTRAP = {"seed": 0, "reps": 50_000, "poi_reps": 2_000, "confidence": 0.95}
TRACKS = ("learned", "heuristic", "planner")
SHIPPED_PPO = "ppo"
_METRICS = ("J_hard", "energy", "m_bar", "n_bar")
_TRACK_STYLE = {"learned": "-", "heuristic": "--", "planner": "-."}  # the profile's lines: track by style
_README_MARKS = ("<!-- leaderboard:top -->", "<!-- /leaderboard:top -->")
_ROOT = Path(__file__).resolve().parents[2]  # the repository's root, that the project's code files are named from


@dataclass
class Method:
    """One entry's data and statistics."""

    name: str
    file: str
    entry: dict[str, Any]
    folder: Path = Path(".")  # the entry file's folder: its artefacts' paths are relative to it
    j: dict[str, np.ndarray] = field(default_factory=dict)  # task -> (runs, episodes) hard J
    seeds: dict[str, list[int]] = field(default_factory=dict)  # task -> the test seeds, in the columns' order
    parts: dict[str, dict[str, np.ndarray]] = field(default_factory=dict)  # task -> metric -> (runs, episodes)
    ranked: bool = False
    aggregates: dict[str, Any] = field(default_factory=dict)

    @property
    def track(self) -> str:
        return self.entry["method"]["track"]

    @property
    def runs(self) -> int:
        return int(self.entry["evaluation"]["runs"])

    @property
    def unit(self) -> str:
        return "runs" if self.runs > 1 else "episodes"

    @property
    def teacher(self) -> str | None:
        """What the entry was trained with (``entries.teacher_label``): "oracle-fast", "oracle-fast (small)", "none"."""
        return teacher_label(self.entry["training"])

    @property
    def status(self) -> str:
        ev, m = self.entry["evaluation"], self.entry["method"]
        flags = [f for f, on in (("reference", m.get("reference", False)), ("partial", ev["partial"]),
                                 ("provisional", ev["provisional"])) if on]
        return ", ".join(flags) or "self-reported"


def _method(path: Path, suite_name: str) -> Method:
    entry = load_entry(path, suite_name)
    m = Method(entry["method"]["name"], path.name, entry, path.parent)
    for task in entry["evaluation"]["tasks"]:
        recs = sorted((e for e in entry["episodes"] if e["task"] == task), key=lambda e: (e["run"], e["seed"]))
        m.parts[task] = {k: np.array([e[k] for e in recs], dtype=float).reshape(m.runs, -1) for k in _METRICS}
        m.j[task] = m.parts[task]["J_hard"]
        m.seeds[task] = [e["seed"] for e in recs if e["run"] == recs[0]["run"]]
    return m


def _base_of(settings: dict[str, Any], heuristics: list[Method], task: str) -> Method | None:
    """The heuristic entry that plays a residual's base rule on ``task`` (observation-only entries first)."""
    for h in sorted(heuristics, key=lambda h: (h.entry["method"]["uses_privileged_info"], h.name)):
        meth = h.entry["method"]
        if task in h.j and h.runs == 1:
            rule = rule_settings(meth["policy"], {**meth["policy_kwargs"], **meth.get("task_kwargs", {}).get(task, {})})
            if rule is not None and same_rule(settings, rule):
                return h
    return None


def _base_gains(methods: list[Method]) -> None:
    """Each residual learned entry's base per task and its paired gain over it (``bases``), in its aggregates."""
    heuristics = [h for h in methods if h.track == "heuristic"]
    for m in methods:
        if m.track != "learned":
            continue
        out = {}
        for t in m.j:
            settings = residual_settings_of(m.entry, m.folder, t)
            if settings is None:
                continue
            base = _base_of(settings, heuristics, t)
            row: dict[str, Any] = {"settings": settings, "base": base.name if base else None}
            if base is not None and base.seeds[t] == m.seeds[t]:
                gain = paired_gain(m.j[t], base.j[t][0])
                row.update({"J_hard_mean": _r(m.j[t].mean()), "base_J_hard_mean": _r(base.j[t].mean()),
                            "delta": _r(gain["delta"]), "ci": [_r(gain["ci"][0]), _r(gain["ci"][1])],
                            "seeds": gain["seeds"]})
            out[t] = row
        if out:
            m.aggregates["base"] = out
    _against_rule(methods, heuristics)


def _against_rule(methods: list[Method], heuristics: list[Method]) -> None:
    """Each learned entry's paired ΔJ per task against the best observation-only heuristic there (``vs_rule``)."""
    for m in methods:
        if m.track != "learned":
            continue
        out = {}
        for t in m.j:
            rules = [h for h in heuristics if t in h.j and h.runs == 1 and h.seeds[t] == m.seeds[t]
                     and not h.entry["method"]["uses_privileged_info"]]
            if not rules:
                continue
            best = min(rules, key=lambda h: (h.j[t].mean(), h.name))
            gain = paired_gain(m.j[t], best.j[t][0])
            out[t] = {"rule": best.name, "J_hard_mean": _r(m.j[t].mean()), "rule_J_hard_mean": _r(best.j[t].mean()),
                      "delta": _r(gain["delta"]), "ci": [_r(gain["ci"][0]), _r(gain["ci"][1])], "seeds": gain["seeds"]}
        if out:
            m.aggregates["vs_rule"] = out


def _units(m: Method, tasks: list[str], means: dict[str, dict[str, float]], anchors: tuple[str, str]) -> list:
    """Per ranked task, the method's score units: run means (several runs) or episodes (one run)."""
    out = []
    for t in tasks:
        s = stats.normalised(m.j[t], means[t][anchors[0]], means[t][anchors[1]])
        out.append(s.mean(axis=1) if m.runs > 1 else s[0])
    return out


def _run_scores(m: Method, tasks: list[str], means: dict[str, dict[str, float]], anchors: tuple[str, str]) -> list:
    return [stats.normalised(m.j[t].mean(axis=1), means[t][anchors[0]], means[t][anchors[1]]) for t in tasks]


def _r(x: float, nd: int = 6) -> float:
    """Rounded for the tables and JSON, so last-bit differences between BLAS builds do not show."""
    return float(round(float(x), nd))


def _analyse(methods: list[Method], suite: Suite, means: dict, ranked: list[str]) -> None:
    boot = BOOTSTRAP
    by_name = {m.name: m for m in methods}
    for m in methods:  # every method's coverage first: the comparisons below read the others'
        m.ranked = all(t in m.j for t in ranked)
    for m in methods:
        per_task = {}
        for t in m.j:
            s = stats.normalised(m.j[t], means[t][suite.anchors[0]], means[t][suite.anchors[1]])
            per_task[t] = {"score": _r(s.mean()), **{f"{k}_mean": _r(v.mean()) for k, v in m.parts[t].items()},
                           "J_hard_sd": _r(m.j[t].std(ddof=1)), "episodes": int(m.j[t].size),
                           "ranked": t in ranked}
        m.aggregates = {"per_task": per_task}
    _base_gains(methods)
    for m in methods:
        if not m.ranked:
            continue
        point, ci = stats.interval_estimates(_units(m, ranked, means, suite.anchors), boot["reps"], boot["seed"])
        m.aggregates.update({name: {"point": _r(point[i]), "ci": [_r(ci[0, i]), _r(ci[1, i])]}
                             for i, name in enumerate(stats.AGGREGATES)})
        m.aggregates["ci_unit"] = m.unit
        for other in (suite.anchors[0], SHIPPED_PPO):
            if other in by_name and by_name[other].ranked and other != m.name:
                x = _run_scores(m, ranked, means, suite.anchors)
                y = _run_scores(by_name[other], ranked, means, suite.anchors)
                if m.runs == 1 and by_name[other].runs == 1:  # one task mean each: nothing to resample
                    m.aggregates[f"P(>{other})"] = {"point": _r(stats.probability_of_improvement(x, y)), "ci": None}
                    continue
                p, pci = stats.poi_interval(x, y, boot["poi_reps"], boot["seed"])
                m.aggregates[f"P(>{other})"] = {"point": _r(p), "ci": [_r(pci[0]), _r(pci[1])]}


def _fmt(agg: dict[str, Any] | None, nd: int = 3) -> str:
    if not agg:
        return "–"
    if agg["ci"] is None:
        return fixed(agg["point"], nd)
    lo, hi = agg["ci"]
    return f"{fixed(agg['point'], nd)} [{fixed(lo, nd)}, {fixed(hi, nd)}]"


def _markdown(suite: Suite, methods: list[Method], means: dict, ranked: list[str], unranked: dict[str, str],
              figures: str = "figures") -> str:
    boot = BOOTSTRAP
    seeds = ", ".join(f"{t} {suite.task(t).test.first}–{suite.task(t).test.last}" for t in suite.tasks)
    lines = [
        f"# Leaderboard: {suite.name}",
        "",
        "Generated by `python evaluate.py --build-leaderboard` from `leaderboard/entries/` and the suite's shipped",
        f"references; do not edit. Suite `{suite.name}` (sha256 `{suite.sha256[:16]}…`, env v{suite.env_version}).",
        "",
        "**Score** (plain number, not ×100): per task s = (J̄_greedy − J̄) / (J̄_greedy − J̄_oracle), hard J",
        "(eq. 10, lower is better), means over the task's **test seeds** "
        f"({seeds}); greedy = 0, oracle = 1, above 1 allowed.",
        f"**Ranked tasks** (in the aggregates): {', '.join(ranked)}.",
    ]
    for t, why in unranked.items():
        lines.append(f"**Not ranked**: `{t}`, shown in raw J only: {why}.")
    lines += [
        "",
        f"Aggregates over the ranked tasks: IQM, mean and optimality gap (γ = 1) with "
        f"{100 * boot['confidence']:.0f} % stratified",
        f"percentile bootstrap intervals ({boot['reps']} replicates, seed {boot['seed']}; rliable's bootstrap "
        "for runs × tasks, the same resampling per task for episodes). **CI unit** says what is resampled: training",
        "runs (learned methods, each run's mean score per task) or episodes (one-run policies). P(>X): probability",
        f"of improvement over X, per task the Mann–Whitney statistic of run scores, averaged ({boot['poi_reps']} "
        "replicates); between two one-run policies it compares task means and has no interval.",
        "",
    ]
    for track in TRACKS:
        rows = sorted((m for m in methods if m.track == track and m.ranked),
                      key=lambda m: (-m.aggregates["IQM"]["point"], m.name))
        if not rows:
            continue
        lines += [f"## Track: {track}", "",
                  "| rank | method | IQM [95 % CI] | mean [95 % CI] | optimality gap [95 % CI] | P(>greedy) | P(>ppo) "
                  "| CI unit | runs × episodes | information | teacher | status | commit |",
                  "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
        for k, m in enumerate(rows, 1):
            a = m.aggregates
            eps = sum(a["per_task"][t]["episodes"] for t in ranked) // m.runs
            lines.append(f"| {k} | {m.name} | {_fmt(a['IQM'])} | {_fmt(a['mean'])} | {_fmt(a['optimality_gap'])} | "
                         f"{_fmt(a.get('P(>greedy)'), 2)} | {_fmt(a.get('P(>ppo)'), 2)} | {a['ci_unit']} | "
                         f"{m.runs} × {eps} | {information(m.entry['method'])} | "
                         f"{m.teacher or '–'} | {m.status} | `{m.entry['method']['code_commit'][:10]}` |")
        lines.append("")
    lines += _over_base(methods)
    lines += _vs_rule(methods)
    partial = [m for m in methods if not m.ranked]
    if partial:
        lines += ["## Partial entries (not ranked)", "", "| method | track | tasks |", "|---|---|---|"]
        lines += [f"| {m.name} | {m.track} | {', '.join(m.j)} |" for m in partial]
        lines.append("")
    lines += _by_library(suite, methods)
    lines += ["## Per task", "",
              "Score s (means over all runs' test episodes), raw hard J̄ ± sd over episodes, energy E (W·h), "
              "mean missed targets m̄ and detections n̄.", ""]
    for t in suite.tasks:
        tag = "ranked" if t in ranked else "not ranked: raw J only"
        lines += [f"### {t} ({tag}; test seeds {suite.task(t).test.first}–{suite.task(t).test.last})", "",
                  "| method | track | s | J̄ ± sd | E | m̄ | n̄ |", "|---|---|---|---|---|---|---|"]
        rows = sorted((m for m in methods if t in m.j),
                      key=lambda m: (m.aggregates["per_task"][t]["J_hard_mean"], m.name))
        for m in rows:
            p = m.aggregates["per_task"][t]
            score = fixed(p["score"]) if t in ranked else "–"
            lines.append(f"| {m.name} | {m.track} | {score} | {p['J_hard_mean']:.2f} ± {p['J_hard_sd']:.2f} | "
                         f"{p['energy_mean']:.2f} | {p['m_bar_mean']:.3f} | {p['n_bar_mean']:.3f} |")
        lines.append("")
    lines += ["## Figures", "", f"![Interval estimates]({figures}/interval_estimates.png)", "",
              f"![Performance profile]({figures}/performance_profile.png)", "",
              f"![Per-task J]({figures}/per_task_J.png)", ""]
    return "\n".join(lines)


def _over_base(methods: list[Method]) -> list[str]:
    """The learned entries that keep a hand-written base: per task the base and the paired gain over it."""
    rows = [(m, t, b) for m in sorted(methods, key=lambda m: m.name) for t, b in m.aggregates.get("base", {}).items()]
    if not rows:
        return []
    lines = ["## Learned entries over a hand-written base", "",
             "A residual entry's network outputs a correction to a hand-written rule (its base): an output of 0 plays",
             "the base. ΔJ is what learning adds: the entry's J (mean over its runs) minus the base's, paired on each",
             f"test seed, mean over seeds with a {100 * BASE_BOOTSTRAP['confidence']:.0f} % percentile bootstrap "
             f"interval over seeds ({BASE_BOOTSTRAP['reps']} replicates, seed {BASE_BOOTSTRAP['seed']}); negative: "
             "the entry is better. An interval that holds 0 is no measurable gain.", "",
             "| method | task | base | J̄ | base J̄ | ΔJ [95 % CI] | seeds |", "|---|---|---|---|---|---|---|"]
    for m, t, b in rows:
        if "delta" not in b:
            lines.append(f"| {m.name} | {t} | {b['base'] or 'no board entry plays its rule'} | – | – | – | – |")
            continue
        lo, hi = b["ci"]
        lines.append(f"| {m.name} | {t} | {b['base']} | {b['J_hard_mean']:.2f} | {b['base_J_hard_mean']:.2f} | "
                     f"{b['delta']:+.2f} [{lo:+.2f}, {hi:+.2f}] | {b['seeds']} |")
    return [*lines, ""]


def _vs_rule(methods: list[Method]) -> list[str]:
    """Every learned entry against the best observation-only hand-written rule of each task, paired by seed."""
    learned = sorted((m for m in methods if m.aggregates.get("vs_rule")), key=lambda m: m.name)
    if not learned:
        return []
    tasks = list(dict.fromkeys(t for m in learned for t in m.aggregates["vs_rule"]))
    rule = {t: next(m.aggregates["vs_rule"][t]["rule"] for m in learned if t in m.aggregates["vs_rule"]) for t in tasks}
    lines = ["## Learned entries against the best rule on observations", "",
             "Per task, ΔJ: the learned entry's J (mean over its runs) minus that of the best heuristic entry reading",
             "observations only (lowest J̄ on the task, named in the header), paired on each test seed; mean over",
             "seeds with a 95 % percentile bootstrap interval over seeds; negative: the learned entry is better. Below",
             "0 with its whole interval is a measurable gain over the best hand-written rule on the same inputs.", "",
             "| method | " + " | ".join(f"{t} (vs {rule[t]})" for t in tasks) + " |", "|---|" + "---|" * len(tasks)]
    for m in learned:
        cells = []
        for t in tasks:
            b = m.aggregates["vs_rule"].get(t)
            cells.append("–" if b is None else f"{b['delta']:+.2f} [{b['ci'][0]:+.2f}, {b['ci'][1]:+.2f}]")
        lines.append(f"| {m.name} | " + " | ".join(cells) + " |")
    return [*lines, ""]


def _by_library(suite: Suite, methods: list[Method]) -> list[str]:
    """The learned entries grouped by training library: per task the agent-steps and wall time of one run."""
    learned = sorted((m for m in methods if m.track == "learned" and m.entry["training"]),
                     key=lambda m: (m.entry["training"].get("framework", ""), m.name))
    if not learned:
        return []
    lines = ["## Learned entries by library", "",
             "As each entry's training block records it: per task the agent-steps of one run, and its wall time in",
             "minutes (mean over the runs [min–max]) on the entry's hardware, under whatever else that machine ran;",
             "\"–\": not entered on that task.", "",
             "| library | method | algorithm | versions | teacher | runs | " + " | ".join(suite.tasks) + " |",
             "|---|---|---|---|---|---|" + "---|" * len(suite.tasks)]
    for m in learned:
        tr = m.entry["training"]
        versions = ", ".join(f"{k} {v}" for k, v in sorted(tr.get("framework_versions", {}).items())
                             if k != "python")
        cells = []
        for t in suite.tasks:
            walls = [w["seconds"] / 60 for w in tr.get("wall_time_s_per_run", []) if w["task"] == t]
            steps = tr.get("agent_steps_per_run", {}).get(t)
            if t not in m.j or steps is None:
                cells.append("–")
                continue
            spread = f" [{min(walls):.1f}–{max(walls):.1f}]" if len(walls) > 1 else ""
            cells.append(f"{steps:,}, " + (f"{np.mean(walls):.1f} min{spread}" if walls else "time not recorded"))
        lines.append(f"| {tr.get('framework', '–')} | {m.name} | {tr.get('algorithm', '–')} | {versions} | "
                     f"{m.teacher} | {m.runs} | " + " | ".join(cells) + " |")
    return [*lines, ""]


def _top_rows(methods: list[Method]) -> str:
    rows = sorted((m for m in methods if m.ranked), key=lambda m: (-m.aggregates["IQM"]["point"], m.name))
    out = ["| method | track | information | IQM [95 % CI] | CI unit |", "|---|---|---|---|---|"]
    out += [f"| {m.name} | {m.track} | {information(m.entry['method'])} | "
            f"{_fmt(m.aggregates['IQM'])} | {m.aggregates['ci_unit']} |" for m in rows]
    return "\n".join(out)


def _figures(methods: list[Method], suite: Suite, means: dict, ranked: list[str], out: Path,
             payload: dict[str, Any]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import matplotlib.ticker

    out.mkdir(parents=True, exist_ok=True)
    save = {"metadata": {"Software": None}, "dpi": 120}
    agg = sorted((m for m in methods if m.ranked), key=lambda m: m.aggregates["IQM"]["point"])
    colors = {m.name: colour(m.name, m.track) for m in methods}
    fig, axes = plt.subplots(1, 3, figsize=(11, 0.45 * len(agg) + 1.4), sharey=True)
    for ax, name in zip(axes, stats.AGGREGATES):
        lo, hi = axis.window(name, [v for m in agg for v in (m.aggregates[name]["point"], *m.aggregates[name]["ci"])])
        ax.set_xscale("function", functions=(axis.squash, axis.unsquash))
        for b0, b1 in ((lo, -axis.LINEAR), (axis.LINEAR, hi)):  # the logarithmic parts, shaded
            if b0 < b1:
                ax.axvspan(b0, b1, color="0.95", lw=0, zorder=0)
        for y, m in enumerate(agg):
            a = m.aggregates[name]
            ax.plot(a["ci"], [y, y], lw=7, color=colors[m.name], alpha=0.75, solid_capstyle="butt")
            # A square of the bar's height under the point: an interval narrower than it shows as the square (its
            # colour, never a bare tick); the point a black tick on it.
            ax.plot([a["point"]], [y], "s", ms=7, mfc=colors[m.name], mew=0, alpha=0.75)
            ax.plot([a["point"]], [y], "|", ms=11, mew=1.5, color="k")
            if axis.far(a["point"]):  # hard to read off the logarithmic part: the value beside it, inwards
                inwards = a["point"] < 0
                ax.annotate(axis.label(a["point"], a["ci"]), (a["ci"][1] if inwards else a["ci"][0], y),
                            xytext=(5 if inwards else -5, 0), textcoords="offset points",
                            ha="left" if inwards else "right", va="center", fontsize=7)
        ax.set_xlim(lo, hi)
        ticks = axis.ticks(lo, hi)
        ax.set_xticks(ticks, [axis.tick_label(t) for t in ticks])
        ax.xaxis.set_minor_locator(matplotlib.ticker.NullLocator())
        ax.set_title(name.replace("_", " "), fontsize=10)
        ax.axvline(0 if name != "optimality_gap" else 1, color="0.7", lw=0.8, ls=":")
        ax.grid(axis="x", alpha=0.3)
        ax.set_xlabel("oracle-normalised score")
    axes[0].set_yticks(range(len(agg)), [f"{m.name} ({m.unit})" for m in agg])
    fig.suptitle(f"{suite.name}: 95 % bootstrap intervals over ranked tasks ({', '.join(ranked)}), at least a square "
                 "wide; black tick: the estimate;\nshaded: the axis is logarithmic beyond "
                 f"±{axis.tick_label(axis.LINEAR)}", fontsize=10)
    fig.tight_layout()
    with atomic_path(out / "interval_estimates.png") as tmp:
        fig.savefig(tmp, bbox_inches="tight", pad_inches=0.1, **save)
    plt.close(fig)

    fig = profile_figure(payload)
    with atomic_path(out / "performance_profile.png") as tmp:
        fig.savefig(tmp, bbox_inches="tight", pad_inches=0.1, **save)
    plt.close(fig)

    # Raw J spans a decade and more (the oracle near 50, random near 500 to 1900): a logarithmic axis (axis.log_bounds),
    # so that the best entries are not squeezed into the first bar's width. Each entry: its mean, and ± sd as a line.
    tasks = list(suite.tasks)
    cols = 2
    nrows = -(-len(tasks) // cols)
    fig, axes = plt.subplots(nrows, cols, figsize=(11, nrows * (0.3 * len(methods) + 1.3)), squeeze=False)
    for ax in axes.flat[len(tasks):]:
        ax.set_visible(False)
    for ax, t in zip(axes.flat, tasks):
        rows = sorted((m for m in methods if t in m.j), key=lambda m: -m.aggregates["per_task"][t]["J_hard_mean"])
        ps = [m.aggregates["per_task"][t] for m in rows]
        lo, hi = axis.log_bounds(min(p["J_hard_mean"] for p in ps) / 1.25,
                                 max(p["J_hard_mean"] + p["J_hard_sd"] for p in ps))
        for y, (m, p) in enumerate(zip(rows, ps)):
            ax.plot([max(p["J_hard_mean"] - p["J_hard_sd"], lo), p["J_hard_mean"] + p["J_hard_sd"]], [y, y],
                    color="0.35", lw=1.0)
            ax.plot([p["J_hard_mean"]], [y], "o", ms=6, mfc=colors[m.name], mec="k", mew=0.6)
        ax.set_xscale("log")
        ax.set_xlim(lo, hi)
        ticks = axis.log_ticks(lo, hi)
        ax.set_xticks(ticks, [f"{v:g}" for v in ticks])
        ax.xaxis.set_minor_locator(matplotlib.ticker.NullLocator())
        ax.set_yticks(range(len(rows)), [m.name for m in rows], fontsize=8)
        ax.set_ylim(-0.7, len(rows) - 0.3)
        for ref, ls in ((suite.anchors[0], "--"), (suite.anchors[1], ":")):
            ax.axvline(means[t][ref], color="k", ls=ls, lw=0.8)
        ax.set_title(f"{t} ({'ranked' if t in ranked else 'not ranked'})", fontsize=10)
        ax.set_xlabel("hard J (log scale)")
        ax.grid(axis="x", alpha=0.3)
    fig.suptitle("Raw J per task: mean (dot) ± sd (line) over test episodes (dashed: greedy, dotted: oracle)",
                 fontsize=10)
    fig.tight_layout()
    with atomic_path(out / "per_task_J.png") as tmp:
        fig.savefig(tmp, bbox_inches="tight", pad_inches=0.1, **save)
    plt.close(fig)


def profile_figure(payload: dict[str, Any]) -> Any:
    """The performance profile of the ranked entries of ``payload`` (leaderboard.json's content), a matplotlib figure.

    One line per entry, in the board's order (``site.rank_order``: the legend reads as the table), styled by
    track; each curve pools the episodes of every run (so the curves compare like with like), each task weighted
    equally; τ runs from −1 to the best episode's score, so that every curve, the oracle's too, ends at 0.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    zero, one, means, ranked = (payload["score"]["zero"], payload["score"]["one"], payload["reference_means"],
                                payload["ranked_tasks"])
    rows = [m for m in rank_order(payload["methods"]) if m["ranked"]]
    episodes = {m["name"]: [stats.normalised([r["J_hard"] for r in payload["episodes"]["entries"][m["name"]]
                                              if r["task"] == t], means[t][zero], means[t][one]) for t in ranked]
                for m in rows}
    top = max(float(e.max()) for eps in episodes.values() for e in eps)
    taus = np.linspace(-1.0, np.ceil(top * 10) / 10, 201)
    fig, ax = plt.subplots(figsize=(7.2, 4.6))
    for m in rows:
        ax.plot(taus, stats.performance_profile(episodes[m["name"]], taus), color=colour(m["name"], m["track"]),
                ls=_TRACK_STYLE.get(m["track"], ":"), lw=1.6,
                label=f"{m['name']} ({m['runs']} run{'s' if m['runs'] > 1 else ''})")
    ax.set_xlim(taus[0], taus[-1])
    ax.set_xlabel(f"{one}-normalised score τ of an episode")
    ax.set_ylabel("fraction of test episodes with score > τ")
    ax.set_title(f"Performance profile, ranked tasks of {payload['suite']} (line style: track)", fontsize=10)
    ax.legend(fontsize=8, loc="center left", bbox_to_anchor=(1.0, 0.5))
    ax.grid(alpha=0.3)
    fig.tight_layout()
    return fig


FIGURES = ("interval_estimates.png", "performance_profile.png", "per_task_J.png")


def reference_entry_paths(entries_dir: str | Path, suite_name: str = DEFAULT_SUITE) -> list[Path]:
    """The files ``write_reference_entries`` writes: one per reference policy of the suite."""
    return [Path(entries_dir) / f"{policy}.json" for policy in load_suite(suite_name).references]


def board_folder(out: str | Path) -> Path:
    """Where ``build`` writes ``figures/`` and ``site/`` for the board in ``out``.

    ``out/leaderboard`` when ``out`` is a checkout's root (it holds evaluate.py; the root keeps only
    LEADERBOARD.md and leaderboard.json, beside the README), else ``out`` itself (an archived suite's
    folder, ``leaderboard/<suite>/``, or any other).
    """
    out = Path(out)
    return out / "leaderboard" if (out / "evaluate.py").is_file() else out


def outputs(out: str | Path, board: str | Path | None = None) -> list[Path]:
    """The files ``build`` writes in ``out`` and ``board`` (default ``board_folder(out)``), the README's block aside."""
    out = Path(out)
    board = board_folder(out) if board is None else Path(board)
    return [out / "LEADERBOARD.md", out / "leaderboard.json", *(board / "figures" / f for f in FIGURES),
            board / "site" / "index.html"]


def refuse_existing(paths: list[Path], overwrite: bool) -> None:
    """FileExistsError naming the first of ``paths`` that exists, unless ``overwrite``."""
    existing = [p for p in paths if p.exists()]
    if existing and not overwrite:
        raise FileExistsError(f"{existing[0]} exists ({len(existing)} of the {len(paths)} files to write); "
                              "accepted: a new location, or overwrite=True (--overwrite)")


def entry_scores(path: str | Path, suite_name: str = DEFAULT_SUITE) -> tuple[dict[str, Any], list[str]]:
    """The scores of the entry file ``path`` alone, as its row of leaderboard.json would hold them.

    Returns:
        (the row's aggregates: per_task and, when ranked, IQM / mean / optimality_gap with intervals and ci_unit;
        the ranked tasks). P(>X) needs the other entries and is left out.
    """
    suite = load_suite(suite_name)
    m = _method(Path(path), suite.name)
    means, ranked, _ = ranking(suite, load_references(suite))
    _analyse([m], suite, means, ranked)
    return {"name": m.name, "track": m.track, "ranked": m.ranked, **m.aggregates}, ranked


def write_reference_entries(entries_dir: str | Path, suite_name: str = DEFAULT_SUITE,
                            overwrite: bool = False) -> list[Path]:
    """Write one entry file per suite reference policy from the shipped references (atomically).

    Raises:
        FileExistsError: an entry file exists and not ``overwrite``.
    """
    suite = load_suite(suite_name)
    refs = load_references(suite)
    paths = reference_entry_paths(entries_dir, suite_name)
    refuse_existing(paths, overwrite)
    for policy, path in zip(suite.references, paths):
        entry = reference_entry(suite, policy, refs["policies"][policy], refs["versions"])
        write_atomic(path, json.dumps(entry, indent=1, sort_keys=True) + "\n")
    return paths


def build(entries_dir: str | Path, out: str | Path, readme: str | Path | None = None,
          suite_name: str = DEFAULT_SUITE, overwrite: bool = False, board: str | Path | None = None) -> dict[str, Any]:
    """Write ``LEADERBOARD.md`` and ``leaderboard.json`` in ``out``, ``figures/*.png`` and ``site/`` in ``board``.

    Args:
        entries_dir: folder of entry files (``*.json``); every one is validated first (``load_entry``,
            which re-derives every rank-deciding field), and must be made on ``suite_name``.
        out: output folder.
        readme: a README whose ``<!-- leaderboard:top -->`` block gets the ranked rows, or None.
        suite_name: the suite.
        overwrite: replace existing output files; otherwise FileExistsError before anything is written.
        board: the folder of ``figures/`` and ``site/``; default ``board_folder(out)`` (``out/leaderboard`` at a
            checkout's root, else ``out``).

    Returns:
        The leaderboard.json payload.
    """
    out = Path(out)
    board = board_folder(out) if board is None else Path(board)
    refuse_existing(outputs(out, board), overwrite)
    suite = load_suite(suite_name)
    refs = load_references(suite)
    files = sorted(Path(entries_dir).glob("*.json"))
    if not files:
        raise EntryError(f"no entry files (*.json) in {entries_dir}")
    methods = [_method(p, suite.name) for p in files]
    names = [m.name for m in methods]
    if len(set(names)) != len(names):
        raise EntryError(f"method names must be unique across {entries_dir}: {sorted(names)}")
    means, ranked, unranked = ranking(suite, refs)
    _analyse(methods, suite, means, ranked)
    out.mkdir(parents=True, exist_ok=True)
    payload = {
        "suite": suite.name, "suite_sha256": suite.sha256, "env_version": suite.env_version,
        "score": suite.raw["score"], "bootstrap": BOOTSTRAP, "ranked_tasks": ranked, "unranked_tasks": unranked,
        "test_seeds": {t: [suite.task(t).test.first, suite.task(t).test.last] for t in suite.tasks},
        "reference_means": {t: {p: _r(v) for p, v in d.items()} for t, d in means.items()},
        "task_definitions": {t: _task_definition(suite, t) for t in suite.tasks},
        "methods": [{"name": m.name, "file": m.file, "track": m.track, "status": m.status, "runs": m.runs,
                     "ranked": m.ranked, "teacher": m.teacher, "method": m.entry["method"],
                     "training": m.entry["training"], "training_curves": _training_curves(m, Path(entries_dir)),
                     "code_file": _code_file(m.entry["method"]),
                     "evaluation": m.entry["evaluation"], "artefacts": m.entry["artefacts"], **m.aggregates}
                    for m in methods],
        "episodes": {"entries": {m.name: m.entry["episodes"] for m in methods},
                     "references": refs["policies"]},
    }
    write_atomic(out / "leaderboard.json", json.dumps(payload, indent=1, sort_keys=True) + "\n")
    figures = board / "figures"
    write_atomic(out / "LEADERBOARD.md", _markdown(suite, methods, means, ranked, unranked,
                                                   Path(os.path.relpath(figures, out)).as_posix()))
    _figures(methods, suite, means, ranked, figures, payload)
    if readme is not None:
        _update_readme(Path(readme), _top_rows(methods))
    # Older suites' boards sit beside the entries folder (leaderboard/<suite>/leaderboard.json).
    write_site(payload, board / "site", find_archives(Path(entries_dir).resolve().parent, suite.name),
               entries=entries_label(entries_dir, out), figures=figures)
    return payload


# The game's fields a reader needs to tell the tasks apart (the suite file pins every field).
_GAME_FIELDS = ("n_agents", "n_targets", "n_observers", "workspace_size", "t0", "tf", "dt", "max_speed",
                "agent_range", "observer_range", "target_model", "initial_positions", "w_energy", "w_missed",
                "w_detect")


def _task_definition(suite: Suite, task: str) -> dict[str, Any]:
    """What the site shows of a task's game: the suite's description, start and the main ``PEConfig`` fields."""
    raw = suite.raw["tasks"][task]
    return {"description": raw["description"], "start": raw["start"],
            "config": {k: raw["config"][k] for k in _GAME_FIELDS if k in raw["config"]}}


def _code_file(method: dict[str, Any]) -> str | None:
    """The source file of a project policy's class, from the repository's root; None for an outside policy (its
    code is ``method.code``)."""
    if method.get("code"):
        return None
    cls = policy_class(method["policy"])
    return Path(inspect.getsourcefile(cls)).resolve().relative_to(_ROOT).as_posix()


def _training_curves(m: Method, entries_dir: Path) -> dict[str, list[list[list[float]]]]:
    """Per task, each run's dev-seed evaluations during training as [agent-steps, mean J] pairs, read from the
    ``evaluations.json`` that train.py writes in a model folder (hashed with the artefacts); {} without one."""
    curves: dict[str, list[list[list[float]]]] = {}
    for art in sorted(m.entry["artefacts"], key=lambda a: (a["run"], a["task"] or "")):
        if "evaluations.json" not in art["sha256"]:
            continue
        ev = json.loads((entries_dir / art["path"] / "evaluations.json").read_text())
        for task in [art["task"]] if art["task"] else list(m.j):
            curves.setdefault(task, []).append([[int(h["timesteps"]), _r(h["J_mean"], 3)] for h in ev["history"]])
    return curves


def _update_readme(path: Path, table: str) -> None:
    text = path.read_text()
    start, end = _README_MARKS
    if start not in text or end not in text:
        raise EntryError(f"{path} has no {start} … {end} block for the leaderboard's top rows")
    head, rest = text.split(start, 1)
    _, tail = rest.split(end, 1)
    write_atomic(path, f"{head}{start}\n{table}\n{end}{tail}")
