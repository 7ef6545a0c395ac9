"""evaluate.py and train.py: a bad input ends in one line naming the flag (exit code 2, no traceback),
--out is never overwritten silently, and metrics.json carries a summary and its provenance."""

from __future__ import annotations

import importlib.util
import json
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from baselines.evaluation.provenance import package_versions

ROOT = Path(__file__).resolve().parents[1]
# Small enough that a case wrongly accepted finishes in seconds, in a temporary folder, instead of training for hours.
TRAIN_FAST = ("--scenario", "small", "--total-timesteps", "256", "--n-envs", "2", "--eval-freq", "0",
              "--references", "", "--no-progress-bar")
EVAL_FAST = ("--policy", "stationary", "--scenario", "small")
requires_rl = pytest.mark.skipif(importlib.util.find_spec("stable_baselines3") is None,
                                 reason="train.py and ppo need the rl extra")


def _run(script: str, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, script, *args], cwd=ROOT, capture_output=True, text=True, timeout=120,
                          check=False)


def _assert_usage_error(res: subprocess.CompletedProcess, *names: str) -> None:
    lines = res.stderr.splitlines()
    assert res.returncode == 2, res.stderr
    assert len(lines) == 1 and lines[0].strip(), res.stderr
    assert "Traceback" not in res.stderr
    for name in names:
        assert name in lines[0], lines[0]


@pytest.fixture
def paths(tmp_path: Path) -> dict[str, str]:
    """Placeholders in the cases: a file, a non-empty directory, a missing path, a hyperparameter file without
    the scenario and a path for --out that a refused call must not create."""
    (tmp_path / "file.txt").write_text("x")
    (tmp_path / "full").mkdir()
    (tmp_path / "full" / "keep.txt").write_text("x")
    (tmp_path / "hp.yml").write_text("other: {n_envs: 2, n_timesteps: 256}\n")
    return {"<file>": str(tmp_path / "file.txt"), "<full>": str(tmp_path / "full"),
            "<missing>": str(tmp_path / "nope"), "<hp>": str(tmp_path / "hp.yml"), "<new>": str(tmp_path / "new"),
            "<new.json>": str(tmp_path / "new.json")}


@pytest.mark.parametrize(("args", "flag"), [
    (("--config", "not json"), "--config"),
    (("--config", "[1,2]"), "--config"),
    (("--config", '{"n_agents": 0}'), "--config"),
    (("--seed", "-1"), "--seed"),
    (("--episodes", "0"), "--episodes"),
    (("--episodes", "-3"), "--episodes"),
    (("--policy", "greedy", "--model", "<full>"), "--model"),
    (("--policy", "greedy", "--free-start"), "--free-start"),
    (("--policy", "nosuch"), "--policy"),
    (("--policy", "rllib"), "--model RUN_DIR"),  # no shipped RLlib model: it says what to pass
    (("--policy", "benchmarl"), "--model RUN_DIR"),  # nor a BenchMARL one
    (("--policy", "benchmarl", "--model", "<full>"), "--model"),  # not an experiment folder (or no benchmarl here)
    (("--out", "<file>"), "--out"),
    (("--out", "<full>"), "--out"),
    (("--policy", "greedy", "--policy-kwargs", "[1]"), "--policy-kwargs"),
    (("--policy", "greedy", "--policy-kwargs", '{"hld": 0.5}'), "--policy-kwargs"),
    (("--policy", "greedy", "--policy-kwargs", '{"hold": 2}'), "--policy-kwargs"),
    (("--policy", "oracle-mpc", "--policy-kwargs", '{"every": 0}'), "every=0"),
    (("--policy", "ppo", "--policy-kwargs", '{"model": "x"}'), "--policy-kwargs"),
    (("--leaderboard", "--policy", "greedy", "--policy-kwargs", '{"hld": 0.5}', "--out", "<new.json>"),
     "--policy-kwargs"),
])
def test_evaluate_refuses_bad_input_in_one_line(paths, args, flag):
    res = _run("evaluate.py", *EVAL_FAST, *(paths.get(a, a) for a in args))
    _assert_usage_error(res, flag)
    assert (Path(paths["<full>"]) / "keep.txt").is_file()


