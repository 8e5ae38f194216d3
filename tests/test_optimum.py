"""The best lap (flexilc optimum, issue 10 item 3): the NLP solution checked independently.

Coarse grids (40-60 intervals) keep each solve near a second. Every check integrates the
optimal controls again, independently of the NLP (scipy's solve_ivp on eq. (27) written out
here), and holds the result to the constraints with a tolerance for the NLP's own
discretisation error (RK4, 2 steps an interval) stated at each assertion.
"""

from __future__ import annotations

import json
import math
import sys

import numpy as np
import pytest

pytest.importorskip("casadi", reason="the optimal lap needs the optional extra flexilc[optimal]")

from scipy.integrate import solve_ivp  # noqa: E402

from flexilc.cases.awe import (  # noqa: E402
    AWEParameters,
    ParametricPolar,
    TabulatedPolar,
    build_awe_case,
    energy_augmentation_ratio,
    lap_metrics,
    run_awe,
)
from flexilc.cases.awe.optimal_model import (  # noqa: E402
    DegenerateOptimumWarning,
    awe_optimal_problem,
    casadi_polar,
    lap_guess,
)
from flexilc.core import (  # noqa: E402
    BoundaryBox,
    ConfigurationError,
    FlexILCError,
    LapGuess,
    NodeTube,
    OptimalLapProblem,
    OptimalRateConstraint,
    SplinePath,
    casadi_path,
    require_casadi,
    solve_optimal_lap,
    track_path_positions,
)
from flexilc.optimum import best_lap, write_optimum  # noqa: E402


def _fly(params: AWEParameters, solution, dense: int = 0):
    """Eq. (27) with u = psi + tau_psi omega_k, integrated by solve_ivp interval by interval
    (rtol 1e-10), independent of the NLP's RK4: the states at the nodes, and with ``dense``
    also ``dense`` samples inside each interval (solve_ivp's dense output)."""
    polar = ParametricPolar(params.vmax_mps, params.polar_a, params.polar_k)

    def f(_t, x, omega):
        v, psi = x[2], x[3]
        u = psi + params.tau_psi_s * omega  # the heading set-point of eq. (27)
        return [v * math.cos(psi), v * math.sin(psi),
                (float(polar.speed(psi)) - v) / params.tau_v_s, (u - psi) / params.tau_psi_s]

    x = solution.state[0].copy()
    nodes, samples = [x], [x]
    for k, omega in enumerate(solution.control[:, 0]):
        t0, t1 = solution.time[k], solution.time[k + 1]
        sol = solve_ivp(f, (t0, t1), x, args=(omega,), rtol=1e-10, atol=1e-10,
                        dense_output=bool(dense))
        x = sol.y[:, -1]
        nodes.append(x)
        if dense:
            samples.extend(sol.sol(np.linspace(t0, t1, dense + 1)[1:]).T)
    return (np.asarray(nodes), np.asarray(samples)) if dense else np.asarray(nodes)


def _solve(params, mode, n=60, objective="ear"):
    case = build_awe_case(params)
    problem = awe_optimal_problem(case, mode, objective, n)
    lap1 = case.simulator.simulate_lap(case.initial_state, case.initial_reference)
    guess = lap_guess(problem, case, lap1.time, lap1.state, lap1.input, lap1.path_position)
    return case, problem, solve_optimal_lap(problem, guess), lap1


def _box_violation(case, states_at_waypoints):
    p = case.params
    excess = np.abs(states_at_waypoints[:, :2] - case.waypoint_centers) - [p.tol_x_m, p.tol_y_m]
    return float(excess.max())


def test_core_minimum_time_matches_bang_bang():
    # a general plant (no kite): the double integrator from rest at 0 to rest at 1 with
    # |a| <= 1 takes exactly 2 s (accelerate 1 s, brake 1 s); with the switch on a node the
    # held controls represent it exactly
    ca = require_casadi()
    x, a = ca.MX.sym("x", 2), ca.MX.sym("a", 1)
    f = ca.Function("f", [x, a], [ca.vertcat(x[1], a[0])])
    problem = OptimalLapProblem(f, 2, 1, [BoundaryBox((0, 1), (1.0, 0.0), (1.0, 0.0))], [1.0],
                                [10], objective="lap_time", start_state=np.zeros(2),
                                input_bounds=(-1.0, 1.0))
    guess = LapGuess(np.zeros((11, 2)), np.zeros((10, 1)), np.array([3.0]))
    result = solve_optimal_lap(problem, guess)
    assert result.success
    assert result.lap_time == pytest.approx(2.0, abs=1e-6)
    np.testing.assert_allclose(result.control[:5, 0], 1.0, atol=1e-5)
    np.testing.assert_allclose(result.control[5:, 0], -1.0, atol=1e-5)


