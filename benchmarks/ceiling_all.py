"""The ceiling of issue 9's moderate scenarios: the best periodic lap of the plant as flown.

docs/robustness.md, "The ceiling with every moderate disturbance":

    flexilc robustness examples/robustness_actuator.toml --scenarios all,mismatch \
        --workers 2 --out DIR
    python benchmarks/ceiling_all.py DIR/robustness.csv          # the table (markdown)
    python benchmarks/ceiling_all.py --chain 0,10,1,1.02,1.04,1.0651
        # seed 0, 10 m: a wind continuation through the winds given, each solve started
        # from lap 1 and from the lap before ('all' moderate)
    python benchmarks/ceiling_all.py --tube 1,2 --out DIR
        # "Is it a bound?": the tube controller (examples/robustness_tube.toml) flown in
        # the 'all' moderate world, its last laps flown again in the ceiling's calm world,
        # and the ceiling solved again from its learned lap (8 m and 10 m)

For each seed of the 'all' and the 'mismatch' moderate scenarios, ``flexilc optimum --mode
continuous`` (``best_lap``, objective EAR) on the plant the scenario flies: ``plant.tau_v_s``
and ``plant.tau_psi_s`` scaled by ``1 + mismatch``, ``plant.vmax_mps`` by ``1 +
mismatch_polar`` (the parametric polar is linear in vmax, so this is exactly the flown
plant's ``V_ss (1 + mismatch_polar)``, cases/awe/disturbance.py), and, with the actuator, the
saturation as the turn-rate cap ``heading_saturation_deg / tau_psi_flown`` and the rate limit
as ``constraints.heading_rate_max_deg_s``. The wind: the flown laps' own wind is measured
(the scenario flown again, its lap winds read), and the optimum is solved at ``w_0`` and
at the mean wind of the last 10 % of the laps (``plant.wind_mps`` and ``plant.vmax_mps``
both scaled by it: a crosswind kite's speed is proportional to the wind). Gusts, noise and
logging are left out: the ceiling is an upper bound. The problem is not convex: each solve
also starts from the laps of the narrower corridors and the other wind, and the last-laps
wind from a wind continuation (steps of 0.02 w_0 from the w_0 lap). Each optimum is
replayed in the closed loop (``best_lap``'s replay) and once more through the actuator (a
:class:`~flexilc.core.DisturbedSimulator` with the saturation and the rate limit only).
"""

from __future__ import annotations

import argparse
import csv
import math
from dataclasses import replace
from pathlib import Path

import numpy as np

from flexilc.cases.awe import (
    DisturbanceParameters,
    disturbed_simulator,
    energy_augmentation_ratio,
    flown_lap_metrics,
)
from flexilc.cases.awe.optimal_model import awe_optimal_problem
from flexilc.config import load_config
from flexilc.core import LapResult, LapStart, run_laps, solve_optimal_lap, track_path_positions
from flexilc.optimum import best_lap, optimal_lap_ear, replay_optimal_lap
from flexilc.robustness import scenario_disturbance
from flexilc.runner import build_run

CONTROLLER = "examples/robustness_actuator.toml"
TUBE_CONTROLLER = "examples/robustness_tube.toml"
TUBE_CORRIDORS = (8.0, 10.0)
CORRIDORS = {"all": (5.0, 7.5, 10.0), "mismatch": (0.0, 5.0, 7.5, 10.0)}
BASE = ["ilc.objective=\"ear\""]


def flown_overrides(d: DisturbanceParameters, corridor_m: float,
                    wind_factor: float = 1.0) -> list[str]:
    """``--set`` items of ``flexilc optimum`` for the plant a disturbance flies.

    Parameters
    ----------
    d : DisturbanceParameters
        The scenario's world (its mismatch and actuator are used).
    corridor_m : float
        ``constraints.corridor_m`` (0: none).
    wind_factor : float
        The wind as a multiple of ``w_0``; the polar scales with it.

    Returns
    -------
    list of str
    """
    p = load_config(None).params
    tau_psi = p.tau_psi_s * (1 + d.mismatch_tau_psi)
    sets = BASE + [f"plant.tau_v_s={p.tau_v_s * (1 + d.mismatch_tau_v)!r}",
                   f"plant.tau_psi_s={tau_psi!r}",
                   f"plant.vmax_mps={p.vmax_mps * (1 + d.mismatch_polar) * wind_factor!r}",
                   f"plant.wind_mps={p.wind_mps * wind_factor!r}",
                   f"constraints.corridor_m={corridor_m!r}"]
    if d.heading_saturation_deg:
        sets.append(f"constraints.turn_rate_max_rad_s="
                    f"{math.radians(d.heading_saturation_deg) / tau_psi!r}")
    if d.heading_rate_max_deg_s:
        sets.append(f"constraints.heading_rate_max_deg_s={d.heading_rate_max_deg_s!r}")
    return sets


