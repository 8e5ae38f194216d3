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
import operator
import warnings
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
from .errors import ConfigurationError, FlexILCError
from .kernels import wrap_angles

__all__ = ["Plant", "CompiledModel", "complex_step_jacobians", "finite_difference_jacobians",
           "real_numbers"]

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
    n = x.shape[-1]
    xs, us = _complex_step_points(x, u)
    deriv = np.imag(dynamics(xs, us)) / _COMPLEX_STEP  # (n+m, ..., n)
    jac = np.moveaxis(deriv, 0, -1)  # (..., n, n+m)
    return jac[..., :n], jac[..., n:]


def _complex_step_points(x: NDArray[np.float64], u: NDArray[np.float64]
                         ) -> tuple[NDArray[np.complex128], NDArray[np.complex128]]:
    """The ``n + m`` perturbed copies of ``(x, u)`` of :func:`complex_step_jacobians`:
    shapes ``(n+m, ..., n)`` and ``(n+m, ..., m)``."""
    n, m = x.shape[-1], u.shape[-1]
    eye = np.eye(n + m) * (1j * _COMPLEX_STEP)
    xs = x[None].astype(complex) + eye[:, None, :n].reshape((n + m,) + (1,) * (x.ndim - 1) + (n,))
    us = u[None].astype(complex) + eye[:, None, n:].reshape((n + m,) + (1,) * (u.ndim - 1) + (m,))
    return xs, us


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


# -- the checks of a plant's model --------------------------------------------------------
#
# Plant() calls the model once on a probe: a state and an input of ones, one sample (shapes
# (n,), (m,)) and a batch of K = 2 (3 when n or m is 2, so that a transposed batch cannot
# pass for the right one) whose rows grow from 1 by 0.25. Ones rather than zeros: a zero
# state is where models typically divide by a speed or a norm. The probe is an arbitrary
# point, so NaN or inf there are no error (the update names non-finite values where it meets
# them along a lap); shapes, types and the vectorisation are: they are the same everywhere.
# About 0.1-0.15 ms for a numpy plant, 0.09 ms for kernels (measured; numpy call overhead).

_PROBE_ROW_STEP = 0.25
_KERNEL_PAD_SENTINEL = -3.0397e-299  # not a value a model writes
_KERNEL_UNWRITTEN = (-2.718281828e-301, 1.6180339887e-302)


def _dimension(value, name: str) -> int:
    try:
        number = operator.index(value)
    except TypeError:
        raise ConfigurationError(f"{name} must be an integer, got {value!r}") from None
    if number < 1:
        raise ConfigurationError(f"a plant needs at least one state and one input "
                                 f"({name}={number})")
    return number


def _check_widths(x, u, n: int, m: int, what: str) -> None:
    """Refuse a state or input whose last axis is not ``n`` or ``m`` long."""
    for name, value, size, label in (("state", x, n, "n_states"), ("input", u, m, "n_inputs")):
        shape = np.shape(value)
        if not shape or shape[-1] != size:
            got = f"{shape[-1]} components" if shape else "no axis"
            raise FlexILCError(f"{what}: the {name} has {got} (shape {shape}), expected "
                               f"{label}={size} on its last axis")


def _probe_points(n: int, m: int):
    batch = next(k for k in range(2, 5) if k not in (n, m))
    scale = 1.0 + _PROBE_ROW_STEP * np.arange(batch)[:, None]
    return np.ones((batch, n)) * scale, np.ones((batch, m)) * scale


def _call(function, what: str, x, u):
    try:
        with np.errstate(all="ignore"):
            return function(x, u)
    except Exception as error:  # noqa: BLE001 - any failure of the user's code is named
        raise ConfigurationError(
            f"the plant's {what} raised {type(error).__name__} on the probe x of shape "
            f"{x.shape}, u of shape {u.shape} (ones; the plant is called once when built): "
            f"{error}") from error


def real_numbers(value) -> tuple[NDArray[np.float64] | None, str]:
    """``value`` as a float array, or ``(None, why not)``: the one check of "real numbers"
    that the plant's probe and :class:`~flexilc.core.lap.LapRecord` share (complex values
    pass when their imaginary parts are zero, as complex-step plants return them).

    Parameters
    ----------
    value : object
        What a plant function returned, or what a lap record was given.

    Returns
    -------
    array : ndarray or None
        The values as float64 (None when they are not real numbers).
    reason : str
        Empty, or why ``value`` is not an array of real numbers.
    """
    try:
        a = np.asarray(value)
    except Exception as error:  # noqa: BLE001 - e.g. a ragged list
        return None, f"{type(value).__name__}, not an array ({error})"
    if a.dtype.kind == "c":
        with np.errstate(all="ignore"):
            if np.any(a.imag != 0):
                return None, "complex values with non-zero imaginary parts"
        a = a.real
    if a.dtype.kind not in "biuf":
        return None, f"{type(value).__name__} of dtype {a.dtype}, not real numbers"
    return a.astype(float, copy=False), ""


