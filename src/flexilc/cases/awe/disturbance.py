"""The AWE case in a world that is not its model: wind, mismatch, noise, actuator, logging.

Built on :mod:`flexilc.core`'s disturbance mechanisms (:class:`~flexilc.core.DisturbedSimulator`
and its parts); what is kite-specific lives here:

* **Wind.** A crosswind kite flies at a speed proportional to the wind (Loyd), so the wind
  ``w(t)`` enters eq. (27) as a scale of the velocity polar: ``V_ss(psi) w(t) / w_0`` with
  ``w_0 = plant.wind_mps`` (:func:`awe_flown_dynamics`). ``w(t)`` is the lap's wind level
  (from lap to lap: a ramp and/or a bounded random walk) plus gusts within the lap
  (:func:`~flexilc.core.band_limited_noise`, a Dryden-type first-order process, continued
  from lap to lap). The update's model keeps ``w_0``.
* **EAR with the lap's wind.** The power augmentation ratio compares the kite with the wind
  it flies in: with ``v`` proportional to ``w`` it does not change with the wind, so the EAR
  of a disturbed lap is computed with the lap's wind level (:func:`flown_lap_metrics`);
  with ``w_0`` a 10 % stronger wind alone would read as a 25 % higher EAR. The lap's wind is
  its mean over the lap, gusts included (a lap in a gusty 4.3 m/s read 11 % higher with
  the level of 4 m/s).
* **Mismatch.** The plant flown has ``tau_v (1 + mismatch_tau_v)``, ``tau_psi (1 +
  mismatch_tau_psi)`` and the polar scaled by ``1 + mismatch_polar``.
* **Noise** on the measured position (both coordinates), speed and heading; the **actuator**
  rate-limits the heading set-point and keeps it within ``heading_saturation_deg`` of the
  heading (the turn the inner loop can command: ``|u - psi| / tau_psi`` is the turn rate);
  **logging** drops samples and jitters the time stamps.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace

import numpy as np

from flexilc.core import (
    DYNAMICS_SIGNATURE,
    ActuatorLimits,
    ClosedLoopSimulator,
    ConfigurationError,
    DisturbedLap,
    DisturbedSimulator,
    LapResult,
    LapSchedule,
    LoggingDefects,
    MeasurementNoise,
    Plant,
    band_limited_noise,
    typed_kernel,
)

from .metrics import energy_augmentation_ratio
from .polar import polar_speed

__all__ = ["DisturbanceParameters", "WindSchedule", "awe_flown_dynamics", "awe_flown_plant",
           "disturbed_simulator", "flown_lap_metrics"]

_POLAR = 3  # where the packed polar starts in the flown plant's params
PSI_INDEX = 3


@dataclass(frozen=True)
class DisturbanceParameters:
    """The ``[disturbance]`` section: every part 0 (off) by default.

    Parameters
    ----------
    wind_ramp_frac_per_lap : float
        Change of the wind level from one lap to the next, as a fraction of ``w_0`` per
        lap, in [-0.1, 0.1] (0.001: +10 % over 100 laps).
    wind_walk_frac : float
        Standard deviation of a random-walk step of the wind level per lap, as a fraction
        of ``w_0``, >= 0.
    wind_bound_frac : float
        The wind level stays within ``w_0 (1 +- wind_bound_frac)``, in [0, 0.9] (default
        0.25).
    gust_std_mps : float
        Standard deviation of the gusts within a lap (m/s), >= 0.
    gust_cutoff_hz : float
        Cutoff of the gust spectrum (Hz), > 0 (default 0.2: correlation time 0.8 s).
    noise_position_m, noise_speed_mps, noise_heading_deg : float
        Standard deviation of the white measurement noise on each position coordinate (m),
        the speed (m/s) and the heading (deg), >= 0.
    mismatch_tau_v, mismatch_tau_psi, mismatch_polar : float
        Relative error of the plant flown against the model, in [-0.5, 0.5]: it flies
        ``tau_v (1 + mismatch_tau_v)`` etc.
    heading_rate_max_deg_s : float
        Rate limit of the heading set-point (deg/s); 0 = none.
    heading_saturation_deg : float
        The set-point stays within this of the heading (deg); 0 = none.
    log_drop_fraction : float
        Fraction of logged samples lost, in [0, 0.9].
    log_jitter_s : float
        Time-stamp jitter (s, uniform in +-), below half of ``control.dt_s``.
    """

    wind_ramp_frac_per_lap: float = 0.0
    wind_walk_frac: float = 0.0
    wind_bound_frac: float = 0.25
    gust_std_mps: float = 0.0
    gust_cutoff_hz: float = 0.2
    noise_position_m: float = 0.0
    noise_speed_mps: float = 0.0
    noise_heading_deg: float = 0.0
    mismatch_tau_v: float = 0.0
    mismatch_tau_psi: float = 0.0
    mismatch_polar: float = 0.0
    heading_rate_max_deg_s: float = 0.0
    heading_saturation_deg: float = 0.0
    log_drop_fraction: float = 0.0
    log_jitter_s: float = 0.0

    def __post_init__(self) -> None:
        ranges = {"wind_bound_frac": (0.0, 0.9), "log_drop_fraction": (0.0, 0.9),
                  "mismatch_tau_v": (-0.5, 0.5), "mismatch_tau_psi": (-0.5, 0.5),
                  "mismatch_polar": (-0.5, 0.5),
                  "wind_ramp_frac_per_lap": (-0.1, 0.1)}
        for f in fields(self):
            value = getattr(self, f.name)
            low, high = ranges.get(f.name, (0.0, math.inf))
            if isinstance(value, bool) or not isinstance(value, int | float) or not (
                    math.isfinite(value) and low <= value <= high):
                where = f"in [{low:g}, {high:g}]" if math.isfinite(high) else "a number >= 0"
                raise ConfigurationError(f"{f.name} must be {where}, got {value!r}")
        if not self.gust_cutoff_hz > 0:
            raise ConfigurationError(f"gust_cutoff_hz must be positive, got "
                                     f"{self.gust_cutoff_hz!r}")

    @property
    def active(self) -> bool:
        """Whether any part is on (else the run is the undisturbed one, bit for bit)."""
        return any(getattr(self, f.name) != 0 for f in fields(self)
                   if f.name not in ("wind_bound_frac", "gust_cutoff_hz"))

    @property
    def wind_varies(self) -> bool:
        """Whether the wind changes (from lap to lap or within a lap)."""
        return bool(self.wind_ramp_frac_per_lap or self.wind_walk_frac or self.gust_std_mps)


@typed_kernel(DYNAMICS_SIGNATURE)
def awe_flown_dynamics(x, u, params, out):  # pragma: no cover - compiled
    """Eq. (27) with the polar scaled: ``params = [scale, tau_v, tau_psi, packed polar]``.

    ``v' = (scale V_ss(psi) - v) / tau_v``; ``scale = (1 + mismatch_polar) w(t) / w_0``.

    Parameters
    ----------
    x : ndarray, shape (4,)
        ``[r_x, r_y, v, psi]``.
    u : ndarray, shape (1,)
        Heading set-point (rad).
    params : ndarray
        ``[scale, tau_v (s), tau_psi (s), polar packed]``.
    out : ndarray, shape (4,)
        Written: ``x_dot``.
    """
    v, psi = x[2], x[3]
    out[0] = v * math.cos(psi)
    out[1] = v * math.sin(psi)
    out[2] = (params[0] * polar_speed(psi, params, _POLAR) - v) / params[1]
    out[3] = (u[0] - psi) / params[2]


def awe_flown_plant(polar, tau_v: float, tau_psi: float, polar_scale: float = 1.0) -> Plant:
    """The plant flown: eq. (27) with time constants and a polar scale of its own.

    Parameters
    ----------
    polar : ParametricPolar or TabulatedPolar
        The model's velocity polar.
    tau_v, tau_psi : float
        The flown time constants (s).
    polar_scale : float
        Factor on ``V_ss`` (parameter 0 of :func:`awe_flown_dynamics`, which a
        :class:`WindSchedule` varies along the lap).

    Returns
    -------
    Plant
        Compiled, without Jacobians (only flown, never linearised).
    """
    params = np.concatenate([[float(polar_scale), float(tau_v), float(tau_psi)],
                             polar.packed()])
    return Plant.from_kernels(awe_flown_dynamics, params, 4, 1, (0, 1),
                              state_names=("rx_m", "ry_m", "v_mps", "psi_rad"),
                              input_names=("u_rad",))


class WindSchedule(LapSchedule):
    """The wind along and between laps, as the flown plant's polar scale (parameter 0).

    Parameters
    ----------
    wind_mps : float
        ``w_0``, the model's wind (m/s).
    disturbance : DisturbanceParameters
        Its wind and gust parts and ``mismatch_polar``.
    """

    def __init__(self, wind_mps: float, disturbance: DisturbanceParameters) -> None:
        self.wind_mps, self.d = float(wind_mps), disturbance
        self.level = self.wind_mps
        self._gust_start: float | None = None
        self._gusts = np.zeros(0)
        self._mean = self.level

    def values(self, rng, lap_index, n_steps, dt):
        """Polar scale ``(1 + mismatch_polar) (level + gust(t)) / w_0`` for each step.

        Parameters
        ----------
        rng : numpy.random.Generator
            The schedule's stream.
        lap_index : int
            Laps flown before (0: the first lap flies at ``w_0``).
        n_steps : int
            Rows.
        dt : float
            Step (s).

        Returns
        -------
        param_index, param_values : ndarray
        """
        d, w0 = self.d, self.wind_mps
        if lap_index > 0:
            step = d.wind_ramp_frac_per_lap
            if d.wind_walk_frac:
                step += d.wind_walk_frac * rng.standard_normal()
            step *= w0
            low, high = w0 * (1 - d.wind_bound_frac), w0 * (1 + d.wind_bound_frac)
            self.level = min(max(self.level + step, low), high)
        if d.gust_std_mps:
            self._gusts = band_limited_noise(rng, n_steps, dt, d.gust_std_mps,
                                             d.gust_cutoff_hz, self._gust_start)
            wind = self.level + self._gusts
        else:
            wind = np.full(1, self.level)
        # a gust cannot blow the kite backwards: the wind is kept at 10 % of w_0 or more
        wind = np.maximum(wind, 0.1 * w0)
        scale = (1.0 + d.mismatch_polar) * wind / w0
        return np.array([0]), np.ascontiguousarray(scale.reshape(-1, 1))

    def advance(self, steps_flown: int) -> None:
        """The next lap's gusts start where this lap's ended.

        Parameters
        ----------
        steps_flown : int
            Steps of the lap.
        """
        self._mean = self.level
        if self._gusts.size:
            end = min(steps_flown, self._gusts.size - 1)
            self._gust_start = float(self._gusts[end])
            self._mean = float(np.mean(np.maximum(self.level + self._gusts[:max(end, 1)],
                                                  0.1 * self.wind_mps)))

    def info(self) -> dict:
        """``{'wind_mps': the lap's mean wind, 'wind_level_mps': its level without gusts}``."""
        return {"wind_mps": self._mean, "wind_level_mps": self.level}


def disturbed_simulator(case, disturbance: DisturbanceParameters, seed: int = 0,
                        logged_input: str = "commanded"):
    """The AWE case's closed loop in the world ``disturbance`` describes.

    Parameters
    ----------
    case : AWECase
        The case (its plant, polar, pursuit and simulator settings are the model's).
    disturbance : DisturbanceParameters
        What differs; when nothing is on, ``case.simulator`` itself is returned.
    seed : int
        Seed of every random part (``disturbance.seed``).
    logged_input : {'commanded', 'applied'}
        The heading set-point the logged lap holds (``ilc.logged_input``;
        :class:`~flexilc.core.DisturbedSimulator`): the one commanded, or the one the
        plant received from the actuator.

    Returns
    -------
    AWESimulator or DisturbedSimulator
    """
    if not disturbance.active:
        return case.simulator
    p, d, model = case.params, disturbance, case.simulator
    plant = awe_flown_plant(case.polar, p.tau_v_s * (1 + d.mismatch_tau_v),
                            p.tau_psi_s * (1 + d.mismatch_tau_psi), 1 + d.mismatch_polar)
    flown = ClosedLoopSimulator(plant, model.feedback, dt=model.dt,
                                projection_window=model.projection_window,
                                projection_method=model.projection_method,
                                max_lap_time=model.max_lap_time,
                                max_path_distance=model.max_path_distance)
    noise = None
    if d.noise_position_m or d.noise_speed_mps or d.noise_heading_deg:
        noise = MeasurementNoise([d.noise_position_m, d.noise_position_m, d.noise_speed_mps,
                                  math.radians(d.noise_heading_deg)])
    actuator = None
    if d.heading_rate_max_deg_s or d.heading_saturation_deg:
        actuator = ActuatorLimits(
            [math.radians(d.heading_rate_max_deg_s) or math.inf],
            [math.radians(d.heading_saturation_deg) or math.inf], [PSI_INDEX])
    logging = None
    if d.log_drop_fraction or d.log_jitter_s:
        try:
            logging = LoggingDefects(d.log_drop_fraction, d.log_jitter_s)
        except ConfigurationError as error:
            raise ConfigurationError(f"disturbance.{error}") from None
    schedule = WindSchedule(p.wind_mps, d) if d.wind_varies else None
    return DisturbedSimulator(flown, noise=noise, actuator=actuator, logging=logging,
                              schedule=schedule, seed=seed, logged_input=logged_input)


def flown_lap_metrics(case, lap: LapResult):
    """:func:`~flexilc.cases.awe.lap_metrics` of the lap as flown, with the lap's wind.

    For a :class:`~flexilc.core.DisturbedLap`: the true states, path positions and times,
    and the EAR (eq. 34) with the lap's wind level (module docstring); any other lap as
    :func:`~flexilc.cases.awe.lap_metrics` gives it.

    Parameters
    ----------
    case : AWECase
        The case.
    lap : LapResult
        The lap.

    Returns
    -------
    LapMetrics
    """
    from .case import V_INDEX, lap_metrics

    tr = lap.trajectory
    if not isinstance(tr, DisturbedLap) or tr.flown is None:
        return lap_metrics(case, lap)
    flown = tr.flown
    metrics = lap_metrics(case, replace(lap, trajectory=flown))
    wind = tr.info.get("wind_mps", case.params.wind_mps)
    if wind == case.params.wind_mps:
        return metrics
    rows = slice(flown.n_lead_in, None)
    ear = energy_augmentation_ratio(flown.time[rows], flown.state[rows, V_INDEX], wind)
    return replace(metrics, ear=ear)
