"""The library checks what it is given (issue 8): a plant, a recorded lap and the LP's bounds.

Each defect is named where it is first seen -- the expected and the received shape, the first
bad sample and its time, the path range a lap covers against the one the update needs, the
input bound against the recorded input, the constraint that no admissible input change can
meet -- instead of a bare numpy error a lap later, an "Optimal" LP about half a lap, or a
kernel that writes past its arrays (a process abort).
"""

from __future__ import annotations

import dataclasses
import sys
import time
import warnings
from pathlib import Path as FilePath

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from numpy.testing import assert_allclose

from conftest import POLAR_A, TAU_PSI, TAU_V, VMAX, kite_dynamics, kite_jacobians, kite_plant
from flexilc import (
    JACOBIANS_SIGNATURE,
    ConfigurationError,
    EconomicLP,
    EconomicProblem,
    FlexibleTimeILC,
    FlexILCError,
    InfeasibleUpdateError,
    LapRecord,
    LinearObjective,
    Plant,
    RegionConstraint,
    reparameterize,
    typed_kernel,
    waypoint_box,
)
from flexilc.cases.awe import AWEParameters, build_awe_case
from flexilc.core.lap import SparseLapWarning, interpolation_weights

sys.path.insert(0, str(FilePath(__file__).resolve().parents[1]))  # repository root
from examples.unicycle.model import (  # noqa: E402
    VehicleParameters,
    unicycle_dynamics,
    unicycle_jacobians,
    unicycle_plant,
)


@pytest.fixture(scope="module")
def awe():
    """The AWE case and its first lap (on the initial reference)."""
    case = build_awe_case()
    lap = case.simulator.simulate_lap(case.initial_state, case.initial_reference)
    return case, lap


def _part(lap, keep) -> LapRecord:
    return LapRecord(lap.time[keep], lap.state[keep], lap.input[keep], lap.path_position[keep])


# ----------------------------------------------------------------------------------------
# 1. the plant


def _axis_first(x, u):
    """The kite of conftest with ``np.stack`` missing ``axis=-1``: shape (4, ...)."""
    v, psi = x[..., 2], x[..., 3]
    vss = VMAX * (1.0 - POLAR_A * np.sin(psi) ** 2)
    return np.stack([v * np.cos(psi), v * np.sin(psi), (vss - v) / TAU_V,
                     (u[..., 0] - psi) / TAU_PSI])


def test_a_dynamics_with_the_state_axis_first_is_refused_when_the_plant_is_built():
    # before: constructed, then the first update's compiled chain rule read and wrote past
    # its arrays ("double free or corruption", exit 134, or a segmentation fault)
    with pytest.raises(ConfigurationError, match=r"expected shape \(2, 4\).* \(4, 2\)"):
        Plant(_axis_first, 4, 1, (0, 1))
    with pytest.raises(ConfigurationError, match=r"expected shape \(2, 4\).* \(4, 2\)"):
        Plant(_axis_first, 4, 1, (0, 1), kite_jacobians)


def test_a_dynamics_with_a_wrong_number_of_components_is_refused():
    # before: a bare "operands could not be broadcast" from the first update
    with pytest.raises(ConfigurationError, match=r"expected shape \(4,\).* \(3,\)"):
        Plant(lambda x, u: kite_dynamics(x, u)[..., :3], 4, 1, (0, 1))
    with pytest.raises(ConfigurationError, match=r"n_states=5"):
        Plant(kite_dynamics, 5, 1, (0, 1), )


@pytest.mark.parametrize("bad", [
    lambda x, u: None,
    lambda x, u: "x_dot",
    lambda x, u: [x[..., 0], "a", x[..., 1], x[..., 2]],
    lambda x, u: np.full(x.shape, "a"),
    lambda x, u: kite_dynamics(x, u) + 1j,  # complex, not real, for a real state
])
def test_a_dynamics_returning_no_real_array_is_refused(bad):
    with pytest.raises(ConfigurationError, match="dynamics"):
        Plant(bad, 4, 1, (0, 1), kite_jacobians)


