"""Flexible-time economic ILC of a vehicle on an elliptic circuit, through the general API.

Nothing here comes from :mod:`flexilc.cases`: the plant (:mod:`model`), its feedback
(:mod:`controller`) and this script are all a user needs to bring.

* Circuit: the ellipse ``p(s) = [a sin(2 pi s), -b cos(2 pi s)]`` (a :class:`flexilc.LissajousPath`
  with frequencies (1, 1)), flown anticlockwise from the middle of its lower side.
* Waypoints: boxes of +-``tolerance`` m around the nominal path at s = 0.25, 0.5, 0.75, 1.
* Economics: maximise the sum of the speed over the path steps (the LP's objective; divided
  by N it is the mean speed in path position), with ``|dv_sp| <= du_speed`` and
  ``|dkappa| <= du_curvature`` per lap, and the speed set-point capped at ``v_max``.

Run ``python examples/unicycle/main.py [laps] [mode]`` (or ``python -m examples.unicycle.main``
from the repository root) to print a lap table.
"""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from flexilc import (
    ClosedLoopSimulator,
    EconomicProblem,
    FlexibleTimeILC,
    ILCSettings,
    LinearObjective,
    LissajousPath,
    Reference,
    RegionConstraint,
    RunResult,
    forward_samples,
    reparameterize,
    run_laps,
    waypoint_box,
)

try:  # imported as part of the ``examples.unicycle`` package
    from .controller import PathFollower, initial_feedforward
    from .model import V_INDEX, VehicleParameters, unicycle_plant
except ImportError:  # run as a script from its own directory
    from controller import PathFollower, initial_feedforward
    from model import V_INDEX, VehicleParameters, unicycle_plant

__all__ = ["CircuitSettings", "UnicycleSetup", "build", "run", "lap_table", "main",
           "waypoint_positions"]


@dataclass(frozen=True)
class CircuitSettings:
    """Every choice of the example, with its default."""

    semi_axis_x_m: float = 8.0
    semi_axis_y_m: float = 4.0
    waypoints: tuple[float, ...] = (0.25, 0.5, 0.75, 1.0)
    tolerance_m: float = 0.3
    waypoint_margin_m: float = 0.02  # the LP aims this far inside each box
    initial_speed_mps: float = 2.0
    v_max_mps: float = 3.0  # absolute cap on the speed set-point
    du_speed_mps: float = 0.2
    du_curvature_per_m: float = 0.01
    ds: float = 0.01
    dt_s: float = 0.01
    max_path_distance_m: float = 2.0


@dataclass
class UnicycleSetup:
    """The assembled problem; ``run`` returns it alongside the result."""

    settings: CircuitSettings
    plant: object
    path: LissajousPath
    feedback: PathFollower
    problem: EconomicProblem
    ilc: FlexibleTimeILC
    simulator: ClosedLoopSimulator
    initial_reference: Reference
    initial_state: NDArray[np.float64]
    waypoint_centers: NDArray[np.float64]


def build(settings: CircuitSettings | None = None,
          vehicle: VehicleParameters | None = None, mode: str = "discrete") -> UnicycleSetup:
    """Assemble plant, circuit, LP, updater and simulator for ``mode`` operation.

    In continuous operation each lap starts where the last one ended (the learned circuit
    ends up to 0.28 m from where it starts), and the updater uses that start deviation
    ``dx_0`` through the closed loop of the path follower (``start_deviation_model=
    'closed_loop'``; the paper's open-loop propagation predicts metres of error at the far
    waypoints and the LP is infeasible on the second lap), with the next reference path
    parameterised as predicted (``path_parameterization='predicted'``: re-gridded on the
    normals of the previous path, the waypoint the LP put on a box edge moves along the
    path with the lap's start, and the boxes broke from lap 25; docs/learning.md). Measured
    2026-12-15: 50 continuous laps, every box kept (worst 0.2833 m of 0.30 m), prediction
    error at most 15.5 mm. In discrete operation every lap starts from the same state and
    ``dx_0`` is a few micrometres (the defaults).
    """
    cfg = settings or CircuitSettings()
    plant = unicycle_plant(vehicle)
    a, b = cfg.semi_axis_x_m, cfg.semi_axis_y_m
    path = LissajousPath((a, b), (1, 1), (0.0, -math.pi / 2))  # [a sin 2 pi s, -b cos 2 pi s]

    centers = path.evaluate(np.asarray(cfg.waypoints))
    box = cfg.tolerance_m - cfg.waypoint_margin_m
    constraints: list[RegionConstraint] = [
        waypoint_box(s, c, box, plant.position_indices, name=f"waypoint s={s:g}")
        for s, c in zip(cfg.waypoints, centers, strict=True)
    ]
    weights = np.zeros(plant.n_states)
    weights[V_INDEX] = 1.0
    problem = EconomicProblem(
        LinearObjective(weights, sense="maximize"),
        constraints,
        du_limit=np.array([cfg.du_speed_mps, cfg.du_curvature_per_m]),
        input_upper=np.array([cfg.v_max_mps, np.inf]),
    )
    feedback = PathFollower()
    settings_ilc = (ILCSettings(ds=cfg.ds, start_deviation_model="closed_loop",
                                path_parameterization="predicted")
                    if mode == "continuous" else ILCSettings(ds=cfg.ds))
    ilc = FlexibleTimeILC(plant, problem, settings_ilc, feedback=feedback.feedback)
    # compiled: the plant and the feedback are kernels (model.py, controller.py)
    simulator = ClosedLoopSimulator(plant, feedback.feedback, dt=cfg.dt_s,
                                    max_path_distance=cfg.max_path_distance_m)
    reference = Reference(path, ilc.initial_feedforward(
        initial_feedforward(path, cfg.initial_speed_mps)))
    p0 = path.evaluate(0.0)
    theta0 = float(path.tangent_heading(0.0))
    initial_state = np.array([p0[0], p0[1], cfg.initial_speed_mps, theta0])
    return UnicycleSetup(cfg, plant, path, feedback, problem, ilc, simulator, reference,
                         initial_state, centers)


