"""Closed-loop simulation of one lap (Fig. 2): feedforward in s plus path-following feedback.

Fixed-step RK4 with the set-point held over each step. At every step the controller projects
the position onto the current reference path (eq. 4, bracket following the previous s),
looks up the feedforward there (Section II.C) and adds the feedback. A lap ends at the first
sample whose path position reaches 1 (the position wraps past the end of the path); that
sample is also the first of the next lap in continuous operation.

This is the pure-Python reference implementation: it works with any plant and any feedback
written in Python. Plug-ins may override :meth:`ClosedLoopSimulator.simulate_lap` with a
compiled kernel built from :mod:`flexilc.core.kernels` (the AWE case does).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from .errors import ConfigurationError, PathLostError
from .lap import LapRecord
from .paths import Path
from .plant import Plant
from .projection import path_position
from .reference import Reference

__all__ = ["FeedbackLaw", "LapTrajectory", "ClosedLoopSimulator", "wrap_angle", "rk4_step"]

FeedbackLaw = Callable[[NDArray[np.float64], float, Path], NDArray[np.float64]]
"""``feedback(x, s, path) -> u_fb``; must vanish when ``x`` is on ``path`` at ``s``.

The type of the path-following feedback a :class:`ClosedLoopSimulator` adds to the
feedforward, ``u = u_ff(s) + u_fb`` (Fig. 2): any callable with this signature (a function,
or an object with ``__call__`` such as the AWE case's ``PurePursuit``). It must vanish on the
path so that, on the path, the applied input is the feedforward the ILC optimised.

Parameters
----------
x : ndarray, shape (n,)
    Current state of the plant.
s : float
    Its path position on ``path`` (eq. 4), continuous (may leave [0, 1) near the lap ends).
path : Path
    The reference path the lap is flown on.

Returns
-------
u_fb : ndarray, shape (m,)
    Feedback input, added to ``u_ff(s)``.
"""


def wrap_angle(angle):
    """Angle(s) wrapped to [-pi, pi).

    Parameters
    ----------
    angle : float or ndarray
        Angle(s) (rad), any real value.

    Returns
    -------
    float or ndarray
        ``angle - 2 pi k`` in [-pi, pi), same shape as ``angle``.
    """
    return angle - 2.0 * np.pi * np.floor((angle + np.pi) / (2.0 * np.pi))


def rk4_step(dynamics, x: NDArray, u: NDArray, dt: float) -> NDArray:
    """One classical Runge-Kutta step of ``x_dot = f(x, u)`` with ``u`` held.

    Parameters
    ----------
    dynamics : callable
        ``f(x, u) -> x_dot`` (eq. 2), e.g. :attr:`Plant.dynamics`.
    x : ndarray, shape (n,)
        State at the start of the step.
    u : ndarray, shape (m,)
        Input, held constant over the step (zero-order hold of the set-point).
    dt : float
        Step length (s).

    Returns
    -------
    ndarray, shape (n,)
        State after ``dt``.
    """
    k1 = dynamics(x, u)
    k2 = dynamics(x + 0.5 * dt * k1, u)
    k3 = dynamics(x + 0.5 * dt * k2, u)
    k4 = dynamics(x + dt * k3, u)
    return x + dt / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)


@dataclass
class LapTrajectory(LapRecord):
    """A simulated lap: a :class:`LapRecord` with its lap time.

    Row ``i`` holds the state at ``time[i]`` and the input applied from ``time[i]`` to
    ``time[i] + dt``. The last row is the boundary sample (path position >= 1). When the lap
    followed another one (continuous operation), row 0 is the previous lap's last step,
    re-projected onto this lap's path, at ``time = -dt``: ``n_lead_in`` is then 1.

    Parameters
    ----------
    time : ndarray, shape (M,)
        Sample times (s), 0 at the lap's start state (``-dt`` for a lead-in row).
    state : ndarray, shape (M, n)
        States ``x(t)``.
    input : ndarray, shape (M, m)
        Applied inputs ``u(t) = u_ff(s) + u_fb``, each held until the next sample.
    path_position : ndarray, shape (M,)
        Path position ``s(t)`` on the lap's reference path (eq. 4), continuous (unwrapped):
        the boundary sample has ``s >= 1``; a lead-in row lies just before the start.
    lap_time : float
        Time (s) of the boundary sample: the duration of the lap.
    n_lead_in : int
        Number of lead-in rows before the lap start (0, or 1 in continuous operation).
    """

    lap_time: float = 0.0
    n_lead_in: int = 0

    @property
    def in_lap(self) -> slice:
        """Rows of this lap proper: ``0 <= t < lap_time`` (boundary and lead-in excluded)."""
        return slice(self.n_lead_in, len(self.time) - 1)


class ClosedLoopSimulator:
    """Simulate laps of ``plant`` under feedforward plus ``feedback``.

    Parameters
    ----------
    plant : Plant
    feedback : FeedbackLaw
        ``feedback(x, s, path) -> u_fb``, vanishing on the reference path.
    dt : float
        Integration step (s); the set-point is held over each step.
    projection_window : float
        Half-width of the local projection bracket in path variable.
    projection_method : {'newton', 'golden'}
    max_lap_time : float
        A lap taking longer than this (s) raises :class:`PathLostError`.
    max_path_distance : float
        Distance from the reference path (m) beyond which the path counts as lost.
    """

    def __init__(
        self,
        plant: Plant,
        feedback: FeedbackLaw,
        dt: float = 0.005,
        projection_window: float = 0.02,
        projection_method: str = "newton",
        max_lap_time: float = 600.0,
        max_path_distance: float = math.inf,
    ) -> None:
        if not dt > 0:
            raise ConfigurationError(f"dt must be positive, got {dt}")
        if not 0 < projection_window < 0.5:
            raise ConfigurationError(f"projection_window must be in (0, 0.5), "
                                     f"got {projection_window}")
        if not max_lap_time > 0 or not max_path_distance > 0:
            raise ConfigurationError("max_lap_time and max_path_distance must be positive")
        self.plant = plant
        self.feedback = feedback
        self.dt = float(dt)
        self.projection_window = float(projection_window)
        self.projection_method = projection_method
        self.max_lap_time = float(max_lap_time)
        self.max_path_distance = float(max_path_distance)

    def simulate_lap(
        self,
        x0: NDArray[np.float64],
        reference: Reference,
        s_guess: float = 0.0,
        lead_in: tuple[NDArray, NDArray] | None = None,
    ) -> LapTrajectory:
        """Fly one lap from ``x0`` until the path position reaches 1.

        Parameters
        ----------
        x0 : ndarray, shape (n,)
        reference : Reference
        s_guess : float
            Where on the path ``x0`` is expected (centre of the first projection bracket).
        lead_in : (state, input), optional
            The previous lap's last step, prepended (re-projected on this path) so that the
            lap can be re-parameterised at s = 0.

        Raises
        ------
        PathLostError
            If the system strays farther than ``max_path_distance`` from the path or the lap
            exceeds ``max_lap_time``; the error carries the samples so far.
        """
        plant, path, ff = self.plant, reference.path, reference.feedforward
        pos = list(plant.position_indices)
        window, method, dt = self.projection_window, self.projection_method, self.dt
        x = np.array(x0, dtype=float)
        s = path_position(path, x[pos], s_guess, window, method)
        times, states, inputs, positions = [], [], [], []
        n_lead = 0
        if lead_in is not None:
            x_prev, u_prev = (np.asarray(a, dtype=float) for a in lead_in)
            times.append(-dt)
            states.append(x_prev)
            inputs.append(np.atleast_1d(u_prev))
            positions.append(path_position(path, x_prev[pos], s, window, method))
            n_lead = 1
        step = 0
        while True:
            t = step * dt
            if step > 0:
                s = path_position(path, x[pos], s, window, method)
            distance = float(np.linalg.norm(x[pos] - path.evaluate(s)))
            if distance > self.max_path_distance or t > self.max_lap_time:
                raise PathLostError(
                    f"path lost at t={t:.3f} s, s={s:.4f}: distance to the reference path "
                    f"{distance:.3f} m (limit {self.max_path_distance:g} m), lap time limit "
                    f"{self.max_lap_time:g} s",
                    self._trajectory(times, states, inputs, positions, t, n_lead),
                )
            u = ff(s) + self.feedback(x, s, path)
            times.append(t)
            states.append(x.copy())
            inputs.append(u)
            positions.append(s)
            if s >= 1.0:
                break
            x = rk4_step(plant.dynamics, x, u, dt)
            step += 1
        return self._trajectory(times, states, inputs, positions, step * dt, n_lead)

    def _trajectory(self, times, states, inputs, positions, lap_time, n_lead) -> LapTrajectory:
        n, m = self.plant.n_states, self.plant.n_inputs
        return LapTrajectory(
            time=np.asarray(times, dtype=float),
            state=np.asarray(states, dtype=float).reshape(len(states), n),
            input=np.asarray(inputs, dtype=float).reshape(len(inputs), m),
            path_position=np.asarray(positions, dtype=float),
            lap_time=float(lap_time),
            n_lead_in=n_lead,
        )
