"""Every script in benchmarks/ runs its --quick mode into a temporary folder, so none can rot unnoticed.

Each script runs in a subprocess with its output directory in pytest's tmp dir (never the repo's
``benchmarks/results/``), and its results JSON must hold the expected sections with finite numbers.
Quick numbers are a smoke test: nothing here asserts a speed.
"""

from __future__ import annotations

import hashlib
import json
import math
import re
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

ROOT = Path(__file__).resolve().parents[1]
BENCH = ROOT / "benchmarks"


def _run(script: str, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(BENCH / script), *args], cwd=ROOT, capture_output=True, text=True,
                          timeout=600, check=False)


def _numbers(x: Any) -> list[float]:
    """Every number in a JSON value (bools are flags, not measurements)."""
    if isinstance(x, bool):
        return []
    if isinstance(x, (int, float)):
        return [float(x)]
    if isinstance(x, dict):
        return [n for v in x.values() for n in _numbers(v)]
    if isinstance(x, list):
        return [n for v in x for n in _numbers(v)]
    return []


def _assert_finite(x: Any) -> None:
    nums = _numbers(x)
    assert nums, f"no numbers in {x!r}"
    assert all(math.isfinite(n) for n in nums), x


def _repo_results() -> dict[str, str]:
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted((BENCH / "results").glob("*.json"))}


def _check_env(r: dict) -> None:
    assert set(r["runs"]) == {"glibc defaults", "tuned malloc"} and r["peer"] in r["cases"]
    for run in r["runs"].values():
        assert all(run[c] > 0 for c in r["cases"]) and run["peak_mb"] > 0
        # Quick: the torch/numpy sweep at B = 16 and 1024; a GPU column only where torch sees a CUDA device.
        columns = {"numpy", "torch float64 CPU", "torch float32 CPU"}
        columns |= {"torch float64 GPU", "torch float32 GPU"} if r["gpu"] is None else set()
        assert set(run["sweep"]) == {"16", "1024"} and all(set(row) == columns for row in run["sweep"].values())
        assert all(v > 0 for row in run["sweep"].values() for v in row.values())
    assert r["versions"]["mpe2"] and r["versions"]["torch"]
    assert r["gpu"] is None or r["gpu"].startswith("skipped: no CUDA device")


def _check_train(r: dict) -> None:
    # ours plain, the shipped recipe, the mappo recipe, and the SuperSuit + MPE2 peer
    assert len(r["agent_steps_per_s"]) == 4 and all(v > 0 for v in r["agent_steps_per_s"].values())
    assert len(r["ratio_to_peer"]) == 3


def _check_oracle(r: dict) -> None:
    assert len(r["paper"]) == 3 and len(r["ivp"]) == 1 and len(r["random"]["rows"]) == 1
    assert [row["n"] for row in r["scaling"]] == [2]
    assert all(row["J_hard"] > 0 for row in r["paper"] + r["ivp"] + r["scaling"])


def _check_oracle_fast(r: dict) -> None:
    assert r["workers"]["same_plan"] and r["random"]["n"] == 2 and len(r["large"]["rows"]) == 1
    assert r["random"]["max_planned_gap"] < 1e-3 * r["random"]["fast_mean"]


def _check_seeds(r: dict) -> None:
    assert r["scenario"] == "small" and [e["seed"] for e in r["episodes"]] == [20000, 20001]
    assert all(e["J_hard"] > 0 for e in r["episodes"])


def _check_score(r: dict) -> None:
    assert set(r["J_hard"]) == {"ppo", "greedy", "oracle"}
    assert all(len(v["episodes"]) == 4 for v in r["J_hard"].values())
    assert r["score"]["episodes"] + r["score"]["skipped"] == 4


def _check_recipes(r: dict) -> None:
    assert list(r["recipes"]) == ["baseline", "mappo"] and r["task"] == "small"
    for rec in r["recipes"].values():
        assert len(rec["runs"]) == 1 and rec["runs"][0]["curve"][0][0] == 0
    assert r["recipes"]["mappo"]["P_beats_baseline"][0] in (0.0, 0.5, 1.0)


def _check_leaderboard(r: dict) -> None:
    # Quick: the four non-oracle references and one PPO run on one seed of `small`.
    assert r["references"]["episodes"] == 4 and r["learned"]["episodes"] == 1 and r["ray"]["jobs"] == 4


