"""The pursuit-evasion surveillance game as a PettingZoo ParallelEnv: a thin shell over ``core``."""

from __future__ import annotations

import math
import sys
from typing import Any

import gymnasium
import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding
from pettingzoo import ParallelEnv

from pe_env.config import PEConfig, make_config
from pe_env.core import StepParts, advance, exogenous, quadrature_times, running_cost, step_costs, target_velocities
from pe_env.observation import encode_observations, encode_state, observation_slots, slot_bounds, state_slots
from pe_env.privileged import PrivilegedInfo
from pe_env.sampling import sample_initial_positions, sample_targets

__all__ = ["ENV_VERSION", "REWARDS", "PursuitEvasionEnv", "check_actions", "difference_costs", "reset_options",
           "step_info"]

# Bumped by any change that can move J (dynamics, costs, dt, observation content); a benchmark suite
# is frozen for one version (``baselines.leaderboard.suite``).
ENV_VERSION = 0

_OPTION_KEYS = ("initial_positions", "target_a", "target_b", "target_c")
# A step of length zero: reset's infos, so that they carry the step infos' keys (TorchRL builds its specs from them).
_NO_STEP = StepParts(energy=0.0, missed_hard=0.0, detect_hard=0.0, missed_smooth=0.0, detect_smooth=0.0)


def check_actions(actions: Any, n_agents: int) -> Any:
    """Validate an (..., N, 2) action array: finite and inside [-1, 1]; raise ValueError otherwise.

    Returns a float64 numpy array, or a torch tensor as it is (a floating one; integers become float64).
    """
    torch = sys.modules.get("torch")  # not imported: actions cannot be a tensor
    if torch is not None and isinstance(actions, torch.Tensor):
        arr = actions if actions.is_floating_point() else actions.double()
        values = arr.detach()
    else:
        arr = values = np.asarray(actions, dtype=float)
    if tuple(arr.shape[-2:]) != (n_agents, 2):
        raise ValueError(f"actions must have shape (..., {n_agents}, 2), got {tuple(arr.shape)}")
    largest = float(abs(values).max())  # NaN if any is NaN (numpy and torch both propagate it)
    if not largest <= 1.0 + 1e-6:
        if not math.isfinite(largest):
            raise ValueError(f"actions must be finite; got NaN or inf in {values.tolist()}")
        raise ValueError(f"actions must lie in [-1, 1]; got max |a| = {largest:.6g}")
    return arr


