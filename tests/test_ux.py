"""Commands that do what they say (a user review's defects): a baseline that does not stop on
a noisy lap, a lap that runs backwards that does not end a run, compare's rows that say what
they fly, arguments refused before any folder is made or header printed, robustness's
ignored keys named, and one performance index for every method."""

from __future__ import annotations

import csv
import math
import sys
from pathlib import Path

import numpy as np
import pytest

from flexilc.cases.awe import build_awe_case, lap_metrics
from flexilc.cli import main
from flexilc.compare import COLUMNS, Bound, compare_methods
from flexilc.config import load_config
from flexilc.core import (
    ConfigurationError,
    FeedbackOnly,
    FlexILCError,
    LapRecord,
    LapResult,
    PathSpeedError,
    forward_samples,
    reparameterize,
    track_path_positions,
)
from flexilc.robustness import ignored_keys, parse_scenarios
from flexilc.runner import build_run, fly_laps

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # repository root


def _laps_csv(path):
    with open(path, newline="") as handle:
        return list(csv.DictReader(handle))


@pytest.fixture(scope="module")
def lap1():
    case = build_awe_case()
    lap = case.simulator.simulate_lap(case.initial_state, case.initial_reference)
    return case, lap


# --- item 1: the feedback-only baseline on a lap whose measured path position steps back ---

def test_forward_samples_keeps_the_samples_that_move_forward():
    s = np.array([0.0, 0.1, 0.08, 0.2, 0.2, 0.15, 0.3])
    assert forward_samples(s).tolist() == [True, True, False, True, False, False, True]
    with pytest.raises(FlexILCError, match="at least 2"):
        forward_samples(np.array([0.3, 0.1]))  # nothing moves forward: nothing to judge


def test_feedback_only_judges_a_lap_that_steps_back_on_its_forward_samples(lap1):
    case, lap = lap1
    clean = FeedbackOnly(case.ilc).update(lap, case.initial_reference)
    s = lap.path_position.copy()
    for k in (5, 400, 1500):  # a noisy projection steps back by a few 1e-5 here and there
        s[k] = s[k - 1] - 3e-5
    noisy = LapRecord(lap.time, lap.state, lap.input, s)
    with pytest.raises(FlexILCError, match="not increasing"):
        case.ilc.update(noisy, case.initial_reference)  # the learning refuses such a lap
    update = FeedbackOnly(case.ilc).update(noisy, case.initial_reference)
    # the same lap without three of its 2,958 samples, each 5 ms from its neighbours:
    # linear interpolation over 10 ms instead of 5 ms moves a node value by at most
    # ~(10 ms)^2 |v''| / 8 ~ 1e-5 m/s; the objective is a sum of 200 speeds (~1678)
    assert update.nominal_objective == pytest.approx(clean.nominal_objective, rel=1e-7)
    assert update.nominal_objective != clean.nominal_objective  # the three samples are out
    assert update.reference is case.initial_reference and update.lp.status == "no update"


def test_flexilc_run_flies_the_baseline_in_a_noisy_world_without_a_lap_filter(tmp_path):
    out = tmp_path / "run"
    assert main(["run", "--laps", "3", "--mode", "continuous", "--quiet", "--out", str(out),
                 "--set", 'run.method="feedback_only"',
                 "--set", "disturbance.noise_position_m=0.02"]) == 0
    laps = _laps_csv(out / "laps.csv")
    assert len(laps) == 3 and all(r["update_error"] == "" for r in laps)
    assert all(r["lp_status"] == "no update" for r in laps)


def test_robustness_baseline_without_a_lap_filter_completes_every_row(tmp_path):
    out = tmp_path / "rob"
    assert main(["robustness", "--laps", "3", "--seeds", "1", "--scenarios", "noise",
                 "--set", 'run.method="feedback_only"', "--out", str(out)]) == 0
    rows = _laps_csv(out / "robustness.csv")
    assert len(rows) == 3
    assert all(r["laps_completed"] == "3" and r["stopped_reason"] == "completed" for r in rows)


# --- item 2: a lap that runs backwards along its path ---

def test_a_lap_that_steps_back_fails_its_update_with_path_speed_error(lap1):
    case, lap = lap1
    s = lap.path_position.copy()
    s[1:30] = -np.linspace(1e-5, 3e-4, 29)  # runs backwards from its start (unicycle lap 32)
    with pytest.raises(PathSpeedError, match="not increasing at sample 0"):
        case.ilc.update(LapRecord(lap.time, lap.state, lap.input, s), case.initial_reference)


