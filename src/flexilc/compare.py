"""``flexilc compare``: every method in both modes against the best-EAR bound.

Each method and mode is one run folder under ``DIR/runs/<method>-<mode>/``, flown by
:func:`flexilc.runner.run_to_folder` exactly as ``flexilc run`` would (the run's own
``laps.csv``, ``summary.json`` ...). The methods:

* ``flexible_time`` -- the configuration's controller: flexible-time economic ILC with the
  configuration's ``ilc.step_rule`` (by default the paper's fixed step, ``|du| <=
  ilc.du_lim_deg`` every lap); compare.csv's ``step_rule`` column says which it flew;
* ``flexible_time_trust_region`` -- the same with ``ilc.step_rule = 'trust_region'``, when
  this build has that key;
* ``flexible_time_proximal`` -- the same with ``ilc.step_rule = 'proximal'`` and
  ``ilc.inner_iterations = 6`` (each step in proportion to its gain, checked and
  re-solved on the path-domain model before it is flown; docs/learning.md), when this
  build has those keys;
* ``feedback_only`` -- no learning: every lap flies the nominal reference;
* ``fixed_time`` -- fixed-time point-to-point ILC (``run.method = 'fixed_time'``).

The bound is the best EAR any lap can have in the same mode and constraints, whatever a
method optimises (:func:`best_ear_bound`). ``compare.csv`` has one row per method and mode
(:data:`COLUMNS`; ``step_rule`` and ``inner_iterations`` appended last: what the row's
update did, :func:`step_rule_label`); ``bound_fraction =
(EAR - EAR of lap 1) / (bound - EAR of lap 1)``. Compare flies every method itself, so a
``run.method`` in the configuration or ``--set`` is refused. A bound
that cannot be computed is written as missing (empty cells), with the reason in
``compare.json`` and on the terminal: never a made-up number. ``compare.json`` also holds the
checks of the orders that must hold (learning never ends below feedback only; no lap beats
the bound by more than its grid error) and the per-lap EAR of every run.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .cases.awe.optimal_model import MIN_INTERVALS
from .config import SCHEMA, RunConfig, given_keys, load_config
from .core import MODES, ConfigurationError, FlexILCError
from .outputs import check_out, json_text, prepare_out
from .runner import run_to_folder

__all__ = ["COLUMNS", "Bound", "CompareRow", "best_ear_bound", "compare_methods",
           "method_overrides", "plot_compare", "read_laps", "step_rule_label"]

COLUMNS = ("method", "mode", "constraints", "laps", "ear_first", "ear_last",
           "lap_time_first_s", "lap_time_last_s", "bound_ear", "bound_fraction_at_10",
           "bound_fraction_at_20", "bound_fraction_last", "laps_to_90pct_bound",
           "boxes_kept_all_laps", "worst_waypoint_miss_m", "median_update_ms", "step_rule",
           "inner_iterations")
_CONSTRAINT_KEYS = ("corridor_m", "corridor_s", "turn_rate_max_rad_s", "speed_min_mps")
LEARNING = ("flexible_time", "flexible_time_trust_region", "flexible_time_proximal",
            "fixed_time")
# the proximal row's inner iterations: 3, 4 and 6 reached 94.8, 95.2 and 95.5 % of the
# discrete bound's gain at lap 20 (docs/learning.md); 6 for the margin to the 95 % target
_PROXIMAL_INNER = 6
_SOLVED = ("Solve_Succeeded", "Solved_To_Acceptable_Level")  # IPOPT's return statuses


def method_overrides() -> dict[str, list[str]]:
    """The methods this build can run, each as the ``--set`` items that select it.

    Returns
    -------
    dict
        Method name -> overrides; the trust-region row only where ``ilc.step_rule`` exists,
        the proximal row only where ``ilc.inner_iterations`` does too.
    """
    methods = {"flexible_time": ["run.method=flexible_time"]}
    if "step_rule" in SCHEMA.get("ilc", {}):
        methods["flexible_time_trust_region"] = ["run.method=flexible_time",
                                                 "ilc.step_rule=trust_region"]
        if "inner_iterations" in SCHEMA["ilc"]:
            methods["flexible_time_proximal"] = [
                "run.method=flexible_time", "ilc.step_rule=proximal",
                f"ilc.inner_iterations={_PROXIMAL_INNER}"]
    methods["feedback_only"] = ["run.method=feedback_only"]
    methods["fixed_time"] = ["run.method=fixed_time"]
    return methods


@dataclass(frozen=True)
class Bound:
    """The best EAR a lap can have (mode and constraints of a configuration), or why not.

    Attributes
    ----------
    ear : float or None
        The bound; None when it could not be computed.
    grid_error : float or None
        ``|EAR at N - EAR at 2N|``, the bound's discretisation error (None if unknown).
    reason : str
        Why ``ear`` is None ('' when computed).
    details : dict
        What the solver reported (status, iterations, grid, solve time).
    """

    ear: float | None
    grid_error: float | None = None
    reason: str = ""
    details: dict = field(default_factory=dict)


def best_ear_bound(config: RunConfig, mode: str, grid_n: int | None = None) -> Bound:
    """The best EAR any lap can have in ``mode`` under ``config``'s plant and constraints.

    The one place compare asks for the bound (the optimum of issue 10 item 3, ``flexilc
    optimum`` with the objective 'ear').

    Parameters
    ----------
    config : RunConfig
        Plant, path, waypoints, boxes and constraints.
    mode : {'discrete', 'continuous'}
        Discrete: from the run's fixed start state, the end in the last box and the
        final-heading window; continuous: a periodic lap.
    grid_n : int, optional
        Intervals of the optimal-control grid (default the optimum's own).

    Returns
    -------
    Bound
        ``ear`` None, with the reason, when the bound cannot be computed here.
    """
    try:
        from .optimum import best_lap
    except ImportError:
        return Bound(None, None, "the best-EAR bound needs flexilc.optimum (issue 10 item 3), "
                                 "which this build does not have")
    try:
        result = best_lap(config, mode, objective="ear", n_intervals=grid_n or 200,
                          refine=True, replay=False)
    except FlexILCError as error:  # casadi missing, or the solve failed outright
        return Bound(None, None, f"the best-EAR bound could not be computed: {error}")
    details = {"ipopt_status": result.ipopt_status, "iterations": result.iterations,
               "solve_s": result.solve_s, "grid_n": result.grid_n,
               "ear_at_2n": result.ear_at_2n, "ipopt_status_at_2n": result.ipopt_status_at_2n,
               "lap_time_s": result.lap_time_s}
    solution = getattr(result, "solution", None)
    solved = solution.success if solution is not None else result.ipopt_status in _SOLVED
    if not solved:
        return Bound(None, None, f"IPOPT did not solve the best lap at N={result.grid_n}: "
                                 f"{result.ipopt_status}", details)
    grid_error = None
    if result.ear_at_2n is not None and result.ipopt_status_at_2n in _SOLVED:
        # |EAR(N) - EAR(2N)|: an estimate only (on coarse grids it can be far off)
        grid_error = abs(result.ear_at_2n - result.ear)
    return Bound(float(result.ear), grid_error, "", details)


@dataclass
class CompareRow:
    """One row of compare.csv with what is behind it.

    Attributes
    ----------
    values : dict
        The row, by :data:`COLUMNS`.
    ears : list of float
        EAR of every lap.
    stopped_reason : str
        Why the run stopped ('completed' or the error).
    largest_ear_drop_percent : float
        Largest loss of EAR from one lap to the next (%, 0 if none).
    run_dir : Path
        The run folder.
    last_lap_xy : ndarray, shape (M, 2)
        Positions of the last lap flown.
    """

    values: dict
    ears: list[float]
    stopped_reason: str
    largest_ear_drop_percent: float
    run_dir: Path
    last_lap_xy: np.ndarray


def read_laps(path: Path) -> dict[str, list]:
    """The columns of a laps.csv (numbers as floats, lp_status as text).

    Parameters
    ----------
    path : Path
        The file.

    Returns
    -------
    dict
        Column name -> values (floats; text for a column that is not all numbers).
    """
    with open(path, newline="") as handle:
        records = list(csv.DictReader(handle))
    out: dict[str, list] = {}
    for name in records[0] if records else ():
        try:
            out[name] = [float(r[name]) for r in records]
        except ValueError:  # a text column (lp_status, parameterization, ...)
            out[name] = [r[name] for r in records]
    return out


def constraints_label(config: RunConfig) -> str:
    """The constraints beyond the paper's, as ``key=value;...`` ('default' if none).

    Parameters
    ----------
    config : RunConfig

    Returns
    -------
    str
    """
    p = config.params
    items = []
    for key in _CONSTRAINT_KEYS:
        value = getattr(p, key)
        if key == "corridor_s":
            if p.corridor_m > 0 and tuple(value) != (0.0, 1.0):
                items.append(f"corridor_s={value[0]:g}-{value[1]:g}")
        elif value:
            items.append(f"{key}={value:g}")
    return ";".join(items) or "default"


def _fraction(ear: float, first: float, bound: float | None) -> float:
    if bound is None or not bound > first:
        return math.nan
    return (ear - first) / (bound - first)


def _row(method: str, mode: str, config: RunConfig, laps: dict, bound: Bound) -> dict:
    ears = laps["ear"]
    first = ears[0]
    fractions = [_fraction(e, first, bound.ear) for e in ears]
    reached = [i + 1 for i, f in enumerate(fractions) if f >= 0.9]
    n_w = len(config.params.waypoints)
    updates = [u for u in laps["update_ms"] if math.isfinite(u)]
    return {
        "method": method, "mode": mode, "constraints": constraints_label(config),
        "laps": len(ears), "ear_first": first, "ear_last": ears[-1],
        "lap_time_first_s": laps["lap_time_s"][0], "lap_time_last_s": laps["lap_time_s"][-1],
        "bound_ear": bound.ear if bound.ear is not None else math.nan,
        "bound_fraction_at_10": fractions[9] if len(ears) >= 10 else math.nan,
        "bound_fraction_at_20": fractions[19] if len(ears) >= 20 else math.nan,
        "bound_fraction_last": fractions[-1],
        "laps_to_90pct_bound": reached[0] if reached else "",
        "boxes_kept_all_laps": all(int(w) == n_w for w in laps["waypoints_inside"]),
        "worst_waypoint_miss_m": max(laps["max_waypoint_miss_m"]),
        "median_update_ms": float(np.median(updates)) if updates else math.nan,
        "step_rule": step_rule_label(method, config),
        # the learning's checks on the nonlinear model (0 for the baselines, which have none)
        "inner_iterations": (int(getattr(config.ilc, "inner_iterations", 0))
                             if method not in ("feedback_only", "fixed_time") else 0),
    }


def step_rule_label(method: str, config: RunConfig) -> str:
    """The step rule a row flies: the configuration's for the flexible-time rows (the
    ``flexible_time`` row is the user's controller), 'fixed' for fixed-time ILC (a fixed
    ``du_lim_deg`` step), 'none' for feedback only.

    Parameters
    ----------
    method : str
        A key of :func:`method_overrides`.
    config : RunConfig
        The row's configuration (its overrides applied).

    Returns
    -------
    str
        'fixed', 'trust_region' or 'proximal' (``ilc.step_rule``), or 'none'.
    """
    if method == "feedback_only":
        return "none"
    if method == "fixed_time":
        return "fixed"
    return str(getattr(config.params, "step_rule", "fixed"))


def _cell(value) -> str:
    if isinstance(value, float):
        return "" if not math.isfinite(value) else f"{value:.6g}"
    return str(value)


def compare_methods(config_path: str | Path | None, out: str | Path, *,
                    overrides: Sequence[str] = (), laps: int | None = None,
                    modes: Sequence[str] = MODES, methods: Sequence[str] | None = None,
                    bound_grid: int | None = None, overwrite: bool = False,
                    on_line: Callable[[str], None] | None = None,
                    bound: Callable[[RunConfig, str, int | None], Bound] = best_ear_bound,
                    ) -> list[CompareRow]:
    """Run every method in every mode into ``out/runs/`` and write compare.csv/.json/.png.

    Parameters
    ----------
    config_path : str or Path, optional
        The configuration TOML (None: the defaults), as for ``flexilc run``.
    out : str or Path
        The folder for compare.csv, compare.json, compare.png and runs/.
    overrides : sequence of str
        ``section.key=value`` items applied to every method (``--set``).
    laps : int, optional
        Laps of every run (default the configuration's ``run.laps``).
    modes : sequence of str
        Modes to run (default both).
    methods : sequence of str, optional
        A subset of :func:`method_overrides` (default all).
    bound_grid : int, optional
        Intervals of the bound's optimal-control grid (default the optimum's own).
    overwrite : bool
        Replace a comparison already in ``out``.
    on_line : callable, optional
        Called with a line of progress per run.
    bound : callable
        ``bound(config, mode, grid_n) -> Bound`` (default :func:`best_ear_bound`).

    Returns
    -------
    list of CompareRow
        In the order of compare.csv.

    Raises
    ------
    ConfigurationError
        A bad configuration, ``run.method`` given (compare flies every method), a
        ``bound_grid`` below the optimum's minimum, an unknown method or mode, or ``out``
        holding a comparison (without ``overwrite``); all before ``out`` is made.
    """
    out = Path(out)
    say = on_line or (lambda line: None)
    available = method_overrides()
    chosen = list(available) if methods is None else list(methods)
    unknown = [m for m in chosen if m not in available]
    if unknown:
        raise ConfigurationError(f"compare: unknown method(s) {unknown}; this build has "
                                 f"{list(available)}")
    bad_modes = [m for m in modes if m not in MODES]
    if bad_modes or not modes:
        raise ConfigurationError(f"compare: modes must be among {MODES}, got {list(modes)}")
    if bound_grid is not None and bound_grid < MIN_INTERVALS:
        raise ConfigurationError(f"--bound-grid must be at least {MIN_INTERVALS}, got "
                                 f"{bound_grid} (the intervals of the bound's optimal lap)")
    check_out(out, "compare", overwrite=True)  # a file, unwritable, another output
    if (out / "compare.csv").exists() and not overwrite:
        raise ConfigurationError(f"--out {out} already holds a comparison (compare.csv); "
                                 f"replace it with --overwrite")
    # every argument checked before the folder is made
    base = load_config(config_path, list(overrides), laps)
    given = given_keys(config_path, list(overrides))
    if "run.method" in given:
        where = ("--set" if any(item.split("=", 1)[0].strip() == "run.method"
                                for item in overrides) else str(config_path))
        raise ConfigurationError(
            f"compare: run.method = {given['run.method']!r} ({where}): compare flies every "
            f"method itself ({', '.join(available)}); leave run.method out")
    if "fixed_time" in chosen and base.params.objective != "speed_sum":
        chosen.remove("fixed_time")
        say(f"compare: fixed-time ILC optimises eq. (29) in time only; with ilc.objective = "
            f"{base.params.objective!r} its row is left out")
    configs = {(method, mode): load_config(config_path, [*overrides, *available[method]],
                                           laps, mode)
               for method in chosen for mode in modes}
    prepare_out(out, "compare", overwrite=True)
    if "flexible_time_trust_region" not in available:
        say("compare: no ilc.step_rule in this build: the trust-region row is left out")
    bounds: dict[str, Bound] = {}
    for mode in modes:
        base = configs[(chosen[0], mode)]
        bounds[mode] = bound(base, mode, bound_grid)
        b = bounds[mode]
        say(f"bound, {mode}: " + (f"EAR {b.ear:.4f} (grid error {_cell(b.grid_error)})"
                                  if b.ear is not None else f"missing: {b.reason}"))
    rows: list[CompareRow] = []
    for method in chosen:
        for mode in modes:
            config = configs[(method, mode)]
            run_dir = out / "runs" / f"{method}-{mode}"
            outcome = run_to_folder(config, run_dir, how="overwrite")
            if not outcome.laps_written:
                say(f"{method}, {mode}: no lap completed ({outcome.result.stopped_reason})")
                continue
            laps_read = read_laps(run_dir / "laps.csv")
            values = _row(method, mode, config, laps_read, bounds[mode])
            ears = laps_read["ear"]
            drops = [100.0 * (a - b) / a for a, b in zip(ears, ears[1:], strict=False)]
            last = outcome.result.laps[-1].trajectory
            rows.append(CompareRow(values, ears, outcome.result.stopped_reason,
                                   max([0.0, *drops]), run_dir,
                                   last.state[last.in_lap, :2].copy()))
            say(f"{method}, {mode}: {values['laps']} laps, EAR {values['ear_first']:.4f} -> "
                f"{values['ear_last']:.4f}, bound fraction {_cell(values['bound_fraction_last'])},"
                f" boxes kept {values['boxes_kept_all_laps']}, {outcome.result.stopped_reason}")
    _write(out, rows, bounds, configs)
    for mode, check in order_checks(rows, bounds).items():
        say(f"checks, {mode}: learning not below feedback only: "
            f"{check['learning_not_below_feedback_only']}; laps above the bound (beyond its "
            f"grid error): " + (str(len(check["laps_above_bound"])) if check["bound"]
                                is not None else "bound missing"))
    plot_compare(rows, bounds, configs, out / "compare.png")
    return rows


def order_checks(rows: Sequence[CompareRow], bounds: dict[str, Bound]) -> dict:
    """The orders that must hold, per mode.

    * every learning method's last EAR is at least feedback only's;
    * no lap flown beats the bound by more than the bound's grid error.

    Parameters
    ----------
    rows : sequence of CompareRow
    bounds : dict
        Mode -> Bound.

    Returns
    -------
    dict
        Mode -> {'learning_not_below_feedback_only': bool or None, 'laps_above_bound':
        [(method, lap, ear)], 'bound': float or None, 'bound_grid_error': ...}.
    """
    checks = {}
    for mode, b in bounds.items():
        here = [r for r in rows if r.values["mode"] == mode]
        feedback = [r for r in here if r.values["method"] == "feedback_only"]
        learning = [r for r in here if r.values["method"] in LEARNING]
        not_below = (None if not feedback or not learning else
                     all(r.values["ear_last"] >= feedback[0].values["ear_last"]
                         for r in learning))
        above = []
        if b.ear is not None:
            slack = b.grid_error or 0.0
            above = [(r.values["method"], i + 1, e) for r in here
                     for i, e in enumerate(r.ears) if e > b.ear + slack]
        checks[mode] = {"learning_not_below_feedback_only": not_below,
                        "laps_above_bound": above, "bound": b.ear,
                        "bound_grid_error": b.grid_error,
                        "bound_missing_reason": b.reason or None}
    return checks


def _write(out: Path, rows, bounds, configs) -> None:
    out.mkdir(parents=True, exist_ok=True)
    with open(out / "compare.csv", "w", newline="") as handle:
        handle.write(",".join(COLUMNS) + "\n")
        for r in rows:
            handle.write(",".join(_cell(r.values[c]) for c in COLUMNS) + "\n")
    document = {
        "columns": list(COLUMNS),
        "bounds": {mode: {"ear": b.ear, "grid_error": b.grid_error, "reason": b.reason,
                          "details": b.details} for mode, b in bounds.items()},
        "checks": order_checks(rows, bounds),
        "runs": [{"method": r.values["method"], "mode": r.values["mode"],
                  "run_dir": str(r.run_dir), "stopped_reason": r.stopped_reason,
                  "largest_ear_drop_percent": r.largest_ear_drop_percent,
                  "ear": r.ears} for r in rows],
    }
    (out / "compare.json").write_text(json_text(document))


def plot_compare(rows: Sequence[CompareRow], bounds: dict[str, Bound], configs: dict,
                 path: str | Path) -> Path:
    """compare.png: EAR against lap per method with the bound as a line, and the last laps.

    One column per mode: on top the EAR of every method's laps and the bound (dashed, with
    its grid error as a band); below, the last lap of every method over the nominal path
    and the waypoint boxes.

    Parameters
    ----------
    rows : sequence of CompareRow
    bounds : dict
        Mode -> Bound.
    configs : dict
        (method, mode) -> RunConfig (for the nominal path and the boxes).
    path : str or Path
        Where to write the PNG.

    Returns
    -------
    Path
    """
    from matplotlib.figure import Figure
    from matplotlib.patches import Rectangle

    from .cases.awe import build_awe_case

    modes = list(bounds)
    fig = Figure(figsize=(6.0 * len(modes), 6.6), dpi=110)
    grid = fig.add_gridspec(2, len(modes), height_ratios=(1.5, 1.0))
    colors = {"flexible_time": "C0", "flexible_time_trust_region": "C2",
              "flexible_time_proximal": "C1", "feedback_only": "C7", "fixed_time": "C3"}
    for col, mode in enumerate(modes):
        ax = fig.add_subplot(grid[0, col])
        for r in (r for r in rows if r.values["mode"] == mode):
            ax.plot(np.arange(1, len(r.ears) + 1), r.ears, color=colors[r.values["method"]],
                    label=r.values["method"].replace("_", " "))
        b = bounds[mode]
        if b.ear is not None:
            ax.axhline(b.ear, color="k", ls="--", lw=1, label="best-EAR bound")
            if b.grid_error:
                ax.axhspan(b.ear - b.grid_error, b.ear + b.grid_error, color="k", alpha=0.08)
        else:
            ax.text(0.02, 0.97, "bound missing: " + b.reason, transform=ax.transAxes,
                    va="top", fontsize=6, wrap=True)
        ax.set_xlabel("lap")
        ax.set_ylabel("EAR")
        ax.set_title(f"{mode} operation")
        ax.legend(fontsize=7, loc="lower right")
        ax.grid(alpha=0.3)
        ax2 = fig.add_subplot(grid[1, col])
        config = next(c for (m, md), c in configs.items() if md == mode)
        case = build_awe_case(config.params, settings=config.ilc)
        nominal = case.path.evaluate(np.linspace(0, 1, 600))
        ax2.plot(nominal[:, 0], nominal[:, 1], color="k", lw=0.6, ls=":", label="nominal path")
        tol = (config.params.tol_x_m, config.params.tol_y_m)
        for c in case.waypoint_centers:
            ax2.add_patch(Rectangle((c[0] - tol[0], c[1] - tol[1]), 2 * tol[0], 2 * tol[1],
                                    fill=False, color="k", lw=0.8))
        for r in (r for r in rows if r.values["mode"] == mode):
            xy = r.last_lap_xy
            ax2.plot(xy[:, 0], xy[:, 1], color=colors[r.values["method"]], lw=1,
                     label=f"{r.values['method'].replace('_', ' ')}, lap {r.values['laps']}")
        ax2.set_aspect("equal")
        ax2.set_xlabel("r_x (m)")
        ax2.set_ylabel("r_y (m)")
        ax2.legend(fontsize=6, loc="upper center", bbox_to_anchor=(0.5, -0.3), ncol=3,
                   frameon=False)
    fig.subplots_adjust(left=0.08, right=0.98, top=0.95, bottom=0.14, hspace=0.3, wspace=0.2)
    path = Path(path)
    fig.savefig(path)
    return path
