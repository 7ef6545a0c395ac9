"""pe_env as a batched TorchRL env (``pe_env.torchrl_env``): specs, the ParallelEnv's episodes, resets, a collector.

Runs in the main venv (torchrl 0.15) and in BenchMARL's (torchrl 0.11; ``.ci/run``).
"""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("torchrl")

from torchrl.envs.utils import check_env_specs  # noqa: E402

import pe_env  # noqa: E402
from pe_env.observation import observation_slots, slot_bounds  # noqa: E402
from pe_env.torchrl_batched import PursuitEvasionTorchRLEnv  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
SMALL = pe_env.make_config("small")
BACKENDS = ["numpy", "torch"]


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("smooth_infos", [True, False])
def test_specs_pass_torchrls_own_check(smooth_infos, backend):
    env = PursuitEvasionTorchRLEnv(SMALL, num_envs=3, seed=0, smooth_infos=smooth_infos, backend=backend)
    check_env_specs(env, seed=0)
    n, d = SMALL.n_agents, env.batched.obs_low.shape[0]
    assert env.batch_size == (3,)
    assert env.full_observation_spec["agents", "observation"].shape == (3, n, d)
    assert env.full_action_spec["agents", "action"].shape == (3, n, 2)
    assert env.full_reward_spec["agents", "reward"].shape == (3, n, 1)
    assert env.full_done_spec["agents", "truncated"].shape == (3, n, 1) and env.full_done_spec["done"].shape == (3, 1)
    assert ("cost_smooth" in env.full_observation_spec["info"].keys()) == smooth_infos


def test_unit_box_maps_observation_and_state_onto_minus_one_one():
    raw = PursuitEvasionTorchRLEnv(SMALL, num_envs=4, seed=3)
    unit = PursuitEvasionTorchRLEnv(SMALL, num_envs=4, seed=3, unit_box=True)
    check_env_specs(unit, seed=3)
    unit.set_seed(3)
    zero = lambda td: td.set(("agents", "action"), torch.zeros(4, SMALL.n_agents, 2))  # noqa: E731
    r, u = raw.rollout(SMALL.n_steps, policy=zero), unit.rollout(SMALL.n_steps, policy=zero)
    for key, box in ((("agents", "observation"), raw.obs_box), ("state", raw.state_box)):
        low, high = (torch.as_tensor(v, dtype=torch.float64) for v in box)
        expected = (r[key].double() - (high + low) / 2) / ((high - low) / 2)
        torch.testing.assert_close(u[key].double(), expected, rtol=0, atol=1e-5)
        assert float(u[key].abs().max()) <= 1.0 + 1e-6
    torch.testing.assert_close(u["next", "info", "cost_hard"], r["next", "info", "cost_hard"], rtol=0, atol=0)


def test_features_need_their_bounds_of_their_width():
    with pytest.raises(ValueError, match="features and features_bounds go together"):
        PursuitEvasionTorchRLEnv(SMALL, num_envs=2, features=lambda obs: obs)
    with pytest.raises(ValueError, match="features_bounds of shapes"):
        PursuitEvasionTorchRLEnv(SMALL, num_envs=2, features=lambda obs: obs, features_bounds=(np.ones(3), np.zeros(3)))
    env = PursuitEvasionTorchRLEnv(SMALL, num_envs=2, features=lambda obs: obs, features_bounds=(-np.ones(3),
                                                                                                np.ones(3)))
    with pytest.raises(ValueError, match=r"features returned shape \(2, 2, \d+\); accepted: \(2, 2, 3\)"):
        env.reset()


