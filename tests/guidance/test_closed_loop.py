"""Closed-loop acceptance of the guidance (PHYSICS.md §5.6, §6, §8 items 6-7).

Everything flies the full loop through :class:`uav_subsume_env.envs.core.Simulator`:
6-DOF Set B dynamics (RK4, 100 Hz) + sliding-mode autopilot + reference governor
(default mode) + the paper's subsumption guidance + world queries. The ``run_*``
functions return the measured figures; ``scripts/closed_loop_figures.py`` prints them
as a table. Long runs are marked ``slow``.
"""

from __future__ import annotations

import dataclasses
import math
from typing import NamedTuple

import numpy as np
import pytest

from uav_subsume_env.dynamics import fixedwing as fw
from uav_subsume_env.dynamics.wind import DRYDEN_OFF, DRYDEN_SIMULINK
from uav_subsume_env.envs.core import SimConfig, Simulator
from uav_subsume_env.guidance import GuidanceConfig
from uav_subsume_env.world.urban import COLLISION_NONE, Box, Cylinder, UrbanMap

VA = 50.0


def _start(cfg: SimConfig, p_n, heading) -> np.ndarray:
    """(E, 1, 13) trimmed starts in the config's mean wind."""
    p_n = np.asarray(p_n, float).reshape(-1, 3)
    h = np.broadcast_to(np.asarray(heading, float), (len(p_n),))
    x = fw.trim_state(cfg.airframe, VA, p_n, h, wind_n=np.asarray(cfg.mean_wind_n))
    return x[:, None, :]


def _sim(world, E, cfg, x0, wp, seeds, R_sw=None) -> Simulator:
    sim = Simulator(world, E, 1, cfg)
    sim.reset(x0, wp, seeds, R_sw=R_sw)
    return sim


# ----------------------------------------------------------------------------- Lemma 1
class Lemma1(NamedTuple):
    t_shell: np.ndarray  # (E,) s, time to reach ||e|| <= R_sw (nan: never)
    distance0: np.ndarray  # (E,) m, initial ||e||
    finite: bool


def run_lemma1(seeds=(0, 1, 2), T=40.0, R_sw=300.0, dist=(550.0, 800.0)) -> Lemma1:
    """One aircraft per env from a random position / heading at a waypoint, in wind
    (mean [10, 0, 0] + Dryden); time until it reaches the shell ||e|| <= R_sw."""
    cfg = SimConfig()
    E = len(seeds)
    rng = np.random.default_rng(1234)
    wp = np.array([0.0, 0.0, -150.0])
    ang = rng.uniform(-np.pi, np.pi, E)
    d0 = rng.uniform(*dist, E)
    alt = rng.uniform(100.0, 200.0, E)
    p0 = np.stack([d0 * np.cos(ang), d0 * np.sin(ang), -alt], -1)
    heading = rng.uniform(-np.pi, np.pi, E)
    x0 = _start(cfg, p0, heading)
    wps = np.broadcast_to(wp, (E, 1, 1, 3))
    sim = _sim(UrbanMap([]), E, cfg, x0, wps, list(seeds), R_sw=[R_sw])
    t_shell = np.full(E, np.nan)
    for _ in range(int(round(T / cfg.dt))):
        sim.substep()
        ev = sim.events_this_substep.arrived
        t_shell = np.where(ev, sim.t, t_shell)
        if sim.arrived.all():
            break
    return Lemma1(
        t_shell, np.linalg.norm(p0 - wp, axis=1), bool(np.isfinite(sim.x).all())
    )


def test_lemma1_reaches_shell():
    r = run_lemma1()
    assert r.finite
    assert np.all(np.isfinite(r.t_shell)), r
    # the straight-line bound plus at most a full turn (2 pi V / (3 g) ~ 11 s)
    bound = (r.distance0 - 300.0) / (VA - 10.0) + 25.0
    assert np.all(r.t_shell < bound), (r.t_shell, bound)


# ----------------------------------------------------------------------------- Lemma 2
class Lemma2(NamedTuple):
    closest: np.ndarray  # (E,) m, minimum distance to the cylinder surface
    d_activation: np.ndarray  # (E,) m, distance when the collision task switched on
    d_settled: np.ndarray  # (E,) m, distance `settle` s after activation
    ratio_act: np.ndarray  # (E, 2) min/max d / d_activation once settled
    ratio_settled: np.ndarray  # (E, 2) min/max d / d_settled once settled
    side: np.ndarray  # (E,) sign of N_uav - N_obs when abeam (+1: passed north/left)
    collided: np.ndarray  # (E,) bool
    finite: bool


