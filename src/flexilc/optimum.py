"""``flexilc optimum``: the best lap of the AWE case, the bound a learned lap is measured by.

:func:`best_lap` builds the case from a configuration, solves the optimal lap of
:func:`~flexilc.cases.awe.optimal_model.awe_optimal_problem` at N intervals (from pure-pursuit
lap 1 on the nominal path, and from a run's last learned lap when given), solves it again at
2N from the N solution (the grid error), and flies the optimal lap in the closed-loop
simulator with the pure-pursuit feedback (a spline through the optimal positions as the
reference path, the optimal heading set-points as the feedforward) to show that it is a real
lap. :func:`write_optimum` writes optimum.json and optimum.png. docs/optimum.md has the
formulation and the measured numbers.
"""

from __future__ import annotations

import math
import os
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .cases.awe import (
    AWECase,
    AWEParameters,
    build_awe_case,
    energy_augmentation_ratio,
    waypoint_passes,
)
from .cases.awe.optimal_model import (
    DegenerateOptimumWarning,
    awe_optimal_problem,
    heading_setpoints,
    lap_guess,
)
from .cases.awe.tube import (
    dense_lap,
    numpy_turn_rate_dynamics,
    replay_reference,
)
from .config import RunConfig
from .core import (
    ConfigurationError,
    FlexILCError,
    LapGuess,
    OptimalLapResult,
    PathLostError,
    refine_solution,
    require_casadi,
    rk4_rollout,
    solve_optimal_lap,
    track_path_positions,
    trim_to_lap_end,
)
from .outputs import json_text
from .results import TRAJECTORY_COLUMNS
from .trajectory_file import index_trajectories

__all__ = ["OptimumResult", "best_lap", "write_optimum", "replay_optimal_lap",
           "optimal_lap_ear", "last_run_lap", "OPTIMUM_FILES"]

OPTIMUM_FILES = ("optimum.json", "optimum.png", "optimum_lap.csv")
_EXTEND_STEPS = 3  # --init extends a lap to s = 1 over at most this many of its last steps


@dataclass
class OptimumResult:
    """The best lap and what was measured about it.

    Attributes
    ----------
    objective : str
        'ear', 'lap_time' or 'speed_sum'.
    mode : str
        'discrete' or 'continuous'.
    ear : float
        EAR (eq. 34) of the optimal lap at N intervals.
    lap_time_s : float
        Its lap time (s).
    ipopt_status : str
        IPOPT's status of the N solve that gave the lap.
    iterations : int
        Its IPOPT iterations.
    solve_s : float
        Its wall time (s), building the NLP included.
    grid_n : int
        N, the intervals of the lap.
    constraints : dict
        The constraints the lap met (corridor, turn rate, speed floor, boxes, window).
    ear_at_2n : float or None
        EAR of the lap re-solved at 2N from the N solution (None if not asked).
    lap_time_at_2n_s, ipopt_status_at_2n, iterations_at_2n, solve_at_2n_s :
        The 2N solve's lap time (s), status, iterations and wall time (s).
    init : str
        Which guess gave the lap: 'nominal' (pure-pursuit lap 1), 'run' (the run's last
        learned lap) or, for objectives other than 'ear', 'ear_optimum' (the best-EAR lap).
    ear_from_nominal_init, ear_from_run_init : float or None
        EAR of the solve from each guess (None for a guess not tried), and their statuses in
        ``status_from_nominal_init``, ``status_from_run_init``.
    objective_value : float
        The objective's value at N (EAR, lap time in s, or mean speed in m/s).
    replay : dict or None
        The closed-loop replay: ear, lap_time_s, box_misses, worst_waypoint_miss_m,
        max_distance_from_optimal_m, final_heading_error_deg (discrete), or error.
    solution : OptimalLapResult
        The N solution (controls are turn rates, see ``setpoint``).
    setpoint : ndarray, shape (K + 1,)
        Heading set-points u = psi + tau_psi omega at the nodes (rad).
    case : AWECase
        The case solved.
    """

    objective: str
    mode: str
    ear: float
    lap_time_s: float
    ipopt_status: str
    iterations: int
    solve_s: float
    grid_n: int
    constraints: dict
    ear_at_2n: float | None
    lap_time_at_2n_s: float | None
    ipopt_status_at_2n: str | None
    iterations_at_2n: int | None
    solve_at_2n_s: float | None
    init: str
    ear_from_nominal_init: float | None
    ear_from_run_init: float | None
    status_from_nominal_init: str | None
    status_from_run_init: str | None
    objective_value: float
    replay: dict | None
    solution: OptimalLapResult = field(repr=False)
    setpoint: np.ndarray = field(repr=False)
    case: AWECase = field(repr=False)

    def to_json(self) -> dict:
        """optimum.json's keys (those named in the issue first).

        Returns
        -------
        dict
        """
        keys = ("objective", "ear", "lap_time_s", "ipopt_status", "iterations", "solve_s",
                "grid_n", "constraints", "ear_at_2n", "mode", "lap_time_at_2n_s",
                "ipopt_status_at_2n", "iterations_at_2n", "solve_at_2n_s", "init",
                "ear_from_nominal_init", "ear_from_run_init", "status_from_nominal_init",
                "status_from_run_init", "objective_value", "replay")
        return {key: getattr(self, key) for key in keys}


