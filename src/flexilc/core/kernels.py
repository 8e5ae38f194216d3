"""The compiled building blocks: path evaluation, projection, interpolation, re-gridding.

Each algorithm is written here once. :mod:`flexilc.core.paths`, :mod:`~flexilc.core.projection`
and :mod:`~flexilc.core.reference` are thin Python front ends that call these kernels, the
closed-loop lap kernel (:mod:`flexilc.core.simulate`) and a feedback law written as a kernel
(the AWE case's pure pursuit) call them directly. The tests hold them to independent
references (closed forms, SciPy, dense sampling, finite differences).

Kernels are compiled by :func:`flexilc.core.compiled.kernel`: the first run in a fresh
environment compiles them, later runs load the machine code from numba's disk cache, which
an edit of any kernel source invalidates.
"""

from __future__ import annotations

import math

import numpy as np
from numba.extending import register_jitable

from .compiled import kernel

__all__ = [
    "path_eval",
    "project_on_path",
    "project_points_on_path",
    "evaluate_path_points",
    "interpolation_indices",
    "interpolate_rows",
    "clamped_weights",
    "regrid_on_normals",
    "golden_on_path",
    "locate_on_path",
    "track_on_path",
    "feedforward_eval",
    "feedforward_values",
    "wrap_angle",
    "wrap_angles",
    "INTERP_LINEAR",
    "INTERP_ZOH",
    "rk4_advance",
    "rk4_midpoint",
    "rk4_endpoint",
    "rk4_update",
]

INTERP_LINEAR = 0
INTERP_ZOH = 1
_INV_PHI = (math.sqrt(5.0) - 1.0) / 2.0


@kernel(inline="always")
def path_eval(kind, params, coef, phi, p, d1, d2):  # pragma: no cover - compiled
    """Point and first two derivatives of a path given by its ``Path.kernel_spec()``.

    The one evaluation of the built-in paths (``Path.evaluate_all`` calls it through
    :func:`evaluate_path_points`); nothing is returned, the results are written into
    ``p, d1, d2``.

    Parameters
    ----------
    kind : int
        Path family: 0 (``PATH_KIND_SPLINE``, a :class:`~flexilc.core.paths.SplinePath`)
        or 1 (``PATH_KIND_LISSAJOUS``, a :class:`~flexilc.core.paths.LissajousPath`). Any
        value other than 0 is evaluated as a Lissajous path.
    params : ndarray, shape (dim,) or (4 * dim,)
        Spline: the drift ``p(phi + 1) - p(phi)`` (path length unit), shape (dim,).
        Lissajous: amplitudes (length unit), frequencies (cycles per unit ``phi``),
        phases (rad) and centre (length unit), concatenated in that order, shape (4 * dim,).
    coef : ndarray, shape (K, 4, dim)
        Spline: the periodic cubic on segment ``k`` (knots ``phi_k = k / K``) is
        ``coef[k, 0] + coef[k, 1] t + coef[k, 2] t^2 + coef[k, 3] t^3`` with
        ``t = (phi mod 1) - phi_k``. Lissajous: unused (a zero placeholder of shape
        (1, 4, dim) keeps the argument types fixed).
    phi : float
        Path variable (one lap per unit); any real value. A spline is periodic up to the
        drift, ``p(phi) = Q(phi mod 1) + phi * drift``; a NaN ``phi`` gives NaN results.
    p, d1, d2 : ndarray, shape (dim,)
        Written: the point ``p(phi)`` (length unit) and the derivatives ``dp/dphi`` and
        ``d^2p/dphi^2`` (length unit per unit ``phi`` and per unit ``phi`` squared).
        ``dim`` is taken from ``p.shape[0]``.
    """
    dim = p.shape[0]
    if kind == 0:  # spline on uniform knots, periodic up to the drift in params
        K = coef.shape[0]
        ph = phi - math.floor(phi)
        k = int(ph * K)
        if k >= K:
            k = K - 1
        elif k < 0:  # NaN phi: int(NaN) is negative; stay inside coef (the result is NaN)
            k = 0
        t = ph - k / K
        for i in range(dim):
            c0 = coef[k, 0, i]
            c1 = coef[k, 1, i]
            c2 = coef[k, 2, i]
            c3 = coef[k, 3, i]
            p[i] = c0 + t * (c1 + t * (c2 + t * c3)) + phi * params[i]
            d1[i] = c1 + t * (2.0 * c2 + 3.0 * t * c3) + params[i]
            d2[i] = 2.0 * c2 + 6.0 * t * c3
    else:  # Lissajous: params = amplitude, frequency, phase, center
        for i in range(dim):
            a = params[i]
            w = 2.0 * math.pi * params[dim + i]
            th = w * phi + params[2 * dim + i]
            sn = math.sin(th)
            p[i] = params[3 * dim + i] + a * sn
            d1[i] = a * w * math.cos(th)
            d2[i] = -a * w * w * sn


