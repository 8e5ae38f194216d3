"""What the update's LP sees of the better lap (docs/robustness.md, "What the LP sees of the
better lap", issue 9).

Flies a run (``flexilc run``'s configuration, here issue 9's moderate actuator) and keeps
the last update's LP as FlexibleTimeILC builds it (``Ad, Bd``, the lap on the path grid,
the objective's weights with the end's value, the one-sided bounds, the proximal weight and
the box, the first solution). It then solves the best-lap problem within a tube of r about
the last lap (as benchmarks/local_optimum.py, phases at the closest box passes) and maps
that lap onto the LP's decision variable: its positions projected onto the lap's reference
path give its s, and ``du_q = u_ocp(s_q+1/2) - u^k_q`` (its applied set-point ``psi + tau_psi
omega`` minus the lap's received one on the path steps). For that ``du`` it prints:

* the LP's predicted objective change (the linear gain, the end's value included), the
  proximal penalty ``sum h du^2 / 2`` and the slack cost of the soft boxes, against the
  LP's own solution;
* every LP row it violates (waypoint boxes at the grid node ``s_w``, final heading) with the
  linear prediction and with the OCP lap's own state at that node, and the column bounds it
  passes (one-sided saturation, input-change box, feedforward-change limit), by how much;
* the nonlinear rollout through the actuator (``path_rollout``, as the inner iterations
  fly it): its objective change and its distance from the OCP lap and from the linear
  prediction.

    python benchmarks/lp_direction.py examples/robustness_known_actuator.toml --laps 100 \\
        --out RUN --set ... --ocp-set ... --radii 0.05 0.25 [--capture FILE]

``--capture FILE`` pickles the update (reused when the file exists: no new run).
"""

from __future__ import annotations

import argparse
import dataclasses
import pickle
import warnings
from pathlib import Path

import numpy as np

from flexilc.cases.awe.optimal_model import DegenerateOptimumWarning, awe_optimal_problem
from flexilc.cases.awe.tube import dense_lap
from flexilc.config import load_config
from flexilc.core import Feedforward, FlexibleTimeILC, NodeTube, solve_optimal_lap
from flexilc.core.inner_iteration import path_rollout, stage_points
from flexilc.core.lifting import propagate
from flexilc.core.projection import track_path_positions
from flexilc.optimum import _run_guess, optimal_lap_ear
from flexilc.runner import run_to_folder

_ARGS = ("Ad", "Bd", "x_nodes", "u_steps", "dx0", "method", "u_feedforward", "Ad_free")


def capture_last_update(config, out: Path) -> dict:
    """Fly ``config`` into ``out`` and keep the last update's LP (its last solve before the
    inner iterations, i.e. with the refined start deviation) and the inner iterations'
    inputs."""
    state: dict = {}
    solve_step, inner = FlexibleTimeILC._solve_step, FlexibleTimeILC._inner

    def keep_solve(self, weight, limit, *args, factor=1.0, **kwargs):
        if factor == 1.0 and kwargs.get("du_offset") is None:  # the update's own solves
            state["solve"] = dict(zip(_ARGS, args, strict=False)) | {
                "weight": weight, "limit": limit, "row_shift": self._row_shift, **kwargs}
        return solve_step(self, weight, limit, *args, factor=factor, **kwargs)

    def keep_inner(self, lap, path, x_nodes, x_steps, u_steps, first, dx0, objective,
                   u_feedforward, limit, weight, step_times, end_weight=None):
        state["inner"] = {"lap": lap, "path": path, "x_steps": x_steps, "first": first,
                          "objective": objective, "end_weight": end_weight}
        state["first_solve"] = dict(state["solve"])
        state.setdefault("gains", []).append(first.objective)
        return inner(self, lap, path, x_nodes, x_steps, u_steps, first, dx0, objective,
                     u_feedforward, limit, weight, step_times, end_weight)

    FlexibleTimeILC._solve_step, FlexibleTimeILC._inner = keep_solve, keep_inner
    try:
        outcome = run_to_folder(config, out, how="overwrite")
    finally:
        FlexibleTimeILC._solve_step, FlexibleTimeILC._inner = solve_step, inner
    gains = np.asarray(state["gains"])
    print(f"run {out}: {outcome.result.n_laps} laps; the first solve's predicted gain at "
          "updates 1, 10, 20, ...: " + ", ".join(f"{g:+.3f}" for g in gains[[0, *range(9, len(
              gains), 10)]]) + f"; laps 40-100: {gains[39:].min():+.3f}..{gains[39:].max():+.3f}")
    return {"solve": state["first_solve"], **state["inner"], "gains": gains}


