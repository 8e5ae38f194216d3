"""The step rule (core/step_rule.py, docs/learning.md) and the fold recovery of the update.

The trust region scales the input-change limit by ``1 / (2 (1 - rho))`` (rho the objective's
improvement flown over the one predicted), and by ``sqrt(tol / error)`` when the lap's
positions miss the prediction by more than ``tol``, each change clipped to [shrink, grow]
and the limit to [scale_min, scale_max]. The arithmetic is checked on synthetic ratios
against the formulas written out here; the AWE runs against the run's own laps (the ratio
recomputed from the updates' objectives, the boxes from the laps flown).
"""

from __future__ import annotations

import json
import math
import subprocess
import sys

import numpy as np
import pytest
from numpy.testing import assert_allclose

from flexilc.cases.awe import AWEParameters, build_awe_case, lap_metrics, trust_region
from flexilc.cli import main
from flexilc.config import config_from_dict
from flexilc.core import (
    ConfigurationError,
    EconomicLP,
    EconomicProblem,
    FlexibleTimeILC,
    FlexILCError,
    TrustRegion,
    improvement_ratio,
    run_laps,
)
from flexilc.core.step_rule import StepController

FLEXILC = [sys.executable, "-m", "flexilc"]


# -- the arithmetic --------------------------------------------------------------------------

def test_improvement_ratio_for_both_senses_and_without_a_prediction():
    assert improvement_ratio(10.0, 12.0, 11.0) == pytest.approx(0.5)
    assert improvement_ratio(10.0, 12.0, 9.0) == pytest.approx(-0.5)  # the lap lost
    assert improvement_ratio(10.0, 8.0, 9.5, "minimize") == pytest.approx(0.25)
    assert improvement_ratio(10.0, 8.0, 10.5, "minimize") == pytest.approx(-0.25)
    assert math.isnan(improvement_ratio(10.0, 10.0, 11.0))  # nothing predicted
    assert math.isnan(improvement_ratio(10.0, 10.0 + 1e-12, 11.0))  # round-off only
    assert math.isnan(improvement_ratio(10.0, 9.0, 11.0))  # a predicted loss: no ratio
    assert math.isnan(improvement_ratio(10.0, math.nan, 11.0))


@pytest.mark.parametrize("ratio, factor", [
    (0.5, 1.0),            # at the best step of the quadratic model: keep
    (0.75, 2.0),           # 1 / (2 * 0.25)
    (0.6, 1.25),           # 1 / (2 * 0.4)
    (0.0, 0.5),
    (-0.5, 1 / 3),
    (-1.0, 0.25),          # 1 / 4: at the shrink bound
    (-3.0, 0.25),          # 1 / 8, clipped to shrink
    (0.9, 2.0),            # 5, clipped to grow
    (1.2, 2.0),            # the model under-predicted: grow
    (math.nan, 1.0),       # no ratio, no position test: keep
])
def test_factor_follows_the_quadratic_model_clipped(ratio, factor):
    rule = TrustRegion(grow=2.0, shrink=0.25)
    assert rule.factor(ratio, math.nan) == pytest.approx(factor, rel=1e-12)


def test_position_error_shrinks_by_the_square_root():
    rule = TrustRegion(grow=2.0, shrink=0.25, position_tolerance=0.05)
    assert rule.factor(0.75, 0.04) == pytest.approx(2.0)  # within the tolerance
    assert rule.factor(0.75, 0.2) == pytest.approx(math.sqrt(0.05 / 0.2))  # 0.5
    assert rule.factor(0.4, 0.08) == pytest.approx(min(1 / 1.2, math.sqrt(0.05 / 0.08)))
    assert rule.factor(math.nan, 0.2) == pytest.approx(0.5)  # no ratio: position alone
    assert rule.factor(0.75, 100.0) == pytest.approx(0.25)  # clipped to shrink


