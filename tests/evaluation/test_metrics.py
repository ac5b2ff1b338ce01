"""Metrics on hand-made trajectories, and the Wilson interval against known values."""

from __future__ import annotations

import math

import numpy as np
import pytest
from helpers_evaluation import LAYERS, straight_record

from uav_subsume_env.evaluation import (
    aggregate,
    episode_metrics,
    uav_metrics,
    wilson_interval,
)


@pytest.mark.parametrize(
    ("k", "n", "low", "high"),
    [
        (0, 50, 0.0, 0.071348),  # z^2 / (n + z^2)
        (50, 50, 0.928652, 1.0),
        (25, 50, 0.366445, 0.633555),  # published: 0.3664-0.6336
        (1, 10, 0.017876, 0.404150),  # Newcombe (1998), table I: 0.0179-0.4042
    ],
)
def test_wilson_known_values(k, n, low, high):
    iv = wilson_interval(k, n)
    assert iv.rate == pytest.approx(k / n)
    assert iv.low == pytest.approx(low, abs=1e-6)
    assert iv.high == pytest.approx(high, abs=1e-6)


def test_wilson_edges():
    iv = wilson_interval(0, 0)
    assert math.isnan(iv.rate) and math.isnan(iv.low)
    with pytest.raises(ValueError, match="k=3, n=2"):
        wilson_interval(3, 2)
    # symmetric: k/n and (n-k)/n mirror each other
    a, b = wilson_interval(7, 40), wilson_interval(33, 40)
    assert a.low == pytest.approx(1 - b.high) and a.high == pytest.approx(1 - b.low)


def test_straight_flight_metrics():
    rec = straight_record(T=11, dt=1.0, U=2, speed=10.0)
    m = uav_metrics(rec)
    for u in m:
        assert not u.reached and math.isnan(u.time_to_goal)
        assert not u.collided and u.collision_kind == "none"
        assert u.path_length == pytest.approx(100.0)  # 10 s at 10 m/s
        assert u.min_uav_distance == pytest.approx(42.0)
        assert u.min_wall_clearance == pytest.approx(40.0)  # 50 - 10
        assert u.min_agl == pytest.approx(100.0)
        assert u.effort_surfaces == pytest.approx(0.5)  # |(0.3, 0.4, 0)|
        assert u.mean_throttle == pytest.approx(0.5)
        assert u.flight_time == pytest.approx(10.0)
        # samples 3, 4, 5 each credit the 1 s interval that ends there
        assert u.task_time == {
            "waypoint": pytest.approx(10.0),
            "collision": pytest.approx(3.0),
            "ground": 0.0,
            "wind": 0.0,
        }
    ep = episode_metrics(rec)
    assert not ep.success and not ep.any_collision
    assert set(m[0].task_time) == set(LAYERS)


def test_crash_and_arrival():
    rec = straight_record(T=11, dt=1.0, U=2, speed=10.0, crash_at=4, arrive_at=7)
    crashed, arrived = uav_metrics(rec)
    assert crashed.collided and crashed.collision_kind == "building"
    assert crashed.collision_time == pytest.approx(4.0)
    assert not crashed.reached
    # it flew the intervals ending at samples 1..4 (alive at 0..3)
    assert crashed.path_length == pytest.approx(40.0)
    assert crashed.flight_time == pytest.approx(4.0)
    assert crashed.min_wall_clearance == pytest.approx(46.0)  # 50 - 4, at the crash
    assert arrived.reached and arrived.time_to_goal == pytest.approx(7.0)
    assert arrived.path_length == pytest.approx(70.0)
    assert arrived.min_wall_clearance == pytest.approx(43.0)
    ep = episode_metrics(rec)
    assert ep.any_collision and not ep.success and not ep.success_strict


def test_success_and_strict_success():
    rec = straight_record(T=11, U=1)
    arrived = np.zeros_like(rec.arrived)
    arrived[6:] = True
    alive = ~arrived
    ok = rec.replace(arrived=arrived, alive=alive)
    ep = episode_metrics(ok)
    assert ep.success and ep.success_strict
    wall = ok.wall_clearance.copy()
    wall[3] = 4.0  # closer than the 5 m goal, while flying
    ep = episode_metrics(ok.replace(wall_clearance=wall))
    assert ep.success and not ep.success_strict
    wall[3] = 50.0
    wall[8] = -1.0  # after arrival: not counted
    ep = episode_metrics(ok.replace(wall_clearance=wall))
    assert ep.success_strict


def test_inf_and_nan_distances():
    rec = straight_record(T=5, U=1)
    rec = rec.replace(
        uav_distance=np.full((5, 1), np.inf), wall_clearance=np.full((5, 1), np.inf)
    )
    (u,) = uav_metrics(rec)
    assert u.min_uav_distance == math.inf and u.min_wall_clearance == math.inf
    d = episode_metrics(rec).to_dict()
    assert d["min_uav_distance"] is None  # inf -> null in JSON


def test_aggregate_rates_and_worst_cases():
    eps = []
    for i in range(4):
        rec = straight_record(T=11, U=2, crash_at=5 if i == 0 else None)
        arrived = np.zeros_like(rec.arrived)
        if i != 0:
            arrived[8:] = True
        alive = ~arrived & rec.alive
        d = rec.uav_distance.copy()
        d[2] = 10.0 + i
        eps.append(
            episode_metrics(
                rec.replace(arrived=arrived, alive=alive, uav_distance=d, seed=i)
            )
        )
    s = aggregate(eps)
    assert s["episodes"] == 4 and s["uav_flights"] == 8
    assert s["success"]["k"] == 3 and s["success"]["n"] == 4
    assert s["collision"]["k"] == 1
    assert s["uav_collision_building"]["k"] == 1
    assert s["uav_arrival"]["k"] == 6
    assert s["min_uav_distance"]["min"] == pytest.approx(10.0)
    assert s["min_uav_distance"]["median"] == pytest.approx(11.5)
    assert s["failed_seeds"] == [0]
    iv = wilson_interval(3, 4)
    assert s["success"]["low"] == pytest.approx(iv.low)
