"""The compiled guidance against the numpy engine's golden set (record_guidance.py).

Floats to 1e-10 relative (absolute floor 1e-10 of the array's scale), integers and
masks exactly; the 30-call sequences too.
"""

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import uav_subsume_env.guidance as G

sys.path.insert(0, str(Path(__file__).parent))
from record_guidance import (  # noqa: E402
    RES2,
    fingerprint,
    guidance_input,
    guidance_state,
    inputs,
    outputs,
    residuals,
)

GOLDEN = np.load(Path(__file__).with_name("guidance.npz"))
INPUTS = inputs()
NEW = outputs(G, INPUTS)
KEYS = sorted(k for k in GOLDEN.files if not k.startswith("_"))


def test_inputs_unchanged():
    np.testing.assert_array_equal(fingerprint(INPUTS), GOLDEN["_fingerprint"])


def test_same_outputs_recorded():
    assert sorted(NEW) == KEYS


@pytest.mark.parametrize("name", KEYS)
def test_guidance_matches_numpy_engine(name):
    new, old = np.asarray(NEW[name]), GOLDEN[name]
    assert new.shape == old.shape, (new.shape, old.shape)
    if old.dtype.kind == "f":
        scale = max(1.0, float(np.max(np.abs(old), initial=0.0)))
        np.testing.assert_allclose(new, old, rtol=1e-10, atol=1e-10 * scale)
    else:
        assert new.dtype.kind == old.dtype.kind, (new.dtype, old.dtype)
        np.testing.assert_array_equal(new, old)


def _rows(d: dict, idx: np.ndarray) -> dict:
    """The inputs of the aircraft ``idx`` only (per-aircraft arrays have 1,000 rows)."""
    n = len(d["p_n"])
    return {
        k: v[idx] if getattr(v, "ndim", 0) and len(v) == n else v for k, v in d.items()
    }


def test_aircraft_independent_of_the_batch():
    """An aircraft gives the same bits alone as among 1,000 (5 steps, + governor)."""
    cfg = G.GuidanceConfig(residual_rate="difference")

    def run(d):
        n = len(d["p_n"])
        g = G.SubsumptionGuidance(cfg, n, layers=RES2)
        g.state = guidance_state(G, d, n, cfg, RES2)
        gov = G.ReferenceGovernor(cfg, n)
        inp = guidance_input(G, d, n)
        outs = []
        for _ in range(5):
            out = g(inp, residuals(d, RES2, n), Vd=d["Vd"])
            outs.append((out, gov(out, inp)))
        return outs

    idx = np.array([3, 500, 999])
    full, alone = run(INPUTS), run(_rows(INPUTS, idx))
    for (o_f, r_f), (o_a, r_a) in zip(full, alone):
        for a, b in zip(o_f[:-3] + o_f[-2:], o_a[:-3] + o_a[-2:]):
            np.testing.assert_array_equal(np.asarray(a)[idx], b)
        for a, b in zip(r_f, r_a):
            np.testing.assert_array_equal(a[idx], b)


def test_plain_python_runs_the_same_source(tmp_path):
    """With NUMBA_DISABLE_JIT=1 the kernels run as plain Python, to the same results."""
    path = tmp_path / "plain.npz"
    code = (
        "import sys, numpy as np; sys.path.insert(0, sys.argv[1]);"
        "import uav_subsume_env.guidance as G; from record_guidance import outputs;"
        "np.savez(sys.argv[2], **outputs(G))"
    )
    env = dict(os.environ, NUMBA_DISABLE_JIT="1")
    here = str(Path(__file__).parent)
    subprocess.run([sys.executable, "-c", code, here, str(path)], env=env, check=True)
    with np.load(path) as plain:
        assert sorted(plain.files) == sorted(NEW)
        for k in plain.files:
            a, b = plain[k], np.asarray(NEW[k])
            if b.dtype.kind == "f":
                np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12, err_msg=k)
            else:
                np.testing.assert_array_equal(a, b, err_msg=k)
