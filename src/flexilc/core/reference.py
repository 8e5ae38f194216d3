"""What the time-domain controller follows (Fig. 2): a reference path and a feedforward in s.

Section II.C: at each instant the closest point of the current reference path gives the path
position, and the feedforward is interpolated there.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .errors import ConfigurationError
from .kernels import INTERP_LINEAR, INTERP_ZOH, feedforward_values
from .paths import Path, SplinePath

__all__ = ["Feedforward", "Reference", "path_through_prediction"]

FEEDFORWARD_INTERPOLATIONS = ("linear", "zoh")


@dataclass(frozen=True)
class Feedforward:
    """A feedforward ``u_ff(s)`` on a uniform grid of path positions.

    Parameters
    ----------
    values : ndarray, shape (K, m)
        ``u_ff`` at ``s_k = s0 + k ds``.
    s0, ds : float
        Grid start and spacing. The ILC puts one value at the middle of each path step
        (``s0 = ds / 2``): the step's zero-order-hold input.
    interpolation : {'linear', 'zoh'}
        'linear' interpolates between grid values (clamped at the ends, Section II.C);
        'zoh' holds each value over its path step ``[s_k - ds/2, s_k + ds/2)``.
    """

    values: NDArray[np.float64]
    s0: float
    ds: float
    interpolation: str = "linear"

    def __post_init__(self) -> None:
        values = np.asarray(self.values, dtype=float)
        object.__setattr__(self, "values", values[:, None] if values.ndim == 1 else values)
        if self.interpolation not in FEEDFORWARD_INTERPOLATIONS:
            raise ConfigurationError(f"feedforward interpolation must be one of "
                                     f"{FEEDFORWARD_INTERPOLATIONS}, got {self.interpolation!r}")
        if not self.ds > 0:
            raise ConfigurationError(f"feedforward grid spacing must be positive, got {self.ds}")
        if self.values.ndim != 2 or len(self.values) < 2:
            raise ConfigurationError(f"a feedforward needs values of shape (K, m) with K >= 2, "
                                     f"got {self.values.shape}")
        object.__setattr__(self, "values", np.ascontiguousarray(self.values))

    @property
    def mode(self) -> int:
        """The interpolation as the compiled kernels take it (``INTERP_LINEAR``/``INTERP_ZOH``)."""
        return INTERP_ZOH if self.interpolation == "zoh" else INTERP_LINEAR

    @property
    def grid(self) -> NDArray[np.float64]:
        """Path positions of the grid values."""
        return self.s0 + self.ds * np.arange(len(self.values))

    def __call__(self, s: ArrayLike) -> NDArray[np.float64]:
        """``u_ff(s)``, shape ``s.shape + (m,)`` (the compiled
        :func:`~flexilc.core.kernels.feedforward_eval` at each ``s``).

        Parameters
        ----------
        s : array_like
            Path position(s).

        Returns
        -------
        ndarray, shape ``s.shape + (m,)``
        """
        s = np.asarray(s, dtype=float)
        out = feedforward_values(self.values, float(self.s0), float(self.ds), self.mode,
                                 np.ascontiguousarray(s.reshape(-1)))
        return out.reshape(s.shape + (self.values.shape[1],))


@dataclass(frozen=True)
class Reference:
    """Reference path ``p^k(s)`` and feedforward ``u_ff^k(s)`` for one iteration.

    Parameters
    ----------
    path : Path
        Reference path ``p^k``; the controller projects onto it to get ``s`` (eq. 4).
    feedforward : Feedforward
        ``u_ff^k(s)``, looked up at that ``s`` (Section II.C).
    """

    path: Path
    feedforward: Feedforward


def path_through_prediction(points: ArrayLike) -> SplinePath:
    """The next reference path through ``N + 1`` predicted points at ``s_q = q / N``.

    A predicted path ``r^k + dr`` does not close on itself: its end ``P_N`` misses its start
    ``P_0`` by a gap. Rather than bend the path to close it (docs/model.md blends the gap out near
    both ends), the path is made periodic up to that translation (:class:`SplinePath` with
    ``drift = P_N - P_0``): it passes through every predicted point, including the start
    (where the next lap really begins) and the end, and continues smoothly past both ends --
    which is what the pursuit target beyond s = 1 and the projection of the previous lap's
    tail before s = 0 need.

    Parameters
    ----------
    points : array_like, shape (N + 1, dim)
        Predicted positions ``P_q`` at ``s_q = q / N``, q = 0..N (both ends included).

    Returns
    -------
    SplinePath
        Through ``P_0 .. P_{N-1}`` as knots, with ``drift = P_N - P_0``.
    """
    P = np.asarray(points, dtype=float)
    N = P.shape[0] - 1
    return SplinePath(P[:N], drift=P[N] - P[0])
