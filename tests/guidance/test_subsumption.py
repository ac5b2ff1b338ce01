"""Composition identities (eqs. 18-19), residual slots, layer validation, filters."""

import math
from dataclasses import replace

import numpy as np
import pytest
from helpers_guidance import forced_state, make_input, run_compose

from uav_subsume_env.guidance import (
    PAPER_LAYERS,
    FilterState,
    Frame,
    GuidanceConfig,
    SubsumptionGuidance,
    eq18_19,
    filter_step,
    validate_layers,
    waypoint_task,
)
from uav_subsume_env.rotations import quat_conjugate, quat_multiply, quat_to_rotvec

CFG = GuidanceConfig()


def _scenario(n=4):
    """Aircraft heading east at 100 m, a building ahead, one low over the ground."""
    p = np.array([[0, 0, -100.0], [300, 2500, -35], [-300, 0, -100], [0, 500, -100]])[
        :n
    ]
    v = np.array([[0, 50, 1.0], [0, 50, 3], [2, 49, 0], [0, 50, 0]])[:n]
    p_o = np.array([[0, 120, -100.0], [300, 4000, 0], [-305, 150, -100], [0, 9e3, 0]])
    return p, v, p_o[:n, None, :]


def _run(layers, residual_fn=None, n_steps=60, config=CFG):
    p, v, p_o = _scenario()
    g = SubsumptionGuidance(
        config, 4, layers=layers, waypoints_n=[[0, 3200, 0], [0, 6500, -1000]]
    )
    outs = []
    for k in range(n_steps):
        pk = p + v * 0.01 * k
        inp = make_input(pk, v, p_o_n=p_o, wind_n=[10.0, 0, 0])
        res = None if residual_fn is None else residual_fn(k)
        outs.append(g(inp, res))
    return outs


def test_all_tasks_inactive_gives_q_ne_exactly():
    p, v, _ = _scenario()
    inp = make_input(p * [1, 1, 10], v)  # 1000 m up, no obstacles, no wind
    st = forced_state(4, PAPER_LAYERS, CFG, [[0, 3200, -1000]])
    res, _ = run_compose(PAPER_LAYERS, inp, st)
    assert not res.activity[:, 1:].any()
    q_ne = waypoint_task(
        Frame.ned(4), inp.p_n, inp.v_n, np.tile([0, 3200, -1000.0], (4, 1)), CFG
    ).q
    assert np.array_equal(res.q_nd, q_ne)
    assert np.array_equal(res.q_frames[:, 0], q_ne)
    # inactive layers contribute the identity and zero rate
    assert np.array_equal(
        res.q_layers[:, 1:], np.broadcast_to([1.0, 0, 0, 0], (4, 3, 4))
    )
    assert np.array_equal(res.w_layers[:, 1:], np.zeros((4, 3, 3)))


@pytest.mark.parametrize("rate", ["zero", "difference"])
@pytest.mark.parametrize(
    "layers",
    [
        ("waypoint", "residual", "collision", "ground", "wind"),
        (
            "residual_a",
            "waypoint",
            "collision",
            "residual_b",
            "ground",
            "wind",
            "residual_c",
        ),
    ],
)
def test_zero_residual_is_baseline_bit_for_bit(layers, rate):
    cfg = replace(CFG, residual_rate=rate)
    base = _run(PAPER_LAYERS, config=cfg)
    with_res = _run(layers, config=cfg)
    act = np.array([o.activity for o in base]).any(axis=0)
    assert act[:, 1].any() and act[:, 2].any() and act[:, 3].any()  # tasks engaged
    for a, b in zip(base, with_res):
        for f in ("q_nd", "w_nd_d", "w_nd_d_dot", "arrived", "collision_sign"):
            assert np.array_equal(getattr(a, f), getattr(b, f)), f


def test_nonzero_residual_changes_output_and_is_clipped():
    rv = np.array([[0, 0, 2.0]] * 4)  # 2 rad, clipped to 30 deg
    outs = _run(("waypoint", "residual"), residual_fn=lambda k: rv, n_steps=2)
    base = _run(("waypoint",), n_steps=2)
    q_r = outs[-1].q_frames[:, 1]
    q_e = base[-1].q_frames[:, 0]
    ang = np.linalg.norm(
        quat_to_rotvec(quat_multiply(quat_conjugate(q_e), q_r)), axis=1
    )
    assert np.allclose(ang, CFG.residual_max_angle, atol=1e-12)
    assert outs[-1].activity[:, 1].all()


def test_eq18_19_literal_equals_recursive_compose():
    outs = _run(PAPER_LAYERS, n_steps=30)
    p, v, p_o = _scenario()
    g = SubsumptionGuidance(CFG, 4, waypoints_n=[[0, 3200, 0]])
    for k in range(30):
        inp = make_input(p + v * 0.01 * k, v, p_o_n=p_o, wind_n=[10.0, 0, 0])
        st = g.state
        res, _ = run_compose(PAPER_LAYERS, inp, st)
        g(inp)
        ql, wl = res.q_layers, res.w_layers
        q_nd, w_nd_d = eq18_19(
            ql[:, 0],
            wl[:, 0],
            ql[:, 1],
            wl[:, 1],
            ql[:, 2],
            wl[:, 2],
            ql[:, 3],
            wl[:, 3],
        )
        assert np.allclose(q_nd, res.q_nd, atol=1e-14)
        assert np.allclose(w_nd_d, res.w_nd_d, atol=1e-14)
    assert outs


