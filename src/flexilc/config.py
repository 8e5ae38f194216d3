"""The run configuration of ``flexilc run``: a TOML file, every key optional.

Sections and keys (defaults: Table I of the paper and docs/model.md)::

    [path]    kind ('figure8' | 'ellipse'), width_m, height_m
    [plant]   vmax_mps, polar_a, polar_k, polar_csv, tau_v_s, tau_psi_s, wind_mps
    [ilc]     waypoints, tol_x_m, tol_y_m, waypoint_margin_m, final_heading_tol_deg,
              du_lim_deg, ds, linearization, feedforward_interpolation,
              path_parameterization, lp_method, start_deviation_model, feedforward_resolution,
              end_state_value ('none' | 'next_lap': value the end state as the next lap's
              start in continuous operation),
              inner_iterations,
              final_heading_margin_deg, ff_change_lim_deg, objective, box_slack_penalty,
              step_rule ('fixed' | 'trust_region' | 'proximal'), step_du_min_deg, step_du_max_deg,
              step_grow, step_shrink, step_position_tol_m, step_du_floor_deg (0 = off: a
              floor of the trust region that adapts to the prediction error), step_floor_tol_m
    [constraints] corridor_m, corridor_s, turn_rate_max_rad_s, turn_rate_margin_rad_s,
              speed_min_mps, heading_rate_max_deg_s
    [control] lead, dt_s, max_path_distance_m, max_lap_time_s
    [run]     laps, mode ('discrete' | 'continuous'), convergence_tol, on_update_error
              ('stop' | 'keep_feedforward'), method ('flexible_time' | 'feedback_only' |
              'fixed_time': the learning method or a baseline, docs/compare.md)
    [disturbance] seed (the seed of every random disturbance of the run), and the
              disturbances (DisturbanceParameters, all 0 = off): wind_ramp_frac_per_lap,
              wind_walk_frac, wind_bound_frac, gust_std_mps, gust_cutoff_hz,
              noise_position_m, noise_speed_mps, noise_heading_deg, mismatch_tau_v,
              mismatch_tau_psi, mismatch_polar, heading_rate_max_deg_s,
              heading_saturation_deg, log_drop_fraction, log_jitter_s
    [ilc] lap_filter_hz (0 = off): filter each logged lap before the update
    [ilc] logged_input ('commanded' | 'applied'): the input the update learns from
    [ilc] model_heading_rate_max_deg_s, model_heading_saturation_deg (0 = off): a known
              heading actuator in the inner iterations' model (needs inner_iterations);
              model_saturation ('two_sided' | 'one_sided': how the update linearises
              through its saturation), model_saturation_tol (fraction of the saturation)
    [ilc] waypoint_rows ('node' | 'closest_pass'): where the LP holds a lap in a waypoint
              box (at the grid node s_w, or at the lap's closest pass between its neighbours)
    [ilc] path_respacing_ratio (default 3; 0 = off): how unevenly the learned path's grid
              may be spread before its nodes are moved along the path (docs/long_runs.md)
    [ilc] tube_radius_m (0 = off), tube_start_lap, tube_corridor_m (0 = off),
              tube_max_solve_s, tube_correct, tube_centre_on_miss, tube_intervals: the
              tube-OCP update from tube_start_lap on (flexilc.core.TubeILC; needs casadi)

An unknown section or key, a key outside any section, a value of the wrong type or out of
range (NaN and inf included), or a file that is not UTF-8 TOML raises
:class:`~flexilc.core.ConfigurationError` naming the file or ``section.key`` before anything
runs. A relative ``plant.polar_csv`` is read from the configuration file's folder (from the
working directory when given by ``--set``) and recorded as an absolute path.
"""

from __future__ import annotations

import codecs
import math
import os
import re
import reprlib
import tomllib
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path

import tomli_w

from .cases.awe import AWEParameters, DisturbanceParameters
from .core import LOGGED_INPUTS, MODES, ConfigurationError, ILCSettings

