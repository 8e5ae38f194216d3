"""Zero-order-hold discretisation in the path domain (eqs. 13-14).

``A_q = exp(A(s_q) ds)`` and ``B_q = int_0^ds exp(A(s_q) tau) dtau B(s_q)`` are the blocks of
the exponential of the augmented matrix ``[[A, B], [0, 0]] ds`` (Van Loan). All N steps are
exponentiated in one call of :func:`expm_batch`.

Why not ``scipy.linalg.expm``: on a stack of 200 5x5 matrices it took 1.3-1.6 ms on the
development machine, most of the ILC update budget. :func:`expm_batch` is the same algorithm
(scaling and squaring with a Pade approximant, Higham 2005) in one compiled loop over the
stack; a numpy version vectorised over the stack took 0.27 ms, mostly the overhead of ~40
array operations on 5x5 slices, the compiled loop 0.18 ms (about 6 matrix products and one
5x5 solve per matrix). It agrees with SciPy to ~1e-14 relative (tests).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit
from numpy.typing import NDArray

__all__ = ["expm_batch", "zoh_discretize"]

# Higham (2005), Table 2.3: largest 1-norm for which Pade degree m is accurate to unit roundoff.
_THETA = {3: 1.495585217958292e-2, 5: 2.539398330063230e-1, 7: 9.504178996162932e-1,
          9: 2.097847961257068e0, 13: 5.371920351148152e0}
_PADE = {
    3: (120.0, 60.0, 12.0, 1.0),
    5: (30240.0, 15120.0, 3360.0, 420.0, 30.0, 1.0),
    7: (17297280.0, 8648640.0, 1995840.0, 277200.0, 25200.0, 1512.0, 56.0, 1.0),
    9: (17643225600.0, 8821612800.0, 2075673600.0, 302702400.0, 30270240.0,
        2162160.0, 110880.0, 3960.0, 90.0, 1.0),
    13: (64764752532480000.0, 32382376266240000.0, 7771770303897600.0,
         1187353796428800.0, 129060195264000.0, 10559470521600.0, 670442572800.0,
         33522128640.0, 1323241920.0, 40840800.0, 960960.0, 16380.0, 182.0, 1.0),
}


_THETA_TABLE = np.array([_THETA[d] for d in (3, 5, 7, 9, 13)])
_PADE_TABLE = np.zeros((5, 14))
for _row, _degree in enumerate((3, 5, 7, 9, 13)):
    _PADE_TABLE[_row, : _degree + 1] = _PADE[_degree]


@njit(cache=True, inline="always")
def _matmul(X, Y, out):  # pragma: no cover - compiled
    """``out = X @ Y`` for small square matrices (``out`` must not alias X or Y)."""
    k = X.shape[0]
    for i in range(k):
        for j in range(k):
            out[i, j] = 0.0
        for c in range(k):
            x = X[i, c]
            if x != 0.0:
                for j in range(k):
                    out[i, j] += x * Y[c, j]


@njit(cache=True, inline="always")
def _solve(Q, R, X, work):  # pragma: no cover - compiled
    """``X = Q^-1 R`` by Gaussian elimination with partial pivoting (Q and R are overwritten)."""
    k = Q.shape[0]
    for col in range(k):
        piv = col
        big = abs(Q[col, col])
        for row in range(col + 1, k):
            if abs(Q[row, col]) > big:
                big = abs(Q[row, col])
                piv = row
        if piv != col:
            for j in range(k):
                work[j] = Q[col, j]
                Q[col, j] = Q[piv, j]
                Q[piv, j] = work[j]
                work[j] = R[col, j]
                R[col, j] = R[piv, j]
                R[piv, j] = work[j]
        for row in range(col + 1, k):
            factor = Q[row, col] / Q[col, col]
            if factor != 0.0:
                for j in range(col, k):
                    Q[row, j] -= factor * Q[col, j]
                for j in range(k):
                    R[row, j] -= factor * R[col, j]
    for col in range(k - 1, -1, -1):
        for j in range(k):
            acc = R[col, j]
            for i in range(col + 1, k):
                acc -= Q[col, i] * X[i, j]
            X[col, j] = acc / Q[col, col]


@njit(cache=True)
def _expm_stack(M, theta, pade):  # pragma: no cover - compiled
    """``exp(M[b])`` for each b: scaling and squaring with a Pade approximant (Higham 2005).

    Each matrix gets the lowest Pade degree accurate to unit roundoff for its own 1-norm,
    and, at degree 13, its own number of squarings.
    """
    batch, k, _ = M.shape
    E = np.empty_like(M)
    A = np.empty((k, k))
    A2 = np.empty((k, k))
    A4 = np.empty((k, k))
    A6 = np.empty((k, k))
    P = np.empty((k, k))
    T = np.empty((k, k))
    U = np.empty((k, k))
    V = np.empty((k, k))
    Q = np.empty((k, k))
    R = np.empty((k, k))
    X = np.empty((k, k))
    work = np.empty(k)
    for b in range(batch):
        norm = 0.0
        for j in range(k):
            col = 0.0
            for i in range(k):
                col += abs(M[b, i, j])
            norm = max(norm, col)
        row = 4
        for d in range(4):
            if norm <= theta[d]:
                row = d
                break
        squarings = 0
        if row == 4 and norm > theta[4]:
            squarings = int(math.ceil(math.log2(norm / theta[4])))
        scale = 2.0 ** -squarings
        for i in range(k):
            for j in range(k):
                A[i, j] = M[b, i, j] * scale
        _matmul(A, A, A2)
        c = pade[row]
        if row < 4:
            # V = sum c_2j A^2j, U = A sum c_2j+1 A^2j
            for i in range(k):
                for j in range(k):
                    one = 1.0 if i == j else 0.0
                    P[i, j] = one
                    V[i, j] = c[0] * one
                    T[i, j] = c[1] * one
            for j2 in range(2, 2 * row + 4, 2):
                _matmul(P, A2, A4)  # A4 is scratch here: the next even power
                for i in range(k):
                    for j in range(k):
                        P[i, j] = A4[i, j]
                        V[i, j] += c[j2] * P[i, j]
                        T[i, j] += c[j2 + 1] * P[i, j]
            _matmul(A, T, U)
        else:
            _matmul(A2, A2, A4)
            _matmul(A4, A2, A6)
            for i in range(k):
                for j in range(k):
                    P[i, j] = c[13] * A6[i, j] + c[11] * A4[i, j] + c[9] * A2[i, j]
            _matmul(A6, P, T)
            for i in range(k):
                for j in range(k):
                    one = 1.0 if i == j else 0.0
                    T[i, j] += c[7] * A6[i, j] + c[5] * A4[i, j] + c[3] * A2[i, j] + c[1] * one
            _matmul(A, T, U)
            for i in range(k):
                for j in range(k):
                    P[i, j] = c[12] * A6[i, j] + c[10] * A4[i, j] + c[8] * A2[i, j]
            _matmul(A6, P, V)
            for i in range(k):
                for j in range(k):
                    one = 1.0 if i == j else 0.0
                    V[i, j] += c[6] * A6[i, j] + c[4] * A4[i, j] + c[2] * A2[i, j] + c[0] * one
        for i in range(k):
            for j in range(k):
                Q[i, j] = V[i, j] - U[i, j]
                R[i, j] = V[i, j] + U[i, j]
        _solve(Q, R, X, work)
        for _ in range(squarings):
            _matmul(X, X, T)
            for i in range(k):
                for j in range(k):
                    X[i, j] = T[i, j]
        for i in range(k):
            for j in range(k):
                E[b, i, j] = X[i, j]
    return E


def expm_batch(M: NDArray[np.float64]) -> NDArray[np.float64]:
    """Matrix exponential of each matrix in a stack ``M`` of shape ``(..., k, k)``.

    Scaling and squaring with a Pade approximant (Higham 2005): each matrix gets the lowest
    degree in {3, 5, 7, 9, 13} that is accurate to unit roundoff for its 1-norm, and at
    degree 13 its own number of squarings, so a few large matrices do not over-scale the rest.
    """
    M = np.asarray(M, dtype=float)
    if M.ndim < 2 or M.shape[-1] != M.shape[-2]:
        raise ValueError(f"expm_batch needs a stack of square matrices, got shape {M.shape}")
    flat = np.ascontiguousarray(M.reshape((-1,) + M.shape[-2:]))
    return _expm_stack(flat, _THETA_TABLE, _PADE_TABLE).reshape(M.shape)


def zoh_discretize(
    A: NDArray[np.float64], B: NDArray[np.float64], ds: float
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Zero-order-hold discretisation of ``dx/ds = A dx + B du`` over a step ``ds``.

    Parameters
    ----------
    A : ndarray, shape (N, n, n)
    B : ndarray, shape (N, n, m)
    ds : float
        Path step Delta_s.

    Returns
    -------
    Ad : ndarray, shape (N, n, n)
        ``exp(A ds)`` (eq. 13).
    Bd : ndarray, shape (N, n, m)
        ``int_0^ds exp(A tau) dtau B`` (eq. 14).
    """
    if ds <= 0:
        raise ValueError(f"path step ds must be positive, got {ds}")
    N, n, m = B.shape
    augmented = np.zeros((N, n + m, n + m))
    augmented[:, :n, :n] = A * ds
    augmented[:, :n, n:] = B * ds
    E = expm_batch(augmented)
    return E[:, :n, :n], E[:, :n, n:]
