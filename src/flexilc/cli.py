"""Command line: ``flexilc run``, ``plot``, ``bench``, ``optimum``, ``compare``,
``robustness``, ``sweep``."""

from __future__ import annotations

import argparse
import gc
import sys
import time
import warnings
from datetime import datetime
from pathlib import Path

__all__ = ["main"]


def _show_warning(message, category, filename, lineno, file=None, line=None):
    """Warnings as one line each, like the errors (not Python's ``file:line: Category:``)."""
    print(f"flexilc: warning: {message}", file=sys.stderr)


def _new_run_dir() -> Path:
    stamp = datetime.now().strftime("%Y%m%d-%H%M%S")
    base = Path("runs") / stamp
    out, k = base, 1
    while out.exists():
        out = Path(f"{base}-{k}")
        k += 1
    return out


def _cmd_run(args) -> int:
    from .config import load_config
    from .core import ConfigurationError
    from .plots import plot_run
    from .runner import run_to_folder

    if args.resume:
        if args.config or args.set or args.mode or args.out or args.overwrite:
            raise ConfigurationError("--resume DIR goes on with DIR's own config.toml: give "
                                     "no CONFIG, --set, --mode, --out or --overwrite with it "
                                     "(--laps sets the new total)")
        out, config, how = Path(args.resume), None, "resume"
        total = args.laps
    else:
        config = load_config(args.config, args.set, args.laps, args.mode)
        out = Path(args.out) if args.out else _new_run_dir()
        how = "overwrite" if args.overwrite else "new"
        total = config.laps
    bar, write = None, print

    def before_laps(config, done):
        nonlocal bar, write
        what = f"resuming after lap {done} of" if how == "resume" else "AWE case,"
        print(f"flexilc: {what} {config.laps} laps, {config.mode} operation -> {out}")
        if not args.quiet and config.laps > done:  # else plain lines, tqdm not even imported
            from tqdm import tqdm

            bar = tqdm(total=config.laps - done, unit="lap", file=sys.stderr, leave=False)
            write = tqdm.write  # prints the line above the bar
        if args.as_program:
            # imports done and kernels loaded: what exists now lives until the process exits,
            # so the collector need not walk it again and again during the run (0.03 s of it)
            gc.freeze()

    def on_lap_done():
        if bar is not None:
            bar.update(1)

    outcome = run_to_folder(config, out, how=how, laps=total, on_line=lambda line: write(line),
                            on_lap_done=on_lap_done, before_laps=before_laps)
    if bar is not None:
        bar.close()
    result, summary = outcome.result, outcome.summary
    if result.interrupted:
        print(f"flexilc: interrupted after lap {outcome.laps_written}; the laps flown are in "
              f"{out} (go on with `flexilc run --resume {out}`)", file=sys.stderr)
    if not outcome.laps_written:
        if not result.interrupted:
            print(f"flexilc: stopped before completing a lap: {result.stopped_reason}",
                  file=sys.stderr)
        return 130 if result.interrupted else 2
    plot_run(out, workers=2 if args.as_program else 1)  # forking only as the program
    print(f"EAR {summary['ear_first']:.3f} -> {summary['ear_last']:.3f} "
          f"({summary['ear_gain_percent']:+.1f}%), lap time ratio last/first "
          f"{summary['lap_time_ratio_last_first']:.3f}, worst waypoint miss "
          f"{summary['worst_waypoint_miss_m']:.3f} m, all waypoints inside their boxes: "
          f"{summary['all_waypoints_inside']}, converged: {summary['converged']}")
    print(f"results and figures written to {out}")
    failed = summary.get("updates_failed", 0)
    if failed and result.error is None:  # the run went on (keep_feedforward, ds/dt <= 0)
        print(f"flexilc: warning: {failed} of {summary['laps']} updates failed (the next lap "
              f"flew the same reference; each reason is in laps.csv's update_error)",
              file=sys.stderr)
    if result.interrupted:
        return 130
    if result.error is not None:
        print(f"flexilc: stopped after lap {outcome.laps_written} of {outcome.config.laps}: "
              f"{result.stopped_reason}", file=sys.stderr)
        return 2
    return 0


