"""The tube-OCP update as an option (issue 9; flexilc.core.TubeILC, cases/awe/tube.py):
its keys refused when bad, the fallback to the LP recorded in laps.csv, the tube solution
checked against its own constraints, the corridor bands against the path, determinism and
resume. Short runs at a coarse grid (40 intervals, 0.2-0.4 s a solve)."""

import csv
import math

import numpy as np
import pytest

pytest.importorskip("casadi")

from flexilc.cases.awe import AWEParameters, build_awe_case  # noqa: E402
from flexilc.cases.awe.tube import awe_tube_maps, corridor_bands  # noqa: E402
from flexilc.config import load_config  # noqa: E402
from flexilc.core import (  # noqa: E402
    ConfigurationError,
    ILCSettings,
    NodeBand,
    TubeSettings,
    rk4_rollout,
)
from flexilc.core import tube_update as tube_module  # noqa: E402
from flexilc.runner import build_run, run_to_folder  # noqa: E402

# a short continuous run whose laps 3.. are updated by the tube (N = 40: fast solves)
_TUBE = ['run.mode="continuous"', 'ilc.objective="ear"', "ilc.tube_radius_m=0.5",
         "ilc.tube_start_lap=3", "ilc.tube_intervals=40", "ilc.tube_corridor_m=8"]


def _laps(out):
    with open(out / "laps.csv", newline="") as handle:
        return list(csv.DictReader(handle))


def _without_time(rows):
    return [{k: v for k, v in r.items() if k != "update_ms"} for r in rows]


# -- the keys ----------------------------------------------------------------------------

@pytest.mark.parametrize("item, named", [
    ("ilc.tube_radius_m=-0.1", "ilc.tube_radius_m"),
    ("ilc.tube_corridor_m=-1", "ilc.tube_corridor_m"),
    ("ilc.tube_max_solve_s=0", "ilc.tube_max_solve_s"),
    ("ilc.tube_start_lap=0", "ilc.tube_start_lap"),
    ("ilc.tube_intervals=4", "ilc.tube_intervals"),
    ("ilc.tube_correct=1", "ilc.tube_correct"),
    ('ilc.tube_centre_on_miss="yes"', "ilc.tube_centre_on_miss"),
    ("ilc.tube_radius_m=nan", "ilc.tube_radius_m"),
])
def test_a_bad_tube_key_is_refused_by_name(item, named):
    with pytest.raises(ConfigurationError, match=named.replace(".", r"\.")):
        load_config(None, [item])


def test_the_tube_needs_the_flexible_time_method_and_casadi(monkeypatch):
    with pytest.raises(ConfigurationError, match=r"ilc\.tube_radius_m.*run\.method"):
        load_config(None, ["ilc.tube_radius_m=0.25", 'run.method="feedback_only"'])
    monkeypatch.setitem(__import__("sys").modules, "casadi", None)  # not installed
    with pytest.raises(ConfigurationError, match=r"ilc\.tube_radius_m.*flexilc\[optimal\]"):
        load_config(None, ["ilc.tube_radius_m=0.25"])
    assert load_config(None, []).tube_radius_m == 0.0  # off: casadi not needed


def test_the_keys_round_trip_through_config_toml(tmp_path):
    config = load_config(None, _TUBE + ["ilc.tube_correct=false"])
    (tmp_path / "c.toml").write_text(config.to_toml())
    again = load_config(tmp_path / "c.toml")
    assert again == config and again.tube_correct is False and again.tube_radius_m == 0.5


@pytest.mark.parametrize("kwargs", [dict(radius=0.0), dict(radius=math.inf),
                                    dict(radius=0.2, start_lap=0),
                                    dict(radius=0.2, max_solve_s=-1.0)])
def test_core_settings_refuse_out_of_range(kwargs):
    with pytest.raises(ConfigurationError, match="tube"):
        TubeSettings(**kwargs)


