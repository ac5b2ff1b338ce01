"""Record the golden set of the dynamics modules (fixedwing, autopilot) from the engine.

Run from the repository root against the ORIGINAL numpy engine (issue 11):

    PYTHONPATH=/work/numpy_ref python tests/golden/record_dynamics.py

It draws 1,000 random, physically plausible aircraft (seed 20240611): airspeed
15-80 m/s, alpha in [-0.4, 0.8] rad (the post-stall blend included), beta in
[-0.3, 0.3] rad, uniformly random attitudes, body rates N(0, 0.5) rad/s, wind
N(0, 5) m/s per axis plus a body gust N(0, 1) m/s, surfaces in [-0.45, 0.45] rad and
throttle in [0, 1]. One batched call of each public function of
``dynamics.fixedwing`` (three airframes: Set B, Set A, Set B with post-stall drag),
a few trims, and the autopilot (three gain sets over the 1,000 aircraft) on its first
call after a reset and on the 21st call of a smooth input sequence
(:func:`autopilot_inputs`, plain elementwise arithmetic so the test rebuilds it
exactly). Everything goes to ``tests/golden/dynamics.npz``; the test is
``tests/golden/test_golden_dynamics.py``.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np

SEED = 20240611
N = 1000
DT = 0.01
N_SEQ = 21  # autopilot calls in the sequence; the last one is recorded
OUT = Path(__file__).with_name("dynamics.npz")

# (airframe key, Va, gamma [rad], strict)
TRIMS = (
    ("B", 50.0, 0.0),
    ("B", 50.0, math.radians(10.0)),
    ("B", 50.0, math.radians(20.0)),
    ("B", 30.0, 0.0),
    ("B", 40.0, math.radians(-5.0)),
    ("B", 70.0, 0.0),
    ("A", 25.0, 0.0),
    ("A", 50.0, 0.0),  # infeasible: throttle clamped
)
# autopilot gain sets and the aircraft they fly: [lo, hi)
AP_SPLIT = ((0, 400), (400, 700), (700, 1000))


def airframes():
    from uav_subsume_env.dynamics.airframe import AEROSONDE_50, AEROSONDE_MAVSIM

    return {
        "B": AEROSONDE_50,
        "A": AEROSONDE_MAVSIM,
        "P": dataclasses.replace(AEROSONDE_50, post_stall_drag=True),
    }


def gain_sets():
    from uav_subsume_env.dynamics.autopilot import AutopilotGains

    return (
        AutopilotGains(),
        AutopilotGains(exact_wind_rate=True, k_s=1.0, K=(6.0, 6.0, 4.0)),
        AutopilotGains(scale_lateral=False, k_I=0.2, delta_h=0.0),
    )


def _unit_rows(q: np.ndarray) -> np.ndarray:
    nq = np.sqrt(
        q[:, 0] * q[:, 0] + q[:, 1] * q[:, 1] + q[:, 2] * q[:, 2] + q[:, 3] * q[:, 3]
    )
    return q / nq[:, None]


def draw_inputs(rng: np.random.Generator) -> dict[str, np.ndarray]:
    """Random states, controls, winds and autopilot references (no engine calls)."""
    n = N
    Va = rng.uniform(15.0, 80.0, n)
    alpha = rng.uniform(-0.4, 0.8, n)
    beta = rng.uniform(-0.3, 0.3, n)
    vr_b = np.stack(
        (Va * np.cos(alpha) * np.cos(beta), Va * np.sin(beta),
         Va * np.sin(alpha) * np.cos(beta)), axis=1
    )  # fmt: skip
    q_nb = _unit_rows(rng.normal(size=(n, 4)))
    wind_n = rng.normal(0.0, 5.0, (n, 3))
    # v_b = vr_b + R_n_b wind_n, R_b_n from q_nb (written out: no engine call)
    e0, e1, e2, e3 = q_nb.T
    R = np.empty((n, 3, 3))
    R[:, 0, 0] = 1 - 2 * (e2 * e2 + e3 * e3)
    R[:, 0, 1] = 2 * (e1 * e2 - e0 * e3)
    R[:, 0, 2] = 2 * (e1 * e3 + e0 * e2)
    R[:, 1, 0] = 2 * (e1 * e2 + e0 * e3)
    R[:, 1, 1] = 1 - 2 * (e1 * e1 + e3 * e3)
    R[:, 1, 2] = 2 * (e2 * e3 - e0 * e1)
    R[:, 2, 0] = 2 * (e1 * e3 - e0 * e2)
    R[:, 2, 1] = 2 * (e2 * e3 + e0 * e1)
    R[:, 2, 2] = 1 - 2 * (e1 * e1 + e2 * e2)
    v_b = vr_b + np.einsum("nji,nj->ni", R, wind_n)
    x = np.zeros((n, 13))
    x[:, 0:3] = rng.normal(0.0, 300.0, (n, 3))
    x[:, 3:6] = v_b
    x[:, 6:10] = q_nb
    x[:, 10:13] = rng.normal(0.0, 0.5, (n, 3))
    delta = np.empty((n, 4))
    delta[:, 0:3] = rng.uniform(-0.45, 0.45, (n, 3))
    delta[:, 3] = rng.uniform(0.0, 1.0, n)
    gust_b = rng.normal(0.0, 1.0, (n, 3))
    f_b = rng.normal(0.0, 50.0, (n, 3))
    tau_b = rng.normal(0.0, 5.0, (n, 3))
    T_req = rng.uniform(-150.0, 200.0, n)
    # autopilot: references near the wind frame, rates and their smooth drift
    q_nd = _unit_rows(q_nb + rng.normal(0.0, 0.2, (n, 4)))
    q_nd[::5] *= -1.0  # eta~ < 0 on the first call: sigma starts at -1
    q_nd_rate = rng.normal(0.0, 0.3, (n, 4))
    q_nd_rate[::7] *= 25.0  # fast references: eta~ crosses the hysteresis band
    return {
        "x": x,
        "delta": delta,
        "wind_n": wind_n,
        "gust_b": gust_b,
        "f_b": f_b,
        "tau_b": tau_b,
        "T_req": T_req,
        "alpha_in": alpha,
        "beta_in": beta,
        "q_nd": q_nd,
        "w_nd_d": rng.normal(0.0, 0.3, (n, 3)),
        "w_nd_d_dot": rng.normal(0.0, 0.5, (n, 3)),
        "Vd": Va + rng.normal(0.0, 3.0, n),
        "Vd_dot": rng.normal(0.0, 0.5, n),
        "delta_t0": rng.uniform(0.0, 1.0, n),
        # drift of the sequence, per second
        "x_rate": np.concatenate(
            (
                rng.normal(0.0, 40.0, (n, 3)),
                rng.normal(0.0, 2.0, (n, 3)),
                rng.normal(0.0, 0.3, (n, 4)),
                rng.normal(0.0, 0.5, (n, 3)),
            ),
            axis=1,
        ),  # fmt: skip
        "wind_rate": rng.normal(0.0, 2.0, (n, 3)),
        "q_nd_rate": q_nd_rate,
    }


def autopilot_inputs(g: dict[str, np.ndarray], k: int, lo: int, hi: int):
    """Inputs of call k of the sequence for aircraft [lo, hi): elementwise only."""
    s = slice(lo, hi)
    t = k * DT
    x = g["x"][s] + t * g["x_rate"][s]
    x[:, 6:10] = _unit_rows(x[:, 6:10])
    wind_n = g["wind_n"][s] + t * g["wind_rate"][s]
    q_nd = _unit_rows(g["q_nd"][s] + t * g["q_nd_rate"][s])
    w_nd_d = g["w_nd_d"][s] + t * g["w_nd_d_dot"][s]
    Vd = g["Vd"][s] + t * g["Vd_dot"][s]
    return x, wind_n, q_nd, w_nd_d, g["w_nd_d_dot"][s].copy(), Vd, g["Vd_dot"][s]


CT_FIELDS = ("vr", "ab", "Va", "Va2", "Va_s", "cacb", "qS", "tau0", "F0", "dF", "T0")
AP_DIAG = (
    "eta", "sigma", "e_q", "s", "w_dw_w", "w_dot_cmd_b", "tau_cmd", "delta_cmd",
    "saturated", "Va", "Va_err", "T_req", "I_V", "delta_t_prev",
)  # fmt: skip


def run_autopilot(g: dict[str, np.ndarray], n_max: int | None = None):
    """The two recorded autopilot calls for every gain set, as one dict of arrays.

    Keys ``ap{j}_{call}_{name}`` with j the gain set, call ``first`` (fresh reset,
    Vd_dot = 0) or ``seq`` (21st call of the sequence with Vd_dot), name ``delta`` or
    one of :data:`AP_DIAG`. Runs against whatever engine is importable; ``n_max``
    keeps only the first n_max aircraft of each gain set (rows are independent).
    """
    from uav_subsume_env.dynamics.autopilot import Autopilot

    af = airframes()["B"]
    out = {}
    for j, (gains, (lo, hi)) in enumerate(zip(gain_sets(), AP_SPLIT)):
        if n_max is not None:
            hi = min(hi, lo + n_max)
        n = hi - lo
        # first call after a reset
        ap = Autopilot(af, n, gains)
        ap.reset(delta_t=g["delta_t0"][lo:hi])
        x, wind_n, q_nd, w, wd, Vd, _ = autopilot_inputs(g, 0, lo, hi)
        out[f"ap{j}_first_delta"] = ap(x, wind_n, q_nd, w, wd, Vd, DT)
        for name in AP_DIAG:
            out[f"ap{j}_first_{name}"] = np.asarray(getattr(ap, name)).copy()
        # a sequence of calls; reset half the aircraft half way (mask path)
        ap = Autopilot(af, n, gains)
        ap.reset(delta_t=g["delta_t0"][lo:hi])
        for k in range(N_SEQ):
            if k == 10:
                mask = np.arange(n) % 2 == 0
                ap.reset(mask, delta_t=0.6)
            x, wind_n, q_nd, w, wd, Vd, Vd_dot = autopilot_inputs(g, k, lo, hi)
            d = ap(x, wind_n, q_nd, w, wd, Vd, DT, Vd_dot)
        out[f"ap{j}_seq_delta"] = d
        for name in AP_DIAG:
            out[f"ap{j}_seq_{name}"] = np.asarray(getattr(ap, name)).copy()
    return out


def main() -> None:
    from uav_subsume_env.dynamics import fixedwing as fw

    print(f"engine: {fw.__file__}")
    afs = airframes()
    B, A, P = afs["B"], afs["A"], afs["P"]
    g = draw_inputs(np.random.default_rng(SEED))
    x, delta, wind, gust = g["x"], g["delta"], g["wind_n"], g["gust_b"]
    out = dict(g)

    air = fw.air_data(x, wind, gust)
    out.update(air_vr_b=air.vr_b, air_Va=air.Va, air_alpha=air.alpha, air_beta=air.beta)
    for key, af, w_, gb in (
        ("fmB", B, wind, None),
        ("fmBg", B, wind, gust),
        ("fmA", A, wind, None),
        ("fmP", P, wind, None),
        ("fmB0", B, None, None),
    ):
        f_b, tau_b = fw.forces_moments(af, x, delta, w_, gb)
        out[key + "_f_b"], out[key + "_tau_b"] = f_b, tau_b
    out["deriv"] = fw.derivatives(B, x, g["f_b"], g["tau_b"])
    out["stepBg"] = fw.step(B, x, delta, wind, DT, gust)
    out["stepP"] = fw.step(P, x, delta, wind, DT)
    out["stepA0"] = fw.step(A, x, delta, None, DT)
    q_nw, airw = fw.wind_frame(x, wind)
    out["q_nw"], out["wf_Va"] = q_nw, airw.Va
    out["q_bw"] = fw.q_bw(g["alpha_in"], g["beta_in"])
    T_p, Q_p = fw.propulsion(B, air.Va, delta[:, 3])
    out["propB_T"], out["propB_Q"] = T_p, Q_p
    T_pA, Q_pA = fw.propulsion(A, air.Va, delta[:, 3])
    out["propA_T"], out["propA_Q"] = T_pA, Q_pA
    tau0, Bm = fw.moment_allocation_terms(
        B, air.Va, air.alpha, air.beta, x[:, 10:13], Q_p
    )
    out["mat_tau0"], out["mat_B"] = tau0, Bm
    out["thrust_for"] = fw.thrust_for(B, air.Va, g["T_req"])
    T0, _ = fw.propulsion(B, air.Va, 0.0)
    out["thrust_inverse"] = fw.thrust_inverse(B, air.Va, air.Va**2, g["T_req"], T0)
    w = fw.control_workspace(B, N, 1.0)
    t = fw.control_terms(w, x, wind, delta[:, 3])
    for name in CT_FIELDS:
        out["ct_" + name] = np.array(getattr(t, name))
    for i, (key, Va, gam) in enumerate(TRIMS):
        tr = fw.trim(afs[key], Va, gam, strict=False)
        out[f"trim{i}"] = np.r_[
            tr.alpha, tr.beta, tr.delta, tr.x, tr.residual, tr.feasible
        ]
    heading = np.linspace(-3.0, 3.0, 7)
    p_n = np.stack((heading * 10.0, -heading, heading - 100.0), axis=1)
    out["trim_state"] = fw.trim_state(B, 50.0, p_n, heading, 0.05, [5.0, -3.0, 1.0])
    out.update(run_autopilot(g))
    np.savez_compressed(OUT, **out)
    print(f"wrote {OUT} ({OUT.stat().st_size / 1e6:.2f} MB, {len(out)} arrays)")


if __name__ == "__main__":
    main()
