"""Scenarios: frozen env configs (map, starts, waypoints, wind, clearances, rewards,
time limit, start jitter, action/observation options) and a registry of named ones.

Positions are NED metres (ground at D = 0, altitude ``h = -p_D``), angles in radians,
times in seconds. A scenario is plain data: the env builds its world, starts and
waypoints from it at construction (:meth:`Scenario.build_world`,
:meth:`Scenario.start_states`), so that an env is constructible from plain keyword
arguments, picklable, and reproducible.

Built-ins (``list_scenarios()``):

=============  =================================================================
name           what
=============  =================================================================
``paper``      PHYSICS.md §7.2 exactly: 14 buildings, 7 UAVs, WP1 on the ground east of
               the city then WP2 at 1000 m, mean wind [10 0 0] + Dryden, 40 m AGL, 5 m
               obstacle clearance, V_d = 50 m/s, T_end = 200 s, no start jitter.
``paper_single``  the paper map with UAV 3 only (middle start), no other traffic.
``city``       seeded procedural city (``layout_kwargs["rng"]``), ``n_uavs`` (default 8,
               up to 50) starting in a lattice west of it and crossing to the east.
``city_single``   the procedural city with one UAV.
``trap``       the Remark 3 pocket (one UAV flying into a U of buildings).
``geojson``    the bundled example GeoJSON city, 4 UAVs crossing it.
``manhattan``  1,239 real buildings of Manhattan's Upper East Side (OpenStreetMap,
               ODbL), ``n_uavs`` (default 8) crossing it west to east at 100 / 130 m.
=============  =================================================================

Register your own with :func:`register_scenario` (a :class:`Scenario` or a factory) and
build it with ``uav_subsume_env.parallel_env(scenario=name)``; build one from any
GeoJSON file with :func:`geojson_scenario`.
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

__all__ = [
    "episode_streams",
    "ACTION_MODES",
    "LAYOUTS",
    "RewardConfig",
    "Scenario",
    "SCENARIOS",
    "geojson_scenario",
    "get_scenario",
    "list_scenarios",
    "make_scenario",
    "register_layout",
    "register_scenario",
]

FloatArray = NDArray[np.float64]

ACTION_MODES: tuple[str, ...] = ("residual", "guidance", "surfaces")
_OBS_DTYPES = ("float32", "float64")


# ------------------------------------------------------------------------- layouts


def _paper_layout(**kw: Any):
    from uav_subsume_env.world import paper_layout

    return paper_layout(**kw)


def _procedural(**kw: Any):
    from uav_subsume_env.world import procedural_city

    return procedural_city(**kw)


def _trap(**kw: Any):
    from uav_subsume_env.world import trap_layout

    return trap_layout(**kw)


def _is_integer(v: Any) -> bool:
    """An integral number (not a bool, not a string): 3, 3.0, np.int64(3)."""
    if isinstance(v, (bool, np.bool_)) or not isinstance(v, (int, float, np.number)):
        return False
    return math.isfinite(v) and int(v) == v


def _geojson(**kw: Any):
    from uav_subsume_env.world import example_geojson_path, load_geojson

    kw = dict(kw)
    source = kw.pop("source", None)
    if source is None:
        source = example_geojson_path()
    return load_geojson(source, **kw)


#: Footprints of the Manhattan file with neither a height nor a levels tag (9 of
#: 1,239) get this height [m] (the district's median roof is 17.6 m).
MANHATTAN_DEFAULT_HEIGHT = 20.0


def _manhattan(**kw: Any):
    from uav_subsume_env.world import load_geojson, manhattan_geojson_path

    kw.setdefault("default_height", MANHATTAN_DEFAULT_HEIGHT)
    kw.setdefault("invalid", "hull")  # one footprint of the file self-intersects
    return load_geojson(manhattan_geojson_path(), name="manhattan", **kw)


def _empty(**kw: Any):
    from uav_subsume_env.world import UrbanMap

    return UrbanMap([], name="empty", **kw)


#: Map factories by name; a scenario names one and gives its keyword arguments.
LAYOUTS: dict[str, Callable[..., Any]] = {
    "paper": _paper_layout,
    "procedural": _procedural,
    "trap": _trap,
    "geojson": _geojson,
    "manhattan": _manhattan,
    "empty": _empty,
}


def register_layout(name: str, factory: Callable[..., Any]) -> None:
    """Register a map factory ``factory(**layout_kwargs) -> UrbanMap`` as ``name``."""
    if not isinstance(name, str) or not name:
        raise ValueError("layout name must be a non-empty string")
    if not callable(factory):
        raise ValueError(f"layout {name!r}: factory must be callable")
    LAYOUTS[name] = factory


# ------------------------------------------------------------------------- configs


@dataclass(frozen=True, slots=True)
class RewardConfig:
    """Weights of the reward terms (each term is documented in the env docstring).

    Per agent and agent step, ``reward = sum(weight * term)``:

    * ``progress``: metres of progress toward the current waypoint this step, / 100.
    * ``waypoint``: 1 on the step an intermediate waypoint is switched.
    * ``arrival``: 1 on the step the final waypoint is reached.
    * ``collision``: 1 on the step the UAV crashes (ground, building or UAV).
    * ``clearance``: ``sum over substeps of dt * max(0, 1 - d / margin)`` for the
      building-wall clearance d and the AGL (margins ``clearance_margin`` and
      ``agl_margin``) and the UAV separation (``separation_margin``), i.e. seconds
      spent inside the margins, weighted by depth.
    * ``effort``: squared norm of the (normalised) action.
    * ``alive``: 1 per step (a per-step time cost when negative).
    """

    progress: float = 1.0  # per 100 m of progress toward the waypoint
    waypoint: float = 5.0  # intermediate waypoint switched
    arrival: float = 20.0  # final waypoint reached
    collision: float = -50.0  # crash (termination)
    clearance: float = -1.0  # per margin-second
    effort: float = -0.01  # per unit squared normalised action
    alive: float = 0.0  # per step
    clearance_margin: float = 20.0  # building-wall clearance margin [m]
    agl_margin: float = 30.0  # AGL margin [m]
    separation_margin: float = 20.0  # UAV centre-distance margin [m]

    def __post_init__(self) -> None:
        for name in ("clearance_margin", "agl_margin", "separation_margin"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
                raise ValueError(f"RewardConfig.{name} must be a finite number > 0")
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if not (isinstance(v, int | float) and math.isfinite(v)):
                raise ValueError(f"RewardConfig.{f.name} must be a finite number")


def _frozen_mapping(m: Mapping[str, Any] | None, what: str) -> dict[str, Any]:
    """A private copy (a plain dict, so scenarios pickle; treat it as read-only) of
    the mapping of field ``what``, whose keys must be strings."""
    if m is None:
        return {}
    if not isinstance(m, Mapping):
        raise ValueError(
            f"Scenario.{what} must be a mapping of names to values, got "
            f"{type(m).__name__}"
        )
    bad = [k for k in m if not isinstance(k, str)]
    if bad:
        raise ValueError(f"Scenario.{what} keys must be strings, got {bad!r}")
    return dict(m)


def _points(a: Any, what: str) -> tuple[tuple[float, ...], ...] | None:
    if a is None:
        return None
    arr = np.asarray(a, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] != 3 or not np.all(np.isfinite(arr)):
        raise ValueError(f"{what} must be a finite (k, 3) list of NED points [m]")
    return tuple(tuple(float(v) for v in row) for row in arr)


@dataclass(frozen=True, slots=True)
class Scenario:
    """One env configuration. Override any field with ``parallel_env(scenario, **kw)``.

    Attributes:
        name: scenario name (shown in ``metadata`` and renders).
        layout: name of a map factory in :data:`LAYOUTS`.
        layout_kwargs: its keyword arguments (e.g. ``{"rng": 3}`` for a city).
        n_uavs: number of UAVs (agents ``uav_0`` ... ``uav_{n-1}``).
        starts: (n_uavs, 3) start positions [m], or None for :attr:`start_pattern`.
        start_heading: start heading(s) of the air velocity [rad]; one value or one per
            UAV.
        start_pattern: generator used when ``starts`` is None: ``"lattice_west"``
            (columns of 10 west of the map bounds, heading east).
        waypoints: (W, 3) waypoints shared by all UAVs [m], or None for "cross the map"
            (each UAV gets one waypoint east of the map at its own north and altitude).
        waypoint_radii: (W,) switch radii [m]; None: ``R_sw`` and ``R_sw_final``.
        R_sw: switch radius of intermediate waypoints [m].
        R_sw_final: arrival radius of the final waypoint [m].
        Vd: desired airspeed [m/s].
        h_safe: AGL kept by the ground layer [m].
        r_clear: building clearance (footprint inflation) [m].
        r_uav: protective sphere radius [m].
        r_uav_collision: physical radius; UAVs collide below twice this [m].
        mean_wind_n: mean wind in NED [m/s].
        turbulence: Dryden turbulence on (Simulink defaults) or off.
        time_limit: episode length (truncation) [s].
        physics_dt: physics substep [s] (100 Hz).
        agent_dt: agent step [s] (10 Hz); a multiple of ``physics_dt``.
        guidance_dt: guidance step [s]: the sensing for the guidance (detection
            box, UAV detection) and every guidance layer run every ``guidance_dt``
            and their output is held in between, while the governor, the autopilot
            and the physics run every ``physics_dt``; a whole multiple of
            ``physics_dt`` that divides ``agent_dt``. ``None`` (the default):
            ``physics_dt``, guidance at 100 Hz as PHYSICS.md §7.2 proposes.
        start_jitter: (position [m], altitude [m], heading [rad]) half-widths of
            uniform start perturbations, drawn per UAV at each reset.
        action_mode: ``"residual"``, ``"guidance"`` or ``"surfaces"``.
        layers: guidance layers, lowest priority first; ``None`` means
            ``guidance.DEFAULT_LAYERS`` (``("waypoint", "collision", "uav", "ground",
            "wind")``; the paper's four, ``PAPER_LAYERS``, with ``paper_literal`` in
            the guidance overrides), with one ``"residual"`` slot above waypoint
            tracking in residual mode.
        residual_speed: in residual mode, append an airspeed offset to the action.
        residual_max_angle: bound of each residual rotation vector [rad].
        speed_offset_max: bound of the airspeed offset [m/s] (residual and guidance).
        guidance_max_angle: bound of the guidance-mode rotation vector [rad].
        guidance_max_rate: bound of the guidance-mode rate feed-forward [rad/s].
        n_neighbours: nearest other UAVs in the observation (padded and masked).
        detect_k: building candidates per UAV from the detection box.
        uav_k: UAV candidates per UAV (nearest detected; capped at n_uavs - 1).
        obs_dtype: ``"float32"`` (default) or ``"float64"`` (bit-exact onboard data).
        rewards: reward weights (:class:`RewardConfig` or a dict of its fields).
        guidance_overrides: extra :class:`~uav_subsume_env.guidance.GuidanceConfig`
            fields (e.g. ``{"box_length": 300.0}``).
        max_cycles: optional cap on agent steps (truncation); None: from time_limit.
        airframe: the aircraft flown: a name in
            :data:`~uav_subsume_env.dynamics.airframe.AIRFRAMES` (default
            ``"aerosonde_50"``, Set B) or an
            :class:`~uav_subsume_env.dynamics.airframe.Airframe`.
    """

    name: str = "custom"
    layout: str = "paper"
    layout_kwargs: Mapping[str, Any] = field(default_factory=dict)
    n_uavs: int = 7
    starts: tuple[tuple[float, float, float], ...] | None = None
    start_heading: float | tuple[float, ...] = math.pi / 2
    start_pattern: str = "lattice_west"
    waypoints: tuple[tuple[float, float, float], ...] | None = None
    waypoint_radii: tuple[float, ...] | None = None
    R_sw: float = 300.0  # [m]
    R_sw_final: float = 100.0  # [m]
    Vd: float = 50.0  # [m/s]
    h_safe: float = 40.0  # [m]
    r_clear: float = 5.0  # [m]
    r_uav: float = 10.0  # [m]
    r_uav_collision: float = 1.5  # [m]
    mean_wind_n: tuple[float, float, float] = (10.0, 0.0, 0.0)  # [m/s]
    turbulence: bool = True
    time_limit: float = 200.0  # [s]
    physics_dt: float = 0.01  # [s]
    agent_dt: float = 0.1  # [s]
    guidance_dt: float | None = None  # [s]; None: physics_dt
    start_jitter: tuple[float, float, float] = (0.0, 0.0, 0.0)  # [m, m, rad]
    action_mode: str = "residual"
    layers: tuple[str, ...] | None = None
    residual_speed: bool = False
    residual_max_angle: float = math.radians(30.0)  # [rad]
    speed_offset_max: float = 10.0  # [m/s]
    guidance_max_angle: float = math.pi  # [rad]
    guidance_max_rate: float = 2.0  # [rad/s]
    n_neighbours: int = 4
    detect_k: int = 4
    uav_k: int = 3
    obs_dtype: str = "float32"
    rewards: RewardConfig = field(default_factory=RewardConfig)
    guidance_overrides: Mapping[str, Any] = field(default_factory=dict)
    max_cycles: int | None = None
    airframe: Any = "aerosonde_50"  # a name in dynamics.airframe.AIRFRAMES, or Airframe

    def __post_init__(self) -> None:  # noqa: C901 - one check per field
        s = object.__setattr__
        if not isinstance(self.name, str) or not self.name:
            raise ValueError("Scenario.name must be a non-empty string")
        if self.layout not in LAYOUTS:
            raise ValueError(
                f"Scenario.layout {self.layout!r} is unknown; allowed: "
                f"{sorted(LAYOUTS)} (or register_layout(name, factory))"
            )
        s(self, "layout_kwargs", _frozen_mapping(self.layout_kwargs, "layout_kwargs"))
        s(
            self,
            "guidance_overrides",
            _frozen_mapping(self.guidance_overrides, "guidance_overrides"),
        )
        if isinstance(self.rewards, Mapping):
            try:
                s(self, "rewards", RewardConfig(**self.rewards))
            except TypeError as e:
                allowed = [f.name for f in dataclasses.fields(RewardConfig)]
                raise ValueError(
                    f"Scenario.rewards: {e}; allowed keys: {allowed}"
                ) from None
        if not isinstance(self.rewards, RewardConfig):
            raise ValueError("Scenario.rewards must be a RewardConfig or a dict")
        if not _is_integer(self.n_uavs):
            raise ValueError(f"Scenario.n_uavs must be an integer, got {self.n_uavs!r}")
        s(self, "n_uavs", int(self.n_uavs))
        for f in dataclasses.fields(self):  # a bool field takes a bool, nothing else
            v = getattr(self, f.name)
            if f.type in ("bool", bool) and not isinstance(v, (bool, np.bool_)):
                raise ValueError(f"Scenario.{f.name} must be true or false, got {v!r}")
        if not 1 <= self.n_uavs <= 1000:
            raise ValueError(f"Scenario.n_uavs must be in [1, 1000], got {self.n_uavs}")
        starts = _points(self.starts, "Scenario.starts")
        if starts is not None and len(starts) != self.n_uavs:
            raise ValueError(
                f"Scenario.starts has {len(starts)} rows but n_uavs = {self.n_uavs}"
            )
        s(self, "starts", starts)
        hd = np.atleast_1d(np.asarray(self.start_heading, dtype=np.float64))
        if hd.ndim != 1 or hd.size not in (1, self.n_uavs) or not np.isfinite(hd).all():
            raise ValueError(
                "Scenario.start_heading must be one finite angle [rad] or one per UAV "
                f"({self.n_uavs})"
            )
        s(
            self,
            "start_heading",
            float(hd[0]) if hd.size == 1 else tuple(float(v) for v in hd),
        )
        if self.start_pattern not in ("lattice_west",):
            raise ValueError(
                f"Scenario.start_pattern {self.start_pattern!r} is unknown; "
                "allowed: 'lattice_west'"
            )
        wps = _points(self.waypoints, "Scenario.waypoints")
        if wps is not None and len(wps) == 0:
            raise ValueError("Scenario.waypoints must not be empty (or None)")
        s(self, "waypoints", wps)
        if self.waypoint_radii is not None:
            r = np.asarray(self.waypoint_radii, dtype=np.float64).ravel()
            W = len(wps) if wps is not None else 1
            if r.size != W or not np.all(r > 0):
                raise ValueError(
                    f"Scenario.waypoint_radii must be {W} radii > 0 [m], one per "
                    "waypoint"
                )
            s(self, "waypoint_radii", tuple(float(v) for v in r))
        for name in (
            "R_sw",
            "R_sw_final",
            "Vd",
            "h_safe",
            "r_uav",
            "r_uav_collision",
            "time_limit",
            "physics_dt",
            "agent_dt",
            "speed_offset_max",
            "guidance_max_angle",
            "guidance_max_rate",
        ):
            v = getattr(self, name)
            if isinstance(v, bool) or not (
                isinstance(v, int | float) and math.isfinite(v) and v > 0
            ):
                raise ValueError(
                    f"Scenario.{name} must be a finite number > 0, got {v!r}"
                )
            s(self, name, float(v))
        if not (isinstance(self.r_clear, int | float) and self.r_clear >= 0):
            raise ValueError("Scenario.r_clear must be >= 0 [m]")
        if not 0 <= self.residual_max_angle <= math.pi:
            raise ValueError("Scenario.residual_max_angle must be in [0, pi] rad")
        if self.guidance_max_angle > math.pi:
            raise ValueError("Scenario.guidance_max_angle must be in (0, pi] rad")
        w = np.asarray(self.mean_wind_n, dtype=np.float64)
        if w.shape != (3,) or not np.isfinite(w).all():
            raise ValueError(
                "Scenario.mean_wind_n must be 3 finite numbers [m/s] (NED)"
            )
        s(self, "mean_wind_n", tuple(float(v) for v in w))
        try:
            j = np.asarray(self.start_jitter, dtype=np.float64)
        except (TypeError, ValueError):
            j = np.full(1, np.nan)
        if j.shape != (3,) or not np.isfinite(j).all() or np.any(j < 0):
            raise ValueError(
                "Scenario.start_jitter must be (position m, altitude m, heading rad), "
                "each >= 0"
            )
        s(self, "start_jitter", tuple(float(v) for v in j))
        ratio = self.agent_dt / self.physics_dt
        if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
            raise ValueError(
                f"Scenario.agent_dt ({self.agent_dt} s) must be a whole multiple of "
                f"physics_dt ({self.physics_dt} s)"
            )
        if self.guidance_dt is not None:
            g = self.guidance_dt
            if isinstance(g, bool) or not (
                isinstance(g, int | float) and math.isfinite(g) and g > 0
            ):
                raise ValueError(
                    f"Scenario.guidance_dt must be None or a finite number > 0 [s], "
                    f"got {g!r}"
                )
            s(self, "guidance_dt", float(g))
            every = g / self.physics_dt
            per_agent = self.agent_dt / g
            if (
                abs(every - round(every)) > 1e-9
                or round(every) < 1
                or abs(per_agent - round(per_agent)) > 1e-9
                or round(per_agent) < 1
            ):
                raise ValueError(
                    f"Scenario.guidance_dt ({g} s) must be a whole multiple of "
                    f"physics_dt ({self.physics_dt} s) that divides agent_dt "
                    f"({self.agent_dt} s)"
                )
        if self.action_mode not in ACTION_MODES:
            raise ValueError(
                f"Scenario.action_mode {self.action_mode!r} is unknown; allowed: "
                f"{list(ACTION_MODES)}"
            )
        if self.layers is not None:
            from uav_subsume_env.guidance import validate_layers

            s(self, "layers", validate_layers(self.layers))
        if self.action_mode == "residual" and not self.residual_slots:
            raise ValueError(
                "action_mode 'residual' needs at least one 'residual' or "
                f"'residual_<tag>' slot in layers, got {self.resolved_layers}"
            )
        for name in ("n_neighbours", "detect_k", "uav_k"):
            v = getattr(self, name)
            if not _is_integer(v) or v < 0:
                raise ValueError(f"Scenario.{name} must be an integer >= 0, got {v!r}")
            s(self, name, int(v))
        if self.detect_k < 1 or self.uav_k < 1:
            raise ValueError("Scenario.detect_k and Scenario.uav_k must be >= 1")
        if self.obs_dtype not in _OBS_DTYPES:
            raise ValueError(
                f"Scenario.obs_dtype {self.obs_dtype!r} is unknown; allowed: "
                f"{list(_OBS_DTYPES)}"
            )
        if self.max_cycles is not None and (
            not _is_integer(self.max_cycles) or self.max_cycles < 1
        ):
            raise ValueError(
                "Scenario.max_cycles must be None or an integer >= 1, got "
                f"{self.max_cycles!r}"
            )
        gc = self.guidance_config  # validates the guidance overrides
        from uav_subsume_env.guidance import user_layer_names
        from uav_subsume_env.guidance.layers import check_layers

        # registered layers: their parameters (and at most MAX_USER_LAYERS of them)
        check_layers(user_layer_names(self.resolved_layers), gc.layer_params_dict)
        _ = self.airframe_config  # validates the airframe

    # --------------------------------------------------------------- derived values

    @property
    def substeps(self) -> int:
        """Physics substeps per agent step."""
        return int(round(self.agent_dt / self.physics_dt))

    @property
    def guidance_every(self) -> int:
        """Physics substeps per guidance step (1 with ``guidance_dt=None``)."""
        if self.guidance_dt is None:
            return 1
        return int(round(self.guidance_dt / self.physics_dt))

    @property
    def steps_limit(self) -> int:
        """Agent steps until truncation."""
        n = int(math.ceil(self.time_limit / self.agent_dt - 1e-9))
        return n if self.max_cycles is None else min(n, int(self.max_cycles))

    @property
    def resolved_layers(self) -> tuple[str, ...]:
        """The guidance layers in use, lowest priority first."""
        if self.layers is not None:
            return self.layers
        from uav_subsume_env.guidance import DEFAULT_LAYERS, PAPER_LAYERS

        base = PAPER_LAYERS if self.guidance_config.paper_literal else DEFAULT_LAYERS
        if self.action_mode == "residual":
            return base[:1] + ("residual",) + base[1:]
        return base

    @property
    def residual_slots(self) -> tuple[str, ...]:
        """Names of the residual slots, in layer order."""
        from uav_subsume_env.guidance import residual_layer_names

        return residual_layer_names(self.resolved_layers)

    @property
    def agents(self) -> tuple[str, ...]:
        """Agent names ``uav_0`` ... ``uav_{n-1}``."""
        return tuple(f"uav_{i}" for i in range(self.n_uavs))

    @property
    def guidance_config(self):
        """The :class:`~uav_subsume_env.guidance.GuidanceConfig` this scenario uses."""
        from uav_subsume_env.guidance import GuidanceConfig

        base = {
            "Vd": self.Vd,
            "R_sw": self.R_sw,
            "R_sw_final": self.R_sw_final,
            "h_safe": self.h_safe,
            "r_clear": self.r_clear,
            "r_uav": self.r_uav,
            "residual_max_angle": self.residual_max_angle,
        }
        extra = dict(self.guidance_overrides)
        clash = sorted(set(extra) & set(base))
        if clash:
            raise ValueError(
                f"Scenario.guidance_overrides sets {clash}; set those as Scenario "
                "fields instead"
            )
        try:
            return GuidanceConfig(**base, **extra)
        except TypeError as e:
            allowed = [f.name for f in dataclasses.fields(GuidanceConfig)]
            raise ValueError(
                f"Scenario.guidance_overrides: {e}; allowed keys: {allowed}"
            ) from None

    @property
    def airframe_config(self):
        """The :class:`~uav_subsume_env.dynamics.airframe.Airframe` flown (the
        ``airframe`` field: a registered name or an ``Airframe``)."""
        from uav_subsume_env.dynamics.airframe import AIRFRAMES, Airframe

        af = self.airframe
        if isinstance(af, Airframe):
            return af
        if isinstance(af, str) and af in AIRFRAMES:
            return AIRFRAMES[af]
        raise ValueError(
            f"Scenario.airframe {af!r} is unknown; use one of {sorted(AIRFRAMES)} or "
            "an Airframe"
        )

    @property
    def sim_config(self):
        """The :class:`~uav_subsume_env.envs.core.SimConfig` of this scenario (the
        one construction path: every front-end flies this)."""
        from .core import SimConfig

        return SimConfig(
            airframe=self.airframe_config,
            guidance=self.guidance_config,
            layers=self.resolved_layers,
            dryden=self.dryden,
            mean_wind_n=self.mean_wind_n,
            dt=self.physics_dt,
            guidance_every=self.guidance_every,
            r_uav_collision=self.r_uav_collision,
            detect_k=self.detect_k,
            uav_k=self.uav_k,
        )

    @property
    def dryden(self):
        """The :class:`~uav_subsume_env.dynamics.wind.DrydenConfig` in use."""
        from uav_subsume_env.dynamics.wind import DRYDEN_OFF, DRYDEN_SIMULINK

        return DRYDEN_SIMULINK if self.turbulence else DRYDEN_OFF

    # --------------------------------------------------------------- construction

    def replace(self, **overrides: Any) -> Scenario:
        """A copy with fields replaced; unknown names raise ``ValueError``."""
        allowed = [f.name for f in dataclasses.fields(self)]
        unknown = sorted(set(overrides) - set(allowed))
        if unknown:
            raise ValueError(
                f"unknown scenario option(s) {unknown}; allowed: {allowed}"
            )
        return dataclasses.replace(self, **overrides)

    def to_dict(self) -> dict[str, Any]:
        """Every field as JSON-ready data (an ``Airframe`` as its fields); the
        inverse of :meth:`from_dict`."""
        from uav_subsume_env.provenance import plain

        return plain(self)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> Scenario:
        """The scenario of :meth:`to_dict`'s data, checked as any scenario is: a
        layer list that names an unregistered layer fails with an error naming it.

        Raises:
            ValueError: an unknown field, or any invalid value.
        """
        if not isinstance(data, Mapping):
            raise ValueError(f"a scenario must be a mapping of fields, got {data!r}")
        d = dict(data)
        allowed = [f.name for f in dataclasses.fields(cls)]
        unknown = sorted(set(d) - set(allowed))
        if unknown:
            raise ValueError(f"unknown scenario field(s) {unknown}; allowed: {allowed}")
        if isinstance(d.get("airframe"), Mapping):
            from uav_subsume_env.dynamics.airframe import Airframe

            try:
                d["airframe"] = Airframe(**d["airframe"])
            except TypeError as e:
                raise ValueError(f"Scenario.airframe: {e}") from None
        for k in ("starts", "waypoints"):
            if d.get(k) is not None:
                d[k] = tuple(tuple(float(x) for x in row) for row in d[k])
        for k in ("layers", "waypoint_radii", "mean_wind_n", "start_jitter"):
            if isinstance(d.get(k), list):
                d[k] = tuple(d[k])
        if isinstance(d.get("start_heading"), list):
            d["start_heading"] = tuple(d["start_heading"])
        return cls(**d)

    def save(self, path: str | Path) -> Path:
        """Write :meth:`to_dict` as JSON to ``path`` (atomically); returns it."""
        from uav_subsume_env._atomic import atomic_write_text

        path = Path(path)
        atomic_write_text(path, json.dumps(self.to_dict(), indent=1) + "\n")
        return path

    @classmethod
    def load(cls, path: str | Path) -> Scenario:
        """The scenario saved at ``path`` (:meth:`save`).

        Raises:
            ValueError: not a readable JSON scenario, or an invalid one (one line).
        """
        try:
            data = json.loads(Path(path).read_text())
        except (OSError, json.JSONDecodeError) as e:
            raise ValueError(f"cannot read a scenario from {path}: {e}") from None
        return cls.from_dict(data)

    def build_world(self):
        """The :class:`~uav_subsume_env.world.UrbanMap` of this scenario."""
        try:
            return LAYOUTS[self.layout](**dict(self.layout_kwargs))
        except TypeError as e:
            raise ValueError(
                f"layout {self.layout!r}: bad layout_kwargs: {e}"
            ) from None

    def flyability(self, world: Any = None) -> Any:
        """Whether a fixed-wing can fly this scenario's geometry with its guidance
        (:func:`~uav_subsume_env.envs.flyability.check_flyability`): the flight band
        starts at the lowest start altitude minus the altitude jitter or the lowest
        waypoint, whichever is lower, and not below ``h_safe``."""
        from .flyability import check_flyability

        world = self.build_world() if world is None else world
        starts, _ = self.nominal_starts(world)
        wps = self.waypoint_lists(world, starts)
        lowest = min(
            float((-starts[:, 2]).min()) - float(self.start_jitter[1]),
            float((-wps[..., 2]).min()),
        )
        g = self.guidance_config
        h_low = max(float(g.h_safe), lowest)
        return check_flyability(world, g, h_low, self.sim_config.roof_margin)

    def nominal_starts(self, world) -> tuple[FloatArray, FloatArray]:
        """Un-jittered starts: ``(p_n (n, 3) [m], heading (n,) [rad])``."""
        n = self.n_uavs
        hd = np.broadcast_to(np.asarray(self.start_heading, np.float64), (n,)).copy()
        if self.starts is not None:
            return np.array(self.starts, dtype=np.float64), hd
        # lattice_west: columns of 10 along N, 120 m apart, columns 150 m apart in E,
        # west of the map, altitudes alternating 100 / 130 m.
        if world.n_buildings:
            b = world.bounds()
            n_mid, e_west = 0.5 * (b[0, 0] + b[1, 0]), b[0, 1]
        else:
            n_mid, e_west = 0.0, 0.0
        i = np.arange(n)
        row, col = i % 10, i // 10
        rows = np.minimum(n, 10)
        p = np.stack(
            [
                n_mid + 120.0 * (row - 0.5 * (rows - 1)),
                e_west - 400.0 - 150.0 * col,
                -(100.0 + 30.0 * (i % 2)),
            ],
            axis=1,
        )
        return p, hd

    def waypoint_lists(self, world, starts_n: FloatArray) -> FloatArray:
        """Per-UAV waypoint lists ``(n, W, 3)`` [m] for the given starts."""
        n = self.n_uavs
        if self.waypoints is not None:
            wp = np.array(self.waypoints, dtype=np.float64)
            return np.broadcast_to(wp, (n,) + wp.shape).copy()
        e_east = world.bounds()[1, 1] if world.n_buildings else 1000.0
        wp = np.empty((n, 1, 3))
        wp[:, 0, 0] = starts_n[:, 0]
        wp[:, 0, 1] = e_east + 500.0
        wp[:, 0, 2] = starts_n[:, 2]
        return wp

    def jittered_starts(
        self, p0: FloatArray, heading: FloatArray, rng: np.random.Generator
    ) -> tuple[FloatArray, FloatArray]:
        """Starts with the uniform ``start_jitter`` drawn from ``rng`` (one env).

        Args:
            p0: (n, 3) nominal start positions [m] (:meth:`nominal_starts`).
            heading: (n,) nominal headings [rad].
            rng: the env's jitter stream (nothing is drawn without jitter).

        Returns:
            ``(p_n (n, 3), heading (n,))`` new arrays.
        """
        p0, hd = np.array(p0, dtype=np.float64), np.array(heading, dtype=np.float64)
        jp, jh, jpsi = self.start_jitter
        if jp or jh or jpsi:
            u = rng.uniform(-1.0, 1.0, size=(p0.shape[0], 4))
            p0[:, 0:2] += jp * u[:, 0:2]
            p0[:, 2] += jh * u[:, 2]
            hd += jpsi * u[:, 3]
        return p0, hd

    def switch_radii(self, W: int) -> FloatArray:
        """(W,) switch radii [m] (the last is the arrival radius)."""
        if self.waypoint_radii is not None:
            return np.array(self.waypoint_radii, dtype=np.float64)
        r = np.full(W, self.R_sw)
        r[-1] = self.R_sw_final
        return r


# ------------------------------------------------------------------------- registry

ScenarioLike = Scenario | Callable[..., Scenario]

_REGISTRY: dict[str, ScenarioLike] = {}


def episode_streams(
    seed_seq: np.random.SeedSequence,
) -> tuple[np.random.SeedSequence, np.random.SeedSequence]:
    """Split one episode's ``SeedSequence`` into (turbulence, start jitter) streams.

    The one place that fixes this order: the PettingZoo env, the vector env and the
    batched evaluation all draw an episode seeded ``s`` the same way.
    """
    turb_ss, jitter_ss = seed_seq.spawn(2)
    return turb_ss, jitter_ss


def register_scenario(name: str, scenario: ScenarioLike, *, overwrite: bool = False):
    """Register a scenario under ``name``.

    Args:
        name: the name for ``parallel_env(scenario=name)``.
        scenario: a :class:`Scenario`, or a callable ``(**overrides) -> Scenario``.
        overwrite: replace an existing registration instead of raising.

    Returns:
        ``scenario`` (so it can be used as a decorator on a factory).
    """
    if not isinstance(name, str) or not name:
        raise ValueError("scenario name must be a non-empty string")
    if not (isinstance(scenario, Scenario) or callable(scenario)):
        raise ValueError(
            f"scenario {name!r} must be a Scenario or a callable returning one"
        )
    if name in _REGISTRY and not overwrite:
        raise ValueError(
            f"scenario {name!r} is already registered (pass overwrite=True)"
        )
    _REGISTRY[name] = scenario
    return scenario


def list_scenarios() -> list[str]:
    """Registered scenario names, sorted."""
    return sorted(_REGISTRY)


class _ScenarioNames(Mapping):
    """Live read-only view ``SCENARIOS[name] -> Scenario`` of the registry."""

    def __getitem__(self, name: str) -> Scenario:
        return get_scenario(name)

    def __iter__(self):
        return iter(list_scenarios())

    def __len__(self) -> int:
        return len(_REGISTRY)

    def __repr__(self) -> str:
        return f"SCENARIOS({list_scenarios()})"


#: Read-only mapping of the registered scenarios (built on access).
SCENARIOS: Mapping[str, Scenario] = _ScenarioNames()


def get_scenario(name: str) -> Scenario:
    """The registered scenario ``name`` (a fresh build for factories)."""
    if name not in _REGISTRY:
        raise ValueError(
            f"unknown scenario {name!r}; registered: {list_scenarios()} "
            "(or register_scenario(name, Scenario(...)))"
        )
    sc = _REGISTRY[name]
    return sc if isinstance(sc, Scenario) else sc()


def make_scenario(scenario: str | Scenario = "paper", **overrides: Any) -> Scenario:
    """Resolve a name or a :class:`Scenario` and apply ``overrides`` (field values).

    For a factory-registered scenario, overrides it accepts as keyword arguments go
    to the factory (e.g. ``n_uavs`` for ``city``); the rest replace fields. A name
    ending in ``.json`` is a file written by :meth:`Scenario.save`.
    """
    if isinstance(scenario, Scenario):
        return scenario.replace(**overrides) if overrides else scenario
    if not isinstance(scenario, str):
        raise ValueError(
            f"scenario must be a registered name or a Scenario, got {type(scenario)}"
        )
    if scenario.endswith(".json") and scenario not in _REGISTRY:
        sc = Scenario.load(scenario)
        return sc.replace(**overrides) if overrides else sc
    if scenario not in _REGISTRY:
        get_scenario(scenario)  # raises with the list
    entry = _REGISTRY[scenario]
    if isinstance(entry, Scenario):
        return entry.replace(**overrides) if overrides else entry
    return entry(**overrides)


# ------------------------------------------------------------------------- built-ins


def _paper() -> Scenario:
    from uav_subsume_env.world import (
        PAPER_START_HEADING,
        PAPER_STARTS,
        PAPER_SWITCH_RADII,
        PAPER_WAYPOINTS,
    )

    return Scenario(
        name="paper",
        layout="paper",
        n_uavs=7,
        starts=PAPER_STARTS.tolist(),
        start_heading=PAPER_START_HEADING,
        waypoints=PAPER_WAYPOINTS.tolist(),
        waypoint_radii=tuple(PAPER_SWITCH_RADII.tolist()),
        Vd=50.0,
        h_safe=40.0,
        r_clear=5.0,
        r_uav=10.0,
        mean_wind_n=(10.0, 0.0, 0.0),
        turbulence=True,
        time_limit=200.0,
        physics_dt=0.01,
    )


def _factory(base: Callable[[], Scenario], **fixed: Any) -> Callable[..., Scenario]:
    """A factory applying ``fixed`` then the caller's overrides to ``base()``."""

    def build(**overrides: Any) -> Scenario:
        sc = base()
        kw = {**fixed, **overrides}
        return sc.replace(**kw) if kw else sc

    return build


