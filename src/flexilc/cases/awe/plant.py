"""The 4-state AWE model of eq. (27): x = [r_x, r_y, v, psi], u = heading set-point (rad).

    r_x' = v cos psi        v'   = (V_ss(psi) - v) / tau_v
    r_y' = v sin psi        psi' = (u - psi) / tau_psi

+x is azimuth, +y elevation, both arc lengths on the sphere (m). Jacobians are analytic
(the tabulated polar cannot be complex-stepped); tests hold them to finite differences.
"""

from __future__ import annotations

import numpy as np

from flexilc.core import Plant

__all__ = ["awe_plant", "STATE_NAMES"]

STATE_NAMES = ("rx_m", "ry_m", "v_mps", "psi_rad")


def awe_plant(polar, tau_v: float = 1.0, tau_psi: float = 0.1) -> Plant:
    """The plant of eq. (27) with velocity polar ``polar`` (``speed`` and ``derivative``).

    Parameters
    ----------
    polar : ParametricPolar or TabulatedPolar
        Any object with ``speed(psi)`` (m/s) and ``derivative(psi)`` (m/s per rad),
        vectorised over headings psi in rad: the velocity polar V_ss (Fig. 5).
    tau_v : float
        Speed time constant tau_v, s (Table I: 1 s).
    tau_psi : float
        Heading time constant tau_psi of the closed-loop rotational dynamics, s
        (Table I: 0.1 s).

    Returns
    -------
    Plant
        States ``[r_x (m), r_y (m), v (m/s), psi (rad)]``, input the heading set-point
        ``u`` (rad); positions are states 0 and 1, with analytic Jacobians.
    """

    def dynamics(x, u):
        v, psi = x[..., 2], x[..., 3]
        return np.stack(
            [v * np.cos(psi), v * np.sin(psi), (polar.speed(psi) - v) / tau_v,
             (u[..., 0] - psi) / tau_psi],
            axis=-1,
        )

    def jacobians(x, u):
        v, psi = x[..., 2], x[..., 3]
        cs, sn = np.cos(psi), np.sin(psi)
        dfdx = np.zeros(x.shape + (4,))
        dfdx[..., 0, 2] = cs
        dfdx[..., 0, 3] = -v * sn
        dfdx[..., 1, 2] = sn
        dfdx[..., 1, 3] = v * cs
        dfdx[..., 2, 2] = -1.0 / tau_v
        dfdx[..., 2, 3] = polar.derivative(psi) / tau_v
        dfdx[..., 3, 3] = -1.0 / tau_psi
        dfdu = np.zeros(x.shape + (1,))
        dfdu[..., 3, 0] = 1.0 / tau_psi
        return dfdx, dfdu

    # psi is not declared an angle (angle_states): psi' = (u - psi) / tau_psi with an absolute
    # set-point u is not 2 pi-periodic in psi, so psi and psi + 2 pi are different states
    return Plant(dynamics, 4, 1, (0, 1), jacobians, STATE_NAMES, ("u_rad",))