def optimal_lap_ear(case: AWECase, solution: OptimalLapResult, substeps: int = 2) -> float:
    """EAR (eq. 34) of an optimal lap, its controls integrated by RK4 on numpy.

    Parameters
    ----------
    case : AWECase
        The case (polar, time constants, wind).
    solution : OptimalLapResult
        The lap.
    substeps : int
        RK4 steps per interval (the NLP's own: 2).

    Returns
    -------
    float
    """
    wind = case.params.wind_mps

    def par(x, _u):
        return ((wind ** 2 + x[2] ** 2) / wind ** 2) ** 1.5

    _, _, integral = rk4_rollout(numpy_turn_rate_dynamics(case), solution.state[0],
                                 solution.control, np.diff(solution.time), substeps, par)
    return integral / solution.lap_time


def replay_optimal_lap(case: AWECase, solution: OptimalLapResult) -> dict:
    """Fly the optimal lap in the closed loop with the pure-pursuit feedback.

    The reference path is a spline through the optimal positions against their path
    position (arc length within each phase, the phase ends at the waypoints S_w), closed up
    to the lap's end-to-start gap (:class:`~flexilc.core.SplinePath` drift); the feedforward
    is the optimal heading set-point ``u = psi + tau_psi omega`` on a grid of 2,000 path
    steps. The lap starts at the optimal start state.

    Parameters
    ----------
    case : AWECase
        The case (its simulator, waypoints and boxes).
    solution : OptimalLapResult
        The lap to fly.

    Returns
    -------
    dict
        ear, lap_time_s, box_misses (boxes of +-tol not entered), worst_waypoint_miss_m,
        worst_box_excess_m (how far outside its box the worst pass stays, 0 inside),
        max_distance_from_optimal_m, final_heading_error_deg; or ``{"error": message}``
        when the lap is lost.
    """
    reference = replay_reference(case, solution)
    path = reference.path
    try:
        lap = case.simulator.simulate_lap(solution.state[0], reference)
    except PathLostError as error:
        return {"error": str(error)}
    p = case.params
    passes = waypoint_passes(lap.state[:, :2], lap.path_position, p.waypoints,
                             case.waypoint_centers, (p.tol_x_m, p.tol_y_m))
    distance = np.linalg.norm(lap.state[:, :2] - path.evaluate(lap.path_position), axis=1)
    excess = [_box_excess(lap.state[:, :2], lap.path_position, s_w, c, (p.tol_x_m, p.tol_y_m))
              for s_w, c in zip(p.waypoints, case.waypoint_centers, strict=True)]
    psi_end = float(np.interp(1.0, lap.path_position, lap.state[:, 3]))
    return {"ear": energy_augmentation_ratio(lap.time, lap.state[:, 2], p.wind_mps),
            "lap_time_s": lap.lap_time,
            "box_misses": int(sum(not q.inside_box for q in passes)),
            "worst_waypoint_miss_m": float(max(q.miss_m for q in passes)),
            "worst_box_excess_m": float(max(excess)),
            "max_distance_from_optimal_m": float(distance.max()),
            "final_heading_error_deg": math.degrees(psi_end - case.final_heading)}


