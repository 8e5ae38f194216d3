"""The unicycle example (examples/unicycle): a non-kite plant learned through the general API.

Measured with the defaults of ``examples/unicycle/main.py`` (6 discrete laps, N = 100,
dt = 0.01 s, speed set-point 2.0 m/s rising by at most 0.2 m/s a lap to the 3.0 m/s cap):

* LP objective per step (mean speed in path position): 1.980, 2.170, 2.358, 2.543, 2.726,
  2.907 m/s; lap time 19.54, 18.21, 17.02, 15.85, 14.86, 14.02 s;
* worst waypoint offset 0.2812 m per axis (LP box 0.28 m = 0.3 m tolerance - 0.02 m margin);
* prediction of update k vs lap k+1 on the path grid, worst over laps 1-5: position
  1.8 mm, speed 3.2 mm/s, heading 2.4 mrad, objective per step 1.2e-3 m/s -- against a lap-to-lap
  change of about 0.28 m at the waypoints, 0.2 m/s in speed and 0.18 m/s in the objective.
"""

from __future__ import annotations

import ast
import dataclasses
import math
import sys
from pathlib import Path as FilePath

import numpy as np
import pytest
from numpy.testing import assert_allclose

sys.path.insert(0, str(FilePath(__file__).resolve().parents[1]))  # repository root

from examples.unicycle import main as unicycle  # noqa: E402
from examples.unicycle.controller import PathFollower, path_curvature  # noqa: E402
from examples.unicycle.model import unicycle_plant  # noqa: E402

import flexilc  # noqa: E402

N_LAPS = 6


@pytest.fixture(scope="module")
def run():
    result, setup = unicycle.run(laps=N_LAPS)
    return result, setup


def test_example_uses_only_the_general_api():
    """Every flexilc import of the example is from ``flexilc`` or ``flexilc.core``."""
    folder = FilePath(unicycle.__file__).parent
    seen = set()
    for source in folder.glob("*.py"):
        for node in ast.walk(ast.parse(source.read_text())):
            if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                names = [node.module]
            elif isinstance(node, ast.Import):
                names = [alias.name for alias in node.names]
            else:
                continue
            for name in names:
                if name.split(".")[0] == "flexilc":
                    seen.add(name)
                    assert name in ("flexilc", "flexilc.core"), (source.name, name)
    assert seen == {"flexilc"}


def test_analytic_jacobians_match_central_differences():
    """The Jacobian kernel against central differences of the dynamics kernel.

    Central differences with h = 1e-6 on values of order 10: truncation ~h^2 |f'''| ~ 1e-11,
    round-off ~eps |f| / h ~ 1e-9; measured worst 2e-9, so atol 1e-6 leaves a wide margin
    while still catching any wrong term (those are O(0.1) or larger).
    """
    plant = unicycle_plant()
    assert plant.compiled is not None and plant.compiled.jacobians is not None
    rng = np.random.default_rng(1)
    x = np.column_stack([rng.normal(size=20), rng.normal(size=20),
                         rng.uniform(0.5, 4.0, 20), rng.uniform(-7, 7, 20)])
    u = np.column_stack([rng.uniform(0.0, 4.0, 20), rng.uniform(-0.5, 0.5, 20)])
    dfdx, dfdu = plant.evaluate_jacobians(x, u)
    h = 1e-6
    fd_x = np.stack([(plant.dynamics(x + h * e, u) - plant.dynamics(x - h * e, u)) / (2 * h)
                     for e in np.eye(4)], axis=-1)
    fd_u = np.stack([(plant.dynamics(x, u + h * e) - plant.dynamics(x, u - h * e)) / (2 * h)
                     for e in np.eye(2)], axis=-1)
    assert dfdx.shape == (20, 4, 4) and dfdu.shape == (20, 4, 2)
    assert_allclose(dfdx, fd_x, rtol=0, atol=1e-6)
    assert_allclose(dfdu, fd_u, rtol=0, atol=1e-6)


