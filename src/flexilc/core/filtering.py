"""Filtering a noisy logged lap before the update linearises it.

The update re-parameterises a lap by interpolating its samples at the path grid (Section
II.B.1): with measurement noise, each grid value is one noisy sample, and the controller's
path position, computed from noisy positions, can step backwards along the path, so that the
lap cannot be re-parameterised at all. :func:`filter_lap` resamples the log onto a uniform time
grid (linear interpolation, which bridges dropped samples and absorbs jittered time stamps)
and low-passes every column with a zero-phase Butterworth filter (``scipy.signal.sosfiltfilt``:
no lag, so the filtered path position still matches the filtered state); samples whose
filtered path position does not increase are dropped. :class:`FilteredILC` applies it in
front of an updater.
"""

from __future__ import annotations

import functools
import math
import time as _time
from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

from .errors import ConfigurationError, FlexILCError
from .lap import LapRecord, forward_samples
from .simulate import wrap_angle

__all__ = ["filter_lap", "FilteredILC", "zero_phase_lowpass"]


@functools.lru_cache(maxsize=16)
def _butterworth(order: int, cutoff: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Second-order sections of a low-pass Butterworth (cutoff over Nyquist) and their
    step-response initial state, designed once: the design costs 1.1 ms, and the initial
    state is a linear solve, whose BLAS threads then spin on the other core for milliseconds
    (the update after the filter measured 6.2 ms instead of 1.2 ms when scipy computed it
    on every call)."""
    from scipy.signal import butter, sosfilt_zi

    sos = butter(order, cutoff, output="sos")
    return sos, sosfilt_zi(sos)


def zero_phase_lowpass(values: NDArray, sos: NDArray, zi: NDArray, pad: int,
                       end_fit: bool = False) -> NDArray:
    """``scipy.signal.sosfiltfilt(sos, values, axis=0, padtype='odd', padlen=pad)``, with the
    initial state ``zi = sosfilt_zi(sos)`` given (computed once by the caller).

    The odd extension reflects the signal about its end samples, so the filtered ends keep
    those samples' noise. With ``end_fit`` it reflects about a straight line fitted to the
    ``pad + 1`` samples at each end instead: a ramp is still continued, and the end values
    are averaged over the fit (a fitted line's end value keeps about ``2 / sqrt(pad)`` of white
    noise).

    Parameters
    ----------
    values : ndarray, shape (K, c)
        Columns to filter (K > pad).
    sos : ndarray, shape (n_sections, 6)
        The filter's second-order sections.
    zi : ndarray, shape (n_sections, 2)
        ``scipy.signal.sosfilt_zi(sos)``.
    pad : int
        Samples of odd extension at either end.
    end_fit : bool
        Reflect about a line fitted at each end instead of the end samples.

    Returns
    -------
    ndarray, shape (K, c)
    """
    from scipy.signal import sosfilt

    x = np.asarray(values, dtype=float)
    if pad > 0:
        first, last = x[0], x[-1]
        if end_fit:
            first, last = _line_end(x[:pad + 1][::-1]), _line_end(x[-pad - 1:])
        x = np.concatenate([2 * first - x[pad:0:-1], x, 2 * last - x[-2:-pad - 2:-1]])
    state = zi[:, :, None]
    y = sosfilt(sos, x, axis=0, zi=state * x[0])[0][::-1]
    y = sosfilt(sos, y, axis=0, zi=state * y[0])[0][::-1]
    return y[pad:len(y) - pad] if pad > 0 else y


def _line_end(x: NDArray) -> NDArray:
    """Value at the last sample of the least-squares line through the rows of ``x``."""
    k = np.arange(len(x), dtype=float)
    k -= k.mean()
    mean = x.mean(axis=0)
    slope = (k @ (x - mean)) / (k @ k) if len(x) > 1 else 0.0 * mean
    return mean + slope * k[-1]


def filter_lap(lap: LapRecord, cutoff_hz: float, *, sample_time: float | None = None,
               order: int = 2, angle_columns: Sequence[int] = ()) -> LapRecord:
    """The lap resampled on a uniform time grid and low-passed without phase lag.

    Parameters
    ----------
    lap : LapRecord
        The logged lap (time stamps strictly increasing; samples may be missing).
    cutoff_hz : float
        Cutoff of the low-pass (Hz), positive and below the Nyquist frequency of the grid.
    sample_time : float, optional
        Spacing of the uniform grid (s); the median spacing of the log by default.
    order : int
        Order of the Butterworth filter (applied forwards and backwards: twice the order,
        zero phase), 1 to 8.
    angle_columns : sequence of int
        State columns that are angles modulo 2 pi: unwrapped before filtering and wrapped
        to [-pi, pi) after.

    Returns
    -------
    LapRecord
        Time, state, input and (when the lap has them) path positions on the grid, filtered;
        the first and last time stamps are the lap's own.

    Raises
    ------
    ConfigurationError
        A cutoff at or above the grid's Nyquist frequency, a bad order or sample time.
    FlexILCError
        A lap too short for the filter.
    """
    t = lap.time
    if len(t) < 2:
        raise FlexILCError(f"filter_lap: the lap has {len(t)} samples")
    dt = float(np.median(np.diff(t))) if sample_time is None else float(sample_time)
    if not (math.isfinite(dt) and dt > 0):
        raise ConfigurationError(f"filter_lap: sample_time must be positive, got {dt!r}")
    if not (isinstance(order, int) and 1 <= order <= 8):
        raise ConfigurationError(f"filter_lap: order must be an integer in [1, 8], got "
                                 f"{order!r}")
    nyquist = 0.5 / dt
    if not (math.isfinite(cutoff_hz) and 0 < cutoff_hz < nyquist):
        raise ConfigurationError(f"filter_lap: cutoff_hz must be in (0, {nyquist:g}) Hz (the "
                                 f"Nyquist frequency of a {dt:g} s grid), got {cutoff_hz!r}")
    count = int(round((t[-1] - t[0]) / dt)) + 1
    grid = np.linspace(t[0], t[-1], max(count, 2))
    state = lap.state.copy()
    angles = [int(j) for j in angle_columns]
    if angles:
        state[:, angles] = np.unwrap(state[:, angles], axis=0)
    columns = [state, lap.input]
    if lap.path_position is not None:
        columns.append(lap.path_position[:, None])
    joined = np.concatenate(columns, axis=1)
    resampled = np.stack([np.interp(grid, t, joined[:, j]) for j in range(joined.shape[1])],
                         axis=1)
    sos, zi = _butterworth(order, cutoff_hz / nyquist)
    # odd extension over three of the filter's time constants (scipy's default, 9 samples,
    # leaves the start-up transient in the lap: s came out 0.0005 short of 0 at 2 Hz); an
    # odd extension continues a ramp, so s and the positions keep their end values
    pad = min(len(grid) - 1, int(math.ceil(3.0 * order / (2 * math.pi * cutoff_hz * dt))))
    if len(grid) < 2 * order + 2:
        raise FlexILCError(f"filter_lap: {len(grid)} samples on the grid; the filter needs "
                           f"at least {2 * order + 2}")
    smooth = zero_phase_lowpass(resampled, sos, zi, pad, end_fit=True)
    n, m = state.shape[1], lap.input.shape[1]
    x, u = smooth[:, :n], smooth[:, n:n + m]
    if angles:
        x[:, angles] = wrap_angle(x[:, angles])
    s = None
    if lap.path_position is not None:
        s = smooth[:, -1]
        # a sample that does not move forwards along the path cannot be re-parameterised
        keep = forward_samples(s)
        grid, x, u, s = grid[keep], x[keep], u[keep], s[keep]
    return LapRecord(grid, np.ascontiguousarray(x), np.ascontiguousarray(u),
                     None if s is None else np.ascontiguousarray(s))


class FilteredILC:
    """An updater that filters each lap (:func:`filter_lap`) before updating on it.

    Every attribute other than :meth:`update` is the wrapped updater's (``plant``,
    ``settings``, ...), so it stands in for it, e.g. in :func:`~flexilc.core.run_laps`.

    Parameters
    ----------
    ilc : FlexibleTimeILC
        The updater.
    cutoff_hz : float
        Cutoff of the low-pass (Hz).
    order : int
        Butterworth order (zero phase: applied twice).
    angle_columns : sequence of int, optional
        Angle states; default the plant's ``angle_states``.
    feedback_only : bool
        Filter only the feedback part of the input, ``u - u_ff(s)``, with ``u_ff`` the
        reference's feedforward. False (default) filters the whole input, which also rounds
        off what the last updates learned, on every lap (a Q-filter, in ILC terms): measured
        in continuous operation (docs/robustness.md) it flies 100 laps of severe gusts where
        filtering the feedback alone loses the path at lap 93, and 500 noisy laps where the
        latter loses it at lap 128, at the price of about a point of the nominal gain.
    """

    def __init__(self, ilc, cutoff_hz: float, order: int = 2,
                 angle_columns: Sequence[int] | None = None,
                 feedback_only: bool = False) -> None:
        if not (math.isfinite(cutoff_hz) and cutoff_hz > 0):
            raise ConfigurationError(f"FilteredILC: cutoff_hz must be positive, got "
                                     f"{cutoff_hz!r}")
        self.ilc, self.cutoff_hz, self.order = ilc, float(cutoff_hz), int(order)
        self.feedback_only = bool(feedback_only)
        plant_angles = getattr(ilc.plant, "angle_states", ()) or ()
        self.angle_columns = tuple(plant_angles if angle_columns is None else angle_columns)

    def __getattr__(self, name: str):
        if name == "ilc":
            raise AttributeError(name)
        return getattr(self.ilc, name)

    def update(self, lap: LapRecord, reference, next_initial_state: NDArray | None = None,
               end_starts_next: bool = False):
        """Filter ``lap`` and update on it (as :meth:`FlexibleTimeILC.update`).

        Parameters
        ----------
        lap : LapRecord
            The lap as logged.
        reference : Reference
            The reference it was flown with.
        next_initial_state : ndarray, optional
            Where the next lap starts.
        end_starts_next : bool
            Continuous operation: passed on (:meth:`FlexibleTimeILC.update`).

        Returns
        -------
        ILCUpdate
            With the filter's wall time in ``timings_ms['filter']`` (and in the total).
        """
        t0 = _time.perf_counter()
        lead = int(getattr(lap, "n_lead_in", 0))
        if lead and lap.path_position is not None and len(lap.time) > lead + 2:
            # the lead-in row is the previous lap's last step, flown with the previous
            # feedforward: filtered with this lap it smears the input's jump at the lap
            # boundary into step 0 (a turn of 40 deg that was never commanded, which a
            # turn-rate row cannot meet), and kept as logged it brings the measurement
            # noise back to s = 0. It is left out: the lap proper starts within a sample of
            # s = 0, and the update extrapolates up to half a path step
            lap = LapRecord(lap.time[lead:], lap.state[lead:], lap.input[lead:],
                            lap.path_position[lead:])
        if self.feedback_only and lap.path_position is not None:
            # the controller knows the feedforward it flew exactly: only the feedback part
            # of the input carries measurement noise, and filtering the feedforward too would
            # round off what the last updates learned, on every lap again
            ff = reference.feedforward
            lap = LapRecord(lap.time, lap.state, lap.input - ff(lap.path_position),
                            lap.path_position)
            filtered = filter_lap(lap, self.cutoff_hz, order=self.order,
                                  angle_columns=self.angle_columns)
            filtered = LapRecord(filtered.time, filtered.state,
                                 filtered.input + ff(filtered.path_position),
                                 filtered.path_position)
        else:
            filtered = filter_lap(lap, self.cutoff_hz, order=self.order,
                                  angle_columns=self.angle_columns)
        filter_ms = (_time.perf_counter() - t0) * 1e3
        flag = {"end_starts_next": True} if end_starts_next else {}  # as run_laps passes it
        update = self.ilc.update(filtered, reference, next_initial_state, **flag)
        update.timings_ms["filter"] = filter_ms
        update.timings_ms["total"] = update.timings_ms.get("total", 0.0) + filter_ms
        return update
