"""The AWE case assembled from its parts: plant, polar, path, pursuit, LP and simulator."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from flexilc.core import (
    ActuatorLimits,
    ConfigurationError,
    Corridor,
    EconomicProblem,
    FlexibleTimeILC,
    ILCSettings,
    InputRateConstraint,
    LapResult,
    LapTimeObjective,
    LinearObjective,
    LissajousPath,
    NodeConstraint,
    Path,
    Reference,
    RunResult,
    TimeReference,
    TrustRegion,
    max_distance_from_path,
    run_laps,
    terminal_window,
    track_path_positions,
    waypoint_box,
)

from .defaults import AWEParameters
from .fast_simulator import AWESimulator
from .metrics import ear_objective, energy_augmentation_ratio, time_average, waypoint_passes
from .plant import awe_plant
from .polar import ParametricPolar, TabulatedPolar
from .pursuit import PurePursuit

__all__ = ["AWECase", "build_awe_case", "figure_eight_path", "ellipse_path", "lap_metrics",
           "LapMetrics", "run_awe", "awe_objective", "physical_constraints", "trust_region",
           "path_mean", "check_speed_floor", "performance_index",
           "predicted_performance_index"]

V_INDEX, PSI_INDEX = 2, 3


def figure_eight_path(width: float = 50.0, height: float = 15.0) -> LissajousPath:
    """docs/model.md's figure-8: ``[W/2 cos((2 phi + 3/2) pi), H/2 sin(2 (2 phi + 3/2) pi)]``.

    Identical to ``[W/2 sin(2 pi phi), -H/2 sin(4 pi phi)]``: p(0) = p(0.5) = (0, 0) is the
    crossing, p(0.25) = (W/2, 0), p(0.75) = (-W/2, 0). Eq. (28) as printed traces an ellipse;
    the text and Fig. 8 say figure-8, so y runs at twice the x frequency.

    Parameters
    ----------
    width, height : float
        Overall width W and height H of the path (m, Table I: 50 m and 15 m).

    Returns
    -------
    LissajousPath
        Positions ``(r_x, r_y)`` (m) against the path variable phi in [0, 1).
    """
    return LissajousPath((width / 2, height / 2), (1, 2), (0.0, math.pi))


def ellipse_path(width: float = 50.0, height: float = 15.0) -> LissajousPath:
    """Eq. (28) as printed: ``[W/2 cos((2 phi + 3/2) pi), H/2 sin((2 phi + 3/2) pi)]``.

    Parameters
    ----------
    width, height : float
        Overall width W and height H of the path (m, Table I: 50 m and 15 m).

    Returns
    -------
    LissajousPath
        Positions ``(r_x, r_y)`` (m) against the path variable phi in [0, 1); p(0) is the
        bottom of the ellipse, (0, -H/2).
    """
    return LissajousPath((width / 2, height / 2), (1, 1), (0.0, -math.pi / 2))


@dataclass
class AWECase:
    """Everything needed to run the AWE case; build it with :func:`build_awe_case`.

    Attributes
    ----------
    params : AWEParameters
        The parameters it was built from.
    polar : ParametricPolar or TabulatedPolar
        The velocity polar V_ss (Fig. 5).
    path : Path
        The nominal path (figure-8, or eq. (28) as printed), in m.
    pursuit : PurePursuit
        The feedback (Section III.B).
    ilc : FlexibleTimeILC
        The updater: plant of eq. (27) and the LP (29)-(32).
    simulator : AWESimulator
        The closed loop, on the compiled kernel unless built with ``compiled=False``.
    initial_reference : Reference
        Lap 1's reference: the nominal path and the plain-pursuit feedforward ``u_ff^0``.
    initial_state : ndarray, shape (4,)
        Start state ``[r_x, r_y, v, psi]`` (m, m, m/s, rad): at p(0) (the figure-8's
        crossing), heading along the path's tangent, at the polar's speed for that heading.
    waypoint_centers : ndarray, shape (n_w, 2)
        The nominal path at the waypoints S_w (m); the boxes of eq. (30) sit around them.
    final_heading : float
        Nominal path's tangent heading at s = 1 (rad), unwrapped along the lap from s = 0:
        the centre of the final-heading window of eq. (32).
    """

    params: AWEParameters
    polar: ParametricPolar | TabulatedPolar
    path: Path
    pursuit: PurePursuit
    ilc: FlexibleTimeILC
    simulator: AWESimulator
    initial_reference: Reference
    initial_state: NDArray[np.float64]
    waypoint_centers: NDArray[np.float64]
    final_heading: float

    @property
    def plant(self):
        """The plant of eq. (27) (the ILC's)."""
        return self.ilc.plant


def awe_objective(params: AWEParameters):
    """The LP objective of ``params.objective``.

    Parameters
    ----------
    params : AWEParameters
        ``objective``: 'speed_sum' (eq. 29: ``Psi_v`` sums dv over the path steps, maximised),
        'lap_time' (minimised) or 'ear' (eq. 34 with ``wind_mps``, maximised).

    Returns
    -------
    LinearObjective, LapTimeObjective or TimeAverageObjective
    """
    if params.objective == "lap_time":
        return LapTimeObjective()
    if params.objective == "ear":
        return ear_objective(params.wind_mps, V_INDEX)
    weights = np.zeros(4)
    weights[V_INDEX] = 1.0  # Psi_v of eq. (29): sum of dv over the path steps
    return LinearObjective(weights, sense="maximize")


def physical_constraints(params: AWEParameters, path: Path) -> list:
    """The rows that keep a learned lap physical, from ``[constraints]`` (all off by default).

    * corridor: the signed distance from the nominal ``path`` (along its normal at the foot
      point) within ``+-corridor_m`` at the nodes in ``corridor_s`` (inside the LP narrowed by
      ``waypoint_margin_m``, by at most half, as the boxes are);
    * turn rate: eq. (27)'s commanded rate ``|u - psi| / tau_psi <= turn_rate_max_rad_s`` (in
      the LP less ``turn_rate_margin_rad_s``, by at most half) on
      the set-point as the lap flies it (NodeConstraint ``input_at='flown'``; the feedback
      is zero on the predicted path): with the default linear feedforward interpolation at
      every node, ``|(u_{q-1} + u_q) / 2 - psi_q|`` (``u_0`` at s = 0, ``u_{N-1}`` at s = 1),
      and at every step middle, ``|u_q - (psi_q + psi_{q+1}) / 2|``; with 'zoh' at both ends
      of each held step;
    * speed floor: ``v_q >= speed_min_mps`` at the nodes q = 1..N;
    * heading set-point rate: ``|u_{q+1} - u_q| <= heading_rate_max_deg_s * dt_q`` between
      consecutive step middles (InputRateConstraint; ``dt_q`` the time the lap flown spent
      between them), the rate an actuator's rate limiter lets the set-point move.

    Parameters
    ----------
    params : AWEParameters
        ``corridor_m``, ``corridor_s``, ``turn_rate_max_rad_s``, ``speed_min_mps`` (0: off),
        ``turn_rate_margin_rad_s``, ``tau_psi_s`` and ``heading_rate_max_deg_s`` (0: off).
    path : Path
        The nominal path.

    Returns
    -------
    list of Corridor, NodeConstraint and InputRateConstraint
    """
    rows: list = []
    if params.corridor_m > 0:
        # narrowed inside the LP by the boxes' margin, as they are (the LP puts the lap on
        # the corridor's edge and the flown lap misses the prediction by mm: 5.008 m flown
        # in a 5 m corridor without it), by at most half the corridor
        half_width = max(params.corridor_m - params.waypoint_margin_m, 0.5 * params.corridor_m)
        rows.append(Corridor(path, half_width, (0, 1), tuple(params.corridor_s),
                             name="corridor"))
    if params.turn_rate_max_rad_s > 0:
        k = 1.0 / params.tau_psi_s
        # narrowed inside the LP (turn_rate_margin_rad_s): the flown heading misses the
        # predicted one by up to ~0.9 deg on large steps, 0.15 rad/s of commanded rate
        cap = max(params.turn_rate_max_rad_s - params.turn_rate_margin_rad_s,
                  0.5 * params.turn_rate_max_rad_s)
        rows.append(NodeConstraint((0.0, 0.0, 0.0, -k), (k,), -cap, cap, name="turn rate",
                                   input_at="flown"))
    if params.speed_min_mps > 0:
        rows.append(NodeConstraint((0.0, 0.0, 1.0, 0.0), None, params.speed_min_mps,
                                   math.inf, name="speed floor"))
    if params.heading_rate_max_deg_s > 0:
        rows.append(InputRateConstraint(math.radians(params.heading_rate_max_deg_s), (0,),
                                        name="heading rate"))
    return rows


def build_awe_case(params: AWEParameters | None = None, *, compiled: bool = True,
                   settings: ILCSettings | None = None) -> AWECase:
    """Assemble the AWE case of Section III from ``params`` (Table I defaults).

    Parameters
    ----------
    params : AWEParameters, optional
        Defaults to ``AWEParameters()``: Table I and docs/model.md.
    compiled : bool
        Fly laps on the compiled kernel (default); False forces the pure-Python simulator.
    settings : ILCSettings, optional
        Settings of the ILC update. Defaults to ``ILCSettings(ds=params.ds)``; when given,
        its own ``ds`` is used and ``params.ds`` is ignored.

    Returns
    -------
    AWECase
        Ready for :func:`~flexilc.core.run_laps` (as :func:`run_awe` does).

    Raises
    ------
    ConfigurationError
        ``params.polar_csv`` cannot be read or is not a valid polar table, or the speed
        floor cannot be reached (:func:`check_speed_floor`).
    """
    params = params or AWEParameters()
    if params.polar_csv:
        polar = TabulatedPolar.from_csv(params.polar_csv)
    else:
        polar = ParametricPolar(params.vmax_mps, params.polar_a, params.polar_k)
    check_speed_floor(params, polar)
    plant = awe_plant(polar, params.tau_v_s, params.tau_psi_s)
    make_path = figure_eight_path if params.path_kind == "figure8" else ellipse_path
    path = make_path(params.width_m, params.height_m)
    pursuit = PurePursuit(params.lead)

    # headings unwrapped along the lap, so the final-heading window (eq. 32) sits on the
    # nominal tangent at s = 1 in the same branch as the lap's own heading
    tangent = np.unwrap(path.tangent_heading(np.linspace(0.0, 1.0, 2001)))
    psi0, psi_end = float(tangent[0]), float(tangent[-1])
    centers = path.evaluate(np.asarray(params.waypoints))
    tol = (max(params.tol_x_m - params.waypoint_margin_m, 0.0),
           max(params.tol_y_m - params.waypoint_margin_m, 0.0))
    constraints = [waypoint_box(s, c, tol, (0, 1), name=f"waypoint s={s:g}")
                   for s, c in zip(params.waypoints, centers, strict=True)]
    # the window narrowed by the margin inside the LP, as the boxes are (the prediction
    # misses by a fraction of a degree; the lap is checked against the full window)
    heading_tol = math.radians(params.final_heading_tol_deg - params.final_heading_margin_deg)
    constraints.append(terminal_window(PSI_INDEX, psi_end - heading_tol, psi_end + heading_tol,
                                       name="final heading"))
    constraints += physical_constraints(params, path)
    problem = EconomicProblem(awe_objective(params), constraints,
                              du_limit=math.radians(params.du_lim_deg),
                              feedforward_change_limit=(math.radians(params.ff_change_lim_deg)
                                                        if params.ff_change_lim_deg > 0
                                                        else None),
                              region_slack_penalty=params.box_slack_penalty)
    settings = settings or ILCSettings(ds=params.ds)
    ilc = FlexibleTimeILC(plant, problem, settings, feedback=pursuit.feedback,
                          step_rule=trust_region(params),
                          actuator=model_actuator(params, settings))
    simulator = AWESimulator(plant, pursuit, polar, params.tau_v_s, params.tau_psi_s,
                             compiled=compiled, dt=params.dt_s,
                             max_lap_time=params.max_lap_time_s,
                             max_path_distance=params.max_path_distance_m)
    reference = Reference(path, ilc.initial_feedforward(pursuit.initial_feedforward(path)))
    p0 = path.evaluate(0.0)
    initial_state = np.array([p0[0], p0[1], float(polar.speed(psi0)), psi0])
    return AWECase(params, polar, path, pursuit, ilc, simulator, reference, initial_state,
                   centers, psi_end)


def model_actuator(params: AWEParameters, settings: ILCSettings) -> ActuatorLimits | None:
    """The heading actuator the inner iterations' model flies (None without one).

    Parameters
    ----------
    params : AWEParameters
        ``model_heading_rate_max_deg_s`` and ``model_heading_saturation_deg`` (0: no bound).
    settings : ILCSettings
        Its ``inner_iterations`` must be at least 1 for the model to be used.

    Returns
    -------
    ActuatorLimits or None

    Raises
    ------
    ConfigurationError
        An actuator is given without inner iterations (it would have no effect).
    """
    rate, sat = params.model_heading_rate_max_deg_s, params.model_heading_saturation_deg
    if not (rate or sat):
        return None
    if settings.inner_iterations < 1:
        raise ConfigurationError(
            f"ilc.model_heading_rate_max_deg_s={rate:g} / ilc.model_heading_saturation_deg="
            f"{sat:g} need ilc.inner_iterations >= 1 (only the inner iterations' model "
            f"flies the actuator), got {settings.inner_iterations}")
    return ActuatorLimits([math.radians(rate) or math.inf], [math.radians(sat) or math.inf],
                          [PSI_INDEX])


def trust_region(params: AWEParameters) -> TrustRegion | None:
    """The step rule of ``params`` (None for the paper's fixed ``du_lim_deg``).

    Parameters
    ----------
    params : AWEParameters
        ``step_rule`` and the ``step_*`` fields, in degrees relative to ``du_lim_deg``.

    Returns
    -------
    TrustRegion or None
    """
    if params.step_rule == "fixed":
        return None
    du = params.du_lim_deg
    # with an adaptive floor, step_du_min_deg is the floor while the model predicts well and
    # step_du_floor_deg the lowest the limit may go (scale_min)
    adaptive = params.step_du_floor_deg > 0
    return TrustRegion(scale_min=(params.step_du_floor_deg if adaptive
                                  else params.step_du_min_deg) / du,
                       scale_max=params.step_du_max_deg / du, scale_initial=1.0,
                       grow=params.step_grow, shrink=params.step_shrink,
                       position_tolerance=params.step_position_tol_m or math.inf,
                       shape="proximal" if params.step_rule == "proximal" else "box",
                       scale_floor=params.step_du_min_deg / du if adaptive else None,
                       floor_tolerance=params.step_floor_tol_m if adaptive else math.inf)


@dataclass(frozen=True)
class LapMetrics:
    """The per-lap numbers of ``laps.csv`` (see the README's output schema).

    The predicted performance index is NaN, ``lp_status`` is 'not solved' and ``update_ms``
    is NaN when the lap's update failed (``performance_index`` is then the lap's own,
    :func:`path_mean`).

    Attributes
    ----------
    lap : int
        Lap number, from 1.
    lap_time_s : float
        Time from the lap's start to its boundary sample at s >= 1 (s).
    mean_speed_mps : float
        Time average of the speed v over the lap (m/s).
    performance_index : float
        Mean of v over the N path steps (m/s): the LP's objective Psi_v x (eq. (29),
        Fig. 6) divided by N, the same measure for every method (:func:`performance_index`;
        for fixed-time ILC not its time-grid LP objective).
    ear : float
        Energy augmentation ratio of the lap (eq. (34), Fig. 7), dimensionless.
    max_waypoint_miss_m : float
        Largest closest approach to a waypoint centre (m, eq. (3)).
    final_heading_error_deg : float
        Heading at s = 1 minus the nominal path's tangent there (deg); eq. (32) keeps it
        within +-25 deg (Table I).
    lp_status : str
        HiGHS model status of the update from this lap, e.g. 'Optimal'.
    update_ms : float
        Wall time of the update that produced the next lap's reference (ms).
    waypoints_inside : int
        Number of waypoint boxes (Table I: +-0.25 m, without the LP's margin) the lap
        entered.
    predicted_performance_index : float
        The LP's prediction of the next lap's ``performance_index`` (m/s).
    max_path_distance_m : float
        Largest distance from the kite to its projection on the lap's reference path (m).
    final_heading_inside : bool
        The heading at s = 1 is within the final-heading window of eq. (32), ``+-
        final_heading_tol_deg`` around the nominal tangent (without the LP's margin).
    box_slack_m : float
        Largest slack the update's LP gave a waypoint box (m; 0 with hard boxes, NaN when
        the update failed): how far it let the predicted next lap miss a box.
    max_turn_rate_rad_s : float
        Largest commanded turn rate flown, ``max |u - psi| / tau_psi`` over the lap's
        samples (rad/s).
    max_nominal_offset_m : float
        Largest distance of the lap from the nominal path (m; the corridor's measure).
    du_limit_deg : float
        The input-change limit of the update from this lap (deg): ``du_lim_deg``, or the
        trust region's (``step_rule``).
    step_ratio : float
        The objective's improvement flown over the one predicted for this lap (NaN for
        lap 1; :func:`~flexilc.core.improvement_ratio`).
    parameterization : str
        How the next reference was parameterised ('previous', 'nominal', 'predicted'; ''
        if not updated): ``path_parameterization`` (a prediction that still folds after
        every halving of the step fails the update instead).
    fold_halvings : int
        How often the update halved its step because the prediction folded (0: none).
    max_box_scale : float
        Largest :func:`~flexilc.cases.awe.box_scale` of the lap's waypoint passes: how many
        times its box (Table I: +-0.25 m, without the LP's margin) the worst pass needed
        (<= 1: every box entered; 2: the worst on the edge of the box twice as large).
    tube_update : int
        1 when the next lap's reference is the tube solve's (``ilc.tube_radius_m``,
        :class:`~flexilc.core.TubeILC`), 0 when it is the LP's (before ``tube_start_lap``,
        without the tube, or the tube's fallback).
    path_respaced : int
        1 when the update moved the next reference's nodes along the path because its grid
        had become uneven (``ilc.path_respacing_ratio``, :attr:`ILCUpdate.respaced`), else 0.
    """

    lap: int
    lap_time_s: float
    mean_speed_mps: float
    performance_index: float
    ear: float
    max_waypoint_miss_m: float
    final_heading_error_deg: float
    lp_status: str
    update_ms: float
    waypoints_inside: int
    predicted_performance_index: float
    max_path_distance_m: float
    final_heading_inside: bool
    box_slack_m: float = 0.0
    max_turn_rate_rad_s: float = math.nan
    max_nominal_offset_m: float = math.nan
    du_limit_deg: float = math.nan
    step_ratio: float = math.nan
    parameterization: str = ""
    fold_halvings: int = 0
    max_box_scale: float = math.nan
    tube_update: int = 0
    path_respaced: int = 0


def check_speed_floor(params: AWEParameters,
                      polar: ParametricPolar | TabulatedPolar | None = None) -> None:
    """Refuse a speed floor the kite cannot reach: ``speed_min_mps`` at or above the polar's
    top speed.

    The speed v follows the polar's steady-state speed V_ss(psi) with a first-order lag
    (eq. 27), so it never rises above ``max_psi V_ss`` (from a start on the polar, as every
    lap of the case starts): a floor ``v_q >= speed_min_mps`` at or above it leaves every
    update's LP infeasible (found only after lap 1 otherwise).

    Parameters
    ----------
    params : AWEParameters
        Its ``speed_min_mps`` (0: no floor) and polar.
    polar : ParametricPolar or TabulatedPolar, optional
        The polar of ``params`` if already built (default: built from ``params``; a table
        is read from ``params.polar_csv``).

    Raises
    ------
    ConfigurationError
        ``speed_min_mps must be below the polar's top speed ...``, naming both speeds.
    """
    if not params.speed_min_mps > 0:
        return
    if polar is None:
        polar = (TabulatedPolar.from_csv(params.polar_csv) if params.polar_csv else
                 ParametricPolar(params.vmax_mps, params.polar_a, params.polar_k))
    top = polar.top_speed()
    if params.speed_min_mps >= top:
        which = (f"the table {params.polar_csv}" if params.polar_csv else
                 f"vmax_mps = {params.vmax_mps:g}, polar_a = {params.polar_a:g}, polar_k = "
                 f"{params.polar_k:g}")
        raise ConfigurationError(
            f"speed_min_mps = {params.speed_min_mps:g} m/s must be below the polar's top "
            f"speed, {top:.4g} m/s (the largest steady-state speed V_ss over all headings, "
            f"{which}): the kite never flies faster, so no lap can keep the floor")


def path_mean(path_position: NDArray[np.float64], values: NDArray[np.float64],
              n_steps: int) -> float:
    """Mean of a lap's ``values`` at the path nodes s_q = q / N, q = 1..N (eq. 29's sum / N).

    Each node is read where the lap first reaches it, linearly between the two samples
    about that crossing: for a lap that moves forward along the path this is the ILC
    update's re-parameterisation (:func:`~flexilc.core.reparameterize`) exactly; a lap that
    steps back somewhere (ds/dt <= 0, whose update fails) still has one value a node.
    Nodes beyond the lap's last sample take its last value.

    Parameters
    ----------
    path_position : ndarray, shape (M,)
        Path position s of each sample (any order the lap flew them in).
    values : ndarray, shape (M,)
        The samples, e.g. the speed v.
    n_steps : int
        Path steps N.

    Returns
    -------
    float
    """
    s = np.asarray(path_position, dtype=float)
    v = np.asarray(values, dtype=float)
    nodes = np.arange(1, n_steps + 1) / n_steps
    reached = np.maximum.accumulate(s)
    j = np.clip(np.searchsorted(reached, nodes, side="left"), 1, len(s) - 1)
    s0, s1 = s[j - 1], s[j]
    # (s0 < node <= s1 at a first crossing; past the last sample w > 1 is held at 1)
    w = np.clip((nodes - s0) / np.where(s1 > s0, s1 - s0, 1.0), 0.0, 1.0)
    return float(np.mean((1.0 - w) * v[j - 1] + w * v[j]))


def performance_index(case: AWECase, lap: LapResult) -> float:
    """Mean of v over the N path steps (m/s; eq. 29's sum / N), the same measure for every
    method, whatever its LP optimises.

    From the update's lap on the path grid when the update put the lap there (flexible
    time, feedback only: ``state_nominal`` at s_1 .. s_N); otherwise from the lap flown,
    :func:`path_mean`: for a failed update, and for fixed-time ILC, whose update holds the
    lap on its *time* grid (the mean of v at N equal times, 8.4416 on lap 1 against this
    8.3890). A fixed-time lap after lap 1 flies a path parameterised by time, so its samples
    are tracked along the nominal path first (:func:`~flexilc.core.track_path_positions`).

    Parameters
    ----------
    case : AWECase
        The case (its nominal path and its N).
    lap : LapResult
        The lap and its update (None if it failed).

    Returns
    -------
    float
    """
    upd, tr = lap.update, lap.trajectory
    if upd is not None and upd.parameterization != "time":
        return float(np.mean(upd.state_nominal[1:, V_INDEX]))
    s = tr.path_position
    if isinstance(lap.reference, TimeReference):
        s = track_path_positions(case.path, tr.state[:, :2], float(s[0]))
    return path_mean(s, tr.state[:, V_INDEX], case.ilc.settings.n_steps)


def predicted_performance_index(case: AWECase, lap: LapResult) -> float:
    """The update's prediction of the next lap's :func:`performance_index` (m/s; NaN when
    the update failed).

    The mean of the predicted v over the path grid; for fixed-time ILC, whose prediction
    is on its time grid, the predicted states are tracked along the nominal path and read
    at its nodes as :func:`path_mean` reads a lap (linear between time nodes 1/N of the lap
    apart: on the default case the same reading of the lap flown differs from its
    :func:`performance_index` by under 1e-3 m/s).

    Parameters
    ----------
    case : AWECase
        The case (its nominal path and its N).
    lap : LapResult
        The lap and its update.

    Returns
    -------
    float
    """
    upd = lap.update
    if upd is None:
        return float("nan")
    predicted = upd.state_nominal + upd.lp.dx
    if upd.parameterization != "time":
        return float(np.mean(predicted[1:, V_INDEX]))
    s = track_path_positions(case.path, predicted[:, :2], float(lap.trajectory.path_position[0]))
    return path_mean(s, predicted[:, V_INDEX], case.ilc.settings.n_steps)


def lap_metrics(case: AWECase, lap: LapResult) -> LapMetrics:
    """Metrics of one lap of the AWE case.

    Time averages (speed, EAR) run over the lap proper plus its boundary sample at s >= 1,
    not the lead-in row of continuous operation.

    Parameters
    ----------
    case : AWECase
        The case the lap was flown in (waypoints, tolerances, wind, nominal final heading).
    lap : LapResult
        The lap, with its update (None if the update failed).

    Returns
    -------
    LapMetrics
        One row of ``laps.csv``.
    """
    tr = lap.trajectory
    rows = slice(tr.n_lead_in, None)  # the lap proper plus its boundary sample
    t, v = tr.time[rows], tr.state[rows, V_INDEX]
    passes = waypoint_passes(tr.state[:, :2], tr.path_position, case.params.waypoints,
                             case.waypoint_centers, (case.params.tol_x_m, case.params.tol_y_m))
    s = tr.path_position
    psi_end = float(np.interp(1.0, s, tr.state[:, PSI_INDEX]))
    heading_error_deg = math.degrees(psi_end - case.final_heading)
    path_points = lap.reference.path.evaluate(s[rows])
    upd = lap.update
    return LapMetrics(
        lap=lap.index,
        lap_time_s=tr.lap_time,
        mean_speed_mps=time_average(t, v),
        performance_index=performance_index(case, lap),
        ear=energy_augmentation_ratio(t, v, case.params.wind_mps),
        max_waypoint_miss_m=max(p.miss_m for p in passes),
        final_heading_error_deg=heading_error_deg,
        lp_status=upd.lp.status if upd else "not solved",
        update_ms=upd.total_ms if upd else float("nan"),
        waypoints_inside=sum(p.inside_box for p in passes),
        predicted_performance_index=predicted_performance_index(case, lap),
        max_path_distance_m=float(np.max(np.linalg.norm(tr.state[rows, :2] - path_points,
                                                        axis=1))),
        final_heading_inside=bool(abs(heading_error_deg) <= case.params.final_heading_tol_deg),
        box_slack_m=_box_slack(upd.lp) if upd else float("nan"),
        max_turn_rate_rad_s=float(np.max(np.abs(tr.input[rows, 0] - tr.state[rows, PSI_INDEX]))
                                  / case.params.tau_psi_s),
        # tracked along the nominal path from s = 0; the lap's path positions on its
        # reference are the guesses (flexible time: close; fixed time: tracked sample by
        # sample, the reference being parameterised by time)
        max_nominal_offset_m=max_distance_from_path(case.path, tr.state[rows, :2], 0.0,
                                                    s[rows]),
        du_limit_deg=math.degrees(float(upd.du_limit[0])) if upd else float("nan"),
        step_ratio=upd.step_ratio if upd else float("nan"),
        parameterization=upd.parameterization if upd else "",
        fold_halvings=upd.fold_halvings if upd else 0,
        max_box_scale=max(p.box_scale for p in passes),
        tube_update=int(bool(upd is not None and upd.tube is not None and upd.tube.used)),
        path_respaced=int(bool(upd is not None and upd.respaced)),
    )


def _box_slack(lp) -> float:
    """Largest slack of a waypoint-box row (x or y) of an LP result."""
    if lp.row_slack.size == 0:
        return 0.0
    boxes = [r for r, name in enumerate(lp.row_names) if name.startswith("waypoint")]
    return float(lp.row_slack[boxes].max()) if boxes else 0.0


def run_awe(params: AWEParameters | None = None, laps: int = 25, mode: str = "discrete",
            on_lap: Callable[[LapResult], None] | None = None, *,
            compiled: bool = True) -> tuple[AWECase, RunResult]:
    """Build the AWE case and run ``laps`` iterations of flexible-time ILC.

    Parameters
    ----------
    params : AWEParameters, optional
        Defaults to ``AWEParameters()``: Table I and docs/model.md.
    laps : int
        Number of laps (iterations) to fly, at least 1.
    mode : {'discrete', 'continuous'}
        'discrete': every lap starts from ``case.initial_state``; 'continuous': a lap
        starts where the last one ended.
    on_lap : callable, optional
        Called with each :class:`~flexilc.core.LapResult` as soon as it is complete.
    compiled : bool
        Fly laps on the compiled kernel (default); False forces the pure-Python simulator.

    Returns
    -------
    case : AWECase
        The case that was run.
    result : RunResult
        Every lap flown. A lost path or infeasible LP stops the run early without raising:
        see ``result.error``.
    """
    case = build_awe_case(params, compiled=compiled)
    result = run_laps(case.simulator, case.ilc, case.initial_reference, case.initial_state,
                      laps, mode, on_lap)
    return case, result
