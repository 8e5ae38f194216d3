"""Figures of a run, drawn from its result files only (so ``flexilc plot DIR`` can redraw).

polar.png (Fig. 5), performance.png (Fig. 6), ear.png (Fig. 7), paths.png (Fig. 8: the
waypoint boxes and the first, a middle and the last lap, see :func:`shown_laps`) and par.png
(Fig. 9: the same laps).

matplotlib is imported by :func:`draw_run` when it is called, not with this module, so that
importing flexilc (or running ``flexilc`` for anything but figures) does not pay for it. The
figures are drawn on :class:`matplotlib.figure.Figure` objects, not through pyplot: no global
figure state, no GUI backend selected for the caller. Their margins are fixed (in inches, for
the labels the figures carry) rather than computed by ``tight_layout``, which cost about as
much as drawing the figures.
"""

from __future__ import annotations

import csv
import os
import sys
import threading
import tomllib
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
from .core import ConfigurationError

__all__ = ["plot_run", "draw_run", "shown_laps", "FIGURES"]

FIGURES = ("polar.png", "performance.png", "ear.png", "paths.png", "par.png")
DPI = 110
# zlib level of the PNGs: 3 encodes paths.png in 16 ms instead of 22 ms at the default 6,
# for files about 8 % larger (lossless either way)
PNG_OPTIONS = {"compress_level": 3}
# trajectories.csv columns the figures use
_TRAJECTORY_FIELDS = ("lap", "t_s", "rx_m", "ry_m", "v_mps")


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


def _read_laps(path: Path) -> dict[str, np.ndarray]:
    if not path.exists():
        raise ConfigurationError(f"{path} not found: is this a flexilc run directory?")
    with open(path, newline="") as handle:
        rows = list(csv.DictReader(handle))
    return {k: np.array([r[k] for r in rows]) for k in (rows[0] if rows else {})}


def _read_trajectories(path: Path) -> dict[str, np.ndarray]:
    """The columns the figures use; np.loadtxt parses the file in C (genfromtxt took 0.2 s)."""
    if not path.exists():
        raise ConfigurationError(f"{path} not found: is this a flexilc run directory?")
    with open(path) as handle:
        header = handle.readline().strip().split(",")
        missing = [name for name in _TRAJECTORY_FIELDS if name not in header]
        if missing:
            raise ConfigurationError(f"{path} lacks the column(s) {', '.join(missing)}")
        columns = [header.index(name) for name in _TRAJECTORY_FIELDS]
        if not handle.read(1):  # header only
            return {name: np.zeros(0) for name in _TRAJECTORY_FIELDS}
        handle.seek(0)
        data = np.loadtxt(handle, delimiter=",", skiprows=1, usecols=columns, ndmin=2)
    return {name: data[:, i] for i, name in enumerate(_TRAJECTORY_FIELDS)}


def _params(run_dir: Path) -> AWEParameters:
    with open(run_dir / "config.toml", "rb") as handle:
        doc = tomllib.load(handle)
    p, pl, il = doc["path"], doc["plant"], doc["ilc"]
    return AWEParameters(
        path_kind=p["kind"], width_m=p["width_m"], height_m=p["height_m"],
        vmax_mps=pl["vmax_mps"], polar_a=pl["polar_a"], polar_k=pl["polar_k"],
        polar_csv=pl["polar_csv"], wind_mps=pl["wind_mps"],
        waypoints=tuple(il["waypoints"]), tol_x_m=il["tol_x_m"], tol_y_m=il["tol_y_m"])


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
        A result file is missing or lacks a column.
    """
    from matplotlib.figure import Figure
    from matplotlib.patches import Rectangle
    from matplotlib.ticker import MaxNLocator

    run_dir = Path(run_dir)
    params = _params(run_dir)
    laps = _read_laps(run_dir / "laps.csv")
    traj = _read_trajectories(run_dir / "trajectories.csv")
    lap_no = laps["lap"].astype(int) if laps else np.zeros(0, dtype=int)
    shown = shown_laps(traj["lap"])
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
        if laps:
            ax.plot(lap_no, laps[column].astype(float), "o-", ms=4)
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
        A result file is missing or lacks a column.
    """
    run_dir = Path(run_dir)
    figures = draw_run(run_dir)

    def save(names):
        for name in names:
            figures[name].savefig(run_dir / name, dpi=DPI, pil_kwargs=PNG_OPTIONS)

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
