"""``flexilc sweep --bench``: cases per second on 1 and N workers, and the cost of Dask per case.

The same cases run three ways, each into fresh folders: one after the other in this
process (:func:`~flexilc.study.execute.run_case`, what a worker runs), then on the local
cluster of ``flexilc sweep`` (:func:`~flexilc.study.execute.start_local_cluster`) with 1 and
with N single-threaded worker processes. For the
clusters, starting them and loading the kernels on their workers are timed apart from the
cases (a fixed cost per study, not per case), and numba is watched on the workers: a
compile there means a case did not find the kernels in the disk cache.

Reported: cases per second, the overhead per case of 1 worker against the same cases in
this process (``(cluster time per case - in-process time per case) / in-process``), and
the speed-up of N workers over 1. Written to ``OUT/bench_sweep.csv``.
"""

from __future__ import annotations

import csv
import math
import os
import platform
import shutil
import statistics
import time
from pathlib import Path

from .spec import Study, study_from_dict

__all__ = ["benchmark_sweep", "default_bench_study", "BENCH_SWEEP_COLUMNS"]

BENCH_SWEEP_COLUMNS = ("name", "workers", "cases", "laps", "start_s", "warm_s", "cases_s",
                       "cases_s_median", "cases_per_s", "per_case_s", "overhead_pct",
                       "cpu_s_per_case", "cpu_overhead_pct", "speedup", "compiles")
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


def _cpu_s() -> float:
    """CPU seconds of this process so far (every thread)."""
    return time.process_time()


