"""Path-domain dynamics g = f / (ds/dt) (eqs. 5-7) and their Jacobians A(s), B(s) (eq. 12)."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_allclose

from conftest import kite_dynamics, kite_jacobians, kite_plant, states_near_path
from flexilc.core import (
    FlexILCError,
    Plant,
    SplinePath,
    complex_step_jacobians,
    path_dynamics,
    path_jacobians,
    path_rate,
)


def _reordered_plant(analytic):
    """The kite with its states permuted to [v, ry, psi, rx]: position_indices (3, 1), so a
    mix-up of position and non-position states would show."""
    perm = np.array([2, 1, 3, 0])  # new state i = old state perm[i]
    inv = np.argsort(perm)

    def dyn(x, u):
        return kite_dynamics(x[..., inv], u)[..., perm]

    def jac(x, u):
        A, B = kite_jacobians(x[..., inv], u)
        return A[..., perm, :][..., :, perm], B[..., perm, :]

    return Plant(dyn, 4, 1, (3, 1), jac if analytic else None), perm


def _cases(fig8, rng, N=12):
    s = rng.uniform(0.0, 1.0, N)
    x = states_near_path(fig8, s, rng)
    u = x[:, 3:4] + rng.uniform(-0.3, 0.3, (N, 1))
    return s, x, u


def _fd_jacobians(fun, x, u, hx=1e-6, hu=1e-6):
    """Central differences of fun(x, u) -> (N, n), column by column."""
    N, n = x.shape
    m = u.shape[1]
    A = np.empty((N, n, n))
    B = np.empty((N, n, m))
    for j in range(n):
        e = np.zeros(n)
        e[j] = hx * max(1.0, float(np.abs(x[:, j]).max()))
        A[:, :, j] = (fun(x + e, u) - fun(x - e, u)) / (2 * e[j])
    for j in range(m):
        e = np.zeros(m)
        e[j] = hu
        B[:, :, j] = (fun(x, u + e) - fun(x, u - e)) / (2 * hu)
    return A, B


@pytest.mark.parametrize("analytic", [True, False], ids=["analytic", "complex-step"])
@pytest.mark.parametrize("reordered", [False, True], ids=["xy-first", "permuted"])
def test_path_jacobians_match_finite_differences(fig8, rng, analytic, reordered):
    s, x, u = _cases(fig8, rng)
    if reordered:
        plant, perm = _reordered_plant(analytic)
        x = x[:, perm]
    else:
        plant = kite_plant(analytic)
    A, B = path_jacobians(plant, fig8, x, u, s)
    fdA, fdB = _fd_jacobians(lambda xx, uu: path_dynamics(plant, fig8, xx, uu, s), x, u)
    # Central differences with h = 1e-6 (relative to the state's scale): truncation
    # h^2 |g'''| / 6 and roundoff eps |g| / h are both ~1e-10 relative to the Jacobian; the
    # requested 1e-6 relative (per matrix, against its largest entry) leaves a wide margin,
    # while a missing chain-rule term (d rho/dx) changes entries by O(1) relative.
    for got, fd in ((A, fdA), (B, fdB)):
        scale = np.abs(fd).max(axis=(1, 2), keepdims=True)
        assert np.all(np.abs(got - fd) <= 1e-6 * scale)


def test_path_jacobians_on_drifting_spline_path(fig8, rng):
    K = 50
    pts = fig8.evaluate(np.arange(K) / K) + 0.1 * rng.standard_normal((K, 2))
    path = SplinePath(pts, drift=[0.3, -0.2])
    s = rng.uniform(0, 1, 10)
    x = states_near_path(path, s, rng)
    u = x[:, 3:4] + 0.1
    plant = kite_plant(analytic=False)
    A, B = path_jacobians(plant, path, x, u, s)
    fdA, fdB = _fd_jacobians(lambda xx, uu: path_dynamics(plant, path, xx, uu, s), x, u)
    for got, fd in ((A, fdA), (B, fdB)):  # tolerance as in the test above
        scale = np.abs(fd).max(axis=(1, 2), keepdims=True)
        assert np.all(np.abs(got - fd) <= 1e-6 * scale)


def test_complex_step_jacobians_match_analytic_and_finite_differences(fig8, rng):
    s, x, u = _cases(fig8, rng)
    A, B = complex_step_jacobians(kite_dynamics, x, u)
    Aa, Ba = kite_jacobians(x, u)
    # complex step has no subtractive cancellation: exact to a few ulp of the entries
    assert_allclose(A, Aa, rtol=1e-14, atol=1e-14)
    assert_allclose(B, Ba, rtol=1e-14, atol=1e-14)
    fdA, fdB = _fd_jacobians(kite_dynamics, x, u)
    # central differences: ~1e-10 relative error (see above); 1e-7 absolute against O(10)
    assert_allclose(A, fdA, rtol=0, atol=1e-7)
    assert_allclose(B, fdB, rtol=0, atol=1e-7)
    # several leading axes
    xs, us = x.reshape(3, 4, 4), u.reshape(3, 4, 1)
    A3, B3 = complex_step_jacobians(kite_dynamics, xs, us)
    assert A3.shape == (3, 4, 4, 4) and B3.shape == (3, 4, 4, 1)
    assert_allclose(A3.reshape(A.shape), A, rtol=0, atol=0)
    assert_allclose(B3.reshape(B.shape), B, rtol=0, atol=0)
    # Plant.evaluate_jacobians: uses its own jacobians if given, complex step otherwise
    assert_allclose(kite_plant(False).evaluate_jacobians(x, u)[0], Aa, rtol=1e-14, atol=1e-14)


@pytest.mark.parametrize("reordered", [False, True])
def test_path_dynamics_is_f_over_path_rate(fig8, rng, reordered):
    s, x, u = _cases(fig8, rng)
    if reordered:
        plant, perm = _reordered_plant(True)
        x = x[:, perm]
    else:
        plant = kite_plant()
    f = plant.dynamics(x, u)
    idx = list(plant.position_indices)
    rate = path_rate(fig8, x[:, idx], f[:, idx], s)
    g = path_dynamics(plant, fig8, x, u, s)
    # same formula evaluated in a different order: a few ulp times the conditioning of the
    # quotient (ds/dt bounded away from 0 for these states): 1e-12 relative
    assert_allclose(g, f / rate[:, None], rtol=1e-12, atol=0)
    # And from first principles for the position rows: d r / d s = r_dot / (ds/dt). At a state
    # exactly on the path moving along the tangent, ds/dt = |r_dot| / |p'| and dr/ds = p'.
    t = fig8.evaluate(s, 1)
    on = np.concatenate([fig8.evaluate(s), np.full((len(s), 1), 7.0),
                         np.arctan2(t[:, 1], t[:, 0])[:, None]], axis=1)
    if reordered:
        on = on[:, perm]
    g_on = path_dynamics(plant, fig8, on, np.zeros((len(s), 1)), s)  # u: no effect on r'
    assert_allclose(g_on[:, idx], t, rtol=1e-12, atol=1e-12 * np.abs(t).max())


def test_motion_perpendicular_to_the_path_is_named(fig8, rng):
    # ds/dt = 0 where the velocity is normal to p'(s): eq. (5) divides by it
    s = np.array([0.1, 0.3, 0.6])
    x = states_near_path(fig8, s, rng)
    t = fig8.evaluate(s[1], 1)
    x[1, 3] = np.arctan2(t[1], t[0]) + np.pi / 2  # heading along the normal at s = 0.3
    plant = kite_plant()
    with pytest.raises(FlexILCError, match=r"s=0\.3000"):
        path_jacobians(plant, fig8, x, x[:, 3:4], s)


def test_plant_angle_states():
    plant = Plant(kite_dynamics, 4, 1, (0, 1), angle_states=(3,))
    a = np.array([[1.0, 2.0, 3.0, 2 * np.pi + 0.1], [0.0, 0.0, 0.0, -3.0]])
    b = np.array([[0.5, 2.5, 1.0, 0.0], [0.0, 0.0, 0.0, 3.0]])
    d = plant.state_difference(a, b)
    # non-angles subtract as they are; angles land in [-pi, pi): 0.1 and -6 + 2 pi
    assert_allclose(d, [[0.5, -0.5, 2.0, 0.1], [0.0, 0.0, 0.0, 2 * np.pi - 6.0]], atol=1e-14)
    assert_allclose(Plant(kite_dynamics, 4, 1, (0, 1)).state_difference(a, b), a - b)
    for bad in [(4,), (3, 3), (0,)]:  # out of range, repeated, a position state
        with pytest.raises(ValueError, match="angle_states"):
            Plant(kite_dynamics, 4, 1, (0, 1), angle_states=bad)


def test_nan_dynamics_are_named_and_jacobians_do_not_depend_on_the_time_scale(fig8, rng):
    s = np.array([0.1, 0.3, 0.6])
    x = states_near_path(fig8, s, rng)
    u = x[:, 3:4]

    def broken(xx, uu):
        f = kite_dynamics(xx, uu)
        return np.where(np.abs(xx[..., :1] - x[1, 0]) < 1e-9, np.nan, f)  # NaN at s = 0.3

    with pytest.raises(FlexILCError, match=r"s=0\.3000: the plant's dynamics"):
        path_jacobians(Plant(broken, 4, 1, (0, 1)), fig8, x, u, s)
    # a plant whose f is scaled by c moves along the path c times faster: g = f / (ds/dt) and
    # its Jacobians are the same (eq. 5); at c = 1e-100 or 1e100 nothing under- or overflows
    A0, B0 = path_jacobians(kite_plant(), fig8, x, u, s)
    for scale in (1e-100, 1e100):
        def scaled(xx, uu, scale=scale):
            return scale * kite_dynamics(xx, uu)

        def scaled_jac(xx, uu, scale=scale):
            A, B = kite_jacobians(xx, uu)
            return scale * A, scale * B

        A, B = path_jacobians(Plant(scaled, 4, 1, (0, 1), scaled_jac), fig8, x, u, s)
        assert_allclose(A, A0, rtol=1e-12, atol=1e-12 * np.abs(A0).max())
        assert_allclose(B, B0, rtol=1e-12, atol=1e-12 * np.abs(B0).max())