def flown_plant_error(d: DisturbanceParameters, wind_factor: float = 1.0,
                      samples: int = 200) -> float:
    """Largest difference between the dynamics of the case built from
    :func:`flown_overrides` and those of the plant the disturbed simulator flies.

    Parameters
    ----------
    d : DisturbanceParameters
        The world (its mismatch; at ``wind_factor`` != 1 a steady wind level of that
        factor, which the disturbed simulator flies as its polar scale).
    wind_factor : float
        The wind as a multiple of ``w_0``.
    samples : int
        Random states and inputs compared.

    Returns
    -------
    float
        ``max |f_overrides(x, u) - f_flown(x, u)|`` over the samples and the states.
    """
    from flexilc.cases.awe import awe_flown_plant, build_awe_case

    nominal = build_awe_case(load_config(None).params)
    p = nominal.params
    flown = awe_flown_plant(nominal.polar, p.tau_v_s * (1 + d.mismatch_tau_v),
                            p.tau_psi_s * (1 + d.mismatch_tau_psi),
                            (1 + d.mismatch_polar) * wind_factor)
    reproduced = build_awe_case(load_config(None, flown_overrides(d, 0.0, wind_factor)).params)
    rng = np.random.default_rng(0)
    x = np.column_stack([rng.uniform(-30, 30, samples), rng.uniform(-10, 10, samples),
                         rng.uniform(2, 15, samples), rng.uniform(-7, 7, samples)])
    u = rng.uniform(-7, 7, (samples, 1))
    return float(max(np.abs(reproduced.plant.dynamics(x[i], u[i])
                            - flown.dynamics(x[i], u[i])).max() for i in range(samples)))


def lap_winds(scenario: str, seed: int, laps: int = 100) -> tuple[np.ndarray, np.ndarray]:
    """The scenario flown as ``flexilc robustness`` flies it: each lap's mean wind and EAR.

    Parameters
    ----------
    scenario : str
        'all' or 'mismatch' (moderate).
    seed : int
        Seed of the world.
    laps : int
        Laps.

    Returns
    -------
    wind, ear : ndarray
        Per lap: the mean wind (m/s, gusts included: what the EAR uses) and the EAR.
    """
    from flexilc.cases.awe import flown_lap_metrics

    config = load_config(CONTROLLER)
    d = scenario_disturbance(scenario, "moderate", seed)
    config = replace(config, laps=laps, mode="continuous", seed=seed, disturbance=d)
    case, simulator, ilc = build_run(config)
    wind, ear = [], []

    def on_lap(lap):
        info = getattr(lap.trajectory, "info", {}) or {}
        wind.append(info.get("wind_mps", case.params.wind_mps))
        ear.append(flown_lap_metrics(case, lap).ear)

    run_laps(simulator, ilc, case.initial_reference, case.initial_state, laps, "continuous",
             on_lap, keep_laps=1, on_update_error=config.on_update_error)
    return np.array(wind), np.array(ear)


def actuator_replay(result, d: DisturbanceParameters) -> dict | None:
    """The optimal lap replayed through the scenario's actuator (None without one)."""
    if not (d.heading_rate_max_deg_s or d.heading_saturation_deg):
        return None
    world = DisturbanceParameters(heading_rate_max_deg_s=d.heading_rate_max_deg_s,
                                  heading_saturation_deg=d.heading_saturation_deg)
    case = replace(result.case, simulator=disturbed_simulator(result.case, world, 0))
    return replay_optimal_lap(case, result.solution)


