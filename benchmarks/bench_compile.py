"""Compile time of the compiled core: a fresh checkout's first reset + step, and a
cached process's.

    python benchmarks/bench_compile.py

Each figure is a new Python process timing, for the paper scenario (7 UAVs), either
``import`` + ``Simulator`` + ``reset`` + one ``run(10)`` (the core), or ``import`` +
``uav_subsume_v0.parallel_env()`` + ``reset`` + one ``step`` of random residuals
(the PettingZoo env: observations, action checks and outcomes compile too). "cold"
points ``NUMBA_CACHE_DIR`` at a new empty folder (nothing compiled yet, as in a fresh
checkout); "cached" runs again with that folder filled.
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time

CHILD = """
import time
t0 = time.perf_counter()
import numpy as np
from uav_subsume_env.dynamics import fixedwing as fw
from uav_subsume_env.envs.core import SimConfig, Simulator
from uav_subsume_env.world.layouts import (
    PAPER_START_HEADING, PAPER_STARTS, PAPER_WAYPOINTS, paper_layout)
cfg = SimConfig()
x0 = fw.trim_state(cfg.airframe, 50.0, PAPER_STARTS, np.full(7, PAPER_START_HEADING),
                   wind_n=np.asarray(cfg.mean_wind_n))
sim = Simulator(paper_layout(), 1, 7, cfg)
sim.reset(x0[None], PAPER_WAYPOINTS, [0])
sim.run(10)
print(time.perf_counter() - t0)
"""

CHILD_PZ = """
import time
t0 = time.perf_counter()
from uav_subsume_env import uav_subsume_v0
env = uav_subsume_v0.parallel_env()
env.reset(seed=0)
env.step({a: env.action_space(a).sample() for a in env.agents})
print(time.perf_counter() - t0)
"""


def timed(code: str, cache_dir: str) -> float:
    env = dict(os.environ, NUMBA_CACHE_DIR=cache_dir)
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-c", code], env=env, check=True,
                   capture_output=True)  # fmt: skip
    return time.perf_counter() - t0


def main() -> None:
    for name, code in (("Simulator", CHILD), ("PettingZoo env", CHILD_PZ)):
        with tempfile.TemporaryDirectory() as d:
            cold = timed(code, d)
            cached = timed(code, d)
        print(f"{name:14s} first reset + step, fresh cache : {cold:6.1f} s")
        print(f"{name:14s} first reset + step, cached      : {cached:6.1f} s")


if __name__ == "__main__":
    main()
