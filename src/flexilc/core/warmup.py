"""Load the compiled kernels of the ILC update before the first lap ends.

numba compiles a kernel (or loads it from its disk cache) on the first call with each
argument-type signature. Left to the first update, that took ~40 ms instead of ~1 ms: in
continuous operation the first lap boundary would wait for it. :func:`warm_up_update_kernels`
runs every step of an update once, through the same public functions and with the same
argument types, on a tiny problem (tests check that a later update adds no signature), and
:class:`FlexibleTimeILC` calls it when it is built.
"""

from __future__ import annotations

import numpy as np

from .discretization import zoh_discretize
from .kernels import regrid_on_normals
from .lap import interpolate, interpolation_weights
from .lifting import adjoint_functionals, propagate
from .path_dynamics import path_jacobians
from .paths import SplinePath
from .plant import Plant

__all__ = ["warm_up_update_kernels"]


def warm_up_update_kernels(n_states: int = 2, n_inputs: int = 1) -> None:
    """Run each compiled step of the ILC update once on a tiny problem (cheap once loaded).

    Parameters
    ----------
    n_states, n_inputs : int
        The plant's n and m (the kernels' types do not depend on them; realistic sizes
        keep the calls valid).
    """
    n, m = max(n_states, 2), n_inputs
    N = 4
    s = np.linspace(0.0, 1.0, N + 1)
    i, w = interpolation_weights(s, s)
    interpolate(np.zeros((N + 1, n)), i, w)
    path = SplinePath(np.column_stack([np.cos(2 * np.pi * s[:N]), np.sin(2 * np.pi * s[:N])]))
    pos = (0, 1)

    def dynamics(x, u):  # motion along the circle's tangent: a defined path rate
        f = np.zeros(np.broadcast_shapes(x.shape[:-1], u.shape[:-1]) + (n,))
        f[..., 0], f[..., 1] = -x[..., 1], x[..., 0]
        return f

    def jacobians(x, u):
        return np.zeros(x.shape + (n,)), np.zeros(x.shape[:-1] + (n, m))

    plant = Plant(dynamics, n, m, pos, jacobians)
    x = np.zeros((N, n))
    x[:, :2] = path.evaluate(s[:N])
    A, B = path_jacobians(plant, path, x, np.zeros((N, m)), s[:N])
    Ad, Bd = zoh_discretize(A, B, 0.25)
    adjoint_functionals(Ad, Bd, np.zeros((N + 1, n, 2)))
    propagate(Ad, Bd, np.zeros((N, m)), np.zeros(n))
    kind, params, coef = path.kernel_spec()
    states = np.zeros((N + 1, n))
    states[:, :2] = path.evaluate(s)
    regrid_on_normals(kind, params, coef, states, np.zeros((N, m)), s,
                      np.arange(2, dtype=np.intp), 0.02)
