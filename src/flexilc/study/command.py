"""``flexilc sweep``: the command around :func:`~flexilc.study.run_study` and the benchmark."""

from __future__ import annotations

from pathlib import Path

from ..core import ConfigurationError

__all__ = ["sweep_command"]


def sweep_command(study_file: str | None, *, scheduler: str | None = None,
                  workers: int | None = None, out: str | None = None, quiet: bool = False,
                  bench: bool = False) -> int:
    """Run ``flexilc sweep`` (or ``flexilc sweep --bench``) and print its report.

    Parameters
    ----------
    study_file : str or None
        The study TOML (optional with ``bench``: a built-in study is timed).
    scheduler : str, optional
        ``--scheduler``: the address of a Dask scheduler.
    workers : int, optional
        ``--workers``: worker processes of the local cluster (with ``bench``: the largest
        cluster timed, default 2).
    out : str, optional
        ``--out``: the study folder (default ``sweeps/<study file name>``).
    quiet : bool
        No progress bar.
    bench : bool
        Time the study in-process and on local clusters instead (see
        :func:`~flexilc.study.bench.benchmark_sweep`).

    Returns
    -------
    int
        0 every case completed, 2 a case failed (the others ran), 130 interrupted.
    """
    from .execute import require_dask
    from .spec import load_study

    require_dask()  # before anything else: say how to install it
    if bench:
        from .bench import benchmark_sweep, default_bench_study

        if scheduler is not None:
            raise ConfigurationError("--bench times local clusters: give no --scheduler")
        study = load_study(study_file) if study_file else default_bench_study()
        benchmark_sweep(study, Path(out) if out else Path("sweeps") / "bench",
                        workers=workers or 2)
        return 0
    if study_file is None:
        raise ConfigurationError("flexilc sweep needs a study file: flexilc sweep STUDY.toml "
                                 "(see docs/sweeps.md)")
    from .execute import run_study

    study = load_study(study_file)
    folder = Path(out) if out else Path("sweeps") / Path(study_file).stem
    outcome = run_study(study, folder, scheduler=scheduler, workers=workers,
                        progress=not quiet)
    failures = [row for row in outcome.rows if row["stopped_reason"] != "completed"]
    for row in failures[:5]:
        print(f"flexilc: case {row['case_id']} failed: {row['stopped_reason']}")
    if len(failures) > 5:
        print(f"flexilc: ... and {len(failures) - 5} more (stopped_reason in results.csv)")
    print(f"{len(outcome.rows)} of {len(study.cases)} cases in the table: {outcome.ran} run now, "
          f"{outcome.skipped} skipped (finished before), {outcome.failed} failed")
    print(f"results.csv, results.parquet and response.png written to {folder}")
    if outcome.interrupted:
        print("flexilc: interrupted; run the same command again to go on (the finished "
              "cases are kept)")
        return 130
    return 2 if outcome.failed else 0
