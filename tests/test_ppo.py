"""PPO: the SB3 VecEnv bridge, train.py end to end, loading runs, determinism and a learning check."""

from __future__ import annotations

import io
import json
import pickle
import signal
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")
import torch  # noqa: E402
from stable_baselines3 import PPO  # noqa: E402

import pe_env  # noqa: E402
from baselines.evaluation.rollout import run_episode  # noqa: E402
from baselines.policies.ppo import PPOPolicy, TeamActor, batched_hard_j, load_run, shipped_model_dir  # noqa: E402
from baselines.policies.simple import RandomPolicy, StationaryPolicy  # noqa: E402
from baselines.training.rundir import EVAL_SEED, TrainArgs  # noqa: E402
from baselines.training.sb3 import build_model  # noqa: E402
from baselines.training.sb3_vec_env import PEVecEnv, SlotFeatures, sort_targets, target_claims  # noqa: E402
from baselines.training.train import train  # noqa: E402
from pe_env.observation import observation_slots, slot_slice  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))  # shared with bench_faults.py
from tamper import RESUME_HP, kill_when  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
SMALL = pe_env.make_config("small")
TINY_PPO = {"n_steps": 8, "batch_size": 32, "n_epochs": 2}

torch.set_num_threads(1)


def _python(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, *args], cwd=ROOT, capture_output=True, text=True, timeout=120,
                          check=False)


def test_vec_env_matches_batched_env_and_ends_episodes():
    venv = PEVecEnv(SMALL, 3)
    ref = pe_env.BatchedPursuitEvasion(SMALL, 3)
    n, d = SMALL.n_agents, ref.obs_low.shape[0]
    assert venv.num_envs == 3 * n
    assert venv.observation_space.shape == (d + n,)
    venv.seed(7)
    obs = venv.reset()
    ref_obs = ref.reset(seed=7)
    assert obs.shape == (3 * n, d + n) and obs.dtype == np.float32
    np.testing.assert_array_equal(obs[:, :d], ref_obs.reshape(3 * n, d))
    np.testing.assert_array_equal(obs[:, d:], np.tile(np.eye(n, dtype=np.float32), (3, 1)))
    assert [i["copy_seed"] for i in venv.reset_infos] == [7, 7, 8, 8, 9, 9]
    rng = np.random.default_rng(0)
    for k in range(SMALL.n_steps):
        act = rng.uniform(-1, 1, size=(3 * n, 2)).astype(np.float32)
        obs, rew, dones, infos = venv.step(act)
        ref_obs, ref_rew, trunc, _ = ref.step(act.reshape(3, n, 2))
        np.testing.assert_allclose(rew, np.repeat(ref_rew, n).astype(np.float32))
        last = k == SMALL.n_steps - 1
        assert dones.all() == last and dones.any() == last and trunc.tolist() == [last] * 3
        if not last:
            assert "terminal_observation" not in infos[0]
            np.testing.assert_array_equal(obs[:, :d], ref_obs.reshape(3 * n, d))
    for k, info in enumerate(infos):
        np.testing.assert_array_equal(info["terminal_observation"][:d], ref_obs.reshape(3 * n, d)[k])
        assert info["TimeLimit.truncated"] is True
        assert info["episode"]["l"] == SMALL.n_steps
    # Auto-reset: the returned observations start a new episode with the whole horizon left.
    t_left = obs[:, 2]
    np.testing.assert_allclose(t_left, SMALL.horizon, rtol=1e-6)
    assert not np.allclose(obs[:, :d], ref_obs.reshape(3 * n, d))


def test_vec_env_sb3_api():
    venv = PEVecEnv(SMALL, 2, render_mode="rgb_array")
    venv.reset()
    assert venv.get_attr("config") == [SMALL] * venv.num_envs
    assert venv.get_attr("num_envs", indices=[0, 3]) == [2, 2]
    assert venv.env_is_wrapped(object) == [False] * venv.num_envs
    assert venv.env_method("observe", indices=1)[0].shape == (2, SMALL.n_agents, venv.batched.obs_low.shape[0])
    venv.set_attr("render_mode", None)
    assert venv.render() is None
    venv.set_attr("render_mode", "rgb_array")
    with pytest.raises(ValueError, match="indices"):
        venv.set_attr("render_mode", None, indices=[0])
    frame = venv.render()
    assert frame.ndim == 3 and frame.shape[2] == 3 and frame.dtype == np.uint8
    with pytest.raises(ValueError, match="actions"):
        venv.step(np.zeros((3, 2), np.float32))
    venv.close()


