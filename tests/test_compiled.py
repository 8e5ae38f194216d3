"""The compiled closed loop for any plant, and a kernel cache that cannot go stale."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path as FilePath

import numpy as np
import pytest
from numpy.testing import assert_allclose

import flexilc
from flexilc import ClosedLoopSimulator, Plant

sys.path.insert(0, str(FilePath(__file__).resolve().parents[1]))
from examples.unicycle.controller import PathFollower  # noqa: E402
from examples.unicycle.main import build  # noqa: E402
from examples.unicycle.model import VehicleParameters, unicycle_dynamics  # noqa: E402


def _unicycle_python_plant(vehicle: VehicleParameters | None = None):
    """The unicycle written again in plain numpy: an independent reference for the kernels."""
    vehicle = vehicle or VehicleParameters()

    def dynamics(x, u):
        v, theta, kappa = x[..., 2], x[..., 3], u[..., 1]
        lateral = v * v * kappa
        return np.stack([v * np.cos(theta), v * np.sin(theta),
                         (u[..., 0] - v) / vehicle.tau_v - vehicle.c_scrub * lateral**2,
                         v * kappa], axis=-1)

    return Plant(dynamics, 4, 2, (0, 1), angle_states=(3,))


def test_a_compiled_lap_equals_its_python_source_and_a_python_plant():
    # the same loop run compiled, as its py_func on the compiled kernels, and as its py_func
    # with a plant and feedback written in Python: libm against numpy sin/cos differ by an ulp
    # per step, grown over 2,000 steps of a stable loop to ~1e-12 m; 1e-9 leaves a margin
    setup = build()
    sim = setup.simulator
    assert sim.compiled
    laps = [sim.simulate_lap(setup.initial_state, setup.initial_reference)]
    python_loop = ClosedLoopSimulator(setup.plant, sim.feedback, dt=sim.dt,
                                      max_path_distance=sim.max_path_distance, compiled=False)
    laps.append(python_loop.simulate_lap(setup.initial_state, setup.initial_reference))
    follower = PathFollower()
    plain = ClosedLoopSimulator(_unicycle_python_plant(), lambda x, s, p: follower(x, s, p),
                                dt=sim.dt, max_path_distance=sim.max_path_distance)
    assert not plain.compiled
    laps.append(plain.simulate_lap(setup.initial_state, setup.initial_reference))
    for other in laps[1:]:
        assert other.state.shape == laps[0].state.shape
        assert_allclose(other.state, laps[0].state, rtol=0, atol=1e-9)
        assert_allclose(other.input, laps[0].input, rtol=0, atol=1e-9)
        assert other.lap_time == laps[0].lap_time


def test_kernel_plant_dynamics_and_finite_difference_jacobians():
    rng = np.random.default_rng(2)
    x = np.column_stack([rng.normal(size=9), rng.normal(size=9), rng.uniform(0.5, 4, 9),
                         rng.uniform(-7, 7, 9)])
    u = np.column_stack([rng.uniform(0, 4, 9), rng.uniform(-0.5, 0.5, 9)])
    reference = _unicycle_python_plant()
    plant = Plant.from_kernels(unicycle_dynamics, [0.5, 0.05], 4, 2, (0, 1))  # no Jacobians
    assert_allclose(plant.dynamics(x, u), reference.dynamics(x, u), rtol=0, atol=1e-13)
    assert_allclose(plant.dynamics(x[0], u[0]), reference.dynamics(x[0], u[0]), atol=1e-13)
    A, B = plant.evaluate_jacobians(x, u)
    A_ref, B_ref = reference.evaluate_jacobians(x, u)  # complex step: exact
    # central differences, h ~ 6e-6 |z|: truncation h^2 |f'''| ~ 1e-9, rounding eps |f|/h
    # ~ 1e-10 on values up to ~50: 1e-7 absolute
    assert_allclose(A, A_ref, rtol=0, atol=1e-7)
    assert_allclose(B, B_ref, rtol=0, atol=1e-7)


def test_an_edit_of_a_shared_kernel_reaches_every_kernel_that_uses_it(tmp_path):
    # A copy of the package with its own numba cache. The compiled lap kernel evaluates the
    # path through path_eval (kernels.py, another file, inlined). Run, edit path_eval (the
    # Lissajous centre moves 1 m in x), run again: the cached lap kernel must see the edit.
    package = tmp_path / "flexilc"
    shutil.copytree(FilePath(flexilc.__file__).parent, package,
                    ignore=shutil.ignore_patterns("__pycache__"))
    script = (
        "import numpy as np\n"
        "from flexilc.cases.awe import build_awe_case\n"
        "case = build_awe_case()\n"
        "lap = case.simulator.simulate_lap(case.initial_state, case.initial_reference)\n"
        "print(repr(float(lap.state[:, 0].max())))\n"
    )
    env = dict(os.environ, PYTHONPATH=str(tmp_path), NUMBA_CACHE_DIR=str(tmp_path / "cache"))

    def run():
        done = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True,
                              text=True, cwd=tmp_path)
        assert done.returncode == 0, done.stderr
        return float(done.stdout.split()[-1])

    before = run()
    assert run() == before  # loaded from the cache, same numbers
    kernels_py = package / "core" / "kernels.py"
    source = kernels_py.read_text()
    edited = source.replace("p[i] = params[3 * dim + i] + a * sn",
                            "p[i] = params[3 * dim + i] + a * sn + (1.0 if i == 0 else 0.0)")
    assert edited != source
    kernels_py.write_text(edited)
    after = run()
    # the kite follows a path shifted by 1 m: its largest x moves by about 1 m
    assert abs(after - before - 1.0) < 0.05, (before, after)


def test_golden_projection_flies_the_same_lap_as_newton():
    # projection_method='golden' (the paper's minimiser) in the compiled loop and in its
    # Python source: both minimisers find the same foot point, golden to its 1e-12 bracket,
    # ~1e-10 m on a path with |p'| ~ 150 m; the lap (2,000 steps of a stable loop) agrees to
    # 1e-6 m, far below the mm the lap's numbers are read to
    setup = build()
    sim = setup.simulator
    newton = sim.simulate_lap(setup.initial_state, setup.initial_reference)
    for compiled in (True, False):
        golden = ClosedLoopSimulator(setup.plant, sim.feedback, dt=sim.dt,
                                     projection_method="golden", compiled=compiled,
                                     max_path_distance=sim.max_path_distance)
        lap = golden.simulate_lap(setup.initial_state, setup.initial_reference)
        assert lap.state.shape == newton.state.shape
        assert_allclose(lap.state, newton.state, rtol=0, atol=1e-6)
        assert_allclose(lap.path_position, newton.path_position, rtol=0, atol=1e-8)


def test_update_warm_up_compiles_in_a_child_and_falls_back_in_process(tmp_path, monkeypatch):
    # UpdateWarmUp: with no marker (an empty cache) a child process warms the kernels up and
    # the first wait() joins it, loads them and leaves the marker; a child that fails costs
    # nothing but the in-process warm-up
    import flexilc.core.warmup as warmup

    marker = tmp_path / "update-kernels.warm"
    monkeypatch.setattr(warmup, "_warm_marker", lambda: marker)
    warm = warmup.UpdateWarmUp(4, 1)
    assert warm._child is not None
    warm.wait()
    assert warm._child is None and marker.exists()
    assert warm._done

    marker.unlink()
    monkeypatch.setattr(sys, "executable", sys.executable + "-no-such-python")
    failed = warmup.UpdateWarmUp(4, 1)  # Popen raises: warmed up in this process at once
    assert failed._child is None and failed._done and marker.exists()

    marker.unlink()
    monkeypatch.setattr(sys, "executable", shutil.which("false"))
    failed = warmup.UpdateWarmUp(4, 1)  # the child exits with an error
    assert failed._child is not None
    failed.wait()
    assert failed._done and marker.exists()


def test_a_non_finite_state_ends_the_lap_with_a_named_path_lost_error():
    # a plant that blows up at x > 4 m: the lap is not "completed" with NaN rows; it stops
    # with PathLostError naming the time, compiled and as Python source alike
    import math as _math

    from flexilc import DYNAMICS_SIGNATURE, PathLostError, typed_kernel

    @typed_kernel(DYNAMICS_SIGNATURE)
    def blows_up(x, u, params, out):
        v, theta = x[2], x[3]
        out[0] = v * _math.cos(theta)
        out[1] = v * _math.sin(theta)
        out[2] = (u[0] - v) / params[0] + (_math.nan if x[0] > 4.0 else 0.0)
        out[3] = v * u[1]

    setup = build()
    plant = Plant.from_kernels(blows_up, [0.5], 4, 2, (0, 1))
    for compiled in (True, False):
        sim = ClosedLoopSimulator(plant, setup.simulator.feedback, dt=setup.simulator.dt,
                                  compiled=compiled)
        try:
            sim.simulate_lap(setup.initial_state, setup.initial_reference)
        except PathLostError as error:
            assert "NaN or inf" in str(error) and "t=" in str(error)
            trajectory = error.trajectory
            assert np.isfinite(trajectory.state).all() and trajectory.state[-1, 0] <= 4.5
        else:
            pytest.fail("a NaN state was flown on")


def test_feedback_jacobians_match_the_path_followers_analytic_gain():
    # u_fb = [0, -k_lat e - k_head (theta - theta_path)], e the offset along the left normal:
    # dK/dx = [0, -k_lat n_x, -k_lat n_y, 0, -k_head] in the second row. Central
    # differences of a law linear in (x, y, theta) are exact up to rounding ~eps |u| / h:
    # 1e-9; compiled and Python paths agree to the same
    from flexilc.core import feedback_jacobians

    setup = build()
    follower = PathFollower()
    path = setup.path
    s = np.linspace(0.0, 1.0, 9, endpoint=False)
    p, d1 = path.evaluate(s), path.evaluate(s, 1)
    theta = np.arctan2(d1[:, 1], d1[:, 0])
    x = np.column_stack([p + 0.05, np.full(len(s), 2.0), theta + 0.02])
    compiled = feedback_jacobians(setup.simulator.feedback, x, s, path, 2)
    python = feedback_jacobians(lambda x, s, path: follower(x, s, path), x, s, path, 2)
    unit = d1 / np.linalg.norm(d1, axis=1)[:, None]
    normal = np.column_stack([-unit[:, 1], unit[:, 0]])
    expected = np.zeros((len(s), 2, 4))
    expected[:, 1, 0:2] = -follower.k_lat * normal
    expected[:, 1, 3] = -follower.k_head
    assert_allclose(compiled, expected, rtol=0, atol=1e-9)
    assert_allclose(python, compiled, rtol=0, atol=1e-9)
