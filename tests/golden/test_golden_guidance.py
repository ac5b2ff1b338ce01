"""The compiled guidance against the numpy engine's golden set (record_guidance.py).

Floats to 1e-10 relative (absolute floor 1e-10 of the array's scale), integers and
masks exactly; the 30-call sequences too.
"""

import sys
from pathlib import Path

import numpy as np
import pytest

import uav_subsume_env.guidance as G

sys.path.insert(0, str(Path(__file__).parent))
from record_guidance import fingerprint, inputs, outputs  # noqa: E402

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
