"""Run a study on Dask distributed: every case a run folder, resumable, failures recorded.

Each case runs on a worker through :func:`flexilc.runner.run_to_folder` (what ``flexilc
run`` does, without figures unless the study asks), into ``DIR/cases/<case_id>/``. A case
whose folder holds its configuration and a ``summary.json`` of a finished run (every lap
requested flown, or stopped by an error of the run) is skipped; any other folder (a worker
killed in the middle of the case) is run again from scratch. A case that fails is recorded
with its error in ``stopped_reason``; the study goes on.

Without a scheduler, a :class:`distributed.LocalCluster` of single-threaded worker
processes runs the study (one a core). With one, the study runs on its workers, which must
import the same flexilc. Before the cases are submitted, the client process loads (or, with
an empty cache, compiles) the compiled kernels once by flying two laps of the first case,
so that workers sharing its disk cache load the kernels instead of compiling them each.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import sys
import tempfile
import time
import uuid
from dataclasses import dataclass, replace
from pathlib import Path

from ..config import RunConfig
from ..core import ConfigurationError, FlexILCError
from ..outputs import json_text
from .spec import Study, StudyCase
from .table import CASE_INFO, result_columns, result_row, write_results

__all__ = ["StudyOutcome", "run_study", "run_case", "finished_row", "require_dask",
           "warm_kernels", "start_local_cluster", "LOCAL_CLUSTER_CONFIG", "INSTALL_HINT"]

INSTALL_HINT = "pip install 'flexilc[dask]'"
_CONNECT_TIMEOUT_S = 10.0
LOCAL_CLUSTER_CONFIG = {
    "distributed.worker.profile.enabled": False,  # a stack sample of every thread each 10 ms
    "distributed.admin.tick.interval": "1s",  # event-loop lag check, default each 20 ms
    "distributed.worker.memory.monitor-interval": "1s",  # RSS polls (worker, nanny): 100 ms
    "distributed.admin.system-monitor.interval": "5s",  # dashboard system stats: 500 ms
    "distributed.scheduler.work-stealing": False,  # queued on the scheduler: nothing to steal
}
"""The Dask configuration of the local cluster of a study (:func:`start_local_cluster`)."""
# tqdm puts ", " before the postfix itself
_BAR_FORMAT = ("{percentage:3.0f}%|{bar}| {n_fmt}/{total_fmt} cases done{postfix} "
               "[{elapsed} elapsed, {remaining} left]")


def require_dask() -> None:
    """Import Dask distributed and pyarrow, or say how to install them.

    Raises
    ------
    FlexILCError
        Either is missing: the message gives ``pip install 'flexilc[dask]'``.
    """
    try:
        import distributed  # noqa: F401
        import pyarrow  # noqa: F401
    except ImportError as error:
        raise FlexILCError(f"flexilc sweep runs on Dask distributed and writes Parquet, and "
                           f"{error.name or 'one of them'} is not installed: "
                           f"{INSTALL_HINT}") from None


@dataclass
class StudyOutcome:
    """What :func:`run_study` did.

    Attributes
    ----------
    out : Path
        The study folder.
    rows : list of dict
        The results table, one row per case in the study's order (only the cases finished,
        if interrupted).
    ran, skipped, failed : int
        Cases run now, cases found finished and skipped, and cases of the table that did not
        complete every lap (run now or before).
    interrupted : bool
        Stopped by Ctrl-C: the cases not finished are run by the next call.
    where : str
        The cluster the cases ran on ('' if none ran).
    """

    out: Path
    rows: list
    ran: int
    skipped: int
    failed: int
    interrupted: bool
    where: str


def finished_row(case: StudyCase, folder: str | Path) -> dict | None:
    """The results row of a case already finished in ``folder``, or None to run it.

    Parameters
    ----------
    case : StudyCase
    folder : str or Path
        ``DIR/cases/<case_id>``.

    Returns
    -------
    dict or None
        The row (from summary.json and sweep.json) when the folder holds this case's
        configuration and a summary of every requested lap, or of a run stopped by its own
        error; None when it is missing, half written or interrupted.
    """
    finished = _finished(case.config, Path(folder))
    return None if finished is None else result_row(case, *finished)


def _finished(config: RunConfig, folder: Path) -> tuple[dict, float, str] | None:
    """(summary, wall_s, worker) of the finished run of ``config`` in ``folder``, or None."""
    try:
        if (folder / "config.toml").read_text() != config.to_toml():
            return None
        summary = json.loads((folder / "summary.json").read_text())
    except (OSError, ValueError):
        return None
    if not isinstance(summary, dict):
        return None
    reason = summary.get("stopped_reason")
    if reason is None or reason == "interrupted":
        return None
    if reason == "completed" and summary.get("laps") != config.laps:
        return None
    try:
        info = json.loads((folder / CASE_INFO).read_text())
        wall_s, worker = float(info["wall_s"]), str(info["worker"])
    except (OSError, ValueError, KeyError, TypeError):
        wall_s, worker = math.nan, ""
    return summary, wall_s, worker


def run_case(config: RunConfig, folder: str, figures: bool = False) -> tuple[dict, float, str]:
    """Run one case into its folder (on a worker): the task of a study.

    Parameters
    ----------
    config : RunConfig
        The case's configuration.
    folder : str
        Its run folder; whatever it holds is replaced (``how='overwrite'``).
    figures : bool
        Draw the five figures of ``flexilc run`` into it.

    Returns
    -------
    summary : dict
        ``summary.json``; ``{"laps": 0, "stopped_reason": "<Error>: <message>"}`` when the
        case could not run (it never raises). If the folder holds the case finished
        already, nothing runs and its summary is returned: Dask runs a task again when the
        worker holding its result dies before the client has it.
    wall_s : float
        Seconds the case took here.
    worker : str
        The worker's address ('in-process' outside a Dask worker).
    """
    from ..runner import run_to_folder

    started = time.perf_counter()
    folder_path = Path(folder)
    finished = _finished(config, folder_path)
    if finished is not None:
        return finished
    with contextlib.suppress(OSError):
        (folder_path / CASE_INFO).unlink()  # of an earlier attempt
    try:
        outcome = run_to_folder(config, folder_path, how="overwrite")
        summary = outcome.summary
    except Exception as error:  # recorded in the table: the study goes on
        summary = {"laps": 0, "stopped_reason": f"{type(error).__name__}: {error}"}
    else:
        if figures and outcome.laps_written:
            from ..plots import plot_run

            try:
                plot_run(folder_path)
            except Exception as error:
                summary = {**summary, "stopped_reason": f"figures failed: "
                                                        f"{type(error).__name__}: {error}"}
    wall_s = time.perf_counter() - started
    worker = _worker_address()
    if folder_path.is_dir():
        with contextlib.suppress(OSError):
            _write_json(folder_path / CASE_INFO, {"wall_s": wall_s, "worker": worker})
    return summary, wall_s, worker


def _worker_address() -> str:
    try:
        from distributed import get_worker

        return get_worker().address
    except (ImportError, ValueError):
        return "in-process"


def _write_json(path: Path, data: dict) -> None:
    temporary = path.with_name(f".{path.name}.{os.getpid()}")
    temporary.write_text(json_text(data, indent=None))
    os.replace(temporary, path)


def warm_kernels(config: RunConfig) -> None:
    """Load, or compile into numba's disk cache, the kernels a case needs, in this process.

    Flies two laps of ``config`` (one update) in a temporary folder. Workers that share the
    cache (the same installation on the same file system) then load the kernels, about
    0.3 s, instead of each compiling them (about 10 s with an empty cache). Errors are left
    to the case itself.

    Parameters
    ----------
    config : RunConfig
        A case of the study.
    """
    from ..runner import run_to_folder

    with tempfile.TemporaryDirectory(prefix="flexilc-warm-") as folder:
        try:
            outcome = run_to_folder(replace(config, laps=min(config.laps, 2)),
                                    Path(folder) / "case", how="new")
        except Exception:
            return
    if outcome.result.interrupted:  # Ctrl-C while warming up: the study stops here
        raise KeyboardInterrupt


@contextlib.contextmanager
def _connect(scheduler: str | None, workers: int | None, client, timeout_s: float):
    """A Dask client: the caller's, one of ``scheduler``, or one of a new LocalCluster."""
    if client is not None:
        yield client
        return
    from distributed import Client

    if scheduler is not None:
        try:
            client = Client(scheduler, timeout=timeout_s)
        except (OSError, TimeoutError, ValueError) as error:
            raise ConfigurationError(f"--scheduler {scheduler}: cannot connect to a Dask "
                                     f"scheduler there ({error})") from None
        try:
            yield client
        finally:
            client.close()
        return
    cluster = start_local_cluster(workers or os.cpu_count() or 1)
    try:
        client = Client(cluster)
        try:
            yield client
        finally:
            client.close()
    finally:
        cluster.close()


