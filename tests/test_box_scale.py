"""box_scale: how many times its box a waypoint pass needed (the robustness table's
``worst_box_scale`` and laps.csv's ``max_box_scale``), against independent computations."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from flexilc.cases.awe import box_scale, passes_through_box


def dense_box_scale(points, center, half_width, n=20001):
    """The same minimum by sampling every segment at n points (error <= the segment's box-scaled
    length / (n - 1))."""
    P = np.asarray(points, float)
    t = np.linspace(0.0, 1.0, n)[:, None]
    best = np.inf
    for a, b in zip(P[:-1], P[1:], strict=True):
        q = a + t * (b - a)
        best = min(best, float(np.min(np.max(np.abs((q - center) / half_width), axis=1))))
    return best


@pytest.mark.parametrize(("points", "expected"), [
    ([[0.5, 0.0]], 2.0),                   # one point, twice the half-width out in x
    ([[-1.0, 0.3], [1.0, 0.3]], 1.2),      # a horizontal line 0.3 above a 0.25 box
    ([[0.75, -1.0], [0.75, 1.0]], 3.0),    # a vertical line 0.75 to the right
    ([[1.0, 0.0], [0.0, 1.0]], 2.0),       # a diagonal past the corner: at (0.5, 0.5)
    ([[0.1, 0.1], [2.0, 2.0]], 0.4),       # starts inside
])
def test_box_scale_by_hand(points, expected):
    """Worked cases, box +-0.25 m about the origin."""
    assert box_scale(points, [0.0, 0.0], [0.25, 0.25]) == pytest.approx(expected, abs=1e-12)


def test_box_scale_with_unequal_half_widths():
    """A line y = 0.4 against a box +-0.5 x +-0.2: the y offset needs 2 boxes wherever
    |x| <= 1, so the answer is 2 (not the Euclidean 0.4 / 0.2 reading of a corner)."""
    assert box_scale([[-3.0, 0.4], [3.0, 0.4]], [0.0, 0.0], [0.5, 0.2]) == pytest.approx(2.0)


coordinate = st.floats(-3.0, 3.0, allow_nan=False)


@settings(max_examples=150, deadline=None)
@given(st.lists(st.tuples(coordinate, coordinate), min_size=2, max_size=6),
       st.floats(0.05, 1.0), st.floats(0.05, 1.0))
def test_box_scale_matches_dense_sampling(points, hx, hy):
    """Exact candidates against 20,001 samples a segment: within the sampling's resolution
    (the segment's box-scaled length over 20,000, at most 6 / 0.05 / 2e4 = 6e-3), never
    above the sampled minimum by more than rounding."""
    P = np.asarray(points)
    hw = np.array([hx, hy])
    exact = box_scale(P, [0.2, -0.1], hw)
    dense = dense_box_scale(P, np.array([0.2, -0.1]), hw)
    length = np.max(np.linalg.norm(np.diff(P, axis=0) / hw, axis=1))
    assert exact <= dense + 1e-9
    assert dense - exact <= length / 2e4 + 1e-9


@settings(max_examples=150, deadline=None)
@given(st.lists(st.tuples(coordinate, coordinate), min_size=1, max_size=6),
       st.floats(0.5, 3.0))
def test_box_scale_agrees_with_passes_through_box(points, k):
    """The pass enters the box grown k times exactly when box_scale <= k (away from the
    boundary k = box_scale itself, where rounding decides)."""
    P = np.asarray(points)
    hw = np.array([0.25, 0.4])
    scale = box_scale(P, [0.0, 0.0], hw)
    if abs(scale - k) > 1e-9:
        assert passes_through_box(P, -k * hw, k * hw) is (scale <= k)
