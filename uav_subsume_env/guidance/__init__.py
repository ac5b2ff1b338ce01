"""Subsumption guidance: the paper's tasks as rotation layers, their composition (eqs.
18-19) with residual slots, and the reference governor (PHYSICS.md §5.6, §6).

Imports only :mod:`uav_subsume_env.rotations`; inputs are sensor arrays
(:class:`GuidanceInput`), never the env or world objects. See
:mod:`uav_subsume_env.guidance.subsumption` for the per-substep wiring.
"""

from .filters import FilterState, StateVariableFilter, filter_coefficients, filter_step
from .governor import Reference, ReferenceGovernor
from .subsumption import (
    DEFAULT_LAYERS,
    TASK_NAMES,
    ComposeResult,
    GuidanceOutput,
    GuidanceState,
    SubsumptionGuidance,
    compose,
    eq18_19,
    initial_state,
    make_waypoints,
    validate_layers,
)
from .tasks import (
    CollisionLatch,
    Frame,
    GovernorConfig,
    GuidanceConfig,
    GuidanceInput,
    LayerOutput,
    ResidualState,
    WaypointState,
    clip_rotvec,
    collision_task,
    detection_box,
    ground_task,
    los_rate,
    residual_task,
    waypoint_switch,
    waypoint_target,
    waypoint_task,
    wind_task,
)

__all__ = [
    "DEFAULT_LAYERS",
    "TASK_NAMES",
    "CollisionLatch",
    "ComposeResult",
    "FilterState",
    "Frame",
    "GovernorConfig",
    "GuidanceConfig",
    "GuidanceInput",
    "GuidanceOutput",
    "GuidanceState",
    "LayerOutput",
    "Reference",
    "ReferenceGovernor",
    "ResidualState",
    "StateVariableFilter",
    "SubsumptionGuidance",
    "WaypointState",
    "clip_rotvec",
    "collision_task",
    "compose",
    "detection_box",
    "eq18_19",
    "filter_coefficients",
    "filter_step",
    "ground_task",
    "initial_state",
    "los_rate",
    "make_waypoints",
    "residual_task",
    "validate_layers",
    "waypoint_switch",
    "waypoint_target",
    "waypoint_task",
    "wind_task",
]
