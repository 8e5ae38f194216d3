"""pytest-benchmark cases (the same as ``flexilc bench``). Run with

    .venv/bin/python -m pytest benchmarks --benchmark-enable

They are not part of the test suite (tests/) and make no timed assertions.
"""

import itertools

import pytest

from flexilc.bench import learning_sequence
from flexilc.cases.awe import build_awe_case


def _cycling_update(n_steps: int, method: str = "adjoint"):
    """One ILC update per call, on the laps of a learning run in turn (as ``flexilc bench``)."""
    case, sequence = learning_sequence(n_steps, method)
    laps = itertools.cycle(sequence)

    def update():
        lap, ref = next(laps)
        return case.ilc.update(lap, ref, case.initial_state)

    return update


@pytest.mark.parametrize("n_steps", [200, 400, 800, 1600])
def test_update(benchmark, n_steps):
    benchmark(_cycling_update(n_steps))


@pytest.mark.parametrize("n_steps", [200, 400])
def test_update_full_g(benchmark, n_steps):
    benchmark(_cycling_update(n_steps, "full"))


def test_simulate_lap(benchmark):
    case = build_awe_case()
    benchmark(case.simulator.simulate_lap, case.initial_state, case.initial_reference)