__all__ = ["RunConfig", "load_config", "config_from_dict", "read_toml", "SCHEMA", "METHODS",
           "given_keys"]

METHODS = ("flexible_time", "feedback_only", "fixed_time")
"""What ``run.method`` may be: the paper's flexible-time ILC (default), or a baseline on the
same plant, path, waypoints and feedback -- no learning, or fixed-time point-to-point ILC
(:mod:`flexilc.core.fixed_time`)."""

# section -> key -> (target, field name, type)
_AWE, _ILC, _RUN, _DIST = "awe", "ilc", "run", "disturbance"
SCHEMA: dict[str, dict[str, tuple[str, str, type]]] = {
    "path": {"kind": (_AWE, "path_kind", str), "width_m": (_AWE, "width_m", float),
             "height_m": (_AWE, "height_m", float)},
    "plant": {"vmax_mps": (_AWE, "vmax_mps", float), "polar_a": (_AWE, "polar_a", float),
              "polar_k": (_AWE, "polar_k", float), "polar_csv": (_AWE, "polar_csv", str),
              "tau_v_s": (_AWE, "tau_v_s", float), "tau_psi_s": (_AWE, "tau_psi_s", float),
              "wind_mps": (_AWE, "wind_mps", float)},
    "ilc": {"waypoints": (_AWE, "waypoints", list), "tol_x_m": (_AWE, "tol_x_m", float),
            "tol_y_m": (_AWE, "tol_y_m", float),
            "waypoint_margin_m": (_AWE, "waypoint_margin_m", float),
            "final_heading_tol_deg": (_AWE, "final_heading_tol_deg", float),
            "final_heading_margin_deg": (_AWE, "final_heading_margin_deg", float),
            "ff_change_lim_deg": (_AWE, "ff_change_lim_deg", float),
            "du_lim_deg": (_AWE, "du_lim_deg", float), "ds": (_AWE, "ds", float),
            "linearization": (_ILC, "linearization", str),
            "feedforward_interpolation": (_ILC, "feedforward_interpolation", str),
            "path_parameterization": (_ILC, "path_parameterization", str),
            "start_deviation_model": (_ILC, "start_deviation_model", str),
            "feedforward_resolution": (_ILC, "feedforward_resolution", int),
            "inner_iterations": (_ILC, "inner_iterations", int),
            "lp_method": (_ILC, "lp_method", str),
            "end_state_value": (_ILC, "end_state_value", str),
            "objective": (_AWE, "objective", str),
            "box_slack_penalty": (_AWE, "box_slack_penalty", float),
            "step_rule": (_AWE, "step_rule", str),
            "step_du_min_deg": (_AWE, "step_du_min_deg", float),
            "step_du_max_deg": (_AWE, "step_du_max_deg", float),
            "step_grow": (_AWE, "step_grow", float),
            "step_shrink": (_AWE, "step_shrink", float),
            "step_position_tol_m": (_AWE, "step_position_tol_m", float),
            "model_heading_rate_max_deg_s": (_AWE, "model_heading_rate_max_deg_s", float),
            "model_heading_saturation_deg": (_AWE, "model_heading_saturation_deg", float),
            "step_du_floor_deg": (_AWE, "step_du_floor_deg", float),
            "step_floor_tol_m": (_AWE, "step_floor_tol_m", float)},
    "constraints": {"corridor_m": (_AWE, "corridor_m", float),
                    "corridor_s": (_AWE, "corridor_s", list),
                    "turn_rate_max_rad_s": (_AWE, "turn_rate_max_rad_s", float),
                    "turn_rate_margin_rad_s": (_AWE, "turn_rate_margin_rad_s", float),
                    "heading_rate_max_deg_s": (_AWE, "heading_rate_max_deg_s", float),
                    "speed_min_mps": (_AWE, "speed_min_mps", float)},
    "control": {"lead": (_AWE, "lead", float), "dt_s": (_AWE, "dt_s", float),
                "max_path_distance_m": (_AWE, "max_path_distance_m", float),
                "max_lap_time_s": (_AWE, "max_lap_time_s", float)},
    "run": {"laps": (_RUN, "laps", int), "mode": (_RUN, "mode", str),
            "convergence_tol": (_RUN, "convergence_tol", float),
            "on_update_error": (_RUN, "on_update_error", str),
            "method": (_RUN, "method", str)},
    "disturbance": {"seed": (_RUN, "seed", int),
                    **{f.name: (_DIST, f.name, float) for f in fields(DisturbanceParameters)}},
}
SCHEMA["ilc"]["lap_filter_hz"] = (_RUN, "lap_filter_hz", float)
SCHEMA["ilc"]["logged_input"] = (_RUN, "logged_input", str)
SCHEMA["ilc"]["model_saturation"] = (_ILC, "model_saturation", str)
SCHEMA["ilc"]["model_saturation_tol"] = (_ILC, "model_saturation_tol", float)
SCHEMA["ilc"]["waypoint_rows"] = (_ILC, "waypoint_rows", str)
SCHEMA["ilc"]["path_respacing_ratio"] = (_ILC, "path_respacing_ratio", float)
# the tube-OCP update (docs/robustness.md, "The tube update as an option"; needs casadi)
SCHEMA["ilc"]["tube_radius_m"] = (_RUN, "tube_radius_m", float)
SCHEMA["ilc"]["tube_start_lap"] = (_RUN, "tube_start_lap", int)
SCHEMA["ilc"]["tube_corridor_m"] = (_RUN, "tube_corridor_m", float)
SCHEMA["ilc"]["tube_max_solve_s"] = (_RUN, "tube_max_solve_s", float)
SCHEMA["ilc"]["tube_correct"] = (_RUN, "tube_correct", bool)
SCHEMA["ilc"]["tube_centre_on_miss"] = (_RUN, "tube_centre_on_miss", bool)
SCHEMA["ilc"]["tube_intervals"] = (_RUN, "tube_intervals", int)


