"""Closed-loop simulation of one lap (Fig. 2): feedforward in s plus path-following feedback.

Fixed-step RK4 with the set-point held over each step. At every step the controller projects
the position onto the current reference path (eq. 4, bracket following the previous s),
looks up the feedforward there (Section II.C) and adds the feedback. A lap ends at the first
sample whose path position reaches 1 (the position wraps past the end of the path); that
sample is also the first of the next lap in continuous operation.

The loop is written once, as :func:`closed_loop_lap`. It runs compiled -- a lap at several
thousand times real time -- when the plant has a compiled model (:meth:`Plant.from_kernels`)
and the feedback is a :class:`CompiledFeedback`; with dynamics or feedback written in plain
Python the same source runs uncompiled, with the same results (to rounding).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from dataclasses import dataclass, fields

import numpy as np
from numba import types
from numpy.typing import ArrayLike, NDArray

from .compiled import (
    FEEDBACK_SIGNATURE,
    FEEDBACK_WORK_SIZE,
    DynamicsFunction,
    FeedbackFunction,
    FunctionPointer,
    as_dispatcher,
    typed_kernel,
)
from .errors import ConfigurationError, PathLostError
from .kernels import (
    feedforward_eval,
    locate_on_path,
    rk4_advance,
    rk4_endpoint,
    rk4_midpoint,
    rk4_update,
    wrap_angles,
)
from .lap import LapRecord
from .paths import Path
from .plant import Plant
from .reference import Reference

__all__ = ["FeedbackLaw", "CompiledFeedback", "LapTrajectory", "ClosedLoopSimulator",
           "LapDisturbance",
           "closed_loop_lap", "feedback_jacobians", "wrap_angle", "rk4_step"]

FeedbackLaw = Callable[[NDArray[np.float64], float, Path], NDArray[np.float64]]
"""``feedback(x, s, path) -> u_fb``; must vanish when ``x`` is on ``path`` at ``s``.

