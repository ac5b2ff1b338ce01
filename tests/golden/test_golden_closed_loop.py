"""The compiled closed loop against the numpy engine's 2 s of the paper scenario."""

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from record_closed_loop import make, record  # noqa: E402

GOLDEN = np.load(Path(__file__).with_name("closed_loop.npz"))


def test_closed_loop_matches_numpy_engine():
    new = record(make())
    np.testing.assert_array_equal(new["alive"], GOLDEN["alive"])
    # one substep agrees to ~1e-15; over 200 substeps of a closed loop the
    # differences grow, but stay far below anything physical
    np.testing.assert_allclose(new["x"], GOLDEN["x"], rtol=1e-7, atol=1e-7)
    np.testing.assert_allclose(new["wind_n"], GOLDEN["wind_n"], rtol=1e-7, atol=1e-7)
    np.testing.assert_allclose(new["delta"], GOLDEN["delta"], rtol=1e-6, atol=1e-7)
    # the first substep: to 1e-10
    np.testing.assert_allclose(new["x"][0], GOLDEN["x"][0], rtol=1e-10, atol=1e-10)
