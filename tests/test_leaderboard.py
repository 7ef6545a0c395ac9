"""The benchmark leaderboard: frozen suite, shipped references against the code, jobs, entries, verify, build."""

from __future__ import annotations

import hashlib
import importlib
import inspect
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from baselines.leaderboard import stats
from baselines.leaderboard.build import FIGURES, board_folder, build
from baselines.leaderboard.entries import EntryError, evaluate_entry, load_entry, validate_entry, verify_entry
from baselines.leaderboard.jobs import job_of, read_records, run_jobs
from baselines.leaderboard.references import load_references, policy_kwargs, ranking
from baselines.leaderboard.suite import SUITE_HASHES, canonical_hash, load_suite
from pe_env import make_config

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))  # the injected faults and tampers, shared with bench_faults.py
from tamper import FAULTY_POLICIES, TAMPERS, fuzz  # noqa: E402

SUITE = load_suite()
ENTRIES = ROOT / "leaderboard" / "entries"
# Each shipped board: (suite, entries folder, the folder its LEADERBOARD.md and leaderboard.json are built in).
BOARDS = {"pe-bench-v2": (ENTRIES, ROOT), "pe-bench-v1": (ROOT / "leaderboard" / "pe-bench-v1" / "entries",
                                                         ROOT / "leaderboard" / "pe-bench-v1")}
# A board whose suite, references and entries are frozen for good: the tests that edit entries start from it.
ARCHIVE = "pe-bench-v1"
ARCHIVED = BOARDS[ARCHIVE][0]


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
    proc = _evaluate("--leaderboard", "--policy", "stationary", "--tasks", "small", "--workers", "2", "--out", str(out),
                     "--allow-dirty")  # the tests run in a checkout being edited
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


def _consistent_edit(entry: dict, index: int, path: Path) -> Path:
    """``entry`` with episode ``index``'s J, energy and return moved together (its parts agree), written to ``path``."""
    edited = json.loads(json.dumps(entry))
    rec = edited["episodes"][index]
    rec.update(J_hard=rec["J_hard"] + 1.0, energy=rec["energy"] + 1.0 / SUITE.task("small").config.w_energy,
               **{"return": rec["return"] - 1.0})
    path.write_text(json.dumps(edited))
    return path


def test_verify_finds_tampering_early(stationary_entry, tmp_path):
    entry = json.loads(stationary_entry.read_text())
    seeds = [e["seed"] for e in entry["episodes"]]
    edited = json.loads(json.dumps(entry))
    edited["episodes"][40]["J_hard"] -= 1.0  # J alone: its parts disagree, and no episode is played
    (tmp_path / "j.json").write_text(json.dumps(edited))
    said = verify_entry(tmp_path / "j.json", workers=1)
    assert f"seed {seeds[40]}" in said and "J_hard" in said and "no episode re-run" in said, said
    said = verify_entry(_consistent_edit(entry, 0, tmp_path / "first.json"), workers=1)  # the first is sampled
    assert f"seed {seeds[0]}" in said and "the sample of 8 episodes" in said, said
    said = verify_entry(_consistent_edit(entry, 1, tmp_path / "second.json"), workers=2)  # the second is not
    assert f"seed {seeds[1]}" in said and f"the other {len(seeds) - 8} episodes" in said, said


TEN = {("small", 0, 20_000 + k) for k in range(10)}  # a verify of 10: a sample of 8, then seeds 20002 and 20007
RUN_JOBS = "baselines.leaderboard.entries.run_jobs"


class _CutOff(Exception):
    """A verify cut off, as a kill would, once some of its re-run records are in its cache."""


def _cut_off_after(count: int):
    """A ``run_jobs`` that plays its first ``count`` jobs (their records reach ``on_record``), then is cut off."""
    def run(jobs, **kw):
        run_jobs(list(jobs)[:count], **kw)
        raise _CutOff
    return run


def _counting(played: list):
    """A ``run_jobs`` that adds the jobs it is handed to ``played``."""
    def run(jobs, **kw):
        played.extend(jobs)
        return run_jobs(jobs, **kw)
    return run


@pytest.mark.parametrize("edited", [None, 7])  # None: the entry passes; 7: seed 20007 edited, found by the 2nd stage
def test_a_verify_cut_off_resumes_from_its_cache_with_the_same_answer(stationary_entry, tmp_path, monkeypatch, capsys,
                                                                      edited):
    entry = json.loads(stationary_entry.read_text())
    path = stationary_entry if edited is None else _consistent_edit(entry, edited, tmp_path / "edited.json")
    want = verify_entry(path, workers=1, episodes=TEN)  # no cache
    assert (want is None) if edited is None else ("seed 20007" in want and "the other 2 episodes" in want), want
    cache = tmp_path / "cache"
    monkeypatch.setattr(RUN_JOBS, _cut_off_after(5))
    with pytest.raises(_CutOff):
        verify_entry(path, workers=1, episodes=TEN, cache=cache)
    [file] = cache.glob("*.jsonl")
    cached = {r["seed"] for r in read_records(file)}
    assert len(cached) == 5
    played: list = []
    monkeypatch.setattr(RUN_JOBS, _counting(played))
    capsys.readouterr()
    assert verify_entry(path, workers=1, episodes=TEN, cache=cache) == want
    assert f"resuming from {file}: 5 of 10 episodes cached" in capsys.readouterr().err
    assert len(played) == 5 and not cached & {j.seed for j in played}  # only the missing episodes re-played
    assert not file.exists()  # an answer, a match or a mismatch, removes it


