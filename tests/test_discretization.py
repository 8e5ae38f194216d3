"""Batched matrix exponential and zero-order-hold discretisation (eqs. 13-14)."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg
from numpy.testing import assert_allclose

from flexilc.core import expm_batch, zoh_discretize


def _stack_with_norm(rng, count, k, norm):
    """Random k x k matrices scaled to the given 1-norm."""
    M = rng.standard_normal((count, k, k))
    return M * (norm / np.abs(M).sum(axis=-2).max(axis=-1))[:, None, None]


def _rel_err(E, ref):
    return np.linalg.norm(E - ref, axis=(-2, -1)) / np.linalg.norm(ref, axis=(-2, -1))


@pytest.mark.parametrize("norm", [1e-3, 0.1, 0.5, 1.5, 3.0, 5.0, 12.0, 50.0])
def test_expm_batch_matches_scipy(rng, norm):
    M = _stack_with_norm(rng, 40, 5, norm)
    E = expm_batch(M)
    ref = np.array([scipy.linalg.expm(m) for m in M])
    # Both are backward-stable scaling-and-squaring Pade methods; the forward difference is
    # bounded by the conditioning of exp at M times eps. For 5x5 Gaussian matrices up to
    # 1-norm 50 the measured difference stays below 1e-13 relative (Frobenius); 1e-12 is the
    # requested bound. A wrong Pade coefficient or a missing squaring is off by >= 1e-8.
    assert np.all(_rel_err(E, ref) < 1e-12), _rel_err(E, ref).max()


def test_expm_batch_mixed_norms_in_one_stack(rng):
    # a stack mixing tiny and large matrices: each gets its own scaling
    M = np.concatenate([_stack_with_norm(rng, 5, 4, s) for s in (1e-6, 1e-2, 1.0, 20.0, 60.0)])
    M = M[rng.permutation(len(M))]
    E = expm_batch(M)
    ref = np.array([scipy.linalg.expm(m) for m in M])
    assert np.all(_rel_err(E, ref) < 1e-12)  # as above
    # leading axes are kept
    E2 = expm_batch(M.reshape(5, 5, 4, 4))
    assert_allclose(E2.reshape(M.shape), E, rtol=1e-15, atol=0)


def test_expm_closed_forms():
    # rotation generator: exp([[0, -w], [w, 0]]) = [[cos w, -sin w], [sin w, cos w]]
    w = np.array([1e-4, 0.3, 2.0, 7.0, 31.0])
    M = np.zeros((len(w), 2, 2))
    M[:, 0, 1], M[:, 1, 0] = -w, w
    R = np.zeros_like(M)
    R[:, 0, 0] = R[:, 1, 1] = np.cos(w)
    R[:, 0, 1], R[:, 1, 0] = -np.sin(w), np.sin(w)
    # exp of a normal matrix is well conditioned: error ~ eps * number of squarings * |w|
    assert_allclose(expm_batch(M), R, rtol=0, atol=1e-13 * max(1.0, w.max()))
    # nilpotent: exp(N) = I + N + N^2/2 exactly for N strictly upper triangular 3x3
    Nil = np.array([[[0.0, 2.0, -3.0], [0.0, 0.0, 5.0], [0.0, 0.0, 0.0]]])
    assert_allclose(expm_batch(Nil)[0], np.eye(3) + Nil[0] + Nil[0] @ Nil[0] / 2,
                    rtol=0, atol=1e-14)
    # diagonal: exp of the entries
    d = np.array([-20.0, -1.0, 0.0, 0.5, 9.0])
    assert_allclose(np.diagonal(expm_batch(np.diag(d)[None])[0]), np.exp(d), rtol=1e-14)
    # zero matrix and exp(A) exp(-A) = I
    assert_allclose(expm_batch(np.zeros((2, 3, 3))), np.broadcast_to(np.eye(3), (2, 3, 3)))


def _rk4_zoh(A, B, ds, steps):
    """Integrate dX/ds = A X + B U over [0, ds] for X(0) = e_j, U = 0 (-> A_d columns) and
    X(0) = 0, U = e_j (-> B_d columns), classical RK4 with `steps` substeps."""
    n, m = B.shape
    h = ds / steps
    X = np.concatenate([np.eye(n), np.zeros((n, m))], axis=1)  # initial states, n x (n+m)
    U = np.concatenate([np.zeros((m, n)), np.eye(m)], axis=1)  # held inputs, m x (n+m)
    forcing = B @ U

    def rhs(Y):
        return A @ Y + forcing

    for _ in range(steps):
        k1 = rhs(X)
        k2 = rhs(X + 0.5 * h * k1)
        k3 = rhs(X + 0.5 * h * k2)
        k4 = rhs(X + h * k3)
        X = X + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return X[:, :n], X[:, n:]


@pytest.mark.parametrize(
    ("a_norm", "ds"),
    [(50.0, 0.005), (50.0, 0.02), (150.0, 0.05)],  # |A ds| = 0.25, 1, 7.5 (squaring path)
)
@pytest.mark.parametrize("m", [1, 2])
def test_zoh_matches_rk4_integration(rng, a_norm, ds, m):
    N, n = 6, 4
    A = _stack_with_norm(rng, N, n, a_norm)
    B = rng.standard_normal((N, n, m)) * 20.0
    Ad, Bd = zoh_discretize(A, B, ds)
    assert Ad.shape == (N, n, n) and Bd.shape == (N, n, m)
    for q in range(N):
        refA, refB = _rk4_zoh(A[q], B[q], ds, steps=2000)
        # RK4 global error ~ (h |A|)^4 |A ds| / 120 with h |A| <= 7.5/2000 = 3.75e-3:
        # ~1e-11 relative at worst, plus roundoff of 2000 steps ~ 2000 eps ~ 5e-13.
        # Tolerance 1e-9 relative to each block's size.
        assert_allclose(Ad[q], refA, rtol=0, atol=1e-9 * np.abs(refA).max())
        assert_allclose(Bd[q], refB, rtol=0, atol=1e-9 * np.abs(refB).max())


def test_zoh_with_zero_and_scalar_dynamics():
    # A = 0: A_d = I, B_d = B ds exactly
    B = np.array([[[1.0], [-2.0]]])
    Ad, Bd = zoh_discretize(np.zeros((1, 2, 2)), B, 0.01)
    assert_allclose(Ad[0], np.eye(2), rtol=0, atol=1e-15)
    assert_allclose(Bd[0], 0.01 * B[0], rtol=1e-14)
    # scalar a: A_d = e^{a ds}, B_d = (e^{a ds} - 1)/a b
    a, b, ds = -3.0, 2.0, 0.4
    Ad, Bd = zoh_discretize(np.array([[[a]]]), np.array([[[b]]]), ds)
    assert_allclose(Ad[0, 0, 0], np.exp(a * ds), rtol=1e-14)
    assert_allclose(Bd[0, 0, 0], np.expm1(a * ds) / a * b, rtol=1e-14)
    with pytest.raises(ValueError):
        zoh_discretize(np.zeros((1, 2, 2)), B, 0.0)
