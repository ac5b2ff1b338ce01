"""The paper's guidance tasks as rotation layers (PHYSICS.md §6): compiled per aircraft.

Frames and names (STYLE.md §2): ``q_ab`` rotates b-vectors into a,
``quat_to_matrix(q_ab) == R_b_a``; ``w_ab_c`` is the rate of b relative to a,
expressed in c. Positions and velocities are NED (frame n),
ground velocity ``v_n`` [m/s].

Every task is computed **in the frame left by the layers before it** (frame ``a``, given
as the running composite ``q_na``, ``w_na_a``). With the default order this is exactly
the paper: the waypoint task sees ``a = n``, collision avoidance ``a = e`` (c^e = R_n^e
c^n, eq. 11), ground avoidance ``a = c`` (h^c = R_n^c h^n, eq. 15) and wind compensation
``a = h``. Each task gives its own quaternion ``q_{a,new}``, its angular velocity
``w_{a,new}^{new}`` (as the paper writes it) and its activity; the composition
(eq. 18-19, identity for inactive layers) is in
:mod:`uav_subsume_env.guidance.subsumption`.

All three position tasks share one construction: turn a target axis ``t`` of the new
frame onto the line of sight ``x`` (``t = e1`` waypoint, ``t = s e2`` collision,
``t = e3`` ground) and take the rate as the line-of-sight rate of eqs. 7, 9 and 13
(corrected),

    w_{a,new}^{new} = S^+(x^{new}) [R_a^{new} S(w_{n,a}^a) x^a - R_n^{new} x_dot^n],

with the true pseudo-inverse S^+ (PHYSICS §1.2). Like the paper's, this rate has no
component along the line of sight (the minimal-rotation frame's own roll about it is not
modelled); only the direction matters to the tasks.

Compiled kernels (``@kernel`` of :mod:`uav_subsume_env._jit`; one aircraft ``i``
each, allocate nothing; the compiled driver calls them directly):
``waypoint_switch_k``, ``waypoint_task_k``, ``collision_task_k``, ``ground_task_k``,
``wind_task_k``, ``residual_task_k`` and ``detection_box_k``. They read the sensors
from :class:`Sensors` (n-first arrays, the fields of :class:`GuidanceInput`), the
thresholds from :class:`GuidanceParams` (``GuidanceConfig.params``), and use the
per-aircraft scratch of :class:`GuidanceWork`. The batched functions below
(``waypoint_task``, ``collision_task``, ...) are thin wrappers: defaults and checks,
then one compiled loop.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import re
import typing
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from uav_subsume_env._jit import kernel, kernel_inline
from uav_subsume_env.rotations import (
    IDENTITY,
    cross_k,
    mat_t_vec_k,
    norm3,
    quat_conjugate_k,
    quat_from_rotvec_k,
    quat_from_two_vectors_k,
    quat_make_continuous_k,
    quat_multiply_k,
    quat_to_matrix_k,
    quat_to_rotvec_k,
    skew_pinv_apply_k,
)

from .filters import FilterState, filter_coefficients_k, filter_step_k

__all__ = [
    "GovernorConfig",
    "GuidanceConfig",
    "GovernorParams",
    "GuidanceParams",
    "GuidanceInput",
    "Sensors",
    "GuidanceWork",
    "make_sensors",
    "Frame",
    "LayerOutput",
    "CollisionLatch",
    "UavLatch",
    "WaypointState",
    "ResidualState",
    "clip_rotvec",
    "detection_box",
    "waypoint_switch",
    "waypoint_target",
    "waypoint_task",
    "collision_task",
    "ground_task",
    "wind_task",
    "residual_task",
    "waypoint_switch_k",
    "waypoint_task_k",
    "collision_task_k",
    "uav_task_k",
    "ground_task_k",
    "wind_task_k",
    "residual_task_k",
    "detection_box_k",
    "NO_ROOF",
]

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

G = 9.81
#: roof_D of a candidate without a roof (UAVs, padding, unknown) [m]: 10 km up, so
#: that climbing over it is never feasible (finite, for observations).
NO_ROOF = -1.0e4
#: Minimal norm below which quat_from_two_vectors gives the identity.
_TWO_VECTORS_MIN_NORM = 1e-12


# --------------------------------------------------------------------------- config


@dataclass(frozen=True, slots=True)
class GovernorConfig:
    """Reference governor gains (PHYSICS §5.6) [PROTO values]."""

    k_chi: float = 0.8  # course gain [1/s]
    k_gamma: float = 1.0  # flight-path gain [1/s]
    a_max: float = 3.0 * G  # max normal acceleration [m/s^2]
    mu_max: float = math.radians(70.0)  # max bank [rad]
    gamma_max: float = math.radians(30.0)  # max |flight-path angle| [rad]
    reversal_angle: float = math.radians(170.0)  # |d chi| above it keeps the turn side
    mu_filter_omega: float = 5.0  # bank filter (§6.8) [rad/s]
    w_dot_filter_omega: float = 10.0  # filter giving w_nr_r_dot [rad/s]
    w_dot_max: float = 5.0  # clip on each component of w_nr_r_dot [rad/s^2]
    f_min: float = 1e-3  # below this |f| [m/s^2] the bank command is held
    Va_min: float = 1.0  # airspeed floor in the rate limit [m/s]
    g: float = G  # gravity [m/s^2]
    #: the feedforward never turns against the error: a feedforward rate of the other
    #: sign than the course (flight-path) error is scaled by ``1 - |error| / ff_guard``
    #: (none of it beyond ``ff_guard``) [rad]; 0: the plain sum of §5.6 step 2
    ff_guard: float = math.radians(10.0)

    def __post_init__(self) -> None:
        for name in (
            "k_chi",
            "k_gamma",
            "a_max",
            "mu_filter_omega",
            "w_dot_filter_omega",
            "w_dot_max",
            "Va_min",
            "g",
        ):
            if not getattr(self, name) > 0:
                raise ValueError(f"GovernorConfig.{name} must be > 0")
        if not 0 < self.mu_max < math.pi / 2:
            raise ValueError("GovernorConfig.mu_max must be in (0, pi/2) rad")
        if not 0 < self.gamma_max < math.pi / 2:
            raise ValueError("GovernorConfig.gamma_max must be in (0, pi/2) rad")
        if not 0 < self.reversal_angle <= math.pi:
            raise ValueError("GovernorConfig.reversal_angle must be in (0, pi] rad")
        if not (math.isfinite(self.ff_guard) and 0 <= self.ff_guard <= math.pi):
            raise ValueError("GovernorConfig.ff_guard must be in [0, pi] rad")

    @property
    def turn_rate_limit_accel(self) -> float:
        """min(a_max, g tan mu_max) [m/s^2]; divide by V_a for Omega_max (§5.6)."""
        return min(self.a_max, self.g * math.tan(self.mu_max))


_FILTER_METHODS = ("exact", "semi_implicit")
_RESIDUAL_RATES = ("zero", "difference")
_UAV_ACTIVATIONS = ("desired", "cpa")
_UAV_SIDES = ("sector", "right")
#: The built-in task layers (names in ``layers=(...)``).
TASK_NAMES: tuple[str, ...] = ("waypoint", "collision", "uav", "ground", "wind")
#: A residual slot's name: ``residual`` or ``residual_<tag>``.
RESIDUAL_NAME = re.compile(r"residual(_[A-Za-z0-9_]+)?")


def _layer_params_pairs(lp: object) -> tuple:
    """``{layer: {parameter: value}}`` (or its pairs) as sorted, hashable pairs.

    Raises:
        ValueError: not such a mapping, or a value that is not a finite number."""

    def pairs(m: object) -> tuple:
        return tuple(m.items()) if isinstance(m, Mapping) else tuple(m)

    try:
        out = []
        for layer, values in pairs(lp):
            vals = tuple(sorted((str(a), float(b)) for a, b in pairs(values)))
            out.append((str(layer), vals))
    except (TypeError, ValueError):
        raise ValueError(
            "GuidanceConfig.layer_params must map layer names to "
            f"{{parameter: number}}, got {lp!r}"
        ) from None
    for layer, vals in out:
        for a, b in vals:
            if not math.isfinite(b):
                raise ValueError(
                    f"GuidanceConfig.layer_params[{layer!r}][{a!r}] must be finite, "
                    f"got {b}"
                )
    return tuple(sorted(out))


@dataclass(frozen=True, slots=True)
class GuidanceConfig:
    """Every threshold of the subsumption guidance (PHYSICS §6), SI units.

    ``paper_literal=True`` follows the text where we deviate: the waypoint frame is the
    literal minimal rotation e1 -> e^n of eqs. 5-6 instead of the roll-free frame of
    §6.2, and :class:`~uav_subsume_env.guidance.governor.ReferenceGovernor` passes q_nd
    straight through (PHYSICS §9).
    """

    Vd: float = 50.0  # desired airspeed [m/s] (paper §4)
    # waypoint (§6.2)
    R_sw: float = 300.0  # switch radius of intermediate waypoints [m] (delta of H)
    R_sw_final: float = 100.0  # arrival radius of the final waypoint [m]
    e_min: float = 1.0  # clamp on |e| inside S^+ [m] (§6.9)
    # collision (§6.3-6.5)
    box_length: float = 250.0  # detection box length along x_w [m]
    box_half_width: float = 15.0  # |y| half-width [m]
    box_half_height: float = 20.0  # |z| half-height [m] (UAV test, 3-D)
    r_clear: float = 5.0  # building clearance: footprint inflation [m]
    r_uav: float = 10.0  # protective sphere radius [m]
    uav_proximity: float = (
        60.0  # UAV centre distance that activates omnidirectionally [m]
    )
    activate_closing: float = 0.1  # activate if (v_des - v_o).c > this * V_g |c|
    complete_opening: float = 0.02  # complete if (v_des - v_o).c <= -this * V_g |c|
    switch_ratio: float = 0.8  # re-latch only to a candidate below this x current dist
    uav_ignore_factor: float = (
        3.0  # with a building latched, UAVs only within this*r_uav
    )
    complete_range_factor: float = 2.0  # complete beyond this * box_length [m/m]
    # buildings in 3-D ([PROPOSAL], issue 13): on latching a building, climb over it
    # instead of turning when the climb to roof + climb_margin fits, with
    # climb_safety to spare, in the distance left after climb_response seconds at
    # climb_gamma; off (turn only, Remark 2) with paper_literal
    building_climb: bool = True
    climb_gamma: float = math.radians(25.0)  # flight-path angle of the climb [rad]
    climb_margin: float = 20.0  # height over the roof to reach [m]
    climb_response: float = 1.0  # time before the climb starts to pay [s]
    climb_safety: float = 0.8  # use at most this share of the reachable climb
    # descending, a roof is judged (a threat? can the climb clear it?) at the
    # altitude the aircraft will have at its wall, h - v_D d / V_h, not at the
    # current one (as the detection box's roof test already is); off with
    # paper_literal
    climb_descent_aware: bool = True
    # a turn onto the tangent (Lemma 2) holds the range to a wall only when tracked
    # exactly; lagging 5-10 deg, an aircraft passing a wall closes in on it. Within
    # standoff_range of the latched building the turn points standoff_angle x
    # (1 - d / standoff_range) further away than the tangent. 0: the tangent (the
    # paper's); off with paper_literal
    standoff_angle: float = math.radians(30.0)  # [rad]
    standoff_range: float = 30.0  # [m]
    # the detection box (and the sector sign) along the air velocity ("air", the
    # paper's; forced by paper_literal) or the ground velocity ("ground", issue 13:
    # in the crosswind the air velocity points 12-14 deg off the track). Measured
    # with the "uav" layer, 100 paper seeds: "ground" 1-2 building collisions, "air"
    # none (the track offset had mattered through the old UAV turns), so "air"
    # stays the default
    detect_along: str = "air"
    building_preempts_uav: bool = True  # a closing building in the box replaces a
    # latched UAV that is not within uav_ignore_factor * r_uav (False: PROTO rule)
    # UAV obstacles (moving), PHYSICS §6.5 [PROPOSAL]. "desired": the static rule
    # above, (v_des - v_o).c > activate_closing V_g |c| with the UAV in the box or
    # within uav_proximity (the PROTO rule). "cpa": from the closest point of approach
    # of the centres (3-D), activate when the predicted miss distance is below
    # uav_cpa_miss within uav_cpa_horizon, for the actual OR the lower layers'
    # desired relative velocity; complete when, with the desired one, the CPA is past
    # or beyond uav_cpa_release x the horizon or misses by >= uav_cpa_release x
    # uav_cpa_miss. Candidates are all UAVs within uav_sense_range (centre distance).
    # Default "desired": over 50 paper-scenario seeds it beat "cpa" (78 % against 68 %
    # success with turbulence; "cpa" avoids UAVs earlier but pushes pairs into walls,
    # 20 building-collision flights against 3). "cpa" wins in open air (see
    # tests/guidance/test_uav_avoidance.py) and is kept as the option.
    uav_activation: str = "desired"  # or "cpa"
    uav_cpa_horizon: float = 4.0  # [s]
    uav_cpa_miss: float = 20.0  # predicted centre miss distance that activates [m]
    uav_cpa_release: float = 1.2  # hysteresis factor (>= 1) for completion
    uav_sense_range: float = 300.0  # omnidirectional UAV candidates with "cpa" [m]
    # side for UAVs: "sector" (paper §3, §6.4: from y_w of the closest point),
    # "right" (both pass right: s = -1, the obstacle kept on the left)
    uav_side: str = "sector"
    # the "uav" layer (UAV-UAV avoidance in the vertical plane, [PROPOSAL], issue 13;
    # with it in the layer list the collision layer sees buildings only): activate
    # when, from the actual velocities, the centres come within uav_miss inside
    # uav_horizon; climb (or descend) at uav_gamma, the higher UAV of a pair up;
    # complete when that and the lower layers' prediction are clear for uav_hold
    uav_horizon: float = 6.0  # prediction horizon [s]
    uav_miss: float = 20.0  # centre distance that must not be predicted [m]
    uav_gamma: float = math.radians(20.0)  # flight-path angle of the manoeuvre [rad]
    uav_hold: float = 1.0  # clear time before completion [s]
    uav_tie: float = 0.5  # |altitude difference| below which the order is by N, E [m]
    c_min: float = 1e-3  # clamp on |c|, |h| inside S^+ [m] (§6.9)
    # ground (§6.6)
    h_safe: float = 40.0  # AGL to keep [m] (paper §4)
    t_lookahead: float = 2.0  # AGL prediction horizon [s]
    descend_on: float = 0.02  # activate only if x_a^n . e3 > this
    descend_off: float = 0.0  # complete when x_a^n . e3 <= this
    # also complete when the predicted AGL is above h_safe + this [m] (issue 13: a
    # layer latched over a roof held level flight at any height after it; inf: the
    # paper's rule, also with paper_literal)
    ground_release: float = 20.0
    remark2: bool = True  # zero z of c^n and x, y of h^n (paper Remark 2)
    # wind (§6.7)
    wind_compensation: bool = True
    wind_exact_triangle: bool = False  # True: solve the wind triangle with wind_n
    wind_filter_omega: float = 5.0  # filter on q_hd [rad/s]
    # rates (§6.8)
    w_dot_filter_omega: float = 10.0  # filter giving w_nd_d_dot [rad/s]
    w_dot_max: float = 5.0  # clip on each component of w_nd_d_dot [rad/s^2]
    filter_zeta: float = 1.0
    filter_method: str = "exact"  # "exact" or "semi_implicit"
    # residual layers
    residual_max_angle: float = math.radians(30.0)  # clip on |rotvec| [rad]
    residual_rate: str = "zero"  # "zero" or "difference" (filtered difference)
    residual_filter_omega: float = 10.0  # filter on the differenced rate [rad/s]
    # a residual's airspeed command is subsumed like its rotation: while a safety
    # task (collision, ground) ranked above the lowest residual slot is active, the
    # commanded airspeed is capped at Vd (the speed the safety layers are designed
    # for; slowing down stays allowed). False: the command passes unchanged.
    speed_subsumption: bool = True
    # ... and from the first detection, before any safety layer activates (issue 13):
    # while a safety layer ranked above the lowest residual slot detects a threat
    # (collision: a building in the box; uav: a UAV whose closest approach from the
    # actual velocities comes within uav_miss inside residual_warn_time; ground: the
    # AGL predicted over residual_warn_time at or below h_safe), each residual's
    # rotation is clipped to residual_detect_angle and the airspeed capped at Vd.
    # False: the cap from the activity only, the full angle until then.
    residual_detect_limit: bool = True
    residual_detect_angle: float = math.radians(10.0)  # [rad]
    residual_warn_time: float = 10.0  # [s]
    # ... and a UAV whose centre is within residual_warn_range and closing is a threat
    # too, whatever its straight-line prediction (a pursuit curves around it) [m];
    # 0: the prediction only
    residual_warn_range: float = 100.0
    # a registered layer (issue 16) below a safety layer, unless registered with
    # limited=False, is off (the identity) from the moment that layer detects a
    # threat (residual_detect_limit's test) until this long after the last
    # detection [s] (clipping it to residual_detect_angle, as a residual, was
    # measured worse for a layer that asks for any angle: 17 collisions in 350
    # paper flights against 4 unlimited, for an adversary turning at the nearest UAV)
    registered_hold: float = 2.0
    # the detection box grows with the actual airspeed, box_length x max(1, Va / Vd),
    # so that its warning time is that of the design speed Vd for a faster aircraft
    # (a residual's speed command, a tailwind); off with paper_literal
    detect_speed_scaled: bool = True
    # the collision layer weighs every closing building in the box, not only the one
    # it latches: the turn side from the sign of sum(y_k / d_k) (the paper's sector
    # rule for one building), and a climb over the latched one lasts until no closing
    # building in the box is left above the climb (issue 13; refusing the climb
    # unless every one of them fitted was measured worse in the city: 11 of 4,000
    # flights in a building against 4); off with paper_literal
    weigh_obstacles: bool = True
    paper_literal: bool = False
    governor: GovernorConfig = field(default_factory=GovernorConfig)
    # parameter values of registered layers, {layer: {parameter: value}} (kept as
    # sorted (layer, ((parameter, value), ...)) pairs; checked against the layer's
    # registration when a guidance is built with it)
    layer_params: Mapping[str, Mapping[str, float]] = ()

    def __post_init__(self) -> None:
        object.__setattr__(self, "layer_params", _layer_params_pairs(self.layer_params))
        positive = (
            "Vd",
            "R_sw",
            "R_sw_final",
            "e_min",
            "box_length",
            "box_half_width",
            "box_half_height",
            "r_uav",
            "uav_proximity",
            "switch_ratio",
            "uav_ignore_factor",
            "complete_range_factor",
            "uav_cpa_horizon",
            "uav_cpa_miss",
            "uav_sense_range",
            "uav_horizon",
            "uav_miss",
            "uav_gamma",
            "uav_hold",
            "climb_gamma",
            "climb_margin",
            "climb_safety",
            "c_min",
            "h_safe",
            "wind_filter_omega",
            "w_dot_filter_omega",
            "w_dot_max",
            "filter_zeta",
            "residual_filter_omega",
            "residual_warn_time",
        )
        for name in positive:
            if not getattr(self, name) > 0:
                raise ValueError(
                    f"GuidanceConfig.{name} must be > 0, got {getattr(self, name)!r}"
                )
        if not (math.isfinite(self.registered_hold) and self.registered_hold >= 0):
            raise ValueError(
                "GuidanceConfig.registered_hold must be >= 0 (s), got "
                f"{self.registered_hold!r}"
            )
        if not (
            math.isfinite(self.residual_warn_range) and self.residual_warn_range >= 0
        ):
            raise ValueError(
                "GuidanceConfig.residual_warn_range must be >= 0 (m), got "
                f"{self.residual_warn_range!r}"
            )
        if not 0 <= self.standoff_angle < math.pi / 2:
            raise ValueError(
                "GuidanceConfig.standoff_angle must be in [0, pi/2) rad, got "
                f"{self.standoff_angle!r}"
            )
        if not (math.isfinite(self.standoff_range) and self.standoff_range > 0):
            raise ValueError(
                "GuidanceConfig.standoff_range must be > 0 (m), got "
                f"{self.standoff_range!r}"
            )
        if not self.climb_gamma <= math.radians(60.0):
            raise ValueError("GuidanceConfig.climb_gamma must be in (0, 60 deg] (rad)")
        if not 0.0 <= self.residual_detect_angle <= math.pi:
            raise ValueError(
                "GuidanceConfig.residual_detect_angle must be in [0, pi] rad, got "
                f"{self.residual_detect_angle!r}"
            )
        if not self.climb_safety <= 1.0:
            raise ValueError("GuidanceConfig.climb_safety must be in (0, 1]")
        if self.detect_along not in ("ground", "air"):
            raise ValueError(
                "GuidanceConfig.detect_along must be 'ground' or 'air', "
                f"got {self.detect_along!r}"
            )
        if not self.uav_gamma <= math.radians(60.0):
            raise ValueError("GuidanceConfig.uav_gamma must be in (0, 60 deg] (rad)")
        for name in (
            "r_clear",
            "t_lookahead",
            "complete_opening",
            "activate_closing",
            "uav_tie",
            "climb_response",
            "ground_release",
        ):
            if not getattr(self, name) >= 0:
                raise ValueError(f"GuidanceConfig.{name} must be >= 0")
        if self.activate_closing <= -self.complete_opening:
            raise ValueError(
                "GuidanceConfig: activate_closing must exceed "
                "-complete_opening (hysteresis)"
            )
        if self.descend_on < self.descend_off:
            raise ValueError("GuidanceConfig: descend_on must be >= descend_off")
        if self.uav_activation not in _UAV_ACTIVATIONS:
            raise ValueError(
                f"GuidanceConfig.uav_activation must be one of "
                f"{_UAV_ACTIVATIONS}, got {self.uav_activation!r}"
            )
        if self.uav_side not in _UAV_SIDES:
            raise ValueError(
                f"GuidanceConfig.uav_side must be one of {_UAV_SIDES}, "
                f"got {self.uav_side!r}"
            )
        if not self.uav_cpa_release >= 1.0:
            raise ValueError("GuidanceConfig.uav_cpa_release must be >= 1")
        if self.switch_ratio > 1.0:
            raise ValueError("GuidanceConfig.switch_ratio must be in (0, 1]")
        if not 0 <= self.residual_max_angle <= math.pi:
            raise ValueError("GuidanceConfig.residual_max_angle must be in [0, pi] rad")
        if self.filter_method not in _FILTER_METHODS:
            raise ValueError(
                f"GuidanceConfig.filter_method must be one of "
                f"{_FILTER_METHODS}, got {self.filter_method!r}"
            )
        if self.residual_rate not in _RESIDUAL_RATES:
            raise ValueError(
                f"GuidanceConfig.residual_rate must be one of "
                f"{_RESIDUAL_RATES}, got {self.residual_rate!r}"
            )
        if isinstance(self.governor, Mapping):  # {"ff_guard": 0.0, ...}
            try:
                object.__setattr__(self, "governor", GovernorConfig(**self.governor))
            except TypeError as e:
                names = [f.name for f in dataclasses.fields(GovernorConfig)]
                raise ValueError(
                    f"GuidanceConfig.governor: {e}; allowed keys: {names}"
                ) from None
        if not isinstance(self.governor, GovernorConfig):
            raise ValueError(
                "GuidanceConfig.governor must be a GovernorConfig or a mapping of "
                "its fields"
            )

    @property
    def layer_params_dict(self) -> dict[str, dict[str, float]]:
        """``layer_params`` as ``{layer: {parameter: value}}``."""
        return {k: dict(v) for k, v in self.layer_params}

    @property
    def params(self) -> GuidanceParams:
        """The thresholds as a :class:`GuidanceParams` for the compiled kernels."""
        return _guidance_params(self)

    @property
    def governor_params(self) -> GovernorParams:
        """The governor gains (and the filter settings) as a :class:`GovernorParams`."""
        return _governor_params(self)


class GuidanceParams(NamedTuple):
    """:class:`GuidanceConfig` as named scalars for the compiled kernels.

    The same names and units as the config; its string options become flags:
    ``uav_cpa`` (``uav_activation == "cpa"``), ``uav_side_right``
    (``uav_side == "right"``), ``filter_semi_implicit``
    (``filter_method == "semi_implicit"``), ``residual_difference``
    (``residual_rate == "difference"``), ``box_ground`` (``detect_along ==
    "ground"``); ``building_climb`` and ``box_ground`` are off with ``paper_literal``.
    ``uav_layer`` is not a config field: it is
    True where the layer list holds ``"uav"`` (the collision layer then leaves the
    UAVs to it); :class:`~uav_subsume_env.guidance.subsumption.SubsumptionGuidance`
    sets it.
    """

    Vd: float
    R_sw: float
    R_sw_final: float
    e_min: float
    box_length: float
    box_half_width: float
    box_half_height: float
    r_clear: float
    r_uav: float
    uav_proximity: float
    activate_closing: float
    complete_opening: float
    switch_ratio: float
    uav_ignore_factor: float
    complete_range_factor: float
    building_preempts_uav: bool
    building_climb: bool
    climb_gamma: float
    climb_margin: float
    climb_descent_aware: bool
    standoff_angle: float
    standoff_range: float
    climb_response: float
    climb_safety: float
    box_ground: bool
    uav_cpa: bool
    uav_cpa_horizon: float
    uav_cpa_miss: float
    uav_cpa_release: float
    uav_sense_range: float
    uav_side_right: bool
    uav_layer: bool
    uav_horizon: float
    uav_miss: float
    uav_gamma: float
    uav_hold: float
    uav_tie: float
    c_min: float
    h_safe: float
    t_lookahead: float
    descend_on: float
    descend_off: float
    ground_release: float
    remark2: bool
    wind_compensation: bool
    wind_exact_triangle: bool
    wind_filter_omega: float
    w_dot_filter_omega: float
    w_dot_max: float
    filter_zeta: float
    filter_semi_implicit: bool
    residual_max_angle: float
    residual_difference: bool
    residual_filter_omega: float
    speed_subsumption: bool
    residual_detect_limit: bool
    residual_detect_angle: float
    residual_warn_time: float
    residual_warn_range: float
    registered_hold: float
    detect_speed_scaled: bool
    weigh_obstacles: bool
    paper_literal: bool


class GovernorParams(NamedTuple):
    """:class:`GovernorConfig` (plus the guidance's filter settings and
    ``paper_literal``) as named scalars for the compiled governor."""

    k_chi: float
    k_gamma: float
    a_max: float
    mu_max: float
    gamma_max: float
    reversal_angle: float
    mu_filter_omega: float
    w_dot_filter_omega: float
    w_dot_max: float
    f_min: float
    Va_min: float
    g: float
    turn_rate_limit_accel: float  # min(a_max, g tan mu_max) [m/s^2]
    ff_guard: float  # [rad], 0: off
    filter_zeta: float
    filter_semi_implicit: bool
    paper_literal: bool


_PARAM_FLAGS = {
    "uav_cpa": lambda c: c.uav_activation == "cpa",
    "uav_side_right": lambda c: c.uav_side == "right",
    "uav_layer": lambda c: False,  # set by SubsumptionGuidance from its layers
    "building_climb": lambda c: c.building_climb and not c.paper_literal,
    "ground_release": lambda c: math.inf if c.paper_literal else c.ground_release,
    "box_ground": lambda c: c.detect_along == "ground" and not c.paper_literal,
    "filter_semi_implicit": lambda c: c.filter_method == "semi_implicit",
    "residual_difference": lambda c: c.residual_rate == "difference",
    "detect_speed_scaled": lambda c: c.detect_speed_scaled and not c.paper_literal,
    "weigh_obstacles": lambda c: c.weigh_obstacles and not c.paper_literal,
    "standoff_angle": lambda c: 0.0 if c.paper_literal else c.standoff_angle,
    "climb_descent_aware": lambda c: c.climb_descent_aware and not c.paper_literal,
}


def _scalar(value: object, kind: type) -> float | bool:
    return bool(value) if kind is bool else float(value)


@functools.lru_cache(maxsize=64)
def _guidance_params(cfg: GuidanceConfig) -> GuidanceParams:
    kinds = typing.get_type_hints(GuidanceParams)
    vals = {}
    for name in GuidanceParams._fields:
        raw = _PARAM_FLAGS[name](cfg) if name in _PARAM_FLAGS else getattr(cfg, name)
        vals[name] = _scalar(raw, kinds[name])
    return GuidanceParams(**vals)


@functools.lru_cache(maxsize=64)
def _governor_params(cfg: GuidanceConfig) -> GovernorParams:
    gc = cfg.governor
    vals = {
        name: float(getattr(gc, name))
        for name in GovernorParams._fields
        if hasattr(gc, name)
    }
    return GovernorParams(
        **vals,
        filter_zeta=float(cfg.filter_zeta),
        filter_semi_implicit=cfg.filter_method == "semi_implicit",
        paper_literal=bool(cfg.paper_literal),
    )


# --------------------------------------------------------------------------- inputs


class GuidanceInput(NamedTuple):
    """Sensor arrays for one guidance step of n aircraft (frame n = NED, SI units).

    Attributes:
        p_n: (n, 3) own position [m].
        v_n: (n, 3) own ground velocity [m/s].
        Va: (n,) airspeed [m/s].
        x_w_n: (n, 3) wind-frame x axis (air-velocity direction); orients the box.
        dt: guidance step [s].
        wind_n: (n, 3) wind [m/s]; zero if None. Used for ``vr_n`` if that is None
            and by the exact wind-triangle variant (give the mean wind there
            if preferred).
        vr_n: (n, 3) air-relative velocity [m/s]; ``v_n - wind_n`` if None.
        p_o_n: (n, K, 3) closest point of each obstacle candidate [m]. For a building,
            the closest point of its (uninflated) footprint/prism; for another UAV, the
            closest point of its protective sphere (centre - r_uav * unit(c)). The world
            should list the K nearest obstacles regardless of the box (a latched one
            must stay visible after it leaves the box); the box test is done here.
        p_o_dot_n: (n, K, 3) velocity of that point [m/s]: the sliding closest
            point of a building (PHYSICS §6.3), the centre velocity of a UAV.
        obstacle_id: (n, K) int id, stable over time (latching matches id and is_uav).
        is_uav: (n, K) bool.
        valid: (n, K) bool; False marks padding.
        in_box: (n, K) bool or None: the world's detection-box test (the
            separating-axis test of §6.4, what the compiled driver always gives). If
            None (synthetic inputs), :func:`detection_box` tests the closest points.
        p_g_n: (n, 3) closest ground point [m]; flat ground ``[p_N, p_E, 0]`` if None.
        p_g_dot_n: (n, 3) its velocity [m/s]; ``[v_N, v_E, 0]`` if None.
        roof_D: (n, K) roof of each building candidate, NED D [m] (-height);
            :data:`NO_ROOF` for UAVs and padding, and everywhere if None (then no
            building is climbed over).
    """

    p_n: FloatArray
    v_n: FloatArray
    Va: FloatArray
    x_w_n: FloatArray
    dt: float
    wind_n: FloatArray | None = None
    vr_n: FloatArray | None = None
    p_o_n: FloatArray | None = None
    p_o_dot_n: FloatArray | None = None
    obstacle_id: NDArray[np.int64] | None = None
    is_uav: BoolArray | None = None
    valid: BoolArray | None = None
    in_box: BoolArray | None = None
    p_g_n: FloatArray | None = None
    p_g_dot_n: FloatArray | None = None
    roof_D: FloatArray | None = None


class Frame(NamedTuple):
    """The frame a left by the layers so far.

    Attributes:
        q_na: (n, 4) composite quaternion, rotates a-vectors into n.
        w_na_a: (n, 3) its angular velocity relative to n, in a [rad/s].
    """

    q_na: FloatArray
    w_na_a: FloatArray

    @classmethod
    def ned(cls, n: int) -> Frame:
        """The starting frame n itself (identity, zero rate)."""
        return cls(np.tile(IDENTITY, (n, 1)), np.zeros((n, 3)))


class LayerOutput(NamedTuple):
    """One layer's rotation relative to the frame a before it.

    Attributes:
        q: (n, 4) q_{a,new}; identity where not active.
        w: (n, 3) w_{a,new}^{new} [rad/s]; zero where not active.
        active: (n,) bool.
    """

    q: FloatArray
    w: FloatArray
    active: BoolArray


class WaypointState(NamedTuple):
    """Waypoint list and progress.

    Attributes:
        waypoints_n: (n, W, 3) padded waypoint list [m].
        R_sw: (n, W) switch radius of each waypoint [m].
        count: (n,) int number of valid waypoints (0: the task is inactive).
        index: (n,) int current waypoint.
        arrived: (n,) bool, the final waypoint was reached (latched until reset).
    """

    waypoints_n: FloatArray
    R_sw: FloatArray
    count: NDArray[np.int64]
    index: NDArray[np.int64]
    arrived: BoolArray


class CollisionLatch(NamedTuple):
    """The obstacle a collision layer is latched on (§6.4-6.5).

    Attributes:
        obstacle_id: (n,) int, -1 when none.
        is_uav: (n,) bool.
        sign: (n,) float s = +-1 of c^c = [0, s|c|, 0]; 0 when none.
        climb: (n,) bool, the latched building is climbed over, not turned from
            (None: False).
    """

    obstacle_id: NDArray[np.int64]
    is_uav: BoolArray
    sign: FloatArray
    climb: BoolArray | None = None

    @classmethod
    def empty(cls, n: int) -> CollisionLatch:
        """No obstacle latched."""
        return cls(
            np.full(n, -1, np.int64), np.zeros(n, bool), np.zeros(n), np.zeros(n, bool)
        )


class UavLatch(NamedTuple):
    """State of the ``"uav"`` layer (vertical-plane UAV-UAV avoidance).

    Attributes:
        partner: (n,) int, the UAV (index in the env) the manoeuvre was agreed with,
            -1 when the layer is off.
        direction: (n,) float, +1 climb, -1 descend (kept until completion); 0 off.
        clear_time: (n,) time both predictions have been clear [s].
    """

    partner: NDArray[np.int64]
    direction: FloatArray
    clear_time: FloatArray

    @classmethod
    def empty(cls, n: int) -> UavLatch:
        """The layer off."""
        return cls(np.full(n, -1, np.int64), np.zeros(n), np.zeros(n))


class ResidualState(NamedTuple):
    """State of one residual slot (used by the ``"difference"`` rate only).

    Attributes:
        q_prev: (n, 4) previous residual quaternion.
        filt: filter on the differenced rate, x (n, 3).
    """

    q_prev: FloatArray
    filt: FilterState

    @classmethod
    def empty(cls, n: int) -> ResidualState:
        """Fresh state."""
        return cls(np.tile(IDENTITY, (n, 1)), FilterState.zeros((n,), 3))


class Sensors(NamedTuple):
    """The sensor arrays of n aircraft as the kernels read them: the fields of
    :class:`GuidanceInput` without ``dt``, all given (see :func:`make_sensors`).

    Shapes: p_n, v_n, x_w_n, wind_n, vr_n, p_g_n, p_g_dot_n (n, 3); Va (n,);
    p_o_n, p_o_dot_n (n, K, 3); obstacle_id (n, K) int64; is_uav, valid, in_box
    (n, K) bool; roof_D (n, K). float64 otherwise; C-contiguous.
    """

    p_n: FloatArray
    v_n: FloatArray
    Va: FloatArray
    x_w_n: FloatArray
    wind_n: FloatArray
    vr_n: FloatArray
    p_o_n: FloatArray
    p_o_dot_n: FloatArray
    obstacle_id: NDArray[np.int64]
    is_uav: BoolArray
    valid: BoolArray
    in_box: BoolArray
    p_g_n: FloatArray
    p_g_dot_n: FloatArray
    roof_D: FloatArray


class GuidanceWork(NamedTuple):
    """Per-aircraft scratch of the kernels (no meaning between calls).

    Attributes:
        R: (n, 2, 3, 3) matrices.
        v: (n, 10, 3) vectors.
        q: (n, 4, 4) quaternions.
    """

    R: FloatArray
    v: FloatArray
    q: FloatArray

    @classmethod
    def empty(cls, n: int) -> GuidanceWork:
        """Scratch for n aircraft."""
        return cls(np.zeros((n, 2, 3, 3)), np.zeros((n, 10, 3)), np.zeros((n, 4, 4)))


def _arr(a: ArrayLike, shape: tuple[int, ...], dtype: type = np.float64) -> NDArray:
    """A fresh writable C-contiguous copy (one compiled type per field)."""
    return np.array(np.broadcast_to(np.asarray(a, dtype), shape), dtype, order="C")


def make_sensors(inp: GuidanceInput, config: GuidanceConfig) -> Sensors:
    """Fill the defaults of a :class:`GuidanceInput` into a :class:`Sensors`.

    ``wind_n`` zero; ``vr_n = v_n - wind_n``; no obstacles (K = 0); ``p_o_dot_n``
    zero; ``obstacle_id`` 0..K-1; ``is_uav`` False; ``valid`` True; ``in_box`` from
    :func:`detection_box`; flat ground ``[p_N, p_E, 0]`` moving with ``[v_N, v_E,
    0]`` if ``p_g_n`` is None, ``p_g_dot_n`` zero if only it is None; ``roof_D``
    :data:`NO_ROOF`.
    """
    p_n = _arr(inp.p_n, np.shape(inp.p_n))
    n = p_n.shape[0]
    v_n = _arr(inp.v_n, (n, 3))
    wind_n = np.zeros((n, 3)) if inp.wind_n is None else _arr(inp.wind_n, (n, 3))
    vr_n = v_n - wind_n if inp.vr_n is None else _arr(inp.vr_n, (n, 3))
    if inp.p_o_n is None:
        p_o_n = np.zeros((n, 0, 3))
    else:
        p_o_n = _arr(inp.p_o_n, np.shape(inp.p_o_n))
    K = p_o_n.shape[1]
    p_o_dot_n = (
        np.zeros((n, K, 3)) if inp.p_o_dot_n is None else _arr(inp.p_o_dot_n, (n, K, 3))
    )
    ids = _arr(
        np.arange(K) if inp.obstacle_id is None else inp.obstacle_id, (n, K), np.int64
    )
    is_uav = _arr(False if inp.is_uav is None else inp.is_uav, (n, K), np.bool_)
    valid = _arr(True if inp.valid is None else inp.valid, (n, K), np.bool_)
    if inp.p_g_n is None:
        p_g_n = p_n * np.array([1.0, 1.0, 0.0])
        p_g_dot_n = v_n * np.array([1.0, 1.0, 0.0])
    else:
        p_g_n = _arr(inp.p_g_n, (n, 3))
        p_g_dot_n = (
            np.zeros((n, 3)) if inp.p_g_dot_n is None else _arr(inp.p_g_dot_n, (n, 3))
        )
    x_w_n = _arr(inp.x_w_n, (n, 3))
    roof_D = (
        np.full((n, K), NO_ROOF) if inp.roof_D is None else _arr(inp.roof_D, (n, K))
    )
    if inp.in_box is None:
        in_box = np.zeros((n, K), bool)
        y_box = np.zeros((n, K))
        gp = config.params
        box_x = v_n if gp.box_ground else x_w_n
        _detection_box_loop(gp, p_n, box_x, p_o_n, is_uav, valid, in_box, y_box)
    else:
        in_box = _arr(inp.in_box, (n, K), np.bool_)
    return Sensors(
        p_n=p_n,
        v_n=v_n,
        Va=_arr(inp.Va, (n,)),
        x_w_n=x_w_n,
        wind_n=wind_n,
        vr_n=vr_n,
        p_o_n=p_o_n,
        p_o_dot_n=p_o_dot_n,
        obstacle_id=ids,
        is_uav=is_uav,
        valid=valid,
        in_box=in_box,
        p_g_n=p_g_n,
        p_g_dot_n=p_g_dot_n,
        roof_D=roof_D,
    )


# --------------------------------------------------------------------------- kernels
# Scratch slots (GuidanceWork) of one aircraft: the task kernels use R[0] (R_a^n),
# R[1] (R_new^a), v[0..7] and q[0..2]; the composer (subsumption.py) keeps q[3] and
# v[8] for the starting frame n.


@kernel
def _set3(out, x, y, z):
    out[0], out[1], out[2] = x, y, z


@kernel
def _set_identity(q_out, w_out):
    """The identity rotation and zero rate (an inactive layer)."""
    q_out[0], q_out[1], q_out[2], q_out[3] = 1.0, 0.0, 0.0, 0.0
    w_out[0], w_out[1], w_out[2] = 0.0, 0.0, 0.0


@kernel_inline
def _los_rate_k(axis, s, q_l, R_a_n, w_na_a, x_a, x_dot_n, min_norm, work, i, w_out):
    """Line-of-sight rate of a frame that keeps x on its axis ``axis`` (eqs. 7, 9, 13).

    ``w_{a,new}^{new} = S^+(x^new) [R_a^new S(w_na^a) x^a - R_n^new x_dot^n]`` with
    ``x^new = s e_axis``, ``R_new^a = R(q_l)``, ``R_n^new = R_a^new R_n^a``. With a = n
    and x = e (x_dot = -v) this is eq. 7, with a = e eq. 9, with a = c eq. 13 as
    corrected in PHYSICS §6.6 (``R_c^h S(w_ec^c) h^c + R_e^h S(w_ne^e) h^e =
    R_c^h S(w_nc^c) h^c``). |x| is floored at ``min_norm`` inside S^+ (§6.9).
    """
    R_l, t1, t2, x_l = work.R[i, 1], work.v[i, 3], work.v[i, 4], work.v[i, 5]
    quat_to_matrix_k(q_l, R_l)  # R_new^a
    cross_k(w_na_a, x_a, t1)
    mat_t_vec_k(R_l, t1, t1)  # R_a^new S(w_na^a) x^a
    mat_t_vec_k(R_a_n, x_dot_n, t2)
    mat_t_vec_k(R_l, t2, t2)  # R_n^new x_dot^n
    for k in range(3):
        t1[k] = t1[k] - t2[k]
        x_l[k] = 0.0
    x_l[axis] = s
    skew_pinv_apply_k(x_l, t1, min_norm, w_out)


# ------------------------------------------------------------------------- waypoint


@kernel_inline
def waypoint_switch_k(waypoints_n, R_sw, count, index, arrived, i, p_n):
    """Advance aircraft i's waypoint when inside its switch radius (PHYSICS §6.2).

    Switching at R_sw = delta keeps |e| >= delta (the shell H(delta, Delta) of Lemma 1),
    before the singularity of eq. 7 at e = 0. Reaching the final one sets ``arrived``.
    Updates ``index[i]`` and ``arrived[i]``; ``p_n`` is the (3,) position [m].
    """
    idx = index[i]
    p_wp_n = waypoints_n[i, idx]
    d0 = p_wp_n[0] - p_n[0]
    d1 = p_wp_n[1] - p_n[1]
    d2 = p_wp_n[2] - p_n[2]
    reached = (
        count[i] > 0
        and not arrived[i]
        and math.sqrt(d0 * d0 + d1 * d1 + d2 * d2) < R_sw[i, idx]
    )
    if reached:
        if idx >= count[i] - 1:
            arrived[i] = True
        else:
            index[i] = idx + 1


@kernel_inline
def roll_free_k(e_a, q_out):
    """The roll-free rotation ``q_z(chi) (x) q_y(gamma)`` that turns the x axis onto
    the direction ``e_a`` (3,) (course chi, flight-path angle gamma; PHYSICS §6.2),
    into ``q_out`` (4,); ``e_a`` is read before ``q_out`` is written (they may
    overlap)."""
    chi = math.atan2(e_a[1], e_a[0])
    gam = math.atan2(-e_a[2], math.hypot(e_a[0], e_a[1]))
    cz, sz = math.cos(0.5 * chi), math.sin(0.5 * chi)
    cy, sy = math.cos(0.5 * gam), math.sin(0.5 * gam)
    q_out[0] = cz * cy
    q_out[1] = -(sz * sy)
    q_out[2] = cz * sy
    q_out[3] = sz * cy


@kernel_inline
def waypoint_task_k(gp, work, i, q_na, w_na_a, p_n, v_n, p_wp_n, q_out, w_out):
    """Waypoint tracking, eqs. 4-7 (task 3), with the roll-free e-frame of §6.2.

    Writes ``q_ae`` (q_ne for a = n) and ``w_ae_e``; ``paper_literal``: the literal
    minimal rotation e1 -> e^a of eqs. 5-6.
    """
    R_a_n = work.R[i, 0]
    e_n, e_a, minus_v = work.v[i, 0], work.v[i, 1], work.v[i, 2]
    quat_to_matrix_k(q_na, R_a_n)
    for k in range(3):
        e_n[k] = p_wp_n[k] - p_n[k]  # eq. 4
        minus_v[k] = -v_n[k]  # e_dot^n = -v^n
    mat_t_vec_k(R_a_n, e_n, e_a)  # e^a = R_n^a e^n
    if gp.paper_literal:  # eqs. 5-6 as printed
        e1, e3 = work.v[i, 6], work.v[i, 7]
        _set3(e1, 1.0, 0.0, 0.0)
        _set3(e3, 0.0, 0.0, 1.0)
        quat_from_two_vectors_k(e1, e_a, e3, True, _TWO_VECTORS_MIN_NORM, q_out)
    else:  # eqs. 5-6, roll-free: q = q_z(chi) (x) q_y(gamma) (PHYSICS §6.2)
        roll_free_k(e_a, q_out)
    s = norm3(e_n)  # eq. 4: e^e = [|e^n|, 0, 0]
    # eq. 7 with the true S^+ and |e| >= e_min: w_ne^e = S^+(e^e) R_n^e v^n
    _los_rate_k(0, s, q_out, R_a_n, w_na_a, e_a, minus_v, gp.e_min, work, i, w_out)


# ---------------------------------------------------------------- vertical plane


@kernel
def _desired_velocity_k(q_na, v_n, R_a_n):
    """§6.5: the velocity the layers below ask for, v_des = V_g x_a^n (x_a^n the
    first column of R_a^n, written into ``R_a_n``); returns ``(V_g, v_des)``."""
    quat_to_matrix_k(q_na, R_a_n)
    V_g = norm3(v_n)
    return V_g, V_g * R_a_n[0, 0], V_g * R_a_n[1, 0], V_g * R_a_n[2, 0]


@kernel_inline
def _course_at_gamma_k(R_a_n, v_n, c, gamma_set, work, i, q_out):
    """The rotation q_{a,new} that turns the x axis of frame a (``R_a_n`` = R_a^n)
    onto its own course (horizontal direction; the ground course ``v_n`` if x_a is
    vertical) at the flight-path angle ``max(gamma_a, gamma_set)`` for c > 0,
    ``min(gamma_a, -gamma_set)`` for c < 0 and 0 (level) for c = 0; gamma_a that of
    x_a. A rotation in the vertical plane through x_a (NED: up is -z)."""
    x0, x1, x2 = R_a_n[0, 0], R_a_n[1, 0], R_a_n[2, 0]
    nh = math.sqrt(x0 * x0 + x1 * x1)
    if nh < 1e-6:  # vertical: the ground course instead
        x0, x1 = v_n[0], v_n[1]
        nh = max(math.sqrt(x0 * x0 + x1 * x1), 1e-12)
    h0, h1 = x0 / nh, x1 / nh
    gamma_a = math.asin(min(max(-x2, -1.0), 1.0))
    if c > 0.0:
        gamma = max(gamma_a, gamma_set)
    elif c < 0.0:
        gamma = min(gamma_a, -gamma_set)
    else:
        gamma = 0.0
    t_n, t_a, e1, e3 = work.v[i, 0], work.v[i, 1], work.v[i, 6], work.v[i, 7]
    cg = math.cos(gamma)
    _set3(t_n, cg * h0, cg * h1, -math.sin(gamma))
    mat_t_vec_k(R_a_n, t_n, t_a)  # t^a = R_n^a t^n
    _set3(e1, 1.0, 0.0, 0.0)
    _set3(e3, 0.0, 0.0, 1.0)
    quat_from_two_vectors_k(e1, t_a, e3, True, _TWO_VECTORS_MIN_NORM, q_out)


# ------------------------------------------------------------------------ collision


@kernel
def _box_y_k(x_w_n):
    """The level y axis of the detection box: right of the horizontal projection of
    x_w (``e3 x x_w``, normalised; e2 if x_w is vertical)."""
    nx = max(norm3(x_w_n), 1e-12)
    x0, x1 = x_w_n[0] / nx, x_w_n[1] / nx
    y0, y1 = -x1, x0
    ny = math.sqrt(y0 * y0 + y1 * y1)
    if ny > 1e-9:
        s = max(ny, 1e-12)
        return y0 / s, y1 / s, 0.0
    return 0.0, 1.0, 0.0


@kernel
def detection_box_k(gp, p_n, x_w_n, p_o_n, is_uav):
    """The §6.4 box test on one candidate's closest point, and its lateral offset.

    Only for inputs without the world's ``in_box`` (synthetic tests): the compiled
    driver gives the world's test. Buildings (Remark 2) in the horizontal plane: the
    closest point within ``[-r_clear, L + r_clear]`` along the horizontal projection of
    x_w and ``W + r_clear`` across. UAVs in 3-D: the protective sphere (centre =
    closest point + r_uav unit(c)) meets ``[0, L] x [-W, W] x [-H, H]``, or the centre
    is within ``uav_proximity``. Box axes: x = x_w, y level (:func:`_box_y_k`),
    z = x x y.

    Returns:
        ``(in_box, y_rel)``: the test (validity not applied) and the offset [m] along
        the box y axis, < 0 on the left.
    """
    nx = max(norm3(x_w_n), 1e-12)
    x0, x1, x2 = x_w_n[0] / nx, x_w_n[1] / nx, x_w_n[2] / nx
    y0, y1, y2 = _box_y_k(x_w_n)
    z0, z1, z2 = x1 * y2 - x2 * y1, x2 * y0 - x0 * y2, x0 * y1 - x1 * y0
    r0, r1, r2 = p_o_n[0] - p_n[0], p_o_n[1] - p_n[1], p_o_n[2] - p_n[2]
    y_rel = r0 * y0 + r1 * y1 + r2 * y2
    L, W, H = gp.box_length, gp.box_half_width, gp.box_half_height
    if not is_uav:  # buildings: horizontal, footprint inflated by r_clear
        nxh = math.sqrt(x0 * x0 + x1 * x1)
        if nxh > 1e-9:
            s = max(nxh, 1e-12)
            h0, h1 = x0 / s, x1 / s
        else:
            h0, h1 = 0.0, 0.0
        along = r0 * h0 + r1 * h1
        rc = gp.r_clear
        return along >= -rc and along <= L + rc and abs(y_rel) <= W + rc, y_rel
    # UAVs: sphere-box distance, in 3-D
    d = math.sqrt(r0 * r0 + r1 * r1 + r2 * r2)
    f = gp.r_uav / max(d, 1e-12)
    c0, c1, c2 = r0 + f * r0, r1 + f * r1, r2 + f * r2
    cx = c0 * x0 + c1 * x1 + c2 * x2
    cy = c0 * y0 + c1 * y1 + c2 * y2
    cz = c0 * z0 + c1 * z1 + c2 * z2
    dx = max(max(-cx, cx - L), 0.0)
    dy = max(abs(cy) - W, 0.0)
    dz = max(abs(cz) - H, 0.0)
    hit = dx * dx + dy * dy + dz * dz <= gp.r_uav * gp.r_uav
    return hit or d + gp.r_uav < gp.uav_proximity, y_rel


@kernel
def _detection_box_loop(gp, p_n, x_w_n, p_o_n, is_uav, valid, in_box, y_rel):
    for i in range(p_o_n.shape[0]):
        for k in range(p_o_n.shape[1]):
            hit, y = detection_box_k(gp, p_n[i], x_w_n[i], p_o_n[i, k], is_uav[i, k])
            in_box[i, k] = hit and valid[i, k]
            y_rel[i, k] = y


@kernel
def _cpa(r0, r1, r2, u0, u1, u2):
    """Time and miss distance of the closest approach of the other at ``r - u t``
    (r other minus own position, u own minus other velocity); t = 0 at rest."""
    uu = u0 * u0 + u1 * u1 + u2 * u2
    t = (r0 * u0 + r1 * u1 + r2 * u2) / max(uu, 1e-9) if uu > 1e-9 else 0.0
    tp = max(t, 0.0)
    m0, m1, m2 = r0 - u0 * tp, r1 - u1 * tp, r2 - u2 * tp
    return t, math.sqrt(m0 * m0 + m1 * m1 + m2 * m2)


@kernel_inline
def collision_task_k(
    gp, sens, i, latch_id, latch_is_uav, latch_sign, latch_climb, work, q_na, w_na_a,
    q_out, w_out,
):  # fmt: skip
    """Collision avoidance, eqs. 8-11 (task 2), with the §6.4-6.5 rules, aircraft i.

    Latching, sector sign and completion (§6.5) with v_des = V_g x_a^n, the velocity
    the layers below ask for, and v_o the obstacle's velocity (0 for buildings):

    * activate on the closest candidate in the box that is closing,
      ``(v_des - v_o).c^n > activate_closing V_g |c^n|``; its sign s is latched from
      the sector rule (closest point left of x_w -> s = -1 -> pass right);
    * re-latch to a new such candidate only below ``switch_ratio`` x the current
      distance; with a building latched, UAVs only within ``uav_ignore_factor r_uav``
      (centre distance); with a UAV latched that is not that close, a closing
      building in the box takes over at once (``building_preempts_uav``);
    * complete when ``(v_des - v_o).c^n <= -complete_opening V_g |c^n|``, when
      ``|c^n| > complete_range_factor L_box``, or when the latched one is gone.

    ``uav_cpa``: UAV activation / completion from the closest point of approach; a
    threatening UAV is never ignored and yields only to a closer building.
    ``uav_layer``: UAVs are left to the ``"uav"`` layer. ``box_ground``: the box and
    the sector sign along the ground velocity instead of x_w.

    ``building_climb`` (buildings in 3-D): when a building is latched and the climb
    to its roof + ``climb_margin`` is at most ``climb_safety`` x what the aircraft
    climbs at ``climb_gamma`` over the horizontal distance left after
    ``climb_response`` seconds, the layer climbs over it (``latch_climb[i]``): the x
    axis of the frame below is turned onto its own course at ``max(gamma_below,
    climb_gamma)``, a rotation in the vertical plane as Remark 2 does for the ground;
    it completes once the roof + margin is reached (or by the rules above). With
    ``climb_descent_aware`` a descending aircraft's roof test and climb use its
    altitude at the wall, ``h - v_D d / V_h``.
    Otherwise it turns (Lemma 2); within ``standoff_range`` of a latched building
    the obstacle is put ``standoff_angle x (1 - d / standoff_range)`` behind the
    side, c^c = |c| [-sin b, s cos b, 0], so that the course points away from it.

    ``weigh_obstacles``: every closing building in the box has its say, not only the
    latched one: the turn side is the sign of ``sum(y_k / d_k)`` over them (the
    paper's sector rule when there is one), and a climb completes only once none of
    them is left above the climb.

    Updates the latch ``latch_id[i]``, ``latch_is_uav[i]``, ``latch_sign[i]``,
    ``latch_climb[i]``; writes ``q_ac``, ``w_ac_c``.

    Returns:
        The layer's activity.
    """
    K = sens.p_o_n.shape[1]
    p_n, v_n = sens.p_n[i], sens.v_n[i]
    R_a_n = work.R[i, 0]
    V_g, vd0, vd1, vd2 = _desired_velocity_k(q_na, v_n, R_a_n)
    y0, y1, y2 = _box_y_k(v_n if gp.box_ground else sens.x_w_n[i])
    l_id, l_uav = latch_id[i], latch_is_uav[i]
    climb_reach = math.tan(gp.climb_gamma) * gp.climb_safety
    L_box = gp.box_length * (
        max(1.0, sens.Va[i] / gp.Vd) if gp.detect_speed_scaled else 1.0
    )
    cpa = gp.uav_cpa
    uav_near = gp.uav_ignore_factor * gp.r_uav

    # the latched obstacle among the candidates
    j_l = -1
    if l_id >= 0:
        for k in range(K):
            if (
                sens.valid[i, k]
                and sens.obstacle_id[i, k] == l_id
                and sens.is_uav[i, k] == l_uav
            ):
                j_l = k
                break
    # pass m = -1: the latched one (keep or complete); then every candidate for a
    # new latch: the closest eligible one and the closest eligible building
    keep = False
    cur_dist, centre_l = math.inf, 0.0
    j_c, best, sign_c, climb_c = -1, math.inf, 0.0, False
    j_b, best_b, sign_b, climb_b = -1, math.inf, 0.0, False
    wy, any_high = 0.0, False  # weigh_obstacles: the closing buildings in the box
    climb_over = False
    for m in range(-1, K):
        k = j_l if m < 0 else m
        if k < 0:
            continue
        if m >= 0 and not (sens.in_box[i, k] and sens.valid[i, k]):
            continue  # a new latch needs a candidate in the box (can, below)
        # the candidate's figures for the §6.5 rules
        p_o, p_o_dot = sens.p_o_n[i, k], sens.p_o_dot_n[i, k]
        uav = sens.is_uav[i, k]
        if uav and gp.uav_layer:  # the "uav" layer has the UAVs
            continue
        c0, c1, c2r = p_o[0] - p_n[0], p_o[1] - p_n[1], p_o[2] - p_n[2]  # Lemma 2
        c2 = 0.0 if gp.remark2 else c2r  # Remark 2: zero the z of c^n
        dist = math.sqrt(c0 * c0 + c1 * c1 + c2 * c2)
        raw = math.sqrt(c0 * c0 + c1 * c1 + c2r * c2r)
        centre = raw + (gp.r_uav if uav else 0.0)  # centre distance
        in_box = sens.in_box[i, k] and sens.valid[i, k]
        y_box = c0 * y0 + c1 * y1 + c2r * y2
        sign = -1.0 if y_box < 0.0 else 1.0  # §6.4: left sector -> pass right
        if uav and gp.uav_side_right:
            sign = -1.0
        # §6.5: the velocity asked for by the layers below against the obstacle's
        vo0, vo1, vo2 = (p_o_dot[0], p_o_dot[1], p_o_dot[2]) if uav else (0.0, 0.0, 0.0)
        closing = (vd0 - vo0) * c0 + (vd1 - vo1) * c1 + (vd2 - vo2) * c2
        scale = V_g * dist
        can = in_box and closing > gp.activate_closing * scale
        opening = closing <= -gp.complete_opening * scale
        # 3-D: the climb to roof + margin, and whether it fits before the wall
        need = p_n[2] - sens.roof_D[i, k] + gp.climb_margin
        if gp.climb_descent_aware and v_n[2] > 0.0:  # the altitude at the wall
            need += v_n[2] * dist / max(math.sqrt(v_n[0] ** 2 + v_n[1] ** 2), 1.0)
        run = max(dist - V_g * gp.climb_response, 0.0)
        climb = gp.building_climb and not uav and need <= climb_reach * run
        if gp.building_climb and not uav and need <= 0.0:
            can = False  # already roof + climb_margin up: no threat
        if cpa and uav:  # moving obstacles: closest approach of the centres (3-D)
            f = 1.0 + gp.r_uav / max(raw, 1e-9)
            r0, r1, r2 = c0 * f, c1 * f, c2r * f
            T, d = gp.uav_cpa_horizon, gp.uav_cpa_miss
            t_des, m_des = _cpa(
                r0, r1, r2, vd0 - p_o_dot[0], vd1 - p_o_dot[1], vd2 - p_o_dot[2]
            )
            u0, u1, u2 = v_n[0] - p_o_dot[0], v_n[1] - p_o_dot[1], v_n[2] - p_o_dot[2]
            t_act, m_act = _cpa(r0, r1, r2, u0, u1, u2)
            threat = (t_des > 0.0 and t_des < T and m_des < d) or (
                t_act > 0.0 and t_act < T and m_act < d
            )
            h = gp.uav_cpa_release
            can = in_box and threat
            opening = t_des <= 0.0 or t_des >= h * T or m_des >= h * d
        if m < 0:
            cur_dist, centre_l = dist, centre
            complete = opening or dist > gp.complete_range_factor * L_box
            if latch_climb[i] and need <= 0.0 and not gp.weigh_obstacles:
                complete = True  # over the roof with the margin
            climb_over = latch_climb[i] and need <= 0.0
            keep = not complete
            continue
        # with a building latched, UAVs only when close; with "cpa", a UAV on a
        # predicted near miss is never ignored
        ignored = keep and not l_uav and uav and centre >= uav_near and not cpa
        if can and not uav:
            wy += y_box / max(dist, 1.0)
            any_high = True
        if can and not ignored:
            if dist < best:
                j_c, best, sign_c, climb_c = k, dist, sign, climb
            if not uav and dist < best_b:
                j_b, best_b, sign_b, climb_b = k, dist, sign, climb
    if gp.weigh_obstacles:  # every closing building in the box has its say
        side = -1.0 if wy < 0.0 else 1.0
        if j_c >= 0 and not sens.is_uav[i, j_c]:
            sign_c = side
        sign_b = side
        if climb_over and not any_high:  # over every roof near the path
            keep = False
    switch = j_c >= 0 and (
        not keep or (best < gp.switch_ratio * cur_dist and j_c != j_l)
    )
    # the mirror of the rule above: with a UAV latched that is not close, a building
    # in the box that is closing takes over at once (buildings do not move away)
    if gp.building_preempts_uav:
        preempt = keep and l_uav and centre_l >= uav_near and j_b >= 0
        if cpa:  # a threatening UAV yields only to a building that is closer
            preempt = preempt and best_b < cur_dist
        if preempt:
            j_c, sign_c, climb_c = j_b, sign_b, climb_b
            switch = True
    on = keep or switch
    j = j_c if switch else j_l
    if switch:
        latch_sign[i] = sign_c
        latch_climb[i] = climb_c
    elif not keep:
        latch_sign[i] = 0.0
        latch_climb[i] = False
    if not on:
        latch_id[i], latch_is_uav[i] = -1, False
        _set_identity(q_out, w_out)
        return False
    latch_id[i], latch_is_uav[i] = sens.obstacle_id[i, j], sens.is_uav[i, j]
    s = latch_sign[i]
    if latch_climb[i]:  # over the roof: the course of the frame below, climbing
        _course_at_gamma_k(R_a_n, v_n, 1.0, gp.climb_gamma, work, i, q_out)
        _set3(w_out, 0.0, 0.0, 0.0)
        return True

    c_n, c_a, c_dot_n = work.v[i, 0], work.v[i, 1], work.v[i, 2]
    p_o, p_o_dot = sens.p_o_n[i, j], sens.p_o_dot_n[i, j]
    for k in range(3):
        c_n[k] = p_o[k] - p_n[k]  # Lemma 2: c^n = p_o^n - p^n
        c_dot_n[k] = p_o_dot[k] - v_n[k]  # c_dot^n = p_o_dot^n - v^n (sliding point)
    if gp.remark2:  # Remark 2: zero the z of c^n (and of its rate)
        c_n[2] = 0.0
        c_dot_n[2] = 0.0
    mat_t_vec_k(R_a_n, c_n, c_a)  # eq. 11 corrected: c^e = R_n^e c^n
    axis, e3 = work.v[i, 6], work.v[i, 7]
    beta = 0.0  # standoff: c^c turned behind the side, x away from the wall
    if gp.standoff_angle > 0.0 and not sens.is_uav[i, j]:
        d_h = math.sqrt(c_n[0] * c_n[0] + c_n[1] * c_n[1])
        beta = gp.standoff_angle * max(0.0, 1.0 - d_h / gp.standoff_range)
    _set3(axis, -math.sin(beta), s * math.cos(beta), 0.0)
    _set3(e3, 0.0, 0.0, 1.0)
    quat_from_two_vectors_k(axis, c_a, e3, True, _TWO_VECTORS_MIN_NORM, q_out)  # 8, 10
    c_c = s * norm3(c_n)  # eq. 11: c^c = [0, s|c^e|, 0]
    # eq. 9: w_ec^c = S^+(c^c) [R_e^c S(w_ne^e) R_n^e c^n - R_n^c c_dot^n]
    _los_rate_k(1, c_c, q_out, R_a_n, w_na_a, c_a, c_dot_n, gp.c_min, work, i, w_out)
    return True


# ------------------------------------------------------------------------------ uav


@kernel
def _uav_centre_k(r_uav, p_n, p_o):
    """The other UAV's centre relative to ``p_n``, from the closest point ``p_o`` of
    its protective sphere of radius ``r_uav``: ``(p_o - p)(1 + r_uav / |p_o - p|)``."""
    r0, r1, r2 = p_o[0] - p_n[0], p_o[1] - p_n[1], p_o[2] - p_n[2]
    f = 1.0 + r_uav / max(math.sqrt(r0 * r0 + r1 * r1 + r2 * r2), 1e-9)
    return r0 * f, r1 * f, r2 * f


@kernel
def _cpa_within(r0, r1, r2, u0, u1, u2, T):
    """Closest approach within the horizon of the other at ``r - u t``, 0 <= t <= T
    (r other minus own centre, u own minus other velocity).

    Returns:
        ``(t, m)``: the unclipped time of closest approach [s] (<= 0: opening) and
        the smallest distance over [0, T] [m].
    """
    uu = u0 * u0 + u1 * u1 + u2 * u2
    t = (r0 * u0 + r1 * u1 + r2 * u2) / uu if uu > 1e-9 else 0.0
    tp = min(max(t, 0.0), T)
    m0, m1, m2 = r0 - u0 * tp, r1 - u1 * tp, r2 - u2 * tp
    return t, math.sqrt(m0 * m0 + m1 * m1 + m2 * m2)


@kernel
def _uav_order(tie, r0, r1, r2):
    """+1 if the own UAV is the higher of the pair (r: other minus own centre, NED),
    else -1; within ``tie`` [m] of level, by north then east coordinate. Antisymmetric
    (r -> -r flips it), so that the two UAVs of a pair agree without talking."""
    if r2 > tie:
        return 1.0
    if r2 < -tie:
        return -1.0
    if r0 != 0.0:
        return 1.0 if r0 < 0.0 else -1.0
    return 1.0 if r1 < 0.0 else -1.0


@kernel_inline
def uav_task_k(
    gp, sens, i, dt, uav_partner, uav_direction, uav_clear, building_climb, work,
    q_na, w_na_a, q_out, w_out,
):  # fmt: skip
    """UAV-UAV avoidance in the vertical plane, aircraft i ([PROPOSAL], issue 13).

    One more factor of eq. 18 (the paper's remark after eq. 19): it turns the x axis
    of the frame a left by the layers below onto the same horizontal course at the
    flight-path angle ``+uav_gamma`` (climb) or ``-uav_gamma`` (descend), the channel
    that responds fastest. For each UAV candidate (centre c = p_o + r_uav unit(p_o -
    p), velocity v_o) the closest approach within ``uav_horizon`` is predicted from
    the actual velocities (v^n - v_o) and from the one the layers below ask for
    (V_g x_a^n - v_o); a prediction is a threat when closing and the centres come
    within ``uav_miss``.

    * activate on an actual-velocity threat: the most urgent one is the partner and
      the direction is agreed by the pair's altitude order (:func:`_uav_order`: the
      higher climbs, the lower descends), kept for that partner until completion;
    * while active, every threatening UAV votes by the same order (the partner with
      the agreed direction): all up -> climb, all down -> descend, both -> level;
      with none (the hold), the agreed direction;
    * complete once neither prediction is a threat for ``uav_hold`` seconds.

    Ground avoidance, above it, still stops a descent near the floor; a climb over a
    building below (``building_climb[i]``, the collision latch) is kept: descend and
    level leave it unchanged (identity, still active). The rate of the
    factor is taken as zero (as for a residual slot); the §6.8 filter smooths it.
    Updates ``uav_partner[i]``, ``uav_direction[i]``, ``uav_clear[i]``; writes
    ``q_au``, ``w_au_u``.

    Returns:
        The layer's activity.
    """
    K = sens.p_o_n.shape[1]
    p_n, v_n = sens.p_n[i], sens.v_n[i]
    R_a_n = work.R[i, 0]
    _, vd0, vd1, vd2 = _desired_velocity_k(q_na, v_n, R_a_n)
    T, d = gp.uav_horizon, gp.uav_miss
    on = uav_partner[i] >= 0
    partner, agreed = uav_partner[i], uav_direction[i]
    up, down, threat = False, False, False
    j_u, t_u, dir_u = -1, math.inf, 0.0  # most urgent actual threat
    for k in range(K):
        if not (sens.valid[i, k] and sens.is_uav[i, k]):
            continue
        p_o, v_o = sens.p_o_n[i, k], sens.p_o_dot_n[i, k]
        r0, r1, r2 = _uav_centre_k(gp.r_uav, p_n, p_o)
        t_a, m_a = _cpa_within(
            r0, r1, r2, v_n[0] - v_o[0], v_n[1] - v_o[1], v_n[2] - v_o[2], T
        )
        t_d, m_d = _cpa_within(r0, r1, r2, vd0 - v_o[0], vd1 - v_o[1], vd2 - v_o[2], T)
        act = t_a > 0.0 and m_a < d
        des = t_d > 0.0 and m_d < d
        if not (act or des):
            continue
        j = sens.obstacle_id[i, k]
        dj = agreed if on and j == partner else _uav_order(gp.uav_tie, r0, r1, r2)
        if act and t_a < t_u:
            j_u, t_u, dir_u = j, t_a, dj
        if on or act:
            threat = True
            up = up or dj > 0.0
            down = down or dj < 0.0
    if not on:
        if j_u < 0:
            _set_identity(q_out, w_out)
            return False
        uav_partner[i], uav_direction[i] = j_u, dir_u
        uav_clear[i] = 0.0
    elif threat:
        uav_clear[i] = 0.0
    else:
        uav_clear[i] += dt
        if uav_clear[i] >= gp.uav_hold:
            uav_partner[i], uav_direction[i], uav_clear[i] = -1, 0.0, 0.0
            _set_identity(q_out, w_out)
            return False
    if up and not down:
        c = 1.0
    elif down and not up:
        c = -1.0
    elif up and down:
        c = 0.0
    else:
        c = uav_direction[i]
    if building_climb[i] and c <= 0.0:  # keep a climb over a building below
        _set_identity(q_out, w_out)
        return True
    _course_at_gamma_k(R_a_n, v_n, c, gp.uav_gamma, work, i, q_out)
    _set3(w_out, 0.0, 0.0, 0.0)
    return True


# --------------------------------------------------------------------------- ground


@kernel_inline
def ground_task_k(gp, sens, i, ground_active, work, q_na, w_na_a, q_out, w_out):
    """Ground avoidance, eqs. 12-15 (task 1), eq. 13 corrected (PHYSICS §6.6).

    Activate when the predicted AGL ``AGL - max(0, v_D) t_lookahead <= h_safe`` and the
    frame below descends (``x_a^n . e3 > descend_on``); complete when it no longer
    descends (``x_a^n . e3 <= descend_off``) or the predicted AGL is above ``h_safe +
    ground_release``. AGL is ``h_D`` with Remark 2, else |h^n|.
    ``ground_active[i]`` is the hysteresis (updated); writes ``q_ah``, ``w_ah_h``.

    Returns:
        The layer's activity.
    """
    p, v = sens.p_n[i], sens.v_n[i]
    p_g, p_g_dot = sens.p_g_n[i], sens.p_g_dot_n[i]
    h_n, h_a, h_dot_n = work.v[i, 0], work.v[i, 1], work.v[i, 2]
    for k in range(3):
        h_n[k] = p_g[k] - p[k]  # Lemma 3: h^n = p_g^n - p^n
        h_dot_n[k] = p_g_dot[k] - v[k]
    if gp.remark2:  # Remark 2: zero x, y of h^n
        h_n[0], h_n[1] = 0.0, 0.0
        h_dot_n[0], h_dot_n[1] = 0.0, 0.0
        agl = h_n[2]
    else:
        agl = norm3(h_n)
    R_a_n = work.R[i, 0]
    quat_to_matrix_k(q_na, R_a_n)
    agl_pred = agl - max(v[2], 0.0) * gp.t_lookahead  # §6.6
    descends = R_a_n[2, 0]  # x_a^n . e3
    if ground_active[i]:
        active = descends > gp.descend_off and agl_pred <= gp.h_safe + gp.ground_release
    else:
        active = agl_pred <= gp.h_safe and descends > gp.descend_on
    ground_active[i] = active
    if not active:  # not near the ground: the identity, exactly
        _set_identity(q_out, w_out)
        return False
    mat_t_vec_k(R_a_n, h_n, h_a)  # eq. 15: h^c = R_e^c R_n^e h^n
    e3, e2 = work.v[i, 6], work.v[i, 7]
    _set3(e3, 0.0, 0.0, 1.0)
    _set3(e2, 0.0, 1.0, 0.0)
    quat_from_two_vectors_k(e3, h_a, e2, True, _TWO_VECTORS_MIN_NORM, q_out)  # 12, 14
    h_h = norm3(h_n)  # eq. 15: h^h = [0, 0, |h^c|]
    # eq. 13 corrected (§6.6): S^+(h^h)[R_c^h S(w_ec^c) h^c + R_e^h S(w_ne^e) h^e
    #                                   - R_n^h h_dot^n], via R_c^h S(w_nc^c) h^c
    _los_rate_k(2, h_h, q_out, R_a_n, w_na_a, h_a, h_dot_n, gp.c_min, work, i, w_out)
    return True


# ----------------------------------------------------------------------------- wind


@kernel_inline
def wind_task_k(
    gp, sens, i, dt, wind_x, wind_x_dot, wind_init, work, q_na, w_na_a, q_out, w_out
):
    """Wind compensation, eqs. 16-17 with the axis expressed in h (PHYSICS §6.7).

    q_hd is the crab rotation from the ground velocity to the air velocity, with its
    axis k re-expressed in h (``quat_from_two_vectors(R_n^h v^n, R_n^h v_r^n)``, which
    is eqs. 16-17 with ``k^h = R_n^h k^n``). With ``wind_exact_triangle`` it is instead
    the minimal rotation from e1 to R_n^h x_d, x_d from ``V_a x_d = V_g x_h - w``.
    It passes through the §6.8 filter on ``wind_x[i]`` (sign-continuous with it),
    renormalised, and ``w_hd^d = 2 vec(q_f* (x) q_f_dot)``. The filter steps also when
    ``wind_compensation`` is off (the layer is then inactive).

    Returns:
        The layer's activity.
    """
    R_a_n = work.R[i, 0]
    quat_to_matrix_k(q_na, R_a_n)
    a, b, e3 = work.v[i, 0], work.v[i, 1], work.v[i, 7]
    _set3(e3, 0.0, 0.0, 1.0)
    q_raw = work.q[i, 0]
    if gp.wind_exact_triangle:
        w_n = sens.wind_n[i]
        x0, x1, x2 = R_a_n[0, 0], R_a_n[1, 0], R_a_n[2, 0]  # x_a^n
        Va = max(sens.Va[i], 1e-6)
        xw = x0 * w_n[0] + x1 * w_n[1] + x2 * w_n[2]
        disc = max(
            xw * xw - (w_n[0] * w_n[0] + w_n[1] * w_n[1] + w_n[2] * w_n[2]) + Va * Va,
            0.0,
        )
        V_g = xw + math.sqrt(disc)  # wind triangle, §6.7
        _set3(
            a,
            (V_g * x0 - w_n[0]) / Va,
            (V_g * x1 - w_n[1]) / Va,
            (V_g * x2 - w_n[2]) / Va,
        )  # x_d^n
        mat_t_vec_k(R_a_n, a, b)
        _set3(a, 1.0, 0.0, 0.0)
    else:  # eqs. 16-17: angle and axis of v -> v_r, axis expressed in h (§6.7)
        mat_t_vec_k(R_a_n, sens.v_n[i], a)
        mat_t_vec_k(R_a_n, sens.vr_n[i], b)
    quat_from_two_vectors_k(a, b, e3, True, _TWO_VECTORS_MIN_NORM, q_raw)
    init = wind_init[i]
    x, x_dot = wind_x[i], wind_x_dot[i]
    if not init:
        quat_make_continuous_k(q_raw, x, q_raw)
    coef = filter_coefficients_k(
        gp.wind_filter_omega, dt, gp.filter_zeta, gp.filter_semi_implicit
    )
    filter_step_k(x, x_dot, init, q_raw, coef)  # §6.8
    wind_init[i] = False
    nq = math.sqrt(x[0] * x[0] + x[1] * x[1] + x[2] * x[2] + x[3] * x[3])
    q_f, q_f_dot, conj = work.q[i, 1], work.q[i, 2], work.q[i, 0]
    for k in range(4):
        q_f[k] = x[k] / nq
    d = q_f[0] * x_dot[0] + q_f[1] * x_dot[1] + q_f[2] * x_dot[2] + q_f[3] * x_dot[3]
    for k in range(4):
        q_f_dot[k] = (x_dot[k] - q_f[k] * d) / nq
    quat_conjugate_k(q_f, conj)
    quat_multiply_k(conj, q_f_dot, conj)
    w0, w1, w2 = 2.0 * conj[1], 2.0 * conj[2], 2.0 * conj[3]  # §6.7
    if not gp.wind_compensation:
        _set_identity(q_out, w_out)
        return False
    active = q_f[0] != 1.0 or w0 != 0.0 or w1 != 0.0 or w2 != 0.0
    if not active:
        _set_identity(q_out, w_out)
        return False
    for k in range(4):
        q_out[k] = q_f[k]
    _set3(w_out, w0, w1, w2)
    return True


# ------------------------------------------------------------------------- residual


@kernel
def _clip_rotvec_k(max_angle, rotvec, out):
    """out = rotvec scaled down to at most ``max_angle`` [rad]; non-finite -> zero."""
    r0, r1, r2 = rotvec[0], rotvec[1], rotvec[2]
    if not (math.isfinite(r0) and math.isfinite(r1) and math.isfinite(r2)):
        r0, r1, r2 = 0.0, 0.0, 0.0
    ang = math.sqrt(r0 * r0 + r1 * r1 + r2 * r2)
    scale = max_angle / max(ang, 1e-300) if ang > max_angle else 1.0
    _set3(out, r0 * scale, r1 * scale, r2 * scale)


@kernel_inline
def residual_task_k(
    gp, i, r, dt, res_q_prev, res_x, res_x_dot, res_init, work, rotvec, max_angle,
    q_out, w_out,
):  # fmt: skip
    """Residual slot r of aircraft i: an outside rotation vector ``rotvec`` (3,) [rad].

    Clipped to ``max_angle`` [rad] (``residual_max_angle``, or
    ``residual_detect_angle`` once a threat is detected; a non-finite vector counts
    as zero), turned into
    ``quat_from_rotvec``; its rate is zero, or with ``residual_difference`` the §6.8
    filtered difference ``rotvec(q_prev* (x) q) / dt`` (state ``res_*[i, r]``). A zero
    residual is inactive: the identity, bit for bit.

    Returns:
        The layer's activity.
    """
    rv = work.v[i, 0]
    _clip_rotvec_k(max_angle, rotvec, rv)
    quat_from_rotvec_k(rv, q_out)
    if gp.residual_difference:
        w_raw, dq = work.v[i, 1], work.q[i, 0]
        q_prev = res_q_prev[i, r]
        init = res_init[i, r]
        quat_conjugate_k(q_prev, dq)
        quat_multiply_k(dq, q_out, dq)
        quat_to_rotvec_k(dq, w_raw)
        for k in range(3):
            w_raw[k] = 0.0 if init else w_raw[k] / dt  # no jump on (re)start
        coef = filter_coefficients_k(
            gp.residual_filter_omega, dt, gp.filter_zeta, gp.filter_semi_implicit
        )
        x = res_x[i, r]
        filter_step_k(x, res_x_dot[i, r], init, w_raw, coef)
        res_init[i, r] = False
        for k in range(4):
            q_prev[k] = q_out[k]
        _set3(w_out, x[0], x[1], x[2])
    else:
        _set3(w_out, 0.0, 0.0, 0.0)
    active = (
        rv[0] != 0.0
        or rv[1] != 0.0
        or rv[2] != 0.0
        or w_out[0] != 0.0
        or w_out[1] != 0.0
        or w_out[2] != 0.0
    )
    if not active:
        _set_identity(q_out, w_out)
    return active


@kernel_inline
def threat_detected_k(gp, sens, i, buildings, uavs, ground):
    """A threat that a safety layer sees before it activates, aircraft i (issue 13:
    the limit on the residuals below them starts here).

    ``buildings``: a building in the detection box; ``uavs``: a UAV candidate whose
    closest approach from the actual velocities comes within ``uav_miss`` inside
    ``residual_warn_time`` (centres, as the ``"uav"`` layer predicts), or whose
    centre is within ``residual_warn_range`` and closing; ``ground``:
    the AGL predicted over ``residual_warn_time`` (``AGL - max(0, v_D) T``) at or
    below ``h_safe``.
    """
    p_n, v_n = sens.p_n[i], sens.v_n[i]
    T = gp.residual_warn_time
    if ground:
        agl = sens.p_g_n[i, 2] - p_n[2]
        if agl - max(v_n[2], 0.0) * T <= gp.h_safe:
            return True
    if not (buildings or uavs):
        return False
    for k in range(sens.p_o_n.shape[1]):
        if not sens.valid[i, k]:
            continue
        if not sens.is_uav[i, k]:
            if buildings and sens.in_box[i, k]:
                return True
            continue
        if not uavs:
            continue
        r0, r1, r2 = _uav_centre_k(gp.r_uav, p_n, sens.p_o_n[i, k])
        v_o = sens.p_o_dot_n[i, k]
        t_a, m_a = _cpa_within(
            r0, r1, r2, v_n[0] - v_o[0], v_n[1] - v_o[1], v_n[2] - v_o[2], T
        )
        if t_a > 0.0 and m_a < gp.uav_miss:
            return True
        # near and closing, whatever the straight-line prediction says
        if r0 * r0 + r1 * r1 + r2 * r2 < gp.residual_warn_range**2 and (
            r0 * (v_n[0] - v_o[0]) + r1 * (v_n[1] - v_o[1]) + r2 * (v_n[2] - v_o[2])
            > 0.0
        ):
            return True
    return False


# ------------------------------------------------------------------ batched wrappers


def _layer_arrays(n: int) -> tuple[FloatArray, FloatArray, BoolArray]:
    return np.zeros((n, 4)), np.zeros((n, 3)), np.zeros(n, bool)


def _frame(frame: Frame, n: int) -> tuple[FloatArray, FloatArray]:
    return _arr(frame.q_na, (n, 4)), _arr(frame.w_na_a, (n, 3))


@kernel
def _waypoint_switch_loop(waypoints_n, R_sw, count, index, arrived, p_n):
    for i in range(p_n.shape[0]):
        waypoint_switch_k(waypoints_n, R_sw, count, index, arrived, i, p_n[i])


def waypoint_switch(state: WaypointState, p_n: FloatArray) -> WaypointState:
    """Advance waypoints reached inside their switch radius (PHYSICS §6.2).

    Switching at R_sw = delta keeps |e| >= delta (the shell H(delta, Delta) of Lemma 1),
    before the singularity of eq. 7 at e = 0. Reaching the final one sets ``arrived``.

    Args:
        state: waypoint state.
        p_n: (n, 3) position [m].

    Returns:
        The new state.
    """
    n = len(state.index)
    index = _arr(state.index, (n,), np.int64)
    arrived = _arr(state.arrived, (n,), np.bool_)
    wp = np.asarray(state.waypoints_n, np.float64)
    _waypoint_switch_loop(
        _arr(wp, wp.shape),
        _arr(state.R_sw, wp.shape[:2]),
        _arr(state.count, (n,), np.int64),
        index,
        arrived,
        _arr(p_n, (n, 3)),
    )
    return state._replace(index=index, arrived=arrived)


def waypoint_target(state: WaypointState) -> FloatArray:
    """(n, 3) the current waypoint p_wp^n [m]."""
    return state.waypoints_n[np.arange(len(state.index)), state.index]


@kernel
def _waypoint_loop(gp, work, q_na, w_na_a, p_n, v_n, p_wp_n, active, q, w):
    for i in range(p_n.shape[0]):
        if active[i]:
            waypoint_task_k(
                gp, work, i, q_na[i], w_na_a[i], p_n[i], v_n[i], p_wp_n[i], q[i], w[i]
            )
        else:
            _set_identity(q[i], w[i])


def waypoint_task(
    frame: Frame,
    p_n: FloatArray,
    v_n: FloatArray,
    p_wp_n: FloatArray,
    config: GuidanceConfig,
    active: BoolArray | None = None,
) -> LayerOutput:
    """Waypoint tracking, eqs. 4-7 (task 3), with the roll-free e-frame of §6.2.

    Args:
        frame: the frame a before this layer (n for the paper's order).
        p_n: (n, 3) position [m].
        v_n: (n, 3) ground velocity [m/s].
        p_wp_n: (n, 3) waypoint [m].
        config: guidance config (``e_min``, ``paper_literal``).
        active: (n,) bool, default all True.

    Returns:
        ``q_ae`` (q_ne for a = n), ``w_ae_e`` and ``active``.
    """
    n = np.shape(p_n)[0]
    act = np.ones(n, bool) if active is None else _arr(active, (n,), np.bool_)
    q, w, _ = _layer_arrays(n)
    q_na, w_na = _frame(frame, n)
    _waypoint_loop(
        config.params,
        GuidanceWork.empty(n),
        q_na,
        w_na,
        _arr(p_n, (n, 3)),
        _arr(v_n, (n, 3)),
        _arr(p_wp_n, (n, 3)),
        act,
        q,
        w,
    )
    return LayerOutput(q, w, act)


def detection_box(
    inp: GuidanceInput, config: GuidanceConfig
) -> tuple[BoolArray, FloatArray]:
    """The §6.4 box test on the candidates' closest points (:func:`detection_box_k`),
    for inputs without the world's test; and the candidates' lateral offset.

    If ``inp.in_box`` is given it replaces the point test (masked by validity).

    Args:
        inp: guidance input with candidates.
        config: box dimensions.

    Returns:
        ``in_box`` (n, K) bool (valid ones only) and ``y_box`` (n, K) lateral offset of
        the closest point [m], < 0 on the left.
    """
    p_n = _arr(inp.p_n, np.shape(inp.p_n))
    n = p_n.shape[0]
    p_o_n = _arr(inp.p_o_n, np.shape(inp.p_o_n))
    K = p_o_n.shape[1]
    valid = _arr(True if inp.valid is None else inp.valid, (n, K), np.bool_)
    is_uav = _arr(False if inp.is_uav is None else inp.is_uav, (n, K), np.bool_)
    in_box, y_box = np.zeros((n, K), bool), np.zeros((n, K))
    _detection_box_loop(
        config.params, p_n, _arr(inp.x_w_n, (n, 3)), p_o_n, is_uav, valid, in_box, y_box
    )
    if inp.in_box is not None:
        in_box = _arr(inp.in_box, (n, K), np.bool_) & valid
    return in_box, y_box


@kernel
def _collision_loop(
    gp, sens, latch_id, latch_is_uav, latch_sign, latch_climb, work, q_na, w_na_a, q,
    w, active,
):  # fmt: skip
    for i in range(sens.p_n.shape[0]):
        active[i] = collision_task_k(
            gp, sens, i, latch_id, latch_is_uav, latch_sign, latch_climb, work,
            q_na[i], w_na_a[i], q[i], w[i],
        )  # fmt: skip


def collision_task(
    frame: Frame,
    inp: GuidanceInput,
    latch: CollisionLatch,
    config: GuidanceConfig,
) -> tuple[LayerOutput, CollisionLatch]:
    """Collision avoidance, eqs. 8-11 (task 2), with the §6.4-6.5 rules
    (:func:`collision_task_k`).

    Args:
        frame: the frame a before this layer (e for the paper's order).
        inp: guidance input with obstacle candidates (none: the task stays inactive).
        latch: latch from the previous step.
        config: guidance config.

    Returns:
        (``q_ac``, ``w_ac_c``, ``active``) and the new latch.
    """
    sens = make_sensors(inp, config)
    n = sens.p_n.shape[0]
    q, w, act = _layer_arrays(n)
    q_na, w_na = _frame(frame, n)
    lid = _arr(latch.obstacle_id, (n,), np.int64)
    luav = _arr(latch.is_uav, (n,), np.bool_)
    lsign = _arr(latch.sign, (n,))
    lclimb = _arr(False if latch.climb is None else latch.climb, (n,), np.bool_)
    _collision_loop(
        config.params,
        sens,
        lid,
        luav,
        lsign,
        lclimb,
        GuidanceWork.empty(n),
        q_na,
        w_na,
        q,
        w,
        act,
    )
    return LayerOutput(q, w, act), CollisionLatch(lid, luav, lsign, lclimb)


@kernel
def _ground_loop(gp, sens, ground_active, work, q_na, w_na_a, q, w, active):
    for i in range(sens.p_n.shape[0]):
        active[i] = ground_task_k(
            gp, sens, i, ground_active, work, q_na[i], w_na_a[i], q[i], w[i]
        )


def ground_task(
    frame: Frame,
    inp: GuidanceInput,
    was_active: BoolArray,
    config: GuidanceConfig,
) -> LayerOutput:
    """Ground avoidance, eqs. 12-15 (task 1), eq. 13 corrected (PHYSICS §6.6)
    (:func:`ground_task_k`).

    Args:
        frame: the frame a before this layer (c for the paper's order).
        inp: guidance input (``p_g_n``, ``p_g_dot_n``; flat ground at D = 0 if None).
        was_active: (n,) bool, the layer's activity on the previous step.
        config: guidance config.

    Returns:
        ``q_ah``, ``w_ah_h`` and ``active`` (which is also the new latch).
    """
    sens = make_sensors(inp, config)
    n = sens.p_n.shape[0]
    q, w, act = _layer_arrays(n)
    q_na, w_na = _frame(frame, n)
    on = _arr(was_active, (n,), np.bool_)
    _ground_loop(config.params, sens, on, GuidanceWork.empty(n), q_na, w_na, q, w, act)
    return LayerOutput(q, w, act)


@kernel
def _wind_loop(
    gp, sens, dt, wind_x, wind_x_dot, wind_init, work, q_na, w_na_a, q, w, active
):
    for i in range(sens.p_n.shape[0]):
        active[i] = wind_task_k(
            gp,
            sens,
            i,
            dt,
            wind_x,
            wind_x_dot,
            wind_init,
            work,
            q_na[i],
            w_na_a[i],
            q[i],
            w[i],
        )


def wind_task(
    frame: Frame,
    inp: GuidanceInput,
    filt: FilterState,
    config: GuidanceConfig,
) -> tuple[LayerOutput, FilterState]:
    """Wind compensation, eqs. 16-17 with the axis expressed in h (PHYSICS §6.7)
    (:func:`wind_task_k`).

    Args:
        frame: the frame a before this layer (h for the paper's order).
        inp: guidance input (``vr_n`` or ``wind_n``, ``Va``).
        filt: filter state on q_hd, x (n, 4).
        config: guidance config.

    Returns:
        (``q_ad``, ``w_ad_d``, ``active``) and the new filter state.
    """
    sens = make_sensors(inp, config)
    n = sens.p_n.shape[0]
    q, w, act = _layer_arrays(n)
    q_na, w_na = _frame(frame, n)
    x, xd = _arr(filt.x, (n, 4)), _arr(filt.x_dot, (n, 4))
    init = _arr(filt.init, (n,), np.bool_)
    _wind_loop(
        config.params,
        sens,
        float(inp.dt),
        x,
        xd,
        init,
        GuidanceWork.empty(n),
        q_na,
        w_na,
        q,
        w,
        act,
    )
    return LayerOutput(q, w, act), FilterState(x, xd, init)


def _finite_rotvec(rotvec: ArrayLike) -> FloatArray:
    rv = np.asarray(rotvec, dtype=np.float64)
    if not np.all(np.isfinite(rv)):
        raise ValueError("non-finite value in residual rotation vector")
    return rv


@kernel
def _clip_loop(max_angle, rv, out):
    for i in range(rv.shape[0]):
        _clip_rotvec_k(max_angle, rv[i], out[i])


def clip_rotvec(rotvec: ArrayLike, max_angle: float) -> FloatArray:
    """Scale rotation vectors (n, 3) down to at most ``max_angle`` [rad], keeping axes.

    Raises:
        ValueError: on non-finite input.
    """
    rv = _finite_rotvec(rotvec)
    flat = _arr(rv, rv.shape).reshape(-1, 3)
    out = np.empty_like(flat)
    _clip_loop(float(max_angle), flat, out)
    return out.reshape(rv.shape)


@kernel
def _residual_loop(
    gp, dt, res_q_prev, res_x, res_x_dot, res_init, work, rotvec, q, w, active
):
    for i in range(rotvec.shape[0]):
        active[i] = residual_task_k(
            gp,
            i,
            0,
            dt,
            res_q_prev,
            res_x,
            res_x_dot,
            res_init,
            work,
            rotvec[i],
            gp.residual_max_angle,
            q[i],
            w[i],
        )


def residual_task(
    rotvec: ArrayLike,
    state: ResidualState,
    dt: float,
    config: GuidanceConfig,
) -> tuple[LayerOutput, ResidualState]:
    """A residual slot: an outside rotation inserted where it stands in the product
    (:func:`residual_task_k`).

    The rotation vector is expressed in the frame left by the layers below (its axis has
    the same coordinates in the frame after it), clipped to ``residual_max_angle``
    (default 30 deg) and turned into ``quat_from_rotvec`` (exactly the identity for
    zero).
    Its rate is zero (``residual_rate="zero"``, the default) or the §6.8-filtered
    difference ``rotvec(q_prev* (x) q) / dt`` (``"difference"``). A zero residual is
    inactive and leaves the composite untouched bit for bit.

    Args:
        rotvec: (n, 3) rotation vector [rad].
        state: slot state (used by ``"difference"``).
        dt: step [s].
        config: guidance config.

    Returns:
        (``q_ar``, ``w_ar_r``, ``active``) and the new slot state.

    Raises:
        ValueError: on a non-finite rotation vector.
    """
    rv = _finite_rotvec(rotvec)
    n = rv.shape[0]
    q, w, act = _layer_arrays(n)
    qp = _arr(state.q_prev, (n, 4)).reshape(n, 1, 4)
    x = _arr(state.filt.x, (n, 3)).reshape(n, 1, 3)
    xd = _arr(state.filt.x_dot, (n, 3)).reshape(n, 1, 3)
    init = _arr(state.filt.init, (n,), np.bool_).reshape(n, 1)
    _residual_loop(
        config.params,
        float(dt),
        qp,
        x,
        xd,
        init,
        GuidanceWork.empty(n),
        _arr(rv, (n, 3)),
        q,
        w,
        act,
    )
    if not config.residual_rate == "difference":
        return LayerOutput(q, w, act), state
    return LayerOutput(q, w, act), ResidualState(
        qp[:, 0], FilterState(x[:, 0], xd[:, 0], init[:, 0])
    )
