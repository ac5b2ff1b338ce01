"""Record the guidance golden set from the numpy engine (run once, before the rewrite).

    PYTHONPATH=/path/to/numpy-engine-checkout python tests/golden/record_guidance.py

1,000 random aircraft (seed 20261218): own state, air data, K = 4 obstacle candidates
(buildings and UAVs, with valid / in_box masks, latched or not), ground points, a
random frame a (q_na, w_na_a) and random guidance state (waypoints, latch, ground
hysteresis, wind / rate / residual filters). One call of each task layer
(``waypoint_task``, ``waypoint_switch``, ``collision_task`` under five configs and
with the point-box fallback, ``detection_box``, ``ground_task``, ``wind_task``,
``residual_task``, ``clip_rotvec``), ``compose`` for three layer lists (the default,
one residual slot, two slots) and ``paper_literal``, ``eq18_19``, one
``SubsumptionGuidance`` call and one ``ReferenceGovernor`` call from random state,
the filters (``filter_coefficients``, ``filter_step``, ``StateVariableFilter``), and a
30-call closed sequence (64 aircraft: positions advance, latches / filters / waypoints
evolve) of guidance + governor for the default layers, the residual slots with the
``"difference"`` rate, and ``paper_literal``. Inputs are regenerated from the seed
(a fingerprint is stored); outputs go to tests/golden/guidance.npz.

``outputs(G)`` takes the ``uav_subsume_env.guidance`` package, so the same calls run
on the numpy engine (recording) and on the compiled one (tests/golden/
test_golden_guidance.py).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

N = 1000  # aircraft for the single calls
K = 4  # obstacle candidates
W = 3  # waypoints
N_SEQ = 16  # aircraft in the sequences
T_SEQ = 30  # calls in a sequence
DT = 0.01
SEED = 20261218

RES1 = ("waypoint", "residual", "collision", "ground", "wind")
RES2 = ("residual_a", "waypoint", "collision", "residual_b", "ground", "wind")


def _unit(x: np.ndarray) -> np.ndarray:
    return x / np.linalg.norm(x, axis=-1, keepdims=True)


def _small_quat(rng, n, scale):
    """Unit quaternions of random axis and angle ~ scale, eta > 0."""
    rv = rng.normal(size=(n, 3)) * scale
    ang = np.linalg.norm(rv, axis=1, keepdims=True)
    ax = rv / np.maximum(ang, 1e-300)
    return np.concatenate([np.cos(ang / 2), np.sin(ang / 2) * ax], axis=1)


def inputs(n: int = N, seed: int = SEED) -> dict[str, np.ndarray]:
    """Random sensors, frames and states for n aircraft (plain arrays)."""
    rng = np.random.default_rng(seed)
    d: dict[str, np.ndarray] = {}
    p = np.empty((n, 3))
    p[:, :2] = rng.uniform(-2000.0, 2000.0, (n, 2))
    p[:, 2] = -rng.uniform(5.0, 300.0, n)
    p[: n // 20, 2] = -rng.uniform(0.0, 2.0, n // 20)  # on the ground
    head = rng.uniform(-math.pi, math.pi, n)
    gam = rng.normal(0.0, 0.15, n)
    V = rng.uniform(15.0, 60.0, n)
    v = np.stack(
        [
            V * np.cos(gam) * np.cos(head),
            V * np.cos(gam) * np.sin(head),
            -V * np.sin(gam),
        ],
        axis=1,
    )
    v[:10] = 0.0  # standing still
    v[10:20] = [0.0, 0.0, 30.0]  # vertical dive
    wind = rng.normal(0.0, 5.0, (n, 3)) * [1.0, 1.0, 0.2]
    wind[20:60] = 0.0
    vr = v - wind + rng.normal(0.0, 0.3, (n, 3))
    Va = np.linalg.norm(vr, axis=1) * rng.uniform(0.95, 1.05, n)
    x_w = vr / np.maximum(np.linalg.norm(vr, axis=1, keepdims=True), 1e-9)
    x_w[:10] = [1.0, 0.0, 0.0]
    x_w[60:70] = [0.0, 0.0, 1.0]  # vertical air velocity: box y falls back to e2
    d.update(p_n=p, v_n=v, Va=Va, x_w_n=x_w, wind_n=wind, vr_n=vr)

    # obstacles: ahead of the aircraft in a cone, some abeam / behind / far
    dirv = _unit(np.where(np.linalg.norm(v, axis=1, keepdims=True) > 0, v, [0, 1.0, 0]))
    rng_d = rng.uniform(2.0, 320.0, (n, K))
    rng_d[:, 3] = rng.uniform(100.0, 2000.0, n)  # far candidates
    lat = rng.normal(0.0, 25.0, (n, K, 3))
    p_o = p[:, None, :] + dirv[:, None, :] * rng_d[..., None] + lat
    behind = rng.random((n, K)) < 0.15
    p_o = np.where(behind[..., None], 2.0 * p[:, None, :] - p_o, p_o)
    is_uav = rng.random((n, K)) < 0.35
    p_o_dot = np.where(
        is_uav[..., None],
        rng.normal(0.0, 30.0, (n, K, 3)) * [1.0, 1.0, 0.1],
        rng.normal(0.0, 10.0, (n, K, 3)) * [1.0, 1.0, 0.0],
    )
    p_o_dot[rng.random((n, K)) < 0.2] = 0.0
    ids = rng.integers(0, 6, (n, K))
    valid = rng.random((n, K)) < 0.85
    in_box = (rng.random((n, K)) < 0.6) & valid
    in_box[rng.random((n, K)) < 0.05] = True  # in_box on padding: masked by valid
    d.update(
        p_o_n=p_o, p_o_dot_n=p_o_dot, obstacle_id=ids, is_uav=is_uav,
        valid=valid, in_box=in_box,
    )  # fmt: skip
    p_g = p.copy()
    p_g[:, :2] += rng.normal(0.0, 5.0, (n, 2))
    p_g[:, 2] = rng.uniform(-30.0, 0.0, n)
    p_g_dot = rng.normal(0.0, 5.0, (n, 3))
    d.update(p_g_n=p_g, p_g_dot_n=p_g_dot)

    # a frame a: random attitude (some the identity), random rate
    q_na = _unit(rng.normal(size=(n, 4)))
    q_na[:100] = [1.0, 0.0, 0.0, 0.0]
    q_na[100:300] = _small_quat(rng, 200, 0.3)
    w_na = rng.normal(0.0, 0.3, (n, 3))
    w_na[:50] = 0.0
    d.update(q_na=q_na, w_na_a=w_na)

    # waypoints (around the aircraft, some inside their radius)
    wp = p[:, None, :] + rng.normal(0.0, 600.0, (n, W, 3)) * [1.0, 1.0, 0.2]
    close = rng.random((n, W)) < 0.3
    wp = np.where(
        close[..., None], p[:, None, :] + rng.normal(0.0, 60.0, (n, W, 3)), wp
    )
    count = rng.integers(0, W + 1, n)
    count[:500] = W
    index = np.minimum(rng.integers(0, W, n), np.maximum(count - 1, 0))
    arrived = rng.random(n) < 0.1
    d.update(wp=wp, wp_count=count, wp_index=index, wp_arrived=arrived)

    # collision latch: half on a candidate (its id and kind), some on a gone id
    k_l = rng.integers(0, K, n)
    r = np.arange(n)
    latch_id = np.where(rng.random(n) < 0.5, ids[r, k_l], -1)
    latch_id[rng.random(n) < 0.05] = 17  # not among the candidates
    latch_uav = np.where(latch_id == ids[r, k_l], is_uav[r, k_l], rng.random(n) < 0.3)
    latch_uav = latch_uav & (latch_id >= 0)
    latch_sign = np.where(latch_id >= 0, np.where(rng.random(n) < 0.5, -1.0, 1.0), 0.0)
    d.update(latch_id=latch_id, latch_is_uav=latch_uav, latch_sign=latch_sign)
    d["ground_on"] = rng.random(n) < 0.3

    # filters: wind (on q_hd), rate (w_nd_d), residual slots; some fresh
    d["wind_x"] = _small_quat(rng, n, 0.2) * rng.uniform(0.98, 1.02, (n, 1))
    d["wind_x_dot"] = rng.normal(0.0, 0.05, (n, 4))
    d["wind_init"] = rng.random(n) < 0.3
    d["w_x"] = rng.normal(0.0, 0.3, (n, 3))
    d["w_x_dot"] = rng.normal(0.0, 0.5, (n, 3))
    d["w_init"] = rng.random(n) < 0.3
    d["q_prev"] = _unit(rng.normal(size=(n, 4)))
    for s in range(2):
        d[f"res{s}_q_prev"] = _small_quat(rng, n, 0.3)
        d[f"res{s}_x"] = rng.normal(0.0, 0.3, (n, 3))
        d[f"res{s}_x_dot"] = rng.normal(0.0, 0.5, (n, 3))
        d[f"res{s}_init"] = rng.random(n) < 0.3
        rv = rng.normal(0.0, 0.3, (n, 3))
        rv[rng.random(n) < 0.25] = 0.0
        rv[rng.random(n) < 0.1] *= 10.0  # above the 30 deg clip
        d[f"rv{s}"] = rv
    d["Vd"] = rng.uniform(30.0, 70.0, n)

    # governor state
    d["g_chi"] = rng.uniform(-math.pi, math.pi, n)
    d["g_gamma"] = rng.uniform(-0.5, 0.5, n)
    d["g_turn"] = rng.choice([-1.0, 0.0, 1.0], n)
    d["g_mu_cmd"] = rng.uniform(-1.0, 1.0, n)
    d["g_mu_x"] = rng.uniform(-1.0, 1.0, (n, 1))
    d["g_mu_x_dot"] = rng.normal(0.0, 0.5, (n, 1))
    d["g_mu_init"] = np.zeros(n, bool)
    d["g_w_x"] = rng.normal(0.0, 0.3, (n, 3))
    d["g_w_x_dot"] = rng.normal(0.0, 0.5, (n, 3))
    d["g_w_init"] = rng.random(n) < 0.2
    d["g_q_prev"] = _unit(rng.normal(size=(n, 4)))
    d["g_init"] = rng.random(n) < 0.2
    d["q_nd"] = _unit(rng.normal(size=(n, 4)))
    d["w_nd_d"] = rng.normal(0.0, 0.4, (n, 3))
    d["w_nd_d_dot"] = rng.normal(0.0, 1.0, (n, 3))

    # eq18_19 and filters
    for j in range(4):
        d[f"eq_q{j}"] = _unit(rng.normal(size=(n, 4)))
        d[f"eq_w{j}"] = rng.normal(0.0, 0.5, (n, 3))
    d["f_x"] = rng.normal(size=(n, 3))
    d["f_x_dot"] = rng.normal(size=(n, 3))
    d["f_init"] = rng.random(n) < 0.2
    d["f_u"] = rng.normal(size=(n, 3))
    d["f_seq"] = rng.normal(size=(40, 8, 2)).cumsum(axis=0) * 0.1
    return d


# ----------------------------------------------------------------------- builders


def guidance_input(G, d: dict, n: int, full: bool = True, in_box: bool = True):
    """A GuidanceInput of the first n aircraft; ``full=False`` leaves the optional
    wind, vr and ground fields None (the defaults path)."""
    kw = dict(
        p_o_n=d["p_o_n"][:n], p_o_dot_n=d["p_o_dot_n"][:n],
        obstacle_id=d["obstacle_id"][:n], is_uav=d["is_uav"][:n],
        valid=d["valid"][:n], in_box=d["in_box"][:n] if in_box else None,
    )  # fmt: skip
    if full:
        kw.update(
            wind_n=d["wind_n"][:n], vr_n=d["vr_n"][:n],
            p_g_n=d["p_g_n"][:n], p_g_dot_n=d["p_g_dot_n"][:n],
        )  # fmt: skip
    return G.GuidanceInput(
        d["p_n"][:n], d["v_n"][:n], d["Va"][:n], d["x_w_n"][:n], DT, **kw
    )


def waypoint_state(G, d: dict, n: int, cfg):
    wps = G.make_waypoints(n, d["wp"][:n], cfg, count=d["wp_count"][:n])
    return wps._replace(
        index=d["wp_index"][:n].astype(np.int64).copy(),
        arrived=d["wp_arrived"][:n].copy(),
    )


def latch(G, d: dict, n: int):
    return G.CollisionLatch(
        d["latch_id"][:n].astype(np.int64).copy(),
        d["latch_is_uav"][:n].copy(),
        d["latch_sign"][:n].copy(),
    )


def filt(G, d: dict, key: str, n: int):
    return G.FilterState(
        d[f"{key}_x"][:n].copy(),
        d[f"{key}_x_dot"][:n].copy(),
        d[f"{key}_init"][:n].copy(),
    )


def res_state(G, d: dict, s: int, n: int):
    return G.ResidualState(d[f"res{s}_q_prev"][:n].copy(), filt(G, d, f"res{s}", n))


def guidance_state(G, d: dict, n: int, cfg, layers):
    n_res = sum(1 for x in layers if x.startswith("residual"))
    return G.GuidanceState(
        waypoint=waypoint_state(G, d, n, cfg),
        collision=latch(G, d, n),
        ground_active=d["ground_on"][:n].copy(),
        wind_filter=filt(G, d, "wind", n),
        residuals=tuple(res_state(G, d, s, n) for s in range(n_res)),
        q_prev=d["q_prev"][:n].copy(),
        w_filter=filt(G, d, "w", n),
    )


def residuals(d: dict, layers, n: int):
    n_res = sum(1 for x in layers if x.startswith("residual"))
    if n_res == 0:
        return None
    return np.stack([d[f"rv{s}"][:n] for s in range(n_res)], axis=1)


def set_governor(gov, d: dict, n: int, G) -> None:
    gov.chi = d["g_chi"][:n].copy()
    gov.gamma = d["g_gamma"][:n].copy()
    gov.turn = d["g_turn"][:n].copy()
    gov.mu_cmd = d["g_mu_cmd"][:n].copy()
    gov.mu_filt = filt(G, d, "g_mu", n)
    gov.w_filt = filt(G, d, "g_w", n)
    gov.q_prev = d["g_q_prev"][:n].copy()
    gov.init = d["g_init"][:n].copy()


# Fields not stored (inputs passed through, or repeated by other fields), to keep the
# file small; and the rows kept of the per-aircraft arrays (every row for the default
# task layers, a strided subset elsewhere).
SKIP = (
    "waypoints_n", "R_sw", "count", "q_nd", "w_nd_d", "layers", "q_layers", "w_layers",
    "uav",  # the "uav" layer's state (issue 13): not in the paper's layers
    "climb",  # the collision latch's climb-over flag (issue 13)
    "user_state", "user_t", "user_hold",  # registered layers' state (issue 16)
)  # fmt: skip
#: The paper's four layers, what the numpy engine's DEFAULT_LAYERS were.
PAPER = ("waypoint", "collision", "ground", "wind")
ALL = slice(None)
SOME = slice(0, None, 4)


def _put(out: dict, prefix: str, obj, rows=ALL, skip=SKIP) -> None:
    """Flatten a (nested) NamedTuple into out; names, None and ``skip`` left out."""
    if obj is None or isinstance(obj, str):
        return
    if isinstance(obj, tuple) and obj and isinstance(obj[0], str):
        return  # the layer names
    if isinstance(obj, tuple):
        names = getattr(obj, "_fields", None) or [str(i) for i in range(len(obj))]
        for k, v in zip(names, obj):
            if k not in skip:
                _put(out, f"{prefix}.{k}", v, rows, skip)
    else:
        out[prefix] = np.array(obj)[rows]


# ----------------------------------------------------------------------- the calls

CONFIGS = {
    "default": {},
    "cpa": {"uav_activation": "cpa"},
    "right": {"uav_side": "right", "building_preempts_uav": False},
    "noremark2": {"remark2": False},
    "literal": {"paper_literal": True},
    "triangle": {"wind_exact_triangle": True, "filter_method": "semi_implicit"},
    "nowind": {"wind_compensation": False, "descend_on": 0.1, "descend_off": 0.05},
    "difference": {"residual_rate": "difference"},
}


def outputs(G, d: dict | None = None) -> dict[str, np.ndarray]:
    """Every recorded call, on the guidance package G."""
    d = inputs() if d is None else d
    # later options pinned to what the numpy engine did (issue 13: the box along x_w)
    fields = G.GuidanceConfig.__dataclass_fields__
    pinned = {
        "detect_along": "air",
        "ground_release": math.inf,
        "detect_speed_scaled": False,
        "weigh_obstacles": False,
        "residual_detect_limit": False,
        "standoff_angle": 0.0,
        "climb_descent_aware": False,
        "governor": {"ff_guard": 0.0},
    }
    pinned = {k: v for k, v in pinned.items() if k in fields}
    cfgs = {k: G.GuidanceConfig(**{**pinned, **v}) for k, v in CONFIGS.items()}
    C = cfgs["default"]
    o: dict[str, np.ndarray] = {}
    inp = guidance_input(G, d, N)
    frame = G.Frame(d["q_na"], d["w_na_a"])
    active = d["wp_count"] > 0

    # waypoint
    wps = waypoint_state(G, d, N, C)
    _put(o, "waypoint_switch", G.waypoint_switch(wps, d["p_n"]))
    p_wp = G.waypoint_target(wps)
    o["waypoint_target"] = p_wp
    for name, rows in (("default", ALL), ("literal", SOME)):
        _put(
            o,
            f"waypoint_task.{name}",
            G.waypoint_task(frame, d["p_n"], d["v_n"], p_wp, cfgs[name], active=active),
            rows,
        )
    # collision, with the world's in_box and with the point-box fallback
    for name in ("default", "cpa", "right", "noremark2"):
        rows = ALL if name == "default" else SOME
        out, lt = G.collision_task(frame, inp, latch(G, d, N), cfgs[name])
        _put(o, f"collision_task.{name}", out, rows)
        _put(o, f"collision_latch.{name}", lt, rows)
    inp_nobox = guidance_input(G, d, N, in_box=False)
    for name in ("default", "cpa"):
        rows = ALL if name == "default" else SOME
        out, lt = G.collision_task(frame, inp_nobox, latch(G, d, N), cfgs[name])
        _put(o, f"collision_task.nobox_{name}", out, rows)
        _put(o, f"collision_latch.nobox_{name}", lt, rows)
    _put(o, "detection_box", G.detection_box(inp_nobox, C), SOME)
    # ground
    inp_min = guidance_input(G, d, N, full=False)
    for name in ("default", "noremark2", "nowind"):
        rows = ALL if name == "default" else SOME
        out = G.ground_task(frame, inp, d["ground_on"], cfgs[name])
        _put(o, f"ground_task.{name}", out, rows)
    _put(o, "ground_task.flat", G.ground_task(frame, inp_min, d["ground_on"], C), SOME)
    # wind
    for name in ("default", "triangle", "nowind"):
        rows = ALL if name == "default" else SOME
        out, f = G.wind_task(frame, inp, filt(G, d, "wind", N), cfgs[name])
        _put(o, f"wind_task.{name}", out, rows)
        _put(o, f"wind_filter.{name}", f, rows)
    out, f = G.wind_task(frame, inp_min, filt(G, d, "wind", N), C)
    _put(o, "wind_task.calm", out, SOME)
    _put(o, "wind_filter.calm", f, SOME)
    # residual
    o["clip_rotvec"] = G.clip_rotvec(d["rv0"], C.residual_max_angle)
    for name in ("default", "difference"):
        rows = ALL if name == "difference" else SOME
        out, st = G.residual_task(d["rv0"], res_state(G, d, 0, N), DT, cfgs[name])
        _put(o, f"residual_task.{name}", out, rows)
        _put(o, f"residual_state.{name}", st, rows)

    # compose
    for tag, layers, cname in (
        ("default", PAPER, "default"),
        ("res1", RES1, "default"),
        ("res2", RES2, "difference"),
        ("literal", PAPER, "literal"),
        ("cpa", RES1, "cpa"),
    ):
        cfg = cfgs[cname]
        st = guidance_state(G, d, N, cfg, layers)
        res, new = G.compose(layers, inp, cfg, st, residuals(d, layers, N))
        # q_nd, w_nd_d are the last frame; the layers' own rotations once (res2)
        skip = ("q_nd", "w_nd_d") if tag == "res2" else SKIP
        rows = ALL if tag == "default" else SOME
        _put(o, f"compose.{tag}", res, rows, skip)
        # compose leaves q_prev and w_filter alone (they belong to the guidance)
        _put(o, f"compose_state.{tag}", new, rows, SKIP + ("q_prev", "w_filter"))
    q = [d[f"eq_q{j}"] for j in range(4)]
    w = [d[f"eq_w{j}"] for j in range(4)]
    _put(o, "eq18_19", G.eq18_19(q[0], w[0], q[1], w[1], q[2], w[2], q[3], w[3]))

    # one SubsumptionGuidance call and one governor call from random state
    for tag, layers, cname in (
        ("default", PAPER, "default"),
        ("res2", RES2, "difference"),
        ("literal", PAPER, "literal"),
    ):
        cfg = cfgs[cname]
        g = G.SubsumptionGuidance(cfg, N, layers=layers)
        g.state = guidance_state(G, d, N, cfg, layers)
        gout = g(inp, residuals(d, layers, N), Vd=d["Vd"])
        rows = ALL if tag == "default" else SOME
        _put(o, f"guidance.{tag}", gout, rows, ("layers", "q_frames", "w_frames"))
        _put(o, f"guidance_state.{tag}", g.state, SOME)
        gov = G.ReferenceGovernor(cfg, N)
        set_governor(gov, d, N, G)
        gin = gout._replace(
            q_nd=d["q_nd"], w_nd_d=d["w_nd_d"], w_nd_d_dot=d["w_nd_d_dot"]
        )
        _put(o, f"governor.{tag}", gov(gin, inp), rows)
        for k in ("turn", "mu_cmd", "init"):  # chi, gamma, q_prev: in the output
            o[f"governor_state.{tag}.{k}"] = np.array(getattr(gov, k))[rows]
        _put(o, f"governor_state.{tag}.w_filt", gov.w_filt, rows)

    # filters
    coefs = []
    for method in ("exact", "semi_implicit"):
        for zeta in (0.5, 1.0, 1.7):
            for w_f in (0.5, 5.0, 10.0, 60.0):
                for dt in (0.001, 0.01, 0.05):
                    coefs.append(G.filter_coefficients(w_f, dt, zeta, method))
    o["filter_coefficients"] = np.array(coefs)
    fs = G.FilterState(d["f_x"], d["f_x_dot"], d["f_init"])
    for method in ("exact", "semi_implicit"):
        _put(
            o,
            f"filter_step.{method}",
            G.filter_step(fs, d["f_u"], DT, 7.0, 1.0, method),
        )
    svf = G.StateVariableFilter(8, 2, 6.0, zeta=0.8)
    xs = []
    for k, u in enumerate(d["f_seq"]):
        if k == 20:
            svf.reset(np.arange(8) % 3 == 0)
        xs.append(np.concatenate(svf(u, DT)))
    o["state_variable_filter"] = np.array(xs)

    # closed sequences: guidance + governor over T_SEQ calls
    for tag, layers, cname in (
        ("default", PAPER, "default"),
        ("res2", RES2, "difference"),
        ("literal", PAPER, "literal"),
    ):
        _sequence(G, d, o, tag, layers, cfgs[cname])
    return o


def _sequence(G, d, o, tag, layers, cfg) -> None:
    n = N_SEQ
    g = G.SubsumptionGuidance(cfg, n, layers=layers)
    g.set_waypoints(d["wp"][:n], count=np.maximum(d["wp_count"][:n], 1))
    gov = G.ReferenceGovernor(cfg, n)
    steps: dict[str, list] = {}
    rng = np.random.default_rng(SEED + 1)
    p = d["p_n"][:n].copy()
    p_o = d["p_o_n"][:n].copy()
    for s in range(T_SEQ):
        if s == 15:  # reset a few aircraft mid-way
            mask = np.arange(n) % 5 == 0
            g.reset(mask)
            gov.reset(mask)
        base = guidance_input(G, d, n)
        inp = base._replace(p_n=p.copy(), p_o_n=p_o.copy())
        res = residuals(d, layers, n)
        if res is not None:
            res = res + rng.normal(0.0, 0.05, res.shape)
            res[(np.arange(n) + s) % 4 == 0] = 0.0
        out = g(inp, res, Vd=d["Vd"][:n] if s % 2 else None)
        ref = gov(out, inp)
        for k, v in zip(out._fields, out):
            if k not in ("layers", "q_frames", "w_frames", "p_wp_n"):
                steps.setdefault(f"seq.{tag}.out.{k}", []).append(np.array(v))
        for k, v in zip(ref._fields, ref):
            steps.setdefault(f"seq.{tag}.ref.{k}", []).append(np.array(v))
        # move on: the aircraft fly their velocity, UAV obstacles theirs
        p = p + d["v_n"][:n] * 0.2
        moving = d["is_uav"][:n, :, None]
        p_o = p_o + np.where(moving, d["p_o_dot_n"][:n] * 0.2, 0.0)
    for k, v in steps.items():
        o[k] = np.stack(v)
    _put(o, f"seq.{tag}.final_state", g.state)


def fingerprint(d: dict) -> np.ndarray:
    """Sums of the inputs, to notice a changed random stream."""
    return np.array([float(np.sum(np.asarray(d[k], np.float64))) for k in sorted(d)])


if __name__ == "__main__":
    import uav_subsume_env.guidance as G

    d = inputs()
    o = outputs(G, d)
    o["_fingerprint"] = fingerprint(d)
    path = Path(__file__).with_name("guidance.npz")
    np.savez_compressed(path, **o)
    print(f"{path}: {len(o)} arrays, {path.stat().st_size / 1e6:.2f} MB")
