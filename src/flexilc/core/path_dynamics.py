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

import numpy as np
from numpy.typing import NDArray

from .paths import Path
from .plant import Plant

__all__ = ["path_dynamics", "path_jacobians"]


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
    """``g(x, u; s) = f(x, u) (ds/dt)^-1`` of eqs. (5) and (7), vectorised over leading axes."""
    x = np.asarray(x, dtype=float)
    f = plant.dynamics(x, np.asarray(u, dtype=float))
    _, _, _, a, den = _path_terms(plant, path, x, f, np.asarray(s, dtype=float))
    return f * (den / a)[..., None]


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
    """
    x = np.asarray(x, dtype=float)
    u = np.asarray(u, dtype=float)
    s = np.asarray(s, dtype=float)
    f = plant.dynamics(x, u)
    dfdx, dfdu = plant.evaluate_jacobians(x, u)
    idx, t, k, a, den = _path_terms(plant, path, x, f, s)
    rho = den / a
    # t^T C df/dx and t^T C df/du: rows of the position states weighted by the tangent
    t_dfdx = np.einsum("...l,...lj->...j", t, dfdx[..., idx, :])
    t_dfdu = np.einsum("...l,...lj->...j", t, dfdu[..., idx, :])
    drho_dx = -(den / a**2)[..., None] * t_dfdx
    drho_dx[..., idx] -= k / a[..., None]
    drho_du = -(den / a**2)[..., None] * t_dfdu
    A = rho[..., None, None] * dfdx + f[..., :, None] * drho_dx[..., None, :]
    B = rho[..., None, None] * dfdu + f[..., :, None] * drho_du[..., None, :]
    return A, B
