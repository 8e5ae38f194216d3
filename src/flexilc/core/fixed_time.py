"""Fixed-time point-to-point economic ILC: the classical baseline of the flexible-time method.

The lap is lifted in **time** over a fixed duration ``T`` instead of in path position: the
feedforward is a function of time, the lap ends at ``T`` whatever the path position, and each
region constraint (waypoint box, terminal window) is met at a fixed *arrival time*. The
lifted-matrix and adjoint machinery of :mod:`.lifting` and the LP of :mod:`.economic_lp` do
not care whether their index is time or path: the grid index ``q = 0..N`` is a node time
``t_q`` here, and :class:`~.economic_lp.EconomicLP` solves the same LP (eqs. 21-26) with the
same :class:`~.economic_lp.EconomicProblem` (objective, boxes, windows, ``|du|`` limits).

**The time grid (schedule).** It is fixed after a first lap flown any way (in the AWE case,
plain pure pursuit): its arrival times at the region constraints' path positions ``s_c``
become the anchors, node ``q_c = s_c N`` at time ``t(s_c)``, and the nodes between two
anchors are spaced uniformly in time. A constraint at path position ``s_c`` is thus met at
node ``q_c``, at the time the first lap passed it, and the grid has as many steps as the
path grid (``M = N``), nearly uniform (``T / N`` within a few per cent). The index
``sigma = q / N`` is a piecewise-linear function of time.

**The update** (:meth:`FixedTimeILC.update`): the lap is re-parameterised in time at the node
and step-middle times, the plant ``f`` (not ``f / (ds/dt)``) is linearised at the step
middles, discretised with a zero-order hold over each step's own duration ``dt_q`` (eqs.
13-14 with ``dt_q`` for ``ds``), and the LP gives ``du``. As in the flexible-time update, the
applied input ``u^k`` (feedforward plus feedback) is updated, and the next reference path is
the spline through the predicted positions (parameterised by ``sigma``), on which the
path-following feedback vanishes.

**The lap** (:class:`FixedTimeSimulator`): the same plant and feedback as the flexible-time
simulator, the feedforward looked up at the time ``t`` (through ``sigma(t)``), the lap ended
at exactly ``T`` (the last integration step shortened to end there).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numba import types
from numpy.typing import ArrayLike, NDArray

from .compiled import FEEDBACK_WORK_SIZE, DynamicsFunction, FeedbackFunction, typed_kernel
from .discretization import zoh_discretize
from .economic_lp import EconomicLP, EconomicProblem, RegionConstraint, grid_index
from .errors import ConfigurationError, FlexILCError, InfeasibleUpdateError, PathLostError
from .ilc import ILCUpdate
from .kernels import locate_on_path, rk4_endpoint, rk4_midpoint, rk4_update
from .lap import LapRecord, interpolate, interpolation_weights, reparameterize
from .loop import LapResult, LapStart, RunResult, _check_run_arguments, _iterate_laps
from .objectives import LapObjective
from .paths import Path
from .plant import Plant
from .reference import FEEDFORWARD_INTERPOLATIONS, Feedforward, Reference, path_through_prediction
from .simulate import (
    STATUS_DISTANCE,
    STATUS_NONFINITE,
    STATUS_OK,
    ClosedLoopSimulator,
    LapTrajectory,
)

__all__ = ["TimeSchedule", "TimeReference", "FixedTimeSimulator", "FixedTimeILC",
           "fixed_time_lap", "run_fixed_time_laps"]


@dataclass(frozen=True)
class TimeSchedule:
    """The node times ``0 = t_0 < t_1 < ... < t_N = T`` of a fixed-time lap.

    Parameters
    ----------
    times : array_like, shape (N+1,)
        Node times (s), strictly increasing, starting at 0; ``T = times[-1]`` is the lap's
        fixed duration. Node q is the grid index ``q`` of the LP (``sigma = q / N``).

    Raises
    ------
    ConfigurationError
        If the times are not finite, do not start at 0 or do not increase strictly.
    """

    times: NDArray[np.float64]

    def __post_init__(self) -> None:
        t = np.ascontiguousarray(self.times, dtype=float)
        if t.ndim != 1 or t.size < 3 or not np.isfinite(t).all():
            raise ConfigurationError(f"a time schedule needs at least 3 finite node times, "
                                     f"got shape {t.shape}")
        if t[0] != 0.0 or not (np.diff(t) > 0).all():
            raise ConfigurationError("a time schedule's node times must start at 0 and "
                                     "increase strictly")
        object.__setattr__(self, "times", t)

    @classmethod
    def from_anchors(cls, n_steps: int, indices: ArrayLike, times: ArrayLike) -> TimeSchedule:
        """Nodes spaced uniformly in time between anchors ``(q_c, t_c)`` (and ``(0, 0)``).

        Parameters
        ----------
        n_steps : int
            N, the number of steps.
        indices : array_like of int
            Anchor node indices, strictly increasing, in 1..N, the last one N.
        times : array_like of float
            Their times (s), strictly increasing and positive.

        Returns
        -------
        TimeSchedule

        Raises
        ------
        ConfigurationError
            If the anchors do not end at node N, or indices or times do not increase.
        """
        q = np.concatenate([[0], np.asarray(indices, dtype=np.intp)])
        t = np.concatenate([[0.0], np.asarray(times, dtype=float)])
        if q[-1] != n_steps or not (np.diff(q) > 0).all():
            raise ConfigurationError(f"time schedule anchors must be increasing node indices "
                                     f"ending at N = {n_steps}, got {q[1:].tolist()}")
        if not (np.diff(t) > 0).all() or not np.isfinite(t).all():
            raise ConfigurationError(f"time schedule anchor times must increase strictly, got "
                                     f"{t[1:].tolist()} s (the lap passed its constraints "
                                     f"out of order?)")
        return cls(np.interp(np.arange(n_steps + 1), q, t))

    @property
    def n_steps(self) -> int:
        """N, the number of steps."""
        return len(self.times) - 1

    @property
    def duration(self) -> float:
        """T, the fixed lap duration (s)."""
        return float(self.times[-1])

    @property
    def step_lengths(self) -> NDArray[np.float64]:
        """``dt_q = t_{q+1} - t_q`` (s), shape (N,)."""
        return np.diff(self.times)

    @property
    def step_middles(self) -> NDArray[np.float64]:
        """``(t_q + t_{q+1}) / 2`` (s), shape (N,): where each step's held input is sampled."""
        return 0.5 * (self.times[1:] + self.times[:-1])

    def sigma(self, t: ArrayLike) -> NDArray[np.float64]:
        """The grid coordinate ``sigma = q / N`` at time(s) ``t`` (piecewise linear).

        Parameters
        ----------
        t : array_like
            Times (s); clamped to [0, T].

        Returns
        -------
        ndarray, the shape of ``t``
        """
        return np.interp(t, self.times, np.arange(len(self.times)) / self.n_steps)


