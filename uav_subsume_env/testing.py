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


def fuzz_finite(
    mode: str, n_envs: int, n_uavs: int, aircraft_substeps: int, seed: int = 0
) -> dict[str, Any]:
    """Fly random and adversarial inputs through the closed loop; assert finiteness.

    Inputs are re-drawn every substep: in ``residual`` mode rotation vectors of norm
    up to 2 rad per slot (both slots of ``waypoint, residual, collision, residual_b,
    ground, wind``), mostly at the bound; in ``guidance`` mode arbitrary unit
    quaternions with rates up to 5 rad/s and speeds 0-120 m/s; in ``surfaces`` mode
    every surface at +-delta_max or random, throttle 0 or 1. Envs whose UAVs are all
    down are restarted at random states (any attitude, 5-90 m/s).

    Args:
        mode: ``"residual"``, ``"guidance"`` or ``"surfaces"``.
        n_envs, n_uavs: batch size.
        aircraft_substeps: how many aircraft-substeps to fly in all.
        seed: input and turbulence seed.

    Returns:
        ``{"aircraft_substeps": int, "crashes": {reason: count}}``.

    Raises:
        AssertionError: a state or control became non-finite.
    """
    from uav_subsume_env.envs.core import CRASH_NAMES, SimConfig, Simulator
    from uav_subsume_env.rotations import quat_from_euler, quat_normalize
    from uav_subsume_env.world.layouts import paper_layout

    if mode not in ("residual", "guidance", "surfaces"):
        raise ValueError(f"unknown mode {mode!r}")
    rng = np.random.default_rng(seed)
    layers = ("waypoint", "residual", "collision", "residual_b", "ground", "wind")
    cfg = SimConfig(layers=layers) if mode == "residual" else SimConfig()
    E, U = int(n_envs), int(n_uavs)
    n = E * U
    sim = Simulator(paper_layout(), E, U, cfg)
    dm = cfg.airframe.delta_max
    wps = np.array([[0.0, 600.0, -100.0], [400.0, 1200.0, -120.0]])

    def starts(k: int) -> np.ndarray:
        x = np.zeros((k, 13))
        x[:, 0] = rng.uniform(-600, 600, k)
        x[:, 1] = rng.uniform(-600, 1200, k)
        x[:, 2] = -rng.uniform(20, 300, k)
        x[:, 3:6] = rng.normal(size=(k, 3)) * rng.uniform(5, 90, (k, 1)) / 1.7
        x[:, 6:10] = quat_from_euler(rng.uniform(-np.pi, np.pi, (k, 3)))
        x[:, 10:13] = rng.normal(scale=1.0, size=(k, 3))
        return x

    sim.reset(starts(n).reshape(E, U, 13), wps, [seed * 100003 + e for e in range(E)])
    flown = 0
    crashes: dict[str, int] = {}
    while flown < aircraft_substeps:
        flown += int(np.count_nonzero(sim.alive))  # aircraft that fly this substep
        if mode == "residual":
            r = rng.normal(size=(n, 2, 3))
            r /= np.linalg.norm(r, axis=-1, keepdims=True)
            at_bound = rng.random((n, 2, 1)) < 0.7
            r *= 2.0 * np.where(at_bound, 1.0, rng.random((n, 2, 1)))
            sim.substep(residuals=r, Vd=rng.uniform(0.0, 120.0, n))
        elif mode == "guidance":
            q = quat_normalize(rng.normal(size=(n, 4)))
            w = rng.uniform(-5.0, 5.0, (n, 3))
            sim.substep(q_cmd=(q, w, rng.uniform(-20, 20, (n, 3))),
                        Vd=rng.uniform(0.0, 120.0, n))  # fmt: skip
        else:
            lim = np.array([dm, dm, dm, 1.0])
            d = np.where(rng.random((n, 4)) < 0.5, 1.0, -1.0) * lim
            d = np.where(rng.random((n, 4)) < 0.2, rng.uniform(-dm, dm, (n, 4)), d)
            d[:, 3] = np.clip(d[:, 3], 0.0, 1.0)
            sim.substep(surfaces=d)
        x = np.asarray(sim.x)
        assert np.all(np.isfinite(x)), f"{mode}: non-finite state"
        assert np.all(np.isfinite(np.asarray(sim.delta))), f"{mode}: non-finite delta"
        assert np.all(np.isfinite(np.asarray(sim.wind_n))), f"{mode}: non-finite wind"
        ev = sim.events_this_substep
        for k in np.asarray(sim.collision_kind)[ev.crashed]:
            name = CRASH_NAMES[int(k)]
            crashes[name] = crashes.get(name, 0) + 1
        down = ~np.asarray(sim.alive).reshape(E, U).any(axis=1)
        if down.any():
            k = int(down.sum())
            sim.reset(
                np.broadcast_to(starts(U), (E, U, 13)),  # rows of the masked envs
                wps,
                [int(s) for s in rng.integers(0, 2**31, k)],
                env_mask=down,
            )
    return {"aircraft_substeps": flown, "crashes": crashes}
