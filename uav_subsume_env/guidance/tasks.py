"""The paper's guidance tasks as rotation layers (PHYSICS.md §6), batched over aircraft.

Frames and names (STYLE.md §2): ``q_ab`` rotates b-vectors into a,
``quat_to_matrix(q_ab) == R_b_a``; ``w_ab_c`` is the rate of b relative to a,
expressed in c. Positions and velocities are NED (frame n),
ground velocity ``v_n`` [m/s].

Every task is computed **in the frame left by the layers before it** (frame ``a``, given
as the running composite ``q_na``, ``w_na_a``). With the default order this is exactly
the paper: the waypoint task sees ``a = n``, collision avoidance ``a = e`` (c^e = R_n^e
c^n, eq. 11), ground avoidance ``a = c`` (h^c = R_n^c h^n, eq. 15) and wind compensation
``a = h``. Each task returns its own quaternion ``q_{a,new}``, its angular velocity
``w_{a,new}^{new}`` (as the paper writes it) and an ``active`` mask; the composition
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

No function here loops over aircraft.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from uav_subsume_env.rotations import (
    IDENTITY,
    mat_vec,
    quat_conjugate,
    quat_from_rotvec,
    quat_from_two_vectors,
    quat_make_continuous,
    quat_multiply,
    quat_to_matrix,
    quat_to_rotvec,
    skew_pinv,
)

from .filters import FilterState, filter_step

__all__ = [
    "GovernorConfig",
    "GuidanceConfig",
    "GuidanceInput",
    "Frame",
    "LayerOutput",
    "CollisionLatch",
    "WaypointState",
    "ResidualState",
    "clip_rotvec",
    "detection_box",
    "los_rate",
    "waypoint_switch",
    "waypoint_target",
    "waypoint_task",
    "collision_task",
    "ground_task",
    "wind_task",
    "residual_task",
]

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

E1 = np.array([1.0, 0.0, 0.0])
E2 = np.array([0.0, 1.0, 0.0])
E3 = np.array([0.0, 0.0, 1.0])
G = 9.81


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

    @property
    def turn_rate_limit_accel(self) -> float:
        """min(a_max, g tan mu_max) [m/s^2]; divide by V_a for Omega_max (§5.6)."""
        return min(self.a_max, self.g * math.tan(self.mu_max))


_FILTER_METHODS = ("exact", "semi_implicit")
_RESIDUAL_RATES = ("zero", "difference")
_UAV_ACTIVATIONS = ("desired", "cpa")
_UAV_SIDES = ("sector", "right")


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
    c_min: float = 1e-3  # clamp on |c|, |h| inside S^+ [m] (§6.9)
    # ground (§6.6)
    h_safe: float = 40.0  # AGL to keep [m] (paper §4)
    t_lookahead: float = 2.0  # AGL prediction horizon [s]
    descend_on: float = 0.02  # activate only if x_a^n . e3 > this
    descend_off: float = 0.0  # complete when x_a^n . e3 <= this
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
    paper_literal: bool = False
    governor: GovernorConfig = field(default_factory=GovernorConfig)

    def __post_init__(self) -> None:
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
            "c_min",
            "h_safe",
            "wind_filter_omega",
            "w_dot_filter_omega",
            "w_dot_max",
            "filter_zeta",
            "residual_filter_omega",
        )
        for name in positive:
            if not getattr(self, name) > 0:
                raise ValueError(
                    f"GuidanceConfig.{name} must be > 0, got {getattr(self, name)!r}"
                )
        for name in ("r_clear", "t_lookahead", "complete_opening", "activate_closing"):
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
        if not isinstance(self.governor, GovernorConfig):
            raise ValueError("GuidanceConfig.governor must be a GovernorConfig")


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
        in_box: (n, K) bool or None; if given, the world's detection-box test (e.g. the
            separating-axis test of §6.4) replaces the closest-point test done here.
        p_g_n: (n, 3) closest ground point [m]; flat ground ``[p_N, p_E, 0]`` if None.
        p_g_dot_n: (n, 3) its velocity [m/s]; ``[v_N, v_E, 0]`` if None.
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
    """

    obstacle_id: NDArray[np.int64]
    is_uav: BoolArray
    sign: FloatArray

    @classmethod
    def empty(cls, n: int) -> CollisionLatch:
        """No obstacle latched."""
        return cls(np.full(n, -1, np.int64), np.zeros(n, bool), np.zeros(n))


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


# --------------------------------------------------------------------------- helpers


def _norm(v: FloatArray) -> FloatArray:
    return np.sqrt(np.sum(v * v, axis=-1))


def _dot(a: FloatArray, b: FloatArray) -> FloatArray:
    return np.sum(a * b, axis=-1)


def _transpose(R: FloatArray) -> FloatArray:
    return np.swapaxes(R, -1, -2)


def _identity_where(active: BoolArray, q: FloatArray, w: FloatArray) -> LayerOutput:
    q = np.where(active[:, None], q, IDENTITY)
    w = np.where(active[:, None], w, 0.0)
    return LayerOutput(q, w, active)


