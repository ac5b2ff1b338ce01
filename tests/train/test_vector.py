"""The shared-policy vector env: SB3 VecEnv contract, black death, seeding, and
equality with the PettingZoo env (and with SuperSuit's conversion where it works)."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

import uav_subsume_env  # noqa: E402
from uav_subsume_env.envs.vector import UavSubsumeVecEnv  # noqa: E402

ABOVE = ("waypoint", "collision", "ground", "residual", "wind")
# 3 UAVs per env; the residual above the safety layers so that a nose-down action
# really crashes some UAVs (black death), then the time limit truncates the rest.
# buildings are turned around, not climbed over (a climb below the residual would
# slow uav_0's dive into the ground, which these tests need early)
OV = {
    "n_uavs": 3,
    "layers": ABOVE,
    "time_limit": 6.5,
    "guidance_overrides": {"building_climb": False},
}
SEED, M, U, STEPS = 11, 2, 3, 75


def _actions(t: int, N: int) -> np.ndarray:
    """Slots 0 and 3 (uav_0 of each env) dive; the others fly small random residuals."""
    rng = np.random.default_rng(1000 + t)
    a = rng.uniform(-0.2, 0.2, size=(N, 3)).astype(np.float32)
    a[0::3] = [0.0, -1.0, 0.0]
    return a


@pytest.fixture(scope="module")
def vec_run():
    venv = UavSubsumeVecEnv("city", n_envs=M, seed=SEED, **OV)
    rec = {"obs0": venv.reset(), "obs": [], "rew": [], "done": [], "info": []}
    for t in range(STEPS):
        o, r, d, i = venv.step(_actions(t, venv.num_envs))
        rec["obs"].append(o)
        rec["rew"].append(r)
        rec["done"].append(d)
        rec["info"].append(i)
    rec["venv"] = venv
    return rec


def test_spaces_shapes_dtypes(vec_run):
    venv = vec_run["venv"]
    assert venv.num_envs == M * U
    pz = uav_subsume_env.parallel_env("city", **OV)
    assert venv.observation_space == pz.observation_space("uav_0")
    assert venv.action_space == pz.action_space("uav_0")
    assert vec_run["obs0"].shape == (M * U, venv.observation_space.shape[0])
    assert vec_run["obs0"].dtype == np.float32
    for o, r, d, i in zip(
        vec_run["obs"], vec_run["rew"], vec_run["done"], vec_run["info"]
    ):
        assert o.shape == vec_run["obs0"].shape and o.dtype == np.float32
        assert r.shape == (M * U,) and r.dtype == np.float32
        assert d.shape == (M * U,) and d.dtype == np.bool_
        assert isinstance(i, list) and len(i) == M * U
        assert all(isinstance(x, dict) for x in i)
        assert np.all(np.isfinite(o)) and np.all(np.isfinite(r))


def test_matches_parallel_env_slot_for_slot(vec_run):
    """Env e of the batch == parallel_env reset(seed=SEED + e), same actions, through
    crashes (terminal_observation), truncation and into the next episode."""
    for e in range(M):
        pz = uav_subsume_env.parallel_env("city", **OV)
        obs, _ = pz.reset(seed=SEED + e)
        sl = slice(e * U, (e + 1) * U)
        O0 = np.stack([obs[a] for a in pz.possible_agents])
        np.testing.assert_array_equal(O0, vec_run["obs0"][sl])
        resets = 0
        for t in range(STEPS):
            a = _actions(t, M * U)[sl]
            acts = {ag: a[i] for i, ag in enumerate(pz.possible_agents)}
            acts = {k: v for k, v in acts.items() if k in pz.agents}
            po, pr, pt, ptr, _ = pz.step(acts)
            o, r, d = (vec_run[k][t][sl] for k in ("obs", "rew", "done"))
            info = vec_run["info"][t][sl]
            for i, ag in enumerate(pz.possible_agents):
                if ag not in po:  # finished earlier: black death
                    if not d[i]:
                        assert np.all(o[i] == 0) and r[i] == 0
                    continue
                assert r[i] == np.float32(pr[ag]), (t, ag)
                finished = pt[ag] or ptr[ag]
                assert bool(d[i]) == finished, (t, ag)
                if finished:
                    np.testing.assert_array_equal(
                        info[i]["terminal_observation"], po[ag]
                    )
                    assert info[i]["TimeLimit.truncated"] == (ptr[ag] and not pt[ag])
                else:
                    np.testing.assert_array_equal(o[i], po[ag])
            if not pz.agents:  # the vector env auto-reset this env on this step
                obs, _ = pz.reset()
                resets += 1
                np.testing.assert_array_equal(
                    np.stack([obs[x] for x in pz.possible_agents]), o
                )
        assert resets == 1


def test_black_death_and_episode_stats(vec_run):
    crashed_step = None
    for t, (o, r, d, info) in enumerate(
        zip(vec_run["obs"], vec_run["rew"], vec_run["done"], vec_run["info"])
    ):
        if d[0] and "episode" in info[0] and crashed_step is None:
            crashed_step = t
            assert info[0]["crashed"] and info[0]["collision"] == "ground"
            assert info[0]["is_success"] is False
            assert info[0]["TimeLimit.truncated"] is False
            assert info[0]["episode"]["l"] == t + 1
            assert np.any(info[0]["terminal_observation"] != 0)
            assert np.all(o[0] == 0)  # the padding "episode" starts with zeros
        elif crashed_step is not None and not d[0]:
            assert np.all(o[0] == 0) and r[0] == 0.0 and info[0] == {}
        elif crashed_step is not None and d[0]:  # its env resets: padding closed
            assert info[0]["black_death"] is True and "episode" not in info[0]
            assert "is_success" not in info[0]
            assert np.all(info[0]["terminal_observation"] == 0)
            assert np.any(o[0] != 0)  # next episode's first observation
            # the others of the env are truncated at the time limit on that step
            assert d[1] and info[1]["TimeLimit.truncated"] is True
            assert info[1]["episode"]["l"] == t + 1
            break
    else:
        pytest.fail("uav_0 never crashed / its env never reset")
    assert crashed_step is not None and crashed_step < 60


def test_seeding_determinism_and_batch_independence(vec_run):
    """Same seed again with M = 3: envs 0 and 1 are bit-identical to the M = 2 run."""
    venv = UavSubsumeVecEnv("city", n_envs=3, **OV)
    assert venv.seed(SEED) == [SEED + e for e in range(3) for _ in range(U)]
    o = venv.reset()
    np.testing.assert_array_equal(o[: M * U], vec_run["obs0"])
    for t in range(12):
        a = np.zeros((3 * U, 3), np.float32)
        a[: M * U] = _actions(t, M * U)
        o, r, d, _ = venv.step(a)
        np.testing.assert_array_equal(o[: M * U], vec_run["obs"][t])
        np.testing.assert_array_equal(r[: M * U], vec_run["rew"][t])
    # a different seed gives different turbulence
    venv.seed(SEED + 100)
    o2 = venv.reset()
    o3 = None
    for _ in range(3):
        o3, *_ = venv.step(np.zeros((3 * U, 3), np.float32))
    assert not np.array_equal(o3[: M * U], vec_run["obs"][2])
    assert o2.shape == o.shape


def test_reset_returns_obs_only_and_api():
    venv = UavSubsumeVecEnv("trap", n_envs=2, seed=0, time_limit=0.3)
    out = venv.reset()
    assert isinstance(out, np.ndarray)
    assert venv.get_attr("n_uavs") == [1, 1]
    assert venv.env_is_wrapped(object) == [False, False]
    assert venv.env_method("seed", 3) == [[3, 4], [3, 4]]
    for _ in range(3):
        o, r, d, i = venv.step(np.zeros((2, 3), np.float32))
    assert d.all()  # 3 steps of 0.1 s = time limit: truncated, auto-reset
    assert all(x["TimeLimit.truncated"] for x in i)
    assert o.shape == out.shape  # the next episode's first observations
    with pytest.raises(ValueError, match="shape"):
        venv.step(np.zeros((2, 4), np.float32))
    bad = np.zeros((2, 3), np.float32)
    bad[1, 0] = np.nan
    with pytest.raises(ValueError, match="slot 1"):
        venv.step(bad)
    with pytest.raises(ValueError, match="residual"):
        UavSubsumeVecEnv("trap", action_mode="surfaces")


def test_sb3_wrappers_and_algorithm_accept_it():
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecNormalize

    venv = VecNormalize(UavSubsumeVecEnv("trap", n_envs=2, seed=0, time_limit=1.0))
    model = PPO("MlpPolicy", venv, n_steps=8, batch_size=16, n_epochs=1, seed=0)
    model.learn(16)
    assert model.num_timesteps == 16


def test_matches_supersuit_conversion():
    """SuperSuit's pettingzoo_env_to_vec_env_v1 + concat_vec_envs_v1 (SB3 base),
    where it works with PettingZoo 1.27 / SB3 2.x: episodes without crashes (its
    black_death_v3 wrapper steps a finished env after truncation, and its
    ConcatVecEnv has no seed(), so we seed through reset(seed=...))."""
    ss = pytest.importorskip("supersuit")
    ov = {"n_uavs": 3, "time_limit": 0.8}
    pz = uav_subsume_env.parallel_env("city", **ov)
    v = ss.concat_vec_envs_v1(
        ss.pettingzoo_env_to_vec_env_v1(pz),
        2,
        num_cpus=0,
        base_class="stable_baselines3",
    )
    o_ss = v.venv.reset(seed=7)
    o_ss = o_ss[0] if isinstance(o_ss, tuple) else o_ss
    mine = UavSubsumeVecEnv("city", 2, seed=7, **ov)
    np.testing.assert_array_equal(o_ss, mine.reset())
    rng = np.random.default_rng(0)
    for _ in range(10):  # 8 steps to the time limit, then 2 into the next episode
        a = rng.uniform(-1, 1, (6, 3)).astype(np.float32)
        o1, r1, d1, i1 = v.step(a)
        o2, r2, d2, i2 = mine.step(a)
        np.testing.assert_array_equal(o1, o2)
        np.testing.assert_array_equal(r1, r2)
        np.testing.assert_array_equal(d1, d2)
        for x, y in zip(i1, i2):
            if "terminal_observation" in x:
                np.testing.assert_array_equal(
                    x["terminal_observation"], y["terminal_observation"]
                )


_HASH_SCRIPT = """
import hashlib, numpy as np
from uav_subsume_env.envs.vector import UavSubsumeVecEnv
v = UavSubsumeVecEnv("city", n_envs=2, seed=5, n_uavs=3, time_limit=1.0)
h = hashlib.sha256(v.reset().tobytes())
rng = np.random.default_rng(0)
for _ in range(12):
    o, r, d, i = v.step(rng.uniform(-1, 1, (6, 3)).astype(np.float32))
    h.update(o.tobytes()); h.update(r.tobytes()); h.update(d.tobytes())
print(h.hexdigest())
"""


@pytest.mark.slow
def test_determinism_across_processes():
    import subprocess
    import sys

    out = [
        subprocess.run(
            [sys.executable, "-c", _HASH_SCRIPT],
            capture_output=True,
            text=True,
            check=True,
        ).stdout.strip()
        for _ in range(2)
    ]
    assert out[0] == out[1] and len(out[0]) == 64


def test_respawn_restarts_the_uav_alone():
    venv = UavSubsumeVecEnv("city", n_envs=M, seed=SEED, respawn=True, **OV)
    o = venv.reset()
    for t in range(STEPS):
        o, r, d, info = venv.step(_actions(t, venv.num_envs))
        if d[0] and "episode" in info[0]:
            assert info[0]["crashed"] and not d[1]  # the others fly on
            assert np.any(o[0] != 0)  # already flying again from a start
            assert venv.sim.alive[0]
            break
    else:
        pytest.fail("uav_0 never crashed")