def _cmd_plot(args) -> int:
    from .plots import plot_run

    for path in plot_run(args.dir):
        print(path)
    return 0


def _cmd_bench(args) -> int:
    from .bench import run_benchmarks
    from .outputs import prepare_out

    if args.out:  # checked before the benchmarks run (minutes); bench.csv is replaced
        prepare_out(args.out, "bench", replaceable=False)
    run_benchmarks(out=Path(args.out) if args.out else None, quick=args.quick)
    return 0


def _cmd_robustness(args) -> int:
    from .config import load_config
    from .outputs import prepare_out
    from .robustness import COLUMNS, check_table, ignored_keys, parse_scenarios, run_robustness

    # every argument checked before the folder is made and the header printed
    config = load_config(args.config, args.set)
    scenarios = parse_scenarios(args.scenarios) if args.scenarios is not None else None
    check_table(config, args.laps, args.seeds, scenarios, args.workers)
    prepare_out(args.out, "robustness", overwrite=args.overwrite)  # before the table's header
    for message in ignored_keys(args.config, args.set):  # a config file may hold them
        print(f"flexilc: warning: {message}", file=sys.stderr)
    print(f"flexilc: robustness table, {args.laps} laps x {args.seeds} seeds a scenario, "
          f"continuous operation -> {args.out}")
    # gain_vs_nominal is known once nominal ran; the reason, free text, goes last
    shown = [c for c in COLUMNS if c not in ("gain_vs_nominal", "stopped_reason")]
    print(" ".join(f"{c[:10]:>10}" for c in shown), "stopped_reason")

    def on_row(row):
        print(" ".join(f"{row[c]:>10.4g}" if isinstance(row[c], float) else f"{row[c]!s:>10}"
                       for c in shown), row["stopped_reason"])

    run_robustness(config, args.out, laps=args.laps, seeds=args.seeds,
                   scenarios=scenarios,
                   workers=args.workers, on_row=on_row, overwrite=args.overwrite)
    print(f"robustness.csv, robustness.json and robustness.png written to {args.out}")
    return 0


def _check_init(folder: Path) -> None:
    """``optimum --init``: a run folder (trajectories.csv) or an optimum folder
    (optimum_lap.csv); what is in the file is read, and checked, by the solve."""
    from .core import ConfigurationError

    if not ((folder / "trajectories.csv").is_file() or (folder / "optimum_lap.csv").is_file()):
        raise ConfigurationError(f"--init {folder}: no trajectories.csv there (not a run "
                                 f"folder of flexilc run) and no optimum_lap.csv (not an "
                                 f"optimum folder of flexilc optimum)")


def _cmd_optimum(args) -> int:
    from .cases.awe.optimal_model import MIN_INTERVALS
    from .config import load_config
    from .core import ConfigurationError
    from .optimum import best_lap, write_optimum
    from .outputs import prepare_out

    config = load_config(args.config, args.set, None, args.mode)
    # every argument checked before the folder is made and the header printed
    if args.intervals < MIN_INTERVALS:
        raise ConfigurationError(f"--intervals must be at least {MIN_INTERVALS}, got "
                                 f"{args.intervals}")
    if args.init is not None:
        _check_init(Path(args.init))
    prepare_out(args.out, "optimum", overwrite=args.overwrite)  # before the solves
    objective = config.params.objective
    print(f"flexilc: best lap, {config.mode} operation, objective {objective}, "
          f"N = {args.intervals} (and 2N) -> {args.out}")
    result = best_lap(config, config.mode, objective, args.intervals, init=args.init)
    write_optimum(args.out, result)
    inits = f"from lap 1: EAR {result.ear_from_nominal_init:.3f}"
    if result.ear_from_run_init is not None:
        inits += f", from {args.init}: EAR {result.ear_from_run_init:.3f}"
    print(f"EAR {result.ear:.3f} ({result.ipopt_status}, {result.iterations} iterations, "
          f"{result.solve_s:.1f} s), lap time {result.lap_time_s:.3f} s; at 2N: EAR "
          f"{result.ear_at_2n:.3f} ({result.ipopt_status_at_2n}); {inits}")
    replay = result.replay
    if "error" in replay:
        print(f"flexilc: warning: the replay in the closed loop lost the lap: "
              f"{replay['error']}", file=sys.stderr)
    else:
        print(f"replayed in the closed loop: EAR {replay['ear']:.3f}, lap time "
              f"{replay['lap_time_s']:.3f} s, boxes missed {replay['box_misses']} (by at most "
              f"{1000 * replay['worst_box_excess_m']:.1f} mm), max distance from the optimal "
              f"lap {replay['max_distance_from_optimal_m']:.3f} m")
    print(f"results and figure written to {args.out}")
    return 0 if result.solution.success else 2


