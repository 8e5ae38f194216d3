"""The vehicle's own path-following feedback and its initial feedforward.

Feedback (curvature only; the speed set-point is pure feedforward):

    kappa_fb = -k_lat e - k_head wrap(theta - theta_path(s))

with ``e`` the signed lateral offset from ``p(s)`` (positive to the left of the path) and
``theta_path(s)`` the path's tangent heading. On the reference path the vehicle is at
``p(s)`` and, a unicycle moving along its heading, points along the tangent: both terms vanish,
as flexible-time ILC requires of the feedback. Linearised about the path, the offset obeys
``e'' + k_head e' + k_lat e = 0`` in arc length, whatever the speed: with the defaults a
critically damped response over about 1.5 m.

Lap 1 flies the nominal path with a constant speed set-point and the path's own curvature as
feedforward.

The law is written once, as the kernel :func:`path_follower_feedback` of flexilc's feedback
signature; :class:`PathFollower` is that kernel with its gains, usable from Python and by the
compiled closed loop.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from flexilc import FEEDBACK_SIGNATURE, CompiledFeedback, Path, kernels, typed_kernel

__all__ = ["PathFollower", "path_follower_feedback", "path_curvature", "initial_feedforward"]


def path_curvature(path: Path, s) -> NDArray[np.float64]:
    """Signed curvature ``(x' y'' - y' x'') / |p'|^3`` of a planar path at ``s`` (1/m)."""
    d1, d2 = path.evaluate(s, 1), path.evaluate(s, 2)
    cross = d1[..., 0] * d2[..., 1] - d1[..., 1] * d2[..., 0]
    return cross / np.linalg.norm(d1, axis=-1) ** 3


@typed_kernel(FEEDBACK_SIGNATURE)
def path_follower_feedback(x, s, kind, path_params, coef, gains, work, out):  # pragma: no cover
    """``out = [0, -k_lat e - k_head wrap(theta - theta_path(s))]``, ``gains = [k_lat, k_head]``."""
    p, d1, d2 = work[0:2], work[2:4], work[4:6]
    kernels.path_eval(kind, path_params, coef, s, p, d1, d2)
    norm = math.sqrt(d1[0] * d1[0] + d1[1] * d1[1])
    lateral = (d1[0] * (x[1] - p[1]) - d1[1] * (x[0] - p[0])) / norm  # left of the path > 0
    heading_error = kernels.wrap_angle(x[3] - math.atan2(d1[1], d1[0]))
    out[0] = 0.0
    out[1] = -gains[0] * lateral - gains[1] * heading_error


@dataclass(frozen=True)
class PathFollower:
    """Lateral-offset and heading feedback on the curvature input.

    Parameters
    ----------
    k_lat : float
        Gain on the lateral offset (1/m^2).
    k_head : float
        Gain on the heading error (1/m).
    """

    k_lat: float = 0.44
    k_head: float = 1.33

    @property
    def feedback(self) -> CompiledFeedback:
        """The law as a :class:`flexilc.CompiledFeedback` (for the compiled closed loop)."""
        return CompiledFeedback(path_follower_feedback, [self.k_lat, self.k_head], 2)

    def __call__(self, x: NDArray, s: float, path: Path) -> NDArray[np.float64]:
        """``u_fb = [0, kappa_fb]`` for state ``x`` at path position ``s``."""
        return self.feedback(x, s, path)


def initial_feedforward(path: Path, speed: float) -> Callable[[NDArray], NDArray]:
    """``u_ff^0(s) = [speed, curvature of the path at s]``."""

    def feedforward(s: NDArray) -> NDArray:
        s = np.asarray(s, dtype=float)
        return np.stack([np.full(s.shape, float(speed)), path_curvature(path, s)], axis=-1)

    return feedforward
