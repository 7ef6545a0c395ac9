"""BenchMARL's MAPPO on pe_env (the packaged task), its run directory, and its reload through the policy adapter.

BenchMARL 1.5 needs torchrl < 0.12, so these run in their own virtual env (``.ci/run`` builds
``.venv-benchmarl``) and skip in the main one.
"""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("benchmarl", reason="benchmarl not installed (its own virtual env: .ci/run builds "
                    ".venv-benchmarl)")

import torch  # noqa: E402
from tensordict import TensorDict  # noqa: E402
from torchrl.envs import TransformedEnv  # noqa: E402
from torchrl.envs.utils import check_env_specs  # noqa: E402

import pe_env  # noqa: E402
from baselines.benchmarl_task import GROUP, PursuitEvasionTask  # noqa: E402
from baselines.cli import UsageError  # noqa: E402
from baselines.training.benchmarl import (  # noqa: E402
    DEFAULT_HYPERPARAMS,
    Diagnostics,
    benchmarl_settings,
    train_benchmarl,
)
from baselines.training.rundir import EVAL_SEED, TrainArgs, load_hyperparams  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
EVAL_EPISODES = 2


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    # Two iterations of 16 copies × 60 steps (960 env-steps, 1920 agent-steps each), evaluated after each.
    args = TrainArgs(scenario="small", backend="benchmarl", total_timesteps=3840, eval_freq=1920,
                     eval_episodes=EVAL_EPISODES, references="", out=str(tmp_path_factory.mktemp("bm") / "run"))
    return train_benchmarl(args)


def test_two_iterations_write_a_run_directory(run_dir):
    assert {"config.json", "args.json", "hyperparams.json", "evaluations.json", "training_curve.png"} <= \
        {p.name for p in run_dir.iterdir()}
    ev = json.loads((run_dir / "evaluations.json").read_text())
    assert [h["timesteps"] for h in ev["history"]] == [0, 1920, 3840] and ev["total_timesteps"] == 3840
    assert [it["iteration"] for it in ev["train_returns"]] == [1, 2]
    for it in ev["train_returns"]:
        assert all(np.isfinite(v) for v in it.values()) and it["team_return_mean"] < 0
        assert 0.0 <= it["action_clipped_fraction"] <= 1.0 and it["scale_min"] > 0
    (experiment,) = [p.parent for p in run_dir.glob("*/config.pkl")]
    checkpoints = {p.name for p in (experiment / "checkpoints").iterdir()}
    assert checkpoints == {"best.pt", "checkpoint_1920.pt"}  # best on the dev seeds, and the final one
    assert list(experiment.rglob("*.csv")), "no csv logs"


PLAY = """
import json, sys
import pe_env
from baselines.evaluation.registry import make_policy
from baselines.evaluation.rollout import run_episode
policy = make_policy("benchmarl", model=sys.argv[1])
cfg = pe_env.make_config("small")
seed, episodes = int(sys.argv[2]), int(sys.argv[3])
print(json.dumps([run_episode(cfg, policy, seed + k)[0].metrics()["J_hard"] for k in range(episodes)]))
"""


def test_reload_in_a_new_process_from_another_directory_plays_the_recorded_episodes(run_dir, tmp_path):
    # A fresh interpreter whose working directory is not the repository: BenchMARL's pickles must resolve.
    before = {p: p.stat().st_mtime_ns for p in run_dir.rglob("*")}
    proc = subprocess.run([sys.executable, "-c", PLAY, str(run_dir), str(EVAL_SEED), str(EVAL_EPISODES)],
                          cwd=tmp_path, capture_output=True, text=True, timeout=600, check=False)
    assert proc.returncode == 0, proc.stderr[-3000:]
    history = json.loads((run_dir / "evaluations.json").read_text())["history"]
    best = min(history, key=lambda h: h["J_mean"])
    np.testing.assert_allclose(json.loads(proc.stdout.strip().splitlines()[-1]), best["J"], rtol=1e-6)
    assert {p: p.stat().st_mtime_ns for p in run_dir.rglob("*")} == before, "loading the run wrote into it"


