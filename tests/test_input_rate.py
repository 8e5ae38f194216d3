"""The input-rate rows of the economic LP (issue 9: a rate-limited heading actuator):
``|u_{q+1} - u_q| <= max_rate * dt_q`` on ``u^k + du``, dt_q the lap's time between the step
middles; each LP solution checked against an independent computation of the rows."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_allclose

from flexilc.core import (
    ConfigurationError,
    EconomicLP,
    EconomicProblem,
    InputRateConstraint,
    LinearObjective,
    NodeConstraint,
)

N, n = 40, 4
# HiGHS's primal feasibility tolerance is 1e-7 on rows of O(1) coefficients; the rows are
# checked on u^k + du recomputed here, so 1e-9 above HiGHS's own tolerance is what a
# solution may miss by: 1e-6 absolute leaves room for both
FEAS = 1e-6


def _data(seed=0, m=2):
    rng = np.random.default_rng(seed)
    Ad = 0.98 * np.eye(n) + 0.03 * rng.standard_normal((N, n, n))
    Bd = 0.1 * rng.standard_normal((N, n, m))
    x_nom = rng.standard_normal((N + 1, n))
    # a smooth lap: |diff u^k| <= ~0.03, below the caps' rate * dt (>= 0.045) everywhere
    u_nom = 0.01 * np.cumsum(rng.standard_normal((N, m)), axis=0)
    # uneven step-middle times (a lap that slows and speeds up): dt_q in [0.03, 0.09] s
    t_mid = np.concatenate([[0.02], 0.02 + np.cumsum(rng.uniform(0.03, 0.09, N - 1))])
    return Ad, Bd, x_nom, u_nom, t_mid


def _problem(constraints, m=2, du_limit=0.5):
    # the objective pushes input 0 up and down in alternate steps: without the rate rows
    # the LP takes the whole du_limit with opposite signs, a rate of ~10-30 per second
    wu = np.zeros((N, m))
    wu[:, 0] = np.where(np.arange(N) % 2 == 0, 1.0, -1.0)
    objective = LinearObjective(np.zeros(n), wu)
    return EconomicProblem(objective, constraints=list(constraints), du_limit=du_limit)


def _rates_ok(u_next, t_mid, rate, inputs, u_nom=None):
    """The rows computed independently: max over q, i of |diff u| - its bound, the cap
    rate * dt (or the flown |diff u^k| where that is larger, given u_nom)."""
    d = np.abs(np.diff(u_next[:, list(inputs)], axis=0))
    cap = rate * np.diff(t_mid)[:, None]
    if u_nom is not None:
        cap = np.maximum(cap, np.abs(np.diff(u_nom[:, list(inputs)], axis=0)))
    return float(np.max(d - cap))


@pytest.mark.parametrize("method", ["adjoint", "sparse", "full"])
def test_rate_rows_hold_on_the_solution(method):
    Ad, Bd, x_nom, u_nom, t_mid = _data()
    rate = 1.5
    lp = EconomicLP(_problem([InputRateConstraint(rate, (0,), name="rate")]), N, n, 2)
    free = EconomicLP(_problem([]), N, n, 2)
    res = lp.solve(Ad, Bd, x_nom, u_nom, method=method, step_times=t_mid)
    res_free = free.solve(Ad, Bd, x_nom, u_nom, method="sparse" if method != "full"
                          else "full")
    assert res.success and res_free.success
    # without the rows the rate is far above the cap (the test can fail)
    assert _rates_ok(u_nom + res_free.du, t_mid, rate, (0,)) > 0.5
    assert _rates_ok(u_nom + res.du, t_mid, rate, (0,)) <= FEAS
    # binding somewhere (the objective wants more), and the labels name input and s
    d = np.abs(np.diff((u_nom + res.du)[:, 0])) - rate * np.diff(t_mid)
    assert d.max() > -1e-6
    assert lp.row_names[0] == "rate u0 s=0.0125"
    assert lp.n_node_rows == N - 1


def test_a_lap_faster_than_the_cap_keeps_its_own_rate():
    """A steep ramp of u^k (3x the cap over the whole lap) that |du| <= 0.01 cannot flatten:
    the LP stays feasible, no step pair moves faster than the lap flown there, and the
    steps within the cap keep it."""
    Ad, Bd, x_nom, u_nom, t_mid = _data(2)
    rate = 1.0
    u_nom = u_nom.copy()
    u_nom[:, 0] = 3.0 * rate * (t_mid - t_mid[0])  # a ramp at 3x the cap
    u_nom[N // 2:, 0] = u_nom[N // 2, 0]  # then held: within the cap
    lp = EconomicLP(_problem([InputRateConstraint(rate)], du_limit=0.01), N, n, 2)
    res = lp.solve(Ad, Bd, x_nom, u_nom, method="sparse", step_times=t_mid)
    assert res.success, res.status
    assert _rates_ok(u_nom + res.du, t_mid, rate, (0,), u_nom) <= FEAS
    # without the flown rate the same rows are infeasible: the test can fail
    assert _rates_ok(u_nom + res.du, t_mid, rate, (0,)) > 0.01
    held = np.abs(np.diff((u_nom + res.du)[N // 2:, 0])) - rate * np.diff(t_mid[N // 2:])
    assert held.max() <= FEAS


def test_sparse_and_condensed_agree_with_other_rows():
    """The rate rows next to a flown NodeConstraint (mixed interpolated input rows):
    'sparse' and 'full' (the dense triangle from G) give the same optimum."""
    Ad, Bd, x_nom, u_nom, t_mid = _data(1)
    turn = NodeConstraint((0.0, 0.0, 0.0, -10.0), (10.0, 0.0), -30.0, 30.0, name="turn",
                          input_at="flown")
    rows = [InputRateConstraint(2.0, (0, 1)), turn]
    lp = EconomicLP(_problem(rows), N, n, 2)
    a = lp.solve(Ad, Bd, x_nom, u_nom, method="sparse", step_times=t_mid)
    b = EconomicLP(_problem(rows), N, n, 2).solve(Ad, Bd, x_nom, u_nom, method="full",
                                                  step_times=t_mid)
    assert a.success and b.success
    # optimum to HiGHS's tolerances (a degenerate LP may pick another vertex: compare the
    # objective, then the rows on both)
    assert_allclose(a.objective, b.objective, rtol=1e-7, atol=1e-7)
    for r in (a, b):
        assert _rates_ok(u_nom + r.du, t_mid, 2.0, (0, 1)) <= FEAS


def test_bad_values_are_named():
    for bad in (0.0, -1.0, float("nan"), float("inf"), "fast"):
        with pytest.raises(ConfigurationError, match="max_rate"):
            InputRateConstraint(bad)
    with pytest.raises(ConfigurationError, match="inputs"):
        InputRateConstraint(1.0, ())
    with pytest.raises(ConfigurationError, match="inputs"):
        InputRateConstraint(1.0, (0, 0))
    with pytest.raises(ConfigurationError, match="input 3"):
        EconomicLP(_problem([InputRateConstraint(1.0, (3,))]), N, n, 2)
    Ad, Bd, x_nom, u_nom, t_mid = _data()
    lp = EconomicLP(_problem([InputRateConstraint(1.0)]), N, n, 2)
    with pytest.raises(ConfigurationError, match="step_times"):
        lp.solve(Ad, Bd, x_nom, u_nom)
    with pytest.raises(ConfigurationError, match="non-decreasing"):
        lp.solve(Ad, Bd, x_nom, u_nom, step_times=t_mid[::-1])


def test_config_key_builds_the_row_and_bad_value_named():
    from flexilc.cases.awe import build_awe_case
    from flexilc.config import config_from_dict

    with pytest.raises(ConfigurationError, match="heading_rate_max_deg_s"):
        config_from_dict({"constraints": {"heading_rate_max_deg_s": -120.0}})
    config = config_from_dict({"constraints": {"heading_rate_max_deg_s": 120.0}})
    assert config.params.heading_rate_max_deg_s == 120.0
    case = build_awe_case(config.params)
    rate = [c for c in case.ilc.problem.constraints if isinstance(c, InputRateConstraint)]
    assert len(rate) == 1 and rate[0].inputs == (0,)
    assert_allclose(rate[0].max_rate, np.radians(120.0), rtol=1e-15)
    off = build_awe_case(config_from_dict({}).params)
    assert not any(isinstance(c, InputRateConstraint) for c in off.ilc.problem.constraints)


def test_short_disturbed_run_keeps_the_rate():
    """Under the actuation scenario (rate limit 120 deg/s, saturation 12 deg) with the key
    at 120 deg/s, continuous operation: every lap completes and every update solves."""
    from dataclasses import replace

    from flexilc.config import config_from_dict
    from flexilc.robustness import run_scenario

    config = config_from_dict({"constraints": {"heading_rate_max_deg_s": 120.0},
                               "run": {"on_update_error": "keep_feedforward"},
                               "ilc": {"lap_filter_hz": 5.0, "box_slack_penalty": 100.0}})
    run = run_scenario(replace(config), "actuation", "moderate", 0, 4)
    assert run.row["laps_completed"] == 4, run.row
    assert run.row["stopped_reason"] == "completed", run.row
