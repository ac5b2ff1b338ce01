"""The compiled Dryden kernels against the numpy engine's golden set, and the protocol
a compiled driver uses (batch = single aircraft, K substeps per call = K steps)."""

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from numba import njit

sys.path.insert(0, str(Path(__file__).parent))
from record_wind import (  # noqa: E402
    DRYDEN_SIMULINK,
    SEED,
    STEPS,
    _run,
    _streams,
    inputs,
    outputs,
    schedule,
)

from uav_subsume_env.dynamics import wind as wind_module  # noqa: E402
from uav_subsume_env.dynamics.wind import (  # noqa: E402
    Wind,
    dryden_reset_k,
    dryden_step_next_k,
    set_mean_wind_k,
)

KERNELS = [
    getattr(wind_module, name) for name in wind_module.__all__ if name[-2:] == "_k"
]
GOLDEN = np.load(Path(__file__).with_name("wind.npz"))
X = inputs()
NEW = outputs(X)


@pytest.mark.parametrize("name", sorted(GOLDEN.files))
def test_wind_matches_numpy_engine(name):
    np.testing.assert_allclose(NEW[name], GOLDEN[name], rtol=1e-10, atol=1e-12)


def test_batch_equals_single_aircraft_bit_for_bit():
    # the first 20 aircraft of the 1,000-aircraft run as a batch, and 3 of them alone
    n = 20
    batch = _run(X, n, DRYDEN_SIMULINK, _streams(SEED, n), block=64)["winds"]
    np.testing.assert_array_equal(batch, NEW["main_full"][:, :n])
    for i in (0, 3, 16):  # 3: reset at step 100; 16: at 200 with a new stream
        mask = np.arange(n) % 11 == 5
        wind = Wind(1, X["mean"][i], DRYDEN_SIMULINK, [_streams(SEED, n)[i]], block=9)
        _, h, Va = schedule(X, 0, n)
        wind.reset(h[i], Va[i])
        out = np.empty((STEPS, 3))
        for k in range(STEPS):
            dt, h, Va = schedule(X, k, n)
            if k == 100 and i % 7 == 3:
                wind.reset(h[i : i + 1], Va[i : i + 1])
            if k == 200 and mask[i]:
                j = int(np.flatnonzero(np.flatnonzero(mask) == i)[0])
                wind.reset(
                    h[i : i + 1],
                    Va[i : i + 1],
                    rngs=[_streams(SEED + 1, j + 1)[j]],
                    mean_wind_n=X["mean_200"][i],
                )
            out[k] = wind.step(dt, h[i : i + 1], Va[i : i + 1])[0]
        np.testing.assert_array_equal(out, batch[:, i])


@njit(cache=True)
def _driver(dp, st, noise, pos, dt, h, Va, wind_out):
    """K substeps of every aircraft, as the compiled env driver runs them."""
    for j in range(h.shape[0]):
        for i in range(h.shape[1]):
            dryden_step_next_k(
                dp, st, noise, pos, i, dt, h[j, i], Va[j, i], wind_out[j, i]
            )


@pytest.mark.parametrize("shared", [False, True])
def test_driver_substeps_equal_steps(shared):
    n, block = 6, 16
    x = inputs()

    def make():
        rngs = np.random.default_rng(3) if shared else _streams(4, n)
        wind = Wind(n, x["mean"][:n], DRYDEN_SIMULINK, rngs, block=block)
        _, h, Va = schedule(x, 0, n)
        wind.reset(h, Va)
        return wind

    ref, drv = make(), make()
    k0 = 0
    # K > block grows the buffer; dt changes at step 150, at a call boundary
    for K in (1, 5, 16, 3, 40, 7, 16, 1, 33, 28, 12, 60):
        hs = np.empty((K, n))
        Vas = np.empty((K, n))
        want = np.empty((K, n, 3))
        dts = set()
        for j in range(K):
            dt, hs[j], Vas[j] = schedule(x, k0 + j, n)
            dts.add(dt)
            want[j] = ref.step(dt, hs[j], Vas[j])
        assert len(dts) == 1
        drv.reserve(K)
        got = np.empty((K, n, 3))
        _driver(
            drv.kernel_params, drv.state, drv.noise, drv.noise_pos, dt, hs, Vas, got
        )
        np.testing.assert_array_equal(got, want)
        k0 += K
        if K == 16:  # a reset between calls
            mask = np.arange(n) % 2 == 1
            _, h, Va = schedule(x, k0, n)
            for w in (ref, drv):
                fresh = None if shared else _streams(9, int(mask.sum()))
                w.reset(h, Va, mask, rngs=fresh)
    np.testing.assert_array_equal(drv.wind_n, ref.wind_n)
    np.testing.assert_array_equal(drv.params, ref.params)


def test_kernels_allocate_nothing():
    # compiled without Numba's runtime: an allocation would not even compile
    assert len(KERNELS) >= 14
    for kernel in KERNELS:
        assert kernel.targetoptions["_nrt"] is False, kernel.__name__
    # and compiled afresh with it (cached code cannot be inspected; the IR includes
    # the callees) there is no allocation either
    wind = Wind(2, [5.0, 1.0, 0.0], DRYDEN_SIMULINK, _streams(1, 2))
    wind.reset(40.0, 50.0)
    wind.reserve(1)
    dp, st, noise, pos = wind.kernel_params, wind.state, wind.noise, wind.noise_pos
    calls = (
        (dryden_step_next_k, (dp, st, noise, pos, 0, 0.01, 40.0, 50.0, np.empty(3))),
        (dryden_reset_k, (dp, st, 1, 40.0, 50.0)),
        (set_mean_wind_k, (dp, st, 1, np.array([1.0, 2.0, 0.0]))),
    )
    for kernel, args in calls:
        fresh = njit(kernel.py_func)
        fresh(*args)
        (ir,) = fresh.inspect_llvm().values()
        assert "NRT_MemInfo_alloc" not in ir, kernel.__name__


def test_runs_as_plain_python_without_jit():
    code = (
        "import sys; sys.path.insert(0, sys.argv[1]);"
        "import numpy as np, record_wind as r;"
        "x = r.inputs();"
        "g = np.load(sys.argv[2]);"
        "o = r._run(x, 10, r.FIXED_CONFIG, r._streams(r.SEED + 3, 10), 128);"
        "np.testing.assert_allclose(o['winds'], g['fixed_winds'], rtol=1e-10,"
        " atol=1e-12);"
        "o = r._run(x, 4, r.DRYDEN_SIMULINK, r._streams(r.SEED, 4), 64);"
        "np.testing.assert_allclose(o['winds'], g['main_full'][:, :4], rtol=1e-10,"
        " atol=1e-12)"
    )
    here = Path(__file__).parent
    env = dict(os.environ, NUMBA_DISABLE_JIT="1")
    res = subprocess.run(
        [sys.executable, "-c", code, str(here), str(here / "wind.npz")],
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert res.returncode == 0, res.stderr[-3000:]
