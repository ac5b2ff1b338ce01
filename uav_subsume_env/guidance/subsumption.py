"""Subsumption by composite rotations: eqs. 18-19 for any ordered list of layers.

Frames and names as in :mod:`uav_subsume_env.guidance.tasks` (``q_ab`` rotates b into a,
``w_ab_c`` rate of b relative to a in c). The layers are listed **lowest priority
first**; the paper's are ``("waypoint", "collision", "ground", "wind")``
(:data:`PAPER_LAYERS`):

    q_nd   = q_ne (x) q_ec (x) q_ch (x) q_hd                                   (18)
    w_nd^d = R_e^d w_ne^e + R_c^d w_ec^c + R_h^d w_ch^h + w_hd^d               (19)

The default (:data:`DEFAULT_LAYERS`) adds ``"uav"``, UAV-UAV avoidance in the vertical
plane, as one more factor between collision (then buildings only) and ground:
``("waypoint", "collision", "uav", "ground", "wind")``.

:func:`compose_k` evaluates the layers in order. Each task sees its input vectors
rotated into the frame left by the layers before it (c^e = R_n^e c^n, ...), which is
what makes a later (higher) layer win: its factor fixes the final direction whatever
came before. A layer that is inactive or completed contributes the identity and zero
rate; it is skipped exactly, so it changes no bit of the result. Residual slots,
``"residual"`` or ``"residual_<tag>"``, take one bounded rotation vector per aircraft
from outside, e.g. ``("waypoint", "residual", "collision", "ground", "wind")``: whatever
the residual does, ground and collision avoidance still win where they are active.

Layer dispatch is data-driven (so that registered layers can join later, issue 16): a
layer list is an int64 array of layer codes (:data:`LAYER_WAYPOINT` ...
:data:`LAYER_RESIDUAL`, see :func:`layer_codes`) with a per-layer slot index (the
residual slot for ``LAYER_RESIDUAL``, -1 otherwise), looped over in the compiled
composer. Codes from :data:`LAYER_USER0` on are reserved for registered layers; an
unknown code is an inactive layer.

Compiled kernels, per aircraft ``i`` for the rows ``i0 <= i < i1`` (the compiled driver
calls them directly on ``SubsumptionGuidance.params``, ``.codes``, ``.slots``,
``.kstate``, once per chunk of envs and substep: an out-of-line call per aircraft
copied ~530 machine words of arguments, more than the work it did):
``compose_k`` (eqs. 18-19), ``guidance_step_k`` (compose, sign continuity, the §6.8 rate
filter and clip, the speed subsumption, the outputs) and ``guidance_waypoint_k``
(waypoint switching only, for the action modes that bypass the guidance).

Wiring, once per physics substep (guidance imports only ``rotations``; the world is
queried by the caller and reaches guidance as arrays)::

    guidance = SubsumptionGuidance(config, n, layers=...)
    guidance.set_waypoints(waypoints_n)          # (n, W, 3); reset(mask) on env reset
    governor = ReferenceGovernor(config, n)
    ...
    inp = GuidanceInput(p_n, v_n, Va, x_w_n, dt, wind_n=..., vr_n=...,
                        p_o_n=..., p_o_dot_n=..., obstacle_id=..., is_uav=...,
                        valid=..., in_box=...,
                        p_g_n=..., p_g_dot_n=...)       # own state + world queries
    out = guidance(inp, residuals)                       # GuidanceOutput
    ref = governor(out, inp)                             # Reference (PHYSICS §5.6)
    delta = autopilot(x, wind_n, ref.q, ref.w, ref.w_dot, out.Vd, dt)

With ``config.paper_literal`` the governor hands q_nd, w_nd_d and the filtered
w_nd_d_dot straight through.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from uav_subsume_env._jit import kernel, kernel_inline
from uav_subsume_env.rotations import (
    IDENTITY,
    mat_t_vec_k,
    mat_vec,
    quat_from_rotvec_k,
    quat_make_continuous_k,
    quat_multiply,
    quat_multiply_k,
    quat_to_matrix,
    quat_to_matrix_k,
    quat_to_rotvec_k,
)

from .filters import FilterState, filter_coefficients_k, filter_step_k
from .layers import LayerView, call_layer_k, get_layer, is_registered, user_layers
from .tasks import (
    RESIDUAL_NAME,
    TASK_NAMES,
    CollisionLatch,
    GuidanceConfig,
    GuidanceInput,
    GuidanceParams,
    GuidanceWork,
    ResidualState,
    UavLatch,
    WaypointState,
    _arr,
    _set_identity,
    collision_task_k,
    ground_task_k,
    make_sensors,
    residual_task_k,
    threat_detected_k,
    uav_task_k,
    waypoint_switch_k,
    waypoint_task_k,
    wind_task_k,
)

__all__ = [
    "DEFAULT_LAYERS",
    "PAPER_LAYERS",
    "TASK_NAMES",
    "SPEED_GATE_LAYERS",
    "LAYER_WAYPOINT",
    "LAYER_COLLISION",
    "LAYER_GROUND",
    "LAYER_WIND",
    "LAYER_RESIDUAL",
    "LAYER_UAV",
    "LAYER_USER",
    "LAYER_USER0",
    "layer_codes",
    "layer_params",
    "residual_layer_names",
    "user_layer_names",
    "validate_layers",
    "GuidanceState",
    "ComposeResult",
    "GuidanceOutput",
    "GuidanceKernelState",
    "GuidanceKernelOut",
    "initial_state",
    "compose",
    "eq18_19",
    "SubsumptionGuidance",
    "compose_k",
    "guidance_step_k",
    "guidance_waypoint_k",
]

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

#: The paper's four layers (eq. 18), lowest priority first.
PAPER_LAYERS: tuple[str, ...] = ("waypoint", "collision", "ground", "wind")
#: The default: the paper's with UAV-UAV avoidance as a layer of its own above the
#: buildings (:func:`~uav_subsume_env.guidance.tasks.uav_task_k`, issue 13).
DEFAULT_LAYERS: tuple[str, ...] = ("waypoint", "collision", "uav", "ground", "wind")
#: Safety layers whose activity subsumes a lower residual's airspeed command.
SPEED_GATE_LAYERS: tuple[str, ...] = ("collision", "uav", "ground")

#: Layer codes of the compiled composer.
LAYER_WAYPOINT = 0
LAYER_COLLISION = 1
LAYER_GROUND = 2
LAYER_WIND = 3
LAYER_RESIDUAL = 4
LAYER_UAV = 5
#: First code reserved for registered (user) layers.
LAYER_USER0 = 16
#: The code of a registered layer (its slot: which one, in layer order).
LAYER_USER = LAYER_USER0
_TASK_CODES = {
    "waypoint": LAYER_WAYPOINT,
    "collision": LAYER_COLLISION,
    "ground": LAYER_GROUND,
    "wind": LAYER_WIND,
    "uav": LAYER_UAV,
}


def validate_layers(layers: Sequence[str]) -> tuple[str, ...]:
    """Check a layer list (lowest priority first) and return it as a tuple.

    Allowed names: ``waypoint``, ``collision``, ``uav``, ``ground``, ``wind``,
    residual slots ``residual`` or ``residual_<tag>``, and layers registered with
    :func:`~uav_subsume_env.guidance.register_layer`; each at most once.

    Raises:
        ValueError: unknown (or unregistered) or repeated name, or an empty list.
    """
    if isinstance(layers, str):
        raise ValueError(
            f"layers must be a sequence of names, got the string {layers!r}"
        )
    try:
        layers = tuple(layers)
    except TypeError:
        raise ValueError(
            f"layers must be a sequence of names, got {type(layers).__name__}"
        ) from None
    if not layers:
        raise ValueError("layers must not be empty")
    for name in layers:
        if not isinstance(name, str):
            raise ValueError(f"guidance layer names must be strings, got {name!r}")
        if name not in TASK_NAMES and not (
            RESIDUAL_NAME.fullmatch(name) or is_registered(name)
        ):
            raise ValueError(
                f"unknown guidance layer {name!r} (not built in, not a residual slot "
                f"and not registered); allowed: {', '.join(TASK_NAMES)}, 'residual' or "
                "'residual_<tag>', or a layer registered with "
                "uav_subsume_env.guidance.register_layer"
            )
    dup = sorted({x for x in layers if layers.count(x) > 1})
    if dup:
        raise ValueError(f"guidance layers repeated: {dup}")
    return layers


def residual_layer_names(layers: Sequence[str]) -> tuple[str, ...]:
    """The residual slots of a layer list, in order."""
    return tuple(x for x in layers if RESIDUAL_NAME.fullmatch(x))


def user_layer_names(layers: Sequence[str]) -> tuple[str, ...]:
    """The registered layers of a layer list, in order (their slots)."""
    return tuple(
        x for x in layers if x not in TASK_NAMES and not RESIDUAL_NAME.fullmatch(x)
    )


def _user_state_size(layers: tuple[str, ...]) -> tuple[int, int]:
    """(NU, S): the registered layers of the list and the largest ``state_size``."""
    names = user_layer_names(layers)
    return len(names), max([get_layer(x).state_size for x in names] + [0])


def layer_params(config: GuidanceConfig, layers: Sequence[str]) -> GuidanceParams:
    """The kernels' :class:`GuidanceParams` of a config for a layer list: the
    config's, with ``uav_layer`` True where the list holds ``"uav"``."""
    return config.params._replace(uav_layer="uav" in validate_layers(layers))


