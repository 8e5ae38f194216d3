"""The study file of ``flexilc sweep``: what to run, validated and expanded into cases.

A study is a TOML file, every key optional::

    base = "my.toml"      # a `flexilc run` configuration: every case's defaults
    laps = 25             # every case (as `flexilc run --laps`)
    mode = "discrete"     # every case (as `flexilc run --mode`)
    seeds = [0, 1, 2]     # every case once per seed (sets disturbance.seed)
    figures = false       # the five figures of `flexilc run` in every case folder

    [grid]                # full factorial over dotted configuration keys
    "ilc.du_lim_deg" = [1.0, 2.0]
    "plant.polar_a" = [0.3, 0.5, 0.7]

    [random]              # n samples, uniform in each [lo, hi], drawn from `seed`
    n = 100
    seed = 1
    "plant.wind_mps" = [2.0, 6.0]

The cases are every grid point, times every random sample (the same n samples at every
grid point, so that grid points are compared on the same draws), times every seed. Each
case is the base configuration plus ``section.key=value`` overrides, exactly the ``--set``
items of ``flexilc run``, validated by :func:`flexilc.config.config_from_dict` when the
study is loaded: an unknown key, a value out of range, a bad [random] range, or an unknown
study key raises :class:`~flexilc.core.ConfigurationError` naming it before any case runs.
"""

from __future__ import annotations

import hashlib
import itertools
import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import tomli_w

from ..config import SCHEMA, RunConfig, config_from_dict, read_toml
from ..core import MODES, ConfigurationError

__all__ = ["Study", "StudyCase", "load_study", "study_from_dict", "case_id_of", "STUDY_KEYS",
           "SEED_KEY"]

STUDY_KEYS = ("base", "laps", "mode", "seeds", "figures", "grid", "random")
SEED_KEY = "disturbance.seed"
_RANDOM_OWN = ("n", "seed")  # keys of [random] that are not ranges
# a study of more cases than this is surely a mistake in the file (a grid of 10 keys of 10
# values each); building and checking a case's configuration takes ~0.1 ms
_MAX_CASES = 1_000_000
_KIND = {int: "an integer", str: "a string", list: "a list", float: "a number"}


def case_id_of(config: RunConfig) -> str:
    """The case's folder name: 12 hex digits of the SHA-256 of its full configuration.

    Parameters
    ----------
    config : RunConfig
        The resolved configuration (every key, as written to ``config.toml``).

    Returns
    -------
    str
        The same for the same resolved configuration in any study (and however it was
        spelled: a value from the base file or from the grid).
    """
    return hashlib.sha256(config.to_toml().encode()).hexdigest()[:12]


@dataclass(frozen=True)
class StudyCase:
    """One case of a study: a full run of ``flexilc run``.

    Attributes
    ----------
    case_id : str
        :func:`case_id_of` its configuration (its folder under ``DIR/cases``).
    config : RunConfig
        Its resolved configuration.
    values : dict
        The value of each swept key (dotted name) in this case.
    seed : int
        Its disturbance seed (``disturbance.seed``).
    overrides : tuple of str
        The ``section.key=value`` items that make it from the base configuration: run
        ``flexilc run BASE --laps L --mode M --set ITEM ...`` for the same case.
    """

    case_id: str
    config: RunConfig
    values: dict
    seed: int
    overrides: tuple[str, ...]


@dataclass(frozen=True)
class Study:
    """A loaded, validated study and its cases.

    Attributes
    ----------
    cases : tuple of StudyCase
        In a fixed order: grid points (the last key fastest), then random samples, then
        seeds.
    swept_keys : tuple of str
        The grid keys, then the random keys, in the order of the file.
    figures : bool
        Whether each case draws its figures.
    base : Path or None
        The base configuration file.
    grid : dict
        Swept key -> its values.
    random_ranges : dict
        Sampled key -> (lo, hi).
    random_n, random_seed : int
        The number of random samples (0: no [random] table) and the seed they are drawn from.
    seeds : tuple of int or None
        The study's seeds (None: the base configuration's disturbance.seed).
    laps : int or None
        The study's laps (None: the base configuration's).
    mode : str or None
        The study's mode (None: the base configuration's).
    source : str
        Where the study came from (its file), for messages.
    """

    cases: tuple[StudyCase, ...]
    swept_keys: tuple[str, ...]
    figures: bool = False
    base: Path | None = None
    grid: dict = field(default_factory=dict)
    random_ranges: dict = field(default_factory=dict)
    random_n: int = 0
    random_seed: int = 0
    seeds: tuple[int, ...] | None = None
    laps: int | None = None
    mode: str | None = None
    source: str = "study"


def load_study(path: str | Path) -> Study:
    """Read a study file and build (and validate) every case of it.

    Parameters
    ----------
    path : str or Path
        The study TOML. ``base`` and a relative ``plant.polar_csv`` swept in the grid are
        read from the study file's folder.

    Returns
    -------
    Study

    Raises
    ------
    ConfigurationError
        The file cannot be read, or any key or value of it or of a case is invalid; the
        message names the study file and the key.
    """
    document = read_toml(path)
    return study_from_dict(document, base_dir=Path(os.path.abspath(path)).parent,
                           source=str(path))


