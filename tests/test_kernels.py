"""The numba kernels mirror the Python implementations they are compiled from."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_allclose

from conftest import figure_eight
from flexilc.core import (
    Feedforward,
    LissajousPath,
    SplinePath,
    golden_section_position,
    newton_position,
)
from flexilc.core import kernels as K
from flexilc.core.simulate import wrap_angle


def _spline_with_drift():
    rng = np.random.default_rng(7)
    fig8 = figure_eight()
    pts = fig8.evaluate(np.arange(80) / 80) + 0.05 * rng.standard_normal((80, 2))
    return SplinePath(pts, drift=[0.4, -0.15])


PATHS = {
    "figure8": figure_eight(),
    "lissajous3d": LissajousPath((2.0, 1.0, 0.5), (1, 3, 2), (0.1, 0.2, 0.3), (1.0, 0.0, -1.0)),
    "spline": SplinePath(figure_eight().evaluate(np.arange(64) / 64)),
    "spline_drift": _spline_with_drift(),
}


def _spec(path):
    kind, params, coef = path.kernel_spec()
    return kind, np.ascontiguousarray(params, dtype=float), np.ascontiguousarray(coef, dtype=float)


@pytest.mark.parametrize("name", list(PATHS))
def test_path_eval_matches_evaluate(name, rng):
    path = PATHS[name]
    kind, params, coef = _spec(path)
    phi = np.concatenate([rng.uniform(-1.5, 2.5, 100), [0.0, 1.0, -1.0, 0.5, 1 - 1e-15]])
    p, d1, d2 = np.empty(path.dim), np.empty(path.dim), np.empty(path.dim)
    for ph in phi:
        K.path_eval(kind, params, coef, ph, p, d1, d2)
        # the same arithmetic, compiled: libm vs numpy sin/cos and FMA contraction may differ
        # by an ulp, scaled by |p| ~ 25 and the derivative factors (2 pi f)^k: 1e-12 relative
        for k, got in enumerate((p, d1, d2)):
            ref = path.evaluate(ph, k)
            assert_allclose(got, ref, rtol=0, atol=1e-12 * (1 + np.abs(ref).max()))


def _near_points(path, rng, count=25, offset=0.4):
    s = rng.uniform(0, 1, count)
    t = path.evaluate(s, 1)
    unit = t / np.linalg.norm(t, axis=-1)[:, None]
    off = rng.standard_normal((count, path.dim))
    off -= np.sum(off * unit, axis=1)[:, None] * unit  # normal offset
    off *= offset / np.linalg.norm(off, axis=1)[:, None] * rng.uniform(0, 1, count)[:, None]
    return path.evaluate(s) + off, s + rng.uniform(-0.004, 0.004, count)


@pytest.mark.parametrize("name", list(PATHS))
def test_projection_kernels_match_python(name, rng):
    path = PATHS[name]
    kind, params, coef = _spec(path)
    r, guess = _near_points(path, rng)
    p, d1, d2 = np.empty(path.dim), np.empty(path.dim), np.empty(path.dim)
    for ri, g in zip(r, guess, strict=True):
        ri = np.ascontiguousarray(ri)
        s_newton = K.project_on_path(kind, params, coef, ri, g, 0.02, p, d1, d2)
        ref = newton_position(path, ri, g, 0.02)
        # both are Newton iterations converged to a step < 1e-13: agree to ~1e-12 in phi
        assert abs(s_newton - ref) < 1e-11
        # p, d1, d2 are left evaluated at the returned position
        assert_allclose(p, path.evaluate(s_newton), rtol=0, atol=1e-11)
        assert_allclose(d1, path.evaluate(s_newton, 1), rtol=0, atol=1e-9)
        s_golden = K.golden_on_path(kind, params, coef, ri, g, 0.02, 1e-12)
        ref_golden = golden_section_position(path, ri, g, 0.02, 1e-12)
        # same comparisons in the same order; an ulp difference in a distance can flip one
        # comparison near the end, which moves the result by less than golden section's own
        # resolution (~1e-9 in phi, see test_projection): 1e-9
        assert abs(s_golden - ref_golden) < 1e-9
        assert abs(s_golden - s_newton) < 1e-9


def test_projection_kernel_falls_back_on_negative_curvature():
    # inside the right lobe beyond the tip's centre of curvature (see test_projection)
    path = PATHS["figure8"]
    kind, params, coef = _spec(path)
    r = np.array([14.0, 0.5])
    p, d1, d2 = np.empty(2), np.empty(2), np.empty(2)
    s = K.project_on_path(kind, params, coef, r, 0.25, 0.02, p, d1, d2)
    assert abs(s - golden_section_position(path, r, 0.25, 0.02)) < 1e-9


@pytest.mark.parametrize("interpolation", ["linear", "zoh"])
def test_feedforward_eval_matches_feedforward(interpolation, rng):
    values = rng.standard_normal((50, 2))
    ff = Feedforward(values, s0=0.01, ds=0.02, interpolation=interpolation)
    mode = K.INTERP_LINEAR if interpolation == "linear" else K.INTERP_ZOH
    out = np.empty(2)
    s = np.concatenate([rng.uniform(-0.2, 1.2, 300), ff.grid, ff.grid + 0.01])
    for si in s:
        K.feedforward_eval(values, 0.01, 0.02, mode, si, out)
        # identical arithmetic: exact up to FMA contraction, 1e-15 on O(1) values
        assert_allclose(out, ff(si), rtol=0, atol=1e-15)


def test_wrap_angle_matches_python(rng):
    a = np.concatenate([rng.uniform(-50, 50, 500), [-np.pi, np.pi, 0.0, 3 * np.pi, -7.0]])
    py = wrap_angle(a)
    assert np.all(py >= -np.pi) and np.all(py < np.pi)
    # congruent mod 2 pi: (a - wrap(a)) / 2 pi is an integer up to roundoff of |a| ~ 50
    k = (a - py) / (2 * np.pi)
    assert_allclose(k, np.round(k), rtol=0, atol=1e-13)
    for ai, pi_ in zip(a, py, strict=True):
        assert_allclose(K.wrap_angle(ai), pi_, rtol=0, atol=1e-15)
