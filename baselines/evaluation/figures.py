"""Figures of one episode: the paper's Figs. 3–5 (trajectories, hard counts, cumulative energy) and a GIF.

matplotlib is imported lazily and used through its object API (Figure + Agg canvas), never pyplot's
global state, so writing figures is safe in any process.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from baselines.evaluation.rollout import EpisodeRecord
from baselines.files import atomic_path
from pe_env.config import PEConfig
from pe_env.core import counts, target_positions
from pe_env.render import sector_polygons

__all__ = ["assigned_targets", "fine_counts", "write_episode_figures"]

AGENT_COLOR, TARGET_COLOR, OBSERVER_COLOR = "tab:blue", "tab:red", "black"
BEAM_COLOR = (0.2, 0.2, 0.2, 0.08)
BEAM_INSTANTS = 4
_DPI = 150


def fine_counts(record: EpisodeRecord, per_step: int = 10) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Hard counts m(t), n(t) (eqs. 2, 4) of the executed trajectory on a grid ``per_step`` times finer.

    Agents move in straight lines within a step (the env holds each velocity), so positions are
    interpolated linearly between the recorded step boundaries; targets and observers follow their laws.

    Args:
        record: the episode.
        per_step: grid points per control step, >= 1.

    Returns:
        (t (T·per_step + 1,) h, m (same) missed targets, n (same) detections).
    """
    if isinstance(per_step, bool) or not isinstance(per_step, int) or per_step < 1:
        raise ValueError(f"per_step={per_step!r} is invalid; accepted: an integer >= 1")
    cfg = record.config
    steps = record.agent_pos.shape[0] - 1
    frac = np.arange(steps * per_step + 1) / per_step
    k = np.minimum(frac.astype(int), steps - 1)
    w = (frac - k)[:, None, None]
    x = (1 - w) * record.agent_pos[k] + w * record.agent_pos[k + 1]
    t = record.t[0] + cfg.dt * frac
    m, n = counts(cfg, x, t, record.target_a, record.target_b, record.target_c, smooth=False)
    return t, m, n


def _new_figure(width: float, height: float):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width, height), dpi=_DPI, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def _title(record: EpisodeRecord, what: str) -> str:
    met = record.metrics()
    return (f"{what} ({record.config.name}, seed {record.seed}): "
            f"$J_\\mathrm{{hard}}$ = {met['J_hard']:.1f}, E = {met['energy']:.1f}")