def _box_excess(points, s, s_w, center, tol, window: float = 0.05) -> float:
    """How far (m, the larger of x and y) the closest pass of a waypoint lies outside its
    box; 0 inside. The polyline near s_w is resampled 50 times finer, so that an edge
    grazed between two samples (5 cm apart at 10 m/s) is measured, not the samples."""
    near = np.flatnonzero(np.abs(s - s_w) <= window)
    if not near.size:
        return float("inf")
    rows = np.arange(max(near[0] - 1, 0), min(near[-1] + 2, len(s)))
    fine = np.linspace(rows[0], rows[-1], 50 * len(rows))
    xy = np.column_stack([np.interp(fine, rows, points[rows, i]) for i in (0, 1)])
    outside = np.max(np.abs(xy - center) - np.asarray(tol), axis=1)
    return float(max(outside.min(), 0.0))


def _optimum_guess(problem, case: AWECase, name: Path):
    """A guess from an optimum folder's optimum_lap.csv (a continuation: e.g. a narrower
    corridor's best lap, feasible for a wider one, as the wider one's start)."""
    columns = ("t_s", "rx_m", "ry_m", "v_mps", "psi_rad", "u_rad")
    try:
        with name.open() as handle:
            header = handle.readline().strip().split(",")
        data = np.loadtxt(name, delimiter=",", skiprows=1, ndmin=2)
    except (OSError, ValueError) as error:
        raise ConfigurationError(f"--init {name}: cannot be read: {error}") from None
    if tuple(header[:6]) != columns or data.shape[0] < 3 or data.shape[1] < 6:
        raise ConfigurationError(f"--init {name}: not an optimum_lap.csv of flexilc optimum "
                                 f"(columns {', '.join(columns)}, ..., sigma; at least 3 rows)")
    t, X, u = data[:, 0], data[:, 1:5], data[:, 5]
    sigma = data[:, 7] if data.shape[1] > 7 else np.full(len(t), np.nan)
    if not np.all(np.isfinite(sigma)):  # a lap solved without path positions
        sigma = track_path_positions(case.path, X[:, :2], 0.0, window=0.05)
    return lap_guess(problem, case, t, X, u, sigma)


def _run_guess(problem, case: AWECase, run_dir: Path):
    """A guess from the last lap of a run folder's trajectories.csv, or from an optimum
    folder's optimum_lap.csv."""
    name = run_dir / "trajectories.csv"
    if not name.is_file() and (run_dir / "optimum_lap.csv").is_file():
        return _optimum_guess(problem, case, run_dir / "optimum_lap.csv")
    if not name.is_file():
        raise ConfigurationError(f"--init {run_dir}: no trajectories.csv there (not a run "
                                 f"folder of flexilc run) and no optimum_lap.csv (not an "
                                 f"optimum folder of flexilc optimum)")
    return lap_guess(problem, case, *last_run_lap(case, run_dir))