def test_a_band_refuses_a_normal_that_is_not_unit():
    with pytest.raises(ConfigurationError, match="unit length"):
        NodeBand(np.zeros((3, 2)), np.ones((3, 2)), 1.0, (0, 1))
    with pytest.raises(ConfigurationError, match="half-width"):
        NodeBand(np.zeros((3, 2)), np.tile([1.0, 0.0], (3, 1)), 0.0, (0, 1))


# -- the corridor bands ------------------------------------------------------------------

def test_corridor_bands_are_the_normal_distance_to_the_path():
    case = build_awe_case(AWEParameters())
    s = np.linspace(0.0, 1.0, 41)
    points = case.path.evaluate(s)
    tangent = case.path.evaluate(s, 1)
    tangent /= np.linalg.norm(tangent, axis=1)[:, None]
    normal = np.column_stack([-tangent[:, 1], tangent[:, 0]])
    centre = points + 3.0 * normal  # 3 m to the left of the path everywhere
    (band,) = corridor_bands(case, centre, half_width=5.0)
    # the feet are the path points the centre was built from (to the projection's 1e-6)
    np.testing.assert_allclose(band.point, points, atol=1e-5)
    np.testing.assert_allclose(np.abs(np.einsum("ij,ij->i", centre - band.point, band.normal)),
                               3.0, atol=1e-5)
    assert np.all(band.half_width == 5.0)


# -- the update in a run -----------------------------------------------------------------

@pytest.fixture(scope="module")
def tube_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("tube") / "run"
    run_to_folder(load_config(None, _TUBE + ["run.laps=5"]), out)
    return out


def test_the_tube_updates_from_its_start_lap_and_is_recorded(tube_run):
    rows = _laps(tube_run)
    assert len(rows) == 5
    assert [r["tube_update"] for r in rows] == ["0", "0", "1", "1", "1"]
    # laps.csv's tube_status: empty before the tube's start, IPOPT's status when it solved
    assert [r["tube_status"] for r in rows[:2]] == ["", ""]
    assert {r["tube_status"] for r in rows[2:]} == {"Solve_Succeeded"}
    summary = __import__("json").loads((tube_run / "summary.json").read_text())
    assert summary["tube_updates"] == 3
    # the tube's reference is the solution's: its feedforward on the LP's grid
    ff = np.loadtxt(tube_run / "iterations.csv", delimiter=",", skiprows=1)
    assert np.sum(ff[:, 0] == 5) == 200


def test_same_config_same_numbers(tube_run, tmp_path):
    run_to_folder(load_config(None, _TUBE + ["run.laps=5"]), tmp_path / "again")
    assert _without_time(_laps(tmp_path / "again")) == _without_time(_laps(tube_run))


def test_resume_gives_the_uninterrupted_numbers(tube_run, tmp_path):
    out = tmp_path / "resumed"
    run_to_folder(load_config(None, _TUBE + ["run.laps=4"]), out)  # stopped after lap 4
    run_to_folder(None, out, how="resume", laps=5)
    assert _without_time(_laps(out)) == _without_time(_laps(tube_run))


def test_an_infeasible_tube_falls_back_to_the_lp(tmp_path):
    # a tube of 0.1 mm about a flown lap (not a lap of the model's RK4 grid) is infeasible
    config = load_config(None, _TUBE + ["run.laps=4", "ilc.tube_radius_m=0.0001"])
    outcome = run_to_folder(config, tmp_path / "fallback")
    rows = _laps(tmp_path / "fallback")
    assert outcome.result.completed and len(rows) == 4
    assert [r["tube_update"] for r in rows] == ["0"] * 4
    step = outcome.result.laps[-1].update.tube
    assert not step.used and "IPOPT" in step.status and step.solve_s > 0
    # the update is the LP's: the same reference as without the tube (the LP is solved alike)
    plain = run_to_folder(load_config(None, _TUBE[:2] + ["run.laps=4"]), tmp_path / "lp")
    np.testing.assert_array_equal(outcome.result.laps[-1].update.reference.feedforward.values,
                                  plain.result.laps[-1].update.reference.feedforward.values)
    # and the time the tube took is in the update's
    assert float(rows[-1]["update_ms"]) >= 1e3 * step.solve_s


