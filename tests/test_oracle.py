"""The two oracles on the small scenario: plans execute as predicted, stationarity, eq. (17), ordering, errors."""

from __future__ import annotations

import shutil

import casadi as ca
import numpy as np
import pytest
from scipy.integrate import solve_ivp

from baselines.evaluation.registry import POLICIES, make_policy
from baselines.evaluation.rollout import run_episode
from baselines.policies.oracle import (
    LARGE_SETTINGS,
    FastOraclePolicy,
    OraclePolicy,
    Transcription,
    compile_functions,
    execute_plan,
    score_plan,
)
from baselines.policies.oracle_paper import OraclePaperPolicy, el_acceleration, integrate_el
from pe_env import core, make_config
from pe_env.env import PursuitEvasionEnv

CFG = make_config("small")
FAST = {"alphas": (1.0, 10.0, 100.0), "starts": ("assign", "random"), "n_random": 1, "max_iter": 60,
        "stage_iter": 40, "progress": False, "threads": 1}


def _info(cfg, seed):
    env = PursuitEvasionEnv(cfg)
    env.reset(seed=seed)
    return env.privileged


@pytest.fixture(scope="module")
def oracle():
    return OraclePolicy(**FAST)


def test_registered():
    assert POLICIES["oracle"] == "baselines.policies.oracle:FastOraclePolicy"
    assert POLICIES["oracle-v1"] == "baselines.policies.oracle:OracleV1Policy"
    assert POLICIES["oracle-paper"] == "baselines.policies.oracle_paper:OraclePaperPolicy"


_PLAN_SETTINGS = ("alphas", "starts", "n_random", "n_continue", "continue_tol", "max_iter", "stage_iter",
                  "ipopt_options", "compiled", "opt_level", "clip_multipliers", "hessian_points")


def _plan_settings(pol: OraclePolicy) -> dict:
    return {k: np.asarray(getattr(pol, k)).tolist() if k == "alphas" else getattr(pol, k) for k in _PLAN_SETTINGS}


def test_cli_oracle_plans_as_the_v2_references():
    """``--policy oracle`` with its defaults (large games included) solves pe-bench-v2's reference NLP."""
    from baselines.evaluation.registry import make_policy
    from baselines.leaderboard.suite import load_suite

    suite = load_suite("pe-bench-v2")
    for task in suite.tasks.values():
        default = make_policy("oracle")
        default._size(task.config)  # what reset() does: LARGE_SETTINGS from 16 agents
        pinned = make_policy(suite.reference_policy("oracle"), **task.oracle)
        assert _plan_settings(default) == _plan_settings(pinned), task.name


@pytest.mark.parametrize("free_start", [False, True])
def test_oracle_executes_its_plan(oracle, free_start):
    rec, _ = run_episode(CFG, oracle, seed=5, free_start=free_start)
    m = rec.metrics()
    assert m["J_hard"] == pytest.approx(m["J_hard_planned"], rel=1e-2)
    assert m["J_smooth"] == pytest.approx(m["J_smooth_planned"], rel=1e-2)
    assert np.allclose(rec.agent_pos, oracle.plan, atol=1e-6)
    speeds = np.linalg.norm(rec.actions, axis=-1)
    assert speeds.max() <= CFG.max_speed * (1 + 1e-9)
    assert m["solver_status"].startswith("ok")
    # Stationarity: the discrete EL equations (with natural BCs) hold at the kept stage's solution.
    assert m["el_residual"] < 1e-3
    if not free_start:
        assert np.allclose(rec.agent_pos[0], _info(CFG, 5).initial_positions)


def test_oracle_beats_greedy_beats_stationary(oracle):
    if "greedy" not in POLICIES:
        pytest.skip("greedy is not registered (baselines.policies.heuristics missing)")
    try:
        greedy = make_policy("greedy")
    except ImportError as err:
        pytest.skip(f"greedy is not importable: {err}")
    stationary = make_policy("stationary")
    for seed in (0, 1, 2):
        j = {name: run_episode(CFG, pol, seed)[0].metrics()["J_hard"]
             for name, pol in (("oracle", oracle), ("greedy", greedy), ("stationary", stationary))}
        assert j["oracle"] <= j["greedy"] + 1e-9 <= j["stationary"] + 2e-9, (seed, j)


