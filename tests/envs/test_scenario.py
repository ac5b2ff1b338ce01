"""Scenario configs and the registry."""

import math
import pickle

import numpy as np
import pytest

import uav_subsume_env as u
from uav_subsume_env.envs.scenario import (
    RewardConfig,
    Scenario,
    get_scenario,
    make_scenario,
)
from uav_subsume_env.world import PAPER_STARTS, PAPER_WAYPOINTS


def test_builtins_listed():
    for name in ("paper", "city", "trap", "geojson", "paper_single", "city_single"):
        assert name in u.list_scenarios()
        assert name in u.SCENARIOS
        assert isinstance(u.SCENARIOS[name], Scenario)


def test_paper_is_physics_7_2():
    sc = get_scenario("paper")
    assert sc.n_uavs == 7
    np.testing.assert_array_equal(np.array(sc.starts), PAPER_STARTS)
    np.testing.assert_array_equal(np.array(sc.waypoints), PAPER_WAYPOINTS)
    assert sc.waypoints[1][2] == -1000.0  # WP2 at 1000 m altitude
    assert sc.mean_wind_n == (10.0, 0.0, 0.0) and sc.turbulence
    assert (sc.h_safe, sc.r_clear, sc.Vd, sc.r_uav) == (40.0, 5.0, 50.0, 10.0)
    assert sc.time_limit == 200.0 and sc.physics_dt == 0.01
    assert sc.start_heading == pytest.approx(math.pi / 2)
    assert sc.start_jitter == (0.0, 0.0, 0.0)
    assert sc.switch_radii(2).tolist() == [300.0, 100.0]
    assert sc.build_world().n_buildings == 14


def test_city_sizes():
    sc = make_scenario("city", n_uavs=50)
    w = sc.build_world()
    p, hd = sc.nominal_starts(w)
    assert p.shape == (50, 3) and hd.shape == (50,)
    d = np.linalg.norm(p[:, None] - p[None], axis=-1) + np.eye(50) * 1e9
    assert d.min() > 30.0
    assert not w.inside_building(p).any()
    with pytest.raises(ValueError, match="n_uavs"):
        make_scenario("city", n_uavs=51)


def test_frozen_and_replace():
    sc = get_scenario("trap")
    with pytest.raises(AttributeError):
        sc.n_uavs = 3
    assert sc.replace(time_limit=10.0).time_limit == 10.0
    with pytest.raises(ValueError, match="allowed"):
        sc.replace(no_such_field=1)
    assert pickle.loads(pickle.dumps(sc)) == sc


@pytest.mark.parametrize(
    "kw, match",
    [
        ({"action_mode": "joystick"}, "allowed"),
        ({"agent_dt": 0.015}, "whole multiple"),
        ({"layout": "atlantis"}, "allowed"),
        ({"layers": ("waypoint", "magic")}, "allowed"),
        ({"layers": ("waypoint", "ground")}, "residual"),
        ({"obs_dtype": "int8"}, "allowed"),
        ({"rewards": {"bogus": 1.0}}, "allowed keys"),
        ({"guidance_overrides": {"bogus": 1.0}}, "allowed keys"),
        ({"guidance_overrides": [("h_min", 1.0)]}, "guidance_overrides must be a mapp"),
        ({"layout_kwargs": {1: 2}}, "layout_kwargs keys must be strings"),
        ({"time_limit": -1.0}, "> 0"),
        ({"starts": [[0.0, 0.0, -100.0]]}, "n_uavs"),
    ],
)
def test_bad_configs_raise(kw, match):
    with pytest.raises(ValueError, match=match):
        make_scenario("paper", **kw)


def test_register_and_build():
    sc = Scenario(
        name="two_in_trap",
        layout="trap",
        n_uavs=2,
        starts=[[60.0, 0.0, -100.0], [-60.0, 0.0, -100.0]],
        waypoints=[[0.0, 2400.0, -100.0]],
        time_limit=5.0,
    )
    u.register_scenario("two_in_trap_test", sc, overwrite=True)
    with pytest.raises(ValueError, match="already registered"):
        u.register_scenario("two_in_trap_test", sc)
    env = u.parallel_env(scenario="two_in_trap_test")
    assert env.possible_agents == ["uav_0", "uav_1"]
    with pytest.raises(ValueError, match="unknown scenario"):
        u.parallel_env(scenario="nope")


def test_geojson_from_path(tmp_path):
    from uav_subsume_env.world import example_geojson_path

    path = tmp_path / "c.geojson"
    path.write_text(example_geojson_path().read_text())
    sc = u.geojson_scenario(path, n_uavs=2)
    assert sc.build_world().n_buildings > 0
    assert RewardConfig().collision < 0