def _inactive(n: int) -> LayerOutput:
    """Identity, zero rate, nowhere active (what ``_identity_where`` gives for none)."""
    q = np.zeros((n, 4))
    q[:, 0] = 1.0
    return LayerOutput(q, np.zeros((n, 3)), np.zeros(n, bool))


# Component-wise kernels of the hot path. Vectors and quaternions are tuples of (n,)
# arrays, matrices 9-tuples in row-major order. Each reproduces, operation for
# operation, what the ``rotations`` helpers (``np.cross``, ``np.einsum``, ...) compute,
# so results are bit for bit the same (up to the sign of exact zeros), without their
# per-call overhead. ``np.einsum`` sums a length-3 contraction as (p0 + p1) + p2 when
# the contracted axis is strided (a transposed matrix) and as (p0 + p2) + p1 when it is
# contiguous: ``_mv_t`` and ``_mv_c`` follow those two orders.


def _cols(a: FloatArray) -> tuple[FloatArray, ...]:
    if a.shape[1] == 3:
        return a[:, 0], a[:, 1], a[:, 2]
    if a.shape[1] == 4:
        return a[:, 0], a[:, 1], a[:, 2], a[:, 3]
    return tuple(a[:, i] for i in range(a.shape[1]))


def _stack(cols: tuple) -> FloatArray:
    """(n, k) C-contiguous array of k component arrays (``np.stack(cols, -1)``)."""
    out = np.empty((len(cols[0]), len(cols)))
    for i, c in enumerate(cols):
        out[:, i] = c
    return out


def _q2m(q: tuple) -> tuple:
    """``quat_to_matrix`` as a row-major 9-tuple (``q_ab`` -> R_b_a)."""
    w, x, y, z = q
    xx, yy, zz = x * x, y * y, z * z
    xy, xz, yz = x * y, x * z, y * z
    wx, wy, wz = w * x, w * y, w * z
    return (
        1.0 - 2.0 * (yy + zz),
        2.0 * (xy - wz),
        2.0 * (xz + wy),
        2.0 * (xy + wz),
        1.0 - 2.0 * (xx + zz),
        2.0 * (yz - wx),
        2.0 * (xz - wy),
        2.0 * (yz + wx),
        1.0 - 2.0 * (xx + yy),
    )


def _m_array(R: tuple) -> FloatArray:
    """(n, 3, 3) C-contiguous array of a 9-tuple."""
    return _stack(R).reshape(-1, 3, 3)


def _mv_t(R: tuple, v: tuple) -> tuple:
    """``mat_vec(R^T, v)`` (R^T a transposed view: strided einsum order)."""
    v0, v1, v2 = v
    return (
        (R[0] * v0 + R[3] * v1) + R[6] * v2,
        (R[1] * v0 + R[4] * v1) + R[7] * v2,
        (R[2] * v0 + R[5] * v1) + R[8] * v2,
    )


def _mv_c(M: FloatArray, v: tuple) -> tuple:
    """``mat_vec(M, v)``, M a C-contiguous (n, 3, 3) array (contiguous einsum order)."""
    v0, v1, v2 = v
    return tuple(
        (M[:, i, 0] * v0 + M[:, i, 2] * v2) + M[:, i, 1] * v1 for i in range(3)
    )


def _cross(a: tuple, b: tuple) -> tuple:
    a0, a1, a2 = a
    b0, b1, b2 = b
    return (a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0)


def _qmul(a: tuple, b: tuple) -> tuple:
    w1, x1, y1, z1 = a
    w2, x2, y2, z2 = b
    return (
        w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
        w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
        w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
        w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
    )


def _vnorm(v: tuple) -> FloatArray:
    r = v[0] * v[0]
    for c in v[1:]:
        r = r + c * c
    return np.sqrt(r)


def _q_from_two(a: tuple, b: tuple, fallback: FloatArray) -> tuple:
    """``quat_from_two_vectors(a, b, fallback)`` (default ``min_norm``) as a 4-tuple.

    The rare anti-parallel case is handed to the reference implementation.
    """
    na, nb = _vnorm(a), _vnorm(b)
    tiny = (na < 1e-12) | (nb < 1e-12)
    sa = np.where(tiny, 1.0, na)
    sb = np.where(tiny, 1.0, nb)
    ua = (a[0] / sa, a[1] / sa, a[2] / sa)
    ub = (b[0] / sb, b[1] / sb, b[2] / sb)
    d = (ua[0] * ub[0] + ua[1] * ub[1]) + ua[2] * ub[2]
    q = (1.0 + d,) + _cross(ua, ub)
    qn = _vnorm(q)
    if np.any(qn < 1e-7):
        out = quat_from_two_vectors(
            np.stack(np.broadcast_arrays(*a), -1),
            np.stack(np.broadcast_arrays(*b), -1),
            fallback,
        )
        return _cols(out)
    q = tuple(c / qn for c in q)
    if tiny.any():
        q = tuple(np.where(tiny, e, c) for e, c in zip(IDENTITY, q))
    return q