def test_next_scale_stays_within_its_bounds():
    rule = TrustRegion(scale_min=0.5, scale_max=4.0, grow=2.0, shrink=0.25)
    assert rule.next_scale(1.0, 0.75, math.nan) == pytest.approx(2.0)
    assert rule.next_scale(3.0, 0.75, math.nan) == pytest.approx(4.0)  # not 6
    assert rule.next_scale(1.0, -1.0, math.nan) == pytest.approx(0.5)  # not 0.25
    scale = 1.0
    for _ in range(10):  # a model that holds grows the limit to its cap and keeps it there
        scale = rule.next_scale(scale, 1.0, 0.0)
    assert scale == 4.0


def test_controller_measures_each_lap_against_the_last_prediction():
    rule = TrustRegion(scale_min=0.25, grow=2.0, shrink=0.25, position_tolerance=0.1)
    step = StepController(rule, "maximize", (0, 1))
    x = np.zeros((5, 3))
    first = step.decide(10.0, x)
    assert first.scale == 1.0 and math.isnan(first.ratio) and math.isnan(first.position_error)
    predicted = x.copy()
    predicted[2, :2] = [0.03, 0.04]  # 0.05 away from where the lap will be
    step.record(10.0, 12.0, predicted)
    second = step.decide(11.5, x)  # rho = 0.75, error 0.05 < 0.1: double
    assert second.ratio == pytest.approx(0.75) and second.position_error == pytest.approx(0.05)
    assert second.scale == pytest.approx(2.0)
    step.record(11.5, 12.5, x)
    third = step.decide(11.0, x + [3.2, 0.0, 0.0])  # lost, 3.2 off: sqrt(1/32), clipped 0.25
    assert third.ratio == pytest.approx(-0.5) and third.scale == pytest.approx(0.5)
    step.record(11.0, 11.0, None)  # a failed update: nothing to measure the next lap by
    fourth = step.decide(12.0, x)
    assert math.isnan(fourth.ratio) and fourth.scale == pytest.approx(0.5)
    fixed = StepController(None, "maximize", (0, 1))  # the paper's rule: measured, not used
    fixed.record(10.0, 12.0, x)
    assert fixed.decide(11.0, x).ratio == pytest.approx(0.5) and fixed.scale == 1.0


@pytest.mark.parametrize("kwargs, match", [
    (dict(scale_min=0.0), "scale_min must be a positive"),
    (dict(scale_max=math.inf), "scale_max must be a positive finite"),
    (dict(scale_initial=math.nan), "scale_initial"),
    (dict(scale_min=2.0), "scale_min <= scale_initial <= scale_max"),
    (dict(scale_max=0.5), "scale_min <= scale_initial <= scale_max"),
    (dict(grow=1.0), "grow must be above 1"),
    (dict(shrink=1.0), "shrink must be in"),
    (dict(shrink=-0.5), "shrink must be a positive"),
    (dict(position_tolerance=0.0), "position_tolerance must be positive"),
    (dict(position_tolerance=math.nan), "position_tolerance"),
])
def test_bad_trust_region_values_are_named(kwargs, match):
    with pytest.raises(ConfigurationError, match=match):
        TrustRegion(**kwargs)


def test_the_updater_refuses_a_step_rule_it_cannot_scale():
    case = build_awe_case()
    with pytest.raises(ConfigurationError, match="step_rule must be a TrustRegion"):
        FlexibleTimeILC(case.plant, case.ilc.problem, case.ilc.settings, step_rule="trust")
    unbounded = EconomicProblem(case.ilc.problem.objective, case.ilc.problem.constraints)
    with pytest.raises(ConfigurationError, match="du_limit: it must be finite"):
        FlexibleTimeILC(case.plant, unbounded, case.ilc.settings, step_rule=TrustRegion())


