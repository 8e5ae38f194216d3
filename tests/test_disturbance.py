"""The disturbed world: each disturbance does what it says, the undisturbed run is unchanged.

Tolerances are statistical where the quantity is random: a sample standard deviation of M
independent values has a relative standard error of about 1 / sqrt(2 M); the bounds below are
4-5 of those (or more, where stated) so that a correct implementation fails with a negligible
probability, and the seeds are fixed, so a test gives the same numbers every time.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from flexilc.cases.awe import (
    DisturbanceParameters,
    WindSchedule,
    awe_flown_dynamics,
    awe_flown_plant,
    build_awe_case,
    disturbed_simulator,
    flown_lap_metrics,
)
from flexilc.cases.awe.plant import awe_dynamics
from flexilc.config import load_config
from flexilc.core import (
    ActuatorLimits,
    ClosedLoopSimulator,
    ConfigurationError,
    DisturbedLap,
    DisturbedSimulator,
    FilteredILC,
    FlexILCError,
    LapDisturbance,
    LapRecord,
    LoggingDefects,
    MeasurementNoise,
    band_limited_noise,
    band_limited_noise_spectrum,
    filter_lap,
    run_laps,
)

NOISE = DisturbanceParameters(noise_position_m=0.02, noise_speed_mps=0.05,
                              noise_heading_deg=0.5)
EVERYTHING = DisturbanceParameters(
    wind_ramp_frac_per_lap=0.0025, wind_walk_frac=0.005, gust_std_mps=0.4, noise_position_m=0.02,
    noise_speed_mps=0.05, noise_heading_deg=0.5, mismatch_tau_v=0.15, mismatch_tau_psi=-0.15,
    mismatch_polar=0.1, heading_rate_max_deg_s=120.0, heading_saturation_deg=12.0,
    log_drop_fraction=0.05, log_jitter_s=0.0005)


@pytest.fixture(scope="module")
def case():
    return build_awe_case()


def _lap(case, disturbance, seed=1):
    sim = disturbed_simulator(case, disturbance, seed)
    return sim, sim.simulate_lap(case.initial_state, case.initial_reference)


# --- band-limited noise (gusts) ---------------------------------------------------------------

def test_band_limited_noise_variance_and_correlation_match_the_closed_form():
    """Variance std^2 and lag-k autocorrelation exp(-2 pi f_c k dt) of the Dryden-type process.

    dt = 0.01 s, f_c = 5 Hz: a = 0.730, so 400,000 samples are worth about 400,000 (1 - a) /
    (1 + a) = 62,000 independent ones: the variance's relative standard error is 0.6 %; 3 %
    is 5 of those. The lag correlations' standard error is about 0.003; bound 0.015."""
    rng = np.random.default_rng(7)
    dt, std, fc = 0.01, 0.4, 5.0
    x = band_limited_noise(rng, 400_000, dt, std, fc)
    assert abs(x.var() / std**2 - 1) < 0.03
    assert abs(x.mean()) < 5 * std * math.sqrt((1 + 0.73) / (1 - 0.73) / 400_000)
    for k in (1, 2, 5):
        rho = np.corrcoef(x[:-k], x[k:])[0, 1]
        assert abs(rho - math.exp(-2 * math.pi * fc * k * dt)) < 0.015


def test_band_limited_noise_spectrum_matches_the_closed_form():
    """Welch's estimate against the AR(1) density, and that density against the continuous
    4 std^2 T / (1 + (2 pi f T)^2): -3 dB at the cutoff, -20 dB a decade above it.

    Welch with 1,562 half-overlapping segments of 512: each bin's estimate has a relative
    standard error of about 3.5 %; the median ratio over the bins must be within 3 % of 1 and
    every bin below 50 Hz within 20 %."""
    from scipy.signal import welch

    rng = np.random.default_rng(11)
    dt, std, fc = 0.005, 1.0, 2.0
    x = band_limited_noise(rng, 400_000, dt, std, fc)
    f, pxx = welch(x, fs=1 / dt, nperseg=512)
    band = (f > 0.5) & (f < 50)
    ratio = pxx[band] / band_limited_noise_spectrum(f[band], dt, std, fc)
    assert abs(np.median(ratio) - 1) < 0.03
    assert np.all(np.abs(ratio - 1) < 0.2)
    # the exact density of the samples tends to the continuous one well below Nyquist
    T = 1 / (2 * math.pi * fc)
    low = np.array([0.0, 0.2, fc, 10 * fc])
    continuous = 4 * std**2 * T / (1 + (2 * math.pi * low * T) ** 2)
    exact = band_limited_noise_spectrum(low, 1e-5, std, fc)
    assert np.allclose(exact, continuous, rtol=1e-3)
    assert continuous[2] / continuous[0] == pytest.approx(0.5)


