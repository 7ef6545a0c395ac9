"""The benchmark leaderboard: frozen suite, shipped references against the code, jobs, entries, verify, build."""

from __future__ import annotations

import inspect
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from baselines.leaderboard import stats
from baselines.leaderboard.build import build
from baselines.leaderboard.entries import EntryError, evaluate_entry, load_entry, validate_entry
from baselines.leaderboard.jobs import job_of, run_jobs
from baselines.leaderboard.references import load_references, policy_kwargs, ranking
from baselines.leaderboard.suite import SUITE_HASHES, canonical_hash, load_suite
from pe_env import make_config

ROOT = Path(__file__).resolve().parents[1]
SUITE = load_suite()
ENTRIES = ROOT / "leaderboard" / "entries"
# Each shipped board: (suite, entries folder, the folder its LEADERBOARD.md and leaderboard.json are built in).
BOARDS = {"pe-bench-v2": (ENTRIES, ROOT), "pe-bench-v1": (ROOT / "leaderboard" / "pe-bench-v1" / "entries",
                                                         ROOT / "leaderboard" / "pe-bench-v1")}


def _evaluate(*args: str, env: dict | None = None, timeout: int = 300) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(ROOT / "evaluate.py"), *args], capture_output=True, text=True,
                          timeout=timeout, cwd=ROOT, env={**os.environ, **(env or {})})


def _strip(records: list[dict]) -> list[dict]:
    return [{k: v for k, v in r.items() if k != "wall_s"} for r in records]


# --- the suite


@pytest.mark.parametrize("name", sorted(BOARDS))
def test_suite_is_frozen_and_its_seed_sets_disjoint(name):
    suite = load_suite(name)
    raw = json.loads((ROOT / "baselines" / "leaderboard" / "suites" / f"{name}.json").read_text())
    assert canonical_hash(raw) == SUITE_HASHES[name] == suite.sha256
    sets = sorted((s.first, s.last) for s in suite.seed_sets.values())
    assert all(a[1] < b[0] for a, b in zip(sets, sets[1:]))
    assert set(suite.tasks) >= {"paper", "random", "small", "large"}
    assert suite.task("small").test.count >= 100 and all(t.test.count >= 50 for t in suite.tasks.values())
    assert suite.task("large").config.n_agents == 16
    for tname, task in suite.tasks.items():  # every config field pinned in the file
        assert raw["tasks"][tname]["config"] == task.config.to_dict()


def test_v2_greedy_is_the_dev_sweeps_choice():
    """The zero's frozen settings are what benchmarks/bench_greedy.py chose on the dev seeds, task by task."""
    sweep = json.loads((ROOT / "benchmarks" / "results" / "bench_greedy.json").read_text())
    assert sweep["suite"] == "pe-bench-v2" and set(sweep["tasks"]) == set(SUITE.tasks)
    for name, t in sweep["tasks"].items():
        dev = SUITE.task(name).dev
        assert dev.first <= t["dev_seeds"][0] <= t["dev_seeds"][1] <= dev.last  # never a test seed
        best = min(t["tried"], key=lambda x: np.mean(x["J"]))["setting"]
        assert SUITE.task(name).reference_kwargs["greedy"] == t["chosen"] == best, name


def test_v2_keeps_v1_games_with_more_test_seeds_and_pinned_references():
    v1, v2 = load_suite("pe-bench-v1"), load_suite("pe-bench-v2")
    assert SUITE.name == v2.name
    assert v1.reference_policy("oracle") == "oracle-v1" and v2.reference_policy("oracle") == "oracle"
    for name, task in v2.tasks.items():
        assert task.config == v1.task(name).config and task.test.first == v1.task(name).test.first
        assert task.test.count == (200 if name == "small" else 100)
        assert "greedy" in task.reference_kwargs
        # Every constructor argument of the oracle is written out: no code default can move the reference.
        from baselines.policies.oracle import OraclePolicy

        assert set(task.oracle) >= set(inspect.signature(OraclePolicy.__init__).parameters) - {"self"}


