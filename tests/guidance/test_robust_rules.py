"""Issue 13's rules from the residual traces: the governor's feedforward never turns
against the error, the turn around a wall keeps a standoff, and a near, closing UAV
warns the residuals below the safety layers whatever its straight-line prediction."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest
from helpers_guidance import make_input
from test_residual_limits import BASE, BELOW, _input, _run

from uav_subsume_env.guidance import (
    GovernorConfig,
    GuidanceConfig,
    ReferenceGovernor,
    SubsumptionGuidance,
)
from uav_subsume_env.rotations import quat_from_euler, quat_rotate

DT = 0.01


def _governed_turn(ff_guard: float, steps: int = 30, **cfg_kw) -> float:
    """Reference course change [rad] when the target is 60 deg to the right and its
    rate 90 deg/s to the left (the Lemma 2 tangent sliding round a corner)."""
    cfg = GuidanceConfig(governor=GovernorConfig(ff_guard=ff_guard), **cfg_kw)
    gov = ReferenceGovernor(cfg, 1)
    chi0 = 0.0
    x_w = np.array([[1.0, 0.0, 0.0]])
    q_nd = quat_from_euler(np.array([[0.0, 0.0, math.radians(60.0)]]))
    w = np.array([[0.0, 0.0, -math.radians(90.0)]])  # yaw rate left, in d
    out = SimpleNamespace(q_nd=q_nd, w_nd_d=w, w_nd_d_dot=np.zeros((1, 3)))
    for _ in range(steps):
        ref = gov(out, make_input(np.zeros((1, 3)), 50.0 * x_w, dt=DT, x_w_n=x_w))
        x_w = quat_rotate(ref.q_nr, [1.0, 0.0, 0.0])
    return float(ref.chi[0] - chi0)


def test_feedforward_never_turns_against_the_error():
    assert _governed_turn(math.radians(10.0)) > math.radians(5.0)  # to the right
    # the plain sum of PHYSICS 5.6: the feedforward wins, the reference turns left
    assert _governed_turn(0.0) < 0.0
    # paper_literal passes q_nd through: no governor, no guard
    cfg = GuidanceConfig(paper_literal=True)
    assert cfg.governor.ff_guard > 0.0
    turn = _governed_turn(math.radians(10.0), steps=1, paper_literal=True)
    assert turn == pytest.approx(math.radians(60.0), abs=1e-9)  # q_nd as it is
    with pytest.raises(ValueError, match="ff_guard"):
        GovernorConfig(ff_guard=-0.1)
    with pytest.raises(ValueError, match="allowed keys"):
        GuidanceConfig(governor={"ff_gaurd": 0.0})
    assert GuidanceConfig(governor={"ff_guard": 0.0}).governor.ff_guard == 0.0


def _course_past_wall(d: float, **cfg) -> float:
    """Desired course [deg, east = 90] of a UAV flying east with a tall wall ``d``
    metres to its left (north), closing on it, latched by the collision layer."""
    wall = ([d, 0.0, -100.0], [0.0, 0.0, 0.0], False, 400.0)
    g = SubsumptionGuidance(
        GuidanceConfig(**cfg), 1, BASE, waypoints_n=[[1000.0, 5000.0, -100.0]]
    )
    inp = _input([wall])
    inp = inp._replace(
        v_n=np.array([[5.0, 49.75, 0.0]]),
        x_w_n=np.array([[0.1, 0.995, 0.0]]),
    )
    out = g(inp)
    assert out.activity[0, BASE.index("collision")]
    assert g.state.collision.sign[0] == -1.0  # the wall left: pass right
    x_c = quat_rotate(out.q_frames[0, BASE.index("collision")], [1.0, 0.0, 0.0])
    return math.degrees(math.atan2(x_c[1], x_c[0]))


def test_turn_keeps_a_standoff_from_the_wall():
    cfg = GuidanceConfig()
    for d in (5.0, 10.0, 20.0):
        tangent = _course_past_wall(d, standoff_angle=0.0)
        assert tangent == pytest.approx(90.0, abs=1e-6)  # Lemma 2: along the wall
        away = _course_past_wall(d)
        beta = math.degrees(cfg.standoff_angle) * (1.0 - d / cfg.standoff_range)
        assert away == pytest.approx(90.0 + beta, abs=1e-6)  # turned south, away
    # beyond the standoff range: the tangent
    assert _course_past_wall(40.0) == pytest.approx(90.0, abs=1e-6)
    assert GuidanceConfig(paper_literal=True).params.standoff_angle == 0.0
    with pytest.raises(ValueError, match="standoff_angle"):
        GuidanceConfig(standoff_angle=math.pi / 2)
    with pytest.raises(ValueError, match="standoff_range"):
        GuidanceConfig(standoff_range=0.0)


# a UAV 80 m ahead and 40 m to the side, flying east at 45 m/s: closing at 5 m/s,
# its straight line passes 50 m away inside the 10 s warning time (far more than
# uav_miss), but it is near and closing; at 60 m/s it opens
NEAR_CLOSING = ([-40.0, 80.0, -100.0], [0.0, 45.0, 0.0], True, 0.0)
NEAR_OPENING = ([-40.0, 80.0, -100.0], [0.0, 60.0, 0.0], True, 0.0)
RV = [0.0, 0.0, math.radians(25.0)]


def test_near_closing_uav_warns_the_residual():
    cfg = GuidanceConfig()
    out, angle = _run(BELOW, _input([NEAR_CLOSING]), RV)
    assert not out.activity[0, BELOW.index("uav")]
    assert angle == pytest.approx(cfg.residual_detect_angle, abs=1e-12)
    # the straight-line prediction alone does not see it
    _, angle = _run(BELOW, _input([NEAR_CLOSING]), RV, residual_warn_range=0.0)
    assert angle == pytest.approx(math.radians(25.0), abs=1e-9)
    # near but opening: no threat
    _, angle = _run(BELOW, _input([NEAR_OPENING]), RV)
    assert angle == pytest.approx(math.radians(25.0), abs=1e-9)
    with pytest.raises(ValueError, match="residual_warn_range"):
        GuidanceConfig(residual_warn_range=-1.0)


def test_descending_roof_judged_at_the_wall():
    # 190 m up, a 160 m roof 100 m ahead: 10 m over roof + margin now, but sinking
    # at 10 m/s the aircraft reaches the wall 20 m lower: a threat, and the climb
    # over it fits
    roof = ([0.0, 100.0, -190.0], [0.0, 0.0, 0.0], False, 160.0)
    col = BASE.index("collision")
    for v_D, aware, active in (
        (10.0, True, True),
        (10.0, False, False),
        (0.0, True, False),
    ):
        g = SubsumptionGuidance(
            GuidanceConfig(climb_descent_aware=aware),
            1,
            BASE,
            waypoints_n=[[0.0, 5000.0, -190.0]],
        )
        out = g(_input([roof], h=190.0, v_D=v_D))
        assert bool(out.activity[0, col]) is active, (v_D, aware)
        if active:
            assert g.state.collision.climb[0]  # over it, not round it
    assert not GuidanceConfig(paper_literal=True).params.climb_descent_aware
