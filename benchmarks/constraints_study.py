"""The measured tables of docs/constraints.md: learning runs of the AWE case (discrete, as
``flexilc run``) with the rows and objectives of issue 10, one JSON line per setting.

    python benchmarks/constraints_study.py turn_rate      # du 4 deg, with and without the cap
    python benchmarks/constraints_study.py objectives     # each objective at du 1 and 2 deg
    python benchmarks/constraints_study.py constrained    # each objective within cap + corridor
    python benchmarks/constraints_study.py slack          # soft boxes at three penalties

Per lap: EAR, lap time, the largest commanded turn rate flown ``|u - psi| / tau_psi``, the
smallest turn radius ``v / |psi'|``, the largest distance from the nominal path, boxes.
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from flexilc.cases.awe import AWEParameters, lap_metrics, run_awe

_CAP = {"turn_rate_max_rad_s": 2.0, "corridor_m": 5.0}
STUDIES = {
    "turn_rate": [("none", {}), ("corridor 5 m + turn rate 2 rad/s", _CAP),
                  ("corridor 5 m", {"corridor_m": 5.0}),
                  ("turn rate 2 rad/s", {"turn_rate_max_rad_s": 2.0})],
    "objectives": [(f"{o}, du {d:g} deg", {"objective": o, "du_lim_deg": d})
                   for d in (1.0, 2.0) for o in ("speed_sum", "lap_time", "ear")],
    "constrained": [(f"{o}, du 4 deg, cap + corridor", {"objective": o, **_CAP})
                    for o in ("speed_sum", "lap_time", "ear")]
    + [(f"{o}, du 2 deg, corridor", {"objective": o, "du_lim_deg": 2.0, "corridor_m": 5.0})
       for o in ("speed_sum", "lap_time", "ear")],
    "slack": [(f"penalty {p:g}", {"box_slack_penalty": p}) for p in (1000.0, 10.0, 1.0)],
}
DU = {"turn_rate": 4.0, "constrained": 4.0}


def study(name: str, laps: int = 50) -> None:
    for label, params in STUDIES[name]:
        params = {"du_lim_deg": DU.get(name, 1.0), **params}
        case, result = run_awe(AWEParameters(**params), laps=laps)
        rows = []
        for lap in result.laps:
            m = lap_metrics(case, lap)
            tr = lap.trajectory
            rate = np.abs(tr.input[:, 0] - tr.state[:, 3]) / case.params.tau_psi_s
            rows.append({"lap": m.lap, "ear": m.ear, "lap_time_s": m.lap_time_s,
                         "max_turn_rate_rad_s": m.max_turn_rate_rad_s,
                         "min_turn_radius_m": float(np.min(tr.state[:, 2]
                                                           / np.maximum(rate, 1e-12))),
                         "max_nominal_offset_m": m.max_nominal_offset_m,
                         "waypoints_inside": m.waypoints_inside,
                         "max_waypoint_miss_m": m.max_waypoint_miss_m,
                         "box_slack_m": m.box_slack_m, "update_ms": m.update_ms})
        line = {"setting": label, "params": params, "laps_flown": len(rows),
                "error": None if result.error is None else str(result.error)[:120],
                "laps_outside_a_box": [r["lap"] for r in rows if r["waypoints_inside"] < 4],
                "max_turn_rate_rad_s": max(r["max_turn_rate_rad_s"] for r in rows),
                "min_turn_radius_m": min(r["min_turn_radius_m"] for r in rows),
                "max_nominal_offset_m": max(r["max_nominal_offset_m"] for r in rows),
                "max_box_slack_m": max(r["box_slack_m"] for r in rows),
                "median_update_ms": float(np.nanmedian([r["update_ms"] for r in rows]))}
        for k in (25, 50):
            if len(rows) >= k:
                line[f"lap_{k}"] = {key: rows[k - 1][key] for key in
                                    ("ear", "lap_time_s", "max_turn_rate_rad_s",
                                     "min_turn_radius_m", "max_nominal_offset_m")}
        print(json.dumps(line), flush=True)


def main(argv: list[str] | None = None) -> None:
    """Parse the command line (``--help`` lists the studies) and run one study."""
    parser = argparse.ArgumentParser(
        description="The measured tables of docs/constraints.md: one JSON line per setting "
                    "(50 discrete laps each).")
    parser.add_argument("study", nargs="?", default="turn_rate", choices=list(STUDIES),
                        help="which table (default turn_rate)")
    parser.add_argument("--laps", type=int, default=50, help="laps a setting (default 50)")
    args = parser.parse_args(argv)
    study(args.study, laps=args.laps)


if __name__ == "__main__":
    main()
