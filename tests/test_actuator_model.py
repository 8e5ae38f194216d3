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

import numpy as np
import pytest
from numpy.testing import assert_allclose

from flexilc.cases.awe import AWEParameters, build_awe_case
from flexilc.config import config_from_dict
from flexilc.core import ActuatorLimits, ConfigurationError
from flexilc.core.inner_iteration import path_rollout
from flexilc.core.path_dynamics import _path_terms
from flexilc.runner import build_run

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