def _cmd_compare(args) -> int:
    from .compare import compare_methods

    out = Path(args.out)
    rows = compare_methods(args.config, out, overrides=args.set, laps=args.laps,
                           modes=args.mode or ("discrete", "continuous"),
                           bound_grid=args.bound_grid, overwrite=args.overwrite,
                           on_line=print)
    print(f"compare.csv, compare.json and compare.png written to {out} ({len(rows)} runs "
          f"under {out / 'runs'})")
    return 0 if rows and all(r.stopped_reason == "completed" for r in rows) else 2


def _cmd_sweep(args) -> int:
    from .study.command import sweep_command

    return sweep_command(args.study, scheduler=args.scheduler, workers=args.workers,
                         out=args.out, quiet=args.quiet, bench=args.bench)


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``flexilc`` command.

    Parameters
    ----------
    argv : list of str, optional
        The command's arguments, e.g. ``["run", "--laps", "3"]``. None (as the ``flexilc``
        command and ``python -m flexilc`` call it) reads ``sys.argv`` and treats the call as
        the whole program: the process is taken to exit when it returns, so the garbage
        collector is frozen (:func:`gc.freeze`) after the imports and before returning.

    Returns
    -------
    int
        Exit status: 0 done, 2 a configuration error or a run stopped by an error (the laps
        flown are written), 130 interrupted (Ctrl-C; the laps flown are written).
    """
    parser = argparse.ArgumentParser(prog="flexilc", description=(
        "Flexible-time economic ILC: run the paper's airborne-wind-energy case, redraw its "
        "figures, or benchmark the update and the simulator."))
    sub = parser.add_subparsers(dest="command", required=True)
    run = sub.add_parser("run", help="run the AWE case end to end (results and figures)")
    run.add_argument("config", nargs="?", help="configuration TOML (every key optional)")
    run.add_argument("--laps", type=int, help="number of laps (default: the config's run.laps, 25)")
    run.add_argument("--out", help="output directory (default: a new folder under runs/)")
    run.add_argument("--mode", choices=("discrete", "continuous"), help="operation mode")
    run.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                     help="override one configuration key (repeatable)")
    run.add_argument("--quiet", action="store_true", help="no progress bar")
    run.add_argument("--resume", metavar="DIR",
                     help="go on with the stopped run in DIR (its config; --laps: new total)")
    run.add_argument("--overwrite", action="store_true",
                     help="replace the run already in --out")
    plot = sub.add_parser("plot", help="redraw the figures of a run directory")
    plot.add_argument("dir")
    bench = sub.add_parser("bench", help="time the ILC update and the simulator")
    bench.add_argument("--out", help="directory for bench.csv")
    bench.add_argument("--quick", action="store_true", help="fewer repeats (for tests)")
    optimum = sub.add_parser("optimum", help="the best lap (CasADi + IPOPT: the bound of "
                                             "the learning)")
    optimum.add_argument("config", nargs="?", help="configuration TOML (every key optional)")
    optimum.add_argument("--mode", choices=("discrete", "continuous"), help="operation mode")
    optimum.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                         help="override one configuration key (repeatable)")
    optimum.add_argument("--intervals", type=int, default=200,
                         help="intervals N of the lap (default 200, at least 8; also solved "
                              "at 2N)")
    optimum.add_argument("--init", metavar="DIR",
                         help="also start from the last learned lap of this run folder, or "
                              "from the best lap of this optimum folder (a continuation)")
    optimum.add_argument("--out", required=True, help="output directory")
    optimum.add_argument("--overwrite", action="store_true",
                         help="replace the best lap already in --out")
    compare = sub.add_parser("compare", help="every method in both modes against the "
                             "best-EAR bound (compare.csv, compare.png)")
    compare.add_argument("config", nargs="?", help="configuration TOML (every key optional)")
    compare.add_argument("--laps", type=int, help="laps of every run (default run.laps)")
    compare.add_argument("--out", required=True, help="output directory")
    compare.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                         help="override one configuration key for every run (repeatable)")
    compare.add_argument("--mode", action="append", choices=("discrete", "continuous"),
                         help="only this mode (repeatable; default both)")
    compare.add_argument("--bound-grid", type=int, metavar="N",
                         help="intervals of the bound's optimal-control grid (at least 8)")
    compare.add_argument("--overwrite", action="store_true",
                         help="replace the comparison already in --out")
    robust = sub.add_parser("robustness", help="scenario table: learning under disturbances")
    robust.add_argument("config", nargs="?", help="configuration TOML of the controller")
    robust.add_argument("--laps", type=int, default=100, help="laps a run (default 100)")
    robust.add_argument("--seeds", type=int, default=3, help="seeds a scenario (default 3)")
    robust.add_argument("--out", required=True, help="output directory")
    robust.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                        help="override one configuration key (repeatable)")
    robust.add_argument("--scenarios", help="comma-separated subset, e.g. 'noise, gusts' "
                        "(nominal always runs)")
    robust.add_argument("--workers", type=int, default=1, help="processes (default 1)")
    robust.add_argument("--overwrite", action="store_true",
                        help="replace the robustness table already in --out")
    sweep = sub.add_parser("sweep", help="run a study (grid / random cases) on Dask")
    sweep.add_argument("study", nargs="?", help="study TOML (docs/sweeps.md)")
    sweep.add_argument("--scheduler", metavar="ADDRESS",
                       help="run on this Dask scheduler's workers (default: a local cluster)")
    sweep.add_argument("--workers", type=int, metavar="N",
                       help="worker processes of the local cluster (default: one a core)")
    sweep.add_argument("--out", metavar="DIR", help="study folder (default: sweeps/<study>)")
    sweep.add_argument("--quiet", action="store_true", help="no progress bar")
    sweep.add_argument("--bench", action="store_true",
                       help="time cases in-process and on 1 and N local workers")
    args = parser.parse_args(argv)

    from .core import FlexILCError

    args.as_program = argv is None
    started = time.perf_counter()
    try:
        with warnings.catch_warnings():  # restored on return (main may be called in-process)
            warnings.showwarning = _show_warning
            code = {"run": _cmd_run, "plot": _cmd_plot, "bench": _cmd_bench,
                    "optimum": _cmd_optimum,
                    "compare": _cmd_compare,
                    "robustness": _cmd_robustness,
                    "sweep": _cmd_sweep}[args.command](args)
    except FlexILCError as error:
        print(f"flexilc: error: {error}", file=sys.stderr)
        code = 2
    except KeyboardInterrupt:  # outside the laps (which keep what was flown)
        print("flexilc: interrupted", file=sys.stderr)
        code = 130
    else:
        if args.command in ("run", "compare"):
            print(f"done in {time.perf_counter() - started:.2f} s")
    if args.as_program:
        # the interpreter exits next: its final collection would walk the ~180,000 objects
        # numba, matplotlib and the run leave (0.2 s of a 1.7 s run) only to free memory the
        # exit frees anyway. Frozen, they are skipped; atexit handlers still run.
        gc.freeze()
    return code


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
