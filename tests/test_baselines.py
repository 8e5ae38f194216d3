"""The baselines: feedback only, and fixed-time point-to-point ILC (core/fixed_time.py).

The fixed-time model is checked against stepping the discretised model and against the
nonlinear plant integrated open loop; its LP solution against its constraints; a short run
against the waypoints at their fixed arrival times.
"""

import math

import numpy as np
import pytest

from flexilc.cases.awe import build_awe_case, lap_metrics
from flexilc.config import load_config
from flexilc.core import (
    NO_UPDATE,
    ConfigurationError,
    FeedbackOnly,
    FixedTimeILC,
    FixedTimeSimulator,
    TimeReference,
    TimeSchedule,
    lifted_matrix,
    propagate,
    rk4_step,
    run_fixed_time_laps,
    run_laps,
)
from flexilc.runner import run_to_folder


@pytest.fixture(scope="module")
def case():
    return build_awe_case()


@pytest.fixture(scope="module")
def first_lap(case):
    return case.simulator.simulate_lap(case.initial_state, case.initial_reference)


def fixed_time_ilc(case):
    return FixedTimeILC(case.plant, case.ilc.problem, case.ilc.settings.n_steps)


def test_schedule_anchors_the_constraints_at_lap_one_arrival_times(case, first_lap):
    ilc = fixed_time_ilc(case)
    schedule = ilc.fix_schedule(first_lap, first_lap.lap_time)
    N = schedule.n_steps
    assert N == 200 and schedule.duration == first_lap.lap_time
    for s_w in (0.25, 0.5, 0.75):  # node s_w N is reached when lap 1 passed s_w
        arrival = np.interp(s_w, first_lap.path_position, first_lap.time)
        assert schedule.times[round(s_w * N)] == pytest.approx(arrival, abs=1e-12)
    # nearly uniform: T / N within 6 per cent (measured -4.7 % to +5.0 %: lap 1 flies its
    # quarters in 3.52-3.88 s)
    dt = schedule.step_lengths
    assert np.all(np.abs(dt / (schedule.duration / N) - 1) < 0.06)
    assert schedule.sigma(schedule.times[50]) == pytest.approx(0.25)
    with pytest.raises(ConfigurationError, match="increase"):
        TimeSchedule.from_anchors(4, [2, 4], [3.0, 2.0])


def test_time_lifted_model_against_stepping_and_the_nonlinear_plant(case, first_lap):
    ilc = fixed_time_ilc(case)
    schedule = ilc.fix_schedule(first_lap, first_lap.lap_time)
    x_nodes, u_steps, Ad, Bd = ilc.linearize(first_lap)
    N = schedule.n_steps
    rng = np.random.default_rng(3)
    du = rng.uniform(-1, 1, (N, 1)) * math.radians(1.0)
    # the lifted matrix against stepping dx_{q+1} = A_q dx_q + B_q du_q (eq. 15)
    stepped = np.zeros((N + 1, 4))
    for q in range(N):
        stepped[q + 1] = Ad[q] @ stepped[q] + Bd[q] @ du[q]
    np.testing.assert_allclose((lifted_matrix(Ad, Bd) @ du.ravel()).reshape(N, 4), stepped[1:],
                               rtol=1e-12, atol=1e-12)
    # ... and against the plant itself: two open-loop runs with the inputs held over each
    # time step (8 RK4 substeps of < 10 ms a step), eps du apart; their difference / eps is
    # the first-order response G du up to O(eps) and the linearisation point (the ZOH run
    # stays within centimetres of the closed-loop lap it was linearised along)
    eps, sub = 0.05, 8

    def fly(u):
        x = x_nodes[0].copy()
        out = [x]
        for q in range(N):
            h = schedule.step_lengths[q] / sub
            for _ in range(sub):
                x = rk4_step(case.plant.dynamics, x, u[q], h)
            out.append(x)
        return np.array(out)

    response = (fly(u_steps + eps * du) - fly(u_steps)) / eps
    predicted = propagate(Ad, Bd, du)
    error = np.abs(response - predicted).max(axis=0)
    scale = np.abs(predicted).max(axis=0)
    # measured 0.3-0.9 % of each state's largest response; the same model on a uniform grid
    # of T / N, linearised at the nodes, misses by 3-10 %
    assert np.all(error <= 0.015 * scale), (error, scale)


