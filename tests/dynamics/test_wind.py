"""Dryden turbulence (PHYSICS.md §4): parameters, exact discretisation, statistics."""

from __future__ import annotations

import dataclasses
import pickle

import numpy as np
import pytest
import scipy.linalg as sla
import scipy.signal as ss

from uav_subsume_env._random import bitgen_addresses
from uav_subsume_env.dynamics.wind import (
    DRYDEN_BEARD_LIGHT_LOW,
    DRYDEN_OFF,
    DRYDEN_PRESETS,
    DRYDEN_SIMULINK,
    DrydenConfig,
    Wind,
    double_pole_discrete,
    double_pole_normalized_k,
    double_pole_stationary,
    dryden_parameters,
    forming_filter,
    ou_discrete,
)

H40, V50 = 40.0, 50.0
L_UV40, L_W40, S_UV40, S_W40 = 180.40, 40.0, 2.4783, 1.5


def _streams(seed: int, n: int) -> list[np.random.Generator]:
    return [np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(n)]


def _run(wind: Wind, steps: int, dt: float, h, Va) -> np.ndarray:
    """(steps, n, 3) gust part of the wind (NED) after each step."""
    out = np.empty((steps, wind.n, 3))
    mean = wind.mean_wind_n
    for k in range(steps):
        out[k] = wind.step(dt, h, Va) - mean
    return out


def _double_pole_normalized(a):
    """(p11, p12, p21, p22, l11, l21, l22) arrays over a, from the per-step kernel."""
    a = np.asarray(a, dtype=np.float64)
    out = np.empty((7,) + a.shape)
    for k in np.ndindex(a.shape):
        out[(slice(None),) + k] = double_pole_normalized_k(float(a[k]))
    return tuple(out)


def _R_analytic(tau, L, sigma, V, axis):
    x = V * np.abs(tau) / L
    if axis == "u":
        return sigma**2 * np.exp(-x)
    return sigma**2 * (1.0 - 0.5 * x) * np.exp(-x)


def _van_loan(A, B, dt):
    k = A.shape[0]
    M = np.zeros((2 * k, 2 * k))
    M[:k, :k], M[:k, k:], M[k:, k:] = -A, B @ B.T, A.T
    E = sla.expm(M * dt)
    Phi = E[k:, k:].T
    Q = Phi @ E[:k, k:]
    return Phi, 0.5 * (Q + Q.T)


# ---------------------------------------------------------------- parameters (§4.3)
@pytest.mark.parametrize(
    "h, L_uv, L_w, s_uv, s_w",
    [
        (40.0, 180.40, 40.00, 2.4783, 1.5000),
        (100.0, 262.79, 100.00, 2.0700, 1.5000),
        (304.8, 304.8, 304.8, 1.5000, 1.5000),
        (450.0, 413.7, 413.7, 1.7964, 1.7964),
        (609.6, 533.4, 533.4, 2.1222, 2.1222),
        (1000.0, 533.4, 533.4, 2.2198, 2.2198),
    ],
)
def test_parameter_table(h, L_uv, L_w, s_uv, s_w):
    p = dryden_parameters(np.array([h]), DRYDEN_SIMULINK)
    np.testing.assert_allclose([p.L_u[0], p.L_v[0]], L_uv, rtol=0, atol=0.006)
    np.testing.assert_allclose(p.L_w[0], L_w, rtol=0, atol=0.006)
    np.testing.assert_allclose([p.sigma_u[0], p.sigma_v[0]], s_uv, rtol=0, atol=6e-5)
    np.testing.assert_allclose(p.sigma_w[0], s_w, rtol=0, atol=6e-5)


