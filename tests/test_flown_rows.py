"""Node rows on the input as it is flown (NodeConstraint ``input_at='flown'``, issue 10): with
linear feedforward interpolation the rows bound ``a . x + b . u_ff(s)`` at every node and at
every step middle, ``u_ff`` the feedforward lookup itself (Feedforward, clamped at the ends);
checked against that lookup evaluated on the LP's predicted inputs, with the state between
nodes interpolated independently (np.interp)."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_allclose

from flexilc.core import (
    ConfigurationError,
    EconomicLP,
    EconomicProblem,
    Feedforward,
    LinearObjective,
    NodeConstraint,
    propagate,
)

N, n, m = 40, 4, 1
FEAS = 1e-6  # HiGHS's primal feasibility tolerance 1e-7, with room for propagate's rounding


def _plant():
    """x_3 follows u as a first-order lag (a heading), x_2 rises with u - x_3 (a speed that
    pays for turning the other way): the objective pushes u away from x_3, so a cap on
    |u - x_3| binds."""
    Ad = np.tile(np.diag([1.0, 1.0, 0.99, 0.6]), (N, 1, 1))
    Bd = np.zeros((N, n, m))
    Bd[:, 3, 0] = 0.4
    Ad[:, 2, 3] = -0.2
    Bd[:, 2, 0] = 0.2
    return Ad, Bd


def _lap(rng, start_offset=0.0):
    """A lap of the plant itself (x^k the response to u^k), u^k a sine; the first input
    ``start_offset`` away from it."""
    u = (0.3 * np.sin(np.linspace(0, 2 * np.pi, N, endpoint=False) + np.pi / N)
         + 0.01 * rng.standard_normal(N))[:, None]
    u[0, 0] += start_offset
    Ad, Bd = _plant()
    x = propagate(Ad, Bd, u, np.array([0.0, 0.0, 0.0, -0.05]))
    return x, u


def _flown_values(x, u, interpolation):
    """``u_ff(s) - x_3(s)`` at the nodes and at the step middles, from the Feedforward
    lookup (the one the laps are flown with) and the states linearly between nodes."""
    ff = Feedforward(u, 0.5 / N, 1.0 / N, interpolation)
    s_nodes = np.arange(N + 1) / N
    s_mid = (np.arange(N) + 0.5) / N
    at_nodes = ff(s_nodes)[:, 0] - x[:, 3]
    at_mid = ff(s_mid)[:, 0] - np.interp(s_mid, s_nodes, x[:, 3])
    return at_nodes, at_mid


def _problem(cap, input_at="flown"):
    row = NodeConstraint([0, 0, 0, -1.0], [1.0], -cap, cap, name="rate", input_at=input_at)
    return EconomicProblem(LinearObjective(np.array([0, 0, 1.0, 0]), [0.0]), [row],
                           du_limit=0.2)


@pytest.mark.parametrize("method", ["sparse", "full"])
def test_linear_rows_bound_the_interpolated_input_at_nodes_and_middles(rng, method):
    Ad, Bd = _plant()
    x_nom, u_nom = _lap(rng)
    cap = 0.08
    lp = EconomicLP(_problem(cap), N, n, m, feedforward_interpolation="linear")
    assert lp.n_node_rows == 2 * N + 1  # N + 1 nodes and N middles
    r = lp.solve(Ad, Bd, x_nom, u_nom, method=method)
    assert r.success
    x = x_nom + propagate(Ad, Bd, r.du)
    nodes, mids = _flown_values(x, u_nom + r.du, "linear")
    assert np.abs(nodes).max() <= cap + FEAS and np.abs(mids).max() <= cap + FEAS
    assert_allclose(np.sort(np.concatenate([nodes, mids])), np.sort(r.row_values),
                    rtol=0, atol=1e-9)
    assert any(a.startswith("rate") for a in r.active_constraints)
    # the held row ('step') is stricter for this lag: the input held over a step meets the
    # state only at its start; the flown rows let the LP use the room (a held value over
    # the cap) and reach a better objective
    assert np.abs(u_nom[:, 0] + r.du[:, 0] - x[:-1, 3]).max() > cap + 1e-3
    held = EconomicLP(_problem(cap, "step"), N, n, m).solve(Ad, Bd, x_nom, u_nom,
                                                          method=method)
    assert held.success and r.objective > held.objective + 1e-4


def test_linear_rows_sparse_equals_full(rng):
    Ad, Bd = _plant()
    x_nom, u_nom = _lap(rng)
    dx0 = np.array([0, 0, 0.01, 0.002])
    out = [EconomicLP(_problem(0.08), N, n, m).solve(Ad, Bd, x_nom, u_nom, dx0, method=meth)
           for meth in ("sparse", "full")]
    assert out[0].success and out[1].success
    assert_allclose(out[0].objective, out[1].objective, rtol=1e-9, atol=1e-9)
    assert_allclose(out[0].du, out[1].du, rtol=0, atol=1e-8)


@pytest.mark.parametrize("method", ["sparse", "full"])
def test_zoh_rows_bound_both_ends_of_each_held_step(rng, method):
    """With a held input the flown rows pair step q's input with the states at both ends of
    the step (2N rows)."""
    Ad, Bd = _plant()
    x_nom, u_nom = _lap(rng)
    cap = 0.08
    lp = EconomicLP(_problem(cap), N, n, m, feedforward_interpolation="zoh")
    assert lp.n_node_rows == 2 * N
    r = lp.solve(Ad, Bd, x_nom, u_nom, method=method)
    assert r.success
    x, u = x_nom + propagate(Ad, Bd, r.du), u_nom + r.du
    assert np.abs(u[:, 0] - x[:-1, 3]).max() <= cap + FEAS
    assert np.abs(u[:, 0] - x[1:, 3]).max() <= cap + FEAS


@pytest.mark.parametrize("method", ["sparse", "full"])
def test_a_start_row_du0_cannot_reach_asks_for_the_nearest(rng, method):
    """The rows at node 0 (fixed start state), step 0's middle and node 1 (moved by du_0 and
    du_1 only): a start over the cap by more than they can mend is relaxed to du_0 at its
    bound; every row from step 1's middle on keeps the cap."""
    Ad, Bd = _plant()
    cap = 0.08
    x_nom, u_nom = _lap(rng, start_offset=0.5)
    r = EconomicLP(_problem(cap), N, n, m).solve(Ad, Bd, x_nom, u_nom, method=method)
    assert r.success
    assert r.du[0, 0] == pytest.approx(-0.2, abs=1e-9)
    x = x_nom + propagate(Ad, Bd, r.du)
    nodes, mids = _flown_values(x, u_nom + r.du, "linear")
    assert nodes[0] > cap + 0.2  # the start, relaxed
    assert np.abs(nodes[2:]).max() <= cap + FEAS and np.abs(mids[1:]).max() <= cap + FEAS


