"""Inner iterations of an update: the step checked, and re-solved, on the path-domain model.

The update (eqs. 18-26) predicts the next lap with the model linearised about the lap flown,
``x^k + G du``. A step large enough to learn fast leaves the region where that holds: at the
AWE lobe tips (a turn of 180 deg within 2-3 path steps), at lap 12 of a proximal
trust-region run, the linear prediction of the objective's change was +17.6 and the lap
flew +5.8, while the nonlinear path-domain model (eq. 5) integrated with the same input
(:func:`path_rollout`) predicted +5.80 (docs/learning.md). The trust region between laps
learns this only one flown lap later. The inner iterations learn it within the update, at
the cost of model integrations instead of laps: a trust-region SQP on the model.

1. Solve the update's LP (or proximal QP) about the current point ``(x_c, u^k + du)``
   (first the lap flown) for a step ``d``, with the input-change limit and the proximal
   term on the whole step ``du + d`` (``EconomicLP.solve``'s ``du_offset``).
2. Integrate the model: ``x_try = x^k + X(u^k + du + d) - X(u^k)``, ``X`` the path-domain
   model along the lap's reference path from the next lap's start with held inputs. The
   difference form keeps what the recorded lap has and the model has not (the feedback,
   the feedforward's interpolation, disturbances): with ``du + d = 0``, ``x_try = x^k``.
3. ``rho_m`` = the objective's change on ``x_try`` over the change the linear step
   predicted. Accept the step (``du += d``, ``x_c = x_try``) if ``rho_m >= 1/4`` and the
   model's positions stay within the trust region's ``position_tolerance`` of the linear
   prediction (the next reference path, on which the constraints hold); then double
   the step factor if ``rho_m > 3/4``. Otherwise scale the factor as the trust region
   does between laps (:class:`~flexilc.core.TrustRegion`): by ``1 / (2 (1 - rho_m))`` or
   ``sqrt(tolerance / distance)``, whichever is smaller, within [1/4, 1/2], and solve
   again. The factor divides a proximal weight (and, below 1, scales its cap) or
   multiplies a box limit.
4. Stop after ``iterations`` solves or when a step predicts no gain after one was
   accepted or refused. A first step that predicts none (near the optimum the QP may
   only put the lap back inside its boxes, at a small cost) is followed by one 4 times
   longer: without that, a proximal run stalled for 50 laps while re-flying its input
   lost 0.02 % EAR a lap.

With a known actuator (``actuator``, :class:`~flexilc.core.ActuatorLimits`) the model
flies what the actuator delivers (its rate limit and saturation in :func:`path_rollout`) and
the update's Jacobians go through its saturation (:func:`actuated_jacobians`): under issue
9's moderate actuator the flown lap then stays within 0.14-0.5 m of the prediction instead
of 1.0 m (docs/robustness.md, "A known actuator in the model").

What is handed on is the last accepted step: ``du``, the linear prediction that the
constraints hold on (the next reference path) and the model's value of the objective
there (what the lap is predicted to gain, for the trust region's ratio). If no longer step
gains either, the first step is handed on as it is (it puts the lap back inside its
boxes). When every step tried was refused, the one the model gives the
largest gain, if it gains at all, else no step (``du = 0``): handing on the refused first
step flew, on the turn-rate cap and corridor, a lap that lost 0.71 % EAR, and with one
inner iteration a run that fell from 94.5 % of the bound's gain at lap 30 to 84.5 % at
lap 40.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

import numpy as np
from numba import types
from numpy.typing import NDArray

if TYPE_CHECKING:
    from .disturbance import ActuatorLimits

from .compiled import DynamicsFunction, typed_kernel
from .discretization import zoh_discretize
from .economic_lp import LPResult
from .errors import ConfigurationError
from .kernels import path_eval
from .path_dynamics import path_jacobians
from .paths import Path
from .plant import Plant

__all__ = ["path_rollout", "stage_points", "inner_iterations", "InnerResult",
           "ROLLOUT_SUBSTEPS", "actuated_jacobians", "one_sided_jacobians"]

ROLLOUT_SUBSTEPS = 4  # Runge-Kutta steps a path step (even: the middle is a node of them)

# the model's ratio below which an inner step is refused, and above which the next may grow
# (the usual trust-region thresholds)
_ACCEPT, _GROW = 0.25, 0.75
_SHRINK_MOST = 0.25  # the smallest factor by which a refused step shrinks
_LONGER = 4.0  # how much longer the next step when one predicts no gain


def stage_points(n_steps: int, ds: float) -> NDArray[np.float64]:
    """The path positions at which :func:`path_rollout` evaluates the input.

    Parameters
    ----------
    n_steps : int
        N, the path steps.
    ds : float
        Path step.

    Returns
    -------
    ndarray, shape (N, ROLLOUT_SUBSTEPS, 3)
        For each Runge-Kutta step of each path step: its start, middle and end.
    """
    h = ds / ROLLOUT_SUBSTEPS
    start = (np.arange(n_steps)[:, None] * ds + np.arange(ROLLOUT_SUBSTEPS)[None] * h)
    return start[:, :, None] + np.array([0.0, 0.5, 1.0]) * h


def path_rollout(plant: Plant, path: Path, x0: NDArray[np.float64],
                 input_steps: NDArray[np.float64], ds: float,
                 stage_inputs: NDArray[np.float64] | None = None,
                 actuator: ActuatorLimits | None = None,
                 ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Integrate the path-domain model (eq. 5) over the path grid.

    Classical Runge-Kutta, :data:`ROLLOUT_SUBSTEPS` steps per path step ``[q ds, (q + 1)
    ds)``, with the step's input held (the zero-order hold of eqs. 13-14) or, given
    ``stage_inputs``, the input as it is flown at each stage. One stage set a path step was
    not enough: the kite's heading lag (tau_psi = 0.1 s) is about a path step, and its
    error was 3e-4 rad over the lap against a tight adaptive integration.

    With an ``actuator`` the model flies what a known actuator delivers, as
    :class:`~flexilc.core.ClosedLoopSimulator` does in time: the input moves towards the
    command by at most ``rate_max * dt`` over each Runge-Kutta step (``dt = h / s_dot``,
    the step's time at its start), half of that to its middle, and is then clipped to within
    ``saturation`` of its centre state at each stage. It starts at s = 0 from the command
    there (within the saturation).

    Parameters
    ----------
    plant : Plant
        The time-domain model ``f``.
    path : Path
        The reference path that defines s.
    x0 : ndarray, shape (n,)
        State at s = 0.
    input_steps : ndarray, shape (N, m)
        Inputs on the path steps (held over each; unused with ``stage_inputs``).
    ds : float
        Path step.
    stage_inputs : ndarray, shape (N, ROLLOUT_SUBSTEPS, 3, m), optional
        The input at each Runge-Kutta step's start, middle and end (at
        :func:`stage_points`), e.g. a feedforward as the lap will interpolate it.
    actuator : ActuatorLimits, optional
        The rate limit and saturation between the command and the plant (None: the plant
        receives the command).

    Returns
    -------
    nodes : ndarray, shape (N+1, n)
        States at ``s_q = q ds`` (not finite from where the motion turns perpendicular to
        the path).
    middles : ndarray, shape (N, n)
        States at ``(q + 1/2) ds``.
    """
    if stage_inputs is None:  # held over each path step
        u_held = np.asarray(input_steps, dtype=float)
        stage_inputs = np.broadcast_to(u_held[:, None, None, :],
                                       (len(u_held), ROLLOUT_SUBSTEPS, 3, u_held.shape[1]))
    u = np.ascontiguousarray(stage_inputs, dtype=float)
    m = u.shape[3]
    if actuator is None:  # no bound: the kernel's clips and rate steps do nothing
        rate, sat, centre = np.full(m, np.inf), np.full(m, np.inf), np.full(m, -1, np.intp)
    else:
        rate = np.ascontiguousarray(actuator.rate_max, dtype=float)
        sat = np.ascontiguousarray(actuator.saturation, dtype=float)
        centre = np.ascontiguousarray(actuator.saturation_state, dtype=np.intp)
        if rate.shape != (m,):
            raise ConfigurationError(f"path_rollout: the actuator has {rate.size} inputs, "
                                     f"the plant {m}")
    kind, params, coef = path.kernel_spec()
    if plant.compiled is not None:  # compiled, about 0.2 ms a lap
        rollout = _rollout_kernel
        dynamics, plant_params = plant.compiled.dynamics_pointer, plant.compiled.params
    else:  # the same loop as Python source, calling the plant written in Python
        rollout, plant_params = _rollout_kernel.py_func, np.zeros(0)
        f = plant.dynamics

        def dynamics(x, ui, _params, out):
            out[:] = np.asarray(f(x, ui), dtype=float).reshape(out.shape)
    return rollout(dynamics, plant_params, int(kind), np.ascontiguousarray(params, dtype=float),
                   np.ascontiguousarray(coef, dtype=float),
                   np.asarray(plant.position_indices, dtype=np.intp),
                   np.ascontiguousarray(x0, dtype=float), u, float(ds), rate, sat, centre)


