"""Subsumption and robustness properties over random geometry (hypothesis)."""

import numpy as np
import pytest
from helpers_guidance import forced_state, make_input, run_compose, x_axis
from hypothesis import given
from hypothesis import strategies as st

from uav_subsume_env.guidance import DEFAULT_LAYERS, GuidanceConfig, SubsumptionGuidance

N = 6
coord = st.floats(-2000, 2000, allow_nan=False)
vec3 = st.tuples(coord, coord, coord)
rot = st.floats(-1.0, 1.0, allow_nan=False)


def arr(strategy, shape):
    return st.lists(strategy, min_size=shape[0], max_size=shape[0]).map(
        lambda x: np.asarray(x, float).reshape(shape)
    )


@given(
    agl=arr(st.floats(0.5, 39.0), (N,)),
    wp=arr(vec3, (N, 3)),
    res=arr(st.tuples(rot, rot, rot), (N, 3)),
    vel=arr(
        st.tuples(st.floats(-50, 50), st.floats(-50, 50), st.floats(-10, 10)), (N, 3)
    ),
)
def test_ground_active_keeps_direction_above_horizon(agl, wp, res, vel):
    """Whatever the waypoint (underground too) and residual below, x_h is not down."""
    cfg = GuidanceConfig()
    layers = ("waypoint", "residual", "collision", "ground")
    p = np.zeros((N, 3))
    p[:, 2] = -agl
    wp = wp.copy()
    wp[:, 2] = np.abs(wp[:, 2]) + 1.0  # underground waypoints
    inp = make_input(p, vel + [0, 0.1, 0])
    s = forced_state(N, layers, cfg, wp[:, None, :])
    r, _ = run_compose(layers, inp, s, cfg, residuals=res)
    on = r.activity[:, 3]
    x_h = x_axis(r.q_frames[:, 3])
    assert np.all(x_h[on, 2] <= 1e-9)
    # and with nothing below it pulling down, ground stays off
    assert np.all(~on | (x_axis(r.q_frames[:, 2])[:, 2] > cfg.descend_on))


@pytest.mark.parametrize("remark2", [True, False])
@given(
    c=arr(vec3, (N, 3)),
    wp=arr(vec3, (N, 3)),
    res=arr(st.tuples(rot, rot, rot), (N, 3)),
    sign=arr(st.sampled_from([-1.0, 1.0]), (N,)),
)
def test_collision_active_never_points_into_obstacle(remark2, c, wp, res, sign):
    """Whatever the residual below, x_c does not point into {x: (x - p_o).c >= 0}."""
    cfg = GuidanceConfig(remark2=remark2)
    layers = ("waypoint", "residual", "collision")
    p = np.tile([0.0, 0.0, -500.0], (N, 1))
    p_o = p + c * 0.1
    inp = make_input(p, np.tile([0.0, 50.0, 0.0], (N, 1)), p_o_n=p_o[:, None, :])
    s = forced_state(N, layers, cfg, wp[:, None, :], coll_sign=sign)
    r, _ = run_compose(layers, inp, s, cfg, residuals=res)
    on = r.activity[:, 2]
    c_n = p_o - p
    if remark2:
        c_n[:, 2] = 0.0
    x_c = x_axis(r.q_frames[:, 2])
    d = np.sum(x_c * c_n, axis=1)
    # 1e-6 rad: the antiparallel fallback of quat_from_two_vectors engages within
    # ~1e-7 rad of s e2 = -c^a and is exact only to that angle
    assert np.all(d[on] <= 1e-6 * (1.0 + np.linalg.norm(c_n[on], axis=1)))