def test_lp_du_limit_override_is_the_problem_with_that_limit():
    """``EconomicLP.solve(du_limit=...)`` against an LP built with that limit."""
    case = build_awe_case()
    lap = case.simulator.simulate_lap(case.initial_state, case.initial_reference)
    update = case.ilc.update(lap, case.initial_reference, case.initial_state)
    problem = case.ilc.problem
    N, n, m = case.ilc.settings.n_steps, 4, 1
    wider = EconomicProblem(problem.objective, problem.constraints, du_limit=math.radians(3))
    s = update.s_nodes
    # the model of the lap, rebuilt as the update does (midpoint linearisation)
    from flexilc.core import path_jacobians, zoh_discretize
    from flexilc.core.lap import reparameterize
    s_mid = (np.arange(N) + 0.5) / N
    x_mid = reparameterize(lap.path_position, lap.state, s_mid)
    A, B = path_jacobians(case.plant, case.initial_reference.path, x_mid,
                          update.input_nominal, s_mid)
    Ad, Bd = zoh_discretize(A, B, 1.0 / N)
    direct = EconomicLP(wider, N, n, m).solve(Ad, Bd, update.state_nominal,
                                              update.input_nominal)
    override = EconomicLP(problem, N, n, m).solve(Ad, Bd, update.state_nominal,
                                                  update.input_nominal,
                                                  du_limit=math.radians(3))
    assert direct.success and override.success and len(s) == N + 1
    assert_allclose(override.du, direct.du, rtol=0, atol=1e-12)
    assert np.abs(override.du).max() == pytest.approx(math.radians(3), rel=1e-9)
    with pytest.raises(ConfigurationError, match="du_limit must be non-negative"):
        EconomicLP(problem, N, n, m).solve(Ad, Bd, update.state_nominal, update.input_nominal,
                                           du_limit=-1.0)
    with pytest.raises(ConfigurationError, match="du_limit must be non-negative"):
        EconomicLP(problem, N, n, m).solve(Ad, Bd, update.state_nominal, update.input_nominal,
                                           du_limit=math.nan)


# -- the AWE case ----------------------------------------------------------------------------

def _run(laps, **params):
    case = build_awe_case(AWEParameters(**params))
    result = run_laps(case.simulator, case.ilc, case.initial_reference, case.initial_state,
                      laps)
    assert result.error is None, result.error
    return case, result, [lap_metrics(case, lap) for lap in result.laps]


def test_trust_region_grows_the_limit_while_the_model_holds():
    # measured: du 1, 2, 4, 8 deg (rho 1.01, 1.00, 0.98 after laps 2-4), EAR 14.14 at lap 4
    # against 13.51 with the fixed 1 deg
    case, result, rows = _run(4, step_rule="trust_region")
    assert [round(r.du_limit_deg, 9) for r in rows] == [1.0, 2.0, 4.0, 8.0]
    for before, after, row in zip(result.laps, result.laps[1:], rows[1:], strict=False):
        expected = improvement_ratio(before.update.nominal_objective,
                                     before.update.predicted_objective,
                                     after.update.nominal_objective)
        assert row.step_ratio == pytest.approx(expected, rel=1e-12)
        assert row.step_ratio > 0.75
        # the LP uses the limit: its step reaches it
        assert np.abs(after.update.lp.du).max() == pytest.approx(
            math.radians(row.du_limit_deg), rel=1e-9)
    assert all(r.waypoints_inside == 4 for r in rows)
    assert rows[-1].ear > 14.0  # fixed 1 deg: 13.514 at lap 4 (README)


def test_no_saw_tooth_on_a_moderate_run():
    # 30 laps (measured 2026-12-15: EAR 12.953 -> 18.46, 93.7 % of the discrete bound's gain
    # by lap 20; worst lap-to-lap change -0.007 % over 100 laps); the target: no lap loses more than
    # 0.2 % EAR to the lap before, every box kept, every update optimal
    _, result, rows = _run(30, step_rule="trust_region")
    ear = np.array([r.ear for r in rows])
    assert np.all(np.diff(ear) / ear[:-1] > -0.002), np.diff(ear) / ear[:-1]
    assert all(r.waypoints_inside == 4 and r.final_heading_inside for r in rows)
    assert all(r.lp_status == "Optimal" for r in rows)
    assert ear[19] > 18.3  # measured 18.434; fixed 4 deg: 18.263 at lap 20, 1 deg: 15.594
    limits = np.array([r.du_limit_deg for r in rows])
    assert limits.max() > 4.0 and limits[-1] < limits.max()  # grew, then shrank
    assert np.all((limits >= 1.0 - 1e-12) & (limits <= 8.0 + 1e-12))


