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

import dataclasses
import math
import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from .discretization import zoh_discretize
from .economic_lp import EconomicLP, EconomicProblem, LPResult, RegionConstraint
from .errors import ConfigurationError, FlexILCError, InfeasibleUpdateError, PathSpeedError
from .inner_iteration import (
    InnerResult,
    actuated_jacobians,
    inner_iterations,
    one_sided_jacobians,
    received_input,
    stage_points,
)
from .kernels import clamped_weights, interpolate_rows, interpolation_indices, regrid_on_normals
from .lap import LapRecord, interpolate, interpolation_weights
from .lifting import adjoint_functionals, propagate
from .objectives import LapObjective
from .paths import Path
from .plant import Plant
from .reference import FEEDFORWARD_INTERPOLATIONS, Feedforward, Reference, path_through_prediction
from .respacing import respaced_nodes, respacing_anchors
from .simulate import FeedbackLaw, feedback_jacobians
from .step_rule import StepController, TrustRegion
from .warmup import UpdateWarmUp

if TYPE_CHECKING:
    from .disturbance import ActuatorLimits

__all__ = ["ILCSettings", "ILCUpdate", "FlexibleTimeILC"]

# half-width (in path variable) of the bracket in which a predicted point is projected
# near its own grid node: 4 grid steps at N = 200, far more than a lap's prediction moves
_REGRID_WINDOW = 0.02
# a prediction that folds is solved again with the step halved, at most this many times
# (down to 1/16 of it), before the lap's next reference keeps the raw parameterisation
_FOLD_HALVINGS = 4
END_STATE_VALUES = ("none", "next_lap")
MODEL_SATURATIONS = ("two_sided", "one_sided")
WAYPOINT_ROWS = ("node", "closest_pass")
# N x feedforward_resolution: the points of a fine feedforward. Each is sampled from the
# lap's log, so more points than the lap has samples add nothing (the AWE case logs at most
# 1,000,000 a lap, its MAX_LAP_STEPS), and the update's arrays over them cost ~50 B a point
# (peak 48 MB at the bound, N = 200 x 5,000, tracemalloc; 1e8 a step asked for 149 GiB)
MAX_FEEDFORWARD_POINTS = 1_000_000


