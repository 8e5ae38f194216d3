"""Load the compiled kernels of the ILC update before the first lap ends.

numba compiles a kernel (or loads it from its disk cache) on the first call with each
argument-type signature. Left to the first update, that took ~40 ms instead of ~1 ms: in
continuous operation the first lap boundary would wait for it. :func:`warm_up_update_kernels`
runs every step of an update once, through the same public functions and with the same
argument types, on a tiny problem (tests check that a later update adds no signature), and
:class:`FlexibleTimeILC` calls it when it is built.
"""

from __future__ import annotations

import atexit
import os
import subprocess
import sys
from pathlib import Path as FilePath

import numpy as np

from .discretization import zoh_discretize
from .kernels import regrid_on_normals
from .lap import interpolate, interpolation_weights
from .lifting import adjoint_functionals, propagate
from .path_dynamics import path_jacobians
from .paths import SplinePath
from .plant import Plant

__all__ = ["warm_up_update_kernels", "UpdateWarmUp", "start_update_warm_up"]


def warm_up_update_kernels(n_states: int = 2, n_inputs: int = 1) -> None:
    """Run each compiled step of the ILC update once on a tiny problem (cheap once loaded).

    Parameters
    ----------
    n_states, n_inputs : int
        The plant's n and m (the kernels' types do not depend on them; realistic sizes
        keep the calls valid).
    """
    n, m = max(n_states, 2), n_inputs
    N = 4
    s = np.linspace(0.0, 1.0, N + 1)
    path = SplinePath(np.column_stack([np.cos(2 * np.pi * s[:N]), np.sin(2 * np.pi * s[:N])]))
    i, w = interpolation_weights(s, s)
    interpolate(np.zeros((N + 1, n)), i, w)
    pos = (0, 1)

    def dynamics(x, u):  # motion along the circle's tangent: a defined path rate
        f = np.zeros(np.broadcast_shapes(x.shape[:-1], u.shape[:-1]) + (n,))
        f[..., 0], f[..., 1] = -x[..., 1], x[..., 0]
        return f

    def jacobians(x, u):
        return np.zeros(x.shape + (n,)), np.zeros(x.shape[:-1] + (n, m))

    plant = Plant(dynamics, n, m, pos, jacobians)
    x = np.zeros((N, n))
    x[:, :2] = path.evaluate(s[:N])
    A, B = path_jacobians(plant, path, x, np.zeros((N, m)), s[:N])
    Ad, Bd = zoh_discretize(A, B, 0.25)
    adjoint_functionals(Ad, Bd, np.zeros((N + 1, n, 2)))
    propagate(Ad, Bd, np.zeros((N, m)), np.zeros(n))
    kind, params, coef = path.kernel_spec()
    states = np.zeros((N + 1, n))
    states[:, :2] = path.evaluate(s)
    regrid_on_normals(kind, params, coef, states, np.zeros((N, m)), np.zeros((N, m)), states,
                      True, s, np.arange(2, dtype=np.intp), 0.02)


class UpdateWarmUp:
    """:func:`warm_up_update_kernels`, in a second process when the kernels must compile.

    Loading the update's kernels from numba's disk cache takes ~0.2 s and is done at once.
    With an empty cache (a fresh clone: ~7 s of compiling), a child process compiles them
    into the cache while this process goes on (compiling and flying the first lap on the
    other core); :meth:`wait`, called before the first update, joins the child and then
    loads what it wrote. If the child fails, this process compiles them itself.

    Parameters
    ----------
    n_states, n_inputs : int
        As for :func:`warm_up_update_kernels`.
    """

    def __init__(self, n_states: int, n_inputs: int) -> None:
        self.n_states, self.n_inputs = n_states, n_inputs
        self._child: subprocess.Popen | None = None
        marker = _warm_marker()
        if marker is not None and not marker.exists():
            global _EARLY
            self._child, _EARLY = _EARLY or _spawn(n_states, n_inputs), None
            if self._child is not None:
                return
        self.wait()

    def wait(self) -> None:
        """Make sure the kernels are loaded in this process (idempotent)."""
        if self._child is not None:
            self._child.wait()
            self._child = None
        if not getattr(self, "_done", False):
            warm_up_update_kernels(self.n_states, self.n_inputs)
            self._done = True
            marker = _warm_marker()
            if marker is not None:
                try:
                    marker.touch()
                except OSError:
                    pass


_CHILDREN: list[subprocess.Popen] = []
_EARLY: subprocess.Popen | None = None  # started by start_update_warm_up, not yet adopted


def _spawn(n_states: int, n_inputs: int) -> subprocess.Popen | None:
    """The child process that compiles the update's kernels (None if it cannot start)."""
    try:
        child = subprocess.Popen(
            [sys.executable, "-c", "import sys; from flexilc.core.warmup import "
             "_warm_child; _warm_child(int(sys.argv[1]), int(sys.argv[2]))",
             str(n_states), str(n_inputs)],
            env={**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)},
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    except OSError:
        return None
    _CHILDREN.append(child)
    return child


def start_update_warm_up() -> None:
    """Start the :class:`UpdateWarmUp` child now if the update's kernels must compile.

    A program that compiles other kernels before it builds its :class:`FlexibleTimeILC`
    (a case's plant and feedback: 2-3 s with an empty cache) calls this first, so that the
    child compiles meanwhile; the next :class:`UpdateWarmUp` adopts it. Does nothing when
    the kernels are in the cache or a child is already running. The kernels' types do not
    depend on the plant's size, so the child warms them up on the default sizes.
    """
    global _EARLY
    marker = _warm_marker()
    if _EARLY is None and marker is not None and not marker.exists():
        _EARLY = _spawn(2, 1)


@atexit.register
def _stop_children() -> None:
    """A warm-up child still compiling when this process exits is stopped (what it wrote to
    the cache is whole: numba replaces its files atomically; the next run compiles the rest)."""
    for child in _CHILDREN:
        if child.poll() is None:
            child.kill()
        child.wait()


def _warm_marker():
    """A file beside numba's cache of the update kernels, named by the kernel sources'
    stamp: present once they have been compiled into that cache."""
    from .compiled import source_stamp
    from .discretization import _expm_stack

    cache = getattr(_expm_stack, "_cache", None)
    path = getattr(cache, "cache_path", None)
    if path is None:
        return None
    return FilePath(path) / f"flexilc-update-kernels-{source_stamp()[:16]}.warm"


def _warm_child(n_states: int, n_inputs: int) -> None:
    """The child process of :class:`UpdateWarmUp`."""
    warm_up_update_kernels(n_states, n_inputs)