def test_parameters_batched_continuous_and_clipped():
    h = np.linspace(-5.0, 2000.0, 12).reshape(2, 3, 2)
    p = dryden_parameters(h, DRYDEN_SIMULINK)
    assert all(f.shape == h.shape for f in p)
    for edge in (304.8, 609.6):  # 1000 ft and 2000 ft: no jump
        pair = np.stack(
            dryden_parameters(edge + np.array([-1e-7, 1e-7]), DRYDEN_SIMULINK)
        )
        np.testing.assert_allclose(pair[:, 0], pair[:, 1], rtol=1e-6)
    below = dryden_parameters(np.array([-3.0, 0.0, 3.048]), DRYDEN_SIMULINK)
    for f in below:
        assert f[0] == f[1] == f[2]
    np.testing.assert_allclose(below.L_w, 3.048)


def test_high_altitude_poe_table():
    h = np.array([15000.0 * 0.3048, 100000.0 * 0.3048])
    for poe, s_fts in (("light", (4.6, 0.0)), ("moderate", (8.0, 0.0))):
        p = dryden_parameters(h, DrydenConfig(poe=poe))
        np.testing.assert_allclose(p.sigma_w, np.array(s_fts) * 0.3048, atol=1e-12)
    p = dryden_parameters(h, DrydenConfig(poe="severe"))
    np.testing.assert_allclose(p.sigma_u, np.array([22.1, 5.1]) * 0.3048)
    np.testing.assert_allclose(p.L_u, 533.4)


def test_beard_preset_is_fixed():
    p = dryden_parameters(np.array([5.0, 40.0, 3000.0]), DRYDEN_BEARD_LIGHT_LOW)
    np.testing.assert_array_equal(p.L_u, 200.0)
    np.testing.assert_array_equal(p.L_w, 50.0)
    np.testing.assert_array_equal(p.sigma_v, 1.06)
    np.testing.assert_array_equal(p.sigma_w, 0.7)
    assert set(DRYDEN_PRESETS) >= {"simulink", "beard_light_low", "off"}


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"poe": "heavy"}, "poe"),
        ({"blend": "output"}, "blend"),
        ({"W6": -1.0}, "W6"),
        ({"L_high": 0.0}, "L_high"),
        ({"h_min": 0.0}, "h_min"),
        ({"recompute_tol": 1.5}, "recompute_tol"),
        ({"scale_lengths": (1.0, 1.0, 1.0)}, "together"),
        ({"scale_lengths": (1.0, 1.0), "intensities": (1.0, 1.0, 1.0)}, "3 entries"),
        ({"scale_lengths": (1.0, -1.0, 1.0), "intensities": (1, 1, 1)}, "> 0"),
        ({"component_heading": float("nan")}, "component_heading"),
    ],
)
def test_config_validation(kwargs, match):
    with pytest.raises(ValueError, match=match):
        DrydenConfig(**kwargs)


def test_config_replace_rejects_unknown_field():
    with pytest.raises(TypeError):
        dataclasses.replace(DRYDEN_SIMULINK, no_such_field=1.0)


# ---------------------------------------------------------------- exact discretisation
def test_stationary_variance_exact():
    p = dryden_parameters(np.array([H40]), DRYDEN_SIMULINK)
    for axis, L, s, var in (
        ("u", p.L_u[0], p.sigma_u[0], 6.141864),
        ("v", p.L_v[0], p.sigma_v[0], 6.141864),
        ("w", p.L_w[0], p.sigma_w[0], 2.25),
    ):
        A, B, C = forming_filter(L, s, V50, axis)
        P = sla.solve_continuous_lyapunov(A, -B @ B.T)
        if axis != "u":
            P_cf = double_pole_stationary(L / V50)
            np.testing.assert_allclose(P, P_cf, rtol=1e-12, atol=1e-14 * P.max())
        np.testing.assert_allclose((C @ P @ C.T)[0, 0], var, rtol=2e-6)
        np.testing.assert_allclose((C @ P @ C.T)[0, 0], s**2, rtol=1e-12)


