"""Hand-made episode records for the evaluation tests."""

from __future__ import annotations

import numpy as np

from uav_subsume_env.evaluation.record import EpisodeRecord
from uav_subsume_env.world import COLLISION_BUILDING, PAPER_WAYPOINTS, paper_layout

LAYERS = ("waypoint", "collision", "ground", "wind")


def straight_record(
    T: int = 11,
    dt: float = 1.0,
    U: int = 2,
    speed: float = 10.0,
    crash_at: int | None = None,
    arrive_at: int | None = None,
) -> EpisodeRecord:
    """U UAVs flying east at ``speed`` m/s, 100 m apart (north), sampled every dt.

    UAV 0 optionally crashes into a building at sample ``crash_at``; UAV 1
    optionally arrives at sample ``arrive_at``. Distances and AGL are simple ramps.
    """
    t = np.arange(T) * dt
    p = np.zeros((T, U, 3))
    p[:, :, 1] = speed * t[:, None]
    p[:, :, 0] = 100.0 * np.arange(U)[None, :]
    p[:, :, 2] = -100.0
    alive = np.ones((T, U), bool)
    arrived = np.zeros((T, U), bool)
    kind = np.zeros((T, U), np.int8)
    if crash_at is not None:
        alive[crash_at:, 0] = False
        kind[crash_at:, 0] = COLLISION_BUILDING
        p[crash_at:, 0] = p[crash_at, 0]
    if arrive_at is not None and U > 1:
        alive[arrive_at:, 1] = False
        arrived[arrive_at:, 1] = True
        p[arrive_at:, 1] = p[arrive_at, 1]
    uav_d = np.full((T, U), 100.0)
    uav_d[T // 2] = 42.0
    wall = 50.0 - t[:, None] * np.ones((1, U))  # closes in 1 m/s
    agl = np.full((T, U), 100.0)
    act = np.zeros((T, U, len(LAYERS)), bool)
    act[:, :, 0] = True
    act[3:6, :, 1] = True  # collision layer on for samples 3..5
    delta = np.zeros((T, U, 4))
    delta[:, :, 0] = 0.3
    delta[:, :, 1] = 0.4
    delta[:, :, 3] = 0.5
    return EpisodeRecord(
        t=t,
        p_n=p,
        alive=alive,
        arrived=arrived,
        collision_kind=kind,
        uav_distance=uav_d,
        wall_clearance=wall,
        agl=agl,
        activity=act,
        delta=delta,
        Va=np.full((T, U), 50.0),
        layers=LAYERS,
        agents=tuple(f"uav_{i}" for i in range(U)),
        waypoints_n=np.array([[0.0, 1000.0, -100.0]]),
        scenario="hand",
        seed=7,
    )


def paper_like_record(T: int = 400, crash: bool = True) -> EpisodeRecord:
    """Seven UAVs flying a made-up path through the paper's city, for figures."""
    world = paper_layout()
    U = 7
    t = np.linspace(0.0, 160.0, T)
    p = np.zeros((T, U, 3))
    s = t / t[-1]
    for u in range(U):
        n0 = -450.0 + 150.0 * u
        p[:, u, 1] = 6500.0 * s
        p[:, u, 0] = n0 * (1 - s) + 120.0 * np.sin(6 * np.pi * s + u) * (1 - s)
        p[:, u, 2] = -(100 - 55 * np.clip(s * 3, 0, 1) + 955 * np.clip(s * 2 - 1, 0, 1))
    alive = np.ones((T, U), bool)
    arrived = np.zeros((T, U), bool)
    kind = np.zeros((T, U), np.int8)
    end = int(0.97 * T)
    alive[end:] = False
    arrived[end:] = True
    p[end:] = p[end]
    if crash:
        c = int(0.3 * T)
        alive[c:, 3] = False
        arrived[c:, 3] = False
        kind[c:, 3] = COLLISION_BUILDING
        p[c:, 3] = p[c, 3]
    p_all = p.reshape(-1, 3)
    wall = world.wall_clearance(p_all).reshape(T, U)
    agl = world.height_above_ground(p_all).reshape(T, U)
    from uav_subsume_env.world import UrbanMap

    uav_d = UrbanMap.min_uav_distance(p, alive)
    act = np.zeros((T, U, 4), bool)
    act[:, :, 0] = True
    act[:, :, 3] = True
    act[:, :, 1] = wall < 60
    act[:, :, 2] = agl < 46
    delta = np.zeros((T, U, 4))
    delta[..., 3] = 0.8
    return EpisodeRecord(
        t=t,
        p_n=p,
        alive=alive,
        arrived=arrived,
        collision_kind=kind,
        uav_distance=uav_d,
        wall_clearance=wall,
        agl=agl,
        activity=act,
        delta=delta,
        Va=np.full((T, U), 50.0),
        layers=LAYERS,
        agents=tuple(f"uav_{i}" for i in range(U)),
        waypoints_n=np.array(PAPER_WAYPOINTS),
        footprints=tuple(world.footprint(i) for i in range(world.n_buildings)),
        tops=world.tops,
        scenario="synthetic",
        seed=1,
    )