def test_difference_reward_pays_each_agent_its_own_and_leaves_the_team_cost():
    """reward="difference": agent i gets −difference_costs of its step, as SB3's slot rewards; the infos: the team's."""
    from pe_env.batched import BatchedPursuitEvasion
    from pe_env.env import difference_costs

    cfg, b = pe_env.make_config("random"), 3
    team = PursuitEvasionTorchRLEnv(cfg, num_envs=b, seed=5)
    diff = PursuitEvasionTorchRLEnv(cfg, num_envs=b, seed=5, reward="difference")
    check_env_specs(diff, seed=5)
    diff.set_seed(5)

    def policy(td):  # a deterministic function of the observation: both envs get the same actions
        return td.set(("agents", "action"), torch.tanh(td["agents", "observation"][..., :2]))

    steps = 20
    rt, rd = team.rollout(steps, policy=policy), diff.rollout(steps, policy=policy)
    torch.testing.assert_close(rd["next", "info", "cost_hard"], rt["next", "info", "cost_hard"], rtol=0, atol=0)
    ref = BatchedPursuitEvasion(cfg, b, smooth_infos=True, agent_parts=True)
    ref.seed(5)
    ref.reset()
    for t in range(steps):
        _, _, _, info = ref.step(rt["agents", "action"][:, t].numpy())
        expected = -difference_costs(cfg, info)  # (B, N)
        np.testing.assert_allclose(rd["next", "agents", "reward"][:, t, :, 0].numpy(), expected, rtol=1e-6, atol=1e-6)
    # Agents are paid differently (their own shares), where the team reward pays all the same.
    assert float(rd["next", "agents", "reward"].std(dim=2).max()) > 0
    assert float(rt["next", "agents", "reward"].std(dim=2).max()) == 0
    with pytest.raises(ValueError, match="reward='bogus' is invalid"):
        PursuitEvasionTorchRLEnv(cfg, num_envs=1, reward="bogus")
    with pytest.raises(ValueError, match="needs indicator='hard'"):
        PursuitEvasionTorchRLEnv(pe_env.make_config("random", indicator="smooth"), num_envs=1, reward="difference")


def test_without_infos_the_rollout_is_the_same_less_the_infos():
    """infos=False (the BenchMARL task's env) plays the same episodes and leaves out only the "info" entries."""
    full = PursuitEvasionTorchRLEnv(SMALL, num_envs=3, seed=4)
    lean = PursuitEvasionTorchRLEnv(SMALL, num_envs=3, seed=4, infos=False)
    check_env_specs(lean, seed=4)
    lean.set_seed(4)
    assert "info" not in lean.full_observation_spec.keys()

    def rollout(env):  # the same random actions for both, over an episode's end and a reset
        gen = torch.Generator().manual_seed(0)
        policy = lambda td: td.set(("agents", "action"), torch.rand(3, SMALL.n_agents, 2, generator=gen) * 2 - 1)
        return env.rollout(SMALL.n_steps + 5, policy=policy, break_when_any_done=False)

    with_infos, without = rollout(full), rollout(lean)
    assert set(with_infos.keys(True, True)) - set(without.keys(True, True)) == {
        k for k in with_infos.keys(True, True) if "info" in k}
    for k in without.keys(True, True):
        assert torch.equal(without[k], with_infos[k]), k


