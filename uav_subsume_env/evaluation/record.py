"""One episode as arrays: the :class:`EpisodeRecord` that metrics and figures read.

Frames and units: positions ``p_n`` are NED metres (altitude ``h = -p_D``), times in
seconds, distances in metres, controls ``delta = [delta_e, delta_a, delta_r, delta_t]``
(rad, rad, rad, throttle in [0, 1]). Shapes: ``T`` samples, ``U`` UAVs, ``L`` guidance
layers, ``W`` waypoints.

A record holds sample ``k`` *after* substep ``k`` (``t[k]``); sample 0 may be the start
state. The interval ``(t[k-1], t[k]]`` is credited to sample ``k`` (see
:func:`uav_subsume_env.evaluation.metrics.uav_metrics`). Records are plain numpy and
save to / load from ``.npz``, so a figure can be redrawn without re-flying.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from uav_subsume_env._atomic import atomic_path
from uav_subsume_env.envs.core import CRASH_NAMES

__all__ = ["COLLISION_NAMES", "EpisodeRecord", "RecordBuilder"]

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

#: Collision kind code (``uav_subsume_env.world.COLLISION_*``, or the core's
#: ``CRASH_ENVELOPE``) -> name.
COLLISION_NAMES: dict[int, str] = dict(CRASH_NAMES)

# per-sample arrays (one row per recorded substep), then the per-episode ones
_SAMPLE_KEYS = (
    "t",
    "p_n",
    "alive",
    "arrived",
    "collision_kind",
    "uav_distance",
    "wall_clearance",
    "agl",
    "activity",
    "delta",
    "Va",
)
_ARRAYS = (*_SAMPLE_KEYS, "waypoints_n", "tops")


@dataclass(frozen=True)
class EpisodeRecord:
    """The logged trajectory of one episode of U UAVs.

    Attributes:
        t: (T,) sample times, s, increasing.
        p_n: (T, U, 3) positions, NED m.
        alive: (T, U) bool, still flying (neither crashed nor arrived).
        arrived: (T, U) bool, reached the final waypoint (stays True once set).
        collision_kind: (T, U) int8, ``world.COLLISION_*`` (0 until the UAV crashes,
            then its kind).
        uav_distance: (T, U) centre distance to the closest other live UAV, m
            (inf when there is none).
        wall_clearance: (T, U) horizontal distance to the closest real wall of a
            building taller than the UAV, m (inf when none; negative inside).
        agl: (T, U) height above the ground, m.
        activity: (T, U, L) bool, guidance layer ``layers[l]`` active.
        delta: (T, U, 4) controls ``[de, da, dr, dt]`` (rad, rad, rad, [0, 1]).
        Va: (T, U) airspeed, m/s (NaN when not logged).
        layers: the L guidance layer names, lowest priority first.
        agents: the U agent names.
        waypoints_n: (U, W, 3) or (W, 3) waypoints, NED m; the last is the goal.
        footprints: building footprints, each (k, 2) (N, E) m, for plots.
        tops: (B,) roof altitudes, m.
        scenario: scenario name.
        seed: episode seed.
        meta: free JSON-able extras (policy name, jitter, overrides...).
    """

    t: FloatArray
    p_n: FloatArray
    alive: BoolArray
    arrived: BoolArray
    collision_kind: NDArray[np.int8]
    uav_distance: FloatArray
    wall_clearance: FloatArray
    agl: FloatArray
    activity: BoolArray
    delta: FloatArray
    Va: FloatArray
    layers: tuple[str, ...]
    agents: tuple[str, ...]
    waypoints_n: FloatArray = field(default_factory=lambda: np.zeros((0, 3)))
    footprints: tuple[FloatArray, ...] = ()
    tops: FloatArray = field(default_factory=lambda: np.zeros(0))
    scenario: str = ""
    seed: int | None = None
    meta: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        t = np.asarray(self.t, dtype=np.float64)
        if t.ndim != 1 or len(t) == 0:
            raise ValueError(f"EpisodeRecord: t has shape {t.shape}, expected (T,)")
        T = len(t)
        p = np.asarray(self.p_n, dtype=np.float64)
        if p.ndim != 3 or p.shape[0] != T or p.shape[2] != 3:
            raise ValueError(
                f"EpisodeRecord: p_n has shape {p.shape}, expected ({T}, U, 3)"
            )
        U = p.shape[1]
        expect = {
            "alive": ((T, U), bool),
            "arrived": ((T, U), bool),
            "collision_kind": ((T, U), np.int8),
            "uav_distance": ((T, U), np.float64),
            "wall_clearance": ((T, U), np.float64),
            "agl": ((T, U), np.float64),
            "Va": ((T, U), np.float64),
        }
        for name, (shape, dtype) in expect.items():
            a = np.asarray(getattr(self, name), dtype=dtype)
            if a.shape != shape:
                raise ValueError(
                    f"EpisodeRecord: {name} has shape {a.shape}, expected {shape}"
                )
            object.__setattr__(self, name, a)
        act = np.asarray(self.activity, dtype=bool)
        if act.shape != (T, U, len(self.layers)):
            raise ValueError(
                f"EpisodeRecord: activity has shape {act.shape}, expected "
                f"({T}, {U}, {len(self.layers)}) for layers {self.layers}"
            )
        d = np.asarray(self.delta, dtype=np.float64)
        if d.shape != (T, U, 4):
            raise ValueError(
                f"EpisodeRecord: delta has shape {d.shape}, expected ({T}, {U}, 4)"
            )
        if len(self.agents) != U:
            raise ValueError(
                f"EpisodeRecord: {len(self.agents)} agent names for {U} UAVs"
            )
        object.__setattr__(self, "t", t)
        object.__setattr__(self, "p_n", p)
        object.__setattr__(self, "activity", act)
        object.__setattr__(self, "delta", d)
        object.__setattr__(self, "layers", tuple(self.layers))
        object.__setattr__(self, "agents", tuple(self.agents))
        object.__setattr__(
            self, "waypoints_n", np.asarray(self.waypoints_n, dtype=np.float64)
        )
        object.__setattr__(
            self,
            "footprints",
            tuple(np.asarray(f, dtype=np.float64) for f in self.footprints),
        )
        object.__setattr__(self, "tops", np.asarray(self.tops, dtype=np.float64))

    @property
    def n_uavs(self) -> int:
        """Number of UAVs U."""
        return self.p_n.shape[1]

    @property
    def goal_n(self) -> FloatArray:
        """(U, 3) final waypoint of each UAV, NED m (NaN when unknown)."""
        w = self.waypoints_n
        if w.size == 0:
            return np.full((self.n_uavs, 3), np.nan)
        last = w[..., -1, :]
        return np.broadcast_to(last, (self.n_uavs, 3)).copy()

    def save(self, path: str | Path) -> Path:
        """Write the record to ``path`` (``.npz``); returns the path."""
        path = Path(path)
        arrays = {k: np.asarray(getattr(self, k)) for k in _ARRAYS}
        for i, f in enumerate(self.footprints):
            arrays[f"footprint_{i}"] = f
        header = {
            "layers": list(self.layers),
            "agents": list(self.agents),
            "n_footprints": len(self.footprints),
            "scenario": self.scenario,
            "seed": self.seed,
            "meta": self.meta,
        }
        arrays["header"] = np.array(json.dumps(header))
        if path.suffix != ".npz":  # numpy's rule: the name gets .npz
            path = path.with_suffix(path.suffix + ".npz")
        with atomic_path(path) as tmp:
            np.savez_compressed(tmp, **arrays)
        return path

    @classmethod
    def load(cls, path: str | Path) -> EpisodeRecord:
        """Read a record written by :meth:`save`."""
        with np.load(Path(path), allow_pickle=False) as z:
            header = json.loads(str(z["header"]))
            kw = {k: z[k] for k in _ARRAYS}
            fps = tuple(z[f"footprint_{i}"] for i in range(header["n_footprints"]))
        return cls(
            **kw,
            layers=tuple(header["layers"]),
            agents=tuple(header["agents"]),
            footprints=fps,
            scenario=header["scenario"],
            seed=header["seed"],
            meta=header["meta"],
        )

    def replace(self, **changes: Any) -> EpisodeRecord:
        """A copy with some fields changed (``dataclasses.replace``)."""
        return dataclasses.replace(self, **changes)


class RecordBuilder:
    """Collects samples of a running episode and builds an :class:`EpisodeRecord`.

    Each :meth:`add` takes one sample of all U UAVs; arrays are copied. ``every``
    keeps every k-th sample for the stored trajectory, while the running minima used
    by the metrics (``uav_distance``, ``wall_clearance``, ``agl``) and the collision
    and arrival events are taken over *all* samples: a thinned record still has the
    exact closest approaches, folded into the kept sample that follows them. Task
    activity, path length and control effort are then sampled at the kept rate.
    """

    def __init__(self, n_uavs: int, layers: tuple[str, ...], every: int = 1) -> None:
        if every < 1:
            raise ValueError(f"every must be >= 1, got {every}")
        self.n_uavs = n_uavs
        self.layers = tuple(layers)
        self.every = int(every)
        self._rows: dict[str, list[np.ndarray]] = {k: [] for k in _SAMPLE_KEYS}
        self._count = 0
        self._pending: dict[str, np.ndarray] | None = None

    def add(
        self,
        t: float,
        p_n: FloatArray,
        alive: BoolArray,
        arrived: BoolArray,
        collision_kind: NDArray[np.integer],
        uav_distance: FloatArray,
        wall_clearance: FloatArray,
        agl: FloatArray,
        activity: BoolArray,
        delta: FloatArray,
        Va: FloatArray | None = None,
        force: bool = False,
    ) -> None:
        """Add one sample (shapes ``(U, ...)``); ``force`` keeps it in any case."""
        U = self.n_uavs
        s = {
            "t": np.float64(t),
            "p_n": np.array(p_n, dtype=np.float64).reshape(U, 3),
            "alive": np.array(alive, dtype=bool).reshape(U),
            "arrived": np.array(arrived, dtype=bool).reshape(U),
            "collision_kind": np.array(collision_kind, dtype=np.int8).reshape(U),
            "uav_distance": np.array(uav_distance, dtype=np.float64).reshape(U),
            "wall_clearance": np.array(wall_clearance, dtype=np.float64).reshape(U),
            "agl": np.array(agl, dtype=np.float64).reshape(U),
            "activity": np.array(activity, dtype=bool).reshape(U, len(self.layers)),
            "delta": np.array(delta, dtype=np.float64).reshape(U, 4),
            "Va": (
                np.full(U, np.nan)
                if Va is None
                else np.array(Va, dtype=np.float64).reshape(U)
            ),
        }
        if self._pending is not None:
            prev = self._pending
            # fold the skipped sample's extremes into this one (only while alive)
            for k in ("uav_distance", "wall_clearance", "agl"):
                s[k] = np.where(prev["alive"], np.fmin(prev[k], s[k]), s[k])
        keep = force or self._count % self.every == 0
        self._count += 1
        if keep:
            for k, v in s.items():
                self._rows[k].append(v)
            self._pending = None
        else:
            self._pending = s

    def __len__(self) -> int:
        return len(self._rows["t"])

    def build(self, agents: tuple[str, ...], **extra: Any) -> EpisodeRecord:
        """The record of all kept samples (the last sample is always kept)."""
        if self._pending is not None:
            for k, v in self._pending.items():
                self._rows[k].append(v)
            self._pending = None
        if not self._rows["t"]:
            raise ValueError("RecordBuilder: no samples")
        arrays = {k: np.stack(v) for k, v in self._rows.items()}
        return EpisodeRecord(**arrays, layers=self.layers, agents=agents, **extra)
