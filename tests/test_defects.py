"""The defects of the user review (bad input, failed updates, --out/--resume): each is named
by a FlexILCError/ConfigurationError (exit 2 from the command, no traceback), and nothing
already computed is lost. One test (or a few) an item, numbered as in the review.

The runs are 2-3 laps of the default case in-process (about a second each once the kernels
are compiled); the output-folder checks stub out the work they must come before.
"""

from __future__ import annotations

import csv
import json
import math
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from flexilc.cases.awe import (
    AWEParameters,
    ParametricPolar,
    TabulatedPolar,
    build_awe_case,
    lap_metrics,
)
from flexilc.cli import main
from flexilc.compare import read_laps
from flexilc.config import load_config
from flexilc.core import (
    ConfigurationError,
    FlexILCError,
    ILCSettings,
    LapResult,
    PathSpeedError,
)
from flexilc.results import LAPS_COLUMNS, _read_lap_rows

ROOT = Path(__file__).resolve().parent.parent
NOISE = ["--set", "disturbance.noise_heading_deg=1e9"]  # every update: ds/dt <= 0
INFEASIBLE = ["--set", "ilc.tol_x_m=0.015", "--set", "ilc.du_lim_deg=0.01"]


def _strict_json(path: Path):
    """The file as JSON, refusing NaN and Infinity (not JSON: other readers fail on them)."""
    def refuse(constant):
        raise AssertionError(f"{path.name} holds a bare {constant}")
    return json.loads(path.read_text(), parse_constant=refuse)


def _laps(path: Path) -> list[dict]:
    with open(path, newline="") as handle:
        return list(csv.DictReader(handle))


@pytest.fixture(scope="module")
def noisy_run(tmp_path_factory):
    """2 laps whose updates both fail (a heading noise of 1e9 deg: the logged lap goes
    backwards along the path), and what the command printed."""
    out = tmp_path_factory.mktemp("defects") / "noisy"
    done = subprocess.run([sys.executable, "-m", "flexilc", "run", "--laps", "2", "--quiet",
                           "--out", str(out), *NOISE], capture_output=True, text=True,
                          cwd=ROOT, timeout=300)
    return out, done


@pytest.fixture(scope="module")
def good_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("defects") / "good"
    assert main(["run", "--laps", "3", "--out", str(out), "--quiet"]) == 0
    return out


# ------------------------------------------------------------------ 1. a failed update's reason


def test_1_each_failed_update_says_why_and_laps_csv_records_it(noisy_run):
    out, done = noisy_run
    assert done.returncode == 0 and "Traceback" not in done.stderr, done.stderr
    lines = [line for line in done.stdout.splitlines() if "update failed" in line]
    assert len(lines) == 2 and all("PathSpeedError: " in line and "is not positive" in line
                                   for line in lines), done.stdout
    assert "2 of 2 updates failed" in done.stderr, done.stderr
    rows = _laps(out / "laps.csv")
    header = next(csv.reader(open(out / "laps.csv")))
    assert tuple(header) == LAPS_COLUMNS and "update_error" in header  # (tube_update after it)
    for row, line in zip(rows, lines, strict=True):
        assert row["update_error"].startswith("PathSpeedError: ")
        assert "ds/dt = " in row["update_error"]
        assert row["update_error"] in line  # the line printed is the one recorded
        assert "," not in row["update_error"] and "\n" not in row["update_error"]
    assert _strict_json(out / "summary.json")["updates_failed"] == 2
    # every reader of laps.csv takes the text column: resume's, compare's, the figures'
    assert [r.update_error for r in _read_lap_rows(out / "laps.csv")] == [
        r["update_error"] for r in rows]
    assert read_laps(out / "laps.csv")["update_error"] == [r["update_error"] for r in rows]
    assert (out / "ear.png").stat().st_size > 0