@pytest.mark.parametrize("backend", BACKENDS)
def test_same_seeds_play_the_parallel_envs_episodes_and_infos(backend):
    """Copy i of seed s is ParallelEnv.reset(seed=s + i), step for step, over a whole episode and into the next."""
    b, seed = 3, 21
    env = pe_env.torchrl_env("small", num_envs=b, seed=seed, backend=backend)
    singles = [pe_env.parallel_env("small") for _ in range(b)]
    refs = [s.reset(seed=seed + i)[0] for i, s in enumerate(singles)]
    td = env.reset()
    rng = np.random.default_rng(5)
    j, j_ref = np.zeros(b), np.zeros(b)
    for k in range(SMALL.n_steps + 3):  # the episode, then the first steps of each copy's next one
        obs = td["agents", "observation"].numpy()
        for i, s in enumerate(singles):
            np.testing.assert_allclose(obs[i], np.stack([refs[i][a] for a in s.possible_agents]), rtol=0, atol=1e-5)
            np.testing.assert_allclose(td["state"][i].numpy(), s.state(), rtol=0, atol=1e-5)
        act = rng.uniform(-1, 1, size=(b, SMALL.n_agents, 2)).astype(np.float32)
        td["agents", "action"] = torch.from_numpy(act)
        td = env.step(td)
        nxt = td["next"]
        for i, s in enumerate(singles):
            refs[i], rew, term, trunc, info = s.step(dict(zip(s.possible_agents, act[i])))
            for key, value in info["agent_0"].items():
                assert abs(float(nxt["info", key][i]) - value) <= 1e-9, (k, i, key)
            np.testing.assert_allclose(nxt["agents", "reward"][i].numpy(),
                                       np.full((SMALL.n_agents, 1), rew["agent_0"]), rtol=1e-6)
            j_ref[i] += info["agent_0"]["cost_hard"]
            assert bool(nxt["truncated"][i]) == trunc["agent_0"] and not bool(nxt["terminated"][i])
            assert nxt["agents", "done"][i].squeeze(-1).tolist() == [trunc["agent_0"]] * SMALL.n_agents
        j += nxt["info", "cost_hard"].numpy()
        if k == SMALL.n_steps - 1:
            assert nxt["done"].all()
            np.testing.assert_allclose(j, j_ref, rtol=0, atol=1e-9)
            td = env.reset()
            refs = [s.reset()[0] for s in singles]
        else:
            td = nxt
    assert np.all(np.isfinite(j)) and np.all(j > 0)


def test_episode_J_matches_the_rollout_module():
    """J summed from the float64 infos of a TorchRL rollout equals the ParallelEnv's, to 1e-9 (zero actions)."""
    from baselines.evaluation.rollout import run_episode
    from baselines.policies.simple import StationaryPolicy

    env = pe_env.torchrl_env("small", num_envs=2, seed=40)
    td = env.rollout(SMALL.n_steps, policy=lambda td: td.set(("agents", "action"),
                                                               torch.zeros(2, SMALL.n_agents, 2)))
    j = td["next", "info", "cost_hard"].sum(-1).numpy()
    for i in range(2):
        ref = run_episode(SMALL, StationaryPolicy(), 40 + i)[0].metrics()["J_hard"]
        assert abs(j[i] - ref) <= 1e-9


@pytest.mark.parametrize("backend", BACKENDS)
def test_partial_reset_restarts_only_the_masked_copies(backend):
    env = pe_env.torchrl_env("small", num_envs=3, seed=0, backend=backend)
    td = env.reset()
    for _ in range(4):
        td = env.step(env.rand_action(td))["next"]
    before = td["agents", "observation"].clone()
    reset = torch.tensor([[False], [True], [False]])
    out = env.reset(td.set("_reset", reset))
    single = pe_env.parallel_env("small")
    single.reset(seed=1)  # copy 1's generator: its second episode follows
    expected, _ = single.reset()
    np.testing.assert_allclose(out["agents", "observation"][1].numpy(), np.stack(list(expected.values())), atol=1e-5)
    torch.testing.assert_close(out["agents", "observation"][[0, 2]], before[[0, 2]])
    assert out["info", "t"].tolist() == [SMALL.t0 + 4 * SMALL.dt, SMALL.t0, SMALL.t0 + 4 * SMALL.dt]
    # A group-level mask restarts the whole copy (its agents restart together).
    group_reset = torch.zeros(3, SMALL.n_agents, 1, dtype=torch.bool)
    group_reset[2, 0] = True
    out = env.reset(out.exclude("_reset").set(("agents", "_reset"), group_reset))
    assert out["info", "t"].tolist() == [SMALL.t0 + 4 * SMALL.dt, SMALL.t0, SMALL.t0]


