"""Figures of a run, drawn from its result files only (so ``flexilc plot DIR`` can redraw).

polar.png (Fig. 5), performance.png (Fig. 6), ear.png (Fig. 7), paths.png (Fig. 8: the
waypoint boxes and the first, a middle and the last lap, see :func:`shown_laps`) and par.png
(Fig. 9: the same laps).

A directory that is not a run's, or a result file that is missing, empty, binary or holds no
lap, is a :class:`~flexilc.core.ConfigurationError` naming the file; a file cut short (a run
killed while writing it) is drawn as far as it is whole, with a :class:`RunFilesWarning`
naming the file and its last whole row.

trajectories.csv (0.55 GB for 3000 laps) is not read into memory: one streaming pass indexes
its laps (:mod:`flexilc.trajectory_file`) and only the rows of the laps drawn are parsed, so
drawing a long run's figures takes as much memory as drawing a short one's.

matplotlib is imported by :func:`draw_run` when it is called, not with this module, so that
importing flexilc (or running ``flexilc`` for anything but figures) does not pay for it. The
figures are drawn on :class:`matplotlib.figure.Figure` objects, not through pyplot: no global
figure state, no GUI backend selected for the caller. Their margins are fixed (in inches, for
the labels the figures carry) rather than computed by ``tight_layout``, which cost about as
much as drawing the figures.
"""

from __future__ import annotations

import csv
import math
import os
import sys
import threading
import warnings
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike

from .cases.awe import (
    AWEParameters,
    ParametricPolar,
    TabulatedPolar,
    ellipse_path,
    figure_eight_path,
    power_augmentation_ratio,
)
from .config import read_toml
from .core import ConfigurationError
from .trajectory_file import TrajectoryIndex, index_trajectories, utf8

__all__ = ["plot_run", "draw_run", "shown_laps", "FIGURES", "RunFilesWarning"]

FIGURES = ("polar.png", "performance.png", "ear.png", "paths.png", "par.png")
DPI = 110
# zlib level of the PNGs: 3 encodes paths.png in 16 ms instead of 22 ms at the default 6,
# for files about 8 % larger (lossless either way)
PNG_OPTIONS = {"compress_level": 3}
# trajectories.csv columns the figures use
_TRAJECTORY_FIELDS = ("lap", "t_s", "rx_m", "ry_m", "v_mps")
# laps.csv columns the figures use, and the files a run directory must hold for them
_LAPS_FIELDS = ("lap", "performance_index", "ear")
_RUN_FILES = ("config.toml", "laps.csv", "trajectories.csv")