def ocp_lap(config, case, run: Path, radius: float, intervals: int = 200):
    """The best lap within ``radius`` of the run's last lap at every node (as
    benchmarks/local_optimum.py's default: phases at the closest box passes)."""
    import sys
    sys.path.insert(0, str(Path(__file__).parent))
    from local_optimum import _closest_pass_guess

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DegenerateOptimumWarning)
        problem = awe_optimal_problem(case, "continuous", "ear", intervals)
    guess, _ = _closest_pass_guess(run, problem, case, _run_guess(problem, case, run))
    tube = NodeTube(guess.state[:, :2], (0, 1), radius, f"tube {radius:g} m")
    return solve_optimal_lap(dataclasses.replace(problem, tubes=(tube,)), guess)


def _functionals(ilc, solve):
    """The LP's objective and region-row coefficients on du, and their offsets."""
    lp = ilc.lp
    lp._set_objective(solve["objective_weights"])
    lp._row_shift_now = lp._check_row_shift(solve.get("row_shift"), "adjoint")
    weights, nominal_rows = lp._row_weights_and_values(solve["x_nodes"])
    coeff_u, coeff_0 = lp._functionals(solve["Ad"], solve["Bd"], "adjoint", weights)
    if solve["Ad_free"] is not None:
        coeff_0 = lp._functionals(solve["Ad_free"], solve["Bd"], "adjoint", weights)[1]
    dx0 = np.zeros(ilc.plant.n_states) if solve["dx0"] is None else solve["dx0"]
    free = coeff_0 @ dx0
    return coeff_u, free, nominal_rows + free[1:], dx0


def _columns(ilc, solve):
    """The du columns' bounds of that solve: (box and feedforward change), (one-sided)."""
    lp = ilc.lp
    lp._du_limit_now, lp._du_step_now = solve["limit"], (None, None)
    lo, hi = lp._input_columns(solve["u_steps"], solve["u_feedforward"])
    return (lo, hi), (solve.get("du_lower"), solve.get("du_upper"))


def evaluate_direction(ilc, cap: dict, du: np.ndarray, x_ocp: np.ndarray) -> dict:
    """The LP's view of the step ``du`` (N, m), and the model's rollout of it."""
    solve, plant, lp = cap["solve"], ilc.plant, ilc.lp
    coeff_u, free, row_offset, dx0 = _functionals(ilc, solve)
    flat = du.ravel()
    wu = lp._wu_flat
    gain = float(coeff_u[0] @ flat + wu @ flat)
    rows = coeff_u[1:] @ flat + row_offset
    lower, upper = lp._all_lower(), lp._all_upper()
    excess = np.maximum(rows - upper, lower - rows)
    ocp_rows = lp._row_weights_and_values(x_ocp)[1]
    ocp_excess = np.maximum(ocp_rows - upper, lower - ocp_rows)
    h = solve["weight"]
    penalty = 0.0 if h is None else float(0.5 * np.sum(np.asarray(h) * du ** 2))
    (lo, hi), (one_lo, one_hi) = _columns(ilc, solve)
    box_over = np.maximum(flat - hi, lo - flat)
    one_over = np.zeros_like(flat)
    if one_lo is not None:
        one_over = np.maximum(flat - np.asarray(one_hi).ravel(),
                              np.asarray(one_lo).ravel() - flat)
    # the model's rollout through the actuator, as the inner iterations fly a step
    ds, N = ilc.settings.ds, ilc.settings.n_steps
    points = stage_points(N, ds)
    lap = cap["lap"]
    from flexilc.core.lap import interpolate, interpolation_weights
    i, w = interpolation_weights(lap.path_position, points.ravel())
    lap_inputs = interpolate(lap.input, i, w).reshape(points.shape + (plant.n_inputs,))
    u_steps, x_nodes = solve["u_steps"], solve["x_nodes"]
    flown = Feedforward(u_steps + du, 0.5 * ds, ds,
                        ilc.settings.feedforward_interpolation)(points)
    path, actuator = cap["path"], ilc.actuator
    base, _ = path_rollout(plant, path, x_nodes[0], u_steps, ds, lap_inputs, actuator)
    nodes, _ = path_rollout(plant, path, x_nodes[0] + dx0, u_steps + du, ds, flown, actuator)
    x_try = x_nodes + (nodes - base)
    value = _value(ilc, cap, x_nodes, u_steps)
    value_try = _value(ilc, cap, x_try, u_steps + du) if np.isfinite(x_try).all() else np.nan
    value_ocp = _value(ilc, cap, x_ocp, u_steps + du)
    linear = x_nodes + propagate(solve["Ad"], solve["Bd"], du, dx0)
    pos = list(plant.position_indices)
    return {"gain": gain + float(free[0]), "gain_du": gain, "penalty": penalty,
            "slack_cost": float(lp._penalty * np.sum(np.maximum(excess, 0.0))),
            "rows": rows, "excess": excess, "ocp_excess": ocp_excess,
            "box_over": box_over.reshape(du.shape), "one_over": one_over.reshape(du.shape),
            "rollout_gain": value_try - value, "ocp_gain": value_ocp - value,
            "rollout_vs_ocp_m": float(np.max(np.linalg.norm(x_try[:, pos] - x_ocp[:, pos],
                                                            axis=1))),
            "linear_vs_ocp_m": float(np.max(np.linalg.norm(linear[:, pos] - x_ocp[:, pos],
                                                           axis=1))),
            "rollout_vs_linear_m": float(np.max(np.linalg.norm(x_try[:, pos] - linear[:, pos],
                                                               axis=1))),
            "x_try": x_try, "linear": linear}


