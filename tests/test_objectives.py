"""Objectives linearised every lap (issue 10 item 2): the lap time T = int ds / (ds/dt) and a
time average (the AWE case's EAR), each checked against finite differences of the same
functional computed here from the states, against the flown lap, and through the LP."""

from __future__ import annotations

import numpy as np
import pytest

from conftest import kite_dynamics, kite_plant, states_near_path
from flexilc.core import (
    ConfigurationError,
    EconomicLP,
    EconomicProblem,
    LapTimeObjective,
    PathSpeedError,
    TimeAverageObjective,
    propagate,
)

N = 50


def _rate(path, x, u, s):
    """ds/dt of eq. (6) written out here: (r_dot . p') / (|p'|^2 - (r - p) . p'')."""
    f = kite_dynamics(x, u)
    p, t, k = path.evaluate(s), path.evaluate(s, 1), path.evaluate(s, 2)
    return np.sum(f[:, :2] * t, axis=1) / (np.sum(t * t, axis=1)
                                           - np.sum((x[:, :2] - p) * k, axis=1))


def _lap_time(path, x, u, s):
    """Trapezoid over each path step with the step's held input at both ends."""
    ds = np.diff(s)
    return float(np.sum(0.5 * ds * (1.0 / _rate(path, x[:-1], u, s[:-1])
                                    + 1.0 / _rate(path, x[1:], u, s[1:]))))


def _par(x, u):
    v = x[:, 2]
    value = ((16.0 + v**2) / 16.0) ** 1.5
    grad = np.zeros_like(x)
    grad[:, 2] = 3.0 * v / 16.0 * np.sqrt((16.0 + v**2) / 16.0)
    return value, grad, np.zeros_like(u)


def _average(path, x, u, s):
    ds = np.diff(s)
    h0, h1 = _par(x[:-1], u)[0], _par(x[1:], u)[0]
    w0, w1 = 1.0 / _rate(path, x[:-1], u, s[:-1]), 1.0 / _rate(path, x[1:], u, s[1:])
    return float(np.sum(0.5 * ds * (h0 * w0 + h1 * w1)) / np.sum(0.5 * ds * (w0 + w1)))


def _lap(rng, fig8):
    s = np.linspace(0.0, 1.0, N + 1)
    x = states_near_path(fig8, s, rng)
    u = (x[:-1, 3] + rng.uniform(-0.1, 0.1, N))[:, None]
    return s, x, u


@pytest.mark.parametrize("kind", ["lap_time", "ear"])
def test_gradient_matches_finite_differences(rng, fig8, kind):
    s, x, u = _lap(rng, fig8)
    plant = kite_plant()
    if kind == "lap_time":
        objective, exact = LapTimeObjective(), _lap_time
    else:
        objective, exact = TimeAverageObjective(_par), _average
    lin = objective.linearize(plant, fig8, s, x, u)
    assert lin.value == pytest.approx(exact(fig8, x, u, s), rel=1e-12)
    # central differences in 6 random directions of (x, u): error O(h^2) ~ 1e-10 relative;
    # the directional derivative is O(1): 1e-6 relative is far above the error
    h = 1e-5
    for _ in range(6):
        dx, du = rng.standard_normal(x.shape), rng.standard_normal(u.shape)
        fd = (exact(fig8, x + h * dx, u + h * du, s)
              - exact(fig8, x - h * dx, u - h * du, s)) / (2 * h)
        linear = np.sum(lin.state_weights * dx) + np.sum(lin.input_weights * du)
        assert linear == pytest.approx(fd, rel=1e-6, abs=1e-9)


def test_input_weights_of_a_plant_whose_position_rate_depends_on_the_input(rng, fig8):
    """r_dot = v (cos, sin)(psi + 0.2 u): ds/dt depends on u, so the lap time has input
    weights; checked by finite differences in u alone."""
    from flexilc.core import Plant

    def f(x, u):
        out = kite_dynamics(x, u)
        ang = x[..., 3] + 0.2 * u[..., 0]
        out[..., 0], out[..., 1] = x[..., 2] * np.cos(ang), x[..., 2] * np.sin(ang)
        return out

    plant = Plant(f, 4, 1, (0, 1))
    s, x, u = _lap(rng, fig8)

    def lap_time(uu):
        def rate(xx, uq, sq):
            ff = f(xx, uq)
            p, t, k = fig8.evaluate(sq), fig8.evaluate(sq, 1), fig8.evaluate(sq, 2)
            return np.sum(ff[:, :2] * t, 1) / (np.sum(t * t, 1) - np.sum((xx[:, :2] - p) * k, 1))
        return float(np.sum(0.5 * np.diff(s) * (1 / rate(x[:-1], uu, s[:-1])
                                                + 1 / rate(x[1:], uu, s[1:]))))

    lin = LapTimeObjective().linearize(plant, fig8, s, x, u)
    assert np.abs(lin.input_weights).max() > 1e-4
    du = rng.standard_normal(u.shape)
    h = 1e-6
    fd = (lap_time(u + h * du) - lap_time(u - h * du)) / (2 * h)
    assert np.sum(lin.input_weights * du) == pytest.approx(fd, rel=1e-6)


