"""Feedback only: the baseline that does not learn (every lap flies the first reference).

:class:`FeedbackOnly` has the updater interface of :class:`~flexilc.core.FlexibleTimeILC`
(``update(lap, reference, next_initial_state)``), so :func:`~flexilc.core.run_laps` flies
it like any updater; its update returns the reference it was given, unchanged, and records
the lap on the path grid (its objective, for the same lap metrics as a learning run). It
learns nothing from a lap, so it never fails on one: a lap whose measured path position steps
back (a noisy log read without a lap filter) is read on the samples that move forward
(:func:`~flexilc.core.forward_samples`). The fixed-time baseline is in :mod:`.fixed_time`.
"""

from __future__ import annotations

import time

import numpy as np
from numpy.typing import NDArray

from .economic_lp import LPResult
from .ilc import FlexibleTimeILC, ILCUpdate
from .lap import LapRecord, forward_samples, reparameterize
from .reference import Reference

__all__ = ["FeedbackOnly", "NO_UPDATE"]

NO_UPDATE = "no update"
"""The LP status a :class:`FeedbackOnly` update reports (it solves no LP)."""


class FeedbackOnly:
    """An updater that never changes the reference: feedback only, no learning.

    Parameters
    ----------
    ilc : FlexibleTimeILC
        The learning updater of the same case: its plant, grid and objective judge the laps
        (``nominal_objective``), so that a feedback-only run is measured as a learning one.
    """

    def __init__(self, ilc: FlexibleTimeILC):
        self.ilc = ilc
        self.plant, self.problem, self.settings = ilc.plant, ilc.problem, ilc.settings

    def update(self, lap: LapRecord, reference: Reference,
               next_initial_state: NDArray[np.float64] | None = None,
               end_starts_next: bool = False) -> ILCUpdate:
        """The same reference again, with the lap on the path grid.

        Parameters
        ----------
        lap : LapRecord
            The lap flown (path positions computed by projection if missing); where its
            path position steps back, only the samples that move forward are read.
        reference : Reference
            The reference it was flown with; returned as the next one.
        next_initial_state : ndarray, optional
            Ignored (nothing is predicted).
        end_starts_next : bool
            Ignored (nothing is learned).

        Returns
        -------
        ILCUpdate
            ``lp.status`` is :data:`NO_UPDATE`, ``du``, ``dx`` and ``du_limit`` are zero,
            the predicted states and objective are NaN (no prediction is made),
            ``parameterization`` is 'unchanged'.
        """
        t0 = time.perf_counter()
        ilc, plant = self.ilc, self.plant
        if lap.path_position is None:
            lap = lap.with_path_positions(reference.path, plant.position_indices)
        N, n, m = ilc.settings.n_steps, plant.n_states, plant.n_inputs
        # each path position where the lap first reached it: the same lap as the learning
        # reads, for a lap that moves forward; deterministic for one that steps back
        ahead = forward_samples(lap.path_position)
        s = np.asarray(lap.path_position, dtype=float)[ahead]
        x_nodes = reparameterize(s, np.asarray(lap.state)[ahead], ilc.s_nodes)
        u_steps = reparameterize(s, np.asarray(lap.input)[ahead], ilc.s_steps)
        lp = LPResult(status=NO_UPDATE, success=True, objective=0.0, du=np.zeros((N, m)),
                      dx=np.zeros((N + 1, n)), row_names=[], row_values=np.zeros(0),
                      row_lower=np.zeros(0), row_upper=np.zeros(0))
        total = (time.perf_counter() - t0) * 1e3
        return ILCUpdate(reference=reference, lp=lp, s_nodes=ilc.s_nodes,
                         state_nominal=x_nodes, input_nominal=u_steps,
                         state_predicted=np.full_like(x_nodes, np.nan),
                         nominal_objective=ilc.objective_value(x_nodes, u_steps),
                         predicted_objective=float("nan"), timings_ms={"total": total},
                         du_limit=np.zeros(m), parameterization="unchanged")