def test_unicycle_run_goes_on_after_a_lap_that_runs_backwards_and_prints_its_table(
        capsys, monkeypatch):
    from examples.unicycle import main as unicycle

    from flexilc.core import FlexibleTimeILC, PathSpeedError

    # measured 2026-12-15 before the re-grid and respacing merges: lap 32 of 40 discrete laps
    # started backwards along its path and every update after it failed; since them all 40
    # updates succeed, so the lap that steps back is forced here (laps 5 and 6: a
    # PathSpeedError as core/lap.py raises it), and the run must go on past it
    update = FlexibleTimeILC.update
    calls = []

    def stepping_back(self, lap, *args, **kwargs):
        calls.append(1)
        if len(calls) in (5, 6):
            raise PathSpeedError("path position is not increasing at sample 3 (forced)")
        return update(self, lap, *args, **kwargs)

    monkeypatch.setattr(FlexibleTimeILC, "update", stepping_back)
    assert unicycle.main(["8", "discrete"]) == 0
    printed = capsys.readouterr().out.splitlines()
    rows = [line.split() for line in printed[1:9]]
    assert [int(r[0]) for r in rows] == list(range(1, 9))
    failed = [int(r[0]) for r in rows if r[-2:] == ["not", "solved"]]
    assert failed == [5, 6]
    reasons = [line for line in printed if line.startswith("update of lap ")]
    assert len(reasons) == 2 and all(
        "failed: PathSpeedError: path position is not increasing" in line for line in reasons)
    assert printed[-1] == "2 of 8 updates failed (the next lap flew the same reference)"


def test_run_laps_goes_on_after_a_lap_whose_path_position_steps_back(lap1):
    import dataclasses

    from flexilc.core import run_laps

    case, _ = lap1

    class SteppingBack:  # lap 2's logged path position steps back once, mid-lap
        def __init__(self):
            self.laps = 0

        def simulate_lap(self, *args):
            tr = case.simulator.simulate_lap(*args)
            self.laps += 1
            if self.laps == 2:
                s = tr.path_position.copy()
                s[700] = s[699] - 1e-5
                tr = dataclasses.replace(tr, path_position=s)
            return tr

    result = run_laps(SteppingBack(), case.ilc, case.initial_reference, case.initial_state, 3)
    assert result.error is None and result.n_laps == 3
    first, second, third = result.laps
    assert isinstance(second.update_error, PathSpeedError) and second.update is None
    assert third.reference is second.reference and third.update is not None


def test_unicycle_table_of_a_run_stopped_early(capsys, monkeypatch):
    from examples.unicycle import main as unicycle

    real = unicycle.run

    def stopped(laps, mode):  # a lap that runs backwards, then a run stopped by an error
        result, setup = real(2, mode)
        lap = result.laps[-1]
        tr = lap.trajectory
        s = tr.path_position.copy()
        s[1:10] = -np.linspace(1e-5, 1e-4, 9)
        result.laps[-1] = LapResult(lap.index, type(tr)(
            time=tr.time, state=tr.state, input=tr.input, path_position=s,
            lap_time=tr.lap_time), lap.reference, None, None, FlexILCError("test"))
        result.error = FlexILCError("path lost at lap 3")
        return result, setup

    monkeypatch.setattr(unicycle, "run", stopped)
    assert unicycle.main(["3", "discrete"]) == 1
    printed = capsys.readouterr().out.splitlines()
    assert [line.split()[0] for line in printed[1:3]] == ["1", "2"]
    assert printed[-1] == "stopped early: path lost at lap 3"


# --- item 3: compare's rows say which step rule they fly; run.method refused ---

def _no_bound(config, mode, grid):
    return Bound(None, None, "not computed in this test")


def test_compare_records_the_step_rule_of_every_row(tmp_path):
    out = tmp_path / "cmp"
    compare_methods(None, out, overrides=['ilc.step_rule="proximal"'], laps=2,
                    modes=["discrete"], bound=_no_bound,
                    methods=["flexible_time", "flexible_time_trust_region",
                             "flexible_time_proximal", "feedback_only", "fixed_time"])
    with open(out / "compare.csv", newline="") as handle:
        assert handle.readline().strip().split(",")[-2:] == ["step_rule", "inner_iterations"]
        assert COLUMNS[-2:] == ("step_rule", "inner_iterations")
        handle.seek(0)
        table = {r["method"]: r for r in csv.DictReader(handle)}
    assert table["flexible_time"]["step_rule"] == "proximal"  # the config's controller
    assert table["flexible_time_trust_region"]["step_rule"] == "trust_region"
    assert table["feedback_only"]["step_rule"] == "none"
    assert table["fixed_time"]["step_rule"] == "fixed"
    assert table["flexible_time_proximal"]["step_rule"] == "proximal"
    assert {m: table[m]["inner_iterations"] for m in table} == {
        "flexible_time": "0", "flexible_time_trust_region": "0", "flexible_time_proximal": "6",
        "feedback_only": "0", "fixed_time": "0"}
    # the row flew the proximal rule: its update is a QP (laps.csv's du_limit is its cap)
    assert table["flexible_time"]["ear_last"] != table["flexible_time_trust_region"]["ear_last"]