@pytest.mark.parametrize("backend", BACKENDS)
def test_seeding_is_deterministic_and_refuses_bad_actions(backend):
    a = PursuitEvasionTorchRLEnv(SMALL, num_envs=2, backend=backend)
    b = PursuitEvasionTorchRLEnv(SMALL, num_envs=2, backend=backend)
    a.set_seed(9)
    b.set_seed(9)
    zero = lambda td: td.set(("agents", "action"), torch.zeros(2, SMALL.n_agents, 2))  # noqa: E731
    ra, rb = a.rollout(5, policy=zero), b.rollout(5, policy=zero)
    torch.testing.assert_close(ra["next", "state"], rb["next", "state"])
    b.set_seed(10)
    assert not torch.equal(b.reset()["state"], ra[:, 0]["state"])
    td = a.reset()
    for bad, match in ((float("nan"), "finite"), (1.5, r"\[-1, 1\]")):
        act = torch.zeros(2, SMALL.n_agents, 2)
        act[1, 0, 0] = bad
        with pytest.raises(ValueError, match=match):
            a.step(td.set(("agents", "action"), act))
    with pytest.raises(ValueError, match="num_envs=0 is invalid"):
        PursuitEvasionTorchRLEnv(SMALL, num_envs=0)
    with pytest.raises(ValueError, match="group='done' is invalid"):
        PursuitEvasionTorchRLEnv(SMALL, num_envs=1, group="done")
    with pytest.raises(ValueError, match=r"backend='jax' is invalid; accepted: \['numpy', 'torch'\]"):
        PursuitEvasionTorchRLEnv(SMALL, num_envs=1, backend="jax")


@pytest.mark.parametrize("kwargs", [{}, {"unit_box": True, "reward": "difference"}, {"smooth_infos": False},
                                    {"features": "first three"}], ids=["plain", "unit-difference", "hard", "features"])
def test_torch_backend_rolls_out_the_numpy_backends_episodes(kwargs):
    """backend="torch" (the game as tensors, no numpy round trip) gives the numpy backend's rollout, resets at the
    episode's end included: every key to float32 rounding, the float64 infos to 1e-9."""
    if kwargs.get("features"):  # indexing: a map of numpy arrays and of tensors alike
        low, high = slot_bounds(observation_slots(SMALL))
        kwargs = {"features": lambda obs: obs[..., :3], "features_bounds": (low[:3], high[:3])}
    b = 3
    envs = [PursuitEvasionTorchRLEnv(SMALL, num_envs=b, seed=8, backend=be, **kwargs) for be in BACKENDS]

    def rollout(env):  # the same random actions for both, over an episode's end and the next episode's start
        gen = torch.Generator().manual_seed(2)
        policy = lambda td: td.set(("agents", "action"), torch.rand(b, SMALL.n_agents, 2, generator=gen) * 2 - 1)
        return env.rollout(SMALL.n_steps + 4, policy=policy, break_when_any_done=False)

    want, got = (rollout(env) for env in envs)
    assert set(got.keys(True, True)) == set(want.keys(True, True))
    for key in want.keys(True, True):
        w, g = want[key], got[key]
        assert g.dtype == w.dtype and g.shape == w.shape and g.device == w.device, key
        if w.dtype == torch.float64:
            torch.testing.assert_close(g, w, rtol=0, atol=1e-9, msg=str(key))
        else:
            torch.testing.assert_close(g, w, rtol=1e-6, atol=1e-6, msg=str(key))


def test_importing_pe_env_does_not_load_torch():
    code = "import sys, pe_env; assert 'torch' not in sys.modules, 'torch loaded'; print('ok')"
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=False)
    assert proc.returncode == 0 and proc.stdout.strip() == "ok", proc.stderr[-2000:]


def test_the_documented_collector_example_runs_verbatim():
    """docs/clients.md's TorchRL block, as written: a SyncDataCollector stepping every copy at once."""
    text = (ROOT / "docs" / "clients.md").read_text().split("## TorchRL", 1)[1].split("\n## ", 1)[0]
    (code,) = re.findall(r"```python\n(.*?)```", text, re.S)
    proc = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=300,
                          check=False)
    assert proc.returncode == 0, proc.stderr[-3000:]
    lines = proc.stdout.strip().splitlines()
    assert len(lines) == 2 and all(line.startswith("batch (8, 30)") for line in lines), lines


def _twice_a(env: PursuitEvasionTorchRLEnv) -> np.ndarray:
    """(B, M, 2) every copy's privileged 2a, its targets' accelerations in its current episode (eq. 33)."""
    return np.stack([2.0 * env.batched.privileged(i).target_a for i in range(env.batched.num_envs)])


