"""``flexilc robustness``: the AWE case learning in a world that is not its model.

A table of scenarios, each flown for N laps in continuous operation over K seeds: the nominal
case, each disturbance of ``[disturbance]`` at a moderate and a severe level
(:data:`SCENARIOS`), and all of them together. The controller is the configuration given
(its ``[disturbance]`` section is replaced by the scenario's); the world of each scenario is
seeded with the run's seed. Every lap is evaluated as flown (true states, the lap's wind),
not as logged.

Columns of ``robustness.csv`` (:data:`COLUMNS`):

* ``laps_completed``: laps flown and updated (an update that failed and kept the last
  feedforward counts: see ``stopped_reason``);
* ``box_violations``: waypoint passes, over all laps, outside their box (Table I: +-0.25 m in
  x and in y, no margin); ``worst_box_miss_m``: the largest closest approach of a lap to a
  waypoint centre (m, eq. 3; a pass through the box is at most 0.354 m away, the corner);
  ``worst_box_scale`` (the last column): the largest factor by which a waypoint's box must
  be grown about its centre for the pass to enter it (``box_scale``: <= 1 inside the box, 2
  on the edge of the box twice as large), the box-shaped reading of "twice the box";
* ``ear_first``: EAR of lap 1; ``ear_last``: mean EAR of the last 10 % of the laps (at least
  one), both with the lap's wind; ``ear_gain_pct`` = 100 (ear_last / ear_first - 1);
  ``gain_vs_nominal``: ``ear_gain_pct`` over the nominal scenario's of the same seed;
* ``feedforward_drift``: the net change of the feedforward per lap over the last 20 % of
  the laps, RMS over the path steps (deg per lap): ``rms_s(u_ff^K - u_ff^(K-M)) / M``, M the
  number of laps in that window less one. A feedforward that has settled, or that only
  jitters, gives ~0; one that walks away keeps a steady value (the default ``du_lim_deg`` of
  1 deg bounds it);
* ``max_prediction_error_m``: the largest distance, over laps 2.., between the position the
  update predicted for the lap and the position flown, on the path grid (NaN when no update
  predicted a lap flown: every one failed);
* ``median_update_ms``: median wall time of the updates (the lap filter included);
* ``stopped_reason``: ``completed``, or what stopped the run; ``(N updates failed)``
  appended when updates failed and the run went on with the last feedforward.
"""

from __future__ import annotations

import csv
import math
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np

from .cases.awe import DisturbanceParameters, flown_lap_metrics
from .config import RunConfig, given_keys
from .core import (
    ConfigurationError,
    DisturbedLap,
    forward_samples,
    reparameterize,
    run_laps,
)
from .outputs import json_text, prepare_out
from .runner import build_run

__all__ = ["COLUMNS", "SCENARIOS", "LEVELS", "ScenarioRun", "scenario_disturbance",
           "run_scenario", "run_robustness", "plot_robustness", "parse_scenarios",
           "check_table", "ignored_keys"]

COLUMNS = ("scenario", "level", "seed", "laps_completed", "box_violations", "worst_box_miss_m",
           "ear_first", "ear_last", "ear_gain_pct", "gain_vs_nominal", "feedforward_drift",
           "max_prediction_error_m", "median_update_ms", "stopped_reason", "worst_box_scale")
LEVELS = ("moderate", "severe")