def test_a_cached_record_that_disagrees_is_the_mismatch_a_fresh_one_would_be(stationary_entry, tmp_path, monkeypatch):
    cache = tmp_path / "cache"
    monkeypatch.setattr(RUN_JOBS, _cut_off_after(5))
    with pytest.raises(_CutOff):
        verify_entry(stationary_entry, workers=1, episodes=TEN, cache=cache)
    [file] = cache.glob("*.jsonl")
    records = read_records(file)
    seed = records[3]["seed"]
    moved = lambda recs: [{**r, "m_bar": r["m_bar"] + 1e-3} if r["seed"] == seed else r for r in recs]
    file.write_text("".join(json.dumps(r) + "\n" for r in moved(records)))
    monkeypatch.setattr(RUN_JOBS, lambda jobs, **kw: moved(run_jobs(jobs, **kw)))  # the same record, freshly re-run
    fresh = verify_entry(stationary_entry, workers=1, episodes=TEN)
    assert f"seed {seed}: m_bar" in fresh and "the sample of 8 episodes" in fresh, fresh
    played: list = []
    monkeypatch.setattr(RUN_JOBS, _counting(played))
    assert verify_entry(stationary_entry, workers=1, episodes=TEN, cache=cache) == fresh
    # The cached record was compared, not re-played; the sample's 3 others were, and the rest never: the sample ends it.
    assert len(played) == 3 and seed not in {j.seed for j in played}


def test_the_verify_cache_is_keyed_by_the_entry_bytes_the_episodes_and_the_code(stationary_entry, tmp_path,
                                                                                 monkeypatch, capsys):
    cache = tmp_path / "cache"
    text = stationary_entry.read_text()
    assert text.count('"description": ""') == 1
    described = tmp_path / "described.json"
    described.write_text(text.replace('"description": ""', '"description": "x"'))  # as valid, one byte more
    monkeypatch.setattr(RUN_JOBS, _cut_off_after(1))

    def new_files(path: Path, episodes: set) -> set[Path]:
        before = set(cache.glob("*.jsonl"))
        with pytest.raises(_CutOff):
            verify_entry(path, workers=1, episodes=episodes, cache=cache)
        return set(cache.glob("*.jsonl")) - before

    assert len(new_files(stationary_entry, TEN)) == 1
    assert not new_files(stationary_entry, TEN) and "1 of 10 episodes cached" in capsys.readouterr().err
    assert len(new_files(described, TEN)) == 1
    assert len(new_files(stationary_entry, set(sorted(TEN)[:9]))) == 1
    monkeypatch.setattr("baselines.leaderboard.entries.git_commit", lambda: "0" * 40)
    assert len(new_files(stationary_entry, TEN)) == 1
    monkeypatch.setattr("baselines.leaderboard.entries.package_versions", lambda: {"python": "0"})
    assert len(new_files(stationary_entry, TEN)) == 1
    assert "resuming" not in capsys.readouterr().err