def test_sign_continuity_and_unit_norm():
    outs = _run(PAPER_LAYERS, n_steps=80)
    for a, b in zip(outs, outs[1:]):
        assert np.all(np.sum(a.q_nd * b.q_nd, axis=1) >= 0)
        assert np.allclose(np.linalg.norm(b.q_nd, axis=1), 1.0, atol=1e-12)


def test_reset_mask_restores_fresh_state():
    p, v, p_o = _scenario()
    g = SubsumptionGuidance(CFG, 4, waypoints_n=[[0, 3200, 0]])
    inp = make_input(p, v, p_o_n=p_o)
    first = g(inp)
    for _ in range(20):
        g(inp)
    g.reset(np.array([True, False, False, True]))
    again = g(inp)
    assert np.array_equal(again.q_nd[[0, 3]], first.q_nd[[0, 3]])
    assert np.array_equal(again.w_nd_d_dot[[0, 3]], first.w_nd_d_dot[[0, 3]])


def test_waypoint_switching_and_arrival():
    g = SubsumptionGuidance(
        CFG, 2, layers=("waypoint",), waypoints_n=[[0, 1000, -100], [0, 2000, -100]]
    )
    v = np.array([[0, 50, 0.0]] * 2)
    out = g(make_input([[0, 0, -100], [0, 750, -100]], v))
    assert list(out.wp_index) == [0, 1] and not out.arrived.any()  # 250 < R_sw 300
    out = g(make_input([[0, 0, -100], [0, 1950, -100]], v))
    assert list(out.arrived) == [False, True]  # 50 < R_sw_final 100


def test_layer_validation_names_allowed():
    assert validate_layers(["ground", "residual_x"]) == ("ground", "residual_x")
    with pytest.raises(
        ValueError, match="allowed: waypoint, collision, uav, ground, wind"
    ):
        validate_layers(("waypoint", "colision"))
    with pytest.raises(ValueError, match="repeated"):
        validate_layers(("waypoint", "residual", "residual"))
    with pytest.raises(ValueError, match="sequence of names, got int"):
        validate_layers(5)
    with pytest.raises(ValueError, match="sequence of names, got the string"):
        validate_layers("waypoint")
    with pytest.raises(ValueError, match="GuidanceConfig.h_safe"):
        GuidanceConfig(h_safe=-1.0)
    with pytest.raises(ValueError, match="filter_method"):
        GuidanceConfig(filter_method="euler")


def test_bad_residual_shape_and_nan():
    g = SubsumptionGuidance(CFG, 2, layers=("waypoint", "residual_0", "residual_1"))
    inp = make_input([[0, 0, -100]] * 2, [[0, 50, 0.0]] * 2)
    with pytest.raises(ValueError, match=r"\(2, 2, 3\)"):
        g(inp, np.zeros((2, 3)))
    with pytest.raises(ValueError, match="non-finite"):
        g(inp, {"residual_1": np.full((2, 3), np.nan)})


@pytest.mark.parametrize("method", ["exact", "semi_implicit"])
def test_filter_step_response(method):
    w, dt = 5.0, 0.01
    st = FilterState(np.zeros((1, 1)), np.zeros((1, 1)), np.zeros(1, bool))
    xs = []
    for _ in range(200):
        st = filter_step(st, np.ones((1, 1)), dt, w, method=method)
        xs.append(st.x[0, 0])
    t = dt * np.arange(1, 201)
    exact = 1 - np.exp(-w * t) * (1 + w * t)  # zeta = 1 step response
    tol = 1e-12 if method == "exact" else 0.03
    assert np.max(np.abs(np.array(xs) - exact)) < tol
    # derivative tracks a ramp
    st = FilterState(np.zeros((1, 1)), np.zeros((1, 1)), np.ones(1, bool))
    for k in range(400):
        st = filter_step(st, np.full((1, 1), 2.0 * k * dt), dt, w, method=method)
    assert math.isclose(st.x_dot[0, 0], 2.0, rel_tol=1e-3)


@pytest.mark.parametrize("speed_subsumption", [True, False])
def test_residual_speed_is_subsumed_by_active_safety_layers(speed_subsumption):
    """A residual's airspeed command obeys the same priority as its rotation: while
    collision or ground avoidance (above the slot) is active it may slow the UAV but
    not speed it up beyond Vd; with the slot above them nothing is capped."""
    cfg = replace(CFG, speed_subsumption=speed_subsumption)
    p, v, p_o = _scenario()
    below = ("waypoint", "residual", "collision", "ground", "wind")
    above = ("waypoint", "collision", "ground", "residual", "wind")
    for layers in (below, above):
        g = SubsumptionGuidance(
            cfg, 4, layers=layers, waypoints_n=[[0, 3200, 0], [0, 6500, -1000]]
        )
        i_safe = [layers.index("collision"), layers.index("ground")]
        seen = np.zeros(4, bool)
        for k in range(40):
            inp = make_input(p + v * 0.01 * k, v, p_o_n=p_o, wind_n=[10.0, 0, 0])
            fast = g(inp, np.zeros((4, 3)), Vd=np.array([60.0, 60.0, 60.0, 60.0]))
            slow = g(inp, np.zeros((4, 3)), Vd=42.0)
            safe = fast.activity[:, i_safe].any(axis=1)
            seen |= safe
            capped = safe & speed_subsumption & (layers == below)
            np.testing.assert_array_equal(fast.Vd, np.where(capped, CFG.Vd, 60.0))
            np.testing.assert_array_equal(slow.Vd, 42.0)  # slowing down is allowed
        assert seen[:2].all() and not seen[3]  # aircraft 0, 1 engaged; 3 free