def test_band_limited_noise_continues_from_start_and_names_bad_values():
    rng = np.random.default_rng(0)
    x = band_limited_noise(rng, 10, 0.01, 1.0, 1.0, start=0.3)
    assert x[0] == 0.3 and x.shape == (10,)
    with pytest.raises(ConfigurationError, match="cutoff_hz"):
        band_limited_noise(rng, 10, 0.01, 1.0, 0.0)
    with pytest.raises(ConfigurationError, match="std"):
        band_limited_noise(rng, 10, 0.01, -1.0, 1.0)


# --- measurement noise -----------------------------------------------------------------------

def test_measurement_noise_has_its_statistics_and_reaches_feedback_and_log(case):
    """Logged minus true state, over the ~3,000 samples of a lap, has the configured standard
    deviation (relative standard error 1.3 %; bound 6 %) and zero mean; the lap flown
    differs from the undisturbed one (the feedback flew the noise), the log holds the
    measured states, ``flown`` the true ones."""
    _, lap = _lap(case, NOISE)
    assert isinstance(lap, DisturbedLap) and lap.flown is not None
    error = lap.state - lap.flown.state
    want = np.array([0.02, 0.02, 0.05, math.radians(0.5)])
    M = len(error)
    assert np.allclose(error.std(axis=0) / want, 1.0, atol=0.06)
    assert np.all(np.abs(error.mean(axis=0)) < 5 * want / math.sqrt(M))
    clean = case.simulator.simulate_lap(case.initial_state, case.initial_reference)
    n = min(len(clean.time), len(lap.time))
    assert np.abs(lap.flown.input[:n, 0] - clean.input[:n, 0]).max() > 1e-3
    # the controller's path position is that of the measured position: it may step back
    assert not np.array_equal(lap.path_position, lap.flown.path_position)
    assert np.all(np.diff(lap.flown.path_position) > 0)


def test_band_limited_measurement_noise():
    """Correlated sensor noise: lag-1 correlation exp(-2 pi f_c dt) (to 0.02)."""
    noise = MeasurementNoise([0.1, 0.2], cutoff_hz=2.0)
    values = noise.draw(np.random.default_rng(3), 100_000, 0.005)
    assert values.shape == (100_000, 2)
    assert np.allclose(values.std(axis=0), [0.1, 0.2], rtol=0.1)
    rho = np.corrcoef(values[:-1, 1], values[1:, 1])[0, 1]
    assert abs(rho - math.exp(-2 * math.pi * 2.0 * 0.005)) < 0.02


# --- actuator ----------------------------------------------------------------------------------

def test_actuator_rate_limit_and_saturation_hold_in_the_flown_input(case):
    """|du/dt| <= rate and |u - psi| <= saturation (true heading) on every step of the input the
    plant received (to 1e-12 rad of rounding), and both bind: the command exceeds them."""
    rate, sat = 60.0, 6.0
    _, lap = _lap(case, DisturbanceParameters(heading_rate_max_deg_s=rate,
                                              heading_saturation_deg=sat))
    flown = lap.flown
    u, psi = flown.input[:, 0], flown.state[:, 3]
    dt = case.params.dt_s
    assert np.abs(np.diff(u)).max() <= math.radians(rate) * dt + 1e-12
    assert np.abs(u - psi).max() <= math.radians(sat) + 1e-12
    commanded = lap.input[:, 0]
    assert np.abs(np.diff(commanded)).max() > math.radians(rate) * dt * 1.01
    assert np.abs(commanded - psi).max() > math.radians(sat) * 1.01


