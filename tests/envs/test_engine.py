"""The episode engine: E envs in one call equal E PettingZoo envs bit for bit (all
three action modes), masked resets and per-UAV respawns leave the other envs alone,
and bad input gets a clear error."""

from __future__ import annotations

import numpy as np
import pytest

from uav_subsume_env.envs import actions as act
from uav_subsume_env.envs.engine import Engine, StepResult
from uav_subsume_env.envs.parallel import parallel_env

OV = {"n_uavs": 3, "time_limit": 3.0, "start_jitter": (20.0, 5.0, 0.1)}
SEEDS = [4, 9, 2]


def _actions(mode: str, t: int, n: int) -> np.ndarray:
    rng = np.random.default_rng(100 + t)
    if mode == "residual":
        return rng.uniform(-1.2, 1.2, (n, 3))  # some clipped
    if mode == "guidance":
        return rng.uniform(-0.3, 0.3, (n, 7))
    a = rng.uniform(-0.2, 0.2, (n, 4))
    a[:, 3] = 0.6
    return a


@pytest.mark.parametrize("mode", ["residual", "guidance", "surfaces"])
def test_engine_equals_parallel_envs_bitwise(mode):
    E, U = len(SEEDS), OV["n_uavs"]
    eng = Engine("city", E, action_mode=mode, **OV)
    O = eng.reset(SEEDS)
    envs = [parallel_env("city", action_mode=mode, **OV) for _ in SEEDS]
    for e, (env, s) in enumerate(zip(envs, SEEDS)):
        obs, _ = env.reset(seed=s)
        for u, a in enumerate(env.possible_agents):
            assert np.array_equal(obs[a], O[e * U + u])
    for t in range(eng.max_cycles):
        A = _actions(mode, t, eng.n)
        r = eng.step(A)
        assert isinstance(r, StepResult)
        for e, env in enumerate(envs):
            if not env.agents:
                continue
            live = list(env.agents)
            obs, rew, term, trunc, info = env.step(
                {a: A[e * U + env.possible_agents.index(a)] for a in live}
            )
            for a in live:
                k = e * U + env.possible_agents.index(a)
                assert np.array_equal(obs[a], r.observations[k])
                assert rew[a] == r.rewards[k]
                assert term[a] == r.terminated[k] and trunc[a] == r.truncated[k]
                assert info[a]["clipped"] == r.clipped[k]
                assert info[a]["events"]["crashed"] == r.events.crashed[k]
                assert list(info[a]["activity"].values()) == r.activity[k].tolist()
        if not any(env.agents for env in envs):
            break
    assert np.array_equal(eng.sim.x, np.concatenate([env.sim.x for env in envs]))
    assert eng.env_done().all()


def test_masked_reset_and_respawn_leave_the_others_alone():
    E, U = 3, OV["n_uavs"]
    a, b = Engine("city", E, **OV), Engine("city", E, **OV)
    a.reset(SEEDS)
    b.reset(SEEDS)
    z = np.zeros((a.n, a.action_dim))
    for _ in range(5):
        a.step(z)
        b.step(z)
    mask = np.array([False, True, False])
    a.reset([None, 7, None], env_mask=mask)
    assert a.steps.tolist() == [5, 0, 5]
    for _ in range(3):
        a.step(z)
        b.step(z)
    keep = np.repeat(~mask, U)
    assert np.array_equal(a.sim.x[keep], b.sim.x[keep])
    # env 1 now flies seed 7's episode from its start
    c = Engine("city", 1, **OV)
    c.reset([7])
    for _ in range(3):
        c.step(np.zeros((U, 1 * c.action_dim)))
    assert np.array_equal(a.sim.x[U : 2 * U], c.sim.x)
    # respawn uav 2 of env 0: only that aircraft changes
    before = np.array(b.sim.x)
    um = np.zeros((E, U), bool)
    um[0, 2] = True
    b.respawn(um)
    changed = np.any(b.sim.x != before, axis=1)
    assert changed.tolist() == um.reshape(-1).tolist()
    assert b.sim.t[0] > 0.0  # the env's clock runs on