def solve_cell(config, starts: list, replay: bool = True) -> tuple:
    """The best periodic EAR lap of one configuration, from lap 1 and from other laps.

    Parameters
    ----------
    config : RunConfig
        The plant as flown, its corridor and rows.
    starts : list of OptimalLapResult
        Solutions of neighbouring settings (a narrower corridor, another wind) to start
        from as well: the problem is not convex, and from lap 1 alone a wider corridor
        ended below a narrower one.
    replay : bool
        Replay the best lap in the closed loop (``result.replay``; None without).

    Returns
    -------
    result : OptimumResult
        ``best_lap``'s (from lap 1), its ``solution``, ``ear`` and ``replay`` replaced by
        the best start's.
    start : str
        Which start won ('lap 1' or the index into ``starts``).
    """
    result = best_lap(config, "continuous", "ear", refine=False, replay=False)
    case = result.case
    problem = awe_optimal_problem(case, "continuous", "ear", result.grid_n)
    best, ear, start = result.solution, result.ear, "lap 1"
    for i, other in enumerate(starts):
        guess = other.guess()
        if guess.sigma is None:
            guess.sigma = track_path_positions(case.path, guess.state[:, :2], 0.0, window=0.05)
        solved = solve_optimal_lap(problem, guess)
        solved_ear = optimal_lap_ear(case, solved)
        if solved.success and solved_ear > ear:
            best, ear, start = solved, solved_ear, str(i)
    result = replace(result, solution=best, ear=ear, ipopt_status=best.status,
                     lap_time_s=best.lap_time,
                     replay=replay_optimal_lap(case, best) if replay else None)
    return result, start


def wind_continuation(d: DisturbanceParameters, corridor_m: float, result, factor: float):
    """The lap at ``factor w_0`` reached from ``result``'s lap in wind steps of 0.02 w_0.

    Parameters
    ----------
    d : DisturbanceParameters
        The world.
    corridor_m : float
        The corridor.
    result : OptimumResult
        The lap to start from (its wind below ``factor``).
    factor : float
        The target wind, a multiple of ``w_0``.

    Returns
    -------
    OptimalLapResult
        The lap at the last step below ``factor`` (a start for the solve at ``factor``):
        measured, seed 0 at 10 m, every solve at 1.065 w_0 from the laps of the table
        ended at EAR 9.08 (a 25 s lap), from this one at 11.27.
    """
    p = result.case.params
    last = result.solution
    steps = np.arange(p.wind_mps / load_config(None).params.wind_mps + 0.02, factor - 1e-9,
                      0.02)
    for mid in steps:
        step, _ = solve_cell(load_config(None, flown_overrides(d, corridor_m, float(mid))),
                             [last], replay=False)
        last = step.solution
    return last


def calm_world(d: DisturbanceParameters, wind_factor: float) -> DisturbanceParameters:
    """The ceiling's world: ``d``'s mismatch and actuator in a steady wind ``wind_factor w_0``.

    No gusts, walk, noise or logging. A steady wind ``f w_0`` is the flown polar scaled by
    ``(1 + mismatch_polar) f`` (:class:`~flexilc.cases.awe.disturbance.WindSchedule`), so it
    is given as that polar mismatch; a lap's EAR is then taken with the wind ``f w_0``
    (:func:`calm_lap_ear`).

    Parameters
    ----------
    d : DisturbanceParameters
        The scenario's world.
    wind_factor : float
        The steady wind as a multiple of ``w_0``.

    Returns
    -------
    DisturbanceParameters
    """
    return DisturbanceParameters(mismatch_tau_v=d.mismatch_tau_v,
                                 mismatch_tau_psi=d.mismatch_tau_psi,
                                 mismatch_polar=(1 + d.mismatch_polar) * wind_factor - 1,
                                 heading_rate_max_deg_s=d.heading_rate_max_deg_s,
                                 heading_saturation_deg=d.heading_saturation_deg)


def calm_lap_ear(case, simulator, reference, start: LapStart, wind_factor: float,
                 laps: int = 1) -> tuple[float, float]:
    """Fly a reference in a calm world ``laps`` times, each lap from the last one's end.

    Parameters
    ----------
    case : AWECase
        The controller's case (its path and ``w_0``).
    simulator : DisturbedSimulator
        ``disturbed_simulator(case, calm_world(d, wind_factor))``.
    reference : Reference
        The feedforward and path flown.
    start : LapStart
        Where the first lap starts.
    wind_factor : float
        The calm world's wind as a multiple of ``w_0`` (the EAR's wind).
    laps : int
        Laps flown with the same reference.

    Returns
    -------
    ear, offset : float
        The last lap's EAR (eq. 34, wind ``wind_factor w_0``) and its largest distance from
        the nominal path (m, laps.csv's ``max_nominal_offset_m``).
    """
    here = start
    for _ in range(laps):
        tr = simulator.simulate_lap(here.state, reference, here.s_guess, here.lead_in)
        here = LapStart(tr.state[-1], float(tr.path_position[-1]) - 1.0,
                        (tr.state[-2], tr.input[-2]))
    flown = tr.flown if getattr(tr, "flown", None) is not None else tr
    rows = slice(flown.n_lead_in, None)
    ear = energy_augmentation_ratio(flown.time[rows], flown.state[rows, 2],
                                    case.params.wind_mps * wind_factor)
    offset = flown_lap_metrics(case, LapResult(0, tr, reference, None)).max_nominal_offset_m
    return float(ear), float(offset)