def test_the_task_is_one_batched_env_whose_copies_get_consecutive_seeds():
    task = PursuitEvasionTask("small", {"scenario": "small"})
    env = task.get_env_fun(3, True, 7, "cpu")()
    assert env.batch_size == (3,) and task.group_map(env) == {GROUP: ["agent_0", "agent_1"]}
    check_env_specs(env)
    env.set_seed(7)  # check_env_specs played on; the task's seed again
    obs = env.reset()[GROUP, "observation"].numpy()
    for k in range(3):
        expected, _ = pe_env.parallel_env("small").reset(seed=7 + k)
        np.testing.assert_allclose(obs[k], np.stack(list(expected.values())), rtol=0, atol=1e-5)
    # BenchMARL's models read unbatched specs: (N, D) observations, (S,) state, (N, 2) actions.
    n, d = 2, obs.shape[-1]
    assert task.observation_spec(env)[GROUP, "observation"].shape == (n, d)
    assert task.state_spec(env)["state"].shape == env.full_observation_spec["state"].shape[1:]
    assert task.action_spec(env)[GROUP, "action"].shape == (n, 2)


def test_features_are_the_slot_features_of_the_observation_in_training_and_evaluation():
    """``features``: the env's input is SlotFeatures of the observation (then the unit box), as ``policy_input``'s."""
    import pickle

    from baselines.policies.features import SlotFeatures

    feats = {"agent_ids": True, "sort_targets": "assigned"}
    task = PursuitEvasionTask("random", {"scenario": "random"}, 0.05, True, feats)
    env = task.get_env_fun(3, True, 7, "cpu")()
    check_env_specs(env)
    env.set_seed(7)
    obs = env.reset()[GROUP, "observation"].numpy()
    game = pe_env.make_config("random")
    raw = np.stack([np.stack(list(pe_env.parallel_env("random").reset(seed=7 + k)[0].values())) for k in range(3)])
    slots = SlotFeatures(game, agent_ids=True, sort_targets="assigned")
    assert obs.shape == (3, game.n_agents, raw.shape[-1] + game.n_agents) == slots(raw).shape
    np.testing.assert_allclose(task.policy_input(raw), obs, rtol=0, atol=1e-6)
    # Independently: the slot features of the raw observation, mapped from their own box onto [-1, 1].
    from pe_env.observation import observation_slots, slot_bounds, to_unit_box
    expected = to_unit_box(slots(raw), *slots.bounds(*slot_bounds(observation_slots(game))))
    np.testing.assert_allclose(obs, expected, rtol=0, atol=1e-6)
    assert not np.allclose(expected, to_unit_box(SlotFeatures(game, agent_ids=True)(raw), *SlotFeatures(
        game, agent_ids=True).bounds(*slot_bounds(observation_slots(game)))))  # the assigned order moved blocks
    assert np.abs(obs).max() <= 1.0 + 1e-6 and np.array_equal(obs[..., -game.n_agents:] > 0, np.broadcast_to(
        np.eye(game.n_agents, dtype=bool), obs.shape[:-1] + (game.n_agents,)))  # one-hot ids, mapped to ±1
    again = pickle.loads(pickle.dumps(task))  # config.pkl carries them: a reloaded policy sees the same inputs
    assert again.features == feats and np.array_equal(again.policy_input(raw), task.policy_input(raw))
    plain = PursuitEvasionTask("random", {"scenario": "random"}, 0.05, True)
    assert plain.policy_input(raw).shape == raw.shape
    with pytest.raises(ValueError, match=r"features has unknown keys \['prev_action'\]"):
        PursuitEvasionTask("random", {"scenario": "random"}, features={"prev_action": True})
    for bad in (["agent_ids"], {"claims": "no"}, {"sort_targets": "farthest"}):
        with pytest.raises(ValueError, match="features=.* is invalid; accepted: a mapping"):
            PursuitEvasionTask("random", {"scenario": "random"}, features=bad)
    with pytest.raises(ValueError, match="reward='difference' needs indicator='hard'"):
        PursuitEvasionTask("random", {"scenario": "random", "indicator": "smooth"}, reward="difference")
    with pytest.raises(UsageError, match="--hyperparams: features has unknown keys"):
        benchmarl_settings({**load_hyperparams(DEFAULT_HYPERPARAMS, "random"), "features": {"ids": True}}, 4, 4800)