def test_el_acceleration_is_eq17():
    """(17): ẍ = [w_m ∇m + w_n ∇n] / (2 κ w_E (tf − t0)), gradients checked by central differences of the counts."""
    info = _info(CFG, 1)
    a, b, c = info.target_a, info.target_b, info.target_c
    x = np.random.default_rng(0).uniform(-1.5, 1.5, size=(CFG.n_agents, 2))
    t, eps = 0.1, 1e-6
    fd = np.zeros_like(x)
    for i in range(CFG.n_agents):
        for d in range(2):
            e = np.zeros_like(x)
            e[i, d] = eps
            up = core.running_cost(CFG, 0.0, *core.counts(CFG, x + e, t, a, b, c, smooth=True))
            dn = core.running_cost(CFG, 0.0, *core.counts(CFG, x - e, t, a, b, c, smooth=True))
            fd[i, d] = (up - dn) / (2 * eps)  # ∂[(w_m m + w_n n) / (tf − t0)] / ∂x
    expected = fd / (2 * CFG.power_coeff * CFG.w_energy)  # fd already carries the 1 / (tf − t0)
    assert np.allclose(el_acceleration(CFG, x, t, a, b, c), expected, rtol=1e-5, atol=1e-6)


def test_oracle_paper_trajectory_satisfies_eq17():
    pol = OraclePaperPolicy(n_starts=2, max_iter=3, progress=False, seed=0)
    info = _info(CFG, 2)
    xs, meta = pol.solve(info, fixed_start=None)
    x0, v0, path = pol.ivp
    assert np.allclose(v0, 0.0) and np.allclose(x0, path[0])  # from rest, eqs. (20)–(21)
    a, b, c = info.target_a, info.target_b, info.target_c
    N = CFG.n_agents

    def rhs(t, y):
        return np.concatenate([y[2 * N:], el_acceleration(CFG, y[:2 * N].reshape(N, 2), t, a, b, c).ravel()])

    tk = info.step_times()
    ref = solve_ivp(rhs, (tk[0], tk[-1]), np.concatenate([x0.ravel(), v0.ravel()]), method="DOP853",
                    t_eval=tk, rtol=1e-11, atol=1e-12)
    assert ref.success
    assert np.abs(ref.y[:2 * N].T.reshape(-1, N, 2) - path).max() < 1e-5
    # The executed plan is the IVP tracked through the env's motion law, scored by the env's functions.
    assert meta["J_hard_planned"] == pytest.approx(score_plan(CFG, xs, a, b, c)[0])
    rec, _ = run_episode(CFG, OraclePaperPolicy(n_starts=2, max_iter=3, progress=False), seed=2)
    assert rec.metrics()["J_hard"] == pytest.approx(rec.metrics()["J_hard_planned"], rel=1e-2)


def test_fixed_start_unknowns_are_velocities():
    info = _info(CFG, 4)
    pol = OraclePaperPolicy(n_starts=1, max_iter=2, progress=False)
    xs, _ = pol.solve(info, fixed_start=info.initial_positions)
    assert np.allclose(xs[0], info.initial_positions) and np.allclose(pol.ivp[0], info.initial_positions)
    x2, _ = integrate_el(CFG, pol.ivp[0], pol.ivp[1], info.target_a, info.target_b, info.target_c)
    assert np.allclose(x2, pol.ivp[2])


def test_compiled_derivatives_match_casadi():
    """The compiled per-step gradient and Hessian are the same numbers as CasADi's SX evaluation."""
    sx, cc = Transcription(CFG, compiled=False), Transcription(CFG, compiled=True)
    if not cc.compiled:
        pytest.skip("no C compiler: the oracle runs CasADi's virtual machine")
    rng = np.random.default_rng(0)
    x = rng.uniform(-1.0, 1.0, sx.n)
    p = np.concatenate([[7.0, 5.0, 9.0], sx.world(*(rng.normal(size=(CFG.n_targets, 2)) for _ in range(3)))])
    lam = rng.uniform(0.0, 1.0, sx.ng)
    for name, args in (("nlp_grad_f", (x, p)), ("nlp_hess_l", (x, p, 1.0, lam))):
        want = sx.cold.get_function(name)(*args)
        got = cc.cold.get_function(name)(*args)
        want, got = (want if isinstance(want, tuple) else (want,)), (got if isinstance(got, tuple) else (got,))
        for w, g in zip(want, got):
            assert np.allclose(np.asarray(ca.densify(g)), np.asarray(ca.densify(w)), rtol=1e-9, atol=1e-9), name
    # And the gradient is the objective's: compare with CasADi's own derivative of f.
    f = sx.cold.get_function("nlp_f")
    e = np.zeros(sx.n)
    e[7] = 1e-6
    fd = (float(f(x + e, p)) - float(f(x - e, p))) / 2e-6
    assert np.asarray(cc._grad_f(x, p)[1]).ravel()[7] == pytest.approx(fd, rel=1e-5, abs=1e-6)


