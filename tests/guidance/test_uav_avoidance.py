"""Closed-loop UAV-UAV avoidance in open air (PHYSICS §6.3-6.5, GuidanceConfig.uav_*).

Two UAVs per env, no buildings, calm air, each flying to a waypoint straight through
the other's path: env 0 head-on (with a 5 m lateral offset), env 1 crossing at 90 deg
(arriving at the crossing point together), env 2 converging at 30 deg on a shared
point. The ``uav_activation="cpa"`` rule (activation from the closest point of
approach of the actual or desired relative motion) must keep more than 10 m between
centres (the protective sphere). The default PROTO rule (``"desired"``: closing of
the lower layer's velocity, box or 60 m proximity; better in the 7-UAV city run, see
GuidanceConfig) is flown too and its result only reported (``pytest -s``).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from uav_subsume_env.dynamics import fixedwing as fw
from uav_subsume_env.dynamics.wind import DRYDEN_OFF
from uav_subsume_env.envs.core import SimConfig, Simulator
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


def _fly(guidance: GuidanceConfig) -> np.ndarray:
    """(E,) minimum centre distance over the flight [m]."""
    cfg = SimConfig(guidance=guidance, dryden=DRYDEN_OFF, mean_wind_n=(0.0, 0.0, 0.0))
    starts, heads, wps = _encounters()
    E = len(starts)
    x0 = fw.trim_state(cfg.airframe, 50.0, starts.reshape(-1, 3), heads.reshape(-1))
    sim = Simulator(UrbanMap([]), E, 2, cfg)
    sim.reset(x0.reshape(E, 2, 13), wps, list(range(E)))
    d_min = np.full(E, np.inf)
    for _ in range(int(round(T_END / sim.dt))):
        sim.substep()
        p = np.asarray(sim.x)[:, 0:3].reshape(E, 2, 3)
        d_min = np.minimum(d_min, np.linalg.norm(p[:, 0] - p[:, 1], axis=1))
    return d_min  # a collided pair is frozen at contact (< 3 m)


@pytest.fixture(scope="module")
def old_rule() -> np.ndarray:
    return _fly(GuidanceConfig(uav_activation="desired"))


def test_cpa_rule_keeps_the_sphere(old_rule):
    new = _fly(GuidanceConfig(uav_activation="cpa"))
    names = ("head-on", "crossing 90", "converging 30")
    for k, name in enumerate(names):
        print(f"{name:14s} min centre distance: cpa {new[k]:6.1f} m, "
              f"desired (old) {old_rule[k]:6.1f} m")  # fmt: skip
    assert GuidanceConfig().uav_activation == "desired"
    assert (new > 10.0).all(), dict(zip(names, new.round(1)))


def test_old_rule_still_reachable(old_rule):
    assert np.isfinite(old_rule).all()
    with pytest.raises(ValueError):
        GuidanceConfig(uav_activation="bogus")
    with pytest.raises(ValueError):
        GuidanceConfig(uav_side="left")
    with pytest.raises(ValueError):
        GuidanceConfig(uav_cpa_release=0.5)
