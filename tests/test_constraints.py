"""Constraints that keep a learned lap physical (issue 10 item 1) and soft boxes (issue 9):
node constraints on states and inputs, the corridor around the nominal path, the sparse LP
they need, penalised box slack; each LP solution checked against its constraints by an
independent forward propagation of x^k + dx."""

from __future__ import annotations

import math

import numpy as np
import pytest
from numpy.testing import assert_allclose
from scipy.optimize import minimize_scalar

from flexilc.core import (
    ConfigurationError,
    Corridor,
    EconomicLP,
    EconomicProblem,
    LinearObjective,
    NodeConstraint,
    SplinePath,
    propagate,
    terminal_window,
    waypoint_box,
)

N, n = 40, 4
# HiGHS's primal feasibility tolerance is 1e-7 (absolute, on rows scaled near 1): an LP
# solution may miss a row by that; 1e-6 leaves room for the rounding of propagate
FEAS = 1e-6


def _model(rng, m):
    Ad = 0.98 * np.eye(n) + 0.03 * rng.standard_normal((N, n, n))
    Bd = 0.1 * rng.standard_normal((N, n, m))
    return Ad, Bd


def _data(rng, m):
    Ad, Bd = _model(rng, m)
    x_nom = rng.standard_normal((N + 1, n))
    u_nom = rng.standard_normal((N, m))
    dx0 = 1e-3 * rng.standard_normal(n)
    return Ad, Bd, x_nom, u_nom, dx0


def _boxes(rng, x_nom, tol=0.05):
    out = [waypoint_box(s, x_nom[round(s * N), :2] + rng.uniform(-0.3, 0.3, 2) * tol, tol,
                        (0, 1), name=f"wp{s}") for s in (0.25, 0.5, 0.75, 1.0)]
    out.append(terminal_window(3, x_nom[N, 3] - 0.02, x_nom[N, 3] + 0.02))
    return out


def _objective(rng, m):
    return LinearObjective(np.array([0.0, 0.0, 1.0, 0.0]), rng.uniform(-0.05, 0.05, m))


def _node_rows(x_nom, u_nom, m):
    """A bound on state 2 over s in [0.1, 0.6] around the nominal (binding: the objective
    raises state 2), and a bound on u_0 - x_3 (a 'turn rate') over the whole lap."""
    lo2 = float(np.min(x_nom[:, 2])) - 1.0
    rows = [NodeConstraint([0.0, 0.0, 1.0, 0.0], None, lo2,
                           float(np.max(x_nom[4:25, 2])) + 0.01, (0.1, 0.6), name="cap x2")]
    diff = u_nom[:, 0] - x_nom[:-1, 3]
    coef_u = np.zeros(m)
    coef_u[0] = 1.0
    rows.append(NodeConstraint([0.0, 0.0, 0.0, -1.0], coef_u, float(diff.min()) - 0.01,
                               float(diff.max()) + 0.01, name="rate"))
    return rows


def _check_rows(problem, result, Ad, Bd, x_nom, u_nom, dx0):
    """Every constraint of ``problem`` holds on x^k + dx, dx recomputed by propagate (a node
    row may be exceeded outward by the start deviation's own free response, c = a . z_q)."""
    dx = propagate(Ad, Bd, result.du, dx0)
    assert_allclose(result.dx, dx, rtol=0, atol=1e-12)
    x, u = x_nom + dx, u_nom + result.du
    z = propagate(Ad, Bd, np.zeros_like(result.du), dx0)
    s = np.arange(N + 1) / N
    worst = 0.0
    for c in problem.constraints:
        if isinstance(c, NodeConstraint):
            inside = (s >= c.s_range[0] - 1e-12) & (s <= c.s_range[1] + 1e-12)
            if c.input_coef is None:
                q = np.flatnonzero(inside[1:]) + 1
                value = x[q] @ np.asarray(c.state_coef)
            else:
                q = np.flatnonzero(inside[:-1])
                value = x[q] @ np.asarray(c.state_coef) + u[q] @ np.asarray(c.input_coef)
            push = z[q] @ np.asarray(c.state_coef)
            worst = max(worst, float(np.max(c.lower + np.minimum(push, 0) - value)),
                        float(np.max(value - c.upper - np.maximum(push, 0))))
        else:
            q = round(c.s * N)
            for st, lo, hi in zip(c.states, c.lower, c.upper, strict=True):
                worst = max(worst, lo - x[q, st], x[q, st] - hi)
    return worst