def study_from_dict(document: dict, *, base_dir: str | Path | None = None,
                    source: str = "study") -> Study:
    """Validate a parsed study (as TOML gives it) and build its cases.

    Parameters
    ----------
    document : dict
        The study's keys (see the module docstring); not changed.
    base_dir : str or Path, optional
        The folder relative ``base`` and ``plant.polar_csv`` values are read from (the
        study file's; the working directory if None).
    source : str
        Named in error messages (the study file).

    Returns
    -------
    Study

    Raises
    ------
    ConfigurationError
        An unknown study key, a value of the wrong type, an unknown or invalid
        configuration key or value, a bad [random] range, or two cases with the same
        resolved configuration; the message starts with ``source``.
    """
    base_dir = Path(base_dir) if base_dir is not None else Path.cwd()

    def fail(message: str):
        raise ConfigurationError(f"{source}: {message}")

    unknown = [key for key in document if key not in STUDY_KEYS]
    if unknown:
        fail(f"unknown study key {unknown[0]!r}; a study has {', '.join(STUDY_KEYS)} (the "
             f"configuration of every case goes in the `base` file, swept keys in [grid] or "
             f"[random])")
    base = document.get("base")
    base_document, base_folder = {}, None
    if base is not None:
        if not isinstance(base, str) or not base:
            fail(f"base must be the name of a `flexilc run` configuration file, got {base!r}")
        base = Path(os.path.abspath(base_dir / os.path.expanduser(base)))
        base_document, base_folder = read_toml(base), base.parent
    laps = document.get("laps")
    if laps is not None and (isinstance(laps, bool) or not isinstance(laps, int) or laps < 1):
        fail(f"laps must be a positive integer, got {laps!r}")
    mode = document.get("mode")
    if mode is not None and mode not in MODES:
        fail(f"mode must be one of {MODES}, got {mode!r}")
    figures = document.get("figures", False)
    if not isinstance(figures, bool):
        fail(f"figures must be true or false, got {figures!r}")
    seeds = document.get("seeds")
    if seeds is not None:
        if (not isinstance(seeds, list) or not seeds
                or any(isinstance(s, bool) or not isinstance(s, int) or s < 0 for s in seeds)):
            fail(f"seeds must be a non-empty list of non-negative integers, got {seeds!r}")
        if len(set(seeds)) != len(seeds):
            fail(f"seeds lists a seed twice: {seeds!r}")
        seeds = tuple(seeds)
    grid = _flat_table(document.get("grid", {}), "grid", fail)
    random_table = _flat_table(document.get("random", {}), "random", fail)
    random_n, random_seed, ranges = _random_spec(random_table, fail)

    for key in grid:
        _check_key(key, fail)
    both = [key for key in grid if key in ranges]
    if both:
        fail(f"{both[0]} is in [grid] and in [random]: sweep each key one way")
    given = {"run.laps": laps, "run.mode": mode, SEED_KEY: seeds}
    for key in list(grid) + list(ranges):
        if given.get(key) is not None:
            study_key = {"run.laps": "laps", "run.mode": "mode", SEED_KEY: "seeds"}[key]
            fail(f"{key} is swept and also set by the study's `{study_key}`: give one")

    def build(items: Sequence[tuple[str, object]], what: str) -> tuple[RunConfig, list[str]]:
        overrides = [f"{key}={_toml_value(key, value, base_dir)}" for key, value in items]
        try:
            config = config_from_dict(base_document, base_dir=base_folder, overrides=overrides,
                                      laps=laps, mode=mode)
        except ConfigurationError as error:
            fail(f"{what}: {error}")
        return config, overrides

    # each value alone first, so that a bad one is named as such
    for key, values in grid.items():
        if not isinstance(values, list) or not values:
            fail(f"[grid] {key} must be a non-empty list of values, got {values!r}")
        values = grid[key] = [_normal(key, value) for value in values]
        for i, value in enumerate(values):
            if any(type(value) is type(other) and value == other for other in values[:i]):
                fail(f"[grid] {key} lists {value!r} twice")
            build([(key, value)], f"[grid] {key} = {value!r}")
    for key, (lo, hi) in ranges.items():
        for end in (lo, hi):
            build([(key, end)], f"[random] {key} = [{lo!r}, {hi!r}]: the end {end!r}")

    samples = _draw(ranges, random_n, random_seed)
    grid_points = list(itertools.product(*grid.values()))
    n_cases = len(grid_points) * max(len(samples), 1) * (len(seeds) if seeds else 1)
    if n_cases > _MAX_CASES:
        fail(f"{n_cases} cases (grid {len(grid_points)} x random {len(samples) or 1} x seeds "
             f"{len(seeds) if seeds else 1}): more than {_MAX_CASES}")
    cases, seen = [], {}
    for point in grid_points:
        for sample in samples or [()]:
            values = dict(zip(grid, point, strict=True)) | dict(zip(ranges, sample,
                                                                     strict=True))
            for seed in seeds or [None]:
                items = list(values.items()) + ([(SEED_KEY, seed)] if seed is not None else [])
                config, overrides = build(items, f"the case {_show(items)}")
                case = StudyCase(case_id_of(config), config, values, config.seed,
                                 tuple(overrides))
                if case.case_id in seen:
                    fail(f"the cases {_show(seen[case.case_id])} and {_show(items)} are the "
                         f"same run (the same resolved configuration)")
                seen[case.case_id] = items
                cases.append(case)
    return Study(cases=tuple(cases), swept_keys=tuple(grid) + tuple(ranges), figures=figures,
                 base=base, grid={k: tuple(v) for k, v in grid.items()}, random_ranges=ranges,
                 random_n=random_n, random_seed=random_seed, seeds=seeds, laps=laps, mode=mode,
                 source=source)


