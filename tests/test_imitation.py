"""Issue 16: the teacher's demonstrations (Minari), the history inputs and the imitation learners on `small`."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

import pe_env
from baselines.cli import UsageError
from baselines.policies.features import SlotFeatures, sort_targets, target_accelerations, target_order
from baselines.policies.ppo import load_run
from baselines.training.demos import DemoArgs, build_demonstrations, load_demonstrations
from baselines.training.imitation import ImitationSpec, imitation_spec, teacher_slots
from baselines.training.rundir import TrainArgs, load_hyperparams, recipe_names
from baselines.training.train import train
from pe_env.env import PursuitEvasionEnv

ROOT = Path(__file__).resolve().parents[1]
SAMPLE = ROOT / "tests" / "data" / "demos_small"  # 6 oracle-fast episodes, train seeds 9990-9995
SMALL = pe_env.make_config("small")
BLOCK = {"n_envs": 2, "n_timesteps": 480, "policy": "MlpPolicy", "agent_ids": True, "sort_targets": "assigned",
         "reward": "difference", "prev_action": True, "target_acc": True,
         "normalize": {"norm_obs": True, "norm_reward": True}, "n_steps": 60, "batch_size": 120, "n_epochs": 2,
         "policy_kwargs": {"net_arch": {"pi": [32], "vf": [32]}}}
FIT = {"demos": str(SAMPLE), "episodes": 5, "held_out": 1, "epochs": 40, "batch_size": 128}


def test_the_sample_is_the_oracles_episodes_and_replays_exactly():
    data = load_demonstrations(SAMPLE)
    t, n = SMALL.n_steps, SMALL.n_agents
    assert data.teacher == "oracle-fast" and data.seeds.tolist() == list(range(9990, 9996))
    assert data.obs.shape[:3] == (6, t + 1, n) and data.actions.shape == (6, t, n, 2)
    env = PursuitEvasionEnv(SMALL)
    obs, _ = env.reset(seed=int(data.seeds[2]))
    assert np.array_equal(np.stack([obs[a] for a in env.possible_agents]), data.obs[2, 0])
    feats = SlotFeatures(SMALL, sort_targets="assigned", prev_action=True, target_acc=True)
    slots = teacher_slots(data, feats, "difference")  # replays the episodes and checks obs and J
    assert slots.obs.shape[:2] == (t, 6 * n) and np.allclose(slots.j_hard, data.j_hard)
    # J is the teacher's and well below what standing still costs
    still = [pe_env.core.step_costs(SMALL, pe_env.core.trajectory_parts(
        SMALL, np.repeat(data.obs[i, :1, :, :2].astype(float), t + 1, axis=0),
        *(getattr(pi, k) for k in ("target_a", "target_b", "target_c"))))[0].sum()
        for i, pi in enumerate([_privileged(int(s)) for s in data.seeds])]
    assert np.all(data.j_hard < np.asarray(still))


def _privileged(seed):
    env = PursuitEvasionEnv(SMALL)
    env.reset(seed=seed)
    return env.privileged


def test_build_is_resumable_and_refuses_another_build(tmp_path):
    out = tmp_path / "demos"
    args = DemoArgs(scenario="small", teacher="greedy", episodes=2, shard=2, out=str(out), progress=False)
    build_demonstrations(args)
    first = json.loads((out / "shards" / "small-greedy-seed00000-v0" / "shard.json").read_text())
    build_demonstrations(DemoArgs(**{**args.__dict__, "episodes": 3}))
    again = json.loads((out / "shards" / "small-greedy-seed00000-v0" / "shard.json").read_text())
    assert again == first  # the finished shard was kept, only seed 2 was played
    data = load_demonstrations(out)
    assert data.seeds.tolist() == [0, 1, 2] and data.obs.shape[0] == 3
    res = subprocess.run([sys.executable, "demos.py", "--teacher", "stationary", "--episodes", "2", "--out", str(out)],
                         cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert res.returncode == 2 and "--overwrite" in res.stderr
    res = subprocess.run([sys.executable, "demos.py", "--first-seed", "9999", "--episodes", "2", "--out",
                          str(tmp_path / "x")], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert res.returncode == 2 and "train seeds" in res.stderr


def test_target_acc_is_twice_a_in_the_assigned_order():
    env = PursuitEvasionEnv(SMALL)
    o0, _ = env.reset(seed=3)
    o1, *_ = env.step({a: np.zeros(2) for a in env.possible_agents})
    prev, now = (np.stack([o[a] for a in env.possible_agents]) for o in (o0, o1))
    acc = target_accelerations(SMALL, now, prev)
    assert np.allclose(acc, 2 * env.privileged.target_a[None], atol=0.05)  # float32 velocities over dt
    feats = SlotFeatures(SMALL, agent_ids=False, sort_targets="assigned", target_acc=True)
    x = feats(now, None, prev)
    d = now.shape[-1]
    assert np.array_equal(x[:, :d], sort_targets(SMALL, now, "assigned"))
    order = target_order(SMALL, now, "assigned")
    assert np.array_equal(x[:, d:], np.take_along_axis(acc, order[..., None], axis=-2).reshape(len(now), -1))
    assert np.all(feats(now)[:, d:] == 0.0)  # no previous observation: zeros
    lo, hi = feats.bounds(*(np.full(d, v, np.float32) for v in (-1.0, 1.0)))
    assert lo.size == x.shape[-1] and np.all(np.abs(x[:, d:]) <= hi[d:])


def _train(tmp_path, name, imitation, steps=None):
    hp = tmp_path / "hp.yml"
    hp.write_text(yaml.safe_dump({"small": BLOCK, "recipes": {name: {"imitation": imitation}}}))
    return train(TrainArgs(scenario="small", hyperparams=str(hp), recipe=name, out=str(tmp_path / name),
                           total_timesteps=steps, eval_freq=240, eval_episodes=2, references="",
                           progress_bar=False))


def test_bc_fits_the_teacher_and_the_run_loads(tmp_path):
    run = _train(tmp_path, "bc", {"method": "bc", **FIT})
    ev = json.loads((run / "evaluations.json").read_text())
    bc = ev["imitation"]["bc"]
    assert ev["imitation"]["teacher"] == "oracle-fast" and ev["total_timesteps"] == 0  # no PPO after the fit
    assert bc["train_mse"] < 0.05 and bc["held_out_mse"] > 0 and ev["history"][0]["timesteps"] == 0
    assert ev["history"][0]["J_mean"] == pytest.approx(bc["dev_J"])
    assert "targets' laws and the observers' schedule" in ev["imitation"]["privileged_in_training"]  # oracle-fast's
    actor, cfg, args = load_run(run)
    assert args["target_acc"] and args["prev_action"] and cfg.name == "small"


def test_dagger_labels_the_students_states_with_the_replanning_oracle(tmp_path):
    labeller = {"every": 1, "stages": 2, "alphas": (1.0, 10.0, 100.0), "starts": ["assign"], "max_iter": 40,
                "stage_iter": 30}
    run = _train(tmp_path, "dagger", {"method": "dagger", **FIT, "epochs": 5, "rounds": 1, "round_episodes": 1,
                                      "labeller_kwargs": labeller})
    dagger = json.loads((run / "evaluations.json").read_text())["imitation"]["dagger"]
    (rnd,) = dagger["rounds"]
    assert rnd["pairs"] == (5 + 1) * SMALL.n_steps * SMALL.n_agents and rnd["label_s"] > 0
    assert rnd["student_J"] > 0 and rnd["label_mse_before"] > 0 and dagger["kept_round"] in (0, 1)


def test_kickstart_runs_ppo_with_a_decaying_imitation_term(tmp_path):
    run = _train(tmp_path, "ks", {"method": "kickstart", **FIT, "epochs": 5, "log_std": -2.0, "bc_steps": 2,
                                  "bc_decay_fraction": 1.0}, steps=960)
    ev = json.loads((run / "evaluations.json").read_text())
    hist = ev["imitation"]["kickstart"]["timesteps_weight_loss"]
    assert len(hist) >= 2 and hist[0][1] > hist[-1][1] >= 0  # the weight decays
    assert ev["history"][-1]["timesteps"] >= 960


def test_the_teacher_recipes_are_history_free_and_take_each_tasks_demo_counts():
    """Issue 22: the clone with its previous action copies itself, so the default student sees no history."""
    for name in ("bc_oracle", "dagger_oracle", "kickstart_oracle"):
        hp = load_hyperparams(None, "small", name)
        assert not hp.get("prev_action") and not hp.get("target_acc"), name
    assert {"bc_oracle_hist", "kickstart_oracle_hist", "bc_oracle_acc"} <= set(recipe_names())
    dagger = imitation_spec(load_hyperparams(None, "small", "dagger_oracle"))
    assert dagger.rounds >= 6 and dagger.round_episodes >= 16
    large = imitation_spec(load_hyperparams(None, "large", "kickstart_oracle"))
    assert (large.episodes, large.held_out) == (72, 8)  # the scenario block's demos mapping
    assert imitation_spec({"demos": {"episodes": 9}, "imitation": {"method": "bc", "episodes": 7}}).episodes == 7
    with pytest.raises(ValueError, match="demos=.*unknown keys"):
        imitation_spec({"demos": {"episode": 9}, "imitation": {"method": "bc"}})


def test_an_imitation_runs_entry_names_its_teacher(tmp_path):
    from baselines.leaderboard.entries import _training_block

    run = _train(tmp_path, "bc", {"method": "bc", **FIT, "epochs": 2})
    block = _training_block([{"path": run, "task": "small", "run": 0}])
    assert block["teacher"] == "oracle-fast"
    demo = block["demonstrations"]["small"]
    assert demo["episodes"] == 5 and demo["method"] == "bc" and demo["teacher_s"] > 0


def test_an_observation_only_teacher_passes_nothing_privileged():
    from baselines.training.imitation import _privileged_in_training

    assert _privileged_in_training("oracle-obs").startswith("none beyond the observations")
    assert "targets' laws" in _privileged_in_training("oracle-mpc")


def test_extra_sets_are_fitted_whole_beside_the_demonstrations(tmp_path):
    """A DART set goes in with ``extra_demos``: every episode fitted, the held-out ones still the main set's."""
    run = _train(tmp_path, "bc", {"method": "bc", **FIT, "epochs": 2, "extra_demos": [str(SAMPLE)]})
    im = json.loads((run / "evaluations.json").read_text())["imitation"]
    (extra,) = im["extra_demos"]
    assert extra["episodes"] == 6 and extra["teacher"] == "oracle-fast" and extra["teacher_s"] > 0
    assert im["demo_episodes"] == 5 and im["bc"]["held_out_mse"] > 0
    with pytest.raises(ValueError, match="imitation.extra_demos"):
        ImitationSpec(method="bc", extra_demos="runs/demos/small/oracle-obs-dart0.2")


