"""NumPy's standard normals drawn in compiled code (uav_subsume_env._random) against
NumPy itself: the same values and the same generator state, for every bit generator
NumPy ships, interleaved with NumPy's own draws."""

from __future__ import annotations

import pickle

import numpy as np
import pytest

from uav_subsume_env._random import bitgen_addresses, standard_normal_k
from uav_subsume_env.dynamics.wind import NOISE_PER_STEP, refill_streams_k

BIT_GENERATORS = (
    np.random.PCG64,
    np.random.PCG64DXSM,
    np.random.MT19937,
    np.random.Philox,
    np.random.SFC64,
)


@pytest.mark.parametrize("bg", BIT_GENERATORS, ids=lambda b: b.__name__)
def test_compiled_normals_are_numpys(bg):
    ours, ref = np.random.Generator(bg(7)), np.random.Generator(bg(7))
    a = np.array(bitgen_addresses(ours), np.int64)
    # 20,000 draws reach the ziggurat's wedge and tail paths (0.7 % of draws)
    x = np.array([standard_normal_k(a) for _ in range(20_000)])
    np.testing.assert_array_equal(x, ref.standard_normal(20_000))
    # NumPy then the kernel again on the same stream: still in step
    np.testing.assert_array_equal(ours.standard_normal(7), ref.standard_normal(7))
    y = np.array([standard_normal_k(a) for _ in range(100)])
    np.testing.assert_array_equal(y, ref.standard_normal(100))
    assert pickle.dumps(ours.bit_generator.state) == pickle.dumps(
        ref.bit_generator.state
    )


def test_bitgen_addresses_rejects_a_non_generator():
    with pytest.raises(ValueError, match="numpy Generator"):
        bitgen_addresses(np.random.RandomState(0))


def test_refill_streams_k_is_a_numpy_refill():
    """Aircraft short of k rows get their unread rows moved to the front and their
    own stream's next draws after them; the others are untouched."""
    n, cap, k = 4, 16, 6
    seeds = np.random.SeedSequence(3).spawn(n)
    ours = [np.random.default_rng(s) for s in seeds]
    ref = [np.random.default_rng(s) for s in seeds]
    noise = np.stack([g.standard_normal((cap, NOISE_PER_STEP)) for g in ours])
    want = np.stack([g.standard_normal((cap, NOISE_PER_STEP)) for g in ref])
    pos = np.array([cap, 12, 10, 3])  # short of k: aircraft 0 and 1 only
    addr = np.array([bitgen_addresses(g) for g in ours], np.int64)
    refill_streams_k(addr, noise, pos, k, 0, n)
    for i, p0 in enumerate((cap, 12)):
        want[i, : cap - p0] = want[i, p0:].copy()
        want[i, cap - p0 :] = ref[i].standard_normal((p0, NOISE_PER_STEP))
    np.testing.assert_array_equal(noise, want)
    np.testing.assert_array_equal(pos, [0, 0, 10, 3])
    for g, h in zip(ours, ref):
        np.testing.assert_array_equal(g.standard_normal(3), h.standard_normal(3))
