"""Measure the example registered layers (:mod:`uav_subsume_env.guidance.examples`)
over many seeds, with and without the layer.

    python -m uav_subsume_env.evaluation.layer_examples --episodes 100 --out DIR

* ``nofly``: UAV flights that enter the zone (horizontal distance to the axis below
  ``radius`` at any recorded sample, 10 Hz, while flying), the closest approach,
  collisions and arrivals; against the same scenario with the paper's layers (no
  ``nofly``).
* ``formation``: each follower's formation error |p - slot| (the slot from the
  leader's recorded position and course, :func:`.formation.slot_offset`) averaged
  over the flight from ``settle`` seconds until the leader arrives; median, 95th
  percentile and mean over the follower flights, collisions and arrivals; against
  the same scenario without the ``formation`` layer (each UAV flies the waypoints).

Writes ``DIR/user_layers.json`` (atomically) with the figures and the full config
(scenario fields, layer parameters, seeds, provenance).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from uav_subsume_env._atomic import atomic_write_text
from uav_subsume_env.guidance.examples import formation as fm
from uav_subsume_env.guidance.layers import get_layer

from .harness import evaluate
from .metrics import wilson_interval

__all__ = ["formation_errors", "main", "nofly_violations"]


def _params(sc: Any, layer: str) -> dict[str, float]:
    """The registered layer's parameters as scenario ``sc`` flies them."""
    reg = get_layer(layer)
    given = sc.guidance_config.layer_params_dict.get(layer)
    return dict(zip(reg.param_names, reg.params(given).tolist()))


def nofly_violations(recs: Sequence[Any], p: dict) -> dict[str, Any]:
    """Zone entries, closest approach [m], collisions, arrivals over UAV flights."""
    flights = entered = crashed = arrived = 0
    closest = math.inf
    for r in recs:
        d = np.hypot(r.p_n[..., 0] - p["north"], r.p_n[..., 1] - p["east"])
        flying = r.alive | np.vstack([r.alive[:1], r.alive[:-1]])  # incl. the end
        d = np.where(flying, d, np.inf)
        flights += d.shape[1]
        entered += int(np.sum(d.min(0) < p["radius"]))
        closest = min(closest, float(d.min()))
        crashed += int(np.sum(r.collision_kind[-1] != 0))
        arrived += int(np.sum(r.arrived[-1]))
    ci = wilson_interval(entered, flights)
    return {
        "flights": flights, "entered": entered,
        "entered_ci95": [ci.low, ci.high], "closest_m": closest,
        "collisions": crashed, "arrived": arrived,
    }  # fmt: skip


def formation_errors(recs: Sequence[Any], p: dict, settle: float) -> dict[str, Any]:
    """Per follower flight, from ``settle`` s until the leader stops flying: the mean
    of |p - slot| [m], and of its parts in the leader's course frame, along-track
    |along| and across (|cross|, |vertical| combined: what a rotation steers); over
    the flights their median, 95th percentile and mean; collisions, arrivals."""
    L = int(p["leader"])
    per_flight, crashed, arrived, flights = [], 0, 0, 0
    across, along = [], []
    for r in recs:
        P, t = r.p_n, r.t
        U = P.shape[1]
        v = np.gradient(P[:, L, :2], t, axis=0)  # the leader's ground velocity
        vh = np.linalg.norm(v, axis=1)
        c = v / np.maximum(vh, 1e-9)[:, None]  # its course (N, E)
        right = np.stack([-c[:, 1], c[:, 0]], axis=1)
        lead_on = r.alive[:, L] & (t >= settle) & (vh > 1.0)
        crashed += int(np.sum(r.collision_kind[-1] != 0))
        arrived += int(np.sum(r.arrived[-1]))
        for k in range(U):
            if k == L:
                continue
            flights += 1
            ahead, rgt = fm.slot_offset(k, L, p["back"], p["side"])
            slot = P[:, L, :2] + ahead * c + rgt * right
            dd = P[:, k, :2] - slot
            e_al = np.sum(dd * c, axis=1)
            e_cr = np.hypot(np.sum(dd * right, axis=1), P[:, k, 2] - P[:, L, 2])
            e = np.hypot(e_al, e_cr)
            m = lead_on & r.alive[:, k]
            if m.any():
                per_flight.append(float(e[m].mean()))
                along.append(float(np.abs(e_al[m]).mean()))
                across.append(float(e_cr[m].mean()))

    def stats(x: list[float], name: str) -> dict[str, float]:
        a = np.asarray(x)
        if not a.size:
            return {f"{name}_median_m": math.nan}
        return {
            f"{name}_median_m": float(np.median(a)),
            f"{name}_p95_m": float(np.percentile(a, 95)),
            f"{name}_mean_m": float(a.mean()),
        }

    return {
        "follower_flights": flights,
        "measured_flights": len(per_flight),
        **stats(per_flight, "error"),
        **stats(across, "across_track"),
        **stats(along, "along_track"),
        "collisions": crashed,
        "arrived": arrived,
        "settle_s": settle,
    }


def _run(
    scenario: str, episodes: int, seed: int, workers: int, overrides: dict
) -> tuple[list, dict, float]:
    t0 = time.monotonic()
    res = evaluate(
        scenario, "baseline", episodes=episodes, seed=seed, workers=workers,
        overrides=overrides, keep_records=True, progress=False,
    )  # fmt: skip
    return res.records, res.config, time.monotonic() - t0


def main(argv: Sequence[str] | None = None) -> int:
    """CLI entry (see the module docstring)."""
    ap = argparse.ArgumentParser(
        prog="python -m uav_subsume_env.evaluation.layer_examples"
    )
    ap.add_argument("--episodes", type=int, default=100)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--workers", type=int, default=None)
    ap.add_argument("--settle", type=float, default=10.0, help="[s]")
    ap.add_argument("--only", choices=("nofly", "formation"), default=None)
    ap.add_argument("--out", type=Path, required=True)
    a = ap.parse_args(argv)
    from uav_subsume_env.envs.scenario import make_scenario

    out: dict[str, Any] = {
        "command": " ".join(
            ["python -m uav_subsume_env.evaluation.layer_examples"]
            + (sys.argv[1:] if argv is None else list(argv))
        )
    }
    runs = []
    if a.only in (None, "nofly"):
        sc = make_scenario("nofly")
        p = _params(sc, "nofly")
        plain = tuple(x for x in sc.layers if x != "nofly")
        runs.append(("nofly", "nofly", {}, lambda r: nofly_violations(r, p), p))
        runs.append(("nofly_without_layer", "nofly", {"layers": plain},
                     lambda r: nofly_violations(r, p), p))  # fmt: skip
    if a.only in (None, "formation"):
        sc = make_scenario("formation")
        q = _params(sc, "formation")
        plain = tuple(x for x in sc.layers if x != "formation")
        f = lambda r: formation_errors(r, q, a.settle)  # noqa: E731
        runs.append(("formation", "formation", {}, f, q))
        runs.append(("formation_without_layer", "formation", {"layers": plain}, f, q))
    for key, scen, ov, measure, params in runs:
        recs, config, wall = _run(scen, a.episodes, a.seed, a.workers, ov)
        out[key] = {
            **measure(recs),
            "layer_params": params,
            "wall_time_s": round(wall, 1),
            "config": config,
            "scenario": make_scenario(scen, **ov).to_dict(),
        }
        print(key, json.dumps({k: v for k, v in out[key].items()
                               if k not in ("config", "scenario")}))  # fmt: skip
    a.out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(
        a.out / "user_layers.json", json.dumps(out, indent=1, default=str)
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