def _pinv_apply(axis: int, s: FloatArray, inner: tuple, min_norm: float) -> tuple:
    """``mat_vec(skew_pinv(x), inner)`` for x = s e_axis (one non-zero component)."""
    n2 = np.maximum(s * s, min_norm * min_norm)
    i0, i1, i2 = inner
    z = np.zeros_like(s)
    if axis == 0:  # x = (s, 0, 0): S+ = [[0,0,0],[0,0,s],[0,-s,0]] / n2
        return (z, (s / n2) * i2, (-s / n2) * i1)
    if axis == 1:  # x = (0, s, 0)
        return ((-s / n2) * i2, z, (s / n2) * i0)
    return ((s / n2) * i1, (-s / n2) * i0, z)  # x = (0, 0, s)


class _FrameMats(NamedTuple):
    """The frame a of a layer, precomputed once: R_a^n, its x axis, R_n^a."""

    q: tuple  # q_na components
    w: tuple  # w_na^a components
    R: tuple  # R_a^n = quat_to_matrix(q_na), row-major 9-tuple
    R_n_a: FloatArray  # (n, 3, 3) transposed view, as ``_frame_mats`` gives


def _frame_ctx(frame: Frame) -> _FrameMats:
    q = _cols(np.asarray(frame.q_na, np.float64))
    R = _q2m(q)
    return _FrameMats(
        q, _cols(np.asarray(frame.w_na_a, np.float64)), R, _transpose(_m_array(R))
    )


def _los_rate_axis(
    axis: int,
    s: FloatArray,
    Rq: tuple,
    R_n_new: FloatArray,
    fm: _FrameMats,
    x_a: tuple,
    x_dot_n: tuple,
    min_norm: float,
) -> tuple:
    """:func:`los_rate` for ``x_new = s e_axis``, ``R_a_new = Rq^T``."""
    cw = _cross(fm.w, x_a)
    t1 = _mv_t(Rq, cw)
    t2 = _mv_c(R_n_new, x_dot_n)
    inner = (t1[0] - t2[0], t1[1] - t2[1], t1[2] - t2[2])
    return _pinv_apply(axis, s, inner, min_norm)


def _layer(active: BoolArray, q: tuple, w: tuple) -> LayerOutput:
    """``_identity_where`` from component tuples."""
    a = active[:, None]
    q = np.where(a, _stack(q), IDENTITY)
    w = np.where(a, _stack(w), 0.0)
    return LayerOutput(q, w, active)


def los_rate(
    x_new: FloatArray,
    R_a_new: FloatArray,
    R_n_new: FloatArray,
    w_na_a: FloatArray,
    x_a: FloatArray,
    x_dot_n: FloatArray,
    min_norm: float,
) -> FloatArray:
    """Line-of-sight rate of a frame that keeps x on a fixed axis (eqs. 7, 9, 13).

    ``w_{a,new}^{new} = S^+(x^new) [R_a^new S(w_na^a) x^a - R_n^new x_dot^n]``.
    With a = n (w_na = 0) and x = e = p_wp - p (x_dot = -v) this is eq. 7; with a = e
    it is eq. 9; with a = c it is eq. 13 as corrected in PHYSICS §6.6, since
    ``R_c^h S(w_ec^c) h^c + R_e^h S(w_ne^e) h^e = R_c^h S(w_nc^c) h^c``.

    Args:
        x_new: (n, 3) x in the new frame, on its target axis (e^e, c^c, h^h) [m].
        R_a_new: (n, 3, 3) R_a^new.
        R_n_new: (n, 3, 3) R_n^new.
        w_na_a: (n, 3) rate of the frame a [rad/s].
        x_a: (n, 3) x in a [m].
        x_dot_n: (n, 3) rate of x in n [m/s].
        min_norm: clamp on |x| inside S^+ [m] (§6.9).

    Returns:
        (n, 3) w_{a,new}^{new} [rad/s], orthogonal to x_new.
    """
    inner = mat_vec(R_a_new, np.cross(w_na_a, x_a)) - mat_vec(R_n_new, x_dot_n)
    return mat_vec(skew_pinv(x_new, min_norm=min_norm), inner)


def _frame_mats(frame: Frame) -> tuple[FloatArray, FloatArray]:
    """(R_n_a, x_a_n): the matrix from n to a and a's x axis in n."""
    R_a_n = quat_to_matrix(frame.q_na)
    return _transpose(R_a_n), R_a_n[..., :, 0]


# --------------------------------------------------------------------------- waypoint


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
    idx = state.index
    r = np.arange(len(idx))
    p_wp_n = state.waypoints_n[r, idx]
    r_sw = state.R_sw[r, idx]
    reached = (state.count > 0) & ~state.arrived & (_norm(p_wp_n - p_n) < r_sw)
    last = idx >= state.count - 1
    return state._replace(
        index=np.where(reached & ~last, idx + 1, idx),
        arrived=state.arrived | (reached & last),
    )