@pytest.mark.parametrize("m", [1, 2])
@pytest.mark.parametrize("free_model", [False, True])
def test_sparse_and_condensed_agree_without_node_rows(rng, m, free_model):
    Ad, Bd, x_nom, u_nom, dx0 = _data(rng, m)
    Ad_free = 0.9 * Ad if free_model else None
    problem = EconomicProblem(_objective(rng, m), _boxes(rng, x_nom),
                              du_limit=np.linspace(0.1, 0.05, m))
    a = EconomicLP(problem, N, n, m).solve(Ad, Bd, x_nom, u_nom, dx0, "adjoint",
                                           Ad_free=Ad_free)
    s = EconomicLP(problem, N, n, m).solve(Ad, Bd, x_nom, u_nom, dx0, "sparse",
                                           Ad_free=Ad_free)
    assert a.success and s.success
    # a random LP has a unique vertex optimum: both formulations end on it; the sparse one
    # carries the states as variables, so its du is exact to the basis' conditioning
    assert_allclose(s.du, a.du, rtol=0, atol=1e-9)
    assert_allclose(s.objective, a.objective, rtol=1e-10, atol=1e-10)
    assert_allclose(s.dx, a.dx, rtol=0, atol=1e-9)
    assert_allclose(s.row_values, a.row_values, rtol=0, atol=1e-9)
    assert s.active_constraints == a.active_constraints


@pytest.mark.parametrize("m", [1, 2])
def test_node_rows_hold_and_sparse_equals_dense(rng, m):
    Ad, Bd, x_nom, u_nom, dx0 = _data(rng, m)
    problem = EconomicProblem(_objective(rng, m), _boxes(rng, x_nom) + _node_rows(
        x_nom, u_nom, m), du_limit=np.linspace(0.1, 0.05, m))
    sparse = EconomicLP(problem, N, n, m)
    r = sparse.solve(Ad, Bd, x_nom, u_nom, dx0)  # 'adjoint' with node rows: sparse
    assert r.success
    assert _check_rows(problem, r, Ad, Bd, x_nom, u_nom, dx0) < FEAS
    # the condensed form with the explicit G (O(N^2), the check): the same optimum
    f = EconomicLP(problem, N, n, m).solve(Ad, Bd, x_nom, u_nom, dx0, "full")
    assert f.success
    assert_allclose(r.objective, f.objective, rtol=1e-9, atol=1e-9)
    assert_allclose(r.du, f.du, rtol=0, atol=1e-8)
    # the cap binds somewhere: the constraint is not decoration
    assert any(a.startswith("cap x2") for a in r.active_constraints)
    # without the node rows the objective is better and the cap is broken
    regions = [c for c in problem.constraints if not isinstance(c, NodeConstraint)]
    free = EconomicLP(EconomicProblem(problem.objective, regions, du_limit=problem.du_limit),
                      N, n, m).solve(Ad, Bd, x_nom, u_nom, dx0)
    assert free.objective > r.objective + 1e-6
    # rows counted: cap over s in [0.1, 0.6] = nodes 4..24 (21), rate at steps 0..N-1 (N)
    assert sparse.n_rows == 4 * 2 + 1 + 21 + N


def test_warm_started_sparse_resolve(rng):
    """A second lap on the same EconomicLP (HiGHS restarted from the last basis) equals a
    fresh solve."""
    m = 1
    Ad, Bd, x_nom, u_nom, dx0 = _data(rng, m)
    problem = EconomicProblem(_objective(rng, m), _boxes(rng, x_nom) + _node_rows(
        x_nom, u_nom, m), du_limit=0.08)
    lp = EconomicLP(problem, N, n, m)
    lp.solve(Ad, Bd, x_nom, u_nom, dx0)
    Ad2, Bd2 = _model(rng, m)
    again = lp.solve(Ad2, Bd2, x_nom, u_nom, dx0)
    fresh = EconomicLP(problem, N, n, m).solve(Ad2, Bd2, x_nom, u_nom, dx0)
    assert again.success and fresh.success
    assert_allclose(again.objective, fresh.objective, rtol=1e-10, atol=1e-10)


