"""The general flexible-time economic ILC method (paper Section II). Knows nothing of kites."""

from . import kernels
from .baselines import NO_UPDATE, FeedbackOnly
from .compiled import (
    DYNAMICS_SIGNATURE,
    FEEDBACK_SIGNATURE,
    FEEDBACK_WORK_SIZE,
    JACOBIANS_SIGNATURE,
    kernel,
    typed_kernel,
)
from .constraints import Corridor, InputRateConstraint, NodeConstraint
from .discretization import expm_batch, zoh_discretize
from .disturbance import (
    LOGGED_INPUTS,
    ActuatorLimits,
    DisturbedLap,
    DisturbedSimulator,
    LapSchedule,
    LoggingDefects,
    MeasurementNoise,
    band_limited_noise,
    band_limited_noise_spectrum,
)
from .economic_lp import (
    EconomicLP,
    EconomicProblem,
    LinearObjective,
    LPResult,
    RegionConstraint,
    grid_index,
    terminal_window,
    waypoint_box,
    waypoint_selector,
)
from .errors import (
    ConfigurationError,
    FlexILCError,
    InfeasibleUpdateError,
    PathLostError,
    PathSpeedError,
)
from .filtering import FilteredILC, filter_lap
from .fixed_time import (
    FixedTimeILC,
    FixedTimeSimulator,
    TimeReference,
    TimeSchedule,
    fixed_time_lap,
    run_fixed_time_laps,
)
from .ilc import FlexibleTimeILC, ILCSettings, ILCUpdate
from .inner_iteration import InnerResult, inner_iterations, path_rollout
from .lap import LapRecord, SparseLapWarning, forward_samples, reparameterize
from .lifting import adjoint_functionals, free_response_matrix, lifted_matrix, propagate
from .loop import MODES, LapResult, LapStart, RunResult, run_laps
from .objectives import (
    LapObjective,
    LapTimeObjective,
    ObjectiveLinearization,
    TimeAverageObjective,
)
from .optimal_control import (
    OPTIMAL_OBJECTIVES,
    BoundaryBox,
    LapGuess,
    NodeBand,
    NodeTube,
    NominalPath,
    OptimalLapProblem,
    OptimalLapResult,
    OptimalNodeConstraint,
    OptimalRateConstraint,
    casadi_path,
    guess_from_trajectory,
    phase_intervals,
    refine_solution,
    require_casadi,
    rk4_rollout,
    solve_optimal_lap,
)
from .path_dynamics import path_dynamics, path_jacobians
from .paths import LissajousPath, Path, SplinePath, periodic_spline_coefficients
from .plant import CompiledModel, Plant, complex_step_jacobians, finite_difference_jacobians
from .projection import (
    golden_section_position,
    max_distance_from_path,
    newton_position,
    path_position,
    path_rate,
    project_points,
    track_path_positions,
)
from .reference import Feedforward, Reference, path_through_prediction
from .respacing import respaced_nodes, respacing_anchors, spacing_ratios
from .simulate import (
    ClosedLoopSimulator,
    CompiledFeedback,
    FeedbackLaw,
    LapDisturbance,
    LapTrajectory,
    closed_loop_lap,
    feedback_jacobians,
    rk4_step,
    wrap_angle,
)
from .step_rule import (
    STEP_RULES,
    StepDecision,
    TrustRegion,
    improvement_ratio,
    proximal_reference_weight,
)
from .tube_update import (
    TubeFailure,
    TubeILC,
    TubeMaps,
    TubeSettings,
    TubeStep,
    closest_pass_times,
    polyline_offset,
    shifted_boxes,
    trim_to_lap_end,
)

__all__ = [
    "FeedbackOnly", "FixedTimeILC", "FixedTimeSimulator", "NO_UPDATE", "TimeReference",
    "TimeSchedule", "fixed_time_lap", "run_fixed_time_laps",
    "ActuatorLimits", "LOGGED_INPUTS", "DisturbedLap", "DisturbedSimulator", "FilteredILC",
    "LapDisturbance",
    "LapSchedule", "LoggingDefects", "MeasurementNoise", "band_limited_noise",
    "band_limited_noise_spectrum", "filter_lap",
    "Corridor", "NodeConstraint", "InputRateConstraint", "LapObjective", "LapTimeObjective",
    "ObjectiveLinearization",
    "TimeAverageObjective",
    "CompiledFeedback", "CompiledModel", "DYNAMICS_SIGNATURE", "FEEDBACK_SIGNATURE",
    "FEEDBACK_WORK_SIZE",
    "JACOBIANS_SIGNATURE", "LapStart", "SparseLapWarning", "feedback_jacobians", "kernels",
    "closed_loop_lap",
    "finite_difference_jacobians", "kernel",
    "project_points", "typed_kernel", "max_distance_from_path",
    "ClosedLoopSimulator", "ConfigurationError", "EconomicLP", "EconomicProblem",
    "FeedbackLaw", "Feedforward", "FlexILCError", "FlexibleTimeILC", "ILCSettings", "ILCUpdate",
    "InfeasibleUpdateError", "LPResult", "LapRecord", "LapResult", "LapTrajectory",
    "LinearObjective", "LissajousPath", "MODES", "Path", "PathLostError", "PathSpeedError",
    "Plant", "Reference",
    "RegionConstraint", "RunResult", "SplinePath", "adjoint_functionals", "path_through_prediction",
    "complex_step_jacobians", "expm_batch", "free_response_matrix", "golden_section_position",
    "grid_index", "lifted_matrix", "newton_position", "path_dynamics", "path_jacobians",
    "path_position", "path_rate", "periodic_spline_coefficients", "propagate", "reparameterize",
    "forward_samples",
    "rk4_step", "run_laps", "terminal_window", "track_path_positions", "waypoint_box",
    "waypoint_selector", "wrap_angle", "zoh_discretize",
    "BoundaryBox", "LapGuess", "NodeTube", "OptimalNodeConstraint", "OptimalRateConstraint",
    "NominalPath",
    "OPTIMAL_OBJECTIVES",
    "OptimalLapProblem", "OptimalLapResult", "casadi_path", "guess_from_trajectory",
    "refine_solution", "require_casadi", "rk4_rollout", "solve_optimal_lap",
    "STEP_RULES", "StepDecision", "TrustRegion", "improvement_ratio",
    "proximal_reference_weight", "InnerResult", "inner_iterations", "path_rollout",
    "NodeBand", "phase_intervals", "TubeFailure", "TubeILC", "TubeMaps", "TubeSettings",
    "TubeStep", "closest_pass_times", "polyline_offset", "shifted_boxes", "trim_to_lap_end",
    "respaced_nodes", "respacing_anchors", "spacing_ratios",
]
