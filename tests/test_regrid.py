"""The re-gridded next reference keeps what the LP kept (path_parameterization 'previous').

A kinematic car with steering lag (a user review's plant, through the public API only): its
LP's prediction lies up to ~0.6 path steps off its grid along the path, and its steering
ramps in the last steps, where interpolating ``u^k + du`` over that shift (and past
``phi_N < 1``) handed on a feedforward 0.13 rad from ``u^k + du`` against a 0.01 rad limit,
above the input bound, and a terminal state outside the LP's window.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from flexilc import (
    ClosedLoopSimulator,
    EconomicProblem,
    FlexibleTimeILC,
    ILCSettings,
    LinearObjective,
    Plant,
    Reference,
    SplinePath,
    run_laps,
    terminal_window,
    waypoint_box,
)

L, TAU_D, TAU_V, C = 1.0, 0.15, 0.5, 0.02
POINTS = np.array([[0, -6], [8, -6], [12, -2], [10, 4], [3, 6], [-4, 5], [-10, 2], [-10, -4]],
                  dtype=float)
V0 = 3.0
U_LOWER, U_UPPER = np.array([0.5, -0.5]), np.array([5.0, 0.5])


def car(x, u):
    """x = [px, py, v, theta, delta], u = [v_sp, delta_cmd]."""
    x, u = np.asarray(x), np.asarray(u)
    v, th, d = x[..., 2], x[..., 3], x[..., 4]
    kap = np.tan(d) / L
    return np.stack([v * np.cos(th), v * np.sin(th),
                     (u[..., 0] - v) / TAU_V - C * (v * v * kap) ** 2,
                     v * kap, (u[..., 1] - d) / TAU_D], axis=-1)


def feedback(x, s, path):
    p, d1 = path.evaluate(s), path.evaluate(s, 1)
    lat = (d1[0] * (x[1] - p[1]) - d1[1] * (x[0] - p[0])) / math.hypot(d1[0], d1[1])
    heading = (x[3] - math.atan2(d1[1], d1[0]) + math.pi) % (2 * math.pi) - math.pi
    return np.array([0.0, -0.1 * lat - 0.6 * heading])


def build(du_limit=(0.1, 0.01), window=None, parameterization="previous",
          upper=U_UPPER):
    plant = Plant(dynamics=car, n_states=5, n_inputs=2, position_indices=(0, 1),
                  angle_states=(3,))
    path = SplinePath(POINTS)

    def curvature(s):
        d1, d2 = path.evaluate(s, 1), path.evaluate(s, 2)
        return ((d1[..., 0] * d2[..., 1] - d1[..., 1] * d2[..., 0])
                / np.linalg.norm(d1, axis=-1) ** 3)

    wps = (0.25, 0.5, 0.75, 1.0)
    cons = [waypoint_box(s, c, 0.28, (0, 1), name=f"wp{s}")
            for s, c in zip(wps, path.evaluate(np.asarray(wps)), strict=True)]
    p0 = path.evaluate(0.0)
    x0 = np.array([p0[0], p0[1], V0, float(path.tangent_heading(0.0)),
                   math.atan(L * float(curvature(0.0)))])
    if window is not None:  # on the unwrapped heading at s = 1
        cons.append(terminal_window(3, x0[3] + 2 * math.pi - window,
                                    x0[3] + 2 * math.pi + window))
    problem = EconomicProblem(LinearObjective(np.array([0, 0, 1.0, 0, 0])), cons,
                              du_limit=np.asarray(du_limit), input_upper=upper,
                              input_lower=U_LOWER)
    # the re-grid alone: the grid's respacing (on by default, docs/long_runs.md) then moves
    # the car's nodes along the path at lap 5 of 6, after which u^(k+1) and u^k at one step
    # index lie at different path positions (respacing interpolates both alike: within the
    # limit at the same position, tests/test_long_runs.py)
    ilc = FlexibleTimeILC(plant, problem, ILCSettings(path_parameterization=parameterization,
                                                      path_respacing_ratio=0.0),
                          feedback=feedback)
    sim = ClosedLoopSimulator(plant, feedback, dt=0.01, max_path_distance=3.0)

    def u0(s):
        s = np.asarray(s, float)
        return np.stack([np.full(s.shape, V0), np.arctan(L * curvature(s))], axis=-1)

    return ilc, sim, Reference(path, ilc.initial_feedforward(u0)), x0


def handed_on(update):
    """The next feedforward on the path steps, and the LP's own u^k + du."""
    return update.reference.feedforward.values, update.input_nominal + update.lp.du


