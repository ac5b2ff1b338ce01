"""Map layouts: the paper's city (PHYSICS.md §7.2), procedural cities, the Remark 3
trap, and GeoJSON footprint import.

Positions are NED metres (ground at D = 0, altitude ``h = -p_D``); footprints are
``(N, E)``. Starts and waypoints are plain read-only arrays for the scenario code.
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Mapping
from importlib import resources
from os import PathLike
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .urban import Box, Cylinder, HeightField, Polygon, UrbanMap, _convex_hull

__all__ = [
    "PAPER_STARTS",
    "PAPER_START_HEADING",
    "PAPER_WAYPOINTS",
    "PAPER_SWITCH_RADII",
    "TRAP_START",
    "TRAP_START_HEADING",
    "TRAP_WAYPOINTS",
    "EARTH_RADIUS",
    "manhattan_geojson_path",
    "paper_layout",
    "procedural_city",
    "trap_layout",
    "load_geojson",
    "example_geojson_path",
]

FloatArray = NDArray[np.float64]

EARTH_RADIUS = 6_371_008.8  # mean Earth radius, m (equirectangular projection)


def _ro(a) -> FloatArray:
    out = np.array(a, dtype=np.float64)
    out.setflags(write=False)
    return out


# --------------------------------------------------------------------------------------
# The paper's layout, PHYSICS.md §7.2
# --------------------------------------------------------------------------------------

#: (7, 3) start positions, NED m: UAV i at (-450 + 150 i, 0, -100).
PAPER_STARTS: FloatArray = _ro([[-450.0 + 150.0 * i, 0.0, -100.0] for i in range(7)])
#: Start heading (rad): east, wings level.
PAPER_START_HEADING: float = math.pi / 2
#: (2, 3) waypoints, NED m: WP1 on the ground east of the city, WP2 at 1000 m altitude.
PAPER_WAYPOINTS: FloatArray = _ro([[0.0, 3200.0, 0.0], [0.0, 6500.0, -1000.0]])
#: (2,) switch radii R_sw of the waypoints, m (PHYSICS.md §6.2); the last = arrival.
PAPER_SWITCH_RADII: FloatArray = _ro([300.0, 100.0])

# (north centre, height) per column; columns are 100 m wide E-ranges.
_PAPER_COLUMNS: tuple[tuple[float, tuple[tuple[float, float], ...]], ...] = (
    (950.0, ((-600.0, 120.0), (-200.0, 160.0), (200.0, 200.0), (600.0, 90.0))),
    (1450.0, ((-400.0, 120.0), (0.0, 160.0), (400.0, 200.0))),
    (1950.0, ((-600.0, 120.0), (-200.0, 160.0), (200.0, 200.0), (600.0, 90.0))),
    (2450.0, ((-400.0, 120.0), (0.0, 160.0), (400.0, 200.0))),
)


def paper_layout() -> UrbanMap:
    """The 14-building city of PHYSICS.md §7.2 on flat ground.

    Footprints are 100 m x 100 m, axis-aligned: columns A-D span E in [900, 1000],
    [1400, 1500], [1900, 2000], [2400, 2500]; each building spans
    N in [N_c - 50, N_c + 50]. Building order: column A (south to north), B, C, D,
    labelled ``"A0"``...``"D2"``.

    Returns:
        ``UrbanMap`` with 14 ``Box`` buildings.
    """
    boxes = []
    for col, (e_c, rows) in zip("ABCD", _PAPER_COLUMNS):
        for j, (n_c, h) in enumerate(rows):
            boxes.append(Box([n_c, e_c], [50.0, 50.0], h, name=f"{col}{j}"))
    return UrbanMap(boxes, name="paper")


# --------------------------------------------------------------------------------------
# Procedural city
# --------------------------------------------------------------------------------------


def procedural_city(
    rng: np.random.Generator | int | None = 0,
    *,
    n_blocks: tuple[int, int] = (6, 8),
    origin_ne: tuple[float, float] = (-700.0, 700.0),
    block_size: float = 120.0,
    street_width: float = 60.0,
    lots_per_block: tuple[int, int] = (1, 2),
    height_range: tuple[float, float] = (50.0, 220.0),
    fill_probability: float = 0.85,
    setback: float = 6.0,
    yaw_jitter: float = 0.0,
    tower_probability: float = 0.0,
    ground: HeightField | None = None,
) -> UrbanMap:
    """A seeded grid city: blocks separated by streets, each block split into lots.

    The grid starts at ``origin_ne`` (south-west corner of the first block) and has
    ``n_blocks = (rows along N, columns along E)`` blocks of ``block_size`` with
    ``street_width`` streets between them. Each block is split into a random number of
    lots (``lots_per_block`` is the inclusive range per axis); each lot holds a box
    building with probability ``fill_probability``, set back ``setback`` from the lot
    edge, with a uniform height in ``height_range`` and optionally a yaw jitter
    (rad, uniform in ``[-yaw_jitter, yaw_jitter]``). With ``tower_probability`` a lot
    holds a cylinder tower instead. The same seed always gives the same map.

    Args:
        rng: a ``numpy.random.Generator`` or an int seed.
        n_blocks, origin_ne, block_size, street_width, lots_per_block, height_range,
            fill_probability, setback, yaw_jitter, tower_probability: see above
            (metres, rad).
        ground: optional ``HeightField``.

    Returns:
        ``UrbanMap``.
    """
    rng = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
    lo, hi = lots_per_block
    if not (1 <= lo <= hi):
        raise ValueError(f"lots_per_block must be 1 <= lo <= hi, got {lots_per_block}")
    pitch = block_size + street_width
    buildings = []
    for bi in range(n_blocks[0]):
        for bj in range(n_blocks[1]):
            n0 = origin_ne[0] + bi * pitch
            e0 = origin_ne[1] + bj * pitch
            kn, ke = rng.integers(lo, hi + 1, size=2)
            ln, le = block_size / kn, block_size / ke
            for i in range(kn):
                for j in range(ke):
                    draws = rng.random(3)
                    h = rng.uniform(*height_range)
                    yaw = rng.uniform(-yaw_jitter, yaw_jitter) if yaw_jitter else 0.0
                    if draws[0] > fill_probability:
                        continue
                    c = [n0 + (i + 0.5) * ln, e0 + (j + 0.5) * le]
                    half = [0.5 * ln - setback, 0.5 * le - setback]
                    if min(half) <= 1.0:
                        continue
                    name = f"b{bi}_{bj}_{i}{j}"
                    if draws[1] < tower_probability:
                        buildings.append(Cylinder(c, min(half), h, name=name))
                    else:
                        buildings.append(Box(c, half, h, yaw=yaw, name=name))
    return UrbanMap(buildings, ground=ground, name="procedural")


# --------------------------------------------------------------------------------------
# Remark 3 trap
# --------------------------------------------------------------------------------------

#: (3,) trap start, NED m: west of the pocket, flying east.
TRAP_START: FloatArray = _ro([0.0, 0.0, -100.0])
#: Trap start heading (rad): east.
TRAP_START_HEADING: float = math.pi / 2
#: (1, 3) trap waypoint behind (east of) the pocket, NED m.
TRAP_WAYPOINTS: FloatArray = _ro([[0.0, 2400.0, -100.0]])


def trap_layout(
    *,
    mouth_e: float = 1000.0,
    depth: float = 300.0,
    inner_width: float = 240.0,
    wall: float = 40.0,
    height: float = 200.0,
) -> UrbanMap:
    """A U-shaped pocket of three buildings that opens west, toward the UAV.

    The paper's Remark 3 case: with ``TRAP_START`` flying east toward
    ``TRAP_WAYPOINTS[0]`` behind the back wall, waypoint tracking leads straight into
    the pocket, where local collision avoidance can be trapped.

    Args:
        mouth_e: E of the pocket's open (west) end, m.
        depth: inner depth along E, m.
        inner_width: inner width along N (centred on N = 0), m.
        wall: wall thickness, m.
        height: building height, m (above the 100 m start altitude by default).

    Returns:
        ``UrbanMap`` with buildings ``"north"``, ``"back"``, ``"south"``.
    """
    half_in = 0.5 * inner_width
    e_back = mouth_e + depth
    side_len = depth + wall
    n_side = half_in + 0.5 * wall
    buildings = [
        Box(
            [n_side, mouth_e + 0.5 * side_len],
            [0.5 * wall, 0.5 * side_len],
            height,
            name="north",
        ),
        Box([0.0, e_back + 0.5 * wall], [half_in, 0.5 * wall], height, name="back"),
        Box(
            [-n_side, mouth_e + 0.5 * side_len],
            [0.5 * wall, 0.5 * side_len],
            height,
            name="south",
        ),
    ]
    return UrbanMap(buildings, name="trap")


# --------------------------------------------------------------------------------------
# GeoJSON
# --------------------------------------------------------------------------------------

_NUM = re.compile(r"[-+]?\d+(?:[.,]\d+)?")


def _parse_number(value: Any) -> float | None:
    """A float from a number or a string such as ``"12.5"``, ``"12 m"``, ``"3,5"``."""
    if value is None or isinstance(value, bool):
        return None
    if isinstance(value, int | float):
        x = float(value)
    else:
        m = _NUM.search(str(value))
        if m is None:
            return None
        x = float(m.group(0).replace(",", "."))
    return x if math.isfinite(x) and x > 0 else None


def example_geojson_path():
    """Path (``importlib.resources`` traversable) of the bundled synthetic example."""
    return resources.files("uav_subsume_env.world").joinpath(
        "data/example_city.geojson"
    )


def manhattan_geojson_path():
    """Path (``importlib.resources`` traversable) of the bundled real district:
    1,239 building footprints of Manhattan's Upper East Side with heights, from
    OpenStreetMap. (c) OpenStreetMap contributors, ODbL (see ``data/README.md``)."""
    return resources.files("uav_subsume_env.world").joinpath(
        "data/manhattan_upper_east_side.geojson"
    )


#: GeoJSON ``crs`` names that mean WGS84 longitude / latitude (RFC 7946's only CRS).
_WGS84_NAMES = (
    "urn:ogc:def:crs:OGC:1.3:CRS84",
    "urn:ogc:def:crs:OGC::CRS84",
    "urn:ogc:def:crs:EPSG::4326",
    "EPSG:4326",
    "CRS84",
)


def _check_crs(data: Mapping[str, Any], projected: bool) -> None:
    """One-line errors for a coordinate system :func:`load_geojson` cannot read."""
    crs = data.get("crs")
    if crs is None or projected:
        return
    props = crs.get("properties") if isinstance(crs, Mapping) else None
    name = str((props or {}).get("name", crs))
    if name not in _WGS84_NAMES:
        raise ValueError(
            f"GeoJSON: coordinate system {name!r} is not WGS84 lon/lat; reproject "
            "to EPSG:4326 (RFC 7946), or pass projected=True for local metres [E, N]"
        )


def load_geojson(
    source: str | PathLike | Mapping[str, Any],
    *,
    height_property: str = "height",
    levels_property: str = "building:levels",
    level_height: float = 3.0,
    default_height: float | None = None,
    origin_latlon: tuple[float, float] | None = None,
    projected: bool = False,
    min_area: float = 1.0,
    ground: HeightField | None = None,
    name: str = "geojson",
    invalid: str = "error",
) -> UrbanMap:
    """Buildings from a GeoJSON FeatureCollection of footprints.

    ``Polygon`` and ``MultiPolygon`` geometries are read (each part of a MultiPolygon is
    its own building, with the feature's height); only exterior rings are used, holes
    (courtyards) are filled. Other geometry types are skipped. Coordinates are WGS84
    ``[lon, lat]`` projected to local (N, E) metres by an equirectangular projection
    about ``origin_latlon`` (default: the centre of the bounding box of all
    footprints): ``N = R (lat - lat0)``, ``E = R cos(lat0) (lon - lon0)`` with R the
    mean Earth radius, angles in radians. With ``projected=True`` the coordinates are
    already metres as ``[x = E, y = N]`` (GeoJSON's x, y order) and are used as they
    are.

    Height per feature: ``properties[height_property]`` (number or string such as
    ``"12 m"``), else ``properties[levels_property] * level_height``, else
    ``default_height``; if none applies a ``ValueError`` names the feature.

    One-line ``ValueError``s: a ``crs`` member other than WGS84 (unless
    ``projected``), lon/lat outside [-180, 180] x [-90, 90] (metres given as degrees),
    a missing height, and a file with no usable footprint.

    Args:
        source: a path to a ``.geojson`` file, a JSON string, or the parsed dict.
        height_property, levels_property, level_height, default_height: see above.
        origin_latlon: projection origin ``(lat, lon)`` in degrees.
        projected: coordinates are already local metres ``[E, N]``.
        min_area: footprints smaller than this (m^2) are dropped (slivers).
        ground: optional ``HeightField``.
        name: the map's name.
        invalid: a footprint the map cannot take (self-intersecting, zero area,
            non-positive height): ``"error"`` (a one-line ``ValueError`` naming it),
            ``"skip"`` (dropped), or ``"hull"`` (a self-intersecting ring replaced by
            its convex hull, which holds it; other faults still raise).

    Returns:
        ``UrbanMap``; building names are the feature ``id`` (or ``properties.name``, or
        the feature index), with ``#k`` appended for MultiPolygon parts.
    """
    if invalid not in ("error", "skip", "hull"):
        raise ValueError(
            f"load_geojson: invalid must be 'error', 'skip' or 'hull', got {invalid!r}"
        )
    data = _read_json(source)
    if data.get("type") == "Feature":
        features = [data]
    elif data.get("type") == "FeatureCollection":
        features = data.get("features", [])
    else:
        raise ValueError(
            "GeoJSON: expected a FeatureCollection or a Feature, got "
            f"type={data.get('type')!r}"
        )
    _check_crs(data, projected)
    rings: list[tuple[str, np.ndarray, float]] = []
    for k, feat in enumerate(features):
        geom = feat.get("geometry") or {}
        props = feat.get("properties") or {}
        gtype = geom.get("type")
        if gtype == "Polygon":
            parts = [geom["coordinates"]]
        elif gtype == "MultiPolygon":
            parts = geom["coordinates"]
        else:
            continue
        label = str(feat.get("id", props.get("name", k)))
        h = _parse_number(props.get(height_property))
        if h is None:
            lv = _parse_number(props.get(levels_property))
            h = None if lv is None else lv * level_height
        if h is None:
            h = default_height
        if h is None:
            raise ValueError(
                f"GeoJSON feature {label!r} (index {k}): no {height_property!r} or "
                f"{levels_property!r} property and no default_height given"
            )
        for j, poly in enumerate(parts):
            ring = np.asarray(poly[0], dtype=np.float64)[:, :2]
            part = label if len(parts) == 1 else f"{label}#{j}"
            rings.append((part, ring, float(h)))
    if projected:
        conv = [(nm, r[:, ::-1], h) for nm, r, h in rings]
    else:
        for nm, r, _ in rings:
            if not (
                np.all(np.abs(r[:, 0]) <= 180.0) and np.all(np.abs(r[:, 1]) <= 90.0)
            ):
                raise ValueError(
                    f"GeoJSON feature {nm!r}: coordinates outside lon/lat range "
                    f"(first vertex {r[0].tolist()}); projected metres need "
                    "projected=True"
                )
        if origin_latlon is None:
            allp = (
                np.concatenate([r for _, r, _ in rings]) if rings else np.zeros((1, 2))
            )
            lon0 = 0.5 * (allp[:, 0].min() + allp[:, 0].max())
            lat0 = 0.5 * (allp[:, 1].min() + allp[:, 1].max())
        else:
            lat0, lon0 = origin_latlon
        coslat = math.cos(math.radians(lat0))
        conv = []
        for nm, r, h in rings:
            north = EARTH_RADIUS * np.radians(r[:, 1] - lat0)
            east = EARTH_RADIUS * coslat * np.radians(r[:, 0] - lon0)
            conv.append((nm, np.stack([north, east], axis=1), h))
    buildings = []
    for nm, v, h in conv:
        if len(v) > 1 and np.allclose(v[0], v[-1]):
            v = v[:-1]
        x, y = v[:, 0], v[:, 1]
        area = 0.5 * abs(float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y)))
        if len(v) < 3 or area < min_area:
            continue
        try:
            poly = Polygon(v, h, name=nm)
        except ValueError as err:
            if invalid == "skip":
                continue
            if invalid != "hull":
                raise ValueError(f"GeoJSON: {err}") from None
            # the convex hull holds the whole footprint (conservative); it cures a
            # self-intersection, and raises again for any other fault
            poly = Polygon(_convex_hull(v), h, name=nm)
        buildings.append(poly)
    if not buildings:
        raise ValueError(
            f"GeoJSON: no usable building footprint in {len(features)} features "
            f"(Polygon or MultiPolygon rings of >= 3 vertices and >= {min_area} m^2)"
        )
    return UrbanMap(buildings, ground=ground, name=name)


def _read_json(source: str | PathLike | Mapping[str, Any]) -> dict:
    if isinstance(source, Mapping):
        return dict(source)
    if hasattr(source, "read_text"):  # importlib Traversable / pathlib.Path
        return json.loads(source.read_text(encoding="utf-8"))
    s = str(source)
    if s.lstrip().startswith("{"):
        return json.loads(s)
    with open(s, encoding="utf-8") as f:
        return json.load(f)
