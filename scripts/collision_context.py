"""What was around each building collision of the paper run with a residual below
the safety layers: the nearest other UAV in the last 3 s and the layers active.

    python scripts/collision_context.py [POLICY] [--episodes 50] [--time-limit 60]

POLICY is a residual policy spec (default ``random_residual``; ``zero`` is the
baseline). Seeds 0..episodes-1, the same episodes as ``python -m train.safety
--scenario paper --seeds 50 --time-limit 60``.
"""

from __future__ import annotations

import argparse

import numpy as np

from uav_subsume_env.evaluation import evaluate

BELOW = ("waypoint", "residual", "collision", "ground", "wind")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("policy", nargs="?", default="random_residual")
    p.add_argument("--episodes", type=int, default=50)
    p.add_argument("--time-limit", type=float, default=60.0)
    p.add_argument("--window", type=float, default=3.0, help="seconds before impact")
    a = p.parse_args()
    ov = {"time_limit": a.time_limit, "layers": BELOW}
    res = evaluate(
        "paper", a.policy, episodes=a.episodes, seed=0, workers=1, progress=False,
        overrides=ov, keep_records=True, record_every=10,
    )  # fmt: skip
    n = 0
    for rec, em in zip(res.records, res.episodes):
        for u, m in enumerate(em.uavs):
            if not (m.collided and m.collision_kind == "building"):
                continue
            n += 1
            k = int(np.argmin(np.abs(rec.t - m.collision_time)))
            lo = int(np.searchsorted(rec.t, rec.t[k] - a.window))
            d = float(np.min(rec.uav_distance[lo : k + 1, u]))
            act = rec.activity[lo : k + 1, u].any(axis=0)
            on = [name for name, x in zip(rec.layers, act) if x]
            print(
                f"seed {em.seed:3d} {m.agent} t={m.collision_time:5.1f} s  nearest "
                f"other UAV in the last {a.window:g} s: {d:5.0f} m  active: {on}"
            )
    print(f"{a.policy}: {n} building collisions in {a.episodes} episodes")


if __name__ == "__main__":
    main()