def start_local_cluster(workers: int):
    """The local cluster of a study: ``workers`` single-threaded worker processes.

    Dask's diagnostics that wake every process many times a second are off or slowed
    (:data:`LOCAL_CLUSTER_CONFIG`): measured on 25-lap cases, they took 14 % of a case's CPU
    time (the workers' statistical profiler alone about 6 %), 5-8 % with these settings. The
    scheduler's HTTP server (and dashboard, with bokeh) listens on a free port of this host
    only (8787 may be another cluster's). The workers start with SIGINT ignored: a Ctrl-C at
    the terminal, sent to every process of the group, stops the study through the client.

    Parameters
    ----------
    workers : int
        Worker processes.

    Returns
    -------
    distributed.LocalCluster
    """
    import logging

    import dask
    from distributed import LocalCluster

    with _ctrl_c_ignored(), dask.config.set(LOCAL_CLUSTER_CONFIG):
        return LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                            dashboard_address="127.0.0.1:0", silence_logs=logging.ERROR)


def _describe(client) -> str:
    info = client.scheduler_info(n_workers=-1)
    workers = info.get("workers", {})
    threads = sum(w.get("nthreads", 0) for w in workers.values())
    return (f"{len(workers)} worker{'s' if len(workers) != 1 else ''} ({threads} "
            f"thread{'s' if threads != 1 else ''}) of {info.get('address', 'a scheduler')}")