def _inputs(td) -> np.ndarray:
    return td[GROUP, "observation"].numpy()


def test_target_acc_reads_each_copys_previous_observation_in_the_task_env():
    """``features: {target_acc: true}``: each env the task builds keeps its own ``ObservationReader``, and the input
    carries the targets' accelerations after the observation (``SlotFeatures``' order: the assigned order of the
    blocks, before the agent ids): the privileged 2a (to 1e-4 of |2a|) from a copy's second step on, 0 at its first
    and right after its own reset. Without target_acc the input is the history-free one, bit for bit."""
    import pickle

    from baselines.policies.features import ObservationReader, SlotFeatures, target_order
    from pe_env.observation import observation_slots, slot_bounds, to_unit_box
    from pe_env.torchrl_batched import PursuitEvasionTorchRLEnv

    game = pe_env.make_config("small")
    b, n, m = 3, game.n_agents, game.n_targets
    feats = {"agent_ids": True, "sort_targets": "assigned", "target_acc": True}
    task = PursuitEvasionTask("small", {"scenario": "small"}, features=feats)
    make = task.get_env_fun(b, True, 7, "cpu")
    check_env_specs(make(), seed=7)
    env, other, raw_env = make(), make(), PursuitEvasionTorchRLEnv(game, num_envs=b, seed=7, group=GROUP)
    assert isinstance(env.reader, ObservationReader) and other.reader is not env.reader
    d = raw_env.obs_box[0].size
    history_free = SlotFeatures(game, agent_ids=True, sort_targets="assigned")
    gen = torch.Generator().manual_seed(3)

    def check(td, raw, first):
        x, r = _inputs(td), _inputs(raw)
        assert x.shape == (b, n, d + 2 * m + n)
        np.testing.assert_array_equal(np.concatenate([x[..., :d], x[..., d + 2 * m:]], -1), history_free(r))
        acc = x[..., d:d + 2 * m].reshape(b, n, m, 2)
        want = np.stack([2.0 * env.batched.privileged(i).target_a for i in range(b)])
        want = np.take_along_axis(np.broadcast_to(want[:, None], acc.shape),
                                  target_order(game, r, "assigned")[..., None], axis=-2)
        assert np.array_equal(acc[first], np.zeros_like(acc[first]))
        assert np.abs(acc[~first] - want[~first]).max(initial=0.0) <= 1e-4 * np.abs(want).max()

    td, raw = env.reset(), raw_env.reset()
    first = np.ones(b, bool)
    check(td, raw, first)
    for step in range(game.n_steps + 4):  # copy 2 restarts mid-episode, copies 0 and 1 at the episode's end
        act = torch.rand(b, n, 2, generator=gen) * 2 - 1
        td = env.step(td.set((GROUP, "action"), act))["next"]
        raw = raw_env.step(raw.set((GROUP, "action"), act))["next"]
        first[:] = False
        check(td, raw, first)
        mask = td["done"].reshape(b).numpy().copy()
        mask[2] |= step == 3
        if mask.any():
            reset = torch.as_tensor(mask)[:, None]
            td, raw = env.reset(td.set("_reset", reset)), raw_env.reset(raw.set("_reset", reset))
            first = mask.copy()
            check(td, raw, first)
    again = pickle.loads(pickle.dumps(task))
    assert again.features == feats and isinstance(again.reader(), ObservationReader)
    # Off by default: no reader anywhere, and the history-free input bit for bit (the shipped configs' pickles
    # carry no target_acc).
    for old in ({}, {"agent_ids": True, "sort_targets": "assigned"}):
        plain = PursuitEvasionTask("small", {"scenario": "small"}, 0.05, True, old)
        plain_env = plain.get_env_fun(b, True, 7, "cpu")()
        assert plain.reader() is None and plain_env.reader is None
        raw_env.set_seed(7)
        r = _inputs(raw_env.reset())
        slots = SlotFeatures(game, **{"agent_ids": False, **old})
        expected = to_unit_box(slots(r), *slots.bounds(*slot_bounds(observation_slots(game))))
        np.testing.assert_array_equal(_inputs(plain_env.reset()), expected)
        np.testing.assert_array_equal(plain.policy_input(r), expected)
    for bad in ({"target_acc": 1}, {"target_acc": "yes"}):
        with pytest.raises(ValueError, match="features=.* is invalid; accepted: a mapping"):
            PursuitEvasionTask("small", {"scenario": "small"}, features=bad)


