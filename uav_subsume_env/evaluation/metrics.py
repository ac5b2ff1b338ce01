"""Metrics of episodes, as pure functions of :class:`EpisodeRecord` (PHYSICS.md §7.3).

Per UAV and episode (:func:`uav_metrics`): arrival at the final waypoint and the time
to it, collision and its kind, the closest approaches (to another UAV, to a building
wall, to the ground), path length, control effort and the time each guidance layer was
active. Per episode (:func:`episode_metrics`): success as the paper states it (every
UAV arrives, no collision), and a strict success that adds PHYSICS.md §7.3's
thresholds. Over episodes (:func:`aggregate`): rates with 95 % Wilson intervals,
medians and worst cases.

Sample k of a record is the state after the interval ``(t[k-1], t[k]]``. A UAV is
*flying* during that interval when it was alive at ``t[k-1]`` (for k = 0: alive at
``t[0]``); minima, path length, effort and task time are taken over flying samples
only, so the sample at which a UAV crashes (or arrives) still counts, and frozen
samples after it do not.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .record import COLLISION_NAMES, EpisodeRecord

__all__ = [
    "SAFETY_LIMITS",
    "SafetyLimits",
    "UavMetrics",
    "EpisodeMetrics",
    "Interval",
    "wilson_interval",
    "uav_metrics",
    "episode_metrics",
    "aggregate",
]

FloatArray = NDArray[np.float64]

_Z95 = 1.959963984540054  # two-sided 95 % normal quantile


@dataclass(frozen=True, slots=True)
class SafetyLimits:
    """The paper's goals, used by the strict success test (PHYSICS.md §7.1, §7.3).

    Attributes:
        wall_clearance: keep this far from the closest obstacle, m (paper: 5 m).
        agl: keep this high above the ground, m (paper: 40 m; reported, not a
            success condition: success only needs AGL > 0).
        uav_distance: UAV-UAV centre distance to keep, m (§7.3: 5 m).
    """

    wall_clearance: float = 5.0
    agl: float = 40.0
    uav_distance: float = 5.0


SAFETY_LIMITS = SafetyLimits()


@dataclass(frozen=True, slots=True)
class Interval:
    """A proportion k/n with its two-sided confidence interval."""

    k: int
    n: int
    rate: float
    low: float
    high: float

    def __str__(self) -> str:
        if self.n == 0:
            return "n/a"
        return (
            f"{100 * self.rate:5.1f} % [{100 * self.low:5.1f}, {100 * self.high:5.1f}]"
            f" ({self.k}/{self.n})"
        )


def wilson_interval(k: int, n: int, z: float = _Z95) -> Interval:
    """Wilson score interval of a binomial proportion.

    Args:
        k: successes, 0 <= k <= n.
        n: trials (0 gives NaN bounds).
        z: normal quantile (1.96 for 95 %).

    Returns:
        :class:`Interval` with the rate k/n and its bounds, clipped to [0, 1].

    Example:
        >>> iv = wilson_interval(0, 50)
        >>> round(iv.low, 4), round(iv.high, 4)
        (0.0, 0.0713)
    """
    k, n = int(k), int(n)
    if n < 0 or not 0 <= k <= max(n, 0):
        raise ValueError(f"wilson_interval: need 0 <= k <= n, got k={k}, n={n}")
    if n == 0:
        return Interval(0, 0, math.nan, math.nan, math.nan)
    p = k / n
    z2 = z * z
    denom = 1.0 + z2 / n
    centre = (p + z2 / (2 * n)) / denom
    half = z / denom * math.sqrt(p * (1 - p) / n + z2 / (4 * n * n))
    low, high = max(0.0, centre - half), min(1.0, centre + half)
    # exact ends: the interval always contains 0 for k = 0 and 1 for k = n
    if k == 0:
        low = 0.0
    if k == n:
        high = 1.0
    return Interval(k, n, p, low, high)


@dataclass(frozen=True, slots=True)
class UavMetrics:
    """Metrics of one UAV in one episode (distances m, times s, angles rad).

    ``inf`` for a minimum means the quantity never applied (no other live UAV; no
    building taller than the UAV).
    """

    agent: str
    reached: bool
    time_to_goal: float  # s from t[0]; NaN if not reached
    collided: bool
    collision_kind: str  # "none", "ground", "building", "uav"
    collision_time: float  # s; NaN if none
    min_uav_distance: float
    min_wall_clearance: float
    min_agl: float
    path_length: float
    effort_surfaces: float  # mean of ||(de, da, dr)||, rad
    mean_throttle: float  # mean of dt in [0, 1]
    flight_time: float  # s flown (until crash, arrival or the end)
    task_time: dict[str, float] = field(default_factory=dict)  # s active per layer


@dataclass(frozen=True, slots=True)
class EpisodeMetrics:
    """Metrics of one episode: per-UAV metrics and the episode's verdicts."""

    seed: int | None
    scenario: str
    uavs: tuple[UavMetrics, ...]
    success: bool  # paper: every UAV reached the goal and none collided
    success_strict: bool  # and clearance, separation limits of SafetyLimits held
    any_collision: bool
    min_uav_distance: float
    min_wall_clearance: float
    min_agl: float
    duration: float  # s, t[-1] - t[0]
    meta: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        """A JSON-able dict (inf and NaN become ``None``)."""
        return _jsonable(asdict(self))


