"""The compiled dynamics against the golden set of the numpy engine (issue 11).

``dynamics.npz`` was recorded from the original numpy engine by
``tests/golden/record_dynamics.py`` (1,000 random aircraft, one batched call of each
public function of ``dynamics.fixedwing``, a few trims, the autopilot on its first
call and on the 21st call of a sequence). Each call must match to 1e-10 relative
(absolute floor 1e-12 times the array's largest magnitude).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import record_dynamics as rec

from uav_subsume_env.dynamics import fixedwing as fw

GOLD = np.load(Path(__file__).with_name("dynamics.npz"))
AF = rec.airframes()
N = rec.N


def close(new, key, rtol=1e-10):
    old = GOLD[key]
    new = np.asarray(new)
    assert new.shape == old.shape, (key, new.shape, old.shape)
    if old.dtype == bool:
        assert np.array_equal(new, old), key
        return
    atol = 1e-12 * max(1.0, float(np.abs(old).max()))
    np.testing.assert_allclose(new, old, rtol=rtol, atol=atol, err_msg=key)


@pytest.fixture(scope="module")
def g():
    return {k: GOLD[k] for k in rec.draw_inputs(np.random.default_rng(0))}


def test_inputs_are_the_recorded_draw(g):
    """The recording draw is reproducible (the golden file holds the inputs)."""
    again = rec.draw_inputs(np.random.default_rng(rec.SEED))
    for k, v in again.items():
        np.testing.assert_allclose(v, g[k], rtol=1e-14, atol=1e-14, err_msg=k)


def test_air_data(g):
    air = fw.air_data(g["x"], g["wind_n"], g["gust_b"])
    close(air.vr_b, "air_vr_b")
    close(air.Va, "air_Va")
    close(air.alpha, "air_alpha")
    close(air.beta, "air_beta")
    q_nw, air = fw.wind_frame(g["x"], g["wind_n"])
    close(q_nw, "q_nw")
    close(air.Va, "wf_Va")
    close(fw.q_bw(g["alpha_in"], g["beta_in"]), "q_bw")


@pytest.mark.parametrize(
    ("key", "af", "wind", "gust"),
    [
        ("fmB", "B", True, False),
        ("fmBg", "B", True, True),
        ("fmA", "A", True, False),
        ("fmP", "P", True, False),
        ("fmB0", "B", False, False),
    ],
)
def test_forces_moments(g, key, af, wind, gust):
    f_b, tau_b = fw.forces_moments(
        AF[af], g["x"], g["delta"], g["wind_n"] if wind else None,
        g["gust_b"] if gust else None,
    )  # fmt: skip
    close(f_b, key + "_f_b")
    close(tau_b, key + "_tau_b")


def test_derivatives_and_step(g):
    close(fw.derivatives(AF["B"], g["x"], g["f_b"], g["tau_b"]), "deriv")
    B, P, A = AF["B"], AF["P"], AF["A"]
    close(fw.step(B, g["x"], g["delta"], g["wind_n"], rec.DT, g["gust_b"]), "stepBg")
    close(fw.step(P, g["x"], g["delta"], g["wind_n"], rec.DT), "stepP")
    close(fw.step(A, g["x"], g["delta"], None, rec.DT), "stepA0")


def test_propulsion_allocation_thrust(g):
    B, A = AF["B"], AF["A"]
    Va, alpha, beta = GOLD["air_Va"], GOLD["air_alpha"], GOLD["air_beta"]
    T_p, Q_p = fw.propulsion(B, Va, g["delta"][:, 3])
    close(T_p, "propB_T")
    close(Q_p, "propB_Q")
    T_p, Q_p = fw.propulsion(A, Va, g["delta"][:, 3])
    close(T_p, "propA_T")
    close(Q_p, "propA_Q")
    tau0, Bm = fw.moment_allocation_terms(
        B, Va, alpha, beta, g["x"][:, 10:13], GOLD["propB_Q"]
    )
    close(tau0, "mat_tau0")
    close(Bm, "mat_B")
    close(fw.thrust_for(B, Va, g["T_req"]), "thrust_for")
    T0, _ = fw.propulsion(B, Va, 0.0)
    close(fw.thrust_inverse(B, Va, Va**2, g["T_req"], T0), "thrust_inverse")


def test_control_terms(g):
    w = fw.control_workspace(AF["B"], N, 1.0)
    t = fw.control_terms(w, g["x"], g["wind_n"], g["delta"][:, 3])
    for name in rec.CT_FIELDS:
        close(getattr(t, name), "ct_" + name)


@pytest.mark.parametrize("i", range(len(rec.TRIMS)))
def test_trim(i):
    key, Va, gam = rec.TRIMS[i]
    tr = fw.trim(AF[key], Va, gam, strict=False)
    old = GOLD[f"trim{i}"]
    new = np.r_[tr.alpha, tr.beta, tr.delta, tr.x]
    assert tr.feasible == bool(old[20])
    if tr.feasible:  # a root: the same one to well below the solver tolerance
        np.testing.assert_allclose(new, old[:19], rtol=1e-10, atol=1e-12)
        assert tr.residual < 1e-10 and old[19] < 1e-10
    else:
        # throttle clamped: a least-squares minimum in a flat valley, where the
        # Levenberg-Marquardt stop leaves ~1e-9 rad; the minimum itself agrees
        assert tr.residual == pytest.approx(old[19], rel=1e-10)
        np.testing.assert_allclose(new, old[:19], rtol=0, atol=1e-7)


def test_trim_state():
    heading = np.linspace(-3.0, 3.0, 7)
    p_n = np.stack((heading * 10.0, -heading, heading - 100.0), axis=1)
    x = fw.trim_state(AF["B"], 50.0, p_n, heading, 0.05, [5.0, -3.0, 1.0])
    close(x, "trim_state")


@pytest.fixture(scope="module")
def ap_out(g):
    return rec.run_autopilot(g)


@pytest.mark.parametrize("j", range(len(rec.AP_SPLIT)))
def test_autopilot(ap_out, j):
    out = ap_out
    for call in ("first", "seq"):
        for name in ("delta", *rec.AP_DIAG):
            close(out[f"ap{j}_{call}_{name}"], f"ap{j}_{call}_{name}")


def test_batch_equals_single_kernel_calls_bitwise(g):
    """A batch of N through the public API equals N direct kernel calls bit for bit
    (the way a compiled driver calls them), for RK4 and for the autopilot."""
    from uav_subsume_env.dynamics.autopilot import Autopilot, autopilot_step_k

    n = 40
    B = AF["B"]
    x, delta, wind, gust = (g[k][:n] for k in ("x", "delta", "wind_n", "gust_b"))
    xb = fw.step(B, x, delta, wind, rec.DT, gust)
    work = np.empty((4, 13))
    for i in range(n):
        xi = x[i].copy()
        fw.rk4_step_k(B.params, xi, delta[i], wind[i], gust[i], rec.DT, work, xi)
        assert np.array_equal(xi, xb[i])
    # autopilot: 5 calls of the sequence, batched vs per-aircraft kernel calls
    gains = rec.gain_sets()[1]
    batch = Autopilot(B, n, gains)
    single = Autopilot(B, n, gains)
    d = np.empty((n, 4))
    for k in range(5):
        xs, wind_n, q_nd, w, wd, Vd, Vd_dot = rec.autopilot_inputs(g, k, 0, n)
        db = batch(xs, wind_n, q_nd, w, wd, Vd, rec.DT, Vd_dot)
        Vd, Vd_dot = (
            np.broadcast_to(Vd, (n,)).copy(),
            np.broadcast_to(Vd_dot, (n,)).copy(),
        )
        for i in range(n):  # one aircraft per call, rows i .. i + 1
            autopilot_step_k(
                single.params, single.state, i, i + 1, xs, wind_n, q_nd, w, wd, Vd,
                Vd_dot, rec.DT, d,
            )  # fmt: skip
            assert np.array_equal(d[i], db[i])
    for a, b in zip(batch.state, single.state):
        assert np.array_equal(a, b)


def test_runs_as_plain_python_without_jit(tmp_path):
    """``NUMBA_DISABLE_JIT=1``: the same source runs as Python and agrees."""
    import subprocess
    import sys

    script = tmp_path / "nojit.py"
    script.write_text(
        "import numpy as np, sys\n"
        f"sys.path.insert(0, {str(Path(__file__).parent)!r})\n"
        "import record_dynamics as rec\n"
        "from uav_subsume_env.dynamics import fixedwing as fw\n"
        "g = np.load(sys.argv[1])\n"
        "n = 5\n"
        "x1 = fw.step(rec.airframes()['P'], g['x'][:n], g['delta'][:n],"
        " g['wind_n'][:n], rec.DT)\n"
        "out = rec.run_autopilot({k: g[k] for k in g.files}, n_max=n)\n"
        "np.savez(sys.argv[2], x1=x1, **out)\n"
    )
    res = tmp_path / "res.npz"
    env = {**__import__("os").environ, "NUMBA_DISABLE_JIT": "1"}
    subprocess.run(
        [sys.executable, str(script), str(Path(__file__).with_name("dynamics.npz")),
         str(res)], check=True, env=env, timeout=600,
    )  # fmt: skip
    r = np.load(res)
    np.testing.assert_allclose(r["x1"], GOLD["stepP"][:5], rtol=1e-10, atol=1e-10)
    for key in r.files:
        if key.startswith("ap"):
            old = GOLD[key][:5]
            if old.dtype == bool:
                assert np.array_equal(r[key], old), key
            else:
                np.testing.assert_allclose(
                    r[key], old, rtol=1e-9, atol=1e-9, err_msg=key
                )


def test_autopilot_pickles_mid_run(g):
    """A pickled autopilot continues exactly like the original."""
    import pickle

    from uav_subsume_env.dynamics.autopilot import Autopilot

    n = 20
    ap = Autopilot(AF["B"], n, rec.gain_sets()[0])
    inputs = [rec.autopilot_inputs(g, k, 0, n) for k in range(6)]
    for k in range(3):
        ap(*inputs[k][:6], rec.DT, inputs[k][6])
    twin = pickle.loads(pickle.dumps(ap))
    for k in range(3, 6):
        a = ap(*inputs[k][:6], rec.DT, inputs[k][6])
        b = twin(*inputs[k][:6], rec.DT, inputs[k][6])
        assert np.array_equal(a, b)