def _check_references(r: dict) -> None:
    # The references and the PPO entry are read whole.
    tasks = [t["task"] for t in r["references"]["tasks"]]
    assert tasks == ["paper", "random", "small", "large"], tasks
    for t in r["references"]["tasks"]:
        by = {p["policy"]: p for p in t["policies"]}
        assert set(by) == {"stationary", "random", "greedy", "greedy-avoid", "oracle"}
        assert by["greedy"]["vs_greedy"][1] == by["greedy"]["episodes"]  # greedy ties itself on every seed
        assert by["oracle"]["J_hard_mean"] < by["greedy"]["J_hard_mean"] < by["random"]["J_hard_mean"]
        assert by["oracle"]["J_hard_fine_mean"] > 0
    assert {t["task"]: t["runs"] for t in r["ppo"]["tasks"]} == {"paper": 5, "random": 5, "small": 5, "large": 5}


def _check_greedy(r: dict) -> None:
    # Quick: two values of hold on two dev seeds of `small`, the better one chosen.
    t = r["tasks"]["small"]
    assert t["dev_seeds"] == [10000, 10001] and len(t["tried"]) == 2
    assert min(t["tried"], key=lambda x: sum(x["J"]))["setting"] == t["chosen"]


def _check_faults(r: dict) -> None:
    # Every fault really interrupted the work, and the result is bitwise the one of an uninterrupted run.
    assert [f["killed"] for f in r["faults"]] == [True] * 4 and all(f["bitwise_same"] for f in r["faults"])
    assert r["tamper"] and all(t["refusal"] for t in r["tamper"]), r["tamper"]
    assert {t["by"] for t in r["tamper"]} == {"load", "verify"}
    assert all(f["crashed"] == 0 and f["wrote"] == 0 and f["cases"] == 30 for f in r["fuzz"])

def _check_imitation(r: dict) -> None:
    assert [row["every"] for row in r["mpc"]["rows"]] == [10] and r["mpc"]["task"] == "small"
    assert all(row["J_mpc"] <= row["J_open_loop"] + 1e-6 for row in r["mpc"]["rows"])
    learners = r["learners"]
    assert learners["order"] == ["bc_oracle", "dagger_oracle"] and learners["test_seeds"] == 4
    (run,) = learners["recipes"]["dagger_oracle"]["runs"]
    assert len(run["chain"]["dagger"]) == 1 and run["chain"]["held_out_mse"] > 0
    assert len(learners["teacher_test"]["J"]) == 4


def _check_curve(r: dict) -> None:
    (small,) = r["tasks"].values()
    assert small["counts"] == [2, 5] and set(small["learners"]) == {"bc_obs", "dagger_obs"}
    for rows in small["learners"].values():
        assert [row["episodes"] for row in rows] == [2, 5]
        assert all(row["runs"][0]["demo_episodes"] == row["episodes"] and row["held_out_mse"][0] > 0 for row in rows)
    assert all(len(row["runs"][0]["dagger_dev_J"]) == 1 for row in small["learners"]["dagger_obs"])
    assert small["references"]["greedy-avoid-obs"] > 0
    dart, ks = small["at_max"]["bc_obs_dart"], small["at_max"]["kickstart_obs_bc"]
    assert dart["extra_episodes"] == 6 and dart["ppo_steps"] == 0 and dart["episodes"] == 5
    assert ks["ppo_steps"] >= 960 and ks["dev_J"][0] <= ks["bc_dev_J"][0] + 1e-9  # the best evaluation is kept


# script, extra arguments, the results file it writes under --out, the sections it must hold, a closer look.
def _check_outside(r: dict) -> None:
    assert [(x["algorithm"], x["task"]) for x in r["runs"]] == [("mappo", "small"), ("ippo", "small")]
    for x in r["runs"]:
        assert x["finite"] and x["timesteps"] > 0 and x["J_best"] <= min(x["J_start"], x["J_end"])
        assert len(x["scale"]) >= 1 and all(v > 0 for _, v in x["scale"])