def test_a_solve_past_its_time_limit_falls_back(tmp_path):
    config = load_config(None, _TUBE + ["run.laps=3", "ilc.tube_max_solve_s=0.001"])
    outcome = run_to_folder(config, tmp_path / "slow")
    step = outcome.result.laps[-1].update.tube
    assert not step.used and "CpuTime" in step.status
    assert _laps(tmp_path / "slow")[-1]["tube_update"] == "0"
    # the reason is in laps.csv, as the update recorded it (one line, no commas)
    assert _laps(tmp_path / "slow")[-1]["tube_status"] == step.status.replace(",", ";")
    assert "CpuTime" in _laps(tmp_path / "slow")[-1]["tube_status"]


def test_the_tube_solution_meets_its_constraints(monkeypatch):
    """The NLP's solution of a tube update, checked independently of IPOPT: every node
    within the radius of the centre, inside the shifted boxes at the phase ends, inside the
    corridor bands, and its controls integrated by numpy RK4 give its nodes."""
    solved = []
    real = tube_module.solve_optimal_lap

    def spy(problem, guess, **kwargs):
        solved.append((problem, real(problem, guess, **kwargs)))
        return solved[-1][1]

    monkeypatch.setattr(tube_module, "solve_optimal_lap", spy)
    config = load_config(None, _TUBE + ["run.laps=4"])
    case, simulator, ilc = build_run(config)
    from flexilc.core import run_laps
    result = run_laps(simulator, ilc, case.initial_reference, case.initial_state, 4,
                      "continuous")
    assert result.completed and len(solved) == 2
    for problem, solution in solved:
        assert solution.success
        (tube,) = problem.tubes
        gap = np.linalg.norm(solution.state[:, :2] - tube.centre, axis=1)
        assert gap.max() <= tube.radius * (1 + 1e-6)  # IPOPT's tolerance, 1e-8 absolute
        ends = np.cumsum(problem.intervals)
        for box, k in zip(problem.boundaries, ends, strict=True):
            assert np.all(solution.state[k, :2] >= np.array(box.lower) - 1e-6)
            assert np.all(solution.state[k, :2] <= np.array(box.upper) + 1e-6)
        (band,) = problem.bands
        across = np.einsum("ij,ij->i", solution.state[:, :2] - band.point, band.normal)
        assert np.all(np.abs(across) <= band.half_width + 1e-6)
        from flexilc.cases.awe.tube import numpy_turn_rate_dynamics
        # 2 RK4 steps an interval in the NLP; numpy RK4 of the same controls: same nodes
        _, X, _ = rk4_rollout(numpy_turn_rate_dynamics(case), solution.state[0],
                              solution.control, np.diff(solution.time), 2)
        np.testing.assert_allclose(X[::2], solution.state, atol=1e-5)


def test_the_maps_use_the_known_actuator_and_the_margin():
    params = AWEParameters(model_heading_saturation_deg=12.0,
                           model_heading_rate_max_deg_s=120.0, waypoint_margin_m=0.05)
    case = build_awe_case(params, settings=ILCSettings(inner_iterations=1))
    maps = awe_tube_maps(case, "continuous", "ear", 40)
    cap = math.radians(12.0) / params.tau_psi_s  # |u - psi| <= 12 deg
    assert maps.problem.input_bounds == pytest.approx((-cap, cap))
    assert maps.problem.rate_constraints[0].max_rate == pytest.approx(math.radians(120.0))
    box = maps.problem.boundaries[0]
    centre = case.waypoint_centers[0]
    np.testing.assert_allclose(box.upper, centre + 0.25 - 0.05)
    assert maps.bands is None


def test_a_lap_outside_the_corridor_is_no_centre(tmp_path):
    # the LP's laps fly 1-3 m off the path by lap 3: a 0.5 m corridor has them outside, so
    # the first tube solve draws its centre in by half the radius, and the next ones are
    # centred on that plan (inside the corridor's bands), not on the flown lap
    config = load_config(None, _TUBE[:-1] + ["run.laps=5", "ilc.tube_corridor_m=0.5"])
    case, simulator, ilc = build_run(config)
    from flexilc.core import run_laps
    result = run_laps(simulator, ilc, case.initial_reference, case.initial_state, 5,
                      "continuous")
    steps = [lap.update.tube for lap in result.laps[2:]]
    assert all(step.used for step in steps)
    assert steps[0].centre == "flown" and {s.centre for s in steps[1:]} == {"plan"}


