"""Feedforward interpolation in s, the path through a prediction, re-parameterisation by s."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from numpy.testing import assert_allclose

from flexilc.core import (
    ConfigurationError,
    Feedforward,
    FlexILCError,
    path_through_prediction,
    reparameterize,
)

# Interpolation of O(1) values: results are exact up to a few ulp -> atol 1e-14.


def test_linear_feedforward_values_and_clamping():
    values = np.array([[0.0, 10.0], [1.0, 20.0], [4.0, 0.0], [-2.0, 5.0]])
    ff = Feedforward(values, s0=0.125, ds=0.25)  # grid 0.125, 0.375, 0.625, 0.875
    assert_allclose(ff.grid, [0.125, 0.375, 0.625, 0.875])
    assert_allclose(ff(ff.grid), values, rtol=0, atol=1e-14)
    # a quarter of the way from grid point 1 to 2
    assert_allclose(ff(0.4375), 0.75 * values[1] + 0.25 * values[2], rtol=0, atol=1e-14)
    # midpoint of the last interval (the k = K-2 branch)
    assert_allclose(ff(0.75), 0.5 * (values[2] + values[3]), rtol=0, atol=1e-14)
    # clamped outside [s0, s0 + (K-1) ds] (Section II.C)
    assert_allclose(ff([-3.0, 0.0, 0.1]), np.repeat(values[:1], 3, axis=0), rtol=0, atol=0)
    assert_allclose(ff([0.9, 1.0, 7.0]), np.repeat(values[-1:], 3, axis=0), rtol=0, atol=0)
    # shape s.shape + (m,)
    assert ff(np.zeros((2, 3))).shape == (2, 3, 2)
    assert ff(0.5).shape == (2,)


def test_linear_feedforward_reproduces_linear_data(rng):
    ds, s0 = 0.005, 0.0025
    grid = s0 + ds * np.arange(200)
    ff = Feedforward(3.0 - 2.0 * grid, s0=s0, ds=ds)  # 1-D values become (K, 1)
    assert ff.values.shape == (200, 1)
    s = rng.uniform(grid[0], grid[-1], 500)
    assert_allclose(ff(s)[:, 0], 3.0 - 2.0 * s, rtol=0, atol=1e-13)


def test_zoh_feedforward_holds_each_value_over_its_step():
    values = np.array([[1.0], [2.0], [3.0], [4.0]])
    ff = Feedforward(values, s0=0.25, ds=0.5, interpolation="zoh")  # steps centred at 0.25+k/2
    # each value on [s_k - ds/2, s_k + ds/2): boundaries at 0, 0.5, 1.0, 1.5 (exact in binary)
    s = np.array([0.0, 0.2, 0.49, 0.5, 0.74, 0.99, 1.0, 1.2, 1.49, 1.5, 1.7])
    expected = np.array([1, 1, 1, 2, 2, 2, 3, 3, 3, 4, 4], dtype=float)
    assert_allclose(ff(s)[:, 0], expected, rtol=0, atol=0)
    # clamped outside
    assert_allclose(ff([-5.0, -0.01, 2.0, 9.0])[:, 0], [1, 1, 4, 4], rtol=0, atol=0)


def test_feedforward_bad_configuration():
    with pytest.raises(ConfigurationError):
        Feedforward(np.zeros(4), 0.0, 0.1, interpolation="cubic")
    with pytest.raises(ConfigurationError):
        Feedforward(np.zeros(4), 0.0, 0.0)


def test_path_through_prediction_passes_through_all_points(rng):
    Nq = 40
    s = np.arange(Nq + 1) / Nq
    # an open predicted path: a figure-8 plus a slow drift (the end misses the start)
    P = np.stack([25 * np.sin(2 * np.pi * s) + 0.3 * s, -7.5 * np.sin(4 * np.pi * s) - 0.2 * s],
                 axis=-1) + 0.01 * rng.standard_normal((Nq + 1, 2))
    path = path_through_prediction(P)
    # every predicted point, the start and the end included: coefficients of the fit are
    # c0 = the data exactly; k/N may round into the segment below (t ~ 1e-17): 1e-12 m
    assert_allclose(path.evaluate(s), P, rtol=0, atol=1e-12)
    assert_allclose(path.drift, P[-1] - P[0], rtol=0, atol=0)
    # periodic up to the drift, and smooth across the lap boundary
    phi = rng.uniform(-0.5, 0.5, 30)
    assert_allclose(path.evaluate(phi + 1), path.evaluate(phi) + path.drift, rtol=0, atol=1e-11)
    assert_allclose(path.evaluate(1 + 1e-9, 1), path.evaluate(1 - 1e-9, 1), rtol=0, atol=1e-4)


def test_path_through_closed_prediction_has_no_drift():
    s = np.arange(21) / 20
    P = np.stack([np.cos(2 * np.pi * s), np.sin(2 * np.pi * s)], axis=-1)
    path = path_through_prediction(P)
    assert_allclose(path.drift, 0.0, atol=1e-15)  # cos/sin of 2 pi: ~2.4e-16


def test_reparameterize_exact_on_linear_data(rng):
    s = np.sort(rng.uniform(0.01, 0.99, 60))  # the query range [0, 1] overhangs both ends
    a, b = np.array([1.0, -2.0, 0.5]), np.array([3.0, 0.25, -4.0])
    values = a + s[:, None] * b
    q = np.concatenate([np.linspace(0, 1, 201), [-0.3, 1.4]])
    # linear interpolation and linear extrapolation from the two end samples reproduce a
    # linear function exactly, up to roundoff ~ eps |b| / min(diff s) * |ds| ~ 1e-13
    assert_allclose(reparameterize(s, values, q), a + q[:, None] * b, rtol=0, atol=1e-12)
    # extrapolation really uses the two end samples (not clamping)
    assert not np.allclose(reparameterize(s, values, [-0.3]), values[0])


def test_reparameterize_interpolates_nonlinear_data_between_samples():
    s = np.array([0.0, 0.1, 0.4, 1.0])
    v = np.array([[0.0], [1.0], [-1.0], [5.0]])
    out = reparameterize(s, v, [0.05, 0.25, 0.7])
    assert_allclose(out[:, 0], [0.5, 0.0, 2.0], rtol=0, atol=1e-14)


@pytest.mark.parametrize("s", [[0.0, 0.2, 0.2, 0.5], [0.0, 0.3, 0.25, 0.6]])
def test_reparameterize_raises_on_non_increasing_s(s):
    with pytest.raises(FlexILCError):
        reparameterize(np.array(s), np.zeros((4, 1)), [0.1])


@settings(max_examples=60, deadline=None)
@given(
    gaps=arrays(np.float64, st.integers(2, 40), elements=st.floats(1e-3, 1.0)),
    data=st.data(),
)
def test_reparameterize_matches_numpy_interp_inside_the_samples(gaps, data):
    # independent computation: np.interp, column by column, for queries inside [s0, s_end]
    # (np.interp clamps outside, where reparameterize extrapolates, so those are excluded)
    s = np.concatenate([[0.0], np.cumsum(gaps)])
    values = data.draw(arrays(np.float64, (len(s), 3), elements=st.floats(-1e3, 1e3)))
    q = data.draw(arrays(np.float64, st.integers(1, 30),
                         elements=st.floats(0.0, float(s[-1]))))
    got = reparameterize(s, values, q)
    want = np.stack([np.interp(q, s, values[:, j]) for j in range(3)], axis=-1)
    # both are (1-w) v_i + w v_i+1 up to the order of operations: a few ulp of max |v|
    assert_allclose(got, want, rtol=0, atol=1e-12 * (1.0 + np.abs(values).max()))


def test_reparameterize_raises_on_nan_path_position():
    with pytest.raises(FlexILCError, match="not increasing at sample 1"):
        reparameterize(np.array([0.0, 0.2, np.nan, 0.5]), np.zeros((4, 1)), [0.1])


def test_reparameterize_checks_lengths_and_keeps_shapes():
    s = np.linspace(0.0, 1.0, 5)
    with pytest.raises(FlexILCError, match="5 path positions"):
        reparameterize(s, np.zeros((3, 2)), [0.5])  # would read past the values
    values = np.arange(5 * 2 * 3, dtype=float).reshape(5, 2, 3)  # linear in the sample index
    q = np.array([[0.1, 0.5], [0.9, 1.0]])
    out = reparameterize(s, values, q)
    assert out.shape == (2, 2, 2, 3)
    assert_allclose(out, values[0] + (q * 4)[..., None, None] * 6.0, rtol=0, atol=1e-12)
