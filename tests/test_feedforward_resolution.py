"""``ilc.feedforward_resolution``: the next feedforward keeps the lap's applied input at M
points a path step (docs/learning.md, "Why the learning levels off below the bound").

With M = 1 (the paper's grid) the applied input is sampled once a step and each lap re-flies a
smoothed copy of it; with M > 1 the next feedforward is the applied input itself, sampled M
times a step, plus the LP's du. The values are checked against an independent interpolation
of the lap (numpy's interp), the learning on a short AWE run.
"""

from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_allclose

from flexilc.cases.awe import build_awe_case, lap_metrics
from flexilc.config import config_from_dict
from flexilc.core import ConfigurationError, ILCSettings, run_laps


def _case(**ilc):
    config = config_from_dict({"ilc": ilc})
    return build_awe_case(config.params, settings=config.ilc)


@pytest.mark.parametrize("value", [0, -2, 1.5, True])
def test_bad_resolution_is_named(value):
    with pytest.raises(ConfigurationError, match="feedforward_resolution"):
        ILCSettings(path_parameterization="predicted", feedforward_resolution=value)


def test_resolution_needs_the_predicted_parameterisation():
    with pytest.raises(ConfigurationError, match="path_parameterization='predicted'"):
        ILCSettings(feedforward_resolution=4)
    with pytest.raises(ConfigurationError, match="feedforward_resolution"):
        config_from_dict({"ilc": {"feedforward_resolution": 4}})


@pytest.mark.parametrize("interpolation", ["linear", "zoh"])
def test_next_feedforward_is_the_applied_input_plus_du(interpolation):
    fine = 4
    case = _case(path_parameterization="predicted", feedforward_resolution=fine,
                 feedforward_interpolation=interpolation)
    lap = case.simulator.simulate_lap(case.initial_state, case.initial_reference, 0.0, None)
    update = case.ilc.update(lap, case.initial_reference, case.initial_state)
    ff = update.reference.feedforward
    ds = case.ilc.settings.ds
    n = round(1 / ds)
    assert ff.values.shape == (fine * n, 1)
    assert_allclose(ff.ds, ds / fine, rtol=1e-12)
    s = (np.arange(fine * n) + 0.5) * ds / fine
    assert_allclose(ff.grid, s, rtol=0, atol=1e-12)
    # independent: the applied input against the lap's own path position, and du on its
    # steps (held over each, or linear between the step middles and clamped at the ends)
    sp = lap.path_position
    keep = np.concatenate([[True], np.diff(sp) > 0])  # np.interp needs increasing abscissae
    applied = np.interp(s, sp[keep], lap.input[keep, 0])
    du = update.lp.du[:, 0]
    if interpolation == "zoh":
        du_at = du[np.minimum((s / ds).astype(int), n - 1)]
    else:
        du_at = np.interp(s, (np.arange(n) + 0.5) * ds, du)
    # 1e-9 rad: both are linear interpolations of the same samples
    assert_allclose(ff.values[:, 0], applied + du_at, rtol=0, atol=1e-9)
    # with M = 1 the same update keeps one value a step: the applied input at the middle + du
    coarse = _case(path_parameterization="predicted", feedforward_interpolation=interpolation)
    u1 = coarse.ilc.update(lap, case.initial_reference, case.initial_state)
    assert u1.reference.feedforward.values.shape == (n, 1)
    assert_allclose(u1.lp.du, update.lp.du, atol=1e-12)


def test_learning_with_a_fine_feedforward_keeps_the_boxes_and_rises():
    """The option in a run: 12 trust-region laps (about 2 s), every box kept, no lap losing
    EAR to the one before (the 100-lap run of docs/learning.md rises on every lap; 12 laps
    with M = 1 do too, so this checks that the fine feedforward flies, not that it helps)."""
    case = _case(path_parameterization="predicted", feedforward_resolution=8,
                 step_rule="trust_region")
    result = run_laps(case.simulator, case.ilc, case.initial_reference, case.initial_state,
                      12, mode="discrete")
    assert result.error is None and len(result.laps) == 12
    metrics = [lap_metrics(case, lap) for lap in result.laps]
    assert all(m.waypoints_inside == len(case.params.waypoints) for m in metrics)
    ear = np.array([m.ear for m in metrics])
    assert np.all(np.diff(ear) > 0), ear
    assert ear[-1] > 1.3 * ear[0]