def test_sampled_autocorrelation_equals_analytic():
    dt = 0.01
    p = dryden_parameters(np.array([H40]), DRYDEN_SIMULINK)
    published = {  # PHYSICS.md §4.4 at h = 40 m, V = 50 m/s
        "u": (5.34706, 3.52826),
        "v": (4.97656, 2.55036),
        "w": (0.82798, -0.04617),
    }
    for axis, L, s in (
        ("u", p.L_u[0], p.sigma_u[0]),
        ("v", p.L_v[0], p.sigma_v[0]),
        ("w", p.L_w[0], p.sigma_w[0]),
    ):
        A, B, C = forming_filter(L, s, V50, axis)
        Phi, _ = _van_loan(A, B, dt)
        P = sla.solve_continuous_lyapunov(A, -B @ B.T)
        Phik = np.eye(A.shape[0])
        for k in range(201):
            R = (C @ Phik @ P @ C.T)[0, 0]
            np.testing.assert_allclose(
                R, _R_analytic(k * dt, L, s, V50, axis), rtol=1e-9, atol=1e-12
            )
            if k in (50, 200):
                np.testing.assert_allclose(
                    R, published[axis][k == 200], rtol=0, atol=6e-6
                )
            Phik = Phi @ Phik


@pytest.mark.parametrize("T", [0.0061, 0.05, 0.8, 3.6, 10.67, 1e3])
@pytest.mark.parametrize("dt", [1e-4, 0.01, 0.05, 0.2])
def test_closed_forms_match_van_loan(T, dt):
    A = np.array([[-1.0 / T]])
    Phi, Q = _van_loan(A, np.array([[1.0]]), dt)
    phi, q = ou_discrete(T, dt)
    np.testing.assert_allclose(phi, Phi[0, 0], rtol=1e-12)
    np.testing.assert_allclose(q, Q[0, 0], rtol=1e-9)

    A, B, _ = forming_filter(T, 1.0, 1.0, "v")  # L = T, V = 1
    Phi_vl, Q_vl = _van_loan(A, B, dt)
    Phi, Q = double_pole_discrete(T, dt)
    scale = np.sqrt(np.outer(np.diag(Q_vl), np.diag(Q_vl)))
    np.testing.assert_allclose(Phi, Phi_vl, rtol=1e-9, atol=1e-12 * np.abs(Phi).max())
    np.testing.assert_allclose(Q / scale, Q_vl / scale, rtol=0, atol=1e-7)
    # the hot path's normalised form: z = D^-1 x, P = D D^T
    P = double_pole_stationary(T)
    D = np.sqrt(np.diag(P))
    p11, p12, p21, p22, l11, l21, l22 = _double_pole_normalized(np.array(dt / T))
    Phi_z = np.array([[p11, p12], [p21, p22]])
    G = np.array([[l11, 0.0], [l21, l22]])
    np.testing.assert_allclose(Phi_z, Phi * D[None, :] / D[:, None], atol=1e-14)
    np.testing.assert_allclose(G @ G.T + Phi_z @ Phi_z.T, np.eye(2), atol=1e-14)
    np.testing.assert_allclose(G @ G.T, Q / np.outer(D, D), rtol=1e-9, atol=1e-15)


def test_double_pole_small_step_no_cancellation():
    a = np.array([0.0, 1e-9, 1e-6, 1e-3, 0.00999, 0.01001, 5.0, 800.0])
    p11, p12, p21, p22, l11, l21, l22 = _double_pole_normalized(a)
    assert np.all(np.isfinite([p11, p12, p21, p22, l11, l21, l22]))
    np.testing.assert_allclose(l11[1:4] ** 2, (2 * a[1:4]) ** 3 / 6, rtol=2e-3)
    assert l11[0] == l21[0] == l22[0] == 0.0 and p11[0] == 1.0
    # continuity across the series/direct switch at 2a = 0.02
    edge = _double_pole_normalized(0.01 + np.array([-1e-13, 1e-13]))
    for c in edge:
        np.testing.assert_allclose(c[0], c[1], rtol=1e-9)


