"""Benchmark of the compiled closed loop (uav_subsume_env.envs.core.Simulator).

Paper scenario (PHYSICS §7.2, 7 UAVs per env, turbulence on), the baseline guidance
(zero residuals), ``run(10)`` per call (one agent step of 10 substeps, as the envs
call it): aircraft-seconds of live flight per wall-second, timed from 20 s to 60 s of
flight (the UAVs among the buildings, none arrived), episode after episode.

    python benchmarks/bench_core.py [--envs 1,64,1024] [--seconds 5]
        [--guidance-every 1] [--physics-dt 0.01]
    python benchmarks/bench_core.py --modes [--envs 256]   # cost per control path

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
    E: int,
    layers: tuple[str, ...] | None = None,
    guidance_every: int = 1,
    dt: float | None = None,
) -> Simulator:
    """E paper envs; ``layers``: the guidance layers (default the default list);
    ``guidance_every``: substeps per guidance step (``SimConfig.guidance_every``);
    ``dt``: the physics step [s] (default ``SimConfig.dt``, PHYSICS §7.2's 0.01)."""
    kw: dict = {} if layers is None else {"layers": layers}
    if dt is not None:
        kw["dt"] = dt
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
    dt: float | None = None,
) -> float:
    """Aircraft-seconds of live flight per wall-second, timed over substeps
    ``warm .. warm + window`` (20 s to 60 s of flight: the UAVs among the buildings,
    none arrived yet), with fresh episodes until ``seconds`` of wall time are timed.
    Only aircraft alive at the start of a call count. ``warm`` and ``window`` count
    substeps of the default 0.01 s; with another ``dt`` they are scaled to the same
    flight times, and each call is still one agent step of 0.1 s."""
    flown, wall = 0.0, 0.0
    sim = make(E, layers, guidance_every, dt)
    scale = SimConfig().dt / sim.dt
    K = max(1, round(10 * scale))  # substeps of one agent step
    while wall < seconds:
        sim.reset(_X0(E), PAPER_WAYPOINTS, list(range(E)))
        sim.run(round(warm * scale))
        for _ in range(round(window * scale) // K):
            live = int(np.count_nonzero(sim.alive))
            t0 = time.perf_counter()
            sim.run(K)
            wall += time.perf_counter() - t0
            flown += live * K * sim.dt
            if wall >= seconds:
                break
    return flown / wall


def modes(E: int = 256, warm: int = 2000, window: int = 200) -> dict[str, float]:
    """Microseconds per live aircraft-substep per thread of E envs x 7 UAVs in each
    control path, over ``window`` substeps from ``warm`` on (20 s of flight: among
    the buildings), every path flying the baseline's own trajectory.

    Four simulators step in lockstep, one substep per call (``run(1)``), so that the
    machine's slow phases fall on all of them alike. The baseline's surfaces (and its
    governor's reference) of each substep are fed to the others at the same substep,
    so that they fly the same states (the surfaces paths bit for bit) instead of
    crashing under a held command and counting dead aircraft as cheap: ``attitude``
    (from ``warm`` on the autopilot flies the recorded reference: autopilot, physics,
    events, wind, sensing), ``surfaces`` (physics, events, wind, sensing) and
    ``surfaces, no search`` (the same with the search for building and UAV candidates
    off, ``guidance_every`` beyond the run: air data and the ground only). The envs
    call ``run(10)``, so a call's fixed cost weighs more here.
    """
    n_sub = warm + window
    names = ("baseline", "attitude", "surfaces", "surfaces, no search")
    base, att, surf, surf_ns = (
        make(E),
        make(E),
        make(E),
        make(E, guidance_every=n_sub + 1),
    )
    wall = dict.fromkeys(names, 0.0)
    flown = dict.fromkeys(names, 0)

    def timed(name: str, sim: Simulator, k: int, **kw: object) -> None:
        live = int(np.count_nonzero(sim.alive))
        t0 = time.perf_counter()
        sim.run(1, **kw)
        if k >= warm:
            wall[name] += time.perf_counter() - t0
            flown[name] += live

    for k in range(n_sub):
        timed("baseline", base, k)
        delta = np.array(base.delta)
        if k < warm:
            timed("attitude", att, k)
        else:
            r = base.reference
            q_cmd = (r.q_nr, r.w_nr_r, r.w_nr_r_dot)
            timed("attitude", att, k, q_cmd=q_cmd, Vd=base.guidance_out.Vd)
        timed("surfaces", surf, k, surfaces=delta)
        timed("surfaces, no search", surf_ns, k, surfaces=delta)
    for name, sim in (("surfaces", surf), ("surfaces, no search", surf_ns)):
        if not np.array_equal(sim.x, base.x):
            raise RuntimeError(f"{name}: the replay left the baseline's trajectory")
    return {k: wall[k] / flown[k] * n_threads() * 1e6 for k in names}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--envs", default=None, help="default 1,64,1024 (--modes: 256)")
    ap.add_argument("--seconds", type=float, default=5.0)
    ap.add_argument(
        "--modes", action="store_true", help="cost per control path (replayed)"
    )
    ap.add_argument(
        "--guidance-every",
        default="1",
        help="substeps per guidance step, comma-separated (1: 100 Hz, PHYSICS §7.2; "
        "5: 20 Hz)",
    )
    ap.add_argument(
        "--physics-dt",
        default="0.01",
        help="physics steps [s], comma-separated (0.01: PHYSICS §7.2); the guidance "
        "runs every --guidance-every of them",
    )
    a = ap.parse_args()
    if a.modes:
        print(f"threads: {n_threads()}")
        for E in (int(e) for e in (a.envs or "256").split(",")):
            print(f"{E} envs x 7 UAVs: us per live aircraft-substep per thread")
            for name, us in modes(E).items():
                print(f"  {name:<20} {us:5.2f}", flush=True)
        return
    print(f"threads: {n_threads()}")
    print(
        f"{'E':>5} {'aircraft':>8} {'physics':>8} {'guidance':>9} {'aircraft-s/s':>13}"
    )
    for E in (int(e) for e in (a.envs or "1,64,1024").split(",")):
        for dt in (float(d) for d in a.physics_dt.split(",")):
            for G in (int(g) for g in a.guidance_every.split(",")):
                r = bench(E, a.seconds, guidance_every=G, dt=dt)
                hz = f"{1 / dt:g} Hz", f"{1 / (G * dt):g} Hz"
                print(
                    f"{E:>5} {E * 7:>8} {hz[0]:>8} {hz[1]:>9} {r:>13,.0f}", flush=True
                )


if __name__ == "__main__":
    main()