def test_bad_imitation_blocks():
    with pytest.raises(ValueError, match="imitation.method"):
        ImitationSpec(method="gail")
    with pytest.raises(ValueError, match="imitation.rounds"):
        ImitationSpec(method="dagger", rounds=-1)
    with pytest.raises(ValueError, match="bc_decay_fraction"):
        ImitationSpec(method="kickstart", bc_decay_fraction=0.0)


def test_history_inputs_agree_between_training_env_demonstrations_and_actor():
    """PEVecEnv's slots, the demonstrations' slots and TeamActor's inputs are the same map of the same history."""
    from baselines.policies.ppo import TeamActor
    from baselines.training.sb3_vec_env import PEVecEnv

    data = load_demonstrations(SAMPLE).subset(slice(0, 2))
    feats = SlotFeatures(SMALL, sort_targets="assigned", prev_action=True, target_acc=True)
    demo = teacher_slots(data, feats, "team")
    venv = PEVecEnv(SMALL, 2, sort_targets="assigned", prev_action=True, target_acc=True)
    venv.seed(int(data.seeds[0]))
    seen = [venv.reset()]

    class Teacher:
        """Answers with the teacher's actions of step t (so they become the actor's previous ones) and records."""

        inputs: list = []
        t = 0

        def predict(self, x, deterministic=True):
            self.inputs.append(x.copy())
            return data.actions[:, self.t].reshape(-1, 2), None

    rec = Teacher()
    actor = TeamActor(rec, None, "shared", feats)
    actor.reset()
    for t in range(3):
        rec.t = t
        actor(data.obs[:, t])
        venv.step_async(data.actions[:, t].reshape(-1, 2))
        seen.append(venv.step_wait()[0])
    for t in range(3):
        assert np.allclose(seen[t], demo.obs[t], atol=1e-5), t
        assert np.allclose(rec.inputs[t], demo.obs[t], atol=1e-5), t
    assert np.abs(demo.obs[2][:, -SMALL.n_agents - 2 * SMALL.n_targets:-SMALL.n_agents]).max() > 0  # accelerations


