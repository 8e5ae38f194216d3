"""The ILC loop: fly a lap, update, fly the next (Fig. 2), in discrete or continuous operation.

* ``discrete``: every lap starts from the same initial state (a pause between laps).
* ``continuous``: a lap starts where the last one ended; the update is computed at the lap
  boundary from the finished lap and the state the next lap starts in.

Errors do not lose work: if a lap loses the path, an update fails (an infeasible LP, a
NaN in the model, or any other exception; a prediction that folds is not one: the update
halves its step instead, docs/learning.md) or the run is interrupted
(Ctrl-C), :func:`run_laps` stops and returns every lap completed so far, with the cause in
:attr:`RunResult.error` and :attr:`RunResult.stopped_reason`.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from .errors import ConfigurationError, PathSpeedError
from .ilc import FlexibleTimeILC, ILCUpdate
from .lap import reparameterize
from .reference import Reference
from .simulate import ClosedLoopSimulator, LapTrajectory

__all__ = ["LapResult", "LapStart", "RunResult", "run_laps", "MODES"]

MODES = ("discrete", "continuous")


@dataclass(frozen=True)
class LapStart:
    """Where a lap starts: what :func:`run_laps` needs to fly it (and to resume a run there).

    Attributes
    ----------
    state : ndarray, shape (n,)
        Start state.
    s_guess : float
        Where on the reference path the start state is expected (projection bracket centre).
    lead_in : (ndarray, ndarray) or None
        The previous lap's last step (state, input), in continuous operation.
    """

    state: NDArray[np.float64]
    s_guess: float = 0.0
    lead_in: tuple[NDArray[np.float64], NDArray[np.float64]] | None = None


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
    next_start : LapStart or None
        Where the next lap starts (None when the update failed and the run stopped).
    update_error : BaseException or None
        Why the update from this lap failed (with ``on_update_error='keep_feedforward'``
        the next lap was then flown with this lap's reference).
    """

    index: int
    trajectory: LapTrajectory
    reference: Reference
    update: ILCUpdate | None
    next_start: LapStart | None = None
    update_error: BaseException | None = None


@dataclass
class RunResult:
    """Laps of an ILC run, and the error that stopped it early, if any.

    Attributes
    ----------
    laps : list of LapResult
        The laps flown, in order (with ``keep_laps``, only the last ones); a lap whose update
        failed is included (with ``update=None``), a lap that lost the path is not.
    mode : {'discrete', 'continuous'}
        How the laps were chained (module docstring).
    error : BaseException or None
        What stopped the run early: a :class:`PathLostError`, the update's error
        (:class:`InfeasibleUpdateError`, any :class:`FlexILCError` or other exception), or
        ``KeyboardInterrupt``; None when every requested lap was completed.
    n_laps : int
        Number of laps completed (also those no longer kept with ``keep_laps``).
    """

    laps: list[LapResult] = field(default_factory=list)
    mode: str = "discrete"
    error: BaseException | None = None
    n_laps: int = 0

    @property
    def completed(self) -> bool:
        """True when every requested lap was flown and updated."""
        return self.error is None

    @property
    def interrupted(self) -> bool:
        """True when the run was stopped by Ctrl-C (``KeyboardInterrupt``)."""
        return isinstance(self.error, KeyboardInterrupt)

    @property
    def stopped_reason(self) -> str:
        """``'completed'``, ``'interrupted'``, or ``'<ErrorType>: <message>'``."""
        if self.error is None:
            return "completed"
        if self.interrupted:
            return "interrupted"
        return f"{type(self.error).__name__}: {self.error}"


def _interrupt(error: BaseException) -> bool:
    """Ctrl-C, also as numba re-raises it from inside a compiled kernel (a SystemError
    'returned a result with an exception set' whose context is the KeyboardInterrupt)."""
    while error is not None:
        if isinstance(error, KeyboardInterrupt):
            return True
        error = error.__cause__ or error.__context__
    return False


def _check_run_arguments(mode: str, n_laps: int, on_update_error: str,
                         keep_laps: int | None) -> None:
    """The checks every lap loop makes of its arguments (this module's and fixed_time's)."""
    if mode not in MODES:
        raise ConfigurationError(f"mode must be one of {MODES}, got {mode!r}")
    if n_laps < 1:
        raise ConfigurationError(f"number of laps must be at least 1, got {n_laps}")
    if on_update_error not in ("stop", "keep_feedforward"):
        raise ConfigurationError(f"on_update_error must be 'stop' or 'keep_feedforward', got "
                                 f"{on_update_error!r}")
    if keep_laps is not None and keep_laps < 1:
        raise ConfigurationError(f"keep_laps must be at least 1, got {keep_laps}")