def run(laps: int = 6, mode: str = "discrete", settings: CircuitSettings | None = None,
        vehicle: VehicleParameters | None = None) -> tuple[RunResult, UnicycleSetup]:
    """Build the example and run ``laps`` iterations of flexible-time economic ILC.

    Returns the :class:`flexilc.RunResult` and the :class:`UnicycleSetup` it was run with.
    """
    setup = build(settings, vehicle, mode)
    result = run_laps(setup.simulator, setup.ilc, setup.initial_reference,
                      setup.initial_state, laps, mode)
    return result, setup


def waypoint_positions(lap, waypoints) -> NDArray[np.float64]:
    """Where the lap first reached each waypoint's path position, shape (n_w, 2).

    A lap that steps back along its path somewhere (its update then fails with
    :class:`flexilc.PathSpeedError` and the run goes on) is read on its samples that move
    forward.
    """
    tr = lap.trajectory
    ahead = forward_samples(tr.path_position)
    return reparameterize(tr.path_position[ahead], tr.state[ahead, :2],
                          np.asarray(waypoints, dtype=float))


def lap_table(result: RunResult, setup: UnicycleSetup) -> list[dict[str, float | int | str]]:
    """One row per lap: lap time, mean speeds, worst waypoint offset, LP status."""
    rows = []
    n_steps = setup.ilc.settings.n_steps
    for lap in result.laps:
        tr, upd = lap.trajectory, lap.update
        at_waypoints = waypoint_positions(lap, setup.settings.waypoints)
        offset = np.max(np.abs(at_waypoints - setup.waypoint_centers))
        rows.append({
            "lap": lap.index,
            "lap_time_s": tr.lap_time,
            "mean_speed_mps": float(np.mean(tr.state[tr.in_lap, V_INDEX])),
            "objective_per_step": upd.nominal_objective / n_steps if upd else math.nan,
            "predicted_next": upd.predicted_objective / n_steps if upd else math.nan,
            "max_waypoint_offset_m": float(offset),
            "lp_status": upd.lp.status if upd else "not solved",
        })
    return rows


def main(argv: list[str] | None = None) -> int:
    """``main.py [laps] [discrete|continuous]``: run and print the lap table."""
    argv = sys.argv[1:] if argv is None else argv
    laps = int(argv[0]) if argv else 6
    mode = argv[1] if len(argv) > 1 else "discrete"
    result, setup = run(laps, mode)
    print(f"{'lap':>3} {'time s':>8} {'mean v':>8} {'LP obj/N':>9} {'pred next':>9} "
          f"{'wp off m':>9}  LP")
    for row in lap_table(result, setup):
        print(f"{row['lap']:>3} {row['lap_time_s']:>8.3f} {row['mean_speed_mps']:>8.4f} "
              f"{row['objective_per_step']:>9.4f} {row['predicted_next']:>9.4f} "
              f"{row['max_waypoint_offset_m']:>9.4f}  {row['lp_status']}")
    for lap in result.laps:  # a lap not learned from (the next flew the same reference)
        if lap.update_error is not None and (lap is not result.laps[-1]
                                             or result.error is None):
            print(f"update of lap {lap.index} failed: {type(lap.update_error).__name__}: "
                  f"{lap.update_error}")
    if result.error is not None:
        print(f"stopped early: {result.error}")
        return 1
    failed = sum(lap.update_error is not None for lap in result.laps)
    if failed:
        print(f"{failed} of {result.n_laps} updates failed (the next lap flew the same "
              f"reference)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
