"""Scripted residual policies: adversarial geometry, seeding, registry."""

from __future__ import annotations

import numpy as np
import pytest

import uav_subsume_env
from uav_subsume_env.evaluation import load_policy, policy_names
from uav_subsume_env.evaluation.learned import (
    AdversarialResidualPolicy,
    RandomResidualPolicy,
    adversarial_axis,
)


def test_registered():
    names = policy_names()
    for n in ("sb3", "random_residual", "adversarial"):
        assert n in names


def test_adversarial_ground_is_nose_down_in_level_flight():
    env = uav_subsume_env.parallel_env("trap")
    obs, _ = env.reset(seed=0)
    O = obs["uav_0"][None]
    axis = adversarial_axis(env.layout, O, "ground")
    # level flight: body y is horizontal, z down; pitching down is -y
    np.testing.assert_allclose(axis[0], [0.0, -1.0, 0.0], atol=0.05)
    pol = load_policy("adversarial:obstacle", env)
    assert isinstance(pol, AdversarialResidualPolicy)
    a = pol.act(obs)["uav_0"]  # nothing in view yet: the baseline (zero)
    assert a.shape == (3,) and np.all(a == 0)
    # a candidate due north while flying east: yaw left, about -z_b, at full angle
    lay = env.layout
    O2 = O.copy()
    rel = O2[0, lay.slices["obstacle_rel"]].reshape(-1, 6)
    flags = O2[0, lay.slices["obstacle_flags"]].reshape(-1, 3)
    rel[0, 0:3] = [100.0 * 2.0**-8, 0.0, 0.0]
    flags[0, 0] = 1.0
    O2[0, lay.slices["obstacle_rel"]] = rel.ravel()
    O2[0, lay.slices["obstacle_flags"]] = flags.ravel()
    a2 = pol.act_array(O2)[0]
    np.testing.assert_allclose(a2, [0.0, 0.0, -1.0], atol=0.05)
    assert np.linalg.norm(a2) == pytest.approx(1.0, abs=1e-6)
    with pytest.raises(ValueError, match="target"):
        load_policy("adversarial:sky", env)


def test_random_residual_seeded():
    env = uav_subsume_env.parallel_env("trap")
    obs, _ = env.reset(seed=0)
    p = load_policy("random_residual", env)
    assert isinstance(p, RandomResidualPolicy)
    p.reset(seed=3)
    a = p.act(obs)["uav_0"]
    p.reset(seed=3)
    np.testing.assert_array_equal(a, p.act(obs)["uav_0"])
    assert np.all(np.abs(a) <= 1)
    with pytest.raises(ValueError, match="model path"):
        load_policy("sb3", env)
