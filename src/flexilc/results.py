"""Result files of a run (an interface other programs read: names, units and column order
are fixed; columns are only ever added at the end).

* ``laps.csv`` -- one row a lap: lap, lap_time_s, mean_speed_mps, performance_index, ear,
  max_waypoint_miss_m, final_heading_error_deg, lp_status, update_ms, then waypoints_inside,
  predicted_performance_index, max_path_distance_m, prediction_error_m,
  prediction_error_waypoint_m, performance_index_prediction_error, final_heading_inside,
  du_limit_deg, step_ratio, parameterization, fold_halvings, max_box_scale, update_error,
  tube_update, tube_status, path_respaced.
* ``trajectories.csv`` -- every integration step: lap, t_s, s, rx_m, ry_m, v_mps, psi_rad, u_rad.
* ``iterations.csv`` -- the feedforward and reference path each lap used: lap, s, u_ff_rad,
  path_x_m, path_y_m.
* ``config.toml`` and ``summary.json``.
* ``checkpoint.npz`` -- what ``flexilc run --resume`` needs to go on after the last lap
  (the next reference and start state, the last update's prediction, and the LP basis the
  next update starts from: without it, in a checkpoint of an older flexilc, that LP starts
  cold).

:class:`RunWriter` streams them lap by lap (see it for what a kill leaves behind).
"""

from __future__ import annotations

import contextlib
import csv
import io
import math
import os
import signal
import threading
import zipfile
from collections.abc import Sequence
from dataclasses import asdict, dataclass, fields
from pathlib import Path

import numpy as np

from .cases.awe import AWECase, LapMetrics, lap_metrics
from .config import RunConfig
from .core import (
    ConfigurationError,
    Feedforward,
    LapResult,
    LapStart,
    Reference,
    RunResult,
    SplinePath,
    grid_index,
)
from .outputs import json_text, make_writable

__all__ = ["LapRow", "lap_rows", "write_results", "summarize", "RunWriter", "LAPS_COLUMNS",
           "update_error_text", "restore_checkpoint",
           "TRAJECTORY_COLUMNS", "ITERATION_COLUMNS", "CHECKPOINT", "RUN_FILES"]

LAPS_COLUMNS = ("lap", "lap_time_s", "mean_speed_mps", "performance_index", "ear",
                "max_waypoint_miss_m", "final_heading_error_deg", "lp_status", "update_ms",
                "waypoints_inside", "predicted_performance_index", "max_path_distance_m",
                "prediction_error_m", "prediction_error_waypoint_m",
                "performance_index_prediction_error", "final_heading_inside", "box_slack_m",
                "max_turn_rate_rad_s", "max_nominal_offset_m", "du_limit_deg", "step_ratio",
                "parameterization", "fold_halvings", "max_box_scale", "update_error",
                "tube_update", "tube_status", "path_respaced")
TRAJECTORY_COLUMNS = ("lap", "t_s", "s", "rx_m", "ry_m", "v_mps", "psi_rad", "u_rad")
ITERATION_COLUMNS = ("lap", "s", "u_ff_rad", "path_x_m", "path_y_m")
_V = 2  # the speed v in the AWE state [r_x, r_y, v, psi]
_CHUNK_ROWS = 20_000  # rows formatted at once by _format_rows (bounds its memory)
CHECKPOINT = "checkpoint.npz"
_CHECKPOINT_KEYS = ("lap", "path_points", "path_drift", "ff_values", "ff_s0", "ff_ds",
                    "ff_interpolation", "start_state", "start_s_guess", "lead_state",
                    "lead_input", "predicted_state", "predicted_objective")


