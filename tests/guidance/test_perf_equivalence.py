"""The optimised hot path reproduces the reference implementation (frozen outputs).

``data/perf_reference.npz`` was generated with the implementation *before* the
performance work (``python tests/guidance/test_perf_equivalence.py`` regenerates it;
only do that with a trusted reference implementation). It holds two short closed-loop
recordings and random world queries:

* ``A``: the paper scenario (E = 1, 7 UAVs, 14 buildings), 60 substeps from t = 12.5 s
  (collision layer active for several UAVs), default layers;
* ``B``: a mixed city (boxes with yaw, cylinders, a concave polygon), E = 2 x 4 UAVs
  starting low and close together, layers with a residual slot (``"difference"``
  rate, random residuals, some zero), so that ground, UAV and residual paths run.

The tests replay them open loop (so that nothing outside guidance / governor / world
queries, e.g. the dynamics, can change them): from the recorded guidance and governor
state at the window start, the recorded ``GuidanceInput`` of every substep goes through
``SubsumptionGuidance`` and ``ReferenceGovernor``; the recorded state after every
substep goes through ``Simulator._sense`` (world queries) and must give the next
recorded input; random query points go through ``UrbanMap.detect``, ``collisions``,
... Floats must agree to 1e-12 (relative and absolute), integers and masks exactly
(the optimised code in fact reproduces them bit for bit).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from uav_subsume_env.dynamics import fixedwing as fw
from uav_subsume_env.envs.core import SimConfig, Simulator
from uav_subsume_env.guidance import PAPER_LAYERS
from uav_subsume_env.guidance.filters import FilterState
from uav_subsume_env.guidance.governor import ReferenceGovernor
from uav_subsume_env.guidance.subsumption import GuidanceState
from uav_subsume_env.guidance.tasks import (
    CollisionLatch,
    GuidanceConfig,
    GuidanceInput,
    ResidualState,
    WaypointState,
)
from uav_subsume_env.world.layouts import (
    PAPER_START_HEADING,
    PAPER_STARTS,
    PAPER_WAYPOINTS,
    paper_layout,
    procedural_city,
)
from uav_subsume_env.world.urban import Polygon, UrbanMap

DATA = Path(__file__).parent / "data" / "perf_reference.npz"
RTOL = ATOL = 1e-12
_INP_ARRAYS = tuple(f for f in GuidanceInput._fields if f not in ("dt", "roof_D"))
_GOV_ARRAYS = ("chi", "gamma", "turn", "mu_cmd", "q_prev", "init")
_OUT_SKIP = ("layers",)
T_A, T_B = 60, 60
#: the latch fields the reference recorded (``climb`` came with issue 13)
_RECORDED_LATCH = ("obstacle_id", "is_uav", "sign")


# ---------------------------------------------------------------------------- scenarios
# The reference was recorded with the PROTO rule for UAV obstacles; the default is now
# "cpa" (closest point of approach), so the replay pins the old rule explicitly, and
# the paper's layers (the default has the "uav" layer since issue 13).
OLD_UAV_RULE = {
    "uav_activation": "desired",
    "detect_along": "air",
    "ground_release": math.inf,
    "building_climb": False,
    "detect_speed_scaled": False,
    "weigh_obstacles": False,
    "residual_detect_limit": False,
    "standoff_angle": 0.0,
    "climb_descent_aware": False,
    "governor": {"ff_guard": 0.0},
}


def _cfg_b() -> SimConfig:
    return SimConfig(
        layers=("waypoint", "residual", "collision", "ground", "wind"),
        guidance=GuidanceConfig(residual_rate="difference", **OLD_UAV_RULE),
    )


def _city_b() -> UrbanMap:
    city = procedural_city(
        3, n_blocks=(3, 4), origin_ne=(-300.0, 200.0), yaw_jitter=0.3,
        tower_probability=0.3, height_range=(60.0, 150.0),
    )  # fmt: skip
    ell = Polygon(
        [[-200.0, 0.0], [-100.0, 0.0], [-100.0, 60.0], [-150.0, 60.0],
         [-150.0, 150.0], [-200.0, 150.0]],
        90.0,
        name="L",
    )  # fmt: skip
    return UrbanMap(list(city.buildings) + [ell], name="mixed")


def _sim(name: str) -> Simulator:
    if name == "A":
        cfg = SimConfig(layers=PAPER_LAYERS, guidance=GuidanceConfig(**OLD_UAV_RULE))
        x0 = fw.trim_state(
            cfg.airframe, 50.0, PAPER_STARTS, np.full(7, PAPER_START_HEADING),
            wind_n=np.asarray(cfg.mean_wind_n),
        )  # fmt: skip
        sim = Simulator(paper_layout(), 1, 7, cfg)
        sim.reset(x0[None], PAPER_WAYPOINTS, [0])
        return sim
    cfg = _cfg_b()
    E, U = 2, 4
    starts = np.array(
        [[-250.0 + 25.0 * u + 40.0 * e, 30.0 * e, -45.0 - 3.0 * u] for e in range(E)
         for u in range(U)]
    )  # fmt: skip
    heads = np.array([math.pi / 2 + 0.05 * k for k in range(E * U)])
    x0 = fw.trim_state(
        cfg.airframe, 50.0, starts, heads, gamma=-0.08,
        wind_n=np.asarray(cfg.mean_wind_n),
    )  # fmt: skip
    wps = np.array([[-150.0, 900.0, -20.0], [300.0, 1500.0, -80.0]])
    sim = Simulator(_city_b(), E, U, cfg)
    sim.reset(x0.reshape(E, U, 13), wps, [5, 6])
    return sim


# -------------------------------------------------------------------------- (un)flatten
def _flat(prefix: str, obj, out: dict) -> None:
    if isinstance(obj, tuple):
        names = getattr(obj, "_fields", None) or [str(i) for i in range(len(obj))]
        for k, v in zip(names, obj):
            _flat(f"{prefix}.{k}", v, out)
    else:
        out[prefix] = np.asarray(obj)


def _guidance_state(d: dict, prefix: str) -> GuidanceState:
    def get(k):
        return np.array(d[f"{prefix}.{k}"])

    def filt(k):
        return FilterState(get(f"{k}.x"), get(f"{k}.x_dot"), get(f"{k}.init"))

    n_res = len({k.split(".")[2] for k in d if k.startswith(f"{prefix}.residuals.")})
    return GuidanceState(
        waypoint=WaypointState(*(get(f"waypoint.{f}") for f in WaypointState._fields)),
        collision=CollisionLatch(*(get(f"collision.{f}") for f in _RECORDED_LATCH)),
        ground_active=get("ground_active"),
        wind_filter=filt("wind_filter"),
        residuals=tuple(
            ResidualState(get(f"residuals.{i}.q_prev"), filt(f"residuals.{i}.filt"))
            for i in range(n_res)
        ),
        q_prev=get("q_prev"),
        w_filter=filt("w_filter"),
    )


def _governor_state(gov: ReferenceGovernor) -> dict:
    out = {k: getattr(gov, k) for k in _GOV_ARRAYS}
    _flat("mu_filt", gov.mu_filt, out)
    _flat("w_filt", gov.w_filt, out)
    return out


def _set_governor(gov: ReferenceGovernor, d: dict, prefix: str) -> None:
    for k in _GOV_ARRAYS:
        setattr(gov, k, np.array(d[f"{prefix}.{k}"]))
    for k in ("mu_filt", "w_filt"):
        setattr(
            gov,
            k,
            FilterState(
                *(np.array(d[f"{prefix}.{k}.{f}"]) for f in FilterState._fields)
            ),
        )


# ----------------------------------------------------------------------------- generate
def _residuals(rng: np.random.Generator, n: int, s: int) -> np.ndarray:
    r = 0.4 * rng.standard_normal((n, 1, 3))
    r[(np.arange(n) + s) % 3 == 0] = 0.0  # some slots exactly zero
    return r


def _record(name: str, warm: int, T: int) -> dict:
    sim = _sim(name)
    rng = np.random.default_rng(11)
    for _ in range(warm):
        sim.substep()
    d: dict = {}
    _flat(f"{name}/g0", sim.guidance.state, d)
    for k, v in _governor_state(sim.governor).items():
        d[f"{name}/r0.{k}"] = np.asarray(v)
    steps: dict = {}

    def put(key, v):
        steps.setdefault(key, []).append(np.asarray(v))

    for s in range(T):
        inp = sim._sens["inp"]
        for f in _INP_ARRAYS:
            put(f"inp.{f}", getattr(inp, f))
        res = None
        if sim.n_residual_slots:
            res = _residuals(rng, sim.n, s)
            put("residuals", res)
        sim.substep(residuals=res)
        for f, v in zip(sim._guid_out._fields, sim._guid_out):
            if f not in _OUT_SKIP:
                put(f"out.{f}", v)
        for f, v in zip(sim._ref._fields, sim._ref):
            put(f"ref.{f}", v)
        put("after.x", sim._x)
        put("after.wind_n", sim._wind_n)
        put("after.alive", sim._alive)
        for f, v in zip(_RECORDED_LATCH, sim.guidance.state.collision):
            put(f"after.latch.{f}", v)
        put("after.agl", sim._sens["agl"])
    inp = sim._sens["inp"]
    for f in _INP_ARRAYS:
        put(f"inp.{f}", getattr(inp, f))  # T + 1 inputs: the last one is sensed only
    for k, v in steps.items():
        d[f"{name}/{k}"] = np.stack(v)
    d[f"{name}/dt"] = np.asarray(sim.dt)
    return d


def _queries(world: UrbanMap, rng: np.random.Generator, tag: str, m: int = 400) -> dict:
    lo, hi = world.bounds()
    p = np.empty((m, 3))
    p[:, :2] = rng.uniform(lo - 150.0, hi + 150.0, (m, 2))
    p[:, 2] = -rng.uniform(0.0, 230.0, m)
    xw = rng.standard_normal((m, 3))
    xw[:, 2] *= 0.2
    xw[: m // 20] = [0.0, 0.0, 1.0]  # vertical x_w
    v = 50.0 * xw / np.linalg.norm(xw, axis=1, keepdims=True)
    step = v * rng.uniform(0.01, 3.0, (m, 1))  # long segments too (hits)
    idx = rng.integers(0, world.n_buildings, m)
    d = {f"{tag}/p": p, f"{tag}/xw": xw, f"{tag}/v": v, f"{tag}/step": step}
    d[f"{tag}/idx"] = idx
    d |= _query_outputs(world, d, tag)
    return d


def _query_outputs(world: UrbanMap, d: dict, tag: str) -> dict:
    from uav_subsume_env.world.urban import DetectionBox

    p, xw, v, step = (d[f"{tag}/{k}"] for k in ("p", "xw", "v", "step"))
    out: dict = {}
    for k, box in (("d0", DetectionBox()), ("d1", DetectionBox(length=400.0))):
        _flat(f"{tag}/{k}", world.detect(p, xw, box, v, k=4), out)
    _flat(f"{tag}/det_nov", world.detect(p, xw, DetectionBox(), None, k=3), out)
    _flat(f"{tag}/cbp", world.closest_building_points(p, v), out)
    _flat(f"{tag}/cbp_m", world.closest_building_points(p, v, roof_margin=10.0), out)
    _flat(f"{tag}/bp", world.building_points(p, d[f"{tag}/idx"], v), out)
    _flat(f"{tag}/gnd", world.ground(p, v), out)
    _flat(f"{tag}/col", world.collisions(p - step, p), out)
    pu, vu, xu = (a[:48].reshape(6, 8, 3) for a in (p, v, xw))
    pu = pu * np.array([0.1, 0.1, 1.0])  # close together
    alive = (np.arange(48).reshape(6, 8) % 5) != 0
    _flat(f"{tag}/uav", world.detect_uavs(pu, vu, xu, alive=alive), out)
    _flat(f"{tag}/col_u", world.collisions(pu - step[:48].reshape(6, 8, 3), pu,
                                           alive, 4.0), out)  # fmt: skip
    out[f"{tag}/wall"] = world.wall_clearance(p)
    out[f"{tag}/inside"] = world.inside_building(p)
    return out


def generate(path: Path = DATA) -> None:
    d = _record("A", 1250, T_A) | _record("B", 0, T_B)
    rng = np.random.default_rng(3)
    d |= _queries(paper_layout(), rng, "QA") | _queries(_city_b(), rng, "QB")
    path.parent.mkdir(exist_ok=True)
    np.savez_compressed(path, **d)


# -------------------------------------------------------------------------------- tests
@pytest.fixture(scope="module")
def ref() -> dict:
    if not DATA.exists():
        pytest.skip("no reference data")
    with np.load(DATA) as z:
        return dict(z)


def _same(new, old, what: str) -> None:
    new, old = np.asarray(new), np.asarray(old)
    assert new.shape == old.shape, f"{what}: shape {new.shape} != {old.shape}"
    if new.dtype.kind in "fc":
        np.testing.assert_allclose(new, old, rtol=RTOL, atol=ATOL, err_msg=what)
    else:
        np.testing.assert_array_equal(new, old, err_msg=what)


def _inp(d: dict, name: str, s: int) -> GuidanceInput:
    return GuidanceInput(
        dt=float(d[f"{name}/dt"]),
        **{f: np.array(d[f"{name}/inp.{f}"][s]) for f in _INP_ARRAYS},
    )


@pytest.mark.parametrize("name", ["A", "B"])
def test_guidance_and_governor_replay(ref, name):
    sim = _sim(name)
    g, gov = sim.guidance, sim.governor
    g.state = _guidance_state(ref, f"{name}/g0")
    _set_governor(gov, ref, f"{name}/r0")
    T = ref[f"{name}/ref.q_nr"].shape[0]
    out_f = [k.split(".", 1)[1] for k in ref if k.startswith(f"{name}/out.")]
    for s in range(T):
        inp = _inp(ref, name, s)
        res = ref[f"{name}/residuals"][s] if f"{name}/residuals" in ref else None
        out = g(inp, res)
        r = gov(out, inp)
        for f in out_f:
            _same(getattr(out, f), ref[f"{name}/out.{f}"][s], f"{name} step {s} {f}")
        for f, v in zip(r._fields, r):
            _same(v, ref[f"{name}/ref.{f}"][s], f"{name} step {s} ref.{f}")


@pytest.mark.parametrize("name", ["A", "B"])
def test_sensing_replay(ref, name):
    sim = _sim(name)
    T = ref[f"{name}/ref.q_nr"].shape[0]
    st = sim.guidance.state
    for s in range(T):
        sim._st.x[:] = ref[f"{name}/after.x"][s]
        sim._st.wind_n[:] = ref[f"{name}/after.wind_n"][s]
        sim._st.alive[:] = ref[f"{name}/after.alive"][s]
        latch = CollisionLatch(
            *(np.array(ref[f"{name}/after.latch.{f}"][s]) for f in _RECORDED_LATCH)
        )
        sim.guidance.state = st._replace(collision=latch)
        sim._sense()
        inp = sim.sensors
        for f in _INP_ARRAYS:
            _same(getattr(inp, f), ref[f"{name}/inp.{f}"][s + 1], f"{name} {s} {f}")
        _same(sim.agl, ref[f"{name}/after.agl"][s], f"{name} {s} agl")


@pytest.mark.parametrize("tag", ["QA", "QB"])
def test_world_queries(ref, tag):
    world = paper_layout() if tag == "QA" else _city_b()
    d = {k: v for k, v in ref.items() if k.startswith(f"{tag}/")}
    new = _query_outputs(world, d, tag)
    for k, v in new.items():
        _same(v, d[k], k)


if __name__ == "__main__":
    generate()
    print(f"wrote {DATA} ({DATA.stat().st_size / 1e3:.0f} kB)")
