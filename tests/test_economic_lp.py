"""The economic LP (eqs. 21-26, 29-32): adjoint vs full build, feasibility, optimality
against an independently assembled scipy.optimize.linprog, infeasibility and bad input."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_allclose
from scipy.optimize import linprog

from flexilc.core import (
    ConfigurationError,
    EconomicLP,
    EconomicProblem,
    FlexILCError,
    LinearObjective,
    RegionConstraint,
    grid_index,
    terminal_window,
    waypoint_box,
    waypoint_selector,
)

N, n = 40, 4
WAYPOINTS = (0.25, 0.5, 0.75, 1.0)


def _model(rng, m):
    """Stable, path-varying, non-commuting model: 0.98 I plus small random perturbations."""
    Ad = 0.98 * np.eye(n) + 0.03 * rng.standard_normal((N, n, n))
    Bd = 0.1 * rng.standard_normal((N, n, m))
    return Ad, Bd


def _step(Ad, Bd, du, dx0):
    dx = [np.asarray(dx0, dtype=float)]
    for q in range(N):
        dx.append(Ad[q] @ dx[-1] + Bd[q] @ du[q])
    return np.array(dx)


def _problem(rng, m, x_nom, tol=0.05, du_limit=None, sense="maximize", **kw):
    """Waypoint boxes on states (0, 1) around the nominal lap (slightly shifted centres), a
    terminal window on state 3 and an economic objective on state 2 plus a small input cost."""
    constraints = []
    for s in WAYPOINTS:
        q = round(s * N)
        centre = x_nom[q, :2] + rng.uniform(-0.3, 0.3, 2) * tol
        constraints.append(waypoint_box(s, centre, tol, (0, 1), name=f"wp{s}"))
    constraints.append(terminal_window(3, x_nom[N, 3] - 0.02, x_nom[N, 3] + 0.02))
    objective = LinearObjective(state_weights=np.array([0.0, 0.0, 1.0, 0.0]),
                                input_weights=rng.uniform(-0.05, 0.05, m), sense=sense)
    if du_limit is None:
        du_limit = np.linspace(0.1, 0.05, m)
    return EconomicProblem(objective, constraints, du_limit=du_limit, **kw)


def _data(rng, m):
    Ad, Bd = _model(rng, m)
    x_nom = rng.standard_normal((N + 1, n))
    u_nom = rng.standard_normal((N, m))
    dx0 = 1e-3 * rng.standard_normal(n)
    return Ad, Bd, x_nom, u_nom, dx0


def _linprog_reference(problem, Ad, Bd, x_nom, u_nom, dx0, m):
    """The same LP assembled from a G built column by column by stepping eq. (15)."""
    cols = []
    for j in range(N * m):
        e = np.zeros(N * m)
        e[j] = 1.0
        cols.append(_step(Ad, Bd, e.reshape(N, m), np.zeros(n)).ravel())
    G = np.array(cols).T  # rows: (q, state) for q = 0..N (row block 0 is zero)
    free = _step(Ad, Bd, np.zeros((N, m)), dx0).ravel()
    wx, wu = problem.objective.weights(N, n, m)
    c = wx.ravel() @ G + wu.ravel()
    const = wx.ravel() @ free
    rows, lo, hi = [], [], []
    for con in problem.constraints:
        q = round(con.s * N)
        for st, a, b in zip(con.states, con.lower, con.upper, strict=True):
            k = q * n + st
            rows.append(G[k])
            lo.append(a - x_nom[q, st] - free[k])
            hi.append(b - x_nom[q, st] - free[k])
    A = np.array(rows)
    lim = np.broadcast_to(np.asarray(problem.du_limit, dtype=float), (m,))
    b_lo = np.broadcast_to(-lim, (N, m)).copy()
    b_hi = np.broadcast_to(lim, (N, m)).copy()
    if problem.input_lower is not None:
        b_lo = np.maximum(b_lo, np.asarray(problem.input_lower) - u_nom)
    if problem.input_upper is not None:
        b_hi = np.minimum(b_hi, np.asarray(problem.input_upper) - u_nom)
    sign = -1.0 if problem.objective.sense == "maximize" else 1.0
    res = linprog(sign * c, A_ub=np.vstack([A, -A]), b_ub=np.concatenate([hi, -np.array(lo)]),
                  bounds=list(zip(b_lo.ravel(), b_hi.ravel(), strict=True)), method="highs")
    return res, sign * res.fun + const if res.status == 0 else None


@pytest.mark.parametrize("m", [1, 2])
def test_adjoint_and_full_agree(rng, m):
    Ad, Bd, x_nom, u_nom, dx0 = _data(rng, m)
    problem = _problem(rng, m, x_nom)
    a = EconomicLP(problem, N, n, m).solve(Ad, Bd, x_nom, u_nom, dx0, method="adjoint")
    f = EconomicLP(problem, N, n, m).solve(Ad, Bd, x_nom, u_nom, dx0, method="full")
    assert a.success and f.success and a.status == "Optimal"
    # The two builds give row coefficients equal to ~N eps (1e-15); a random LP has a unique
    # vertex optimum, so both simplex runs end on the same basis and the solutions agree to
    # the conditioning of that basis times 1e-15: 1e-10 is generous.
    assert_allclose(a.du, f.du, rtol=0, atol=1e-10)
    assert_allclose(a.objective, f.objective, rtol=0, atol=1e-10)
    # functional coefficients themselves
    lp = EconomicLP(problem, N, n, m)
    ca, c0a = lp.functional_coefficients(Ad, Bd, "adjoint")
    cf, c0f = lp.functional_coefficients(Ad, Bd, "full")
    assert_allclose(ca, cf, rtol=0, atol=1e-13)
    assert_allclose(c0a, c0f, rtol=0, atol=1e-13)
    with pytest.raises(ValueError):
        lp.functional_coefficients(Ad, Bd, "dense")


@pytest.mark.parametrize("m", [1, 2])
@pytest.mark.parametrize("sense", ["maximize", "minimize"])
def test_solution_is_feasible_and_optimal(rng, m, sense):
    Ad, Bd, x_nom, u_nom, dx0 = _data(rng, m)
    problem = _problem(rng, m, x_nom, sense=sense)
    res = EconomicLP(problem, N, n, m).solve(Ad, Bd, x_nom, u_nom, dx0)
    assert res.success
    lim = np.broadcast_to(np.asarray(problem.du_limit), (m,))
    # column bounds are enforced by the simplex exactly (values set at the bound)
    assert np.all(np.abs(res.du) <= lim + 1e-12)
    # predicted trajectory from an independent forward recursion
    dx = _step(Ad, Bd, res.du, dx0)
    assert_allclose(res.dx, dx, rtol=0, atol=1e-12)
    # every region constraint holds on the absolute predicted state (HiGHS primal
    # feasibility tolerance is 1e-7)
    k = 0
    for con in problem.constraints:
        q = grid_index(con.s, N)
        for st, lo, hi in zip(con.states, con.lower, con.upper, strict=True):
            value = x_nom[q, st] + dx[q, st]
            assert lo - 1e-7 <= value <= hi + 1e-7
            assert_allclose(res.row_values[k], value, rtol=0, atol=1e-12)
            assert res.row_lower[k] == lo and res.row_upper[k] == hi
            k += 1
    assert k == len(res.row_values) == 9
    assert res.max_violation() <= 1e-7
    # objective = Psi_x dx (steps 1..N) + Psi_u du, from the independent recursion
    wu = np.broadcast_to(problem.objective.input_weights, (N, m))
    assert_allclose(res.objective, dx[1:, 2].sum() + np.sum(wu * res.du), rtol=0, atol=1e-12)
    # optimality: the same LP assembled independently and solved by scipy's linprog. Both are
    # vertex solutions of the same LP; objective agreement is limited by the solvers'
    # feasibility/optimality tolerances (1e-7) times the cost scale (~1): 1e-7.
    ref, ref_obj = _linprog_reference(problem, Ad, Bd, x_nom, u_nom, dx0, m)
    assert ref.status == 0
    assert_allclose(res.objective, ref_obj, rtol=0, atol=1e-7)
    # an LP optimum is (almost) bang-bang: most inputs sit at +-du_limit
    assert res.inputs_at_bound >= N * m - len(res.row_values)


def test_objective_improves_over_zero_and_dx0_is_counted(rng):
    m = 1
    Ad, Bd, x_nom, u_nom, dx0 = _data(rng, m)
    problem = _problem(rng, m, x_nom)
    res = EconomicLP(problem, N, n, m).solve(Ad, Bd, x_nom, u_nom, dx0)
    dx_free = _step(Ad, Bd, np.zeros((N, m)), dx0)
    zero_objective = dx_free[1:, 2].sum()  # du = 0; feasible when the box contains it
    feasible_zero = all(
        c.lower[i] <= x_nom[round(c.s * N), st] + dx_free[round(c.s * N), st] <= c.upper[i]
        for c in problem.constraints for i, st in enumerate(c.states)
    )
    if feasible_zero:
        assert res.objective >= zero_objective - 1e-12
    # without dx0 the prediction starts from zero (eq. 19 as printed)
    res0 = EconomicLP(problem, N, n, m).solve(Ad, Bd, x_nom, u_nom)
    assert_allclose(res0.dx[0], 0.0)
    assert_allclose(res0.dx, _step(Ad, Bd, res0.du, np.zeros(n)), rtol=0, atol=1e-12)


@pytest.mark.parametrize("m", [1, 2])
def test_warm_started_resolve_equals_fresh_solve(rng, m):
    # the kept HiGHS model is updated in place (costs, bounds, rows): a second solve with new
    # data must equal a fresh model's solve of that data (same tolerance as adjoint vs full)
    first = _data(rng, m)
    Ad2, Bd2, _, u2, dx02 = _data(rng, m)
    # next lap: a new model about a nominal lap close to the first (boxes stay reachable)
    second = (Ad2, Bd2, first[2] + 0.005 * rng.standard_normal(first[2].shape), u2, dx02)
    problem = _problem(rng, m, first[2])
    lp = EconomicLP(problem, N, n, m)
    lp.solve(*first)
    again = lp.solve(*second)
    fresh = EconomicLP(problem, N, n, m).solve(*second)
    assert again.success and fresh.success
    assert_allclose(again.du, fresh.du, rtol=0, atol=1e-10)
    assert_allclose(again.objective, fresh.objective, rtol=0, atol=1e-10)
    assert_allclose(again.row_values, fresh.row_values, rtol=0, atol=1e-10)


def test_absolute_input_bounds(rng):
    m = 2
    Ad, Bd, x_nom, u_nom, dx0 = _data(rng, m)
    upper = np.array([0.5, 1e9])
    lower = np.array([-0.5, -1e9])
    problem = _problem(rng, m, x_nom, tol=1.0, input_lower=lower, input_upper=upper)
    # the bounds need u_nom within them for a feasible du
    u_nom = np.clip(u_nom, -0.45, 0.45)
    res = EconomicLP(problem, N, n, m).solve(Ad, Bd, x_nom, u_nom, dx0)
    assert res.success
    u_new = u_nom + res.du
    assert np.all(u_new >= lower - 1e-12) and np.all(u_new <= upper + 1e-12)
    ref, ref_obj = _linprog_reference(problem, Ad, Bd, x_nom, u_nom, dx0, m)
    assert_allclose(res.objective, ref_obj, rtol=0, atol=1e-7)  # as above


def test_unreachable_box_is_infeasible(rng):
    m = 1
    Ad, Bd, x_nom, u_nom, _ = _data(rng, m)
    q = round(0.5 * N)
    # a box 1 m away, reachable only with |du| ~ 1 per step, but |du| <= 1e-6
    box = waypoint_box(0.5, x_nom[q, :2] + 1.0, 0.01, (0, 1), name="far")
    problem = EconomicProblem(LinearObjective([0.0, 0.0, 1.0, 0.0]), [box], du_limit=1e-6)
    res = EconomicLP(problem, N, n, m).solve(Ad, Bd, x_nom, u_nom)
    assert not res.success
    assert res.status == "Infeasible"
    assert np.all(res.du == 0.0)
    assert res.inputs_at_bound == 0
    assert res.max_violation() > 0.9  # du = 0 misses the box by ~1 m


def test_waypoint_selector_shape_and_entries(rng):
    indices = [10, 20, 30, 40]
    states = (0, 1)
    W = waypoint_selector(indices, states, n, N)
    assert W.shape == (len(indices) * len(states), (N + 1) * n)
    assert W.sum() == len(indices) * len(states)
    assert set(np.unique(W)) == {0.0, 1.0}
    dx = rng.standard_normal((N + 1, n))
    picked = W @ dx.ravel()
    expected = np.array([dx[q, s] for q in indices for s in states])
    assert_allclose(picked, expected, rtol=0, atol=0)
    # block (i, j) is the l x n selector C when s_j is waypoint i
    block = W[2:4, 20 * n:21 * n]
    assert_allclose(block, [[1, 0, 0, 0], [0, 1, 0, 0]])
    assert not W[2:4, :20 * n].any() and not W[2:4, 21 * n:].any()


def test_grid_index():
    assert grid_index(0.25, 40) == 10
    assert grid_index(1.0, 200) == 200
    assert grid_index(0.0, 200) == 0
    assert grid_index(0.1 + 0.2, 10) == 3  # float noise ~1e-16 is on the grid
    for bad in (0.26, 0.2501, 1.025, -0.025, 1.5):
        with pytest.raises(ConfigurationError):
            grid_index(bad, 40)


def test_bad_inputs_raise_configuration_error(rng):
    objective = LinearObjective([0.0, 0.0, 1.0, 0.0])
    with pytest.raises(ConfigurationError):
        EconomicProblem(objective, du_limit=-0.1)
    with pytest.raises(ConfigurationError):
        EconomicProblem(objective, du_limit=[0.1, -1e-3])
    with pytest.raises(ConfigurationError):
        RegionConstraint(0.5, (0, 1), (1.0, 0.0), (0.5, 1.0), name="crossed")
    with pytest.raises(ConfigurationError):
        RegionConstraint(0.5, (0, 1), (0.0,), (1.0, 1.0))
    with pytest.raises(ConfigurationError):
        LinearObjective([1.0, 0, 0, 0], sense="max")
    with pytest.raises(ConfigurationError):
        waypoint_box(0.5, [0.0, 0.0], [-0.1, 0.1], (0, 1))
    with pytest.raises(ConfigurationError):  # constraint off the path grid
        EconomicLP(EconomicProblem(objective, [terminal_window(3, -1, 1),
                                              waypoint_box(0.33, [0, 0], 0.1, (0, 1))]),
                   N, n, 1)
    with pytest.raises(ConfigurationError):  # constrained state out of range
        EconomicLP(EconomicProblem(objective, [terminal_window(7, -1, 1)]), N, n, 1)
    with pytest.raises(ConfigurationError):  # objective weights of the wrong shape
        EconomicLP(EconomicProblem(LinearObjective([1.0, 2.0])), N, n, 1)


def test_nan_in_the_model_is_named_not_passed_to_highs(rng):
    Ad, Bd, x_nom, u_nom, dx0 = _data(rng, 1)
    problem = _problem(rng, 1, x_nom)
    bad = Ad.copy()
    bad[7, 1, 2] = np.nan  # e.g. a plant Jacobian that overflowed on one step
    with pytest.raises(FlexILCError, match="NaN or inf"):
        EconomicLP(problem, N, n, 1).solve(bad, Bd, x_nom, u_nom, dx0)


def test_highs_prints_nothing(rng, capfd):
    # HiGHS logs its banner to fd 1 from C++ (not sys.stdout): capfd sees it, capsys would not
    Ad, Bd, x_nom, u_nom, dx0 = _data(rng, 1)
    res = EconomicLP(_problem(rng, 1, x_nom), N, n, 1).solve(Ad, Bd, x_nom, u_nom, dx0)
    assert res.success
    out, err = capfd.readouterr()
    assert "HiGHS" not in out + err


def test_nan_input_bound_is_named_also_on_a_kept_model(rng):
    # with absolute input bounds a NaN nominal input makes a NaN column bound; a kept HiGHS
    # model must not solve with last lap's bound in its place
    Ad, Bd, x_nom, u_nom, dx0 = _data(rng, 1)
    problem = _problem(rng, 1, x_nom, input_lower=[-5.0], input_upper=[5.0])
    lp = EconomicLP(problem, N, n, 1)
    assert lp.solve(Ad, Bd, x_nom, u_nom, dx0).success
    bad = u_nom.copy()
    bad[3, 0] = np.nan
    with pytest.raises(FlexILCError, match=r"du\[3, 0\] is NaN"):
        lp.solve(Ad, Bd, x_nom, bad, dx0)
    assert lp.solve(Ad, Bd, x_nom, u_nom, dx0).success  # and the model is still usable