def test_normalised_transition_keeps_identity_covariance():
    # I = Phi_z Phi_z^T + G G^T to rounding over the whole range of a = V dt / L
    a = np.geomspace(1e-9, 1e3, 4001)
    p11, p12, p21, p22, l11, l21, l22 = _double_pole_normalized(a)
    r00 = 1 - (p11**2 + p12**2) - l11**2
    r01 = -(p11 * p21 + p12 * p22) - l11 * l21
    r11 = 1 - (p21**2 + p22**2) - (l21**2 + l22**2)
    assert max(np.abs(r).max() for r in (r00, r01, r11)) < 2e-15


# ---------------------------------------------------------------- sample statistics
def _stats_case(seed: int, dt: float, n: int, duration: float):
    wind = Wind(n, [10.0, 0.0, 0.0], DRYDEN_SIMULINK, _streams(seed, n))
    h, V = np.full(n, H40), np.full(n, V50)
    wind.reset(h, V)
    g = _run(wind, int(round(duration / dt)), dt, h, V)
    return wind, g


@pytest.mark.parametrize("dt", [0.01, 0.05])
@pytest.mark.parametrize("seed", [1, 2, 3])
def test_sample_std_and_correlation(seed, dt):
    n, duration = 400, 20.0  # 8000 aircraft-seconds per case
    wind, g = _stats_case(seed, dt, n, duration)
    # mean wind along north: gust frame = NED
    sig = np.array([S_UV40, S_UV40, S_W40])
    L = np.array([L_UV40, L_UV40, L_W40])
    std = np.sqrt(np.mean(g**2, axis=(0, 1)))
    np.testing.assert_allclose(std, sig, rtol=0.10)
    var = std**2
    for tau in (0.5, 1.0, 2.0):
        lag = int(round(tau / dt))
        rho = np.mean(g[:-lag] * g[lag:], axis=(0, 1)) / var
        for c, axis in enumerate("uvw"):
            expected = _R_analytic(tau, L[c], sig[c], V50, axis) / sig[c] ** 2
            assert abs(rho[c] - expected) < 0.06, (axis, tau, rho[c], expected)
    # correlation time of u: integral of rho_u = L_u / V = 3.6 s
    lags = np.arange(0, int(round(12.0 / dt)))
    x = g[:, :, 0]
    acf = np.array([np.mean(x[: x.shape[0] - k] * x[k:]) for k in lags]) / var[0]
    t_c = np.trapezoid(acf, dx=dt) + (acf[-1] * L_UV40 / V50)  # analytic tail
    assert abs(t_c / (L_UV40 / V50) - 1.0) < 0.15, t_c


@pytest.mark.parametrize("dt", [0.01, 0.05])
def test_welch_psd_matches_dryden_spectrum(dt):
    n, duration, seed = 200, 80.0, 7
    wind, g = _stats_case(seed, dt, n, duration)
    fs = 1.0 / dt
    nperseg = int(round(20.0 / dt))  # 0.05 Hz bins
    f, S = ss.welch(g, fs=fs, nperseg=nperseg, axis=0, detrend=False)
    S = S.mean(axis=1)  # (freq, 3), averaged over aircraft
    band = (f >= 2 * f[1]) & (f <= 0.3 * fs / 2)
    w = 2 * np.pi * f[band]
    for c, (L, s) in enumerate(((L_UV40, S_UV40), (L_UV40, S_UV40), (L_W40, S_W40))):
        x = L * w / V50
        if c == 0:
            phi = s**2 * (2 * L / V50) / (1 + x**2)
        else:
            phi = s**2 * (L / V50) * (1 + 3 * x**2) / (1 + x**2) ** 2
        ratio = S[band, c] / (2 * phi)  # one-sided per Hz = 2 Phi(2 pi f)
        assert np.all(np.abs(ratio - 1) < 0.25), (c, ratio.min(), ratio.max())