def test_logged_input_applied_is_what_the_plant_received(case):
    """ilc.logged_input = 'applied': the logged lap holds the set-point the plant received
    (the flown input on the kept rows), the world itself is unchanged (the same states,
    times and path positions for the same seed), and the commanded set-point differs from
    it where the actuator binds."""
    # lap 1 (pure pursuit) needs up to 90 deg/s and 8.9 deg: this actuator binds on it
    world = DisturbanceParameters(heading_rate_max_deg_s=60.0, heading_saturation_deg=6.0,
                                  noise_heading_deg=0.5, log_drop_fraction=0.1)
    _, commanded = _lap(case, world)
    applied_sim = disturbed_simulator(case, world, 1, logged_input="applied")
    applied = applied_sim.simulate_lap(case.initial_state, case.initial_reference)
    np.testing.assert_array_equal(applied.time, commanded.time)
    np.testing.assert_array_equal(applied.state, commanded.state)
    np.testing.assert_array_equal(applied.path_position, commanded.path_position)
    kept = np.isin(applied.flown.time, applied.time)  # no jitter: the kept rows' times
    assert kept.sum() == len(applied.time) < len(applied.flown.time)  # samples dropped
    np.testing.assert_array_equal(applied.input, applied.flown.input[kept])
    assert np.abs(commanded.input - applied.input).max() > math.radians(1.0)  # it binds
    with pytest.raises(ConfigurationError, match="logged_input"):
        disturbed_simulator(case, world, 1, logged_input="flown")
    with pytest.raises(ConfigurationError, match=r"ilc\.logged_input"):
        load_config(None, ["ilc.logged_input=flown"])


def test_applied_input_keeps_the_feedforward_within_the_actuator(case):
    """The update adds its change to the logged input (FlexibleTimeILC): learning from the
    applied set-point, the next feedforward stays within du_lim of what the saturated
    actuator delivered, |u_ff - psi| <= saturation + du_lim; learning from the commanded
    one, it winds up past the saturation, lap after lap (the moderate actuator of the
    robustness table, 20 continuous laps)."""
    world = DisturbanceParameters(heading_rate_max_deg_s=120.0, heading_saturation_deg=12.0)
    sat, du = math.radians(12.0), math.radians(case.params.du_lim_deg)
    excess = {}
    for logged in ("commanded", "applied"):
        sim = disturbed_simulator(case, world, 0, logged_input=logged)
        worst = []

        def on_lap(lap, worst=worst):
            flown, s_mid = lap.trajectory.flown, case.ilc.s_steps
            order = np.argsort(flown.path_position)
            psi = np.interp(s_mid, flown.path_position[order], flown.state[order, 3])
            u_next = lap.update.reference.feedforward(s_mid)[:, 0]
            worst.append(float(np.max(np.abs(u_next - psi))) - sat)

        run_laps(sim, case.ilc, case.initial_reference, case.initial_state, 20, "continuous",
                 on_lap, keep_laps=1)
        excess[logged] = worst
    # measured: 'applied' 0.015 rad (du_lim 0.0175) from lap 10 on; 'commanded' 0.15 rad at
    # lap 10, 0.90 at lap 20 (2.9 rad at lap 100). The heading at the step middles is
    # interpolated from the lap flown (1 ms samples): 1e-3 rad of slack
    assert max(excess["applied"]) <= du + 1e-3
    assert excess["commanded"][-1] > 0.5
    assert excess["commanded"][-1] > excess["commanded"][9] + 0.3  # growing: wind-up


def test_actuator_limits_name_bad_values():
    with pytest.raises(ConfigurationError, match="rate_max"):
        ActuatorLimits([0.0], [1.0], [3])
    with pytest.raises(ConfigurationError, match="one value per input"):
        ActuatorLimits([1.0, 2.0], [1.0], [3])


# --- mismatch and wind -------------------------------------------------------------------------