def _foot_point(path, r, guess):
    """Independent projection: bounded scalar minimisation of |r - p(phi)|^2 near guess."""
    res = minimize_scalar(lambda p: float(np.sum((path.evaluate(p) - r) ** 2)),
                          bounds=(guess - 0.03, guess + 0.03), method="bounded",
                          options={"xatol": 1e-12})
    return res.x


def test_corridor_rows_bound_the_offset_along_the_nominal_normal(rng, fig8):
    """States near the figure-8 (0.3 m off), an objective pushing state 1 (r_y) up: the
    corridor of +-0.5 m over s in [0.2, 0.9] binds and holds, measured with an independent
    projection of each predicted point's nominal foot point."""
    m = 1
    s = np.arange(N + 1) / N
    p, t = fig8.evaluate(s), fig8.evaluate(s, 1)
    normal = np.stack([-t[:, 1], t[:, 0]], axis=1) / np.linalg.norm(t, axis=1)[:, None]
    x_nom = np.zeros((N + 1, n))
    x_nom[:, :2] = p + normal * rng.uniform(-0.3, 0.3, N + 1)[:, None]
    x_nom[:, 2:] = rng.standard_normal((N + 1, 2))
    Ad = np.tile(np.eye(n), (N, 1, 1))
    Bd = np.zeros((N, n, m))
    Bd[:, 1, 0] = 1.0  # du_q moves r_y of every later node (an integrator)
    Bd[:, 0, 0] = 0.3
    u_nom = np.zeros((N, m))
    d = 0.5
    corridor = Corridor(fig8, d, (0, 1), s_range=(0.2, 0.9))
    problem = EconomicProblem(LinearObjective([0.0, 1.0, 0.0, 0.0]), [corridor], du_limit=0.2)
    r = EconomicLP(problem, N, n, m).solve(Ad, Bd, x_nom, u_nom)
    assert r.success
    x = x_nom + propagate(Ad, Bd, r.du)
    offsets = []
    for q in range(N + 1):
        if not 0.2 - 1e-12 <= s[q] <= 0.9 + 1e-12:
            continue
        phi = _foot_point(fig8, x_nom[q, :2], s[q])  # the nominal lap's foot point
        tq = fig8.evaluate(phi, 1)
        nq = np.array([-tq[1], tq[0]]) / np.linalg.norm(tq)
        offsets.append(nq @ (x[q, :2] - fig8.evaluate(phi)))
    offsets = np.abs(offsets)
    # the foot point by two projections agrees to ~1e-10 in phi: the offset to ~1e-8 m
    assert offsets.max() <= d + 1e-6
    assert offsets.max() > d - 1e-6  # binding
    assert any(a.startswith("corridor") for a in r.active_constraints)


def test_node_constraint_and_corridor_refuse_bad_values(fig8):
    with pytest.raises(ConfigurationError, match="lower"):
        NodeConstraint([1.0, 0, 0, 0], None, 2.0, 1.0)
    with pytest.raises(ConfigurationError, match="s_range"):
        NodeConstraint([1.0, 0, 0, 0], None, 0.0, 1.0, (0.6, 0.2))
    with pytest.raises(ConfigurationError, match="s_range"):
        NodeConstraint([1.0, 0, 0, 0], None, 0.0, 1.0, (-0.1, 0.5))
    with pytest.raises(ConfigurationError, match="NaN"):
        NodeConstraint([np.nan, 0, 0, 0], None, 0.0, 1.0)
    with pytest.raises(ConfigurationError, match="NaN"):
        NodeConstraint([1.0, 0, 0, 0], None, np.nan, 1.0)
    with pytest.raises(ConfigurationError, match="no coefficient"):
        NodeConstraint([0.0, 0, 0, 0], [0.0], 0.0, 1.0)
    with pytest.raises(ConfigurationError, match="half_width"):
        Corridor(fig8, -1.0, (0, 1))
    with pytest.raises(ConfigurationError, match="half_width"):
        Corridor(fig8, math.inf, (0, 1))
    with pytest.raises(ConfigurationError, match="s_range"):
        Corridor(fig8, 1.0, (0, 1), s_range=(1.0, 0.0))
    with pytest.raises(ConfigurationError, match="two position"):
        Corridor(fig8, 1.0, (0,))
    path3 = SplinePath(np.c_[np.cos(np.linspace(0, 6.2, 16)), np.sin(np.linspace(0, 6.2, 16)),
                             np.zeros(16)])
    with pytest.raises(ConfigurationError, match="planar"):
        Corridor(path3, 1.0, (0, 1, 2))
    problem = EconomicProblem(LinearObjective(np.zeros(4)),
                              [NodeConstraint([1.0, 0, 0], None, 0.0, 1.0)])
    with pytest.raises(ConfigurationError, match="state_coef"):
        EconomicLP(problem, N, n, 1)
    problem = EconomicProblem(LinearObjective(np.zeros(4)),
                              [NodeConstraint([1.0, 0, 0, 0], [1.0, 2.0], 0.0, 1.0)])
    with pytest.raises(ConfigurationError, match="input_coef"):
        EconomicLP(problem, N, n, 1)
    problem = EconomicProblem(LinearObjective(np.zeros(4)), [Corridor(fig8, 1.0, (0, 5))])
    with pytest.raises(ConfigurationError, match="position"):
        EconomicLP(problem, N, n, 1)
    with pytest.raises(ConfigurationError, match="region_slack_penalty"):
        EconomicProblem(LinearObjective(np.zeros(4)), region_slack_penalty=-1.0)
    with pytest.raises(ConfigurationError, match="region_slack_penalty"):
        EconomicProblem(LinearObjective(np.zeros(4)), region_slack_penalty=math.nan)
    with pytest.raises(ValueError, match="sparse"):
        EconomicLP(EconomicProblem(LinearObjective(np.zeros(4))), N, n, 1).solve(
            *_model(np.random.default_rng(0), 1), np.zeros((N + 1, n)), np.zeros((N, 1)),
            method="dense")


