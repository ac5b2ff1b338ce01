"""The PettingZoo env on the compiled core against the numpy engine (every mode)."""

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
from record_env import MODES, record  # noqa: E402

GOLDEN = np.load(Path(__file__).with_name("env.npz"))


@pytest.mark.parametrize("mode", MODES)
def test_env_matches_numpy_engine(mode):
    new = record(mode)
    np.testing.assert_array_equal(new[f"{mode}_term"], GOLDEN[f"{mode}_term"])
    # observations are float32: agree to a few float32 ulps of their scale
    np.testing.assert_allclose(
        new[f"{mode}_obs"], GOLDEN[f"{mode}_obs"], rtol=1e-5, atol=1e-5
    )
    np.testing.assert_allclose(
        new[f"{mode}_rew"], GOLDEN[f"{mode}_rew"], rtol=1e-6, atol=1e-8
    )
