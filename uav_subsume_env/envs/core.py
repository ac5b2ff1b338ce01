"""The batched closed loop: E envs x U UAVs through one city (INTERNALS.md "core").

Flat aircraft axis n = E * U, env-major: aircraft ``k = e * U + u``. Nothing here knows
PettingZoo or Gymnasium. One :meth:`Simulator.substep` is, for all aircraft at once
(ARCHITECTURE.md "One env step, as data")::

    sensors   (cached from the end of the previous substep / reset, see below)
    guidance  q_nd, w_nd_d = compose(layers, sensors, residuals)      eqs. 18-19
    governor  q_nr, w_nr_r, w_nr_r_dot                                PHYSICS §5.6
    autopilot delta = [de, da, dr, dt]                                PHYSICS §5.2-5.5
    dynamics  x <- fixedwing.step(x, delta, wind_n, dt)               RK4, wind held
    events    world.collisions(p_prev, p, alive) on (E, U, 3)          swept, earliest
    wind      wind_n <- Wind.step(dt, h_agl, Va_smooth)               for the next one
    sensors   of the new state: air data, ground, building and UAV candidates

So the read-only views after a substep (``air``, ``agl``, ``obstacle``, ...) describe
the *new* state, and the next substep's guidance uses exactly those sensors (one world
query per substep). Dead aircraft (crashed or arrived) are frozen: their state is not
integrated, they see nothing and are removed from the others' obstacle lists and from
UAV collision tests.

Obstacle candidates given to guidance (``GuidanceInput.p_o_n (n, K', 3)``), in slots:

* ``detect_k`` buildings from ``UrbanMap.detect`` (separating-axis test of the
  wind-frame detection box against the footprint inflated by ``r_clear``, roof above
  altitude minus ``roof_margin``), closest first; ``in_box`` True;
* one slot for the currently latched building when it is not among those (so that the
  latch survives the obstacle leaving the box, PHYSICS §6.5): its closest wall point
  from ``UrbanMap.building_points``; ``in_box`` False (it keeps, never starts, a latch);
* ``uav_k`` other UAVs of the same env from ``UrbanMap.detect_uavs`` (3-D sphere-box
  test or centre distance below ``uav_proximity``), nearest first, the latched one
  always kept; ``in_box`` = that detection.

The turbulence model gets a low-passed airspeed (first order, ``wind_va_tau``), not the
raw one, so that its filter coefficients are rebuilt only when the airspeed really moves
(``DrydenConfig.recompute_tol``), not at every gust.

Randomness (ARCHITECTURE.md): env e's ``SeedSequence`` is spawned into U streams, one
per UAV, for turbulence; env e behaves bit for bit the same whatever E is and whatever
the other envs do (tested).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from uav_subsume_env.dynamics import fixedwing as fw
from uav_subsume_env.dynamics.airframe import AEROSONDE_50, Airframe
from uav_subsume_env.dynamics.autopilot import Autopilot, AutopilotGains
from uav_subsume_env.dynamics.wind import DRYDEN_SIMULINK, DrydenConfig, Wind
from uav_subsume_env.guidance.governor import Reference, ReferenceGovernor, _qrot
from uav_subsume_env.guidance.subsumption import (
    DEFAULT_LAYERS,
    GuidanceOutput,
    SubsumptionGuidance,
    validate_layers,
)
from uav_subsume_env.guidance.tasks import (
    GuidanceConfig,
    GuidanceInput,
    _cols,
    _stack,
    waypoint_switch,
    waypoint_target,
)
from uav_subsume_env.world.urban import (
    COLLISION_NONE,
    DetectionBox,
    UrbanMap,
)

__all__ = [
    "SimConfig",
    "Simulator",
    "Obstacle",
    "SubstepEvents",
    "SimProfile",
]

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]
IntArray = NDArray[np.int64]


@dataclass(frozen=True, slots=True)
class SimConfig:
    """Everything the closed loop needs besides the world (SI units).

    Attributes:
        airframe: airframe parameters (default Set B, ``AEROSONDE_50``).
        guidance: guidance thresholds, governor gains, ``paper_literal``.
        layers: guidance layers, lowest priority first; may contain ``"residual"`` /
            ``"residual_<tag>"`` slots.
        autopilot: autopilot gains.
        dryden: turbulence settings (``DRYDEN_OFF`` for the mean wind only).
        mean_wind_n: mean wind in NED [m/s].
        dt: physics / control substep [s].
        r_uav_collision: physical radius for UAV-UAV collisions [m] (centres closer
            than twice this collide).
        detect_k: building candidates per UAV from the detection box.
        uav_k: UAV candidates per UAV (nearest detected ones, same env).
        roof_margin: a building counts for detection only if its roof is above the
            aircraft's altitude minus this [m] (PHYSICS §6.4).
        wind_va_tau: time constant of the airspeed low-pass fed to the turbulence [s].
        uav_collisions: test UAV-UAV collisions (off: ground and buildings only).
    """

    airframe: Airframe = AEROSONDE_50
    guidance: GuidanceConfig = field(default_factory=GuidanceConfig)
    layers: tuple[str, ...] = DEFAULT_LAYERS
    autopilot: AutopilotGains = field(default_factory=AutopilotGains)
    dryden: DrydenConfig = DRYDEN_SIMULINK
    mean_wind_n: tuple[float, float, float] = (10.0, 0.0, 0.0)
    dt: float = 0.01
    r_uav_collision: float = 1.5
    detect_k: int = 4
    uav_k: int = 3
    roof_margin: float = 10.0
    wind_va_tau: float = 2.0
    uav_collisions: bool = True

    def __post_init__(self) -> None:
        if not isinstance(self.airframe, Airframe):
            raise ValueError("SimConfig.airframe must be an Airframe")
        if not isinstance(self.guidance, GuidanceConfig):
            raise ValueError("SimConfig.guidance must be a GuidanceConfig")
        if not isinstance(self.autopilot, AutopilotGains):
            raise ValueError("SimConfig.autopilot must be an AutopilotGains")
        if not isinstance(self.dryden, DrydenConfig):
            raise ValueError("SimConfig.dryden must be a DrydenConfig")
        object.__setattr__(self, "layers", validate_layers(self.layers))
        w = tuple(float(v) for v in np.asarray(self.mean_wind_n, float).reshape(-1))
        if len(w) != 3 or not all(math.isfinite(v) for v in w):
            raise ValueError(
                "SimConfig.mean_wind_n must be 3 finite numbers, "
                f"got {self.mean_wind_n!r}"
            )
        object.__setattr__(self, "mean_wind_n", w)
        for name in ("dt", "r_uav_collision", "wind_va_tau"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(
                    f"SimConfig.{name} must be a finite number > 0, got {v!r}"
                )
        if self.dt > 0.1:
            raise ValueError(f"SimConfig.dt = {self.dt} s is too large (<= 0.1 s)")
        for name in ("detect_k", "uav_k"):
            v = getattr(self, name)
            if not (isinstance(v, (int, np.integer)) and v >= 1):
                raise ValueError(f"SimConfig.{name} must be an integer >= 1, got {v!r}")
        if not (math.isfinite(self.roof_margin) and self.roof_margin >= 0):
            raise ValueError("SimConfig.roof_margin must be >= 0")

    @property
    def detection_box(self) -> DetectionBox:
        """The world's ``DetectionBox`` built from the guidance config."""
        g = self.guidance
        return DetectionBox(
            length=g.box_length,
            half_width=g.box_half_width,
            half_height=g.box_half_height,
            inflate=g.r_clear,
            roof_margin=self.roof_margin,
        )


