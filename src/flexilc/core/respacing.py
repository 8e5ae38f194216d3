"""Keeping the path grid of a learned reference path evenly spread over many laps.

With ``path_parameterization = 'previous'`` each next reference's point at s lies on the
normal of the last path at s, so the meaning of s carries over from lap to lap. It is not
the same as a parameterisation fixed by the path's shape: a path that moves out and back
along its normals does not come back with its points where they were (the normals of the
moved path are not the old ones), and the linear LP moves the path by its full input-change
limit every lap, also once the learning has converged. Over a long run the grid therefore
creeps along the path. Measured on the default AWE case (discrete, 2026-12-15,
docs/long_runs.md): the path step at s = 0.925 shrank from 0.77 m at lap 1 to 0.30 m at
lap 1000 and 0.11 m at lap 1533, with steps of 0.6-0.8 m five nodes either side; the
uniform-parameter cubic spline through those points then bent into a 0.37 m hook on a path
that is straight there (radius 50-500 m), and every prediction folded on its normals.

:func:`respaced_nodes` measures each path step against the nominal path's own spacing,
segment by segment between fixed nodes (:func:`respacing_anchors`: s = 0, s = 1 and the
nodes of the constraints), and when a step is more than ``trigger`` times too short or too
long, moves the nodes along the path so that every step is within ``sqrt(trigger)`` of it.
The anchors do not move, so a waypoint box stays at its node.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["respacing_anchors", "respaced_nodes", "spacing_ratios"]


def respacing_anchors(constraints: Sequence[object], n_steps: int) -> NDArray[np.intp]:
    """The nodes that respacing keeps in place: 0, N, every region constraint's node and
    both ends of every constraint's ``s_range``.

    Parameters
    ----------
    constraints : sequence
        The problem's constraints (:attr:`EconomicProblem.constraints`): objects with a
        path position ``s`` (a :class:`RegionConstraint`) or an ``s_range``
        (:class:`NodeConstraint`, :class:`Corridor`); others have no node.
    n_steps : int
        N, the path steps of the grid.

    Returns
    -------
    ndarray of intp
        Sorted node indices, 0 and N included.
    """
    nodes = {0, n_steps}
    for constraint in constraints:
        places = [getattr(constraint, "s", None), *getattr(constraint, "s_range", ())]
        for s in places:
            if s is not None and math.isfinite(float(s)):
                nodes.add(min(max(round(float(s) * n_steps), 0), n_steps))
    return np.array(sorted(nodes), dtype=np.intp)


def _step_lengths(positions: NDArray) -> NDArray:
    return np.linalg.norm(np.diff(positions, axis=0), axis=1)


def spacing_ratios(positions: ArrayLike, nominal_lengths: ArrayLike,
                   anchors: ArrayLike) -> NDArray[np.float64]:
    """Each path step's share of its segment over the nominal path's share.

    ``r_q = (l_q / L) / (l0_q / L0)`` with ``l_q`` the length of step q of ``positions``,
    ``l0_q`` the nominal's, ``L``, ``L0`` their sums over the segment between the anchors
    around q. 1 everywhere for a path spaced as the nominal.

    Parameters
    ----------
    positions : array_like, shape (N + 1, d)
        Positions at the grid nodes.
    nominal_lengths : array_like, shape (N,)
        The nominal path's step lengths (positive).
    anchors : array_like of int
        Sorted nodes, 0 and N included (:func:`respacing_anchors`).

    Returns
    -------
    ndarray, shape (N,)
    """
    lengths = _step_lengths(np.asarray(positions, dtype=float))
    nominal = np.asarray(nominal_lengths, dtype=float)
    ratios = np.empty_like(lengths)
    for a, b in zip(anchors[:-1], anchors[1:], strict=True):
        ratios[a:b] = (lengths[a:b] / lengths[a:b].sum()) / (nominal[a:b] / nominal[a:b].sum())
    return ratios


def _common_factor_ratios(ratios: NDArray, share: NDArray, bound: float) -> NDArray:
    """``clip(c ratios, 1/bound, bound)`` with the c that makes its ``share``-weighted sum 1
    (bisection on log c: the sum is continuous and non-decreasing in c)."""
    lo = math.log(1.0 / bound / ratios.max())  # every step at 1/bound: the sum is 1/bound
    hi = math.log(bound / ratios.min())  # every step at bound: the sum is bound
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if np.clip(ratios * math.exp(mid), 1.0 / bound, bound) @ share < 1.0:
            lo = mid
        else:
            hi = mid
    return np.clip(ratios * math.exp(0.5 * (lo + hi)), 1.0 / bound, bound)


def respaced_nodes(positions: ArrayLike, nominal_lengths: ArrayLike, anchors: ArrayLike,
                   trigger: float) -> NDArray[np.float64] | None:
    """Where the grid nodes should move along the path, or None while it is spread well.

    None when every :func:`spacing_ratios` value lies in ``[1/trigger, trigger]``.
    Otherwise each segment between anchors is spread again: the ratios are clipped into
    ``[1/sqrt(trigger), sqrt(trigger)]`` and the steps within it scaled by a common factor
    so that the segment keeps its length (repeated until none is clipped again), and the
    nodes placed at those lengths along the polyline through ``positions``.

    Parameters
    ----------
    positions : array_like, shape (N + 1, d)
        Positions at the grid nodes ``s_q = q / N``.
    nominal_lengths : array_like, shape (N,)
        The nominal path's step lengths (positive).
    anchors : array_like of int
        Sorted nodes, 0 and N included (:func:`respacing_anchors`); they stay in place.
    trigger : float
        Largest factor (> 1) by which a step may be too short or too long.

    Returns
    -------
    ndarray, shape (N + 1,), or None
        The new nodes' path positions on the old grid (grid units ``q / N``, increasing,
        equal to the old ones at the anchors).
    """
    points = np.asarray(positions, dtype=float)
    ratios = spacing_ratios(points, nominal_lengths, anchors)
    if np.all(np.abs(np.log(ratios)) <= math.log(trigger)):
        return None
    N = len(points) - 1
    lengths = _step_lengths(points)
    nominal = np.asarray(nominal_lengths, dtype=float)
    bound = math.sqrt(trigger)
    phi = np.arange(N + 1, dtype=float)
    for a, b in zip(anchors[:-1], anchors[1:], strict=True):
        share = nominal[a:b] / nominal[a:b].sum()
        r = ratios[a:b].copy()
        for _ in range(b - a):  # clip, and scale the steps left free to keep sum(r share) = 1
            r = np.clip(r, 1.0 / bound, bound)
            free = (r > 1.0 / bound) & (r < bound)
            missing = 1.0 - float(r @ share)
            if abs(missing) <= 1e-12 or not free.any():
                break
            r[free] *= 1.0 + missing / float(r[free] @ share[free])
        r = np.clip(r, 1.0 / bound, bound)
        if abs(1.0 - float(r @ share)) > 1e-9:
            # every step at a bound, or out of rounds: one common factor on the ratios,
            # clipped, that keeps the segment's length (it exists: all steps at 1/bound
            # give 1/bound < 1 of it, all at bound give bound > 1; found by bisection)
            r = _common_factor_ratios(ratios[a:b], share, bound)
        wanted = r * share * lengths[a:b].sum()
        old = np.concatenate([[0.0], np.cumsum(lengths[a:b])])
        new = np.concatenate([[0.0], np.cumsum(wanted)])
        new[-1] = old[-1]  # the far anchor exactly, not within rounding
        phi[a:b + 1] = np.interp(new, old, np.arange(a, b + 1, dtype=float))
    return phi / N
