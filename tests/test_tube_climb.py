"""benchmarks/tube_climb.py's helpers: the lap cut at s = 1, the closest passes, the offset
of a point from a polyline (each against a hand computation)."""

import importlib.util
from pathlib import Path

import numpy as np
import pytest

_PATH = Path(__file__).resolve().parent.parent / "benchmarks" / "tube_climb.py"
_spec = importlib.util.spec_from_file_location("tube_climb", _PATH)
tube_climb = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(tube_climb)


def _lap(s_end):
    """A straight lap along x at 2 m/s, s = t / 5, sampled every 0.1 s up to s_end."""
    t = np.arange(0.0, 5.0 * s_end + 1e-9, 0.1)
    X = np.column_stack([2.0 * t, np.zeros_like(t), np.full_like(t, 2.0), np.zeros_like(t)])
    return t, X, np.sin(t), t / 5.0


@pytest.mark.parametrize("s_end", [1.013, 0.99])  # the boundary row past 1; a lap short of it
def test_trim_ends_at_s_one_on_the_line(s_end):
    t, X, u, s = tube_climb.trim_to_lap_end(*_lap(s_end))
    assert s[-1] == 1.0 and np.all(s[:-1] < 1.0) and np.all(np.diff(s) > 0)
    # on this lap s = t / 5 and x = 2 t exactly, so the added row is t = 5, x = 10
    assert t[-1] == pytest.approx(5.0, abs=1e-12)
    assert X[-1, 0] == pytest.approx(10.0, abs=1e-12)
    assert u[-1] == u[-2]  # the set-point held, not extrapolated
    assert len(t) == len(X) == len(u)


def test_closest_pass_times_and_excess():
    t = np.linspace(0.0, 4.0, 401)
    # a lap along x, y = 0.3 sin(pi t / 2): at t = 1 it is 0.3 above the box (0.25 half-width)
    X = np.column_stack([t, 0.3 * np.sin(np.pi * t / 2), np.ones_like(t), np.zeros_like(t)])
    s = t / 4.0
    centres = np.array([[1.2, 0.3], [4.0, 0.0]])  # box 1 sits where the lap peaks
    times, excess = tube_climb.closest_pass_times(t, X, s, [0.25, 1.0], centres, (0.1, 0.1),
                                                  window=1.0)
    # the box-scaled distance max(|x - 1.2| - 0.1, |y - 0.3| - 0.1) is least where both are
    # equal: x in [1.1, 1.3] puts y within 0.3 - 0.3 sin(pi 1.1 / 2) = 0.0037 of 0.3, inside
    assert times[0] == 0.0 and times[-1] == 4.0
    assert 1.1 - 1e-9 <= times[1] <= 1.3 + 1e-9
    assert excess[0] == 0.0
    assert excess[1] == 0.0  # the end (4, 0) is the last box's centre
    far = np.array([[1.2, 1.0], [4.0, 0.0]])  # 0.7 above the peak: excess 0.6 at y = 0.3
    _, excess = tube_climb.closest_pass_times(t, X, s, [0.25, 1.0], far, (0.1, 0.1))
    assert excess[0] == pytest.approx(0.6, abs=1e-9)


def test_polyline_offset_is_the_perpendicular_foot():
    points = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0]])
    np.testing.assert_allclose(tube_climb.polyline_offset(points, np.array([0.4, 0.3])),
                               [0.0, -0.3], atol=1e-12)
    np.testing.assert_allclose(tube_climb.polyline_offset(points, np.array([1.2, 0.7])),
                               [-0.2, 0.0], atol=1e-12)
    np.testing.assert_allclose(tube_climb.polyline_offset(points, np.array([-1.0, -1.0])),
                               [1.0, 1.0], atol=1e-12)  # beyond the end: the vertex
