"""Load the compiled kernels of the ILC update before the first lap ends.

numba compiles a kernel (or loads it from its disk cache) on the first call with each
argument-type signature. Left to the first update, that took ~40 ms instead of ~1 ms: in
continuous operation the first lap boundary would wait for it. :func:`warm_up_update_kernels`
calls every kernel of the update once, on tiny inputs of exactly the types the update passes
(tests check that a later update adds no signature), and :class:`FlexibleTimeILC` calls it
when it is built.
"""

from __future__ import annotations

import numpy as np

from .discretization import _PADE_TABLE, _THETA_TABLE, _expm_stack
from .kernels import (
    evaluate_path_points,
    interpolate_rows,
    interpolation_indices,
    project_points_on_path,
    regrid_on_normals,
)
from .lifting import _adjoint, _propagate
from .path_dynamics import _chain_rule
from .paths import PATH_KIND_SPLINE

__all__ = ["warm_up_update_kernels", "UPDATE_KERNELS"]

UPDATE_KERNELS = (interpolation_indices, interpolate_rows, evaluate_path_points,
                  project_points_on_path, regrid_on_normals, _chain_rule, _expm_stack,
                  _adjoint, _propagate)


def warm_up_update_kernels(n_states: int = 2, n_inputs: int = 1) -> None:
    """Call each kernel of the ILC update once on tiny inputs (cheap once loaded).

    Parameters
    ----------
    n_states, n_inputs : int
        The plant's n and m (the kernels' types do not depend on them; realistic sizes
        keep the calls valid).
    """
    n, m, d = n_states, n_inputs, 2
    s = np.linspace(0.0, 1.0, 4)
    i, w = interpolation_indices(s, s[:3].copy())[1:]
    interpolate_rows(np.zeros((4, n)), i, w)
    coef = np.zeros((4, 4, d))
    coef[:, 1, 0] = 1.0  # a straight line along x: a path with a tangent
    params = np.zeros(d)
    p, t, k = evaluate_path_points(PATH_KIND_SPLINE, params, coef, s, d)
    project_points_on_path(PATH_KIND_SPLINE, params, coef, np.zeros((4, d)), s, 0.02)
    regrid_on_normals(PATH_KIND_SPLINE, params, coef, np.zeros((4, n)), np.zeros((3, m)), s,
                      np.arange(min(d, n), dtype=np.intp), 0.02)
    f = np.ones((4, n))
    _chain_rule(f, np.zeros((4, n, n)), np.zeros((4, n, m)), np.zeros((4, n)), p, t, k,
                np.arange(min(d, n), dtype=np.intp))
    _expm_stack(np.zeros((4, n + m, n + m)), _THETA_TABLE, _PADE_TABLE)
    Ad, Bd = np.zeros((4, n, n)), np.zeros((4, n, m))
    _adjoint(Ad, Bd, np.zeros((5, n, 2)))
    _propagate(Ad, Bd, np.zeros((4, m)), np.zeros(n))