def run_study(study: Study, out: str | Path, *, scheduler: str | None = None,
              workers: int | None = None, client=None, progress: bool = True,
              echo=print, connect_timeout_s: float = _CONNECT_TIMEOUT_S) -> StudyOutcome:
    """Run every case of a study not finished yet, and write its table and figure.

    Writes ``out/cases/<case_id>/`` (a run folder each), ``out/results.csv``,
    ``out/results.parquet`` and ``out/response.png``.

    Parameters
    ----------
    study : Study
        From :func:`~flexilc.study.load_study`.
    out : str or Path
        The study folder (created if needed; a folder of the same study resumes it).
    scheduler : str, optional
        A Dask scheduler's address (``tcp://host:8786``): its workers run the cases.
    workers : int, optional
        Without ``scheduler``: the worker processes of the local cluster (default: one per
        core).
    client : distributed.Client, optional
        Run on this client's cluster instead (left open); excludes ``scheduler``.
    progress : bool
        Show the progress bar on stderr (cases done, running, failed, time left).
    echo : callable
        Called with each line of the report (default: print).
    connect_timeout_s : float
        How long to try to reach ``scheduler``.

    Returns
    -------
    StudyOutcome

    Raises
    ------
    ConfigurationError
        ``workers`` with ``scheduler``, either with ``client``, ``workers`` below 1, a
        scheduler that cannot be reached, or a folder that cannot be written.
    FlexILCError
        Dask or pyarrow is not installed.
    """
    require_dask()
    if scheduler is not None and workers is not None:
        raise ConfigurationError("--workers starts a local cluster: with --scheduler the "
                                 "scheduler's own workers run the study")
    if client is not None and (scheduler is not None or workers is not None):
        raise ConfigurationError("run_study(client=...) runs on that client's cluster: give "
                                 "no scheduler or workers with it")
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int)
                                or workers < 1):
        raise ConfigurationError(f"--workers must be a positive integer, got {workers!r}")
    out = Path(os.path.abspath(out))  # the workers write there: not relative to their cwd
    cases_dir = out / "cases"
    try:
        cases_dir.mkdir(parents=True, exist_ok=True)
    except OSError as error:
        raise ConfigurationError(f"--out {out}: cannot write there "
                                 f"({error.strerror or type(error).__name__})") from error
    with _study_lock(out):  # two studies in one folder would overwrite each other's cases
        rows: dict[str, dict] = {}
        to_run: list[StudyCase] = []
        for case in study.cases:
            row = finished_row(case, cases_dir / case.case_id)
            if row is None:
                to_run.append(case)
            else:
                rows[case.case_id] = row
        skipped = len(rows)
        echo(f"flexilc: study {study.source}: {len(study.cases)} cases, {skipped} finished "
             f"already (skipped), {len(to_run)} to run -> {out}")
        where, interrupted = "", False
        if to_run:
            warm_kernels(to_run[0].config)
            with _connect(scheduler, workers, client, connect_timeout_s) as dask_client:
                where = _describe(dask_client)
                echo(f"flexilc: running on {where}")
                if where.startswith("0 workers"):
                    echo("flexilc: the scheduler has no workers yet: the cases wait for them "
                         "(start some with `dask worker ADDRESS --nthreads 1`)")
                interrupted = _execute(dask_client, to_run, cases_dir, study.figures, rows,
                                       progress)
            if interrupted:  # cases finished on disk whose results had not come back yet
                for case in to_run:
                    if case.case_id not in rows:
                        row = finished_row(case, cases_dir / case.case_id)
                        if row is not None:
                            rows[case.case_id] = row
        table = [rows[case.case_id] for case in study.cases if case.case_id in rows]
        write_results(out, table, result_columns(study))
        if table:
            from .figure import plot_response

            plot_response(table, study, out / "response.png")
    failed = sum(row["stopped_reason"] != "completed" for row in table)
    return StudyOutcome(out, table, len(table) - skipped, skipped, failed, interrupted, where)