# the disturbance of each scenario at each level; 'mismatch' is a magnitude, its signs
# drawn from the seed (scenario_disturbance)
SCENARIOS: dict[str, dict[str, dict[str, float]]] = {
    "wind": {"moderate": dict(wind_ramp_frac_per_lap=0.001, wind_walk_frac=0.005,
                              wind_bound_frac=0.15),
             "severe": dict(wind_ramp_frac_per_lap=0.0025, wind_walk_frac=0.015,
                            wind_bound_frac=0.3)},
    "gusts": {"moderate": dict(gust_std_mps=0.4, gust_cutoff_hz=0.2),
              "severe": dict(gust_std_mps=1.0, gust_cutoff_hz=0.5)},
    "noise": {"moderate": dict(noise_position_m=0.02, noise_speed_mps=0.05,
                               noise_heading_deg=0.5),
              "severe": dict(noise_position_m=0.05, noise_speed_mps=0.2, noise_heading_deg=2.0)},
    "mismatch": {"moderate": dict(mismatch=0.15), "severe": dict(mismatch=0.3)},
    "actuation": {"moderate": dict(heading_rate_max_deg_s=120.0, heading_saturation_deg=12.0),
                  "severe": dict(heading_rate_max_deg_s=80.0, heading_saturation_deg=8.0)},
    "logging": {"moderate": dict(log_drop_fraction=0.05, log_jitter_s=0.0005),
                "severe": dict(log_drop_fraction=0.3, log_jitter_s=0.002)},
}
ALL = "all"
NOMINAL = "nominal"


def scenario_names() -> list[str]:
    """Every scenario, in table order: nominal, each disturbance, all together."""
    return [NOMINAL, *SCENARIOS, ALL]


def scenario_disturbance(scenario: str, level: str, seed: int) -> DisturbanceParameters:
    """The world of one scenario, level and seed.

    Parameters
    ----------
    scenario : str
        'nominal', a key of :data:`SCENARIOS`, or 'all' (every disturbance at ``level``).
    level : {'moderate', 'severe'}
        Ignored for 'nominal'.
    seed : int
        Draws the signs of the mismatch (each of tau_v, tau_psi and the polar is off by
        +-the level's magnitude).

    Returns
    -------
    DisturbanceParameters
    """
    if scenario == NOMINAL:
        return DisturbanceParameters()
    if scenario not in SCENARIOS and scenario != ALL:
        raise ConfigurationError(f"unknown scenario {scenario!r}; known: "
                                 f"{', '.join(scenario_names())}")
    if level not in LEVELS:
        raise ConfigurationError(f"unknown level {level!r}; known: {', '.join(LEVELS)}")
    parts = SCENARIOS if scenario == ALL else {scenario: SCENARIOS[scenario]}
    values: dict[str, float] = {}
    for part in parts.values():
        values.update(part[level])
    if "mismatch" in values:
        size = values.pop("mismatch")
        signs = np.random.default_rng([int(seed), 9]).choice([-1.0, 1.0], 3)
        values.update(mismatch_tau_v=float(size * signs[0]),
                      mismatch_tau_psi=float(size * signs[1]),
                      mismatch_polar=float(size * signs[2]))
    return DisturbanceParameters(**values)


def parse_scenarios(text: str) -> list[str]:
    """The scenarios of ``--scenarios``: comma-separated names, spaces about them and empty
    items (a trailing comma) ignored.

    Parameters
    ----------
    text : str
        E.g. ``"noise, gusts"``.

    Returns
    -------
    list of str
        The names, in the order given.

    Raises
    ------
    ConfigurationError
        A name that is not a scenario, or no name at all.
    """
    names = [name.strip() for name in text.split(",") if name.strip()]
    if not names:
        raise ConfigurationError(f"--scenarios {text!r} names no scenario; known: "
                                 f"{', '.join(scenario_names())}")
    for name in names:
        if name not in scenario_names():
            raise ConfigurationError(f"unknown scenario {name!r}; known: "
                                     f"{', '.join(scenario_names())}")
    return names


# the keys the table sets itself, and what it sets them to ('disturbance.': every key of it)
_OVERRIDDEN = {"run.mode": "always continuous",
               "run.laps": "--laps sets the laps of every run",
               "disturbance.seed": "each scenario's world is seeded with 0 .. --seeds - 1",
               "disturbance.": "each scenario brings its own [disturbance]"}