def test_edited_suite_is_refused(tmp_path, monkeypatch):
    import baselines.leaderboard.suite as suite_mod

    raw = json.loads((suite_mod.SUITES_DIR / "pe-bench-v1.json").read_text())
    raw["tasks"]["paper"]["config"]["dt"] = 1.0 / 180.0
    (tmp_path / "pe-bench-v1.json").write_text(json.dumps(raw))
    monkeypatch.setattr(suite_mod, "SUITES_DIR", tmp_path)
    load_suite.cache_clear()
    try:
        with pytest.raises(ValueError, match="differs from its frozen content"):
            load_suite("pe-bench-v1")
    finally:
        load_suite.cache_clear()


def test_training_refuses_held_out_seeds():
    SUITE.check_training_seeds(0, 32)
    for first in (9990, 10_000, 20_000, -1):
        with pytest.raises(ValueError, match="train set"):
            SUITE.check_training_seeds(first, 32)


# --- shipped references against the code


@pytest.mark.parametrize("name", sorted(BOARDS))
def test_references_match_the_code(name):
    suite = load_suite(name)
    refs = load_references(suite)
    picks = (("random", "greedy", 0), ("paper", "greedy", 1), ("small", "oracle", 0))
    jobs = [job_of(t, suite.reference_policy(ref), policy_kwargs(suite, t, ref), 0, suite.task(t).test.first + k,
                   suite.name) for t, ref, k in picks]
    ref_of = {suite.reference_policy(r): r for r in suite.references}
    for rec in run_jobs(jobs, workers=1):
        ref = ref_of[rec["policy"]]
        shipped = next(r for r in refs["policies"][ref][rec["task"]] if r["seed"] == rec["seed"])
        for k in ("J_hard", "J_smooth", "energy", "m_bar", "n_bar", "J_hard_fine"):
            if k in shipped or k != "J_hard_fine":
                assert abs(rec[k] - shipped[k]) <= 1e-9 * max(1.0, abs(shipped[k])), (rec["task"], ref, k)


@pytest.mark.parametrize("name", sorted(BOARDS))
def test_references_cover_every_task_and_test_seed(name):
    suite = load_suite(name)
    refs = load_references(suite)
    for policy in suite.references:
        for tname, task in suite.tasks.items():
            assert [r["seed"] for r in refs["policies"][policy][tname]] == list(task.test.seeds)
    assert all(r["solver_status"] for t in suite.tasks for r in refs["policies"]["oracle"][t])


def test_v2_oracle_references_are_solved_and_beat_greedy():
    refs = load_references(SUITE)
    means, ranked, _ = ranking(SUITE, refs)
    assert ranked == list(SUITE.tasks)  # v2's oracle clears the rank rule on every task
    for t in SUITE.tasks:
        oracle = refs["policies"]["oracle"][t]
        assert not any(r["solver_status"].startswith(("fallback", "partial")) for r in oracle)
        # The plan's own prediction is what the env executed.
        assert max(abs(r["J_hard"] - r["J_hard_planned"]) for r in oracle) < 1e-6
        # The env's 10-point quadrature hides less than 1 % of any task's mean J.
        fine = np.mean([r["J_hard_fine"] for r in oracle])
        assert abs(fine - means[t]["oracle"]) <= 0.01 * means[t]["oracle"], t


# --- jobs and backends


def test_records_do_not_depend_on_workers():
    jobs = [job_of("small", p, {}, 0, s, SUITE.name) for p in ("greedy", "random") for s in (20_000, 20_001, 20_002)]
    one, two = run_jobs(jobs, workers=1), run_jobs(list(reversed(jobs)), workers=2)
    assert json.dumps(_strip(one), sort_keys=True) == json.dumps(_strip(two), sort_keys=True)


def test_records_on_ray_equal_local():
    pytest.importorskip("ray")
    jobs = [job_of("small", "greedy", {}, 0, s, SUITE.name) for s in (20_000, 20_001)]
    assert _strip(run_jobs(jobs, workers=2, backend="ray")) == _strip(run_jobs(jobs, workers=1))


# --- statistics


