"""Is a learned lap a local optimum of the best-lap problem? (docs/robustness.md, "Is the
learned lap a local optimum?", issue 9)

Solves the best-lap problem of ``flexilc optimum`` (continuous operation, EAR objective,
the configuration's constraints) started from a run's last lap, with every node's position
held within a tube of radius r of that lap's position at the same node
(:class:`flexilc.core.NodeTube`), for each radius given, and prints the EAR of each. EAR
that rises with r from the smallest feasible tube on says the lap is not a local optimum
(an ascent direction exists); EAR flat in small tubes and rising only from some radius says
how far the better lap is.

The tube is about the lap's position at the same node, so where the phase boundaries sit
on the lap matters: ``--align nominal`` takes them where the lap's projection onto the
nominal path reaches each waypoint (``flexilc optimum --init``'s guess), ``--align
closest`` (default) at the lap's closest pass to each box (the lap's start and end stay
the crossing): the problem's boxes hold the phase-end nodes, so only the second makes the
learned lap itself nearly feasible in a small tube.

    python benchmarks/local_optimum.py RUN_DIR [--config TOML] [--set K=V ...] \\
        --radii 0.05 0.1 0.25 0.5 1 [--align closest|nominal] [--intervals 200] [--replay]

``--actuator exact`` replaces the problem's actuator (``flexilc optimum``'s turn rate as the
control: the set-point ``u = psi + tau_psi omega`` may jump by ``tau_psi (omega_k+1 -
omega_k)`` at an interval start, the rate row bounding only the step between interval
starts) by the applied set-point as a fifth state, its rate the control (``|u'| <= rate``)
and ``|u - psi| <= saturation`` at every node: what issue 9's actuator can pass. Its EAR is
the NLP's own (the same RK4); its replay flies the applied set-point as the feedforward
(its ``replay_worst_excess_m`` is not measured: nan).

``--replay`` also flies each tube's lap in the closed loop (``replay_optimal_lap``), in the
world of the configuration's ``[disturbance]`` (e.g. ``--set
disturbance.heading_rate_max_deg_s=120 --set disturbance.heading_saturation_deg=12``: through
issue 9's actuator): its EAR shows the grid/replay noise of the numbers.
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
from flexilc.config import load_config
from flexilc.core import (
    BoundaryBox,
    Feedforward,
    NodeTube,
    OptimalNodeConstraint,
    Reference,
    SplinePath,
    closest_pass_times,
    require_casadi,
    rk4_rollout,
    solve_optimal_lap,
)
from flexilc.optimum import _run_guess, last_run_lap, optimal_lap_ear, replay_optimal_lap


def _closest_pass_guess(run: Path, problem, case):
    """A guess from the run's last lap with phase boundary j at the lap's closest pass to
    box j (j < last; the last boundary stays the lap's end), and its box excess there."""
    t, X, u, s = last_run_lap(case, run)  # as --init reads it: cut at s = 1
    p = case.params
    times, excess = closest_pass_times(t, X, s, p.waypoints, case.waypoint_centers,
                                       (p.tol_x_m, p.tol_y_m), window=1.0)
    marks = np.concatenate([[0.0], np.asarray(problem.boundary_positions, float)])
    s = np.interp(t, times, marks)  # only places the phase boundaries
    return lap_guess(problem, case, t, X, u, s), excess


def _exact_actuator(problem, case, guess, rate: float, saturation: float):
    """The problem and guess with the applied set-point a state and its rate the control."""
    ca = require_casadi()
    tau = case.params.tau_psi_s
    x, w = ca.MX.sym("x", 5), ca.MX.sym("w", 1)
    omega = (x[4] - x[3]) / tau
    f = ca.Function("f", [x, w], [ca.vertcat(problem.dynamics(x[:4], omega), w)])
    par = ca.Function("par", [x, w], [problem.integrand(x[:4], omega)])
    gap = OptimalNodeConstraint(ca.Function("sat", [x, w], [x[4] - x[3]]), -saturation,
                                saturation, "saturation")
    offset = np.asarray(problem.periodic_offset, float)
    exact = dataclasses.replace(problem, dynamics=f, n_states=5, integrand=par,
                                input_bounds=(-rate, rate), node_constraints=(gap,),
                                rate_constraints=(), periodic_offset=np.append(offset, offset[3]))
    u = guess.state[:, 3] + tau * np.append(guess.control[:, 0], guess.control[-1, 0])
    h = np.repeat(guess.phase_durations / np.asarray(problem.intervals), problem.intervals)
    w0 = np.clip(np.diff(u) / h, -rate, rate)
    return exact, dataclasses.replace(guess, state=np.column_stack([guess.state, u]),
                                      control=w0[:, None])


def _replay_exact(world, result, problem):
    """Fly a 5-state solution's applied set-point as the feedforward (as
    ``replay_optimal_lap`` flies a turn-rate lap): a spline through its positions against
    the phase-wise arc length as the reference path, ``u`` on 2,000 path steps."""
    case, p = world, world.params
    dense, tau_v, tau_psi = 10, p.tau_v_s, p.tau_psi_s

    def f(x, w):
        return np.array([x[2] * np.cos(x[3]), x[2] * np.sin(x[3]),
                         (float(case.polar.speed(x[3])) - x[2]) / tau_v,
                         (x[4] - x[3]) / tau_psi, float(w[0])])

    _, X, _ = rk4_rollout(f, result.state[0], result.control, np.diff(result.time), dense)
    step = np.linalg.norm(np.diff(X[:, :2], axis=0), axis=1)
    ends = np.concatenate([[0], np.cumsum(problem.intervals)]) * dense
    marks = np.concatenate([[0.0], np.asarray(problem.boundary_positions, float)])
    s = np.empty(len(X))
    for j in range(len(ends) - 1):
        a, b = int(ends[j]), int(ends[j + 1])
        arc = np.concatenate([[0.0], np.cumsum(step[a:b])])
        s[a:b + 1] = marks[j] + (marks[j + 1] - marks[j]) * arc / max(arc[-1], 1e-12)
    knots = np.arange(1000) / 1000
    points = np.column_stack([np.interp(knots, s, X[:, i]) for i in (0, 1)])
    path = SplinePath(points, drift=X[-1, :2] - X[0, :2])
    ds = 1.0 / 2000
    grid = ds / 2 + ds * np.arange(2000)
    lap = case.simulator.simulate_lap(X[0, :4], Reference(path, Feedforward(
        np.interp(grid, s, X[:, 4]), ds / 2, ds)))
    passes = waypoint_passes(lap.state[:, :2], lap.path_position, p.waypoints,
                             case.waypoint_centers, (p.tol_x_m, p.tol_y_m))
    return {"ear": energy_augmentation_ratio(lap.time, lap.state[:, 2], p.wind_mps),
            "box_misses": int(sum(not q.inside_box for q in passes)),
            "worst_box_excess_m": float("nan")}  # only the passes inside or not


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run", help="run folder whose last lap is the centre of the tubes")
    parser.add_argument("--config", help="configuration TOML (the problem's constraints)")
    parser.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE")
    parser.add_argument("--radii", type=float, nargs="+", default=[0.05, 0.1, 0.25, 0.5, 1.0])
    parser.add_argument("--align", choices=("closest", "nominal"), default="closest",
                        help="phase boundaries at the closest box passes or the nominal s_w")
    parser.add_argument("--heading-window", type=float, default=0.0, metavar="DEG",
                        help="also hold the lap's final heading within +-DEG of the nominal "
                             "tangent at s = 1 (the learning's window less its margin)")
    parser.add_argument("--start", choices=("periodic", "fixed"), default="periodic",
                        help="periodic (flexilc optimum's continuous lap); fixed: the lap's start "
                             "state held, the end only in the last box (one lap, its end not "
                             "valued)")
    parser.add_argument("--actuator", choices=("turn_rate", "exact"), default="turn_rate",
                        help="turn_rate: flexilc optimum's problem; exact: the applied set-point "
                             "a state, its rate the control (docstring)")
    parser.add_argument("--intervals", type=int, default=200)
    parser.add_argument("--replay", action="store_true", help="fly each lap in the closed loop")
    args = parser.parse_args()
    config = load_config(args.config, args.set)
    params = config.params
    case = build_awe_case(params)
    world = dataclasses.replace(case, simulator=disturbed_simulator(case, config.disturbance,
                                                                    config.seed))
    with warnings.catch_warnings():  # without a corridor the tube bounds the lap
        warnings.simplefilter("ignore", DegenerateOptimumWarning)
        problem = awe_optimal_problem(case, "continuous", "ear", args.intervals)
    guess = _run_guess(problem, case, Path(args.run))
    if args.align == "closest":
        guess, excess = _closest_pass_guess(Path(args.run), problem, case)
        print("box excess of the lap at its closest passes (m): "
              + ", ".join(f"{e:.4f}" for e in excess))
    gap = guess.state[-1] - guess.state[0] - np.asarray(problem.periodic_offset)
    print(f"periodic gap of the lap x_K - x_0: {np.array2string(gap, precision=4)}")
    centre = guess.state[:, :2]
    if args.actuator == "exact":
        problem, guess = _exact_actuator(problem, case, guess,
                                         np.radians(params.heading_rate_max_deg_s),
                                         params.turn_rate_max_rad_s * params.tau_psi_s)
    terminal = ()
    if args.heading_window > 0:
        window = np.radians(args.heading_window)
        terminal = (BoundaryBox((3,), (case.final_heading - window,),
                                (case.final_heading + window,), "final heading"),)
    psi_end = np.degrees(guess.state[-1, 3] - case.final_heading)
    print(f"final heading of the lap: {psi_end:+.2f} deg from the nominal tangent")
    print(f"run {args.run}: tube centre = its last lap at the {len(centre)} nodes; "
          f"corridor {params.corridor_m:g} m, turn rate {params.turn_rate_max_rad_s:g} rad/s, "
          f"set-point rate {params.heading_rate_max_deg_s:g} deg/s; phases {args.align}; "
          f"start {args.start}")
    print("radius_m,ear,lap_time_s,status,iterations,max_node_offset_m,final_heading_deg,solve_s"
          + (",replay_ear,replay_box_misses,replay_worst_excess_m" if args.replay else ""))
    for radius in args.radii:
        tube = NodeTube(centre, (0, 1), radius, f"tube {radius:g} m")
        held = dataclasses.replace(problem, tubes=(tube,), terminal=terminal)
        if args.start != "periodic":
            held = dataclasses.replace(held, start_state=guess.state[0].copy())
        started = time.perf_counter()
        result = solve_optimal_lap(held, guess)
        offset = float(np.linalg.norm(result.state[:, :2] - centre, axis=1).max())
        heading = np.degrees(result.state[-1, 3] - case.final_heading)
        ear = optimal_lap_ear(case, result) if args.actuator == "turn_rate" else result.objective
        row = (f"{radius:g},{ear:.4f},{result.lap_time:.3f},"
               f"{result.status},{result.iterations},{offset:.4f},{heading:+.2f},"
               f"{time.perf_counter() - started:.1f}")
        if args.replay:
            if args.actuator == "turn_rate":
                replay = replay_optimal_lap(world, result)
            else:
                replay = _replay_exact(world, result, held)
            row += (f",{replay.get('ear', float('nan')):.4f},{replay.get('box_misses')},"
                    f"{replay.get('worst_box_excess_m', float('nan')):.4f}")
        print(row, flush=True)


if __name__ == "__main__":
    main()