def layer_codes(layers: Sequence[str]) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """The compiled composer's form of a layer list (lowest priority first).

    Returns:
        ``(codes, slots)``, each (L,) int64: the layer code of each layer and its slot
        (the residual slot index, in layer order, for ``LAYER_RESIDUAL``; the
        registered layer's slot, in layer order, for ``LAYER_USER``; -1 else).
    """
    layers = validate_layers(layers)
    codes = np.empty(len(layers), np.int64)
    slots = np.full(len(layers), -1, np.int64)
    r = u = 0
    for k, name in enumerate(layers):
        if name in _TASK_CODES:
            codes[k] = _TASK_CODES[name]
        elif RESIDUAL_NAME.fullmatch(name):
            codes[k], slots[k] = LAYER_RESIDUAL, r
            r += 1
        else:
            codes[k], slots[k] = LAYER_USER, u
            u += 1
    return codes, slots


class GuidanceState(NamedTuple):
    """Everything guidance remembers between steps; first axis = aircraft.

    Attributes:
        waypoint: waypoint list, index and arrival.
        collision: collision latch (obstacle, sign).
        ground_active: (n,) bool, ground layer latched on.
        wind_filter: filter on q_hd, x (n, 4).
        residuals: one :class:`ResidualState` per residual slot, in layer order.
        q_prev: (n, 4) previous q_nd (sign continuity).
        w_filter: filter on w_nd_d, x (n, 3); its derivative is w_nd_d_dot.
        uav: the ``"uav"`` layer's agreed manoeuvre (None: off).
        user_state: (n, NU, S) the registered layers' memory (None: zeros).
        user_t: (n,) time since the (re)start [s] (None: zeros).
        user_hold: (n, NU) seconds each registered layer stays off after a threat
            detected above it (None: zeros).
    """

    waypoint: WaypointState
    collision: CollisionLatch
    ground_active: BoolArray
    wind_filter: FilterState
    residuals: tuple[ResidualState, ...]
    q_prev: FloatArray
    w_filter: FilterState
    uav: UavLatch | None = None
    user_state: FloatArray | None = None
    user_t: FloatArray | None = None
    user_hold: FloatArray | None = None


class GuidanceKernelState(NamedTuple):
    """:class:`GuidanceState` as the flat n-first arrays the kernels update in place.

    W waypoints, R residual slots. Attributes: waypoints_n (n, W, 3), R_sw (n, W),
    wp_count, wp_index (n,) int64, arrived (n,) bool; latch_id (n,) int64,
    latch_is_uav (n,) bool, latch_sign (n,), latch_climb (n,) bool; ground_active
    (n,) bool; wind_x, wind_x_dot (n, 4), wind_init (n,) bool; res_q_prev (n, R, 4),
    res_x, res_x_dot (n, R, 3), res_init (n, R) bool; q_prev (n, 4); w_x, w_x_dot
    (n, 3), w_init (n,) bool; uav_partner (n,) int64, uav_direction, uav_clear (n,)
    (the ``"uav"`` layer, :class:`~uav_subsume_env.guidance.tasks.UavLatch`);
    user_state (n, NU, S) the registered layers' memory, user_t (n,) time since the
    (re)start [s], user_hold (n, NU) their hold after a threat [s]; work, the
    scratch (:class:`GuidanceWork`).
    """

    waypoints_n: FloatArray
    R_sw: FloatArray
    wp_count: NDArray[np.int64]
    wp_index: NDArray[np.int64]
    arrived: BoolArray
    latch_id: NDArray[np.int64]
    latch_is_uav: BoolArray
    latch_sign: FloatArray
    latch_climb: BoolArray
    ground_active: BoolArray
    wind_x: FloatArray
    wind_x_dot: FloatArray
    wind_init: BoolArray
    res_q_prev: FloatArray
    res_x: FloatArray
    res_x_dot: FloatArray
    res_init: BoolArray
    q_prev: FloatArray
    w_x: FloatArray
    w_x_dot: FloatArray
    w_init: BoolArray
    uav_partner: NDArray[np.int64]
    uav_direction: FloatArray
    uav_clear: FloatArray
    user_state: FloatArray
    user_t: FloatArray
    user_hold: FloatArray
    work: GuidanceWork