def _paper_single() -> Scenario:
    from uav_subsume_env.world import PAPER_STARTS

    return _paper().replace(
        name="paper_single", n_uavs=1, starts=PAPER_STARTS[3:4].tolist()
    )


def _city(n_uavs: int = 8, seed: int = 0, **overrides: Any) -> Scenario:
    if not _is_integer(n_uavs) or not 1 <= n_uavs <= 50:
        raise ValueError(f"city: n_uavs must be an integer in [1, 50], got {n_uavs!r}")
    lk = dict(overrides.pop("layout_kwargs", {}) or {})
    lk.setdefault("rng", int(seed))
    sc = Scenario(
        name=overrides.pop("name", "city"),
        layout="procedural",
        layout_kwargs=lk,
        n_uavs=int(n_uavs),
        time_limit=120.0,
        start_jitter=(10.0, 5.0, math.radians(3.0)),
    )
    sc = sc.replace(**overrides) if overrides else sc
    return _flyable_box(sc)


def _flyable_box(sc: Scenario) -> Scenario:
    """Issue 13: a detection box long enough to climb over the tallest roof of the
    flight band (city streets are narrower than the turning diameter), laid along
    the ground track (in the 10 m/s crosswind the air velocity is 11 deg off it, the
    far end of a 440 m box 85 m to the side); unless the overrides set a box."""
    if "box_length" in sc.guidance_overrides:
        return sc
    fly = sc.flyability()
    if not fly.flyable and math.isfinite(fly.climb_box_length):
        L = max(250.0, 10.0 * math.ceil(fly.climb_box_length / 10.0))
        go = {"detect_along": "ground", **sc.guidance_overrides, "box_length": L}
        sc = sc.replace(guidance_overrides=go)
    return sc


