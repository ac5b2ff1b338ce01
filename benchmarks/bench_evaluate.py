"""Evaluation throughput: full paper episodes per minute with 1 and 2 workers.

Each case runs ``--episodes`` complete episodes of the ``paper`` scenario (7 UAVs,
up to 200 s of flight at 100 Hz, turbulence on) with the baseline policy through
:func:`uav_subsume_env.evaluation.evaluate`, and reports episodes per minute of
wall time (process start-up and imports included). Engines:

* ``batched`` (what ``evaluate`` picks for the baseline): each worker flies its chunk
  of episodes as one batched simulator;
* ``env``: one PettingZoo episode at a time (any policy); slow, so off by default.

Run: ``python benchmarks/bench_evaluate.py [--episodes 8] [--workers 1 2]
[--engines batched env] [--time-limit 200]``. A shorter ``--time-limit`` gives a
quick, but not comparable, number.
"""

from __future__ import annotations

import argparse
import os
import platform
import time

from uav_subsume_env.evaluation import evaluate


def main() -> None:
    """Run the benchmark grid and print a table."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--episodes", type=int, default=8)
    p.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    p.add_argument("--engines", nargs="+", default=["batched"])
    p.add_argument("--time-limit", type=float, default=None)
    p.add_argument("--seed", type=int, default=1000)
    args = p.parse_args()
    ov = {} if args.time_limit is None else {"time_limit": args.time_limit}
    print(
        f"paper scenario, baseline, {args.episodes} episodes per case, "
        f"{os.cpu_count()} CPUs, {platform.processor() or platform.machine()}"
    )
    head = ("engine", "workers", "wall s", "episodes/min", "success")
    print("{:>8} {:>7} {:>8} {:>13} {:>8}".format(*head))
    for engine in args.engines:
        for w in args.workers:
            t0 = time.perf_counter()
            res = evaluate(
                "paper",
                "baseline",
                episodes=args.episodes,
                seed=args.seed,
                workers=w,
                overrides=ov,
                engine=engine,
                progress=False,
            )
            wall = time.perf_counter() - t0
            ok = res.summary["success"]
            print(
                f"{engine:>8} {w:>7d} {wall:8.1f} {60.0 * args.episodes / wall:13.2f}"
                f" {ok['k']:>4d}/{ok['n']:<3d}"
            )


if __name__ == "__main__":
    main()
