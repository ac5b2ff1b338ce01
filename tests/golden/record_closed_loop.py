"""Record the closed-loop golden set from the numpy engine (once, before the rewrite).

    PYTHONPATH=/path/to/numpy-engine-checkout python tests/golden/record_closed_loop.py

The paper scenario (7 UAVs, trimmed at 50 m/s, mean wind 10 m/s north, Dryden on) for
2 s (200 substeps of 0.01 s), seeds 0, 1, 2 as three envs of one Simulator; every
substep's state, controls, wind and layer activity go to tests/golden/closed_loop.npz.
"""

import dataclasses
from pathlib import Path

import numpy as np

from uav_subsume_env.dynamics import fixedwing as fw
from uav_subsume_env.envs.core import SimConfig, Simulator
from uav_subsume_env.guidance import GovernorConfig
from uav_subsume_env.world.layouts import (
    PAPER_START_HEADING,
    PAPER_STARTS,
    PAPER_WAYPOINTS,
    paper_layout,
)

SEEDS = (0, 1, 2)
SUBSTEPS = 200


def make() -> Simulator:
    cfg = SimConfig()
    if "ff_guard" in GovernorConfig.__dataclass_fields__:  # later than the numpy engine
        g = cfg.guidance
        cfg = dataclasses.replace(
            cfg,
            guidance=dataclasses.replace(
                g,
                governor=dataclasses.replace(g.governor, ff_guard=0.0),
                standoff_angle=0.0,
                climb_descent_aware=False,
            ),
        )
    x0 = fw.trim_state(
        cfg.airframe,
        50.0,
        PAPER_STARTS,
        np.full(7, PAPER_START_HEADING),
        wind_n=np.asarray(cfg.mean_wind_n),
    )
    sim = Simulator(paper_layout(), len(SEEDS), 7, cfg)
    sim.reset(np.broadcast_to(x0, (len(SEEDS), 7, 13)), PAPER_WAYPOINTS, list(SEEDS))
    return sim


def record(sim: Simulator) -> dict[str, np.ndarray]:
    rec: dict[str, list] = {"x": [], "delta": [], "wind_n": [], "alive": []}
    for _ in range(SUBSTEPS):
        sim.substep()
        rec["x"].append(np.array(sim.x))
        rec["delta"].append(np.array(sim.delta))
        rec["wind_n"].append(np.array(sim.wind_n))
        rec["alive"].append(np.array(sim.alive))
    return {k: np.stack(v) for k, v in rec.items()}


if __name__ == "__main__":
    out = Path(__file__).with_name("closed_loop.npz")
    np.savez_compressed(out, **record(make()))
    print(f"wrote {out}")
