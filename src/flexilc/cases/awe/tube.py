"""The kite's maps for the tube-OCP update (:class:`~flexilc.core.TubeILC`, issue 9).

:func:`awe_tube_maps` gives the core's update the AWE case's best-lap problem
(:func:`~flexilc.cases.awe.optimal_model.awe_optimal_problem`, with the model's known heading
actuator as its turn-rate cap and set-point rate row), a flown lap as a guess (its turn
rates from eq. 27), a solution as its dense lap and as the next reference (a spline through
its positions, its heading set-points as the feedforward: what ``flexilc optimum`` flies in
its replay), and the corridor about the nominal path as bands linearised at the centre's
feet. The dense lap and the replay's reference are also ``flexilc optimum``'s.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import replace

import numpy as np

from flexilc.core import (
    BoundaryBox,
    Feedforward,
    NodeBand,
    OptimalLapResult,
    Reference,
    SplinePath,
    TubeMaps,
    path_position,
    phase_intervals,
    rk4_rollout,
    track_path_positions,
)

from .optimal_model import (
    DegenerateOptimumWarning,
    awe_optimal_problem,
    heading_setpoints,
    lap_guess,
)

__all__ = ["numpy_turn_rate_dynamics", "dense_lap", "replay_reference", "tube_plan",
           "corridor_bands",
           "awe_tube_maps", "DENSE_STEPS", "REPLAY_KNOTS", "REPLAY_FF_STEPS"]

DENSE_STEPS = 10  # RK4 steps per interval of the dense rollout (replay, figure, checks)
REPLAY_KNOTS = 1000  # knots of the replay's reference spline
REPLAY_FF_STEPS = 2000  # path steps of the replay's feedforward


def numpy_turn_rate_dynamics(case):
    """Eq. (27) with the turn rate as input, on numpy (the checks' independent model).

    Parameters
    ----------
    case : AWECase
        The case (polar, tau_v).

    Returns
    -------
    callable
        ``f(x, omega) -> x_dot``.
    """
    polar, tau_v = case.polar, case.params.tau_v_s

    def f(x, omega):
        v, psi = x[2], x[3]
        return np.array([v * math.cos(psi), v * math.sin(psi),
                         (float(polar.speed(psi)) - v) / tau_v, float(omega[0])])

    return f


def dense_lap(case, solution: OptimalLapResult, steps: int = DENSE_STEPS):
    """An optimal lap at ``steps`` RK4 steps an interval, with its path position.

    Parameters
    ----------
    case : AWECase
        The case.
    solution : OptimalLapResult
        The lap (controls are turn rates).
    steps : int
        RK4 steps per interval.

    Returns
    -------
    t, X, u, s : ndarray
        Times, states, heading set-points ``psi + tau_psi omega`` and the path position:
        arc length within each phase scaled onto ``[S_{j-1}, S_j]`` (the waypoints).
    """
    t, X, _ = rk4_rollout(numpy_turn_rate_dynamics(case), solution.state[0], solution.control,
                          np.diff(solution.time), steps)
    omega = np.append(np.repeat(solution.control[:, 0], steps), solution.control[-1, 0])
    u = heading_setpoints(X, omega, case.params.tau_psi_s)
    # path position: arc length within each phase, scaled onto [s_{j-1}, s_j]
    step = np.linalg.norm(np.diff(X[:, :2], axis=0), axis=1)
    ends = np.concatenate([[0], np.cumsum(phase_intervals(solution)) * steps])
    marks = np.concatenate([[0.0], np.asarray(case.params.waypoints, float)])
    s = np.empty(len(t))
    for j in range(len(ends) - 1):
        a, b = int(ends[j]), int(ends[j + 1])
        arc = np.concatenate([[0.0], np.cumsum(step[a:b])])
        s[a:b + 1] = marks[j] + (marks[j + 1] - marks[j]) * arc / max(arc[-1], 1e-12)
    return t, X, u, s


def replay_reference(case, solution: OptimalLapResult, ff_steps: int = REPLAY_FF_STEPS,
                     knots: int = REPLAY_KNOTS, start=None) -> Reference:
    """The reference that flies an optimal lap: a spline through its positions against
    their path position (:func:`dense_lap`), closed up to the lap's end-to-start gap
    (:class:`~flexilc.core.SplinePath` drift), and the heading set-point on ``ff_steps``
    path steps as the feedforward.

    Parameters
    ----------
    case : AWECase
        The case.
    solution : OptimalLapResult
        The lap.
    ff_steps : int
        Path steps of the feedforward (cell middles, linear interpolation).
    knots : int
        Knots of the path spline.
    start : array_like, shape (4,), optional
        Where the lap flown with it will start (continuous operation: where the last one
        ended). The path's s = 0 is then moved, along the periodic lap, to that start's
        projection, so that the lap flown covers s in [0, 1] (a periodic lap's own start
        need not be where the kite is). None: s = 0 at the lap's start.

    Returns
    -------
    Reference
    """
    t, X, u, s = dense_lap(case, solution)
    grid = np.arange(knots) / knots
    ds = 1.0 / ff_steps
    middles = ds / 2 + ds * np.arange(ff_steps)
    offset = X[-1] - X[0]
    shift = _start_shift(s, X, grid, start)
    # one lap either side (a periodic lap continues by its offset: 2 pi in psi on an ellipse)
    s_ext = np.concatenate([s[:-1] - 1.0, s, s[1:] + 1.0])
    X_ext = np.vstack([X[:-1] - offset, X, X[1:] + offset])
    u_ext = np.concatenate([u[:-1] - offset[3], u, u[1:] + offset[3]])
    points = np.column_stack([np.interp(grid + shift, s_ext, X_ext[:, i]) for i in (0, 1)])
    path = SplinePath(points, drift=offset[:2])
    return Reference(path, Feedforward(np.interp(middles + shift, s_ext, u_ext), ds / 2, ds))


def _start_shift(s, X, grid, start) -> float:
    """Path position of ``start`` on the spline through a dense lap (0 without a start)."""
    if start is None:
        return 0.0
    plain = SplinePath(np.column_stack([np.interp(grid, s, X[:, i]) for i in (0, 1)]),
                       drift=X[-1, :2] - X[0, :2])
    return float(path_position(plain, np.asarray(start, float)[:2], 0.0, window=0.05))


def tube_plan(case, solution: OptimalLapResult, start=None):
    """:func:`dense_lap` with its path position on the reference :func:`replay_reference`
    makes for ``start`` (``s`` less that reference's shift of s = 0).

    Parameters
    ----------
    case : AWECase
        The case.
    solution : OptimalLapResult
        The lap.
    start : array_like, optional
        As for :func:`replay_reference`.

    Returns
    -------
    t, X, u, s : ndarray
    """
    t, X, u, s = dense_lap(case, solution)
    return t, X, u, s - _start_shift(s, X, np.arange(REPLAY_KNOTS) / REPLAY_KNOTS, start)


def corridor_bands(case, centre, half_width: float) -> tuple[NodeBand, ...]:
    """The corridor about the nominal path, linearised at the feet of a tube's centre.

    Node k stays within ``half_width`` of the nominal path along the path's normal n_k at
    the foot p_k of the centre's node (tracked along the path from s = 0): the exact
    corridor to second order in the tube radius over the path's radius of curvature, with
    no path position to solve for.

    Parameters
    ----------
    case : AWECase
        The case (its nominal path).
    centre : ndarray, shape (K + 1, 2)
        The tube's centre positions.
    half_width : float
        The corridor's half-width d (m), positive.

    Returns
    -------
    tuple of NodeBand
    """
    sigma = track_path_positions(case.path, centre, 0.0, window=0.05)
    foot, tangent = case.path.evaluate(sigma), case.path.evaluate(sigma, 1)
    tangent = tangent / np.linalg.norm(tangent, axis=1)[:, None]
    normal = np.column_stack([-tangent[:, 1], tangent[:, 0]])
    return (NodeBand(foot, normal, half_width, (0, 1), "corridor"),)


def awe_tube_maps(case, mode: str = "continuous", objective: str = "ear",
                  n_intervals: int = 200, corridor_m: float = 0.0) -> TubeMaps:
    """The kite's :class:`~flexilc.core.TubeMaps` (module docstring).

    The problem is :func:`~flexilc.cases.awe.optimal_model.awe_optimal_problem` of the
    case's own constraints, its boxes shrunk by ``waypoint_margin_m`` as the LP's are, with
    the model's known heading actuator
    (``model_heading_saturation_deg``: the turn-rate cap ``|u - psi| / tau_psi``;
    ``model_heading_rate_max_deg_s``: the set-point rate row) where the case has one.

    Parameters
    ----------
    case : AWECase
        The case.
    mode : {'continuous', 'discrete'}
        A periodic lap, or one from the case's start state.
    objective : {'ear', 'lap_time', 'speed_sum'}
        What the tube's lap optimises (``ilc.objective``).
    n_intervals : int
        Intervals of the lap (at least 8).
    corridor_m : float
        Half-width of the corridor about the nominal path (m), 0 for none.

    Returns
    -------
    TubeMaps
    """
    p = case.params
    caps = {}
    if p.model_heading_saturation_deg > 0:
        cap = math.radians(p.model_heading_saturation_deg) / p.tau_psi_s
        caps["turn_rate_max_rad_s"] = (min(cap, p.turn_rate_max_rad_s)
                                       if p.turn_rate_max_rad_s > 0 else cap)
    if p.model_heading_rate_max_deg_s > 0:
        rate = p.model_heading_rate_max_deg_s
        caps["heading_rate_max_deg_s"] = (min(rate, p.heading_rate_max_deg_s)
                                          if p.heading_rate_max_deg_s > 0 else rate)
    modelled = replace(case, params=replace(p, **caps)) if caps else case
    with warnings.catch_warnings():  # the tube bounds the lap (and the corridor, if any)
        warnings.simplefilter("ignore", DegenerateOptimumWarning)
        problem = awe_optimal_problem(modelled, mode, objective, n_intervals)
    margin = p.waypoint_margin_m  # the flight scatters about the plan, as the LP's lap does
    problem = replace(problem, boundaries=tuple(
        BoundaryBox(b.states, tuple(np.add(b.lower, margin)),
                    tuple(np.subtract(b.upper, margin)), b.name) for b in problem.boundaries))

    def guess(problem, t, X, u, marks):
        return lap_guess(problem, case, t, X, u, marks)

    def bands(centre):
        return corridor_bands(case, centre, corridor_m)

    return TubeMaps(problem=problem, guess=guess,
                    plan=lambda sol, start: tube_plan(case, sol, start),
                    reference=lambda sol, steps, start: replay_reference(case, sol, steps,
                                                                         start=start),
                    bands=bands if corridor_m > 0 else None)