@dataclass(frozen=True)
class RunConfig:
    """A resolved configuration: the AWE parameters, the ILC settings and the run.

    ``method`` (``run.method``, one of :data:`METHODS`) chooses the learning method or a
    baseline; the other fields are the keys of their sections.
    """

    params: AWEParameters = field(default_factory=AWEParameters)
    ilc: ILCSettings = field(default_factory=ILCSettings)
    laps: int = 25
    mode: str = "discrete"
    convergence_tol: float = 0.005
    on_update_error: str = "stop"
    seed: int = 0
    method: str = "flexible_time"
    disturbance: DisturbanceParameters = field(default_factory=DisturbanceParameters)
    lap_filter_hz: float = 0.0
    logged_input: str = "commanded"
    tube_radius_m: float = 0.0
    tube_start_lap: int = 1
    tube_corridor_m: float = 0.0
    tube_max_solve_s: float = 10.0
    tube_correct: bool = True
    tube_centre_on_miss: bool = True
    tube_intervals: int = 200

    def to_toml(self) -> str:
        """The configuration with every key, as TOML (written to ``config.toml``)."""
        sources = {_AWE: asdict(self.params), _ILC: asdict(self.ilc),
                   _RUN: {"laps": self.laps, "mode": self.mode,
                          "convergence_tol": self.convergence_tol,
                          "on_update_error": self.on_update_error, "seed": self.seed,
                          "method": self.method,
                          "lap_filter_hz": self.lap_filter_hz,
                          "logged_input": self.logged_input,
                          **{f.name: getattr(self, f.name) for f in fields(self)
                             if f.name.startswith("tube_")}},
                   _DIST: asdict(self.disturbance)}
        doc = {section: {key: (list(sources[target][name]) if typ is list
                               else sources[target][name])
                         for key, (target, name, typ) in keys.items()}
               for section, keys in SCHEMA.items()}
        return tomli_w.dumps(doc)


