"""Eqs. 7, 9, 13 and 19 against finite differences along smooth synthetic trajectories.

Only the components the design defines are compared (PHYSICS §6.2, §8 item 6): the
line-of-sight construction fixes the rate of the composite frame perpendicular to the
top active task's line of sight, whatever the lower layers omit (eq. 9 omits c's rate
about y_c, the e-frame's roll is not modelled). So: waypoint alone -> y, z of w_ne^e;
with collision on top -> x, z of w_nc^c; with ground on top -> x, y of w_nh^h.
Central differences with h = 1e-4 s; measured errors 1e-13 to 3e-9 rad/s; the stated
tolerance is 1e-6 rad/s.
"""

import math

import numpy as np
import pytest
from helpers_guidance import fd_rate, forced_state, make_input, run_compose

from uav_subsume_env.guidance import Frame, GuidanceConfig, waypoint_task
from uav_subsume_env.rotations import mat_vec, quat_rotate, quat_to_matrix, skew_pinv

TOL = 1e-6  # rad/s
H = 1e-4  # s
CFG = GuidanceConfig()

# three aircraft: climbing turn, descending, near-vertical line of sight
P0 = np.array([[0, 0, -100.0], [200, -100, -60], [10, 5, -300]])
V0 = np.array([[3, 50, -2.0], [-5, 45, 4], [1, 20, -8]])
A0 = np.array([[4, -1, 0.5], [-2, 3, -1], [0.5, 1, 2]])
WP = np.array([[300, 2500, -400.0], [0, 900, 0], [12, 6, -1500]])


def traj(t):
    """Position and velocity at time t, (3, 3) each."""
    return P0 + V0 * t + 0.5 * A0 * t * t, V0 + A0 * t


@pytest.mark.parametrize("literal", [False, True])
@pytest.mark.parametrize("t", [0.0, 1.3])
def test_eq7_yz_against_differenced_q_ne(t, literal):
    cfg = GuidanceConfig(paper_literal=literal)

    def q_w(tt):
        p, v = traj(tt)
        out = waypoint_task(Frame.ned(3), p, v, WP, cfg)
        return out.q, out.w

    (qm, _), (_, w0), (qp, _) = q_w(t - H), q_w(t), q_w(t + H)
    w_fd = fd_rate(qm, qp, H)
    assert np.max(np.abs(w_fd[:, 1:] - w0[:, 1:])) < TOL
    assert np.all(w0[:, 0] == 0.0)  # eq. 7 has no component along e


def test_eq7_equals_line_of_sight_rate():
    t = 0.7

    def e_hat(tt):
        p, _ = traj(tt)
        e = WP - p
        return e / np.linalg.norm(e, axis=1, keepdims=True)

    p, v = traj(t)
    out = waypoint_task(Frame.ned(3), p, v, WP, CFG)
    de = (e_hat(t + H) - e_hat(t - H)) / (2 * H)
    w_los_n = np.cross(e_hat(t), de)  # rate of the LOS direction, in n
    w_n = mat_vec(quat_to_matrix(out.q), out.w)  # R_e^n w_ne^e
    assert np.max(np.abs(w_n - w_los_n)) < TOL


def _obstacle(t, ground=False):
    """A sliding closest point ahead of each aircraft (moves with p_o_dot)."""
    if ground:  # ahead and a little above the descending line of sight
        p_o0 = np.array([[60, 180, -110.0], [180, 60, -70], [150, 30, -240]])
    else:
        p_o0 = np.array([[60, 180, -90.0], [180, 60, -70], [-40, 60, -380]])
    p_o_dot = np.array([[0, 20, 0.0], [3, 0, 0], [0, 0, 0]])
    return (p_o0 + p_o_dot * t)[:, None, :], p_o_dot[:, None, :]


WP_GROUND = np.array([[300, 2500, 0.0], [0, 900, 0], [500, 6, 0]])