@dataclass(frozen=True)
class LapRow(LapMetrics):
    """:class:`LapMetrics` plus how well the previous update predicted this lap.

    ``prediction_error_m``: largest distance, over the path grid, between this lap's position
    and the position the previous update predicted; ``prediction_error_waypoint_m``: the same
    at the waypoints only; ``performance_index_prediction_error``: this lap's performance
    index minus the predicted one. NaN for lap 1.

    ``update_error``: why the update from this lap failed, ``'ClassName: message'`` on one
    line without commas or double quotes (``;`` and ``'`` instead, so that a reader that
    splits rows at commas still finds every column); empty when it succeeded.

    ``tube_status``: with the tube update, what its solve of this lap's update ended in
    (IPOPT's status, or why its lap was not used, e.g. ``TubeFailure: IPOPT:
    Maximum_CpuTime_Exceeded``), in the same one-line form; empty without a tube try.
    """

    prediction_error_m: float = math.nan
    prediction_error_waypoint_m: float = math.nan
    performance_index_prediction_error: float = math.nan
    update_error: str = ""
    tube_status: str = ""


def update_error_text(error: BaseException | None) -> str:
    """laps.csv's ``update_error`` of an update that raised ``error`` ('' for None): the
    class name and message on one line, commas as ``;`` and double quotes as ``'``.

    Parameters
    ----------
    error : BaseException or None
        :attr:`~flexilc.core.LapResult.update_error`.

    Returns
    -------
    str
    """
    if error is None:
        return ""
    text = f"{type(error).__name__}: {error}" if str(error) else type(error).__name__
    return _one_line(text)


def _one_line(text: str) -> str:
    """A laps.csv text cell: one line, commas as ``;`` and double quotes as ``'``."""
    return " ".join(text.split()).replace(",", ";").replace('"', "'")


def lap_rows(case: AWECase, result: RunResult,
             metrics: Sequence[LapMetrics] | None = None) -> list[LapRow]:
    """Metrics of every lap, with the prediction errors of the update before it.

    Parameters
    ----------
    case : AWECase
        The case that was run.
    result : RunResult
        Its laps, in order.
    metrics : sequence of LapMetrics, optional
        The laps' :func:`lap_metrics` where already computed (one per lap).

    Returns
    -------
    list of LapRow
    """
    rows: list[LapRow] = []
    previous = None
    for i, lap in enumerate(result.laps):
        rows.append(_lap_row(case, lap, metrics[i] if metrics is not None
                             and len(metrics) == len(result.laps) else None, previous))
        previous = _prediction(lap, rows[-1], case.ilc.settings.n_steps)
    return rows


def _prediction(lap: LapResult, row: LapRow, n_steps: int) -> tuple[np.ndarray, float] | None:
    """What the update from ``lap`` predicted the next lap to be: its states on the grid and
    its objective (None when the update failed). A fixed-time update's prediction is on its
    time grid: its objective is read in path position as its row's (N times the predicted
    performance index), so that the next row's prediction error compares one measure."""
    if lap.update is None:
        return None
    if lap.update.parameterization == "time":
        return lap.update.state_predicted, row.predicted_performance_index * n_steps
    return lap.update.state_predicted, _predicted_speed_sum(lap.update)


def _predicted_speed_sum(update) -> float:
    """The predicted sum of v over the path steps (eq. 29's objective, whatever the LP
    optimised): N times the next lap's predicted performance index."""
    return float(np.sum(update.state_nominal[1:, _V] + update.lp.dx[1:, _V]))


def _lap_row(case: AWECase, lap: LapResult, metrics: LapMetrics | None,
             previous: tuple[np.ndarray, float] | None) -> LapRow:
    """The laps.csv row of ``lap``: its metrics and how well ``previous`` (the predicted
    states and objective of the update before it, :func:`_prediction`) predicted it."""
    metrics_row = asdict(metrics if metrics is not None else lap_metrics(case, lap))
    extra = {"update_error": update_error_text(lap.update_error)}
    tube = getattr(lap.update, "tube", None)
    if tube is not None:  # why the tube's lap was (not) the next reference
        extra["tube_status"] = _one_line(tube.status)
    if previous is not None and lap.update is not None:
        predicted, objective = previous
        n_steps = case.ilc.settings.n_steps
        wp_index = [grid_index(s, n_steps) for s in case.params.waypoints]
        error = np.linalg.norm(lap.update.state_nominal[:, :2] - predicted[:, :2], axis=1)
        extra |= dict(prediction_error_m=float(error.max()),
                     prediction_error_waypoint_m=float(error[wp_index].max()),
                     performance_index_prediction_error=metrics_row["performance_index"]
                     - objective / n_steps)
    return LapRow(**metrics_row, **extra)


