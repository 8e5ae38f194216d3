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
_SCREEN_STRIDE = 32  # samples between the exact projections that correct the guesses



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
    s_start: float,
    s_guess: ArrayLike | None = None,
    window: float = 0.02,
) -> float:
    """Largest distance of a trajectory from ``path``, its samples tracked along the path.

    The value is ``max_i |r_i - p(phi_i)|`` with ``phi_i`` as :func:`track_path_positions`
    gives them (each bracket following the previous result, the first centred on
    ``s_start``). With ``s_guess`` it is computed without projecting every sample: the
    guesses are corrected by the exact projections of every 32nd sample (their error
    interpolated in between); if the corrected guesses follow the path as tracking would
    (the first within ``window`` of ``s_start``, each within ``window / 2`` of the one
    before), the distance at each bounds the sample's distance from above, and only the
    samples whose bound reaches the exact distance of the sample with the largest bound are
    projected exactly (a handful of a lap's thousands: 0.2 ms instead of 1.3 ms for an AWE
    lap of 2,800 samples). Otherwise every sample is tracked. Either way the result is the
    same minimiser's: equal to tracking every sample to rounding.

    Parameters
    ----------
    path : Path
        The path, e.g. the nominal path of a case.
    positions : array_like, shape (M, dim)
        Positions ``r_i`` (path length unit) in time order, M >= 1.
    s_start : float
        Expected path position of the first sample (centre of its bracket).
    s_guess : array_like, shape (M,), optional
        A guess of each sample's path position on ``path``, e.g. its path position on a
        reference path near ``path`` (the flexible-time ILC's references drift from the
        nominal path's parameter by up to 0.022 over the default run's 25 laps); a guess
        within ``4.5 window`` of the position suffices.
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
    if P.ndim != 2 or P.shape[1] != path.dim:
        raise ValueError(f"positions must have shape (M, {path.dim}), got {P.shape}")
    if P.shape[0] == 0:
        raise ValueError("max_distance_from_path needs at least one position")
    if not window > 0:
        raise ValueError(f"window must be positive, got {window}")
    window = float(window)
    if s_guess is not None:
        guess = np.ascontiguousarray(s_guess, dtype=float)
        if guess.shape != (P.shape[0],):
            raise ValueError(f"s_guess must have shape ({P.shape[0]},), got {guess.shape}")
        screened = _screened_max_distance(path, P, guess, float(s_start), window)
        if screened is not None:
            return screened
    phi = track_path_positions(path, P, float(s_start), window)
    return float(np.max(np.linalg.norm(P - path.evaluate(phi), axis=1)))


def _screened_max_distance(path: Path, P: NDArray, guess: NDArray, s_start: float,
                           window: float) -> float | None:
    """:func:`max_distance_from_path` from guesses; None where it must track every sample."""
    M = P.shape[0]
    kind, params, coef = _spec(path)

    def project(rows, at, half_width=window):
        # the kernel's own defaults (tol, max_iter): the signature the ILC update loads
        return project_points_on_path(kind, params, coef, P[rows], at[rows], half_width)

    # the guesses' error varies slowly along the lap: measured every _SCREEN_STRIDE samples
    # (exact projections, on wider brackets: a reference's parameter drifts by more than a
    # bracket, 0.022 by lap 25), interpolated in between
    rows = np.unique(np.append(np.arange(0, M, _SCREEN_STRIDE), M - 1))
    error = project(rows, guess, 5.0 * window) - guess[rows]
    if not np.all(np.abs(error) < 4.5 * window):  # a minimiser outside its bracket (or NaN)
        return None
    phi = guess + np.interp(np.arange(M), rows, error)
    if not (abs(phi[0] - s_start) < window and np.all(np.abs(np.diff(phi)) < 0.5 * window)):
        return None  # not where tracking from s_start would go
    # the distance at phi bounds the distance at the minimiser of phi's bracket from above
    bound = np.linalg.norm(P - path.evaluate(phi), axis=1)

    def distances(rows):
        return np.linalg.norm(P[rows] - path.evaluate(project(rows, phi)), axis=1)

    first = np.array([int(np.argmax(bound))])
    floor = float(distances(first)[0])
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