def test_a_compile_says_so_in_one_line_and_a_cached_library_says_nothing(tmp_path, monkeypatch, capsys):
    if shutil.which("gcc") is None:
        pytest.skip("no C compiler: nothing is compiled")
    monkeypatch.setenv("PE_ENV_CACHE", str(tmp_path))
    x = ca.SX.sym("x", 2)
    square = ca.Function("test_square", [x], [ca.dot(x, x)])
    [compiled] = compile_functions([square], label="small")
    lines = capsys.readouterr().err.splitlines()
    assert len(lines) == 1 and "compiling the oracle's derivatives for small with gcc -O0" in lines[0], lines
    assert str(tmp_path / "oracle") in lines[0] and "once per config" in lines[0]
    assert float(compiled([3.0, 4.0])) == 25.0
    compile_functions([square], label="small")
    assert capsys.readouterr().err == ""


def test_continuation_skips_duplicate_and_distant_optima():
    pol = OraclePolicy(n_continue=3, continue_tol=0.05, progress=False)
    x = np.zeros(4)
    firsts = [(100.0, "a", (x, None, None)), (100.0 + 1e-7, "b", (x + 1e-5, None, None)),
              (104.0, "c", (x + 1.0, None, None)), (106.0, "d", (x + 2.0, None, None))]
    # b is a's optimum found twice; d is more than 5 % above the best.
    assert [label for _, label, _ in pol._to_continue(firsts, 3)] == ["a", "c"]
    assert [label for _, label, _ in pol._to_continue(firsts, 1)] == ["a"]


def test_execute_plan_enforces_the_env_limits():
    xs = np.zeros((CFG.n_steps + 1, CFG.n_agents, 2))
    xs[1:] = 5.0  # a jump far too fast and outside the arena
    ex = execute_plan(CFG, xs)
    step = np.linalg.norm(np.diff(ex, axis=0), axis=-1) / CFG.dt
    assert step.max() <= CFG.max_speed * (1 + 1e-9) and np.abs(ex).max() <= CFG.arena_half


def test_bad_input_and_solver_failure():
    with pytest.raises(ValueError, match="alphas"):
        OraclePolicy(alphas=(10.0, 1.0))
    with pytest.raises(ValueError, match="alphas"):
        OraclePolicy(alphas=(1.0, (3.0, 0.5, 10.0)))  # a factor's steepness decreases
    with pytest.raises(ValueError, match="alphas"):
        OraclePolicy(alphas=((1.0, 2.0),))
    with pytest.raises(ValueError, match="starts"):
        OraclePolicy(starts=("nope",))
    with pytest.raises(ValueError, match="continue_tol"):
        OraclePolicy(continue_tol=-0.1)
    with pytest.raises(ValueError, match="n_random"):
        OraclePolicy(n_random=-1)
    with pytest.raises(ValueError, match="workers"):
        OraclePolicy(workers=0)
    with pytest.raises(ValueError, match="opt_level"):
        OraclePolicy(opt_level=4)
    with pytest.raises(ValueError, match="objective"):
        OraclePaperPolicy(objective="median")
    with pytest.raises(ValueError, match="n_agents"):
        Transcription(make_config("small", n_agents=65))
    with pytest.raises(RuntimeError, match="before reset"):
        OraclePolicy().act(np.zeros((2, 3), np.float32), 0.0)
    # A forced IPOPT failure (HSL's MA57 is not in CasADi's IPOPT build, so every stage ends Invalid_Option;
    # a CPU-time cap is no use here: IPOPT may still take an improving step):
    # the documented fallback replays the best executed start.
    pol = OraclePolicy(**{**FAST, "ipopt_options": {"linear_solver": "ma57"}})
    rec, _ = run_episode(CFG, pol, seed=6)
    m = rec.metrics()
    assert m["solver_status"].startswith("fallback") and m["best"].endswith("/start")
    assert "Invalid_Option" in m["stage_statuses"]
    assert m["J_hard"] == pytest.approx(m["J_hard_planned"], rel=1e-6)  # actions travel as float32