def summarize(rows: list[LapRow], result: RunResult, config: RunConfig) -> dict:
    """The content of ``summary.json``."""
    first, last = rows[0], rows[-1]
    # a run stopped by an error has not converged, whatever its last EAR step, nor one
    # whose last update failed (its laps repeat the last feedforward)
    converged = (result.error is None and len(rows) >= 2 and last.lp_status != "not solved"
                 and abs(last.ear - rows[-2].ear) / last.ear < config.convergence_tol)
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
        "all_final_headings_inside": all(r.final_heading_inside for r in rows),
        "final_heading_outside_laps": [r.lap for r in rows if not r.final_heading_inside],
        "max_prediction_error_m_after_lap_2": max(errors) if errors else None,
        # None when no update succeeded (summary.json holds no NaN: json_text)
        "median_update_ms": (float(np.median(timed)) if (timed := [
            r.update_ms for r in rows if math.isfinite(r.update_ms)]) else None),
        "convergence_rule": f"|EAR_last - EAR_previous| / EAR_last < {config.convergence_tol}",
        "stopped_early": None if result.error is None else str(result.error),
        "stopped_reason": result.stopped_reason,
        "updates_failed": sum(r.lp_status == "not solved" for r in rows),
        # the tube-OCP update (ilc.tube_radius_m): laps whose next reference was its solve
        "tube_updates": sum(r.tube_update for r in rows),
        # laps whose update respaced the next reference's grid (ilc.path_respacing_ratio)
        "path_respacings": sum(r.path_respaced for r in rows),
    }


def _format(value) -> str:
    if isinstance(value, float):
        return repr(value) if math.isfinite(value) else "nan"
    return str(value)


def write_results(out: Path, case: AWECase, result: RunResult, config: RunConfig,
                  metrics: Sequence[LapMetrics] | None = None) -> tuple[list[LapRow], dict]:
    """Write laps.csv, trajectories.csv, iterations.csv, config.toml, summary.json at once.

    For a run held in memory (the CLI streams with :class:`RunWriter` instead); replaces the
    files of a run already in ``out``.

    Parameters
    ----------
    out : pathlib.Path
        The run folder.
    case : AWECase
        The case that was run.
    result : RunResult
        Its laps (all of them: not run with ``keep_laps``).
    config : RunConfig
        Its configuration.
    metrics : sequence of LapMetrics, optional
        The laps' :func:`lap_metrics` if the caller has them already.

    Returns
    -------
    rows : list of LapRow
    summary : dict
    """
    writer = RunWriter(Path(out), case, config, mode="overwrite")
    if metrics is None or len(metrics) != len(result.laps):
        metrics = [None] * len(result.laps)
    for lap, metric in zip(result.laps, metrics, strict=True):
        writer.write_lap(lap, metric)
    return writer.rows, writer.finish(result)


RUN_FILES = ("config.toml", "laps.csv", "trajectories.csv", "iterations.csv", "summary.json",
             CHECKPOINT)