QUICK = [
    ("bench_env.py", (), "bench_env.json", ("runs",), _check_env),
    ("bench_train.py", (), "bench_train.json", ("agent_steps_per_s", "ratio_to_peer"), _check_train),
    ("bench_oracle.py", (), "results.json", ("paper", "ivp", "random", "scaling"), _check_oracle),
    ("bench_oracle_fast.py", (), "bench_oracle_fast.json",
     ("profile", "random", "paper", "workers", "large", "arena", "scaling"), _check_oracle_fast),
    ("oracle_seeds.py", (), "metrics.json", ("episodes",), _check_seeds),
    ("score_ppo.py", (), "score_ppo.json", ("J_hard", "score"), _check_score),
    ("bench_recipes.py", (), "bench_recipes.json", ("recipes", "references_test"), _check_recipes),
    ("bench_leaderboard.py", ("--workers", "1"), "bench_leaderboard.json", ("references", "learned", "oracle", "ray"),
     _check_leaderboard),
    ("bench_references.py", (), "bench_references.json", ("references", "ppo"), _check_references),
    ("bench_greedy.py", ("--workers", "1"), "bench_greedy.json", ("tasks",), _check_greedy),
    # On the archived board: frozen entries and references (the faults play `small`, cheap policies only).
    ("bench_faults.py", ("--workers", "1", "--entries", "leaderboard/pe-bench-v1/entries", "--suite", "pe-bench-v1"),
     "bench_faults.json", ("faults", "fuzz"), _check_faults),

    # Scored with the references of the archived suite (pe-bench-v2 has none shipped yet).
    ("bench_imitation.py", ("--suite", "pe-bench-v1"), "bench_imitation.json", ("mpc", "learners"), _check_imitation),
    ("bench_outside.py", (), "bench_outside.json", ("runs",), _check_outside),
    ("bench_curve.py", ("--at-max", "bc_obs_dart,kickstart_obs_bc"), "bench_curve.json", ("tasks",), _check_curve),
]
# Scripts in benchmarks/ that this file does not run, and why.
NOT_HERE = {"report.py": "the library every script saves through",
            "tamper.py": "the injected faults and tampered entries that bench_faults.py and the tests share",
            "bench_rllib.py": "it needs ray[rllib], which lives in its own venv, never in the test install",
            "bench_backends.py": "it needs the rllib and benchmarl venvs; .ci/run runs its --quick in the latter"}


def test_every_script_is_covered() -> None:
    """A new benchmark script must get a quick run here (or a reason in NOT_HERE)."""
    assert {p.name for p in BENCH.glob("*.py")} - set(NOT_HERE) == {q[0] for q in QUICK}


@pytest.mark.parametrize(("script", "args", "name", "sections", "check"), QUICK, ids=[q[0] for q in QUICK])
def test_quick(script: str, args: tuple[str, ...], name: str, sections: tuple[str, ...],
               check: Callable[[dict], None], tmp_path: Path) -> None:
    before = _repo_results()
    res = _run(script, "--quick", "--out", str(tmp_path), *args)
    assert res.returncode == 0, res.stderr[-3000:]
    results = json.loads((tmp_path / name).read_text())
    for section in sections:
        assert section in results, f"{script}: no section {section!r} in {sorted(results)}"
        _assert_finite(results[section])
    check(results)
    assert _repo_results() == before, f"{script} --quick --out changed benchmarks/results/"


@pytest.mark.parametrize(("script", "accepted"), [("bench_oracle.py", "paper,ivp,random,scaling"),
                                                  ("bench_faults.py", "faults,tamper,fuzz"),
                                                  ("bench_leaderboard.py", "references,learned,oracle,ray"),
                                                  ("bench_references.py", "references,ppo")])
def test_unknown_section_is_an_error(script: str, accepted: str, tmp_path: Path) -> None:
    res = _run(script, "--sections", "paper,nonsense", "--out", str(tmp_path))
    assert res.returncode == 2, res.stderr
    line = res.stderr.strip().splitlines()[-1]
    assert "--sections" in line and "nonsense" in line and accepted in line, line
    assert "Traceback" not in res.stderr
    assert not any(tmp_path.iterdir()), "an unknown section wrote a results file"


