"""Every configuration key that changes the algorithm, run for 6 laps of the AWE case.

The keys are the ``[ilc]`` string options of ``flexilc run`` (``linearization``,
``path_parameterization``, ``feedforward_interpolation``, ``lp_method``) and ``run.mode``. Each
value is run one factor at a time from the defaults (midpoint, previous, linear, adjoint), in
both modes, plus a few combinations. Every run must finish without an error, keep every
waypoint box on every lap, and predict the next lap to within a stated bound.

*Prediction error* of lap k: the largest distance over the path grid between lap k's positions
and the positions the update after lap k-1 predicted for it (``laps.csv``'s
``prediction_error_m``); the waypoint value is the same at the four waypoints only.

Measured (6 laps, Table I; worst of laps 2-6, mm; every lap 4/4 boxes, every LP Optimal):

setting                      discrete grid / wp   continuous grid / wp   EAR lap 6 (d / c)
defaults                     3.15 / 0.79          3.13 / 0.72            13.825 / 13.899
linearization='node'         3.20 / 1.73          3.24 / 1.72            13.822 / 13.896
path_parameterization=
    'nominal'                3.15 / 0.80          3.13 / 0.70            13.826 / 13.897
    'predicted'              3.15 / 0.79          3.13 / 0.71            13.825 / 13.900
feedforward_interp.='zoh'    5.21 / 2.52          5.72 / 3.05            13.826 / 13.899
lp_method='full'             the defaults' laps (positions to 2e-13 m)
node + zoh                   6.05 / 3.00          4.40 / 2.45
nominal + zoh                6.96 / 1.68          5.27 / 1.50
predicted + node             3.24 / 1.69          3.24 / 1.69
predicted + zoh              5.21 / 2.54          6.58 / 2.97

Before ``linearization='node'`` sampled the input at the step middle (commit d167192) it
predicted 66-210 mm; every bound below is at most 15 mm, so it would catch that.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from numpy.testing import assert_allclose

from flexilc.cases.awe import AWEParameters, build_awe_case, lap_metrics
from flexilc.config import SCHEMA
from flexilc.core import MODES, ILCSettings, run_laps
from flexilc.results import lap_rows

LAPS = 6
PARAMS = AWEParameters()
DEFAULTS = ILCSettings(ds=PARAMS.ds)

# every value of every key; the first is the default
OPTIONS = {
    "linearization": ("midpoint", "node"),
    "path_parameterization": ("previous", "nominal", "predicted"),
    "feedforward_interpolation": ("linear", "zoh"),
    "lp_method": ("adjoint", "full"),
    "start_deviation_model": ("open_loop", "closed_loop"),
    "end_state_value": ("none", "next_lap"),
    "waypoint_rows": ("node", "closest_pass"),
}
# keys that act only with a known actuator in the model (ilc.model_heading_*; refused
# without one): run in tests/test_one_sided_saturation.py and docs/robustness.md, not here
NEEDS_ACTUATOR = {"model_saturation": ("two_sided", "one_sided")}
COMBINATIONS = (
    {"linearization": "node", "feedforward_interpolation": "zoh"},
    {"path_parameterization": "nominal", "feedforward_interpolation": "zoh"},
    {"path_parameterization": "predicted", "linearization": "node"},
    {"path_parameterization": "predicted", "feedforward_interpolation": "zoh"},
    {"lp_method": "full", "linearization": "node"},
)

# Bounds on the prediction error, laps 2-6 (m).
#
# Linear feedforward interpolation: measured worst 3.24 mm over the grid, 1.73 mm at the
# waypoints, always on lap 2. The first update from plain pure pursuit has du at its 1 degree
# limit on 99.5 % of the steps and moves the waypoint passes from 0.02 m to 0.24 m off the
# box centres, so lap 2 stretches the linear model most; 3 mm is ~1 % of that move, the size
# of the neglected second-order term. Bound 10 mm (3x): the waypoint margin the LP keeps
# inside each box (waypoint_margin_m = 0.01 m), i.e. the accuracy the boxes are designed for.
#
# 'zoh' holds the heading set-point over each path step (0.45-0.92 m; the set-point jumps
# up to 0.12-0.16 rad from step to step in the turns), so the kite flies a polygon around the
# smooth spline reference and the pursuit feedback, which the update assumes vanishes on the
# next lap, does not: a 0.5 m chord in a 7-9 m turn sags L^2 / 8R = 3-5 mm, and the measured
# worst is 5.72 mm (6.96 mm combined with 'nominal'). Bound 15 mm (2.6x, 2.2x on the
# combination).
#
# At the waypoints the error must stay below the 10 mm margin for the boxes to be kept at all:
# linear 1.73 mm measured, bound 5 mm (2.9x); zoh 3.05 mm, bound = the margin (3.3x).
#
# These hold for 6 laps. Continuous operation over more laps predicts worse at nodes 1-4 (the
# start deviation dx_0 is propagated open loop while the feedback corrects it): 15 mm by lap 22,
# 50 mm at lap 50 with the defaults; the waypoints stay below 5.5 mm.
GRID_BOUND_M = {"linear": 0.010, "zoh": 0.015}
WAYPOINT_BOUND_M = {"linear": 0.005, "zoh": PARAMS.waypoint_margin_m}

# adjoint and full build the same LP rows (up to rounding): the same vertex, du equal to
# rounding (measured 1.4e-16 rad on lap 1's record; du is +-0.0175 rad at 99.5 % of the steps,
# so a different vertex would differ by a large fraction of that)
LP_METHOD_DU_TOL_RAD = 1e-10

_RUNS: dict = {}


def run(settings: ILCSettings, mode: str):
    """``(case, result, rows)`` of a 6-lap run, computed once per module."""
    key = (settings, mode)
    if key not in _RUNS:
        case = build_awe_case(PARAMS, settings=settings)
        result = run_laps(case.simulator, case.ilc, case.initial_reference, case.initial_state,
                          LAPS, mode)
        _RUNS[key] = case, result, lap_rows(case, result)
    return _RUNS[key]


def _name(changes: dict) -> str:
    return "+".join(f"{k}={v}" for k, v in changes.items()) or "defaults"


ONE_FACTOR = [{key: value} for key, values in OPTIONS.items() for value in values]
NON_DEFAULT = [{key: value} for key, values in OPTIONS.items() for value in values[1:]]
SETTINGS = ONE_FACTOR + list(COMBINATIONS)


def test_options_cover_every_algorithm_key():
    """The table above is every string key of [ilc] and every run mode (a new one fails)."""
    ilc_string_keys = {key for key, (target, _, typ) in SCHEMA["ilc"].items()
                       if target == "ilc" and typ is str}
    assert set(OPTIONS) | set(NEEDS_ACTUATOR) == ilc_string_keys
    assert all(getattr(DEFAULTS, key) == values[0]
               for key, values in (OPTIONS | NEEDS_ACTUATOR).items())
    assert set(MODES) == {"discrete", "continuous"}


@pytest.mark.parametrize("mode", MODES)
@pytest.mark.parametrize("changes", SETTINGS, ids=_name)
def test_option_runs_keeps_boxes_and_predicts(changes, mode):
    settings = replace(DEFAULTS, **changes)
    case, result, rows = run(settings, mode)
    assert result.error is None
    assert len(result.laps) == LAPS
    n_boxes = len(PARAMS.waypoints)
    for lap, row in zip(result.laps, rows, strict=True):
        assert lap_metrics(case, lap).waypoints_inside == n_boxes, f"lap {lap.index}"
        assert row.lp_status == "Optimal"
    grid = max(r.prediction_error_m for r in rows[1:])
    at_waypoints = max(r.prediction_error_waypoint_m for r in rows[1:])
    assert math.isfinite(grid) and math.isfinite(at_waypoints)
    assert grid < GRID_BOUND_M[settings.feedforward_interpolation]
    assert at_waypoints < WAYPOINT_BOUND_M[settings.feedforward_interpolation]


@pytest.mark.parametrize("mode", MODES)
@pytest.mark.parametrize("changes", NON_DEFAULT, ids=_name)
def test_option_takes_effect(changes, mode):
    """A non-default value changes the laps (lp_method only to rounding): none is ignored.

    Largest position difference from the defaults over the 6 laps, measured: node 66-72 mm,
    nominal 50 mm, predicted 1.4 mm (discrete) / 31 mm (continuous), zoh 4.1-4.7 mm,
    full 2e-14 / 2e-13 m; end_state_value 'next_lap' none (discrete) / 0.34 m (continuous).
    """
    _, base, _ = run(DEFAULTS, mode)
    _, result, _ = run(replace(DEFAULTS, **changes), mode)
    diff = max(float(np.max(np.abs(a.update.state_nominal[:, :2] - b.update.state_nominal[:, :2])))
               for a, b in zip(base.laps, result.laps, strict=True))
    if "lp_method" in changes:
        assert diff < 1e-9
    elif "start_deviation_model" in changes and mode == "discrete":
        # every discrete lap starts from the same state: dx_0 is micrometres, and how it
        # propagates changes the laps by no more than that (measured below 1e-6 m)
        assert diff < 1e-5
    elif "end_state_value" in changes and mode == "discrete":
        # a discrete lap's end starts no lap: nothing to value, the same laps exactly
        assert diff == 0.0
    else:
        assert diff > 1e-4


@pytest.mark.parametrize("lap_index", [1, 4])
def test_lp_methods_give_the_same_du(lap_index):
    """'adjoint' and 'full' are one LP built two ways: the same du on the same recorded lap."""
    case, result, _ = run(DEFAULTS, "discrete")
    lap = result.laps[lap_index - 1]
    full = build_awe_case(PARAMS, settings=replace(DEFAULTS, lp_method="full"))
    by_full = full.ilc.update(lap.trajectory, lap.reference, case.initial_state)
    by_adjoint = case.ilc.update(lap.trajectory, lap.reference, case.initial_state)
    assert by_full.lp.status == by_adjoint.lp.status == "Optimal"
    assert_allclose(by_full.lp.du, by_adjoint.lp.du, rtol=0, atol=LP_METHOD_DU_TOL_RAD)
    assert_allclose(by_full.lp.du, lap.update.lp.du, rtol=0, atol=LP_METHOD_DU_TOL_RAD)


def test_feedforward_change_limit_bounds_the_feedforward_flown():
    # ilc.ff_change_lim_deg: without it the flown feedforward moved by 2.65 deg from lap 1
    # to 2 (du 1 deg plus lap 1's feedback) and ~1.1 deg after; with 1.2 deg the LP holds
    # u^k + du within 1.2 deg of u_ff^k, and the re-gridding of the next reference onto the
    # flown path's normals moves those values by a little (measured 0.0024 deg): 0.01 deg
    from flexilc.core import InfeasibleUpdateError

    limit = 1.2
    case = build_awe_case(AWEParameters(ff_change_lim_deg=limit))
    result = run_laps(case.simulator, case.ilc, case.initial_reference, case.initial_state, 6)
    assert result.error is None
    for before, after in zip(result.laps[:-1], result.laps[1:], strict=True):
        change = np.abs(after.reference.feedforward.values - before.reference.feedforward.values)
        assert math.degrees(change.max()) <= limit + 0.01
    assert all(lap_metrics(case, lap).waypoints_inside == 4 for lap in result.laps)
    # a limit that, with du's, cannot cover lap 1's feedback (2.1 deg) is named
    tight = build_awe_case(AWEParameters(ff_change_lim_deg=0.5))
    lap = tight.simulator.simulate_lap(tight.initial_state, tight.initial_reference)
    with pytest.raises(InfeasibleUpdateError, match="feedforward-change limit"):
        tight.ilc.update(lap, tight.initial_reference, tight.initial_state)
