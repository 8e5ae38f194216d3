"""Regenerate ``awe_regression.npz``, the stored reference of ``test_awe_regression``.

Run only when a change of results is intended, and say why in the commit:

    .venv/bin/python tests/data/make_awe_regression.py
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from flexilc.cases.awe import lap_metrics, run_awe

N_LAPS = 6
LAP1_STRIDE = 50  # every 50th sample of lap 1 (plain pure pursuit: smooth, no LP involved)


def regression_data() -> dict[str, np.ndarray]:
    """Per-lap metrics of a short default discrete run, and lap 1's states."""
    case, result = run_awe(laps=N_LAPS)
    metrics = [lap_metrics(case, lap) for lap in result.laps]
    lap1 = result.laps[0].trajectory
    return {
        "lap_time_s": np.array([m.lap_time_s for m in metrics]),
        "ear": np.array([m.ear for m in metrics]),
        "performance_index": np.array([m.performance_index for m in metrics]),
        "max_waypoint_miss_m": np.array([m.max_waypoint_miss_m for m in metrics]),
        "waypoints_inside": np.array([m.waypoints_inside for m in metrics]),
        "lap1_time_s": lap1.time[::LAP1_STRIDE],
        "lap1_state": lap1.state[::LAP1_STRIDE],
    }


if __name__ == "__main__":
    out = Path(__file__).with_name("awe_regression.npz")
    np.savez(out, **regression_data())
    print(f"written {out}")
