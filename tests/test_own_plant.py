"""One's own plant: the trust region's defaults and the messages a user review asked for."""
from __future__ import annotations

import dataclasses
import math
import sys
from pathlib import Path as FilePath

import pytest

from flexilc import (
    EconomicProblem,
    FlexibleTimeILC,
    run_laps,
    terminal_window,
    waypoint_box,
)
from flexilc.cases.awe import AWEParameters
from flexilc.cases.awe.case import trust_region
from flexilc.core import ConfigurationError, InfeasibleUpdateError, TrustRegion

sys.path.insert(0, str(FilePath(__file__).resolve().parent))
sys.path.insert(0, str(FilePath(__file__).resolve().parents[1]))
from test_regrid import build, feedback  # noqa: E402  (the car)


def test_trust_region_defaults_are_the_configs():
    # one definition: TrustRegion() is the config's trust region (1 and 8 deg of a 1 deg
    # limit, 0.05 m), not the floor 0.25 / cap 16 / no position test the README calls unsafe
    config = trust_region(AWEParameters(step_rule="trust_region"))
    default = TrustRegion()
    for name in ("scale_min", "scale_max", "scale_initial", "grow", "shrink",
                 "position_tolerance"):
        assert getattr(default, name) == getattr(config, name), name
    assert (default.scale_min, default.scale_max, default.position_tolerance) == (1.0, 8.0,
                                                                                  0.05)
    params = AWEParameters()
    assert (params.step_du_min_deg, params.step_du_max_deg, params.step_position_tol_m) == (
        1.0, 8.0, 0.05)


def test_the_car_learns_with_the_default_trust_region():
    # with the old defaults the scale grew to 16 and lap 6's update failed
    ilc, sim, ref, x0 = build()
    ilc = FlexibleTimeILC(ilc.plant, ilc.problem, ilc.settings, feedback=feedback,
                          step_rule=TrustRegion())
    res = run_laps(sim, ilc, ref, x0, 8, "discrete")
    assert res.error is None, res.error
    assert max(lap.update.step_scale for lap in res.laps) <= 8.0


def test_a_waypoint_centre_of_the_wrong_length_is_named():
    with pytest.raises(ConfigurationError, match=r"centre has 3 values.*2 position indices"):
        waypoint_box(0.25, [1, 2, 3], 0.3, (0, 1))
    with pytest.raises(ConfigurationError, match=r"tolerance has 3 values.*2 position"):
        waypoint_box(0.25, [1, 2], [0.3, 0.3, 0.3], (0, 1))
    assert waypoint_box(0.25, [1, 2], [0.3, 0.2], (0, 1)).upper == (1.3, 2.2)


def test_an_angle_window_a_turn_away_names_the_unwrapped_angle():
    # the heading at s = 1 is theta0 + 2 pi (unwrapped): a window about theta0 is
    # infeasible at once, and the error says which window would do
    ilc, sim, ref, x0 = build()
    problem = ilc.problem
    windowed = EconomicProblem(problem.objective,
                               [*problem.constraints, terminal_window(3, x0[3] - 0.2,
                                                                      x0[3] + 0.2)],
                               du_limit=problem.du_limit, input_upper=problem.input_upper,
                               input_lower=problem.input_lower)
    ilc = FlexibleTimeILC(ilc.plant, windowed, ilc.settings, feedback=feedback)
    lap = sim.simulate_lap(x0, ref)
    with pytest.raises(InfeasibleUpdateError, match=r"\+1 x 2 pi .*unwrapped") as err:
        ilc.update(lap, ref, x0)
    assert f"{x0[3] + 2 * math.pi - 0.2:.6g}" in str(err.value)
    assert "open loop" not in str(err.value)  # discrete: that hint does not apply


def test_an_open_loop_start_deviation_that_makes_the_lp_infeasible_names_the_closed_loop():
    # the unicycle example in continuous operation with the paper's open-loop start
    # deviation: its LP is infeasible at lap 2 (README), and the error names the cure
    from examples.unicycle import main as unicycle
    setup = unicycle.build(mode="continuous")
    settings = dataclasses.replace(setup.ilc.settings, start_deviation_model="open_loop",
                                   path_parameterization="previous")
    ilc = FlexibleTimeILC(setup.plant, setup.problem, settings,
                          feedback=setup.feedback.feedback)
    res = run_laps(setup.simulator, ilc, setup.initial_reference, setup.initial_state, 3,
                   "continuous")
    assert isinstance(res.error, InfeasibleUpdateError)
    message = str(res.error)
    assert "propagated open loop" in message
    assert "start_deviation_model = 'closed_loop'" in message
    assert "path_parameterization = 'predicted'" in message
