"""Run one configured AWE case into a run folder: what ``flexilc run`` does, as a function.

``run.method`` chooses what flies the laps: the flexible-time ILC of the case (default), or
a baseline on the same plant, path, waypoints and feedback (:func:`fly_laps`).

``flexilc run``, the sweeps of ``flexilc sweep`` and the scenario tables of the study commands
all run a case through :func:`run_to_folder`, so that a case gives the same numbers and the
same files whichever of them runs it.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from .cases.awe import AWECase, build_awe_case, disturbed_simulator, flown_lap_metrics
from .cases.awe.tube import awe_tube_maps
from .config import RunConfig, load_config
from .core import (
    ConfigurationError,
    FeedbackOnly,
    FilteredILC,
    FixedTimeILC,
    RunResult,
    TubeILC,
    TubeSettings,
    run_fixed_time_laps,
    run_laps,
)
from .core.warmup import start_update_warm_up
from .results import RunWriter

__all__ = ["RunOutcome", "run_to_folder", "build_run", "fly_laps", "LAP_LINE_HEADER"]

LAP_LINE_HEADER = (f"{'lap':>4} {'time s':>8} {'EAR':>8} {'perf m/s':>9} {'miss m':>7} "
                   f"{'boxes':>5} {'hdg err':>8} {'LP':>8} {'upd ms':>7}")


@dataclass
class RunOutcome:
    """What :func:`run_to_folder` did.

    Attributes
    ----------
    out : Path
        The run folder.
    config : RunConfig
        The configuration run (for a resumed run: the folder's own).
    case : AWECase
        The case built from it.
    result : RunResult
        The laps flown now (the last one kept) and why the run stopped.
    summary : dict
        summary.json as written (``{"laps": 0, ...}`` when no lap was completed).
    laps_before : int
        Laps already in the folder before this call (resume), else 0.
    """

    out: Path
    config: RunConfig
    case: AWECase
    result: RunResult
    summary: dict
    laps_before: int

    @property
    def laps_written(self) -> int:
        """Laps in the folder now."""
        return int(self.summary.get("laps", 0))


def build_run(config: RunConfig) -> tuple[AWECase, object, object]:
    """The case, the closed loop flown and the updater of a configuration.

    The closed loop is the case's own unless ``[disturbance]`` turns something on (then a
    :class:`~flexilc.core.DisturbedSimulator` seeded with ``disturbance.seed``); the updater
    filters each logged lap first when ``ilc.lap_filter_hz`` is positive.

    Parameters
    ----------
    config : RunConfig
        The configuration.

    Returns
    -------
    case : AWECase
    simulator : AWESimulator or DisturbedSimulator
    ilc : FlexibleTimeILC, FeedbackOnly, FilteredILC or TubeILC
        :class:`~flexilc.core.FeedbackOnly` for ``run.method = 'feedback_only'``; a
        :class:`~flexilc.core.FilteredILC` about it or the learning when
        ``ilc.lap_filter_hz`` > 0; a :class:`~flexilc.core.TubeILC` about the learning when
        ``ilc.tube_radius_m`` > 0.
    """
    # an empty numba cache: the update's kernels compile in a second process while this one
    # compiles the case's plant, feedback and lap kernels (the first update waits for both)
    start_update_warm_up()
    case = build_awe_case(config.params, settings=config.ilc)
    if config.method == "fixed_time" and (config.disturbance.active or config.lap_filter_hz > 0):
        raise ConfigurationError(
            "run.method = 'fixed_time' flies its own time-domain lap loop, which has no "
            "[disturbance] and no ilc.lap_filter_hz: use them with 'flexible_time' or "
            "'feedback_only'")
    simulator = disturbed_simulator(case, config.disturbance, config.seed,
                                    logged_input=config.logged_input)
    # the baseline flies lap 1's reference: none of the learning's keys (the tube's among
    # them) apply, but it reads its laps as the learning would, filtered first (a noisy
    # logged lap cannot be put on the path grid unfiltered)
    base = FeedbackOnly(case.ilc) if config.method == "feedback_only" else case.ilc
    ilc = FilteredILC(base, config.lap_filter_hz) if config.lap_filter_hz > 0 else base
    if config.tube_radius_m > 0:  # (load_config refuses it with the other methods)
        # from tube_start_lap on, the step is the tube solve (the LP's is its fallback)
        maps = awe_tube_maps(case, config.mode, config.params.objective, config.tube_intervals,
                             config.tube_corridor_m)
        ilc = TubeILC(ilc, maps, TubeSettings(
            config.tube_radius_m, config.tube_start_lap, config.tube_max_solve_s,
            config.tube_correct, config.tube_centre_on_miss))
    return case, simulator, ilc


def run_to_folder(config: RunConfig | None, out: str | Path, *, how: str = "new",
                  laps: int | None = None,
                  on_line: Callable[[str], None] | None = None,
                  on_lap_done: Callable[[], None] | None = None,
                  before_laps: Callable[[RunConfig, int], None] | None = None) -> RunOutcome:
    """Fly a configured case lap by lap, streaming every lap to ``out`` (no figures).

    Parameters
    ----------
    config : RunConfig or None
        The configuration; None with ``how='resume'`` (the folder's config.toml is used).
    out : str or Path
        The run folder (the schema of ``flexilc run``: see :class:`~flexilc.results.RunWriter`).
    how : {'new', 'overwrite', 'resume'}
        As :class:`~flexilc.results.RunWriter`'s mode.
    laps : int, optional
        With ``how='resume'``: the new total number of laps (default: the folder's).
    on_line : callable, optional
        Called with the header and then one printable line per lap (and, after a lap whose
        update failed, a line ``update failed: <ClassName>: <message>``).
    on_lap_done : callable, optional
        Called after each lap is written (progress bars).
    before_laps : callable, optional
        Called as ``before_laps(config, laps_before)`` once everything is built and the
        folder is ready, just before the header line and the first lap.

    Returns
    -------
    RunOutcome
        Errors in a lap or an update do not raise: they stop the run, every lap flown is
        written, and ``outcome.result.error`` says why.

    Raises
    ------
    ConfigurationError
        A bad configuration, or a folder that cannot be used (before any lap is flown).
    """
    out = Path(out)
    if how == "resume":
        if not (out / "config.toml").is_file():
            raise ConfigurationError(f"--resume {out}: no config.toml there (not a run folder)")
        config = load_config(out / "config.toml", [], laps, None)
        if config.method != "flexible_time":
            raise ConfigurationError(f"--resume {out}: a run of run.method = "
                                     f"{config.method!r} cannot be resumed (only "
                                     f"'flexible_time' runs checkpoint their reference); "
                                     f"run it again")
        if config.disturbance.active:
            raise ConfigurationError(f"--resume {out}: a run with [disturbance] cannot be "
                                     f"resumed (the wind, noise and actuator states are not "
                                     f"checkpointed); start it again")
    elif config is None:
        raise ConfigurationError("run_to_folder: a configuration is needed unless resuming")
    case, simulator, ilc = build_run(config)
    # the folder is checked (and config.toml written) before the first lap is flown
    writer = RunWriter(out, case, config, how)
    writer.updater = ilc
    reference, start, done = case.initial_reference, None, 0
    if how == "resume":
        done, reference, start = writer.resume()
        case.ilc.nominal_path = case.path  # what 'nominal' re-grids on, as in the first run
        if isinstance(ilc, TubeILC):  # its updates so far and its last plan
            ilc.restore(done, writer.resumed_state)
    remaining = config.laps - done
    n_waypoints = len(case.params.waypoints)
    if before_laps is not None:
        before_laps(config, done)
    if on_line is not None:
        on_line(LAP_LINE_HEADER)

    def on_lap(lap):
        m = flown_lap_metrics(case, lap)  # lap_metrics unless disturbed: the lap as flown
        row = writer.write_lap(lap, m)
        if on_line is not None:
            on_line(f"{m.lap:>4} {m.lap_time_s:8.3f} {m.ear:8.4f} {m.performance_index:9.4f} "
                    f"{m.max_waypoint_miss_m:7.3f} {m.waypoints_inside:>3}/{n_waypoints} "
                    f"{m.final_heading_error_deg:8.2f} {m.lp_status:>8} {m.update_ms:7.2f}")
            if row.update_error:  # why, as laps.csv's update_error records it
                on_line(f"{'':>4} update failed: {row.update_error}")
        if on_lap_done is not None:
            on_lap_done()

    if remaining > 0:
        result = fly_laps(case, config, remaining, on_lap, reference=reference,
                          first_lap=done + 1, start=start, simulator=simulator, ilc=ilc)
    else:
        result = RunResult(mode=config.mode)
    summary = writer.finish(result)
    return RunOutcome(out, config, case, result, summary, done)


def fly_laps(case: AWECase, config: RunConfig, laps: int, on_lap=None, *, reference=None,
             first_lap: int = 1, start=None, keep_laps: int | None = 1, simulator=None,
             ilc=None) -> RunResult:
    """Fly ``laps`` laps of ``case`` with the method of ``config.method``.

    * ``'flexible_time'``: the case's flexible-time ILC (:func:`~flexilc.core.run_laps`);
    * ``'feedback_only'``: every lap flies lap 1's reference (nominal path, plain-pursuit
      feedforward), :class:`~flexilc.core.FeedbackOnly`;
    * ``'fixed_time'``: fixed-time point-to-point ILC (:mod:`flexilc.core.fixed_time`),
      lifted in time over lap 1's duration with the case's LP problem (objective, boxes,
      final-heading window, du limit) at lap 1's arrival times, N time steps.

    Parameters
    ----------
    case : AWECase
        The case (plant, simulator, ILC problem, lap 1's reference and start state).
    config : RunConfig
        Its configuration (``method``, ``mode``, ``on_update_error``).
    laps : int
        Laps to fly.
    on_lap : callable, optional
        Called with each lap as soon as it is complete.
    reference : Reference, optional
        The first lap's reference (default the case's; a resumed flexible-time run's own).
    first_lap : int
        Number of the first lap (a resumed flexible-time run).
    start : LapStart, optional
        Where the first lap starts (a resumed flexible-time run).
    keep_laps : int, optional
        Laps kept in the result (default the last one; None keeps all).
    simulator, ilc : optional
        The closed loop flown and the updater, as :func:`build_run` gives them (default the
        case's own: no disturbance, no lap filter, and for 'feedback_only' a
        :class:`~flexilc.core.FeedbackOnly` about the case's ILC). Not used by 'fixed_time'.

    Returns
    -------
    RunResult
    """
    reference = case.initial_reference if reference is None else reference
    if config.method == "fixed_time":
        settings = case.ilc.settings
        ilc = FixedTimeILC(case.plant, case.ilc.problem, settings.n_steps,
                           lp_method=settings.lp_method,
                           feedforward_interpolation=settings.feedforward_interpolation,
                           use_start_deviation=settings.use_start_deviation)
        return run_fixed_time_laps(case.simulator, ilc, reference, case.initial_state, laps,
                                   config.mode, on_lap, keep_laps=keep_laps,
                                   on_update_error=config.on_update_error)
    simulator = case.simulator if simulator is None else simulator
    if ilc is None:
        ilc = FeedbackOnly(case.ilc) if config.method == "feedback_only" else case.ilc
    return run_laps(simulator, ilc, reference, case.initial_state, laps,
                    config.mode, on_lap, first_lap=first_lap, start=start, keep_laps=keep_laps,
                    on_update_error=config.on_update_error)
