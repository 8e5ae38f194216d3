"""Path position s = argmin_phi d(r, p(phi)) (eq. 4) and its rate ds/dt (eq. 6).

A figure-8 crosses itself, so the global minimiser is ambiguous at the crossing. The path
position is therefore always sought on a *local bracket* around the previous value, which
follows the system along the path.

Two minimisers are provided:

* :func:`golden_section_position` -- the method of the paper (Section III.B);
* :func:`newton_position` -- Newton's method on the stationarity condition
  ``(r - p(phi)) . p'(phi) = 0``, warm-started from the previous value, guarded by the
  bracket and falling back to golden section. Two or three iterations reach 1e-12 in phi.

We minimise the squared distance ``D = |r - p|^2 / 2``; it has the same minimiser as the
distance and is smooth on the path itself, and its derivatives give eq. (6) unchanged
(the factors ``1/d`` cancel at the minimiser).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .paths import Path

__all__ = [
    "golden_section_position",
    "newton_position",
    "path_position",
    "track_path_positions",
    "path_rate",
    "project_points",
]

_INV_PHI = (math.sqrt(5.0) - 1.0) / 2.0  # 1 / golden ratio


def _squared_distance(path: Path, r: NDArray[np.float64], phi: float) -> float:
    d = r - path.evaluate(phi)
    return float(d @ d)


def golden_section_position(
    path: Path,
    r: ArrayLike,
    s_guess: float,
    window: float = 0.02,
    tol: float = 1e-12,
) -> float:
    """Golden-section minimisation of the distance on ``[s_guess - window, s_guess + window]``.

    Parameters
    ----------
    path : Path
    r : array_like, shape (dim,)
        Position of the system.
    s_guess : float
        Previous path position; centre of the bracket. Not wrapped: the result is continuous
        with it (it may leave [0, 1) by less than ``window``).
    window : float
        Half-width of the bracket in path variable.
    tol : float
        Final bracket width.
    """
    if window <= 0 or tol <= 0:
        raise ValueError("window and tol must be positive")
    r = np.asarray(r, dtype=float)
    a, b = s_guess - window, s_guess + window
    c = b - _INV_PHI * (b - a)
    d = a + _INV_PHI * (b - a)
    fc, fd = _squared_distance(path, r, c), _squared_distance(path, r, d)
    while b - a > tol:
        if fc < fd:
            b, d, fd = d, c, fc
            c = b - _INV_PHI * (b - a)
            fc = _squared_distance(path, r, c)
        else:
            a, c, fc = c, d, fd
            d = a + _INV_PHI * (b - a)
            fd = _squared_distance(path, r, d)
    return 0.5 * (a + b)


def newton_position(
    path: Path,
    r: ArrayLike,
    s_guess: float,
    window: float = 0.02,
    tol: float = 1e-13,
    max_iter: int = 8,
) -> float:
    """Warm-started Newton iteration on ``dD/dphi = 0``, guarded by the local bracket.

    Falls back to :func:`golden_section_position` when the curvature ``d2D/dphi2`` is not
    positive or an iterate leaves ``[s_guess - window, s_guess + window]``.

    Parameters
    ----------
    path : Path
        The reference path ``p(phi)``.
    r : array_like, shape (dim,)
        Position of the system.
    s_guess : float
        Previous path position: the start of the iteration and centre of the bracket. Not
        wrapped: the result is continuous with it.
    window : float
        Half-width of the bracket in path variable.
    tol : float
        Newton steps smaller than this (in phi) end the iteration.
    max_iter : int
        Newton iterations before falling back to golden section.

    Returns
    -------
    float
        The path position (eq. 4) within ``window`` of ``s_guess``.
    """
    r = np.asarray(r, dtype=float)
    phi = float(s_guess)
    for _ in range(max_iter):
        p, d1, d2 = path.evaluate_all(phi)
        d = r - p
        grad = -float(d @ d1)
        curv = float(d1 @ d1 - d @ d2)
        if curv <= 0.0:
            break
        step = grad / curv
        phi -= step
        if abs(phi - s_guess) > window:
            break
        if abs(step) < tol:
            return phi
    return golden_section_position(path, r, s_guess, window)


def path_position(
    path: Path,
    r: ArrayLike,
    s_guess: float,
    window: float = 0.02,
    method: str = "newton",
) -> float:
    """Path position of eq. (4) near ``s_guess`` by ``method`` ('newton' or 'golden').

    Parameters
    ----------
    path : Path
        The reference path ``p(phi)``.
    r : array_like, shape (dim,)
        Position of the system.
    s_guess : float
        Previous path position; centre of the bracket (not wrapped).
    window : float
        Half-width of the bracket in path variable.
    method : {'newton', 'golden'}
        :func:`newton_position` or :func:`golden_section_position` (the paper's).

    Returns
    -------
    float
        The path position, continuous with ``s_guess``.

    Raises
    ------
    ValueError
        If ``method`` is unknown.
    """
    if method == "newton":
        return newton_position(path, r, s_guess, window)
    if method == "golden":
        return golden_section_position(path, r, s_guess, window)
    raise ValueError(f"unknown projection method {method!r}; use 'newton' or 'golden'")


def track_path_positions(
    path: Path,
    positions: ArrayLike,
    s_start: float,
    window: float = 0.02,
    method: str = "newton",
) -> NDArray[np.float64]:
    """Path positions of a sampled trajectory, each bracket following the previous result.

    This is what a lab uses for a lap it logged without path positions. The result is
    continuous (unwrapped): it rises past 1 at the end of a lap instead of wrapping to 0.

    Parameters
    ----------
    path : Path
        The reference path the lap was flown on.
    positions : array_like, shape (M, dim)
        Positions ``r`` of the samples, in time order.
    s_start : float
        Expected path position of the first sample (centre of its bracket).
    window : float
        Half-width of each bracket in path variable; the system must move less than this
        along the path between samples.
    method : {'newton', 'golden'}
        Minimiser, as in :func:`path_position`.

    Returns
    -------
    ndarray, shape (M,)
        Path positions of the samples, unwrapped.
    """
    positions = np.asarray(positions, dtype=float)
    out = np.empty(len(positions))
    s = float(s_start)
    for i, r in enumerate(positions):
        s = path_position(path, r, s, window, method)
        out[i] = s
    return out


def project_points(
    path: Path,
    points: ArrayLike,
    s_guess: ArrayLike,
    window: float = 0.02,
    tol: float = 1e-12,
    max_iter: int = 12,
) -> NDArray[np.float64]:
    """Path positions of many points at once, each near its own guess (vectorised Newton).

    Points whose Newton iteration does not settle inside their bracket fall back to
    :func:`golden_section_position` one by one. Paths with a compiled representation use
    the compiled kernel (the same algorithm, about 20 times faster).

    Parameters
    ----------
    path : Path
    points : array_like, shape (K, dim)
        Positions to project.
    s_guess : array_like, shape (K,)
        A guess of each point's path position; the search stays within ``window`` of it.
    window : float
        Half-width of each bracket, in path variable.
    tol : float
        Newton stops when its step in phi is below this (numpy form; the compiled kernel
        uses 1e-13).
    max_iter : int
        Newton iterations before the golden-section fallback (numpy form).

    Returns
    -------
    ndarray, shape (K,)
        Path positions phi of eq. (4), each within ``window`` of its guess.
    """
    P = np.asarray(points, dtype=float)
    guess = np.asarray(s_guess, dtype=float)
    try:
        kind, params, coef = path.kernel_spec()
    except NotImplementedError:
        pass
    else:
        from .kernels import project_points_on_path

        return project_points_on_path(kind, params, np.ascontiguousarray(coef),
                                      np.ascontiguousarray(P), np.ascontiguousarray(guess),
                                      float(window))
    phi = guess.copy()
    done = np.zeros(len(phi), dtype=bool)
    for _ in range(max_iter):
        p, d1, d2 = path.evaluate_all(phi)
        d = P - p
        grad = -np.sum(d * d1, axis=1)
        curv = np.sum(d1 * d1, axis=1) - np.sum(d * d2, axis=1)
        step = np.where(curv > 0, grad / np.where(curv > 0, curv, 1.0), 0.0)
        phi = np.where(done, phi, phi - step)
        done |= (np.abs(step) < tol) & (curv > 0)  # not a minimum where curvature <= 0
        if done.all():
            break
    bad = ~done | (np.abs(phi - guess) > window)
    for i in np.flatnonzero(bad):
        phi[i] = golden_section_position(path, P[i], float(guess[i]), window)
    return phi


def path_rate(path: Path, r: ArrayLike, r_dot: ArrayLike, s: ArrayLike) -> NDArray[np.float64]:
    """ds/dt of eq. (6): ``(r_dot . p'(s)) / (|p'(s)|^2 - (r - p(s)) . p''(s))``.

    Vectorised over leading axes of ``r``, ``r_dot`` and ``s``. ``s`` must be the path
    position of ``r`` (the stationarity condition is used in the derivation).

    Parameters
    ----------
    path : Path
        The reference path ``p(phi)``.
    r : array_like, shape (..., dim)
        Positions of the system (m).
    r_dot : array_like, shape (..., dim)
        Their velocities (m/s).
    s : array_like, shape (...)
        Path positions of ``r`` (eq. 4).

    Returns
    -------
    ndarray, shape (...)
        ``ds/dt`` (path variable per second).
    """
    r = np.asarray(r, dtype=float)
    p, d1, d2 = path.evaluate_all(s)
    numerator = np.sum(np.asarray(r_dot) * d1, axis=-1)
    curvature = np.sum(d1 * d1, axis=-1) - np.sum((r - p) * d2, axis=-1)
    return numerator / curvature
