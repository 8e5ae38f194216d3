"""Does a tube-OCP update climb past the plateau when flown lap after lap? (issue 9;
docs/robustness.md, "An update that solves the tube problem (experiment)")

An experiment on an update that is not the LP's first-order step: from a run's last lap
(e.g. issue 9's lap-100 learned lap), repeat K times

1. solve the best-lap problem of ``flexilc optimum`` (continuous, EAR, the configuration's
   constraints) with every node's position within r of the LAST FLOWN lap at the same node
   (:class:`flexilc.core.NodeTube`; phase boundaries at the lap's closest pass to each box,
   as ``benchmarks/local_optimum.py --align closest``);
2. fly its feedforward (the heading set-point ``psi + tau_psi omega`` on 2,000 path steps,
   the reference a spline through its positions, as ``replay_optimal_lap``) in the closed loop
   of the configuration's ``[disturbance]`` world (e.g. issue 9's actuator), started at the
   OCP lap's start state;
3. the flown lap (its applied set-point) is the next centre.

``--correct`` adds the ILC-like correction of the model-plant gap: each box of the next
OCP is shifted by minus the flown lap's offset from the OCP lap at the OCP's box node (the
point of the flown polyline nearest the node), so that a flight that lands d beside the
plan is planned d the other way. ``--ocp-centre-on-miss``: when the flight misses a box,
the next centre is the OCP lap itself (inside its boxes), so the next tube problem stays
feasible.

    python benchmarks/tube_climb.py RUN_DIR [--config TOML] [--set K=V ...] \\
        --radius 0.25 --iterations 12 [--correct] [--ocp-centre-on-miss] [--intervals 200]

Prints one CSV row per iteration: the OCP's EAR, the flown EAR, the flown lap's box misses
and worst box excess (as laps.csv judges them: ``waypoint_passes`` on the flown lap's path
positions), its largest distance from the OCP lap's path, the solve time, the flown lap time and its
largest distance from the nominal path (no corridor holds the lap near it).
"""

from __future__ import annotations

import argparse
import dataclasses
import time
import warnings
from pathlib import Path

import numpy as np

from flexilc.cases.awe import (
    build_awe_case,
    disturbed_simulator,
    energy_augmentation_ratio,
    waypoint_passes,
)
from flexilc.cases.awe.optimal_model import (
    DegenerateOptimumWarning,
    awe_optimal_problem,
    lap_guess,
)
from flexilc.cases.awe.tube import dense_lap, replay_reference
from flexilc.config import load_config
from flexilc.core import (
    NodeTube,
    closest_pass_times,
    phase_intervals,
    polyline_offset,
    shifted_boxes,
    solve_optimal_lap,
    track_path_positions,
    trim_to_lap_end,
)
from flexilc.optimum import _box_excess, optimal_lap_ear

# the helpers the tube update (flexilc.core.TubeILC) shares with this experiment
__all__ = ["trim_to_lap_end", "closest_pass_times", "polyline_offset", "main"]


def _guess(problem, case, t, X, u, s):
    """The OCP guess from a lap, phases at its closest passes, and the box excess there."""
    p = case.params
    times, excess = closest_pass_times(t, X, s, p.waypoints, case.waypoint_centers,
                                       (p.tol_x_m, p.tol_y_m))
    marks = np.concatenate([[0.0], np.asarray(problem.boundary_positions, float)])
    return lap_guess(problem, case, t, X, u, np.interp(t, times, marks)), excess


def _fly(world, result):
    """Fly an OCP lap as ``replay_optimal_lap`` does; the flown lap and its reference."""
    reference = replay_reference(world, result)
    return world.simulator.simulate_lap(result.state[0], reference), reference.path


