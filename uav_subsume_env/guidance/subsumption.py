"""Subsumption by composite rotations: eqs. 18-19 for any ordered list of layers.

Frames and names as in :mod:`uav_subsume_env.guidance.tasks` (``q_ab`` rotates b into a,
``w_ab_c`` rate of b relative to a in c). The layers are listed **lowest priority
first**; the default is the paper's ``("waypoint", "collision", "ground", "wind")``:

    q_nd   = q_ne (x) q_ec (x) q_ch (x) q_hd                                   (18)
    w_nd^d = R_e^d w_ne^e + R_c^d w_ec^c + R_h^d w_ch^h + w_hd^d               (19)

:func:`compose` evaluates the layers in order. Each task sees its input vectors rotated
into the frame left by the layers before it (c^e = R_n^e c^n, ...), which is what makes
a later (higher) layer win: its factor fixes the final direction whatever came before. A
layer that is inactive or completed contributes the identity and zero rate; it is
skipped exactly (``np.where``), so it changes no bit of the result. Residual slots,
``"residual"`` or ``"residual_<tag>"``, take one bounded rotation vector per aircraft
from outside, e.g. ``("waypoint", "residual", "collision", "ground", "wind")``: whatever
the residual does, ground and collision avoidance still win where they are active.

Wiring, once per physics substep (guidance imports only ``rotations``; the world is
queried by the caller and reaches guidance as arrays)::

    guidance = SubsumptionGuidance(config, n, layers=...)
    guidance.set_waypoints(waypoints_n)          # (n, W, 3); reset(mask) on env reset
    governor = ReferenceGovernor(config, n)
    ...
    inp = GuidanceInput(p_n, v_n, Va, x_w_n, dt, wind_n=..., vr_n=...,
                        p_o_n=..., p_o_dot_n=..., obstacle_id=..., is_uav=...,
                        valid=...,
                        p_g_n=..., p_g_dot_n=...)       # own state + world queries
    out = guidance(inp, residuals)                       # GuidanceOutput
    ref = governor(out, inp)                             # Reference (PHYSICS §5.6)
    delta = autopilot(x, wind_n, ref.q, ref.w, ref.w_dot, out.Vd, dt)

With ``config.paper_literal`` the governor hands q_nd, w_nd_d and the filtered
w_nd_d_dot straight through.
"""

from __future__ import annotations

import re
from collections.abc import Mapping, Sequence
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from uav_subsume_env.rotations import (
    IDENTITY,
    mat_vec,
    quat_make_continuous,
    quat_multiply,
    quat_to_matrix,
)

from .filters import FilterState, filter_step
from .tasks import (
    CollisionLatch,
    Frame,
    GuidanceConfig,
    GuidanceInput,
    LayerOutput,
    ResidualState,
    WaypointState,
    _cols,
    _mv_t,
    _q2m,
    _qmul,
    _stack,
    collision_task,
    ground_task,
    residual_task,
    waypoint_switch,
    waypoint_target,
    waypoint_task,
    wind_task,
)

__all__ = [
    "DEFAULT_LAYERS",
    "TASK_NAMES",
    "validate_layers",
    "GuidanceState",
    "ComposeResult",
    "GuidanceOutput",
    "initial_state",
    "compose",
    "eq18_19",
    "SubsumptionGuidance",
]

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

DEFAULT_LAYERS: tuple[str, ...] = ("waypoint", "collision", "ground", "wind")
TASK_NAMES: tuple[str, ...] = ("waypoint", "collision", "ground", "wind")
#: Safety layers whose activity subsumes a lower residual's airspeed command.
SPEED_GATE_LAYERS: tuple[str, ...] = ("collision", "ground")
_RESIDUAL = re.compile(r"residual(_[A-Za-z0-9_]+)?")


def validate_layers(layers: Sequence[str]) -> tuple[str, ...]:
    """Check a layer list (lowest priority first) and return it as a tuple.

    Allowed names: ``waypoint``, ``collision``, ``ground``, ``wind`` (each at most once)
    and residual slots ``residual`` or ``residual_<tag>`` (unique).

    Raises:
        ValueError: unknown or repeated name, or an empty list.
    """
    if isinstance(layers, str):
        raise ValueError(
            f"layers must be a sequence of names, got the string {layers!r}"
        )
    layers = tuple(layers)
    if not layers:
        raise ValueError("layers must not be empty")
    for name in layers:
        if name not in TASK_NAMES and not (
            isinstance(name, str) and _RESIDUAL.fullmatch(name)
        ):
            raise ValueError(
                f"unknown guidance layer {name!r}; allowed: {', '.join(TASK_NAMES)}, "
                "'residual' or 'residual_<tag>'"
            )
    dup = sorted({x for x in layers if layers.count(x) > 1})
    if dup:
        raise ValueError(f"guidance layers repeated: {dup}")
    return layers


