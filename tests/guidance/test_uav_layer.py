"""The "uav" layer (UAV-UAV avoidance in the vertical plane, issue 13), in isolation.

Synthetic sensors through :class:`SubsumptionGuidance`: one other UAV as a candidate
(closest point of its protective sphere, centre velocity), no buildings, flat ground.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from uav_subsume_env.guidance import (
    DEFAULT_LAYERS,
    PAPER_LAYERS,
    GuidanceConfig,
    GuidanceInput,
    SubsumptionGuidance,
)
from uav_subsume_env.guidance.tasks import _uav_order
from uav_subsume_env.rotations import quat_to_matrix

CFG = GuidanceConfig()
DT = 0.01


def _inp(p, v, others, ids=None):
    """GuidanceInput for n aircraft, each seeing the UAV centres ``others[i]`` (K, 6:
    position, velocity)."""
    p, v = np.atleast_2d(p).astype(float), np.atleast_2d(v).astype(float)
    others = np.asarray(others, float)
    n, K = others.shape[0], others.shape[1]
    c = others[:, :, 0:3]
    r = c - p[:, None, :]
    d = np.linalg.norm(r, axis=2, keepdims=True)
    p_o = c - CFG.r_uav * r / d  # closest point of the protective sphere
    return GuidanceInput(
        p_n=p,
        v_n=v,
        Va=np.linalg.norm(v, axis=1),
        x_w_n=v / np.linalg.norm(v, axis=1, keepdims=True),
        dt=DT,
        p_o_n=p_o,
        p_o_dot_n=others[:, :, 3:6].copy(),
        obstacle_id=np.arange(K)[None, :].repeat(n, 0) if ids is None else ids,
        is_uav=np.ones((n, K), bool),
        valid=np.ones((n, K), bool),
        in_box=np.ones((n, K), bool),
    )


def _gamma(out) -> np.ndarray:
    """Flight-path angle of x_d [rad] (NED: up is -z)."""
    x_d = quat_to_matrix(out.q_nd)[:, :, 0]
    return np.arcsin(-x_d[:, 2])


def _head_on(dz: float = 2.0):
    """Two UAVs 150 m apart, head-on east/west at 50 m/s, 100 m up; UAV 0 is ``dz``
    higher. Each sees the other (id = the other's index)."""
    p = np.array([[0.0, 0.0, -100.0 - dz], [0.0, 150.0, -100.0]])
    v = np.array([[0.0, 50.0, 0.0], [0.0, -50.0, 0.0]])
    others = np.array([[np.r_[p[1], v[1]]], [np.r_[p[0], v[0]]]])
    ids = np.array([[1], [0]])
    return p, v, others, ids


WPS = np.array([[[0.0, 5000.0, -100.0]], [[0.0, -5000.0, -100.0]]])  # straight on


def _guidance(layers, n=2):
    return SubsumptionGuidance(CFG, n, layers, waypoints_n=WPS[:n])


def test_order_is_antisymmetric():
    rng = np.random.default_rng(0)
    r = rng.normal(size=(2000, 3)) * [100.0, 100.0, 1.0]
    r[::7, 2] = 0.0  # exact ties in altitude
    r[::11, 0] = 0.0
    for tie in (0.0, 0.5, 3.0):
        for x in r:
            a = _uav_order(tie, x[0], x[1], x[2])
            b = _uav_order(tie, -x[0], -x[1], -x[2])
            assert a in (-1.0, 1.0) and a == -b, (tie, x)
    # outside the tie band: the higher one (other below: r_D > 0) climbs
    assert _uav_order(0.5, 10.0, 0.0, 5.0) == 1.0
    assert _uav_order(0.5, 10.0, 0.0, -5.0) == -1.0


def test_head_on_pair_agrees_to_split_vertically():
    p, v, others, ids = _head_on()
    g = _guidance(DEFAULT_LAYERS)
    out = g(_inp(p, v, others, ids))
    k_uav, k_col = DEFAULT_LAYERS.index("uav"), DEFAULT_LAYERS.index("collision")
    assert out.activity[:, k_uav].all()
    assert not out.activity[:, k_col].any()  # buildings only, with the uav layer
    gam = _gamma(out)
    # the higher one climbs, the lower one descends, at uav_gamma; course kept
    np.testing.assert_allclose(gam, [CFG.uav_gamma, -CFG.uav_gamma], atol=1e-12)
    x_d = quat_to_matrix(out.q_nd)[:, :, 0]
    np.testing.assert_allclose(x_d[:, 0], 0.0, atol=1e-12)  # no turn north/south
    np.testing.assert_array_equal(g.state.uav.partner, [1, 0])
    np.testing.assert_array_equal(g.state.uav.direction, [1.0, -1.0])


def test_paper_layers_turn_in_the_horizontal_plane_instead():
    p, v, others, ids = _head_on()
    g = _guidance(PAPER_LAYERS)
    out = g(_inp(p, v, others, ids))
    assert out.activity[:, PAPER_LAYERS.index("collision")].all()
    # level (the waypoint's own 2 m over 5 km aside): a turn, no climb
    np.testing.assert_allclose(_gamma(out), 0.0, atol=1e-3)
    x_d = quat_to_matrix(out.q_nd)[:, :, 0]
    assert (np.abs(x_d[:, 0]) > 0.1).all()


def test_no_threat_no_rotation_bit_for_bit():
    # diverging pair: the uav layer is the identity and the output equals the
    # paper's layers' bit for bit
    p, v, others, ids = _head_on()
    v = -v
    others[0, 0, 3:], others[1, 0, 3:] = v[1], v[0]
    a = _guidance(DEFAULT_LAYERS)(_inp(p, v, others, ids))
    b = _guidance(PAPER_LAYERS)(_inp(p, v, others, ids))
    assert not a.activity.any(axis=0)[DEFAULT_LAYERS.index("uav")]
    np.testing.assert_array_equal(a.q_nd, b.q_nd)
    np.testing.assert_array_equal(a.w_nd_d, b.w_nd_d)


def test_far_or_slow_encounter_does_not_activate():
    # head-on but 1 km apart: closest approach after 10 s > uav_horizon
    p, v, others, ids = _head_on()
    p[1, 1] = others[0, 0, 1] = 1000.0
    out = _guidance(DEFAULT_LAYERS)(_inp(p, v, others, ids))
    assert not out.activity[:, DEFAULT_LAYERS.index("uav")].any()


def test_ground_above_stops_the_descent():
    # the lower UAV is 20 m AGL (below h_safe): the ground layer wins over "descend"
    p, v, others, ids = _head_on()
    p[:, 2] += 80.0  # 22 m and 20 m AGL
    others[0, 0, 2] += 80.0
    others[1, 0, 2] += 80.0
    g = _guidance(DEFAULT_LAYERS)
    out = g(_inp(p, v, others, ids))
    k_uav, k_g = DEFAULT_LAYERS.index("uav"), DEFAULT_LAYERS.index("ground")
    assert out.activity[1, k_uav] and out.activity[1, k_g]
    assert _gamma(out)[1] >= -1e-9  # not descending
    assert _gamma(out)[0] == pytest.approx(CFG.uav_gamma, abs=1e-12)


def test_completion_needs_both_predictions_clear_for_the_hold():
    p, v, others, ids = _head_on()
    g = _guidance(DEFAULT_LAYERS)
    k = DEFAULT_LAYERS.index("uav")
    assert g(_inp(p, v, others, ids)).activity[:, k].all()
    # the other UAV is gone (no valid candidate): still active for uav_hold
    inp = _inp(p, v, others, ids)._replace(valid=np.zeros((2, 1), bool))
    steps = 0
    while g(inp).activity[0, k]:
        steps += 1
        assert steps < 1000
    assert abs(steps - CFG.uav_hold / DT) <= 1
    assert g.state.uav.partner[0] == -1


def test_middle_uav_levels_off():
    # UAV 0 between one above and one below, both closing: it flies level
    p = np.array([[0.0, 0.0, -100.0]])
    v = np.array([[0.0, 50.0, 0.0]])
    others = np.array([[[0.0, 150.0, -105.0, 0.0, -50.0, 0.0],
                        [0.0, 160.0, -95.0, 0.0, -50.0, 0.0]]])  # fmt: skip
    g = _guidance(("waypoint", "uav"), n=1)
    out = g(_inp(p, v, others))
    assert out.activity[0, 1]
    assert _gamma(out)[0] == pytest.approx(0.0, abs=1e-12)


def test_config_checks():
    for bad in (
        {"uav_horizon": 0.0},
        {"uav_miss": -1.0},
        {"uav_gamma": 0.0},
        {"uav_gamma": math.radians(70.0)},
        {"uav_hold": 0.0},
        {"uav_tie": -1.0},
    ):
        with pytest.raises(ValueError, match="uav_"):
            GuidanceConfig(**bad)