@kernel(inline="always")
def _sq_dist(kind, params, coef, r, phi, p, d1, d2):  # pragma: no cover - compiled
    path_eval(kind, params, coef, phi, p, d1, d2)
    acc = 0.0
    for i in range(r.shape[0]):
        d = r[i] - p[i]
        acc += d * d
    return acc


@kernel
def golden_on_path(kind, params, coef, r, s_guess, window, tol):  # pragma: no cover
    """Golden-section projection on ``[s_guess - window, s_guess + window]`` (eq. 4).

    Minimises the squared distance ``|r - p(phi)|^2`` over the bracket, assuming it is
    unimodal there; the fallback of :func:`project_on_path`.

    Parameters
    ----------
    kind, params, coef : int, ndarray, ndarray
        The path as ``Path.kernel_spec()`` gives it (see :func:`path_eval`).
    r : ndarray, shape (dim,)
        Point to project (path length unit).
    s_guess : float
        Centre of the search bracket (path variable).
    window : float
        Half-width of the bracket (path variable), > 0.
    tol : float
        Width of the bracket (path variable) at which the search stops.

    Returns
    -------
    float
        Path variable of the closest point found: the midpoint of the final bracket,
        inside ``[s_guess - window, s_guess + window]``.
    """
    dim = r.shape[0]
    p = np.empty(dim)
    d1 = np.empty(dim)
    d2 = np.empty(dim)
    a = s_guess - window
    b = s_guess + window
    c = b - _INV_PHI * (b - a)
    d = a + _INV_PHI * (b - a)
    # one evaluation site, as every inlined copy of the path takes ~0.2 s to compile (four
    # took 1.1 s, one 0.4 s): the first two passes evaluate c and d, each later pass the
    # interior point that the bracket's shrinking made new
    fc = fd = 0.0
    evaluations = 0
    while evaluations < 2 or b - a > tol:
        if evaluations < 2:
            at_c = evaluations == 0
        elif fc < fd:
            b = d
            d = c
            fd = fc
            c = b - _INV_PHI * (b - a)
            at_c = True
        else:
            a = c
            c = d
            fc = fd
            d = a + _INV_PHI * (b - a)
            at_c = False
        f = _sq_dist(kind, params, coef, r, c if at_c else d, p, d1, d2)
        if at_c:
            fc = f
        else:
            fd = f
        evaluations += 1
    return 0.5 * (a + b)