def _real_array(value, what: str, expected: tuple[int, ...], x, u, detail: str = ""
                ) -> NDArray[np.float64]:
    """``value`` as a float array of shape ``expected``; else a ConfigurationError that
    names the expected and the returned shape (``detail``: what the expected shape is)."""
    where = f"for x of shape {x.shape} and u of shape {u.shape} (the probe)"
    a, reason = real_numbers(value)
    if a is None:
        raise ConfigurationError(f"the plant's {what} returned {reason} {where}: a model of "
                                 f"real states must return real numbers")
    if a.shape != expected:
        hint = ""
        if sorted(a.shape) == sorted(expected):
            hint = " (the state axis must be the last: e.g. np.stack([...], axis=-1))"
        raise ConfigurationError(f"the plant's {what}, {where}: expected shape {expected}"
                                 f"{detail}, returned shape {a.shape}{hint}")
    return a.astype(float, copy=False)


def _same_rows(batch, rows, what: str) -> None:
    """Refuse a model whose value for a batch is not its value for each row alone."""
    for k, alone in enumerate(rows):
        a, b = batch[k], alone
        with np.errstate(all="ignore"):
            # rows mixed up differ by O(1) (the probe's rows differ by 25 %); a batch and
            # one sample may differ by a few ulp (numpy's vector and scalar loops)
            same = (a == b) | (np.isnan(a) & np.isnan(b)) | (
                np.abs(a - b) <= 1e-6 * (1.0 + np.abs(a) + np.abs(b)))
        if not np.all(same):
            raise ConfigurationError(
                f"the plant's {what} is not vectorised over leading axes: row {k} of its "
                f"value for a batch of {len(batch)} probe states differs from its value for "
                f"that state alone (index with [..., i], not [i])")


def _probe_dynamics(dynamics, n: int, m: int, complex_step: bool) -> None:
    def value(x, u):
        return _real_array(_call(dynamics, "dynamics", x, u), "dynamics", x.shape, x, u,
                           f" (x_dot, n_states={n} components on the last axis)")

    one = value(np.ones(n), np.ones(m))
    X, U = _probe_points(n, m)
    batch = value(X, U)
    rows = [one] + [value(X[k], U[k]) for k in range(1, len(X))]
    _same_rows(batch, rows, "dynamics")
    if not complex_step:
        return
    xs, us = _complex_step_points(X, U)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", np.exceptions.ComplexWarning)
        value = _call(dynamics, "dynamics", xs, us)
    shape = np.shape(value)
    if shape != xs.shape:
        raise ConfigurationError(f"the plant's dynamics for complex x of shape {xs.shape} "
                                 f"(the complex step of its Jacobians): expected shape "
                                 f"{xs.shape}, returned shape {shape}")
    lost = [w for w in caught if issubclass(w.category, np.exceptions.ComplexWarning)]
    if lost or not np.iscomplexobj(value):
        raise ConfigurationError(
            "the plant's dynamics discards the imaginary part of a complex state (it "
            + ("warned: " + str(lost[0].message) if lost else "returned real values")
            + "), so its complex-step Jacobians would be zero: write f with complex-safe "
            "numpy operations (no np.asarray(x, float), abs, maximum or arctan2 of the state) "
            "or pass jacobians=")


def _probe_jacobians(jacobians, n: int, m: int) -> None:
    def both(x, u):
        value = _call(jacobians, "jacobians", x, u)
        if not isinstance(value, (tuple, list)) or len(value) != 2:
            raise ConfigurationError(
                f"the plant's jacobians must return a pair (dfdx, dfdu), returned "
                f"{type(value).__name__}" + (f" of shape {np.shape(value)}"
                                             if isinstance(value, np.ndarray) else ""))
        lead = x.shape[:-1]
        return (_real_array(value[0], "jacobians' df/dx", lead + (n, n), x, u,
                            f" (n_states={n})"),
                _real_array(value[1], "jacobians' df/du", lead + (n, m), x, u,
                            f" (n_states={n}, n_inputs={m})"))

    x1, u1 = np.ones(n), np.ones(m)
    one = both(x1, u1)
    X, U = _probe_points(n, m)
    batch = both(X, U)
    rows = [one] + [both(X[k], U[k]) for k in range(1, len(X))]
    _same_rows(batch[0], [r[0] for r in rows], "jacobians' df/dx")
    _same_rows(batch[1], [r[1] for r in rows], "jacobians' df/du")


