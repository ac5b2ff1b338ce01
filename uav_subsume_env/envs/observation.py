"""Observation layout (named slices of one flat vector) and reward terms, batched.

Every observation entry is a physical quantity times a **power-of-two** scale (so that
scaling is exact in floating point and, with ``obs_dtype="float64"``, the onboard
slices reproduce the simulator's own float64 values bit for bit). Frames: NED (n),
body (b), wind (w). Shapes: n aircraft, K obstacle candidates, M neighbours,
W waypoints, L guidance layers.

The layout has two groups:

* **features** for learning: own state, attitude as the first two columns of
  ``R_b^n`` (continuous), rates, AGL, waypoint error, obstacle candidates and the
  nearest neighbours *relative* to the UAV, wind, the baseline's desired attitude
  relative to the current wind frame and the task activity, time.
* **onboard** data, what the flight computer holds (INS state with quaternion, flight
  plan, absolute obstacle returns with ids, ground point, last controls). The baseline
  policy (:class:`uav_subsume_env.agents.SubsumptionPolicy`) runs its own
  guidance + governor + autopilot from these, which is how it flies the ``surfaces``
  mode.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import NDArray

from uav_subsume_env._jit import kernel

__all__ = [
    "ObsField",
    "ObservationLayout",
    "ObsSources",
    "make_layout",
    "neighbours",
    "REWARD_TERMS",
    "reward_terms",
    "reward_weights",
    "clearance_violation",
]

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

# power-of-two scales
S_POS = 2.0**-10  # position: 1024 m -> 1
S_REL = 2.0**-8  # relative position: 256 m -> 1
S_VEL = 2.0**-6  # velocity: 64 m/s -> 1
S_AGL = 2.0**-8  # height: 256 m -> 1
S_WIND = 2.0**-4  # wind: 16 m/s -> 1


@dataclass(frozen=True, slots=True)
class ObsField:
    """One named slice: ``obs[slice] = scale * quantity`` (flattened, C order)."""

    name: str
    shape: tuple[int, ...]
    scale: float
    unit: str
    description: str
    group: str = "features"

    @property
    def size(self) -> int:
        """Number of entries."""
        return int(np.prod(self.shape, dtype=np.int64))


@dataclass(frozen=True, slots=True)
class ObservationLayout:
    """Flat observation vector as named slices.

    Attributes:
        fields: the slices in order.
        slices: ``{name: slice}`` into the flat vector.
        size: total length.
    """

    fields: tuple[ObsField, ...]
    slices: dict[str, slice] = field(init=False)
    size: int = field(init=False)

    def __post_init__(self) -> None:
        sl, i = {}, 0
        for f in self.fields:
            sl[f.name] = slice(i, i + f.size)
            i += f.size
        object.__setattr__(self, "slices", sl)
        object.__setattr__(self, "size", i)

    def field(self, name: str) -> ObsField:
        """The :class:`ObsField` called ``name``."""
        for f in self.fields:
            if f.name == name:
                return f
        raise KeyError(f"no observation slice {name!r}; have {list(self.slices)}")

    def get(self, obs: NDArray, name: str, *, physical: bool = True) -> FloatArray:
        """Slice ``name`` of ``obs`` (..., size), reshaped to (..., *shape), float64,
        divided by its scale when ``physical``."""
        f = self.field(name)
        a = np.asarray(obs)[..., self.slices[name]].astype(np.float64)
        a = a.reshape(a.shape[:-1] + f.shape)
        return a / f.scale if physical and f.scale != 1.0 else a

    def split(self, obs: NDArray, *, physical: bool = True) -> dict[str, FloatArray]:
        """All slices of ``obs`` as a dict (see :meth:`get`)."""
        return {f.name: self.get(obs, f.name, physical=physical) for f in self.fields}

    def table(self) -> str:
        """A reStructuredText table of the layout (for docs)."""
        rows = [("slice", "index", "shape", "scale", "unit", "content")]
        for f in self.fields:
            s = self.slices[f.name]
            sc = "1" if f.scale == 1.0 else f"2^{int(np.log2(f.scale))}"
            rows.append(
                (f.name, f"{s.start}:{s.stop}", str(f.shape), sc, f.unit, f.description)
            )
        w = [max(len(r[i]) for r in rows) for i in range(6)]
        line = "  ".join("=" * k for k in w)
        out = [line, "  ".join(c.ljust(k) for c, k in zip(rows[0], w)), line]
        out += ["  ".join(c.ljust(k) for c, k in zip(r, w)) for r in rows[1:]]
        return "\n".join(out + [line])


def make_layout(K: int, M: int, W: int, layers: tuple[str, ...]) -> ObservationLayout:
    """The observation layout for K obstacle candidates, M neighbours, W waypoints and
    the given guidance layers."""
    L = len(layers)
    F = ObsField
    on = "onboard"
    return ObservationLayout(
        (
            F("position", (3,), S_POS, "m", "p_n, NED position"),
            F("velocity", (3,), S_VEL, "m/s", "v_n, ground velocity, NED"),
            F("airspeed", (1,), S_VEL, "m/s", "V_a"),
            F("aero_angles", (2,), 1.0, "rad", "alpha, beta"),
            F("attitude", (6,), 1.0, "-", "R_b^n[:, 0], R_b^n[:, 1]: body x, y in NED"),
            F("rates", (3,), 1.0, "rad/s", "w_nb^b, body rates"),
            F("agl", (1,), S_AGL, "m", "height above the ground below"),
            F("waypoint_error", (3,), S_POS, "m", "p_wp - p_n, NED"),
            F("waypoint_progress", (2,), 1.0, "-", "wp index / W, 1 if final"),
            F(
                "obstacle_rel",
                (K, 6),
                1.0,
                "m, m/s",
                "per candidate: (p_o - p_n) * 2^-8, (p_o_dot - v_n) * 2^-6, NED",
            ),
            F(
                "obstacle_flags",
                (K, 3),
                1.0,
                "-",
                "per candidate: valid, is_uav, in_box",
            ),
            F(
                "neighbour_rel",
                (M, 6),
                1.0,
                "m, m/s",
                "nearest live UAVs: (p_j - p_n) * 2^-8, (v_j - v_n) * 2^-6",
            ),
            F("neighbour_mask", (M,), 1.0, "-", "1 where a neighbour is present"),
            F("wind", (3,), S_WIND, "m/s", "wind estimate (mean + gust), NED"),
            F(
                "baseline_attitude",
                (3,),
                1.0,
                "rad",
                "rotation vector of q_w,r: baseline reference in the wind frame",
            ),
            F("baseline_rate", (3,), 1.0, "rad/s", "w_nr^r, baseline reference rate"),
            F("baseline_speed", (1,), S_VEL, "m/s", "V_d, baseline desired airspeed"),
            F(
                "activity",
                (L,),
                1.0,
                "-",
                "task activity, one per layer: " + ", ".join(layers),
            ),
            F("time", (1,), 1.0, "-", "t / time_limit"),
            F(
                "onboard_state",
                (13,),
                1.0,
                "SI",
                "x = [p_n * 2^-10, v_b * 2^-6, q_nb, w_nb^b]",
                on,
            ),
            F(
                "onboard_air",
                (6,),
                1.0,
                "m/s, -",
                "vr_n * 2^-6 (air-relative velocity), x_w^n",
                on,
            ),
            F(
                "onboard_obstacles",
                (K, 11),
                1.0,
                "SI",
                "per candidate: p_o_n * 2^-10, p_o_dot_n * 2^-6, id, is_uav, valid, "
                "in_box, roof_D * 2^-10",
                on,
            ),
            F(
                "onboard_ground",
                (6,),
                1.0,
                "m, m/s",
                "p_g_n * 2^-10, p_g_dot_n * 2^-6",
                on,
            ),
            F(
                "flight_plan",
                (W, 4),
                1.0,
                "m",
                "waypoints p_wp * 2^-10 and switch radius * 2^-10 (0: padding)",
                on,
            ),
            F(
                "controls",
                (4,),
                1.0,
                "rad, -",
                "last delta_e, delta_a, delta_r, delta_t",
                on,
            ),
        )
    )


class ObsSources(NamedTuple):
    """Arrays the observation is built from; first axis = aircraft (n).

    Attributes:
        x: (n, 13) state.
        v_n: (n, 3) ground velocity [m/s].
        vr_n: (n, 3) air-relative velocity [m/s].
        Va: (n,), alpha: (n,), beta: (n,) air data [m/s, rad, rad].
        x_w_n: (n, 3) wind-frame x axis.
        q_nw: (n, 4) wind frame.
        wind_n: (n, 3) wind [m/s].
        agl: (n,) height above ground [m].
        p_wp_n: (n, 3) current waypoint [m]; wp_index: (n,) int; wp_count: (n,) int.
        p_o_n, p_o_dot_n: (n, K, 3); obstacle_id: (n, K) int; is_uav, valid, in_box:
            (n, K) bool; roof_D: (n, K) roof NED D [m] (``NO_ROOF`` if none).
            Obstacle candidates as guidance will see them next substep.
        p_g_n, p_g_dot_n: (n, 3) ground point and its velocity.
        q_nr: (n, 4) baseline reference; w_nr_r: (n, 3); Vd: (n,).
        activity: (n, L) bool.
        t_frac: (n,) time / time_limit.
        plan: (n, W, 4) [p_wp (3), R_sw] per waypoint (R_sw = 0 padding).
        delta: (n, 4) last controls.
        nb_rel: (n, M, 6) neighbour relative pos/vel (already scaled);
        nb_mask: (n, M) bool.
    """

    x: FloatArray
    v_n: FloatArray
    vr_n: FloatArray
    Va: FloatArray
    alpha: FloatArray
    beta: FloatArray
    x_w_n: FloatArray
    q_nw: FloatArray
    wind_n: FloatArray
    agl: FloatArray
    p_wp_n: FloatArray
    wp_index: NDArray[np.int64]
    wp_count: NDArray[np.int64]
    p_o_n: FloatArray
    p_o_dot_n: FloatArray
    obstacle_id: NDArray[np.int64]
    is_uav: BoolArray
    valid: BoolArray
    in_box: BoolArray
    roof_D: FloatArray
    p_g_n: FloatArray
    p_g_dot_n: FloatArray
    q_nr: FloatArray
    w_nr_r: FloatArray
    Vd: FloatArray
    activity: BoolArray
    t_frac: FloatArray
    plan: FloatArray
    delta: FloatArray
    nb_rel: FloatArray
    nb_mask: BoolArray


def neighbours(
    p_n: FloatArray, v_n: FloatArray, alive: BoolArray, n_envs: int, M: int
) -> tuple[FloatArray, BoolArray]:
    """The M nearest other live UAVs of the same env, closest first.

    Args:
        p_n, v_n: (n, 3) positions [m] and ground velocities [m/s], env-major.
        alive: (n,) bool.
        n_envs: E (n = E * U).
        M: neighbours kept.

    Returns:
        ``rel (n, M, 6)`` = [(p_j - p_i) * 2^-8, (v_j - v_i) * 2^-6], zero padded, and
        ``mask (n, M)``.
    """
    n = p_n.shape[0]
    U = n // n_envs
    rel = np.zeros((n, M, 6))
    mask = np.zeros((n, M), bool)
    if M == 0 or U < 2:
        return rel, mask
    m = min(M, U - 1)
    order = np.empty((n, m), np.int64)
    dist = np.empty((n, m))
    _neighbours_k(
        np.ascontiguousarray(p_n, np.float64), np.ascontiguousarray(v_n, np.float64),
        np.ascontiguousarray(alive, np.bool_), U, m, order, dist, rel, mask,
    )  # fmt: skip
    return rel, mask


@kernel
def _neighbours_k(p_n, v_n, alive, U, m, order, dist, rel, mask):
    """Per aircraft i: the m nearest other live UAVs j of its env (sorted by squared
    distance, ties by j), ``rel[i, k] = [(p_j - p_i) S_REL, (v_j - v_i) S_VEL]``;
    order, dist (n, m) scratch; rel, mask zeroed by the caller."""
    for i in range(p_n.shape[0]):
        e0 = (i // U) * U
        cnt = 0
        for jj in range(U):
            j = e0 + jj
            if j == i or not alive[j]:
                continue
            dx = p_n[j, 0] - p_n[i, 0]
            dy = p_n[j, 1] - p_n[i, 1]
            dz = p_n[j, 2] - p_n[i, 2]
            d = dx * dx + dy * dy + dz * dz
            k = cnt if cnt < m else m
            while k > 0 and d < dist[i, k - 1]:  # stable: equal d keeps lower j first
                if k < m:
                    order[i, k] = order[i, k - 1]
                    dist[i, k] = dist[i, k - 1]
                k -= 1
            if k < m:
                order[i, k] = j
                dist[i, k] = d
                cnt = min(cnt + 1, m)
        for k in range(cnt):
            j = order[i, k]
            for a in range(3):
                rel[i, k, a] = (p_n[j, a] - p_n[i, a]) * S_REL
                rel[i, k, 3 + a] = (v_n[j, a] - v_n[i, a]) * S_VEL
            mask[i, k] = True


def sim_sources(
    sim: Any,
    n_envs: int,
    n_neighbours: int,
    plan: FloatArray,
    time_limit: float,
    q_nr: FloatArray,
    w_nr_r: FloatArray,
    Vd: FloatArray,
    activity: NDArray[np.bool_],
) -> ObsSources:
    """Observation sources from a core ``Simulator``'s read-only views.

    One copy for the PettingZoo env and the SB3 vector env; the baseline's reference
    (``q_nr`` (n, 4), ``w_nr_r`` (n, 3), ``Vd`` (n,), ``activity`` (n, L)) is passed in
    because each front end decides what it shows right after a reset.

    Args:
        sim: the ``envs.core.Simulator`` (E = ``n_envs`` envs, env-major).
        n_envs: number of envs in the batch.
        n_neighbours: neighbours per UAV in the observation.
        plan: the flight-plan rows of the layout.
        time_limit: episode length [s] (for the time fraction).
        q_nr, w_nr_r, Vd, activity: the baseline reference shown to each UAV.

    Returns:
        :class:`ObsSources` for all n aircraft.
    """
    inp, air = sim.sensors, sim.air
    nb_rel, nb_mask = neighbours(inp.p_n, inp.v_n, sim.alive, n_envs, n_neighbours)
    ks = sim.guidance.kstate  # read only: no public copy of the whole guidance state
    return ObsSources(
        x=sim.x,
        v_n=inp.v_n,
        vr_n=inp.vr_n,
        Va=air.Va,
        alpha=air.alpha,
        beta=air.beta,
        x_w_n=inp.x_w_n,
        q_nw=sim.q_nw,
        wind_n=sim.wind_n,
        agl=sim.agl,
        p_wp_n=sim.p_wp_n,
        wp_index=ks.wp_index.copy(),
        wp_count=ks.wp_count.copy(),
        p_o_n=inp.p_o_n,
        p_o_dot_n=inp.p_o_dot_n,
        obstacle_id=inp.obstacle_id,
        is_uav=inp.is_uav,
        valid=inp.valid,
        in_box=inp.in_box,
        roof_D=inp.roof_D,
        p_g_n=inp.p_g_n,
        p_g_dot_n=inp.p_g_dot_n,
        q_nr=q_nr,
        w_nr_r=w_nr_r,
        Vd=Vd,
        activity=activity,
        t_frac=np.repeat(sim.t / time_limit, sim.n // n_envs),
        plan=plan,
        delta=sim.delta,
        nb_rel=nb_rel,
        nb_mask=nb_mask,
    )


def build_observations(
    layout: ObservationLayout, src: ObsSources, dtype: type
) -> NDArray:
    """Flat observations (n, layout.size) from the sources, in ``dtype``."""
    from uav_subsume_env.rotations import (
        quat_conjugate,
        quat_multiply,
        quat_to_matrix,
        quat_to_rotvec,
    )

    x = src.x
    n = x.shape[0]
    p = x[:, 0:3]
    R = quat_to_matrix(x[:, 6:10])  # R_b^n
    W = src.plan.shape[1]
    prog = np.stack(
        [
            src.wp_index / max(W, 1),
            (src.wp_index >= src.wp_count - 1).astype(np.float64),
        ],
        axis=1,
    )
    rel = np.concatenate(
        [(src.p_o_n - p[:, None]) * S_REL, (src.p_o_dot_n - src.v_n[:, None]) * S_VEL],
        axis=-1,
    )
    rel = np.where(src.valid[..., None], rel, 0.0)
    flags = np.stack([src.valid, src.is_uav, src.in_box], axis=-1).astype(np.float64)
    q_wr = quat_multiply(quat_conjugate(src.q_nw), src.q_nr)
    onboard_state = np.concatenate(
        [p * S_POS, x[:, 3:6] * S_VEL, x[:, 6:10], x[:, 10:13]], axis=1
    )
    ob = np.concatenate(
        [
            src.p_o_n * S_POS,
            src.p_o_dot_n * S_VEL,
            src.obstacle_id[..., None].astype(np.float64),
            flags[..., 1:2],
            flags[..., 0:1],
            flags[..., 2:3],
            src.roof_D[..., None] * S_POS,
        ],
        axis=-1,
    )
    parts = [
        p * S_POS,
        src.v_n * S_VEL,
        src.Va[:, None] * S_VEL,
        np.stack([src.alpha, src.beta], axis=1),
        R[:, :, 0],
        R[:, :, 1],
        x[:, 10:13],
        src.agl[:, None] * S_AGL,
        (src.p_wp_n - p) * S_POS,
        prog,
        rel.reshape(n, -1),
        flags.reshape(n, -1),
        src.nb_rel.reshape(n, -1),
        src.nb_mask.astype(np.float64),
        src.wind_n * S_WIND,
        quat_to_rotvec(q_wr),
        src.w_nr_r,
        src.Vd[:, None] * S_VEL,
        src.activity.astype(np.float64),
        src.t_frac[:, None],
        onboard_state,
        np.concatenate([src.vr_n * S_VEL, src.x_w_n], axis=1),
        ob.reshape(n, -1),
        np.concatenate([src.p_g_n * S_POS, src.p_g_dot_n * S_VEL], axis=1),
        (src.plan * S_POS).reshape(n, -1),
        src.delta,
    ]
    out = np.concatenate(parts, axis=1)
    assert out.shape[1] == layout.size, (out.shape, layout.size)
    return out.astype(dtype, copy=False)


# ------------------------------------------------------------------------- rewards

#: Reward term names, in the order of ``infos[agent]["reward_terms"]``.
REWARD_TERMS: tuple[str, ...] = (
    "progress",
    "waypoint",
    "arrival",
    "collision",
    "clearance",
    "effort",
    "alive",
)


def reward_terms(
    dist_before: FloatArray,
    dist_after: FloatArray,
    switched: BoolArray,
    arrived: BoolArray,
    crashed: BoolArray,
    margin_seconds: FloatArray,
    effort: FloatArray,
) -> FloatArray:
    """Unweighted reward terms (n, len(REWARD_TERMS)) for one agent step.

    Args:
        dist_before, dist_after: (n,) distance to the waypoint that was current at the
            start of the step, before and after [m].
        switched: (n,) an intermediate waypoint was switched this step.
        arrived: (n,) the final waypoint was reached this step.
        crashed: (n,) crashed this step.
        margin_seconds: (n,) accumulated clearance violation [s].
        effort: (n,) squared norm of the normalised action.
    """
    n = dist_before.shape[0]
    return np.stack(
        [
            (dist_before - dist_after) / 100.0,
            switched.astype(np.float64),
            arrived.astype(np.float64),
            crashed.astype(np.float64),
            margin_seconds,
            effort,
            np.ones(n),
        ],
        axis=1,
    )


def reward_weights(rewards) -> FloatArray:
    """(len(REWARD_TERMS),) weights of a :class:`~.scenario.RewardConfig`, in order."""
    return np.array([getattr(rewards, t) for t in REWARD_TERMS], dtype=np.float64)


def clearance_violation(
    wall_clearance: FloatArray, agl: FloatArray, uav_distance: FloatArray, rewards
) -> FloatArray:
    """(n,) depth-weighted margin violation of one substep (``clearance`` term rate).

    ``max(0, 1 - d / margin)`` summed over the building-wall clearance, the AGL and the
    UAV separation (margins of the :class:`~.scenario.RewardConfig` ``rewards``); an
    infinite / NaN wall clearance (no building) counts as none.
    """
    wall = np.where(np.isfinite(wall_clearance), wall_clearance, np.inf)
    return (
        np.maximum(0.0, 1.0 - wall / rewards.clearance_margin)
        + np.maximum(0.0, 1.0 - agl / rewards.agl_margin)
        + np.maximum(0.0, 1.0 - uav_distance / rewards.separation_margin)
    )
