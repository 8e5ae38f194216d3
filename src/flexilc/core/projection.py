"""Path position s = argmin_phi d(r, p(phi)) (eq. 4) and its rate ds/dt (eq. 6).

A figure-8 crosses itself, so the global minimiser is ambiguous at the crossing. The path
position is therefore always sought on a *local bracket* around the previous value, which
follows the system along the path.

Two minimisers are provided, each written once as a compiled kernel
(:mod:`flexilc.core.kernels`) that these functions call:

* :func:`golden_section_position` -- the method of the paper (Section III.B);
* :func:`newton_position` -- Newton's method on the stationarity condition
  ``(r - p(phi)) . p'(phi) = 0``, warm-started from the previous value, guarded by the
  bracket and falling back to golden section. Two or three iterations reach 1e-12 in phi.

We minimise the squared distance ``D = |r - p|^2 / 2``; it has the same minimiser as the
distance and is smooth on the path itself, and its derivatives give eq. (6) unchanged
(the factors ``1/d`` cancel at the minimiser).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .kernels import (
    golden_on_path,
    project_on_path,
    project_points_on_path,
    track_on_path,
)
from .paths import Path

__all__ = [
    "golden_section_position",
    "newton_position",
    "path_position",
    "track_path_positions",
    "path_rate",
    "project_points",
    "max_distance_from_path",
]

# rounding of a computed distance (points ~1e2 from the origin: ~1e-14); the screen of
# max_distance_from_path keeps a sample whose bound is within this of the maximum
_DISTANCE_ROUNDING = 1e-9



def _spec(path: Path):
    kind, params, coef = path.kernel_spec()
    return (kind, np.ascontiguousarray(params, dtype=float),
            np.ascontiguousarray(coef, dtype=float))


def _point(path: Path, r: ArrayLike) -> NDArray[np.float64]:
    r = np.ascontiguousarray(r, dtype=float)
    if r.shape != (path.dim,):
        raise ValueError(f"a point on a {path.dim}-D path needs shape ({path.dim},), "
                         f"got {r.shape}")
    return r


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
    if not (window > 0 and tol > 0):
        raise ValueError("window and tol must be positive")
    kind, params, coef = _spec(path)
    return float(golden_on_path(kind, params, coef, _point(path, r), float(s_guess),
                                float(window), float(tol)))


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
    if not (window > 0 and tol > 0) or max_iter < 0:
        raise ValueError("window and tol must be positive and max_iter non-negative")
    kind, params, coef = _spec(path)
    p, d1, d2 = np.empty(path.dim), np.empty(path.dim), np.empty(path.dim)
    return float(project_on_path(kind, params, coef, _point(path, r), float(s_guess),
                                 float(window), p, d1, d2, float(tol), int(max_iter)))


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
    if method not in ("newton", "golden"):
        raise ValueError(f"unknown projection method {method!r}; use 'newton' or 'golden'")
    if not window > 0:
        raise ValueError("window must be positive")
    positions = np.ascontiguousarray(positions, dtype=float)
    if positions.ndim != 2 or positions.shape[1] != path.dim:
        raise ValueError(f"positions must have shape (M, {path.dim}), got {positions.shape}")
    kind, params, coef = _spec(path)
    return track_on_path(kind, params, coef, positions, float(s_start), float(window),
                         method == "golden")


def project_points(
    path: Path,
    points: ArrayLike,
    s_guess: ArrayLike,
    window: float = 0.02,
    tol: float = 1e-13,
    max_iter: int = 8,
) -> NDArray[np.float64]:
    """Path positions of many points at once, each near its own guess.

    :func:`newton_position` point by point in one compiled pass; points whose Newton
    iteration does not settle inside their bracket fall back to golden section.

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
        Newton stops when its step in phi is below this.
    max_iter : int
        Newton iterations before the golden-section fallback.

    Returns
    -------
    ndarray, shape (K,)
        Path positions phi of eq. (4), each within ``window`` of its guess.
    """
    P = np.ascontiguousarray(points, dtype=float)
    guess = np.ascontiguousarray(s_guess, dtype=float)
    if P.ndim != 2 or P.shape[1] != path.dim or guess.shape != (P.shape[0],):
        raise ValueError(f"points must have shape (K, {path.dim}) and s_guess (K,), got "
                         f"{P.shape} and {guess.shape}")
    kind, params, coef = _spec(path)
    return project_points_on_path(kind, params, coef, P, guess, float(window), float(tol),
                                  int(max_iter))


def max_distance_from_path(
    path: Path,
    positions: ArrayLike,
    s_guess: ArrayLike,
    window: float = 0.02,
) -> float:
    """Largest distance of ``positions`` from ``path``, each projected near its guess (eq. 4).

    The value is ``max_i |r_i - p(phi_i)|`` with ``phi_i`` the projection of ``r_i`` on the
    bracket ``[g_i - window, g_i + window]`` (:func:`project_points`), computed without
    projecting every sample: the distance at the guess, ``|r_i - p(g_i)|``, bounds the
    distance at the bracket's minimiser from above, so only the samples whose bound reaches
    the exact distance of the sample with the largest bound can hold the maximum, and only
    they are projected (a handful of a lap's thousands of samples when the guesses are
    near: 0.1 ms instead of 1.3 ms for a 2,800-sample AWE lap). The result is the same
    minimiser's, so it equals projecting every sample to rounding.

    Parameters
    ----------
    path : Path
        The path, e.g. the nominal path of a case.
    positions : array_like, shape (M, dim)
        Positions ``r_i`` (path length unit), M >= 1.
    s_guess : array_like, shape (M,)
        A guess ``g_i`` of each sample's path position on ``path`` (e.g. its path position
        on a reference path near ``path``); the bracket's centre.
    window : float
        Half-width of each bracket (path variable), > 0.

    Returns
    -------
    float
        The largest distance (path length unit).

    Raises
    ------
    ValueError
        If the shapes do not fit, there is no sample or ``window`` is not positive.
    """
    P = np.ascontiguousarray(positions, dtype=float)
    guess = np.ascontiguousarray(s_guess, dtype=float)
    if P.ndim != 2 or P.shape[1] != path.dim:
        raise ValueError(f"positions must have shape (M, {path.dim}), got {P.shape}")
    if guess.shape != (P.shape[0],):
        raise ValueError(f"s_guess must have shape ({P.shape[0]},), got {guess.shape}")
    if P.shape[0] == 0:
        raise ValueError("max_distance_from_path needs at least one position")
    if not window > 0:
        raise ValueError(f"window must be positive, got {window}")
    kind, params, coef = _spec(path)
    window = float(window)
    bound = np.linalg.norm(P - path.evaluate(guess), axis=1)

    def distances(rows):
        # the kernel's own defaults (tol, max_iter): the signature the ILC update loads
        phi = project_points_on_path(kind, params, coef, P[rows], guess[rows], window)
        return np.linalg.norm(P[rows] - path.evaluate(phi), axis=1)

    first = int(np.argmax(bound))
    floor = float(distances(np.array([first]))[0])
    candidates = np.flatnonzero(bound >= floor - _DISTANCE_ROUNDING)
    return max(floor, float(np.max(distances(candidates))))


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