# ---- soft boxes (issue 9) -------------------------------------------------------------

def _unreachable(rng, m, penalty):
    """Box 1 sits 0.5 beyond what |du| <= 0.01 can reach: infeasible as a hard box."""
    Ad, Bd, x_nom, u_nom, dx0 = _data(rng, m)
    boxes = _boxes(rng, x_nom)
    q = round(0.5 * N)
    boxes[1] = waypoint_box(0.5, x_nom[q, :2] + np.array([0.5, 0.0]), 0.05, (0, 1),
                            name="far")
    problem = EconomicProblem(_objective(rng, m), boxes, du_limit=0.01,
                              region_slack_penalty=penalty)
    return problem, (Ad, Bd, x_nom, u_nom, dx0)


@pytest.mark.parametrize("method", ["adjoint", "sparse", "full"])
def test_soft_boxes_make_an_infeasible_lp_solvable(rng, method):
    hard, data = _unreachable(rng, 1, 0.0)
    assert not EconomicLP(hard, N, n, 1).solve(*data, method=method).success
    soft, _ = _unreachable(np.random.default_rng(20240613), 1, 100.0)
    r = EconomicLP(soft, N, n, 1).solve(*data, method=method)
    assert r.success
    # the slack is what the box misses by: row value outside [lower, upper] by exactly it
    miss = np.maximum(r.row_lower - r.row_values, r.row_values - r.row_upper).clip(min=0)
    assert_allclose(r.row_slack, miss, rtol=0, atol=1e-7)
    assert r.row_slack[2] > 0.3  # the far box's x row (0.5 - 0.05 - what du reaches)
    assert r.max_slack == pytest.approx(r.row_slack.max())
    # the objective reported is the economic one, without the penalty
    assert_allclose(r.objective, _objective_of(soft, r, data), rtol=0, atol=1e-9)


def _objective_of(problem, r, data):
    Ad, Bd, x_nom, u_nom, dx0 = data
    wx, wu = problem.objective.weights(N, n, 1)
    return float(np.sum(wx * propagate(Ad, Bd, r.du, dx0)) + np.sum(wu * r.du))


