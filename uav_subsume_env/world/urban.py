"""Urban map: ground and buildings, with compiled geometric queries for many aircraft.

Frames and units (PHYSICS.md §1.1): positions ``p_n`` are NED metres, ``(..., 3)``; the
datum ground is the plane D = 0 and altitude is ``h = -p_D``. Horizontal coordinates are
``(N, E)`` pairs, written ``ne``. Buildings are vertical prisms (PHYSICS.md §6.3,
Remark 2): a simple footprint polygon (convex or not) or a circle, extruded from the
ground up to its roof altitude ``top``.

Closest points follow Remark 2: the closest point on a wall is taken at the aircraft's
own altitude (``p_o_D = p_D``), and it *slides* along a face (PHYSICS.md §6.3): on an
edge ``p_o_dot`` is the tangential part of the horizontal velocity, at a vertex it is
zero, on a circle of radius R at centre distance d it is ``(R/d)(I - r r^T) v_h``. Its
down component is ``v_D``, so ``c_dot = p_o_dot - v`` has a zero down component, as
Remark 2 asks.

Implementation. The map is packed once into ``MapArrays`` (``UrbanMap.arrays``): flat
building arrays (polygon edges with their owner, convex hulls for the separating-axis
test, circles, roof altitudes, bounding boxes), the ground height field and a uniform
2-D grid of building indices. Every query is a per-aircraft kernel compiled with Numba
(``*_k`` below; they allocate nothing and write their outputs into arrays passed in, so
the compiled driver of ``envs/core.py`` calls them inside its own loops), with the swept
collisions and the UAV queries per env (``(U, 3)`` arrays of one env). The public
``UrbanMap`` methods are thin wrappers: they validate and broadcast, flatten the leading
axes (``p_n`` may be ``(3,)``, ``(n, 3)`` or ``(E, U, 3)``), run one compiled loop over
the kernels and restore the shapes; pairwise UAV queries act on the last aircraft axis:
``(..., U, 3) -> (..., U, U)`` in [self, other] order.

Queries local to a region (inside a footprint, the detection box, a swept segment)
visit only the buildings of the grid cells that region overlaps; nearest-wall queries
loop over all buildings with a bounding-box early-out. Ties are broken as the numpy
engine did (lowest building index; polygons before circles for the closest wall;
ground, then buildings, then UAVs for the first collision), so results do not depend on
the grid.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from uav_subsume_env._jit import kernel, kernel_inline

__all__ = [
    "COLLISION_NONE",
    "COLLISION_GROUND",
    "COLLISION_BUILDING",
    "COLLISION_UAV",
    "Box",
    "Polygon",
    "Cylinder",
    "HeightField",
    "DetectionBox",
    "DetectionBoxParams",
    "MapArrays",
    "ClosestBuilding",
    "GroundInfo",
    "BuildingDetection",
    "UavDetection",
    "Collision",
    "UrbanMap",
    # per-aircraft kernels (compiled)
    "hf_height_k",
    "hf_gradient_k",
    "ground_height_k",
    "ground_gradient_k",
    "ground_normal_k",
    "height_above_ground_k",
    "ground_k",
    "inside_building_k",
    "closest_building_k",
    "building_point_k",
    "building_distance_3d_k",
    "wall_clearance_k",
    "detect_k",
    "detect_uavs_k",
    "min_uav_distance_k",
    "swept_ground_k",
    "swept_buildings_k",
    "swept_pair_k",
    "collisions_k",
    "collisions_envs_k",
]

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
BoolArray = NDArray[np.bool_]

COLLISION_NONE = 0
COLLISION_GROUND = 1
COLLISION_BUILDING = 2
COLLISION_UAV = 3

_EPS = 1e-12
_GRID_PAD = 1e-3  # m: building boxes and query regions are padded by this in the grid
_INLINE = "always"  # kernels are inlined into their callers (Numba IR); see below


def _frozen(a: ArrayLike, dtype: type = np.float64) -> NDArray:
    out = np.array(a, dtype=dtype)  # always a copy
    out.setflags(write=False)
    return out


def _ne_pair(a: ArrayLike, what: str) -> FloatArray:
    """``a`` as a finite (2,) float64 (N, E) pair, or a ValueError naming ``what``."""
    v = np.asarray(a, dtype=np.float64)
    if v.shape != (2,):
        raise ValueError(f"{what} must be an (N, E) pair, got shape {v.shape}")
    if not np.all(np.isfinite(v)):
        raise ValueError(f"{what} must be finite, got {v}")
    return v


# --------------------------------------------------------------------------------------
# Building shapes (inputs to UrbanMap)
# --------------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class Polygon:
    """A building with a simple polygon footprint (convex or not), extruded upward.

    Attributes:
        vertices_ne: (k, 2) footprint vertices (N, E) in metres, k >= 3, either
            orientation, not closed (the first vertex is not repeated).
        height: roof height above the ground at the footprint centroid, metres (> 0).
        name: optional label (e.g. a GeoJSON id).
    """

    vertices_ne: FloatArray
    height: float
    name: str = ""

    def __post_init__(self) -> None:
        v = np.asarray(self.vertices_ne, dtype=np.float64)
        if v.ndim != 2 or v.shape[1] != 2:
            raise ValueError(
                f"Polygon {self.name!r}: vertices_ne has shape {v.shape}, "
                "expected (k, 2)"
            )
        if not np.all(np.isfinite(v)):
            raise ValueError(f"Polygon {self.name!r}: non-finite vertex")
        if len(v) > 1 and np.allclose(v[0], v[-1]):
            v = v[:-1]
        # drop repeated consecutive vertices
        keep = np.linalg.norm(v - np.roll(v, 1, axis=0), axis=1) > 1e-9
        v = v[keep]
        if len(v) < 3:
            raise ValueError(f"Polygon {self.name!r}: needs >= 3 distinct vertices")
        if not (np.isfinite(self.height) and self.height > 0):
            raise ValueError(
                f"Polygon {self.name!r}: height must be > 0, got {self.height}"
            )
        if abs(_signed_area(v)) < 1e-6:
            raise ValueError(f"Polygon {self.name!r}: zero area")
        if not _is_simple(v):
            raise ValueError(f"Polygon {self.name!r}: footprint self-intersects")
        object.__setattr__(self, "vertices_ne", _frozen(v))
        object.__setattr__(self, "height", float(self.height))

    def to_polygon(self) -> Polygon:
        """Return itself (all footprints convert to polygons)."""
        return self


@dataclass(frozen=True, slots=True)
class Box:
    """A rectangular building: centre, half sizes, yaw and height.

    Attributes:
        center_ne: (2,) footprint centre (N, E), metres.
        half_size: (2,) half extents, metres: along the box's own first axis (N at
            yaw 0) and second axis (E at yaw 0).
        height: roof height above the ground at the centre, metres (> 0).
        yaw: rotation of the box axes from N toward E (like a heading), rad.
        name: optional label.
    """

    center_ne: FloatArray
    half_size: FloatArray
    height: float
    yaw: float = 0.0
    name: str = ""

    def __post_init__(self) -> None:
        c = _ne_pair(self.center_ne, f"Box {self.name!r}: center_ne")
        hs = _ne_pair(self.half_size, f"Box {self.name!r}: half_size")
        if not np.all(hs > 0):
            raise ValueError(f"Box {self.name!r}: half_size must be > 0, got {hs}")
        if not (math.isfinite(self.height) and self.height > 0):
            raise ValueError(
                f"Box {self.name!r}: height must be > 0, got {self.height}"
            )
        if not math.isfinite(self.yaw):
            raise ValueError(f"Box {self.name!r}: yaw must be finite, got {self.yaw}")
        object.__setattr__(self, "center_ne", _frozen(c))
        object.__setattr__(self, "half_size", _frozen(hs))
        object.__setattr__(self, "height", float(self.height))
        object.__setattr__(self, "yaw", float(self.yaw))

    def to_polygon(self) -> Polygon:
        """The box as a counter-clockwise (in N-E axes) 4-vertex polygon."""
        cy, sy = np.cos(self.yaw), np.sin(self.yaw)
        ax0 = np.array([cy, sy]) * self.half_size[0]
        ax1 = np.array([-sy, cy]) * self.half_size[1]
        c = self.center_ne
        v = np.stack([c - ax0 - ax1, c + ax0 - ax1, c + ax0 + ax1, c - ax0 + ax1])
        return Polygon(v, self.height, self.name)


@dataclass(frozen=True, slots=True)
class Cylinder:
    """A vertical circular cylinder (tower, chimney, pole).

    Attributes:
        center_ne: (2,) centre (N, E), metres.
        radius: metres (> 0).
        height: roof height above the ground at the centre, metres (> 0).
        name: optional label.
    """

    center_ne: FloatArray
    radius: float
    height: float
    name: str = ""

    def __post_init__(self) -> None:
        c = _ne_pair(self.center_ne, f"Cylinder {self.name!r}: center_ne")
        ok = all(math.isfinite(v) and v > 0 for v in (self.radius, self.height))
        if not ok:
            raise ValueError(
                f"Cylinder {self.name!r}: radius and height must be finite and > 0, "
                f"got {self.radius}, {self.height}"
            )
        object.__setattr__(self, "center_ne", _frozen(c))
        object.__setattr__(self, "radius", float(self.radius))
        object.__setattr__(self, "height", float(self.height))


Building = Polygon | Box | Cylinder


@dataclass(frozen=True, slots=True)
class HeightField:
    """Ground elevation on a regular (N, E) grid, bilinear between nodes.

    Attributes:
        origin_ne: (2,) (N, E) of node ``[0, 0]``, metres.
        spacing: (2,) node spacing along N and E, metres (> 0).
        elevation: (nN, nE) ground elevation above the datum (up positive), metres,
            ``elevation[i, j]`` at ``origin + (i dN, j dE)``. Outside the grid the edge
            value is held (clamped).
    """

    origin_ne: FloatArray
    spacing: FloatArray
    elevation: FloatArray

    def __post_init__(self) -> None:
        z = np.asarray(self.elevation, dtype=np.float64)
        if z.ndim != 2 or min(z.shape) < 2:
            raise ValueError(
                f"HeightField: elevation has shape {z.shape}, expected "
                "(nN >= 2, nE >= 2)"
            )
        if not np.all(np.isfinite(z)):
            raise ValueError("HeightField: elevation has non-finite values")
        sp = _ne_pair(self.spacing, "HeightField: spacing")
        if not np.all(sp > 0):
            raise ValueError(f"HeightField: spacing must be > 0, got {sp}")
        o = _ne_pair(self.origin_ne, "HeightField: origin_ne")
        object.__setattr__(self, "origin_ne", _frozen(o))
        object.__setattr__(self, "spacing", _frozen(sp))
        object.__setattr__(self, "elevation", _frozen(z))

    def height(self, ne: ArrayLike) -> FloatArray:
        """Elevation (m, up) at ``ne`` (..., 2) -> (...)."""
        q, lead = _as_ne(ne)
        out = np.empty(len(q))
        _hf_height_loop(self.origin_ne, self.spacing, self.elevation, q, out)
        return out.reshape(lead)

    def gradient(self, ne: ArrayLike) -> FloatArray:
        """Elevation gradient (dz/dN, dz/dE) at ``ne`` (..., 2) -> (..., 2).

        Zero along an axis outside the grid on that axis (the value is held there).
        """
        q, lead = _as_ne(ne)
        out = np.empty((len(q), 2))
        _hf_gradient_loop(self.origin_ne, self.spacing, self.elevation, q, out)
        return out.reshape(*lead, 2)


@dataclass(frozen=True, slots=True)
class DetectionBox:
    """Detection box fixed to the wind frame (PHYSICS.md §6.4).

    The box is ``x_w in [0, length]``, ``|y_w| <= half_width``,
    ``|z_w| <= half_height``.

    Attributes:
        length: L_box, metres ahead along x_w.
        half_width: W_box, metres either side.
        half_height: H_box, metres above and below (used for UAV spheres only; buildings
            use ``roof_margin``, Remark 2).
        inflate: footprint inflation r_clear, metres.
        roof_margin: a building counts only if its roof is above altitude minus this, m.
        descent_aware: descending, the altitude is that at the box's far end on the
            current flight path (issue 13: a UAV coming down after climbing over
            roofs saw the next roof only when it was too close to climb over it).
        speed_ref: m/s; when > 0 the box length is ``length x max(1, Va /
            speed_ref)`` for an aircraft at airspeed Va (the warning time of the
            design speed kept for a faster one; issue 13). 0: a fixed length.
    """

    length: float = 250.0
    half_width: float = 15.0
    half_height: float = 20.0
    inflate: float = 5.0
    roof_margin: float = 10.0
    descent_aware: bool = False
    speed_ref: float = 0.0

    def __post_init__(self) -> None:
        if not (self.length > 0 and self.half_width > 0 and self.half_height > 0):
            raise ValueError(
                "DetectionBox: length, half_width, half_height must be > 0"
            )
        if self.inflate < 0:
            raise ValueError("DetectionBox: inflate must be >= 0")
        if not (math.isfinite(self.speed_ref) and self.speed_ref >= 0):
            raise ValueError(
                f"DetectionBox: speed_ref must be >= 0 m/s, got {self.speed_ref!r}"
            )

    @property
    def params(self) -> DetectionBoxParams:
        """The box as a ``DetectionBoxParams`` of floats, for the compiled kernels."""
        return DetectionBoxParams(
            float(self.length),
            float(self.half_width),
            float(self.half_height),
            float(self.inflate),
            float(self.roof_margin),
            bool(self.descent_aware),
            float(self.speed_ref),
        )


class DetectionBoxParams(NamedTuple):
    """``DetectionBox`` fields as floats (the argument ``box`` of the kernels)."""

    length: float
    half_width: float
    half_height: float
    inflate: float
    roof_margin: float
    descent_aware: bool
    speed_ref: float


# --------------------------------------------------------------------------------------
# Query results
# --------------------------------------------------------------------------------------


class ClosestBuilding(NamedTuple):
    """Closest wall point per aircraft (Remark 2: at the aircraft's altitude).

    Attributes:
        p_o_n: (..., 3) closest wall point, NED m (``p_o_D = p_D``); ``p_n`` if none.
        p_o_dot_n: (..., 3) its sliding velocity, NED m/s (down component ``v_D``);
            zero if ``v_n`` was not given or there is no building.
        distance: (...) horizontal distance to the wall, m (inf if none). Measured to
            the wall also when inside the footprint; see ``inside``.
        index: (...) building index, -1 if none.
        inside: (...) bool, the aircraft is inside some footprint and below its roof.
        valid: (...) bool, ``index >= 0``.
    """

    p_o_n: FloatArray
    p_o_dot_n: FloatArray
    distance: FloatArray
    index: IntArray
    inside: BoolArray
    valid: BoolArray


class GroundInfo(NamedTuple):
    """Ground point per aircraft.

    Attributes:
        p_g_n: (..., 3) ground point, NED m (directly below, or the closest point when
            requested).
        h_agl: (...) height above the ground directly below, m (negative underground).
        p_g_dot_n: (..., 3) velocity of the ground point, NED m/s (for the point below:
            ``[v_N, v_E, -grad z . v_h]``, so ``h_dot = p_g_dot - v = [0, 0, -v_D]`` on
            flat ground).
        normal_n: (..., 3) unit ground normal pointing up (away from the ground), NED.
    """

    p_g_n: FloatArray
    h_agl: FloatArray
    p_g_dot_n: FloatArray
    normal_n: FloatArray


class BuildingDetection(NamedTuple):
    """Buildings in each aircraft's detection box, closest first, padded to K.

    Attributes:
        index: (..., K) building index, -1 for padding.
        p_o_n: (..., K, 3) closest wall point at the aircraft's altitude, NED m
            (``p_n`` for padding).
        p_o_dot_n: (..., K, 3) its sliding velocity, NED m/s (0 for padding).
        distance: (..., K) horizontal distance to the real wall, m (inf for padding).
        valid: (..., K) bool mask.
        count: (...) number of buildings detected (may exceed K; only K are returned).
    """

    index: IntArray
    p_o_n: FloatArray
    p_o_dot_n: FloatArray
    distance: FloatArray
    valid: BoolArray
    count: IntArray


class UavDetection(NamedTuple):
    """Other UAVs as obstacles, pairwise [self, other] over the last aircraft axis.

    Attributes:
        p_o_n: (..., n, n, 3) point of the other's protective sphere closest to self,
            NED m (3-D; guidance zeroes z, Remark 2).
        p_o_dot_n: (..., n, n, 3) its velocity, taken as ``v_other`` (PHYSICS.md §6.3).
        distance: (..., n, n) centre distance minus ``r_uav``, m (negative inside).
        centre_distance: (..., n, n) centre distance, m (inf on the diagonal).
        in_box: (..., n, n) bool, the sphere intersects self's detection box.
        valid: (..., n, n) bool, ``in_box or centre_distance < proximity``, both alive,
            never self.
    """

    p_o_n: FloatArray
    p_o_dot_n: FloatArray
    distance: FloatArray
    centre_distance: FloatArray
    in_box: BoolArray
    valid: BoolArray


class Collision(NamedTuple):
    """First collision of each aircraft within a substep.

    Attributes:
        kind: (...) int8, ``COLLISION_NONE`` / ``_GROUND`` / ``_BUILDING`` / ``_UAV``.
        other: (...) building index or other UAV index (last aircraft axis), else -1.
        t: (...) fraction of the substep at first contact, in [0, 1] (inf if none).
        p_hit_n: (..., 3) position at first contact, NED m (``p_n`` if none).
    """

    kind: NDArray[np.int8]
    other: IntArray
    t: FloatArray
    p_hit_n: FloatArray


# --------------------------------------------------------------------------------------
# Small geometry helpers (construction time)
# --------------------------------------------------------------------------------------


def _signed_area(v: FloatArray) -> float:
    x, y = v[:, 0], v[:, 1]
    return 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))


def _is_simple(v: FloatArray) -> bool:
    """True if no two non-adjacent edges of the closed polygon intersect."""
    k = len(v)
    if k <= 3:
        return True
    a, b = v, np.roll(v, -1, axis=0)
    d = b - a
    # pairwise (k, k) proper-or-touching intersection tests
    w = a[None, :, :] - a[:, None, :]  # a_j - a_i
    den = d[:, None, 0] * d[None, :, 1] - d[:, None, 1] * d[None, :, 0]
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (w[..., 0] * d[None, :, 1] - w[..., 1] * d[None, :, 0]) / den
        s = (w[..., 0] * d[:, None, 1] - w[..., 1] * d[:, None, 0]) / den
    hit = (np.abs(den) > 1e-12) & (t >= 0) & (t <= 1) & (s >= 0) & (s <= 1)
    i, j = np.meshgrid(np.arange(k), np.arange(k), indexing="ij")
    adjacent = (i == j) | (j == (i + 1) % k) | (i == (j + 1) % k)
    return not bool(np.any(hit & ~adjacent))


def _convex_hull(v: FloatArray) -> FloatArray:
    """Counter-clockwise (in N-E) convex hull by the monotone chain."""
    pts = np.unique(v, axis=0)
    pts = pts[np.lexsort((pts[:, 1], pts[:, 0]))]

    def cross(o, a, b):
        return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])

    lower: list = []
    for p in pts:
        while len(lower) >= 2 and cross(lower[-2], lower[-1], p) <= 0:
            lower.pop()
        lower.append(p)
    upper: list = []
    for p in pts[::-1]:
        while len(upper) >= 2 and cross(upper[-2], upper[-1], p) <= 0:
            upper.pop()
        upper.append(p)
    return np.array(lower[:-1] + upper[:-1])


def _as_points(p_n: ArrayLike, name: str = "p_n") -> tuple[FloatArray, tuple]:
    """``p_n`` as a C-contiguous writable (n, 3) float64 array, and its lead shape."""
    p = np.asarray(p_n, dtype=np.float64)
    if p.shape[-1:] != (3,):
        raise ValueError(f"{name} has shape {p.shape}, expected (..., 3)")
    if not np.all(np.isfinite(p)):
        raise ValueError(f"{name} has non-finite values")
    return _c(p.reshape(-1, 3)), p.shape[:-1]


def _as_ne(ne: ArrayLike) -> tuple[FloatArray, tuple]:
    q = np.asarray(ne, dtype=np.float64)
    if q.shape[-1:] != (2,):
        raise ValueError(f"ne has shape {q.shape}, expected (..., 2)")
    if not np.all(np.isfinite(q)):
        raise ValueError("ne has non-finite values")
    return _c(q.reshape(-1, 2)), q.shape[:-1]


def _c(a: NDArray) -> NDArray:
    """C-contiguous and writable (one compiled specialisation per dtype and rank)."""
    a = np.ascontiguousarray(a)
    return a if a.flags.writeable else a.copy()


def _like(a: ArrayLike | None, lead: tuple, dtype: type = np.float64) -> NDArray:
    """``a`` broadcast to ``(*lead, 3)`` as an (n, 3) array; zeros for ``None``."""
    if a is None:
        return np.zeros((math.prod(lead), 3), dtype=dtype)
    b = np.broadcast_to(np.asarray(a, dtype=dtype), (*lead, 3))
    return _c(b.reshape(-1, 3))


# --------------------------------------------------------------------------------------
# Packed map arrays
# --------------------------------------------------------------------------------------


class MapArrays(NamedTuple):
    """The map packed into flat read-only arrays: the argument ``m`` of every kernel.

    B buildings (index b as in ``UrbanMap.buildings``), m polygon edges, mh hull edges.
    Polygon b owns edges ``edge_start[b]:edge_start[b + 1]`` and hull edges
    ``hull_start[b]:hull_start[b + 1]`` (both empty for a circle). The grid has
    ``grid_nN x grid_nE`` square cells of side ``grid_cell`` from ``grid_origin``; cell
    ``c = i * grid_nE + j`` (i along N) lists the buildings whose padded bounding box
    overlaps it, ``cell_items[cell_start[c]:cell_start[c + 1]]`` (ascending), and
    building b covers cells ``b_cells[b] = [i0, j0, i1, j1]`` (inclusive).
    """

    n_buildings: int
    tops: FloatArray  # (B,) roof altitude above the datum, m (up)
    is_circle: BoolArray  # (B,) circle (Cylinder) footprint, else polygon
    bbox: FloatArray  # (B, 4) footprint box [N_min, E_min, N_max, E_max], m
    circle: FloatArray  # (B, 3) [c_N, c_E, R] of a circle (zeros for polygons)
    edge_start: IntArray  # (B + 1,)
    ea: FloatArray  # (m, 2) edge start a (N, E)
    ed: FloatArray  # (m, 2) edge vector d: the edge is a -> a + d
    einv: FloatArray  # (m,) 1 / max(|d|^2, 1e-12)
    eu: FloatArray  # (m, 2) unit direction d / |d|
    eslope: FloatArray  # (m,) dE/dN for the crossing-number test (0 where dN = 0)
    eowner: IntArray  # (m,) building index
    hull_start: IntArray  # (B + 1,)
    hv: FloatArray  # (mh, 2) convex-hull vertices (counter-clockwise in N-E)
    hn: FloatArray  # (mh, 2) outward unit normal of hull edge hv[k] -> hv[k + 1]
    hlo: FloatArray  # (mh,) min of the hull projected on hn
    hhi: FloatArray  # (mh,) max of the hull projected on hn
    has_ground: bool  # a height field (else flat ground at D = 0)
    g_origin: FloatArray  # (2,) height-field node [0, 0] (N, E), m
    g_spacing: FloatArray  # (2,) node spacing, m
    g_elevation: FloatArray  # (nN, nE) elevation (up), m (2 x 2 zeros when flat)
    grid_origin: FloatArray  # (2,) (N, E) of the grid's south-west corner, m
    grid_cell: float  # cell side, m
    grid_nN: int
    grid_nE: int
    cell_start: IntArray  # (grid_nN * grid_nE + 1,)
    cell_items: IntArray  # (sum of cell counts,) building indices
    b_cells: IntArray  # (B, 4) [i0, j0, i1, j1]
    cell_top: FloatArray  # (grid_nN * grid_nE,) highest roof listed in the cell (-inf)
    top_max: float  # highest roof of the map, m (-inf without buildings)
    bbox_all: FloatArray  # (4,) box of every footprint [N_min, E_min, N_max, E_max], m


def _grid_geometry(bbox: FloatArray) -> tuple[FloatArray, float, int, int]:
    """Origin, cell side and shape of a uniform grid over the padded building boxes.

    The cell side starts at the median building extent (at least 10 m), and grows until
    the grid has at most ``16 B + 64`` cells.
    """
    if len(bbox) == 0:
        return np.zeros(2), 1.0, 1, 1
    lo = bbox[:, :2].min(axis=0) - 2 * _GRID_PAD
    hi = bbox[:, 2:].max(axis=0) + 2 * _GRID_PAD
    ext = np.maximum(bbox[:, 2] - bbox[:, 0], bbox[:, 3] - bbox[:, 1])
    cell = max(float(np.median(ext)), 10.0)
    while True:
        shape = np.floor((hi - lo) / cell).astype(np.int64) + 1
        if shape[0] * shape[1] <= 16 * len(bbox) + 64:
            return lo, cell, int(shape[0]), int(shape[1])
        cell *= 1.5


def _pack(buildings: Sequence[Building], ground: HeightField | None) -> MapArrays:
    B = len(buildings)
    tops = np.empty(B)
    is_circle = np.zeros(B, dtype=bool)
    bbox = np.empty((B, 4))
    circle = np.zeros((B, 3))
    edge_start = np.zeros(B + 1, dtype=np.int64)
    hull_start = np.zeros(B + 1, dtype=np.int64)
    ea, ed, eowner, hv, hn, hlo, hhi = [], [], [], [], [], [], []
    for i, b in enumerate(buildings):
        if isinstance(b, Cylinder):
            cen = np.asarray(b.center_ne)
            is_circle[i] = True
            circle[i] = [cen[0], cen[1], b.radius]
            bbox[i] = [*(cen - b.radius), *(cen + b.radius)]
            edge_start[i + 1] = edge_start[i]
            hull_start[i + 1] = hull_start[i]
        elif isinstance(b, Box | Polygon):
            v = b.to_polygon().vertices_ne
            cen = v.mean(axis=0)
            bbox[i] = [*v.min(axis=0), *v.max(axis=0)]
            ea.append(v)
            ed.append(np.roll(v, -1, axis=0) - v)
            eowner.append(np.full(len(v), i))
            edge_start[i + 1] = edge_start[i] + len(v)
            h = _convex_hull(v)
            hd = np.roll(h, -1, axis=0) - h
            nrm = np.stack([hd[:, 1], -hd[:, 0]], axis=1)  # outward for CCW in N-E
            nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
            proj = nrm @ h.T  # (kh, kh)
            hv.append(h)
            hn.append(nrm)
            hlo.append(proj.min(axis=1))
            hhi.append(proj.max(axis=1))
            hull_start[i + 1] = hull_start[i] + len(h)
        else:
            raise TypeError(f"building {i}: unsupported type {type(b).__name__}")
        base = 0.0 if ground is None else float(ground.height(cen))
        tops[i] = base + b.height

    def cat(xs, shape):
        return _frozen(np.concatenate(xs) if xs else np.zeros(shape))

    ea_, ed_ = cat(ea, (0, 2)), cat(ed, (0, 2))
    len2 = np.sum(ed_**2, axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        slope = np.where(
            ed_[:, 0] != 0,
            ed_[:, 1] / np.where(ed_[:, 0] != 0, ed_[:, 0], 1.0),
            0.0,
        )
    # uniform grid of building indices
    g_lo, cell, nN, nE = _grid_geometry(bbox)
    b_cells = np.empty((B, 4), dtype=np.int64)
    if B:
        c0 = np.floor((bbox[:, :2] - _GRID_PAD - g_lo) / cell).astype(np.int64)
        c1 = np.floor((bbox[:, 2:] + _GRID_PAD - g_lo) / cell).astype(np.int64)
        b_cells[:, :2] = np.clip(c0, 0, [nN - 1, nE - 1])
        b_cells[:, 2:] = np.clip(c1, 0, [nN - 1, nE - 1])
    members: list[list[int]] = [[] for _ in range(nN * nE)]
    for b in range(B):
        i0, j0, i1, j1 = b_cells[b]
        for ci in range(i0, i1 + 1):
            for cj in range(j0, j1 + 1):
                members[ci * nE + cj].append(b)
    counts = np.array([len(c) for c in members], dtype=np.int64)
    cell_top = np.array([max((tops[b] for b in c), default=-np.inf) for c in members])
    cell_start = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
    items = [b for c in members for b in c]
    if ground is None:
        g_origin, g_spacing, g_elev = np.zeros(2), np.ones(2), np.zeros((2, 2))
    else:
        g_origin, g_spacing, g_elev = ground.origin_ne, ground.spacing, ground.elevation
    return MapArrays(
        n_buildings=B,
        tops=_frozen(tops),
        is_circle=_frozen(is_circle, np.bool_),
        bbox=_frozen(bbox),
        circle=_frozen(circle),
        edge_start=_frozen(edge_start, np.int64),
        ea=ea_,
        ed=ed_,
        einv=_frozen(1.0 / np.maximum(len2, _EPS)),
        eu=_frozen(ed_ / np.sqrt(np.maximum(len2, _EPS))[:, None]),
        eslope=_frozen(slope),
        eowner=_frozen(np.concatenate(eowner) if eowner else np.zeros(0), np.int64),
        hull_start=_frozen(hull_start, np.int64),
        hv=cat(hv, (0, 2)),
        hn=cat(hn, (0, 2)),
        hlo=cat(hlo, (0,)),
        hhi=cat(hhi, (0,)),
        has_ground=ground is not None,
        g_origin=_frozen(g_origin),
        g_spacing=_frozen(g_spacing),
        g_elevation=_frozen(g_elev),
        grid_origin=_frozen(g_lo),
        grid_cell=float(cell),
        grid_nN=nN,
        grid_nE=nE,
        cell_start=_frozen(cell_start, np.int64),
        cell_items=_frozen(items, np.int64),
        b_cells=_frozen(b_cells, np.int64),
        cell_top=_frozen(cell_top),
        top_max=float(tops.max()) if B else -math.inf,
        bbox_all=_frozen(
            np.concatenate([bbox[:, :2].min(axis=0), bbox[:, 2:].max(axis=0)])
            if B
            else np.array([math.inf, math.inf, -math.inf, -math.inf])
        ),
    )


# --------------------------------------------------------------------------------------
# Compiled kernels: ground
# --------------------------------------------------------------------------------------
# Per aircraft: p_n, v_n are (3,) views (NED m, m/s); outputs are written into the
# arrays passed last; scalars are returned. Nothing is allocated.
#
# Every kernel is ``inline="always"`` (``_INLINE``: inlined into its caller at Numba
# IR level). A non-inlined call passes the two dozen arrays of ``MapArrays`` (7 words
# each), and Numba's reference-count pruning leaves the incref/decref pairs around it:
# about 300 ns per call, more than the query itself, and far more under ``prange``
# where the threads contend for the same reference counts. The compiled loops below are
# ``_nrt=False`` (no reference counting at all; they allocate nothing): with it on, the
# pruning also fails once the inlined kernels write into views. That took ``detect``
# on the paper map from 0.70 to 0.13 us per aircraft, ``collisions`` from 0.57 to 0.13.


@kernel_inline
def _hf_cell(origin, spacing, z, N, E):
    """Bilinear cell of (N, E): node (i, j), fractions (fa, fb), unclipped (uN, uE)."""
    nN, nE = z.shape
    uN = (N - origin[0]) / spacing[0]  # position in cells
    uE = (E - origin[1]) / spacing[1]
    cN = min(max(uN, 0.0), nN - 1.0)  # clamped: the edge value is held outside
    cE = min(max(uE, 0.0), nE - 1.0)
    i = min(int(math.floor(cN)), nN - 2)
    j = min(int(math.floor(cE)), nE - 2)
    return i, j, cN - i, cE - j, uN, uE


@kernel_inline
def hf_height_k(origin, spacing, z, N, E):
    """Height-field elevation (m, up) at (N, E), bilinear between the nodes."""
    i, j, fa, fb, _, _ = _hf_cell(origin, spacing, z, N, E)
    return (
        (1 - fa) * (1 - fb) * z[i, j]
        + fa * (1 - fb) * z[i + 1, j]
        + (1 - fa) * fb * z[i, j + 1]
        + fa * fb * z[i + 1, j + 1]
    )


@kernel_inline
def hf_gradient_k(origin, spacing, z, N, E):
    """Elevation gradient (dz/dN, dz/dE) at (N, E); zero along an axis outside it."""
    i, j, fa, fb, uN, uE = _hf_cell(origin, spacing, z, N, E)
    nN, nE = z.shape
    gN = (1 - fb) * (z[i + 1, j] - z[i, j]) + fb * (z[i + 1, j + 1] - z[i, j + 1])
    gE = (1 - fa) * (z[i, j + 1] - z[i, j]) + fa * (z[i + 1, j + 1] - z[i + 1, j])
    gN = gN / spacing[0] if (uN >= 0 and uN <= nN - 1) else 0.0
    gE = gE / spacing[1] if (uE >= 0 and uE <= nE - 1) else 0.0
    return gN, gE


@kernel_inline
def ground_height_k(m, N, E):
    """Ground elevation (m, up) at (N, E): 0 on flat ground."""
    if not m.has_ground:
        return 0.0
    return hf_height_k(m.g_origin, m.g_spacing, m.g_elevation, N, E)


@kernel_inline
def ground_gradient_k(m, N, E):
    """Ground gradient (dz/dN, dz/dE) at (N, E)."""
    if not m.has_ground:
        return 0.0, 0.0
    return hf_gradient_k(m.g_origin, m.g_spacing, m.g_elevation, N, E)


@kernel_inline
def ground_normal_k(m, N, E, normal_n):
    """Upward unit ground normal in NED at (N, E) into ``normal_n`` (3,)."""
    if not m.has_ground:
        normal_n[0] = 0.0
        normal_n[1] = 0.0
        normal_n[2] = -1.0
        return
    gN, gE = ground_gradient_k(m, N, E)
    nrm = math.sqrt(gN * gN + gE * gE + 1.0)  # |[gN, gE, 1]|
    normal_n[0] = -gN / nrm
    normal_n[1] = -gE / nrm
    normal_n[2] = -1.0 / nrm


@kernel_inline
def height_above_ground_k(m, p_n):
    """AGL (m) above the ground directly below ``p_n``: h - z(N, E)."""
    if not m.has_ground:
        return -p_n[2]
    return -p_n[2] - ground_height_k(m, p_n[0], p_n[1])


@kernel
def ground_k(m, p_n, v_n, closest, p_g_n, p_g_dot_n, normal_n):
    """Ground point, its velocity and the normal (PHYSICS.md §6.6); returns the AGL.

    ``p_g_n`` is the point directly below (``closest``: for a height field, the
    closest ground point after 3 tangent-plane iterations, with the normal there);
    ``p_g_dot_n = [v_N, v_E, -grad z . v_h]`` is the velocity of the point below, so
    that ``h_dot = p_g_dot - v = [0, 0, -v_D]`` on flat ground.
    """
    N, E = p_n[0], p_n[1]
    z = ground_height_k(m, N, E)
    p_g_n[0] = N
    p_g_n[1] = E
    p_g_n[2] = -z
    ground_normal_k(m, N, E, normal_n)
    p_g_dot_n[0] = v_n[0]
    p_g_dot_n[1] = v_n[1]
    if not m.has_ground:
        p_g_dot_n[2] = 0.0
    else:
        gN, gE = ground_gradient_k(m, N, E)
        p_g_dot_n[2] = -(gN * v_n[0] + gE * v_n[1])  # -z_dot
        if closest:
            qN, qE, qD = N, E, -z
            for _ in range(3):
                ground_normal_k(m, qN, qE, normal_n)  # normal at q
                s = (
                    (p_n[0] - qN) * normal_n[0]
                    + (p_n[1] - qE) * normal_n[1]
                    + (p_n[2] - qD) * normal_n[2]
                )
                # foot of p on the tangent plane at q, then back onto the ground
                qN = p_n[0] - s * normal_n[0]
                qE = p_n[1] - s * normal_n[1]
                qD = -ground_height_k(m, qN, qE)
            p_g_n[0] = qN
            p_g_n[1] = qE
            p_g_n[2] = qD
            ground_normal_k(m, qN, qE, normal_n)
    return -p_n[2] - z


# --------------------------------------------------------------------------------------
# Compiled kernels: footprints, the grid, closest walls
# --------------------------------------------------------------------------------------


@kernel_inline
def _cell_range(m, N_lo, E_lo, N_hi, E_hi):
    """Grid cells [i0, i1] x [j0, j1] overlapped by a (padded) box; ok False if none."""
    g = m.grid_cell
    fN0 = (N_lo - _GRID_PAD - m.grid_origin[0]) / g
    fN1 = (N_hi + _GRID_PAD - m.grid_origin[0]) / g
    fE0 = (E_lo - _GRID_PAD - m.grid_origin[1]) / g
    fE1 = (E_hi + _GRID_PAD - m.grid_origin[1]) / g
    if not (fN1 >= 0.0 and fN0 < m.grid_nN and fE1 >= 0.0 and fE0 < m.grid_nE):
        return 0, -1, 0, -1, False
    i0 = int(max(fN0, 0.0))
    i1 = int(min(fN1, m.grid_nN - 1.0))
    j0 = int(max(fE0, 0.0))
    j1 = int(min(fE1, m.grid_nE - 1.0))
    return i0, i1, j0, j1, True


@kernel_inline
def _first_visit(m, b, ci, cj, i0, j0):
    """True in exactly one of the query's cells that building b covers."""
    return ci == max(i0, m.b_cells[b, 0]) and cj == max(j0, m.b_cells[b, 1])


@kernel_inline
def _in_footprint(m, b, qN, qE):
    """Horizontal point inside footprint b (crossing number, ray toward +E)."""
    if m.is_circle[b]:
        cN, cE, R = m.circle[b, 0], m.circle[b, 1], m.circle[b, 2]
        return (qN - cN) * (qN - cN) + (qE - cE) * (qE - cE) < R * R
    inside = False
    e0, e1 = m.edge_start[b], m.edge_start[b + 1]
    for e in range(e0, e1):
        aN, aE = m.ea[e, 0], m.ea[e, 1]
        bN = m.ea[e + 1 if e + 1 < e1 else e0, 0]  # the next vertex, exactly
        if ((aN > qN) != (bN > qN)) and (qE < aE + (qN - aN) * m.eslope[e]):
            inside = not inside
    return inside


@kernel_inline
def inside_building_k(m, p_n):
    """Whether ``p_n`` is inside a building: in a footprint and below its roof."""
    return -p_n[2] < roof_below_k(m, p_n[0], p_n[1])


@kernel_inline
def roof_below_k(m, qN, qE):
    """The highest roof [m, up] of the buildings whose footprint holds (qN, qE), or
    -inf (issue 13: the roof under an aircraft that climbed over a building is the
    ground that the ground layer keeps h_safe from)."""
    top = -math.inf
    i0, i1, j0, j1, ok = _cell_range(m, qN, qE, qN, qE)
    if not ok:
        return top
    for ci in range(i0, i1 + 1):
        for cj in range(j0, j1 + 1):
            c = ci * m.grid_nE + cj
            for s in range(m.cell_start[c], m.cell_start[c + 1]):
                b = m.cell_items[s]
                if not _first_visit(m, b, ci, cj, i0, j0):
                    continue
                if m.tops[b] > top and _in_footprint(m, b, qN, qE):
                    top = m.tops[b]
    return top


@kernel_inline
def _edge_point(m, e, qN, qE):
    """Clamped parameter t and squared distance from (qN, qE) to edge e."""
    dN = qN - m.ea[e, 0]
    dE = qE - m.ea[e, 1]
    t = (dN * m.ed[e, 0] + dE * m.ed[e, 1]) * m.einv[e]
    t = min(max(t, 0.0), 1.0)
    rN = dN - t * m.ed[e, 0]
    rE = dE - t * m.ed[e, 1]
    return t, rN * rN + rE * rE


@kernel_inline
def _edge_slide(m, e, t, vN, vE):
    """Wall point on edge e at t and its sliding velocity (§6.3): (pN, pE, pdN, pdE).

    On the edge (0 < t < 1) the point moves with the tangential velocity; at a vertex
    it stays.
    """
    uN, uE = m.eu[e, 0], m.eu[e, 1]
    vt = vN * uN + vE * uE if (t > 0.0 and t < 1.0) else 0.0
    return m.ea[e, 0] + t * m.ed[e, 0], m.ea[e, 1] + t * m.ed[e, 1], vt * uN, vt * uE


@kernel_inline
def _circle_slide(m, b, qN, qE, vN, vE):
    """Closest point of circle b and its velocity (R/d)(I - r r^T) v_h (§6.3).

    Returns (pN, pE, pdN, pdE, d) with d the centre distance; the direction is north
    at the centre.
    """
    cN, cE, R = m.circle[b, 0], m.circle[b, 1], m.circle[b, 2]
    rN = qN - cN
    rE = qE - cE
    d = math.sqrt(rN * rN + rE * rE)
    ds = max(d, 1e-9)
    if d > 1e-9:
        hN, hE = rN / ds, rE / ds
    else:
        hN, hE = 1.0, 0.0
    vr = vN * hN + vE * hE
    k = R / ds
    return cN + R * hN, cE + R * hE, k * (vN - vr * hN), k * (vE - vr * hE), d


@kernel_inline
def _building_point(m, b, qN, qE, vN, vE):
    """Closest wall point of building b: (distance, pN, pE, pdN, pdE), horizontal."""
    if m.is_circle[b]:
        pN, pE, pdN, pdE, d = _circle_slide(m, b, qN, qE, vN, vE)
        return abs(d - m.circle[b, 2]), pN, pE, pdN, pdE
    e0 = m.edge_start[b]
    best, be, bt = 0.0, e0, 0.0
    for e in range(e0, m.edge_start[b + 1]):
        t, d2 = _edge_point(m, e, qN, qE)
        if e == e0 or d2 < best:  # first edge attaining the minimum
            best, be, bt = d2, e, t
    pN, pE, pdN, pdE = _edge_slide(m, be, bt, vN, vE)
    return math.sqrt(best), pN, pE, pdN, pdE


@kernel_inline
def _box_d2(box, qN, qE):
    """Squared horizontal distance from (qN, qE) to ``box`` (4,) [N_min, E_min, N_max,
    E_max]."""
    dN = max(box[0] - qN, qN - box[2], 0.0)
    dE = max(box[1] - qE, qE - box[3], 0.0)
    return dN * dN + dE * dE


@kernel_inline
def _bbox_d2(m, b, qN, qE):
    """Squared horizontal distance from (qN, qE) to the bounding box of building b."""
    return _box_d2(m.bbox[b], qN, qE)


@kernel_inline
def _beyond(d, bound):
    """``d`` exceeds ``bound`` by more than the searches' tie tolerance: whatever lies
    at d cannot come closer than bound, nor tie with it."""
    return d > bound * (1.0 + 1e-8) + 1e-9


# Nearest-building searches visit the grid in square rings of cells around the query
# (ring r: the cells at Chebyshev distance r from the query's cell) and stop once no
# building outside the rings seen can come closer: a building none of whose cells is
# in the square of radius r lies farther than the square's edge (issue 14: the cost
# follows the buildings near the aircraft, not the map's size).


@kernel_inline
def _ring_start(m, qN, qE):
    """The query's cell (ci, cj), unclipped, and the first ring that meets the grid."""
    g = m.grid_cell
    ci = int(math.floor(max(min((qN - m.grid_origin[0]) / g, 1e15), -1e15)))
    cj = int(math.floor(max(min((qE - m.grid_origin[1]) / g, 1e15), -1e15)))
    r0 = max(0, ci - (m.grid_nN - 1), -ci, cj - (m.grid_nE - 1), -cj)
    return ci, cj, r0


@kernel_inline
def _ring_row(m, ci, cj, r, i):
    """The columns of grid row i in ring r around (ci, cj): ``range(ja, jb + 1, st)``
    (the whole clipped row on the ring's first and last rows, else its two ends;
    columns outside the grid still to be skipped)."""
    if i == ci - r or i == ci + r:
        return max(cj - r, 0), min(cj + r, m.grid_nE - 1), 1
    return cj - r, cj + r, 2 * r


@kernel_inline
def _ring_done(m, qN, qE, ci, cj, r, best_d2):
    """After rings 0..r: the grid is covered, or nothing outside can reach
    ``best_d2`` (squared horizontal distance, with the tie tolerance)."""
    if (
        ci - r <= 0
        and ci + r >= m.grid_nN - 1
        and cj - r <= 0
        and cj + r >= m.grid_nE - 1
    ):
        return True
    g, oN, oE = m.grid_cell, m.grid_origin[0], m.grid_origin[1]
    lb = min(
        qN - (oN + (ci - r) * g),
        oN + (ci + r + 1) * g - qN,
        qE - (oE + (cj - r) * g),
        oE + (cj + r + 1) * g - qE,
    )
    return lb > 0.0 and _beyond(lb * lb, best_d2)


@kernel
def _nearest_wall(m, qN, qE, h_min, d2_max):
    """Closest wall over the buildings whose roof is above ``h_min``, sought within
    the squared horizontal distance ``d2_max`` (``math.inf``: everywhere).

    Returns (d2, b, e, t): squared horizontal distance (inf if none), building (-1),
    edge (-1 for a circle) and the edge parameter. On ties, polygons come before
    circles, then the lower index (building, then edge) wins (the order of the numpy
    engine's argmin over [all edges, all circles]), whatever the visiting order.
    Exact when the closest wall is within ``d2_max``: pruning and rings use
    ``min(best, d2_max)``, which is ``best`` from the moment that wall is found, and
    nothing pruned before could come as close or tie; otherwise ``d2 > d2_max``
    (some farther wall, or inf: at once when the query is farther than that from
    ``m.bbox_all``).
    """
    best, bb, be, bt = math.inf, -1, -1, 0.0
    circ = False
    if not (m.top_max > h_min):  # no roof above h_min (or no buildings): none counts
        return best, bb, be, bt  # (the rings would visit every cell to find that)
    if d2_max < math.inf and _beyond(_box_d2(m.bbox_all, qN, qE), d2_max):
        # farther than d2_max from the box of every footprint: the rings would prune
        # every building on its own box (each lies in this one)
        return best, bb, be, bt
    ci, cj, r = _ring_start(m, qN, qE)
    while True:
        for i in range(max(ci - r, 0), min(ci + r, m.grid_nN - 1) + 1):
            ja, jb, st = _ring_row(m, ci, cj, r, i)
            for j in range(ja, jb + 1, st):
                c = i * m.grid_nE + j
                if j < 0 or j >= m.grid_nE or not (m.cell_top[c] > h_min):
                    continue
                for s in range(m.cell_start[c], m.cell_start[c + 1]):
                    b = m.cell_items[s]
                    if not (m.tops[b] > h_min):
                        continue
                    lim = min(best, d2_max)
                    if _beyond(_bbox_d2(m, b, qN, qE), lim):
                        continue  # cannot come closer, nor tie
                    if m.is_circle[b]:
                        rN = qN - m.circle[b, 0]
                        rE = qE - m.circle[b, 1]
                        dc = math.sqrt(rN * rN + rE * rE)
                        dd = (dc - m.circle[b, 2]) * (dc - m.circle[b, 2])
                        if dd < best or (dd == best and circ and b < bb):
                            best, bb, be, bt, circ = dd, b, -1, 0.0, True
                    else:
                        for e in range(m.edge_start[b], m.edge_start[b + 1]):
                            t, d2 = _edge_point(m, e, qN, qE)
                            if d2 < best or (
                                d2 == best and (circ or b < bb or (b == bb and e < be))
                            ):
                                best, bb, be, bt, circ = d2, b, e, t, False
        if _ring_done(m, qN, qE, ci, cj, r, min(best, d2_max)):
            break
        r += 1
    return best, bb, be, bt


@kernel
def closest_building_k(m, p_n, v_n, roof_margin, p_o_n, p_o_dot_n):
    """Closest point on any building wall at the aircraft's altitude (Remark 2).

    Only buildings whose roof is above ``h - roof_margin`` count (``math.inf``: all).
    Writes ``p_o_n`` (``p_n`` if none) and its sliding velocity ``p_o_dot_n`` (down
    component ``v_D``; pass zeros for ``v_n`` without velocities). Returns
    ``(distance, index)``: horizontal distance (inf) and building index (-1).
    """
    for k in range(3):
        p_o_n[k] = p_n[k]
    p_o_dot_n[0] = 0.0
    p_o_dot_n[1] = 0.0
    p_o_dot_n[2] = v_n[2]
    if m.n_buildings == 0:
        return math.inf, -1
    qN, qE = p_n[0], p_n[1]
    d2, b, e, t = _nearest_wall(m, qN, qE, -p_n[2] - roof_margin, math.inf)
    d = math.sqrt(d2)
    if not d < math.inf:
        return math.inf, -1
    if e >= 0:
        pN, pE, pdN, pdE = _edge_slide(m, e, t, v_n[0], v_n[1])
    else:
        pN, pE, pdN, pdE, _ = _circle_slide(m, b, qN, qE, v_n[0], v_n[1])
    p_o_n[0] = pN
    p_o_n[1] = pE
    p_o_dot_n[0] = pdN
    p_o_dot_n[1] = pdE
    return d, b


@kernel
def building_point_k(m, b, p_n, v_n, p_o_n, p_o_dot_n):
    """Closest wall point of the one building ``b`` (the latched obstacle).

    Writes ``p_o_n`` (``p_o_D = p_D``) and ``p_o_dot_n`` (``p_o_dot_D = v_D``);
    returns the horizontal distance. ``b`` must be in ``[0, n_buildings)``.
    """
    d, pN, pE, pdN, pdE = _building_point(m, b, p_n[0], p_n[1], v_n[0], v_n[1])
    p_o_n[0] = pN
    p_o_n[1] = pE
    p_o_n[2] = p_n[2]
    p_o_dot_n[0] = pdN
    p_o_dot_n[1] = pdE
    p_o_dot_n[2] = v_n[2]
    return d


@kernel
def building_distance_3d_k(m, p_n):
    """3-D distance to the closest building solid (walls and roofs, 0 inside).

    Returns ``(distance, index)``; ``(inf, -1)`` without buildings.
    """
    if m.n_buildings == 0:
        return math.inf, -1
    qN, qE, h = p_n[0], p_n[1], -p_n[2]
    best, bb = math.inf, -1
    ci, cj, r = _ring_start(m, qN, qE)
    while True:  # the rings of _nearest_wall; the horizontal distance bounds the 3-D
        for i in range(max(ci - r, 0), min(ci + r, m.grid_nN - 1) + 1):
            ja, jb, st = _ring_row(m, ci, cj, r, i)
            for j in range(ja, jb + 1, st):
                if j < 0 or j >= m.grid_nE:
                    continue
                c = i * m.grid_nE + j
                for s in range(m.cell_start[c], m.cell_start[c + 1]):
                    b = m.cell_items[s]
                    dz = max(h - m.tops[b], 0.0)
                    lb = math.hypot(math.sqrt(_bbox_d2(m, b, qN, qE)), dz)
                    if _beyond(lb, best):
                        continue  # cannot come closer, nor tie
                    if _in_footprint(m, b, qN, qE):
                        dh = 0.0
                    else:
                        dh = _building_point(m, b, qN, qE, 0.0, 0.0)[0]
                    d3 = math.hypot(dh, dz)
                    if d3 < best or (d3 == best and b < bb):
                        best, bb = d3, b
        if _ring_done(m, qN, qE, ci, cj, r, best * best):
            break
        r += 1
    if bb < 0:
        bb = 0  # all infinite (as numpy's argmin)
    return best, bb


@kernel
def wall_clearance_k(m, p_n, d_max):
    """PHYSICS.md §7.3: horizontal distance to the closest wall rising above ``p_n``.

    Negative (minus that distance) inside a building; inf when no roof is above.
    Outside buildings the wall is sought within ``d_max`` [m] only (``math.inf``:
    everywhere): exact when it is closer than ``d_max``, else some value >= ``d_max``
    (the bound has a relative slack of 1e-12, more than the rounding of its square),
    so that a margin ``max(0, 1 - d / d_max)`` is exact either way.
    """
    if m.n_buildings == 0:
        return math.inf
    inside = inside_building_k(m, p_n)
    d2_max = math.inf if inside else d_max * d_max * (1.0 + 1e-12)
    d2, _, _, _ = _nearest_wall(m, p_n[0], p_n[1], -p_n[2] - 0.0, d2_max)
    d = math.sqrt(d2)
    return -d if inside else d


# --------------------------------------------------------------------------------------
# Compiled kernels: detection box (PHYSICS.md §6.4)
# --------------------------------------------------------------------------------------


@kernel_inline
def _hull_in_box(m, b, qN, qE, uN, uE, wN, wE, L, W, r):
    """Separating-axis test of the box footprint against hull b inflated by r.

    The box is ``[0, L] x [-W, W]`` along (u, w) from q; every projection interval of
    the hull is widened by r. Axes: u, w, then the hull's edge normals.
    """
    pu_lo, pu_hi, pw_lo, pw_hi = math.inf, -math.inf, math.inf, -math.inf
    for k in range(m.hull_start[b], m.hull_start[b + 1]):
        rN = m.hv[k, 0] - qN
        rE = m.hv[k, 1] - qE
        pu = rN * uN + rE * uE
        pw = rN * wN + rE * wE
        pu_lo, pu_hi = min(pu_lo, pu), max(pu_hi, pu)
        pw_lo, pw_hi = min(pw_lo, pw), max(pw_hi, pw)
    if pu_lo > L + r or pu_hi < -r or pw_lo > W + r or pw_hi < -W - r:
        return False
    cN = qN + 0.5 * L * uN  # box centre
    cE = qE + 0.5 * L * uE
    for k in range(m.hull_start[b], m.hull_start[b + 1]):
        nN, nE = m.hn[k, 0], m.hn[k, 1]
        cp = cN * nN + cE * nE
        ext = 0.5 * L * abs(uN * nN + uE * nE) + W * abs(wN * nN + wE * nE)
        if cp - ext > m.hhi[k] + r or cp + ext < m.hlo[k] - r:
            return False
    return True


@kernel_inline
def _circle_in_box(m, b, qN, qE, uN, uE, wN, wE, L, W, r):
    """Exact test: circle b inflated by r meets the box footprint."""
    rN = m.circle[b, 0] - qN
    rE = m.circle[b, 1] - qE
    x = rN * uN + rE * uE
    y = rN * wN + rE * wE
    dx = max(max(-x, x - L), 0.0)
    dy = max(abs(y) - W, 0.0)
    return dx * dx + dy * dy <= (m.circle[b, 2] + r) * (m.circle[b, 2] + r)


@kernel_inline
def detect_k(m, box, p_n, x_w_n, v_n, Va, index, p_o_n, p_o_dot_n, distance):
    """Buildings in the detection box of one aircraft (§6.4), the K closest first.

    The box footprint is the rectangle from p of length L along the horizontal
    projection of ``x_w_n`` (north if vertical) and half-width W; a building counts if
    the separating-axis test finds it overlapping (hull inflated by ``box.inflate``;
    exact for circles) and its roof is above ``h - box.roof_margin``.

    Args:
        m: ``MapArrays``; box: ``DetectionBoxParams``; p_n, x_w_n, v_n: (3,) (zeros
            for ``v_n`` without velocities); Va: airspeed [m/s] (the box length
            with ``box.speed_ref``).
        index: (K,) out, building index, -1 for padding; p_o_n: (K, 3) out, closest
            wall point at the aircraft's altitude (``p_n`` for padding); p_o_dot_n:
            (K, 3) out, its sliding velocity (``[0, 0, v_D]`` for padding); distance:
            (K,) out, horizontal distance (inf for padding). Sorted by (distance,
            index).

    Returns:
        The number of buildings detected (may exceed K).
    """
    K = index.shape[0]
    for k in range(K):
        index[k] = -1
        distance[k] = math.inf
        for a in range(3):
            p_o_n[k, a] = p_n[a]
        p_o_dot_n[k, 0] = 0.0
        p_o_dot_n[k, 1] = 0.0
        p_o_dot_n[k, 2] = v_n[2]
    if m.n_buildings == 0:
        return 0
    # box axes: u along the horizontal x_w, w to its right (y_w of a level frame)
    x0, x1 = x_w_n[0], x_w_n[1]
    nu = math.sqrt(x0 * x0 + x1 * x1)
    if nu > 1e-9:
        uN, uE = x0 / max(nu, 1e-12), x1 / max(nu, 1e-12)
    else:
        uN, uE = 1.0, 0.0
    wN, wE = -uE, uN
    L, W, r = box.length, box.half_width, box.inflate
    if box.speed_ref > 0.0:
        L *= max(1.0, Va / box.speed_ref)
    qN, qE = p_n[0], p_n[1]
    h_min = -p_n[2] - box.roof_margin
    vh = math.sqrt(v_n[0] * v_n[0] + v_n[1] * v_n[1])
    if box.descent_aware and v_n[2] > 0.0:  # descending: the altitude at the box end
        h_min -= v_n[2] * L / max(vh, 1.0)
    # grid cells under the box grown by r on its own axes (contains every hit)
    cN, cE = qN + 0.5 * L * uN, qE + 0.5 * L * uE
    eN = (0.5 * L + r) * abs(uN) + (W + r) * abs(wN)
    eE = (0.5 * L + r) * abs(uE) + (W + r) * abs(wE)
    i0, i1, j0, j1, ok = _cell_range(m, cN - eN, cE - eE, cN + eN, cE + eE)
    if not ok:
        return 0
    count = 0
    for ci in range(i0, i1 + 1):
        for cj in range(j0, j1 + 1):
            c = ci * m.grid_nE + cj
            for s in range(m.cell_start[c], m.cell_start[c + 1]):
                b = m.cell_items[s]
                if not _first_visit(m, b, ci, cj, i0, j0):
                    continue
                if not (m.tops[b] > h_min):
                    continue
                if m.is_circle[b]:
                    hit = _circle_in_box(m, b, qN, qE, uN, uE, wN, wE, L, W, r)
                else:
                    hit = _hull_in_box(m, b, qN, qE, uN, uE, wN, wE, L, W, r)
                if not hit:
                    continue
                count += 1
                if K == 0:
                    continue
                d, pN, pE, pdN, pdE = _building_point(m, b, qN, qE, v_n[0], v_n[1])
                k = K - 1
                if not (d < distance[k] or (d == distance[k] and b < index[k])):
                    continue
                # insertion into the sorted slots, dropping the last
                while k > 0 and (
                    d < distance[k - 1] or (d == distance[k - 1] and b < index[k - 1])
                ):
                    index[k] = index[k - 1]
                    distance[k] = distance[k - 1]
                    for a in range(3):
                        p_o_n[k, a] = p_o_n[k - 1, a]
                        p_o_dot_n[k, a] = p_o_dot_n[k - 1, a]
                    k -= 1
                index[k] = b
                distance[k] = d
                p_o_n[k, 0] = pN
                p_o_n[k, 1] = pE
                p_o_n[k, 2] = p_n[2]
                p_o_dot_n[k, 0] = pdN
                p_o_dot_n[k, 1] = pdE
                p_o_dot_n[k, 2] = v_n[2]
    return count


# --------------------------------------------------------------------------------------
# Compiled kernels: other UAVs, one env ((U, 3) arrays)
# --------------------------------------------------------------------------------------


@kernel
def detect_uavs_k(
    p_n,
    v_n,
    x_w_n,
    y_w_n,
    use_y_w,
    alive,
    i,
    box,
    r_uav,
    proximity,
    p_o_n,
    p_o_dot_n,
    distance,
    centre_distance,
    in_box,
    valid,
):
    """Other UAVs of one env as obstacles for aircraft i (§6.4), row i of [self, other].

    The 3-D box is ``x_w in [0, L]``, ``|y_w| <= W``, ``|z_w| <= H`` from ``p_n[i]``.
    Without ``use_y_w`` the box is the wings-level wind frame (y_w horizontal, to the
    right of x_w); else ``y_w_n[i]`` (made orthogonal to x_w) rolls it.

    Args:
        p_n, v_n, x_w_n, y_w_n: (U, 3) positions, velocities, wind-frame axes of the
            env (``y_w_n`` read only with ``use_y_w``); alive: (U,) bool; i: self;
            box: ``DetectionBoxParams``; r_uav: protective-sphere radius, m;
            proximity: omnidirectional detection radius on centre distance, m.
        p_o_n: (U, 3) out, the point of other j's sphere closest to self;
            p_o_dot_n: (U, 3) out, ``v_n[j]``; distance: (U,) out, centre distance
            minus r_uav; centre_distance: (U,) out (inf for j = i); in_box: (U,) out,
            the sphere meets the box (both alive); valid: (U,) out,
            ``in_box or centre_distance < proximity``, both alive, never self.
    """
    U = p_n.shape[0]
    x0, x1, x2 = x_w_n[i, 0], x_w_n[i, 1], x_w_n[i, 2]
    nx = max(math.sqrt(x0 * x0 + x1 * x1 + x2 * x2), 1e-12)
    x0, x1, x2 = x0 / nx, x1 / nx, x2 / nx
    if not use_y_w:
        ny = math.sqrt(x1 * x1 + x0 * x0)  # |(-x1, x0, 0)|
        if ny > 1e-9:
            sy = max(ny, 1e-12)
            y0, y1 = -x1 / sy, x0 / sy
        else:
            y0, y1 = 0.0, 1.0
        y2 = 0.0
    else:
        y0, y1, y2 = y_w_n[i, 0], y_w_n[i, 1], y_w_n[i, 2]
        s = y0 * x0 + y1 * x1 + y2 * x2
        y0, y1, y2 = y0 - s * x0, y1 - s * x1, y2 - s * x2
        ny = max(math.sqrt(y0 * y0 + y1 * y1 + y2 * y2), 1e-12)
        y0, y1, y2 = y0 / ny, y1 / ny, y2 / ny
    z0 = x1 * y2 - x2 * y1  # z_w = x_w x y_w
    z1 = x2 * y0 - x0 * y2
    z2 = x0 * y1 - x1 * y0
    L, W, H = box.length, box.half_width, box.half_height
    for j in range(U):
        r0 = p_n[j, 0] - p_n[i, 0]  # other - self
        r1 = p_n[j, 1] - p_n[i, 1]
        r2 = p_n[j, 2] - p_n[i, 2]
        dc = math.sqrt(r0 * r0 + r1 * r1 + r2 * r2) if j != i else math.inf
        x = r0 * x0 + r1 * x1 + r2 * x2
        y = r0 * y0 + r1 * y1 + r2 * y2
        z = r0 * z0 + r1 * z1 + r2 * z2
        dx = max(max(-x, x - L), 0.0)
        dy = max(abs(y) - W, 0.0)
        dz = max(abs(z) - H, 0.0)
        inb = dx * dx + dy * dy + dz * dz <= r_uav * r_uav and j != i
        pair = alive[i] and alive[j] and j != i
        in_box[j] = inb and pair
        valid[j] = (inb or dc < proximity) and pair
        k = r_uav / (max(dc, 1e-9) if dc < math.inf else 1.0)
        p_o_n[j, 0] = p_n[j, 0] - k * r0
        p_o_n[j, 1] = p_n[j, 1] - k * r1
        p_o_n[j, 2] = p_n[j, 2] - k * r2
        for a in range(3):
            p_o_dot_n[j, a] = v_n[j, a]
        distance[j] = dc - r_uav
        centre_distance[j] = dc


@kernel
def min_uav_distance_k(p_n, alive, i):
    """Centre distance (m) from aircraft i to the closest other alive one of its env.

    ``p_n`` (U, 3), ``alive`` (U,); inf if there is none or i is dead.
    """
    best = math.inf
    if not alive[i]:
        return best
    for j in range(p_n.shape[0]):
        if j == i or not alive[j]:
            continue
        r0 = p_n[j, 0] - p_n[i, 0]
        r1 = p_n[j, 1] - p_n[i, 1]
        r2 = p_n[j, 2] - p_n[i, 2]
        best = min(best, r0 * r0 + r1 * r1 + r2 * r2)
    return math.sqrt(best)


# --------------------------------------------------------------------------------------
# Compiled kernels: swept collisions
# --------------------------------------------------------------------------------------


@kernel
def swept_ground_k(m, p0_n, p1_n):
    """Fraction of the substep p0 -> p1 at which the AGL reaches 0 (inf if it doesn't).

    0 if the aircraft starts at or below the ground and ends there.
    """
    g0 = height_above_ground_k(m, p0_n)
    g1 = height_above_ground_k(m, p1_n)
    if not g1 <= 0:
        return math.inf
    t = g0 / (g0 - g1) if g0 > 0 else 0.0
    return min(max(t, 0.0), 1.0)


@kernel_inline
def _earlier(t, c, b, bt, bc, bb):
    """(t, category, building) before (bt, bc, bb), lexicographically."""
    return t < bt or (t == bt and (c < bc or (c == bc and b < bb)))


@kernel_inline
def swept_buildings_k(m, p0_n, p1_n):
    """First building entry of the point segment p0 -> p1: ``(t, index)``.

    Events: a wall crossed below the roof, a descent through a roof, ending inside a
    footprint below its roof (t = 1), for a circle also starting inside (t = 0).
    ``(inf, -1)`` if none. Ties: the numpy engine's order (polygon walls, roofs, ends,
    then circles; lower index first).
    """
    q0N, q0E, h0 = p0_n[0], p0_n[1], -p0_n[2]
    q1N, q1E, h1 = p1_n[0], p1_n[1], -p1_n[2]
    sN = q1N - q0N
    sE = q1E - q0E
    dh = h0 - h1
    bt, bc, bb = math.inf, 4, -1
    if m.n_buildings == 0:
        return bt, bb
    i0, i1, j0, j1, ok = _cell_range(
        m, min(q0N, q1N), min(q0E, q1E), max(q0N, q1N), max(q0E, q1E)
    )
    if not ok:
        return bt, bb
    for ci in range(i0, i1 + 1):
        for cj in range(j0, j1 + 1):
            c = ci * m.grid_nE + cj
            for s in range(m.cell_start[c], m.cell_start[c + 1]):
                b = m.cell_items[s]
                if not _first_visit(m, b, ci, cj, i0, j0):
                    continue
                top = m.tops[b]
                through = h0 >= top and h1 < top  # descends through the roof level
                tr = (h0 - top) / dh if through else 0.0
                qrN = q0N + tr * sN  # horizontal point there
                qrE = q0E + tr * sE
                if m.is_circle[b]:
                    cN, cE, R = m.circle[b, 0], m.circle[b, 1], m.circle[b, 2]
                    wN = q0N - cN
                    wE = q0E - cE
                    A = sN * sN + sE * sE
                    Bq = 2.0 * (wN * sN + wE * sE)
                    C = (wN * wN + wE * wE) - R * R
                    disc = Bq * Bq - 4 * A * C
                    sq = math.sqrt(max(disc, 0.0))
                    t1 = (-Bq - sq) / (2 * A) if A > 1e-12 else math.inf
                    if C <= 0:
                        t1 = 0.0  # starts inside the footprint
                    tw = math.inf
                    if (
                        disc >= 0
                        and t1 >= 0
                        and t1 <= 1
                        and (h0 + t1 * (h1 - h0)) < top
                    ):
                        tw = t1
                    if through and (
                        (qrN - cN) * (qrN - cN) + (qrE - cE) * (qrE - cE) <= R * R
                    ):
                        tw = min(tw, tr)
                    if (q1N - cN) * (q1N - cN) + (q1E - cE) * (q1E - cE) < R * R and (
                        h1 < top
                    ):
                        tw = min(tw, 1.0)
                    if tw < math.inf and _earlier(tw, 3, b, bt, bc, bb):
                        bt, bc, bb = tw, 3, b
                    continue
                # polygon walls: q0 + t s = a + u d with t, u in [0, 1], below the roof
                tw = math.inf
                for e in range(m.edge_start[b], m.edge_start[b + 1]):
                    dN, dE = m.ed[e, 0], m.ed[e, 1]
                    den = sN * dE - sE * dN
                    if not abs(den) > 1e-12:
                        continue
                    wN = m.ea[e, 0] - q0N
                    wE = m.ea[e, 1] - q0E
                    t = (wN * dE - wE * dN) / den
                    u = (wN * sE - wE * sN) / den
                    if (
                        t >= 0
                        and t <= 1
                        and u >= 0
                        and u <= 1
                        and (h0 + t * (h1 - h0)) < top
                    ):
                        tw = min(tw, t)
                if tw < math.inf and _earlier(tw, 0, b, bt, bc, bb):
                    bt, bc, bb = tw, 0, b
                if through and _in_footprint(m, b, qrN, qrE):
                    if _earlier(tr, 1, b, bt, bc, bb):
                        bt, bc, bb = tr, 1, b
                if h1 < top and _in_footprint(m, b, q1N, q1E):
                    if _earlier(1.0, 2, b, bt, bc, bb):
                        bt, bc, bb = 1.0, 2, b
    return bt, bb


@kernel
def swept_pair_k(p0_n, p1_n, i, j, dmin):
    """First time in [0, 1] at which aircraft i and j come closer than dmin (their
    relative position moving linearly over the substep), inf if they do not.

    The roots of ``|r + t d|^2 = dmin^2``: ``A t^2 + B t + C = 0`` with ``A = |d|^2``,
    ``B = 2 r.d``, ``C = |r|^2 - dmin^2``; 0 if already closer (C < 0). Symmetric in
    i and j bit for bit (r and d change sign exactly). No root is sought where none
    can lie in [0, 1]: apart (C > 0) and not closing (B >= 0), or the line of the
    relative motion passing farther than dmin (discriminant < 0).
    """
    r0 = p0_n[i, 0] - p0_n[j, 0]  # i - j at the start
    r1 = p0_n[i, 1] - p0_n[j, 1]
    r2 = p0_n[i, 2] - p0_n[j, 2]
    d0 = (p1_n[i, 0] - p1_n[j, 0]) - r0  # its change over the substep
    d1 = (p1_n[i, 1] - p1_n[j, 1]) - r1
    d2 = (p1_n[i, 2] - p1_n[j, 2]) - r2
    A = d0 * d0 + d1 * d1 + d2 * d2
    Bq = 2.0 * (r0 * d0 + r1 * d1 + r2 * d2)
    C = (r0 * r0 + r1 * r1 + r2 * r2) - dmin * dmin
    if C < 0:
        return 0.0  # already closer than dmin
    disc = Bq * Bq - 4 * A * C
    if not (A > 0 and disc >= 0) or (C > 0 and Bq >= 0):
        return math.inf  # (C > 0, B >= 0: both roots below 0)
    t1 = (-Bq - math.sqrt(disc)) / (2 * A)
    if t1 >= 0 and t1 <= 1:
        return t1
    return math.inf


@kernel_inline
def collisions_k(m, p0_n, p1_n, alive, dmin, uavs, kind, other, t, p_hit_n):
    """First collision of each aircraft of one env within a substep.

    Aircraft are points for the ground and the buildings (swept segments
    ``p0_n[u] -> p1_n[u]``); UAV pairs collide when their centres come closer than
    ``dmin = 2 r_uav_collision`` (with ``uavs``; each pair is solved once,
    :func:`swept_pair_k`, and an aircraft keeps the lowest other index on ties). The
    earliest event wins; on a tie ground, then buildings, then UAVs.

    Args:
        m: ``MapArrays``; p0_n, p1_n: (U, 3); alive: (U,) bool (dead aircraft neither
            collide nor are hit); dmin: m; uavs: bool.
        kind: (U,) int8 out, ``COLLISION_*``; other: (U,) out, building or UAV index,
            else -1; t: (U,) out, fraction of the substep at contact (inf if none);
            p_hit_n: (U, 3) out, ``p0 + t (p1 - p0)`` (t = 1 if none).
    """
    U = p0_n.shape[0]
    for u in range(U):  # t, other: first the earliest UAV contact of each
        t[u] = math.inf
        other[u] = -1
    if uavs:  # each pair once; the others of u come in ascending order
        for u in range(U):
            if not alive[u]:
                continue
            for j in range(u + 1, U):
                if not alive[j]:
                    continue
                tp = swept_pair_k(p0_n, p1_n, u, j, dmin)
                if tp < t[u]:
                    t[u], other[u] = tp, j
                if tp < t[j]:
                    t[j], other[j] = tp, u
    for u in range(U):
        tu, iu = t[u], other[u]
        tk, kk, ok = math.inf, COLLISION_NONE, -1
        if alive[u]:
            tg = swept_ground_k(m, p0_n[u], p1_n[u])
            if tg < tk:
                tk, kk = tg, COLLISION_GROUND
            tb, ib = swept_buildings_k(m, p0_n[u], p1_n[u])
            if tb < tk:
                tk, kk, ok = tb, COLLISION_BUILDING, ib
            if tu < tk:
                tk, kk, ok = tu, COLLISION_UAV, iu
        kind[u] = kk
        other[u] = ok
        t[u] = tk
        tt = tk if tk < math.inf else 1.0
        for a in range(3):
            p_hit_n[u, a] = p0_n[u, a] + tt * (p1_n[u, a] - p0_n[u, a])


@kernel
def collisions_envs_k(
    m, e_start, e_stop, U, p0_n, p1_n, alive, dmin, uavs, kind, other, t, p_hit_n
):  # fmt: skip
    """:func:`collisions_k` of envs [e_start, e_stop), each of U aircraft: rows
    ``e U .. (e + 1) U`` of the n-first arrays (p0_n, p1_n (n, 3) or views; alive,
    kind, other, t (n,); p_hit_n (n, 3)). One out-of-line call for many envs (the map's
    arrays are passed once, not once per env)."""
    for e in range(e_start, e_stop):
        sl = slice(e * U, (e + 1) * U)
        collisions_k(
            m, p0_n[sl], p1_n[sl], alive[sl], dmin, uavs, kind[sl], other[sl], t[sl],
            p_hit_n[sl],
        )  # fmt: skip


# --------------------------------------------------------------------------------------
# Compiled loops behind the public API (one call per query)
# --------------------------------------------------------------------------------------


@kernel
def _hf_height_loop(origin, spacing, z, ne, out):
    for k in range(ne.shape[0]):
        out[k] = hf_height_k(origin, spacing, z, ne[k, 0], ne[k, 1])


@kernel
def _hf_gradient_loop(origin, spacing, z, ne, out):
    for k in range(ne.shape[0]):
        out[k, 0], out[k, 1] = hf_gradient_k(origin, spacing, z, ne[k, 0], ne[k, 1])


@kernel
def _ground_height_loop(m, ne, out):
    for k in range(ne.shape[0]):
        out[k] = ground_height_k(m, ne[k, 0], ne[k, 1])


@kernel
def _ground_normal_loop(m, ne, out):
    for k in range(ne.shape[0]):
        ground_normal_k(m, ne[k, 0], ne[k, 1], out[k])


@kernel
def _hag_loop(m, p, out):
    for k in range(p.shape[0]):
        out[k] = height_above_ground_k(m, p[k])


@kernel
def _ground_loop(m, p, v, closest, p_g, h_agl, p_g_dot, normal):
    for k in range(p.shape[0]):
        h_agl[k] = ground_k(m, p[k], v[k], closest, p_g[k], p_g_dot[k], normal[k])


@kernel
def _inside_loop(m, p, out):
    for k in range(p.shape[0]):
        out[k] = inside_building_k(m, p[k])


@kernel
def _closest_loop(m, p, v, roof_margin, p_o, p_o_dot, dist, index, inside):
    for k in range(p.shape[0]):
        dist[k], index[k] = closest_building_k(
            m, p[k], v[k], roof_margin, p_o[k], p_o_dot[k]
        )
        inside[k] = inside_building_k(m, p[k])


@kernel
def _building_points_loop(m, p, index, v, p_o, p_o_dot, dist):
    for k in range(p.shape[0]):
        dist[k] = building_point_k(m, index[k], p[k], v[k], p_o[k], p_o_dot[k])


@kernel
def _distance_3d_loop(m, p, dist, index):
    for k in range(p.shape[0]):
        dist[k], index[k] = building_distance_3d_k(m, p[k])


@kernel
def _wall_clearance_loop(m, p, out):
    for k in range(p.shape[0]):
        out[k] = wall_clearance_k(m, p[k], math.inf)


@kernel
def _detect_loop(m, box, p, x_w, v, Va, index, p_o, p_o_dot, dist, count):
    for k in range(p.shape[0]):
        count[k] = detect_k(
            m, box, p[k], x_w[k], v[k], Va[k], index[k], p_o[k], p_o_dot[k], dist[k]
        )


@kernel
def _detect_uavs_loop(
    p, v, x_w, y_w, use_y_w, alive, box, r_uav, proximity, p_o, p_o_dot, d, dc, ib, ok
):
    for e in range(p.shape[0]):
        for i in range(p.shape[1]):
            detect_uavs_k(
                p[e],
                v[e],
                x_w[e],
                y_w[e],
                use_y_w,
                alive[e],
                i,
                box,
                r_uav,
                proximity,
                p_o[e, i],
                p_o_dot[e, i],
                d[e, i],
                dc[e, i],
                ib[e, i],
                ok[e, i],
            )


@kernel
def _min_uav_loop(p, alive, out):
    for e in range(p.shape[0]):
        for i in range(p.shape[1]):
            out[e, i] = min_uav_distance_k(p[e], alive[e], i)


# --------------------------------------------------------------------------------------
# The map
# --------------------------------------------------------------------------------------


def _alive(alive: ArrayLike | None, lead: tuple) -> BoolArray:
    if alive is None:
        return np.ones(lead, dtype=np.bool_)
    return _c(np.broadcast_to(np.asarray(alive, dtype=np.bool_), lead))


class UrbanMap:
    """Ground plus extruded-footprint buildings; immutable after construction.

    Args:
        buildings: sequence of ``Box``, ``Polygon`` or ``Cylinder``; building ``i`` of
            every query result is ``buildings[i]``.
        ground: ``None`` for flat ground at D = 0, or a ``HeightField``. Building
            heights are measured from the ground at the footprint centroid; ``tops``
            holds the resulting roof altitudes.
        name: optional label of the map.

    Example:
        >>> m = UrbanMap([Box([0.0, 0.0], [50.0, 50.0], 100.0)])
        >>> r = m.closest_building_points(np.array([[0.0, -80.0, -50.0]]))
        >>> float(r.distance[0]), r.p_o_n[0].tolist()
        (30.0, [0.0, -50.0, -50.0])
    """

    __slots__ = ("_buildings", "_ground", "_arrays", "name")

    def __init__(
        self,
        buildings: Sequence[Building] = (),
        ground: HeightField | None = None,
        name: str = "",
    ) -> None:
        try:
            self._buildings = tuple(buildings)
        except TypeError:
            raise TypeError(
                "buildings must be a sequence of Box, Polygon or Cylinder, got "
                f"{type(buildings).__name__}"
            ) from None
        self._ground = ground
        self.name = name
        self._arrays = _pack(self._buildings, ground)

    # ---------------------------------------------------------------- properties
    @property
    def arrays(self) -> MapArrays:
        """The packed ``MapArrays`` (argument ``m`` of the compiled kernels)."""
        return self._arrays

    @property
    def buildings(self) -> tuple[Building, ...]:
        """The buildings as given (index i of every result)."""
        return self._buildings

    @property
    def n_buildings(self) -> int:
        """Number of buildings B."""
        return len(self._buildings)

    @property
    def tops(self) -> FloatArray:
        """(B,) roof altitudes above the datum, m (read-only)."""
        return self._arrays.tops

    @property
    def ground_field(self) -> HeightField | None:
        """The height field, or ``None`` for flat ground at D = 0."""
        return self._ground

    @property
    def edges(self) -> FloatArray:
        """(m, 2, 2) polygon edges ``[start, end]`` in (N, E), packed by owner."""
        a = self._arrays
        return np.stack([a.ea, a.ea + a.ed], axis=1)

    @property
    def edge_owner(self) -> IntArray:
        """(m,) building index of each packed edge."""
        return self._arrays.eowner

    def footprint(self, i: int) -> FloatArray:
        """(k, 2) footprint of building i (a 64-gon for a cylinder), for plots."""
        b = self._buildings[i]
        if isinstance(b, Cylinder):
            a = np.linspace(0, 2 * np.pi, 64, endpoint=False)
            return b.center_ne + b.radius * np.stack([np.cos(a), np.sin(a)], 1)
        return np.array(b.to_polygon().vertices_ne)

    def bounds(self) -> FloatArray:
        """(2, 2) ``[[N_min, E_min], [N_max, E_max]]`` of all footprints, m."""
        if not self._buildings:
            return np.zeros((2, 2))
        pts = np.concatenate([self.footprint(i) for i in range(self.n_buildings)])
        return np.stack([pts.min(0), pts.max(0)])

    def __repr__(self) -> str:
        g = "flat" if self._ground is None else "height field"
        return f"UrbanMap({self.n_buildings} buildings, {g} ground, name={self.name!r})"

    # ---------------------------------------------------------------- buildings
    def inside_building(self, p_n: ArrayLike) -> BoolArray:
        """Whether each aircraft is inside a building (in a footprint, below its roof).

        Args:
            p_n: (..., 3) positions, NED m.

        Returns:
            (...) bool.
        """
        p, lead = _as_points(p_n)
        out = np.empty(len(p), dtype=np.bool_)
        _inside_loop(self._arrays, p, out)
        return out.reshape(lead)

    def closest_building_points(
        self,
        p_n: ArrayLike,
        v_n: ArrayLike | None = None,
        roof_margin: float | None = None,
    ) -> ClosestBuilding:
        """Closest point on any building wall, at the aircraft's altitude (Remark 2).

        Args:
            p_n: (..., 3) positions, NED m.
            v_n: (..., 3) ground velocities, NED m/s; needed for ``p_o_dot_n``.
            roof_margin: if given, only buildings whose roof is above
                ``altitude - roof_margin`` count (0: only walls the aircraft is below
                the top of). ``None``: all buildings.

        Returns:
            ``ClosestBuilding`` (see its fields).
        """
        p, lead = _as_points(p_n)
        v = _like(v_n, lead)
        n = len(p)
        p_o, p_o_dot = np.empty((n, 3)), np.empty((n, 3))
        dist, index = np.empty(n), np.empty(n, dtype=np.int64)
        inside = np.empty(n, dtype=np.bool_)
        margin = math.inf if roof_margin is None else float(roof_margin)
        _closest_loop(self._arrays, p, v, margin, p_o, p_o_dot, dist, index, inside)
        return ClosestBuilding(
            p_o.reshape(*lead, 3),
            p_o_dot.reshape(*lead, 3),
            dist.reshape(lead),
            index.reshape(lead),
            inside.reshape(lead),
            (index >= 0).reshape(lead),
        )

    def building_points(
        self, p_n: ArrayLike, index: ArrayLike, v_n: ArrayLike | None = None
    ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Closest wall point of one given building per aircraft (Remark 2).

        Used to keep a latched obstacle visible after it has left the detection box.

        Args:
            p_n: (n, 3) positions, NED m.
            index: (n,) building index per aircraft, in ``[0, n_buildings)``.
            v_n: (n, 3) ground velocities, NED m/s, for the sliding velocity.

        Returns:
            ``(p_o_n (n, 3), p_o_dot_n (n, 3), distance (n,))`` as in
            ``closest_building_points`` (``p_o_D = p_D``, ``p_o_dot_D = v_D``).
        """
        p = _c(np.asarray(p_n, dtype=np.float64).reshape(-1, 3))
        n = len(p)
        idx = _c(np.asarray(index, dtype=np.int64).reshape(n))
        if n and (np.any(idx < 0) or np.any(idx >= self.n_buildings)):
            raise ValueError("building_points: index out of range")
        v = (
            np.zeros((n, 3))
            if v_n is None
            else _c(np.asarray(v_n, dtype=np.float64).reshape(n, 3))
        )
        p_o, p_o_dot, dist = np.empty((n, 3)), np.empty((n, 3)), np.empty(n)
        _building_points_loop(self._arrays, p, idx, v, p_o, p_o_dot, dist)
        return p_o, p_o_dot, dist

    def building_distance_3d(self, p_n: ArrayLike) -> tuple[FloatArray, IntArray]:
        """3-D distance to the closest building solid, walls and roofs (0 inside).

        Args:
            p_n: (..., 3) positions, NED m.

        Returns:
            ``(distance (...), index (...))``; inf and -1 without buildings.
        """
        p, lead = _as_points(p_n)
        dist, index = np.empty(len(p)), np.empty(len(p), dtype=np.int64)
        _distance_3d_loop(self._arrays, p, dist, index)
        return dist.reshape(lead), index.reshape(lead)

    def wall_clearance(self, p_n: ArrayLike) -> FloatArray:
        """Metric of PHYSICS.md §7.3: horizontal distance to the closest real wall.

        Only buildings whose roof is above the aircraft count. Negative (minus the
        distance to the wall) when inside a building; inf when no building rises above
        the aircraft.

        Args:
            p_n: (..., 3) positions, NED m.

        Returns:
            (...) metres.
        """
        p, lead = _as_points(p_n)
        out = np.empty(len(p))
        _wall_clearance_loop(self._arrays, p, out)
        return out.reshape(lead)

    # ---------------------------------------------------------------- ground
    def height_above_ground(self, p_n: ArrayLike) -> FloatArray:
        """Height above the ground directly below (AGL), m, ``(..., 3) -> (...)``."""
        p, lead = _as_points(p_n)
        out = np.empty(len(p))
        _hag_loop(self._arrays, p, out)
        return out.reshape(lead)

    def ground_height(self, ne: ArrayLike) -> FloatArray:
        """Ground elevation (m, up) at horizontal points ``(..., 2) -> (...)``."""
        q, lead = _as_ne(ne)
        out = np.empty(len(q))
        _ground_height_loop(self._arrays, q, out)
        return out.reshape(lead)

    def ground_normal(self, ne: ArrayLike) -> FloatArray:
        """Upward unit ground normal in NED at ``(..., 2) -> (..., 3)``."""
        q, lead = _as_ne(ne)
        out = np.empty((len(q), 3))
        _ground_normal_loop(self._arrays, q, out)
        return out.reshape(*lead, 3)

    def ground(
        self, p_n: ArrayLike, v_n: ArrayLike | None = None, closest: bool = False
    ) -> GroundInfo:
        """Ground point, AGL, ground-point velocity and normal (PHYSICS.md §6.6).

        Args:
            p_n: (..., 3) positions, NED m.
            v_n: (..., 3) ground velocities, NED m/s (zeros if ``None``).
            closest: for a height field, return the (approximate, 3 tangent-plane
                iterations) closest ground point instead of the point directly below;
                its velocity is then that of the point below. Flat ground: the point
                below is the closest point.

        Returns:
            ``GroundInfo``.
        """
        p, lead = _as_points(p_n)
        v = _like(v_n, lead)
        n = len(p)
        p_g, p_g_dot, normal = np.empty((n, 3)), np.empty((n, 3)), np.empty((n, 3))
        h_agl = np.empty(n)
        _ground_loop(self._arrays, p, v, bool(closest), p_g, h_agl, p_g_dot, normal)
        return GroundInfo(
            p_g.reshape(*lead, 3),
            h_agl.reshape(lead),
            p_g_dot.reshape(*lead, 3),
            normal.reshape(*lead, 3),
        )

    ground_point = ground

    # ---------------------------------------------------------------- detection
    def detect(
        self,
        p_n: ArrayLike,
        x_w_n: ArrayLike,
        box: DetectionBox | None = None,
        v_n: ArrayLike | None = None,
        k: int = 4,
        Va: ArrayLike | None = None,
    ) -> BuildingDetection:
        """Buildings in each aircraft's detection box (PHYSICS.md §6.4), closest first.

        The box footprint is the rectangle from ``p`` of length ``box.length`` along the
        horizontal projection of ``x_w`` (north if ``x_w`` is vertical) and half-width
        ``box.half_width``. A building is detected if the separating-axis test finds no
        separating axis between that rectangle and the building's footprint (its convex
        hull for a non-convex one) inflated by ``box.inflate`` (projection intervals
        widened by the inflation; exact distance test for cylinders), and its roof is
        above ``altitude - box.roof_margin``.

        Args:
            p_n: (..., 3) positions, NED m.
            x_w_n: (..., 3) wind-frame x-axis in NED (any length).
            box: the ``DetectionBox`` (default dimensions if ``None``).
            v_n: (..., 3) ground velocities, NED m/s, for ``p_o_dot_n``.
            k: number of candidates returned per aircraft (K).
            Va: (...) airspeeds [m/s] for a box with ``speed_ref`` (default: the
                design speed, the plain length).

        Returns:
            ``BuildingDetection`` with ``(..., K)`` arrays sorted by distance.
        """
        box = DetectionBox() if box is None else box
        p, lead = _as_points(p_n)
        xw = _like(x_w_n, lead)
        v = _like(v_n, lead)
        n = len(p)
        index = np.empty((n, k), dtype=np.int64)
        p_o, p_o_dot = np.empty((n, k, 3)), np.empty((n, k, 3))
        dist = np.empty((n, k))
        count = np.empty(n, dtype=np.int64)
        if Va is None:
            va = np.full(n, box.speed_ref)
        else:
            va = np.array(np.broadcast_to(np.asarray(Va, np.float64), lead)).reshape(n)
            if not np.all(np.isfinite(va)):
                raise ValueError("UrbanMap.detect: Va must be finite")
        _detect_loop(
            self._arrays, box.params, p, xw, v, va, index, p_o, p_o_dot, dist, count
        )
        return BuildingDetection(
            index.reshape(*lead, k),
            p_o.reshape(*lead, k, 3),
            p_o_dot.reshape(*lead, k, 3),
            dist.reshape(*lead, k),
            (index >= 0).reshape(*lead, k),
            count.reshape(lead),
        )

    @staticmethod
    def detect_uavs(
        p_n: ArrayLike,
        v_n: ArrayLike,
        x_w_n: ArrayLike,
        alive: ArrayLike | None = None,
        box: DetectionBox | None = None,
        r_uav: float = 10.0,
        proximity: float = 60.0,
        y_w_n: ArrayLike | None = None,
    ) -> UavDetection:
        """Other UAVs as obstacles, pairwise [self, other] (PHYSICS.md §6.4).

        The 3-D box is ``x_w in [0, L]``, ``|y_w| <= W``, ``|z_w| <= H``. Without
        ``y_w_n`` the box is the wings-level wind frame (y_w horizontal, to the right of
        x_w); pass the true y_w axis to roll it with the aircraft.

        Args:
            p_n: (..., n, 3) positions, NED m.
            v_n: (..., n, 3) ground velocities, NED m/s.
            x_w_n: (..., n, 3) wind-frame x-axis in NED.
            alive: (..., n) bool (all alive if ``None``); dead aircraft see nothing and
                are seen by none.
            box: the ``DetectionBox`` (default dimensions if ``None``).
            r_uav: protective-sphere radius, m.
            proximity: omnidirectional detection radius on centre distance, m.
            y_w_n: optional (..., n, 3) wind-frame y-axis in NED.

        Returns:
            ``UavDetection`` with ``(..., n, n)`` arrays.
        """
        box = DetectionBox() if box is None else box
        p = np.asarray(p_n, dtype=np.float64)
        n = p.shape[-2]
        lead = p.shape[:-1]
        env = (-1, n)

        def env3(a: ArrayLike) -> FloatArray:
            b = np.broadcast_to(np.asarray(a, dtype=np.float64), p.shape)
            return _c(b.reshape(*env, 3))

        pe, ve, xw = env3(p), env3(v_n), env3(x_w_n)
        yw = np.zeros_like(pe) if y_w_n is None else env3(y_w_n)
        al = _alive(alive, lead).reshape(env)
        E = len(pe)
        p_o, p_o_dot = np.empty((E, n, n, 3)), np.empty((E, n, n, 3))
        d, dc = np.empty((E, n, n)), np.empty((E, n, n))
        ib, ok = np.empty((E, n, n), dtype=np.bool_), np.empty((E, n, n), np.bool_)
        _detect_uavs_loop(
            pe,
            ve,
            xw,
            yw,
            y_w_n is not None,
            al,
            box.params,
            float(r_uav),
            float(proximity),
            p_o,
            p_o_dot,
            d,
            dc,
            ib,
            ok,
        )
        pair = (*lead, n)
        return UavDetection(
            p_o.reshape(*pair, 3),
            p_o_dot.reshape(*pair, 3),
            d.reshape(pair),
            dc.reshape(pair),
            ib.reshape(pair),
            ok.reshape(pair),
        )

    @staticmethod
    def min_uav_distance(p_n: ArrayLike, alive: ArrayLike | None = None) -> FloatArray:
        """Per aircraft, centre distance to the closest other alive aircraft (m).

        Args:
            p_n: (..., n, 3) positions, NED m.
            alive: (..., n) bool (all if ``None``).

        Returns:
            (..., n); inf where there is no other alive aircraft (or self is dead).
        """
        p = np.asarray(p_n, dtype=np.float64)
        n = p.shape[-2]
        lead = p.shape[:-1]
        pe = _c(p.reshape(-1, n, 3))
        al = _alive(alive, lead).reshape(-1, n)
        out = np.empty((len(pe), n))
        _min_uav_loop(pe, al, out)
        return out.reshape(lead)

    # ---------------------------------------------------------------- collisions
    def collisions(
        self,
        p_prev_n: ArrayLike,
        p_n: ArrayLike,
        alive: ArrayLike | None = None,
        r_uav_collision: float = 1.5,
        uavs: bool = True,
    ) -> Collision:
        """First collision along each aircraft's straight path within a substep.

        Aircraft are points for the ground and buildings (a swept segment from
        ``p_prev_n`` to ``p_n``: wall crossings below the roof, descents through a
        roof, ending inside); UAV pairs collide when their centres come closer than
        ``2 r_uav_collision`` at the closest approach of the two relative linear
        motions.
        The earliest event in the substep wins.

        Args:
            p_prev_n: (..., n, 3) positions at the start of the substep, NED m.
            p_n: (..., n, 3) positions at its end, NED m.
            alive: (..., n) bool (all if ``None``); dead aircraft neither collide nor
                are hit.
            r_uav_collision: physical radius, m (1.5 = half the 3 m wingspan).
            uavs: also test UAV pairs (off: ground and buildings only).

        Returns:
            ``Collision``; ``other`` indexes buildings or the last aircraft axis.
        """
        p1 = np.asarray(p_n, dtype=np.float64)
        p0 = np.broadcast_to(np.asarray(p_prev_n, dtype=np.float64), p1.shape)
        if p1.shape[-1:] != (3,):
            raise ValueError(f"p_n has shape {p1.shape}, expected (..., 3)")
        if not (np.all(np.isfinite(p1)) and np.all(np.isfinite(p0))):
            raise ValueError("p_n and p_prev_n must be finite")
        lead = p1.shape[:-1]
        U = lead[-1] if lead else 1
        a0, a1 = _c(p0.reshape(-1, 3)), _c(p1.reshape(-1, 3))  # env-major rows
        al = _alive(alive, lead).reshape(-1)
        n = len(a0)
        kind = np.empty(n, dtype=np.int8)
        other = np.empty(n, dtype=np.int64)
        t, hit = np.empty(n), np.empty((n, 3))
        collisions_envs_k(
            self._arrays, 0, n // U, U, a0, a1, al, 2.0 * float(r_uav_collision),
            bool(uavs and p1.ndim >= 2), kind, other, t, hit,
        )  # fmt: skip
        return Collision(
            kind.reshape(lead),
            other.reshape(lead),
            t.reshape(lead),
            hit.reshape(*lead, 3),
        )
