"""Energy and waypoint metrics of the AWE case (eq. 34, eq. 3).

docs/model.md: the wind is perpendicular to the flight plane, so
``|v_wind - v|^2 = v_wind^2 + v^2``,

    PAR(t) = ((v_wind^2 + v(t)^2) / v_wind^2)^(3/2),     EAR = (1/T) int_lap PAR dt.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from flexilc.core import TimeAverageObjective

__all__ = [
    "ear_objective",
    "power_augmentation_ratio",
    "energy_augmentation_ratio",
    "time_average",
    "closest_approach",
    "passes_through_box",
    "box_scale",
    "WaypointPass",
    "waypoint_passes",
]


def power_augmentation_ratio(speed: ArrayLike, wind: float) -> NDArray[np.float64]:
    """Instantaneous PAR ``((v_w^2 + v^2) / v_w^2)^(3/2)`` (Fig. 9).

    ``|v_wind - v|^3 / |v_wind|^3`` of eq. (34)'s integrands with the wind perpendicular to
    the flight plane (docs/model.md), so ``|v_wind - v|^2 = v_wind^2 + v^2``.

    Parameters
    ----------
    speed : array_like
        Flight speed(s) v (m/s), any shape.
    wind : float
        Wind speed v_wind (m/s, Table I: 4 m/s), nonzero.

    Returns
    -------
    ndarray
        PAR (dimensionless, >= 1), the shape of ``speed``.
    """
    v = np.asarray(speed, dtype=float)
    return ((wind**2 + v**2) / wind**2) ** 1.5


def ear_objective(wind: float, speed_index: int = 2) -> TimeAverageObjective:
    """The lap's EAR (eq. 34) as an LP objective: the time average of PAR, maximised.

    ``EAR = int PAR(v) / sigma ds / int 1 / sigma ds`` (sigma = ds/dt, eq. 6), linearised
    about each lap by :class:`~flexilc.core.TimeAverageObjective`.

    Parameters
    ----------
    wind : float
        Wind speed v_wind (m/s, Table I: 4 m/s), nonzero.
    speed_index : int
        Index of the speed v in the state (2 for eq. (27)'s ``[r_x, r_y, v, psi]``).

    Returns
    -------
    TimeAverageObjective
        With ``dPAR/dv = 3 v / v_w^2 ((v_w^2 + v^2) / v_w^2)^(1/2)``.
    """
    w2 = float(wind) ** 2

    def par(x, u):
        v = x[:, speed_index]
        base = (w2 + v * v) / w2
        grad = np.zeros_like(x)
        grad[:, speed_index] = 3.0 * v / w2 * np.sqrt(base)
        return base**1.5, grad, np.zeros_like(u)

    return TimeAverageObjective(par, "maximize")


def time_average(time: ArrayLike, values: ArrayLike) -> float:
    """``(1/T) int values dt`` by the trapezoidal rule.

    Parameters
    ----------
    time : array_like, shape (n,)
        Increasing sample times (s), n >= 2; ``T = time[-1] - time[0]``.
    values : array_like, shape (n,)
        Samples at ``time`` (any unit).

    Returns
    -------
    float
        The time average, in the unit of ``values``.
    """
    t = np.asarray(time, dtype=float)
    y = np.asarray(values, dtype=float)
    return float(np.sum(0.5 * (y[1:] + y[:-1]) * np.diff(t)) / (t[-1] - t[0]))


def energy_augmentation_ratio(time: ArrayLike, speed: ArrayLike, wind: float) -> float:
    """EAR of eq. (34): the lap average of PAR (the wind is constant).

    With a constant wind the denominator of eq. (34) is ``T v_wind^3``, so
    ``EAR = (1/T) int PAR dt`` over the samples given.

    Parameters
    ----------
    time : array_like, shape (n,)
        Increasing sample times of the lap (s), n >= 2.
    speed : array_like, shape (n,)
        Flight speed v at ``time`` (m/s).
    wind : float
        Wind speed v_wind (m/s, Table I: 4 m/s).

    Returns
    -------
    float
        EAR (dimensionless, >= 1).
    """
    return time_average(time, power_augmentation_ratio(speed, wind))


def closest_approach(points: ArrayLike, target: ArrayLike) -> float:
    """Smallest distance from ``target`` to the polyline through ``points`` (eq. 3's min_t d).

    The samples are joined by straight segments, so a waypoint passed between two samples
    is measured on the segment, not at the nearer sample (up to half a step farther).

    Parameters
    ----------
    points : array_like, shape (n, d)
        Polyline vertices, e.g. positions ``(r_x, r_y)`` (m), n >= 1.
    target : array_like, shape (d,)
        The point, e.g. a waypoint centre (m).

    Returns
    -------
    float
        Distance (m, in the unit of the inputs).
    """
    P = np.asarray(points, dtype=float)
    c = np.asarray(target, dtype=float)
    if len(P) == 1:
        return float(np.linalg.norm(P[0] - c))
    a, d = P[:-1], np.diff(P, axis=0)
    dd = np.sum(d * d, axis=1)
    t = np.clip(np.sum((c - a) * d, axis=1) / np.where(dd > 0, dd, 1.0), 0.0, 1.0)
    return float(np.min(np.linalg.norm(a + t[:, None] * d - c, axis=1)))


def passes_through_box(points: ArrayLike, lower: ArrayLike, upper: ArrayLike) -> bool:
    """Whether the polyline through ``points`` enters the box ``[lower, upper]`` (Liang-Barsky).

    Each segment is clipped against the box, so a segment crossing a corner of the box
    counts even when neither end lies inside it.

    Parameters
    ----------
    points : array_like, shape (n, d)
        Polyline vertices, e.g. positions ``(r_x, r_y)`` (m), n >= 1.
    lower, upper : array_like, shape (d,)
        Opposite corners of the axis-aligned box (m), ``lower <= upper``; boundaries count
        as inside.

    Returns
    -------
    bool
        True if any vertex or any segment touches the box.
    """
    P = np.asarray(points, dtype=float)
    lo, hi = np.asarray(lower, dtype=float), np.asarray(upper, dtype=float)
    if np.any(np.all((P >= lo) & (P <= hi), axis=1)):
        return True
    a, d = P[:-1], np.diff(P, axis=0)
    with np.errstate(divide="ignore", invalid="ignore"):
        t1 = (lo - a) / d
        t2 = (hi - a) / d
    moving = d != 0
    inside_slab = (a >= lo) & (a <= hi)
    t_enter = np.where(moving, np.minimum(t1, t2), np.where(inside_slab, -np.inf, np.inf))
    t_exit = np.where(moving, np.maximum(t1, t2), np.where(inside_slab, np.inf, -np.inf))
    start = np.maximum(np.max(t_enter, axis=1), 0.0)
    end = np.minimum(np.min(t_exit, axis=1), 1.0)
    return bool(np.any(start <= end))


def box_scale(points: ArrayLike, center: ArrayLike, half_width: ArrayLike) -> float:
    """The smallest factor ``k`` such that the polyline through ``points`` enters the box
    ``center +- k half_width``: 1 on the box's edge, 2 on the edge of the box twice as large.

    The box-shaped (weighted Chebyshev) distance ``max_i |p_i - c_i| / half_width_i``,
    minimised over the polyline. On each segment it is convex and piecewise linear in the
    segment's parameter, so its minimum lies at an end, where one component is zero, or
    where two components are equal in magnitude: all those candidates are evaluated
    (exact, no sampling). ``box_scale <= 1`` exactly when :func:`passes_through_box` holds
    for the box itself.

    Parameters
    ----------
    points : array_like, shape (n, d)
        Polyline vertices, e.g. positions ``(r_x, r_y)`` (m), n >= 1.
    center : array_like, shape (d,)
        Box centre, e.g. a waypoint centre (m).
    half_width : array_like, shape (d,)
        Box half-widths ``(Delta_x, Delta_y)`` (m, eq. (30)), all positive.

    Returns
    -------
    float
        The factor (dimensionless, >= 0).
    """
    P = np.asarray(points, dtype=float)
    w = 1.0 / np.asarray(half_width, dtype=float)
    e = (P - np.asarray(center, dtype=float)) * w  # box-scaled offsets of the vertices
    if len(e) == 1:
        return float(np.max(np.abs(e[0])))
    a, d = e[:-1], np.diff(e, axis=0)
    candidates = [np.zeros(len(a)), np.ones(len(a))]
    with np.errstate(divide="ignore", invalid="ignore"):
        dims = a.shape[1]
        for i in range(dims):
            candidates.append(-a[:, i] / d[:, i])  # component i crosses zero
            for j in range(i + 1, dims):
                for sign in (1.0, -1.0):  # |component i| = |component j|
                    candidates.append((sign * a[:, j] - a[:, i]) / (d[:, i] - sign * d[:, j]))
    t = np.clip(np.nan_to_num(np.stack(candidates, axis=1), nan=0.0, posinf=0.0,
                              neginf=0.0), 0.0, 1.0)  # (segments, candidates)
    offsets = a[:, None, :] + t[:, :, None] * d[:, None, :]
    return float(np.min(np.max(np.abs(offsets), axis=2)))


@dataclass(frozen=True)
class WaypointPass:
    """How a lap passed one waypoint.

    Attributes
    ----------
    s : float
        Waypoint path parameter s_w (Table I).
    center : tuple of float
        Waypoint centre ``(x, y)`` (m) on the nominal path.
    miss_m : float
        Closest approach to the centre (m, eq. (3)); ``inf`` if no sample was near s_w.
    inside_box : bool
        Whether the trajectory entered the waypoint's box.
    box_scale : float
        :func:`box_scale`: how many times the box the pass needed (<= 1: inside it; 2: on
        the edge of the box twice as large); ``inf`` if no sample was near s_w.
    """

    s: float
    center: tuple[float, float]
    miss_m: float
    inside_box: bool
    box_scale: float = float("inf")


def waypoint_passes(
    positions: ArrayLike,
    path_position: ArrayLike,
    waypoints: ArrayLike,
    centers: ArrayLike,
    tolerance: ArrayLike,
    window: float = 0.05,
) -> list[WaypointPass]:
    """Closest approach to each waypoint and whether its box was entered.

    Only samples with ``|s - s_w| <= window`` count, so that waypoints at the figure-8's
    crossing (s = 0.5 and s = 1 share a point) are each judged on their own pass. The
    polyline judged runs from one sample before the first such sample to one after the last.

    Parameters
    ----------
    positions : array_like, shape (n, 2)
        Positions ``(r_x, r_y)`` of the lap's samples (m).
    path_position : array_like, shape (n,)
        Path position s of each sample (eq. (4)), not wrapped: about 0 to 1 over the lap.
    waypoints : array_like, shape (n_w,)
        Waypoint path parameters s_w (Table I: 0.25, 0.5, 0.75, 1).
    centers : array_like, shape (n_w, 2)
        Waypoint centres (m), e.g. the nominal path at ``waypoints``.
    tolerance : array_like, shape (2,)
        Box half-widths ``(Delta_x, Delta_y)`` (m, Table I: 0.25 m each; eq. (30)).
    window : float
        Half-width in path variable of the samples counted around each s_w (default 0.05).

    Returns
    -------
    list of WaypointPass
        One per waypoint, in the order of ``waypoints``.
    """
    r = np.asarray(positions, dtype=float)
    s = np.asarray(path_position, dtype=float)
    tol = np.asarray(tolerance, dtype=float)
    out = []
    for s_w, c in zip(np.asarray(waypoints, dtype=float), np.asarray(centers, dtype=float),
                      strict=True):
        near = np.abs(s - s_w) <= window
        if not np.any(near):
            out.append(WaypointPass(float(s_w), tuple(c), float("inf"), False, float("inf")))
            continue
        idx = np.flatnonzero(near)
        segment = r[max(idx[0] - 1, 0): idx[-1] + 2]
        out.append(WaypointPass(float(s_w), (float(c[0]), float(c[1])),
                                closest_approach(segment, c),
                                passes_through_box(segment, c - tol, c + tol),
                                box_scale(segment, c, tol)))
    return out