def ignored_keys(config_path: str | Path | None, overrides: list[str] | None) -> list[str]:
    """One message per key of the configuration that the table overrides.

    The table flies every scenario in continuous operation for ``--laps`` laps, in the
    scenario's own world seeded with the run's seed: ``run.mode``, ``run.laps`` and every
    ``[disturbance]`` key of the configuration are replaced. A configuration file may hold
    them for ``flexilc run``, so they are named, not refused.

    Parameters
    ----------
    config_path : str or Path, optional
        The controller's TOML file.
    overrides : list of str, optional
        The ``--set`` items.

    Returns
    -------
    list of str
        E.g. ``robustness ignores run.mode = "discrete" (always continuous)``, in the order
        the keys first appear (the value as last given).
    """
    messages = []
    for key, value in given_keys(config_path, overrides).items():
        why = _OVERRIDDEN.get(key) or (_OVERRIDDEN["disturbance."]
                                       if key.startswith("disturbance.") else None)
        if why:
            shown = f'"{value}"' if isinstance(value, str) else (
                str(value).lower() if isinstance(value, bool) else f"{value}")
            messages.append(f"robustness ignores {key} = {shown} ({why})")
    return messages


@dataclass
class ScenarioRun:
    """One row of robustness.csv and the EAR of every lap.

    Attributes
    ----------
    row : dict
        The columns of :data:`COLUMNS` (``gain_vs_nominal`` filled in by
        :func:`run_robustness`).
    ear : list of float
        EAR of each lap flown (lap's wind).
    disturbance : DisturbanceParameters
        The world it was flown in.
    """

    row: dict
    ear: list
    disturbance: DisturbanceParameters


def _feedforward_drift(feedforwards: list[np.ndarray]) -> float:
    """Net change of the feedforward per lap over the last 20 % of the laps, RMS over the
    path steps (deg per lap); NaN with fewer than 2 laps."""
    K = len(feedforwards)
    M = max(1, int(round(0.2 * K)) - 1)
    if K < 2:
        return float("nan")
    M = min(M, K - 1)
    change = feedforwards[-1] - feedforwards[-1 - M]
    return float(math.degrees(np.sqrt(np.mean(change**2))) / M)


def _check_method(config: RunConfig) -> None:
    """The table flies the learning or the feedback-only baseline, not fixed time."""
    if config.method == "fixed_time":
        raise ConfigurationError(
            "flexilc robustness: run.method = 'fixed_time' flies its own time-domain lap loop, "
            "which has no [disturbance]; use 'flexible_time' (the learning) or "
            "'feedback_only' (the baseline: the same worlds without learning)")