@kernel
def project_on_path(kind, params, coef, r, s_guess, window, p, d1, d2,  # pragma: no cover
                    tol=1e-13, max_iter=8):
    """Warm-started, bracket-guarded Newton projection (eq. 4); golden section as fallback.

    Leaves ``p, d1, d2`` evaluated at the returned path position.

    Newton's method on the squared distance ``|r - p(phi)|^2`` starts at ``s_guess`` (at
    most ``max_iter`` steps, converged when a step is below ``tol``); when the curvature is
    not positive, a step leaves ``[s_guess - window, s_guess + window]`` or it does not
    converge, :func:`golden_on_path` searches that bracket (tolerance 1e-12) instead.

    Parameters
    ----------
    kind, params, coef : int, ndarray, ndarray
        The path as ``Path.kernel_spec()`` gives it (see :func:`path_eval`).
    r : ndarray, shape (dim,)
        Point to project (path length unit).
    s_guess : float
        Warm start (path variable), typically the previous path position.
    window : float
        Half-width of the bracket around ``s_guess`` (path variable) the result must lie in.
    p, d1, d2 : ndarray, shape (dim,)
        Written: scratch during the search; on return the point and first two derivatives
        of the path at the returned position, as :func:`path_eval` writes them.
    tol : float
        Newton steps (path variable) below this end the iteration.
    max_iter : int
        Newton steps before the golden-section fallback.

    Returns
    -------
    float
        Path position ``s`` (path variable) of the closest point, unwrapped (not taken
        modulo 1).
    """
    dim = r.shape[0]
    phi = s_guess
    converged = False
    for _ in range(max_iter):
        path_eval(kind, params, coef, phi, p, d1, d2)
        grad = 0.0
        curv = 0.0
        for i in range(dim):
            e = r[i] - p[i]
            grad -= e * d1[i]
            curv += d1[i] * d1[i] - e * d2[i]
        if curv <= 0.0:
            break
        step = grad / curv
        phi -= step
        if abs(phi - s_guess) > window:
            break
        if abs(step) < tol:
            converged = True
            break
    if not converged:
        phi = golden_on_path(kind, params, coef, r, s_guess, window, 1e-12)
    path_eval(kind, params, coef, phi, p, d1, d2)  # one copy of the path for both exits
    return phi


@kernel(inline="always")
def feedforward_eval(values, s0, ds, mode, s, out):  # pragma: no cover - compiled
    """``u_ff(s)`` exactly as :class:`flexilc.core.reference.Feedforward` computes it.

    Parameters
    ----------
    values : ndarray, shape (K, m)
        Feedforward inputs ``u_ff`` at the grid positions ``s_k = s0 + k ds``
        (``Feedforward.values``); K >= 2 for linear interpolation.
    s0, ds : float
        Grid start and spacing (path variable), ``ds > 0`` (``Feedforward.s0``,
        ``Feedforward.ds``; the ILC uses ``s0 = ds / 2``, the step midpoints).
    mode : int
        ``INTERP_LINEAR`` (0): linear between grid values, clamped to the end values
        outside the grid; ``INTERP_ZOH`` (1): the nearest grid value, each held over
        ``[s_k - ds/2, s_k + ds/2)``, clamped to the first and last. Any value other
        than 1 interpolates linearly.
    s : float
        Path position (path variable) to evaluate at.
    out : ndarray, shape (m,)
        Written: ``u_ff(s)``.
    """
    K = values.shape[0]
    pos = (s - s0) / ds
    if mode == 1:
        k = int(math.floor(pos + 0.5))
        k = min(max(k, 0), K - 1)
        for j in range(values.shape[1]):
            out[j] = values[k, j]
        return
    pos = min(max(pos, 0.0), K - 1.0)
    k = min(int(pos), K - 2)
    w = pos - k
    for j in range(values.shape[1]):
        out[j] = values[k, j] * (1.0 - w) + values[k + 1, j] * w


@register_jitable(inline="always")
def rk4_midpoint(x, h, k, out):
    """``out = x + h/2 k``: the point of RK4's second and third evaluations.

    Parameters
    ----------
    x : ndarray, shape (n,)
        The state at the start of the step.
    h : float
        Step length.
    k : ndarray, shape (n,)
        The stage before (k1 or k2).
    out : ndarray, shape (n,)
        Written: the point.
    """
    for i in range(len(x)):
        out[i] = x[i] + h / 2 * k[i]