def _value(ilc, cap, x, u) -> float:
    """The inner iterations' value of a lap on the grid: the objective and the end's worth."""
    value = ilc.problem.objective.linearize(ilc.plant, cap["path"], ilc.s_nodes, x, u).value
    end = cap["end_weight"]
    if end is not None:
        value += float(end @ (x[-1] - cap["solve"]["x_nodes"][-1]))
    return float(value)


def map_onto_grid(ilc, cap: dict, case, result) -> tuple[np.ndarray, np.ndarray]:
    """The OCP lap's applied set-point change on the LP's path steps and its states at the
    LP's nodes, by projecting its dense positions onto the lap's reference path."""
    _, X, u, _ = dense_lap(case, result)
    path = cap["path"]
    s = track_path_positions(path, X[:, :2], 0.0)
    if np.any(np.diff(s) <= 0):
        raise RuntimeError("the OCP lap's projection onto the reference path folds back")
    u_grid = np.interp(ilc.s_steps, s, u)[:, None]
    x_grid = np.column_stack([np.interp(ilc.s_nodes, s, X[:, j]) for j in range(X.shape[1])])
    return u_grid - cap["solve"]["u_steps"], x_grid


def _report(name: str, ilc, cap: dict, du: np.ndarray, x_ocp: np.ndarray, ear=None) -> None:
    lp = ilc.lp
    ev = evaluate_direction(ilc, cap, du, x_ocp)
    print(f"\n== {name}: |du| max {np.degrees(np.abs(du).max()):.2f} deg, rms "
          f"{np.degrees(np.sqrt(np.mean(du ** 2))):.2f} deg" + (f", OCP EAR {ear:.4f}" if ear
                                                                else ""))
    print(f"LP linear gain {ev['gain_du']:+.5f} (with the start's free response "
          f"{ev['gain']:+.5f}); proximal penalty {ev['penalty']:.5f}; slack cost of the rows "
          f"it violates {ev['slack_cost']:.5f}; net LP objective "
          f"{ev['gain_du'] - ev['penalty'] - ev['slack_cost']:+.5f}")
    print(f"value change of the lap on the grid: OCP lap {ev['ocp_gain']:+.5f}, model rollout "
          f"of du through the actuator {ev['rollout_gain']:+.5f}")
    print(f"positions: linear vs OCP {ev['linear_vs_ocp_m']:.3f} m, rollout vs OCP "
          f"{ev['rollout_vs_ocp_m']:.3f} m, rollout vs linear {ev['rollout_vs_linear_m']:.3f} m")
    print("row, value (linear), lower, upper, excess linear (m|rad), excess of the OCP lap's "
          "state at the node")
    lower, upper = lp._all_lower(), lp._all_upper()
    for r, label in enumerate(lp.row_names):
        print(f"  {label:24s} {ev['rows'][r]:+9.4f} [{lower[r]:+8.4f}, {upper[r]:+8.4f}] "
              f"{ev['excess'][r]:+8.4f} {ev['ocp_excess'][r]:+8.4f}")
    for what, over in (("box/ff-change columns", ev["box_over"]),
                       ("one-sided columns", ev["one_over"])):
        bad = np.flatnonzero(over[:, 0] > 1e-9)
        print(f"{what}: {len(bad)} steps past, worst {np.degrees(over.max()):.3f} deg"
              + (f" at steps {_ranges(bad)}" if len(bad) else ""))
    first = cap["first"]
    print(f"the LP's own first solution: objective {first.objective:+.5f}, |du| max "
          f"{np.degrees(np.abs(first.du).max()):.3f} deg")