def test_periodic_best_ear_meets_its_constraints_and_beats_lap_1():
    params = AWEParameters()
    case, problem, r, lap1 = _solve(params, "continuous")
    assert r.success, r.status
    nodes = _fly(params, r)
    ends = np.cumsum(problem.intervals)
    # the NLP's RK4 (2 steps of ~0.1 s an interval, turns of ~pi in one interval) against
    # solve_ivp: measured 1.5-2.9 cm at N = 60 (box 1.5 cm, periodicity 2.1 cm), so 5 cm
    assert np.max(np.abs(nodes[:, :2] - r.state[:, :2])) < 0.05
    assert _box_violation(case, r.state[ends]) < 1e-6  # the NLP's own nodes: IPOPT's tol
    assert _box_violation(case, nodes[ends]) < 0.05
    np.testing.assert_allclose(nodes[-1], nodes[0], atol=0.05)  # periodic, same tolerance
    ear1 = energy_augmentation_ratio(lap1.time, lap1.state[:, 2], params.wind_mps)
    assert ear1 == pytest.approx(12.95, abs=0.06)  # MODEL.md: 12.95-13.00
    assert r.objective > ear1 + 5.0  # the issue: 19.40 vs 12.95


def test_corridor_and_turn_rate_hold_along_the_lap():
    # 2 m and 2 rad/s: both bind (a 5 m corridor does not, with the cap)
    params = AWEParameters(corridor_m=2.0, turn_rate_max_rad_s=2.0)
    case, problem, r, _ = _solve(params, "continuous")
    assert r.success, r.status
    # the turn rate is the control: |u - psi| / tau_psi = |omega| at every instant
    assert np.max(np.abs(r.control)) <= 2.0 + 1e-6

    def offsets(states):
        sigma = track_path_positions(case.path, states[:, :2], 0.0, window=0.05)
        p, dp = case.path.evaluate(sigma), case.path.evaluate(sigma, 1)
        normal = np.column_stack([-dp[:, 1], dp[:, 0]]) / np.linalg.norm(dp, axis=1)[:, None]
        return np.abs(np.sum((states[:, :2] - p) * normal, axis=1))

    assert offsets(r.state).max() == pytest.approx(2.0, abs=1e-5)  # binds, IPOPT's tol
    nodes, samples = _fly(params, r, dense=10)
    # capped turns are smooth, so the NLP's RK4 is accurate (measured 2e-5 m at the nodes);
    # the corridor is imposed at the nodes only, and between them (0.2 s, 2 m of flight
    # apart) the lap bulges out by 3.8 mm (measured): 1e-4 m and 1 cm
    assert offsets(nodes).max() <= 2.0 + 1e-4
    assert offsets(samples).max() <= 2.0 + 0.01
    np.testing.assert_allclose(nodes[-1], nodes[0], atol=1e-4)  # periodic


def test_discrete_start_end_and_heading_window():
    params = AWEParameters()
    case, problem, r, _ = _solve(params, "discrete")
    assert r.success, r.status
    np.testing.assert_array_equal(r.state[0], case.initial_state)
    window = math.radians(params.final_heading_tol_deg)
    assert abs(r.state[-1, 3] - case.final_heading) <= window + 1e-6
    nodes = _fly(params, r)
    assert _box_violation(case, nodes[np.cumsum(problem.intervals)]) < 0.05


@pytest.mark.parametrize("mode, constraints", [
    ("discrete", {}),
    ("continuous", {"corridor_m": 5.0, "turn_rate_max_rad_s": 2.0, "objective": "ear"}),
])
def test_bound_orders_lap_1_and_a_short_learned_run(mode, constraints):
    # the learned run flies under the same constraints (the LP's rows, branch lp)
    params = AWEParameters(**constraints)
    result = best_lap(params, mode, n_intervals=40, replay=True)
    _, run = run_awe(params, laps=4, mode=mode)
    case = build_awe_case(params)
    ears = [lap_metrics(case, lap).ear for lap in run.laps]
    grid_error = abs(result.ear_at_2n - result.ear)
    assert result.ear >= max(ears) - grid_error
    assert result.ear >= ears[0]
    assert result.ear_at_2n >= result.ear - 0.05  # the finer grid is no worse (local optima)
    # the replay flies the optimal lap: within a few cm of it, nearly its EAR. The optimal
    # lap passes its boxes on their edges, so a replay millimetres off is counted outside a
    # box (the capped lap: 4 misses of ~8 mm at N = 200): its worst pass within 3 cm
    replay = result.replay
    assert replay["worst_box_excess_m"] < 0.03
    if not constraints:
        assert replay["box_misses"] == 0
    assert replay["max_distance_from_optimal_m"] < 0.25
    assert replay["ear"] == pytest.approx(result.ear, rel=0.02)