@register_jitable(inline="always")
def rk4_endpoint(x, h, k, out):
    """``out = x + h k``: the point of RK4's fourth evaluation.

    Parameters
    ----------
    x : ndarray, shape (n,)
        The state at the start of the step.
    h : float
        Step length.
    k : ndarray, shape (n,)
        The third stage k3.
    out : ndarray, shape (n,)
        Written: the point.
    """
    for i in range(len(x)):
        out[i] = x[i] + h * k[i]


@register_jitable(inline="always")
def rk4_update(x, h, k1, k2, k3, k4):
    """``x <- x + h/6 (k1 + 2 k2 + 2 k3 + k4)``: the classical weights, written once.

    Parameters
    ----------
    x : ndarray, shape (n,)
        The state, advanced in place.
    h : float
        Step length.
    k1, k2, k3, k4 : ndarray, shape (n,)
        The four stages of :func:`rk4_advance`.
    """
    for i in range(len(x)):
        x[i] = x[i] + h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])


@register_jitable(inline="always")
def rk4_advance(dynamics, x, u, params, h, xt, k1, k2, k3, k4):
    """One classical Runge-Kutta step of ``x' = f(x, u)``, ``u`` held: the one RK4 of flexilc.

    ``x <- x + h/6 (k1 + 2 k2 + 2 k3 + k4)``, the stages ``k1 = f(x)``, ``k2 = f(x + h/2
    k1)``, ``k3 = f(x + h/2 k2)``, ``k4 = f(x + h k3)``; the stage points are
    :func:`rk4_midpoint`'s and :func:`rk4_endpoint`'s, the weights :func:`rk4_update`'s.
    Plain Python wherever it is called from Python: the lap kernels' ``py_func`` with
    Python plants, :func:`~flexilc.core.rk4_step` and :func:`~flexilc.core.rk4_rollout` on
    numpy, the optimal lap's CasADi interval on symbols. Indexing, ``len`` and ``+ *`` are
    all it needs of ``x`` and the stages: the numpy and CasADi callers pass one-slot lists
    holding the whole state vector (and a second slot for a quadrature state), so that the
    arithmetic is their vector arithmetic, element for element the same as the loop's.

    The compiled lap kernels (:func:`~flexilc.core.closed_loop_lap`,
    :func:`~flexilc.core.fixed_time.fixed_time_lap`) spell out its eight calls
    instead of calling it: numba calls a plant's function pointer handed on to another
    function about 5 times slower, inlined or not (measured 124 against 24 ns a step of a
    4-state plant; 3.5 against 3.2 ms the AWE lap), while the helpers inline for free.

    Parameters
    ----------
    dynamics : function
        ``dynamics(x, u, params, out)`` writes ``f(x, u)`` (eq. 2) into ``out``
        (:data:`~flexilc.core.compiled.DYNAMICS_SIGNATURE`).
    x : ndarray, shape (n,)
        The state, advanced in place.
    u : ndarray, shape (m,)
        The input, held over the step.
    params : ndarray
        The plant's constants, passed to ``dynamics``.
    h : float
        Step length (s, or path variable for a path-domain model).
    xt, k1, k2, k3, k4 : ndarray, shape (n,)
        Scratch: the stage point and the four stages (overwritten).
    """
    dynamics(x, u, params, k1)
    rk4_midpoint(x, h, k1, xt)
    dynamics(xt, u, params, k2)
    rk4_midpoint(x, h, k2, xt)
    dynamics(xt, u, params, k3)
    rk4_endpoint(x, h, k3, xt)
    dynamics(xt, u, params, k4)
    rk4_update(x, h, k1, k2, k3, k4)


@kernel(inline="always")
def wrap_angle(a):  # pragma: no cover - compiled
    """Angle wrapped to [-pi, pi).

    Parameters
    ----------
    a : float
        Angle (rad), any real value.

    Returns
    -------
    float
        ``a`` shifted by a multiple of ``2 pi`` into ``[-pi, pi)`` (rad).
    """
    return a - 2.0 * math.pi * math.floor((a + math.pi) / (2.0 * math.pi))


