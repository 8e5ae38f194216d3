"""The economic LP of the ILC update (eqs. 21-26), solved with HiGHS.

Decision variables are the input corrections ``du_j`` on the N path steps. The predicted state
deviation is ``dx = G du + Phi dx_0`` (:mod:`flexilc.core.lifting`) and the LP is

    maximise (or minimise)   Psi_x dx + Psi_u du                       (eqs. 21, 24)
    subject to               lower <= x^k(s_w) + dx(s_w) <= upper       (eq. 25, region constraints)
                             b_lo  <= du <= b_hi                          (eq. 26)
                             node rows on x^k + dx, u^k + du at every node (NodeConstraint,
                             Corridor; :mod:`flexilc.core.constraints`)

**Soft region constraints** (``EconomicProblem.region_slack_penalty`` > 0, issue 9): each
region row gets two slacks ``sigma+, sigma- >= 0``, ``lower <= x + dx + sigma- - sigma+ <=
upper``, and the LP minimises ``-objective + penalty * sum(sigma)`` (or ``objective + ...``
when minimising). An LP that no ``du`` could make feasible is then solved with the smallest
penalised miss; by the exact-penalty theorem, a penalty above the largest dual of the hard
LP (in objective units per unit of the row's state) leaves a feasible LP's optimum unchanged
with zero slack.

**Region constraints on the absolute state.** Eq. (25) bounds ``Psi_w dx`` alone. A box on the
deviation lets the path walk by up to the tolerance every lap; the boxes here bound the
*predicted absolute* state ``x^k + dx`` around fixed (nominal) waypoints, which is what eq. (3)
asks for. Terminal windows (eq. 32) are region constraints at s = 1.

**The waypoint selector.** Eq. (33) prints a 3x4 block. Its consistent shape: for
``n_w`` waypoints, each selecting ``l`` states (the position), ``Psi_w`` has ``n_w l`` rows and
``(N + 1) n`` columns; block (i, j) is the ``l x n`` selector ``C`` (ones at the position
states) when ``s_j`` is waypoint i, zero otherwise. :func:`waypoint_selector` builds it.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, field

import highspy
import numpy as np
from numpy.typing import ArrayLike, NDArray

from .constraints import Corridor, InputRateConstraint, NodeConstraint, node_rows
from .errors import ConfigurationError, FlexILCError, InfeasibleUpdateError
from .lifting import adjoint_functionals, free_response_matrix, lifted_matrix, propagate
from .objectives import LapObjective

__all__ = [
    "RegionConstraint",
    "waypoint_box",
    "terminal_window",
    "LinearObjective",
    "EconomicProblem",
    "EconomicLP",
    "LPResult",
    "waypoint_selector",
    "grid_index",
]


# a row that misses its bound by less than HiGHS's primal feasibility tolerance (its default,
# 1e-7) is not called unreachable by LPResult.explain_infeasibility
_FEASIBILITY_TOLERANCE = 1e-7
_QP_FEASIBILITY_TOLERANCE = 1e-4  # the proximal QP's (EconomicLP._set_hessian)
_LISTED_ROWS = 8  # rows an infeasibility message names before "and k more"
# HiGHS model statuses that say nothing about the LP (HiGHS stopped without a verdict)
QP_ITERATION_LIMIT = 10_000  # far above a proximal step's (tens to hundreds)
_NO_VERDICT = (highspy.HighsModelStatus.kNotset, highspy.HighsModelStatus.kUnknown)
_BASIS_CODES = max(int(v) for v in highspy.HighsBasisStatus.__members__.values())  # kNonbasic


def grid_index(s: float, n_steps: int, what: str = "path position") -> int:
    """Index q with ``s = q / N``; raises if ``s`` is not on the grid to 1e-9.

    Parameters
    ----------
    s : float
        Path position, in [0, 1].
    n_steps : int
        Number N of path steps of the grid (``ds = 1 / N``).
    what : str
        What ``s`` belongs to, for the error message (e.g. a constraint's name).

    Returns
    -------
    int
        The grid index q, in 0..N.

    Raises
    ------
    ConfigurationError
        If ``s`` is outside [0, 1] or not a multiple of ``1 / N`` (to 1e-9 in s).
    """
    q = round(s * n_steps)
    if not 0 <= q <= n_steps or abs(q - s * n_steps) > 1e-9 * n_steps:
        raise ConfigurationError(
            f"{what} s={s} is not on the path grid (N={n_steps} steps of {1 / n_steps:g}); "
            f"choose ds so that it is a multiple"
        )
    return q


@dataclass(frozen=True)
class RegionConstraint:
    """``lower <= x_states(s) + dx_states(s) <= upper`` on the predicted absolute state.

    Parameters
    ----------
    s : float
        Path position (must lie on the path grid).
    states : sequence of int
        Constrained state indices.
    lower, upper : sequence of float
        Absolute bounds, one per state (use +-inf for one-sided).
    name : str
        Label used in :class:`LPResult.active_constraints`.
    """

    s: float
    states: tuple[int, ...]
    lower: tuple[float, ...]
    upper: tuple[float, ...]
    name: str = ""

    def __post_init__(self) -> None:
        check_state_box(f"region constraint {self.name!r}", self.states, self.lower,
                        self.upper)


def check_state_box(label: str, states: Sequence[int], lower: Sequence[float],
                    upper: Sequence[float]) -> None:
    """Check a box on states: one lower and one upper bound per state, lower <= upper.

    Parameters
    ----------
    label : str
        What the box is, named in the error (e.g. ``"region constraint 'wp1'"``).
    states : sequence of int
        The bounded states (at least one).
    lower, upper : sequence of float
        Their bounds.

    Raises
    ------
    ConfigurationError
        The lengths differ, there is no state, or a lower bound is above its upper.
    """
    if not (len(states) == len(lower) == len(upper)) or not len(states):
        raise ConfigurationError(f"{label}: one lower and one upper bound per state")
    if any(lo > hi for lo, hi in zip(lower, upper, strict=True)):
        raise ConfigurationError(f"{label}: lower > upper")


def waypoint_box(
    s: float,
    center: ArrayLike,
    tolerance: ArrayLike,
    position_indices: Sequence[int],
    name: str = "",
) -> RegionConstraint:
    """A waypoint box (eq. 30): position within ``center +- tolerance`` at path position s.

    Parameters
    ----------
    s : float
        Path position of the waypoint (must lie on the path grid).
    center : array_like, shape (l,)
        Nominal waypoint position (m), one value per position state.
    tolerance : float or array_like, shape (l,)
        Half-width of the box (m), non-negative; a scalar applies to every coordinate.
    position_indices : sequence of int
        The ``l`` state indices of the position (:attr:`Plant.position_indices`).
    name : str
        Label of the constraint; ``'waypoint s=<s>'`` if empty.

    Returns
    -------
    RegionConstraint
        On the absolute position states at ``s``.

    Raises
    ------
    ConfigurationError
        If a tolerance is negative, or ``center`` (or ``tolerance``) has not one value per
        position index.
    """
    center = np.atleast_1d(np.asarray(center, dtype=float))
    label = name or f"waypoint s={s:g}"
    if center.ndim != 1 or len(center) != len(position_indices):
        raise ConfigurationError(
            f"{label}: the centre has {center.size} values, {list(center.ravel())}, but "
            f"there are {len(position_indices)} position indices {tuple(position_indices)}: "
            f"one value per position state")
    tol = np.asarray(tolerance, dtype=float)
    if tol.ndim and tol.shape != center.shape:
        raise ConfigurationError(f"{label}: the tolerance has {tol.size} values but there "
                                 f"are {len(position_indices)} position indices "
                                 f"{tuple(position_indices)}")
    tol = np.broadcast_to(tol, center.shape)
    if np.any(tol < 0):
        raise ConfigurationError(f"waypoint tolerance must be non-negative, got {tol}")
    return RegionConstraint(
        s=float(s),
        states=tuple(int(i) for i in position_indices),
        lower=tuple(center - tol),
        upper=tuple(center + tol),
        name=label,
    )


def terminal_window(state: int, lower: float, upper: float, name: str = "") -> RegionConstraint:
    """A window on one state at the end of the iteration, s = 1 (eq. 32).

    On a declared angle state (``Plant(angle_states=...)``) the LP sees the angle
    *unwrapped* along the lap: after one lap around a closed path the heading at s = 1 is
    ``theta(0) + 2 pi`` (once per turn the path makes), not ``theta(0)``. Give the window
    about that value, e.g. ``terminal_window(3, theta0 + 2 pi - 0.2, theta0 + 2 pi + 0.2)``;
    a window that misses it by about a multiple of 2 pi makes the LP infeasible at once
    (its error says so).

    Parameters
    ----------
    state : int
        Index of the constrained state.
    lower, upper : float
        Absolute bounds on that state at s = 1 (use +-inf for one-sided).
    name : str
        Label of the constraint; ``'terminal x<state>'`` if empty.

    Returns
    -------
    RegionConstraint
        On the predicted absolute state at s = 1.

    Raises
    ------
    ConfigurationError
        If ``lower > upper``.
    """
    return RegionConstraint(1.0, (int(state),), (float(lower),), (float(upper),),
                            name or f"terminal x{state}")


@dataclass(frozen=True)
class LinearObjective:
    """A linear economic objective ``Psi_x dx + Psi_u du`` (eq. 21).

    Parameters
    ----------
    state_weights : array_like, shape (n,) or (N+1, n)
        Weights on ``dx_q``. A vector of length n applies to every step q = 1..N
        (the initial state is not influenced by the inputs).
    input_weights : array_like, shape (m,) or (N, m), optional
        Weights on ``du_q``.
    sense : {'maximize', 'minimize'}
    """

    state_weights: ArrayLike
    input_weights: ArrayLike | None = None
    sense: str = "maximize"

    def __post_init__(self) -> None:
        if self.sense not in ("maximize", "minimize"):
            raise ConfigurationError(f"objective sense must be 'maximize' or 'minimize', "
                                     f"got {self.sense!r}")

    def weights(self, n_steps: int, n_states: int, n_inputs: int
                ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """``(Psi_x, Psi_u)`` with shapes (N+1, n) and (N, m).

        Parameters
        ----------
        n_steps, n_states, n_inputs : int
            N, n and m of the grid and the plant.

        Returns
        -------
        state_weights : ndarray, shape (N+1, n)
            ``Psi_x``; row 0 (the initial state, not influenced by the inputs) is zero when
            a weight vector of length n was given.
        input_weights : ndarray, shape (N, m)
            ``Psi_u`` (zeros when no input weights were given).
        """
        wx = np.asarray(self.state_weights, dtype=float)
        if wx.shape == (n_states,):
            full = np.zeros((n_steps + 1, n_states))
            full[1:] = wx
            wx = full
        elif wx.shape != (n_steps + 1, n_states):
            raise ConfigurationError(f"state_weights must have shape ({n_states},) or "
                                     f"({n_steps + 1}, {n_states}), got {wx.shape}")
        if self.input_weights is None:
            wu = np.zeros((n_steps, n_inputs))
        else:
            wu = np.broadcast_to(np.asarray(self.input_weights, dtype=float),
                                 (n_steps, n_inputs)).copy()
        return wx, wu


@dataclass(frozen=True)
class EconomicProblem:
    """What the LP optimises and what it must respect.

    Parameters
    ----------
    objective : LinearObjective or LapObjective
        Fixed weights (eq. 21), or an objective linearised about each lap
        (:class:`~flexilc.core.LapTimeObjective`, :class:`~flexilc.core.TimeAverageObjective`).
    constraints : sequence of RegionConstraint, NodeConstraint or Corridor
        Waypoint boxes and terminal windows; rows at every node in a range of s.
    du_limit : float or array_like, shape (m,)
        Symmetric bound ``|du| <= du_limit`` at every step (eq. 26, Table I: 1 deg).
    input_lower, input_upper : array_like, shape (m,), optional
        Absolute bounds on the updated input ``u^k + du`` (+-inf for none on an input).
    feedforward_change_limit : float or array_like, shape (m,), optional
        Bound on the change of the feedforward actually flown:
        ``|(u^k + du) - u_ff^k| <= feedforward_change_limit`` at every step. ``du_limit``
        bounds the change of the *applied* input ``u^k`` (feedforward plus feedback); the
        next feedforward is ``u^k + du`` (with ``path_parameterization`` 'previous' or
        'nominal', ``u^k`` plus ``du`` interpolated between neighbouring steps onto the
        re-gridded path, so it too keeps ``du_limit`` and the input bounds), so without
        this bound it moves by ``du`` plus this lap's feedback. None (default): no such
        bound.
    region_slack_penalty : float
        0 (default): region constraints (waypoint boxes, terminal windows) are hard. A
        positive value makes them soft: the LP may miss a row by a slack, at this cost per
        unit of slack (objective units per unit of the row's state, e.g. per metre of a
        box) added to the minimised objective (module docstring). Node rows stay hard.

    Raises
    ------
    ConfigurationError
        If ``du_limit`` is negative, or an input bound is NaN or ``input_lower`` is above
        ``input_upper``. (A bound that the recorded input misses by more than ``du_limit``
        is named by :meth:`EconomicLP.solve`, which depends on the lap.)
    """

    objective: LinearObjective
    constraints: Sequence[RegionConstraint] = ()
    du_limit: float | ArrayLike = np.inf
    input_lower: ArrayLike | None = None
    input_upper: ArrayLike | None = None
    feedforward_change_limit: float | ArrayLike | None = None
    region_slack_penalty: float = 0.0

    def __post_init__(self) -> None:
        penalty = self.region_slack_penalty
        if not (isinstance(penalty, int | float) and np.isfinite(penalty) and penalty >= 0):
            raise ConfigurationError(f"region_slack_penalty must be a non-negative finite "
                                     f"number (0: hard region constraints), got {penalty!r}")
        if np.any(np.asarray(self.du_limit, dtype=float) < 0):
            raise ConfigurationError(f"du_limit must be non-negative, got {self.du_limit}")
        if self.feedforward_change_limit is not None:
            limit = np.asarray(self.feedforward_change_limit, dtype=float)
            if np.isnan(limit).any() or (limit < 0).any():
                raise ConfigurationError(f"feedforward_change_limit must be non-negative, "
                                         f"got {self.feedforward_change_limit}")
        object.__setattr__(self, "constraints", tuple(self.constraints))
        bounds = {}
        for name in ("input_lower", "input_upper"):
            value = getattr(self, name)
            if value is None:
                continue
            try:
                bounds[name] = np.asarray(value, dtype=float)
            except (TypeError, ValueError) as error:
                raise ConfigurationError(f"{name} must be numbers, got {value!r}") from error
            if np.isnan(bounds[name]).any():
                raise ConfigurationError(f"{name} must not be NaN (use +-inf for no bound), "
                                         f"got {value}")
        if len(bounds) == 2:
            try:
                crossed = np.flatnonzero(bounds["input_lower"] > bounds["input_upper"])
            except ValueError as error:  # shapes that do not broadcast
                raise ConfigurationError(f"input_lower {self.input_lower} and input_upper "
                                         f"{self.input_upper} do not match: {error}") from None
            if crossed.size:
                raise ConfigurationError(f"input_lower {self.input_lower} is above input_upper "
                                         f"{self.input_upper} (input {int(crossed[0])})")


@dataclass
class LPResult:
    """Outcome of one economic LP.

    Attributes
    ----------
    status : str
        HiGHS model status, e.g. ``'Optimal'`` or ``'Infeasible'``.
    success : bool
        True when the LP was solved to optimality.
    objective : float
        Predicted change of the objective, ``Psi_x dx + Psi_u du``.
    du : ndarray, shape (N, m)
        Optimal input correction (zeros when not solved).
    dx : ndarray, shape (N+1, n)
        Predicted state deviation ``G du + Phi dx_0`` on the path grid.
    row_names : list of str
        One per constrained state: ``'<constraint name> x<i>'``.
    row_values, row_lower, row_upper : ndarray
        Predicted absolute constrained states and their bounds.
    active_constraints : list of str
        Rows at a bound (within 1e-7 absolute + relative), with ``' lower'``/``' upper'``.
    inputs_at_bound : int
        Number of ``du`` entries at their bound (an LP solution is mostly bang-bang).
    row_duals : ndarray
        Dual values of the constraint rows (HiGHS sign convention).
    solve_ms : float
        Wall time of the HiGHS call.
    row_states : ndarray of int
        The state index of each row.
    row_reachable_lower, row_reachable_upper : ndarray
        When not solved: the range of each row's predicted absolute state that the input
        bounds alone allow (``|du| <= du_limit`` and the absolute input bounds, each row on
        its own); empty when solved. See :meth:`explain_infeasibility`.
    input_bound_conflicts : list of str
        When not solved because an input bound excludes the recorded input by more than the
        input-change limit: each input so affected, its first step, the bound and the value.
    row_slack : ndarray
        Per row, how far the solution misses it by soft-box slack (the row's unit; zero
        for hard rows and node rows).
    """

    status: str
    success: bool
    objective: float
    du: NDArray[np.float64]
    dx: NDArray[np.float64]
    row_names: list[str]
    row_values: NDArray[np.float64]
    row_lower: NDArray[np.float64]
    row_upper: NDArray[np.float64]
    active_constraints: list[str] = field(default_factory=list)
    inputs_at_bound: int = 0
    row_duals: NDArray[np.float64] = field(default_factory=lambda: np.zeros(0))
    solve_ms: float = 0.0
    row_states: NDArray[np.intp] = field(default_factory=lambda: np.zeros(0, np.intp))
    row_reachable_lower: NDArray[np.float64] = field(default_factory=lambda: np.zeros(0))
    row_reachable_upper: NDArray[np.float64] = field(default_factory=lambda: np.zeros(0))
    input_bound_conflicts: list[str] = field(default_factory=list)
    row_slack: NDArray[np.float64] = field(default_factory=lambda: np.zeros(0))

    @property
    def max_slack(self) -> float:
        """Largest slack of any row (0 without soft rows)."""
        return float(self.row_slack.max()) if self.row_slack.size else 0.0

    def explain_infeasibility(self, state_names: Sequence[str] = ()) -> str:
        """Why the LP has no solution, in words: what cannot be met, and by how much.

        The test is per row and cheap: a row whose bounds lie outside the range the input
        bounds allow it on its own (:attr:`row_reachable_lower`, :attr:`row_reachable_upper`)
        cannot be met at all, and is named with the value it needs and the nearest it can
        reach. If every row alone can be met, the rows are jointly infeasible (together
        with the input bounds), and all are listed.

        Parameters
        ----------
        state_names : sequence of str, optional
            Names of the plant's states (``Plant.state_names``, e.g. with units), added to
            the rows' names.

        Returns
        -------
        str
            One or more sentences; empty when the LP was solved.
        """
        if self.success:
            return ""
        if self.input_bound_conflicts:
            return ("An absolute input bound excludes the recorded input by more than the "
                    "input-change limit: " + "; ".join(self.input_bound_conflicts) + ".")
        if "nbounded" in self.status:
            return ("The objective is unbounded: set a finite du_limit or absolute input "
                    "bounds on every input it can grow through.")
        R = len(self.row_names)
        if R == 0 or self.row_reachable_lower.size != R:
            return "No constraint rows to name (the LP has none, or was not analysed)."

        def label(r: int) -> str:
            state = int(self.row_states[r]) if self.row_states.size == R else -1
            if 0 <= state < len(state_names):
                return f"{self.row_names[r]} ({state_names[state]})"
            return self.row_names[r]

        tol = _FEASIBILITY_TOLERANCE
        unmet = []
        for r in range(R):
            lo, hi = self.row_lower[r], self.row_upper[r]
            reach_lo, reach_hi = self.row_reachable_lower[r], self.row_reachable_upper[r]
            if reach_hi < lo - tol:
                unmet.append(f"{label(r)} needs >= {lo:.6g}, reaches at most {reach_hi:.6g} "
                             f"({lo - reach_hi:.3g} short)")
            elif reach_lo > hi + tol:
                unmet.append(f"{label(r)} needs <= {hi:.6g}, reaches at least {reach_lo:.6g} "
                             f"({reach_lo - hi:.3g} over)")
        if unmet:
            shown = unmet[:_LISTED_ROWS]
            more = f"; and {len(unmet) - len(shown)} more" if len(unmet) > len(shown) else ""
            return (f"{len(unmet)} of {R} constraint rows cannot be met, even alone, by any "
                    f"input change within the input bounds (du_limit and the absolute "
                    f"input bounds): " + "; ".join(shown) + more + ".")
        names = [label(r) for r in range(min(R, 4 * _LISTED_ROWS))]
        more = f", and {R - len(names)} more" if R > len(names) else ""
        return ("The constraints are jointly infeasible: each row alone can be met within "
                "the input bounds, but not all of them at once (rows: "
                + ", ".join(names) + more + ").")

    def max_violation(self) -> float:
        """Largest predicted violation of a region constraint (0 when all hold)."""
        if self.row_values.size == 0:
            return 0.0
        return float(np.max(np.maximum(self.row_lower - self.row_values,
                                       self.row_values - self.row_upper).clip(min=0.0)))


def waypoint_selector(
    indices: Sequence[int], selected_states: Sequence[int], n_states: int, n_steps: int
) -> NDArray[np.float64]:
    """The selector Psi_w of eq. (33): shape ``(len(indices) l, (N+1) n)``.

    Block (i, j) is the ``l x n`` matrix picking ``selected_states`` when ``j = indices[i]``.

    Parameters
    ----------
    indices : sequence of int
        Grid indices q (``s_q = q / N``, in 0..N) of the ``n_w`` waypoints.
    selected_states : sequence of int
        The ``l`` state indices each waypoint selects (the position).
    n_states : int
        Number n of states.
    n_steps : int
        Number N of path steps.

    Returns
    -------
    ndarray, shape (n_w l, (N+1) n)
        ``Psi_w``, acting on the stacked ``dx_0 .. dx_N``.
    """
    sel = list(selected_states)
    W = np.zeros((len(indices) * len(sel), (n_steps + 1) * n_states))
    for i, q in enumerate(indices):
        for a, state in enumerate(sel):
            W[i * len(sel) + a, q * n_states + state] = 1.0
    return W


class _QuietHighs(highspy.Highs):
    """``highspy.Highs`` that prints nothing, not even its banner.

    ``output_flag`` must be off before the first HiGHS call that logs; ``highspy.Highs()``
    makes one (installing its callbacks) inside its constructor, which printed the banner
    to stdout once per process however the options were set afterwards.
    """

    def enableCallbacks(self):  # noqa: N802 - highspy's name
        self.setOptionValue("output_flag", False)
        super().enableCallbacks()


class EconomicLP:
    """The economic LP for a fixed grid, solved by one HiGHS instance warm-started between laps.

    Every solve loads its whole model into the instance (its options stay) and HiGHS starts
    from the last optimal basis. A solve therefore depends on its model and that basis alone:
    :meth:`warm_start` is all a resumed run needs to solve the LPs a run that never stopped
    solves, to the last bit. A model changed in place did not: HiGHS keeps state of earlier
    models there that neither ``setBasis`` nor ``clearSolver`` resets (its scaling, by our
    reading), and the same model and basis solved to other bits in place than fresh, so a
    resumed run drifted from lap ~2 on by 1e-11 relative. Loading costs little more than
    changing the model in place did (measured 2026-12-15, load and solve of laps 2-25: 0.17
    -> 0.19 ms for the AWE case's LP, 1.93 -> 2.0 ms for its sparse LP with the corridor and
    turn-rate cap).

    **Two formulations.** *Condensed* (``method='adjoint'`` or ``'full'``): the variables are
    ``du`` alone and each row is a functional of ``dx = G du + Phi dx_0`` (module docstring).
    *Sparse* (``method='sparse'``, and ``'adjoint'`` whenever the problem has node rows,
    :class:`NodeConstraint` or :class:`Corridor`): the forced state deviations ``y_0..y_N``
    are variables too, tied by the discretised dynamics as equality rows
    ``y_{q+1} - A_q y_q - B_q du_q = 0``, ``y_0 = 0``, and ``dx = y + z`` with ``z`` the free
    response to ``dx_0`` (through ``Ad_free`` when given); every row then has O(1) nonzeros,
    so N node rows cost O(N) instead of the condensed form's dense triangle. ``'full'``
    builds node rows from the explicit G (O(N^2), for checking).

    Parameters
    ----------
    problem : EconomicProblem
    n_steps, n_states, n_inputs : int
        N, n and m.
    feedforward_interpolation : {'linear', 'zoh'}
        How the next lap's feedforward is interpolated between step middles (ILCSettings'
        option of the same name): where the rows of a :class:`NodeConstraint` with
        ``input_at='flown'`` sit and how their input is formed.

    Attributes
    ----------
    widened_start_rows : int
        How many solves had no solution with the node rows on the whole prediction (the
        start deviation's transient included) and were solved with those rows widened by
        the transient (:meth:`_widen_if_infeasible`); 0 in discrete operation.

    Raises
    ------
    ConfigurationError
        A constraint on a state or input the plant does not have, or whose coefficients do
        not match n or m; an unknown ``feedforward_interpolation``.
    """

    def __init__(self, problem: EconomicProblem, n_steps: int, n_states: int, n_inputs: int,
                 feedforward_interpolation: str = "linear"):
        if feedforward_interpolation not in ("linear", "zoh"):
            raise ConfigurationError(f"feedforward_interpolation must be 'linear' or 'zoh', "
                                     f"got {feedforward_interpolation!r}")
        self.feedforward_interpolation = feedforward_interpolation
        self.problem = problem
        self.n_steps, self.n_states, self.n_inputs = n_steps, n_states, n_inputs
        N, n, m = n_steps, n_states, n_inputs
        wx, self._wu = problem.objective.weights(N, n, m)
        self._base_weights = (wx.copy(), self._wu.copy())
        self._overridden = False  # weights of a solve's objective_weights in place
        self._lap_objective = isinstance(problem.objective, LapObjective)
        rows: list[tuple[int, int]] = []  # (grid index, state)
        self._row_group: list[int] = []  # the constraint (index in problem.constraints) of each
        self.row_names: list[str] = []
        lower, upper = [], []
        node_specs = []  # (constraint, nodes)
        for group, c in enumerate(problem.constraints):
            if isinstance(c, (NodeConstraint, Corridor, InputRateConstraint)):
                node_specs.append((c, self._check_node_constraint(c)))
                continue
            q = grid_index(c.s, N, f"constraint {c.name!r}")
            for state, lo, hi in zip(c.states, c.lower, c.upper, strict=True):
                if not 0 <= state < n:
                    raise ConfigurationError(f"constraint {c.name!r}: state {state} "
                                             f"not in 0..{n - 1}")
                rows.append((q, state))
                self._row_group.append(group)
                self.row_names.append(f"{c.name} x{state}")
                lower.append(lo)
                upper.append(hi)
        self._rows = rows
        self._row_lower = np.asarray(lower, dtype=float)
        self._row_upper = np.asarray(upper, dtype=float)
        R = len(rows)
        self._setup_node_rows(node_specs)
        # functional 0 is the objective, 1..R the constrained states
        self._weights = np.zeros((N + 1, n, R + 1))
        self._weights[:, :, 0] = wx
        for r, (q, state) in enumerate(rows):
            self._weights[q, state, r + 1] = 1.0
        self._sign = -1.0 if problem.objective.sense == "maximize" else 1.0
        self._highs: highspy.Highs | None = None
        self.widened_start_rows = 0
        self._structure: tuple | None = None  # what the HiGHS model was built as
        self._row_q = np.array([q for q, _ in rows], dtype=np.intp)
        self._row_state = np.array([state for _, state in rows], dtype=np.intp)
        self._basis: highspy.HighsBasis | None = None
        self._wu_flat = self._wu.ravel()
        self._penalty = float(problem.region_slack_penalty)
        self._n_slack = 2 * R if self._penalty > 0 else 0  # (sigma+, sigma-) per region row
        lim = _per_input(problem.du_limit, m, "du_limit")
        self._du_limit = lim
        self._du_lo = np.tile(-lim, N)  # eq. (26), flattened like du
        self._du_limit_now = None  # a solve's own |du| bound (solve's du_limit)
        self._du_step_now = (None, None)  # a solve's per-step du_lower, du_upper (flat)
        self._du_weight_now = None  # a solve's proximal weight (solve's du_weight)
        self._du_offset_now = None  # the step already taken (solve's du_offset), flat
        self._row_shift_now = None  # a solve's region rows between nodes (solve's row_shift)
        self._du_hi = np.tile(lim, N)
        self._u_lower = (None if problem.input_lower is None else
                         _per_input(problem.input_lower, m, "input_lower"))
        self._u_upper = (None if problem.input_upper is None else
                         _per_input(problem.input_upper, m, "input_upper"))
        self._ff_limit = (None if problem.feedforward_change_limit is None else
                          _per_input(problem.feedforward_change_limit, m,
                                     "feedforward_change_limit"))
        self._condensed_pattern()
        self._sparse_pattern = None

    # ---- structure ------------------------------------------------------------------------

    def _check_node_constraint(self, c):
        n, m = self.n_states, self.n_inputs
        if isinstance(c, InputRateConstraint):
            bad = [i for i in c.inputs if i >= m]
            if bad:
                raise ConfigurationError(f"input rate constraint {c.name!r}: input {bad[0]} "
                                         f"not in 0..{m - 1}")
            return c.rows(self.n_steps)
        if isinstance(c, Corridor):
            bad = [i for i in c.position_indices if not 0 <= i < n]
            if bad:
                raise ConfigurationError(f"corridor {c.name!r}: position state {bad[0]} not in "
                                         f"0..{n - 1}")
        else:
            if len(c.state_coef) != n:
                raise ConfigurationError(f"node constraint {c.name!r}: state_coef has "
                                         f"{len(c.state_coef)} entries, the plant {n} states")
            if c.input_coef is not None and len(c.input_coef) != m:
                raise ConfigurationError(f"node constraint {c.name!r}: input_coef has "
                                         f"{len(c.input_coef)} entries, the plant {m} inputs")
            return c.rows(self.n_steps, self.feedforward_interpolation)
        q = c.nodes(self.n_steps)
        one = np.ones(q.size)
        return node_rows(self.n_steps, q, one, q, np.minimum(q, self.n_steps - 1), one, q,
                         q / self.n_steps, [""] * q.size)

    def _setup_node_rows(self, specs) -> None:
        """Arrays of the node rows, in the order of the constraints: their nodes and steps
        with weights (:class:`~flexilc.core.constraints.NodeRows`), state and input
        coefficients (a corridor's are filled in per lap), bounds."""
        n, m = self.n_states, self.n_inputs
        self._node_specs = specs
        K = sum(len(r.s) for _, r in specs)
        self._node_q = np.zeros(K, dtype=np.intp)
        self._node_q2 = np.zeros(K, dtype=np.intp)
        self._node_w = np.ones(K)
        self._node_input_q = np.zeros(K, dtype=np.intp)
        self._node_input_q2 = np.zeros(K, dtype=np.intp)
        self._node_v = np.ones(K)
        self._node_a = np.zeros((K, n))
        self._node_b = np.zeros((K, m))  # on v u_p + (1 - v) u_p2
        self._node_b2 = None  # with rate rows: the coefficients on u_p2 (_node_b then on u_p)
        self._node_lower = np.zeros(K)
        self._node_upper = np.zeros(K)
        self._node_slices = []
        start = 0
        for c, r in specs:
            sl = slice(start, start + len(r.s))
            self._node_slices.append(sl)
            self._node_q[sl], self._node_q2[sl], self._node_w[sl] = (r.x_node, r.x_node2,
                                                                     r.x_weight)
            self._node_input_q[sl], self._node_input_q2[sl], self._node_v[sl] = (
                r.u_step, r.u_step2, r.u_weight)
            if isinstance(c, InputRateConstraint):
                if self._node_b2 is None:
                    self._node_b2 = np.zeros((K, m))
                ins = np.tile(c.inputs, len(r.s) // len(c.inputs))
                rk = np.arange(sl.start, sl.stop)
                self._node_b[rk, ins], self._node_b2[rk, ins] = -1.0, 1.0
            if isinstance(c, NodeConstraint):
                self._node_a[sl] = c.state_coef
                if c.input_coef is not None:
                    self._node_b[sl] = c.input_coef
                self._node_lower[sl], self._node_upper[sl] = c.lower, c.upper
            self.row_names += [f"{c.name} {label}" for label in r.labels]
            start = sl.stop
        if self._node_b2 is not None:  # every row's own two input coefficients
            v = self._node_v[:, None]
            rate = self._node_b2.any(axis=1)
            self._node_b2 = np.where(rate[:, None], self._node_b2, (1.0 - v) * self._node_b)
            self._node_b = np.where(rate[:, None], self._node_b, v * self._node_b)
            self._node_v = np.ones(K)

    def _input_coefficients(self):
        """The node rows' coefficients on step p and on step p2, each (K, m)."""
        if self._node_b2 is not None:
            return self._node_b, self._node_b2
        v = self._node_v[:, None]
        return v * self._node_b, (1.0 - v) * self._node_b

    def _node_state_weights(self, weights, first_column: int) -> None:
        """The node rows' state coefficients into ``weights[:, :, first_column + k]``."""
        k = first_column + np.arange(self.n_node_rows)
        w = self._node_w[:, None]
        weights[self._node_q, :, k] = w * self._node_a
        weights[self._node_q2, :, k] += (1.0 - w) * self._node_a  # q2 != q in every row

    def _node_input_rows(self, A, first_row: int) -> None:
        """The node rows' input coefficients added into ``A[first_row + k]`` (du columns)."""
        m = self.n_inputs
        k = first_row + np.arange(self.n_node_rows)[:, None]
        b1, b2 = self._input_coefficients()
        A[k, self._node_input_q[:, None] * m + np.arange(m)] += b1
        A[k, self._node_input_q2[:, None] * m + np.arange(m)] += b2

    @property
    def n_rows(self) -> int:
        """Number of constraint rows (region rows and node rows; not the dynamics)."""
        return len(self._rows) + len(self._node_q)

    @property
    def n_node_rows(self) -> int:
        """Number of node rows (:class:`NodeConstraint` and :class:`Corridor`)."""
        return len(self._node_q)

    def _condensed_pattern(self) -> None:
        """CSR pattern of the condensed rows: each region row holds every du column (and,
        with soft boxes, its own two slack columns)."""
        N, m, R = self.n_steps, self.n_inputs, len(self._rows)
        if self._n_slack == 0:
            # the rows are dense: row r holds every column
            self._row_starts = np.arange(0, R * N * m, N * m, dtype=np.int32)
            self._row_columns = np.tile(np.arange(N * m, dtype=np.int32), R)
            return
        per = N * m + 2
        self._row_starts = np.arange(0, R * per, per, dtype=np.int32)
        cols = np.empty((R, per), dtype=np.int32)
        cols[:, :N * m] = np.arange(N * m)
        cols[:, N * m] = N * m + np.arange(R)  # sigma+: value - sigma+ <= upper
        cols[:, N * m + 1] = N * m + R + np.arange(R)  # sigma-: value + sigma- >= lower
        self._row_columns = cols.ravel()

    def _make_sparse_pattern(self):
        """CSR pattern of the sparse LP: columns du (N m) | y_0..y_N ((N+1) n) | slack; rows
        region | node | dynamics (region and node rows first, so that rows 0..R-1 are the
        constraint rows of LPResult)."""
        N, n, m, R = self.n_steps, self.n_states, self.n_inputs, len(self._rows)
        K = len(self._node_q)
        ycol = N * m  # column of y_0[0]
        scol = N * m + (N + 1) * n
        index, counts = [], []
        # region rows: y_q[state] (+ slack)
        reg = ycol + self._row_q * n + self._row_state
        if self._n_slack:
            index.append(np.stack([reg, scol + np.arange(R), scol + R + np.arange(R)],
                                  axis=1).ravel())
            counts.append(np.full(R, 3))
        else:
            index.append(reg)
            counts.append(np.ones(R, dtype=int))
        # node rows: y_q[0..n-1], y_q2[0..n-1], du_p[0..m-1], du_p2[0..m-1] (q2 != q and
        # p2 != p, NodeRows): a held row's second node and step carry weight 0
        node = np.concatenate([ycol + self._node_q[:, None] * n + np.arange(n),
                               ycol + self._node_q2[:, None] * n + np.arange(n),
                               self._node_input_q[:, None] * m + np.arange(m),
                               self._node_input_q2[:, None] * m + np.arange(m)], axis=1)
        index.append(node.ravel())
        counts.append(np.full(K, 2 * (n + m)))
        # dynamics rows (q, a): y_{q+1}[a], y_q[0..n-1], du_q[0..m-1]
        q = np.repeat(np.arange(N), n)
        a = np.tile(np.arange(n), N)
        dyn = np.concatenate([(ycol + (q + 1) * n + a)[:, None],
                              ycol + q[:, None] * n + np.arange(n),
                              q[:, None] * m + np.arange(m)], axis=1)
        index.append(dyn.ravel())
        counts.append(np.full(N * n, 1 + n + m))
        counts = np.concatenate(counts)
        starts = np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.int32)
        n_cols = scol + self._n_slack
        n_rows = R + K + N * n
        region_values = (np.tile([1.0, -1.0, 1.0], R) if self._n_slack else np.ones(R))
        self._sparse_pattern = dict(starts=starts, index=np.concatenate(index).astype(np.int32),
                                    n_cols=n_cols, n_rows=n_rows, ycol=ycol,
                                    region_values=region_values)
        return self._sparse_pattern

    # ---- coefficients ---------------------------------------------------------------------

    def functional_coefficients(self, Ad, Bd, method: str = "adjoint"
                                ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Coefficients of the objective and the region rows on ``du`` and ``dx_0``.

        ``method='adjoint'`` uses one backward sweep (O(N)); ``'full'`` forms the lifted
        matrix G and the selector explicitly (O(N^2), for checking and for users who want G).

        Parameters
        ----------
        Ad, Bd : ndarray, shapes (N, n, n) and (N, n, m)
            Discrete path-domain model (eqs. 13-15).
        method : {'adjoint', 'full'}
            How the rows are built (see above); both give the same coefficients to ~1e-10.

        Returns
        -------
        input_coefficients : ndarray, shape (R+1, N m)
        initial_coefficients : ndarray, shape (R+1, n)
        """
        return self._functionals(Ad, Bd, method, self._weights)

    def _functionals(self, Ad, Bd, method, weights):
        N, n, m = self.n_steps, self.n_states, self.n_inputs
        if method == "adjoint":
            cu, c0 = adjoint_functionals(Ad, Bd, weights)
            return cu.reshape(-1, N * m), c0
        if method == "full":
            G = lifted_matrix(Ad, Bd)
            Phi = free_response_matrix(Ad)
            W = weights.transpose(2, 0, 1).reshape(-1, (N + 1) * n)
            return W[:, n:] @ G, W[:, :n] + W[:, n:] @ Phi
        raise ValueError(f"unknown LP build method {method!r}; use 'adjoint', 'full' or "
                         f"'sparse'")

    def _lap_node_rows(self, x_nominal, u_nominal, step_times) -> None:
        """A corridor's coefficients and bounds about this lap (its foot points move), an
        input rate's bounds from the lap's times."""
        for (c, r), sl in zip(self._node_specs, self._node_slices, strict=True):
            if isinstance(c, InputRateConstraint):
                if step_times is None:
                    raise ConfigurationError(
                        f"input rate constraint {c.name!r}: solve needs step_times, the "
                        f"lap's times at the step middles (FlexibleTimeILC.update passes "
                        f"them)")
                if np.shape(step_times) != (self.n_steps,):
                    raise ConfigurationError(f"step_times must have shape ({self.n_steps},), "
                                             f"got {np.shape(step_times)}")
                bound = c.bounds(step_times, u_nominal)
                self._node_lower[sl], self._node_upper[sl] = -bound, bound
            if isinstance(c, Corridor):
                pos = list(c.position_indices)
                normal, lo, hi = c.rows(np.ascontiguousarray(x_nominal[:, pos]), r.x_node)
                self._node_a[sl] = 0.0
                self._node_a[sl, pos[0]], self._node_a[sl, pos[1]] = normal[:, 0], normal[:, 1]
                self._node_lower[sl], self._node_upper[sl] = lo, hi

    def _set_objective(self, objective_weights) -> None:
        N, n, m = self.n_steps, self.n_states, self.n_inputs
        if objective_weights is None and self._lap_objective:
            raise ConfigurationError(
                f"the problem's objective ({type(self.problem.objective).__name__}) is "
                f"linearised about each lap: solve needs objective_weights, from its "
                f"linearize() (FlexibleTimeILC.update passes them)")
        if objective_weights is None and not self._overridden:
            return  # the problem's own weights, in place since __init__
        if objective_weights is None:
            wx, wu = self._base_weights
        else:
            wx = np.asarray(objective_weights[0], dtype=float)
            wu = np.asarray(objective_weights[1], dtype=float)
            if wx.shape != (N + 1, n) or wu.shape != (N, m):
                raise ConfigurationError(f"objective_weights must have shapes ({N + 1}, {n}) "
                                         f"and ({N}, {m}), got {wx.shape} and {wu.shape}")
            if not (np.isfinite(wx).all() and np.isfinite(wu).all()):
                raise FlexILCError("economic LP: the objective's weights on this lap are NaN "
                                   "or inf")
        self._weights[:, :, 0] = wx
        self._wu = wu
        self._wu_flat = wu.ravel()
        self._overridden = objective_weights is not None

    # ---- solve ----------------------------------------------------------------------------

    def solve(
        self,
        Ad: NDArray[np.float64],
        Bd: NDArray[np.float64],
        x_nominal: NDArray[np.float64],
        u_nominal: NDArray[np.float64],
        dx0: NDArray[np.float64] | None = None,
        method: str = "adjoint",
        u_feedforward: NDArray[np.float64] | None = None,
        Ad_free: NDArray[np.float64] | None = None,
        objective_weights: tuple[NDArray[np.float64], NDArray[np.float64]] | None = None,
        du_limit: float | ArrayLike | None = None,
        step_times: ArrayLike | None = None,
        du_weight: float | ArrayLike | None = None,
        du_offset: ArrayLike | None = None,
        du_lower: ArrayLike | None = None,
        du_upper: ArrayLike | None = None,
        row_shift: ArrayLike | None = None,
    ) -> LPResult:
        """Solve the LP about a nominal lap.

        Parameters
        ----------
        Ad, Bd : ndarrays, shapes (N, n, n), (N, n, m)
            Discrete path-domain model (eqs. 13-15).
        x_nominal : ndarray, shape (N+1, n)
            Nominal states ``x^k`` on the path grid.
        u_nominal : ndarray, shape (N, m)
            Nominal inputs on the path steps (for absolute input bounds).
        dx0 : ndarray, shape (n,), optional
            Deviation of the next lap's start state; zero as in the paper if omitted.
        method : {'adjoint', 'full', 'sparse'}
            The formulation (class docstring): 'adjoint' is O(N) (condensed without node
            rows, sparse with them), 'full' the condensed form from the explicit G, 'sparse'
            the states as variables with the dynamics as equality rows.
        u_feedforward : ndarray, shape (N, m), optional
            The feedforward the lap was flown with, on the path steps; needed (only) with
            the problem's ``feedforward_change_limit``.
        Ad_free : ndarray, shape (N, n, n), optional
            The discrete model that propagates the start deviation ``dx0`` (default ``Ad``,
            the paper's open loop): the closed loop ``exp((A + B K) ds)`` when the feedback
            acts on the deviation from the next reference (``ILCSettings`` option
            ``start_deviation_model='closed_loop'``). ``dx`` is then the forced response
            to ``du`` (through ``Ad``) plus the free response to ``dx0`` (through it).
        objective_weights : (ndarray, ndarray), optional
            ``(Psi_x, Psi_u)`` of shapes (N+1, n) and (N, m) for this lap, replacing the
            problem's; required when its objective is a :class:`LapObjective` (from its
            ``linearize``).
        du_limit : float or array_like, shape (m,), optional
            This solve's bound ``|du| <= du_limit`` instead of the problem's (a step rule
            that changes the limit from lap to lap, :class:`~flexilc.core.TrustRegion`).
        step_times : array_like, shape (N,), optional
            The lap's times (s) at the step middles ``s_{q+1/2}``; required (only) with an
            :class:`InputRateConstraint` (its bounds ``max_rate * dt_q``, or the lap's own
            rate where that is faster).
        du_weight : float or array_like, shape (m,), optional
            ``h > 0`` (one per input): solve the proximal QP instead of the LP, the
            objective penalised by ``sum_j h . du_j^2 / 2`` (objective units per input unit
            squared;
            :class:`~flexilc.core.TrustRegion` ``shape='proximal'``). The step then grows
            with the objective's gradient at each step instead of jumping to a corner of
            ``|du| <= du_limit`` wherever the gradient is not zero. ``LPResult.objective``
            stays the linear model's change of the objective (without the penalty).
        du_offset : ndarray, shape (N, m), optional
            The step already taken when ``x_nominal, u_nominal`` is itself a predicted lap
            ``u^k + du_offset`` (an inner iteration, :mod:`flexilc.core.inner_iteration`):
            the input-change limit (eq. 26) then bounds the whole step ``du_offset + du``
            from the lap flown; the proximal term weighs ``du``, the step from that point.
        du_lower, du_upper : array_like, shape (N, m), optional
            Per-step bounds ``du_lower <= du <= du_upper`` on this solve's step (from
            ``u_nominal``, not counting ``du_offset``), narrowing the other input bounds;
            ``-inf``/``inf`` where there is none. E.g. the one-sided bound of a known
            actuator's saturation (``du <= 0`` where the input sits on its upper limit:
            :func:`~flexilc.core.inner_iteration.one_sided_jacobians`). None (default): no
            narrowing, the solution as without them. The proximal QP has the same columns.
        row_shift : array_like, shape (R,), optional
            Where each region row (a waypoint box's or window's state, in
            :attr:`row_names` order) holds its state, in path steps from its node ``q``,
            each in [-1, 1]: the row is on ``(1 - w) x_a + w x_b``, the linear
            interpolation between the node and its neighbour (``a, b, w = q, q + 1, d`` for
            ``d >= 0``, ``q - 1, q, 1 + d`` below; clipped to the grid), e.g. a lap's closest
            pass to a box between two nodes (:meth:`closest_pass_shift`). None or zeros
            (default): at the node, the paper's rows (eq. 22). Only the condensed
            formulation (no node rows, ``method`` 'adjoint' or 'full').

        Returns
        -------
        LPResult
            Also when HiGHS finds no optimum (``success`` False): its status, and what the
            input bounds allow each row alone, for :meth:`LPResult.explain_infeasibility`.
            ``dx`` is recomputed from ``du`` by :func:`propagate` in either formulation.

        Raises
        ------
        FlexILCError
            If the model, the nominal lap or an input bound is NaN or inf.
        InfeasibleUpdateError
            Before HiGHS, if an absolute input bound excludes the recorded input by more
            than ``du_limit`` (a column with lower bound above its upper bound): the
            message names the input, the step, the bound and the recorded value; ``result``
            is the unsolved LP.
        ConfigurationError
            A lap objective without ``objective_weights``, or weights of the wrong shape.
        """
        if method not in ("adjoint", "full", "sparse"):
            raise ValueError(f"unknown LP build method {method!r}; use 'adjoint', 'full' or "
                             f"'sparse'")
        self._set_objective(objective_weights)
        self._du_limit_now = du_limit  # this solve's |du| bound (None: the problem's)
        if du_weight is not None:
            du_weight = _per_input(du_weight, self.n_inputs, "du_weight")
            if not (np.isfinite(du_weight).all() and np.all(du_weight > 0)):
                raise ConfigurationError(f"du_weight must be positive and finite, got "
                                         f"{du_weight}")
        self._du_weight_now = du_weight
        self._du_offset_now = None
        if du_offset is not None:
            offset = np.asarray(du_offset, dtype=float)
            if offset.shape != (self.n_steps, self.n_inputs) or not np.isfinite(offset).all():
                raise ConfigurationError(f"du_offset must be finite with shape "
                                         f"({self.n_steps}, {self.n_inputs}), got "
                                         f"{offset.shape}")
            self._du_offset_now = offset.ravel()
        self._du_step_now = (self._step_bound(du_lower, "du_lower", -np.inf),
                             self._step_bound(du_upper, "du_upper", np.inf))
        self._row_shift_now = self._check_row_shift(row_shift, method)
        if self.n_node_rows:
            self._lap_node_rows(x_nominal, u_nominal, step_times)
        if method == "sparse" or (method == "adjoint" and self.n_node_rows):
            return self._solve_sparse(Ad, Bd, x_nominal, u_nominal, dx0, u_feedforward,
                                      Ad_free)
        return self._solve_condensed(Ad, Bd, x_nominal, u_nominal, dx0, method, u_feedforward,
                                     Ad_free)

    def _check_row_shift(self, row_shift, method: str) -> NDArray[np.float64] | None:
        """A solve's ``row_shift`` (None when none is given or all are zero)."""
        if row_shift is None:
            return None
        shift = np.asarray(row_shift, dtype=float)
        R = len(self._rows)
        if shift.shape != (R,) or not np.isfinite(shift).all() or np.abs(shift).max(
                initial=0.0) > 1.0:
            raise ConfigurationError(f"row_shift must have shape ({R},) with values in "
                                     f"[-1, 1] (path steps), got shape {shift.shape}")
        if not shift.any():
            return None
        if self.n_node_rows or method == "sparse":
            raise ConfigurationError(
                "row_shift (region rows between nodes, ilc.waypoint_rows='closest_pass') "
                "needs the condensed LP: no node rows (corridor, node constraints, input "
                "rate) and lp_method 'adjoint' or 'full'")
        return shift

    def _row_nodes(self, shift: NDArray[np.float64]
                   ) -> tuple[NDArray[np.intp], NDArray[np.intp], NDArray[np.float64]]:
        """``(a, b, w)`` of every region row at ``shift``: its value is ``(1 - w) x_a[state]
        + w x_b[state]``."""
        q, N = self._row_q, self.n_steps
        up = shift >= 0.0
        a = np.where(up, q, np.maximum(q - 1, 0))
        b = np.where(up, np.minimum(q + 1, N), q)
        w = np.where(up, shift, 1.0 + shift)
        w = np.where(a == b, 0.0, w)  # at the grid's end: the node itself
        return a, b, w

    def _row_weights_and_values(self, x_nominal):
        """The functional weights (objective and region rows) and the rows' nominal values,
        with this solve's ``row_shift``."""
        if self._row_shift_now is None:
            return self._weights, x_nominal[self._row_q, self._row_state]
        a, b, w = self._row_nodes(self._row_shift_now)
        weights = self._weights.copy()
        R = len(self._rows)
        r = np.arange(1, R + 1)
        weights[self._row_q, self._row_state, r] = 0.0
        np.add.at(weights, (a, self._row_state, r), 1.0 - w)
        np.add.at(weights, (b, self._row_state, r), w)
        values = (1.0 - w) * x_nominal[a, self._row_state] + w * x_nominal[b, self._row_state]
        return weights, values

    def closest_pass_shift(self, x_nominal: ArrayLike, states: Sequence[int]
                           ) -> NDArray[np.float64]:
        """Where a lap passes closest to each box, for :meth:`solve`'s ``row_shift``.

        For every region constraint whose states all lie in ``states`` (a waypoint box on
        the position), the point of the lap's polyline between the nodes ``q - 1`` and ``q
        + 1`` (``q`` the box's node) nearest the box's centre, in the norm scaled by the
        box's half-widths, as a shift in path steps from ``q``; 0 for the other rows (a
        window on the heading). A lap that crosses a box obliquely passes the grid node
        ``s_w`` (the reference path's normal there) off the box's middle, where a row on
        the node binds along the track although the lap passes through the box.

        Parameters
        ----------
        x_nominal : array_like, shape (N+1, n)
            The lap's states on the path grid.
        states : sequence of int
            The position states (the plant's ``position_indices``).

        Returns
        -------
        ndarray, shape (R,)
            Shifts in [-1, 1], in :attr:`row_names` order.
        """
        x = np.asarray(x_nominal, dtype=float)
        shift = np.zeros(len(self._rows))
        groups = np.asarray(self._row_group, dtype=np.intp)
        N = self.n_steps
        for g in np.unique(groups):
            rows = np.flatnonzero(groups == g)
            st = self._row_state[rows]
            if not set(st.tolist()) <= set(states):
                continue
            q = int(self._row_q[rows[0]])
            lo, hi = self._row_lower[rows], self._row_upper[rows]
            centre, half = 0.5 * (lo + hi), np.maximum(0.5 * (hi - lo), 1e-12)
            best, best_d = 0.0, np.sum(((x[q, st] - centre) / half) ** 2)
            for nb, sign in ((q + 1, 1.0), (q - 1, -1.0)):
                if not 0 <= nb <= N:
                    continue
                p, e = (x[q, st] - centre) / half, (x[nb, st] - x[q, st]) / half
                t = float(np.clip(-(p @ e) / max(float(e @ e), 1e-300), 0.0, 1.0))
                d = float(np.sum((p + t * e) ** 2))
                if d < best_d:
                    best, best_d = sign * t, d
            shift[rows] = best
        return shift

    def _step_bound(self, value, name: str, none: float) -> NDArray[np.float64] | None:
        """A per-step bound of :meth:`solve` flattened like du (None: none given)."""
        if value is None:
            return None
        bound = np.asarray(value, dtype=float)
        if bound.shape != (self.n_steps, self.n_inputs) or np.isnan(bound).any() or (
                bound == -none).any():
            raise ConfigurationError(f"{name} must have shape ({self.n_steps}, "
                                     f"{self.n_inputs}) without NaN or {-none}, got shape "
                                     f"{bound.shape}")
        return bound.ravel()

    def _input_columns(self, u_nominal, u_feedforward):
        """Bounds of the du columns (eq. 26, absolute input bounds, feedforward change)."""
        m = self.n_inputs
        col_lo, col_hi = self._column_bounds(u_nominal, self._du_limit_now)
        if self._ff_limit is not None:
            col_lo, col_hi = self._feedforward_change_bounds(u_nominal, u_feedforward, col_lo,
                                                             col_hi)
        if np.isnan(col_lo).any() or np.isnan(col_hi).any():
            bad = int(np.flatnonzero(np.isnan(col_lo) | np.isnan(col_hi))[0])
            raise FlexILCError(f"economic LP: the input bound of du[{bad // m}, {bad % m}] is "
                               f"NaN (the nominal input u^k there is NaN)")
        return col_lo, col_hi

    def _refuse_crossed(self, col_lo, col_hi, u_nominal, offset, objective, Ad, Bd, dx0):
        if (col_lo > col_hi).any():
            # an absolute input bound beyond the reach of du: HiGHS would call the LP
            # infeasible, and nothing about the rows would say why
            conflicts = self._input_bound_conflicts(u_nominal, col_lo > col_hi)
            result = self._unsolved("Infeasible", Ad, Bd, dx0, offset, objective)
            result.input_bound_conflicts = conflicts
            raise InfeasibleUpdateError(f"economic LP: {conflicts[0]}"
                                        + (f" (and {len(conflicts) - 1} more input"
                                           f"{'s' if len(conflicts) > 2 else ''})"
                                           if len(conflicts) > 1 else ""), result)

    def _node_offset(self, x_abs, u_abs) -> NDArray[np.float64]:
        """``a . (w x_q + (1 - w) x_q2) + b . (v u_p + (1 - v) u_p2)`` of every node row."""
        w = self._node_w[:, None]
        x = w * x_abs[self._node_q] + (1.0 - w) * x_abs[self._node_q2]
        b1, b2 = self._input_coefficients()
        return (np.einsum("kj,kj->k", self._node_a, x)
                + np.einsum("kj,kj->k", b1, u_abs[self._node_input_q])
                + np.einsum("kj,kj->k", b2, u_abs[self._node_input_q2]))

    def _node_values(self) -> NDArray[np.float64]:
        """The node rows' coefficients in the sparse pattern's order (y_q, y_q2, du_p,
        du_p2)."""
        w = self._node_w[:, None]
        b1, b2 = self._input_coefficients()
        return np.concatenate([w * self._node_a, (1.0 - w) * self._node_a, b1, b2],
                              axis=1).ravel()

    def _solve_condensed(self, Ad, Bd, x_nominal, u_nominal, dx0, method, u_feedforward,
                         Ad_free) -> LPResult:
        N, n, m = self.n_steps, self.n_states, self.n_inputs
        dx0 = np.zeros(n) if dx0 is None else np.asarray(dx0, dtype=float)
        K = self.n_node_rows
        weights, nominal_rows = self._row_weights_and_values(x_nominal)
        if K:  # node rows as functionals ('full' only: the dense triangle, for checking)
            weights = np.concatenate([weights, np.zeros((N + 1, n, K))], axis=2)
            self._node_state_weights(weights, len(self._rows) + 1)
        coeff_u, coeff_0 = self._functionals(Ad, Bd, method, weights)
        if Ad_free is not None:  # dx0 propagates through its own model: its own sweep
            coeff_0 = self._functionals(Ad_free, Bd, method, weights)[1]
        free = coeff_0 @ dx0  # effect of dx_0 on every functional
        cost = self._sign * (coeff_u[0] + self._wu_flat)
        A_rows = coeff_u[1:]
        if K:
            A_rows = A_rows.copy()
            self._node_input_rows(A_rows, len(self._rows))
            nominal_rows = np.concatenate([nominal_rows, self._node_offset(x_nominal,
                                                                           u_nominal)])
        offset = nominal_rows + free[1:]
        if not (np.isfinite(cost).all() and np.isfinite(A_rows).all()
                and np.isfinite(offset).all()):
            raise FlexILCError("economic LP: the linearised model or the nominal lap contains "
                               "NaN or inf (check the plant's dynamics and Jacobians on this "
                               "lap, and the start deviation dx_0)")
        lower, upper = self._all_lower(), self._all_upper()
        row_lo = lower - offset
        row_hi = upper - offset
        col_lo, col_hi = self._input_columns(u_nominal, u_feedforward)
        self._refuse_crossed(col_lo, col_hi, u_nominal, offset, float(free[0]), Ad, Bd, dx0)
        self._relax_start_rows(row_lo, row_hi, col_lo, col_hi, Bd)
        transient = (self._start_transient_bounds(row_lo, row_hi, free[1 + len(self._rows):])
                     if K else None)

        R, S = self.n_rows, self._n_slack
        if K:  # every row dense over du and the slack columns (explicit zeros: checking only)
            block = np.zeros((R, N * m + S))
            block[:, :N * m] = A_rows
            if S:
                R0 = len(self._rows)
                block[np.arange(R0), N * m + np.arange(R0)] = -1.0
                block[np.arange(R0), N * m + R0 + np.arange(R0)] = 1.0
            values = block.ravel()
            starts = np.arange(0, R * (N * m + S), N * m + S, dtype=np.int32)
            index = np.tile(np.arange(N * m + S, dtype=np.int32), R)
        elif S:
            block = np.empty((R, N * m + 2))
            block[:, :N * m] = A_rows
            block[:, N * m], block[:, N * m + 1] = -1.0, 1.0
            values, starts, index = block.ravel(), self._row_starts, self._row_columns
        else:
            values, starts, index = A_rows.ravel(), self._row_starts, self._row_columns
        if S:
            cost = np.concatenate([cost, np.full(S, self._penalty)])
            col_lo = np.concatenate([col_lo, np.zeros(S)])
            col_hi = np.concatenate([col_hi, np.full(S, np.inf)])
        model = (("condensed", K), cost, col_lo, col_hi, row_lo, row_hi, starts, index,
                 values)
        h, row_lo, row_hi, solve_ms, status, success = self._run(model, transient)
        if success:
            self._basis = h.getBasis()
            sol = h.getSolution()
            cols = np.asarray(sol.col_value, dtype=float)
            du, slack = cols[:N * m], cols[N * m:]
            duals = np.asarray(sol.row_dual, dtype=float)
        else:
            du, slack = np.zeros(N * m), np.zeros(S)
            duals = np.zeros(R)
        row_values = (A_rows @ du if R else np.zeros(0)) + offset
        if Ad_free is None:
            dx = propagate(Ad, Bd, du.reshape(N, m), dx0)
        else:
            dx = (propagate(Ad, Bd, du.reshape(N, m), np.zeros(n))
                  + propagate(Ad_free, Bd, np.zeros((N, m)), dx0))
        objective = float(coeff_u[0] @ du + self._wu_flat @ du + free[0])
        result = self._result(status, success, objective, du, dx, row_values, duals, solve_ms,
                              col_lo[:N * m], col_hi[:N * m], slack,
                              (row_lo + offset, row_hi + offset))
        if not success:
            result.row_reachable_lower, result.row_reachable_upper = _row_reach(
                A_rows, col_lo[:N * m], col_hi[:N * m], offset)
        return result

    def _solve_sparse(self, Ad, Bd, x_nominal, u_nominal, dx0, u_feedforward, Ad_free
                      ) -> LPResult:
        N, n, m = self.n_steps, self.n_states, self.n_inputs
        P = self._sparse_pattern or self._make_sparse_pattern()
        dx0 = np.zeros(n) if dx0 is None else np.asarray(dx0, dtype=float)
        free = propagate(Ad if Ad_free is None else Ad_free, Bd, np.zeros((N, m)), dx0)
        wx = self._weights[:, :, 0]
        R0, K, S = len(self._rows), self.n_node_rows, self._n_slack
        # absolute value of each row without du: the nominal lap plus the free response
        offset = np.concatenate([x_nominal[self._row_q, self._row_state]
                                 + free[self._row_q, self._row_state],
                                 self._node_offset(x_nominal + free, u_nominal)])
        dyn = np.concatenate([np.ones((N, n, 1)), -Ad, -Bd], axis=2).ravel()
        values = np.concatenate([P["region_values"],
                                 self._node_values(),
                                 dyn])
        if not (np.isfinite(values).all() and np.isfinite(offset).all()
                and np.isfinite(wx).all()):
            raise FlexILCError("economic LP: the linearised model or the nominal lap contains "
                               "NaN or inf (check the plant's dynamics and Jacobians on this "
                               "lap, and the start deviation dx_0)")
        free_objective = float(np.sum(wx * free))
        col_lo, col_hi = self._input_columns(u_nominal, u_feedforward)
        self._refuse_crossed(col_lo, col_hi, u_nominal, offset, free_objective, Ad, Bd, dx0)
        y_lo = np.full((N + 1) * n, -np.inf)
        y_hi = np.full((N + 1) * n, np.inf)
        y_lo[:n] = y_hi[:n] = 0.0  # y_0 = 0: the start deviation is in the free response
        cost = np.concatenate([self._sign * self._wu_flat, self._sign * wx.ravel(),
                               np.full(S, self._penalty)])
        lo = np.concatenate([col_lo, y_lo, np.zeros(S)])
        hi = np.concatenate([col_hi, y_hi, np.full(S, np.inf)])
        zeros = np.zeros(N * n)
        row_lo = np.concatenate([self._all_lower() - offset, zeros])
        row_hi = np.concatenate([self._all_upper() - offset, zeros])
        self._relax_start_rows(row_lo, row_hi, col_lo, col_hi, Bd)
        transient = (self._start_transient_bounds(row_lo, row_hi,
                                                  self._node_offset(free, np.zeros((N, m))))
                     if K else None)
        model = (("sparse",), cost, lo, hi, row_lo, row_hi, P["starts"], P["index"], values)
        h, row_lo, row_hi, solve_ms, status, success = self._run(model, transient,
                                                                 pricing_retry=True)
        R = R0 + K
        if success:
            self._basis = h.getBasis()
            sol = h.getSolution()
            cols = np.asarray(sol.col_value, dtype=float)
            du, slack = cols[:N * m], cols[P["n_cols"] - S:]
            duals = np.asarray(sol.row_dual, dtype=float)[:R]
        else:
            du, slack, duals = np.zeros(N * m), np.zeros(S), np.zeros(R)
        forced = propagate(Ad, Bd, du.reshape(N, m), np.zeros(n))
        dx = forced + free
        row_values = np.concatenate([x_nominal[self._row_q, self._row_state]
                                     + dx[self._row_q, self._row_state],
                                     self._node_offset(x_nominal + dx,
                                                       u_nominal + du.reshape(N, m))])
        objective = float(np.sum(wx * dx) + self._wu_flat @ du)
        result = self._result(status, success, objective, du, dx, row_values, duals, solve_ms,
                              col_lo, col_hi, slack, (row_lo[:R] + offset, row_hi[:R] + offset))
        if not success:
            result.row_reachable_lower, result.row_reachable_upper = self._sparse_reach(
                Ad, Bd, col_lo, col_hi, offset)
        return result

    def _sparse_reach(self, Ad, Bd, col_lo, col_hi, offset):
        """Each row's reachable range for an infeasibility message, by the adjoint sweep
        (region rows always; node rows when their functionals fit in ~40 MB, else +-inf:
        not named alone)."""
        N, n = self.n_steps, self.n_states
        R0, K = len(self._rows), self.n_node_rows
        include = K if (N + 1) * n * (R0 + K) * 8 <= 40e6 else 0
        weights = np.zeros((N + 1, n, R0 + include))
        weights[self._row_q, self._row_state, np.arange(R0)] = 1.0
        if include:
            self._node_state_weights(weights, R0)
        A = self._functionals(Ad, Bd, "adjoint", weights)[0]
        if include:
            self._node_input_rows(A, R0)
        lo, hi = _row_reach(A, col_lo, col_hi, offset[:R0 + include])
        pad = R0 + K - lo.size
        return (np.concatenate([lo, np.full(pad, -np.inf)]),
                np.concatenate([hi, np.full(pad, np.inf)]))

    def _relax_start_rows(self, row_lo, row_hi, col_lo, col_hi, Bd) -> None:
        """Node rows with input coefficients on the first two steps alone (inputs of steps
        0 and 1, states at nodes 0 and 1), in place: the start state is given, which no du
        changes, so a row it puts beyond the reach of du_0 and du_1 (in continuous
        operation, the last lap's end) asks for the nearest value they can reach instead of
        making the LP infeasible. A row on x_1 (a step middle, a node between steps 0 and
        1, a held step's end) reaches through ``B_0`` as well; a flown row at node 1 sets
        ``(u_0 + u_1) / 2``, still off the cap half a step after a start that is."""
        w = self._node_w
        b1, b2 = self._input_coefficients()
        states_early = (self._node_q <= 1) & ((w == 1.0) | (self._node_q2 <= 1))
        inputs_early = ((self._node_input_q <= 1)
                        & (~b2.any(axis=1) | (self._node_input_q2 <= 1)))
        first = np.flatnonzero((b1.any(axis=1) | b2.any(axis=1)) & states_early
                               & inputs_early)
        if not first.size:
            return
        m = self.n_inputs
        on_node_1 = (np.where(self._node_q == 1, w, 0.0)
                     + np.where(self._node_q2 == 1, 1.0 - w, 0.0))[first, None]
        on_step = [np.where((self._node_input_q == j)[:, None], b1, 0.0)[first]
                   + np.where((self._node_input_q2 == j)[:, None], b2, 0.0)[first]
                   for j in (0, 1)]
        # the rows' coefficients on du_0 and du_1, side by side
        c = np.concatenate([on_step[0] + on_node_1 * (self._node_a[first]
                                                      @ np.asarray(Bd)[0]),
                            on_step[1]], axis=1)
        lo, hi = col_lo[:2 * m], col_hi[:2 * m]  # du_0's and du_1's bounds
        with np.errstate(invalid="ignore"):
            reach_lo = np.where(c > 0, c * lo, np.where(c < 0, c * hi, 0.0)).sum(axis=1)
            reach_hi = np.where(c > 0, c * hi, np.where(c < 0, c * lo, 0.0)).sum(axis=1)
        rows = len(self._rows) + first
        row_lo[rows] = np.minimum(row_lo[rows], reach_hi)
        row_hi[rows] = np.maximum(row_hi[rows], reach_lo)

    def _start_transient_bounds(self, row_lo, row_hi, start_effect):
        """The node rows' bounds widened for the start deviation's transient, or None when
        it widens nothing: the free response to ``dx_0`` (``a . z_q``, which no du of this LP
        changes; zero in discrete operation) may push a row outward, by its own size:
        ``lower + min(c, 0) <= value <= upper + max(c, 0)``. Used only when the LP is
        infeasible without it (:meth:`_widen_if_infeasible`): the rows hold on the
        prediction, transient included, wherever some du within its bounds can keep them
        (the widened rows let the flown lap exceed a turn-rate cap by the transient:
        2.18 rad/s under a 2 rad/s cap in the first path steps of continuous laps). Not a
        row on the start state alone (node 0): there ``z_0 = dx_0`` is the start itself, not
        a predicted transient (:meth:`_relax_start_rows` asks for the nearest value du_0
        reaches instead)."""
        start_only = (self._node_q == 0) & (self._node_w == 1.0)
        effect = np.where(start_only, 0.0, start_effect)
        if not np.any(effect):
            return None
        rows = len(self._rows) + np.arange(self.n_node_rows)
        wide_lo, wide_hi = row_lo.copy(), row_hi.copy()
        wide_lo[rows] += np.minimum(effect, 0.0)
        wide_hi[rows] += np.maximum(effect, 0.0)
        return rows, wide_lo, wide_hi

    def _run(self, model: tuple, transient, pricing_retry: bool = False):
        """Load and solve ``model`` (the arguments of :meth:`_load`): HiGHS's verdict, from a
        fresh model if it gave none, then the start transient's widened rows if infeasible.

        Returns ``(h, row_lo, row_hi, solve_ms, status, success)``: the row bounds of the
        solve kept, its time in ms (loading included), HiGHS's model status and whether it
        is optimal. ``pricing_retry`` (the sparse LP): a solve that ends neither optimal nor
        infeasible is first run again from scratch with HiGHS's own choice of pricing.
        """
        row_lo, row_hi = model[4], model[5]
        t0 = time.perf_counter()
        h = self._load(*model)
        h.run()
        if pricing_retry and h.getModelStatus() not in (highspy.HighsModelStatus.kOptimal,
                                                        highspy.HighsModelStatus.kInfeasible):
            # Dantzig pricing can stall on a badly scaled LP (a du bound of 1e-7 did):
            # once more from scratch with HiGHS's own choice of pricing
            h.setOptionValue("simplex_dual_edge_weight_strategy", -1)
            h.clearSolver()
            h.run()
            h.setOptionValue("simplex_dual_edge_weight_strategy", 0)
        h = self._fresh_if_no_verdict(h, model)  # a verdict first, then (infeasible) widen
        row_lo, row_hi = self._widen_if_infeasible(h, row_lo, row_hi, transient)
        solve_ms = (time.perf_counter() - t0) * 1e3
        status = h.modelStatusToString(h.getModelStatus())
        return (h, row_lo, row_hi, solve_ms, status,
                h.getModelStatus() == highspy.HighsModelStatus.kOptimal)

    def _widen_if_infeasible(self, h, row_lo, row_hi, transient):
        """Solve once more with the start transient's widened node rows
        (:meth:`_start_transient_bounds`) when the LP with the rows on the whole prediction is
        infeasible; the row bounds of the solve kept. In continuous operation at the AWE
        case's turn-rate cap the open-loop transient of a start heading offset larger than
        the input-change limit can take up made the LPs infeasible from lap 5 on."""
        if transient is None or h.getModelStatus() != highspy.HighsModelStatus.kInfeasible:
            return row_lo, row_hi
        rows, wide_lo, wide_hi = transient
        h.changeRowsBounds(rows.size, rows.astype(np.int32), wide_lo[rows], wide_hi[rows])
        h.run()
        self.widened_start_rows += 1
        return wide_lo, wide_hi

    def _all_lower(self) -> NDArray[np.float64]:
        return (np.concatenate([self._row_lower, self._node_lower]) if self.n_node_rows
                else self._row_lower)

    def _all_upper(self) -> NDArray[np.float64]:
        return (np.concatenate([self._row_upper, self._node_upper]) if self.n_node_rows
                else self._row_upper)

    def _result(self, status, success, objective, du, dx, row_values, duals, solve_ms, col_lo,
                col_hi, slack, effective) -> LPResult:
        """The LPResult; ``effective``: the rows' absolute bounds as the LP had them (node
        rows widened at the start, :meth:`_allow_start_transient`), for what is active."""
        N, m, R0 = self.n_steps, self.n_inputs, len(self._rows)
        lower, upper = effective
        width = np.abs(upper - lower)
        tol = 1e-7 * (1.0 + np.where(np.isfinite(width), width, 0.0))  # one-sided: 1e-7
        at_lo = np.abs(row_values - lower) <= tol
        at_hi = ~at_lo & (np.abs(row_values - upper) <= tol)
        active = [self.row_names[r] + (" lower" if at_lo[r] else " upper")
                  for r in np.flatnonzero(at_lo | at_hi)]
        at_bound = int(np.sum((np.abs(du - col_lo) <= 1e-9) | (np.abs(du - col_hi) <= 1e-9)))
        row_slack = np.zeros(R0 + self.n_node_rows)
        if self._n_slack and success:
            row_slack[:R0] = slack[:R0] + slack[R0:2 * R0]
        states = np.concatenate([self._row_state, np.full(self.n_node_rows, -1, np.intp)])
        return LPResult(
            status=status, success=success, objective=objective, du=du.reshape(N, m), dx=dx,
            row_names=list(self.row_names), row_values=row_values,
            row_lower=self._all_lower().copy(), row_upper=self._all_upper().copy(),
            active_constraints=active, inputs_at_bound=at_bound if success else 0,
            row_duals=duals, solve_ms=solve_ms, row_states=states, row_slack=row_slack,
        )

    def _unsolved(self, status: str, Ad, Bd, dx0, offset, objective: float) -> LPResult:
        """The result of an LP not passed to HiGHS: du = 0."""
        du = np.zeros((self.n_steps, self.n_inputs))
        return LPResult(
            status=status, success=False, objective=objective, du=du,
            dx=propagate(Ad, Bd, du, dx0), row_names=list(self.row_names),
            row_values=offset.copy(), row_lower=self._all_lower().copy(),
            row_upper=self._all_upper().copy(), row_duals=np.zeros(self.n_rows),
            row_states=np.concatenate([self._row_state,
                                       np.full(self.n_node_rows, -1, np.intp)]),
            row_slack=np.zeros(self.n_rows))

    def _input_bound_conflicts(self, u_nominal, crossed) -> list[str]:
        """One sentence per input whose absolute bound the recorded input misses by more
        than du_limit, at its first such step."""
        N, m = self.n_steps, self.n_inputs
        crossed = crossed.reshape(N, m)
        u = np.asarray(u_nominal, dtype=float).reshape(N, m)
        out = []
        for j in range(m):
            steps = np.flatnonzero(crossed[:, j])
            if not steps.size:
                continue
            q = int(steps[0])
            value, lim = u[q, j], self._du_limit[j]
            upper = None if self._u_upper is None else self._u_upper[j]
            lower = None if self._u_lower is None else self._u_lower[j]
            if upper is not None and value - lim > upper:
                how = f"above input_upper {upper:.4f}"
            elif lower is not None and value + lim < lower:
                how = f"below input_lower {lower:.4f}"
            elif any(b is not None for b in self._du_step_now):
                step_lo, step_hi = (np.full(N * m, none) if b is None else b
                                    for b, none in zip(self._du_step_now, (-np.inf, np.inf),
                                                       strict=True))
                out.append(f"input {j} at step {q}: the per-step bounds du_lower "
                           f"{step_lo[q * m + j]:.4g} / du_upper {step_hi[q * m + j]:.4g} "
                           f"leave no du within the other input bounds (input-change limit "
                           f"{lim:.4f}; {steps.size} of {N} steps of input {j})")
                continue
            else:  # not reached: EconomicProblem refuses crossed bounds
                how = f"outside [{lower}, {upper}]"
            out.append(f"input {j} at step {q} (s in [{q / N:.4f}, {(q + 1) / N:.4f})): the "
                       f"recorded value {value:.4f} is {how} by more than the input-change "
                       f"limit {lim:.4f}, so no du reaches the bound ({steps.size} of {N} "
                       f"steps of input {j})")
        return out

    def _column_bounds(self, u_nominal: NDArray[np.float64], du_limit=None
                       ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        lo, hi = self._du_lo, self._du_hi
        if du_limit is not None:
            lim = _per_input(du_limit, self.n_inputs, "du_limit")
            if not np.all(lim >= 0):  # NaN included
                raise ConfigurationError(f"du_limit must be non-negative, got {du_limit}")
            lo, hi = np.tile(-lim, self.n_steps), np.tile(lim, self.n_steps)
        if self._du_offset_now is not None:  # eq. (26) on the whole step from the lap flown
            lo, hi = lo - self._du_offset_now, hi - self._du_offset_now
        if self._u_lower is not None:
            lo = np.maximum(lo, (self._u_lower - u_nominal).ravel())
        if self._u_upper is not None:
            hi = np.minimum(hi, (self._u_upper - u_nominal).ravel())
        step_lo, step_hi = self._du_step_now
        if step_lo is not None:
            lo = np.maximum(lo, step_lo)
        if step_hi is not None:
            hi = np.minimum(hi, step_hi)
        return lo, hi

    def _feedforward_change_bounds(self, u_nominal, u_feedforward, lo, hi):
        """The column bounds narrowed by ``|u^k + du - u_ff^k| <= feedforward_change_limit``."""
        if u_feedforward is None:
            raise ConfigurationError("the problem has a feedforward_change_limit: solve needs "
                                     "u_feedforward, the feedforward the lap was flown with")
        N, m = self.n_steps, self.n_inputs
        u_ff = np.asarray(u_feedforward, dtype=float)
        if u_ff.shape != (N, m):
            raise ConfigurationError(f"u_feedforward must have shape ({N}, {m}), got "
                                     f"{u_ff.shape}")
        feedback = (u_ff - u_nominal).ravel()  # du that leaves the feedforward as it was
        limit = np.tile(self._ff_limit, N)
        lo2, hi2 = np.maximum(lo, feedback - limit), np.minimum(hi, feedback + limit)
        empty = np.flatnonzero(lo2 > hi2)
        if empty.size:
            k = int(empty[0])
            raise InfeasibleUpdateError(
                f"economic LP: the feedforward-change limit {self._ff_limit[k % m]:g} and the "
                f"input-change limit cannot both hold at step {k // m} (input {k % m}): the "
                f"lap's feedback there is {-feedback[k]:.4g}, more than the two limits "
                f"together ({empty.size} of {N * m} inputs)")
        return lo2, hi2

    def _fresh_if_no_verdict(self, h: highspy.Highs, model: tuple) -> highspy.Highs:
        """The model solved once more, from a fresh model, when HiGHS stopped without a
        verdict (``_NO_VERDICT``); ``h`` otherwise.

        Warm-started from the last lap's basis, with node rows, HiGHS has returned 'Not
        Set' or 'Unknown' on LPs that a fresh model solves ('Optimal'): without this the
        turn_rate_corridor example's fixed-time runs stopped after 87 and 29 laps (discrete
        and continuous). Every solve of either formulation goes through here.
        """
        if h.getModelStatus() not in _NO_VERDICT:
            return h
        self._highs, self._basis = None, None
        h = self._load(*model)
        h.run()
        return h

    def _load(self, structure, cost, col_lo, col_hi, row_lo, row_hi, starts, index, values
              ) -> highspy.Highs:
        # numpy's +-inf is HiGHS's infinity (highspy.kHighsInf == inf): bounds pass as they are
        n_cols, n_rows = cost.size, row_lo.size
        if structure != self._structure:
            self._highs, self._basis = None, None  # another formulation: a new instance
        for _attempt in range(2):
            if self._highs is None:
                self._highs, self._structure = self._new_highs(structure), structure
            h = self._highs
            h.clearModel()  # the whole model every solve (class docstring); options stay
            statuses = [h.addCols(n_cols, cost, col_lo, col_hi, 0, np.zeros(0, np.int32),
                                  np.zeros(0, np.int32), np.zeros(0))]
            if n_rows:
                statuses.append(h.addRows(n_rows, row_lo, row_hi, values.size, starts, index,
                                          values))
            if highspy.HighsStatus.kError not in statuses:
                break
            self._highs = None  # a half-loaded model is never solved: once more afresh
        else:
            raise FlexILCError(f"economic LP: HiGHS refused the model ({n_cols} columns, "
                               f"{n_rows} rows, {values.size} nonzeros)")
        self._set_hessian(h, n_cols)
        if self._basis is not None:
            # the last optimal basis (which constraints were active) is usually a few
            # pivots from the next one
            if h.setBasis(self._basis) == highspy.HighsStatus.kError:
                self._basis = None
        return h

    @staticmethod
    def _new_highs(structure) -> highspy.Highs:
        """A HiGHS instance with the options of every solve of formulation ``structure``."""
        h = _QuietHighs()
        h.setOptionValue("output_flag", False)
        h.setOptionValue("presolve", "off")  # small LP, warm-started: presolve only costs
        h.setOptionValue("solver", "simplex")
        # HiGHS's QP solver can cycle on a proximal step (measured: a lap of the known-
        # actuator run, docs/robustness.md, ran for minutes); a bound makes it a failed
        # solve, which _solve_step takes as its box step
        h.setOptionValue("qp_iteration_limit", QP_ITERATION_LIMIT)
        if structure[0] == "sparse":
            # Dantzig pricing: dual steepest-edge weights are recomputed after setBasis,
            # one BTRAN per row, O(rows^2) for the ~6 N rows here (measured at N = 1600:
            # 877 ms a solve for 7 pivots; 30 ms with Dantzig, 35 ms with Devex)
            h.setOptionValue("simplex_dual_edge_weight_strategy", 0)
        return h

    def _set_hessian(self, h: highspy.Highs, n_cols: int) -> None:
        """The proximal term ``(du_weight / 2) |du|^2`` on the du columns (the first N m of
        either formulation) as HiGHS's Hessian, or none (a model just loaded has none):
        HiGHS then solves a convex QP."""
        weight = self._du_weight_now
        if weight is not None:
            nu = self.n_steps * self.n_inputs
            start = np.concatenate([np.arange(nu + 1, dtype=np.int32),
                                    np.full(n_cols - nu, nu, np.int32)])
            index, value = np.arange(nu, dtype=np.int32), np.tile(weight, self.n_steps)
            status = h.passHessian(n_cols, value.size, highspy.HessianFormat.kTriangular,
                                   start, index, value)
            if status == highspy.HighsStatus.kError:
                raise FlexILCError(f"economic LP: HiGHS refused the proximal weight "
                                   f"du_weight={weight}")
        # HiGHS's QP solver checks its answer against the LP's primal tolerance (1e-7) and
        # calls it a 'Solve error' on the badly scaled sparse formulation with node rows
        # (measured: 1.5e-5 on the turn-rate cap and corridor); a QP row met to 1e-4 (m,
        # rad) is far inside the boxes' margins (waypoint_margin_m: 0.01 m)
        h.setOptionValue("primal_feasibility_tolerance",
                         _FEASIBILITY_TOLERANCE if weight is None else
                         _QP_FEASIBILITY_TOLERANCE)

    # ---- warm start, for a checkpoint ----------------------------------------------------

    def warm_start(self) -> dict[str, NDArray]:
        """What the next solve starts from, as arrays a checkpoint can store.

        Returns
        -------
        dict
            ``lp_structure`` (the formulation, a string), ``lp_basis_columns`` and
            ``lp_basis_rows`` (HiGHS's basis status of each column and row, int8); empty
            before the first optimal solve.
        """
        if self._basis is None or not self._basis.valid:
            return {}
        return {"lp_structure": np.array("/".join(map(str, self._structure))),
                "lp_basis_columns": np.array([int(v) for v in self._basis.col_status],
                                             dtype=np.int8),
                "lp_basis_rows": np.array([int(v) for v in self._basis.row_status],
                                          dtype=np.int8)}

    def restore_warm_start(self, state) -> None:
        """Start the next solve from a basis :meth:`warm_start` gave (a resumed run).

        A basis of another formulation, or whose sizes do not match the model, is dropped
        when the model is loaded: that solve starts cold.

        Parameters
        ----------
        state : mapping of str to ndarray
            :meth:`warm_start`'s arrays (other keys are ignored; without them nothing
            changes: a cold start).

        Raises
        ------
        ConfigurationError
            One of the three arrays is missing, an array is not a vector of HiGHS basis
            statuses (0..4), or the formulation is not one of this class's.
        """
        keys = ("lp_structure", "lp_basis_columns", "lp_basis_rows")
        if not any(key in state for key in keys):
            return
        missing = [key for key in keys if key not in state]
        if missing:
            raise ConfigurationError(f"a warm start needs {', '.join(keys)}; "
                                     f"{', '.join(missing)} missing")
        basis = highspy.HighsBasis()
        for key, name in (("lp_basis_columns", "col_status"), ("lp_basis_rows", "row_status")):
            codes = np.asarray(state[key])
            if (codes.ndim != 1 or codes.dtype.kind not in "iu"
                    or (codes.size and not 0 <= codes.min() <= codes.max() <= _BASIS_CODES)):
                raise ConfigurationError(f"{key}: must be a vector of HiGHS basis statuses "
                                         f"(integers 0..{_BASIS_CODES}), got {codes.dtype} of "
                                         f"shape {codes.shape}")
            setattr(basis, name, [highspy.HighsBasisStatus(int(c)) for c in codes])
        kind, *sizes = str(state["lp_structure"]).split("/")
        if kind not in ("condensed", "sparse") or not all(v.isdigit() for v in sizes):
            raise ConfigurationError(f"lp_structure: must be 'condensed/<node rows>' or "
                                     f"'sparse', got {str(state['lp_structure'])!r}")
        basis.valid = True
        self._highs, self._basis = None, basis
        self._structure = (kind, *map(int, sizes))


def _per_input(value, m: int, name: str) -> NDArray[np.float64]:
    """A scalar or one value per input as a vector of length m."""
    try:
        return np.broadcast_to(np.asarray(value, dtype=float), (m,))
    except ValueError:
        raise ConfigurationError(f"{name} must be a scalar or have shape ({m},) (one value "
                                 f"per input), got shape {np.shape(value)}") from None


def _row_reach(A_rows, col_lo, col_hi, offset) -> tuple[NDArray, NDArray]:
    """The range of each row's value ``offset + A du`` over the box ``col_lo <= du <=
    col_hi``, row by row (0 * inf counts as 0: a column a row does not depend on)."""
    if A_rows.shape[0] == 0:
        return np.zeros(0), np.zeros(0)
    pos, neg = A_rows > 0, A_rows < 0
    with np.errstate(invalid="ignore", over="ignore"):
        at_lo, at_hi = A_rows * col_lo, A_rows * col_hi
        low = np.where(pos, at_lo, np.where(neg, at_hi, 0.0)).sum(axis=1)
        high = np.where(pos, at_hi, np.where(neg, at_lo, 0.0)).sum(axis=1)
    return offset + low, offset + high