def test_render_into_several_blocks(tmp_path: Path) -> None:
    """A script's dict rendering fills each of its blocks in place, leaves the text around them, and repeats."""
    sys.path.insert(0, str(BENCH))
    from report import write_blocks

    doc = tmp_path / "results.md"
    doc.write_text("# R\n\n<!-- bench:a -->\nold\n<!-- /bench:a -->\n\nkept\n\n"
                   "<!-- bench:a_b -->\n<!-- /bench:a_b -->\n")
    write_blocks(doc, "a", {"a": "| x |", "a_b": "two"})
    once = doc.read_text()
    assert once == ("# R\n\n<!-- bench:a -->\n| x |\n<!-- /bench:a -->\n\nkept\n\n"
                    "<!-- bench:a_b -->\ntwo\n<!-- /bench:a_b -->\n")
    write_blocks(doc, "a", {"a": "| x |", "a_b": "two"})
    assert doc.read_text() == once
    write_blocks(doc, "a", "one string")
    assert "<!-- bench:a -->\none string\n<!-- /bench:a -->" in doc.read_text() and "two" in doc.read_text()


def test_backends_table_pairs_each_round_with_sb3s_and_marks_a_failed_round() -> None:
    """bench_backends' ratio column divides each round's rate by SB3's in the same round, not by SB3's best."""
    sys.path.insert(0, str(BENCH))
    from bench_backends import SIDES, render

    row = {"env_steps_per_s": 3000.0, "startup_s": 0.0, "versions": {}}
    results = {"date": "2026-12-24", "machine": "m", "load_average": [1.0, 1.0, 1.0], "command": "c",
               "scenario": "random", "n_agents": 4, "n_envs": 16, "n_steps": 180, "iterations": 2, "rounds": 2,
               "rows": {SIDES["sb3"]: {**row, "env_steps_per_s": 4000.0}, SIDES["mappo"]: row, SIDES["ippo"]: row},
               "per_round": {SIDES["sb3"]: [4000.0, 2000.0], SIDES["mappo"]: [3000.0, 2500.0],
                             SIDES["ippo"]: [3000.0, None]}}
    lines = {line.split(" | ")[0].lstrip("| "): line for line in render(results).splitlines() if line.startswith("|")}
    assert "| 0.75 | 0.75, 1.25 |" in lines[SIDES["mappo"]]  # best 3000 / 4000; rounds 3000/4000, 2500/2000
    assert "| 0.75 | — |" in lines[SIDES["ippo"]]  # a failed round: no paired ratios
    del results["per_round"]  # results saved before the per-round record
    assert "| 0.75 | — |" in render(results).splitlines()[5]


def test_env_sweep_table_gives_each_ratio_to_numpy_and_says_why_no_gpu() -> None:
    """bench_env's sweep: each torch rate over numpy's in the same process, the skipped GPU with its reason, and the
    target line from B = 1024; a results file from before the sweep renders its one table."""
    sys.path.insert(0, str(BENCH))
    from bench_env import LABELS, render

    saved = json.loads((BENCH / "results" / "bench_env.json").read_text())
    before = {**saved, "runs": {lab: {k: v for k, v in run.items() if k != "sweep"}
                                for lab, run in saved["runs"].items()}}
    assert "torch batched env" not in render(before) and "| pe_env ParallelEnv, paper |" in render(before)
    sweep = {"16": {"numpy": 100.0, "torch float64 CPU": 50.0, "torch float32 CPU": 80.0},
             "1024": {"numpy": 100.0, "torch float64 CPU": 120.0, "torch float32 CPU": 150.0}}
    results = {**saved, "gpu": "skipped: no CUDA device (torch.cuda.is_available() is False)",
               "versions": {**saved["versions"], "torch": "2.13.0"},
               "runs": {lab: {**run, "sweep": sweep} for lab, run in saved["runs"].items()}}
    lines = render(results).splitlines()
    assert f"| 16 | {LABELS[0]} | 100 | 50 | 0.50 | 80 | 0.80 | skipped |" in lines
    assert f"| 1,024 | {LABELS[1]} | 100 | 120 | 1.20 | 150 | 1.50 | skipped |" in lines
    assert "- GPU: skipped: no CUDA device (torch.cuda.is_available() is False)." in lines
    assert f"- {LABELS[0]}: torch float64 on the CPU from B = 1,024 up at 1.20–1.20× the numpy env; target ≥ 1×: met." \
        in lines