def test_1_keep_feedforward_names_the_infeasible_lp_each_lap(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["run", "--laps", "3", "--out", str(out), "--quiet", *INFEASIBLE,
                 "--set", 'run.on_update_error="keep_feedforward"']) == 0
    printed = capsys.readouterr()
    failed = [line for line in printed.out.splitlines() if "update failed" in line]
    assert len(failed) == 3 and all("InfeasibleUpdateError: " in line for line in failed)
    assert "3 of 3 updates failed" in printed.err
    assert all(r["update_error"].startswith("InfeasibleUpdateError: ")
               for r in _laps(out / "laps.csv"))


def test_1_a_successful_update_leaves_update_error_empty(good_run):
    rows = _laps(good_run / "laps.csv")
    assert len(rows) == 3 and all(r["update_error"] == "" for r in rows)
    assert _strict_json(good_run / "summary.json")["updates_failed"] == 0


# ------------------------------------------------------------------ 2. NaN in JSON


def test_2_summary_json_is_json_when_no_update_succeeded(noisy_run):
    out, done = noisy_run
    summary = _strict_json(out / "summary.json")
    assert summary["median_update_ms"] is None
    assert "All-NaN" not in done.stderr and "RuntimeWarning" not in done.stderr


def test_2_json_text_writes_null_for_nan_and_inf_anywhere():
    from flexilc.outputs import json_text

    text = json_text({"a": math.nan, "b": [1.0, math.inf, {"c": -math.inf}],
                      "d": np.float64("nan"), "e": (np.float32(2.5), 3), "f": "nan"})
    assert json.loads(text) == {"a": None, "b": [1.0, None, {"c": None}], "d": None,
                                "e": [2.5, 3], "f": "nan"}


def test_2_every_json_file_is_written_through_json_text():
    # summary, robustness, optimum, compare and the sweep's files: no json.dumps of a file
    # (json.dumps of a CSV cell in study/table.py writes a list of waypoints, not a file)
    offenders = []
    for path in (ROOT / "src" / "flexilc").rglob("*.py"):
        for number, line in enumerate(path.read_text().splitlines(), start=1):
            if "json.dump" in line and path.name not in ("outputs.py", "table.py"):
                offenders.append(f"{path.name}:{number}")
    assert not offenders, offenders


# ------------------------------------------------------------------ 3. performance_index


def test_3_performance_index_of_a_failed_update_is_the_lap_flown():
    case = build_awe_case()
    ref = case.initial_reference
    lap = case.simulator.simulate_lap(case.initial_state, ref)
    update = case.ilc.update(lap, ref, case.initial_state)
    learned = lap_metrics(case, LapResult(1, lap, ref, update, None))
    failed = lap_metrics(case, LapResult(1, lap, ref, None, None,
                                         update_error=PathSpeedError("test")))
    n = case.ilc.settings.n_steps
    # independently: v linearly interpolated in s at the nodes s_q = q/N, q = 1..N (eq. 29)
    by_interp = float(np.mean(np.interp(np.arange(1, n + 1) / n, lap.path_position,
                                        lap.state[:, 2])))
    assert math.isfinite(failed.performance_index)
    assert failed.performance_index == pytest.approx(learned.performance_index, rel=1e-12)
    assert failed.performance_index == pytest.approx(by_interp, rel=1e-12)


def test_3_path_mean_takes_the_first_pass_of_a_lap_that_steps_back():
    from flexilc.cases.awe.case import path_mean

    # s goes 0 -> 0.6, back to 0.4, on to 1: each node is read where the lap first reaches
    # it (values v = 10 s on the way out, v = 0 on the way back, v = 10 + s after)
    s = np.array([0.0, 0.6, 0.4, 1.0])
    v = np.array([0.0, 6.0, 0.0, 11.0])
    nodes = np.array([0.25, 0.5, 0.75, 1.0])
    # 0.25, 0.5 on the first segment (v = 10 s); 0.75 and 1.0 between (0.4, 0) and (1, 11)
    expected = np.mean([2.5, 5.0, (0.75 - 0.4) / 0.6 * 11.0, 11.0])
    assert path_mean(s, v, 4) == pytest.approx(expected, rel=1e-12)
    assert path_mean(np.linspace(0, 1, 5), np.arange(5.0), 4) == pytest.approx(
        np.mean(nodes * 4))