class _Recorder:
    """A stand-in for a BenchMARL policy: a fixed linear map of its input, recording every input it gets."""

    def __init__(self, width: int) -> None:
        self.w = torch.as_tensor(np.random.default_rng(0).normal(0.0, 0.5, (width, 2)), dtype=torch.float32)
        self.seen: list[np.ndarray] = []

    def __call__(self, td):
        x = td[GROUP, "observation"]
        self.seen.append(x.numpy().copy())
        return td.set((GROUP, "action"), torch.tanh(x @ self.w))


def test_the_play_adapter_keeps_its_own_reader_and_sees_what_the_training_env_showed(tmp_path, monkeypatch):
    """``BenchmarlPolicy`` of a target_acc task plays each episode with the input its training env gave the same
    episode (the reader reset at each episode's start), through the evaluation harness."""
    from types import SimpleNamespace

    import baselines.policies.benchmarl as adapter
    from baselines.evaluation.rollout import run_episode

    game = pe_env.make_config("small")
    task = PursuitEvasionTask("small", {"scenario": "small"}, 0.05, True,
                              {"agent_ids": True, "sort_targets": "assigned", "target_acc": True})
    width = task.observation_spec(task.get_env_fun(1, True, 0, "cpu")())[GROUP, "observation"].shape[-1]
    trained, played = _Recorder(width), _Recorder(width)
    seed = 11
    env = task.get_env_fun(2, True, seed, "cpu")()  # copies 0 and 1: the episodes of seeds 11 and 12
    env.rollout(game.n_steps, policy=trained)
    (tmp_path / "checkpoints").mkdir()
    (tmp_path / "config.pkl").write_bytes(b"")
    (tmp_path / "checkpoints" / "best.pt").write_bytes(b"")
    monkeypatch.setattr(adapter, "load_experiment", lambda checkpoint: SimpleNamespace(task=task, policy=played))
    policy = adapter.BenchmarlPolicy(model=str(tmp_path))
    for k in range(2):  # two episodes in a row: the second starts with a fresh reader
        played.seen.clear()
        run_episode(game, policy, seed + k)
        want = np.stack([x[k] for x in trained.seen])
        got = np.concatenate(played.seen)
        assert got.shape == want.shape == (game.n_steps, game.n_agents, width)
        np.testing.assert_array_equal(got, want)  # the batched env and the harness's env agree bit for bit
        d, m = width - 2 * game.n_targets - game.n_agents, game.n_targets
        assert not got[0, :, d:d + 2 * m].any() and np.abs(got[1:, :, d:d + 2 * m]).min() > 0


def test_the_clip_keeps_the_sample_and_a_nan_action_never_passes():
    task = PursuitEvasionTask("small", {"scenario": "small"})
    env = TransformedEnv(task.get_env_fun(1, True, 0, "cpu")(), task.get_env_transforms(None)[0])
    td = env.reset()
    td[GROUP, "action"] = torch.tensor([[[3.0, -2.0], [0.5, 0.0]]])
    out = env.step(td)
    # The env played the clipped action; the policy's record keeps its own sample (its log-prob is of that one).
    assert out[GROUP, "action"].tolist() == [[[3.0, -2.0], [0.5, 0.0]]]
    assert bool(torch.isfinite(out["next", GROUP, "reward"]).all())
    td = env.reset()
    td[GROUP, "action"] = torch.tensor([[[float("nan"), 0.0], [0.0, 0.0]]])
    with pytest.raises(ValueError, match="finite"):
        env.step(td)


