"""The AWE case as an optimal-lap problem (issue 10): eq. (27) and the polar in CasADi.

The problem itself (phases, boxes, periodicity, corridor, objectives) is the core's
:class:`~flexilc.core.OptimalLapProblem`; this module gives it the kite: the dynamics of
eq. (27) with the configured polar (parametric, or a table as a CasADi B-spline), the
waypoint boxes (the full +-tol boxes, not shrunk by the LP's margin), the final-heading
window (discrete operation) or the periodicity (continuous), the turn-rate cap
``|u - psi| / tau_psi <= omega_max``, the heading set-point's rate limit
(``constraints.heading_rate_max_deg_s``), the speed floor, the corridor and the objective.
casadi is imported lazily (:func:`~flexilc.core.require_casadi`).
"""

from __future__ import annotations

import math
import warnings

import numpy as np

from flexilc.core import (
    BoundaryBox,
    ConfigurationError,
    NominalPath,
    OptimalLapProblem,
    OptimalNodeConstraint,
    OptimalRateConstraint,
    casadi_path,
    guess_from_trajectory,
    require_casadi,
)

from .polar import ParametricPolar, TabulatedPolar

__all__ = ["casadi_polar", "awe_casadi_dynamics", "awe_turn_rate_dynamics",
           "heading_setpoints", "lap_guess", "par_integrand", "awe_optimal_problem",
           "DegenerateOptimumWarning", "MIN_INTERVALS"]

V_INDEX, PSI_INDEX = 2, 3
MIN_INTERVALS = 8
"""The fewest intervals an optimal lap is solved on (``flexilc optimum --intervals``,
``flexilc compare --bound-grid``): at least one per waypoint leg, with room to turn."""
# Weight of the turn-rate regulariser (OptimalLapProblem.control_weight): without a cap the
# best lap turns within an interval at up to ~100 rad/s, and the NLP with a corridor became
# ill-conditioned (IPOPT failed after 150 s at N = 400 with a 5 m corridor); 1e-5 times the
# mean square turn rate costs the EAR less than 1e-3 (docs/optimum.md) and that solve
# succeeds in 13 s. The EAR reported is the lap's own, without the regulariser.
CONTROL_WEIGHT = 1e-5


class DegenerateOptimumWarning(UserWarning):
    """The optimal lap is not well posed as configured (a turn-rate cap without a corridor)."""


def casadi_polar(polar: ParametricPolar | TabulatedPolar):
    """``V_ss(psi)`` (Fig. 5) as a CasADi function of the heading.

    Parameters
    ----------
    polar : ParametricPolar or TabulatedPolar
        The parametric polar is written exactly; a table is a periodic cubic B-spline
        through its resampled spline (every 0.25 deg), evaluated at ``psi mod 2 pi``.

    Returns
    -------
    casadi.Function
        ``psi -> V_ss`` (m/s).
    """
    ca = require_casadi()
    psi = ca.SX.sym("psi")
    if isinstance(polar, ParametricPolar):
        sn = ca.sin(psi)
        speed = polar.vmax * (1 - polar.a * sn ** 2) * (1 - polar.k * (1 + sn) / 2)
        return ca.Function("polar", [psi], [speed])
    grid = np.linspace(-0.25 * np.pi, 2.25 * np.pi, 1801)
    table = ca.interpolant("polar_table", "bspline", [grid], polar.speed(grid))
    psi = ca.MX.sym("psi")  # an interpolant takes MX
    wrapped = psi - 2 * np.pi * ca.floor(psi / (2 * np.pi))  # floor's slope is zero
    return ca.Function("polar", [psi], [table(wrapped)])


def awe_casadi_dynamics(polar: ParametricPolar | TabulatedPolar, tau_v: float = 1.0,
                        tau_psi: float = 0.1):
    """Eq. (27) as a CasADi function ``f(x, u) -> x_dot``.

    Parameters
    ----------
    polar : ParametricPolar or TabulatedPolar
        The velocity polar V_ss.
    tau_v, tau_psi : float
        Time constants (s, Table I: 1 s and 0.1 s).

    Returns
    -------
    casadi.Function
        ``(x[4], u[1]) -> x_dot[4]`` with ``x = [r_x, r_y, v, psi]``, ``u`` the heading
        set-point (rad).
    """
    ca = require_casadi()
    x, u = ca.MX.sym("x", 4), ca.MX.sym("u", 1)
    v, psi = x[2], x[3]
    vss = casadi_polar(polar)(psi)
    xdot = ca.vertcat(v * ca.cos(psi), v * ca.sin(psi), (vss - v) / tau_v, (u[0] - psi) / tau_psi)
    return ca.Function("awe_dynamics", [x, u], [xdot])