def run_lemma2(
    offsets_n=(10.0, -10.0),
    T: float = 16.0,
    paper_literal: bool = False,
    radius: float = 30.0,
    settle: float = 5.0,
    ahead: float = 400.0,
    box_length: float | None = None,
) -> Lemma2:
    """Aircraft heading east at a vertical cylinder ``ahead`` m away whose centre is
    ``offsets_n[e]`` north of the track of env e (north = left), no wind. The waypoint
    is straight behind the cylinder, so the task keeps closing and the aircraft circles
    until the waypoint no longer lies behind the obstacle (Lemma 2)."""
    # Lemma 2 is the turn: buildings are not climbed over here (issue 13's option)
    gcfg = GuidanceConfig(paper_literal=paper_literal, building_climb=False)
    if box_length is not None:
        gcfg = dataclasses.replace(gcfg, box_length=box_length)
    cfg = SimConfig(guidance=gcfg, dryden=DRYDEN_OFF, mean_wind_n=(0.0, 0.0, 0.0))
    off = np.asarray(offsets_n, float)
    E = len(off)
    c_ne = np.array([0.0, ahead])
    world = UrbanMap([Cylinder(c_ne, radius, 400.0)])
    p0 = np.stack([-off, np.zeros(E), np.full(E, -150.0)], -1)
    x0 = _start(cfg, p0, math.pi / 2)
    wp = np.broadcast_to([0.0, 2.0 * ahead, -150.0], (E, 1, 1, 3))
    sim = _sim(world, E, cfg, x0, wp, list(range(E)))
    col = sim.layers.index("collision")
    d_hist, act_hist = [], []
    side = np.zeros(E)
    steps = int(round(T / cfg.dt))
    for _ in range(steps):
        sim.substep()
        p = sim.x[:, :3]
        d_hist.append(np.hypot(p[:, 0] - c_ne[0], p[:, 1] - c_ne[1]) - radius)
        act_hist.append(sim.guidance_out.activity[:, col] & sim.alive)
        side = np.where((side == 0.0) & (p[:, 1] >= c_ne[1]), np.sign(p[:, 0]), side)
    d, act = np.array(d_hist), np.array(act_hist)  # (T, E)
    t = (np.arange(steps) + 1) * cfg.dt
    d_act, d_set = np.full(E, np.nan), np.full(E, np.nan)
    r_act, r_set = np.full((E, 2), np.nan), np.full((E, 2), np.nan)
    for e in range(E):  # analysis only, not the hot path
        a = act[:, e]
        if not a.any():
            continue
        k_on = int(np.argmax(a))
        k_off = k_on + (
            int(np.argmin(a[k_on:])) if not a[k_on:].all() else steps - k_on
        )
        sel = (t >= t[k_on] + settle) & (np.arange(steps) < k_off)
        if not sel.any():
            continue
        d_act[e] = d[k_on, e]
        d_set[e] = d[np.argmax(sel), e]
        r_act[e] = d[sel, e].min() / d_act[e], d[sel, e].max() / d_act[e]
        r_set[e] = d[sel, e].min() / d_set[e], d[sel, e].max() / d_set[e]
    return Lemma2(
        d.min(axis=0),
        d_act,
        d_set,
        r_act,
        r_set,
        side,
        sim.collision_kind != COLLISION_NONE,
        bool(np.isfinite(sim.x).all()),
    )


def test_lemma2_cylinder_side_and_distance():
    """Obstacle slightly left -> pass right, and vice versa; never inside; once
    settled the distance stays within 10 % (of its value 5 s after activation: the
    governor's rate-limited 90 deg turn closes ~100 m after activation at 250 m)."""
    r = run_lemma2((10.0, -10.0))
    assert r.finite and not r.collided.any()
    assert np.all(r.closest > 5.0)
    assert r.side.tolist() == [-1.0, 1.0], r
    assert np.all(r.ratio_settled[:, 0] >= 0.9), r
    assert np.all(r.ratio_settled[:, 1] <= 1.1), r


def test_lemma2_distance_held_from_activation_with_long_detection_range():
    """Lemma 2 as stated: once settled, the distance stays within 10 % of its value
    at activation. The flyable turn onto the circle closes about one turn radius
    (3 g at 50 m/s: 85 m), so this needs a detection range well above ten turn radii
    (Remark 1: beta_c depends on speed, detection range and actuator limits): a
    1500 m box (measured: activation at 1504 m, settled and held at 0.928 of it; 1000 m
    gives 0.89). With the default 250 m box the distance settles at ~0.62 of its
    activation value and is then held within 3 %, see the test above."""
    r = run_lemma2((10.0,), T=45.0, settle=10.0, ahead=1800.0, box_length=1500.0)
    assert r.finite and not r.collided.any()
    assert np.all(r.ratio_act[:, 0] >= 0.9), r
    assert np.all(r.ratio_act[:, 1] <= 1.1), r