@dataclass(frozen=True)
class TimeReference:
    """What a fixed-time lap follows: a path for the feedback, a feedforward in time.

    Parameters
    ----------
    path : Path
        The path the feedback tracks (the predicted path, parameterised by ``sigma``).
    feedforward : Feedforward
        ``u_ff`` against ``sigma = q / N`` (one value per step, at the step's middle);
        at time t it is ``feedforward(schedule.sigma(t))``.
    schedule : TimeSchedule
        The node times; the lap lasts ``schedule.duration``.
    """

    path: Path
    feedforward: Feedforward
    schedule: TimeSchedule

    def feedforward_at(self, t: ArrayLike) -> NDArray[np.float64]:
        """``u_ff(t)``, shape ``t.shape + (m,)``.

        Parameters
        ----------
        t : array_like
            Times (s) from the lap's start.

        Returns
        -------
        ndarray
        """
        return self.feedforward(self.schedule.sigma(t))


_TIME_LAP_SIGNATURE = types.Tuple((types.float64[:, ::1], types.float64[:, ::1],
                                   types.float64[::1], types.int64, types.int64))(
    DynamicsFunction, types.float64[::1], FeedbackFunction, types.float64[::1],
    types.intp[::1], types.float64[::1], types.float64, types.int64, types.float64[::1],
    types.float64[:, :, ::1], types.float64[:, ::1], types.float64[::1], types.float64,
    types.boolean, types.float64)


