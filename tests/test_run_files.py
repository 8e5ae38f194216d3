"""Nothing computed is lost: errors, Ctrl-C and kills keep every lap flown; runs resume."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from flexilc.cases.awe import build_awe_case
from flexilc.cli import main
from flexilc.core import FlexILCError, run_laps

FLEXILC = [sys.executable, "-m", "flexilc"]


def _laps(folder: Path) -> list[str]:
    return (folder / "laps.csv").read_text().splitlines()[1:]


def _without_update_ms(folder: Path) -> list[list[str]]:
    # update_ms (column 9) is a wall time: it differs from run to run
    return [row.split(",")[:8] + row.split(",")[9:] for row in _laps(folder)]


def _assert_same_run(folder: Path, reference: Path) -> None:
    """The resumed run has the reference run's numbers, to the last digit: the checkpoint
    restores the next reference, start and prediction exactly, and the basis HiGHS starts
    the next LP from (tests/test_resume_bytes.py)."""
    assert _without_update_ms(folder) == _without_update_ms(reference)
    for name in ("trajectories.csv", "iterations.csv"):
        assert (folder / name).read_bytes() == (reference / name).read_bytes(), name


@pytest.mark.parametrize("error", [FlexILCError("the predicted path folds back"),
                                   ValueError("a bug in a user's plant"),
                                   KeyboardInterrupt()])
def test_any_error_in_an_update_keeps_the_laps_flown(monkeypatch, error):
    case = build_awe_case()
    real_update, calls = case.ilc.update, []

    def update(*args, **kwargs):
        calls.append(1)
        if len(calls) == 3:
            raise error
        return real_update(*args, **kwargs)

    monkeypatch.setattr(case.ilc, "update", update)
    result = run_laps(case.simulator, case.ilc, case.initial_reference, case.initial_state, 6)
    if isinstance(error, KeyboardInterrupt):
        assert result.interrupted and result.stopped_reason == "interrupted"
        assert [lap.index for lap in result.laps] == [1, 2]
    else:
        assert result.error is error and not result.interrupted
        assert result.stopped_reason == f"{type(error).__name__}: {error}"
        # the lap whose update failed is kept, without an update
        assert [lap.index for lap in result.laps] == [1, 2, 3]
        assert result.laps[-1].update is None and result.laps[-1].next_start is None


def test_keep_laps_keeps_memory_flat_and_counts_every_lap():
    case = build_awe_case()
    result = run_laps(case.simulator, case.ilc, case.initial_reference, case.initial_state, 4,
                      keep_laps=1)
    assert result.n_laps == 4 and [lap.index for lap in result.laps] == [4]


def test_a_failed_update_in_the_cli_keeps_every_lap_and_says_why(tmp_path):
    # boxes of +-5 mm inside the LP (0.015 - 0.01 margin) that a 0.01 deg step cannot reach
    # from lap 1 (it misses by 20 mm): the first update is infeasible. (Before the fold
    # recovery of docs/learning.md this test used the fold of du 4 deg at lap 59, which
    # no longer stops a run.)
    out = tmp_path / "run"
    done = subprocess.run(FLEXILC + ["run", "--set", "ilc.tol_x_m=0.015", "--set",
                                     "ilc.du_lim_deg=0.01", "--laps", "3", "--out", str(out),
                                     "--quiet"], capture_output=True, text=True)
    assert done.returncode == 2
    assert "Infeasible" in done.stderr and "Traceback" not in done.stderr
    laps = _laps(out)
    assert len(laps) == 1 and laps[-1].split(",")[7] == "not solved"
    summary = json.loads((out / "summary.json").read_text())
    assert summary["stopped_reason"].startswith("InfeasibleUpdateError")
    assert summary["converged"] is False and summary["laps"] == len(laps)
    assert all((out / name).exists() for name in ("paths.png", "ear.png"))


def test_out_is_checked_before_the_first_lap(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["run", "--laps", "2", "--out", str(out), "--quiet"]) == 0
    first = (out / "laps.csv").read_text()
    # a folder that holds a run is refused, naming both ways on
    assert main(["run", "--laps", "2", "--out", str(out), "--quiet"]) == 2
    message = capsys.readouterr().err
    assert "--resume" in message and "--overwrite" in message
    assert (out / "laps.csv").read_text() == first  # untouched
    assert main(["run", "--laps", "3", "--out", str(out), "--quiet", "--overwrite"]) == 0
    assert len(_laps(out)) == 3
    # a file, and a folder that cannot be made, are named before anything is flown
    a_file = tmp_path / "a_file"
    a_file.write_text("")
    for bad in (a_file, a_file / "below"):
        capsys.readouterr()
        assert main(["run", "--laps", "2", "--out", str(bad), "--quiet"]) == 2
        err = capsys.readouterr()
        assert "--out" in err.err and " 1 " not in err.out  # no lap line printed


@pytest.mark.parametrize("mode", ["discrete", "continuous"])
def test_resume_ends_with_the_numbers_of_a_run_that_never_stopped(tmp_path, mode):
    # every number of laps.csv (but update_ms) and every byte of the other CSVs agree
    whole, part = tmp_path / "whole", tmp_path / "part"
    assert main(["run", "--laps", "7", "--mode", mode, "--out", str(whole), "--quiet"]) == 0
    assert main(["run", "--laps", "3", "--mode", mode, "--out", str(part), "--quiet"]) == 0
    assert main(["run", "--resume", str(part), "--laps", "7", "--quiet"]) == 0
    assert _without_update_ms(part) == _without_update_ms(whole)
    for name in ("trajectories.csv", "iterations.csv"):
        assert (part / name).read_bytes() == (whole / name).read_bytes()
    summary = json.loads((part / "summary.json").read_text())
    assert summary["laps"] == 7 and summary["stopped_reason"] == "completed"


def test_resume_refuses_what_it_cannot_continue(tmp_path, capsys):
    assert main(["run", "--resume", str(tmp_path), "--quiet"]) == 2
    assert "no config.toml" in capsys.readouterr().err
    out = tmp_path / "run"
    assert main(["run", "--laps", "2", "--out", str(out), "--quiet"]) == 0
    assert main(["run", "--resume", str(out), "--set", "ilc.du_lim_deg=2"]) == 2
    assert "--resume DIR goes on with DIR's own config.toml" in capsys.readouterr().err


def _sigint(disposition):
    """preexec_fn: the child starts with SIGINT as given, whatever this process inherited
    (a test runner started as a background job has it ignored, and so would its children:
    the Ctrl-C test once failed so in .ci/run, the run flying on to lap 1533's error)."""
    return lambda: signal.signal(signal.SIGINT, disposition)


def _start(out: Path, laps: int, sigint=signal.SIG_DFL) -> subprocess.Popen:
    return subprocess.Popen(FLEXILC + ["run", "--laps", str(laps), "--out", str(out),
                                       "--quiet"], stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True, preexec_fn=_sigint(sigint))


def _wait_for_laps(out: Path, count: int, process: subprocess.Popen) -> None:
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and process.poll() is None:
        if (out / "laps.csv").exists() and len(_laps(out)) >= count:
            return
        time.sleep(0.002)
    pytest.fail(f"the run did not reach {count} laps")


def test_a_killed_run_keeps_whole_laps_plots_and_resumes_to_the_same_numbers(tmp_path):
    total = 40
    whole = tmp_path / "whole"
    assert main(["run", "--laps", str(total), "--out", str(whole), "--quiet"]) == 0
    for kill_after in (1, 12, 27):
        out = tmp_path / f"killed-{kill_after}"
        process = _start(out, total)
        _wait_for_laps(out, kill_after, process)
        process.send_signal(signal.SIGKILL)
        process.wait()
        # what is left is whole laps, and flexilc plot works on it
        done = len(_laps(out))
        assert kill_after <= done < total
        assert all(row.count(",") == _laps(whole)[0].count(",") for row in _laps(out))
        plotted = subprocess.run(FLEXILC + ["plot", str(out)], capture_output=True, text=True)
        assert plotted.returncode == 0, plotted.stderr
        assert main(["run", "--resume", str(out), "--quiet"]) == 0
        _assert_same_run(out, whole)


@pytest.mark.skipif(os.name != "posix", reason="SIGINT to a child process")
def test_ctrl_c_stops_after_a_one_line_message_keeps_the_laps_and_exits_130(tmp_path):
    out = tmp_path / "run"
    process = _start(out, 3000)
    _wait_for_laps(out, 5, process)
    process.send_signal(signal.SIGINT)
    _, err = process.communicate(timeout=60)
    assert process.returncode == 130, err[-3000:]
    assert "Traceback" not in err
    assert [line for line in err.splitlines() if line.startswith("flexilc:")] == [
        line for line in err.splitlines() if "interrupted after lap" in line]
    done = len(_laps(out))
    assert done >= 5
    summary = json.loads((out / "summary.json").read_text())
    assert summary["stopped_reason"] == "interrupted" and summary["laps"] == done
    assert np.isfinite(summary["ear_last"])


@pytest.mark.skipif(os.name != "posix", reason="SIGINT to a child process")
def test_a_run_started_with_ctrl_c_ignored_ignores_it_while_writing_laps_too(tmp_path):
    # nohup or a background job: SIGINT ignored from the start. It used to be caught while
    # a lap was written (20-50 % of a lap), so a Ctrl-C stopped such a run or not by chance
    out = tmp_path / "run"
    process = _start(out, 3000, sigint=signal.SIG_IGN)
    _wait_for_laps(out, 3, process)
    for _ in range(40):  # over about two laps: most land while a lap is being written
        process.send_signal(signal.SIGINT)
        time.sleep(0.002)
    seen = len(_laps(out))
    _wait_for_laps(out, seen + 3, process)  # still flying (fails if it stopped)
    process.kill()
    process.communicate(timeout=60)
    assert process.returncode == -signal.SIGKILL


def test_ctrl_c_while_a_lap_is_written_is_held_until_it_is_whole_and_ignored_if_ignored():
    from flexilc.results import _interrupt_deferred

    before = signal.getsignal(signal.SIGINT)
    try:
        signal.signal(signal.SIGINT, signal.default_int_handler)
        reached = []
        with pytest.raises(KeyboardInterrupt):
            with _interrupt_deferred():
                os.kill(os.getpid(), signal.SIGINT)
                time.sleep(0.01)
                reached.append(True)  # the block runs to its end before the interrupt
        assert reached == [True]
        assert signal.getsignal(signal.SIGINT) is signal.default_int_handler
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        with _interrupt_deferred():
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(0.01)
        assert signal.getsignal(signal.SIGINT) is signal.SIG_IGN  # and nothing raised
    finally:
        signal.signal(signal.SIGINT, before)


def test_the_final_heading_window_is_kept_with_its_margin_and_reported(tmp_path, capsys):
    # without the LP's 1 deg margin laps 31-45 ended outside +-25 deg (worst -25.34 deg);
    # with it all 45 stay inside (measured worst -24.32 deg), and laps.csv says so per lap
    out = tmp_path / "run"
    assert main(["run", "--laps", "45", "--out", str(out), "--quiet"]) == 0
    rows = _laps(out)
    header = (out / "laps.csv").read_text().splitlines()[0].split(",")
    inside = header.index("final_heading_inside")
    assert all(row.split(",")[inside] == "True" for row in rows)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["all_final_headings_inside"] and summary["final_heading_outside_laps"] == []
    errors = [float(row.split(",")[header.index("final_heading_error_deg")]) for row in rows]
    assert min(errors) < -24.0  # the window binds: the margin is what keeps it inside
    capsys.readouterr()
    # a margin that closes the window is refused
    assert main(["run", "--laps", "1", "--out", str(tmp_path / "x"), "--quiet",
                 "--set", "ilc.final_heading_margin_deg=25"]) == 2
    assert "final_heading_margin_deg" in capsys.readouterr().err


def test_plot_warnings_are_one_line_each_and_figures_replaced_whole(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["run", "--laps", "3", "--out", str(out), "--quiet"]) == 0
    text = (out / "iterations.csv").read_text()
    (out / "iterations.csv").write_text(text[: len(text) - 7])  # cut mid-row
    capsys.readouterr()
    assert main(["plot", str(out)]) == 0
    err = capsys.readouterr().err
    assert err.startswith("flexilc: warning:") and "iterations.csv" in err
    assert "RunFilesWarning" not in err
    assert not list(out.glob(".*.tmp*"))  # no temporary file left beside the figures


def test_on_update_error_keep_feedforward_flies_on_and_records_each_failure(tmp_path):
    # the infeasible first update of the test above, with run.on_update_error =
    # "keep_feedforward": the run goes on with the last feedforward, every lap after flies
    # the same reference (the same lap, the same failure), and each failure is recorded
    out = tmp_path / "run"
    assert main(["run", "--laps", "4", "--out", str(out), "--quiet", "--set",
                 "ilc.tol_x_m=0.015", "--set", "ilc.du_lim_deg=0.01", "--set",
                 'run.on_update_error="keep_feedforward"']) == 0
    rows = [row.split(",") for row in _laps(out)]
    assert len(rows) == 4
    failed = [row for row in rows if row[7] == "not solved"]
    assert failed and rows[-1][7] == "not solved"
    first = rows.index(failed[0])
    assert all(row[4] == rows[first][4] for row in rows[first:])  # the same lap again
    summary = json.loads((out / "summary.json").read_text())
    assert summary["stopped_reason"] == "completed"
    assert summary["updates_failed"] == len(failed) and summary["converged"] is False


def test_on_update_error_is_checked():
    case = build_awe_case()
    with pytest.raises(FlexILCError, match="on_update_error"):
        run_laps(case.simulator, case.ilc, case.initial_reference, case.initial_state, 1,
                 on_update_error="ignore")