def _flat_table(table, name: str, fail) -> dict:
    """A [grid] or [random] table with nested tables (``ilc.du_lim_deg = ...`` unquoted in
    TOML is ``{"ilc": {"du_lim_deg": ...}}``) flattened to dotted keys, in file order."""
    if not isinstance(table, dict):
        fail(f"{name} must be a table ([{name}]), got {table!r}")
    flat = {}

    def walk(prefix: str, value):
        if isinstance(value, dict):
            for key, inner in value.items():
                walk(f"{prefix}.{key}" if prefix else key, inner)
        else:
            flat[prefix] = value

    walk("", table)
    return flat


def _random_spec(table: dict, fail) -> tuple[int, int, dict[str, tuple[float, float]]]:
    """n, seed and the ranges of the [random] table."""
    ranges = {key: value for key, value in table.items() if key not in _RANDOM_OWN}
    n, seed = table.get("n"), table.get("seed", 0)
    if not table:
        return 0, 0, {}
    if not ranges:
        fail("[random] has no range to sample: give \"section.key\" = [lo, hi]")
    if n is None or isinstance(n, bool) or not isinstance(n, int) or n < 1:
        fail(f"[random] n (the number of samples) must be a positive integer, got {n!r}")
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        fail(f"[random] seed must be a non-negative integer, got {seed!r}")
    checked = {}
    for key, value in ranges.items():
        if "." not in key:
            fail(f"unknown [random] key {key!r}: [random] has n, seed and ranges "
                 f"\"section.key\" = [lo, hi]")
        _check_key(key, fail)
        if _typ(key) is not float:
            fail(f"[random] {key} takes {_KIND[_typ(key)]}: only number-valued keys can be "
                 f"sampled from a range (sweep it in [grid])")
        if (not isinstance(value, list) or len(value) != 2
                or any(isinstance(v, bool) or not isinstance(v, int | float) for v in value)):
            fail(f"[random] {key} must be a range [lo, hi] of two numbers, got {value!r}")
        lo, hi = (float(v) for v in value)
        if not (np.isfinite(lo) and np.isfinite(hi)):
            fail(f"[random] {key} = {value!r}: the ends must be finite numbers")
        if lo > hi:
            fail(f"[random] {key} = {value!r}: lo > hi (a range is [lo, hi] with lo <= hi)")
        checked[key] = (lo, hi)
    return n, seed, checked


def _check_key(key: str, fail) -> None:
    """A swept key must be a configuration key (the [random] ones number-valued)."""
    section, _, name = key.partition(".")
    if section not in SCHEMA or name not in SCHEMA[section]:
        known = (f"known in [{section}]: {', '.join(SCHEMA[section])}" if section in SCHEMA
                 else f"the sections are {', '.join(SCHEMA)}")
        fail(f"unknown configuration key {key!r} swept; {known}")


def _draw(ranges: dict[str, tuple[float, float]], n: int, seed: int) -> list[tuple]:
    """n samples, uniform in each range, the same for the same (ranges, n, seed)."""
    if not ranges:
        return []
    rng = np.random.default_rng(seed)
    lows = np.array([lo for lo, _ in ranges.values()])
    highs = np.array([hi for _, hi in ranges.values()])
    draws = lows + (highs - lows) * rng.random((n, len(ranges)))
    return [tuple(float(v) for v in row) for row in draws]


def _typ(key: str) -> type:
    section, _, name = key.partition(".")
    return SCHEMA[section][name][2]


def _toml_value(key: str, value, base_dir: Path) -> str:
    """``value`` as the right-hand side of a ``--set`` item (TOML: round-trips exactly).

    A relative ``plant.polar_csv`` of the study is made absolute from the study's folder
    (a ``--set`` one would be read from the working directory)."""
    if key == "plant.polar_csv" and isinstance(value, str) and value:
        value = os.path.abspath(base_dir / os.path.expanduser(value))
    return tomli_w.dumps({"v": value}).split("=", 1)[1].strip()


def _normal(key: str, value):
    """An integer given for a number-valued key, as the float it is (1 and 1.0 are one
    value, one case and one column type)."""
    if _typ(key) is float and isinstance(value, int) and not isinstance(value, bool):
        return float(value)
    return value


def _show(items) -> str:
    return ", ".join(f"{key}={value!r}" for key, value in items) or "(the base configuration)"