The type of the path-following feedback a :class:`ClosedLoopSimulator` adds to the
feedforward, ``u = u_ff(s) + u_fb`` (Fig. 2): any callable with this signature (a function,
or an object with ``__call__`` such as the AWE case's ``PurePursuit``). It must vanish on the
path so that, on the path, the applied input is the feedforward the ILC optimised.

Parameters
----------
x : ndarray, shape (n,)
    Current state of the plant.
s : float
    Its path position on ``path`` (eq. 4), continuous (may leave [0, 1) near the lap ends).
path : Path
    The reference path the lap is flown on.

Returns
-------
u_fb : ndarray, shape (m,)
    Feedback input, added to ``u_ff(s)``.
"""


@dataclass(frozen=True)
class CompiledFeedback:
    """A feedback law written as a kernel of :data:`~flexilc.core.compiled.FEEDBACK_SIGNATURE`.

    The simulator passes it to the compiled lap loop as a function pointer; called from
    Python it is an ordinary :data:`FeedbackLaw` (the same compiled code), so there is one
    definition of the law for both.

    Parameters
    ----------
    function : typed_kernel or numba dispatcher
        ``feedback(x, s, path_kind, path_params, path_coef, params, work, out)``, compiled
        with ``@typed_kernel(FEEDBACK_SIGNATURE)``; writes ``u_fb`` (m,) into
        ``out`` (``work``: scratch of ``FEEDBACK_WORK_SIZE`` floats) and must vanish on the
        path.
    params : array_like
        Its constants (gains, leads), passed as ``params``.
    n_inputs : int
        m, the length of ``u_fb``.
    """

    function: Callable
    params: ArrayLike
    n_inputs: int

    def __post_init__(self) -> None:
        object.__setattr__(self, "function", as_dispatcher(self.function))
        object.__setattr__(self, "params", np.ascontiguousarray(self.params, dtype=float)
                           .reshape(-1))

    @functools.cached_property
    def pointer(self) -> FunctionPointer:
        """``function`` as the compiled lap loop takes it (its address looked up once)."""
        return FunctionPointer(self.function, FEEDBACK_SIGNATURE)

    def __call__(self, x: NDArray, s: float, path: Path) -> NDArray[np.float64]:
        """``u_fb`` at state ``x``, path position ``s`` on ``path``, shape (m,).

        Parameters
        ----------
        x : ndarray, shape (n,)
            State.
        s : float
            Its path position on ``path``.
        path : Path
            The reference path.

        Returns
        -------
        ndarray, shape (m,)
        """
        kind, params, coef = path.kernel_spec()
        out = np.zeros(self.n_inputs)
        self.function(np.ascontiguousarray(x, dtype=float), float(s), kind,
                      np.ascontiguousarray(params, dtype=float),
                      np.ascontiguousarray(coef, dtype=float), self.params,
                      np.zeros(FEEDBACK_WORK_SIZE), out)
        return out


def wrap_angle(angle):
    """Angle(s) wrapped to [-pi, pi) (the compiled :func:`flexilc.core.kernels.wrap_angle`).

    Parameters
    ----------
    angle : float or ndarray
        Angle(s) (rad), any real value.

    Returns
    -------
    float or ndarray
        ``angle - 2 pi k`` in [-pi, pi), same shape as ``angle``.
    """
    a = np.asarray(angle, dtype=float)
    out = wrap_angles(np.ascontiguousarray(a.reshape(-1))).reshape(a.shape)
    return float(out) if out.ndim == 0 else out


def rk4_step(dynamics, x: NDArray, u: NDArray, dt: float) -> NDArray:
    """One classical Runge-Kutta step of ``x_dot = f(x, u)`` with ``u`` held.

    The numpy face of :func:`~flexilc.core.kernels.rk4_advance`, the one RK4 of flexilc.

    Parameters
    ----------
    dynamics : callable
        ``f(x, u) -> x_dot`` (eq. 2), e.g. :attr:`Plant.dynamics`.
    x : ndarray, shape (n,)
        State at the start of the step.
    u : ndarray, shape (m,)
        Input, held constant over the step (zero-order hold of the set-point).
    dt : float
        Step length (s).

    Returns
    -------
    ndarray, shape (n,)
        State after ``dt``.
    """
    def f(z, v, _params, out):
        out[0] = np.asarray(dynamics(z[0], v), float).reshape(-1)

    z = [np.asarray(x, dtype=float)]  # one slot for the state: numpy's vector arithmetic
    rk4_advance(f, z, u, None, dt, *[[None] for _ in range(5)])
    return z[0]


STATUS_OK, STATUS_DISTANCE, STATUS_TIME, STATUS_NONFINITE = 0, 1, 2, 3


def _vector(values, dtype=float) -> NDArray:
    return np.ascontiguousarray(np.asarray(values, dtype=dtype).reshape(-1))


@dataclass(frozen=True)
class LapDisturbance:
    """What disturbs one lap flown by :meth:`ClosedLoopSimulator.simulate_disturbed_lap`.

    Every part is off when its array is empty (the default), and the compiled loop then does
    exactly the undisturbed arithmetic. :mod:`flexilc.core.disturbance` draws these per lap.

    Parameters
    ----------
    noise : array_like, shape (R, n)
        Measurement noise: recorded row ``i`` of the lap is measured as the true state plus
        ``noise[i % R]``; the projection on the path, the feedforward look-up and the
        feedback use the measured state. R = 0: no noise.
    param_index : array_like of int, shape (P,)
        Entries of the plant's compiled parameter vector (:attr:`CompiledModel.params`) that
        vary along the lap; P = 0: none.
    param_values : array_like, shape (R_p, P)
        Their values over step ``k`` of the lap (``t = k dt``; row ``min(k, R_p - 1)``).
    rate_max : array_like, shape (m,) or (0,)
        Actuator rate limit of each input (per second; inf: none). Length 0: no actuator,
        the plant receives the commanded input.
    saturation : array_like, shape (m,) or (0,)
        Actuator saturation: input j stays within ``saturation[j]`` of its centre (inf:
        none).
    saturation_state : array_like of int, shape (m,) or (0,)
        Centre of input j's saturation: the true state ``saturation_state[j]`` (e.g. a
        heading set-point within a bound of the heading), or 0 where negative.
    """

    noise: ArrayLike = ()
    param_index: ArrayLike = ()
    param_values: ArrayLike = ()
    rate_max: ArrayLike = ()
    saturation: ArrayLike = ()
    saturation_state: ArrayLike = ()

    def __post_init__(self) -> None:
        noise = np.ascontiguousarray(np.asarray(self.noise, dtype=float))
        index = _vector(self.param_index, np.intp)
        values = np.ascontiguousarray(np.asarray(self.param_values, dtype=float))
        if noise.size == 0:
            noise = np.zeros((0, 1))
        if index.size == 0:
            values = np.zeros((0, 0))
        elif values.ndim == 1:
            values = values.reshape(-1, 1) if index.size == 1 else values.reshape(1, -1)
        object.__setattr__(self, "noise", noise)
        object.__setattr__(self, "param_index", index)
        object.__setattr__(self, "param_values", np.ascontiguousarray(values))
        for name in ("rate_max", "saturation"):
            object.__setattr__(self, name, _vector(getattr(self, name)))
        object.__setattr__(self, "saturation_state", _vector(self.saturation_state, np.intp))

    @property
    def active(self) -> bool:
        """Whether any part is on (any array not empty: noise, varying parameters, an
        actuator, or a part added later): the lap loop without the disturbed world's
        branches flies the lap otherwise."""
        return any(np.size(getattr(self, f.name)) for f in fields(self))

    def check(self, n_states: int, n_inputs: int, n_params: int | None) -> None:
        """Shapes against a plant of ``n_states`` states, ``n_inputs`` inputs and
        ``n_params`` compiled parameters (None: a Python plant, which has none).

        Parameters
        ----------
        n_states, n_inputs : int
            n and m of the plant.
        n_params : int or None
            Length of the plant's compiled parameter vector.

        Raises
        ------
        ConfigurationError
            Naming the part whose shape does not fit, or a value that is not allowed.
        """
        if self.noise.shape[0] and (self.noise.ndim != 2 or self.noise.shape[1] != n_states
                                    or not np.isfinite(self.noise).all()):
            raise ConfigurationError(f"LapDisturbance.noise must be finite, of shape (R, "
                                     f"{n_states}), got shape {self.noise.shape}")
        if self.param_index.size:
            if n_params is None:
                raise ConfigurationError("LapDisturbance: varying plant parameters needs a "
                                         "plant with a compiled model (Plant.from_kernels)")
            if self.param_index.min() < 0 or self.param_index.max() >= n_params:
                raise ConfigurationError(f"LapDisturbance.param_index {self.param_index.tolist()}"
                                         f" is outside the plant's {n_params} parameters")
            if (self.param_values.ndim != 2 or self.param_values.shape[0] < 1
                    or self.param_values.shape[1] != self.param_index.size
                    or not np.isfinite(self.param_values).all()):
                raise ConfigurationError(f"LapDisturbance.param_values must be finite, of shape "
                                         f"(R, {self.param_index.size}), got shape "
                                         f"{self.param_values.shape}")
        actuator = (self.rate_max, self.saturation, self.saturation_state)
        if any(a.size for a in actuator):
            if any(a.shape != (n_inputs,) for a in actuator):
                raise ConfigurationError(f"LapDisturbance: rate_max, saturation and "
                                         f"saturation_state need one value per input "
                                         f"({n_inputs}), got shapes "
                                         f"{[a.shape for a in actuator]}")
            if not (self.rate_max > 0).all() or not (self.saturation > 0).all():
                raise ConfigurationError(f"LapDisturbance: rate_max and saturation must be "
                                         f"positive (inf: no bound), got "
                                         f"{self.rate_max.tolist()}, {self.saturation.tolist()}")
            if self.saturation_state.max() >= n_states:
                raise ConfigurationError(f"LapDisturbance.saturation_state "
                                         f"{self.saturation_state.tolist()}: the plant has "
                                         f"{n_states} states")


_UNDISTURBED = LapDisturbance()

_LAP_SIGNATURE = types.Tuple((types.float64[::1], types.float64[:, ::1], types.float64[:, ::1],
                              types.float64[::1], types.int64, types.int64,
                              types.float64[:, ::1], types.float64[::1], types.float64[:, ::1]))(
    DynamicsFunction, types.float64[::1], FeedbackFunction, types.float64[::1],
    types.intp[::1], types.float64[::1], types.float64, types.float64[::1], types.float64[::1],
    types.boolean, types.int64, types.float64[::1], types.float64[:, :, ::1],
    types.float64[:, ::1], types.float64, types.float64, types.int64,
    types.float64, types.float64, types.boolean, types.int64, types.float64,
    types.float64[:, ::1], types.intp[::1], types.float64[:, ::1], types.float64[::1],
    types.float64[::1], types.intp[::1])


def _lap_loop(disturbed: bool):
    """The closed-loop lap of :class:`ClosedLoopSimulator`, written once, specialised.

    ``disturbed`` is a constant of the kernel (a closure variable): with False numba
    prunes every ``if disturbed ...`` branch before typing it, so the kernel of the
    undisturbed lap compiles without the disturbed world (0.7 s less on an empty
    cache) and does the same arithmetic as the full kernel given empty disturbance
    arrays; True keeps every option.

    Parameters
    ----------
    disturbed : bool
        Whether the kernel flies the disturbance arguments (else it ignores them).

    Returns
    -------
    callable
        The loop's source, :func:`closed_loop_lap`, to compile.
    """

    def closed_loop_lap(dynamics, plant_params, feedback, feedback_params, pos, x0, s_guess,
                        lead_state, lead_input, has_lead, path_kind, path_params, path_coef,
                        ff_values, ff_s0, ff_ds, ff_mode, dt, window, golden, max_steps,
                        max_distance, noise, param_index, param_values, rate_max, saturation,
                        saturation_state):  # pragma: no cover - compiled (its py_func is tested)
        """Fly one lap of the closed loop (Fig. 2): the loop of :class:`ClosedLoopSimulator`.

        Written once: compiled when the plant's dynamics and the feedback are kernels of
        :data:`~flexilc.core.compiled.DYNAMICS_SIGNATURE` and
        :data:`~flexilc.core.compiled.FEEDBACK_SIGNATURE` (passed as function pointers), and run
        as plain Python (``closed_loop_lap.py_func``) with Python callables of the same
        signatures otherwise.

        At each step ``t = k dt`` the position is projected on the reference path near the last
        path position (eq. 4; Newton, or golden section with ``golden``), the lap ends at the
        first sample with ``s >= 1`` (recorded), the input ``u = u_ff(s) + u_fb(x, s)`` is held
        over the step and the state advances by classical RK4.

        The last six arguments disturb the lap (:class:`LapDisturbance`; each part is off when
        its array is empty, and the loop then does exactly the undisturbed arithmetic): the
        controller sees the state plus ``noise`` (projection, feedforward look-up and feedback
        all use the measured state), the actuator rate-limits and saturates the commanded input
        before the plant receives it, and the plant's parameters ``param_index`` take the values
        of ``param_values`` (a row per step, the last row held) along the lap.

        Parameters
        ----------
        dynamics, plant_params : function, ndarray
            ``dynamics(x, u, plant_params, out)`` writes ``f(x, u)``.
        feedback, feedback_params : function, ndarray
            ``feedback(x, s, path_kind, path_params, path_coef, feedback_params, work, out)``
            writes ``u_fb`` (``work``: scratch of ``FEEDBACK_WORK_SIZE`` floats).
        pos : ndarray of intp, shape (d,)
            Indices of the position states, in the path's coordinate order.
        x0 : ndarray, shape (n,)
            Start state.
        s_guess : float
            Centre of the first projection bracket.
        lead_state, lead_input : ndarray, shapes (n,), (m,)
            The previous lap's last step (with ``has_lead``), recorded first at ``t = -dt``.
        has_lead : bool
            Whether to record the lead-in row.
        path_kind, path_params, path_coef :
            The reference path (``Path.kernel_spec()``).
        ff_values, ff_s0, ff_ds, ff_mode :
            The feedforward (``Feedforward.values, s0, ds, mode``).
        dt : float
            RK4 step (s).
        window : float
            Projection bracket half-width (path variable).
        golden : bool
            Project by golden section instead of Newton.
        max_steps : int
            Steps after which the lap counts as lost (the lap time limit over ``dt``).
        max_distance : float
            Distance from the path beyond which the path counts as lost.
        noise : ndarray, shape (R, n)
            Measurement noise added to the state of recorded row ``i`` (row ``i % R``); R = 0:
            the controller sees the true state.
        param_index : ndarray of intp, shape (P,)
            Entries of ``plant_params`` that vary along the lap (P = 0: none).
        param_values : ndarray, shape (R_p, P)
            Their values over step ``k`` (row ``min(k, R_p - 1)``).
        rate_max, saturation : ndarray, shape (m,) or (0,)
            Actuator: the input the plant receives moves by at most ``rate_max * dt`` a step
            (from the lead-in input, or the first command) and stays within ``saturation`` of
            its centre (inf: no bound). Length 0: no actuator, the plant receives the command.
        saturation_state : ndarray of intp, shape (m,) or (0,)
            The centre of input j's saturation: state ``saturation_state[j]`` (true state), or
            0 where it is negative.

        Returns
        -------
        time, state, input, path_position : ndarrays, rows ``[:rows]`` valid
            The true state, the commanded input and the measured path position.
        rows : int
        status : int
            ``STATUS_OK``; ``STATUS_DISTANCE``, ``STATUS_TIME`` or ``STATUS_NONFINITE`` (state
            or input not finite) when the lap was stopped one step after the last row.
        measured_state, true_path_position, plant_input : ndarrays, rows ``[:rows]`` valid
            The state the controller saw, the true state's path position and the input the
            plant received (the same arrays as ``state``, ``path_position``, ``input`` when
            there is no noise or no actuator).
        """
        n = x0.shape[0]
        m = ff_values.shape[1]
        d = pos.shape[0]
        cap = max_steps + 2
        T = np.empty(cap)
        X = np.empty((cap, n))
        U = np.empty((cap, m))
        S = np.empty(cap)
        p = np.empty(d)
        d1 = np.empty(d)
        d2 = np.empty(d)
        e1 = np.empty(d)
        e2 = np.empty(d)
        e3 = np.empty(d)
        r = np.empty(d)
        ff = np.empty(m)
        fb = np.empty(m)
        work = np.zeros(FEEDBACK_WORK_SIZE)
        u = np.empty(m)
        x = np.empty(n)
        xt = np.empty(n)
        k1 = np.empty(n)
        k2 = np.empty(n)
        k3 = np.empty(n)
        k4 = np.empty(n)
        n_noise = noise.shape[0]
        has_noise = n_noise > 0
        has_schedule = param_index.shape[0] > 0
        has_actuator = rate_max.shape[0] > 0
        Y = np.empty((cap, n)) if disturbed and has_noise else X
        ST = np.empty(cap) if disturbed and has_noise else S
        UA = np.empty((cap, m)) if disturbed and has_actuator else U
        xm = np.empty(n) if disturbed and has_noise else x  # the state the controller sees
        ua = np.empty(m) if disturbed and has_actuator else u  # the input the plant receives
        pp = plant_params.copy() if disturbed and has_schedule else plant_params
        rt = np.empty(d)
        for i in range(n):
            x[i] = x0[i]
        first = 1 if has_lead else 0
        if disturbed and has_noise:
            for i in range(n):
                xm[i] = x[i] + noise[first % n_noise, i]
        for e in range(d):
            r[e] = xm[pos[e]]
        s = locate_on_path(path_kind, path_params, path_coef, r, s_guess, window, golden, p, d1, d2)
        s_true = s
        if disturbed and has_noise:
            for e in range(d):
                rt[e] = x[pos[e]]
            s_true = locate_on_path(path_kind, path_params, path_coef, rt, s_guess, window, golden,
                                    e1, e2, e3)
        if disturbed and has_actuator:
            for j in range(m):
                ua[j] = lead_input[j]
        row = 0
        if has_lead:
            for e in range(d):
                r[e] = lead_state[pos[e]]
            T[0] = -dt
            for i in range(n):
                X[0, i] = lead_state[i]
            for j in range(m):
                U[0, j] = lead_input[j]
            if disturbed and has_noise:
                for e in range(d):
                    rt[e] = r[e]
                for i in range(n):
                    Y[0, i] = lead_state[i] + noise[0, i]
                for e in range(d):
                    r[e] = Y[0, pos[e]]
                ST[0] = locate_on_path(path_kind, path_params, path_coef, rt, s_true, window,
                                       golden, e1, e2, e3)
            if disturbed and has_actuator:
                for j in range(m):
                    UA[0, j] = lead_input[j]
            S[0] = locate_on_path(path_kind, path_params, path_coef, r, s, window, golden, e1, e2,
                                  e3)
            row = 1
        step = 0
        status = STATUS_OK
        while True:
            t = step * dt
            finite = True
            if disturbed and has_noise:
                for i in range(n):
                    xm[i] = x[i] + noise[row % n_noise, i]
            for i in range(n):
                finite = finite and math.isfinite(x[i])
                if i < d:
                    r[i] = xm[pos[i]]
            if not finite:
                status = STATUS_NONFINITE
                break
            if step > 0:
                s = locate_on_path(path_kind, path_params, path_coef, r, s, window, golden, p, d1,
                                   d2)
                if disturbed and has_noise:
                    for e in range(d):
                        rt[e] = x[pos[e]]
                    s_true = locate_on_path(path_kind, path_params, path_coef, rt, s_true, window,
                                            golden, e1, e2, e3)
            dist = 0.0
            for e in range(d):
                dist += (r[e] - p[e]) * (r[e] - p[e])
            if math.sqrt(dist) > max_distance:
                status = STATUS_DISTANCE
                break
            if step > max_steps:
                status = STATUS_TIME
                break
            feedforward_eval(ff_values, ff_s0, ff_ds, ff_mode, s, ff)
            feedback(xm, s, path_kind, path_params, path_coef, feedback_params, work, fb)
            for j in range(m):
                u[j] = ff[j] + fb[j]
                finite = finite and math.isfinite(u[j])
            if not finite:
                status = STATUS_NONFINITE
                break
            if disturbed and has_actuator:
                for j in range(m):
                    previous = u[j] if step == 0 and not has_lead else ua[j]
                    limit = rate_max[j] * dt
                    value = previous + min(max(u[j] - previous, -limit), limit)
                    centre = x[saturation_state[j]] if saturation_state[j] >= 0 else 0.0
                    ua[j] = min(max(value, centre - saturation[j]), centre + saturation[j])
                    UA[row, j] = ua[j]
            T[row] = t
            for i in range(n):
                X[row, i] = x[i]
            for j in range(m):
                U[row, j] = u[j]
            S[row] = s
            if disturbed and has_noise:
                for i in range(n):
                    Y[row, i] = xm[i]
                ST[row] = s_true
            row += 1
            if s >= 1.0:
                break
            if disturbed and has_schedule:
                k = min(step, param_values.shape[0] - 1)
                for j in range(param_index.shape[0]):
                    pp[param_index[j]] = param_values[k, j]
            # kernels.rk4_advance's step, the input held (spelled out: its docstring says why)
            dynamics(x, ua, pp, k1)
            rk4_midpoint(x, dt, k1, xt)
            dynamics(xt, ua, pp, k2)
            rk4_midpoint(x, dt, k2, xt)
            dynamics(xt, ua, pp, k3)
            rk4_endpoint(x, dt, k3, xt)
            dynamics(xt, ua, pp, k4)
            rk4_update(x, dt, k1, k2, k3, k4)
            step += 1
        return T, X, U, S, row, status, Y, ST, UA

    return closed_loop_lap


closed_loop_lap = typed_kernel(_LAP_SIGNATURE)(_lap_loop(True))
# the default run's lap: the same loop without the disturbed world's branches
_undisturbed_lap = typed_kernel(_LAP_SIGNATURE)(_lap_loop(False))


@typed_kernel(types.float64[:, :, ::1](FeedbackFunction, types.float64[::1],
                                        types.float64[:, ::1], types.float64[::1], types.int64,
                                        types.float64[::1], types.float64[:, :, ::1],
                                        types.int64))
def feedback_jacobian_rows(feedback, params, x, s, kind, path_params, path_coef,
                           m):  # pragma: no cover - compiled
    """``d u_fb / dx`` at each row of ``x`` (path position ``s`` held), central differences.

    The step of state ``j`` is ``6e-6 max(1, |x_j|)`` (about the cube root of machine
    epsilon, as :func:`~flexilc.core.plant.finite_difference_jacobians`).

    Parameters
    ----------
    feedback, params : function, ndarray
        A feedback kernel of :data:`~flexilc.core.compiled.FEEDBACK_SIGNATURE` and its
        constants.
    x : ndarray, shape (K, n)
        States.
    s : ndarray, shape (K,)
        Their path positions on the reference path.
    kind, path_params, path_coef :
        The reference path (``Path.kernel_spec()``).
    m : int
        Number of inputs.

    Returns
    -------
    ndarray, shape (K, m, n)
    """
    K, n = x.shape
    out = np.empty((K, m, n))
    xk = np.empty(n)
    plus = np.empty(m)
    minus = np.empty(m)
    work = np.zeros(FEEDBACK_WORK_SIZE)
    for k in range(K):
        for i in range(n):
            xk[i] = x[k, i]
        for j in range(n):
            h = 6e-6 * max(1.0, abs(xk[j]))
            xk[j] = x[k, j] + h
            feedback(xk, s[k], kind, path_params, path_coef, params, work, plus)
            xk[j] = x[k, j] - h
            feedback(xk, s[k], kind, path_params, path_coef, params, work, minus)
            xk[j] = x[k, j]
            for i in range(m):
                out[k, i, j] = (plus[i] - minus[i]) / (2.0 * h)
    return out


def feedback_jacobians(feedback: FeedbackLaw, x: NDArray, s: NDArray, path: Path,
                       n_inputs: int) -> NDArray[np.float64]:
    """``K = d u_fb / dx`` of a feedback law at states ``x`` with path positions ``s``.

    Central differences with the path position held (the path-domain deviation is at the
    same s); one compiled pass for a :class:`CompiledFeedback`, a Python loop otherwise.

    Parameters
    ----------
    feedback : FeedbackLaw
        The law (``feedback(x, s, path) -> u_fb``).
    x : ndarray, shape (K, n)
        States (on or near ``path``).
    s : ndarray, shape (K,)
        Their path positions.
    path : Path
        The reference path.
    n_inputs : int
        m.

    Returns
    -------
    ndarray, shape (K, m, n)
    """
    x = np.ascontiguousarray(x, dtype=float)
    s = np.ascontiguousarray(s, dtype=float)
    if isinstance(feedback, CompiledFeedback):
        kind, params, coef = path.kernel_spec()
        return feedback_jacobian_rows(feedback.pointer, feedback.params, x, s, kind,
                                      np.ascontiguousarray(params, dtype=float),
                                      np.ascontiguousarray(coef, dtype=float), n_inputs)
    K, n = x.shape
    out = np.empty((K, n_inputs, n))
    for k in range(K):
        for j in range(n):
            h = 6e-6 * max(1.0, abs(x[k, j]))
            up, down = x[k].copy(), x[k].copy()
            up[j] += h
            down[j] -= h
            out[k, :, j] = (np.asarray(feedback(up, s[k], path), dtype=float)
                            - np.asarray(feedback(down, s[k], path), dtype=float)) / (2 * h)
    return out


@dataclass
class LapTrajectory(LapRecord):
    """A simulated lap: a :class:`LapRecord` with its lap time.

    Row ``i`` holds the state at ``time[i]`` and the input applied from ``time[i]`` to
    ``time[i] + dt``. The last row is the boundary sample (path position >= 1). When the lap
    followed another one (continuous operation), row 0 is the previous lap's last step,
    re-projected onto this lap's path, at ``time = -dt``: ``n_lead_in`` is then 1.

    Parameters
    ----------
    time : ndarray, shape (M,)
        Sample times (s), 0 at the lap's start state (``-dt`` for a lead-in row).
    state : ndarray, shape (M, n)
        States ``x(t)``.
    input : ndarray, shape (M, m)
        Applied inputs ``u(t) = u_ff(s) + u_fb``, each held until the next sample.
    path_position : ndarray, shape (M,)
        Path position ``s(t)`` on the lap's reference path (eq. 4), continuous (unwrapped):
        the boundary sample has ``s >= 1``; a lead-in row lies just before the start.
    lap_time : float
        Time (s) of the boundary sample: the duration of the lap.
    n_lead_in : int
        Number of lead-in rows before the lap start (0, or 1 in continuous operation).
    """

    lap_time: float = 0.0
    n_lead_in: int = 0

    @property
    def in_lap(self) -> slice:
        """Rows of this lap proper: ``0 <= t < lap_time`` (boundary and lead-in excluded)."""
        return slice(self.n_lead_in, len(self.time) - 1)


class ClosedLoopSimulator:
    """Simulate laps of ``plant`` under feedforward plus ``feedback``.

    Parameters
    ----------
    plant : Plant
    feedback : FeedbackLaw
        ``feedback(x, s, path) -> u_fb``, vanishing on the reference path; a
        :class:`CompiledFeedback` for the compiled loop.
    dt : float
        Integration step (s); the set-point is held over each step.
    projection_window : float
        Half-width of the local projection bracket in path variable.
    projection_method : {'newton', 'golden'}
    max_lap_time : float
        A lap taking longer than this (s) raises :class:`PathLostError`.
    max_path_distance : float
        Distance from the reference path (m) beyond which the path counts as lost.
    compiled : bool, optional
        Fly the lap on the compiled loop. Default (None): whenever the plant has a compiled
        model and the feedback is a :class:`CompiledFeedback`; True requires them; False
        runs the loop's Python source (for checking, or with a Python feedback).
    """

    def __init__(
        self,
        plant: Plant,
        feedback: FeedbackLaw,
        dt: float = 0.005,
        projection_window: float = 0.02,
        projection_method: str = "newton",
        max_lap_time: float = 600.0,
        max_path_distance: float = math.inf,
        compiled: bool | None = None,
    ) -> None:
        if not dt > 0:
            raise ConfigurationError(f"dt must be positive, got {dt}")
        if not 0 < projection_window < 0.5:
            raise ConfigurationError(f"projection_window must be in (0, 0.5), "
                                     f"got {projection_window}")
        if not max_lap_time > 0 or not max_path_distance > 0:
            raise ConfigurationError("max_lap_time and max_path_distance must be positive")
        if projection_method not in ("newton", "golden"):
            raise ConfigurationError(f"projection_method must be 'newton' or 'golden', "
                                     f"got {projection_method!r}")
        can_compile = plant.compiled is not None and isinstance(feedback, CompiledFeedback)
        if compiled and not can_compile:
            raise ConfigurationError(
                "compiled=True needs a plant built with Plant.from_kernels and a "
                "CompiledFeedback (README: 'Your own plant, compiled')")
        self.plant = plant
        self.feedback = feedback
        self.dt = float(dt)
        self.projection_window = float(projection_window)
        self.projection_method = projection_method
        self.max_lap_time = float(max_lap_time)
        self.max_path_distance = float(max_path_distance)
        self.compiled = can_compile if compiled is None else bool(compiled)

    def simulate_lap(
        self,
        x0: NDArray[np.float64],
        reference: Reference,
        s_guess: float = 0.0,
        lead_in: tuple[NDArray, NDArray] | None = None,
    ) -> LapTrajectory:
        """Fly one lap from ``x0`` until the path position reaches 1.

        Parameters
        ----------
        x0 : ndarray, shape (n,)
        reference : Reference
        s_guess : float
            Where on the path ``x0`` is expected (centre of the first projection bracket).
        lead_in : (state, input), optional
            The previous lap's last step, prepended (re-projected on this path) so that the
            lap can be re-parameterised at s = 0.

        Raises
        ------
        PathLostError
            If the system strays farther than ``max_path_distance`` from the path, the lap
            exceeds ``max_lap_time`` or the state or input stops being finite; the error
            carries the samples so far.
        """
        return self.simulate_disturbed_lap(x0, reference, s_guess, lead_in)[0]

    def simulate_disturbed_lap(
        self,
        x0: NDArray[np.float64],
        reference: Reference,
        s_guess: float = 0.0,
        lead_in: tuple[NDArray, NDArray] | None = None,
        disturbance: LapDisturbance | None = None,
    ) -> tuple[LapTrajectory, LapTrajectory]:
        """Fly one lap under ``disturbance``: the lap as measured and the lap as flown.

        Parameters
        ----------
        x0 : ndarray, shape (n,)
            True start state.
        reference : Reference
        s_guess : float
            Where on the path ``x0`` is expected.
        lead_in : (state, input), optional
            The previous lap's last step as flown (true state, input the plant received).
        disturbance : LapDisturbance, optional
            Measurement noise, actuator limits and time-varying plant parameters of this
            lap; None (or :class:`LapDisturbance` with every part empty) flies the
            undisturbed lap.

        Returns
        -------
        measured : LapTrajectory
            What the controller saw: the measured states, the commanded inputs and the
            path positions it computed from the measurements (the lap ends at its first
            measured ``s >= 1``).
        flown : LapTrajectory
            What happened: the true states, the inputs the plant received and the true
            states' path positions, at the same times. Without noise or actuator the
            arrays are shared with ``measured`` (the same object when undisturbed).

        Raises
        ------
        PathLostError
            As :meth:`simulate_lap`; the error carries the measured samples so far.
        """
        plant, path, ff = self.plant, reference.path, reference.feedforward
        n, m = plant.n_states, plant.n_inputs
        x0 = np.ascontiguousarray(x0, dtype=float)
        if x0.shape != (n,):
            raise ConfigurationError(f"start state must have shape ({n},), got {x0.shape}")
        if ff.values.shape[1] != m:
            raise ConfigurationError(f"the feedforward has {ff.values.shape[1]} inputs, the "
                                     f"plant {m}")
        if path.dim != len(plant.position_indices):
            raise ConfigurationError(f"the path has {path.dim} coordinates, the plant "
                                     f"{len(plant.position_indices)} position states")
        disturbance = disturbance or _UNDISTURBED
        disturbance.check(n, m, None if plant.compiled is None else len(plant.compiled.params))
        kind, params, coef = path.kernel_spec()
        if lead_in is not None:
            lead_state = np.ascontiguousarray(lead_in[0], dtype=float).reshape(n)
            lead_input = np.ascontiguousarray(lead_in[1], dtype=float).reshape(m)
        else:
            lead_state, lead_input = np.zeros(n), np.zeros(m)
        max_steps = int(math.ceil(self.max_lap_time / self.dt))
        if self.compiled:
            model, fb = plant.compiled, self.feedback
            lap = closed_loop_lap if disturbance.active else _undisturbed_lap
            dynamics, plant_params = model.dynamics_pointer, model.params
            feedback, feedback_params = fb.pointer, fb.params
        else:
            lap, plant_params, feedback_params = closed_loop_lap.py_func, np.zeros(0), np.zeros(0)
            dynamics, feedback = self._python_functions(path)
            if len(disturbance.param_index):  # the kernel itself, with its parameters
                dynamics, plant_params = plant.compiled.dynamics, plant.compiled.params
        T, X, U, S, rows, status, Y, ST, UA = lap(
            dynamics, plant_params, feedback, feedback_params,
            np.asarray(plant.position_indices, dtype=np.intp), x0, float(s_guess),
            lead_state, lead_input, lead_in is not None, kind,
            np.ascontiguousarray(params, dtype=float), np.ascontiguousarray(coef, dtype=float),
            ff.values, float(ff.s0), float(ff.ds), ff.mode, self.dt, self.projection_window,
            self.projection_method == "golden", max_steps,
            self.max_path_distance if math.isfinite(self.max_path_distance) else 1e300,
            disturbance.noise, disturbance.param_index, disturbance.param_values,
            disturbance.rate_max, disturbance.saturation, disturbance.saturation_state)
        has_lead = lead_in is not None
        time_s = T[:rows].copy()
        lap_time = float(T[rows - 1]) if rows else 0.0
        trajectory = LapTrajectory(
            time=time_s, state=Y[:rows].copy(), input=U[:rows].copy(),
            path_position=S[:rows].copy(), lap_time=lap_time, n_lead_in=int(has_lead))
        if status != STATUS_OK:
            # the loop stops before recording the failing step: one step after the last row
            t_fail = trajectory.time[-1] + self.dt if rows > has_lead else 0.0
            where = (f"t={t_fail:.3f} s, just after s={trajectory.path_position[-1]:.4f}"
                     if rows > has_lead else "at the start")
            reason = {STATUS_DISTANCE: f"farther than {self.max_path_distance:g} m from the "
                                       f"reference path",
                      STATUS_TIME: f"lap not finished within {self.max_lap_time:g} s",
                      STATUS_NONFINITE: "the state or the input is NaN or inf (check the "
                                        "plant's dynamics and the feedback)"}[status]
            raise PathLostError(f"path lost {where}: {reason}", trajectory)
        if Y is X and UA is U:
            return trajectory, trajectory
        flown = LapTrajectory(
            time=time_s, state=X[:rows].copy() if Y is not X else trajectory.state,
            input=UA[:rows].copy() if UA is not U else trajectory.input,
            path_position=ST[:rows].copy() if ST is not S else trajectory.path_position,
            lap_time=lap_time, n_lead_in=int(has_lead))
        return trajectory, flown

    def _python_functions(self, path: Path):
        """The plant and the feedback as Python callables of the loop's signatures."""
        f, feedback = self.plant.dynamics, self.feedback

        def dynamics(x, u, params, out):
            out[:] = np.asarray(f(x, u), dtype=float).reshape(out.shape)

        def feedback_into(x, s, kind, path_params, coef, params, work, out):
            out[:] = np.asarray(feedback(x, s, path), dtype=float).reshape(out.shape)

        return dynamics, feedback_into
