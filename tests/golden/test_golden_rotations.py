"""The compiled rotation kernels against the numpy engine's golden set."""

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
from record_rotations import inputs, outputs  # noqa: E402

GOLDEN = np.load(Path(__file__).with_name("rotations.npz"))
NEW = outputs(inputs())


@pytest.mark.parametrize("name", sorted(GOLDEN.files))
def test_rotation_kernels_match_numpy_engine(name):
    np.testing.assert_allclose(NEW[name], GOLDEN[name], rtol=1e-10, atol=1e-12)
