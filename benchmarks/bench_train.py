"""Training-env throughput: agent-steps/s of the shared-policy vector env.

:class:`~uav_subsume_env.envs.vector.UavSubsumeVecEnv` on the 7-UAV ``paper``
scenario for M = 1, 8, 64 envs (7 M SB3 slots), random residual actions, env only
(no learner); one agent step = 10 physics substeps of every UAV. ``--ppo`` also times
PPO's rollout + update loop for the M = 8 case. The PettingZoo env, stepped
through its dict API, is the reference row.

    python benchmarks/bench_train.py [--steps 20] [--envs 1 8 64] [--ppo] [--json f]

Single process; the number depends on the machine's load (say which machine and
whether it was idle when you quote it).
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np


def bench_vec(n_envs: int, steps: int, scenario: str = "paper") -> dict:
    from uav_subsume_env.envs.vector import UavSubsumeVecEnv

    venv = UavSubsumeVecEnv(scenario, n_envs, seed=0)
    N = venv.num_envs
    rng = np.random.default_rng(0)
    venv.reset()
    venv.step(rng.uniform(-1, 1, (N, 3)).astype(np.float32))  # warm-up
    acts = rng.uniform(-1, 1, (steps, N, 3)).astype(np.float32)
    t0 = time.perf_counter()
    for k in range(steps):
        venv.step(acts[k])
    wall = time.perf_counter() - t0
    return {
        "engine": "vector",
        "M": n_envs,
        "slots": N,
        "agent_steps_per_s": steps * N / wall,
        "vec_steps_per_s": steps / wall,
        "ms_per_vec_step": 1e3 * wall / steps,
    }


def bench_pz(steps: int, scenario: str = "paper") -> dict:
    import uav_subsume_env as u

    env = u.parallel_env(scenario)
    obs, _ = env.reset(seed=0)
    rng = np.random.default_rng(0)
    n = 0
    t0 = time.perf_counter()
    for _ in range(steps):
        if not env.agents:
            obs, _ = env.reset()
        acts = {a: rng.uniform(-1, 1, 3).astype(np.float32) for a in env.agents}
        n += len(acts)
        obs, *_ = env.step(acts)
    wall = time.perf_counter() - t0
    return {
        "engine": "pettingzoo",
        "M": 1,
        "slots": env.scenario.n_uavs,
        "agent_steps_per_s": n / wall,
        "vec_steps_per_s": steps / wall,
        "ms_per_vec_step": 1e3 * wall / steps,
    }


def bench_ppo(n_envs: int, timesteps: int, scenario: str = "paper") -> dict:
    from stable_baselines3 import PPO

    from uav_subsume_env.envs.vector import UavSubsumeVecEnv

    venv = UavSubsumeVecEnv(scenario, n_envs, seed=0)
    model = PPO("MlpPolicy", venv, n_steps=32, batch_size=256, n_epochs=4, seed=0)
    t0 = time.perf_counter()
    model.learn(timesteps)
    wall = time.perf_counter() - t0
    return {
        "engine": "ppo(vector)",
        "M": n_envs,
        "slots": venv.num_envs,
        "agent_steps_per_s": model.num_timesteps / wall,
        "vec_steps_per_s": model.num_timesteps / venv.num_envs / wall,
        "ms_per_vec_step": 1e3 * wall * venv.num_envs / model.num_timesteps,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--steps", type=int, default=20, help="vector steps per case")
    ap.add_argument("--envs", type=int, nargs="+", default=[1, 8, 64])
    ap.add_argument("--scenario", default="paper")
    ap.add_argument("--ppo", action="store_true", help="also time PPO (M = 8)")
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    rows = [bench_pz(args.steps, args.scenario)]
    rows += [bench_vec(m, args.steps, args.scenario) for m in args.envs]
    if args.ppo:
        rows.append(bench_ppo(8, 8 * 7 * 32 * 2, args.scenario))
    print(f"{'engine':<12} {'M':>4} {'slots':>6} {'agent-steps/s':>14} {'ms/step':>9}")
    for r in rows:
        print(
            f"{r['engine']:<12} {r['M']:>4} {r['slots']:>6} "
            f"{r['agent_steps_per_s']:>14.1f} {r['ms_per_vec_step']:>9.1f}"
        )
    if args.json:
        with open(args.json, "w") as f:
            json.dump(rows, f, indent=2)


if __name__ == "__main__":
    main()
