"""Reference governor (PHYSICS §5.6): no split-S, bank sign, rate consistency."""

import math
from types import SimpleNamespace

import numpy as np
from helpers_guidance import fd_rate, make_input

from uav_subsume_env.guidance import GuidanceConfig, ReferenceGovernor
from uav_subsume_env.rotations import quat_from_euler, quat_rotate

CFG = GuidanceConfig()
DT = 0.01


def _dir(chi, gam):
    return np.array(
        [math.cos(gam) * math.cos(chi), math.cos(gam) * math.sin(chi), -math.sin(gam)]
    )


def _out(q_nd, w=None):
    n = q_nd.shape[0]
    return SimpleNamespace(
        q_nd=q_nd,
        w_nd_d=np.zeros((n, 3)) if w is None else w,
        w_nd_d_dot=np.zeros((n, 3)),
    )


def _fly(gov, q_nd, x_w0, steps, Va=50.0):
    """Open loop: the aircraft's x_w follows the reference exactly."""
    x_w = np.atleast_2d(x_w0)
    refs = []
    for _ in range(steps):
        inp = make_input(np.zeros_like(x_w), Va * x_w, dt=DT, x_w_n=x_w)
        ref = gov(_out(q_nd), inp)
        refs.append(ref)
        x_w = quat_rotate(ref.q_nr, [1.0, 0, 0])
    return refs


def test_no_split_s_descending_west_to_climbing_east():
    gov = ReferenceGovernor(CFG, 1)
    q_nd = quat_from_euler(np.array([[0.0, math.radians(60), math.radians(90)]]))
    refs = _fly(gov, q_nd, _dir(-math.pi / 2, math.radians(-20)), 2500)
    gmax = CFG.governor.gamma_max
    gam = np.array([r.gamma[0] for r in refs])
    assert np.all(np.abs(gam) <= gmax + 1e-12)
    x_r = np.array([quat_rotate(r.q_nr, [1.0, 0, 0])[0] for r in refs])
    assert np.all(np.abs(x_r[:, 2]) <= math.sin(gmax) + 1e-9)  # never near vertical
    assert math.isclose(refs[-1].chi[0], math.pi / 2, abs_tol=1e-3)
    assert math.isclose(gam[-1], gmax, abs_tol=1e-6)
    # the 180 deg reversal keeps one turn side (no dithering)
    chi = np.unwrap(np.array([r.chi[0] for r in refs]))
    assert np.all(np.diff(chi) >= -1e-12) or np.all(np.diff(chi) <= 1e-12)


def test_right_turn_banks_right_wing_down():
    gov = ReferenceGovernor(CFG, 1)
    q_nd = quat_from_euler(np.array([[0.0, 0.0, math.radians(90)]]))  # east
    refs = _fly(gov, q_nd, _dir(0.0, 0.0), 100)  # from north: a right turn
    r = refs[-1]
    assert r.mu[0] > math.radians(20)
    y_r = quat_rotate(r.q_nr, [0.0, 1.0, 0])[0]
    assert y_r[2] > 0.3  # right wing down
    assert np.all([x.mu[0] <= CFG.governor.mu_max + 1e-12 for x in refs])
    # and mirrored for a left turn
    gov.reset()
    refs = _fly(
        gov, quat_from_euler(np.array([[0, 0, -math.pi / 2]])), _dir(0.0, 0.0), 100
    )
    assert refs[-1].mu[0] < -math.radians(20)


def test_w_nr_matches_differenced_q_nr():
    """Analytic w_nr^r vs 2 vec(q_k* (x) q_k+1)/dt through a climbing turn."""
    gov = ReferenceGovernor(CFG, 2)
    q_nd = quat_from_euler(np.array([[0.0, 0.4, 1.5], [0.0, -0.3, -2.5]]))
    x0 = np.stack([_dir(0.0, 0.0), _dir(0.3, 0.1)])
    refs = _fly(gov, q_nd, x0, 400)
    errs, peak = [], 0.0
    for a, b in zip(refs[1:], refs[2:]):
        w_fd = fd_rate(a.q_nr, b.q_nr, DT / 2)  # mean rate over [k, k+1]
        errs.append(np.abs(w_fd - 0.5 * (a.w_nr_r + b.w_nr_r)).max())
        peak = max(peak, np.abs(b.w_nr_r).max())
    # measured 2.1e-3 rad/s at a 2.2 rad/s peak (the initial bank-in): O(dt) from
    # the Euler-integrated chi, gamma and the filtered mu; tolerance 0.5 % of the peak
    assert max(errs) < 5e-3 * peak, (max(errs), peak)
    # unit, sign-continuous
    for a, b in zip(refs, refs[1:]):
        assert np.all(np.sum(a.q_nr * b.q_nr, axis=1) > 0)


def test_paper_literal_passes_through():
    cfg = GuidanceConfig(paper_literal=True)
    gov = ReferenceGovernor(cfg, 1)
    q = quat_from_euler(np.array([[0.3, 0.2, 1.0]]))
    out = SimpleNamespace(
        q_nd=q, w_nd_d=np.array([[0.1, 0.2, 0.3]]), w_nd_d_dot=np.array([[1.0, 0, 0]])
    )
    ref = gov(out, make_input(np.zeros((1, 3)), [[50.0, 0, 0]]))
    assert np.array_equal(ref.q, q) and np.array_equal(ref.w, out.w_nd_d)
    assert np.array_equal(ref.w_dot, out.w_nd_d_dot)