def test_trust_region_keeps_every_box_with_the_turn_rate_cap_and_corridor():
    # 2 rad/s within 5 m, the EAR objective (examples/configs/turn_rate_corridor.toml with
    # du 1 deg). Measured: the default 8 deg cap keeps every box (worst lap-to-lap EAR change
    # -0.006 %, EAR 14.89 at lap 10); a 16 deg cap broke the s = 0.75 box on lap 6 and lost
    # 0.69 % EAR there, which is why the default cap is 8 deg
    _, result, rows = _run(10, step_rule="trust_region", objective="ear", corridor_m=5.0,
                           turn_rate_max_rad_s=2.0)
    ear = np.array([r.ear for r in rows])
    assert all(r.waypoints_inside == 4 for r in rows)
    assert np.all(np.diff(ear) / ear[:-1] > -0.002), np.diff(ear) / ear[:-1]
    assert max(r.du_limit_deg for r in rows) == pytest.approx(8.0)
    assert all(r.max_turn_rate_rad_s <= 2.0 * 1.1 for r in rows)  # the cap, to 10 %
    assert ear[-1] > 14.8


def test_the_fixed_rule_is_the_paper_and_still_measures_the_ratio():
    _, result, rows = _run(3)
    assert [r.du_limit_deg for r in rows] == [1.0, 1.0, 1.0]
    assert math.isnan(rows[0].step_ratio) and 0.9 < rows[1].step_ratio < 1.1
    assert all(r.parameterization == "previous" and r.fold_halvings == 0 for r in rows)


# -- the fold recovery -----------------------------------------------------------------------

def test_a_fold_halves_the_step_and_an_unrecoverable_fold_fails_the_update(monkeypatch):
    """A synthetic fold: the re-gridding reports one for the first k tries."""
    case = build_awe_case(AWEParameters(du_lim_deg=2.0))
    lap = case.simulator.simulate_lap(case.initial_state, case.initial_reference)
    regrid = case.ilc._to_path_coordinates
    for folds in (1, 2, 4, 99):
        calls = []

        def folding(path, predicted, u_next, folds=folds, calls=calls):
            calls.append(1)
            return None if len(calls) <= folds else regrid(path, predicted, u_next)

        monkeypatch.setattr(case.ilc, "_to_path_coordinates", folding)
        if folds > 4:
            # folded at every limit down to 2/16 deg: the update fails, naming the fold (a
            # raw-prediction fallback flew a lap 50 m off its path under disturbances)
            # (the limit in the inputs' own units: 2/16 deg is 0.002182 rad; a user review's
            # car, with a speed input, read "5.73, 0.573 deg" for limits of 0.1 m/s, 0.01 rad)
            message = r"folds back .*down to du_limit = \[0\.002182\] in the inputs"
            with pytest.raises(FlexILCError, match=message):
                case.ilc.update(lap, case.initial_reference, case.initial_state)
            assert len(calls) == 5
            continue
        update = case.ilc.update(lap, case.initial_reference, case.initial_state)
        assert update.fold_halvings == folds and update.parameterization == "previous"
        assert update.lp.success
        limit = math.radians(2.0) * 0.5 ** folds
        assert_allclose(update.du_limit, [limit], rtol=1e-12)
        assert np.abs(update.lp.du).max() <= limit * (1 + 1e-9)