def _limit_text(limit) -> str:
    """An input-change limit (one value per input, in the inputs' own units: the general
    method knows no units) for a message."""
    return "[" + ", ".join(f"{v:.4g}" for v in np.atleast_1d(limit)) + "]"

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
        reference back onto it, which the open loop over-predicts. The part of ``dx_0``
        along the path is a shift of s: the start state is moved along its motion
        (``f(x_0, u)``) to the normal of the next reference at s = 0, whose tangent is known
        once the LP has chosen ``du``, so the LP is solved a second time with it.
    single_thread : bool
        Kept for compatibility; no effect. The update once limited BLAS/OpenMP pools to one
        thread; since its batched linear algebra runs in compiled kernels it makes no BLAS
        call that a pool could slow down (median update 1.05-1.13 ms with the limit on or off).
    feedforward_resolution : int
        Points per path step at which the next feedforward keeps the applied input of the
        lap: ``u^{k+1}(s) = u^k(s) + du(s)`` (eq. 20) with ``u^k`` sampled from the lap this
        many times a step and ``du`` the LP's, held or interpolated over its steps as
        ``feedforward_interpolation`` says. 1 (default, the paper's grid): ``u^k`` is sampled
        once a step, at its middle, so each lap re-flies a smoothed copy of the input it
        learned from; where that input jumps within a step (the AWE lobe-tip turns) the lap
        loses speed every lap (docs/learning.md). Values above 1 need
        ``path_parameterization='predicted'``: re-gridding on normals moves the path
        position of the prediction's points, and the fine samples are not re-gridded. At
        most ``MAX_FEEDFORWARD_POINTS`` = 1,000,000 points a lap (N x resolution: 5,000 at
        N = 200), more than any lap's log holds.
    end_state_value : {'none', 'next_lap'}
        What the LP makes of the lap's end state when it is the next lap's start (an update
        called with ``end_starts_next=True``, as :func:`~flexilc.core.run_laps` does in
        continuous operation). 'none' (default, the paper): nothing -- each update improves
        its own lap only, and is free to end it where that lap gains most, however much
        the following lap then loses to its start. 'next_lap': the end state is valued at
        its first-order effect on the objective of the lap it starts, ``lambda . dx_N``
        with ``lambda = sum_q Phi_q^T Psi_{x,q}`` the sensitivity of the objective to the
        start deviation through the free response (eq. 19's ``Phi``, through the model
        ``start_deviation_model`` chooses; one adjoint sweep), added to the objective's
        weight on node N. Over a run of laps the updates then climb towards the best
        periodic lap instead of a lap that is best only from where it starts
        (docs/constraints.md, "Continuous operation under the cap").
    inner_iterations : int
        Gauss-Newton iterations of each update on the path-domain model
        (:mod:`flexilc.core.inner_iteration`): the model is integrated with the step found,
        linearised about that prediction and the LP (or QP) solved again for the whole
        step, this many times at most. 0 (default, the paper): the step of the model
        linearised about the lap flown. Needs ``start_deviation_model='open_loop'``, and
        ``end_state_value='none'`` (:class:`FlexibleTimeILC` refuses the two together unless
        it is given a known ``actuator``: its inner iterations then value the end too).
        Not used when the problem has node rows (:attr:`FlexibleTimeILC.node_rows_use_box`).
    model_saturation : {'two_sided', 'one_sided'}
        How the update linearises through a known actuator's saturation
        (:class:`FlexibleTimeILC` ``actuator``). 'two_sided' (default): a command on or past
        it has no effect either way (``B = 0``,
        :func:`~flexilc.core.inner_iteration.actuated_jacobians`), so the LP cannot
        shorten a saturated turn. 'one_sided': the locally exact model
        (:func:`~flexilc.core.inner_iteration.one_sided_jacobians`): the recorded input is
        first clipped into the actuator's range (what the plant received), and at a step on
        the saturation the full ``B`` with the step bounded to the side that acts (``du <=
        0`` from the upper bound, ``>= 0`` from the lower), at the first solve and at every
        inner iteration. Needs an actuator with a saturation.
    model_saturation_tol : float
        With 'one_sided': how near the saturation a command counts as on it, as a fraction
        of the saturation, in [0, 1) (default 0.05: 0.6 deg of the AWE's 12 deg). Further
        past it the step is two-sided (no effect).
    waypoint_rows : {'node', 'closest_pass'}
        Where the LP holds a lap inside a waypoint box (eq. 22). 'node' (default, the
        paper): the position at the grid node ``s_w``, where the lap crosses the reference
        path's normal. 'closest_pass': at the point of the lap's polyline between the
        neighbouring nodes nearest the box's centre, found on the lap flown and kept for
        the update's solves (:meth:`EconomicLP.closest_pass_shift`, ``solve(row_shift=)``):
        a lap that crosses its box obliquely passes ``s_w``'s normal near the box's edge,
        where the node row binds along the track although the lap passes through the box
        (docs/robustness.md, "What the LP sees of the better lap"). Only the condensed LP
        (no node rows, ``lp_method`` not 'sparse').
    path_respacing_ratio : float
        How unevenly the next reference's grid may be spread before its nodes are moved
        along the path (:mod:`flexilc.core.respacing`): when a path step's share of its
        segment (between s = 0, s = 1 and the constraints' nodes, which stay) is more than
        this factor off the nominal path's share, the nodes are moved so that every step is
        within its square root, and the states and inputs interpolated to them
        (:attr:`ILCUpdate.respaced`). Default 3: re-gridding on normals lets the grid creep
        along the path over many laps, and the default AWE run folded at lap 1533 (a step
        7x too short; first above 3 at lap 1079, docs/long_runs.md). 0: never (the grid
        as the re-gridding leaves it). Not used with ``path_parameterization='predicted'``.
    """

    ds: float = 0.005
    linearization: str = "midpoint"
    lp_method: str = "adjoint"
    feedforward_interpolation: str = "linear"
    path_parameterization: str = "previous"
    use_start_deviation: bool = True
    single_thread: bool = True
    start_deviation_model: str = "open_loop"
    feedforward_resolution: int = 1
    end_state_value: str = "none"
    inner_iterations: int = 0
    model_saturation: str = "two_sided"
    model_saturation_tol: float = 0.05
    waypoint_rows: str = "node"
    path_respacing_ratio: float = 3.0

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
        if self.end_state_value not in END_STATE_VALUES:
            raise ConfigurationError(f"end_state_value must be one of {END_STATE_VALUES}, "
                                     f"got {self.end_state_value!r}")
        if self.feedforward_interpolation not in FEEDFORWARD_INTERPOLATIONS:
            raise ConfigurationError(f"feedforward_interpolation must be one of "
                                     f"{FEEDFORWARD_INTERPOLATIONS}")
        if isinstance(self.feedforward_resolution, bool) or not isinstance(
                self.feedforward_resolution, int) or self.feedforward_resolution < 1:
            raise ConfigurationError(f"feedforward_resolution must be an integer >= 1, got "
                                     f"{self.feedforward_resolution!r}")
        if self.feedforward_resolution * n > MAX_FEEDFORWARD_POINTS:
            raise ConfigurationError(
                f"feedforward_resolution = {self.feedforward_resolution:,} gives N x "
                f"feedforward_resolution = {n * self.feedforward_resolution:,} feedforward "
                f"points; at most {MAX_FEEDFORWARD_POINTS:,} (feedforward_resolution <= "
                f"{MAX_FEEDFORWARD_POINTS // n:,} at N = {n}): each is sampled from the lap's "
                f"log, which holds fewer samples, and costs ~50 B in the update")
        if self.feedforward_resolution > 1 and self.path_parameterization != "predicted":
            raise ConfigurationError(f"feedforward_resolution={self.feedforward_resolution} "
                                     f"needs path_parameterization='predicted' (the fine "
                                     f"samples of the input are not re-gridded), got "
                                     f"{self.path_parameterization!r}")

        if isinstance(self.inner_iterations, bool) or not isinstance(
                self.inner_iterations, int) or self.inner_iterations < 0:
            raise ConfigurationError(f"inner_iterations must be an integer >= 0, got "
                                     f"{self.inner_iterations!r}")
        if self.inner_iterations and self.start_deviation_model != "open_loop":
            raise ConfigurationError(f"inner_iterations={self.inner_iterations} needs "
                                     f"start_deviation_model='open_loop' (the closed-loop "
                                     f"start deviation is not integrated), got "
                                     f"{self.start_deviation_model!r}")
        if self.model_saturation not in MODEL_SATURATIONS:
            raise ConfigurationError(f"model_saturation must be one of {MODEL_SATURATIONS}, "
                                     f"got {self.model_saturation!r}")
        tol = self.model_saturation_tol
        if isinstance(tol, bool) or not isinstance(tol, (int, float)) or not 0 <= tol < 1:
            raise ConfigurationError(f"model_saturation_tol must be a fraction of the "
                                     f"saturation in [0, 1), got {tol!r}")
        if self.waypoint_rows not in WAYPOINT_ROWS:
            raise ConfigurationError(f"waypoint_rows must be one of {WAYPOINT_ROWS}, got "
                                     f"{self.waypoint_rows!r}")
        ratio = self.path_respacing_ratio
        if isinstance(ratio, bool) or not isinstance(ratio, (int, float)) or not (
                ratio == 0 or (math.isfinite(ratio) and ratio > 1)):
            raise ConfigurationError(f"path_respacing_ratio must be 0 (off) or a finite "
                                     f"factor > 1, got {ratio!r}")
        if self.waypoint_rows == "closest_pass" and self.lp_method == "sparse":
            raise ConfigurationError("waypoint_rows='closest_pass' needs the condensed LP: "
                                     "lp_method 'adjoint' or 'full', got 'sparse'")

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
        The linear model's prediction of the next lap on the grid: ``x^k + dx`` with
        ``parameterization`` 'predicted'. Re-gridded otherwise: ``x^k + dx`` moved along
        the path by the lap's own shift (an open-loop start deviation's free response in
        continuous operation; none in discrete operation or with a closed-loop one), the
        end nodes kept, and its positions then put on the path's normals.
    nominal_objective, predicted_objective : float
        ``Psi_x x + Psi_u u`` of this lap and predicted for the next; for a
        :class:`LapObjective`, its value on this lap and that value plus the LP's
        first-order change.
    timings_ms : dict
        Wall time of each part of the update.
    du_limit : ndarray, shape (m,)
        The input-change limit of this update's LP (eq. 26): the problem's ``du_limit``,
        times ``step_scale`` under a :class:`TrustRegion`.
    step_scale : float
        That limit over the problem's (1 with the fixed limit).
    step_ratio : float
        How well the previous update predicted this lap: the improvement of the objective
        flown over the one predicted (:func:`~flexilc.core.step_rule.improvement_ratio`;
        NaN for the first lap).
    step_position_error : float
        Largest distance on the path grid between this lap's positions and the predicted
        ones (NaN for the first lap).
    parameterization : str
        How the next reference path was parameterised: ``settings.path_parameterization``
        (a prediction that still folds after every halving of the step, see
        ``fold_halvings``, fails the update instead), or 'predicted' when the re-gridded
        reference broke a row the LP kept (``regrid_fallback``).
    fold_halvings : int
        How many times the LP was solved again with the input-change limit halved because
        its prediction folded back on that path (0: it did not fold); ``du_limit`` is the
        limit of the LP that was kept.
    start_effect : float
        With ``end_starts_next`` (continuous operation): the first-order change of the LP's
        objective that the next lap's start deviation alone makes, whatever ``du`` is: its
        free response weighted by the objective, ``lambda . dx_0`` (:func:`end_state_weight`),
        plus with ``end_state_value = 'next_lap'`` the value ``lambda . z_N`` of the end that
        the free response reaches; 0 otherwise. The step rule measures the improvement an
        update's ``du`` buys from ``nominal_objective + start_effect``: a lap that starts
        worse than the last is not a step that failed.
    end_value : float
        With ``end_state_value = 'next_lap'`` (and ``end_starts_next``): the value the LP
        gives the predicted end, ``lambda . dx_N``; the step rule compares
        ``predicted_objective + end_value`` with the lap flown plus the value of its own
        end (``lambda . dx_0`` of the update after it). 0 otherwise.
    end_weight : ndarray, shape (n,), or None
        ``lambda``, the weight the LP added to the objective on node N (None without).
    du_weight : ndarray, shape (m,), or None
        The proximal weight of the update's QP (a :class:`TrustRegion` of shape
        'proximal'; doubled at each fold halving), None for an LP.
    inner : InnerResult or None
        The inner iterations' outcome (``settings.inner_iterations``; None without): steps
        accepted, solves, the step factor they ended with. With them ``lp`` is the last
        accepted solve with ``du`` the whole step, and ``predicted_objective`` the
        objective on the path-domain model's prediction of that step.
    tube : TubeStep or None
        What a :class:`~flexilc.core.TubeILC` did in this update (None without one, or
        before its start lap).
    respaced : bool
        True when the next reference's nodes were moved along the path because its grid
        had become uneven (``settings.path_respacing_ratio``); ``state_predicted`` and the
        next feedforward are then on the moved nodes.
    regrid_fallback : str
        Why the re-gridded reference was not handed on (it broke a row the LP kept, named
        with its value; ``parameterization`` is then 'predicted'), or '' (it was, or none
        was asked for).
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
    du_limit: NDArray[np.float64] = field(default_factory=lambda: np.zeros(0))
    step_scale: float = 1.0
    step_ratio: float = float("nan")
    step_position_error: float = float("nan")
    parameterization: str = "previous"
    fold_halvings: int = 0
    start_effect: float = 0.0
    end_value: float = 0.0
    end_weight: NDArray[np.float64] | None = None
    du_weight: NDArray[np.float64] | None = None
    inner: InnerResult | None = None
    tube: Any = None
    respaced: bool = False
    regrid_fallback: str = ""

    @property
    def total_ms(self) -> float:
        """Wall time of the whole update."""
        return self.timings_ms.get("total", float("nan"))


def _along_the_lap(offset: NDArray, rate: NDArray, direction: NDArray, pos: list[int]
                   ) -> NDArray:
    """The start deviation ``offset`` moved in time along the next lap's motion (``rate``,
    the state's time derivative at the start) until its position offset is normal to
    ``direction``, the tangent of the next reference at s = 0: the part of a start offset
    along the path is a shift of s, not a deviation (closed-loop start-deviation model)."""
    dt = float(offset[pos] @ direction / (rate[pos] @ direction))
    return offset - dt * rate


def end_state_weight(Ad_free: NDArray, Bd: NDArray, state_weights: NDArray) -> NDArray:
    """The sensitivity ``lambda = d J / d dx_0`` of a lap objective with state weights
    ``Psi_x`` (its input weights see no start deviation) to the lap's start deviation, through
    the free response ``dx_q = Phi_q dx_0`` (eq. 19): ``lambda = sum_q Phi_q^T Psi_{x,q}``,
    by one adjoint sweep.

    Parameters
    ----------
    Ad_free : ndarray, shape (N, n, n)
        The discrete model that propagates a start deviation (the open or closed loop).
    Bd : ndarray, shape (N, n, m)
        The input matrices (the sweep's shape; they do not enter ``lambda``).
    state_weights : ndarray, shape (N+1, n)
        ``Psi_x`` on the nodes.

    Returns
    -------
    ndarray, shape (n,)
    """
    return adjoint_functionals(Ad_free, Bd, np.asarray(state_weights, dtype=float)[:, :, None]
                               )[1][0]


def _seam_tangent(nodes: NDArray, pos: list[int]) -> NDArray:
    """The tangent at s = 0 of a path through ``nodes``' positions that is periodic up to the
    translation ``nodes[N] - nodes[0]`` (as :func:`path_through_prediction` fits it): a
    central difference across the seam, not the one-sided ``nodes[1] - nodes[0]``."""
    return nodes[1, pos] - nodes[-2, pos] + nodes[-1, pos] - nodes[0, pos]


def _start_state(value, n_states: int) -> NDArray[np.float64]:
    """``next_initial_state`` as a float vector of ``n_states``; a FlexILCError naming it
    otherwise (a wrong shape was a bare numpy broadcast error deep in the update)."""
    try:
        state = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        state = None
    if state is None or state.shape != (n_states,):
        shape = f"{type(value).__name__} {value!r:.40}" if state is None else \
            f"shape {state.shape}"
        raise FlexILCError(f"next_initial_state must have shape ({n_states},) (one value a "
                           f"state of the plant), got {shape}")
    if not np.isfinite(state).all():
        raise FlexILCError(f"next_initial_state must be finite, got {state.tolist()}")
    return state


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
    step_rule : TrustRegion, optional
        How the input-change limit changes from lap to lap (:mod:`flexilc.core.step_rule`);
        None (default) keeps the problem's ``du_limit`` on every lap, as the paper. A
        region of shape 'proximal' is used as a box when the problem has node rows
        (``node_rows_use_box``).
    actuator : ActuatorLimits, optional
        A known actuator between the command and the plant (a rate limit and a saturation,
        :class:`~flexilc.core.ActuatorLimits`): the inner iterations' model flies what it
        delivers (:func:`~flexilc.core.inner_iteration.path_rollout`) and the update
        linearises the model through its saturation
        (:func:`~flexilc.core.inner_iteration.actuated_jacobians`). None (default): the
        model receives the command. Used only with ``settings.inner_iterations``.

    Attributes
    ----------
    node_rows_use_box : bool
        True when the problem has node rows (a corridor, state and input rows, an input
        rate) and a proximal region or inner iterations were asked for: the update then
        takes the box trust region's step and no inner iterations (docs/learning.md).
    qp_fallbacks : int
        Proximal solves that HiGHS's QP solver failed on a feasible problem, taken as box
        steps of the same rms length instead (:meth:`_solve_step`).
    regrid_fallbacks : int
        Updates whose re-gridded next reference (``path_parameterization`` 'previous' or
        'nominal') broke what the LP kept (:meth:`_regrid_breaks`): the prediction was
        handed on in its own parameterisation instead (``ILCUpdate.parameterization`` is
        then 'predicted', and ``ILCUpdate.regrid_fallback`` says why).
    step : StepController
        The step rule's state between updates (:mod:`flexilc.core.step_rule`).
    end_weight : ndarray, shape (n,), or None
        The last update's ``lambda`` (``end_state_value = 'next_lap'`` in continuous
        operation): the next update values the end of the lap it learns from with it, for
        the step rule's measure (:attr:`ILCUpdate.end_value`). None otherwise. With
        :attr:`step`, what a resumed run must restore.

    Examples
    --------
    >>> ilc = FlexibleTimeILC(plant, problem)                      # doctest: +SKIP
    >>> result = ilc.update(lap_record, reference)                 # doctest: +SKIP
    >>> next_reference = result.reference                          # doctest: +SKIP
    """

    def __init__(self, plant: Plant, problem: EconomicProblem, settings: ILCSettings | None = None,
                 nominal_path: Path | None = None, feedback: FeedbackLaw | None = None,
                 step_rule: TrustRegion | None = None, actuator: ActuatorLimits | None = None):
        self.plant = plant
        self.actuator = actuator
        self.feedback = feedback
        self.nominal_path = nominal_path
        self.problem = problem
        self.settings = settings or ILCSettings()
        if self.settings.start_deviation_model == "closed_loop" and feedback is None:
            raise ConfigurationError("start_deviation_model='closed_loop' needs the feedback "
                                     "law: FlexibleTimeILC(..., feedback=...)")
        N = self.settings.n_steps
        self.lp = EconomicLP(problem, N, plant.n_states, plant.n_inputs,
                             self.settings.feedforward_interpolation)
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
        if step_rule is not None and not isinstance(step_rule, TrustRegion):
            raise ConfigurationError(f"step_rule must be a TrustRegion or None, got "
                                     f"{type(step_rule).__name__}")
        if step_rule is not None and not np.all(np.isfinite(np.asarray(problem.du_limit,
                                                                        dtype=float))):
            raise ConfigurationError("a TrustRegion scales the problem's du_limit: it must "
                                     "be finite")
        # with node rows (a turn-rate cap, a corridor, an input rate) the proximal step and
        # the inner iterations are not used: on the AWE cap and corridor the proximal step
        # lost 1.0 % EAR in one lap, and with inner iterations the flown laps passed the cap
        # (2.10-2.14 rad/s at the start) where the model's prediction kept it, until an LP
        # was infeasible (docs/learning.md); the box trust region keeps them
        proximal = step_rule is not None and step_rule.shape == "proximal"
        self.node_rows_use_box = bool(self.lp.n_node_rows) and (
            proximal or self.settings.inner_iterations > 0)
        if self.node_rows_use_box and proximal:
            step_rule = dataclasses.replace(step_rule, shape="box")
        if (self.settings.inner_iterations and not self.node_rows_use_box
                and self.settings.end_state_value != "none" and actuator is None):
            # the inner iterations value the model's lap alone, not the end's worth to the
            # next lap: the two would judge one step by different objectives (with a known
            # actuator they value the end too, measured in docs/robustness.md)
            raise ConfigurationError(
                f"ilc.inner_iterations={self.settings.inner_iterations} cannot be combined "
                f"with ilc.end_state_value={self.settings.end_state_value!r} on an LP "
                f"without node rows: use one of them (with node rows the inner iterations "
                f"are off and end_state_value applies; with a model actuator, "
                f"ilc.model_heading_*, the inner iterations value the end too)")
        if self.settings.model_saturation == "one_sided" and (
                actuator is None or not np.isfinite(actuator.saturation).any()):
            raise ConfigurationError(
                "ilc.model_saturation='one_sided' needs a known actuator with a saturation "
                "(FlexibleTimeILC(..., actuator=ActuatorLimits(...)); in a config "
                "ilc.model_heading_saturation_deg > 0), got "
                f"{'none' if actuator is None else 'one without a saturation'}")
        if self.settings.waypoint_rows == "closest_pass" and self.lp.n_node_rows:
            raise ConfigurationError(
                "ilc.waypoint_rows='closest_pass' needs the condensed LP, without node rows "
                f"(this problem has {self.lp.n_node_rows}: a corridor, node constraints or an "
                "input rate)")
        self._row_shift: NDArray[np.float64] | None = None  # this update's row_shift
        # the nodes respacing keeps (s = 0, 1, the constraints'), and the nominal path's step
        # lengths it measures the grid against (for the nominal path they were taken from)
        self._anchors = respacing_anchors(problem.constraints, N)
        self._nominal_lengths: tuple[Path, NDArray[np.float64]] | None = None
        # this update's u^k, the LP's window on u^k + du, and where the lap lies along the
        # path (x^k and its start's free response): what the re-gridding moves values by
        self._regrid_base: tuple[Any, ...] | None = None
        self._regrid_u_base: NDArray[np.float64] | None = None  # u^k as re-gridded
        self.step = StepController(step_rule, problem.objective.sense, plant.position_indices)
        self.end_weight: NDArray[np.float64] | None = None
        self.qp_fallbacks = 0  # proximal solves HiGHS failed, taken as box steps instead
        self.regrid_fallbacks = 0  # re-gridded references that broke an LP row: not used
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
        end_starts_next: bool = False,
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
        end_starts_next : bool
            True in continuous operation: the lap after the next one starts where the next
            lap ends. Measures the step rule's improvement from the start's free response
            (:attr:`ILCUpdate.start_effect`), and with ``settings.end_state_value =
            'next_lap'`` the LP values the end state (:class:`ILCSettings`).

        Raises
        ------
        InfeasibleUpdateError
            If the LP has no optimal solution; its ``result`` holds the LP outcome.
        PathSpeedError
            If the lap does not move forward along ``reference.path`` (``ds/dt <= 0``) where
            the model is linearised (the step middles, or the nodes with
            ``linearization='node'``) or, for a lap objective, at a node: the path-domain
            model does not exist about it.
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
        if next_initial_state is not None:
            next_initial_state = _start_state(next_initial_state, plant.n_states)
        # one search for the grid nodes (states) and the step points (states and inputs)
        i, w = interpolation_weights(lap.path_position, self._s_query)
        N1 = len(self.s_nodes)
        states = interpolate(lap.state, i, w)
        x_nodes, x_steps = states[:N1], states[N1:]
        u_steps = interpolate(lap.input, i[N1:], w[N1:])
        # the lap's times at the step middles: the input rate rows' dt_q
        step_times = interpolate(lap.time, i[N1:], w[N1:])
        lap_time("reparameterize")
        try:
            # a lap objective needs ds/dt > 0 at its nodes, and the path-domain model where
            # it is linearised (path_jacobians); either raises PathSpeedError
            objective = None
            if isinstance(self.problem.objective, LapObjective):  # weights about this lap
                objective = self.problem.objective.linearize(plant, reference.path,
                                                             self.s_nodes, x_nodes, u_steps)
                nominal_objective = objective.value
            else:
                nominal_objective = self.objective_value(x_nodes, u_steps)
        except PathSpeedError:
            self.step.record(math.nan, math.nan, None)  # the next lap repeats this one's
            self.end_weight = None
            raise
        # with the end valued, a step is judged by the LP's whole objective: the lap flown
        # plus what its end (the next lap's start) is worth, at the last update's weight
        flown_end = 0.0
        if self.end_weight is not None and end_starts_next and next_initial_state is not None:
            flown_end = float(self.end_weight @ plant.state_difference(next_initial_state,
                                                                         x_nodes[0]))
        self.end_weight = None
        step = self.step.decide(nominal_objective + flown_end, x_nodes)
        # a proximal region's step is set by its weight: the box is only its cap
        box_scale = self.step.rule.scale_max if self.step.proximal else step.scale
        du_limit = np.broadcast_to(np.asarray(self.problem.du_limit, dtype=float) * box_scale,
                                   (plant.n_inputs,)).copy()  # inf: no limit (fixed rule)
        try:
            update = self._solve(lap, reference, next_initial_state, x_nodes, x_steps, u_steps,
                                 du_limit, objective, timings, lap_time, step_times,
                                 end_starts_next)
        except BaseException as err:
            self.step.record(nominal_objective, nominal_objective, None)
            hint = (self._infeasibility_hints(x_nodes, next_initial_state, end_starts_next)
                    if isinstance(err, InfeasibleUpdateError) else "")
            if hint:
                raise InfeasibleUpdateError(f"{err} {hint}", err.result) from err
            raise
        update.nominal_objective = nominal_objective
        if update.fold_halvings and self.step.rule is not None:
            # the step that did not fold is the trust region's from now on
            self.step.scale = max(step.scale * 0.5 ** update.fold_halvings,
                                  self.step.rule.scale_min)
        if update.inner is not None and self.step.rule is not None:
            # the inner iterations sized the step on the model: the next update starts there
            self.step.scale = min(max(self.step.scale * update.inner.factor,
                                      self.step.rule.scale_min),
                                  math.inf if self.step.proximal else self.step.rule.scale_max)
        update.step_scale = step.scale
        update.step_ratio, update.step_position_error = step.ratio, step.position_error
        # the improvement du buys is measured from the lap the start alone predicts
        self.step.record(nominal_objective + update.start_effect,
                         update.predicted_objective + update.end_value, update.state_predicted)
        self.end_weight = update.end_weight
        timings["total"] = (time.perf_counter() - t_start) * 1e3
        return update

    def _solve(self, lap, reference, next_initial_state, x_nodes, x_steps, u_steps, du_limit,
               objective, timings, lap_time, step_times=None, end_starts_next=False
               ) -> ILCUpdate:
        """Steps 2-5 of :meth:`update` (module docstring) with this lap's input-change
        limit; ``nominal_objective`` and the step fields are filled in by the caller."""
        settings, plant = self.settings, self.plant
        # through a known actuator's saturation when the inner iterations fly it
        actuator = self.actuator if settings.inner_iterations else None
        # eq. (13) as printed with 'node': at the node s_q, with the step's (held) input
        xs, ss = ((x_steps, self.s_steps) if settings.linearization == "midpoint"
                  else (x_nodes[:-1], self.s_nodes[:-1]))
        one_sided = self._one_sided_tolerance(actuator)
        # the boxes held where the lap flown passes closest to them, for every solve of
        # this update (the inner iterations' too)
        self._row_shift = (self.lp.closest_pass_shift(x_nodes, plant.position_indices)
                           if settings.waypoint_rows == "closest_pass" else None)
        step_bounds: dict[str, NDArray] = {}
        if one_sided is not None:
            # what the plant received: a command past the saturation is the bound itself
            # (the next feedforward starts there, not from a wound-up command)
            u_steps = received_input(xs, u_steps, actuator)
            A, B, du_lower, du_upper = one_sided_jacobians(plant, reference.path, xs, u_steps,
                                                           ss, actuator, one_sided)
            step_bounds = {"du_lower": du_lower, "du_upper": du_upper}
        else:
            A, B = actuated_jacobians(plant, reference.path, xs, u_steps, ss, actuator)
        lap_time("linearize")
        Ad, Bd = zoh_discretize(A, B, settings.ds)
        lap_time("discretize")

        dx0 = offset0 = None
        pos = list(plant.position_indices)
        if next_initial_state is not None and settings.use_start_deviation:
            dx0 = plant.state_difference(next_initial_state, x_nodes[0])
            if settings.start_deviation_model == "closed_loop":
                # a start offset along the path is a shift of s, not a deviation: the
                # deviation at s = 0 is the start state moved along its motion to the
                # normal of the next reference at s = 0 (first: normal to this lap's start)
                offset0 = dx0
                start = np.asarray(next_initial_state, dtype=float)[None]
                rate = np.asarray(plant.dynamics(start, u_steps[:1]), dtype=float)[0]
                dx0 = _along_the_lap(offset0, rate, x_nodes[1, pos] - x_nodes[0, pos], pos)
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
        carrier, on_grid = x_nodes, settings.path_parameterization != "nominal"
        if dx0 is not None and Ad_free is None and end_starts_next:
            # an open-loop start deviation (continuous: the next lap starts where this one
            # ended) moves the lap along the path by its free response (measured: moving
            # by it predicted issue 9's actuator lap to 0.11 m, by the start's tangential
            # offset alone 0.48 m): the shift the re-gridding undoes; the forced
            # response's is the linear model's error. Discrete: the fixed start is
            # micrometres from the lap's first sample, no shift
            carrier = x_nodes + propagate(Ad, Bd, np.zeros_like(u_steps), dx0)
            on_grid = False
        self._regrid_base = (u_steps, *self._input_window(u_steps, u_feedforward), carrier,
                             on_grid)
        weights = None if objective is None else (objective.state_weights,
                                                  objective.input_weights)
        end_weight = start_weight = None
        if end_starts_next:
            # what a start deviation is worth to a lap (its free response): the start's
            # share of the prediction, and the value of this lap's end to the next lap
            wx, wu = weights if weights is not None else self._objective_weights
            start_weight = end_state_weight(Ad if Ad_free is None else Ad_free, Bd, wx)
            if settings.end_state_value == "next_lap":
                # the next update sees this lap's dx_N as its dx_0, to first order
                end_weight = start_weight
                wx = wx.copy()
                wx[-1] = wx[-1] + end_weight
                weights = (wx, wu)
        if self.nominal_path is None:
            self.nominal_path = reference.path
        parameterization = settings.path_parameterization
        anchor = self.nominal_path if parameterization == "nominal" else reference.path
        limit = None if self.step.rule is None else du_limit
        weight = self.step.proximal_weight(
            lambda: self._gradient(Ad, Bd, weights), self.problem.du_limit)
        if weight is None and self.step.proximal:  # no gradient yet: the box step
            limit = du_limit * (self.step.scale / self.step.rule.scale_max)
        regrid_s = 0.0  # the re-gridding is timed as part of the next reference
        for halvings in range(_FOLD_HALVINGS + 1):
            if halvings:
                # the prediction folds back on the path it is re-gridded on: the step is
                # too large for the model there; the same lap, half the step (a proximal
                # step: twice the weight, and half its cap)
                limit = 0.5 * (du_limit if limit is None else limit)
                weight = None if weight is None else 2.0 * weight
            for attempt in range(2):
                lp = self._solve_step(weight, limit, Ad, Bd, x_nodes, u_steps, dx0,
                                      settings.lp_method, u_feedforward, Ad_free,
                                      objective_weights=weights, step_times=step_times,
                                      **step_bounds)
                if not lp.success:
                    raise InfeasibleUpdateError(
                        f"economic LP not solved: HiGHS status {lp.status!r}. "
                        f"{lp.explain_infeasibility(plant.state_names)}", lp)
                predicted = raw_predicted = x_nodes + lp.dx  # x^k + dx, before re-gridding
                u_next = raw_u_next = u_steps + lp.du
                free = None
                if Ad_free is None:
                    break
                # the next reference is the forced response (where the feedback takes the
                # lap); the lap itself is predicted to start dx0 off it and converge onto it
                forced = propagate(Ad, Bd, lp.du, np.zeros(plant.n_states))
                free = lp.dx - forced
                predicted = x_nodes + forced
                if attempt == 1:
                    break
                # the start crosses the next reference's normal at s = 0, not this lap's:
                # once that reference is known, dx0 is taken there and the LP solved again
                # (measured on the unicycle's third continuous lap, 0.28 m off its
                # reference: 27 mm prediction error with this lap's tangent, 3 mm with it)
                refined = _along_the_lap(offset0, rate, _seam_tangent(predicted, pos), pos)
                if np.max(np.abs(refined - dx0)) <= 1e-9 * (1.0 + np.max(np.abs(offset0))):
                    break
                dx0 = refined
            inner = None
            if settings.inner_iterations and not self.node_rows_use_box:
                inner = self._inner(lap, reference.path, x_nodes, x_steps, u_steps, lp, dx0,
                                    objective, u_feedforward, limit, weight, step_times,
                                    end_weight)
                lp, predicted = inner.lp, inner.predicted
                raw_predicted, u_next = predicted, u_steps + lp.du
                raw_u_next = u_next
            if parameterization == "predicted":
                break
            t_regrid = time.perf_counter()
            on_grid = self._to_path_coordinates(anchor, predicted, u_next)
            regrid_s += time.perf_counter() - t_regrid
            if on_grid is not None:
                predicted, u_next = on_grid
                break
        else:
            # folded at every step tried, down to 1/16 of the limit: the model is not valid
            # about this lap. The update fails (run.on_update_error decides what follows):
            # handing on the prediction's own parameterisation instead flew, under
            # disturbances, a lap 50 m off its reference (docs/robustness.md)
            raise FlexILCError(
                f"the predicted path folds back on the path the lap was flown on, at every "
                f"input-change limit tried (down to du_limit = {_limit_text(limit)} in the "
                f"inputs' own units, "
                f"{_FOLD_HALVINGS} halvings): the next reference cannot be parameterised on "
                f"its normals (path_parameterization 'predicted' does not need them; "
                f"run.on_update_error = 'keep_feedforward' flies the last feedforward again)")
        regrid_broke = ""
        if parameterization != "predicted":
            regrid_broke = self._regrid_breaks(
                predicted if free is None else predicted + free, u_next, u_steps, lp.du,
                raw_predicted)
            if regrid_broke:  # hand on what the LP allowed: its own parameterisation
                self.regrid_fallbacks += 1
                parameterization = "predicted"
                u_next = raw_u_next
                predicted = raw_predicted if free is None else raw_predicted - free
        timings["lp_solve"] = lp.solve_ms
        lap_time("lp_total")
        timings["lp_total"] -= regrid_s * 1e3
        timings["lp_build"] = timings["lp_total"] - lp.solve_ms
        respaced = False
        if settings.path_respacing_ratio and parameterization != "predicted":
            phi = respaced_nodes(predicted[:, pos], self._nominal_step_lengths(),
                                 self._anchors, settings.path_respacing_ratio)
            if phi is not None:
                predicted, u_next, free = self._respace(phi, predicted, u_next, free)
                respaced = True
        path_next = path_through_prediction(predicted[:, list(plant.position_indices)])
        if free is not None:
            predicted = predicted + free
        # step q's input value belongs to [s_q, s_q+1): stored at its middle
        feedforward = Feedforward(u_next, 0.5 * settings.ds, settings.ds,
                                  settings.feedforward_interpolation)
        if settings.feedforward_resolution > 1:  # 'predicted': u_next = u_steps + lp.du
            feedforward = self._fine_feedforward(lap, lp.du)
        lap_time("next_reference")
        timings["next_reference"] += regrid_s * 1e3
        start_effect = 0.0
        if start_weight is not None and dx0 is not None:
            # the LP's objective on the free response alone (du = 0): the start's share
            z = propagate(Ad if Ad_free is None else Ad_free, Bd, np.zeros_like(lp.du), dx0)
            start_effect = float(np.sum(wx * z))
        return ILCUpdate(
            reference=Reference(path_next, feedforward), lp=lp, s_nodes=self.s_nodes,
            state_nominal=x_nodes, input_nominal=u_steps, state_predicted=predicted,
            nominal_objective=math.nan,
            predicted_objective=(inner.model_value - (0.0 if end_weight is None else float(
                                     end_weight @ lp.dx[-1])) if inner is not None
                                 and not math.isnan(inner.model_value) else
                                 self.objective_value(raw_predicted, raw_u_next)
                                 if objective is None else objective.value + lp.objective
                                 - (0.0 if end_weight is None
                                    else float(end_weight @ lp.dx[-1]))),
            timings_ms=timings, parameterization=parameterization, fold_halvings=halvings,
            du_limit=du_limit if limit is None else np.asarray(limit, dtype=float),
            start_effect=start_effect, regrid_fallback=regrid_broke,
            end_value=0.0 if end_weight is None else float(end_weight @ lp.dx[-1]),
            end_weight=end_weight, du_weight=weight, inner=inner, respaced=respaced,
        )

    def _infeasibility_hints(self, x_nodes: NDArray, next_initial_state: NDArray | None,
                             end_starts_next: bool) -> str:
        """What to try when the LP about ``x_nodes`` is infeasible, where it applies: a
        start deviation propagated open loop in continuous operation (``end_starts_next``),
        and a window on a declared angle state about a multiple of 2 pi from the lap's
        unwrapped value; '' when neither applies."""
        settings, plant = self.settings, self.plant
        hints = []
        if (end_starts_next and next_initial_state is not None
                and settings.use_start_deviation
                and settings.start_deviation_model == "open_loop"):
            dx0 = plant.state_difference(next_initial_state, x_nodes[0])
            if np.any(dx0 != 0.0):
                hints.append(
                    f"The next lap's start deviation (largest |dx_0| {np.max(np.abs(dx0)):.3g})"
                    f" is propagated open loop (start_deviation_model = 'open_loop'), "
                    f"through A(s) alone, where the feedback that flies the lap makes it "
                    f"decay: start_deviation_model = 'closed_loop' (with "
                    f"path_parameterization = 'predicted') propagates it through the "
                    f"closed loop A + B K.")
        for con in self.problem.constraints:
            if not isinstance(con, RegionConstraint):
                continue
            q = int(round(con.s / settings.ds))
            for state, lo, hi in zip(con.states, con.lower, con.upper, strict=True):
                if state not in plant.angle_states or not (math.isfinite(lo)
                                                           and math.isfinite(hi)):
                    continue
                value = float(x_nodes[q, state])
                turns = round((value - 0.5 * (lo + hi)) / (2 * math.pi))
                shifted = value - 2 * math.pi * turns
                if turns and not lo <= value <= hi and abs(shifted - 0.5 * (lo + hi)) < (
                        abs(value - 0.5 * (lo + hi)) - math.pi):
                    hints.append(
                        f"The {con.name or 'region'} on angle state {state} "
                        f"[{lo:.6g}, {hi:.6g}] at s={con.s:g} is {turns:+d} x 2 pi from the "
                        f"lap's {value:.6g} there: the LP sees the angle unwrapped along the "
                        f"lap (theta(0) + 2 pi after one turn at s = 1); give the window "
                        f"about [{lo + 2 * math.pi * turns:.6g}, {hi + 2 * math.pi * turns:.6g}].")
        return " ".join(hints)

    def _inner(self, lap, path, x_nodes, x_steps, u_steps, first, dx0, objective,
               u_feedforward, limit, weight, step_times, end_weight=None) -> InnerResult:
        """:func:`inner_iterations` with this update's LP settings; ``dx0`` starts the
        model's lap where the next lap starts. The model flies the input as the lap does:
        the lap's applied input as recorded, and the next feedforward as it interpolates.
        With ``end_weight`` (the end valued, a known actuator) a lap's value includes its
        end's, ``end_weight . (x_N - x^k_N)``, as the LP's objective does."""
        settings, plant = self.settings, self.plant
        points = stage_points(settings.n_steps, settings.ds)
        i, w = interpolation_weights(lap.path_position, points.ravel())
        lap_inputs = interpolate(lap.input, i, w).reshape(points.shape + (plant.n_inputs,))

        def flown_inputs(du):
            if settings.feedforward_resolution > 1:
                feedforward = self._fine_feedforward(lap, du)
            else:
                feedforward = Feedforward(u_steps + du, 0.5 * settings.ds, settings.ds,
                                          settings.feedforward_interpolation)
            return feedforward(points)
        pos = list(plant.position_indices)
        rule = self.step.rule
        tolerance = math.inf if rule is None else rule.position_tolerance

        def evaluate(x, u):
            if objective is None:
                weights, value = None, self.objective_value(x, u)
            else:
                lin = self.problem.objective.linearize(plant, path, self.s_nodes, x, u)
                weights, value = (lin.state_weights, lin.input_weights), lin.value
            if end_weight is None:
                return weights, value
            wx, wu = self._objective_weights if weights is None else weights
            wx = np.array(wx, dtype=float)
            wx[-1] = wx[-1] + end_weight
            return (wx, wu), value + float(end_weight @ (x[-1] - x_nodes[-1]))

        def solve(Ad, Bd, x, u, weights, offset, factor, bounds=None):
            if weight is not None:  # a proximal step: the factor divides its weight,
                # and shrinks its cap too (the steps at the cap, the lobe tips' turns, are
                # the ones that move the lap most: a smaller weight alone left them there)
                w, lim = weight / factor, limit * min(factor, 1.0)
            else:
                w = None
                lim = (np.asarray(self.problem.du_limit, dtype=float) if limit is None
                       else limit) * factor
            step_bounds = {}
            if bounds is not None:
                # the one-sided bound gives way where the shrunk box already forces the
                # whole step back further (both would leave no step)
                lim = np.broadcast_to(np.asarray(lim, dtype=float), (plant.n_inputs,))
                step_bounds = {"du_lower": np.minimum(bounds[0], lim - offset),
                               "du_upper": np.maximum(bounds[1], -lim - offset)}
            return self._solve_step(w, lim, Ad, Bd, x, u, None, settings.lp_method,
                                    u_feedforward, objective_weights=weights,
                                    step_times=step_times, du_offset=offset, factor=factor,
                                    **step_bounds)

        def distance(model, linear):
            # not the boxes: the next reference path is the linear prediction, which keeps
            # them, and the feedback holds a lap to it at the waypoints (the flown lap is
            # nearer to it than to the model's prediction: 18 against 39 mm at lap 12)
            return float(np.max(np.linalg.norm(model[:, pos] - linear[:, pos], axis=1)))

        start = None if dx0 is None else x_nodes[0] + dx0
        return inner_iterations(plant, path, self.s_nodes, self.s_steps, x_nodes, x_steps,
                                u_steps, first, settings.inner_iterations, solve, evaluate,
                                distance, tolerance, self.problem.objective.sense, start,
                                settings.linearization, flown_inputs, lap_inputs,
                                self.actuator, self._one_sided_tolerance(self.actuator))

    def _nominal_step_lengths(self) -> NDArray[np.float64]:
        """The nominal path's step lengths between the grid nodes (cached per path)."""
        path = self.nominal_path
        if self._nominal_lengths is None or self._nominal_lengths[0] is not path:
            points = path.evaluate(self.s_nodes)
            self._nominal_lengths = (path, np.linalg.norm(np.diff(points, axis=0), axis=1))
        return self._nominal_lengths[1]

    def _respace(self, phi: NDArray, predicted: NDArray, u_next: NDArray,
                 free: NDArray | None) -> tuple[NDArray, NDArray, NDArray | None]:
        """The prediction moved to the nodes ``phi`` (:func:`respaced_nodes`): states
        interpolated linearly between the nodes, the inputs between the step middles, never
        past the first and last middle (``clamped_weights``, as the re-gridding on normals
        does), and the start's free response (closed loop) with the states. Every moved
        input is then a convex combination of two neighbouring inputs the re-grid held in
        the LP's window, so at the same path position it keeps the input bounds and the du
        limit of u^k, interpolated alike (extrapolating the end segments had taken the last
        input 3e-5 deg past a 1 deg limit)."""
        i, w = interpolation_indices(self.s_nodes, phi)[1:]
        on_nodes = interpolate_rows(np.ascontiguousarray(predicted), i, w)
        moved_free = None if free is None else interpolate_rows(np.ascontiguousarray(free),
                                                                i, w)
        i, w = clamped_weights(self.s_steps, 0.5 * (phi[1:] + phi[:-1]))[1:]
        return on_nodes, interpolate_rows(np.ascontiguousarray(u_next), i, w), moved_free

    def _one_sided_tolerance(self, actuator: ActuatorLimits | None) -> float | None:
        """``model_saturation_tol`` when the update models ``actuator``'s saturation
        one-sidedly (``model_saturation='one_sided'``), else None."""
        if actuator is None or self.settings.model_saturation != "one_sided":
            return None
        return float(self.settings.model_saturation_tol)

    def _solve_step(self, weight, limit, *args, factor: float = 1.0, **kwargs) -> LPResult:
        """``self.lp.solve`` with a proximal ``weight`` (None: the LP) and the box
        ``limit``. HiGHS's QP solver can fail on a feasible problem ('Solve error': on the
        sparse formulation with node rows it met the rows only to 1.5e-5 and more, measured
        with the turn-rate cap and corridor); that solve is then the box step as long as
        the proximal step would be without constraints, ``|du_i| <= rms(g_i / weight_i)``
        per input (``g`` the objective's gradient), within ``limit`` (counted in
        ``self.qp_fallbacks``)."""
        kwargs.setdefault("row_shift", self._row_shift)
        lp = self.lp.solve(*args, du_limit=limit, du_weight=weight, **kwargs)
        if weight is None or lp.success or lp.status == "Infeasible":
            return lp
        self.qp_fallbacks += 1
        g = self._gradient(args[0], args[1], kwargs.get("objective_weights"))
        box = np.sqrt(np.mean((g / np.asarray(weight, dtype=float)) ** 2, axis=0))
        return self.lp.solve(*args, du_limit=np.minimum(box, limit), **kwargs)

    def _gradient(self, Ad, Bd, weights) -> NDArray:
        """``g``, shape (N, m): the change of the objective per unit ``du_j`` (a gain for
        either sense), by one adjoint sweep (for a proximal region's ``h_ref``)."""
        wx, wu = self._objective_weights if weights is None else weights
        cu, _ = adjoint_functionals(Ad, Bd, np.ascontiguousarray(wx)[:, :, None])
        sign = 1.0 if self.problem.objective.sense == "maximize" else -1.0
        return sign * (cu[0] + wu)

    def _fine_feedforward(self, lap: LapRecord, du: NDArray) -> Feedforward:
        """``u^k + du`` on ``feedforward_resolution`` points a path step: ``u^k`` sampled
        from the lap's applied input there, ``du`` looked up on its own steps."""
        ds, fine = self.settings.ds, self.settings.feedforward_resolution
        s_fine = (np.arange(fine * self.settings.n_steps) + 0.5) * (ds / fine)
        i, w = interpolation_weights(lap.path_position, s_fine)
        du_fine = Feedforward(du, 0.5 * ds, ds, self.settings.feedforward_interpolation)(s_fine)
        return Feedforward(interpolate(lap.input, i, w) + du_fine, 0.5 * ds / fine, ds / fine,
                           self.settings.feedforward_interpolation)

    def _to_path_coordinates(self, path: Path, predicted: NDArray, u_next: NDArray
                             ) -> tuple[NDArray, NDArray] | None:
        """Re-grid the prediction so that its point at s_q lies on ``path``'s normal at s_q.

        Each predicted position is projected onto ``path`` (phi_q, to detect a fold). The
        states and inputs are moved along the path only by the shift of the lap itself:
        from the path positions of ``x^k`` plus the free response of an open-loop start
        deviation in continuous operation, without extrapolation, the end nodes kept
        (otherwise, on 'previous', they stay as the LP gave them): what the
        forced response adds along the path is the linear model's error, not a
        shift (:func:`~flexilc.core.kernels.regrid_on_normals`). The tangential remainder
        of each position offset is then removed, and the inputs are held inside the LP's
        other bounds on ``u^k + du`` at each step, the input bounds and the
        feedforward-change limit (:meth:`_input_window`). So ``|u_next - u^k|`` (``u^k``
        moved as ``u_next`` is) stays within the largest ``|du|`` and inside those bounds:
        the LP's ``u^k_q + du_q`` lies in both, so the clip moves no further from ``u^k``
        than it. None when the prediction folds back on ``path``: its projections do not
        increase at some node, so the next reference cannot be parameterised on
        ``path``'s normals.
        """
        pos = list(self.plant.position_indices)
        if not np.isfinite(predicted).all() or not np.isfinite(u_next).all():
            q = int(np.argmin(np.isfinite(predicted).all(axis=1)))
            raise FlexILCError(f"the predicted next lap is NaN or inf (first at node {q}, "
                               f"s={self.s_nodes[q]:.4f}): the recorded lap or its linearised "
                               f"model contains NaN there")
        if self._regrid_base is None:
            raise FlexILCError("the prediction is re-gridded within an update only")
        u_base, lower, upper, carrier, carrier_on_grid = self._regrid_base
        kind, params, coef = path.kernel_spec()
        bad, on_grid, u_grid, u_base_grid = regrid_on_normals(
            kind, np.ascontiguousarray(params, dtype=float), np.ascontiguousarray(coef),
            np.ascontiguousarray(predicted), np.ascontiguousarray(u_next),
            np.ascontiguousarray(u_base, dtype=float), np.ascontiguousarray(carrier),
            carrier_on_grid, self.s_nodes, np.asarray(pos, dtype=np.intp), _REGRID_WINDOW)
        if bad >= 0:
            return None
        self._regrid_u_base = u_base_grid
        return on_grid, np.clip(u_grid, lower, upper)

    def _input_window(self, u_steps: NDArray, u_feedforward: NDArray | None
                      ) -> tuple[NDArray, NDArray]:
        """Per step, the absolute bounds the LP put on ``u^k + du`` besides ``du_limit``:
        the input bounds and, with a ``feedforward_change_limit``, ``u_ff^k +-`` it
        (``u_feedforward``); shapes of ``u_steps``, +-inf where there is none."""
        problem = self.problem
        lower = np.full_like(u_steps, -np.inf)
        upper = np.full_like(u_steps, np.inf)
        if problem.input_lower is not None:
            lower = np.maximum(lower, np.asarray(problem.input_lower, dtype=float))
        if problem.input_upper is not None:
            upper = np.minimum(upper, np.asarray(problem.input_upper, dtype=float))
        if u_feedforward is not None:
            limit = np.asarray(problem.feedforward_change_limit, dtype=float)
            lower = np.maximum(lower, u_feedforward - limit)
            upper = np.minimum(upper, u_feedforward + limit)
        return lower, upper

    def _regrid_breaks(self, predicted: NDArray, u_next: NDArray, u_steps: NDArray,
                       du: NDArray, lp_predicted: NDArray) -> str:
        """What the re-gridded next reference (``predicted``, ``u_next``) breaks of what
        this update's LP kept, or '' (it keeps it all); ``u_steps`` is ``u^k`` (compared
        as the re-gridding moved it), ``du`` and ``lp_predicted`` the LP's step and
        prediction (``x^k + dx``).

        Checked: each input within the LP's largest change ``max |du|`` of ``u^k`` and
        inside the input bounds and the feedforward-change limit, and every region row on
        states other than positions (a terminal window, eq. 32) no further outside its
        window than the LP's own prediction ``x^k + dx`` (a soft row may be outside); to
        1e-9 (relative; the re-gridding keeps them by construction up to rounding, this
        guards its cases).
        Positions are not checked: the re-gridding moves them onto the normals by design,
        and the feedback holds the lap at the boxes.
        """
        tol = 1e-9
        base = u_steps if self._regrid_u_base is None else self._regrid_u_base
        change = np.abs(u_next - base) - np.max(np.abs(du), axis=0)
        worst = np.unravel_index(int(np.argmax(change)), change.shape)
        if change[worst] > tol * (1.0 + abs(u_steps[worst])):
            return (f"moved input {worst[1]} at step {worst[0]} by {change[worst]:.3g} more "
                    f"than the LP's largest change")
        lower, upper = self._regrid_base[1:3]
        for name, over in (("its lower bound", lower - u_next),
                           ("its upper bound", u_next - upper)):
            worst = np.unravel_index(int(np.argmax(over)), over.shape)
            if over[worst] > tol * (1.0 + abs(u_next[worst])):
                return (f"put input {worst[1]} at step {worst[0]} past {name} (input bound "
                        f"or feedforward-change limit) by {over[worst]:.3g}")
        positions = set(self.plant.position_indices)
        for con in self.problem.constraints:
            if not isinstance(con, RegionConstraint) or positions & set(con.states):
                continue
            q = int(round(con.s / self.settings.ds))
            for state, lo, hi in zip(con.states, con.lower, con.upper, strict=True):
                def outside(x, q=q, state=state, lo=lo, hi=hi):
                    return max(lo - x[q, state], x[q, state] - hi, 0.0)
                allowed = outside(lp_predicted)
                value = predicted[q, state]
                if outside(predicted) > allowed + tol * (1.0 + abs(value)):
                    return (f"put state {state} at s={con.s:.4f} at {value:.6g}, outside "
                            f"the {con.name or 'region'} [{lo:.6g}, {hi:.6g}] the LP kept")
        return ""