def resolve(ilc, cap: dict, widen: dict[str, float] | None = None, one_sided: bool = True,
            weight_factor: float = 1.0):
    """The update's first solve again with rows widened (row name -> metres each side), the
    one-sided bounds dropped, or the proximal weight scaled: what each restriction costs."""
    lp, solve = ilc.lp, dict(cap["solve"])
    lower, upper = lp._row_lower.copy(), lp._row_upper.copy()
    for r, name in enumerate(lp.row_names):
        extra = (widen or {}).get(name, 0.0)
        lp._row_lower[r], lp._row_upper[r] = lower[r] - extra, upper[r] + extra
    try:
        args = [solve[k] for k in _ARGS]
        weight = solve["weight"] if solve["weight"] is None else solve["weight"] * weight_factor
        kwargs = {k: solve[k] for k in ("objective_weights", "step_times", "row_shift")
                  if k in solve}
        if one_sided:
            kwargs |= {k: solve[k] for k in ("du_lower", "du_upper") if k in solve}
        result = lp.solve(*args, du_limit=solve["limit"], du_weight=weight, **kwargs)
    finally:
        lp._row_lower[:], lp._row_upper[:] = lower, upper
    return result


def rows_moved(ilc, cap: dict, shift: int):
    """The first solve with the waypoint rows of s = 0.25, 0.5, 0.75 at node q_w + shift
    (the lap's end, s = 1, and the heading window stay)."""
    lp = ilc.lp
    q0 = lp._row_q.copy()

    def place(q):
        lp._row_q[:] = q
        lp._weights[:, :, 1:] = 0.0
        for r, (node, state) in enumerate(zip(lp._row_q, lp._row_state, strict=True)):
            lp._weights[node, state, r + 1] = 1.0

    moved = q0.copy()
    moved[:6] += shift
    place(moved)
    try:
        return resolve(ilc, cap)
    finally:
        place(q0)


def along_track_widening(ilc, cap: dict, fraction: float):
    """The first solve with each inner waypoint's box widened by the lap's own track
    segment of +-``fraction`` of a node spacing (the box's x row by ``a |t_x|``, y by ``a
    |t_y|``), and the normal component ``|n . (p - c)| / (|n_x| tol_x + |n_y| tol_y)`` of
    its linear prediction: > 1 where the widened box alone lets the lap miss the box and
    its segment (the row a sound version would add)."""
    x, lp = cap["solve"]["x_nodes"], ilc.lp
    lower, upper = lp._row_lower, lp._row_upper
    widen, normal = {}, []
    for r in range(0, 6, 2):
        q = int(lp._row_q[r])
        d = x[q + 1, :2] - x[q - 1, :2]
        half, t = fraction * np.linalg.norm(d) / 2, d / np.linalg.norm(d)
        widen[lp.row_names[r]], widen[lp.row_names[r + 1]] = half * abs(t[0]), half * abs(t[1])
        centre = 0.5 * (lower[r:r + 2] + upper[r:r + 2])
        tol = 0.5 * (upper[r:r + 2] - lower[r:r + 2])
        n = np.array([-t[1], t[0]])
        normal.append((q, n, centre, float(np.abs(n) @ tol)))
    result = resolve(ilc, cap, widen=widen)
    pred = x + result.dx
    return result, [float(n @ (pred[q, :2] - c)) / b for q, n, c, b in normal]


