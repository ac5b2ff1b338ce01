"""The compiled world queries against the golden set of the numpy engine.

``record_world.py`` recorded, on four maps, one call of every public ``UrbanMap`` query
for 1,000 random aircraft (and 100 envs x 10 UAVs); this replays the stored inputs.
Floats match to 1e-10 relative (1e-9 m absolute), discrete outputs exactly.

One deliberate difference: the numpy engine's crossing-number test took an edge's end
as ``a + d`` (rounded) instead of the next vertex, so a point at exactly the N of such
a vertex could count as inside a footprint far to its east (3 recorded points of
``geo_hf``, 90-160 m west of the ``courtyard`` building). The compiled test uses the
next vertex itself; those points are checked against the geometry instead.
"""

import importlib.util
from pathlib import Path

import numpy as np
import pytest

from uav_subsume_env.world import DetectionBox

HERE = Path(__file__).resolve().parent
MAPS = ("paper", "city", "city_hf", "geo_hf")
INPUTS = {
    "map_edges", "map_tops", "p", "v", "x_w", "bp_index", "box", "detect_k", "pe",
    "pe1", "ve", "xwe", "ywe", "alive", "uav_r", "col_p0", "col_p1",
}  # fmt: skip


ARTIFACT_KEYS = ("inside_building", "bd3_distance", "bd3_index", "wall_clearance")


def parity_artifacts(m, d, got) -> np.ndarray:
    """Points the numpy engine, not the compiled code, called inside a building, and
    that lie in the interior of no footprint's bounding box below its roof: the
    artifacts of its crossing-number test."""
    p = d["p"]
    h = -p[:, 2]
    interior = np.zeros(len(p), dtype=bool)
    for b in range(m.n_buildings):
        fp = m.footprint(b)
        lo, hi = fp.min(axis=0), fp.max(axis=0)
        inn = np.all((p[:, :2] > lo) & (p[:, :2] < hi), axis=1)
        interior |= inn & (h < m.tops[b])
    return d["inside_building"] & ~got["inside_building"] & ~interior


def test_vertex_row_is_outside():
    """A point west of a footprint at exactly a vertex's N is outside (see above)."""
    from uav_subsume_env.world import example_geojson_path, load_geojson

    m = load_geojson(example_geojson_path())
    b = [x.name for x in m.buildings].index("courtyard")
    v = m.buildings[b].vertices_ne
    for n in v[:, 0]:
        for e in (v[:, 1].min() - 160.0, v[:, 1].max() + 30.0):
            assert not m.inside_building([n, e, -5.0])
    mid = v.mean(axis=0)
    assert m.inside_building([mid[0], mid[1], -5.0])


def _recorder():
    spec = importlib.util.spec_from_file_location(
        "record_world", HERE / "record_world.py"
    )
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="module")
def maps():
    return _recorder().build_maps()


def replay(m, d) -> dict:
    """Outputs of the current code on the stored inputs, under the stored keys."""
    out: dict = {}
    p, v, xw = d["p"], d["v"], d["x_w"]
    ne = p[:, :2]
    out["ground_height"] = m.ground_height(ne)
    out["ground_normal"] = m.ground_normal(ne)
    out["height_above_ground"] = m.height_above_ground(p)
    for closest in (False, True):
        g = m.ground(p, v, closest=closest)
        for f in g._fields:
            out[f"ground{int(closest)}_{f}"] = getattr(g, f)
    g = m.ground(p)
    for f in g._fields:
        out[f"ground_nov_{f}"] = getattr(g, f)
    L, W, H, r, margin = d["box"]
    box = DetectionBox(L, W, H, r, margin)
    for tag, vv, mg in (
        ("cb", v, None),
        ("cbm", v, margin),
        ("cb0", None, 0.0),
        ("cbnov", None, None),
    ):
        c = m.closest_building_points(p, vv, roof_margin=mg)
        for f in c._fields:
            out[f"{tag}_{f}"] = getattr(c, f)
    for tag, vv in (("bp", v), ("bpnov", None)):
        pp, pd, dd = m.building_points(p, d["bp_index"], vv)
        out[f"{tag}_p_o_n"], out[f"{tag}_p_o_dot_n"] = pp, pd
        out[f"{tag}_distance"] = dd
    out["inside_building"] = m.inside_building(p)
    out["bd3_distance"], out["bd3_index"] = m.building_distance_3d(p)
    out["wall_clearance"] = m.wall_clearance(p)
    for tag, vv, k in (("det", v, int(d["detect_k"])), ("det2nov", None, 2)):
        det = m.detect(p, xw, box, vv, k=k)
        for f in det._fields:
            out[f"{tag}_{f}"] = getattr(det, f)
    r_uav, prox, r_col = d["uav_r"]
    for tag, yw in (("du", None), ("duy", d["ywe"])):
        du = m.detect_uavs(
            d["pe"], d["ve"], d["xwe"], d["alive"], box, r_uav=r_uav, proximity=prox,
            y_w_n=yw,
        )  # fmt: skip
        for f in du._fields:
            out[f"{tag}_{f}"] = getattr(du, f)
    out["minu"] = m.min_uav_distance(d["pe"], d["alive"])
    out["minu_all"] = m.min_uav_distance(d["pe"])
    c0, c1 = d["col_p0"], d["col_p1"]
    for tag, al, uavs in (("col", d["alive"], True), ("colnu", None, False)):
        col = m.collisions(c0, c1, al, r_col, uavs=uavs)
        for f in col._fields:
            out[f"{tag}_{f}"] = getattr(col, f)
    U = c0.shape[1]
    col = m.collisions(c0.reshape(-1, 3)[:U], c1.reshape(-1, 3)[:U], None, 1.5)
    for f in col._fields:
        out[f"col2d_{f}"] = getattr(col, f)
    return out


@pytest.mark.parametrize("name", MAPS)
def test_golden_world(maps, name):
    m = maps[name]
    with np.load(HERE / f"world_{name}.npz") as f:
        d = dict(f)
    assert np.array_equal(m.edges, d["map_edges"])
    assert np.array_equal(m.tops, d["map_tops"])
    got = replay(m, d)
    assert set(got) | INPUTS == set(d), set(d) ^ (set(got) | INPUTS)
    fix = parity_artifacts(m, d, got)
    assert fix.sum() <= (3 if name == "geo_hf" else 0)
    assert np.all(got["bd3_distance"][fix] >= d["bd3_distance"][fix])
    assert np.all(got["wall_clearance"][fix] >= 0)
    for key, ref in d.items():
        if key in INPUTS:
            continue
        new = got[key]
        if key.endswith("inside") or key in ARTIFACT_KEYS:
            new, ref = new[~fix], ref[~fix]
        assert new.shape == ref.shape and new.dtype == ref.dtype, key
        if ref.dtype.kind == "f":
            np.testing.assert_allclose(new, ref, rtol=1e-10, atol=1e-9, err_msg=key)
        else:
            np.testing.assert_array_equal(new, ref, err_msg=key)