def reset_options(
    cfg: PEConfig, rng: np.random.Generator, options: dict[str, Any] | None
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Draw (or take from ``options``) one episode's targets and start positions.

    Targets are drawn before positions so both env shells consume the generator identically.

    Returns:
        (initial positions (N, 2), a, b, c each (M, 2)).
    """
    # Other keys are ignored: PettingZoo's parallel_api_test resets with options={"options": 1}.
    options = {k: v for k, v in (options or {}).items() if k in _OPTION_KEYS}
    given = [k in options for k in _OPTION_KEYS[1:]]
    if any(given) and not all(given):
        raise ValueError("reset options target_a, target_b, target_c must be given together")
    if all(given):
        a, b, c = (np.array(options[k], dtype=float) for k in _OPTION_KEYS[1:])
        cfg.check_targets(a, b, c, name="reset options")
    else:
        a, b, c = sample_targets(cfg, rng)
    if "initial_positions" in options:
        x0 = np.array(options["initial_positions"], dtype=float)
        cfg.check_in_arena(x0, "reset option initial_positions")
    else:
        x0 = sample_initial_positions(cfg, rng)
    return x0, a, b, c


def step_info(cfg: PEConfig, parts: StepParts) -> dict[str, np.ndarray]:
    """The per-step cost breakdown reported in ``infos`` (the smooth entries only when integrated)."""
    cost_hard, cost_smooth = step_costs(cfg, parts)
    info = {**parts._asdict(), "cost_hard": cost_hard, "cost_smooth": cost_smooth}
    agents = info.pop("agents")
    if agents is not None:  # per-agent shares as agent_energy, agent_sole_coverage, agent_detect
        info.update({f"agent_{k}": v for k, v in agents._asdict().items()})
    return {k: v for k, v in info.items() if v is not None}


# What a learner can pay each agent: the team reward, or its difference reward (difference_costs).
REWARDS = ("team", "difference")


def difference_costs(cfg: PEConfig, info: dict[str, np.ndarray]) -> np.ndarray:
    """Each agent's difference cost of a step, the negative of its difference reward D_i = G − G_{−i}.

    G_{−i} is the team reward had agent i not been there (Wolpert & Tumer's wonderful-life utility), so
    −D_i = w_E E_i + (w_n ∫ n_i dt − w_m ∫ (m_{−i} − m) dt) / (tf − t0), eqs. (10)–(12): ``running_cost`` with the
    coverage term negated, agent i credited with the targets only it sees.

    Args:
        cfg: the game (hard indicator: the per-agent parts are hard counts).
        info: a step's infos with the per-agent parts (``agent_energy``, ``agent_sole_coverage``,
            ``agent_detect``, (..., N) each; ``BatchedPursuitEvasion(agent_parts=True)``).

    Returns:
        (..., N) costs.
    """
    return running_cost(cfg, info["agent_energy"], -info["agent_sole_coverage"], info["agent_detect"])


class PursuitEvasionEnv(ParallelEnv):
    """Multi-agent pursuit-evasion surveillance (Stojanovski, Zhu, LeGrand, Ferrari).

    ## Description
    N agents with a disc-shaped sensor of radius r pursue M targets that move on known quadratic
    paths (33), while P observers circle the region (34) sweeping sector-shaped sensors of radius R
    and aperture β (35). The team pays energy, missed targets and detections; an episode's return is
    exactly −J of the paper's objective (10) for the executed motion.

    ## Agents
    ``agent_0`` … ``agent_{N-1}``, all acting every step (parallel). Default N = 4.

    ## Action space
    ``Box(-1, 1, (2,), float32)`` per agent. The action is projected onto the unit disc and scaled
    by ``max_speed`` (default 10 km/h) to the agent's velocity, held for one step of ``dt``. At the
    arena edge the agent stops: its end point is clipped to the arena box and the executed (charged)
    velocity is the clipped displacement over dt. Actions outside [-1, 1], NaN or inf raise
    ValueError (they are never clipped).

    ## Observation space
    ``Box(low, high, (D,), float32)`` per agent, D = 3 + 4M + 2(N−1) + 4P (33 for the paper's game),
    egocentric, in physical units:

    | slot              | size     | meaning                          | unit | bounds                |
    |-------------------|----------|----------------------------------|------|-----------------------|
    | own_position      | 2        | x_i                              | km   | ±a/2 (arena)          |
    | time_left         | 1        | tf − t                           | h    | [0, tf − t0]          |
    | target_rel_pos    | 2M       | ξ_j − x_i, j = 1..M              | km   | ±(target_bound + a/2) |
    | agent_rel_pos     | 2(N−1)   | x_k − x_i, k ≠ i in index order  | km   | ±a                    |
    | observer_rel_pos  | 2P       | s_k − x_i                        | km   | ±(S + a/2)            |
    | target_vel        | 2M       | dξ_j/dt                          | km/h | ±target_speed_bound   |
    | boresight         | 2P       | b_k                              | 1    | ±1                    |

    Pairs are laid out (x, y). ``state()`` returns the global state: t, every x_i, ξ_j, dξ_j/dt,
    d²ξ_j/dt² = 2a_j, s_k and b_k (``state_space``). The exact bounds are in ``pe_env.observation``
    (``observation_slots(config)``; ``slot_slice(slots, name)`` finds a slot).

    ## Reward
    Every agent receives the team reward −∫ L dt over the step, eq. (12):
    −[w_E κ Σ_i ||ẋ_i||² dt + (w_m ∫ m dt + w_n ∫ n dt) / (tf − t0)], with the configured indicator
    (``"hard"``: eqs. 1–4; ``"smooth"``: eqs. 27–30). m and n are integrated by the midpoint rule on
    ``quadrature_points`` sub-intervals per step. ``infos[agent]`` holds the step's ``energy``,
    ``missed_hard``, ``detect_hard``, ``missed_smooth``, ``detect_smooth`` (integrals in h),
    ``cost_hard`` and ``cost_smooth`` (∫ L dt with each indicator), and ``t``, all Python floats.
    ``reset()``'s infos carry the same keys, the integrals 0 and ``t`` = t0.

    ## Starting state
    t = t0. Targets: the configured coefficients (``target_model="fixed"``) or fresh random
    quadratics that stay inside W (``"random"``). Agents: uniform in the arena from the env's
    generator (``initial_positions="uniform"``), the origin, or given positions.
    ``reset(seed, options)`` accepts options ``initial_positions`` (N, 2) and
    ``target_a``/``target_b``/``target_c`` (M, 2, all three together); invalid values raise
    ValueError, other keys are ignored (PettingZoo's API test passes arbitrary options).

    ## Episode end
    No termination. Every agent is truncated together at t = tf (after T = (tf − t0)/dt steps,
    360 by default) and ``agents`` empties; step() after that raises RuntimeError.

    ## Arguments
    ``pe_env.parallel_env(scenario="paper", render_mode=None, **overrides)``: a scenario of
    ``pe_env.SCENARIOS`` ("paper", "random", "small", "large") and any ``PEConfig`` field; or
    ``PursuitEvasionEnv(config=PEConfig(...))``. ``render_mode="rgb_array"`` returns uint8 frames.
    ``env.privileged`` (a ``PrivilegedInfo``) exposes the resolved config, this episode's target
    coefficients and initial positions, and the observer and boresight laws.

    ## Version history
    ``pe_env.ENV_VERSION``; any change that can move J bumps it (and the benchmark suite's version).

    * v0: initial release (benchmark suite ``pe-bench-v1``). ``state()`` later gained the targets'
      accelerations (for centralised critics), and ``reset()``'s infos the step infos' keys (zeros, not
      ``t`` alone); J, observations and actions are unchanged, so v0 stands. pe-bench-v2 (new references,
      more test seeds) is frozen on v0 too: its references' J on a 10× finer quadrature is within 0.6 %
      of the env's 10-point quadrature on every task, so ``quadrature_points`` stayed.
    """

    metadata = {"render_modes": ["rgb_array"], "name": f"pursuit_evasion_v{ENV_VERSION}", "is_parallelizable": True,
                "render_fps": 10}

    def __init__(self, config: PEConfig | None = None, render_mode: str | None = None) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode={render_mode!r} is invalid; accepted: None or 'rgb_array'")
        self.config = cfg = config if config is not None else make_config("paper")
        self.render_mode = render_mode
        self.possible_agents = [f"agent_{i}" for i in range(cfg.n_agents)]
        self.agents: list[str] = []
        low, high = slot_bounds(observation_slots(cfg))
        obs_space = spaces.Box(low, high, dtype=np.float32)
        act_space = spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
        # One space object per agent, built once: PettingZoo checks identity across calls.
        self.observation_spaces = {a: obs_space for a in self.possible_agents}
        self.action_spaces = {a: act_space for a in self.possible_agents}
        self.state_space = spaces.Box(*slot_bounds(state_slots(cfg)), dtype=np.float32)
        self.np_random, self.np_random_seed = seeding.np_random()
        self.privileged: PrivilegedInfo | None = None
        self._renderer = None
        self._k = 0
        self._x = np.zeros((cfg.n_agents, 2))

    def observation_space(self, agent: str) -> spaces.Box:
        return self.observation_spaces[agent]

    def action_space(self, agent: str) -> spaces.Box:
        return self.action_spaces[agent]

    @property
    def t(self) -> float:
        """Current time in h."""
        return self.config.t0 + self._k * self.config.dt

    @property
    def positions(self) -> np.ndarray:
        """Agents' current positions (N, 2) in km (a copy)."""
        return self._x.copy()

    def reset(
        self, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, dict]]:
        if seed is not None:
            self.np_random, self.np_random_seed = seeding.np_random(seed)
        x0, a, b, c = reset_options(self.config, self.np_random, options)
        cfg = self.config
        self.privileged = PrivilegedInfo(cfg, a, b, c, x0.copy())
        # The world does not depend on the agents: tabulate it once per episode.
        tk = cfg.t0 + cfg.dt * np.arange(cfg.n_steps + 1)
        xi, s, bk = exogenous(cfg, tk, a, b, c)
        self._obs_world = (tk, xi, target_velocities(a[None], b[None], tk), s, bk)
        self._quad_world = exogenous(cfg, quadrature_times(cfg, tk[:-1]), a, b, c)
        self._x, self._k = x0, 0
        self.agents = self.possible_agents[:]
        if self._renderer is not None:
            self._renderer.reset()
        obs = self._observe()
        info = self._info(_NO_STEP)
        return obs, {agent: dict(info) for agent in self.agents}

    def _info(self, parts: StepParts) -> dict[str, float]:
        """One agent's infos after a step with integrals ``parts`` (``step_info``) and ``t``."""
        info = {k: float(v) for k, v in step_info(self.config, parts).items()}
        info["t"] = self.t
        return info

    def _world_now(self) -> tuple[np.ndarray, ...]:
        return tuple(arr[self._k] for arr in self._obs_world)

    def _observe(self) -> dict[str, np.ndarray]:
        t, xi, xi_dot, s, bk = self._world_now()
        return dict(zip(self.agents, encode_observations(self.config, t, self._x, xi, xi_dot, s, bk)))

    def step(self, actions: dict[str, np.ndarray]) -> tuple[dict, dict, dict, dict, dict]:
        if not self.agents:
            raise RuntimeError("step() called on a finished episode; call reset() first")
        if actions.keys() != set(self.agents):
            raise ValueError(f"actions must have exactly the keys {self.agents}; got {sorted(actions)}")
        try:
            act = np.array([actions[a] for a in self.agents], dtype=float)
        except ValueError:  # ragged shapes
            act = None
        if act is None or act.shape != (len(self.agents), 2):
            shapes = {a: np.shape(actions[a]) for a in self.agents}
            raise ValueError(f"actions must each have shape (2,); got shapes {shapes}")
        act = check_actions(act, self.config.n_agents)
        k = self._k
        self._x, _, parts = advance(self.config, self._x, act, *(arr[k] for arr in self._quad_world))
        self._k += 1
        info = self._info(parts)
        reward = -info["cost_hard" if self.config.indicator == "hard" else "cost_smooth"]
        done = self._k >= self.config.n_steps
        agents = self.agents
        obs = self._observe()
        rewards = {a: reward for a in agents}
        terminations = {a: False for a in agents}
        truncations = {a: done for a in agents}
        infos = {a: dict(info) for a in agents}
        if done:
            self.agents = []
        return obs, rewards, terminations, truncations, infos

    def state(self) -> np.ndarray:
        t, xi, xi_dot, s, bk = self._world_now()
        return encode_state(self.config, t, self._x, xi, xi_dot, 2.0 * self.privileged.target_a, s, bk)

    def render(self) -> np.ndarray | None:
        if self.render_mode is None:
            gymnasium.logger.warn("render() called without a render_mode; pass render_mode='rgb_array'")
            return None
        if self.privileged is None:
            raise RuntimeError("render() called before reset()")
        if self._renderer is None:
            from pe_env.render import Renderer

            self._renderer = Renderer(self.config)
        return self._renderer.draw(self.t, self._x, self.privileged)

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
