"""Every speed figure of benchmarks/README.md in one command.

    python benchmarks/bench_all.py [--seconds 4] [--skip-eval] [--skip-ppo]

Prints (aircraft-seconds simulated per wall-second unless stated):

* physics alone (wind + autopilot + RK4), 1,000 aircraft, one thread
  [aircraft-substeps/s];
* closed loop (``Simulator``), paper scenario: 1 env x 7 UAVs on one thread,
  1,024 envs x 7 UAVs on every thread;
* PettingZoo loop, ``paper``, random residual actions, one thread;
* ``UavSubsumeVecEnv``, 1,024 envs x 7 UAVs, random residual actions, every thread;
* SB3 PPO on the vector env (64 envs x 7 UAVs), rollout + update [agent-steps/s];
* the 50-seed paper evaluation with 2 workers [wall s] (a subprocess of
  ``uav-subsume evaluate``).

Run it with nothing else on the machine. Threads: ``NUMBA_NUM_THREADS``.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)


def physics_alone(seconds: float) -> float:
    """Aircraft-substeps/s of wind + autopilot + RK4 for 1,000 aircraft."""
    from bench_flight import Flight

    b = Flight(1000)
    b.substep()
    k, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        b.substep()
        k += 1
    return k * 1000 / (time.perf_counter() - t0)


def closed_loop(E: int, seconds: float) -> float:
    from bench_core import bench

    return bench(E, seconds)


def pettingzoo_loop(seconds: float) -> float:
    import uav_subsume_env as u

    env = u.parallel_env("paper")
    rng = np.random.default_rng(0)
    env.reset(seed=0)
    sp = env.action_space(env.possible_agents[0])
    aircraft_s, t0 = 0.0, time.perf_counter()
    seed = 0
    while time.perf_counter() - t0 < seconds:
        if not env.agents:
            seed += 1
            env.reset(seed=seed)
        # one draw for every live agent per step: the random policy costs ~15 us a
        # step this way (one draw per agent: ~90 us, a fifth of the step)
        A = rng.uniform(sp.low, sp.high, (len(env.agents), sp.shape[0]))
        aircraft_s += len(env.agents) * env.scenario.agent_dt
        env.step(dict(zip(env.agents, A.astype(np.float32))))
    return aircraft_s / (time.perf_counter() - t0)


def vector_env(M: int, seconds: float) -> float:
    from uav_subsume_env.envs.vector import UavSubsumeVecEnv

    venv = UavSubsumeVecEnv("paper", M, seed=0)
    venv.reset()
    rng = np.random.default_rng(0)
    N = venv.num_envs
    sp = venv.action_space
    aircraft_s, t0 = 0.0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        live = int(np.count_nonzero(venv.sim.alive))
        venv.step(rng.uniform(sp.low, sp.high, (N, *sp.shape)).astype(np.float32))
        aircraft_s += live * venv.scenario.agent_dt
    return aircraft_s / (time.perf_counter() - t0)


def ppo(M: int, steps: int) -> float:
    from bench_train import bench_ppo

    return bench_ppo(M, steps)["agent_steps_per_s"]


def evaluation() -> float:
    with tempfile.TemporaryDirectory() as d:
        t0 = time.perf_counter()
        subprocess.run(
            ["uav-subsume", "evaluate", "--scenario", "paper", "--episodes", "50",
             "--seed", "0", "--workers", "2", "--out", d, "--quiet"],
            check=True, capture_output=True,
        )  # fmt: skip
        return time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=4.0)
    ap.add_argument("--skip-eval", action="store_true")
    ap.add_argument("--skip-ppo", action="store_true")
    a = ap.parse_args()
    from uav_subsume_env.envs.core import n_threads

    s = a.seconds
    T = n_threads()
    rows = []
    rows.append(("physics alone, 1,000 aircraft, 1 thread [substeps/s]",
                 physics_alone(s)))  # fmt: skip
    rows.append(("closed loop, 1 env x 7 UAVs, 1 thread", closed_loop(1, s)))
    rows.append((f"closed loop, 1,024 envs x 7 UAVs, {T} threads",
                 closed_loop(1024, s)))  # fmt: skip
    rows.append(("PettingZoo loop, paper, random residuals", pettingzoo_loop(s)))
    rows.append((f"vector env, 1,024 envs x 7 UAVs, {T} threads",
                 vector_env(1024, s)))  # fmt: skip
    if not a.skip_ppo:
        rows.append(("SB3 PPO, 64 envs x 7 UAVs [agent-steps/s]", ppo(64, 28672)))
    if not a.skip_eval:
        rows.append(("50-seed paper evaluation, 2 workers [wall s]", evaluation()))
    w = max(len(r[0]) for r in rows)
    for name, v in rows:
        print(f"{name:<{w}}  {v:>12,.1f}")


if __name__ == "__main__":
    main()