def test_sort_targets_permutes_target_blocks_nearest_first():
    cfg = pe_env.make_config("random")
    obs = pe_env.BatchedPursuitEvasion(cfg, 4).reset(seed=5)
    out = sort_targets(cfg, obs)
    m = cfg.n_targets
    slots = observation_slots(cfg)
    start = dict(zip([sl.name for sl in slots], np.cumsum([0] + [sl.size for sl in slots])))
    blocks = {name: slice(start[name], start[name] + 2 * m) for name in ("target_rel_pos", "target_vel")}
    rel, vel = (obs[..., blocks[k]].reshape(4, 4, m, 2) for k in ("target_rel_pos", "target_vel"))
    srel, svel = (out[..., blocks[k]].reshape(4, 4, m, 2) for k in ("target_rel_pos", "target_vel"))
    dist = np.linalg.norm(srel, axis=-1)
    assert np.all(np.diff(dist, axis=-1) >= 0)
    # Each (position, velocity) pair moves together: the sorted pairs are the original pairs.
    for b in range(4):
        for i in range(4):
            pairs = {tuple(np.r_[p, v]) for p, v in zip(rel[b, i], vel[b, i])}
            assert {tuple(np.r_[p, v]) for p, v in zip(srel[b, i], svel[b, i])} == pairs
    rest = np.ones(obs.shape[-1], bool)
    rest[blocks["target_rel_pos"]] = rest[blocks["target_vel"]] = False
    np.testing.assert_array_equal(out[..., rest], obs[..., rest])
    assert not np.array_equal(out, obs)


def test_target_claims_match_distances_from_positions():
    cfg = pe_env.make_config("random")
    env = pe_env.BatchedPursuitEvasion(cfg, 3)
    obs = env.reset(seed=11)
    claims = target_claims(cfg, obs)
    for b in range(3):
        xi = env.privileged(b).target_positions(np.float64(cfg.t0))
        d = np.linalg.norm(xi[None] - env.positions[b][:, None], axis=-1)  # (N, M)
        for i in range(cfg.n_agents):
            others = np.delete(d, i, axis=0).min(axis=0)
            np.testing.assert_allclose(claims[b, i], others - d[i], atol=1e-5)
    # Exactly one agent claims each target (ties have probability zero).
    assert np.all((claims > 0).sum(axis=1) == 1)
    feats = SlotFeatures(cfg, agent_ids=True, sort_targets=True, claims=True)
    low, high = feats.bounds(env.obs_low, env.obs_high)
    out = feats(obs)
    assert out.shape[-1] == low.shape[0] == obs.shape[-1] + cfg.n_targets + cfg.n_agents
    assert np.all(out >= low) and np.all(out <= high)


def test_assigned_order_puts_each_agents_hungarian_target_first():
    """sort_targets='assigned': block 0 is the agent's target in the greedy heuristic's assignment."""
    from baselines.policies.heuristics import assign_targets

    cfg = pe_env.make_config("random")
    env = pe_env.BatchedPursuitEvasion(cfg, 6)
    obs = env.reset(seed=2)
    first = sort_targets(cfg, obs, "assigned")[..., slot_slice(observation_slots(cfg), "target_rel_pos")][..., :2]
    nearest_differs = False
    for b in range(6):
        xi = env.privileged(b).target_positions(np.float64(cfg.t0))
        d = np.linalg.norm(xi[None] - env.positions[b][:, None], axis=-1)  # (N, M)
        want = assign_targets(d, cfg.agent_range)
        np.testing.assert_allclose(first[b], xi[want] - env.positions[b], atol=1e-5)
        nearest_differs |= bool(np.any(want != d.argmin(axis=1)))
    assert nearest_differs  # the seeds include a state where the assignment is not "everyone to the nearest"
    assert SlotFeatures(cfg, sort_targets=True).sort_targets == "nearest"
    with pytest.raises(ValueError, match="sort_targets"):
        SlotFeatures(cfg, sort_targets="random")


