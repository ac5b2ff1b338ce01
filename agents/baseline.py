"""Fly one episode with the subsumption baseline and print the §7.3 metrics.

python -m agents.baseline [--scenario paper] [--seed 1] [--png out.png]
"""

from __future__ import annotations

import argparse

import numpy as np

import uav_subsume_env as u
from uav_subsume_env.agents import SubsumptionPolicy


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--scenario", default="paper")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--png", default=None, help="save the top view here")
    args = ap.parse_args()
    env = u.parallel_env(args.scenario, render_mode="rgb_array" if args.png else None)
    pol = SubsumptionPolicy.for_env(env)
    obs, _ = env.reset(seed=args.seed)
    min_sep, min_wall, min_agl = np.inf, np.inf, np.inf
    while env.agents:
        obs, *_ = env.step(pol.act({a: obs[a] for a in env.agents}))
        live = np.asarray(env.sim.alive)
        if live.any():
            min_sep = min(min_sep, float(np.min(env.sim.uav_distance[live])))
            min_wall = min(min_wall, float(np.min(env.sim.wall_clearance[live])))
            min_agl = min(min_agl, float(np.min(env.sim.agl[live])))
    sim = env.sim
    print(f"arrived {int(sim.arrived.sum())}/{sim.n}, crashed {int(sim.crashed.sum())}")
    print(
        f"min UAV separation {min_sep:.1f} m, wall clearance {min_wall:.1f} m, "
        f"AGL {min_agl:.1f} m"
    )
    if args.png:
        import matplotlib.pyplot as plt

        plt.imsave(args.png, env.render())


if __name__ == "__main__":
    main()
