"""Continuous operation under the turn-rate cap (issue 10): the lap's end valued as the next
lap's start, the trust region judged from the lap the start alone predicts, the node rows
held on the whole prediction (the start's transient included), and a lap whose path speed
is not positive no longer ending a run."""

from __future__ import annotations

import csv
import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from flexilc.cases.awe import AWEParameters, build_awe_case, lap_metrics
from flexilc.config import load_config
from flexilc.core import ConfigurationError, ILCSettings, run_laps
from flexilc.core.ilc import end_state_weight
from flexilc.core.lifting import propagate
from flexilc.runner import run_to_folder

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "configs" / "turn_rate_corridor.toml"
# the turn-rate cap of 2 rad/s within the 5 m corridor, maximising EAR (the setting)
CAPPED = dict(objective="ear", corridor_m=5.0, turn_rate_max_rad_s=2.0, du_lim_deg=4.0)


def test_end_state_weight_is_the_start_sensitivity_of_the_objective(rng):
    # independent: the objective of the free response, sum_q w_q . z_q with z from the
    # forward sweep, differentiated by central differences (exact for a linear map: the
    # error is round-off, ~1e-13 of the value)
    N, n, m = 12, 4, 1
    Ad = np.eye(n) + 0.3 * rng.standard_normal((N, n, n))
    Bd = rng.standard_normal((N, n, m))
    wx = rng.standard_normal((N + 1, n))

    def objective(dx0):
        return float(np.sum(wx * propagate(Ad, Bd, np.zeros((N, m)), dx0)))

    h = 1e-3
    fd = np.array([(objective(h * e) - objective(-h * e)) / (2 * h) for e in np.eye(n)])
    lam = end_state_weight(Ad, Bd, wx)
    assert lam.shape == (n,)
    np.testing.assert_allclose(lam, fd, rtol=1e-9, atol=1e-9 * np.abs(fd).max())


def test_bad_end_state_value_is_named():
    with pytest.raises(ConfigurationError, match="end_state_value"):
        ILCSettings(end_state_value="periodic")
    with pytest.raises(ConfigurationError, match=r"ilc\.end_state_value"):
        load_config(None, ["ilc.end_state_value=periodic"])
    config = load_config(None, ["ilc.end_state_value=next_lap"])
    assert config.ilc.end_state_value == "next_lap"
    assert 'end_state_value = "next_lap"' in config.to_toml()
    assert load_config(None, []).ilc.end_state_value == "none"  # the paper


@pytest.mark.parametrize("value", ["none", "next_lap"])
def test_start_effect_is_what_the_lp_predicts_without_an_input_change(value):
    # with the input change held at ~0 (du limit 1e-7 deg) the LP's predicted change is the
    # start deviation's free response alone, propagated forward inside the LP; start_effect
    # is the same number from the adjoint sweep (lambda . dx_0, plus lambda . z_N with the
    # end valued). A 3 deg heading offset and 0.2 m off the lap's start: a change of ~1e-2;
    # boxes of 5 m and a heading window of 60 deg that the offset alone does not leave
    params = AWEParameters(objective="ear", du_lim_deg=1e-7, tol_x_m=5.0, tol_y_m=5.0,
                           final_heading_tol_deg=60.0)
    case = build_awe_case(params)
    ilc = case.ilc
    ilc.settings = replace(ilc.settings, end_state_value=value)
    lap = case.simulator.simulate_lap(case.initial_state, case.initial_reference)
    start = lap.state[-1] + np.array([0.2, 0.0, 0.0, math.radians(3.0)])
    update = ilc.update(lap, case.initial_reference, start, end_starts_next=True)
    assert abs(update.start_effect) > 1e-3
    total = update.predicted_objective + update.end_value
    assert total - update.nominal_objective == pytest.approx(update.start_effect, rel=1e-5)
    if value == "none":
        assert update.end_value == 0.0 and update.end_weight is None
    else:
        assert update.end_weight is not None
        assert update.end_value == pytest.approx(update.end_weight @ update.lp.dx[-1])
    # discrete operation (the end does not start the next lap): nothing of this
    plain = ilc.update(lap, case.initial_reference, start)
    assert plain.start_effect == 0.0 and plain.end_value == 0.0 and plain.end_weight is None


def test_the_valued_end_climbs_towards_the_periodic_optimum():
    # The independent periodic optimum (flexilc optimum --mode continuous, CasADi/IPOPT, cap
    # 2 rad/s, corridor 5 m): EAR 16.03 with the heading at the crossing 19.4 deg above the
    # nominal tangent. Measured (fixed 4 deg step, 6 laps): without the end's value the
    # updates drive the end heading to the window's other edge (-24 deg) and EAR 15.48 at
    # lap 6; with it +16.4 deg and 15.48 -> 15.61
    rows = {}
    for value in ("none", "next_lap"):
        case, result = _continuous_with(value)
        assert result.error is None, result.error
        rows[value] = [lap_metrics(case, lap) for lap in result.laps]
    none, valued = rows["none"], rows["next_lap"]
    assert none[-1].final_heading_error_deg < -10.0
    assert valued[-1].final_heading_error_deg > 10.0  # the optimum's side: +19.4 deg
    assert valued[-1].ear > none[-1].ear + 0.05
    assert all(r.waypoints_inside == 4 for r in none + valued)


def _continuous_with(value, laps=6, **extra):
    case = build_awe_case(AWEParameters(**{**CAPPED, **extra}))
    case.ilc.settings = replace(case.ilc.settings, end_state_value=value)
    return case, run_laps(case.simulator, case.ilc, case.initial_reference,
                          case.initial_state, laps, "continuous")


def test_the_cap_holds_on_the_flown_continuous_laps_including_their_start(tmp_path):
    # The setting with the trust region and without the end's value: the end
    # heading moves by up to 8 deg a lap, so every lap starts off the last one's start.
    # With the turn-rate rows widened by the start's free response, laps 4-6 flew 2.09-2.18
    # rad/s in their second path step (s = 0.0076); on the whole prediction they fly at
    # most 1.997 (100 laps). Tolerance 0.01 rad/s: the rows sit at nodes and step middles
    # and the LP's cap is 1.9 (turn_rate_margin_rad_s), so 2.01 is the cap with 90 % of the
    # margin eaten by the flown heading's miss of the prediction
    config = load_config(EXAMPLE, ["ilc.objective=ear", "ilc.step_rule=trust_region"], 8,
                         "continuous")
    outcome = run_to_folder(config, tmp_path / "run")
    assert outcome.result.error is None
    with open(tmp_path / "run" / "laps.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 8
    rates = np.array([float(r["max_turn_rate_rad_s"]) for r in rows])
    assert rates.max() <= 2.0 + 0.01, rates
    assert all(int(r["waypoints_inside"]) == 4 for r in rows)