# field name -> its "section.key", key -> its section (each key name is in one section only)
_KEY_OF = {name: f"{section}.{key}" for section, keys in SCHEMA.items()
           for key, (_, name, _) in keys.items()}
_HOME = {key: section for section, keys in SCHEMA.items() for key in keys}
_SECTIONS = ", ".join(f"[{section}]" for section in SCHEMA)
# a configuration has about 30 short keys (config.toml of a run: 0.6 kB); anything over 1 MiB
# is some other file (or /dev/zero), refused before it is read into memory
_MAX_BYTES = 1 << 20
_SHOW = reprlib.Repr()
_SHOW.maxstring, _SHOW.maxother, _SHOW.maxlist = 40, 40, 6


def _coerce(key: str, value, typ: type):
    if typ is bool:
        if not isinstance(value, bool):
            raise ConfigurationError(f"{key} must be true or false, got {_SHOW.repr(value)}")
        return value
    if typ is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigurationError(f"{key} must be a number, got {_SHOW.repr(value)}")
        return _finite(key, value)
    if typ is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigurationError(f"{key} must be an integer, got {_SHOW.repr(value)}")
        return value
    if typ is str:
        if not isinstance(value, str):
            raise ConfigurationError(f"{key} must be a string, got {_SHOW.repr(value)}")
        return value
    if typ is list:
        if not isinstance(value, list) or not value or not all(
                isinstance(v, int | float) and not isinstance(v, bool) for v in value):
            raise ConfigurationError(f"{key} must be a non-empty list of numbers, got "
                                     f"{_SHOW.repr(value)}")
        return tuple(_finite(key, v) for v in value)
    raise TypeError(typ)  # pragma: no cover


def _finite(key: str, value: int | float) -> float:
    """``value`` as a finite float; NaN, inf and integers beyond float range are refused."""
    try:
        number = float(value)
    except OverflowError:  # an integer of more than 308 digits (not from TOML: 64-bit there)
        raise ConfigurationError(f"{key} must be a finite number, got an integer of about "
                                 f"{int(value.bit_length() * math.log10(2))} digits") from None
    if not math.isfinite(number):
        raise ConfigurationError(f"{key} must be a finite number, got {value!r}")
    return number


def _parse_override(item: str) -> tuple[str, str, object]:
    if "=" not in item or "." not in item.split("=", 1)[0]:
        raise ConfigurationError(f"--set expects section.key=value, got {item!r}")
    dotted, raw = item.split("=", 1)
    section, key = dotted.strip().split(".", 1)
    try:
        value = tomllib.loads(f"v = {raw.strip()}")["v"]
    except (tomllib.TOMLDecodeError, RecursionError, KeyError):
        value = raw.strip()  # a bare word such as continuous
    return section, key, value


def read_toml(path: str | Path) -> dict:
    """A TOML file as a dict, UTF-8 with or without a byte-order mark.

    Raises
    ------
    ConfigurationError
        Naming the file: it cannot be read, is larger than 1 MiB, is UTF-16 or not UTF-8
        text (a binary file), or is not valid TOML.
    """
    try:
        with open(path, "rb") as handle:
            data = handle.read(_MAX_BYTES + 1)
    except (OSError, ValueError) as error:  # ValueError: a NUL in the name
        raise ConfigurationError(f"cannot read configuration {path}: {error}") from error
    if len(data) > _MAX_BYTES:
        raise ConfigurationError(f"configuration {path} is larger than 1 MiB: not a TOML "
                                 f"configuration (a complete one is under 1 kB)")
    if data.startswith(codecs.BOM_UTF8):
        # TOML has no byte-order mark, but Windows editors write one: it says nothing else
        data = data[len(codecs.BOM_UTF8):]
    elif data.startswith((codecs.BOM_UTF16_LE, codecs.BOM_UTF16_BE)):
        raise ConfigurationError(f"configuration {path} is UTF-16 text; TOML must be UTF-8 "
                                 f"(save it as UTF-8)")
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as error:
        raise ConfigurationError(
            f"configuration {path} is not UTF-8 text TOML (byte 0x{data[error.start]:02x} at "
            f"offset {error.start} is not UTF-8): is it a binary file?") from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as error:
        raise ConfigurationError(f"configuration {path} is not valid TOML: {error}") from error
    except RecursionError:
        raise ConfigurationError(f"configuration {path} is not valid TOML here: its arrays or "
                                 f"tables are nested too deeply") from None