def test_flown_dynamics_is_eq27_with_the_polar_scaled(case):
    """awe_flown_dynamics at scale 1 is awe_dynamics bit for bit; at scale c the speed
    equation is (c V_ss(psi) - v) / tau_v (checked against the polar's own V_ss)."""
    x = np.array([1.0, -2.0, 8.5, 0.7])
    u = np.array([0.9])
    packed = case.polar.packed()
    base = np.concatenate([[1.0, 1.0, 0.1], packed])
    a, b = np.empty(4), np.empty(4)
    awe_flown_dynamics(x, u, base, a)
    awe_dynamics(x, u, np.concatenate([[1.0, 0.1], packed]), b)
    assert np.array_equal(a, b)
    scaled = np.concatenate([[1.2, 1.3, 0.08], packed])
    awe_flown_dynamics(x, u, scaled, a)
    vss = float(case.polar.speed(0.7))
    assert a[2] == pytest.approx((1.2 * vss - 8.5) / 1.3, rel=1e-14)
    assert a[3] == pytest.approx((0.9 - 0.7) / 0.08, rel=1e-14)


def test_mismatch_changes_the_flown_lap_while_the_model_stays(case):
    """A 20 % faster polar makes the kite fly ~20 % faster (steady speed scales with the
    polar; the mean over the lap within 3 %, lap 1 starts at the model's speed); the ILC's
    plant keeps the model's parameters."""
    model_params = case.ilc.plant.compiled.params.copy()
    sim, lap = _lap(case, DisturbanceParameters(mismatch_polar=0.2, mismatch_tau_v=-0.3,
                                                mismatch_tau_psi=0.3))
    clean = case.simulator.simulate_lap(case.initial_state, case.initial_reference)
    assert lap.lap_time < clean.lap_time * 0.9
    assert lap.flown.state[:, 2].mean() / clean.state[:, 2].mean() == pytest.approx(1.2,
                                                                                    abs=0.03)
    assert np.array_equal(case.ilc.plant.compiled.params, model_params)
    flown = sim.simulator.plant.compiled.params
    assert flown[:3] == pytest.approx([1.2, 0.7, 0.13])


def test_wind_schedule_ramps_walks_within_its_bound_and_gusts(case):
    """The lap's wind level moves by the ramp each lap and stops at w0 (1 + bound); a walk
    stays inside the bound; gusts scale the polar by (level + gust) / w0 with the gusts'
    standard deviation (24,000 steps with 0.8 s correlation: ~190 independent values, 7 %
    relative standard error; bound 30 %)."""
    w0, rng = 4.0, np.random.default_rng(0)
    ramp = WindSchedule(w0, DisturbanceParameters(wind_ramp_frac_per_lap=0.075,
                                                  wind_bound_frac=0.2))
    levels = []
    for k in range(5):
        ramp.values(rng, k, 10, 0.005)
        levels.append(ramp.info()["wind_level_mps"])
    assert levels == pytest.approx([4.0, 4.3, 4.6, 4.8, 4.8])
    walk = WindSchedule(w0, DisturbanceParameters(wind_walk_frac=0.125, wind_bound_frac=0.1))
    for k in range(200):
        index, values = walk.values(rng, k, 10, 0.005)
        assert 0.9 * w0 - 1e-12 <= walk.level <= 1.1 * w0 + 1e-12
        assert values[0, 0] == pytest.approx(walk.level / w0)
    gusts = WindSchedule(w0, DisturbanceParameters(gust_std_mps=0.4, mismatch_polar=0.1))
    index, values = gusts.values(rng, 0, 24_000, 0.005)
    assert index.tolist() == [0] and values.shape == (24_000, 1)
    assert np.std(values[:, 0] / 1.1 * w0) == pytest.approx(0.4, rel=0.3)
    gusts.advance(3000)
    assert gusts.info()["wind_mps"] == pytest.approx(np.mean(values[:3000, 0] / 1.1 * w0))


