"""``flexilc bench``: time the ILC update (by part, O(N) versus full G), the simulator and the
default run, and write ``bench.csv`` (name, n_steps, median_ms, min_ms, max_ms, repeats)."""

from __future__ import annotations

import csv
import os
import platform
import subprocess
import sys
import tempfile
import time
import tracemalloc
from pathlib import Path

import numpy as np

from .cases.awe import AWEParameters, build_awe_case
from .core import ILCSettings, run_laps

__all__ = ["run_benchmarks", "learning_sequence", "BENCH_COLUMNS"]

BENCH_COLUMNS = ("name", "n_steps", "median_ms", "min_ms", "max_ms", "repeats")
PARTS = ("reparameterize", "linearize", "discretize", "lp_build", "lp_solve", "next_reference")


def _stats(name: str, n_steps: int, samples: list[float]) -> dict:
    a = np.asarray(samples)
    return {"name": name, "n_steps": n_steps, "median_ms": float(np.median(a)),
            "min_ms": float(a.min()), "max_ms": float(a.max()), "repeats": len(a)}


def learning_sequence(n_steps: int, method: str, n_laps: int = 8):
    """An updater and ``n_laps`` consecutive (lap, reference) pairs of a learning run.

    Timing updates on different laps, in the order they were flown, gives the LP the
    pivots it needs in operation (re-solving one lap would restart HiGHS at its optimum).
    """
    params = AWEParameters(ds=1.0 / n_steps)
    case = build_awe_case(params, settings=ILCSettings(ds=params.ds, lp_method=method))
    ref, x0 = case.initial_reference, case.initial_state
    sequence = []
    for _ in range(n_laps):
        lap = case.simulator.simulate_lap(x0, ref)
        sequence.append((lap, ref))
        ref = case.ilc.update(lap, ref, x0).reference
    return case, sequence


def _update_rows(n_steps: int, method: str, repeats: int) -> list[dict]:
    case, sequence = learning_sequence(n_steps, method)
    ilc, x0 = case.ilc, case.initial_state
    totals, parts = [], {p: [] for p in PARTS}
    for i in range(repeats):
        lap, ref = sequence[i % len(sequence)]
        t0 = time.perf_counter()
        result = ilc.update(lap, ref, x0)
        totals.append((time.perf_counter() - t0) * 1e3)
        for p in PARTS:
            parts[p].append(result.timings_ms[p])
    name = "update" if method == "adjoint" else "update_full_g"
    rows = [_stats(name, n_steps, totals)]
    if method == "adjoint":
        rows += [_stats(f"update.{p}", n_steps, parts[p]) for p in PARTS]
    return rows


def _in_run_rows(n_laps: int = 25) -> list[dict]:
    """The updates of a default run in operation: each right after its lap was simulated
    (colder caches than back-to-back updates), laps 2..n (lap 1 builds the HiGHS model)."""
    case = build_awe_case()
    result = run_laps(case.simulator, case.ilc, case.initial_reference, case.initial_state,
                      n_laps, "discrete")
    times = [lap.update.total_ms for lap in result.laps[1:] if lap.update is not None]
    return [_stats("update_in_run", case.ilc.settings.n_steps, times)]


def _peak_memory_mb(n_steps: int, method: str) -> float:
    params = AWEParameters(ds=1.0 / n_steps)
    case = build_awe_case(params, settings=ILCSettings(ds=params.ds, lp_method=method))
    lap = case.simulator.simulate_lap(case.initial_state, case.initial_reference)
    case.ilc.update(lap, case.initial_reference, case.initial_state)
    tracemalloc.start()
    case.ilc.update(lap, case.initial_reference, case.initial_state)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    return peak / 2**20


def _lap_row(name: str, sim, x0, ref, repeats: int) -> tuple[dict, object]:
    """Median (and spread) of ``repeats`` laps after one untimed lap, with the real-time
    factor; and that lap."""
    lap = sim.simulate_lap(x0, ref)
    samples = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        sim.simulate_lap(x0, ref)
        samples.append((time.perf_counter() - t0) * 1e3)
    row = _stats(name, len(lap.time) - 1, samples)
    row["real_time_factor"] = lap.lap_time * 1e3 / row["median_ms"]
    return row, lap


def _simulate_rows(repeats: int) -> list[dict]:
    case = build_awe_case()
    x0, ref = case.initial_state, case.initial_reference
    compiled_row, lap = _lap_row("simulate_lap", case.simulator, x0, ref, repeats)
    python_sim = build_awe_case(compiled=False).simulator
    t0 = time.perf_counter()
    python_sim.simulate_lap(x0, ref)
    python_ms = (time.perf_counter() - t0) * 1e3
    return [compiled_row, _stats("simulate_lap_python", len(lap.time) - 1, [python_ms])]


