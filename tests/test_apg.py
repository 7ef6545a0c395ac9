"""APG (``train.py --backend apg``): a tiny run end to end, the gradient through the game, resume, refused settings,
and the policy's learned-track contract."""

from __future__ import annotations

import json
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

import pe_env
from baselines.cli import UsageError
from baselines.evaluation.rollout import run_episode
from baselines.policies.apg import ActorNet, APGPolicy, load_apg_run, make_features
from baselines.training import apg
from baselines.training.rundir import EVAL_SEED, TrainArgs
from baselines.training.train import train

ROOT = Path(__file__).resolve().parents[1]
SMALL = pe_env.make_config("small")
TINY = {"n_envs": 4, "iterations": 4, "net": {"width": 16, "depth": 1}}
PER_ITERATION = 4 * SMALL.n_steps * SMALL.n_agents  # agent-steps of one whole-episode iteration at B = 4

torch.set_num_threads(1)


def _hyperparams(tmp: Path, block: dict, name: str = "apg.yml") -> str:
    path = tmp / name
    path.write_text(json.dumps({"small": block}))  # JSON is YAML
    return str(path)


def _args(tmp: Path, out: str, block: dict | None = None, **kw) -> TrainArgs:
    return TrainArgs(backend="apg", scenario="small", hyperparams=_hyperparams(tmp, block or TINY, f"{out}.yml"),
                     out=str(tmp / out), eval_episodes=3, eval_freq=2 * PER_ITERATION, references="",
                     progress_bar=False, **kw)


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory) -> Path:
    return train(_args(tmp_path_factory.mktemp("apg"), "run"))


def test_tiny_run_writes_a_run_that_evaluate_plays(tiny_run):
    ev = json.loads((tiny_run / "evaluations.json").read_text())
    assert [h["iteration"] for h in ev["history"]] == [0, 2, 4]
    assert [h["timesteps"] for h in ev["history"]] == [0, 2 * PER_ITERATION, 4 * PER_ITERATION]
    assert all(np.isfinite(h["J_mean"]) and h["wall_s"] >= 0 for h in ev["history"])
    assert [r["iteration"] for r in ev["iterations"]] == [1, 2, 3, 4]
    alphas = [r["alpha"] for r in ev["iterations"]]
    assert alphas[0] == pytest.approx(3.0) and alphas[-1] == pytest.approx(100.0) and np.all(np.diff(alphas) > 0)
    assert "train_seconds" in ev and (tiny_run / "training_curve.png").is_file()
    args = json.loads((tiny_run / "args.json").read_text())
    assert args["backend"] == "apg" and args["target_acc"] is True
    res = subprocess.run([sys.executable, "evaluate.py", "--policy", "apg", "--model", str(tiny_run), "--scenario",
                          "small", "--episodes", "3", "--seed", str(EVAL_SEED)], cwd=ROOT, capture_output=True,
                         text=True, timeout=120, check=False)
    assert res.returncode == 0, res.stderr
    mean = next(line for line in res.stdout.splitlines() if line.strip().startswith("mean"))
    # evaluate.py replays the dev seeds with the best model: the J that model selection recorded.
    best = min(ev["history"], key=lambda h: h["J_mean"])
    assert float(mean.split()[1]) == pytest.approx(best["J_mean"], abs=2e-3)


def test_the_policy_reads_observations_only_and_plays_as_training_scored_it(tiny_run):
    assert APGPolicy.track == "learned" and APGPolicy.uses_privileged_info is False
    policy = APGPolicy(model=str(tiny_run), which="final")
    ev = json.loads((tiny_run / "evaluations.json").read_text())
    for k in range(2):  # through the harness, which hands a PublicInfo: any privileged read ends the episode
        record, _ = run_episode(SMALL, policy, EVAL_SEED + k)
        assert record.metrics()["J_hard"] == pytest.approx(ev["history"][-1]["J"][k], abs=1e-6)
    with pytest.raises(ValueError, match="needs --model"):
        APGPolicy()
    with pytest.raises(ValueError, match=r"\(N, M, P\)"):
        policy.check_config(pe_env.make_config("random"))


def _net(target_acc: bool = True) -> tuple[ActorNet, object]:
    torch.manual_seed(0)
    features = make_features(SMALL, {"agent_ids": True, "sort_targets": "index", "claims": False,
                                     "target_acc": target_acc})
    spec = replace(apg.APGSpec(), width=16, depth=1)
    return apg._actor_net(SMALL, features, spec).double(), features


