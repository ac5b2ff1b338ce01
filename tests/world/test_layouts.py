"""Layouts: the paper's city, procedural cities, the trap, GeoJSON import."""

import json
import math

import numpy as np
import pytest

from uav_subsume_env.world import (
    EARTH_RADIUS,
    PAPER_START_HEADING,
    PAPER_STARTS,
    PAPER_WAYPOINTS,
    TRAP_START,
    TRAP_WAYPOINTS,
    Box,
    Cylinder,
    example_geojson_path,
    load_geojson,
    paper_layout,
    procedural_city,
    trap_layout,
)


def test_paper_layout_exact():
    m = paper_layout()
    assert m.n_buildings == 14
    expected = {
        (900, 1000): [(-600, 120), (-200, 160), (200, 200), (600, 90)],
        (1400, 1500): [(-400, 120), (0, 160), (400, 200)],
        (1900, 2000): [(-600, 120), (-200, 160), (200, 200), (600, 90)],
        (2400, 2500): [(-400, 120), (0, 160), (400, 200)],
    }
    got = []
    for i in range(14):
        fp = m.footprint(i)
        got.append(
            (
                (fp[:, 1].min(), fp[:, 1].max()),
                (fp[:, 0].min(), fp[:, 0].max()),
                m.tops[i],
            )
        )
    want = [
        ((e0, e1), (n - 50, n + 50), h)
        for (e0, e1), rows in expected.items()
        for n, h in rows
    ]
    assert np.allclose(
        np.array([np.r_[a, b, c] for a, b, c in got]),
        np.array([np.r_[a, b, c] for a, b, c in want]),
    )
    assert np.all(m.tops > 40.0)
    assert PAPER_STARTS.shape == (7, 3)
    assert np.allclose(PAPER_STARTS[:, 0], -450 + 150 * np.arange(7))
    assert np.allclose(PAPER_STARTS[:, 1:], [0.0, -100.0])
    assert np.allclose(PAPER_WAYPOINTS, [[0, 3200, 0], [0, 6500, -1000]])
    assert PAPER_START_HEADING == pytest.approx(math.pi / 2)
    assert not PAPER_STARTS.flags.writeable
    assert not m.inside_building(PAPER_STARTS).any()


def test_procedural_city_deterministic():
    a = procedural_city(7)
    b = procedural_city(np.random.default_rng(7))
    c = procedural_city(8)
    assert a.n_buildings == b.n_buildings > 10
    assert np.array_equal(a.edges, b.edges) and np.array_equal(a.tops, b.tops)
    assert not (a.n_buildings == c.n_buildings and np.array_equal(a.tops, c.tops))
    lo, hi = 50.0, 220.0
    assert np.all((a.tops >= lo) & (a.tops <= hi))
    t = procedural_city(3, tower_probability=0.5, yaw_jitter=0.2)
    assert any(isinstance(x, Cylinder) for x in t.buildings)
    assert any(isinstance(x, Box) and x.yaw != 0.0 for x in t.buildings)
    # streets stay clear: the centre line of the first street is outside all blocks
    s = procedural_city(1, n_blocks=(3, 3), origin_ne=(0.0, 0.0))
    e_street = 120.0 + 30.0
    p = np.column_stack(
        [np.linspace(-10, 600, 200), np.full(200, e_street), np.full(200, -20.0)]
    )
    assert not s.inside_building(p).any()


