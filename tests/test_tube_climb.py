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


_SETS = ['ilc.objective="ear"', "constraints.turn_rate_max_rad_s=2.0943951",
         "constraints.heading_rate_max_deg_s=120", "disturbance.heading_rate_max_deg_s=120",
         "disturbance.heading_saturation_deg=12"]


@pytest.fixture(scope="module")
def lap1_run(tmp_path_factory):
    """A one-lap pure-pursuit run through issue 9's actuator (its lap is the first centre)."""
    from flexilc.config import load_config
    from flexilc.runner import run_to_folder

    out = tmp_path_factory.mktemp("climb") / "lap1"
    config = load_config(None, ["run.laps=1", 'run.mode="continuous"',
                                "disturbance.heading_rate_max_deg_s=120",
                                "disturbance.heading_saturation_deg=12",
                                'ilc.logged_input="applied"'])
    run_to_folder(config, out)
    return out


def _climb(monkeypatch, capsys, run, *options, updates=3):
    """Rows of tube_climb.main at N = 40 (0.3 s a solve), r = 0.5 m."""
    argv = ["tube_climb.py", str(run), "--radius", "0.5", "--iterations", str(updates),
            "--intervals", "40", *options]
    for item in _SETS:
        argv += ["--set", item]
    monkeypatch.setattr("sys.argv", argv)
    tube_climb.main()
    lines = capsys.readouterr().out.splitlines()
    header = lines[1].split(",")
    return [dict(zip(header, line.split(","), strict=True)) for line in lines[2:]]


def _without_time(rows):
    return [{k: v for k, v in r.items() if k != "solve_s"} for r in rows]


def test_climb_loop_options_and_determinism(monkeypatch, capsys, lap1_run):
    plain = _climb(monkeypatch, capsys, lap1_run)
    assert len(plain) == 3 and all(r["status"] == "Solve_Succeeded" for r in plain)
    assert _without_time(_climb(monkeypatch, capsys, lap1_run)) == _without_time(plain)
    # the OCP within 0.5 m of the lap beats the lap (12.953)
    assert float(plain[0]["ocp_ear"]) > 13.0
    assert all(float(r["max_shift_m"]) == 0.0 for r in plain)
    corrected = _climb(monkeypatch, capsys, lap1_run, "--correct", updates=2)
    assert _without_time(corrected)[0] == _without_time(plain)[0]  # acts from update 2 on
    assert float(corrected[1]["max_shift_m"]) > 0.0
    assert corrected[1]["ocp_ear"] != plain[1]["ocp_ear"]
    # a flight that misses a box: the next centre is the OCP lap, inside its boxes (to the
    # dense replay's sampling, 1 mm), where the flown centre lies outside by the miss
    missed = next(k for k, r in enumerate(plain[:-1]) if r["box_misses"] != "0")
    assert float(plain[missed + 1]["centre_excess_max_m"]) > 0.05
    kept = _climb(monkeypatch, capsys, lap1_run, "--ocp-centre-on-miss")
    assert _without_time(kept)[:missed + 1] == _without_time(plain)[:missed + 1]
    assert float(kept[missed + 1]["centre_excess_max_m"]) < 1e-3
