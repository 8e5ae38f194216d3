"""A known actuator in the inner iterations' model (``ilc.model_heading_rate_max_deg_s``,
``ilc.model_heading_saturation_deg``; core/inner_iteration.py's ``path_rollout(...,
actuator=)``; docs/robustness.md, "A known actuator in the model").

The rollout through the actuator is checked against an independent integration: many small
Heun steps in s of the state and of the actuator's position (moved towards the command by at
most ``rate * dt`` per small step, then clipped about the heading), the rule of the time-domain
simulator. The compiled rollout is checked against the Python one, an actuator without bounds
against none, and the configuration keys against their validation.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_allclose

from flexilc.cases.awe import AWEParameters, build_awe_case
from flexilc.config import config_from_dict, load_config
from flexilc.core import ActuatorLimits, ConfigurationError, path_jacobians
from flexilc.core.inner_iteration import actuated_jacobians, path_rollout
from flexilc.core.path_dynamics import _path_terms, path_dynamics
from flexilc.robustness import run_scenario
from flexilc.runner import build_run

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"

RATE, SAT = math.radians(120.0), math.radians(12.0)  # issue 9's moderate actuator


def _lap():
    case = build_awe_case(AWEParameters())
    plant, path = case.ilc.plant, case.initial_reference.path
    s, ds = case.ilc.s_steps, case.ilc.settings.ds
    u = case.initial_reference.feedforward(s).copy()
    # jumps of +-0.3 rad every ~17 steps: the rate limit (0.15 s a jump) and the 12 deg
    # saturation both bind
    u[:, 0] += 0.3 * np.sign(np.sin(2 * np.pi * 6 * s))
    return plant, path, np.array(case.initial_state, dtype=float), u, ds


def _reference(plant, path, x0, u, ds, rate, sat, fine=100):
    """Heun's method at ``fine`` steps a path step, the actuator as the simulator's: first
    order where the actuator clips (0.008 rad off at 40 steps a step, 0.002 at 160)."""
    def g(x, s, ua):
        f = plant.dynamics(x[None], np.array([[ua]]))
        _, _, _, a, den = _path_terms(plant, path, x[None], f, np.array([s]))
        return f[0] * (den[0] / a[0]), abs(den[0] / a[0])

    def clip(value, x):
        return min(max(value, x[3] - sat), x[3] + sat)

    h = ds / fine
    x, ua = x0.copy(), clip(u[0, 0], x0)
    nodes = [x.copy()]
    for q in range(len(u)):
        for j in range(fine):
            s = q * ds + j * h
            _, dt_ds = g(x, s, ua)
            limit = rate * h * dt_ds
            ua = clip(ua + min(max(u[q, 0] - ua, -limit), limit), x)
            k1 = g(x, s, ua)[0]
            k2 = g(x + h * k1, s + h, clip(ua, x + h * k1))[0]
            x = x + 0.5 * h * (k1 + k2)
        nodes.append(x.copy())
    return np.array(nodes)


def test_rollout_through_the_actuator_matches_a_fine_integration():
    plant, path, x0, u, ds = _lap()
    act = ActuatorLimits([RATE], [SAT], [3])
    nodes, middles = path_rollout(plant, path, x0, u, ds, actuator=act)
    python = path_rollout(dataclasses.replace(plant, compiled=None), path, x0, u, ds,
                          actuator=act)
    assert_allclose(nodes, python[0], rtol=0, atol=1e-12)  # one loop, compiled or not
    assert_allclose(middles, python[1], rtol=0, atol=1e-12)
    free = path_rollout(plant, path, x0, u, ds)[0]
    unbounded = path_rollout(plant, path, x0, u, ds,
                             actuator=ActuatorLimits([math.inf], [math.inf], [3]))[0]
    assert_allclose(unbounded, free, rtol=0, atol=0)
    ref = _reference(plant, path, x0, u, ds, RATE, SAT)
    # the actuator matters here (metres of position, tenths of a radian of heading) ...
    assert np.abs(free[:, :2] - ref[:, :2]).max() > 1.0
    assert np.abs(free[:, 3] - ref[:, 3]).max() > 0.1
    # ... and the rollout follows the fine integration to a few centimetres and
    # milliradians: its 4 RK steps a path step meet the rate limit's and the saturation's
    # kinks within a step, where RK4 is first order
    assert np.abs(nodes[:, :2] - ref[:, :2]).max() < 0.05
    assert np.abs(nodes[:, 3] - ref[:, 3]).max() < 5e-3
    # each part alone too
    for rate, sat in ((RATE, math.inf), (math.inf, SAT)):
        one = path_rollout(plant, path, x0, u, ds, actuator=ActuatorLimits([rate], [sat], [3]))
        ref = _reference(plant, path, x0, u, ds, rate, sat)
        assert np.abs(one[0][:, :2] - ref[:, :2]).max() < 0.05
        assert np.abs(one[0][:, 3] - ref[:, 3]).max() < 5e-3


def test_rollout_refuses_an_actuator_of_the_wrong_size():
    plant, path, x0, u, ds = _lap()
    with pytest.raises(ConfigurationError, match="the actuator has 2 inputs, the plant 1"):
        path_rollout(plant, path, x0, u, ds,
                     actuator=ActuatorLimits([RATE, RATE], [SAT, SAT], [3, 3]))


def test_model_actuator_config_keys():
    assert AWEParameters().model_heading_rate_max_deg_s == 0.0
    _, _, ilc = build_run(config_from_dict({}))
    assert ilc.actuator is None
    keys = {"inner_iterations": 2, "model_heading_rate_max_deg_s": 120.0,
            "model_heading_saturation_deg": 12.0}
    _, _, ilc = build_run(config_from_dict({"ilc": keys}))
    assert_allclose(ilc.actuator.rate_max, [RATE])
    assert_allclose(ilc.actuator.saturation, [SAT])
    assert list(ilc.actuator.saturation_state) == [3]
    _, _, ilc = build_run(config_from_dict({"ilc": {"inner_iterations": 1,
                                                    "model_heading_saturation_deg": 12.0}}))
    assert ilc.actuator.rate_max[0] == math.inf  # 0: that part off
    with pytest.raises(ConfigurationError, match="need ilc.inner_iterations >= 1"):
        build_run(config_from_dict({"ilc": {"model_heading_saturation_deg": 12.0}}))
    with pytest.raises(ConfigurationError, match="model_heading_rate_max_deg_s must be a non"):
        config_from_dict({"ilc": {"model_heading_rate_max_deg_s": -1.0}})


def test_jacobians_through_the_saturation_are_its_finite_differences():
    plant, path, x0, u, ds = _lap()
    nodes = path_rollout(plant, path, x0, u, ds)[0][:-1]
    s = np.arange(len(u)) * ds
    act = ActuatorLimits([RATE], [SAT], [3])
    A, B = actuated_jacobians(plant, path, nodes, u, s, act)
    clipped = np.abs(u[:, 0] - nodes[:, 3]) > SAT
    assert 20 < clipped.sum() < len(u) - 20  # both kinds of step are checked

    def g(x, v):
        applied = np.clip(v, x[:, 3:4] - SAT, x[:, 3:4] + SAT)
        return path_dynamics(plant, path, x, applied, s)

    eps = 1e-6  # central differences: error ~eps^2 * g''' + rounding ~1e-10 / eps
    A_fd = np.empty_like(A)
    for i in range(plant.n_states):
        e = np.zeros(plant.n_states)
        e[i] = eps
        A_fd[:, :, i] = (g(nodes + e, u) - g(nodes - e, u)) / (2 * eps)
    B_fd = ((g(nodes, u + eps) - g(nodes, u - eps)) / (2 * eps))[:, :, None]
    far = np.abs(np.abs(u[:, 0] - nodes[:, 3]) - SAT) > 1e-4  # not on the kink itself
    assert_allclose(A[far], A_fd[far], rtol=1e-5, atol=1e-6)
    assert_allclose(B[far], B_fd[far], rtol=1e-5, atol=1e-6)
    assert np.all(B[clipped] == 0.0)  # a saturated command has no effect
    plain = actuated_jacobians(plant, path, nodes, u, s)
    assert_allclose(plain[0], path_jacobians(plant, path, nodes, u, s)[0], rtol=0, atol=0)


def test_known_actuator_predicts_the_flown_lap_and_values_its_end():
    """Issue 9's moderate actuator, 5 continuous laps of the proximal step with 4 inner
    iterations: with the actuator in the model the flown lap is where the update said
    (prediction error at most 0.15 m; measured 0.12 and 0.11), without it 1.25 m off; with
    the end valued as well the EAR of lap 5 is higher (15.67 against 15.53: the lap ends
    turned towards the next lap's start, +21.6 deg against -0.7, docs/robustness.md)."""
    controller = load_config(EXAMPLES / "robustness.toml")
    base = {"step_rule": "proximal", "inner_iterations": 4, "objective": "ear"}
    known = {**base, "model_heading_rate_max_deg_s": 120.0,
             "model_heading_saturation_deg": 12.0}
    runs = {}
    for name, ilc in (("plain", base), ("known", known),
                      ("end", {**known, "end_state_value": "next_lap"})):
        config = config_from_dict({"run": {"on_update_error": "keep_feedforward"},
                                   "ilc": {**ilc, "lap_filter_hz": 5.0,
                                           "box_slack_penalty": 100.0}})
        assert config.params.box_slack_penalty == controller.params.box_slack_penalty
        runs[name] = run_scenario(config, "actuation", "moderate", 0, 5)
    assert runs["plain"].row["max_prediction_error_m"] > 0.3
    for name in ("known", "end"):
        assert runs[name].row["laps_completed"] == 5
        assert runs[name].row["max_prediction_error_m"] < 0.15
        assert runs[name].row["worst_box_miss_m"] < 0.5  # twice the box (issue 9)
    assert runs["end"].row["ear_last"] > runs["known"].row["ear_last"]
    with pytest.raises(ConfigurationError, match="cannot be combined with ilc.end_state_value"):
        build_run(config_from_dict({"ilc": {**base, "end_state_value": "next_lap"}}))


def test_known_actuator_example_is_the_measured_controller():
    config = load_config(EXAMPLES / "robustness_known_actuator.toml")
    _, _, ilc = build_run(config)
    assert_allclose(ilc.actuator.rate_max, [RATE])
    assert_allclose(ilc.actuator.saturation, [SAT])
    assert config.ilc.inner_iterations == 4 and config.ilc.end_state_value == "next_lap"
    assert config.params.step_rule == "proximal" and config.params.objective == "ear"
    assert config.params.step_position_tol_m == 0.02
