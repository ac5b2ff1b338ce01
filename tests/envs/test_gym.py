"""Gymnasium ids: env_checker and SB3's check_env on every registered id."""

import subprocess
import sys
import warnings

import gymnasium as gym
import pytest
from gymnasium.utils.env_checker import check_env

import uav_subsume_env as u

FAST = {"time_limit": 1.0}


@pytest.mark.parametrize("env_id", sorted(u.GYM_IDS))
def test_gymnasium_check_env(env_id):
    env = gym.make(env_id, **FAST)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        check_env(env.unwrapped, skip_render_check=True)
    env.close()


@pytest.mark.parametrize("env_id", sorted(u.GYM_IDS))
def test_sb3_check_env(env_id):
    from stable_baselines3.common.env_checker import check_env as sb3_check

    env = gym.make(env_id, **FAST)
    sb3_check(env.unwrapped, warn=False)
    env.close()


def test_module_id_form_without_prior_import():
    code = (
        "import gymnasium as gym; "
        "e = gym.make('uav_subsume_env:uav_subsume_env/PaperSingle-v0', "
        "time_limit=0.5);"
        "o, _ = e.reset(seed=0); print(o.shape)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip().startswith("(")


def test_surfaces_single_id_others_fly_baseline():
    env = gym.make("uav_subsume_env/City-v0", action_mode="surfaces", n_uavs=2, **FAST)
    o, _ = env.reset(seed=0)
    o, r, te, tr, _ = env.step(env.action_space.sample())
    assert env.observation_space.contains(o)


def test_single_env_is_given_the_policy_of_the_others():
    """The env layer imports no policy: the caller passes ``others`` (the ids pass
    the baseline), needed outside the residual mode."""
    from uav_subsume_env.agents import SubsumptionPolicy
    from uav_subsume_env.envs.single import UavSubsumeSingleEnv

    assert gym.spec("uav_subsume_env/City-v0").kwargs["others"] == (
        SubsumptionPolicy.for_env
    )
    with pytest.raises(ValueError, match="others="):
        UavSubsumeSingleEnv("city", action_mode="surfaces", n_uavs=2, **FAST)
    built = []

    def others(par):
        built.append(par)
        return SubsumptionPolicy.for_env(par)

    env = UavSubsumeSingleEnv(
        "city", action_mode="surfaces", n_uavs=2, others=others, **FAST
    )
    env.reset(seed=0)
    o, *_ = env.step(env.action_space.sample())
    env.step(env.action_space.sample())
    assert built == [env.par]
    assert env.observation_space.contains(o)
    UavSubsumeSingleEnv("paper", learner=3, **FAST).close()  # residual: zeros
