"""Buildings in three dimensions (issue 13): the collision layer climbs over a building
when it can before the wall, else turns (Lemma 2); the roof below is the ground; the
flyability check."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest

from uav_subsume_env.envs.engine import Engine
from uav_subsume_env.envs.flyability import check_flyability, climb_box_length
from uav_subsume_env.envs.scenario import make_scenario
from uav_subsume_env.guidance import (
    GuidanceConfig,
    GuidanceInput,
    SubsumptionGuidance,
)
from uav_subsume_env.rotations import quat_to_matrix
from uav_subsume_env.world.urban import Box, DetectionBox, UrbanMap, roof_below_k

LAYERS = ("waypoint", "collision", "uav", "ground", "wind")


def _step(roof: float, dist: float = 200.0, **cfg):
    """One guidance step of a UAV 100 m up flying east at 50 m/s toward a wall
    ``dist`` ahead whose roof is ``roof`` m up; returns (output, guidance)."""
    g = SubsumptionGuidance(
        GuidanceConfig(**cfg), 1, LAYERS, waypoints_n=[[0.0, 5000.0, -100.0]]
    )
    p = np.array([[0.0, 0.0, -100.0]])
    v = np.array([[0.0, 50.0, 0.0]])
    inp = GuidanceInput(
        p_n=p,
        v_n=v,
        Va=np.array([50.0]),
        x_w_n=np.array([[0.0, 1.0, 0.0]]),
        dt=0.01,
        p_o_n=np.array([[[2.0, dist, -100.0]]]),  # closest wall point, 2 m left
        p_o_dot_n=np.zeros((1, 1, 3)),
        obstacle_id=np.array([[7]]),
        is_uav=np.zeros((1, 1), bool),
        valid=np.ones((1, 1), bool),
        in_box=np.ones((1, 1), bool),
        roof_D=np.array([[-roof]]),
    )
    return g(inp), g


def _gamma(out) -> float:
    x_d = quat_to_matrix(out.q_nd)[0, :, 0]
    return math.asin(-x_d[2])


def test_climbs_over_when_the_climb_fits():
    cfg = GuidanceConfig()
    reach = cfg.climb_safety * math.tan(cfg.climb_gamma) * (200.0 - 50.0)
    out, g = _step(roof=100.0 + reach - cfg.climb_margin - 1.0)  # fits by 1 m
    assert out.activity[0, LAYERS.index("collision")]
    assert g.state.collision.climb[0]
    assert _gamma(out) == pytest.approx(cfg.climb_gamma, abs=1e-9)
    x_d = quat_to_matrix(out.q_nd)[0, :, 0]
    assert abs(x_d[0]) < 1e-9  # the course is kept: no turn


def test_turns_when_the_climb_does_not_fit_or_paper_literal():
    cfg = GuidanceConfig()
    reach = cfg.climb_safety * math.tan(cfg.climb_gamma) * (200.0 - 50.0)
    for out, g in (
        _step(roof=100.0 + reach - cfg.climb_margin + 1.0),  # 1 m short
        _step(roof=110.0, paper_literal=True),
        _step(roof=110.0, building_climb=False),
    ):
        assert out.activity[0, LAYERS.index("collision")]
        assert not g.state.collision.climb[0]
        x_d = quat_to_matrix(out.q_nd)[0, :, 0]
        assert abs(x_d[0]) > 0.1 and abs(_gamma(out)) < 0.05  # a level turn


def test_completes_over_the_roof():
    out, g = _step(roof=110.0)
    assert g.state.collision.climb[0]
    # 20 m above the roof (roof + climb_margin reached): the latch completes
    inp_p = np.array([[0.0, 0.0, -130.5]])
    st = g.state
    g2 = SubsumptionGuidance(
        GuidanceConfig(), 1, LAYERS, waypoints_n=[[0.0, 5000.0, -100.0]]
    )
    g2.state = st
    inp = GuidanceInput(
        p_n=inp_p, v_n=np.array([[0.0, 50.0, 0.0]]), Va=np.array([50.0]),
        x_w_n=np.array([[0.0, 1.0, 0.0]]), dt=0.01,
        p_o_n=np.array([[[2.0, 150.0, -130.5]]]), p_o_dot_n=np.zeros((1, 1, 3)),
        obstacle_id=np.array([[7]]), is_uav=np.zeros((1, 1), bool),
        valid=np.ones((1, 1), bool), in_box=np.ones((1, 1), bool),
        roof_D=np.array([[-110.0]]),
    )  # fmt: skip
    out2 = g2(inp)
    assert not out2.activity[0, LAYERS.index("collision")]
    assert not g2.state.collision.climb[0]


def test_roof_below_and_descent_aware_detection():
    w = UrbanMap([Box([0.0, 500.0], [50.0, 50.0], 120.0)])
    m = w.arrays
    assert roof_below_k(m, 0.0, 500.0) == pytest.approx(120.0)
    assert roof_below_k(m, 0.0, 600.0) == -math.inf
    # 160 m up, 300 m west of the wall, descending at 10 deg: the roof (120 m) is
    # below h - roof_margin now, but not at the box's far end on the flight path
    p = np.array([[0.0, 150.0, -160.0]])
    v = np.array([[0.0, 50.0 * math.cos(0.1745), 50.0 * math.sin(0.1745)]])
    xw = v / np.linalg.norm(v)
    flat = w.detect(p, xw, DetectionBox(length=400.0), v_n=v)
    aware = w.detect(p, xw, DetectionBox(length=400.0, descent_aware=True), v_n=v)
    assert (flat.index[0] < 0).all() and aware.index[0, 0] == 0


def test_flyability_check():
    paper = make_scenario("paper").flyability()
    assert paper.flyable and paper.turn_diameter == pytest.approx(186.0, abs=1.0)
    trap = make_scenario("trap").flyability()
    assert not trap.flyable and "turning diameter" in trap.reasons[0]
    city = make_scenario("city")
    fly = city.flyability()
    assert fly.flyable and fly.box_length >= fly.climb_box_length
    short = city.replace(guidance_overrides={"box_length": 250.0}).flyability()
    assert not short.flyable and "climb over" in short.reasons[0]
    g = GuidanceConfig()
    want = g.Vd * g.climb_response + (200.0 + g.climb_margin - 90.0) / (
        g.climb_safety * math.tan(g.climb_gamma)
    )
    assert climb_box_length(g, 200.0, 90.0) == pytest.approx(want)
    assert climb_box_length(GuidanceConfig(building_climb=False), 200.0, 90.0) == (
        math.inf
    )
    assert check_flyability(UrbanMap([]), g, 100.0).flyable


def test_engine_warns_for_an_unflyable_scenario():
    from uav_subsume_env.envs import engine

    engine._WARNED.clear()
    with pytest.warns(UserWarning, match="not flyable.*turning diameter"):
        Engine("trap")
    with warnings.catch_warnings():  # once per process
        warnings.simplefilter("error")
        Engine("trap")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        Engine("paper_single")
