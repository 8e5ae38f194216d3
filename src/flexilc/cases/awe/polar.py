"""Velocity polars V_ss(psi): the steady-state flight speed for each heading (Fig. 5).

MODEL.md: the wing is symmetric, so the polar is symmetric about the vertical axis,

    V_ss(psi) = vmax (1 - a sin^2 psi) (1 - k (1 + sin psi) / 2),

10 m/s in level (crosswind) flight and ``vmax (1 - a)`` straight up or down with the defaults;
``k > 0`` makes climbing slower than diving. A polar can also be read from a CSV table of
heading and speed (:class:`TabulatedPolar`).
"""

from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path as FilePath

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.interpolate import CubicSpline

from flexilc.core import ConfigurationError, periodic_spline_coefficients

__all__ = ["ParametricPolar", "TabulatedPolar", "POLAR_KIND_PARAMETRIC", "POLAR_KIND_TABLE"]

POLAR_KIND_PARAMETRIC = 0
POLAR_KIND_TABLE = 1


@dataclass(frozen=True)
class ParametricPolar:
    """The polar of MODEL.md (see module docstring).

    Parameters
    ----------
    vmax : float
        Steady-state speed in level (crosswind) flight, m/s (Table I: 10 m/s).
    a : float
        Slow-down flying straight up or down: ``V_ss = vmax (1 - a)`` there (MODEL.md: 0.5).
        Below 1, so the speed stays positive.
    k : float
        Climb/dive asymmetry (MODEL.md: 0): ``k > 0`` makes climbing slower than diving.
    """

    vmax: float = 10.0
    a: float = 0.5
    k: float = 0.0

    def speed(self, psi: ArrayLike) -> NDArray:
        """``V_ss(psi)`` (m/s). Complex-safe, so complex-step derivatives work through it.

        Parameters
        ----------
        psi : array_like
            Heading (rad), any shape; real or complex.

        Returns
        -------
        ndarray
            Steady-state speed (m/s), the shape of ``psi``.
        """
        sn = np.sin(psi)
        return self.vmax * (1.0 - self.a * sn * sn) * (1.0 - self.k * (1.0 + sn) / 2.0)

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
        sn, cs = np.sin(psi), np.cos(psi)
        return self.vmax * (-2.0 * self.a * sn * cs * (1.0 - self.k * (1.0 + sn) / 2.0)
                            - (1.0 - self.a * sn * sn) * self.k * cs / 2.0)

    def kernel_spec(self) -> tuple[int, NDArray, NDArray]:
        """The polar as the compiled simulator reads it.

        Returns
        -------
        kind : int
            ``POLAR_KIND_PARAMETRIC``.
        params : ndarray, shape (3,)
            ``[vmax, a, k]``.
        coef : ndarray, shape (1, 4, 1)
            Unused placeholder (zeros), so both polar kinds share one kernel signature.
        """
        return POLAR_KIND_PARAMETRIC, np.array([self.vmax, self.a, self.k]), np.zeros((1, 4, 1))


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
        knots = np.append(heading, heading[0] + 360.0)
        spline = CubicSpline(np.deg2rad(knots), np.append(speed, speed[0]), bc_type="periodic")
        grid = 2.0 * np.pi * np.arange(resolution) / resolution
        self.heading_deg, self.speed_mps = heading, speed
        self._coef = periodic_spline_coefficients(spline(grid))
        self._resolution = resolution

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

    def _eval(self, psi: ArrayLike, derivative: int) -> NDArray:
        phi = np.mod(np.asarray(psi, dtype=float) / (2.0 * np.pi), 1.0)
        K = self._resolution
        k = np.minimum((phi * K).astype(np.intp), K - 1)
        t = phi - k / K
        c = self._coef[k, :, 0]
        if derivative == 0:
            return c[..., 0] + t * (c[..., 1] + t * (c[..., 2] + t * c[..., 3]))
        return (c[..., 1] + t * (2.0 * c[..., 2] + 3.0 * t * c[..., 3])) / (2.0 * np.pi)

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
        return self._eval(psi, 0)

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
        return self._eval(psi, 1)

    def kernel_spec(self) -> tuple[int, NDArray, NDArray]:
        """The polar as the compiled simulator reads it.

        Returns
        -------
        kind : int
            ``POLAR_KIND_TABLE``.
        params : ndarray, shape (3,)
            Unused placeholder (zeros).
        coef : ndarray, shape (resolution, 4, 1)
            Cubic coefficients (m/s) on each of the uniform heading intervals k, in
            ``t = psi / (2 pi) - k / resolution``.
        """
        return POLAR_KIND_TABLE, np.zeros(3), self._coef
