"""The controller studies of docs/robustness.md: one scenario of ``flexilc robustness``
(100 continuous laps, seed 0) under several controllers, one markdown row per run.

    python benchmarks/robustness_study.py filter    # ilc.lap_filter_hz off, 2, 5, 10 Hz
    python benchmarks/robustness_study.py slack     # soft boxes, the turn-rate row, Q-filter
    python benchmarks/robustness_study.py long      # 500 laps, moderate noise, per 100 laps
    python benchmarks/robustness_study.py memory    # the same run as flexilc run writes it:
                                                    # peak RSS and drift per 100 laps
    python benchmarks/robustness_study.py actuator  # the actuation row: which set-point the
                                                    # update learns from, the LP's rows
    python benchmarks/robustness_study.py windup    # the feedforward past the saturation

Every controller starts from examples/robustness.toml (keep the feedforward on a failed
update, the 5 Hz lap filter, soft boxes at 100) with the changes named in its row.
"""

from __future__ import annotations

import argparse
import math
import re
import sys
from pathlib import Path

import numpy as np

from flexilc.cases.awe import flown_lap_metrics
from flexilc.config import load_config
from flexilc.core import FilteredILC, run_laps
from flexilc.robustness import run_scenario
from flexilc.runner import build_run

CONFIG = Path(__file__).resolve().parent.parent / "examples" / "robustness.toml"
HEADER = ("| scenario | controller | EAR gain % | worst miss (m) | box misses | prediction error "
          "(m) | failed updates | stopped |\n|---|---|---:|---:|---:|---:|---:|---|")
STUDIES = {
    "filter": [(scenario, level, f"lap_filter_hz = {hz:g}" if hz else "no lap filter",
                [f"ilc.lap_filter_hz={hz}"])
               for scenario, level in (("nominal", "-"), ("noise", "moderate"),
                                       ("noise", "severe"), ("gusts", "moderate"),
                                       ("gusts", "severe"))
               for hz in (0, 2, 5, 10)],
    "slack": [(scenario, level, name, changes)
              for scenario, level in (("nominal", "-"), ("gusts", "severe"),
                                      ("actuation", "moderate"), ("all", "moderate"))
              for name, changes in (
                  ("hard boxes", ["ilc.box_slack_penalty=0"]),
                  ("box_slack_penalty = 10", ["ilc.box_slack_penalty=10"]),
                  ("box_slack_penalty = 100", []),
                  ("+ turn_rate_max_rad_s = 2", ["constraints.turn_rate_max_rad_s=2"]))],
}
# the moderate actuator told to the LP: its saturation as the turn-rate cap (12 deg over
# tau_psi = 0.1 s), its rate limit as the set-point rate row
_TURN = "constraints.turn_rate_max_rad_s=2.0944"
_RATE = "constraints.heading_rate_max_deg_s=120"
_APPLIED = "ilc.logged_input=applied"
STUDIES["actuator"] = [
    (scenario, level, name, changes)
    for scenario, level in (("nominal", "-"), ("actuation", "moderate"))
    for name, changes in (
        ("commanded set-point (examples/robustness.toml)", []),
        ("commanded, + rate row", [_RATE]),
        ("commanded, + turn-rate and rate rows", [_TURN, _RATE]),
        ("applied set-point (examples/robustness_actuator.toml)", [_APPLIED]),
        ("applied, + rate row", [_APPLIED, _RATE]),
        ("applied, + turn-rate and rate rows", [_APPLIED, _TURN, _RATE]))]


def windup(laps: int = 100) -> None:
    """The moderate actuator, the default controller (continuous, no filter): how far the
    next feedforward lies past the saturation, ``max_s |u_ff(s) - psi(s)| - 12 deg`` (the
    heading of the lap flown at the step middles), learning from either set-point."""
    from flexilc.cases.awe import DisturbanceParameters, build_awe_case, disturbed_simulator

    case = build_awe_case()
    world = DisturbanceParameters(heading_rate_max_deg_s=120.0, heading_saturation_deg=12.0)
    marks = (1, 10, 20, 50, laps)
    print("| learns from | " + " | ".join(f"lap {k} (rad)" for k in marks)
          + " |\n|---|" + "---:|" * len(marks))
    for logged in ("commanded", "applied"):
        excess = {}

        def on_lap(lap, excess=excess):
            flown, s_mid = lap.trajectory.flown, case.ilc.s_steps
            order = np.argsort(flown.path_position)
            psi = np.interp(s_mid, flown.path_position[order], flown.state[order, 3])
            u_next = lap.update.reference.feedforward(s_mid)[:, 0]
            excess[lap.index] = np.max(np.abs(u_next - psi)) - math.radians(12.0)

        run_laps(disturbed_simulator(case, world, 0, logged_input=logged), case.ilc,
                 case.initial_reference, case.initial_state, laps, "continuous", on_lap,
                 keep_laps=1)
        print(f"| {logged} | " + " | ".join(f"{excess[k]:.3f}" for k in marks) + " |")


def _failed(reason: str) -> int:
    found = re.search(r"\((\d+) updates failed\)", reason)
    return int(found.group(1)) if found else 0