def test_lap_objectives_through_the_lp_predict_their_change(rng, fig8):
    """The LP's predicted change of the lap time (a linear function of du through the lifted
    model) equals the exact change of the discrete lap time at x^k + dx to second order."""
    from flexilc.core import path_jacobians, zoh_discretize

    plant = kite_plant()
    s, x, u = _lap(rng, fig8)
    mid = 0.5 * (s[:-1] + s[1:])
    # the step middles between the nodes, the heading on its branch (averaged across the
    # +-pi cut it would point backwards, where path_jacobians finds ds/dt < 0)
    xu = x.copy()
    xu[:, 3] = np.unwrap(x[:, 3])
    A, B = path_jacobians(plant, fig8, 0.5 * (xu[:-1] + xu[1:]), u, mid)
    Ad, Bd = zoh_discretize(A, B, 1.0 / N)
    objective = LapTimeObjective()
    lin = objective.linearize(plant, fig8, s, x, u)
    for method in ("adjoint", "sparse", "full"):
        lp = EconomicLP(EconomicProblem(objective, du_limit=1e-7), N, 4, 1)
        r = lp.solve(Ad, Bd, x, u, method=method,
                     objective_weights=(lin.state_weights, lin.input_weights))
        assert r.success
        dx = propagate(Ad, Bd, r.du)
        exact = _lap_time(fig8, x + dx, u + r.du, s) - lin.value
        assert exact < 0  # minimised: the lap gets shorter
        # this random lap amplifies du strongly along s; at 1e-7 rad the change is linear:
        # the second-order remainder is below 1 % of it
        assert r.objective == pytest.approx(exact, rel=2e-2)
    with pytest.raises(ConfigurationError, match="objective_weights"):
        EconomicLP(EconomicProblem(objective, du_limit=1e-3), N, 4, 1).solve(Ad, Bd, x, u)


def test_bad_objectives_are_named():
    with pytest.raises(ConfigurationError, match="sense"):
        LapTimeObjective(sense="fastest")
    with pytest.raises(ConfigurationError, match="integrand"):
        TimeAverageObjective("par")
    with pytest.raises(ConfigurationError, match="sense"):
        TimeAverageObjective(_par, sense="up")


def test_non_positive_path_rate_is_named(rng, fig8):
    s, x, u = _lap(rng, fig8)
    x[10, 3] += np.pi  # flying backwards at node 10: ds/dt < 0
    with pytest.raises(PathSpeedError, match="ds/dt") as caught:
        LapTimeObjective().linearize(kite_plant(), fig8, s, x, u)
    assert caught.value.sigma < 0 and caught.value.s == pytest.approx(s[10])


# ---- the AWE case -----------------------------------------------------------------------

@pytest.mark.parametrize("objective", ["lap_time", "ear"])
def test_awe_objective_value_is_the_flown_lap(objective):
    """The discrete functional of lap 1 on the 200-step grid against the flown lap's time and
    EAR (RK4 at 5 ms): within 0.2 % (trapezoid error of a 0.07 s path step)."""
    from flexilc.cases.awe import AWEParameters, build_awe_case, energy_augmentation_ratio

    case = build_awe_case(AWEParameters(objective=objective))
    lap = case.simulator.simulate_lap(case.initial_state, case.initial_reference)
    upd = case.ilc.update(lap, case.initial_reference, case.initial_state)
    flown = (lap.lap_time if objective == "lap_time" else
             energy_augmentation_ratio(lap.time, lap.state[:, 2], case.params.wind_mps))
    assert upd.nominal_objective == pytest.approx(flown, rel=2e-3)
    assert case.ilc.problem.objective.sense == ("minimize" if objective == "lap_time"
                                                else "maximize")
    # the prediction moves the objective the right way
    assert (upd.predicted_objective - upd.nominal_objective) * (
        -1 if objective == "lap_time" else 1) > 0


@pytest.mark.parametrize("objective", ["lap_time", "ear"])
def test_awe_learning_improves_the_chosen_objective(objective):
    from flexilc.cases.awe import AWEParameters, lap_metrics, run_awe

    case, result = run_awe(AWEParameters(objective=objective), laps=4)
    assert result.error is None
    rows = [lap_metrics(case, lap) for lap in result.laps]
    if objective == "lap_time":
        assert rows[-1].lap_time_s < rows[0].lap_time_s - 0.3
    else:
        assert rows[-1].ear > rows[0].ear + 0.3
    assert all(r.waypoints_inside == 4 for r in rows)

