"""Time the ILC update with the rows of docs/constraints.md, as ``flexilc bench`` times the
default one: 8 laps of a learning run recorded, then ``--repeats`` updates on them in turn
(so HiGHS has real pivots to make), median and range of the update's own clock.

    python benchmarks/constraints_bench.py                     # the table of the docs
    python benchmarks/constraints_bench.py --sizes 200 --set corridor_m=5 --set objective=ear
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from flexilc.cases.awe import AWEParameters, build_awe_case
from flexilc.core import ILCSettings

CASES = {
    "default (paper)": {},
    "corridor 5 m": {"corridor_m": 5.0},
    "turn rate 2 rad/s": {"turn_rate_max_rad_s": 2.0},
    "corridor 5 m + turn rate 2 rad/s": {"corridor_m": 5.0, "turn_rate_max_rad_s": 2.0},
    "objective lap_time": {"objective": "lap_time"},
    "objective ear": {"objective": "ear"},
}


def time_updates(n_steps: int, params: dict, repeats: int, n_laps: int = 8):
    """Median, min, max (ms) of ``repeats`` updates over ``n_laps`` recorded laps, and the
    median of each part."""
    p = AWEParameters(ds=1.0 / n_steps, **params)
    case = build_awe_case(p, settings=ILCSettings(ds=p.ds))
    ref, x0 = case.initial_reference, case.initial_state
    laps = []
    for _ in range(n_laps):
        lap = case.simulator.simulate_lap(x0, ref)
        laps.append((lap, ref))
        ref = case.ilc.update(lap, ref, x0).reference
    totals, parts = [], {}
    for i in range(repeats):
        lap, ref = laps[i % n_laps]
        t0 = time.perf_counter()
        result = case.ilc.update(lap, ref, x0)
        totals.append((time.perf_counter() - t0) * 1e3)
        for name, ms in result.timings_ms.items():
            parts.setdefault(name, []).append(ms)
    a = np.asarray(totals)
    return (float(np.median(a)), float(a.min()), float(a.max()),
            {k: float(np.median(v)) for k, v in parts.items()})


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[200, 1600])
    parser.add_argument("--repeats", type=int, default=50)
    parser.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE",
                        help="one AWEParameters field (instead of the table's cases)")
    args = parser.parse_args()
    cases = CASES
    if args.set:
        cases = {" ".join(args.set): {k: (float(v) if v.replace(".", "").isdigit() else v)
                                      for k, v in (s.split("=", 1) for s in args.set)}}
    print(f"{'case':<36}{'N':>6}{'median ms':>11}{'min':>8}{'max':>8}{'LP build':>10}"
          f"{'HiGHS':>8}")
    for n in args.sizes:
        for name, params in cases.items():
            med, lo, hi, parts = time_updates(n, params, args.repeats)
            print(f"{name:<36}{n:>6}{med:>11.2f}{lo:>8.2f}{hi:>8.2f}{parts['lp_build']:>10.2f}"
                  f"{parts['lp_solve']:>8.2f}", flush=True)


if __name__ == "__main__":
    main()