def _manhattan_scenario(n_uavs: int = 8, **overrides: Any) -> Scenario:
    """Issue 14: a team crossing 1 km of Manhattan's Upper East Side from west to
    east at 100 / 130 m among real buildings of 4-160 m (OpenStreetMap, ODbL)."""
    if not _is_integer(n_uavs) or not 1 <= n_uavs <= 50:
        raise ValueError(
            f"manhattan: n_uavs must be an integer in [1, 50], got {n_uavs!r}"
        )
    sc = Scenario(
        name=overrides.pop("name", "manhattan"),
        layout="manhattan",
        n_uavs=int(n_uavs),
        time_limit=120.0,
        start_jitter=(10.0, 5.0, math.radians(3.0)),
    )
    sc = sc.replace(**overrides) if overrides else sc
    return _flyable_box(sc)


def _city_single(**overrides: Any) -> Scenario:
    overrides.setdefault("name", "city_single")
    return _city(n_uavs=overrides.pop("n_uavs", 1), **overrides)


def _trap() -> Scenario:
    from uav_subsume_env.world import TRAP_START, TRAP_START_HEADING, TRAP_WAYPOINTS

    return Scenario(
        name="trap",
        layout="trap",
        n_uavs=1,
        starts=[TRAP_START.tolist()],
        start_heading=TRAP_START_HEADING,
        waypoints=TRAP_WAYPOINTS.tolist(),
        time_limit=90.0,
    )


