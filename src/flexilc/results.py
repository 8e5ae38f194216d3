"""Result files of a run (an interface other programs read: names, units and column order
are fixed; columns are only ever added at the end).

* ``laps.csv`` -- one row a lap: lap, lap_time_s, mean_speed_mps, performance_index, ear,
  max_waypoint_miss_m, final_heading_error_deg, lp_status, update_ms, then waypoints_inside,
  predicted_performance_index, max_path_distance_m, prediction_error_m,
  prediction_error_waypoint_m, performance_index_prediction_error.
* ``trajectories.csv`` -- every integration step: lap, t_s, s, rx_m, ry_m, v_mps, psi_rad, u_rad.
* ``iterations.csv`` -- the feedforward and reference path each lap used: lap, s, u_ff_rad,
  path_x_m, path_y_m.
* ``config.toml`` and ``summary.json``.
"""

from __future__ import annotations

import csv
import io
import json
import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from .cases.awe import AWECase, LapMetrics, lap_metrics
from .config import RunConfig
from .core import RunResult, grid_index

__all__ = ["LapRow", "lap_rows", "write_results", "summarize", "LAPS_COLUMNS",
           "TRAJECTORY_COLUMNS", "ITERATION_COLUMNS"]

LAPS_COLUMNS = ("lap", "lap_time_s", "mean_speed_mps", "performance_index", "ear",
                "max_waypoint_miss_m", "final_heading_error_deg", "lp_status", "update_ms",
                "waypoints_inside", "predicted_performance_index", "max_path_distance_m",
                "prediction_error_m", "prediction_error_waypoint_m",
                "performance_index_prediction_error")
TRAJECTORY_COLUMNS = ("lap", "t_s", "s", "rx_m", "ry_m", "v_mps", "psi_rad", "u_rad")
ITERATION_COLUMNS = ("lap", "s", "u_ff_rad", "path_x_m", "path_y_m")
_CHUNK_ROWS = 20_000  # rows formatted at once by _write_array (bounds its memory)


@dataclass(frozen=True)
class LapRow(LapMetrics):
    """:class:`LapMetrics` plus how well the previous update predicted this lap.

    ``prediction_error_m``: largest distance, over the path grid, between this lap's position
    and the position the previous update predicted; ``prediction_error_waypoint_m``: the same
    at the waypoints only; ``performance_index_prediction_error``: this lap's performance
    index minus the predicted one. NaN for lap 1.
    """

    prediction_error_m: float = math.nan
    prediction_error_waypoint_m: float = math.nan
    performance_index_prediction_error: float = math.nan


def lap_rows(case: AWECase, result: RunResult,
             metrics: Sequence[LapMetrics] | None = None) -> list[LapRow]:
    """Metrics of every lap, with the prediction errors of the update before it.

    ``metrics``: the laps' :func:`lap_metrics` where already computed (one per lap).
    """
    n_steps = case.ilc.settings.n_steps
    wp_index = [grid_index(s, n_steps) for s in case.params.waypoints]
    if metrics is None or len(metrics) != len(result.laps):
        metrics = [lap_metrics(case, lap) for lap in result.laps]
    rows, previous = [], None
    for lap, lap_metric in zip(result.laps, metrics, strict=True):
        metrics_row = asdict(lap_metric)
        extra = {}
        if previous is not None and lap.update is not None:
            error = np.linalg.norm(lap.update.state_nominal[:, :2]
                                   - previous.state_predicted[:, :2], axis=1)
            extra = dict(prediction_error_m=float(error.max()),
                         prediction_error_waypoint_m=float(error[wp_index].max()),
                         performance_index_prediction_error=metrics_row["performance_index"]
                         - previous.predicted_objective / n_steps)
        rows.append(LapRow(**metrics_row, **extra))
        previous = lap.update
    return rows