def test_trap_opens_toward_start():
    m = trap_layout()
    names = [b.name for b in m.buildings]
    assert names == ["north", "back", "south"]
    # the straight line from the start to the waypoint hits the back wall
    t = np.linspace(0, 1, 5000)[:, None]
    line = TRAP_START + t * (TRAP_WAYPOINTS[0] - TRAP_START)
    hit = m.inside_building(line)
    first = np.argmax(hit)
    assert hit.any()
    assert m.closest_building_points(line[first]).index == 1
    # the mouth is open: points inside the pocket, west of the back wall, are free
    pocket = np.array([[0.0, 1050.0, -100.0], [100.0, 1200.0, -100.0]])
    assert not m.inside_building(pocket).any()
    # closed on three sides: rays north, south and east from the pocket hit walls
    c = np.array([0.0, 1150.0, -100.0])
    for d in ([1, 0, 0], [-1, 0, 0], [0, 1, 0]):
        ray = c + np.linspace(0, 400, 2000)[:, None] * np.array(d, float)
        assert m.inside_building(ray).any()
    ray = c + np.linspace(0, 400, 2000)[:, None] * np.array([0.0, -1.0, 0.0])
    assert not m.inside_building(ray).any()
    assert np.all(m.tops > -TRAP_START[2])


def test_example_geojson_loads():
    m = load_geojson(example_geojson_path())
    names = [b.name for b in m.buildings]
    assert 10 <= m.n_buildings <= 20
    assert "campus#0" in names and "campus#1" in names
    tops = dict(zip(names, m.tops))
    assert tops["slab_3"] == pytest.approx(18 * 3.0)  # from building:levels
    assert tops["tower_1"] == pytest.approx(142.0)  # "142 m"
    assert tops["annex"] == pytest.approx(36.0)  # levels as a string
    # local metres: the city spans a few hundred metres around the origin
    b = m.bounds()
    assert np.all(np.abs(b) < 1000) and np.all(b[1] - b[0] > 300)
    # the L-shaped block is kept non-convex: its notch is outside
    i = names.index("l_block")
    fp = m.footprint(i)
    assert len(fp) == 6


def _to_geojson(m, lat0, lon0):
    feats = []
    coslat = math.cos(math.radians(lat0))
    for i, b in enumerate(m.buildings):
        fp = m.footprint(i)
        lat = lat0 + np.degrees(fp[:, 0] / EARTH_RADIUS)
        lon = lon0 + np.degrees(fp[:, 1] / (EARTH_RADIUS * coslat))
        ring = np.column_stack([lon, lat]).tolist()
        feats.append(
            {
                "type": "Feature",
                "id": b.name,
                "properties": {"height": float(m.tops[i])},
                "geometry": {"type": "Polygon", "coordinates": [ring + ring[:1]]},
            }
        )
    return {"type": "FeatureCollection", "features": feats}


def test_geojson_round_trip(tmp_path):
    m = load_geojson(example_geojson_path(), origin_latlon=(47.37, 8.54))
    gj = _to_geojson(m, 47.37, 8.54)
    path = tmp_path / "rt.geojson"
    path.write_text(json.dumps(gj))
    m2 = load_geojson(path, origin_latlon=(47.37, 8.54))
    assert m2.n_buildings == m.n_buildings
    assert np.allclose(m2.edges, m.edges, atol=1e-6)
    assert np.allclose(m2.tops, m.tops)
    # from a JSON string and a dict too
    assert load_geojson(json.dumps(gj), origin_latlon=(47.37, 8.54)).n_buildings == (
        m.n_buildings
    )
    # projected coordinates: [x = E, y = N] metres
    proj = {
        "type": "FeatureCollection",
        "features": [
            {
                "type": "Feature",
                "properties": {"height": 30},
                "geometry": {
                    "type": "Polygon",
                    "coordinates": [
                        [[100, 0], [120, 0], [120, 10], [100, 10], [100, 0]]
                    ],
                },
            }
        ],
    }
    mp = load_geojson(proj, projected=True)
    fp = mp.footprint(0)
    assert np.allclose(fp[:, 0].min(), 0) and np.allclose(fp[:, 1].min(), 100)
    assert np.allclose(fp[:, 1].max(), 120)


