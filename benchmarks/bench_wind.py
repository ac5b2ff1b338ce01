"""Throughput of ``Wind.step`` (aircraft-steps per second) for several batch sizes.

Two cases:

* ``steady``: h and Va constant, so no coefficient recomputation (the usual step);
* ``recompute``: Va changes by 2 % every step, so every aircraft's parameters and exact
  transition are rebuilt every step (the worst case, same cost as ``recompute_tol=0``
  with a changing airspeed).

Run: ``python benchmarks/bench_wind.py [--steps 2048] [--repeats 5]``. Noise refills
(one loop over aircraft every 512 steps) are included in the timings.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from uav_subsume_env.dynamics.wind import DRYDEN_SIMULINK, Wind


def _time_case(n: int, steps: int, repeats: int, vary: bool) -> float:
    """Median seconds per step over ``repeats`` runs of ``steps`` steps."""
    rngs = [np.random.default_rng(s) for s in np.random.SeedSequence(0).spawn(n)]
    wind = Wind(n, [10.0, 0.0, 0.0], DRYDEN_SIMULINK, rngs)
    h = np.full(n, 40.0)
    V_lo, V_hi = np.full(n, 50.0), np.full(n, 51.0)
    wind.reset(h, V_lo)
    dt = 0.01
    for _ in range(600):  # warm up, and cross one refill
        wind.step(dt, h, V_lo)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        if vary:
            for k in range(steps):
                wind.step(dt, h, V_hi if k & 1 else V_lo)
        else:
            for _ in range(steps):
                wind.step(dt, h, V_lo)
        times.append((time.perf_counter() - t0) / steps)
    return float(np.median(times))


def main() -> None:
    """Print the table."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=2048)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--sizes", type=int, nargs="+", default=[1, 7, 100, 1000])
    args = ap.parse_args()
    print(
        f"Wind.step, median of {args.repeats} x {args.steps} steps, "
        f"numpy {np.__version__}"
    )
    print(f"{'n':>6} | {'case':>9} | {'us/step':>9} | {'aircraft-steps/s':>16}")
    print("-" * 50)
    for n in args.sizes:
        for vary in (False, True):
            t = _time_case(n, args.steps, args.repeats, vary)
            name = "recompute" if vary else "steady"
            print(f"{n:>6} | {name:>9} | {t * 1e6:>9.1f} | {n / t:>16.3g}")


if __name__ == "__main__":
    main()
