"""``flexilc sweep``: studies validated before they run, run on Dask as users run them.

The cases are tiny (3 laps at ds = 0.01, N = 100: ~35 ms each) except where a worker must be
killed in the middle of one (25 laps, ~0.25 s). The clusters are real: a LocalCluster of two
worker processes, and a scheduler and two workers started with Dask's own ``dask`` command.
Numbers are compared exactly (same code, same inputs: bit-identical), except the columns that
are timings (``wall_s``, laps.csv's ``update_ms``) or name a process (``worker``).
"""

from __future__ import annotations

import csv
import hashlib
import json
import logging
import multiprocessing
import os
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

import flexilc
import flexilc.plots
from flexilc.cli import main
from flexilc.config import load_config
from flexilc.core import ConfigurationError

distributed = pytest.importorskip("distributed")
pq = pytest.importorskip("pyarrow.parquet")

from flexilc.study import (  # noqa: E402
    RESULT_COLUMNS,
    load_study,
    plot_response,
    response_series,
    run_study,
    study_from_dict,
)

SRC = Path(flexilc.__file__).resolve().parents[1]
DASK = Path(sys.executable).parent / "dask"
GRID_STUDY = """base = "base.toml"
laps = 3
seeds = [0, 1]

[grid]
"ilc.du_lim_deg" = [0.5, 1.0]
"plant.polar_a" = [0.3, 0.5]
"""
COLUMNS = ["case_id", "ilc.du_lim_deg", "plant.polar_a", "seed", "laps", "ear_first",
           "ear_last", "ear_gain_pct", "lap_time_ratio", "all_waypoints_inside",
           "max_prediction_error_m", "stopped_reason", "wall_s", "worker"]


def write_study(folder: Path, text: str = GRID_STUDY, base: str = "[ilc]\nds = 0.01\n") -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "base.toml").write_text(base)
    (folder / "study.toml").write_text(text)
    return folder / "study.toml"


def table(path: Path, drop=("wall_s", "worker")) -> list[dict]:
    with open(path, newline="") as handle:
        return [{k: v for k, v in row.items() if k not in drop}
                for row in csv.DictReader(handle)]


def quiet(*_):
    pass


@pytest.fixture(scope="module")
def local_client():
    cluster = distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                       dashboard_address="127.0.0.1:0",
                                       silence_logs=logging.ERROR)
    client = distributed.Client(cluster)
    yield client
    client.close()
    cluster.close()


@pytest.fixture(scope="module")
def dask_cluster(tmp_path_factory):
    """A scheduler and two workers, each a `dask` command of its own, on this machine."""
    if not DASK.exists():
        pytest.skip("no dask command beside this Python")
    folder = tmp_path_factory.mktemp("dask")
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(
        [str(SRC)] + [p for p in os.environ.get("PYTHONPATH", "").split(os.pathsep) if p])}
    log = open(folder / "dask.log", "w")
    processes, address = [], None

    def start(*args):
        processes.append(subprocess.Popen([str(DASK), *args], env=env, stdout=log,
                                          stderr=subprocess.STDOUT, cwd=folder))

    try:
        start("scheduler", "--no-dashboard", "--host", "127.0.0.1", "--port", "0",
              "--scheduler-file", str(folder / "scheduler.json"))
        deadline = time.monotonic() + 60
        while not (folder / "scheduler.json").exists():
            assert time.monotonic() < deadline, (folder / "dask.log").read_text()
            time.sleep(0.1)
        time.sleep(0.2)  # written, then closed
        address = json.loads((folder / "scheduler.json").read_text())["address"]
        for i in range(2):
            start("worker", address, "--nworkers", "1", "--nthreads", "1", "--no-dashboard",
                  "--name", f"w{i}", "--local-directory", str(folder / f"w{i}"))
        with distributed.Client(address, timeout=30) as client:
            client.wait_for_workers(2, timeout=60)
        yield address
    finally:
        if address is not None:  # the scheduler closes its workers (faster than a signal to each)
            try:
                with distributed.Client(address, timeout=5) as client:
                    client.shutdown()
            except Exception:
                pass
        for process in processes:
            try:
                process.wait(timeout=10)
            except subprocess.TimeoutExpired:
                process.terminate()
        for process in processes:
            try:
                process.wait(timeout=20)
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait()
        log.close()