@pytest.mark.parametrize("scenario", sorted(pe_env.SCENARIOS))
@pytest.mark.parametrize("name", ["student", "ppo-residual", "student-residual"])
def test_the_learned_families_play_their_shipped_models_on_every_scenario(name, scenario):
    """``evaluate``'s ``student``, ``ppo-residual`` and ``student-residual`` play the shipped run of each scenario:
    its J on the first dev seed is the one its training's model selection measured for the kept model (the batched
    evaluation and the ParallelEnv agree)."""
    from baselines.evaluation.registry import make_policy
    from baselines.evaluation.rollout import run_episode
    from baselines.policies.ppo import shipped_model_dir

    run = shipped_model_dir(scenario, name)
    policy = make_policy(name)
    assert policy.track == "learned" and not policy.uses_privileged_info
    hist = json.loads((run / "evaluations.json").read_text())
    best = [h for h in hist["history"] if h["J_mean"] <= min(x["J_mean"] for x in hist["history"])][-1]
    record, _ = run_episode(pe_env.make_config(scenario), policy, seed=hist["eval_seed"])
    assert record.metrics()["J_hard"] == pytest.approx(best["J"][0], rel=1e-6)
    args = json.loads((run / "args.json").read_text())
    if name == "student":
        assert hist["imitation"]["teacher"] == "oracle-fast" and hist["imitation"]["method"] == "kickstart"
    elif name == "student-residual" and scenario != "paper":  # the dev seeds' choice: greedy-avoid-obs's residual
        assert not hist.get("imitation") and args["recipe"] == "ppo_residual_avoid" and args["residual"]["avoid"]
    else:  # no teacher: plain PPO on the residual of greedy-obs
        assert not hist.get("imitation") and args["residual"] and args["recipe"] == "ppo_residual_suite"
        assert args["residual"]["hysteresis"] > 0 and not args["residual"].get("avoid")  # the suite's greedy settings


