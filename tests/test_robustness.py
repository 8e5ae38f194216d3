"""``flexilc robustness`` on a short version: a few laps, one seed, two or three scenarios."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np
import pytest

from flexilc.cli import main
from flexilc.config import load_config
from flexilc.core import ConfigurationError
from flexilc.robustness import (
    COLUMNS,
    SCENARIOS,
    _feedforward_drift,
    run_robustness,
    run_scenario,
    scenario_disturbance,
    scenario_names,
)

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"
CONTROLLER = ["run.on_update_error=keep_feedforward", "ilc.lap_filter_hz=5"]


def _read(path):
    with open(path, newline="") as handle:
        reader = csv.DictReader(handle)
        return reader.fieldnames, list(reader)


def test_robustness_table_short(tmp_path):
    """3 laps, 1 seed, noise and logging: the exact columns, a row per scenario and level
    (nominal once), every run completes, the nominal gain is its own reference, and the
    figure and the scenario file are written."""
    runs = run_robustness(load_config(None, CONTROLLER), tmp_path, laps=3, seeds=1,
                          scenarios=["noise", "logging"])
    columns, rows = _read(tmp_path / "robustness.csv")
    assert tuple(columns) == COLUMNS
    assert [(r["scenario"], r["level"]) for r in rows] == [
        ("nominal", "-"), ("noise", "moderate"), ("noise", "severe"),
        ("logging", "moderate"), ("logging", "severe")]
    assert all(r["laps_completed"] == "3" and r["stopped_reason"] == "completed" for r in rows)
    assert float(rows[0]["gain_vs_nominal"]) == pytest.approx(1.0)
    for run in runs:
        row = run.row
        assert row["ear_first"] == pytest.approx(run.ear[0])
        assert row["ear_last"] == pytest.approx(run.ear[-1])  # last 10 % of 3 laps: one
        assert row["ear_gain_pct"] == pytest.approx(100 * (run.ear[-1] / run.ear[0] - 1))
        assert row["max_prediction_error_m"] < 0.2 and row["worst_box_miss_m"] < 0.5
        # the box reading of the worst pass against the Euclidean one, box +-0.25 m: the
        # box-shaped distance lies between the Euclidean / sqrt(2) and the Euclidean
        miss, scale = row["worst_box_miss_m"], row["worst_box_scale"]
        assert miss / (0.25 * math.sqrt(2)) - 1e-9 <= scale <= miss / 0.25 + 1e-9
        assert (scale <= 1.0) is (row["box_violations"] == 0)
    assert (tmp_path / "robustness.png").stat().st_size > 10_000
    saved = json.loads((tmp_path / "robustness.json").read_text())
    assert saved["scenarios"][1]["disturbance"]["noise_position_m"] == 0.02


def test_robustness_command(tmp_path, capsys):
    code = main(["robustness", "--laps", "2", "--seeds", "1", "--scenarios", "mismatch",
                 "--out", str(tmp_path), *sum((["--set", s] for s in CONTROLLER), [])])
    assert code == 0
    _, rows = _read(tmp_path / "robustness.csv")
    assert len(rows) == 3
    out = capsys.readouterr().out
    assert "robustness.csv" in out
    # the printed table: a header and one line a row, the reason last and once
    lines = out.splitlines()
    header = lines[1].split()
    assert header[-1] == "stopped_reason" and header[-2] == "worst_box_"
    for line, row in zip(lines[2:5], rows, strict=True):
        assert line.split()[-1] == row["stopped_reason"] == "completed"
        assert line.count("completed") == 1
        assert float(line.split()[-2]) == pytest.approx(float(row["worst_box_scale"]), rel=1e-3)


def test_robustness_bad_input_is_named(tmp_path):
    config = load_config(None)
    with pytest.raises(ConfigurationError, match="unknown scenario 'storm'"):
        run_robustness(config, tmp_path, laps=2, seeds=1, scenarios=["storm"])
    with pytest.raises(ConfigurationError, match="--laps"):
        run_robustness(config, tmp_path, laps=1)
    with pytest.raises(ConfigurationError, match="--seeds"):
        run_robustness(config, tmp_path, seeds=0)
    assert main(["robustness", "--laps", "2", "--scenarios", "storm", "--out",
                 str(tmp_path)]) == 2


def test_scenarios_are_what_the_docs_state():
    """Each scenario turns on only its own keys; 'all' is their union; the mismatch has the
    level's magnitude with seed-drawn signs, the same for the same seed."""
    assert scenario_names() == ["nominal", *SCENARIOS, "all"]
    assert not scenario_disturbance("nominal", "moderate", 0).active
    noise = scenario_disturbance("noise", "severe", 0)
    assert (noise.noise_position_m, noise.noise_speed_mps, noise.noise_heading_deg) == (
        0.05, 0.2, 2.0)
    assert noise.gust_std_mps == 0 and noise.mismatch_polar == 0
    for seed in range(4):
        m = scenario_disturbance("mismatch", "severe", seed)
        values = [m.mismatch_tau_v, m.mismatch_tau_psi, m.mismatch_polar]
        assert np.allclose(np.abs(values), 0.3)
        assert m == scenario_disturbance("mismatch", "severe", seed)
    everything = scenario_disturbance("all", "moderate", 1)
    for part in SCENARIOS.values():
        for key, value in part["moderate"].items():
            if key != "mismatch":
                assert getattr(everything, key) == value


