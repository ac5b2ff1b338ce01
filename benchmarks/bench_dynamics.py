"""Aircraft-steps per second of ``fixedwing.step`` alone (RK4, dt = 0.01 s).

Set B trimmed at 50 m/s, perturbed, with a nonzero steady wind. Median of repeats.

    python benchmarks/bench_dynamics.py [--repeats 7] [--steps 200]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from uav_subsume_env.dynamics import fixedwing as fw
from uav_subsume_env.dynamics.airframe import AEROSONDE_50


def bench(n: int, steps: int, repeats: int) -> float:
    """Median aircraft-steps/s of ``step`` for a batch of n aircraft."""
    rng = np.random.default_rng(0)
    tr = fw.trim(AEROSONDE_50, 50.0)
    x = np.tile(tr.x, (n, 1))
    x[:, 10:13] = rng.normal(0.0, 0.05, (n, 3))
    delta = np.tile(tr.delta, (n, 1))
    wind_n = np.tile([4.0, -2.0, 0.0], (n, 1))
    for _ in range(10):
        x = fw.step(AEROSONDE_50, x, delta, wind_n, 0.01)
    rates = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(steps):
            x = fw.step(AEROSONDE_50, x, delta, wind_n, 0.01)
        rates.append(n * steps / (time.perf_counter() - t0))
    return float(np.median(rates))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--sizes", type=int, nargs="*", default=[1, 7, 100, 1000])
    args = ap.parse_args()
    print(f"{'n':>6} {'us/step':>10} {'aircraft-steps/s':>18}")
    for n in args.sizes:
        rate = bench(n, args.steps, args.repeats)
        print(f"{n:>6} {1e6 * n / rate:>10.1f} {rate:>18.4g}")


if __name__ == "__main__":
    main()
