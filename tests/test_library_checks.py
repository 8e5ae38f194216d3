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

from conftest import POLAR_A, TAU_PSI, TAU_V, VMAX, kite_dynamics, kite_jacobians, kite_plant
from flexilc import (
    JACOBIANS_SIGNATURE,
    ConfigurationError,
    FlexILCError,
    Plant,
    typed_kernel,
)
from flexilc.cases.awe import build_awe_case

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