def _nofly(**overrides: Any) -> Scenario:
    """Issue 16: the paper's run with the example ``nofly`` layer (a 200 m cylinder
    across the leg to the last waypoint) above the collision layers."""
    from uav_subsume_env.guidance.examples import NOFLY_LAYERS

    layers = NOFLY_LAYERS[:1] + ("residual",) + NOFLY_LAYERS[1:]
    return _paper().replace(
        **{"name": "nofly", "layers": layers, "time_limit": 240.0, **overrides}
    )


#: the ``formation`` scenario's waypoints [m] (a dog-leg: two 45 deg turns)
FORMATION_WAYPOINTS = ((0.0, 2500.0, -100.0), (2000.0, 4500.0, -120.0),
                       (2000.0, 7000.0, -100.0))  # fmt: skip


def _formation(n_uavs: int = 5, **overrides: Any) -> Scenario:
    """Issue 16: a V of ``n_uavs`` behind UAV 0 over open ground with the example
    ``formation`` layer below the collision layers; the team starts in its slots
    (heading east), the leader flies the waypoints."""
    from uav_subsume_env.guidance.examples import FORMATION_LAYERS
    from uav_subsume_env.guidance.examples.formation import PARAMS, slot_offset

    if not _is_integer(n_uavs) or not 2 <= n_uavs <= 9:
        raise ValueError(
            f"formation: n_uavs must be an integer in [2, 9], got {n_uavs!r}"
        )
    layers = FORMATION_LAYERS[:2] + ("residual",) + FORMATION_LAYERS[2:]
    # beyond the UAV layer's 60 m proximity, and every neighbour beyond the 100 m in
    # which a closing UAV is a threat (residual_warn_range) that switches the
    # formation layer off (127 m diagonals; at 70 m the 99 m diagonals switched it off
    # so often that the across-track error went from 4 m to 42 m, median)
    back, side = 90.0, 90.0
    starts = [(0.0, 0.0, -100.0)]
    for k in range(1, int(n_uavs)):
        ahead, right = slot_offset(k, 0, back, side)
        starts.append((-right, ahead, -100.0))  # heading east: right is south
    sc = Scenario(
        name="formation",
        layout="empty",
        n_uavs=int(n_uavs),
        starts=tuple(starts),
        start_heading=math.pi / 2,
        waypoints=FORMATION_WAYPOINTS,
        # a follower is up to 200 m off the leader's track and ~100 m along it:
        # intermediate radii that every slot passes within (a follower that missed
        # one would fly back for it once the leader has arrived)
        waypoint_radii=(450.0, 450.0, 250.0),
        time_limit=240.0,
        start_jitter=(5.0, 3.0, math.radians(2.0)),
        layers=layers,
        guidance_overrides={
            "layer_params": {"formation": {**PARAMS, "back": back, "side": side}}
        },
    )
    return sc.replace(**overrides) if overrides else sc