def fly_tube(seed: int, out: Path, laps: int = 100, tail: int = 10) -> dict:
    """The tube controller in the 'all' moderate world, as ``flexilc robustness`` flies it.

    Writes ``out/trajectories.csv`` (the last lap as flown, true states: a start for
    ``best_lap(init=out)``) and ``out/laps.csv`` (lap, EAR, lap mean wind, wind level,
    max_nominal_offset_m, tube_update). Each of the last ``tail`` laps' references is flown
    again from the same start in the calm world at that lap's wind level and at the tail's
    mean wind (:func:`calm_world`), and lap 1's at ``w_0``.

    Parameters
    ----------
    seed : int
        Seed of the world.
    out : Path
        Folder written.
    laps, tail : int
        Laps flown; laps of the tail (``ear_last``'s).

    Returns
    -------
    dict
        Per-lap arrays and the calm numbers (keys as printed by :func:`main`).
    """
    config = load_config(TUBE_CONTROLLER)
    d = scenario_disturbance("all", "moderate", seed)
    config = replace(config, laps=laps, mode="continuous", seed=seed, disturbance=d)
    case, simulator, ilc = build_run(config)
    rows, kept = [], []
    start = {"here": LapStart(case.initial_state)}

    def on_lap(lap):
        m = flown_lap_metrics(case, lap)
        info = getattr(lap.trajectory, "info", {}) or {}
        tube = getattr(lap.update, "tube", None)
        rows.append((lap.index, m.ear, info.get("wind_mps", case.params.wind_mps),
                     info.get("wind_level_mps", case.params.wind_mps),
                     m.max_nominal_offset_m, int(bool(getattr(tube, "used", False)))))
        if lap.index == 1 or lap.index > laps - tail:
            kept.append((lap, start["here"]))
        if lap.next_start is not None:
            start["here"] = lap.next_start

    result = run_laps(simulator, ilc, case.initial_reference, case.initial_state, laps,
                      "continuous", on_lap, keep_laps=1,
                      on_update_error=config.on_update_error)
    out.mkdir(parents=True, exist_ok=True)
    table = np.array(rows)
    np.savetxt(out / "laps.csv", table, delimiter=",", comments="",
               header="lap,ear,wind_mps,wind_level_mps,max_nominal_offset_m,tube_update",
               fmt=["%d", "%.6f", "%.6f", "%.6f", "%.4f", "%d"])
    last = result.laps[-1].trajectory
    flown = last.flown if getattr(last, "flown", None) is not None else last
    sel = flown.in_lap
    block = np.column_stack([np.full(sel.stop - sel.start, laps), flown.time[sel],
                             flown.path_position[sel], flown.state[sel], flown.input[sel, 0]])
    np.savetxt(out / "trajectories.csv", block, delimiter=",", comments="",
               header="lap,t_s,s,rx_m,ry_m,v_mps,psi_rad,u_rad", fmt="%.10g")
    w0 = case.params.wind_mps
    mean_factor = float(table[-tail:, 2].mean() / w0)
    calm_mean = disturbed_simulator(case, calm_world(d, mean_factor), seed)
    lap1, lap1_start = kept[0]
    calm_first = calm_lap_ear(case, disturbed_simulator(case, calm_world(d, 1.0), seed),
                              lap1.reference, lap1_start, 1.0)[0]
    at_level, at_mean, offsets = [], [], []
    for lap, here in kept[1:]:
        level = lap.trajectory.info["wind_level_mps"] / w0
        at_level.append(calm_lap_ear(case, disturbed_simulator(case, calm_world(d, level),
                                                               seed),
                                     lap.reference, here, level)[0])
        ear, offset = calm_lap_ear(case, calm_mean, lap.reference, here, mean_factor)
        at_mean.append(ear)
        offsets.append(offset)
    last_lap, last_start = kept[-1]
    periodic, periodic_offset = calm_lap_ear(case, calm_mean, last_lap.reference, last_start,
                                             mean_factor, laps=5)
    return dict(table=table, laps_flown=result.n_laps, mean_factor=mean_factor,
                ear_first=float(table[0, 1]), ear_last=float(table[-tail:, 1].mean()),
                calm_first=calm_first, calm_at_level=float(np.mean(at_level)),
                calm_at_mean=float(np.mean(at_mean)), calm_offset=float(max(offsets)),
                periodic=periodic, periodic_offset=periodic_offset, d=d)


