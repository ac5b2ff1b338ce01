"""The baseline policy: zeros in residual mode, exact baseline in surfaces mode."""

import numpy as np
import pytest

import uav_subsume_env as u
from uav_subsume_env.agents import SubsumptionPolicy

# Close to the first building column so collision avoidance acts within the test.
STARTS = [[-450.0 + 150.0 * i, 700.0, -100.0] for i in range(7)]


def _run(mode, steps, **kw):
    e = u.parallel_env("paper", action_mode=mode, starts=STARTS, **kw)
    pol = SubsumptionPolicy.for_env(e)
    obs, _ = e.reset(seed=3)
    xs, act = [], None
    for _ in range(steps):
        act = pol.act({a: obs[a] for a in e.agents})
        obs, *_ = e.step(act)
        xs.append(e.sim.x.copy())
    return np.array(xs), e, act


def test_residual_mode_zeros():
    _, _, act = _run("residual", 1)
    assert all(np.all(a == 0) for a in act.values())


def test_bad_observations_are_named():
    e = u.parallel_env("paper")
    pol = SubsumptionPolicy.for_env(e)
    obs, _ = e.reset(seed=0)
    with pytest.raises(ValueError, match="must be a dict"):
        pol.act(obs["uav_0"])
    with pytest.raises(ValueError, match=r"uav_1: observation has shape \(5,\)"):
        pol.act({**obs, "uav_1": np.zeros(5)})
    bad = obs["uav_2"].copy()
    bad[0] = np.nan
    with pytest.raises(ValueError, match="uav_2: observation has non-finite"):
        pol.act({**obs, "uav_2": bad})
    with pytest.raises(ValueError, match="unknown agent 'pilot'"):
        pol.act({"pilot": obs["uav_0"]})


def test_surfaces_mode_matches_baseline_bit_for_bit():
    kw = dict(obs_dtype="float64", agent_dt=0.01)
    a, ea, _ = _run("residual", 250, **kw)
    b, _, _ = _run("surfaces", 250, **kw)
    assert ea.sim.guidance_out.activity[:, ea.layers.index("collision")].any()
    np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("mode", ["guidance", "surfaces"])
def test_float32_modes_fly_close_to_baseline(mode):
    a, _, _ = _run("residual", 20)
    b, e, act = _run(mode, 20, **({"agent_dt": 0.01} if mode == "surfaces" else {}))
    if mode == "surfaces":
        a, _, _ = _run("residual", 20, agent_dt=0.01)
    assert all(e.action_space(k).contains(v.astype(np.float32)) for k, v in act.items())
    err = np.abs(a[-1, :, 0:3] - b[-1, :, 0:3]).max()
    assert err < 10.0, err


def test_paper_episode_no_collision():
    e = u.parallel_env("paper")
    pol = SubsumptionPolicy.for_env(e)
    obs, _ = e.reset(seed=1)
    crashed = set()
    while e.agents:
        obs, r, te, tr, info = e.step(pol.act({a: obs[a] for a in e.agents}))
        crashed |= {a for a, i in info.items() if i["events"]["crashed"]}
    assert not crashed
    assert e.sim.arrived.all()