class GuidanceKernelOut(NamedTuple):
    """What :func:`guidance_step_k` writes at row i; L layers. The fields of
    :class:`GuidanceOutput` (without ``layers``) plus the layers' own rotations.

    Attributes: q_nd (n, 4), w_nd_d, w_nd_d_dot (n, 3), Vd (n,), activity (n, L) bool,
    q_layers (n, L, 4), w_layers (n, L, 3), q_frames (n, L, 4), w_frames (n, L, 3),
    arrived (n,) bool, wp_index (n,) int64, p_wp_n (n, 3), collision_id (n,) int64,
    collision_is_uav (n,) bool, collision_sign (n,); residual_limited (n,) bool, the
    residuals clipped to ``residual_detect_angle`` this step (a safety layer above
    them detects a threat; kernel-side only, the speed cap reads it).
    """

    q_nd: FloatArray
    w_nd_d: FloatArray
    w_nd_d_dot: FloatArray
    Vd: FloatArray
    activity: BoolArray
    q_layers: FloatArray
    w_layers: FloatArray
    q_frames: FloatArray
    w_frames: FloatArray
    arrived: BoolArray
    wp_index: NDArray[np.int64]
    p_wp_n: FloatArray
    collision_id: NDArray[np.int64]
    collision_is_uav: BoolArray
    collision_sign: FloatArray
    residual_limited: BoolArray

    def output(self, layers: tuple[str, ...], copy: bool = False) -> GuidanceOutput:
        """The public :class:`GuidanceOutput` of these arrays (copies if ``copy``,
        for arrays that the next compiled call overwrites)."""
        f = (lambda a: a.copy()) if copy else (lambda a: a)
        return GuidanceOutput(
            layers=layers,
            **{k: f(getattr(self, k)) for k in GuidanceOutput._fields if k != "layers"},
        )

    @classmethod
    def empty(cls, n: int, L: int) -> GuidanceKernelOut:
        """Output arrays for n aircraft and L layers."""
        z = np.zeros
        return cls(
            q_nd=z((n, 4)), w_nd_d=z((n, 3)), w_nd_d_dot=z((n, 3)), Vd=z(n),
            activity=z((n, L), bool), q_layers=z((n, L, 4)), w_layers=z((n, L, 3)),
            q_frames=z((n, L, 4)), w_frames=z((n, L, 3)), arrived=z(n, bool),
            wp_index=z(n, np.int64), p_wp_n=z((n, 3)), collision_id=z(n, np.int64),
            collision_is_uav=z(n, bool), collision_sign=z(n),
            residual_limited=z(n, bool),
        )  # fmt: skip


class ComposeResult(NamedTuple):
    """Result of :func:`compose`; L = number of layers.

    Attributes:
        q_nd: (n, 4) composite, eq. 18.
        w_nd_d: (n, 3) composite rate, eq. 19 [rad/s].
        activity: (n, L) bool.
        q_layers: (n, L, 4) each layer's own quaternion (identity where inactive).
        w_layers: (n, L, 3) each layer's own rate, in its own frame.
        q_frames: (n, L, 4) running composite after each layer (q_ne, q_nc, q_nh, q_nd
            for the default order).
        w_frames: (n, L, 3) running composite rate, in the frame after each layer.
    """

    q_nd: FloatArray
    w_nd_d: FloatArray
    activity: BoolArray
    q_layers: FloatArray
    w_layers: FloatArray
    q_frames: FloatArray
    w_frames: FloatArray


class GuidanceOutput(NamedTuple):
    """What :class:`SubsumptionGuidance` gives the governor / autopilot.

    Attributes:
        q_nd: (n, 4) desired attitude, sign-continuous (eq. 18).
        w_nd_d: (n, 3) desired rate in d, eq. 19 [rad/s].
        w_nd_d_dot: (n, 3) its rate from the §6.8 filter, clipped [rad/s^2].
        Vd: (n,) desired airspeed [m/s].
        activity: (n, L) bool, column i = ``layers[i]``.
        arrived: (n,) bool, final waypoint reached.
        wp_index: (n,) int current waypoint.
        p_wp_n: (n, 3) current waypoint [m].
        collision_id: (n,) int latched obstacle id, -1 when none.
        collision_is_uav: (n,) bool.
        collision_sign: (n,) float s of the latched obstacle (0 when none).
        layers: the layer names.
        q_frames: (n, L, 4) running composite after each layer.
        w_frames: (n, L, 3) running composite rate after each layer [rad/s].
    """

    q_nd: FloatArray
    w_nd_d: FloatArray
    w_nd_d_dot: FloatArray
    Vd: FloatArray
    activity: BoolArray
    arrived: BoolArray
    wp_index: NDArray[np.int64]
    p_wp_n: FloatArray
    collision_id: NDArray[np.int64]
    collision_is_uav: BoolArray
    collision_sign: FloatArray
    layers: tuple[str, ...]
    q_frames: FloatArray
    w_frames: FloatArray

    def active(self, name: str) -> BoolArray:
        """(n,) activity of the layer ``name``."""
        return self.activity[:, self.layers.index(name)]


def make_waypoints(
    n: int,
    waypoints_n: ArrayLike | None,
    config: GuidanceConfig,
    R_sw: ArrayLike | None = None,
    count: ArrayLike | None = None,
) -> WaypointState:
    """Build a :class:`WaypointState` at index 0.

    Args:
        n: number of aircraft.
        waypoints_n: (W, 3) shared or (n, W, 3) per-aircraft list [m]; None: no waypoint
            (the waypoint layer is inactive).
        config: default radii ``R_sw`` (intermediate) and ``R_sw_final`` (last).
        R_sw: (W,) or (n, W) switch radii [m]; default from config.
        count: (n,) number of valid waypoints; default W.
    """
    if waypoints_n is None:
        wp = np.zeros((n, 1, 3))
        cnt = np.zeros(n, np.int64)
    else:
        wp = np.asarray(waypoints_n, np.float64)
        if wp.ndim == 2:
            wp = np.broadcast_to(wp, (n,) + wp.shape)
        if wp.ndim != 3 or wp.shape[0] != n or wp.shape[2] != 3 or wp.shape[1] < 1:
            raise ValueError(
                f"waypoints_n must have shape (W, 3) or ({n}, W, 3) with "
                f"W >= 1, got {np.shape(waypoints_n)}"
            )
        wp = wp.copy()
        W = wp.shape[1]
        cnt = (
            np.full(n, W, np.int64)
            if count is None
            else np.asarray(count, np.int64).reshape(n)
        )
        if np.any(cnt < 0) or np.any(cnt > W):
            raise ValueError(f"waypoint count must be in [0, {W}]")
    W = wp.shape[1]
    if R_sw is None:
        r = np.full((n, W), config.R_sw)
        r[np.arange(W)[None, :] == (cnt - 1)[:, None]] = config.R_sw_final
    else:
        r = np.broadcast_to(np.asarray(R_sw, np.float64), (n, W)).copy()
        if np.any(r <= 0):
            raise ValueError("R_sw must be > 0")
    return WaypointState(wp, r, cnt, np.zeros(n, np.int64), np.zeros(n, bool))