def test_3_the_noisy_run_has_a_performance_index(noisy_run):
    out, _ = noisy_run
    rows = _laps(out / "laps.csv")
    assert all(math.isfinite(float(r["performance_index"])) for r in rows)
    assert all(5.0 < float(r["performance_index"]) < 10.0 for r in rows)  # vmax 10 m/s


# ------------------------------------------------------------------ 4. --resume damaged folders


def _damage(kind: str, folder: Path) -> None:
    if kind == "truncated checkpoint":
        data = (folder / "checkpoint.npz").read_bytes()
        (folder / "checkpoint.npz").write_bytes(data[: len(data) // 2])
    elif kind == "empty checkpoint":
        (folder / "checkpoint.npz").write_bytes(b"")
    elif kind == "only config.toml":
        for path in folder.iterdir():
            if path.name != "config.toml":
                path.unlink()
    elif kind == "no laps.csv":
        (folder / "laps.csv").unlink()
    elif kind == "no trajectories.csv":
        (folder / "trajectories.csv").unlink()
    elif kind == "garbled laps.csv":
        (folder / "laps.csv").write_text(",".join(LAPS_COLUMNS) + "\n1,abc\n")


@pytest.mark.parametrize("kind", ["truncated checkpoint", "empty checkpoint",
                                  "only config.toml", "no laps.csv", "no trajectories.csv",
                                  "garbled laps.csv"])
def test_4_resume_of_a_damaged_folder_is_named(good_run, tmp_path, capsys, kind):
    folder = tmp_path / "run"
    shutil.copytree(good_run, folder)
    _damage(kind, folder)
    before = {p.name: p.read_bytes() for p in folder.iterdir()}
    capsys.readouterr()
    assert main(["run", "--resume", str(folder), "--laps", "4", "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"flexilc: error: --resume {folder}: "), err
    assert "(not a complete run folder)" in err, err
    assert {p.name: p.read_bytes() for p in folder.iterdir()} == before  # nothing lost


# ------------------------------------------------------------------ 5. --resume --laps N below


def test_5_resume_to_fewer_laps_than_flown_is_refused(good_run, tmp_path, capsys):
    folder = tmp_path / "run"
    shutil.copytree(good_run, folder)
    before = {p.name: p.read_bytes() for p in folder.iterdir()}
    capsys.readouterr()
    assert main(["run", "--resume", str(folder), "--laps", "2", "--quiet"]) == 2
    err = capsys.readouterr().err
    assert f"--laps 2 is below the 3 laps already in {folder}" in err, err
    assert {p.name: p.read_bytes() for p in folder.iterdir()} == before
    # as many as flown is accepted (nothing to fly; summary rewritten)
    assert main(["run", "--resume", str(folder), "--laps", "3", "--quiet"]) == 0
    assert len(_laps(folder / "laps.csv")) == 3


# ------------------------------------------------------------------ 6. --out of the commands


@pytest.fixture
def no_work(monkeypatch):
    """Make the work of optimum, robustness, bench and compare fail loudly: a folder check
    must come before it."""
    def work(*args, **kwargs):
        raise AssertionError("the work started before the output folder was checked")

    import flexilc.bench
    import flexilc.compare
    import flexilc.optimum
    import flexilc.robustness

    monkeypatch.setattr(flexilc.optimum, "best_lap", work)
    monkeypatch.setattr(flexilc.robustness, "run_scenario", work)
    monkeypatch.setattr(flexilc.bench, "_update_rows", work)
    monkeypatch.setattr(flexilc.compare, "run_to_folder", work)
    monkeypatch.setattr(flexilc.compare, "load_config", work)


COMMANDS = {
    "optimum": ["optimum", "--intervals", "40"],
    "robustness": ["robustness", "--laps", "2", "--seeds", "1"],
    "bench": ["bench", "--quick"],
    "compare": ["compare", "--laps", "2"],
}


@pytest.mark.parametrize("command", list(COMMANDS))
def test_6_out_onto_a_file_is_refused_before_any_work(no_work, tmp_path, capsys, command):
    a_file = tmp_path / "a_file"
    a_file.write_text("mine")
    for bad, reason in ((a_file, f"--out {a_file}: is a file, not a folder"),
                        (a_file / "below", f"--out {a_file / 'below'}: cannot write there")):
        capsys.readouterr()
        assert main([*COMMANDS[command], "--out", str(bad)]) == 2
        err = capsys.readouterr().err
        assert err.startswith(f"flexilc: error: {reason}"), (command, err)
    assert a_file.read_text() == "mine"


@pytest.mark.parametrize("command, own", [("optimum", "optimum.json"),
                                          ("robustness", "robustness.csv")])
def test_6_an_existing_table_needs_overwrite(no_work, tmp_path, capsys, command, own):
    out = tmp_path / "out"
    out.mkdir()
    (out / own).write_text("the table before")
    assert main([*COMMANDS[command], "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert f"--out {out} already holds" in err and own in err and "--overwrite" in err, err
    assert (out / own).read_text() == "the table before"
    # with --overwrite the check passes: the (stubbed) work is reached
    with pytest.raises(AssertionError, match="the work started"):
        main([*COMMANDS[command], "--out", str(out), "--overwrite"])


@pytest.mark.parametrize("command", ["optimum", "robustness"])
def test_6_an_output_of_another_kind_is_refused(no_work, good_run, tmp_path, capsys, command):
    folder = tmp_path / "run"
    shutil.copytree(good_run, folder)
    before = sorted(p.name for p in folder.iterdir())
    for flags in ([], ["--overwrite"]):  # --overwrite replaces a table, never a run
        capsys.readouterr()
        assert main([*COMMANDS[command], "--out", str(folder), *flags]) == 2
        err = capsys.readouterr().err
        assert f"--out {folder} holds the run of `flexilc run`" in err, err
    assert sorted(p.name for p in folder.iterdir()) == before
    # a folder of other files (not an output of flexilc) is fine
    other = tmp_path / "notes"
    other.mkdir()
    (other / "notes.txt").write_text("mine")
    with pytest.raises(AssertionError, match="the work started"):
        main([*COMMANDS[command], "--out", str(other)])


@pytest.mark.parametrize("command", ["optimum", "robustness"])
def test_6_overwrite_is_in_the_help(command, capsys):
    with pytest.raises(SystemExit):
        main([command, "--help"])
    assert "--overwrite" in capsys.readouterr().out


# ------------------------------------------------------------------ 7. feedforward_resolution


def test_7_feedforward_resolution_has_an_upper_bound():
    message = str(pytest.raises(ConfigurationError, load_config, overrides=[
        "ilc.feedforward_resolution=100000000", 'ilc.path_parameterization="predicted"'])
        .value)
    assert message.startswith("ilc.feedforward_resolution: ") and "at most" in message
    with pytest.raises(ConfigurationError, match="1,000,000"):
        ILCSettings(ds=0.005, path_parameterization="predicted",
                    feedforward_resolution=5001)
    # the bound itself is allowed: N x resolution = 200 x 5000 = 1,000,000
    ILCSettings(ds=0.005, path_parameterization="predicted", feedforward_resolution=5000)


# ------------------------------------------------------------------ 8. the real range


@pytest.mark.parametrize("key", ["ilc.du_lim_deg", "ilc.tol_x_m", "ilc.tol_y_m"])
@pytest.mark.parametrize("value", ["-1", "nan", "inf", "0"])
def test_8_positive_keys_say_positive(key, value):
    message = str(pytest.raises(ConfigurationError, load_config,
                                overrides=[f"{key}={value}"]).value)
    assert message.startswith(key), message
    assert "non-negative" not in message, message  # 0 is refused too: the range is positive
    # (NaN and inf are refused as they are read, "must be a finite number", before ranges)
    assert "positive" in message or (value in ("nan", "inf") and "finite" in message), message


# ------------------------------------------------------------------ 9. next_initial_state


@pytest.mark.parametrize("state, match", [(np.zeros(2), r"shape \(4,\).*\(2,\)"),
                                          (np.zeros((4, 1)), r"shape \(4,\)"),
                                          (np.full(4, np.nan), "finite")])
def test_9_a_wrong_next_initial_state_is_named(state, match):
    case = build_awe_case()
    ref = case.initial_reference
    lap = case.simulator.simulate_lap(case.initial_state, ref)
    with pytest.raises(FlexILCError, match="next_initial_state") as info:
        case.ilc.update(lap, ref, next_initial_state=state)
    assert re.search(match, str(info.value)), str(info.value)


# ------------------------------------------------------------------ 10. an unreachable floor


def test_10_a_speed_floor_at_or_above_the_polars_top_speed_is_refused():
    message = str(pytest.raises(ConfigurationError, load_config,
                                overrides=["constraints.speed_min_mps=20"]).value)
    assert message.startswith("constraints.speed_min_mps: ") and "top speed" in message
    assert "10 m/s" in message, message
    with pytest.raises(ConfigurationError, match="top speed"):
        load_config(overrides=["constraints.speed_min_mps=10"])
    assert load_config(overrides=["constraints.speed_min_mps=9"]).params.speed_min_mps == 9
    with pytest.raises(ConfigurationError, match="top speed"):  # the library too
        build_awe_case(AWEParameters(speed_min_mps=12.0))


@pytest.mark.parametrize("a, k", [(0.5, 0.0), (0.5, 0.3), (0.9, 0.9), (0.0, 0.5)])
def test_10_the_parametric_top_speed_is_the_polars_maximum(a, k):
    polar = ParametricPolar(10.0, a, k)
    dense = float(np.max(polar.speed(np.linspace(0.0, 2.0 * np.pi, 200_001))))
    # the analytic maximum is at least every sample, and the samples (every 3e-5 rad; the
    # polar's slope is at most ~20 m/s per rad, so within 1e-3 m/s... its curvature makes
    # the gap second order) come within 1e-6 m/s of it
    assert polar.top_speed() >= dense - 1e-12
    assert polar.top_speed() - dense < 1e-6


def test_10_a_table_polar_floor_is_checked_against_the_table(tmp_path):
    headings = np.arange(0.0, 360.0, 30.0)
    speeds = 6.0 + np.cos(np.radians(headings))  # 5 .. 7 m/s
    table = tmp_path / "polar.csv"
    table.write_text("heading_deg,speed_mps\n" + "".join(
        f"{h},{v}\n" for h, v in zip(headings, speeds, strict=True)))
    top = TabulatedPolar.from_csv(table).top_speed()
    assert 7.0 - 1e-3 < top < 7.0 + 1e-2
    with pytest.raises(ConfigurationError, match=r"constraints\.speed_min_mps.*top speed"):
        load_config(overrides=[f"plant.polar_csv='{table}'", "constraints.speed_min_mps=7.5"])
    load_config(overrides=[f"plant.polar_csv='{table}'", "constraints.speed_min_mps=6.5"])


# ------------------------------------------------------------------ 11. benchmark --help


def test_11_the_study_scripts_answer_help():
    scripts = ["constraints_study.py", "robustness_study.py"]
    procs = [subprocess.Popen([sys.executable, str(ROOT / "benchmarks" / name), "--help"],
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for name in scripts]
    for name, proc in zip(scripts, procs, strict=True):
        out, err = proc.communicate(timeout=120)
        assert proc.returncode == 0, (name, err)
        assert out.startswith("usage:") and "Traceback" not in err, (name, out, err)
    bad = subprocess.run([sys.executable, str(ROOT / "benchmarks" / scripts[0]), "nope"],
                         capture_output=True, text=True, timeout=120)
    assert bad.returncode == 2 and "invalid choice" in bad.stderr and "Traceback" not in \
        bad.stderr
