"""The AWE case of the paper (flexilc.cases.awe): plant, polars, simulator, metrics, runs, errors.

Numbers these tests are held to, measured on the defaults (figure-8, Table I, MODEL.md):

* lap 1 (plain pure pursuit): 2959 samples, lap time 14.790 s, EAR 12.9530, max distance to
  the path 0.0686 m -- in the band of two independent implementations (14.76-14.79 s,
  EAR 12.95-13.00, 0.07 m);
* compiled kernel vs pure Python: states agree to 1.2e-14 (lap 1) and 2.1e-14 (a SplinePath
  reference with drift and a lead-in sample), same number of samples;
* 6 laps, EAR by lap: discrete 12.95, 13.16, 13.35, 13.51, 13.67, 13.83; continuous 12.95,
  13.20, 13.41, 13.58, 13.73, 13.88; lap time 14.79 s -> 13.70 s (discrete), 13.675 s
  (continuous);
* analytic plant Jacobians vs central differences (h = 1e-6): worst 3.2e-9; a 5-degree polar
  table reproduces the smooth polar to 7.3e-6 m/s (speed) and 2.6e-4 m/s/rad (slope).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from numpy.testing import assert_allclose

from flexilc import (
    ConfigurationError,
    Feedforward,
    FlexILCError,
    InfeasibleUpdateError,
    PathLostError,
    Reference,
    SplinePath,
    run_laps,
)
from flexilc.cases.awe import (
    AWEParameters,
    ParametricPolar,
    TabulatedPolar,
    awe_plant,
    build_awe_case,
    closest_approach,
    energy_augmentation_ratio,
    lap_metrics,
    passes_through_box,
    power_augmentation_ratio,
    run_awe,
    time_average,
)

SMOOTH_POLAR = ParametricPolar(vmax=10.0, a=0.5, k=0.3)
TABLE_HEADINGS_DEG = np.arange(0.0, 360.0, 5.0)


def write_polar_csv(path, headings, speeds, header="heading_deg,speed_mps"):
    lines = [header] + [f"{float(h)!r},{float(v)!r}"
                      for h, v in zip(headings, speeds, strict=True)]
    path.write_text("\n".join(lines) + "\n")
    return path


@pytest.fixture(scope="module")
def table_csv(tmp_path_factory):
    """The smooth polar (k = 0.3) sampled every 5 degrees, as a CSV file."""
    speeds = SMOOTH_POLAR.speed(np.deg2rad(TABLE_HEADINGS_DEG))
    return write_polar_csv(tmp_path_factory.mktemp("polar") / "polar.csv",
                           TABLE_HEADINGS_DEG, speeds)


@pytest.fixture(scope="module")
def default_run():
    """Lap 1 of the default case: pure pursuit on the nominal figure-8."""
    return run_awe(laps=1)


def central_differences(plant, x, u, h=1e-6):
    """df/dx, df/du by central differences, shapes (..., 4, 4), (..., 4, 1)."""
    fd_x = np.stack([(plant.dynamics(x + h * e, u) - plant.dynamics(x - h * e, u)) / (2 * h)
                     for e in np.eye(4)], axis=-1)
    fd_u = np.stack([(plant.dynamics(x, u + h * e) - plant.dynamics(x, u - h * e)) / (2 * h)
                     for e in np.eye(1)], axis=-1)
    return fd_x, fd_u


# ----------------------------------------------------------------- plant and polars


@pytest.mark.parametrize("which", ["parametric_k0.3", "tabulated"])
def test_plant_jacobians_match_finite_differences(which, table_csv):
    """Analytic Jacobians of eq. (27) vs central differences.

    h = 1e-6 on |f| <= 10: truncation ~h^2 |f'''| ~ 1e-11, round-off ~eps |f| / h ~ 2e-9
    (measured worst 3.2e-9); atol 1e-6 is far below any real error term (O(0.1) and up).
    The table is a C2 spline, so its third derivative is bounded and the same bound holds.
    """
    polar = SMOOTH_POLAR if which.startswith("parametric") else TabulatedPolar.from_csv(table_csv)
    plant = awe_plant(polar, tau_v=1.3, tau_psi=0.07)
    rng = np.random.default_rng(7)
    x = np.column_stack([rng.normal(size=60) * 20, rng.normal(size=60) * 5,
                         rng.uniform(2.0, 12.0, 60), rng.uniform(-8.0, 8.0, 60)])
    u = rng.uniform(-8.0, 8.0, (60, 1))
    dfdx, dfdu = plant.jacobians(x, u)
    fd_x, fd_u = central_differences(plant, x, u)
    assert dfdx.shape == (60, 4, 4) and dfdu.shape == (60, 4, 1)
    assert_allclose(dfdx, fd_x, rtol=0, atol=1e-6)
    assert_allclose(dfdu, fd_u, rtol=0, atol=1e-6)
    # the polar term is really exercised (k > 0 makes it asymmetric and non-zero)
    assert np.max(np.abs(dfdx[:, 2, 3])) > 1.0


@pytest.mark.parametrize("polar", [ParametricPolar(), SMOOTH_POLAR,
                                   ParametricPolar(vmax=7.0, a=0.2, k=0.8)])
def test_parametric_polar_derivative(polar):
    """derivative() vs central differences (h = 1e-5: error ~h^2 |V'''| / 6 ~ 1e-9)."""
    psi = np.linspace(-2 * np.pi, 2 * np.pi, 1001)
    h = 1e-5
    fd = (polar.speed(psi + h) - polar.speed(psi - h)) / (2 * h)
    assert_allclose(polar.derivative(psi), fd, rtol=0, atol=1e-7)


def test_parametric_polar_shape():
    """MODEL.md: 10 m/s level, 5 m/s straight up or down with k = 0; k > 0 slows the climb."""
    polar = ParametricPolar()
    assert_allclose(polar.speed(np.array([0.0, np.pi, np.pi / 2, -np.pi / 2])),
                    [10.0, 10.0, 5.0, 5.0], atol=1e-12)
    assert SMOOTH_POLAR.speed(np.pi / 2) < SMOOTH_POLAR.speed(-np.pi / 2)


def test_tabulated_polar_from_csv_reproduces_smooth_polar(table_csv):
    """A 5-degree table through a smooth polar: interpolation error ~h^4 |V''''| / 384 ~ 1e-5.

    Measured: 7.3e-6 m/s in speed, 2.6e-4 m/s/rad in slope (one order lower); tolerances
    1e-4 and 1e-3. The table's own derivative() is its exact slope (FD at h = 1e-6: 2.4e-9).
    """
    polar = TabulatedPolar.from_csv(table_csv)
    psi = np.linspace(-7.0, 7.0, 2001)  # beyond one turn both ways: periodic in heading
    assert_allclose(polar.speed(psi), SMOOTH_POLAR.speed(psi), rtol=0, atol=1e-4)
    assert_allclose(polar.derivative(psi), SMOOTH_POLAR.derivative(psi), rtol=0, atol=1e-3)
    h = 1e-6
    fd = (polar.speed(psi + h) - polar.speed(psi - h)) / (2 * h)
    assert_allclose(polar.derivative(psi), fd, rtol=0, atol=1e-6)


def test_tabulated_polar_accepts_any_order_and_span(tmp_path):
    """Headings in -180..175, shuffled, give the same polar as 0..355 in order."""
    rng = np.random.default_rng(3)
    headings = TABLE_HEADINGS_DEG - 180.0
    order = rng.permutation(len(headings))
    speeds = SMOOTH_POLAR.speed(np.deg2rad(headings))
    shuffled = TabulatedPolar.from_csv(
        write_polar_csv(tmp_path / "p.csv", headings[order], speeds[order]))
    reference = TabulatedPolar(TABLE_HEADINGS_DEG, SMOOTH_POLAR.speed(np.deg2rad(
        TABLE_HEADINGS_DEG)))
    psi = np.linspace(-4.0, 4.0, 401)
    assert_allclose(shuffled.speed(psi), reference.speed(psi), rtol=0, atol=1e-12)


@pytest.mark.parametrize(
    ("header", "speeds", "match"),
    [
        ("heading_deg,speed", None, "heading_deg, speed_mps"),  # missing column
        ("angle,speed_mps", None, "heading_deg, speed_mps"),
        ("heading_deg,speed_mps", "zero", "positive"),  # non-positive speed
        ("heading_deg,speed_mps", "negative", "positive"),
        ("heading_deg,speed_mps", "text", "polar CSV"),  # not a number
    ],
)
def test_polar_csv_errors(tmp_path, header, speeds, match):
    v = list(SMOOTH_POLAR.speed(np.deg2rad(TABLE_HEADINGS_DEG)))
    if speeds == "zero":
        v[3] = 0.0
    elif speeds == "negative":
        v[10] = -1.0
    rows = [header] + [f"{h},{s}" for h, s in zip(TABLE_HEADINGS_DEG, v, strict=True)]
    if speeds == "text":
        rows[5] = "20.0,fast"
    csv = tmp_path / "bad.csv"
    csv.write_text("\n".join(rows) + "\n")
    with pytest.raises(ConfigurationError, match=match):
        TabulatedPolar.from_csv(csv)


def test_polar_csv_missing_file(tmp_path):
    with pytest.raises(ConfigurationError, match="cannot read"):
        TabulatedPolar.from_csv(tmp_path / "nope.csv")


# ----------------------------------------------------------------- compiled vs Python


def assert_same_trajectory(a, b):
    """Compiled and Python laps: same samples, states to 1e-9.

    Both run the same floating-point operations in the same order (measured differences
    1e-14, a few ulps from libm); 1e-9 absorbs round-off growth over ~3000 RK4 steps
    while any algorithmic difference (a step, a held input, a projection) shows at 1e-4+.
    """
    assert a.state.shape == b.state.shape
    assert a.n_lead_in == b.n_lead_in
    assert a.lap_time == pytest.approx(b.lap_time, abs=1e-12)
    assert_allclose(a.time, b.time, rtol=0, atol=1e-12)
    assert_allclose(a.state, b.state, rtol=0, atol=1e-9)
    assert_allclose(a.input, b.input, rtol=0, atol=1e-9)
    assert_allclose(a.path_position, b.path_position, rtol=0, atol=1e-9)


@pytest.mark.parametrize("polar", ["parametric", "table"])
def test_compiled_simulator_matches_python_lap1(polar, table_csv):
    params = AWEParameters(polar_csv=str(table_csv)) if polar == "table" else AWEParameters()
    fast = build_awe_case(params, compiled=True)
    slow = build_awe_case(params, compiled=False)
    a = fast.simulator.simulate_lap(fast.initial_state, fast.initial_reference)
    b = slow.simulator.simulate_lap(slow.initial_state, slow.initial_reference)
    assert len(a.time) > 2500  # a whole lap (2959 samples with the parametric polar)
    assert_same_trajectory(a, b)


def test_compiled_simulator_matches_python_spline_reference_with_lead_in():
    """A learned reference (SplinePath with drift) flown from the previous lap's end."""
    fast, slow = build_awe_case(compiled=True), build_awe_case(compiled=False)
    lap1 = fast.simulator.simulate_lap(fast.initial_state, fast.initial_reference)
    update = fast.ilc.update(lap1, fast.initial_reference, lap1.state[-1])
    reference = update.reference
    assert isinstance(reference.path, SplinePath)
    assert np.linalg.norm(reference.path.drift) > 1e-3  # a predicted lap does not close
    x0 = lap1.state[-1]
    s_guess = float(lap1.path_position[-1]) - 1.0
    lead_in = (lap1.state[-2], lap1.input[-2])
    a = fast.simulator.simulate_lap(x0, reference, s_guess, lead_in)
    b = slow.simulator.simulate_lap(x0, reference, s_guess, lead_in)
    assert a.n_lead_in == 1 and a.time[0] == pytest.approx(-fast.params.dt_s)
    assert a.path_position[0] < 0.0 <= a.path_position[1]
    assert_same_trajectory(a, b)


# ----------------------------------------------------------------- lap 1 and short runs


def test_lap1_default_case(default_run):
    """Plain pure pursuit on the nominal figure-8 (see module docstring for the bands)."""
    case, result = default_run
    m = lap_metrics(case, result.laps[0])
    assert 14.76 <= m.lap_time_s <= 14.80
    assert 12.95 <= m.ear <= 13.00
    assert m.max_path_distance_m < 0.1
    assert m.waypoints_inside == 4
    assert m.lp_status == "Optimal"
    assert case.path.length() == pytest.approx(124.8, abs=0.1)  # MODEL.md: about 124.8 m


@pytest.mark.parametrize("mode", ["discrete", "continuous"])
def test_short_run_learns(mode):
    case, result = run_awe(laps=6, mode=mode)
    assert result.completed, result.error
    metrics = [lap_metrics(case, lap) for lap in result.laps]
    assert len(metrics) == 6
    assert [m.lp_status for m in metrics] == ["Optimal"] * 6
    ear = np.array([m.ear for m in metrics])
    lap_time = np.array([m.lap_time_s for m in metrics])
    performance = np.array([m.performance_index for m in metrics])
    assert np.all(np.diff(ear) > 0), ear
    assert np.all(np.diff(lap_time) < 0), lap_time
    assert np.all(np.diff(performance) > 0), performance
    assert ear[-1] / ear[0] > 1.05  # measured +6.7 % (discrete), +7.1 % (continuous)
    if mode == "discrete":
        assert [m.waypoints_inside for m in metrics] == [4] * 6
    # every lap stays close to the path it was given
    assert max(m.max_path_distance_m for m in metrics) < 0.1


def test_runs_are_deterministic():
    (case_a, run_a), (case_b, run_b) = run_awe(laps=3), run_awe(laps=3)
    assert len(run_a.laps) == len(run_b.laps) == 3
    for lap_a, lap_b in zip(run_a.laps, run_b.laps, strict=True):
        # update_ms is wall time, the only field that may differ
        ma = dataclasses.replace(lap_metrics(case_a, lap_a), update_ms=0.0)
        mb = dataclasses.replace(lap_metrics(case_b, lap_b), update_ms=0.0)
        assert ma == mb
        np.testing.assert_array_equal(lap_a.trajectory.state, lap_b.trajectory.state)
        np.testing.assert_array_equal(lap_a.update.lp.du, lap_b.update.lp.du)


# ----------------------------------------------------------------- metrics


def test_power_augmentation_ratio_formula():
    v = np.array([0.0, 4.0, 6.0, 10.0])
    wind = 4.0
    expected = ((wind**2 + v**2) / wind**2) ** 1.5  # 1, 2^1.5, 3.25^1.5, 7.25^1.5
    assert_allclose(power_augmentation_ratio(v, wind), expected, rtol=1e-14)
    assert_allclose(power_augmentation_ratio(v, wind)[:2], [1.0, 2.0 * math.sqrt(2.0)],
                    rtol=1e-14)


def test_energy_augmentation_ratio_of_constant_speed_is_par():
    t = np.sort(np.random.default_rng(0).uniform(0.0, 13.0, 200))  # uneven samples
    v = np.full_like(t, 8.3)
    assert_allclose(energy_augmentation_ratio(t, v, 4.0), power_augmentation_ratio(8.3, 4.0),
                    rtol=1e-13)
    # the time average is the trapezoidal rule: exact for a linear ramp
    assert time_average([0.0, 1.0, 3.0], [0.0, 1.0, 3.0]) == pytest.approx(1.5)


def test_closest_approach():
    line = [[0.0, 0.0], [10.0, 0.0], [10.0, 10.0]]
    assert closest_approach(line, [5.0, 3.0]) == pytest.approx(3.0)  # inside a segment
    assert closest_approach(line, [-3.0, -4.0]) == pytest.approx(5.0)  # past the first end
    assert closest_approach(line, [12.0, 5.0]) == pytest.approx(2.0)  # second segment
    assert closest_approach(line, [10.0, 10.0]) == pytest.approx(0.0)
    assert closest_approach([[1.0, 1.0]], [4.0, 5.0]) == pytest.approx(5.0)  # single point
    # a repeated point (zero-length segment) does not divide by zero
    assert closest_approach([[0.0, 0.0], [0.0, 0.0], [2.0, 0.0]], [1.0, 1.0]) == pytest.approx(1.0)


@pytest.mark.parametrize(
    ("points", "inside"),
    [
        ([[-1.0, -1.0], [1.0, 1.0]], True),  # diagonal through the box, no vertex inside
        ([[-1.0, 0.05], [1.0, 0.05]], True),  # horizontal through, no vertex inside
        ([[0.0, -1.0], [0.0, 1.0]], True),  # vertical (d_x = 0) inside the x slab
        ([[0.5, -1.0], [0.5, 1.0]], False),  # vertical outside the x slab
        ([[-1.0, 0.5], [1.0, 0.5]], False),  # passes above
        ([[-1.0, 0.0], [0.0, 1.0]], False),  # misses a corner diagonally
        ([[-1.0, -1.0], [-0.5, -0.5], [0.05, 0.05]], True),  # last vertex inside
        ([[-1.0, -1.0], [-0.5, -0.5]], False),  # stops short of the box
    ],
)
def test_passes_through_box(points, inside):
    assert passes_through_box(points, [-0.1, -0.1], [0.1, 0.1]) is inside


# ----------------------------------------------------------------- bad input and failures


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [({"tol_x_m": -1}, "tol_x_m"), ({"path_kind": "circle"}, "path_kind"),
     ({"dt_s": 0}, "dt_s"), ({"dt_s": float("nan")}, "dt_s"), ({"polar_a": 1.0}, "polar_a")],
)
def test_bad_parameters_name_the_field(kwargs, field):
    with pytest.raises(ConfigurationError, match=field):
        AWEParameters(**kwargs)


def test_path_lost_on_the_first_lap():
    """A 1e-6 m leash is broken at once: no lap completes, the samples so far are kept."""
    _, result = run_awe(AWEParameters(max_path_distance_m=1e-6), laps=3)
    assert isinstance(result.error, PathLostError)
    assert not result.completed
    assert result.laps == []
    assert result.error.trajectory is not None and len(result.error.trajectory.time) >= 1


def test_path_lost_after_a_good_lap_keeps_it():
    """The leash is tightened after lap 1: lap 1 and its update are kept, lap 2 fails."""
    case = build_awe_case()

    def tighten(lap):
        case.simulator.max_path_distance = 1e-6

    result = run_laps(case.simulator, case.ilc, case.initial_reference, case.initial_state,
                      4, "discrete", tighten)
    assert isinstance(result.error, PathLostError)
    assert len(result.laps) == 1
    assert result.laps[0].update is not None and result.laps[0].update.lp.status == "Optimal"
    assert result.laps[0].trajectory.lap_time == pytest.approx(14.79, abs=0.02)


def test_feedforward_far_off_loses_the_path():
    """Feedforward offset by 2.5 rad: the kite flies off (> 10 m) and the run says so."""
    case = build_awe_case()
    ff = case.initial_reference.feedforward
    bad = Reference(case.path, Feedforward(ff.values + 2.5, ff.s0, ff.ds))
    result = run_laps(case.simulator, case.ilc, bad, case.initial_state, 2)
    assert isinstance(result.error, PathLostError)
    assert result.laps == []
    tr = result.error.trajectory
    assert np.max(np.linalg.norm(tr.state[:, :2] - case.path.evaluate(tr.path_position),
                                 axis=1)) > 9.0


def test_infeasible_update_keeps_the_lap():
    """No input change allowed (du = 0) and 0.1 mm boxes: lap 1 misses by ~2 cm -> infeasible."""
    params = AWEParameters(du_lim_deg=0.0, tol_x_m=1e-4, tol_y_m=1e-4, waypoint_margin_m=0.0)
    case, result = run_awe(params, laps=3)
    assert isinstance(result.error, InfeasibleUpdateError)
    assert not result.completed
    assert len(result.laps) == 1
    lap = result.laps[0]
    assert lap.update is None
    assert lap.trajectory.lap_time == pytest.approx(14.79, abs=0.02)  # the lap was flown
    assert result.error.result is not None and result.error.result.status == "Infeasible"
    assert not result.error.result.success
    assert lap_metrics(case, lap).lp_status == "not solved"


def test_building_the_updater_loads_every_kernel_the_update_uses():
    # FlexibleTimeILC warms its kernels up when built, so the first lap boundary does not
    # wait for numba. In a fresh process (signatures from other tests would hide a miss):
    # two updates after construction, on the nominal and on a spline path, add no signature.
    import subprocess
    import sys

    script = (
        "from flexilc.cases.awe import build_awe_case\n"
        "import sys\n"
        "K, L, D, P = (sys.modules['flexilc.core.' + m] for m in\n"
        "              ('kernels', 'lifting', 'discretization', 'path_dynamics'))\n"
        "UPDATE_KERNELS = [K.interpolation_indices, K.interpolate_rows, K.evaluate_path_points,\n"
        "    K.regrid_on_normals, P._chain_rule, D._expm_stack,\n"
        "    L._adjoint, L._propagate]\n"
        "case = build_awe_case()\n"
        "before = [len(k.signatures) for k in UPDATE_KERNELS]\n"
        "ref, x0 = case.initial_reference, case.initial_state\n"
        "for _ in range(2):\n"
        "    lap = case.simulator.simulate_lap(x0, ref)\n"
        "    ref = case.ilc.update(lap, ref, x0).reference\n"
        "after = [len(k.signatures) for k in UPDATE_KERNELS]\n"
        "print(before, after)\n"
        "assert min(before) >= 1 and before == after, (before, after)\n"
    )
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True)
    assert done.returncode == 0, done.stdout + done.stderr


# ----------------------------------------------------------------- stored regression


def test_awe_regression_against_stored_reference():
    """A short default run against ``tests/data/awe_regression.npz`` (regenerate it with
    ``tests/data/make_awe_regression.py`` only for an intended, explained change).

    Bands: lap 1 is plain pure pursuit (no LP), smooth, so its states are compared raw to
    1e-9 (compiled and Python simulators agree to 1.2e-14; FMA contraction on another CPU is
    of that size too). Later laps go through LP vertex solutions, which may jump under
    rounding, so they are compared by metrics: lap time to one integration step (0.005 s),
    EAR and performance index to 1e-3 relative (learning 8 % slower -- the +24 % of 25 laps
    becoming +22 % -- moves lap 6's EAR, +6.7 %, by about 5e-3), waypoint misses to 1 cm,
    boxes exactly.
    """
    import sys
    from pathlib import Path as FilePath

    data_dir = FilePath(__file__).parent / "data"
    sys.path.insert(0, str(data_dir))
    try:
        from make_awe_regression import regression_data
    finally:
        sys.path.remove(str(data_dir))
    stored = np.load(data_dir / "awe_regression.npz")
    now = regression_data()
    assert set(now) == set(stored.files)
    assert_allclose(now["lap1_time_s"], stored["lap1_time_s"], rtol=0, atol=1e-12)
    assert_allclose(now["lap1_state"], stored["lap1_state"], rtol=0, atol=1e-9)
    assert_allclose(now["lap_time_s"], stored["lap_time_s"], rtol=0, atol=0.0051)
    assert_allclose(now["ear"], stored["ear"], rtol=1e-3)
    assert_allclose(now["performance_index"], stored["performance_index"], rtol=1e-3)
    assert_allclose(now["max_waypoint_miss_m"], stored["max_waypoint_miss_m"], rtol=0, atol=0.01)
    np.testing.assert_array_equal(now["waypoints_inside"], stored["waypoints_inside"])


def test_a_folded_prediction_is_told_apart():
    # a fold no longer raises (docs/learning.md): the re-gridding says so (None) and the
    # update halves its step or keeps the prediction's own parameterisation
    case = build_awe_case()
    lap = case.simulator.simulate_lap(case.initial_state, case.initial_reference)
    update = case.ilc.update(lap, case.initial_reference, case.initial_state)
    raw = (update.state_nominal + update.lp.dx).copy()
    assert case.ilc._to_path_coordinates(case.initial_reference.path, raw,
                                         update.input_nominal) is not None
    raw[[60, 61]] = raw[[61, 60]]  # two predicted points swapped: the path folds back
    assert case.ilc._to_path_coordinates(case.initial_reference.path, raw,
                                         update.input_nominal) is None


def test_previous_parameterization_puts_each_predicted_point_on_the_normal():
    # path_parameterization='previous': the next reference at s_q lies on the normal of the
    # path the lap was flown on, at s_q (the knots of the next path are exactly those points)
    case = build_awe_case()
    reference, x0 = case.initial_reference, case.initial_state
    for _ in range(3):
        lap = case.simulator.simulate_lap(x0, reference)
        update = case.ilc.update(lap, reference, x0)
        s = update.s_nodes
        base, tangent, _ = reference.path.evaluate_all(s)
        offset = update.reference.path.evaluate(s) - base
        along = np.sum(offset * tangent, axis=1) / np.linalg.norm(tangent, axis=1)
        # a few ulp of the ~25 m coordinates; the predicted points are up to ~3 m off the path
        assert np.abs(along).max() < 1e-10, np.abs(along).max()
        assert np.abs(offset).max() > 0.1  # (and the path did move)
        reference = update.reference


def test_a_nan_prediction_is_named_as_nan_not_as_a_fold():
    case = build_awe_case()
    lap = case.simulator.simulate_lap(case.initial_state, case.initial_reference)
    update = case.ilc.update(lap, case.initial_reference, case.initial_state)
    raw = (update.state_nominal + update.lp.dx).copy()
    raw[42, 2] = np.nan  # a speed, not a position: only the NaN check can see it
    with pytest.raises(FlexILCError, match="NaN or inf .*node 42"):
        case.ilc._to_path_coordinates(case.initial_reference.path, raw, update.input_nominal)
