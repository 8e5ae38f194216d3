"""A recorded lap and its re-parameterisation by path position (Section II.B.1)."""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .errors import FlexILCError, PathSpeedError
from .kernels import interpolate_rows, interpolation_indices
from .paths import Path
from .plant import real_numbers
from .projection import track_path_positions

__all__ = ["LapRecord", "SparseLapWarning", "forward_samples", "reparameterize",
           "increasing_positions"]


class SparseLapWarning(UserWarning):
    """A recorded lap has fewer samples than the path grid has steps: the re-parameterised
    lap is interpolated linearly across several path steps."""


@dataclass
class LapRecord:
    """One repetition as logged: the input to an ILC update.

    Parameters
    ----------
    time : ndarray, shape (M,)
        Sample times (s), strictly increasing.
    state : ndarray, shape (M, n)
        States ``x(t)`` (shape (M,) is taken as one column).
    input : ndarray, shape (M, m)
        Applied inputs ``u(t)`` (feedforward plus feedback; shape (M,) is one column).
    path_position : ndarray, shape (M,), optional
        Path position ``s(t)`` on the reference path the lap was flown on, continuous
        (unwrapped). It must cover [0, 1]: include one sample before the lap start and the
        first sample past its end where you have them (:meth:`validate` allows half a path
        step short of either end). When omitted, it is computed by
        :meth:`with_path_positions`.

    Raises
    ------
    FlexILCError
        When built, if a field is not an array of real numbers of the shape above, the
        lengths differ, a sample is NaN or inf (the first is named, with its time) or the
        time does not increase strictly (a duplicated sample, say). A record of no samples
        is allowed here (a lap lost at its start); :meth:`validate` checks what an update
        needs besides.
    """

    time: NDArray[np.float64]
    state: NDArray[np.float64]
    input: NDArray[np.float64]
    path_position: NDArray[np.float64] | None = None

    def __post_init__(self) -> None:
        self._check_samples()

    def _fields(self) -> tuple:
        return (self.time, self.state, self.input, self.path_position)

    def _check_samples(self) -> None:
        """Types, shapes, lengths, finiteness and increasing time (about 15 us for a
        3,000-sample lap)."""
        self.time = _real_array(self.time, "time")
        self.state = _columns(_real_array(self.state, "state"), "state", "(M, n)")
        self.input = _columns(_real_array(self.input, "input"), "input", "(M, m)")
        if self.time.ndim != 1:
            raise FlexILCError(f"lap record: time must have shape (M,), got shape "
                               f"{self.time.shape}")
        M = self.time.shape[0]
        if self.state.shape[0] != M or self.input.shape[0] != M:
            raise FlexILCError(
                f"lap record: time has {M} samples, state {self.state.shape[0]}, "
                f"input {self.input.shape[0]}"
            )
        if self.path_position is not None:
            self.path_position = _real_array(self.path_position, "path_position")
            if self.path_position.shape != (M,):
                raise FlexILCError(f"lap record: path_position must have one value per "
                                   f"sample, shape ({M},), got shape "
                                   f"{self.path_position.shape}")
        for name, values in (("time", self.time), ("state", self.state),
                             ("input", self.input), ("path_position", self.path_position)):
            if values is not None and not np.isfinite(values).all():
                rows = values.reshape(M, -1)
                i = int(np.argmin(np.isfinite(rows).all(axis=1)))
                when = (f" (t={self.time[i]:.4f} s)"
                        if name != "time" and np.isfinite(self.time[i]) else "")
                raise FlexILCError(f"lap record: {name} is not finite at sample {i}{when}: "
                                   f"{rows[i].tolist()} (repair or drop the sample)")
        step = np.diff(self.time)
        if not (step > 0).all():
            i = int(np.argmin(step > 0))
            what = ("a duplicated sample" if step[i] == 0 else "the log goes back in time")
            raise FlexILCError(f"lap record: time is not increasing at sample {i} "
                               f"(t={self.time[i]:.4f} s -> {self.time[i + 1]:.4f} s, {what}); "
                               f"sample times must increase strictly")
        self._checked = self._fields()

    def validate(self, n_states: int, n_inputs: int, n_steps: int | None = None) -> None:
        """Check that this lap can be used by an update of a plant with n states, m inputs.

        Besides what is checked when the record is built (again, if a field has been
        replaced since): the column counts, at least 2 samples and, with ``n_steps`` and
        path positions, that the samples cover the path grid [0, 1] to within half a path
        step at either end -- so that every step's input, sampled at the middle of the
        step, is interpolated, and only the end nodes' states may be extrapolated, by up
        to half a step. Costs under a microsecond when the fields are the ones built.

        Parameters
        ----------
        n_states, n_inputs : int
            The plant's n and m (``Plant.n_states``, ``Plant.n_inputs``).
        n_steps : int, optional
            N, the number of path steps of the update (``ILCSettings.n_steps``); without it
            (or without path positions) the coverage of [0, 1] is not checked here (the
            update's re-parameterisation checks it once the positions are known).

        Raises
        ------
        FlexILCError
            Naming the defect: the columns that do not match the plant, too few samples, or
            the range of s the lap covers against the one the update needs.

        Warns
        -----
        SparseLapWarning
            If the lap has on average fewer than one sample per path step (the update
            then interpolates linearly across several steps).
        """
        checked = getattr(self, "_checked", ())
        if len(checked) != 4 or any(a is not b for a, b in zip(self._fields(), checked,
                                                                strict=True)):
            self._check_samples()
        for name, have, want, noun in (("state", self.state.shape[1], n_states, "state"),
                                       ("input", self.input.shape[1], n_inputs, "input")):
            if have != want:
                raise FlexILCError(f"lap record: {name} has {have} columns, the plant {want} "
                                   f"{noun}{'s' if want != 1 else ''}")
        M = self.time.shape[0]
        if M < 2:
            raise FlexILCError(f"lap record: {M} sample{'s' if M != 1 else ''}; an update "
                               f"needs at least 2 (and about one per path step)")
        if n_steps is None or self.path_position is None:
            return
        s = self.path_position
        first, last = float(s[0]), float(s[-1])
        reach = 0.5 / n_steps
        if first > reach or last < 1.0 - reach:
            raise FlexILCError(
                f"lap record: the lap covers s in [{first:.4f}, {last:.4f}]; the update needs "
                f"[0, 1] to within half a path step ({reach:g} at N={n_steps}): record the "
                f"lap from before its start (s <= {reach:g}) to past its end "
                f"(s >= {1.0 - reach:g})")
        per_step = (M - 1) / ((last - first) * n_steps) if last > first else 0.0
        if per_step < 1.0:
            warnings.warn(
                f"lap record: {M} samples over s in [{first:.4f}, {last:.4f}] are "
                f"{per_step:.2g} samples per path step at N={n_steps}: the update "
                f"interpolates the lap linearly across several steps (log more often, or "
                f"choose a larger ds)", SparseLapWarning, stacklevel=2)

    def with_path_positions(
        self, path: Path, position_indices, s_start: float = 0.0, window: float = 0.02
    ) -> LapRecord:
        """A copy with ``path_position`` computed by tracking the projection (eq. 4).

        Parameters
        ----------
        path : Path
            The reference path the lap was flown on.
        position_indices : sequence of int
            Which states are the position compared with the path (``Plant.position_indices``).
        s_start : float
            Path position near which the first sample lies (0 for a lap that starts at s = 0).
        window : float
            Half-width of the bracket, in path variable, in which each sample is projected
            around the previous sample's path position.

        Returns
        -------
        LapRecord
        """
        idx = tuple(int(i) for i in position_indices)
        k = self.state.shape[1]
        if not idx or any(not -k <= i < k for i in idx):
            raise FlexILCError(f"lap record: the position states {idx} are not all among the "
                               f"state's {k} columns")
        s = track_path_positions(path, self.state[:, list(idx)], s_start, window)
        return LapRecord(self.time, self.state, self.input, s)


