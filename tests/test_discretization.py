"""Batched matrix exponential and zero-order-hold discretisation (eqs. 13-14)."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg
from numpy.testing import assert_allclose

from flexilc.core import expm_batch, zoh_discretize

# expm_batch picks the Pade degree from the largest 1-norm in the stack (Higham 2005):
# <= 0.015 -> 3, <= 0.254 -> 5, <= 0.950 -> 7, <= 2.098 -> 9, else 13 with scaling/squaring.
# Every branch is exercised below; the degree-9 band (0.950, 2.098] caught a wrong Pade
# coefficient (b5 = 1209600 instead of 2162160), an error of ~1e-5 relative.

EXTENDED = np.finfo(np.longdouble).eps < 1e-18  # 80-bit long double available (x86)


def _stack_with_norm(rng, count, k, norm):
    """Random k x k matrices scaled to exactly the given 1-norm."""
    M = rng.standard_normal((count, k, k))
    return M * (norm / np.abs(M).sum(axis=-2).max(axis=-1))[:, None, None]


def _rel_err(E, ref):
    return np.linalg.norm(E - ref, axis=(-2, -1)) / np.linalg.norm(ref, axis=(-2, -1))


def _expm_extended(M, squarings=12, terms=30):
    """Independent reference: Taylor series of M / 2^12 (norm <= 0.015, 30 terms: truncation
    < 1e-60) in 80-bit long double (eps 1.1e-19), then 12 squarings in long double."""
    A = M.astype(np.longdouble) / np.longdouble(2.0**squarings)
    E = np.eye(M.shape[-1], dtype=np.longdouble)
    term = E.copy()
    for j in range(1, terms):
        term = term @ A / j
        E = E + term
    for _ in range(squarings):
        E = E @ E
    return E.astype(float)


NORMS = [1e-3, 0.1, 0.5, 1.5, 3.0, 5.0, 12.0, 50.0]


@pytest.mark.parametrize("norm", NORMS)
def test_expm_batch_matches_scipy(rng, norm):
    M = _stack_with_norm(rng, 40, 5, norm)
    E = expm_batch(M)
    ref = np.array([scipy.linalg.expm(m) for m in M])
    # Both are backward-stable scaling-and-squaring Pade methods. Below 1-norm 5 they agree to
    # a few ulp (measured <= 2e-15); above, SciPy's own forward error grows (measured against
    # the extended-precision reference: 1e-13 at norm 5, 6e-13 at 12, 2e-12 at 50, while
    # expm_batch stays < 1e-14). So: 1e-12 up to norm 12 and 1e-11 at 50 relative
    # (Frobenius). A wrong Pade coefficient or a missing squaring is off by >= 1e-8.
    tol = 1e-12 if norm <= 12 else 1e-11
    assert np.all(_rel_err(E, ref) < tol), _rel_err(E, ref).max()


@pytest.mark.skipif(not EXTENDED, reason="needs 80-bit long double for the reference")
@pytest.mark.parametrize("norm", NORMS)
def test_expm_batch_matches_extended_precision(rng, norm):
    M = _stack_with_norm(rng, 20, 5, norm)
    E = expm_batch(M)
    # the reference is accurate to ~1e-16 relative here (2^12 squarings of eps_ld 1e-19 ...
    # times the conditioning); expm_batch measured <= 7.5e-15 up to norm 50: bound 1e-13.
    assert np.all(_rel_err(E, np.array([_expm_extended(m) for m in M])) < 1e-13)


def test_expm_batch_mixed_norms_in_one_stack(rng):
    # a stack mixing tiny and large matrices: each gets its own scaling
    M = np.concatenate([_stack_with_norm(rng, 5, 4, s) for s in (1e-6, 1e-2, 1.0, 20.0, 60.0)])
    M = M[rng.permutation(len(M))]
    E = expm_batch(M)
    ref = np.array([scipy.linalg.expm(m) for m in M])
    assert np.all(_rel_err(E, ref) < 1e-11)  # SciPy's own error up to ~2e-12 (see above)
    if EXTENDED:
        assert np.all(_rel_err(E, np.array([_expm_extended(m) for m in M])) < 1e-13)
    # leading axes are kept; the same matrices give the same result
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
    # exp of a normal matrix is well conditioned: backward error u |M| = 7e-15 at w = 31
    assert_allclose(expm_batch(M), R, rtol=0, atol=1e-13)
    # nilpotent: exp(N) = I + N + N^2/2 exactly for N strictly upper triangular 3x3
    Nil = np.array([[[0.0, 2.0, -3.0], [0.0, 0.0, 5.0], [0.0, 0.0, 0.0]]])
    assert_allclose(expm_batch(Nil)[0], np.eye(3) + Nil[0] + Nil[0] @ Nil[0] / 2,
                    rtol=0, atol=1e-13)
    # diagonal: exp of the entries. The backward error u |M| = 20 u = 4.4e-15 becomes a
    # relative forward error of that size per entry, amplified by the 2 squarings (measured
    # 1.8e-14 for exp(-20)): rtol 1e-13.
    d = np.array([-20.0, -1.0, 0.0, 0.5, 9.0])
    assert_allclose(np.diagonal(expm_batch(np.diag(d)[None])[0]), np.exp(d), rtol=1e-13)
    assert_allclose(expm_batch(np.zeros((2, 3, 3))), np.broadcast_to(np.eye(3), (2, 3, 3)))


@pytest.mark.parametrize(
    "a", [0.01, 0.2, 0.9, 1.0, -1.5, 2.1, -4.0, 5.0, 30.0],
)
def test_expm_scalar(a):
    # 1x1: exp(a). |a| = 1.0 and 1.5 select the [9/9] approximant. Relative error of
    # scaling-and-squaring for a scalar: ~ (1 + squarings) u |a|, <= 1e-13 for |a| <= 30.
    assert_allclose(expm_batch(np.array([[[a]]]))[0, 0, 0], np.exp(a), rtol=1e-13)


def _rk4_zoh(A, B, ds, steps):
    """Integrate dX/ds = A X + B U over [0, ds] with X(0) = e_j, U = 0 (columns of A_d) and
    X(0) = 0, U = e_j held (columns of B_d), classical RK4 with `steps` substeps."""
    n, m = B.shape
    h = ds / steps
    X = np.concatenate([np.eye(n), np.zeros((n, m))], axis=1)  # initial states, n x (n+m)
    forcing = B @ np.concatenate([np.zeros((m, n)), np.eye(m)], axis=1)  # B U, n x (n+m)
    for _ in range(steps):
        k1 = A @ X + forcing
        k2 = A @ (X + 0.5 * h * k1) + forcing
        k3 = A @ (X + 0.5 * h * k2) + forcing
        k4 = A @ (X + h * k3) + forcing
        X = X + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return X[:, :n], X[:, n:]


@pytest.mark.parametrize(
    "aug_norm",  # 1-norm of the augmented [[A, B], [0, 0]] ds: selects each Pade branch
    [0.01, 0.2, 0.8, 1.5, 4.0, 20.0],
)
@pytest.mark.parametrize("m", [1, 2])
def test_zoh_matches_rk4_integration(rng, aug_norm, m):
    N, n, ds = 5, 4, 0.01
    A = rng.standard_normal((N, n, n))
    B = rng.standard_normal((N, n, m))
    aug = np.concatenate([A, B], axis=2)
    scale = aug_norm / (ds * np.abs(aug).sum(axis=1).max(axis=1))
    A, B = A * scale[:, None, None], B * scale[:, None, None]
    Ad, Bd = zoh_discretize(A, B, ds)
    assert Ad.shape == (N, n, n) and Bd.shape == (N, n, m)
    for q in range(N):
        refA, refB = _rk4_zoh(A[q], B[q], ds, steps=2000)
        # RK4 global error ~ (h |A|)^4 |A ds| / 120 with h |A| <= 20/2000 = 1e-2:
        # ~2e-9 relative at aug_norm 20, << 1e-12 below 4; roundoff of 2000 steps ~ 1e-13.
        tol = 1e-8 if aug_norm > 10 else 1e-10
        assert_allclose(Ad[q], refA, rtol=0, atol=tol * np.abs(refA).max())
        assert_allclose(Bd[q], refB, rtol=0, atol=tol * np.abs(refB).max())


def test_zoh_closed_forms():
    # A = 0: A_d = I, B_d = B ds exactly
    B = np.array([[[1.0], [-2.0]]])
    Ad, Bd = zoh_discretize(np.zeros((1, 2, 2)), B, 0.01)
    assert_allclose(Ad[0], np.eye(2), rtol=0, atol=1e-15)
    assert_allclose(Bd[0], 0.01 * B[0], rtol=1e-14)
    # scalar a: A_d = e^{a ds}, B_d = (e^{a ds} - 1)/a b  (augmented 1-norm 0.75 -> degree 7;
    # error a few ulp)
    a, b, ds = -3.0, 2.0, 0.15
    Ad, Bd = zoh_discretize(np.array([[[a]]]), np.array([[[b]]]), ds)
    assert_allclose(Ad[0, 0, 0], np.exp(a * ds), rtol=1e-14)
    assert_allclose(Bd[0, 0, 0], np.expm1(a * ds) / a * b, rtol=1e-14)
    # large step (degree 13, squarings): a ds = -12
    Ad, Bd = zoh_discretize(np.array([[[a]]]), np.array([[[b]]]), 4.0)
    assert_allclose(Ad[0, 0, 0], np.exp(a * 4.0), rtol=1e-12)
    assert_allclose(Bd[0, 0, 0], np.expm1(a * 4.0) / a * b, rtol=1e-13)
    with pytest.raises(ValueError):
        zoh_discretize(np.zeros((1, 2, 2)), B, 0.0)


def test_expm_non_finite_and_empty_inputs():
    # inf/NaN give a non-finite result for that matrix only (named later by the LP), never an
    # exception from the squaring count; empty stacks and 0x0 matrices keep their shape
    M = np.zeros((3, 2, 2))
    M[1, 0, 0] = np.inf
    M[2, 1, 1] = np.nan
    E = expm_batch(M)
    assert_allclose(E[0], np.eye(2))
    assert not np.isfinite(E[1]).all() and not np.isfinite(E[2]).all()
    assert expm_batch(np.zeros((3, 0, 0))).shape == (3, 0, 0)
    assert expm_batch(np.zeros((0, 4, 4))).shape == (0, 4, 4)