def initial_state(
    n: int,
    layers: Sequence[str] = DEFAULT_LAYERS,
    config: GuidanceConfig | None = None,
    waypoints: WaypointState | None = None,
) -> GuidanceState:
    """A fresh :class:`GuidanceState` for n aircraft (filters start on first use)."""
    config = GuidanceConfig() if config is None else config
    layers = validate_layers(layers)
    NU, S = _user_state_size(layers)
    wps = make_waypoints(n, None, config) if waypoints is None else waypoints
    return GuidanceState(
        waypoint=wps,
        collision=CollisionLatch.empty(n),
        ground_active=np.zeros(n, bool),
        wind_filter=FilterState.zeros((n,), 4),
        residuals=tuple(ResidualState.empty(n) for _ in residual_layer_names(layers)),
        q_prev=np.tile(IDENTITY, (n, 1)),
        w_filter=FilterState.zeros((n,), 3),
        uav=UavLatch.empty(n),
        user_state=np.zeros((n, NU, S)),
        user_t=np.zeros(n),
        user_hold=np.zeros((n, NU)),
    )


def _residual_arrays(
    residuals: ArrayLike | Mapping[str, ArrayLike] | None,
    names: tuple[str, ...],
    n: int,
) -> list[FloatArray]:
    if residuals is None:
        return [np.zeros((n, 3)) for _ in names]
    if isinstance(residuals, Mapping):
        unknown = set(residuals) - set(names)
        if unknown:
            raise ValueError(
                f"unknown residual layers {sorted(unknown)}; the layer list "
                f"has {list(names)}"
            )
        out = [
            np.asarray(residuals.get(k, np.zeros((n, 3))), np.float64) for k in names
        ]
    else:
        a = np.asarray(residuals, np.float64)
        if a.shape == (n, 3) and len(names) == 1:
            out = [a]
        elif a.shape == (n, len(names), 3):
            out = [a[:, i] for i in range(len(names))]
        else:
            raise ValueError(
                f"residuals must have shape ({n}, {len(names)}, 3)"
                + (f" or ({n}, 3)" if len(names) == 1 else "")
                + f" for residual layers {list(names)}, got {a.shape}"
            )
    for k, a in zip(names, out):
        if a.shape != (n, 3):
            raise ValueError(f"residual {k!r} must have shape ({n}, 3), got {a.shape}")
    return out


# --------------------------------------------------------------------------- kernels


@kernel_inline
def _append_k(q_na, w_na_a, active, q_l, w_l, R_l, q_new, w_new):
    """One more factor of eq. 18 and term of eq. 19; exact pass-through if inactive.

    q_{n,new} = q_{n,a} (x) q_{a,new};
    w_{n,new}^{new} = R_a^{new} w_{n,a}^a + w_{a,new}^{new}
    (the recursive form of eq. 19: R_e^d = R_c^d R_e^c, ...).
    """
    if not active:
        for k in range(4):
            q_new[k] = q_na[k]
        for k in range(3):
            w_new[k] = w_na_a[k]
        return
    quat_multiply_k(q_na, q_l, q_new)  # eq. 18
    quat_to_matrix_k(q_l, R_l)
    mat_t_vec_k(R_l, w_na_a, w_new)  # R_a^new w_na^a
    for k in range(3):
        w_new[k] = w_new[k] + w_l[k]  # eq. 19


@kernel_inline
def _warned_above_k(gp, codes, l, sens, i):
    """``residual_detect_limit`` and a safety layer ranked above layer l detects a
    threat (:func:`threat_detected_k`; the collision layer's UAVs count when there
    is no ``"uav"`` layer)."""
    if not gp.residual_detect_limit:
        return False
    col, uav, gnd = False, False, False
    for k in range(l + 1, codes.shape[0]):
        code = codes[k]
        col = col or code == LAYER_COLLISION
        uav = uav or code == LAYER_UAV
        gnd = gnd or code == LAYER_GROUND
    if not (col or uav or gnd):
        return False
    return threat_detected_k(gp, sens, i, col, uav or (col and not gp.uav_layer), gnd)


@kernel_inline
def _user_layer_k(gp, codes, l, ul, j, sens, i, e0, e1, dt, gs, q_na, w_na, q_l, w_l):
    """Registered layer slot j (layer l) of aircraft i (rows e0..e1 are its env):
    its :class:`~uav_subsume_env.guidance.layers.LayerView`, its function through the
    slot's function pointer, then the activity a clipped to [0, 1] (non-finite: 0)
    and the rotation and rate scaled to the fraction a (``exp(a log q)``, a w); a
    non-finite rotation or rate is inactive. A slot with ``ul.limited[j]`` is
    inactive from the moment a safety layer above it detects a threat until
    ``registered_hold`` seconds after the last detection (``gs.user_hold``).
    Returns the activity > 0."""
    work = gs.work
    nq = 0.0
    view = LayerView(
        gs.user_t[i], dt, i - e0, sens.p_n[i], sens.v_n[i], sens.Va[i],
        sens.wind_n[i], q_na, w_na, gs.waypoints_n[i, gs.wp_index[i]], gs.wp_index[i],
        sens.p_g_n[i], sens.p_o_n[i], sens.p_o_dot_n[i], sens.valid[i],
        sens.is_uav[i], sens.p_n[e0:e1], sens.v_n[e0:e1], gs.arrived[e0:e1],
    )  # fmt: skip
    a = call_layer_k(ul, j, view, ul.params[j], gs.user_state[i, j], q_l, w_l)
    ok = math.isfinite(a) and a > 0.0
    for k in range(4):
        ok = ok and math.isfinite(q_l[k])
    for k in range(3):
        ok = ok and math.isfinite(w_l[k])
    if ok:
        nq = math.sqrt(q_l[0] ** 2 + q_l[1] ** 2 + q_l[2] ** 2 + q_l[3] ** 2)
        ok = nq > 1e-9
    if not ok:
        _set_identity(q_l, w_l)
        return False
    if ul.limited[j]:  # off from a threat detected above until registered_hold after
        if _warned_above_k(gp, codes, l, sens, i):
            gs.user_hold[i, j] = gp.registered_hold
            _set_identity(q_l, w_l)
            return False
        if gs.user_hold[i, j] > 0.0:
            gs.user_hold[i, j] = gs.user_hold[i, j] - dt
            _set_identity(q_l, w_l)
            return False
    for k in range(4):
        q_l[k] = q_l[k] / nq
    if a < 1.0:  # the fraction a of the rotation and of the rate
        rv = work.v[i, 0]
        quat_to_rotvec_k(q_l, rv)
        for k in range(3):
            rv[k] = a * rv[k]
            w_l[k] = a * w_l[k]
        quat_from_rotvec_k(rv, q_l)
    return True


