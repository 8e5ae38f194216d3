"""The best lap a plant can fly: a phased optimal-control problem, solved with CasADi + IPOPT.

This is the bound a learning method is measured against (issue 10): the same plant, the same
waypoint boxes, constraints and objective, but every input of the lap free at once. It knows
nothing of a particular plant: the dynamics come in as a CasADi function ``f(x, u)``.

**Formulation** (docs/optimum.md). The lap is split into phases, one per waypoint: phase j
runs from waypoint j-1 (the start for j = 1) to waypoint j and lasts a free time ``T_j``,
divided into ``n_j`` equal intervals with one held input each (multiple shooting, ``substeps``
RK4 steps an interval). Waypoint j's box is imposed on the state at the end of phase j:

    x_{k+1} = RK4(f, x_k, u_k, T_j / n_j)            every interval k of phase j
    lower_j <= x_sel(end of phase j) <= upper_j      the box of waypoint j (eq. 30)
    x_0 = x_start   or   x_K = x_0 + offset          discrete / periodic (continuous operation)
    g_lo <= g(x_k, u_k) <= g_hi                      path constraints at each interval start
    |r(x_{k+1}, u_{k+1}) - r(x_k, u_k)| <= R h_k     rate rows between interval starts

**Corridor and path position.** With a nominal path ``p(sigma)``, every node carries an
auxiliary path position ``sigma_k``: the projection ``(r_k - p(sigma_k)) . p'(sigma_k) = 0``,
monotone (``sigma_{k+1} >= sigma_k``; ``sigma_K = sigma_0 + 1`` when periodic), and the corridor
``|n(sigma_k) . (r_k - p(sigma_k))| <= d`` on the nodes whose ``sigma`` lies in the corridor's
range of s.

**Objectives.** 'lap_time' minimises ``T = sum_j T_j``; 'time_average' maximises (or minimises)
``(1/T) int L(x, u) dt`` (the integral a quadrature state of the same RK4); 'path_average'
``int L(x, u) d sigma`` over the path position (trapezoidal over the nodes).

casadi is an optional dependency (``pip install 'flexilc[optimal]'``), imported when a problem
is solved; :func:`require_casadi` names the missing extra.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .economic_lp import check_state_box
from .errors import ConfigurationError, FlexILCError
from .kernels import rk4_advance
from .lap import increasing_positions
from .paths import LissajousPath, Path

__all__ = [
    "BoundaryBox", "NodeTube", "NodeBand", "OptimalNodeConstraint", "OptimalRateConstraint",
    "NominalPath",
    "OptimalLapProblem", "OptimalLapResult",
    "LapGuess", "require_casadi", "casadi_path", "solve_optimal_lap", "guess_from_trajectory",
    "rk4_rollout", "refine_solution", "phase_intervals", "OPTIMAL_OBJECTIVES",
]

OPTIMAL_OBJECTIVES = ("lap_time", "time_average", "path_average")
_MISSING = ("the optimal lap needs CasADi with IPOPT, an optional extra: "
            "pip install 'flexilc[optimal]' (or pip install 'casadi>=3.6')")


def require_casadi():
    """Import casadi, or raise a :class:`FlexILCError` that names the extra to install.

    Returns
    -------
    module
        The ``casadi`` module.

    Raises
    ------
    FlexILCError
        casadi is not installed: ``pip install 'flexilc[optimal]'``.
    """
    try:
        import casadi
    except ImportError as error:
        raise FlexILCError(_MISSING) from error
    return casadi


@dataclass(frozen=True)
class BoundaryBox:
    """``lower <= x[states] <= upper`` at the end of one phase (a waypoint box, eq. 30).

    Parameters
    ----------
    states : sequence of int
        Constrained state indices.
    lower, upper : sequence of float
        Absolute bounds, one per state (+-inf for one-sided).
    name : str
        Label (named in errors and in the result).
    """

    states: tuple[int, ...]
    lower: tuple[float, ...]
    upper: tuple[float, ...]
    name: str = ""

    def __post_init__(self) -> None:
        check_state_box(f"boundary box {self.name!r}", self.states, self.lower, self.upper)


@dataclass(frozen=True)
class OptimalNodeConstraint:
    """``lower <= g(x_k, u_k) <= upper`` at the start of every interval k.

    Parameters
    ----------
    function : casadi.Function
        ``g(x, u) -> scalar`` (CasADi, SX or MX inputs of sizes n and m).
    lower, upper : float
        Bounds (+-inf for one-sided).
    name : str
        Label.
    """

    function: Any
    lower: float
    upper: float
    name: str = ""


def _positive_finite(value: Any, what: str) -> float:
    """``value`` as a float, or a ConfigurationError naming ``what`` if it is not a
    positive finite number."""
    try:
        number = float(value)
    except (TypeError, ValueError):
        number = float("nan")
    if not (np.isfinite(number) and number > 0):
        raise ConfigurationError(f"{what} must be positive and finite, got {value!r}")
    return number


@dataclass(frozen=True)
class NodeTube:
    """``|x_k[states] - centre_k| <= radius`` at every node k: a neighbourhood of a lap.

    The Euclidean distance of the selected states at node k from their own centre (e.g. a
    learned lap's positions at the same node), so that a solve started from that lap can
    only move within ``radius`` of it: whether it is a local optimum (docs/robustness.md,
    "Is the learned lap a local optimum?").

    Parameters
    ----------
    centre : array_like, shape (K + 1, len(states))
        The centre at each node.
    states : sequence of int
        The state indices held in the tube.
    radius : float
        The tube's radius (unit of the states), positive and finite.
    name : str
        Label.

    Raises
    ------
    ConfigurationError
        A radius that is not positive and finite, or a centre that is not one row of
        ``len(states)`` finite values per node.
    """

    centre: Any
    states: tuple[int, ...]
    radius: float
    name: str = ""

    def __post_init__(self) -> None:
        centre = np.asarray(self.centre, dtype=float)
        states = tuple(int(i) for i in self.states)
        if centre.ndim != 2 or centre.shape[1] != len(states) or not np.all(
                np.isfinite(centre)):
            raise ConfigurationError(f"tube {self.name!r}: its centre must be finite, one row of "
                                     f"{len(states)} values (the states {states}) per node; "
                                     f"got shape {centre.shape}")
        radius = _positive_finite(self.radius, f"tube {self.name!r}: the radius")
        object.__setattr__(self, "centre", centre)
        object.__setattr__(self, "states", states)
        object.__setattr__(self, "radius", radius)


@dataclass(frozen=True)
class NodeBand:
    """``|normal_k . (x_k[states] - point_k)| <= half_width_k`` at every node k: a band
    about a line through each node's own point (e.g. a corridor about a nominal path,
    linearised at the feet of a lap near it, so that no path position need be solved for).

    Parameters
    ----------
    point : array_like, shape (K + 1, len(states))
        The band's centre line at each node (e.g. the nominal path's foot point).
    normal : array_like, shape (K + 1, len(states))
        The unit direction across the band at each node.
    half_width : array_like, shape (K + 1,) or float
        The band's half-width at each node (unit of the states), positive and finite.
    states : sequence of int
        The state indices (e.g. the position).
    name : str
        Label.

    Raises
    ------
    ConfigurationError
        Shapes that do not match, a normal that is not of unit length, or a half-width that
        is not positive and finite.
    """

    point: Any
    normal: Any
    half_width: Any
    states: tuple[int, ...]
    name: str = ""

    def __post_init__(self) -> None:
        states = tuple(int(i) for i in self.states)
        point = np.asarray(self.point, dtype=float)
        normal = np.asarray(self.normal, dtype=float)
        if point.ndim != 2 or point.shape[1] != len(states) or normal.shape != point.shape \
                or not (np.all(np.isfinite(point)) and np.all(np.isfinite(normal))):
            raise ConfigurationError(f"band {self.name!r}: its points and normals must be "
                                     f"finite, one row of {len(states)} values per node; got "
                                     f"shapes {point.shape} and {normal.shape}")
        if not np.allclose(np.linalg.norm(normal, axis=1), 1.0, atol=1e-9):
            raise ConfigurationError(f"band {self.name!r}: every normal must have unit length")
        width = np.broadcast_to(np.asarray(self.half_width, dtype=float), (len(point),))
        for w in np.unique(width):
            _positive_finite(w, f"band {self.name!r}: the half-width")
        object.__setattr__(self, "states", states)
        object.__setattr__(self, "point", point)
        object.__setattr__(self, "normal", normal)
        object.__setattr__(self, "half_width", width.copy())


@dataclass(frozen=True)
class OptimalRateConstraint:
    """``|r(x_{k+1}, u_{k+1}) - r(x_k, u_k)| <= max_rate * h_k`` between interval starts.

    The rate at which a quantity ``r`` of the lap (e.g. an actuator's set-point, when the
    control is not the set-point itself) may move from one interval start to the next,
    ``h_k`` apart: the form of the LP's :class:`~flexilc.core.InputRateConstraint` (a
    rate limiter's bound between consecutive held values). A periodic lap also bounds the
    step from the last interval to the next lap's first, ``r(x_K, u_0) - r(x_{K-1},
    u_{K-1})`` (``x_K = x_0 + periodic_offset``, so a set-point that turns once per lap
    is compared on the same branch).

    Parameters
    ----------
    function : casadi.Function
        ``r(x, u) -> scalar`` (CasADi, inputs of sizes n and m).
    max_rate : float
        The largest rate (unit of r per second), positive and finite.
    name : str
        Label.

    Raises
    ------
    ConfigurationError
        A ``max_rate`` that is not positive and finite.
    """

    function: Any
    max_rate: float
    name: str = ""

    def __post_init__(self) -> None:
        object.__setattr__(self, "max_rate", _positive_finite(
            self.max_rate, f"rate constraint {self.name!r}: max_rate"))


@dataclass(frozen=True)
class NominalPath:
    """A nominal path for the path position ``sigma`` of each node (and the corridor).

    Parameters
    ----------
    function : casadi.Function
        ``sigma -> (p(sigma), p'(sigma))``, each of size ``len(position_indices)``
        (:func:`casadi_path`).
    position_indices : sequence of int
        The state indices of the position.
    corridor : float
        Half-width d of the corridor along the normal (m, 2-D paths); 0 for none.
    corridor_s : (float, float)
        The range of sigma the corridor applies to.
    boundary_window : float
        ``sigma`` at the end of phase j stays within ``+-boundary_window`` of the phase's
        boundary position (disambiguates a path that crosses itself).
    """

    function: Any
    position_indices: tuple[int, ...]
    corridor: float = 0.0
    corridor_s: tuple[float, float] = (0.0, 1.0)
    boundary_window: float = 0.05


@dataclass
class OptimalLapProblem:
    """A lap of phases between waypoints, with free phase durations (module docstring).

    Parameters
    ----------
    dynamics : casadi.Function
        ``f(x, u) -> x_dot`` (continuous time).
    n_states, n_inputs : int
        Sizes of x and u.
    boundaries : sequence of BoundaryBox
        One per phase: the box at its end (the last one at the end of the lap).
    boundary_positions : sequence of float
        Path position of each phase's end (the waypoints S_w), increasing, the last 1.
    intervals : sequence of int
        Intervals of each phase.
    objective : {'lap_time', 'time_average', 'path_average'}
        See the module docstring.
    integrand : casadi.Function, optional
        ``L(x, u) -> scalar`` for 'time_average' and 'path_average'.
    maximize : bool
        Maximise the objective (ignored for 'lap_time', always minimised).
    start_state : array_like, shape (n,), optional
        The fixed start state (discrete operation); None for a periodic lap.
    periodic_offset : array_like, shape (n,), optional
        ``x_K = x_0 + periodic_offset`` of a periodic lap (e.g. 2 pi on a heading that turns
        once per lap); zeros by default.
    terminal : sequence of BoundaryBox
        Further bounds on the state at the end of the lap (a terminal window, eq. 32).
    node_constraints : sequence of OptimalNodeConstraint
        Path constraints at every interval start.
    input_bounds : (float, float)
        Bounds on every input (+-inf by default).
    nominal : NominalPath, optional
        Gives every node a path position (needed for 'path_average' and a corridor).
    substeps : int
        RK4 steps per interval.
    phase_time_bounds : (float, float)
        Bounds on each phase duration (s).
    control_weight : float
        Adds ``control_weight (1/T) sum_k h_k |w_k|^2`` to the minimised cost: a small
        weight regularises a problem whose optimum turns without limit (the best-EAR lap
        without a turn-rate cap), at a cost to the objective of the weight times the mean
        square control. 0 (default) for none.
    rate_constraints : sequence of OptimalRateConstraint
        Rate rows between consecutive interval starts (and across the lap end when
        periodic).
    tubes : sequence of NodeTube
        Neighbourhoods: the selected states of every node within a radius of their centre
        at that node (none by default).
    bands : sequence of NodeBand
        Linear bands on the selected states of every node (none by default).
    """

    dynamics: Any
    n_states: int
    n_inputs: int
    boundaries: Sequence[BoundaryBox]
    boundary_positions: Sequence[float]
    intervals: Sequence[int]
    objective: str = "lap_time"
    integrand: Any = None
    maximize: bool = True
    start_state: ArrayLike | None = None
    periodic_offset: ArrayLike | None = None
    terminal: Sequence[BoundaryBox] = field(default_factory=tuple)
    node_constraints: Sequence[OptimalNodeConstraint] = field(default_factory=tuple)
    input_bounds: tuple[float, float] = (-np.inf, np.inf)
    nominal: NominalPath | None = None
    substeps: int = 2
    phase_time_bounds: tuple[float, float] = (1e-3, 1e3)
    control_weight: float = 0.0
    rate_constraints: Sequence[OptimalRateConstraint] = field(default_factory=tuple)
    tubes: Sequence[NodeTube] = field(default_factory=tuple)
    bands: Sequence[NodeBand] = field(default_factory=tuple)

    def __post_init__(self) -> None:
        n_phases = len(self.boundaries)
        if not n_phases or len(self.boundary_positions) != n_phases or len(
                self.intervals) != n_phases:
            raise ConfigurationError(f"an optimal lap needs one boundary box, position and "
                                     f"interval count per phase: got {n_phases}, "
                                     f"{len(self.boundary_positions)}, {len(self.intervals)}")
        if any(int(n) < 1 for n in self.intervals):
            raise ConfigurationError(f"every phase needs at least one interval, got "
                                     f"{list(self.intervals)}")
        if self.objective not in OPTIMAL_OBJECTIVES:
            raise ConfigurationError(f"objective must be one of {OPTIMAL_OBJECTIVES}, got "
                                     f"{self.objective!r}")
        if self.objective != "lap_time" and self.integrand is None:
            raise ConfigurationError(f"objective {self.objective!r} needs an integrand L(x, u)")
        if self.objective == "path_average" and self.nominal is None:
            raise ConfigurationError("objective 'path_average' needs a nominal path (the path "
                                     "position of each node)")
        if int(self.substeps) < 1:
            raise ConfigurationError(f"substeps must be at least 1, got {self.substeps}")
        if self.start_state is not None and np.shape(self.start_state) != (self.n_states,):
            raise ConfigurationError(f"start_state must have shape ({self.n_states},), got "
                                     f"{np.shape(self.start_state)}")

    @property
    def n_intervals(self) -> int:
        """Intervals of the whole lap, K."""
        return int(sum(self.intervals))

    @property
    def periodic(self) -> bool:
        """True for a periodic lap (no fixed start state)."""
        return self.start_state is None

    def phase_of_interval(self) -> NDArray[np.int64]:
        """Phase index of each interval, shape (K,).

        Returns
        -------
        ndarray of int
        """
        return np.repeat(np.arange(len(self.intervals)), np.asarray(self.intervals, int))


@dataclass
class LapGuess:
    """An initial guess on the problem's nodes.

    Parameters
    ----------
    state : ndarray, shape (K + 1, n)
        States at the nodes.
    control : ndarray, shape (K, m)
        Held controls of the intervals (the dynamics' second argument).
    phase_durations : ndarray, shape (n_phases,)
        Phase durations (s).
    sigma : ndarray, shape (K + 1,), optional
        Path positions of the nodes on the nominal path.
    """

    state: NDArray[np.float64]
    control: NDArray[np.float64]
    phase_durations: NDArray[np.float64]
    sigma: NDArray[np.float64] | None = None


@dataclass
class OptimalLapResult:
    """The solved optimal lap.

    Attributes
    ----------
    time : ndarray, shape (K + 1,)
        Node times (s), 0 at the start.
    state : ndarray, shape (K + 1, n)
        States at the nodes.
    control : ndarray, shape (K, m)
        Held control of each interval (the dynamics' second argument).
    phase_durations : ndarray, shape (n_phases,)
        Phase durations (s).
    sigma : ndarray, shape (K + 1,) or None
        Path positions of the nodes on the nominal path.
    objective : float
        The objective's value (lap time in s, or the average).
    lap_time : float
        ``sum(phase_durations)`` (s).
    status : str
        IPOPT's return status, e.g. 'Solve_Succeeded'.
    success : bool
        IPOPT reported success (solved, or solved to acceptable level).
    iterations : int
        IPOPT iterations.
    solve_s : float
        Wall time of the solve (s), building the NLP included.
    """

    time: NDArray[np.float64]
    state: NDArray[np.float64]
    control: NDArray[np.float64]
    phase_durations: NDArray[np.float64]
    sigma: NDArray[np.float64] | None
    objective: float
    lap_time: float
    status: str
    success: bool
    iterations: int
    solve_s: float

    def guess(self) -> LapGuess:
        """This solution as an initial guess (for the same grid).

        Returns
        -------
        LapGuess
        """
        return LapGuess(self.state.copy(), self.control.copy(), self.phase_durations.copy(),
                        None if self.sigma is None else self.sigma.copy())


def casadi_path(path: Path, samples: int = 2048):
    """A CasADi function ``sigma -> (p(sigma), p'(sigma))`` of a flexilc path.

    A :class:`~flexilc.core.LissajousPath` is written exactly (sines); any other path is a
    B-spline interpolant through ``samples`` points per lap over sigma in [-0.5, 1.5]
    (``Path.evaluate`` continues periodically, with a spline's drift).

    Parameters
    ----------
    path : Path
        The nominal path.
    samples : int
        Points per lap of the interpolant (paths other than Lissajous).

    Returns
    -------
    casadi.Function
        ``(sigma) -> (p, dp)``, each a column of ``path.dim``.
    """
    ca = require_casadi()
    sigma = ca.SX.sym("sigma")
    if isinstance(path, LissajousPath):
        amp, freq = np.asarray(path.amplitude, float), np.asarray(path.frequency, float)
        phase, center = np.asarray(path.phase, float), np.asarray(path.center, float)
        angle = 2 * np.pi * freq * sigma + phase
        p = ca.vertcat(*[center[i] + amp[i] * ca.sin(angle[i]) for i in range(path.dim)])
        dp = ca.vertcat(*[amp[i] * 2 * np.pi * freq[i] * ca.cos(angle[i])
                          for i in range(path.dim)])
        return ca.Function("nominal_path", [sigma], [p, dp])
    grid = np.linspace(-0.5, 1.5, 2 * samples + 1)
    points = path.evaluate(grid)
    parts = [ca.interpolant(f"path{i}", "bspline", [grid], points[:, i]) for i in
             range(path.dim)]
    p = ca.vertcat(*[f(sigma) for f in parts])
    return ca.Function("nominal_path", [sigma], [p, ca.jacobian(p, sigma)])


def _rk4_function(ca, problem: OptimalLapProblem):
    """One interval: ``(x, u, h) -> (x_next, int L dt)`` by ``substeps`` RK4 steps.

    Both by :func:`~flexilc.core.kernels.rk4_advance` on one-slot lists holding the state's
    symbol (so that its arithmetic is casadi's vector arithmetic): the state by the dynamics,
    then the integral as the quadrature state ``q' = L(x, u)`` of the same step (``replay``
    hands back the stages the state's step found). L's stage points are nodes of their own:
    one augmented step ``[x; q]`` sharing them with f gives the same values but sums the
    derivatives in another order, an ulp off, and IPOPT's path amplifies that (measured on
    the README's 5 m corridor bound, N = 40: EAR 17.745 -> 17.753, at 2N 18.269 -> 17.583).
    """
    n, m = problem.n_states, problem.n_inputs
    x, u, h = ca.MX.sym("x", n), ca.MX.sym("u", m), ca.MX.sym("h")
    f = problem.dynamics
    L = problem.integrand if problem.objective == "time_average" else None
    steps = int(problem.substeps)
    dt = h / steps  # one node for all steps (a node each moves the derivatives by an ulp)

    def dynamics(z, v, _params, out):
        out[0] = f(z[0], v)

    z, q = [x], 0
    stages = [[None], [None], [None], [None], [None]]  # xt, k1..k4
    for _ in range(steps):
        start = z[0]
        rk4_advance(dynamics, z, u, None, dt, *stages)
        if L is not None:
            found = iter(k[0] for k in stages[1:])

            def replay(w, v, _params, out, found=found):
                out[0], out[1] = next(found), L(w[0], v)

            w = [start, q]
            rk4_advance(replay, w, u, None, dt, *[[None, None] for _ in range(5)])
            q = w[1]
    return ca.Function("interval", [x, u, h], [z[0], q])


def rk4_rollout(dynamics: Callable, x0: ArrayLike, inputs: ArrayLike, durations: ArrayLike,
                substeps: int = 1, integrand: Callable | None = None
                ) -> tuple[NDArray[np.float64], NDArray[np.float64], float]:
    """Integrate held inputs with RK4 (numpy): the check of an optimal lap's dynamics.

    Parameters
    ----------
    dynamics : callable
        ``f(x, u) -> x_dot`` on numpy arrays.
    x0 : array_like, shape (n,)
        Start state.
    inputs : array_like, shape (K, m)
        Input held over each interval.
    durations : array_like, shape (K,)
        Length of each interval (s).
    substeps : int
        RK4 steps per interval.
    integrand : callable, optional
        ``L(x, u) -> float``, integrated along.

    Returns
    -------
    time : ndarray, shape (K substeps + 1,)
    state : ndarray, shape (K substeps + 1, n)
    integral : float
        ``int L dt`` (0 without an integrand).
    """
    x0 = np.asarray(x0, dtype=float)
    U, H = np.asarray(inputs, float), np.asarray(durations, float)

    def augmented(z, v, _params, out):  # the integral a quadrature state, q' = L(x, u)
        out[0] = np.asarray(dynamics(z[0], v), float).reshape(-1)
        out[1] = integrand(z[0], v) if integrand is not None else 0.0

    z = [x0, 0.0]  # one slot for the state: numpy's vector arithmetic on it
    work = [[None, None] for _ in range(5)]
    times, states, t = [0.0], [x0], 0.0
    for u, h in zip(U, H, strict=True):
        dt = h / substeps
        for _ in range(substeps):
            rk4_advance(augmented, z, u, None, dt, *work)
            t += dt
            times.append(t)
            states.append(z[0])
    return np.asarray(times), np.asarray(states), float(z[1])


def guess_from_trajectory(problem: OptimalLapProblem, time_s: ArrayLike, state: ArrayLike,
                          controls: ArrayLike, path_position: ArrayLike) -> LapGuess:
    """A guess on the problem's nodes from a sampled lap (e.g. lap 1 of pure pursuit).

    The phase boundaries are where the lap's path position reaches each
    ``problem.boundary_positions``; states are interpolated linearly at the nodes, the input
    at the middle of each interval.

    Parameters
    ----------
    problem : OptimalLapProblem
        The problem whose nodes the guess fills.
    time_s : array_like, shape (M,)
        Sample times (s), increasing.
    state : array_like, shape (M, n)
        States.
    controls : array_like, shape (M, m)
        The controls (the dynamics' second argument) at the samples.
    path_position : array_like, shape (M,)
        Path positions, increasing (unwrapped), reaching the last boundary position.

    Returns
    -------
    LapGuess
        With ``sigma`` from ``path_position`` (used when the problem has a nominal path).

    Raises
    ------
    ConfigurationError
        The lap does not reach a boundary position.
    """
    t = np.asarray(time_s, float)
    X, U = np.asarray(state, float), np.asarray(controls, float)
    s = np.asarray(path_position, float)
    s_mono = np.maximum.accumulate(s)
    bounds = [t[0]]
    for sb in problem.boundary_positions:
        if s_mono[-1] < sb - 1e-9:
            raise ConfigurationError(f"the guess's lap reaches path position {s_mono[-1]:.4f}, "
                                     f"not the boundary at {sb:g}")
        bounds.append(float(np.interp(sb, increasing_positions(s), t)))
    times, mids = [], []
    for j, n_j in enumerate(problem.intervals):
        edges = np.linspace(bounds[j], bounds[j + 1], int(n_j) + 1)
        times.append(edges[:-1])
        mids.append(0.5 * (edges[:-1] + edges[1:]))
    node_t = np.append(np.concatenate(times), bounds[-1])
    mid_t = np.concatenate(mids)
    Xg = np.column_stack([np.interp(node_t, t, c) for c in X.T])
    Ug = np.column_stack([np.interp(mid_t, t, c) for c in U.T])
    sigma = np.interp(node_t, t, s)
    return LapGuess(Xg, Ug, np.diff(bounds), sigma)


def phase_intervals(solution: OptimalLapResult) -> NDArray[np.int64]:
    """Intervals per phase of an optimal lap (from its node times and phase durations).

    Parameters
    ----------
    solution : OptimalLapResult
        The lap.

    Returns
    -------
    ndarray of int, shape (n_phases,)
        ``n_j``; their cumulative sums are the phase-end nodes (the boxes' nodes).
    """
    boundary_times = np.cumsum(solution.phase_durations)
    nodes = np.searchsorted(solution.time, boundary_times - 1e-9 * solution.lap_time)
    return np.diff(np.concatenate([[0], nodes]))


def refine_solution(problem: OptimalLapProblem, solution: OptimalLapResult) -> LapGuess:
    """A coarse solution as a guess for ``problem``, a grid with an integer multiple of its
    intervals in every phase: each control repeated, the states integrated again with the
    problem's own RK4 (so the guess is a lap of the finer grid, not an interpolation that
    cuts the corners of fast turns), the path positions interpolated.

    Parameters
    ----------
    problem : OptimalLapProblem
        The finer problem.
    solution : OptimalLapResult
        The coarser solution (same phases).

    Returns
    -------
    LapGuess

    Raises
    ------
    ConfigurationError
        A phase of ``problem`` does not have a multiple of the solution's intervals.
    """
    ca = require_casadi()
    coarse = phase_intervals(solution)
    fine = np.asarray(problem.intervals, int)
    if len(coarse) != len(fine) or np.any(fine % coarse):
        raise ConfigurationError(f"cannot refine intervals {list(coarse)} onto "
                                 f"{list(fine)}: each phase needs a multiple")
    factors = np.repeat(fine // coarse, coarse)
    control = np.repeat(solution.control, factors, axis=0)
    step = _rk4_function(ca, problem)
    h = np.repeat(np.diff(solution.time) / factors, factors)
    states = [solution.state[0]]
    for u, dt in zip(control, h, strict=True):
        states.append(np.asarray(step(states[-1], u, dt)[0], float).reshape(-1))
    sigma = None
    if solution.sigma is not None:
        t_fine = np.concatenate([[0.0], np.cumsum(h)])
        sigma = np.interp(t_fine, solution.time, solution.sigma)
    return LapGuess(np.asarray(states), control, solution.phase_durations.copy(), sigma)


def _corridor_nodes(sigma_guess: NDArray, lo: float, hi: float) -> tuple[int, int] | None:
    """First and last node of the corridor's range (None: every node)."""
    if lo <= 0.0 and hi >= 1.0:
        return None
    inside = np.flatnonzero((sigma_guess >= lo) & (sigma_guess <= hi))
    if not inside.size:
        raise ConfigurationError(f"corridor_s [{lo:g}, {hi:g}] holds no node of the lap")
    return int(inside[0]), int(inside[-1])


def solve_optimal_lap(problem: OptimalLapProblem, guess: LapGuess, *,
                      max_iter: int = 3000, tol: float = 1e-8, print_level: int = 0,
                      ipopt_options: dict | None = None) -> OptimalLapResult:
    """Solve the optimal lap (module docstring) with IPOPT from ``guess``.

    Parameters
    ----------
    problem : OptimalLapProblem
        The lap to optimise.
    guess : LapGuess
        Initial guess on the problem's nodes (:func:`guess_from_trajectory`).
    max_iter : int
        IPOPT's iteration limit.
    tol : float
        IPOPT's convergence tolerance.
    print_level : int
        IPOPT's output (0: silent).
    ipopt_options : dict, optional
        Further IPOPT options (names without the ``ipopt.`` prefix).

    Returns
    -------
    OptimalLapResult
        Also when IPOPT fails (``success`` False, ``status`` says why): the last iterate.

    Raises
    ------
    FlexILCError
        casadi is missing.
    ConfigurationError
        The guess does not match the problem's grid.
    """
    ca = require_casadi()
    started = time.perf_counter()
    n, m, K = problem.n_states, problem.n_inputs, problem.n_intervals
    n_phases = len(problem.intervals)
    if guess.state.shape != (K + 1, n) or guess.control.shape != (K, m) or len(
            guess.phase_durations) != n_phases:
        raise ConfigurationError(f"the guess has {guess.state.shape} states, "
                                 f"{guess.control.shape} controls and {len(guess.phase_durations)} "
                                 f"phases; the problem {(K + 1, n)}, {(K, m)}, {n_phases}")
    opti = ca.Opti()
    X = opti.variable(n, K + 1)
    U = opti.variable(m, K)
    T = opti.variable(n_phases)
    phase = problem.phase_of_interval()
    counts = np.asarray(problem.intervals, float)
    H = ca.vertcat(*[T[int(j)] / counts[int(j)] for j in phase]).T  # 1 x K interval lengths
    step = _rk4_function(ca, problem).map(K)
    X_next, Q = step(X[:, :K], U, H)
    opti.subject_to(X[:, 1:] == X_next)
    opti.subject_to(opti.bounded(problem.phase_time_bounds[0], T, problem.phase_time_bounds[1]))
    lo_u, hi_u = problem.input_bounds
    if np.isfinite(lo_u) or np.isfinite(hi_u):
        opti.subject_to(opti.bounded(lo_u, ca.vec(U), hi_u))
    ends = np.cumsum(np.asarray(problem.intervals, int))
    for box, k in zip(problem.boundaries, ends, strict=True):
        for i, lo, hi in zip(box.states, box.lower, box.upper, strict=True):
            opti.subject_to(opti.bounded(lo, X[i, int(k)], hi))
    for box in problem.terminal:
        for i, lo, hi in zip(box.states, box.lower, box.upper, strict=True):
            opti.subject_to(opti.bounded(lo, X[i, K], hi))
    if problem.periodic:
        offset = np.zeros(n) if problem.periodic_offset is None else np.asarray(
            problem.periodic_offset, float)
        opti.subject_to(X[:, K] == X[:, 0] + offset)
    else:
        opti.subject_to(X[:, 0] == np.asarray(problem.start_state, float))
    for c in problem.node_constraints:
        g = c.function.map(K)(X[:, :K], U)
        opti.subject_to(opti.bounded(c.lower, g, c.upper))
    for c in problem.rate_constraints:
        r = c.function.map(K)(X[:, :K], U)
        if problem.periodic:  # the next lap's first interval, on the same branch
            r = ca.horzcat(r, c.function(X[:, K], U[:, 0]))
        change = r[1:] - r[:r.shape[1] - 1]
        limit = c.max_rate * H[:change.shape[1]]
        opti.subject_to(change <= limit)  # the bound moves with the free interval length
        opti.subject_to(change >= -limit)
    for tube in problem.tubes:
        if tube.centre.shape[0] != K + 1:
            raise ConfigurationError(f"tube {tube.name!r} has a centre for "
                                     f"{tube.centre.shape[0]} nodes; the problem has {K + 1}")
        gap = ca.vertcat(*[X[i, :] for i in tube.states]) - tube.centre.T
        opti.subject_to(ca.sum1(gap ** 2) <= tube.radius ** 2)
    for band in problem.bands:
        if band.point.shape[0] != K + 1:
            raise ConfigurationError(f"band {band.name!r} has points for "
                                     f"{band.point.shape[0]} nodes; the problem has {K + 1}")
        across = ca.sum1((ca.vertcat(*[X[i, :] for i in band.states]) - band.point.T)
                         * band.normal.T)
        opti.subject_to(opti.bounded(-band.half_width, across.T, band.half_width))
    sigma = None
    nominal = problem.nominal
    if nominal is not None:
        sigma = opti.variable(1, K + 1)
        pos = list(nominal.position_indices)
        P, D = nominal.function.map(K + 1)(sigma)
        R = ca.vertcat(*[X[i, :] for i in pos])
        offset_vec = R - P
        speed = ca.sqrt(ca.sum1(D ** 2))  # |p'|: both conditions below in metres
        opti.subject_to(ca.sum1(offset_vec * D) / speed == 0)  # the projection of eq. (4)
        opti.subject_to(sigma[1:] >= sigma[:K])
        if problem.periodic:
            opti.subject_to(sigma[K] == sigma[0] + 1.0)
        starts = np.concatenate([[0], ends])
        positions = np.concatenate([[0.0], np.asarray(problem.boundary_positions, float)])
        w = nominal.boundary_window
        for k, sb in zip(starts, positions, strict=True):
            opti.subject_to(opti.bounded(sb - w, sigma[int(k)], sb + w))
        if nominal.corridor > 0:
            if len(pos) != 2:
                raise ConfigurationError("a corridor needs a planar path (two position states)")
            normal_offset = (offset_vec[1, :] * D[0, :] - offset_vec[0, :] * D[1, :]) / speed
            lo, hi = nominal.corridor_s
            sigma_guess = guess.sigma if guess.sigma is not None else np.linspace(0, 1, K + 1)
            span = _corridor_nodes(np.asarray(sigma_guess), lo, hi)
            d = float(nominal.corridor)
            if span is None:
                opti.subject_to(opti.bounded(-d, normal_offset, d))
            else:
                a, b = span
                opti.subject_to(opti.bounded(-d, normal_offset[a:b + 1], d))
                opti.subject_to(opti.bounded(lo, sigma[a:b + 1], hi))
                if a > 0:
                    opti.subject_to(sigma[a - 1] <= lo)
                if b < K:
                    opti.subject_to(sigma[b + 1] >= hi)
    lap_time = ca.sum1(T)
    if problem.objective == "lap_time":
        J = lap_time
        sense = 1.0
    else:
        if problem.objective == "time_average":
            J = ca.sum2(Q) / lap_time
        else:
            L = problem.integrand.map(K + 1)(X, ca.horzcat(U, U[:, K - 1]))
            J = ca.sum2(0.5 * (L[:K] + L[1:]) * (sigma[1:] - sigma[:K]))
        sense = -1.0 if problem.maximize else 1.0
    cost = sense * J
    if problem.control_weight > 0:
        cost = cost + problem.control_weight * ca.sum2(H * ca.sum1(U ** 2)) / lap_time
    opti.minimize(cost)
    opti.set_initial(X, guess.state.T)
    opti.set_initial(U, guess.control.T)
    opti.set_initial(T, np.asarray(guess.phase_durations, float))
    if sigma is not None:
        sg = guess.sigma if guess.sigma is not None else np.linspace(0.0, 1.0, K + 1)
        opti.set_initial(sigma, np.asarray(sg, float).reshape(1, -1))
    options = {"print_time": False, "ipopt.print_level": int(print_level), "ipopt.sb": "yes",
               "ipopt.max_iter": int(max_iter), "ipopt.tol": float(tol)}
    options.update({f"ipopt.{key}": value for key, value in (ipopt_options or {}).items()})
    opti.solver("ipopt", options)
    try:
        solution = opti.solve()
        value = solution.value
        stats = solution.stats()
    except RuntimeError:  # IPOPT did not succeed: report its last iterate and status
        value = opti.debug.value
        stats = opti.stats()
    status = str(stats.get("return_status", "unknown"))
    Tv = np.atleast_1d(np.asarray(value(T), float)).reshape(-1)
    Xv = np.asarray(value(X), float).reshape(n, K + 1).T
    Uv = np.asarray(value(U), float).reshape(m, K).T
    sig = None if sigma is None else np.asarray(value(sigma), float).reshape(-1)
    h = Tv[phase] / counts[phase]
    return OptimalLapResult(
        time=np.concatenate([[0.0], np.cumsum(h)]), state=Xv, control=Uv, phase_durations=Tv,
        sigma=sig, objective=float(value(J)), lap_time=float(Tv.sum()), status=status,
        success=bool(stats.get("success", False)),
        iterations=int(stats.get("iter_count", -1)), solve_s=time.perf_counter() - started)