def awe_turn_rate_dynamics(polar: ParametricPolar | TabulatedPolar, tau_v: float = 1.0,
                           tau_psi: float = 0.1):
    """Eq. (27) with the heading set-point written as ``u = psi + tau_psi omega``.

    The optimal lap's control is the turn rate ``omega = (u - psi) / tau_psi`` (held over each
    interval), so ``psi' = omega``: the set-point ``u(t) = psi(t) + tau_psi omega`` is an input
    of eq. (27) like any other, the turn-rate cap ``|u - psi| / tau_psi <= omega_max`` is a
    bound on the control that holds at every instant, and the turns a cap allows are
    represented exactly (a held set-point would turn at the cap only at an interval's start
    and slower after it, a bound that is conservative by O(interval / tau_psi)).

    Parameters
    ----------
    polar : ParametricPolar or TabulatedPolar
        The velocity polar V_ss.
    tau_v, tau_psi : float
        Time constants (s); ``tau_psi`` only enters the set-point, not the dynamics.

    Returns
    -------
    casadi.Function
        ``(x[4], omega[1]) -> x_dot[4]``.
    """
    ca = require_casadi()
    x, w = ca.MX.sym("x", 4), ca.MX.sym("omega", 1)
    v, psi = x[2], x[3]
    vss = casadi_polar(polar)(psi)
    xdot = ca.vertcat(v * ca.cos(psi), v * ca.sin(psi), (vss - v) / tau_v, w[0])
    return ca.Function("awe_turn_rate_dynamics", [x, w], [xdot])


def heading_setpoints(state, turn_rate, tau_psi: float):
    """The heading set-points ``u = psi + tau_psi omega`` of eq. (27) (rad).

    Parameters
    ----------
    state : array_like, shape (..., 4)
        States ``[r_x, r_y, v, psi]``.
    turn_rate : array_like, shape (...)
        The turn rate omega (rad/s) held at those states.
    tau_psi : float
        Heading time constant (s).

    Returns
    -------
    ndarray, shape (...)
    """
    return np.asarray(state, float)[..., PSI_INDEX] + tau_psi * np.asarray(turn_rate, float)


def par_integrand(wind: float):
    """PAR ``((v_w^2 + v^2) / v_w^2)^(3/2)`` of eq. (34) as ``L(x, u)``: its lap average is EAR.

    Parameters
    ----------
    wind : float
        Wind speed v_wind (m/s, Table I: 4 m/s).

    Returns
    -------
    casadi.Function
        ``(x[4], u[1]) -> PAR``.
    """
    ca = require_casadi()
    x, u = ca.MX.sym("x", 4), ca.MX.sym("u", 1)
    return ca.Function("par", [x, u], [((wind ** 2 + x[2] ** 2) / wind ** 2) ** 1.5])


def _speed_integrand():
    ca = require_casadi()
    x, u = ca.MX.sym("x", 4), ca.MX.sym("u", 1)
    return ca.Function("speed", [x, u], [x[2]])


