"""Figures of a run, drawn from its result files only (so ``flexilc plot DIR`` can redraw).

polar.png (Fig. 5), performance.png (Fig. 6), ear.png (Fig. 7), paths.png (Fig. 8: laps 1, 11,
21 with the waypoint boxes), par.png (Fig. 9).
"""

from __future__ import annotations

import csv
import tomllib
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from .cases.awe import (  # noqa: E402
    AWEParameters,
    ParametricPolar,
    TabulatedPolar,
    ellipse_path,
    figure_eight_path,
    power_augmentation_ratio,
)
from .core import ConfigurationError  # noqa: E402

__all__ = ["plot_run", "FIGURES"]

FIGURES = ("polar.png", "performance.png", "ear.png", "paths.png", "par.png")
SHOWN_LAPS = (1, 11, 21)


def _read_columns(path: Path) -> dict[str, np.ndarray]:
    if not path.exists():
        raise ConfigurationError(f"{path} not found: is this a flexilc run directory?")
    if path.name == "laps.csv":
        with open(path, newline="") as handle:
            rows = list(csv.DictReader(handle))
        return {k: np.array([r[k] for r in rows]) for k in (rows[0] if rows else {})}
    data = np.genfromtxt(path, delimiter=",", names=True)
    return {name: np.atleast_1d(data[name]) for name in data.dtype.names}


def _params(run_dir: Path) -> AWEParameters:
    with open(run_dir / "config.toml", "rb") as handle:
        doc = tomllib.load(handle)
    p, pl, il = doc["path"], doc["plant"], doc["ilc"]
    return AWEParameters(
        path_kind=p["kind"], width_m=p["width_m"], height_m=p["height_m"],
        vmax_mps=pl["vmax_mps"], polar_a=pl["polar_a"], polar_k=pl["polar_k"],
        polar_csv=pl["polar_csv"], wind_mps=pl["wind_mps"],
        waypoints=tuple(il["waypoints"]), tol_x_m=il["tol_x_m"], tol_y_m=il["tol_y_m"])


def _shown(laps: np.ndarray) -> list[int]:
    present = [lap for lap in SHOWN_LAPS if lap in set(laps.tolist())]
    return present or [int(laps.max())]


def plot_run(run_dir: str | Path) -> list[Path]:
    """Draw the five figures of a run directory; returns the files written."""
    run_dir = Path(run_dir)
    params = _params(run_dir)
    laps = _read_columns(run_dir / "laps.csv")
    traj = _read_columns(run_dir / "trajectories.csv")
    lap_no = laps["lap"].astype(int)
    written = []

    def save(fig, name):
        fig.tight_layout()
        fig.savefig(run_dir / name, dpi=110)
        plt.close(fig)
        written.append(run_dir / name)

    # Fig. 5: velocity polar
    polar = (TabulatedPolar.from_csv(params.polar_csv) if params.polar_csv else
             ParametricPolar(params.vmax_mps, params.polar_a, params.polar_k))
    psi = np.linspace(0, 2 * np.pi, 721)
    fig = plt.figure(figsize=(4.8, 4.8))
    ax = fig.add_subplot(projection="polar")
    ax.plot(psi, polar.speed(psi), color="C0")
    ax.set_title("Velocity polar $V_{ss}(\\psi)$ (m/s)")
    save(fig, "polar.png")

    # Fig. 6 and 7: performance index and EAR per lap
    for name, column, label in (("performance.png", "performance_index",
                                 "performance index (mean v over the path steps, m/s)"),
                                ("ear.png", "ear", "EAR (eq. 34)")):
        fig, ax = plt.subplots(figsize=(5.6, 3.6))
        ax.plot(lap_no, laps[column].astype(float), "o-", ms=4)
        ax.set_xlabel("iteration (lap)")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
        save(fig, name)

    # Fig. 8: paths with waypoint boxes
    make_path = figure_eight_path if params.path_kind == "figure8" else ellipse_path
    nominal = make_path(params.width_m, params.height_m)
    fig, axes = plt.subplots(2, 1, figsize=(8.0, 6.4), gridspec_kw={"height_ratios": [2, 1]})
    phi = np.linspace(0, 1, 1001)
    centers = nominal.evaluate(np.asarray(params.waypoints))
    for ax in axes:
        p = nominal.evaluate(phi)
        ax.plot(p[:, 0], p[:, 1], color="0.6", lw=0.8, ls="--", label="nominal path")
        for c in centers:
            ax.add_patch(plt.Rectangle((c[0] - params.tol_x_m, c[1] - params.tol_y_m),
                                       2 * params.tol_x_m, 2 * params.tol_y_m, fill=False,
                                       color="k", lw=0.8))
        for lap in _shown(traj["lap"]):
            sel = traj["lap"] == lap
            ax.plot(traj["rx_m"][sel], traj["ry_m"][sel], lw=1.0, label=f"lap {lap}")
        ax.set_aspect("equal")
        ax.set_xlabel("$r_x$ azimuth (m)")
        ax.set_ylabel("$r_y$ elevation (m)")
    axes[0].legend(fontsize=8, loc="upper center", ncol=4)
    axes[0].set_title("Flight paths and waypoint boxes")
    c = centers[np.argmax(centers[:, 0])]
    axes[1].set_xlim(c[0] - 3, c[0] + 0.8)
    axes[1].set_ylim(c[1] - 1.5, c[1] + 1.5)
    cx, cy = (round(v) + 0.0 for v in c)  # + 0.0: no "-0" for a waypoint on an axis
    axes[1].set_title(f"zoom on the waypoint at ({cx:.0f}, {cy:.0f})", fontsize=9)
    save(fig, "paths.png")

    # Fig. 9: instantaneous PAR
    fig, ax = plt.subplots(figsize=(6.4, 3.6))
    for lap in _shown(traj["lap"]):
        sel = traj["lap"] == lap
        ax.plot(traj["t_s"][sel], power_augmentation_ratio(traj["v_mps"][sel], params.wind_mps),
                lw=1.0, label=f"lap {lap}")
    ax.set_xlabel("time in lap (s)")
    ax.set_ylabel("PAR")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    save(fig, "par.png")
    return written
