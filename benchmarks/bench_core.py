"""Benchmark of the compiled closed loop (uav_subsume_env.envs.core.Simulator).

Paper scenario (PHYSICS §7.2, 7 UAVs per env, turbulence on), the baseline guidance
(zero residuals), ``run(10)`` per call (one agent step of 10 substeps, as the envs
call it): aircraft-seconds of flight per wall-second, after a warm-up that brings the
UAVs among the buildings (candidates to process).

    python benchmarks/bench_core.py [--envs 1,64,1024] [--seconds 5]

Threads: ``NUMBA_NUM_THREADS`` (default: all cores); E = 1 always runs on one.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from uav_subsume_env.dynamics import fixedwing as fw
from uav_subsume_env.envs.core import SimConfig, Simulator, n_threads
from uav_subsume_env.world.layouts import (
    PAPER_START_HEADING,
    PAPER_STARTS,
    PAPER_WAYPOINTS,
    paper_layout,
)


def make(E: int) -> Simulator:
    cfg = SimConfig()
    x0 = fw.trim_state(
        cfg.airframe, 50.0, PAPER_STARTS, np.full(7, PAPER_START_HEADING),
        wind_n=np.asarray(cfg.mean_wind_n),
    )  # fmt: skip
    sim = Simulator(paper_layout(), E, 7, cfg)
    sim.reset(np.broadcast_to(x0, (E, 7, 13)), PAPER_WAYPOINTS, list(range(E)))
    return sim


def bench(E: int, seconds: float, warm: int = 2000) -> float:
    """Aircraft-seconds per wall-second over ``seconds`` of wall time, after ``warm``
    substeps (10 s of flight: the UAVs are then among the buildings)."""
    sim = make(E)
    sim.run(warm)
    calls, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        sim.run(10)
        calls += 1
    wall = time.perf_counter() - t0
    return calls * 10 * sim.dt * sim.n / wall


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--envs", default="1,64,1024")
    ap.add_argument("--seconds", type=float, default=5.0)
    a = ap.parse_args()
    print(f"threads: {n_threads()}")
    print(f"{'E':>5} {'aircraft':>8} {'aircraft-s/s':>13}")
    for E in (int(e) for e in a.envs.split(",")):
        print(f"{E:>5} {E * 7:>8} {bench(E, a.seconds):>13,.0f}", flush=True)


if __name__ == "__main__":
    main()