# -- the study file: every key checked before any case runs ------------------------------


@pytest.mark.parametrize("text, named", [
    ("lap = 3\n", "unknown study key 'lap'"),
    ("[grid]\n\"ilc.du_lim = [1.0]\n", "not valid TOML"),
    ("[grid]\n\"ilc.du_limit_deg\" = [1.0]\n", "ilc.du_limit_deg"),
    ("[grid]\n\"kite.width_m\" = [1.0]\n", "kite.width_m"),
    ("[grid]\n\"ilc.du_lim_deg\" = [1.0, -1.0]\n", r"\[grid\] ilc.du_lim_deg = -1.0"),
    ("[grid]\n\"ilc.du_lim_deg\" = 1.0\n", "must be a non-empty list"),
    ("[grid]\n\"ilc.du_lim_deg\" = [1.0, 1]\n", "lists 1.0 twice"),
    ("[random]\nn = 4\n\"plant.wind_mps\" = [6.0, 2.0]\n", r"lo > hi"),
    ("[random]\nn = 4\n\"plant.wind_mps\" = [2.0, 'six']\n", "range \\[lo, hi\\] of two numbers"),
    ("[random]\nn = 4\n\"plant.wind_mps\" = [2.0]\n", "range \\[lo, hi\\] of two numbers"),
    ("[random]\nn = 4\n\"plant.polar_a\" = [0.5, 1.5]\n", r"plant.polar_a = \[0.5, 1.5\]"),
    ("[random]\nn = 4\n\"ilc.waypoints\" = [0.5, 1.0]\n", "only number-valued keys"),
    ("[random]\n\"plant.wind_mps\" = [2.0, 6.0]\n", "n \\(the number of samples\\)"),
    ("[random]\nn = 3\nsead = 1\n", "unknown \\[random\\] key 'sead'"),
    ("seeds = [0, 0]\n", "seeds lists a seed twice"),
    ("seeds = [-1]\n", "non-negative"),
    ("seeds = [1]\n[grid]\n\"disturbance.seed\" = [1, 2]\n", "disturbance.seed is swept"),
    ("laps = 0\n", "laps must be a positive integer"),
    ("mode = 'sideways'\n", "mode must be one of"),
    ("figures = 'yes'\n", "figures must be true or false"),
    ("base = 'missing.toml'\n", "cannot read configuration"),
    ("[grid]\n\"ilc.du_lim_deg\" = [1.0]\n[random]\nn = 2\n\"ilc.du_lim_deg\" = [1.0, 2.0]\n",
     "in \\[grid\\] and in \\[random\\]"),
    ("[grid]\n\"ilc.tol_x_m\" = [0.25, 0.005]\n", "ilc.tol_x_m"),
])
def test_a_bad_study_is_named_before_anything_runs(tmp_path, capsys, text, named):
    study = write_study(tmp_path / "s", text)
    out = tmp_path / "out"
    assert main(["sweep", str(study), "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "flexilc: error:" in err
    assert re.search(named, err), err
    assert not out.exists()


def test_unquoted_dotted_keys_are_the_same_grid(tmp_path):
    quoted = load_study(write_study(tmp_path / "a"))
    unquoted = load_study(write_study(tmp_path / "b", GRID_STUDY.replace('"', "").replace(
        "base = base.toml", 'base = "base.toml"')))
    assert [c.case_id for c in quoted.cases] == [c.case_id for c in unquoted.cases]


def test_cases_are_the_grid_times_the_seeds_with_stable_ids(tmp_path):
    study = load_study(write_study(tmp_path))
    assert len(study.cases) == 8 and study.swept_keys == ("ilc.du_lim_deg", "plant.polar_a")
    expected = [(du, a, seed) for du in (0.5, 1.0) for a in (0.3, 0.5) for seed in (0, 1)]
    got = [(c.config.params.du_lim_deg, c.config.params.polar_a, c.config.seed)
           for c in study.cases]
    assert got == expected
    for case in study.cases:
        assert case.config.laps == 3 and case.config.ilc.ds == 0.01
        assert case.values == {"ilc.du_lim_deg": case.config.params.du_lim_deg,
                               "plant.polar_a": case.config.params.polar_a}
        # the id: 12 hex digits of the SHA-256 of the resolved configuration
        assert case.case_id == hashlib.sha256(case.config.to_toml().encode()).hexdigest()[:12]
        # the same case as `flexilc run --set ...` configures it
        assert case.config == load_config(tmp_path / "base.toml", list(case.overrides), laps=3)
    # the same case in another study (the value from the base file, not the grid) has the
    # same id: it would use the same folder
    (tmp_path / "base2.toml").write_text("[ilc]\nds = 0.01\ndu_lim_deg = 1.0\n")
    other = study_from_dict({"base": "base2.toml", "laps": 3, "seeds": [1],
                             "grid": {"plant.polar_a": [0.5, 0.9]}}, base_dir=tmp_path)
    same = next(c for c in study.cases if c.values == {"ilc.du_lim_deg": 1.0,
                                                       "plant.polar_a": 0.5} and c.seed == 1)
    assert other.cases[0].case_id == same.case_id
    assert other.cases[1].case_id not in {c.case_id for c in study.cases}


def test_random_samples_are_uniform_seeded_and_shared_by_the_grid(tmp_path):
    def build(seed):
        return study_from_dict({"laps": 2, "grid": {"ilc.du_lim_deg": [1.0, 2.0]},
                                "random": {"n": 200, "seed": seed,
                                           "plant.wind_mps": [2.0, 6.0],
                                           "plant.polar_a": [0.3, 0.4]}})

    study = build(1)
    assert len(study.cases) == 400
    wind = np.array([c.config.params.wind_mps for c in study.cases[:200]])
    polar = np.array([c.config.params.polar_a for c in study.cases[:200]])
    assert wind.min() >= 2.0 and wind.max() <= 6.0 and polar.min() >= 0.3 and polar.max() <= 0.4
    # uniform: mean within 4 standard errors (4 / sqrt(12 * 200) = 0.082 m/s), and every
    # quarter of the range holds 50 +- 4 sqrt(200 * 3/16) = 50 +- 24.5 samples
    assert abs(wind.mean() - 4.0) < 4 * 4.0 / np.sqrt(12 * 200)
    assert np.all(np.abs(np.histogram(wind, bins=4, range=(2, 6))[0] - 50) < 24.5)
    # the second grid point flies the same draws; the same seed draws the same, another not
    assert [c.values["plant.wind_mps"] for c in study.cases[200:]] == list(wind)
    assert [c.case_id for c in build(1).cases] == [c.case_id for c in study.cases]
    assert [c.config.params.wind_mps for c in build(2).cases[:200]] != list(wind)


# -- running: LocalCluster of two worker processes ---------------------------------------


def _install_compile_counter(dask_worker):
    from numba.core import event

    class Counter(event.Listener):
        count = 0

        def on_start(self, data):
            pass

        def on_end(self, data):
            Counter.count += 1

    if not hasattr(dask_worker, "flexilc_test_compiles"):
        dask_worker.flexilc_test_compiles = Counter
        event.register("numba:compile", Counter())
    dask_worker.flexilc_test_compiles.count = 0


def _compiles(dask_worker):
    return dask_worker.flexilc_test_compiles.count


def test_sweep_on_a_local_cluster_writes_the_table_and_resumes(tmp_path, local_client):
    import cloudpickle

    cloudpickle.register_pickle_by_value(sys.modules[__name__])
    study = load_study(write_study(tmp_path / "s"))
    out = tmp_path / "out"
    local_client.run(_install_compile_counter)
    outcome = run_study(study, out, client=local_client, progress=False, echo=quiet)
    # the workers loaded every kernel from the disk cache: not one compile in 8 cases
    assert set(local_client.run(_compiles).values()) == {0}
    assert (outcome.ran, outcome.skipped, outcome.failed) == (8, 0, 0)
    with open(out / "results.csv", newline="") as handle:
        header = next(csv.reader(handle))
    assert header == COLUMNS == ["case_id", *study.swept_keys, *RESULT_COLUMNS]
    rows = table(out / "results.csv", drop=())
    assert [r["case_id"] for r in rows] == [c.case_id for c in study.cases]
    workers = set(local_client.scheduler_info()["workers"])
    for row, case in zip(rows, study.cases, strict=True):
        folder = out / "cases" / case.case_id
        summary = json.loads((folder / "summary.json").read_text())
        laps = list(csv.DictReader(open(folder / "laps.csv")))
        ear = [float(lap["ear"]) for lap in laps]
        assert row["ilc.du_lim_deg"] == repr(case.config.params.du_lim_deg)
        assert row["seed"] == str(case.seed) and row["laps"] == "3" == str(len(laps))
        assert float(row["ear_first"]) == ear[0] and float(row["ear_last"]) == ear[-1]
        assert float(row["ear_gain_pct"]) == pytest.approx(100 * (ear[-1] / ear[0] - 1),
                                                           rel=1e-12)
        time_ratio = float(laps[-1]["lap_time_s"]) / float(laps[0]["lap_time_s"])
        assert float(row["lap_time_ratio"]) == pytest.approx(time_ratio, rel=1e-12)
        assert row["all_waypoints_inside"] == str(summary["all_waypoints_inside"])
        assert float(row["max_prediction_error_m"]) == pytest.approx(
            float(laps[2]["prediction_error_m"]), rel=1e-12)  # 3 laps: only lap 3 counts
        assert row["stopped_reason"] == "completed"
        assert row["worker"] in workers and float(row["wall_s"]) > 0
        assert (folder / "config.toml").read_text() == case.config.to_toml()
    # the same table as Parquet, with typed columns
    parquet = pq.read_table(out / "results.parquet")
    assert parquet.column_names == COLUMNS
    assert parquet.column("ear_last").to_pylist() == [float(r["ear_last"]) for r in rows]
    assert parquet.column("seed").to_pylist() == [int(r["seed"]) for r in rows]
    assert parquet.column("all_waypoints_inside").type == "bool"
    assert (out / "response.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"

    # rerun: every case is finished, nothing runs, nothing is touched
    stamps = {p: p.stat().st_mtime_ns for p in (out / "cases").rglob("*")}
    again = run_study(study, out, client=local_client, progress=False, echo=quiet)
    assert (again.ran, again.skipped) == (0, 8)
    assert {p: p.stat().st_mtime_ns for p in (out / "cases").rglob("*")} == stamps
    assert table(out / "results.csv", drop=()) == rows  # wall_s and worker from sweep.json

    # a case half written by a killed worker (no summary.json, laps.csv cut) runs again
    victim = out / "cases" / study.cases[5].case_id
    (victim / "summary.json").unlink()
    lines = (victim / "laps.csv").read_text().splitlines()
    (victim / "laps.csv").write_text("\n".join(lines[:2]) + "\n" + lines[2][:20])
    lines = []
    third = run_study(study, out, client=local_client, progress=False, echo=lines.append)
    assert (third.ran, third.skipped) == (1, 7)
    assert "8 cases, 7 finished already (skipped), 1 to run" in lines[0]
    assert table(out / "results.csv") == [{k: v for k, v in r.items()
                                           if k not in ("wall_s", "worker")} for r in rows]
    assert len((victim / "laps.csv").read_text().splitlines()) == 4


def test_a_failing_case_is_recorded_and_the_study_goes_on(tmp_path, local_client):
    # a 5 s lap limit stops lap 1 (it takes 14.8 s): PathLostError, recorded by the run
    study = load_study(write_study(tmp_path / "s", 'base = "base.toml"\nlaps = 2\n[grid]\n'
                                  '"control.max_lap_time_s" = [5.0, 60.0, 61.0]\n'))
    out = tmp_path / "out"
    # the third case cannot even start: its folder is taken by a file
    (out / "cases").mkdir(parents=True)
    (out / "cases" / study.cases[2].case_id).write_text("in the way")
    outcome = run_study(study, out, client=local_client, progress=False, echo=quiet)
    rows = table(out / "results.csv", drop=())
    assert [r["stopped_reason"].split(":")[0] for r in rows] == [
        "PathLostError", "completed", "ConfigurationError"]
    assert "is a file" in rows[2]["stopped_reason"]
    assert rows[0]["laps"] == "0" and rows[0]["ear_gain_pct"] == "nan"
    assert rows[1]["laps"] == "2"
    assert (outcome.ran, outcome.failed) == (3, 2)
    # the run's own failure is a result (skipped next time); the case that could not start
    # is tried again
    again = run_study(study, out, client=local_client, progress=False, echo=quiet)
    assert (again.ran, again.skipped, again.failed) == (1, 2, 2)


def test_the_cli_starts_its_own_cluster_draws_figures_and_matches_flexilc_run(tmp_path,
                                                                             capsys):
    study_file = write_study(tmp_path / "s", 'base = "base.toml"\nlaps = 3\nfigures = true\n'
                             'seeds = [4]\n[grid]\n"ilc.du_lim_deg" = [0.5, 1.5]\n')
    out = tmp_path / "out"
    assert main(["sweep", str(study_file), "--workers", "2", "--out", str(out),
                 "--quiet"]) == 0
    text = capsys.readouterr().out
    assert "2 cases, 0 finished already (skipped), 2 to run" in text
    assert "2 workers (2 threads)" in text
    study = load_study(study_file)
    for case in study.cases:
        for figure in flexilc.plots.FIGURES:
            assert (out / "cases" / case.case_id / figure).is_file()
    # the same case with `flexilc run` and the same --set items, as a user runs it
    run_dir = tmp_path / "run"
    subprocess.run([sys.executable, "-m", "flexilc", "run", str(tmp_path / "s" / "base.toml"),
                    "--laps", "3", "--set", "ilc.du_lim_deg=1.5", "--set",
                    "disturbance.seed=4", "--out", str(run_dir), "--quiet"], check=True,
                   capture_output=True, env={**os.environ, "PYTHONPATH": str(SRC)})
    case = out / "cases" / study.cases[1].case_id
    for name in ("config.toml", "trajectories.csv", "iterations.csv"):
        assert (case / name).read_bytes() == (run_dir / name).read_bytes(), name
    assert table(case / "laps.csv", drop=("update_ms",)) == table(run_dir / "laps.csv",
                                                                 drop=("update_ms",))
    # and again: nothing to run, no cluster started
    assert main(["sweep", str(study_file), "--out", str(out), "--quiet"]) == 0
    text = capsys.readouterr().out
    assert "2 finished already (skipped), 0 to run" in text and "running on" not in text


def test_without_dask_the_command_says_how_to_install_it(tmp_path, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "distributed", None)
    assert main(["sweep", str(write_study(tmp_path)), "--out", str(tmp_path / "o")]) == 2
    assert "pip install 'flexilc[dask]'" in capsys.readouterr().err


def test_bad_cluster_options_are_named(tmp_path, capsys):
    study = str(write_study(tmp_path))
    assert main(["sweep", study, "--scheduler", "tcp://127.0.0.1:1", "--workers", "2"]) == 2
    assert "--workers starts a local cluster" in capsys.readouterr().err
    assert main(["sweep", study, "--workers", "0", "--out", str(tmp_path / "o")]) == 2
    assert "--workers must be a positive integer" in capsys.readouterr().err
    assert main(["sweep"]) == 2
    assert "needs a study file" in capsys.readouterr().err
    with pytest.raises(ConfigurationError, match="--scheduler tcp://127.0.0.1:9: cannot"):
        run_study(load_study(study), tmp_path / "o2", scheduler="tcp://127.0.0.1:9",
                  progress=False, echo=quiet, connect_timeout_s=1.0)


# -- a real scheduler and workers, started with `dask scheduler` / `dask worker` ----------


def test_scheduler_run_gives_the_local_table(tmp_path, dask_cluster, local_client, capsys):
    study_file = write_study(tmp_path / "s")
    local = tmp_path / "local"
    run_study(load_study(study_file), local, client=local_client, progress=False, echo=quiet)
    remote = tmp_path / "remote"
    assert main(["sweep", str(study_file), "--scheduler", dask_cluster, "--out", str(remote),
                 "--quiet"]) == 0
    assert f"of {dask_cluster}" in capsys.readouterr().out
    assert table(remote / "results.csv") == table(local / "results.csv")
    workers = {r["worker"] for r in table(remote / "results.csv", drop=())}
    with distributed.Client(dask_cluster) as client:
        assert workers <= set(client.scheduler_info()["workers"])


def test_a_worker_killed_mid_study_loses_no_finished_case(tmp_path, dask_cluster,
                                                          local_client):
    # 15-lap cases (~0.15 s each) so that the kill lands in the middle of one
    text = ('base = "base.toml"\nlaps = 15\nseeds = [0, 1]\n[grid]\n'
            '"ilc.du_lim_deg" = [0.5, 0.75, 1.0, 1.25, 1.5]\n')
    study = load_study(write_study(tmp_path / "s", text))
    out = tmp_path / "out"
    with distributed.Client(dask_cluster) as client:
        pids = client.run(os.getpid)
    result = {}

    def sweep():
        result["outcome"] = run_study(study, out, scheduler=dask_cluster, progress=False,
                                      echo=quiet)

    thread = threading.Thread(target=sweep)
    thread.start()
    deadline = time.monotonic() + 60
    while len(list((out / "cases").glob("*/summary.json"))) < 2:
        assert time.monotonic() < deadline and thread.is_alive()
        time.sleep(0.01)
    finished = {p: (p.read_bytes(), p.stat().st_mtime_ns)
                for p in (out / "cases").glob("*/summary.json")}
    os.kill(sorted(pids.values())[0], signal.SIGKILL)
    thread.join(timeout=120)
    assert not thread.is_alive()
    outcome = result["outcome"]
    assert (outcome.ran, outcome.failed) == (10, 0)
    for path, (content, stamp) in finished.items():
        assert (path.read_bytes(), path.stat().st_mtime_ns) == (content, stamp)
    for case in study.cases:  # every case whole: 15 laps, each once
        laps = [r["lap"] for r in table(out / "cases" / case.case_id / "laps.csv")]
        assert laps == [str(i) for i in range(1, 16)]
    # and the numbers are those of the same study on the local cluster
    local = tmp_path / "local"
    run_study(study, local, client=local_client, progress=False, echo=quiet)
    assert table(out / "results.csv") == table(local / "results.csv")


# -- the response figure's data, and the warm-up in a daemonic worker process ------------


def test_response_series_are_the_mean_and_spread_over_seeds():
    study = study_from_dict({"laps": 2, "seeds": [0, 1, 2],
                             "grid": {"ilc.du_lim_deg": [1.0, 2.0],
                                      "plant.polar_a": [0.3, 0.5, 0.7]}})
    gains = {}
    rows = []
    for k, case in enumerate(study.cases):
        gain = float(k % 5) if k != 4 else float("nan")  # one failed case
        gains[case.case_id] = gain
        rows.append({"case_id": case.case_id, **case.values, "seed": case.seed,
                     "ear_gain_pct": gain})
    series = response_series(rows, study, "ilc.du_lim_deg")
    assert [s.label for s in series] == [f"plant.polar_a = {a}" for a in (0.3, 0.5, 0.7)]
    # case k = 9 * du_index + 3 * a_index + seed: du = 1.0, a = 0.5 are k = 3, 4 (failed), 5
    middle = series[1]
    assert middle.x == [1.0, 2.0] and middle.count == [2, 3]
    assert middle.mean == [(3 + 0) / 2, (12 % 5 + 13 % 5 + 14 % 5) / 3]
    assert (middle.low, middle.high) == ([0.0, 2.0], [3.0, 4.0])
    one = response_series(rows, study, "plant.polar_a")
    assert len(one) == 2 and one[0].x == [0.3, 0.5, 0.7] and one[0].count == [3, 2, 3]


def test_the_response_figure_draws_equal_seeds(tmp_path):
    # three equal gains: their mean, 0.1 + 0.1 + 0.1 over 3, is a hair above each of them
    study = study_from_dict({"laps": 2, "seeds": [0, 1, 2],
                             "grid": {"ilc.du_lim_deg": [1.0, 2.0]}})
    rows = [{"case_id": c.case_id, **c.values, "seed": c.seed, "ear_gain_pct": 0.1}
            for c in study.cases]
    assert (0.1 + 0.1 + 0.1) / 3 > 0.1
    assert plot_response(rows, study, tmp_path / "r.png").stat().st_size > 0


def _warm_up_in_daemon(marker: str, queue) -> None:
    from flexilc.core import warmup

    warmup._warm_marker = lambda: Path(marker)  # as if the cache had never been warmed
    warm = warmup.UpdateWarmUp(4, 1)
    spawned = warm._child is not None
    warm.wait()
    queue.put((multiprocessing.current_process().daemon, spawned, Path(marker).exists()))


def test_the_update_warm_up_works_in_a_daemonic_process(tmp_path):
    # Dask's worker processes are daemonic; the warm-up's child is a subprocess, not a
    # multiprocessing child, so a cold-cache warm-up can still start it there
    context = multiprocessing.get_context("spawn")
    queue = context.Queue()
    process = context.Process(target=_warm_up_in_daemon, args=(str(tmp_path / "m.warm"), queue),
                              daemon=True)
    process.start()
    daemon, spawned, marked = queue.get(timeout=120)
    process.join(timeout=30)
    assert (daemon, spawned, marked, process.exitcode) == (True, True, True, 0)


def test_string_and_list_keys_make_typed_columns(tmp_path, local_client):
    study = load_study(write_study(tmp_path / "s", 'base = "base.toml"\nlaps = 2\n[grid]\n'
                                   '"path.kind" = ["figure8", "ellipse"]\n'
                                   '"ilc.waypoints" = [[0.25, 0.5, 0.75, 1.0], [0.5, 1.0]]\n'))
    out = tmp_path / "out"
    outcome = run_study(study, out, client=local_client, progress=False, echo=quiet)
    assert outcome.ran == 4
    rows = table(out / "results.csv")
    assert [r["path.kind"] for r in rows] == ["figure8", "figure8", "ellipse", "ellipse"]
    assert [json.loads(r["ilc.waypoints"]) for r in rows[:2]] == [[0.25, 0.5, 0.75, 1.0],
                                                                   [0.5, 1.0]]
    parquet = pq.read_table(out / "results.parquet")
    assert parquet.column("ilc.waypoints").to_pylist()[1] == [0.5, 1.0]
    assert parquet.column("path.kind").type == "string"
    assert (out / "response.png").stat().st_size > 0


def test_the_benchmark_times_in_process_and_one_and_two_workers(tmp_path):
    from flexilc.study.bench import BENCH_SWEEP_COLUMNS, benchmark_sweep

    study = load_study(write_study(tmp_path / "s", 'base = "base.toml"\nlaps = 2\n[grid]\n'
                                   '"ilc.du_lim_deg" = [0.5, 1.0, 1.5]\n'))
    lines = []
    rows = benchmark_sweep(study, tmp_path / "bench", workers=2, repeats=1,
                           echo=lines.append)
    assert [r["name"] for r in rows] == ["in_process", "local_cluster_1", "local_cluster_2"]
    assert all(r["compiles"] == 0 for r in rows)  # the workers loaded every kernel
    inproc, one, two = rows
    assert one["overhead_pct"] == pytest.approx(
        100 * (one["cases_s"] / 3 - inproc["cases_s"] / 3) / (inproc["cases_s"] / 3))
    assert two["cpu_overhead_pct"] == pytest.approx(
        100 * (two["cpu_s_per_case"] - inproc["cpu_s_per_case"]) / inproc["cpu_s_per_case"])
    assert two["speedup"] == pytest.approx(two["cases_per_s"] / one["cases_per_s"])
    for r in rows:
        assert r["cases_per_s"] == pytest.approx(3 / r["cases_s"])
        assert r["cases_s"] <= r["cases_s_median"] and r["cpu_s_per_case"] > 0
    with open(tmp_path / "bench" / "bench_sweep.csv") as handle:
        assert next(csv.reader(handle)) == list(BENCH_SWEEP_COLUMNS)
    assert len(list((tmp_path / "bench" / "workers-2-0" / "cases").glob("*/summary.json"))) == 3
    assert any("overhead" in line for line in lines)


def test_ctrl_c_stops_the_study_and_the_next_run_finishes_it(tmp_path, local_client):
    study_file = write_study(tmp_path / "s", 'base = "base.toml"\nlaps = 10\n[grid]\n'
                             '"ilc.du_lim_deg" = [0.5, 0.6, 0.7, 0.8, 0.9, 1.0, 1.1, 1.2]\n')
    out = tmp_path / "out"
    env = {**os.environ, "PYTHONPATH": str(SRC)}
    command = [sys.executable, "-m", "flexilc", "sweep", str(study_file), "--workers", "1",
               "--out", str(out), "--quiet"]
    # its own process group, which gets the SIGINT as a terminal's Ctrl-C sends it: to the
    # command and to its worker processes
    process = subprocess.Popen(command, env=env, stdout=subprocess.PIPE,
                               stderr=subprocess.PIPE, text=True, start_new_session=True,
                               # Ctrl-C live in the child even if this runner ignores it
                               preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    deadline = time.monotonic() + 60
    while not list((out / "cases").glob("*/summary.json")):
        assert time.monotonic() < deadline and process.poll() is None
        time.sleep(0.01)
    os.killpg(process.pid, signal.SIGINT)
    text, errors = process.communicate(timeout=60)
    assert process.returncode == 130, text + errors
    assert "Traceback" not in errors, errors  # the workers ignore it; the client stops
    assert "interrupted; run the same command again" in text
    done = table(out / "results.csv")
    assert 1 <= len(done) < 8 and {r["stopped_reason"] for r in done} == {"completed"}
    lines = []
    again = run_study(load_study(study_file), out, client=local_client, progress=False,
                      echo=lines.append)
    assert f"8 cases, {len(done)} finished already (skipped), {8 - len(done)} to run" in \
        lines[0]
    assert (again.ran, again.failed) == (8 - len(done), 0)
    final = table(out / "results.csv")
    assert len(final) == 8 and all(row in final for row in done)


def test_a_scheduler_without_workers_is_told_and_waited_for(tmp_path):
    study = load_study(write_study(tmp_path / "s", 'base = "base.toml"\nlaps = 2\n'))
    lines, result = [], {}
    with distributed.LocalCluster(n_workers=0, processes=False, dashboard_address="127.0.0.1:0",
                                  silence_logs=logging.ERROR) as cluster, \
            distributed.Client(cluster) as client:
        thread = threading.Thread(target=lambda: result.setdefault("outcome", run_study(
            study, tmp_path / "out", client=client, progress=False, echo=lines.append)))
        thread.start()
        deadline = time.monotonic() + 60
        while not any("no workers yet" in line for line in lines):
            assert time.monotonic() < deadline and thread.is_alive()
            time.sleep(0.01)
        cluster.scale(1)
        thread.join(timeout=60)
    assert result["outcome"].ran == 1 and result["outcome"].failed == 0


def _worker_settings():
    import dask

    return (dask.config.get("distributed.worker.profile.enabled"),
            dask.config.get("distributed.admin.tick.interval"),
            signal.getsignal(signal.SIGINT) == signal.SIG_IGN)


def test_the_local_cluster_workers_ignore_ctrl_c_and_do_not_profile():
    from flexilc.study.execute import start_local_cluster

    before = signal.getsignal(signal.SIGINT)
    with start_local_cluster(1) as cluster, distributed.Client(cluster) as client:
        assert list(client.run(_worker_settings).values()) == [(False, "1s", True)]
        info = client.scheduler_info()["workers"]
        assert [w["nthreads"] for w in info.values()] == [1]
    assert signal.getsignal(signal.SIGINT) is before  # this process: as it was


def test_a_second_sweep_in_the_same_folder_is_refused(tmp_path):
    import fcntl

    study = load_study(write_study(tmp_path / "s"))
    out = tmp_path / "out"
    out.mkdir()
    with open(out / ".sweep.lock", "a+") as handle:  # as a running sweep holds it
        fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        with pytest.raises(ConfigurationError, match="another flexilc sweep is running"):
            run_study(study, out, workers=1, progress=False, echo=quiet)
    assert not list((out / "cases").iterdir())


def _study_public_objects():
    import importlib
    import inspect
    import pkgutil

    import flexilc.study

    modules = [flexilc.study] + [importlib.import_module(f"flexilc.study.{info.name}")
                                 for info in pkgutil.iter_modules(flexilc.study.__path__)]
    seen = {}
    for module in modules:
        for name in getattr(module, "__all__", ()):
            obj = getattr(module, name)
            if callable(obj):
                seen.setdefault(id(obj), (f"{module.__name__}.{name}", obj))
                if inspect.isclass(obj):
                    for method, member in vars(obj).items():
                        if not method.startswith("_") and inspect.isfunction(member):
                            seen.setdefault(id(member), (f"{name}.{method}", member))
    return [pytest.param(obj, id=label) for label, obj in seen.values()]


@pytest.mark.parametrize("obj", _study_public_objects())
def test_the_study_api_documents_every_argument(obj):
    import inspect

    from test_docs import _docstring, _documented_arguments

    doc = _docstring(obj)
    assert doc.strip(), "no docstring"
    arguments = [p for p in inspect.signature(obj).parameters if p not in ("self", "cls")]
    missing = [a for a in arguments if a not in _documented_arguments(doc)]
    assert not missing, f"undocumented arguments: {missing}"
