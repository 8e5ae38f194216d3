"""Drawing a long run's figures reads only the laps they show (issue 9: flat memory).

paths.png and par.png show three laps; performance.png and ear.png one point a lap of
laps.csv. A 3000-lap trajectories.csv is 0.55 GB, so the figures must not hold it: its rows
are streamed in fixed chunks and only those of the shown laps are parsed.

The run folders here are written synthetically (small laps: a few MB for hundreds of laps)
with values that depend on the lap and the row, so the drawn lines can be checked against
the formula that wrote them.
"""

from __future__ import annotations

import tracemalloc
import warnings
from pathlib import Path

import numpy as np
import pytest

from flexilc import trajectory_file
from flexilc.config import RunConfig
from flexilc.core import ConfigurationError
from flexilc.plots import draw_run
from flexilc.results import TRAJECTORY_COLUMNS

ROWS, DT = 200, 0.005  # rows a lap, and the step: the last row is one step before the end


def _xy(lap: int, k: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """rx, ry, v of row k of a lap: a figure eight, shifted a little with the lap, to the
    6 decimals written (so the values read back are these, exactly)."""
    phase = 2 * np.pi * k / ROWS
    return tuple(np.array([float(f"{x:.6f}") for x in values]) for values in (
        25 * np.sin(phase) + 1e-3 * lap, 7.5 * np.sin(2 * phase + np.pi) + 1e-3 * lap,
        8.0 + 0.5 * np.cos(phase) + 1e-4 * lap))


def _write_run(folder: Path, laps: int) -> Path:
    folder.mkdir()
    (folder / "config.toml").write_text(RunConfig().to_toml())
    lines = ["lap,lap_time_s,performance_index,ear"]
    lines += [f"{lap},{ROWS * DT!r},{9 + 1e-3 * lap!r},{16 + 1e-3 * lap!r}"
              for lap in range(1, laps + 1)]
    (folder / "laps.csv").write_text("\n".join(lines) + "\n")
    k = np.arange(ROWS)
    with open(folder / "trajectories.csv", "w") as handle:
        handle.write(",".join(TRAJECTORY_COLUMNS) + "\n")
        for lap in range(1, laps + 1):
            rx, ry, v = _xy(lap, k)
            handle.write("".join(f"{lap},{t:.3f},{t / 3:.6f},{x:.6f},{y:.6f},{w:.6f},0.5,"
                                 f"-0.25\n" for t, x, y, w in zip(
                                     (k * DT).tolist(), rx.tolist(), ry.tolist(), v.tolist(),
                                     strict=True)))
    return folder


def _peak(folder: Path) -> int:
    """tracemalloc's peak (bytes) of drawing a run's figures (numpy reports its arrays)."""
    tracemalloc.start()
    try:
        draw_run(folder)
        return tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    root = tmp_path_factory.mktemp("plot_memory")
    return {laps: _write_run(root / f"laps{laps}", laps) for laps in (5, 200, 800)}


def test_the_peak_memory_of_the_figures_does_not_grow_with_the_rows_of_the_run(runs):
    # 600 more laps are 600 * 200 rows, 6.9 MB more file: 4.8 MB more parsed values (5
    # columns of 8 bytes), which reading the whole file must hold at once. The bound: 2 KB
    # a lap, for what does grow with the laps (laps.csv's rows and the points a lap of
    # performance.png and ear.png, about 0.2 KB measured; the lap index, 32 bytes), a
    # quarter of the 8 KB of parsed values the lap's rows would be.
    draw_run(runs[5])  # matplotlib's import and caches: not part of either peak
    small, large = _peak(runs[200]), _peak(runs[800])
    size = (runs[800] / "trajectories.csv").stat().st_size
    per_lap = (large - small) / 600
    assert per_lap < 2048, f"{per_lap:.0f} bytes more a lap (file {size / 1e6:.1f} MB)"
    # and the whole peak stays well below the file's size: one chunk of the file
    # (trajectory_file.CHUNK_BYTES, 256 KiB, and its arrays: ~1 MB) and the figures
    # (~2 MB), not the 6.4 MB of its rows' values or the 9.2 MB of its text
    assert large < size / 2, f"peak {large / 1e6:.1f} MB for a {size / 1e6:.1f} MB file"


def test_the_shown_laps_are_drawn_from_their_own_rows(runs):
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a whole synthetic run: nothing to warn about
        figures = draw_run(runs[800])
    paths = figures["paths.png"].axes[0].lines[1:]  # after the nominal path
    par = figures["par.png"].axes[0].lines
    k = np.arange(ROWS)
    for lap, path_line, par_line in zip((1, 401, 800), paths, par, strict=True):
        rx, ry, _ = _xy(lap, k)
        assert path_line.get_label() == par_line.get_label() == f"lap {lap}"
        np.testing.assert_array_equal(path_line.get_xdata(), rx)
        np.testing.assert_array_equal(path_line.get_ydata(), ry)
        np.testing.assert_array_equal(par_line.get_xdata(), [float(f"{t:.3f}") for t in k * DT])


def _shown_rows(folder: Path) -> dict[int, np.ndarray]:
    """The drawn (t, rx, ry) of each shown lap, from par.png's and paths.png's lines."""
    figures = draw_run(folder)
    paths, par = figures["paths.png"].axes[0].lines[1:], figures["par.png"].axes[0].lines
    return {int(a.get_label().split()[1]): np.column_stack(
        [b.get_xdata(), a.get_xdata(), a.get_ydata(), b.get_ydata()])
        for a, b in zip(paths, par, strict=True)}


@pytest.mark.parametrize("chunk", [1, 7, 64, 4096])
def test_rows_split_across_chunks_are_read_whole(runs, monkeypatch, chunk):
    # laps and rows that straddle a chunk's end, or chunks shorter than a row, give the
    # rows of the whole file parsed at once (np.loadtxt, as the figures read it before)
    folder = runs[5]
    data = np.loadtxt(folder / "trajectories.csv", delimiter=",", skiprows=1)
    monkeypatch.setattr(trajectory_file, "CHUNK_BYTES", chunk)
    drawn = _shown_rows(folder)
    assert sorted(drawn) == [1, 3, 5]
    for lap, rows in drawn.items():
        mine = data[data[:, 0] == lap]
        np.testing.assert_array_equal(rows[:, :3], mine[:, [1, 3, 4]])


def _copy(source: Path, target: Path) -> Path:
    target.mkdir()
    for name in ("config.toml", "laps.csv", "trajectories.csv"):
        (target / name).write_bytes((source / name).read_bytes())
    return target


@pytest.mark.parametrize("chunk", [7, trajectory_file.CHUNK_BYTES])
def test_a_file_cut_mid_row_warns_the_same_whatever_the_chunk(runs, tmp_path, monkeypatch,
                                                              chunk):
    folder = _copy(runs[5], tmp_path / "run")
    traj = folder / "trajectories.csv"
    text = traj.read_bytes()
    traj.write_bytes(text[:-30])  # the last row (line 1001) cut short
    monkeypatch.setattr(trajectory_file, "CHUNK_BYTES", chunk)
    with pytest.warns(UserWarning) as record:
        figures = draw_run(folder)
    messages = " | ".join(str(w.message) for w in record)
    assert (f"{traj} is cut off mid-row: line 1001 is incomplete; its last whole row is "
            f"line 1000 (lap 5, t = 0.99 s)") in messages
    assert "leave lap 5 out" in messages  # its rows stop one step short of the lap's time
    assert [line.get_label() for line in figures["par.png"].axes[0].lines] == \
        ["lap 1", "lap 3", "lap 4"]


def test_windows_line_ends_are_read_as_before(runs, tmp_path):
    folder = _copy(runs[5], tmp_path / "run")
    traj = folder / "trajectories.csv"
    traj.write_bytes(traj.read_bytes().replace(b"\n", b"\r\n"))
    drawn, reference = _shown_rows(folder), _shown_rows(runs[5])
    assert sorted(drawn) == sorted(reference) == [1, 3, 5]
    for lap in drawn:
        np.testing.assert_array_equal(drawn[lap], reference[lap])


def _damage(runs, tmp_path, line: int, text: str) -> Path:
    """A copy of the 200-lap run with one line of trajectories.csv replaced."""
    folder = tmp_path / "run"
    folder.mkdir()
    for name in ("config.toml", "laps.csv"):
        (folder / name).write_bytes((runs[200] / name).read_bytes())
    lines = (runs[200] / "trajectories.csv").read_bytes().split(b"\n")
    lines[line - 1] = text.encode("utf-8", "surrogateescape")
    (folder / "trajectories.csv").write_bytes(b"\n".join(lines))
    return folder


@pytest.mark.parametrize("text, match", [
    ("x1,0.1,0,1,2,3,0,0", r"line 5002: lap 'x1' is not a lap number"),
    ("2.5,0.1,0,1,2,3,0,0", r"line 5002: lap '2.5' is not a lap number"),
    ("-3,0.1,0,1,2,3,0,0", r"line 5002: lap '-3' is not a lap number"),
    ("26,0.1,0,1,2", r"line 5002: 5 values where the header has 8 columns"),
    ("26,0.1,0,1,2,\udce93,0,0", r"not UTF-8 text \(byte 0xe9 at offset \d+\)"),
])
def test_a_damaged_row_of_a_lap_not_shown_is_still_an_error(runs, tmp_path, text, match):
    # line 5002 is in lap 26, not drawn: the lap numbers, the values a row has and the text
    # are checked on every row, as when the whole file was parsed
    folder = _damage(runs, tmp_path, 5002, text)
    with pytest.raises(ConfigurationError, match=match) as info:
        draw_run(folder)
    assert str(folder / "trajectories.csv") in str(info.value)


def test_a_value_that_is_not_a_number_in_a_shown_lap_names_its_line(runs, tmp_path):
    folder = _damage(runs, tmp_path, 12, "1,0.1,0,oops,2,3,0,0")  # lap 1, drawn
    with pytest.raises(ConfigurationError,
                       match=r"trajectories\.csv, line 12: rx_m 'oops' is not a number"):
        draw_run(folder)


def test_a_lap_number_written_as_a_float_is_read(runs, tmp_path):
    # "26.0": not plain digits, so read by float() (np.loadtxt read every lap that way)
    folder = _damage(runs, tmp_path, 5002, "26.0,0,0,1,2,3,0,0")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        draw_run(folder)


def test_a_line_longer_than_any_row_is_refused_not_held(runs, tmp_path):
    folder = _copy(runs[5], tmp_path / "run")
    with open(folder / "trajectories.csv", "ab") as handle:
        handle.write(b"6" * (trajectory_file._LONGEST_LINE + 1))  # no newline: one "line"
    with pytest.raises(ConfigurationError, match=r"line 1002: longer than 1048576 bytes"):
        draw_run(folder)


def test_blank_lines_are_skipped_as_before(runs, tmp_path):
    folder = _damage(runs, tmp_path, 5002, "")  # a blank line instead of a row of lap 26
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        figures = draw_run(folder)
    assert [line.get_label() for line in figures["par.png"].axes[0].lines] == \
        ["lap 1", "lap 101", "lap 200"]