def _composite(layers, t, cfg, coll_sign=1.0, ground=False):
    p, v = traj(t)
    p_o, p_o_dot = _obstacle(t, ground)
    p_g = p * [1, 1, 0]  # flat ground, the point under each aircraft
    inp = make_input(
        p, v, p_o_n=p_o, p_o_dot_n=p_o_dot, p_g_n=p_g, p_g_dot_n=v * [1, 1, 0]
    )
    wp = WP_GROUND if ground else WP
    st = forced_state(
        3, layers, cfg, wp[:, None, :], coll_sign=coll_sign, ground=ground
    )
    res, _ = run_compose(layers, inp, st, cfg)
    return res, inp


@pytest.mark.parametrize("remark2", [True, False])
@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_eq9_through_composite_xz(remark2, sign):
    cfg = GuidanceConfig(remark2=remark2)
    layers = ("waypoint", "collision")
    t = 0.4
    rm, _ = _composite(layers, t - H, cfg, sign)
    r0, _ = _composite(layers, t, cfg, sign)
    rp, _ = _composite(layers, t + H, cfg, sign)
    assert r0.activity.all()
    w_fd = fd_rate(rm.q_frames[:, 1], rp.q_frames[:, 1], H)
    w_19 = r0.w_frames[:, 1]  # eq. 3/19 with two layers: R_e^c w_ne^e + w_ec^c
    err = np.abs(w_fd - w_19)[:, [0, 2]]
    assert np.max(err) < TOL


@pytest.mark.parametrize("remark2", [True, False])
def test_eq13_through_composite_xy(remark2):
    cfg = GuidanceConfig(remark2=remark2, ground_release=math.inf)
    layers = ("waypoint", "collision", "ground")
    t = 0.4
    rm, _ = _composite(layers, t - H, cfg, 1.0, ground=True)
    r0, _ = _composite(layers, t, cfg, 1.0, ground=True)
    rp, _ = _composite(layers, t + H, cfg, 1.0, ground=True)
    assert r0.activity.all()
    w_fd = fd_rate(rm.q_frames[:, 2], rp.q_frames[:, 2], H)
    w_3 = r0.w_frames[:, 2]  # eq. 3
    assert np.max(np.abs(w_fd - w_3)[:, :2]) < TOL


def test_eq13_corrected_literal_matches_layer_rate():
    """Corrected eq. 13 written out term by term equals the layer's rate."""
    cfg = GuidanceConfig(ground_release=math.inf)  # held active above the release
    layers = ("waypoint", "collision", "ground")
    r, inp = _composite(layers, 0.4, cfg, 1.0, ground=True)
    q_ne, q_ec, q_ch = (r.q_layers[:, i] for i in range(3))
    w_ne_e, w_ec_c = r.w_layers[:, 0], r.w_layers[:, 1]
    R_e_n, R_c_e, R_h_c = (
        quat_to_matrix(q_ne),
        quat_to_matrix(q_ec),
        quat_to_matrix(q_ch),
    )
    T = np.swapaxes
    R_n_e, R_e_c, R_c_h = T(R_e_n, 1, 2), T(R_c_e, 1, 2), T(R_h_c, 1, 2)
    R_e_h = R_c_h @ R_e_c
    R_n_h = R_e_h @ R_n_e
    h_n = (inp.p_g_n - inp.p_n) * [0, 0, 1]  # Remark 2
    h_dot_n = (inp.p_g_dot_n - inp.v_n) * [0, 0, 1]
    h_e = mat_vec(R_n_e, h_n)
    h_c = mat_vec(R_e_c, h_e)
    h_h = np.zeros((3, 3))
    h_h[:, 2] = np.linalg.norm(h_n, axis=1)
    w_ch_h = mat_vec(
        skew_pinv(h_h),
        mat_vec(R_c_h, np.cross(w_ec_c, h_c))
        + mat_vec(R_e_h, np.cross(w_ne_e, h_e))
        - mat_vec(R_n_h, h_dot_n),
    )  # eq. 13, corrected (PHYSICS §6.6)
    assert np.allclose(w_ch_h, r.w_layers[:, 2], atol=1e-12)
    # h^h = R_c^h h^c lies on z_h (eq. 15)
    assert np.allclose(mat_vec(R_c_h, h_c), h_h, atol=1e-9)
    assert np.allclose(
        quat_rotate(r.q_frames[:, 2], [0, 0, 1.0]), [0, 0, 1.0], atol=1e-12
    )
