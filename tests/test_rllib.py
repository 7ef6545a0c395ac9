"""RLlib's PPO (new API stack) on pe_env through ParallelPettingZooEnv, and its run directory's round trip.

ray[rllib] pins an older gymnasium, so these run in their own virtual env (``.ci/run`` builds
``.venv-rllib``) and skip in the main one.
"""

from __future__ import annotations

import json
import os
import pickle
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("ray.rllib", reason="rllib not installed (its own virtual env: .ci/run builds .venv-rllib)")

from ray.rllib.env.env_context import EnvContext  # noqa: E402

import pe_env  # noqa: E402
from baselines.cli import UsageError  # noqa: E402
from baselines.evaluation.registry import make_policy  # noqa: E402
from baselines.evaluation.rollout import run_episode  # noqa: E402
from baselines.leaderboard.entries import RERUN_TOL  # noqa: E402
from baselines.policies.rllib import MODULE_ID, policy_input  # noqa: E402
from baselines.training.rllib import NORM_REWARD_SCALE, SeededCopyEnv, build_algo, rllib_settings, train_rllib  # noqa: E402
from baselines.training.rundir import EVAL_SEED, TrainArgs  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))  # shared with bench_faults.py
from tamper import kill_when  # noqa: E402

EVAL_EPISODES = 2
SMALL_D = pe_env.parallel_env("small").observation_space("agent_0").shape[0]
ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    # One iteration: 2 copies × 60 steps = 120 env-steps = 240 agent-steps, sampled by one remote env runner.
    # The Gaussian's samples leave [-1, 1] often and the env refuses those: the iteration passing shows the clip.
    # A relative --out, as the docs' commands give it: Ray saves through pyarrow, which refuses relative paths.
    args = TrainArgs(scenario="small", backend="rllib", n_envs=2, total_timesteps=240, num_env_runners=1,
                     eval_episodes=EVAL_EPISODES, references="", out="run")
    tmp, cwd = tmp_path_factory.mktemp("rllib"), os.getcwd()
    os.chdir(tmp)
    try:
        run = train_rllib(args)
    finally:
        os.chdir(cwd)
    return tmp / run


def test_one_iteration_writes_a_run_directory(run_dir):
    assert {"config.json", "args.json", "hyperparams.json", "evaluations.json", "training_curve.png", "best_module",
            "checkpoint"} <= {p.name for p in run_dir.iterdir()}
    ev = json.loads((run_dir / "evaluations.json").read_text())
    assert [h["timesteps"] for h in ev["history"]] == [0, 240]
    (it,) = ev["train_returns"]
    # Four whole 30-step episodes (two per copy); per team, each step costs something, so the return is negative.
    assert it["episodes"] == 4 and it["timesteps"] == 240 and it["team_return_mean"] < 0
    # The learner's statistics, and σ near the block's start exp(-1.2) = 0.30 after one small update.
    assert all(np.isfinite(it[k]) for k in ("policy_loss", "vf_loss", "entropy", "vf_explained_var"))
    assert 0.25 < it["scale_mean"] < 0.36
    assert json.loads((run_dir / "hyperparams.json").read_text())["train_batch_size_per_learner"] == 120


@pytest.mark.parametrize(("which", "index"), [("best", None), ("final", -1)])
def test_checkpoint_round_trip_through_the_policy(run_dir, which, index):
    ev = json.loads((run_dir / "evaluations.json").read_text())["history"]
    expected = min(ev, key=lambda h: h["J_mean"]) if index is None else ev[index]
    policy = make_policy("rllib", model=str(run_dir), which=which)
    cfg = pe_env.make_config("small")
    j = [run_episode(cfg, policy, EVAL_SEED + k)[0].metrics()["J_hard"] for k in range(EVAL_EPISODES)]
    # Training evaluated in RLlib's batched forward, the adapter one observation batch at a time: float32 kernels
    # for other batch shapes round differently on some CPUs (3.5e-9 relative seen on an AMD EPYC), as on the board.
    np.testing.assert_allclose(j, expected["J"], rtol=RERUN_TOL)


def test_copies_take_the_runs_seeds_across_env_runners():
    cfg = pe_env.make_config("small")
    ctx = EnvContext({"config": cfg.to_dict(), "seed": 7, "copies_per_runner": 3}, worker_index=2, vector_index=1)
    obs, _ = SeededCopyEnv(ctx).reset(seed=123)  # RLlib's seed for this copy would be 7 + 2 + 1
    expected, _ = pe_env.parallel_env("small").reset(seed=7 + 3 + 1)
    assert list(obs) == list(range(cfg.n_agents))  # agent_i is i (a set of them iterates in order)
    for i, value in enumerate(expected.values()):
        np.testing.assert_array_equal(obs[i], value)


