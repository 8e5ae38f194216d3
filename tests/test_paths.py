"""Reference paths: derivatives, periodic spline fit, drift (translation-periodic) splines."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from numpy.testing import assert_allclose
from scipy.interpolate import CubicSpline

from conftest import figure_eight
from flexilc.core import LissajousPath, SplinePath, periodic_spline_coefficients

PHI = np.linspace(-0.7, 1.8, 53)  # includes values outside [0, 1) (evaluate wraps them)


def _random_closed_points(rng, K, dim=2):
    """A smooth closed curve sampled at K knots plus some noise (not itself a spline)."""
    phi = np.arange(K) / K
    base = np.stack([np.cos(2 * np.pi * phi + j) * (3 + j) for j in range(dim)], axis=-1)
    return base + 0.3 * rng.standard_normal((K, dim))


# ---------------------------------------------------------------- LissajousPath


@pytest.mark.parametrize(
    "path",
    [
        figure_eight(),
        LissajousPath((25.0, 7.5), (1, 1), (0.5 * np.pi, 0.0), (3.0, -2.0)),  # ellipse, eq. 28
        LissajousPath((2.0, 1.0, 0.5), (1, 3, 2), (0.1, 0.2, 0.3)),
    ],
)
def test_lissajous_derivatives_match_central_differences(path):
    h = 1e-5
    p0, d1, d2 = path.evaluate(PHI), path.evaluate(PHI, 1), path.evaluate(PHI, 2)
    fd1 = (path.evaluate(PHI + h) - path.evaluate(PHI - h)) / (2 * h)
    fd2 = (path.evaluate(PHI + h, 1) - path.evaluate(PHI - h, 1)) / (2 * h)
    assert p0.shape == PHI.shape + (path.dim,)
    # Central-difference error: truncation h^2/6 |p'''| <= 1e-10/6 * 7.5 (4 pi)^3 ~ 2.5e-7
    # (p'' : h^2/6 |p''''| ~ 3e-6 against |p''| ~ 1e3), roundoff eps |p| / h ~ 1e-9.
    # Tolerance 1e-6 relative to the derivative's scale covers both with margin; a wrong
    # factor (2 pi f, sign, sin/cos swap) is off by O(1).
    assert_allclose(d1, fd1, rtol=0, atol=1e-6 * np.abs(d1).max())
    assert_allclose(d2, fd2, rtol=0, atol=1e-6 * np.abs(d2).max())


def test_lissajous_closed_and_figure_eight_geometry(fig8):
    # integer frequencies -> period 1; exact up to argument roundoff (phi ~ 2, 2 pi f phi ~ 25)
    assert_allclose(fig8.evaluate(PHI + 1.0), fig8.evaluate(PHI), rtol=0, atol=1e-12)
    # crossing at phi = 0 and 0.5, lobe tips at (+-25, 0)
    assert_allclose(fig8.evaluate([0.0, 0.5]), np.zeros((2, 2)), atol=1e-12)
    assert_allclose(fig8.evaluate([0.25, 0.75]), [[25.0, 0.0], [-25.0, 0.0]], atol=1e-12)
    with pytest.raises(ValueError):
        fig8.evaluate(0.1, 3)
    with pytest.raises(ValueError):
        LissajousPath((1.0, 1.0), (1, 1.5), (0.0, 0.0))  # non-integer frequency: not closed


def test_length_of_circle():
    # |p'| = 2 pi R exactly for a circle; uniform samples of a constant are exact
    circle = LissajousPath((3.0, 3.0), (1, 1), (0.0, 0.5 * np.pi))
    assert_allclose(circle.length(), 2 * np.pi * 3.0, rtol=1e-13)


# ---------------------------------------------------------------- periodic spline


@pytest.mark.parametrize("K", [4, 7, 32, 201])
def test_periodic_spline_matches_scipy(rng, K):
    points = _random_closed_points(rng, K)
    knots = np.arange(K + 1) / K
    ref = CubicSpline(knots, np.vstack([points, points[:1]]), bc_type="periodic")
    path = SplinePath(points)
    phi = np.concatenate([rng.uniform(0, 1, 200), knots[:-1], [1 - 1e-12]])
    scale = np.abs(points).max()
    # Both solve the same (well-conditioned, diagonally dominant) periodic system, by FFT
    # here and by a banded solver in SciPy: they agree to a few ulp of the data times the
    # condition number (< 3); the derivatives carry factors K and K^2 from 1/h, 1/h^2.
    for k in range(3):
        assert_allclose(path.evaluate(phi, k), ref(phi, k), rtol=0,
                        atol=1e-11 * scale * K**k)


def test_spline_interpolates_and_is_periodic(rng):
    K = 25
    points = _random_closed_points(rng, K, dim=3)
    path = SplinePath(points)
    knots = np.arange(K) / K
    # values at knots: c0 = y exactly (k/K may round to the segment below: then t ~ 1e-17)
    assert_allclose(path.evaluate(knots), points, rtol=0, atol=1e-12)
    phi = rng.uniform(0, 1, 50)
    for k in range(3):
        assert_allclose(path.evaluate(phi + 1.0, k), path.evaluate(phi, k), rtol=0,
                        atol=1e-9 * K**k * np.abs(points).max())
        assert_allclose(path.evaluate(phi - 2.0, k), path.evaluate(phi, k), rtol=0,
                        atol=1e-9 * K**k * np.abs(points).max())
    assert_allclose(path.drift, 0.0)


def test_spline_reproduces_a_trigonometric_curve_accurately():
    # A cubic spline of a smooth periodic function has error O(h^4): with K = 256, h^4 |y''''|
    # /384 ~ (1/256)^4 (2 pi)^4 / 384 ~ 1e-9; use 1e-8.
    K = 256
    phi = np.arange(K) / K
    points = np.stack([np.sin(2 * np.pi * phi), np.cos(2 * np.pi * phi)], axis=-1)
    path = SplinePath(points)
    q = np.linspace(0, 1, 777)
    exact = np.stack([np.sin(2 * np.pi * q), np.cos(2 * np.pi * q)], axis=-1)
    assert_allclose(path.evaluate(q), exact, rtol=0, atol=1e-8)


def test_periodic_spline_coefficients_too_few_points():
    with pytest.raises(ValueError):
        periodic_spline_coefficients(np.zeros((3, 2)))


# ---------------------------------------------------------------- drift


def _unwrapped_reference(points, drift, laps=7):
    """A non-periodic ('not-a-knot') SciPy spline through `laps` unrolled copies of the
    points, each lap shifted by the drift. Far from its two ends it equals the unique C2
    spline with p(phi + 1) = p(phi) + drift: end effects decay like (2 - sqrt 3)^(knots)."""
    K = len(points)
    half = laps // 2
    k = np.arange(-half * K, (half + 1) * K + 1)
    values = points[k % K] + np.floor_divide(k, K)[:, None] * drift
    return CubicSpline(k / K, values, bc_type="not-a-knot")


@pytest.mark.parametrize("K", [12, 40])
def test_drift_spline_against_unrolled_spline(rng, K):
    points = _random_closed_points(rng, K)
    drift = np.array([0.7, -1.3])
    path = SplinePath(points, drift=drift)
    ref = _unwrapped_reference(points, drift)
    phi = np.concatenate([rng.uniform(-1, 2, 300), [0.0, 1.0, -1e-9, 1 + 1e-9]])
    scale = np.abs(points).max() + 3 * np.abs(drift).max()
    # End effect of the 3 extra laps on each side: 0.268^(3K) < 1e-17 for K >= 12;
    # remaining differences are solver roundoff, amplified by 1/h^k for derivatives.
    for k in range(3):
        assert_allclose(path.evaluate(phi, k), ref(phi, k), rtol=0, atol=1e-10 * scale * K**k)


def test_drift_translation_and_continuous_tangent(rng):
    K = 30
    points = _random_closed_points(rng, K)
    drift = np.array([-0.4, 0.25])
    path = SplinePath(points, drift=drift)
    # interpolation at knots, and p(1) = p(0) + drift = the point "after" the last one
    assert_allclose(path.evaluate(np.arange(K) / K), points, rtol=0, atol=1e-12)
    assert_allclose(path.evaluate(1.0), points[0] + drift, rtol=0, atol=1e-12)
    phi = rng.uniform(-1, 1, 40)
    assert_allclose(path.evaluate(phi + 1.0), path.evaluate(phi) + drift, rtol=0, atol=1e-11)
    assert_allclose(path.evaluate(phi + 1.0, 1), path.evaluate(phi, 1), rtol=0, atol=1e-9)
    # One-sided limits at the lap boundary phi = 1 (and 0), from exact polynomial
    # extrapolation inside each segment (p' quadratic, p'' linear): left and right limits must
    # agree. Extrapolation error ~ eps^2 |p'''|, roundoff ~ 1e-16 |p'| / eps: 1e-6 margin.
    e = 1e-6
    for x in (0.0, 1.0, 0.5):
        left1 = path.evaluate(x - e, 1) + e * path.evaluate(x - e, 2)
        right1 = path.evaluate(x + e, 1) - e * path.evaluate(x + e, 2)
        assert_allclose(left1, right1, rtol=0, atol=1e-5)
        left2 = 2 * path.evaluate(x - e, 2) - path.evaluate(x - 2 * e, 2)
        right2 = 2 * path.evaluate(x + e, 2) - path.evaluate(x + 2 * e, 2)
        assert_allclose(left2, right2, rtol=0, atol=1e-3)
        # p cubic on a segment: the Taylor sum to second order leaves e^3 |p'''| / 6
        left0 = (path.evaluate(x - e) + e * path.evaluate(x - e, 1)
                 + 0.5 * e**2 * path.evaluate(x - e, 2))
        assert_allclose(left0, path.evaluate(x), rtol=0, atol=1e-9)
    # tangent just before the end equals tangent just after the start (smooth lap boundary)
    assert_allclose(path.evaluate(1 - 1e-9, 1), path.evaluate(1e-9, 1), rtol=0, atol=1e-5)


# ---------------------------------------------------------------- property test


@settings(max_examples=30, deadline=None)
@given(
    K=st.integers(4, 40),
    dim=st.integers(1, 3),
    data=st.data(),
)
def test_spline_property_random_points(K, dim, data):
    points = data.draw(arrays(np.float64, (K, dim),
                              elements=st.floats(-100, 100, allow_nan=False, width=64)))
    drift = data.draw(arrays(np.float64, (dim,), elements=st.floats(-10, 10, width=64)))
    periodic = SplinePath(points)
    knots = np.arange(K + 1) / K
    ref = CubicSpline(knots, np.vstack([points, points[:1]]), bc_type="periodic")
    phi = np.linspace(0, 1, 97, endpoint=False)
    scale = 1.0 + np.abs(points).max()
    # see test_periodic_spline_matches_scipy; scale includes the data magnitude
    assert_allclose(periodic.evaluate(phi), ref(phi), rtol=0, atol=1e-11 * scale)
    assert_allclose(periodic.evaluate(phi, 1), ref(phi, 1), rtol=0, atol=1e-11 * scale * K)
    assert_allclose(periodic.evaluate(knots[:-1]), points, rtol=0, atol=1e-12 * scale)
    drifting = SplinePath(points, drift=drift)
    assert_allclose(drifting.evaluate(knots[:-1]), points, rtol=0, atol=1e-11 * scale)
    assert_allclose(drifting.evaluate(phi + 1), drifting.evaluate(phi) + drift, rtol=0,
                    atol=1e-11 * (scale + np.abs(drift).max()))
    # difference of the two splines is the spline of the linear ramp drift*k/K made periodic:
    # evaluating both at the knots must differ by exactly 0 there.
    assert_allclose(drifting.evaluate(knots[:-1]) - periodic.evaluate(knots[:-1]), 0.0,
                    atol=1e-11 * scale)


# ---------------------------------------------------------------- evaluation


def _lissajous_closed_form(path, phi, k):
    """The Lissajous formula and its derivatives, written out here as the independent
    reference of the compiled evaluation."""
    a, f = np.asarray(path.amplitude), 2 * np.pi * np.asarray(path.frequency)
    theta = f * np.asarray(phi)[..., None] + np.asarray(path.phase)
    return [np.asarray(path.center) + a * np.sin(theta), a * f * np.cos(theta),
            -a * f**2 * np.sin(theta)][k]


@pytest.mark.parametrize("path", [
    figure_eight(),
    LissajousPath((2.0, 1.0, 0.5), (1, 3, 2), (0.1, 0.2, 0.3), (1.0, 2.0, 3.0)),
], ids=["fig8", "lissajous3d"])
def test_lissajous_evaluation_matches_the_closed_form(path):
    # the kernel evaluates the same formula with libm's sin/cos instead of numpy's: an ulp of
    # the argument (|2 pi f phi| <= 25) times the derivative factor (2 pi f)^k: 1e-13 relative
    p, d1, d2 = path.evaluate_all(PHI)
    for k, got in enumerate((p, d1, d2)):
        want = _lissajous_closed_form(path, PHI, k)
        assert got.shape == want.shape
        assert_allclose(got, want, rtol=0, atol=1e-13 * np.abs(want).max())
        assert_allclose(path.evaluate(PHI, k), got, rtol=0, atol=0)


def test_spline_path_from_function_reproduces_the_curve():
    # 1024 knots on the figure-8 (fourth derivative 7.5 (4 pi)^4 ~ 1.9e5 m): the cubic's
    # error ~ h^4 max|p^(4)| / 384 = 5e-10 m; 1e-8 m leaves a factor 20
    fig8 = figure_eight()
    spline = SplinePath.from_function(fig8.evaluate)
    phi = np.linspace(0.0, 1.0, 997)
    assert_allclose(spline.evaluate(phi), fig8.evaluate(phi), rtol=0, atol=1e-8)
