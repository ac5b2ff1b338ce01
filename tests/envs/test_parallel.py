"""PettingZoo ParallelEnv / AEC conformance, bad input, seeding, pickling, render."""

import json
import pickle
import subprocess
import sys

import numpy as np
import pytest
from pettingzoo.test import api_test, parallel_api_test, parallel_seed_test, render_test

import uav_subsume_env as u
from uav_subsume_env.testing import (
    check_multistep_determinism,
    check_spaces_over_episode,
    rollout,
)

SMALL = dict(scenario="city", n_uavs=3, time_limit=2.0)


def small(**kw):
    return u.parallel_env(**{**SMALL, **kw})


@pytest.mark.parametrize("mode", ["residual", "guidance", "surfaces"])
def test_parallel_api(mode):
    parallel_api_test(small(action_mode=mode), num_cycles=8)


def test_parallel_seed():
    parallel_seed_test(lambda: small(time_limit=1.0))


def test_aec_api():
    api_test(u.env(**{**SMALL, "time_limit": 1.0}), num_cycles=6)


def test_render():
    render_test(
        lambda render_mode=None: u.env(
            **{**SMALL, "time_limit": 1.0}, render_mode=render_mode
        )
    )


def test_rgb_array_image():
    e = u.parallel_env("paper", render_mode="rgb_array", time_limit=1.0)
    e.reset(seed=0)
    e.step({a: np.zeros(3) for a in e.agents})
    img = e.render()
    assert img.dtype == np.uint8 and img.ndim == 3 and img.shape[2] == 3
    assert img.std() > 10  # not blank
    e.close()


def test_spaces_cached_and_contain():
    e = small()
    assert e.observation_space("uav_1") is e.observation_space("uav_1")
    assert e.action_space("uav_1") is e.action_space("uav_1")
    assert e.observation_space("uav_0").dtype == np.float32
    check_spaces_over_episode(small, steps=5)
    assert set(e.metadata) >= {
        "name",
        "render_modes",
        "render_fps",
        "is_parallelizable",
    }


def test_layout_slices():
    e = small()
    obs, _ = e.reset(seed=0)
    L = e.layout
    assert L.size == e.observation_space("uav_0").shape[0]
    o = obs["uav_0"]
    att = L.get(o, "attitude").reshape(2, 3)
    np.testing.assert_allclose(np.linalg.norm(att, axis=1), 1.0, rtol=1e-6)
    np.testing.assert_allclose(L.get(o, "position"), e.sim.x[0, :3], rtol=1e-6)
    assert np.all(np.abs(o[np.isfinite(o)]) < 1e4)
    assert "attitude" in e.layout.table()


def test_zero_residual_is_baseline():
    a = small()
    a.reset(seed=2)
    from uav_subsume_env.envs.core import Simulator

    ref = Simulator(a.world, 1, 3, a.sim_config)
    sc, eng = a.scenario, a.engine
    wps, radii = eng.waypoints, eng.switch_radii
    # city has start jitter: compare against the env's own start
    ref.reset(
        a.sim.x.reshape(1, 3, 13),
        wps.reshape(1, 3, -1, 3),
        [np.random.SeedSequence(2).spawn(2)[0]],
        R_sw=np.broadcast_to(radii, (1, 3, len(radii))),
    )
    for _ in range(3):
        a.step({ag: np.zeros(3) for ag in a.agents})
    ref.run(3 * sc.substeps)
    np.testing.assert_array_equal(a.sim.x, ref.x)


def test_bad_inputs():
    e = small()
    e.reset(seed=0)
    good = {a: np.zeros(3) for a in e.agents}
    with pytest.raises(ValueError, match="uav_1.*shape"):
        e.step({**good, "uav_1": np.zeros(4)})
    with pytest.raises(ValueError, match="non-finite.*uav_2|uav_2.*non-finite"):
        e.step({**good, "uav_2": np.array([0.0, np.nan, 0.0])})
    with pytest.raises(ValueError, match="uav_9"):
        e.step({**good, "uav_9": np.zeros(3)})
    with pytest.raises(ValueError, match="missing.*uav_0"):
        e.step({k: v for k, v in good.items() if k != "uav_0"})
    with pytest.raises(ValueError, match="unknown agent"):
        e.observation_space("pilot")
    _, _, _, _, info = e.step({**good, "uav_0": np.array([5.0, 0.0, -3.0])})
    assert info["uav_0"]["clipped"] == 2 and info["uav_1"]["clipped"] == 0
    with pytest.raises(ValueError, match="allowed"):
        u.parallel_env("paper", render_mode="ascii")


def test_episode_end_and_infos():
    e = small(time_limit=0.5)
    obs, _ = e.reset(seed=0)
    steps = 0
    while e.agents:
        obs, r, te, tr, info = e.step({a: np.zeros(3) for a in e.agents})
        steps += 1
    assert steps == 5 and all(tr.values()) and e.agents == []
    i = info["uav_0"]
    assert set(i["activity"]) == set(e.layers)
    assert set(i["events"]) >= {"crashed", "arrived"}
    assert set(i["reward_terms"]) == set(u.envs.REWARD_TERMS)


def test_state_space():
    e = small()
    e.reset(seed=0)
    assert e.state_space.contains(e.state())


def test_pickle_roundtrip_continues_identically():
    e = small()
    e.reset(seed=4)
    e.step({a: np.zeros(3) for a in e.agents})
    e2 = pickle.loads(pickle.dumps(e))
    act = {a: np.full(3, 0.3) for a in e.agents}
    o1 = e.step(act)[0]
    o2 = e2.step(act)[0]
    for a in o1:
        np.testing.assert_array_equal(o1[a], o2[a])


def test_multistep_determinism():
    r = check_multistep_determinism(lambda: small(), steps=8, seed=5)
    r_other = rollout(lambda: small(), 8, seed=6)
    assert not np.array_equal(r["state"][-1], r_other["state"][-1])


_CHILD = """
import json, numpy as np, uav_subsume_env as u
from uav_subsume_env.testing import rollout
mk = lambda: u.parallel_env(scenario="city", n_uavs=3, time_limit=2.0)
r = rollout(mk, 8, seed=5)
print(json.dumps([s.astype(float).tolist() for s in r["state"]]))
"""


def test_determinism_across_processes():
    r = rollout(lambda: small(), 8, seed=5)
    out = subprocess.run(
        [sys.executable, "-c", _CHILD], capture_output=True, text=True, check=True
    )
    child = np.array(json.loads(out.stdout.strip().splitlines()[-1]))
    np.testing.assert_array_equal(np.array(r["state"], dtype=np.float64), child)


def test_import_is_light():
    code = (
        "import sys, uav_subsume_env; "
        "print([m for m in ('torch', 'stable_baselines3', 'matplotlib') "
        "if m in sys.modules])"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert out.stdout.strip() == "[]"


def test_shim_module():
    from uav_subsume_env import uav_subsume_v0

    assert uav_subsume_v0.parallel_env is u.parallel_env
