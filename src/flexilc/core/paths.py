"""Closed reference paths p(phi), phi in [0, 1), with first and second derivatives.

Every path is periodic with period 1 in its path variable, so ``evaluate(phi)`` accepts
any real ``phi`` (it is taken modulo 1). Two families are built in:

* :class:`LissajousPath` -- ``p_i(phi) = c_i + a_i sin(2 pi f_i phi + theta_i)``, which
  covers the figure-8 of the AWE case and the literal ellipse of eq. (28);
* :class:`SplinePath` -- a periodic cubic spline through points sampled at uniform
  ``phi``; this is how the ILC represents an updated reference path (Fig. 2).

Both are described by :meth:`Path.kernel_spec`, the flat form that the one evaluation of a
path, the compiled :func:`flexilc.core.kernels.path_eval`, reads: :meth:`Path.evaluate` and
:meth:`Path.evaluate_all` call it too. A closed curve of another kind is given as a
:class:`SplinePath` through samples of it (:meth:`SplinePath.from_function`).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .kernels import evaluate_path_points

__all__ = [
    "Path",
    "LissajousPath",
    "SplinePath",
    "periodic_spline_coefficients",
    "PATH_KIND_SPLINE",
    "PATH_KIND_LISSAJOUS",
]

PATH_KIND_SPLINE = 0
PATH_KIND_LISSAJOUS = 1


class Path(ABC):
    """A closed path ``p(phi)`` in ``dim`` dimensions, periodic with period 1.

    A subclass says what it is by :meth:`kernel_spec`; evaluation, projection and the
    compiled closed loop all read that description.
    """

    dim: int

    @abstractmethod
    def kernel_spec(self) -> tuple[int, NDArray[np.float64], NDArray[np.float64]]:
        """``(kind, params, coefficients)`` as :func:`flexilc.core.kernels.path_eval` reads them.

        Returns
        -------
        kind : int
            ``PATH_KIND_SPLINE`` or ``PATH_KIND_LISSAJOUS``.
        params : ndarray
            The family's parameters (see :func:`~flexilc.core.kernels.path_eval`).
        coefficients : ndarray, shape (K, 4, dim)
            Spline coefficients (a zero placeholder for a Lissajous path).
        """

    def evaluate(self, phi: ArrayLike, derivative: int = 0) -> NDArray[np.float64]:
        """Point (``derivative=0``) or derivative d^k p / d phi^k (k = 1, 2) at ``phi``.

        Parameters
        ----------
        phi : array_like
            Path variable(s); any real value, taken modulo 1.
        derivative : {0, 1, 2}
            Order of the derivative with respect to ``phi``.

        Returns
        -------
        ndarray, shape ``phi.shape + (dim,)``
        """
        if derivative not in (0, 1, 2):
            raise ValueError(f"derivative must be 0, 1 or 2, got {derivative}")
        return self.evaluate_all(phi)[derivative]

    def evaluate_all(self, phi: ArrayLike
                     ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """Point and first two derivatives at ``phi`` (what eqs. 5-12 need together).

        One pass of the compiled :func:`~flexilc.core.kernels.evaluate_path_points`.

        Parameters
        ----------
        phi : array_like
            Path variable(s); any real value, taken modulo 1.

        Returns
        -------
        p, dp, d2p : ndarray, each of shape ``phi.shape + (dim,)``
            ``p(phi)``, ``p'(phi)`` and ``p''(phi)``.
        """
        kind, params, coef = self.kernel_spec()
        phi = np.asarray(phi, dtype=float)
        P, D1, D2 = evaluate_path_points(kind, np.ascontiguousarray(params, dtype=float),
                                         np.ascontiguousarray(coef, dtype=float),
                                         np.ascontiguousarray(phi.reshape(-1)), self.dim)
        shape = phi.shape + (self.dim,)
        return P.reshape(shape), D1.reshape(shape), D2.reshape(shape)

    def length(self, samples: int = 4096) -> float:
        """Arc length of one lap, by the trapezoidal rule on ``|p'(phi)|``.

        Parameters
        ----------
        samples : int
            Number of uniformly spaced samples of ``phi`` in [0, 1).

        Returns
        -------
        float
            Length in the units of the path (m).
        """
        phi = np.arange(samples) / samples
        speed = np.linalg.norm(self.evaluate(phi, 1), axis=-1)
        return float(speed.mean())  # periodic trapezoid == mean of uniform samples

    def tangent_heading(self, phi: ArrayLike) -> NDArray[np.float64]:
        """Angle of the tangent ``atan2(p_y', p_x')`` of a planar path (rad).

        Parameters
        ----------
        phi : array_like
            Path variable(s).

        Returns
        -------
        ndarray, shape ``phi.shape``
            Heading in (-pi, pi].
        """
        d1 = self.evaluate(phi, 1)
        return np.arctan2(d1[..., 1], d1[..., 0])

    def sample(self, n: int) -> NDArray[np.float64]:
        """``n`` points at ``phi = k / n``, k = 0..n-1.

        Parameters
        ----------
        n : int
            Number of points.

        Returns
        -------
        ndarray, shape (n, dim)
        """
        return self.evaluate(np.arange(n) / n)


@dataclass(frozen=True)
class LissajousPath(Path):
    """``p_i(phi) = center_i + amplitude_i * sin(2 pi frequency_i phi + phase_i)``.

    With integer frequencies the path closes after one unit of ``phi``.

    Parameters
    ----------
    amplitude, frequency, phase, center : sequences of length ``dim``
        Amplitudes (m), integer frequencies (cycles per lap), phases (rad), centre (m).
    """

    amplitude: tuple[float, ...]
    frequency: tuple[int, ...]
    phase: tuple[float, ...]
    center: tuple[float, ...] = field(default=())

    def __post_init__(self) -> None:
        dim = len(self.amplitude)
        center = self.center if self.center else (0.0,) * dim
        object.__setattr__(self, "center", tuple(float(c) for c in center))
        if not (len(self.frequency) == len(self.phase) == len(self.center) == dim):
            raise ValueError("amplitude, frequency, phase and center must have the same length")
        if any(int(f) != f for f in self.frequency):
            raise ValueError(f"frequencies must be integers for a closed path, "
                             f"got {self.frequency}")
        object.__setattr__(self, "dim", dim)
        params = np.concatenate([self.amplitude, self.frequency, self.phase, self.center])
        object.__setattr__(self, "_spec", (PATH_KIND_LISSAJOUS, params.astype(float),
                                           np.zeros((1, 4, dim))))

    def kernel_spec(self) -> tuple[int, NDArray[np.float64], NDArray[np.float64]]:
        """``PATH_KIND_LISSAJOUS``: amplitude, frequency, phase and centre concatenated."""
        return self._spec


def periodic_spline_coefficients(points: ArrayLike) -> NDArray[np.float64]:
    """Coefficients of the periodic cubic spline through uniformly spaced points.

    The knots are ``phi_k = k / K`` for the ``K`` rows of ``points``; the spline closes from
    the last point back to the first. The second derivatives solve the circulant system
    ``M_{k-1} + 4 M_k + M_{k+1} = 6 (y_{k+1} - 2 y_k + y_{k-1}) / h^2``, diagonalised by the
    FFT, so the fit costs O(K log K).

    Parameters
    ----------
    points : array_like, shape (K, dim) or (K,)
        Values ``y_k`` at the knots, K >= 4; a 1-D array is one coordinate (dim = 1).

    Returns
    -------
    ndarray, shape (K, 4, dim)
        ``p(phi) = c0 + c1 t + c2 t^2 + c3 t^3`` on segment k, with ``t = phi - phi_k``.

    Raises
    ------
    ValueError
        If there are fewer than 4 points.
    """
    y = np.asarray(points, dtype=float)
    if y.ndim == 1:
        y = y[:, None]
    K = y.shape[0]
    if K < 4:
        raise ValueError(f"a periodic spline needs at least 4 points, got {K}")
    h = 1.0 / K
    y_next = np.concatenate((y[1:], y[:1]))  # y_{k+1}, cyclic
    rhs = 6.0 / h**2 * (y_next - 2.0 * y + np.concatenate((y[-1:], y[:-1])))
    # eigenvalues of the circulant [1 4 1] for the real FFT's frequencies 0..K/2
    eig = 4.0 + 2.0 * np.cos(2.0 * np.pi * np.arange(K // 2 + 1) / K)
    M = np.fft.irfft(np.fft.rfft(rhs, axis=0) / eig[:, None], n=K, axis=0)
    M_next = np.concatenate((M[1:], M[:1]))
    coef = np.empty((K, 4, y.shape[1]))
    coef[:, 0] = y
    coef[:, 1] = (y_next - y) / h - h * (2.0 * M + M_next) / 6.0
    coef[:, 2] = 0.5 * M
    coef[:, 3] = (M_next - M) / (6.0 * h)
    return coef


class SplinePath(Path):
    """Cubic spline through points at uniform path variable ``phi_k = k / K``, periodic up to
    a translation.

    ``p(phi) = Q(phi mod 1) + drift * phi`` with ``Q`` the periodic cubic spline through
    ``points[k] - drift * k / K``. With ``drift = 0`` the path is closed; otherwise each lap of
    the path variable ends ``drift`` away from where it started (``p(phi + 1) = p(phi) +
    drift``), with a continuous tangent, so a path that does not close on itself (a predicted
    lap) is still smooth across the lap boundary and extends naturally past both ends.

    Parameters
    ----------
    points : array_like, shape (K, dim)
        Points ``p(k / K)``.
    drift : array_like, shape (dim,), optional
        ``p(1) - p(0)``; zero (a closed path) by default.
    """

    def __init__(self, points: ArrayLike, drift: ArrayLike | None = None) -> None:
        self.points = np.array(points, dtype=float)
        if self.points.ndim != 2:
            raise ValueError(f"points must have shape (K, dim), got {self.points.shape}")
        self.n_knots, self.dim = self.points.shape
        self.drift = np.zeros(self.dim) if drift is None else np.array(drift, dtype=float)
        if self.drift.shape != (self.dim,):
            raise ValueError(f"drift must have shape ({self.dim},), got {self.drift.shape}")
        phi = np.arange(self.n_knots) / self.n_knots
        self.coefficients = periodic_spline_coefficients(self.points - phi[:, None] * self.drift)

    @classmethod
    def from_function(cls, function, n_knots: int = 1024, drift: ArrayLike | None = None
                      ) -> SplinePath:
        """A closed curve of any kind, as the periodic spline through ``n_knots`` samples.

        Parameters
        ----------
        function : callable
            ``function(phi) -> points`` for an array of path variables in [0, 1), shape
            ``phi.shape + (dim,)``; periodic with period 1 (up to ``drift``).
        n_knots : int
            Samples ``phi_k = k / n_knots``. The cubic spline's error falls as
            ``n_knots^-4``: with 1024 knots a smooth curve of a few turns is reproduced to
            well below a micrometre per metre of size.
        drift : array_like, shape (dim,), optional
            ``p(1) - p(0)`` of a curve that does not close.

        Returns
        -------
        SplinePath
        """
        phi = np.arange(n_knots) / n_knots
        return cls(np.asarray(function(phi), dtype=float), drift=drift)

    def kernel_spec(self) -> tuple[int, NDArray[np.float64], NDArray[np.float64]]:
        """``PATH_KIND_SPLINE``: the drift and the periodic cubic's coefficients."""
        return PATH_KIND_SPLINE, self.drift, self.coefficients

    def __repr__(self) -> str:
        return f"SplinePath(n_knots={self.n_knots}, dim={self.dim}, drift={self.drift})"