def _judge(world, lap, path):
    """laps.csv's box judgement of a flown lap, its EAR and distance from the OCP path."""
    p = world.params
    tol = (p.tol_x_m, p.tol_y_m)
    passes = waypoint_passes(lap.state[:, :2], lap.path_position, p.waypoints,
                             world.waypoint_centers, tol)
    excess = [_box_excess(lap.state[:, :2], lap.path_position, s_w, c, tol)
              for s_w, c in zip(p.waypoints, world.waypoint_centers, strict=True)]
    distance = np.linalg.norm(lap.state[:, :2] - path.evaluate(lap.path_position), axis=1)
    # how far the lap wanders from the nominal path (no corridor holds it: the best-EAR lap
    # without one is degenerate, docs/optimum.md)
    dense = world.path.evaluate(np.linspace(0.0, 1.0, 4001))  # 1 cm apart
    nominal = np.sqrt(((lap.state[:, None, :2] - dense[None]) ** 2).sum(axis=2).min(axis=1))
    return {"ear": energy_augmentation_ratio(lap.time, lap.state[:, 2], p.wind_mps),
            "box_misses": int(sum(not q.inside_box for q in passes)),
            "worst_excess": float(max(excess)), "distance": float(distance.max()),
            "lap_time": float(lap.lap_time), "nominal": float(nominal.max())}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run", help="run folder whose last lap is the first centre")
    parser.add_argument("--config", help="configuration TOML (the problem's constraints)")
    parser.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE")
    parser.add_argument("--radius", type=float, default=0.25, help="tube radius r (m)")
    parser.add_argument("--iterations", type=int, default=12, help="K updates")
    parser.add_argument("--correct", action="store_true",
                        help="shift the next OCP's boxes by minus the flight's offset")
    parser.add_argument("--ocp-centre-on-miss", action="store_true",
                        help="when the flight misses a box, the next centre is the OCP lap "
                             "(a lap inside the boxes), not the flown one")
    parser.add_argument("--intervals", type=int, default=200)
    args = parser.parse_args()
    config = load_config(args.config, args.set)
    case = build_awe_case(config.params)
    p = case.params
    world = dataclasses.replace(case, simulator=disturbed_simulator(
        case, config.disturbance, config.seed, logged_input="applied"))
    with warnings.catch_warnings():  # without a corridor the tube bounds the lap
        warnings.simplefilter("ignore", DegenerateOptimumWarning)
        problem = awe_optimal_problem(case, "continuous", "ear", args.intervals)
    data = np.loadtxt(Path(args.run) / "trajectories.csv", delimiter=",", skiprows=1, ndmin=2)
    last = data[data[:, 0] == data[-1, 0]]
    t, X, u = last[:, 1] - last[0, 1], last[:, 3:7], last[:, 7]
    s = track_path_positions(case.path, X[:, :2], float(last[0, 2]))
    t, X, u, s = trim_to_lap_end(t, X, u, s)
    flown_ear = energy_augmentation_ratio(t, X[:, 2], p.wind_mps)
    print(f"start: {args.run}'s last lap, EAR {flown_ear:.4f} (its rows; laps.csv has the lap's "
          f"own); tube r = {args.radius:g} m; correct = {args.correct}")
    print("iteration,ocp_ear,flown_ear,box_misses,worst_excess_m,distance_from_ocp_m,"
          "centre_excess_max_m,status,solve_s,max_shift_m,lap_time_s,from_nominal_path_m")
    shifts = np.zeros((len(problem.boundaries), 2))
    for k in range(1, args.iterations + 1):
        guess, excess = _guess(problem, case, t, X, u, s)
        centre = guess.state[:, :2]
        held = dataclasses.replace(shifted_boxes(problem, shifts),
                                   tubes=(NodeTube(centre, (0, 1), args.radius, "tube"),))
        started = time.perf_counter()
        result = solve_optimal_lap(held, guess)
        solve_s = time.perf_counter() - started
        lap, path = _fly(world, result)
        judged = _judge(world, lap, path)
        print(f"{k},{optimal_lap_ear(case, result):.4f},{judged['ear']:.4f},"
              f"{judged['box_misses']},{judged['worst_excess']:.4f},{judged['distance']:.4f},"
              f"{max(excess):.4f},{result.status},{solve_s:.1f},"
              f"{np.abs(shifts).max():.4f},{judged['lap_time']:.3f},{judged['nominal']:.3f}",
              flush=True)
        if args.correct:  # the flight's offset at each OCP box node, planned the other way
            nodes = np.cumsum(phase_intervals(result))
            shifts = np.array([-polyline_offset(lap.state[:, :2], result.state[n, :2])
                               for n in nodes])
        if args.ocp_centre_on_miss and judged["box_misses"]:
            t, X, u, s = dense_lap(world, result)  # ends at s = 1, its boxes held
        else:
            t, X, u, s = trim_to_lap_end(lap.time, lap.state, lap.input[:, 0],
                                         lap.path_position)


if __name__ == "__main__":
    main()