def test_variance_stays_stationary_through_parameter_changes():
    # climb from 40 m to 1000 m: normalised state keeps Var = sigma(h)^2 throughout
    n, dt = 400, 0.05
    wind = Wind(n, [0.0, 0.0, 0.0], DRYDEN_SIMULINK, _streams(11, n))
    wind.reset(np.full(n, 40.0), np.full(n, 30.0))
    hs = np.linspace(40.0, 1000.0, 400)
    g = np.empty((hs.size, n, 3))
    for k, h in enumerate(hs):
        g[k] = wind.step(dt, np.full(n, h), np.full(n, 30.0 + k * 0.05))
    p = wind.params
    np.testing.assert_allclose(p.sigma_u, 2.2198, rtol=0.011)
    z = g[-100:] / np.array([p.sigma_u[0], p.sigma_v[0], p.sigma_w[0]])
    np.testing.assert_allclose(np.sqrt(np.mean(z**2, axis=(0, 1))), 1.0, rtol=0.1)


# ---------------------------------------------------------------- streams, determinism
def _per_aircraft_run(n, seed, steps, dt, block=512, resets=()):
    rngs = _streams(seed, 5)[:n]
    wind = Wind(n, [10.0, 2.0, 0.0], DRYDEN_SIMULINK, rngs, block=block)
    h0 = 40.0 + 30.0 * np.arange(n)
    V0 = 45.0 + np.arange(n)
    wind.reset(h0, V0)
    out = np.empty((steps, n, 3))
    for k in range(steps):
        if k in resets:
            mask = np.zeros(n, dtype=bool)
            mask[0] = True
            wind.reset(h0, V0, mask)
        t = k * dt
        # aircraft 0 holds its altitude (airspeed-only updates); the others climb
        # and sink, so their coefficient rebuilds differ from aircraft 0's
        h = h0 + 5.0 * np.arange(n) * np.sin((1.0 + np.arange(n)) * t)
        out[k] = wind.step(dt, h, V0 + 3.0 * np.cos(0.7 * t + np.arange(n)))
    return out


def test_aircraft_stream_independent_of_batch_size():
    steps = 700  # crosses a block refill
    solo = _per_aircraft_run(1, 5, steps, 0.01, resets=(300,))
    batch = _per_aircraft_run(5, 5, steps, 0.01, resets=(300,))
    np.testing.assert_array_equal(solo[:, 0], batch[:, 0])
    assert not np.array_equal(batch[:, 0], batch[:, 1])


def test_block_size_does_not_change_results():
    a = _per_aircraft_run(3, 8, 400, 0.02, block=512, resets=(33, 250))
    b = _per_aircraft_run(3, 8, 400, 0.02, block=7, resets=(33, 250))
    np.testing.assert_array_equal(a, b)


def test_seeded_runs_repeat_bit_for_bit():
    a = _per_aircraft_run(4, 9, 300, 0.01)
    b = _per_aircraft_run(4, 9, 300, 0.01)
    np.testing.assert_array_equal(a, b)
    shared = [
        Wind(3, [0, 0, 0], DRYDEN_SIMULINK, np.random.default_rng(4)) for _ in range(2)
    ]
    outs = []
    for w in shared:
        w.reset(40.0, 50.0)
        outs.append(_run(w, 600, 0.01, np.full(3, 40.0), np.full(3, 50.0)))
    np.testing.assert_array_equal(outs[0], outs[1])


def test_reseed_restarts_stream():
    n = 3
    wind = Wind(n, [0, 0, 0], DRYDEN_SIMULINK, _streams(1, n))
    wind.reset(40.0, 50.0)
    _run(wind, 123, 0.01, np.full(n, 40.0), np.full(n, 50.0))
    mask = np.array([False, True, False])
    wind.reset(40.0, 50.0, mask, rngs=[np.random.default_rng(77)])
    after = _run(wind, 50, 0.01, np.full(n, 40.0), np.full(n, 50.0))
    fresh = Wind(1, [0, 0, 0], DRYDEN_SIMULINK, [np.random.default_rng(77)])
    fresh.reset(40.0, 50.0)
    ref = _run(fresh, 50, 0.01, np.full(1, 40.0), np.full(1, 50.0))
    np.testing.assert_array_equal(after[:, 1], ref[:, 0])


