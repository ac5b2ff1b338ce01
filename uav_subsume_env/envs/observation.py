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

from uav_subsume_env._jit import entry_point, kernel, kernel_inline
from uav_subsume_env.dynamics.fixedwing import air_data_k, q_bw_k
from uav_subsume_env.envs.core import _over_envs
from uav_subsume_env.rotations import (
    quat_conjugate_k,
    quat_multiply_k,
    quat_to_matrix_k,
    quat_to_rotvec_k,
)

__all__ = [
    "ObsField",
    "ObservationLayout",
    "ObservationBuilder",
    "ObsInputs",
    "observations_k",
    "make_layout",
    "neighbours",
    "REWARD_TERMS",
    "reward_terms_k",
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
ZERO3 = np.zeros(3)  # no gust (a global: a constant array of the kernels)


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


def neighbours(
    p_n: FloatArray, v_n: FloatArray, alive: BoolArray, n_envs: int, M: int
) -> tuple[FloatArray, BoolArray]:
    """The M nearest other live UAVs of the same env, closest first (the kernels of
    the observation's ``neighbour_rel`` and ``neighbour_mask``).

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
        np.ascontiguousarray(alive, np.bool_), U, m, order, dist,
        rel.reshape(n, M * 6), mask,
    )  # fmt: skip
    return rel, mask


@kernel_inline
def nearest_uavs_k(P, alive, U, i, m, order, dist):
    """The m nearest other live UAVs j of aircraft i's env (rows ``P[j, 0:3]`` the
    positions, env-major), sorted by squared distance, ties by j, into order (m,)
    (dist (m,) their squared distances); returns how many (<= m)."""
    e0 = (i // U) * U
    cnt = 0
    for jj in range(U):
        j = e0 + jj
        if j == i or not alive[j]:
            continue
        dx = P[j, 0] - P[i, 0]
        dy = P[j, 1] - P[i, 1]
        dz = P[j, 2] - P[i, 2]
        d = dx * dx + dy * dy + dz * dz
        k = cnt if cnt < m else m
        while k > 0 and d < dist[k - 1]:  # stable: equal d keeps lower j first
            if k < m:
                order[k] = order[k - 1]
                dist[k] = dist[k - 1]
            k -= 1
        if k < m:
            order[k] = j
            dist[k] = d
            cnt = min(cnt + 1, m)
    return cnt


@kernel_inline
def _neighbour_rows_k(P, V, i, cnt, M, order, out, r, c):
    """``out[r, c:c + 6 M]``: the neighbours ``order[:cnt]`` of aircraft i as
    [(p_j - p_i) S_REL, (v_j - v_i) S_VEL] (rows of P, V), zero padded to M.
    Returns the column after them."""
    for k in range(M):
        if k < cnt:
            j = order[k]
            for a in range(3):
                out[r, c + a] = (P[j, a] - P[i, a]) * S_REL
                out[r, c + 3 + a] = (V[j, a] - V[i, a]) * S_VEL
        else:
            for a in range(6):
                out[r, c + a] = 0.0
        c += 6
    return c


@kernel
def _neighbours_k(p_n, v_n, alive, U, m, order, dist, rel, mask):
    """:func:`neighbours` of every aircraft: rel (n, 6 M), mask (n, M) written."""
    M = mask.shape[1]
    for i in range(p_n.shape[0]):
        cnt = nearest_uavs_k(p_n, alive, U, i, m, order[i], dist[i])
        _neighbour_rows_k(p_n, v_n, i, cnt, M, order[i], rel, i, 0)
        for k in range(M):
            mask[i, k] = k < cnt


class ObsInputs(NamedTuple):
    """The live arrays of a core ``Simulator`` and the baseline reference shown, as
    :func:`observations_k` reads them (first axis n aircraft, env-major; E envs).

    Attributes:
        x: (n, 13) state; wind_n: (n, 3) wind [m/s]; sens: the simulator's
        :class:`~uav_subsume_env.guidance.Sensors`; agl: (n,) [m];
        waypoints_n: (n, W, 3), wp_index, wp_count: (n,) the guidance's waypoints;
        q_nr: (n, 4), w_nr_r: (n, 3), Vd: (n,), activity: (n, L) bool, the baseline
        reference shown to each UAV; steps: (E,) substeps since reset; plan:
        (n, W, 4) flight-plan rows; delta: (n, 4) last controls; alive: (n,) bool.
    """

    x: FloatArray
    wind_n: FloatArray
    sens: Any
    agl: FloatArray
    waypoints_n: FloatArray
    wp_index: NDArray[np.int64]
    wp_count: NDArray[np.int64]
    q_nr: FloatArray
    w_nr_r: FloatArray
    Vd: FloatArray
    activity: BoolArray
    steps: NDArray[np.int64]
    plan: FloatArray
    delta: FloatArray
    alive: BoolArray


class ObsWork(NamedTuple):
    """Per-aircraft scratch of :func:`observations_k` (n first): vr_b (n, 3),
    R (n, 3, 3), q (n, 2, 4), rv (n, 3), order (n, M) int64, dist (n, M)."""

    vr_b: FloatArray
    R: FloatArray
    q: FloatArray
    rv: FloatArray
    order: NDArray[np.int64]
    dist: FloatArray

    @classmethod
    def empty(cls, n: int, M: int) -> ObsWork:
        """Scratch for n aircraft and M neighbours."""
        z = np.zeros
        return cls(z((n, 3)), z((n, 3, 3)), z((n, 2, 4)), z((n, 3)),
                   z((n, max(M, 1)), np.int64), z((n, max(M, 1))))  # fmt: skip


@kernel_inline
def _put3(out, i, c, a, scale):
    out[i, c] = a[0] * scale
    out[i, c + 1] = a[1] * scale
    out[i, c + 2] = a[2] * scale
    return c + 3


@kernel
def observations_k(e_start, e_stop, inp, U, M, dt, time_limit, work, out):
    """The flat observation (the fields of :func:`make_layout`, in order) of every
    aircraft of envs [e_start, e_stop) (rows ``e_start U .. e_stop U``) into ``out``
    (n, D) (float32 or float64: rounded once, from the float64 values). ``inp``:
    :class:`ObsInputs`; U UAVs per env; M neighbours (the m = min(M, U - 1) nearest
    other live UAVs of the env, closest first, ties by index); dt the physics step and
    time_limit the episode length [s]; ``work``: :class:`ObsWork`. Returns the columns
    written per row (the layout's size when the two agree; 0 for no env)."""
    x, sens = inp.x, inp.sens
    K = sens.p_o_n.shape[1]
    W = inp.plan.shape[1]
    L = inp.activity.shape[1]
    m = min(M, U - 1) if U > 1 else 0
    c = 0
    for i in range(e_start * U, e_stop * U):
        xi = x[i]
        p = xi[0:3]
        v_n = sens.v_n[i]
        R, q2, rv = work.R[i], work.q[i], work.rv[i]
        Va, alpha, beta = air_data_k(xi, inp.wind_n[i], ZERO3, work.vr_b[i])
        quat_to_matrix_k(xi[6:10], R)  # R_b^n
        c = _put3(out, i, 0, p, S_POS)
        c = _put3(out, i, c, v_n, S_VEL)
        out[i, c] = Va * S_VEL
        out[i, c + 1] = alpha
        out[i, c + 2] = beta
        c += 3
        for col in range(2):  # attitude: R_b^n[:, 0], R_b^n[:, 1]
            for r in range(3):
                out[i, c] = R[r, col]
                c += 1
        c = _put3(out, i, c, xi[10:13], 1.0)
        out[i, c] = inp.agl[i] * S_AGL
        c += 1
        wp = inp.waypoints_n[i, inp.wp_index[i]]
        for k in range(3):
            out[i, c + k] = (wp[k] - p[k]) * S_POS
        c += 3
        out[i, c] = inp.wp_index[i] / max(W, 1)
        out[i, c + 1] = 1.0 if inp.wp_index[i] >= inp.wp_count[i] - 1 else 0.0
        c += 2
        for s in range(K):  # obstacle_rel
            ok = sens.valid[i, s]
            for k in range(3):
                rel_p = (sens.p_o_n[i, s, k] - p[k]) * S_REL
                rel_v = (sens.p_o_dot_n[i, s, k] - v_n[k]) * S_VEL
                out[i, c + k] = rel_p if ok else 0.0
                out[i, c + 3 + k] = rel_v if ok else 0.0
            c += 6
        for s in range(K):  # obstacle_flags
            out[i, c] = 1.0 if sens.valid[i, s] else 0.0
            out[i, c + 1] = 1.0 if sens.is_uav[i, s] else 0.0
            out[i, c + 2] = 1.0 if sens.in_box[i, s] else 0.0
            c += 3
        # neighbour_rel, neighbour_mask: the m nearest other live UAVs of the env
        order = work.order[i]
        P = sens.p_n
        cnt = nearest_uavs_k(P, inp.alive, U, i, m, order, work.dist[i]) if m else 0
        c = _neighbour_rows_k(P, sens.v_n, i, cnt, M, order, out, i, c)
        for k in range(M):
            out[i, c] = 1.0 if k < cnt else 0.0
            c += 1
        c = _put3(out, i, c, inp.wind_n[i], S_WIND)
        q_bw_k(alpha, beta, q2[0])  # baseline_attitude: rotvec(q_nw* (x) q_nr)
        quat_multiply_k(xi[6:10], q2[0], q2[0])  # q_nw = q_nb (x) q_bw
        quat_conjugate_k(q2[0], q2[1])
        quat_multiply_k(q2[1], inp.q_nr[i], q2[0])
        quat_to_rotvec_k(q2[0], rv)
        c = _put3(out, i, c, rv, 1.0)
        c = _put3(out, i, c, inp.w_nr_r[i], 1.0)
        out[i, c] = inp.Vd[i] * S_VEL
        c += 1
        for k in range(L):
            out[i, c] = 1.0 if inp.activity[i, k] else 0.0
            c += 1
        out[i, c] = inp.steps[i // U] * dt / time_limit
        c += 1
        c = _put3(out, i, c, p, S_POS)  # onboard_state
        c = _put3(out, i, c, xi[3:6], S_VEL)
        for k in range(4):
            out[i, c + k] = xi[6 + k]
        c += 4
        c = _put3(out, i, c, xi[10:13], 1.0)
        c = _put3(out, i, c, sens.vr_n[i], S_VEL)  # onboard_air
        c = _put3(out, i, c, sens.x_w_n[i], 1.0)
        for s in range(K):  # onboard_obstacles
            for k in range(3):
                out[i, c + k] = sens.p_o_n[i, s, k] * S_POS
                out[i, c + 3 + k] = sens.p_o_dot_n[i, s, k] * S_VEL
            out[i, c + 6] = sens.obstacle_id[i, s]
            out[i, c + 7] = 1.0 if sens.is_uav[i, s] else 0.0
            out[i, c + 8] = 1.0 if sens.valid[i, s] else 0.0
            out[i, c + 9] = 1.0 if sens.in_box[i, s] else 0.0
            out[i, c + 10] = sens.roof_D[i, s] * S_POS
            c += 11
        c = _put3(out, i, c, sens.p_g_n[i], S_POS)  # onboard_ground
        c = _put3(out, i, c, sens.p_g_dot_n[i], S_VEL)
        for w in range(W):  # flight_plan
            for k in range(4):
                out[i, c + k] = inp.plan[i, w, k] * S_POS
            c += 4
        for k in range(4):  # controls
            out[i, c + k] = inp.delta[i, k]
        c += 4
    return c


class ObservationBuilder:
    """Builds the flat observations of every aircraft of a ``Simulator`` in one
    compiled call (:func:`observations_k`, over blocks of envs in the driver's
    threads); the compiled entry point is looked up
    once per argument types (after a reset: the arrays may be new), not at each
    call (Numba's dispatcher would type ~30 arrays every time).

    Args:
        layout: the :class:`ObservationLayout` (its size is checked).
        n: aircraft; U: UAVs per env; M: neighbours; dtype: observation dtype.
    """

    def __init__(
        self, layout: ObservationLayout, n: int, U: int, M: int, dtype: Any
    ) -> None:
        self.layout, self.n, self.U, self.M = layout, int(n), int(U), int(M)
        self.dtype = np.dtype(dtype)
        self.work = ObsWork.empty(self.n, self.M)
        self._entry: Any = None

    def invalidate(self) -> None:
        """Look the entry point up again at the next call (after a reset)."""
        self._entry = None

    def __getstate__(self) -> dict[str, Any]:
        """Pickled without the compiled entry point (looked up again after)."""
        return {**self.__dict__, "_entry": None}

    def __call__(self, inp: ObsInputs, dt: float, time_limit: float) -> NDArray:
        """(n, D) observations in ``dtype``."""
        out = np.empty((self.n, self.layout.size), self.dtype)
        args = (inp, self.U, self.M, float(dt), float(time_limit), self.work, out)
        E = self.n // self.U
        if self._entry is None:  # the first call: one thread, the layout checked
            entry = entry_point(observations_k, (0, E, *args))
            D = entry(0, E, *args)
            if D != self.layout.size:  # the kernel and make_layout disagree: a bug
                raise RuntimeError(
                    f"observations_k wrote {D} columns, the layout has "
                    f"{self.layout.size}"
                )
            self._entry = entry
            return out
        _over_envs(self._entry, E, *args)  # blocks of envs in threads, as the driver
        return out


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


@kernel_inline
def reward_terms_k(
    d_before, d_after, switched, arrived, crashed, margin_s, effort, out
):
    """One aircraft's unweighted reward terms into ``out`` (len(REWARD_TERMS),):
    progress ``(d_before - d_after) / 100`` (distances to the waypoint current at the
    step start [m]), waypoint switched, arrived, crashed (0 / 1), the clearance
    violation [s], the effort and 1 (alive)."""
    out[0] = (d_before - d_after) / 100.0
    out[1] = 1.0 if switched else 0.0
    out[2] = 1.0 if arrived else 0.0
    out[3] = 1.0 if crashed else 0.0
    out[4] = margin_s
    out[5] = effort
    out[6] = 1.0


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