def shown_laps(laps: ArrayLike) -> list[int]:
    """The laps paths.png and par.png show: the first, a middle and the last.

    The rule: take the distinct lap numbers present, sorted; show the first, the one at index
    ``len(distinct) // 2`` and the last, each once. A 25-lap run shows laps 1, 13, 25; a
    7-lap run 1, 4, 7; a 2-lap run 1, 2 (the middle is then the last); a 1-lap run lap 1.

    Parameters
    ----------
    laps : array_like of int
        Lap numbers, e.g. the ``lap`` column of ``trajectories.csv`` (repeats and any order
        allowed).

    Returns
    -------
    list of int
        One to three distinct lap numbers, increasing; empty if ``laps`` is empty.
    """
    distinct = np.unique(np.asarray(laps, dtype=float).astype(int))
    if distinct.size == 0:
        return []
    picks = (distinct[0], distinct[len(distinct) // 2], distinct[-1])
    return list(dict.fromkeys(int(lap) for lap in picks))


class RunFilesWarning(UserWarning):
    """A result file of a run is incomplete (cut off mid-row, or laps missing at its end): the
    figures show what is whole; the message names the file and its last whole row."""


def _check_run_dir(run_dir: Path) -> None:
    if not run_dir.exists():
        raise ConfigurationError(f"run directory {run_dir} does not exist")
    if not run_dir.is_dir():
        raise ConfigurationError(f"{run_dir} is not a directory: give the run directory "
                                 f"flexilc run wrote (it holds {', '.join(_RUN_FILES)})")
    missing = [name for name in _RUN_FILES if not (run_dir / name).is_file()]
    if len(missing) == len(_RUN_FILES):
        raise ConfigurationError(f"{run_dir} is not a flexilc run directory: it holds none of "
                                 f"{', '.join(_RUN_FILES)}")
    if missing:
        raise ConfigurationError(f"{run_dir / missing[0]} not found: is this a flexilc run "
                                 f"directory?")


def _count_lines(path: Path) -> int:
    """Newlines in a file, read a MiB at a time (trajectories.csv can be hundreds of MB)."""
    count = 0
    with open(path, "rb") as handle:
        while chunk := handle.read(1 << 20):
            count += chunk.count(b"\n")
    return count


def _read_laps(path: Path) -> tuple[dict[str, np.ndarray], int, int | None]:
    """laps.csv's numeric columns the figures use (lap, performance_index, ear, and lap_time_s
    if there), the line number of its last whole row, and that of a row cut short at its end
    (None if it ends whole). It is one short row a lap, so it is read whole."""
    data = path.read_bytes()
    if not data.strip():
        raise ConfigurationError(f"{path} is empty: it should hold a header and a row for "
                                 f"each lap")
    lines = utf8(path, data).replace("\r\n", "\n").split("\n")
    tail = lines.pop()  # "" when the file ends with a newline
    header = next(csv.reader([lines[0] if lines else tail]))
    missing = [name for name in _LAPS_FIELDS if name not in header]
    if missing:
        raise ConfigurationError(f"{path} lacks the column(s) {', '.join(missing)}")
    cut = len(lines) + 1 if tail and lines else None
    rows, numbers = [], []
    for number, line in enumerate(lines[1:], start=2):
        if not line.strip():
            continue
        fields = next(csv.reader([line]))
        if len(fields) != len(header):
            raise ConfigurationError(f"{path}, line {number}: {len(fields)} values where the "
                                     f"header has {len(header)} columns")
        rows.append(fields)
        numbers.append(number)
    if not rows:
        short = f" (line {cut} is cut short)" if cut else ""
        raise ConfigurationError(f"{path} has a header but no lap rows{short}: no lap was "
                                 f"completed")
    columns = {}
    for name in (*_LAPS_FIELDS, "lap_time_s"):
        if name not in header:
            continue
        i = header.index(name)
        values = []
        for number, row in zip(numbers, rows, strict=True):
            try:
                values.append(float(row[i]))
            except ValueError:
                raise ConfigurationError(f"{path}, line {number}: {name} {row[i]!r} is not a "
                                         f"number") from None
        columns[name] = np.array(values)
    lap = columns["lap"]
    bad = np.flatnonzero(~np.isfinite(lap) | (lap != np.round(lap)) | (lap < 0))
    if bad.size:
        raise ConfigurationError(f"{path}, line {numbers[bad[0]]}: lap "
                                 f"{rows[bad[0]][header.index('lap')]!r} is not a lap number")
    columns["lap"] = lap.astype(int)
    return columns, numbers[-1], cut


def _iterations_note(path: Path) -> str | None:
    """Why iterations.csv is incomplete, or None. The figures do not use it, so only its end
    is looked at (a row cut short there), not its contents."""
    if not path.is_file():
        return None
    size = path.stat().st_size
    if size == 0:
        return f"{path} is empty (the figures do not use it: they are drawn)"
    with open(path, "rb") as handle:
        handle.seek(max(0, size - 4096))
        tail = handle.read()
    if tail.endswith(b"\n"):
        return None
    line = _count_lines(path) + 1
    parts = tail.rsplit(b"\n", 2)
    whole = (f"its last whole row is line {line - 1} "
             f"({parts[-2].decode('utf-8', 'replace')[:60]!r})"
             if len(parts) >= 2 and line > 2 else "it has no whole row")
    return (f"{path} is cut off mid-row: line {line} is incomplete, {whole}; the figures do "
            f"not use iterations.csv and are drawn")


def _read_config(run_dir: Path) -> tuple[AWEParameters, float | None]:
    """The parameters the figures use, from config.toml, and the run's control.dt_s."""
    path = run_dir / "config.toml"
    doc = read_toml(path)

    def get(section: str, key: str):
        try:
            return doc[section][key]
        except (KeyError, TypeError):
            raise ConfigurationError(f"{path} lacks {section}.{key}: it is not the config.toml "
                                     f"of a flexilc run") from None

    try:
        params = AWEParameters(
            path_kind=get("path", "kind"), width_m=get("path", "width_m"),
            height_m=get("path", "height_m"), vmax_mps=get("plant", "vmax_mps"),
            polar_a=get("plant", "polar_a"), polar_k=get("plant", "polar_k"),
            polar_csv=get("plant", "polar_csv"), wind_mps=get("plant", "wind_mps"),
            waypoints=tuple(get("ilc", "waypoints")), tol_x_m=get("ilc", "tol_x_m"),
            tol_y_m=get("ilc", "tol_y_m"))
    except ConfigurationError as error:
        if str(error).startswith(str(path)):
            raise
        raise ConfigurationError(f"{path}: {error}") from None
    except (TypeError, ValueError) as error:  # e.g. waypoints not a list of numbers
        raise ConfigurationError(f"{path}: {error}") from None
    control = doc.get("control")
    dt = control.get("dt_s") if isinstance(control, dict) else None
    usable = (isinstance(dt, int | float) and not isinstance(dt, bool) and math.isfinite(dt)
              and dt > 0)
    return params, float(dt) if usable else None


def _whole_laps(run_dir: Path, laps, laps_line, laps_cut, index: TrajectoryIndex, dt):
    """The laps of trajectories.csv that are whole, and what to warn about (see
    :func:`draw_run`). Only the last lap's rows (and the last row) are read for it."""
    laps_path, traj_path = run_dir / "laps.csv", run_dir / "trajectories.csv"
    notes = []
    listed = laps["lap"]
    last_listed = int(listed[-1])
    if laps_cut is not None:
        notes.append(f"{laps_path} is cut off mid-row: line {laps_cut} is incomplete; the "
                     f"figures use its rows up to line {laps_line} (lap {last_listed}, its last "
                     f"whole row)")
    if index.cut is not None:
        row = index.last(("lap", "t_s"))
        notes.append(f"{traj_path} is cut off mid-row: line {index.cut} is incomplete; its "
                     f"last whole row is line {index.cut - 1} (lap {int(row['lap'])}, "
                     f"t = {row['t_s']:g} s)")
    present = index.present()
    last = int(present[-1])
    # a lap followed by another is whole (the rows are written in order); the last one is
    # whole only if laps.csv, written after it, lists it and its rows reach the lap's time
    reason = None
    if last not in listed:
        reason = f"which {laps_path.name} (written after each lap's rows) does not list"
    elif "lap_time_s" in laps and dt is not None:
        # all the fields: the lap is parsed once, for this and to be drawn (index caches it)
        t_end = float(index.rows([last], _TRAJECTORY_FIELDS)["t_s"].max())
        lap_time = float(laps["lap_time_s"][listed == last][0])
        if t_end < lap_time - 1.5 * dt:  # the last row is one step before the lap's end
            reason = f"whose rows stop at t = {t_end:g} s of its {lap_time:g} s"
    if reason is not None:
        notes.append(f"{traj_path} ends in lap {last}, {reason}: paths.png and par.png leave "
                     f"lap {last} out")
        present = present[:-1]
    beyond = present[present > last_listed]
    if beyond.size:
        notes.append(f"{laps_path} ends at lap {last_listed} (line {laps_line}, its last whole "
                     f"row) but {traj_path} holds laps up to {int(beyond[-1])}: laps.csv looks "
                     f"cut off; performance.png and ear.png show laps up to {last_listed}")
    if present.size and last_listed > present[-1] and reason is None:
        notes.append(f"{traj_path} ends in lap {int(present[-1])} but {laps_path} lists laps "
                     f"up to {last_listed}: trajectories.csv looks cut off; paths.png and "
                     f"par.png show laps up to {int(present[-1])}")
    return present, notes


def _margins(fig, left: float, right: float, bottom: float, top: float, **kwargs) -> None:
    """Fixed margins in inches (what tight_layout found for these labels, plus slack)."""
    width, height = fig.get_size_inches()
    fig.subplots_adjust(left=left / width, right=1.0 - right / width, bottom=bottom / height,
                        top=1.0 - top / height, **kwargs)


def _paths_layout(fig, limits) -> list[list[float]]:
    """Axes rectangles (figure fractions) for paths.png: two equal-aspect plots stacked.

    The plots' heights follow from their data limits and the width available, so the
    rectangles fit them exactly and the fixed gaps (in inches) hold the labels and titles
    whatever the path's proportions. The upper plot takes at most 2/3 of the height left.
    """
    width, height = fig.get_size_inches()
    left, right, bottom, top, gap = 0.75, 0.15, 0.55, 0.35, 0.9  # inches
    ratios = [(hi[1] - lo[1]) / (hi[0] - lo[0]) for lo, hi in limits]
    free_w, free_h = width - left - right, height - bottom - top - gap
    h_top = min(free_w * ratios[0], 2.0 * free_h / 3.0)
    h_zoom = min(free_h - h_top, free_w * ratios[1])
    rects = []
    for h, ratio, y in ((h_top, ratios[0], height - top - h_top),
                        (h_zoom, ratios[1], height - top - h_top - gap - h_zoom)):
        w = h / ratio
        x = left + (free_w - w) / 2.0
        rects.append([x / width, y / height, w / width, h / height])
    return rects


def draw_run(run_dir: str | Path) -> dict[str, object]:
    """The five figures of a run directory, drawn but not saved.

    Parameters
    ----------
    run_dir : str or pathlib.Path
        A directory written by ``flexilc run`` (``config.toml``, ``laps.csv`` and
        ``trajectories.csv`` are read).

    Returns
    -------
    dict of str to matplotlib.figure.Figure
        By file name, in the order of ``FIGURES``.

    Raises
    ------
    ConfigurationError
        Naming the file and what is wrong: the directory does not exist or is a file,
        config.toml, laps.csv or trajectories.csv is missing, empty, not UTF-8 text, lacks a
        key or column, holds a non-number, or has no lap rows. Of trajectories.csv every
        row's lap number and number of values are checked, its other values only in the laps
        drawn (the only ones parsed).

    Warns
    -----
    RunFilesWarning
        A UserWarning naming the file and its last whole row, when a file ends in a row cut
        short or laps are missing at its end (a run killed while writing, a file truncated):
        the figures then show the whole laps. The last lap of trajectories.csv is whole only
        if laps.csv (written after it) lists it and its rows reach its lap time; otherwise
        paths.png and par.png leave it out. iterations.csv, which no figure uses, is only
        checked for a row cut short at its end.
    """
    from matplotlib.figure import Figure
    from matplotlib.patches import Rectangle
    from matplotlib.ticker import MaxNLocator

    run_dir = Path(run_dir)
    _check_run_dir(run_dir)
    params, dt = _read_config(run_dir)
    laps, laps_line, laps_cut = _read_laps(run_dir / "laps.csv")
    # trajectories.csv is indexed by lap in one pass, and only the shown laps' rows are
    # parsed: a long run's file (0.55 GB at 3000 laps) is never held in memory
    index = index_trajectories(run_dir / "trajectories.csv", _TRAJECTORY_FIELDS)
    whole, notes = _whole_laps(run_dir, laps, laps_line, laps_cut, index, dt)
    note = _iterations_note(run_dir / "iterations.csv")
    for message in notes + ([note] if note else []):
        warnings.warn(message, RunFilesWarning, stacklevel=2)
    lap_no = laps["lap"]
    shown = shown_laps(whole)
    traj = index.rows(shown, _TRAJECTORY_FIELDS)
    figures = {}

    # Fig. 5: velocity polar (every 0.5 deg: smooth at this size)
    polar = (TabulatedPolar.from_csv(params.polar_csv) if params.polar_csv else
             ParametricPolar(params.vmax_mps, params.polar_a, params.polar_k))
    psi = np.linspace(0, 2 * np.pi, 721)
    fig = Figure(figsize=(4.8, 4.8), dpi=DPI)
    _margins(fig, 0.5, 0.45, 0.45, 0.65)
    ax = fig.add_subplot(projection="polar")
    ax.plot(psi, polar.speed(psi), color="C0")
    ax.set_title("Velocity polar $V_{ss}(\\psi)$ (m/s)")
    figures["polar.png"] = fig

    # Fig. 6 and 7: performance index and EAR per lap
    for name, column, label, title in (
            ("performance.png", "performance_index", "performance index (m/s)",
             "Performance index: mean v over the path steps (Fig. 6)"),
            ("ear.png", "ear", "EAR", "Energy augmentation ratio of each lap (eq. 34, Fig. 7)")):
        fig = Figure(figsize=(5.6, 3.6), dpi=DPI)
        _margins(fig, 0.85, 0.15, 0.6, 0.35)
        ax = fig.add_subplot()
        ax.plot(lap_no, laps[column], "o-", ms=4)
        ax.xaxis.set_major_locator(MaxNLocator(integer=True))  # laps are whole numbers
        ax.set_xlabel("iteration (lap)")
        ax.set_ylabel(label)
        ax.set_title(title, fontsize=10)
        ax.grid(alpha=0.3)
        figures[name] = fig

    # Fig. 8: paths with waypoint boxes, the whole lap above and a zoom on a waypoint below
    make_path = figure_eight_path if params.path_kind == "figure8" else ellipse_path
    nominal = make_path(params.width_m, params.height_m)
    p = nominal.evaluate(np.linspace(0, 1, 1001))
    centers = nominal.evaluate(np.asarray(params.waypoints))
    c = centers[np.argmax(centers[:, 0])]
    shown_xy = [np.column_stack([traj["rx_m"][traj["lap"] == lap],
                                 traj["ry_m"][traj["lap"] == lap]]) for lap in shown]
    everything = np.concatenate([p, centers - [params.tol_x_m, params.tol_y_m],
                                 centers + [params.tol_x_m, params.tol_y_m], *shown_xy])
    low, high = everything.min(axis=0), everything.max(axis=0)
    pad = 0.05 * (high - low)  # matplotlib's default data margins, set explicitly
    limits = [(low - pad, high + pad), ((c[0] - 3, c[1] - 1.5), (c[0] + 0.8, c[1] + 1.5))]
    fig = Figure(figsize=(8.0, 6.4), dpi=DPI)
    for rect, (lo, hi) in zip(_paths_layout(fig, limits), limits, strict=True):
        ax = fig.add_axes(rect)
        ax.plot(p[:, 0], p[:, 1], color="0.6", lw=0.8, ls="--", label="nominal path")
        for center in centers:
            ax.add_patch(Rectangle((center[0] - params.tol_x_m, center[1] - params.tol_y_m),
                                   2 * params.tol_x_m, 2 * params.tol_y_m, fill=False,
                                   color="k", lw=0.8))
        for lap, xy in zip(shown, shown_xy, strict=True):
            ax.plot(xy[:, 0], xy[:, 1], lw=1.0, label=f"lap {lap}")
        ax.set_xlim(lo[0], hi[0])
        ax.set_ylim(lo[1], hi[1])
        ax.set_aspect("equal")
        ax.set_xlabel("$r_x$ azimuth (m)")
        ax.set_ylabel("$r_y$ elevation (m)")
    whole, zoom = fig.axes
    whole.legend(fontsize=8, loc="upper center", ncol=4)
    whole.set_title("Flight paths and waypoint boxes")
    cx, cy = (round(v) + 0.0 for v in c)  # + 0.0: no "-0" for a waypoint on an axis
    zoom.set_title(f"zoom on the waypoint at ({cx:.0f}, {cy:.0f})", fontsize=9)
    figures["paths.png"] = fig

    # Fig. 9: instantaneous PAR
    fig = Figure(figsize=(6.4, 3.6), dpi=DPI)
    _margins(fig, 0.7, 0.15, 0.6, 0.15)
    ax = fig.add_subplot()
    for lap in shown:
        sel = traj["lap"] == lap
        ax.plot(traj["t_s"][sel], power_augmentation_ratio(traj["v_mps"][sel], params.wind_mps),
                lw=1.0, label=f"lap {lap}")
    ax.set_xlabel("time in lap (s)")
    ax.set_ylabel("PAR")
    ax.grid(alpha=0.3)
    if shown:
        ax.legend(fontsize=8)
    figures["par.png"] = fig
    return figures


def plot_run(run_dir: str | Path, *, workers: int = 1) -> list[Path]:
    """Draw the five figures of a run directory and save them there as PNG.

    Parameters
    ----------
    run_dir : str or pathlib.Path
        A directory written by ``flexilc run``; the figures are written into it.
    workers : int
        1 (default): save the figures one after the other. 2: where ``os.fork`` exists and
        no other thread runs, a forked child saves paths.png and par.png while this process
        saves the other three (``flexilc run`` does that: rendering is most of the figures'
        cost, about 0.14 s sooner on two cores); if the child fails, this process saves its
        figures too. Otherwise the same as 1.

    Returns
    -------
    list of pathlib.Path
        The files written, in the order of ``FIGURES``.

    Raises
    ------
    ConfigurationError
        A result file is missing, unreadable or holds no lap (see :func:`draw_run`).

    Warns
    -----
    RunFilesWarning
        A result file is cut short: the whole laps are drawn (see :func:`draw_run`).
    """
    run_dir = Path(run_dir)
    figures = draw_run(run_dir)

    def save(names):
        for name in names:
            # to a temporary file, then renamed: a figure is always the old or the new one
            tmp = run_dir / f".{name}.tmp.png"
            figures[name].savefig(tmp, dpi=DPI, pil_kwargs=PNG_OPTIONS)
            os.replace(tmp, run_dir / name)

    forked = ("paths.png", "par.png")  # about as long to render as the other three
    if workers < 2 or not hasattr(os, "fork") or threading.active_count() > 1:
        save(figures)
        return [run_dir / name for name in figures]
    sys.stdout.flush()  # nothing buffered for the child to print again
    sys.stderr.flush()
    pid = os.fork()
    if pid == 0:  # the child: save, then leave at once (no atexit, no buffers flushed twice)
        status = 1
        try:
            save(forked)
            status = 0
        finally:
            os._exit(status)
    save(name for name in figures if name not in forked)
    _, status = os.waitpid(pid, 0)
    if status != 0:  # the child failed: save its figures here, where an error is seen
        save(forked)
    return [run_dir / name for name in figures]