# ---------------------------------------------------------------- frames, off, API
def test_turbulence_off_gives_exact_mean():
    mean = np.array([[10.0, -3.0, 0.5], [0.0, 0.0, 0.0]])
    wind = Wind(2, mean, DRYDEN_OFF)
    np.testing.assert_array_equal(wind.reset(40.0, 50.0), mean)
    for _ in range(3):
        np.testing.assert_array_equal(wind.step(0.01, np.full(2, 40.0), 50.0), mean)
    np.testing.assert_array_equal(wind.gust_n, 0.0)


def test_gust_frame_follows_mean_wind():
    def gusts(mean):
        wind = Wind(2, mean, DRYDEN_SIMULINK, _streams(3, 2))
        wind.reset(40.0, 50.0)
        return _run(wind, 50, 0.01, np.full(2, 40.0), np.full(2, 50.0))

    north = gusts([10.0, 0.0, 0.0])  # u along north
    east = gusts([0.0, 10.0, 0.0])  # u along east, v along south
    np.testing.assert_allclose(east[..., 1], north[..., 0], rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(east[..., 0], -north[..., 1], rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(east[..., 2], north[..., 2], rtol=1e-12, atol=1e-12)
    cfg = dataclasses.replace(DRYDEN_SIMULINK, component_heading=np.pi / 2)
    wind = Wind(2, [10.0, 0.0, 0.0], cfg, _streams(3, 2))
    wind.reset(40.0, 50.0)
    fixed = _run(wind, 50, 0.01, np.full(2, 40.0), np.full(2, 50.0))
    np.testing.assert_allclose(fixed, east, rtol=1e-12, atol=1e-12)


def test_wind_is_mean_plus_rotated_gust_and_logging():
    wind = Wind(2, [10.0, 2.0, 0.0], DRYDEN_SIMULINK, _streams(4, 2))
    w0 = wind.reset(40.0, 50.0)
    np.testing.assert_allclose(w0, wind.mean_wind_n + wind.gust_n, atol=1e-15)
    w1 = wind.step(0.01, np.array([40.0, 100.0]), np.array([50.0, 50.0]))
    np.testing.assert_allclose(w1, wind.mean_wind_n + wind.gust_n, atol=1e-15)
    np.testing.assert_allclose(wind.params.L_w, [40.0, 100.0])
    R = wind.R_g_n
    np.testing.assert_allclose(
        R @ np.array([1.0, 0, 0]), [[10, 2, 0] / np.hypot(10, 2)] * 2
    )
    np.testing.assert_allclose(
        R @ R.transpose(0, 2, 1), np.broadcast_to(np.eye(3), R.shape), atol=1e-15
    )


def test_recompute_tolerance_tracks_parameters():
    n = 1
    for tol in (0.0, 0.01):
        cfg = dataclasses.replace(DRYDEN_SIMULINK, recompute_tol=tol)
        wind = Wind(n, [0, 0, 0], cfg, _streams(2, n))
        wind.reset(40.0, 50.0)
        for h in np.linspace(40.0, 80.0, 101):
            wind.step(0.01, np.array([h]), np.array([50.0]))
        assert abs(wind.params.L_w[0] / 80.0 - 1.0) <= tol + 1e-12


def test_bad_inputs():
    with pytest.raises(ValueError, match="rngs has 2 generators"):
        Wind(3, [0, 0, 0], DRYDEN_SIMULINK, _streams(0, 2))
    with pytest.raises(ValueError, match="mean_wind_n has shape"):
        Wind(3, [0, 0], DRYDEN_SIMULINK, _streams(0, 3))
    with pytest.raises(ValueError, match="rngs is required"):
        Wind(3, [0, 0, 0], DRYDEN_SIMULINK)
    wind = Wind(3, [0, 0, 0], DRYDEN_SIMULINK, _streams(0, 3))
    with pytest.raises(RuntimeError, match="before Wind.reset"):
        wind.step(0.01, np.zeros(3), np.zeros(3))
    with pytest.raises(ValueError, match="first reset"):
        wind.reset(40.0, 50.0, np.array([True, False, False]))
    wind.reset(40.0, 50.0)
    with pytest.raises(ValueError, match=r"h has shape \(2,\)"):
        wind.step(0.01, np.zeros(2), np.zeros(3))
    with pytest.raises(ValueError, match="dt="):
        wind.step(0.0, np.zeros(3), np.zeros(3))
    with pytest.raises(ValueError, match="mask"):
        wind.reset(40.0, 50.0, np.ones(2, dtype=bool))


def test_generator_chunked_draws_equal_contiguous():
    # the property the per-aircraft block scheme relies on
    a = np.random.default_rng(3).standard_normal(1000)
    g = np.random.default_rng(3)
    b = np.concatenate(
        [g.standard_normal(5), g.standard_normal(333), g.standard_normal(662)]
    )
    np.testing.assert_array_equal(a, b)


def test_a_pickled_wind_goes_on_like_the_original():
    """The refill draws through bit-generator addresses of this process's streams: a
    copy (pickled, as for a worker or a checkpoint) takes its own and continues the
    original's winds exactly, across refills."""
    n, dt = 3, 0.01
    wind = Wind(n, [10.0, 0.0, 0.0], DRYDEN_SIMULINK, _streams(21, n), block=16)
    wind.reset(np.full(n, 40.0), np.full(n, 50.0))
    h, V = np.full(n, 40.0), np.full(n, 50.0)
    for _ in range(37):
        wind.step(dt, h, V)
    copy = pickle.loads(pickle.dumps(wind))
    a = np.array([wind.step(dt, h, V) for _ in range(100)])
    b = np.array([copy.step(dt, h, V) for _ in range(100)])
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(wind.stream_addresses, copy.stream_addresses)


def test_reserve_beyond_the_block_grows_the_buffer_in_draw_order():
    """reserve(k) with k larger than the block: a larger buffer, each aircraft's
    unread rows first and its stream's next draws after them (what a driver running
    more substeps per call than the block holds needs)."""
    n, h, V = 3, np.full(3, 40.0), np.full(3, 50.0)
    big = Wind(n, [10.0, 0.0, 0.0], DRYDEN_SIMULINK, _streams(5, n), block=512)
    small = Wind(n, [10.0, 0.0, 0.0], DRYDEN_SIMULINK, _streams(5, n), block=3)
    for w in (big, small):
        w.reset(h, V)
        w.step(0.01, h, V)  # aircraft partway into their blocks
    small.reserve(10)
    assert small.noise.shape[1] == 10
    for i in range(n):
        pb, ps = big.noise_pos[i], small.noise_pos[i]
        np.testing.assert_array_equal(
            small.noise[i, ps : ps + 10], big.noise[i, pb : pb + 10]
        )
    a = np.array([big.step(0.01, h, V) for _ in range(40)])
    b = np.array([small.step(0.01, h, V) for _ in range(40)])
    np.testing.assert_array_equal(a, b)


def test_replaced_streams_get_their_own_addresses():
    """A reset that replaces some aircraft's generators (a respawn) updates their
    rows of stream_addresses only, and the refill then draws from the new ones."""
    n, h, V = 3, np.full(3, 40.0), np.full(3, 50.0)
    wind = Wind(n, [10.0, 0.0, 0.0], DRYDEN_SIMULINK, _streams(8, n), block=4)
    wind.reset(h, V)
    before = wind.stream_addresses.copy()
    new = np.random.default_rng(99)
    mask = np.array([False, True, False])
    wind.reset(h, V, mask=mask, rngs=[new])
    addr = wind.stream_addresses
    assert np.array_equal(addr[[0, 2]], before[[0, 2]])
    assert tuple(addr[1]) == bitgen_addresses(new)
    ref = np.random.default_rng(99)
    ref.standard_normal(5)  # the reset's own draw of the new stream
    wind.reserve(4)
    p = wind.noise_pos[1]
    np.testing.assert_array_equal(wind.noise[1, p : p + 4], ref.standard_normal((4, 5)))