def test_a_lap_the_lp_cannot_update_is_still_the_tubes(tmp_path):
    """An infeasible LP (made so here: the LP's update raises on lap 4) no longer stops
    the learning: the tube's solve is the update, with the LP's unsolved outcome recorded."""
    from flexilc.core import InfeasibleUpdateError, run_laps

    config = load_config(None, _TUBE + ["run.laps=5"])
    case, simulator, ilc = build_run(config)
    real, seen = ilc.ilc.update, {}

    def failing(lap, reference, *args, **kwargs):
        update = real(lap, reference, *args, **kwargs)
        if ilc.laps_seen >= 4:
            seen[ilc.laps_seen] = update.lp
            raise InfeasibleUpdateError("made infeasible", result=update.lp)
        return update

    ilc.ilc.update = failing
    result = run_laps(simulator, ilc, case.initial_reference, case.initial_state, 5,
                      "continuous")
    assert result.completed
    assert 4 in seen and result.laps[3].update.lp is seen[4]
    assert result.laps[4].update.lp.status != "Optimal"  # lap 5's own LP: infeasible
    for lap in result.laps[3:]:
        assert lap.update.tube.used
        assert math.isnan(lap.update.nominal_objective)
        np.testing.assert_allclose(lap.update.state_nominal[:, :2],
                                   lap.update.state_predicted[:, :2], atol=1.5)
    # before the tube's start an infeasible LP raises as without the tube
    ilc.laps_seen = -10
    with pytest.raises(InfeasibleUpdateError):
        ilc.update(result.laps[-1].trajectory, result.laps[-1].reference)


def test_the_tube_in_discrete_operation(tmp_path):
    # from the fixed start state, the lap's end in the final-heading window (the discrete
    # best-lap problem); its first solve, from lap 2, is infeasible and falls back
    config = load_config(None, ['ilc.objective="ear"', "run.laps=4", "ilc.tube_radius_m=0.5",
                                "ilc.tube_start_lap=2", "ilc.tube_intervals=40"])
    outcome = run_to_folder(config, tmp_path / "discrete")
    rows = _laps(tmp_path / "discrete")
    assert outcome.result.completed
    assert [r["tube_update"] for r in rows] == ["0", "0", "1", "1"]
    assert all(r["waypoints_inside"] == "4" for r in rows)
    assert float(rows[-1]["ear"]) > float(rows[1]["ear"])


def test_when_both_updates_fail_the_error_names_both(tmp_path):
    """An infeasible LP and a failed tube solve on the same lap: the run's error carries the
    LP's reason and the tube's (made to fail here by a tube of 0.1 mm, which no lap of the
    model's grid meets)."""
    from flexilc.core import InfeasibleUpdateError, run_laps

    config = load_config(None, _TUBE + ["run.laps=3", "ilc.tube_radius_m=0.0001",
                                        "ilc.tube_start_lap=2"])
    case, simulator, ilc = build_run(config)
    real = ilc.ilc.update

    def failing(lap, reference, *args, **kwargs):
        update = real(lap, reference, *args, **kwargs)
        if ilc.laps_seen < 2:  # lap 1's update is the LP's alone
            return update
        raise InfeasibleUpdateError("made infeasible", result=update.lp)

    ilc.ilc.update = failing
    result = run_laps(simulator, ilc, case.initial_reference, case.initial_state, 3,
                      "continuous")
    assert isinstance(result.error, InfeasibleUpdateError)
    message = str(result.error)
    assert message.startswith("made infeasible; the tube update failed too: ")
    assert "TubeFailure: IPOPT" in message
    assert result.error.result is not None
    assert len(result.laps) == 2  # lap 2's update failed both ways: the run stopped there