@pytest.mark.parametrize("target_acc", [True, False])
def test_gradient_of_the_smooth_return_is_finite_and_nonzero(target_acc):
    net, features = _net(target_acc)
    j = apg.episode_smooth_cost(net, features, seed=0, num_envs=4, alpha=10.0).mean()
    grads = torch.autograd.grad(j, list(net.parameters()))
    flat = torch.cat([g.reshape(-1) for g in grads])
    assert torch.isfinite(flat).all() and float(flat.norm()) > 1e-6
    assert all(float(g.abs().max()) > 0 for g in grads)  # every layer moves the cost


@pytest.mark.parametrize("obs_grad", [True, False])
def test_one_gradient_step_lowers_the_smooth_cost_of_a_fixed_batch(obs_grad):
    net, features = _net()
    before = apg.episode_smooth_cost(net, features, seed=0, num_envs=4, alpha=10.0, obs_grad=obs_grad).mean()
    params = list(net.parameters())
    grads = torch.autograd.grad(before, params)
    norm = torch.sqrt(sum((g ** 2).sum() for g in grads))
    with torch.no_grad():
        for p, g in zip(params, grads):
            p -= 0.05 * g / norm  # a short step down the gradient
        after = apg.episode_smooth_cost(net, features, seed=0, num_envs=4, alpha=10.0, obs_grad=obs_grad).mean()
    assert float(after) < float(before.detach()) - 1.0  # measured: 121.7 -> 116.4


def test_the_observation_gradient_follows_sorted_target_blocks():
    """With sorted targets the input's observation block is the observation with its target blocks permuted:
    the straight-through input has SlotFeatures' values and the permutation's derivative."""
    features = make_features(SMALL, {"agent_ids": True, "sort_targets": "nearest", "claims": False,
                                     "target_acc": False})
    env = pe_env.torch_batched_env("small", num_envs=3)
    obs = env.reset(seed=5).requires_grad_(True)
    block = apg._observation_block(features, obs, obs.detach().numpy())
    want = features(obs.detach().numpy())[..., :obs.shape[-1]]
    np.testing.assert_array_equal(block.detach().numpy(), want)
    (grad,) = torch.autograd.grad(block.sum(), obs)
    np.testing.assert_array_equal(grad.numpy(), np.ones(obs.shape, np.float32))


class _Killed(Exception):
    pass


def test_resume_continues_the_iteration_count_and_ends_as_if_never_killed(tmp_path, monkeypatch):
    block = {**TINY, "window": 16, "critic": {"width": 8, "depth": 1, "learning_rate": 1e-3, "epochs": 2}}
    per = 4 * 16 * SMALL.n_agents  # a window's agent-steps: one checkpoint an iteration
    whole = train(_args(tmp_path, "whole", block, checkpoint_freq=per))
    step = apg._Run.step

    def dies_at_third(self):
        if self.iteration == 2:
            raise _Killed
        return step(self)

    monkeypatch.setattr(apg._Run, "step", dies_at_third)
    with pytest.raises(_Killed):
        train(_args(tmp_path, "killed", block, checkpoint_freq=per))
    monkeypatch.setattr(apg._Run, "step", step)
    killed = tmp_path / "killed"
    assert not (killed / "model.pt").exists()
    train(TrainArgs(resume=str(killed), progress_bar=False))
    ev_whole, ev = (json.loads((d / "evaluations.json").read_text()) for d in (whole, killed))
    assert [r["iteration"] for r in ev["iterations"]] == [1, 2, 3, 4]
    assert [r["steps"] for r in ev["iterations"]] == [16, 14, 16, 14]  # windows restart at the episode's end
    assert [h["timesteps"] for h in ev["history"]] == [h["timesteps"] for h in ev_whole["history"]]
    np.testing.assert_allclose([h["J_mean"] for h in ev["history"]], [h["J_mean"] for h in ev_whole["history"]])
    a, b = (load_apg_run(d, "final")[0].net.state_dict() for d in (whole, killed))
    for key in a:
        torch.testing.assert_close(a[key], b[key])
    with pytest.raises(UsageError, match="finished already"):
        train(TrainArgs(resume=str(killed), progress_bar=False))