@pytest.mark.parametrize("method", ["adjoint", "sparse"])
def test_slack_is_zero_when_hard_lp_is_feasible_and_penalty_exceeds_the_duals(rng, method):
    m = 1
    Ad, Bd, x_nom, u_nom, dx0 = _data(rng, m)
    objective, boxes = _objective(rng, m), _boxes(rng, x_nom)
    hard = EconomicLP(EconomicProblem(objective, boxes, du_limit=0.08), N, n, m).solve(
        Ad, Bd, x_nom, u_nom, dx0, method)
    assert hard.success and hard.active_constraints  # some box binds
    # exact penalty: a penalty above every dual's magnitude keeps the hard optimum
    penalty = 2.0 * float(np.max(np.abs(hard.row_duals))) + 1.0
    soft = EconomicLP(EconomicProblem(objective, boxes, du_limit=0.08,
                                      region_slack_penalty=penalty), N, n, m).solve(
        Ad, Bd, x_nom, u_nom, dx0, method)
    assert soft.success
    assert_allclose(soft.row_slack, 0.0, atol=1e-9)
    assert_allclose(soft.du, hard.du, rtol=0, atol=1e-9)
    # a penalty below the largest dual: buying slack pays, the objective beats the hard one
    cheap = EconomicLP(EconomicProblem(objective, boxes, du_limit=0.08,
                                       region_slack_penalty=0.01 * float(
                                           np.max(np.abs(hard.row_duals)))), N, n, m).solve(
        Ad, Bd, x_nom, u_nom, dx0, method)
    assert cheap.success and cheap.max_slack > 1e-6 and cheap.objective > hard.objective


# ---- the AWE case: corridor, turn rate, speed floor, soft boxes from the config ----------

def _awe_lap_and_update(**kw):
    from flexilc.cases.awe import AWEParameters, build_awe_case

    case = build_awe_case(AWEParameters(**kw))
    lap = case.simulator.simulate_lap(case.initial_state, case.initial_reference)
    update = case.ilc.update(lap, case.initial_reference, case.initial_state)
    return case, update


def test_awe_defaults_have_no_node_rows():
    """The paper's LP: 4 boxes (x and y) and the final-heading window, condensed."""
    from flexilc.cases.awe import build_awe_case

    lp = build_awe_case().ilc.lp
    assert lp.n_rows == 9 and lp.n_node_rows == 0


def test_awe_turn_rate_speed_floor_and_corridor_hold_on_the_prediction():
    """At du 4 deg the unconstrained LP's next lap commands up to 1.96 rad/s (the set-point
    as flown, linearly interpolated) and leaves the nominal path by 1.36 m (lap 1 flies at
    most 1.56 rad/s, 0.07 m off, v >= 6.48 m/s); with a cap of 1.8 rad/s, a 0.5 m corridor
    and a 6.6 m/s floor the predicted next lap keeps |u_ff - psi| / tau_psi <= 1.8 at every
    node and step middle (tests/test_flown_rows.py checks the rows' meaning), v >= 6.6 at
    every node and the corridor."""
    from flexilc.core import Feedforward

    def flown_rate(x, u):
        s_n, s_m = np.arange(201) / 200, (np.arange(200) + 0.5) / 200
        ff = Feedforward(u, 0.0025, 0.005, "linear")
        return np.concatenate([ff(s_n)[:, 0] - x[:, 3],
                               ff(s_m)[:, 0] - np.interp(s_m, s_n, x[:, 3])]) / tau

    free_case, free = _awe_lap_and_update(du_lim_deg=4.0)
    tau = free_case.params.tau_psi_s
    rate = flown_rate(free.state_nominal + free.lp.dx, free.input_nominal + free.lp.du)
    assert np.abs(rate).max() > 1.9
    assert _nominal_offsets(free_case.path, free.state_nominal + free.lp.dx).max() > 1.0
    case, upd = _awe_lap_and_update(du_lim_deg=4.0, turn_rate_max_rad_s=1.8,
                                    speed_min_mps=6.6, corridor_m=0.5)
    assert upd.lp.success and case.ilc.lp.n_node_rows == 200 + 401 + 200
    # lp.dx is recomputed by propagate from du (not read from the sparse LP's state
    # variables; test_node_rows_hold_and_sparse_equals_dense checks that on its own)
    x = upd.state_nominal + upd.lp.dx
    u = upd.input_nominal + upd.lp.du
    assert np.abs(flown_rate(x, u)).max() <= 1.8 + FEAS
    assert x[1:, 2].min() >= 6.6 - FEAS
    offsets = _nominal_offsets(case.path, x)
    # the row is the distance linearised at the lap's foot points: the predicted point's own
    # foot point differs by O(offset * dx / radius of curvature), ~1e-6 m here
    assert offsets[1:].max() <= 0.5 + 1e-5
    assert any(a.startswith("corridor") for a in upd.lp.active_constraints)
    assert any(a.startswith("turn rate") for a in upd.lp.active_constraints)
    assert upd.lp.objective < free.lp.objective


