"""Six-DOF fixed-wing model against the published check vectors (PHYSICS.md §3).

Measured figures quoted in docstrings come from this implementation (numpy, RK4,
dt = 0.01 s).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from uav_subsume_env.dynamics import fixedwing as fw
from uav_subsume_env.dynamics.airframe import AEROSONDE_50, AEROSONDE_MAVSIM
from uav_subsume_env.rotations import (
    quat_from_euler,
    quat_multiply,
    quat_normalize,
    quat_to_euler,
    quat_to_matrix,
    skew,
)

A, B = AEROSONDE_MAVSIM, AEROSONDE_50
DT = 0.01

# T2 case 1 [S2]
X_T2 = np.array([0, 0, 0, 25.0, 0, 0, 1, 0, 0, 0, 0, 0, 0])
D_T2 = np.array([-0.2, 0.0, 0.005, 0.5])
# T3 [S2]
X_T3 = np.array(
    [61.9506532, 22.2940203, -110.837551, 27.3465947, 0.619628233, 1.42257772,
     0.938688796, 0.247421558, 0.0656821468, 0.230936730, 0.00498772167, 0.168736005,
     0.171797313]
)  # fmt: skip
D_T3 = np.array([-0.15705144, 0.01788999, 0.01084654, 1.0])
GUST_T3 = np.array([-0.00165177, -0.00475441, -0.01717199])


def test_slices_and_layout():
    x = np.arange(13.0)
    assert list(x[fw.P_N]) == [0, 1, 2] and list(x[fw.V_B]) == [3, 4, 5]
    assert list(x[fw.Q_NB]) == [6, 7, 8, 9] and list(x[fw.W_NB_B]) == [10, 11, 12]
    assert np.tile(x, (2, 1))[fw.W_NB_B].shape == (2, 3)


def test_t1_rigid_body():
    x = np.array([5, 2, -20, 5, 0, 0, 1, 0, 0, 0, 1, 0.5, 0.0])
    expected = [5, 0, 0, 0.90909091, 0.45454545, 2.5, 0, 0.5, 0.25, 0, 0.06073576,
                12.22872247, -0.08413156]  # fmt: skip
    x_dot = fw.derivatives(A, x, [10.0, 5.0, 0.0], [0.0, 14.0, 0.0])
    np.testing.assert_allclose(x_dot, expected, rtol=0, atol=1e-7)
    # same through the generic form J w_dot = -w x J w + tau
    w = x[10:13]
    w_dot = A.J_inv @ (np.array([0, 14.0, 0]) - np.cross(w, A.J @ w))
    np.testing.assert_allclose(x_dot[10:13], w_dot, rtol=1e-13, atol=1e-14)


def test_t2_propulsion_forces_moments_rates():
    T_p, Q_p = fw.propulsion(A, 25.0, 0.5)
    assert T_p == pytest.approx(-12.43072534597213, rel=1e-12)
    assert Q_p == pytest.approx(-0.49879620097737787, rel=1e-12)
    f_b, tau_b = fw.forces_moments(A, X_T2, D_T2, np.zeros(3))
    np.testing.assert_allclose(
        f_b, [-12.109717001006562, 0.20707328125, 63.44373750624077], rtol=1e-12
    )
    np.testing.assert_allclose(
        tau_b, [0.5063701133123779, 8.75643373378125, -0.21774997963125006], rtol=1e-12
    )
    x_dot = fw.derivatives(A, X_T2, f_b, tau_b)
    np.testing.assert_allclose(
        x_dot[3:6], [-1.1008833637278692, 0.01882484375, 5.767612500567343], rtol=1e-12
    )
    np.testing.assert_allclose(
        x_dot[10:13],
        [0.6021690003674433, 7.714919589234582, -0.08257466286924951],
        rtol=1e-12,
    )


def test_t3_gust_in_body_axes():
    air = fw.air_data(X_T3, None, GUST_T3)
    assert air.Va == pytest.approx(27.39323489287441, rel=1e-9)
    assert air.alpha == pytest.approx(0.05259649205640062, rel=1e-9)
    assert air.beta == pytest.approx(0.0228012, abs=1e-4)
    assert air.beta == pytest.approx(math.asin(air.vr_b[1] / air.Va), abs=1e-15)
    T_p, Q_p = fw.propulsion(A, air.Va, 1.0)
    assert T_p == pytest.approx(31.31315544701058, rel=1e-6)
    assert Q_p == pytest.approx(1.58778287798956, rel=1e-6)
    f_b, tau_b = fw.forces_moments(A, X_T3, D_T3, np.zeros(3), GUST_T3)
    assert f_b[0] == pytest.approx(36.22803068339798, rel=1e-6)
    assert f_b[2] == pytest.approx(-39.39246596662818, rel=1e-6)
    assert tau_b[1] == pytest.approx(0.1249623335264915, rel=1e-6)
    # [S2] printed these with a stale beta (PHYSICS §3.3): f_y within 1e-4 relative,
    # but l and n differ by 5.4e-3 and 3.5e-3 (not the 1e-3 PHYSICS states), so
    # check against PHYSICS' own values and the printed ones at 1e-2.
    assert f_b[1] == pytest.approx(48.4409, rel=5e-3)
    assert f_b[1] == pytest.approx(48.4424, abs=1e-4)
    assert tau_b[0] == pytest.approx(0.10926, abs=1e-5)
    assert tau_b[2] == pytest.approx(-0.09514, abs=1e-5)
    assert tau_b[0] == pytest.approx(0.10867, rel=1e-2)
    assert tau_b[2] == pytest.approx(-0.09481, rel=1e-2)
    # the same gust given as a NED wind gives the same forces
    wind_n = quat_to_matrix(X_T3[6:10]) @ GUST_T3
    f2, t2 = fw.forces_moments(A, X_T3, D_T3, wind_n)
    # (q_nb of T3 is unit only to 1e-9, so R is orthogonal only to that)
    np.testing.assert_allclose(np.r_[f2, t2], np.r_[f_b, tau_b], rtol=1e-8)


def test_published_trim_set_a_25():
    tr = fw.trim(A, 25.0)
    assert tr.feasible and tr.residual < 1e-10
    assert tr.alpha == pytest.approx(0.050011, abs=5e-4)
    de, da, dr, dt_ = tr.delta
    assert de == pytest.approx(-0.124778, abs=1e-3)
    assert dt_ == pytest.approx(0.676752, abs=1e-3)
    assert da == pytest.approx(0.001836, abs=3e-4)
    assert dr == pytest.approx(-0.000303, abs=3e-4)
    # our beta-free solver values (PHYSICS §3.2, DERIVED row)
    np.testing.assert_allclose(
        [tr.alpha, tr.beta, de, da, dr, dt_],
        [0.050107, 1.1e-4, -0.125044, 0.001920, -0.000190, 0.676776],
        atol=2e-6,
    )
    x_dot = fw.derivatives(A, tr.x, *fw.forces_moments(A, tr.x, tr.delta, None))
    assert np.abs(x_dot[3:6]).max() < 1e-10 and np.abs(x_dot[10:13]).max() < 1e-10


@pytest.mark.parametrize(
    ("gamma_deg", "ref"),
    [
        (0.0, (-0.020400, 0.070100, 0.005890, -0.000580, 0.8047)),
        (10.0, (-0.02067, 0.07085, 0.00794, -0.00078, 0.8693)),
        (20.0, (-0.02164, 0.07352, 0.00989, -0.00098, 0.9292)),
    ],
)
def test_set_b_trim_50(gamma_deg, ref):
    tr = fw.trim(B, 50.0, math.radians(gamma_deg))
    assert tr.feasible and tr.residual < 1e-10
    np.testing.assert_allclose([tr.alpha, *tr.delta], ref, atol=1e-4)
    euler = quat_to_euler(tr.x[6:10])
    assert euler[1] == pytest.approx(tr.alpha + math.radians(gamma_deg), abs=1e-12)


def test_set_a_50_not_trimmable():
    with pytest.raises(fw.TrimError, match="cannot be trimmed"):
        fw.trim(A, 50.0)
    tr = fw.trim(A, 50.0, strict=False)
    assert not tr.feasible
    assert tr.delta[3] == 1.0  # throttle saturated
    assert tr.residual == pytest.approx(4.4, abs=0.1)  # PHYSICS §3.2: 4.4 m/s^2
    with pytest.raises(ValueError, match="Va"):
        fw.trim(B, -1.0)


def test_set_b_trim_hold_60s():
    """Open loop at trim, no wind, 60 s. Measured: max|dh| = 2.9e-14 m, max|dVa| =
    7e-15 m/s (a true equilibrium; RK4 keeps it to rounding). The trim has
    beta = 3.4e-4 rad, so the track drifts east by Va sin(beta) t = 1.01 m."""
    tr = fw.trim(B, 50.0)
    x = tr.x.copy()
    zero = np.zeros(3)
    h, Va = [], []
    for _ in range(6000):
        x = fw.step(B, x, tr.delta, zero, DT)
        h.append(-x[2])
        Va.append(np.linalg.norm(x[3:6]))
    h, Va = np.array(h), np.array(Va)
    print(f"\n60 s hold: max|dh| = {np.abs(h).max():.3g} m, "
          f"max|dVa| = {np.abs(Va - 50).max():.3g} m/s, "
          f"p_E = {x[1]:.4g} m")  # fmt: skip
    assert np.abs(h).max() < 1e-9
    assert np.abs(Va - 50.0).max() < 1e-9
    assert x[0] == pytest.approx(60.0 * 50.0 * math.cos(tr.beta), abs=1e-6)
    assert x[1] == pytest.approx(60.0 * 50.0 * math.sin(tr.beta), abs=1e-6)


def test_batch_equals_singles_bitwise():
    rng = np.random.default_rng(7)
    n = 5
    tr = fw.trim(B, 50.0)
    x = np.tile(tr.x, (n, 1))
    x[:, 3:6] += rng.normal(0, 2, (n, 3))
    x[:, 6:10] = quat_normalize(x[:, 6:10] + rng.normal(0, 0.1, (n, 4)))
    x[:, 10:13] = rng.normal(0, 0.3, (n, 3))
    delta = tr.delta + rng.normal(0, 0.05, (n, 4))
    wind = rng.normal(0, 3, (n, 3))
    gust = rng.normal(0, 1, (n, 3))
    xb = x.copy()
    for _ in range(20):
        xb = fw.step(B, xb, delta, wind, DT, gust)
    for i in range(n):
        xi = x[i].copy()
        for _ in range(20):
            xi = fw.step(B, xi, delta[i], wind[i], DT, gust[i])
        assert np.array_equal(xi, xb[i])
        xi2 = x[i : i + 1].copy()
        for _ in range(20):
            xi2 = fw.step(
                B, xi2, delta[i : i + 1], wind[i : i + 1], DT, gust[i : i + 1]
            )
        assert np.array_equal(xi2[0], xb[i])
    fb, tb = fw.forces_moments(B, x, delta, wind)
    for i in range(n):
        fi, ti = fw.forces_moments(B, x[i], delta[i], wind[i])
        assert np.array_equal(fi, fb[i]) and np.array_equal(ti, tb[i])


def test_input_does_not_alias_and_shapes():
    tr = fw.trim(B, 50.0)
    x = np.tile(tr.x, (3, 1))
    x0 = x.copy()
    x1 = fw.step(B, x, np.tile(tr.delta, (3, 1)), np.zeros(3), DT)
    assert np.array_equal(x, x0) and x1.shape == (3, 13)
    x2 = fw.step(B, x1, tr.delta, None, DT)  # (4,) delta broadcast, calm air
    assert x2.shape == (3, 13)
    with pytest.raises(ValueError, match="x must have shape"):
        fw.step(B, np.zeros((3, 12)), tr.delta, None, DT)
    with pytest.raises(ValueError, match="delta"):
        fw.step(B, x, np.zeros((2, 4)), None, DT)
    bad = x.copy()
    bad[2, 4] = np.nan
    with pytest.raises(ValueError, match=r"x has non-finite values \(row 2"):
        fw.step(B, bad, tr.delta, None, DT)
    with pytest.raises(ValueError, match="delta has non-finite"):
        fw.step(B, x, [0.0, np.inf, 0.0, 0.5], None, DT)
    with pytest.raises(ValueError, match="wind_n has non-finite"):
        fw.step(B, x, tr.delta, [np.nan, 0.0, 0.0], DT)
    with pytest.raises(ValueError, match="x has non-finite"):
        fw.air_data(bad, None)
    one = tr.x.copy()
    one[11] = np.inf  # a single (13,) row: the whole row is shown, not its first value
    with pytest.raises(ValueError, match=r"x has non-finite values \(row 0: \[.*inf"):
        fw.step(B, one, tr.delta, None, DT)
    for dt in (0.0, -DT, math.nan, math.inf):
        with pytest.raises(ValueError, match="dt must be a finite step > 0"):
            fw.step(B, x, tr.delta, None, dt)


def test_unpowered_glide_loses_altitude_and_stays_symmetric():
    """delta_t = 0 at 25 m/s (Set A): propeller torque is nonzero (windmilling), so
    the only lateral input is Q_p in roll; with Q_p removed (see below) the lateral
    state stays exactly zero."""
    tr = fw.trim(A, 25.0)
    x = tr.x.copy()
    delta = np.array([tr.delta[0], 0.0, 0.0, 0.0])
    zero = np.zeros(3)
    for _ in range(500):  # 5 s
        x = fw.step(A, x, delta, zero, DT)
    assert -x[2] < -5.0  # sinks
    T_p, Q_p = fw.propulsion(A, 25.0, 0.0)
    assert T_p < 0.0  # windmill drag


def _rk4_fm(af, x, delta, dt, cancel_torque):
    """RK4 through forces_moments + derivatives, optionally adding +Q_p to roll."""

    def f(x):
        f_b, tau_b = fw.forces_moments(af, x, delta, None)
        if cancel_torque:
            _, Q_p = fw.propulsion(af, fw.air_data(x, None).Va, delta[3])
            tau_b = tau_b + np.array([Q_p, 0.0, 0.0])
        return fw.derivatives(af, x, f_b, tau_b)

    k1 = f(x)
    k2 = f(x + 0.5 * dt * k1)
    k3 = f(x + 0.5 * dt * k2)
    k4 = f(x + dt * k3)
    x = x + dt / 6.0 * (k1 + 2.0 * (k2 + k3) + k4)
    x[6:10] /= np.linalg.norm(x[6:10])
    return x


def test_symmetric_flight_has_no_lateral_motion():
    """Zero lateral state and inputs (v = p = r = phi = psi = 0, delta_a = delta_r = 0,
    no wind): side force and yaw moment are exactly zero, and the roll moment is
    exactly -Q_p, the propeller torque. With that torque cancelled, 5 s of flight
    keep every lateral quantity at zero (to 1e-12). With it (step itself) the torque
    is the only lateral input and its roll is what remains."""
    tr = fw.trim(A, 25.0)
    delta = np.array([tr.delta[0], 0.0, 0.0, tr.delta[3]])
    x0 = tr.x.copy()
    x0[3:6] = [tr.x[3], 0.0, tr.x[5]]  # drop the trim's tiny sideslip
    f_b, tau_b = fw.forces_moments(A, x0, delta, None)
    _, Q_p = fw.propulsion(A, fw.air_data(x0, None).Va, delta[3])
    assert f_b[1] == 0.0 and tau_b[2] == 0.0 and tau_b[0] == -Q_p
    x, xs = x0.copy(), x0.copy()
    for _ in range(500):
        x = _rk4_fm(A, x, delta, DT, cancel_torque=True)
        xs = fw.step(A, xs, delta, None, DT)
    # (the cancelling Q_p is recomputed from Va**2 rather than the internal u^2+v^2+w^2,
    # so it cancels to ~1e-17 N m, not bit for bit)
    lateral = np.r_[x[[1, 4, 10, 12]], quat_to_euler(x[6:10])[[0, 2]]]
    assert np.abs(lateral).max() < 1e-12
    assert np.abs(x[[0, 2, 3, 5]] - x0[[0, 2, 3, 5]]).max() > 0.1  # it did fly
    # step() is the same RK4 with the torque in; its lateral motion is the torque's
    xt = x0.copy()
    for _ in range(500):
        xt = _rk4_fm(A, xt, delta, DT, cancel_torque=False)
    np.testing.assert_allclose(xs, xt, rtol=1e-9, atol=1e-9)
    assert quat_to_euler(xs[6:10])[0] * Q_p < 0.0  # rolls against the torque
    assert np.abs(xs[[1, 4]]).max() > 0.0


@given(
    q=st.lists(st.floats(-1, 1), min_size=4, max_size=4).filter(
        lambda v: np.linalg.norm(v) > 0.1
    ),
    w=st.lists(st.floats(-3, 3), min_size=3, max_size=3),
)
def test_quaternion_kinematics_match_rotation_matrix_rate(q, w):
    q = quat_normalize(np.array(q))
    w = np.array(w)
    x = np.zeros(13)
    x[6:10] = q
    x[10:13] = w
    q_dot = fw.derivatives(A, x, np.zeros(3), np.zeros(3))[6:10]
    np.testing.assert_allclose(q_dot, 0.5 * quat_multiply(q, np.r_[0.0, w]), atol=1e-15)
    h = 1e-6
    R_dot = (quat_to_matrix(q + h * q_dot) - quat_to_matrix(q - h * q_dot)) / (2 * h)
    np.testing.assert_allclose(R_dot, quat_to_matrix(q) @ skew(w), atol=1e-8)


@given(
    alpha=st.floats(-1.5, 1.5),
    beta=st.floats(-1.5, 1.5),
    euler=st.lists(st.floats(-3, 3), min_size=3, max_size=3),
)
def test_wind_frame(alpha, beta, euler):
    ca, sa, cb, sb = math.cos(alpha), math.sin(alpha), math.cos(beta), math.sin(beta)
    R_b_w = np.array(
        [[ca * cb, sb, sa * cb], [-ca * sb, cb, -sa * sb], [-sa, 0.0, ca]]
    )  # PHYSICS §1.3
    np.testing.assert_allclose(
        quat_to_matrix(fw.q_bw(alpha, beta)), R_b_w.T, atol=1e-14
    )
    # a state whose air velocity has exactly these angles
    x = np.zeros(13)
    x[6:10] = quat_from_euler(np.array(euler))
    wind_n = np.array([3.0, -2.0, 1.0])
    vr_b = 30.0 * np.array([ca * cb, sb, sa * cb])
    x[3:6] = vr_b + quat_to_matrix(x[6:10]).T @ wind_n
    q_nw, air = fw.wind_frame(x, wind_n)
    assert air.Va == pytest.approx(30.0, rel=1e-12)
    assert air.alpha == pytest.approx(alpha, abs=1e-12)
    assert air.beta == pytest.approx(beta, abs=1e-12)
    np.testing.assert_allclose(R_b_w @ air.vr_b, [30.0, 0, 0], atol=1e-11)
    # x_w in NED is the air velocity direction
    v_air_n = quat_to_matrix(x[6:10]) @ vr_b
    np.testing.assert_allclose(quat_to_matrix(q_nw)[:, 0] * 30.0, v_air_n, atol=1e-11)


def test_moment_allocation_matches_forces_moments():
    rng = np.random.default_rng(3)
    n = 6
    tr = fw.trim(B, 50.0)
    x = np.tile(tr.x, (n, 1))
    x[:, 3:6] += rng.normal(0, 3, (n, 3))
    x[:, 10:13] = rng.normal(0, 0.5, (n, 3))
    delta = tr.delta + rng.normal(0, 0.1, (n, 4))
    wind = rng.normal(0, 2, (n, 3))
    _, tau_b = fw.forces_moments(B, x, delta, wind)
    air = fw.air_data(x, wind)
    _, Q_p = fw.propulsion(B, air.Va, delta[:, 3])
    tau0, Bm = fw.moment_allocation_terms(
        B, air.Va, air.alpha, air.beta, x[:, 10:13], Q_p
    )
    assert tau0.shape == (n, 3) and Bm.shape == (n, 3, 3)
    dae = delta[:, [1, 0, 2]]
    np.testing.assert_allclose(
        tau0 + np.einsum("nij,nj->ni", Bm, dae), tau_b, atol=1e-10
    )
    assert (
        np.all(Bm[:, 0, 1] == 0)
        and np.all(Bm[:, 1, 0] == 0)
        and np.all(Bm[:, 1, 2] == 0)
    )


def _thrust_bisection(af, Va, T_req, iters=30):
    lo, hi = np.zeros_like(Va), np.ones_like(Va)
    for _ in range(iters):
        mid = 0.5 * (lo + hi)
        T, _ = fw.propulsion(af, Va, mid)
        up = T < T_req
        lo, hi = np.where(up, mid, lo), np.where(up, hi, mid)
    return 0.5 * (lo + hi)


def test_thrust_for_inverts_propulsion():
    Va = np.array([25.0, 40.0, 50.0, 50.0, 50.0, 60.0, 30.0])
    dt_true = np.array([0.4, 0.7, 0.8047, 0.2, 1.0, 0.95, 0.6])
    T, _ = fw.propulsion(B, Va, dt_true)
    dt_ = fw.thrust_for(B, Va, T)
    np.testing.assert_allclose(dt_, dt_true, atol=1e-9)
    np.testing.assert_allclose(dt_, _thrust_bisection(B, Va, T), atol=3e-9)
    # below T_p(Va, 0): zero; above full throttle: one
    T0, _ = fw.propulsion(B, 50.0, 0.0)
    assert T0 == pytest.approx(-96.0, abs=1.0)  # PHYSICS §2.3
    assert fw.thrust_for(B, 50.0, T0 - 5.0) == 0.0
    assert fw.thrust_for(B, np.array([50.0]), np.array([500.0]))[0] == 1.0


def test_trim_state_heading_and_wind():
    wind = np.array([5.0, -3.0, 0.0])
    x = fw.trim_state(B, 50.0, [10.0, 20.0, -100.0], math.radians(90), wind_n=wind)
    tr = fw.trim(B, 50.0)
    air = fw.air_data(x, wind)
    assert air.Va == pytest.approx(50.0, rel=1e-12)
    assert air.alpha == pytest.approx(tr.alpha, abs=1e-12)
    assert air.beta == pytest.approx(tr.beta, abs=1e-12)
    v_n = quat_to_matrix(x[6:10]) @ x[3:6]
    v_air_n = v_n - wind
    heading = math.atan2(v_air_n[1], v_air_n[0])
    assert heading == pytest.approx(math.pi / 2, abs=1e-12)
    assert v_air_n[2] == pytest.approx(0.0, abs=1e-9)  # gamma = 0
    np.testing.assert_allclose(x[:3], [10, 20, -100])
    # a batch of starts
    xs = fw.trim_state(B, 50.0, np.zeros((4, 3)), np.linspace(0, 3, 4))
    assert xs.shape == (4, 13)
    # the trimmed start holds: wind-relative equilibrium with a steady wind
    x1 = fw.step(B, x, tr.delta, wind, DT)
    np.testing.assert_allclose(x1[3:13], x[3:13], atol=1e-9)


def test_post_stall_drag_switch():
    import dataclasses

    ps = dataclasses.replace(B, post_stall_drag=True)
    x = np.array([0, 0, 0, 25.0, 0, 0, 1, 0, 0, 0, 0, 0, 0])
    f0, _ = fw.forces_moments(B, x, [0.0, 0, 0, 0.5], None)
    f1, _ = fw.forces_moments(ps, x, [0.0, 0, 0, 0.5], None)
    np.testing.assert_allclose(f1, f0, rtol=1e-9)  # sigma ~ 0 at small alpha
    a = 0.8  # deep stall: flat-plate drag dominates
    x[3:6] = 25.0 * np.array([math.cos(a), 0, math.sin(a)])
    f0, _ = fw.forces_moments(B, x, [0.0, 0, 0, 0.5], None)
    f1, _ = fw.forces_moments(ps, x, [0.0, 0, 0, 0.5], None)
    assert not np.allclose(f1, f0)