@kernel
def compose_k(gp, codes, slots, sens, i0, i1, U, dt, gs, residuals, ul, out):
    """Evaluate the layers of each aircraft i0 <= i < i1 in order and compose them
    (eqs. 18-19), one aircraft at a time.

    Args:
        gp: :class:`GuidanceParams`.
        codes, slots: (L,) int64 layer codes and slots (:func:`layer_codes`).
        sens: :class:`Sensors`.
        i0, i1: the aircraft (rows of every n-first array).
        U: aircraft per env: rows ``i0 + k U`` to ``i0 + (k + 1) U`` are one env (the
            UAVs a registered layer sees in its :class:`LayerView`).
        dt: step [s].
        gs: :class:`GuidanceKernelState` (waypoint index, latches, layer filters
            updated; q_prev and the rate filter untouched).
        residuals: (n, R, 3) the residual slots' rotation vectors [rad].
        ul: :class:`~uav_subsume_env.guidance.layers.UserLayers`, the registered
            layers (slot ``slots[l]`` for ``LAYER_USER``).
        out: :class:`GuidanceKernelOut`; writes q_nd, w_nd_d, activity,
            residual_limited, q_layers,
            w_layers, q_frames, w_frames at rows i.
    """
    for i in range(i0, i1):
        e0 = i0 + (i - i0) // U * U  # the first row of aircraft i's env
        residuals_i = residuals[i]
        work = gs.work
        q_n, w_n = work.q[i, 3], work.v[i, 8]
        _set_identity(q_n, w_n)  # start in n: q = identity, w = 0
        p_n, v_n = sens.p_n[i], sens.v_n[i]
        L = codes.shape[0]
        limited = _residual_warned_k(gp, codes, sens, i)  # from the first detection
        out.residual_limited[i] = limited
        res_angle = gp.residual_max_angle
        if limited:
            res_angle = min(res_angle, gp.residual_detect_angle)
        for l in range(L):
            if l == 0:
                q_na, w_na = q_n, w_n
            else:
                q_na, w_na = out.q_frames[i, l - 1], out.w_frames[i, l - 1]
            q_l, w_l = out.q_layers[i, l], out.w_layers[i, l]
            code = codes[l]
            if code == LAYER_WAYPOINT:
                waypoint_switch_k(
                    gs.waypoints_n,
                    gs.R_sw,
                    gs.wp_count,
                    gs.wp_index,
                    gs.arrived,
                    i,
                    p_n,
                )
                active = gs.wp_count[i] > 0
                if active:
                    p_wp_n = gs.waypoints_n[i, gs.wp_index[i]]
                    waypoint_task_k(gp, work, i, q_na, w_na, p_n, v_n, p_wp_n, q_l, w_l)
                else:
                    _set_identity(q_l, w_l)
            elif code == LAYER_COLLISION:
                active = collision_task_k(
                    gp,
                    sens,
                    i,
                    gs.latch_id,
                    gs.latch_is_uav,
                    gs.latch_sign,
                    gs.latch_climb,
                    work,
                    q_na,
                    w_na,
                    q_l,
                    w_l,
                )
            elif code == LAYER_UAV:
                active = uav_task_k(
                    gp, sens, i, dt, gs.uav_partner, gs.uav_direction, gs.uav_clear,
                    gs.latch_climb, work, q_na, w_na, q_l, w_l,
                )  # fmt: skip
            elif code == LAYER_GROUND:
                active = ground_task_k(
                    gp, sens, i, gs.ground_active, work, q_na, w_na, q_l, w_l
                )
            elif code == LAYER_WIND:
                active = wind_task_k(
                    gp,
                    sens,
                    i,
                    dt,
                    gs.wind_x,
                    gs.wind_x_dot,
                    gs.wind_init,
                    work,
                    q_na,
                    w_na,
                    q_l,
                    w_l,
                )
            elif code == LAYER_RESIDUAL:
                r = slots[l]
                active = residual_task_k(
                    gp,
                    i,
                    r,
                    dt,
                    gs.res_q_prev,
                    gs.res_x,
                    gs.res_x_dot,
                    gs.res_init,
                    work,
                    residuals_i[r],
                    res_angle,
                    q_l,
                    w_l,
                )
            elif code == LAYER_USER:
                active = _user_layer_k(
                    gp, codes, l, ul, slots[l], sens, i, e0, e0 + U, dt, gs, q_na, w_na,
                    q_l, w_l,
                )  # fmt: skip
            else:  # a code without a layer: inactive
                active = False
                _set_identity(q_l, w_l)
            out.activity[i, l] = active
            _append_k(
                q_na,
                w_na,
                active,
                q_l,
                w_l,
                work.R[i, 0],
                out.q_frames[i, l],
                out.w_frames[i, l],
            )
        for k in range(4):
            out.q_nd[i, k] = out.q_frames[i, L - 1, k]
        for k in range(3):
            out.w_nd_d[i, k] = out.w_frames[i, L - 1, k]
        gs.user_t[i] += dt


@kernel_inline
def _speed_gated(codes, activity_i):
    """A safety layer (collision, uav, ground) above the lowest residual slot is
    active."""
    below = False
    for l in range(codes.shape[0]):
        code = codes[l]
        if code == LAYER_RESIDUAL:
            below = True
        elif (
            below
            and activity_i[l]
            and (code == LAYER_COLLISION or code == LAYER_UAV or code == LAYER_GROUND)
        ):
            return True
    return False


@kernel_inline
def _residual_warned_k(gp, codes, sens, i):
    """``residual_detect_limit`` and a safety layer ranked above the lowest residual
    slot detects a threat (:func:`_warned_above_k` of that slot)."""
    for l in range(codes.shape[0]):
        if codes[l] == LAYER_RESIDUAL:
            return _warned_above_k(gp, codes, l, sens, i)
    return False


