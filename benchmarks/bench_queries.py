"""World point queries per aircraft on the paper closed loop's state (1 thread).

    python benchmarks/bench_queries.py [--envs 1024] [--at 5,20,40]

Flies the 1,024 x 7 paper closed loop of ``bench_core.py`` to each time in ``--at``
[s] and times, over every aircraft's position, the queries the engine makes per
aircraft-substep: the reward's bounded wall clearance (``wall_clearance_k`` within
20 m), ``inside_building_k`` and ``roof_below_k``; nanoseconds per aircraft, best of
5 repeats. The loops are compiled with the project's own flags (``_jit.kernel``).
One loop per query: a shared loop that branches on the query changed how the query
itself was compiled (``wall_clearance_k`` measured 84 -> 232 ns a call at 5 s).
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

from bench_core import _X0, PAPER_WAYPOINTS, make  # noqa: E402

from uav_subsume_env._jit import kernel  # noqa: E402
from uav_subsume_env.world.urban import (  # noqa: E402
    inside_building_k,
    roof_below_k,
    wall_clearance_k,
)


@kernel
def _wall(m, X, n):
    s = 0.0
    for _ in range(n):
        for i in range(X.shape[0]):
            s += wall_clearance_k(m, X[i], 20.0) > 0.0
    return s


@kernel
def _inside(m, X, n):
    s = 0
    for _ in range(n):
        for i in range(X.shape[0]):
            s += inside_building_k(m, X[i])
    return s


@kernel
def _roof(m, X, n):
    s = 0.0
    for _ in range(n):
        for i in range(X.shape[0]):
            s += roof_below_k(m, X[i, 0], X[i, 1]) > 0.0
    return s


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--envs", type=int, default=1024)
    ap.add_argument("--at", default="5,20,40", help="flight times [s], increasing")
    a = ap.parse_args()
    E = a.envs
    sim = make(E, None, 1, None)
    sim.reset(_X0(E), PAPER_WAYPOINTS, list(range(E)))
    m, done = sim.world.arrays, 0
    for t in (float(s) for s in a.at.split(",")):
        k = round(t / sim.dt)
        sim.run(k - done)
        done = k
        X = np.ascontiguousarray(sim.kernel_arrays().x[:, 0:3])
        row = [f"t = {t:5.1f} s"]
        for name, f in (("wall_clearance_k", _wall), ("inside_building_k", _inside),
                        ("roof_below_k", _roof)):  # fmt: skip
            f(m, X, 1)
            best = min(_timed(f, m, X) for _ in range(5))
            row.append(f"{name} {best * 1e9 / X.shape[0]:6.1f} ns")
        print("   ".join(row))


def _timed(f, m, X, n: int = 20) -> float:
    t0 = time.perf_counter()
    f(m, X, n)
    return (time.perf_counter() - t0) / n


if __name__ == "__main__":
    main()
