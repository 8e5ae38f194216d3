"""benchmarks/ceiling_all.py: the optimum's config reproduces the plant a scenario flies."""

import importlib.util
import math
from pathlib import Path

import pytest

from flexilc.cases.awe import DisturbanceParameters
from flexilc.config import load_config
from flexilc.robustness import scenario_disturbance

_PATH = Path(__file__).resolve().parent.parent / "benchmarks" / "ceiling_all.py"
_spec = importlib.util.spec_from_file_location("ceiling_all", _PATH)
ceiling_all = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(ceiling_all)


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("wind_factor", [1.0, 1.1])
def test_overrides_fly_the_disturbed_plant(seed, wind_factor):
    # the case built from the plant.* overrides against the disturbed simulator's own flown
    # plant (awe_flown_plant: polar scaled by (1 + mismatch_polar) w / w_0): the same
    # arithmetic, so equal to rounding (1e-12 on values of order 10); a missing scale
    # (vmax not scaled, say) differs by 1.5 m/s^2 or more
    d = scenario_disturbance("all", "moderate", seed)
    assert ceiling_all.flown_plant_error(d, wind_factor) < 1e-12


def test_without_the_polar_scale_the_check_fails(monkeypatch):
    # the check can fail: overrides that forget the polar's mismatch are caught
    d = DisturbanceParameters(mismatch_polar=0.15)
    original = ceiling_all.flown_overrides

    def unscaled(d, corridor_m, wind_factor=1.0):
        return [s for s in original(d, corridor_m, wind_factor)
                if not s.startswith("plant.vmax_mps")]

    monkeypatch.setattr(ceiling_all, "flown_overrides", unscaled)
    assert ceiling_all.flown_plant_error(d) > 0.1


def test_actuator_rows_use_the_flown_tau_psi():
    d = scenario_disturbance("all", "moderate", 0)
    config = load_config(None, ceiling_all.flown_overrides(d, 7.5, 1.1))
    p = config.params
    # 12 deg / (0.1 s x 1.15): the saturation as a turn rate of the flown plant
    assert p.turn_rate_max_rad_s == pytest.approx(math.radians(12.0) / 0.115, rel=1e-12)
    assert p.heading_rate_max_deg_s == 120.0
    assert p.corridor_m == 7.5
    assert p.wind_mps == pytest.approx(4.4) and p.vmax_mps == pytest.approx(8.5 * 1.1)
    # the mismatch scenario alone has no actuator: no rows
    p = load_config(None, ceiling_all.flown_overrides(
        scenario_disturbance("mismatch", "moderate", 0), 0.0)).params
    assert p.turn_rate_max_rad_s == 0.0 and p.heading_rate_max_deg_s == 0.0


@pytest.mark.parametrize("seed", [1, 2])
def test_calm_world_is_a_steady_wind(seed):
    # the ceiling's calm world at f w_0 against the scenario's own wind schedule with a ramp
    # that puts lap 2 at f w_0 (no walk, no gusts): the same plant and the same EAR wind, so
    # the same EAR to rounding (1e-9: the schedule passes the scale per step, the calm world
    # as a constant); the calm world at w_0 instead differs by 0.16-0.22 (the wind's 5 %
    # moves the lap's EAR), so a lost factor would be caught
    from flexilc.cases.awe import disturbed_simulator, flown_lap_metrics
    from flexilc.core import LapResult, LapStart
    from flexilc.runner import build_run

    d = scenario_disturbance("all", "moderate", seed)
    case = build_run(load_config(None))[0]
    world = DisturbanceParameters(
        mismatch_tau_v=d.mismatch_tau_v, mismatch_tau_psi=d.mismatch_tau_psi,
        mismatch_polar=d.mismatch_polar, heading_rate_max_deg_s=d.heading_rate_max_deg_s,
        heading_saturation_deg=d.heading_saturation_deg, wind_ramp_frac_per_lap=0.05)
    ramp = disturbed_simulator(case, world, seed)
    ref = case.initial_reference
    lap1 = ramp.simulate_lap(case.initial_state, ref)
    start = LapStart(lap1.state[-1], float(lap1.path_position[-1]) - 1.0,
                     (lap1.state[-2], lap1.input[-2]))
    lap2 = ramp.simulate_lap(start.state, ref, start.s_guess, start.lead_in)
    assert lap2.info["wind_mps"] == pytest.approx(1.05 * case.params.wind_mps, rel=1e-12)
    flown = flown_lap_metrics(case, LapResult(2, lap2, ref, None)).ear
    calm = disturbed_simulator(case, ceiling_all.calm_world(d, 1.05), seed)
    ear, offset = ceiling_all.calm_lap_ear(case, calm, ref, start, 1.05)
    assert ear == pytest.approx(flown, abs=1e-9)
    assert offset > 0
    at_w0 = disturbed_simulator(case, ceiling_all.calm_world(d, 1.0), seed)
    assert abs(ceiling_all.calm_lap_ear(case, at_w0, ref, start, 1.0)[0] - flown) > 0.1
