"""Exceptions raised by flexilc. Each carries what was computed before it was raised."""

from __future__ import annotations

from typing import Any

__all__ = ["FlexILCError", "ConfigurationError", "InfeasibleUpdateError", "PathLostError",
           "PathSpeedError"]


class FlexILCError(Exception):
    """Base class of flexilc's own errors."""


class ConfigurationError(FlexILCError, ValueError):
    """A parameter, configuration key or value is invalid; the message names it."""


class InfeasibleUpdateError(FlexILCError):
    """The economic LP of an ILC update has no (optimal) solution.

    Parameters
    ----------
    message : str
        What failed: the HiGHS status and the constraints the LP had to meet.
    result : LPResult, optional
        The unsolved LP's outcome, kept so the caller can inspect it.

    Attributes
    ----------
    result : LPResult
        The LP outcome, with its HiGHS status.
    """

    def __init__(self, message: str, result: Any = None):
        super().__init__(message)
        self.result = result


class PathSpeedError(FlexILCError):
    """A recorded lap does not move forward along the path it was flown on somewhere
    (``ds/dt <= 0``, eq. 6): the path-domain model (eqs. 5-12) does not exist about it.

    The update cannot learn from such a lap; :func:`~flexilc.core.run_laps` then flies the
    next lap with the same reference, whatever ``on_update_error`` says.

    Parameters
    ----------
    message : str
        Where (path position) and the value of ds/dt there.
    s : float
        The path position of the worst grid point.
    sigma : float
        ``ds/dt`` there (not positive, or NaN).

    Attributes
    ----------
    s, sigma : float
        As given.
    """

    def __init__(self, message: str, s: float = float("nan"), sigma: float = float("nan")):
        super().__init__(message)
        self.s, self.sigma = s, sigma


class PathLostError(FlexILCError):
    """The closed loop left the reference path (too far from it, or the lap took too long).

    Parameters
    ----------
    message : str
        Where and why the path was lost (time, path position, distance and limits).
    trajectory : LapTrajectory, optional
        The samples flown up to that moment, kept so the failed lap can be inspected.

    Attributes
    ----------
    trajectory : LapTrajectory or None
        The samples up to the moment the path was lost.
    """

    def __init__(self, message: str, trajectory: Any = None):
        super().__init__(message)
        self.trajectory = trajectory
