"""The lifted system dx = G du + Phi dx_0 (eqs. 15-19), and its O(N) sweeps.

**Index convention (a deviation from the printed eq. 19).** With
``dx_{q+1} = A_q dx_q + B_q du_q`` (eq. 15) for q = 0..N-1, the input ``du_j`` first acts on
``dx_{j+1}``, and

    G_{i,j} = A_{i-1} A_{i-2} ... A_{j+1} B_j   for i > j + 1,
    G_{j+1,j} = B_j,                             G_{i,j} = 0 for i <= j,

with block rows i = 1..N and block columns j = 0..N-1. The printed eq. (19) puts ``B_i`` on
the diagonal and ``A_i ... A_j B_i`` below it, which is not what stepping eq. (15) gives (the
test suite checks G against the recursion). ``Phi_i = A_{i-1} ... A_0`` is the free response
to a nonzero ``dx_0``, which the paper sets to zero; in continuous operation the next lap
starts where the last one ended, and using the actual start deviation improves the
prediction.

The LP needs only a few linear functionals of dx (the objective, the waypoint rows, the
terminal windows), never all of G. Each functional ``l(dx) = sum_i w_i . dx_i`` equals
``sum_j c_j . du_j + c_0 . dx_0`` with ``c`` from one backward (adjoint) sweep

    lambda_N = w_N,   lambda_i = w_i + A_i^T lambda_{i+1},   c_j = B_j^T lambda_{j+1},

and all functionals share the sweep: O(N) time and memory instead of O(N^2).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from .compiled import kernel

__all__ = [
    "lifted_matrix",
    "free_response_matrix",
    "propagate",
    "adjoint_functionals",
]


def lifted_matrix(Ad: NDArray[np.float64], Bd: NDArray[np.float64]) -> NDArray[np.float64]:
    """The full lifted matrix G of eqs. (18-19), causal indices (see module docstring).

    Built block-row by block-row, ``row_{i+1} = A_i row_i`` with ``B_i`` appended: N
    vectorised products, O(N^2 n^2 m) work and O(N^2 n m) memory, no O(N^3) loop.

    Parameters
    ----------
    Ad : ndarray, shape (N, n, n)
    Bd : ndarray, shape (N, n, m)

    Returns
    -------
    ndarray, shape (N n, N m)
        Block row ``i - 1`` maps ``du`` to ``dx_i`` for i = 1..N.
    """
    N, n, m = Bd.shape
    G = np.zeros((N, n, N, m))
    row = np.zeros((n, N, m))
    for i in range(N):
        row = np.tensordot(Ad[i], row, axes=(1, 0))
        row[:, i, :] = Bd[i]
        G[i] = row
    return G.reshape(N * n, N * m)


def free_response_matrix(Ad: NDArray[np.float64]) -> NDArray[np.float64]:
    """``Phi`` with block rows ``Phi_i = A_{i-1} ... A_0`` for i = 1..N, shape (N n, n).

    Parameters
    ----------
    Ad : ndarray, shape (N, n, n)
        Discrete state matrices ``A_q`` (eq. 13).

    Returns
    -------
    ndarray, shape (N n, n)
        Block row ``i - 1`` maps ``dx_0`` to ``dx_i`` for i = 1..N (the free response).
    """
    N, n, _ = Ad.shape
    Phi = np.empty((N, n, n))
    current = np.eye(n)
    for i in range(N):
        current = Ad[i] @ current
        Phi[i] = current
    return Phi.reshape(N * n, n)


@kernel
def _propagate(Ad, Bd, du, dx0):  # pragma: no cover - compiled
    N, n, m = Bd.shape
    dx = np.empty((N + 1, n))
    for a in range(n):  # a loop, not dx[0] = dx0: numba compiles slice assignment slowly (2 s)
        dx[0, a] = dx0[a]
    for q in range(N):
        for a in range(n):
            acc = 0.0
            for b in range(n):
                acc += Ad[q, a, b] * dx[q, b]
            for b in range(m):
                acc += Bd[q, a, b] * du[q, b]
            dx[q + 1, a] = acc
    return dx


def propagate(
    Ad: NDArray[np.float64],
    Bd: NDArray[np.float64],
    du: NDArray[np.float64],
    dx0: NDArray[np.float64] | None = None,
) -> NDArray[np.float64]:
    """Forward sweep of eq. (15): ``dx`` of shape (N+1, n) from ``du`` (N, m) and ``dx_0``.

    ``G du + Phi dx_0`` without forming G: O(N) time and memory.

    Parameters
    ----------
    Ad : ndarray, shape (N, n, n)
        Discrete state matrices ``A_q`` (eq. 13).
    Bd : ndarray, shape (N, n, m)
        Discrete input matrices ``B_q`` (eq. 14).
    du : array_like, shape (N, m)
        Input corrections on the N path steps (any shape with N m entries, read row-major).
    dx0 : array_like, shape (n,), optional
        Start deviation ``dx_0``; zero (as in the paper) if omitted.

    Returns
    -------
    ndarray, shape (N+1, n)
        ``dx_q`` for q = 0..N; row 0 is ``dx_0``.
    """
    N, n, m = Bd.shape
    du = np.ascontiguousarray(np.asarray(du, dtype=float).reshape(N, m))
    dx0 = np.zeros(n) if dx0 is None else np.ascontiguousarray(dx0, dtype=float)
    return _propagate(np.ascontiguousarray(Ad), np.ascontiguousarray(Bd), du, dx0)


@kernel
def _adjoint(Ad, Bd, weights):  # pragma: no cover - compiled
    N, n, m = Bd.shape
    R = weights.shape[2]
    cu = np.empty((N, m, R))
    lam = weights[N].copy()  # lambda_N, shape (n, R)
    new = np.empty((n, R))
    for j in range(N - 1, -1, -1):
        # c_j = B_j^T lambda_{j+1}
        for b in range(m):
            for r in range(R):
                acc = 0.0
                for a in range(n):
                    acc += Bd[j, a, b] * lam[a, r]
                cu[j, b, r] = acc
        # lambda_j = w_j + A_j^T lambda_{j+1}
        for b in range(n):
            for r in range(R):
                acc = weights[j, b, r]
                for a in range(n):
                    acc += Ad[j, a, b] * lam[a, r]
                new[b, r] = acc
        lam, new = new, lam  # swap buffers: no allocation per step
    return cu, lam


def adjoint_functionals(
    Ad: NDArray[np.float64], Bd: NDArray[np.float64], weights: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Coefficients of R linear functionals of the lifted state, by one backward sweep.

    Parameters
    ----------
    Ad, Bd : ndarrays, shapes (N, n, n) and (N, n, m)
    weights : ndarray, shape (N+1, n, R)
        Functional r is ``sum_i weights[i, :, r] . dx_i``.

    Returns
    -------
    input_coefficients : ndarray, shape (R, N, m)
        ``c_j`` such that the functional is ``sum_j c_j . du_j + c_0 . dx_0``.
    initial_coefficients : ndarray, shape (R, n)
        ``c_0``, the sensitivity to the start deviation ``dx_0``.
    """
    cu, c0 = _adjoint(
        np.ascontiguousarray(Ad), np.ascontiguousarray(Bd), np.ascontiguousarray(weights)
    )
    return np.transpose(cu, (2, 0, 1)), c0.T
