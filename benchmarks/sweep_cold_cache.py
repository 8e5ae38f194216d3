"""A study started with an empty numba cache: the workers must load the kernels, not compile them.

    python benchmarks/sweep_cold_cache.py [CACHE_DIR]

Points NUMBA_CACHE_DIR at a new, empty folder (default: a temporary one), runs 8 cases of 25
laps on a local cluster of 2 workers exactly as ``flexilc sweep`` does (the client process
compiles the kernels into the cache while warming up, then submits the cases), and prints the
time of each phase, the numba compiles seen on each worker (numba's ``numba:compile`` events)
and each case's wall time.
"""

from __future__ import annotations

import os
import shutil
import sys
import tempfile
import time

if __name__ == "__main__":
    cache = sys.argv[1] if len(sys.argv) > 1 else tempfile.mkdtemp(prefix="numba-cold-")
    shutil.rmtree(cache, ignore_errors=True)
    os.environ["NUMBA_CACHE_DIR"] = cache  # before numba is imported; the workers inherit it

    from distributed import Client

    from flexilc.study import run_study, study_from_dict
    from flexilc.study.bench import _compiles, _watch_compiles
    from flexilc.study.execute import start_local_cluster, warm_kernels

    study = study_from_dict({"laps": 25, "seeds": [0, 1, 2, 3],
                             "grid": {"ilc.du_lim_deg": [0.5, 1.0]}}, source="cold-cache study")
    out = tempfile.mkdtemp(prefix="sweep-cold-")
    print(f"load average {os.getloadavg()[0]:.2f}; empty numba cache {cache}")
    with start_local_cluster(2) as cluster, Client(cluster) as client:
        client.run(_watch_compiles)
        started = time.perf_counter()
        warm_kernels(study.cases[0].config)  # what run_study does first (timed apart here)
        warmed = time.perf_counter()
        outcome = run_study(study, out, client=client, progress=False)
        print(f"client warm-up (compiling into the empty cache): {warmed - started:.1f} s; "
              f"the study after it: {time.perf_counter() - warmed:.1f} s")
        print("numba compiles on the workers:", sorted(client.run(_compiles).values()))
    print("wall_s of each case:", [round(row["wall_s"], 2) for row in outcome.rows])
    print(f"load average {os.getloadavg()[0]:.2f}")
    shutil.rmtree(out, ignore_errors=True)