def last_run_lap(case: AWECase, run_dir: Path) -> tuple[np.ndarray, ...]:
    """The last lap of a run folder's trajectories.csv, cut at s = 1.

    Parameters
    ----------
    case : AWECase
        The case the run flew (its nominal path gives the path positions).
    run_dir : Path
        A run folder of ``flexilc run``.

    Returns
    -------
    t, X, u, sigma : ndarray
        Times from 0 (s), states ``[r_x, r_y, v, psi]``, set-points (rad) and path
        positions tracked on the nominal path, ending at s = 1
        (:func:`~flexilc.core.trim_to_lap_end`: rows past s = 1 cut, a lap that stops
        within ``_EXTEND_STEPS`` steps short of it extended linearly).

    Raises
    ------
    ConfigurationError
        No readable lap rows, fewer than 3 rows, or a last lap that ends farther short of
        s = 1 or does not move forward along the path at its end; the message names the
        folder, the lap and the cause (``--init``).
    """
    name = run_dir / "trajectories.csv"
    # only the last lap's rows are parsed (the file of a long run is hundreds of MB; its
    # index is one streaming pass, flexilc.trajectory_file, as the figures read it)
    try:
        index = index_trajectories(name, TRAJECTORY_COLUMNS)
        rows = index.rows([int(index.laps[-1])], TRAJECTORY_COLUMNS)
    except ConfigurationError as error:
        raise ConfigurationError(f"--init {run_dir}: trajectories.csv cannot be read: "
                                 f"{error}") from None
    last = np.column_stack([rows[column] for column in TRAJECTORY_COLUMNS])
    if not len(last):
        raise ConfigurationError(f"--init {run_dir}: trajectories.csv holds no lap rows "
                                 f"(lap, t_s, s, rx_m, ry_m, v_mps, psi_rad, u_rad)")
    t, X, u = last[:, 1] - last[0, 1], last[:, 3:7], last[:, 7]
    sigma = track_path_positions(case.path, X[:, :2], float(last[0, 2]))
    lap = f"its last lap (lap {last[0, 0]:g})"
    if len(t) < 3:
        raise ConfigurationError(f"--init {run_dir}: {lap} has {len(t)} rows")
    # a whole lap's rows stop within a step of s = 1 (the row at s >= 1 starts the next
    # lap): a lap ending farther short stopped early (lost, cut), no lap to start from
    step, gap = sigma[-1] - sigma[-2], 1.0 - sigma[-1]
    if step > 0 and gap > _EXTEND_STEPS * step:
        raise ConfigurationError(f"--init {run_dir}: {lap} ends at s = {sigma[-1]:.4g}, "
                                 f"{gap:.3g} short of s = 1 (more than {_EXTEND_STEPS} of "
                                 f"its last steps of {step:.3g}): not a whole lap")
    try:  # the tube update's cut: rows past s = 1 cut, a lap one step short extended
        t, X, u, sigma = trim_to_lap_end(t, X, u, sigma)
    except FlexILCError as error:
        raise ConfigurationError(f"--init {run_dir}: {lap} {error}") from None
    return t, X, u, sigma


def _constraints(params: AWEParameters, mode: str) -> dict:
    out = {"corridor_m": params.corridor_m, "corridor_s": list(params.corridor_s),
           "turn_rate_max_rad_s": params.turn_rate_max_rad_s,
           "speed_min_mps": params.speed_min_mps, "waypoints": list(params.waypoints),
           "box_half_widths_m": [params.tol_x_m, params.tol_y_m],
           "heading_rate_max_deg_s": params.heading_rate_max_deg_s}
    if mode == "discrete":
        out["final_heading_tol_deg"] = params.final_heading_tol_deg
    else:
        out["periodic"] = True
    return out


