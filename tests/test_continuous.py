"""Continuous operation under the turn-rate cap (issue 10): the lap's end valued as the next
lap's start, the trust region judged from the lap the start alone predicts, the node rows
held on the whole prediction (the start's transient included), and a lap whose path speed
is not positive no longer ending a run."""

from __future__ import annotations

import csv
import math
from dataclasses import replace

import numpy as np
import pytest

from flexilc.cases.awe import AWEParameters, build_awe_case, lap_metrics
from flexilc.config import load_config
from flexilc.core import (
    ConfigurationError,
    EconomicLP,
    EconomicProblem,
    FeedbackOnly,
    Feedforward,
    FilteredILC,
    ILCSettings,
    LinearObjective,
    NodeConstraint,
    PathSpeedError,
    run_laps,
)
from flexilc.core.ilc import end_state_weight
from flexilc.core.lifting import propagate

# the turn-rate cap of 2 rad/s within the 5 m corridor, maximising EAR (the setting)
CAPPED = dict(objective="ear", corridor_m=5.0, turn_rate_max_rad_s=2.0, du_lim_deg=4.0)


def test_end_state_weight_is_the_start_sensitivity_of_the_objective(rng):
    # independent: the objective of the free response, sum_q w_q . z_q with z from the
    # forward sweep, differentiated by central differences (exact for a linear map: the
    # error is round-off, ~1e-13 of the value)
    N, n, m = 12, 4, 1
    Ad = np.eye(n) + 0.3 * rng.standard_normal((N, n, n))
    Bd = rng.standard_normal((N, n, m))
    wx = rng.standard_normal((N + 1, n))

    def objective(dx0):
        return float(np.sum(wx * propagate(Ad, Bd, np.zeros((N, m)), dx0)))

    h = 1e-3
    fd = np.array([(objective(h * e) - objective(-h * e)) / (2 * h) for e in np.eye(n)])
    lam = end_state_weight(Ad, Bd, wx)
    assert lam.shape == (n,)
    np.testing.assert_allclose(lam, fd, rtol=1e-9, atol=1e-9 * np.abs(fd).max())


def test_bad_end_state_value_is_named():
    with pytest.raises(ConfigurationError, match="end_state_value"):
        ILCSettings(end_state_value="periodic")
    with pytest.raises(ConfigurationError, match=r"ilc\.end_state_value"):
        load_config(None, ["ilc.end_state_value=periodic"])
    config = load_config(None, ["ilc.end_state_value=next_lap"])
    assert config.ilc.end_state_value == "next_lap"
    assert 'end_state_value = "next_lap"' in config.to_toml()
    assert load_config(None, []).ilc.end_state_value == "none"  # the paper


@pytest.mark.parametrize("value", ["none", "next_lap"])
def test_start_effect_is_what_the_lp_predicts_without_an_input_change(value):
    # with the input change held at ~0 (du limit 1e-7 deg) the LP's predicted change is the
    # start deviation's free response alone, propagated forward inside the LP; start_effect
    # is the same number from the adjoint sweep (lambda . dx_0, plus lambda . z_N with the
    # end valued). A 3 deg heading offset and 0.2 m off the lap's start: a change of ~1e-2;
    # boxes of 5 m and a heading window of 60 deg that the offset alone does not leave
    params = AWEParameters(objective="ear", du_lim_deg=1e-7, tol_x_m=5.0, tol_y_m=5.0,
                           final_heading_tol_deg=60.0)
    case = build_awe_case(params)
    ilc = case.ilc
    ilc.settings = replace(ilc.settings, end_state_value=value)
    lap = case.simulator.simulate_lap(case.initial_state, case.initial_reference)
    start = lap.state[-1] + np.array([0.2, 0.0, 0.0, math.radians(3.0)])
    update = ilc.update(lap, case.initial_reference, start, end_starts_next=True)
    assert abs(update.start_effect) > 1e-3
    total = update.predicted_objective + update.end_value
    assert total - update.nominal_objective == pytest.approx(update.start_effect, rel=1e-5)
    if value == "none":
        assert update.end_value == 0.0 and update.end_weight is None
    else:
        assert update.end_weight is not None
        assert update.end_value == pytest.approx(update.end_weight @ update.lp.dx[-1])
    # discrete operation (the end does not start the next lap): nothing of this
    plain = ilc.update(lap, case.initial_reference, start)
    assert plain.start_effect == 0.0 and plain.end_value == 0.0 and plain.end_weight is None


