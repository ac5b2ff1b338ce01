"""Record the golden set of the world queries (``world/urban.py``), numpy engine.

Run it against the original numpy engine (a checkout of the commit before the compiled
core, e.g. the worktree ``/work/numpy_ref``)::

    PYTHONPATH=/work/numpy_ref python tests/golden/record_world.py

For each map of ``build_maps()`` (the paper layout, a procedural city with towers and
yawed boxes, the same generator on a ``HeightField`` ground, and the GeoJSON example
with two cylinders on a ``HeightField``) it draws, with a fixed seed, 1,000 positions,
ground velocities and air-velocity directions (near walls, among and inside buildings,
above roofs, near and below the ground, far away), plus 100 envs x 10 UAVs and swept
segments (some crossing walls, roofs, the ground and each other), and stores the inputs
and the outputs of one call of every public ``UrbanMap`` query in
``tests/golden/world_<map>.npz``. ``test_golden_world.py`` replays the inputs on the
current code.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

N = 1000  # aircraft per query
E, U = 100, 10  # envs x UAVs for the pairwise queries and the swept collisions
SEED = 20240611


def _hf(seed: int, origin, n: int, spacing: float):
    from uav_subsume_env.world import HeightField

    rng = np.random.default_rng(seed)
    z = rng.uniform(0.0, 25.0, size=(n, n + 3))
    z[0, :] = 0.0  # a flat strip at the southern edge
    return HeightField(origin, [spacing, 0.8 * spacing], z)


def build_maps() -> dict:
    """The maps of the golden set, by name (pure functions of the package layouts)."""
    from uav_subsume_env.world import (
        Cylinder,
        UrbanMap,
        example_geojson_path,
        load_geojson,
        paper_layout,
        procedural_city,
    )

    geo = load_geojson(example_geojson_path())
    hf_geo = _hf(3, [-400.0, -420.0], 14, 60.0)
    extra = [
        Cylinder([-380.0, 350.0], 20.0, 70.0, name="cyl_a"),
        Cylinder([380.0, -360.0], 8.0, 150.0, name="cyl_b"),
    ]
    return {
        "paper": paper_layout(),
        "city": procedural_city(
            5, n_blocks=(4, 5), tower_probability=0.3, yaw_jitter=0.3
        ),
        "city_hf": procedural_city(
            11,
            n_blocks=(3, 4),
            tower_probability=0.2,
            yaw_jitter=0.2,
            ground=_hf(2, [-800.0, 600.0], 12, 90.0),
        ),
        "geo_hf": UrbanMap(list(geo.buildings) + extra, ground=hf_geo, name="geo_hf"),
    }


def _unit(x):
    return x / np.linalg.norm(x, axis=-1, keepdims=True)


def _wall_points(m, rng, n):
    """Random wall points (n, 2), their outward-ish normal (n, 2) and owner (n,)."""
    b = rng.integers(0, m.n_buildings, size=n)
    pts, nrm = np.empty((n, 2)), np.empty((n, 2))
    for k, i in enumerate(b):
        fp = m.footprint(i)
        j = rng.integers(0, len(fp))
        a0, a1 = fp[j], fp[(j + 1) % len(fp)]
        t = rng.uniform(0.0, 1.0) if rng.random() < 0.9 else float(rng.integers(0, 2))
        pts[k] = a0 + t * (a1 - a0)
        d = a1 - a0
        nn = np.array([d[1], -d[0]])
        cen = fp.mean(axis=0)
        nn = nn if np.dot(nn, pts[k] - cen) >= 0 else -nn
        nrm[k] = nn / np.linalg.norm(nn)
    return pts, nrm, b


def _ground(m, ne):
    return m.ground_height(ne)


def sample_points(m, rng, n=N):
    """Positions (n, 3) near and among buildings, some inside, various altitudes."""
    lo, hi = m.bounds()
    lo, hi = lo - 150.0, hi + 150.0
    tops = m.tops
    top_max = float(tops.max()) if len(tops) else 100.0
    kinds = rng.choice(6, size=n, p=[0.3, 0.3, 0.12, 0.1, 0.08, 0.1])
    p = np.empty((n, 3))
    for k in range(n):
        c = kinds[k]
        if c == 0:  # anywhere over the map
            ne = rng.uniform(lo, hi)
            h = rng.uniform(0.0, 1.3 * top_max)
        elif c == 1:  # near a wall, either side
            wp, nn, b = _wall_points(m, rng, 1)
            ne = wp[0] + nn[0] * rng.uniform(-25.0, 40.0)
            h = rng.uniform(0.0, 1.2 * tops[b[0]])
        elif c == 2:  # around a roof
            b = rng.integers(0, m.n_buildings)
            fp = m.footprint(b)
            w = rng.dirichlet(np.ones(len(fp)))
            ne = w @ fp
            h = tops[b] + rng.uniform(-15.0, 15.0)
        elif c == 3:  # low, near or below the ground
            ne = rng.uniform(lo, hi)
            h = rng.uniform(-3.0, 6.0) + _ground(m, ne)
        elif c == 4:  # far away
            ne = rng.uniform(lo - 800.0, hi + 800.0)
            h = rng.uniform(0.0, 1000.0)
        else:  # exactly on a wall or a vertex
            wp, _, b = _wall_points(m, rng, 1)
            ne = wp[0]
            h = rng.uniform(0.0, 1.2 * tops[b[0]])
        p[k, :2] = ne
        p[k, 2] = -h
    return p


def sample_dirs(rng, n=N):
    """Air-velocity directions (any length), a few vertical or nearly so."""
    x = rng.normal(size=(n, 3))
    x[:, 2] *= 0.3
    x *= rng.uniform(0.2, 60.0, size=(n, 1))
    x[:5, :2] = 0.0  # vertical
    x[5:10, :2] *= 1e-11  # almost vertical
    return x


def sample_velocities(rng, n=N):
    v = rng.normal(size=(n, 3)) * [30.0, 30.0, 5.0]
    v[:10] = 0.0
    return v


def sample_segments(m, rng, p0):
    """End points (n, 3) of swept segments from p0: short, long, across walls/roofs."""
    n = len(p0)
    p1 = p0 + rng.normal(size=(n, 3)) * rng.choice([0.3, 3.0, 30.0], size=(n, 1))
    kinds = rng.choice(4, size=n, p=[0.4, 0.3, 0.15, 0.15])
    wp, nn, b = _wall_points(m, rng, n)
    tops = m.tops
    for k in range(n):
        if kinds[k] == 1:  # across a wall, below or near the roof
            h = rng.uniform(0.0, 1.1 * tops[b[k]])
            a, c = rng.uniform(0.01, 5.0), rng.uniform(0.01, 5.0)
            tang = np.array([-nn[k, 1], nn[k, 0]]) * rng.normal() * 2.0
            p0[k] = [*(wp[k] + a * nn[k]), -h]
            p1[k] = [*(wp[k] - c * nn[k] + tang), -h + rng.normal() * 3.0]
        elif kinds[k] == 2:  # down through a roof
            fp = m.footprint(b[k])
            ne = rng.dirichlet(np.ones(len(fp))) @ fp
            p0[k] = [*ne, -(tops[b[k]] + rng.uniform(0.0, 3.0))]
            p1[k] = p0[k] + [rng.normal(), rng.normal(), rng.uniform(0.5, 6.0)]
        elif kinds[k] == 3:  # into the ground
            ne = p0[k, :2]
            g = _ground(m, ne)
            p0[k, 2] = -(g + rng.uniform(-0.5, 3.0))
            p1[k] = p0[k] + [rng.normal() * 3, rng.normal() * 3, rng.uniform(0.0, 5.0)]
    return p1


def sample_envs(m, rng):
    """(E, U, 3) positions of UAV teams in small clusters, and their end points."""
    lo, hi = m.bounds()
    cen = rng.uniform(lo, hi, size=(E, 2))
    alt = rng.uniform(20.0, 200.0, size=E)
    spread = rng.choice([8.0, 40.0, 150.0], size=(E, 1, 1))
    p = np.empty((E, U, 3))
    p[..., :2] = cen[:, None, :]
    p[..., 2] = -alt[:, None]
    p += rng.normal(size=(E, U, 3)) * spread * [1.0, 1.0, 0.3]
    step = rng.choice([0.5, 4.0, 15.0], size=(E, 1, 1))
    p1 = p + rng.normal(size=(E, U, 3)) * step
    return p, p1


def record(m, rng) -> dict:
    from uav_subsume_env.envs.core import SimConfig

    cfg = SimConfig()
    box = cfg.detection_box
    gc = cfg.guidance
    out: dict = {}
    # the map itself, to check that the test rebuilds the same one
    out["map_edges"] = m.edges
    out["map_tops"] = m.tops
    p = sample_points(m, rng)
    v = sample_velocities(rng)
    xw = sample_dirs(rng)
    out.update(p=p, v=v, x_w=xw)
    # ground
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
    # buildings
    for tag, vv, margin in (
        ("cb", v, None),
        ("cbm", v, box.roof_margin),
        ("cb0", None, 0.0),
        ("cbnov", None, None),
    ):
        r = m.closest_building_points(p, vv, roof_margin=margin)
        for f in r._fields:
            out[f"{tag}_{f}"] = getattr(r, f)
    bidx = rng.integers(0, m.n_buildings, size=N)
    out["bp_index"] = bidx
    for tag, vv in (("bp", v), ("bpnov", None)):
        pp, pd, dd = m.building_points(p, bidx, vv)
        out[f"{tag}_p_o_n"], out[f"{tag}_p_o_dot_n"] = pp, pd
        out[f"{tag}_distance"] = dd
    out["inside_building"] = m.inside_building(p)
    d3, i3 = m.building_distance_3d(p)
    out["bd3_distance"], out["bd3_index"] = d3, i3
    out["wall_clearance"] = m.wall_clearance(p)
    # detection box
    out["box"] = np.array(
        [box.length, box.half_width, box.half_height, box.inflate, box.roof_margin]
    )
    out["detect_k"] = np.array(cfg.detect_k)
    for tag, vv, k in (("det", v, cfg.detect_k), ("det2nov", None, 2)):
        d = m.detect(p, xw, box, vv, k=k)
        for f in d._fields:
            out[f"{tag}_{f}"] = getattr(d, f)
    # UAVs: (E, U, 3)
    pe, pe1 = sample_envs(m, rng)
    ve = rng.normal(size=(E, U, 3)) * [30.0, 30.0, 5.0]
    xwe = _unit(ve + rng.normal(size=(E, U, 3)) * 5.0)
    ywe = rng.normal(size=(E, U, 3))
    alive = rng.random((E, U)) < 0.9
    out.update(pe=pe, pe1=pe1, ve=ve, xwe=xwe, ywe=ywe, alive=alive)
    out["uav_r"] = np.array([gc.r_uav, gc.uav_proximity, cfg.r_uav_collision])
    for tag, yw in (("du", None), ("duy", ywe)):
        d = m.detect_uavs(
            pe,
            ve,
            xwe,
            alive,
            box,
            r_uav=gc.r_uav,
            proximity=gc.uav_proximity,
            y_w_n=yw,
        )
        for f in d._fields:
            out[f"{tag}_{f}"] = getattr(d, f)
    out["minu"] = m.min_uav_distance(pe, alive)
    out["minu_all"] = m.min_uav_distance(pe)
    # collisions: half the envs are the point mix (walls, roofs, ground), half clusters
    c0 = p.reshape(E, U, 3).copy()
    c1 = sample_segments(m, rng, c0.reshape(-1, 3)).reshape(E, U, 3)
    half = E // 2
    c0[half:], c1[half:] = pe[half:], pe1[half:]
    out.update(col_p0=c0, col_p1=c1)
    for tag, al, uavs in (("col", alive, True), ("colnu", None, False)):
        c = m.collisions(c0, c1, al, cfg.r_uav_collision, uavs=uavs)
        for f in c._fields:
            out[f"{tag}_{f}"] = getattr(c, f)
    c = m.collisions(c0.reshape(-1, 3)[:U], c1.reshape(-1, 3)[:U], None, 1.5)
    for f in c._fields:
        out[f"col2d_{f}"] = getattr(c, f)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=str(Path(__file__).resolve().parent))
    args = ap.parse_args()
    import uav_subsume_env.world.urban as urban

    print(f"recording from {urban.__file__}")
    for k, (name, m) in enumerate(build_maps().items()):
        rng = np.random.default_rng(SEED + k)
        out = record(m, rng)
        path = Path(args.out) / f"world_{name}.npz"
        np.savez_compressed(path, **out)
        print(f"{path}: {m}, {path.stat().st_size / 1e6:.2f} MB")


if __name__ == "__main__":
    main()