def load_config(path: str | Path | None = None, overrides: list[str] | None = None,
                laps: int | None = None, mode: str | None = None) -> RunConfig:
    """Read, merge and validate a configuration.

    Parameters
    ----------
    path : str or Path, optional
        A TOML file (UTF-8, a byte-order mark is ignored); None for the defaults. A relative
        ``plant.polar_csv`` in it is read from the file's folder.
    overrides : list of str, optional
        ``section.key=value`` items (``--set``), applied after the file; a relative
        ``plant.polar_csv`` given here is read from the working directory.
    laps, mode : optional
        Command-line ``--laps`` and ``--mode``, applied last.

    Raises
    ------
    ConfigurationError
        Naming the file, or the ``section.key`` and the accepted values (see
        :func:`config_from_dict`).
    """
    document = read_toml(path) if path is not None else {}
    base = Path(os.path.abspath(path)).parent if path is not None else None
    return config_from_dict(document, base_dir=base, overrides=overrides, laps=laps,
                            mode=mode)


def config_from_dict(document: dict, *, base_dir: str | Path | None = None,
                     overrides: list[str] | None = None, laps: int | None = None,
                     mode: str | None = None) -> RunConfig:
    """Validate a parsed configuration (``{section: {key: value}}``, as TOML gives it).

    Every value is checked before anything runs: types, finite numbers, the ranges of
    :class:`~flexilc.cases.awe.AWEParameters` and :class:`~flexilc.core.ILCSettings`, and
    these, which only a run needs: the waypoint boxes wider than ``ilc.waypoint_margin_m``,
    ``ilc.du_lim_deg`` positive, the waypoints on the path grid, a readable polar table.
    ``plant.polar_csv`` is made absolute: relative to ``base_dir`` (the configuration file's
    folder; the working directory if None) when it comes from ``document``, to the working
    directory when from ``overrides``.

    Parameters
    ----------
    document : dict
        Sections and their keys; not changed.
    base_dir : str or Path, optional
    overrides, laps, mode : optional
        As for :func:`load_config`.

    Returns
    -------
    RunConfig

    Raises
    ------
    ConfigurationError
        An unknown section or key, a key outside any section, a value of the wrong type or
        out of range, or an unreadable polar table; the message names the ``section.key``.
    """
    document = {section: dict(keys) if isinstance(keys, dict) else keys
                for section, keys in document.items()}
    from_set = set()
    for item in overrides or []:
        section, key, value = _parse_override(item)
        table = document.setdefault(section, {})
        if isinstance(table, dict):
            table[key] = value
            from_set.add((section, key))
    values: dict[str, dict[str, object]] = {_AWE: {}, _ILC: {}, _RUN: {}, _DIST: {}}
    origin: dict[str, str] = {}
    relative_to: Path | None = None  # set when a relative polar_csv was resolved
    for section, keys in document.items():
        if not isinstance(keys, dict):
            if section in SCHEMA:
                raise ConfigurationError(f"[{section}] must be a table of keys, got "
                                         f"{section} = {_SHOW.repr(keys)}")
            home = (f"it belongs in [{_HOME[section]}]" if section in _HOME
                    else "no section has that key")
            raise ConfigurationError(f"{section} = {_SHOW.repr(keys)} is a key outside any "
                                     f"section (above the first [section] header): {home}; "
                                     f"the sections are {_SECTIONS}")
        if section not in SCHEMA:
            raise ConfigurationError(f"unknown configuration section [{section}]; known: "
                                     f"{', '.join(SCHEMA)}")
        for key, value in keys.items():
            if key not in SCHEMA[section]:
                home = f" ({key} belongs in [{_HOME[key]}])" if key in _HOME else ""
                raise ConfigurationError(f"unknown configuration key {section}.{key}; known in "
                                         f"[{section}]: {', '.join(SCHEMA[section])}{home}")
            target, name, typ = SCHEMA[section][key]
            value = _coerce(f"{section}.{key}", value, typ)
            if name == "polar_csv" and value:
                if "\0" in value:
                    raise ConfigurationError(f"{section}.{key}: a file name cannot hold a NUL "
                                             f"character, got {value!r}")
                given = os.path.expanduser(value)
                if not os.path.isabs(given):
                    relative_to = Path.cwd() if (section, key) in from_set or base_dir is None \
                        else Path(base_dir)
                    given = os.path.join(relative_to, given)
                value = os.path.abspath(given)
            values[target][name] = value
            origin[name] = f"{section}.{key}"
    if laps is not None:
        values[_RUN]["laps"] = laps
        origin["laps"] = "--laps"
    if mode is not None:
        values[_RUN]["mode"] = mode
        origin["mode"] = "--mode"

    def key_of(name: str) -> str:
        return origin.get(name) or _KEY_OF.get(name, name)

    def build(factory, kwargs):
        try:
            return factory(**kwargs)
        except ConfigurationError as error:
            # the message starts with the field at fault; where it names two (max_lap_time_s
            # / dt_s), the one this configuration set is the one to name
            message = str(error)
            named = [message.split(" ", 1)[0]] + re.findall(r"[a-z][a-z_]+", message)
            name = next((n for n in named if n in origin), named[0])
            raise ConfigurationError(f"{key_of(name)}: {message}") from None

    _check_boxes(values[_AWE], origin)
    _check_input_limit(values[_AWE], origin)
    params = build(AWEParameters, values[_AWE])
    ilc_values = dict(values[_ILC])
    ilc_values.setdefault("ds", params.ds)
    ilc = build(lambda **kw: replace(ILCSettings(), **kw), ilc_values)
    run = values[_RUN]
    disturbance = build(DisturbanceParameters, values[_DIST])
    config = RunConfig(params, ilc, **run, disturbance=disturbance)
    if config.laps < 1:
        raise ConfigurationError(f"{key_of('laps')}: laps must be at least 1, got {config.laps}")
    if config.mode not in MODES:
        raise ConfigurationError(f"{key_of('mode')}: mode must be one of {MODES}, "
                                 f"got {config.mode!r}")
    if not config.convergence_tol > 0:
        raise ConfigurationError(f"run.convergence_tol must be positive, "
                                 f"got {config.convergence_tol}")
    if config.seed < 0:
        raise ConfigurationError(f"disturbance.seed must be a non-negative integer, "
                                 f"got {config.seed}")
    if not config.lap_filter_hz >= 0:
        raise ConfigurationError(f"{key_of('lap_filter_hz')}: lap_filter_hz must be 0 (off) or "
                                 f"a positive cutoff in Hz, got {config.lap_filter_hz:g}")
    if config.lap_filter_hz and not config.lap_filter_hz < 0.5 / params.dt_s:
        raise ConfigurationError(f"{key_of('lap_filter_hz')}: lap_filter_hz must be below the "
                                 f"Nyquist frequency of the log, 1 / (2 control.dt_s) = "
                                 f"{0.5 / params.dt_s:g} Hz, got {config.lap_filter_hz:g}")
    if not 2 * disturbance.log_jitter_s < params.dt_s:
        raise ConfigurationError(f"{key_of('log_jitter_s')}: log_jitter_s must be less than half "
                                 f"of control.dt_s ({params.dt_s:g} s), or the logged time "
                                 f"stamps could go back; got {disturbance.log_jitter_s:g}")
    if config.logged_input not in LOGGED_INPUTS:
        raise ConfigurationError(f"{key_of('logged_input')}: logged_input must be one of "
                                 f"{', '.join(LOGGED_INPUTS)}, got {config.logged_input!r}")
    _check_tube(config, params, key_of)
    if config.on_update_error not in ("stop", "keep_feedforward"):
        raise ConfigurationError(f"run.on_update_error must be 'stop' or 'keep_feedforward', "
                                 f"got {config.on_update_error!r}")
    if config.method not in METHODS:
        raise ConfigurationError(f"{key_of('method')}: method must be one of {METHODS}, got "
                                 f"{config.method!r}")
    if config.method == "fixed_time" and params.objective != "speed_sum":
        raise ConfigurationError(f"{key_of('method')}: fixed-time ILC optimises eq. (29) in "
                                 f"time (ilc.objective = 'speed_sum'), not "
                                 f"{key_of('objective')} = {params.objective!r} (the lap-time "
                                 f"and EAR objectives are linearised in the path domain, and "
                                 f"a fixed-time lap's duration is fixed)")
    if not params.du_lim_deg > 0:
        raise ConfigurationError(f"ilc.du_lim_deg: du_lim_deg must be positive (0 allows no "
                                 f"change of the input: nothing can be learned), got "
                                 f"{params.du_lim_deg:g}")
    n = ilc.n_steps
    for w in params.waypoints:
        if abs(round(w * n) - w * n) > 1e-9 * n:
            raise ConfigurationError(f"ilc.waypoints: {w:g} is not on the path grid of ilc.ds "
                                     f"= {ilc.ds:g} (N = {n} steps): each waypoint must be a "
                                     f"multiple of ds")
    if params.polar_csv:
        from .cases.awe import TabulatedPolar  # reads it as the run will, before the first lap

        try:
            TabulatedPolar.from_csv(params.polar_csv)
        except ConfigurationError as error:
            where = (f" (a relative path is read from {relative_to})"
                     if relative_to is not None else "")
            raise ConfigurationError(f"{key_of('polar_csv')}: {error}{where}") from None
    if params.speed_min_mps > 0:  # a floor above the kite's top speed: every LP infeasible
        from .cases.awe import check_speed_floor

        try:
            check_speed_floor(params)
        except ConfigurationError as error:
            raise ConfigurationError(f"{key_of('speed_min_mps')}: {error}") from None
    return config


