"""The closed loop of the AWE case: the core's compiled loop with the AWE kernels.

Nothing of the plant or the feedback is written here: the lap flies on
:func:`flexilc.core.closed_loop_lap` with the kernels of :mod:`.plant` (eq. 27, through the
polar's kernel) and :mod:`.pursuit`, passed as function pointers.
"""

from __future__ import annotations

import numpy as np

from flexilc.core import ClosedLoopSimulator, ConfigurationError

__all__ = ["AWESimulator"]


class AWESimulator(ClosedLoopSimulator):
    """The closed loop of the AWE case (compiled unless ``compiled=False``).

    Parameters
    ----------
    plant : Plant
        From :func:`~flexilc.cases.awe.plant.awe_plant`.
    pursuit : PurePursuit
        The feedback (Section III.B).
    polar : ParametricPolar or TabulatedPolar
        The velocity polar of ``plant`` (checked against it).
    tau_v, tau_psi : float
        The plant's time constants, s (checked against it).
    compiled : bool
        False runs the loop's Python source on the same kernels (for checking).
    **kwargs : dict
        Passed to :class:`~flexilc.core.ClosedLoopSimulator`: ``dt`` (s),
        ``projection_window``, ``projection_method``, ``max_lap_time`` (s),
        ``max_path_distance`` (m).
    """

    def __init__(self, plant, pursuit, polar, tau_v, tau_psi, compiled: bool = True, **kwargs):
        expected = np.concatenate([[float(tau_v), float(tau_psi)], polar.packed()])
        model = plant.compiled
        if model is None or not np.array_equal(model.params, expected):
            raise ConfigurationError("AWESimulator: the plant is not awe_plant(polar, tau_v, "
                                     "tau_psi) for the polar and time constants given")
        super().__init__(plant, pursuit.feedback, compiled=compiled, **kwargs)
        self.pursuit, self.polar = pursuit, polar
        self.tau_v, self.tau_psi = float(tau_v), float(tau_psi)