@kernel_inline
def _waypoint_out(gs, i, out):
    out.arrived[i] = gs.arrived[i]
    out.wp_index[i] = gs.wp_index[i]
    p_wp_n = gs.waypoints_n[i, gs.wp_index[i]]
    for k in range(3):
        out.p_wp_n[i, k] = p_wp_n[k]


@kernel
def guidance_step_k(
    gp, codes, slots, sens, i0, i1, U, dt, gs, residuals, ul, Vd_rows, out
):
    """One guidance step of each aircraft i0 <= i < i1: everything
    :class:`SubsumptionGuidance` does.

    :func:`compose_k`, then q_nd made sign-continuous with ``gs.q_prev`` (PHYSICS
    §1.2; not on the first step after a reset), w_nd_d through the §6.8 filter
    (``gs.w_x``) whose derivative, clipped to ``w_dot_max``, is w_nd_d_dot; the
    airspeed command ``Vd_rows[i]`` [m/s] capped at ``gp.Vd`` while a safety layer above
    the lowest residual slot is active or, with ``residual_detect_limit``, detects a
    threat (``speed_subsumption``); waypoint and latch
    outputs.

    Args: as :func:`compose_k`, plus ``Vd_rows`` (n,) the desired airspeeds [m/s].
    Writes every field of ``out`` at rows i.
    """
    compose_k(gp, codes, slots, sens, i0, i1, U, dt, gs, residuals, ul, out)
    coef = filter_coefficients_k(  # the same for every aircraft of the call
        gp.w_dot_filter_omega, dt, gp.filter_zeta, gp.filter_semi_implicit
    )
    for i in range(i0, i1):
        Vd_i = Vd_rows[i]
        q_nd = out.q_nd[i]
        init = gs.w_init[i]
        if not init:
            quat_make_continuous_k(q_nd, gs.q_prev[i], q_nd)  # PHYSICS §1.2
        w_x_dot = gs.w_x_dot[i]
        filter_step_k(gs.w_x[i], w_x_dot, init, out.w_nd_d[i], coef)  # §6.8
        gs.w_init[i] = False
        for k in range(3):
            out.w_nd_d_dot[i, k] = min(max(w_x_dot[k], -gp.w_dot_max), gp.w_dot_max)
        for k in range(4):
            gs.q_prev[i, k] = q_nd[k]
        Vd = Vd_i
        gated = _speed_gated(codes, out.activity[i]) or out.residual_limited[i]
        if gp.speed_subsumption and gated:
            Vd = min(Vd, gp.Vd)
        out.Vd[i] = Vd
        _waypoint_out(gs, i, out)
        out.collision_id[i] = gs.latch_id[i]
        out.collision_is_uav[i] = gs.latch_is_uav[i]
        out.collision_sign[i] = gs.latch_sign[i]


@kernel
def guidance_waypoint_k(gs, i0, i1, p_n_rows, out):
    """Waypoint switching only (action modes that bypass the guidance): switch
    aircraft i0 <= i < i1 at positions ``p_n_rows`` (n, 3) and write arrived,
    wp_index, p_wp_n."""
    for i in range(i0, i1):
        waypoint_switch_k(
            gs.waypoints_n, gs.R_sw, gs.wp_count, gs.wp_index, gs.arrived, i,
            p_n_rows[i],
        )  # fmt: skip
        _waypoint_out(gs, i, out)


@kernel
def _compose_loop(gp, codes, slots, sens, dt, gs, residuals, ul, out):
    n = sens.p_n.shape[0]  # one group: every aircraft sees all the others
    compose_k(gp, codes, slots, sens, 0, n, n, dt, gs, residuals, ul, out)


@kernel
def _guidance_loop(gp, codes, slots, sens, dt, gs, residuals, ul, Vd, out):
    n = sens.p_n.shape[0]  # one group: every aircraft sees all the others
    guidance_step_k(gp, codes, slots, sens, 0, n, n, dt, gs, residuals, ul, Vd, out)


# ------------------------------------------------------------------ batched wrappers


def _kernel_state(
    state: GuidanceState, n: int, user: tuple[int, int] = (0, 0)
) -> GuidanceKernelState:
    """Fresh kernel arrays (copies) of a :class:`GuidanceState`; ``user`` = (NU, S),
    the registered layers' state shape (zeros where ``state.user_state`` is None).

    Raises:
        ValueError: ``state.user_state`` of another shape than (n, NU, S)."""
    us = np.zeros((n,) + tuple(user))
    if state.user_state is not None:
        if np.shape(state.user_state) != us.shape:
            raise ValueError(
                f"state.user_state has shape {np.shape(state.user_state)}, the "
                f"registered layers need {us.shape} (use initial_state with the same "
                "layers)"
            )
        us = np.array(state.user_state, np.float64, order="C")
    wp = state.waypoint
    W = np.shape(wp.waypoints_n)[1]
    R = len(state.residuals)
    res = state.residuals
    uav = UavLatch.empty(n) if state.uav is None else state.uav

    def stack(get, shape, dtype=np.float64):
        if R == 0:
            return np.zeros((n, 0) + shape, dtype)
        return np.stack([_arr(get(r), (n,) + shape, dtype) for r in res], axis=1)

    return GuidanceKernelState(
        waypoints_n=_arr(wp.waypoints_n, (n, W, 3)),
        R_sw=_arr(wp.R_sw, (n, W)),
        wp_count=_arr(wp.count, (n,), np.int64),
        wp_index=_arr(wp.index, (n,), np.int64),
        arrived=_arr(wp.arrived, (n,), np.bool_),
        latch_id=_arr(state.collision.obstacle_id, (n,), np.int64),
        latch_is_uav=_arr(state.collision.is_uav, (n,), np.bool_),
        latch_sign=_arr(state.collision.sign, (n,)),
        latch_climb=_arr(
            False if state.collision.climb is None else state.collision.climb,
            (n,),
            np.bool_,
        ),
        ground_active=_arr(state.ground_active, (n,), np.bool_),
        wind_x=_arr(state.wind_filter.x, (n, 4)),
        wind_x_dot=_arr(state.wind_filter.x_dot, (n, 4)),
        wind_init=_arr(state.wind_filter.init, (n,), np.bool_),
        res_q_prev=stack(lambda s: s.q_prev, (4,)),
        res_x=stack(lambda s: s.filt.x, (3,)),
        res_x_dot=stack(lambda s: s.filt.x_dot, (3,)),
        res_init=stack(lambda s: s.filt.init, (), np.bool_),
        q_prev=_arr(state.q_prev, (n, 4)),
        w_x=_arr(state.w_filter.x, (n, 3)),
        w_x_dot=_arr(state.w_filter.x_dot, (n, 3)),
        w_init=_arr(state.w_filter.init, (n,), np.bool_),
        uav_partner=_arr(uav.partner, (n,), np.int64),
        uav_direction=_arr(uav.direction, (n,)),
        uav_clear=_arr(uav.clear_time, (n,)),
        user_state=us,
        user_t=_arr(0.0 if state.user_t is None else state.user_t, (n,)),
        user_hold=_arr(
            0.0 if state.user_hold is None else state.user_hold, (n, us.shape[1])
        ),
        work=GuidanceWork.empty(n),
    )


