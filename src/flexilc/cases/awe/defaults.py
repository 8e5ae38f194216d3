"""Parameters of the AWE case: Table I of the paper and the choices of docs/model.md."""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

from flexilc.core import ConfigurationError

__all__ = ["AWEParameters"]

PATH_KINDS = ("figure8", "ellipse")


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
        Waypoint path parameters S_w = {0.25, 0.5, 0.75, 1} (Table I, eq. (3)), each in
        (0, 1].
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
        s = 1 (Table I, eq. (32)).
    du_lim_deg : float
        Largest change of the input per path step per iteration, delta u_lim = 1 deg
        (Table I, eq. (31)).
    ds : float
        Path discretisation Delta_s = 0.005, so N = 200 path steps (Table I).
    lead : float
        Pure-pursuit target lead s_t = 0.02 in path variable (Table I, Section III.B);
        below 0.25.
    dt_s : float
        Integration step of the simulator, 0.005 s (not in the paper).
    max_path_distance_m : float
        Not in the paper, default 10 m: the path counts as lost beyond this distance from
        it (a safety limit).
    max_lap_time_s : float
        Not in the paper, default 120 s: a lap taking longer counts as lost (a safety
        limit).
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

    def __post_init__(self) -> None:
        object.__setattr__(self, "waypoints", tuple(float(w) for w in self.waypoints))
        positive = ("width_m", "height_m", "vmax_mps", "tau_v_s", "tau_psi_s", "wind_mps",
                    "ds", "lead", "dt_s", "max_path_distance_m", "max_lap_time_s")
        for name in positive:
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                raise ConfigurationError(f"{name} must be a positive number, got {value!r}")
        non_negative = ("tol_x_m", "tol_y_m", "waypoint_margin_m", "final_heading_tol_deg",
                        "du_lim_deg")
        for name in non_negative:
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value >= 0):
                raise ConfigurationError(f"{name} must be a non-negative number, got {value!r}")
        if self.path_kind not in PATH_KINDS:
            raise ConfigurationError(f"path_kind must be one of {PATH_KINDS}, "
                                     f"got {self.path_kind!r}")
        if not 0.0 <= self.polar_a < 1.0:
            raise ConfigurationError(f"polar_a must be in [0, 1) (speed stays positive), "
                                     f"got {self.polar_a}")
        if not 0.0 <= self.polar_k < 1.0:
            raise ConfigurationError(f"polar_k must be in [0, 1), got {self.polar_k}")
        if self.waypoint_margin_m >= min(self.tol_x_m, self.tol_y_m) > 0:
            raise ConfigurationError(f"waypoint_margin_m ({self.waypoint_margin_m}) must be "
                                     f"smaller than the box tolerances tol_x_m, tol_y_m")
        if not self.lead < 0.25:
            raise ConfigurationError(f"lead must be below 0.25 of the path, got {self.lead}")
        for w in self.waypoints:
            if not 0.0 < w <= 1.0:
                raise ConfigurationError(f"waypoints must lie in (0, 1], got {w}")

    @classmethod
    def field_names(cls) -> tuple[str, ...]:
        """Names of all fields, in declaration order."""
        return tuple(f.name for f in fields(cls))