@pytest.mark.parametrize("order", ["index", "assigned"])
def test_a_reader_gives_each_copy_its_previous_observation_through_resets(order):
    """With a reader (``ObservationReader``), ``SlotFeatures(target_acc=True)`` gets each copy's previous frame: the
    input's accelerations are the privileged 2a (to 1e-4 of |2a|) in the slot order of the target blocks from the
    copy's second step on, and 0 at its first step, after the env's reset and after its own (partial) resets at an
    episode's end or mid-episode; a copy a partial reset leaves keeps its input, and the observation part is the
    history-free input's bit for bit."""
    from baselines.policies.features import ObservationReader, SlotFeatures, target_order

    b, n, m = 3, SMALL.n_agents, SMALL.n_targets
    feats = SlotFeatures(SMALL, agent_ids=False, sort_targets=order, target_acc=True)
    plain_feats = SlotFeatures(SMALL, agent_ids=False, sort_targets=order)
    box = feats.bounds(*slot_bounds(observation_slots(SMALL)))
    make = lambda: PursuitEvasionTorchRLEnv(SMALL, num_envs=b, seed=5, features=feats, features_bounds=box,  # noqa: E731
                                            reader=ObservationReader(SMALL))
    check_env_specs(make(), seed=5)
    env, raw_env = make(), PursuitEvasionTorchRLEnv(SMALL, num_envs=b, seed=5)
    d = raw_env.obs_box[0].size
    gen = torch.Generator().manual_seed(1)

    def check(x, raw, first):
        x, raw = x["agents", "observation"].numpy(), raw["agents", "observation"].numpy()
        np.testing.assert_array_equal(x[..., :d], plain_feats(raw))
        acc = x[..., d:].reshape(b, n, m, 2)
        want = np.broadcast_to(_twice_a(env)[:, None], acc.shape)
        if order != "index":
            want = np.take_along_axis(want, target_order(SMALL, raw, order)[..., None], axis=-2)
        assert np.array_equal(acc[first], np.zeros_like(acc[first]))
        assert np.abs(acc[~first] - want[~first]).max(initial=0.0) <= 1e-4 * np.abs(want).max()

    td, raw = env.reset(), raw_env.reset()
    first = np.ones(b, bool)
    check(td, raw, first)
    restarts = 0
    for step in range(SMALL.n_steps + 8):  # copy 1 restarts mid-episode; every copy at its episode's end
        act = torch.rand(b, n, 2, generator=gen) * 2 - 1
        td = env.step(td.set(("agents", "action"), act))["next"]
        raw = raw_env.step(raw.set(("agents", "action"), act))["next"]
        first[:] = False
        check(td, raw, first)
        mask = td["done"].reshape(b).numpy().copy()
        mask[1] |= step == 5
        if mask.any():
            before = td["agents", "observation"].clone()
            reset = torch.as_tensor(mask)[:, None]
            td, raw = env.reset(td.set("_reset", reset)), raw_env.reset(raw.set("_reset", reset))
            first, restarts = mask.copy(), restarts + 1
            check(td, raw, first)
            torch.testing.assert_close(td["agents", "observation"][~reset[:, 0]], before[~reset[:, 0]], rtol=0, atol=0)
    assert restarts == 3  # copy 1 at step 5, copies 0 and 2 at their episode's end, copy 1 at its own


def test_a_reader_needs_features_on_the_numpy_backend():
    from baselines.policies.features import ObservationReader

    for kwargs in ({}, {"backend": "torch", "features": lambda obs: obs,
                        "features_bounds": slot_bounds(observation_slots(SMALL))}):
        with pytest.raises(ValueError, match="reader needs features and backend='numpy'"):
            PursuitEvasionTorchRLEnv(SMALL, num_envs=2, reader=ObservationReader(SMALL), **kwargs)
    assert PursuitEvasionTorchRLEnv(SMALL, num_envs=2).reader is None  # the default: no history, as before
