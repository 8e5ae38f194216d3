"""Pure-pursuit path-following feedback (Section III.B) with the lead of docs/model.md.

The target is ``p(s + s_t)``; the pursuit heading is the angle from the kite to the target.
The feedback is the difference between that heading and the one seen from the path point
itself, so it vanishes on the reference path:

    u(t) = u_ff(s) + wrap(pursuit_heading(r) - pursuit_heading_on_path(s)).

Lap 1 uses ``u_ff^0(s) = pursuit_heading_on_path(s)`` (unwrapped): plain pure pursuit.

Written once, as the kernel :func:`pursuit_feedback` (and :func:`pursuit_heading`); the
compiled closed loop calls it through a function pointer and :class:`PurePursuit` calls the
same kernels from Python.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from flexilc.core import (
    FEEDBACK_SIGNATURE,
    CompiledFeedback,
    Path,
    kernel,
    typed_kernel,
)
from flexilc.core.kernels import path_eval, wrap_angle

__all__ = ["PurePursuit", "pursuit_feedback", "pursuit_heading", "pursuit_headings"]


@kernel(inline="always")
def pursuit_heading(kind, params, coef, rx, ry, s, lead, q, d1, d2):  # pragma: no cover
    """Angle (rad) from ``(rx, ry)`` to the target ``p(s + lead)`` on the path.

    Parameters
    ----------
    kind, params, coef :
        The path (``Path.kernel_spec()``).
    rx, ry : float
        Position (m).
    s : float
        Path position.
    lead : float
        Target lead s_t (path variable).
    q, d1, d2 : ndarray, shape (2,)
        Scratch (written: the target and the path's derivatives there).

    Returns
    -------
    float
        ``atan2`` of the target's offset, in [-pi, pi].
    """
    path_eval(kind, params, coef, s + lead, q, d1, d2)
    return math.atan2(q[1] - ry, q[0] - rx)


@typed_kernel(FEEDBACK_SIGNATURE)
def pursuit_feedback(x, s, kind, params, coef, gains, work, out):  # pragma: no cover
    """``out[0] = wrap(pursuit_heading(r) - pursuit_heading(p(s)))``, ``gains = [lead]``.

    Parameters
    ----------
    x : ndarray, shape (4,)
        State; only the position ``x[:2]`` is used.
    s : float
        Its path position.
    kind, params, coef :
        The reference path.
    gains : ndarray, shape (1,)
        ``[lead]``, the target lead s_t.
    work : ndarray
        Scratch (``FEEDBACK_WORK_SIZE`` floats).
    out : ndarray, shape (1,)
        Written: the feedback (rad), zero on the path.
    """
    p, d1, d2, q = work[0:2], work[2:4], work[4:6], work[6:8]
    path_eval(kind, params, coef, s, p, d1, d2)
    px, py, lead = p[0], p[1], gains[0]
    out[0] = wrap_angle(pursuit_heading(kind, params, coef, x[0], x[1], s, lead, q, d1, d2)
                        - pursuit_heading(kind, params, coef, px, py, s, lead, q, d1, d2))


@kernel
def pursuit_headings(kind, params, coef, r, s, lead):  # pragma: no cover - compiled
    """:func:`pursuit_heading` for each row of ``r`` at its path position.

    Parameters
    ----------
    kind, params, coef :
        The path (``Path.kernel_spec()``).
    r : ndarray, shape (M, 2)
        Positions (m).
    s : ndarray, shape (M,)
        Path positions.
    lead : float
        Target lead s_t.

    Returns
    -------
    ndarray, shape (M,)
        Headings (rad).
    """
    out = np.empty(s.shape[0])
    q, d1, d2 = np.empty(2), np.empty(2), np.empty(2)
    for i in range(s.shape[0]):
        out[i] = pursuit_heading(kind, params, coef, r[i, 0], r[i, 1], s[i], lead, q, d1, d2)
    return out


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

    @property
    def feedback(self) -> CompiledFeedback:
        """The law as a :class:`~flexilc.core.CompiledFeedback` (for the compiled loop)."""
        return CompiledFeedback(pursuit_feedback, [self.lead], 1)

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
        r = np.asarray(r, dtype=float)
        s = np.asarray(s, dtype=float)
        shape = np.broadcast_shapes(r.shape[:-1], s.shape)
        R = np.ascontiguousarray(np.broadcast_to(r, shape + (2,)).reshape(-1, 2))
        S = np.ascontiguousarray(np.broadcast_to(s, shape).reshape(-1))
        kind, params, coef = path.kernel_spec()
        return pursuit_headings(kind, np.ascontiguousarray(params, dtype=float),
                                np.ascontiguousarray(coef, dtype=float), R, S,
                                float(self.lead)).reshape(shape)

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
        """Feedback ``u_fb``, shape (1,) (the compiled :func:`pursuit_feedback`).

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
        return self.feedback(x, s, path)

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
