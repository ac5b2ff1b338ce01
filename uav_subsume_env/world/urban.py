"""Urban map: ground and buildings, with batched geometric queries for many aircraft.

Frames and units (PHYSICS.md §1.1): positions ``p_n`` are NED metres, ``(..., 3)``; the
datum ground is the plane D = 0 and altitude is ``h = -p_D``. Horizontal coordinates are
``(N, E)`` pairs, written ``ne``. Buildings are vertical prisms (PHYSICS.md §6.3,
Remark 2): a simple footprint polygon (convex or not) or a circle, extruded from the
ground up to its roof altitude ``top``.

Every query takes all aircraft at once. Building geometry is packed into flat arrays
(polygon edges ``(m, 2, 2)`` with an owner index, circles, per-building roof altitudes),
so that a query is a handful of numpy operations on ``(n, m)`` arrays, with no Python
loop over aircraft or buildings. Leading axes other than the last are flattened and
restored, so ``p_n`` may be ``(3,)``, ``(n, 3)`` or ``(E, U, 3)``; pairwise UAV queries
act on the last aircraft axis: ``(..., U, 3) -> (..., U, U)`` in [self, other] order.

Closest points follow Remark 2: the closest point on a wall is taken at the aircraft's
own altitude (``p_o_D = p_D``), and it *slides* along a face (PHYSICS.md §6.3): on an
edge ``p_o_dot`` is the tangential part of the horizontal velocity, at a vertex it is
zero, on a circle of radius R at centre distance d it is ``(R/d)(I - r r^T) v_h``. Its
down component is ``v_D``, so ``c_dot = p_o_dot - v`` has a zero down component, as
Remark 2 asks.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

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
    "ClosestBuilding",
    "GroundInfo",
    "BuildingDetection",
    "UavDetection",
    "Collision",
    "UrbanMap",
]

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
BoolArray = NDArray[np.bool_]

COLLISION_NONE = 0
COLLISION_GROUND = 1
COLLISION_BUILDING = 2
COLLISION_UAV = 3

_EPS = 1e-12


def _frozen(a: ArrayLike, dtype: type = np.float64) -> NDArray:
    out = np.array(a, dtype=dtype)  # always a copy
    out.setflags(write=False)
    return out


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
        if len(v) > 1 and np.allclose(v[0], v[-1]):
            v = v[:-1]
        # drop repeated consecutive vertices
        keep = np.linalg.norm(v - np.roll(v, 1, axis=0), axis=1) > 1e-9
        v = v[keep]
        if len(v) < 3:
            raise ValueError(f"Polygon {self.name!r}: needs >= 3 distinct vertices")
        if not np.all(np.isfinite(v)):
            raise ValueError(f"Polygon {self.name!r}: non-finite vertex")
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
        c = np.asarray(self.center_ne, dtype=np.float64).reshape(2)
        hs = np.asarray(self.half_size, dtype=np.float64).reshape(2)
        if not np.all(hs > 0):
            raise ValueError(f"Box {self.name!r}: half_size must be > 0, got {hs}")
        object.__setattr__(self, "center_ne", _frozen(c))
        object.__setattr__(self, "half_size", _frozen(hs))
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
        c = np.asarray(self.center_ne, dtype=np.float64).reshape(2)
        if not (self.radius > 0 and self.height > 0):
            raise ValueError(f"Cylinder {self.name!r}: radius and height must be > 0")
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
        sp = np.asarray(self.spacing, dtype=np.float64).reshape(2)
        if not np.all(sp > 0):
            raise ValueError("HeightField: spacing must be > 0")
        object.__setattr__(self, "origin_ne", _frozen(np.reshape(self.origin_ne, 2)))
        object.__setattr__(self, "spacing", _frozen(sp))
        object.__setattr__(self, "elevation", _frozen(z))

    def _cell(self, ne: FloatArray):
        u = (ne - self.origin_ne) / self.spacing  # (..., 2) in cells
        hi = np.array(self.elevation.shape) - 1
        u = np.clip(u, 0.0, hi)
        i0 = np.minimum(np.floor(u).astype(np.int64), hi - 1)
        f = u - i0
        return i0, f

    def height(self, ne: ArrayLike) -> FloatArray:
        """Elevation (m, up) at ``ne`` (..., 2) -> (...)."""
        ne = np.asarray(ne, dtype=np.float64)
        (i0, f) = self._cell(ne)
        z = self.elevation
        i, j = i0[..., 0], i0[..., 1]
        fa, fb = f[..., 0], f[..., 1]
        return (
            (1 - fa) * (1 - fb) * z[i, j]
            + fa * (1 - fb) * z[i + 1, j]
            + (1 - fa) * fb * z[i, j + 1]
            + fa * fb * z[i + 1, j + 1]
        )

    def gradient(self, ne: ArrayLike) -> FloatArray:
        """Elevation gradient (dz/dN, dz/dE) at ``ne`` (..., 2) -> (..., 2).

        Zero along an axis outside the grid on that axis (the value is held there).
        """
        ne = np.asarray(ne, dtype=np.float64)
        (i0, f) = self._cell(ne)
        z = self.elevation
        i, j = i0[..., 0], i0[..., 1]
        fa, fb = f[..., 0], f[..., 1]
        gN = (1 - fb) * (z[i + 1, j] - z[i, j]) + fb * (z[i + 1, j + 1] - z[i, j + 1])
        gE = (1 - fa) * (z[i, j + 1] - z[i, j]) + fa * (z[i + 1, j + 1] - z[i + 1, j])
        u = (ne - self.origin_ne) / self.spacing
        hi = np.array(z.shape) - 1
        inside = (u >= 0) & (u <= hi)
        g = np.stack([gN / self.spacing[0], gE / self.spacing[1]], axis=-1)
        return np.where(inside, g, 0.0)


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
    """

    length: float = 250.0
    half_width: float = 15.0
    half_height: float = 20.0
    inflate: float = 5.0
    roof_margin: float = 10.0

    def __post_init__(self) -> None:
        if not (self.length > 0 and self.half_width > 0 and self.half_height > 0):
            raise ValueError(
                "DetectionBox: length, half_width, half_height must be > 0"
            )
        if self.inflate < 0:
            raise ValueError("DetectionBox: inflate must be >= 0")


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
    p = np.asarray(p_n, dtype=np.float64)
    if p.shape[-1:] != (3,):
        raise ValueError(f"{name} has shape {p.shape}, expected (..., 3)")
    return p.reshape(-1, 3), p.shape[:-1]


