"""One lap loop: run_laps and run_fixed_time_laps share loop._iterate_laps, and each keeps its
own rules for a failed update (pinned here with stand-in simulators and updaters, so that
only the loop's protocol is under test).

* run_laps: 'stop' stops at a failed update, except a PathSpeedError (ds/dt <= 0), which
  flies the next lap with the same reference; 'keep_feedforward' always flies on.
* run_fixed_time_laps: as run_laps without the PathSpeedError exception, and a failed lap-1
  update stops the run even with 'keep_feedforward' (lap 1's reference is not a time
  reference), the lap still recording where the next lap would start.
* Ctrl-C while flying stops either loop with every lap flown so far.
"""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from flexilc.core import (
    FlexILCError,
    LapStart,
    PathSpeedError,
    run_fixed_time_laps,
    run_laps,
)
from flexilc.core import fixed_time as fixed_time_module

X0 = np.array([1.0, 2.0])


def _trajectory(index):
    state = np.array([[1.0, 2.0], [1.5, 2.5], [2.0, 3.0 + index]])
    return SimpleNamespace(state=state, path_position=np.array([0.0, 0.6, 1.2]),
                           input=np.zeros((3, 1)), lap_time=1.0, index=index)


class _Simulator:
    """Flies lap k as a fixed trajectory; records the reference and start of each lap."""

    def __init__(self, interrupt_at=None):
        self.flown, self.interrupt_at = [], interrupt_at

    def simulate_lap(self, state, reference, s_guess=0.0, lead_in=None):
        index = len(self.flown) + 1
        if index == self.interrupt_at:
            raise KeyboardInterrupt
        self.flown.append((reference, np.array(state)))
        return _trajectory(index)


class _ILC:
    """An updater whose k-th update raises ``errors[k]`` or returns reference ``ref{k+1}``."""

    def __init__(self, errors):
        self.errors, self.schedule, self.calls = errors, None, 0

    def fix_schedule(self, trajectory, lap_time):
        self.schedule = lap_time

    def update(self, trajectory, reference, next_start, **kwargs):
        self.calls += 1
        if self.calls in self.errors:
            raise self.errors[self.calls]
        return SimpleNamespace(reference=f"ref{self.calls + 1}")


@pytest.fixture
def fixed_time_flies_the_stand_in(monkeypatch):
    """FixedTimeSimulator's laps flown by the stand-in simulator it wraps."""
    monkeypatch.setattr(fixed_time_module.FixedTimeSimulator, "simulate_lap",
                        lambda self, state, reference: self.simulator.simulate_lap(state,
                                                                                   reference))


def test_run_laps_flies_on_after_a_path_speed_error_and_stops_after_others():
    sim = _Simulator()
    result = run_laps(sim, _ILC({2: PathSpeedError("ds/dt <= 0")}), "ref1", X0, 4)
    assert result.completed and result.n_laps == 4
    assert [r for r, _ in sim.flown] == ["ref1", "ref2", "ref2", "ref4"]
    assert result.laps[1].update is None and isinstance(result.laps[1].next_start, LapStart)
    sim = _Simulator()
    error = FlexILCError("infeasible")
    result = run_laps(sim, _ILC({2: error}), "ref1", X0, 4)
    assert result.error is error and result.n_laps == 2 and len(sim.flown) == 2
    assert result.laps[-1].next_start is None and result.laps[-1].update_error is error


def test_run_laps_continuous_starts_each_lap_where_the_last_ended():
    sim = _Simulator()
    result = run_laps(sim, _ILC({}), "ref1", X0, 3, "continuous")
    assert result.completed
    np.testing.assert_array_equal(sim.flown[1][1], _trajectory(1).state[-1])
    start = result.laps[0].next_start
    assert start.s_guess == pytest.approx(0.2) and start.lead_in is not None


def test_fixed_time_stops_at_a_failed_lap_one_update_even_keeping_the_feedforward(
        fixed_time_flies_the_stand_in):
    sim = _Simulator()
    error = FlexILCError("lap 1")
    result = run_fixed_time_laps(sim, _ILC({1: error}), "ref1", X0, 4,
                                 on_update_error="keep_feedforward")
    assert result.error is error and result.n_laps == 1 and len(sim.flown) == 1
    np.testing.assert_array_equal(result.laps[0].next_start.state, X0)  # recorded, kept
    # from lap 2 on, 'keep_feedforward' flies on with the same reference; a PathSpeedError
    # is no exception to 'stop' here
    sim = _Simulator()
    result = run_fixed_time_laps(sim, _ILC({2: FlexILCError("lap 2")}), "ref1", X0, 4,
                                 on_update_error="keep_feedforward")
    assert result.completed and [r for r, _ in sim.flown] == ["ref1", "ref2", "ref2", "ref4"]
    sim = _Simulator()
    result = run_fixed_time_laps(sim, _ILC({2: PathSpeedError("ds/dt")}), "ref1", X0, 4)
    assert isinstance(result.error, PathSpeedError) and len(sim.flown) == 2
    assert result.laps[-1].next_start is None


def test_ctrl_c_while_flying_keeps_the_laps_flown(fixed_time_flies_the_stand_in):
    for run in (run_laps, run_fixed_time_laps):
        sim = _Simulator(interrupt_at=3)
        result = run(sim, _ILC({}), "ref1", X0, 5)
        assert result.interrupted and result.n_laps == 2 and len(result.laps) == 2