def _check_tube(config: RunConfig, params: AWEParameters, key_of) -> None:
    """The tube update's keys (off unless ``ilc.tube_radius_m`` > 0)."""
    for name, low, what in (("tube_radius_m", 0.0, "0 (off) or a radius in m"),
                            ("tube_corridor_m", 0.0, "0 (off) or a half-width in m")):
        if not getattr(config, name) >= low:
            raise ConfigurationError(f"{key_of(name)}: {name} must be {what}, got "
                                     f"{getattr(config, name):g}")
    if not config.tube_max_solve_s > 0:
        raise ConfigurationError(f"{key_of('tube_max_solve_s')}: tube_max_solve_s must be a "
                                 f"positive time limit in s, got {config.tube_max_solve_s:g}")
    if config.tube_start_lap < 1:
        raise ConfigurationError(f"{key_of('tube_start_lap')}: tube_start_lap must be at least "
                                 f"1 (the first lap whose update is the tube's), got "
                                 f"{config.tube_start_lap}")
    if config.tube_intervals < 8:
        raise ConfigurationError(f"{key_of('tube_intervals')}: tube_intervals must be at least "
                                 f"8, got {config.tube_intervals}")
    if config.tube_radius_m == 0:
        return
    radius = key_of("tube_radius_m")
    if config.method != "flexible_time":
        raise ConfigurationError(f"{radius}: the tube update replaces the flexible-time ILC's "
                                 f"step; run.method = {config.method!r} has none")
    if not math.isclose(params.waypoints[-1], 1.0):
        raise ConfigurationError(f"{radius}: the tube's lap ends at the last waypoint, which "
                                 f"must be s = 1; got ilc.waypoints = {list(params.waypoints)}")
    try:
        import casadi  # noqa: F401
    except ImportError:
        raise ConfigurationError(f"{radius}: the tube update solves its lap with CasADi + "
                                 f"IPOPT, an optional extra: pip install 'flexilc[optimal]'"
                                 ) from None


