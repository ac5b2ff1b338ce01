"""Writing evaluation results: JSON summary, CSV tables and a printed table."""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from uav_subsume_env._atomic import atomic_path, atomic_write_text

from .metrics import EpisodeMetrics, _jsonable

__all__ = ["format_table", "write_results", "uav_rows", "episode_rows"]


def uav_rows(episodes: Sequence[EpisodeMetrics]) -> list[dict[str, Any]]:
    """One flat row per UAV flight (``task_time_<layer>`` columns)."""
    rows = []
    for e in episodes:
        for u in e.uavs:
            row: dict[str, Any] = {"seed": e.seed, "scenario": e.scenario}
            for k in (
                "agent",
                "reached",
                "time_to_goal",
                "collided",
                "collision_kind",
                "collision_time",
                "min_uav_distance",
                "min_wall_clearance",
                "min_agl",
                "path_length",
                "effort_surfaces",
                "mean_throttle",
                "flight_time",
            ):
                row[k] = getattr(u, k)
            for layer, sec in u.task_time.items():
                row[f"task_time_{layer}"] = sec
            rows.append(row)
    return rows


def episode_rows(episodes: Sequence[EpisodeMetrics]) -> list[dict[str, Any]]:
    """One flat row per episode."""
    return [
        {
            "seed": e.seed,
            "scenario": e.scenario,
            "success": e.success,
            "success_strict": e.success_strict,
            "any_collision": e.any_collision,
            "arrived": sum(u.reached for u in e.uavs),
            "uavs": len(e.uavs),
            "min_uav_distance": e.min_uav_distance,
            "min_wall_clearance": e.min_wall_clearance,
            "min_agl": e.min_agl,
            "duration": e.duration,
        }
        for e in episodes
    ]


def _csv_value(v: Any) -> Any:
    if isinstance(v, float):
        if math.isnan(v):
            return ""
        return "inf" if math.isinf(v) and v > 0 else f"{v:.6g}"
    return v


def _write_csv(path: Path, rows: list[dict[str, Any]]) -> None:
    keys: list[str] = []
    for r in rows:
        keys += [k for k in r if k not in keys]
    with atomic_path(path) as tmp, tmp.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=keys)
        w.writeheader()
        for r in rows:
            w.writerow({k: _csv_value(r.get(k, "")) for k in keys})


def write_results(
    out_dir: str | Path,
    summary: dict[str, Any],
    episodes: Sequence[EpisodeMetrics],
    config: dict[str, Any] | None = None,
) -> dict[str, Path]:
    """Write ``summary.json`` (config + aggregate + episodes), ``uavs.csv`` and
    ``episodes.csv`` into ``out_dir``; returns their paths by name."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = {
        "json": out / "summary.json",
        "uav_csv": out / "uavs.csv",
        "episode_csv": out / "episodes.csv",
    }
    doc = {
        "config": _jsonable(config or {}),
        "aggregate": summary,
        "episodes": [e.to_dict() for e in episodes],
    }
    atomic_write_text(paths["json"], json.dumps(doc, indent=2, allow_nan=False) + "\n")
    _write_csv(paths["uav_csv"], uav_rows(episodes))
    _write_csv(paths["episode_csv"], episode_rows(episodes))
    return paths


def _fmt_rate(iv: dict[str, Any]) -> str:
    if not iv or iv.get("n", 0) == 0 or iv.get("rate") is None:
        return "n/a"
    return (
        f"{100 * iv['rate']:.1f} % [{100 * iv['low']:.1f}, {100 * iv['high']:.1f}]"
        f"  ({iv['k']}/{iv['n']})"
    )


def _fmt_dist(st: dict[str, Any]) -> str:
    if not st or st.get("n", 0) == 0:
        return "n/a"

    def f(v: float | None) -> str:
        return "inf" if v is None else f"{v + 0.0:.1f}"

    return f"median {f(st['median'])}, worst {f(st['min'])}"


def format_table(summary: dict[str, Any], title: str = "") -> str:
    """A plain-text table of the aggregate (rates with 95 % Wilson intervals)."""
    rows = [
        ("episodes", str(summary["episodes"])),
        ("success (all arrive, no collision)", _fmt_rate(summary["success"])),
        ("success, strict (+5 m clearances)", _fmt_rate(summary["success_strict"])),
        ("episodes with a collision", _fmt_rate(summary["collision"])),
        ("UAV arrival", _fmt_rate(summary["uav_arrival"])),
        ("UAV collision", _fmt_rate(summary["uav_collision"])),
    ]
    for kind in ("ground", "building", "uav"):
        iv = summary.get(f"uav_collision_{kind}", {})
        if iv.get("k"):
            rows.append((f"  of which {kind}", _fmt_rate(iv)))
    rows += [
        ("closest UAV-UAV approach [m]", _fmt_dist(summary["min_uav_distance"])),
        ("closest wall approach [m]", _fmt_dist(summary["min_wall_clearance"])),
        ("lowest altitude AGL [m]", _fmt_dist(summary["min_agl"])),
    ]
    ttg = summary.get("time_to_goal", {})
    if ttg.get("n"):
        rows.append(
            (
                "time to final waypoint [s]",
                f"median {ttg['median']:.1f}, range {ttg['min']:.1f}-{ttg['max']:.1f}",
            )
        )
    tt = summary.get("task_time") or {}
    if tt:
        rows.append(
            (
                "mean time active per UAV [s]",
                ", ".join(f"{k} {v:.1f}" for k, v in tt.items() if v is not None),
            )
        )
    width = max(len(r[0]) for r in rows)
    lines = [title] if title else []
    lines += [f"{k:<{width}}  {v}" for k, v in rows]
    return "\n".join(lines)