@contextlib.contextmanager
def _interrupt_deferred():
    """Ctrl-C held back until the block is done (on the main thread), so that a lap is
    written whole: its CSV rows, its row in memory and its checkpoint.

    A process started with SIGINT ignored (``nohup``, a background job of a
    non-interactive shell) keeps ignoring it here too: catching it only while a lap is
    written made a Ctrl-C stop such a run or not by chance (the write is ~20-50 % of a
    lap)."""
    if (threading.current_thread() is not threading.main_thread()
            or signal.getsignal(signal.SIGINT) is signal.SIG_IGN):
        yield
        return
    caught = []
    previous = signal.signal(signal.SIGINT, lambda number, frame: caught.append(number))
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)
    if caught:
        raise KeyboardInterrupt


def _atomic_write(path: Path, data: str | bytes) -> None:
    """Write ``path`` so that it is always either the old or the new file (never half)."""
    tmp = path.with_name(f".{path.name}.tmp")
    with open(tmp, "wb") as handle:
        handle.write(data.encode() if isinstance(data, str) else data)
        handle.flush()
        os.fsync(handle.fileno())
    os.replace(tmp, path)


def _format_rows(columns, data: np.ndarray) -> str:
    """A block of a numeric CSV: the first column (lap) as an integer, the rest with 10
    significant digits, as ``np.savetxt(fmt='%d,%.10g,...')`` writes it, byte for byte, but a
    chunk of rows at a time with one ``%`` operation (np.savetxt formats row by row: 0.19 s
    for the 70,000 rows of a default run, this 0.10 s)."""
    line = ",".join(["%d"] + ["%.10g"] * (len(columns) - 1)) + "\n"
    parts = []
    for start in range(0, len(data), _CHUNK_ROWS):
        chunk = data[start:start + _CHUNK_ROWS]
        parts.append((line * len(chunk)) % tuple(chunk.ravel().tolist()))
    return "".join(parts)


def _trajectory_block(lap: LapResult) -> np.ndarray:
    tr = lap.trajectory
    sel = tr.in_lap
    n = sel.stop - sel.start
    return np.column_stack([np.full(n, lap.index), tr.time[sel], tr.path_position[sel],
                            tr.state[sel], tr.input[sel, 0]])


def _iteration_block(lap: LapResult) -> np.ndarray:
    ff = lap.reference.feedforward
    s = ff.grid
    path = lap.reference.path.evaluate(s)
    return np.column_stack([np.full(len(s), lap.index), s, ff.values[:, 0], path[:, 0],
                            path[:, 1]])


def _read_lap_rows(path: Path) -> list[LapRow]:
    """The rows of an existing laps.csv, as :class:`LapRow` objects."""
    types = {f.name: f.type for f in fields(LapRow)}
    rows = []
    with open(path, newline="") as handle:
        for record in csv.DictReader(handle):
            if None in record.values():  # a row cut short (a kill): not a whole lap
                continue
            values = {}
            for name in LAPS_COLUMNS:
                kind = types[name]
                text = record.get(name)
                if text is None:  # a column appended after the run was written: its default
                    continue
                values[name] = (int(text) if kind in (int, "int") else
                                text == "True" if kind in (bool, "bool") else
                                text if kind in (str, "str") else float(text))
            rows.append(LapRow(**values))
    return rows


def _truncate_numeric(path: Path, last_lap: int) -> None:
    """Drop the rows of laps after ``last_lap`` (and a row cut short) from a numeric CSV."""
    lines = path.read_text().split("\n")
    header, body = lines[0], lines[1:]
    kept = []
    for line in body:
        if not line:
            continue
        lap = line.split(",", 1)[0]
        if not lap.isdigit() or int(lap) > last_lap or line.count(",") != header.count(","):
            break
        kept.append(line)
    _atomic_write(path, "\n".join([header, *kept]) + "\n")


