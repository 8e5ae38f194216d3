"""Zero-order-hold discretisation in the path domain (eqs. 13-14).

``A_q = exp(A(s_q) ds)`` and ``B_q = int_0^ds exp(A(s_q) tau) dtau B(s_q)`` are the blocks of
the exponential of the augmented matrix ``[[A, B], [0, 0]] ds`` (Van Loan). All N steps are
exponentiated in one call of :func:`expm_batch`.

Why not ``scipy.linalg.expm``: on a stack of 200 5x5 matrices it took 1.3-1.6 ms on the
development machine, most of the ILC update budget. :func:`expm_batch` is the same algorithm
(scaling and squaring with a Pade approximant, Higham 2005), compiled, with the batch index
innermost so that each step of the algorithm is one vectorisable loop over the whole stack.
Measured on 200 5x5 matrices: numpy vectorised over the stack 0.27 ms (the overhead of ~40
array operations), a compiled loop matrix by matrix 0.17 ms, batch-innermost 0.07 ms. It
agrees with SciPy to ~1e-14 relative (tests).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from .compiled import kernel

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


@kernel  # called once per batch operation: inlining buys nothing, compiles 1 s longer
def _mm(X, Y, out):  # pragma: no cover - compiled
    """``out[:, :, b] = X[:, :, b] @ Y[:, :, b]`` for every b (batch innermost, contiguous)."""
    k = X.shape[0]
    B = X.shape[2]
    for i in range(k):
        for j in range(k):
            for b in range(B):
                out[i, j, b] = 0.0
        for c in range(k):
            for j in range(k):
                for b in range(B):
                    out[i, j, b] += X[i, c, b] * Y[c, j, b]


@kernel
def _solve(Q, R, X, f):  # pragma: no cover - compiled
    """``X[:, :, b] = Q[:, :, b]^-1 R[:, :, b]``, partial pivoting per b (Q, R overwritten)."""
    k = Q.shape[0]
    B = Q.shape[2]
    for col in range(k):
        for b in range(B):
            piv = col
            big = abs(Q[col, col, b])
            for row in range(col + 1, k):
                if abs(Q[row, col, b]) > big:
                    big = abs(Q[row, col, b])
                    piv = row
            if piv != col:
                for j in range(k):
                    tmp = Q[col, j, b]
                    Q[col, j, b] = Q[piv, j, b]
                    Q[piv, j, b] = tmp
                    tmp = R[col, j, b]
                    R[col, j, b] = R[piv, j, b]
                    R[piv, j, b] = tmp
        for row in range(col + 1, k):
            for b in range(B):
                f[b] = Q[row, col, b] / Q[col, col, b]
            for j in range(col, k):
                for b in range(B):
                    Q[row, j, b] -= f[b] * Q[col, j, b]
            for j in range(k):
                for b in range(B):
                    R[row, j, b] -= f[b] * R[col, j, b]
    for col in range(k - 1, -1, -1):
        for j in range(k):
            for b in range(B):
                X[col, j, b] = R[col, j, b]
            for i in range(col + 1, k):
                for b in range(B):
                    X[col, j, b] -= Q[col, i, b] * X[i, j, b]
            for b in range(B):
                X[col, j, b] /= Q[col, col, b]


@kernel
def _pade13_sum(A2, A4, A6, c, first, P, out):  # pragma: no cover - compiled
    """``out = A6 (c13 A6 + c11 A4 + c9 A2) + c7 A6 + c5 A4 + c3 A2 + c1 I`` (Higham 2005's
    degree-13 evaluation) with the odd coefficients for ``first = 1`` (U = A out) or the
    even ones ``c12 .. c0`` for ``first = 0`` (V = out); ``P`` is scratch."""
    k, _, batch = A2.shape
    for i in range(k):
        for j in range(k):
            for b in range(batch):
                P[i, j, b] = (c[first + 12] * A6[i, j, b] + c[first + 10] * A4[i, j, b]
                              + c[first + 8] * A2[i, j, b])
    _mm(A6, P, out)
    for i in range(k):
        for j in range(k):
            one = 1.0 if i == j else 0.0
            for b in range(batch):
                out[i, j, b] += (c[first + 6] * A6[i, j, b] + c[first + 4] * A4[i, j, b]
                                 + c[first + 2] * A2[i, j, b] + c[first] * one)


@kernel
def _expm_stack(M, theta, pade):  # pragma: no cover - compiled
    """``exp(M[b])`` for each b: scaling and squaring with a Pade approximant (Higham 2005).

    The degree is the lowest accurate to unit roundoff for the largest 1-norm in the stack
    (a higher degree than a matrix needs is only more accurate); at degree 13 each matrix
    gets its own number of squarings. Work arrays hold the batch index innermost, so every
    elementary operation runs over a contiguous vector of the batch.
    """
    batch, k, _ = M.shape
    norms = np.empty(batch)
    largest = 0.0
    for b in range(batch):
        norm = 0.0
        for j in range(k):
            col = 0.0
            for i in range(k):
                col += abs(M[b, i, j])
            norm = max(norm, col)
        norms[b] = norm
        largest = max(largest, norm)
    row = 4
    for d in range(4):
        if largest <= theta[d]:
            row = d
            break
    squarings = np.zeros(batch, dtype=np.int64)
    most = 0
    A = np.empty((k, k, batch))
    for b in range(batch):
        if row == 4 and norms[b] > theta[4] and norms[b] < math.inf:  # NaN/inf: no scaling
            squarings[b] = int(math.ceil(math.log2(norms[b] / theta[4])))
            most = max(most, squarings[b])
        scale = 2.0 ** -squarings[b]
        for i in range(k):
            for j in range(k):
                A[i, j, b] = M[b, i, j] * scale
    A2 = np.empty((k, k, batch))
    A4 = np.empty((k, k, batch))
    A6 = np.empty((k, k, batch))
    P = np.empty((k, k, batch))
    T = np.empty((k, k, batch))
    U = np.empty((k, k, batch))
    V = np.empty((k, k, batch))
    _mm(A, A, A2)
    c = pade[row]
    if row < 4:
        for i in range(k):
            for j in range(k):
                one = 1.0 if i == j else 0.0
                for b in range(batch):
                    P[i, j, b] = one
                    V[i, j, b] = c[0] * one
                    T[i, j, b] = c[1] * one
        for j2 in range(2, 2 * row + 4, 2):
            _mm(P, A2, A4)  # A4 is scratch: the next even power
            for i in range(k):
                for j in range(k):
                    for b in range(batch):
                        P[i, j, b] = A4[i, j, b]
                        V[i, j, b] += c[j2] * A4[i, j, b]
                        T[i, j, b] += c[j2 + 1] * A4[i, j, b]
        _mm(A, T, U)
    else:
        _mm(A2, A2, A4)
        _mm(A4, A2, A6)
        # np.int64, not a literal 1 or 0: numba compiled _pade13_sum once for each literal
        _pade13_sum(A2, A4, A6, c, np.int64(1), P, T)  # odd coefficients: U = A T
        _mm(A, T, U)
        _pade13_sum(A2, A4, A6, c, np.int64(0), P, V)  # even coefficients: V
    # Q = V - U into A2, R = V + U into A4 (scratch no longer needed)
    for i in range(k):
        for j in range(k):
            for b in range(batch):
                A2[i, j, b] = V[i, j, b] - U[i, j, b]
                A4[i, j, b] = V[i, j, b] + U[i, j, b]
    f = np.empty(batch)
    _solve(A2, A4, P, f)
    for level in range(most):
        _mm(P, P, T)
        for i in range(k):
            for j in range(k):
                for b in range(batch):
                    if squarings[b] > level:
                        P[i, j, b] = T[i, j, b]
    E = np.empty((batch, k, k))
    for b in range(batch):
        for i in range(k):
            for j in range(k):
                E[b, i, j] = P[i, j, b]
    return E


def expm_batch(M: NDArray[np.float64]) -> NDArray[np.float64]:
    """Matrix exponential of each matrix in a stack ``M`` of shape ``(..., k, k)``.

    Scaling and squaring with a Pade approximant (Higham 2005): the lowest degree in
    {3, 5, 7, 9, 13} that is accurate to unit roundoff for the largest 1-norm in the stack,
    and at degree 13 each matrix's own number of squarings, so a few large matrices do not
    over-scale the rest.

    Parameters
    ----------
    M : ndarray, shape (..., k, k)
        Stack of square matrices (any number of leading axes, possibly none or empty).

    Returns
    -------
    ndarray, shape (..., k, k)
        ``exp(M[...])`` for each matrix of the stack.

    Raises
    ------
    ValueError
        If ``M`` is not a stack of square matrices.
    """
    M = np.asarray(M, dtype=float)
    if M.ndim < 2 or M.shape[-1] != M.shape[-2]:
        raise ValueError(f"expm_batch needs a stack of square matrices, got shape {M.shape}")
    flat = np.ascontiguousarray(M.reshape((math.prod(M.shape[:-2]),) + M.shape[-2:]))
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
    # contiguous copies: the sweeps that use them want contiguous blocks
    return np.ascontiguousarray(E[:, :n, :n]), np.ascontiguousarray(E[:, :n, n:])
