"""Objectives that are linearised about every lap: the lap time and time averages.

The paper's objective (eq. 29) is linear in the state: a fixed ``Psi_x`` sums ``dv``. A
quantity of the lap *in time* is not: in the path domain the time is

    T = int_0^1 ds / sigma(x(s), u(s); s),      sigma = ds/dt of eq. (6)
      = (C f(x, u) . p'(s)) / (|p'(s)|^2 - (C x - p(s)) . p''(s)),

a nonlinear functional of the states (and inputs) on the path grid. A :class:`LapObjective`
gives, for each lap, its value and its exact gradient on the grid (``Psi_x``, ``Psi_u``):
the LP then improves the first-order change ``Psi_x dx + Psi_u du``, and the weights change
every lap.

**Discretisation.** On the grid ``s_q = q ds`` (states at the nodes, the input of step q
held over ``[s_q, s_{q+1})``) each integral is the trapezoid over each step, the step's
input at both of its ends:

    T = sum_q ds/2 (w(x_q, u_q; s_q) + w(x_{q+1}, u_q; s_{q+1})),   w = 1 / sigma.

The weights are the exact derivatives of this sum (tests: central differences).

**Time averages.** ``(1/T) int h(x, u) dt = I_h / T`` with ``I_h = int h / sigma ds``; its
change is ``(dI_h - J dT) / T`` (J the average), the ratio of two path integrals linearised.
The AWE case's EAR (eq. 34) is the time average of the power augmentation ratio.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from .errors import ConfigurationError
from .path_dynamics import check_path_speed
from .paths import Path
from .plant import Plant

__all__ = ["LapObjective", "ObjectiveLinearization", "LapTimeObjective",
           "TimeAverageObjective"]

_SENSES = ("maximize", "minimize")


@dataclass(frozen=True)
class ObjectiveLinearization:
    """An objective's value on a lap and its gradient on the path grid.

    Attributes
    ----------
    value : float
        The objective of the lap (e.g. its time in s).
    state_weights : ndarray, shape (N+1, n)
        ``Psi_x``: the derivative with respect to the state at each node.
    input_weights : ndarray, shape (N, m)
        ``Psi_u``: the derivative with respect to the input of each path step.
    """

    value: float
    state_weights: NDArray[np.float64]
    input_weights: NDArray[np.float64]


class LapObjective:
    """Base of the objectives that are linearised about each lap (module docstring).

    A subclass implements :meth:`linearize`; :class:`~flexilc.core.FlexibleTimeILC` calls it
    in every update and hands the weights to :meth:`EconomicLP.solve`.

    Parameters
    ----------
    sense : {'maximize', 'minimize'}
        Whether the LP raises or lowers the objective.
    """

    def __init__(self, sense: str) -> None:
        if sense not in _SENSES:
            raise ConfigurationError(f"objective sense must be 'maximize' or 'minimize', "
                                     f"got {sense!r}")
        self.sense = sense

    def weights(self, n_steps: int, n_states: int, n_inputs: int
                ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Zero weights of the right shapes (the real ones come from :meth:`linearize`).

        Parameters
        ----------
        n_steps, n_states, n_inputs : int
            N, n and m.

        Returns
        -------
        state_weights : ndarray, shape (N+1, n)
        input_weights : ndarray, shape (N, m)
        """
        return np.zeros((n_steps + 1, n_states)), np.zeros((n_steps, n_inputs))

    def linearize(self, plant: Plant, path: Path, s_nodes: NDArray, state_nodes: NDArray,
                  input_steps: NDArray) -> ObjectiveLinearization:
        """The objective's value on the lap and its gradient.

        Parameters
        ----------
        plant : Plant
            The time-domain model ``f``.
        path : Path
            The reference path the lap was flown on (defines s).
        s_nodes : ndarray, shape (N+1,)
            The path grid.
        state_nodes : ndarray, shape (N+1, n)
            The lap's states at the nodes.
        input_steps : ndarray, shape (N, m)
            The lap's applied inputs on the path steps.

        Returns
        -------
        ObjectiveLinearization
        """
        raise NotImplementedError


def _inverse_rate(plant: Plant, path: Path, x: NDArray, u: NDArray, s: NDArray):
    """``w = 1 / sigma`` (eq. 6) and its derivatives with respect to x and u, vectorised."""
    idx = list(plant.position_indices)
    f = np.asarray(plant.dynamics(x, u), dtype=float)
    dfdx, dfdu = plant.evaluate_jacobians(x, u)
    p, t, k = path.evaluate_all(s)
    a = np.sum(f[:, idx] * t, axis=1)  # r_dot . p'
    den = np.sum(t * t, axis=1) - np.sum((x[:, idx] - p) * k, axis=1)
    sigma = a / den
    check_path_speed(sigma, s, "lap objective")
    # d sigma = (t^T C df) / den + a / den^2 (k^T C dx)
    dsig_dx = np.einsum("qe,qej->qj", t, dfdx[:, idx, :]) / den[:, None]
    dsig_dx[:, idx] += (a / den**2)[:, None] * k
    dsig_du = np.einsum("qe,qej->qj", t, dfdu[:, idx, :]) / den[:, None]
    w = 1.0 / sigma
    return w, -(w**2)[:, None] * dsig_dx, -(w**2)[:, None] * dsig_du