@typed_kernel(_TIME_LAP_SIGNATURE)
def fixed_time_lap(dynamics, plant_params, feedback, feedback_params, pos, x0, s_guess,
                   path_kind, path_params, path_coef, u_ff, times, window, golden,
                   max_distance):  # pragma: no cover - compiled (its py_func is tested)
    """Fly one fixed-time lap: ``u = u_ff(t_k) + u_fb(x, s)`` held over ``[t_k, t_k+1)``.

    The loop of :class:`FixedTimeSimulator`, written once like
    :func:`~flexilc.core.closed_loop_lap` (compiled with kernel plant and feedback, its
    ``py_func`` with Python callables): at each sample the position is projected on the
    reference path near the last path position (eq. 4) for the feedback, the feedforward is
    the one given for that sample, and RK4 advances the state to the next sample time.

    Parameters
    ----------
    dynamics, plant_params, feedback, feedback_params, pos :
        As for :func:`~flexilc.core.closed_loop_lap`.
    x0 : ndarray, shape (n,)
        Start state.
    s_guess : float
        Centre of the first projection bracket.
    path_kind, path_params, path_coef :
        The reference path (``Path.kernel_spec()``).
    u_ff : ndarray, shape (K+1, m)
        Feedforward at each sample time.
    times : ndarray, shape (K+1,)
        Sample times, increasing; the last is the lap's end.
    window : float
        Projection bracket half-width (path variable).
    golden : bool
        Project by golden section instead of Newton.
    max_distance : float
        Distance from the path beyond which the path counts as lost.

    Returns
    -------
    state, input, path_position : ndarrays, rows ``[:rows]`` valid
    rows : int
    status : int
        ``STATUS_OK``, ``STATUS_DISTANCE`` or ``STATUS_NONFINITE``.
    """
    n = x0.shape[0]
    m = u_ff.shape[1]
    d = pos.shape[0]
    K = times.shape[0] - 1
    X = np.empty((K + 1, n))
    U = np.empty((K + 1, m))
    S = np.empty(K + 1)
    p = np.empty(d)
    d1 = np.empty(d)
    d2 = np.empty(d)
    r = np.empty(d)
    fb = np.empty(m)
    work = np.zeros(FEEDBACK_WORK_SIZE)
    u = np.empty(m)
    x = np.empty(n)
    xt = np.empty(n)
    k1 = np.empty(n)
    k2 = np.empty(n)
    k3 = np.empty(n)
    k4 = np.empty(n)
    for i in range(n):
        x[i] = x0[i]
    s = s_guess
    status = STATUS_OK
    row = 0
    for k in range(K + 1):
        finite = True
        for i in range(n):
            finite = finite and math.isfinite(x[i])
        if not finite:
            status = STATUS_NONFINITE
            break
        for e in range(d):
            r[e] = x[pos[e]]
        s = locate_on_path(path_kind, path_params, path_coef, r, s, window, golden, p, d1, d2)
        dist = 0.0
        for e in range(d):
            dist += (r[e] - p[e]) * (r[e] - p[e])
        if math.sqrt(dist) > max_distance:
            status = STATUS_DISTANCE
            break
        feedback(x, s, path_kind, path_params, path_coef, feedback_params, work, fb)
        for j in range(m):
            u[j] = u_ff[k, j] + fb[j]
            finite = finite and math.isfinite(u[j])
        if not finite:
            status = STATUS_NONFINITE
            break
        for i in range(n):
            X[row, i] = x[i]
        for j in range(m):
            U[row, j] = u[j]
        S[row] = s
        row += 1
        if k == K:
            break
        h = times[k + 1] - times[k]
        # kernels.rk4_advance's step (spelled out: its docstring says why)
        dynamics(x, u, plant_params, k1)
        rk4_midpoint(x, h, k1, xt)
        dynamics(xt, u, plant_params, k2)
        rk4_midpoint(x, h, k2, xt)
        dynamics(xt, u, plant_params, k3)
        rk4_endpoint(x, h, k3, xt)
        dynamics(xt, u, plant_params, k4)
        rk4_update(x, h, k1, k2, k3, k4)
    return X, U, S, row, status


