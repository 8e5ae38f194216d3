"""The user's plant: time-domain dynamics x_dot = f(x, u) (eq. 2) and its Jacobians.

The user supplies ``f`` only, vectorised over leading axes (``x`` of shape ``(..., n)``, ``u``
of shape ``(..., m)``). Jacobians are then obtained by complex-step differentiation, exact to
machine precision for any ``f`` written with complex-safe numpy operations (no ``abs``,
``np.maximum`` or ``arctan2`` of the state). A plant that cannot be differentiated that way
(a tabulated polar, say) passes its own ``jacobians``.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

__all__ = ["Plant", "complex_step_jacobians"]

Dynamics = Callable[[NDArray, NDArray], NDArray]
Jacobians = Callable[[NDArray, NDArray], tuple[NDArray, NDArray]]

_COMPLEX_STEP = 1e-30


def complex_step_jacobians(
    dynamics: Dynamics, x: NDArray[np.float64], u: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """``df/dx`` and ``df/du`` by complex step, ``Im f(z + i h e_j) / h``, vectorised.

    All ``n + m`` perturbations are stacked into one call of ``dynamics``.

    Parameters
    ----------
    dynamics : callable
        ``f(x, u) -> x_dot`` (eq. 2), vectorised over leading axes and written with
        complex-safe numpy operations (module docstring).
    x : ndarray, shape (..., n)
        States at which to differentiate.
    u : ndarray, shape (..., m)
        Inputs at which to differentiate, with the same leading shape as ``x``.

    Returns
    -------
    dfdx : ndarray, shape (..., n, n)
    dfdu : ndarray, shape (..., n, m)
    """
    x = np.asarray(x, dtype=float)
    u = np.asarray(u, dtype=float)
    n, m = x.shape[-1], u.shape[-1]
    eye = np.eye(n + m) * (1j * _COMPLEX_STEP)
    xs = x[None].astype(complex) + eye[:, None, :n].reshape((n + m,) + (1,) * (x.ndim - 1) + (n,))
    us = u[None].astype(complex) + eye[:, None, n:].reshape((n + m,) + (1,) * (u.ndim - 1) + (m,))
    deriv = np.imag(dynamics(xs, us)) / _COMPLEX_STEP  # (n+m, ..., n)
    jac = np.moveaxis(deriv, 0, -1)  # (..., n, n+m)
    return jac[..., :n], jac[..., n:]


@dataclass(frozen=True)
class Plant:
    """A plant for flexible-time ILC.

    Parameters
    ----------
    dynamics : callable
        ``f(x, u) -> x_dot``, vectorised over leading axes (eq. 2).
    n_states, n_inputs : int
        Dimensions ``n`` and ``m``.
    position_indices : sequence of int
        Which states are the spatial position ``r`` compared with the path (eq. 3).
    jacobians : callable, optional
        ``(x, u) -> (df/dx, df/du)`` with shapes ``(..., n, n)`` and ``(..., n, m)``.
        Defaults to complex-step differentiation of ``dynamics``.
    state_names, input_names : sequence of str, optional
        Labels for results and plots.
    angle_states : sequence of int, optional
        States that are angles (rad), defined modulo 2 pi. The start deviation ``dx_0`` of
        such a state is taken on the nearest branch: a heading that has wound up by 2 pi
        over a lap (a circuit flown in one sense, continuous operation) is the same state.
    """

    dynamics: Dynamics
    n_states: int
    n_inputs: int
    position_indices: Sequence[int]
    jacobians: Jacobians | None = None
    state_names: Sequence[str] = field(default=())
    input_names: Sequence[str] = field(default=())
    angle_states: Sequence[int] = field(default=())

    def __post_init__(self) -> None:
        if self.n_states < 1 or self.n_inputs < 1:
            raise ValueError("a plant needs at least one state and one input")
        idx = tuple(int(i) for i in self.position_indices)
        if not idx or min(idx) < 0 or max(idx) >= self.n_states or len(set(idx)) != len(idx):
            raise ValueError(
                f"position_indices {self.position_indices} must be distinct state indices "
                f"in 0..{self.n_states - 1}"
            )
        object.__setattr__(self, "position_indices", idx)
        angles = tuple(int(i) for i in self.angle_states)
        if any(not 0 <= i < self.n_states for i in angles) or len(set(angles)) != len(angles):
            raise ValueError(f"angle_states {self.angle_states} must be distinct state indices "
                             f"in 0..{self.n_states - 1}")
        if set(angles) & set(idx):
            raise ValueError(f"angle_states {angles} overlap position_indices {idx}")
        object.__setattr__(self, "angle_states", angles)
        if not self.state_names:
            object.__setattr__(self, "state_names", tuple(f"x{i}" for i in range(self.n_states)))
        if not self.input_names:
            object.__setattr__(self, "input_names", tuple(f"u{i}" for i in range(self.n_inputs)))

    def evaluate_jacobians(
        self, x: NDArray[np.float64], u: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """``(df/dx, df/du)`` from the user's Jacobians or by complex step.

        Parameters
        ----------
        x : ndarray, shape (..., n)
            States.
        u : ndarray, shape (..., m)
            Inputs.

        Returns
        -------
        dfdx : ndarray, shape (..., n, n)
        dfdu : ndarray, shape (..., n, m)
        """
        if self.jacobians is not None:
            return self.jacobians(x, u)
        return complex_step_jacobians(self.dynamics, x, u)

    def state_difference(self, a: NDArray[np.float64], b: NDArray[np.float64]
                         ) -> NDArray[np.float64]:
        """``a - b``, with angle states wrapped to [-pi, pi).

        Parameters
        ----------
        a, b : ndarray, shape (..., n)
            States.

        Returns
        -------
        ndarray, shape (..., n)
            The difference; for each of ``angle_states`` the one in [-pi, pi) (the nearest
            branch).
        """
        d = np.asarray(a, dtype=float) - np.asarray(b, dtype=float)
        if self.angle_states:
            angles = list(self.angle_states)
            d[..., angles] = (d[..., angles] + np.pi) % (2.0 * np.pi) - np.pi
        return d

    def position(self, x: NDArray[np.float64]) -> NDArray[np.float64]:
        """The spatial position ``r`` of state(s) ``x``.

        Parameters
        ----------
        x : ndarray, shape (..., n)
            States.

        Returns
        -------
        ndarray, shape (..., len(position_indices))
        """
        return np.asarray(x)[..., list(self.position_indices)]