def _check_boxes(awe: dict[str, object], origin: dict[str, str]) -> None:
    """The waypoint boxes must be wider than the margin the LP shrinks them by (a box of
    half-width 0, or one the margin closes, cannot be aimed at). Negative values are left to
    :class:`AWEParameters`, which names them."""
    defaults = AWEParameters()
    margin = awe.get("waypoint_margin_m", defaults.waypoint_margin_m)
    tols = {name: awe.get(name, getattr(defaults, name)) for name in ("tol_x_m", "tol_y_m")}
    if not margin >= 0:
        return
    for name, tol in tols.items():
        if not (math.isfinite(tol) and tol > margin):
            if name not in origin and "waypoint_margin_m" in origin:
                raise ConfigurationError(
                    f"{origin['waypoint_margin_m']}: waypoint_margin_m ({margin:g} m) must be "
                    f"smaller than the box half-widths ilc.tol_x_m ({tols['tol_x_m']:g} m) and "
                    f"ilc.tol_y_m ({tols['tol_y_m']:g} m): the LP shrinks each box by it")
            raise ConfigurationError(
                f"{origin.get(name, _KEY_OF[name])}: {name} must be finite, positive and "
                f"larger than ilc.waypoint_margin_m ({margin:g} m: the LP shrinks each box by "
                f"it), got {tol:g}")


