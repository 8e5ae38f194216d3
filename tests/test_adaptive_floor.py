"""The trust region's floor that adapts to the prediction error (core/step_rule.py).

``TrustRegion(scale_floor=f, floor_tolerance=tol, scale_min=a)``: after a lap flown within
``tol`` of its prediction the limit cannot fall below ``f`` (the fixed floor of the plain
trust region); after one that missed it by ``e > tol`` the floor is ``f tol / e``, never
below ``a``. The arithmetic is checked against that formula written out here; the AWE run
against its own updates (the limit of each update recomputed from the position error the
update recorded).
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from flexilc.cases.awe import build_awe_case, trust_region
from flexilc.config import config_from_dict
from flexilc.core import ConfigurationError, TrustRegion, run_laps
from flexilc.core.step_rule import StepController
from flexilc.robustness import scenario_disturbance
from flexilc.runner import build_run


def _floor(f, a, tol, error):
    """The adaptive floor of the module docstring, written out."""
    if not error > tol:
        return f
    return max(a, f * tol / error)


@pytest.mark.parametrize("error", [math.nan, 0.0, 0.05, 0.1, 0.4, 2.0, 100.0])
def test_floor_shrinks_with_the_prediction_error_down_to_scale_min(error):
    rule = TrustRegion(scale_min=0.1, scale_floor=1.0, floor_tolerance=0.1)
    assert rule.floor(error) == pytest.approx(_floor(1.0, 0.1, 0.1, error), rel=1e-12)
    assert rule.floor(0.4) == pytest.approx(0.25)  # 1 * 0.1 / 0.4
    assert rule.floor(100.0) == pytest.approx(0.1)  # never below scale_min


def test_next_scale_goes_below_the_fixed_floor_only_after_a_bad_prediction():
    fixed = TrustRegion(scale_min=1.0, position_tolerance=0.05)
    adaptive = TrustRegion(scale_min=0.1, scale_floor=1.0, floor_tolerance=0.05,
                           position_tolerance=0.05)
    # a lap 0.5 m off its prediction and a lost objective: the fixed floor holds at 1; the
    # adaptive one lets the limit shrink by the most in a lap (0.25), then to 1 * 0.05 / 0.5
    assert fixed.next_scale(1.0, -2.0, 0.5) == pytest.approx(1.0)
    assert adaptive.next_scale(1.0, -2.0, 0.5) == pytest.approx(0.25)
    assert adaptive.next_scale(0.25, -2.0, 0.5) == pytest.approx(0.1)  # floor, not 0.0625
    assert adaptive.next_scale(1.0, -2.0, 0.25) == pytest.approx(0.25)  # shrink, floor 0.2
    assert adaptive.next_scale(1.0, -2.0, 0.1) == pytest.approx(0.5)  # floor 0.5 binds
    # the next good lap puts the floor back at 1 whatever the ratio said
    assert adaptive.next_scale(0.1, -2.0, 0.01) == pytest.approx(1.0)
    # within the tolerance the adaptive rule is the fixed one, step for step
    for ratio, error in [(0.75, 0.01), (0.4, 0.04), (-1.0, 0.0), (1.2, math.nan)]:
        for scale in (1.0, 3.0, 8.0):
            assert adaptive.next_scale(scale, ratio, error) == fixed.next_scale(
                scale, ratio, error)


def test_without_a_floor_scale_the_rule_is_unchanged():
    rule = TrustRegion(scale_min=0.5, scale_max=4.0)
    assert rule.scale_floor is None and rule.floor(10.0) == 0.5
    assert rule.next_scale(1.0, -1.0, 10.0) == pytest.approx(0.5)


def test_controller_records_the_adapted_step():
    rule = TrustRegion(scale_min=0.05, scale_floor=1.0, floor_tolerance=0.05,
                       position_tolerance=0.05)
    step = StepController(rule, "maximize", (0, 1))
    x = np.zeros((5, 3))
    assert step.decide(10.0, x).scale == 1.0
    predicted = x.copy()
    predicted[3, :2] = [0.6, 0.8]  # 1 m from where the lap will be
    step.record(10.0, 12.0, predicted)
    second = step.decide(9.0, x)
    assert second.position_error == pytest.approx(1.0)
    assert second.scale == pytest.approx(0.25)  # shrunk by the most in one lap
    step.record(9.0, 10.0, predicted)
    assert step.decide(8.0, x).scale == pytest.approx(0.0625)
    step.record(8.0, 9.0, predicted)
    assert step.decide(7.0, x).scale == pytest.approx(0.05)  # max(0.05, 1 * 0.05 / 1.0)
    step.record(7.0, 8.0, x)
    assert step.decide(9.0, x).scale == pytest.approx(1.0)  # on the prediction: floor 1


@pytest.mark.parametrize("kwargs, match", [
    (dict(scale_min=0.5, scale_floor=0.25), "scale_min <= scale_floor <= scale_initial"),
    (dict(scale_min=0.5, scale_floor=2.0), "scale_min <= scale_floor <= scale_initial"),
    (dict(scale_floor=math.nan), "scale_floor must be a positive finite"),
    (dict(scale_min=0.1, scale_floor=1.0, floor_tolerance=0.0), "floor_tolerance must be"),
    (dict(scale_min=0.1, scale_floor=1.0), "floor_tolerance must be"),  # inf: never adapts
])
def test_bad_adaptive_floor_values_are_named(kwargs, match):
    with pytest.raises(ConfigurationError, match=match):
        TrustRegion(**kwargs)


def test_config_keys_build_the_adaptive_floor():
    config = config_from_dict({"ilc": {"step_rule": "trust_region", "du_lim_deg": 1.0,
                                       "step_du_min_deg": 1.0, "step_du_floor_deg": 0.1,
                                       "step_floor_tol_m": 0.2}})
    rule = trust_region(config.params)
    assert rule.scale_min == pytest.approx(0.1) and rule.scale_floor == pytest.approx(1.0)
    assert rule.floor_tolerance == pytest.approx(0.2)
    plain = trust_region(config_from_dict({"ilc": {"step_rule": "trust_region"}}).params)
    assert plain.scale_floor is None and plain.scale_min == pytest.approx(1.0)
    assert build_awe_case(config.params).ilc.step.rule == rule


@pytest.mark.parametrize("ilc, match", [
    ({"step_du_floor_deg": 0.1}, "ilc.step_du_floor_deg: step_du_floor_deg needs step_rule"),
    ({"step_rule": "trust_region", "step_du_floor_deg": 2.0},
     "ilc.step_du_floor_deg: step_du_floor_deg .* must not exceed step_du_min_deg"),
    ({"step_rule": "trust_region", "step_du_floor_deg": -0.1},
     "ilc.step_du_floor_deg: step_du_floor_deg must be a non-negative"),
    ({"step_rule": "trust_region", "step_du_floor_deg": 0.1, "step_floor_tol_m": 0.0},
     "ilc.step_floor_tol_m: step_floor_tol_m must be positive"),
    ({"step_rule": "trust_region", "step_floor_tol_m": "far"},
     "ilc.step_floor_tol_m must be a number"),
])
def test_bad_adaptive_floor_keys_are_named(ilc, match):
    with pytest.raises(ConfigurationError, match=match):
        config_from_dict({"ilc": ilc})


def test_a_disturbed_run_steps_by_the_adapted_floor():
    """Under all moderate disturbances each update's limit follows the rule from the
    position error it recorded, and drops below the fixed 1 deg floor where the lap flown
    missed its prediction by more than the tolerance."""
    config = config_from_dict({
        "run": {"on_update_error": "keep_feedforward"},
        "ilc": {"logged_input": "applied", "lap_filter_hz": 5.0, "box_slack_penalty": 100.0,
                "step_rule": "trust_region", "step_du_floor_deg": 0.1,
                "step_floor_tol_m": 0.1}})
    config = replace(config, laps=14, mode="continuous", seed=0,
                     disturbance=scenario_disturbance("all", "moderate", 0))
    case, simulator, ilc = build_run(config)
    result = run_laps(simulator, ilc, case.initial_reference, case.initial_state, 14,
                      "continuous", on_update_error="keep_feedforward")
    rule = case.ilc.step.rule
    scale, below = 1.0, 0
    for lap in result.laps:
        u = lap.update
        assert u is not None and u.fold_halvings == 0
        if not math.isnan(u.step_position_error):
            scale = rule.next_scale(scale, u.step_ratio, u.step_position_error)
        assert u.step_scale == pytest.approx(scale, rel=1e-12)
        assert math.degrees(float(u.du_limit[0])) == pytest.approx(scale, rel=1e-9)
        assert u.step_scale >= rule.floor(u.step_position_error) - 1e-12
        below += u.step_scale < 1.0 - 1e-9
    assert below >= 1  # the floor did adapt on this run
