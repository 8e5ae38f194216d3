"""How flexilc compiles: one decorator for every kernel, and a disk cache that cannot go stale.

Every hot loop of flexilc is written once, as a numba kernel decorated with :func:`kernel`.
Python code calls the compiled kernel; where a plant or feedback written in plain Python must
run inside a loop, the loop's own source runs uncompiled (the dispatcher's ``py_func``), so
there is still one definition of the algorithm.

**Why not ``njit(cache=True)``.** numba's disk cache checks only the source file of the
kernel it loads. A kernel that calls (or inlines) a kernel of another file carries a copy of
the callee's machine code, and an edit of the callee alone left the caller's cached copy in
use: a changed ``path_eval`` was not seen by the cached lap kernel until the cache was
deleted. :func:`kernel` keys every cache entry on the contents of *all* source files of
``flexilc.core`` and ``flexilc.cases`` (the only places kernels live or call into), so an edit
anywhere there recompiles every kernel on the next run, and nothing else does.

**User kernels** (a plant's dynamics, a feedback law) are not linked into flexilc's kernels:
they are passed at run time as first-class function pointers of a fixed signature
(:data:`DYNAMICS_SIGNATURE`, :data:`FEEDBACK_SIGNATURE`), so an edit of them is always seen.

**Keyed on the module's name too.** numba's cache entry of a function records the module it
was compiled in, and loading the entry imports that module; numba's own key (file, name, line,
bytecode) ignores it. One file imported under two names -- ``examples.unicycle.model`` by
``python -m examples.unicycle.main``, ``model`` by ``python examples/unicycle/main.py``,
``__main__`` when run itself -- then failed in the second form with ``No module named
'examples'`` (or ``'model'``). :func:`kernel` names every entry's files after the module as
well, so each import name has its own entry, compiled once and loaded after. Compile user
kernels with :func:`typed_kernel` (or :func:`kernel`): a plain ``numba.njit(cache=True)``
keeps numba's key and that failure.
"""

from __future__ import annotations

import functools
import hashlib
import re
from pathlib import Path as FilePath

from numba import njit, types
from numba.core.caching import FunctionCache, IndexDataCacheFile
from numba.core.types.function_type import WrapperAddressProtocol
from numba.experimental.function_type import _get_wrapper_address

__all__ = [
    "kernel",
    "typed_kernel",
    "as_dispatcher",
    "FunctionPointer",
    "source_stamp",
    "DYNAMICS_SIGNATURE",
    "JACOBIANS_SIGNATURE",
    "FEEDBACK_WORK_SIZE",
    "FEEDBACK_SIGNATURE",
]

_PACKAGE = FilePath(__file__).resolve().parent.parent  # src/flexilc
_KERNEL_TREES = ("core", "cases")

_vector = types.float64[::1]
_matrix = types.float64[:, ::1]
_coefficients = types.float64[:, :, ::1]

DYNAMICS_SIGNATURE = types.void(_vector, _vector, _vector, _vector)
"""``dynamics(x, u, params, out)``: write ``x_dot = f(x, u)`` (eq. 2) into ``out``.

``x`` (n,), ``u`` (m,), ``params`` (any length: the plant's constants) and ``out`` (n,) are
contiguous float64 vectors. Compile it with ``@typed_kernel(DYNAMICS_SIGNATURE)`` (cached on
disk under its module's name: module docstring).
"""

JACOBIANS_SIGNATURE = types.void(_vector, _vector, _vector, _matrix, _matrix)
"""``jacobians(x, u, params, dfdx, dfdu)``: write ``df/dx`` (n, n) and ``df/du`` (n, m)."""

FEEDBACK_SIGNATURE = types.void(_vector, types.float64, types.int64, _vector, _coefficients,
                                _vector, _vector, _vector)
"""``feedback(x, s, path_kind, path_params, path_coef, params, work, out)``: write ``u_fb``.

``s`` is the path position of ``x`` on the reference path, given by its kernel spec
(``Path.kernel_spec()``; evaluate it with :func:`flexilc.core.kernels.path_eval`). ``work``
is scratch of :data:`FEEDBACK_WORK_SIZE` floats the law may overwrite (slices of it serve as
``path_eval``'s outputs without allocating on every call, which halved the lap's speed);
``out`` has length m. The law must vanish on the path.
"""

FEEDBACK_WORK_SIZE = 64
"""Length of the ``work`` vector a feedback kernel receives."""

DynamicsFunction = types.FunctionType(DYNAMICS_SIGNATURE)
JacobiansFunction = types.FunctionType(JACOBIANS_SIGNATURE)
FeedbackFunction = types.FunctionType(FEEDBACK_SIGNATURE)


