"""The ceiling of issue 9's moderate scenarios: the best periodic lap of the plant as flown.

docs/robustness.md, "The ceiling with every moderate disturbance":

    flexilc robustness examples/robustness_actuator.toml --scenarios all,mismatch \
        --workers 2 --out DIR
    python benchmarks/ceiling_all.py DIR/robustness.csv          # the table (markdown)
    python benchmarks/ceiling_all.py --chain 0,10,1,1.02,1.04,1.0651
        # seed 0, 10 m: a wind continuation through the winds given, each solve started
        # from lap 1 and from the lap before ('all' moderate)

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

import numpy as np

from flexilc.cases.awe import DisturbanceParameters, disturbed_simulator
from flexilc.cases.awe.optimal_model import awe_optimal_problem
from flexilc.config import load_config
from flexilc.core import run_laps, solve_optimal_lap, track_path_positions
from flexilc.optimum import best_lap, optimal_lap_ear, replay_optimal_lap
from flexilc.robustness import scenario_disturbance
from flexilc.runner import build_run

CONTROLLER = "examples/robustness_actuator.toml"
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
    parser.add_argument("--scenarios", default="all,mismatch")
    parser.add_argument("--seeds", default="0,1,2")
    args = parser.parse_args()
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