def test_objectives_lap_time_and_speed_sum():
    params = AWEParameters()
    kw = dict(n_intervals=40, refine=False, replay=False)
    fast = best_lap(params, "continuous", "lap_time", **kw)
    best = best_lap(params, "continuous", "ear", **kw)
    speed = best_lap(params, "continuous", "speed_sum", **kw)
    assert fast.solution.success and best.solution.success and speed.solution.success
    # each lap is feasible for the others' problems: the fastest lap is the shortest, the
    # best-EAR lap has the highest EAR (the best-EAR lap is one of the starts of the others)
    assert fast.lap_time_s <= best.lap_time_s + 1e-6
    assert best.ear >= fast.ear - 1e-6 and best.ear >= speed.ear - 1e-6
    assert 5.0 < speed.objective_value <= 10.0 + 1e-6  # a mean speed, at most vmax


def test_turn_rate_without_corridor_warns_degenerate():
    case = build_awe_case(AWEParameters(turn_rate_max_rad_s=2.0))
    with pytest.warns(DegenerateOptimumWarning, match="corridor"):
        awe_optimal_problem(case, "continuous", "ear", 40)


def test_tabulated_polar_and_spline_path_in_casadi(tmp_path):
    heading = np.arange(0, 360, 15.0)
    speed = 10 * (1 - 0.4 * np.sin(np.radians(heading)) ** 2)
    polar = TabulatedPolar(heading, speed)
    f = casadi_polar(polar)
    psi = np.array([-7.0, -1.0, 0.3, 2.0, 6.2, 9.0])
    got = np.array([float(f(p)) for p in psi])
    # a cubic B-spline through the table's 0.25-deg resampling: 1e-6 m/s measured
    np.testing.assert_allclose(got, polar.speed(psi), atol=1e-4)
    path = SplinePath(build_awe_case().path.sample(64))
    g = casadi_path(path)
    for sigma in (-0.2, 0.1, 0.5, 0.97, 1.3):
        p, dp = g(sigma)
        np.testing.assert_allclose(np.asarray(p).ravel(), path.evaluate(sigma), atol=1e-4)
        np.testing.assert_allclose(np.asarray(dp).ravel(), path.evaluate(sigma, 1), rtol=1e-3,
                                   atol=1e-2)


def test_missing_casadi_gives_the_extra(monkeypatch):
    monkeypatch.setitem(sys.modules, "casadi", None)  # import casadi now raises ImportError
    with pytest.raises(FlexILCError, match=r"pip install 'flexilc\[optimal\]'"):
        require_casadi()
    with pytest.raises(FlexILCError, match="optimal"):
        best_lap(AWEParameters(), "discrete", n_intervals=40)
    from flexilc.cli import main

    assert main(["optimum", "--intervals", "40", "--out", "/nonexistent/never"]) == 2


@pytest.mark.parametrize("kwargs, match", [
    ({"mode": "sideways"}, "mode"),
    ({"objective": "fastest"}, "objective"),
    ({"n_intervals": 4}, "intervals"),
])
def test_bad_input_is_named(kwargs, match):
    case = build_awe_case()
    args = {"mode": "discrete", "objective": "ear", "n_intervals": 40} | kwargs
    with pytest.raises(ConfigurationError, match=match):
        awe_optimal_problem(case, **args)


def test_bad_init_folder_and_problem_are_named(tmp_path):
    with pytest.raises(ConfigurationError, match="trajectories.csv"):
        best_lap(AWEParameters(), "discrete", n_intervals=40, init=tmp_path)
    with pytest.raises(ConfigurationError, match="one boundary box"):
        OptimalLapProblem(None, 2, 1, [], [1.0], [10])


