"""The compiled closed loop: E envs x U UAVs through one city (INTERNALS.md "core").

Flat aircraft axis n = E * U, env-major: aircraft ``k = e * U + u``. Nothing here knows
PettingZoo or Gymnasium. One compiled driver (:func:`_run`) runs K substeps of every
env in one call: envs in parallel (threads over blocks of envs; the compiled kernels
release the GIL), and inside a thread chunks of ``_CHUNK`` envs, each chunk through
its K substeps with one call of each per-aircraft kernel (guidance, governor,
autopilot, RK4) for all the chunk's aircraft and the env-coupled parts (collisions,
wind, sensing) env by env (the collisions and the sensing each in one call that loops
over the chunk's envs); envs share no mutable state, so the chunking changes no
result. Each substep per aircraft (ARCHITECTURE.md "One env step, as data")::

    sensors   (from the end of the previous substep / reset, see below)
    guidance  q_nd, w_nd_d = compose(layers, sensors, residuals)      eqs. 18-19
    governor  q_nr, w_nr_r, w_nr_r_dot                                PHYSICS §5.6
    autopilot delta = [de, da, dr, dt]                                PHYSICS §5.2-5.5
    dynamics  x <- rk4_step(x, delta, wind_n, dt)                     RK4, wind held
    events    swept collisions of the env (ground, buildings, UAVs),  earliest first
              arrivals, and the flight envelope (a non-finite state or one beyond
              ``ENVELOPE_*``: crashed with reason ``"envelope"``, frozen at its last
              finite state)
    wind      wind_n <- dryden_step(dt, h_agl, Va_smooth)              for the next one
    sensors   of the new state: air data, ground, building and UAV candidates

With ``SimConfig.guidance_every = G > 1`` the guidance runs only at the substeps of
an env whose count since its reset is a multiple of G (with a step of G dt) and its
output is held in between, and the building and UAV candidates are found only after
the substep before such a one; air data, the ground below, the governor, the
autopilot, the physics, the wind and the events run every substep. G = 1 (the
default) is PHYSICS.md §7.2's guidance at the physics rate.

Every equation lives in the module that owns it, as a per-aircraft kernel
(``rotations``, ``dynamics``, ``world``, ``guidance``); this module only wires them.
So the read-only views after a substep (``air``, ``agl``, ``obstacle``, ...) describe
the *new* state, and the next substep's guidance uses exactly those sensors (one world
query per substep). Dead aircraft (crashed or arrived) are frozen: their state is not
integrated, they see nothing and are removed from the others' obstacle lists and from
UAV collision tests.

Obstacle candidates given to guidance (``GuidanceInput.p_o_n (n, K', 3)``), in slots:

* ``detect_k`` buildings from the world's detection box (separating-axis test of the
  wind-frame box against the footprint inflated by ``r_clear``, roof above altitude
  minus ``roof_margin``), closest first; ``in_box`` True;
* one slot for the currently latched building when it is not among those (so that the
  latch survives the obstacle leaving the box, PHYSICS §6.5): its closest wall point;
  ``in_box`` False (it keeps, never starts, a latch);
* ``uav_k`` other UAVs of the same env (3-D sphere-box test or centre distance below
  ``uav_proximity``), nearest first, the latched one always kept; ``in_box`` = that
  detection.

The turbulence model gets a low-passed airspeed (first order, ``wind_va_tau``), not the
raw one, so that its filter coefficients are rebuilt only when the airspeed really moves
(``DrydenConfig.recompute_tol``), not at every gust.

Randomness (ARCHITECTURE.md): env e's ``SeedSequence`` is spawned into U streams, one
per UAV, for turbulence; env e behaves bit for bit the same whatever E is, whatever the
other envs do and whatever the thread count (tested): the envs share no mutable state
and each env's arithmetic runs in one thread in a fixed order.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any, NamedTuple

import numba
import numpy as np
from numpy.typing import ArrayLike, NDArray

from uav_subsume_env._jit import entry_point, kernel, kernel_inline
from uav_subsume_env.dynamics import fixedwing as fw
from uav_subsume_env.dynamics.airframe import AEROSONDE_50, Airframe
from uav_subsume_env.dynamics.autopilot import (
    Autopilot,
    AutopilotGains,
    autopilot_step_k,
)
from uav_subsume_env.dynamics.fixedwing import air_data_k, rk4_steps_k
from uav_subsume_env.dynamics.wind import (
    DRYDEN_SIMULINK,
    DrydenConfig,
    Wind,
    dryden_advance_k,
    dryden_update_k,
    dryden_wind_out_k,
    refill_streams_k,
)
from uav_subsume_env.envs import _compile_ahead
from uav_subsume_env.guidance.governor import (
    Reference,
    ReferenceGovernor,
    governor_step_k,
)
from uav_subsume_env.guidance.subsumption import (
    DEFAULT_LAYERS,
    GuidanceKernelOut,
    GuidanceOutput,
    SubsumptionGuidance,
    guidance_step_k,
    guidance_waypoint_k,
    validate_layers,
)
from uav_subsume_env.guidance.tasks import (
    NO_ROOF,
    GuidanceConfig,
    GuidanceInput,
    Sensors,
)
from uav_subsume_env.rotations import (
    quat_from_rotvec_k,
    quat_multiply_k,
    quat_normalize_k,
    quat_rotate_k,
)
from uav_subsume_env.world.urban import (
    COLLISION_BUILDING,
    COLLISION_GROUND,
    COLLISION_NONE,
    COLLISION_UAV,
    DetectionBox,
    UrbanMap,
    building_point_k,
    collisions_envs_k,
    detect_k,
    detect_uavs_k,
    ground_k,
    height_above_ground_k,
    min_uav_distance_k,
    roof_below_k,
    wall_clearance_k,
)

__all__ = [
    "SimConfig",
    "Simulator",
    "Obstacle",
    "SubstepEvents",
    "StepSummary",
    "CRASH_ENVELOPE",
    "CRASH_NAMES",
    "ENVELOPE_V_MAX",
    "ENVELOPE_W_MAX",
]

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]
IntArray = NDArray[np.int64]

#: crash reason of an aircraft that left the flight envelope (``collision_kind``)
CRASH_ENVELOPE = 4
#: the name of every ``collision_kind`` (world ``COLLISION_*`` codes and the envelope)
CRASH_NAMES = {
    COLLISION_NONE: "none",
    COLLISION_GROUND: "ground",
    COLLISION_BUILDING: "building",
    COLLISION_UAV: "uav",
    CRASH_ENVELOPE: "envelope",
}
#: flight envelope: ground speed |v_b| [m/s] and body rate |w_nb_b| [rad/s] beyond
#: which an aircraft is out of the model's validity (crashed, reason "envelope")
ENVELOPE_V_MAX = 250.0
ENVELOPE_W_MAX = 60.0

# control paths of the driver
_MODE_GUIDANCE, _MODE_ATTITUDE, _MODE_SURFACES = 0, 1, 2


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
        guidance_every: substeps per guidance step (and per search for building and
            UAV candidates); 1: every substep (PHYSICS §7.2, 100 Hz at dt = 0.01 s).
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
    guidance_every: int = 1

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
        for name in ("detect_k", "uav_k", "guidance_every"):
            v = getattr(self, name)
            if isinstance(v, bool) or not (isinstance(v, (int, np.integer)) and v >= 1):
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
            descent_aware=g.building_climb and not g.paper_literal,
            speed_ref=g.Vd if g.detect_speed_scaled and not g.paper_literal else 0.0,
        )


class KernelArrays(NamedTuple):
    """:meth:`Simulator.kernel_arrays`: x (n, 13), wind_n (n, 3), sens (the
    :class:`~uav_subsume_env.guidance.Sensors`), agl (n,), delta (n, 4), alive (n,)
    bool, steps (E,) int64."""

    x: FloatArray
    wind_n: FloatArray
    sens: Sensors
    agl: FloatArray
    delta: FloatArray
    alive: BoolArray
    steps: IntArray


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


class StepSummary(NamedTuple):
    """What happened over one :meth:`Simulator.run` call of K substeps (n aircraft).

    Attributes:
        crashed: (n,) bool, crashed during the call.
        arrived: (n,) bool, arrived during the call.
        margin: (n,) integral over the call of the depth-weighted clearance violation
            ``max(0, 1 - wall / m_wall) + max(0, 1 - agl / m_agl) + max(0, 1 - d_uav /
            m_uav)`` [s] while alive (or crashing); zeros unless ``margins`` given.
    """

    crashed: BoolArray
    arrived: BoolArray
    margin: FloatArray


class CoreParams(NamedTuple):
    """The driver's own constants (SI units); the modules bring their own params."""

    n_uavs: int
    dt: float
    detect_k: int  # building slots
    uav_k: int  # UAV slots, min(uav_k, U - 1)
    has_buildings: bool
    r_uav: float  # protective sphere of a UAV for detection [m]
    proximity: float  # UAV detection by centre distance [m]
    dmin: float  # UAV-UAV collision distance, 2 r_uav_collision [m]
    uav_collisions: bool
    va_alpha: float  # dt / (wind_va_tau + dt), the airspeed low-pass
    delta_max: float  # surface limit [rad]
    v_max: float  # envelope: |v_b| [m/s]
    w_max: float  # envelope: |w_nb_b| [rad/s]
    box_ground: bool  # detection box along the ground velocity (else x_w)
    roof_ground: bool  # the roof under an aircraft is its ground (building_climb)
    g_every: int  # substeps per guidance step and candidate search