def _probe_kernels(model: CompiledModel, n: int, m: int) -> None:
    """Call the model's kernels once on arrays with room behind them.

    A kernel indexes its arrays unchecked: one written for another n or m reads or writes
    past them (in the lap loop, a heap corruption). Here each array is the start of a
    longer buffer, so that a write past ``out`` (or ``dfdx``, ``dfdu``) lands in the padding
    and is seen, a component of ``out`` the kernel never writes keeps a marker, and a read
    past ``x`` or ``u`` changes the result when the padding does.
    """
    pad = 4 * (n + m) ** 2 + 16
    params = np.ascontiguousarray(model.params, dtype=float)

    def vectors(x_pad: float, u_pad: float):
        xb, ub = np.full(n + pad, x_pad), np.full(m + pad, u_pad)
        xb[:n], ub[:m] = 1.0, 1.0
        return xb[:n], ub[:m]

    def run(function, what, x, u, outs):
        try:
            with np.errstate(all="ignore"):
                function(x, u, params, *outs)
        except Exception as error:  # noqa: BLE001 - named, whatever the kernel raised
            raise ConfigurationError(f"the plant's {what} kernel raised "
                                     f"{type(error).__name__} on the probe x of shape ({n},), "
                                     f"u of shape ({m},) (ones): {error}") from error

    def dynamics_out(x_pad=1.0, u_pad=1.0, fill=_KERNEL_UNWRITTEN[0]):
        buf = np.full(n + pad, _KERNEL_PAD_SENTINEL)
        buf[:n] = fill
        run(model.dynamics, "dynamics", *vectors(x_pad, u_pad), (buf[:n],))
        return buf

    def jacobians_out(x_pad=1.0, u_pad=1.0):
        a, b = np.full(n * n + pad, _KERNEL_PAD_SENTINEL), np.full(n * m + pad,
                                                                     _KERNEL_PAD_SENTINEL)
        a[:n * n], b[:n * m] = 0.0, 0.0
        run(model.jacobians, "jacobians", *vectors(x_pad, u_pad),
            (a[:n * n].reshape(n, n), b[:n * m].reshape(n, m)))
        return a, b

    def past(buf, size, what, name, shape):
        written = np.flatnonzero(buf[size:] != _KERNEL_PAD_SENTINEL)
        if written.size:
            raise ConfigurationError(
                f"the plant's {what} kernel writes past {name} of shape {shape} (element "
                f"{size + int(written[0])} of {size}, flat): it was written for more states or "
                f"inputs than n_states={n}, n_inputs={m}")

    first = dynamics_out()
    past(first, n, "dynamics", "out", (n,))
    second = dynamics_out(fill=_KERNEL_UNWRITTEN[1])
    unwritten = np.flatnonzero((first[:n] == _KERNEL_UNWRITTEN[0])
                               & (second[:n] == _KERNEL_UNWRITTEN[1]))
    if unwritten.size:
        raise ConfigurationError(f"the plant's dynamics kernel does not write out"
                                 f"{unwritten.tolist()} of its n_states={n} components: it was "
                                 f"written for fewer states")
    for name, size, shifted in (("state x", n, dynamics_out(x_pad=2.0)),
                                ("input u", m, dynamics_out(u_pad=2.0))):
        if not np.array_equal(first[:n], shifted[:n], equal_nan=True):
            label = "n_states" if name[0] == "s" else "n_inputs"
            raise ConfigurationError(
                f"the plant's dynamics kernel reads past its {name} of shape ({size},) (its "
                f"value changes with the memory behind it): it was written for more "
                f"{'states' if name[0] == 's' else 'inputs'} than {label}={size}")
    if model.jacobians is None:
        return
    a, b = jacobians_out()
    past(a, n * n, "jacobians", "dfdx", (n, n))
    past(b, n * m, "jacobians", "dfdu", (n, m))
    for name, size, (sa, sb) in (("state x", n, jacobians_out(x_pad=2.0)),
                                 ("input u", m, jacobians_out(u_pad=2.0))):
        if not (np.array_equal(a, sa, equal_nan=True) and np.array_equal(b, sb, equal_nan=True)):
            label = "n_states" if name[0] == "s" else "n_inputs"
            raise ConfigurationError(
                f"the plant's jacobians kernel reads past its {name} of shape ({size},) (its "
                f"value changes with the memory behind it): it was written for more "
                f"{'states' if name[0] == 's' else 'inputs'} than {label}={size}")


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

    Raises
    ------
    ConfigurationError
        When built, if a dimension or index is invalid, or the model fails its probe: it is
        called once on a state and an input of ones, one sample (shapes ``(n,)``, ``(m,)``)
        and a batch of two (three when n or m is 2), and must return real arrays of shape
        ``(..., n)`` (``jacobians``: ``(..., n, n)`` and ``(..., n, m)``), the same for a
        batch as for each of its rows, and -- without ``jacobians`` -- complex values for a
        complex state (the complex step). The message names the expected and the returned
        shape. NaN or inf at the probe are not an error (a model may be undefined at that
        arbitrary point). Kernels (:meth:`from_kernels`) are called on arrays with room
        behind them: a kernel written for other dimensions, which would read or write past
        the loop's arrays, is named. The probe costs about 0.1 ms.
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
        dynamics : typed_kernel or numba dispatcher
            ``dynamics(x, u, params, out)`` compiled with
            ``@flexilc.typed_kernel(flexilc.DYNAMICS_SIGNATURE)``: writes ``f(x, u)``.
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
            # the kernels index x and u by the plant's n and m, unchecked: refuse other widths
            _check_widths(x, u, n_states, n_inputs, "plant")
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

        # their shapes are the kernels' (probed directly when the plant is built)
        vector_dynamics._kernel_rows = vector_jacobians._kernel_rows = True
        vector_dynamics.load = lambda: (dynamics_rows.dispatcher,  # see FlexibleTimeILC
                                        jacobian_rows.dispatcher if jacobians else None)
        return cls(vector_dynamics, n_states, n_inputs, position_indices, vector_jacobians,
                   state_names, input_names, angle_states, model)

    def __post_init__(self) -> None:
        n = _dimension(self.n_states, "n_states")
        m = _dimension(self.n_inputs, "n_inputs")
        object.__setattr__(self, "n_states", n)
        object.__setattr__(self, "n_inputs", m)
        try:
            idx = tuple(int(i) for i in self.position_indices)
            angles = tuple(int(i) for i in self.angle_states)
        except (TypeError, ValueError) as error:
            raise ConfigurationError(f"position_indices {self.position_indices!r} and "
                                     f"angle_states {self.angle_states!r} must be integers "
                                     f"({error})") from None
        if not idx or min(idx) < 0 or max(idx) >= n or len(set(idx)) != len(idx):
            raise ConfigurationError(
                f"position_indices {self.position_indices} must be distinct state indices "
                f"in 0..{n - 1}"
            )
        object.__setattr__(self, "position_indices", idx)
        if any(not 0 <= i < n for i in angles) or len(set(angles)) != len(angles):
            raise ConfigurationError(f"angle_states {self.angle_states} must be distinct "
                                     f"state indices in 0..{n - 1}")
        if set(angles) & set(idx):
            raise ConfigurationError(f"angle_states {angles} overlap position_indices {idx}")
        object.__setattr__(self, "angle_states", angles)
        if not self.state_names:
            object.__setattr__(self, "state_names", tuple(f"x{i}" for i in range(n)))
        if not self.input_names:
            object.__setattr__(self, "input_names", tuple(f"u{i}" for i in range(m)))
        # call the model once on a probe (module-level helpers below): a wrong shape is
        # named here, not met by a compiled kernel that indexes by n and m unchecked
        if self.compiled is not None:
            _probe_kernels(self.compiled, n, m)
        if not callable(self.dynamics):
            raise ConfigurationError(f"dynamics must be a callable f(x, u), got "
                                     f"{type(self.dynamics).__name__}")
        if self.jacobians is not None and not callable(self.jacobians):
            raise ConfigurationError(f"jacobians must be a callable (x, u) -> (dfdx, dfdu), "
                                     f"got {type(self.jacobians).__name__}")
        if not getattr(self.dynamics, "_kernel_rows", False):
            _probe_dynamics(self.dynamics, n, m, complex_step=self.jacobians is None)
        if self.jacobians is not None and not getattr(self.jacobians, "_kernel_rows", False):
            _probe_jacobians(self.jacobians, n, m)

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

        Raises
        ------
        FlexILCError
            If ``x`` or ``u`` does not have ``n`` or ``m`` components on its last axis.
        """
        _check_widths(x, u, self.n_states, self.n_inputs, "plant")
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