def test_bad_placement_and_interpolation_are_named():
    with pytest.raises(ConfigurationError, match="input_at"):
        NodeConstraint([0, 0, 0, -1.0], [1.0], -1, 1, input_at="middle")
    with pytest.raises(ConfigurationError, match="feedforward_interpolation"):
        EconomicLP(_problem(0.1), N, n, m, feedforward_interpolation="cubic")


def test_awe_turn_rate_rows_bound_the_flown_set_point_on_the_prediction():
    """The AWE case's cap on one update at the 4 deg step: the interpolated set-point's
    commanded rate |u_ff(s) - psi(s)| / tau_psi on the predicted lap is within the cap at
    every node and step middle, and the rows are active (lap 1 flies at most 1.56 rad/s so
    measured, the unconstrained prediction 1.96: a cap of 1.8 binds)."""
    from flexilc.cases.awe import AWEParameters, build_awe_case

    # without the LP's margin, so that the rows are the cap itself
    case = build_awe_case(AWEParameters(du_lim_deg=4.0, turn_rate_max_rad_s=1.8,
                                        turn_rate_margin_rad_s=0.0))
    lap = case.simulator.simulate_lap(case.initial_state, case.initial_reference)
    upd = case.ilc.update(lap, case.initial_reference, case.initial_state)
    assert upd.lp.success
    N_awe = case.ilc.settings.n_steps
    assert case.ilc.lp.n_node_rows == 2 * N_awe + 1
    tau = case.params.tau_psi_s
    x = upd.state_nominal + upd.lp.dx
    u = upd.input_nominal + upd.lp.du
    ff = Feedforward(u, 0.5 / N_awe, 1.0 / N_awe, "linear")
    s_nodes = np.arange(N_awe + 1) / N_awe
    s_mid = (np.arange(N_awe) + 0.5) / N_awe
    rate = np.concatenate([ff(s_nodes)[:, 0] - x[:, 3],
                           ff(s_mid)[:, 0] - np.interp(s_mid, s_nodes, x[:, 3])]) / tau
    assert np.abs(rate).max() <= 1.8 + FEAS
    assert any(a.startswith("turn rate") for a in upd.lp.active_constraints)