def test_feedforward_drift_is_the_net_change_per_lap():
    """A feedforward moving 0.5 deg a lap everywhere drifts 0.5 deg/lap; one that jitters
    back and forth between two values over an even window does not drift."""
    step = math.radians(0.5)
    walking = [np.full(10, k * step) for k in range(20)]
    assert _feedforward_drift(walking) == pytest.approx(0.5)
    jitter = [np.full(10, (k % 2) * step) for k in range(16)]  # M = 2
    assert _feedforward_drift(jitter) == pytest.approx(0.0)
    assert math.isnan(_feedforward_drift([np.zeros(3)]))


def test_flexilc_run_flies_the_disturbed_world_and_refuses_to_resume_it(tmp_path, capsys):
    """`flexilc run` with [disturbance]: laps.csv has a row a lap, trajectories.csv the lap
    as logged (30 % of the samples dropped: fewer rows than lap_time / dt); --resume is
    refused, naming the reason."""
    out = tmp_path / "run"
    code = main(["run", "--laps", "2", "--mode", "continuous", "--quiet", "--out", str(out),
                 "--set", "disturbance.log_drop_fraction=0.3", "--set",
                 "disturbance.gust_std_mps=0.4", "--set", "ilc.lap_filter_hz=5"])
    assert code == 0
    _, laps = _read(out / "laps.csv")
    _, trajectories = _read(out / "trajectories.csv")
    assert len(laps) == 2
    rows_lap1 = sum(r["lap"] == "1" for r in trajectories)
    assert rows_lap1 < 0.8 * float(laps[0]["lap_time_s"]) / 0.005
    assert main(["run", "--resume", str(out), "--laps", "3"]) == 2
    assert "cannot be resumed" in capsys.readouterr().err


def test_prediction_error_survives_a_lap_that_stands_still_along_the_path(monkeypatch):
    """A flown lap whose path position repeats a value (a hairpin) is compared on the samples
    that move forwards instead of stopping the table (it did, with the trust region)."""
    import flexilc.robustness as robustness
    from flexilc.core import DisturbedSimulator

    real = DisturbedSimulator.simulate_lap

    def stalling(self, *args, **kwargs):
        lap = real(self, *args, **kwargs)
        s = lap.flown.path_position.copy()
        s[200] = s[199]
        lap.flown.path_position = s
        return lap

    monkeypatch.setattr(DisturbedSimulator, "simulate_lap", stalling)
    run = robustness.run_scenario(load_config(None, CONTROLLER), "noise", "moderate", 0, 3)
    assert run.row["laps_completed"] == 3 and run.row["max_prediction_error_m"] < 0.2


