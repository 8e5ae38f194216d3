"""Issue 9, every moderate disturbance at once: examples/robustness_all.toml (the proximal
step) keeps the worst waypoint pass below twice the box where the fixed step does not.

Both controllers fly the same world (seed 0: the same gusts, noise, mismatch and wind),
30 continuous laps, which hold the fixed step's worst pass of the 100-lap run (lap 18,
0.693 m from the waypoint centre; docs/robustness.md). The miss is the flown lap's
closest approach to the waypoint centre, from the true states (robustness.py's
``worst_box_miss_m``), not a number the controller reports.
"""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

from flexilc.config import load_config
from flexilc.robustness import run_scenario

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"


def test_the_example_is_the_actuator_controller_with_the_proximal_step():
    actuator = load_config(EXAMPLES / "robustness_actuator.toml")
    together = load_config(EXAMPLES / "robustness_all.toml")
    changed = replace(actuator.params, step_rule="proximal", du_lim_deg=2.0,
                      step_du_min_deg=2.0, waypoint_margin_m=0.05)
    assert together.params == changed
    assert together.ilc == actuator.ilc and together.logged_input == "applied"
    assert together.on_update_error == actuator.on_update_error == "keep_feedforward"


def test_all_moderate_worst_pass_below_twice_the_box_with_the_proximal_step():
    fixed = run_scenario(load_config(EXAMPLES / "robustness_actuator.toml"), "all",
                         "moderate", 0, 30).row
    proximal = run_scenario(load_config(EXAMPLES / "robustness_all.toml"), "all",
                            "moderate", 0, 30).row
    for row in (fixed, proximal):
        assert row["laps_completed"] == 30 and row["stopped_reason"] == "completed"
    # twice the box: 0.5 m from the centre (a pass through a box is within 0.354 m)
    assert fixed["worst_box_miss_m"] > 0.5  # measured 0.693 m (lap 18)
    assert proximal["worst_box_miss_m"] < 0.4  # measured 0.320 m over 100 laps
    assert proximal["box_violations"] < fixed["box_violations"]
    assert proximal["ear_gain_pct"] > 0.0  # it still learns
    assert math.isfinite(proximal["max_prediction_error_m"])  # updates solved


def test_the_known_actuator_example_is_that_controller_one_sided_with_a_margin():
    known = load_config(EXAMPLES / "robustness_known_actuator.toml")
    together = load_config(EXAMPLES / "robustness_known_actuator_all.toml")
    assert together.params == replace(known.params, waypoint_margin_m=0.05)
    assert together.ilc == replace(known.ilc, model_saturation="one_sided")
    assert (together.logged_input, together.lap_filter_hz, together.on_update_error) == (
        known.logged_input, known.lap_filter_hz, known.on_update_error)


def test_all_moderate_with_the_known_actuator_keeps_the_worst_pass_below_twice_the_box():
    """The same world, 30 laps, with the actuator known to the model (one-sided saturation,
    5 cm margin): the worst pass stays below twice the box where the fixed step of
    examples/robustness_actuator.toml goes to 0.693 m (previous test)."""
    row = run_scenario(load_config(EXAMPLES / "robustness_known_actuator_all.toml"), "all",
                       "moderate", 0, 30).row
    assert row["laps_completed"] == 30
    assert row["worst_box_miss_m"] < 0.4  # measured 0.258 m over 100 laps
    assert row["ear_gain_pct"] > 0.0