def _nominal_offsets(path, x):
    s = np.linspace(0, 1, len(x))
    out = np.zeros(len(x))
    for q in range(len(x)):
        phi = _foot_point(path, x[q, :2], s[q])
        t = path.evaluate(phi, 1)
        out[q] = abs(np.array([-t[1], t[0]]) @ (x[q, :2] - path.evaluate(phi))
                     / np.linalg.norm(t))
    return out


def test_config_keys_reach_the_lp_and_laps_csv(tmp_path):
    """[constraints] and ilc.box_slack_penalty from a configuration: the rows exist, a run
    writes box_slack_m / max_turn_rate_rad_s / max_nominal_offset_m, and bad values are
    named by their key."""
    import csv

    from flexilc.config import config_from_dict
    from flexilc.runner import run_to_folder

    with pytest.raises(ConfigurationError, match="ilc.box_slack_penalty"):
        config_from_dict({"ilc": {"box_slack_penalty": -1.0}})
    with pytest.raises(ConfigurationError, match="constraints.corridor_m"):
        config_from_dict({"constraints": {"corridor_m": -5.0}})
    with pytest.raises(ConfigurationError, match="corridor_s"):
        config_from_dict({"constraints": {"corridor_s": [0.8, 0.2]}})
    config = config_from_dict({"constraints": {"corridor_m": 5.0, "turn_rate_max_rad_s": 2.0},
                               "ilc": {"box_slack_penalty": 1000.0, "du_lim_deg": 4.0},
                               "run": {"laps": 3}})
    assert config.params.box_slack_penalty == 1000.0
    outcome = run_to_folder(config, tmp_path / "run")
    assert outcome.result.error is None
    with open(tmp_path / "run" / "laps.csv") as handle:
        rows = list(csv.DictReader(handle))
    assert len(rows) == 3
    for r in rows:
        # a penalty of 1000 (m/s summed) per metre is far above the boxes' duals: no slack
        assert float(r["box_slack_m"]) == 0.0
        assert 0.5 < float(r["max_turn_rate_rad_s"]) < 2.5
        assert float(r["max_nominal_offset_m"]) < 5.0
    assert "box_slack_penalty = 1000.0" in (tmp_path / "run" / "config.toml").read_text()


@pytest.mark.parametrize("name", ["turn_rate_corridor", "corridor"])
def test_example_configs_load_and_set_the_rows(name):
    from pathlib import Path

    from flexilc.cases.awe import build_awe_case
    from flexilc.config import load_config

    path = Path(__file__).parent.parent / "examples" / "configs" / f"{name}.toml"
    config = load_config(path)
    assert config.params.corridor_m == 5.0
    assert config.params.turn_rate_max_rad_s == (2.0 if name == "turn_rate_corridor" else 0.0)
    lp = build_awe_case(config.params).ilc.lp
    assert lp.n_node_rows == (601 if name == "turn_rate_corridor" else 200)


def test_awe_sparse_lp_method_equals_the_condensed_update():
    """ilc.lp_method = 'sparse' on the paper's problem: the same update as 'adjoint'."""
    from flexilc.cases.awe import AWEParameters, build_awe_case
    from flexilc.core import ILCSettings

    updates = []
    for method in ("adjoint", "sparse"):
        case = build_awe_case(AWEParameters(), settings=ILCSettings(lp_method=method))
        lap = case.simulator.simulate_lap(case.initial_state, case.initial_reference)
        updates.append(case.ilc.update(lap, case.initial_reference, case.initial_state))
    a, s = updates
    # bang-bang optimum, unique: both end on the same vertex; 1e-9 rad is rounding of the
    # two bases
    assert_allclose(s.lp.du, a.lp.du, rtol=0, atol=1e-9)
    assert s.lp.objective == pytest.approx(a.lp.objective, rel=1e-10)


def test_awe_corridor_s_limits_the_rows():
    from flexilc.cases.awe import AWEParameters, build_awe_case

    lp = build_awe_case(AWEParameters(corridor_m=2.0, corridor_s=(0.2, 0.6))).ilc.lp
    assert lp.n_node_rows == 81  # nodes q = 40..120 of N = 200
    assert lp.row_names[9] == "corridor s=0.2000" and lp.row_names[-1] == "corridor s=0.6000"