def run_scenario(config: RunConfig, scenario: str, level: str, seed: int,
                 laps: int) -> ScenarioRun:
    """Fly one scenario for ``laps`` laps in continuous operation.

    Parameters
    ----------
    config : RunConfig
        The controller (its ``[disturbance]`` is replaced by the scenario's).
    scenario, level : str
        As :func:`scenario_disturbance`.
    seed : int
        Seed of the world.
    laps : int
        Laps to fly.

    Returns
    -------
    ScenarioRun
    """
    _check_method(config)
    disturbance = scenario_disturbance(scenario, level, seed)
    run_config = replace(config, laps=laps, mode="continuous", seed=seed,
                         disturbance=disturbance)
    case, simulator, ilc = build_run(run_config)
    n_waypoints = len(case.params.waypoints)
    state = dict(violations=0, worst=0.0, worst_scale=0.0, prediction=float("nan"), failed=0)
    ears, feedforwards, update_ms = [], [], []
    previous = {"predicted": None}

    def on_lap(lap):
        m = flown_lap_metrics(case, lap)
        ears.append(m.ear)
        state["violations"] += n_waypoints - m.waypoints_inside
        state["worst"] = max(state["worst"], m.max_waypoint_miss_m)
        state["worst_scale"] = max(state["worst_scale"], m.max_box_scale)
        feedforwards.append(np.array(lap.reference.feedforward.values[:, 0]))
        tr = lap.trajectory
        flown = tr.flown if isinstance(tr, DisturbedLap) and tr.flown is not None else tr
        predicted = previous["predicted"]
        if predicted is not None:
            s_nodes = np.linspace(0.0, 1.0, predicted.shape[0])
            # a lap flown through a hairpin can stand still along the path: the samples that
            # do not move forwards are left out of the comparison
            ahead = forward_samples(flown.path_position)
            actual = reparameterize(flown.path_position[ahead], flown.state[ahead, :2],
                                    s_nodes)
            error = np.linalg.norm(actual - predicted[:, :2], axis=1).max()
            state["prediction"] = float(np.fmax(state["prediction"], error))
        if lap.update is not None:
            update_ms.append(lap.update.total_ms)
            previous["predicted"] = lap.update.state_predicted
        else:
            state["failed"] += 1
            # the next lap flies the same feedforward: the prediction of the last update
            # that solved no longer applies
            previous["predicted"] = None

    result = run_laps(simulator, ilc, case.initial_reference, case.initial_state, laps,
                      "continuous", on_lap, keep_laps=1,
                      on_update_error=run_config.on_update_error)
    tail = max(1, int(round(0.1 * len(ears))))
    ear_first = ears[0] if ears else float("nan")
    ear_last = float(np.mean(ears[-tail:])) if ears else float("nan")
    reason = result.stopped_reason
    if state["failed"] and result.error is None:
        reason += f" ({state['failed']} updates failed)"
    row = dict(scenario=scenario, level="-" if scenario == NOMINAL else level, seed=seed,
               laps_completed=result.n_laps, box_violations=state["violations"],
               worst_box_miss_m=state["worst"], ear_first=ear_first, ear_last=ear_last,
               ear_gain_pct=100.0 * (ear_last / ear_first - 1.0) if ears else float("nan"),
               gain_vs_nominal=float("nan"), feedforward_drift=_feedforward_drift(feedforwards),
               max_prediction_error_m=state["prediction"],
               median_update_ms=float(np.median(update_ms)) if update_ms else float("nan"),
               stopped_reason=reason.replace("\n", " "), worst_box_scale=state["worst_scale"])
    return ScenarioRun(row, ears, disturbance)


def _task(args):
    return run_scenario(*args)


def check_table(config: RunConfig, laps: int, seeds: int, scenarios: list[str] | None,
                workers: int = 1) -> list[str]:
    """Check the table's arguments (before any folder is made or line printed).

    Parameters
    ----------
    config : RunConfig
        The controller (``run.method`` 'fixed_time' is refused).
    laps, seeds, workers : int
        As :func:`run_robustness`: at least 2, 1 and 1.
    scenarios : list of str, optional
        A subset of :func:`scenario_names` (None: all).

    Returns
    -------
    list of str
        The scenarios to run, nominal first.

    Raises
    ------
    ConfigurationError
        Naming the argument and the value.
    """
    _check_method(config)
    if laps < 2:
        raise ConfigurationError(f"--laps must be at least 2, got {laps}")
    if seeds < 1:
        raise ConfigurationError(f"--seeds must be at least 1, got {seeds}")
    if workers < 1:
        raise ConfigurationError(f"--workers must be at least 1, got {workers}")
    names = scenario_names() if not scenarios else [NOMINAL] + [
        s for s in dict.fromkeys(scenarios) if s != NOMINAL]
    for name in names:
        if name not in scenario_names():
            raise ConfigurationError(f"unknown scenario {name!r}; known: "
                                     f"{', '.join(scenario_names())}")
    return names