def test_paper_solution_as_oracle_start():
    pol = OraclePolicy(**{**FAST, "starts": ("paper",)})
    rec, _ = run_episode(CFG, pol, seed=3, free_start=True)
    m = rec.metrics()
    assert m["n_starts"] == 1 and m["best"].startswith("paper")
    assert m["J_hard"] == pytest.approx(m["J_hard_planned"], rel=1e-2)


def test_clipped_multipliers_keep_the_hessian_exact_at_kkt_points():
    """max(λ, 0) in the speed constraints' curvature: the exact Hessian for λ >= 0, convexified for λ < 0."""
    exact, clipped = Transcription(CFG, compiled=False), Transcription(CFG, compiled=False, clip_multipliers=True)
    rng = np.random.default_rng(1)
    x = rng.uniform(-1.0, 1.0, exact.n)
    p = np.concatenate([[1.0, 1.0, 3.0], exact.world(*(rng.normal(size=(CFG.n_targets, 2)) for _ in range(3)))])
    lam = rng.uniform(0.0, 1.0, exact.ng)

    def hess(nlp, lam_g):
        return np.asarray(ca.densify(nlp.cold.get_function("nlp_hess_l")(x, p, 1.0, lam_g)))

    assert np.array_equal(hess(exact, lam), hess(clipped, lam))
    neg = lam.copy()
    neg[::2] *= -1.0
    assert np.array_equal(hess(clipped, neg), hess(exact, np.maximum(neg, 0.0)))
    assert not np.allclose(hess(exact, neg), hess(clipped, neg))


def test_plan_does_not_depend_on_workers():
    """Starts and continued chains solved in 2 worker processes give the plan of one process, bit for bit."""
    kw = {**FAST, "starts": ("assign", "random"), "n_random": 2, "clip_multipliers": True}
    one = OraclePolicy(**kw)
    two = OraclePolicy(**kw, workers=2)
    try:
        for seed in (3, 4):
            m1, m2 = (run_episode(CFG, pol, seed=seed)[0].metrics() for pol in (one, two))
            assert np.array_equal(one.plan, two.plan), seed
            assert m1["stage_statuses"] == m2["stage_statuses"] and m1["J_hard"] == m2["J_hard"]
    finally:
        two.close()


def test_hessian_points_change_the_hessian_only():
    """A Hessian modelled at fewer quadrature points: objective and gradient (hence KKT points) unchanged."""
    full, coarse = Transcription(CFG, compiled=False), Transcription(CFG, compiled=False, hessian_points=2)
    rng = np.random.default_rng(2)
    x = rng.uniform(-1.0, 1.0, full.n)
    p = np.concatenate([[1.0, 1.0, 3.0], full.world(*(rng.normal(size=(CFG.n_targets, 2)) for _ in range(3)))])
    for a, b in zip(full._grad_f(x, p), coarse._grad_f(x, p)):
        assert np.array_equal(np.asarray(a), np.asarray(b))
    lam = rng.uniform(0.0, 1.0, full.ng)
    h_full, h_coarse = (np.asarray(ca.densify(t.cold.get_function("nlp_hess_l")(x, p, 1.0, lam)))
                        for t in (full, coarse))
    # A different Hessian, yet a model of the same one (energy and constraint curvature are exact in both).
    assert not np.allclose(h_full, h_coarse)
    assert np.abs(h_full - h_coarse).max() < 0.5 * np.abs(h_full).max()


def test_fast_oracle_on_16_agents():
    """The large game (N = M = 16, P = 4) at a reduced horizon and iteration cap: it runs, executes its plan."""
    cfg = make_config("large", tf=0.05)
    # The VM: compiling even the coarse Hessian takes longer than this whole test.
    pol = FastOraclePolicy(**{**LARGE_SETTINGS, "max_iter": 3, "stage_iter": 2, "compiled": False}, progress=False,
                           ipopt_options={"print_level": 0})
    assert pol.ipopt_options == {"mumps_pivot_order": 5, "print_level": 0}
    rec, _ = run_episode(cfg, pol, seed=0)
    m = rec.metrics()
    assert m["J_hard"] == pytest.approx(m["J_hard_planned"], rel=1e-6)
    assert m["J_hard"] <= run_episode(cfg, make_policy("greedy"), seed=0)[0].metrics()["J_hard"] + 1e-9
    assert m["ipopt_iterations"] <= 3 + 3 * 2 and not m["solver_status"].startswith("partial")


