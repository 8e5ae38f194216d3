"""One definition of RK4: every integrator of flexilc advances by the stage points and weights
of flexilc.core.kernels (rk4_midpoint, rk4_endpoint, rk4_update): the compiled lap loops
call them between their plant's evaluations, and rk4_advance (their uncompiled ``py_func``,
the numpy step and rollout, the CasADi interval of the optimal lap) is that same sequence.

On a linear system ``x' = A x + b`` with a constant input, one classical RK4 step of length h
is exactly the Taylor polynomial of degree 4 of the flow, ``x + sum_{k=1..4} h^k/k! A^{k-1}
(A x + b)``: the independent reference, to rounding (1e-13 relative: a few dozen flops on
numbers of order 1).
"""

from __future__ import annotations

import math
import re
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from flexilc.core import (
    rk4_rollout,
    rk4_step,
)
from flexilc.core.compiled import DYNAMICS_SIGNATURE, kernel, typed_kernel
from flexilc.core.kernels import rk4_advance

SRC = Path(__file__).resolve().parent.parent / "src" / "flexilc"

A = np.array([[-0.3, 1.2, 0.0], [-0.8, -0.1, 0.4], [0.2, 0.0, -0.5]])
B = np.array([[0.0], [1.0], [0.5]])


def _taylor4(x, u, h):
    """The degree-4 Taylor polynomial of the flow of x' = A x + B u (u held) over h."""
    x = np.asarray(x, float)
    v = A @ x + B @ np.atleast_1d(u)
    out, term = x.copy(), v.copy()
    for k in range(1, 5):
        out = out + h ** k / math.factorial(k) * term
        term = A @ term
    return out


def _linear_numpy(x, u):
    return A @ x + B @ np.atleast_1d(u)


def _linear_out(x, u, params, out):
    for i in range(3):
        out[i] = (params[3 * i] * x[0] + params[3 * i + 1] * x[1] + params[3 * i + 2] * x[2]
                  + params[9 + i] * u[0])


_PARAMS = np.concatenate([A.ravel(), B.ravel()])
_linear_kernel = typed_kernel(DYNAMICS_SIGNATURE)(_linear_out)


@kernel
def _advance_compiled(dynamics, x, u, params, h, xt, k1, k2, k3, k4):  # pragma: no cover
    rk4_advance(dynamics, x, u, params, h, xt, k1, k2, k3, k4)


X0, U0, H = np.array([0.7, -0.2, 1.1]), np.array([0.3]), 0.37


def test_rk4_advance_is_the_taylor_polynomial_in_python_and_compiled():
    expected = _taylor4(X0, U0, H)
    work = [np.empty(3) for _ in range(5)]
    x = X0.copy()
    rk4_advance(_linear_out, x, U0, _PARAMS, H, *work)  # plain Python
    np.testing.assert_allclose(x, expected, rtol=1e-13, atol=1e-14)
    y = X0.copy()
    _advance_compiled(_linear_kernel.dispatcher, y, U0, _PARAMS, H, *work)
    np.testing.assert_array_equal(y, x)  # the same arithmetic, compiled or not


def test_rk4_step_and_rollout_advance_by_the_kernel():
    np.testing.assert_allclose(rk4_step(_linear_numpy, X0, U0, H), _taylor4(X0, U0, H),
                               rtol=1e-13, atol=1e-14)
    # two intervals of 3 substeps; the integrand L = c . x is integrated by the same stages,
    # which for a linear L is RK4 on the linear system [x; q]' = [A x + b; c . x]: each step
    # the Taylor polynomial of that system's flow
    c = np.array([0.5, -1.0, 2.0])
    inputs, durations = np.array([[0.3], [-0.4]]), np.array([0.6, 0.9])
    t, states, integral = rk4_rollout(_linear_numpy, X0, inputs, durations, substeps=3,
                                      integrand=lambda x, u: float(c @ x))
    Aa = np.zeros((4, 4))
    Aa[:3, :3], Aa[3, :3] = A, c
    x, q = X0.copy(), 0.0
    for u, d in zip(inputs, durations, strict=True):
        for _ in range(3):
            h = d / 3
            z, v = np.append(x, q), np.append(A @ x + B @ u, c @ x)
            out, term = z.copy(), v.copy()
            for k in range(1, 5):
                out, term = out + h ** k / math.factorial(k) * term, Aa @ term
            x, q = out[:3], out[3]
    np.testing.assert_allclose(states[-1], x, rtol=1e-13, atol=1e-14)
    assert integral == pytest.approx(q, rel=1e-13, abs=1e-14)
    np.testing.assert_allclose(t[-1], durations.sum(), rtol=1e-15)
    assert len(states) == 7


def test_the_casadi_interval_is_the_same_rk4_as_numpy():
    ca = pytest.importorskip("casadi")

    from flexilc.core.optimal_control import _rk4_function

    x, u = ca.MX.sym("x", 3), ca.MX.sym("u", 1)
    f = ca.Function("f", [x, u], [ca.mtimes(ca.DM(A), x) + ca.mtimes(ca.DM(B), u)])
    L = ca.Function("L", [x, u], [x[0] * x[0] + u[0]])
    problem = SimpleNamespace(n_states=3, n_inputs=1, dynamics=f, integrand=L,
                              objective="time_average", substeps=2)  # what it reads
    interval = _rk4_function(ca, problem)
    x_next, q = interval(X0, U0, 0.8)
    _, states, integral = rk4_rollout(_linear_numpy, X0, [U0], [0.8], substeps=2,
                                      integrand=lambda z, v: z[0] * z[0] + v[0])
    np.testing.assert_allclose(np.asarray(x_next).ravel(), states[-1], rtol=1e-14, atol=1e-15)
    assert float(q) == pytest.approx(integral, rel=1e-14, abs=1e-15)


_RK4_WEIGHTS = re.compile(r"\+\s*2(?:\.0)?\s*\*\s*[\w\[\]]+\s*\+\s*2(?:\.0)?\s*\*")


def test_the_rk4_weights_are_written_once():
    """A guard against a new twin: the classical weights (1, 2, 2, 1) / 6 appear once in the
    sources, in kernels.rk4_update (and in the path-domain rollout of inner_iteration,
    whose stages take three different, rate-limited inputs: not the held-input step)."""
    found = {str(p.relative_to(SRC)): len(_RK4_WEIGHTS.findall(p.read_text()))
             for p in SRC.rglob("*.py")}
    found = {k: v for k, v in found.items() if v}
    assert found == {"core/kernels.py": 1, "core/inner_iteration.py": 1}
