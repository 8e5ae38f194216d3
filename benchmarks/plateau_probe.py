"""Why the AWE learning levels off below the bound (docs/learning.md, "Why the learning
levels off"): fly ``--laps`` laps with the trust region, then, from the last lap, solve the
economic LP with several input-change limits, fly each update once and compare the change of
the LP objective that the model predicted with the one flown. With ``--regions`` it also
prints where along s the smallest step's flown speed departs from the prediction.

    python benchmarks/plateau_probe.py --laps 25                      # the table of the docs
    python benchmarks/plateau_probe.py --laps 25 --set feedforward_interpolation='"zoh"'
    python benchmarks/plateau_probe.py --laps 25 --du 0.0625 --regions

Each limit is flown once from the same lap (discrete operation, the run's fixed start), so
the rows differ only in the step. ``flown - predicted`` that stays as the step goes to zero
is a bias of the model (a lap re-flown with its own input is not the same lap); the part
that grows with the square of the step is the linear model's curvature.
"""

from __future__ import annotations

import argparse
import ast

import numpy as np

from flexilc.cases.awe import build_awe_case
from flexilc.config import config_from_dict
from flexilc.core import run_laps

# the regions of s printed by --regions: the two lobes' turns (s = 0.25, 0.75) and the legs
REGIONS = ((0, .2), (.2, .24), (.24, .27), (.27, .3), (.3, .5), (.5, .7), (.7, .74),
           (.74, .77), (.77, .8), (.8, 1.0 + 1e-9))


def _case(ilc: dict):
    config = config_from_dict({"ilc": ilc})
    return build_awe_case(config.params, settings=config.ilc)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--laps", type=int, default=25, help="trust-region laps flown first")
    parser.add_argument("--du", type=float, nargs="+",
                        default=[0.0625, 0.125, 0.25, 0.5, 1.0, 2.0],
                        help="input-change limits (deg) of the probing updates")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="an [ilc] key of the run and of the probes (TOML value)")
    parser.add_argument("--regions", action="store_true",
                        help="print the smallest step's speed error by region of s")
    args = parser.parse_args()
    extra = {key: ast.literal_eval(value)
             for key, value in (item.split("=", 1) for item in args.set)}
    case = _case({"step_rule": "trust_region", **extra})
    run = run_laps(case.simulator, case.ilc, case.initial_reference, case.initial_state,
                   args.laps, mode="discrete")
    last = run.laps[-1]
    x0 = case.initial_state
    judge = _case({"du_lim_deg": 8.0, **extra})  # only its lap objective is used
    print(f"lap {last.index}: du (deg), predicted and flown change of the LP objective "
          f"(sum over the path steps, m/s), flown - predicted, flown / predicted")
    for du in sorted(args.du):
        probe = _case({"du_lim_deg": du, **extra})
        update = probe.ilc.update(last.trajectory, last.reference, x0)
        flown = probe.simulator.simulate_lap(x0, update.reference, 0.0, None)
        after = judge.ilc.update(flown, update.reference, x0)
        predicted = update.predicted_objective - update.nominal_objective
        gained = after.nominal_objective - update.nominal_objective
        print(f"{du:7.4f} {predicted:+.4f} {gained:+.4f} {gained - predicted:+.4f} "
              f"{gained / predicted:+.3f}")
        if args.regions and du == min(args.du):
            s = update.s_nodes
            error = (after.state_nominal[:, 2] - update.state_predicted[:, 2])
            for lo, hi in REGIONS:
                inside = (s >= lo) & (s < hi)
                print(f"    s in [{lo:.2f}, {min(hi, 1):.2f}): speed error summed "
                      f"{error[inside].sum():+.4f} m/s, largest {np.abs(error[inside]).max():.4f}")


if __name__ == "__main__":
    main()
