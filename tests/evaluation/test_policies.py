"""Policy loading: built-ins, registry, errors."""

from __future__ import annotations

import numpy as np
import pytest

from uav_subsume_env.evaluation import (
    Policy,
    ZeroPolicy,
    load_policy,
    policy_names,
    register_policy,
)


class _FakeSpace:
    shape = (3,)
    dtype = np.float32
    low = -np.ones(3, np.float32)
    high = np.ones(3, np.float32)


class _FakeEnv:
    possible_agents = ["uav_0", "uav_1"]

    def action_space(self, agent):
        return _FakeSpace()


def test_zero_policy():
    pol = load_policy("zero", _FakeEnv())
    assert isinstance(pol, ZeroPolicy) and isinstance(pol, Policy)
    act = pol.act({"uav_1": np.zeros(5)})
    assert list(act) == ["uav_1"] and act["uav_1"].shape == (3,)
    assert not act["uav_1"].any()


def test_unknown_and_bad_specs():
    with pytest.raises(ValueError, match="unknown policy 'nope'.*baseline"):
        load_policy("nope", _FakeEnv())
    with pytest.raises(ValueError, match="takes no argument"):
        load_policy("zero:x", _FakeEnv())
    with pytest.raises(ValueError, match="already registered"):
        register_policy("zero", lambda arg, env: ZeroPolicy(env))


def test_register_with_argument():
    seen = {}

    def loader(arg, env):
        seen["arg"] = arg
        return ZeroPolicy(env)

    register_policy("test_reg", loader, "a test loader", overwrite=True)
    assert "test_reg" in policy_names()
    load_policy("test_reg:some/model.zip", _FakeEnv())
    assert seen["arg"] == "some/model.zip"


def test_learned_policy_warns_when_flown_with_other_layers():
    from types import SimpleNamespace

    import pytest

    from uav_subsume_env.evaluation.learned import warn_other_layers

    env = SimpleNamespace(layers=("waypoint", "residual", "collision"))
    with pytest.warns(
        UserWarning, match=r"rllib policy m\.zip was trained with layers"
    ):
        warn_other_layers("rllib", "m.zip", ["waypoint", "collision", "residual"], env)
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the same layers, or none known: silent
        warn_other_layers("sb3", "m.zip", list(env.layers), env)
        warn_other_layers("sb3", "m.zip", None, env)
