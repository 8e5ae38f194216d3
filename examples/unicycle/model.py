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

The dynamics use only ``+ - * /``, ``cos`` and ``sin``: complex-step safe, so the
:class:`flexilc.Plant` differentiates them itself (no Jacobians supplied).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from flexilc import Plant

__all__ = ["VehicleParameters", "unicycle_plant", "STATE_NAMES", "INPUT_NAMES",
           "V_INDEX", "THETA_INDEX", "SPEED_INPUT", "CURVATURE_INPUT"]

STATE_NAMES = ("x_m", "y_m", "v_mps", "theta_rad")
INPUT_NAMES = ("v_sp_mps", "kappa_per_m")
V_INDEX, THETA_INDEX = 2, 3
SPEED_INPUT, CURVATURE_INPUT = 0, 1


@dataclass(frozen=True)
class VehicleParameters:
    """Physical parameters of the vehicle."""

    tau_v: float = 0.5  # s, speed-loop time constant
    c_scrub: float = 0.05  # s^3/m^2: deceleration per (lateral acceleration)^2


def unicycle_plant(params: VehicleParameters | None = None) -> Plant:
    """The vehicle as a :class:`flexilc.Plant` (n = 4 states, m = 2 inputs)."""
    params = params or VehicleParameters()
    tau_v, c_scrub = params.tau_v, params.c_scrub

    def dynamics(x: NDArray, u: NDArray) -> NDArray:
        v, theta = x[..., 2], x[..., 3]
        v_sp, kappa = u[..., 0], u[..., 1]
        lateral = v * v * kappa
        return np.stack(
            [v * np.cos(theta), v * np.sin(theta),
             (v_sp - v) / tau_v - c_scrub * lateral * lateral, v * kappa],
            axis=-1,
        )

    # theta winds up by 2 pi a lap: declared an angle, so dx_0 takes it on the nearest branch
    return Plant(dynamics, n_states=4, n_inputs=2, position_indices=(0, 1),
                 state_names=STATE_NAMES, input_names=INPUT_NAMES, angle_states=(THETA_INDEX,))