def awe_optimal_problem(case, mode: str = "discrete", objective: str = "ear",
                        n_intervals: int = 200, substeps: int = 2) -> OptimalLapProblem:
    """The best-lap problem of an AWE case (module docstring; docs/optimum.md).

    Parameters
    ----------
    case : AWECase
        The case (plant, path, waypoints and boxes, constraints of its parameters).
    mode : {'discrete', 'continuous'}
        'discrete': from ``case.initial_state``, the end in the last box and the final
        heading within ``+-final_heading_tol_deg`` of the nominal tangent at s = 1.
        'continuous': a periodic lap (the heading periodic on the path's branch) starting
        and ending in the last box (the crossing).
    objective : {'ear', 'lap_time', 'speed_sum'}
        'ear' maximises the lap's EAR (eq. 34); 'lap_time' minimises the lap time;
        'speed_sum' maximises the mean speed over the nominal path position, the
        continuous form of eq. (29)'s sum over the path steps.
    n_intervals : int
        Intervals of the lap (split over the phases in proportion to their share of s).
    substeps : int
        RK4 steps per interval.

    Returns
    -------
    OptimalLapProblem

    Raises
    ------
    ConfigurationError
        A bad mode, objective or interval count.

    Warns
    -----
    DegenerateOptimumWarning
        A turn-rate cap (or a set-point rate limit) without a corridor while maximising
        EAR: the solve is degenerate (laps of over 60 s on long level legs far from the
        path).
    """
    if mode not in ("discrete", "continuous"):
        raise ConfigurationError(f"mode must be 'discrete' or 'continuous', got {mode!r}")
    if objective not in ("ear", "lap_time", "speed_sum"):
        raise ConfigurationError(f"objective must be 'ear', 'lap_time' or 'speed_sum', got "
                                 f"{objective!r}")
    if not (isinstance(n_intervals, int | np.integer) and n_intervals >= MIN_INTERVALS):
        raise ConfigurationError(f"the optimal lap needs at least {MIN_INTERVALS} intervals "
                                 f"(--intervals), got {n_intervals!r}")
    p = case.params
    waypoints = np.asarray(p.waypoints, float)
    if not math.isclose(waypoints[-1], 1.0):
        raise ConfigurationError(f"the optimal lap ends at the last waypoint, which must be "
                                 f"s = 1 (the crossing); got ilc.waypoints = {list(p.waypoints)}")
    shares = np.diff(np.concatenate([[0.0], waypoints]))
    intervals = np.maximum(1, np.round(n_intervals * shares).astype(int))
    boxes = [BoundaryBox((0, 1), (c[0] - p.tol_x_m, c[1] - p.tol_y_m),
                         (c[0] + p.tol_x_m, c[1] + p.tol_y_m), name=f"waypoint s={s:g}")
             for s, c in zip(waypoints, case.waypoint_centers, strict=True)]
    ca = require_casadi()
    x, u = ca.MX.sym("x", 4), ca.MX.sym("u", 1)
    node_constraints = []
    turn_limit = p.turn_rate_max_rad_s if p.turn_rate_max_rad_s > 0 else np.inf
    rate_rows = []
    if p.heading_rate_max_deg_s > 0:
        # the set-point u = psi + tau_psi omega moves at omega within an interval (psi' =
        # omega, omega held) and by tau_psi (omega_k+1 - omega_k) + h omega_k from one
        # interval start to the next: the control is bounded by the rate, and the step
        # between interval starts by a rate row (the LP's InputRateConstraint, in time)
        rate = math.radians(p.heading_rate_max_deg_s)
        turn_limit = min(turn_limit, rate)
        setpoint = ca.Function("heading_setpoint", [x, u],
                               [x[PSI_INDEX] + p.tau_psi_s * u[0]])
        rate_rows.append(OptimalRateConstraint(setpoint, rate, "heading set-point rate"))
    if np.isfinite(turn_limit) and p.corridor_m <= 0 and objective == "ear":
        warnings.warn("a turn-rate cap without a corridor makes the best-EAR lap degenerate: "
                      "it flies laps of over 60 s on long level legs far from the path; set "
                      "constraints.corridor_m (or objective lap_time)",
                      DegenerateOptimumWarning, stacklevel=2)
    if p.speed_min_mps > 0:
        speed = ca.Function("speed_floor", [x, u], [x[V_INDEX]])
        node_constraints.append(OptimalNodeConstraint(speed, p.speed_min_mps, np.inf,
                                                      "speed floor"))
    nominal = None
    if p.corridor_m > 0 or objective == "speed_sum":
        nominal = NominalPath(casadi_path(case.path), (0, 1), corridor=p.corridor_m,
                              corridor_s=tuple(p.corridor_s))
    psi0 = float(case.initial_state[PSI_INDEX])
    common = dict(dynamics=awe_turn_rate_dynamics(case.polar, p.tau_v_s, p.tau_psi_s),
                  input_bounds=(-turn_limit, turn_limit),
                  n_states=4, n_inputs=1, boundaries=boxes, boundary_positions=tuple(waypoints),
                  intervals=tuple(int(n) for n in intervals), node_constraints=node_constraints,
                  nominal=nominal, substeps=substeps,
                  control_weight=CONTROL_WEIGHT, rate_constraints=tuple(rate_rows))
    if objective == "ear":
        common.update(objective="time_average", integrand=par_integrand(p.wind_mps))
    elif objective == "speed_sum":
        common.update(objective="path_average", integrand=_speed_integrand())
    else:
        common.update(objective="lap_time")
    if mode == "discrete":
        tol = math.radians(p.final_heading_tol_deg)
        window = BoundaryBox((PSI_INDEX,), (case.final_heading - tol,),
                             (case.final_heading + tol,), name="final heading")
        return OptimalLapProblem(start_state=np.asarray(case.initial_state, float),
                                 terminal=(window,), **common)
    offset = np.zeros(4)
    offset[PSI_INDEX] = case.final_heading - psi0  # 0 on the figure-8, 2 pi on the ellipse
    return OptimalLapProblem(periodic_offset=offset, **common)


def lap_guess(problem: OptimalLapProblem, case, time_s, state, setpoint, path_position):
    """A guess for :func:`awe_optimal_problem` from a flown lap (its turn rates from eq. 27).

    Parameters
    ----------
    problem : OptimalLapProblem
        From :func:`awe_optimal_problem`.
    case : AWECase
        The case (its ``tau_psi``).
    time_s : array_like, shape (M,)
        Sample times (s).
    state : array_like, shape (M, 4)
        States ``[r_x, r_y, v, psi]``.
    setpoint : array_like, shape (M,) or (M, 1)
        Applied heading set-points u (rad).
    path_position : array_like, shape (M,)
        Path positions, increasing, reaching 1.

    Returns
    -------
    LapGuess
        The turn rate ``(u - psi) / tau_psi`` as the control.
    """
    X = np.asarray(state, float)
    u = np.asarray(setpoint, float).reshape(len(X))
    omega = (u - X[:, PSI_INDEX]) / case.params.tau_psi_s
    return guess_from_trajectory(problem, time_s, X, omega[:, None], path_position)
