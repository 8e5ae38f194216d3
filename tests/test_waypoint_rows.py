"""Waypoint rows at the lap's closest pass (``ilc.waypoint_rows = "closest_pass"``,
``EconomicLP.solve(row_shift=)``, ``EconomicLP.closest_pass_shift``; docs/robustness.md,
"What the LP sees of the better lap")."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_allclose

from flexilc.cases.awe import AWEParameters, build_awe_case
from flexilc.config import config_from_dict
from flexilc.core import (
    ConfigurationError,
    EconomicLP,
    EconomicProblem,
    ILCSettings,
    LinearObjective,
    terminal_window,
    waypoint_box,
)
from flexilc.core.lifting import propagate
from flexilc.runner import build_run

N, n, m = 20, 3, 1


def _problem(penalty: float = 0.0) -> EconomicProblem:
    # maximise x0 everywhere: the box's upper x0 bound binds at the row
    box = waypoint_box(0.5, [0.0, 0.0], [0.05, 0.2], (0, 1))
    window = terminal_window(2, -1.0, 1.0)
    return EconomicProblem(LinearObjective([1.0, 0.0, 0.0]), [box, window], du_limit=0.1,
                           region_slack_penalty=penalty)


def _lap(rng):
    Ad = 0.97 * np.eye(n) + 0.02 * rng.standard_normal((N, n, n))
    Bd = 0.1 + 0.05 * rng.standard_normal((N, n, m))
    x = 0.01 * rng.standard_normal((N + 1, n))
    x[:, 0] += np.linspace(-0.3, 0.3, N + 1)  # the lap crosses the box along x0
    return Ad, Bd, x, np.zeros((N, m))


@pytest.mark.parametrize("shift", [0.3, -0.4, 1.0])
@pytest.mark.parametrize("method", ["adjoint", "full"])
def test_region_rows_hold_between_nodes(rng, shift, method):
    Ad, Bd, x, u = _lap(rng)
    lp = EconomicLP(_problem(), N, n, m)
    q = N // 2
    a, b, w = (q, q + 1, shift) if shift >= 0 else (q - 1, q, 1 + shift)
    row_shift = np.array([shift, shift, 0.0])
    result = lp.solve(Ad, Bd, x, u, method=method, row_shift=row_shift)
    assert result.success
    # the state between the nodes, from the step by eq. (15) (independent of the LP)
    y = x + propagate(Ad, Bd, np.asarray(result.du).reshape(N, m), np.zeros(n))
    between = (1 - w) * y[a, :2] + w * y[b, :2]
    assert_allclose(result.row_values[:2], between, atol=1e-9)
    assert between[0] == pytest.approx(0.05, abs=1e-8)  # the row binds there ...
    assert np.all(np.abs(between) <= np.array([0.05, 0.2]) + 1e-9)
    assert abs(y[q, 0] - 0.05) > 1e-3  # ... not at the node
    assert result.row_values[2] == pytest.approx(y[N, 2], abs=1e-9)  # the window stays


def test_zero_shift_is_the_node_row(rng):
    Ad, Bd, x, u = _lap(rng)
    lp = EconomicLP(_problem(100.0), N, n, m)
    plain = lp.solve(Ad, Bd, x, u)
    shifted = lp.solve(Ad, Bd, x, u, row_shift=np.array([0.5, 0.5, 0.0]))
    zero = lp.solve(Ad, Bd, x, u, row_shift=np.zeros(3))
    again = lp.solve(Ad, Bd, x, u)  # no shift left over from an earlier solve
    assert np.array_equal(plain.du, zero.du) and np.array_equal(plain.du, again.du)
    assert not np.allclose(plain.du, shifted.du)


def test_closest_pass_shift():
    lp = EconomicLP(_problem(), N, n, m)
    x = np.zeros((N + 1, n))
    h = 0.07  # the lap moves 0.07 along x0 a node and passes the box's centre at 0.3 h
    x[:, 0] = h * (np.arange(N + 1) - N // 2 - 0.3)
    x[:, 1] = 0.01 * (np.arange(N + 1) - N // 2)  # obliquely: the scaled norm decides
    x[:, 2] = 5.0
    p, e = x[N // 2, :2] / [0.05, 0.2], (x[N // 2 + 1, :2] - x[N // 2, :2]) / [0.05, 0.2]
    expected = -(p @ e) / (e @ e)
    shift = lp.closest_pass_shift(x, (0, 1))
    assert_allclose(shift, [expected, expected, 0.0], atol=1e-12)  # the heading row stays
    assert 0.0 < expected < 1.0
    x[:, 0] = h * (np.arange(N + 1) - N // 2 + 3.0)  # the centre 3 nodes before: clipped
    assert_allclose(lp.closest_pass_shift(x, (0, 1))[:2], [-1.0, -1.0])


def test_row_shift_refused():
    lp = EconomicLP(_problem(), N, n, m)
    Ad, Bd, x, u = _lap(np.random.default_rng(1))
    with pytest.raises(ConfigurationError, match=r"row_shift must have shape \(3,\) with "
                                                 r"values in \[-1, 1\]"):
        lp.solve(Ad, Bd, x, u, row_shift=np.array([1.5, 0.0, 0.0]))
    with pytest.raises(ConfigurationError, match="needs the condensed LP"):
        lp.solve(Ad, Bd, x, u, method="sparse", row_shift=np.array([0.5, 0.5, 0.0]))


def test_waypoint_rows_key_and_awe_update():
    assert ILCSettings().waypoint_rows == "node"
    config = config_from_dict({"ilc": {"waypoint_rows": "closest_pass"}})
    assert config.ilc.waypoint_rows == "closest_pass"
    with pytest.raises(ConfigurationError, match="ilc.waypoint_rows: waypoint_rows must be "
                                                 "one of"):
        config_from_dict({"ilc": {"waypoint_rows": "nearest"}})
    with pytest.raises(ConfigurationError, match="needs the condensed LP: lp_method"):
        ILCSettings(waypoint_rows="closest_pass", lp_method="sparse")
    with pytest.raises(ConfigurationError, match="without node rows"):
        build_run(config_from_dict({"ilc": {"waypoint_rows": "closest_pass"},
                                    "constraints": {"turn_rate_max_rad_s": 2.0}}))
    # the second AWE update: the box rows at the lap's closest pass (lap 2 passes two boxes
    # a little before their nodes), the heading window at its node, and the rows hold there
    case = build_awe_case(AWEParameters(), settings=config.ilc)
    reference = case.initial_reference
    for _ in range(2):
        lap = case.simulator.simulate_lap(case.initial_state, reference)
        update = case.ilc.update(lap, reference)
        reference = update.reference
    lp, x = case.ilc.lp, update.state_nominal
    shift = lp.closest_pass_shift(x, case.plant.position_indices)
    assert len(shift) == 9 and shift[8] == 0.0 and np.abs(shift[:8]).max() > 1e-4
    a, b, w = lp._row_nodes(shift)
    y = x + update.lp.dx  # dx recomputed from du by eq. (15)
    states = lp._row_state
    values = (1 - w) * y[a, states] + w * y[b, states]
    assert_allclose(update.lp.row_values, values, atol=1e-9)
    assert np.all(values <= lp._row_upper + 1e-7) and np.all(values >= lp._row_lower - 1e-7)

