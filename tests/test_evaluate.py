"""``evaluate.py --out DIR`` writes the documented metrics, trajectory and figure files."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from baselines.evaluation.figures import fine_counts
from baselines.evaluation.registry import make_policy
from baselines.evaluation.rollout import run_episode
from pe_env import PEConfig, make_config

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def out_dir(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("eval")
    proc = subprocess.run(
        [sys.executable, str(ROOT / "evaluate.py"), "--policy", "greedy", "--scenario", "small", "--episodes", "2",
         "--seed", "3", "--out", str(out)],
        capture_output=True, text=True, timeout=300, cwd=ROOT,
    )
    assert proc.returncode == 0, proc.stderr
    assert "J_hard" in proc.stdout and "mean" in proc.stdout
    return out


def test_metrics_json(out_dir):
    payload = json.loads((out_dir / "metrics.json").read_text())
    assert payload["policy"] == "greedy" and payload["scenario"] == "small"
    episodes = payload["episodes"]
    assert [e["seed"] for e in episodes] == [3, 4]
    for e in episodes:
        assert {"seed", "J_hard", "J_smooth", "energy", "m_bar", "n_bar"} <= set(e)
        assert np.isfinite([e["J_hard"], e["J_smooth"], e["energy"], e["m_bar"], e["n_bar"]]).all()
        assert e["J_hard"] == pytest.approx(-e["return"])


@pytest.mark.parametrize("seed", [3, 4])
def test_episode_npz(out_dir, seed):
    cfg = make_config("small")
    T, N, M, P = cfg.n_steps, cfg.n_agents, cfg.n_targets, cfg.n_observers
    with np.load(out_dir / f"episode_{seed}.npz") as z:
        shapes = {k: z[k].shape for k in z.files}
        assert shapes["t"] == (T + 1,)
        assert shapes["agent_pos"] == (T + 1, N, 2)
        assert shapes["actions"] == (T, N, 2)
        assert shapes["rewards"] == (T,)
        for k in ("target_a", "target_b", "target_c"):
            assert shapes[k] == (M, 2)
        assert shapes["observer_pos"] == shapes["boresight"] == (T + 1, P, 2)
        rebuilt = PEConfig(**json.loads(str(z["config"])))
        assert rebuilt == cfg
        np.testing.assert_allclose(z["t"], cfg.t0 + cfg.dt * np.arange(T + 1))
        assert np.all(np.linalg.norm(z["actions"], axis=-1) <= cfg.max_speed * (1 + 1e-9))
        metrics = json.loads((out_dir / "metrics.json").read_text())["episodes"]
        j = next(e["J_hard"] for e in metrics if e["seed"] == seed)
        assert -z["rewards"].sum() == pytest.approx(j)


@pytest.mark.parametrize("seed", [3, 4])
def test_figures_and_gif(out_dir, seed):
    for name in (f"fig3_trajectories_{seed}.png", f"fig4_counts_{seed}.png", f"fig5_energy_{seed}.png"):
        path = out_dir / name
        assert path.stat().st_size > 10_000
        with Image.open(path) as im:
            assert im.format == "PNG" and min(im.size) > 300
            assert np.asarray(im.convert("L")).std() > 5  # not a blank canvas
    with Image.open(out_dir / f"episode_{seed}.gif") as gif:
        assert gif.format == "GIF"
        n_frames = gif.n_frames
        cfg = make_config("small")
        assert n_frames == len(range(0, cfg.n_steps + 1, 3)) + (cfg.n_steps % 3 != 0)
        first = np.asarray(gif.convert("RGB"))
        gif.seek(n_frames - 1)
        last = np.asarray(gif.convert("RGB"))
        assert first.shape == last.shape and not np.array_equal(first, last)


def test_fine_counts_agree_with_env_integrals():
    cfg = make_config("small")
    record, _ = run_episode(cfg, make_policy("greedy"), 3)
    t, m, n = fine_counts(record, per_step=cfg.quadrature_points * 2)
    assert t.shape == m.shape == n.shape == (cfg.n_steps * cfg.quadrature_points * 2 + 1,)
    # The fine grid's time averages and the env's quadrature see the same motion: close, not identical.
    assert np.mean(m[:-1]) == pytest.approx(record.metrics()["m_bar"], abs=0.05)
    assert np.mean(n[:-1]) == pytest.approx(record.metrics()["n_bar"], abs=0.05)
    with pytest.raises(ValueError, match="per_step"):
        fine_counts(record, per_step=0)