def test_the_valued_end_climbs_towards_the_periodic_optimum():
    # The independent periodic optimum (flexilc optimum --mode continuous, CasADi/IPOPT, cap
    # 2 rad/s, corridor 5 m): EAR 16.03 with the heading at the crossing 19.4 deg above the
    # nominal tangent. Measured (fixed 4 deg step, 6 laps): without the end's value the
    # updates drive the end heading towards the window's other edge (-19.1 deg at lap 6,
    # -24 by lap 8) and EAR 15.321 at lap 6; with it +20.3 deg and 15.448
    rows = {}
    for value in ("none", "next_lap"):
        case, result = _continuous_with(value)
        assert result.error is None, result.error
        rows[value] = [lap_metrics(case, lap) for lap in result.laps]
    none, valued = rows["none"], rows["next_lap"]
    assert none[-1].final_heading_error_deg < -10.0
    assert valued[-1].final_heading_error_deg > 10.0  # the optimum's side: +19.4 deg
    assert valued[-1].ear > none[-1].ear + 0.08
    assert all(r.waypoints_inside == 4 for r in none + valued)


def _continuous_with(value, laps=6, **extra):
    case = build_awe_case(AWEParameters(**{**CAPPED, **extra}))
    case.ilc.settings = replace(case.ilc.settings, end_state_value=value)
    return case, run_laps(case.simulator, case.ilc, case.initial_reference,
                          case.initial_state, laps, "continuous")


# -- the node rows on the whole prediction, the start's transient included ----------------

N, n, m = 40, 4, 1
FEAS = 1e-6  # HiGHS's primal feasibility tolerance 1e-7, with room for propagate's rounding


def _lag_plant():
    """x_3 follows u as a first-order lag (a heading), x_2 rises with u - x_3: the objective
    pushes u away from x_3, so a cap on |u - x_3| binds (as tests/test_flown_rows.py)."""
    Ad = np.tile(np.diag([1.0, 1.0, 0.99, 0.6]), (N, 1, 1))
    Bd = np.zeros((N, n, m))
    Bd[:, 3, 0], Ad[:, 2, 3], Bd[:, 2, 0] = 0.4, -0.2, 0.2
    return Ad, Bd


def _rate_lp(cap=0.08):
    row = NodeConstraint([0, 0, 0, -1.0], [1.0], -cap, cap, name="rate", input_at="flown")
    problem = EconomicProblem(LinearObjective(np.array([0, 0, 1.0, 0]), [0.0]), [row],
                              du_limit=0.2)
    return EconomicLP(problem, N, n, m, feedforward_interpolation="linear")


@pytest.mark.parametrize("method", ["sparse", "full"])
def test_rows_hold_on_the_prediction_with_the_start_transient(rng, method):
    # A start heading 0.1 below the lap's: rows widened by its free response z_3 = 0.6^q
    # (-0.1) let the prediction sit up to 0.048 over the cap (0.128 at step 1's middle: the
    # objective pushes u - x_3 up, on the side the transient opens). Every row
    # after node 0 can be kept by du (limit 0.2), so every row holds on x^k + dx, the
    # transient included, checked with the feedforward lookup itself
    Ad, Bd = _lag_plant()
    u = (0.3 * np.sin(np.linspace(0, 2 * np.pi, N, endpoint=False) + np.pi / N)
         + 0.01 * rng.standard_normal(N))[:, None]
    x = propagate(Ad, Bd, u, np.array([0.0, 0.0, 0.0, -0.05]))
    cap = 0.08
    lp = _rate_lp(cap)
    dx0 = np.array([0.0, 0.0, 0.0, -0.1])
    r = lp.solve(Ad, Bd, x, u, dx0, method)
    assert r.success and lp.widened_start_rows == 0
    xp, up = x + propagate(Ad, Bd, r.du, dx0), u + r.du
    ff = Feedforward(up, 0.5 / N, 1.0 / N, "linear")
    s_nodes, s_mid = np.arange(N + 1) / N, (np.arange(N) + 0.5) / N
    nodes = ff(s_nodes)[:, 0] - xp[:, 3]
    mids = ff(s_mid)[:, 0] - np.interp(s_mid, s_nodes, xp[:, 3])
    assert np.abs(nodes[1:]).max() <= cap + FEAS and np.abs(mids).max() <= cap + FEAS
    # binds where the transient opened it: the widened rows let step 1's middle fly 0.128
    assert mids[1] > cap - 1e-6
    # a start 2.0 below: z_3 = -1.2 at node 1, beyond what du (0.2) can take up: the rows
    # are widened by the transient for this solve, which then succeeds
    r = lp.solve(Ad, Bd, x, u, np.array([0.0, 0.0, 0.0, -2.0]), method)
    assert r.success and lp.widened_start_rows == 1


# -- a lap that does not move forward along its path ---------------------------------------

