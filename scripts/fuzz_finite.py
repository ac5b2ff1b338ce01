"""No NaN, ever: random and adversarial inputs through the compiled closed loop.

    python scripts/fuzz_finite.py [--substeps-total 1e7] [--envs 64] [--uavs 8]

Every action mode, inputs re-drawn each substep (residual rotations and surfaces at
their bounds, arbitrary attitude commands and rates in guidance mode). Fails if any
state becomes non-finite; prints, per mode, aircraft-substeps flown and the crash
reasons counted (an aircraft that leaves the flight envelope is reported as crashed
with the reason ``envelope``). The test suite runs 1e6 of them
(tests/envs/test_core_finite.py); this script runs 1e7 by default.
"""

from __future__ import annotations

import argparse
import sys
import time

from uav_subsume_env.testing import fuzz_finite


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--substeps-total", type=float, default=1e7)
    ap.add_argument("--envs", type=int, default=64)
    ap.add_argument("--uavs", type=int, default=8)
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args()
    per_mode = int(a.substeps_total / 3)
    for mode in ("residual", "guidance", "surfaces"):
        t0 = time.perf_counter()
        stats = fuzz_finite(mode, a.envs, a.uavs, per_mode, seed=a.seed)
        print(
            f"{mode:<9} {stats['aircraft_substeps']:>10,d} aircraft-substeps, "
            f"all finite, crashes {stats['crashes']}, "
            f"{time.perf_counter() - t0:.1f} s"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