class FixedTimeSimulator:
    """Fly fixed-time laps with the plant, feedback and settings of a closed-loop simulator.

    Parameters
    ----------
    simulator : ClosedLoopSimulator
        Supplies the plant, the feedback, the integration step ``dt``, the projection and the
        path-distance limit (the same closed loop the flexible-time laps fly in).
    """

    def __init__(self, simulator: ClosedLoopSimulator):
        self.simulator = simulator

    def simulate_lap(self, x0: NDArray[np.float64], reference: TimeReference,
                     s_guess: float = 0.0) -> LapTrajectory:
        """Fly one lap from ``x0`` for exactly ``reference.schedule.duration`` seconds.

        Samples are ``dt`` apart, the last step shortened to end at T.

        Parameters
        ----------
        x0 : ndarray, shape (n,)
            Start state.
        reference : TimeReference
            Path for the feedback, feedforward in time, schedule.
        s_guess : float
            Where on the path ``x0`` is expected.

        Returns
        -------
        LapTrajectory
            ``lap_time`` is T; ``path_position`` is on ``reference.path``.

        Raises
        ------
        PathLostError
            If the system strays farther than the simulator's ``max_path_distance`` from the
            path or its state or input stops being finite.
        """
        sim = self.simulator
        plant, path = sim.plant, reference.path
        n = plant.n_states
        x0 = np.ascontiguousarray(x0, dtype=float)
        if x0.shape != (n,):
            raise ConfigurationError(f"start state must have shape ({n},), got {x0.shape}")
        if reference.feedforward.values.shape[1] != plant.n_inputs:
            raise ConfigurationError(f"the feedforward has {reference.feedforward.values.shape[1]}"
                                     f" inputs, the plant {plant.n_inputs}")
        duration = reference.schedule.duration
        if duration / sim.dt > sim.max_lap_time / sim.dt + 1:
            raise PathLostError(f"fixed-time lap of {duration:g} s is longer than the "
                                f"simulator's max_lap_time {sim.max_lap_time:g} s")
        K = max(int(math.ceil(duration / sim.dt - 1e-9)), 1)
        times = np.append(np.arange(K) * sim.dt, duration)
        u_ff = np.ascontiguousarray(reference.feedforward_at(times), dtype=float)
        kind, params, coef = path.kernel_spec()
        if sim.compiled:
            model, fb = plant.compiled, sim.feedback
            lap, dynamics, plant_params = fixed_time_lap, model.dynamics_pointer, model.params
            feedback, feedback_params = fb.pointer, fb.params
        else:
            lap, plant_params, feedback_params = fixed_time_lap.py_func, np.zeros(0), np.zeros(0)
            dynamics, feedback = sim._python_functions(path)
        X, U, S, rows, status = lap(
            dynamics, plant_params, feedback, feedback_params,
            np.asarray(plant.position_indices, dtype=np.intp), x0, float(s_guess), kind,
            np.ascontiguousarray(params, dtype=float), np.ascontiguousarray(coef, dtype=float),
            u_ff, times, sim.projection_window, sim.projection_method == "golden",
            sim.max_path_distance if math.isfinite(sim.max_path_distance) else 1e300)
        trajectory = LapTrajectory(time=times[:rows].copy(), state=X[:rows].copy(),
                                   input=U[:rows].copy(), path_position=S[:rows].copy(),
                                   lap_time=duration if status == STATUS_OK else
                                   float(times[max(rows - 1, 0)]))
        if status != STATUS_OK:
            when = f"t={times[rows]:.3f} s" if rows <= K else "at the end"
            reason = {STATUS_DISTANCE: f"farther than {sim.max_path_distance:g} m from the "
                                       f"reference path",
                      STATUS_NONFINITE: "the state or the input is NaN or inf"}[status]
            raise PathLostError(f"path lost in a fixed-time lap at {when}: {reason}",
                                trajectory)
        return trajectory


