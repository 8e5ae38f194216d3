"""The airborne-wind-energy case of the paper (Section III), built on :mod:`flexilc.core`."""

from .case import (
    AWECase,
    LapMetrics,
    awe_objective,
    build_awe_case,
    check_speed_floor,
    ellipse_path,
    figure_eight_path,
    lap_metrics,
    path_mean,
    physical_constraints,
    run_awe,
    trust_region,
)
from .defaults import AWEParameters
from .disturbance import (
    DisturbanceParameters,
    WindSchedule,
    awe_flown_dynamics,
    awe_flown_plant,
    disturbed_simulator,
    flown_lap_metrics,
)
from .fast_simulator import AWESimulator
from .metrics import (
    box_scale,
    closest_approach,
    ear_objective,
    energy_augmentation_ratio,
    passes_through_box,
    power_augmentation_ratio,
    time_average,
    waypoint_passes,
)
from .plant import awe_plant
from .polar import ParametricPolar, TabulatedPolar
from .pursuit import PurePursuit

__all__ = [
    "DisturbanceParameters", "WindSchedule", "awe_flown_dynamics", "awe_flown_plant",
    "disturbed_simulator", "flown_lap_metrics",
    "AWECase", "AWEParameters", "AWESimulator", "LapMetrics", "ParametricPolar", "PurePursuit",
    "TabulatedPolar", "awe_objective", "awe_plant", "build_awe_case", "closest_approach",
    "ear_objective", "ellipse_path", "physical_constraints",
    "energy_augmentation_ratio", "figure_eight_path", "lap_metrics", "passes_through_box",
    "box_scale",
    "power_augmentation_ratio", "run_awe", "time_average", "waypoint_passes",
    "trust_region", "check_speed_floor", "path_mean",
]