class CoreState(NamedTuple):
    """The driver's arrays, first axis the aircraft (n); scratch fields carry no
    meaning between calls. Sizes: Kd building slots, U UAVs per env, R residual
    slots."""

    x: FloatArray  # (n, 13) [p_n, v_b, q_nb, w_nb_b]
    x_prev: FloatArray  # (n, 13) state at the start of the substep
    steps: IntArray  # (E,) substeps since each env's reset
    alive: BoolArray  # (n,)
    arrived: BoolArray  # (n,) latched
    live: BoolArray  # (n,) integrated this substep
    new_arr: BoolArray  # (n,) arrived this substep
    out_env: BoolArray  # (n,) left the envelope this substep
    kind: NDArray[np.int8]  # (n,) collision kind / crash reason
    other: IntArray  # (n,) building, or other UAV's index in its env
    t_hit: FloatArray  # (n,) env time of the crash [s]
    crashed_now: BoolArray  # (n,) last substep
    arrived_now: BoolArray  # (n,) last substep
    Va_s: FloatArray  # (n,) low-passed airspeed for the turbulence [m/s]
    wind_n: FloatArray  # (n, 3) wind held over the next substep [m/s]
    delta: FloatArray  # (n, 4) controls applied in the last substep
    delta_cmd: FloatArray  # (n, 4) scratch
    q_cmd_k: FloatArray  # (n, 4) scratch: propagated attitude command
    rv: FloatArray  # (n, 3) scratch
    zero3: FloatArray  # (n, 3) zeros (no body-axis gust)
    zero1: FloatArray  # (n,) zeros (no airspeed-command rate)
    Vd_base: FloatArray  # (n,) the baseline's airspeed command (the shadow) [m/s]
    zero_res: FloatArray  # (n, R, 3) zeros (the shadow baseline's residuals)
    vr_b: FloatArray  # (n, 3) scratch
    rk4_work: FloatArray  # (n, 4, 13) scratch
    agl: FloatArray  # (n,) height above the ground below [m]
    normal: FloatArray  # (n, 3) scratch
    det_index: IntArray  # (n, Kd) scratch
    det_p: FloatArray  # (n, Kd, 3) scratch
    det_pd: FloatArray  # (n, Kd, 3) scratch
    det_d: FloatArray  # (n, Kd) scratch
    du_p: FloatArray  # (n, U, 3) scratch
    du_pd: FloatArray  # (n, U, 3) scratch
    du_d: FloatArray  # (n, U) scratch
    du_c: FloatArray  # (n, U) scratch
    du_in: BoolArray  # (n, U) scratch
    du_ok: BoolArray  # (n, U) scratch
    du_used: BoolArray  # (n, U) scratch
    y_w: FloatArray  # (n, 3) zeros
    col_kind: NDArray[np.int8]  # (n,) scratch
    col_other: IntArray  # (n,) scratch
    col_t: FloatArray  # (n,) scratch
    col_p: FloatArray  # (n, 3) scratch
    acc_crashed: BoolArray  # (n,) over the call
    acc_arrived: BoolArray  # (n,) over the call
    acc_margin: FloatArray  # (n,) over the call [s]