@pytest.mark.parametrize("method", ["sparse", "full"])
def test_a_step_zero_row_the_start_puts_out_of_reach_asks_for_the_nearest(rng, method):
    """u_0 - x_3(0) <= c with x_3(0) given and |du| <= 0.05: a c that du_0 cannot reach is
    relaxed to what it can (du_0 at its bound), the later steps keep the bound."""
    m = 1
    Ad, Bd, x_nom, u_nom, _ = _data(rng, m)
    diff = u_nom[:, 0] - x_nom[:-1, 3]
    cap = float(np.max(np.abs(diff[1:]))) + 1.0  # every later step inside the cap
    u_nom[0, 0] = x_nom[0, 3] + cap + 0.2  # step 0 over it by 0.2, du_0 reaches 0.05
    row = NodeConstraint([0, 0, 0, -1.0], [1.0], -cap, cap, name="rate")
    problem = EconomicProblem(_objective(rng, m), [row], du_limit=0.05)
    r = EconomicLP(problem, N, n, m).solve(Ad, Bd, x_nom, u_nom, method=method)
    assert r.success
    assert r.du[0, 0] == pytest.approx(-0.05, abs=1e-9)
    x = x_nom + propagate(Ad, Bd, r.du)
    later = u_nom[1:, 0] + r.du[1:, 0] - x[1:-1, 3]
    assert np.abs(later).max() <= cap + FEAS


@pytest.mark.parametrize("method", ["sparse", "full"])
def test_the_start_deviation_transient_may_push_node_rows_outward(method):
    """x_3 follows u (x3' = 0.5 x3 + 0.5 u a step); the next lap starts 1.0 off in x_3
    (continuous operation): no du within 0.05 keeps |u - x_3| <= 0.1 while that decays
    (1.0, 0.5, 0.25, ...). The rows then bound what the inputs make, the forced response,
    and allow the free transient on top, outward only."""
    m = 1
    Ad = np.tile(np.diag([1.0, 1.0, 1.0, 0.5]), (N, 1, 1))
    Bd = np.zeros((N, n, m))
    Bd[:, 3, 0] = 0.5
    x_nom = np.zeros((N + 1, n))
    u_nom = np.zeros((N, m))
    dx0 = np.array([0.0, 0.0, 0.0, 1.0])
    row = NodeConstraint([0, 0, 0, -1.0], [1.0], -0.1, 0.1, name="rate")
    problem = EconomicProblem(LinearObjective(np.zeros(n), [1.0]), [row], du_limit=0.05)
    r = EconomicLP(problem, N, n, m).solve(Ad, Bd, x_nom, u_nom, dx0, method)
    assert r.success
    free = propagate(Ad, Bd, np.zeros((N, m)), dx0)
    forced = propagate(Ad, Bd, r.du)
    value = r.du[:, 0] - forced[:-1, 3]  # what the inputs make
    assert np.abs(value).max() <= 0.1 + FEAS
    total = value - free[:-1, 3]
    assert total.max() <= 0.1 + FEAS and total.min() < -0.5  # the transient, outward
    # without a start deviation the bound is the bound
    r0 = EconomicLP(problem, N, n, m).solve(Ad, Bd, x_nom, u_nom, None, method)
    assert np.abs(r0.du[:, 0] - propagate(Ad, Bd, r0.du)[:-1, 3]).max() <= 0.1 + FEAS


def test_soft_boxes_with_node_rows_sparse_equals_dense(rng):
    """Slack columns and node rows together: the sparse LP and the dense condensed one agree,
    and both miss the unreachable box by the same slack."""
    hard, (Ad, Bd, x_nom, u_nom, dx0) = _unreachable(rng, 1, 0.0)
    rows = _node_rows(x_nom, u_nom, 1)
    soft = EconomicProblem(hard.objective, list(hard.constraints) + rows, du_limit=0.01,
                           region_slack_penalty=100.0)
    s = EconomicLP(soft, N, n, 1).solve(Ad, Bd, x_nom, u_nom, dx0, "sparse")
    f = EconomicLP(soft, N, n, 1).solve(Ad, Bd, x_nom, u_nom, dx0, "full")
    assert s.success and f.success
    assert_allclose(s.objective, f.objective, rtol=1e-9, atol=1e-9)
    assert_allclose(s.row_slack, f.row_slack, rtol=0, atol=1e-8)
    assert s.max_slack > 0.3
    assert _check_rows(EconomicProblem(hard.objective, rows), s, Ad, Bd, x_nom, u_nom,
                       dx0) < FEAS  # node rows stay hard