class Obstacle(NamedTuple):
    """Closest valid obstacle candidate per aircraft (horizontal distance, Remark 2).

    Attributes:
        p_o_n: (n, 3) its closest point [m] (own position when none).
        distance: (n,) horizontal distance to it [m] (inf when none); for a UAV, to
            its protective sphere.
        id: (n,) building index or other UAV's index in the env, -1 when none.
        is_uav: (n,) bool.
        valid: (n,) bool, some candidate exists.
    """

    p_o_n: FloatArray
    distance: FloatArray
    id: IntArray
    is_uav: BoolArray
    valid: BoolArray


class SubstepEvents(NamedTuple):
    """What happened in the last substep (masks over the n aircraft).

    Attributes:
        crashed: (n,) bool, newly crashed (ground, building or UAV).
        arrived: (n,) bool, newly arrived at the final waypoint.
    """

    crashed: BoolArray
    arrived: BoolArray


class SimProfile:
    """Accumulated wall time per part of the substep (``Simulator(profile=True)``)."""

    PARTS = ("world", "guidance", "governor", "autopilot", "dynamics", "events", "wind")

    def __init__(self) -> None:
        self.seconds = dict.fromkeys(self.PARTS, 0.0)
        self.substeps = 0

    def table(self) -> str:
        """A small text table, per-substep microseconds and share."""
        tot = sum(self.seconds.values()) or 1.0
        n = max(self.substeps, 1)
        rows = [f"{'part':<10} {'us/substep':>11} {'share':>7}"]
        for k, v in self.seconds.items():
            rows.append(f"{k:<10} {1e6 * v / n:>11.1f} {100 * v / tot:>6.1f}%")
        rows.append(f"{'total':<10} {1e6 * tot / n:>11.1f}")
        return "\n".join(rows)


