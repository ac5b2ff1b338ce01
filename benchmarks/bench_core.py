"""Benchmark of the closed loop (uav_subsume_env.envs.core.Simulator).

Paper scenario (PHYSICS §7.2, 7 UAVs per env, turbulence on), E = 1, 8, 64 envs:
substeps per wall-second and aircraft-seconds of flight per wall-second; per-part
profile (world queries, guidance, governor, autopilot, dynamics, events, wind) at E = 1.

    python benchmarks/bench_core.py [--steps 300] [--envs 1,8,64]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from uav_subsume_env.dynamics import fixedwing as fw
from uav_subsume_env.envs.core import SimConfig, Simulator
from uav_subsume_env.world.layouts import (
    PAPER_START_HEADING,
    PAPER_STARTS,
    PAPER_WAYPOINTS,
    paper_layout,
)


def make(E: int, profile: bool = False) -> Simulator:
    cfg = SimConfig()
    x0 = fw.trim_state(
        cfg.airframe, 50.0, PAPER_STARTS, np.full(7, PAPER_START_HEADING),
        wind_n=np.asarray(cfg.mean_wind_n),
    )  # fmt: skip
    sim = Simulator(paper_layout(), E, 7, cfg, profile=profile)
    sim.reset(np.broadcast_to(x0, (E, 7, 13)), PAPER_WAYPOINTS, list(range(E)))
    return sim


def bench(E: int, steps: int, warm: int = 2000) -> tuple[float, float]:
    """(substeps/s, aircraft-seconds per wall-second); starts after `warm` substeps
    (the UAVs are then among the buildings, with candidates to process)."""
    sim = make(E)
    for _ in range(warm):
        sim.substep()
    t0 = time.perf_counter()
    for _ in range(steps):
        sim.substep()
    wall = time.perf_counter() - t0
    sps = steps / wall
    return sps, sps * sim.dt * sim.n


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=int, default=300)
    ap.add_argument("--warm", type=int, default=2000)
    ap.add_argument("--envs", default="1,8,64")
    a = ap.parse_args()
    print(f"{'E':>4} {'n':>5} {'substeps/s':>11} {'aircraft-s/s':>13}")
    for E in (int(e) for e in a.envs.split(",")):
        sps, acs = bench(E, a.steps, a.warm if E == 1 else min(a.warm, 200))
        print(f"{E:>4} {7 * E:>5} {sps:>11.1f} {acs:>13.1f}", flush=True)
    sim = make(1, profile=True)
    for _ in range(a.warm + a.steps):
        sim.substep()
    print("\nprofile, E = 1 (all substeps):")
    print(sim.profile.table())


if __name__ == "__main__":
    main()