def _ranges(idx: np.ndarray) -> str:
    out, start = [], idx[0]
    for a, b in zip(idx, np.append(idx[1:], -10), strict=True):
        if b != a + 1:
            out.append(f"{start}" if start == a else f"{start}-{a}")
            start = b
    return ",".join(out)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("config")
    parser.add_argument("--laps", type=int, default=100)
    parser.add_argument("--out", required=True, help="the run folder")
    parser.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE")
    parser.add_argument("--ocp-set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                        help="more settings of the best-lap problem only (its constraints)")
    parser.add_argument("--radii", type=float, nargs="+", default=[0.05, 0.25])
    parser.add_argument("--relax", action="store_true",
                        help="also re-solve the first LP with restrictions lifted")
    parser.add_argument("--capture", help="pickle of the last update (reused if it exists)")
    args = parser.parse_args()
    config = load_config(args.config, args.set, args.laps, None)
    capture = Path(args.capture) if args.capture else None
    if capture is not None and capture.is_file():
        with capture.open("rb") as f:
            cap = pickle.load(f)
    else:
        cap = capture_last_update(config, Path(args.out))
        if capture is not None:
            with capture.open("wb") as f:
                pickle.dump(cap, f)
    from flexilc.runner import build_run
    case = build_run(config)[0]
    ilc = case.ilc  # the updater's LP (its problem and grid; no state of the run)
    _report("the LP's own first solution", ilc, cap,
            np.asarray(cap["first"].du).reshape(cap["solve"]["u_steps"].shape),
            cap["solve"]["x_nodes"] + cap["first"].dx)
    if args.relax:
        x_rows = {"waypoint s=0.25 x0": 1.0, "waypoint s=0.75 x0": 1.0}
        y_rows = {"waypoint s=0.5 x1": 1.0, "waypoint s=1 x1": 1.0}
        every = {name: 1.0 for name in ilc.lp.row_names}
        print("\nthe first solve again (objective = the LP's linear gain, end valued):")
        for label, kw in (("as the update", {}), ("x rows at s=0.25, 0.75 off", {"widen": x_rows}),
                          ("y rows at s=0.5, 1 off", {"widen": y_rows}),
                          ("every row off", {"widen": every}),
                          ("one-sided bounds off", {"one_sided": False}),
                          ("rows and one-sided bounds off", {"widen": every, "one_sided": False}),
                          ("proximal weight / 10", {"weight_factor": 0.1}),
                          ("x rows off, weight / 10", {"widen": x_rows, "weight_factor": 0.1}),
                          ("every row off, weight / 10", {"widen": every, "weight_factor": 0.1})):
            r = resolve(ilc, cap, **kw)
            d = np.asarray(r.du).reshape(cap["solve"]["u_steps"].shape)
            rms = np.degrees(np.sqrt(np.mean(d ** 2)))
            print(f"  {label:32s} {r.status:8s} gain {r.objective:+.5f} |du| max "
                  f"{np.degrees(np.abs(d).max()):6.3f} deg rms {rms:.3f}")
        print("the waypoint rows at a neighbouring node (s = 0.25, 0.5, 0.75), and the lap's "
              "own box excess there (m, x and y):")
        x, lp = cap["solve"]["x_nodes"], ilc.lp
        for shift in (-4, -2, -1, 0, 1, 2, 4):
            r = rows_moved(ilc, cap, shift)
            q = lp._row_q[:6] + shift
            ex = np.maximum(lp._row_lower[:6] - x[q, lp._row_state[:6]],
                            x[q, lp._row_state[:6]] - lp._row_upper[:6])
            print(f"  shift {shift:+d}: {r.status} gain {r.objective:+.5f} |du| max "
                  f"{np.degrees(np.abs(r.du).max()):.3f} deg; excess {np.round(ex, 3)}")
        print("the inner boxes widened along the lap's track (no normal row):")
        for fraction in (0.25, 0.5, 1.0):
            r, ratio = along_track_widening(ilc, cap, fraction)
            print(f"  +-{fraction:g} node: gain {r.objective:+.5f} |du| max "
                  f"{np.degrees(np.abs(r.du).max()):.3f} deg; normal component / bound "
                  f"{np.round(ratio, 3)}")
    # the best-lap problem has the turn-rate rows (node rows): the boxes as in the OCP
    ocp_config = load_config(args.config, [*args.set, *args.ocp_set, "ilc.waypoint_rows=\"node\""],
                             args.laps, None)
    ocp_case = build_run(ocp_config)[0]
    for radius in args.radii:
        result = ocp_lap(ocp_config, ocp_case, Path(args.out), radius)
        du, x_ocp = map_onto_grid(ilc, cap, case, result)
        _report(f"OCP tube {radius:g} m ({result.status})", ilc, cap, du, x_ocp,
                optimal_lap_ear(case, result))


if __name__ == "__main__":
    main()