def test_fast_oracle_picks_the_large_settings_by_game_size():
    pol = FastOraclePolicy(max_iter=7)
    assert pol.starts != LARGE_SETTINGS["starts"] and pol.max_iter == 7
    pol._size(make_config("large"))
    assert pol.starts == LARGE_SETTINGS["starts"] and pol.hessian_points == 2 and pol.stage_iter == 8
    assert pol.max_iter == 7  # an explicit argument wins over the preset
    pol._size(make_config("small"))
    assert pol.hessian_points is None and pol.opt_level == 3
    fixed = FastOraclePolicy(large=False)
    fixed._size(make_config("large"))
    assert fixed.hessian_points is None
    assert FastOraclePolicy(large=True).starts == LARGE_SETTINGS["starts"]
    with pytest.raises(ValueError, match="large"):
        FastOraclePolicy(large="yes")


def _env_return(cfg, info, actions):
    """The env's return for float64 actions (T, N, 2) from the episode's start."""
    env = PursuitEvasionEnv(cfg)
    env.reset(options={"initial_positions": info.initial_positions, "target_a": info.target_a,
                       "target_b": info.target_b, "target_c": info.target_c})
    total, pos = 0.0, [env.positions]
    for act in actions:
        _, rew, *_ = env.step(dict(zip(env.possible_agents, act)))
        total += rew[env.possible_agents[0]]
        pos.append(env.positions)
    return total, np.stack(pos)


def _driven(info, plan, k, seed=0):
    """Someone else drives for k steps (the plan's actions, perturbed): (their actions, the env's positions)."""
    rng = np.random.default_rng(seed)
    act = np.clip(np.diff(plan, axis=0)[:k] / (CFG.dt * CFG.max_speed) + rng.normal(0, 0.3, (k, CFG.n_agents, 2)),
                  -1, 1)
    return act, _env_return(CFG, info, act)[1]


def test_replan_from_the_plans_own_start_never_worsens_it(oracle):
    info = _info(CFG, 7)
    oracle.reset(info)
    before = oracle.solve_info()["J_hard_planned"]
    xs = oracle.replan(info, 0, oracle.plan[0])
    m = oracle.solve_info()
    assert m["J_hard_planned"] <= before + 1e-12 and m["J_hard_shifted"] == pytest.approx(before, abs=1e-12)
    assert np.array_equal(xs[0], info.initial_positions)
    assert m["solver_status"] == "ok", m["stage_statuses"]


def test_replan_from_a_perturbed_state_is_feasible_and_scored_as_the_env_plays_it(oracle):
    info = _info(CFG, 8)
    oracle.reset(info)
    plan, k = oracle.plan, 9
    act, past = _driven(info, plan, k)
    assert np.abs(past[k] - plan[k]).max() > 0.05  # really off the plan
    xs = oracle.replan(info, k, past[k], past=past[:k])
    m = oracle.solve_info()
    assert m["solver_status"] == "ok" and m["best"] != "shifted/start", m
    assert np.array_equal(xs[:k + 1], past)
    speed = np.linalg.norm(np.diff(xs, axis=0), axis=-1) / CFG.dt
    assert speed[k:].max() <= CFG.max_speed * (1 + 1e-9) and np.abs(xs).max() <= CFG.arena_half
    assert m["J_hard_planned"] <= m["J_hard_shifted"]
    ret, pos = _env_return(CFG, info, np.concatenate([act, np.diff(xs, axis=0)[k:] / (CFG.dt * CFG.max_speed)]))
    assert np.allclose(pos, xs, atol=1e-12)
    assert -ret == pytest.approx(m["J_hard_planned"], abs=1e-9)


def test_replan_errors_and_failure_is_never_silent():
    pol = OraclePolicy(**FAST)
    info = _info(CFG, 2)
    with pytest.raises(RuntimeError, match="reset"):
        pol.replan(info, 0, info.initial_positions)
    pol.reset(info)
    with pytest.raises(ValueError, match="k="):
        pol.replan(info, CFG.n_steps, info.initial_positions)
    with pytest.raises(ValueError, match="x_k"):
        pol.replan(info, 3, np.full((CFG.n_agents, 2), 9.0))
    with pytest.raises(ValueError, match="past"):
        pol.replan(info, 3, pol.plan[3], past=pol.plan[:2])
    with pytest.raises(ValueError, match="stages"):
        pol.replan(info, 3, pol.plan[3], stages=0)
    with pytest.raises(RuntimeError, match="reset"):
        pol.replan(_info(CFG, 3), 3, pol.plan[3])  # another episode
    # Every stage fails (MA57 is not in this IPOPT): the shifted plan is replayed, said so, and scored.
    bad = OraclePolicy(**{**FAST, "ipopt_options": {"linear_solver": "ma57"}})
    bad.reset(info)
    act, past = _driven(info, bad.plan, 5)
    xs = bad.replan(info, 5, past[5], past=past[:5])
    m = bad.solve_info()
    assert m["solver_status"].startswith("fallback") and m["best"] == "shifted/start"
    assert "Invalid_Option" in m["stage_statuses"]
    ret, _ = _env_return(CFG, info, np.concatenate([act, np.diff(xs, axis=0)[5:] / (CFG.dt * CFG.max_speed)]))
    assert -ret == pytest.approx(m["J_hard_planned"], abs=1e-9)