def test_lemma2_paper_literal_runs():
    """Paper-literal mode (no governor): must run without NaN; outcome reported only."""
    r = run_lemma2((10.0,), T=6.0, paper_literal=True)
    assert r.finite


# ------------------------------------------------------------- building in crosswind
class Crosswind(NamedTuple):
    clearance: float  # m, min horizontal distance to the real wall
    clearance_inflated: float  # m, the same minus r_clear
    collided: bool
    beta_max_deg: float
    finite: bool


def run_crosswind_building(
    seed: int = 0, T: float = 15.0, paper_literal: bool = False, offset_n: float = 0.0
) -> Crosswind:
    """One aircraft flying straight east at a 100 m x 100 m building 200 m tall
    (aircraft at 100 m) 500 m ahead, centred on its track, in a 10 m/s crosswind
    (mean [10, 0, 0] + Dryden)."""
    cfg = SimConfig(guidance=GuidanceConfig(paper_literal=paper_literal))
    world = UrbanMap([Box([offset_n, 550.0], [50.0, 50.0], 200.0)])
    x0 = _start(cfg, [0.0, 0.0, -100.0], math.pi / 2)
    wp = np.array([[0.0, 2000.0, -100.0]])
    sim = _sim(world, 1, cfg, x0, wp, [seed])
    clear, beta = np.inf, 0.0
    for _ in range(int(round(T / cfg.dt))):
        sim.substep()
        if not sim.alive[0]:
            break
        clear = min(clear, float(sim.wall_clearance[0]))
        beta = max(beta, abs(float(sim.air.beta[0])))
    return Crosswind(
        clear,
        clear - cfg.guidance.r_clear,
        bool(sim.collision_kind[0] != COLLISION_NONE),
        math.degrees(beta),
        bool(np.isfinite(sim.x).all()),
    )


def test_building_in_crosswind_clearance():
    r = run_crosswind_building()
    assert r.finite and not r.collided
    assert r.clearance > 5.0, r


# ----------------------------------------------------------------------------- Lemma 3
class Lemma3(NamedTuple):
    lowest_agl: float  # m
    final_agl: float  # m
    hit_ground: bool
    finite: bool


def run_lemma3(
    seed: int = 0, T: float = 12.0, h0: float = 150.0, paper_literal: bool = False
) -> Lemma3:
    """One aircraft at h0 AGL commanded to dive at an underground waypoint (45 deg
    below it); ground avoidance must level it off above h_safe = 40 m."""
    cfg = SimConfig(guidance=GuidanceConfig(paper_literal=paper_literal))
    x0 = _start(cfg, [0.0, 0.0, -h0], math.pi / 2)
    wp = np.array([[0.0, 3000.0, 3000.0 - h0]])
    sim = _sim(UrbanMap([]), 1, cfg, x0, wp, [seed])
    low = np.inf
    for _ in range(int(round(T / cfg.dt))):
        sim.substep()
        if not sim.alive[0]:
            break
        low = min(low, float(sim.agl[0]))
    return Lemma3(
        low,
        float(sim.agl[0]),
        bool(sim.collision_kind[0] != COLLISION_NONE),
        bool(np.isfinite(sim.x).all()),
    )


def test_lemma3_levels_off():
    r = run_lemma3()
    assert r.finite and not r.hit_ground
    assert r.lowest_agl > 30.0, r
    assert r.final_agl < 100.0, r  # it did dive and is held there


@pytest.mark.slow
@pytest.mark.parametrize("seed", [1, 2, 3])
def test_lemma3_seeds(seed):
    r = run_lemma3(seed, T=40.0)
    assert not r.hit_ground and r.lowest_agl > 30.0, r


@pytest.mark.slow
@pytest.mark.parametrize("seed", [1, 2, 3])
def test_building_in_crosswind_seeds(seed):
    for off in (-20.0, 0.0, 20.0):
        r = run_crosswind_building(seed, offset_n=off)
        assert not r.collided and r.clearance > 5.0, (off, r)


@pytest.mark.slow
def test_lemma1_more_seeds():
    r = run_lemma1(seeds=tuple(range(3, 11)), T=120.0, dist=(1500.0, 3000.0))
    assert np.all(np.isfinite(r.t_shell)), r


@pytest.mark.slow
def test_paper_literal_outcomes_finite():
    """Paper-literal mode on the other scenarios: finite; outcomes are reported by
    ``scripts/closed_loop_figures.py``, not asserted (PHYSICS §5.4)."""
    assert run_crosswind_building(paper_literal=True).finite
    assert run_lemma3(paper_literal=True).finite


_ = DRYDEN_SIMULINK  # the default turbulence of SimConfig