def _unicycle_rows(repeats: int) -> list[dict]:
    """The unicycle example's lap on the compiled loop (its plant and feedback are kernels).

    The example lives in the repository's ``examples/``, not in the installed package: the
    row is left out (with a note) when it cannot be imported.
    """
    root = Path(__file__).resolve().parents[2]
    if (root / "examples" / "unicycle").is_dir() and str(root) not in sys.path:
        sys.path.insert(0, str(root))
    try:
        from examples.unicycle.main import build
    except ImportError:
        print("bench: examples/unicycle not found (not a repository checkout): no unicycle row")
        return []
    setup = build()
    return [_lap_row("simulate_lap_unicycle", setup.simulator, setup.initial_state,
                     setup.initial_reference, repeats)[0]]


def _default_run_rows(repeats: int) -> list[dict]:
    samples = []
    for _ in range(repeats):
        with tempfile.TemporaryDirectory() as out:
            t0 = time.perf_counter()
            subprocess.run([sys.executable, "-m", "flexilc", "run", "--quiet", "--out", out],
                           check=True, capture_output=True)
            samples.append((time.perf_counter() - t0) * 1e3)
    return [_stats("default_run", 200, samples)]


def run_benchmarks(out: Path | None = None, quick: bool = False) -> list[dict]:
    """Run all benchmarks, print the table, and write ``out/bench.csv`` if ``out`` is given."""
    repeats = 5 if quick else 50
    sizes = (200, 400) if quick else (200, 400, 800, 1600)
    rows: list[dict] = []
    for n in sizes:
        rows += _update_rows(n, "adjoint", repeats)
        rows += _update_rows(n, "full", max(3, repeats // 5))
    rows += _in_run_rows(5 if quick else 25)
    rows += _simulate_rows(3 if quick else 20)
    rows += _unicycle_rows(3 if quick else 20)
    rows += _default_run_rows(1 if quick else 3)
    memory = {n: (_peak_memory_mb(n, "adjoint"), _peak_memory_mb(n, "full")) for n in sizes}

    cpu = platform.processor() or platform.machine()
    print(f"machine: {platform.system()} {platform.machine()} {cpu}, {os.cpu_count()} cores, "
          f"Python {platform.python_version()}, numpy {np.__version__}")
    print(f"{'name':<28}{'N':>6}{'median ms':>12}{'min ms':>10}{'max ms':>10}{'repeats':>9}")
    for r in rows:
        print(f"{r['name']:<28}{r['n_steps']:>6}{r['median_ms']:>12.3f}{r['min_ms']:>10.3f}"
              f"{r['max_ms']:>10.3f}{r['repeats']:>9}")
    by = {(r["name"], r["n_steps"]): r["median_ms"] for r in rows}
    print("\nO(N) update versus full G, and growth from N=200:")
    for n in sizes:
        print(f"  N={n:<5} full-G / O(N) = {by[('update_full_g', n)] / by[('update', n)]:6.2f}   "
              f"O(N) update vs N=200: {by[('update', n)] / by[('update', sizes[0])]:5.2f}x   "
              f"peak memory O(N) {memory[n][0]:.2f} MB, full G {memory[n][1]:.2f} MB")
    in_run = next(r for r in rows if r["name"] == "update_in_run")
    print(f"update in a run (each right after its simulated lap, laps 2-{in_run['repeats'] + 1}): "
          f"median {in_run['median_ms']:.3f} ms, max {in_run['max_ms']:.3f} ms")
    sim = next(r for r in rows if r["name"] == "simulate_lap")
    print(f"simulate_lap: {sim['median_ms']:.2f} ms a lap, {sim['real_time_factor']:.0f} x real "
          f"time; default 25-lap run (process start to last figure) "
          f"{by[('default_run', 200)] / 1e3:.2f} s")
    for r in rows:
        if r["name"] == "simulate_lap_unicycle":
            print(f"simulate_lap_unicycle: {r['median_ms']:.2f} ms a lap, "
                  f"{r['real_time_factor']:.0f} x real time")
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        with open(out / "bench.csv", "w", newline="") as handle:
            writer = csv.writer(handle, lineterminator="\n")
            writer.writerow(BENCH_COLUMNS)
            for r in rows:
                writer.writerow([r[c] for c in BENCH_COLUMNS])
            for n in sizes:
                for label, value in zip(("peak_memory_update_mb", "peak_memory_update_full_g_mb"),
                                        memory[n], strict=True):
                    writer.writerow([label, n, value, value, value, 1])
        print(f"written {out / 'bench.csv'}")
    return rows


