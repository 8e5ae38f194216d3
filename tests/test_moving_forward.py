"""core.moving_forward: the one rule of which samples of a lap move forward along the path
(filter_lap and the robustness command's prediction error both use it)."""

import numpy as np

from flexilc.core import moving_forward


def test_moving_forward_keeps_the_first_and_each_sample_beyond_all_before():
    s = np.array([0.0, 0.1, 0.1, 0.05, 0.12, 0.3, 0.2, 0.31])
    np.testing.assert_array_equal(moving_forward(s),
                                  [True, True, False, False, True, True, False, True])
