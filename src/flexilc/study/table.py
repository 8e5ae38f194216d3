"""The results table of a study: one row per case, as results.csv and results.parquet.

Columns, in this order: ``case_id``, one column per swept key (named by the dotted key),
then :data:`RESULT_COLUMNS`. A row is made from the case folder's ``summary.json`` (the
numbers of ``flexilc run``) and ``sweep.json`` (where and how long the case ran), so the
row of a case skipped on resume is the row it had when it ran.
"""

from __future__ import annotations

import csv
import json
import math
import os
import tempfile
from pathlib import Path

from .spec import Study, StudyCase

__all__ = ["RESULT_COLUMNS", "result_columns", "result_row", "write_results", "CASE_INFO"]

RESULT_COLUMNS = ("seed", "laps", "ear_first", "ear_last", "ear_gain_pct", "lap_time_ratio",
                  "all_waypoints_inside", "max_prediction_error_m", "stopped_reason", "wall_s",
                  "worker")
CASE_INFO = "sweep.json"  # in each case folder: wall_s and worker of the run that made it
# summary.json key of each column (the rest come from the case or from sweep.json)
_FROM_SUMMARY = {"laps": "laps", "ear_first": "ear_first", "ear_last": "ear_last",
                 "ear_gain_pct": "ear_gain_percent",
                 "lap_time_ratio": "lap_time_ratio_last_first",
                 "all_waypoints_inside": "all_waypoints_inside",
                 "max_prediction_error_m": "max_prediction_error_m_after_lap_2",
                 "stopped_reason": "stopped_reason"}
_NUMBERS = ("ear_first", "ear_last", "ear_gain_pct", "lap_time_ratio", "max_prediction_error_m",
            "wall_s")


def result_columns(study: Study) -> list[str]:
    """The column names of the study's table.

    Parameters
    ----------
    study : Study

    Returns
    -------
    list of str
    """
    return ["case_id", *study.swept_keys, *RESULT_COLUMNS]


def result_row(case: StudyCase, summary: dict, wall_s: float, worker: str) -> dict:
    """The row of one case.

    Parameters
    ----------
    case : StudyCase
    summary : dict
        Its ``summary.json`` (``{"laps": 0, "stopped_reason": ...}`` for a case that
        completed no lap or could not run).
    wall_s : float
        Seconds the case took on its worker (NaN if unknown).
    worker : str
        The worker's address ('' if unknown).

    Returns
    -------
    dict
        Column -> value; numbers missing from the summary are NaN, ``all_waypoints_inside``
        is False when no lap was flown.
    """
    row = {"case_id": case.case_id, **case.values, "seed": case.seed}
    for column, key in _FROM_SUMMARY.items():
        value = summary.get(key)
        if value is None:
            value = (math.nan if column in _NUMBERS else False
                     if column == "all_waypoints_inside" else 0 if column == "laps" else "")
        row[column] = value
    row["wall_s"], row["worker"] = float(wall_s), str(worker)
    return row


def _cell(value) -> str:
    if isinstance(value, float):
        return repr(value) if math.isfinite(value) else "nan"
    if isinstance(value, tuple | list):
        return json.dumps(list(value))
    return str(value)


def write_results(out: str | Path, rows: list[dict], columns: list[str]) -> tuple[Path, Path]:
    """Write ``results.csv`` and ``results.parquet`` (each atomically: complete or absent).

    Parameters
    ----------
    out : str or Path
        The study folder.
    rows : list of dict
        One per case, in the study's case order.
    columns : list of str
        :func:`result_columns`.

    Returns
    -------
    csv_path, parquet_path : Path
    """
    import pyarrow as pa
    import pyarrow.parquet as pq

    out = Path(out)

    def write_csv(path):
        with open(path, "w", newline="") as handle:
            writer = csv.writer(handle, lineterminator="\n")  # quotes a message with a comma
            writer.writerow(columns)
            writer.writerows([_cell(row[c]) for c in columns] for row in rows)

    csv_path = out / "results.csv"
    _atomic(csv_path, write_csv)
    data = {}
    for column in columns:
        values = [row[column] for row in rows]
        if values and all(isinstance(v, tuple | list) for v in values):
            values = [list(v) for v in values]
        data[column] = values
    types = {"seed": pa.int64(), "laps": pa.int64(), "all_waypoints_inside": pa.bool_(),
             "stopped_reason": pa.string(), "worker": pa.string(), "case_id": pa.string(),
             **{c: pa.float64() for c in _NUMBERS}}
    table = pa.table({c: pa.array(data[c], type=types.get(c)) for c in columns})
    parquet_path = out / "results.parquet"
    _atomic(parquet_path, lambda path: pq.write_table(table, path))
    return csv_path, parquet_path


def _atomic(path: Path, write) -> None:
    """``write(temporary)`` then rename over ``path``: a reader sees the old or the new."""
    handle, temporary = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.")
    os.close(handle)
    try:
        write(temporary)
        os.replace(temporary, path)
    except BaseException:
        if os.path.exists(temporary):
            os.unlink(temporary)
        raise