def test_cli_writes_optimum_files_from_a_run(tmp_path):
    from flexilc.cli import main

    run = tmp_path / "run"
    assert main(["run", "--laps", "2", "--quiet", "--out", str(run)]) == 0
    out = tmp_path / "opt"
    code = main(["optimum", "--set", 'ilc.objective="ear"', "--intervals", "40", "--init",
                 str(run), "--out", str(out)])
    assert code == 0
    data = json.loads((out / "optimum.json").read_text())
    for key in ("objective", "ear", "lap_time_s", "ipopt_status", "iterations", "solve_s",
                "grid_n", "constraints", "ear_at_2n", "replay", "ear_from_nominal_init",
                "ear_from_run_init"):
        assert key in data
    assert data["objective"] == "ear" and data["grid_n"] == 40
    assert data["ear_from_run_init"] is not None
    assert data["ear"] == max(data["ear_from_nominal_init"], data["ear_from_run_init"]) or \
        data["init"] in ("nominal", "run")
    assert (out / "optimum.png").stat().st_size > 10_000


def test_speed_floor_and_corridor_over_part_of_the_lap():
    # a floor above the unconstrained lap's slowest node (at N = 40: below 9.5 m/s in its
    # turns) binds
    case, _, r, _ = _solve(AWEParameters(speed_min_mps=9.5), "continuous", 40)
    assert r.success and r.state[:-1, 2].min() >= 9.5 - 1e-6
    _, _, free, _ = _solve(AWEParameters(), "continuous", 40)
    assert r.objective < free.objective  # the floor costs EAR
    # a 2 m corridor over s in [0.25, 0.75] only: the nodes in that range keep it, the EAR
    # lies between the corridor everywhere and none
    part_params = AWEParameters(corridor_m=2.0, corridor_s=(0.25, 0.75))
    case, _, part, _ = _solve(part_params, "continuous", 40)
    _, _, full, _ = _solve(AWEParameters(corridor_m=2.0), "continuous", 40)
    assert part.success and full.success
    inside = (part.sigma >= 0.25) & (part.sigma <= 0.75)
    p, dp = case.path.evaluate(part.sigma), case.path.evaluate(part.sigma, 1)
    normal = np.column_stack([-dp[:, 1], dp[:, 0]]) / np.linalg.norm(dp, axis=1)[:, None]
    offset = np.abs(np.sum((part.state[:, :2] - p) * normal, axis=1))
    assert offset[inside].max() <= 2.0 + 1e-6
    assert offset[~inside].max() > 2.0  # outside the range the lap leaves the corridor
    assert full.objective - 1e-6 <= part.objective <= free.objective + 1e-6


def test_tabulated_polar_gives_the_parametric_bound(tmp_path):
    heading = np.arange(0, 360, 10.0)
    speed = 10 * (1 - 0.5 * np.sin(np.radians(heading)) ** 2)  # the default polar, tabulated
    table = tmp_path / "polar.csv"
    table.write_text("heading_deg,speed_mps\n" + "".join(
        f"{h:g},{v:.12g}\n" for h, v in zip(heading, speed, strict=True)))
    _, _, tab, _ = _solve(AWEParameters(polar_csv=str(table)), "continuous", 40)
    _, _, par, _ = _solve(AWEParameters(), "continuous", 40)
    assert tab.success
    # the spline through 36 rows matches the formula to ~1e-3 m/s
    assert tab.objective == pytest.approx(par.objective, abs=0.02)


def test_casadi_models_match_the_plant_kernel():
    # eq. (27) in CasADi (held set-point, and set-point psi + tau_psi omega) against the
    # compiled plant the simulator flies, at random states: the same numbers to rounding
    from flexilc.cases.awe.optimal_model import awe_casadi_dynamics, awe_turn_rate_dynamics

    case = build_awe_case(AWEParameters(polar_k=0.3))
    f_u = awe_casadi_dynamics(case.polar, 1.0, 0.1)
    f_w = awe_turn_rate_dynamics(case.polar, 1.0, 0.1)
    rng = np.random.default_rng(1)
    for _ in range(20):
        x = rng.normal(size=4) * [10, 5, 3, 3] + [0, 0, 8, 0]
        u = rng.normal(size=1) * 3
        expected = case.plant.dynamics(x, u)
        np.testing.assert_allclose(np.asarray(f_u(x, u)).ravel(), expected, rtol=1e-12,
                                   atol=1e-12)
        omega = (u - x[3]) / 0.1
        np.testing.assert_allclose(np.asarray(f_w(x, omega)).ravel(), expected, rtol=1e-12,
                                   atol=1e-12)


