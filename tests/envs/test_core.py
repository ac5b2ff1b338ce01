"""Tests of the batched closed loop (uav_subsume_env.envs.core.Simulator)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from uav_subsume_env.dynamics import fixedwing as fw
from uav_subsume_env.dynamics.wind import DRYDEN_OFF
from uav_subsume_env.envs.core import SimConfig, Simulator
from uav_subsume_env.world.layouts import (
    PAPER_START_HEADING,
    PAPER_STARTS,
    PAPER_WAYPOINTS,
    paper_layout,
)
from uav_subsume_env.world.urban import (
    COLLISION_BUILDING,
    COLLISION_GROUND,
    COLLISION_NONE,
    COLLISION_UAV,
    Box,
    UrbanMap,
)

CALM = SimConfig(dryden=DRYDEN_OFF, mean_wind_n=(0.0, 0.0, 0.0))


def paper_x0(cfg: SimConfig, U: int = 7) -> np.ndarray:
    """(U, 13) the PHYSICS §7.2 starts: (-450 + 150 i, 0, -100), east, trimmed."""
    return fw.trim_state(
        cfg.airframe,
        50.0,
        PAPER_STARTS[:U],
        np.full(U, PAPER_START_HEADING),
        wind_n=np.asarray(cfg.mean_wind_n),
    )


def paper_sim(E: int, seeds, U: int = 7, cfg: SimConfig | None = None) -> Simulator:
    cfg = SimConfig() if cfg is None else cfg
    sim = Simulator(paper_layout(), E, U, cfg)
    sim.reset(np.broadcast_to(paper_x0(cfg, U), (E, U, 13)), PAPER_WAYPOINTS, seeds)
    return sim


def snapshot(sim: Simulator, sl=slice(None)):
    return (
        sim.x[sl].copy(),
        sim.wind_n[sl].copy(),
        sim.delta[sl].copy(),
        sim.alive[sl].copy(),
    )


def assert_same(a, b):
    for u, v in zip(a, b):
        np.testing.assert_array_equal(u, v)


# ----------------------------------------------------------------------------- config
def test_config_validation():
    with pytest.raises(ValueError):
        SimConfig(dt=0.0)
    with pytest.raises(ValueError):
        SimConfig(layers=("waypoint", "bogus"))
    with pytest.raises(ValueError):
        SimConfig(mean_wind_n=(1.0, 2.0))
    with pytest.raises(ValueError):
        SimConfig(detect_k=0)
    cfg = SimConfig(layers=("waypoint", "residual", "collision", "ground", "wind"))
    sim = Simulator(UrbanMap([]), 2, 3, cfg)
    assert sim.n == 6 and sim.n_residual_slots == 1
    with pytest.raises(RuntimeError):
        sim.substep()
    with pytest.raises(ValueError):
        sim.reset(np.zeros((2, 3, 13)), PAPER_WAYPOINTS, [0, 1], env_mask=[True, False])


def test_control_path_validation():
    sim = paper_sim(1, [0], U=2, cfg=CALM)
    with pytest.raises(ValueError):
        sim.substep(residuals=np.zeros((2, 1, 3)), surfaces=np.zeros((2, 4)))
    with pytest.raises(ValueError):
        sim.substep(surfaces=np.zeros((3, 4)))
    with pytest.raises(ValueError):
        sim.substep(residuals=np.zeros((2, 1, 3)))  # no residual slot in the layers


# ------------------------------------------------------------------- bitwise identities
def test_zero_residual_equals_baseline_bitwise():
    base = paper_sim(1, [3], U=3)
    cfg_r = SimConfig(layers=("waypoint", "residual", "collision", "ground", "wind"))
    res = paper_sim(1, [3], U=3, cfg=cfg_r)
    zero = np.zeros((3, 1, 3))
    for _ in range(150):
        base.substep()
        res.substep(residuals=zero)
    assert_same(snapshot(base), snapshot(res))
    np.testing.assert_array_equal(base.guidance_out.q_nd, res.guidance_out.q_nd)


def test_batch_equals_single_envs_bitwise():
    seeds = [11, 12, 13]
    U = 4
    cfg = SimConfig()
    x0 = np.stack([paper_x0(cfg, U) + 0.0 for _ in seeds])
    x0[1, :, 1] -= 30.0  # different starts per env
    x0[2, :, 0] += 20.0
    batch = Simulator(paper_layout(), 3, U, cfg)
    batch.reset(x0, PAPER_WAYPOINTS, seeds)
    singles = []
    for e, s in enumerate(seeds):
        sim = Simulator(paper_layout(), 1, U, cfg)
        sim.reset(x0[e : e + 1], PAPER_WAYPOINTS, [s])
        singles.append(sim)
    for _ in range(120):
        batch.substep()
        for sim in singles:
            sim.substep()
    for e, sim in enumerate(singles):
        sl = slice(e * U, (e + 1) * U)
        assert_same(snapshot(batch, sl), snapshot(sim))
        np.testing.assert_array_equal(
            batch.guidance_out.q_nd[sl], sim.guidance_out.q_nd
        )


def test_masked_reset_leaves_others_untouched_and_restarts_exactly():
    U = 3
    a, b = paper_sim(2, [1, 2], U=U), paper_sim(2, [1, 2], U=U)
    for _ in range(60):
        a.substep()
        b.substep()
    cfg = SimConfig()
    x0 = np.broadcast_to(paper_x0(cfg, U), (2, U, 13))
    a.reset(x0, PAPER_WAYPOINTS, [7], env_mask=[True, False])  # env 0 only
    assert a.t.tolist() == [0.0, pytest.approx(0.6)]
    fresh = paper_sim(1, [7], U=U)
    for _ in range(60):
        a.substep()
        b.substep()
        fresh.substep()
    assert_same(snapshot(a, slice(U, 2 * U)), snapshot(b, slice(U, 2 * U)))
    assert_same(snapshot(a, slice(0, U)), snapshot(fresh))


def test_uav_mask_reset_restarts_one_uav_and_leaves_the_rest():
    """Per-UAV respawn: the masked UAV restarts exactly at its start (state, wind
    stream from its env's seed), every other aircraft and both env clocks run on."""
    U = 3
    a = paper_sim(2, [1, 2], U=U)
    for _ in range(60):
        a.substep()
    before = snapshot(a)
    t_before = a.t.copy()
    x0 = np.broadcast_to(paper_x0(SimConfig(), U), (2, U, 13))
    um = np.zeros((2, U), bool)
    um[0, 1] = True
    a.reset(x0, PAPER_WAYPOINTS, [7], env_mask=[True, False], uav_mask=um)
    after = snapshot(a)
    keep = np.ones(2 * U, bool)
    keep[1] = False
    for u, v in zip(before, after):
        np.testing.assert_array_equal(u[keep], v[keep])
    np.testing.assert_allclose(a.x[1], x0[0, 1], rtol=0, atol=1e-15)
    np.testing.assert_array_equal(a.t, t_before)
    assert a.alive[1] and a.wp_index[1] == 0
    # its turbulence: UAV 1's stream of seed 7, as in a fresh env with seed 7
    fresh = paper_sim(1, [7], U=U)
    np.testing.assert_array_equal(a.wind_n[1], fresh.wind_n[1])


def test_uav_mask_validation():
    a = paper_sim(1, [0], U=2)
    x0 = np.broadcast_to(paper_x0(SimConfig(), 2), (1, 2, 13))
    with pytest.raises(ValueError, match="uav_mask must be a bool array"):
        a.reset(x0, PAPER_WAYPOINTS, [1], uav_mask=np.ones((1, 3), bool))
    with pytest.raises(ValueError, match="selects no UAV"):
        a.reset(x0, PAPER_WAYPOINTS, [1], uav_mask=np.zeros((1, 2), bool))
    b = Simulator(paper_layout(), 1, 2, SimConfig())
    with pytest.raises(ValueError, match="first reset"):
        b.reset(x0, PAPER_WAYPOINTS, [1], uav_mask=np.ones((1, 2), bool))


def test_seeded_determinism():
    a, b, c = paper_sim(1, [5], U=2), paper_sim(1, [5], U=2), paper_sim(1, [6], U=2)
    for _ in range(50):
        for s in (a, b, c):
            s.substep()
    assert_same(snapshot(a), snapshot(b))
    assert not np.array_equal(a.wind_n, c.wind_n)


# ----------------------------------------------------------------------------- events
def _straight(world, p_n, heading, cfg=CALM, U=None, wp=None):
    p_n = np.asarray(p_n, float).reshape(-1, 3)
    U = len(p_n) if U is None else U
    x0 = fw.trim_state(cfg.airframe, 50.0, p_n, np.asarray(heading, float))
    sim = Simulator(world, 1, U, cfg)
    wp = np.array([[0.0, 5000.0, -100.0]]) if wp is None else wp
    sim.reset(x0[None], wp, [0])
    return sim, fw.trim(cfg.airframe, 50.0).delta


def test_building_collision_and_dead_frozen():
    world = UrbanMap([Box([0.0, 300.0], [50.0, 50.0], 200.0)])
    sim, d_trim = _straight(world, [[0.0, 0.0, -100.0]], [math.pi / 2])
    surf = np.tile(d_trim, (1, 1))
    events = 0
    for _ in range(600):
        sim.substep(surfaces=surf)
        events += int(sim.events_this_substep.crashed[0])
        if not sim.alive[0]:
            break
    assert sim.collision_kind[0] == COLLISION_BUILDING and sim.collision_other[0] == 0
    assert 250.0 - 1.0 <= sim.x[0, 1] <= 250.0 + 1e-6  # frozen at the west wall
    assert 4.5 < sim.collision_time[0] < 5.2
    frozen = sim.x.copy()
    for _ in range(20):
        sim.substep(surfaces=surf)
        events += int(sim.events_this_substep.crashed[0])
    np.testing.assert_array_equal(sim.x, frozen)
    assert events == 1 and not sim.alive[0]


def test_ground_collision_with_q_cmd():
    sim, _ = _straight(UrbanMap([]), [[0.0, 0.0, -60.0]], [0.0])
    # desired attitude: 30 deg nose down, heading north
    from uav_subsume_env.rotations import quat_from_euler

    q = np.tile(quat_from_euler(np.array([0.0, -math.radians(30.0), 0.0])), (1, 1))
    cmd = (q, np.zeros((1, 3)), np.zeros((1, 3)))
    for _ in range(1500):
        sim.substep(q_cmd=cmd)
        if not sim.alive[0]:
            break
    assert sim.collision_kind[0] == COLLISION_GROUND
    assert abs(sim.x[0, 2]) < 1e-6


def test_uav_collision_head_on():
    p = [[0.0, 0.0, -100.0], [0.0, 400.0, -100.0]]
    sim, d_trim = _straight(UrbanMap([]), p, [math.pi / 2, -math.pi / 2])
    surf = np.tile(d_trim, (2, 1))
    for _ in range(600):
        sim.substep(surfaces=surf)
        if not sim.alive.any():
            break
    assert sim.collision_kind.tolist() == [COLLISION_UAV, COLLISION_UAV]
    assert sim.collision_other.tolist() == [1, 0]
    assert np.isinf(sim.uav_distance).all()


def test_arrival_freezes():
    wp = np.array([[0.0, 400.0, -100.0]])
    sim, _ = _straight(UrbanMap([]), [[0.0, 0.0, -100.0]], [math.pi / 2], wp=wp)
    for _ in range(1000):
        sim.substep()
        if sim.arrived[0]:
            break
    assert sim.arrived[0] and not sim.alive[0]
    assert sim.collision_kind[0] == COLLISION_NONE
    assert np.linalg.norm(sim.x[0, :3] - wp[0]) < 100.0
    x = sim.x.copy()
    sim.substep()
    np.testing.assert_array_equal(sim.x, x)


# ------------------------------------------------------------------ the paper scenario
def _paper_metrics(sim: Simulator, T: float):
    n = sim.n
    lo_agl, lo_wall, lo_uav = (np.full(n, np.inf) for _ in range(3))
    t_arr = np.full(n, np.nan)
    for _ in range(int(round(T / sim.dt))):
        sim.substep()
        al = sim.alive
        lo_agl = np.where(al, np.minimum(lo_agl, sim.agl), lo_agl)
        lo_wall = np.where(al, np.minimum(lo_wall, sim.wall_clearance), lo_wall)
        lo_uav = np.where(al, np.minimum(lo_uav, sim.uav_distance), lo_uav)
        t_arr = np.where(
            sim.events_this_substep.arrived, np.repeat(sim.t, sim.n_uavs), t_arr
        )
        if not al.any():
            break
    return lo_agl, lo_wall, lo_uav, t_arr


def test_paper_scenario_short():
    """The 7-UAV paper scenario, first 20 s (into column A): no collision."""
    sim = paper_sim(1, [1])
    agl, wall, uav, _ = _paper_metrics(sim, 20.0)
    assert sim.alive.all(), sim.collision_kind
    assert np.isfinite(sim.x).all()
    assert agl.min() > 30.0 and wall.min() > 5.0 and uav.min() > 5.0


def test_paper_scenario_full():
    """PHYSICS §7.3 success test over 200 s, seeds 1-3 (batched), default layers (the
    paper's had a UAV-UAV collision near WP1 on seed 1: issue 13)."""
    seeds = [1, 2, 3]
    sim = paper_sim(len(seeds), seeds)
    agl, wall, uav, t_arr = _paper_metrics(sim, 200.0)
    assert (sim.collision_kind == COLLISION_NONE).all(), sim.collision_kind
    assert sim.arrived.all()
    assert agl.min() > 30.0 and wall.min() > 5.0 and uav.min() > 5.0