class FixedTimeILC:
    """Fixed-time economic ILC updater: the LP of eqs. (21-26) lifted in time.

    Parameters
    ----------
    plant : Plant
        The time-domain model ``f`` (eq. 2), linearised in time (no ``ds/dt``).
    problem : EconomicProblem
        The same objective, region constraints and ``du`` limits as the flexible-time
        problem; a constraint at path position ``s_c`` is met at node ``s_c N``, reached at
        the time the schedule's first lap passed ``s_c``.
    n_steps : int
        N, the number of time steps of a lap (the path grid's N: the constraints' s must
        lie on the grid ``q / N``).
    lp_method : {'adjoint', 'full', 'sparse'}
        How the LP is built (:class:`EconomicLP`).
    feedforward_interpolation : {'linear', 'zoh'}
        How the feedforward is interpolated between the step middles.
    use_start_deviation : bool
        Use the deviation of the next lap's start state (``dx_0``) in the prediction.
    schedule : TimeSchedule, optional
        The node times; fixed from the first lap given to :meth:`update` if omitted.
    """

    def __init__(self, plant: Plant, problem: EconomicProblem, n_steps: int,
                 lp_method: str = "adjoint", feedforward_interpolation: str = "linear",
                 use_start_deviation: bool = True, schedule: TimeSchedule | None = None):
        if lp_method not in ("adjoint", "full", "sparse"):
            raise ConfigurationError(f"lp_method must be 'adjoint', 'full' or 'sparse', got "
                                     f"{lp_method!r}")
        if isinstance(problem.objective, LapObjective):
            raise ConfigurationError(
                "fixed-time ILC needs a LinearObjective (eq. 29 in time: weights on the states "
                "at the time nodes); a lap objective such as the lap time is linearised in the "
                "path domain, and a fixed-time lap's duration does not change")
        if feedforward_interpolation not in FEEDFORWARD_INTERPOLATIONS:
            raise ConfigurationError(f"feedforward_interpolation must be one of "
                                     f"{FEEDFORWARD_INTERPOLATIONS}")
        if int(n_steps) < 4:
            raise ConfigurationError(f"n_steps must be at least 4, got {n_steps}")
        self.plant, self.problem, self.n_steps = plant, problem, int(n_steps)
        self.lp_method, self.feedforward_interpolation = lp_method, feedforward_interpolation
        self.use_start_deviation = use_start_deviation
        # flown rows (NodeConstraint input_at='flown') on the feedforward as it is interpolated
        self.lp = EconomicLP(problem, self.n_steps, plant.n_states, plant.n_inputs,
                             feedforward_interpolation)
        self.sigma_nodes = np.arange(self.n_steps + 1) / self.n_steps
        self._weights = problem.objective.weights(self.n_steps, plant.n_states,
                                                  plant.n_inputs)
        if schedule is not None and schedule.n_steps != self.n_steps:
            raise ConfigurationError(f"the schedule has {schedule.n_steps} steps, the "
                                     f"updater {self.n_steps}")
        self.schedule = schedule

    def fix_schedule(self, lap: LapRecord, duration: float | None = None) -> TimeSchedule:
        """Fix the node times from a lap: its arrival times at the constraints' s.

        Parameters
        ----------
        lap : LapRecord
            A lap with path positions (e.g. flown by the flexible-time simulator, ending
            at s >= 1).
        duration : float, optional
            T, the lap's duration (s); default the time the lap reached s = 1
            (interpolated). The anchor of a constraint at s = 1 is T.

        Returns
        -------
        TimeSchedule
            Also stored as :attr:`schedule`.

        Raises
        ------
        FlexILCError
            If the lap has no path positions or does not reach s = 1.
        """
        if lap.path_position is None:
            raise FlexILCError("fixing a time schedule needs the lap's path positions")
        s = np.asarray(lap.path_position, dtype=float)
        if s[-1] < 1.0 or not (np.diff(s) > 0).all():
            raise FlexILCError(f"fixing a time schedule needs a lap that moves forward along "
                               f"its path to s = 1 (this one ends at s={s[-1]:.4f})")
        N = self.n_steps
        # the region constraints (boxes, windows) sit at path positions; node rows (corridor,
        # turn rate) hold at every node and anchor nothing
        anchors = sorted({grid_index(c.s, N, f"constraint {c.name!r}")
                          for c in self.problem.constraints
                          if isinstance(c, RegionConstraint)} - {0} | {N})
        times = np.interp(np.asarray(anchors) / N, s, lap.time)
        if duration is not None:
            times[-1] = float(duration)
        self.schedule = TimeSchedule.from_anchors(N, anchors, times)
        return self.schedule

    def linearize(self, lap: LapRecord) -> tuple[NDArray, NDArray, NDArray, NDArray]:
        """The lap on the time grid and the plant's ZOH model along it (eqs. 13-15 in time).

        Parameters
        ----------
        lap : LapRecord
            The lap, with sample times from its start covering [0, T] (:attr:`schedule`).

        Returns
        -------
        state_nodes : ndarray, shape (N+1, n)
            ``x^k(t_q)``, interpolated linearly in time.
        input_steps : ndarray, shape (N, m)
            The applied input at the step middles.
        Ad, Bd : ndarrays, shapes (N, n, n), (N, n, m)
            ``exp(A dt_q)`` and ``int_0^dt_q exp(A tau) dtau B`` with ``A, B = df/dx, df/du``
            at the step middle (state and input there).
        """
        if self.schedule is None:
            raise FlexILCError("no time schedule: fix it first (fix_schedule or update)")
        plant, schedule, N = self.plant, self.schedule, self.n_steps
        lap.validate(plant.n_states, plant.n_inputs)
        i, w = interpolation_weights(lap.time, np.concatenate([schedule.times,
                                                                schedule.step_middles]))
        states = interpolate(lap.state, i, w)
        x_nodes, x_steps = states[:N + 1], states[N + 1:]
        u_steps = interpolate(lap.input, i[N + 1:], w[N + 1:])
        # eq. (13-14) in time: the ZOH over each step's own length (exp(A dt) = exp((A dt) 1))
        A, B = plant.evaluate_jacobians(x_steps, u_steps)
        dt = schedule.step_lengths[:, None, None]
        Ad, Bd = zoh_discretize(np.asarray(A) * dt, np.asarray(B) * dt, 1.0)
        return x_nodes, u_steps, Ad, Bd

    def objective_value(self, state_nodes: NDArray, input_steps: NDArray) -> float:
        """``Psi_x x + Psi_u u`` of a lap on the time grid (eq. 21 with absolute values).

        Parameters
        ----------
        state_nodes : ndarray, shape (N+1, n)
            States at the node times.
        input_steps : ndarray, shape (N, m)
            Inputs on the steps.

        Returns
        -------
        float
        """
        wx, wu = self._weights
        return float(np.sum(wx * state_nodes) + np.sum(wu * input_steps))

    def update(self, lap: LapRecord, reference: Reference | TimeReference,
               next_initial_state: NDArray[np.float64] | None = None) -> ILCUpdate:
        """The next time-domain reference from one recorded lap.

        Parameters
        ----------
        lap : LapRecord
            The lap as flown, with sample times from its start (it must cover [0, T]).
        reference : Reference or TimeReference
            What the lap was flown with (a :class:`Reference` in path position for the
            first lap, which fixes the schedule when none is set; then the
            :class:`TimeReference` of the last update).
        next_initial_state : ndarray, shape (n,), optional
            Where the next lap starts; gives ``dx_0`` (zero if omitted).

        Returns
        -------
        ILCUpdate
            ``reference`` is a :class:`TimeReference`; ``s_nodes`` holds ``sigma = q / N``;
            the states and inputs are on the time grid; ``du_limit`` is the problem's (a
            fixed step), ``parameterization`` 'time' (the next path is parameterised by
            ``sigma``).

        Raises
        ------
        InfeasibleUpdateError
            If the LP has no optimal solution.
        """
        timings: dict[str, float] = {}
        t_start = time.perf_counter()
        if self.schedule is None:
            self.fix_schedule(lap, getattr(lap, "lap_time", None) or None)
        plant, schedule, N = self.plant, self.schedule, self.n_steps
        x_nodes, u_steps, Ad, Bd = self.linearize(lap)
        t_mid = schedule.step_middles
        dx0 = None
        if next_initial_state is not None and self.use_start_deviation:
            dx0 = plant.state_difference(next_initial_state, x_nodes[0])
        u_feedforward = None
        if self.problem.feedforward_change_limit is not None:
            if isinstance(reference, TimeReference):
                u_feedforward = reference.feedforward_at(t_mid)
            else:  # a lap flown in path position: its feedforward where it was at t_mid
                u_feedforward = reference.feedforward(
                    reparameterize(lap.time, lap.path_position[:, None], t_mid)[:, 0])
        # (an LP without verdict from the warm model is solved again inside EconomicLP)
        # an InputRateConstraint's rows on the time grid: |u_{q+1} - u_q| <= rate (t_{q+3/2}
        # - t_{q+1/2}), the fixed step middles' times
        lp = self.lp.solve(Ad, Bd, x_nodes, u_steps, dx0, self.lp_method, u_feedforward,
                           step_times=t_mid)
        timings["lp_solve"] = lp.solve_ms
        if not lp.success:
            raise InfeasibleUpdateError(
                f"fixed-time economic LP not solved: HiGHS status {lp.status!r}. "
                f"{lp.explain_infeasibility(plant.state_names)}", lp)
        predicted = x_nodes + lp.dx
        u_next = u_steps + lp.du
        path_next = path_through_prediction(predicted[:, list(plant.position_indices)])
        feedforward = Feedforward(u_next, 0.5 / N, 1.0 / N, self.feedforward_interpolation)
        timings["total"] = (time.perf_counter() - t_start) * 1e3
        return ILCUpdate(
            reference=TimeReference(path_next, feedforward, schedule), lp=lp,
            s_nodes=self.sigma_nodes, state_nominal=x_nodes, input_nominal=u_steps,
            state_predicted=predicted,
            nominal_objective=self.objective_value(x_nodes, u_steps),
            predicted_objective=self.objective_value(predicted, u_next), timings_ms=timings,
            du_limit=np.broadcast_to(np.asarray(self.problem.du_limit, dtype=float),
                                     (plant.n_inputs,)).copy(), parameterization="time")


