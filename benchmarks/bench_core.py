"""Benchmark of the compiled closed loop (uav_subsume_env.envs.core.Simulator).

Paper scenario (PHYSICS §7.2, 7 UAVs per env, turbulence on), the baseline guidance
(zero residuals), ``run(10)`` per call (one agent step of 10 substeps, as the envs
call it): aircraft-seconds of live flight per wall-second, timed from 20 s to 60 s of
flight (the UAVs among the buildings, none arrived), episode after episode.

    python benchmarks/bench_core.py [--envs 1,64,1024] [--seconds 5] [--modes]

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


def _X0(E: int) -> np.ndarray:
    """(E, 7, 13) the paper's trimmed starts."""
    cfg = SimConfig()
    x0 = fw.trim_state(
        cfg.airframe, 50.0, PAPER_STARTS, np.full(7, PAPER_START_HEADING),
        wind_n=np.asarray(cfg.mean_wind_n),
    )  # fmt: skip
    return np.broadcast_to(x0, (E, 7, 13))


def make(
    E: int, layers: tuple[str, ...] | None = None, guidance_every: int = 1
) -> Simulator:
    """E paper envs; ``layers``: the guidance layers (default the default list);
    ``guidance_every``: substeps per guidance step (``SimConfig.guidance_every``)."""
    kw = {} if layers is None else {"layers": layers}
    cfg = SimConfig(guidance_every=guidance_every, **kw)
    sim = Simulator(paper_layout(), E, 7, cfg)
    sim.reset(_X0(E), PAPER_WAYPOINTS, list(range(E)))
    return sim


def bench(
    E: int,
    seconds: float,
    warm: int = 2000,
    window: int = 4000,
    layers: tuple[str, ...] | None = None,
    guidance_every: int = 1,
) -> float:
    """Aircraft-seconds of live flight per wall-second, timed over substeps
    ``warm .. warm + window`` (20 s to 60 s of flight: the UAVs among the buildings,
    none arrived yet), with fresh episodes until ``seconds`` of wall time are timed.
    Only aircraft alive at the start of a call count."""
    flown, wall = 0.0, 0.0
    sim = make(E, layers, guidance_every)
    while wall < seconds:
        sim.reset(_X0(E), PAPER_WAYPOINTS, list(range(E)))
        sim.run(warm)
        for _ in range(window // 10):
            live = int(np.count_nonzero(sim.alive))
            t0 = time.perf_counter()
            sim.run(10)
            wall += time.perf_counter() - t0
            flown += live * 10 * sim.dt
            if wall >= seconds:
                break
    return flown / wall


def modes(calls: int = 300) -> dict[str, float]:
    """Microseconds per aircraft-substep of 1 env x 7 UAVs in each control path, after
    20 s of flight: ``surfaces`` (RK4, events, wind, sensing), ``attitude`` (+ the
    autopilot), ``baseline`` (+ guidance and governor)."""
    sim = make(1)
    sim.run(2000)
    q, w = np.array(sim.x[:, 6:10]), np.zeros((7, 3))
    paths = {
        "baseline": {},
        "attitude": {"q_cmd": (q, w, w)},
        "surfaces": {"surfaces": np.tile([0.0, 0.0, 0.0, 0.5], (7, 1))},
    }
    out = {}
    for name, kw in paths.items():
        sim.run(10, **kw)
        t0 = time.perf_counter()
        for _ in range(calls):
            sim.run(10, **kw)
        out[name] = (time.perf_counter() - t0) / (calls * 10 * 7) * 1e6
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--envs", default="1,64,1024")
    ap.add_argument("--seconds", type=float, default=5.0)
    ap.add_argument("--modes", action="store_true", help="cost per control path")
    ap.add_argument(
        "--guidance-every",
        default="1",
        help="substeps per guidance step, comma-separated (1: 100 Hz, PHYSICS §7.2; "
        "5: 20 Hz)",
    )
    a = ap.parse_args()
    if a.modes:
        for name, us in modes().items():
            print(f"{name:<9} {us:5.2f} us per aircraft-substep")
        return
    print(f"threads: {n_threads()}")
    print(f"{'E':>5} {'aircraft':>8} {'guidance':>9} {'aircraft-s/s':>13}")
    for E in (int(e) for e in a.envs.split(",")):
        for G in (int(g) for g in a.guidance_every.split(",")):
            hz = f"{1 / (G * SimConfig().dt):g} Hz"
            r = bench(E, a.seconds, guidance_every=G)
            print(f"{E:>5} {E * 7:>8} {hz:>9} {r:>13,.0f}", flush=True)


if __name__ == "__main__":
    main()