def test_all_moderate_completes_when_learning_from_the_applied_set_point():
    """Issue 9 at the moderate level, every disturbance at once, seed 0, 100 laps (3 s a
    run): learning from the commanded set-point, the feedforward winds up past the
    actuator's saturation, the feedback (added to a command already saturated) has no
    effect left, the lap walks 7.7 m off the nominal path and from lap 83-84 on it is lost
    or runs backwards along its path (its updates fail); learning from the applied set-point
    (examples/robustness_actuator.toml) every lap is flown and every update solves. Which
    of the two ends the commanded run is chaotic: the LP loaded whole every solve (a
    rounding change, ~1e-15 at lap 5) turned the path lost at lap 84 into 18 failed
    updates from lap 83."""
    commanded = load_config(EXAMPLES / "robustness.toml")
    applied = load_config(EXAMPLES / "robustness_actuator.toml")
    assert applied.logged_input == "applied" and commanded.logged_input == "commanded"
    lost = run_scenario(commanded, "all", "moderate", 0, 100).row
    assert (lost["laps_completed"] < 100 and lost["stopped_reason"].startswith("PathLost")
            or lost["stopped_reason"].endswith("updates failed)"))
    kept = run_scenario(applied, "all", "moderate", 0, 100).row
    assert kept["laps_completed"] == 100 and kept["stopped_reason"] == "completed"
    assert kept["feedforward_drift"] < 0.5  # deg/lap; measured 0.09 (commanded: 0.71)


def test_the_table_flies_the_feedback_only_baseline_when_the_config_says_so(tmp_path):
    """run.method = 'feedback_only': the same worlds without learning (the feedforward never
    moves: drift exactly 0), its noisy laps read through the lap filter (no failed update);
    the learning in the same world moves it. It used to fly the learning whatever the
    method said."""
    baseline = run_robustness(load_config(None, CONTROLLER + ['run.method="feedback_only"']),
                              tmp_path / "b", laps=3, seeds=1, scenarios=["noise"])
    assert [r.row["stopped_reason"] for r in baseline] == ["completed"] * 3
    assert all(r.row["feedforward_drift"] == 0.0 for r in baseline)
    learning = run_scenario(load_config(None, CONTROLLER), "noise", "moderate", 0, 3)
    assert learning.row["feedforward_drift"] > 0.1  # deg/lap (measured 0.8)
    # the baseline's gain is the world's (here: continuous laps from lap 1's end), not learned
    assert baseline[1].row["ear_gain_pct"] < 0.5 * learning.row["ear_gain_pct"]


def test_the_table_refuses_fixed_time_before_any_work(tmp_path):
    config = load_config(None, ['run.method="fixed_time"'])
    with pytest.raises(ConfigurationError, match=r"fixed_time.*no \[disturbance\]"):
        run_robustness(config, tmp_path / "out", laps=2, seeds=1)
    assert not (tmp_path / "out").exists()
    with pytest.raises(ConfigurationError, match="fixed_time"):
        run_scenario(config, "nominal", "moderate", 0, 2)  # not the learning, silently


def test_flexilc_run_flies_the_baseline_in_a_noisy_world_through_the_lap_filter(tmp_path):
    # FeedbackOnly read the noisy logged lap unfiltered: "path position is not increasing",
    # the update failed and the run stopped after lap 1
    out = tmp_path / "run"
    assert main(["run", "--laps", "3", "--mode", "continuous", "--quiet", "--out", str(out),
                 "--set", 'run.method="feedback_only"', "--set",
                 "disturbance.noise_position_m=0.02", "--set", "disturbance.noise_speed_mps=0.05",
                 "--set", "disturbance.noise_heading_deg=0.5", "--set",
                 "ilc.lap_filter_hz=5"]) == 0
    _, laps = _read(out / "laps.csv")
    assert len(laps) == 3 and all(r["update_error"] == "" for r in laps)
