"""Shared fixtures: the figure-8 of the AWE case and a small kite-like test plant.

The plant and its Jacobians are written out here by hand (not imported from
``flexilc.cases``) so that the tests compare the library against an independent derivation.
"""

from __future__ import annotations

import numpy as np
import pytest

from flexilc.core import LissajousPath, Plant

TAU_V, TAU_PSI, VMAX, POLAR_A = 1.0, 0.1, 10.0, 0.5


def figure_eight() -> LissajousPath:
    """p(phi) = (25 sin(2 pi phi), 7.5 sin(4 pi phi + pi)); crossing at phi = 0 and 0.5."""
    return LissajousPath((25.0, 7.5), (1, 2), (0.0, np.pi))


def kite_dynamics(x, u):
    """x = [rx, ry, v, psi], u = [heading set-point]; complex-step safe (no abs/arctan2)."""
    v, psi = x[..., 2], x[..., 3]
    vss = VMAX * (1.0 - POLAR_A * np.sin(psi) ** 2)
    return np.stack(
        [v * np.cos(psi), v * np.sin(psi), (vss - v) / TAU_V, (u[..., 0] - psi) / TAU_PSI],
        axis=-1,
    )


def kite_jacobians(x, u):
    """Hand-derived df/dx and df/du of :func:`kite_dynamics`."""
    v, psi = x[..., 2], x[..., 3]
    lead = x.shape[:-1]
    A = np.zeros(lead + (4, 4))
    A[..., 0, 2] = np.cos(psi)
    A[..., 0, 3] = -v * np.sin(psi)
    A[..., 1, 2] = np.sin(psi)
    A[..., 1, 3] = v * np.cos(psi)
    A[..., 2, 2] = -1.0 / TAU_V
    A[..., 2, 3] = -VMAX * POLAR_A * 2.0 * np.sin(psi) * np.cos(psi) / TAU_V
    A[..., 3, 3] = -1.0 / TAU_PSI
    B = np.zeros(lead + (4, 1))
    B[..., 3, 0] = 1.0 / TAU_PSI
    return A, B


def kite_plant(analytic: bool = True) -> Plant:
    return Plant(kite_dynamics, 4, 1, (0, 1), kite_jacobians if analytic else None)


def states_near_path(path, s, rng, offset=0.3):
    """Kite states near ``path`` at path positions ``s``: position a little off the path
    along the normal, heading near the tangent, speed near 8 m/s (so ds/dt > 0)."""
    s = np.asarray(s, dtype=float)
    p, t = path.evaluate(s), path.evaluate(s, 1)
    normal = np.stack([-t[..., 1], t[..., 0]], axis=-1) / np.linalg.norm(t, axis=-1)[..., None]
    r = p + normal * rng.uniform(-offset, offset, s.shape)[..., None]
    heading = np.arctan2(t[..., 1], t[..., 0]) + rng.uniform(-0.2, 0.2, s.shape)
    v = rng.uniform(6.0, 10.0, s.shape)
    return np.concatenate([r, v[..., None], heading[..., None]], axis=-1)


@pytest.fixture
def rng():
    return np.random.default_rng(20240613)


@pytest.fixture
def fig8():
    return figure_eight()