def _public_state(ks: GuidanceKernelState) -> GuidanceState:
    """A :class:`GuidanceState` (copies) of kernel arrays."""
    c = np.copy
    return GuidanceState(
        waypoint=WaypointState(
            c(ks.waypoints_n),
            c(ks.R_sw),
            c(ks.wp_count),
            c(ks.wp_index),
            c(ks.arrived),
        ),
        collision=CollisionLatch(
            c(ks.latch_id), c(ks.latch_is_uav), c(ks.latch_sign), c(ks.latch_climb)
        ),
        ground_active=c(ks.ground_active),
        wind_filter=FilterState(c(ks.wind_x), c(ks.wind_x_dot), c(ks.wind_init)),
        residuals=tuple(
            ResidualState(
                c(ks.res_q_prev[:, r]),
                FilterState(
                    c(ks.res_x[:, r]), c(ks.res_x_dot[:, r]), c(ks.res_init[:, r])
                ),
            )
            for r in range(ks.res_x.shape[1])
        ),
        q_prev=c(ks.q_prev),
        w_filter=FilterState(c(ks.w_x), c(ks.w_x_dot), c(ks.w_init)),
        uav=UavLatch(c(ks.uav_partner), c(ks.uav_direction), c(ks.uav_clear)),
        user_state=c(ks.user_state),
        user_t=c(ks.user_t),
        user_hold=c(ks.user_hold),
    )


def _residual_stack(
    residuals: ArrayLike | Mapping[str, ArrayLike] | None,
    names: tuple[str, ...],
    n: int,
) -> FloatArray:
    """(n, R, 3) residual rotation vectors; checked for shape and finiteness."""
    arrays = _residual_arrays(residuals, names, n)
    for a in arrays:
        if not np.all(np.isfinite(a)):
            raise ValueError("non-finite value in residual rotation vector")
    if not arrays:
        return np.zeros((n, 0, 3))
    return np.ascontiguousarray(np.stack(arrays, axis=1), np.float64)


def compose(
    layers: Sequence[str],
    inp: GuidanceInput,
    config: GuidanceConfig,
    state: GuidanceState,
    residuals: ArrayLike | Mapping[str, ArrayLike] | None = None,
) -> tuple[ComposeResult, GuidanceState]:
    """Evaluate the layers in order and compose them (eqs. 18-19). Pure function.

    Args:
        layers: names, lowest priority first (see :func:`validate_layers`).
        inp: sensor arrays for n aircraft.
        config: guidance config.
        state: state from the previous step (:func:`initial_state`).
        residuals: None (all zero), an (n, 3) array for a single residual slot, an
            (n, R, 3) array over the residual slots in layer order, or a dict
            ``{name: (n, 3)}``. Rotation vectors [rad], clipped to
            ``config.residual_max_angle``.

    Returns:
        The composite and the new state (``q_prev`` and ``w_filter`` untouched; those
        belong to :class:`SubsumptionGuidance`).
    """
    layers = validate_layers(layers)
    codes, slots = layer_codes(layers)
    sens = make_sensors(inp, config)
    n = sens.p_n.shape[0]
    res = _residual_stack(residuals, residual_layer_names(layers), n)
    ks = _kernel_state(state, n, _user_state_size(layers))
    out = GuidanceKernelOut.empty(n, len(layers))
    gp = layer_params(config, layers)
    ul = user_layers(user_layer_names(layers), config.layer_params_dict)
    _compose_loop(gp, codes, slots, sens, float(inp.dt), ks, res, ul, out)
    result = ComposeResult(
        q_nd=out.q_nd,
        w_nd_d=out.w_nd_d,
        activity=out.activity,
        q_layers=out.q_layers,
        w_layers=out.w_layers,
        q_frames=out.q_frames,
        w_frames=out.w_frames,
    )
    return result, _public_state(ks)


def eq18_19(
    q_ne: FloatArray,
    w_ne_e: FloatArray,
    q_ec: FloatArray,
    w_ec_c: FloatArray,
    q_ch: FloatArray,
    w_ch_h: FloatArray,
    q_hd: FloatArray,
    w_hd_d: FloatArray,
) -> tuple[FloatArray, FloatArray]:
    """Eqs. 18-19 exactly as printed, for the paper's four layers (reference/tests).

    Args:
        q_ne, q_ec, q_ch, q_hd: (n, 4) layer quaternions.
        w_ne_e, w_ec_c, w_ch_h, w_hd_d: (n, 3) layer rates, each in its own frame.

    Returns:
        ``(q_nd, w_nd_d)``.
    """
    q_nd = quat_multiply(quat_multiply(quat_multiply(q_ne, q_ec), q_ch), q_hd)  # eq. 18
    R_d_h = quat_to_matrix(q_hd)
    R_d_c = quat_to_matrix(q_ch) @ R_d_h
    R_d_e = quat_to_matrix(q_ec) @ R_d_c
    R_h_d, R_c_d, R_e_d = (np.swapaxes(R, -1, -2) for R in (R_d_h, R_d_c, R_d_e))
    w_nd_d = (
        mat_vec(R_e_d, w_ne_e)
        + mat_vec(R_c_d, w_ec_c)
        + mat_vec(R_h_d, w_ch_h)
        + w_hd_d
    )  # eq. 19
    return q_nd, w_nd_d