def test_dart_set_keeps_the_clean_labels_and_replays_the_noisy_path(tmp_path):
    """``--noise`` (DART): the env gets the noisy action, the set's labels are the teacher's clean ones; a teacher
    that re-plans labels the states off its path; the replay for the student's slots follows the executed actions."""
    out = tmp_path / "dart"
    args = DemoArgs(scenario="small", teacher="greedy-obs", episodes=2, shard=2, out=str(out), progress=False,
                    noise=0.3)
    build_demonstrations(args)
    data = load_demonstrations(out)
    gap = np.abs(data.labels - data.actions)
    assert gap.max() > 0.1 and np.all(np.abs(data.actions) <= 1.0)  # noisy actions, clipped to the box
    clean = load_demonstrations(build_demonstrations(DemoArgs(**{**args.__dict__, "noise": 0.0,
                                                                 "out": str(tmp_path / "clean")})))
    assert np.array_equal(clean.labels, clean.actions) and not np.allclose(clean.obs, data.obs)
    slots = teacher_slots(data, SlotFeatures(SMALL, sort_targets="assigned", target_acc=True), "difference")
    assert np.allclose(slots.j_hard, data.j_hard)  # replayed with the executed actions
    assert np.array_equal(slots.actions, data.labels.transpose(1, 0, 2, 3).reshape(SMALL.n_steps, -1, 2))
    again = load_demonstrations(build_demonstrations(args))  # the same seeds draw the same noise
    assert np.array_equal(again.actions, data.actions)
    with pytest.raises(UsageError, match="--overwrite"):
        build_demonstrations(DemoArgs(**{**args.__dict__, "noise": 0.1}))
