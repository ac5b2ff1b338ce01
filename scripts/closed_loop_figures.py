"""Print the closed-loop figures of the guidance acceptance as a table.

Runs the scenarios of ``tests/guidance/test_closed_loop.py`` (6-DOF + autopilot +
governor through ``envs.core.Simulator``) and, with ``--paper``, the 7-UAV paper
scenario over 200 s for a few seeds (slow: minutes).

    python scripts/closed_loop_figures.py [--paper] [--seeds 1,2,3]
"""

from __future__ import annotations

import argparse
import importlib.util
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def _load(rel: str, name: str):
    spec = importlib.util.spec_from_file_location(name, ROOT / rel)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod
    spec.loader.exec_module(mod)
    return mod


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--paper", action="store_true", help="also the 200 s paper run")
    ap.add_argument("--seeds", default="1,2,3")
    ap.add_argument("--no-literal", action="store_true", help="skip paper_literal rows")
    a = ap.parse_args()
    cl = _load("tests/guidance/test_closed_loop.py", "closed_loop")
    rows: list[tuple[str, str, str]] = []

    r = cl.run_lemma1()
    rows.append(
        (
            "Lemma 1",
            "time to shell |e| <= 300 m [s] (d0 m)",
            ", ".join(f"{t:.1f} ({d:.0f})" for t, d in zip(r.t_shell, r.distance0)),
        )
    )
    r = cl.run_lemma2((10.0, -10.0))
    rows.append(
        (
            "Lemma 2",
            "closest approach to cylinder [m] (obs left / right)",
            ", ".join(f"{v:.1f}" for v in r.closest),
        )
    )
    rows.append(
        (
            "Lemma 2",
            "d at activation -> 5 s later [m]",
            ", ".join(
                f"{x:.0f} -> {y:.0f}" for x, y in zip(r.d_activation, r.d_settled)
            ),
        )
    )
    rows.append(
        (
            "Lemma 2",
            "settled d / d_activation (min-max)",
            ", ".join(f"{x:.3f}-{y:.3f}" for x, y in r.ratio_act),
        )
    )
    rows.append(
        (
            "Lemma 2",
            "settled d / d_settled (min-max)",
            ", ".join(f"{x:.3f}-{y:.3f}" for x, y in r.ratio_settled),
        )
    )
    rows.append(
        (
            "Lemma 2",
            "side passed (N sign; obs left / right)",
            ", ".join(f"{s:+.0f}" for s in r.side),
        )
    )
    r = cl.run_lemma3()
    rows.append(
        (
            "Lemma 3",
            "lowest AGL [m] (dive from 150 m; final AGL)",
            f"{r.lowest_agl:.1f} (final {r.final_agl:.1f}, hit={r.hit_ground})",
        )
    )
    r = cl.run_crosswind_building()
    rows.append(
        (
            "Building",
            "min wall clearance, 10 m/s crosswind [m]",
            f"{r.clearance:.1f} (from inflated {r.clearance_inflated:.1f}; "
            f"max |beta| {r.beta_max_deg:.1f} deg; hit={r.collided})",
        )
    )
    if not a.no_literal:
        r = cl.run_lemma2((10.0,), T=16.0, paper_literal=True)
        rows.append(
            (
                "literal",
                "Lemma 2 closest [m], side, finite",
                f"{r.closest[0]:.1f}, {r.side[0]:+.0f}, hit={r.collided[0]}, "
                f"finite={r.finite}",
            )
        )
        r = cl.run_lemma3(paper_literal=True)
        rows.append(
            (
                "literal",
                "Lemma 3 lowest AGL [m]",
                f"{r.lowest_agl:.1f}, hit={r.hit_ground}, finite={r.finite}",
            )
        )
        r = cl.run_crosswind_building(paper_literal=True)
        rows.append(
            (
                "literal",
                "building in crosswind clearance [m]",
                f"{r.clearance:.1f}, hit={r.collided}, finite={r.finite}",
            )
        )
    if a.paper:
        tc = _load("tests/envs/test_core.py", "core_tests")
        seeds = [int(s) for s in a.seeds.split(",")]
        sim = tc.paper_sim(len(seeds), seeds)
        agl, wall, uav, t_arr = tc._paper_metrics(sim, 200.0)
        for e, s in enumerate(seeds):
            sl = slice(7 * e, 7 * e + 7)
            ta = t_arr[sl]
            arr = f"{int(sim.arrived[sl].sum())}/7"
            if np.isfinite(ta).any():
                arr += f" at {np.nanmin(ta):.0f}-{np.nanmax(ta):.0f} s"
            rows.append(
                (
                    f"paper s{s}",
                    "arrived; collisions; min AGL/wall/UAV [m]",
                    f"{arr}; {sim.collision_kind[sl].tolist()}; "
                    f"{agl[sl].min():.1f} / {wall[sl].min():.1f} / {uav[sl].min():.1f}",
                )
            )
    w0 = max(len(x[0]) for x in rows)
    w1 = max(len(x[1]) for x in rows)
    print(f"{'case':<{w0}}  {'figure':<{w1}}  value")
    print("-" * (w0 + w1 + 40))
    for c, f, v in rows:
        print(f"{c:<{w0}}  {f:<{w1}}  {v}")


if __name__ == "__main__":
    main()
