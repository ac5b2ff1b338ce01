"""A fixed amount of work timed in CPU seconds (for A/B runs on a noisy machine).

    NUMBA_NUM_THREADS=1 python benchmarks/bench_cpu.py vector 60
    NUMBA_NUM_THREADS=1 python benchmarks/bench_cpu.py closed 2000

``vector N``: N steps of the 1,024 x 7 paper ``UavSubsumeVecEnv`` after its reset
(seed 0, eight fixed random residual actions in turn). ``closed N``: N substeps of the
1,024 x 7 paper closed loop of ``bench_core.py`` from its start. Both simulate the same
thing on every run and every version whose results are bit for bit the same, so the
CPU seconds compare versions where wall-clock rates drift with the machine's load
(the CPU time of this process excludes time the virtual CPU was not running).
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("what", choices=["vector", "closed"])
    ap.add_argument("n", type=int)
    a = ap.parse_args()
    if a.what == "vector":
        from uav_subsume_env.envs.vector import UavSubsumeVecEnv

        venv = UavSubsumeVecEnv("paper", 1024, seed=0)
        venv.reset()
        rng = np.random.default_rng(0)
        sp = venv.action_space
        A = [
            rng.uniform(sp.low, sp.high, (venv.num_envs, *sp.shape)).astype(np.float32)
            for _ in range(8)
        ]
        venv.step(A[0])  # compiled or loaded before the clock starts

        def work() -> None:
            for k in range(a.n):
                venv.step(A[k % 8])
    else:
        from bench_core import _X0, PAPER_WAYPOINTS, make

        sim = make(1024, None, 1, None)
        sim.reset(_X0(1024), PAPER_WAYPOINTS, list(range(1024)))
        sim.run(1)

        def work() -> None:
            for _ in range(a.n // 10):
                sim.run(10)

    t0, c0 = time.perf_counter(), time.process_time()
    work()
    print(f"{a.what} {a.n}: wall {time.perf_counter() - t0:.2f} s, "
          f"cpu {time.process_time() - c0:.2f} s")  # fmt: skip


if __name__ == "__main__":
    main()
