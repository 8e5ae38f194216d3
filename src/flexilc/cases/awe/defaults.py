"""Parameters of the AWE case: Table I of the paper and the choices of docs/model.md."""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

from flexilc.core import STEP_RULES, ConfigurationError, TrustRegion

__all__ = ["AWEParameters"]

PATH_KINDS = ("figure8", "ellipse")
OBJECTIVES = ("speed_sum", "lap_time", "ear")

# Largest N = 1 / ds. Memory of a run grows with N (measured as peak RSS of `flexilc run`,
# 2026-12-15): building the case and flying 2 laps with their updates costs about 3.2 kB per
# path step over the ~0.17 GB the imports take (N = 1e5: 0.49 GB, 2e5: 0.81 GB, 4e5: 1.35 GB),
# and each further lap keeps about 0.7 kB per step (its reference, update and LP result;
# N = 5e4: 0.33 -> 0.36 GB from lap 2 to 3). A default 25-lap run at N = 100,000 therefore
# needs about 0.17 + 0.32 + 23 x 0.07 = 2.1 GB, at N = 10^6 about 20 GB; ds = 1e-7 (N = 10^7)
# reached 9.4 GB before its first update. The limit keeps every run within a few GB; the
# paper's N is 200 and the update is benchmarked to N = 1600.
MAX_PATH_STEPS = 100_000
# Largest max_lap_time_s / dt_s: the simulator allocates its lap arrays for that many steps
# (56 bytes a step), and every step flown costs ~0.2 kB while the run is kept and written
# (trajectories.csv: ~75 bytes a row). At the limit, a default 25-lap run with dt_s = 1.2e-4
# (the smallest step the default 120 s lap allows) peaked at 0.66 GB and wrote a 0.23 GB
# trajectories.csv; max_lap_time_s = 1e9 used to end in a MemoryError (2e11 steps). The
# default is 24,000.
MAX_LAP_STEPS = 1_000_000


