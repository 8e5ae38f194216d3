"""``flexilc sweep --bench``: cases per second on 1 and N workers, and the cost of Dask per case.

The same cases run three ways, each into fresh folders: one after the other in this
process (:func:`~flexilc.study.execute.run_case`, what a worker runs), then on a
:class:`distributed.LocalCluster` of 1 and of N single-threaded worker processes. For the
clusters, starting them and loading the kernels on their workers are timed apart from the
cases (a fixed cost per study, not per case), and numba is watched on the workers: a
compile there means a case did not find the kernels in the disk cache.

Reported: cases per second, the overhead per case of 1 worker against the same cases in
this process (``(cluster time per case - in-process time per case) / in-process``), and
the speed-up of N workers over 1. Written to ``OUT/bench_sweep.csv``.
"""

from __future__ import annotations

import csv
import os
import platform
import shutil
import time
from pathlib import Path

from .spec import Study, study_from_dict

__all__ = ["benchmark_sweep", "default_bench_study", "BENCH_SWEEP_COLUMNS"]

BENCH_SWEEP_COLUMNS = ("name", "workers", "cases", "laps", "start_s", "warm_s", "cases_s",
                       "cases_per_s", "per_case_s", "overhead_pct", "speedup", "compiles")
_COMPILES: list[int] = []  # on a worker: compiles seen since _watch_compiles


def default_bench_study() -> Study:
    """24 cases of 25 laps with the defaults otherwise (N = 200), no figures.

    Returns
    -------
    Study
        A grid of ilc.du_lim_deg (4 values) x plant.polar_a (3) x seeds 0, 1.
    """
    return study_from_dict({"laps": 25, "seeds": [0, 1],
                            "grid": {"ilc.du_lim_deg": [0.5, 1.0, 1.5, 2.0],
                                     "plant.polar_a": [0.4, 0.5, 0.6]}},
                           source="the built-in benchmark study")


def _watch_compiles() -> int:
    """On a worker: count numba compiles (not cache loads) from now on."""
    from numba.core import event

    class Counter(event.Listener):
        def on_start(self, data):
            pass

        def on_end(self, data):
            _COMPILES[0] += 1

    if not _COMPILES:
        _COMPILES.append(0)
        event.register("numba:compile", Counter())
    _COMPILES[0] = 0
    return os.getpid()


def _compiles() -> int:
    return _COMPILES[0] if _COMPILES else -1


def _warm_worker(config) -> bool:
    from .execute import warm_kernels

    warm_kernels(config)
    return True


def benchmark_sweep(study: Study, out: str | Path, *, workers: int = 2,
                    echo=print) -> list[dict]:
    """Time the study's cases in-process and on local clusters of 1 and ``workers``.

    Parameters
    ----------
    study : Study
        The cases to time (:func:`default_bench_study` by default on the command line).
    out : str or Path
        Folder for the runs (replaced) and ``bench_sweep.csv``.
    workers : int
        The larger cluster (at least 2).
    echo : callable
        Called with each line of the report.

    Returns
    -------
    list of dict
        The rows of ``bench_sweep.csv`` (:data:`BENCH_SWEEP_COLUMNS`).
    """
    import logging

    from distributed import Client, LocalCluster

    from .execute import _execute, run_case, warm_kernels

    out = Path(out)
    cases, laps = list(study.cases), study.cases[0].config.laps
    warm_kernels(cases[0].config)
    folder = out / "in-process"
    shutil.rmtree(folder, ignore_errors=True)
    folder.mkdir(parents=True)
    started = time.perf_counter()
    for case in cases:
        run_case(case.config, str(folder / case.case_id))
    in_process = time.perf_counter() - started
    per_case = in_process / len(cases)
    rows = [{"name": "in_process", "workers": 0, "cases": len(cases), "laps": laps,
             "start_s": 0.0, "warm_s": 0.0, "cases_s": in_process,
             "cases_per_s": len(cases) / in_process, "per_case_s": per_case,
             "overhead_pct": 0.0, "speedup": float("nan"), "compiles": 0}]
    for n in sorted({1, max(workers, 2)}):
        folder = out / f"workers-{n}"
        shutil.rmtree(folder, ignore_errors=True)
        (folder / "cases").mkdir(parents=True)
        t0 = time.perf_counter()
        with LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                          dashboard_address="127.0.0.1:0",
                          silence_logs=logging.ERROR) as cluster, Client(cluster) as client:
            t1 = time.perf_counter()
            client.run(_warm_worker, cases[0].config)
            client.run(_watch_compiles)
            t2 = time.perf_counter()
            _execute(client, cases, folder / "cases", False, {}, progress=False)
            t3 = time.perf_counter()
            compiles = sum(client.run(_compiles).values())
        seconds = t3 - t2
        rows.append({"name": f"local_cluster_{n}", "workers": n, "cases": len(cases),
                     "laps": laps, "start_s": t1 - t0, "warm_s": t2 - t1, "cases_s": seconds,
                     "cases_per_s": len(cases) / seconds, "per_case_s": seconds / len(cases),
                     "overhead_pct": 100.0 * (seconds / len(cases) * n - per_case) / per_case
                     if n == 1 else float("nan"),
                     "speedup": float("nan"), "compiles": compiles})
    one = next(r for r in rows if r["workers"] == 1)
    for row in rows:
        if row["workers"] > 1:
            row["speedup"] = row["cases_per_s"] / one["cases_per_s"]
    load = os.getloadavg() if hasattr(os, "getloadavg") else (float("nan"),) * 3
    echo(f"machine: {platform.system()} {platform.machine()}, {os.cpu_count()} cores, load "
         f"average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f} (after the benchmark)")
    echo(f"{len(cases)} cases of {laps} laps, no figures ({study.source})")
    echo(f"{'run':<18}{'start s':>9}{'warm s':>8}{'cases s':>9}{'cases/s':>9}"
         f"{'s/case':>8}{'overhead':>10}{'speed-up':>10}{'compiles':>10}")
    for r in rows:
        overhead = f"{r['overhead_pct']:+.1f}%" if r["overhead_pct"] == r["overhead_pct"] else ""
        speedup = f"{r['speedup']:.2f}x" if r["speedup"] == r["speedup"] else ""
        echo(f"{r['name']:<18}{r['start_s']:9.2f}{r['warm_s']:8.2f}{r['cases_s']:9.2f}"
             f"{r['cases_per_s']:9.2f}{r['per_case_s']:8.3f}{overhead:>10}{speedup:>10}"
             f"{r['compiles']:>10}")
    with open(out / "bench_sweep.csv", "w", newline="") as handle:
        writer = csv.writer(handle, lineterminator="\n")
        writer.writerow(BENCH_SWEEP_COLUMNS)
        writer.writerows([r[c] for c in BENCH_SWEEP_COLUMNS] for r in rows)
    echo(f"written {out / 'bench_sweep.csv'}")
    return rows
