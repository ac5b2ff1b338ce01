"""Closed-loop speed per aircraft in each world: does a big real city cost more?

Issue 14: the world queries must scale with the buildings near an aircraft, not with
all of them, so that ``manhattan`` (1,239 real buildings) flies at no less than half
the per-aircraft speed of ``paper`` (14 buildings). Each scenario as registered (its
UAV count, turbulence, guidance), the baseline guidance (zero residuals), one
thread, E envs; timed as ``bench_core.py`` does: ``Simulator.run(10)`` calls (one
agent step) over live flight, skipping the first ``--warm`` seconds (the UAVs among
the buildings), counting only aircraft alive at the start of each call. The scenarios
are measured alternately, ``--rounds`` times, and the median of each is reported.

    NUMBA_NUM_THREADS=1 python benchmarks/bench_worlds.py [--scenarios paper,manhattan]
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from uav_subsume_env.envs.engine import Engine


def bench(name: str, envs: int, seconds: float, warm: float) -> tuple[float, int, int]:
    """Aircraft-seconds of live flight per wall-second for one scenario."""
    eng = Engine(name, n_envs=envs)
    sim, dt = eng.sim, eng.sim.dt
    flown, wall, seed = 0.0, 0.0, 0
    while wall < seconds:
        eng.reset(list(range(seed, seed + envs)))
        seed += envs
        sim.run(int(round(warm / dt)))
        for _ in range(600):
            live = int(np.count_nonzero(sim.alive))
            if live == 0:
                break
            t0 = time.perf_counter()
            sim.run(10)
            wall += time.perf_counter() - t0
            flown += live * 10 * dt
            if wall >= seconds:
                break
    return flown / wall, eng.world.n_buildings, eng.n_uavs


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenarios", default="paper,manhattan")
    ap.add_argument("--envs", type=int, default=8)
    ap.add_argument("--seconds", type=float, default=3.0)
    ap.add_argument("--warm", type=float, default=10.0, help="flight skipped [s]")
    ap.add_argument("--rounds", type=int, default=3)
    a = ap.parse_args()
    names = a.scenarios.split(",")
    rates: dict[str, list[float]] = {n: [] for n in names}
    info: dict[str, tuple[int, int]] = {}
    for n in names:  # compile / load every scenario's kernels first
        bench(n, 1, 0.2, a.warm)
    for _ in range(a.rounds):
        for n in names:
            r, B, U = bench(n, a.envs, a.seconds, a.warm)
            rates[n].append(r)
            info[n] = (B, U)
    ref = statistics.median(rates[names[0]])
    print(f"{a.envs} envs, one thread, median of {a.rounds} alternated rounds")
    print(f"{'scenario':<12} {'buildings':>9} {'UAVs':>5} {'aircraft-s/s':>13} "
          f"{'vs ' + names[0]:>10}")  # fmt: skip
    for n in names:
        r = statistics.median(rates[n])
        B, U = info[n]
        print(f"{n:<12} {B:>9} {U:>5} {r:>13,.0f} {r / ref:>10.2f}")


if __name__ == "__main__":
    main()
