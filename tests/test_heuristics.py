"""The heuristic baselines: assignment, pursuit law, interface, and their scores against the trivial policies."""

from __future__ import annotations

import numpy as np
import pytest

from baselines.evaluation.registry import make_policy
from baselines.evaluation.rollout import run_episode
from baselines.policies.heuristics import (
    GreedyAvoidObsPolicy,
    GreedyAvoidPolicy,
    GreedyPolicy,
    assign_targets,
    pursuit_velocities,
)
from pe_env import make_config
from pe_env.env import PursuitEvasionEnv
from pe_env.privileged import PublicInfo

SMALL_SEEDS = range(8)


def _scores(name: str, seeds=SMALL_SEEDS) -> np.ndarray:
    cfg = make_config("small")
    return np.array([run_episode(cfg, make_policy(name), s)[0].metrics()["J_hard"] for s in seeds])


@pytest.fixture(scope="module")
def small_scores() -> dict[str, np.ndarray]:
    return {name: _scores(name) for name in ("stationary", "random", "greedy", "greedy-avoid")}


def test_greedy_beats_trivial_policies_on_small(small_scores):
    g = small_scores["greedy"]
    assert np.all(g < small_scores["random"]), (g, small_scores["random"])
    assert g.mean() < 0.8 * small_scores["stationary"].mean(), (g, small_scores["stationary"])


def test_greedy_avoid_beats_greedy_and_stationary_on_small(small_scores):
    ga = small_scores["greedy-avoid"]
    assert np.all(ga < small_scores["stationary"]), (ga, small_scores["stationary"])
    assert ga.mean() < small_scores["greedy"].mean(), (ga, small_scores["greedy"])


@pytest.mark.parametrize("name", ["greedy", "greedy-avoid"])
@pytest.mark.parametrize("sizes", [(2, 2), (3, 2), (2, 3)])
def test_actions_respect_interface(name, sizes):
    n, m = sizes
    cfg = make_config("small", n_agents=n, n_targets=m)
    env = PursuitEvasionEnv(cfg)
    obs, _ = env.reset(seed=5)
    policy = make_policy(name)
    policy.reset(env.privileged, seed=5)
    agents = env.possible_agents
    for _ in range(cfg.n_steps):
        act = policy.act(np.stack([obs[a] for a in agents]), env.t)
        assert act.shape == (n, 2) and act.dtype == np.float32
        assert np.all(np.isfinite(act)) and np.all(np.abs(act) <= 1.0)
        assert np.all(np.linalg.norm(act, axis=-1) <= 1.0 + 1e-6)
        obs, *_ = env.step(dict(zip(agents, act)))
        if not env.agents:
            break
    assert not env.agents
    assert set(policy.solve_info()) >= {"reassignments"}


def test_assignment_covers_every_target_and_keeps_current():
    dist = np.array([[1.0, 5.0], [5.0, 1.0], [1.5, 4.0]])  # 3 agents, 2 targets
    out = assign_targets(dist, r=1.0)
    assert set(out[:2]) == {0, 1} and out[2] == 0
    # Fewer agents than targets: distinct targets, nearest total.
    out = assign_targets(np.array([[1.0, 5.0, 3.0], [5.0, 1.0, 3.0]]), r=1.0)
    assert list(out) == [0, 1]
    # A swap that gains less than the hysteresis is not made; one that gains more is.
    d = np.array([[1.0, 1.1], [1.1, 1.0]])
    assert list(assign_targets(d, 1.0, current=np.array([1, 0]), hysteresis=0.5)) == [1, 0]
    assert list(assign_targets(d, 1.0, current=np.array([1, 0]), hysteresis=0.1)) == [0, 1]


def test_pursuit_matches_target_when_within_reach_and_runs_at_full_speed_when_far():
    cfg = make_config("paper")
    a = np.array([[0.5, -0.3], [0.5, -0.3]])
    b = np.array([[1.0, 2.0], [1.0, 2.0]])
    c = np.array([[0.0, 0.0], [0.0, 0.0]])
    t = 0.3
    xi = (a * t + b) * t + c
    x = np.stack([xi[0] + [0.2, 0.0], xi[1] + [3.0, 0.0]])
    v = pursuit_velocities(cfg, x, t, a, b, c, hold=0.8)
    xi_next = (a * (t + cfg.dt) + b) * (t + cfg.dt) + c
    np.testing.assert_allclose(v[0], (xi_next[0] - xi[0]) / cfg.dt, rtol=1e-12)  # offset kept exactly
    assert np.linalg.norm(v[1]) == pytest.approx(cfg.max_speed)
    assert v[1, 0] < 0  # towards the target
    # On a leash: still while the target is inside `hold`, closing back to exactly `hold` beyond it.
    v = pursuit_velocities(cfg, x, t, a, b, c, hold=0.8, leash=True)
    np.testing.assert_array_equal(v[0], 0.0)
    x_out = xi_next[0] + [0.82, 0.0]  # 0.02 km beyond: reachable within one step
    v = pursuit_velocities(cfg, x_out[None], t, a[:1], b[:1], c[:1], hold=0.8, leash=True)
    assert np.linalg.norm(x_out + v[0] * cfg.dt - xi_next[0]) == pytest.approx(0.8)