def _first_rollout(seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[np.ndarray]]:
    model = PPO("MlpPolicy", PEVecEnv(SMALL, 2), seed=seed, device="cpu", **TINY_PPO)
    model.learn(3 * TINY_PPO["n_steps"] * model.env.num_envs)
    buf = model.rollout_buffer
    return buf.observations.copy(), buf.actions.copy(), buf.rewards.copy(), [
        p.detach().clone().numpy() for p in model.policy.parameters()]


def test_same_seed_gives_identical_training_and_other_seed_differs():
    a, b, c = _first_rollout(0), _first_rollout(0), _first_rollout(1)
    for x, y in zip(a[:3], b[:3]):
        np.testing.assert_array_equal(x, y)
    for x, y in zip(a[3], b[3]):
        np.testing.assert_array_equal(x, y)
    assert not np.array_equal(a[1], c[1])


def test_train_py_end_to_end_and_evaluate_loads_the_run(tmp_path):
    run = tmp_path / "run"
    res = _python("train.py", "--scenario", "small", "--total-timesteps", "2000", "--n-envs", "4",
                  "--eval-freq", "1000", "--eval-episodes", "3", "--checkpoint-freq", "1000",
                  "--references", "stationary", "--out", str(run), "--no-progress-bar")
    assert res.returncode == 0, res.stderr
    for name in ("config.json", "args.json", "hyperparams.json", "model.zip", "vecnormalize.pkl", "best_model.zip",
                 "best_vecnormalize.pkl", "evaluations.json", "training_curve.png"):
        assert (run / name).is_file(), name
    assert list((run / "checkpoints").glob("ppo_*_steps.zip"))
    assert list((run / "tb").iterdir())
    assert pe_env.PEConfig(**json.loads((run / "config.json").read_text())) == SMALL
    ev = json.loads((run / "evaluations.json").read_text())
    assert [h["timesteps"] for h in ev["history"]][0] == 0 and len(ev["history"]) >= 2
    assert ev["references"]["stationary"]["J_mean"] > 0
    res = _python("evaluate.py", "--policy", "ppo", "--model", str(run), "--scenario", "small",
                  "--episodes", "3", "--seed", str(EVAL_SEED))
    assert res.returncode == 0, res.stderr
    assert "policy=ppo" in res.stdout and "mean" in res.stdout
    # evaluate.py replays the evaluation seeds with the best model: the same hard J as training recorded.
    best = min(ev["history"], key=lambda h: h["J_mean"])
    mean_line = next(line for line in res.stdout.splitlines() if line.strip().startswith("mean"))
    assert float(mean_line.split()[1]) == pytest.approx(best["J_mean"], abs=1e-3)


def test_centralised_mode_trains(tmp_path):
    args = TrainArgs(scenario="small", mode="centralised", total_timesteps=256, n_envs=2, eval_freq=0,
                     references="", out=str(tmp_path / "c"), progress_bar=False)
    run = train(args)
    actor, cfg, saved = load_run(run, "final")
    assert saved["mode"] == "centralised" and cfg == SMALL
    obs = pe_env.BatchedPursuitEvasion(SMALL, 3).reset(seed=0)
    act = actor(obs)
    assert act.shape == (3, SMALL.n_agents, 2) and np.all(np.abs(act) <= 1)


def test_save_load_round_trip_gives_identical_actions(tmp_path):
    args = TrainArgs(scenario="small", total_timesteps=1000, n_envs=2, progress_bar=False)
    model, env, _, hp = build_model(args)
    model.learn(1000)
    (tmp_path / "config.json").write_text(SMALL.to_json())
    (tmp_path / "args.json").write_text(json.dumps({"mode": "shared", "agent_ids": hp["agent_ids"],
                                                    "sort_targets": hp["sort_targets"]}))
    model.save(tmp_path / "model.zip")
    env.save(tmp_path / "vecnormalize.pkl")
    live = TeamActor(model, env.normalize_obs, "shared", SlotFeatures(SMALL, hp["agent_ids"], hp["sort_targets"]))
    loaded, cfg, _ = load_run(tmp_path, "final")
    obs = pe_env.BatchedPursuitEvasion(SMALL, 5).reset(seed=3)
    np.testing.assert_array_equal(live(obs), loaded(obs))
    assert np.abs(live(obs)).max() > 0
    # the actor's direct call (no set_training_mode walk each step) gives predict's numbers
    assert not loaded.model.policy.training
    x = loaded.normalize(loaded.features(obs, None, None).reshape(5 * SMALL.n_agents, -1))
    np.testing.assert_array_equal(loaded._predict(x), loaded.model.predict(x, deterministic=True)[0])
    with pytest.raises(ValueError, match="best_model.zip"):
        load_run(tmp_path, "best")


