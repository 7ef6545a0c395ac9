"""Heuristic baselines: Hungarian pursuit (``greedy``), pursuit that steers out of the beams (``greedy-avoid``)
and both from the observations alone (``greedy-obs``, ``greedy-avoid-obs``).

The first two read the agents' own positions from the observation and the targets' laws from the env's
privileged information (eq. 33), the observers' (eqs. 34–35) from the public configuration; the ``-obs`` forms
rebuild the targets' laws from two consecutive observations (``pursuit.observed_laws``). Each commands a
velocity held over one control step.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from baselines.policies.base import Policy
from baselines.policies.pursuit import (
    HOLD,
    LEAD,
    AvoidGrids,
    assign_targets,
    avoid_actions,
    avoid_velocities,
    check_pursuit_settings,
    greedy_actions,
    greedy_velocities,
    pursuit_velocities,
)
from pe_env.observation import observation_slots, slot_slice
from pe_env.privileged import PrivilegedInfo, PublicInfo

__all__ = ["GreedyAvoidObsPolicy", "GreedyAvoidPolicy", "GreedyObsPolicy", "GreedyPolicy", "assign_targets",
           "pursuit_velocities"]


class GreedyPolicy(Policy):
    """Hungarian agent-to-target assignment, re-solved every step, and pursuit within the speed limit.

    Assignment cost: distance from each agent to each target's position ``lead`` h ahead. A new
    assignment replaces the current one only when it shortens the total distance by more than
    ``hysteresis`` km, so agents do not chatter between targets that cross.
    """

    name = "greedy"
    track = "heuristic"
    uses_privileged_info = True  # leads and intercepts each target from its law (33)

    def __init__(self, lead: float = LEAD, hysteresis: float = 0.2, hold: float = HOLD,
                 leash: bool = True) -> None:
        """Pursuit settings.

        Args:
            lead: look-ahead of the assignment's target positions in h, >= 0.
            hysteresis: total-distance gain (km, >= 0) a new assignment needs to replace the current one.
            hold: radius, as a fraction of r in (0, 1], inside which the agent stops closing in.
            leash: inside ``hold``, stand still rather than match the target's velocity (see
                ``pursuit_velocities``). Measured better on the random and paper scenarios: riding
                on a target costs κ||ξ̇||² all the time, the leash only when the target pulls.
        """
        check_pursuit_settings(lead, hold, hysteresis)
        self.lead, self.hysteresis, self.hold, self.leash = lead, hysteresis, hold, bool(leash)
        self._info: PrivilegedInfo | None = None
        self._assignment: np.ndarray | None = None
        self._switches = 0

    def reset(self, info: PrivilegedInfo, seed: int | None = None) -> None:
        self._info = info
        self._pos = slot_slice(observation_slots(info.config), "own_position")
        self._assignment = None
        self._switches = 0

    def _keep(self, assignment: np.ndarray) -> None:
        """Make ``assignment`` (N,) the current one, counting the agents that switched target."""
        if self._assignment is not None:
            self._switches += int(np.count_nonzero(assignment != self._assignment))
        self._assignment = assignment

    def _greedy(self, obs: np.ndarray, t: float) -> tuple[np.ndarray, np.ndarray, tuple[np.ndarray, ...]]:
        """(agents' positions (N, 2) km, greedy velocities (N, 2) km/h, each agent's target's law a, b, c (N, 2));
        updates the assignment."""
        if self._info is None:
            raise ValueError("reset(info) must be called before act()")
        info = self._info
        x = obs[:, self._pos].astype(float)
        v, new, laws = greedy_velocities(info.config, x, t, info.target_a, info.target_b, info.target_c, self.lead,
                                         self.hold, self.leash, self._assignment, self.hysteresis)
        self._keep(new)
        return x, v, laws

    def act(self, obs: np.ndarray, t: float) -> np.ndarray:
        _, v, _ = self._greedy(obs, t)
        return np.clip(v / self._info.config.max_speed, -1.0, 1.0).astype(np.float32)

    def solve_info(self) -> dict[str, float]:
        return {"reassignments": float(self._switches)}


class GreedyObsPolicy(Policy):
    """``greedy``'s rule on what the agents see: the targets' laws rebuilt from the last two observations.

    ``pursuit.greedy_actions``: the velocity change of each observed target over the last step gives its
    acceleration, so the quadratic law (33) is known from the second step on (the first step assumes none).
    By default the assignment keeps no hysteresis (the rule is then stateless beyond the previous observation;
    the shipped entry plays it so); ``hysteresis`` > 0 keeps the assignment as ``greedy`` does. It uses no
    privileged information; on the dev seeds it plays as ``greedy`` does (docs/history.md).
    """

    name = "greedy-obs"
    track = "heuristic"
    uses_privileged_info = False

    def __init__(self, lead: float = LEAD, hold: float = HOLD, leash: bool = True, hysteresis: float = 0.0) -> None:
        """Pursuit settings: as ``GreedyPolicy``'s (``lead`` in h, >= 0; ``hold`` a fraction of r in (0, 1];
        ``hysteresis`` in km, >= 0)."""
        check_pursuit_settings(lead, hold, hysteresis)
        self.lead, self.hold, self.leash, self.hysteresis = float(lead), float(hold), bool(leash), float(hysteresis)
        self._cfg = None
        self._prev: np.ndarray | None = None
        self._assignment: np.ndarray | None = None

    def reset(self, info: PublicInfo, seed: int | None = None) -> None:
        self._cfg = info.config
        self._prev = self._assignment = None

    def act(self, obs: np.ndarray, t: float) -> np.ndarray:
        if self._cfg is None:
            raise ValueError("reset(info) must be called before act()")
        obs = np.asarray(obs, dtype=np.float32)
        act, self._assignment = greedy_actions(self._cfg, obs, self._prev, self.lead, self.hold, self.leash,
                                               self._assignment, self.hysteresis)
        self._prev = obs
        return act


class GreedyAvoidPolicy(GreedyPolicy):
    """Greedy pursuit that picks, per agent, the candidate path with the lowest look-ahead cost.

    Candidates over a look-ahead of H steps (default half a boresight turn, π/ω = 2.5 min at
    ω = 24π rad/h; the beam sweeps every point once per turn and takes about 25 s to pass):
    the greedy velocity held; standing still; a polar grid of headings × speeds held (drifting lets
    a target cross the agent's disc for less energy than riding on it); and riding with the target
    (its displacement every step, eq. 33) while the agent–target offset moves in a straight line,
    over the first half of the look-ahead, from where it is to a polar grid of offsets inside the
    disc (steering out of a beam or out of an observer's range with the target kept covered).
    Paths that would exceed the speed limit are dropped. Each path is scored with the env's own step
    integrals and running cost (eqs. 7–12, hard counts) for that agent alone: its energy, whether its
    assigned target is missed, and its detections by every observer's predicted beam (eqs. 3–4,
    34–35). A path that ends with the target still out of reach adds the cost of closing the
    remaining gap d at full speed (missed time τ = d / v_max, capped by the time left, and energy
    κ v_max² τ, through the same running cost), so far agents keep pursuing. The first step of the
    best path is the action; the choice is made again every step.

    At the paper's weights a beam passage costs w_n · 25 s ≈ 0.7 while leaving an observer's range
    usually takes a detour worth more energy than that, so the policy mostly trades energy against
    coverage and dodges only where the exit is short (measured in the README).
    """

    name = "greedy-avoid"

    def __init__(self, headings: int = 16, speeds: tuple[float, ...] = (0.1, 0.25, 0.5, 1.0),
                 offsets: tuple[float, ...] = (0.45, 0.9), offset_headings: int = 12,
                 lookahead: float | None = None, lookahead_points: int = 2, **greedy: float) -> None:
        """Candidate grids and look-ahead (``pursuit.AvoidGrids``, which checks them).

        Args:
            headings: headings of the velocity grid, an integer >= 1.
            speeds: speeds of the velocity grid as fractions of max_speed, each in (0, 1].
            offsets: radii of the offset grid as fractions of r, each in (0, 1] (the centre is always in).
            offset_headings: headings of the offset grid, an integer >= 1.
            lookahead: look-ahead in h (> 0), or None for half a boresight turn π/ω. Longer ones were
                measured no better on the random scenario: a held path is a poor forecast of a
                re-planned one.
            lookahead_points: quadrature points per step in the look-ahead, an integer >= 1 (2 at a
                10 s step samples every 5 s, five times per 25 s beam passage).
            **greedy: GreedyPolicy's lead, hysteresis, hold, leash.
        """
        super().__init__(**greedy)
        self.grids = AvoidGrids(headings, tuple(speeds), tuple(offsets), offset_headings, lookahead, lookahead_points)
        self._vel_grid, self._off_grid = self.grids.velocity_grid(), self.grids.offset_grid()
        self._picked_greedy = 0
        self._decisions = 0

    def reset(self, info: PrivilegedInfo, seed: int | None = None) -> None:
        super().reset(info, seed)
        self._cfg_ahead, self._steps = self.grids.ahead(info.config), self.grids.steps(info.config)
        self._picked_greedy = 0
        self._decisions = 0

    def _count(self, greedy_best: np.ndarray) -> None:
        self._picked_greedy += int(np.count_nonzero(greedy_best))
        self._decisions += greedy_best.size

    def act(self, obs: np.ndarray, t: float) -> np.ndarray:
        x, v_g, (a, b, c) = self._greedy(obs, t)
        cfg = self._info.config
        v, greedy_best = avoid_velocities(cfg, self._cfg_ahead, x, v_g, a, b, c, t, self._steps, self._vel_grid,
                                          self._off_grid)
        self._count(greedy_best)
        return np.clip(v / cfg.max_speed, -1.0, 1.0).astype(np.float32)

    def solve_info(self) -> dict[str, float]:
        share = self._picked_greedy / self._decisions if self._decisions else 0.0
        return {**super().solve_info(), "greedy_share": share}


class GreedyAvoidObsPolicy(GreedyAvoidPolicy):
    """``greedy-avoid``'s rule on what the agents see: no privileged information.

    ``pursuit.avoid_actions``: the targets' laws (33) rebuilt from the last two observations (``pursuit.observed_laws``,
    as ``greedy-obs`` does; the first step assumes no acceleration) and the time from the observation; the observers'
    laws (34–35) come from the public configuration, as they do for ``greedy-avoid``. The candidate paths, their
    look-ahead score and the settings are ``greedy-avoid``'s. The avoid residual's base is the same function.
    """

    name = "greedy-avoid-obs"
    uses_privileged_info = False

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        """As ``GreedyAvoidPolicy``'s."""
        super().__init__(*args, **kwargs)
        self._prev: np.ndarray | None = None

    def reset(self, info: PublicInfo, seed: int | None = None) -> None:
        super().reset(info, seed)
        self._prev = None

    def act(self, obs: np.ndarray, t: float) -> np.ndarray:
        if self._info is None:
            raise ValueError("reset(info) must be called before act()")
        obs = np.asarray(obs, dtype=np.float32)
        act, new, greedy_best = avoid_actions(self._info.config, obs, self._prev, self.lead, self.hold, self.leash,
                                              self._assignment, self.hysteresis, self.grids)
        self._keep(new)
        self._count(greedy_best)
        self._prev = obs
        return act