def test_fixed_time_lp_meets_its_constraints(case, first_lap):
    ilc = fixed_time_ilc(case)
    update = ilc.update(first_lap, case.initial_reference, case.initial_state)
    lp, problem = update.lp, case.ilc.problem
    assert lp.success and isinstance(update.reference, TimeReference)
    assert np.all(np.abs(lp.du) <= problem.du_limit + 1e-9)
    N = ilc.n_steps
    for c in problem.constraints:  # boxes and window on the predicted absolute state
        q = round(c.s * N)
        for state, lo, hi in zip(c.states, c.lower, c.upper, strict=True):
            assert lo - 1e-7 <= update.state_predicted[q, state] <= hi + 1e-7
    # the objective: the sum of dv over the time nodes (eq. 29 in time), recomputed
    x_nodes, _, Ad, Bd = ilc.linearize(first_lap)
    dx = propagate(Ad, Bd, lp.du)
    assert lp.objective == pytest.approx(dx[1:, 2].sum(), rel=1e-9)
    assert update.predicted_objective - update.nominal_objective == pytest.approx(
        lp.objective, rel=1e-9)
    assert lp.objective > 0


def test_fixed_time_run_keeps_waypoints_at_their_arrival_times_and_improves(case):
    ilc = fixed_time_ilc(case)
    result = run_fixed_time_laps(case.simulator, ilc, case.initial_reference,
                                 case.initial_state, 6, "discrete")
    assert result.completed and len(result.laps) == 6
    schedule = ilc.schedule
    centers, tol = case.waypoint_centers, np.array([case.params.tol_x_m, case.params.tol_y_m])
    objectives = []
    for lap in result.laps:
        tr = lap.trajectory
        if lap.index > 1:
            assert tr.time[-1] == pytest.approx(schedule.duration, abs=1e-12)
            for s_w, c in zip(case.params.waypoints, centers, strict=True):
                t_w = schedule.times[round(s_w * schedule.n_steps)]
                at = np.array([np.interp(t_w, tr.time, tr.state[:, k]) for k in (0, 1)])
                assert np.all(np.abs(at - c) <= tol), (lap.index, s_w, at - c)
        m = lap_metrics(case, lap)
        assert m.waypoints_inside == 4
        objectives.append(lap.update.nominal_objective)
    assert np.all(np.diff(objectives) > 0)
    ears = [lap_metrics(case, lap).ear for lap in result.laps]
    assert ears[-1] > ears[0] + 0.1


def test_fixed_time_lap_compiled_and_python_agree(case):
    slow = build_awe_case(compiled=False)
    ilc = fixed_time_ilc(case)
    lap1 = case.simulator.simulate_lap(case.initial_state, case.initial_reference)
    reference = ilc.update(lap1, case.initial_reference, case.initial_state).reference
    fast = FixedTimeSimulator(case.simulator).simulate_lap(case.initial_state, reference)
    python = FixedTimeSimulator(slow.simulator).simulate_lap(case.initial_state, reference)
    assert fast.lap_time == python.lap_time == ilc.schedule.duration
    np.testing.assert_allclose(python.state, fast.state, atol=1e-9)


def test_continuous_fixed_time_laps_start_where_the_last_ended(case):
    result = run_fixed_time_laps(case.simulator, fixed_time_ilc(case), case.initial_reference,
                                 case.initial_state, 3, "continuous")
    assert result.completed
    for before, after in zip(result.laps, result.laps[1:], strict=False):
        np.testing.assert_array_equal(after.trajectory.state[0], before.trajectory.state[-1])


def test_feedback_only_flies_the_first_reference_every_lap(case):
    result = run_laps(case.simulator, FeedbackOnly(case.ilc), case.initial_reference,
                      case.initial_state, 3, "discrete")
    assert result.completed
    metrics = [lap_metrics(case, lap) for lap in result.laps]
    assert all(lap.reference is case.initial_reference for lap in result.laps)
    assert all(m.lp_status == NO_UPDATE for m in metrics)
    assert metrics[0].ear == metrics[2].ear  # discrete: the same lap again, exactly
    np.testing.assert_array_equal(result.laps[0].trajectory.state, result.laps[2].trajectory.state)