def test_a_dynamics_that_raises_at_the_probe_is_named():
    def needs_two_inputs(x, u):
        return kite_dynamics(x, u) + u[..., 1][..., None]

    with pytest.raises(ConfigurationError, match=r"IndexError.*probe") as info:
        Plant(needs_two_inputs, 4, 1, (0, 1))
    assert isinstance(info.value.__cause__, IndexError)


def test_a_dynamics_not_vectorised_over_leading_axes_is_refused():
    def first_row_input(x, u):  # u[0] instead of u[..., 0]: right for one sample only
        return kite_dynamics(x, np.broadcast_to(u[0], u.shape))

    with pytest.raises(ConfigurationError, match="vectorised"):
        Plant(first_row_input, 4, 1, (0, 1), kite_jacobians)


def test_a_dynamics_that_is_not_complex_safe_needs_its_own_jacobians():
    def real_only(x, u):  # np.asarray(..., float) drops the imaginary part of a complex step
        return kite_dynamics(np.asarray(x, dtype=float), np.asarray(u, dtype=float))

    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the probe itself warns of nothing
        with pytest.raises(ConfigurationError, match="complex"):
            Plant(real_only, 4, 1, (0, 1))
        Plant(real_only, 4, 1, (0, 1), kite_jacobians)  # fine with its own Jacobians


def test_a_plant_undefined_at_the_probe_state_is_accepted_without_warnings():
    # the probe (a state and an input of ones) is an arbitrary point: a plant may be
    # undefined there (here: a division by v - 1); only shapes and types are held against it
    def singular_at_one(x, u):
        return kite_dynamics(x, u) / (x[..., 2:3] - 1.0)

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        Plant(singular_at_one, 4, 1, (0, 1))
        Plant(singular_at_one, 4, 1, (0, 1),
              lambda x, u: tuple(a / 0.0 for a in kite_jacobians(x, u)))


@pytest.mark.parametrize("bad, match", [
    (lambda x, u: kite_jacobians(x, u)[0], r"\(dfdx, dfdu\)"),
    (lambda x, u: (kite_jacobians(x, u)[0], np.swapaxes(kite_jacobians(x, u)[1], -1, -2)),
     r"df/du.*expected shape \(4, 1\).* \(1, 4\)"),
    (lambda x, u: (kite_jacobians(x, u)[0][..., :3], kite_jacobians(x, u)[1]),
     r"df/dx.*expected shape \(4, 4\).* \(4, 3\)"),
    (lambda x, u: (np.moveaxis(kite_jacobians(x, u)[0], 0, -1), kite_jacobians(x, u)[1]),
     r"df/dx.*expected shape \(2, 4, 4\).* \(4, 4, 2\)"),
])
def test_jacobians_of_the_wrong_shape_are_refused(bad, match):
    with pytest.raises(ConfigurationError, match=match):
        Plant(kite_dynamics, 4, 1, (0, 1), bad)


def test_kernels_of_another_dimension_are_refused_before_they_write_past_an_array():
    params = [0.5, 0.05]
    # n = 3: the kernel writes out[3], past the end (a heap corruption in the lap loop)
    with pytest.raises(ConfigurationError, match=r"writes past.*n_states=3"):
        Plant.from_kernels(unicycle_dynamics, params, 3, 2, (0, 1))
    # n = 5: out[4] is never written (the loop would integrate whatever was in memory)
    with pytest.raises(ConfigurationError, match=r"does not write.*4"):
        Plant.from_kernels(unicycle_dynamics, params, 5, 2, (0, 1))
    # m = 1: the kernel reads u[1], past the end of the input
    with pytest.raises(ConfigurationError, match=r"reads past.*input.*n_inputs=1"):
        Plant.from_kernels(unicycle_dynamics, params, 4, 1, (0, 1))
    with pytest.raises(ConfigurationError, match=r"jacobians.*writes past dfdu.*n_inputs=2"):
        Plant.from_kernels(unicycle_dynamics, params, 4, 2, (0, 1), _jacobians_of_3_inputs)
    Plant.from_kernels(unicycle_dynamics, params, 4, 2, (0, 1), unicycle_jacobians)