def test_greedy_avoid_steps_out_of_range_of_a_fixed_beam():
    # One parked observer at (3, 0) sweeping its beam; a still target 2.9 km from it, inside its range.
    cfg = make_config("paper", n_agents=1, n_targets=1, n_observers=1, observer_path_rate=0.0, tf=0.25,
                      target_a=[[0.0, 0.0]], target_b=[[0.0, 0.0]], target_c=[[0.1, 0.0]],
                      initial_positions=[[0.1, 0.0]])
    greedy, _ = run_episode(cfg, GreedyPolicy(), 0)
    avoid, _ = run_episode(cfg, GreedyAvoidPolicy(), 0)
    assert greedy.parts["detect_hard"].sum() * 3600 > 60  # three beam passages of ~25 s each
    assert avoid.parts["detect_hard"].sum() < 0.2 * greedy.parts["detect_hard"].sum()
    assert avoid.parts["missed_hard"].sum() == 0  # the target stays covered
    assert avoid.metrics()["J_hard"] < 0.5 * greedy.metrics()["J_hard"]


def test_greedy_avoid_obs_plays_greedy_avoid_from_the_observations_alone():
    """Through the harness's PublicInfo guard (a read of the targets' laws would end the episode), and on the same
    states as greedy-avoid from the second step on: the observed laws are the episode's up to float32."""
    cfg = make_config("random")
    env = PursuitEvasionEnv(cfg)
    theirs, mine = GreedyAvoidPolicy(), GreedyAvoidObsPolicy()
    assert not mine.uses_privileged_info and mine.track == "heuristic"
    obs, _ = env.reset(seed=10001)
    theirs.reset(env.privileged)
    mine.reset(PublicInfo(cfg, "greedy-avoid-obs"))  # what the harness hands it
    agree, steps = 0, 40
    for k in range(steps):  # the first 40 of 360 steps
        o = np.stack([obs[a] for a in env.possible_agents])
        a_theirs, a_mine = theirs.act(o, env.t), mine.act(o, env.t)
        # 2 % of the speed limit: the velocities towards the targets' predicted positions carry the float32
        # rounding of the observed laws (up to 0.016 measured on this seed, where other steps agree to 1e-6)
        agree += k > 0 and np.allclose(a_mine, a_theirs, atol=2e-2)
        obs, *_ = env.step(dict(zip(env.possible_agents, a_theirs)))
    assert agree == steps - 1
    # Whole episodes drift apart where a near-tie of two candidates goes the other way (small, 3 dev seeds: 46.7
    # against greedy-avoid's 50.5): as good as greedy-avoid within 5 % on average.
    seeds = range(10000, 10003)
    j = {n: np.mean([run_episode(make_config("small"), make_policy(n), s)[0].metrics()["J_hard"] for s in seeds])
         for n in ("greedy-avoid-obs", "greedy-avoid")}
    assert j["greedy-avoid-obs"] < 1.05 * j["greedy-avoid"], j


@pytest.mark.parametrize(("kwargs", "param"), [
    ({"lead": -1.0}, "lead"), ({"hysteresis": -0.1}, "hysteresis"), ({"hold": 0.0}, "hold"),
    ({"hold": 1.5}, "hold"), ({"headings": 0}, "headings"), ({"speeds": (0.0,)}, "speeds"),
    ({"offsets": (2.0,)}, "offsets"), ({"lookahead": 0.0}, "lookahead"), ({"lookahead_points": 0}, "lookahead_points"),
])
def test_bad_parameters_raise(kwargs, param):
    with pytest.raises(ValueError, match=param):
        GreedyAvoidPolicy(**kwargs)


def test_act_before_reset_raises():
    with pytest.raises(ValueError, match="reset"):
        GreedyPolicy().act(np.zeros((2, 10), dtype=np.float32), 0.0)