def test_a_forced_fold_no_longer_ends_a_run(tmp_path):
    # du 4 deg over 70 laps folded at lap 59 and ended the run (issue 10). With the re-grid
    # that keeps the LP's inputs (branch regrid) laps 45, 47, 50 (3 halvings), 51 and 53
    # halve their step and all 54 laps are flown, each box kept (lap 55 then runs backwards
    # along its path at s = 0.76 and its updates fail: docs/own_plant.md). Without the
    # grid's respacing: the fold is what this test needs (docs/long_runs.md)
    out = tmp_path / "run"
    done = subprocess.run(FLEXILC + ["run", "--set", "ilc.du_lim_deg=4", "--set",
                                     "ilc.path_respacing_ratio=0", "--laps", "54",
                                     "--out", str(out), "--quiet"], capture_output=True,
                          text=True)
    assert done.returncode == 0, done.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["stopped_reason"] == "completed" and summary["laps"] == 54
    assert summary["all_waypoints_inside"]
    header, *lines = (out / "laps.csv").read_text().splitlines()
    columns = header.split(",")
    # appended together, in this order (columns appended later follow them)
    first = columns.index("du_limit_deg")
    assert columns[first:first + 4] == ["du_limit_deg", "step_ratio", "parameterization",
                                        "fold_halvings"]
    rows = [dict(zip(columns, line.split(","), strict=True)) for line in lines]
    folded = [r for r in rows if r["fold_halvings"] != "0"]
    assert folded, "no fold: the test no longer forces one"
    for r in folded:
        assert float(r["du_limit_deg"]) == pytest.approx(4.0 * 0.5 ** int(r["fold_halvings"]))
    assert all(r["lp_status"] == "Optimal" for r in rows)


# -- configuration and resume ----------------------------------------------------------------

def test_config_keys_build_the_trust_region():
    config = config_from_dict({"ilc": {"step_rule": "trust_region", "du_lim_deg": 2.0,
                                       "step_du_min_deg": 0.5, "step_du_max_deg": 8.0,
                                       "step_grow": 1.5, "step_shrink": 0.5,
                                       "step_position_tol_m": 0.1}})
    rule = trust_region(config.params)
    assert rule == TrustRegion(scale_min=0.25, scale_max=4.0, scale_initial=1.0, grow=1.5,
                               shrink=0.5, position_tolerance=0.1)
    off = config_from_dict({"ilc": {"step_rule": "trust_region", "step_position_tol_m": 0}})
    assert trust_region(off.params).position_tolerance == math.inf
    assert trust_region(config_from_dict({}).params) is None  # 'fixed', the default
    assert build_awe_case(config.params).ilc.step.rule == rule


@pytest.mark.parametrize("key, value, match", [
    ("step_rule", "adaptive", "ilc.step_rule: step_rule must be one of"),
    ("step_du_min_deg", 0.0, "ilc.step_du_min_deg: step_du_min_deg must be a positive"),
    ("step_du_max_deg", -1.0, "ilc.step_du_max_deg"),
    ("step_du_max_deg", 0.5, "ilc.step_du_max_deg: step_du_min_deg <= du_lim_deg <= "),
    ("step_du_min_deg", 2.0, "ilc.step_du_min_deg: step_du_min_deg <= du_lim_deg"),
    ("step_grow", 1.0, "ilc.step_grow: step_grow must be above 1"),
    ("step_shrink", 1.5, "ilc.step_shrink: step_shrink must be in"),
    ("step_shrink", 0.0, "ilc.step_shrink"),
    ("step_position_tol_m", -0.1, "ilc.step_position_tol_m: step_position_tol_m must be a "
                                  "non-negative"),
    ("step_position_tol_m", "far", "ilc.step_position_tol_m must be a number"),
])
def test_bad_step_rule_keys_are_named(key, value, match):
    with pytest.raises(ConfigurationError, match=match):
        config_from_dict({"ilc": {"step_rule": "trust_region", key: value}})


def test_resume_goes_on_with_the_trust_region_where_it_was(tmp_path):
    whole, part = tmp_path / "whole", tmp_path / "part"
    rule = ["--set", 'ilc.step_rule="trust_region"', "--quiet"]
    assert main(["run", "--laps", "7", "--out", str(whole), *rule]) == 0
    assert main(["run", "--laps", "4", "--out", str(part), *rule]) == 0
    assert main(["run", "--resume", str(part), "--laps", "7", "--quiet"]) == 0

    def rows(folder):
        header, *lines = (folder / "laps.csv").read_text().splitlines()
        skip = header.split(",").index("update_ms")  # a wall time
        return [[v for i, v in enumerate(line.split(",")) if i != skip] for line in lines]

    assert rows(part) == rows(whole)