def best_lap(config: RunConfig | AWEParameters | None = None, mode: str = "discrete",
             objective: str = "ear", n_intervals: int = 200, init: str | Path | None = None,
             *, refine: bool = True, replay: bool = True) -> OptimumResult:
    """The best lap of the AWE case for a configuration: the bound of a learning method.

    Parameters
    ----------
    config : RunConfig or AWEParameters, optional
        The case (plant, polar, path, waypoints and boxes, ``[constraints]``); defaults to
        Table I. A RunConfig's ``mode`` is not used: ``mode`` is.
    mode : {'discrete', 'continuous'}
        'discrete': from the run's fixed start state, the end in the last box and the final
        heading window; 'continuous': a periodic lap starting at the crossing.
    objective : {'ear', 'lap_time', 'speed_sum'}
        What the lap optimises (default 'ear': the best EAR, what ``flexilc compare`` needs).
    n_intervals : int
        N, the intervals of the lap (at least 8).
    init : str or Path, optional
        A run folder: also solve from its last learned lap and keep the better solution. Or
        an optimum folder (``optimum_lap.csv``, from :func:`write_optimum`): also solve from
        that best lap, a continuation (a narrower corridor's lap is feasible for a wider
        corridor, so the wider bound started from it does not end below it).
    refine : bool
        Also solve at 2N from the N solution (``ear_at_2n``).
    replay : bool
        Fly the lap in the closed loop (``replay``).

    Returns
    -------
    OptimumResult

    Raises
    ------
    FlexILCError
        casadi is not installed (``pip install 'flexilc[optimal]'``).
    ConfigurationError
        A bad mode, objective, interval count or run folder.
    """
    require_casadi()
    params = config.params if isinstance(config, RunConfig) else (config or AWEParameters())
    case = build_awe_case(params)
    problem = awe_optimal_problem(case, mode, objective, n_intervals)
    lap1 = case.simulator.simulate_lap(case.initial_state, case.initial_reference)
    guesses = {"nominal": lap_guess(problem, case, lap1.time, lap1.state, lap1.input,
                                    lap1.path_position)}
    if init is not None:
        guesses["run"] = _run_guess(problem, case, Path(init))
    if objective != "ear":
        # the objective is not convex in the lap: its solve from lap 1 can stop in a local
        # optimum that the best-EAR lap beats (measured: a lap time of 10.77 s from lap 1,
        # 10.59 s for the best-EAR lap, N = 40), so the best-EAR lap is a third start
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", DegenerateOptimumWarning)
            ear_problem = awe_optimal_problem(case, mode, "ear", n_intervals)
        ear_lap = solve_optimal_lap(ear_problem, guesses["nominal"])
        sigma = track_path_positions(case.path, ear_lap.state[:, :2], 0.0, window=0.05)
        guesses["ear_optimum"] = LapGuess(ear_lap.state, ear_lap.control,
                                          ear_lap.phase_durations, sigma)
    solved = {name: solve_optimal_lap(problem, guess) for name, guess in guesses.items()}
    ears = {name: optimal_lap_ear(case, r) for name, r in solved.items()}
    sense = 1.0 if objective == "lap_time" else -1.0

    def rank(name):
        r = solved[name]
        return (not r.success, sense * r.objective)

    chosen = min(solved, key=rank)
    solution = solved[chosen]
    fine = None
    if refine:
        with warnings.catch_warnings():  # warned once, for N
            warnings.simplefilter("ignore", DegenerateOptimumWarning)
            fine_problem = awe_optimal_problem(case, mode, objective, 2 * n_intervals)
        fine = solve_optimal_lap(fine_problem, refine_solution(fine_problem, solution))
    omega = np.append(solution.control[:, 0], solution.control[-1, 0])
    return OptimumResult(
        objective=objective, mode=mode, ear=ears[chosen], lap_time_s=solution.lap_time,
        ipopt_status=solution.status, iterations=solution.iterations, solve_s=solution.solve_s,
        grid_n=problem.n_intervals, constraints=_constraints(params, mode),
        ear_at_2n=optimal_lap_ear(case, fine) if fine else None,
        lap_time_at_2n_s=fine.lap_time if fine else None,
        ipopt_status_at_2n=fine.status if fine else None,
        iterations_at_2n=fine.iterations if fine else None,
        solve_at_2n_s=fine.solve_s if fine else None, init=chosen,
        ear_from_nominal_init=ears["nominal"], ear_from_run_init=ears.get("run"),
        status_from_nominal_init=solved["nominal"].status,
        status_from_run_init=solved["run"].status if "run" in solved else None,
        objective_value=solution.objective,
        replay=replay_optimal_lap(case, solution) if replay else None,
        solution=solution, setpoint=heading_setpoints(solution.state, omega,
                                                      params.tau_psi_s), case=case)