@typed_kernel(JACOBIANS_SIGNATURE)
def _jacobians_of_3_inputs(x, u, params, dfdx, dfdu):  # pragma: no cover - compiled
    """Zero Jacobians for a plant of 4 states and 3 inputs (one input too many)."""
    for i in range(4):
        for j in range(4):
            dfdx[i, j] = 0.0
        for j in range(3):
            dfdu[i, j] = 0.0


def test_a_compiled_plant_is_not_called_with_arrays_of_another_width():
    plant = unicycle_plant()
    x, u = np.ones((5, 4)), np.ones((5, 2))
    with pytest.raises(FlexILCError, match=r"state.*3 components.*n_states=4"):
        plant.dynamics(x[:, :3], u)
    with pytest.raises(FlexILCError, match=r"input.*1 components.*n_inputs=2"):
        plant.evaluate_jacobians(x, u[:, :1])
    with pytest.raises(FlexILCError, match=r"state.*3 components.*n_states=4"):
        kite_plant().evaluate_jacobians(x[:, :3], u[:, :1])


def test_the_plants_of_the_project_still_build_and_cheaply(awe):
    from flexilc.core.warmup import warm_up_update_kernels

    case, _ = awe
    warm_up_update_kernels(4, 1)  # its own plant (jacobians of zeros) builds
    plants = [lambda: kite_plant(True), lambda: kite_plant(False), unicycle_plant,
              lambda: unicycle_plant(VehicleParameters(tau_v=0.3)),
              lambda: dataclasses.replace(case.plant),  # the AWE plant, from its kernels
              lambda: dataclasses.replace(case.plant, angle_states=())]
    for build in plants:
        build()
        costs = []
        for _ in range(15):
            t0 = time.perf_counter()
            build()
            costs.append(time.perf_counter() - t0)
        # measured 0.09-0.15 ms (best of 3); the bound is for a loaded machine
        assert np.median(costs) < 2e-3, np.median(costs)


def test_an_empty_or_fractional_dimension_is_a_configuration_error():
    with pytest.raises(ConfigurationError, match="at least one state"):
        Plant(kite_dynamics, 0, 1, (0,))
    with pytest.raises(ConfigurationError, match="n_states"):
        Plant(kite_dynamics, 4.5, 1, (0, 1))


@settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(n=st.integers(1, 4), m=st.integers(1, 3),
       f_shape=st.lists(st.integers(0, 5), max_size=3), a_shape=st.lists(st.integers(0, 5),
                                                                         max_size=4),
       kind=st.sampled_from(["array", "list", "scalar", "none", "complex", "jac"]))
def test_any_plant_function_gives_a_plant_or_a_configuration_error(n, m, f_shape, a_shape,
                                                                   kind):
    # a dynamics that returns an array of a drawn (leading + trailing) shape, or something
    # else; with kind 'jac' correct dynamics and Jacobians of drawn shapes
    def dynamics(x, u):
        lead = np.broadcast_shapes(x.shape[:-1], u.shape[:-1])
        if kind == "jac":
            return np.zeros(lead + (n,), dtype=x.dtype)
        out = np.zeros(lead + tuple(f_shape), dtype=x.dtype)
        return {"array": out, "list": out.tolist(), "scalar": 1.0, "none": None,
                "complex": out + 1j}[kind]

    def jacobians(x, u):
        lead = x.shape[:-1]
        return np.zeros(lead[:1] + tuple(a_shape)), np.zeros(lead + (n, m))

    ok_f = kind == "jac" or (kind in ("array", "list") and list(f_shape) == [n])
    ok_jac = kind != "jac" or list(a_shape) == [n, n]
    try:
        Plant(dynamics, n, m, (0,), jacobians if kind == "jac" else None)
    except ConfigurationError:
        assert not (ok_f and ok_jac)
    else:
        assert ok_f and ok_jac


# ----------------------------------------------------------------------------------------
# 2. the recorded lap