def _execute(client, to_run: list[StudyCase], cases_dir: Path, figures: bool,
             rows: dict[str, dict], progress: bool) -> bool:
    """Submit the cases, collect their rows into ``rows`` as they finish; True if
    interrupted (the cases left are cancelled)."""
    from distributed import as_completed
    from tqdm import tqdm

    token = uuid.uuid4().hex[:8]
    futures = {}
    for case in to_run:
        future = client.submit(run_case, case.config, str(cases_dir / case.case_id), figures,
                               key=f"flexilc-case-{case.case_id}-{token}", pure=False)
        futures[future] = case
    keys = {future.key for future in futures}
    failed, running, refreshed = 0, 0, 0.0
    bar = tqdm(total=len(to_run), unit="case", file=sys.stderr, disable=not progress,
               bar_format=_BAR_FORMAT, dynamic_ncols=True, leave=False)
    bar.set_postfix_str("0 running, 0 failed")
    pending = as_completed(futures)
    with _ctrl_c_as_flag() as stop:
        try:
            while not pending.is_empty() and not stop:
                if not pending.has_ready():
                    if progress and time.monotonic() - refreshed > 0.5:
                        running = _running(client, keys)
                        refreshed = time.monotonic()
                        bar.set_postfix_str(f"{running} running, {failed} failed")
                    time.sleep(0.1)  # the workers get their next case from the scheduler
                    continue
                for future in pending.next_batch(block=False):
                    case = futures[future]
                    try:
                        summary, wall_s, worker = future.result()
                    except Exception as error:  # e.g. KilledWorker: it killed its workers
                        summary = {"laps": 0,
                                   "stopped_reason": f"{type(error).__name__}: {error}"}
                        wall_s, worker = math.nan, ""
                    row = result_row(case, summary, wall_s, worker)
                    failed += row["stopped_reason"] != "completed"
                    rows[case.case_id] = row
                    keys.discard(future.key)
                    future.release()
                    bar.update(1)
                bar.set_postfix_str(f"{min(running, len(keys))} running, {failed} failed")
        except KeyboardInterrupt:  # not in the main thread: no handler of ours
            stop.append(True)
        finally:
            bar.close()
        if stop:
            client.cancel([future for future in futures if future.key in keys])
    return bool(stop)


@contextlib.contextmanager
def _study_lock(out: Path):
    """Hold ``out/.sweep.lock`` (an advisory lock) while a study runs in ``out``."""
    try:
        import fcntl
    except ImportError:  # not POSIX: no lock
        yield
        return
    with open(out / ".sweep.lock", "a+") as handle:
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise ConfigurationError(f"--out {out}: another flexilc sweep is running in this "
                                     f"folder; wait for it, or give another --out") from None
        except OSError:  # a file system without locks (some network mounts): go on
            pass
        yield


@contextlib.contextmanager
def _ctrl_c_ignored():
    """Ignore SIGINT while the local cluster's worker processes start, so that they inherit
    it (an ignored signal stays ignored across exec, and Python then installs no
    KeyboardInterrupt): a Ctrl-C at the terminal, sent to every process of the group, would
    otherwise end each worker with a traceback while the client stops the study cleanly."""
    import signal
    import threading

    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


@contextlib.contextmanager
def _ctrl_c_as_flag():
    """In the main thread, Ctrl-C appends to the yielded list instead of raising: the loop
    stops between two calls to Dask (a KeyboardInterrupt inside one of its calls leaves
    its event loop in a state that prints tracebacks)."""
    import signal
    import threading

    stop: list[bool] = []
    # a process started with SIGINT ignored (nohup, a background job) keeps ignoring it
    if (threading.current_thread() is not threading.main_thread()
            or signal.getsignal(signal.SIGINT) is signal.SIG_IGN):
        yield stop
        return

    def handler(signum, frame):
        stop.append(True)

    previous = signal.signal(signal.SIGINT, handler)
    try:
        yield stop
    finally:
        signal.signal(signal.SIGINT, previous)


def _running(client, keys: set) -> int:
    """Cases executing now: the study's tasks on each worker, at most its threads (a worker
    may hold one more, queued)."""
    try:
        processing = client.processing()
        threads = {address: info.get("nthreads", 1) for address, info
                   in client.scheduler_info(n_workers=-1).get("workers", {}).items()}
    except Exception:  # the bar only: a scheduler busy or restarting is no error
        return 0
    return sum(min(sum(key in keys for key in tasks), threads.get(address, 1))
               for address, tasks in processing.items())