def test_periodic_heading_turns_once_on_the_ellipse():
    # eq. (28) as printed: the heading turns by 2 pi a lap, so the periodic lap's heading
    # ends 2 pi from where it started (on the figure-8: 0, tested above)
    case, problem, r, _ = _solve(AWEParameters(path_kind="ellipse"), "continuous", 40)
    assert r.success
    assert r.state[-1, 3] - r.state[0, 3] == pytest.approx(2 * math.pi, abs=1e-8)
    np.testing.assert_allclose(r.state[-1, :3], r.state[0, :3], atol=1e-8)


def test_core_rate_rows_hold_between_interval_starts():
    # the double integrator of the bang-bang test with its control's rate bounded by 2 /s:
    # the switch from +1 to -1 now takes 1 s, and every step between interval starts (free
    # lengths h_k) stays within 2 h_k. In continuous time the fastest lap holds +1 for t1,
    # ramps to -1 over 1 s and holds -1 for t1, with half the distance covered by the ramp's
    # middle: t1^2 / 2 + t1 / 2 + 1 / 12 = 1 / 2, so T = 2 t1 + 1 = 2.0817 s
    ca = require_casadi()
    x, a = ca.MX.sym("x", 2), ca.MX.sym("a", 1)
    f = ca.Function("f", [x, a], [ca.vertcat(x[1], a[0])])
    rate = OptimalRateConstraint(ca.Function("a", [x, a], [a[0]]), 2.0, "jerk")
    problem = OptimalLapProblem(f, 2, 1, [BoundaryBox((0, 1), (1.0, 0.0), (1.0, 0.0))], [1.0],
                                [20], objective="lap_time", start_state=np.zeros(2),
                                input_bounds=(-1.0, 1.0), rate_constraints=(rate,))
    guess = LapGuess(np.zeros((21, 2)), np.zeros((20, 1)), np.array([3.0]))
    result = solve_optimal_lap(problem, guess)
    assert result.success, result.status
    h = np.diff(result.time)
    steps = np.abs(np.diff(result.control[:, 0]))
    assert np.all(steps <= 2.0 * h[:-1] + 1e-7)  # IPOPT's tolerance
    assert steps.max() == pytest.approx(2.0 * h[0], rel=1e-4)  # it binds
    t1 = (-1.0 + math.sqrt(1.0 + 10.0 / 3.0)) / 2.0
    # held controls on 20 intervals approximate the ramp: measured 2.0830 against 2.0817
    assert result.lap_time == pytest.approx(2.0 * t1 + 1.0, abs=0.01)
    with pytest.raises(ConfigurationError, match="max_rate"):
        OptimalRateConstraint(rate.function, 0.0, "jerk")


def test_heading_rate_row_holds_in_the_optimal_lap():
    # the saturation of the robustness table's moderate actuator, |u - psi| <= 12 deg
    # (2.09 rad/s over tau_psi = 0.1 s), with a 5 m corridor and a set-point rate of 60
    # deg/s: a steady turn at the cap moves the set-point at the turn rate, so at 120 deg/s
    # (= 2.09 rad/s) the row binds only on reversals shorter than tau_psi, finer than this
    # coarse grid (~0.2 s an interval)
    rate = math.radians(60.0)
    capped = dict(corridor_m=5.0, turn_rate_max_rad_s=math.radians(12.0) / 0.1)
    params = AWEParameters(**capped, heading_rate_max_deg_s=60.0)
    case, problem, r, _ = _solve(params, "continuous", n=40)
    assert r.success, r.status
    assert len(problem.rate_constraints) == 1
    # the set-point u_k = psi_k + tau_psi omega_k at each interval start, recomputed here
    u = r.state[:-1, 3] + params.tau_psi_s * r.control[:, 0]
    u_wrap = r.state[-1, 3] + params.tau_psi_s * r.control[0, 0]  # the next lap's first
    steps = np.abs(np.diff(np.append(u, u_wrap)))
    h = np.diff(r.time)
    assert np.all(steps <= rate * h + 1e-6)  # IPOPT's tolerance
    assert np.max(steps / h) > 0.99 * rate  # the row binds
    # within an interval the set-point moves at omega: bounded by the rate too
    assert np.max(np.abs(r.control)) <= rate + 1e-6
    # without the row the same problem's optimum moves the set-point faster: the row is
    # what holds it
    _, _, free, _ = _solve(AWEParameters(**capped), "continuous", n=40)
    assert free.success, free.status
    u_free = free.state[:-1, 3] + params.tau_psi_s * free.control[:, 0]
    assert np.max(np.abs(np.diff(u_free)) / np.diff(free.time)[:-1]) > 1.5 * rate
    assert r.objective <= free.objective + 1e-6
    nodes = _fly(params, r)  # the NLP's RK4 against solve_ivp, as the capped test: 1e-4 m
    np.testing.assert_allclose(nodes[:, :2], r.state[:, :2], atol=1e-3)


