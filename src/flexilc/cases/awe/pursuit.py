"""Pure-pursuit path-following feedback (Section III.B) with the lead of MODEL.md.

The target is ``p(s + s_t)``; the pursuit heading is the angle from the kite to the target.
The feedback is the difference between that heading and the one seen from the path point
itself, so it vanishes on the reference path:

    u(t) = u_ff(s) + wrap(pursuit_heading(r) - pursuit_heading_on_path(s)).

Lap 1 uses ``u_ff^0(s) = pursuit_heading_on_path(s)`` (unwrapped): plain pure pursuit.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from flexilc.core import Path, wrap_angle

__all__ = ["PurePursuit"]


@dataclass(frozen=True)
class PurePursuit:
    """Pure pursuit with target lead ``lead`` (s_t, Table I: 0.02) in path variable."""

    lead: float = 0.02

    def heading(self, r: NDArray, s, path: Path) -> NDArray:
        """Angle from position ``r`` to the target ``p(s + lead)``."""
        target = path.evaluate(np.asarray(s) + self.lead)
        return np.arctan2(target[..., 1] - r[..., 1], target[..., 0] - r[..., 0])

    def heading_on_path(self, s, path: Path) -> NDArray:
        """Angle from ``p(s)`` to ``p(s + lead)``."""
        return self.heading(path.evaluate(s), s, path)

    def __call__(self, x: NDArray, s: float, path: Path) -> NDArray:
        """Feedback ``u_fb``, shape (1,)."""
        r = x[..., :2]
        return np.atleast_1d(wrap_angle(self.heading(r, s, path) - self.heading_on_path(s, path)))

    def initial_feedforward(self, path: Path):
        """``u_ff^0(s)``: the on-path pursuit heading, unwrapped along s."""

        def feedforward(s: NDArray) -> NDArray:
            return np.unwrap(self.heading_on_path(np.asarray(s), path))[:, None]

        return feedforward
