"""How large a step each update may take: the fixed input-change limit, or a trust region.

The economic LP (eqs. 21-26) is linear, so it always moves the input as far as the
input-change limit ``|du| <= du_lim`` (eq. 26) and the constraints allow; the limit is the
only thing that keeps the step inside the region where the lifted model holds. The paper
fixes it. :class:`TrustRegion` changes it from lap to lap by how well the model predicted
the lap just flown:

* **ratio** ``rho = (J^k - J^{k-1}) / (P^{k-1} - J^{k-1})``: the improvement of the economic
  objective flown from lap k-1 to lap k over the improvement the update after lap k-1
  predicted (``J`` the objective of a lap's nodes, :meth:`FlexibleTimeILC.objective_value`;
  ``P`` the update's ``predicted_objective``; signs so that an improvement is positive for
  a maximised and a minimised objective alike). ``rho = 1``: the model held.
* **Why the step follows ``1 / (2 (1 - rho))``.** Along the LP's direction the objective
  flown after a step of length t is, to second order, ``a t - b t^2``, while the linear
  model predicts ``a t``: so ``rho = 1 - (b / a) t``. The most a lap can gain along that
  direction is at ``t* = a / (2 b) = t / (2 (1 - rho))``, where ``rho = 1/2``. The rule
  scales the limit by that factor, clipped to ``[shrink, grow]`` per lap: a model that holds
  (rho near 1) lets the limit grow, one that over-predicts (rho below 1/2) shrinks it, a lap
  that lost objective (rho < 0) shrinks it by the most.
* **Position.** A lap that ends up elsewhere than predicted (the largest distance over the
  path grid between its positions and the predicted ones above ``position_tolerance``) says
  the model does not hold either, whatever the objective did: the error of a linear model
  grows with the square of the step, so the limit is scaled by
  ``sqrt(position_tolerance / error)`` (clipped as above) when that is smaller.
* The limit stays within ``[scale_min, scale_max]`` times the problem's ``du_limit``.
* **A floor that adapts to the prediction** (``scale_floor``, ``floor_tolerance``; off by
  default). A fixed floor is what keeps the learning going near the optimum, where the
  ratio is lost in a model error of its own (docs/learning.md); but under disturbances it
  also keeps the step at that floor when the lap flown is far from its prediction. With
  ``scale_floor`` set, the floor after a lap whose positions missed the prediction by
  ``e`` is ``scale_floor * min(1, floor_tolerance / e)``, never below ``scale_min``: a
  model that predicted within the tolerance keeps the fixed floor, one that missed by ten
  times the tolerance lets the limit fall to a tenth of it (at most ``shrink`` per lap, as
  any change of the limit). Linear in ``1 / e``, not the position rule's square root: the
  floor answers the error the lap showed, whatever part of it the step caused. Measured on
  the AWE case under all moderate disturbances at once (docs/robustness.md) it made the
  worst waypoint pass worse, not better: a lap that a gust pushed out of a box needs a
  step to come back, and a limit of a tenth of a degree is not one.

A predicted improvement that is zero or below round-off gives no ratio (NaN): the limit
is then set by the position test alone.

**Shape of the region** (``TrustRegion.shape``). ``'box'``: the paper's ``|du| <= scale
du_limit`` at every step; the LP's solution sits on a corner of that box, so every step
moves by the full limit, also where the objective's gradient is nearly zero, and pays the
model's curvature there for almost no predicted gain. ``'proximal'``: the update solves the
QP ``max  g . du - (h / 2) |du / du_limit|^2`` under the same constraints and a fixed box
of ``scale_max du_limit`` (a proximal, or Levenberg-Marquardt, step). Without active
constraints its solution is ``du = g du_limit^2 / h``: each step moves in proportion to the
gain it buys. The weight is ``h = h_ref / scale``, ``h_ref = rms(g^1 du_limit)``
(:func:`proximal_reference_weight`) from the gradient ``g^1`` of the first update, so that
the first step has the Euclidean length of the paper's first step (every step at
``du_limit``); the scale (bounded below by ``scale_min`` only) then follows the same
ratio and position rules (along the QP's direction the step is proportional to
``1 / h``). :class:`FlexibleTimeILC` uses a proximal region as a box when the problem has
node rows (``node_rows_use_box``). Measured on the AWE case from lap 12
(benchmarks/proximal_probe.py, docs/learning.md): the best box step gained 4.72 in the
objective flown, the best proximal step 6.54.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from .errors import ConfigurationError

__all__ = ["STEP_RULES", "TrustRegion", "StepDecision", "StepController", "improvement_ratio",
           "proximal_reference_weight"]

STEP_RULES = ("fixed", "trust_region", "proximal")
SHAPES = ("box", "proximal")


def improvement_ratio(previous_objective: float, predicted_objective: float,
                      objective: float, sense: str = "maximize") -> float:
    """``rho``: the improvement flown over the improvement predicted (module docstring).

    Parameters
    ----------
    previous_objective : float
        ``J^{k-1}``, the objective of the lap the last update started from.
    predicted_objective : float
        ``P^{k-1}``, what that update predicted for the lap flown next.
    objective : float
        ``J^k``, the objective of the lap flown next.
    sense : {'maximize', 'minimize'}
        The objective's sense (:class:`LinearObjective`).

    Returns
    -------
    float
        NaN when the predicted improvement is not above round-off
        (``1e-12 (1 + |J^{k-1}|)``) or a value is not finite.
    """
    sign = 1.0 if sense == "maximize" else -1.0
    predicted = sign * (predicted_objective - previous_objective)
    flown = sign * (objective - previous_objective)
    if not (math.isfinite(predicted) and math.isfinite(flown)):
        return math.nan
    if predicted <= 1e-12 * (1.0 + abs(previous_objective)):
        return math.nan
    return flown / predicted


def proximal_reference_weight(gradient: NDArray[np.float64], du_limit) -> float:
    """``h_ref = rms(g du_limit)``: the proximal weight (on ``|du / du_limit|^2 / 2``) whose
    step has the Euclidean length of a step of ``du_limit`` at every path step.

    In the scaled input change ``z = du / du_limit`` (per input) the proximal QP is
    ``max (g du_limit) . z - (h / 2) |z|^2``, without constraints ``z = g du_limit / h``;
    at ``h = rms(g du_limit)`` its length is ``sqrt(N m)``, that of ``|z| = 1`` at every
    step (module docstring).

    Parameters
    ----------
    gradient : ndarray, shape (N, m)
        ``g``, the objective's change per unit ``du_j`` (a maximised objective's sign).
    du_limit : float or array_like, shape (m,)
        The problem's input-change limit (eq. 26), per input.

    Returns
    -------
    float
        NaN when the gradient is zero or not finite, or a limit is not positive and finite.
    """
    g = np.asarray(gradient, dtype=float)
    lim = np.broadcast_to(np.asarray(du_limit, dtype=float), g.shape[-1:])
    if not (np.isfinite(g).all() and np.isfinite(lim).all() and np.all(lim > 0)):
        return math.nan
    value = float(np.sqrt(np.mean((g * lim) ** 2)))
    return value if value > 0 else math.nan


@dataclass(frozen=True)
class TrustRegion:
    """A trust region on the input-change limit (module docstring).

    The limit of each update is ``scale * du_limit`` (the problem's, eq. 26); ``scale``
    starts at ``scale_initial`` and changes after every lap.

    Parameters
    ----------
    scale_min, scale_max : float
        Bounds on the scale (``0 < scale_min <= scale_initial <= scale_max``; default 1
        and 8, the AWE config's ``step_du_min_deg`` and ``step_du_max_deg`` over its 1 deg
        limit).
    scale_initial : float
        Scale of the first update (1: the problem's ``du_limit``).
    grow : float
        Largest factor by which the scale grows in one lap (> 1).
    shrink : float
        Smallest factor by which it shrinks in one lap (in (0, 1)).
    position_tolerance : float
        Largest distance (the plant's position units) between a lap's positions on the
        path grid and the ones predicted for it before the limit shrinks (default 0.05,
        the AWE config's ``step_position_tol_m`` in m); ``inf`` for none.
    shape : {'box', 'proximal'}
        'box' (default): the limit ``|du| <= scale du_limit`` at every step. 'proximal':
        the QP with the weight ``h_ref / scale`` on ``|du / du_limit|^2 / 2`` and the box
        ``|du| <= scale_max du_limit`` (module docstring).
    scale_floor : float or None
        None (default): the floor is ``scale_min`` on every lap. A number
        (``scale_min <= scale_floor <= scale_initial``): the floor after a lap flown within
        ``floor_tolerance`` of its prediction; after one that missed it by ``e`` the floor
        is ``scale_floor * floor_tolerance / e``, never below ``scale_min`` (:meth:`floor`).
    floor_tolerance : float
        Position error (the plant's position units) up to which the floor stays
        ``scale_floor``; needed (finite, positive) with ``scale_floor``.
    """

    # the defaults are the AWE config's (AWEParameters takes them from here): a floor of
    # 0.25 and a cap of 16 (the old defaults) let the EAR fall and broke a box there, and
    # grew a car's limit to 16 by lap 6, where its update failed (docs/learning.md)
    scale_min: float = 1.0
    scale_max: float = 8.0
    scale_initial: float = 1.0
    grow: float = 2.0
    shrink: float = 0.25
    position_tolerance: float = 0.05
    shape: str = "box"
    scale_floor: float | None = None
    floor_tolerance: float = math.inf

    def __post_init__(self) -> None:
        for name in ("scale_min", "scale_max", "scale_initial", "grow", "shrink"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                raise ConfigurationError(f"{name} must be a positive finite number, "
                                         f"got {value!r}")
        if not self.scale_min <= self.scale_initial <= self.scale_max:
            raise ConfigurationError(
                f"the trust region needs scale_min <= scale_initial <= scale_max, got "
                f"{self.scale_min:g}, {self.scale_initial:g}, {self.scale_max:g}")
        if not self.grow > 1.0:
            raise ConfigurationError(f"grow must be above 1 (the factor by which the limit "
                                     f"may grow in a lap), got {self.grow:g}")
        if not self.shrink < 1.0:
            raise ConfigurationError(f"shrink must be in (0, 1) (the factor by which the "
                                     f"limit may shrink in a lap), got {self.shrink:g}")
        tol = self.position_tolerance
        if not (isinstance(tol, int | float) and not math.isnan(tol) and tol > 0):
            raise ConfigurationError(f"position_tolerance must be positive (inf for none), "
                                     f"got {tol!r}")
        if self.shape not in SHAPES:
            raise ConfigurationError(f"the trust region's shape must be one of {SHAPES}, "
                                     f"got {self.shape!r}")
        if self.scale_floor is not None:
            floor, tol = self.scale_floor, self.floor_tolerance
            if not (isinstance(floor, int | float) and math.isfinite(floor) and floor > 0):
                raise ConfigurationError(f"scale_floor must be a positive finite number "
                                         f"(None for the fixed floor scale_min), got {floor!r}")
            if not self.scale_min <= floor <= self.scale_initial:
                raise ConfigurationError(
                    f"the adaptive floor needs scale_min <= scale_floor <= scale_initial, got "
                    f"{self.scale_min:g}, {floor:g}, {self.scale_initial:g}")
            if not (isinstance(tol, int | float) and math.isfinite(tol) and tol > 0):
                raise ConfigurationError(f"floor_tolerance must be a positive finite distance "
                                         f"with scale_floor, got {tol!r}")

    def floor(self, position_error: float) -> float:
        """The lowest scale after a lap with this position error (module docstring).

        Parameters
        ----------
        position_error : float
            Largest distance between the lap's and the predicted positions (NaN: none).

        Returns
        -------
        float
            ``scale_min`` without ``scale_floor``; else ``scale_floor`` where the error is
            within ``floor_tolerance`` (or unknown), ``max(scale_min, scale_floor *
            floor_tolerance / position_error)`` where it is above.
        """
        if self.scale_floor is None:
            return self.scale_min
        if not position_error > self.floor_tolerance:  # NaN: nothing measured
            return self.scale_floor
        return max(self.scale_min, self.scale_floor * self.floor_tolerance / position_error)

    def factor(self, ratio: float, position_error: float) -> float:
        """The factor by which the scale changes after a lap with these diagnostics.

        Parameters
        ----------
        ratio : float
            ``rho`` of the lap (NaN: none).
        position_error : float
            Largest distance between the lap's and the predicted positions (NaN: none).

        Returns
        -------
        float
            ``1 / (2 (1 - rho))`` (``grow`` for rho >= 1), the smaller
            ``sqrt(position_tolerance / position_error)`` where the error is above the
            tolerance, clipped to ``[shrink, grow]``; 1 when neither is known.
        """
        factor = 1.0
        if not math.isnan(ratio):
            factor = self.grow if ratio >= 1.0 else 1.0 / (2.0 * (1.0 - ratio))
        if position_error > self.position_tolerance:  # NaN compares False
            factor = min(factor, math.sqrt(self.position_tolerance / position_error))
        return min(max(factor, self.shrink), self.grow)

    def next_scale(self, scale: float, ratio: float, position_error: float) -> float:
        """The scale of the next update.

        Parameters
        ----------
        scale : float
            The scale of the update that produced the lap.
        ratio, position_error : float
            As for :meth:`factor`.

        Returns
        -------
        float
            ``scale * factor``, within ``[floor(position_error), scale_max]``
            (``[floor, inf)`` for the shape 'proximal', whose box is ``scale_max du_limit``
            whatever the scale); the floor is ``scale_min`` without ``scale_floor``.
        """
        # a proximal region's scale sets its weight, not the box (its cap is scale_max):
        # only the ratio and position rules bound it above
        upper = self.scale_max if self.shape == "box" else math.inf
        return min(max(scale * self.factor(ratio, position_error), self.floor(position_error)),
                   upper)


@dataclass(frozen=True)
class StepDecision:
    """The step of one update.

    Attributes
    ----------
    scale : float
        The input-change limit of the update over the problem's ``du_limit``.
    ratio : float
        ``rho`` of the lap the update starts from (NaN for the first lap, or when the
        previous update predicted no improvement).
    position_error : float
        Largest distance on the path grid between that lap's positions and the ones
        predicted for it (NaN for the first lap).
    """

    scale: float
    ratio: float
    position_error: float


class StepController:
    """The state of a step rule between updates (held by :class:`FlexibleTimeILC`).

    Parameters
    ----------
    rule : TrustRegion or None
        None for the paper's fixed limit (the scale stays 1; the ratio is still measured).
    sense : {'maximize', 'minimize'}
        The objective's sense.
    position_indices : sequence of int
        The position states (for the position error).
    """

    def __init__(self, rule: TrustRegion | None, sense: str, position_indices):
        self.rule, self.sense = rule, sense
        self.position_indices = list(position_indices)
        self.scale = 1.0 if rule is None else rule.scale_initial
        # h_ref of a proximal region, from the first update's gradient (None: not yet)
        self.reference_weight: float | None = None
        # what the last update predicted: (its nominal objective, the predicted objective,
        # the predicted positions on the grid); None before the first update or after one
        # that failed (the next lap then repeats a feedforward nothing predicted)
        self.last: tuple[float, float, NDArray[np.float64]] | None = None

    def decide(self, objective: float, state_nodes: NDArray[np.float64]) -> StepDecision:
        """Measure the lap against the last prediction and set the scale of this update.

        Parameters
        ----------
        objective : float
            ``J^k`` of the lap.
        state_nodes : ndarray, shape (N+1, n)
            The lap on the path grid.

        Returns
        -------
        StepDecision
        """
        ratio = error = math.nan
        if self.last is not None:
            previous, predicted, positions = self.last
            ratio = improvement_ratio(previous, predicted, objective, self.sense)
            error = float(np.max(np.linalg.norm(
                state_nodes[:, self.position_indices] - positions, axis=1)))
            if self.rule is not None:
                self.scale = self.rule.next_scale(self.scale, ratio, error)
        return StepDecision(self.scale, ratio, error)

    @property
    def proximal(self) -> bool:
        """Whether the rule is a trust region of shape 'proximal'."""
        return self.rule is not None and self.rule.shape == "proximal"

    def proximal_weight(self, gradient, du_limit) -> NDArray[np.float64] | None:
        """The weight of this update's proximal term, per input (``EconomicLP.solve``'s
        ``du_weight``): ``(h_ref / scale) / du_limit^2``.

        Parameters
        ----------
        gradient : callable
            Returns ``g``, shape (N, m), the objective's change per unit ``du``; called
            only while ``h_ref`` is unknown (the first update, or after a zero gradient).
        du_limit : array_like, shape (m,)
            The problem's input-change limit (eq. 26).

        Returns
        -------
        ndarray, shape (m,), or None
            None for a box region, or while the gradient has been zero (the update then
            takes the box step ``scale du_limit``).
        """
        if not self.proximal:
            return None
        lim = np.asarray(du_limit, dtype=float)
        if self.reference_weight is None:
            h_ref = proximal_reference_weight(gradient(), lim)
            if math.isnan(h_ref):
                return None
            self.reference_weight = h_ref
        return np.broadcast_to(self.reference_weight / self.scale / lim ** 2,
                               lim.shape[-1:] or (1,)).copy()

    def record(self, nominal_objective: float, predicted_objective: float,
               state_predicted: NDArray[np.float64] | None) -> None:
        """Remember an update's prediction (``state_predicted`` None: the update failed).

        Parameters
        ----------
        nominal_objective, predicted_objective : float
            The update's ``J^k`` and ``P^k``.
        state_predicted : ndarray, shape (N+1, n), or None
            Its predicted next lap on the grid.
        """
        if state_predicted is None:
            self.last = None
            return
        self.last = (float(nominal_objective), float(predicted_objective),
                     np.array(state_predicted[:, self.position_indices]))