def run_fixed_time_laps(
    simulator: ClosedLoopSimulator,
    ilc: FixedTimeILC,
    reference: Reference,
    initial_state: NDArray[np.float64],
    n_laps: int,
    mode: str = "discrete",
    on_lap: Callable[[LapResult], None] | None = None,
    *,
    keep_laps: int | None = None,
    on_update_error: str = "stop",
) -> RunResult:
    """Run fixed-time ILC: lap 1 in path position with ``reference``, then laps of fixed time.

    Lap 1 is flown by ``simulator`` as in :func:`~flexilc.core.run_laps` (it ends at s = 1)
    and fixes the schedule (its duration T and its arrival times at the constraints) unless
    ``ilc`` has one; every later lap lasts T, with the feedforward in time.

    Parameters
    ----------
    simulator : ClosedLoopSimulator
        The closed loop (plant, feedback, dt) of both kinds of lap.
    ilc : FixedTimeILC
    reference : Reference
        Lap 1's reference (nominal path and feedforward in s).
    initial_state : ndarray, shape (n,)
        Start state of lap 1 (and of every lap in discrete mode).
    n_laps : int
        Laps to fly, lap 1 included.
    mode : {'discrete', 'continuous'}
        'continuous': a lap starts in the state the last one ended in (at T).
    on_lap : callable, optional
        Called with each :class:`LapResult` as soon as it is complete.
    keep_laps : int, optional
        Keep only the last ``keep_laps`` laps in the result.
    on_update_error : {'stop', 'keep_feedforward'}
        As for :func:`~flexilc.core.run_laps`.

    Returns
    -------
    RunResult
        Every lap flown; an error or Ctrl-C stops the run without raising.
    """
    _check_run_arguments(mode, n_laps, on_update_error, keep_laps)
    x_init = np.asarray(initial_state, dtype=float)
    timed = FixedTimeSimulator(simulator)

    def fly(index, here, reference):
        if index > 1:
            return timed.simulate_lap(here.state, reference)
        trajectory = simulator.simulate_lap(here.state, reference)
        if ilc.schedule is None:
            ilc.fix_schedule(trajectory, trajectory.lap_time)
        return trajectory

    def starts(trajectory):
        following = trajectory.state[-1] if mode == "continuous" else x_init
        return following, LapStart(following)

    def failed(error, index):
        keep = on_update_error == "keep_feedforward"
        return keep, keep and index > 1  # lap 1's reference is not a time reference

    return _iterate_laps(RunResult(mode=mode), range(1, n_laps + 1), LapStart(x_init),
                         reference, fly, starts, ilc.update, failed, on_lap, keep_laps)
