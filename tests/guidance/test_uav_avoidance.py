"""Closed-loop UAV-UAV avoidance in open air (PHYSICS §6.3-6.5, GuidanceConfig.uav_*).

Two UAVs per env, no buildings, calm air, each flying to a waypoint straight through
the other's path: env 0 head-on (with a 5 m lateral offset), env 1 crossing at 90 deg
(arriving at the crossing point together), env 2 converging at 30 deg on a shared
point. The default layers' ``"uav"`` layer (issue 13) must keep 3/4 of ``uav_miss``
between centres by splitting in altitude while keeping the course; with the paper's
layers, the collision layer's ``uav_activation="cpa"`` rule must keep more than 10 m
(the protective sphere), and the PROTO rule (``"desired"``) gets closer than both
(``pytest -s`` prints every figure).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from uav_subsume_env.dynamics import fixedwing as fw
from uav_subsume_env.dynamics.wind import DRYDEN_OFF
from uav_subsume_env.envs.core import SimConfig, Simulator
from uav_subsume_env.guidance import DEFAULT_LAYERS, PAPER_LAYERS
from uav_subsume_env.guidance.tasks import GuidanceConfig
from uav_subsume_env.world.urban import UrbanMap

ALT = -100.0  # NED D [m]
T_END = 16.0  # [s]


def _encounters():
    """(E, 2, 3) starts, (E, 2) headings, (E, 2, 1, 3) waypoints."""
    starts, heads, wps = [], [], []
    # head-on, 800 m apart, 5 m lateral offset, both aiming at the other's start
    a, b = np.array([0.0, 0.0, ALT]), np.array([5.0, 800.0, ALT])
    starts.append([a, b])
    heads.append([math.pi / 2, -math.pi / 2])
    wps.append([[b + [0.0, 1500.0, 0.0]], [a - [0.0, 1500.0, 0.0]]])
    # crossing at 90 deg: both 400 m from the crossing point (0, 400)
    x = np.array([0.0, 400.0, ALT])
    a, b = np.array([0.0, 0.0, ALT]), np.array([-400.0, 400.0, ALT])
    starts.append([a, b])
    heads.append([math.pi / 2, 0.0])
    wps.append([[x + [0.0, 1500.0, 0.0]], [x + [1500.0, 0.0, 0.0]]])
    # converging at 30 deg on a shared point 600 m ahead (the shared-waypoint case)
    x = np.array([0.0, 600.0, ALT])
    th = math.radians(30.0)
    a = np.array([0.0, 0.0, ALT])
    b = x - 600.0 * np.array([math.sin(th), math.cos(th), 0.0])
    starts.append([a, b])
    heads.append([math.pi / 2, math.pi / 2 - th])
    wps.append(
        [
            [x + [0.0, 1500.0, 0.0]],
            [x + 1500.0 * np.array([math.sin(th), math.cos(th), 0.0])],
        ]
    )
    return np.array(starts), np.array(heads), np.array(wps)


def _fly(guidance: GuidanceConfig, layers=PAPER_LAYERS) -> tuple[np.ndarray, ...]:
    """(E,) minimum centre distance [m], (E,) largest horizontal distance of a UAV
    from its straight course [m], (E,) largest altitude difference [m]."""
    cfg = SimConfig(
        guidance=guidance, layers=layers, dryden=DRYDEN_OFF, mean_wind_n=(0.0, 0.0, 0.0)
    )
    starts, heads, wps = _encounters()
    E = len(starts)
    x0 = fw.trim_state(cfg.airframe, 50.0, starts.reshape(-1, 3), heads.reshape(-1))
    sim = Simulator(UrbanMap([]), E, 2, cfg)
    sim.reset(x0.reshape(E, 2, 13), wps, list(range(E)))
    d_min = np.full(E, np.inf)
    off = np.zeros(E)
    dz = np.zeros(E)
    u = np.stack([np.cos(heads), np.sin(heads)], -1)
    for _ in range(int(round(T_END / sim.dt))):
        sim.substep()
        p = np.asarray(sim.x)[:, 0:3].reshape(E, 2, 3)
        d_min = np.minimum(d_min, np.linalg.norm(p[:, 0] - p[:, 1], axis=1))
        rel = p[:, :, 0:2] - starts[:, :, 0:2]
        cross = np.abs(rel[..., 0] * u[..., 1] - rel[..., 1] * u[..., 0])
        off = np.maximum(off, cross.max(axis=1))
        dz = np.maximum(dz, np.abs(p[:, 0, 2] - p[:, 1, 2]))
    return d_min, off, dz  # a collided pair is frozen at contact (< 3 m)


NAMES = ("head-on", "crossing 90", "converging 30")


@pytest.fixture(scope="module")
def flights() -> dict[str, tuple[np.ndarray, ...]]:
    return {
        "uav layer": _fly(GuidanceConfig(), DEFAULT_LAYERS),
        "cpa": _fly(GuidanceConfig(uav_activation="cpa")),
        "desired": _fly(GuidanceConfig(uav_activation="desired")),
    }


def test_uav_layer_separates_in_the_vertical_plane(flights):
    d, off, dz = flights["uav layer"]
    for rule, (dm, o, z) in flights.items():
        for k, name in enumerate(NAMES):
            print(f"{rule:10s} {name:14s} min centre distance {dm[k]:6.1f} m, "
                  f"off course {o[k]:6.1f} m, split {z[k]:5.1f} m")  # fmt: skip
    cfg = GuidanceConfig()
    # keeps most of uav_miss between centres, by climbing / descending, not turning
    assert (d > 0.75 * cfg.uav_miss).all(), dict(zip(NAMES, d.round(1)))
    assert (dz > 0.75 * cfg.uav_miss).all(), dict(zip(NAMES, dz.round(1)))
    assert (off < 5.0).all(), dict(zip(NAMES, off.round(1)))


def test_cpa_rule_keeps_the_sphere(flights):
    d, off, _ = flights["cpa"]
    assert (d > 10.0).all(), dict(zip(NAMES, d.round(1)))
    assert (off > 5.0).any()  # the paper's layers turn


def test_desired_rule_is_worse_in_open_air(flights):
    # the PROTO rule (closing of the lower layers' velocity, box or 60 m) reacts
    # later: closer approaches than "cpa" and the uav layer in every encounter
    d = flights["desired"][0]
    assert (d < flights["cpa"][0]).all() and (d < flights["uav layer"][0]).all()


def test_old_rules_still_reachable():
    assert GuidanceConfig().uav_activation == "desired"
    with pytest.raises(ValueError):
        GuidanceConfig(uav_activation="bogus")
    with pytest.raises(ValueError):
        GuidanceConfig(uav_side="left")
    with pytest.raises(ValueError):
        GuidanceConfig(uav_cpa_release=0.5)