@typed_kernel(types.UniTuple(types.float64[:, ::1], 2)(
    DynamicsFunction, types.float64[::1], types.int64, types.float64[::1],
    types.float64[:, :, ::1], types.intp[::1], types.float64[::1],
    types.float64[:, :, :, ::1], types.float64, types.float64[::1], types.float64[::1],
    types.intp[::1]), error_model="numpy")
def _rollout_kernel(dynamics, params, kind, path_params, coef, pos, x0, u, ds, rate, sat,
                    centre):  # pragma: no cover - compiled (its py_func is tested)
    """:func:`path_rollout`'s one loop: classical Runge-Kutta on eq. (5), ``ds/dt`` and
    ``dx/ds = f / (ds/dt)`` as in :func:`~flexilc.core.path_dynamics.path_dynamics`, the
    actuator's rate limit and saturation applied to the input at each stage. Compiled for a
    plant of kernels; run as Python source (``py_func``) with a Python
    ``dynamics(x, u, params, out)`` for a plant written in Python."""
    N, substeps, n = u.shape[0], u.shape[1], x0.shape[0]
    dim = pos.shape[0]
    nodes = np.empty((N + 1, n))
    middles = np.empty((N, n))
    p, d1, d2 = np.empty(dim), np.empty(dim), np.empty(dim)
    f = np.empty(n)
    k = np.empty((4, n))
    stage = np.empty(n)
    x = x0.copy()
    nodes[0] = x
    h = ds / substeps
    m = u.shape[3]
    uq = np.empty(m)
    ua = np.empty(m)  # the actuator's position
    u_mid = np.empty(m)
    u_end = np.empty(m)
    for i in range(m):
        c = x[centre[i]] if centre[i] >= 0 else 0.0
        ua[i] = min(max(u[0, 0, 0, i], c - sat[i]), c + sat[i])
    for q in range(N):
        for sub in range(substeps):
            if 2 * sub == substeps:
                middles[q] = x
            s0 = q * ds + sub * h
            dt_ds = 0.0
            for j in range(4):
                if j == 0:
                    stage[:] = x
                    s = s0
                    for i in range(m):
                        if math.isinf(rate[i]):
                            ua[i] = u[q, sub, 0, i]
                    uq[:] = ua
                elif j < 3:
                    stage[:] = x + 0.5 * h * k[j - 1]
                    s = s0 + 0.5 * h
                    uq[:] = u_mid
                else:
                    stage[:] = x + h * k[2]
                    s = s0 + h
                    uq[:] = u_end
                for i in range(m):  # the saturation about the stage's centre state
                    c = stage[centre[i]] if centre[i] >= 0 else 0.0
                    uq[i] = min(max(uq[i], c - sat[i]), c + sat[i])
                dynamics(stage, uq, params, f)
                path_eval(kind, path_params, coef, s, p, d1, d2)
                a = 0.0
                den = 0.0
                for i in range(dim):
                    a += f[pos[i]] * d1[i]
                    den += d1[i] * d1[i] - (stage[pos[i]] - p[i]) * d2[i]
                for i in range(n):
                    k[j, i] = f[i] * (den / a)
                if j == 0:  # the rate-limited command over this step (time h dt/ds)
                    dt_ds = abs(den / a)
                    for i in range(m):
                        step = rate[i] * 0.5 * h * dt_ds
                        u_mid[i] = ua[i] + min(max(u[q, sub, 1, i] - ua[i], -step), step)
                        u_end[i] = u_mid[i] + min(max(u[q, sub, 2, i] - u_mid[i], -step), step)
            x = x + (h / 6.0) * (k[0] + 2.0 * k[1] + 2.0 * k[2] + k[3])
            for i in range(m):
                c = x[centre[i]] if centre[i] >= 0 else 0.0
                ua[i] = min(max(u_end[i], c - sat[i]), c + sat[i])
        nodes[q + 1] = x
    return nodes, middles


