"""Reusable checks for envs built on this package (like ``pettingzoo.test``).

* :func:`rollout` - fixed-seed episode with an action function, recording everything;
* :func:`check_multistep_determinism` - same seed, same actions -> identical
  trajectories bit for bit over N steps (PettingZoo 1.27's ``parallel_seed_test`` stops
  after one step);
* :func:`check_spaces_over_episode` - every observation and action in its Box.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

__all__ = ["rollout", "check_multistep_determinism", "check_spaces_over_episode"]


def _seeded_actions(env: Any, seed: int) -> Callable[[dict], dict]:
    rng = np.random.default_rng(seed)

    def act(obs: dict) -> dict:
        out = {}
        for a in sorted(obs):
            sp = env.action_space(a)
            out[a] = rng.uniform(sp.low, sp.high).astype(sp.dtype)
        return out

    return act


def rollout(
    env_fn: Callable[[], Any],
    steps: int,
    seed: int = 0,
    policy: Callable[[dict], dict] | None = None,
    action_seed: int = 1,
) -> dict[str, Any]:
    """Run up to ``steps`` agent steps of a fresh env from ``env_fn()``.

    Args:
        env_fn: builds a ParallelEnv.
        steps: agent steps.
        seed: reset seed.
        policy: ``obs -> actions``; default uniform random actions from a generator
            seeded with ``action_seed``.

    Returns:
        ``{"obs": [...], "rewards": [...], "terminations": [...], "truncations":
        [...], "state": [...]}``, lists of per-step dicts / arrays.
    """
    env = env_fn()
    act = policy or _seeded_actions(env, action_seed)
    obs, _ = env.reset(seed=seed)
    rec = {
        "obs": [obs],
        "rewards": [],
        "terminations": [],
        "truncations": [],
        "state": [],
    }
    for _ in range(steps):
        if not env.agents:
            break
        obs, rew, term, trunc, _ = env.step(act(obs))
        rec["obs"].append(obs)
        rec["rewards"].append(rew)
        rec["terminations"].append(term)
        rec["truncations"].append(trunc)
        rec["state"].append(env.state())
    env.close()
    return rec


def _equal(a: Any, b: Any) -> bool:
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(_equal(a[k], b[k]) for k in a)
    if isinstance(a, list):
        return len(a) == len(b) and all(_equal(x, y) for x, y in zip(a, b))
    return np.array_equal(np.asarray(a), np.asarray(b))


def check_multistep_determinism(
    env_fn: Callable[[], Any], steps: int = 20, seed: int = 0
) -> dict[str, Any]:
    """Two rollouts with one seed and one action stream must be equal bit for bit.

    Returns:
        The first rollout (e.g. to compare with one from another process).

    Raises:
        AssertionError: naming the first differing step.
    """
    r1 = rollout(env_fn, steps, seed)
    r2 = rollout(env_fn, steps, seed)
    for key in r1:
        for k, (a, b) in enumerate(zip(r1[key], r2[key])):
            assert _equal(a, b), f"{key} differs at step {k} with seed {seed}"
        assert len(r1[key]) == len(r2[key]), f"{key}: episode lengths differ"
    return r1


def check_spaces_over_episode(env_fn: Callable[[], Any], steps: int, seed: int = 0):
    """Every observation of a random-action episode lies in its observation space."""
    env = env_fn()
    act = _seeded_actions(env, seed + 1)
    obs, _ = env.reset(seed=seed)
    for _ in range(steps):
        for a, o in obs.items():
            assert env.observation_space(a).contains(o), (
                f"{a}: observation out of space"
            )
        if not env.agents:
            break
        actions = act(obs)
        for a, v in actions.items():
            assert env.action_space(a).contains(v), f"{a}: sampled action out of space"
        obs, *_ = env.step(actions)
        assert env.state_space.contains(env.state()), "state() out of state_space"
    env.close()