def test_ear_of_a_disturbed_lap_uses_the_lap_wind(case):
    """A steady 10 % stronger wind makes the kite ~10 % faster; with the lap's wind the EAR
    stays within 1 % of the undisturbed lap's (v / w is what it depends on; the lap starts at
    its steady speed, else the 1 s speed transient costs 1.7 %), with w0 it would read >15 %
    higher."""
    from flexilc.cases.awe import energy_augmentation_ratio, lap_metrics
    from flexilc.core import LapResult

    sim = disturbed_simulator(case, DisturbanceParameters(wind_ramp_frac_per_lap=0.1,
                                                          wind_bound_frac=0.1), 0)
    sim.simulate_lap(case.initial_state, case.initial_reference)  # lap 1 at w0
    start = case.initial_state * [1, 1, 1.1, 1]  # at the stronger wind's steady speed
    lap = sim.simulate_lap(start, case.initial_reference)  # lap 2 at 4.4 m/s
    assert lap.info["wind_mps"] == pytest.approx(4.4)
    clean = case.simulator.simulate_lap(case.initial_state, case.initial_reference)
    ear = flown_lap_metrics(case, LapResult(2, lap, case.initial_reference, None)).ear
    ear_clean = lap_metrics(case, LapResult(1, clean, case.initial_reference, None)).ear
    assert ear == pytest.approx(ear_clean, rel=0.01)
    naive = energy_augmentation_ratio(lap.flown.time, lap.flown.state[:, 2], 4.0)
    assert naive > 1.15 * ear_clean


# --- logging -----------------------------------------------------------------------------------

def test_logging_drops_and_jitters_and_the_update_still_runs(case):
    """About 30 % of the samples are dropped (binomial: ~3,000 samples, standard error 0.8 %;
    bound 4 %), never the first or the last two; the stamps move by at most the jitter and
    still increase; the update accepts the log."""
    d = DisturbanceParameters(log_drop_fraction=0.3, log_jitter_s=0.002)
    _, lap = _lap(case, d)
    flown = lap.flown
    kept = len(lap.time) / len(flown.time)
    assert kept == pytest.approx(0.7, abs=0.04)
    assert np.array_equal(lap.state[-2:], flown.state[-2:])
    assert np.array_equal(lap.state[0], flown.state[0])
    assert np.all(np.diff(lap.time) > 0)
    true_time = flown.time[np.searchsorted(flown.path_position, lap.path_position)]
    assert np.abs(lap.time - true_time).max() <= 0.002 + 1e-12
    assert np.abs(lap.time - true_time).max() > 0.0015
    update = case.ilc.update(lap, case.initial_reference, case.initial_state)
    assert update.lp.status == "Optimal"


def test_logging_defects_name_bad_values():
    with pytest.raises(ConfigurationError, match="drop_fraction"):
        LoggingDefects(drop_fraction=0.95)
    case = build_awe_case()
    with pytest.raises(ConfigurationError, match="half the sample spacing"):
        DisturbedSimulator(case.simulator, logging=LoggingDefects(jitter_s=0.003))


# --- off by default, seeds, continuous hand-over ----------------------------------------------

def test_off_by_default_is_the_undisturbed_simulator_bit_for_bit(case):
    """Nothing on: the case's own simulator; an empty LapDisturbance and a DisturbedSimulator
    with no part give the undisturbed lap bit for bit."""
    assert not DisturbanceParameters().active
    assert disturbed_simulator(case, DisturbanceParameters(), 5) is case.simulator
    assert load_config(None).disturbance == DisturbanceParameters()
    clean = case.simulator.simulate_lap(case.initial_state, case.initial_reference)
    measured, flown = case.simulator.simulate_disturbed_lap(
        case.initial_state, case.initial_reference, 0.0, None, LapDisturbance())
    wrapped = DisturbedSimulator(case.simulator, seed=3).simulate_lap(
        case.initial_state, case.initial_reference)
    for lap in (measured, flown, wrapped):
        for name in ("time", "state", "input", "path_position"):
            assert np.array_equal(getattr(lap, name), getattr(clean, name))