def assigned_targets(agent_pos: np.ndarray, target_pos: np.ndarray) -> np.ndarray:
    """Each agent's target: the Hungarian assignment on the mean agent–target distance over the episode.

    With N > M the targets are repeated, so every agent gets one and a target may have several agents.

    Args:
        agent_pos: (T+1, N, 2) agents in km.
        target_pos: (T+1, M, 2) targets in km.

    Returns:
        (N,) target index of each agent.
    """
    from scipy.optimize import linear_sum_assignment

    n, m = agent_pos.shape[1], target_pos.shape[1]
    dist = np.linalg.norm(agent_pos[:, :, None, :] - target_pos[:, None, :, :], axis=-1).mean(axis=0)
    rows, cols = linear_sum_assignment(np.tile(dist, (1, -(-n // m))))
    out = np.empty(n, dtype=int)
    out[rows] = cols % m
    return out


def _target_colors(m: int) -> list:
    from matplotlib import colormaps

    if m <= 10:
        return [colormaps["tab10"](j) for j in range(m)]
    if m <= 20:
        return [colormaps["tab20"](j) for j in range(m)]
    return list(colormaps["turbo"](np.linspace(0.05, 0.95, m)))


def _beam_instants(cfg: PEConfig, count: int = BEAM_INSTANTS) -> np.ndarray:
    """Step indices at which the trajectory figure draws the beams, ``count`` of them spread over the episode.

    Observers and boresights are periodic, and evenly spaced instants often catch them in the same
    places (the paper's beams turn 12 times and the observers once in the hour), so instant i, in the
    i-th of ``count`` equal parts, is also moved on by (i + 1/2) / count of a boresight turn (of the
    part, if a turn is longer), which keeps it inside its part.
    """
    part = cfg.n_steps / count
    turn = 2 * math.pi / abs(cfg.boresight_rate) / cfg.dt if cfg.boresight_rate else 0.0
    i = np.arange(count)
    return np.unique(np.round(i * part + (i + 0.5) / count * min(turn, part)).astype(int))


def _trajectories(record: EpisodeRecord, path: Path) -> None:
    """Fig. 3: agents, targets and observers in the plane, start squares, end stars, beams at a few instants.

    Each target has its own colour and every agent takes its assigned target's colour, so a shared
    colour reads as "this agent covers that target". The observers' paths lie on their circle (34)
    and would hide it, so the circle alone stands for them, with the observers marked where beams are drawn.
    """
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch, Polygon

    cfg = record.config
    xi = target_positions(record.target_a, record.target_b, record.target_c, record.t)  # (T+1, M, 2)
    colors = _target_colors(cfg.n_targets)
    agent_colors = [colors[j] for j in assigned_targets(record.agent_pos, xi)]
    fig = _new_figure(6.0, 6.9)
    ax = fig.add_subplot()
    half = cfg.workspace_size / 2
    ax.add_patch(_rectangle(half))
    ring = np.linspace(0, 2 * math.pi, 361)
    ax.plot(cfg.observer_path_radius * np.cos(ring), cfg.observer_path_radius * np.sin(ring), ls=":",
            color="0.35", lw=1.0)

    instants = _beam_instants(cfg)
    for num, k in enumerate(instants, start=1):
        s, b = record.observer_pos[k], record.boresight[k]
        for poly in sector_polygons(s, b, cfg.observer_range, cfg.observer_aperture):
            ax.add_patch(Polygon(poly, closed=True, fc=BEAM_COLOR, ec="0.55", lw=0.4, zorder=1))
        ax.plot(s[:, 0], s[:, 1], "o", color=OBSERVER_COLOR, ms=4, zorder=7)
        for x, y in s:
            ax.annotate(str(num), (x, y), xytext=(0, 5), textcoords="offset points", fontsize=7,
                        ha="center", va="bottom", zorder=7)

    # Targets go over the agents, thinner and dashed, so a target ridden by its agent stays visible.
    series = ((record.agent_pos, agent_colors, "-", 1.7, 3), (xi, colors, "--", 1.1, 4))
    for pos, cols, style, lw, z in series:
        for i, color in enumerate(cols):
            ax.plot(pos[:, i, 0], pos[:, i, 1], style, color=color, lw=lw, zorder=z)
            ax.plot(pos[0, i, 0], pos[0, i, 1], "s", color=color, ms=6, mfc="white", mew=1.5, zorder=5)
            ax.plot(pos[-1, i, 0], pos[-1, i, 1], "*", color=color, ms=11, zorder=6)
    ax.plot(record.observer_pos[0, :, 0], record.observer_pos[0, :, 1], "s", color=OBSERVER_COLOR, ms=6,
            mfc="white", mew=1.5, zorder=5)
    ax.plot(record.observer_pos[-1, :, 0], record.observer_pos[-1, :, 1], "*", color=OBSERVER_COLOR,
            ms=11, zorder=6)

    times = ", ".join(f"{record.t[k]:.2f}" for k in instants)
    handles = [
        Line2D([], [], color="0.3", lw=1.7, label="agents (colour of their assigned target)"),
        Line2D([], [], color="0.3", lw=1.1, ls="--", label="targets (dashed)"),
        Line2D([], [], color="0.35", lw=1.0, ls=":", label="observers' circle (34)"),
        Line2D([], [], ls="none", marker="s", color="0.3", mfc="white", mew=1.5, label="start (t0)"),
        Line2D([], [], ls="none", marker="*", color="0.3", ms=11, label="end (tf)"),
        Line2D([], [], color="0.4", lw=1.2, label="region W"),
        Patch(fc=BEAM_COLOR, ec="0.55", lw=0.4, label=f"beams 1–{len(instants)} at t = {times} h"),
        Line2D([], [], ls="none", marker="o", color=OBSERVER_COLOR, ms=4, label="observers at those instants"),
    ]
    lim = max(cfg.observer_path_radius, half, float(np.abs(xi).max())) * 1.08
    ax.set_xlim(-lim, lim)
    ax.set_ylim(-lim, lim)
    ax.set_aspect("equal")
    ax.set_xlabel("x (km)")
    ax.set_ylabel("y (km)")
    ax.grid(True, lw=0.4, alpha=0.4)
    fig.legend(handles=handles, loc="outside lower center", fontsize=7, ncols=2, frameon=False)
    ax.set_title(_title(record, "Trajectories"), fontsize=9)
    _save(fig, path)


def _rectangle(half: float):
    from matplotlib.patches import Rectangle

    return Rectangle((-half, -half), 2 * half, 2 * half, fill=False, lw=1.2, ec="0.4")


def _counts(record: EpisodeRecord, path: Path) -> None:
    """Fig. 4: hard missed targets m(t) and detections n(t) on a fine grid."""
    cfg = record.config
    t, m, n = fine_counts(record)
    met = record.metrics()
    fig = _new_figure(6.4, 4.2)
    ax_m, ax_n = fig.subplots(2, 1, sharex=True)
    for ax, y, color, label, mean in ((ax_m, m, TARGET_COLOR, "missed targets m(t)", met["m_bar"]),
                                      (ax_n, n, OBSERVER_COLOR, "detections n(t)", met["n_bar"])):
        ax.step(t, y, where="post", color=color, lw=1.0, label=label)
        ax.axhline(mean, color=color, ls="--", lw=0.8, alpha=0.7, label=f"time average {mean:.3f}")
        ax.set_ylabel(label.split(" ")[0] + " (count)")
        top = cfg.n_targets if ax is ax_m else max(1, int(y.max()))
        ax.set_ylim(-0.1, top + 0.3)
        ax.yaxis.get_major_locator().set_params(integer=True)
        ax.grid(True, lw=0.4, alpha=0.4)
        ax.legend(loc="upper right", fontsize=7, framealpha=0.85)
    ax_n.set_xlabel("time t (h)")
    ax_n.set_xlim(t[0], t[-1])
    ax_m.set_title(_title(record, "Hard counts"), fontsize=9)
    _save(fig, path)


def _energy(record: EpisodeRecord, path: Path) -> None:
    """Fig. 5: cumulative energy E(t) = κ Σ_i ∫_{t0}^{t} ||ẋ_i||² dt (eqs. 7–9), exact per step."""
    energy = np.concatenate([[0.0], np.cumsum(record.parts["energy"])])
    fig = _new_figure(6.4, 3.6)
    ax = fig.add_subplot()
    ax.plot(record.t, energy, color=AGENT_COLOR, lw=1.4, label="all agents")
    ax.set_xlabel("time t (h)")
    ax.set_ylabel("cumulative energy E(t) (W·h)")
    ax.set_xlim(record.t[0], record.t[-1])
    ax.set_ylim(bottom=0)
    ax.grid(True, lw=0.4, alpha=0.4)
    ax.legend(loc="upper left", fontsize=7)
    ax.set_title(_title(record, "Energy"), fontsize=9)
    _save(fig, path)


def _save(fig, path: Path) -> None:
    with atomic_path(path) as tmp:
        fig.savefig(tmp)


def _gif(frames: list[np.ndarray], path: Path, every: int, fps: float) -> None:
    from PIL import Image

    shots = frames[::every]
    if frames and (len(frames) - 1) % every:
        shots.append(frames[-1])
    images = [Image.fromarray(np.asarray(f, dtype=np.uint8)).quantize(colors=64, method=Image.Quantize.MEDIANCUT)
              for f in shots]
    with atomic_path(path) as tmp:
        images[0].save(tmp, save_all=True, append_images=images[1:], duration=int(1000 / fps), loop=0,
                       optimize=True)


def write_episode_figures(
    record: EpisodeRecord, frames: list[np.ndarray], out: Path, every: int = 3, fps: float = 15.0
) -> None:
    """Write one episode's figures under ``out``.

    Files: ``fig3_trajectories_<seed>.png`` (paper's Fig. 3; each agent in its assigned target's colour,
    the observers' beams at four instants), ``fig4_counts_<seed>.png`` (Fig. 4, hard
    counts at 10 points per step), ``fig5_energy_<seed>.png`` (Fig. 5) and, when ``frames`` is not
    empty, ``episode_<seed>.gif`` built from every ``every``-th env frame (and the last one).

    Args:
        record: the executed episode.
        frames: the env's rgb_array frames, uint8 (H, W, 3), one per state; may be empty.
        out: existing or new directory.
        every: keep one frame in ``every``, >= 1.
        fps: GIF frame rate, > 0.
    """
    if isinstance(every, bool) or not isinstance(every, int) or every < 1:
        raise ValueError(f"every={every!r} is invalid; accepted: an integer >= 1")
    if not fps > 0:
        raise ValueError(f"fps={fps!r} is invalid; accepted: a number > 0")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    seed = record.seed
    _trajectories(record, out / f"fig3_trajectories_{seed}.png")
    _counts(record, out / f"fig4_counts_{seed}.png")
    _energy(record, out / f"fig5_energy_{seed}.png")
    if frames:
        _gif(frames, out / f"episode_{seed}.gif", every, fps)