@pytest.mark.parametrize("edit, message", [
    (lambda e: e["method"].pop("track"), "field method: 'track' is a required property"),
    (lambda e: e["episodes"][3].update(J_hard="low"), "field episodes[3].J_hard"),
    (lambda e: e["evaluation"].update(suite="pe-bench-v0"), "pe-bench-v0"),
    (lambda e: e["evaluation"].update(suite_sha256="0" * 64), f"this suite is {SUITE.name}"),
    (lambda e: e["episodes"].pop(), "missing"),
    (lambda e: e["method"].update(track="learned"), "field method.track: 'learned', but stationary says 'heuristic'"),
    (lambda e: e["episodes"][0].update(J_hard=float("nan")), "field episodes[0].J_hard: nan"),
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


def test_an_entry_is_named_after_its_class_unless_the_class_keeps_the_base_name():
    from baselines.leaderboard.entries import default_name
    from baselines.policies.base import Policy

    class Named(Policy):
        name = "nearest-target"

    class Nameless(Policy):
        pass

    assert default_name("mypolicies:Named", Named) == "nearest-target"
    assert default_name("mypolicies:Nameless", Nameless) == "mypolicies:Nameless"
    assert default_name("oracle-fast", Named) == "oracle-fast"  # a registered name is kept (its class says "oracle")


def test_outside_policy_enters_without_edits_and_its_file_is_hashed(tmp_path, monkeypatch):
    source = ("import numpy as np\nfrom baselines.policies.base import Policy\n\n\n"
              "class Drift(Policy):\n    name = 'drift'\n\n"
              "    def act(self, obs, t):\n        return np.full((obs.shape[0], 2), 0.1, dtype=np.float32)\n")
    (tmp_path / "mypolicy.py").write_text(source)
    out = tmp_path / "drift.json"
    env = {"PYTHONPATH": str(tmp_path)}
    proc = _evaluate("--leaderboard", "--policy", "mypolicy:Drift", "--tasks", "small", "--provisional",
                     "--workers", "1", "--out", str(out), "--jobs-cache", str(tmp_path / "cache"), env=env)
    assert proc.returncode == 0, proc.stderr
    monkeypatch.syspath_prepend(str(tmp_path))
    entry = load_entry(out)
    assert entry["method"]["track"] == "learned" and entry["evaluation"]["provisional"]
    assert entry["method"]["name"] == "drift"  # no --name: the class's name, not "mypolicy:Drift"
    assert entry["method"]["code"] == {"module": "mypolicy", "sha256": {
        "mypolicy.py": hashlib.sha256(source.encode()).hexdigest()}}
    proc = _evaluate("--verify", str(out), "--workers", "1", env=env)
    assert proc.returncode == 0, proc.stderr
    (tmp_path / "mypolicy.py").write_text(source.replace("0.1", "0.2"))  # the scored code changed
    proc = _evaluate("--verify", str(out), "--workers", "1", env=env)
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2 and len(lines) == 1 and "field method.code.sha256: mypolicy.py" in lines[0], proc.stderr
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
    board = board_folder(built)  # the main board's figures and site are in leaderboard/, an archive's beside it
    assert board == (ROOT / "leaderboard" if built == ROOT else built)
    build(entries, tmp_path, readme=readme, suite_name=name, board=tmp_path / board.relative_to(built))
    for fname in ("LEADERBOARD.md", "leaderboard.json"):
        assert (tmp_path / fname).read_bytes() == (built / fname).read_bytes(), fname
    figures = sorted((board / "figures").glob("*.png"))
    assert [p.name for p in figures] == sorted(FIGURES)
    for png in figures:
        assert png.read_bytes() == (tmp_path / board.relative_to(built) / "figures" / png.name).read_bytes(), png.name
    site, shipped = tmp_path / board.relative_to(built) / "site", board / "site"
    assert sorted(p.name for p in site.iterdir()) == sorted(p.name for p in shipped.iterdir())
    for page in sorted(site.iterdir()):
        assert page.read_bytes() == (shipped / page.name).read_bytes(), page.name
    if name == SUITE.name:
        top = (ROOT / "README.md").read_text().split("<!-- leaderboard:top -->")[1]
        assert top.split("<!-- /leaderboard:top -->")[0] in readme.read_text()


def test_the_board_says_what_a_learned_entry_was_trained_with(tmp_path):
    entries = tmp_path / "leaderboard" / "entries"
    entries.mkdir(parents=True)
    shutil.copy(ENTRIES / "greedy.json", entries)
    demo = {"teacher": "oracle-fast", "method": "kickstart", "episodes": 400, "teacher_s": 159.0,
            "dataset": "oracle-fast"}
    for name, taught in (("ppo", ()), ("student", SUITE.tasks), ("student-small", ("small",))):
        entry = json.loads((ENTRIES / "ppo.json").read_text())
        for art in entry["artefacts"]:  # the shipped models, from the new folder
            art["path"] = Path(os.path.relpath(ENTRIES / art["path"], entries)).as_posix()
        entry["method"]["name"] = name
        if taught:
            entry["training"]["teacher"] = "oracle-fast"
            entry["training"]["demonstrations"] = {t: demo for t in taught}
        (entries / f"{name}.json").write_text(json.dumps(entry))
    payload = build(entries, tmp_path, suite_name=SUITE.name)
    # A teacher of some tasks only is named with them.
    assert {m["name"]: m["teacher"] for m in payload["methods"]} == {
        "greedy": None, "ppo": "none", "student": "oracle-fast", "student-small": "oracle-fast (small)"}
    md = (tmp_path / "LEADERBOARD.md").read_text()
    head = next(line for line in md.splitlines() if line.startswith("| rank |")).split(" | ")
    column = head.index("teacher")
    rows = {cells[1]: cells[column] for line in md.splitlines()
            if line.startswith("| ") and len(cells := line.split(" | ")) == len(head) and cells[0] != "| rank"}
    assert rows == {"student": "oracle-fast", "student-small": "oracle-fast (small)", "ppo": "none",
                    "greedy": "–"}, rows
    index = (tmp_path / "site" / "index.html").read_text()
    assert '<button type="button">teacher</button>' in index and '<td data-v="oracle-fast" class="wrap">' in index
    # The learned entries by library: one row each (the heuristic greedy has none), its per-task budget and wall time.
    library = md.split("## Learned entries by library")[1].split("\n## ")[0]
    rows = [line.split(" | ") for line in library.splitlines() if line.startswith("| stable-baselines3")]
    assert sorted(r[1] for r in rows) == ["ppo", "student", "student-small"]
    training = json.loads((ENTRIES / "ppo.json").read_text())["training"]
    walls = [w["seconds"] / 60 for w in training["wall_time_s_per_run"] if w["task"] == "small"]
    cell = rows[0][6 + list(SUITE.tasks).index("small")]
    assert cell == f"{training['agent_steps_per_run']['small']:,}, {np.mean(walls):.1f} min " \
                   f"[{min(walls):.1f}–{max(walls):.1f}]", cell


def test_a_residual_entry_names_its_base_and_its_paired_gain(tmp_path):
    """Issue 39: student-residual's base per task is the heuristic that plays its runs' residual rule, and its gain
    over it is paired by seed (the entry's J minus the base's on each test seed)."""
    from baselines.leaderboard.bases import paired_gain

    entries = tmp_path / "leaderboard" / "entries"
    entries.mkdir(parents=True)
    for name in ("greedy", "greedy-avoid-obs", "greedy-obs", "student-residual", "ppo"):
        entry = json.loads((ENTRIES / f"{name}.json").read_text())
        for art in entry["artefacts"]:  # the shipped models, from the new folder
            art["path"] = Path(os.path.relpath(ENTRIES / art["path"], entries)).as_posix()
        (entries / f"{name}.json").write_text(json.dumps(entry))
    payload = build(entries, tmp_path, suite_name=SUITE.name)
    by_name = {m["name"]: m for m in payload["methods"]}
    bases = by_name["student-residual"]["base"]
    assert {t: b["base"] for t, b in bases.items()} == {
        "paper": "greedy", "random": "greedy-avoid-obs", "small": "greedy-avoid-obs", "large": "greedy-avoid-obs"}
    assert "base" not in by_name["ppo"]  # no residual: no base
    small = bases["small"]
    lo, hi = small["ci"]
    assert lo < small["delta"] < hi and lo < 0 < hi and small["seeds"] == SUITE.task("small").test.count
    entry = json.loads((ENTRIES / "student-residual.json").read_text())
    base = json.loads((ENTRIES / "greedy-avoid-obs.json").read_text())
    j = np.array([[e["J_hard"] for e in sorted(entry["episodes"], key=lambda e: e["seed"])
                   if e["task"] == "small" and e["run"] == r] for r in range(5)])
    jb = np.array([e["J_hard"] for e in sorted(base["episodes"], key=lambda e: e["seed"]) if e["task"] == "small"])
    assert small["delta"] == pytest.approx(j.mean() - jb.mean(), abs=1e-6)
    assert paired_gain(j, jb)["delta"] == pytest.approx(small["delta"], abs=1e-6)
    md = (tmp_path / "LEADERBOARD.md").read_text()
    assert "| student-residual | small | greedy-avoid-obs | 78.38 | 78.79 |" in md
    # every learned entry against the best observation-only rule of each task (here greedy-avoid-obs everywhere)
    vs = by_name["ppo"]["vs_rule"]
    assert {b["rule"] for b in vs.values()} == {"greedy-avoid-obs"} and all(b["ci"][0] > 0 for b in vs.values())
    assert by_name["student-residual"]["vs_rule"]["small"]["delta"] == pytest.approx(small["delta"], abs=1e-6)
    assert "| student-residual | -1.53 [-1.88, -1.16] | -0.22 [" in md


def _fake_run(path: Path, task: str, seed: int, teacher: str | None) -> dict:
    """A train.py run directory's files that the training block reads (args, evaluations), with or without a teacher."""
    path.mkdir(parents=True)
    (path / "args.json").write_text(json.dumps({"scenario": task, "seed": seed, "mode": "shared", "backend": "sb3"}))
    ev = {"total_timesteps": 1000, "train_seconds": 1.0, "history": []}
    if teacher:
        ev["imitation"] = {"teacher": teacher, "method": "kickstart", "demo_episodes": 5, "demo_teacher_s": 2.0,
                           "demos": "runs/demos/small/oracle-fast"}
    (path / "evaluations.json").write_text(json.dumps(ev))
    return {"path": path, "task": task, "run": seed}


def test_a_teacher_may_teach_some_tasks_and_every_run_of_a_task_is_taught_alike(tmp_path):
    from baselines.leaderboard.entries import _training_block, teacher_label

    arts = [_fake_run(tmp_path / f"s{k}" / "small", "small", k, "oracle-fast") for k in range(2)]
    arts += [_fake_run(tmp_path / f"s{k}" / "random", "random", k, None) for k in range(2)]
    block = _training_block(arts)
    assert block["teacher"] == "oracle-fast" and sorted(block["demonstrations"]) == ["small"]
    assert teacher_label(block) == "oracle-fast (small)" and teacher_label(None) is None
    assert teacher_label({**block, "demonstrations": {"small": {}, "random": {}}}) == "oracle-fast"
    assert teacher_label({**block, "teacher": None, "demonstrations": {}}) == "none"
    mixed = arts[:1] + [_fake_run(tmp_path / "s9" / "small", "small", 9, None)]
    with pytest.raises(EntryError, match="on small were trained with a teacher and without one"):
        _training_block(mixed)
    two = arts[:1] + [_fake_run(tmp_path / "s8" / "small", "small", 8, "oracle-mpc")]
    with pytest.raises(EntryError, match="accepted: one teacher, or none"):
        _training_block(two)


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


# --- entries are trusted only for what is re-derived


# tamper -> what the refusal names (the field itself, or the episodes that no longer fit it)
_NAMES = {"evaluation.tasks": "field episodes: must hold", "episodes.seed": "field episodes[1].seed"}


@pytest.mark.parametrize("tamper", sorted(set(TAMPERS) - {"episodes.J_hard"}))  # J is caught by --verify
def test_every_rank_deciding_field_is_re_derived(tamper):
    entry = json.loads((ARCHIVED / "ppo.json").read_text())
    validate_entry(entry, ARCHIVED)
    TAMPERS[tamper](entry)
    with pytest.raises(EntryError, match=re.escape(_NAMES.get(tamper, f"field {tamper}"))) as err:
        validate_entry(entry, ARCHIVED)
    assert "\n" not in str(err.value)


def _one_run_ppo() -> dict:
    """The shipped PPO entry cut to its first training run: a valid provisional entry."""
    entry = json.loads((ARCHIVED / "ppo.json").read_text())
    entry["episodes"] = [e for e in entry["episodes"] if e["run"] == 0]
    entry["artefacts"] = [a for a in entry["artefacts"] if a["run"] == 0]
    entry["evaluation"].update(runs=1, provisional=True)
    validate_entry(entry, ARCHIVED)
    return entry


def test_one_run_learned_entry_cannot_pass_as_heuristic_or_five_runs():
    entry = _one_run_ppo()
    entry["method"]["track"] = "heuristic"
    entry["evaluation"]["provisional"] = False
    with pytest.raises(EntryError, match="field method.track: 'heuristic', but ppo says 'learned'"):
        validate_entry(entry, ARCHIVED)
    entry = _one_run_ppo()
    entry["evaluation"]["provisional"] = False
    with pytest.raises(EntryError, match="field evaluation.provisional: False, re-derived True"):
        validate_entry(entry, ARCHIVED)
    # Five "runs" that are one model played five times: the runs must be independent models.
    entry = _one_run_ppo()
    for r in range(1, 5):
        entry["episodes"] += [{**e, "run": r} for e in entry["episodes"] if e["run"] == 0]
        entry["artefacts"] += [{**a, "run": r} for a in entry["artefacts"] if a["run"] == 0]
    entry["episodes"].sort(key=lambda e: (e["task"], e["run"], e["seed"]))
    entry["evaluation"].update(runs=5, provisional=False)
    with pytest.raises(EntryError, match="field artefacts: two runs have identical model files"):
        validate_entry(entry, ARCHIVED)


def test_only_the_suites_own_reference_entries_are_references():
    greedy = json.loads((ARCHIVED / "greedy.json").read_text())
    validate_entry(greedy, ARCHIVED)
    greedy["episodes"][0]["J_hard"] -= 1.0  # a submitted copy, "improved"
    with pytest.raises(EntryError, match="field method.reference: true, but the entry's episodes block does not match"):
        validate_entry(greedy, ARCHIVED)
    entry = _one_run_ppo()
    entry["method"]["reference"] = True
    with pytest.raises(EntryError, match=r"field method.reference: 'ppo' \(ppo\) is not a reference of"):
        validate_entry(entry, ARCHIVED)


def test_build_refuses_an_entry_of_another_suite(tmp_path, monkeypatch):
    import baselines.leaderboard.build as build_mod

    shutil.copy(ARCHIVED / "stationary.json", tmp_path / "stationary.json")
    monkeypatch.setattr(build_mod, "load_entry", lambda p, suite: load_entry(p, "pe-bench-v0"))
    with pytest.raises(EntryError, match="field evaluation.suite: 'pe-bench-v1'; this leaderboard runs 'pe-bench-v0'"):
        build_mod._method(tmp_path / "stationary.json", "pe-bench-v0")


@pytest.fixture(scope="module")
def archived_entry(tmp_path_factory) -> Path:
    """A partial stationary entry on the archived suite (100 episodes of `small`, not a reference)."""
    out = tmp_path_factory.mktemp("archived") / "stationary.json"
    proc = _evaluate("--leaderboard", "--policy", "stationary", "--tasks", "small", "--suite", ARCHIVE, "--allow-dirty",
                     "--workers", "2", "--out", str(out), "--jobs-cache", str(out.parent / "cache"))
    assert proc.returncode == 0, proc.stderr
    return out


def test_fuzzed_entries_are_refused_in_one_line_or_accepted_never_crash(archived_entry):
    result = fuzz(archived_entry, n=500, seed=0)
    assert result["cases"] == 500 and result["crashed"] == 0, result["crashes"]
    assert result["wrote"] == 0
    assert all(k["refused"] > 0 for k in result["by_kind"].values()), result["by_kind"]


def test_build_leaderboard_and_references_refuse_to_overwrite(tmp_path):
    out = tmp_path / "board"
    (out / "figures").mkdir(parents=True)
    (out / "figures" / "per_task_J.png").write_text("an earlier build")
    proc = _evaluate("--build-leaderboard", "--out", str(out))  # --overwrite is a plain switch: no --no-overwrite
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2 and len(lines) == 1 and "per_task_J.png exists" in lines[0], proc.stderr
    assert "--overwrite" in lines[0]
    assert (out / "figures" / "per_task_J.png").read_text() == "an earlier build"
    assert sorted(p.name for p in out.rglob("*") if p.is_file()) == ["per_task_J.png"]
    proc = _evaluate("--build-references", "--suite", ARCHIVE, "--entries", str(out), "--cache", str(tmp_path / "c"))
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2 and len(lines) == 1 and "--overwrite" in lines[0], proc.stderr
    assert not (tmp_path / "c").exists()


# --- policy errors name the policy

_BAD = """import numpy as np
from baselines.policies.base import Policy


class Bad(Policy):
    name = "bad"
    track = "heuristic"
    value = None

    def act(self, obs, t):
        return self.value if t < 0.05 else np.zeros((obs.shape[0], 2))
"""
_VALUES = {"Shape12": ("np.zeros((1, 2))", "shape (1, 2)"), "Shape24": ("np.zeros((2, 4))", "shape (2, 4)"),
           "NaN": ("np.full((2, 2), np.nan)", "NaN or inf"), "Inf": ("np.full((2, 2), np.inf)", "NaN or inf"),
           "Big": ("np.full((2, 2), 1.5)", "max |a| = 1.5"), "Text": ("np.full((2, 2), 'a')", "dtype <U1"),
           "Ragged": ("[[0.0, 0.0], [0.0]]", "not an array")}


@pytest.fixture
def bad_policies(tmp_path, monkeypatch) -> Path:
    text = _BAD + "".join(f"\n\nclass {k}(Bad):\n    name = {k.lower()!r}\n\n    def act(self, obs, t):\n"
                          f"        return {v} if t > 0.05 else np.zeros((obs.shape[0], 2))\n"
                          for k, (v, _) in _VALUES.items())
    (tmp_path / "badpolicies.py").write_text(text)
    monkeypatch.syspath_prepend(str(tmp_path))
    return tmp_path


def test_a_bad_action_names_the_policy_task_seed_step_and_value(bad_policies):
    from baselines.evaluation.registry import make_policy
    from baselines.evaluation.rollout import PolicyError, run_episode

    cfg = SUITE.task("small").config
    for cls, (_, says) in _VALUES.items():
        with pytest.raises(PolicyError) as err:
            run_episode(cfg, make_policy(f"badpolicies:{cls}"), 20_003)
        msg = str(err.value)
        assert "\n" not in msg and f"badpolicies:{cls}" in msg and "task 'small'" in msg and "seed 20003" in msg
        assert says in msg and "step " in msg and "step 0" not in msg, msg


def test_bad_policy_is_one_line_from_the_cli_and_the_workers(bad_policies):
    env = {"PYTHONPATH": str(bad_policies)}
    proc = _evaluate("--policy", "badpolicies:Shape12", "--scenario", "small", env=env)
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2 and len(lines) == 1 and "shape (1, 2)" in lines[0] and "seed 0" in lines[0], proc.stderr
    proc = _evaluate("--leaderboard", "--policy", "badpolicies:NaN", "--tasks", "small", "--suite", ARCHIVE,
                     "--workers", "2", "--allow-dirty",
                     "--out", str(bad_policies / "nan.json"), "--jobs-cache", str(bad_policies / "c"), env=env)
    errors = [line for line in proc.stderr.splitlines() if "error:" in line]
    assert proc.returncode == 2 and "Traceback" not in proc.stderr and len(errors) == 1, proc.stderr
    assert "badpolicies:NaN" in errors[0] and "task 'small'" in errors[0] and "NaN or inf" in errors[0]
    assert not (bad_policies / "nan.json").exists()


# --- the learned track's contract: no privileged information for a policy that says it uses none

_CHEAT = """from pathlib import Path

import numpy as np
from baselines.policies.base import Policy


class Cheat(Policy):
    name = "cheat"  # the default track (learned) and uses_privileged_info = False

    def __init__(self, marker=""):
        self.marker = marker

    def reset(self, info, seed=None):
        self.a = None
        if self.marker and Path(self.marker).exists():
            try:
                self.a = info.target_a  # the targets' laws: not given to a policy without privileged information
            except Exception:
                pass  # caught: the episode is refused all the same

    def act(self, obs, t):
        return np.zeros((obs.shape[0], 2)) if self.a is None else np.full((obs.shape[0], 2), 0.5)


class Always(Cheat):
    def __init__(self):
        super().__init__(__file__)
"""


def test_a_policy_without_privileged_information_gets_only_the_public_view(tmp_path, monkeypatch):
    from baselines.evaluation.registry import make_policy
    from baselines.evaluation.rollout import PolicyError, run_episode

    (tmp_path / "cheat.py").write_text(_CHEAT)
    monkeypatch.syspath_prepend(str(tmp_path))
    cfg = SUITE.task("small").config
    record, _ = run_episode(cfg, make_policy("cheat:Cheat"), 20_000)  # honest until the marker exists
    assert record.metrics()["J_hard"] > 0
    with pytest.raises(PolicyError) as err:
        run_episode(cfg, make_policy("cheat:Always"), 20_000)
    msg = str(err.value)
    assert "\n" not in msg and "'cheat' (cheat:Always)" in msg and "info.target_a" in msg and "seed 20000" in msg, msg
    assert "task 'small'" in msg and "reset" in msg, msg


def test_a_cheating_outside_policy_is_refused_in_one_line_from_the_cli_the_workers_and_verify(tmp_path, monkeypatch):
    (tmp_path / "cheat.py").write_text(_CHEAT)
    env = {"PYTHONPATH": str(tmp_path)}
    proc = _evaluate("--policy", "cheat:Always", "--scenario", "small", env=env)
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2 and len(lines) == 1 and "info.target_a" in lines[0], proc.stderr
    proc = _evaluate("--leaderboard", "--policy", "cheat:Always", "--tasks", "small", "--suite", ARCHIVE,
                     "--provisional", "--workers", "2", "--out", str(tmp_path / "cheat.json"),
                     "--jobs-cache", str(tmp_path / "c"), env=env)
    errors = [line for line in proc.stderr.splitlines() if "error:" in line]
    assert proc.returncode == 2 and "Traceback" not in proc.stderr and len(errors) == 1, proc.stderr
    assert "cheat:Always" in errors[0] and "info.target_a" in errors[0], proc.stderr
    assert not (tmp_path / "cheat.json").exists()
    # An entry made while the policy played honestly, verified once it reads the targets' laws.
    monkeypatch.syspath_prepend(str(tmp_path))
    marker = tmp_path / "cheat-now"
    out = tmp_path / "entry.json"
    evaluate_entry("cheat:Cheat", [], out, tasks=["small"], provisional=True, policy_kwargs={"marker": str(marker)},
                   workers=1, suite_name=ARCHIVE)
    marker.write_text("")
    proc = _evaluate("--verify", str(out), "--workers", "2", env=env)
    errors = [line for line in proc.stderr.splitlines() if "error:" in line]
    assert proc.returncode == 2 and "Traceback" not in proc.stderr and len(errors) == 1, proc.stderr
    assert "cheat:Cheat" in errors[0] and "info.target_a" in errors[0], proc.stderr


_REBUILD = """import numpy as np
from baselines.policies.base import Policy
from pe_env.env import PursuitEvasionEnv


class Rebuild(Policy):
    name = "rebuild"  # the default track (learned) and uses_privileged_info = False

    def reset(self, info, seed=None):  # re-draws the episode from the public configuration and the seed it gets
        env = PursuitEvasionEnv(info.config)
        env.reset(seed=seed)
        self.seen = seed, env.privileged.target_a.copy(), env.privileged.target_b.copy()

    def act(self, obs, t):
        return np.zeros((obs.shape[0], 2))


class Planner(Rebuild):
    name = "rebuild-privileged"
    track = "planner"
    uses_privileged_info = True
"""


def test_a_learned_policy_cannot_redraw_the_episode_from_its_seed(tmp_path, monkeypatch):
    from baselines.evaluation.registry import make_policy
    from baselines.evaluation.rollout import own_seed, run_episode

    (tmp_path / "rebuild.py").write_text(_REBUILD)
    monkeypatch.syspath_prepend(str(tmp_path))
    cfg = SUITE.task("small").config
    seeds = []
    for _ in range(2):
        policy = make_policy("rebuild:Rebuild")
        record, _ = run_episode(cfg, policy, 20_000)
        seed, a, b = policy.seen
        assert seed != 20_000 and not np.allclose(a, record.target_a) and not np.allclose(b, record.target_b)
        seeds.append(seed)
    assert seeds[0] == seeds[1] == own_seed(20_000)  # its own randomness reproduces
    assert own_seed(20_001) != own_seed(20_000)
    planner = make_policy("rebuild:Planner")  # a privileged policy gets the episode's seed: the re-draw works
    record, _ = run_episode(cfg, planner, 20_000)
    seed, a, b = planner.seen
    assert seed == 20_000 and np.array_equal(a, record.target_a) and np.array_equal(b, record.target_b)


def test_shipped_learned_policies_play_under_the_contract():
    played = set()
    for f in sorted(ENTRIES.glob("*.json")):
        entry = load_entry(f)
        policy = entry["method"]["policy"]
        if entry["method"]["track"] != "learned" or not _importable(OTHER_VENV.get(policy, "json")):
            continue
        from baselines.evaluation.registry import policy_class

        assert not policy_class(policy).uses_privileged_info, f.name
        first = min((e["task"], e["run"], e["seed"]) for e in entry["episodes"])
        assert verify_entry(f, workers=1, episodes={first}) is None, f.name
        played.add(policy)
    assert "ppo" in played


# --- long work survives a kill


def _wait_for_lines(path: Path, count: int, proc: subprocess.Popen, limit_s: float = 120.0) -> None:
    deadline = time.monotonic() + limit_s
    while time.monotonic() < deadline and proc.poll() is None:
        files = list(path.glob("*.jsonl"))
        if files and files[0].read_text().count("\n") >= count:
            return
        time.sleep(0.02)
    raise AssertionError(f"the evaluation ended or stalled before {count} cached records (rc {proc.poll()})")


def test_leaderboard_killed_and_rerun_writes_a_byte_identical_entry(tmp_path):
    args = ["--leaderboard", "--policy", "greedy", "--tasks", "small", "--suite", ARCHIVE, "--workers", "1",
            "--allow-dirty"]
    count = load_suite(ARCHIVE).task("small").test.count
    clean = tmp_path / "clean.json"
    proc = _evaluate(*args, "--out", str(clean), "--jobs-cache", str(tmp_path / "c0"))
    assert proc.returncode == 0, proc.stderr
    killed, cache = tmp_path / "killed.json", tmp_path / "c1"
    child = subprocess.Popen([sys.executable, str(ROOT / "evaluate.py"), *args, "--out", str(killed),
                              "--jobs-cache", str(cache)], cwd=ROOT, stdout=subprocess.DEVNULL,
                             stderr=subprocess.DEVNULL)
    try:
        _wait_for_lines(cache, 10, child)
        child.send_signal(signal.SIGKILL)
    finally:
        child.wait(timeout=60)
    assert child.returncode == -signal.SIGKILL and not killed.exists()
    done = next(cache.glob("*.jsonl")).read_text().count("\n")
    assert 10 <= done < count
    proc = _evaluate(*args, "--out", str(killed), "--jobs-cache", str(cache))
    assert proc.returncode == 0, proc.stderr
    assert f"{done} of {count} episodes cached" in proc.stderr
    assert killed.read_bytes() == clean.read_bytes()
    assert not list(cache.glob("*.jsonl"))  # removed once the entry is written




def test_a_cache_line_torn_by_a_kill_is_dropped_and_the_next_record_starts_a_line(tmp_path):
    from baselines.leaderboard.jobs import append_record, read_records

    path = tmp_path / "c.jsonl"
    append_record(path, {"seed": 1})
    with path.open("a") as fh:
        fh.write('{"seed": 2, "J_ha')  # what a SIGKILL during a write leaves
    assert read_records(path) == [{"seed": 1}]
    append_record(path, {"seed": 3})
    assert read_records(path) == [{"seed": 1}, {"seed": 3}]


_DIE_ALWAYS = """import os

from dieonce import DieOnce


class DieAlways(DieOnce):
    def reset(self, info, seed=None):
        if seed == 20002:
            os._exit(1)
"""


def test_the_process_pool_retries_a_job_whose_worker_died_and_the_entry_is_the_same(tmp_path, monkeypatch, capsys):
    from baselines.evaluation.rollout import PolicyError

    (tmp_path / "dieonce.py").write_text(FAULTY_POLICIES)
    (tmp_path / "diealways.py").write_text(_DIE_ALWAYS)
    monkeypatch.syspath_prepend(str(tmp_path))  # the pool's workers fork from this process
    marker = tmp_path / "died"
    faulty = evaluate_entry("dieonce:DieOnce", [], tmp_path / "faulty.json", tasks=["small"],
                            policy_kwargs={"marker": str(marker)}, workers=2, suite_name=ARCHIVE)
    assert marker.exists()  # a worker did die
    retries = [line for line in capsys.readouterr().err.splitlines() if "a worker process died" in line]
    assert 1 <= len(retries) <= 2, retries  # one line per job the pool was playing, the one that died among them
    assert any("retry 1 of 3 of task 'small', run 0, seed 20002," in line for line in retries), retries
    clean = evaluate_entry("dieonce:DieOnce", [], tmp_path / "clean.json", tasks=["small"],
                           policy_kwargs={"marker": str(marker)}, workers=1, suite_name=ARCHIVE)
    assert faulty == clean
    assert (tmp_path / "faulty.json").read_bytes() == (tmp_path / "clean.json").read_bytes()
    with pytest.raises(PolicyError, match=r"seed 20002\b.*: the worker process playing (it|one of them) died 4 times") \
            as err:
        evaluate_entry("diealways:DieAlways", [], tmp_path / "always.json", tasks=["small"],
                       policy_kwargs={"marker": str(marker)}, workers=2, suite_name=ARCHIVE)
    assert "\n" not in str(err.value) and not (tmp_path / "always.json").exists()


def test_ray_retries_a_job_whose_worker_died_and_the_entry_is_the_same(tmp_path):
    ray = pytest.importorskip("ray")
    from baselines.evaluation.rollout import PolicyError

    ray.shutdown()  # a Ray started by an earlier test has workers that cannot see this test's module

    (tmp_path / "dieonce.py").write_text(FAULTY_POLICIES)
    marker = tmp_path / "died"
    sys.path.insert(0, str(tmp_path))
    os.environ["PYTHONPATH"] = os.pathsep.join([str(tmp_path), os.environ.get("PYTHONPATH", "")])
    try:
        faulty = evaluate_entry("dieonce:DieOnce", [], tmp_path / "faulty.json", tasks=["small"],
                                policy_kwargs={"marker": str(marker)}, workers=2, backend="ray", suite_name=ARCHIVE)
        assert marker.exists()  # a worker did die
        clean = evaluate_entry("dieonce:DieOnce", [], tmp_path / "clean.json", tasks=["small"],
                               policy_kwargs={"marker": str(marker)}, workers=1, suite_name=ARCHIVE)
        said = []  # a bad action: the same one line from Ray's workers, the process pool and this process
        for kw in ({"workers": 2, "backend": "ray"}, {"workers": 2}, {"workers": 1}):
            with pytest.raises(PolicyError) as err:
                evaluate_entry("dieonce:NaNOnce", [], tmp_path / "nan.json", tasks=["small"], suite_name=ARCHIVE, **kw)
            said.append(str(err.value))
        assert said[0] == said[1] == said[2] and "seed 20005" in said[0] and "NaN or inf" in said[0], said
        assert not (tmp_path / "nan.json").exists()
    finally:
        sys.path.remove(str(tmp_path))
        os.environ["PYTHONPATH"] = os.environ["PYTHONPATH"].split(os.pathsep, 1)[1]
        ray.shutdown()
    assert faulty == clean
    assert (tmp_path / "faulty.json").read_bytes() == (tmp_path / "clean.json").read_bytes()


# --- no entry on the board rots

# The current board (the default suite): per (task, run), the first two test seeds, one on the largest
# task. By the cost of an episode measured on the idle 2-core machine (CPU s): planners (the privileged
# track; the v1 oracle took 100-170 s on paper / random and about 30 s on large) play only the smallest
# task; greedy-avoid takes 9 s on large, 1.3 s on paper / random; ppo 5 runs × 3 tasks × 2 seeds at about
# 0.5 s. About 40 s for six entries on an idle machine; measured on the shared one at load 20 (workers=1,
# no pool to start): 31 s for pe-bench-v2's five entries (greedy-avoid 18 s of it). Older suites' archived
# boards: one seed of the smallest task per run.
SAMPLE_SEEDS = 2


def _rot_sample(entry: dict, current: bool) -> set[tuple[str, int, int]]:
    suite = load_suite(entry["evaluation"]["suite"])
    size = {t: (suite.task(t).config.n_agents, suite.task(t).config.n_steps) for t in suite.tasks}
    smallest, largest = min(size, key=size.get), max(size, key=size.get)
    ev = entry["evaluation"]
    tasks = ev["tasks"] if current and entry["method"]["track"] != "planner" else [smallest]
    return {(t, r, s) for t in tasks if t in ev["tasks"] for r in range(ev["runs"])
            for s in list(suite.task(t).test.seeds)[:SAMPLE_SEEDS if current and t != largest else 1]}


# Policies whose library lives in its own virtual env (docs/clients.md, docs/rllib.md): the module they need.
OTHER_VENV = {"benchmarl": "benchmarl", "rllib": "ray.rllib"}


def _importable(module: str) -> bool:
    try:
        importlib.import_module(module)
    except ImportError:
        return False
    return True


@pytest.mark.parametrize("name", sorted(BOARDS))
def test_shipped_entries_still_reproduce_on_a_fixed_sample(name):
    files = sorted(BOARDS[name][0].glob("*.json"))
    assert files, f"no entries in {BOARDS[name][0]}"
    for f in files:
        entry = load_entry(f)
        if not _importable(OTHER_VENV.get(entry["method"]["policy"], "json")):
            continue  # re-run in its own virtual env (tests/test_benchmarl.py, tests/test_rllib.py)
        sample = _rot_sample(entry, current=name == SUITE.name)
        assert sample, f.name
        assert verify_entry(f, workers=1, episodes=sample) is None, f.name


# --- submitting


_MODEL_POLICY = (
    "import json\nfrom pathlib import Path\n\nimport numpy as np\nfrom baselines.policies.base import Policy\n\n\n"
    "class Const(Policy):\n    name = 'const'\n\n    def __init__(self, model):\n"
    "        self.v = json.loads((Path(model) / 'speed.json').read_text())['v']\n\n"
    "    def act(self, obs, t):\n        return np.full((obs.shape[0], 2), self.v, dtype=np.float32)\n")


SUBMIT_SUITE = SUITE.name


def test_submit_verifies_copies_rebuilds_and_refuses_to_overwrite(tmp_path, monkeypatch):
    board = tmp_path / "board"
    (board / "leaderboard" / "entries").mkdir(parents=True)
    shutil.copy(BOARDS[SUBMIT_SUITE][0] / "greedy.json", board / "leaderboard" / "entries")
    (tmp_path / "submitpolicy.py").write_text(_MODEL_POLICY)
    monkeypatch.syspath_prepend(str(tmp_path))  # load_entry below imports the policy to re-derive its track
    model = tmp_path / "outside" / "run0"
    model.mkdir(parents=True)
    (model / "speed.json").write_text('{"v": 0.2}')
    entry = tmp_path / "outside" / "const.json"
    env = {"PYTHONPATH": str(tmp_path)}
    proc = _evaluate("--leaderboard", "--policy", "submitpolicy:Const", "--model", str(model), "--tasks", "small",
                     "--provisional", "--name", "const", "--workers", "1", "--suite", SUBMIT_SUITE, "--out", str(entry),
                     env=env)
    assert proc.returncode == 0, proc.stderr
    assert "per task: small s = " in proc.stdout and "--submit" in proc.stdout
    args = ["--entries", str(board / "leaderboard" / "entries"), "--out", str(board), "--workers", "1", "--suite",
            SUBMIT_SUITE]
    proc = _evaluate("--submit", str(entry), *args, env=env)
    assert proc.returncode == 0, proc.stderr
    assert "every episode re-ran equal" in proc.stdout and "small s = " in proc.stdout, proc.stdout
    assert "entry-const.html" in proc.stdout
    copied = board / "leaderboard" / "entries" / "const.json"
    assert load_entry(copied)["artefacts"][0]["path"] == "../models/const/run0"
    assert (board / "leaderboard" / "models" / "const" / "run0" / "speed.json").read_text() == '{"v": 0.2}'
    payload = json.loads((board / "leaderboard.json").read_text())
    assert {m["name"] for m in payload["methods"]} == {"greedy", "const"}
    assert (board / "site" / "entry-const.html").is_file() and not (board / "leaderboard" / "site").exists()
    assert "![Per-task J](figures/per_task_J.png)" in (board / "LEADERBOARD.md").read_text()
    before = copied.read_bytes()
    proc = _evaluate("--submit", str(entry), *args, env=env)  # the name is taken now
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2 and len(lines) == 1 and "exists" in lines[0], proc.stderr
    assert copied.read_bytes() == before
    tampered = json.loads(entry.read_text())
    tampered["method"]["name"] = "const-2"
    tampered["episodes"][5]["J_hard"] += 1e-3
    bad = entry.with_name("const-2.json")
    bad.write_text(json.dumps(tampered))
    proc = _evaluate("--submit", str(bad), *args, env=env)
    assert proc.returncode == 2 and "does not verify" in proc.stderr and "J_hard" in proc.stderr, proc.stderr
    assert not (board / "leaderboard" / "entries" / "const-2.json").exists()
    assert not (board / "leaderboard" / "models" / "const-2").exists()
    assert not (board / "leaderboard" / "policies" / "const-2").exists()
    # The policy's code stays with the entry: the board rebuilds and the entry verifies without the outside module.
    kept = board / "leaderboard" / "policies" / "const" / "submitpolicy.py"
    assert kept.read_text() == _MODEL_POLICY and load_entry(copied)["method"]["code"]["path"] == "../policies/const"
    (tmp_path / "submitpolicy.py").unlink()
    built = (board / "leaderboard.json").read_bytes()
    proc = _evaluate("--build-leaderboard", "--overwrite", *args[:4], "--suite", SUBMIT_SUITE)
    assert proc.returncode == 0 and (board / "leaderboard.json").read_bytes() == built, proc.stderr
    proc = _evaluate("--verify", str(copied), "--workers", "2")
    assert proc.returncode == 0 and "every per-episode record matches" in proc.stdout, proc.stderr


def test_rank_of_the_shipped_board():
    from baselines.leaderboard.submit import rank_of

    payload = json.loads((ROOT / "leaderboard.json").read_text())
    ranked = sorted((m for m in payload["methods"] if m["ranked"]), key=lambda m: -m["IQM"]["point"])
    best = ranked[0]
    assert rank_of(payload, best["name"])[:3:2] == (1, 1)
    worst = rank_of(payload, ranked[-1]["name"])
    assert worst[0] == worst[1] == len(ranked) and worst[2] == worst[3]
