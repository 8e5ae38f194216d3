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
    """Pure pursuit with target lead ``lead`` (s_t, Table I: 0.02) in path variable.

    Parameters
    ----------
    lead : float
        Target lead s_t (Table I: 0.02), dimensionless path variable: the target is
        ``p(s + lead)``, on average 2.5 m ahead on the 124.8 m figure-8 (s is not arc
        length).
    """

    lead: float = 0.02

    def heading(self, r: NDArray, s, path: Path) -> NDArray:
        """Angle from position ``r`` to the target ``p(s + lead)``.

        Parameters
        ----------
        r : ndarray, shape (..., 2)
            Positions ``(r_x, r_y)`` (m).
        s : float or array_like
            Path position(s) of eq. (4), broadcast against ``r[..., 0]``.
        path : Path
            The reference path.

        Returns
        -------
        ndarray
            Pursuit heading (rad, in [-pi, pi]).
        """
        target = path.evaluate(np.asarray(s) + self.lead)
        return np.arctan2(target[..., 1] - r[..., 1], target[..., 0] - r[..., 0])

    def heading_on_path(self, s, path: Path) -> NDArray:
        """Angle from ``p(s)`` to ``p(s + lead)``.

        Parameters
        ----------
        s : float or array_like
            Path position(s).
        path : Path
            The reference path.

        Returns
        -------
        ndarray
            The pursuit heading seen from the path itself (rad, in [-pi, pi]), the shape
            of ``s``.
        """
        return self.heading(path.evaluate(s), s, path)

    def __call__(self, x: NDArray, s: float, path: Path) -> NDArray:
        """Feedback ``u_fb``, shape (1,).

        Parameters
        ----------
        x : ndarray, shape (4,)
            Plant state ``[r_x, r_y, v, psi]`` (m, m, m/s, rad); only the position is used.
        s : float
            Path position of ``x`` (eq. (4)).
        path : Path
            The reference path.

        Returns
        -------
        ndarray, shape (1,)
            ``wrap(pursuit_heading(r) - pursuit_heading_on_path(s))`` (rad), zero on the path.
        """
        r = x[..., :2]
        return np.atleast_1d(wrap_angle(self.heading(r, s, path) - self.heading_on_path(s, path)))

    def initial_feedforward(self, path: Path):
        """``u_ff^0(s)``: the on-path pursuit heading, unwrapped along s.

        Parameters
        ----------
        path : Path
            The nominal path.

        Returns
        -------
        callable
            ``feedforward(s) -> ndarray, shape (len(s), 1)`` (rad) for a 1-D array ``s``
            of increasing path positions; unwrapped, so continuous along the lap.
        """

        def feedforward(s: NDArray) -> NDArray:
            return np.unwrap(self.heading_on_path(np.asarray(s), path))[:, None]

        return feedforward