def restore_checkpoint(case: AWECase, state: dict) -> tuple[Reference, LapStart]:
    """The next lap's reference and start from a checkpoint's arrays, with the step rule,
    the end weight and the LP's basis of ``case.ilc`` set as they were (what
    :meth:`RunWriter.resume` does after reading ``checkpoint.npz``).

    Parameters
    ----------
    case : AWECase
        The case built from the run's configuration.
    state : dict of str to ndarray
        The arrays of ``checkpoint.npz``.

    Returns
    -------
    reference : Reference
    start : LapStart
    """
    path = SplinePath(state["path_points"], drift=state["path_drift"])
    feedforward = Feedforward(state["ff_values"], float(state["ff_s0"]),
                              float(state["ff_ds"]), str(state["ff_interpolation"]))
    lead = ((state["lead_state"], state["lead_input"]) if state["lead_state"].size
            else None)
    start = LapStart(state["start_state"], float(state["start_s_guess"]), lead)
    if "step_scale" in state:  # the step rule goes on where it was (docs/learning.md)
        step = case.ilc.step
        step.scale = float(state["step_scale"])
        if "step_reference_weight" in state:  # a proximal region's h_ref
            h_ref = float(state["step_reference_weight"])
            step.reference_weight = None if math.isnan(h_ref) else h_ref
        step.record(float(state["step_nominal_objective"]),
                    float(state["step_predicted_objective"]), state["predicted_state"])
    if "end_weight" in state and state["end_weight"].size:
        case.ilc.end_weight = np.array(state["end_weight"], dtype=float)
    # without a basis (a checkpoint written before it was kept): the next LP starts cold
    case.ilc.lp.restore_warm_start(state)
    return Reference(path, feedforward), start