def waypoint_target(state: WaypointState) -> FloatArray:
    """(n, 3) the current waypoint p_wp^n [m]."""
    return state.waypoints_n[np.arange(len(state.index)), state.index]


def _roll_free_quat(e_a: FloatArray) -> FloatArray:
    """q = q_z(chi) (x) q_y(gamma) with x along e, no roll (PHYSICS §6.2)."""
    chi = np.arctan2(e_a[:, 1], e_a[:, 0])
    gam = np.arctan2(-e_a[:, 2], np.hypot(e_a[:, 0], e_a[:, 1]))
    z = np.zeros_like(chi)
    q_z = np.stack((np.cos(0.5 * chi), z, z, np.sin(0.5 * chi)), -1)
    q_y = np.stack((np.cos(0.5 * gam), z, np.sin(0.5 * gam), z), -1)
    return quat_multiply(q_z, q_y)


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
    n = p_n.shape[0]
    active = np.ones(n, bool) if active is None else np.asarray(active, bool)
    fm = _frame_ctx(frame)
    e_n = _cols(np.asarray(p_wp_n, np.float64) - p_n)  # eq. 4
    e_a = _mv_t(fm.R, e_n)
    if config.paper_literal:
        q_ae = _q_from_two(tuple(E1), e_a, E3)  # eqs. 5-6 as printed
    else:
        q_ae = _roll_free_q(e_a)  # eqs. 5-6, roll-free (PHYSICS §6.2)
    s = _vnorm(e_n)  # eq. 4: e^e = [|e^n|, 0, 0]
    Rq = _q2m(q_ae)
    R_n_e = _transpose(_m_array(Rq)) @ fm.R_n_a
    # eq. 7 with the true S^+ and |e| >= e_min: w_ne^e = S^+(e^e) R_n^e v^n
    v = _cols(-np.asarray(v_n, np.float64))
    w_ae_e = _los_rate_axis(0, s, Rq, R_n_e, fm, e_a, v, config.e_min)
    return _layer(active, q_ae, w_ae_e)


def _roll_free_q(e_a: tuple) -> tuple:
    """:func:`_roll_free_quat` as a 4-tuple (q_z (x) q_y written out)."""
    chi = np.arctan2(e_a[1], e_a[0])
    gam = np.arctan2(-e_a[2], np.hypot(e_a[0], e_a[1]))
    cz, sz = np.cos(0.5 * chi), np.sin(0.5 * chi)
    cy, sy = np.cos(0.5 * gam), np.sin(0.5 * gam)
    return (cz * cy, -(sz * sy), cz * sy, sz * cy)


# --------------------------------------------------------------------------- collision