def _row(scenario: str, level: str, name: str, changes: list[str]) -> str:
    config = load_config(CONFIG, changes)
    r = run_scenario(config, scenario, "moderate" if level == "-" else level, 0, 100).row
    stopped = "completed" if r["stopped_reason"].startswith("completed") else \
        r["stopped_reason"].split(":")[0]
    error = r["max_prediction_error_m"]
    return (f"| {scenario}{'' if level == '-' else ', ' + level} | {name} | "
            f"{r['ear_gain_pct']:.1f} | {r['worst_box_miss_m']:.3f} | {r['box_violations']} | "
            f"{'—' if math.isnan(error) else f'{error:.3f}'} | {_failed(r['stopped_reason'])} | "
            f"{stopped} |")


def long_run(laps: int = 500) -> None:
    """The noisy continuous run of examples/robustness_long.toml, whole-input filter and
    feedback-only filter, per 100 laps."""
    config = load_config(CONFIG.parent / "robustness_long.toml")
    print("| filter | " + " | ".join(f"EAR laps {a + 1}-{a + 100}" for a in range(0, laps, 100))
          + " | failed updates | laps flown |\n|---|" + "---:|" * (laps // 100 + 2))
    for feedback_only in (False, True):
        case, simulator, _ = build_run(config)
        ilc = FilteredILC(case.ilc, config.lap_filter_hz, feedback_only=feedback_only)
        ears, failed = [], []

        def on_lap(lap, ears=ears, failed=failed, case=case):
            ears.append(flown_lap_metrics(case, lap).ear)
            failed.append(lap.update is None)

        result = run_laps(simulator, ilc, case.initial_reference, case.initial_state, laps,
                          "continuous", on_lap, keep_laps=1,
                          on_update_error="keep_feedforward")
        means = [f"{np.mean(ears[a:a + 100]):.3f}" if len(ears) > a else "—"
                 for a in range(0, laps, 100)]
        name = "feedback part only" if feedback_only else "whole input (default)"
        flown = str(len(ears)) + ("" if result.error is None else
                                  f" ({type(result.error).__name__})")
        print(f"| {name} | " + " | ".join(means) + f" | {sum(failed)} | {flown} |", flush=True)


def memory_run(out: str = "runs/noise500", laps: int = 500) -> None:
    """examples/robustness_long.toml through run_to_folder (as ``flexilc run`` without the
    figures): peak RSS after lap 10, 50, 100, ..., and per 100 laps the EAR, the failed
    updates, the box misses and the feedforward drift (as in robustness.csv, M = 19)."""
    import csv
    import resource

    from flexilc.runner import run_to_folder

    config = load_config(CONFIG.parent / "robustness_long.toml", laps=laps)
    marks, count = {}, [0]

    def lap_done():
        count[0] += 1
        if count[0] in (10, 50) or count[0] % 100 == 0:
            marks[count[0]] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024

    run_to_folder(config, out, how="overwrite", on_lap_done=lap_done)
    print("peak RSS: " + ", ".join(f"lap {k}: {v:.0f} MB" for k, v in marks.items()))
    rows = list(csv.DictReader(open(Path(out) / "laps.csv")))
    feedforward: dict[int, list[float]] = {}
    for r in csv.DictReader(open(Path(out) / "iterations.csv")):
        feedforward.setdefault(int(r["lap"]), []).append(float(r["u_ff_rad"]))
    F = np.array([feedforward[k] for k in sorted(feedforward)])
    print("| laps | mean EAR | failed updates | box misses | worst miss (m) | feedforward drift "
          "(deg/lap) |\n|---|---:|---:|---:|---:|---:|")
    for a in range(0, len(rows), 100):
        b = min(a + 100, len(rows))
        drift = math.degrees(np.sqrt(np.mean((F[b - 1] - F[b - 20]) ** 2))) / 19
        window = rows[a:b]
        print(f"| {a + 1}-{b} | {np.mean([float(r['ear']) for r in window]):.3f} | "
              f"{sum(r['lp_status'] == 'not solved' for r in window)} | "
              f"{sum(4 - int(r['waypoints_inside']) for r in window)} | "
              f"{max(float(r['max_waypoint_miss_m']) for r in window):.3f} | {drift:.3f} |")


def main(argv: list[str]) -> None:
    """``argv`` as ``sys.argv``: the study to run (``--help`` lists them)."""
    parser = argparse.ArgumentParser(
        prog=Path(argv[0]).name if argv else None,
        description="The controller studies of docs/robustness.md (one markdown row a run).")
    parser.add_argument("study", nargs="?", default="filter",
                        choices=[*STUDIES, "long", "memory", "windup"],
                        help="which study (default filter)")
    study = parser.parse_args(argv[1:]).study
    if study == "long":
        long_run()
        return
    if study == "memory":
        memory_run()
        return
    if study == "windup":
        windup()
        return
    print(HEADER)
    for item in STUDIES[study]:
        print(_row(*item), flush=True)


if __name__ == "__main__":
    main(sys.argv)
