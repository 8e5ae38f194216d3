"""Velocity polars V_ss(psi): the steady-state flight speed for each heading (Fig. 5).

docs/model.md: the wing is symmetric, so the polar is symmetric about the vertical axis,

    V_ss(psi) = vmax (1 - a sin^2 psi) (1 - k (1 + sin psi) / 2),

10 m/s in level (crosswind) flight and ``vmax (1 - a)`` straight up or down with the defaults;
``k > 0`` makes climbing slower than diving. A polar can also be read from a CSV table of
heading and speed (:class:`TabulatedPolar`).

Both are evaluated by one kernel, :func:`polar_speed` (and its slope :func:`polar_slope`), from
the flat description :meth:`ParametricPolar.packed` / :meth:`TabulatedPolar.packed`: the
plant's dynamics kernel calls it, and ``speed``/``derivative`` call it for arrays.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path as FilePath

import numpy as np
from numpy.typing import ArrayLike, NDArray

from flexilc.core import ConfigurationError, kernel, periodic_spline_coefficients

__all__ = ["ParametricPolar", "TabulatedPolar", "POLAR_KIND_PARAMETRIC", "POLAR_KIND_TABLE",
           "polar_speed", "polar_slope", "polar_values"]

POLAR_KIND_PARAMETRIC = 0
POLAR_KIND_TABLE = 1


@kernel(inline="always")
def _table_segment(psi, packed, offset):  # pragma: no cover - compiled
    """Index of the first coefficient of psi's table segment, and psi's offset t into it."""
    K = int(packed[offset + 4])
    phi = psi / (2.0 * math.pi)
    phi = phi - math.floor(phi)
    k = int(phi * K)
    if k >= K:
        k = K - 1
    elif k < 0:  # NaN heading: stay inside the table (the result is NaN)
        k = 0
    return offset + 5 + 4 * k, phi - k / K


@kernel(inline="always")
def polar_speed(psi, packed, offset):  # pragma: no cover - compiled
    """``V_ss(psi)`` (m/s) of the polar packed at ``packed[offset:]``.

    Parameters
    ----------
    psi : float
        Heading (rad).
    packed : ndarray
        Holds the polar's :meth:`ParametricPolar.packed` (or ``TabulatedPolar.packed``)
        from index ``offset``: ``[kind, vmax, a, k, K, coefficients (4 K)]``.
    offset : int
        Where the polar starts in ``packed``.

    Returns
    -------
    float
    """
    if packed[offset] == POLAR_KIND_PARAMETRIC:
        vmax, a, k = packed[offset + 1], packed[offset + 2], packed[offset + 3]
        sn = math.sin(psi)
        return vmax * (1.0 - a * sn * sn) * (1.0 - k * (1.0 + sn) / 2.0)
    i, t = _table_segment(psi, packed, offset)
    return packed[i] + t * (packed[i + 1] + t * (packed[i + 2] + t * packed[i + 3]))


@kernel(inline="always")
def polar_slope(psi, packed, offset):  # pragma: no cover - compiled
    """``dV_ss/dpsi`` (m/s per rad) of the polar packed at ``packed[offset:]``.

    Parameters
    ----------
    psi : float
        Heading (rad).
    packed : ndarray
        As for :func:`polar_speed`.
    offset : int
        Where the polar starts in ``packed``.

    Returns
    -------
    float
    """
    if packed[offset] == POLAR_KIND_PARAMETRIC:
        vmax, a, k = packed[offset + 1], packed[offset + 2], packed[offset + 3]
        sn, cs = math.sin(psi), math.cos(psi)
        return vmax * (-2.0 * a * sn * cs * (1.0 - k * (1.0 + sn) / 2.0)
                       - (1.0 - a * sn * sn) * k * cs / 2.0)
    i, t = _table_segment(psi, packed, offset)
    return (packed[i + 1] + t * (2.0 * packed[i + 2] + 3.0 * t * packed[i + 3])) / (2.0 * math.pi)


@kernel
def polar_values(packed, psi, derivative):  # pragma: no cover - compiled
    """:func:`polar_speed` (or :func:`polar_slope` with ``derivative``) at each of ``psi``.

    Parameters
    ----------
    packed : ndarray
        A packed polar (offset 0).
    psi : ndarray, shape (k,)
        Headings (rad).
    derivative : bool
        The slope instead of the speed.

    Returns
    -------
    ndarray, shape (k,)
    """
    out = np.empty(psi.shape[0])
    for i in range(psi.shape[0]):
        out[i] = polar_slope(psi[i], packed, 0) if derivative else polar_speed(psi[i], packed, 0)
    return out


def _evaluate(packed: NDArray, psi: ArrayLike, derivative: bool) -> NDArray:
    psi = np.asarray(psi, dtype=float)
    return polar_values(packed, np.ascontiguousarray(psi.reshape(-1)), derivative).reshape(
        psi.shape)


@dataclass(frozen=True)
class ParametricPolar:
    """The polar of docs/model.md (see module docstring).

    Parameters
    ----------
    vmax : float
        Steady-state speed in level (crosswind) flight, m/s (Table I: 10 m/s).
    a : float
        Slow-down flying straight up or down: ``V_ss = vmax (1 - a)`` there (docs/model.md: 0.5).
        Below 1, so the speed stays positive.
    k : float
        Climb/dive asymmetry (docs/model.md: 0): ``k > 0`` makes climbing slower than diving.
    """

    vmax: float = 10.0
    a: float = 0.5
    k: float = 0.0

    def packed(self) -> NDArray[np.float64]:
        """The polar as :func:`polar_speed` reads it: ``[POLAR_KIND_PARAMETRIC, vmax, a, k, 0]``.

        Returns
        -------
        ndarray, shape (5,)
        """
        return np.array([POLAR_KIND_PARAMETRIC, self.vmax, self.a, self.k, 0.0])

    def kernel_spec(self) -> tuple[int, NDArray, NDArray]:
        """``(POLAR_KIND_PARAMETRIC, [vmax, a, k], zeros (1, 4, 1))`` (kept for compatibility;
        the kernels read :meth:`packed`).

        Returns
        -------
        kind, params, coef : int, ndarray, ndarray
        """
        return POLAR_KIND_PARAMETRIC, np.array([self.vmax, self.a, self.k]), np.zeros((1, 4, 1))

    def speed(self, psi: ArrayLike) -> NDArray:
        """``V_ss(psi)`` (m/s).

        Parameters
        ----------
        psi : array_like
            Heading (rad), any shape.

        Returns
        -------
        ndarray
            Steady-state speed (m/s), the shape of ``psi``.
        """
        return _evaluate(self.packed(), psi, False)

    def derivative(self, psi: ArrayLike) -> NDArray:
        """``dV_ss/dpsi``, analytic (for the plant's Jacobian, eq. (27)).

        Parameters
        ----------
        psi : array_like
            Heading (rad), any shape.

        Returns
        -------
        ndarray
            Slope of the polar (m/s per rad), the shape of ``psi``.
        """
        return _evaluate(self.packed(), psi, True)


class TabulatedPolar:
    """A polar from a table of headings and speeds, periodic in heading.

    The table is interpolated by a periodic cubic spline in heading and resampled on a
    uniform grid of ``resolution`` headings, which both the Python and the compiled
    simulators evaluate (the resampling changes the spline by far less than 1e-6 m/s for
    any smooth table).

    Parameters
    ----------
    heading_deg, speed_mps : array_like, shape (n,)
        Headings in degrees (any order, any span up to 360, no duplicates modulo 360) and
        steady-state speeds in m/s (positive); at least 4 rows. Angles are measured as psi
        in eq. (27): 0 deg is level flight towards +x (azimuth), 90 deg straight up.
    resolution : int
        Number of uniformly spaced headings over 360 deg the spline is resampled on
        (default 1440, i.e. every 0.25 deg).

    Attributes
    ----------
    heading_deg, speed_mps : ndarray, shape (n,)
        The table, headings wrapped to [0, 360) deg and sorted.

    Raises
    ------
    ConfigurationError
        Fewer than 4 rows, mismatched shapes, non-positive or non-finite speeds, or
        duplicate headings.
    """

    def __init__(self, heading_deg: ArrayLike, speed_mps: ArrayLike, resolution: int = 1440):
        heading = np.mod(np.asarray(heading_deg, dtype=float), 360.0)
        speed = np.asarray(speed_mps, dtype=float)
        if heading.shape != speed.shape or heading.ndim != 1 or heading.size < 4:
            raise ConfigurationError("a polar table needs at least 4 (heading, speed) rows")
        if np.any(speed <= 0) or not np.all(np.isfinite(speed)):
            raise ConfigurationError("polar speeds must be positive and finite")
        order = np.argsort(heading)
        heading, speed = heading[order], speed[order]
        if np.any(np.diff(heading) <= 0):
            raise ConfigurationError("polar table has duplicate headings (modulo 360 deg)")
        from scipy.interpolate import CubicSpline  # only for tables: ~0.25 s to import

        knots = np.append(heading, heading[0] + 360.0)
        spline = CubicSpline(np.deg2rad(knots), np.append(speed, speed[0]), bc_type="periodic")
        grid = 2.0 * np.pi * np.arange(resolution) / resolution
        self.heading_deg, self.speed_mps = heading, speed
        coef = periodic_spline_coefficients(spline(grid))
        self._packed = np.concatenate([[POLAR_KIND_TABLE, 0.0, 0.0, 0.0, resolution],
                                       coef[:, :, 0].reshape(-1)])

    @classmethod
    def from_csv(cls, filename: str | FilePath) -> TabulatedPolar:
        """Read columns ``heading_deg, speed_mps`` (a header row is required).

        Parameters
        ----------
        filename : str or pathlib.Path
            CSV file with headings in deg and steady-state speeds in m/s; other columns
            are ignored.

        Returns
        -------
        TabulatedPolar
            With the default ``resolution``.

        Raises
        ------
        ConfigurationError
            The file cannot be read, lacks a column, or holds a non-number.
        """
        try:
            with open(filename, newline="") as handle:
                rows = list(csv.DictReader(handle))
        except OSError as error:
            raise ConfigurationError(f"cannot read polar CSV {filename}: {error}") from error
        if not rows or not {"heading_deg", "speed_mps"} <= set(rows[0]):
            raise ConfigurationError(f"polar CSV {filename} needs columns heading_deg, speed_mps")
        try:
            heading = [float(r["heading_deg"]) for r in rows]
            speed = [float(r["speed_mps"]) for r in rows]
        except ValueError as error:
            raise ConfigurationError(f"polar CSV {filename}: {error}") from error
        return cls(heading, speed)

    def packed(self) -> NDArray[np.float64]:
        """The polar as :func:`polar_speed` reads it:
        ``[POLAR_KIND_TABLE, 0, 0, 0, resolution, cubic coefficients (4 per interval)]``.

        Returns
        -------
        ndarray, shape (5 + 4 resolution,)
        """
        return self._packed

    def speed(self, psi: ArrayLike) -> NDArray:
        """``V_ss(psi)`` (m/s).

        Parameters
        ----------
        psi : array_like
            Heading (rad), any shape; periodic with period 2 pi.

        Returns
        -------
        ndarray
            Steady-state speed (m/s), the shape of ``psi``.
        """
        return _evaluate(self._packed, psi, False)

    def derivative(self, psi: ArrayLike) -> NDArray:
        """``dV_ss/dpsi`` of the resampled spline.

        Parameters
        ----------
        psi : array_like
            Heading (rad), any shape.

        Returns
        -------
        ndarray
            Slope of the polar (m/s per rad), the shape of ``psi``.
        """
        return _evaluate(self._packed, psi, True)

    def kernel_spec(self) -> tuple[int, NDArray, NDArray]:
        """``(POLAR_KIND_TABLE, zeros (3,), coefficients (resolution, 4, 1))`` (kept for
        compatibility; the kernels read :meth:`packed`).

        Returns
        -------
        kind, params, coef : int, ndarray, ndarray
        """
        return POLAR_KIND_TABLE, np.zeros(3), self._packed[5:].reshape(-1, 4, 1)