def _box_axes(x_w_n: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Roll-free box axes from x_w: x = x_w, y = right and level, z = x × y."""
    x = x_w_n / np.maximum(_norm(x_w_n), 1e-12)[:, None]
    y = np.cross(E3, x)  # right of the horizontal projection of x_w
    ny = _norm(y)
    y = np.where((ny > 1e-9)[:, None], y / np.maximum(ny, 1e-12)[:, None], E2)
    return x, y, np.cross(x, y)


def detection_box(
    inp: GuidanceInput, config: GuidanceConfig
) -> tuple[BoolArray, FloatArray]:
    """The §6.4 box test on the candidates' closest points, and their lateral offset.

    Buildings (extruded footprints, Remark 2) are tested in the horizontal plane: the
    closest point within ``[-r_clear, L + r_clear]`` along the horizontal projection of
    x_w and within ``W + r_clear`` across. UAVs in 3-D: the protective sphere (centre =
    closest point + r_uav * unit(c)) meets the box ``[0, L] x [-W, W] x [-H, H]``, or
    the centre distance is below ``uav_proximity``. If ``inp.in_box`` is given it
    replaces the point test.

    The box is fixed to the wind frame's direction x_w; its y axis is level (right of
    the horizontal projection of x_w), so that banking does not swing the box.

    Args:
        inp: guidance input with candidates.
        config: box dimensions.

    Returns:
        ``in_box`` (n, K) bool (valid ones only) and ``y_box`` (n, K) lateral offset of
        the closest point [m], < 0 on the left.
    """
    x_b, y_b, z_b = _box_axes(inp.x_w_n)
    rel = inp.p_o_n - inp.p_n[:, None, :]  # (n, K, 3) [self, candidate, xyz]
    y_rel = np.einsum("nkj,nj->nk", rel, y_b)
    if inp.in_box is not None:
        return np.asarray(inp.in_box, bool) & inp.valid, y_rel
    L, W, H = config.box_length, config.box_half_width, config.box_half_height
    # buildings: horizontal, footprint inflated by r_clear
    xh = x_b.copy()
    xh[:, 2] = 0.0
    nxh = _norm(xh)
    xh = np.where((nxh > 1e-9)[:, None], xh / np.maximum(nxh, 1e-12)[:, None], 0.0)
    along_h = np.einsum("nkj,nj->nk", rel, xh)
    rc = config.r_clear
    bld = (along_h >= -rc) & (along_h <= L + rc) & (np.abs(y_rel) <= W + rc)
    # UAVs: sphere-box distance, in 3-D
    d = _norm(rel)
    centre = rel + config.r_uav * rel / np.maximum(d, 1e-12)[..., None]
    cx = np.einsum("nkj,nj->nk", centre, x_b)
    cy = np.einsum("nkj,nj->nk", centre, y_b)
    cz = np.einsum("nkj,nj->nk", centre, z_b)
    dx = np.maximum(np.maximum(-cx, cx - L), 0.0)
    dy = np.maximum(np.abs(cy) - W, 0.0)
    dz = np.maximum(np.abs(cz) - H, 0.0)
    uav = (dx * dx + dy * dy + dz * dz <= config.r_uav**2) | (
        d + config.r_uav < config.uav_proximity
    )
    return np.where(inp.is_uav, uav, bld) & inp.valid, y_rel


def collision_task(
    frame: Frame,
    inp: GuidanceInput,
    latch: CollisionLatch,
    config: GuidanceConfig,
) -> tuple[LayerOutput, CollisionLatch]:
    """Collision avoidance, eqs. 8-11 (task 2), with the §6.4-6.5 rules.

    Activation, latching, sector sign and completion (§6.5), with v_des = V_g x_a^n the
    velocity asked for by the layers below and v_o the obstacle's velocity (0 for
    buildings, ``p_o_dot_n`` for UAVs):

    * activate on the closest candidate that is in the box and closing,
      ``(v_des - v_o).c^n > activate_closing V_g |c^n|``; its sign s is latched from the
      sector rule (closest point left of x_w -> s = -1 -> pass right);
    * re-latch to a new such candidate only below ``switch_ratio`` x the current
      distance; with a building latched, UAVs only within ``uav_ignore_factor r_uav``
      (centre distance); with a UAV latched that is not that close, a closing
      building in the box takes over at once (``building_preempts_uav``);
    * complete when ``(v_des - v_o).c^n <= -complete_opening V_g |c^n|``, when
      ``|c^n| > complete_range_factor L_box``, or when the latched one is gone from the
      candidates.

    For UAV obstacles with ``uav_activation="cpa"`` (an option), activation and
    completion use the closest point of approach instead (see :class:`GuidanceConfig`),
    a threatening UAV is never ignored while a building is latched, and it yields only
    to a building that is closer. ``uav_side="right"`` fixes s = -1 for UAVs.

    Args:
        frame: the frame a before this layer (e for the paper's order).
        inp: guidance input with obstacle candidates (none: the task stays inactive).
        latch: latch from the previous step.
        config: guidance config.

    Returns:
        (``q_ac``, ``w_ac_c``, ``active``) and the new latch.
    """
    n = inp.p_n.shape[0]
    if inp.p_o_n is None or np.shape(inp.p_o_n)[1] == 0:
        return _identity_where(
            np.zeros(n, bool), np.tile(IDENTITY, (n, 1)), np.zeros((n, 3))
        ), CollisionLatch.empty(n)
    p_o_n = np.asarray(inp.p_o_n, np.float64)
    K = p_o_n.shape[1]
    p_o_dot_n = (
        np.zeros_like(p_o_n)
        if inp.p_o_dot_n is None
        else np.asarray(inp.p_o_dot_n, np.float64)
    )
    valid = np.ones((n, K), bool) if inp.valid is None else np.asarray(inp.valid, bool)
    is_uav = (
        np.zeros((n, K), bool) if inp.is_uav is None else np.asarray(inp.is_uav, bool)
    )
    ids = (
        np.broadcast_to(np.arange(K), (n, K))
        if inp.obstacle_id is None
        else np.asarray(inp.obstacle_id, np.int64)
    )
    inp = inp._replace(p_o_n=p_o_n, valid=valid, is_uav=is_uav)

    c_raw = p_o_n - inp.p_n[:, None, :]
    c_n = c_raw  # (n, K, 3); Lemma 2: c^n = p_o^n - p^n
    c_dot_n = (
        p_o_dot_n - inp.v_n[:, None, :]
    )  # c_dot^n = p_o_dot^n - v^n (sliding point)
    if config.remark2:  # Remark 2: zero the z of c^n (and of its rate)
        c_n = c_n * np.array([1.0, 1.0, 0.0])
        c_dot_n = c_dot_n * np.array([1.0, 1.0, 0.0])
    dist = _norm(c_n)  # (n, K)
    centre_dist = _norm(c_raw) + np.where(is_uav, config.r_uav, 0)
    if inp.in_box is not None:  # the world's box test: only the lateral offset here
        in_box = np.asarray(inp.in_box, bool) & valid
        y_box = np.einsum("nkj,nj->nk", c_raw, _box_y(inp.x_w_n))
    else:
        in_box, y_box = detection_box(inp, config)
    sector_sign = np.where(y_box < 0.0, -1.0, 1.0)  # §6.4: left sector -> pass right

    fm = _frame_ctx(frame)
    x_a_n = fm.R_n_a[:, 0, :]  # a's x axis in n (the first column of R_a^n)
    V_g = _norm(inp.v_n)
    v_des = V_g[:, None] * x_a_n  # §6.5: velocity the lower layers ask for
    v_o = np.where(is_uav[..., None], p_o_dot_n, 0.0)
    closing = np.einsum("nkj,nkj->nk", v_des[:, None, :] - v_o, c_n)
    scale = V_g[:, None] * dist
    can_activate = in_box & (closing > config.activate_closing * scale)
    opening = closing <= -config.complete_opening * scale
    if config.uav_activation == "cpa" and is_uav.any():
        # moving obstacles: closest point of approach of the centres (3-D)
        r_c = c_raw * (1.0 + config.r_uav / np.maximum(_norm(c_raw), 1e-9))[..., None]
        T, d = config.uav_cpa_horizon, config.uav_cpa_miss
        t_des, m_des = _cpa(r_c, v_des[:, None, :] - p_o_dot_n)
        t_act, m_act = _cpa(r_c, inp.v_n[:, None, :] - p_o_dot_n)
        threat = ((t_des > 0) & (t_des < T) & (m_des < d)) | (
            (t_act > 0) & (t_act < T) & (m_act < d)
        )
        h = config.uav_cpa_release
        safe = (t_des <= 0) | (t_des >= h * T) | (m_des >= h * d)
        can_activate = np.where(is_uav, in_box & threat, can_activate)
        opening = np.where(is_uav, safe, opening)
    if config.uav_side == "right":
        sector_sign = np.where(is_uav, -1.0, sector_sign)

    # the latched obstacle among the candidates
    match = (
        valid
        & (ids == latch.obstacle_id[:, None])
        & (is_uav == latch.is_uav[:, None])
        & (latch.obstacle_id[:, None] >= 0)
    )
    has = np.any(match, axis=1)
    j_l = np.argmax(match, axis=1)
    take = np.arange(n)
    cur_dist = np.where(has, dist[take, j_l], np.inf)
    complete = opening[take, j_l] | (
        cur_dist > config.complete_range_factor * config.box_length
    )
    keep = has & ~complete

    # new candidates: closest eligible one
    bld_latched = keep & ~latch.is_uav
    cpa = config.uav_activation == "cpa"
    # with "cpa", a UAV on a predicted near miss is never ignored (its activation
    # test already is the threat test); it still needs switch_ratio x the distance
    eligible = can_activate & ~(
        bld_latched[:, None]
        & is_uav
        & (centre_dist >= config.uav_ignore_factor * config.r_uav)
        & (not cpa)
    )
    cand_dist = np.where(eligible, dist, np.inf)
    j_c = np.argmin(cand_dist, axis=1)
    best = cand_dist[take, j_c]
    switch = np.isfinite(best) & (
        ~keep | ((best < config.switch_ratio * cur_dist) & (j_c != j_l))
    )
    # the mirror of the rule above: with a UAV latched that is not close (centre
    # distance >= uav_ignore_factor r_uav), a building in the box that is closing
    # takes over at once. Buildings do not move out of the way; waiting for the
    # switch_ratio rule lets one come within a few metres before it is avoided.
    if config.building_preempts_uav:
        cand_b = np.where(eligible & ~is_uav, dist, np.inf)
        j_b = np.argmin(cand_b, axis=1)
        preempt = (
            keep
            & latch.is_uav
            & (centre_dist[take, j_l] >= config.uav_ignore_factor * config.r_uav)
            & np.isfinite(cand_b[take, j_b])
        )
        if cpa:  # a threatening UAV yields only to a building that is closer
            preempt &= cand_b[take, j_b] < cur_dist
        j_c = np.where(preempt, j_b, j_c)
        switch = switch | preempt
    on = keep | switch
    j = np.where(switch, j_c, j_l)
    sign = np.where(switch, sector_sign[take, j_c], np.where(keep, latch.sign, 0.0))
    new_latch = CollisionLatch(
        np.where(on, ids[take, j], -1).astype(np.int64),
        np.where(on, is_uav[take, j], False),
        sign,
    )

    if not on.any():  # nobody avoids anything: the identity, exactly
        return _inactive(n), new_latch
    c_n_j = np.where(on[:, None], c_n[take, j], E2)  # placeholder where off
    c_dot_j = np.where(on[:, None], c_dot_n[take, j], 0.0)
    s = np.where(on, sign, 1.0)
    c_a = _mv_t(fm.R, _cols(c_n_j))  # eq. 11 corrected: c^e = R_n^e c^n
    z = 0.0 * s
    q_ac = _q_from_two((z, s, z), c_a, E3)  # eqs. 8, 10 (minimal)
    c_c = s * _norm(c_n_j)  # eq. 11: c^c = [0, s|c^e|, 0]
    Rq = _q2m(q_ac)
    R_n_c = _transpose(_m_array(Rq)) @ fm.R_n_a
    # eq. 9: w_ec^c = S^+(c^c) [R_e^c S(w_ne^e) R_n^e c^n - R_n^c c_dot^n]
    w_ac_c = _los_rate_axis(1, c_c, Rq, R_n_c, fm, c_a, _cols(c_dot_j), config.c_min)
    return _layer(on, q_ac, w_ac_c), new_latch


def _cpa(r: FloatArray, u: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Time and miss distance of the closest approach, (n, K) each.

    ``r`` (n, K, 3) other minus own position [m], ``u`` (n, K, 3) own minus other
    velocity [m/s]: the other is at ``r - u t``. With no relative motion, t = 0 and
    the miss is the current distance.
    """
    uu = np.sum(u * u, axis=-1)
    t = np.where(uu > 1e-9, np.sum(r * u, axis=-1) / np.maximum(uu, 1e-9), 0.0)
    m = _norm(r - u * np.maximum(t, 0.0)[..., None])
    return t, m


def _box_y(x_w_n: FloatArray) -> FloatArray:
    """The y axis of :func:`_box_axes` alone, (n, 3)."""
    x_w_n = np.asarray(x_w_n, np.float64)
    nx = np.maximum(_norm(x_w_n), 1e-12)
    x0, x1 = x_w_n[:, 0] / nx, x_w_n[:, 1] / nx
    y = np.zeros((len(nx), 3))
    y[:, 0] = -x1  # E3 x x
    y[:, 1] = x0
    ny = np.sqrt(y[:, 0] * y[:, 0] + y[:, 1] * y[:, 1])
    ok = (ny > 1e-9)[:, None]
    return np.where(ok, y / np.maximum(ny, 1e-12)[:, None], E2)


# --------------------------------------------------------------------------- ground


def ground_task(
    frame: Frame,
    inp: GuidanceInput,
    was_active: BoolArray,
    config: GuidanceConfig,
) -> LayerOutput:
    """Ground avoidance, eqs. 12-15 (task 1), eq. 13 corrected (PHYSICS §6.6).

    Activate when the predicted AGL ``AGL - max(0, v_D) t_lookahead <= h_safe`` and the
    frame below descends (``x_a^n . e3 > descend_on``); complete when it no longer
    descends (``x_a^n . e3 <= descend_off``). AGL is ``h_D`` with Remark 2, else |h^n|.

    Args:
        frame: the frame a before this layer (c for the paper's order).
        inp: guidance input (``p_g_n``, ``p_g_dot_n``; flat ground at D = 0 if None).
        was_active: (n,) bool, the layer's activity on the previous step.
        config: guidance config.

    Returns:
        ``q_ah``, ``w_ah_h`` and ``active`` (which is also the new latch).
    """
    p_n, v_n = inp.p_n, inp.v_n
    n = p_n.shape[0]
    if inp.p_g_n is None:
        p_g_n = p_n * np.array([1.0, 1.0, 0.0])
        p_g_dot_n = v_n * np.array([1.0, 1.0, 0.0])
    else:
        p_g_n = np.asarray(inp.p_g_n, np.float64)
        p_g_dot_n = (
            np.zeros((n, 3))
            if inp.p_g_dot_n is None
            else np.asarray(inp.p_g_dot_n, np.float64)
        )
    h_n = p_g_n - p_n  # Lemma 3: h^n = p_g^n - p^n
    h_dot_n = p_g_dot_n - v_n
    if config.remark2:  # Remark 2: zero x, y of h^n
        h_n = h_n * np.array([0.0, 0.0, 1.0])
        h_dot_n = h_dot_n * np.array([0.0, 0.0, 1.0])
        agl = h_n[:, 2]
    else:
        agl = _norm(h_n)
    fm = _frame_ctx(frame)
    agl_pred = agl - np.maximum(v_n[:, 2], 0.0) * config.t_lookahead  # §6.6
    descends = fm.R[6]  # x_a^n . e3
    activate = (agl_pred <= config.h_safe) & (descends > config.descend_on)
    active = np.where(was_active, descends > config.descend_off, activate)
    if not active.any():  # not near the ground: the identity, exactly
        return _inactive(n)

    h_a = _mv_t(fm.R, _cols(h_n))  # eq. 15: h^c = R_e^c R_n^e h^n
    q_ah = _q_from_two((0.0, 0.0, 1.0), h_a, E2)  # eqs. 12, 14 (minimal rotation)
    h_h = _norm(h_n)  # eq. 15: h^h = [0, 0, |h^c|]
    Rq = _q2m(q_ah)
    R_n_h = _transpose(_m_array(Rq)) @ fm.R_n_a
    # eq. 13 corrected (§6.6): S^+(h^h)[R_c^h S(w_ec^c) h^c + R_e^h S(w_ne^e) h^e
    #                                   - R_n^h h_dot^n], via R_c^h S(w_nc^c) h^c
    w_ah_h = _los_rate_axis(2, h_h, Rq, R_n_h, fm, h_a, _cols(h_dot_n), config.c_min)
    return _layer(active, q_ah, w_ah_h)


# --------------------------------------------------------------------------- wind


def wind_task(
    frame: Frame,
    inp: GuidanceInput,
    filt: FilterState,
    config: GuidanceConfig,
) -> tuple[LayerOutput, FilterState]:
    """Wind compensation, eqs. 16-17 with the axis expressed in h (PHYSICS §6.7).

    q_hd is the crab rotation from the ground velocity to the air velocity, with its
    axis k re-expressed in h (``quat_from_two_vectors(R_n^h v^n, R_n^h v_r^n)``, which
    is eqs. 16-17 with ``k^h = R_n^h k^n``). With ``wind_exact_triangle`` it is instead
    the minimal rotation from e1 to R_n^h x_d, x_d from ``V_a x_d = V_g x_h - w``.
    The result is passed through the §6.8 filter (``wind_filter_omega``), renormalised,
    and ``w_hd^d = 2 vec(q_f* (x) q_f_dot)``.

    Args:
        frame: the frame a before this layer (h for the paper's order).
        inp: guidance input (``vr_n`` or ``wind_n``, ``Va``).
        filt: filter state on q_hd, x (n, 4).
        config: guidance config.

    Returns:
        (``q_ad``, ``w_ad_d``, ``active``) and the new filter state.
    """
    n = inp.p_n.shape[0]
    v_n = inp.v_n
    wind_n = np.zeros((n, 3)) if inp.wind_n is None else np.asarray(inp.wind_n)
    fm = _frame_ctx(frame)
    if config.wind_exact_triangle:
        x_a_n = fm.R_n_a[:, 0, :]
        Va = np.maximum(np.asarray(inp.Va, np.float64), 1e-6)
        xw = _dot(x_a_n, wind_n)
        disc = np.maximum(xw * xw - _dot(wind_n, wind_n) + Va * Va, 0.0)
        V_g = xw + np.sqrt(disc)  # wind triangle, §6.7
        x_d_n = (V_g[:, None] * x_a_n - wind_n) / Va[:, None]
        q_raw = _q_from_two(tuple(E1), _mv_t(fm.R, _cols(x_d_n)), E3)
    else:
        vr_n = v_n - wind_n if inp.vr_n is None else np.asarray(inp.vr_n)
        # eqs. 16-17: angle and axis of v -> v_r, axis expressed in h (§6.7)
        R = fm.R
        q_raw = _q_from_two(_mv_t(R, _cols(v_n)), _mv_t(R, _cols(vr_n)), E3)
    q_raw = _stack(q_raw)
    q_raw = np.where(filt.init[:, None], q_raw, quat_make_continuous(q_raw, filt.x))
    filt = filter_step(
        filt,
        q_raw,
        inp.dt,
        config.wind_filter_omega,
        config.filter_zeta,
        config.filter_method,
    )  # §6.8
    nq = _norm(filt.x)[:, None]
    q_f = filt.x / nq
    q_f_dot = (filt.x_dot - q_f * _dot(q_f, filt.x_dot)[:, None]) / nq
    qc = _cols(q_f)
    conj = (qc[0], -qc[1], -qc[2], -qc[3])
    _, w0, w1, w2 = _qmul(conj, _cols(q_f_dot))
    w_ad_d = (2.0 * w0, 2.0 * w1, 2.0 * w2)  # §6.7
    if not config.wind_compensation:
        return _inactive(n), filt
    active = (
        (qc[0] != 1.0) | (w_ad_d[0] != 0.0) | (w_ad_d[1] != 0.0) | (w_ad_d[2] != 0.0)
    )
    return _layer(active, qc, w_ad_d), filt


# --------------------------------------------------------------------------- residual


def clip_rotvec(rotvec: ArrayLike, max_angle: float) -> FloatArray:
    """Scale rotation vectors (n, 3) down to at most ``max_angle`` [rad], keeping axes.

    Raises:
        ValueError: on non-finite input.
    """
    rv = np.asarray(rotvec, dtype=np.float64)
    if not np.all(np.isfinite(rv)):
        raise ValueError("non-finite value in residual rotation vector")
    ang = _norm(rv)
    scale = np.where(ang > max_angle, max_angle / np.maximum(ang, 1e-300), 1.0)
    return rv * scale[..., None]


def residual_task(
    rotvec: ArrayLike,
    state: ResidualState,
    dt: float,
    config: GuidanceConfig,
) -> tuple[LayerOutput, ResidualState]:
    """A residual slot: an outside rotation inserted where it stands in the product.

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
    """
    rv = clip_rotvec(rotvec, config.residual_max_angle)
    q = quat_from_rotvec(rv)
    if config.residual_rate == "difference":
        w_raw = quat_to_rotvec(quat_multiply(quat_conjugate(state.q_prev), q)) / dt
        w_raw = np.where(state.filt.init[:, None], 0.0, w_raw)  # no jump on (re)start
        filt = filter_step(
            state.filt,
            w_raw,
            dt,
            config.residual_filter_omega,
            config.filter_zeta,
            config.filter_method,
        )
        w = filt.x
        state = ResidualState(q, filt)
    else:
        w = np.zeros_like(rv)
    active = np.any(rv != 0.0, axis=1) | np.any(w != 0.0, axis=1)
    return _identity_where(active, q, w), state