def _check_input_limit(awe: dict[str, object], origin: dict[str, str]) -> None:
    """``ilc.du_lim_deg`` must be positive and finite, said before :class:`AWEParameters`
    (whose own range, non-negative, lets a library caller fix the input with 0)."""
    value = awe.get("du_lim_deg")
    if value is not None and not (math.isfinite(value) and value > 0):
        raise ConfigurationError(f"{origin['du_lim_deg']}: du_lim_deg must be a finite "
                                 f"positive number (0 allows no change of the input: nothing "
                                 f"can be learned), got {value:g}")


def field_names() -> list[str]:
    """All ``section.key`` names, for documentation."""
    return [f"{s}.{k}" for s, keys in SCHEMA.items() for k in keys]



def given_keys(path: str | Path | None = None, overrides: list[str] | None = None
               ) -> dict[str, object]:
    """The keys a configuration file and ``--set`` items give explicitly, with their values.

    A command that sets some keys itself (``flexilc robustness``: the mode, the laps, the
    world; ``flexilc compare``: the method) names those it ignores or refuses with this;
    a default value is not "given".

    Parameters
    ----------
    path : str or Path, optional
        The TOML file (None: none).
    overrides : list of str, optional
        ``section.key=value`` items, applied after the file (a later value wins).

    Returns
    -------
    dict
        ``'section.key'`` -> value, in the order the keys first appear (file, then --set).

    Raises
    ------
    ConfigurationError
        The file cannot be read or parsed, or an item is not ``section.key=value``.
    """
    given: dict[str, object] = {}
    document = read_toml(path) if path is not None else {}
    for section, keys in document.items():
        if isinstance(keys, dict):
            given.update((f"{section}.{key}", value) for key, value in keys.items())
    for item in overrides or ():
        section, key, value = _parse_override(item)
        given[f"{section}.{key}"] = value
    return given