def test_geojson_missing_height():
    gj = {
        "type": "FeatureCollection",
        "features": [
            {
                "type": "Feature",
                "id": "shed",
                "properties": {},
                "geometry": {
                    "type": "Polygon",
                    "coordinates": [[[0, 0], [1e-4, 0], [1e-4, 1e-4], [0, 0]]],
                },
            }
        ],
    }
    with pytest.raises(ValueError, match="shed"):
        load_geojson(gj)
    m = load_geojson(gj, default_height=9.0)
    assert m.tops[0] == pytest.approx(9.0)
    with pytest.raises(ValueError, match="FeatureCollection"):
        load_geojson({"type": "Point", "coordinates": [0, 0]})


def _square(lon=0.0, lat=0.0, d=1e-4):
    return [[lon, lat], [lon + d, lat], [lon + d, lat + d], [lon, lat + d], [lon, lat]]


def _fc(*rings, height=10.0, crs=None):
    gj = {
        "type": "FeatureCollection",
        "features": [
            {
                "type": "Feature",
                "id": f"b{k}",
                "properties": {"height": height},
                "geometry": {"type": "Polygon", "coordinates": [r]},
            }
            for k, r in enumerate(rings)
        ],
    }
    if crs is not None:
        gj["crs"] = {"type": "name", "properties": {"name": crs}}
    return gj


def test_geojson_one_line_errors():
    def err(gj, **kw) -> str:
        with pytest.raises(ValueError) as e:
            load_geojson(gj, **kw)
        msg = str(e.value)
        assert "\n" not in msg
        return msg

    # no usable footprint: only points, or only slivers
    points = {
        "type": "FeatureCollection",
        "features": [{"type": "Feature", "geometry": {"type": "Point",
                                                      "coordinates": [0, 0]}}],
    }  # fmt: skip
    assert "no usable building footprint" in err(points)
    assert "no usable building footprint" in err(_fc(_square(d=1e-7)))
    # a CRS it cannot read, and metres given as degrees
    assert "EPSG:3857" in err(_fc(_square(), crs="EPSG:3857"))
    assert "lon/lat range" in err(_fc(_square(lon=5e5, lat=4e6, d=10.0)))
    wgs = load_geojson(_fc(_square(), crs="urn:ogc:def:crs:OGC:1.3:CRS84"))
    assert wgs.n_buildings == 1
    # the same metres with projected=True load (the crs member is then ignored)
    m = load_geojson(_fc(_square(lon=5e5, lat=4e6, d=10.0), crs="EPSG:3857"),
                     projected=True)  # fmt: skip
    assert m.n_buildings == 1
    # a self-intersecting footprint: named, skipped, or its convex hull
    bow = [[0, 0], [3e-4, 2e-4], [3e-4, 0], [0, 1e-4], [0, 0]]  # lobes of unequal area
    assert "b1" in err(_fc(_square(lon=1e-3), bow)) and "self-intersects" in err(
        _fc(bow)
    )
    assert load_geojson(_fc(_square(lon=1e-3), bow), invalid="skip").n_buildings == 1
    hull = load_geojson(_fc(bow), invalid="hull", origin_latlon=(0.0, 0.0))
    assert len(hull.footprint(0)) == 4  # the bow tie's square hull
    assert "invalid" in err(_fc(bow), invalid="mend")


def test_manhattan_ships_with_its_attribution():
    from uav_subsume_env.envs.scenario import make_scenario
    from uav_subsume_env.world import manhattan_geojson_path

    readme = manhattan_geojson_path().parent.joinpath("README.md").read_text()
    assert "(c) OpenStreetMap contributors, ODbL" in readme
    sc = make_scenario("manhattan")
    w = sc.build_world()
    assert w.n_buildings == 1239 and w.name == "manhattan"
    tops = np.asarray(w.tops)
    assert tops.min() >= 3.0 and tops.max() == pytest.approx(160.0)
    starts, _ = sc.nominal_starts(w)
    h = -starts[:, 2]
    assert (tops > h.min()).any() and (tops < h.min()).any()  # below and above
    assert sc.flyability(w).flyable
    with pytest.raises(ValueError, match="n_uavs"):
        make_scenario("manhattan", n_uavs=0)