def interpolation_weights(
    path_position: NDArray[np.float64], s_query: ArrayLike,
    max_extrapolation: float | None = None,
) -> tuple[NDArray[np.intp], NDArray[np.float64]]:
    """Sample indices ``i`` and weights ``w`` with ``value(s_query) = (1-w) v[i] + w v[i+1]``.

    The linear interpolation (and end extrapolation) of :func:`reparameterize`, split off so
    that several series sampled at the same path positions share one search.

    ``max_extrapolation`` bounds how far beyond the samples a query may lie. By default it
    is the queries' mean spacing, ``(max - min) / (Q - 1)`` (0 for one query): for the ILC
    update's queries, the grid nodes and step middles on [0, 1], half a path step, so a lap
    that does not cover [0, 1] is named here instead of being extrapolated (a lap that ends
    at s = 0.92, say). :func:`reparameterize` passes ``inf``.

    Raises
    ------
    PathSpeedError
        If ``path_position`` is not strictly increasing: the lap moved backwards along its
        path there (ds/dt <= 0), so no path-domain model exists about it (a
        :class:`FlexILCError`; :func:`~flexilc.core.run_laps` flies the next lap with the
        same reference).
    FlexILCError
        If a query is not finite, or lies more than ``max_extrapolation`` beyond the samples.
    """
    s = np.ascontiguousarray(path_position, dtype=float)
    sq = np.ascontiguousarray(s_query, dtype=float).reshape(-1)
    if s.ndim != 1 or s.shape[0] < 2:
        raise FlexILCError(f"need at least 2 path positions to interpolate, got shape {s.shape}")
    bad, i, w = interpolation_indices(s, sq)
    if bad >= 0:
        raise PathSpeedError(
            f"path position is not increasing at sample {bad} (s={s[bad]:.6f} -> "
            f"{s[bad + 1]:.6f}): the system moved backwards along the path, so the lap "
            f"cannot be re-parameterised by s", s=float(s[bad]), sigma=math.nan)
    if sq.size:
        lo, hi = float(sq.min()), float(sq.max())
        if not (math.isfinite(lo) and math.isfinite(hi)):
            raise FlexILCError("interpolation: a queried path position is NaN or inf")
        if max_extrapolation is None:
            max_extrapolation = (hi - lo) / (sq.size - 1) if sq.size > 1 else 0.0
        # (a relative 1e-9 of slack: a grid step computed as (hi - lo) / (Q - 1) is rounded)
        slack = max_extrapolation + 1e-9 * max(1.0, abs(lo), abs(hi))
        if lo < s[0] - slack or hi > s[-1] + slack:
            raise FlexILCError(
                f"path positions: the lap covers s in [{s[0]:.4f}, {s[-1]:.4f}]; the update "
                f"needs [{lo:g}, {hi:g}], more than {max_extrapolation:g} (one query step) "
                f"beyond the samples, where they would be extrapolated: record the lap from "
                f"before its start to past its end")
    return i, w