def test_feedback_vanishes_on_the_reference_path(run):
    """On p(s), heading along the tangent (in any branch of 2 pi), u_fb = 0 to round-off."""
    _, setup = run
    follower, path = PathFollower(), setup.path
    for s in np.linspace(0.0, 1.0, 17):
        p = path.evaluate(s)
        theta = float(path.tangent_heading(s))
        for branch in (-2 * math.pi, 0.0, 2 * math.pi):
            u_fb = follower(np.array([p[0], p[1], 2.0, theta + branch]), float(s), path)
            assert_allclose(u_fb, 0.0, atol=1e-12)
    # and it steers back: left of the path (lateral > 0) gives a right turn (kappa_fb < 0)
    s = 0.1
    d1 = path.evaluate(s, 1)
    normal = np.array([-d1[1], d1[0]]) / np.linalg.norm(d1)
    p = path.evaluate(s) + 0.2 * normal
    assert follower(np.array([p[0], p[1], 2.0, float(path.tangent_heading(s))]), s, path)[1] < 0


def test_initial_feedforward_is_the_path_curvature(run):
    _, setup = run
    ff = setup.initial_reference.feedforward
    a, b = setup.settings.semi_axis_x_m, setup.settings.semi_axis_y_m
    # curvature of the ellipse at the ends of its axes: a/b^2 (x ends) and b/a^2 (y ends)
    assert_allclose(path_curvature(setup.path, np.array([0.0, 0.25])), [b / a**2, a / b**2],
                    rtol=1e-12)
    assert ff.values.shape == (setup.ilc.settings.n_steps, 2)
    assert_allclose(ff.values[:, 0], setup.settings.initial_speed_mps)


def test_every_lp_optimal_and_run_complete(run):
    result, _ = run
    assert result.completed, result.error
    assert len(result.laps) == N_LAPS
    assert [lap.update.lp.status for lap in result.laps] == ["Optimal"] * N_LAPS


def test_mean_speed_rises_and_lap_time_falls(run):
    result, setup = run
    n_steps = setup.ilc.settings.n_steps
    objective = np.array([lap.update.nominal_objective / n_steps for lap in result.laps])
    lap_time = np.array([lap.trajectory.lap_time for lap in result.laps])
    assert np.all(np.diff(objective) > 0), objective
    assert np.all(np.diff(lap_time) < 0), lap_time
    # substantial: measured +0.93 m/s (1.98 -> 2.91) and -5.5 s (19.5 -> 14.0)
    assert objective[-1] - objective[0] > 0.8
    assert lap_time[0] - lap_time[-1] > 4.0
    # the time-averaged speed of the laps agrees
    table = unicycle.lap_table(result, setup)
    assert np.all(np.diff([row["mean_speed_mps"] for row in table]) > 0)


def test_speed_set_point_saturates_at_its_absolute_bound(run):
    result, setup = run
    v_max = setup.settings.v_max_mps
    for lap in result.laps:
        v_sp = lap.update.reference.feedforward.values[:, 0]
        assert np.all(v_sp <= v_max + 1e-9)
    # 2.0 m/s + 5 updates of at most 0.2 m/s reach the 3.0 m/s cap for the last lap
    assert_allclose(result.laps[-2].update.reference.feedforward.values[:, 0], v_max, atol=1e-9)
    assert_allclose(result.laps[-1].update.reference.feedforward.values[:, 0], v_max, atol=1e-9)


def test_every_lap_passes_every_waypoint_box(run):
    """The position where the lap crosses s_w lies inside the nominal box (+-0.3 m).

    The LP aims at the box shrunk by the 0.02 m margin; measured worst 0.2812 m.
    """
    result, setup = run
    tol = setup.settings.tolerance_m
    for lap in result.laps:
        at_waypoints = unicycle.waypoint_positions(lap, setup.settings.waypoints)
        offset = np.abs(at_waypoints - setup.waypoint_centers)
        assert np.all(offset <= tol), (lap.index, offset)
    # the LP does use the boxes: after the first update the waypoints sit near their edges
    last = unicycle.waypoint_positions(result.laps[-1], setup.settings.waypoints)
    assert np.max(np.abs(last - setup.waypoint_centers)) > 0.25


def test_linear_prediction_matches_the_next_lap(run):
    """``state_predicted`` of update k against ``state_nominal`` of update k + 1.

    Tolerances (about 3x the measured worst, see the module docstring): 5 mm in position,
    0.01 m/s in speed, 0.01 rad in heading, 5e-3 m/s in the objective per step. Each is
    well under 5 % of what the update changes from lap to lap, so a prediction that
    ignored the update (dx = 0) would fail.
    """
    result, setup = run
    n_steps = setup.ilc.settings.n_steps
    for before, after in zip(result.laps[:-1], result.laps[1:], strict=True):
        predicted = before.update.state_predicted
        flown = after.update.state_nominal
        assert_allclose(predicted[:, :2], flown[:, :2], rtol=0, atol=5e-3)
        assert_allclose(predicted[:, 2], flown[:, 2], rtol=0, atol=1e-2)
        assert_allclose(predicted[:, 3], flown[:, 3], rtol=0, atol=1e-2)
        assert_allclose(before.update.predicted_objective / n_steps,
                        after.update.nominal_objective / n_steps, rtol=0, atol=5e-3)
        # and the change itself was not small
        assert np.max(np.abs(predicted[:, 2] - before.update.state_nominal[:, 2])) > 0.1


