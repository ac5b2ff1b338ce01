"""The harness: env and batched engines agree, serial and parallel runs agree."""

from __future__ import annotations

import json

import numpy as np
import pytest

from uav_subsume_env.evaluation import EvalSpec, evaluate, run_episodes

# a short episode: 1.5 s of the paper run with start jitter (15 agent steps)
SHORT = {"time_limit": 1.5, "start_jitter": (20.0, 5.0, 0.05)}
FIELDS = (
    "t", "p_n", "alive", "arrived", "collision_kind", "uav_distance",
    "wall_clearance", "agl", "activity", "delta", "Va",
)  # fmt: skip


def _dump(metrics) -> str:
    out = []
    for m in metrics:
        d = m.to_dict()
        d["meta"].pop("engine")
        out.append(d)
    return json.dumps(out, sort_keys=True)


def test_batched_engine_equals_the_pettingzoo_env():
    seeds = [3, 4]
    a = run_episodes(EvalSpec("paper", "baseline", SHORT, 5, "env"), seeds)
    b = run_episodes(EvalSpec("paper", "baseline", SHORT, 5, "batched"), seeds)
    for ra, rb in zip(a, b):
        assert ra.seed == rb.seed
        for k in FIELDS:
            np.testing.assert_array_equal(getattr(ra, k), getattr(rb, k), err_msg=k)
    # the two seeds differ (turbulence and jitter)
    assert not np.array_equal(a[0].p_n, a[1].p_n)


@pytest.mark.parametrize(
    "scenario, policy, overrides",
    [
        # 7 UAVs, a per-episode random stream (one policy instance per episode)
        ("paper", "random_residual", SHORT),
        # the residual above the safety layers flies into the ground: the episodes
        # end early, at different steps
        (
            "trap",
            "adversarial:ground",
            {
                "time_limit": 12.0,
                "start_jitter": (40.0, 5.0, 0.1),
                "layers": ("waypoint", "collision", "ground", "residual", "wind"),
            },
        ),
    ],
)
def test_batched_engine_with_a_learned_policy_equals_the_pettingzoo_env(
    scenario, policy, overrides
):
    seeds = [3, 4, 5]
    a = run_episodes(EvalSpec(scenario, policy, overrides, 5, "env"), seeds)
    b = run_episodes(EvalSpec(scenario, policy, overrides, 5, "batched"), seeds)
    assert [r.seed for r in b] == seeds
    for ra, rb in zip(a, b):
        for k in FIELDS:
            np.testing.assert_array_equal(getattr(ra, k), getattr(rb, k), err_msg=k)
    if scenario == "trap":
        assert all(r.collision_kind[-1].any() for r in a)
        assert len({float(r.t[-1]) for r in a}) > 1 and max(r.t[-1] for r in a) < 12


def test_batched_engine_refuses_other_modes():
    with pytest.raises(ValueError, match="engine 'batched'"):
        run_episodes(
            EvalSpec(
                "paper",
                "baseline",
                {"action_mode": "guidance", "time_limit": 0.2},
                10,
                "batched",
            ),
            [0],
        )


def test_serial_and_parallel_give_identical_results():
    kw = dict(scenario="paper", episodes=3, seed=5, overrides=SHORT, progress=False)
    serial = evaluate(workers=1, **kw)
    parallel = evaluate(workers=2, chunk_size=1, **kw)
    assert [m.seed for m in parallel.episodes] == [5, 6, 7]
    assert _dump(serial.episodes) == _dump(parallel.episodes)
    assert serial.summary == parallel.summary


def test_evaluate_rejects_bad_arguments():
    with pytest.raises(ValueError, match="episodes"):
        evaluate(episodes=0, progress=False)
    for bad in (0, -2, 1.5, True):
        with pytest.raises(ValueError, match="chunk_size must be None or an integer"):
            evaluate(episodes=1, chunk_size=bad, progress=False)
    with pytest.raises(ValueError, match="unknown scenario option"):
        evaluate(episodes=1, overrides={"nope": 1}, progress=False)
    with pytest.raises(ValueError, match="unknown policy"):
        evaluate(
            episodes=1, policy="nope", overrides=SHORT, engine="env", progress=False
        )
