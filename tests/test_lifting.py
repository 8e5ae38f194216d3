"""Lifted model dx = G du + Phi dx_0 (eqs. 15-19), forward and adjoint sweeps."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_allclose

from flexilc.core import adjoint_functionals, free_response_matrix, lifted_matrix, propagate


def _model(rng, N, n, m):
    """A stable, non-commuting path-varying model: small perturbations of the identity."""
    Ad = np.eye(n) + 0.05 * rng.standard_normal((N, n, n))
    Bd = 0.1 * rng.standard_normal((N, n, m))
    return Ad, Bd


def _step(Ad, Bd, du, dx0):
    """Plain recursion of eq. (15): dx_{q+1} = A_q dx_q + B_q du_q, q = 0..N-1."""
    dx = [np.asarray(dx0, dtype=float)]
    for q in range(len(Ad)):
        dx.append(Ad[q] @ dx[-1] + Bd[q] @ du[q])
    return np.array(dx)


# Tolerance for all comparisons of a sweep with matrix products: N = 40 steps with ||A|| ~ 1.2
# accumulate roundoff ~ N eps |dx| ~ 1e-14 |dx|; 1e-12 relative to max |dx| leaves margin.
CASES = [(40, 4, 1), (40, 4, 2), (7, 3, 3), (1, 2, 1)]


@pytest.mark.parametrize(("N", "n", "m"), CASES)
def test_lifted_matrix_against_stepping(rng, N, n, m):
    Ad, Bd = _model(rng, N, n, m)
    G = lifted_matrix(Ad, Bd)
    assert G.shape == (N * n, N * m)
    for _ in range(3):
        du = rng.standard_normal((N, m))
        ref = _step(Ad, Bd, du, np.zeros(n))
        assert_allclose((G @ du.ravel()).reshape(N, n), ref[1:], rtol=0,
                        atol=1e-12 * np.abs(ref).max())


@pytest.mark.parametrize(("N", "n", "m"), CASES)
def test_lifted_matrix_is_causal_with_documented_blocks(rng, N, n, m):
    Ad, Bd = _model(rng, N, n, m)
    blocks = lifted_matrix(Ad, Bd).reshape(N, n, N, m)  # blocks[i-1, :, j, :] = G_{i,j}
    for r in range(N):  # block row r maps du to dx_{r+1}
        for j in range(N):
            if j > r:  # G_{i,j} = 0 for i <= j (1-based row i = r + 1): du_j acts on dx_{j+1}
                assert np.all(blocks[r, :, j, :] == 0.0)
            elif j == r:  # G_{j+1,j} = B_j
                assert_allclose(blocks[r, :, j, :], Bd[j], rtol=0, atol=1e-15)
    if N >= 4:  # G_{4,1} = A_3 A_2 B_1 (1-based row 4 = block row 3)
        assert_allclose(blocks[3, :, 1, :], Ad[3] @ Ad[2] @ Bd[1], rtol=1e-12, atol=1e-15)


@pytest.mark.parametrize(("N", "n", "m"), CASES)
def test_free_response_and_propagate(rng, N, n, m):
    Ad, Bd = _model(rng, N, n, m)
    Phi = free_response_matrix(Ad)
    assert Phi.shape == (N * n, n)
    dx0 = rng.standard_normal(n)
    ref = _step(Ad, Bd, np.zeros((N, m)), dx0)
    assert_allclose((Phi @ dx0).reshape(N, n), ref[1:], rtol=0, atol=1e-12 * np.abs(ref).max())
    du = rng.standard_normal((N, m))
    ref = _step(Ad, Bd, du, dx0)
    dx = propagate(Ad, Bd, du, dx0)
    assert dx.shape == (N + 1, n)
    assert_allclose(dx, ref, rtol=0, atol=1e-12 * np.abs(ref).max())
    lifted = lifted_matrix(Ad, Bd) @ du.ravel() + Phi @ dx0
    assert_allclose(dx[1:].ravel(), lifted, rtol=0, atol=1e-12 * np.abs(ref).max())
    assert_allclose(dx[0], dx0, rtol=0, atol=0)
    # default dx0 = 0, and du given flat
    assert_allclose(propagate(Ad, Bd, du.ravel()), _step(Ad, Bd, du, np.zeros(n)),
                    rtol=0, atol=1e-12 * np.abs(ref).max())


@pytest.mark.parametrize(("N", "n", "m"), CASES)
def test_adjoint_functionals_equal_weights_times_lifted_model(rng, N, n, m):
    Ad, Bd = _model(rng, N, n, m)
    R = 5
    weights = rng.standard_normal((N + 1, n, R))
    cu, c0 = adjoint_functionals(Ad, Bd, weights)
    assert cu.shape == (R, N, m) and c0.shape == (R, n)
    # W acts on the stacked [dx_0; dx_1; ...; dx_N] = [I; Phi] dx0 + [0; G] du
    G = lifted_matrix(Ad, Bd)
    Phi = free_response_matrix(Ad)
    W = weights.transpose(2, 0, 1).reshape(R, (N + 1) * n)
    big_u = np.vstack([np.zeros((n, N * m)), G])
    big_0 = np.vstack([np.eye(n), Phi])
    scale = np.abs(W).max() * N  # sums of N terms of size ~ |w| |G|
    assert_allclose(cu.reshape(R, N * m), W @ big_u, rtol=0, atol=1e-12 * scale)
    assert_allclose(c0, W @ big_0, rtol=0, atol=1e-12 * scale)
    # and, independently of G: the functional of a stepped trajectory
    du = rng.standard_normal((N, m))
    dx0 = rng.standard_normal(n)
    dx = _step(Ad, Bd, du, dx0)
    direct = np.einsum("qnr,qn->r", weights, dx)
    via_adjoint = np.einsum("rqm,qm->r", cu, du) + c0 @ dx0
    assert_allclose(via_adjoint, direct, rtol=0, atol=1e-12 * scale * np.abs(dx).max())