def test_main_prints_a_lap_table(capsys):
    assert unicycle.main(["2"]) == 0
    out = capsys.readouterr().out
    assert "Optimal" in out and len(out.strip().splitlines()) >= 3



def test_continuous_operation_learns():
    """Continuous laps (each starts where the last ended; dx_0 through the closed loop, see
    ``build``): objective up and lap time down every lap, every box kept."""
    result, setup = unicycle.run(laps=4, mode="continuous")
    assert result.completed, result.error
    assert [lap.update.lp.status for lap in result.laps] == ["Optimal"] * 4
    n_steps = setup.ilc.settings.n_steps
    objective = [lap.update.nominal_objective / n_steps for lap in result.laps]
    assert np.all(np.diff(objective) > 0)
    assert np.all(np.diff([lap.trajectory.lap_time for lap in result.laps]) < 0)
    assert [lap.trajectory.n_lead_in for lap in result.laps] == [0, 1, 1, 1]
    for lap in result.laps:
        offset = unicycle.waypoint_positions(lap, setup.settings.waypoints) - setup.waypoint_centers
        assert np.all(np.abs(offset) <= setup.settings.tolerance_m)


def test_angle_states_take_the_start_deviation_on_the_nearest_branch():
    """After a lap the heading is 2 pi higher. The plant declares theta an angle, so the
    literal end state gives the same (optimal) update as that state in the lap's own branch;
    a plant that does not declare it carries the 2 pi into dx_0, which no admissible input
    change can undo (infeasible)."""
    setup = unicycle.build()
    lap1 = setup.simulator.simulate_lap(setup.initial_state, setup.initial_reference)
    end = lap1.state[-1]
    assert end[3] == pytest.approx(setup.initial_state[3] + 2 * math.pi, abs=0.01)
    same_branch = end - np.array([0.0, 0.0, 0.0, 2 * math.pi])
    wrapped = setup.ilc.update(lap1, setup.initial_reference, end)
    reference = setup.ilc.update(lap1, setup.initial_reference, same_branch)
    assert wrapped.lp.status == "Optimal"
    # the wrap is (d + pi) mod 2 pi - pi: exact to a few ulp of 2 pi in the theta deviation
    assert_allclose(wrapped.lp.du, reference.lp.du, rtol=0, atol=1e-9)
    plant = setup.plant
    undeclared = dataclasses.replace(plant, angle_states=())
    ilc = flexilc.FlexibleTimeILC(undeclared, setup.problem, setup.ilc.settings)
    with pytest.raises(flexilc.InfeasibleUpdateError):
        ilc.update(lap1, setup.initial_reference, end)



def test_why_continuous_operation_uses_the_closed_loop_start_deviation():
    """After one learned lap the circuit ends 0.28 m from where it starts (measured: dy =
    -0.282 m, dv = +0.200 m/s), and the lifted model, open loop in that offset (the paper's),
    makes the second update infeasible; through the closed loop (``build``) it is optimal."""
    settings = flexilc.ILCSettings(ds=unicycle.build().ilc.settings.ds)  # dx_0 used
    setup = unicycle.build(mode="continuous")
    ilc = flexilc.FlexibleTimeILC(setup.plant, setup.problem, settings)
    simulator, reference, x = setup.simulator, setup.initial_reference, setup.initial_state
    lap = simulator.simulate_lap(x, reference)
    next_start = flexilc.reparameterize(lap.path_position, lap.state, [1.0])[0]
    reference_2 = ilc.update(lap, reference, next_start).reference
    lap_2 = simulator.simulate_lap(lap.state[-1], reference_2, 0.0, (lap.state[-2], lap.input[-2]))
    start_2, end_2 = flexilc.reparameterize(lap_2.path_position, lap_2.state, [0.0, 1.0])
    assert abs(end_2[1] - start_2[1]) > 0.2  # the learned circuit does not close
    with pytest.raises(flexilc.InfeasibleUpdateError):
        ilc.update(lap_2, reference_2, end_2)
    assert setup.ilc.update(lap_2, reference_2, end_2).lp.status == "Optimal"


