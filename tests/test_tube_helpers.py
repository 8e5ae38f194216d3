"""The helpers moved down for the tube update (cases/awe/tube.py, core/tube_update.py)
give the numbers the old definitions in optimum.py gave (tests/data/tube_helpers_old.npz:
an N = 40 best-EAR lap, its dense lap, the replay's path and feedforward, made with the
old code before the move)."""

from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("casadi")

from flexilc.cases.awe import AWEParameters, build_awe_case  # noqa: E402
from flexilc.cases.awe.tube import dense_lap, replay_reference  # noqa: E402
from flexilc.core import OptimalLapResult, phase_intervals  # noqa: E402
from flexilc.optimum import optimal_lap_ear  # noqa: E402

OLD = np.load(Path(__file__).parent / "data" / "tube_helpers_old.npz")


@pytest.fixture(scope="module")
def solution():
    return OptimalLapResult(time=OLD["time"], state=OLD["state"], control=OLD["control"],
                            phase_durations=OLD["phase_durations"], sigma=None, objective=0.0,
                            lap_time=float(OLD["phase_durations"].sum()), status="",
                            success=True, iterations=0, solve_s=0.0)


@pytest.fixture(scope="module")
def case():
    return build_awe_case(AWEParameters(objective="ear"))


def test_dense_lap_and_phases_are_the_old_numbers(case, solution):
    t, X, u, s = dense_lap(case, solution)
    # the same arithmetic in the same order: equal to rounding (1e-12)
    for new, old in ((t, "dense_t"), (X, "dense_X"), (u, "dense_u"), (s, "dense_s")):
        np.testing.assert_allclose(new, OLD[old], rtol=0, atol=1e-12)
    np.testing.assert_array_equal(phase_intervals(solution), OLD["phase_intervals"])
    assert optimal_lap_ear(case, solution) == pytest.approx(float(OLD["ear"]), abs=1e-12)


def test_replay_reference_is_the_old_construction(case, solution):
    reference = replay_reference(case, solution)
    np.testing.assert_allclose(reference.path.points, OLD["path_points"], atol=1e-12)
    np.testing.assert_allclose(reference.path.drift, OLD["drift"], atol=1e-12)
    np.testing.assert_allclose(reference.feedforward.values[:, 0], OLD["ff"], atol=1e-12)
    assert reference.feedforward.ds == pytest.approx(1 / 2000)


def test_the_reference_starts_where_the_next_lap_does(case, solution):
    """A periodic plan's own start need not be where the kite is: with ``start`` the path's
    s = 0 moves along the lap to the start's projection, and the feedforward with it."""
    plain = replay_reference(case, solution)
    s_start = 0.013
    start = np.append(plain.path.evaluate(s_start), [10.0, 0.0])  # on the lap, at s = 0.013
    moved = replay_reference(case, solution, start=start)
    # the spline's knots are 1e-3 apart: positions agree to its interpolation (1 mm)
    np.testing.assert_allclose(moved.path.evaluate(0.0), start[:2], atol=1e-3)
    s = np.linspace(0.0, 0.98, 50)
    np.testing.assert_allclose(moved.path.evaluate(s), plain.path.evaluate(s + s_start),
                               atol=2e-3)
    np.testing.assert_allclose(moved.feedforward(s)[:, 0], plain.feedforward(s + s_start)[:, 0],
                               atol=2e-3)
