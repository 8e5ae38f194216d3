"""A default run goes on lap after lap: the path grid is respaced before it folds.

The default discrete AWE run used to stop at lap 1533 (every prediction folded on the
reference path's normals): re-gridding on normals let the grid creep along the path until a
path step at s = 0.925 was 0.11 m between steps of 0.6-0.8 m, and the spline through those
points bent into a 0.37 m hook (docs/long_runs.md). Since the re-grid keeps the LP's own
inputs (docs/own_plant.md) the creep ends earlier and otherwise: without respacing the update
of lap 490 finds the lap running backwards at s = 0.7625 (ds/dt < 0, a PathSpeedError), and
every update after it fails the same way. ``tests/data/awe_lap460_checkpoint.npz`` is the
checkpoint after lap 460 of ``flexilc run --laps 460 --set ilc.path_respacing_ratio=0``
(2026-12-15, main after the re-grid merge), so these tests fly 40 laps from there instead of
490 from the start.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import pytest

from flexilc.cases.awe import AWEParameters, build_awe_case, lap_metrics
from flexilc.config import load_config
from flexilc.core import (
    ConfigurationError,
    ILCSettings,
    respaced_nodes,
    respacing_anchors,
    run_laps,
    spacing_ratios,
    waypoint_box,
)
from flexilc.results import LAPS_COLUMNS, restore_checkpoint
from flexilc.runner import run_to_folder

CHECKPOINT = Path(__file__).parent / "data" / "awe_lap460_checkpoint.npz"
LAP = 460


def _resumed(settings: ILCSettings):
    """The default case with the lap-460 checkpoint restored, as ``--resume`` does."""
    case = build_awe_case(AWEParameters(), settings=settings)
    with np.load(CHECKPOINT) as data:
        state = {key: data[key] for key in data.files}
    assert int(state["lap"]) == LAP
    reference, start = restore_checkpoint(case, state)
    case.ilc.nominal_path = case.path
    return case, reference, start


def _fly(case, reference, start, laps):
    return run_laps(case.simulator, case.ilc, reference, case.initial_state, laps,
                    first_lap=LAP + 1, start=start)


def _nominal_lengths(case, n):
    p = case.path.evaluate(np.arange(n + 1) / n)
    return np.linalg.norm(np.diff(p, axis=0), axis=1)


def test_without_respacing_the_learning_stops_at_lap_490():
    """The defect as the 3000-lap run meets it now: resumed at lap 460 without respacing, the
    update of lap 490 finds the lap running backwards at s = 0.7625, and so does every one
    after it (the same reference flown again): the run goes on, the learning does not (so
    the test below can fail)."""
    case, reference, start = _resumed(ILCSettings(path_respacing_ratio=0.0))
    laps = []
    result = run_laps(case.simulator, case.ilc, reference, case.initial_state, 40,
                      first_lap=LAP + 1, start=start, on_lap=laps.append)
    assert result.completed and result.n_laps == 40
    failed = [lap.index for lap in laps if lap.update is None]
    assert failed == list(range(490, LAP + 41))
    assert all(type(lap.update_error).__name__ == "PathSpeedError"
               and "s=0.7625" in str(lap.update_error) for lap in laps if lap.update is None)


def test_respacing_flies_on_past_lap_490():
    """With the default respacing the same laps fly on: every update succeeds, the first one
    respaces (the grid at s = 0.76 is already 3.2x too fine at lap 460), every next
    reference's steps stay within the trigger of the nominal's spacing, every waypoint node
    stays in its box, and the EAR holds the run's 18.59 of lap 460."""
    settings = ILCSettings()
    assert settings.path_respacing_ratio == 3.0
    case, reference, start = _resumed(settings)
    n = settings.n_steps
    nominal = _nominal_lengths(case, n)
    anchors = respacing_anchors(case.ilc.problem.constraints, n)
    before = spacing_ratios(reference.path.evaluate(np.arange(n + 1) / n), nominal, anchors)
    assert before.min() < 1 / 3  # the creep the checkpoint holds (measured 0.308, s = 0.76)
    laps = []
    result = run_laps(case.simulator, case.ilc, reference, case.initial_state, 40,
                      first_lap=LAP + 1, start=start, on_lap=laps.append)
    assert result.completed and result.n_laps == 40
    assert all(lap.update is not None for lap in laps)
    assert laps[0].update.respaced
    for lap in laps:
        ratios = spacing_ratios(lap.update.state_predicted[:, :2], nominal, anchors)
        assert np.all(np.abs(np.log(ratios)) <= math.log(3.0) + 1e-9)
        # the waypoint nodes keep their boxes (0.25 m, the LP's 0.01 m margin)
        path = lap.update.reference.path
        for s, centre in zip(case.params.waypoints, case.waypoint_centers, strict=True):
            assert np.all(np.abs(path.evaluate(s) - centre) <= 0.25)
    metrics = [lap_metrics(case, lap) for lap in laps]
    # laps.csv's path_respaced: the first update respaced, and not every one does
    assert metrics[0].path_respaced == 1
    assert {m.path_respaced for m in metrics} == {0, 1}
    ears = np.array([m.ear for m in metrics])
    # lap 460 flew 18.5908; the respaced laps keep it (measured 18.580-18.591): none loses
    # more than 0.1 % (the lap-to-lap wobble of the converged run is ~0.01 %)
    assert np.all(ears >= 0.999 * 18.5908) and np.all(ears <= 1.005 * 18.5908), ears