@given(
    p=arr(vec3, (N, 3)),
    v=arr(vec3, (N, 3)),
    wp=arr(vec3, (N, 3)),
    po=arr(vec3, (N, 3)),
    wind=arr(
        st.tuples(st.floats(-15, 15), st.floats(-15, 15), st.floats(-3, 3)), (N, 3)
    ),
    res=arr(st.tuples(rot, rot, rot), (N, 3)),
)
def test_random_geometry_finite_unit(p, v, wp, po, wind, res):
    p = p.copy()
    p[:, 2] = -np.abs(p[:, 2]) * 0.05
    layers = ("waypoint", "residual", "collision", "ground", "wind")
    g = SubsumptionGuidance(GuidanceConfig(), N, layers=layers, waypoints_n=wp[:, None])
    for k in range(3):
        inp = make_input(
            p + v * 0.01 * k,
            v,
            p_o_n=(p + po * 0.05)[:, None, :],
            wind_n=wind,
            p_o_dot_n=np.zeros((N, 1, 3)),
        )
        out = g(inp, res)
        assert np.allclose(np.linalg.norm(out.q_nd, axis=1), 1.0, atol=1e-9)
        for f in (out.q_nd, out.w_nd_d, out.w_nd_d_dot):
            assert np.all(np.isfinite(f))


def _singular_cases():
    """Aircraft i: a named singular geometry."""
    up = [0, 0, -1.0]
    return {
        "waypoint directly above": ([0, 0, -100.0], [0, 50, 0], [0, 0, -900.0]),
        "waypoint directly below": ([0, 0, -100.0], [0, 0, 50], [0, 0, 0.0]),
        "at the waypoint (|e| = 0)": ([0, 0, -100.0], [0, 50, 0], [0, 0, -100.0]),
        "waypoint due south, climbing": ([0, 0, -100.0], [-50, 0, 0], [-3000, 0, -900]),
        "obstacle exactly ahead": ([0, 0, -100.0], [0, 50, 0], [0, 3000, -100.0]),
        "zero velocity": ([0, 0, -100.0], [0, 0, 0], [0, 3000, -100.0]),
        "vertical flight": ([0, 0, -100.0], up, [0, 3000, -100.0]),
        "on the ground (|h| = 0)": ([0, 0, 0.0], [0, 50, 5], [0, 3000, 0.0]),
    }


@pytest.mark.parametrize("remark2", [True, False])
def test_singular_geometries_give_no_nan(remark2):
    cases = _singular_cases()
    p = np.array([c[0] for c in cases.values()])
    v = np.array([c[1] for c in cases.values()], float)
    wp = np.array([c[2] for c in cases.values()])
    n = len(p)
    # obstacle exactly ahead along v (or at the aircraft itself: |c| = 0)
    p_o = np.stack([p + [0, 120, 0], p, p + [0, 0, -30]], axis=1)
    cfg = GuidanceConfig(remark2=remark2, h_safe=200.0)
    for layers in (DEFAULT_LAYERS, ("collision", "ground", "waypoint", "wind")):
        g = SubsumptionGuidance(cfg, n, layers=layers, waypoints_n=wp[:, None])
        for k in range(3):
            inp = make_input(
                p, v, p_o_n=p_o, wind_n=[10.0, 0, 0], x_w_n=np.tile([0, 1.0, 0], (n, 1))
            )
            out = g(inp)
            for f in (out.q_nd, out.w_nd_d, out.w_nd_d_dot):
                assert np.all(np.isfinite(f)), (layers, k)
            assert np.allclose(np.linalg.norm(out.q_nd, axis=1), 1.0, atol=1e-9)


@pytest.mark.parametrize("side, expect_s, turn", [(-1.0, -1.0, 1.0), (1.0, 1.0, -1.0)])
def test_sector_rule_obstacle_left_passes_right(side, expect_s, turn):
    """Heading north, obstacle ahead and to the left (west): s = -1, turn right."""
    cfg = GuidanceConfig(wind_compensation=False)
    g = SubsumptionGuidance(cfg, 1, waypoints_n=[[5000, 0, -100.0]])
    p = np.array([[0, 0, -100.0]])
    v = np.array([[50, 0, 0.0]])
    p_o = np.array([[[150, 5.0 * side, -100]]])  # y_w = 5 side
    out = g(make_input(p, v, p_o_n=p_o))
    assert out.active("collision")[0]
    assert out.collision_sign[0] == expect_s
    x_d = x_axis(out.q_nd)[0]
    assert np.sign(x_d[1]) == turn  # east component: right turn for a left obstacle
    # latched: the sign holds while the obstacle drifts to the other side
    out = g(make_input(p + [1, 0, 0], v, p_o_n=p_o * [1, -1, 1]))
    assert out.active("collision")[0] and out.collision_sign[0] == expect_s