def test_the_learner_sees_the_unit_box_and_the_scaled_reward():
    """SeededCopyEnv with unit_box and reward_scale: the same episode as the env's, mapped as the policy maps it."""
    cfg = pe_env.make_config("small")
    ctx = EnvContext({"config": cfg.to_dict(), "seed": 3, "copies_per_runner": 1, "unit_box": True,
                      "reward_scale": 0.05}, worker_index=0, vector_index=0)
    env, ref = SeededCopyEnv(ctx), pe_env.parallel_env("small")
    (obs, _), (raw, _) = env.reset(), ref.reset(seed=3)
    to_input = policy_input(cfg, unit_box=True)
    names = list(raw)  # agent i of the RLlib env is names[i]
    for step in range(cfg.n_steps):  # one whole episode
        np.testing.assert_array_equal(np.stack([obs[i] for i in range(len(names))]),
                                      to_input(np.stack([raw[a] for a in names])))
        assert all(env.observation_space[i].contains(obs[i]) for i in range(len(names)))
        act = {i: np.full(2, 0.9 if (step + i) % 7 else -1.0, dtype=np.float32) for i in range(len(names))}
        obs, rew, term, trunc, _ = env.step(act)
        raw, raw_rew, *_ = ref.step({a: act[i] for i, a in enumerate(names)})
        np.testing.assert_allclose([rew[i] for i in range(len(names))], [0.05 * raw_rew[a] for a in names],
                                   rtol=1e-12)
    assert trunc["__all__"] or term["__all__"]
    assert policy_input(cfg, unit_box=False) is None


def _team(obs: dict) -> np.ndarray:
    return np.stack([obs[i] for i in range(len(obs))])


def test_target_acc_reads_the_copys_previous_observation_and_forgets_it_at_each_reset():
    """``target_acc`` in SeededCopyEnv's config: the observation comes with the targets' accelerations (index order,
    ``SlotFeatures(target_acc=True)``), read by the env's own ``ObservationReader``: the privileged 2a from an
    episode's second step on (to 1e-4 of |2a|), 0 at its first, over two episodes; the observation part unchanged."""
    cfg = pe_env.make_config("small")
    ctx = EnvContext({"config": cfg.to_dict(), "seed": 4, "copies_per_runner": 1, "target_acc": True},
                     worker_index=0, vector_index=0)
    env, ref = SeededCopyEnv(ctx), pe_env.parallel_env("small")
    (obs, _), (raw, _) = env.reset(), ref.reset(seed=4)
    names, d, m = list(raw), ref.observation_space(ref.possible_agents[0]).shape[0], cfg.n_targets
    rng = np.random.default_rng(1)
    for episode in range(2):
        for step in range(cfg.n_steps):
            x = _team(obs)
            assert x.shape == (len(names), d + 2 * m) and all(env.observation_space[i].contains(obs[i])
                                                              for i in range(len(names)))
            np.testing.assert_array_equal(x[:, :d], np.stack([raw[a] for a in names]))
            acc = x[:, d:].reshape(len(names), m, 2)
            want = np.broadcast_to(2.0 * env.par_env.privileged.target_a, acc.shape)
            if step == 0:
                assert not acc.any(), episode
            else:
                assert np.abs(acc - want).max() <= 1e-4 * np.abs(want).max()
            act = {i: rng.uniform(-1, 1, 2).astype(np.float32) for i in range(len(names))}
            obs, _, _, trunc, _ = env.step(act)
            raw, *_ = ref.step({a: act[i] for i, a in enumerate(names)})
        assert trunc["__all__"]
        (obs, _), (raw, _) = env.reset(), ref.reset()  # both continue their generators: the copy's next episode


class _Dist:
    def __init__(self, logits):
        self.logits = logits

    @classmethod
    def from_logits(cls, logits):
        return cls(logits)

    def to_deterministic(self):
        return self

    def sample(self):
        return self.logits


class _Recorder:
    """A stand-in for the run's RLModule, recording every input it gets: its action is an elementwise function of
    the input's first columns, so that one row's action never depends on the batch it comes in."""

    def __init__(self) -> None:
        self.seen: list[np.ndarray] = []

    def get_inference_action_dist_cls(self):
        return _Dist

    def forward_inference(self, batch):
        import torch

        x = batch["obs"]
        self.seen.append(x.numpy().copy())
        return {"action_dist_inputs": torch.tanh(0.5 * x[:, :2] - 0.3 * x[:, 2:4])}


