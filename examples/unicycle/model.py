"""The plant: a unicycle-type ground vehicle steered by curvature, with a speed set-point.

State ``x = [x, y, v, theta]`` (position in m, speed in m/s, heading in rad, unwrapped),
input ``u = [v_sp, kappa]`` (speed set-point in m/s, path curvature set-point in 1/m):

    x'     = v cos(theta)
    y'     = v sin(theta)
    v'     = (v_sp - v) / tau_v - c_scrub (v^2 kappa)^2
    theta' = v kappa

The speed follows its set-point with time constant ``tau_v``; cornering costs speed (tyre
scrub), in proportion to the square of the lateral acceleration ``v^2 kappa``. That couples
the geometry of the path to the objective: a flatter line through the tight ends of the
circuit is faster, so the learned path is free to move inside the waypoint boxes.

Written once, as two numba kernels of flexilc's fixed signatures (``params = [tau_v,
c_scrub]``): :func:`unicycle_dynamics` and its analytic :func:`unicycle_jacobians`. The
compiled closed loop calls them through function pointers; the ILC's vectorised model is a
compiled loop over the same kernels (:meth:`flexilc.Plant.from_kernels`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from flexilc import DYNAMICS_SIGNATURE, JACOBIANS_SIGNATURE, Plant, typed_kernel

__all__ = ["VehicleParameters", "unicycle_plant", "unicycle_dynamics", "unicycle_jacobians",
           "STATE_NAMES", "INPUT_NAMES", "V_INDEX", "THETA_INDEX", "SPEED_INPUT",
           "CURVATURE_INPUT"]

STATE_NAMES = ("x_m", "y_m", "v_mps", "theta_rad")
INPUT_NAMES = ("v_sp_mps", "kappa_per_m")
V_INDEX, THETA_INDEX = 2, 3
SPEED_INPUT, CURVATURE_INPUT = 0, 1


@dataclass(frozen=True)
class VehicleParameters:
    """Physical parameters of the vehicle."""

    tau_v: float = 0.5  # s, speed-loop time constant
    c_scrub: float = 0.05  # s^3/m^2: deceleration per (lateral acceleration)^2


@typed_kernel(DYNAMICS_SIGNATURE)
def unicycle_dynamics(x, u, params, out):  # pragma: no cover - compiled
    """``out = f(x, u)`` (module docstring), ``params = [tau_v, c_scrub]``."""
    v, theta, kappa = x[2], x[3], u[1]
    lateral = v * v * kappa
    out[0] = v * math.cos(theta)
    out[1] = v * math.sin(theta)
    out[2] = (u[0] - v) / params[0] - params[1] * lateral * lateral
    out[3] = v * kappa


@typed_kernel(JACOBIANS_SIGNATURE)
def unicycle_jacobians(x, u, params, dfdx, dfdu):  # pragma: no cover - compiled
    """Analytic ``df/dx`` (4, 4) and ``df/du`` (4, 2) of :func:`unicycle_dynamics`."""
    v, theta, kappa = x[2], x[3], u[1]
    tau_v, c = params[0], params[1]
    for i in range(4):
        for j in range(4):
            dfdx[i, j] = 0.0
        dfdu[i, 0] = 0.0
        dfdu[i, 1] = 0.0
    dfdx[0, 2] = math.cos(theta)
    dfdx[0, 3] = -v * math.sin(theta)
    dfdx[1, 2] = math.sin(theta)
    dfdx[1, 3] = v * math.cos(theta)
    dfdx[2, 2] = -1.0 / tau_v - 4.0 * c * v * v * v * kappa * kappa
    dfdu[2, 0] = 1.0 / tau_v
    dfdu[2, 1] = -2.0 * c * v * v * v * v * kappa
    dfdx[3, 2] = kappa
    dfdu[3, 1] = v


def unicycle_plant(params: VehicleParameters | None = None) -> Plant:
    """The vehicle as a compiled :class:`flexilc.Plant` (n = 4 states, m = 2 inputs)."""
    params = params or VehicleParameters()
    # theta winds up by 2 pi a lap: declared an angle, so dx_0 takes it on the nearest branch
    return Plant.from_kernels(unicycle_dynamics, [params.tau_v, params.c_scrub], n_states=4,
                              n_inputs=2, position_indices=(0, 1),
                              jacobians=unicycle_jacobians, state_names=STATE_NAMES,
                              input_names=INPUT_NAMES, angle_states=(THETA_INDEX,))