def test_a_half_lap_is_named_not_solved(awe):
    case, lap = awe
    half = _part(lap, lap.path_position < 0.5)
    # before: "Optimal" about a lap extrapolated from s = 0.5 to 1 (predicted objective
    # 7.5e17 with path_parameterization 'predicted'; a folded path with the default)
    with pytest.raises(FlexILCError, match=r"covers s in \[0\.0000, 0\.49\d*\]; the update "
                                           r"needs \[0, 1\]"):
        half.validate(4, 1, case.ilc.settings.n_steps)
    with pytest.raises(FlexILCError, match=r"covers s in \[0\.0000, 0\.49\d*\].*\[0, 1\]"):
        case.ilc.update(half, case.initial_reference, case.initial_state)


def test_a_lap_ending_at_s_0_92_is_named_as_short_not_as_infeasible(awe):
    case, lap = awe
    short = _part(lap, lap.path_position < 0.92)
    # before: InfeasibleUpdateError, "too far from a region constraint"
    with pytest.raises(FlexILCError, match=r"covers s in \[0\.0000, 0\.919\d*\]") as info:
        case.ilc.update(short, case.initial_reference, case.initial_state)
    assert not isinstance(info.value, InfeasibleUpdateError)


def test_a_lap_may_miss_the_ends_by_half_a_path_step(awe):
    case, lap = awe
    N = case.ilc.settings.n_steps  # 200: half a step is 0.0025
    s = lap.path_position
    late = _part(lap, s > 0.002)  # starts at s ~0.0022: extrapolated to 0 by half a step
    late.validate(4, 1, N)
    assert case.ilc.update(late, case.initial_reference, case.initial_state).lp.success
    later = _part(lap, s > 0.003)
    with pytest.raises(FlexILCError, match=r"covers s in \[0\.003\d*, 1\.0002\]"):
        later.validate(4, 1, N)
    with pytest.raises(FlexILCError, match=r"covers s in \[0\.003\d*, 1\.0002\]"):
        case.ilc.update(later, case.initial_reference, case.initial_state)
    early = _part(lap, s < 0.998)  # ends ~0.0022 before s = 1
    early.validate(4, 1, N)
    with pytest.raises(FlexILCError, match=r"covers s in \[0\.0000, 0\.996\d*\]"):
        _part(lap, s < 0.997).validate(4, 1, N)


@pytest.mark.parametrize("field, column", [("state", 2), ("input", 0), ("time", None),
                                           ("path_position", None)])
def test_a_nan_sample_is_named_with_its_index_and_time(awe, field, column):
    _, lap = awe
    values = {f: getattr(lap, f).copy() for f in ("time", "state", "input", "path_position")}
    if column is None:
        values[field][100] = np.nan
    else:
        values[field][100, column] = np.inf
    # before: accepted, and the update "Optimal" (the sample lay between two grid points)
    when = "" if field == "time" else r" \(t=0\.5000 s\)"
    with pytest.raises(FlexILCError, match=rf"{field} is not finite at sample 100{when}"):
        LapRecord(**values)


def test_a_duplicated_time_is_named(awe):
    _, lap = awe
    t = lap.time.copy()
    t[101] = t[100]
    with pytest.raises(FlexILCError, match=r"time is not increasing at sample 100 "
                                           r"\(t=0\.5000 s -> 0\.5000 s, a duplicated sample\)"):
        LapRecord(t, lap.state, lap.input, lap.path_position)


def test_columns_that_do_not_match_the_plant_are_named(awe):
    case, lap = awe
    three = LapRecord(lap.time, lap.state[:, :3], lap.input, lap.path_position)
    # before: IndexError / "operands could not be broadcast" inside the update
    with pytest.raises(FlexILCError, match=r"state has 3 columns, the plant 4 states"):
        three.validate(4, 1, 200)
    two = LapRecord(lap.time, lap.state, np.column_stack([lap.input, lap.input]))
    with pytest.raises(FlexILCError, match=r"input has 2 columns, the plant 1 input"):
        two.validate(4, 1)
    # without path positions the projection needs the position columns
    with pytest.raises(FlexILCError, match=r"position states \(0, 3\).*3 columns"):
        LapRecord(lap.time, lap.state[:, :3], lap.input).with_path_positions(
            case.initial_reference.path, (0, 3))
    # the update: named by validate() once the update calls it, until then by the compiled
    # plant, which refuses rows of another width (before: its kernels read past the rows)
    with pytest.raises(FlexILCError, match=r"state has 3 columns, the plant 4 states|"
                                           r"state has 3 components.*n_states=4"):
        case.ilc.update(three, case.initial_reference, case.initial_state)