@dataclass(frozen=True)
class AWEParameters:
    """Every parameter of the AWE case, with the paper's values as defaults.

    The defaults are Table I of the paper where it gives a value and the choices of docs/model.md
    where it leaves one open. Fields marked "not in the paper" are this project's additions.

    Parameters
    ----------
    path_kind : {'figure8', 'ellipse'}
        'figure8' (docs/model.md: y at twice the x frequency, as the text and Fig. 8 say) or
        'ellipse' (eq. (28) as printed, which traces an ellipse).
    width_m, height_m : float
        Overall path width W = 50 m and height H = 15 m (Table I, eq. (28)).
    vmax_mps : float
        Steady-state speed in level (crosswind) flight, V_ss = 10 m/s (Table I, Fig. 5).
    polar_a : float
        Polar shape in [0, 1) (docs/model.md, default 0.5): speed ``vmax (1 - a)`` straight up
        or down. A polar that peaks in level flight is what rewards flattening the figure-8.
    polar_k : float
        Climb/dive asymmetry in [0, 1) (docs/model.md, default 0): ``k > 0`` makes climbing
        slower than diving.
    polar_csv : str
        CSV table of ``heading_deg, speed_mps`` to use instead of the parametric polar
        (:class:`~flexilc.cases.awe.polar.TabulatedPolar`); it then replaces ``vmax_mps``,
        ``polar_a`` and ``polar_k``. Empty (default) for the parametric polar.
    tau_v_s : float
        Speed time constant tau_v = 1 s (Table I, eq. (27)).
    tau_psi_s : float
        Heading time constant tau_psi = 0.1 s (Table I, eq. (27)).
    wind_mps : float
        Wind speed v_wind = 4 m/s (Table I), perpendicular to the flight plane; enters only
        the EAR and PAR (eq. (34)).
    waypoints : tuple of float
        Waypoint path parameters S_w = {0.25, 0.5, 0.75, 1} (Table I, eq. (3)): strictly
        increasing, each in (0, 1] (a configuration also needs them on the path grid).
    tol_x_m, tol_y_m : float
        Half-widths Delta_x, Delta_y = 0.25 m of each waypoint box in x and y, around the
        nominal waypoint positions (Table I, eq. (30)).
    waypoint_margin_m : float
        Not in the paper, default 0.01 m: shrinks each box inside the LP only. The LP drives
        waypoints onto their box edges, and the linear prediction misses the next lap by up
        to a few millimetres, so without a margin about one lap in two ended a hair outside
        a box. Must be smaller than ``tol_x_m`` and ``tol_y_m``.
    final_heading_tol_deg : float
        Final allowable heading error Delta_psi = 25 deg about the nominal path's tangent at
        s = 1 (Table I, eq. (32)); in [0, 180] (a wider window allows every heading).
    final_heading_margin_deg : float
        Not in the paper, default 1 deg: narrows the final-heading window inside the LP only,
        as ``waypoint_margin_m`` shrinks the boxes. Without it 15 of 45 discrete laps ended
        outside +-25 deg once the window bound (from lap 31; worst -25.34 deg). Smaller than
        ``final_heading_tol_deg``.
    ff_change_lim_deg : float
        Not in the paper; 0 (default) for none. Bounds the change of the feedforward
        actually flown from one lap to the next, per path step (deg): ``du_lim_deg`` bounds
        the change of the applied input (feedforward plus feedback), and the next
        feedforward also moves by this lap's feedback.
    du_lim_deg : float
        Largest change of the input per path step per iteration, delta u_lim = 1 deg
        (Table I, eq. (31)).
    ds : float
        Path discretisation Delta_s = 0.005, so N = 200 path steps (Table I); N = 1 / ds at
        most ``MAX_PATH_STEPS`` = 100,000 (memory: about 2 GB for 25 laps there).
    lead : float
        Pure-pursuit target lead s_t = 0.02 in path variable (Table I, Section III.B);
        below 0.25.
    dt_s : float
        Integration step of the simulator, 0.005 s (not in the paper);
        ``max_lap_time_s / dt_s`` at most ``MAX_LAP_STEPS`` = 1,000,000.
    max_path_distance_m : float
        Not in the paper, default 10 m: the path counts as lost beyond this distance from
        it (a safety limit).
    max_lap_time_s : float
        Not in the paper, default 120 s: a lap taking longer counts as lost (a safety
        limit).
    final_heading_margin_deg, ff_change_lim_deg : float
        Not in the paper: see docs/model.md.
    objective : {'speed_sum', 'lap_time', 'ear'}
        What the LP improves. 'speed_sum' (default): eq. (29), the sum of the speed
        corrections over the path steps. 'lap_time': the lap time, linearised in the path
        domain (minimised). 'ear': the lap's energy augmentation ratio (maximised).
    corridor_m : float
        Not in the paper, default 0 (none): keep the learned path within +-corridor_m of the
        nominal path, measured along the nominal normal, over ``corridor_s``.
    corridor_s : (float, float)
        The range of s the corridor applies to (default the whole lap, [0, 1]).
    turn_rate_max_rad_s : float
        Not in the paper, default 0 (none): bound the commanded turn rate
        ``|u - psi| / tau_psi`` at every path step.
    turn_rate_margin_rad_s : float
        Not in the paper, default 0.1 rad/s: the turn-rate cap is narrowed by this inside the
        LP only (by at most half the cap), as the boxes are by ``waypoint_margin_m``: the
        flown lap misses the predicted heading by up to ~0.9 deg on large early steps, and
        with the cap of 2 rad/s at full width the kite flew up to 2.152 rad/s (1.9 rad/s in
        the LP: at most 2.001 rad/s, docs/constraints.md).
    speed_min_mps : float
        Not in the paper, default 0 (none): a speed floor ``v >= speed_min_mps`` at every node.
    heading_rate_max_deg_s : float
        Not in the paper, default 0 (none): the learned heading set-point's rate along the
        lap, ``|u_{q+1} - u_q| <= heading_rate_max_deg_s * dt_q`` between consecutive step
        middles (``dt_q`` the time the lap flown spent between them): set it to an
        actuator's set-point rate limit (docs/constraints.md).
    model_heading_rate_max_deg_s, model_heading_saturation_deg : float
        Not in the paper, default 0 (none): a known heading actuator in the model of the
        inner iterations (``ilc.inner_iterations``, :func:`flexilc.core.inner_iteration.
        path_rollout`): the set-point the model's plant receives moves at most this fast and
        stays within this angle of the heading (the ``[disturbance]`` keys
        ``heading_rate_max_deg_s`` and ``heading_saturation_deg`` of the actuator flown).
        Need ``inner_iterations >= 1``. Appended last.
    box_slack_penalty : float
        Not in the paper, default 0 (hard boxes): makes the waypoint boxes and the
        final-heading window soft (issue 9). The LP may then miss them by a slack at this cost
        per metre (per radian for the heading window), in the units of the objective: m/s of
        summed speed for 'speed_sum', s of lap time for 'lap_time', EAR for 'ear'. A penalty
        above the hard LP's largest box dual (docs/constraints.md) keeps feasible laps exact.
    step_rule : {'fixed', 'trust_region', 'proximal'}
        Not in the paper. 'fixed' (default, the paper): every update's input-change limit is
        ``du_lim_deg``. 'trust_region': it starts at ``du_lim_deg`` and changes after every
        lap by how well the model predicted it (:class:`~flexilc.core.TrustRegion`,
        docs/learning.md), within [``step_du_min_deg``, ``step_du_max_deg``]. 'proximal':
        the same trust region as the weight of a proximal term ``|du / du_lim|^2`` in the
        update (a QP; the first step as long as the paper's, in the Euclidean norm), each
        step in proportion to what it gains, with ``|du| <= step_du_max_deg`` as a cap
        (``TrustRegion(shape='proximal')``, docs/learning.md). With a corridor, a
        turn-rate cap, a speed floor or an input rate (node rows) the update takes the
        box trust region's step instead (``FlexibleTimeILC.node_rows_use_box``).
    step_du_min_deg, step_du_max_deg : float
        Bounds of the trust region's limit (deg, default 1 and 8); ``step_du_min_deg <=
        du_lim_deg <= step_du_max_deg``. A cap of 16 deg learned as fast (94.0 against
        93.7 % of the discrete bound's gain at lap 20) but its 16 deg step broke a box with
        the turn-rate cap and corridor, and in continuous operation the EAR drifted down
        from 18.91 (lap 20) to 18.75 (lap 100); with 8 deg it stays at 18.97-18.99. Below
        about 1 deg the lap-to-lap model error of a learned AWE lap outweighs what a step
        gains: with a floor of 0.25 deg the limit
        reached it by lap 25 and the EAR fell from 18.46 to 18.37 by lap 100 (floor 1 deg:
        18.53 at lap 100; docs/learning.md).
    step_grow, step_shrink : float
        Largest factors by which the trust region's limit grows (> 1, default 2) or shrinks
        (in (0, 1), default 0.25) in one lap.
    step_position_tol_m : float
        The trust region also shrinks when a lap's positions are farther than this from the
        predicted ones (m, over the path grid; default 0.05 m); 0 for no position test.
    step_du_floor_deg : float
        Not in the paper, default 0 (off: the trust region's floor is ``step_du_min_deg``
        on every lap). Positive (at most ``step_du_min_deg``; needs a ``step_rule`` other
        than 'fixed'): a floor that adapts to the prediction error. After a lap flown
        within ``step_floor_tol_m`` of its prediction the limit cannot fall below
        ``step_du_min_deg``; after one that missed it by ``e`` m it can fall to
        ``step_du_min_deg * step_floor_tol_m / e``, never below this
        (``TrustRegion(scale_floor=...)``, docs/robustness.md). Appended last.
    step_floor_tol_m : float
        The prediction error (m, over the path grid) up to which the adaptive floor stays
        ``step_du_min_deg`` (default 0.05 m; positive when ``step_du_floor_deg`` is set).
        Appended last.
    """

    path_kind: str = "figure8"
    width_m: float = 50.0
    height_m: float = 15.0
    vmax_mps: float = 10.0
    polar_a: float = 0.5
    polar_k: float = 0.0
    polar_csv: str = ""
    tau_v_s: float = 1.0
    tau_psi_s: float = 0.1
    wind_mps: float = 4.0
    waypoints: tuple[float, ...] = (0.25, 0.5, 0.75, 1.0)
    tol_x_m: float = 0.25
    tol_y_m: float = 0.25
    waypoint_margin_m: float = 0.01
    final_heading_tol_deg: float = 25.0
    du_lim_deg: float = 1.0
    ds: float = 0.005
    lead: float = 0.02
    dt_s: float = 0.005
    max_path_distance_m: float = 10.0
    max_lap_time_s: float = 120.0
    final_heading_margin_deg: float = 1.0
    ff_change_lim_deg: float = 0.0
    objective: str = "speed_sum"
    corridor_m: float = 0.0
    corridor_s: tuple[float, ...] = (0.0, 1.0)
    turn_rate_max_rad_s: float = 0.0
    speed_min_mps: float = 0.0
    box_slack_penalty: float = 0.0
    step_rule: str = "fixed"
    # one definition of the trust region's defaults: TrustRegion's, at du_lim_deg's 1 deg
    step_du_min_deg: float = TrustRegion.scale_min * 1.0
    step_du_max_deg: float = TrustRegion.scale_max * 1.0
    step_grow: float = TrustRegion.grow
    step_shrink: float = TrustRegion.shrink
    step_position_tol_m: float = TrustRegion.position_tolerance
    turn_rate_margin_rad_s: float = 0.1
    heading_rate_max_deg_s: float = 0.0
    model_heading_rate_max_deg_s: float = 0.0
    model_heading_saturation_deg: float = 0.0
    step_du_floor_deg: float = 0.0
    step_floor_tol_m: float = 0.05

    def __post_init__(self) -> None:
        object.__setattr__(self, "waypoints", tuple(float(w) for w in self.waypoints))
        object.__setattr__(self, "corridor_s", tuple(float(w) for w in self.corridor_s))
        positive = ("width_m", "height_m", "vmax_mps", "tau_v_s", "tau_psi_s", "wind_mps",
                    "ds", "lead", "dt_s", "max_path_distance_m", "max_lap_time_s",
                    "step_du_min_deg", "step_du_max_deg", "step_grow", "step_shrink")
        for name in positive:
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                raise ConfigurationError(f"{name} must be a positive number, got {value!r}")
        non_negative = ("tol_x_m", "tol_y_m", "waypoint_margin_m", "final_heading_tol_deg",
                        "du_lim_deg", "final_heading_margin_deg", "ff_change_lim_deg",
                        "corridor_m", "turn_rate_max_rad_s", "speed_min_mps",
                        "box_slack_penalty", "step_position_tol_m", "turn_rate_margin_rad_s",
                        "heading_rate_max_deg_s", "model_heading_rate_max_deg_s",
                        "model_heading_saturation_deg", "step_du_floor_deg",
                        "step_floor_tol_m")
        for name in non_negative:
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value >= 0):
                raise ConfigurationError(f"{name} must be a non-negative number, got {value!r}")
        n_steps = 1.0 / self.ds  # inf for the smallest floats: compared before it is rounded
        if n_steps > MAX_PATH_STEPS * (1.0 + 1e-9):
            raise ConfigurationError(
                f"ds = {self.ds:g} gives N = 1/ds = "
                f"{f'{n_steps:,.0f}' if n_steps < 1e15 else f'{n_steps:.3g}'} path steps; at most "
                f"{MAX_PATH_STEPS:,} (ds >= {1.0 / MAX_PATH_STEPS:g}): a run needs about 3 kB a "
                f"path step plus 0.7 kB a step for each lap, about 2 GB for 25 laps at "
                f"N = {MAX_PATH_STEPS:,}")
        lap_steps = self.max_lap_time_s / self.dt_s
        if lap_steps > MAX_LAP_STEPS:
            raise ConfigurationError(
                f"max_lap_time_s / dt_s = {self.max_lap_time_s:g} / {self.dt_s:g} = "
                f"{f'{lap_steps:,.0f}' if lap_steps < 1e15 else f'{lap_steps:.3g}'} "
                f"integration steps a lap; at most {MAX_LAP_STEPS:,} (the "
                f"simulator holds arrays for the longest lap allowed, and each step flown "
                f"costs ~0.2 kB: 1e6 steps, a few GB over a run): raise control.dt_s or lower "
                f"control.max_lap_time_s")
        if self.path_kind not in PATH_KINDS:
            raise ConfigurationError(f"path_kind must be one of {PATH_KINDS}, "
                                     f"got {self.path_kind!r}")
        if not 0.0 <= self.polar_a < 1.0:
            raise ConfigurationError(f"polar_a must be in [0, 1) (speed stays positive), "
                                     f"got {self.polar_a}")
        if not 0.0 <= self.polar_k < 1.0:
            raise ConfigurationError(f"polar_k must be in [0, 1), got {self.polar_k}")
        if self.waypoint_margin_m >= min(self.tol_x_m, self.tol_y_m) > 0:
            raise ConfigurationError(f"waypoint_margin_m ({self.waypoint_margin_m:g} m) must "
                                     f"be smaller than the box half-widths tol_x_m "
                                     f"({self.tol_x_m:g} m) and tol_y_m ({self.tol_y_m:g} m): "
                                     f"the LP shrinks each box by it")
        if self.final_heading_margin_deg >= max(self.final_heading_tol_deg, 1e-300):
            raise ConfigurationError(
                f"final_heading_margin_deg must be smaller than final_heading_tol_deg "
                f"({self.final_heading_tol_deg:g}): the LP narrows the window by it, got "
                f"{self.final_heading_margin_deg:g}")
        if not self.final_heading_tol_deg <= 180.0:
            raise ConfigurationError(f"final_heading_tol_deg must be in [0, 180] (a wider "
                                     f"window allows every heading), got "
                                     f"{self.final_heading_tol_deg:g}")
        if self.objective not in OBJECTIVES:
            raise ConfigurationError(f"objective must be one of {OBJECTIVES}, "
                                     f"got {self.objective!r}")
        lo_hi = self.corridor_s
        if not (len(lo_hi) == 2 and all(math.isfinite(v) for v in lo_hi)
                and 0.0 <= lo_hi[0] < lo_hi[1] <= 1.0):
            raise ConfigurationError(f"corridor_s must be two path positions [start, end] "
                                     f"with 0 <= start < end <= 1, got {list(lo_hi)}")
        if self.step_rule not in STEP_RULES:
            raise ConfigurationError(f"step_rule must be one of {STEP_RULES}, "
                                     f"got {self.step_rule!r}")
        if self.step_rule != "fixed" and not (
                self.step_du_min_deg <= self.du_lim_deg <= self.step_du_max_deg):
            raise ConfigurationError(
                f"step_du_min_deg <= du_lim_deg <= step_du_max_deg is needed by the trust "
                f"region (it starts at du_lim_deg), got {self.step_du_min_deg:g}, "
                f"{self.du_lim_deg:g}, {self.step_du_max_deg:g}")
        if not self.step_grow > 1.0:
            raise ConfigurationError(f"step_grow must be above 1, got {self.step_grow:g}")
        if not self.step_shrink < 1.0:
            raise ConfigurationError(f"step_shrink must be in (0, 1), got {self.step_shrink:g}")
        if self.step_du_floor_deg > 0:
            if self.step_rule == "fixed":
                raise ConfigurationError(
                    f"step_du_floor_deg needs step_rule 'trust_region' or 'proximal' (the "
                    f"fixed rule has no floor to adapt), got {self.step_du_floor_deg:g} with "
                    f"step_rule 'fixed'")
            if self.step_du_floor_deg > self.step_du_min_deg:
                raise ConfigurationError(
                    f"step_du_floor_deg ({self.step_du_floor_deg:g}, the lowest floor) must not "
                    f"exceed step_du_min_deg ({self.step_du_min_deg:g}, the floor while the "
                    f"model predicts well)")
            if not self.step_floor_tol_m > 0:
                raise ConfigurationError(
                    f"step_floor_tol_m must be positive with step_du_floor_deg (the error up "
                    f"to which the floor stays step_du_min_deg), got {self.step_floor_tol_m:g}")
        if not self.lead < 0.25:
            raise ConfigurationError(f"lead must be below 0.25 of the path, got {self.lead}")
        for w in self.waypoints:
            if not (math.isfinite(w) and 0.0 < w <= 1.0):
                raise ConfigurationError(f"waypoints must be finite numbers in (0, 1] (path "
                                         f"positions within the lap), got {w}")
        if any(b <= a for a, b in zip(self.waypoints, self.waypoints[1:], strict=False)):
            raise ConfigurationError(f"waypoints must be strictly increasing (in the order "
                                     f"the lap passes them, each once), got "
                                     f"{list(self.waypoints)}")

    @classmethod
    def field_names(cls) -> tuple[str, ...]:
        """Names of all fields, in declaration order."""
        return tuple(f.name for f in fields(cls))