# the re-gridding keeps the bounds by construction (a convex combination of the LP's
# values, then a clip into its window at each step): 1e-12 is rounding on values of ~1
TOL = 1e-12
# and in discrete operation the du limit of u^k itself: the LP's u^k + du is handed on


def test_the_car_hands_on_a_feedforward_within_the_du_limit_and_the_input_bounds():
    # a steering limit of 0.05 rad: by lap 6 the old re-gridding handed on a steering
    # 0.060 rad further from u^k than the limit allowed
    ilc, sim, ref, x0 = build(du_limit=(0.1, 0.05))
    res = run_laps(sim, ilc, ref, x0, 6, "discrete")
    assert res.error is None, res.error
    for lap in res.laps:
        up = lap.update
        ff, lp_input = handed_on(up)
        assert up.parameterization == "previous"
        assert np.all(np.abs(lp_input - up.input_nominal) <= up.du_limit + 1e-9)  # the LP's
        # the handed-on one: within the LP's limit of the applied input u^k too
        assert np.all(np.abs(ff - up.input_nominal) <= up.du_limit + TOL), \
            np.max(np.abs(ff - up.input_nominal) - up.du_limit)
        assert np.all(ff <= U_UPPER + TOL) and np.all(ff >= U_LOWER - TOL)


def test_the_car_keeps_its_terminal_window_in_the_handed_on_prediction():
    # the window on the unwrapped heading at s = 1 binds from the first update on
    ilc, sim, ref, x0 = build(window=0.05)
    res = run_laps(sim, ilc, ref, x0, 3, "discrete")
    assert res.error is None, res.error
    centre = x0[3] + 2 * math.pi
    for lap in res.laps:
        up = lap.update
        assert up.parameterization == "previous", up.regrid_fallback
        lp_end = (up.state_nominal + up.lp.dx)[-1, 3]
        # the LP's row, and the next reference's end is the LP's (dx_N is kept)
        assert abs(lp_end - centre) <= 0.05 + 1e-7
        assert up.state_predicted[-1, 3] == pytest.approx(lp_end, abs=TOL)


def test_a_prediction_shifted_along_the_path_keeps_the_limits_where_the_input_ramps():
    # the defect at its smallest: predicted positions 0.6 path steps behind their nodes
    # (phi = s - 0.6 ds) and a steering input that ramps to its bound in the last steps.
    # Interpolating u^k + du over the shift moved it by 0.6 of a step's rise (0.06 rad
    # against a du of 0.01) and extrapolated past s = 1 to 0.557 > 0.5
    ilc, sim, ref, x0 = build()
    lap = sim.simulate_lap(x0, ref)
    up = ilc.update(lap, ref, x0)
    s, ds = up.s_nodes, ilc.settings.ds
    u_base = up.input_nominal.copy()
    u_base[-4:, 1] = [0.2, 0.3, 0.4, 0.495]
    du = np.zeros_like(u_base)
    du[-4:, 1] = [0.01, 0.01, 0.01, 0.005]  # the last step at the bound 0.5
    ilc._regrid_base = (u_base, *ilc._input_window(u_base, None), up.state_nominal, True)
    predicted = up.state_nominal.copy()
    predicted[:, :2] = ref.path.evaluate(s - 0.6 * ds)
    on_grid, u_grid = ilc._to_path_coordinates(ref.path, predicted, u_base + du)
    assert np.all(np.abs(u_grid - u_base) <= np.abs(du).max(axis=0) + TOL)
    assert u_grid[:, 1].max() <= U_UPPER[1] + TOL
    # the base is kept where the LP changed nothing, and the end node keeps dx_N
    assert np.array_equal(u_grid[:-5, 0], u_base[:-5, 0])
    assert on_grid[-1, 2:] == pytest.approx(predicted[-1, 2:], abs=TOL)