def test_compare_refuses_run_method_before_any_run(tmp_path, capsys):
    out = tmp_path / "cmp"
    assert main(["compare", "--laps", "2", "--set", 'run.method="fixed_time"',
                 "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "run.method" in err and "compare flies every method itself" in err
    assert not out.exists()
    config = tmp_path / "c.toml"
    config.write_text('[run]\nmethod = "feedback_only"\n')
    with pytest.raises(ConfigurationError,
                       match=r"run\.method = 'feedback_only' \(.*c\.toml\): compare flies every"):
        compare_methods(config, out, laps=2, bound=_no_bound)
    assert not out.exists()


# --- item 4: a bound grid the optimum cannot solve is refused before any run ---

@pytest.mark.parametrize("grid", ["3", "0", "-5"])
def test_compare_refuses_a_bound_grid_below_the_optimums_minimum(tmp_path, capsys, grid):
    out = tmp_path / "cmp"
    assert main(["compare", "--laps", "2", "--bound-grid", grid, "--out", str(out)]) == 2
    captured = capsys.readouterr()
    assert f"--bound-grid must be at least 8, got {grid}" in captured.err
    assert "--intervals" not in captured.err and captured.out == ""
    assert not out.exists()


# --- item 5: robustness names the keys it overrides; --scenarios with spaces ---

def test_robustness_warns_once_per_key_it_overrides(tmp_path):
    config = tmp_path / "c.toml"
    config.write_text('[run]\nmode = "discrete"\n[disturbance]\nseed = 7\n')
    messages = ignored_keys(config, ["run.laps=50", "disturbance.seed=9",
                                     "disturbance.noise_position_m=0.02", "ilc.du_lim_deg=2"])
    assert messages == [
        'robustness ignores run.mode = "discrete" (always continuous)',
        "robustness ignores disturbance.seed = 9 (each scenario's world is seeded with "
        "0 .. --seeds - 1)",
        "robustness ignores run.laps = 50 (--laps sets the laps of every run)",
        "robustness ignores disturbance.noise_position_m = 0.02 (each scenario brings its "
        "own [disturbance])",
    ]
    assert ignored_keys(None, ["ilc.du_lim_deg=2"]) == []


def test_robustness_command_prints_each_warning_once(tmp_path, capsys):
    out = tmp_path / "rob"
    assert main(["robustness", "--laps", "2", "--seeds", "1", "--scenarios", "nominal",
                 "--set", 'run.mode="discrete"', "--set", "disturbance.seed=7",
                 "--set", "run.laps=50", "--out", str(out)]) == 0
    err = capsys.readouterr().err.splitlines()
    warnings = [line for line in err if line.startswith("flexilc: warning: robustness ignores")]
    assert warnings == [
        'flexilc: warning: robustness ignores run.mode = "discrete" (always continuous)',
        "flexilc: warning: robustness ignores disturbance.seed = 7 (each scenario's world is "
        "seeded with 0 .. --seeds - 1)",
        "flexilc: warning: robustness ignores run.laps = 50 (--laps sets the laps of every run)"]
    assert len(_laps_csv(out / "robustness.csv")) == 1


def test_scenarios_are_stripped_and_an_empty_list_refused():
    assert parse_scenarios("noise, gusts") == ["noise", "gusts"]
    assert parse_scenarios(" noise ,gusts,") == ["noise", "gusts"]  # a trailing comma
    with pytest.raises(ConfigurationError, match="--scenarios ' , ' names no scenario"):
        parse_scenarios(" , ")
    with pytest.raises(ConfigurationError, match="unknown scenario 'storm'; known: nominal"):
        parse_scenarios("noise, storm")


# --- item 6: a refused command leaves no --out folder and prints no header ---

@pytest.mark.parametrize("argv, message", [
    (["optimum", "--intervals", "3"], "--intervals must be at least 8, got 3"),
    (["optimum", "--intervals", "0"], "--intervals must be at least 8, got 0"),
    (["optimum", "--init", "{empty}"], "no trajectories.csv there"),
    (["compare", "--laps", "0"], "laps"),
    (["robustness", "--scenarios", "storm"], "unknown scenario 'storm'"),
    (["robustness", "--laps", "1"], "--laps must be at least 2, got 1"),
    (["robustness", "--seeds", "0"], "--seeds must be at least 1, got 0"),
    (["robustness", "--workers", "0"], "--workers must be at least 1, got 0"),
])
def test_a_refused_command_makes_no_folder_and_prints_no_header(tmp_path, capsys, argv,
                                                                message):
    empty = tmp_path / "empty"
    empty.mkdir()
    out = tmp_path / "out"
    argv = [str(empty) if a == "{empty}" else a for a in argv]
    assert main([*argv, "--out", str(out)]) == 2
    captured = capsys.readouterr()
    assert message in captured.err and "Traceback" not in captured.err
    assert captured.out == ""
    assert not out.exists()


# --- item 7: the performance index is the lap's path mean for every method ---

def test_fixed_time_performance_index_is_the_path_mean_of_the_lap_flown(tmp_path):
    config = load_config(None, ['run.method="fixed_time"'], laps=2, mode="discrete")
    case, _, _ = build_run(config)
    result = fly_laps(case, config, 2, keep_laps=None)
    flex = build_awe_case()
    lap = flex.simulator.simulate_lap(flex.initial_state, flex.initial_reference)
    flex_index = lap_metrics(flex, LapResult(1, lap, flex.initial_reference,
                                             flex.ilc.update(lap, flex.initial_reference,
                                                             flex.initial_state))
                             ).performance_index
    first, second = (lap_metrics(case, r) for r in result.laps)
    # lap 1 is the same pure-pursuit lap: the same measure to rounding
    assert first.performance_index == pytest.approx(flex_index, abs=1e-9)
    assert first.performance_index == pytest.approx(8.3890, abs=5e-5)
    # the time-grid LP objective / N of the same lap is another number (8.4416)
    time_mean = float(np.mean(result.laps[0].update.state_nominal[1:, 2]))
    assert abs(time_mean - first.performance_index) > 0.04
    # lap 2 (a fixed-time lap): independently, v at the nominal path's nodes on a 10x finer
    # time grid (the lap's samples interpolated linearly in time), where the lap first
    # reaches each node; linear interpolation on either grid agrees to ~(dt)^2 v''
    tr = result.laps[1].trajectory
    fine_t = np.linspace(tr.time[0], tr.time[-1], 10 * len(tr.time))
    xy = np.column_stack([np.interp(fine_t, tr.time, tr.state[:, i]) for i in (0, 1)])
    v = np.interp(fine_t, tr.time, tr.state[:, 2])
    s = track_path_positions(case.path, xy, 0.0)
    nodes = np.arange(1, 201) / 200
    first_reach = np.maximum.accumulate(s)
    at = [np.interp(q, s[max(j - 1, 0):j + 1], v[max(j - 1, 0):j + 1])
          for q, j in zip(nodes, np.searchsorted(first_reach, nodes).clip(1, len(s) - 1),
                          strict=True)]
    assert second.performance_index == pytest.approx(float(np.mean(at)), abs=2e-4)
    assert math.isfinite(second.predicted_performance_index)


def test_reparameterize_still_names_a_lap_that_steps_back():
    with pytest.raises(PathSpeedError, match="moved backwards"):
        reparameterize(np.array([0.0, 0.2, 0.1]), np.zeros((3, 1)), [0.1])


def test_fixed_time_laps_csv_predicts_the_same_measure_it_reports(tmp_path):
    out = tmp_path / "ft"
    assert main(["run", "--laps", "3", "--quiet", "--set", 'run.method="fixed_time"',
                 "--out", str(out)]) == 0
    laps = _laps_csv(out / "laps.csv")
    assert float(laps[0]["performance_index"]) == pytest.approx(8.3890, abs=5e-5)
    # the prediction is read in path position too: it misses the lap flown by ~1e-4 m/s
    # (measured 1.0-1.9e-4); mixing the time-grid prediction with the path mean gave 0.04
    errors = [float(r["performance_index_prediction_error"]) for r in laps[1:]]
    assert all(abs(e) < 1e-3 for e in errors), errors
    for before, after in zip(laps, laps[1:], strict=False):
        assert float(after["performance_index"]) - float(before["predicted_performance_index"]) \
            == pytest.approx(float(after["performance_index_prediction_error"]), abs=1e-9)
