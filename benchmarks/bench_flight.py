"""Aircraft-steps per second of one physics substep: wind + autopilot + dynamics.

One substep is what ``envs/core.py`` does per aircraft and 0.01 s: ``Wind.step``
(Dryden turbulence, one random stream per aircraft), the autopilot call, then the RK4
``fixedwing.step``. Set B trimmed at 50 m/s with a 10 m/s mean wind, a steady
reference. Each part is also timed alone. Median over repeats; printed as a markdown
table. The times are CPU time of this process (``time.process_time``) by default, which
is robust when other jobs share the cores; ``--wall`` uses ``time.perf_counter``.

    python benchmarks/bench_flight.py [--quick] [--wall] [--sizes 1 7 100 1000]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from uav_subsume_env.dynamics import fixedwing as fw
from uav_subsume_env.dynamics.airframe import AEROSONDE_50
from uav_subsume_env.dynamics.autopilot import Autopilot
from uav_subsume_env.dynamics.wind import DRYDEN_SIMULINK, Wind

AF = AEROSONDE_50
DT = 0.01
MEAN_WIND = np.array([10.0, 0.0, 0.0])


class Flight:
    """n aircraft in level flight under the autopilot, with per-aircraft turbulence."""

    def __init__(self, n: int, seed: int = 0) -> None:
        rng = np.random.default_rng(seed)
        tr = fw.trim(AF, 50.0)
        p_n = np.zeros((n, 3))
        p_n[:, 2] = -100.0
        heading = rng.uniform(0.0, 2.0 * np.pi, n)
        self.x = fw.trim_state(AF, 50.0, p_n, heading, wind_n=MEAN_WIND)
        rngs = [np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(n)]
        self.wind = Wind(n, MEAN_WIND, DRYDEN_SIMULINK, rngs)
        self.wind_n = self.wind.reset(np.full(n, 100.0), np.full(n, 50.0))
        self.q_nd, _ = fw.wind_frame(self.x, self.wind_n)
        self.zero = np.zeros((n, 3))
        self.ap = Autopilot(AF, n)
        self.ap.reset(delta_t=tr.delta[3])
        self.Va = np.full(n, 50.0)
        self.delta = np.tile(tr.delta, (n, 1))

    def wind_step(self) -> None:
        self.wind_n = self.wind.step(DT, -self.x[:, 2], self.Va)

    def autopilot(self) -> None:
        self.delta = self.ap(
            self.x, self.wind_n, self.q_nd, self.zero, self.zero, 50.0, DT
        )
        self.Va = self.ap.Va

    def dynamics(self) -> None:
        self.x = fw.step(AF, self.x, self.delta, self.wind_n, DT)

    def substep(self) -> None:
        self.wind_step()
        self.autopilot()
        self.dynamics()


def bench(n: int, steps: int, repeats: int, clock) -> dict[str, float]:
    """Median seconds per call of each part for a batch of n aircraft."""
    f = Flight(n)
    for _ in range(20):
        f.substep()
    x0 = f.x.copy()
    parts = {
        "all": f.substep,
        "wind": f.wind_step,
        "autopilot": f.autopilot,
        "dynamics": f.dynamics,
    }
    times: dict[str, list[float]] = {k: [] for k in parts}
    for _ in range(repeats):
        for name, fn in parts.items():  # interleaved, so load changes hit all alike
            f.x = x0.copy()  # parts alone: keep flying near trim
            t0 = clock()
            for _ in range(steps):
                fn()
            times[name].append((clock() - t0) / steps)
    return {k: float(np.median(v)) for k, v in times.items()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer steps and repeats")
    ap.add_argument("--wall", action="store_true", help="wall-clock time")
    ap.add_argument("--repeats", type=int, default=None)
    ap.add_argument("--sizes", type=int, nargs="+", default=[1, 7, 100, 1000])
    args = ap.parse_args()
    repeats = args.repeats or (3 if args.quick else 9)
    clock = time.perf_counter if args.wall else time.process_time
    kind = "wall" if args.wall else "CPU"
    print(
        f"One substep (dt = {DT} s), aircraft-steps/s ({kind} time, median of "
        f"{repeats}; us per substep in brackets), numpy {np.__version__}\n"
    )
    print("| n | wind + autopilot + dynamics | wind | autopilot | dynamics (RK4) |")
    print("|---:|---:|---:|---:|---:|")
    for n in args.sizes:
        steps = max(5, int((4000 if args.quick else 20000) / (n + 30)))
        r = bench(n, steps, repeats, clock)
        cells = [f"{n / r[k]:.3g} ({1e6 * r[k]:.0f})" for k in r]
        print(f"| {n} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
