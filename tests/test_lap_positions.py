"""The one rule of which samples of a lap move forward along the path (core.forward_samples:
the baseline, filter_lap and the robustness command's prediction error), and the one way a
lap's path positions are made strictly increasing to interpolate by
(lap.increasing_positions: the optimal lap's guess and the tube update's lap without an LP
step)."""

import numpy as np

from flexilc.core import forward_samples
from flexilc.core.lap import increasing_positions


def test_forward_samples_keeps_the_first_and_each_sample_beyond_all_before():
    s = np.array([0.0, 0.1, 0.1, 0.05, 0.12, 0.3, 0.2, 0.31])
    np.testing.assert_array_equal(forward_samples(s),
                                  [True, True, False, False, True, True, False, True])


def test_increasing_positions_is_the_running_maximum_plus_a_ramp():
    s = np.array([0.0, 0.2, 0.2, 0.1, 0.5])
    out = increasing_positions(s)
    np.testing.assert_allclose(out, [0.0, 0.2, 0.2, 0.2, 0.5] + 1e-12 * np.arange(5),
                               rtol=0, atol=0)
    assert np.all(np.diff(out) > 0)