def test_run_method_runs_the_baselines_into_a_folder(tmp_path):
    for method in ("feedback_only", "fixed_time"):
        config = load_config(None, [f"run.method={method}"], laps=3)
        outcome = run_to_folder(config, tmp_path / method)
        assert outcome.summary["laps"] == 3 and outcome.summary["all_waypoints_inside"]
        assert 'method = "' + method + '"' in (tmp_path / method / "config.toml").read_text()
        with pytest.raises(ConfigurationError, match="cannot be resumed"):
            run_to_folder(None, tmp_path / method, how="resume")
    with pytest.raises(ConfigurationError, match=r"run\.method"):
        load_config(None, ["run.method=learn_harder"])
    with pytest.raises(ConfigurationError, match=r"ilc\.objective"):
        load_config(None, ["run.method=fixed_time", "ilc.objective=lap_time"])


def test_fixed_time_keeps_the_corridor_and_turn_rate_rows():
    # the node rows of [constraints] hold in time too: a 0.5 m corridor binds from lap 4
    config = load_config(None, ["constraints.corridor_m=0.5", "constraints.turn_rate_max_rad_s=2"])
    case = build_awe_case(config.params)
    ilc = fixed_time_ilc(case)
    result = run_fixed_time_laps(case.simulator, ilc, case.initial_reference,
                                 case.initial_state, 6, "discrete")
    assert result.completed
    metrics = [lap_metrics(case, lap) for lap in result.laps]
    # 1 cm: the linear prediction misses the flown lap by millimetres (measured 2.5 mm)
    assert all(m.max_nominal_offset_m <= 0.5 + 0.01 for m in metrics)
    assert max(m.max_nominal_offset_m for m in metrics) > 0.49  # it binds
    # the turn-rate row is on the set-point as flown (interpolated, docs/constraints.md):
    # the flown lap exceeds it by what it misses the prediction by (measured 2.013)
    assert all(m.max_turn_rate_rad_s <= 2.0 + 0.05 and m.waypoints_inside == 4
               for m in metrics)


def test_fixed_time_start_deviation_is_used_or_ignored(case, first_lap):
    start = case.initial_state + np.array([0.1, -0.05, 0.0, 0.0])  # next lap starts off
    for use, expected in ((True, start - first_lap.state[0]), (False, np.zeros(4))):
        ilc = FixedTimeILC(case.plant, case.ilc.problem, 200, use_start_deviation=use)
        update = ilc.update(first_lap, case.initial_reference, start)
        np.testing.assert_allclose(update.lp.dx[0], expected, atol=1e-12)


@pytest.mark.parametrize("setting", ["disturbance.noise_position_m=0.01", "ilc.lap_filter_hz=5"])
def test_fixed_time_refuses_what_its_lap_loop_does_not_fly(tmp_path, setting):
    # the fixed-time baseline flies its own time-domain loop: a disturbance or a lap filter
    # would silently be ignored there, so the configuration is refused before any lap
    config = load_config(None, ["run.method=fixed_time", setting], 2, None)
    with pytest.raises(ConfigurationError, match="fixed_time.*disturbance.*lap_filter_hz"):
        run_to_folder(config, tmp_path / "run")
    assert not (tmp_path / "run" / "laps.csv").exists()


def test_fixed_time_loop_checks_its_arguments_as_run_laps_does(case):
    # one check for both lap loops: keep_laps=0 used to keep nothing silently here
    with pytest.raises(ConfigurationError, match="keep_laps must be at least 1"):
        run_fixed_time_laps(case.simulator, fixed_time_ilc(case), case.initial_reference,
                            case.initial_state, 2, keep_laps=0)
    with pytest.raises(ConfigurationError, match="mode must be one of"):
        run_fixed_time_laps(case.simulator, fixed_time_ilc(case), case.initial_reference,
                            case.initial_state, 2, mode="sometimes")


def test_fixed_time_loop_treats_ctrl_c_wrapped_by_a_kernel_as_an_interrupt(case, monkeypatch):
    # numba re-raises Ctrl-C from a compiled kernel as a SystemError whose context is the
    # KeyboardInterrupt: run_laps stops as interrupted, and so must the fixed-time loop
    ilc = fixed_time_ilc(case)
    real_update, calls = ilc.update, []

    def update(*args, **kwargs):
        calls.append(1)
        if len(calls) == 2:
            try:
                raise KeyboardInterrupt
            except KeyboardInterrupt:
                raise SystemError("returned a result with an exception set")  # noqa: B904
        return real_update(*args, **kwargs)

    monkeypatch.setattr(ilc, "update", update)
    result = run_fixed_time_laps(case.simulator, ilc, case.initial_reference,
                                 case.initial_state, 4)
    assert result.interrupted and result.stopped_reason == "interrupted"
    assert [lap.index for lap in result.laps] == [1]
