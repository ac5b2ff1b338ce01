"""Issue 13's last guidance rules: the residual below the safety layers limited from
the first detection, the detection box scaled with the actual airspeed, and the
collision layer weighing every closing building in its box."""

from __future__ import annotations

import math

import numpy as np
import pytest

from uav_subsume_env.guidance import GuidanceConfig, GuidanceInput, SubsumptionGuidance
from uav_subsume_env.rotations import quat_conjugate, quat_multiply, quat_to_rotvec
from uav_subsume_env.world.urban import Box, DetectionBox, UrbanMap

BELOW = ("waypoint", "residual", "collision", "uav", "ground", "wind")
ABOVE = ("waypoint", "collision", "uav", "ground", "residual", "wind")
BASE = ("waypoint", "collision", "uav", "ground", "wind")


def _input(obstacles=(), h: float = 100.0, v_D: float = 0.0, ground: float = 0.0):
    """One UAV at altitude h flying east at 50 m/s (down speed v_D); ``obstacles``:
    (p_o_n, p_o_dot_n, is_uav, roof_up) of each slot, all valid and in the box."""
    K = max(len(obstacles), 1)
    p_o = np.tile([0.0, 0.0, -h], (1, K, 1))
    p_o_dot, is_uav = np.zeros((1, K, 3)), np.zeros((1, K), bool)
    roof, valid = np.full((1, K), 1e4), np.zeros((1, K), bool)
    for k, (p, pd, uav, top) in enumerate(obstacles):
        p_o[0, k], p_o_dot[0, k], is_uav[0, k] = p, pd, uav
        roof[0, k], valid[0, k] = -top, True
    return GuidanceInput(
        p_n=np.array([[0.0, 0.0, -h]]),
        v_n=np.array([[0.0, 50.0, v_D]]),
        Va=np.array([50.0]),
        x_w_n=np.array([[0.0, 1.0, 0.0]]),
        dt=0.01,
        p_o_n=p_o,
        p_o_dot_n=p_o_dot,
        obstacle_id=np.arange(K)[None],
        is_uav=is_uav,
        valid=valid,
        in_box=valid.copy(),
        roof_D=roof,
        p_g_n=np.array([[0.0, 0.0, -ground]]),
    )


def _run(layers, inp, rotvec, Vd=60.0, **cfg):
    g = SubsumptionGuidance(
        GuidanceConfig(**cfg), 1, layers, waypoints_n=[[0.0, 5000.0, -100.0]]
    )
    out = g(inp, residuals=np.array([rotvec]), Vd=Vd)
    l = layers.index("residual")  # its factor: q_{n,l-1}* (x) q_{n,l}
    q_l = quat_multiply(quat_conjugate(out.q_frames[0, l - 1]), out.q_frames[0, l])
    angle = float(np.linalg.norm(quat_to_rotvec(q_l)))
    return out, angle


# a UAV head-on 800 m ahead at 100 m/s closing: a closest approach in 8 s, inside
# the 10 s warning time but not the uav layer's 6 s horizon
HEAD_ON = ([0.0, 790.0, -100.0], [0.0, -50.0, 0.0], True, 0.0)
RV = [0.0, 0.0, math.radians(25.0)]


@pytest.mark.parametrize(
    "case",
    [
        pytest.param(dict(obstacles=[HEAD_ON]), id="uav"),
        pytest.param(dict(h=50.0, v_D=2.0), id="ground"),
    ],
)
def test_residual_below_limited_from_first_detection(case):
    cfg = GuidanceConfig()
    out, angle = _run(BELOW, _input(**case), RV)
    assert not out.activity[0, BELOW.index("uav")]  # detected, not active
    assert not out.activity[0, BELOW.index("ground")]
    assert angle == pytest.approx(cfg.residual_detect_angle, abs=1e-12)
    assert out.Vd[0] == cfg.Vd  # the speed command capped at Vd
    # the earlier rule: the full angle and speed until a safety layer activates
    out, angle = _run(BELOW, _input(**case), RV, residual_detect_limit=False)
    assert angle == pytest.approx(math.radians(25.0), abs=1e-12)
    assert out.Vd[0] == 60.0
    # above the safety layers nothing is limited (the order is what protects)
    out, angle = _run(ABOVE, _input(**case), RV)
    assert angle == pytest.approx(math.radians(25.0), abs=1e-12)
    assert out.Vd[0] == 60.0


