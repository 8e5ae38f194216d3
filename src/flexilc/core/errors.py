"""Exceptions raised by flexilc. Each carries what was computed before it was raised."""

from __future__ import annotations

from typing import Any

__all__ = ["FlexILCError", "ConfigurationError", "InfeasibleUpdateError", "PathLostError"]


class FlexILCError(Exception):
    """Base class of flexilc's own errors."""


class ConfigurationError(FlexILCError, ValueError):
    """A parameter, configuration key or value is invalid; the message names it."""


class InfeasibleUpdateError(FlexILCError):
    """The economic LP of an ILC update has no (optimal) solution.

    Attributes
    ----------
    result : LPResult
        The LP outcome, with its HiGHS status.
    """

    def __init__(self, message: str, result: Any = None):
        super().__init__(message)
        self.result = result


class PathLostError(FlexILCError):
    """The closed loop left the reference path (too far from it, or the lap took too long).

    Attributes
    ----------
    trajectory : LapTrajectory or None
        The samples up to the moment the path was lost.
    """

    def __init__(self, message: str, trajectory: Any = None):
        super().__init__(message)
        self.trajectory = trajectory