@requires_rl
@pytest.mark.parametrize(("args", "flag"), [
    (("--config", "not json"), "--config"),
    (("--config", "[1,2]"), "--config"),
    (("--config", '{"n_agents": 0}'), "--config"),
    (("--seed", "-1"), "--seed"),
    (("--seed", "9999"), "--seed"),  # copies 9999 and 10000: the second is a dev seed
    (("--total-timesteps", "0"), "--total-timesteps"),
    (("--total-timesteps", "-5"), "--total-timesteps"),
    (("--n-envs", "0"), "--n-envs"),
    (("--eval-episodes", "0"), "--eval-episodes"),
    (("--out", "<file>"), "--out"),
    (("--out", "<full>"), "--out"),
    (("--hyperparams", "<missing>"), "--hyperparams"),
    (("--hyperparams", "<hp>"), "--hyperparams"),
    (("--scenario", "nope"), "--scenario"),
    (("--mode", "nope"), "--mode"),
    (("--device", "nope"), "--device"),
    (("--device", "cuda:99"), "--device"),  # a torch device, but not on this machine
    (("--references", "greedy,bogus"), "--references"),
    (("--resume", "<full>"), "--resume"),  # not a run directory
    (("--backend", "nope"), "--backend"),
    (("--num-env-runners", "-1"), "--num-env-runners"),
    (("--num-env-runners", "2"), "--num-env-runners"),  # an RLlib flag given to the SB3 path
    (("--recipe", "nope"), "--recipe"),
    # Without ray[rllib]: where to get it; with it: the mode RLlib does not train. Both name --backend.
    (("--backend", "rllib", "--mode", "centralised"), "--backend"),
    (("--backend", "benchmarl", "--mode", "centralised"), "--backend"),
])
def test_train_refuses_bad_input_in_one_line_before_any_work(paths, args, flag):
    res = _run("train.py", *TRAIN_FAST, "--out", paths["<new>"], *(paths.get(a, a) for a in args))
    _assert_usage_error(res, flag)
    assert not Path(paths["<new>"]).exists()
    assert (Path(paths["<full>"]) / "keep.txt").is_file()


def test_evaluate_out_is_cleared_only_with_overwrite_and_metrics_json_has_summary_and_provenance(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / "stale.txt").write_text("from an earlier run")
    _assert_usage_error(_run("evaluate.py", *EVAL_FAST, "--episodes", "2", "--out", str(out)), "--out", "--overwrite")
    assert (out / "stale.txt").is_file()
    res = _run("evaluate.py", *EVAL_FAST, "--episodes", "2", "--out", str(out), "--overwrite")
    assert res.returncode == 0, res.stderr
    assert not (out / "stale.txt").exists()
    payload = json.loads((out / "metrics.json").read_text())
    assert payload["policy"] == "stationary" and len(payload["episodes"]) == 2
    assert payload["pe_env_version"] == package_versions()["pe_env"]
    assert re.fullmatch(r"[0-9a-f]{40}(-dirty)?", payload["git_commit"]), payload["git_commit"]
    j = [e["J_hard"] for e in payload["episodes"]]
    assert payload["summary"]["J_hard"] == pytest.approx({"mean": np.mean(j), "std": np.std(j, ddof=1), "n": 2})
    assert "seed" not in payload["summary"] and set(payload["summary"]) >= {"J_smooth", "energy", "m_bar", "n_bar"}


def test_policy_kwargs_reach_the_policy():
    said = [_run("evaluate.py", "--policy", "greedy", "--scenario", "small", "--seed", "20000", *extra)
            for extra in ((), ("--policy-kwargs", '{"hold": 0.5}'))]
    assert all(r.returncode == 0 for r in said), [r.stderr for r in said]
    rows = [r.stdout.splitlines()[-1].split() for r in said]
    assert rows[0][0] == rows[1][0] == "20000" and rows[0][1] != rows[1][1], rows  # another hold, another J


def test_summary_std_is_null_with_one_episode():
    from baselines.evaluation.rollout import summarise

    summary = summarise([{"seed": 0, "J_hard": 3.0, "converged": True, "status": "ok"}])
    assert summary == {"J_hard": {"mean": 3.0, "std": None, "n": 1}}


@pytest.fixture(scope="module")
def trained_run(tmp_path_factory) -> Path:
    """A tiny train.py run on 'small', written over a non-empty --out with --overwrite."""
    run = tmp_path_factory.mktemp("train") / "run"
    run.mkdir()
    (run / "stale.txt").write_text("from an earlier run")
    _assert_usage_error(_run("train.py", *TRAIN_FAST, "--out", str(run)), "--out", "--overwrite")
    assert (run / "stale.txt").is_file()
    res = _run("train.py", *TRAIN_FAST, "--out", str(run), "--overwrite")
    assert res.returncode == 0, res.stderr
    return run


@requires_rl
def test_train_out_is_cleared_only_with_overwrite(trained_run):
    assert not (trained_run / "stale.txt").exists()
    assert (trained_run / "best_model.zip").is_file() and (trained_run / "evaluations.json").is_file()