def test_same_seed_same_numbers_other_seed_other_numbers():
    """A fresh case each run: the LP restarts from the previous lap's basis, so a run that
    follows another in the same updater may land on another vertex of a degenerate LP."""
    def run(seed):
        case = build_awe_case()
        sim = disturbed_simulator(case, EVERYTHING, seed)
        result = run_laps(sim, FilteredILC(case.ilc, 2.0), case.initial_reference,
                          case.initial_state, 3, "continuous", on_update_error="keep_feedforward")
        assert result.error is None
        return [(lap.trajectory.state, lap.trajectory.flown.state,
                 lap.update.reference.feedforward.values) for lap in result.laps]

    a, b, c = run(4), run(4), run(5)
    for x, y in zip(a, b, strict=True):
        assert all(np.array_equal(p, q) for p, q in zip(x, y, strict=True))
    assert not np.array_equal(a[-1][1], c[-1][1])


def test_parts_have_independent_streams(case):
    """Turning logging defects on does not change the noise drawn (one stream each)."""
    _, noisy = _lap(case, NOISE, seed=2)
    _, both = _lap(case, replace(NOISE, log_drop_fraction=0.2), seed=2)
    assert np.array_equal(noisy.flown.state, both.flown.state)


def test_continuous_laps_go_on_from_the_true_state(case):
    """The log ends at a noisy state; the plant goes on from its true one."""
    sim = disturbed_simulator(case, NOISE, 0)
    result = run_laps(sim, FilteredILC(case.ilc, 2.0), case.initial_reference,
                      case.initial_state, 2, "continuous")
    first, second = (lap.trajectory for lap in result.laps)
    assert np.array_equal(second.flown.state[second.n_lead_in], first.flown.state[-1])
    assert not np.array_equal(second.flown.state[second.n_lead_in], first.state[-1])
    assert np.array_equal(second.flown.state[0], first.flown.state[-2])


def test_python_loop_flies_the_same_disturbed_lap(case):
    """The loop's Python source (plants and feedback in Python) gives the compiled loop's
    disturbed lap to rounding (1e-9 m: as the undisturbed loop is tested)."""
    plant = awe_flown_plant(case.polar, 1.1, 0.09, 1.0)
    disturbance = LapDisturbance(
        noise=np.random.default_rng(0).normal(0, 0.01, (30_000, 4)), param_index=[0],
        param_values=np.linspace(1.0, 1.1, 4000).reshape(-1, 1), rate_max=[2.0],
        saturation=[0.2], saturation_state=[3])
    laps = []
    for compiled in (True, False):
        sim = ClosedLoopSimulator(plant, case.pursuit.feedback, compiled=compiled)
        laps.append(sim.simulate_disturbed_lap(case.initial_state, case.initial_reference,
                                               0.0, None, disturbance))
    (m1, f1), (m2, f2) = laps
    assert len(m1.time) == len(m2.time)
    assert np.abs(f1.state - f2.state).max() < 1e-9
    assert np.abs(m1.input - m2.input).max() < 1e-9


def test_lap_disturbance_names_bad_shapes(case):
    sim = case.simulator
    with pytest.raises(ConfigurationError, match="noise"):
        sim.simulate_disturbed_lap(case.initial_state, case.initial_reference,
                                   disturbance=LapDisturbance(noise=np.zeros((5, 3))))
    with pytest.raises(ConfigurationError, match="param_index"):
        sim.simulate_disturbed_lap(case.initial_state, case.initial_reference,
                                   disturbance=LapDisturbance(param_index=[99],
                                                              param_values=[[1.0]]))
    with pytest.raises(ConfigurationError, match="one value per input"):
        sim.simulate_disturbed_lap(case.initial_state, case.initial_reference,
                                   disturbance=LapDisturbance(rate_max=[1.0, 1.0],
                                                              saturation=[1.0, 1.0],
                                                              saturation_state=[3, 3]))


# --- configuration -----------------------------------------------------------------------------

