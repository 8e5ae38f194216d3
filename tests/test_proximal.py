"""The proximal step (``TrustRegion(shape='proximal')``, ``ilc.step_rule = 'proximal'``) and
the inner iterations on the path-domain model (``ilc.inner_iterations``,
core/inner_iteration.py; docs/learning.md).

The QP is checked against independent solutions: without active rows its step is
``g / h`` clipped to the box (``g`` from a lifted matrix built column by column); with rows,
against scipy's SLSQP on the same problem. The rollout is checked against scipy's
``solve_ivp`` of the path dynamics, the compiled one against the Python one. The inner
iterations' acceptance is checked on a synthetic model whose answers are worked out by hand.
The AWE runs check what the issue asks of a step rule: every box kept, no saw-tooth, the
flown ratio near 1 (the model checked before the lap is flown), determinism.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from numpy.testing import assert_allclose
from scipy.integrate import solve_ivp
from scipy.optimize import minimize

from flexilc.cases.awe import AWEParameters, build_awe_case, lap_metrics, trust_region
from flexilc.config import config_from_dict
from flexilc.core import (
    ConfigurationError,
    EconomicLP,
    EconomicProblem,
    ILCSettings,
    LinearObjective,
    TrustRegion,
    run_laps,
    waypoint_box,
)
from flexilc.core.inner_iteration import path_rollout
from flexilc.core.path_dynamics import path_dynamics
from flexilc.core.step_rule import StepController, proximal_reference_weight
from flexilc.runner import build_run

N, n, m = 30, 3, 1


def _model(rng):
    Ad = 0.97 * np.eye(n) + 0.03 * rng.standard_normal((N, n, n))
    Bd = 0.1 * rng.standard_normal((N, n, m))
    return Ad, Bd


def _lifted(Ad, Bd):
    """G (rows (q, state) for q = 0..N) by stepping eq. (15) with unit inputs."""
    cols = []
    for j in range(N * m):
        du = np.zeros(N * m)
        du[j] = 1.0
        dx = [np.zeros(n)]
        for q in range(N):
            dx.append(Ad[q] @ dx[-1] + Bd[q] @ du.reshape(N, m)[q])
        cols.append(np.array(dx).ravel())
    return np.array(cols).T


def _problem(constraints=(), limit=0.2):
    objective = LinearObjective(state_weights=np.array([0.0, 0.0, 1.0]), sense="maximize")
    return EconomicProblem(objective, constraints, du_limit=limit)


# -- the proximal QP -----------------------------------------------------------------------

def test_the_proximal_step_is_the_gradient_over_the_weight_clipped_to_the_box(rng):
    Ad, Bd = _model(rng)
    x_nom, u_nom = rng.standard_normal((N + 1, n)), rng.standard_normal((N, m))
    lp = EconomicLP(_problem(), N, n, m)
    G = _lifted(Ad, Bd)
    g = (np.tile([0.0, 0.0, 1.0], N + 1) @ G)  # d(sum of state 2)/d du, independently
    for h in (5.0, 50.0):
        result = lp.solve(Ad, Bd, x_nom, u_nom, du_weight=h)
        assert result.success
        # HiGHS's QP solver stops at its own optimality tolerance: 1e-7 of a 0.2 step
        assert_allclose(result.du.ravel(), np.clip(g / h, -0.2, 0.2), atol=2e-7)
        # the reported objective is the linear model's change, without the penalty
        assert result.objective == pytest.approx(g @ result.du.ravel(), rel=1e-9)
    plain = lp.solve(Ad, Bd, x_nom, u_nom)  # the LP again, after a QP on the same model
    assert_allclose(np.abs(plain.du), 0.2, atol=1e-12)  # bang-bang: every step at the box


def test_the_proximal_step_with_active_rows_is_the_qp_optimum(rng):
    Ad, Bd = _model(rng)
    x_nom, u_nom = rng.standard_normal((N + 1, n)), rng.standard_normal((N, m))
    G = _lifted(Ad, Bd)
    c = np.tile([0.0, 0.0, 1.0], N + 1) @ G
    # a box at s = 0.5 on states 0, 1 that the unconstrained step would leave
    q = N // 2
    free = np.clip(c / 5.0, -0.2, 0.2)
    dx_free = (G @ free).reshape(N + 1, n)
    centre = x_nom[q, :2] + 0.3 * dx_free[q, :2]
    box = waypoint_box(q / N, centre, 0.02, (0, 1), name="wp")
    lp = EconomicLP(_problem([box]), N, n, m)
    result = lp.solve(Ad, Bd, x_nom, u_nom, du_weight=5.0)
    assert result.success
    rows = G.reshape(N + 1, n, N * m)[q, :2]
    cons = [{"type": "ineq", "fun": lambda d, i=i, s=s: s * (centre[i] + s * 0.02
                                                             - x_nom[q, i] - rows[i] @ d)}
            for i in range(2) for s in (1.0, -1.0)]
    ref = minimize(lambda d: -(c @ d) + 2.5 * d @ d, np.zeros(N * m),
                   jac=lambda d: -c + 5.0 * d, bounds=[(-0.2, 0.2)] * (N * m),
                   constraints=cons, method="SLSQP", options={"ftol": 1e-14, "maxiter": 500})
    assert ref.success
    # both solvers to ~1e-6 of a 0.2 step (SLSQP's and HiGHS's tolerances)
    assert_allclose(result.du.ravel(), ref.x, atol=5e-6)
    values = x_nom[q, :2] + rows @ result.du.ravel()
    assert np.all(np.abs(values - centre) <= 0.02 + 1e-4)  # the QP's row tolerance


def test_du_offset_bounds_the_whole_step(rng):
    Ad, Bd = _model(rng)
    x_nom, u_nom = rng.standard_normal((N + 1, n)), rng.standard_normal((N, m))
    lp = EconomicLP(_problem(), N, n, m)
    offset = rng.uniform(-0.15, 0.15, (N, m))
    result = lp.solve(Ad, Bd, x_nom, u_nom, du_offset=offset)
    total = offset + result.du
    assert np.all(np.abs(total) <= 0.2 + 1e-12)
    # a linear objective goes to the box of the whole step: |offset + du| = 0.2
    assert_allclose(np.abs(total), 0.2, atol=1e-12)
    with pytest.raises(ConfigurationError, match="du_offset"):
        lp.solve(Ad, Bd, x_nom, u_nom, du_offset=np.zeros((N + 1, m)))
    for bad in (0.0, -1.0, math.nan, math.inf):
        with pytest.raises(ConfigurationError, match="du_weight"):
            lp.solve(Ad, Bd, x_nom, u_nom, du_weight=bad)


# -- the step rule -------------------------------------------------------------------------

def test_the_reference_weight_gives_the_first_step_the_papers_length(rng):
    g = rng.standard_normal((40, 2))
    lim = np.array([0.02, 0.05])
    h = proximal_reference_weight(g, lim)
    assert h == pytest.approx(np.sqrt(np.mean((g * lim) ** 2)), rel=1e-12)
    weight = h / lim ** 2  # per input, as StepController.proximal_weight
    step = g / weight  # the unconstrained proximal step
    # as long (scaled by the limits) as a step of du_limit at every path step
    assert np.linalg.norm(step / lim) == pytest.approx(np.sqrt(g.size), rel=1e-12)
    assert math.isnan(proximal_reference_weight(np.zeros((4, 1)), 0.1))
    assert math.isnan(proximal_reference_weight(g, [0.1, 0.0]))


def test_the_proximal_region_scale_is_bounded_below_only():
    rule = TrustRegion(scale_min=1.0, scale_max=8.0, shape="proximal")
    box = dataclasses.replace(rule, shape="box")
    assert rule.next_scale(8.0, 1.0, math.nan) == 16.0 and box.next_scale(8.0, 1.0, 0) == 8.0
    assert rule.next_scale(1.0, -3.0, math.nan) == 1.0
    with pytest.raises(ConfigurationError, match="shape must be one of"):
        TrustRegion(shape="ball")
    ctl = StepController(rule, "maximize", [0, 1])
    assert ctl.proximal and not StepController(box, "maximize", [0, 1]).proximal
    calls = []
    g = np.ones((10, 1))
    w1 = ctl.proximal_weight(lambda: calls.append(1) or g, [0.5])
    ctl.scale = 4.0
    w4 = ctl.proximal_weight(lambda: calls.append(1) or g, [0.5])
    assert calls == [1]  # h_ref from the first gradient only
    assert_allclose(w1, [0.5 / 0.25]) and assert_allclose(w4, w1 / 4.0)


# -- the rollout ---------------------------------------------------------------------------

def test_path_rollout_is_the_path_dynamics_integrated():
    case = build_awe_case(AWEParameters())
    plant, path = case.ilc.plant, case.initial_reference.path
    s_steps = case.ilc.s_steps
    u = case.initial_reference.feedforward(s_steps)
    x0 = np.array(case.initial_state, dtype=float)
    ds = case.ilc.settings.ds
    nodes, middles = path_rollout(plant, path, x0, u, ds)
    python = path_rollout(dataclasses.replace(plant, compiled=None), path, x0, u, ds)
    assert_allclose(nodes, python[0], rtol=0, atol=1e-12)  # one loop, compiled or not
    assert_allclose(middles, python[1], rtol=0, atol=1e-12)

    def rhs(s, x):
        q = min(int(s / ds), len(u) - 1)
        return path_dynamics(plant, path, x[None], u[q][None], np.array([s]))[0]

    # a tight adaptive integration, restarted at every step (the input is held)
    x, fine, mids = x0, [x0], []
    for q in range(len(u)):
        sol = solve_ivp(rhs, (q * ds, (q + 1) * ds), x, rtol=1e-11, atol=1e-11,
                        dense_output=True)
        mids.append(sol.sol((q + 0.5) * ds))
        x = sol.y[:, -1]
        fine.append(x)
    # RK4 at 200 steps: the error of a 10 m/s lap stays below 1e-4 of its states
    assert_allclose(nodes, np.array(fine), atol=1e-4)
    assert_allclose(middles, np.array(mids), atol=1e-4)  # the Hermite middle


# -- settings and configuration ------------------------------------------------------------

def test_inner_iterations_settings_and_config():
    assert ILCSettings().inner_iterations == 0
    for bad in (-1, 1.5, True):
        with pytest.raises(ConfigurationError, match="inner_iterations must be an integer"):
            ILCSettings(inner_iterations=bad)
    with pytest.raises(ConfigurationError, match="needs start_deviation_model='open_loop'"):
        ILCSettings(inner_iterations=2, start_deviation_model="closed_loop")
    # the inner iterations and the end's value judge a step by different objectives: refused
    # where both would act, allowed with node rows (where the inner iterations are off)
    both = {"inner_iterations": 2, "end_state_value": "next_lap"}
    with pytest.raises(ConfigurationError, match="cannot be combined with ilc.end_state_value"):
        build_run(config_from_dict({"ilc": both}))
    case, _, ilc = build_run(config_from_dict({"ilc": both, "constraints": {"corridor_m": 5.0}}))
    assert ilc.node_rows_use_box and ilc.settings.end_state_value == "next_lap"
    config = config_from_dict({"ilc": {"step_rule": "proximal", "inner_iterations": 3}})
    assert config.ilc.inner_iterations == 3
    rule = trust_region(config.params)
    assert rule.shape == "proximal" and rule.scale_max == 8.0
    assert trust_region(config_from_dict({"ilc": {"step_rule": "trust_region"}}).params
                        ).shape == "box"
    with pytest.raises(ConfigurationError, match="ilc.inner_iterations"):
        config_from_dict({"ilc": {"inner_iterations": -2}})
    with pytest.raises(ConfigurationError, match="step_du_min_deg <= du_lim_deg"):
        config_from_dict({"ilc": {"step_rule": "proximal", "du_lim_deg": 16.0}})


# -- the AWE case --------------------------------------------------------------------------

def _run(laps, settings=None, **params):
    case = build_awe_case(AWEParameters(**params), settings=settings)
    result = run_laps(case.simulator, case.ilc, case.initial_reference, case.initial_state,
                      laps)
    assert result.error is None, result.error
    return case, result, [lap_metrics(case, lap) for lap in result.laps]


def test_proximal_steps_learn_faster_than_the_box_and_keep_every_box():
    # measured 2026-12-15 (8 laps): box trust region 17.097 at lap 8, proximal with 4
    # inner iterations 17.808; every box kept, every lap rose. The flown gain is within
    # 10 % of the predicted one (measured: the ratio 0.999-1.003 on laps 2-8)
    _, _, box = _run(8, step_rule="trust_region")
    _, result, rows = _run(8, ILCSettings(inner_iterations=4), step_rule="proximal")
    ear = np.array([r.ear for r in rows])
    assert np.all(np.diff(ear) > 0), ear
    assert all(r.waypoints_inside == 4 and r.final_heading_inside for r in rows)
    assert ear[-1] > box[-1].ear + 0.4  # +0.71 measured
    updates = [lap.update for lap in result.laps]
    for before, after in zip(updates, updates[1:], strict=False):
        # the step was checked on the model before it was flown: it gains as predicted
        flown = after.nominal_objective - before.nominal_objective
        predicted = before.predicted_objective - before.nominal_objective
        assert flown == pytest.approx(predicted, rel=0.1)
        assert before.inner is not None and before.du_weight is not None  # a QP
    assert sum(u.inner.accepted > 0 for u in updates) >= len(updates) - 1


def test_the_inner_prediction_is_the_models_value_of_the_step():
    case, result, _ = _run(3, ILCSettings(inner_iterations=3), step_rule="proximal")
    update, lap = result.laps[-1].update, result.laps[-1]
    ilc = case.ilc
    path = lap.reference.path
    x_k, u_k = update.state_nominal, update.input_nominal
    ds = ilc.settings.ds
    # independently: the model flying the lap's recorded input and u^k + du as the next
    # feedforward interpolates it, in difference form (the feedforward handed on is that
    # one re-gridded onto the path's normals: 3e-6 of the objective apart)
    from flexilc.core import Feedforward
    from flexilc.core.inner_iteration import stage_points

    points = stage_points(len(u_k), ds)
    rec = lap.trajectory
    flown = np.interp(points, rec.path_position, rec.input[:, 0])[..., None]
    base = path_rollout(ilc.plant, path, x_k[0], u_k, ds, flown)[0]
    next_ff = Feedforward(u_k + update.lp.du, 0.5 * ds, ds, "linear")
    moved = path_rollout(ilc.plant, path, x_k[0], u_k, ds, next_ff(points))[0]
    value = ilc.objective_value(x_k + moved - base, u_k + update.lp.du)
    assert update.predicted_objective == pytest.approx(value, rel=1e-12)
    assert np.all(np.abs(update.lp.du) <= update.du_limit + 1e-9)  # the cap on the step


def test_proximal_runs_are_deterministic():
    runs = [_run(4, ILCSettings(inner_iterations=2), step_rule="proximal")[2]
            for _ in range(2)]
    assert [r.ear for r in runs[0]] == [r.ear for r in runs[1]]


def test_resume_goes_on_with_the_proximal_weight_where_it_was(tmp_path):
    # the checkpoint keeps h_ref: without it the resumed run took its first step again
    from flexilc.cli import main

    whole, part = tmp_path / "whole", tmp_path / "part"
    rule = ["--set", 'ilc.step_rule="proximal"', "--set", "ilc.inner_iterations=2",
            "--quiet"]
    assert main(["run", "--laps", "5", "--out", str(whole), *rule]) == 0
    assert main(["run", "--laps", "3", "--out", str(part), *rule]) == 0
    assert main(["run", "--resume", str(part), "--laps", "5", "--quiet"]) == 0

    def rows(folder):
        header, *lines = (folder / "laps.csv").read_text().splitlines()
        skip = header.split(",").index("update_ms")  # a wall time
        return [[v for i, v in enumerate(line.split(",")) if i != skip] for line in lines]

    assert rows(part) == rows(whole)


# -- the inner iterations' acceptance, on a synthetic model --------------------------------

def _synthetic(monkeypatch, curvature):
    """A 1-state model ``x_{q+1} = x_q + u_q - curvature u_q^2`` (``X(0) = 0``), the
    objective the sum of x, and a solver that always proposes ``du = 0.5 factor``."""
    import flexilc.core.inner_iteration as inner
    from flexilc.core import LPResult

    Ns = 4

    def rollout(plant, path, x0, u, ds, stage_inputs=None, actuator=None):
        u = np.asarray(u, dtype=float).ravel()
        nodes = np.concatenate([[0.0], np.cumsum(u - curvature * u ** 2)])[:, None]
        return nodes + x0, 0.5 * (nodes[1:] + nodes[:-1]) + x0

    monkeypatch.setattr(inner, "path_rollout", rollout)
    monkeypatch.setattr(inner, "path_jacobians",
                        lambda plant, path, x, u, s: (np.zeros((Ns, 1, 1)), np.ones((Ns, 1, 1))))

    def result(du, dx):
        return LPResult("Optimal", True, float(np.sum(dx)), du, dx, [], np.zeros(0),
                        np.zeros(0), np.zeros(0))

    def linear_step(factor):  # the linear model about u = du_c: slope 1 - 2 c du_c ~ 1
        d = np.full((Ns, 1), 0.5 * factor)
        return result(d, np.concatenate([[0.0], np.cumsum(d)])[:, None])

    def solve(Ad, Bd, x, u, weights, offset, factor):
        return linear_step(factor)

    grid = np.linspace(0.0, 1.0, Ns + 1)
    args = dict(plant=None, path=None, s_nodes=grid, s_steps=grid[:-1] + 0.125,
                x_nodes=np.zeros((Ns + 1, 1)), x_steps=np.zeros((Ns, 1)),
                u_steps=np.zeros((Ns, 1)), first=linear_step(1.0), solve=solve,
                evaluate=lambda x, u: (None, float(np.sum(x))),
                distance=lambda a, b: float(np.max(np.abs(a - b))), position_tolerance=np.inf)
    return inner.inner_iterations, args


def test_inner_steps_that_the_model_confirms_are_accepted_and_grow(monkeypatch):
    run, args = _synthetic(monkeypatch, curvature=0.0)  # the linear model is exact
    out = run(iterations=3, **args)
    assert out.accepted == 3 and out.factor == 8.0  # rho_m = 1 > 3/4: doubled each time
    assert_allclose(out.lp.du, 0.5 * (1 + 2 + 4))  # the whole step from u^k
    # the model's value of the whole step: sum over the nodes of the cumulative input
    assert out.model_value == pytest.approx(np.sum(np.cumsum(np.full(4, 3.5))))


def test_refused_steps_hand_on_the_models_best_or_none(monkeypatch):
    # curvature 100: every step tried loses (0.5, 0.125, 0.031: rho_m < 0, shrunk by 1/4
    # each time), so no step is handed on
    run, args = _synthetic(monkeypatch, curvature=100.0)
    out = run(iterations=3, **args)
    assert out.accepted == 0 and np.all(out.lp.du == 0) and np.all(out.predicted == 0)
    assert out.factor < 1.0
    # curvature 1.8: a step of 0.5 gains 0.05 a path step of 0.5 predicted (rho_m 0.1,
    # refused), one of 0.25 gains 0.1375 (rho_m 0.55): the smaller one is accepted
    run, args = _synthetic(monkeypatch, curvature=1.8)
    out = run(iterations=3, **args)
    assert out.accepted >= 1 and 0 < out.lp.du[0, 0] < 0.5
    # one solve, refused, that gains a little: handed on as the model's best
    out = run(iterations=1, **args)
    assert out.accepted == 0 and out.lp.du[0, 0] == pytest.approx(0.5)
    assert out.model_value == pytest.approx(np.sum(np.cumsum(np.full(4, 0.5 - 1.8 / 4))))


def test_a_step_that_predicts_no_gain_is_followed_by_a_longer_one(monkeypatch):
    from flexilc.core import LPResult

    run, args = _synthetic(monkeypatch, curvature=0.0)

    def solve(Ad, Bd, x, u, weights, offset, factor):  # a gain only from 4 times longer
        d = np.full((4, 1), 0.5 * factor if factor >= 4 else 0.0)
        dx = np.concatenate([[0.0], np.cumsum(d)])[:, None]
        return LPResult("Optimal", True, float(np.sum(dx)), d, dx, [], np.zeros(0),
                        np.zeros(0), np.zeros(0))

    args["solve"], args["first"] = solve, solve(None, None, None, None, None, None, 1.0)
    out = run(iterations=2, **args)
    assert out.accepted == 1 and out.lp.du[0, 0] == pytest.approx(2.0)
    out = run(iterations=1, **args)  # no second solve: the first, no step, is handed on
    assert out.accepted == 0 and np.all(out.lp.du == 0)


def test_with_node_rows_the_update_takes_the_box_step():
    # the turn-rate cap and corridor: the proximal step lost 1.0 % EAR in one lap there,
    # and with inner iterations the flown laps passed the cap (docs/learning.md)
    case, result, rows = _run(2, ILCSettings(inner_iterations=4), step_rule="proximal",
                              objective="ear", corridor_m=5.0, turn_rate_max_rad_s=2.0)
    assert case.ilc.node_rows_use_box and case.ilc.step.rule.shape == "box"
    assert all(lap.update.inner is None and lap.update.du_weight is None
               for lap in result.laps)
    box, _, box_rows = _run(2, step_rule="trust_region", objective="ear", corridor_m=5.0,
                            turn_rate_max_rad_s=2.0)
    assert [r.ear for r in rows] == [r.ear for r in box_rows]  # the same laps as the box
    plain, _, _ = _run(1, ILCSettings(inner_iterations=4), step_rule="proximal")
    assert not plain.ilc.node_rows_use_box