def test_respaced_nodes_against_an_independent_polyline():
    """A straight segment whose third step is 5x too short: the nodes move along the line so
    that every step is within sqrt(3) of the nominal share, the anchors stay, the
    segment keeps its length; a grid within the trigger is left alone (None)."""
    n = 8
    nominal = np.ones(n)
    x = np.concatenate([[0.0], np.cumsum([1, 1, 0.2, 1, 1, 1, 1, 1.0])])
    positions = np.stack([x, np.zeros(n + 1)], axis=1)
    anchors = np.array([0, 4, 8])
    phi = respaced_nodes(positions, nominal, anchors, 3.0)
    assert phi is not None
    assert phi[0] == 0 and phi[4] == pytest.approx(0.5, abs=1e-15) and phi[8] == 1.0
    assert np.all(np.diff(phi) > 0)
    # the new nodes on the polyline, by np.interp of the old grid (independent of the code)
    new_x = np.interp(phi * n, np.arange(n + 1), x)
    steps = np.diff(new_x)
    first = steps[:4] / steps[:4].sum() / 0.25
    assert first.min() == pytest.approx(1 / math.sqrt(3), rel=1e-9)
    assert steps[:4].sum() == pytest.approx(3.2) and steps[4:].sum() == pytest.approx(4.0)
    np.testing.assert_allclose(steps[4:], 1.0)  # the second segment was already even
    assert respaced_nodes(positions, nominal, anchors, 6.0) is None  # 0.2/0.8 vs 1/4: 3.25


def test_respacing_anchors_are_the_constraints_nodes():
    boxes = [waypoint_box(s, [0.0, 0.0], 0.25, [0, 1]) for s in (0.25, 0.5, 0.755)]

    class Ranged:
        s_range = (0.1, 0.9)

    anchors = respacing_anchors([*boxes, Ranged()], 200)
    assert anchors.tolist() == [0, 20, 50, 100, 151, 180, 200]


@pytest.mark.parametrize("value", [1.0, 0.5, -1.0, math.inf, math.nan, "3"])
def test_bad_respacing_ratio_is_refused(value):
    with pytest.raises(ConfigurationError, match="path_respacing_ratio"):
        ILCSettings(path_respacing_ratio=value)


def test_respacing_ratio_config_key(tmp_path):
    config = tmp_path / "c.toml"
    config.write_text("[ilc]\npath_respacing_ratio = 0\n")
    assert load_config(config).ilc.path_respacing_ratio == 0.0
    assert load_config(None).ilc.path_respacing_ratio == 3.0
    assert dataclasses.fields(ILCSettings)[-1].name == "path_respacing_ratio"


def test_respaced_update_is_the_prediction_moved_along_the_path():
    """One update from the checkpoint's lap, respaced and not: the same LP step; the respaced
    states are the unrespaced ones interpolated (np.interp, per column) at the moved nodes, its
    feedforward the unrespaced one at the moved step middles, and the anchors (s = 0, the
    waypoints, s = 1) have not moved."""
    updates, phis = [], []
    for ratio in (0.0, 3.0):
        case, reference, start = _resumed(ILCSettings(path_respacing_ratio=ratio))
        lap = case.simulator.simulate_lap(start.state, reference, start.s_guess, start.lead_in)
        updates.append(case.ilc.update(lap, reference, case.initial_state))
        n = case.ilc.settings.n_steps
        phis.append(respaced_nodes(updates[-1].state_predicted[:, :2], _nominal_lengths(case, n),
                                   respacing_anchors(case.ilc.problem.constraints, n), 3.0))
    plain, respaced = updates
    assert not plain.respaced and respaced.respaced
    np.testing.assert_array_equal(plain.lp.du, respaced.lp.du)
    phi = phis[0]  # where the plain prediction's nodes should move
    assert phis[1] is None  # the respaced prediction is within the trigger
    s = np.arange(n + 1) / n
    for a in (0, 50, 100, 150, 200):
        assert phi[a] == pytest.approx(s[a], abs=1e-12)
    moved = np.column_stack([np.interp(phi, s, col) for col in plain.state_predicted.T])
    np.testing.assert_allclose(respaced.state_predicted, moved, rtol=0, atol=1e-12)
    middles = (np.arange(n) + 0.5) / n
    u_plain = plain.reference.feedforward.values[:, 0]
    query = 0.5 * (phi[1:] + phi[:-1])
    # past the end middles the end values are kept (np.interp clamps), as the re-gridding
    # on normals does: extending the end segments took an input out of the LP's window
    u_moved = np.interp(query, middles, u_plain)
    assert np.any(query < middles[0]) or np.any(query > middles[-1])  # an end moved
    np.testing.assert_allclose(respaced.reference.feedforward.values[:, 0], u_moved, rtol=0,
                               atol=1e-12)
    assert np.max(np.abs(phi - s)) * n > 1  # some node moved by more than a grid step