@pytest.mark.parametrize("item, named", [
    ("disturbance.noise_position_m=-0.1", "disturbance.noise_position_m"),
    ("disturbance.mismatch_tau_v=0.6", "disturbance.mismatch_tau_v"),
    ("disturbance.gust_cutoff_hz=0", "disturbance.gust_cutoff_hz"),
    ("disturbance.wind_ramp_frac_per_lap=0.2", "disturbance.wind_ramp_frac_per_lap"),
    ("disturbance.log_drop_fraction=1.0", "disturbance.log_drop_fraction"),
    ("disturbance.log_jitter_s=0.0025", "disturbance.log_jitter_s"),
    ("disturbance.wind_walk_frac=true", "disturbance.wind_walk_frac"),
    ("ilc.lap_filter_hz=-1", "ilc.lap_filter_hz"),
    ("ilc.lap_filter_hz=100", "ilc.lap_filter_hz"),
])
def test_bad_disturbance_values_are_named(item, named):
    with pytest.raises(ConfigurationError, match=named.replace(".", r"\.")):
        load_config(None, [item])


def test_disturbance_keys_round_trip_through_config_toml(tmp_path):
    config = load_config(None, ["disturbance.gust_std_mps=0.3", "disturbance.seed=4",
                                "ilc.lap_filter_hz=2.5", "disturbance.mismatch_polar=-0.2",
                                "ilc.logged_input=applied"])
    path = tmp_path / "config.toml"
    path.write_text(config.to_toml())
    assert load_config(path) == config
    assert config.disturbance.active and config.lap_filter_hz == 2.5
    assert config.logged_input == "applied"


# --- filtering ---------------------------------------------------------------------------------

def test_filter_lap_removes_noise_bridges_gaps_and_keeps_s_increasing():
    """A 0.2 Hz sine plus white noise (std 0.05), 30 % of the samples dropped and the stamps
    jittered: the 2 Hz zero-phase low-pass is within 0.03 of the sine away from the ends and
    0.012 rms (the noise left in its band: 0.05 sqrt(2 Hz / 100 Hz) = 0.007 rms, the maximum
    of ~1,300 correlated values about 3 times that), and the noisy path position (it steps
    back about once in five samples) comes out strictly increasing."""
    rng = np.random.default_rng(1)
    t = np.arange(0, 10, 0.005)
    keep = np.r_[True, rng.random(len(t) - 2) > 0.3, True]
    t = t[keep] + np.r_[0.0, rng.uniform(-0.002, 0.002, keep.sum() - 2), 0.0]
    x = np.stack([np.sin(2 * np.pi * 0.2 * t) + 0.05 * rng.standard_normal(len(t)), t], axis=1)
    s = t / 10 + 2e-4 * rng.standard_normal(len(t))
    assert not np.all(np.diff(s) > 0)
    noisy = LapRecord(t, x, np.zeros(len(t)))
    out = filter_lap(LapRecord(t, x, np.zeros(len(t)), s), 2.0)
    middle = (out.time > 1) & (out.time < 9)
    error = out.state[middle, 0] - np.sin(2 * np.pi * 0.2 * out.time[middle])
    assert np.abs(error).max() < 0.03 and np.sqrt(np.mean(error**2)) < 0.012
    assert np.all(np.diff(out.path_position) > 0) and np.all(np.diff(out.time) > 0)
    assert out.time[0] == t[0] and out.time[-1] == t[-1]
    assert filter_lap(noisy, 2.0).path_position is None
    with pytest.raises(ConfigurationError, match="Nyquist"):
        filter_lap(noisy, 150.0)
    with pytest.raises(ConfigurationError, match="order"):
        filter_lap(noisy, 2.0, order=0)


def test_filter_makes_a_noisy_lap_usable(case):
    """Without the filter, the measured path position of a noisy lap steps back and the update
    refuses the lap; with it, the update solves and predicts the lap flown next."""
    _, lap = _lap(case, NOISE)
    with pytest.raises(FlexILCError, match="not increasing"):
        case.ilc.update(lap, case.initial_reference, case.initial_state)
    update = FilteredILC(case.ilc, 2.0).update(lap, case.initial_reference,
                                               case.initial_state)
    assert update.lp.status == "Optimal"
    assert update.timings_ms["filter"] > 0
    assert update.total_ms >= update.timings_ms["filter"]