def test_bad_input_is_named():
    eng = Engine("paper", 2)
    with pytest.raises(RuntimeError, match="before reset"):
        eng.step(np.zeros((eng.n, eng.action_dim)))
    with pytest.raises(ValueError, match="first reset"):
        eng.reset(env_mask=np.array([True, False]))
    with pytest.raises(ValueError, match="2 entries"):
        eng.reset([1, 2, 3])
    with pytest.raises(ValueError, match="seed must be"):
        eng.reset([1, -4])
    eng.reset(0)
    with pytest.raises(ValueError, match="env_mask"):
        eng.reset(env_mask=np.ones(3, bool))
    with pytest.raises(ValueError, match=r"shape \(3,\).*expected \(14, 3\)"):
        eng.step(np.zeros(3))
    bad = np.zeros((eng.n, eng.action_dim))
    bad[8, 1] = np.nan
    with pytest.raises(ValueError, match=r"slot 8 \(env 1, uav_1\)"):
        eng.step(bad)
    with pytest.raises(ValueError, match="uav_mask"):
        eng.respawn(np.ones(5, bool))
    with pytest.raises(ValueError, match="n_envs"):
        Engine("paper", 0)
    with pytest.raises(ValueError, match="max_cycles"):
        eng.max_cycles = 0


def test_action_bounds_and_decode():
    lo, hi = act.action_bounds("residual", 2, True, 0.5)
    assert lo.tolist() == [-1.0] * 7 and hi.tolist() == [1.0] * 7
    lo, hi = act.action_bounds("surfaces", 1, False, 0.5)
    assert lo.tolist() == [-0.5, -0.5, -0.5, 0.0] and hi.tolist() == [0.5] * 3 + [1.0]
    with pytest.raises(ValueError, match="action_mode"):
        act.action_bounds("joystick", 1, False, 0.5)
    eng = Engine("paper", 1)
    A = np.full((7, 3), 0.5)
    cmd = act.decode(eng.scenario, A, eng.sim.q_nw, 1, 0.5, None)
    np.testing.assert_array_equal(
        cmd.run_kwargs["residuals"],
        np.full((7, 1, 3), 0.5 * eng.scenario.residual_max_angle),
    )
    np.testing.assert_array_equal(cmd.effort, np.full(7, 0.75))


def test_scenario_airframe_is_flown():
    env = parallel_env("paper", airframe="aerosonde_mavsim")
    assert env.sim_config.airframe.name == "aerosonde_mavsim"
    assert env.sim.autopilot.params.af.mass == env.sim_config.airframe.mass
    with pytest.raises(ValueError, match="Scenario.airframe 'glider' is unknown"):
        parallel_env("paper", airframe="glider")