def run_robustness(config: RunConfig, out: str | Path, laps: int = 100, seeds: int = 3,
                   scenarios: list[str] | None = None, workers: int = 1,
                   on_row=None, overwrite: bool = False) -> list[ScenarioRun]:
    """Run the scenario table and write robustness.csv, robustness.json and robustness.png.

    Parameters
    ----------
    config : RunConfig
        The controller.
    out : str or Path
        Output folder (created).
    laps : int
        Laps per run (>= 2).
    seeds : int
        Seeds 0 .. seeds-1 of each scenario (>= 1).
    scenarios : list of str, optional
        A subset of :func:`scenario_names` (the nominal one is always run: the gains are
        compared with it).
    workers : int
        Processes to run the scenarios in (1: this one).
    on_row : callable, optional
        Called with each finished row (progress).
    overwrite : bool
        Replace a robustness table already in ``out`` (``--overwrite``).

    Returns
    -------
    list of ScenarioRun
        In table order.

    Raises
    ------
    ConfigurationError
        Bad numbers or scenarios, or an ``out`` that is a file, cannot be written, holds
        another command's output, or a robustness table without ``overwrite`` (all before
        any scenario runs: :func:`~flexilc.outputs.prepare_out`).
    """
    names = check_table(config, laps, seeds, scenarios, workers)
    out = prepare_out(out, "robustness", overwrite=overwrite)
    tasks = [(config, name, level, seed, laps) for name in names
             for level in (("-",) if name == NOMINAL else LEVELS) for seed in range(seeds)]
    tasks = [(c, n, "moderate" if lv == "-" else lv, s, k) for c, n, lv, s, k in tasks]
    runs: list[ScenarioRun] = []
    if workers == 1:
        for task in tasks:
            runs.append(_task(task))
            if on_row is not None:
                on_row(runs[-1].row)
    else:
        from concurrent.futures import ProcessPoolExecutor

        with ProcessPoolExecutor(max_workers=workers) as pool:
            for run in pool.map(_task, tasks):
                runs.append(run)
                if on_row is not None:
                    on_row(run.row)
    nominal = {r.row["seed"]: r.row["ear_gain_pct"] for r in runs if r.row["scenario"] == NOMINAL}
    for r in runs:
        base = nominal.get(r.row["seed"], float("nan"))
        r.row["gain_vs_nominal"] = r.row["ear_gain_pct"] / base if base else float("nan")
    with open(out / "robustness.csv", "w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=COLUMNS)
        writer.writeheader()
        for r in runs:
            writer.writerow({k: (f"{v:.6g}" if isinstance(v, float) else v)
                             for k, v in r.row.items()})
    (out / "robustness.json").write_text(json_text({
        "laps": laps, "seeds": seeds, "mode": "continuous",
        "controller": config.to_toml(),
        "scenarios": [dict(scenario=r.row["scenario"], level=r.row["level"],
                           seed=r.row["seed"], disturbance=asdict(r.disturbance),
                           ear=r.ear) for r in runs]}, indent=1))
    plot_robustness(runs, out / "robustness.png")
    return runs


def plot_robustness(runs: list[ScenarioRun], path: str | Path) -> Path:
    """EAR against lap for every scenario, relative to lap 1 (mean over the seeds still
    flying at that lap), a panel per level; the nominal run in both.

    Relative, because a mismatched polar or another wind level moves the EAR of every lap
    (lap 1 included) and the seeds differ in it: the ratio is what the learning gained.

    Parameters
    ----------
    runs : list of ScenarioRun
        The table's runs.
    path : str or Path
        The figure's file.

    Returns
    -------
    Path
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(12, 4.8), sharey=True)
    groups: dict[tuple[str, str], list[np.ndarray]] = {}
    for r in runs:
        if r.ear:
            groups.setdefault((r.row["scenario"], r.row["level"]), []).append(
                np.asarray(r.ear) / r.ear[0])
    for ax, level in zip(axes, LEVELS, strict=True):
        for (name, lv), ears in groups.items():
            if lv not in (level, "-"):
                continue
            n = max(len(e) for e in ears)
            padded = np.full((len(ears), n), np.nan)
            for i, e in enumerate(ears):
                padded[i, :len(e)] = e
            mean = np.nanmean(padded, axis=0)
            style = dict(color="black", linewidth=2.0) if name == NOMINAL else {}
            ax.plot(np.arange(1, n + 1), mean, label=name, **style)
        ax.set_title(f"{level} disturbances (mean over the seeds flying)")
        ax.set_xlabel("lap")
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("EAR / EAR of lap 1 (lap's wind)")
    axes[1].legend(fontsize=8, loc="center left", bbox_to_anchor=(1.01, 0.5))
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