def _figure(result: OptimumResult):
    from matplotlib.figure import Figure
    from matplotlib.patches import Rectangle

    case, sol = result.case, result.solution
    p = case.params
    fig = Figure(figsize=(11, 5))
    ax = fig.add_axes((0.06, 0.12, 0.5, 0.78))
    nominal = case.path.evaluate(np.linspace(0, 1, 801))
    ax.plot(nominal[:, 0], nominal[:, 1], color="0.6", lw=1, label="nominal path")
    if p.corridor_m > 0:
        lo, hi = p.corridor_s
        sigma = np.linspace(lo, hi, 801)
        centre, dp = case.path.evaluate(sigma), case.path.evaluate(sigma, 1)
        normal = np.column_stack([-dp[:, 1], dp[:, 0]]) / np.linalg.norm(dp, axis=1)[:, None]
        for side, label in ((1, f"corridor +-{p.corridor_m:g} m"), (-1, None)):
            edge = centre + side * p.corridor_m * normal
            ax.plot(edge[:, 0], edge[:, 1], color="0.6", lw=0.8, ls="--", label=label)
    t, X, _, _ = dense_lap(case, sol)
    ax.plot(X[:, 0], X[:, 1], color="C3", lw=1.5, label=f"optimal lap (EAR {result.ear:.2f})")
    for c in case.waypoint_centers:
        ax.add_patch(Rectangle((c[0] - p.tol_x_m, c[1] - p.tol_y_m), 2 * p.tol_x_m,
                               2 * p.tol_y_m, fill=False, color="k", lw=1))
        ax.plot(*c, "k+", ms=8)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("r_x (m)")
    ax.set_ylabel("r_y (m)")
    ax.set_title(f"best lap, {result.mode}, objective {result.objective}, N = {result.grid_n}")
    ax.legend(loc="upper right", fontsize=8)
    top = fig.add_axes((0.64, 0.56, 0.33, 0.34))
    top.plot(t, X[:, 2], color="C0")
    top.set_ylabel("speed v (m/s)")
    bottom = fig.add_axes((0.64, 0.12, 0.33, 0.34), sharex=top)
    bottom.plot(t, np.degrees(X[:, 3]), color="C2", label="heading psi")
    bottom.step(sol.time, np.degrees(result.setpoint), where="post", color="C1", lw=0.8,
                label="set-point u")
    bottom.set_ylabel("deg")
    bottom.set_xlabel("t (s)")
    bottom.legend(fontsize=8)
    return fig


def write_optimum(out: str | Path, result: OptimumResult) -> list[Path]:
    """Write optimum.json, optimum.png and optimum_lap.csv (the nodes) into ``out``.

    Parameters
    ----------
    out : str or Path
        The folder (created).
    result : OptimumResult
        From :func:`best_lap`.

    Returns
    -------
    list of Path
        The files written.
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    written = []
    text = json_text(result.to_json())
    (out / "optimum.json").write_text(text)
    written.append(out / "optimum.json")
    sol = result.solution
    omega = np.append(sol.control[:, 0], np.nan)
    sigma = sol.sigma if sol.sigma is not None else np.full(len(sol.time), np.nan)
    table = np.column_stack([sol.time, sol.state, result.setpoint, omega, sigma])
    np.savetxt(out / "optimum_lap.csv", table, delimiter=",", fmt="%.10g", comments="",
               header="t_s,rx_m,ry_m,v_mps,psi_rad,u_rad,turn_rate_rad_s,sigma")
    written.append(out / "optimum_lap.csv")
    tmp = out / ".optimum.tmp.png"
    _figure(result).savefig(tmp, dpi=110)
    os.replace(tmp, out / "optimum.png")
    written.append(out / "optimum.png")
    return written
