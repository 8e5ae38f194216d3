"""Path-domain dynamics x' = g(x, u; s) (eqs. 5, 7) and their Jacobians A(s), B(s) (eq. 12).

With ``r = C x`` the position states, ``t = p'(s)`` and ``k = p''(s)``, eq. (6) reads

    ds/dt = sigma(x, u; s) = (C f . t) / (|t|^2 - (C x - p(s)) . k)

and g = f / sigma. In the path domain ``s`` is the independent variable: the path point and
its derivatives are evaluated at the *given* ``s`` (the ODE in ``s`` is non-autonomous), which
is what keeps the foot-point condition ``(C x - p(s)) . t = 0`` invariant along solutions.
The Jacobians follow by the chain rule from ``df/dx`` and ``df/du``:

    dg/dx = rho df/dx + f (d rho/dx),   rho = den / a,  a = C f . t,  den = |t|^2 - (C x - p) . k
    d rho/dx = -(k^T C) / a - den / a^2 (t^T C df/dx)
    dg/du = rho df/du - f (den / a^2) (t^T C df/du)

so they inherit the accuracy of ``df/dx`` (analytic or complex step, i.e. machine precision).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from .compiled import kernel
from .errors import FlexILCError, PathSpeedError
from .paths import Path
from .plant import Plant

__all__ = ["path_dynamics", "path_jacobians", "check_path_speed"]


def _path_terms(plant: Plant, path: Path, x: NDArray, f: NDArray, s: NDArray):
    idx = list(plant.position_indices)
    r = x[..., idx]
    p, t, k = path.evaluate_all(s)
    a = np.sum(f[..., idx] * t, axis=-1)  # r_dot . p'
    den = np.sum(t * t, axis=-1) - np.sum((r - p) * k, axis=-1)
    return idx, t, k, a, den


def path_dynamics(
    plant: Plant, path: Path, x: NDArray, u: NDArray, s: NDArray
) -> NDArray[np.float64]:
    """``g(x, u; s) = f(x, u) (ds/dt)^-1`` of eqs. (5) and (7), vectorised over leading axes.

    Parameters
    ----------
    plant : Plant
        Supplies ``f`` and the position states ``r = C x``.
    path : Path
        The reference path that defines s.
    x : ndarray, shape (..., n)
        States.
    u : ndarray, shape (..., m)
        Inputs.
    s : ndarray, shape (...)
        Path positions at which ``p(s)`` and its derivatives are evaluated (the path
        position of ``x``, for the foot-point condition to hold).

    Returns
    -------
    ndarray, shape (..., n)
        ``dx/ds``; not finite where the motion is perpendicular to the path.
    """
    x = np.asarray(x, dtype=float)
    f = plant.dynamics(x, np.asarray(u, dtype=float))
    _, _, _, a, den = _path_terms(plant, path, x, f, np.asarray(s, dtype=float))
    return f * (den / a)[..., None]


def check_path_speed(sigma: NDArray, s: NDArray, what: str) -> None:
    """Raise :class:`PathSpeedError` unless every ``sigma`` is positive.

    Parameters
    ----------
    sigma : ndarray
        ``ds/dt`` (eq. 6) at the path positions ``s``.
    s : ndarray
        Those positions.
    what : str
        What is checked, for the message (e.g. 'lap objective').

    Raises
    ------
    PathSpeedError
        At the smallest (or a NaN) ``sigma``, named with its path position.
    """
    if np.all(sigma > 0):
        return
    q = int(np.argmin(np.where(np.isnan(sigma), -np.inf, sigma)))
    raise PathSpeedError(f"{what}: ds/dt = {sigma[q]:.3g} at s={s[q]:.4f} is not positive "
                         f"(the lap does not move forward along its path there): its time "
                         f"is undefined", float(s[q]), float(sigma[q]))


def path_jacobians(
    plant: Plant, path: Path, x: NDArray, u: NDArray, s: NDArray
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Path-varying Jacobians ``A(s) = dg/dx`` and ``B(s) = dg/du`` of eq. (12).

    Parameters
    ----------
    plant : Plant
    path : Path
        The reference path the lap was flown on (defines s).
    x, u : ndarray, shapes (N, n) and (N, m)
        Nominal states and inputs re-parameterised at path positions ``s``.
    s : ndarray, shape (N,)

    Returns
    -------
    A : ndarray, shape (N, n, n)
    B : ndarray, shape (N, n, m)

    Raises
    ------
    FlexILCError
        Where the Jacobians are NaN or inf, or the motion is perpendicular to the path.
    PathSpeedError
        Where ``ds/dt`` (eq. 6) is not positive: the motion runs backwards along the path
        there, or lies beyond its centre of curvature.
    """
    x = np.ascontiguousarray(x, dtype=float)
    u = np.asarray(u, dtype=float)
    s = np.asarray(s, dtype=float)
    f = plant.dynamics(x, u)
    dfdx, dfdu = plant.evaluate_jacobians(x, u)
    idx = np.asarray(plant.position_indices, dtype=np.intp)
    p, t, k = (np.ascontiguousarray(a, dtype=float) for a in path.evaluate_all(s))
    A, B, alignment, first_bad = _chain_rule(np.ascontiguousarray(f, dtype=float),
                                  np.ascontiguousarray(dfdx, dtype=float),
                                  np.ascontiguousarray(dfdu, dtype=float), x, p, t, k, idx)
    if first_bad >= 0:
        q = first_bad
        raise FlexILCError(f"path-domain Jacobians undefined at s={s[q]:.4f}: the plant's "
                           f"dynamics or Jacobians are NaN or inf there")
    # eq. (5) divides by ds/dt; a velocity normal to the path makes g and its Jacobians blow
    # up (1e-9: far below any lap that re-parameterises, far above rounding)
    if not np.all(np.abs(alignment) > 1e-9):
        q = int(np.argmax(~(np.abs(alignment) > 1e-9)))
        raise FlexILCError(f"path-domain Jacobians undefined at s={s[q]:.4f}: the motion is "
                           f"perpendicular to the path there, or the path has no tangent "
                           f"(cosine between r_dot and p'(s) is {alignment[q]:.2e})")
    # and forward along it: ds/dt = (r_dot . p') / den > 0 (eq. 6); a lap that runs
    # backwards (or beyond the centre of curvature) at a step has no path-domain model there
    den = np.sum(t * t, axis=1) - np.sum((x[:, idx] - p) * k, axis=1)
    backwards = (alignment < 0) | ~(den > 0)
    if backwards.any():
        q = int(np.argmax(backwards))
        check_path_speed(np.array([float(f[q, idx] @ t[q]) / den[q]]), s[q:q + 1],
                         "path-domain model")
    return A, B