def test_outside_summarises_variants_and_keeps_saved_runs(tmp_path: Path, monkeypatch) -> None:
    """bench_outside: ``<algorithm>_<recipe>`` folders, a per-variant table, a saved run kept when its folder went."""
    import shutil

    sys.path.insert(0, str(BENCH))
    import bench_outside

    shipped = ROOT / "leaderboard" / "models" / "benchmarl-mappo" / "seed0" / "small"
    for seed in (0, 1):  # two seeds of one variant (the same run twice: the spread is 0)
        shutil.copytree(shipped, tmp_path / "runs" / "small" / "mappo_lr_decay" / f"seed{seed}")
    saved = {"date": "2026-01-02", "runs": [{**bench_outside.read_run(shipped), "task": "small", "algorithm": "ippo",
                                             "seed": 7}]}
    (tmp_path / "saved.json").write_text(json.dumps(saved))
    monkeypatch.setattr(bench_outside, "SAVED", tmp_path / "saved.json")
    bench_outside.main(["--root", str(tmp_path / "runs"), "--algorithms", "mappo_lr_decay@0+1", "--seeds", "5",
                        "--out", str(tmp_path / "out")])
    r = json.loads((tmp_path / "out" / "bench_outside.json").read_text())
    assert [(x["algorithm"], x["seed"], x.get("read")) for x in r["runs"]] == [("mappo_lr_decay", 0, None),
                                                                              ("mappo_lr_decay", 1, None)]
    table = bench_outside.render(r)
    best = r["runs"][0]["J_best"]
    assert f"| small | mappo_lr_decay | 2 | {best:.1f} ± 0.0 |" in table
    bench_outside.main(["--root", str(tmp_path / "runs"), "--algorithms", "ippo", "--seeds", "7",
                        "--out", str(tmp_path / "out")])
    (x,) = json.loads((tmp_path / "out" / "bench_outside.json").read_text())["runs"]
    assert (x["algorithm"], x["seed"], x["read"], x["J_best"]) == ("ippo", 7, "2026-01-02", best)
    # An RLlib run logs no clip fraction, KL or saturation: dashes; its scale is the free σ from log_std_init -1.2.
    shutil.copytree(ROOT / "leaderboard" / "models" / "rllib-ppo" / "seed0" / "small",
                    tmp_path / "runs" / "small" / "rllib" / "seed0")
    bench_outside.main(["--root", str(tmp_path / "runs"), "--algorithms", "rllib", "--seeds", "0",
                        "--out", str(tmp_path / "out")])
    (x,) = json.loads((tmp_path / "out" / "bench_outside.json").read_text())["runs"]
    assert x["clip_fraction_last"] is None and x["kl_last"] is None and x["saturated_max"] is None and x["finite"]
    assert abs(x["scale"][0][1] - 0.30) < 0.01 and x["timesteps"] == 2_000_640
    assert "| small | rllib | 0 | 2,000,640 |" in bench_outside.render({**r, "runs": [x]})
    assert "| 0.300 → 0.209 | – | –, – | yes |" in bench_outside.render({**r, "runs": [x]})
    with pytest.raises(SystemExit):  # a seed that is not an integer: a one-line usage error
        bench_outside.main(["--algorithms", "mappo@x", "--out", str(tmp_path / "out")])
    with pytest.raises(SystemExit, match="has no evaluations.json"):
        bench_outside.main(["--root", str(tmp_path / "runs"), "--algorithms", "mappo", "--seeds", "7",
                            "--out", str(tmp_path / "out")])


def test_imitation_tasks_from_the_entry_are_the_boards() -> None:
    """bench_imitation's tasks section read from the student entry: per task, its mean s over runs is the board's."""
    sys.path.insert(0, str(BENCH))
    from bench_imitation import run_tasks_entry

    from baselines.leaderboard import stats
    from baselines.leaderboard.build import _method, entry_scores
    from baselines.leaderboard.references import load_references, ranking
    from baselines.leaderboard.suite import load_suite

    path = ROOT / "leaderboard" / "entries" / "student.json"
    entry = json.loads(path.read_text())
    suite = load_suite(entry["evaluation"]["suite"])
    tasks = entry["evaluation"]["tasks"]
    r = run_tasks_entry(suite.name, path, tasks)
    assert list(r["tasks"]) == tasks and r["code_commit"] == entry["method"]["code_commit"]
    assert r["seeds"] == [json.loads((path.parent / a["path"] / "args.json").read_text())["seed"]
                          for a in entry["artefacts"] if a["task"] == tasks[0]]
    board, _ = entry_scores(path, suite.name)
    # The board's per-task score before it rounds to 6 decimals: its (runs, episodes) hard J, its references' means.
    m = _method(path, suite.name)
    means, _, _ = ranking(suite, load_references(suite))
    for task in tasks:
        rec = r["tasks"][task]
        exact = stats.normalised(m.j[task], means[task][suite.anchors[0]], means[task][suite.anchors[1]]).mean()
        assert abs(rec["mean"] - exact) < 1e-9, task
        assert round(rec["mean"], 6) == board["per_task"][task]["score"], task
        assert len(rec["runs"]) == entry["evaluation"]["runs"] and rec["IQM_ci"][0] <= rec["IQM"] <= rec["IQM_ci"][1]
        assert all(x["chain"]["method"] == "kickstart" and x["chain"]["dev_curve"] for x in rec["runs"])