def geojson_scenario(
    source: Any = None,
    *,
    n_uavs: int = 4,
    name: str = "geojson",
    geojson_kwargs: Mapping[str, Any] | None = None,
    **overrides: Any,
) -> Scenario:
    """A scenario on the buildings of a GeoJSON file (default: the bundled example).

    UAVs start in a lattice west of the footprints and cross to a waypoint east of
    them. ``source`` is a path or a JSON string (kept in the config, so the env stays
    picklable); ``geojson_kwargs`` go to :func:`~uav_subsume_env.world.load_geojson`
    (e.g. ``{"default_height": 30.0}``).

    Example:
        >>> sc = geojson_scenario("my_city.geojson", n_uavs=2)  # doctest: +SKIP
        >>> env = uav_subsume_env.parallel_env(sc)  # doctest: +SKIP
    """
    lk = dict(geojson_kwargs or {})
    if source is not None:
        lk["source"] = str(source)
    sc = Scenario(
        name=name,
        layout="geojson",
        layout_kwargs=lk,
        n_uavs=n_uavs,
        time_limit=120.0,
    )
    return sc.replace(**overrides) if overrides else sc


register_scenario("paper", _factory(_paper))
register_scenario("paper_single", _factory(_paper_single))
register_scenario("city", _city)
register_scenario("city_single", _city_single)
register_scenario("trap", _factory(_trap))
register_scenario("geojson", geojson_scenario)
register_scenario("manhattan", _manhattan_scenario)
register_scenario("nofly", _nofly)
register_scenario("formation", _formation)