def _core_state(E: int, U: int, Kd: int, R: int, Vd: float) -> CoreState:
    n = E * U
    z, b = np.zeros, np.bool_
    x = z((n, 13))
    x[:, 6] = 1.0
    return CoreState(
        x=x, x_prev=x.copy(), steps=z(E, np.int64), alive=z(n, b), arrived=z(n, b),
        live=z(n, b), new_arr=z(n, b), out_env=z(n, b), kind=z(n, np.int8),
        other=np.full(n, -1, np.int64), t_hit=np.full(n, np.nan),
        crashed_now=z(n, b), arrived_now=z(n, b), Va_s=z(n), wind_n=z((n, 3)),
        delta=z((n, 4)), delta_cmd=z((n, 4)), q_cmd_k=z((n, 4)), rv=z((n, 3)),
        zero3=z((n, 3)), zero1=z(n), Vd_base=np.full(n, Vd), zero_res=z((n, R, 3)),
        vr_b=z((n, 3)),
        rk4_work=z((n, 4, 13)), agl=z(n), normal=z((n, 3)),
        det_index=z((n, Kd), np.int64), det_p=z((n, Kd, 3)), det_pd=z((n, Kd, 3)),
        det_d=z((n, Kd)), du_p=z((n, U, 3)),
        du_pd=z((n, U, 3)), du_d=z((n, U)),
        du_c=z((n, U)), du_in=z((n, U), b), du_ok=z((n, U), b),
        du_used=z((n, U), b), y_w=z((n, 3)), col_kind=z(n, np.int8),
        col_other=z(n, np.int64), col_t=z(n), col_p=z((n, 3)),
        acc_crashed=z(n, b), acc_arrived=z(n, b), acc_margin=z(n),
    )  # fmt: skip


def _sensors(n: int, Kp: int) -> Sensors:
    z = np.zeros
    return Sensors(
        p_n=z((n, 3)), v_n=z((n, 3)), Va=z(n), x_w_n=z((n, 3)), wind_n=z((n, 3)),
        vr_n=z((n, 3)), p_o_n=z((n, Kp, 3)), p_o_dot_n=z((n, Kp, 3)),
        obstacle_id=np.full((n, Kp), -1, np.int64), is_uav=z((n, Kp), np.bool_),
        valid=z((n, Kp), np.bool_), in_box=z((n, Kp), np.bool_), p_g_n=z((n, 3)),
        p_g_dot_n=z((n, 3)), roof_D=np.full((n, Kp), NO_ROOF),
    )  # fmt: skip


# ------------------------------------------------------------------ compiled driver


@kernel
def _sense_envs(e_start, e_stop, cp, m, box, gks, st, sens, search, due):
    """Sensors of the aircraft of envs [e_start, e_stop) at their current state (see
    the module docstring); search False: air data and the ground only, the building
    and UAV candidates held from the last search; due: search in the envs whose next
    substep is a guidance step (``steps % g_every == 0``) instead.

    The driver calls it once per chunk of envs: an out-of-line call passes every
    array of its NamedTuple arguments (about a thousand machine words here). No
    defaults: a call from Python that omits arguments takes Numba's slow dispatch
    path (~3 ms for these)."""
    for e in range(e_start, e_stop):
        search_e = st.steps[e] % cp.g_every == 0 if due else search
        _sense_env(cp, m, box, gks, st, sens, e, search_e)


@kernel_inline
def _sense_env(cp, m, box, gks, st, sens, e, search):
    """Sensors of env e's aircraft (inlined into :func:`_sense_envs`: one compiled
    copy, not one per caller)."""
    U, Kd = cp.n_uavs, cp.detect_k
    e0 = e * U
    Kp = sens.p_o_n.shape[1]
    for u in range(U):  # own air data, ground, buildings
        i = e0 + u
        x = st.x[i]
        p_n, v_n, wind_n = sens.p_n[i], sens.v_n[i], st.wind_n[i]
        for k in range(3):
            p_n[k] = x[k]
        quat_rotate_k(x[6:10], x[3:6], v_n)  # v_n = R_b^n v_b
        Va, _, _ = air_data_k(x, wind_n, st.zero3[i], st.vr_b[i])
        sens.Va[i] = Va
        Va_f = max(Va, 1e-9)
        for k in range(3):
            vr = v_n[k] - wind_n[k]
            sens.wind_n[i, k] = wind_n[k]
            sens.vr_n[i, k] = vr
            sens.x_w_n[i, k] = vr / Va_f
        st.agl[i] = ground_k(
            m, p_n, v_n, False, sens.p_g_n[i], sens.p_g_dot_n[i], st.normal[i]
        )
        if cp.roof_ground and cp.has_buildings:  # a roof below is the ground seen
            top = roof_below_k(m, p_n[0], p_n[1])
            if top > -sens.p_g_n[i, 2]:
                sens.p_g_n[i, 2] = -top
                sens.p_g_dot_n[i, 2] = 0.0
    if not search:
        return
    for u in range(U):  # empty slots, then the candidates found
        i = e0 + u
        p_n = sens.p_n[i]
        for s in range(Kp):
            for k in range(3):
                sens.p_o_n[i, s, k] = p_n[k]
                sens.p_o_dot_n[i, s, k] = 0.0
            sens.obstacle_id[i, s] = -1
            sens.is_uav[i, s] = False
            sens.valid[i, s] = False
            sens.in_box[i, s] = False
            sens.roof_D[i, s] = NO_ROOF
    if cp.has_buildings:  # buildings in each box, then the sensors' slots
        for u in range(U):
            i = e0 + u
            alive = st.alive[i]
            p_n, v_n = sens.p_n[i], sens.v_n[i]
            detect_k(
                m, box, p_n, v_n if cp.box_ground else sens.x_w_n[i], v_n,
                sens.Va[i], st.det_index[i], st.det_p[i], st.det_pd[i], st.det_d[i],
            )  # fmt: skip
            lb = gks.latch_id[i]
            seen = False
            for s in range(Kd):
                b = st.det_index[i, s]
                for k in range(3):
                    sens.p_o_n[i, s, k] = st.det_p[i, s, k]
                    sens.p_o_dot_n[i, s, k] = st.det_pd[i, s, k]
                sens.obstacle_id[i, s] = b
                if b >= 0:
                    sens.roof_D[i, s] = -m.tops[b]
                ok = b >= 0 and alive
                sens.valid[i, s] = ok
                sens.in_box[i, s] = ok
                seen = seen or b == lb
            if alive and lb >= 0 and not gks.latch_is_uav[i] and not seen:
                # the latched building, kept visible after it leaves the box
                building_point_k(
                    m, lb, p_n, v_n, sens.p_o_n[i, Kd], sens.p_o_dot_n[i, Kd]
                )
                sens.obstacle_id[i, Kd] = lb
                sens.roof_D[i, Kd] = -m.tops[lb]
                sens.valid[i, Kd] = True
    if cp.uav_k == 0:
        return
    s0 = Kd + 1
    P, V = sens.p_n[e0 : e0 + U], sens.v_n[e0 : e0 + U]
    XW, A = sens.x_w_n[e0 : e0 + U], st.alive[e0 : e0 + U]
    for u in range(U):  # the other UAVs of the env, nearest first, the latched kept
        i = e0 + u
        detect_uavs_k(
            P, V, XW, st.y_w[e0 : e0 + U], False, A, u, box, cp.r_uav, cp.proximity,
            st.du_p[i], st.du_pd[i], st.du_d[i], st.du_c[i], st.du_in[i],
            st.du_ok[i],
        )  # fmt: skip
        lat = gks.latch_id[i] if gks.latch_is_uav[i] else -1
        for j in range(U):
            st.du_used[i, j] = False
        for s in range(cp.uav_k):
            best, key_b = -1, math.inf
            for j in range(U):
                if st.du_used[i, j]:
                    continue
                key = st.du_c[i, j] if st.du_ok[i, j] else math.inf
                if j == lat and st.du_ok[i, j]:
                    key = -1.0
                if best < 0 or key < key_b:
                    best, key_b = j, key
            st.du_used[i, best] = True
            slot = s0 + s
            sens.is_uav[i, slot] = True
            if key_b < math.inf:
                for k in range(3):
                    sens.p_o_n[i, slot, k] = st.du_p[i, best, k]
                    sens.p_o_dot_n[i, slot, k] = st.du_pd[i, best, k]
                sens.obstacle_id[i, slot] = best
                sens.valid[i, slot] = True
                sens.in_box[i, slot] = True


