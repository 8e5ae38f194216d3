"""An update that solves the best-lap problem in a tube about the last lap (issue 9).

The LP's step (eq. 26) is first order: about a learned lap whose rows bind at a vertex it
can be stuck although a better lap lies near (docs/robustness.md, "What the LP sees of the
better lap"). :class:`TubeILC` replaces that step, from a chosen lap on, by a second-order
one: the plug-in's best-lap problem (:class:`~flexilc.core.OptimalLapProblem`, solved by
IPOPT) with every node within ``radius`` of the last lap at the same node
(:class:`~flexilc.core.NodeTube`); its solution becomes the next reference. Two learned
mechanisms make it hold up when the plant flown is not the model:

* **correction** (``correct``): an integral learning of the boxes. After a lap that flew
  the last plan, each box the flight's closest pass missed by a vector e moves by -e, for
  good (the shifts add up over the laps), so that a plan that the plant flies beside itself
  is planned that much the other way; each solve takes the part of the shifts its tube can
  reach (the shifted box within half the radius of the centre's box node), the rest
  over the next updates;
* **a feasible centre** (``centre_on_miss``): when the flown lap misses a box or leaves a
  band (the corridor), the next tube is centred on the last plan (a lap inside both), not
  on the flown lap, so that the next tube problem stays feasible and a flight that
  overshoots its plan cannot ratchet the lap out of the corridor.

**Fallback.** A tube solve that fails (IPOPT infeasible, its time limit, an exception, a lap
it cannot make a guess of) leaves the LP's update of that lap in place: the LP is solved on
every lap (milliseconds; its step rule and end value keep their state), and the tube's
solution replaces its reference when it succeeds. :attr:`ILCUpdate.tube` records per lap
what happened (:class:`TubeStep`); the solve time is in ``timings_ms['tube']`` and in the
total. A lap whose LP is infeasible is still updated by the tube when its solve succeeds
(the update then carries the LP's unsolved outcome); any other failure of the LP update
raises as without the tube.

The general part is here; the plug-in supplies the maps (:class:`TubeMaps`): its problem,
a flown lap to a guess on the problem's nodes, a solution to its dense lap and to the next
:class:`~flexilc.core.Reference`, and optionally bands (a corridor) about a centre.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .errors import ConfigurationError, FlexILCError, InfeasibleUpdateError, PathSpeedError
from .ilc import ILCUpdate
from .lap import increasing_positions, reparameterize
from .optimal_control import (
    BoundaryBox,
    LapGuess,
    NodeBand,
    NodeTube,
    OptimalLapProblem,
    OptimalLapResult,
    _positive_finite,
    solve_optimal_lap,
)
from .reference import Reference

__all__ = ["TubeSettings", "TubeMaps", "TubeStep", "TubeILC", "TubeFailure",
           "trim_to_lap_end", "closest_pass_times", "polyline_offset", "shifted_boxes"]


def _across(band: NodeBand, points: NDArray) -> NDArray:
    """How far each node's point lies from the band's centre line, across it."""
    return np.abs(np.einsum("ij,ij->i", points - band.point, band.normal))


class TubeFailure(FlexILCError):
    """A tube solve that gave no usable lap (the LP's update is kept)."""


def trim_to_lap_end(t, X, u, s):
    """A lap's rows with ``s < 1`` and one row at ``s = 1`` (interpolated between the last
    two rows about it, or extrapolated linearly from the last two rows if the lap stops short).

    Parameters
    ----------
    t : ndarray, shape (M,)
        Sample times (s).
    X : ndarray, shape (M, n)
        States.
    u : ndarray, shape (M,) or (M, m)
        Inputs (held, not extrapolated, in the added row).
    s : ndarray, shape (M,)
        Path positions, increasing.

    Returns
    -------
    tuple of ndarray
        ``t, X, u, s`` ending exactly at ``s = 1``.

    Raises
    ------
    FlexILCError
        No row lies before s = 1.
    PathSpeedError
        The lap stops short of s = 1 without moving forward along the path at its end
        (``ds/dt <= 0`` between its last two rows): the line through them never reaches 1.
    """
    t, X, u, s = (np.asarray(a, float) for a in (t, X, u, s))
    inside = np.flatnonzero(s < 1.0)
    if not len(inside):
        raise FlexILCError(f"the lap has no row before s = 1 (its {len(s)} rows start at "
                           f"s = {s[0]:.6g})" if len(s) else "the lap has no rows")
    i = inside[-1]
    if i + 1 == len(s):  # short of s = 1: extrapolated from the rows i - 1, i
        rate = (s[i] - s[i - 1]) / (t[i] - t[i - 1]) if i > 0 else float("nan")
        if not rate > 0:
            raise PathSpeedError(f"ends at s = {s[i]:.6g}, short of s = 1, and does not move "
                                 f"forward along the path at its end (ds/dt = {rate:.3g} "
                                 f"between its last two rows): it cannot be extended to "
                                 f"s = 1", s=float(s[i]), sigma=float(rate))
    j = i + 1 if i + 1 < len(s) else i - 1  # the row past s = 1, or the one before i
    a = (1.0 - s[i]) / (s[j] - s[i])  # > 1 when extrapolating
    keep = slice(0, i + 1)
    u_end = u[i:i + 1] if u.ndim > 1 else u[i]
    return (np.append(t[keep], t[i] + a * (t[j] - t[i])),
            np.vstack([X[keep], X[i] + a * (X[j] - X[i])]),
            (np.vstack([u[keep], u_end]) if u.ndim > 1 else np.append(u[keep], u_end)),
            np.append(s[keep], 1.0))


def closest_pass_times(t, X, s, waypoints, centres, tol, window: float = 1.0,
                       positions: Sequence[int] = (0, 1)):
    """Phase boundary times at a lap's closest pass to each box (the last boundary the lap's
    end), and how far outside its box each pass lies (0 inside).

    Parameters
    ----------
    t, X, s : ndarray
        The lap's times, states and path positions, ending at s = 1.
    waypoints : sequence of float
        The boxes' path positions s_w (the last 1).
    centres : ndarray, shape (n_w, len(positions))
        The boxes' centres.
    tol : array_like, shape (len(positions),) or (n_w, len(positions))
        The boxes' half-widths (one for all, or one row a box).
    window : float
        Search the pass within this many seconds of the time the lap reaches s_w.
    positions : sequence of int
        The state indices of the position.

    Returns
    -------
    times : ndarray, shape (n_w + 1,)
        0, the pass times of boxes 1..n_w-1, the lap's end.
    excess : list of float
        Per box, the largest excess over its half-widths (unit of the states) at the pass
        (the last box: at the end).
    """
    pos = list(positions)
    centres = np.asarray(centres, float)
    tol = np.broadcast_to(np.asarray(tol, float), centres.shape)
    times, excess = [0.0], []
    for s_w, centre, half in zip(waypoints[:-1], centres[:-1], tol[:-1], strict=True):
        near = np.flatnonzero(np.abs(t - np.interp(s_w, s, t)) <= window)
        out = np.max(np.abs(X[np.ix_(near, pos)] - centre) - half, axis=1)
        k = near[np.argmin(out)]
        times.append(float(t[k]))
        excess.append(max(float(out.min()), 0.0))
    times.append(float(t[-1]))
    excess.append(max(float(np.max(np.abs(X[-1, pos] - centres[-1]) - tol[-1])), 0.0))
    return np.asarray(times), excess


def polyline_offset(points, target):
    """The vector from ``target`` to the nearest point of the polyline ``points``.

    Parameters
    ----------
    points : ndarray, shape (M, d)
        The polyline's vertices.
    target : ndarray, shape (d,)
        The point.

    Returns
    -------
    ndarray, shape (d,)
        ``nearest - target``.
    """
    points, target = np.asarray(points, float), np.asarray(target, float)
    a, b = points[:-1], points[1:]
    d = b - a
    lam = np.clip(np.einsum("ij,ij->i", target - a, d) / np.maximum(
        np.einsum("ij,ij->i", d, d), 1e-300), 0.0, 1.0)
    foot = a + lam[:, None] * d
    k = int(np.argmin(np.linalg.norm(foot - target, axis=1)))
    return foot[k] - target


def shifted_boxes(problem: OptimalLapProblem, shifts) -> OptimalLapProblem:
    """The problem with its phase-end boxes moved by ``shifts`` (one row a box).

    Parameters
    ----------
    problem : OptimalLapProblem
        The problem.
    shifts : array_like, shape (n_phases, len(box.states))
        The move of each box.

    Returns
    -------
    OptimalLapProblem
    """
    return dataclasses.replace(problem, boundaries=tuple(
        BoundaryBox(b.states, tuple(np.add(b.lower, d)), tuple(np.add(b.upper, d)), b.name)
        for b, d in zip(problem.boundaries, np.asarray(shifts, float), strict=True)))


@dataclass(frozen=True)
class TubeSettings:
    """How :class:`TubeILC` solves its tube problem (module docstring).

    Parameters
    ----------
    radius : float
        The tube's radius r about the centre at every node (unit of the positions, m),
        positive and finite.
    start_lap : int
        The first lap whose update is the tube's (earlier ones are the LP's), at least 1.
    max_solve_s : float
        IPOPT's limit on a solve's CPU time (s; three times it in wall time), positive; a
        solve that reaches it falls back.
    correct : bool
        Learn a shift of each box from the flown laps' misses (module docstring).
    centre_on_miss : bool
        After a flown lap that missed a box, centre the next tube on the last plan.
    positions : sequence of int
        The state indices of the position (the tube's, the boxes').

    Raises
    ------
    ConfigurationError
        A value out of its range (named).
    """

    radius: float
    start_lap: int = 1
    max_solve_s: float = 10.0
    correct: bool = True
    centre_on_miss: bool = True
    positions: tuple[int, ...] = (0, 1)

    def __post_init__(self) -> None:
        _positive_finite(self.radius, "the tube's radius")
        if int(self.start_lap) != self.start_lap or self.start_lap < 1:
            raise ConfigurationError(f"the tube's start_lap must be an integer of at least 1, "
                                     f"got {self.start_lap!r}")
        _positive_finite(self.max_solve_s, "the tube's max_solve_s")
        object.__setattr__(self, "positions", tuple(int(i) for i in self.positions))


@dataclass(frozen=True)
class TubeMaps:
    """What a plug-in gives :class:`TubeILC`: its problem and the maps to and from it.

    Parameters
    ----------
    problem : OptimalLapProblem
        The best-lap problem; its phase-end boxes are on the position states and are the
        boxes the flown lap is judged by.
    guess : callable
        ``guess(problem, t, X, u, marks) -> LapGuess``: a lap (times from 0, states, logged
        inputs, and the phase marks: path position ``S_j`` at the lap's pass of box j,
        interpolated in time between passes) as a guess on ``problem``'s nodes.
    plan : callable
        ``plan(solution, start) -> (t, X, u, s)``: the solution's lap, densely sampled, with
        its inputs and its path position on the reference :attr:`reference` makes for the
        same ``start``.
    reference : callable
        ``reference(solution, steps, start) -> Reference``: the next reference (its
        feedforward on ``steps`` path steps, the LP's grid), its s = 0 at ``start`` (the
        state the next lap starts in; None when unknown).
    bands : callable, optional
        ``bands(centre) -> sequence of NodeBand`` linearised at a tube centre (a corridor):
        a flown lap outside one is a miss (``centre_on_miss``), and a centre outside one is
        drawn in by half the radius an update.
    """

    problem: OptimalLapProblem
    guess: Callable[..., LapGuess]
    plan: Callable[[OptimalLapResult, Any], tuple]
    reference: Callable[[OptimalLapResult, int, Any], Reference]
    bands: Callable[[NDArray], Sequence[NodeBand]] | None = None


@dataclass(frozen=True)
class TubeStep:
    """What the tube did in one update (:attr:`ILCUpdate.tube`).

    Attributes
    ----------
    used : bool
        The next reference is the tube solution's (False: the LP's).
    status : str
        IPOPT's status, or why no solve ran or its lap was not used.
    solve_s : float
        Wall time of the tube's part of the update (s), NaN when not tried.
    centre : str
        'flown' (the flown lap) or 'plan' (the last plan, after a missed box); '' untried.
    max_shift_m : float
        The largest box move of the correction (0 without).
    """

    used: bool
    status: str
    solve_s: float = float("nan")
    centre: str = ""
    max_shift_m: float = 0.0


class TubeILC:
    """An updater whose step, from ``settings.start_lap`` on, is the tube solve.

    Every attribute other than :meth:`update`, :meth:`checkpoint` and :meth:`restore` is
    the wrapped updater's (``plant``, ``settings``, ``step``...), so it stands in for it in
    :func:`~flexilc.core.run_laps`.

    Parameters
    ----------
    ilc : FlexibleTimeILC or FilteredILC
        The LP updater (the fallback, and the update before ``start_lap``).
    maps : TubeMaps
        The plug-in's problem and maps.
    settings : TubeSettings
        Radius, start lap, time limit, correction, centre.

    Raises
    ------
    ConfigurationError
        A phase-end box of the problem that is not on ``settings.positions``.
    """

    def __init__(self, ilc, maps: TubeMaps, settings: TubeSettings) -> None:
        pos = settings.positions
        for box in maps.problem.boundaries:
            if tuple(box.states) != pos:
                raise ConfigurationError(f"the tube update judges flown laps by their boxes "
                                         f"on the positions {pos}; box {box.name!r} is on "
                                         f"{tuple(box.states)}")
        self.ilc, self.maps, self.tube = ilc, maps, settings
        lower = np.array([b.lower for b in maps.problem.boundaries], float)
        upper = np.array([b.upper for b in maps.problem.boundaries], float)
        self._centres, self._half = (lower + upper) / 2, (upper - lower) / 2
        self.laps_seen = 0  # updates asked for so far (the lap index of the last one)
        self._plan: tuple | None = None  # the last tube solution's dense lap
        self._shifts = np.zeros_like(self._centres)  # the learned box correction
        self._flying_plan = False  # the lap being updated on flew the last plan

    def __getattr__(self, name: str):
        if name in ("ilc", "maps", "tube"):
            raise AttributeError(name)
        return getattr(self.ilc, name)

    # -- checkpoint ------------------------------------------------------------------------

    def checkpoint(self) -> dict[str, NDArray]:
        """What a resumed run needs: the laps updated and the last plan (empty without).

        Returns
        -------
        dict of ndarray
            ``tube_laps_seen`` and ``tube_plan`` (columns t, states, inputs, s).
        """
        plan = np.zeros((0, 0)) if self._plan is None else np.column_stack(
            [self._plan[0], self._plan[1], np.asarray(self._plan[2]).reshape(
                len(self._plan[0]), -1), self._plan[3]])
        return {"tube_laps_seen": np.array(self.laps_seen), "tube_plan": plan,
                "tube_shifts": self._shifts.copy(),
                "tube_flying_plan": np.array(int(self._flying_plan))}

    def restore(self, laps_seen: int, state: dict | None = None) -> None:
        """Go on after ``laps_seen`` updates, with the state of :meth:`checkpoint`.

        Parameters
        ----------
        laps_seen : int
            Updates done (the laps checkpointed).
        state : dict, optional
            What :meth:`checkpoint` gave (its keys; missing ones: no plan, no correction).
        """
        state = state or {}
        self.laps_seen = int(laps_seen)
        self._plan = None
        self._shifts = np.array(state.get("tube_shifts", np.zeros_like(self._centres)),
                                dtype=float).reshape(self._centres.shape)
        self._flying_plan = bool(int(state.get("tube_flying_plan", 0)))
        plan = state.get("tube_plan")
        if plan is not None and np.size(plan):
            n = self.maps.problem.n_states
            plan = np.asarray(plan, float)
            self._plan = (plan[:, 0], plan[:, 1:1 + n], plan[:, 1 + n:-1], plan[:, -1])

    # -- the update ------------------------------------------------------------------------

    def update(self, lap, reference: Reference, next_initial_state: NDArray | None = None,
               end_starts_next: bool = False):
        """The LP's update of ``lap``, its reference replaced by the tube's when it solves.

        Parameters
        ----------
        lap : LapRecord
            The lap as logged (with its path positions).
        reference : Reference
            The reference it was flown with.
        next_initial_state : ndarray, optional
            Where the next lap starts.
        end_starts_next : bool
            Continuous operation (:meth:`FlexibleTimeILC.update`).

        Returns
        -------
        ILCUpdate
            With :attr:`ILCUpdate.tube` set (None before ``start_lap``); when the tube was
            used, ``reference`` is its solution's and ``state_predicted`` its lap on the
            LP's grid.
        """
        self.laps_seen += 1
        lp_error = None
        try:
            update = self.ilc.update(lap, reference, next_initial_state, end_starts_next)
        except InfeasibleUpdateError as error:  # the tube may still update from this lap
            if self.laps_seen < self.tube.start_lap or error.result is None:
                raise
            lp_error, update = error, None
        if self.laps_seen < self.tube.start_lap:
            return update
        started = time.perf_counter()
        try:
            step, new_reference, plan = self._solve(lap, next_initial_state)
        except Exception as error:  # noqa: BLE001 - any failure keeps the LP's update
            # (the last plan stays: a feasible centre after a miss)
            self._flying_plan = False
            if lp_error is not None:  # neither update: say why for both
                raise InfeasibleUpdateError(
                    f"{lp_error}; the tube update failed too: "
                    f"{type(error).__name__}: {error}"[:2000], lp_error.result) from None
            step = TubeStep(False, f"{type(error).__name__}: {error}"[:200],
                            time.perf_counter() - started)
            return self._finish(update, step)
        self._plan, self._flying_plan = plan, True
        predicted = np.column_stack([np.interp(self.ilc.s_nodes, plan[3], c)
                                     for c in plan[1].T])
        if update is None:  # the LP had no solution: the update is the tube's alone
            update = self._without_lp(lap, lp_error.result)
        update = dataclasses.replace(update, reference=new_reference,
                                     state_predicted=predicted)
        return self._finish(update, dataclasses.replace(
            step, solve_s=time.perf_counter() - started))

    def _without_lp(self, lap, result) -> ILCUpdate:
        """An update for a lap the LP could not update from (``result``: its outcome): the
        lap on the grid, no LP step (its prediction and objectives NaN)."""
        s = increasing_positions(lap.path_position)
        m = np.asarray(lap.input).reshape(len(s), -1).shape[1]
        nan = float("nan")
        return ILCUpdate(reference=None, lp=result, s_nodes=self.ilc.s_nodes,
                         state_nominal=reparameterize(s, lap.state, self.ilc.s_nodes),
                         input_nominal=reparameterize(s, np.asarray(lap.input).reshape(
                             len(s), m), self.ilc.s_steps),
                         state_predicted=None, nominal_objective=nan, predicted_objective=nan,
                         du_limit=np.full(m, nan))

    @staticmethod
    def _finish(update, step: TubeStep):
        timings = dict(update.timings_ms)
        timings["tube"] = step.solve_s * 1e3
        timings["total"] = timings.get("total", 0.0) + timings["tube"]
        return dataclasses.replace(update, timings_ms=timings, tube=step)

    def _flown(self, lap) -> tuple:
        """The logged lap without its lead-in row, times from 0, cut at s = 1."""
        if lap.path_position is None:
            raise TubeFailure("the lap has no path positions")
        lead = int(getattr(lap, "n_lead_in", 0))
        t, X = np.asarray(lap.time, float)[lead:], np.asarray(lap.state, float)[lead:]
        u, s = np.asarray(lap.input, float)[lead:], np.asarray(lap.path_position, float)[lead:]
        t, X, u, s = trim_to_lap_end(t - t[0], X, u, s)
        return t, X, u, s

    def _passes(self, t, X, s):
        problem = self.maps.problem
        return closest_pass_times(t, X, s, problem.boundary_positions, self._centres,
                                  self._half, positions=self.tube.positions)

    def _reachable(self, shifts: NDArray, nodes: NDArray) -> NDArray:
        """The box shifts clipped so that each shifted box lies within half the tube's
        radius of the centre's box node: a tube problem the correction cannot make
        infeasible at the boxes (a shift larger than that is reached over several
        updates)."""
        reach = 0.5 * self.tube.radius / math.sqrt(len(self.tube.positions))
        low = nodes - (self._centres + self._half) - reach
        high = nodes - (self._centres - self._half) + reach
        return np.clip(shifts, low, high)

    def _solve(self, lap, start) -> tuple[TubeStep, Reference, tuple]:
        problem, pos = self.maps.problem, list(self.tube.positions)
        t, X, u, s = self._flown(lap)
        times, excess = self._passes(t, X, s)
        if self.tube.correct and self._flying_plan:
            # integral learning of the flight's miss: a plan flown lands beside itself where
            # the plant is not the model, so each box it missed is planned that much the
            # other way from now on (the miss: the closest pass's excess over its box)
            passes = np.array([np.interp(tk, t, X[:, i]) for i in pos for tk in times[1:]])
            passes = passes.reshape(len(pos), -1).T
            passes[-1] = X[-1, pos]
            low, high = self._centres - self._half, self._centres + self._half
            self._shifts = self._shifts - (passes - np.clip(passes, low, high))
        shifts = self._shifts
        marks = np.concatenate([[0.0], np.asarray(problem.boundary_positions, float)])
        guess = self.maps.guess(problem, t, X, u, np.interp(t, times, marks))
        bands = tuple(self.maps.bands(guess.state[:, pos])) if self.maps.bands else ()
        centre = "flown"
        outside = any(np.any(_across(b, guess.state[:, pos]) > b.half_width + 1e-9)
                      for b in bands)
        if (self.tube.centre_on_miss and (max(excess) > 0 or outside)
                and self._plan is not None):
            # a flown lap outside a box or a band is no feasible centre: the last plan is
            # (inside both), so the next tube problem stays feasible and nothing ratchets out
            t, X, u, s = self._plan
            times, _ = self._passes(t, X, s)
            guess = self.maps.guess(problem, t, X, u, np.interp(t, times, marks))
            bands = tuple(self.maps.bands(guess.state[:, pos])) if self.maps.bands else ()
            centre = "plan"
        middle = guess.state[:, pos]
        if self.tube.correct:  # this solve's part of the correction
            shifts = self._reachable(shifts, middle[np.cumsum(problem.intervals)])
        # a centre outside a band is drawn in by half the radius an update (feasible)
        bands = tuple(dataclasses.replace(b, half_width=np.maximum(
            b.half_width, _across(b, middle) - self.tube.radius / 2)) for b in bands)
        held = dataclasses.replace(shifted_boxes(problem, shifts), bands=bands,
                                   tubes=(NodeTube(middle, pos, self.tube.radius, "tube"),))
        # the limit on the solve's CPU time: the same solves stop on a busy machine as on an
        # idle one (a wall-time limit alone made the numbers depend on the load); three times
        # the limit in wall time is the backstop
        limit = self.tube.max_solve_s
        solution = solve_optimal_lap(held, guess, ipopt_options={
            "max_cpu_time": limit, "max_wall_time": 3 * limit})
        if not solution.success:
            raise TubeFailure(f"IPOPT: {solution.status}")
        plan = self.maps.plan(solution, start)
        steps = int(self.ilc.settings.n_steps * self.ilc.settings.feedforward_resolution)
        new_reference = self.maps.reference(solution, steps, start)
        return (TubeStep(True, solution.status, centre=centre,
                         max_shift_m=float(np.abs(shifts).max(initial=0.0))),
                new_reference, plan)

