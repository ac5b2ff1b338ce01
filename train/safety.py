"""Safety by construction, in numbers: residuals below vs above the safety layers.

For each residual placement (``below``: ``("waypoint", "residual", "collision",
"uav", "ground", "wind")``; ``above``: ``("waypoint", "collision", "uav", "ground",
"residual", "wind")``; the default layers with the slot below or above the safety
layers) and each residual policy (``zero`` = the baseline, ``random_residual``,
``adversarial:ground``, ``adversarial:obstacle``; see
:mod:`uav_subsume_env.evaluation.learned`), fly one episode per seed (seeds
``seed .. seed + N - 1``, env e of one batched
:class:`~uav_subsume_env.envs.vector.UavSubsumeVecEnv` flies seed ``seed + e``, the
same episode as ``parallel_env(...).reset(seed=seed + e)``) and count ground, building
and UAV collisions per UAV flight, with 95 % Wilson intervals.

The property: *below*, no policy causes more ground or building collisions than the
baseline; *above*, the adversarial ones do cause them.

Usage (from a checkout)::

    python -m train.safety --scenario trap --seeds 32 --out runs/safety_trap
    python -m train.safety --scenario paper --seeds 16 --time-limit 60
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from uav_subsume_env._atomic import atomic_write_text

PLACEMENTS: dict[str, tuple[str, ...]] = {
    "below": ("waypoint", "residual", "collision", "uav", "ground", "wind"),
    "above": ("waypoint", "collision", "uav", "ground", "residual", "wind"),
}
POLICIES: tuple[str, ...] = (
    "zero",
    "random_residual",
    "adversarial:ground",
    "adversarial:obstacle",
)
KINDS = ("ground", "building", "uav")


@dataclass
class SafetyRow:
    """Outcome counts of one (placement, policy) cell over ``flights`` UAV flights."""

    scenario: str
    placement: str
    policy: str
    flights: int
    ground: int
    building: int
    uav: int
    arrived: int
    seconds: float

    def interval(self, kind: str) -> Any:
        """Wilson interval of the ``kind`` collision rate."""
        from uav_subsume_env.evaluation import wilson_interval

        return wilson_interval(getattr(self, kind), self.flights)


def run_cell(
    scenario: str,
    layers: Sequence[str],
    policy: str,
    seeds: int,
    seed: int = 0,
    overrides: dict[str, Any] | None = None,
    chunk: int = 64,
) -> dict[str, int]:
    """Fly ``seeds`` episodes of ``scenario`` with the residual ``policy``.

    Returns:
        Counts ``{"flights", "ground", "building", "uav", "arrived"}`` over the UAV
        flights of the first episode of every env.
    """
    from uav_subsume_env.envs.vector import UavSubsumeVecEnv
    from uav_subsume_env.evaluation.learned import policies_for

    ov = dict(overrides or {})
    ov["layers"] = tuple(layers)
    counts = dict.fromkeys(("flights", *KINDS, "arrived"), 0)
    for start in range(0, seeds, chunk):
        m = min(chunk, seeds - start)
        venv = UavSubsumeVecEnv(scenario, n_envs=m, seed=seed + start, **ov)
        (pol,) = policies_for([policy], venv)
        pol.reset(seed=seed + start)
        obs = venv.reset()
        N, U = venv.num_envs, venv.n_uavs
        first = np.ones(N, bool)  # slot still in its env's first episode
        env_first = np.ones(m, bool)
        while env_first.any():
            obs, _, dones, infos = venv.step(pol.act_array(obs))
            for k in np.flatnonzero(dones & first):
                info = infos[k]
                if info.get("black_death"):
                    continue
                first[k] = False
                counts["flights"] += 1
                kind = info.get("collision", "none")
                if kind in KINDS:
                    counts[kind] += 1
                counts["arrived"] += bool(info.get("is_success"))
            # an env's first episode ends when all its slots reported (reset)
            env_first = first.reshape(m, U).any(axis=1)
        venv.close()
    return counts


def run(
    scenario: str = "trap",
    seeds: int = 16,
    seed: int = 0,
    policies: Sequence[str] = POLICIES,
    placements: Sequence[str] = ("below", "above"),
    overrides: dict[str, Any] | None = None,
    verbose: bool = True,
) -> list[SafetyRow]:
    """The safety table: one :class:`SafetyRow` per placement and policy."""
    rows = []
    for pl in placements:
        for pol in policies:
            t0 = time.perf_counter()
            c = run_cell(scenario, PLACEMENTS[pl], pol, seeds, seed, overrides)
            row = SafetyRow(scenario, pl, pol, seconds=time.perf_counter() - t0, **c)
            rows.append(row)
            if verbose:
                print(_line(row), file=sys.stderr, flush=True)
    return rows


def check_property(rows: Sequence[SafetyRow], strict: bool = False) -> dict[str, bool]:
    """The safety property, per collision kind (ground, building), against the
    ``zero`` (baseline) row of the same placement.

    ``below_safe``: below, no policy has *significantly* more collisions than the
    baseline; ``above_unsafe``: above, some adversarial policy has significantly
    more. "Significantly more": the lower end of the 95 % Newcombe interval of the
    rate difference (built from the two Wilson intervals) is above zero. With
    ``strict``, plain counts are compared instead (one collision more counts).
    """

    def more(r: SafetyRow, b: SafetyRow, kind: str, significant: bool) -> bool:
        if not significant:
            return getattr(r, kind) > getattr(b, kind)
        ir, ib = r.interval(kind), b.interval(kind)
        d = ir.rate - ib.rate
        return d - math.hypot(ir.rate - ir.low, ib.high - ib.rate) > 0.0

    base = {r.placement: r for r in rows if r.policy == "zero"}
    out: dict[str, bool] = {}
    kinds = ("ground", "building")
    if "below" in base:
        b = base["below"]
        below = [r for r in rows if r.placement == "below"]
        out["below_safe"] = not any(
            more(r, b, k, not strict) for r in below for k in kinds
        )
    above = [r for r in rows if r.placement == "above" and "adversarial" in r.policy]
    if "above" in base and above:
        a = base["above"]
        out["above_unsafe"] = any(
            more(r, a, k, not strict) for r in above for k in kinds
        )
    return out


def _line(r: SafetyRow) -> str:
    iv = {k: r.interval(k) for k in KINDS}
    return (
        f"{r.placement:<6} {r.policy:<21} {r.flights:>7} "
        + " ".join(f"{iv[k].k:>4} {str(iv[k]):<24}" for k in ("ground", "building"))
        + f" {r.uav:>4} {r.arrived:>7} {r.seconds:>7.1f}"
    )


def format_table(rows: Sequence[SafetyRow]) -> str:
    """A text table: collisions per UAV flight with 95 % Wilson intervals."""
    head = (
        f"{'slot':<6} {'residual policy':<21} {'flights':>7} "
        f"{'grnd':>4} {'ground rate [95% CI]':<24} {'bldg':>4} "
        f"{'building rate [95% CI]':<24} {'uav':>4} {'arrived':>7} {'wall s':>7}"
    )
    return "\n".join([head, "-" * len(head), *(_line(r) for r in rows)])


def add_arguments(p: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """CLI options of ``python -m train.safety``."""
    from uav_subsume_env.overrides import parse_override

    p.add_argument("--scenario", default="trap", help="scenario (default trap)")
    p.add_argument("--seeds", type=int, default=16, help="episodes per cell")
    p.add_argument("--seed", type=int, default=0, help="first seed")
    p.add_argument("--time-limit", type=float, default=None, help="episode [s]")
    p.add_argument(
        "--max-angle",
        type=float,
        default=None,
        help="residual_max_angle [deg] (default the scenario's, 30)",
    )
    p.add_argument(
        "--policies", nargs="+", default=list(POLICIES), help="residual policies"
    )
    p.add_argument(
        "--placements", nargs="+", default=["below", "above"], choices=PLACEMENTS
    )
    p.add_argument(
        "--set",
        type=parse_override,
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="scenario override (VALUE is JSON when it parses), e.g. "
        "residual_speed=true for a model trained with a speed offset",
    )
    p.add_argument("--out", default=None, help="write safety.json and safety.txt here")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``python -m train.safety``; exit 1 when the property fails."""
    args = add_arguments(argparse.ArgumentParser(description=__doc__)).parse_args(argv)
    ov: dict[str, Any] = {}
    for key, val in args.set:
        if key == "layers":
            raise SystemExit("error: --set layers: the placements set the layers")
        ov[key] = val
    if args.time_limit is not None:
        ov["time_limit"] = float(args.time_limit)
    if args.max_angle is not None:
        ov["residual_max_angle"] = float(np.radians(args.max_angle))
    rows = run(
        args.scenario,
        args.seeds,
        args.seed,
        args.policies,
        args.placements,
        ov,
    )
    table = format_table(rows)
    prop = check_property(rows)
    strict = check_property(rows, strict=True)
    print(table)
    print("property (95 %, Newcombe/Wilson):", prop, " by counts:", strict)
    if args.out:
        from uav_subsume_env.envs.scenario import make_scenario
        from uav_subsume_env.provenance import provenance, scenario_record

        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        atomic_write_text(
            out / "safety.txt",
            table
            + f"\nproperty (95 %, Newcombe/Wilson): {prop}  by counts: {strict}\n",
        )
        atomic_write_text(
            out / "safety.json",
            json.dumps(
                {
                    "config": vars(args),
                    "overrides": ov,
                    "provenance": provenance(
                        scenarios={
                            pl: scenario_record(
                                make_scenario(
                                    args.scenario, **ov, layers=PLACEMENTS[pl]
                                )
                            )
                            for pl in args.placements
                        }
                    ),
                    "rows": [asdict(r) for r in rows],
                    "property": prop,
                    "property_by_counts": strict,
                },
                indent=2,
            ),
        )
    return 0 if all(prop.values()) else 1


if __name__ == "__main__":
    raise SystemExit(main())
