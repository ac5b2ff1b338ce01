"""Physics demo: a few aircraft fly a coordinated turn and a climb in turbulent wind.

Dynamics (Set B Aerosonde, RK4 at 100 Hz), Dryden turbulence on a mean wind, and the
sliding-surface autopilot tracking a coordinated course/flight-path/bank reference.
Frames: NED; ``q_nd`` rotates d-vectors into n. Run with ``uav-subsume demo`` or
``python -m uav_subsume_env.demo``.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path
from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from uav_subsume_env.dynamics import fixedwing as fw
from uav_subsume_env.dynamics.airframe import AEROSONDE_50, Airframe
from uav_subsume_env.dynamics.autopilot import (
    Autopilot,
    coordinated_rate,
    coordinated_reference,
)
from uav_subsume_env.dynamics.wind import DRYDEN_SIMULINK, Wind
from uav_subsume_env.rotations import quat_to_euler


class DemoLog(NamedTuple):
    """Logged demo flight. Shapes: T steps, n aircraft."""

    t: NDArray[np.float64]  # (T,) s
    p_n: NDArray[np.float64]  # (T, n, 3) m, NED
    euler: NDArray[np.float64]  # (T, n, 3) rad, roll, pitch, yaw
    Va: NDArray[np.float64]  # (T, n) m/s
    chi_ref: NDArray[np.float64]  # (T,) rad, commanded course


def _smooth_ramp(t: NDArray[np.float64], t0: float, t1: float) -> NDArray[np.float64]:
    """0 before t0, 1 after t1, C1-smooth (cosine) in between."""
    s = np.clip((t - t0) / (t1 - t0), 0.0, 1.0)
    return 0.5 - 0.5 * np.cos(np.pi * s)


def fly_demo(
    n: int = 3,
    seconds: float = 40.0,
    seed: int = 0,
    mean_wind_n: tuple[float, float, float] = (10.0, 0.0, 0.0),
    af: Airframe = AEROSONDE_50,
    dt: float = 0.01,
) -> DemoLog:
    """Fly ``n`` aircraft through a 90 degree right turn and a 10 degree climb.

    Args:
        n: number of aircraft (spaced 150 m apart, all heading north).
        seconds: flight time [s].
        seed: turbulence seed; aircraft i uses stream i of ``SeedSequence(seed)``.
        mean_wind_n: mean wind in NED [m/s].
        af: airframe.
        dt: physics and control step [s].

    Returns:
        The logged flight (:class:`DemoLog`).
    """
    Vd = 50.0
    p0 = np.stack([np.zeros(n), 150.0 * np.arange(n), np.full(n, -150.0)], -1)
    x = fw.trim_state(af, Vd, p0, np.zeros(n), wind_n=np.asarray(mean_wind_n))
    rngs = [np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(n)]
    wind = Wind(n, mean_wind_n, DRYDEN_SIMULINK, rngs)
    ap = Autopilot(af, n)
    ap.reset(delta_t=fw.trim(af, Vd).delta[3])
    wind_n = wind.reset(h=-x[:, 2], Va=np.full(n, Vd))

    steps = int(round(seconds / dt))
    t = np.arange(steps) * dt
    # Course: 0 -> 90 deg between 5 s and 15 s; climb 10 deg between 20 s and 35 s.
    chi = 0.5 * np.pi * _smooth_ramp(t, 5.0, 15.0)
    chi_dot = np.gradient(chi, dt)
    gamma = np.deg2rad(10.0) * (_smooth_ramp(t, 20.0, 23.0) - _smooth_ramp(t, 30, 33))
    gamma_dot = np.gradient(gamma, dt)
    mu = np.arctan(Vd * chi_dot / 9.81)
    mu_dot = np.gradient(mu, dt)
    w_ref = coordinated_rate(gamma, mu, chi_dot, gamma_dot, mu_dot)  # (T, 3)
    w_ref_dot = np.gradient(w_ref, dt, axis=0)
    q_ref = coordinated_reference(chi, gamma, mu)  # (T, 4)

    p_log = np.empty((steps, n, 3))
    eul_log = np.empty((steps, n, 3))
    va_log = np.empty((steps, n))
    for k in range(steps):
        q_nd = np.broadcast_to(q_ref[k], (n, 4))
        w = np.broadcast_to(w_ref[k], (n, 3))
        w_dot = np.broadcast_to(w_ref_dot[k], (n, 3))
        delta = ap(x, wind_n, q_nd, w, w_dot, Vd, dt)
        x = fw.step(af, x, delta, wind_n, dt)
        ad = fw.air_data(x, wind_n)
        p_log[k] = x[:, 0:3]
        eul_log[k] = quat_to_euler(x[:, 6:10])
        va_log[k] = ad.Va
        wind_n = wind.step(dt, -x[:, 2], ad.Va)
    return DemoLog(t, p_log, eul_log, va_log, chi)


def plot_demo(log: DemoLog, path: Path) -> None:
    """Save a figure of paths (top view, altitude) and attitudes to ``path`` (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = log.p_n.shape[1]
    colors = plt.cm.tab10(np.arange(n) % 10)
    fig = plt.figure(figsize=(12, 7.5), constrained_layout=True)
    gs = fig.add_gridspec(3, 2, width_ratios=(1.15, 1))
    ax_top = fig.add_subplot(gs[:, 0])
    for i in range(n):
        ax_top.plot(
            log.p_n[:, i, 1],
            log.p_n[:, i, 0],
            color=colors[i],
            lw=1.6,
            label=f"UAV {i}",
        )
        ax_top.plot(log.p_n[-1, i, 1], log.p_n[-1, i, 0], "^", color=colors[i], ms=9)
    ax_top.set_xlabel("East [m]")
    ax_top.set_ylabel("North [m]")
    ax_top.set_title("Top view (wind 10 m/s from the south + Dryden)")
    ax_top.set_aspect("equal", adjustable="datalim")
    ax_top.grid(alpha=0.3)
    ax_top.legend(loc="best")
    panels = [
        ("Altitude [m]", -log.p_n[:, :, 2]),
        ("Airspeed [m/s]", log.Va),
        ("Roll / yaw [deg]", None),
    ]
    for row, (label, data) in enumerate(panels):
        ax = fig.add_subplot(gs[row, 1])
        if data is not None:
            for i in range(n):
                ax.plot(log.t, data[:, i], color=colors[i], lw=1.2)
        else:
            for i in range(n):
                ax.plot(log.t, np.rad2deg(log.euler[:, i, 0]), color=colors[i], lw=1.2)
                ax.plot(
                    log.t,
                    np.rad2deg(np.unwrap(log.euler[:, i, 2])),
                    "--",
                    color=colors[i],
                    lw=1.0,
                )
            ax.plot(log.t, np.rad2deg(log.chi_ref), "k:", lw=1.0, label="course ref")
            ax.legend(
                loc="best",
                fontsize=8,
                title="solid: roll, dashed: yaw",
                title_fontsize=8,
            )
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
        if row == 2:
            ax.set_xlabel("Time [s]")
    fig.savefig(path, dpi=130)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    """Command-line entry of the demo (``uav-subsume demo``)."""
    parser = argparse.ArgumentParser(
        prog="uav-subsume demo",
        description="Fly aircraft with the autopilot through a turn and a climb in "
        "turbulent wind; write a plot and a JSON summary.",
    )
    add_demo_arguments(parser)
    return run_demo(parser.parse_args(argv))


def add_demo_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of the demo command."""
    parser.add_argument("--n", type=int, default=3, help="number of aircraft (1-20)")
    parser.add_argument("--seconds", type=float, default=40.0, help="flight time [s]")
    parser.add_argument("--seed", type=int, default=0, help="turbulence seed")
    parser.add_argument(
        "--out", type=Path, default=Path("out/demo"), help="output folder"
    )


def run_demo(args: argparse.Namespace) -> int:
    """Run the demo from parsed arguments; returns the exit code."""
    if not 1 <= args.n <= 20:
        raise ValueError(f"--n must be between 1 and 20, got {args.n}")
    if not 1.0 <= args.seconds <= 600.0:
        raise ValueError(f"--seconds must be between 1 and 600, got {args.seconds}")
    args.out.mkdir(parents=True, exist_ok=True)
    log = fly_demo(n=args.n, seconds=args.seconds, seed=args.seed)
    png = args.out / "demo_flight.png"
    plot_demo(log, png)
    settled = log.t > 5.0
    summary = {
        "aircraft": args.n,
        "seconds": args.seconds,
        "seed": args.seed,
        "final_course_deg": float(
            np.rad2deg(
                math.atan2(
                    float(np.mean(log.p_n[-1, :, 1] - log.p_n[-100, :, 1])),
                    float(np.mean(log.p_n[-1, :, 0] - log.p_n[-100, :, 0])),
                )
            )
        ),
        "airspeed_mean": float(log.Va[settled].mean()),
        "airspeed_rms_error": float(np.sqrt(np.mean((log.Va[settled] - 50.0) ** 2))),
        "altitude_range_m": [
            float(-log.p_n[:, :, 2].max()),
            float(-log.p_n[:, :, 2].min()),
        ],
        "figure": str(png),
    }
    (args.out / "demo_summary.json").write_text(json.dumps(summary, indent=2))
    print(json.dumps(summary, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