def test_learning_beats_random_and_stationary_on_small(tmp_path):
    args = TrainArgs(scenario="small", total_timesteps=80_000, eval_freq=0, references="",
                     out=str(tmp_path / "learn"), progress_bar=False)
    run = train(args)
    actor, cfg, _ = load_run(run, "final")
    episodes = 20
    j_ppo = batched_hard_j(actor, cfg, EVAL_SEED, episodes).mean()
    j_ref = {}
    for policy in (RandomPolicy(), StationaryPolicy()):
        j_ref[policy.name] = np.mean([run_episode(cfg, policy, EVAL_SEED + k)[0].metrics()["J_hard"]
                                      for k in range(episodes)])
    assert j_ppo < j_ref["random"] and j_ppo < j_ref["stationary"], (j_ppo, j_ref)


def test_the_progress_bar_ends_at_the_agent_steps_that_run():
    """PPO runs whole rollouts: --total-timesteps 200000 on small (64 slots × 60 steps) runs 53 of them."""
    from types import SimpleNamespace

    from baselines.training.sb3 import progress_bar

    env = SimpleNamespace(num_envs=64)
    for done, total, want in ((0, 200_000, 203_520), (3_840, 200_000, 199_680), (0, 7_680, 7_680)):
        bar = progress_bar()
        bar.init_callback(SimpleNamespace(n_steps=60, num_timesteps=done, get_env=lambda: env))
        bar.on_training_start({"total_timesteps": total}, {})
        try:
            assert bar.pbar.total == want, (done, total)
        finally:
            bar.pbar.close()


def test_ppo_policy_errors():
    with pytest.raises(ValueError, match="not a train.py run"):
        PPOPolicy(model=str(ROOT))
    policy = PPOPolicy()
    env = pe_env.parallel_env("large")
    env.reset(seed=0)
    if not shipped_model_dir("large").is_dir():
        with pytest.raises(ValueError, match="no shipped ppo model"):
            policy.reset(env.privileged)
    with pytest.raises(ValueError, match="mode"):
        TeamActor(None, None, "decentral", True)


def test_difference_reward_is_each_agents_counterfactual_credit():
    """reward='difference': per-slot −cost with coverage credited as m_{−i} − m; episode stats stay the team's."""
    team, diff = PEVecEnv(SMALL, 2), PEVecEnv(SMALL, 2, reward="difference")
    ref = pe_env.BatchedPursuitEvasion(SMALL, 2, agent_parts=True)
    for v in (team, diff):
        v.seed(3)
        v.reset()
    ref.reset(seed=3)
    rng = np.random.default_rng(0)
    n, w = SMALL.n_agents, SMALL
    for _ in range(SMALL.n_steps):
        act = rng.uniform(-1, 1, size=(2 * n, 2)).astype(np.float32)
        _, r_team, _, i_team = team.step(act)
        _, r_diff, _, i_diff = diff.step(act)
        _, _, _, parts = ref.step(act.reshape(2, n, 2))
        want = -(w.w_energy * parts["agent_energy"] + (w.w_detect * parts["agent_detect"]
                                                       - w.w_missed * parts["agent_sole_coverage"]) / w.horizon)
        np.testing.assert_allclose(r_diff, want.reshape(-1).astype(np.float32), rtol=1e-5, atol=1e-6)
    assert not np.allclose(r_diff, r_team)
    assert [i["episode"]["r"] for i in i_diff] == [i["episode"]["r"] for i in i_team]
    with pytest.raises(ValueError, match="reward"):
        PEVecEnv(SMALL, 2, reward="shaped")