@kernel
def wrap_angles(a):  # pragma: no cover - compiled
    """:func:`wrap_angle` of each element of a 1-D array (a new array).

    Parameters
    ----------
    a : ndarray, shape (k,)
        Angles (rad).

    Returns
    -------
    ndarray, shape (k,)
        Each wrapped to [-pi, pi).
    """
    out = np.empty(a.shape[0])
    for i in range(a.shape[0]):
        out[i] = wrap_angle(a[i])
    return out


@kernel
def feedforward_values(values, s0, ds, mode, s):  # pragma: no cover - compiled
    """:func:`feedforward_eval` at each of ``s`` (1-D), shape ``(len(s), m)``.

    Parameters
    ----------
    values, s0, ds, mode :
        The feedforward, as for :func:`feedforward_eval`.
    s : ndarray, shape (k,)
        Path positions.

    Returns
    -------
    ndarray, shape (k, m)
        ``u_ff(s)`` row by row.
    """
    m = values.shape[1]
    out = np.empty((s.shape[0], m))
    row = np.empty(m)
    for i in range(s.shape[0]):
        feedforward_eval(values, s0, ds, mode, s[i], row)
        for j in range(m):
            out[i, j] = row[j]
    return out


@kernel
def project_points_on_path(kind, params, coef, points, guesses, window,  # pragma: no cover
                           tol=1e-13, max_iter=8):
    """:func:`project_on_path` for many points, each near its own guess.

    The points are projected independently (a guess is not carried from one point to the
    next), as :func:`flexilc.core.projection.project_points` needs.

    Parameters
    ----------
    kind, params, coef : int, ndarray, ndarray
        The path as ``Path.kernel_spec()`` gives it (see :func:`path_eval`).
    points : ndarray, shape (M, dim)
        Points to project (path length unit), one per row.
    guesses : ndarray, shape (M,)
        Warm start (path variable) of each point.
    window : float
        Half-width of the bracket around each guess (path variable).
    tol, max_iter : float, int
        Newton's stopping step and iteration limit (see :func:`project_on_path`).

    Returns
    -------
    ndarray, shape (M,)
        Path position (path variable) of each point's closest path point, unwrapped.
    """
    dim = points.shape[1]
    p = np.empty(dim)
    d1 = np.empty(dim)
    d2 = np.empty(dim)
    r = np.empty(dim)
    out = np.empty(points.shape[0])
    for i in range(points.shape[0]):
        for j in range(dim):  # a copy, not a view: a view costs reference counting
            r[j] = points[i, j]
        out[i] = project_on_path(kind, params, coef, r, guesses[i], window, p, d1, d2, tol,
                                 max_iter)
    return out


@kernel
def locate_on_path(kind, params, coef, r, s_guess, window, golden, p, d1, d2):  # pragma: no cover
    """The path position of ``r`` near ``s_guess`` by either minimiser of eq. (4).

    Golden section (:func:`golden_on_path`, tolerance 1e-12) with ``golden``, otherwise
    Newton (:func:`project_on_path`, its defaults); either way ``p, d1, d2`` are left
    evaluated at the result.

    Parameters
    ----------
    kind, params, coef : int, ndarray, ndarray
        The path as ``Path.kernel_spec()`` gives it (see :func:`path_eval`).
    r : ndarray, shape (dim,)
        Point to project.
    s_guess : float
        Centre of the bracket (path variable).
    window : float
        Half-width of the bracket (path variable).
    golden : bool
        Which minimiser.
    p, d1, d2 : ndarray, shape (dim,)
        Written: the path point and derivatives at the result.

    Returns
    -------
    float
        Path position, unwrapped.
    """
    if golden:
        s = golden_on_path(kind, params, coef, r, s_guess, window, 1e-12)
        path_eval(kind, params, coef, s, p, d1, d2)
        return s
    return project_on_path(kind, params, coef, r, s_guess, window, p, d1, d2, 1e-13, 8)


@kernel
def track_on_path(kind, params, coef, points, s_start, window, golden):  # pragma: no cover
    """Path positions of a sampled trajectory, each bracket centred on the previous result.

    Parameters
    ----------
    kind, params, coef : int, ndarray, ndarray
        The path as ``Path.kernel_spec()`` gives it (see :func:`path_eval`).
    points : ndarray, shape (M, dim)
        Positions in time order (path length unit).
    s_start : float
        Centre of the first sample's bracket (path variable).
    window : float
        Half-width of each bracket (path variable).
    golden : bool
        Golden section instead of Newton (see :func:`locate_on_path`).

    Returns
    -------
    ndarray, shape (M,)
        Path positions, unwrapped (continuous from sample to sample).
    """
    dim = points.shape[1]
    p = np.empty(dim)
    d1 = np.empty(dim)
    d2 = np.empty(dim)
    r = np.empty(dim)
    out = np.empty(points.shape[0])
    s = s_start
    for i in range(points.shape[0]):
        for j in range(dim):
            r[j] = points[i, j]
        s = locate_on_path(kind, params, coef, r, s, window, golden, p, d1, d2)
        out[i] = s
    return out


@kernel
def evaluate_path_points(kind, params, coef, phi, dim):  # pragma: no cover - compiled
    """:func:`path_eval` at each of ``phi`` (1-D): point and derivatives, each ``(len, dim)``.

    Parameters
    ----------
    kind, params, coef : int, ndarray, ndarray
        The path as ``Path.kernel_spec()`` gives it (see :func:`path_eval`).
    phi : ndarray, shape (count,)
        Path variables (one lap per unit), any real values.
    dim : int
        Number of path coordinates.

    Returns
    -------
    P, D1, D2 : ndarray, shape (count, dim)
        Points ``p(phi)`` (path length unit) and derivatives ``dp/dphi`` and
        ``d^2p/dphi^2``, one row per entry of ``phi``.
    """
    count = phi.shape[0]
    P = np.empty((count, dim))
    D1 = np.empty((count, dim))
    D2 = np.empty((count, dim))
    p = np.empty(dim)
    d1 = np.empty(dim)
    d2 = np.empty(dim)
    for i in range(count):
        path_eval(kind, params, coef, phi[i], p, d1, d2)
        for j in range(dim):
            P[i, j] = p[j]
            D1[i, j] = d1[j]
            D2[i, j] = d2[j]
    return P, D1, D2


@kernel
def interpolation_indices(s, s_query):  # pragma: no cover - compiled
    """Linear-interpolation segments and weights of ``s_query`` in increasing samples ``s``.

    Returns ``(bad, i, w)``: ``bad`` is the first sample where ``s`` does not increase (-1
    when it increases throughout); ``value(s_query) = (1 - w) v[i] + w v[i + 1]``, with the
    end segments extended for queries outside ``[s[0], s[-1]]``.

    Parameters
    ----------
    s : ndarray, shape (M,)
        Sample positions (e.g. path positions of a recorded lap), M >= 2; must be strictly
        increasing.
    s_query : ndarray, shape (Q,)
        Positions to interpolate at, in any order.

    Returns
    -------
    bad : int
        Index ``k`` of the first sample with ``not s[k + 1] > s[k]`` (NaN included), or -1.
        When ``bad >= 0``, ``i`` and ``w`` are uninitialised.
    i : ndarray of intp, shape (Q,)
        Segment start of each query, ``0 <= i <= M - 2``.
    w : ndarray, shape (Q,)
        Weight of ``v[i + 1]``; in ``[0, 1]`` inside the samples, outside it for the
        extrapolated queries.
    """
    M = s.shape[0]
    Q = s_query.shape[0]
    i = np.empty(Q, dtype=np.intp)
    w = np.empty(Q)
    for k in range(M - 1):
        if not s[k + 1] > s[k]:
            return k, i, w
    for q in range(Q):
        j = np.searchsorted(s, s_query[q]) - 1
        j = min(max(j, 0), M - 2)
        i[q] = j
        w[q] = (s_query[q] - s[j]) / (s[j + 1] - s[j])
    return -1, i, w


@kernel
def interpolate_rows(values, i, w):  # pragma: no cover - compiled
    """``(1 - w) values[i] + w values[i + 1]`` row by row.

    Parameters
    ----------
    values : ndarray, shape (M, k)
        Samples, one row per sample position.
    i : ndarray of intp, shape (Q,)
        Segment starts, ``0 <= i[q] <= M - 2`` (not checked), e.g. from
        :func:`interpolation_indices`.
    w : ndarray, shape (Q,)
        Weights of ``values[i + 1]``.

    Returns
    -------
    ndarray, shape (Q, k)
        The interpolated rows.
    """
    Q = i.shape[0]
    k = values.shape[1]
    out = np.empty((Q, k))
    for q in range(Q):
        a = i[q]
        for j in range(k):
            out[q, j] = values[a, j] * (1.0 - w[q]) + values[a + 1, j] * w[q]
    return out


@kernel
def clamped_weights(s, s_query):  # pragma: no cover - compiled
    """:func:`interpolation_indices` without extrapolation: a query outside
    ``[s[0], s[-1]]`` takes the end sample's value (``w`` clipped to ``[0, 1]``).

    Parameters
    ----------
    s : ndarray, shape (M,)
        Sample positions, M >= 2; must be strictly increasing.
    s_query : ndarray, shape (Q,)
        Positions to interpolate at, in any order.

    Returns
    -------
    bad : int
        As :func:`interpolation_indices`.
    i : ndarray of intp, shape (Q,)
        Segment start of each query.
    w : ndarray, shape (Q,)
        Weight of ``v[i + 1]``, in ``[0, 1]``: every value is a convex combination of two
        neighbouring samples.
    """
    bad, i, w = interpolation_indices(s, s_query)
    if bad < 0:
        for q in range(w.shape[0]):
            w[q] = min(max(w[q], 0.0), 1.0)
    return bad, i, w


@kernel(error_model="numpy")  # a path without tangent gives NaN, not an exception
def regrid_on_normals(kind, params, coef, predicted, u_next, u_base, carrier, carrier_on_grid,
                      s_nodes, pos, window):  # pragma: no cover - compiled
    """The re-gridding of ``FlexibleTimeILC._to_path_coordinates``, in one pass.

    Projects each predicted position near its grid node (``phi_q``: a fold when it does
    not increase). The states and inputs are then moved from the path positions of the
    ``carrier`` (``psi_q``: where the lap the prediction changes lies, ``x^k`` plus the
    free response of its start deviation) to the grid, each without extrapolation (a
    convex combination of two neighbouring values); the end nodes keep their own values.
    With ``carrier_on_grid`` (``psi = s``) states and inputs are kept as they are. Finally
    the tangential part of each position offset from the path is removed.

    Why ``psi`` and not ``phi``: with exact path-domain dynamics the tangential position
    offset is constant along a lap (the start's, a shift of s); what the forced response
    adds to it is the linear model's error (a ZOH over steps where a car's steering lag
    turns its heading: up to 0.6 path steps by s = 1, where a box let the LP put the node
    0.23 m back along the path). Moving the values by ``phi`` moved a ramping input by its
    slope times that error (0.13 rad against a 0.01 rad limit) and extrapolated past
    ``phi_N < 1`` through the input bound and the terminal window.

    Parameters
    ----------
    kind, params, coef : int, ndarray, ndarray
        The path as ``Path.kernel_spec()`` gives it (see :func:`path_eval`).
    predicted : ndarray, shape (N + 1, n)
        Predicted states of the next lap at the grid nodes (finite values).
    u_next : ndarray, shape (N, m)
        Predicted inputs of the next lap, one per path step ``[s_q, s_q+1)``.
    u_base : ndarray, shape (N, m)
        The inputs the prediction changes (``u^k``), moved as ``u_next`` is.
    carrier : ndarray, shape (N + 1, n)
        States whose positions say where each node lies along the path (finite).
    carrier_on_grid : bool
        True when ``carrier`` lies on this path's normals at ``s_nodes`` (``x^k`` flown on
        it, no start deviation): ``psi = s_nodes``, no projection.
    s_nodes : ndarray, shape (N + 1,)
        Increasing grid nodes ``s_q`` (path variable), N >= 2; also the projection
        guesses, and the states are interpolated to them.
    pos : ndarray of intp, shape (d,)
        Indices of the path's ``d`` position coordinates in the state vector
        (``plant.position_indices``), in the path's coordinate order.
    window : float
        Half-width of the projection bracket around each node (path variable).

    Returns
    -------
    bad : int
        First node ``q`` with ``not phi[q + 1] > phi[q]`` (or the same of ``psi``), or
        -1. When ``bad >= 0``, the other outputs are uninitialised.
    on_grid : ndarray, shape (N + 1, n)
        States at ``s_nodes``, with each position on the path's normal at its node (the
        offset from ``p(s_q)`` has no component along the unit tangent). A node where the
        path's tangent vanishes gives NaN positions.
    u_grid, u_base_grid : ndarray, shape (N, m)
        ``u_next`` and ``u_base`` at the step midpoints of ``s_nodes``.
    """
    N1, n = predicted.shape
    m = u_next.shape[1]
    d = pos.shape[0]
    positions = np.empty((N1, d))
    for q in range(N1):
        for e in range(d):
            positions[q, e] = predicted[q, pos[e]]
    phi = project_points_on_path(kind, params, coef, positions, s_nodes, window)
    bad = interpolation_indices(phi, s_nodes)[0]
    if bad < 0 and not carrier_on_grid:
        for q in range(N1):
            for e in range(d):
                positions[q, e] = carrier[q, pos[e]]
        psi = project_points_on_path(kind, params, coef, positions, s_nodes, window)
        bad, i, w = clamped_weights(psi, s_nodes)
    if bad >= 0:
        return bad, np.empty((N1, n)), np.empty((N1 - 1, m)), np.empty((N1 - 1, m))
    if carrier_on_grid:
        on_grid = predicted.copy()
        u_grid = u_next.copy()
        u_base_grid = u_base.copy()
    else:
        on_grid = interpolate_rows(predicted, i, w)
        for j in range(n):  # the ends keep their own values (a terminal window's node)
            on_grid[0, j] = predicted[0, j]
            on_grid[N1 - 1, j] = predicted[N1 - 1, j]
        s_steps = np.empty(N1 - 1)
        psi_steps = np.empty(N1 - 1)
        for q in range(N1 - 1):
            s_steps[q] = 0.5 * (s_nodes[q] + s_nodes[q + 1])
            psi_steps[q] = 0.5 * (psi[q] + psi[q + 1])
        i, w = clamped_weights(psi_steps, s_steps)[1:]  # increasing, as psi is
        u_grid = interpolate_rows(u_next, i, w)
        u_base_grid = interpolate_rows(u_base, i, w)
    p = np.empty(d)
    d1 = np.empty(d)
    d2 = np.empty(d)
    for q in range(N1):
        path_eval(kind, params, coef, s_nodes[q], p, d1, d2)
        norm = 0.0
        for e in range(d):
            norm += d1[e] * d1[e]
        norm = math.sqrt(norm)
        along = 0.0
        for e in range(d):
            along += (on_grid[q, pos[e]] - p[e]) * (d1[e] / norm)
        for e in range(d):
            on_grid[q, pos[e]] = p[e] + (on_grid[q, pos[e]] - p[e]) - along * (d1[e] / norm)
    return -1, on_grid, u_grid, u_base_grid