def test_a_regrid_that_breaks_a_window_the_lp_kept_falls_back_and_says_so():
    # continuous operation (the next lap starts where this one ended, 0.1 m along the
    # path): the open-loop start deviation shifts the lap along the path, and the values
    # move with it. A cap on the speed at mid-lap (a region row on a non-position state):
    # the LP puts that node at the cap and its neighbours above it, so the moved node
    # (between neighbours) lies above the cap: the prediction's own parameterisation is
    # handed on instead
    from flexilc.core import RegionConstraint
    ilc, sim, ref, x0 = build()
    lap = sim.simulate_lap(x0, ref)
    start = x0.copy()
    start[:2] += 0.1 * np.array([1.0, 0.0])  # the path runs along +x at s = 0
    cap = RegionConstraint(0.5, (2,), (-np.inf,), (3.05,), name="v cap")
    problem = ilc.problem
    capped = EconomicProblem(problem.objective, [*problem.constraints, cap],
                             du_limit=problem.du_limit, input_upper=U_UPPER,
                             input_lower=U_LOWER)
    ilc = FlexibleTimeILC(ilc.plant, capped, ilc.settings, feedback=feedback)
    up = ilc.update(lap, ref, start, end_starts_next=True)
    q = int(round(0.5 / ilc.settings.ds))
    lp_state = up.state_nominal + up.lp.dx
    assert lp_state[q, 2] <= 3.05 + 1e-7 < lp_state[q + 1, 2]  # the cap binds
    assert up.parameterization == "predicted" and ilc.regrid_fallbacks == 1
    assert "v cap" in up.regrid_fallback and "state 2" in up.regrid_fallback
    np.testing.assert_array_equal(up.state_predicted, lp_state)
    np.testing.assert_array_equal(up.reference.feedforward.values, up.input_nominal + up.lp.du)
    # discrete operation: no shift, the LP's values are handed on and the cap holds
    ilc = FlexibleTimeILC(ilc.plant, capped, ilc.settings, feedback=feedback)
    up = ilc.update(lap, ref, x0)
    assert up.parameterization == "previous" and up.state_predicted[q, 2] <= 3.05 + 1e-7


def test_the_awe_default_hands_on_every_feedforward_within_the_du_limit_of_u_k():
    # 25 discrete laps of the paper's case: the old re-gridding moved the feedforward up
    # to 0.072 deg from u^k + du (against a 1 deg limit); now it is u^k + du, and the
    # final-heading window's end is the LP's own
    from flexilc.cases.awe import AWEParameters, build_awe_case
    case = build_awe_case(AWEParameters())
    res = run_laps(case.simulator, case.ilc, case.initial_reference, case.initial_state, 25,
                   "discrete")
    assert res.error is None and len(res.laps) == 25
    for lap in res.laps:
        up = lap.update
        ff = up.reference.feedforward.values
        assert up.parameterization == "previous"
        assert np.all(np.abs(ff - up.input_nominal) <= up.du_limit + TOL)
        lp_end = (up.state_nominal + up.lp.dx)[-1]
        assert up.state_predicted[-1, 2:] == pytest.approx(lp_end[2:], abs=TOL)


def test_the_car_keeps_its_feedforward_change_limit():
    # |(u^k + du) - u_ff^k| <= feedforward_change_limit is a row of the LP at every step:
    # the re-gridded feedforward keeps it too (a clip into the LP's window at each step)
    ilc, sim, ref, x0 = build(du_limit=(0.1, 0.05))
    limit = np.array([0.2, 0.04])
    problem = ilc.problem
    limited = EconomicProblem(problem.objective, problem.constraints,
                              du_limit=problem.du_limit, input_upper=U_UPPER,
                              input_lower=U_LOWER, feedforward_change_limit=limit)
    ilc = FlexibleTimeILC(ilc.plant, limited, ilc.settings, feedback=feedback)
    res = run_laps(sim, ilc, ref, x0, 4, "discrete")
    assert res.error is None, res.error
    for lap in res.laps:
        up = lap.update
        flown_ff = lap.reference.feedforward(ilc.s_steps)
        lp_input = up.input_nominal + up.lp.du
        assert np.all(np.abs(lp_input - flown_ff) <= limit + 1e-7)  # the LP's row
        ff = up.reference.feedforward.values
        assert np.all(np.abs(ff - flown_ff) <= limit + TOL), np.max(np.abs(ff - flown_ff) - limit)
        assert np.all(np.abs(ff - up.input_nominal) <= up.du_limit + TOL)