class SubsumptionGuidance:
    """Stateful subsumption guidance for n aircraft (PHYSICS §6).

    Holds waypoints and their indices, the collision latch and sign, the ground
    hysteresis, the wind and rate filters and the sign continuity of q_nd, as the
    n-first arrays of :attr:`kstate` (:class:`GuidanceKernelState`) that the compiled
    kernels update in place; :attr:`state` is a :class:`GuidanceState` copy of them
    (assigning one copies it in). For the compiled driver: :attr:`params`,
    :attr:`codes`, :attr:`slots`, :attr:`kstate` and :attr:`user` (the registered
    layers' :class:`~uav_subsume_env.guidance.layers.UserLayers`) are what
    :func:`guidance_step_k` takes.

    Args:
        config: guidance config.
        n: number of aircraft.
        layers: layer names, lowest priority first (default ``DEFAULT_LAYERS``: the
            paper's four with ``"uav"`` between collision and ground).
        waypoints_n: optional (W, 3) or (n, W, 3) waypoints (see :meth:`set_waypoints`).
    """

    def __init__(
        self,
        config: GuidanceConfig,
        n: int,
        layers: Sequence[str] = DEFAULT_LAYERS,
        waypoints_n: ArrayLike | None = None,
    ) -> None:
        if not isinstance(config, GuidanceConfig):
            raise ValueError("config must be a GuidanceConfig")
        self.config, self.n = config, int(n)
        self.layers = validate_layers(layers)
        self.residual_layers = residual_layer_names(self.layers)
        self.params = layer_params(config, self.layers)
        self.codes, self.slots = layer_codes(self.layers)
        self.user_layers = user_layer_names(self.layers)
        self.user = user_layers(self.user_layers, config.layer_params_dict)
        self._user_shape = _user_state_size(self.layers)
        self.kstate = _kernel_state(
            initial_state(self.n, self.layers, config), self.n, self._user_shape
        )
        if waypoints_n is not None:
            self.set_waypoints(waypoints_n)

    @property
    def state(self) -> GuidanceState:
        """A copy of the guidance state."""
        return _public_state(self.kstate)

    @state.setter
    def state(self, value: GuidanceState) -> None:
        if len(value.residuals) != len(self.residual_layers):
            raise ValueError(
                f"state has {len(value.residuals)} residual slots, the layers "
                f"{len(self.residual_layers)}"
            )
        self.kstate = _kernel_state(value, self.n, self._user_shape)

    def set_waypoints(
        self,
        waypoints_n: ArrayLike,
        R_sw: ArrayLike | None = None,
        count: ArrayLike | None = None,
        mask: ArrayLike | None = None,
    ) -> None:
        """Give aircraft (all, or where ``mask``) a new waypoint list, from index 0.

        Args:
            waypoints_n: (W, 3) or (n, W, 3) [m]; W must equal the current W when a
                mask is given.
            R_sw: (W,) or (n, W) switch radii [m]; default ``config.R_sw`` and
                ``config.R_sw_final`` for the last valid waypoint.
            count: (n,) valid waypoints per aircraft; default W.
            mask: (n,) bool; default all.
        """
        wps = make_waypoints(self.n, waypoints_n, self.config, R_sw, count)
        ks = self.kstate
        fields = {
            "waypoints_n": wps.waypoints_n,
            "R_sw": wps.R_sw,
            "wp_count": wps.count,
            "wp_index": wps.index,
            "arrived": wps.arrived,
        }
        if mask is not None:
            if ks.waypoints_n.shape != wps.waypoints_n.shape:
                raise ValueError("set_waypoints with a mask needs the same W as before")
            m = np.asarray(mask, bool)
            for k, v in fields.items():
                getattr(ks, k)[m] = v[m]
            return
        dtypes = {"wp_count": np.int64, "wp_index": np.int64, "arrived": np.bool_}
        self.kstate = ks._replace(
            **{
                k: np.array(v, dtypes.get(k, np.float64), order="C")
                for k, v in fields.items()
            }
        )

    def reset(self, mask: ArrayLike | None = None) -> None:
        """Reset aircraft (all, or where ``mask`` (n,) is True) to their first waypoint,
        with no latch, no hysteresis and fresh filters. Waypoint lists are kept."""
        m = np.ones(self.n, bool) if mask is None else np.asarray(mask, bool)
        ks = self.kstate
        ks.wp_index[m] = 0
        ks.arrived[m] = False
        ks.latch_id[m] = -1
        ks.latch_is_uav[m] = False
        ks.latch_sign[m] = 0.0
        ks.latch_climb[m] = False
        ks.ground_active[m] = False
        ks.uav_partner[m] = -1
        ks.uav_direction[m] = 0.0
        ks.uav_clear[m] = 0.0
        ks.user_state[m] = 0.0
        ks.user_t[m] = 0.0
        ks.user_hold[m] = 0.0
        for k in ("wind_x", "wind_x_dot", "res_x", "res_x_dot", "w_x", "w_x_dot"):
            getattr(ks, k)[m] = 0.0
        for k in ("wind_init", "res_init", "w_init"):
            getattr(ks, k)[m] = True
        ks.res_q_prev[m] = IDENTITY
        ks.q_prev[m] = IDENTITY

    def __call__(
        self,
        inp: GuidanceInput,
        residuals: ArrayLike | Mapping[str, ArrayLike] | None = None,
        Vd: ArrayLike | None = None,
    ) -> GuidanceOutput:
        """One guidance step (:func:`guidance_step_k` for every aircraft).

        Args:
            inp: sensor arrays, first axis n.
            residuals: rotation vectors for the residual slots (see :func:`compose`).
            Vd: optional (n,) or scalar desired airspeed [m/s]; default ``config.Vd``.
                With ``config.speed_subsumption`` it is capped at ``config.Vd``
                while a safety layer above the lowest residual slot is active (a
                residual's speed command is subsumed like its rotation).

        Returns:
            :class:`GuidanceOutput`.
        """
        self._check(inp)
        cfg = self.config
        sens = make_sensors(inp, cfg)
        res = _residual_stack(residuals, self.residual_layers, self.n)
        Vd_arr = _arr(cfg.Vd if Vd is None else Vd, (self.n,))
        out = GuidanceKernelOut.empty(self.n, len(self.layers))
        _guidance_loop(
            self.params,
            self.codes,
            self.slots,
            sens,
            float(inp.dt),
            self.kstate,
            res,
            self.user,
            Vd_arr,
            out,
        )
        return out.output(self.layers)

    def _check(self, inp: GuidanceInput) -> None:
        n = self.n
        for name in ("p_n", "v_n", "x_w_n"):
            a = np.shape(getattr(inp, name))
            if a != (n, 3):
                raise ValueError(
                    f"GuidanceInput.{name} has shape {a}, expected ({n}, 3)"
                )
        if np.shape(inp.Va) != (n,):
            raise ValueError(
                f"GuidanceInput.Va has shape {np.shape(inp.Va)}, expected ({n},)"
            )
        if not inp.dt > 0:
            raise ValueError(f"GuidanceInput.dt must be > 0, got {inp.dt}")
        if inp.p_o_n is not None:
            s = np.shape(inp.p_o_n)
            if len(s) != 3 or s[0] != n or s[2] != 3:
                raise ValueError(
                    f"GuidanceInput.p_o_n has shape {s}, expected ({n}, K, 3)"
                )
            K = s[1]
            for name in ("p_o_dot_n", "obstacle_id", "is_uav", "valid", "in_box"):
                a = getattr(inp, name)
                want = (n, K, 3) if name == "p_o_dot_n" else (n, K)
                if a is not None and np.shape(a) != want:
                    raise ValueError(
                        f"GuidanceInput.{name} has shape {np.shape(a)}, expected {want}"
                    )
