"""The flexible-time economic ILC update (Section II.B, Fig. 2), usable without a simulator.

``FlexibleTimeILC.update(lap, reference)`` takes one recorded repetition and the reference it
was flown with, and returns the next reference:

1. re-parameterise the lap by path position on the path grid ``s_q = q ds``;
2. linearise the path-domain dynamics about it (eqs. 5-12);
3. discretise with a zero-order hold (eqs. 13-14);
4. build and solve the economic LP through adjoint sweeps of the lifted model (eqs. 18-26);
5. apply the update law (eq. 20) and build the next reference path from the prediction.

**Which input is updated.** The plant is linearised about the *applied* input of the lap,
``u^k(s)`` (feedforward plus feedback), and the next feedforward is ``u^k(s) + du*(s)``.
The feedback law must vanish on its reference path; the next reference path is the
predicted one, so a lap that follows the prediction receives exactly ``u^k + du*`` -- the
update law (eq. 20) with the feedback folded into the previous iteration.

**Where the model is linearised.** ``linearization='midpoint'`` (default) evaluates A and B
at the middle of each path step, where the step's input value sits; ``'node'`` evaluates them
at ``s_q`` as eq. (13) prints; both sample the step's held input at the step's middle, where
the feedforward stores it. Over 25 AWE laps neither predicted the next lap clearly better
(worst error 3.2 mm both, discrete; 14.9 mm midpoint, 9.7 mm node, continuous; README).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from .discretization import zoh_discretize
from .economic_lp import EconomicLP, EconomicProblem, LPResult
from .errors import ConfigurationError, FlexILCError, InfeasibleUpdateError
from .kernels import regrid_on_normals
from .lap import LapRecord, interpolate, interpolation_weights
from .lifting import propagate
from .objectives import LapObjective
from .path_dynamics import path_jacobians
from .paths import Path
from .plant import Plant
from .reference import FEEDFORWARD_INTERPOLATIONS, Feedforward, Reference, path_through_prediction
from .simulate import FeedbackLaw, feedback_jacobians
from .warmup import UpdateWarmUp

__all__ = ["ILCSettings", "ILCUpdate", "FlexibleTimeILC"]

# half-width (in path variable) of the bracket in which a predicted point is projected
# near its own grid node: 4 grid steps at N = 200, far more than a lap's prediction moves
_REGRID_WINDOW = 0.02
_FOLDED = ("the predicted path folds back on the previous one at node {q} (s={s:.4f}): its "
           "projections onto the path the lap was flown on do not increase there, so the "
           "next reference cannot be parameterised on its normals (path_parameterization "
           "'predicted' does not need them)")

@dataclass(frozen=True)
class ILCSettings:
    """Settings of the ILC update.

    Parameters
    ----------
    ds : float
        Path discretisation Delta_s (Table I: 0.005, so N = 200). ``1 / ds`` must be an integer.
    linearization : {'midpoint', 'node'}
        Where in each path step A(s), B(s) are evaluated (see module docstring).
    lp_method : {'adjoint', 'full', 'sparse'}
        Build the LP rows by O(N) adjoint sweeps (the sparse formulation when the problem
        has node rows), from the full lifted matrix G, or always in the sparse formulation
        (states as variables, the dynamics as equality rows; :class:`EconomicLP`).
    feedforward_interpolation : {'linear', 'zoh'}
        How the time-domain lookup interpolates the feedforward (Section II.C).
    path_parameterization : {'previous', 'nominal', 'predicted'}
        How the next reference path is parameterised. 'previous' (default): its point at
        path variable s lies on the normal of the path the lap was flown on, at s (the
        predicted points are re-gridded along that path and the tangential remainder of each
        offset is dropped), so the meaning of s carries over from lap to lap and tangential
        slips cannot accumulate. 'nominal': the same in the coordinates of the nominal path
        (breaks down once the path has moved by a large fraction of the nominal's radius of
        curvature: it folded the path after 41 continuous AWE laps, 6.2 m inside a 6.6 m
        turn). 'predicted': the predicted point at s_q is the path's point at s_q, as is.
    use_start_deviation : bool
        Use the actual deviation of the next lap's start state (``dx_0``) when one is given to
        :meth:`FlexibleTimeILC.update` (angle states on the nearest branch, see
        :class:`Plant` ``angle_states``); False forces ``dx_0 = 0`` as printed in the paper.
    start_deviation_model : {'open_loop', 'closed_loop'}
        How the lifted model propagates the start deviation ``dx_0``. 'open_loop' (default,
        the paper's form): through A(s), the plant with the feedback folded into the
        input. 'closed_loop': through the closed loop linearised along the lap flown,
        ``A_cl(s) = A(s) + B(s) K(s)`` with ``K`` the feedback law's Jacobian with respect to
        the state on the reference path (central differences; needs the ``feedback`` of
        :class:`FlexibleTimeILC`): the feedback pulls a lap that starts off the next
        reference back onto it, which the open loop over-predicts.
    single_thread : bool
        Kept for compatibility; no effect. The update once limited BLAS/OpenMP pools to one
        thread; since its batched linear algebra runs in compiled kernels it makes no BLAS
        call that a pool could slow down (median update 1.05-1.13 ms with the limit on or off).
    """

    ds: float = 0.005
    linearization: str = "midpoint"
    lp_method: str = "adjoint"
    feedforward_interpolation: str = "linear"
    path_parameterization: str = "previous"
    use_start_deviation: bool = True
    single_thread: bool = True
    start_deviation_model: str = "open_loop"

    def __post_init__(self) -> None:
        if not self.ds > 0:
            raise ConfigurationError(f"ds must be positive, got {self.ds}")
        n = round(1.0 / self.ds)
        if abs(n * self.ds - 1.0) > 1e-9 or n < 4:
            raise ConfigurationError(f"ds must divide 1 into an integer number (>= 4) of "
                                     f"path steps, got ds={self.ds}")
        if self.linearization not in ("midpoint", "node"):
            raise ConfigurationError(f"linearization must be 'midpoint' or 'node', "
                                     f"got {self.linearization!r}")
        if self.lp_method not in ("adjoint", "full", "sparse"):
            raise ConfigurationError(f"lp_method must be 'adjoint', 'full' or 'sparse', "
                                     f"got {self.lp_method!r}")
        if self.path_parameterization not in ("previous", "nominal", "predicted"):
            raise ConfigurationError(f"path_parameterization must be 'previous', 'nominal' or "
                                     f"'predicted', got {self.path_parameterization!r}")
        if self.start_deviation_model not in ("open_loop", "closed_loop"):
            raise ConfigurationError(f"start_deviation_model must be 'open_loop' or "
                                     f"'closed_loop', got {self.start_deviation_model!r}")
        if self.feedforward_interpolation not in FEEDFORWARD_INTERPOLATIONS:
            raise ConfigurationError(f"feedforward_interpolation must be one of "
                                     f"{FEEDFORWARD_INTERPOLATIONS}")

    @property
    def n_steps(self) -> int:
        """N, the number of path steps."""
        return round(1.0 / self.ds)


@dataclass
class ILCUpdate:
    """Result of one ILC update.

    Attributes
    ----------
    reference : Reference
        Path and feedforward for the next iteration.
    lp : LPResult
        The economic LP (status, objective, active constraints, du, predicted dx).
    s_nodes : ndarray, shape (N+1,)
        Path grid ``q ds``.
    state_nominal : ndarray, shape (N+1, n)
        The lap re-parameterised on the grid, ``x^k(s_q)``.
    input_nominal : ndarray, shape (N, m)
        The applied input on the path steps, ``u^k``.
    state_predicted : ndarray, shape (N+1, n)
        ``x^k + dx``: the linear model's prediction of the next lap on the grid.
    nominal_objective, predicted_objective : float
        ``Psi_x x + Psi_u u`` of this lap and predicted for the next; for a
        :class:`LapObjective`, its value on this lap and that value plus the LP's
        first-order change.
    timings_ms : dict
        Wall time of each part of the update.
    """

    reference: Reference
    lp: LPResult
    s_nodes: NDArray[np.float64]
    state_nominal: NDArray[np.float64]
    input_nominal: NDArray[np.float64]
    state_predicted: NDArray[np.float64]
    nominal_objective: float
    predicted_objective: float
    timings_ms: dict[str, float] = field(default_factory=dict)

    @property
    def total_ms(self) -> float:
        """Wall time of the whole update."""
        return self.timings_ms.get("total", float("nan"))


class FlexibleTimeILC:
    """Flexible-time economic ILC updater (``init`` once, then ``update`` after each lap).

    Parameters
    ----------
    plant : Plant
        The time-domain model ``f`` (eq. 2).
    problem : EconomicProblem
        Objective, region constraints and input-change bounds (eqs. 21-26).
    settings : ILCSettings, optional
    nominal_path : Path, optional
        The path whose curvilinear coordinates parameterise every updated reference path
        with ``path_parameterization='nominal'``. Defaults to the path of the first reference
        passed to :meth:`update`.
    feedback : FeedbackLaw, optional
        The feedback that flies the laps (the simulator's); needed for
        ``start_deviation_model='closed_loop'``.

    Examples
    --------
    >>> ilc = FlexibleTimeILC(plant, problem)                      # doctest: +SKIP
    >>> result = ilc.update(lap_record, reference)                 # doctest: +SKIP
    >>> next_reference = result.reference                          # doctest: +SKIP
    """

    def __init__(self, plant: Plant, problem: EconomicProblem, settings: ILCSettings | None = None,
                 nominal_path: Path | None = None, feedback: FeedbackLaw | None = None):
        self.plant = plant
        self.feedback = feedback
        self.nominal_path = nominal_path
        self.problem = problem
        self.settings = settings or ILCSettings()
        if self.settings.start_deviation_model == "closed_loop" and feedback is None:
            raise ConfigurationError("start_deviation_model='closed_loop' needs the feedback "
                                     "law: FlexibleTimeILC(..., feedback=...)")
        N = self.settings.n_steps
        self.lp = EconomicLP(problem, N, plant.n_states, plant.n_inputs)
        ds = self.settings.ds
        self.s_nodes = np.arange(N + 1) * ds
        # the input of step q is held over [s_q, s_q+1) and stored at its middle (the
        # feedforward grid), so it is always sampled there; only A(s), B(s) move to the node
        # with linearization='node' (sampling the input at the node too, as before, stored a
        # value a half step early: 66-210 mm prediction error instead of 2-4 mm)
        self.s_steps = (np.arange(N) + 0.5) * ds
        self._s_query = np.concatenate([self.s_nodes, self.s_steps])
        wx, wu = problem.objective.weights(N, plant.n_states, plant.n_inputs)
        self._objective_weights = (wx, wu)
        # pay for loading compiled kernels now, not at the end of the first lap (~40 ms)
        # (with an empty numba cache they compile in a second process meanwhile)
        self._warm_up = UpdateWarmUp(plant.n_states, plant.n_inputs)
        if hasattr(plant.dynamics, "load"):
            # a plant of kernels: its row loops load (or compile) here, in this process,
            # while an empty cache's warm-up child compiles the rest
            plant.dynamics.load()

    def objective_value(self, state_nodes: NDArray, input_steps: NDArray) -> float:
        """``Psi_x x + Psi_u u`` of a lap on the grid (eq. 21 with the absolute values).

        For a :class:`LapObjective` (weights that change every lap) this is zero; its value
        is ``problem.objective.linearize(...).value``, as :attr:`ILCUpdate.nominal_objective`.

        Parameters
        ----------
        state_nodes : ndarray, shape (N+1, n)
            States on the path grid ``s_q = q ds``.
        input_steps : ndarray, shape (N, m)
            Inputs on the path steps.

        Returns
        -------
        float
        """
        wx, wu = self._objective_weights
        return float(np.sum(wx * state_nodes) + np.sum(wu * input_steps))

    def initial_feedforward(self, function) -> Feedforward:
        """A feedforward on this updater's grid from a function ``u_ff(s) -> (..., m)``.

        Parameters
        ----------
        function : callable
            ``u_ff(s)`` for an array of path positions, returning shape ``s.shape + (m,)``
            (or ``s.shape`` for m = 1); sampled at the middle of each path step.

        Returns
        -------
        Feedforward
            Values at ``s = (q + 1/2) ds``, interpolated as ``settings.feedforward_interpolation``.
        """
        values = np.asarray(function((np.arange(self.settings.n_steps) + 0.5) * self.settings.ds),
                            dtype=float).reshape(len(self.s_steps), -1)
        return Feedforward(values, 0.5 * self.settings.ds, self.settings.ds,
                           self.settings.feedforward_interpolation)

    def update(
        self,
        lap: LapRecord,
        reference: Reference,
        next_initial_state: NDArray[np.float64] | None = None,
    ) -> ILCUpdate:
        """Compute the next reference from one recorded lap.

        Parameters
        ----------
        lap : LapRecord
            The lap as flown (with ``path_position`` on ``reference.path``; computed by
            projection if missing, which is slower).
        reference : Reference
            The reference the lap was flown with.
        next_initial_state : ndarray, shape (n,), optional
            State at which the next lap will start (continuous operation: where this lap
            ended; discrete: the fixed initial state). Gives ``dx_0``; zero when omitted.

        Raises
        ------
        InfeasibleUpdateError
            If the LP has no optimal solution; its ``result`` holds the LP outcome.
        """
        self._warm_up.wait()  # at once unless the kernels were compiling in a second process
        settings, plant = self.settings, self.plant
        timings: dict[str, float] = {}
        t_start = tick = time.perf_counter()

        def lap_time(name: str) -> None:
            nonlocal tick
            now = time.perf_counter()
            timings[name] = (now - tick) * 1e3
            tick = now

        if lap.path_position is None:
            lap = lap.with_path_positions(reference.path, plant.position_indices)
        lap.validate(plant.n_states, plant.n_inputs, settings.n_steps)  # each defect named
        # one search for the grid nodes (states) and the step points (states and inputs)
        i, w = interpolation_weights(lap.path_position, self._s_query)
        N1 = len(self.s_nodes)
        states = interpolate(lap.state, i, w)
        x_nodes, x_steps = states[:N1], states[N1:]
        u_steps = interpolate(lap.input, i[N1:], w[N1:])
        lap_time("reparameterize")

        if settings.linearization == "midpoint":
            A, B = path_jacobians(plant, reference.path, x_steps, u_steps, self.s_steps)
        else:  # eq. (13) as printed: at the node s_q, with the step's (held) input
            A, B = path_jacobians(plant, reference.path, x_nodes[:-1], u_steps,
                                  self.s_nodes[:-1])
        lap_time("linearize")
        Ad, Bd = zoh_discretize(A, B, settings.ds)
        lap_time("discretize")

        dx0 = None
        if next_initial_state is not None and settings.use_start_deviation:
            dx0 = plant.state_difference(next_initial_state, x_nodes[0])
            if settings.start_deviation_model == "closed_loop":
                # a start offset along the path is a shift of s, not a deviation: the
                # deviation at s = 0 is the start state moved back along the lap by it
                pos = list(plant.position_indices)
                tangent = (x_nodes[1, pos] - x_nodes[0, pos]) / settings.ds
                shift = float(dx0[pos] @ tangent / (tangent @ tangent))
                dx0 = dx0 - shift * (x_nodes[1] - x_nodes[0]) / settings.ds
        u_feedforward = (reference.feedforward(self.s_steps)
                         if self.problem.feedforward_change_limit is not None else None)
        Ad_free = None
        if dx0 is not None and settings.start_deviation_model == "closed_loop":
            # the feedback pulls a lap that starts off its reference back onto it: dx0
            # propagates through the closed loop A + B K, linearised along the lap flown
            xs, ss = ((x_steps, self.s_steps) if settings.linearization == "midpoint"
                      else (x_nodes[:-1], self.s_nodes[:-1]))
            K = feedback_jacobians(self.feedback, xs, ss, reference.path, plant.n_inputs)
            Ad_free = zoh_discretize(A + B @ K, B, settings.ds)[0]
        objective = None
        if isinstance(self.problem.objective, LapObjective):  # weights about this lap
            objective = self.problem.objective.linearize(plant, reference.path, self.s_nodes,
                                                         x_nodes, u_steps)
        lp = self.lp.solve(Ad, Bd, x_nodes, u_steps, dx0, settings.lp_method, u_feedforward,
                           Ad_free, objective_weights=None if objective is None else
                           (objective.state_weights, objective.input_weights))
        timings["lp_solve"] = lp.solve_ms
        lap_time("lp_total")
        timings["lp_build"] = timings["lp_total"] - lp.solve_ms
        if not lp.success:
            raise InfeasibleUpdateError(
                f"economic LP not solved: HiGHS status {lp.status!r}. "
                f"{lp.explain_infeasibility(plant.state_names)}", lp)

        predicted = raw_predicted = x_nodes + lp.dx  # x^k + dx on the grid, before re-gridding
        u_next = raw_u_next = u_steps + lp.du
        free = None
        if Ad_free is not None:
            # the next reference is the forced response (where the feedback takes the lap);
            # the lap itself is predicted to start dx0 off it and converge onto it
            forced = propagate(Ad, Bd, lp.du, np.zeros(plant.n_states))
            free = lp.dx - forced
            predicted = x_nodes + forced
        if self.nominal_path is None:
            self.nominal_path = reference.path
        if settings.path_parameterization != "predicted":
            anchor = (self.nominal_path if settings.path_parameterization == "nominal"
                      else reference.path)
            predicted, u_next = self._to_path_coordinates(anchor, predicted, u_next)
        path_next = path_through_prediction(predicted[:, list(plant.position_indices)])
        if free is not None:
            predicted = predicted + free
        # step q's input value belongs to [s_q, s_q+1): stored at its middle
        feedforward = Feedforward(u_next, 0.5 * settings.ds, settings.ds,
                                  settings.feedforward_interpolation)
        lap_time("next_reference")
        timings["total"] = (time.perf_counter() - t_start) * 1e3
        return ILCUpdate(
            reference=Reference(path_next, feedforward), lp=lp, s_nodes=self.s_nodes,
            state_nominal=x_nodes, input_nominal=u_steps, state_predicted=predicted,
            nominal_objective=(self.objective_value(x_nodes, u_steps) if objective is None
                               else objective.value),
            predicted_objective=(self.objective_value(raw_predicted, raw_u_next)
                                 if objective is None else objective.value + lp.objective),
            timings_ms=timings,
        )

    def _to_path_coordinates(self, path: Path, predicted: NDArray, u_next: NDArray
                             ) -> tuple[NDArray, NDArray]:
        """Re-grid the prediction so that its point at s_q lies on ``path``'s normal at s_q.

        Each predicted position is projected onto ``path`` (its path variable phi_q, close
        to s_q); states and inputs are then interpolated from phi to the grid, and the
        tangential remainder of each position offset is removed.
        """
        pos = list(self.plant.position_indices)
        if not np.isfinite(predicted).all() or not np.isfinite(u_next).all():
            q = int(np.argmin(np.isfinite(predicted).all(axis=1)))
            raise FlexILCError(f"the predicted next lap is NaN or inf (first at node {q}, "
                               f"s={self.s_nodes[q]:.4f}): the recorded lap or its linearised "
                               f"model contains NaN there")
        kind, params, coef = path.kernel_spec()
        bad, on_grid, u_grid = regrid_on_normals(
            kind, np.ascontiguousarray(params, dtype=float), np.ascontiguousarray(coef),
            np.ascontiguousarray(predicted), np.ascontiguousarray(u_next), self.s_nodes,
            np.asarray(pos, dtype=np.intp), _REGRID_WINDOW)
        if bad >= 0:
            raise FlexILCError(_FOLDED.format(q=bad, s=self.s_nodes[bad]))
        return on_grid, u_grid