def test_the_turn_rate_margin_narrows_the_cap_inside_the_lp_only():
    """turn_rate_margin_rad_s (default 0.1) narrows the LP's rows, by at most half the cap."""
    from flexilc.cases.awe import AWEParameters, physical_constraints
    from flexilc.cases.awe.case import figure_eight_path

    path = figure_eight_path()
    for cap, margin, expected in ((2.0, 0.1, 1.9), (2.0, 0.0, 2.0), (0.1, 0.1, 0.05)):
        params = AWEParameters(turn_rate_max_rad_s=cap, turn_rate_margin_rad_s=margin)
        (row,) = physical_constraints(params, path)
        assert (row.lower, row.upper) == pytest.approx((-expected, expected), abs=1e-15)
    with pytest.raises(ConfigurationError, match="turn_rate_margin_rad_s"):
        AWEParameters(turn_rate_max_rad_s=2.0, turn_rate_margin_rad_s=-0.1)


@pytest.mark.parametrize(("mode", "tolerance"), [("discrete", 0.02), ("continuous", 0.01)])
def test_flown_turn_rate_stays_within_the_cap_on_a_short_run(tmp_path, mode, tolerance):
    """Six laps of examples/configs/turn_rate_corridor.toml at objective 'ear' with the trust
    region: the turn rate actually flown (laps.csv, feedback included, every sample) stays
    within the 2 rad/s cap + a tolerance. The LP's cap is 1.9 rad/s (turn_rate_margin_rad_s
    0.1): the flown heading misses the predicted one by up to ~0.9 deg on the large early
    steps (0.015 rad / tau_psi = 0.15 rad/s), the feedback adds at most 0.03 rad/s; with the
    margin the worst of 30 discrete laps flew 2.0009 rad/s (without it 2.152), so discrete
    0.02 rad/s. Continuous 0.01 rad/s: the rows hold on the whole prediction, the open-loop
    transient of the start deviation included (widened by it only where no du can keep
    them, EconomicLP._widen_if_infeasible): at most 1.997 rad/s over 100 laps; when the
    transient widened every row, lap 5 flew 2.185 just after s = 0 (tests/test_continuous.py).
    Without the rows (corridor alone) lap 6 flies 9.8 rad/s."""
    import csv
    from pathlib import Path

    from flexilc.config import load_config
    from flexilc.runner import run_to_folder

    path = Path(__file__).parent.parent / "examples" / "configs" / "turn_rate_corridor.toml"
    config = load_config(path, overrides=["ilc.objective=ear", "ilc.step_rule=trust_region"],
                         laps=6, mode=mode)
    outcome = run_to_folder(config, tmp_path / "run")
    assert outcome.result.error is None
    with open(tmp_path / "run" / "laps.csv") as handle:
        rows = list(csv.DictReader(handle))
    assert len(rows) == 6
    assert max(float(r["max_turn_rate_rad_s"]) for r in rows) <= 2.0 + tolerance
    assert all(int(r["waypoints_inside"]) == 4 for r in rows)


def test_a_continuous_start_row_is_not_widened_by_the_start_deviation(rng):
    """The row at node 0 is on the start state itself (x^k_0 + dx_0 in continuous
    operation), the first set-point the next lap flies: it holds with dx_0 included when
    du_0 can reach it, unlike the later rows, which the open-loop transient may push
    outward."""
    Ad, Bd = _plant()
    x_nom, u_nom = _lap(rng)
    cap = 0.08
    # start heading 0.2 below: u_0 must follow it down (the objective pushes u - x_3 up,
    # which the transient would allow on this side)
    dx0 = np.array([0.0, 0.0, 0.0, -0.2])
    for method in ("sparse", "full"):
        r = EconomicLP(_problem(cap), N, n, m).solve(Ad, Bd, x_nom, u_nom, dx0, method)
        assert r.success
        start = u_nom[0, 0] + r.du[0, 0] - (x_nom[0, 3] + dx0[3])
        assert abs(start) <= cap + FEAS
        assert abs(u_nom[0, 0] - x_nom[0, 3] - dx0[3]) > cap + 0.05  # not by luck
