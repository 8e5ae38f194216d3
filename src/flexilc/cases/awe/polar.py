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
# Largest gap between neighbouring headings of a polar table (cyclic). The figure-8 is flown
# at every heading, so the spline must be held by data all round: 4 rows (the fewest
# accepted) a quarter turn apart are the sparsest table allowed, and a wider gap leaves the
# spline free over more than a quarter turn (a table of 0..180 deg leaves the other half
# circle to whatever the periodic spline makes of it).
MAX_HEADING_GAP_DEG = 90.0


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

    def top_speed(self) -> float:
        """The largest steady-state speed over all headings, ``max_psi V_ss(psi)`` (m/s).

        Exact: with ``x = sin psi``, ``V_ss = vmax (1 - a x^2)(1 - k (1 + x) / 2)`` is a
        cubic in x on [-1, 1]; its maximum lies at an end or where the derivative,
        ``(3 a k / 2) x^2 + (a k - 2 a) x - k / 2``, is zero.

        Returns
        -------
        float
        """
        a, k = self.a, self.k
        candidates = [-1.0, 1.0, 0.0]
        roots = np.roots([1.5 * a * k, a * k - 2.0 * a, -0.5 * k]) if a * k else (
            [-k / (2.0 * (a * k - 2.0 * a))] if a else [])
        candidates += [float(r.real) for r in np.atleast_1d(roots)
                       if abs(complex(r).imag) < 1e-12 and -1.0 <= r.real <= 1.0]
        x = np.array(candidates)
        return float(np.max(self.vmax * (1.0 - a * x * x) * (1.0 - k * (1.0 + x) / 2.0)))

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
        Fewer than 4 rows, mismatched shapes, non-finite headings, non-positive or
        non-finite speeds, duplicate headings, headings that look like radians (all within
        +-2 pi), a gap of more than ``MAX_HEADING_GAP_DEG`` = 90 deg between neighbouring
        headings (cyclic), or a spline that is not positive everywhere.
    """

    def __init__(self, heading_deg: ArrayLike, speed_mps: ArrayLike, resolution: int = 1440):
        raw = np.asarray(heading_deg, dtype=float)
        speed = np.asarray(speed_mps, dtype=float)
        if raw.shape != speed.shape or raw.ndim != 1 or raw.size < 4:
            raise ConfigurationError("a polar table needs at least 4 (heading, speed) rows")
        for name, values in (("heading_deg", raw), ("speed_mps", speed)):
            bad = np.flatnonzero(~np.isfinite(values))
            if bad.size:
                raise ConfigurationError(f"polar {name}[{bad[0]}] = {values[bad[0]]} is not a "
                                         f"finite number")
        bad = np.flatnonzero(speed <= 0)
        if bad.size:
            raise ConfigurationError(f"polar speeds must be positive and finite, got "
                                     f"speed_mps[{bad[0]}] = {speed[bad[0]]:g}")
        if np.all(np.abs(raw) <= 2.0 * np.pi * (1.0 + 1e-9)):
            # a table in degrees that stays within +-6.3 deg cannot cover the circle (the gap
            # rule below would refuse it), so this names the likely cause instead
            raise ConfigurationError(f"polar headings look like radians (all {raw.size} within "
                                     f"+-2 pi: {raw.min():g} .. {raw.max():g}); the column is "
                                     f"heading_deg: give degrees")
        heading = np.mod(raw, 360.0)
        order = np.argsort(heading)
        heading, speed = heading[order], speed[order]
        if np.any(np.diff(heading) <= 0):
            raise ConfigurationError("polar table has duplicate headings (modulo 360 deg)")
        gaps = np.diff(np.append(heading, heading[0] + 360.0))
        widest = int(np.argmax(gaps))
        if gaps[widest] > MAX_HEADING_GAP_DEG + 1e-9:
            raise ConfigurationError(
                f"polar headings leave a gap of {gaps[widest]:g} deg between "
                f"{heading[widest]:g} and {(heading[widest] + gaps[widest]) % 360.0:g} deg; "
                f"the table must go round the circle with at most {MAX_HEADING_GAP_DEG:g} deg "
                f"between neighbouring headings (the kite flies every heading, and the spline "
                f"is not held by the data across a wider gap)")
        from scipy.interpolate import CubicSpline  # only for tables: ~0.25 s to import

        knots = np.append(heading, heading[0] + 360.0)
        spline = CubicSpline(np.deg2rad(knots), np.append(speed, speed[0]), bc_type="periodic")
        grid = 2.0 * np.pi * np.arange(resolution) / resolution
        samples = spline(grid)
        low = int(np.argmin(samples))
        if not samples[low] > 0:
            raise ConfigurationError(
                f"polar speeds must be positive between the rows too: the periodic spline "
                f"through the table dips to {samples[low]:.3g} m/s at heading "
                f"{np.rad2deg(grid[low]):g} deg (add rows there or smooth the table)")
        self.heading_deg, self.speed_mps = heading, speed
        coef = periodic_spline_coefficients(samples)
        self._packed = np.concatenate([[POLAR_KIND_TABLE, 0.0, 0.0, 0.0, resolution],
                                       coef[:, :, 0].reshape(-1)])

    @classmethod
    def from_csv(cls, filename: str | FilePath) -> TabulatedPolar:
        """Read columns ``heading_deg, speed_mps`` (a header row is required).

        Parameters
        ----------
        filename : str or pathlib.Path
            CSV file (UTF-8, a byte-order mark is ignored) with headings in deg and
            steady-state speeds in m/s; other columns are ignored.

        Returns
        -------
        TabulatedPolar
            With the default ``resolution``.

        Raises
        ------
        ConfigurationError
            Naming the file (and the line): it cannot be read or is not UTF-8 text, lacks a
            column, a row lacks a value or holds a non-number or a non-finite heading, or the
            table is refused by :class:`TabulatedPolar`.
        """
        headings, speeds, lines = [], [], []
        try:
            with open(filename, newline="", encoding="utf-8-sig") as handle:
                reader = csv.DictReader(handle)
                columns = reader.fieldnames or []
                if not {"heading_deg", "speed_mps"} <= set(columns):
                    raise ConfigurationError(f"polar CSV {filename} needs columns heading_deg, "
                                             f"speed_mps (found: {', '.join(columns)})")
                for row in reader:
                    line = reader.line_num
                    for name, out in (("heading_deg", headings), ("speed_mps", speeds)):
                        text = row.get(name)
                        if text is None:
                            raise ConfigurationError(f"polar CSV {filename}, line {line}: "
                                                     f"no {name} value")
                        try:
                            out.append(float(text))
                        except ValueError:
                            raise ConfigurationError(f"polar CSV {filename}, line {line}: "
                                                     f"{name} {text!r} is not a number") from None
                    if not math.isfinite(headings[-1]):
                        raise ConfigurationError(f"polar CSV {filename}, line {line}: "
                                                 f"heading_deg {headings[-1]} is not a finite "
                                                 f"number")
                    lines.append(line)
        except ConfigurationError:
            raise
        except UnicodeDecodeError as error:
            raise ConfigurationError(f"polar CSV {filename} is not UTF-8 text (byte "
                                     f"0x{error.object[error.start]:02x} is not UTF-8): is it "
                                     f"a binary file?") from None
        except csv.Error as error:  # e.g. a NUL character
            raise ConfigurationError(f"polar CSV {filename}, line {reader.line_num}: "
                                     f"{error}") from None
        except (OSError, ValueError) as error:  # ValueError: a NUL in the name
            raise ConfigurationError(f"cannot read polar CSV {filename}: {error}") from error
        bad = [line for line, v in zip(lines, speeds, strict=True) if not v > 0 or
               not math.isfinite(v)]
        if bad:
            raise ConfigurationError(f"polar CSV {filename}, line {bad[0]}: speeds must be "
                                     f"positive and finite, got {speeds[lines.index(bad[0])]}")
        try:
            return cls(headings, speeds)
        except ConfigurationError as error:
            raise ConfigurationError(f"polar CSV {filename}: {error}") from None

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

    def top_speed(self) -> float:
        """The largest steady-state speed over all headings (m/s): the resampled spline's
        maximum, evaluated 16 times a grid cell (its cubic pieces vary by far less between
        those points than the resampling's own 1e-6 m/s).

        Returns
        -------
        float
        """
        n = 16 * int(self._packed[4])
        return float(np.max(self.speed(2.0 * np.pi * np.arange(n) / n)))

    def kernel_spec(self) -> tuple[int, NDArray, NDArray]:
        """``(POLAR_KIND_TABLE, zeros (3,), coefficients (resolution, 4, 1))`` (kept for
        compatibility; the kernels read :meth:`packed`).

        Returns
        -------
        kind, params, coef : int, ndarray, ndarray
        """
        return POLAR_KIND_TABLE, np.zeros(3), self._packed[5:].reshape(-1, 4, 1)