def test_residual_unlimited_in_the_clear():
    far = ([0.0, 1400.0, -100.0], [0.0, -50.0, 0.0], True, 0.0)  # CPA in 14 s
    passing = ([300.0, 100.0, -100.0], [0.0, 50.0, 0.0], True, 0.0)  # parallel
    for obstacles in ([far], [passing], []):
        out, angle = _run(BELOW, _input(obstacles), RV)
        assert angle == pytest.approx(math.radians(25.0), abs=1e-12)
        assert out.Vd[0] == 60.0


def test_box_grows_with_the_airspeed():
    w = UrbanMap([Box([0.0, 300.0], [20.0, 20.0], 200.0)])  # wall 280 m east
    p, xw = np.array([[0.0, 0.0, -100.0]]), np.array([[0.0, 1.0, 0.0]])
    box = DetectionBox(length=250.0, speed_ref=50.0)
    seen = [
        bool(w.detect(p, xw, box, v_n=[[0.0, Va, 0.0]], Va=[Va]).valid[0, 0])
        for Va in (40.0, 50.0, 54.0, 56.0, 70.0)
    ]
    # 250 x max(1, Va / 50) reaches the wall (280 m, less the 5 m inflation) from
    # Va = 55 m/s on
    assert seen == [False, False, False, True, True]
    fixed = DetectionBox(length=250.0)
    assert not w.detect(p, xw, fixed, Va=[70.0]).valid[0, 0]
    with pytest.raises(ValueError, match="speed_ref"):
        DetectionBox(speed_ref=-1.0)
    with pytest.raises(ValueError, match="Va must be finite"):
        w.detect(p, xw, box, Va=[math.nan])


def _collision(obstacles, g=None, h=100.0, **cfg):
    if g is None:
        g = SubsumptionGuidance(
            GuidanceConfig(**cfg), 1, BASE, waypoints_n=[[0.0, 5000.0, -100.0]]
        )
    out = g(_input(obstacles, h=h))
    return out, g.state.collision, g


# flying east: the y axis of the box points south, so north is the left sector
NEAR_LEFT = ([2.0, 200.0, -100.0], [0.0, 0.0, 0.0], False, 120.0)  # climbable
FAR_RIGHT = ([-30.0, 230.0, -100.0], [0.0, 0.0, 0.0], False, 400.0)  # too tall


def test_weighs_every_closing_building():
    # the nearest alone: pass right of it (sign -1) and climb over it (it fits)
    out, lat, _ = _collision([NEAR_LEFT])
    assert out.activity[0, BASE.index("collision")]
    assert lat.sign[0] == -1.0 and lat.climb[0]
    # the tall one to the right weighs more (30/230 > 2/200): the side is to the
    # left; the nearest is still latched and climbed over
    out, lat, _ = _collision([NEAR_LEFT, FAR_RIGHT])
    assert lat.obstacle_id[0] == 0 and lat.sign[0] == 1.0 and lat.climb[0]
    # the earlier rule, and paper_literal: the latched building alone decides
    for cfg in ({"weigh_obstacles": False}, {"paper_literal": True}):
        out, lat, _ = _collision([NEAR_LEFT, FAR_RIGHT], **cfg)
        assert lat.sign[0] == -1.0


def test_climb_lasts_until_over_every_building_near_the_path():
    for weigh in (True, False):
        _, lat, g = _collision([NEAR_LEFT], weigh_obstacles=weigh)
        assert lat.climb[0] and lat.obstacle_id[0] == 0
        # 150 m up: 10 m over the latched roof + margin, the tall one still ahead
        out, lat, g = _collision([NEAR_LEFT, FAR_RIGHT], g=g, h=150.0)
        assert out.activity[0, BASE.index("collision")]
        if weigh:  # the climb goes on over the latched building
            assert lat.obstacle_id[0] == 0 and lat.climb[0]
        else:  # completes, and the tall one is latched anew: too tall, a turn
            assert lat.obstacle_id[0] == 1 and not lat.climb[0]
    # over every roof: the climb completes
    _, lat, g = _collision([NEAR_LEFT])
    out, lat, g = _collision([NEAR_LEFT], g=g, h=150.0)
    assert not out.activity[0, BASE.index("collision")] and lat.obstacle_id[0] == -1


def test_config_checks():
    with pytest.raises(ValueError, match="residual_detect_angle"):
        GuidanceConfig(residual_detect_angle=-0.1)
    with pytest.raises(ValueError, match="residual_warn_time"):
        GuidanceConfig(residual_warn_time=0.0)