class _BackwardsOnce:
    """The case's simulator, but lap ``bad`` is recorded with the heading reversed over
    0.43 < s < 0.45: the kite moves backwards along its path there (ds/dt < 0), as the
    continuous EAR run under the cap recorded at s = 0.44 on lap 63 (docs/constraints.md)."""

    def __init__(self, simulator, bad):
        self.simulator, self.bad, self.count = simulator, bad, 0

    def simulate_lap(self, *args, **kwargs):
        lap = self.simulator.simulate_lap(*args, **kwargs)
        self.count += 1
        if self.count != self.bad:
            return lap
        state = lap.state.copy()
        stretch = (lap.path_position > 0.43) & (lap.path_position < 0.45)
        state[stretch, 3] += math.pi
        return replace(lap, state=state)


@pytest.mark.parametrize("objective", ["ear", "speed_sum"])
def test_a_lap_with_non_positive_path_speed_does_not_end_the_run(objective):
    # before (seen): with 'ear' the objective's linearisation refused the lap (ds/dt =
    # -0.059 at s = 0.4350) and the run stopped after lap 3; with 'speed_sum' the update
    # built its LP on a path-domain model divided by that negative ds/dt, infeasible (turn
    # rate rows 13 rad/s out of reach), and the run stopped too. Now the update fails
    # cleanly, naming where, and the next lap flies the same reference (on_update_error
    # 'stop' or not)
    case = build_awe_case(AWEParameters(**{**CAPPED, "objective": objective}))
    simulator = _BackwardsOnce(case.simulator, bad=3)
    result = run_laps(simulator, case.ilc, case.initial_reference, case.initial_state, 6,
                      "continuous")
    assert result.error is None, result.error
    assert [lap.index for lap in result.laps] == [1, 2, 3, 4, 5, 6]
    bad = result.laps[2]
    assert bad.update is None and isinstance(bad.update_error, PathSpeedError)
    assert 0.43 < bad.update_error.s < 0.45 and bad.update_error.sigma <= 0
    assert "ds/dt" in str(bad.update_error) and "s=0.4" in str(bad.update_error)
    assert result.laps[3].reference is bad.reference  # flown again
    assert all(lap.update is not None for lap in result.laps[3:])  # learning goes on
    assert lap_metrics(case, result.laps[-1]).waypoints_inside == 4


def test_every_updater_takes_the_continuous_flag():
    # run_laps tells the update that the lap's end starts the next lap; the baseline and
    # the lap filter take the flag too (the filter passes it on): compare's feedback-only
    # rows stopped with a TypeError on lap 1 before
    case = build_awe_case(AWEParameters(**CAPPED))
    result = run_laps(case.simulator, FeedbackOnly(case.ilc), case.initial_reference,
                      case.initial_state, 2, "continuous")
    assert result.error is None and len(result.laps) == 2
    seen = []
    inner = case.ilc.update

    def spy(*args, **kwargs):
        seen.append(args[3] if len(args) > 3 else kwargs.get("end_starts_next"))
        return inner(*args, **kwargs)

    case.ilc.update = spy
    result = run_laps(case.simulator, FilteredILC(case.ilc, 2.0), case.initial_reference,
                      case.initial_state, 2, "continuous")
    assert result.error is None and seen == [True, True]


def test_a_resumed_run_goes_on_with_the_end_valued(tmp_path):
    # the checkpoint keeps what the step rule measures the next lap against (the start's
    # free response and the end's value) and the last lambda: 3 laps + 3 resumed are the 6
    # laps of a run that never stopped (every laps.csv number but update_ms; before, the
    # resumed lap 4 measured its step ratio against the update's own objective alone)
    from flexilc.cli import main

    sets = ["--set", "ilc.objective=ear", "--set", "ilc.step_rule=trust_region",
            "--set", "ilc.end_state_value=next_lap", "--set", "constraints.corridor_m=5",
            "--set", "constraints.turn_rate_max_rad_s=2", "--mode", "continuous", "--quiet"]
    whole, part = tmp_path / "whole", tmp_path / "part"
    assert main(["run", "--laps", "6", "--out", str(whole), *sets]) == 0
    assert main(["run", "--laps", "3", "--out", str(part), *sets]) == 0
    assert main(["run", "--resume", str(part), "--laps", "6", "--quiet"]) == 0

    def rows(folder):
        with open(folder / "laps.csv", newline="") as f:
            return list(csv.DictReader(f))

    # every number but update_ms, to the last digit: the checkpoint keeps HiGHS's basis too
    for resumed, never in zip(rows(part), rows(whole), strict=True):
        assert {k: v for k, v in resumed.items() if k != "update_ms"} == {
            k: v for k, v in never.items() if k != "update_ms"}, never["lap"]