def test_behaviour_clone_fits_the_expert_and_the_normaliser():
    """The warm start moves the actor's mean towards the expert's actions and feeds VecNormalize its data."""
    from baselines.training.sb3 import make_train_env
    from baselines.training.warmstart import BCSpec, behaviour_clone, collect_demonstrations

    feats = SlotFeatures(SMALL, agent_ids=True, sort_targets="assigned")
    env = make_train_env(SMALL, "shared", 2, 0, feats, {"norm_obs": True, "norm_reward": True}, 0.99, "difference")
    model = PPO("MlpPolicy", env, seed=0, device="cpu", **TINY_PPO)
    demos = collect_demonstrations(SMALL, "greedy", 6, 100, feats, "difference")
    assert demos.obs.shape[:2] == demos.actions.shape[:2] == demos.rewards.shape == (SMALL.n_steps, 6 * SMALL.n_agents)
    count = env.obs_rms.count

    def mse() -> float:
        act, _ = model.predict(env.normalize_obs(demos.obs.reshape(-1, demos.obs.shape[-1])), deterministic=True)
        return float(np.mean((act - demos.actions.reshape(-1, 2)) ** 2))

    before = mse()
    stats = behaviour_clone(model, env, demos, BCSpec(expert="greedy", episodes=6, epochs=15, batch_size=256), 0.99, 0)
    assert env.obs_rms.count > count
    assert mse() < 0.5 * before and stats["bc_actor_mse"] < before
    with pytest.raises(ValueError, match="bc.epochs"):
        BCSpec(epochs=0)


def _tensors(run: Path, name: str) -> dict:
    with zipfile.ZipFile(run / name) as z:
        return {n: torch.load(io.BytesIO(z.read(n)), weights_only=False) for n in z.namelist() if n.endswith(".pth")}


def _same(x, y) -> bool:
    if isinstance(x, torch.Tensor):
        return torch.equal(x, y)
    if isinstance(x, dict):
        return x.keys() == y.keys() and all(_same(x[k], y[k]) for k in x)
    if isinstance(x, (list, tuple)):
        return len(x) == len(y) and all(_same(a, b) for a, b in zip(x, y))
    return x == y


def test_run_killed_after_a_checkpoint_and_resumed_ends_bitwise_identical(tmp_path):
    (tmp_path / "hp.yml").write_text(RESUME_HP)
    flags = ["train.py", "--scenario", "small", "--hyperparams", str(tmp_path / "hp.yml"), "--total-timesteps", "1920",
             "--eval-freq", "640", "--eval-episodes", "2", "--checkpoint-freq", "320", "--references", "",
             "--no-progress-bar"]
    clean, killed = tmp_path / "clean", tmp_path / "killed"
    res = _python(*flags, "--out", str(clean))
    assert res.returncode == 0, res.stderr
    rc = kill_when([sys.executable, *flags, "--out", str(killed)], (killed / "checkpoints" / "resume.pt").exists,
                   limit_s=120)
    assert rc == -signal.SIGKILL and not (killed / "model.zip").exists()
    res = _python("train.py", "--resume", str(killed), "--no-progress-bar")
    assert res.returncode == 0, res.stderr
    for name in ("model.zip", "best_model.zip"):  # parameters and optimiser state
        assert _same(_tensors(clean, name), _tensors(killed, name)), name
    a, b = (pickle.loads((run / "vecnormalize.pkl").read_bytes()) for run in (clean, killed))
    for rms in ("obs_rms", "ret_rms"):
        for k in ("mean", "var", "count"):
            np.testing.assert_array_equal(getattr(getattr(a, rms), k), getattr(getattr(b, rms), k))
    ea, eb = (json.loads((run / "evaluations.json").read_text()) for run in (clean, killed))
    assert [(h["timesteps"], h["J"]) for h in ea["history"]] == [(h["timesteps"], h["J"]) for h in eb["history"]]
    assert ea["curriculum"] == eb["curriculum"] and len(ea["curriculum"]) > 2
    res = _python("train.py", "--resume", str(killed), "--no-progress-bar")  # a finished run is not resumed
    assert res.returncode == 2 and "finished already" in res.stderr