def _seed_sequence(s: Any) -> np.random.SeedSequence:
    if isinstance(s, np.random.SeedSequence):
        return s
    if isinstance(s, (int, np.integer)) and not isinstance(s, bool) and s >= 0:
        return np.random.SeedSequence(int(s))
    raise ValueError(f"seeds must be non-negative ints or SeedSequence, got {s!r}")


class Simulator:
    """E envs x U UAVs, one batched closed loop (see the module docstring).

    Args:
        world: the city (shared by all envs).
        n_envs: E.
        n_uavs: U per env.
        config: :class:`SimConfig` (default if None).
        profile: accumulate per-part wall times in ``self.profile`` (a little slower).

    Call :meth:`reset` (all envs) before :meth:`substep`.
    """

    def __init__(
        self,
        world: UrbanMap,
        n_envs: int,
        n_uavs: int,
        config: SimConfig | None = None,
        *,
        profile: bool = False,
    ) -> None:
        if not isinstance(world, UrbanMap):
            raise ValueError("world must be an UrbanMap")
        for name, v in (("n_envs", n_envs), ("n_uavs", n_uavs)):
            if not (isinstance(v, (int, np.integer)) and v >= 1):
                raise ValueError(f"{name} must be an integer >= 1, got {v!r}")
        self.world = world
        self.config = cfg = SimConfig() if config is None else config
        if not isinstance(cfg, SimConfig):
            raise ValueError("config must be a SimConfig")
        self.n_envs, self.n_uavs = E, U = int(n_envs), int(n_uavs)
        self.n = n = E * U
        self.dt = float(cfg.dt)
        self._box = cfg.detection_box
        self._k_uav = min(cfg.uav_k, U - 1)
        self._has_buildings = world.n_buildings > 0
        self.guidance = SubsumptionGuidance(cfg.guidance, n, cfg.layers)
        self.governor = ReferenceGovernor(cfg.guidance, n)
        self.autopilot = Autopilot(cfg.airframe, n, cfg.autopilot)
        self.wind: Wind | None = None
        try:
            self._dt_trim = float(fw.trim(cfg.airframe, cfg.guidance.Vd).delta[3])
        except ValueError:
            self._dt_trim = 0.5
        self.profile = SimProfile() if profile else None
        self._is_reset = False
        # state
        self._x = np.zeros((n, 13))
        self._x[:, 6] = 1.0
        self._steps = np.zeros(E, np.int64)
        self._alive = np.zeros(n, bool)
        self._arrived = np.zeros(n, bool)
        self._kind = np.zeros(n, np.int8)
        self._other = np.full(n, -1, np.int64)
        self._t_hit = np.full(n, np.nan)
        self._events = SubstepEvents(np.zeros(n, bool), np.zeros(n, bool))
        self._Va_s = np.full(n, cfg.guidance.Vd)
        self._wind_n = np.broadcast_to(np.asarray(cfg.mean_wind_n), (n, 3)).copy()
        self._delta = np.zeros((n, 4))
        self._guid_out: GuidanceOutput | None = None
        self._ref: Reference | None = None
        self._lazy: dict[str, Any] = {}

    # ------------------------------------------------------------------ properties
    @property
    def n_residual_slots(self) -> int:
        """Number of residual slots in the layer list (R of ``residuals (n, R, 3)``)."""
        return len(self.guidance.residual_layers)

    @property
    def residual_layers(self) -> tuple[str, ...]:
        """Names of the residual slots, in layer order."""
        return self.guidance.residual_layers

    @property
    def layers(self) -> tuple[str, ...]:
        """Guidance layer names, lowest priority first (columns of ``activity``)."""
        return self.guidance.layers

    @property
    def n_candidates(self) -> int:
        """K' = obstacle candidate slots per aircraft given to guidance."""
        return self.config.detect_k + 1 + self._k_uav

    def _ro(self, a: NDArray) -> NDArray:
        v = a.view()
        v.setflags(write=False)
        return v

    @property
    def x(self) -> FloatArray:
        """(n, 13) state ``[p_n, v_b, q_nb, w_nb_b]`` (read-only view)."""
        return self._ro(self._x)

    @property
    def t(self) -> FloatArray:
        """(E,) sim time of each env since its reset [s]."""
        return self._steps * self.dt

    @property
    def steps(self) -> IntArray:
        """(E,) substeps of each env since its reset."""
        return self._ro(self._steps)

    @property
    def alive(self) -> BoolArray:
        """(n,) bool, neither crashed nor arrived."""
        return self._ro(self._alive)

    @property
    def arrived(self) -> BoolArray:
        """(n,) bool, reached the final waypoint (then frozen)."""
        return self._ro(self._arrived)

    @property
    def crashed(self) -> BoolArray:
        """(n,) bool, collided (``collision_kind != COLLISION_NONE``)."""
        return self._kind != COLLISION_NONE

    @property
    def collision_kind(self) -> NDArray[np.int8]:
        """(n,) int8 ``world.COLLISION_*`` of the first collision (0: none)."""
        return self._ro(self._kind)

    @property
    def collision_other(self) -> IntArray:
        """(n,) building index, or the other UAV's index **within its env** (u), -1."""
        return self._ro(self._other)

    @property
    def collision_time(self) -> FloatArray:
        """(n,) env time of the collision [s] (NaN if none)."""
        return self._ro(self._t_hit)

    @property
    def events_this_substep(self) -> SubstepEvents:
        """Newly crashed / newly arrived masks of the last substep (or reset: none)."""
        return self._events

    @property
    def wind_n(self) -> FloatArray:
        """(n, 3) total wind (mean + gust) at the current state, NED [m/s]; it is the
        wind held over the next substep."""
        return self._ro(self._wind_n)

    @property
    def air(self) -> fw.AirData:
        """Air data of the current state in the current wind."""
        return self._sens["air"]

    @property
    def v_n(self) -> FloatArray:
        """(n, 3) ground velocity in NED [m/s]."""
        return self._sens["v_n"]

    @property
    def q_nw(self) -> FloatArray:
        """(n, 4) wind-frame attitude (rotates w into n)."""
        if "q_nw" not in self._lazy:
            self._lazy["q_nw"], _ = fw.wind_frame(self._x, self._wind_n)
        return self._lazy["q_nw"]

    @property
    def agl(self) -> FloatArray:
        """(n,) height above the ground directly below [m]."""
        return self._sens["agl"]

    @property
    def wall_clearance(self) -> FloatArray:
        """(n,) horizontal distance to the closest real wall of a building rising above
        the aircraft (PHYSICS §7.3) [m]; negative inside, inf if none."""
        if "wall" not in self._lazy:
            self._lazy["wall"] = self.world.wall_clearance(self._x[:, 0:3])
        return self._lazy["wall"]

    @property
    def uav_distance(self) -> FloatArray:
        """(n,) centre distance to the closest other live UAV of the same env [m]
        (inf if none or self dead)."""
        if "uavd" not in self._lazy:
            E, U = self.n_envs, self.n_uavs
            d = self.world.min_uav_distance(
                self._x[:, 0:3].reshape(E, U, 3), self._alive.reshape(E, U)
            )
            self._lazy["uavd"] = d.reshape(self.n)
        return self._lazy["uavd"]

    @property
    def obstacle(self) -> Obstacle:
        """Closest valid obstacle candidate of the current state (:class:`Obstacle`)."""
        if "obst" not in self._lazy:
            inp = self._sens["inp"]
            rel = inp.p_o_n - inp.p_n[:, None, :]
            d = np.hypot(rel[..., 0], rel[..., 1])
            d = np.where(inp.valid, d, np.inf)
            j = np.argmin(d, axis=1)
            r = np.arange(self.n)
            dj = d[r, j]
            ok = np.isfinite(dj)
            self._lazy["obst"] = Obstacle(
                np.where(ok[:, None], inp.p_o_n[r, j], inp.p_n),
                dj,
                np.where(ok, inp.obstacle_id[r, j], -1),
                np.where(ok, inp.is_uav[r, j], False),
                ok,
            )
        return self._lazy["obst"]

    @property
    def sensors(self) -> GuidanceInput:
        """The sensor arrays of the current state, as given to the next guidance step
        (obstacle candidates ``(n, K', ...)``, see :attr:`n_candidates`)."""
        return self._sens["inp"]

    @property
    def guidance_out(self) -> GuidanceOutput | None:
        """Guidance output of the last substep (None before it, or in the ``q_cmd`` /
        ``surfaces`` paths)."""
        return self._guid_out

    @property
    def reference(self) -> Reference | None:
        """Governor output of the last substep (None before it / when bypassed)."""
        return self._ref

    @property
    def delta(self) -> FloatArray:
        """(n, 4) controls applied in the last substep."""
        return self._ro(self._delta)

    @property
    def wp_index(self) -> IntArray:
        """(n,) current waypoint index."""
        return self.guidance.state.waypoint.index.copy()

    @property
    def p_wp_n(self) -> FloatArray:
        """(n, 3) current waypoint [m]."""
        return waypoint_target(self.guidance.state.waypoint)

    # ------------------------------------------------------------------ reset
    def reset(
        self,
        x0: ArrayLike,
        waypoints_n: ArrayLike,
        seeds: Sequence[Any],
        env_mask: ArrayLike | None = None,
        *,
        R_sw: ArrayLike | None = None,
        count: ArrayLike | None = None,
        uav_mask: ArrayLike | None = None,
    ) -> None:
        """Start (some) envs, or some UAVs of them.

        Args:
            x0: (E, U, 13) start states (rows of envs not in ``env_mask`` are ignored).
            waypoints_n: (W, 3) shared, or (E, U, W, 3) [m]. With a mask, W must stay
                the same as before.
            seeds: E seeds (ints >= 0 or ``SeedSequence``), or one per True entry of
                ``env_mask``. Env e's seed is spawned into U per-UAV turbulence streams
                (a ``SeedSequence`` object is spawned from, so it advances).
            env_mask: (E,) bool, envs to reset; None = all. The first reset must be
                of all envs. Envs not reset are untouched, bit for bit.
            R_sw: optional (W,) or (E, U, W) switch radii [m]; default the guidance
                config's ``R_sw`` and ``R_sw_final`` (last waypoint = arrival).
            count: optional (E, U) number of valid waypoints (padding beyond).
            uav_mask: optional (E, U) bool: restart only these UAVs of the envs in
                ``env_mask`` (respawn); the other UAVs fly on untouched and the envs'
                step counters keep running. Each reset env's seed is spawned into U
                streams as usual and the masked UAVs take theirs.
        """
        cfg, E, U, n = self.config, self.n_envs, self.n_uavs, self.n
        emask = (
            np.ones(E, bool) if env_mask is None else np.asarray(env_mask, bool)
        ).reshape(-1)
        if emask.shape != (E,):
            raise ValueError(
                f"env_mask must have shape ({E},), got {np.shape(env_mask)}"
            )
        if not self._is_reset and not emask.all():
            raise ValueError("the first reset must include every env")
        envs = np.flatnonzero(emask)
        x0 = np.asarray(x0, np.float64)
        if x0.shape == (n, 13):
            x0 = x0.reshape(E, U, 13)
        if x0.shape != (E, U, 13):
            raise ValueError(f"x0 must have shape ({E}, {U}, 13), got {x0.shape}")
        if not np.all(np.isfinite(x0[envs])):
            raise ValueError("x0 has non-finite values")
        seeds = list(seeds) if not isinstance(seeds, (int, np.integer)) else [seeds]
        if len(seeds) == E:
            seeds = [seeds[e] for e in envs]
        elif len(seeds) != len(envs):
            raise ValueError(
                f"seeds must have {E} entries (or one per reset env, {len(envs)})"
            )
        amask = np.repeat(emask, U)  # aircraft mask
        if uav_mask is not None:
            if not self._is_reset:
                raise ValueError("the first reset must include every UAV (no uav_mask)")
            um = np.asarray(uav_mask)
            if um.shape != (E, U) or um.dtype != bool:
                raise ValueError(
                    f"uav_mask must be a bool array of shape ({E}, {U}), got "
                    f"{um.dtype} {um.shape}"
                )
            if not um[envs].any(axis=1).all():
                raise ValueError("uav_mask selects no UAV of some env in env_mask")
            amask &= um.reshape(n)
        wp = np.asarray(waypoints_n, np.float64)
        if wp.ndim == 4:
            if wp.shape[:2] != (E, U):
                raise ValueError(f"waypoints_n must be (W, 3) or ({E}, {U}, W, 3)")
            wp = wp.reshape(n, *wp.shape[2:])
        if R_sw is not None:
            R_sw = np.asarray(R_sw, np.float64)
            if R_sw.ndim == 3:
                R_sw = R_sw.reshape(n, -1)
        if count is not None:
            count = np.asarray(count, np.int64).reshape(n)

        # state
        x0f = x0.reshape(n, 13)
        q = x0f[:, 6:10]
        x0f = x0f.copy()
        x0f[:, 6:10] = q / np.linalg.norm(q, axis=1, keepdims=True)
        self._x = np.where(amask[:, None], x0f, self._x)
        if uav_mask is None:
            self._steps[envs] = 0
        self._alive[amask] = True
        self._arrived[amask] = False
        self._kind[amask] = COLLISION_NONE
        self._other[amask] = -1
        self._t_hit[amask] = np.nan
        self._delta[amask] = 0.0
        self._delta[amask, 3] = self._dt_trim
        self._events = SubstepEvents(np.zeros(n, bool), np.zeros(n, bool))

        # controllers
        mask_arg = None if amask.all() else amask
        if mask_arg is None:  # nothing of the last episode's guidance stays visible
            self._guid_out = self._ref = None
        self.guidance.set_waypoints(wp, R_sw=R_sw, count=count, mask=mask_arg)
        self.guidance.reset(mask_arg)
        self.governor.reset(mask_arg)
        self.autopilot.reset(mask_arg, delta_t=self._dt_trim)

        # wind: one stream per UAV from the env's seed sequence
        rngs = []
        for e, s in zip(envs, seeds):
            rngs += [
                np.random.default_rng(c)
                for u, c in enumerate(_seed_sequence(s).spawn(U))
                if amask[e * U + u]
            ]
        # airspeed for the stationary start and the low-pass: in the mean wind
        mean = np.asarray(cfg.mean_wind_n)
        Va0 = fw.air_data(self._x, mean).Va
        h0 = self.world.height_above_ground(self._x[:, 0:3])
        self._Va_s = np.where(amask, Va0, self._Va_s)
        turb = cfg.dryden.turbulence
        if self.wind is None:
            self.wind = Wind(n, mean, cfg.dryden, rngs if turb else None)
            w = self.wind.reset(h=np.maximum(h0, 0.0), Va=self._Va_s)
        else:
            w = self.wind.reset(
                h=np.maximum(h0, 0.0),
                Va=self._Va_s,
                mask=amask,
                rngs=rngs if turb else None,
            )
        self._wind_n = np.where(amask[:, None], w, self._wind_n)
        self._is_reset = True
        self._sense()

    # ------------------------------------------------------------------ sensing
    def _sense(self) -> None:
        """Sensors of the current state: air data, ground, obstacle candidates."""
        cfg, gc = self.config, self.config.guidance
        E, U, n = self.n_envs, self.n_uavs, self.n
        x, wind_n, alive = self._x, self._wind_n, self._alive
        p_n = x[:, 0:3]
        v_n = _stack(_qrot(_cols(x[:, 6:10]), _cols(x[:, 3:6])))  # quat_rotate
        air = fw.air_data(x, wind_n)
        vr_n = v_n - wind_n
        x_w_n = vr_n / np.maximum(air.Va, 1e-9)[:, None]
        gnd = self.world.ground(p_n, v_n)

        K = cfg.detect_k
        Kp = self.n_candidates
        p_o = np.empty((n, Kp, 3))
        p_o_dot = np.zeros((n, Kp, 3))
        ids = np.full((n, Kp), -1, np.int64)
        is_uav = np.zeros((n, Kp), bool)
        valid = np.zeros((n, Kp), bool)
        p_o[:] = p_n[:, None, :]
        latch = self.guidance.state.collision
        if self._has_buildings:
            det = self.world.detect(p_n, x_w_n, self._box, v_n, k=K)
            p_o[:, :K] = det.p_o_n
            p_o_dot[:, :K] = det.p_o_dot_n
            ids[:, :K] = det.index
            valid[:, :K] = det.valid & alive[:, None]
            # the latched building, kept visible after it leaves the box
            lb = latch.obstacle_id
            need = alive & (lb >= 0) & ~latch.is_uav
            if need.any():
                need &= ~np.any(det.index == lb[:, None], axis=1)
            rows = np.flatnonzero(need)
            if rows.size:
                pp, pd, _ = self.world.building_points(p_n[rows], lb[rows], v_n[rows])
                p_o[rows, K] = pp
                p_o_dot[rows, K] = pd
                ids[rows, K] = lb[rows]
                valid[rows, K] = True
        if self._k_uav:
            ku, s0 = self._k_uav, K + 1
            det_u = self.world.detect_uavs(
                p_n.reshape(E, U, 3),
                v_n.reshape(E, U, 3),
                x_w_n.reshape(E, U, 3),
                alive=alive.reshape(E, U),
                box=self._box,
                r_uav=gc.r_uav,
                proximity=(
                    gc.uav_sense_range
                    if gc.uav_activation == "cpa"
                    else gc.uav_proximity
                ),
            )
            uv = det_u.valid.reshape(n, U)
            key = np.where(uv, det_u.centre_distance.reshape(n, U), np.inf)
            lat_u = latch.is_uav & (latch.obstacle_id >= 0)
            is_lat = (np.arange(U)[None, :] == latch.obstacle_id[:, None]) & lat_u[
                :, None
            ]
            key = np.where(is_lat & uv, -1.0, key)
            sel = np.argsort(key, axis=1, kind="stable")[:, :ku]  # (n, ku)
            ok = np.take_along_axis(np.isfinite(key), sel, axis=1)
            r = np.arange(n)[:, None]
            po = det_u.p_o_n.reshape(n, U, 3)[r, sel]
            pod = det_u.p_o_dot_n.reshape(n, U, 3)[r, sel]
            p_o[:, s0:] = np.where(ok[..., None], po, p_n[:, None, :])
            p_o_dot[:, s0:] = np.where(ok[..., None], pod, 0.0)
            ids[:, s0:] = np.where(ok, sel, -1)
            is_uav[:, s0:] = True
            valid[:, s0:] = ok
        # in the box: the detected slots, not the latched building's extra slot
        in_box = valid.copy()
        if self._has_buildings:
            in_box[:, K] = False
        inp = GuidanceInput(
            p_n=p_n,
            v_n=v_n,
            Va=air.Va,
            x_w_n=x_w_n,
            dt=self.dt,
            wind_n=wind_n,
            vr_n=vr_n,
            p_o_n=p_o,
            p_o_dot_n=p_o_dot,
            obstacle_id=ids,
            is_uav=is_uav,
            valid=valid,
            in_box=in_box,
            p_g_n=gnd.p_g_n,
            p_g_dot_n=gnd.p_g_dot_n,
        )
        self._sens = {"inp": inp, "air": air, "v_n": v_n, "agl": gnd.h_agl}
        self._lazy = {}

    # ------------------------------------------------------------------ substep
    def substep(
        self,
        residuals: ArrayLike | None = None,
        q_cmd: Any = None,
        Vd: ArrayLike | None = None,
        surfaces: ArrayLike | None = None,
        shadow: bool = False,
    ) -> None:
        """Advance every env by one physics substep ``config.dt``.

        Exactly one control path (at most one of ``residuals``, ``q_cmd``,
        ``surfaces``):

        * ``residuals`` (n, R, 3) (or (n, 3) with one slot) rotation vectors [rad] for
          the residual slots, or None / zeros: the subsumption baseline, governor and
          autopilot;
        * ``q_cmd``: ``(q (n, 4), w (n, 3), w_dot (n, 3))`` or an object with ``q``,
          ``w``, ``w_dot`` (e.g. a governor :class:`Reference`): the desired attitude
          given to the autopilot directly (guidance and governor bypassed);
        * ``surfaces`` (n, 4) ``[de, da, dr, dt]``: applied directly (clipped to
          ``+-delta_max`` and [0, 1]; autopilot bypassed).

        ``Vd`` (n,) or scalar: desired airspeed [m/s] (default ``guidance.Vd``).
        Waypoint switching and arrival are tracked in every path. Dead aircraft are
        frozen. ``shadow``: with ``q_cmd`` or ``surfaces``, still run the baseline
        guidance and governor (which also switch waypoints and keep the collision
        latch), so that ``guidance_out`` and ``reference`` describe what the baseline
        would do; otherwise they are None on those paths.
        """
        if not self._is_reset:
            raise RuntimeError("Simulator.substep called before reset")
        if sum(a is not None for a in (residuals, q_cmd, surfaces)) > 1:
            raise ValueError("give at most one of residuals, q_cmd, surfaces")
        prof = self.profile
        tic = _Timer(prof)
        cfg, n, dt = self.config, self.n, self.dt
        inp: GuidanceInput = self._sens["inp"]
        x0 = self._x
        Vd_arr = None if Vd is None else self._as_n(Vd, "Vd")
        tic("world")

        # guidance -> governor -> autopilot
        baseline = surfaces is None and q_cmd is None
        if baseline or shadow:
            # the shadow describes the baseline: no residuals, its own speed
            out = self.guidance(
                inp, residuals if baseline else None, Vd_arr if baseline else None
            )
            tic("guidance")
            ref = self.governor(out, inp)
            tic("governor")
            new_arr = out.arrived & self._alive
            self._guid_out, self._ref = out, ref
        else:
            st = self.guidance.state
            wps = waypoint_switch(st.waypoint, inp.p_n)
            self.guidance.state = st._replace(waypoint=wps)
            new_arr = wps.arrived & self._alive
            self._guid_out = self._ref = None
            tic("guidance")
        if baseline:
            delta = self.autopilot(
                x0, self._wind_n, ref.q_nr, ref.w_nr_r, ref.w_nr_r_dot, out.Vd, dt
            )
            tic("autopilot")
        else:
            if surfaces is not None:
                d = np.asarray(surfaces, np.float64)
                if d.shape != (n, 4) or not np.all(np.isfinite(d)):
                    raise ValueError(f"surfaces must be finite with shape ({n}, 4)")
                dm = cfg.airframe.delta_max
                delta = np.concatenate(
                    (np.clip(d[:, :3], -dm, dm), np.clip(d[:, 3:], 0.0, 1.0)), axis=1
                )
            else:
                if hasattr(q_cmd, "w_dot"):
                    qc, wc, wdc = q_cmd.q, q_cmd.w, q_cmd.w_dot
                else:
                    qc, wc, wdc = q_cmd
                qc = np.asarray(qc, np.float64)
                qc = qc / np.linalg.norm(qc, axis=-1, keepdims=True)
                Vq = cfg.guidance.Vd if Vd_arr is None else Vd_arr
                delta = self.autopilot(x0, self._wind_n, qc, wc, wdc, Vq, dt)
            tic("autopilot")

        # dynamics; dead and newly arrived aircraft are frozen
        live = self._alive & ~new_arr
        x1 = fw.step(cfg.airframe, x0, delta, self._wind_n, dt)
        x1 = np.where(live[:, None], x1, x0)
        tic("dynamics")

        # events
        E, U = self.n_envs, self.n_uavs
        col = self.world.collisions(
            x0[:, 0:3].reshape(E, U, 3),
            x1[:, 0:3].reshape(E, U, 3),
            live.reshape(E, U),
            cfg.r_uav_collision,
            uavs=cfg.uav_collisions and U > 1,
        )
        kind = col.kind.reshape(n)
        crashed = (kind != COLLISION_NONE) & live
        if crashed.any():
            self._kind = np.where(crashed, kind, self._kind).astype(np.int8)
            self._other = np.where(crashed, col.other.reshape(n), self._other)
            t_env = np.repeat(self._steps * dt, U)
            self._t_hit = np.where(crashed, t_env + col.t.reshape(n) * dt, self._t_hit)
            x1 = x1.copy() if x1 is x0 else x1
            x1[crashed, 0:3] = col.p_hit_n.reshape(n, 3)[crashed]
        self._alive = live & ~crashed
        self._arrived = self._arrived | new_arr
        self._events = SubstepEvents(crashed, new_arr)
        self._delta = np.where(self._alive[:, None] | crashed[:, None], delta, 0.0)
        self._x = x1
        self._steps += 1
        tic("events")

        # wind for the next substep, with a low-passed airspeed
        a = dt / (cfg.wind_va_tau + dt)
        self._Va_s = self._Va_s + a * (inp.Va - self._Va_s)
        h = self.world.height_above_ground(x1[:, 0:3])
        self._wind_n = self.wind.step(dt, np.maximum(h, 0.0), self._Va_s)
        tic("wind")
        self._sense()
        tic("world")
        if prof is not None:
            prof.substeps += 1

    def run(self, steps: int, **controls: Any) -> None:
        """``steps`` substeps with the same controls (tests, benchmarks)."""
        for _ in range(int(steps)):
            self.substep(**controls)

    def _as_n(self, v: ArrayLike, name: str) -> FloatArray:
        a = np.asarray(v, np.float64)
        try:
            a = np.broadcast_to(a, (self.n,)).copy()
        except ValueError:
            raise ValueError(f"{name} must be scalar or ({self.n},)") from None
        if not np.all(np.isfinite(a)):
            raise ValueError(f"{name} has non-finite values")
        return a


class _Timer:
    """Adds wall time since the previous call to ``profile.seconds[part]``."""

    __slots__ = ("prof", "t")

    def __init__(self, prof: SimProfile | None) -> None:
        self.prof = prof
        if prof is not None:
            import time

            self.t = time.perf_counter()

    def __call__(self, part: str) -> None:
        if self.prof is None:
            return
        import time

        now = time.perf_counter()
        self.prof.seconds[part] += now - self.t
        self.t = now