@functools.cache
def source_stamp() -> str:
    """SHA-256 of every ``.py`` file under ``flexilc/core`` and ``flexilc/cases``.

    Returns
    -------
    str
        Hex digest; part of every kernel's cache key (module docstring).
    """
    digest = hashlib.sha256()
    for tree in _KERNEL_TREES:
        for file in sorted((_PACKAGE / tree).rglob("*.py")):
            digest.update(file.relative_to(_PACKAGE).as_posix().encode())
            digest.update(file.read_bytes())
    return digest.hexdigest()


class _PackageStampedCache(FunctionCache):
    """numba's function cache, its index stamped with :func:`source_stamp` as well as the
    kernel's own file (an index written before an edit anywhere in the kernel trees is
    discarded, as numba discards one written before an edit of the kernel's own file), and
    its files named after the kernel's module too (module docstring)."""

    def __init__(self, py_func):
        super().__init__(py_func)
        stamp = (self._impl.locator.get_source_stamp(), source_stamp())
        # numba's base is '<file stem>.<qualname>-<line>.py<version>'; the module's name,
        # as filename characters (a notebook's '__main__', a package's dotted name)
        module = re.sub(r"[^\w.]", "_", str(getattr(py_func, "__module__", None)))
        self._cache_file = IndexDataCacheFile(cache_path=self._cache_path,
                                              filename_base=f"{self._impl.filename_base}"
                                                            f"-{module}",
                                              source_stamp=stamp)


def kernel(function=None, /, **options):
    """``numba.njit`` with flexilc's disk cache (module docstring).

    Parameters
    ----------
    function : callable, optional
        The Python source of the kernel (when used as ``@kernel``).
    **options : dict
        Passed to ``numba.njit`` (``inline``, ``error_model``, ...); ``cache`` is implied.

    Returns
    -------
    numba dispatcher, or a decorator when ``function`` is omitted (``@kernel(inline=...)``).
    """
    if function is None:
        return functools.partial(kernel, **options)
    dispatcher = njit(**options)(function)
    try:
        dispatcher._cache = _PackageStampedCache(dispatcher.py_func)
    except RuntimeError:  # no cache location (read-only tree, no home): compile every run
        pass
    return dispatcher


class typed_kernel:  # noqa: N801 - used as a decorator, like numba's own
    """A :func:`kernel` of one explicit signature, compiled (or loaded) on its first call.

    Kernels that take a plant's or a feedback's function pointer (:data:`DynamicsFunction`,
    :data:`FeedbackFunction`) need their signature spelled out: typed from a call, a
    function argument would specialise the kernel on that one function, which numba can
    neither cache nor reuse. Compiling on first use keeps ``import flexilc`` free of it.

    Parameters
    ----------
    signature : numba signature
        The only signature the kernel is compiled for.
    **options : dict
        Passed to :func:`kernel`.

    Attributes
    ----------
    py_func : callable
        The kernel's Python source, to run uncompiled with Python callables.
    """

    def __init__(self, signature, **options):
        self.signature, self.options = signature, options
        self.py_func = None
        self._dispatcher = None

    def __call__(self, *args):
        if self.py_func is None:  # decorating
            (self.py_func,) = args
            functools.update_wrapper(self, self.py_func)
            return self
        return self.dispatcher(*args)

    @property
    def dispatcher(self):
        """The compiled numba dispatcher (compiled or loaded from the cache on first use)."""
        if self._dispatcher is None:
            dispatcher = kernel(self.py_func, **self.options)
            dispatcher.compile(self.signature)
            dispatcher.disable_compile()  # a function argument converts to the pointer type
            self._dispatcher = dispatcher
        return self._dispatcher


def as_dispatcher(function):
    """The numba dispatcher behind ``function`` (a :class:`typed_kernel` or a dispatcher).

    Parameters
    ----------
    function : typed_kernel or numba dispatcher

    Returns
    -------
    numba dispatcher
        What a compiled kernel can receive as a function pointer.
    """
    return function.dispatcher if isinstance(function, typed_kernel) else function


class FunctionPointer(WrapperAddressProtocol):
    """A compiled function of one signature, as a kernel's function-pointer argument.

    Passing the dispatcher itself works too, but numba then looks its machine-code address
    up on every call from Python (about 20 us: the update passes the plant twice, the
    simulator once a lap); this object looks it up once.

    Parameters
    ----------
    function : typed_kernel or numba dispatcher
        Compiled for ``signature``.
    signature : numba signature
        E.g. :data:`DYNAMICS_SIGNATURE`.
    """

    def __init__(self, function, signature):
        self.function = as_dispatcher(function)  # kept alive with its machine code
        self._signature = signature
        self._address = _get_wrapper_address(self.function, signature)

    def __wrapper_address__(self) -> int:
        """The address of the function's C wrapper (numba's protocol)."""
        return self._address

    def signature(self):
        """The signature it was compiled for (numba's protocol)."""
        return self._signature