def test_filter_on_an_angle_column_unwraps_it():
    t = np.arange(0, 5, 0.01)
    angle = (3.0 + 0.5 * t + np.pi) % (2 * np.pi) - np.pi  # wraps once
    lap = LapRecord(t, np.stack([angle, t], axis=1), np.zeros(len(t)))
    out = filter_lap(lap, 2.0, angle_columns=[0])
    want = (3.0 + 0.5 * out.time + np.pi) % (2 * np.pi) - np.pi
    wrapped = (out.state[:, 0] - want + np.pi) % (2 * np.pi) - np.pi
    assert np.abs(wrapped).max() < 1e-3


def test_zero_phase_lowpass_is_scipys_sosfiltfilt():
    """The filter with its initial state computed once equals scipy's sosfiltfilt (1e-12)."""
    from scipy.signal import butter, sosfilt_zi, sosfiltfilt

    from flexilc.core.filtering import zero_phase_lowpass

    x = np.random.default_rng(2).standard_normal((500, 3)).cumsum(axis=0)
    sos = butter(2, 0.05, output="sos")
    mine = zero_phase_lowpass(x, sos, sosfilt_zi(sos), 40)
    assert np.abs(mine - sosfiltfilt(sos, x, axis=0, padtype="odd", padlen=40)).max() < 1e-12


def test_filtered_ends_average_the_noise():
    """Reflected about a line fitted to the pad + 1 = 39 samples at each end (5 Hz at
    200 Hz), the filtered end values keep about 2 / sqrt(39) = 0.32 of white noise (a fitted
    line's end value), where scipy's odd extension keeps the end sample's. Over 40 ends of
    std 0.1: rms below 0.05, and below 60 % of the odd extension's."""
    from scipy.signal import butter, sosfiltfilt

    rng = np.random.default_rng(5)
    t = np.arange(0, 2, 0.005)
    sos = butter(2, 5.0 / 100.0, output="sos")
    fit, odd = [], []
    for _ in range(20):
        x = 0.3 * t + 0.1 * rng.standard_normal(len(t))
        out = filter_lap(LapRecord(t, np.stack([x, x], axis=1), np.zeros(len(t))), 5.0)
        fit += [out.state[0, 0], out.state[-1, 0] - 0.3 * t[-1]]
        plain = sosfiltfilt(sos, x, padtype="odd", padlen=38)
        odd += [plain[0], plain[-1] - 0.3 * t[-1]]
    rms_fit, rms_odd = np.sqrt(np.mean(np.square(fit))), np.sqrt(np.mean(np.square(odd)))
    assert rms_fit < 0.05 and rms_fit < 0.6 * rms_odd


def test_filtered_ilc_can_leave_the_feedforward_unfiltered(case):
    """feedback_only: the input handed on is u_ff(s) + lowpass(u - u_ff(s)); a lap flown
    with no feedback at all keeps the reference's feedforward exactly (to 1e-12 rad), where
    filtering the whole input rounds the bang-bang steps of a learned feedforward off."""
    from types import SimpleNamespace

    from flexilc.core import Feedforward, Reference

    seen = []

    class Recorder:
        plant = case.ilc.plant

        def update(self, lap, reference, next_initial_state=None):
            seen.append(lap)
            return SimpleNamespace(timings_ms={"total": 0.0})

    steps = 200
    jagged = 0.1 * (-1.0) ** np.arange(steps)[:, None]  # bang-bang along the path
    reference = Reference(case.path, Feedforward(jagged, 0.0025, 0.005, "linear"))
    t = np.linspace(0.0, 15.0, 3001)
    s = np.linspace(-0.001, 1.001, 3001)
    lap = LapRecord(t, np.zeros((3001, 4)) + s[:, None], reference.feedforward(s), s)
    FilteredILC(Recorder(), 5.0, feedback_only=True).update(lap, reference)
    FilteredILC(Recorder(), 5.0).update(lap, reference)
    kept, rounded = seen
    assert np.abs(kept.input - reference.feedforward(kept.path_position)).max() < 1e-12
    assert np.abs(rounded.input - reference.feedforward(rounded.path_position)).max() > 0.05