def test_too_few_samples_are_named_and_sparse_ones_warned_of(awe):
    _, lap = awe
    with pytest.raises(FlexILCError, match="1 sample"):
        _part(lap, [0]).validate(4, 1, 200)
    sparse = _part(lap, np.r_[0:len(lap.time):20, len(lap.time) - 1])  # ~149 samples
    with pytest.warns(SparseLapWarning, match=r"0\.7\d* samples per path step"):
        sparse.validate(4, 1, 200)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        sparse.validate(4, 1, 100)  # 1.5 per step at N = 100
        lap.validate(4, 1, 200)  # a simulated lap: ~15 per step


def test_lap_record_shapes_and_types(awe):
    _, lap = awe
    t = np.arange(5.0)
    one = LapRecord(t, np.arange(5.0), np.zeros(5), np.linspace(0, 1, 5))
    assert one.state.shape == (5, 1) and one.input.shape == (5, 1)  # a column each
    assert LapRecord(np.zeros(0), np.zeros((0, 4)), np.zeros((0, 1))).time.shape == (0,)
    with pytest.raises(FlexILCError, match=r"state must have shape \(M, n\).*\(5, 2, 2\)"):
        LapRecord(t, np.zeros((5, 2, 2)), np.zeros(5))
    with pytest.raises(FlexILCError, match=r"time must have shape \(M,\)"):
        LapRecord(np.zeros((5, 1)), np.zeros((5, 2)), np.zeros(5))
    with pytest.raises(FlexILCError, match="input.*not real numbers"):
        LapRecord(t, np.zeros((5, 2)), ["a"] * 5)
    with pytest.raises(FlexILCError, match="state.*complex"):
        LapRecord(t, np.zeros((5, 2)) + 1e-3j, np.zeros(5))
    LapRecord(t, np.zeros((5, 2)) + 0j, np.zeros(5))  # a real value stored as complex
    with pytest.raises(FlexILCError, match="time has 5 samples, state 4"):
        LapRecord(t, np.zeros((4, 2)), np.zeros(5))


def test_validate_sees_fields_replaced_after_construction(awe):
    _, lap = awe
    record = LapRecord(lap.time, lap.state, lap.input, lap.path_position)
    record.validate(4, 1, 200)
    state = lap.state.copy()
    state[7, 0] = np.nan
    record.state = state
    with pytest.raises(FlexILCError, match="state is not finite at sample 7"):
        record.validate(4, 1, 200)


def test_interpolation_weights_refuse_to_extrapolate_beyond_a_query_step():
    s = np.linspace(0.15, 0.85, 50)
    with pytest.raises(FlexILCError, match=r"covers s in \[0\.1500, 0\.8500\]; the update "
                                           r"needs \[0, 1\], more than 0\.1 "):
        interpolation_weights(s, np.linspace(0.0, 1.0, 11))
    interpolation_weights(s, np.linspace(0.07, 0.93, 11))  # 0.08 out: within a step (0.086)
    interpolation_weights(s, [0.0, 1.0], max_extrapolation=np.inf)
    # reparameterize keeps extrapolating as documented (one sample past the end, say)
    assert reparameterize(s, s[:, None], [0.0, 1.4]).shape == (2, 1)


def test_a_normal_update_is_unchanged_by_the_checks(awe):
    # the same lap updated by a fresh updater: the numbers stored in the regression test
    # (tests/test_awe.py) are the judge; here, that validate() adds nothing to the update
    case, lap = awe
    lap.validate(4, 1, case.ilc.settings.n_steps)
    a = case.ilc.update(lap, case.initial_reference, case.initial_state)
    b = case.ilc.update(lap, case.initial_reference, case.initial_state)
    assert a.lp.success and a.lp.status == "Optimal"
    assert_allclose(a.lp.du, b.lp.du, rtol=0, atol=1e-12)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(M=st.integers(0, 12), n=st.integers(1, 3), state_ndim=st.integers(0, 3),
       lengths=st.tuples(st.integers(-1, 1), st.integers(-1, 1), st.integers(-1, 1)),
       nan_at=st.one_of(st.none(), st.tuples(st.sampled_from(["time", "state", "input", "s"]),
                                             st.integers(0, 11))),
       duplicate=st.one_of(st.none(), st.integers(0, 10)), reverse_s=st.booleans(),
       with_s=st.booleans(), span=st.floats(0.0, 1.5), start=st.floats(-0.2, 0.2),
       plant_n=st.integers(1, 3), steps=st.sampled_from([None, 4, 10]))
