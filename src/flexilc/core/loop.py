"""The ILC loop: fly a lap, update, fly the next (Fig. 2), in discrete or continuous operation.

* ``discrete``: every lap starts from the same initial state (a pause between laps).
* ``continuous``: a lap starts where the last one ended; the update is computed at the lap
  boundary from the finished lap and the state the next lap starts in.

Errors do not lose work: if a lap loses the path or an LP is infeasible, :func:`run_laps`
stops and returns every lap completed so far, with the error in :attr:`RunResult.error`.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from .errors import ConfigurationError, FlexILCError, InfeasibleUpdateError, PathLostError
from .ilc import FlexibleTimeILC, ILCUpdate
from .lap import reparameterize
from .reference import Reference
from .simulate import ClosedLoopSimulator, LapTrajectory

__all__ = ["LapResult", "RunResult", "run_laps", "MODES"]

MODES = ("discrete", "continuous")


@dataclass
class LapResult:
    """One lap of an ILC run.

    Attributes
    ----------
    index : int
        Lap number, from 1.
    trajectory : LapTrajectory
    reference : Reference
        The reference the lap was flown with.
    update : ILCUpdate or None
        The update computed from this lap (it produced the next lap's reference); None if
        it failed.
    """

    index: int
    trajectory: LapTrajectory
    reference: Reference
    update: ILCUpdate | None


@dataclass
class RunResult:
    """Laps of an ILC run, and the error that stopped it early, if any.

    Attributes
    ----------
    laps : list of LapResult
        The laps flown, in order; a lap whose update was infeasible is included (with
        ``update=None``), a lap that lost the path is not.
    mode : {'discrete', 'continuous'}
        How the laps were chained (module docstring).
    error : FlexILCError or None
        The :class:`PathLostError` or :class:`InfeasibleUpdateError` that stopped the run
        early; None when every requested lap was completed.
    """

    laps: list[LapResult] = field(default_factory=list)
    mode: str = "discrete"
    error: FlexILCError | None = None

    @property
    def completed(self) -> bool:
        """True when every requested lap was flown and updated."""
        return self.error is None


def run_laps(
    simulator: ClosedLoopSimulator,
    ilc: FlexibleTimeILC,
    reference: Reference,
    initial_state: NDArray[np.float64],
    n_laps: int,
    mode: str = "discrete",
    on_lap: Callable[[LapResult], None] | None = None,
) -> RunResult:
    """Run ``n_laps`` iterations of flexible-time economic ILC.

    Parameters
    ----------
    simulator : ClosedLoopSimulator
    ilc : FlexibleTimeILC
    reference : Reference
        Reference of the first lap (nominal path and initial feedforward).
    initial_state : ndarray, shape (n,)
        Start state of lap 1 (and of every lap in discrete mode).
    n_laps : int
    mode : {'discrete', 'continuous'}
    on_lap : callable, optional
        Called with each :class:`LapResult` as soon as it is complete (progress, logging).
    """
    if mode not in MODES:
        raise ConfigurationError(f"mode must be one of {MODES}, got {mode!r}")
    if n_laps < 1:
        raise ConfigurationError(f"number of laps must be at least 1, got {n_laps}")
    x_init = np.asarray(initial_state, dtype=float)
    result = RunResult(mode=mode)
    x_start, s_guess, lead_in = x_init, 0.0, None
    for index in range(1, n_laps + 1):
        try:
            trajectory = simulator.simulate_lap(x_start, reference, s_guess, lead_in)
        except PathLostError as error:
            result.error = error
            break
        if mode == "continuous":
            # the next lap's state at s = 0 is this lap's state at s = 1 (the boundary sample
            # lies a step past it; using it would bias dx_0 by up to a step of motion)
            next_start = reparameterize(trajectory.path_position, trajectory.state, [1.0])[0]
        else:
            next_start = x_init
        try:
            update = ilc.update(trajectory, reference, next_start)
        except InfeasibleUpdateError as error:
            lap = LapResult(index, trajectory, reference, None)
            result.laps.append(lap)
            result.error = error
            if on_lap is not None:
                on_lap(lap)
            break
        lap = LapResult(index, trajectory, reference, update)
        result.laps.append(lap)
        if on_lap is not None:
            on_lap(lap)
        reference = update.reference
        if mode == "continuous":
            x_start = trajectory.state[-1]
            s_guess = float(trajectory.path_position[-1]) - 1.0
            lead_in = (trajectory.state[-2], trajectory.input[-2])
    return result
