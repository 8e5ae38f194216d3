"""Laps flown in a world that is not the model: the disturbances of a simulated run.

A real plant never flies the model the ILC update linearises, and the update only sees what
the logger recorded. :class:`DisturbedSimulator` wraps a :class:`ClosedLoopSimulator` (built
on the plant *as flown*, which may differ from the update's model) so that every lap

* is measured with noise (:class:`MeasurementNoise`): the projection on the path, the
  feedforward look-up and the feedback use the measured state, and the lap handed to the
  update is the measured one;
* reaches the plant through an actuator (:class:`ActuatorLimits`: a rate limit and a
  saturation of the commanded input);
* has plant parameters that vary along the lap and from lap to lap (a :class:`LapSchedule`,
  e.g. a case's wind);
* is logged with defects (:class:`LoggingDefects`: dropped samples, jittered time stamps).

Every part is seeded (one independent random stream each, spawned from one seed, so turning
one part on does not change the numbers of another) and off unless given. The wrapper has the
simulator's ``simulate_lap`` signature, so :func:`~flexilc.core.run_laps` runs it unchanged;
the lap it returns is a :class:`DisturbedLap`, the logged lap that also carries the lap as
flown (``flown``) for evaluation.

:func:`band_limited_noise` is the band-limited random process of gusts and coloured noise: a
first-order (Dryden-type) filter on white noise, discretised exactly.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .errors import ConfigurationError
from .reference import Reference
from .simulate import ClosedLoopSimulator, LapDisturbance, LapTrajectory

__all__ = ["ActuatorLimits", "DisturbedLap", "DisturbedSimulator", "LapSchedule",
           "LoggingDefects", "MeasurementNoise", "band_limited_noise",
           "band_limited_noise_spectrum", "LOGGED_INPUTS"]

LOGGED_INPUTS = ("commanded", "applied")


def _check(name: str, value: float, low: float = 0.0, high: float = math.inf,
           open_high: bool = False) -> float:
    value = float(value)
    inside = low <= value < high if open_high else low <= value <= high
    if not (math.isfinite(value) and inside):
        bracket = ")" if open_high else "]"
        raise ConfigurationError(f"{name} must be a finite number in [{low:g}, {high:g}"
                                 f"{bracket}, got {value!r}")
    return value


def band_limited_noise(rng: np.random.Generator, n_samples: int, dt: float, std: float,
                       cutoff_hz: float, start: float | None = None) -> NDArray[np.float64]:
    """Samples of a stationary first-order (Dryden-type) random process.

    The process ``x' = -2 pi f_c x + sqrt(4 pi f_c) std w`` (``w`` white) has variance
    ``std**2``, autocorrelation ``std**2 exp(-2 pi f_c |tau|)`` and the one-sided spectrum
    ``4 std**2 T / (1 + (2 pi f T)**2)``, ``T = 1 / (2 pi f_c)``: flat below the cutoff
    ``f_c``, where it is half its low-frequency value, and falling 20 dB a decade above. The
    Dryden model of longitudinal turbulence has this spectrum with ``2 pi f_c = V / L``. It is
    sampled exactly (an AR(1) recursion ``x[k+1] = a x[k] + std sqrt(1 - a**2) e[k]``,
    ``a = exp(-2 pi f_c dt)``), so the samples have these statistics for any ``dt``.

    Parameters
    ----------
    rng : numpy.random.Generator
        The random stream.
    n_samples : int
        Number of samples, spaced ``dt``.
    dt : float
        Sample spacing (s), positive.
    std : float
        Standard deviation of the process (its unit), non-negative.
    cutoff_hz : float
        Cutoff frequency ``f_c`` (Hz), positive.
    start : float, optional
        The value at sample 0 (the process continued from an earlier block); drawn from the
        stationary distribution when None.

    Returns
    -------
    ndarray, shape (n_samples,)
    """
    from scipy.signal import lfilter

    _check("band_limited_noise: dt", dt, 0.0)
    _check("band_limited_noise: std", std)
    _check("band_limited_noise: cutoff_hz", cutoff_hz, 0.0)
    if not dt > 0 or not cutoff_hz > 0:
        raise ConfigurationError(f"band_limited_noise: dt and cutoff_hz must be positive, got "
                                 f"{dt!r}, {cutoff_hz!r}")
    n_samples = int(n_samples)
    if n_samples < 1:
        return np.zeros(0)
    a = math.exp(-2.0 * math.pi * cutoff_hz * dt)
    first = std * rng.standard_normal() if start is None else float(start)
    shocks = std * math.sqrt(1.0 - a * a) * rng.standard_normal(n_samples - 1)
    out = np.empty(n_samples)
    out[0] = first
    if n_samples > 1:
        out[1:] = lfilter([1.0], [1.0, -a], shocks, zi=[a * first])[0]
    return out


def band_limited_noise_spectrum(frequency_hz: ArrayLike, dt: float, std: float,
                                cutoff_hz: float) -> NDArray[np.float64]:
    """One-sided power spectral density of :func:`band_limited_noise`'s samples.

    The AR(1) sequence's ``2 std**2 (1 - a**2) dt / |1 - a exp(-2 pi i f dt)|**2`` (per Hz,
    up to the Nyquist frequency), which tends to the continuous process's
    ``4 std**2 T / (1 + (2 pi f T)**2)`` as ``dt -> 0``.

    Parameters
    ----------
    frequency_hz : array_like
        Frequencies (Hz), in [0, 1 / (2 dt)].
    dt, std, cutoff_hz : float
        As for :func:`band_limited_noise`.

    Returns
    -------
    ndarray
        The density (unit**2 per Hz), the shape of ``frequency_hz``.
    """
    f = np.asarray(frequency_hz, dtype=float)
    a = math.exp(-2.0 * math.pi * cutoff_hz * dt)
    return 2.0 * std**2 * (1 - a * a) * dt / np.abs(1 - a * np.exp(-2j * np.pi * f * dt))**2


@dataclass(frozen=True)
class MeasurementNoise:
    """Noise on the measured state: the controller and the log see the state plus it.

    Parameters
    ----------
    std : array_like, shape (n,)
        Standard deviation of the noise on each state (the state's unit), non-negative.
    cutoff_hz : float
        0 (default): white, independent from sample to sample. Positive: each state's noise
        is :func:`band_limited_noise` with this cutoff (correlated, as from a filtered
        sensor), continued from lap to lap.
    """

    std: ArrayLike
    cutoff_hz: float = 0.0

    def __post_init__(self) -> None:
        std = np.asarray(self.std, dtype=float).reshape(-1)
        if std.size == 0 or not np.isfinite(std).all() or (std < 0).any():
            raise ConfigurationError(f"MeasurementNoise.std must be finite non-negative "
                                     f"numbers, one per state, got {std.tolist()}")
        object.__setattr__(self, "std", std)
        _check("MeasurementNoise.cutoff_hz", self.cutoff_hz)

    def draw(self, rng: np.random.Generator, n_samples: int, dt: float,
             start: NDArray | None = None) -> NDArray[np.float64]:
        """Noise of ``n_samples`` recorded rows, shape (n_samples, n).

        Parameters
        ----------
        rng : numpy.random.Generator
            The random stream.
        n_samples : int
            Rows.
        dt : float
            Their spacing (s), for band-limited noise.
        start : ndarray, shape (n,), optional
            Band-limited noise: the value at row 0 (continued from the last lap).

        Returns
        -------
        ndarray, shape (n_samples, n)
        """
        if self.cutoff_hz == 0:
            return rng.standard_normal((n_samples, self.std.size)) * self.std
        columns = [band_limited_noise(rng, n_samples, dt, s, self.cutoff_hz,
                                      None if start is None else start[j])
                   for j, s in enumerate(self.std)]
        return np.ascontiguousarray(np.stack(columns, axis=1))


@dataclass(frozen=True)
class ActuatorLimits:
    """The actuator between the controller and the plant: a rate limit and a saturation.

    The plant receives the commanded input moved by at most ``rate_max * dt`` per
    integration step from the last input it received, then clipped to within
    ``saturation`` of its centre (``saturation_state``).

    Parameters
    ----------
    rate_max : array_like, shape (m,)
        Largest rate of each input (input unit per s); inf for none.
    saturation : array_like, shape (m,)
        Largest distance of each input from its centre; inf for none.
    saturation_state : array_like of int, shape (m,)
        The centre of input j: state ``saturation_state[j]`` (e.g. a heading set-point
        within a bound of the heading: the turn the inner loop can command), or -1 for 0.
    """

    rate_max: ArrayLike
    saturation: ArrayLike
    saturation_state: ArrayLike

    def __post_init__(self) -> None:
        rate = np.asarray(self.rate_max, dtype=float).reshape(-1)
        sat = np.asarray(self.saturation, dtype=float).reshape(-1)
        centre = np.asarray(self.saturation_state, dtype=np.intp).reshape(-1)
        if not (rate.size == sat.size == centre.size) or rate.size == 0:
            raise ConfigurationError(f"ActuatorLimits: rate_max, saturation and "
                                     f"saturation_state need one value per input, got "
                                     f"{rate.size}, {sat.size}, {centre.size}")
        for name, values in (("rate_max", rate), ("saturation", sat)):
            if np.isnan(values).any() or not (values > 0).all():
                raise ConfigurationError(f"ActuatorLimits.{name} must be positive (inf: no "
                                         f"bound), got {values.tolist()}")
        object.__setattr__(self, "rate_max", rate)
        object.__setattr__(self, "saturation", sat)
        object.__setattr__(self, "saturation_state", centre)


@dataclass(frozen=True)
class LoggingDefects:
    """Defects of the logged lap: dropped samples and jittered time stamps.

    Parameters
    ----------
    drop_fraction : float
        Probability, in [0, 0.9], that a logged sample is lost. The first sample of the lap
        proper (and a lead-in row) and the last two samples (the lap boundary, which the
        next lap starts from) are always kept.
    jitter_s : float
        Each time stamp is off by a uniform random amount in ``[-jitter_s, jitter_s]`` (s);
        less than half the sample spacing, so that the stamps still increase.
    """

    drop_fraction: float = 0.0
    jitter_s: float = 0.0

    def __post_init__(self) -> None:
        _check("LoggingDefects.drop_fraction", self.drop_fraction, 0.0, 0.9)
        _check("LoggingDefects.jitter_s", self.jitter_s)

    def apply(self, rng: np.random.Generator, lap: LapTrajectory) -> LapTrajectory:
        """The lap as logged.

        Parameters
        ----------
        rng : numpy.random.Generator
            The random stream.
        lap : LapTrajectory
            The lap as measured.

        Returns
        -------
        LapTrajectory
            The kept rows, with jittered times (``lap_time`` is the logged boundary time).
        """
        M = len(lap.time)
        keep = np.ones(M, dtype=bool)
        if self.drop_fraction > 0 and M > lap.n_lead_in + 3:
            inner = slice(lap.n_lead_in + 1, M - 2)
            keep[inner] = rng.random(M - 2 - lap.n_lead_in - 1) >= self.drop_fraction
        time = lap.time[keep].copy()
        if self.jitter_s > 0:
            time += rng.uniform(-self.jitter_s, self.jitter_s, time.shape)
        return LapTrajectory(time=time, state=lap.state[keep], input=lap.input[keep],
                             path_position=lap.path_position[keep], lap_time=float(time[-1]),
                             n_lead_in=lap.n_lead_in)


class LapSchedule:
    """Plant parameters that vary along a lap and from lap to lap (subclass it).

    :class:`DisturbedSimulator` calls :meth:`values` before each lap, :meth:`advance` after
    it, and then stores :meth:`info` with the lap (e.g. the lap's mean wind).
    """

    def values(self, rng: np.random.Generator, lap_index: int, n_steps: int,
               dt: float) -> tuple[NDArray, NDArray]:
        """The parameters of the coming lap, as :class:`LapDisturbance` takes them.

        Parameters
        ----------
        rng : numpy.random.Generator
            The schedule's random stream.
        lap_index : int
            Laps flown before this one by the simulator (0 for its first).
        n_steps : int
            Rows to give (the largest number of steps the lap may take, plus 2).
        dt : float
            Integration step (s): row k holds the values over ``[k dt, (k + 1) dt)``.

        Returns
        -------
        param_index : ndarray of int, shape (P,)
            Entries of the plant's compiled parameters that vary.
        param_values : ndarray, shape (n_steps, P)
        """
        raise NotImplementedError

    def advance(self, steps_flown: int) -> None:
        """Called after the lap with the number of steps it took (a process continued from
        lap to lap starts the next lap where this one ended).

        Parameters
        ----------
        steps_flown : int
            Integration steps of the lap (its rows after the lead-in, less the boundary).
        """

    def info(self) -> dict:
        """Facts about the lap just flown, stored in :attr:`DisturbedLap.info`."""
        return {}


@dataclass
class DisturbedLap(LapTrajectory):
    """A lap as logged (what the update sees), with the lap as flown.

    Parameters
    ----------
    time, state, input, path_position, lap_time, n_lead_in :
        As :class:`LapTrajectory`: the logged samples (measured states, commanded inputs,
        the controller's path positions, logged times).
    flown : LapTrajectory or None
        The lap as flown: true states, the inputs the plant received, the true path
        positions, at the true sample times, every sample.
    info : dict
        What the :class:`LapSchedule` said about the lap (e.g. ``{'wind_mps': ...}``).
    """

    flown: LapTrajectory | None = None
    info: dict = field(default_factory=dict)


class DisturbedSimulator:
    """A :class:`ClosedLoopSimulator` flown in a disturbed world (module docstring).

    Continuous operation hands a lap's last *logged* state to the next lap (as hardware
    would); the plant itself goes on from its true state: when ``x0`` is the last logged
    boundary state, the next lap starts from the true one (and the actuator from the input
    the plant last received).

    Parameters
    ----------
    simulator : ClosedLoopSimulator
        The closed loop on the plant as flown (its dynamics may differ from the model the
        update uses).
    noise : MeasurementNoise, optional
    actuator : ActuatorLimits, optional
    logging : LoggingDefects, optional
    schedule : LapSchedule, optional
    seed : int
        Seed of every random stream (non-negative).
    logged_input : {'commanded', 'applied'}
        The input the logged lap (and so the update) holds: 'commanded' (default), what the
        controller sent; 'applied', what the plant received after the actuator's rate
        limit and saturation (an actuator that reports its position, or a known actuator
        model run on the commands). The update linearises about the logged input and adds
        its change to it (:class:`~flexilc.core.FlexibleTimeILC`), so with 'applied' the
        next feedforward starts from what the actuator delivered: an anti-windup of the
        learned feedforward. Without an actuator both are the same.
    """

    def __init__(self, simulator: ClosedLoopSimulator, *, noise: MeasurementNoise | None = None,
                 actuator: ActuatorLimits | None = None, logging: LoggingDefects | None = None,
                 schedule: LapSchedule | None = None, seed: int = 0,
                 logged_input: str = "commanded") -> None:
        plant = simulator.plant
        if noise is not None and noise.std.size != plant.n_states:
            raise ConfigurationError(f"MeasurementNoise.std has {noise.std.size} values, the "
                                     f"plant {plant.n_states} states")
        if actuator is not None and actuator.rate_max.size != plant.n_inputs:
            raise ConfigurationError(f"ActuatorLimits has {actuator.rate_max.size} inputs, the "
                                     f"plant {plant.n_inputs}")
        if logging is not None and not 2 * logging.jitter_s < simulator.dt:
            raise ConfigurationError(f"LoggingDefects.jitter_s ({logging.jitter_s:g} s) must "
                                     f"be less than half the sample spacing dt = "
                                     f"{simulator.dt:g} s, or the time stamps could go back")
        if int(seed) < 0:
            raise ConfigurationError(f"seed must be a non-negative integer, got {seed}")
        if logged_input not in LOGGED_INPUTS:
            raise ConfigurationError(f"logged_input must be one of {', '.join(LOGGED_INPUTS)}, "
                                     f"got {logged_input!r}")
        self.logged_input = logged_input
        self.simulator, self.noise, self.actuator = simulator, noise, actuator
        self.logging, self.schedule, self.seed = logging, schedule, int(seed)
        streams = np.random.SeedSequence(self.seed).spawn(3)
        self._noise_rng, self._log_rng, self._schedule_rng = (np.random.default_rng(s)
                                                               for s in streams)
        self.laps_flown = 0
        self._noise_end: NDArray | None = None
        self._handover: tuple[NDArray, NDArray, tuple[NDArray, NDArray]] | None = None

    def __getattr__(self, name: str):
        # dt, plant, max_lap_time, ...: those of the simulator flown
        if name == "simulator":
            raise AttributeError(name)
        return getattr(self.simulator, name)

    def simulate_lap(self, x0: NDArray[np.float64], reference: Reference, s_guess: float = 0.0,
                     lead_in: tuple[NDArray, NDArray] | None = None) -> DisturbedLap:
        """Fly one disturbed lap (as :meth:`ClosedLoopSimulator.simulate_lap`).

        Parameters
        ----------
        x0 : ndarray, shape (n,)
            Start state (the last logged boundary state continues from the true one).
        reference : Reference
        s_guess : float
            Where on the path ``x0`` is expected.
        lead_in : (state, input), optional
            The previous lap's last logged step (replaced by the flown one when the lap
            continues the last).

        Returns
        -------
        DisturbedLap
            The logged lap, with ``flown`` and ``info``.

        Raises
        ------
        PathLostError
            As the simulator's (carrying the measured samples so far).
        """
        sim = self.simulator
        x0 = np.asarray(x0, dtype=float)
        handover = self._handover
        if handover is not None and np.array_equal(x0, handover[0]):
            x0, lead_in = handover[1], handover[2]
        rows = int(math.ceil(sim.max_lap_time / sim.dt)) + 2
        parts = {}
        if self.noise is not None:
            parts["noise"] = self.noise.draw(self._noise_rng, rows, sim.dt, self._noise_end)
        if self.actuator is not None:
            parts.update(rate_max=self.actuator.rate_max, saturation=self.actuator.saturation,
                         saturation_state=self.actuator.saturation_state)
        info = {}
        if self.schedule is not None:
            index, values = self.schedule.values(self._schedule_rng, self.laps_flown, rows,
                                                 sim.dt)
            parts.update(param_index=index, param_values=values)
        measured, flown = sim.simulate_disturbed_lap(x0, reference, s_guess, lead_in,
                                                     LapDisturbance(**parts))
        if self.logged_input == "applied" and measured.input is not flown.input:
            # the same rows and times: only the input column changes
            measured = replace(measured, input=flown.input)
        logged = measured if self.logging is None else self.logging.apply(self._log_rng,
                                                                          measured)
        steps = len(flown.time) - flown.n_lead_in - 1
        if self.schedule is not None:
            self.schedule.advance(steps)
            info = dict(self.schedule.info())
        if self.noise is not None and self.noise.cutoff_hz > 0:
            self._noise_end = parts["noise"][len(measured.time) - 1]
        self.laps_flown += 1
        self._handover = (logged.state[-1].copy(), flown.state[-1].copy(),
                          (flown.state[-2].copy(), flown.input[-2].copy()))
        return DisturbedLap(time=logged.time, state=logged.state, input=logged.input,
                            path_position=logged.path_position, lap_time=logged.lap_time,
                            n_lead_in=logged.n_lead_in, flown=flown, info=info)
