"""Closed-loop tests of the sliding-mode autopilot (PHYSICS.md §5.1-5.5).

Set B (``AEROSONDE_50``), dt = 0.01 s, RK4 (``fixedwing.step``), 50 m/s. References
are flyable coordinated references built with
:func:`uav_subsume_env.dynamics.autopilot.coordinated_reference`: smooth course or
flight-path profiles (raised-cosine blends into and out of a constant rate), the bank
``mu = atan(V chi_dot cos(gamma) / g)``, ``w_nd_d`` from the Euler kinematics and
``w_nd_d_dot`` from a central difference of the analytic ``w_nd_d(t)``.

Measured figures are printed (``pytest -s``) and quoted in each docstring; the asserts
hold the bounds.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from uav_subsume_env.dynamics import fixedwing as fw
from uav_subsume_env.dynamics.airframe import AEROSONDE_50
from uav_subsume_env.dynamics.autopilot import (
    Autopilot,
    AutopilotGains,
    coordinated_rate,
    coordinated_reference,
)
from uav_subsume_env.rotations import quat_from_axis_angle, quat_multiply, quat_rotate

AF = AEROSONDE_50
DT = 0.01
V0 = 50.0
G = AF.gravity
DEG = math.pi / 180.0


# --- reference profiles ---------------------------------------------------------------


def trapezoid(t: float, t0: float, rate: float, t_blend: float, t_hold: float):
    """Angle, rate and acceleration of a smooth trapezoidal rate profile.

    The rate rises from 0 to ``rate`` over ``t_blend`` (raised cosine), holds for
    ``t_hold`` and falls back over ``t_blend``: total angle ``rate (t_blend + t_hold)``.
    """
    tb, th = t_blend, t_hold
    tau = t - t0
    w = math.pi / tb
    half = 0.5 * rate * tb  # angle gained in one blend
    if tau <= 0.0:
        return 0.0, 0.0, 0.0
    if tau < tb:
        return (
            0.5 * rate * (tau - math.sin(w * tau) / w),
            0.5 * rate * (1.0 - math.cos(w * tau)),
            0.5 * rate * w * math.sin(w * tau),
        )
    if tau < tb + th:
        return half + rate * (tau - tb), rate, 0.0
    if tau < 2 * tb + th:
        u = tau - tb - th
        return (
            half + rate * th + 0.5 * rate * (u + math.sin(w * u) / w),
            0.5 * rate * (1.0 + math.cos(w * u)),
            -0.5 * rate * w * math.sin(w * u),
        )
    return rate * (tb + th), 0.0, 0.0


def make_reference(chi_fn, gamma_fn, V=V0):
    """Reference ``t -> (q_nd (4,), w_nd_d (3,), w_nd_d_dot (3,))`` from profiles.

    ``chi_fn`` and ``gamma_fn`` return (angle, rate, acceleration); the bank is the
    coordinated ``mu = atan(V chi_dot cos(gamma) / g)``.
    """

    def angles(t):
        chi, chi_d, chi_dd = chi_fn(t)
        gam, gam_d, gam_dd = gamma_fn(t)
        k = V * math.cos(gam) / G
        mu = math.atan(k * chi_d)
        k_dot = -V * math.sin(gam) * gam_d / G
        mu_d = (k * chi_dd + k_dot * chi_d) / (1.0 + (k * chi_d) ** 2)
        return chi, gam, mu, chi_d, gam_d, mu_d

    def rate(t):
        _, gam, mu, chi_d, gam_d, mu_d = angles(t)
        return coordinated_rate(gam, mu, chi_d, gam_d, mu_d)

    def ref(t):
        chi, gam, mu, *_ = angles(t)
        h = 1e-5
        return (
            coordinated_reference(chi, gam, mu),
            rate(t),
            (rate(t + h) - rate(t - h)) / (2 * h),
        )

    return ref


def const(value=0.0):
    return lambda t: (value, 0.0, 0.0)


# --- simulation helpers ---------------------------------------------------------------


def start_state(n=1, heading=0.0, gamma=0.0, wind_n=(0.0, 0.0, 0.0), h=100.0):
    p_n = np.array([0.0, 0.0, -h])
    x0 = fw.trim_state(AF, V0, p_n, heading, gamma, np.asarray(wind_n))
    return np.tile(x0, (n, 1))


def course_and_gamma(x):
    """Ground course and flight-path angle [rad] of (n, 13) states."""
    v_n = fw_v_n(x)
    chi = np.arctan2(v_n[:, 1], v_n[:, 0])
    gam = np.arcsin(-v_n[:, 2] / np.linalg.norm(v_n, axis=1))
    return chi, gam


def fw_v_n(x):
    return quat_rotate(x[:, 6:10], x[:, 3:6])


def simulate(x0, refs, T, ap=None, wind=None, gains=None, Vd=V0):
    """Closed loop for T seconds. ``refs``: list of per-aircraft reference callables.

    Returns a dict of logged arrays with leading time axis.
    """
    n = x0.shape[0]
    ap = ap or Autopilot(AF, n, gains)
    trim_dt = fw.trim(AF, V0).delta[3]
    ap.reset(delta_t=trim_dt)
    x = x0.copy()
    steps = int(round(T / DT))
    log = {k: [] for k in ("t", "x", "delta", "eta", "sigma", "Va", "beta", "wind")}
    wind_n = np.zeros((n, 3))
    for k in range(steps):
        t = k * DT
        rs = [r(t) for r in refs]
        q_nd = np.array([r[0] for r in rs])
        w_nd_d = np.array([r[1] for r in rs])
        w_dot = np.array([r[2] for r in rs])
        if wind is not None:
            wind_n = wind(x)
        delta = ap(x, wind_n, q_nd, w_nd_d, w_dot, Vd, DT)
        ad = fw.air_data(x, wind_n)
        for key, val in (
            ("t", t),
            ("x", x),
            ("delta", delta),
            ("eta", ap.eta),
            ("sigma", ap.sigma),
            ("Va", ad.Va),
            ("beta", ad.beta),
            ("wind", wind_n),
        ):
            log[key].append(np.copy(val))
        x = fw.step(AF, x, delta, wind_n, DT)
    return {k: np.array(v) for k, v in log.items()}


def settling_time(t, err, tol):
    """First time after which ``|err| <= tol`` for good (inf if never)."""
    bad = np.nonzero(np.abs(err) > tol)[0]
    if bad.size == 0:
        return t[0]
    if bad[-1] == len(t) - 1:
        return math.inf
    return t[bad[-1] + 1]


# --- gains and API --------------------------------------------------------------------


def test_gains_validate():
    AutopilotGains(K=(6.0, 6.0, 4.0))
    for bad in (
        {"lam": 0.0},
        {"K": -1.0},
        {"delta_h": 1.0},
        {"k_I": -0.1},
        {"K": (1, 2)},
    ):
        with pytest.raises(ValueError):
            dataclasses.replace(AutopilotGains(), **bad)
    with pytest.raises(ValueError):
        Autopilot(AF, 0)


def test_coordinated_reference_axes():
    from uav_subsume_env.rotations import quat_to_matrix

    chi, gam, mu = 0.7, 0.2, 0.4
    R = quat_to_matrix(coordinated_reference(chi, gam, mu))
    x_d = [math.cos(gam) * math.cos(chi), math.cos(gam) * math.sin(chi), -math.sin(gam)]
    np.testing.assert_allclose(R[:, 0], x_d, atol=1e-14)
    assert R[2, 1] > 0.0  # mu > 0: right wing (y_d) points down
    # rate matches a finite difference of the attitude
    h = 1e-6
    rates = (0.1, -0.05, 0.3)
    q0 = coordinated_reference(chi, gam, mu)
    q1 = coordinated_reference(
        chi + h * rates[0], gam + h * rates[1], mu + h * rates[2]
    )
    dq = quat_multiply(q0 * [1, -1, -1, -1], q1)
    np.testing.assert_allclose(
        2 * dq[1:] / h, coordinated_rate(gam, mu, *rates), atol=1e-6
    )


# --- closed loop ----------------------------------------------------------------------


def test_holds_trimmed_level_flight(capsys):
    """Trimmed level flight at 50 m/s, calm air, 10 s.

    Measured: min eta~ = 1.000000, max |Va - 50| < 1e-4 m/s (see printout).
    Asserted: eta~ > 0.999 and |Va - 50| < 0.2 m/s throughout.
    """
    x0 = start_state()
    log = simulate(x0, [make_reference(const(0.0), const(0.0))], 10.0)
    eta_min = log["eta"].min()
    dV = np.abs(log["Va"] - V0).max()
    with capsys.disabled():
        print(f"\n[level] min eta~ = {eta_min:.6f}, max |Va-50| = {dV:.4f} m/s")
    assert eta_min > 0.999
    assert dV < 0.2
    assert np.isfinite(log["delta"]).all()


def test_coordinated_turn_90deg(capsys):
    """90° right turn: course-rate trapezoid 15°/s (2 s blends, 4 s hold, t = 1..9 s),
    coordinated bank mu = atan(V chi_dot / g) (53° at the hold), then hold.

    Measured: course within 2° of 90° for good from t = 8.06 s, i.e. 7.1 s after the
    turn starts and before the reference ramp ends (t = 9 s); max course tracking error
    0.64°, max |beta| 0.34°, Va 50.000 +- 0.001 m/s, altitude 99.0-100.7 m, no surface
    saturation. Asserted: settling <= 10 s after the start of the turn, tracking error
    < 2°, |beta| < 2°, |Va - 50| < 1 m/s, altitude within +-5 m.
    """
    chi_fn = lambda t: trapezoid(t, 1.0, 15 * DEG, 2.0, 4.0)  # noqa: E731
    log = simulate(start_state(), [make_reference(chi_fn, const(0.0))], 16.0)
    t, x = log["t"], log["x"][:, 0]
    chi, _ = course_and_gamma(x)
    chi_ref = np.array([chi_fn(tt)[0] for tt in t])
    t_set = settling_time(t, chi - 90 * DEG, 2 * DEG)
    track = np.abs(chi - chi_ref).max() / DEG
    beta = np.abs(log["beta"]).max() / DEG
    dV = np.abs(log["Va"] - V0).max()
    alt = -x[:, 2]
    with capsys.disabled():
        print(
            f"\n[turn] course settles (2°) at t = {t_set:.2f} s ({t_set - 1:.2f} s "
            f"after turn start), max track err {track:.2f}°, max|beta| {beta:.2f}°, "
            f"max|Va-50| {dV:.3f} m/s, alt {alt.min():.1f}..{alt.max():.1f} m"
        )
    assert t_set - 1.0 <= 10.0
    assert track < 2.0
    assert beta < 2.0
    assert dV < 1.0
    assert np.abs(alt - 100.0).max() < 5.0
    assert (np.abs(log["delta"][:, :, :3]) <= AF.delta_max).all()


def test_climb_and_level_off(capsys):
    """Flight-path reference up to +10° (rate trapezoid 5°/s, 2 s blends, t = 1..3 s),
    held, and back level (t = 8..10 s), holding 50 m/s.

    Measured: max flight-path tracking error 0.53°, peak gamma 10.42°, Va within
    50 +- 0.006 m/s, gamma -0.09° at t = 14 s, throttle 0.80-0.87.
    Asserted: tracking error < 1.5°, |Va - 50| < 0.5 m/s, |gamma_final| < 0.5°.
    """

    def gam_fn(t):
        up = trapezoid(t, 1.0, 5 * DEG, 2.0, 0.0)
        down = trapezoid(t, 8.0, 5 * DEG, 2.0, 0.0)
        return tuple(u - d for u, d in zip(up, down))

    log = simulate(start_state(), [make_reference(const(0.0), gam_fn)], 14.0)
    t, x = log["t"], log["x"][:, 0]
    _, gam = course_and_gamma(x)
    gref = np.array([gam_fn(tt)[0] for tt in t])
    err = np.abs(gam - gref).max() / DEG
    dV = np.abs(log["Va"] - V0).max()
    with capsys.disabled():
        print(
            f"\n[climb] max gamma err {err:.2f}°, peak gamma {gam.max() / DEG:.2f}°, "
            f"max|Va-50| {dV:.4f} m/s, final gamma {gam[-1] / DEG:.3f}°"
        )
    assert err < 1.5
    assert dV < 0.5
    assert abs(gam[-1]) < 0.5 * DEG


def test_airspeed_in_wind_and_turbulence(capsys):
    """Trimmed in calm air heading north at 100 m; at t = 0 a 10 m/s wind from the north
    (w^n = [10, 0, 0], a headwind) switches on, so Va drops to ~40 m/s. Aircraft 0
    sees the mean wind only, aircraft 1 also Dryden turbulence (``DRYDEN_SIMULINK``:
    W6 = 15 m/s, sigma_u = 2.07 m/s, L_u = 263 m at 100 m), seed 1. Default gains.

    Measured (30 s, default k_V = 3 1/s): mean wind only, Va settles to 50 +- 1 m/s in
    1.2 s and to +- 0.2 m/s in 1.8 s. With turbulence (gust correlation time L_u/V =
    5 s; the u gust is an OU process with no finite derivative, so raw Va cannot be
    held exactly by a thrust-limited loop), for t > 15 s: mean Va - 50 = 0.02 m/s,
    rms 0.53 m/s, range 48.4-51.3 m/s, and the 1 s moving average stays within
    0.83 m/s of 50. (With PROTO's k_V = 0.5: rms 1.2-1.35 m/s, 1 s average up to 3 m/s.)
    Asserted: settling (+-1 m/s) < 15 s; |Va - 50| < 0.5 m/s after 20 s (mean wind);
    turbulent: |mean| < 0.5 m/s, rms < 1.6 m/s, |Va - 50| < 4.5 m/s, 1 s average
    within +-1 m/s; eta~ > 0.99.
    """
    from uav_subsume_env.dynamics.wind import DRYDEN_OFF, DRYDEN_SIMULINK, Wind

    h, mean = 100.0, np.array([10.0, 0.0, 0.0])
    winds = [
        Wind(1, mean, DRYDEN_OFF),
        Wind(1, mean, DRYDEN_SIMULINK, [np.random.default_rng(1)]),
    ]
    for w in winds:
        w.reset(h=[h], Va=[V0])

    def wind_fn(x):
        Va = fw.air_data(x, np.concatenate([w.wind_n for w in winds])).Va
        return np.concatenate(
            [w.step(DT, -x[i : i + 1, 2], Va[i : i + 1]) for i, w in enumerate(winds)]
        )

    ref = make_reference(const(0.0), const(0.0))
    log = simulate(start_state(2, h=h), [ref, ref], 30.0, wind=wind_fn)
    t, Va = log["t"], log["Va"]
    t_set = settling_time(t, Va[:, 0] - V0, 1.0)
    t_set02 = settling_time(t, Va[:, 0] - V0, 0.2)
    m = t > 15.0
    e1 = Va[m, 1] - V0
    with capsys.disabled():
        print(
            f"\n[wind] mean wind: Va0 = {Va[1, 0]:.1f}, settles to +-1 m/s at "
            f"{t_set:.2f} s, +-0.2 m/s at {t_set02:.2f} s; turbulence (t > 15 s): mean "
            f"{e1.mean():.3f}, rms {np.sqrt(np.mean(e1**2)):.3f}, range "
            f"{Va[m, 1].min():.2f}..{Va[m, 1].max():.2f} m/s"
        )
    # 1 s moving average of the turbulent airspeed after settling: within +-1 m/s.
    k = int(round(1.0 / DT))
    Va_avg = np.convolve(Va[:, 1], np.ones(k) / k, mode="valid")
    avg_dev = np.abs(Va_avg[t[k - 1 :] > 15.0] - V0).max()
    with capsys.disabled():
        print(f"[wind] turbulence, 1 s moving average: max |Va - 50| {avg_dev:.3f} m/s")
    assert avg_dev < 1.0
    assert Va[1, 0] < 41.0  # the step really happened
    assert t_set < 15.0
    assert np.abs(Va[t > t_set, 0] - V0).max() < 1.0
    assert np.abs(Va[t > 20.0, 0] - V0).max() < 0.5
    assert abs(e1.mean()) < 0.5
    assert np.sqrt(np.mean(e1**2)) < 1.6
    assert np.abs(e1).max() < 4.5
    assert log["eta"].min() > 0.99


# --- sign logic, robustness, batching -------------------------------------------------


def _yawed_reference(x, angle):
    """q_nd = q_nw of the state rotated by ``angle`` about the wind-frame z axis."""
    q_nw, _ = fw.wind_frame(x, np.zeros(3))
    q_rel = quat_from_axis_angle(np.array([0.0, 0.0, 1.0]), np.atleast_1d(angle))
    return quat_multiply(q_nw, q_rel)


def test_hysteretic_sign_does_not_chatter():
    """Open loop (state frozen), reference yawed by theta relative to the wind frame, so
    eta~ = cos(theta/2) crosses 0 at theta = 180°.

    * theta dithering across 180° (eta~ within +-0.087 < delta_h): sigma never flips.
    * theta swept 0 -> 360°: sigma flips exactly once, where sigma eta~ < -0.1
      (theta > 191.5°), and e_q = [1 - sigma eta~, eps~] stays consistent.
    * an initial eta~ < 0 gives sigma = -1 (sigma = sign(eta~) at reset).
    """
    x = start_state()
    ap = Autopilot(AF, 1)
    z3 = np.zeros((1, 3))

    def call(theta):
        ap(x, z3, _yawed_reference(x, theta), z3, z3, V0, DT)
        return ap.sigma[0]

    dither = 180 * DEG + 10 * DEG * np.sin(np.linspace(0, 20 * np.pi, 200))
    sig = [call(th) for th in dither]
    assert set(sig) == {1.0}
    ap.reset()
    thetas = np.linspace(0.0, 2 * np.pi, 361)
    sig, eta = [], []
    for th in thetas:
        sig.append(call(th))
        eta.append(ap.eta[0])
        np.testing.assert_allclose(ap.e_q[0, 0], 1.0 - ap.sigma[0] * ap.eta[0])
    sig = np.array(sig)
    flips = np.nonzero(np.diff(sig))[0]
    assert flips.size == 1
    k = flips[0] + 1
    assert eta[k] < -AF_DH and eta[k - 1] >= -AF_DH
    ap.reset()
    assert call(200 * DEG) == -1.0  # fresh start with eta~ < 0


AF_DH = AutopilotGains().delta_h


def test_large_reversal_closed_loop_finite_and_saturated(capsys):
    """Paper-literal 180°(+1°) heading reversal step in closed loop (eta~ ~ 0 at start):
    commands stay finite, within limits, and sigma switches at most once.

    Asserted only: finite, |delta_s| <= delta_max, delta_t in [0, 1], <= 1 flip.
    """
    x0 = start_state()
    q_ref = _yawed_reference(x0, 181 * DEG)[0]
    ref = lambda t: (q_ref, np.zeros(3), np.zeros(3))  # noqa: E731
    log = simulate(x0, [ref], 6.0)
    d = log["delta"]
    flips = np.count_nonzero(np.diff(log["sigma"][:, 0]))
    with capsys.disabled():
        print(f"\n[reversal] sigma flips: {flips}, final eta~ {log['eta'][-1, 0]:.3f}")
    assert np.isfinite(d).all()
    assert (np.abs(d[..., :3]) <= AF.delta_max).all()
    assert ((d[..., 3] >= 0.0) & (d[..., 3] <= 1.0)).all()
    assert flips <= 1


@settings(max_examples=60, deadline=None)
@given(
    st.integers(0, 2**32 - 1),
    st.floats(0.0, 120.0),
    st.booleans(),
)
def test_random_states_finite_and_within_limits(seed, Va, exact):
    """Random attitudes, rates, airspeeds (0 included), wind and references: the
    commands are finite, surfaces within +-delta_max, throttle within [0, 1]."""
    rng = np.random.default_rng(seed)
    n = 4
    x = np.zeros((n, 13))
    x[:, 0:3] = rng.normal(0, 100, (n, 3))
    vdir = rng.normal(size=(n, 3))
    x[:, 3:6] = Va * vdir / np.linalg.norm(vdir, axis=1, keepdims=True)
    q = rng.normal(size=(n, 4))
    x[:, 6:10] = q / np.linalg.norm(q, axis=1, keepdims=True)
    x[:, 10:13] = rng.normal(0, 2.0, (n, 3))
    q_nd = rng.normal(size=(n, 4))
    q_nd /= np.linalg.norm(q_nd, axis=1, keepdims=True)
    gains = AutopilotGains(exact_wind_rate=exact, k_s=1.0 if exact else 0.0)
    ap = Autopilot(AF, n, gains)
    for _ in range(3):
        d = ap(
            x,
            rng.normal(0, 5, (n, 3)),
            q_nd,
            rng.normal(0, 1, (n, 3)),
            rng.normal(0, 1, (n, 3)),
            50.0,
            DT,
        )
        assert np.isfinite(d).all()
        assert (np.abs(d[:, :3]) <= AF.delta_max).all()
        assert ((d[:, 3] >= 0.0) & (d[:, 3] <= 1.0)).all()
        for attr in ("e_q", "s", "tau_cmd", "sigma"):
            assert np.isfinite(getattr(ap, attr)).all()


def test_batch_equals_single_runs_bitwise():
    """Three aircraft with different references (turn, climb, reversal) flown as one
    batch give bitwise the same commands and states as three single runs."""
    refs = [
        make_reference(lambda t: trapezoid(t, 0.2, 15 * DEG, 0.5, 0.5), const(0.0)),
        make_reference(const(0.0), lambda t: trapezoid(t, 0.2, 5 * DEG, 0.5, 0.5)),
        make_reference(const(0.3), const(-0.05)),
    ]
    T = 1.5
    batch = simulate(start_state(3), refs, T)
    for i, r in enumerate(refs):
        single = simulate(start_state(1), [r], T)
        assert np.array_equal(batch["delta"][:, i], single["delta"][:, 0])
        assert np.array_equal(batch["x"][:, i], single["x"][:, 0])


def test_reset_mask_only_resets_selected():
    x = start_state(2)
    ap = Autopilot(AF, 2)
    z = np.zeros((2, 3))
    q_nd = _yawed_reference(x, np.array([200 * DEG, 200 * DEG]))
    ap(x, z, q_nd, z, z, 45.0, DT)
    ap(x, z, q_nd, z, z, 45.0, DT)
    assert (ap.sigma == -1.0).all() and (ap.I_V != 0.0).all()
    ap.reset(np.array([True, False]))
    assert ap.I_V[0] == 0.0 and ap.I_V[1] != 0.0
    with pytest.raises(ValueError):
        ap.reset(np.array([True]))
    with pytest.raises(ValueError):
        ap(x[:1], z, q_nd, z, z, 50.0, DT)
