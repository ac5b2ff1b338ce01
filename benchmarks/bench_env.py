"""Env throughput with the baseline: env steps per second and aircraft-seconds simulated
per wall-second, for the paper scenario (7 UAVs) and a 50-UAV city.

    python benchmarks/bench_env.py [--seconds 20] [--json out.json]

Single process; pin to one core with ``taskset -c 0`` for the "one core" figure.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

import uav_subsume_env as u
from uav_subsume_env.agents import SubsumptionPolicy


def bench(scenario: str, sim_seconds: float, **kw) -> dict:
    env = u.parallel_env(scenario, **kw)
    pol = SubsumptionPolicy.for_env(env)
    obs, _ = env.reset(seed=0)
    steps = int(round(sim_seconds / env.scenario.agent_dt))
    aircraft_s = 0.0
    t0 = time.perf_counter()
    done = 0
    for _ in range(steps):
        if not env.agents:
            obs, _ = env.reset()
        n_live = len(env.agents)
        obs, *_ = env.step(pol.act({a: obs[a] for a in env.agents}))
        aircraft_s += n_live * env.scenario.agent_dt
        done += 1
    wall = time.perf_counter() - t0
    sim_s = done * env.scenario.agent_dt
    return {
        "scenario": scenario,
        "uavs": env.scenario.n_uavs,
        "env_steps_per_s": done / wall,
        "sim_seconds_per_wall_second": sim_s / wall,
        "aircraft_seconds_per_wall_second": aircraft_s / wall,
        "wall_s": wall,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--seconds", type=float, default=20.0, help="sim seconds per case")
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    rows = [
        bench("paper", args.seconds),
        bench("city", args.seconds / 2, n_uavs=50),
    ]
    for r in rows:
        print(
            f"{r['scenario']:>6} U={r['uavs']:<3} {r['env_steps_per_s']:8.1f} steps/s  "
            f"{r['sim_seconds_per_wall_second']:7.2f}x real time  "
            f"{r['aircraft_seconds_per_wall_second']:8.1f} aircraft-s/s"
        )
    if args.json:
        with open(args.json, "w") as f:
            json.dump(rows, f, indent=2)
    _ = np


if __name__ == "__main__":
    main()