def test_laps_csv_and_summary_record_the_respacing(tmp_path):
    """laps.csv's path_respaced is the last column (appended) and summary.json counts it; a
    short default run respaces nothing (the first respacing is at lap 1079)."""
    assert LAPS_COLUMNS[-1] == "path_respaced"
    config = load_config(None, laps=3)
    run_to_folder(config, tmp_path / "run")
    with open(tmp_path / "run" / "laps.csv", newline="") as handle:
        rows = list(csv.DictReader(handle))
    assert [r["path_respaced"] for r in rows] == ["0", "0", "0"]
    assert json.loads((tmp_path / "run" / "summary.json").read_text())["path_respacings"] == 0


def test_respacing_never_extrapolates_the_end_inputs():
    """A review's find: the first and last moved step middles can fall outside the old
    ones (phi_1 < 1/N, phi_(N-1) > (N-1)/N) and extrapolating there took the end input past
    the window the re-grid held it in (3e-5 deg past a 1 deg limit). Every moved input is a
    convex combination of two neighbouring ones now: the ends keep the end values."""
    case = build_awe_case(AWEParameters())
    ilc = case.ilc
    n = ilc.settings.n_steps
    phi = np.arange(n + 1, dtype=float) / n
    phi[1], phi[n - 1] = 0.4 / n, (n - 0.4) / n  # first and last steps shortened
    predicted = np.tile(np.linspace(0.0, 1.0, n + 1)[:, None], (1, case.plant.n_states))
    u_next = np.linspace(-1.0, 1.0, n)[:, None]  # a ramp: extrapolation would pass +-1
    _, moved, _ = ilc._respace(phi, predicted, u_next, None)
    assert moved.min() == -1.0 and moved.max() == 1.0
    assert moved[0, 0] == -1.0 and moved[-1, 0] == 1.0
    middles = 0.5 * (phi[1:] + phi[:-1])
    inside = (middles >= ilc.s_steps[0]) & (middles <= ilc.s_steps[-1])
    np.testing.assert_allclose(moved[inside, 0], np.interp(middles[inside], ilc.s_steps,
                                                           u_next[:, 0]), rtol=0, atol=1e-15)


@pytest.mark.parametrize("lengths", [[0.9, 0.1], [1.9, 0.1] * 5])
def test_a_segment_whose_steps_all_clip_is_still_spread_within_the_bound(lengths):
    """A review's find: when every step of a segment clips at a bound (or the rounds run
    out after a rescale), the segment's length was left wrong and the last step took the
    error: [0.9, 0.1] became [1.732, 0.268] x the share (0.268 < 1/3: it triggers again),
    and [1.9, 0.1] x 5 ended with a step of zero length. Now each step is within sqrt(3)
    of its share, the segment keeps its length, and the nodes increase strictly."""
    steps = np.asarray(lengths, dtype=float)
    n = len(steps)
    x = np.concatenate([[0.0], np.cumsum(steps)])
    positions = np.stack([x, np.zeros(n + 1)], axis=1)
    phi = respaced_nodes(positions, np.ones(n), np.array([0, n]), 3.0)
    assert phi is not None and phi[0] == 0.0 and phi[-1] == 1.0
    assert np.all(np.diff(phi) > 0)
    new = np.diff(np.interp(phi * n, np.arange(n + 1), x))  # the new steps, on the line
    assert new.sum() == pytest.approx(steps.sum(), rel=1e-12)
    ratio = new / new.sum() * n
    assert np.all(ratio >= 1 / math.sqrt(3) - 1e-9) and np.all(ratio <= math.sqrt(3) + 1e-9)