def test_imitation_choice_takes_each_tasks_best_dev_candidate_and_checks_the_entry_follows_it() -> None:
    """bench_imitation's choice section: per task the candidate with the lowest mean best dev J wins, the composed
    entry's per-task test s is the board's, and an entry whose models are not the chosen runs is refused."""
    sys.path.insert(0, str(BENCH))
    from bench_imitation import run_choice

    from baselines.leaderboard.build import entry_scores

    seeds = [0, 100, 200, 300, 400]
    residual = ROOT / "leaderboard" / "entries" / "ppo-residual.json"
    cands = {"kickstart_oracle": "leaderboard/models/student/seed{seed}/{task}",
             "ppo_residual_suite": "leaderboard/models/ppo-residual/seed{seed}/{task}"}
    tasks = ["random", "paper", "large"]  # where the teacher's students lost on the dev seeds
    r = run_choice("pe-bench-v2", residual, cands, seeds, tasks)
    board, _ = entry_scores(residual, "pe-bench-v2")
    for task in tasks:
        rec = r["tasks"][task]
        best = {c: v["best_mean"] for c, v in rec["candidates"].items()}
        assert rec["chosen"] == min(best, key=best.get) == "ppo_residual_suite", (task, best)
        for c, v in rec["candidates"].items():
            assert [x["seed"] for x in v["runs"]] == seeds and all(x["best"] <= min(x["start"], x["end"])
                                                                   for x in v["runs"]), c
        assert round(rec["test"]["mean"], 6) == board["per_task"][task]["score"], task
    assert r["aggregates"]["IQM"] == board["IQM"]
    # On small the student's runs win on the dev seeds, and ppo-residual's small models are not theirs.
    with pytest.raises(ValueError, match="is not the chosen candidate 'kickstart_oracle''s run"):
        run_choice("pe-bench-v2", residual, cands, seeds, ["small"])
    with pytest.raises(ValueError, match="'kickstart_oracle' has no finished run at .*seed7"):  # a seed it lacks
        run_choice("pe-bench-v2", residual, cands, [0, 7], ["random"])
    with pytest.raises(ValueError, match="'typo' names no run"):
        run_choice("pe-bench-v2", residual, {**cands, "typo": "leaderboard/models/nothing/seed{seed}/{task}"}, seeds,
                   ["random"])


def test_imitation_choice_pairs_the_entry_with_another_on_the_same_test_seeds() -> None:
    """bench_imitation's paired difference: zero against itself, the per-seed mean over runs minus the other's J on
    that seed, an interval around it, and a refusal when the two entries' test seeds differ."""
    sys.path.insert(0, str(BENCH))
    from bench_imitation import paired_difference

    entries = ROOT / "leaderboard" / "entries"
    mine = json.loads((entries / "student-residual.json").read_text())
    other = json.loads((entries / "greedy-avoid-obs.json").read_text())
    same = paired_difference(mine, mine, "random")
    assert same["mean"] == 0.0 and same["ci"] == [0.0, 0.0] and same["share_below"] < 1.0
    r = paired_difference(mine, other, "random")
    theirs = {x["seed"]: x["J_hard"] for x in other["episodes"] if x["task"] == "random"}
    runs = {x["run"] for x in mine["episodes"] if x["task"] == "random"}
    diffs = [x["J_hard"] - theirs[x["seed"]] for x in mine["episodes"] if x["task"] == "random"]
    assert len(runs) == 5 and r["seeds"] == len(theirs) == 100 and r["against"] == "greedy-avoid-obs"
    assert abs(r["mean"] - sum(diffs) / len(diffs)) < 1e-9  # equal runs per seed: the two means agree
    assert r["ci"][0] < r["mean"] < r["ci"][1]
    assert r["share_below"] == sum(d < 0 for d in diffs) / len(diffs)
    short = {**other, "episodes": [x for x in other["episodes"] if x["seed"] != min(theirs)]}
    with pytest.raises(ValueError, match="test seeds on random are not the entry's"):
        paired_difference(mine, short, "random")


