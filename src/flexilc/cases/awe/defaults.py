"""Parameters of the AWE case: Table I of the paper and the choices of MODEL.md."""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

from flexilc.core import ConfigurationError

__all__ = ["AWEParameters"]

PATH_KINDS = ("figure8", "ellipse")


@dataclass(frozen=True)
class AWEParameters:
    """Every parameter of the AWE case, with the paper's values as defaults.

    Path (Table I, MODEL.md): ``path_kind`` 'figure8' (MODEL.md: y at twice the x frequency,
    as the text and Fig. 8 say) or 'ellipse' (eq. 28 as printed); ``width_m`` W = 50,
    ``height_m`` H = 15.

    Plant (eq. 27, Table I): ``vmax_mps`` 10, ``tau_v_s`` 1, ``tau_psi_s`` 0.1, polar shape
    ``polar_a`` 0.5 and ``polar_k`` 0 (MODEL.md), or a table ``polar_csv``; ``wind_mps`` 4.

    ILC (Table I): waypoints {0.25, 0.5, 0.75, 1}, boxes +-0.25 m, final heading within
    +-25 deg of the nominal tangent, ``du_lim_deg`` 1, ``ds`` 0.005. ``waypoint_margin_m``
    (not in the paper, default 0.01 m) shrinks each box inside the LP only: the LP drives
    waypoints onto their box edges, and the linear prediction misses the next lap by up to
    a few millimetres, so without a margin about one lap in two ended a hair outside a box.

    Control: pure-pursuit ``lead`` s_t = 0.02, integration step ``dt_s`` 0.005 s.

    Safety limits (not in the paper): ``max_path_distance_m`` (the path counts as lost
    beyond it) and ``max_lap_time_s``.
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
        return tuple(f.name for f in fields(cls))
