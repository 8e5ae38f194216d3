"""Zero-order-hold discretisation in the path domain (eqs. 13-14).

``A_q = exp(A(s_q) ds)`` and ``B_q = int_0^ds exp(A(s_q) tau) dtau B(s_q)`` are the blocks of
the exponential of the augmented matrix ``[[A, B], [0, 0]] ds`` (Van Loan). All N steps are
exponentiated in one vectorised call of :func:`expm_batch`.

Why not ``scipy.linalg.expm``: on a stack of 200 5x5 matrices it took 1.3-1.6 ms on the
development machine, most of the ILC update budget. This is the same algorithm (scaling and
squaring with a Pade approximant, Higham 2005), vectorised over the stack; the one step numpy
does slowly on small stacks -- ``np.linalg.solve`` took 146 us for 200 5x5 systems -- is a
compiled Gaussian elimination with partial pivoting. The stack takes about 0.1 ms and agrees
with SciPy to ~1e-14 relative (tests).
"""

from __future__ import annotations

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


def _pade_low(A: NDArray, b: tuple[float, ...]) -> tuple[NDArray, NDArray]:
    eye = np.broadcast_to(np.eye(A.shape[-1]), A.shape)
    A2 = A @ A
    power = eye
    U_inner = b[1] * eye
    V = b[0] * eye
    for j in range(2, len(b), 2):
        power = power @ A2
        V = V + b[j] * power
        U_inner = U_inner + b[j + 1] * power
    return A @ U_inner, V


def _pade13(A: NDArray) -> tuple[NDArray, NDArray]:
    b = _PADE[13]
    eye = np.broadcast_to(np.eye(A.shape[-1]), A.shape)
    A2 = A @ A
    A4 = A2 @ A2
    A6 = A4 @ A2
    U = A @ (A6 @ (b[13] * A6 + b[11] * A4 + b[9] * A2)
             + b[7] * A6 + b[5] * A4 + b[3] * A2 + b[1] * eye)
    V = A6 @ (b[12] * A6 + b[10] * A4 + b[8] * A2) + b[6] * A6 + b[4] * A4 + b[2] * A2 + b[0] * eye
    return U, V


@njit(cache=True)
def _solve_batch(Q, R):  # pragma: no cover - compiled
    """``Q[b]^-1 R[b]`` for each b, Gaussian elimination with partial pivoting."""
    batch, k, _ = Q.shape
    X = np.empty_like(R)
    A = np.empty((k, k))
    Y = np.empty((k, R.shape[2]))
    for b in range(batch):
        A[:, :] = Q[b]
        Y[:, :] = R[b]
        for col in range(k):
            piv = col
            big = abs(A[col, col])
            for row in range(col + 1, k):
                if abs(A[row, col]) > big:
                    big = abs(A[row, col])
                    piv = row
            if piv != col:
                for j in range(k):
                    A[col, j], A[piv, j] = A[piv, j], A[col, j]
                for j in range(Y.shape[1]):
                    Y[col, j], Y[piv, j] = Y[piv, j], Y[col, j]
            for row in range(col + 1, k):
                factor = A[row, col] / A[col, col]
                if factor != 0.0:
                    for j in range(col, k):
                        A[row, j] -= factor * A[col, j]
                    for j in range(Y.shape[1]):
                        Y[row, j] -= factor * Y[col, j]
        for col in range(k - 1, -1, -1):
            for j in range(Y.shape[1]):
                acc = Y[col, j]
                for i in range(col + 1, k):
                    acc -= A[col, i] * X[b, i, j]
                X[b, col, j] = acc / A[col, col]
    return X


def _pade_solve(U: NDArray, V: NDArray) -> NDArray:
    Q = np.ascontiguousarray((V - U).reshape((-1,) + U.shape[-2:]))
    R = np.ascontiguousarray((V + U).reshape((-1,) + U.shape[-2:]))
    return _solve_batch(Q, R).reshape(U.shape)


def expm_batch(M: NDArray[np.float64]) -> NDArray[np.float64]:
    """Matrix exponential of each matrix in a stack ``M`` of shape ``(..., k, k)``.

    Scaling and squaring with a Pade approximant whose degree is chosen from the largest
    1-norm in the stack (Higham 2005); each matrix gets its own scaling when degree 13 is
    needed, so a few large matrices do not over-scale the rest.
    """
    M = np.asarray(M, dtype=float)
    norms = np.abs(M).sum(axis=-2).max(axis=-1)  # 1-norm of each matrix
    largest = float(norms.max()) if norms.size else 0.0
    for degree in (3, 5, 7, 9):
        if largest <= _THETA[degree]:
            U, V = _pade_low(M, _PADE[degree])
            return _pade_solve(U, V)
    with np.errstate(divide="ignore"):
        squarings = np.maximum(0, np.ceil(np.log2(norms / _THETA[13]))).astype(int)
    scaled = M * (2.0 ** -squarings)[..., None, None]
    U, V = _pade13(scaled)
    E = _pade_solve(U, V)
    for level in range(int(squarings.max())):
        todo = squarings > level
        E = np.where(todo[..., None, None], E @ E, E)
    return E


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