class RunWriter:
    """Streams a run to its folder: each lap is written as soon as it is flown.

    The folder is checked and ``config.toml`` written before the first lap; then, for every
    lap, its rows are appended and flushed to ``trajectories.csv``, ``iterations.csv`` and,
    last, ``laps.csv`` (the record of what is complete), and ``checkpoint.npz`` -- what a
    resumed run needs -- is replaced atomically. :meth:`finish` writes ``summary.json``
    atomically. After a kill at any moment the folder holds whole laps (a row cut short at
    the end of a file is dropped by :meth:`resume` and ignored by ``flexilc plot``), and
    memory stays flat in the number of laps (only the last update is kept).

    Parameters
    ----------
    out : pathlib.Path
        The run folder.
    case : AWECase
        The case being run.
    config : RunConfig
        Its configuration (written to ``config.toml``).
    mode : {'new', 'overwrite', 'resume'}
        'new' refuses a folder that already holds a run (naming ``--resume`` and
        ``--overwrite``); 'overwrite' replaces its files; 'resume' appends to them after the
        last checkpointed lap (see :meth:`resume`).

    Raises
    ------
    ConfigurationError
        The folder holds a run (mode 'new'), is a file, or cannot be written.
    """

    def __init__(self, out: Path, case: AWECase, config: RunConfig, mode: str = "new"):
        if mode not in ("new", "overwrite", "resume"):
            raise ValueError(f"mode must be 'new', 'overwrite' or 'resume', got {mode!r}")
        self.out, self.case, self.config = Path(out), case, config
        self.rows: list[LapRow] = []
        # the updater, when it has state of its own to checkpoint (TubeILC.checkpoint), and
        # that state as read back by resume (TubeILC.restore)
        self.updater = None
        self.resumed_state: dict[str, np.ndarray] = {}
        self._previous_predicted: tuple[np.ndarray, float] | None = None
        out = self.out
        if out.exists() and not out.is_dir():
            raise ConfigurationError(f"--out {out}: is a file, not a folder")
        holds_run = out.is_dir() and any((out / name).exists() for name in RUN_FILES)
        if holds_run and mode == "new":
            raise ConfigurationError(
                f"--out {out} already holds a run; continue it with `flexilc run --resume "
                f"{out}` or replace it with --overwrite")
        make_writable(out)
        if mode == "resume":
            return
        for name in RUN_FILES:
            if (out / name).exists():
                (out / name).unlink()
        _atomic_write(out / "config.toml", config.to_toml())
        for name, columns in (("trajectories.csv", TRAJECTORY_COLUMNS),
                              ("iterations.csv", ITERATION_COLUMNS),
                              ("laps.csv", LAPS_COLUMNS)):
            (out / name).write_text(",".join(columns) + "\n")

    # -- a lap at a time -------------------------------------------------------------------

    def row(self, lap: LapResult, metrics: LapMetrics | None = None) -> LapRow:
        """The laps.csv row of ``lap``, with the prediction errors of the update before it.

        Parameters
        ----------
        lap : LapResult
            The lap just flown (laps must come in order).
        metrics : LapMetrics, optional
            Its :func:`lap_metrics`, if already computed.

        Returns
        -------
        LapRow
        """
        row = _lap_row(self.case, lap, metrics, self._previous_predicted)
        self._previous_predicted = _prediction(lap, row, self.case.ilc.settings.n_steps)
        return row

    def write_lap(self, lap: LapResult, metrics: LapMetrics | None = None) -> LapRow:
        """Append ``lap`` to the CSVs (flushed) and checkpoint the run after it.

        Parameters
        ----------
        lap : LapResult
            The lap just flown.
        metrics : LapMetrics, optional
            Its :func:`lap_metrics`, if already computed.

        Returns
        -------
        LapRow
            Its laps.csv row.
        """
        with _interrupt_deferred():
            return self._write_lap(lap, metrics)

    def _write_lap(self, lap: LapResult, metrics: LapMetrics | None) -> LapRow:
        row = self.row(lap, metrics)
        for name, block in (("trajectories.csv", _trajectory_block(lap)),
                            ("iterations.csv", _iteration_block(lap))):
            columns = TRAJECTORY_COLUMNS if name == "trajectories.csv" else ITERATION_COLUMNS
            with open(self.out / name, "a") as handle:
                handle.write(_format_rows(columns, block))
        with open(self.out / "laps.csv", "a") as handle:  # last: the record of whole laps
            handle.write(",".join(_format(getattr(row, c)) for c in LAPS_COLUMNS) + "\n")
        if (lap.update is not None and lap.next_start is not None
                and self.config.method == "flexible_time"):
            self._checkpoint(lap)
        # a lap whose update failed is not checkpointed: a resumed run flies it again from
        # the checkpoint before it, and fails (or keeps its feedforward) the same way; nor is
        # a baseline's lap (run.method: they cannot be resumed)
        self.rows.append(row)
        return row

    def _checkpoint(self, lap: LapResult) -> None:
        ref, start = lap.update.reference, lap.next_start
        path = ref.path
        lead_state, lead_input = (start.lead_in if start.lead_in is not None
                                  else (np.zeros(0), np.zeros(0)))
        buffer = io.BytesIO()
        own = getattr(self.updater, "checkpoint", None)
        np.savez(buffer, **(own() if own is not None else {}), lap=lap.index,
                 path_points=path.points, path_drift=path.drift,
                 ff_values=ref.feedforward.values, ff_s0=ref.feedforward.s0,
                 ff_ds=ref.feedforward.ds,
                 ff_interpolation=np.array(ref.feedforward.interpolation),
                 start_state=start.state, start_s_guess=start.s_guess,
                 lead_state=lead_state, lead_input=lead_input,
                 predicted_state=lap.update.state_predicted,
                 predicted_objective=_predicted_speed_sum(lap.update),
                 step_scale=self.case.ilc.step.scale,
                 step_reference_weight=(math.nan if self.case.ilc.step.reference_weight is None
                                        else self.case.ilc.step.reference_weight),
                 # what the step rule measures the next lap against (in continuous operation
                 # from the start's free response, with the end's value, FlexibleTimeILC)
                 step_nominal_objective=lap.update.nominal_objective + lap.update.start_effect,
                 step_predicted_objective=(lap.update.predicted_objective
                                           + lap.update.end_value),
                 end_weight=(np.zeros(0) if lap.update.end_weight is None
                             else lap.update.end_weight),
                 # the basis the next LP starts from: resumed, it solves the same bits
                 **self.case.ilc.lp.warm_start())
        _atomic_write(self.out / CHECKPOINT, buffer.getvalue())

    # -- resume and finish -----------------------------------------------------------------

    def resume(self) -> tuple[int, Reference, LapStart | None]:
        """Read the checkpoint and cut the files back to the laps it covers.

        Returns
        -------
        laps_done : int
            Laps completed and checkpointed.
        reference : Reference
            The reference of the next lap.
        start : LapStart or None
            Where the next lap starts (None: at the case's initial state, when no lap was
            checkpointed and the run starts again).

        Raises
        ------
        ConfigurationError
            A file of the run is missing or cannot be read, the checkpoint does not match
            laps.csv, or ``config.laps`` is below the laps already in laps.csv (all before
            any file is changed).
        """
        file = self.out / CHECKPOINT
        where = f"--resume {self.out}"
        for name in ("laps.csv", "trajectories.csv", "iterations.csv"):
            if not (self.out / name).is_file():
                raise ConfigurationError(f"{where}: no {name} there (not a complete run "
                                         f"folder)")
        try:
            flown = _read_lap_rows(self.out / "laps.csv")
        except (ValueError, TypeError, UnicodeDecodeError) as error:
            raise ConfigurationError(f"{where}: laps.csv cannot be read ({error}) (not a "
                                     f"complete run folder)") from error
        if self.config.laps < len(flown):  # a resumed run never drops laps flown
            raise ConfigurationError(f"--laps {self.config.laps} is below the {len(flown)} "
                                     f"laps already in {self.out}")
        if not file.exists():  # stopped before a lap was checkpointed: start again
            for name in ("trajectories.csv", "iterations.csv"):
                _truncate_numeric(self.out / name, 0)
            _atomic_write(self.out / "laps.csv", ",".join(LAPS_COLUMNS) + "\n")
            return 0, self.case.initial_reference, None
        try:
            with np.load(file, allow_pickle=False) as data:
                state = {key: data[key] for key in data.files}
            missing = [key for key in _CHECKPOINT_KEYS if key not in state]
            if missing:
                raise KeyError(f"no {', '.join(missing)}")
            done = int(state["lap"])
        except (OSError, ValueError, EOFError, KeyError, zipfile.BadZipFile) as error:
            reason = str(error) or type(error).__name__
            raise ConfigurationError(f"{where}: cannot read {CHECKPOINT} ({reason}) (not a "
                                     f"complete run folder)") from error
        rows = [r for r in flown if r.lap <= done]
        if len(rows) != done:
            raise ConfigurationError(f"{where}: laps.csv holds {len(rows)} whole laps, the "
                                     f"checkpoint {done} (not a complete run folder)")
        self.resumed_state = state
        for name in ("trajectories.csv", "iterations.csv"):
            _truncate_numeric(self.out / name, done)
        _atomic_write(self.out / "laps.csv", ",".join(LAPS_COLUMNS) + "\n" + "".join(
            ",".join(_format(getattr(r, c)) for c in LAPS_COLUMNS) + "\n" for r in rows))
        self.rows = rows
        self._previous_predicted = (state["predicted_state"],
                                    float(state["predicted_objective"]))
        reference, start = restore_checkpoint(self.case, state)
        return done, reference, start

    def finish(self, result: RunResult) -> dict:
        """Write ``summary.json`` (atomically) from every row written or resumed.

        Parameters
        ----------
        result : RunResult
            The run (for why it stopped).

        Returns
        -------
        dict
            The summary.
        """
        summary = summarize(self.rows, result, self.config) if self.rows else {
            "laps": 0, "stopped_reason": result.stopped_reason}
        _atomic_write(self.out / "summary.json", json_text(summary))
        return summary
