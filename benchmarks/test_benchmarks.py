"""pytest-benchmark cases (the same as ``flexilc bench``). Run with

    .venv/bin/python -m pytest benchmarks --benchmark-enable

They are not part of the test suite (tests/) and make no timed assertions.
"""

import pytest

from flexilc.cases.awe import AWEParameters, build_awe_case
from flexilc.core import ILCSettings


def _setup(n_steps: int, method: str = "adjoint"):
    params = AWEParameters(ds=1.0 / n_steps)
    case = build_awe_case(params, settings=ILCSettings(ds=params.ds, lp_method=method))
    lap = case.simulator.simulate_lap(case.initial_state, case.initial_reference)
    return case, lap


@pytest.mark.parametrize("n_steps", [200, 400, 800, 1600])
def test_update(benchmark, n_steps):
    case, lap = _setup(n_steps)
    benchmark(case.ilc.update, lap, case.initial_reference, case.initial_state)


@pytest.mark.parametrize("n_steps", [200, 400])
def test_update_full_g(benchmark, n_steps):
    case, lap = _setup(n_steps, "full")
    benchmark(case.ilc.update, lap, case.initial_reference, case.initial_state)


def test_simulate_lap(benchmark):
    case = build_awe_case()
    benchmark(case.simulator.simulate_lap, case.initial_state, case.initial_reference)
