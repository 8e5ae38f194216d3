"""The user's plant: time-domain dynamics x_dot = f(x, u) (eq. 2) and its Jacobians.

The user supplies ``f`` only, vectorised over leading axes (``x`` of shape ``(..., n)``, ``u``
of shape ``(..., m)``). Jacobians are then obtained by complex-step differentiation, exact to
machine precision for any ``f`` written with complex-safe numpy operations (no ``abs``,
``np.maximum`` or ``arctan2`` of the state). A plant that cannot be differentiated that way
(a tabulated polar, say) passes its own ``jacobians``.

A plant can instead be written once as numba kernels (:meth:`Plant.from_kernels`): the
compiled closed loop calls them directly, and the vectorised ``dynamics`` and ``jacobians``
the ILC update uses are compiled loops over the same kernels.
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
from numba import types
from numpy.typing import ArrayLike, NDArray

from .compiled import (
    DYNAMICS_SIGNATURE,
    JACOBIANS_SIGNATURE,
    DynamicsFunction,
    FunctionPointer,
    JacobiansFunction,
    as_dispatcher,
    kernel,
    typed_kernel,
)
from .kernels import wrap_angles

__all__ = ["Plant", "CompiledModel", "complex_step_jacobians", "finite_difference_jacobians"]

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


@kernel(inline="always")
def _load_rows(x, u, k, xk, uk):  # pragma: no cover - compiled
    """Copy row ``k`` of ``x`` and ``u`` into ``xk`` and ``uk`` (contiguous vectors for a
    plant kernel; a copy, not a view, which would be reference-counted per call)."""
    for i in range(x.shape[1]):
        xk[i] = x[k, i]
    for j in range(u.shape[1]):
        uk[j] = u[k, j]


@typed_kernel(types.float64[:, ::1](DynamicsFunction, types.float64[::1],
                                     types.float64[:, ::1], types.float64[:, ::1]))
def dynamics_rows(dynamics, params, x, u):  # pragma: no cover - compiled
    """``f(x_k, u_k)`` row by row from a dynamics kernel: shape ``(K, n)``.

    Parameters
    ----------
    dynamics : function
        Kernel of :data:`~flexilc.core.compiled.DYNAMICS_SIGNATURE`.
    params : ndarray
        Its constants.
    x, u : ndarray, shapes (K, n), (K, m)
        States and inputs.

    Returns
    -------
    ndarray, shape (K, n)
    """
    K, n = x.shape
    out = np.empty((K, n))
    xk = np.empty(n)
    uk = np.empty(u.shape[1])
    fk = np.empty(n)
    for k in range(K):
        _load_rows(x, u, k, xk, uk)
        dynamics(xk, uk, params, fk)
        for i in range(n):
            out[k, i] = fk[i]
    return out


@typed_kernel(types.UniTuple(types.float64[:, :, ::1], 2)(
    JacobiansFunction, types.float64[::1], types.float64[:, ::1], types.float64[:, ::1]))
def jacobian_rows(jacobians, params, x, u):  # pragma: no cover - compiled
    """``(df/dx, df/du)`` row by row from a Jacobian kernel: shapes (K, n, n), (K, n, m).

    Parameters
    ----------
    jacobians : function
        Kernel of :data:`~flexilc.core.compiled.JACOBIANS_SIGNATURE`.
    params : ndarray
        Its constants.
    x, u : ndarray, shapes (K, n), (K, m)
        States and inputs.

    Returns
    -------
    dfdx, dfdu : ndarray, shapes (K, n, n), (K, n, m)
    """
    K, n = x.shape
    m = u.shape[1]
    A = np.empty((K, n, n))
    B = np.empty((K, n, m))
    xk = np.empty(n)
    uk = np.empty(m)
    Ak = np.zeros((n, n))
    Bk = np.zeros((n, m))
    for k in range(K):
        _load_rows(x, u, k, xk, uk)
        jacobians(xk, uk, params, Ak, Bk)
        for i in range(n):
            for j in range(n):
                A[k, i, j] = Ak[i, j]
            for j in range(m):
                B[k, i, j] = Bk[i, j]
    return A, B


def finite_difference_jacobians(
    dynamics: Dynamics, x: NDArray[np.float64], u: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """``df/dx`` and ``df/du`` by central differences, for dynamics that are not complex-safe.

    The step of each variable is ``h = 6e-6 max(1, |z|)``, about the cube root of machine
    epsilon, which balances the truncation error (h squared times the third derivative)
    against rounding (epsilon |f| / h): about 1e-10 relative accuracy for smooth ``f``.

    Parameters
    ----------
    dynamics : callable
        ``f(x, u) -> x_dot``, vectorised over leading axes.
    x : ndarray, shape (..., n)
        States.
    u : ndarray, shape (..., m)
        Inputs.

    Returns
    -------
    dfdx : ndarray, shape (..., n, n)
    dfdu : ndarray, shape (..., n, m)
    """
    x = np.asarray(x, dtype=float)
    u = np.asarray(u, dtype=float)
    n = x.shape[-1]
    z = np.concatenate([x, u], axis=-1)
    h = 6e-6 * np.maximum(1.0, np.abs(z))
    columns = []
    for j in range(z.shape[-1]):
        step = np.zeros_like(z)
        step[..., j] = h[..., j]
        plus, minus = z + step, z - step
        df = (np.asarray(dynamics(plus[..., :n], plus[..., n:]))
              - np.asarray(dynamics(minus[..., :n], minus[..., n:])))
        columns.append(df / (2.0 * h[..., j : j + 1]))
    jac = np.stack(columns, axis=-1)
    return jac[..., :n], jac[..., n:]


@dataclass(frozen=True)
class CompiledModel:
    """A plant's model as numba kernels (see :meth:`Plant.from_kernels`).

    Parameters
    ----------
    dynamics : numba dispatcher
        Kernel of :data:`~flexilc.core.compiled.DYNAMICS_SIGNATURE`.
    params : ndarray
        Its constants, passed to every call.
    jacobians : numba dispatcher, optional
        Kernel of :data:`~flexilc.core.compiled.JACOBIANS_SIGNATURE`.
    """

    dynamics: Callable
    params: NDArray[np.float64]
    jacobians: Callable | None = None

    @functools.cached_property
    def dynamics_pointer(self) -> FunctionPointer:
        """``dynamics`` as kernels take it (its address looked up once)."""
        return FunctionPointer(self.dynamics, DYNAMICS_SIGNATURE)

    @functools.cached_property
    def jacobians_pointer(self) -> FunctionPointer:
        """``jacobians`` as kernels take it (its address looked up once)."""
        return FunctionPointer(self.jacobians, JACOBIANS_SIGNATURE)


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
    compiled : CompiledModel, optional
        The model as kernels, for the compiled closed loop; set by :meth:`from_kernels`.
    """

    dynamics: Dynamics
    n_states: int
    n_inputs: int
    position_indices: Sequence[int]
    jacobians: Jacobians | None = None
    state_names: Sequence[str] = field(default=())
    input_names: Sequence[str] = field(default=())
    angle_states: Sequence[int] = field(default=())
    compiled: CompiledModel | None = None

    @classmethod
    def from_kernels(
        cls,
        dynamics: Callable,
        params: ArrayLike,
        n_states: int,
        n_inputs: int,
        position_indices: Sequence[int],
        jacobians: Callable | None = None,
        state_names: Sequence[str] = (),
        input_names: Sequence[str] = (),
        angle_states: Sequence[int] = (),
    ) -> Plant:
        """A plant written once as numba kernels; its laps fly on the compiled loop.

        Parameters
        ----------
        dynamics : numba dispatcher
            ``dynamics(x, u, params, out)`` compiled with
            ``numba.njit(flexilc.DYNAMICS_SIGNATURE, cache=True)``: writes ``f(x, u)``.
        params : array_like
            The plant's constants, passed to every call as a float64 vector.
        n_states, n_inputs : int
            As for :class:`Plant`.
        position_indices : sequence of int
            As for :class:`Plant`.
        jacobians : numba dispatcher, optional
            ``jacobians(x, u, params, dfdx, dfdu)`` compiled with ``JACOBIANS_SIGNATURE``.
            Without it the ILC differentiates by central differences
            (:func:`finite_difference_jacobians`, ~1e-10 relative): complex step cannot go
            through a float64 kernel.
        state_names, input_names : sequence of str, optional
            As for :class:`Plant`.
        angle_states : sequence of int, optional
            As for :class:`Plant`.

        Returns
        -------
        Plant
            Its ``dynamics`` (and ``jacobians``) are compiled loops over the kernels, for
            arrays of shape ``(..., n)`` and ``(..., m)``.
        """
        params = np.ascontiguousarray(params, dtype=float).reshape(-1)
        dynamics = as_dispatcher(dynamics)
        jacobians = None if jacobians is None else as_dispatcher(jacobians)
        model = CompiledModel(dynamics, params, jacobians)

        def rows(x, u):
            x = np.asarray(x, dtype=float)
            u = np.asarray(u, dtype=float)
            lead = np.broadcast_shapes(x.shape[:-1], u.shape[:-1])
            X = np.broadcast_to(x, lead + x.shape[-1:]).reshape(-1, x.shape[-1])
            U = np.broadcast_to(u, lead + u.shape[-1:]).reshape(-1, u.shape[-1])
            return (np.require(X, float, ["C", "W"]), np.require(U, float, ["C", "W"]),
                    lead)

        def vector_dynamics(x, u):
            X, U, lead = rows(x, u)
            return dynamics_rows(model.dynamics_pointer, params, X, U).reshape(
                lead + (X.shape[1],))

        def vector_jacobians(x, u):
            X, U, lead = rows(x, u)
            if jacobians is None:
                A, B = finite_difference_jacobians(vector_dynamics, X, U)
            else:
                A, B = jacobian_rows(model.jacobians_pointer, params, X, U)
            return A.reshape(lead + A.shape[1:]), B.reshape(lead + B.shape[1:])

        return cls(vector_dynamics, n_states, n_inputs, position_indices, vector_jacobians,
                   state_names, input_names, angle_states, model)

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
            wrapped = d[..., angles]
            d[..., angles] = wrap_angles(np.ascontiguousarray(wrapped.reshape(-1))).reshape(
                wrapped.shape)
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