@kernel_inline
def _out_of_envelope(cp, x):
    """A non-finite state, |v_b| > v_max or |w_nb_b| > w_max (inlined into the
    driver: nothing to compile apart)."""
    for k in range(13):
        if not math.isfinite(x[k]):
            return True
    v2 = x[3] * x[3] + x[4] * x[4] + x[5] * x[5]
    w2 = x[10] * x[10] + x[11] * x[11] + x[12] * x[12]
    return v2 > cp.v_max * cp.v_max or w2 > cp.w_max * cp.w_max


#: envs per chunk of the driver: each per-aircraft kernel is called once per substep
#: for the chunk's aircraft instead of once per env (its NamedTuple arguments are
#: copied per call); 1,024 envs x 7 UAVs ran ~1.17x faster with 8 than with 1
#: (benchmarks/README.md), while a chunk's state still fits the caches
_CHUNK = 8


@kernel
def _run_envs(
    e_start, e_stop, K, k0, clear_acc, mode, shadow, propagate, margins, cp, af, ap,
    aks, gp, codes, slots, gks, ul, gout, gvp, govks, ref, dp, wst, noise, pos, waddr,
    m, box, st, sens, residuals, Vd, q_cmd, w_cmd, w_dot_cmd, surfaces,
):  # fmt: skip
    """K substeps of envs [e_start, e_stop), in chunks of ``_CHUNK`` envs (see the
    module docstring for one substep); k0: index of the first substep in the command
    (attitude propagation); clear_acc: start the StepSummary accumulators anew.

    The driver's one entry, with the env loop in it: each compiled entry links,
    optimises and emits again the machine code of every kernel it calls, so a
    separate per-env kernel under it was one more copy of the whole driver to compile.
    """
    U, dt = cp.n_uavs, cp.dt
    if dp.turbulence:  # the K rows of noise of these envs' aircraft, drawn here
        refill_streams_k(waddr, noise, pos, K, e_start * U, e_stop * U)
    for c0 in range(e_start, e_stop, _CHUNK):
        c1 = min(c0 + _CHUNK, e_stop)
        if clear_acc:
            for i in range(c0 * U, c1 * U):
                st.acc_crashed[i] = False
                st.acc_arrived[i] = False
                st.acc_margin[i] = 0.0
        for kk in range(K):
            k = k0 + kk
            # guidance -> governor -> autopilot -> RK4: one call each for the chunk
            i0, i1 = c0 * U, c1 * U
            if mode == _MODE_GUIDANCE or shadow:
                # the shadow describes the baseline: no residuals, its own speed
                base = mode == _MODE_GUIDANCE
                G = cp.g_every
                a = -1  # each run of envs due a guidance step [a, e): one call
                for e in range(c0, c1 + 1):
                    due = e < c1 and st.steps[e] % G == 0
                    if due and a < 0:
                        a = e
                    elif not due and a >= 0:
                        guidance_step_k(
                            gp, codes, slots, sens, a * U, e * U, U, G * dt, gks,
                            residuals if base else st.zero_res, ul,
                            Vd if base else st.Vd_base, gout,
                        )  # fmt: skip
                        a = -1
                governor_step_k(
                    gvp, govks, i0, i1, dt, sens.Va, sens.x_w_n, gout.q_nd, gout.w_nd_d,
                    gout.w_nd_d_dot, ref,
                )  # fmt: skip
            else:
                guidance_waypoint_k(gks, i0, i1, sens.p_n, gout)
            if mode == _MODE_GUIDANCE:
                autopilot_step_k(
                    ap, aks, i0, i1, st.x, st.wind_n, ref.q_nr, ref.w_nr_r,
                    ref.w_nr_r_dot, gout.Vd, st.zero1, dt, st.delta_cmd,
                )  # fmt: skip
            elif mode == _MODE_SURFACES:
                for i in range(i0, i1):
                    d = st.delta_cmd[i]
                    for j in range(3):
                        d[j] = min(max(surfaces[i, j], -cp.delta_max), cp.delta_max)
                    d[3] = min(max(surfaces[i, 3], 0.0), 1.0)
            else:
                for i in range(i0, i1):
                    q = st.q_cmd_k[i]
                    if propagate:  # q_k = q_cmd (x) exp(w_cmd k dt), normalised
                        for j in range(3):
                            st.rv[i, j] = w_cmd[i, j] * (k * dt)
                        quat_from_rotvec_k(st.rv[i], q)
                        quat_multiply_k(q_cmd[i], q, q)
                        quat_normalize_k(q, q)
                    else:
                        for j in range(4):
                            q[j] = q_cmd[i, j]
                autopilot_step_k(
                    ap, aks, i0, i1, st.x, st.wind_n, st.q_cmd_k, w_cmd, w_dot_cmd, Vd,
                    st.zero1, dt, st.delta_cmd,
                )  # fmt: skip
            for i in range(i0, i1):
                new_arr = gks.arrived[i] and st.alive[i]
                st.new_arr[i] = new_arr
                # dead and newly arrived: frozen
                st.live[i] = st.alive[i] and not new_arr
                st.out_env[i] = False
                for j in range(13):
                    st.x_prev[i, j] = st.x[i, j]
            rk4_steps_k(
                af, i0, i1, st.live, st.x_prev, st.delta_cmd, st.wind_n, st.zero3, dt,
                st.rk4_work, st.x,
            )  # fmt: skip
            for i in range(i0, i1):
                if st.live[i] and _out_of_envelope(cp, st.x[i]):
                    st.out_env[i] = True
                    for j in range(13):
                        st.x[i, j] = st.x_prev[i, j]
            # swept collisions of the chunk's envs
            collisions_envs_k(
                m, c0, c1, U, st.x_prev[:, 0:3], st.x[:, 0:3], st.live, cp.dmin,
                cp.uav_collisions, st.col_kind, st.col_other, st.col_t, st.col_p,
            )  # fmt: skip
            for e in range(c0, c1):
                e0 = e * U
                # events of the env: collisions, arrivals, the envelope
                t_env = st.steps[e] * dt
                for u in range(U):
                    i = e0 + u
                    live = st.live[i]
                    crashed = live and st.col_kind[i] != COLLISION_NONE
                    if crashed:
                        st.kind[i] = st.col_kind[i]
                        st.other[i] = st.col_other[i]
                        st.t_hit[i] = t_env + st.col_t[i] * dt
                        for j in range(3):
                            st.x[i, j] = st.col_p[i, j]
                    elif live and st.out_env[i]:
                        crashed = True
                        st.kind[i] = CRASH_ENVELOPE
                        st.other[i] = -1
                        st.t_hit[i] = t_env + dt
                    st.alive[i] = live and not crashed
                    st.arrived[i] = st.arrived[i] or st.new_arr[i]
                    st.crashed_now[i] = crashed
                    st.arrived_now[i] = st.new_arr[i]
                    keep = st.alive[i] or crashed
                    for j in range(4):
                        st.delta[i, j] = st.delta_cmd[i, j] if keep else 0.0
                st.steps[e] += 1
                # wind for the next substep, with a low-passed airspeed
                for u in range(U):
                    i = e0 + u
                    st.Va_s[i] = st.Va_s[i] + cp.va_alpha * (sens.Va[i] - st.Va_s[i])
                    h = max(height_above_ground_k(m, st.x[i, 0:3]), 0.0)
                    if dp.turbulence:
                        dryden_update_k(dp, wst, i, dt, h, st.Va_s[i])
                        dryden_advance_k(wst, i, noise[i, pos[i]])
                        pos[i] += 1
                    dryden_wind_out_k(dp, wst, i, st.wind_n[i])
            # the sensors of the chunk's envs, searching where a guidance step is next
            # (bool(): flags typed as plain bool, as in reset's call from Python, so
            # both use one compiled _sense_envs; literals compiled a second, 9 s)
            hold, due_steps = bool(False), bool(True)  # noqa: UP018
            _sense_envs(c0, c1, cp, m, box, gks, st, sens, hold, due_steps)
            for e in range(c0, c1):  # the clearance margins at the sensed state
                e0 = e * U
                sl = slice(e0, e0 + U)
                for u in range(U):
                    i = e0 + u
                    st.acc_crashed[i] = st.acc_crashed[i] or st.crashed_now[i]
                    st.acc_arrived[i] = st.acc_arrived[i] or st.arrived_now[i]
                    if margins[0] > 0.0 and (st.alive[i] or st.crashed_now[i]):
                        # (sought within the margin: beyond it the term is 0)
                        wall = wall_clearance_k(m, st.x[i, 0:3], margins[0])
                        if not math.isfinite(wall):
                            wall = math.inf
                        d_uav = min_uav_distance_k(st.x[sl, 0:3], st.alive[sl], u)
                        viol = (
                            max(0.0, 1.0 - wall / margins[0])
                            + max(0.0, 1.0 - st.agl[i] / margins[1])
                            + max(0.0, 1.0 - d_uav / margins[2])
                        )
                        st.acc_margin[i] += viol * dt


