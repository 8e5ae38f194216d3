"""The cheap measures of the lap metrics, held to independent computations.

``max_distance_from_path`` projects only the samples that can hold the maximum (a bound
screens the rest); these tests compare it with a brute-force projection of every sample by
SciPy's bounded Brent minimiser, and the AWE case's ``max_nominal_offset_m`` with the
tracked projection of every sample it replaced.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import minimize_scalar

from flexilc.core import max_distance_from_path, track_path_positions


def _brute_force(path, points, guesses, window):
    """Each point's distance from ``path``, minimised by Brent on its own bracket."""
    out = np.empty(len(points))
    for i, (r, g) in enumerate(zip(points, guesses, strict=True)):
        res = minimize_scalar(lambda phi, r=r: float(np.sum((r - path.evaluate(phi)) ** 2)),
                              bounds=(g - window, g + window), method="bounded",
                              options={"xatol": 1e-13})
        out[i] = np.sqrt(res.fun)
    return out


def _lap_like(path, rng, count=600, offset=0.6):
    """Points along a lap of ``path``, off it along the normal by a smooth varying amount."""
    phi = np.sort(rng.uniform(0.0, 1.0, count))
    p, t = path.evaluate(phi), path.evaluate(phi, 1)
    normal = np.stack([-t[:, 1], t[:, 0]], axis=1) / np.linalg.norm(t, axis=1)[:, None]
    amount = offset * np.sin(2 * np.pi * 3 * phi + 0.4) * (0.6 + 0.4 * rng.uniform(size=count))
    return phi, p + normal * amount[:, None]


def test_max_distance_equals_brute_force_with_rough_guesses(fig8, rng):
    path = fig8
    phi, points = _lap_like(path, rng)
    guesses = phi + rng.uniform(-3e-3, 3e-3, phi.shape)  # a reference path's parameter
    window = 0.02
    got = max_distance_from_path(path, points, guesses, window)
    # Brent to 1e-13 in phi: the distance is stationary there, exact to rounding (1e-12 m
    # covers the ~1e-14 m rounding of distances of points ~25 m from the origin)
    assert got == pytest.approx(_brute_force(path, points, guesses, window).max(), abs=1e-12)


def test_max_distance_finds_the_maximum_whose_bound_is_not_the_largest(fig8):
    path = fig8
    phi = np.linspace(0.05, 0.45, 41)
    p, t = path.evaluate(phi), path.evaluate(phi, 1)
    normal = np.stack([-t[:, 1], t[:, 0]], axis=1) / np.linalg.norm(t, axis=1)[:, None]
    amount = np.full(phi.shape, 0.1)
    amount[30] = 0.5  # the farthest point, guessed exactly: its bound is its distance
    points = p + normal * amount[:, None]
    guesses = phi.copy()
    guesses[10] += 0.01  # a near point guessed badly: the largest bound (0.95 m), not the max
    bound = np.linalg.norm(points - path.evaluate(guesses), axis=1)
    assert bound.argmax() == 10 and bound[10] > 0.9
    got = max_distance_from_path(path, points, guesses, 0.02)
    assert got == pytest.approx(_brute_force(path, points, guesses, 0.02).max(), abs=1e-12)
    assert got == pytest.approx(0.5, abs=1e-9)  # the normal offset, to the test's geometry


def test_max_distance_equals_the_tracked_projection_on_a_flown_lap():
    from flexilc.cases.awe import run_awe
    from flexilc.cases.awe.case import lap_metrics

    case, result = run_awe(laps=3)
    for lap in result.laps:
        tr = lap.trajectory
        positions = np.ascontiguousarray(tr.state[tr.n_lead_in:, :2])
        tracked = track_path_positions(case.path, positions, 0.0)  # what laps.csv used
        before = np.max(np.linalg.norm(positions - case.path.evaluate(tracked), axis=1))
        # the same minimiser on the same bracket: equal to rounding (a last digit at most)
        assert lap_metrics(case, lap).max_nominal_offset_m == pytest.approx(before, rel=1e-13,
                                                                            abs=0)


def test_max_distance_bad_input(fig8):
    path = fig8
    with pytest.raises(ValueError, match="positions must have shape"):
        max_distance_from_path(path, np.zeros((3, 3)), np.zeros(3))
    with pytest.raises(ValueError, match="s_guess"):
        max_distance_from_path(path, np.zeros((3, 2)), np.zeros(2))
    with pytest.raises(ValueError, match="window"):
        max_distance_from_path(path, np.zeros((3, 2)), np.zeros(3), window=0.0)
    with pytest.raises(ValueError, match="at least one"):
        max_distance_from_path(path, np.zeros((0, 2)), np.zeros(0))