def test_core_node_tube_bounds_every_node_about_its_own_centre():
    # the bang-bang double integrator with its speed held in a tube of radius 0.5 about 0
    # at every node: accelerate 0.5 s to 0.5, cruise 0.75 m (1.5 s), brake 0.5 s, so the
    # fastest lap takes exactly 2.5 s; on 20 intervals of 0.125 s the switches fall on
    # nodes, so the held controls represent it exactly
    ca = require_casadi()
    x, a = ca.MX.sym("x", 2), ca.MX.sym("a", 1)
    f = ca.Function("f", [x, a], [ca.vertcat(x[1], a[0])])
    tube = NodeTube(np.zeros((21, 1)), (1,), 0.5, "speed")
    problem = OptimalLapProblem(f, 2, 1, [BoundaryBox((0, 1), (1.0, 0.0), (1.0, 0.0))], [1.0],
                                [20], objective="lap_time", start_state=np.zeros(2),
                                input_bounds=(-1.0, 1.0), tubes=(tube,))
    guess = LapGuess(np.zeros((21, 2)), np.zeros((20, 1)), np.array([3.0]))
    result = solve_optimal_lap(problem, guess)
    assert result.success, result.status
    assert result.lap_time == pytest.approx(2.5, abs=1e-5)
    assert np.all(np.abs(result.state[:, 1]) <= 0.5 + 1e-7)  # IPOPT's tolerance
    # a centre per node: the tube about a lap (positions 2-D, Euclidean) moves with it
    centre = np.column_stack([np.linspace(0.0, 1.0, 21), np.full(21, 0.25)])
    moved = NodeTube(centre, (0, 1), 0.3, "lap")
    problem = OptimalLapProblem(f, 2, 1, [BoundaryBox((0, 1), (1.0, 0.0), (1.0, 0.0))], [1.0],
                                [20], objective="lap_time", start_state=np.zeros(2),
                                input_bounds=(-1.0, 1.0), tubes=(moved,))
    result = solve_optimal_lap(problem, guess)
    assert result.success, result.status
    distance = np.linalg.norm(result.state - centre, axis=1)
    assert np.all(distance <= 0.3 + 1e-7)
    assert distance.max() == pytest.approx(0.3, abs=1e-6)  # it binds: 2 s needs v = 1
    assert result.lap_time > 2.0 + 1e-3
    with pytest.raises(ConfigurationError, match="radius"):
        NodeTube(centre, (0, 1), 0.0)
    with pytest.raises(ConfigurationError, match="centre"):
        NodeTube(centre, (0,), 0.3)
    with pytest.raises(ConfigurationError, match="nodes"):
        solve_optimal_lap(OptimalLapProblem(
            f, 2, 1, [BoundaryBox((0, 1), (1.0, 0.0), (1.0, 0.0))], [1.0], [10],
            objective="lap_time", start_state=np.zeros(2), input_bounds=(-1.0, 1.0),
            tubes=(moved,)), LapGuess(np.zeros((11, 2)), np.zeros((10, 1)), np.array([3.0])))


def test_init_from_an_optimum_folder_continues_a_corridor(tmp_path):
    # a corridor continuation: the 2 m corridor's best lap is feasible for a 5 m corridor, so
    # started from it (``--init`` onto an optimum folder) the 5 m bound cannot end below it
    # by more than the two EAR evaluations differ (optimal_lap_ear's replay: < 1e-3 here)
    narrow = best_lap(AWEParameters(corridor_m=2.0), "continuous", n_intervals=40,
                      refine=False)
    write_optimum(tmp_path / "c2", narrow)
    wide = best_lap(AWEParameters(corridor_m=5.0), "continuous", n_intervals=40,
                    init=tmp_path / "c2", refine=False, replay=False)
    assert wide.ear_from_run_init is not None
    assert wide.ear_from_run_init >= narrow.ear - 1e-3
    assert wide.ear >= narrow.ear - 1e-3


def test_bad_optimum_folder_is_named(tmp_path):
    (tmp_path / "optimum_lap.csv").write_text("t_s,rx_m\n0,1\n")
    with pytest.raises(ConfigurationError, match="optimum_lap.csv"):
        best_lap(AWEParameters(), "continuous", n_intervals=40, init=tmp_path,
                 refine=False, replay=False)