@pytest.mark.parametrize("target_acc", [True, False])
def test_the_player_and_the_evaluation_see_what_the_training_env_showed(tmp_path, monkeypatch, target_acc):
    """``RLlibPolicy`` (its own reader, reset at each episode's start) and the training loop's evaluation
    (``batched_hard_j``) give the module, episode for episode, the input SeededCopyEnv gave it, bit for bit; without
    target_acc (every run before the key) the player has no reader and the input is the unit box of the observation."""
    import torch
    from ray.rllib.core.rl_module.rl_module import RLModule

    from baselines.policies.ppo import batched_hard_j
    from baselines.policies.rllib import ModuleActor, reader
    from pe_env.observation import observation_unit_map

    cfg = pe_env.make_config("small")
    extra = {"target_acc": True} if target_acc else {}
    trained, played, evaluated = _Recorder(), _Recorder(), _Recorder()
    seed, want = 21, []
    for k in range(2):  # the episodes of seeds 21 and 22, each a copy's first
        env = SeededCopyEnv(EnvContext({"config": cfg.to_dict(), "seed": seed + k, "copies_per_runner": 1,
                                        "unit_box": True, **extra}, worker_index=0, vector_index=0))
        obs, _ = env.reset()
        for _ in range(cfg.n_steps):
            out = trained.forward_inference({"obs": torch.as_tensor(_team(obs))})["action_dist_inputs"]
            obs, *_ = env.step(dict(enumerate(np.clip(out.numpy(), -1.0, 1.0))))
        want.append(np.stack(trained.seen[-cfg.n_steps:]))
    width = want[0].shape[-1]
    assert width == env.observation_space[0].shape[0] == SMALL_D + 2 * cfg.n_targets * bool(target_acc)
    (tmp_path / "best_module").mkdir()
    (tmp_path / "config.json").write_text(cfg.to_json())
    (tmp_path / "hyperparams.json").write_text(json.dumps({"unit_box": True, **extra}))
    monkeypatch.setattr(RLModule, "from_checkpoint", lambda path, **kwargs: played)
    policy = make_policy("rllib", model=str(tmp_path))
    assert (policy._actor.reader is None) == (not target_acc)
    for k in range(2):
        played.seen.clear()
        run_episode(cfg, policy, seed + k)
        np.testing.assert_array_equal(np.stack(played.seen), want[k])
    actor = ModuleActor(evaluated, policy_input(cfg, True, target_acc), reader(cfg, target_acc))
    for _ in range(2):  # the actor is reset at each evaluation's start
        evaluated.seen.clear()
        batched_hard_j(actor, cfg, seed, 2)
        got = np.stack(evaluated.seen).reshape(cfg.n_steps, 2, cfg.n_agents, width)
        for k in range(2):
            np.testing.assert_array_equal(got[:, k], want[k])
    if target_acc:
        m = cfg.n_targets
        assert not want[0][0, :, -2 * m:].any() and np.abs(want[0][1:, :, -2 * m:]).min() > 0
    else:
        first, _ = pe_env.parallel_env("small").reset(seed=seed)
        np.testing.assert_array_equal(want[0][0], observation_unit_map(cfg)(np.stack(list(first.values()))))


def test_target_acc_is_a_setting_only_when_the_block_asks_for_it():
    """The block's ``target_acc`` is applied (not listed as not applied) and reaches the env's config; a block
    without it (every shipped one) gives the settings as before the key existed."""
    for name in ("random", "small", "paper", "large"):
        from baselines.training.rundir import load_hyperparams

        hp = load_hyperparams(None, name)
        assert "target_acc" not in rllib_settings(hp, 2, 4800, 0)
    for off in ({}, {"target_acc": False}):
        assert "target_acc" not in rllib_settings({"n_envs": 4, **off}, 2, 4800, 2)
    s = rllib_settings({"n_envs": 4, "target_acc": True, "reward": "difference"}, 2, 4800, 2)
    assert s["target_acc"] is True and s["not_applied"] == ["reward"]