def test_statistics_match_rliable_and_scipy():
    from rliable import metrics
    from scipy.stats import mannwhitneyu

    rng = np.random.default_rng(0)
    m = rng.normal(0.3, 0.4, size=(5, 3))
    cols = [m[:, j] for j in range(3)]
    iqm, mean, gap = stats.aggregates(cols)
    assert iqm == pytest.approx(metrics.aggregate_iqm(m), abs=1e-12)
    assert mean == pytest.approx(metrics.aggregate_mean(m), abs=1e-12)
    assert gap == pytest.approx(metrics.aggregate_optimality_gap(m, 1.0), abs=1e-12)
    y = [rng.normal(size=4) for _ in range(3)]
    want = np.mean([mannwhitneyu(a, b, alternative="greater").statistic / (a.size * b.size) for a, b in zip(cols, y)])
    assert stats.probability_of_improvement(cols, y) == pytest.approx(want, abs=1e-12)
    # Rectangular data goes through rliable, ragged through the numpy resampler: same intervals up to MC error.
    point, ci = stats.interval_estimates(cols, reps=4000, seed=1)
    ragged = cols[:2] + [np.concatenate([cols[2], cols[2]])]  # same distribution, 10 units on task 3
    _, ci_r = stats.interval_estimates(ragged, reps=4000, seed=1)
    assert np.all(ci[0] <= point) and np.all(point <= ci[1])
    assert np.allclose(ci[:, 1], ci_r[:, 1], atol=0.1)  # the mean weighs tasks equally either way
    state = np.random.get_state()  # noqa: NPY002 (checking that the global RNG is untouched)
    stats.interval_estimates(cols, reps=100, seed=3)
    assert np.array_equal(np.random.get_state()[1], state[1])  # noqa: NPY002


# --- entries, verify, outside policies