def benchmark_sweep(study: Study, out: str | Path, *, workers: int = 2, repeats: int = 3,
                    echo=print) -> list[dict]:
    """Time the study's cases in-process and on local clusters of 1 and ``workers``.

    Each way runs the whole study ``repeats`` times, round by round (in-process, then a new
    cluster of 1 worker, then one of ``workers``, then again), into fresh folders; the best
    time is reported (the machine may be shared: the best is the least disturbed) with the
    median beside it. CPU seconds are counted too (this process, which holds the local cluster's
    scheduler and nannies, plus every worker process): unlike wall time they hardly change
    with what else the machine runs.

    Parameters
    ----------
    study : Study
        The cases to time (:func:`default_bench_study` by default on the command line).
    out : str or Path
        Folder for the runs (replaced) and ``bench_sweep.csv``.
    workers : int
        The larger cluster (at least 2).
    repeats : int
        Runs of the study per way.
    echo : callable
        Called with each line of the report.

    Returns
    -------
    list of dict
        The rows of ``bench_sweep.csv`` (:data:`BENCH_SWEEP_COLUMNS`).
    """
    from distributed import Client

    from .execute import _execute, run_case, start_local_cluster, warm_kernels

    out = Path(out)
    cases, laps = list(study.cases), study.cases[0].config.laps
    k = len(cases)

    def fresh(name: str) -> Path:
        folder = out / name
        shutil.rmtree(folder, ignore_errors=True)
        (folder / "cases").mkdir(parents=True)
        return folder / "cases"

    warm_kernels(cases[0].config)
    sizes = sorted({1, max(workers, 2)})
    names = ["in_process"] + [f"local_cluster_{n}" for n in sizes]
    walls = {name: [] for name in names}
    cpus = {name: [] for name in names}
    starts = {name: [] for name in names}
    warms = {name: [] for name in names}
    compiles = dict.fromkeys(names, 0)
    # round by round, each way once a round: a load that comes and goes on a shared machine
    # falls on every way alike
    for r in range(repeats):
        folder = fresh(f"in-process-{r}")
        wall0, cpu0 = time.perf_counter(), _cpu_s()
        for case in cases:
            run_case(case.config, str(folder / case.case_id))
        walls["in_process"].append(time.perf_counter() - wall0)
        cpus["in_process"].append(_cpu_s() - cpu0)
        for n, name in zip(sizes, names[1:], strict=True):
            t0 = time.perf_counter()
            with start_local_cluster(n) as cluster, Client(cluster) as client:
                t1 = time.perf_counter()
                client.run(_warm_worker, cases[0].config)
                client.run(_watch_compiles)
                t2 = time.perf_counter()
                folder = fresh(f"workers-{n}-{r}")
                worker_cpu0, cpu0 = sum(client.run(_cpu_s).values()), _cpu_s()
                wall0 = time.perf_counter()
                _execute(client, cases, folder, False, {}, progress=False)
                walls[name].append(time.perf_counter() - wall0)
                cpus[name].append(sum(client.run(_cpu_s).values()) - worker_cpu0
                                  + _cpu_s() - cpu0)
                compiles[name] += sum(client.run(_compiles).values())
            starts[name].append(t1 - t0)
            warms[name].append(t2 - t1)
    rows = [_row(name, n, k, laps, min(starts[name], default=0.0),
                 min(warms[name], default=0.0), walls[name], min(cpus[name]), compiles[name])
            for n, name in zip([0, *sizes], names, strict=True)]
    inproc, one = rows[0], rows[1]
    for row in rows[1:]:
        row["cpu_overhead_pct"] = 100.0 * (row["cpu_s_per_case"] / inproc["cpu_s_per_case"]
                                           - 1.0)
        row["speedup"] = row["cases_per_s"] / one["cases_per_s"]
    one["overhead_pct"] = 100.0 * (one["per_case_s"] / inproc["per_case_s"] - 1.0)
    load = os.getloadavg() if hasattr(os, "getloadavg") else (float("nan"),) * 3
    echo(f"machine: {platform.system()} {platform.machine()}, {os.cpu_count()} cores, load "
         f"average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f} (1, 5, 15 min, at the end)")
    echo(f"{k} cases of {laps} laps, no figures ({study.source}); best of {repeats} runs "
         f"(median in brackets)")
    echo(f"{'run':<17}{'start s':>8}{'warm s':>7}{'cases s':>16}{'cases/s':>8}{'s/case':>7}"
         f"{'overhead':>9}{'CPU s/case':>11}{'CPU ovh':>8}{'speed-up':>9}{'compiles':>9}")

    def cell(value, form, unit):
        return "" if value != value else format(value, form) + unit  # NaN: not applicable

    for r in rows:
        echo(f"{r['name']:<17}{r['start_s']:8.2f}{r['warm_s']:7.2f}"
             f"{r['cases_s']:9.2f} ({r['cases_s_median']:5.2f}){r['cases_per_s']:8.2f}"
             f"{r['per_case_s']:7.3f}{cell(r['overhead_pct'], '+.1f', '%'):>9}"
             f"{r['cpu_s_per_case']:11.3f}{cell(r['cpu_overhead_pct'], '+.1f', '%'):>8}"
             f"{cell(r['speedup'], '.2f', 'x'):>9}{r['compiles']:>9}")
    with open(out / "bench_sweep.csv", "w", newline="") as handle:
        writer = csv.writer(handle, lineterminator="\n")
        writer.writerow(BENCH_SWEEP_COLUMNS)
        writer.writerows([r[c] for c in BENCH_SWEEP_COLUMNS] for r in rows)
    echo(f"written {out / 'bench_sweep.csv'}")
    return rows


def _row(name: str, workers: int, cases: int, laps: int, start_s: float, warm_s: float,
         walls: list[float], cpu_s: float, compiles: int) -> dict:
    best = min(walls)
    return {"name": name, "workers": workers, "cases": cases, "laps": laps,
            "start_s": start_s, "warm_s": warm_s, "cases_s": best,
            "cases_s_median": statistics.median(walls), "cases_per_s": cases / best,
            "per_case_s": best / cases, "overhead_pct": math.nan, "cpu_s_per_case": cpu_s / cases,
            "cpu_overhead_pct": math.nan, "speedup": math.nan, "compiles": compiles}
