"""Baseline vs a learned residual on the same seeds, in numbers with intervals.

Both policies fly the same episodes (seeds ``seed .. seed + N - 1``: the same
turbulence and start jitter), through the evaluation harness. Per UAV flight:

- rates (arrival, any collision, ground, building, UAV) with 95 % Wilson intervals,
  and the difference candidate - baseline with the 95 % Newcombe hybrid-score
  interval (Newcombe 1998, method 10; built from the two Wilson intervals);
- continuous metrics (time to the final waypoint [s], control effort = mean
  ||(de, da, dr)|| [rad], path length [m]): mean and median of each policy, and the
  *paired* difference over the flights (same seed and agent) in which both arrived:
  its mean with a 95 % percentile-bootstrap interval (seeded, 10 000 resamples of
  the pairs) and the share of pairs where the candidate is lower.

Usage (from a checkout)::

    python -m train.compare --scenario paper_single \\
        --policy sb3:runs/paper_fast_ppo/model.zip --episodes 50 --out runs/cmp_fast

writes ``compare.json``, ``compare.md`` and the two policies' harness results
(``baseline/``, ``candidate/``: summary.json, uavs.csv, episodes.csv).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from uav_subsume_env._atomic import atomic_write_text

__all__ = ["RateRow", "DiffRow", "newcombe_interval", "paired_bootstrap", "compare"]

RATES = ("reached", "collided", "ground", "building", "uav")
CONTINUOUS = ("time_to_goal", "effort_surfaces", "path_length")
_LABELS = {
    "reached": "UAV arrival",
    "collided": "UAV collision (any)",
    "ground": "  ground",
    "building": "  building",
    "uav": "  UAV-UAV",
    "time_to_goal": "time to final waypoint [s]",
    "effort_surfaces": "control effort [rad]",
    "path_length": "path length [m]",
}


def newcombe_interval(
    k1: int, n1: int, k2: int, n2: int, z: float = 1.959963984540054
) -> tuple[float, float, float]:
    """Difference of two proportions p1 - p2 with its Newcombe hybrid-score interval.

    Returns:
        ``(d, low, high)``.

    Example (Newcombe 1998, Table II, 56/70 vs 48/80):
        >>> d, lo, hi = newcombe_interval(56, 70, 48, 80)
        >>> round(d, 4), round(lo, 4), round(hi, 4)
        (0.2, 0.0524, 0.3339)
    """
    from uav_subsume_env.evaluation import wilson_interval

    a, b = wilson_interval(k1, n1, z), wilson_interval(k2, n2, z)
    d = a.rate - b.rate
    lo = d - math.hypot(a.rate - a.low, b.high - b.rate)
    hi = d + math.hypot(a.high - a.rate, b.rate - b.low)
    return d, lo, hi


def paired_bootstrap(
    diff: Sequence[float], n_boot: int = 10_000, seed: int = 0
) -> tuple[float, float, float]:
    """Mean of paired differences with a 95 % percentile-bootstrap interval.

    Returns:
        ``(mean, low, high)``; NaNs for no pairs.
    """
    x = np.asarray(diff, np.float64)
    if x.size == 0:
        return math.nan, math.nan, math.nan
    if not np.all(np.isfinite(x)):
        raise ValueError("paired_bootstrap: differences must be finite")
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, x.size, size=(n_boot, x.size))
    means = x[idx].mean(axis=1)
    lo, hi = np.quantile(means, [0.025, 0.975])
    return float(x.mean()), float(lo), float(hi)


@dataclass(frozen=True)
class RateRow:
    """A per-flight rate of both policies and their difference (candidate - base)."""

    metric: str
    k_base: int
    k_cand: int
    n: int
    diff: float
    low: float
    high: float


@dataclass(frozen=True)
class DiffRow:
    """A continuous metric: per-policy mean/median, paired difference (cand - base)."""

    metric: str
    mean_base: float
    mean_cand: float
    median_base: float
    median_cand: float
    pairs: int
    diff: float
    low: float
    high: float
    cand_lower: float  # share of pairs with candidate < baseline


def _flights(result: Any) -> dict[tuple[int, str], Any]:
    return {(e.seed, u.agent): u for e in result.episodes for u in e.uavs}


def _rate_value(u: Any, metric: str) -> bool:
    if metric == "reached":
        return bool(u.reached)
    if metric == "collided":
        return bool(u.collided)
    return bool(u.collided) and u.collision_kind == metric


def _tables(base: Any, cand: Any) -> tuple[list[RateRow], list[DiffRow]]:
    fb, fc = _flights(base), _flights(cand)
    if set(fb) != set(fc):
        raise ValueError("the two evaluations flew different seeds / agents")
    keys = sorted(fb)
    n = len(keys)
    rates = []
    for m in RATES:
        kb = sum(_rate_value(fb[k], m) for k in keys)
        kc = sum(_rate_value(fc[k], m) for k in keys)
        d, lo, hi = newcombe_interval(kc, n, kb, n)
        rates.append(RateRow(m, kb, kc, n, d, lo, hi))
    diffs = []
    for m in CONTINUOUS:
        both = [k for k in keys if fb[k].reached and fc[k].reached]
        vb = np.array([getattr(fb[k], m) for k in both], np.float64)
        vc = np.array([getattr(fc[k], m) for k in both], np.float64)
        own_b = [getattr(fb[k], m) for k in keys if math.isfinite(getattr(fb[k], m))]
        own_c = [getattr(fc[k], m) for k in keys if math.isfinite(getattr(fc[k], m))]
        d, lo, hi = paired_bootstrap(vc - vb)
        diffs.append(
            DiffRow(
                m,
                float(np.mean(own_b)) if own_b else math.nan,
                float(np.mean(own_c)) if own_c else math.nan,
                float(np.median(own_b)) if own_b else math.nan,
                float(np.median(own_c)) if own_c else math.nan,
                len(both),
                d,
                lo,
                hi,
                float(np.mean(vc < vb)) if len(both) else math.nan,
            )
        )
    return rates, diffs


def format_markdown(
    rates: Sequence[RateRow], diffs: Sequence[DiffRow], base: str, cand: str
) -> str:
    """The comparison as two Markdown tables."""

    def pct(k: int, n: int) -> str:
        from uav_subsume_env.evaluation import wilson_interval

        iv = wilson_interval(k, n)
        return (
            f"{100 * iv.rate:.1f} % [{100 * iv.low:.1f}, {100 * iv.high:.1f}] ({k}/{n})"
        )

    out = [
        f"baseline = `{base}`, candidate = `{cand}`; per UAV flight, 95 % intervals",
        "",
        "| metric | baseline | candidate | candidate - baseline |",
        "|---|---|---|---|",
    ]
    for r in rates:
        out.append(
            f"| {_LABELS[r.metric].strip()} | {pct(r.k_base, r.n)} | "
            f"{pct(r.k_cand, r.n)} | {100 * r.diff:+.1f} pp "
            f"[{100 * r.low:+.1f}, {100 * r.high:+.1f}] |"
        )
    out += [
        "",
        "| metric | baseline mean (median) | candidate mean (median) | paired "
        "difference, mean [95 % CI] | pairs | candidate lower |",
        "|---|---|---|---|---|---|",
    ]
    for d in diffs:
        f = ".4f" if d.metric == "effort_surfaces" else ".1f"

        def val(mean: float, med: float, f: str = f) -> str:
            return "-" if math.isnan(mean) else f"{mean:{f}} ({med:{f}})"

        if d.pairs:
            diff = f"{d.diff:+{f}} [{d.low:+{f}}, {d.high:+{f}}]"
            lower = f"{100 * d.cand_lower:.0f} %"
        else:
            diff, lower = "no flight arrived under both", "-"
        out.append(
            f"| {_LABELS[d.metric]} | {val(d.mean_base, d.median_base)} | "
            f"{val(d.mean_cand, d.median_cand)} | {diff} | {d.pairs} | {lower} |"
        )
    return "\n".join(out)


def compare(
    scenario: str,
    candidate: str,
    baseline: str = "baseline",
    episodes: int = 50,
    seed: int = 0,
    overrides: dict[str, Any] | None = None,
    workers: int | None = None,
    out: str | Path | None = None,
    progress: bool = False,
) -> dict[str, Any]:
    """Evaluate ``baseline`` and ``candidate`` on the same seeds; compare them.

    Returns:
        ``{"rates": [...], "continuous": [...], "markdown": str, ...}`` (also written
        to ``out/compare.json`` and ``out/compare.md`` when ``out`` is given).
    """
    from uav_subsume_env.evaluation import evaluate

    kw = dict(
        scenario=scenario,
        episodes=int(episodes),
        seed=int(seed),
        overrides=dict(overrides or {}),
        workers=workers,
        progress=progress,
    )
    res_b = evaluate(policy=baseline, **kw)
    res_c = evaluate(policy=candidate, **kw)
    rates, diffs = _tables(res_b, res_c)
    md = format_markdown(rates, diffs, baseline, candidate)
    report = {
        "scenario": scenario,
        "baseline": baseline,
        "candidate": candidate,
        "episodes": int(episodes),
        "seed": int(seed),
        "overrides": kw["overrides"],
        "provenance": res_c.config.get("provenance"),
        "wall_s": {"baseline": res_b.wall_time, "candidate": res_c.wall_time},
        "rates": [asdict(r) for r in rates],
        "continuous": [asdict(d) for d in diffs],
        "markdown": md,
    }
    if out is not None:
        o = Path(out)
        o.mkdir(parents=True, exist_ok=True)
        res_b.write(o / "baseline")
        res_c.write(o / "candidate")
        atomic_write_text(o / "compare.json", json.dumps(report, indent=2, default=str))
        atomic_write_text(o / "compare.md", md + "\n")
    return report


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m train.compare``."""
    from uav_subsume_env.overrides import parse_override

    p = argparse.ArgumentParser(
        prog="python -m train.compare",
        description="Baseline vs a learned residual on the same seeds.",
    )
    p.add_argument("--scenario", default="trap")
    p.add_argument("--policy", required=True, help="candidate policy spec")
    p.add_argument("--baseline", default="baseline", help="baseline policy spec")
    p.add_argument("--episodes", type=int, default=50)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--workers", type=int, default=None)
    p.add_argument(
        "--set",
        type=parse_override,
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="scenario override (VALUE is JSON when it parses), e.g. time_limit=60",
    )
    p.add_argument("--out", default=None)
    a = p.parse_args(argv)
    ov: dict[str, Any] = dict(a.set)
    try:
        rep = compare(
            a.scenario, a.policy, a.baseline, a.episodes, a.seed, ov, a.workers, a.out
        )
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(f"{a.scenario}: {a.episodes} episodes from seed {a.seed}")
    print(rep["markdown"])
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