def actuated_jacobians(plant: Plant, path: Path, x: NDArray, u: NDArray, s: NDArray,
                       actuator: ActuatorLimits | None = None
                       ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The path-domain Jacobians (eq. 13) of the model through a known actuator's saturation.

    The plant receives ``u_a = clip(u, c(x) - sat, c(x) + sat)``, ``c`` the centre state.
    Where the command is beyond the saturation, ``u_a = c(x) +- sat``: the command has no
    effect (``B = 0`` for that input) and the centre state acts through the input
    (``A[:, :, c] += B``). Elsewhere the plain Jacobians at the command. The rate limit,
    a dynamic of its own, is not linearised (only :func:`path_rollout` flies it).

    Parameters
    ----------
    plant : Plant
        The time-domain model.
    path : Path
        The reference path that defines s.
    x : ndarray, shape (N, n)
        States.
    u : ndarray, shape (N, m)
        Commanded inputs.
    s : ndarray, shape (N,)
        Path positions of ``x``.
    actuator : ActuatorLimits, optional
        None: :func:`~flexilc.core.path_jacobians` at ``u``.

    Returns
    -------
    A : ndarray, shape (N, n, n)
    B : ndarray, shape (N, n, m)
    """
    if actuator is None:
        return path_jacobians(plant, path, x, u, s)
    # with no tolerance only a command exactly on the bound counts as on it, and its
    # one-sided bound is dropped: B = 0 wherever the command is clipped, as described
    A, B, _, _ = one_sided_jacobians(plant, path, x, u, s, actuator, 0.0)
    return A, B


def _saturation_window(x: NDArray, actuator: ActuatorLimits
                       ) -> tuple[NDArray[np.float64], NDArray[np.intp], NDArray[np.float64]]:
    """The saturation ``sat`` (m,), its centre state's index (m,; -1: none) and the centre
    ``c`` at each state (N, m; 0 where there is no centre state)."""
    sat = np.asarray(actuator.saturation, dtype=float)
    centre = np.asarray(actuator.saturation_state, dtype=np.intp)
    return sat, centre, np.where(centre >= 0, x[:, np.maximum(centre, 0)], 0.0)


def received_input(x: NDArray, u: NDArray, actuator: ActuatorLimits) -> NDArray[np.float64]:
    """What the plant receives of the commands ``u`` through the actuator's saturation,
    ``clip(u, c(x) - sat, c(x) + sat)`` (the rate limit, a dynamic, is not applied).

    Parameters
    ----------
    x : ndarray, shape (N, n)
        States (the saturation's centre state among them).
    u : ndarray, shape (N, m)
        Commanded inputs.
    actuator : ActuatorLimits
        The known actuator.

    Returns
    -------
    ndarray, shape (N, m)
    """
    x = np.asarray(x, dtype=float)
    sat, _, c = _saturation_window(x, actuator)
    return np.clip(np.asarray(u, dtype=float), c - sat, c + sat)


def one_sided_jacobians(plant: Plant, path: Path, x: NDArray, u: NDArray, s: NDArray,
                        actuator: ActuatorLimits, tolerance: float
                        ) -> tuple[NDArray[np.float64], NDArray[np.float64],
                                   NDArray[np.float64], NDArray[np.float64]]:
    """The Jacobians (eq. 13) through a known actuator's saturation, one-sided on it.

    The plant receives ``u_a = clip(u, c(x) - sat, c(x) + sat)``. At a command *on* the
    saturation, within ``tolerance * sat`` of ``c +- sat`` (the logged lap is resampled on
    the path grid, so a saturated input lands near, not on, the bound), the effect is
    one-sided: lowering the command at the upper bound acts fully, raising it does
    nothing. Locally exact there: the plain Jacobians at ``u_a`` (the full ``B``) with the
    step bounded to the actuator's side, ``du <= c + sat - u`` at the upper bound (``du >=
    c - sat - u`` at the lower), measured from the bound: the LP may shorten a saturated
    turn but not ask for more than the actuator gives. Further past the bound the
    command has no effect for any small step: ``B = 0`` and ``A[:, :, c] += B``, as
    :func:`actuated_jacobians`. Elsewhere the plain Jacobians at ``u`` and no bound. The
    bound ignores the heading's own change under the step (the bound moves with it: a step
    that also lowers the heading there gives less than predicted); the inner iterations'
    rollout (:func:`path_rollout`) measures what is given.

    Parameters
    ----------
    plant : Plant
        The time-domain model.
    path : Path
        The reference path that defines s.
    x : ndarray, shape (N, n)
        States.
    u : ndarray, shape (N, m)
        Commanded inputs.
    s : ndarray, shape (N,)
        Path positions of ``x``.
    actuator : ActuatorLimits
        The known actuator (its saturation; inputs without one, ``inf``, are unbounded).
    tolerance : float
        How near the bound, as a fraction of ``sat`` (>= 0), a command counts as on it.

    Returns
    -------
    A : ndarray, shape (N, n, n)
    B : ndarray, shape (N, n, m)
    du_lower, du_upper : ndarray, shape (N, m)
        The per-step bounds on ``du`` (``-inf``/``inf`` off the saturation), for
        :meth:`~flexilc.core.EconomicLP.solve`.
    """
    x = np.asarray(x, dtype=float)
    u = np.asarray(u, dtype=float)
    sat, centre, c = _saturation_window(x, actuator)
    excess = np.abs(u - c) - sat  # > 0: past the saturation
    with np.errstate(invalid="ignore"):  # inf - inf for an input without saturation
        on = np.abs(excess) <= tolerance * sat
        past = excess > tolerance * sat
    A, B = path_jacobians(plant, path, x, np.clip(u, c - sat, c + sat), s)
    for j in range(u.shape[1]):
        rows = past[:, j]
        if centre[j] >= 0:
            A[rows, :, centre[j]] += B[rows, :, j]
        B[rows, :, j] = 0.0
    du_lower = np.where(on & (u < c), c - sat - u, -np.inf)
    du_upper = np.where(on & (u > c), c + sat - u, np.inf)
    return A, B, du_lower, du_upper


@dataclass
class InnerResult:
    """What :func:`inner_iterations` hands back to the update.

    Attributes
    ----------
    lp : LPResult
        The last accepted solve, with ``du`` the whole step from ``u^k`` and ``dx`` the
        linear prediction (below) minus ``x^k``. If none was accepted: the first solve when
        it predicted no gain; when steps were refused, the one of the largest model gain
        above zero, else the first solve with ``du = 0``.
    predicted : ndarray, shape (N+1, n)
        The linear prediction of the last accepted step, about the point it was solved
        from: the constraints hold on it.
    model_value : float
        The objective on the model's prediction of the whole step (NaN when the first
        solve, predicting no gain, is handed on unchecked).
    accepted, solves : int
        Steps accepted and solves made.
    factor : float
        The step factor the iterations ended with (1: as they started).
    """

    lp: LPResult
    predicted: NDArray[np.float64]
    model_value: float
    accepted: int
    solves: int
    factor: float


def inner_iterations(
    plant: Plant, path: Path, s_nodes: NDArray, s_steps: NDArray,
    x_nodes: NDArray, x_steps: NDArray, u_steps: NDArray, first: LPResult,
    iterations: int, solve: Callable[..., LPResult],
    evaluate: Callable[[NDArray, NDArray], tuple[tuple | None, float]],
    distance: Callable[[NDArray, NDArray], float], position_tolerance: float,
    sense: str = "maximize", start: NDArray | None = None, linearization: str = "midpoint",
    flown_inputs: Callable[[NDArray], NDArray] | None = None,
    lap_inputs: NDArray | None = None, actuator: ActuatorLimits | None = None,
    one_sided: float | None = None,
) -> InnerResult:
    """Trust-region SQP iterations of an update on the path-domain model (module docstring).

    Parameters
    ----------
    plant : Plant
        The time-domain model.
    path : Path
        The reference path the lap was flown on.
    s_nodes, s_steps : ndarray, shapes (N+1,) and (N,)
        The path grid and the step middles.
    x_nodes, x_steps : ndarray, shapes (N+1, n) and (N, n)
        The lap at the nodes and at the step middles.
    u_steps : ndarray, shape (N, m)
        The lap's applied input on the steps.
    first : LPResult
        The update's solution about the lap flown, with factor 1.
    iterations : int
        Most solves (the first included, >= 1).
    solve : callable
        ``solve(Ad, Bd, x_nominal, u_nominal, objective_weights, du_offset, factor) ->
        LPResult``: the update's LP with its own limits and constraints, its step scaled
        by ``factor``; with ``one_sided`` called with an eighth argument, the per-step
        ``(du_lower, du_upper)`` of the one-sided saturation (:func:`one_sided_jacobians`)
        on the new step.
    evaluate : callable
        ``(x_nodes, u_steps) -> (weights, value)``: the objective's value on a lap and,
        for an objective linearised about each lap, its ``(Psi_x, Psi_u)`` there (None
        for fixed weights).
    distance : callable
        ``(model_prediction, linear_prediction) -> float``: the largest distance between
        their positions.
    position_tolerance : float
        The largest ``distance`` of an accepted step (``inf`` for none).
    sense : {'maximize', 'minimize'}
        The objective's sense.
    start : ndarray, shape (n,), optional
        Where the next lap starts (continuous operation); default ``x_nodes[0]``.
    linearization : {'midpoint', 'node'}
        Where each step's A, B are evaluated (:class:`ILCSettings`).
    flown_inputs : callable, optional
        ``du -> stage inputs`` (:func:`path_rollout`): the input the next lap will apply
        for the step ``du``, as its feedforward interpolates it. With ``lap_inputs`` (the
        lap's applied input at the same points) the model sees what re-flying an input
        costs (module docstring); without, both are held over each path step.
    lap_inputs : ndarray, shape (N, ROLLOUT_SUBSTEPS, 3, m), optional
        See ``flown_inputs``.
    actuator : ActuatorLimits, optional
        A known actuator between the command and the plant (:func:`path_rollout`): the
        model flies what it delivers, so a step that asks for more than the actuator can
        give predicts less gain and is shrunk. None (default): the plant gets the command.
    one_sided : float, optional
        With an ``actuator``: linearise through its saturation one-sidedly
        (:func:`one_sided_jacobians`, this tolerance) instead of two-sidedly
        (:func:`actuated_jacobians`, None, the default).

    Returns
    -------
    InnerResult
    """
    sign = 1.0 if sense == "maximize" else -1.0
    ds = float(s_nodes[1] - s_nodes[0])
    x_start = x_nodes[0] if start is None else np.asarray(start, dtype=float)
    flown = (lambda du: None) if flown_inputs is None else flown_inputs
    base_nodes, base_middles = path_rollout(plant, path, x_nodes[0], u_steps, ds, lap_inputs,
                                            actuator)
    weights, value = evaluate(x_nodes, u_steps)

    du = np.zeros_like(u_steps, dtype=float)
    x_c, mid_c = x_nodes, x_steps
    kept = InnerResult(first, x_nodes + first.dx, float("nan"), 0, 0, 1.0)
    best, refused = None, False  # the refused step of the largest model gain
    factor, step = 1.0, first
    for solves in range(1, iterations + 1):
        if solves > 1:  # about the current point, with the current factor
            u_c = u_steps + du
            xs, ss = (mid_c, s_steps) if linearization == "midpoint" else (x_c[:-1],
                                                                            s_nodes[:-1])
            bounds = None
            if one_sided is not None and actuator is not None:
                A, B, *bounds = one_sided_jacobians(plant, path, xs, u_c, ss, actuator,
                                                    one_sided)
            else:
                A, B = actuated_jacobians(plant, path, xs, u_c, ss, actuator)
            if not (np.isfinite(A).all() and np.isfinite(B).all()):
                break
            Ad, Bd = zoh_discretize(A, B, ds)
            step = (solve(Ad, Bd, x_c, u_c, weights, du, factor) if bounds is None
                    else solve(Ad, Bd, x_c, u_c, weights, du, factor, bounds))
            if not step.success:
                break
        kept.solves = solves
        predicted_gain = sign * step.objective
        if not predicted_gain > 1e-12 * (1.0 + abs(value)):
            if kept.accepted or refused:
                break  # nothing left to gain about this point
            # the step predicts no gain (near the optimum, it only puts the lap back inside
            # its boxes): a longer one may, and the model checks it before it is flown
            factor *= _LONGER
            continue
        d = np.asarray(step.du, dtype=float).reshape(du.shape)
        linear = x_c + step.dx
        nodes, middles = path_rollout(plant, path, x_start, u_steps + du + d, ds,
                                      flown(du + d), actuator)
        x_try = x_nodes + (nodes - base_nodes)
        ratio, far = -np.inf, np.inf
        if np.isfinite(x_try).all() and np.isfinite(middles).all():
            weights_try, value_try = evaluate(x_try, u_steps + du + d)
            ratio = sign * (value_try - value) / predicted_gain
            far = distance(x_try, linear)
        if not kept.accepted and ratio > 0 and (
                best is None or sign * (value_try - best.model_value) > 0):
            best = InnerResult(replace(step, du=d.copy(), dx=linear - x_nodes), linear,
                               value_try, 0, solves, factor)
        if ratio >= _ACCEPT and far <= position_tolerance:
            du = du + d
            x_c, mid_c = x_try, x_steps + (middles - base_middles)
            weights, value = weights_try, value_try
            kept = InnerResult(replace(step, du=du.copy(), dx=linear - x_nodes), linear,
                               value, kept.accepted + 1, solves, factor)
            if ratio > _GROW:
                factor *= 2.0
        else:  # as the trust region between laps, at least halved
            refused = True
            shrink = 1.0 / (2.0 * (1.0 - ratio)) if ratio < 1.0 else 1.0
            if far > position_tolerance:
                shrink = min(shrink, float(np.sqrt(position_tolerance / far)))
            factor *= min(max(shrink, _SHRINK_MOST), 0.5)
    if refused and not kept.accepted:  # the model's best refused step, or none
        kept = best if best is not None else InnerResult(
            replace(first, du=np.zeros_like(np.asarray(first.du)), dx=np.zeros_like(
                first.dx), objective=0.0), x_nodes.copy(), value, 0, kept.solves, factor)
        kept.solves = solves
    kept.factor = factor
    return kept
