"""The code debt of the speed task: one HiGHS retry for every LP solve, the fixed-time LP
with input-rate rows.

The retry is seen by making the LP's kept-alive HiGHS model stop without a verdict (its
``run`` does nothing: the model was changed, so its status is 'Not Set', what HiGHS gave
warm-started from the last lap's basis with node rows where a fresh model is 'Optimal').
"""

from __future__ import annotations

import highspy
import numpy as np
import pytest
from numpy.testing import assert_allclose

from flexilc.core import (
    EconomicLP,
    EconomicProblem,
    LinearObjective,
    terminal_window,
    waypoint_box,
)
from flexilc.core import economic_lp as economic_lp_module

N, n, m = 40, 4, 1


def _lap(rng):
    Ad = 0.98 * np.eye(n) + 0.03 * rng.standard_normal((N, n, n))
    Bd = 0.1 * rng.standard_normal((N, n, m))
    return Ad, Bd, rng.standard_normal((N + 1, n)), rng.standard_normal((N, m))


def _problem(x_nom):
    boxes = [waypoint_box(s, x_nom[round(s * N), :2], 0.05, (0, 1), name=f"wp{s}")
             for s in (0.25, 0.5, 0.75)]
    return EconomicProblem(LinearObjective(state_weights=np.array([0.0, 0.0, 1.0, 0.0])),
                           boxes + [terminal_window(3, x_nom[N, 3] - 0.02, x_nom[N, 3] + 0.02)],
                           du_limit=0.1)


def _stall_the_kept_model(monkeypatch, lp):
    """Make the model ``lp`` keeps alive return from every run without a verdict."""
    kept = lp._highs
    run = economic_lp_module._QuietHighs.run
    stalled = []

    def maybe_stall(self):
        if self is kept:
            stalled.append(1)
            return highspy.HighsStatus.kOk
        return run(self)

    monkeypatch.setattr(economic_lp_module._QuietHighs, "run", maybe_stall)
    return stalled


@pytest.mark.parametrize("method", ["sparse", "adjoint"])
def test_an_lp_without_verdict_is_solved_again_from_a_fresh_model(monkeypatch, method):
    rng = np.random.default_rng(7)
    Ad, Bd, x_nom, u_nom = _lap(rng)
    problem = _problem(x_nom)
    lp = EconomicLP(problem, N, n, m)
    assert lp.solve(Ad, Bd, x_nom, u_nom, method=method).success
    # the next lap: a little different, solved warm by a model that stops without verdict
    Ad2, x2 = Ad + 1e-3 * rng.standard_normal(Ad.shape), x_nom + 1e-3
    stalled = _stall_the_kept_model(monkeypatch, lp)
    result = lp.solve(Ad2, Bd, x2, u_nom, method=method)
    assert stalled  # the kept model was run (and stopped without verdict)
    assert result.status == "Optimal" and result.success
    reference = EconomicLP(problem, N, n, m).solve(Ad2, Bd, x2, u_nom, method=method)
    assert reference.success
    # the same LP solved by another model: the same optimum (HiGHS's tolerance 1e-7)
    assert_allclose(result.du, reference.du, atol=1e-7)
    assert result.objective == pytest.approx(reference.objective, abs=1e-7)


def test_fixed_time_lp_keeps_the_input_rate_rows_on_its_time_grid():
    from flexilc.cases.awe import build_awe_case
    from flexilc.config import load_config
    from flexilc.core import FixedTimeILC, run_fixed_time_laps

    rate_deg_s = 60.0  # binds: the pursuit's lap 1 turns at up to ~90 deg/s
    config = load_config(None, [f"constraints.heading_rate_max_deg_s={rate_deg_s}"])
    case = build_awe_case(config.params)
    ilc = FixedTimeILC(case.plant, case.ilc.problem, case.ilc.settings.n_steps)
    updates = []
    result = run_fixed_time_laps(case.simulator, ilc, case.initial_reference,
                                 case.initial_state, 4, "discrete",
                                 on_lap=lambda lap: updates.append(lap.update))
    assert result.completed, result.error
    t_mid = ilc.schedule.step_middles  # the time grid's step middles (s)
    rate = np.radians(rate_deg_s)
    binding = 0
    for update in updates:
        assert update.lp.success
        assert any(name.startswith("heading rate") for name in update.lp.row_names)
        # brute force on the solved LP: the next feedforward's steps against the rate times
        # the time between them (or the lap's own faster rate there, as in flexible time)
        u_next = update.input_nominal[:, 0] + update.lp.du[:, 0]
        allowed = np.maximum(rate * np.diff(t_mid), np.abs(np.diff(update.input_nominal[:, 0])))
        change = np.abs(np.diff(u_next))
        assert np.all(change <= allowed + 1e-7)  # HiGHS's feasibility tolerance
        binding += int(np.sum(change > allowed - 1e-7))
    assert binding > 0  # the rows bind somewhere: they shape the solution