def test_mpc_oracle_replans_and_never_loses_to_its_open_loop_plan():
    assert POLICIES["oracle-mpc"] == "baselines.policies.oracle:MPCOraclePolicy"
    pol = make_policy("oracle-mpc", every=10, **FAST)
    rec, _ = run_episode(CFG, pol, seed=4)
    m = rec.metrics()
    assert pol.track == "planner" and m["mpc_replans"] == (CFG.n_steps - 1) // 10
    assert m["J_hard"] <= m["J_hard_open_loop"] + 1e-6
    assert m["J_hard"] == pytest.approx(m["J_hard_planned"], abs=1e-6)  # actions travel as float32
    with pytest.raises(ValueError, match="every"):
        make_policy("oracle-mpc", every=0)


def test_target_accelerations_read_back_twice_a_from_the_second_step():
    """The learners' observation reader gives the targets' accelerations 2a (eq. 33) from step 1 on, to 1e-4 of
    |2a| (float32 velocities differenced over dt), and 0 at step 0; the agents' own moves do not enter them."""
    from baselines.policies.features import ObservationReader

    for name in ("small", "random"):
        cfg = make_config(name)
        env = PursuitEvasionEnv(cfg)
        obs, _ = env.reset(seed=10007)
        rng = np.random.default_rng(0)
        reader = ObservationReader(cfg)
        for _ in range(8):
            team = np.stack([obs[a] for a in env.possible_agents])
            prev = reader.read(team)
            acc = reader.accelerations(team, prev)
            want = np.broadcast_to(2.0 * env.privileged.target_a, acc.shape)
            if prev is None:
                assert np.array_equal(acc, np.zeros_like(acc))
            else:
                assert np.abs(acc - want).max() <= 1e-4 * np.abs(want).max(), name
            obs, *_ = env.step({a: rng.uniform(-1, 1, 2).astype(np.float32) for a in env.possible_agents})


def test_obs_oracle_plans_from_observations_only_and_nears_the_oracle():
    """``oracle-obs`` gets the public view only (the harness ends the episode if it reads a private field), stands
    still at step 0, plans on the read-back laws (its planned J is the env's J) and scores near the oracle's J,
    below greedy-avoid-obs's, on the same seeds."""
    assert POLICIES["oracle-obs"] == "baselines.policies.oracle:ObsOraclePolicy"
    obs_oracle = make_policy("oracle-obs", every=10, **FAST)
    assert not type(obs_oracle).uses_privileged_info
    oracle, avoid = make_policy("oracle", **FAST), make_policy("greedy-avoid-obs")
    js = {"obs": [], "oracle": [], "avoid": []}
    for seed in (20000, 20001, 20002):
        rec, _ = run_episode(CFG, obs_oracle, seed=seed)
        m = rec.metrics()
        assert np.array_equal(rec.actions[0], np.zeros_like(rec.actions[0]))  # no laws yet: stand still
        assert m["mpc_replans"] == (CFG.n_steps - 1) // 10
        assert np.allclose(rec.agent_pos[1], rec.agent_pos[0]) and not np.allclose(rec.agent_pos[2], rec.agent_pos[1])
        assert m["J_hard"] == pytest.approx(m["J_hard_planned"], rel=1e-6)  # read-back laws = the env's
        js["obs"].append(m["J_hard"])
        js["oracle"].append(run_episode(CFG, oracle, seed=seed)[0].metrics()["J_hard"])
        js["avoid"].append(run_episode(CFG, avoid, seed=seed)[0].metrics()["J_hard"])
    mean = {k: float(np.mean(v)) for k, v in js.items()}
    assert mean["obs"] < mean["avoid"] and mean["obs"] <= 1.1 * mean["oracle"], mean
    with pytest.raises(RuntimeError, match="before reset"):
        make_policy("oracle-obs").act(np.zeros((2, 3), np.float32), 0.0)
