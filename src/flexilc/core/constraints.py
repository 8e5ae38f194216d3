"""Constraints on every node of the lap: linear rows on states and inputs, and a corridor.

Both are rows of the economic LP (:class:`~flexilc.core.EconomicLP`) on the *predicted
absolute* lap ``x^k + dx``, ``u^k + du``, at every grid node ``s_q = q ds`` in a range of s:

* :class:`NodeConstraint`: ``lower <= a . x_q + b . u_q <= upper``. With input coefficients
  the row pairs step q's input (held over ``[s_q, s_{q+1})``) with the state at the step's
  start, ``q = 0..N-1``; without, it bounds the state at the nodes ``q = 1..N`` (node 0 is
  the start state, which no input changes). For a plant ``psi' = (u - psi) / tau``, the
  turn rate ``|u - psi| / tau <= omega`` is ``a = -e_psi / tau, b = 1 / tau`` in
  ``[-omega, omega]``: over a step with a constant input the rate decays from its value at
  the step's start, so that is where it is largest. At step 0 the state is the start state,
  which no input changes: a row there that ``du_0`` cannot reach (in continuous operation
  the last lap's end can leave one) asks for the nearest value it can reach instead.

  ``input_at='flown'`` puts the rows on the input *as the lap flies it* instead: the
  feedforward lookup (:class:`~flexilc.core.Feedforward`, values at the step middles
  ``(q + 1/2) ds``, clamped at the ends) on the predicted path, where the feedback is zero.
  With 'linear' interpolation a row at every node q = 0..N on ``x_q`` and ``u_ff(s_q) =
  (u_{q-1} + u_q) / 2`` (``u_0`` at node 0 and ``u_{N-1}`` at node N: the lookup clamps,
  so no input wraps around a lap, in either operation), and one at every step middle on
  ``u_q`` and ``(x_q + x_{q+1}) / 2``. Between those points the input is linear in s and the
  state smooth, so ``a . x + b . u_ff`` has its extremes there to second order in ds. With
  'zoh' the input of step q is held over it: rows at both ends, ``(x_q, u_q)`` and
  ``(x_{q+1}, u_q)``. For the lag ``psi' = (u - psi) / tau`` the held row at the step's start
  is the rate's maximum over the step, but a linearly interpolated lap is not flown with
  it: there the set-point at the step middle is ``u_q`` and at the node the mean of two steps,
  and the held row caps a rate the lap never commands (its average over a step is ~75 % of
  the cap at ``tau = 0.1 s`` and steps of 0.05-0.07 s).
* :class:`Corridor`: the signed distance of the predicted position from a fixed (nominal)
  path within ``+-half_width``, linearised about the lap: the offset along the nominal
  normal at the nominal foot point ``phi_q`` of the lap's node (eq. 4, tracked node by node),
  ``|n(phi_q) . (r_q + dr_q - p(phi_q))| <= d``. Its gradient in ``r`` is exactly
  ``n(phi_q)``, so the row is the distance to first order; ``phi_q`` and ``n`` are
  recomputed every lap. Planar paths only (a tube around a 3-D path is not linear).

* :class:`InputRateConstraint`: the input's rate along the lap, ``|u_{q+1,i} - u_{q,i}|
  <= max_rate * dt_q`` on the updated applied input ``u^k + du`` for q = 0..N-2, where
  ``dt_q = t(s_{q+3/2}) - t(s_{q+1/2})`` is the time the lap flown (the one the update
  learns from) spent between the two step middles, its logged time interpolated linearly
  in s there. The rows hold inputs alone (no state), so they are O(1) nonzeros each in
  either formulation; their bounds change every lap with the lap's times. A step pair the
  lap flown already moved faster keeps that rate as its bound (never faster), so that
  ``du = 0`` always meets the rows and they never make the LP infeasible. An actuator
  that rate-limits its set-point then can follow the learned input (a lap flown near the
  predicted one spends nearly the same time between the step middles).

Per-node rows make the condensed LP (rows in ``du`` through the lifted G) dense and
lower-triangular, O(N^2); with them the LP keeps the states as variables and the
discretised dynamics as equality rows (O(N) nonzeros, see :mod:`flexilc.core.economic_lp`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .errors import ConfigurationError
from .paths import Path
from .projection import track_path_positions

__all__ = ["NodeConstraint", "Corridor", "InputRateConstraint"]

_S_TOL = 1e-12  # a node at the end of s_range counts as inside
INPUT_PLACEMENTS = ("step", "flown")  # NodeConstraint.input_at
_INTERPOLATIONS = ("linear", "zoh")  # Feedforward's (reference.FEEDFORWARD_INTERPOLATIONS)


class NodeRows(NamedTuple):
    """Where each row of a node constraint sits on the grid: its value is
    ``a . (w x_{xq} + (1 - w) x_{xq2}) + b . (v u_{uq} + (1 - v) u_{uq2})``.

    The second node and step are distinct from the first (a neighbour with weight 0 where a
    row has one), so that a row never names one LP column twice.

    Attributes
    ----------
    s : ndarray, shape (K,)
        Path position of each row (its label and what ``s_range`` selects by).
    x_node, x_node2 : ndarray of int, shape (K,)
        The two state nodes, 0..N.
    x_weight : ndarray, shape (K,)
        ``w``, the weight on ``x_node``.
    u_step, u_step2 : ndarray of int, shape (K,)
        The two input steps, 0..N-1.
    u_weight : ndarray, shape (K,)
        ``v``, the weight on ``u_step``.
    labels : list of str
        ``'s=<s>'`` per row, with ``' mid'`` at a step middle and ``' end'`` at a held
        step's end.
    """

    s: NDArray[np.float64]
    x_node: NDArray[np.intp]
    x_node2: NDArray[np.intp]
    x_weight: NDArray[np.float64]
    u_step: NDArray[np.intp]
    u_step2: NDArray[np.intp]
    u_weight: NDArray[np.float64]
    labels: list[str]


def node_rows(n_steps: int, x_node, x_weight, x_node2, u_step, u_weight, u_step2, s,
              tags) -> NodeRows:
    """:class:`NodeRows` from the rows' nodes and weights; a second node or step of weight 0
    is replaced by a neighbour of the first (distinct columns).

    Parameters
    ----------
    n_steps : int
        N.
    x_node, x_weight, x_node2, u_step, u_weight, u_step2, s : array_like, shape (K,)
        As :class:`NodeRows` (``x_node2`` / ``u_step2`` only read where the weight is
        below 1).
    tags : sequence of str
        Suffix of each row's label (``''``, ``' mid'``, ``' end'``).

    Returns
    -------
    NodeRows
    """
    N = n_steps
    xq = np.asarray(x_node, dtype=np.intp)
    uq = np.asarray(u_step, dtype=np.intp)
    w = np.asarray(x_weight, dtype=float)
    v = np.asarray(u_weight, dtype=float)
    xq2 = np.where(w < 1.0, np.asarray(x_node2, dtype=np.intp), np.where(xq < N, xq + 1, xq - 1))
    uq2 = np.where(v < 1.0, np.asarray(u_step2, dtype=np.intp),
                   np.where(uq < N - 1, uq + 1, uq - 1))
    s = np.asarray(s, dtype=float)
    return NodeRows(s, xq, xq2.astype(np.intp), w, uq, uq2.astype(np.intp), v,
                    [f"s={si:.4f}{t}" for si, t in zip(s, tags, strict=True)])


def _check_range(s_range, name: str) -> tuple[float, float]:
    try:
        lo, hi = (float(v) for v in s_range)
    except (TypeError, ValueError):
        raise ConfigurationError(f"{name}: s_range must be two path positions (start, end), "
                                 f"got {s_range!r}") from None
    if not (math.isfinite(lo) and math.isfinite(hi) and 0.0 <= lo < hi <= 1.0):
        raise ConfigurationError(f"{name}: s_range must satisfy 0 <= start < end <= 1, got "
                                 f"({lo:g}, {hi:g})")
    return lo, hi


def _nodes_in(s_range: tuple[float, float], n_steps: int, first: int, last: int,
              name: str) -> NDArray[np.intp]:
    q = np.arange(first, last + 1)
    s = q / n_steps
    q = q[(s >= s_range[0] - _S_TOL) & (s <= s_range[1] + _S_TOL)]
    if q.size == 0:
        raise ConfigurationError(f"{name}: no grid node of the N={n_steps} grid lies in "
                                 f"s_range {s_range}")
    return q.astype(np.intp)


@dataclass(frozen=True)
class NodeConstraint:
    """``lower <= state_coef . x_q + input_coef . u_q <= upper`` at every node in ``s_range``.

    On the predicted absolute lap ``x^k + dx`` and ``u^k + du`` (module docstring for which
    nodes: with input coefficients the steps q = 0..N-1 and the state at each step's start;
    without, the nodes q = 1..N).

    Parameters
    ----------
    state_coef : array_like, shape (n,)
        Coefficients ``a`` on the state.
    input_coef : array_like, shape (m,), optional
        Coefficients ``b`` on the input of the step; None for a row on the state alone.
    lower, upper : float
        Bounds (+-inf for one-sided).
    s_range : (float, float)
        The path positions ``[start, end]`` whose nodes carry the row, ``0 <= start < end
        <= 1`` (default the whole lap).
    name : str
        Label of the rows (``'<name> s=<s_q>'`` in :attr:`LPResult.row_names`).
    input_at : {'step', 'flown'}
        'step' (default): step q's input held, with the state at the step's start. 'flown':
        the input as the feedforward lookup flies it (module docstring: with linear
        interpolation, rows at every node and every step middle). No effect without input
        coefficients.

    Raises
    ------
    ConfigurationError
        NaN coefficients or bounds, ``lower > upper``, all coefficients zero, a bad
        ``s_range``, or an ``input_at`` not in ``INPUT_PLACEMENTS``.
    """

    state_coef: ArrayLike
    input_coef: ArrayLike | None = None
    lower: float = -math.inf
    upper: float = math.inf
    s_range: tuple[float, float] = (0.0, 1.0)
    name: str = "node constraint"
    input_at: str = "step"

    def __post_init__(self) -> None:
        label = repr(self.name)
        if self.input_at not in INPUT_PLACEMENTS:
            raise ConfigurationError(f"node constraint {label}: input_at must be one of "
                                     f"{INPUT_PLACEMENTS}, got {self.input_at!r}")
        a = np.atleast_1d(np.asarray(self.state_coef, dtype=float))
        b = None if self.input_coef is None else np.atleast_1d(
            np.asarray(self.input_coef, dtype=float))
        if a.ndim != 1 or (b is not None and b.ndim != 1):
            raise ConfigurationError(f"node constraint {label}: coefficients must be vectors")
        if not np.isfinite(a).all() or (b is not None and not np.isfinite(b).all()):
            raise ConfigurationError(f"node constraint {label}: a coefficient is NaN or inf")
        if math.isnan(self.lower) or math.isnan(self.upper):
            raise ConfigurationError(f"node constraint {label}: a bound is NaN (use +-inf for "
                                     f"none)")
        if self.lower > self.upper:
            raise ConfigurationError(f"node constraint {label}: lower {self.lower:g} > upper "
                                     f"{self.upper:g}")
        if not a.any() and (b is None or not b.any()):
            raise ConfigurationError(f"node constraint {label}: no coefficient is nonzero")
        object.__setattr__(self, "state_coef", tuple(a))
        object.__setattr__(self, "input_coef", None if b is None or not b.any() else tuple(b))
        object.__setattr__(self, "s_range", _check_range(self.s_range,
                                                         f"node constraint {label}"))

    def nodes(self, n_steps: int) -> NDArray[np.intp]:
        """Grid indices q of the rows.

        Parameters
        ----------
        n_steps : int
            N.

        Returns
        -------
        ndarray of int
            Steps 0..N-1 in ``s_range`` with input coefficients, nodes 1..N without (the
            rows of ``input_at='step'``; :meth:`rows` gives every placement's).
        """
        first, last = (0, n_steps - 1) if self.input_coef is not None else (1, n_steps)
        return _nodes_in(self.s_range, n_steps, first, last, f"node constraint {self.name!r}")

    def rows(self, n_steps: int, interpolation: str = "linear") -> NodeRows:
        """Where the rows sit on the grid (module docstring), in the order of s.

        Parameters
        ----------
        n_steps : int
            N.
        interpolation : {'linear', 'zoh'}
            How the feedforward is interpolated between step middles (ILCSettings
            ``feedforward_interpolation``); read only with ``input_at='flown'``.

        Returns
        -------
        NodeRows

        Raises
        ------
        ConfigurationError
            An unknown ``interpolation``, or no row in ``s_range``.
        """
        if interpolation not in _INTERPOLATIONS:
            raise ConfigurationError(f"node constraint {self.name!r}: feedforward_interpolation "
                                     f"must be one of {_INTERPOLATIONS}, got {interpolation!r}")
        N = n_steps
        label = f"node constraint {self.name!r}"
        if self.input_coef is None or self.input_at == "step":
            q = self.nodes(N)
            one = np.ones(q.size)
            return node_rows(N, q, one, q, np.minimum(q, N - 1), one, q, q / N, [""] * q.size)
        if interpolation == "zoh":  # both ends of each held step, in the order of s
            q = np.repeat(np.arange(N), 2)
            end = np.tile([0, 1], N)
            xq, s, tags = q + end, (q + end) / N, ["", " end"] * N
            keep = self._inside(s, label)
            one = np.ones(int(keep.sum()))
            return node_rows(N, xq[keep], one, xq[keep], q[keep], one, q[keep], s[keep],
                             [t for t, k in zip(tags, keep, strict=True) if k])
        # linear: node 0, middle 0, node 1, ..., middle N-1, node N
        j = np.arange(2 * N + 1)
        q, mid = j // 2, (j % 2).astype(bool)
        s = (q + 0.5 * mid) / N
        x_weight = np.where(mid, 0.5, 1.0)
        inner = ~mid & (q > 0) & (q < N)  # a node between two steps: their mean
        u_step = np.where(mid, q, np.where(inner, q - 1, np.minimum(q, N - 1)))
        u_weight = np.where(inner, 0.5, 1.0)
        keep = self._inside(s, label)
        tags = np.where(mid, " mid", "")
        return node_rows(N, q[keep], x_weight[keep], q[keep] + 1, u_step[keep],
                         u_weight[keep], q[keep], s[keep], list(tags[keep]))

    def _inside(self, s, label: str) -> NDArray[np.bool_]:
        keep = (s >= self.s_range[0] - _S_TOL) & (s <= self.s_range[1] + _S_TOL)
        if not keep.any():
            raise ConfigurationError(f"{label}: no row of the grid lies in s_range "
                                     f"{self.s_range}")
        return keep


@dataclass(frozen=True)
class Corridor:
    """The predicted position within ``+-half_width`` of ``path`` along its normal.

    Linearised about each lap at the nominal foot points of its nodes (module docstring),
    at the nodes q = 1..N in ``s_range``.

    Parameters
    ----------
    path : Path
        The fixed path the corridor runs along (the nominal one), planar.
    half_width : float
        ``d`` (the unit of the positions), positive and finite.
    position_indices : sequence of int
        The two state indices of the position (:attr:`Plant.position_indices`).
    s_range : (float, float)
        The path positions ``[start, end]`` it applies over (default the whole lap).
    name : str
        Label of the rows.

    Raises
    ------
    ConfigurationError
        A half-width that is not positive and finite, a path that is not planar, not two
        position indices, or a bad ``s_range``.
    """

    path: Path
    half_width: float
    position_indices: Sequence[int]
    s_range: tuple[float, float] = (0.0, 1.0)
    name: str = "corridor"

    def __post_init__(self) -> None:
        if not (math.isfinite(self.half_width) and self.half_width > 0):
            raise ConfigurationError(f"corridor {self.name!r}: half_width must be positive and "
                                     f"finite, got {self.half_width!r}")
        if self.path.dim != 2:
            raise ConfigurationError(f"corridor {self.name!r}: needs a planar path (a normal "
                                     f"offset), got a {self.path.dim}-D path; bound other "
                                     f"directions with NodeConstraint rows")
        if len(self.position_indices) != 2:
            raise ConfigurationError(f"corridor {self.name!r}: needs the two position "
                                     f"indices of the planar position, got "
                                     f"{tuple(self.position_indices)}")
        object.__setattr__(self, "position_indices",
                           tuple(int(i) for i in self.position_indices))
        object.__setattr__(self, "s_range", _check_range(self.s_range,
                                                         f"corridor {self.name!r}"))

    def nodes(self, n_steps: int) -> NDArray[np.intp]:
        """Grid indices q = 1..N in ``s_range`` of the rows.

        Parameters
        ----------
        n_steps : int
            N.

        Returns
        -------
        ndarray of int
        """
        return _nodes_in(self.s_range, n_steps, 1, n_steps, f"corridor {self.name!r}")

    def rows(self, positions: NDArray[np.float64], nodes: NDArray[np.intp]
             ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """The rows about a lap: ``lower <= normal . r_q <= upper``.

        Parameters
        ----------
        positions : ndarray, shape (N+1, 2)
            The lap's positions at the grid nodes (s_q = q / N on its own path).
        nodes : ndarray of int
            The rows' nodes (:meth:`nodes`).

        Returns
        -------
        normal : ndarray, shape (K, 2)
            Unit normal of ``path`` at each node's foot point.
        lower, upper : ndarray, shape (K,)
            ``normal . p(phi_q) -+ half_width``.
        """
        # tracked from s = 0 node by node, which keeps each foot point on the lap's own
        # branch at a crossing; the bracket spans two grid steps (at least 0.02 of a lap)
        window = max(0.02, 2.0 / (len(positions) - 1))
        phi = track_path_positions(self.path, positions, 0.0, window)[nodes]
        p, t = self.path.evaluate(phi), self.path.evaluate(phi, 1)
        normal = np.stack([-t[:, 1], t[:, 0]], axis=1) / np.linalg.norm(t, axis=1)[:, None]
        centre = np.sum(normal * p, axis=1)
        return normal, centre - self.half_width, centre + self.half_width


@dataclass(frozen=True)
class InputRateConstraint:
    """``|u_{q+1,i} - u_{q,i}| <= max_rate * dt_q`` for each input i in ``inputs``.

    On the updated applied input ``u^k + du`` at consecutive step middles, q = 0..N-2;
    ``dt_q`` is the time the lap flown spent between the step middles ``s_{q+1/2}`` and
    ``s_{q+3/2}`` (module docstring), passed to the LP by the update
    (:meth:`EconomicLP.solve`'s ``step_times``). A bound on how fast an actuator can move
    its set-point (a rate limiter), so that the learned feedforward is one it can follow.

    Parameters
    ----------
    max_rate : float
        The largest rate (input unit per second), positive and finite.
    inputs : sequence of int
        The inputs it bounds (default input 0), distinct.
    name : str
        Label of the rows (``'<name> u<i> s=<s>'`` in :attr:`LPResult.row_names`, ``s``
        the first step middle).

    Raises
    ------
    ConfigurationError
        A ``max_rate`` that is not positive and finite, no input, a negative or repeated
        input index.
    """

    max_rate: float
    inputs: Sequence[int] = (0,)
    name: str = "input rate"

    def __post_init__(self) -> None:
        label = f"input rate constraint {self.name!r}"
        try:
            rate = float(self.max_rate)
        except (TypeError, ValueError):
            rate = math.nan
        if not (math.isfinite(rate) and rate > 0):
            raise ConfigurationError(f"{label}: max_rate must be positive and finite, got "
                                     f"{self.max_rate!r}")
        inputs = tuple(int(i) for i in self.inputs)
        if not inputs or min(inputs) < 0 or len(set(inputs)) != len(inputs):
            raise ConfigurationError(f"{label}: inputs must be distinct non-negative input "
                                     f"indices, at least one, got {tuple(self.inputs)!r}")
        object.__setattr__(self, "max_rate", rate)
        object.__setattr__(self, "inputs", inputs)

    def rows(self, n_steps: int) -> NodeRows:
        """Where the rows sit: one per step pair (q, q+1) and input, q = 0..N-2, ordered by
        q then input; no state (node 0, weight 1, zero coefficients in the LP).

        Parameters
        ----------
        n_steps : int
            N (at least 2).

        Returns
        -------
        NodeRows
            ``u_step = q`` and ``u_step2 = q + 1`` (the LP puts -1 and +1 on them).

        Raises
        ------
        ConfigurationError
            Fewer than two steps.
        """
        N = n_steps
        if N < 2:
            raise ConfigurationError(f"input rate constraint {self.name!r}: needs at least 2 "
                                     f"path steps, got N={N}")
        k = len(self.inputs)
        q = np.repeat(np.arange(N - 1), k)
        zero = np.zeros(q.size, dtype=np.intp)
        s = (q + 0.5) / N
        tags = [f" u{i}" for i in self.inputs] * (N - 1)
        rows = node_rows(N, zero, np.ones(q.size), zero, q, np.zeros(q.size), q + 1, s,
                         [""] * q.size)
        labels = [f"{t.strip()} {lab}" for t, lab in zip(tags, rows.labels, strict=True)]
        return rows._replace(labels=labels)

    def bounds(self, step_times: ArrayLike, u_nominal: ArrayLike) -> NDArray[np.float64]:
        """The bound on ``|u_{q+1,i} - u_{q,i}|`` of every row (:meth:`rows`' order):
        ``max(max_rate * dt_q, |u^k_{q+1,i} - u^k_{q,i}|)``.

        Where the lap flown already moved its input faster than the cap, the row keeps that
        rate (never faster) instead of the cap: ``du = 0`` then meets every row, so they
        never make the LP infeasible (with ``|du| <= du_limit`` a ramp of the applied input
        steeper than the cap over more than a few steps cannot be flattened in one lap).

        Parameters
        ----------
        step_times : array_like, shape (N,)
            The lap's times at the step middles ``s_{q+1/2}`` (s), non-decreasing.
        u_nominal : array_like, shape (N, m)
            The lap's applied input ``u^k`` on the steps.

        Returns
        -------
        ndarray, shape ((N-1) * len(inputs),)

        Raises
        ------
        ConfigurationError
            Times that are not finite or decrease.
        """
        t = np.asarray(step_times, dtype=float)
        dt = np.diff(t)
        if t.ndim != 1 or not np.isfinite(t).all() or (dt < 0).any():
            raise ConfigurationError(f"input rate constraint {self.name!r}: the lap's times "
                                     f"at the step middles must be finite and non-decreasing")
        flown = np.abs(np.diff(np.asarray(u_nominal, dtype=float)[:, list(self.inputs)],
                               axis=0))
        return np.maximum(self.max_rate * dt[:, None], flown).ravel()