def _neighbours_reference(p, v, alive, E, M):
    """Independent numpy statement of the neighbour slots (argsort, stable)."""
    from uav_subsume_env.envs.observation import S_REL, S_VEL

    n = p.shape[0]
    U = n // E
    rel, mask = np.zeros((n, M, 6)), np.zeros((n, M), bool)
    m = min(M, U - 1)
    for i in range(n):
        e0 = (i // U) * U
        js = [j for j in range(e0, e0 + U) if j != i and alive[j]]
        d2 = [float(np.sum((p[j] - p[i]) ** 2)) for j in js]
        for k, t in enumerate(np.argsort(d2, kind="stable")[:m]):
            j = js[t]
            rel[i, k] = np.concatenate([(p[j] - p[i]) * S_REL, (v[j] - v[i]) * S_VEL])
            mask[i, k] = True
    return rel, mask


@pytest.mark.parametrize("E,U,M", [(3, 7, 4), (2, 3, 4), (1, 1, 4), (4, 5, 2)])
def test_neighbours_match_a_sorted_reference(E, U, M):
    from uav_subsume_env.envs.observation import neighbours

    rng = np.random.default_rng(E * 100 + U)
    n = E * U
    p = rng.integers(-3, 4, (n, 3)).astype(float) * 10.0  # many equal distances
    v = rng.normal(size=(n, 3))
    alive = rng.random(n) > 0.25
    rel, mask = neighbours(p, v, alive, E, M)
    ref_rel, ref_mask = _neighbours_reference(p, v, alive, E, M)
    assert np.array_equal(mask, ref_mask)
    assert np.array_equal(rel, ref_rel)


@pytest.mark.filterwarnings("ignore:scenario 'trap' is not flyable")
@pytest.mark.parametrize(
    ("scenario", "ov", "event"),
    [("city", OV, "truncated"), ("trap", {}, "crashed")],
)
def test_step_outcome_against_numpy(scenario, ov, event):
    """The compiled bookkeeping of a step against the same quantities computed here
    with numpy from the states before and after: clipping counts, progress term
    (distance to the waypoint current at the start, /100), reward = terms @ weights
    (0 for aircraft not flying), terminated = crashed or arrived, truncated at the
    limit, events masked; each case sees its ``event`` happen."""
    from uav_subsume_env.envs.observation import reward_weights

    eng = Engine(scenario, 2, **ov)
    eng.reset([3, 8])
    w = reward_weights(eng.scenario.rewards)
    rng = np.random.default_rng(0)
    steps, seen = 0, 0
    while eng.sim.alive.any() and steps < eng.max_cycles:
        A = rng.uniform(-1.5, 1.5, (eng.n, eng.action_dim))
        live = eng.sim.alive.copy()
        p0 = eng.sim.x[:, 0:3].copy()
        wp0 = eng.sim.p_wp_n
        r = eng.step(A)
        steps += 1
        assert np.array_equal(r.live, live)
        assert np.array_equal(r.clipped, np.where(live, (np.abs(A) > 1).sum(1), 0))
        d0 = np.linalg.norm(wp0 - p0, axis=1)
        d1 = np.linalg.norm(wp0 - eng.sim.x[:, 0:3], axis=1)
        np.testing.assert_allclose(r.reward_terms[:, 0], (d0 - d1) / 100, atol=1e-12)
        effort = (np.where(live[:, None], np.clip(A, -1, 1), 0.0) ** 2).sum(1)
        np.testing.assert_allclose(r.reward_terms[:, 5], effort)
        assert np.all(r.reward_terms[:, 6] == 1.0)
        np.testing.assert_allclose(
            r.rewards, np.where(live, r.reward_terms @ w, 0.0), rtol=1e-12, atol=1e-12
        )
        crashed, arrived = r.events.crashed, r.events.arrived
        assert np.array_equal(r.terminated, (crashed | arrived) & live)
        at_limit = np.repeat(eng.steps >= eng.max_cycles, eng.n_uavs)
        assert np.array_equal(r.truncated, live & ~r.terminated & at_limit)
        assert not (crashed & ~live).any() and not (arrived & ~live).any()
        assert np.array_equal(r.reward_terms[live, 3] == 1.0, crashed[live])
        assert np.array_equal(r.reward_terms[live, 2] == 1.0, arrived[live])
        seen += int((r.truncated if event == "truncated" else crashed).sum())
    assert steps > 5 and seen > 0, (steps, seen)


def test_non_finite_action_names_the_slot():
    eng = Engine("paper", 2)
    eng.reset([0, 1])
    A = np.zeros((eng.n, eng.action_dim))
    A[9, 1] = np.nan
    with pytest.raises(ValueError, match=r"slot 9 \(env 1, uav_2\)"):
        eng.step(A)
    with pytest.raises(ValueError, match=r"shape \(14, 2\), expected \(14, 3\)"):
        eng.step(np.zeros((eng.n, 2)))


def test_observation_builder_checks_the_layout_size():
    """A layout that does not match what the observation kernel writes (here: one
    more flight-plan row than the plan has) is an error, not a silently padded
    observation."""
    from uav_subsume_env.envs.observation import ObservationBuilder, make_layout

    eng = Engine("paper", 1)
    eng.reset([0])
    assert eng.observe().shape == (eng.n, eng.layout.size)
    W = eng.sim.guidance.kstate.waypoints_n.shape[1]
    wrong = make_layout(eng.sim.n_candidates, eng.scenario.n_neighbours, W + 1,
                        eng.layers)  # fmt: skip
    eng._observer = ObservationBuilder(
        wrong, eng.n, eng.n_uavs, eng.scenario.n_neighbours, eng.obs_dtype
    )
    with pytest.raises(RuntimeError, match="observations_k wrote"):
        eng.observe()