def test_any_lap_record_is_valid_or_named(M, n, state_ndim, lengths, nan_at, duplicate,
                                          reverse_s, with_s, span, start, plant_n, steps):
    t = np.arange(M + max(lengths[0], -M), dtype=float) * 0.1
    shape = {0: (), 1: (M,), 2: (M, n), 3: (M, n, 2)}[state_ndim]
    x = np.ones(shape)
    if state_ndim >= 1:
        x = np.ones((M + max(lengths[1], -M),) + shape[1:])
    u = np.zeros(M + max(lengths[2], -M))
    s = start + span * np.linspace(0.0, 1.0, M)
    if reverse_s:
        s = s[::-1]
    arrays = {"time": t, "state": x, "input": u, "s": s}
    if nan_at is not None:
        name, i = nan_at
        a = arrays[name]
        if a.ndim and i < a.shape[0]:
            a.reshape(a.shape[0], -1)[i, 0] = np.nan
    if duplicate is not None and duplicate + 1 < len(t):
        t[duplicate + 1] = t[duplicate]
    try:
        record = LapRecord(t, x, u, s if with_s else None)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", SparseLapWarning)
            record.validate(plant_n, 1, steps)
            if record.path_position is not None:
                interpolation_weights(record.path_position, np.linspace(0.0, 1.0, 9))
    except FlexILCError:
        return
    # what passed is a lap an update can use
    assert record.state.shape == (len(record.time), plant_n)
    assert np.isfinite(record.state).all() and np.all(np.diff(record.time) > 0)
    assert len(record.time) >= 2


# ----------------------------------------------------------------------------------------
# 3. input bounds that exclude the recorded input


N, n = 40, 4


def _lp_data(rng, m=1):
    Ad = 0.98 * np.eye(n) + 0.03 * rng.standard_normal((N, n, n))
    Bd = 0.1 * rng.standard_normal((N, n, m))
    x_nom = rng.standard_normal((N + 1, n))
    u_nom = 0.1 * rng.standard_normal((N, m))
    return Ad, Bd, x_nom, u_nom


def test_an_input_bound_below_the_recorded_input_is_named(rng):
    Ad, Bd, x_nom, u_nom = _lp_data(rng, 2)
    u_nom[17, 1] = 0.9  # recorded; the bound is 0.5 and |du| <= 0.1
    box = waypoint_box(0.5, x_nom[20, :2], 10.0, (0, 1), name="wide")
    problem = EconomicProblem(LinearObjective([0.0, 0.0, 1.0, 0.0]), [box], du_limit=0.1,
                              input_upper=[1.0, 0.5])
    # before: HiGHS "Infeasible", reported as a waypoint that cannot be reached
    with pytest.raises(InfeasibleUpdateError,
                       match=r"input 1 at step 17 \(s in \[0\.4250, 0\.4500\)\): the recorded "
                             r"value 0\.9000 is above input_upper 0\.5000 by more than the "
                             r"input-change limit 0\.1000") as info:
        EconomicLP(problem, N, n, 2).solve(Ad, Bd, x_nom, u_nom)
    assert info.value.result is not None and not info.value.result.success
    lower = dataclasses.replace(problem, input_upper=None, input_lower=[-1.0, 0.95])
    with pytest.raises(InfeasibleUpdateError, match=r"input 1 at step 0 .* below input_lower"):
        EconomicLP(lower, N, n, 2).solve(Ad, Bd, x_nom, u_nom)


