"""A compiled lap kernel for the AWE case, composed from :mod:`flexilc.core.kernels`.

Same algorithm, operation for operation, as :class:`flexilc.core.ClosedLoopSimulator` with the
AWE plant and :class:`~flexilc.cases.awe.pursuit.PurePursuit` (tests compare the two), but one
compiled loop: a 16 s lap takes about 2 ms instead of about 0.3 s. Paths or polars without a
compiled representation fall back to the Python simulator.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from flexilc.core import ClosedLoopSimulator, LapTrajectory, PathLostError, Reference
from flexilc.core.kernels import (
    INTERP_LINEAR,
    INTERP_ZOH,
    feedforward_eval,
    path_eval,
    project_on_path,
    wrap_angle,
)

__all__ = ["AWESimulator"]

STATUS_OK, STATUS_DISTANCE, STATUS_TIME = 0, 1, 2


@njit(cache=True, inline="always")
def _polar_speed(psi, kind, params, coef):  # pragma: no cover - compiled
    if kind == 0:
        sn = math.sin(psi)
        return params[0] * (1.0 - params[1] * sn * sn) * (1.0 - params[2] * (1.0 + sn) / 2.0)
    phi = psi / (2.0 * math.pi)
    phi = phi - math.floor(phi)
    K = coef.shape[0]
    k = int(phi * K)
    if k >= K:
        k = K - 1
    t = phi - k / K
    return coef[k, 0, 0] + t * (coef[k, 1, 0] + t * (coef[k, 2, 0] + t * coef[k, 3, 0]))


@njit(cache=True, inline="always")
def _rhs(x, u, polar_kind, polar_params, polar_coef, tau_v, tau_psi, out):  # pragma: no cover
    v = x[2]
    psi = x[3]
    out[0] = v * math.cos(psi)
    out[1] = v * math.sin(psi)
    out[2] = (_polar_speed(psi, polar_kind, polar_params, polar_coef) - v) / tau_v
    out[3] = (u - psi) / tau_psi


@njit(cache=True, inline="always")
def _pursuit(kind, params, coef, rx, ry, s, px, py, lead, q, d1, d2):  # pragma: no cover
    path_eval(kind, params, coef, s + lead, q, d1, d2)
    return wrap_angle(math.atan2(q[1] - ry, q[0] - rx) - math.atan2(q[1] - py, q[0] - px))


@njit(cache=True)
def awe_lap_kernel(x0, s_guess, lead_state, lead_input, has_lead,
                   path_kind, path_params, path_coef,
                   ff_values, ff_s0, ff_ds, ff_mode,
                   polar_kind, polar_params, polar_coef, tau_v, tau_psi,
                   lead, dt, window, max_steps, max_distance):  # pragma: no cover - compiled
    """Fly one AWE lap; returns ``(time, state, input, s, n_rows, status)``."""
    cap = max_steps + 2
    T = np.empty(cap)
    X = np.empty((cap, 4))
    U = np.empty(cap)
    S = np.empty(cap)
    p = np.empty(2)
    d1 = np.empty(2)
    d2 = np.empty(2)
    q = np.empty(2)
    e1 = np.empty(2)
    e2 = np.empty(2)
    ff = np.empty(1)
    r = np.empty(2)
    x = x0.copy()
    xt = np.empty(4)
    k1 = np.empty(4)
    k2 = np.empty(4)
    k3 = np.empty(4)
    k4 = np.empty(4)
    r[0] = x[0]
    r[1] = x[1]
    s = project_on_path(path_kind, path_params, path_coef, r, s_guess, window, p, d1, d2)
    row = 0
    if has_lead:
        r[0] = lead_state[0]
        r[1] = lead_state[1]
        T[0] = -dt
        X[0] = lead_state
        U[0] = lead_input
        S[0] = project_on_path(path_kind, path_params, path_coef, r, s, window, e1, e2, q)
        row = 1
    step = 0
    status = STATUS_OK
    while True:
        t = step * dt
        r[0] = x[0]
        r[1] = x[1]
        if step > 0:
            s = project_on_path(path_kind, path_params, path_coef, r, s, window, p, d1, d2)
        dist = math.hypot(x[0] - p[0], x[1] - p[1])
        if dist > max_distance:
            status = STATUS_DISTANCE
            break
        if step > max_steps:
            status = STATUS_TIME
            break
        feedforward_eval(ff_values, ff_s0, ff_ds, ff_mode, s, ff)
        u = ff[0] + _pursuit(path_kind, path_params, path_coef, x[0], x[1], s, p[0], p[1],
                             lead, q, e1, e2)
        T[row] = t
        X[row] = x
        U[row] = u
        S[row] = s
        row += 1
        if s >= 1.0:
            break
        # RK4, set-point held over the step
        _rhs(x, u, polar_kind, polar_params, polar_coef, tau_v, tau_psi, k1)
        for i in range(4):
            xt[i] = x[i] + 0.5 * dt * k1[i]
        _rhs(xt, u, polar_kind, polar_params, polar_coef, tau_v, tau_psi, k2)
        for i in range(4):
            xt[i] = x[i] + 0.5 * dt * k2[i]
        _rhs(xt, u, polar_kind, polar_params, polar_coef, tau_v, tau_psi, k3)
        for i in range(4):
            xt[i] = x[i] + dt * k3[i]
        _rhs(xt, u, polar_kind, polar_params, polar_coef, tau_v, tau_psi, k4)
        for i in range(4):
            x[i] = x[i] + dt / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])
        step += 1
    return T, X, U, S, row, status


class AWESimulator(ClosedLoopSimulator):
    """The closed loop of the AWE case, on the compiled kernel where it can be.

    Parameters
    ----------
    plant : Plant
        From :func:`~flexilc.cases.awe.plant.awe_plant` (used by the Python fallback).
    pursuit : PurePursuit
        The feedback (Section III.B); the kernel reads its ``lead`` s_t.
    polar : ParametricPolar or TabulatedPolar
        The velocity polar V_ss (Fig. 5) of ``plant``; the kernel reads it through
        ``kernel_spec``.
    tau_v, tau_psi : float
        The plant's time constants, s (Table I: 1 s and 0.1 s; the kernel has its own copy
        of eq. (27), so these must match ``plant``).
    compiled : bool
        False forces the pure-Python simulator (for checking the kernel).
    **kwargs : dict
        Passed to :class:`~flexilc.core.ClosedLoopSimulator`: ``dt`` (s),
        ``projection_window``, ``projection_method`` (the compiled kernel ignores it: Newton
        with a golden-section fallback), ``max_lap_time`` (s), ``max_path_distance`` (m).
    """

    def __init__(self, plant, pursuit, polar, tau_v, tau_psi, compiled: bool = True, **kwargs):
        super().__init__(plant, pursuit, **kwargs)
        self.pursuit, self.polar = pursuit, polar
        self.tau_v, self.tau_psi = float(tau_v), float(tau_psi)
        self.compiled = compiled

    def simulate_lap(self, x0, reference: Reference, s_guess=0.0, lead_in=None) -> LapTrajectory:
        if not self.compiled:
            return super().simulate_lap(x0, reference, s_guess, lead_in)
        try:
            path_kind, path_params, path_coef = reference.path.kernel_spec()
        except NotImplementedError:
            return super().simulate_lap(x0, reference, s_guess, lead_in)
        polar_kind, polar_params, polar_coef = self.polar.kernel_spec()
        ff = reference.feedforward
        mode = INTERP_ZOH if ff.interpolation == "zoh" else INTERP_LINEAR
        has_lead = lead_in is not None
        lead_state = np.asarray(lead_in[0], dtype=float) if has_lead else np.zeros(4)
        lead_input = float(np.asarray(lead_in[1]).ravel()[0]) if has_lead else 0.0
        max_steps = int(math.ceil(self.max_lap_time / self.dt))
        T, X, U, S, rows, status = awe_lap_kernel(
            np.asarray(x0, dtype=float), float(s_guess), lead_state, lead_input, has_lead,
            path_kind, path_params, np.ascontiguousarray(path_coef),
            np.ascontiguousarray(ff.values), ff.s0, ff.ds, mode,
            polar_kind, polar_params, np.ascontiguousarray(polar_coef),
            self.tau_v, self.tau_psi, self.pursuit.lead, self.dt, self.projection_window,
            max_steps, self.max_path_distance if math.isfinite(self.max_path_distance) else 1e300,
        )
        trajectory = LapTrajectory(
            time=T[:rows].copy(), state=X[:rows].copy(), input=U[:rows, None].copy(),
            path_position=S[:rows].copy(), lap_time=float(T[rows - 1]) if rows else 0.0,
            n_lead_in=int(has_lead),
        )
        if status != STATUS_OK:
            # the kernel stops before recording the failing step: it is one step after the last row
            where = (f"t={trajectory.time[-1] + self.dt:.3f} s, just after s="
                     f"{trajectory.path_position[-1]:.4f}" if rows > has_lead else "at the start")
            reason = (f"farther than {self.max_path_distance:g} m from the reference path"
                      if status == STATUS_DISTANCE else
                      f"lap not finished within {self.max_lap_time:g} s")
            raise PathLostError(f"path lost {where}: {reason}", trajectory)
        return trajectory