def test_the_module_has_two_networks_and_sb3s_start_scale():
    """As SB3's block: no encoder shared by policy and value, a state-independent log σ from log_std_init."""
    import ray

    cfg = pe_env.make_config("small")
    s = rllib_settings({"n_envs": 2, "n_steps": 30, "policy_kwargs": {"log_std_init": -1.2}}, cfg.n_agents, 120, 0)
    ray.init(include_dashboard=False, log_to_driver=False)
    try:
        algo = build_algo(cfg, s, seed=0, num_env_runners=0)
        module = algo.get_module(MODULE_ID)
        names = [n for n, _ in module.named_parameters()]
        assert any("critic_encoder" in n for n in names) and any("actor_encoder" in n for n in names)
        np.testing.assert_allclose(module.pi.log_std.detach().numpy(), -1.2)  # the env runner's copy too
        assert module.observation_space.shape == (SMALL_D,)
        algo.stop()
        # The block's target_acc reaches the env runners' envs: the module's input carries the accelerations.
        algo = build_algo(cfg, {**s, "target_acc": True}, seed=0, num_env_runners=0)
        assert algo.get_module(MODULE_ID).observation_space.shape == (SMALL_D + 2 * cfg.n_targets,)
        algo.stop()
    finally:
        ray.shutdown()


def test_settings_follow_the_sb3_block_and_refuse_uneven_runners():
    hp = {"n_envs": 4, "n_steps": 60, "batch_size": 1000, "learning_rate": "lin_5e-4", "clip_range": 0.2,
          "reward": "difference", "normalize": {"norm_obs": True, "norm_reward": True, "clip_obs": 10.0},
          "policy_kwargs": {"net_arch": {"pi": [32], "vf": [32]}, "log_std_init": -1.0}}
    s = rllib_settings(hp, n_agents=2, total_timesteps=4800, num_env_runners=2)
    assert s["train_batch_size_per_learner"] == 240 and s["iterations"] == 10 and s["copies_per_runner"] == 2
    assert s["lr"] == [[0, 5e-4], [2400, 0.0]] and s["minibatch_size"] == 240 and s["fcnet_hiddens"] == [32]
    assert s["not_applied"] == ["reward"]
    assert s["log_std_init"] == -1.0 and s["unit_box"] and s["reward_scale"] == NORM_REWARD_SCALE
    plain = rllib_settings({"n_envs": 4}, n_agents=2, total_timesteps=4800, num_env_runners=2)
    assert plain["log_std_init"] == 0.0 and not plain["unit_box"] and plain["reward_scale"] == 1.0
    with pytest.raises(UsageError, match="--num-env-runners=3"):
        rllib_settings(hp, n_agents=2, total_timesteps=4800, num_env_runners=3)
    with pytest.raises(UsageError, match="--mode='centralised'"):
        train_rllib(TrainArgs(scenario="small", backend="rllib", mode="centralised"))


def test_a_recipe_applies_or_is_refused(tmp_path):
    """--recipe reaches the RLlib settings; a recipe key RLlib has no knob for is refused before any work."""
    import yaml

    table = yaml.safe_load((ROOT / "baselines" / "training" / "hyperparams" / "ppo.yml").read_text())
    # Half an episode an iteration (small's episodes are 30 steps): every other iteration ends none.
    table["recipes"] = {"slow": {"learning_rate": 1e-4, "n_epochs": 2, "n_steps": 15}, **table["recipes"]}
    hp = tmp_path / "hp.yml"
    hp.write_text(yaml.safe_dump(table))
    args = TrainArgs(scenario="small", backend="rllib", n_envs=2, total_timesteps=240, num_env_runners=0,
                     eval_episodes=1, eval_freq=0, references="", hyperparams=str(hp), recipe="slow",
                     out=str(tmp_path / "run"))
    run = train_rllib(args)
    settings = json.loads((run / "hyperparams.json").read_text())
    assert settings["lr"] == 1e-4 and settings["num_epochs"] == 2 and settings["rollout_fragment_length"] == 15
    # RLlib reports NaN where no episode ended; the run records none (and no NaN reaches evaluations.json).
    text = (run / "evaluations.json").read_text()
    returns = json.loads(text)["train_returns"]
    assert [(it["episodes"], it["team_return_mean"] is None) for it in returns] == [(0, True), (2, False)] * 2
    assert "NaN" not in text
    for recipe, key in (("mappo", "critic"), ("ppo_residual_suite_quiet", "residual")):
        with pytest.raises(UsageError, match=f"--recipe='{recipe}' sets .*'{key}'.* does not apply"):
            train_rllib(TrainArgs(scenario="small", backend="rllib", recipe=recipe, out=str(tmp_path / recipe)))
        assert not (tmp_path / recipe).exists()