def summarize(rows: list[LapRow], result: RunResult, config: RunConfig) -> dict:
    """The content of ``summary.json``."""
    first, last = rows[0], rows[-1]
    converged = (len(rows) >= 2 and abs(last.ear - rows[-2].ear) / last.ear
                 < config.convergence_tol)
    errors = [r.prediction_error_m for r in rows[2:] if not math.isnan(r.prediction_error_m)]
    return {
        "ear_gain_percent": 100.0 * (last.ear / first.ear - 1.0),
        "lap_time_ratio_last_first": last.lap_time_s / first.lap_time_s,
        "converged": bool(converged),
        "worst_waypoint_miss_m": max(r.max_waypoint_miss_m for r in rows),
        "laps": len(rows),
        "laps_requested": config.laps,
        "mode": config.mode,
        "ear_first": first.ear,
        "ear_last": last.ear,
        "all_waypoints_inside": all(r.waypoints_inside == len(config.params.waypoints)
                                    for r in rows),
        "max_prediction_error_m_after_lap_2": max(errors) if errors else None,
        "median_update_ms": float(np.nanmedian([r.update_ms for r in rows])),
        "convergence_rule": f"|EAR_last - EAR_previous| / EAR_last < {config.convergence_tol}",
        "stopped_early": None if result.error is None else str(result.error),
    }


def _write_csv(path: Path, columns, rows) -> None:
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(columns)
    writer.writerows(rows)
    path.write_text(buffer.getvalue())


def _format(value) -> str:
    if isinstance(value, float):
        return repr(value) if math.isfinite(value) else "nan"
    return str(value)


def write_results(out: Path, case: AWECase, result: RunResult, config: RunConfig,
                  metrics: Sequence[LapMetrics] | None = None) -> tuple[list[LapRow], dict]:
    """Write laps.csv, trajectories.csv, iterations.csv, config.toml, summary.json.

    ``metrics``: the laps' :func:`lap_metrics` if the caller has them already.
    """
    out.mkdir(parents=True, exist_ok=True)
    rows = lap_rows(case, result, metrics)
    _write_csv(out / "laps.csv", LAPS_COLUMNS,
               ([_format(getattr(r, c)) for c in LAPS_COLUMNS] for r in rows))

    blocks = []
    for lap in result.laps:
        tr = lap.trajectory
        sel = tr.in_lap
        n = sel.stop - sel.start
        blocks.append(np.column_stack([np.full(n, lap.index), tr.time[sel], tr.path_position[sel],
                                       tr.state[sel], tr.input[sel, 0]]))
    _write_array(out / "trajectories.csv", TRAJECTORY_COLUMNS, blocks)

    blocks = []
    for lap in result.laps:
        ff = lap.reference.feedforward
        s = ff.grid
        path = lap.reference.path.evaluate(s)
        blocks.append(np.column_stack([np.full(len(s), lap.index), s, ff.values[:, 0],
                                       path[:, 0], path[:, 1]]))
    _write_array(out / "iterations.csv", ITERATION_COLUMNS, blocks)

    (out / "config.toml").write_text(config.to_toml())
    summary = summarize(rows, result, config) if rows else {"laps": 0}
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    return rows, summary


def _write_array(path: Path, columns, blocks) -> None:
    """A numeric CSV; the first column (lap) as an integer, the rest with 10 significant digits.

    Formatted as np.savetxt with ``%d,%.10g,...`` would write it, byte for byte, but a chunk
    of rows at a time with one ``%`` operation (np.savetxt formats row by row: 0.19 s for
    the 70,000 rows of a default run, this 0.10 s).
    """
    data = np.concatenate(blocks) if blocks else np.zeros((0, len(columns)))
    line = ",".join(["%d"] + ["%.10g"] * (len(columns) - 1)) + "\n"
    with open(path, "w") as handle:
        handle.write(",".join(columns) + "\n")
        for start in range(0, len(data), _CHUNK_ROWS):
            chunk = data[start:start + _CHUNK_ROWS]
            handle.write((line * len(chunk)) % tuple(chunk.ravel().tolist()))