def _trapezoid(plant, path, s_nodes, x, u, integrand=None):
    """``T = sum_q ds/2 (w_q^start + w_q^end)`` and, with an integrand h, ``I_h`` (the same
    with ``h w``), each with its gradient: ``[(value, d/dx (N+1, n), d/du (N, m)), ...]``."""
    x = np.asarray(x, dtype=float)
    u = np.asarray(u, dtype=float)
    s = np.asarray(s_nodes, dtype=float)
    half = 0.5 * np.diff(s)
    sums = [[0.0, np.zeros_like(x), np.zeros_like(u)] for _ in range(1 + (integrand is not None))]
    for rows, nodes in ((slice(0, -1), s[:-1]), (slice(1, None), s[1:])):
        w, wx, wu = _inverse_rate(plant, path, x[rows], u, nodes)
        terms = [(w, wx, wu)]
        if integrand is not None:
            h, hx, hu = integrand(x[rows], u)
            terms.append((h * w, hx * w[:, None] + h[:, None] * wx,
                          hu * w[:, None] + h[:, None] * wu))
        for total, (g, g_x, g_u) in zip(sums, terms, strict=True):
            total[0] += float(np.sum(half * g))
            total[1][rows] += half[:, None] * g_x
            total[2] += half[:, None] * g_u
    return [tuple(t) for t in sums]


class LapTimeObjective(LapObjective):
    """The lap time ``T = int_0^1 ds / (ds/dt)``, linearised exactly on the grid (module
    docstring); minimised by default.

    Parameters
    ----------
    sense : {'minimize', 'maximize'}
        'minimize' (default): the fastest lap.
    """

    def __init__(self, sense: str = "minimize") -> None:
        super().__init__(sense)

    def linearize(self, plant: Plant, path: Path, s_nodes: NDArray, state_nodes: NDArray,
                  input_steps: NDArray) -> ObjectiveLinearization:
        """The lap time (s) of the lap on the grid and its gradient.

        Parameters
        ----------
        plant : Plant
            The time-domain model ``f``.
        path : Path
            The reference path the lap was flown on.
        s_nodes : ndarray, shape (N+1,)
            The path grid.
        state_nodes : ndarray, shape (N+1, n)
            States at the nodes.
        input_steps : ndarray, shape (N, m)
            Applied inputs on the steps.

        Returns
        -------
        ObjectiveLinearization

        Raises
        ------
        PathSpeedError
            Where ds/dt is not positive (the lap's time is undefined).
        """
        value, gx, gu = _trapezoid(plant, path, s_nodes, state_nodes, input_steps)[0]
        return ObjectiveLinearization(value, gx, gu)


Integrand = Callable[[NDArray, NDArray], tuple[NDArray, NDArray, NDArray]]


class TimeAverageObjective(LapObjective):
    """The time average ``(1/T) int h(x, u) dt`` over the lap, the ratio of two path
    integrals linearised (module docstring); maximised by default.

    Parameters
    ----------
    integrand : callable
        ``h(x, u) -> (h, dh/dx, dh/du)`` for states of shape (K, n) and inputs (K, m):
        values (K,), gradients (K, n) and (K, m). The AWE case's EAR uses the power
        augmentation ratio of the speed (:func:`flexilc.cases.awe.ear_objective`).
    sense : {'maximize', 'minimize'}
    """

    def __init__(self, integrand: Integrand, sense: str = "maximize") -> None:
        if not callable(integrand):
            raise ConfigurationError(f"the integrand of a time average must be a callable "
                                     f"h(x, u) -> (h, dh/dx, dh/du), got {integrand!r}")
        super().__init__(sense)
        self.integrand = integrand

    def linearize(self, plant: Plant, path: Path, s_nodes: NDArray, state_nodes: NDArray,
                  input_steps: NDArray) -> ObjectiveLinearization:
        """The lap's time average of h and its gradient.

        Parameters
        ----------
        plant : Plant
            The time-domain model ``f``.
        path : Path
            The reference path the lap was flown on.
        s_nodes : ndarray, shape (N+1,)
            The path grid.
        state_nodes : ndarray, shape (N+1, n)
            States at the nodes.
        input_steps : ndarray, shape (N, m)
            Applied inputs on the steps.

        Returns
        -------
        ObjectiveLinearization
        """
        (time, tx, tu), (total, hx, hu) = _trapezoid(plant, path, s_nodes, state_nodes,
                                                     input_steps, self.integrand)
        average = total / time
        return ObjectiveLinearization(average, (hx - average * tx) / time,
                                      (hu - average * tu) / time)