@kernel(error_model="numpy")  # 0/0 -> nan, named by the caller
def _chain_rule(f, dfdx, dfdu, x, p, t, k, idx):  # pragma: no cover - compiled
    """A = dg/dx and B = dg/du from f, df/dx, df/du and the path terms (module docstring).

    One pass over the steps; the numpy form of the same expressions made ~15 temporaries
    of shape (N, n, n), which cost more than the arithmetic at N = 200.
    """
    N, n = f.shape
    m = dfdu.shape[2]
    d = idx.shape[0]
    A = np.empty((N, n, n))
    B = np.empty((N, n, m))
    alignment = np.empty(N)  # cosine between r_dot and p'
    drho_dx = np.empty(n)
    drho_du = np.empty(m)
    first_bad = -1  # first step where f or its Jacobians are not finite
    for q in range(N):
        if first_bad < 0:
            ok = True
            for i in range(n):
                ok = ok and math.isfinite(f[q, i])
                for j in range(n):
                    ok = ok and math.isfinite(dfdx[q, i, j])
                for j in range(m):
                    ok = ok and math.isfinite(dfdu[q, i, j])
            if not ok:
                first_bad = q
        a = 0.0  # r_dot . p'
        den = 0.0  # |p'|^2 - (r - p) . p''
        for e in range(d):
            a += f[q, idx[e]] * t[q, e]
            den += t[q, e] * t[q, e] - (x[q, idx[e]] - p[q, e]) * k[q, e]
        norm_v = 0.0
        norm_t = 0.0
        for e in range(d):
            norm_v += f[q, idx[e]] * f[q, idx[e]]
            norm_t += t[q, e] * t[q, e]
        # sqrt of each factor: the product under- or overflows for extreme scales; NaN stays
        alignment[q] = a / (math.sqrt(norm_v) * math.sqrt(norm_t))
        rho = den / a
        c = -den / (a * a)
        for j in range(n):
            acc = 0.0
            for e in range(d):
                acc += t[q, e] * dfdx[q, idx[e], j]
            drho_dx[j] = c * acc
        for e in range(d):
            drho_dx[idx[e]] -= k[q, e] / a
        for j in range(m):
            acc = 0.0
            for e in range(d):
                acc += t[q, e] * dfdu[q, idx[e], j]
            drho_du[j] = c * acc
        for i in range(n):
            for j in range(n):
                A[q, i, j] = rho * dfdx[q, i, j] + f[q, i] * drho_dx[j]
            for j in range(m):
                B[q, i, j] = rho * dfdu[q, i, j] + f[q, i] * drho_du[j]
    return A, B, alignment, first_bad