@pytest.mark.parametrize("block, match", [
    ({"n_envs": 0}, r"n_envs=0 is invalid; accepted: an integer in \[1, "),
    ({"iterations": 1.5}, r"iterations=1.5 is invalid; accepted: an integer"),
    ({"net": {"width": 0}}, r"net.width=0 is invalid; accepted: an integer in \[1, 4096\]"),
    ({"net": {"depth": 1, "layers": 2}}, r"net has unknown keys \['layers'\]"),
    ({"alpha": {"start": 10.0, "end": 1.0}}, r"alpha.end=1.0 is invalid; accepted: a number in \[10, "),
    ({"alpha": {"ramp": 0}}, r"alpha.ramp=0 is invalid; accepted: a number in \(0, 1\]"),
    ({"learning_rate": -1}, r"learning_rate=-1 is invalid; accepted: a number in \(0, 1\]"),
    ({"window": 0}, r"window=0 is invalid; accepted: an integer in \[1, "),
    ({"gamma": 1.5}, r"gamma=1.5 is invalid; accepted: a number in \(0, 1\]"),
    ({"critic": {"epochs": 0}}, r"critic.epochs=0 is invalid; accepted: an integer in \[1, "),
    ({"features": {"sort_targets": "far"}}, r"features.sort_targets='far' is invalid; accepted:"),
    ({"features": {"claims": True}}, r"obs_grad=True is invalid with features.claims=True"),
    ({"obs_grad": "yes"}, r"obs_grad='yes' is invalid; accepted: true or false"),
    ({"dtype": "float16"}, r"dtype='float16' is invalid; accepted: \['float32', 'float64'\]"),
    ({"warm_start": {"clone": "nobody"}}, r"warm_start.clone='nobody' is invalid; accepted: a registered policy"),
    ({"warm_start": {"run": "/nonexistent/run"}}, r"warm_start.run='/nonexistent/run' is not a train.py run"),
    ({"lr": 1e-3}, r"unknown keys \['lr'\]; accepted:"),
])
def test_bad_hyperparameters_are_refused_in_one_line(tmp_path, block, match):
    with pytest.raises(UsageError, match=match) as err:
        train(_args(tmp_path, "bad", {**TINY, **block}))
    assert "\n" not in str(err.value) and "--hyperparams=" in str(err.value)
    assert not (tmp_path / "bad").exists()  # refused before the run directory is made


def test_bad_flags_are_refused(tmp_path):
    with pytest.raises(UsageError, match="--mode='centralised' is invalid with --backend apg"):
        train(_args(tmp_path, "bad", mode="centralised"))
    with pytest.raises(UsageError, match="--recipe='nope'"):
        train(_args(tmp_path, "bad", recipe="nope"))


@pytest.mark.parametrize("scenario", ["small", "random", "paper", "large"])
def test_the_shipped_blocks_and_every_recipe_are_accepted(scenario):
    from baselines.training.rundir import load_hyperparams, recipe_names

    cfg = pe_env.make_config(scenario)
    for recipe in [None, *recipe_names(apg.DEFAULT_HYPERPARAMS)]:
        spec = apg.apg_spec(load_hyperparams(apg.DEFAULT_HYPERPARAMS, scenario, recipe), cfg)
        assert 1 <= spec.window_steps(cfg) <= cfg.n_steps


def test_a_warm_start_from_the_student_plays_tanh_of_its_actor():
    """Every layer of the shipped student's actor is copied, with its observation normalisation and its features."""
    pytest.importorskip("stable_baselines3")
    from baselines.policies.apg import APGActor
    from baselines.policies.ppo import load_run, shipped_model_dir

    run = shipped_model_dir("small", "student")
    spec, net, stats = apg._warm_from_run(run, SMALL, replace(apg.APGSpec(), obs_grad=False))
    assert stats["skipped"] == [] and len(stats["copied"]) == 2 * (spec.depth + 1)
    student, _, args = load_run(run)
    assert spec.features["sort_targets"] == args["sort_targets"]
    env = pe_env.BatchedPursuitEvasion(SMALL, 4)
    obs = env.reset(seed=3)
    mine, theirs = APGActor(net, make_features(SMALL, spec.features))(obs), student(obs)
    inside = np.abs(theirs) < 1.0  # the student clips its mean there; elsewhere tanh keeps it inside
    np.testing.assert_allclose(mine[inside], np.tanh(theirs[inside]), atol=1e-5)


def test_a_clone_of_greedy_starts_near_greedy(tmp_path):
    block = {**TINY, "iterations": 1, "warm_start": {"clone": "greedy", "episodes": 4, "epochs": 200}}
    run = train(replace(_args(tmp_path, "clone", block), references="greedy"))
    ev = json.loads((run / "evaluations.json").read_text())
    stats = ev["warm_start"]
    assert stats["warm_start"] == "clone of greedy" and stats["clone_mse"] < 0.2
    # On the same 3 dev seeds, before any APG step (measured: the clone 75.9, greedy 53.7; with 20 epochs 123).
    assert ev["history"][0]["J_mean"] < 1.6 * ev["references"]["greedy"]["J_mean"]