def test_diagnostics_stop_training_at_a_nan_action():
    diag = Diagnostics(Path("unused"), pe_env.make_config("small"), 0, 1)

    class Fake:  # what the callback reads of the experiment
        n_iters_performed = 20

    diag.experiment = Fake()
    batch = TensorDict({GROUP: TensorDict({"action": torch.tensor([[float("nan"), 0.0]]),
                                           "scale": torch.ones(1, 2), "loc": torch.zeros(1, 2),
                                           "log_prob": torch.zeros(1)}, batch_size=[1])}, batch_size=[])
    with pytest.raises(ValueError, match="iteration 21: the policy sampled non-finite actions"):
        diag.on_batch_collected(batch)


def test_settings_refuse_unknown_keys_and_count_agent_steps():
    hp = {"n_envs": 4, "n_steps": 60, "experiment": {"lr": 1e-3}, "algorithm": {}, "model": {}}
    s = benchmarl_settings(hp, n_agents=2, total_timesteps=4800)
    assert s["frames_per_iteration"] == 240 and s["iterations"] == 10 and s["experiment"]["lr"] == 1e-3
    assert s["unit_box"] is False and s["normalize_advantage"] is False  # BenchMARL's own behaviour unless asked
    shipped = benchmarl_settings(load_hyperparams(DEFAULT_HYPERPARAMS, "small"), 2, 4800)
    assert shipped["unit_box"] and shipped["normalize_advantage"] and shipped["algorithm"]["use_tanh_normal"]
    with pytest.raises(UsageError, match="unknown experiment keys"):
        benchmarl_settings({**hp, "experiment": {"learning_rate": 1e-3}}, 2, 4800)
    with pytest.raises(UsageError, match="unknown keys"):
        benchmarl_settings({**hp, "ent_coef": 0.0}, 2, 4800)
    with pytest.raises(UsageError, match="--algorithm='masac'"):
        train_benchmarl(TrainArgs(scenario="small", backend="benchmarl", algorithm="masac"))


def test_every_task_has_a_block_at_sb3s_budget_in_whole_minibatches():
    """benchmarl.yml covers the suite's tasks, each at the shipped SB3 PPO's agent-steps (issue 24's budget rule)."""
    from baselines.leaderboard.suite import load_suite

    sb3 = json.loads((ROOT / "leaderboard" / "entries" / "ppo.json").read_text())["training"]["agent_steps_per_run"]
    for task, spec in load_suite().tasks.items():
        hp = load_hyperparams(DEFAULT_HYPERPARAMS, task)  # the suite's tasks are named after their scenarios
        n_agents = spec.config.n_agents
        s = benchmarl_settings(hp, n_agents, int(float(hp["n_timesteps"])))
        assert int(float(hp["n_timesteps"])) == sb3[task]
        assert s["frames_per_iteration"] % s["experiment"]["on_policy_minibatch_size"] == 0, task
        assert s["iterations"] * s["frames_per_iteration"] * n_agents >= sb3[task]


def test_the_driver_sets_what_benchmarl_has_no_setting_for(tmp_path):
    """Standardised advantages on every group's loss, and the collector env's specs locked (step_mdp cached)."""
    from baselines.training.benchmarl import build_experiment

    cfg = pe_env.make_config("small")
    hp = {**load_hyperparams(DEFAULT_HYPERPARAMS, "small"), "n_envs": 2}
    for flag in (True, False):
        settings = benchmarl_settings({**hp, "normalize_advantage": flag}, cfg.n_agents, 240)
        (tmp_path / str(flag)).mkdir()
        experiment = build_experiment(cfg, "ippo", settings, 0, tmp_path / str(flag))
        assert [(loss.normalize_advantage, loss.normalize_advantage_exclude_dims)
                for loss in experiment.losses.values()] == [(flag, (-2,))]
        assert experiment.collector.env.is_spec_locked and experiment.collector.env.batch_size == (2,)
        experiment.close()