def test_closed_loop_start_deviation_model_flies_continuous_laps_with_dx0():
    # with the start deviation used, the paper's open-loop propagation of dx_0 makes the LP
    # infeasible at lap 2 (measured); through the closed loop A + B K of the path follower
    # 20 continuous laps are flown with every box kept. Prediction error measured: 1-9 mm
    # but 27 mm on lap 3 (while the learned circuit still moves most); bound 4 cm
    from examples.unicycle.main import build, waypoint_positions

    from flexilc import FlexibleTimeILC, ILCSettings, InfeasibleUpdateError, run_laps

    setup = build(mode="continuous")
    results = {}
    for model in ("open_loop", "closed_loop"):
        settings = ILCSettings(ds=setup.settings.ds, start_deviation_model=model)
        ilc = FlexibleTimeILC(setup.plant, setup.problem, settings,
                              feedback=setup.simulator.feedback)
        results[model] = run_laps(setup.simulator, ilc, setup.initial_reference,
                                  setup.initial_state, 20, "continuous")
    assert isinstance(results["open_loop"].error, InfeasibleUpdateError)
    closed = results["closed_loop"]
    assert closed.error is None and len(closed.laps) == 20
    for lap in closed.laps:
        offset = np.abs(waypoint_positions(lap, setup.settings.waypoints)
                        - setup.waypoint_centers)
        assert offset.max() <= setup.settings.tolerance_m
    errors = [np.linalg.norm(b.update.state_nominal[:, :2] - a.update.state_predicted[:, :2],
                             axis=1).max() for a, b in zip(closed.laps[:-1], closed.laps[1:],
                                                           strict=True)]
    assert max(errors) < 0.04
    # and it learns: the mean speed rises from the 2 m/s of lap 1
    assert np.mean(closed.laps[-1].trajectory.state[:, 2]) > 2.8


def test_closed_loop_model_needs_the_feedback():
    from examples.unicycle.main import build

    from flexilc import ConfigurationError, FlexibleTimeILC, ILCSettings

    setup = build()
    with pytest.raises(ConfigurationError, match="needs the feedback"):
        FlexibleTimeILC(setup.plant, setup.problem,
                        ILCSettings(ds=setup.settings.ds, start_deviation_model="closed_loop"))
    with pytest.raises(ConfigurationError, match="start_deviation_model"):
        ILCSettings(start_deviation_model="closed")


def test_fifty_continuous_laps_keep_every_box_with_centimetre_predictions():
    """Issue 9's target: 50 continuous laps with the start deviation used, every box kept,
    prediction error at most 2 cm. Measured 2026-12-15: worst waypoint offset 0.2833 m
    (box 0.30 m), prediction error 1.3-15.5 mm (lap 3, 0.28 m off its reference at the start:
    2.8 mm; it was 27 mm before the start's shift of s was taken along the next reference's
    normal). With ``path_parameterization='previous'`` the boxes broke from lap 25 (0.305 m,
    0.45 m by lap 34: the re-gridding moves the LP's waypoint node along the path)."""
    result, setup = unicycle.run(laps=50, mode="continuous")
    assert result.completed, result.error
    assert setup.ilc.settings.start_deviation_model == "closed_loop"
    assert setup.ilc.settings.use_start_deviation
    assert all(lap.update.lp.status == "Optimal" for lap in result.laps)
    worst = max(np.abs(unicycle.waypoint_positions(lap, setup.settings.waypoints)
                       - setup.waypoint_centers).max() for lap in result.laps)
    assert worst <= setup.settings.tolerance_m, worst
    errors = [np.linalg.norm(b.update.state_nominal[:, :2] - a.update.state_predicted[:, :2],
                             axis=1).max() for a, b in zip(result.laps[:-1], result.laps[1:],
                                                           strict=True)]
    assert max(errors) <= 0.02, (int(np.argmax(errors)) + 2, max(errors))
    assert max(errors[1:3]) < 0.01  # laps 2-3, where the start is 0.28 m off
    n_steps = setup.ilc.settings.n_steps
    assert result.laps[-1].update.nominal_objective / n_steps > 2.95  # it learned (from 1.98)