def _residual_names(layers: tuple[str, ...]) -> tuple[str, ...]:
    return tuple(x for x in layers if x not in TASK_NAMES)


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
    """

    waypoint: WaypointState
    collision: CollisionLatch
    ground_active: BoolArray
    wind_filter: FilterState
    residuals: tuple[ResidualState, ...]
    q_prev: FloatArray
    w_filter: FilterState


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
    wps = make_waypoints(n, None, config) if waypoints is None else waypoints
    return GuidanceState(
        waypoint=wps,
        collision=CollisionLatch.empty(n),
        ground_active=np.zeros(n, bool),
        wind_filter=FilterState.zeros((n,), 4),
        residuals=tuple(ResidualState.empty(n) for _ in _residual_names(layers)),
        q_prev=np.tile(IDENTITY, (n, 1)),
        w_filter=FilterState.zeros((n,), 3),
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
    n = inp.p_n.shape[0]
    res_names = _residual_names(layers)
    res_in = dict(zip(res_names, _residual_arrays(residuals, res_names, n)))
    res_state = dict(zip(res_names, state.residuals))
    wps, latch = state.waypoint, state.collision
    ground_on, wind_filt = state.ground_active, state.wind_filter

    frame = Frame.ned(n)  # start in n: q = identity, w = 0
    L = len(layers)
    acts = np.empty((n, L), bool)
    qls, wls = np.empty((n, L, 4)), np.empty((n, L, 3))
    qfs, wfs = np.empty((n, L, 4)), np.empty((n, L, 3))
    for i, name in enumerate(layers):
        if name == "waypoint":
            wps = waypoint_switch(wps, inp.p_n)
            out = waypoint_task(
                frame,
                inp.p_n,
                inp.v_n,
                waypoint_target(wps),
                config,
                active=wps.count > 0,
            )
        elif name == "collision":
            out, latch = collision_task(frame, inp, latch, config)
        elif name == "ground":
            out = ground_task(frame, inp, ground_on, config)
            ground_on = out.active
        elif name == "wind":
            out, wind_filt = wind_task(frame, inp, wind_filt, config)
        else:
            out, res_state[name] = residual_task(
                res_in[name], res_state[name], inp.dt, config
            )
        frame = _append(frame, out)
        acts[:, i] = out.active
        qls[:, i] = out.q
        wls[:, i] = out.w
        qfs[:, i] = frame.q_na
        wfs[:, i] = frame.w_na_a

    result = ComposeResult(
        q_nd=frame.q_na,
        w_nd_d=frame.w_na_a,
        activity=acts,
        q_layers=qls,
        w_layers=wls,
        q_frames=qfs,
        w_frames=wfs,
    )
    new_state = state._replace(
        waypoint=wps,
        collision=latch,
        ground_active=ground_on,
        wind_filter=wind_filt,
        residuals=tuple(res_state[k] for k in res_names),
    )
    return result, new_state


def _append(frame: Frame, out: LayerOutput) -> Frame:
    """One more factor of eq. 18 and term of eq. 19; exact pass-through where inactive.

    q_{n,new} = q_{n,a} (x) q_{a,new};
    w_{n,new}^{new} = R_a^{new} w_{n,a}^a + w_{a,new}^{new}
    (the recursive form of eq. 19: R_e^d = R_c^d R_e^c, ...).
    """
    act = out.active
    if not act.any():  # the layer changes nothing (np.where would pick frame)
        return frame
    q_na, w_na = frame.q_na, frame.w_na_a
    qb = _cols(out.q)
    q = np.where(act[:, None], _stack(_qmul(_cols(q_na), qb)), q_na)  # eq. 18
    mv = _mv_t(_q2m(qb), _cols(w_na))  # R_a^new w_na^a
    ow = _cols(out.w)
    w_new = _stack((mv[0] + ow[0], mv[1] + ow[1], mv[2] + ow[2]))
    w = np.where(act[:, None], w_new, w_na)  # eq. 19
    return Frame(q, w)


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


def _select(mask: BoolArray, new: object, old: object) -> object:
    """Per-aircraft choice between two states with the same structure."""
    if isinstance(new, tuple):
        items = [_select(mask, a, b) for a, b in zip(new, old)]
        return type(new)(*items) if hasattr(new, "_fields") else tuple(items)
    new, old = np.asarray(new), np.asarray(old)
    m = mask.reshape(mask.shape + (1,) * (new.ndim - 1))
    return np.where(m, new, old)


class SubsumptionGuidance:
    """Stateful subsumption guidance for n aircraft (PHYSICS §6).

    Holds waypoints and their indices, the collision latch and sign, the ground
    hysteresis, the wind and rate filters and the sign continuity of q_nd.

    Args:
        config: guidance config.
        n: number of aircraft.
        layers: layer names, lowest priority first (default the paper's four).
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
        self.residual_layers = _residual_names(self.layers)
        # safety layers that outrank the lowest residual slot (speed subsumption)
        lay = self.layers
        lowest = min(
            (i for i, name in enumerate(lay) if name in self.residual_layers),
            default=len(lay),
        )
        self._speed_gate = np.array(
            [
                i
                for i, name in enumerate(lay)
                if name in SPEED_GATE_LAYERS and i > lowest
            ],
            np.int64,
        )
        self.state = initial_state(self.n, self.layers, config)
        if waypoints_n is not None:
            self.set_waypoints(waypoints_n)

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
        if mask is not None:
            old = self.state.waypoint
            if old.waypoints_n.shape != wps.waypoints_n.shape:
                raise ValueError("set_waypoints with a mask needs the same W as before")
            wps = _select(np.asarray(mask, bool), wps, old)
        self.state = self.state._replace(waypoint=wps)

    def reset(self, mask: ArrayLike | None = None) -> None:
        """Reset aircraft (all, or where ``mask`` (n,) is True) to their first waypoint,
        with no latch, no hysteresis and fresh filters. Waypoint lists are kept."""
        m = np.ones(self.n, bool) if mask is None else np.asarray(mask, bool)
        wps = self.state.waypoint._replace(
            index=np.zeros(self.n, np.int64), arrived=np.zeros(self.n, bool)
        )
        fresh = initial_state(self.n, self.layers, self.config, wps)
        self.state = _select(m, fresh, self.state)

    def __call__(
        self,
        inp: GuidanceInput,
        residuals: ArrayLike | Mapping[str, ArrayLike] | None = None,
        Vd: ArrayLike | None = None,
    ) -> GuidanceOutput:
        """One guidance step.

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
        res, st = compose(self.layers, inp, cfg, self.state, residuals)
        init = st.w_filter.init
        q_nd = np.where(
            init[:, None], res.q_nd, quat_make_continuous(res.q_nd, st.q_prev)
        )  # PHYSICS §1.2
        w_filt = filter_step(
            st.w_filter,
            res.w_nd_d,
            inp.dt,
            cfg.w_dot_filter_omega,
            cfg.filter_zeta,
            cfg.filter_method,
        )  # §6.8
        w_dot = np.clip(w_filt.x_dot, -cfg.w_dot_max, cfg.w_dot_max)
        self.state = st._replace(q_prev=q_nd, w_filter=w_filt)
        Vd_arr = np.broadcast_to(
            np.asarray(cfg.Vd if Vd is None else Vd, np.float64), (self.n,)
        ).copy()
        if Vd is not None and cfg.speed_subsumption and self._speed_gate.size:
            gated = res.activity[:, self._speed_gate].any(axis=1)
            Vd_arr = np.where(gated, np.minimum(Vd_arr, cfg.Vd), Vd_arr)
        wps = st.waypoint
        return GuidanceOutput(
            q_nd=q_nd,
            w_nd_d=res.w_nd_d,
            w_nd_d_dot=w_dot,
            Vd=Vd_arr,
            activity=res.activity,
            arrived=wps.arrived.copy(),
            wp_index=wps.index.copy(),
            p_wp_n=waypoint_target(wps),
            collision_id=st.collision.obstacle_id,
            collision_is_uav=st.collision.is_uav,
            collision_sign=st.collision.sign,
            layers=self.layers,
            q_frames=res.q_frames,
            w_frames=res.w_frames,
        )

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