def _same(x, y) -> bool:
    if isinstance(x, dict):
        return x.keys() == y.keys() and all(_same(x[k], y[k]) for k in x)
    if isinstance(x, (list, tuple)):
        return len(x) == len(y) and all(_same(a, b) for a, b in zip(x, y, strict=True))
    if hasattr(x, "shape"):
        return np.array_equal(np.asarray(x), np.asarray(y))
    return x == y


def _learner_state(run: Path) -> dict:
    """The final learner's module weights and optimiser state, from RLlib's checkpoint."""
    learner = run / "checkpoint" / "learner_group" / "learner"
    return {"optimizer": pickle.loads((learner / "state.pkl").read_bytes())["optimizer"],
            "module": pickle.loads((learner / "rl_module" / MODULE_ID / "module_state.pkl").read_bytes())}


def test_a_run_killed_after_a_checkpoint_resumes_and_ends_as_if_never_killed(tmp_path):
    """--resume of an RLlib run: the same evaluations, learner statistics, weights and optimiser as one never killed.

    An iteration samples 45 steps of each copy and small's episodes are 30, so the first checkpoint falls mid-episode:
    the game copies, RLlib's episode chunks and the generators must all carry over. The three processes hash strings
    differently (PYTHONHASHSEED 0, 5, 7; with the env's agent names, 0 and 5 sampled different first iterations).
    """
    import yaml

    table = yaml.safe_load((ROOT / "baselines" / "training" / "hyperparams" / "ppo.yml").read_text())
    table["small"]["n_steps"] = 45
    (tmp_path / "hp.yml").write_text(yaml.safe_dump(table))
    flags = ["train.py", "--backend", "rllib", "--scenario", "small", "--hyperparams", str(tmp_path / "hp.yml"),
             "--n-envs", "2", "--total-timesteps", "720", "--eval-freq", "360", "--eval-episodes", "2",
             "--checkpoint-freq", "180", "--references=", "--num-env-runners", "0"]
    clean, killed = tmp_path / "clean", tmp_path / "killed"

    def env(hash_seed: int) -> dict[str, str]:
        return {**os.environ, "PYTHONHASHSEED": str(hash_seed)}

    def python(*args: str, hash_seed: int) -> subprocess.CompletedProcess:
        return subprocess.run([sys.executable, *args], cwd=ROOT, capture_output=True, text=True, timeout=600,
                              check=False, env=env(hash_seed))

    res = python(*flags, "--out", str(clean), hash_seed=0)
    assert res.returncode == 0, res.stderr
    rc = kill_when([sys.executable, *flags, "--out", str(killed)], (killed / "checkpoints" / "resume.pkl").exists,
                   limit_s=300, env=env(5))
    assert rc == -signal.SIGKILL and not (killed / "evaluations.json").exists()
    res = python("train.py", "--resume", str(killed), hash_seed=7)
    assert res.returncode == 0, res.stderr
    ea, eb = (json.loads((run / "evaluations.json").read_text()) for run in (clean, killed))
    assert [(h["timesteps"], h["J"]) for h in ea["history"]] == [(h["timesteps"], h["J"]) for h in eb["history"]]
    assert len(ea["history"]) == 3 and len(ea["train_returns"]) == 4

    def stats(ev: dict) -> list[dict]:
        return [{k: v for k, v in it.items() if k != "wall_s"} for it in ev["train_returns"]]

    assert stats(ea) == stats(eb)  # returns, σ, losses, entropy, gradient norm per iteration
    assert _same(_learner_state(clean), _learner_state(killed))
    assert (clean / "best_module" / "module_state.pkl").read_bytes() == \
        (killed / "best_module" / "module_state.pkl").read_bytes()
    res = python("train.py", "--resume", str(killed), hash_seed=7)  # a finished run is not resumed
    assert res.returncode == 2 and "finished already" in res.stderr


def test_the_shipped_RLlib_entries_still_reproduce_on_a_sample():
    """The board's RLlib entries (their library is in this venv only): 3 test seeds each, re-run."""
    from baselines.leaderboard.entries import entry_jobs, load_entry, verify_entry

    files = [f for f in sorted((ROOT / "leaderboard" / "entries").glob("*.json"))
             if json.loads(f.read_text())["method"]["policy"] == "rllib"]
    assert files, "no shipped rllib entry"
    for f in files:
        jobs = entry_jobs(load_entry(f), f.resolve().parent)[:3]
        assert verify_entry(f, workers=1, episodes={(j.task, j.run, j.seed) for j in jobs}) is None, f.name
