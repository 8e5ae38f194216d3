"""Path position (eq. 4) on a local bracket, and its rate ds/dt (eq. 6)."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_allclose

from flexilc.core import (
    LissajousPath,
    SplinePath,
    golden_section_position,
    newton_position,
    path_position,
    path_rate,
    track_path_positions,
)
from flexilc.core.projection import project_points


def _points_near(path, rng, count, offset=0.5, along=0.3):
    """Random points within `offset` m (normal) and `along` m (tangential) of the path."""
    s = rng.uniform(0, 1, count)
    t = path.evaluate(s, 1)
    unit = t / np.linalg.norm(t, axis=-1)[:, None]
    normal = np.stack([-unit[:, 1], unit[:, 0]], axis=-1)
    r = (path.evaluate(s) + normal * rng.uniform(-offset, offset, count)[:, None]
         + unit * rng.uniform(-along, along, count)[:, None])
    guess = s + rng.uniform(-0.005, 0.005, count)
    return r, guess


def _sqdist(path, r, phi):
    d = r - path.evaluate(phi)
    return np.sum(d * d, axis=-1)


def test_golden_and_newton_agree_and_are_local_minima(fig8, rng):
    r, guess = _points_near(fig8, rng, 40)
    for ri, g in zip(r, guess, strict=True):
        s_newton = newton_position(fig8, ri, g)
        s_golden = golden_section_position(fig8, ri, g)
        # Golden section compares distances; near the minimum D(phi) - D* = |p'|^2 dphi^2 / 2
        # with |p'| >= 94 on this path, and D is computed with absolute roundoff ~ 2 |r - p|
        # * eps * 25 m ~ 1e-14 for offsets <= 0.6 m, so golden section resolves phi only to
        # sqrt(2e-14 / 94^2) ~ 1.5e-9 in the worst case (measured worst 6e-10 over 3000
        # points). 1e-9 in phi is 1e-7 m along the path.
        assert abs(s_newton - s_golden) < 1e-9
        assert abs(s_newton - g) < 0.02
        # stationarity (the foot-point condition) holds to Newton's accuracy
        d = ri - fig8.evaluate(s_newton)
        t = fig8.evaluate(s_newton, 1)
        assert abs(d @ t) <= 1e-10 * np.linalg.norm(t) * max(np.linalg.norm(d), 1e-3)
        # local minimiser: a step of 1e-4 raises D by |p'|^2 1e-8 / 2 >= 4e-5 m^2, far above
        # roundoff
        here = _sqdist(fig8, ri, s_newton)
        assert _sqdist(fig8, ri, s_newton + 1e-4) > here
        assert _sqdist(fig8, ri, s_newton - 1e-4) > here


def test_golden_against_dense_sampling(fig8, rng):
    # Independent brute force: sample the bracket densely, then refine the best sample with a
    # parabola through its neighbours. Grid 4e-6 in phi; parabola refinement error ~ grid^2
    # times the relative size of D''' / D'' (~1e2) ~ 1e-9, so 1e-8 is a safe tolerance.
    r, guess = _points_near(fig8, rng, 8)
    for ri, g in zip(r, guess, strict=True):
        grid = np.linspace(g - 0.02, g + 0.02, 10001)
        D = _sqdist(fig8, ri, grid)
        i = int(np.argmin(D))
        assert 0 < i < len(grid) - 1
        h = grid[1] - grid[0]
        vertex = grid[i] + 0.5 * h * (D[i - 1] - D[i + 1]) / (D[i - 1] - 2 * D[i] + D[i + 1])
        assert abs(golden_section_position(fig8, ri, g) - vertex) < 1e-8
        assert abs(path_position(fig8, ri, g, method="golden") - vertex) < 1e-8
        assert abs(path_position(fig8, ri, g, method="newton") - vertex) < 1e-8


def test_crossing_picks_branch_of_guess(fig8):
    # Near (0, 0) the figure-8 passes twice (phi = 0 and phi = 0.5). With the branch tangents
    # t0 = (50 pi, -30 pi), t1 = (-50 pi, -30 pi), the projection on each branch is to first
    # order phi = s_branch + r.t/|t|^2; the second-order error is |r|^2 |p''| / |p'|^2 ~ 1e-6.
    r = np.array([0.05, 0.03])
    for s_branch, t in ((0.0, np.array([50.0, -30.0]) * np.pi),
                        (0.5, np.array([-50.0, -30.0]) * np.pi),
                        (1.0, np.array([50.0, -30.0]) * np.pi)):
        for method in ("newton", "golden"):
            s = path_position(fig8, r, s_branch + 0.003, method=method)
            assert abs(s - (s_branch + r @ t / (t @ t))) < 1e-5
    # the two candidates are genuinely different points of the path (different branches)
    a = newton_position(fig8, r, 0.0)
    b = newton_position(fig8, r, 0.5)
    assert abs(b - a - 0.5) < 1e-3
    assert not np.allclose(fig8.evaluate(a + 0.01), fig8.evaluate(b + 0.01), atol=1.0)


def test_bracket_is_respected_far_from_minimum(fig8):
    # The true minimiser is far outside the bracket: the result must stay in the bracket
    # (continuity with the previous s), at its edge nearest the minimum.
    r = fig8.evaluate(0.3)
    s = golden_section_position(fig8, r, 0.2, window=0.02)
    assert_allclose(s, 0.22, atol=1e-9)
    s = newton_position(fig8, r, 0.2, window=0.02)
    assert_allclose(s, 0.22, atol=1e-9)


def test_project_points_equals_scalar_version(fig8, rng):
    r, guess = _points_near(fig8, rng, 60)
    batch = project_points(fig8, r, guess)
    scalar = np.array([newton_position(fig8, ri, g) for ri, g in zip(r, guess, strict=True)])
    # both are converged Newton iterations (steps < 1e-12): agree to ~1e-12 in phi
    assert_allclose(batch, scalar, rtol=0, atol=1e-11)


def test_project_points_negative_curvature_falls_back_like_scalar(fig8):
    # (Caught a bug in the pure-Python branch: a point with curvature <= 0 got step 0 and was
    # marked converged, returning the guess instead of falling back to golden section.)
    # (14, 0.5) lies inside the right lobe, 11 m from the tip p(0.25) = (25, 0), beyond the
    # tip's centre of curvature (radius |p'|^2/|p''| = 9 m): at the guess 0.25 the curvature
    # |p'|^2 - (r - p).p'' is negative, phi = 0.25 is not even stationary, and the local
    # minimiser on [0.23, 0.27] is an edge of the bracket.
    r = np.array([[14.0, 0.5]])
    scalar = newton_position(fig8, r[0], 0.25)
    golden = golden_section_position(fig8, r[0], 0.25)
    assert abs(scalar - golden) < 1e-9
    assert _sqdist(fig8, r[0], golden) < _sqdist(fig8, r[0], 0.25)
    assert_allclose(project_points(fig8, r, [0.25]), [scalar], atol=1e-9)


def test_track_path_positions_is_continuous_over_a_lap(fig8):
    # a slightly offset copy of the path, sampled densely; positions must rise past 1
    # (unwrapped) and match the sample parameters to O(offset * curvature) ~ 1e-3.
    phi = np.linspace(0, 1.02, 800)
    t = fig8.evaluate(phi, 1)
    normal = np.stack([-t[:, 1], t[:, 0]], axis=-1) / np.linalg.norm(t, axis=-1)[:, None]
    pts = fig8.evaluate(phi) + 0.01 * normal
    s = track_path_positions(fig8, pts, 0.0)
    assert np.all(np.diff(s) > 0)
    # moving exactly along the normal keeps the foot point: s == phi to Newton accuracy
    assert_allclose(s, phi, rtol=0, atol=1e-10)


@pytest.mark.parametrize("which", ["fig8", "spline"])
def test_path_rate_matches_finite_difference_of_projection(fig8, rng, which):
    if which == "fig8":
        path = fig8
    else:
        K = 64
        base = fig8.evaluate(np.arange(K) / K)
        path = SplinePath(base + 0.05 * rng.standard_normal(base.shape), drift=[0.2, -0.1])
    for _ in range(6):
        s0 = rng.uniform(0.05, 0.95)
        t = path.evaluate(s0, 1)
        normal = np.array([-t[1], t[0]]) / np.linalg.norm(t)
        r0 = path.evaluate(s0) + rng.uniform(-0.8, 0.8) * normal  # off the path: eq. 6's
        v = rng.normal(size=2) * 8.0                                # curvature term matters
        r0_s = newton_position(path, r0, s0)
        assert abs(r0_s - s0) < 1e-10  # moved along the normal: the foot point stays at s0

        def s_of(tau, r0=r0, v=v, r0_s=r0_s, path=path):
            return newton_position(path, r0 + v * tau, r0_s)

        h = 1e-4
        fd = (s_of(h) - s_of(-h)) / (2 * h)
        rate = path_rate(path, r0, v, r0_s)
        # Central difference: truncation h^2/6 |s'''| with |s'''| <~ 1e2 |ds/dt| here gives
        # ~1e-7 relative; the projection error 1e-13 / h = 1e-9. A dropped curvature term
        # (r - p).p'' changes ds/dt by |offset| |p''| / |p'|^2 ~ 1e-2 relative or more.
        assert_allclose(rate, fd, rtol=2e-6, atol=1e-9)
    # vectorised over leading axes
    s = np.array([0.1, 0.4])
    r = path.evaluate(s)
    v = np.array([[1.0, 2.0], [-3.0, 0.5]])
    expected = [path_rate(path, r[i], v[i], s[i]) for i in range(2)]
    assert_allclose(path_rate(path, r, v, s), expected, rtol=1e-14)


def test_path_rate_on_circle_closed_form():
    # circle of radius R: a point at radius rho moving tangentially at speed c has angular
    # rate c / rho, i.e. ds/dt = c / (2 pi rho), independent of R (exact closed form).
    R, rho, c = 3.0, 3.7, 2.5
    circle = LissajousPath((R, R), (1, 1), (0.5 * np.pi, 0.0))  # (R cos, R sin)
    s = 0.13
    ang = 2 * np.pi * s
    r = rho * np.array([np.cos(ang), np.sin(ang)])
    v = c * np.array([-np.sin(ang), np.cos(ang)])
    assert_allclose(path_rate(circle, r, v, s), c / (2 * np.pi * rho), rtol=1e-13)


def test_bad_arguments(fig8):
    with pytest.raises(ValueError):
        golden_section_position(fig8, [0.0, 0.0], 0.0, window=0.0)
    with pytest.raises(ValueError):
        path_position(fig8, [0.0, 0.0], 0.0, method="bisection")