# --------------------------------------------------------------------------------------
# The map
# --------------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True, eq=False)
class _Packed:
    """Flat building arrays; B buildings, m polygon edges, c circles, mh hull edges."""

    tops: FloatArray  # (B,) roof altitude, m (up)
    names: tuple
    # polygon edges a -> a + d, sorted by owner
    ea: FloatArray  # (m, 2)
    ed: FloatArray  # (m, 2)
    einv: FloatArray  # (m,) 1/|d|^2
    eu: FloatArray  # (m, 2) unit direction
    eslope: FloatArray  # (m,) dE/dN for the crossing test (0 where dN = 0)
    eowner: IntArray  # (m,) building index
    egpos: IntArray  # (m,) slot of the owner in poly_ids
    estarts: IntArray  # (Bp,) first edge of each polygon building
    poly_ids: IntArray  # (Bp,) building index of each polygon building
    # convex hulls for SAT
    hv: FloatArray  # (mh, 2) hull vertices
    hn: FloatArray  # (mh, 2) outward unit edge normals
    hlo: FloatArray  # (mh,) min of the hull projected on hn
    hhi: FloatArray  # (mh,) max
    hstarts: IntArray  # (Bp,)
    # circles
    cc: FloatArray  # (c, 2)
    cr: FloatArray  # (c,)
    circ_ids: IntArray  # (c,)
    # broad info
    centroid: FloatArray  # (B, 2)
    bound_r: FloatArray  # (B,) bounding radius about centroid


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

    __slots__ = ("_buildings", "_ground", "_pk", "name")

    def __init__(
        self,
        buildings: Sequence[Building] = (),
        ground: HeightField | None = None,
        name: str = "",
    ) -> None:
        self._buildings = tuple(buildings)
        self._ground = ground
        self.name = name
        self._pk = self._pack()

    # ---------------------------------------------------------------- construction
    def _pack(self) -> _Packed:
        tops, names, centroids, bound = [], [], [], []
        ea, ed, eowner, estarts, poly_ids = [], [], [], [], []
        hv, hn, hlo, hhi, hstarts = [], [], [], [], []
        cc, cr, circ_ids = [], [], []
        m = mh = 0
        for i, b in enumerate(self._buildings):
            if isinstance(b, Cylinder):
                cen = np.asarray(b.center_ne)
                cc.append(cen)
                cr.append(b.radius)
                circ_ids.append(i)
                bound.append(b.radius)
            elif isinstance(b, Box | Polygon):
                poly = b.to_polygon()
                v = poly.vertices_ne
                cen = v.mean(axis=0)
                bound.append(float(np.max(np.linalg.norm(v - cen, axis=1))))
                a = v
                d = np.roll(v, -1, axis=0) - v
                ea.append(a)
                ed.append(d)
                eowner.append(np.full(len(v), i))
                estarts.append(m)
                m += len(v)
                poly_ids.append(i)
                h = _convex_hull(v)
                hd = np.roll(h, -1, axis=0) - h
                nrm = np.stack([hd[:, 1], -hd[:, 0]], axis=1)  # outward for CCW in N-E
                nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
                proj = nrm @ h.T  # (kh, kh)
                hv.append(h)
                hn.append(nrm)
                hlo.append(proj.min(axis=1))
                hhi.append(proj.max(axis=1))
                hstarts.append(mh)
                mh += len(h)
            else:
                raise TypeError(f"building {i}: unsupported type {type(b).__name__}")
            base = 0.0 if self._ground is None else float(self._ground.height(cen))
            tops.append(base + b.height)
            names.append(b.name)
            centroids.append(cen)

        def cat(xs, shape):
            return _frozen(np.concatenate(xs) if xs else np.zeros(shape))

        def icat(xs):
            return _frozen(np.concatenate(xs) if xs else np.zeros(0), np.int64)

        ea_, ed_ = cat(ea, (0, 2)), cat(ed, (0, 2))
        len2 = np.sum(ed_**2, axis=1)
        with np.errstate(divide="ignore", invalid="ignore"):
            slope = np.where(
                ed_[:, 0] != 0,
                ed_[:, 1] / np.where(ed_[:, 0] != 0, ed_[:, 0], 1.0),
                0.0,
            )
        return _Packed(
            tops=_frozen(tops),
            names=tuple(names),
            ea=ea_,
            ed=ed_,
            einv=_frozen(1.0 / np.maximum(len2, _EPS)),
            eu=_frozen(ed_ / np.sqrt(np.maximum(len2, _EPS))[:, None]),
            eslope=_frozen(slope),
            eowner=icat(eowner),
            egpos=_frozen(np.searchsorted(poly_ids, icat(eowner)), np.int64),
            estarts=_frozen(estarts, np.int64),
            poly_ids=_frozen(poly_ids, np.int64),
            hv=cat(hv, (0, 2)),
            hn=cat(hn, (0, 2)),
            hlo=cat(hlo, (0,)),
            hhi=cat(hhi, (0,)),
            hstarts=_frozen(hstarts, np.int64),
            cc=_frozen(np.array(cc).reshape(-1, 2)),
            cr=_frozen(cr),
            circ_ids=_frozen(circ_ids, np.int64),
            centroid=_frozen(np.array(centroids).reshape(-1, 2)),
            bound_r=_frozen(bound),
        )

    # ---------------------------------------------------------------- properties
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
        return self._pk.tops

    @property
    def ground_field(self) -> HeightField | None:
        """The height field, or ``None`` for flat ground at D = 0."""
        return self._ground

    @property
    def edges(self) -> FloatArray:
        """(m, 2, 2) polygon edges ``[start, end]`` in (N, E), packed by owner."""
        pk = self._pk
        return np.stack([pk.ea, pk.ea + pk.ed], axis=1)

    @property
    def edge_owner(self) -> IntArray:
        """(m,) building index of each packed edge."""
        return self._pk.eowner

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

    # ---------------------------------------------------------------- core kernels
    def _edge_terms(self, q: FloatArray):
        """Per (aircraft, edge): clamped parameter t (n, m) and squared distance."""
        pk = self._pk
        dN = q[:, 0:1] - pk.ea[:, 0]
        dE = q[:, 1:2] - pk.ea[:, 1]
        t = np.clip((dN * pk.ed[:, 0] + dE * pk.ed[:, 1]) * pk.einv, 0.0, 1.0)
        rN = dN - t * pk.ed[:, 0]
        rE = dE - t * pk.ed[:, 1]
        return t, rN * rN + rE * rE

    def _crossing_parity(self, qN: FloatArray, qE: FloatArray) -> BoolArray:
        """Inside-footprint flags (n, Bp) by the crossing number (ray toward +E).

        ``qN``, ``qE`` broadcast against (n, m) (per-edge query points allowed).
        """
        pk = self._pk
        aN, aE = pk.ea[:, 0], pk.ea[:, 1]
        bN = aN + pk.ed[:, 0]
        straddle = (aN > qN) != (bN > qN)
        cross = straddle & (qE < aE + (qN - aN) * pk.eslope)
        return np.bitwise_xor.reduceat(cross, pk.estarts, axis=1)

    def _inside_footprints(self, q: FloatArray) -> BoolArray:
        """(n, B) bool: horizontal point inside each footprint."""
        pk = self._pk
        n, B = len(q), self.n_buildings
        out = np.zeros((n, B), dtype=bool)
        if len(pk.poly_ids):
            out[:, pk.poly_ids] = self._crossing_parity(q[:, 0:1], q[:, 1:2])
        if len(pk.circ_ids):
            r2 = (q[:, None, 0] - pk.cc[:, 0]) ** 2 + (q[:, None, 1] - pk.cc[:, 1]) ** 2
            out[:, pk.circ_ids] = r2 < pk.cr**2
        return out

    def _closest_global(
        self,
        q: FloatArray,
        vh: FloatArray | None,
        h: FloatArray,
        margin: float | None,
    ):
        """Closest wall over all buildings: one argmin over edges and circles.

        Args:
            q: (n, 2) horizontal positions; vh: (n, 2) horizontal velocities or None;
            h: (n, 1) altitudes; margin: roof margin or None (all buildings).

        Returns:
            d (n,) distance (inf if none), idx (n,) building (-1), pt (n, 2),
            pdot (n, 2).
        """
        pk = self._pk
        n, m, c = len(q), len(pk.ea), len(pk.cc)
        rows = np.arange(n)
        parts = []
        if m:
            t, d2 = self._edge_terms(q)
            if margin is not None:
                d2 = np.where(pk.tops[pk.eowner] > h - margin, d2, np.inf)
            parts.append(d2)
        if c:
            r = q[:, None, :] - pk.cc  # (n, c, 2)
            dc = np.sqrt(r[..., 0] ** 2 + r[..., 1] ** 2)
            dd = (dc - pk.cr) ** 2
            if margin is not None:
                dd = np.where(pk.tops[pk.circ_ids] > h - margin, dd, np.inf)
            parts.append(dd)
        allp = parts[0] if len(parts) == 1 else np.concatenate(parts, axis=1)
        j = np.argmin(allp, axis=1)
        d = np.sqrt(allp[rows, j])
        pdot = np.zeros((n, 2))
        if m:
            e = np.minimum(j, m - 1)
            te = t[rows, e]
            pt = pk.ea[e] + te[:, None] * pk.ed[e]
            idx = pk.eowner[e]
            if vh is not None:
                u = pk.eu[e]
                slide = (te > 0.0) & (te < 1.0)
                vt = np.where(slide, vh[:, 0] * u[:, 0] + vh[:, 1] * u[:, 1], 0.0)
                pdot = vt[:, None] * u
        if c:
            k = np.clip(j - m, 0, c - 1)
            rk = r[rows, k]
            dk = dc[rows, k]
            ds = np.maximum(dk, 1e-9)
            rhat = np.where(dk[:, None] > 1e-9, rk / ds[:, None], [1.0, 0.0])
            pt_c = pk.cc[k] + pk.cr[k, None] * rhat
            if vh is not None:
                tang = vh - np.sum(vh * rhat, axis=1, keepdims=True) * rhat
                pdot_c = (pk.cr[k] / ds)[:, None] * tang
            else:
                pdot_c = pdot
            if m:
                is_c = (j >= m)[:, None]
                pt = np.where(is_c, pt_c, pt)
                pdot = np.where(is_c, pdot_c, pdot)
                idx = np.where(j >= m, pk.circ_ids[k], idx)
            else:
                pt, pdot, idx = pt_c, pdot_c, pk.circ_ids[k]
        idx = np.where(np.isfinite(d), idx, -1)
        return d, idx, pt, pdot

    def _per_building(self, q: FloatArray, vh: FloatArray | None):
        """Closest wall point per (aircraft, building).

        Returns:
            dist (n, B) horizontal distance, pt (n, B, 2) point (N, E), pdot (n, B, 2)
            sliding velocity (zeros if ``vh`` is None).
        """
        pk = self._pk
        n, B = len(q), self.n_buildings
        dist = np.empty((n, B))
        pt = np.empty((n, B, 2))
        pdot = np.zeros((n, B, 2))
        if len(pk.poly_ids):
            t, d2 = self._edge_terms(q)
            gmin = np.minimum.reduceat(d2, pk.estarts, axis=1)  # (n, Bp)
            # local index of the first edge attaining the group minimum
            m = d2.shape[1]
            cand = np.where(d2 <= gmin[:, pk.egpos], np.arange(m), m)
            e = np.minimum.reduceat(cand, pk.estarts, axis=1)  # (n, Bp) edge index
            ts = np.take_along_axis(t, e, axis=1)
            dist[:, pk.poly_ids] = np.sqrt(gmin)
            pt[:, pk.poly_ids] = pk.ea[e] + ts[..., None] * pk.ed[e]
            if vh is not None:
                u = pk.eu[e]  # (n, Bp, 2)
                vt = np.sum(vh[:, None, :] * u, axis=-1)
                slide = (ts > 0.0) & (ts < 1.0)
                pdot[:, pk.poly_ids] = np.where(slide, vt, 0.0)[..., None] * u
        if len(pk.circ_ids):
            r = q[:, None, :] - pk.cc  # (n, c, 2)
            d = np.sqrt(np.sum(r * r, axis=-1))
            ds = np.maximum(d, 1e-9)
            rhat = np.where(d[..., None] > 1e-9, r / ds[..., None], [1.0, 0.0])
            dist[:, pk.circ_ids] = np.abs(d - pk.cr)
            pt[:, pk.circ_ids] = pk.cc + pk.cr[:, None] * rhat
            if vh is not None:
                vv = vh[:, None, :]
                tang = vv - np.sum(vv * rhat, axis=-1, keepdims=True) * rhat
                pdot[:, pk.circ_ids] = (pk.cr / ds)[..., None] * tang
        return dist, pt, pdot

    # ---------------------------------------------------------------- buildings
    def inside_building(self, p_n: ArrayLike) -> BoolArray:
        """Whether each aircraft is inside a building (in a footprint, below its roof).

        Args:
            p_n: (..., 3) positions, NED m.

        Returns:
            (...) bool.
        """
        p, lead = _as_points(p_n)
        if self.n_buildings == 0:
            return np.zeros(lead, dtype=bool)
        ins = self._inside_footprints(p[:, :2]) & (-p[:, 2:3] < self._pk.tops)
        return ins.any(axis=1).reshape(lead)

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
        n = len(p)
        v = (
            None
            if v_n is None
            else np.broadcast_to(np.asarray(v_n, dtype=np.float64), (*lead, 3)).reshape(
                -1, 3
            )
        )
        out_p = p.copy()
        out_pd = np.zeros((n, 3))
        if v is not None:
            out_pd[:, 2] = v[:, 2]
        if self.n_buildings == 0:
            z = np.zeros(n, dtype=bool)
            return ClosestBuilding(
                out_p.reshape(*lead, 3),
                out_pd.reshape(*lead, 3),
                np.full(lead, np.inf),
                np.full(lead, -1),
                z.reshape(lead),
                z.reshape(lead),
            )
        h = -p[:, 2:3]
        d, idx, pt, pdot = self._closest_global(
            p[:, :2], None if v is None else v[:, :2], h, roof_margin
        )
        inside = (self._inside_footprints(p[:, :2]) & (h < self._pk.tops)).any(axis=1)
        valid = np.isfinite(d)
        out_p[:, :2] = np.where(valid[:, None], pt, p[:, :2])
        out_pd[:, :2] = np.where(valid[:, None], pdot, 0.0)
        return ClosestBuilding(
            out_p.reshape(*lead, 3),
            out_pd.reshape(*lead, 3),
            d.reshape(lead),
            idx.reshape(lead),
            inside.reshape(lead),
            valid.reshape(lead),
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
        p = np.asarray(p_n, dtype=np.float64).reshape(-1, 3)
        n = len(p)
        idx = np.asarray(index, dtype=np.int64).reshape(n)
        if n and (np.any(idx < 0) or np.any(idx >= self.n_buildings)):
            raise ValueError("building_points: index out of range")
        v = None if v_n is None else np.asarray(v_n, dtype=np.float64).reshape(n, 3)
        out_p = p.copy()
        out_pd = np.zeros((n, 3))
        if v is not None:
            out_pd[:, 2] = v[:, 2]
        if n == 0:
            return out_p, out_pd, np.zeros(0)
        dist, pt, pdot = self._per_building(p[:, :2], None if v is None else v[:, :2])
        r = np.arange(n)
        out_p[:, :2] = pt[r, idx]
        out_pd[:, :2] = pdot[r, idx]
        return out_p, out_pd, dist[r, idx]

    def building_distance_3d(self, p_n: ArrayLike) -> tuple[FloatArray, IntArray]:
        """3-D distance to the closest building solid, walls and roofs (0 inside).

        Args:
            p_n: (..., 3) positions, NED m.

        Returns:
            ``(distance (...), index (...))``; inf and -1 without buildings.
        """
        p, lead = _as_points(p_n)
        if self.n_buildings == 0:
            return np.full(lead, np.inf), np.full(lead, -1)
        dist, _, _ = self._per_building(p[:, :2], None)
        dh = np.where(self._inside_footprints(p[:, :2]), 0.0, dist)
        dz = np.maximum(-p[:, 2:3] - self._pk.tops, 0.0)
        d3 = np.hypot(dh, dz)
        idx = np.argmin(d3, axis=1)
        return d3[np.arange(len(p)), idx].reshape(lead), idx.reshape(lead)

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
        if self.n_buildings == 0:
            return np.full(lead, np.inf)
        h = -p[:, 2:3]
        d, _, _, _ = self._closest_global(p[:, :2], None, h, 0.0)
        inside = (self._inside_footprints(p[:, :2]) & (h < self._pk.tops)).any(axis=1)
        return np.where(inside, -d, d).reshape(lead)

    # ---------------------------------------------------------------- ground
    def height_above_ground(self, p_n: ArrayLike) -> FloatArray:
        """Height above the ground directly below (AGL), m, ``(..., 3) -> (...)``."""
        p = np.asarray(p_n, dtype=np.float64)
        if self._ground is None:
            return -p[..., 2]
        return -p[..., 2] - self._ground.height(p[..., :2])

    def ground_height(self, ne: ArrayLike) -> FloatArray:
        """Ground elevation (m, up) at horizontal points ``(..., 2) -> (...)``."""
        ne = np.asarray(ne, dtype=np.float64)
        if self._ground is None:
            return np.zeros(ne.shape[:-1])
        return self._ground.height(ne)

    def ground_normal(self, ne: ArrayLike) -> FloatArray:
        """Upward unit ground normal in NED at ``(..., 2) -> (..., 3)``."""
        ne = np.asarray(ne, dtype=np.float64)
        if self._ground is None:
            out = np.zeros((*ne.shape[:-1], 3))
            out[..., 2] = -1.0
            return out
        g = self._ground.gradient(ne)
        nrm = np.concatenate([g, np.ones((*g.shape[:-1], 1))], axis=-1)
        return -nrm / np.linalg.norm(nrm, axis=-1, keepdims=True)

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
        p = np.asarray(p_n, dtype=np.float64)
        v = (
            np.zeros_like(p)
            if v_n is None
            else np.broadcast_to(np.asarray(v_n, dtype=np.float64), p.shape)
        )
        ne = p[..., :2]
        z = self.ground_height(ne)
        p_g = np.concatenate([ne, -z[..., None]], axis=-1)
        normal = self.ground_normal(ne)
        if self._ground is None:
            p_g_dot = np.concatenate([v[..., :2], np.zeros_like(v[..., 2:])], axis=-1)
        else:
            g = self._ground.gradient(ne)
            zdot = np.sum(g * v[..., :2], axis=-1, keepdims=True)
            p_g_dot = np.concatenate([v[..., :2], -zdot], axis=-1)
            if closest:
                q = p_g
                for _ in range(3):
                    nq = self.ground_normal(q[..., :2])
                    s = np.sum((p - q) * nq, axis=-1, keepdims=True)
                    foot = p - s * nq  # projection of p on the tangent plane at q
                    zq = self._ground.height(foot[..., :2])
                    q = np.concatenate([foot[..., :2], -zq[..., None]], axis=-1)
                p_g = q
                normal = self.ground_normal(q[..., :2])
        return GroundInfo(p_g, -p[..., 2] - z, p_g_dot, normal)

    ground_point = ground

    # ---------------------------------------------------------------- detection
    def detect(
        self,
        p_n: ArrayLike,
        x_w_n: ArrayLike,
        box: DetectionBox | None = None,
        v_n: ArrayLike | None = None,
        k: int = 4,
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

        Returns:
            ``BuildingDetection`` with ``(..., K)`` arrays sorted by distance.
        """
        box = DetectionBox() if box is None else box
        p, lead = _as_points(p_n)
        xw = np.broadcast_to(np.asarray(x_w_n, dtype=np.float64), (*lead, 3))
        xw = xw.reshape(-1, 3)
        v = (
            None
            if v_n is None
            else np.broadcast_to(np.asarray(v_n, dtype=np.float64), (*lead, 3)).reshape(
                -1, 3
            )
        )
        n, B = len(p), self.n_buildings
        hit = self._box_hits(p, xw, box)  # (n, B)
        pad_i = np.full((n, k), -1)
        pad_p = np.repeat(p[:, None, :], k, axis=1)
        pad_pd = np.zeros((n, k, 3))
        if v is not None:
            pad_pd[..., 2] = v[:, None, 2]
        pad_d = np.full((n, k), np.inf)
        count = hit.sum(axis=1) if B else np.zeros(n, dtype=np.int64)
        rws = np.flatnonzero(count) if B else np.zeros(0, dtype=np.int64)
        if len(rws):
            # narrow phase only for aircraft that detected something
            hr, qr = hit[rws], p[rws]
            nr = len(rws)
            dist, pt, pdot = self._per_building(
                qr[:, :2], None if v is None else v[rws, :2]
            )
            dist = np.where(hr, dist, np.inf)
            if B > k:
                sel = np.argpartition(dist, k - 1, axis=1)[:, :k]
            else:
                sel = np.broadcast_to(np.arange(B), (nr, B))
            ds = np.take_along_axis(dist, sel, axis=1)
            order = np.argsort(ds, axis=1, kind="stable")
            sel = np.take_along_axis(sel, order, axis=1)
            ds = np.take_along_axis(ds, order, axis=1)
            kk = sel.shape[1]
            ok = np.isfinite(ds)
            ri = np.arange(nr)[:, None]
            pad_i[rws, :kk] = np.where(ok, sel, -1)
            pad_d[rws, :kk] = ds
            pad_p[rws, :kk, :2] = np.where(ok[..., None], pt[ri, sel], qr[:, None, :2])
            pad_pd[rws, :kk, :2] = np.where(ok[..., None], pdot[ri, sel], 0.0)
        return BuildingDetection(
            pad_i.reshape(*lead, k),
            pad_p.reshape(*lead, k, 3),
            pad_pd.reshape(*lead, k, 3),
            pad_d.reshape(*lead, k),
            (pad_i >= 0).reshape(*lead, k),
            count.reshape(lead),
        )

    def _box_hits(self, p: FloatArray, xw: FloatArray, box: DetectionBox) -> BoolArray:
        """(n, B) SAT overlap of box footprints with inflated footprints + roof rule."""
        pk = self._pk
        n, B = len(p), self.n_buildings
        hits = np.zeros((n, B), dtype=bool)
        if B == 0:
            return hits
        uh = xw[:, :2]
        nu = np.linalg.norm(uh, axis=1, keepdims=True)
        u = np.where(nu > 1e-9, uh / np.maximum(nu, 1e-12), [1.0, 0.0])  # (n, 2)
        w = np.stack([-u[:, 1], u[:, 0]], axis=1)  # right of u (y_w, level)
        L, W, r = box.length, box.half_width, box.inflate
        q = p[:, :2]
        if len(pk.poly_ids):
            # axes of the rectangle: hull vertices projected, per-building min/max
            rel = pk.hv[None, :, :] - q[:, None, :]  # (n, mh, 2)
            pu = rel[..., 0] * u[:, 0:1] + rel[..., 1] * u[:, 1:2]
            pw = rel[..., 0] * w[:, 0:1] + rel[..., 1] * w[:, 1:2]
            st = pk.hstarts
            sep = (
                (np.minimum.reduceat(pu, st, axis=1) > L + r)
                | (np.maximum.reduceat(pu, st, axis=1) < -r)
                | (np.minimum.reduceat(pw, st, axis=1) > W + r)
                | (np.maximum.reduceat(pw, st, axis=1) < -W - r)
            )
            # axes of the hulls: rectangle centre and half extent on each normal
            c = q + 0.5 * L * u
            cp = c @ pk.hn.T  # (n, mh)
            ext = 0.5 * L * np.abs(u @ pk.hn.T) + W * np.abs(w @ pk.hn.T)
            sep_h = (cp - ext > pk.hhi + r) | (cp + ext < pk.hlo - r)
            sep |= np.logical_or.reduceat(sep_h, st, axis=1)
            hits[:, pk.poly_ids] = ~sep
        if len(pk.circ_ids):
            rel = pk.cc[None] - q[:, None, :]  # (n, c, 2)
            x = rel[..., 0] * u[:, 0:1] + rel[..., 1] * u[:, 1:2]
            y = rel[..., 0] * w[:, 0:1] + rel[..., 1] * w[:, 1:2]
            dx = np.maximum(np.maximum(-x, x - L), 0.0)
            dy = np.maximum(np.abs(y) - W, 0.0)
            hits[:, pk.circ_ids] = dx * dx + dy * dy <= (pk.cr + r) ** 2
        return hits & (pk.tops > -p[:, 2:3] - box.roof_margin)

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
        v = np.broadcast_to(np.asarray(v_n, dtype=np.float64), p.shape)
        n = p.shape[-2]
        alive = (
            np.ones(p.shape[:-1], dtype=bool)
            if alive is None
            else np.broadcast_to(np.asarray(alive, dtype=bool), p.shape[:-1])
        )
        xw = np.broadcast_to(np.asarray(x_w_n, dtype=np.float64), p.shape)
        x0, x1, x2 = xw[..., 0], xw[..., 1], xw[..., 2]
        nx = np.maximum(np.sqrt((x0 * x0 + x1 * x1) + x2 * x2), 1e-12)
        x0, x1, x2 = x0 / nx, x1 / nx, x2 / nx
        xw = np.empty(p.shape)
        xw[..., 0], xw[..., 1], xw[..., 2] = x0, x1, x2
        if y_w_n is None:
            ny = np.sqrt(x1 * x1 + x0 * x0)  # |(-x1, x0, 0)|
            ok = ny > 1e-9
            sy = np.maximum(ny, 1e-12)
            y0 = np.where(ok, -x1 / sy, 0.0)
            y1 = np.where(ok, x0 / sy, 1.0)
            y2 = np.zeros_like(y0)
        else:
            yw = np.broadcast_to(np.asarray(y_w_n, dtype=np.float64), p.shape)
            yw = yw - np.sum(yw * xw, -1, keepdims=True) * xw
            yw = yw / np.maximum(np.linalg.norm(yw, axis=-1, keepdims=True), 1e-12)
            y0, y1, y2 = yw[..., 0], yw[..., 1], yw[..., 2]
        yw = np.empty(p.shape)
        yw[..., 0], yw[..., 1], yw[..., 2] = y0, y1, y2
        zw = np.empty(p.shape)  # np.cross(xw, yw)
        zw[..., 0] = x1 * y2 - x2 * y1
        zw[..., 1] = x2 * y0 - x0 * y2
        zw[..., 2] = x0 * y1 - x1 * y0
        rel = p[..., None, :, :] - p[..., :, None, :]  # (..., n, n, 3) other - self
        dc = np.sqrt(np.einsum("...k,...k->...", rel, rel))
        eye = np.eye(n, dtype=bool)
        dc = np.where(eye, np.inf, dc)
        x = np.einsum("...ijk,...ik->...ij", rel, xw)
        y = np.einsum("...ijk,...ik->...ij", rel, yw)
        z = np.einsum("...ijk,...ik->...ij", rel, zw)
        dx = np.maximum(np.maximum(-x, x - box.length), 0.0)
        dy = np.maximum(np.abs(y) - box.half_width, 0.0)
        dz = np.maximum(np.abs(z) - box.half_height, 0.0)
        in_box = (dx * dx + dy * dy + dz * dz <= r_uav * r_uav) & ~eye
        pair_alive = alive[..., :, None] & alive[..., None, :] & ~eye
        valid = (in_box | (dc < proximity)) & pair_alive
        dsafe = np.where(np.isfinite(dc), np.maximum(dc, 1e-9), 1.0)
        p_o = p[..., None, :, :] - (r_uav / dsafe)[..., None] * rel
        p_o_dot = np.broadcast_to(v[..., None, :, :], rel.shape).copy()
        return UavDetection(p_o, p_o_dot, dc - r_uav, dc, in_box & pair_alive, valid)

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
        alive = (
            np.ones(p.shape[:-1], dtype=bool)
            if alive is None
            else np.broadcast_to(np.asarray(alive, dtype=bool), p.shape[:-1])
        )
        rel = p[..., None, :, :] - p[..., :, None, :]
        d2 = np.einsum("...k,...k->...", rel, rel)
        ok = alive[..., :, None] & alive[..., None, :] & ~np.eye(n, dtype=bool)
        return np.sqrt(np.where(ok, d2, np.inf).min(axis=-1))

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
        lead = p1.shape[:-1]
        alive = (
            np.ones(lead, dtype=bool)
            if alive is None
            else np.broadcast_to(np.asarray(alive, dtype=bool), lead)
        )
        a0, a1 = p0.reshape(-1, 3), p1.reshape(-1, 3)
        # ground
        g0 = self.height_above_ground(a0)
        g1 = self.height_above_ground(a1)
        with np.errstate(divide="ignore", invalid="ignore"):
            tg = np.where(g0 > 0, g0 / (g0 - g1), 0.0)
        tg = np.where(g1 <= 0, np.clip(tg, 0.0, 1.0), np.inf)
        # buildings
        tb, ib = self._swept_buildings(a0, a1)
        # uavs (pairwise over the last aircraft axis)
        if uavs and p1.ndim >= 2:
            tu, iu = _swept_uavs(p0, p1, alive, 2.0 * r_uav_collision)
            tu, iu = tu.reshape(-1), iu.reshape(-1)
        else:
            tu, iu = np.full(len(a1), np.inf), np.full(len(a1), -1)
        ts = np.stack([np.full_like(tg, np.inf), tg, tb, tu], axis=1)
        kind = np.argmin(ts, axis=1)
        t = ts[np.arange(len(ts)), kind]
        kind = np.where(np.isfinite(t) & alive.reshape(-1), kind, COLLISION_NONE)
        other = np.where(
            kind == COLLISION_BUILDING, ib, np.where(kind == COLLISION_UAV, iu, -1)
        )
        t = np.where(kind == COLLISION_NONE, np.inf, t)
        tt = np.where(np.isfinite(t), t, 1.0)[:, None]
        hit = a0 + tt * (a1 - a0)
        return Collision(
            kind.astype(np.int8).reshape(lead),
            other.reshape(lead),
            t.reshape(lead),
            hit.reshape(*lead, 3),
        )

    def _swept_buildings(self, a0: FloatArray, a1: FloatArray):
        """Earliest entry time (n,) and building index (n,) of point segments.

        Broad phase: only aircraft whose segment passes within a building's bounding
        circle (about the footprint centroid) go through the exact tests.
        """
        pk = self._pk
        n = len(a0)
        best_t = np.full(n, np.inf)
        best_i = np.full(n, -1)
        if self.n_buildings == 0:
            return best_t, best_i
        q0 = a0[:, :2]
        s = a1[:, :2] - q0
        wN = pk.centroid[:, 0] - q0[:, 0:1]  # (n, B)
        wE = pk.centroid[:, 1] - q0[:, 1:2]
        ss = np.maximum(s[:, 0:1] ** 2 + s[:, 1:2] ** 2, _EPS)
        t = np.clip((wN * s[:, 0:1] + wE * s[:, 1:2]) / ss, 0.0, 1.0)
        dN, dE = wN - t * s[:, 0:1], wE - t * s[:, 1:2]
        near = dN * dN + dE * dE <= (pk.bound_r + 1e-6) ** 2
        near &= np.minimum(-a0[:, 2:3], -a1[:, 2:3]) < pk.tops
        rows = np.flatnonzero(near.any(axis=1))
        if len(rows):
            best_t[rows], best_i[rows] = self._swept_exact(a0[rows], a1[rows])
        return best_t, best_i

    def _swept_exact(self, a0: FloatArray, a1: FloatArray):
        """Exact swept tests against every building (no broad phase)."""
        pk = self._pk
        n = len(a0)
        q0, q1 = a0[:, :2], a1[:, :2]
        h0, h1 = -a0[:, 2], -a1[:, 2]
        s = q1 - q0
        tops = pk.tops
        cands_t, cands_i = [], []
        # descents through a roof: t at which h crosses the roof, horizontal point there
        dh = h0 - h1
        with np.errstate(divide="ignore", invalid="ignore"):
            tr = (h0[:, None] - tops) / dh[:, None]  # (n, B)
        through = (h0[:, None] >= tops) & (h1[:, None] < tops)
        tr = np.where(through, tr, np.nan)
        if len(pk.poly_ids):
            # wall crossings: q0 + t s = a + u d
            wN = pk.ea[:, 0] - q0[:, 0:1]
            wE = pk.ea[:, 1] - q0[:, 1:2]
            den = s[:, 0:1] * pk.ed[:, 1] - s[:, 1:2] * pk.ed[:, 0]
            ok = np.abs(den) > 1e-12
            dsafe = np.where(ok, den, 1.0)
            t = (wN * pk.ed[:, 1] - wE * pk.ed[:, 0]) / dsafe
            u = (wN * s[:, 1:2] - wE * s[:, 0:1]) / dsafe
            hit = ok & (t >= 0) & (t <= 1) & (u >= 0) & (u <= 1)
            hit &= (h0[:, None] + t * (h1 - h0)[:, None]) < tops[pk.eowner]
            tw = np.where(hit, t, np.inf)
            e = np.argmin(tw, axis=1)
            cands_t.append(tw[np.arange(n), e])
            cands_i.append(pk.eowner[e])
            # roof entries and end points inside
            trp = tr[:, pk.eowner]  # (n, m)
            trs = np.where(np.isnan(trp), 0.0, trp)
            qrN = q0[:, 0:1] + trs * s[:, 0:1]
            qrE = q0[:, 1:2] + trs * s[:, 1:2]
            in_roof = self._crossing_parity(qrN, qrE) & ~np.isnan(tr[:, pk.poly_ids])
            cands_t.append(np.where(in_roof, tr[:, pk.poly_ids], np.inf).min(axis=1))
            cands_i.append(
                pk.poly_ids[
                    np.argmin(np.where(in_roof, tr[:, pk.poly_ids], np.inf), axis=1)
                ]
            )
            in_end = self._crossing_parity(q1[:, 0:1], q1[:, 1:2]) & (
                h1[:, None] < tops[pk.poly_ids]
            )
            cands_t.append(np.where(in_end.any(axis=1), 1.0, np.inf))
            cands_i.append(pk.poly_ids[np.argmax(in_end, axis=1)])
        if len(pk.circ_ids):
            c, R = pk.cc, pk.cr
            top_c = tops[pk.circ_ids]
            wv = q0[:, None, :] - c  # (n, c, 2)
            A = np.sum(s * s, axis=1)[:, None]
            Bq = 2.0 * np.sum(wv * s[:, None, :], axis=-1)
            C = np.sum(wv * wv, axis=-1) - R**2
            disc = Bq * Bq - 4 * A * C
            sq = np.sqrt(np.maximum(disc, 0.0))
            with np.errstate(divide="ignore", invalid="ignore"):
                t1 = np.where(A > 1e-12, (-Bq - sq) / (2 * A), np.inf)
            t1 = np.where(C <= 0, 0.0, t1)  # starts inside the footprint
            ok = (disc >= 0) & (t1 >= 0) & (t1 <= 1)
            ok &= (h0[:, None] + t1 * (h1 - h0)[:, None]) < top_c
            tw = np.where(ok, t1, np.inf)
            trc = tr[:, pk.circ_ids]
            trs = np.where(np.isnan(trc), 0.0, trc)
            qr = q0[:, None, :] + trs[..., None] * s[:, None, :]
            in_roof = ~np.isnan(trc) & (np.sum((qr - c) ** 2, axis=-1) <= R**2)
            tw = np.minimum(tw, np.where(in_roof, trc, np.inf))
            in_end = (np.sum((q1[:, None, :] - c) ** 2, axis=-1) < R**2) & (
                h1[:, None] < top_c
            )
            tw = np.minimum(tw, np.where(in_end, 1.0, np.inf))
            j = np.argmin(tw, axis=1)
            cands_t.append(tw[np.arange(n), j])
            cands_i.append(pk.circ_ids[j])
        ct = np.stack(cands_t, axis=1)
        ci = np.stack(cands_i, axis=1)
        k = np.argmin(ct, axis=1)
        best_t = ct[np.arange(n), k]
        best_i = np.where(np.isfinite(best_t), ci[np.arange(n), k], -1)
        return best_t, best_i


def _swept_uavs(p0: FloatArray, p1: FloatArray, alive: BoolArray, dmin: float):
    """Earliest time (..., n) within [0, 1] when a centre distance drops below dmin."""
    n = p0.shape[-2]
    r0 = p0[..., :, None, :] - p0[..., None, :, :]  # (..., n, n, 3) [self, other]
    dr = (p1[..., :, None, :] - p1[..., None, :, :]) - r0
    A = np.einsum("...k,...k->...", dr, dr)
    Bq = 2.0 * np.einsum("...k,...k->...", r0, dr)
    C = np.einsum("...k,...k->...", r0, r0) - dmin * dmin
    # closest approach within the step: quick exit when no pair comes close
    ts = np.clip(-0.5 * Bq / np.where(A > 0, A, 1.0), 0.0, 1.0)
    if not np.any(A * ts * ts + Bq * ts + C < 0):
        return np.full(p0.shape[:-1], np.inf), np.full(p0.shape[:-1], -1)
    disc = Bq * Bq - 4 * A * C
    with np.errstate(divide="ignore", invalid="ignore"):
        t1 = (-Bq - np.sqrt(np.maximum(disc, 0.0))) / (2 * np.where(A > 0, A, 1.0))
    t1 = np.where((A > 0) & (disc >= 0), t1, np.inf)
    t1 = np.where(C < 0, 0.0, t1)
    ok = (t1 >= 0) & (t1 <= 1)
    ok &= alive[..., :, None] & alive[..., None, :] & ~np.eye(n, dtype=bool)
    t = np.where(ok, t1, np.inf)
    j = np.argmin(t, axis=-1)
    tj = np.take_along_axis(t, j[..., None], axis=-1)[..., 0]
    return tj, np.where(np.isfinite(tj), j, -1)