@requires_rl
def test_evaluate_names_a_missing_or_corrupt_model_file_and_a_model_for_another_game(trained_run, tmp_path):
    ppo = ("--policy", "ppo", "--scenario", "small")
    _assert_usage_error(_run("evaluate.py", *ppo, "--model", str(tmp_path / "nope")), "--model")
    broken = tmp_path / "broken"
    shutil.copytree(trained_run, broken)
    data = (broken / "best_model.zip").read_bytes()
    (broken / "best_model.zip").write_bytes(data[: len(data) // 2])
    _assert_usage_error(_run("evaluate.py", *ppo, "--model", str(broken)), "--model", "best_model.zip")
    _assert_usage_error(_run("evaluate.py", "--policy", "ppo", "--scenario", "random", "--model", str(trained_run)),
                        "--model", "(N, M, P)")


@requires_rl
def test_leaderboard_names_a_model_for_another_game_in_one_line_before_any_episode(trained_run, tmp_path):
    """Issue 39's `--leaderboard --policy ppo --model runs/small --provisional`: a model of `small` on every task."""
    from baselines.evaluation.rollout import PolicyError
    from baselines.leaderboard.jobs import job_of, run_job

    entry = tmp_path / "entry.json"
    res = _run("evaluate.py", "--leaderboard", "--policy", "ppo", "--model", str(trained_run), "--provisional",
               "--workers", "2", "--out", str(entry), "--jobs-cache", str(tmp_path / "cache"))
    _assert_usage_error(res, "--model", "task 'paper'", "(N, M, P) = (2, 2, 1)", "accepted:")
    assert not entry.exists()
    # A worker says the same in one line (--verify plays its jobs without the check before them).
    with pytest.raises(PolicyError, match=r"task 'large', run 0 \(--model .*\(N, M, P\) = \(2, 2, 1\)"):
        run_job(job_of("large", "ppo", {"model": str(trained_run)}, 0, 20000, "pe-bench-v2"))


def test_leaderboard_refuses_a_dirty_checkout_unless_the_entry_is_provisional_or_allow_dirty(tmp_path, monkeypatch,
                                                                                             capsys):
    from baselines.evaluation import evaluate
    from baselines.leaderboard import entries

    def reached(*args, **kwargs):
        raise entries.EntryError("the evaluation was reached")

    monkeypatch.setattr(evaluate, "git_commit", lambda: "0123456789ab" + "0" * 28 + "-dirty")
    monkeypatch.setattr(entries, "evaluate_entry", reached)  # what the check lets through goes no further

    def said(*args: str) -> str:
        with pytest.raises(SystemExit) as ended:
            evaluate.main(["--leaderboard", "--tasks", "small", "--out", str(tmp_path / "e.json"), *args])
        lines = capsys.readouterr().err.strip().splitlines()
        assert ended.value.code == 2 and len(lines) == 1, lines
        return lines[0]

    refused = said("--policy", "greedy")
    assert "uncommitted changes" in refused and "0123456789ab" in refused, refused
    assert "--provisional" in refused and "--allow-dirty" in refused, refused
    assert "uncommitted changes" in said("--policy", "greedy", "--provisional")  # a heuristic is never provisional
    assert "was reached" in said("--policy", "greedy", "--allow-dirty")
    assert "was reached" in said("--policy", "ppo", "--model", str(tmp_path), "--provisional")
    monkeypatch.setattr(evaluate, "git_commit", lambda: "0" * 40)
    assert "was reached" in said("--policy", "greedy")


@requires_rl
def test_ship_says_what_it_replaces_and_leaves_no_file_of_the_old_model(tmp_path, capsys):
    from baselines.training.sb3 import ship

    run, dest = tmp_path / "run", tmp_path / "models" / "small"
    run.mkdir()
    (run / "best_model.zip").write_text("new")
    ship(run, dest)
    assert "shipping to" in capsys.readouterr().out
    (dest / "training_curve.png").write_text("old")
    ship(run, dest)
    printed = capsys.readouterr().out
    assert f"replacing {dest}" in printed and "best_model.zip" in printed and "training_curve.png" in printed
    assert (dest / "best_model.zip").read_text() == "new" and not (dest / "training_curve.png").exists()


@pytest.mark.parametrize("script, modes", [
    ("evaluate.py", ("--leaderboard", "--verify", "--submit", "--build-leaderboard", "--build-references")),
    ("train.py", ("--mode", "--recipe", "--ship", "--resume", "--backend")),
])
def test_help_groups_modes_shows_each_default_once_and_gives_an_example_per_mode(script, modes):
    if script == "train.py" and importlib.util.find_spec("stable_baselines3") is None:
        pytest.skip("train.py needs the rl extra")
    proc = _run(script, "--help")
    assert proc.returncode == 0, proc.stderr
    text = " ".join(proc.stdout.split())  # argparse wraps lines
    assert "(default: None)" not in text and "(default: False)" not in text and "(default: )" not in text
    assert not re.search(r"default[^()]*\) \(default", text), "a default shown twice"
    assert "--no-overwrite" not in text and "--no-leaderboard" not in text and "--no-ship" not in text
    sections = re.findall(r"^(\S[^\n]*):\n", proc.stdout, re.M)
    assert len(sections) >= 4, sections  # options plus the groups
    ungrouped = proc.stdout.split("options:\n")[1].split("\n\n")[0]
    assert re.findall(r"^  (-\S+)", ungrouped, re.M) == ["-h,"], ungrouped  # every flag sits in its group
    examples = proc.stdout.split("examples, one per mode:")[1]
    for mode in modes:
        assert mode in examples, mode