@pytest.fixture(scope="module")
def stationary_entry(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("entry") / "stationary.json"
    proc = _evaluate("--leaderboard", "--policy", "stationary", "--tasks", "small", "--workers", "2", "--out", str(out))
    assert proc.returncode == 0, proc.stderr
    return out


def test_entry_is_partial_and_complete_for_its_tasks(stationary_entry):
    entry = load_entry(stationary_entry)
    ev = entry["evaluation"]
    assert ev["partial"] and ev["tasks"] == ["small"] and ev["runs"] == 1 and entry["method"]["track"] == "heuristic"
    assert [e["seed"] for e in entry["episodes"]] == list(SUITE.task("small").test.seeds)
    shipped = load_references(SUITE)["policies"]["stationary"]["small"]
    assert [e["J_hard"] for e in entry["episodes"]] == [r["J_hard"] for r in shipped]


def test_verify_passes_and_catches_a_changed_record(stationary_entry, tmp_path):
    proc = _evaluate("--verify", str(stationary_entry), "--workers", "1")
    assert proc.returncode == 0, proc.stderr
    entry = json.loads(stationary_entry.read_text())
    entry["episodes"][7]["J_hard"] += 1e-6
    bad = tmp_path / "tampered.json"
    bad.write_text(json.dumps(entry))
    proc = _evaluate("--verify", str(bad), "--workers", "1")
    assert proc.returncode == 1 and "seed 20007" in proc.stderr and "J_hard" in proc.stderr


@pytest.mark.parametrize("edit, message", [
    (lambda e: e["method"].pop("track"), "field method: 'track' is a required property"),
    (lambda e: e["episodes"][3].update(J_hard="low"), "field episodes[3].J_hard"),
    (lambda e: e["evaluation"].update(suite="pe-bench-v0"), "pe-bench-v0"),
    (lambda e: e["evaluation"].update(suite_sha256="0" * 64), f"this suite is {SUITE.name}"),
    (lambda e: e["episodes"].pop(), "missing"),
    (lambda e: e["method"].update(track="learned"), "at least 5 runs"),
])
def test_malformed_entries_are_refused(stationary_entry, edit, message):
    entry = json.loads(stationary_entry.read_text())
    edit(entry)
    with pytest.raises(EntryError, match=message.replace("[", r"\[").replace("]", r"\]")):
        validate_entry(entry, stationary_entry.parent)


def test_artefact_hash_mismatch_is_refused(tmp_path):
    model = tmp_path / "models" / "m0"
    shutil.copytree(ROOT / "baselines" / "models" / "random", model)
    entry = json.loads((ENTRIES / "stationary.json").read_text())
    entry["artefacts"] = [{"run": 0, "task": None, "path": "models/m0",
                           "sha256": {"best_model.zip": "0" * 64}}]
    with pytest.raises(EntryError, match="artefacts.0..sha256: models/m0/best_model.zip"):
        validate_entry(entry, tmp_path)


def test_learned_entry_needs_five_runs(tmp_path):
    with pytest.raises(EntryError, match="at least 5 training runs"):
        evaluate_entry("ppo", [str(ROOT / "baselines" / "models" / "random")], tmp_path / "e.json", tasks=["random"])


def test_outside_policy_enters_without_edits(tmp_path):
    (tmp_path / "mypolicy.py").write_text(
        "import numpy as np\nfrom baselines.policies.base import Policy\n\n\n"
        "class Drift(Policy):\n    name = 'drift'\n\n"
        "    def act(self, obs, t):\n        return np.full((obs.shape[0], 2), 0.1, dtype=np.float32)\n")
    out = tmp_path / "drift.json"
    env = {"PYTHONPATH": str(tmp_path)}
    proc = _evaluate("--leaderboard", "--policy", "mypolicy:Drift", "--tasks", "small", "--provisional",
                     "--workers", "1", "--out", str(out), env=env)
    assert proc.returncode == 0, proc.stderr
    entry = load_entry(out)
    assert entry["method"]["track"] == "learned" and entry["evaluation"]["provisional"]
    proc = _evaluate("--verify", str(out), "--workers", "1", env=env)
    assert proc.returncode == 0, proc.stderr
    for bad, says in (("mypolicy:Nope", "has no attribute"), ("nomodule_xyz:P", "does not import"),
                      ("json:JSONDecoder", "not a subclass")):
        proc = _evaluate("--leaderboard", "--policy", bad, "--out", str(tmp_path / "x.json"), env=env)
        lines = proc.stderr.strip().splitlines()
        assert proc.returncode == 2 and len(lines) == 1 and bad in lines[0] and says in lines[0], proc.stderr


# --- the shipped leaderboard


@pytest.mark.parametrize("name", sorted(BOARDS))
def test_shipped_entries_are_valid(name):
    files = sorted(BOARDS[name][0].glob("*.json"))
    entries = [load_entry(f) for f in files]
    assert {e["evaluation"]["suite"] for e in entries} == {name}
    assert set(load_suite(name).references) | {"ppo"} <= {e["method"]["name"] for e in entries}


@pytest.mark.parametrize("name", sorted(BOARDS))
def test_shipped_leaderboard_rebuilds_byte_identical(name, tmp_path):
    entries, built = BOARDS[name]
    readme = tmp_path / "README.md"
    readme.write_text("x\n<!-- leaderboard:top -->\nold\n<!-- /leaderboard:top -->\ny\n")
    build(entries, tmp_path, readme=readme, suite_name=name)
    for fname in ("LEADERBOARD.md", "leaderboard.json"):
        assert (tmp_path / fname).read_bytes() == (built / fname).read_bytes(), fname
    for png in sorted((built / "leaderboard" / "figures").glob("*.png")):
        assert png.read_bytes() == (tmp_path / "leaderboard" / "figures" / png.name).read_bytes(), png.name
    if name == SUITE.name:
        top = (ROOT / "README.md").read_text().split("<!-- leaderboard:top -->")[1]
        assert top.split("<!-- /leaderboard:top -->")[0] in readme.read_text()


def test_reference_anchors_score_zero_and_one():
    payload = json.loads((ROOT / "leaderboard.json").read_text())
    by = {m["name"]: m for m in payload["methods"]}
    for t in payload["ranked_tasks"]:
        assert by["greedy"]["per_task"][t]["score"] == pytest.approx(0.0, abs=1e-9)
        assert by["oracle"]["per_task"][t]["score"] == pytest.approx(1.0, abs=1e-9)
    means = payload["reference_means"]
    for t, why in payload["unranked_tasks"].items():
        assert means[t]["greedy"] - means[t]["oracle"] < 0.1 * means[t]["greedy"], why
    assert make_config("paper") == SUITE.task("paper").config