def test_a_linear_lr_schedule_decays_every_optimizer_as_sb3s(tmp_path):
    """``lr_schedule: linear``: iteration k of n updates at lr · (1 − k / n), on every optimizer (SB3's ``lin_``)."""
    from benchmarl.experiment.callback import Callback

    from baselines.training.benchmarl import build_experiment

    class Record(Callback):  # the learning rates each iteration's updates use
        def __init__(self) -> None:
            super().__init__()
            self.lrs: list[list[float]] = []

        def __reduce__(self):  # BenchMARL pickles its callbacks into config.pkl, and a local class does not pickle
            return (Callback, ())

        def on_train_end(self, training_td, group: str) -> None:
            self.lrs.append([g["lr"] for opts in self.experiment.optimizers.values() for o in opts.values()
                             for g in o.param_groups])

    cfg = pe_env.make_config("small")
    hp = {**load_hyperparams(DEFAULT_HYPERPARAMS, "small"), "n_envs": 2, "lr_schedule": "linear"}
    settings = benchmarl_settings(hp, cfg.n_agents, 3 * 2 * 60 * cfg.n_agents)  # three iterations
    assert settings["iterations"] == 3 and settings["lr_schedule"] == "linear"
    record = Record()
    experiment = build_experiment(cfg, "mappo", settings, 0, tmp_path, [record])
    experiment.run()
    lr = settings["experiment"]["lr"]
    assert len(record.lrs) == 3 and len(record.lrs[0]) == 2  # MAPPO: the actor's and the critic's optimizer
    for k, lrs in enumerate(record.lrs):
        assert lrs == pytest.approx([lr * (1 - k / 3)] * 2, rel=1e-12)
    with pytest.raises(UsageError, match="lr_schedule='cosine' is invalid; accepted"):
        benchmarl_settings({**hp, "lr_schedule": "cosine"}, cfg.n_agents, 240)


def test_the_documented_route_runs_verbatim(tmp_path):
    """docs/clients.md's BenchMARL code, as written: train, checkpoint, then evaluate from the saved folder."""
    text = (ROOT / "docs" / "clients.md").read_text().split("## BenchMARL", 1)[1]
    blocks = re.findall(r"```(bash|python)\n(.*?)```", text, re.S)
    python = [code for lang, code in blocks if lang == "python"]
    evaluate = [code for lang, code in blocks if lang == "bash" and "evaluate.py" in code]
    assert len(python) == 1 and len(evaluate) == 1
    # From a copy of the repository root's entry points, so the run folder lands in tmp_path.
    (tmp_path / "evaluate.py").write_text((ROOT / "evaluate.py").read_text())
    proc = subprocess.run([sys.executable, "-c", python[0]], cwd=tmp_path, capture_output=True, text=True,
                          timeout=900, check=False)
    assert proc.returncode == 0, proc.stderr[-3000:]
    command = evaluate[0].strip().replace("python ", f"{sys.executable} ", 1)
    proc = subprocess.run(command, shell=True, cwd=tmp_path, capture_output=True, text=True, timeout=600,
                          check=False)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "J_hard" in proc.stdout


def test_the_shipped_BenchMARL_entries_still_reproduce_on_a_sample():
    """The board's BenchMARL entries (their library is in this venv only): 3 test seeds each, re-run."""
    from baselines.leaderboard.entries import entry_jobs, load_entry, verify_entry

    files = [f for f in sorted((ROOT / "leaderboard" / "entries").glob("*.json"))
             if json.loads(f.read_text())["method"]["policy"] == "benchmarl"]
    assert files, "no shipped benchmarl entry"
    for f in files:
        jobs = entry_jobs(load_entry(f), f.resolve().parent)[:3]
        assert verify_entry(f, workers=1, episodes={(j.task, j.run, j.seed) for j in jobs}) is None, f.name