def test_imitation_chain_reads_each_step_of_finished_runs_with_a_teacher_or_without() -> None:
    """bench_imitation's chain section: per variant the clone's dev J and its wins over greedy seed by seed, as the
    runs' evaluations.json hold them; a teacher-free run starts from its untrained policy; a missing seed is refused,
    naming the variant."""
    sys.path.insert(0, str(BENCH))
    from bench_imitation import render_chain, run_chain

    seeds = [0, 100]
    r = run_chain("small", {"student": "leaderboard/models/student/seed{seed}/{task}"}, seeds)
    runs = r["variants"]["student"]
    assert [x["seed"] for x in runs] == seeds
    for x in runs:
        ev = json.loads((ROOT / f"leaderboard/models/student/seed{x['seed']}/small/evaluations.json").read_text())
        clone, greedy = ev["history"][0]["J"], ev["references"]["greedy"]["J"]
        assert x["start_wins"] == sum(c < g for c, g in zip(clone, greedy)) and x["start_worst"] == max(clone)
        assert x["bc_dev_J"] == ev["imitation"]["bc"]["dev_J"] and x["dev_curve"][0][1] == ev["history"][0]["J_mean"]
    table = "\n".join(render_chain({**r, "date": "d", "machine": "m", "load_average": [0.0, 0.0, 0.0],
                                     "command": "c"}))
    assert "| student | 2 (0, 100) | 400 (" in table and "planning s" in table
    assert f"of {runs[0]['dev_episodes']} |" in table
    own = run_chain("small", {"student": "leaderboard/models/student/seed{seed}/{task}@200"}, seeds)
    assert [x["seed"] for x in own["variants"]["student"]] == [200]  # a variant's own seeds over --seeds
    # a run without a teacher starts from its untrained policy (a residual's base), and has no demonstrations
    res = run_chain("small", {"residual": "leaderboard/models/ppo-residual/seed{seed}/{task}"}, seeds)
    base = json.loads((ROOT / "leaderboard/models/ppo-residual/seed0/small/evaluations.json").read_text())["history"][0]
    assert res["variants"]["residual"][0]["start_worst"] == max(base["J"])
    assert "| residual | 2 (0, 100) | — (no teacher) | — |" in "\n".join(render_chain(
        {**res, "date": "d", "machine": "m", "load_average": [0.0, 0.0, 0.0], "command": "c"}))
    with pytest.raises(ValueError, match="'student' has no finished run at .*seed7"):
        run_chain("small", {"student": "leaderboard/models/student/seed{seed}/{task}"}, [0, 7])
    with pytest.raises(ValueError, match="seeds 'x' are invalid"):
        run_chain("small", {"student": "leaderboard/models/student/seed{seed}/{task}@x"}, seeds)


def test_outside_reads_one_tasks_variants_and_falls_back_on_the_shipped_models(tmp_path: Path, monkeypatch,
                                                                              capsys) -> None:
    """bench_outside: ``TASK/NAME`` runs on that task only; a gone bare run is read from its entry's model."""
    sys.path.insert(0, str(BENCH))
    import bench_outside

    monkeypatch.setattr(bench_outside, "SAVED", tmp_path / "none.json")
    root = tmp_path / "runs"  # empty: every run comes from leaderboard/models
    bench_outside.main(["--root", str(root), "--tasks", "small", "--algorithms", "small/mappo@0,rllib@0",
                        "--out", str(tmp_path / "out")])
    r = json.loads((tmp_path / "out" / "bench_outside.json").read_text())
    shipped = ROOT / "leaderboard" / "models" / "benchmarl-mappo" / "seed0" / "small"
    assert [(x["task"], x["algorithm"], x["seed"]) for x in r["runs"]] == [("small", "mappo", 0), ("small", "rllib", 0)]
    assert r["runs"][0]["J_best"] == bench_outside.read_run(shipped)["J_best"]
    assert f"read from {shipped}" in capsys.readouterr().err  # said, not silent
    with pytest.raises(SystemExit):  # a task prefix outside --tasks is refused, naming it
        bench_outside.main(["--root", str(root), "--tasks", "small", "--algorithms", "large/mappo@0",
                            "--out", str(tmp_path / "out")])
    assert "names task 'large'" in capsys.readouterr().err
    with pytest.raises(SystemExit):  # the same run named twice would count twice: refused, naming it
        bench_outside.main(["--root", str(root), "--tasks", "small", "--algorithms", "small/mappo@0,mappo@0",
                            "--out", str(tmp_path / "out")])
    assert "mappo seed 0 on small is named twice" in capsys.readouterr().err
    with pytest.raises(SystemExit, match="has no evaluations.json"):  # no run, no saved row, no shipped model
        bench_outside.main(["--root", str(root), "--tasks", "small", "--algorithms", "small/mappo_before@3",
                            "--out", str(tmp_path / "out")])