def _flying(alive: np.ndarray) -> np.ndarray:
    """(T, U) mask: the UAV flew the interval ending at sample k (alive at k-1)."""
    out = np.empty_like(alive)
    out[0] = alive[0]
    out[1:] = alive[:-1]
    return out


def _masked_min(x: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """(T, U) -> (U,) minimum over the mask (inf where empty; NaN ignored)."""
    x = np.where(mask & ~np.isnan(x), x, np.inf)
    return x.min(axis=0)


def uav_metrics(rec: EpisodeRecord) -> tuple[UavMetrics, ...]:
    """Per-UAV metrics of one episode.

    Args:
        rec: the episode.

    Returns:
        One :class:`UavMetrics` per UAV, in ``rec.agents`` order.
    """
    t = rec.t
    T, U = rec.alive.shape
    fly = _flying(rec.alive)  # (T, U)
    dt = np.diff(t, prepend=t[0])  # (T,) interval ending at sample k; 0 for k = 0
    w = dt[:, None] * fly  # (T, U) seconds flown in each interval

    reached_k = rec.arrived.any(axis=0)
    first_arr = np.argmax(rec.arrived, axis=0)
    t_goal = np.where(reached_k, t[first_arr] - t[0], np.nan)

    crashed = rec.collision_kind != 0  # (T, U)
    collided = crashed.any(axis=0)
    first_crash = np.argmax(crashed, axis=0)
    kind = rec.collision_kind[first_crash, np.arange(U)]
    t_crash = np.where(collided, t[first_crash] - t[0], np.nan)

    min_uav = _masked_min(rec.uav_distance, fly)
    min_wall = _masked_min(rec.wall_clearance, fly)
    min_agl = _masked_min(rec.agl, fly)

    step = np.linalg.norm(np.diff(rec.p_n, axis=0), axis=-1)  # (T-1, U)
    path = (step * fly[1:]).sum(axis=0) if T > 1 else np.zeros(U)

    n_fly = np.maximum(fly.sum(axis=0), 1)
    surf = np.linalg.norm(rec.delta[..., :3], axis=-1)  # (T, U)
    effort = (surf * fly).sum(axis=0) / n_fly
    thr = (rec.delta[..., 3] * fly).sum(axis=0) / n_fly
    task = np.einsum("tu,tul->ul", w, rec.activity.astype(np.float64))  # (U, L)
    flown = w.sum(axis=0)

    out = []
    for u in range(U):
        out.append(
            UavMetrics(
                agent=rec.agents[u],
                reached=bool(reached_k[u]),
                time_to_goal=float(t_goal[u]),
                collided=bool(collided[u]),
                collision_kind=COLLISION_NAMES.get(int(kind[u]), str(int(kind[u])))
                if collided[u]
                else "none",
                collision_time=float(t_crash[u]),
                min_uav_distance=float(min_uav[u]),
                min_wall_clearance=float(min_wall[u]),
                min_agl=float(min_agl[u]),
                path_length=float(path[u]),
                effort_surfaces=float(effort[u]),
                mean_throttle=float(thr[u]),
                flight_time=float(flown[u]),
                task_time={
                    name: float(task[u, i]) for i, name in enumerate(rec.layers)
                },
            )
        )
    return tuple(out)


def episode_metrics(
    rec: EpisodeRecord, limits: SafetyLimits = SAFETY_LIMITS
) -> EpisodeMetrics:
    """Metrics and verdicts of one episode.

    Args:
        rec: the episode.
        limits: thresholds of the strict success test.

    Returns:
        :class:`EpisodeMetrics`. ``success`` is the paper's test (every UAV reached
        the final waypoint, no collision); ``success_strict`` also needs wall
        clearance >= ``limits.wall_clearance``, UAV separation >=
        ``limits.uav_distance`` and AGL > 0 throughout.
    """
    uavs = uav_metrics(rec)
    all_reached = all(m.reached for m in uavs)
    any_coll = any(m.collided for m in uavs)
    mins = {
        k: min((getattr(m, k) for m in uavs), default=math.inf)
        for k in ("min_uav_distance", "min_wall_clearance", "min_agl")
    }
    success = all_reached and not any_coll
    strict = (
        success
        and mins["min_wall_clearance"] >= limits.wall_clearance
        and mins["min_uav_distance"] >= limits.uav_distance
        and mins["min_agl"] > 0.0
    )
    return EpisodeMetrics(
        seed=rec.seed,
        scenario=rec.scenario,
        uavs=uavs,
        success=bool(success),
        success_strict=bool(strict),
        any_collision=bool(any_coll),
        duration=float(rec.t[-1] - rec.t[0]),
        meta=dict(rec.meta),
        **mins,
    )


def _stats(x: Sequence[float]) -> dict[str, float | None]:
    a = np.asarray([v for v in x if v is not None and not math.isnan(v)], float)
    a_fin = a[np.isfinite(a)]
    if len(a) == 0:
        return {"median": None, "min": None, "max": None, "n": 0}
    return {
        "median": float(np.median(a)),
        "min": float(a.min()),
        "max": float(a.max()),
        "p05": float(np.percentile(a_fin, 5)) if len(a_fin) else None,
        "n": int(len(a)),
    }


def aggregate(episodes: Iterable[EpisodeMetrics], z: float = _Z95) -> dict[str, Any]:
    """Aggregate metrics over episodes.

    Args:
        episodes: per-episode metrics.
        z: normal quantile of the Wilson intervals (1.96: 95 %).

    Returns:
        A JSON-able dict: ``episodes``, ``uav_flights``; rates (each
        ``{k, n, rate, low, high}``) ``success``, ``success_strict``,
        ``collision`` (episodes with any collision), ``uav_arrival``,
        ``uav_collision`` and ``uav_collision_<kind>`` (per UAV flight);
        distance statistics (``median``, ``min`` = worst, ``max``, ``p05``) of the
        per-episode minima ``min_uav_distance``, ``min_wall_clearance``,
        ``min_agl``; ``time_to_goal``, ``path_length``, ``effort_surfaces`` over
        UAV flights; ``task_time`` mean seconds per layer.
    """
    eps = list(episodes)
    n = len(eps)
    flights = [u for e in eps for u in e.uavs]
    m = len(flights)

    def iv(k: int, nn: int) -> dict[str, float | int | None]:
        return _jsonable(asdict(wilson_interval(k, nn, z)))

    out: dict[str, Any] = {"episodes": n, "uav_flights": m}
    out["success"] = iv(sum(e.success for e in eps), n)
    out["success_strict"] = iv(sum(e.success_strict for e in eps), n)
    out["collision"] = iv(sum(e.any_collision for e in eps), n)
    out["uav_arrival"] = iv(sum(u.reached for u in flights), m)
    out["uav_collision"] = iv(sum(u.collided for u in flights), m)
    for kind in ("ground", "building", "uav"):
        out[f"uav_collision_{kind}"] = iv(
            sum(u.collision_kind == kind for u in flights), m
        )
    for key in ("min_uav_distance", "min_wall_clearance", "min_agl"):
        out[key] = _stats([getattr(e, key) for e in eps])
    for key in ("time_to_goal", "path_length", "effort_surfaces", "flight_time"):
        out[key] = _stats([getattr(u, key) for u in flights])
    layers = sorted({k for u in flights for k in u.task_time})
    out["task_time"] = {
        k: float(np.mean([u.task_time.get(k, 0.0) for u in flights])) if m else None
        for k in layers
    }
    out["seeds"] = [e.seed for e in eps]
    out["failed_seeds"] = [e.seed for e in eps if not e.success]
    return _jsonable(out)


def _jsonable(obj: Any) -> Any:
    """Replace inf/NaN by None and numpy scalars by Python ones, recursively."""
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.generic):
        obj = obj.item()
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj
