"""The cheap measures of the lap metrics, held to independent computations.

``max_distance_from_path`` projects only the samples that can hold the maximum (a bound
screens the rest); these tests compare it with a brute-force projection of every sample by
SciPy's bounded Brent minimiser, and the AWE case's ``max_nominal_offset_m`` with the
tracked projection of every sample it replaced.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import minimize_scalar

from flexilc.core import max_distance_from_path, track_path_positions
from flexilc.core.kernels import _sq_dist


def _brute_force(path, points, guesses, window):
    """Each point's distance from ``path``, minimised by Brent on its own bracket."""
    out = np.empty(len(points))
    for i, (r, g) in enumerate(zip(points, guesses, strict=True)):
        res = minimize_scalar(lambda phi, r=r: float(np.sum((r - path.evaluate(phi)) ** 2)),
                              bounds=(g - window, g + window), method="bounded",
                              options={"xatol": 1e-13})
        out[i] = np.sqrt(res.fun)
    return out


def _lap_like(path, rng, count=600, offset=0.6):
    """Points along a lap of ``path``, off it along the normal by a smooth varying amount."""
    phi = np.sort(rng.uniform(0.0, 1.0, count))
    p, t = path.evaluate(phi), path.evaluate(phi, 1)
    normal = np.stack([-t[:, 1], t[:, 0]], axis=1) / np.linalg.norm(t, axis=1)[:, None]
    amount = offset * np.sin(2 * np.pi * 3 * phi + 0.4) * (0.6 + 0.4 * rng.uniform(size=count))
    return phi, p + normal * amount[:, None]


def test_max_distance_equals_brute_force_with_rough_guesses(fig8, rng):
    path = fig8
    phi, points = _lap_like(path, rng)
    window = 0.02
    brute = _brute_force(path, points, phi, window).max()
    # Brent to 1e-13 in phi: the distance is stationary there, exact to rounding (1e-12 m
    # covers the ~1e-14 m rounding of distances of points ~25 m from the origin)
    for off in (0.0, 3e-3, 0.015):  # guesses as far off as a reference's parameter gets
        guesses = phi + rng.uniform(-off, off, phi.shape)
        got = max_distance_from_path(path, points, phi[0], guesses, window)
        assert got == pytest.approx(brute, abs=1e-12)
    assert max_distance_from_path(path, points, phi[0]) == pytest.approx(brute, abs=1e-12)


def test_max_distance_tracks_where_the_guesses_are_no_good(fig8, monkeypatch):
    from flexilc.core import projection

    phi = np.linspace(0.0, 0.3, 301)
    p, t = fig8.evaluate(phi), fig8.evaluate(phi, 1)
    normal = np.stack([-t[:, 1], t[:, 0]], axis=1) / np.linalg.norm(t, axis=1)[:, None]
    points = p + normal * (0.4 * np.sin(7 * phi))[:, None]
    tracked = []
    monkeypatch.setattr(projection, "track_path_positions",
                        lambda *a: tracked.append(1) or track_path_positions(*a))
    exact = np.max(np.abs(0.4 * np.sin(7 * phi)))  # offsets along the normal: the distance
    for guesses, how in ((phi + 0.5, "the other lobe of the figure-8: not where tracking is"),
                         (np.where(phi > 0.2, phi + 0.5, phi), "a jump along the lap"),
                         (phi + 0.04, "good: twice the bracket off, Newton's basin"),
                         (phi, "good")):
        got = max_distance_from_path(fig8, points, 0.0, guesses)
        assert got == pytest.approx(exact, abs=1e-9), how
        assert tracked == ([] if how.startswith("good") else [1]), how
        tracked.clear()


@pytest.mark.parametrize("method", ["flexible_time", "fixed_time"])
def test_max_nominal_offset_equals_the_tracked_projection_on_flown_laps(method):
    # fixed time: the reference is parameterised by time, far from the nominal path's s
    # (the screen's guesses are not used: every sample is tracked, as before)
    from flexilc.cases.awe.case import lap_metrics
    from flexilc.config import load_config
    from flexilc.runner import build_run, fly_laps

    config = load_config(None, [f"run.method={method}"], laps=3)
    case = build_run(config)[0]
    result = fly_laps(case, config, 3, keep_laps=None)
    assert result.completed
    for lap in result.laps:
        tr = lap.trajectory
        positions = np.ascontiguousarray(tr.state[tr.n_lead_in:, :2])
        tracked = track_path_positions(case.path, positions, 0.0)  # what laps.csv used
        before = np.max(np.linalg.norm(positions - case.path.evaluate(tracked), axis=1))
        # the same minimiser on the same bracket: equal to rounding (a last digit at most)
        assert lap_metrics(case, lap).max_nominal_offset_m == pytest.approx(before, rel=1e-13,
                                                                            abs=0)


def test_max_distance_bad_input(fig8):
    path = fig8
    with pytest.raises(ValueError, match="positions must have shape"):
        max_distance_from_path(path, np.zeros((3, 3)), 0.0, np.zeros(3))
    with pytest.raises(ValueError, match="s_guess"):
        max_distance_from_path(path, np.zeros((3, 2)), 0.0, np.zeros(2))
    with pytest.raises(ValueError, match="window"):
        max_distance_from_path(path, np.zeros((3, 2)), 0.0, np.zeros(3), window=0.0)
    with pytest.raises(ValueError, match="at least one"):
        max_distance_from_path(path, np.zeros((0, 2)), 0.0, np.zeros(0))


def _fly(case, lead_in=None):
    return case.simulator.simulate_lap(case.initial_state, case.initial_reference, 0.0,
                                       lead_in)


@pytest.mark.parametrize("with_lead_in", [False, True], ids=["discrete", "lead-in"])
def test_undisturbed_lap_kernel_flies_as_the_full_kernel(monkeypatch, with_lead_in):
    from flexilc.cases.awe import build_awe_case
    from flexilc.core import simulate

    case = build_awe_case()
    lead_in = None
    if with_lead_in:  # the last step of a lap flown before, as continuous operation has it
        first = _fly(case)
        lead_in = (first.state[-2], first.input[-2])
    specialised = _fly(case, lead_in)
    monkeypatch.setattr(simulate, "_undisturbed_lap", simulate.closed_loop_lap)
    full = _fly(case, lead_in)  # the kernel with every option, given empty disturbances
    for name in ("time", "state", "input", "path_position"):
        np.testing.assert_array_equal(getattr(specialised, name), getattr(full, name))
    assert specialised.lap_time == full.lap_time


def test_undisturbed_lap_kernel_is_compiled_without_the_disturbed_branches():
    # what numba types and compiles: the IR after its dead-branch pruning (before typing)
    from numba.core import ir
    from numba.core.analysis import dead_branch_prune
    from numba.core.compiler import run_frontend

    from flexilc.core import simulate

    def projections(function):
        fir = run_frontend(function)
        dead_branch_prune(fir, simulate._LAP_SIGNATURE.args)
        return sum(isinstance(fir.get_definition(call.func), ir.Global)
                   and fir.get_definition(call.func).name == "locate_on_path"
                   for block in fir.blocks.values() for call in block.find_exprs("call"))

    # the measured position's three projections (start, lead-in row, each step); the full
    # kernel adds the true position's three (measurement noise)
    assert projections(simulate._undisturbed_lap.py_func) == 3
    assert projections(simulate.closed_loop_lap.py_func) == 6


def test_a_disturbed_lap_flies_the_full_kernel(monkeypatch):
    from flexilc.cases.awe import build_awe_case
    from flexilc.core import LapDisturbance, simulate

    case = build_awe_case()
    noise = LapDisturbance(noise=np.full((1, 4), 0.01))
    assert noise.active and not LapDisturbance().active
    assert LapDisturbance(rate_max=[1.0], saturation=[np.inf], saturation_state=[-1]).active
    assert LapDisturbance(param_index=[0], param_values=[[1.0]]).active
    calls = []
    monkeypatch.setattr(simulate, "closed_loop_lap",
                        lambda *args: calls.append(1) or simulate._undisturbed_lap(*args))
    case.simulator.simulate_disturbed_lap(case.initial_state, case.initial_reference,
                                          disturbance=noise)
    assert calls == [1]


def test_an_early_warm_up_child_is_adopted_by_the_update(monkeypatch, tmp_path):
    from flexilc.core import warmup

    spawned = []

    class Child:
        def wait(self):
            return 0

    def spawn(n_states, n_inputs):
        spawned.append((n_states, n_inputs))
        return Child()

    marker = tmp_path / "update-kernels.warm"
    monkeypatch.setattr(warmup, "_warm_marker", lambda: marker)
    monkeypatch.setattr(warmup, "_spawn", spawn)
    monkeypatch.setattr(warmup, "_EARLY", None)
    monkeypatch.setattr(warmup, "warm_up_update_kernels", lambda n, m: None)
    warmup.start_update_warm_up()
    warmup.start_update_warm_up()  # one child, however often it is asked for
    assert spawned == [(2, 1)]
    first = warmup.UpdateWarmUp(4, 1)  # adopts the running child instead of a second one
    assert spawned == [(2, 1)] and isinstance(first._child, Child) and warmup._EARLY is None
    first.wait()
    assert marker.exists()  # written once the kernels are loaded here
    warmup.start_update_warm_up()  # the cache holds them now: nothing to start
    warmup.UpdateWarmUp(4, 1)
    assert spawned == [(2, 1)]


def _textbook_golden(kind, params, coef, r, s_guess, window, tol):  # pragma: no cover
    """Golden section as it is usually written (an evaluation in each branch; compiled
    below, with the library's own distance, so that the arithmetic is comparable)."""
    p, d1, d2 = np.empty(2), np.empty(2), np.empty(2)
    inv_phi = (np.sqrt(5.0) - 1.0) / 2.0
    a, b = s_guess - window, s_guess + window
    c, d = b - inv_phi * (b - a), a + inv_phi * (b - a)
    fc = _sq_dist(kind, params, coef, r, c, p, d1, d2)
    fd = _sq_dist(kind, params, coef, r, d, p, d1, d2)
    while b - a > tol:
        if fc < fd:
            b, d, fd = d, c, fc
            c = b - inv_phi * (b - a)
            fc = _sq_dist(kind, params, coef, r, c, p, d1, d2)
        else:
            a, c, fc = c, d, fd
            d = a + inv_phi * (b - a)
            fd = _sq_dist(kind, params, coef, r, d, p, d1, d2)
    return 0.5 * (a + b)


def test_golden_section_with_one_evaluation_site_is_the_textbook_one(fig8, rng):
    import numba

    from flexilc.core import golden_section_position

    textbook = numba.njit(_textbook_golden)
    kind, params, coef = fig8.kernel_spec()
    params, coef = np.ascontiguousarray(params, float), np.ascontiguousarray(coef, float)
    for _ in range(50):
        r = rng.uniform(-25.0, 25.0, 2)
        s = rng.uniform(0.0, 1.0)
        for tol in (1e-12, 1e-3, 1.0):  # 1.0: the bracket is never shrunk
            # the same comparisons of the same values: equal to the last bit
            assert golden_section_position(fig8, r, s, 0.02, tol) == textbook(
                kind, params, coef, r, s, 0.02, tol)


def test_the_pade_sum_is_compiled_once_not_once_for_each_literal():
    # compiling the caller afresh makes numba resolve (load or compile) each signature of
    # _pade13_sum it calls: one, of int64 (literal 1 and 0 gave two compiles, 0.28 s each)
    import numba
    from numba import types

    from flexilc.core import discretization

    numba.njit(discretization._expm_stack.py_func).compile(
        (types.float64[:, :, ::1], types.float64[::1], types.float64[:, ::1]))
    signatures = discretization._pade13_sum.signatures
    assert len(signatures) == 1 and signatures[0][4] == types.int64