DOCS = ROOT / "docs"
_MARKER = re.compile(r"^<!-- (/?)bench:(\w+) -->$", re.M)
_RESULTS_LINK = re.compile(r"([\w./-]*?)\b(results|history)\.md#([^)\s\"'`>]+)")


def _slug(heading: str) -> str:
    """GitHub's anchor of a heading: its text without markup, lowercased, spaces to '-', other punctuation dropped."""
    text = re.sub(r"\[([^\]]*)\]\([^)]*\)", r"\1", heading).replace("`", "").replace("*", "")
    return re.sub(r"[^\w\- ]", "", text.strip().lower()).replace(" ", "-")


def _anchors(doc: Path) -> set[str]:
    """Every heading anchor of a markdown file (a repeated heading gets -1, -2, ... as on GitHub)."""
    seen: dict[str, int] = {}
    fenced = False
    for line in doc.read_text().splitlines():
        if line.startswith("```"):
            fenced = not fenced
        m = None if fenced else re.match(r"^#{1,6}\s+(.*?)\s*$", line)
        if m:
            slug = _slug(m.group(1))
            seen[slug] = seen.get(slug, -1) + 1
            if seen[slug]:
                seen[f"{slug}-{seen[slug]}"] = 0
    return set(seen)


def test_every_docs_block_is_once_on_the_results_page() -> None:
    """Each ``<!-- bench:X -->`` block opens and closes once across docs/*.md, on the page the scripts write."""
    from collections import Counter

    sys.path.insert(0, str(BENCH))
    from report import DOC

    where: dict[tuple[str, str], list[str]] = {}
    for doc in sorted(DOCS.glob("*.md")):
        for close, name in _MARKER.findall(doc.read_text()):
            where.setdefault((name, close), []).append(doc.name)
    names = {name for name, _ in where}
    assert "bench_env" in names and "bench_imitation" in names, sorted(names)
    for name in sorted(names):
        opened, closed = where.get((name, ""), []), where.get((name, "/"), [])
        assert opened == closed == [DOC.name], (name, Counter(opened), Counter(closed))


def test_links_to_the_results_pages_resolve() -> None:
    """Every link to results.md#x or history.md#x (docs, READMEs, changelog, code strings) names a heading there."""
    anchors = {name: _anchors(DOCS / f"{name}.md") for name in ("results", "history")}
    files = [*ROOT.glob("*.md"), *DOCS.glob("*.md"), *(ROOT / "leaderboard").glob("*.md"),
             *(ROOT / "baselines").rglob("*.py"), *BENCH.glob("*.py")]
    bad, checked = [], 0
    for path in files:
        text = path.read_text()
        for prefix, name, anchor in _RESULTS_LINK.findall(text):
            checked += 1
            if anchor not in anchors[name]:
                bad.append(f"{path.relative_to(ROOT)}: {name}.md#{anchor}")
            elif path.suffix == ".md" and (path.parent / prefix / f"{name}.md").resolve() != DOCS / f"{name}.md":
                bad.append(f"{path.relative_to(ROOT)}: {prefix}{name}.md is not docs/{name}.md")
        if path.parent == DOCS and path.stem in anchors:  # the page's own #x links
            for anchor in re.findall(r"\]\(#([^)\s]+)\)", text):
                checked += 1
                if anchor not in anchors[path.stem]:
                    bad.append(f"{path.relative_to(ROOT)}: #{anchor}")
    assert checked > 20 and not bad, bad