_POOLS: dict[int, ThreadPoolExecutor] = {}  # by thread count
#: blocks of envs per thread in :func:`_over_envs` (dynamic scheduling): the last
#: block any thread takes is what the others may wait for; 1,024 envs x 7 UAVs on 2
#: threads waited ~3-7 % of a call with 1 block per thread, ~1-2 % with 16
_BLOCKS_PER_THREAD = 16


def n_threads() -> int:
    """Threads the driver uses: ``NUMBA_NUM_THREADS`` (default: the CPU count)."""
    return max(1, int(numba.config.NUMBA_NUM_THREADS))


def _over_envs(fn: Any, E: int, *args: Any) -> None:
    """``fn(e_start, e_stop, *args)`` over contiguous blocks of the E envs, in
    threads (the kernels release the GIL): up to :data:`_BLOCKS_PER_THREAD` blocks
    per thread of whole driver chunks (one even block per thread when there are
    fewer than two chunks per thread), taken in turn by whichever thread is free (so
    a thread slowed by the machine does not hold the others up). Env e runs in
    one thread, in a fixed order, and shares no mutable state with the others: its
    result does not depend on the thread count, the blocks or the batch."""
    T = min(n_threads(), E)
    if T <= 1 or E < 4:
        fn(0, E, *args)
        return
    pool = _POOLS.get(T)
    if pool is None:  # T - 1 workers: the calling thread works too
        pool = _POOLS[T] = ThreadPoolExecutor(T - 1, thread_name_prefix="uav-core")
    chunks = -(-E // _CHUNK)
    if chunks >= 2 * T:  # whole chunks, several per thread
        B = min(chunks, _BLOCKS_PER_THREAD * T)
        cuts = [min(E, _CHUNK * (chunks * b // B)) for b in range(B + 1)]
    else:  # too few chunks to balance: one even block per thread
        B = T
        cuts = [E * b // B for b in range(B + 1)]
    blocks = iter(range(B))  # next() on it is atomic under the GIL

    def work() -> None:
        for b in blocks:
            fn(cuts[b], cuts[b + 1], *args)

    futs = [pool.submit(work) for _ in range(T - 1)]
    work()
    for f in futs:
        f.result()


def _seed_sequence(s: Any) -> np.random.SeedSequence:
    if isinstance(s, np.random.SeedSequence):
        return s
    if isinstance(s, (int, np.integer)) and not isinstance(s, bool) and s >= 0:
        return np.random.SeedSequence(int(s))
    raise ValueError(f"seeds must be non-negative ints or SeedSequence, got {s!r}")


_NO_MARGINS = np.zeros(3)


class Simulator:
    """E envs x U UAVs, one compiled closed loop (see the module docstring).

    Args:
        world: the city (shared by all envs).
        n_envs: E.
        n_uavs: U per env.
        config: :class:`SimConfig` (default if None).

    Call :meth:`reset` (all envs) before :meth:`substep` / :meth:`run`.
    """

    def __init__(
        self,
        world: UrbanMap,
        n_envs: int,
        n_uavs: int,
        config: SimConfig | None = None,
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
        gc = cfg.guidance
        self._box = cfg.detection_box
        self._k_uav = min(cfg.uav_k, U - 1)
        self.guidance = SubsumptionGuidance(gc, n, cfg.layers)
        self.governor = ReferenceGovernor(gc, n)
        self.autopilot = Autopilot(cfg.airframe, n, cfg.autopilot)
        self.wind: Wind | None = None
        try:
            self._dt_trim = float(fw.trim(cfg.airframe, gc.Vd).delta[3])
        except ValueError:
            self._dt_trim = 0.5
        self._cp = CoreParams(
            n_uavs=U,
            dt=self.dt,
            detect_k=int(cfg.detect_k),
            uav_k=int(self._k_uav),
            has_buildings=world.n_buildings > 0,
            r_uav=float(gc.r_uav),
            proximity=float(
                gc.uav_sense_range
                if gc.uav_activation == "cpa" or "uav" in cfg.layers
                else gc.uav_proximity
            ),
            dmin=2.0 * float(cfg.r_uav_collision),
            uav_collisions=bool(cfg.uav_collisions and U > 1),
            va_alpha=self.dt / (cfg.wind_va_tau + self.dt),
            delta_max=float(cfg.airframe.delta_max),
            v_max=ENVELOPE_V_MAX,
            w_max=ENVELOPE_W_MAX,
            box_ground=bool(self.guidance.params.box_ground),
            roof_ground=bool(self.guidance.params.building_climb),
            g_every=int(cfg.guidance_every),
        )
        self._af = cfg.airframe.params
        R = self.n_residual_slots
        Vd_base = float(self.guidance.params.Vd)
        self._st = _core_state(E, U, int(cfg.detect_k), R, Vd_base)
        self._st.Va_s[:] = gc.Vd
        self._st.wind_n[:] = np.asarray(cfg.mean_wind_n)
        self._sens = _sensors(n, self.n_candidates)
        self._gout = GuidanceKernelOut.empty(n, len(self.layers))
        self._ref = Reference.empty(n)
        self._has_out = False  # guidance_out / reference describe the last substep
        self._zeros = {
            "Vd": np.full(n, float(gc.Vd)),  # read-only inputs of the driver
            "res": np.zeros((n, R, 3)),
            "n": np.zeros(n),
            "n4": np.zeros((n, 4)),
            "n3": np.zeros((n, 3)),
        }
        self._is_reset = False
        self._lazy: dict[str, Any] = {}
        #: optional callable run after every substep (recording): :meth:`run` then
        #: makes one compiled call per substep instead of one per call (slower), and
        #: every property describes the substep just done when it is called
        self.substep_hook: Any = None
        self._entry: Any = None  # see _driver
        self._last_margins: tuple[Any, FloatArray] | None = None  # _margins_array
        _compile_ahead.start(self)  # cold cache: the guidance compiles alongside

    def __getstate__(self) -> dict[str, Any]:
        state = dict(self.__dict__)
        state["_entry"] = None  # a compiled entry point; found again after unpickling
        state["_lazy"] = {}
        return state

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

    @staticmethod
    def _ro(a: NDArray) -> NDArray:
        v = a.view()
        v.setflags(write=False)
        return v

    @property
    def x(self) -> FloatArray:
        """(n, 13) state ``[p_n, v_b, q_nb, w_nb_b]`` (read-only view)."""
        return self._ro(self._st.x)

    @property
    def t(self) -> FloatArray:
        """(E,) sim time of each env since its reset [s]."""
        return self._st.steps * self.dt

    @property
    def steps(self) -> IntArray:
        """(E,) substeps of each env since its reset."""
        return self._ro(self._st.steps)

    @property
    def alive(self) -> BoolArray:
        """(n,) bool, neither crashed nor arrived."""
        return self._ro(self._st.alive)

    @property
    def arrived(self) -> BoolArray:
        """(n,) bool, reached the final waypoint (then frozen)."""
        return self._ro(self._st.arrived)

    @property
    def crashed(self) -> BoolArray:
        """(n,) bool, crashed (``collision_kind != COLLISION_NONE``)."""
        return self._st.kind != COLLISION_NONE

    @property
    def collision_kind(self) -> NDArray[np.int8]:
        """(n,) int8 ``world.COLLISION_*`` of the first collision, or
        :data:`CRASH_ENVELOPE` (0: none); names in :data:`CRASH_NAMES`."""
        return self._ro(self._st.kind)

    @property
    def collision_other(self) -> IntArray:
        """(n,) building index, or the other UAV's index **within its env** (u), -1."""
        return self._ro(self._st.other)

    @property
    def collision_time(self) -> FloatArray:
        """(n,) env time of the collision [s] (NaN if none)."""
        return self._ro(self._st.t_hit)

    @property
    def events_this_substep(self) -> SubstepEvents:
        """Newly crashed / newly arrived masks of the last substep (or reset: none)."""
        if "ev" not in self._lazy:
            st = self._st
            ev = SubstepEvents(st.crashed_now.copy(), st.arrived_now.copy())
            self._lazy["ev"] = ev
        return self._lazy["ev"]

    @property
    def wind_n(self) -> FloatArray:
        """(n, 3) total wind (mean + gust) at the current state, NED [m/s]; it is the
        wind held over the next substep."""
        return self._ro(self._st.wind_n)

    def kernel_arrays(self) -> KernelArrays:
        """The live state arrays themselves, for compiled readers (the observation
        builder): writable views of the simulator's own memory, valid until the next
        reset. Do not write them."""
        st = self._st
        return KernelArrays(
            st.x, st.wind_n, self._sens, st.agl, st.delta, st.alive, st.steps
        )

    @property
    def air(self) -> fw.AirData:
        """Air data of the current state in the current wind."""
        if "air" not in self._lazy:
            self._lazy["air"] = fw.air_data(self._st.x, self._st.wind_n)
        return self._lazy["air"]

    @property
    def v_n(self) -> FloatArray:
        """(n, 3) ground velocity in NED [m/s]."""
        return self._ro(self._sens.v_n)

    @property
    def q_nw(self) -> FloatArray:
        """(n, 4) wind-frame attitude (rotates w into n)."""
        if "q_nw" not in self._lazy:
            self._lazy["q_nw"], _ = fw.wind_frame(self._st.x, self._st.wind_n)
        return self._lazy["q_nw"]

    @property
    def agl(self) -> FloatArray:
        """(n,) height above the ground directly below [m]."""
        return self._ro(self._st.agl)

    @property
    def wall_clearance(self) -> FloatArray:
        """(n,) horizontal distance to the closest real wall of a building rising above
        the aircraft (PHYSICS §7.3) [m]; negative inside, inf if none."""
        if "wall" not in self._lazy:
            self._lazy["wall"] = self.world.wall_clearance(self._st.x[:, 0:3])
        return self._lazy["wall"]

    @property
    def uav_distance(self) -> FloatArray:
        """(n,) centre distance to the closest other live UAV of the same env [m]
        (inf if none or self dead)."""
        if "uavd" not in self._lazy:
            E, U = self.n_envs, self.n_uavs
            d = self.world.min_uav_distance(
                self._st.x[:, 0:3].reshape(E, U, 3), self._st.alive.reshape(E, U)
            )
            self._lazy["uavd"] = d.reshape(self.n)
        return self._lazy["uavd"]

    @property
    def obstacle(self) -> Obstacle:
        """Closest valid obstacle candidate of the current state (:class:`Obstacle`)."""
        if "obst" not in self._lazy:
            s = self._sens
            rel = s.p_o_n - s.p_n[:, None, :]
            d = np.hypot(rel[..., 0], rel[..., 1])
            d = np.where(s.valid, d, np.inf)
            j = np.argmin(d, axis=1)
            r = np.arange(self.n)
            dj = d[r, j]
            ok = np.isfinite(dj)
            self._lazy["obst"] = Obstacle(
                np.where(ok[:, None], s.p_o_n[r, j], s.p_n),
                dj,
                np.where(ok, s.obstacle_id[r, j], -1),
                np.where(ok, s.is_uav[r, j], False),
                ok,
            )
        return self._lazy["obst"]

    @property
    def sensors(self) -> GuidanceInput:
        """The sensor arrays of the current state, as given to the next guidance step
        (obstacle candidates ``(n, K', ...)``, see :attr:`n_candidates`; copies)."""
        if "inp" not in self._lazy:
            s = self._sens
            self._lazy["inp"] = GuidanceInput(
                dt=self.dt, **{f: getattr(s, f).copy() for f in Sensors._fields}
            )
        return self._lazy["inp"]

    @property
    def guidance_out(self) -> GuidanceOutput | None:
        """Guidance output of the last substep (None before it, or in the ``q_cmd`` /
        ``surfaces`` paths without ``shadow``; copies)."""
        if not self._has_out:
            return None
        if "gout" not in self._lazy:
            self._lazy["gout"] = self._gout.output(self.layers, copy=True)
        return self._lazy["gout"]

    def baseline_arrays(self) -> tuple[FloatArray, FloatArray, FloatArray, BoolArray]:
        """The live (q_nr, w_nr_r, Vd, activity) of the last substep's governor and
        guidance (no copies: valid until the next substep; do not write). Raises
        ``RuntimeError`` when there is none (see :attr:`guidance_out`)."""
        if not self._has_out:
            raise RuntimeError("no guidance output (before a substep, or bypassed)")
        return self._ref.q_nr, self._ref.w_nr_r, self._gout.Vd, self._gout.activity

    @property
    def reference(self) -> Reference | None:
        """Governor output of the last substep (None before it / when bypassed)."""
        if not self._has_out:
            return None
        if "ref" not in self._lazy:
            self._lazy["ref"] = Reference(*(a.copy() for a in self._ref))
        return self._lazy["ref"]

    @property
    def delta(self) -> FloatArray:
        """(n, 4) controls applied in the last substep."""
        return self._ro(self._st.delta)

    @property
    def wp_index(self) -> IntArray:
        """(n,) current waypoint index."""
        return self.guidance.kstate.wp_index.copy()

    @property
    def p_wp_n(self) -> FloatArray:
        """(n, 3) current waypoint [m]."""
        ks = self.guidance.kstate
        return ks.waypoints_n[np.arange(self.n), ks.wp_index].copy()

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
        cfg, E, U, n, st = self.config, self.n_envs, self.n_uavs, self.n, self._st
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
        x0f = x0.reshape(n, 13).copy()
        q = x0f[:, 6:10]
        x0f[:, 6:10] = q / np.linalg.norm(q, axis=1, keepdims=True)
        st.x[amask] = x0f[amask]
        if uav_mask is None:
            st.steps[envs] = 0
        st.alive[amask] = True
        st.arrived[amask] = False
        st.kind[amask] = COLLISION_NONE
        st.other[amask] = -1
        st.t_hit[amask] = np.nan
        st.delta[amask] = 0.0
        st.delta[amask, 3] = self._dt_trim
        st.crashed_now[:] = False
        st.arrived_now[:] = False

        # controllers
        mask_arg = None if amask.all() else amask
        if mask_arg is None:  # nothing of the last episode's guidance stays visible
            self._has_out = False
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
        Va0 = fw.air_data(st.x, mean).Va
        h0 = self.world.height_above_ground(st.x[:, 0:3])
        st.Va_s[amask] = Va0[amask]
        turb = cfg.dryden.turbulence
        if self.wind is None:
            self.wind = Wind(n, mean, cfg.dryden, rngs if turb else None)
            w = self.wind.reset(h=np.maximum(h0, 0.0), Va=st.Va_s)
        else:
            w = self.wind.reset(
                h=np.maximum(h0, 0.0),
                Va=st.Va_s,
                mask=amask,
                rngs=rngs if turb else None,
            )
        st.wind_n[amask] = w[amask]
        self._is_reset = True
        self._entry = None  # state arrays may have been replaced
        self._sense()

    def _sense(self) -> None:
        """Sensors of the current state (reset, and tests that set the state)."""
        st = self._st
        self._lazy = {}
        _over_envs(
            _sense_envs,
            self.n_envs,
            self._cp,
            self.world.arrays,
            self._box.params,
            self.guidance.kstate,
            st,
            self._sens,
            True,  # search every env
            False,
        )

    # ------------------------------------------------------------------ stepping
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
        self.run(1, residuals=residuals, q_cmd=q_cmd, Vd=Vd, surfaces=surfaces,
                 shadow=shadow)  # fmt: skip

    def run(
        self,
        steps: int,
        residuals: ArrayLike | None = None,
        q_cmd: Any = None,
        Vd: ArrayLike | None = None,
        surfaces: ArrayLike | None = None,
        shadow: bool = False,
        *,
        propagate: bool = False,
        margins: tuple[float, float, float] | None = None,
    ) -> StepSummary:
        """``steps`` substeps with the same controls, in one compiled call.

        Args: as :meth:`substep`, plus
            propagate: with ``q_cmd``, substep k of the call flies
                ``q (x) exp(w k dt)`` (the attitude command carried along by its rate
                feed-forward) instead of ``q`` itself.
            margins: ``(wall, agl, uav)`` clearance margins [m] for
                :attr:`StepSummary.margin`; None: no margin integral.

        Returns:
            :class:`StepSummary` of the call.
        """
        if not self._is_reset:
            raise RuntimeError("Simulator.substep called before reset")
        if sum(a is not None for a in (residuals, q_cmd, surfaces)) > 1:
            raise ValueError("give at most one of residuals, q_cmd, surfaces")
        K = int(steps)
        if K < 1:
            raise ValueError(f"steps must be >= 1, got {steps!r}")
        n, z = self.n, self._zeros
        Vd_arr = None if Vd is None else self._as_n(Vd, "Vd")
        res, qc, wc, wdc, surf = z["res"], z["n4"], z["n3"], z["n3"], z["n4"]
        if surfaces is not None:
            mode = _MODE_SURFACES
            surf = np.asarray(surfaces, np.float64)
            if surf.shape != (n, 4) or not np.all(np.isfinite(surf)):
                raise ValueError(f"surfaces must be finite with shape ({n}, 4)")
            surf = np.ascontiguousarray(surf)
        elif q_cmd is not None:
            mode = _MODE_ATTITUDE
            if hasattr(q_cmd, "w_dot"):
                qc, wc, wdc = q_cmd.q, q_cmd.w, q_cmd.w_dot
            else:
                qc, wc, wdc = q_cmd
            qc = self._rows(qc, 4, "q_cmd q")
            wc, wdc = self._rows(wc, 3, "q_cmd w"), self._rows(wdc, 3, "q_cmd w_dot")
            if not propagate:
                qc = qc / np.linalg.norm(qc, axis=-1, keepdims=True)
        else:
            mode = _MODE_GUIDANCE
            if residuals is not None:
                res = self._residuals(residuals)
        if Vd_arr is None:
            Vd_arr = z["Vd"]
        shadow = bool(shadow) and mode != _MODE_GUIDANCE
        marg = self._margins_array(margins)
        w = self.wind
        g, gv, ap = self.guidance, self.governor, self.autopilot
        hook = self.substep_hook
        calls = [(0, K)] if hook is None else [(k, 1) for k in range(K)]
        for k0, k_n in calls:
            w.prepare(k_n)  # the driver draws the noise (refill_streams_k)
            args = (
                k_n, k0, k0 == 0, mode, shadow, bool(propagate), marg, self._cp,
                self._af, ap.params, ap.state, g.params, g.codes, g.slots, g.kstate,
                g.user, self._gout, gv.params, gv.kstate, self._ref, w.kernel_params,
                w.state, w.noise, w.noise_pos, w.stream_addresses, self.world.arrays,
                self._box.params,
                self._st, self._sens, res, Vd_arr, qc, wc, wdc, surf,
            )  # fmt: skip
            _over_envs(self._driver(args), self.n_envs, *args)
            if hook is not None:
                self._has_out = mode == _MODE_GUIDANCE or shadow
                self._lazy = {}
                hook()
        st = self._st
        self._has_out = mode == _MODE_GUIDANCE or shadow
        self._lazy = {}
        return StepSummary(
            st.acc_crashed.copy(), st.acc_arrived.copy(), st.acc_margin.copy()
        )

    def _margins_array(self, margins: Any) -> FloatArray:
        """(3,) float64 margins for the driver (zeros: none), checked; the array of
        the last call again for the same tuple (the engine passes one per step)."""
        if margins is None:
            return _NO_MARGINS
        last = getattr(self, "_last_margins", None)  # (absent in older pickles)
        if last is not None and last[0] is margins and isinstance(margins, tuple):
            return last[1]
        self._last_margins = (margins, self._checked_margins(margins))
        return self._last_margins[1]

    @staticmethod
    def _checked_margins(margins: Any) -> FloatArray:
        try:
            marg = np.asarray([float(v) for v in margins], np.float64)
        except (TypeError, ValueError):
            marg = np.zeros(0)
        if marg.shape != (3,) or not np.all(marg > 0):
            raise ValueError(f"margins must be 3 numbers > 0, got {margins!r}")
        return marg

    def _driver(self, args: tuple) -> Any:
        """The compiled driver for these argument types.

        Numba's dispatcher spends ~60 us per call typing the ~200 arrays of the
        arguments (a third of a 7-UAV agent step). Their types cannot change between
        resets (every per-call array is made float64, C-contiguous, of a fixed
        dimension above; the state arrays are replaced only by a reset), so the first
        call after a reset goes through the dispatcher and later ones call the
        compiled entry point of the same overload directly.
        """
        if self._entry is None:
            _compile_ahead.wait(self)  # the driver's kernels: compiled or cached
            self._entry = entry_point(_run_envs, (0, 1, *args))
        return self._entry

    def _rows(self, a: Any, k: int, name: str) -> FloatArray:
        a = np.asarray(a, np.float64)
        try:
            a = np.ascontiguousarray(np.broadcast_to(a, (self.n, k)))
        except ValueError:
            raise ValueError(
                f"{name} must have shape ({self.n}, {k}), got {a.shape}"
            ) from None
        if not np.all(np.isfinite(a)):
            raise ValueError(f"{name} has non-finite values")
        return a

    def _residuals(self, residuals: ArrayLike) -> FloatArray:
        R, n = self.n_residual_slots, self.n
        r = np.asarray(residuals, np.float64)
        if R == 1 and r.shape == (n, 3):
            r = r[:, None, :]
        if r.shape != (n, R, 3):
            raise ValueError(f"residuals must have shape ({n}, {R}, 3), got {r.shape}")
        if not np.all(np.isfinite(r)):
            raise ValueError("residuals have non-finite values")
        return np.ascontiguousarray(r)

    def _as_n(self, v: ArrayLike, name: str) -> FloatArray:
        a = np.asarray(v, np.float64)
        try:
            a = np.broadcast_to(a, (self.n,)).copy()
        except ValueError:
            raise ValueError(f"{name} must be scalar or ({self.n},)") from None
        if not np.all(np.isfinite(a)):
            raise ValueError(f"{name} has non-finite values")
        return a
