"""The 4-state AWE model of eq. (27): x = [r_x, r_y, v, psi], u = heading set-point (rad).

    r_x' = v cos psi        v'   = (V_ss(psi) - v) / tau_v
    r_y' = v sin psi        psi' = (u - psi) / tau_psi

+x is azimuth, +y elevation, both arc lengths on the sphere (m). Written once, as the kernels
:func:`awe_dynamics` and :func:`awe_jacobians` (analytic: a tabulated polar cannot be
complex-stepped; tests hold them to finite differences). The ILC and the compiled closed loop
both use them (:meth:`flexilc.core.Plant.from_kernels`).

Their ``params`` vector is ``[tau_v, tau_psi, packed polar...]`` (:meth:`ParametricPolar.packed`).
"""

from __future__ import annotations

import math

import numpy as np

from flexilc.core import DYNAMICS_SIGNATURE, JACOBIANS_SIGNATURE, Plant, typed_kernel

from .polar import polar_slope, polar_speed

__all__ = ["awe_plant", "awe_dynamics", "awe_jacobians", "STATE_NAMES"]

STATE_NAMES = ("rx_m", "ry_m", "v_mps", "psi_rad")
_POLAR = 2  # where the packed polar starts in params


@typed_kernel(DYNAMICS_SIGNATURE)
def awe_dynamics(x, u, params, out):  # pragma: no cover - compiled
    """Eq. (27): ``out = f(x, u)`` with ``params = [tau_v, tau_psi, packed polar]``.

    Parameters
    ----------
    x : ndarray, shape (4,)
        ``[r_x, r_y, v, psi]`` (m, m, m/s, rad).
    u : ndarray, shape (1,)
        Heading set-point (rad).
    params : ndarray
        ``[tau_v (s), tau_psi (s), polar packed as ParametricPolar.packed()]``.
    out : ndarray, shape (4,)
        Written: ``x_dot``.
    """
    v, psi = x[2], x[3]
    out[0] = v * math.cos(psi)
    out[1] = v * math.sin(psi)
    out[2] = (polar_speed(psi, params, _POLAR) - v) / params[0]
    out[3] = (u[0] - psi) / params[1]


@typed_kernel(JACOBIANS_SIGNATURE)
def awe_jacobians(x, u, params, dfdx, dfdu):  # pragma: no cover - compiled
    """Analytic ``df/dx`` and ``df/du`` of eq. (27) (same ``params`` as :func:`awe_dynamics`).

    Parameters
    ----------
    x : ndarray, shape (4,)
        State.
    u : ndarray, shape (1,)
        Input.
    params : ndarray
        As for :func:`awe_dynamics`.
    dfdx : ndarray, shape (4, 4)
        Written.
    dfdu : ndarray, shape (4, 1)
        Written.
    """
    v, psi = x[2], x[3]
    cs, sn = math.cos(psi), math.sin(psi)
    for i in range(4):
        for j in range(4):
            dfdx[i, j] = 0.0
        dfdu[i, 0] = 0.0
    dfdx[0, 2] = cs
    dfdx[0, 3] = -v * sn
    dfdx[1, 2] = sn
    dfdx[1, 3] = v * cs
    dfdx[2, 2] = -1.0 / params[0]
    dfdx[2, 3] = polar_slope(psi, params, _POLAR) / params[0]
    dfdx[3, 3] = -1.0 / params[1]
    dfdu[3, 0] = 1.0 / params[1]


def awe_plant(polar, tau_v: float = 1.0, tau_psi: float = 0.1) -> Plant:
    """The plant of eq. (27) with velocity polar ``polar``.

    Parameters
    ----------
    polar : ParametricPolar or TabulatedPolar
        The velocity polar V_ss (Fig. 5), through its ``packed()`` description.
    tau_v : float
        Speed time constant tau_v, s (Table I: 1 s).
    tau_psi : float
        Heading time constant tau_psi of the closed-loop rotational dynamics, s
        (Table I: 0.1 s).

    Returns
    -------
    Plant
        States ``[r_x (m), r_y (m), v (m/s), psi (rad)]``, input the heading set-point
        ``u`` (rad); positions are states 0 and 1, with analytic Jacobians; compiled.
    """
    params = np.concatenate([[float(tau_v), float(tau_psi)], polar.packed()])
    # psi is not declared an angle (angle_states): psi' = (u - psi) / tau_psi with an absolute
    # set-point u is not 2 pi-periodic in psi, so psi and psi + 2 pi are different states
    return Plant.from_kernels(awe_dynamics, params, 4, 1, (0, 1), awe_jacobians,
                              STATE_NAMES, ("u_rad",))