def forward_samples(path_position: ArrayLike) -> NDArray[np.bool_]:
    """The samples at which a lap reaches a path position it had not reached before.

    A lap whose measured path position steps back somewhere (noise on a logged position, a
    hairpin flown standing still along the path) cannot be re-parameterised by s as it is;
    its samples at ``path_position[mask]`` are strictly increasing and keep the first
    sample, so :func:`reparameterize` reads the lap on them, each path position where the
    lap first reached it.

    Parameters
    ----------
    path_position : array_like, shape (M,)
        Path position of each sample, in time order.

    Returns
    -------
    ndarray of bool, shape (M,)
        True for the first sample and for every sample beyond all the samples before it.

    Raises
    ------
    FlexILCError
        Fewer than 2 samples would be kept (nothing to interpolate between).
    """
    s = np.asarray(path_position, dtype=float).reshape(-1)
    mask = np.ones(s.shape, dtype=bool)
    if s.size > 1:
        mask[1:] = s[1:] > np.maximum.accumulate(s)[:-1]
    if mask.sum() < 2:
        raise FlexILCError(f"a lap of {s.size} samples moves forward along its path at fewer "
                           f"than 2 of them: need at least 2 to read it by path position")
    return mask


def increasing_positions(s: ArrayLike) -> NDArray[np.float64]:
    """A lap's path positions made strictly increasing, to interpolate by: their running
    maximum plus ``1e-12 k`` at sample k (a logged lap may stand still along the path).

    Parameters
    ----------
    s : array_like, shape (M,)
        Path positions of the samples, in time order.

    Returns
    -------
    ndarray, shape (M,)
    """
    s = np.asarray(s, dtype=float)
    return np.maximum.accumulate(s) + 1e-12 * np.arange(len(s))


def reparameterize(
    path_position: NDArray[np.float64], values: NDArray[np.float64], s_query: ArrayLike
) -> NDArray[np.float64]:
    """Values of a time series at given path positions, by linear interpolation in s.

    Queries outside the recorded range are extrapolated linearly from the two end samples
    (a lap that starts a hair after s = 0 must still give a value at s = 0).

    Parameters
    ----------
    path_position : ndarray, shape (M,)
        Strictly increasing path positions of the samples.
    values : ndarray, shape (M, k)
    s_query : array_like, shape (Q,)

    Returns
    -------
    ndarray, shape (Q, k)
    """
    values = np.asarray(values, dtype=float)
    if values.shape[:1] != np.shape(path_position)[:1]:
        raise FlexILCError(f"reparameterize: {np.shape(path_position)[0]} path positions but "
                           f"values of shape {values.shape}")
    sq = np.asarray(s_query, dtype=float)
    i, w = interpolation_weights(path_position, sq, max_extrapolation=np.inf)
    return interpolate(values, i, w).reshape(sq.shape + values.shape[1:])


def interpolate(values: NDArray[np.float64], i: NDArray[np.intp], w: NDArray[np.float64]
                ) -> NDArray[np.float64]:
    """``(1 - w) values[i] + w values[i + 1]`` along the first axis (weights from
    :func:`interpolation_weights`); ``values`` of shape ``(M, ...)`` gives ``(len(i), ...)``."""
    values = np.asarray(values, dtype=float)
    if values.ndim == 0 or (i.size and int(i.max()) + 1 >= values.shape[0]):
        raise FlexILCError(f"interpolate: values of shape {values.shape} do not have the "
                           f"samples the weights refer to (up to index {int(i.max()) + 1})")
    flat = np.ascontiguousarray(values.reshape(values.shape[0], -1))
    return interpolate_rows(flat, i, w).reshape((len(i),) + values.shape[1:])


def _real_array(value, name: str) -> NDArray[np.float64]:
    """``value`` as a float array; a FlexILCError naming ``name`` if it holds no real
    numbers (complex values are accepted when their imaginary parts are zero)."""
    a, reason = real_numbers(value)
    if a is None:
        raise FlexILCError(f"lap record: {name}: {reason}")
    return a


def _columns(a: NDArray[np.float64], name: str, shape: str) -> NDArray[np.float64]:
    """A series of samples as rows: (M,) becomes one column (M, 1)."""
    if a.ndim == 1:
        return a[:, None]
    if a.ndim != 2:
        raise FlexILCError(f"lap record: {name} must have shape {shape}, got shape {a.shape}")
    return a
