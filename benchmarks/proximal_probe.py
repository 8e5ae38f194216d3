"""What limits a lap's progress (docs/learning.md, "The proximal step and the inner
iterations"): fly ``--laps`` laps with the box trust region, then, from the last lap, take
one update with each kind of step and fly it once:

* the box LP at several input-change limits (the paper's eq. 26, every step at the limit);
* the proximal QP at several weights (each step in proportion to its gain);
* the proximal QP with inner iterations on the path-domain model.

For each it prints the change of the LP objective (the sum of v over the path steps)
predicted by the linear model, by the path-domain model integrated with the same input
(``path_rollout``, in difference form) and flown.

    python benchmarks/proximal_probe.py --laps 12

For the rows with inner iterations the first column is what the update predicts (the
model flying the next feedforward as interpolated, the value the trust region measures
the lap against).
"""

from __future__ import annotations

import argparse
import dataclasses
import math

import numpy as np

from flexilc.cases.awe import build_awe_case
from flexilc.config import config_from_dict
from flexilc.core import run_laps
from flexilc.core.inner_iteration import path_rollout


def _case(ilc: dict):
    config = config_from_dict({"ilc": ilc})
    return build_awe_case(config.params, settings=config.ilc)


def _fly(case, judge, update, lap, x0):
    """(linear, model, flown) change of the objective for one update."""
    ilc = case.ilc
    x_k, u_k = update.state_nominal, update.input_nominal
    du = update.lp.du.reshape(u_k.shape)
    path, ds = lap.reference.path, ilc.settings.ds
    base = path_rollout(ilc.plant, path, x_k[0], u_k, ds)[0]
    moved = path_rollout(ilc.plant, path, x_k[0], u_k + du, ds)[0]
    model = ilc.objective_value(x_k + moved - base, u_k + du) - update.nominal_objective
    flown = case.simulator.simulate_lap(x0, update.reference, 0.0, None)
    after = judge.ilc.update(flown, update.reference, x0)
    linear = ilc.objective_value(x_k + update.lp.dx, u_k + du) - update.nominal_objective
    return linear, model, after.nominal_objective - update.nominal_objective


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--laps", type=int, default=12, help="box trust-region laps first")
    args = parser.parse_args()
    case = _case({"step_rule": "trust_region"})
    run = run_laps(case.simulator, case.ilc, case.initial_reference, case.initial_state,
                   args.laps, mode="discrete")
    lap, x0 = run.laps[-1], case.initial_state
    judge = _case({"du_lim_deg": 8.0})  # only its objective is used
    print(f"from lap {lap.index}: step, linear prediction, model prediction, flown, "
          f"flown / linear")
    for du in (1.0, 2.0, 4.0, 8.0):
        probe = _case({"du_lim_deg": du})
        update = probe.ilc.update(lap.trajectory, lap.reference, x0)
        lin, model, flown = _fly(probe, judge, update, lap, x0)
        print(f"box |du| <= {du:g} deg: {lin:+.3f} {model:+.3f} {flown:+.3f} "
              f"{flown / lin:+.2f}")
    for scale in (4.0, 16.0, 32.0, 64.0):
        for inner in (0, 6):
            probe = _case({"step_rule": "proximal"})
            ilc = probe.ilc
            ilc.settings = dataclasses.replace(ilc.settings, inner_iterations=inner)
            update = ilc.update(lap.trajectory, lap.reference, x0)  # sets h_ref, scale 1
            ilc.step.scale, ilc.step.last = scale, None
            update = ilc.update(lap.trajectory, lap.reference, x0)
            lin, model, flown = _fly(probe, judge, update, lap, x0)
            if inner:  # what the update predicts: the model flying the next feedforward
                lin = update.predicted_objective - update.nominal_objective
            weight = float(update.du_weight[0]) if update.du_weight is not None else math.nan
            print(f"proximal h = {weight:7.2f} /rad^2, {inner} inner: {lin:+.3f} "
                  f"{model:+.3f} {flown:+.3f} {flown / lin:+.2f} "
                  f"(|du| max {np.degrees(np.abs(update.lp.du)).max():.1f} deg, "
                  f"update {update.total_ms:.0f} ms)")


if __name__ == "__main__":
    main()