def tube_check(seed: int, out: Path, corridors=TUBE_CORRIDORS) -> None:
    """Print the "Is it a bound?" numbers of one seed (docs/robustness.md).

    Parameters
    ----------
    seed : int
        Seed of the world.
    out : Path
        The run's folder (``out/seed<seed>``).
    corridors : tuple of float
        Corridors of the ceiling solved again from the learned lap.
    """
    run_dir = out / f"seed{seed}"
    r = fly_tube(seed, run_dir)
    t, w0 = r["table"], load_config(None).params.wind_mps
    f = r["mean_factor"]
    print(f"seed {seed}: {r['laps_flown']} laps; ear_first {r['ear_first']:.3f} (lap 1 wind "
          f"{t[0, 2] / w0:.4f} w_0; calm at w_0 {r['calm_first']:.3f}); ear_last "
          f"{r['ear_last']:.3f} (gain {100 * (r['ear_last'] / r['ear_first'] - 1):.2f} %), "
          f"last 10 laps' wind {f:.4f} w_0", flush=True)
    print(f"  max_nominal_offset_m: last 10 laps {t[-10:, 4].min():.2f}-{t[-10:, 4].max():.2f}, "
          f"laps 50-100 max {t[49:, 4].max():.2f}; tube updates {int(t[:, 5].sum())}")
    print(f"  the last 10 laps' references in the calm world: at each lap's wind level "
          f"{r['calm_at_level']:.3f}, at the mean wind {r['calm_at_mean']:.3f} (max offset "
          f"{r['calm_offset']:.2f} m); lap 100's 5 laps periodic {r['periodic']:.3f} "
          f"(offset {r['periodic_offset']:.2f} m)", flush=True)
    solved: list = []
    for corridor in sorted(corridors):
        config = load_config(None, flown_overrides(r["d"], corridor, f))
        result = best_lap(config, "continuous", "ear", init=run_dir, refine=False,
                          replay=False)
        # also from the narrower corridors' laps (feasible here: the problem is not convex)
        # and from best_lap's (the learned lap's when it won): the best of every start
        chained, start = solve_cell(config, [x.solution for x in solved] + [result.solution],
                                    replay=True)
        if start == str(len(solved)):
            start = "the learned lap" if result.init == "run" else "lap 1, solved again"
        elif start != "lap 1":
            start = f"the {sorted(corridors)[int(start)]:g} m lap"
        solved.append(chained)
        print(f"  ceiling {corridor:g} m at {f:.4f} w_0: from lap 1 "
              f"{result.ear_from_nominal_init:.3f} ({result.status_from_nominal_init}), from "
              f"the learned lap {result.ear_from_run_init:.3f} ({result.status_from_run_init}), "
              f"best of these and the narrower corridors' laps {chained.ear:.3f} (from "
              f"{start}, lap time {chained.lap_time_s:.2f} s); replayed "
              f"{_replayed(chained.replay)}, through the actuator "
              f"{_replayed(actuator_replay(chained, r['d']))}", flush=True)