def run_laps(
    simulator: ClosedLoopSimulator,
    ilc: FlexibleTimeILC,
    reference: Reference,
    initial_state: NDArray[np.float64],
    n_laps: int,
    mode: str = "discrete",
    on_lap: Callable[[LapResult], None] | None = None,
    *,
    first_lap: int = 1,
    start: LapStart | None = None,
    keep_laps: int | None = None,
    on_update_error: str = "stop",
) -> RunResult:
    """Run ``n_laps`` iterations of flexible-time economic ILC.

    Parameters
    ----------
    simulator : ClosedLoopSimulator
    ilc : FlexibleTimeILC
    reference : Reference
        Reference of the first lap flown (nominal path and initial feedforward).
    initial_state : ndarray, shape (n,)
        Start state of lap 1 (and of every lap in discrete mode).
    n_laps : int
        Laps to fly.
    mode : {'discrete', 'continuous'}
    on_lap : callable, optional
        Called with each :class:`LapResult` as soon as it is complete (progress, logging,
        streaming results to disk).
    first_lap : int
        Number of the first lap flown (a resumed run goes on from where it stopped).
    start : LapStart, optional
        Where the first lap flown starts (a resumed run: the stored ``next_start``);
        default ``initial_state`` at s = 0.
    keep_laps : int, optional
        Keep only the last ``keep_laps`` laps in :attr:`RunResult.laps` (memory flat in the
        number of laps, for long runs streamed to disk by ``on_lap``); all by default.
    on_update_error : {'stop', 'keep_feedforward'}
        What a failed update (an infeasible LP, NaN in the model...) does: 'stop'
        the run (default), or 'keep_feedforward': fly the next lap with the same reference
        and go on (the lap records the error in :attr:`LapResult.update_error`). A lap that
        does not move forward along its path somewhere (:class:`PathSpeedError`, ds/dt <= 0:
        no path-domain model exists about it) is always treated as 'keep_feedforward'.

    Returns
    -------
    RunResult
        Every lap flown; an error or Ctrl-C stops the run without raising (see
        :attr:`RunResult.error`). An exception raised by ``on_lap`` itself propagates.
    """
    _check_run_arguments(mode, n_laps, on_update_error, keep_laps)
    x_init = np.asarray(initial_state, dtype=float)
    # continuous operation: the update is told that the lap's end starts the next lap
    # (FlexibleTimeILC.update's end_starts_next); an updater of discrete runs need not take it
    continuous = {"end_starts_next": True} if mode == "continuous" else {}

    def fly(index, here, reference):
        return simulator.simulate_lap(here.state, reference, here.s_guess, here.lead_in)

    def starts(trajectory):
        if mode == "continuous":
            # the next lap's state at s = 0 is this lap's state at s = 1 (the boundary
            # sample lies a step past it; using it would bias dx_0 by up to a step)
            # (between the last two samples, which bracket s = 1: a noisy log's path
            # position may step back elsewhere)
            next_start = reparameterize(trajectory.path_position[-2:],
                                        trajectory.state[-2:], [1.0])[0]
            return next_start, LapStart(trajectory.state[-1],
                                        float(trajectory.path_position[-1]) - 1.0,
                                        (trajectory.state[-2], trajectory.input[-2]))
        return x_init, LapStart(x_init)

    def update(trajectory, reference, next_start):
        return ilc.update(trajectory, reference, next_start, **continuous)

    def failed(error, index):
        # a lap the path-domain model does not exist about (ds/dt <= 0) is not learned
        # from; the next lap flies the same reference (the run goes on)
        keep = on_update_error == "keep_feedforward" or isinstance(error, PathSpeedError)
        return keep, keep

    return _iterate_laps(RunResult(mode=mode), range(first_lap, first_lap + n_laps),
                         start or LapStart(x_init), reference, fly, starts, update, failed,
                         on_lap, keep_laps)


def _iterate_laps(result: RunResult, laps: range, here: LapStart, reference: object,
                  fly: Callable, starts: Callable, update: Callable, failed: Callable,
                  on_lap: Callable[[LapResult], None] | None,
                  keep_laps: int | None) -> RunResult:
    """The lap loop of :func:`run_laps` and :func:`~flexilc.core.run_fixed_time_laps`:
    fly, update, fly the next; its errors end the run without losing the laps flown.

    A lap that fails to fly ends the run (not recorded); an update that fails records the
    lap (``update=None``) and, as ``failed`` says, the run goes on with the same reference
    or stops; Ctrl-C (also as numba re-raises it) stops it with ``KeyboardInterrupt``.

    Parameters
    ----------
    result : RunResult
        Filled in and returned (laps, error, n_laps).
    laps : range
        The lap numbers to fly.
    here : LapStart
        Where the first lap starts.
    reference : Reference or TimeReference
        The first lap's reference.
    fly : callable
        ``fly(index, here, reference) -> LapTrajectory``.
    starts : callable
        ``starts(trajectory) -> (next_start, following)``: the state the update is told the
        next lap starts in, and the :class:`LapStart` it is flown from.
    update : callable
        ``update(trajectory, reference, next_start) -> ILCUpdate``.
    failed : callable
        ``failed(error, index) -> (keep_start, go_on)`` after an update's error: whether the
        lap records ``following`` as its next start, and whether the run goes on.
    on_lap : callable or None
        Called with each :class:`LapResult` as soon as it is complete.
    keep_laps : int or None
        Keep only the last ``keep_laps`` laps in ``result.laps``.

    Returns
    -------
    RunResult
        ``result``.
    """
    kept: deque[LapResult] = deque(maxlen=keep_laps)
    try:
        for index in laps:
            try:
                trajectory = fly(index, here, reference)
            except Exception as error:  # noqa: BLE001 - any failure of a lap ends the run
                if _interrupt(error):
                    raise KeyboardInterrupt from error
                result.error = error
                break
            next_start, following = starts(trajectory)
            try:
                step = update(trajectory, reference, next_start)
            except Exception as error:  # noqa: BLE001 - the lap flown is kept
                if _interrupt(error):
                    raise KeyboardInterrupt from error
                keep, go_on = failed(error, index)
                lap = LapResult(index, trajectory, reference, None,
                                following if keep else None, update_error=error)
                kept.append(lap)
                result.n_laps += 1
                if on_lap is not None:
                    on_lap(lap)
                if not go_on:
                    result.error = error
                    break
                here = following  # the same reference again
                continue
            lap = LapResult(index, trajectory, reference, step, following)
            kept.append(lap)
            result.n_laps += 1
            if on_lap is not None:
                on_lap(lap)
            reference, here = step.reference, following
    except KeyboardInterrupt as error:
        result.error = error
    except Exception as error:
        if not _interrupt(error):
            raise
        result.error = KeyboardInterrupt()
    result.laps = list(kept)
    return result
