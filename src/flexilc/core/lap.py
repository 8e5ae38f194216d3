"""A recorded lap and its re-parameterisation by path position (Section II.B.1)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .errors import FlexILCError
from .kernels import interpolate_rows, interpolation_indices
from .paths import Path
from .projection import track_path_positions

__all__ = ["LapRecord", "reparameterize"]


@dataclass
class LapRecord:
    """One repetition as logged: the input to an ILC update.

    Parameters
    ----------
    time : ndarray, shape (M,)
        Sample times (s), increasing.
    state : ndarray, shape (M, n)
        States ``x(t)``.
    input : ndarray, shape (M, m)
        Applied inputs ``u(t)`` (feedforward plus feedback).
    path_position : ndarray, shape (M,), optional
        Path position ``s(t)`` on the reference path the lap was flown on, continuous
        (unwrapped). It must cover [0, 1]: include one sample before the lap start and the
        first sample past its end where you have them. When omitted, it is computed by
        :meth:`with_path_positions`.
    """

    time: NDArray[np.float64]
    state: NDArray[np.float64]
    input: NDArray[np.float64]
    path_position: NDArray[np.float64] | None = None

    def __post_init__(self) -> None:
        self.time = np.asarray(self.time, dtype=float)
        self.state = np.atleast_2d(np.asarray(self.state, dtype=float))
        self.input = np.asarray(self.input, dtype=float)
        if self.input.ndim == 1:
            self.input = self.input[:, None]
        M = self.time.shape[0]
        if self.state.shape[0] != M or self.input.shape[0] != M:
            raise FlexILCError(
                f"lap record: time has {M} samples, state {self.state.shape[0]}, "
                f"input {self.input.shape[0]}"
            )
        if self.path_position is not None:
            self.path_position = np.asarray(self.path_position, dtype=float)
            if self.path_position.shape != (M,):
                raise FlexILCError("lap record: path_position must have one value per sample")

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
        s = track_path_positions(path, self.state[:, list(position_indices)], s_start, window)
        return LapRecord(self.time, self.state, self.input, s)


def interpolation_weights(
    path_position: NDArray[np.float64], s_query: ArrayLike
) -> tuple[NDArray[np.intp], NDArray[np.float64]]:
    """Sample indices ``i`` and weights ``w`` with ``value(s_query) = (1-w) v[i] + w v[i+1]``.

    The linear interpolation (and end extrapolation) of :func:`reparameterize`, split off so
    that several series sampled at the same path positions share one search.

    Raises
    ------
    FlexILCError
        If ``path_position`` is not strictly increasing.
    """
    s = np.ascontiguousarray(path_position, dtype=float)
    sq = np.ascontiguousarray(s_query, dtype=float).reshape(-1)
    if s.ndim != 1 or s.shape[0] < 2:
        raise FlexILCError(f"need at least 2 path positions to interpolate, got shape {s.shape}")
    bad, i, w = interpolation_indices(s, sq)
    if bad >= 0:
        raise FlexILCError(
            f"path position is not increasing at sample {bad} (s={s[bad]:.6f} -> "
            f"{s[bad + 1]:.6f}): the system moved backwards along the path, so the lap "
            f"cannot be re-parameterised by s"
        )
    return i, w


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
    i, w = interpolation_weights(path_position, sq)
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
