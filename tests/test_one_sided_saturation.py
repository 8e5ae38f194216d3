"""One-sided saturation (``ilc.model_saturation = "one_sided"``; docs/robustness.md, "A known
actuator in the model"): the LP's per-step bounds ``du_lower``/``du_upper``
(:meth:`EconomicLP.solve`), the one-sided Jacobians through a known actuator's saturation
(:func:`one_sided_jacobians`) against finite differences of the path dynamics and of the
rollout through the actuator, and the configuration keys.

The LP and QP checks use problems without rows, whose optimum is known in closed form: the
LP puts each ``du`` at the bound its cost's sign points to, the proximal QP at its
column's ``g / h`` clipped into the bounds (the objective is separable).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from numpy.testing import assert_allclose

from flexilc.cases.awe import AWEParameters, build_awe_case
from flexilc.config import config_from_dict
from flexilc.core import (
    ActuatorLimits,
    ConfigurationError,
    EconomicLP,
    EconomicProblem,
    FlexibleTimeILC,
    ILCSettings,
    InfeasibleUpdateError,
    LinearObjective,
    waypoint_box,
)
from flexilc.core.discretization import zoh_discretize
from flexilc.core.inner_iteration import (
    actuated_jacobians,
    one_sided_jacobians,
    path_rollout,
    stage_points,
)
from flexilc.core.lifting import propagate
from flexilc.core.path_dynamics import path_dynamics
from flexilc.core.reference import Feedforward
from flexilc.robustness import run_scenario
from flexilc.runner import build_run

N, n = 40, 4
SAT = math.radians(12.0)  # issue 9's moderate actuator


def _model(rng, m):
    Ad = 0.98 * np.eye(n) + 0.03 * rng.standard_normal((N, n, n))
    Bd = 0.1 * rng.standard_normal((N, n, m))
    return Ad, Bd


def _gradient(Ad, Bd, wx, wu):
    """d(objective)/d(du) column by column, by stepping eq. (15) (independent of the LP)."""
    m = Bd.shape[2]
    g = np.empty((N, m))
    for q in range(N):
        for j in range(m):
            e = np.zeros((N, m))
            e[q, j] = 1.0
            g[q, j] = np.sum(wx * propagate(Ad, Bd, e, np.zeros(n))) + wu[j]
    return g


def _bounds(rng, m):
    lo, hi = np.full((N, m), -np.inf), np.full((N, m), np.inf)
    pick = rng.random((N, m))
    hi[pick < 0.3] = 0.0  # the one-sided bound of an upper saturation
    lo[pick > 0.7] = 0.0  # ... of a lower one
    hi[(pick >= 0.3) & (pick < 0.4)] = 0.02  # a narrowing inside the limit
    return lo, hi


@pytest.mark.parametrize("m", [1, 2])
def test_per_step_bounds_narrow_the_lp_and_the_proximal_qp(rng, m):
    Ad, Bd = _model(rng, m)
    wx = np.zeros((N + 1, n))
    wx[:, 2] = 1.0
    wu = rng.uniform(-0.05, 0.05, m)
    lim = np.linspace(0.1, 0.05, m)
    problem = EconomicProblem(LinearObjective(np.array([0.0, 0.0, 1.0, 0.0]), wu), [],
                              du_limit=lim)
    x_nom, u_nom = rng.standard_normal((N + 1, n)), rng.standard_normal((N, m))
    g = _gradient(Ad, Bd, wx, wu)
    lo, hi = _bounds(rng, m)
    col_lo, col_hi = np.maximum(lo, -lim), np.minimum(hi, lim)
    lp = EconomicLP(problem, N, n, m)
    res = lp.solve(Ad, Bd, x_nom, u_nom, du_lower=lo, du_upper=hi)
    assert res.success
    # every step at the bound its gradient points to (the simplex sets columns at bounds)
    assert_allclose(res.du, np.where(g > 0, col_hi, col_lo), rtol=0, atol=1e-12)
    assert np.all(res.du <= hi) and np.all(res.du >= lo)
    free = lp.solve(Ad, Bd, x_nom, u_nom)
    assert np.abs(free.du - res.du).max() > 0.04  # the bounds bind
    # the proximal QP: sum g du - h du^2 / 2, each column clip(g / h) into its bounds
    h = np.full(m, 4.0)
    qp = lp.solve(Ad, Bd, x_nom, u_nom, du_weight=h, du_lower=lo, du_upper=hi)
    assert qp.success
    # HiGHS's QP solver meets its optimality tolerance (1e-7 on the reduced gradient /h)
    assert_allclose(qp.du, np.clip(g / h, col_lo, col_hi), rtol=0, atol=1e-6)
    # with a step already taken (an inner iteration) the limit bounds the whole step, the
    # per-step bounds the new one
    offset = rng.uniform(-0.5, 0.5, (N, m)) * lim
    inner = lp.solve(Ad, Bd, x_nom, u_nom, du_offset=offset, du_lower=lo, du_upper=hi)
    in_lo, in_hi = np.maximum(lo, -lim - offset), np.minimum(hi, lim - offset)
    assert_allclose(inner.du, np.where(g > 0, in_hi, in_lo), rtol=0, atol=1e-12)


def test_without_per_step_bounds_the_solution_is_bit_identical(rng):
    m = 1
    Ad, Bd = _model(rng, m)
    x_nom, u_nom = rng.standard_normal((N + 1, n)), rng.standard_normal((N, m))
    constraints = [waypoint_box(s, x_nom[round(s * N), :2] + 0.01, 0.05, (0, 1))
                   for s in (0.25, 0.5, 0.75)]
    problem = EconomicProblem(LinearObjective(np.array([0.0, 0.0, 1.0, 0.0]), [0.01]),
                              constraints, du_limit=0.1)
    plain = EconomicLP(problem, N, n, m).solve(Ad, Bd, x_nom, u_nom)
    none = EconomicLP(problem, N, n, m).solve(Ad, Bd, x_nom, u_nom, du_lower=None,
                                              du_upper=None)
    infinite = EconomicLP(problem, N, n, m).solve(
        Ad, Bd, x_nom, u_nom, du_lower=np.full((N, m), -np.inf),
        du_upper=np.full((N, m), np.inf))
    assert plain.success
    for other in (none, infinite):
        assert np.array_equal(other.du, plain.du) and other.objective == plain.objective
    # with rows too the bounds hold at every step
    lo, hi = _bounds(rng, m)
    bounded = EconomicLP(problem, N, n, m).solve(Ad, Bd, x_nom, u_nom, du_lower=lo,
                                                 du_upper=hi)
    assert bounded.success and bounded.max_violation() < 1e-7
    assert np.all(bounded.du <= hi) and np.all(bounded.du >= lo)


def test_per_step_bounds_refuse_bad_input(rng):
    Ad, Bd = _model(rng, 1)
    x_nom, u_nom = rng.standard_normal((N + 1, n)), rng.standard_normal((N, 1))
    problem = EconomicProblem(LinearObjective(np.array([0.0, 0.0, 1.0, 0.0])), [],
                              du_limit=0.1)
    lp = EconomicLP(problem, N, n, 1)
    with pytest.raises(ConfigurationError, match=r"du_upper must have shape \(40, 1\)"):
        lp.solve(Ad, Bd, x_nom, u_nom, du_upper=np.zeros(N))
    with pytest.raises(ConfigurationError, match="du_lower must have shape"):
        lp.solve(Ad, Bd, x_nom, u_nom, du_lower=np.full((N, 1), np.nan))
    crossed = np.full((N, 1), -np.inf)
    crossed[7] = 0.5  # above the input-change limit 0.1
    with pytest.raises(InfeasibleUpdateError, match="input 0 at step 7: the per-step bounds "
                                                    "du_lower 0.5"):
        lp.solve(Ad, Bd, x_nom, u_nom, du_lower=crossed)


def _awe_lap():
    """A lap whose command jumps +-0.3 rad every ~17 steps (the saturation binds), flown on
    the path-domain model through the saturation; the command then clipped into the
    actuator's range about the lap's heading until the lap repeats (a lap on its
    saturation where it saturates, as the update sees a logged applied input)."""
    case = build_awe_case(AWEParameters())
    plant, path = case.ilc.plant, case.initial_reference.path
    ds = case.ilc.settings.ds
    steps = round(1.0 / ds)
    s = (np.arange(steps) + 0.5) * ds
    u = case.initial_reference.feedforward(s).copy()
    u[:, 0] += 0.3 * np.sign(np.sin(2 * np.pi * 6 * s))
    act = ActuatorLimits([math.inf], [SAT], [3])
    points = stage_points(steps, ds)

    def fly(v):  # as the next lap's feedforward interpolates it
        return path_rollout(plant, path, case.initial_state, v, ds,
                            Feedforward(v, 0.5 * ds, ds, "linear")(points), act)

    nodes, middles = fly(u)
    for _ in range(5):
        u = np.clip(u, middles[:, 3:4] - SAT, middles[:, 3:4] + SAT)
        nodes, middles = fly(u)
    return plant, path, s, u, nodes, middles, act, fly, ds


def test_one_sided_jacobians_are_the_one_sided_differences():
    plant, path, s, u, _, x, act, _, _ = _awe_lap()
    u = u.copy()
    c = x[:, 3:4]
    # steps exactly on each bound, just inside, and far past (two-sided there)
    on_up = (u - c) > SAT * 0.95
    on_lo = (c - u) > SAT * 0.95
    u[on_up], u[on_lo] = (c + SAT)[on_up], (c - SAT)[on_lo]
    far = np.zeros_like(on_up)
    far[3::11] = ~(on_up | on_lo)[3::11]
    u[far] = (c + 2 * SAT)[far]
    A, B, lo, hi = one_sided_jacobians(plant, path, x, u, s, act, 0.05)
    assert on_up.sum() >= 5 and on_lo.sum() >= 5 and far.sum() >= 5

    def g(xx, v):
        return path_dynamics(plant, path, xx, np.clip(v, xx[:, 3:4] - SAT, xx[:, 3:4] + SAT),
                             s)

    eps = 1e-6  # one-sided differences: error ~eps * g'' (1e-6 relative here)
    down = (g(x, u) - g(x, u - eps)) / eps
    up = (g(x, u + eps) - g(x, u)) / eps
    central = (g(x, u + eps) - g(x, u - eps)) / (2 * eps)
    # on the upper bound: lowering acts fully (B), raising does nothing, and the bound
    # keeps the step on the side that acts
    assert_allclose(B[on_up[:, 0], :, 0], down[on_up[:, 0]], rtol=1e-4, atol=1e-6)
    assert np.abs(up[on_up[:, 0]]).max() == 0.0
    assert_allclose(hi[on_up], 0.0, atol=1e-15)
    assert np.isinf(lo[on_up]).all()
    assert_allclose(B[on_lo[:, 0], :, 0], up[on_lo[:, 0]], rtol=1e-4, atol=1e-6)
    assert np.abs(down[on_lo[:, 0]]).max() == 0.0
    assert_allclose(lo[on_lo], 0.0, atol=1e-15) and np.isinf(hi[on_lo]).all()
    # far past: no effect either way, the heading acts through the input (two-sided)
    two_A, two_B = actuated_jacobians(plant, path, x, u, s, act)
    assert np.abs(B[far[:, 0]]).max() == 0.0
    assert_allclose(A[far[:, 0]], two_A[far[:, 0]], rtol=0, atol=0)
    inside = ~(on_up | on_lo | far)[:, 0]
    assert_allclose(B[inside, :, 0], central[inside], rtol=1e-5, atol=1e-6)
    assert np.isinf(hi[inside]).all() and np.isinf(lo[inside]).all()
    # a command just inside the bound (within the tolerance) counts as on it, measured
    # from the bound: it may still rise by its distance to it
    q = int(np.flatnonzero(on_up[:, 0])[0])
    u2 = u.copy()
    u2[q] -= 0.02 * SAT
    _, _, _, hi2 = one_sided_jacobians(plant, path, x, u2, s, act, 0.05)
    assert_allclose(hi2[q], 0.02 * SAT, rtol=1e-12)
    _, _, _, hi0 = one_sided_jacobians(plant, path, x, u2, s, act, 0.0)
    assert np.isinf(hi0[q])  # tolerance 0: strictly inside is off the saturation


def test_one_sided_prediction_follows_the_rollout_through_the_saturation():
    """The lifted one-sided model against the rollout through the actuator, for a small
    step in the allowed direction at every saturated step: lowering the command on the
    upper bound, raising it on the lower (0.01 rad: larger than the 0.6 deg by which the
    resampled command misses its bound, small enough to stay linear)."""
    plant, path, s, u, base, x, act, fly, ds = _awe_lap()
    A, B, lo, hi = one_sided_jacobians(plant, path, x, u, s, act, 0.05)
    on_up, on_lo = np.isfinite(hi[:, 0]), np.isfinite(lo[:, 0])
    assert on_up.sum() >= 10 and on_lo.sum() >= 10
    Ad, Bd = zoh_discretize(A, B, ds)
    two = zoh_discretize(*actuated_jacobians(plant, path, x, u, s, act), ds)
    du = np.zeros_like(u)
    du[on_up, 0], du[on_lo, 0] = -0.01, 0.01
    flown = fly(u + du)[0] - base
    one_sided = propagate(Ad, Bd, du, np.zeros(n))
    two_sided = propagate(*two, du, np.zeros(n))
    scale = np.abs(flown).max(axis=0)
    assert scale[:2].min() > 0.05  # metres: the step moves the lap
    # positions within 5 % (measured 2.4-3.0 %: the rollout's kink inside a step, where
    # the heading moved past the held bound, and second-order terms of a 0.01 rad step),
    # the heading within 15 % (11.6 %); the two-sided model predicts 80-94 % too little
    err = np.abs(one_sided - flown).max(axis=0) / scale
    assert err[:2].max() < 0.05 and err[3] < 0.15
    assert (np.abs(two_sided - flown).max(axis=0) / scale).min() > 0.5
    # the other direction, which the bounds forbid, moves the lap far less
    wrong = np.abs(fly(u - du)[0] - base).max(axis=0)
    assert (wrong[:2] / scale[:2]).max() < 0.4


def test_model_saturation_keys():
    assert ILCSettings().model_saturation == "two_sided"
    keys = {"inner_iterations": 2, "model_heading_saturation_deg": 12.0,
            "model_saturation": "one_sided", "model_saturation_tol": 0.1}
    config = config_from_dict({"ilc": keys})
    assert config.ilc.model_saturation == "one_sided" and config.ilc.model_saturation_tol == 0.1
    _, _, ilc = build_run(config)
    assert ilc._one_sided_tolerance(ilc.actuator) == 0.1
    with pytest.raises(ConfigurationError, match="ilc.model_saturation: model_saturation must "
                                                 "be one of"):
        config_from_dict({"ilc": {"model_saturation": "both"}})
    with pytest.raises(ConfigurationError, match="ilc.model_saturation_tol: "
                                                 "model_saturation_tol must be a fraction"):
        config_from_dict({"ilc": {"model_saturation_tol": 1.0}})
    with pytest.raises(ConfigurationError, match="needs a known actuator with a saturation"):
        build_run(config_from_dict({"ilc": {"model_saturation": "one_sided"}}))
    case = build_awe_case(AWEParameters())
    with pytest.raises(ConfigurationError, match="one without a saturation"):
        FlexibleTimeILC(case.ilc.plant, case.ilc.problem,
                        ILCSettings(inner_iterations=1, model_saturation="one_sided"),
                        actuator=ActuatorLimits([1.0], [math.inf], [3]))


def test_one_sided_model_learns_from_the_applied_set_point():
    """Issue 9's moderate actuator, the applied set-point logged (on the saturation), the
    controller of examples/robustness_known_actuator.toml, 8 continuous laps: the one-sided
    model learns faster and predicts better than the two-sided one, which sees no
    saturated step in a logged input that sits on the bound (measured EAR 15.562 against
    15.447 at lap 8, prediction error 0.084 against 0.107 m; by lap 100 16.11 against 14.74,
    docs/robustness.md). Deterministic: the same configuration gives the same row."""
    base = {"step_rule": "proximal", "inner_iterations": 4, "objective": "ear",
            "lap_filter_hz": 5.0, "box_slack_penalty": 100.0,
            "model_heading_rate_max_deg_s": 120.0, "model_heading_saturation_deg": 12.0,
            "end_state_value": "next_lap", "step_position_tol_m": 0.02,
            "logged_input": "applied"}
    rows = {}
    for model in ("two_sided", "one_sided", "one_sided"):
        config = config_from_dict({"run": {"on_update_error": "keep_feedforward"},
                                   "ilc": {**base, "model_saturation": model}})
        row = run_scenario(config, "actuation", "moderate", 0, 8).row
        numbers = {k: v for k, v in row.items() if k not in ("median_update_ms",
                                                             "gain_vs_nominal")}
        assert {k: v for k, v in rows.setdefault(model, row).items()
                if k in numbers} == numbers  # every number but the wall time (and NaN)
    one, two = rows["one_sided"], rows["two_sided"]
    assert one["laps_completed"] == two["laps_completed"] == 8
    assert one["ear_last"] > two["ear_last"] + 0.05
    assert one["max_prediction_error_m"] < 0.1 < two["max_prediction_error_m"]
    assert one["worst_box_miss_m"] < 0.5  # twice the box (issue 9)
