"""``flexilc optimum --init RUN`` starts from the run's last lap cut at s = 1 by
:func:`flexilc.core.trim_to_lap_end` (the tube update's cut, one definition): rows past s = 1
are cut, a lap that ends within a few steps of s = 1 is extended linearly, and a lap that does
not move forward at its end or ends far short of s = 1 is refused with a ConfigurationError
that names the cause.

The laps are flown exactly on the nominal path (states from the path's own evaluation), so
the path positions tracked from them are the ones they were made at (to the projection's
1e-12) and the guesses are compared at 1e-6 (the CSV's 12 significant digits).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("casadi")

from flexilc.cases.awe import build_awe_case  # noqa: E402
from flexilc.cases.awe.optimal_model import awe_optimal_problem, lap_guess  # noqa: E402
from flexilc.core import (  # noqa: E402
    ConfigurationError,
    FlexILCError,
    PathSpeedError,
    trim_to_lap_end,
)
from flexilc.optimum import _run_guess  # noqa: E402


@pytest.fixture(scope="module")
def case():
    return build_awe_case()


@pytest.fixture(scope="module")
def problem(case):
    return awe_optimal_problem(case, "discrete", "ear", 40)


def _lap_on_path(case, s):
    """A lap flown exactly on the nominal path at 8 m/s of path length per unit s: its
    states at path positions ``s``, heading along the tangent, set-point = heading."""
    p, dp = case.path.evaluate(s), case.path.evaluate(s, 1)
    psi = np.arctan2(dp[:, 1], dp[:, 0])
    speed = np.linalg.norm(dp, axis=1)
    t = np.concatenate([[0.0], np.cumsum(np.diff(s) * 0.5 * (speed[1:] + speed[:-1]) / 8.0)])
    X = np.column_stack([p, speed * 0 + 8.0, np.unwrap(psi)])
    return t, X, psi, s


def _write_run(folder: Path, t, X, u, s, lap=3):
    folder.mkdir(parents=True, exist_ok=True)
    rows = np.column_stack([np.full(len(t), lap), t + 40.0, s, X, u])
    np.savetxt(folder / "trajectories.csv", rows, delimiter=",", fmt="%.12g",
               header="lap,t_s,s,rx_m,ry_m,v_mps,psi_rad,u_rad", comments="")
    return folder


def _same_guess(a, b, atol):
    np.testing.assert_allclose(a.state, b.state, atol=atol)
    np.testing.assert_allclose(a.control, b.control, atol=atol)
    np.testing.assert_allclose(a.phase_durations, b.phase_durations, atol=atol)


def test_a_lap_ending_one_step_short_is_extended_to_s_one(case, problem, tmp_path):
    s = np.linspace(0.0, 1.0, 2001)[:-1]  # the rows of a run: the s = 1 row starts the next lap
    t, X, u, _ = _lap_on_path(case, s)
    guess = _run_guess(problem, case, _write_run(tmp_path / "run", t, X, u, s))
    # the reference: the same lap with its s = 1 row extrapolated from the last two rows
    tt, XX, uu, ss = trim_to_lap_end(t, X, u, s)
    assert ss[-1] == 1.0 and len(ss) == len(s) + 1
    sigma = np.concatenate([s, [1.0]])
    _same_guess(guess, lap_guess(problem, case, tt, XX, uu, sigma), atol=1e-6)


def test_rows_past_s_one_are_cut(case, problem, tmp_path):
    """A log that runs on past the crossing (a lab's, or a hand-cut CSV): the guess is that of
    the lap cut at s = 1, the rows past it interpolated away, not of the longer lap."""
    s = np.linspace(0.0, 1.08, 2161)
    t, X, u, _ = _lap_on_path(case, s)
    guess = _run_guess(problem, case, _write_run(tmp_path / "run", t, X, u, s))
    tt, XX, uu, ss = trim_to_lap_end(t, X, u, s)
    assert ss[-1] == 1.0 and np.all(ss[:-1] < 1.0)
    _same_guess(guess, lap_guess(problem, case, tt, XX, uu, ss), atol=1e-6)
    # the guess's lap ends at the interpolated time of s = 1, the rows past it unused
    assert guess.phase_durations.sum() == pytest.approx(tt[-1], abs=1e-6)
    assert guess.phase_durations.sum() < t[-1] - 0.1


def test_a_lap_not_moving_forward_at_its_end_is_refused(case, problem, tmp_path):
    s = np.linspace(0.0, 1.0, 2001)[:-1]
    t, X, u, _ = _lap_on_path(case, s)
    # the last row stands 2 cm back along the path from the one before (ds/dt < 0)
    X[-1, :2] = X[-2, :2] - 0.02 * (X[-2, :2] - X[-3, :2]) / np.linalg.norm(X[-2, :2]
                                                                             - X[-3, :2])
    folder = _write_run(tmp_path / "run", t, X, u, s)
    with pytest.raises(ConfigurationError, match=r"--init .*run.*ds/dt"):
        _run_guess(problem, case, folder)


def test_a_lap_ending_far_short_of_s_one_is_refused(case, problem, tmp_path):
    s = np.linspace(0.0, 0.6, 1201)  # a lap stopped at s = 0.6 (lost, or cut short)
    t, X, u, _ = _lap_on_path(case, s)
    folder = _write_run(tmp_path / "run", t, X, u, s)
    with pytest.raises(ConfigurationError, match=r"--init .*ends at s = 0\.6"):
        _run_guess(problem, case, folder)


def test_trim_to_lap_end_refuses_to_extrapolate_backwards():
    t = np.arange(5.0)
    s = np.array([0.0, 0.3, 0.6, 0.9, 0.9])  # standing still at its end
    with pytest.raises(PathSpeedError, match="ds/dt"):
        trim_to_lap_end(t, np.zeros((5, 2)), np.zeros(5), s)
    with pytest.raises(FlexILCError, match="no row before s = 1"):
        trim_to_lap_end(t, np.zeros((5, 2)), np.zeros(5), s + 1.0)


def test_only_the_last_lap_is_read(case, problem, tmp_path):
    """--init parses only the last lap's rows (a long run's trajectories.csv is hundreds of
    MB; flexilc.trajectory_file indexes it in one pass): a value that is not a number in an
    earlier lap does not stop it (it used to load and parse the whole file), and the guess
    is the one from the last lap alone."""
    s = np.linspace(0.0, 1.0, 2001)[:-1]
    t, X, u, _ = _lap_on_path(case, s)
    alone = _run_guess(problem, case, _write_run(tmp_path / "alone", t, X, u, s))
    folder = _write_run(tmp_path / "run", t, X, u, s)
    text = (folder / "trajectories.csv").read_text().splitlines()
    earlier = [",".join(["1", "0.0", "0.5", "nan?", "0", "8", "0", "0"])] * 5
    (folder / "trajectories.csv").write_text("\n".join([text[0], *earlier, *text[1:]]) + "\n")
    _same_guess(_run_guess(problem, case, folder), alone, atol=0.0)