def _replayed(r: dict) -> str:
    if "error" in r:
        return "lost"
    return f"{r['ear']:.3f} ({r['max_distance_from_optimal_m']:.3f})"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("robustness_csv", nargs="?",
                        help="robustness.csv with the scenarios' ear_first")
    parser.add_argument("--chain", help="SEED,CORRIDOR,F1,F2,...: a wind continuation of "
                        "the 'all' moderate world instead of the table")
    parser.add_argument("--tube", help="SEEDS: the tube controller's check instead of the "
                        "table (needs --out)")
    parser.add_argument("--out", help="folder of --tube's runs")
    parser.add_argument("--corridors", default="8,10",
                        help="--tube: corridors (m) of the ceiling solved again")
    parser.add_argument("--scenarios", default="all,mismatch")
    parser.add_argument("--seeds", default="0,1,2")
    args = parser.parse_args()
    if args.tube:
        if not args.out:
            parser.error("--tube needs --out DIR")
        corridors = tuple(float(c) for c in args.corridors.split(","))
        for seed in args.tube.split(","):
            tube_check(int(seed), Path(args.out), corridors)
        return
    if args.chain:
        seed, corridor, *factors = args.chain.split(",")
        d = scenario_disturbance("all", "moderate", int(seed))
        last: list = []
        for i, factor in enumerate(factors):
            config = load_config(None, flown_overrides(d, float(corridor), float(factor)))
            result, start = solve_cell(config, last, replay=i == len(factors) - 1)
            last = [result.solution]
            print(f"seed {seed}, {float(corridor):g} m, {float(factor):.4f} w_0: EAR "
                  f"{result.ear:.3f} ({result.ipopt_status}, from "
                  f"{'lap 1' if start == 'lap 1' else 'the lap before'}, lap time "
                  f"{result.lap_time_s:.2f} s)", flush=True)
        print(f"replayed: {_replayed(result.replay)}; through the actuator: "
              f"{_replayed(actuator_replay(result, d))}")
        return
    if not args.robustness_csv:
        parser.error("give robustness.csv (or --chain)")
    rows = list(csv.DictReader(open(args.robustness_csv)))
    nominal = float(next(r for r in rows if r["scenario"] == "nominal")["ear_gain_pct"])
    w0 = load_config(None).params.wind_mps
    print(f"nominal learned gain {nominal:.2f} %")
    print("| scenario | seed | mismatch tau_v / tau_psi / polar | corridor (m) | wind (x w_0) | "
          "EAR_opt | lap time (s) | start | ear_first | ceiling gain % | / nominal gain | "
          "learned gain % | replay EAR (max distance m) | through the actuator: EAR (max "
          "distance m) |\n|---|---:|---|---:|---:|---:|---:|---|---:|---:|---:|---:|---|---|")
    for scenario in args.scenarios.split(","):
        for seed in (int(s) for s in args.seeds.split(",")):
            row = next(r for r in rows if r["scenario"] == scenario and r["level"] == "moderate"
                       and int(r["seed"]) == seed)
            ear_first, learned = float(row["ear_first"]), float(row["ear_gain_pct"])
            d = scenario_disturbance(scenario, "moderate", seed)
            wind, ear = lap_winds(scenario, seed)
            tail = max(1, int(round(0.1 * len(wind))))
            check = abs(ear[0] - ear_first) + abs(ear[-tail:].mean() - float(row["ear_last"]))
            print(f"<!-- {scenario} seed {seed}: lap 1 wind {wind[0] / w0:.4f} w_0, last "
                  f"{tail} laps {wind[-tail:].mean() / w0:.4f} w_0; flown again: EAR "
                  f"{ear[0]:.4f} / {ear[-tail:].mean():.4f} (robustness.csv differs by "
                  f"{check:.1e}) -->", flush=True)
            factors = sorted({1.0, round(float(wind[-tail:].mean() / w0), 4)})
            signs = " / ".join(f"{v:+.2f}" for v in (d.mismatch_tau_v, d.mismatch_tau_psi,
                                                      d.mismatch_polar))
            # narrow to wide (0 = no corridor, the widest): each cell also starts from
            # every lap solved before it
            corridors = sorted(CORRIDORS[scenario], key=lambda c: math.inf if c == 0 else c)
            solved: list = []
            for corridor in corridors:
                for factor in factors:
                    config = load_config(None, flown_overrides(d, corridor, factor))
                    starts = [r.solution for r in solved]
                    if factor > 1.0 and solved:
                        starts.append(wind_continuation(d, corridor, solved[-1], factor))
                    result, start = solve_cell(config, starts)
                    if start == str(len(solved)):
                        start = "wind continuation"
                    elif start != "lap 1":
                        r = solved[int(start)]
                        start = (f"{r.case.params.corridor_m:g} m, "
                                 f"{r.case.params.wind_mps / w0:.4f} w_0")
                    solved.append(result)
                    gain = 100 * (result.ear / ear_first - 1)
                    ra = actuator_replay(result, d)
                    print(f"| {scenario} | {seed} | {signs} | {corridor:g} | {factor:.4f} | "
                          f"{result.ear:.3f} | {result.lap_time_s:.2f} | {start} | "
                          f"{ear_first:.3f} | {gain:.1f} | {gain / nominal:.2f} | "
                          f"{learned:.1f} | {_replayed(result.replay)} | "
                          f"{_replayed(ra) if ra is not None else '-'} |", flush=True)


if __name__ == "__main__":
    main()
