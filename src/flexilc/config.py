"""The run configuration of ``flexilc run``: a TOML file, every key optional.

Sections and keys (defaults: Table I of the paper and docs/model.md)::

    [path]    kind ('figure8' | 'ellipse'), width_m, height_m
    [plant]   vmax_mps, polar_a, polar_k, polar_csv, tau_v_s, tau_psi_s, wind_mps
    [ilc]     waypoints, tol_x_m, tol_y_m, waypoint_margin_m, final_heading_tol_deg,
              du_lim_deg, ds, linearization, feedforward_interpolation,
              path_parameterization, lp_method
    [control] lead, dt_s, max_path_distance_m, max_lap_time_s
    [run]     laps, mode ('discrete' | 'continuous'), convergence_tol

An unknown section or key, a value of the wrong type or out of range raises
:class:`~flexilc.core.ConfigurationError` naming ``section.key`` before anything runs.
"""

from __future__ import annotations

import tomllib
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import tomli_w

from .cases.awe import AWEParameters
from .core import MODES, ConfigurationError, ILCSettings

__all__ = ["RunConfig", "load_config", "SCHEMA"]

# section -> key -> (target, field name, type)
_AWE, _ILC, _RUN = "awe", "ilc", "run"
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
            "du_lim_deg": (_AWE, "du_lim_deg", float), "ds": (_AWE, "ds", float),
            "linearization": (_ILC, "linearization", str),
            "feedforward_interpolation": (_ILC, "feedforward_interpolation", str),
            "path_parameterization": (_ILC, "path_parameterization", str),
            "lp_method": (_ILC, "lp_method", str)},
    "control": {"lead": (_AWE, "lead", float), "dt_s": (_AWE, "dt_s", float),
                "max_path_distance_m": (_AWE, "max_path_distance_m", float),
                "max_lap_time_s": (_AWE, "max_lap_time_s", float)},
    "run": {"laps": (_RUN, "laps", int), "mode": (_RUN, "mode", str),
            "convergence_tol": (_RUN, "convergence_tol", float)},
}


@dataclass(frozen=True)
class RunConfig:
    """A resolved configuration: the AWE parameters, the ILC settings and the run."""

    params: AWEParameters = field(default_factory=AWEParameters)
    ilc: ILCSettings = field(default_factory=ILCSettings)
    laps: int = 25
    mode: str = "discrete"
    convergence_tol: float = 0.005

    def to_toml(self) -> str:
        """The configuration with every key, as TOML (written to ``config.toml``)."""
        sources = {_AWE: asdict(self.params), _ILC: asdict(self.ilc),
                   _RUN: {"laps": self.laps, "mode": self.mode,
                          "convergence_tol": self.convergence_tol}}
        doc = {section: {key: (list(sources[target][name]) if typ is list
                               else sources[target][name])
                         for key, (target, name, typ) in keys.items()}
               for section, keys in SCHEMA.items()}
        return tomli_w.dumps(doc)


def _coerce(key: str, value, typ: type):
    if typ is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigurationError(f"{key} must be a number, got {value!r}")
        return float(value)
    if typ is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigurationError(f"{key} must be an integer, got {value!r}")
        return value
    if typ is str:
        if not isinstance(value, str):
            raise ConfigurationError(f"{key} must be a string, got {value!r}")
        return value
    if typ is list:
        if not isinstance(value, list) or not value or not all(
                isinstance(v, int | float) and not isinstance(v, bool) for v in value):
            raise ConfigurationError(f"{key} must be a non-empty list of numbers, got {value!r}")
        return tuple(float(v) for v in value)
    raise TypeError(typ)  # pragma: no cover


def _parse_override(item: str) -> tuple[str, str, object]:
    if "=" not in item or "." not in item.split("=", 1)[0]:
        raise ConfigurationError(f"--set expects section.key=value, got {item!r}")
    dotted, raw = item.split("=", 1)
    section, key = dotted.strip().split(".", 1)
    try:
        value = tomllib.loads(f"v = {raw.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw.strip()  # a bare word such as continuous
    return section, key, value


def load_config(path: str | Path | None = None, overrides: list[str] | None = None,
                laps: int | None = None, mode: str | None = None) -> RunConfig:
    """Read, merge and validate a configuration.

    Parameters
    ----------
    path : str or Path, optional
        A TOML file; None for the defaults.
    overrides : list of str, optional
        ``section.key=value`` items (``--set``), applied after the file.
    laps, mode : optional
        Command-line ``--laps`` and ``--mode``, applied last.
    """
    document: dict[str, dict] = {}
    if path is not None:
        try:
            with open(path, "rb") as handle:
                document = tomllib.load(handle)
        except OSError as error:
            raise ConfigurationError(f"cannot read configuration {path}: {error}") from error
        except tomllib.TOMLDecodeError as error:
            raise ConfigurationError(f"configuration {path} is not valid TOML: {error}") from error
    for item in overrides or []:
        section, key, value = _parse_override(item)
        document.setdefault(section, {})[key] = value
    values: dict[str, dict[str, object]] = {_AWE: {}, _ILC: {}, _RUN: {}}
    origin: dict[str, str] = {}
    for section, keys in document.items():
        if section not in SCHEMA:
            raise ConfigurationError(f"unknown configuration section [{section}]; known: "
                                     f"{', '.join(SCHEMA)}")
        if not isinstance(keys, dict):
            raise ConfigurationError(f"[{section}] must be a table of keys")
        for key, value in keys.items():
            if key not in SCHEMA[section]:
                raise ConfigurationError(f"unknown configuration key {section}.{key}; known in "
                                         f"[{section}]: {', '.join(SCHEMA[section])}")
            target, name, typ = SCHEMA[section][key]
            values[target][name] = _coerce(f"{section}.{key}", value, typ)
            origin[name] = f"{section}.{key}"
    if laps is not None:
        values[_RUN]["laps"] = laps
        origin["laps"] = "--laps"
    if mode is not None:
        values[_RUN]["mode"] = mode
        origin["mode"] = "--mode"

    def build(factory, kwargs):
        try:
            return factory(**kwargs)
        except ConfigurationError as error:
            message = str(error)
            name = message.split(" ", 1)[0]
            raise ConfigurationError(f"{origin.get(name, name)}: {message}") from None

    params = build(AWEParameters, values[_AWE])
    ilc_values = dict(values[_ILC])
    ilc_values.setdefault("ds", params.ds)
    ilc = build(lambda **kw: replace(ILCSettings(), **kw), ilc_values)
    run = values[_RUN]
    config = RunConfig(params, ilc, **run)
    if config.laps < 1:
        raise ConfigurationError(f"{origin.get('laps', 'run.laps')}: laps must be at least 1, "
                                 f"got {config.laps}")
    if config.mode not in MODES:
        raise ConfigurationError(f"{origin.get('mode', 'run.mode')}: mode must be one of "
                                 f"{MODES}, got {config.mode!r}")
    if not config.convergence_tol > 0:
        raise ConfigurationError(f"run.convergence_tol must be positive, "
                                 f"got {config.convergence_tol}")
    return config


def field_names() -> list[str]:
    """All ``section.key`` names, for documentation."""
    return [f"{s}.{k}" for s, keys in SCHEMA.items() for k in keys]

