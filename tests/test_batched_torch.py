"""The torch batched env (``pe_env.batched_torch``): in float64 on the CPU it plays the numpy batched env's episodes to
1e-9, with the documented dtypes, shapes and devices; float32, autograd through a step and its errors."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import pe_env
from pe_env.batched import BatchedPursuitEvasion

torch = pytest.importorskip("torch")

from pe_env.batched_torch import TorchBatchedPursuitEvasion  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
COPIES, STEPS, EPISODES = 4, 45, 3  # copies, steps per episode (capped by the game's), episodes per test
DEVICES = ["cpu"] + (["cuda"] if torch.cuda.is_available() else [])


def _close(got: torch.Tensor, want: np.ndarray, what: str, atol: float = 1e-9) -> None:
    assert got.shape == want.shape, (what, got.shape, want.shape)
    np.testing.assert_allclose(got.detach().cpu().double().numpy(), want, rtol=0, atol=atol, err_msg=what)


@pytest.mark.parametrize("scenario", ["small", "random"])
def test_float64_plays_the_numpy_batched_envs_episodes(scenario):
    """Same seed, same episodes: observations, states, rewards, flags and every info (per-agent parts included) to
    1e-9, over whole or capped episodes, a masked reset (the copies' clocks apart) and a re-seeded reset."""
    cfg = pe_env.make_config(scenario)
    want_env = BatchedPursuitEvasion(cfg, COPIES, agent_parts=True)
    got_env = TorchBatchedPursuitEvasion(cfg, COPIES, agent_parts=True)
    rng = np.random.default_rng(7)
    want, got = want_env.reset(seed=31), got_env.reset(seed=31)
    steps = min(STEPS, cfg.n_steps)
    for k in range(EPISODES * steps):
        _close(got, want, f"obs {k}", atol=0)  # float32 of the same float64 numbers
        _close(got_env.state(), want_env.state(), f"state {k}", atol=0)
        act = rng.uniform(-1.0, 1.0, (COPIES, cfg.n_agents, 2))
        act[0, 0] = 0.0  # a still agent
        want, w_rew, w_trunc, w_info = want_env.step(act)
        got, g_rew, g_trunc, g_info = got_env.step(torch.from_numpy(act))
        _close(g_rew, w_rew, f"reward {k}")
        assert g_trunc.tolist() == w_trunc.tolist()
        assert g_info.keys() == w_info.keys()
        for key, value in w_info.items():
            _close(g_info[key], value, f"{key} {k}")
        _close(got_env.positions, want_env.positions, f"positions {k}")
        _close(got_env.t, want_env.t, f"t {k}", atol=0)
        if k == steps // 2:  # restart two copies: the others play on, on their own clocks
            mask = np.arange(COPIES) % 2 == 0
            want, got = want_env.reset(mask=mask), got_env.reset(mask=torch.from_numpy(mask))
        elif k == 2 * steps:  # re-seed every copy
            want, got = want_env.reset(seed=100), got_env.reset(seed=100)
        elif w_trunc.any() or (k + 1) % steps == 0:  # end the (capped) episodes
            mask = w_trunc | ((k + 1) % steps == 0)
            want, got = want_env.reset(mask=mask), got_env.reset(mask=g_trunc | ((k + 1) % steps == 0))
    for i in range(COPIES):
        w, g = want_env.privileged(i), got_env.privileged(i)
        for name in ("target_a", "target_b", "target_c", "initial_positions"):
            np.testing.assert_array_equal(getattr(g, name), getattr(w, name), err_msg=name)


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_outputs_have_the_documented_dtypes_shapes_and_device(device, dtype):
    cfg = pe_env.make_config("small")
    env = TorchBatchedPursuitEvasion(cfg, 3, device=device, dtype=dtype, agent_parts=True)
    b, n, d = 3, cfg.n_agents, env.obs_low.shape[0]
    obs = env.reset(seed=0)
    assert obs.shape == (b, n, d) and obs.dtype == torch.float32 and obs.device.type == device
    gen = torch.Generator().manual_seed(0)
    for _ in range(cfg.n_steps):
        act = (torch.rand(b, n, 2, generator=gen) * 2 - 1).to(device)
        obs, reward, truncated, info = env.step(act)
        assert obs.shape == (b, n, d) and obs.dtype == torch.float32
        assert reward.shape == (b,) and reward.dtype == dtype
        assert truncated.shape == (b,) and truncated.dtype == torch.bool
        for key, value in info.items():
            assert value.shape == ((b, n) if key.startswith("agent_") else (b,)) and value.dtype == dtype, key
            assert torch.isfinite(value).all(), key
        assert all(u.device.type == device for u in (obs, reward, truncated, *info.values()))
        assert torch.isfinite(obs).all() and torch.isfinite(reward).all()
        low, high = (torch.as_tensor(v, device=device) for v in (env.obs_low, env.obs_high))
        assert ((obs >= low) & (obs <= high)).all()
    assert truncated.all() and env.state().shape == (b, env.state().shape[1]) and env.state().dtype == torch.float32


def test_float32_stays_near_float64():
    """float32 rounds margins near the sensors' edges: its episode J is within 1e-3 of float64's, not to 1e-9."""
    cfg = pe_env.make_config("small")
    envs = [TorchBatchedPursuitEvasion(cfg, 4, dtype=dt) for dt in (torch.float64, torch.float32)]
    for env in envs:
        env.reset(seed=3)
    j = [torch.zeros(4, dtype=torch.float64) for _ in envs]
    gen = np.random.default_rng(1)
    for _ in range(cfg.n_steps):
        act = torch.from_numpy(gen.uniform(-1.0, 1.0, (4, cfg.n_agents, 2)))
        for i, env in enumerate(envs):
            j[i] = j[i] + env.step(act)[3]["cost_hard"].double()
    torch.testing.assert_close(j[1], j[0], rtol=1e-3, atol=0)


def test_autograd_follows_a_step_into_the_smooth_cost():
    """Actions that require grad give a differentiable smooth step cost (the env does not detach)."""
    cfg = pe_env.make_config("small")
    env = TorchBatchedPursuitEvasion(cfg, 2)
    env.reset(seed=5)
    act = torch.full((2, cfg.n_agents, 2), 0.3, dtype=torch.float64, requires_grad=True)
    cost = 0.0
    for _ in range(3):
        cost = cost + env.step(act)[3]["cost_smooth"].sum()
    (grad,) = torch.autograd.grad(cost, act)
    assert grad.shape == act.shape and torch.isfinite(grad).all() and grad.abs().sum() > 0


def test_errors_name_the_parameter():
    cfg = pe_env.make_config("small")
    with pytest.raises(ValueError, match=r"dtype=torch.float16 is invalid; accepted: \[torch.float64, torch.float32\]"):
        TorchBatchedPursuitEvasion(cfg, 2, dtype=torch.float16)
    with pytest.raises(ValueError, match="num_envs=0 is invalid"):
        TorchBatchedPursuitEvasion(cfg, 0)
    env = TorchBatchedPursuitEvasion(cfg, 2)
    with pytest.raises(RuntimeError, match="call reset"):
        env.step(torch.zeros(2, cfg.n_agents, 2))
    with pytest.raises(RuntimeError, match="before the first reset"):
        env.reset(mask=np.array([True, False]))
    env.reset(seed=0)
    for bad, match in ((float("nan"), "finite"), (1.5, r"\[-1, 1\]")):
        act = torch.zeros(2, cfg.n_agents, 2)
        act[1, 0, 0] = bad
        with pytest.raises(ValueError, match=match):
            env.step(act)
    with pytest.raises(ValueError, match=r"actions must have shape \(2, 2, 2\)"):
        env.step(torch.zeros(3, cfg.n_agents, 2))


def test_the_factory_builds_the_scenario_on_the_device():
    env = pe_env.torch_batched_env("small", num_envs=2, device="cpu", dtype=torch.float32, tf=0.1)
    assert isinstance(env, TorchBatchedPursuitEvasion) and env.config.tf == 0.1 and env.dtype == torch.float32
    assert pe_env.torch_batched_env("small").dtype == torch.float64


def test_the_documented_example_runs_verbatim():
    """docs/environment.md's torch batched env block, as written."""
    text = (ROOT / "docs" / "environment.md").read_text().split("**The torch batched env.**", 1)[1]
    code = re.findall(r"```python\n(.*?)```", text, re.S)[0]
    proc = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=300,
                          check=False)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert proc.stdout.strip() == "torch.Size([64]) True", proc.stdout