def test_an_input_bound_that_excludes_the_lap_is_named_through_the_update(awe):
    case, lap = awe
    top = float(lap.input.max())
    problem = dataclasses.replace(case.ilc.problem, input_upper=[top - 0.2])
    ilc = FlexibleTimeILC(case.plant, problem, case.ilc.settings)
    with pytest.raises(InfeasibleUpdateError, match=r"input 0 at step \d+ .*above input_upper"):
        ilc.update(lap, case.initial_reference, case.initial_state)


def test_crossed_or_misshapen_input_bounds_are_configuration_errors():
    objective = LinearObjective([0.0, 0.0, 1.0, 0.0])
    with pytest.raises(ConfigurationError, match="input_lower.*above input_upper"):
        EconomicProblem(objective, input_lower=[1.0], input_upper=[0.5])
    with pytest.raises(ConfigurationError, match="input_upper"):
        EconomicProblem(objective, input_upper=[np.nan])
    with pytest.raises(ConfigurationError, match=r"input_upper.*shape \(1,\)"):
        EconomicLP(EconomicProblem(objective, input_upper=[1.0, 2.0, 3.0]), N, n, 1)


# ----------------------------------------------------------------------------------------
# 4. an infeasible LP names the constraints it cannot meet


def test_an_unreachable_box_is_named_with_required_and_reachable_values(rng):
    Ad, Bd, x_nom, u_nom = _lp_data(rng)
    far = waypoint_box(0.5, x_nom[20, :2] + 1.0, 0.01, (0, 1), name="far")
    near = waypoint_box(0.25, x_nom[10, :2], 0.5, (0, 1), name="near")
    problem = EconomicProblem(LinearObjective([0.0, 0.0, 1.0, 0.0]), [near, far],
                              du_limit=1e-3)
    res = EconomicLP(problem, N, n, 1).solve(Ad, Bd, x_nom, u_nom)
    assert res.status == "Infeasible"
    text = res.explain_infeasibility(("rx_m", "ry_m", "v", "psi"))
    assert "cannot be met" in text
    assert "far x0 (rx_m)" in text and "far x1 (ry_m)" in text and "near" not in text
    # required >= centre + 1 - 0.01; reachable within |du| <= 1e-3 is x_nom +- ~1e-3 sum|G|
    lo, hi = res.row_reachable_lower, res.row_reachable_upper
    assert np.all(lo <= x_nom[[10, 10, 20, 20], [0, 1, 0, 1]] + 1e-12)
    assert np.all(hi >= x_nom[[10, 10, 20, 20], [0, 1, 0, 1]] - 1e-12)
    assert np.all(hi[2:] < res.row_lower[2:])  # the far rows: out of reach alone
    assert "jointly" not in text


def test_constraints_each_reachable_but_not_together_are_called_jointly_infeasible(rng):
    Ad, Bd, x_nom, u_nom = _lp_data(rng)
    q = 20
    a = RegionConstraint(0.5, (0,), (x_nom[q, 0] - 0.01,), (x_nom[q, 0] + 0.01,), name="a")
    b = RegionConstraint(0.5, (0,), (x_nom[q, 0] + 0.02,), (x_nom[q, 0] + 0.03,), name="b")
    problem = EconomicProblem(LinearObjective([0.0, 0.0, 1.0, 0.0]), [a, b], du_limit=1.0)
    res = EconomicLP(problem, N, n, 1).solve(Ad, Bd, x_nom, u_nom)
    assert not res.success
    text = res.explain_infeasibility()
    assert "jointly infeasible" in text and "a x0" in text and "b x0" in text


def test_an_infeasible_update_names_the_constraints_in_its_message():
    # test_awe's infeasible case: no input change allowed and 0.1 mm boxes
    params = AWEParameters(du_lim_deg=0.0, tol_x_m=1e-4, tol_y_m=1e-4, waypoint_margin_m=0.0)
    case = build_awe_case(params)
    lap = case.simulator.simulate_lap(case.initial_state, case.initial_reference)
    with pytest.raises(InfeasibleUpdateError) as info:
        case.ilc.update(lap, case.initial_reference, case.initial_state)
    message = str(info.value)
    assert "HiGHS status 'Infeasible'" in message
    assert "cannot be met" in message and "(rx_m)" in message  # the plant's state names
    assert "too far from a region constraint" not in message
