"""UrbanMap queries against brute-force oracles on small maps."""

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from uav_subsume_env.world import (
    COLLISION_BUILDING,
    COLLISION_GROUND,
    COLLISION_NONE,
    COLLISION_UAV,
    Box,
    Cylinder,
    DetectionBox,
    HeightField,
    Polygon,
    UrbanMap,
    paper_layout,
)

L_SHAPE = np.array(
    [[0.0, 0.0], [0.0, 60.0], [20.0, 60.0], [20.0, 20.0], [60.0, 20.0], [60.0, 0.0]]
)


def small_map() -> UrbanMap:
    return UrbanMap(
        [
            Box([0.0, 0.0], [30.0, 15.0], 80.0, yaw=0.4),
            Polygon(L_SHAPE + [100.0, -40.0], 50.0),
            Cylinder([-80.0, 60.0], 12.0, 120.0),
        ]
    )


def wall_samples(m: UrbanMap, step: float = 0.05):
    """Dense wall points (k, 2) and their owners (k,)."""
    pts, own = [], []
    for i in range(m.n_buildings):
        fp = m.footprint(i)
        b = m.buildings[i]
        if isinstance(b, Cylinder):
            k = int(2 * np.pi * b.radius / step)
            a = np.linspace(0, 2 * np.pi, k, endpoint=False)
            s = b.center_ne + b.radius * np.stack([np.cos(a), np.sin(a)], 1)
        else:
            segs = []
            for a0, a1 in zip(fp, np.roll(fp, -1, axis=0)):
                k = max(int(np.linalg.norm(a1 - a0) / step), 2)
                t = np.linspace(0, 1, k, endpoint=False)[:, None]
                segs.append(a0 + t * (a1 - a0))
            s = np.concatenate(segs)
        pts.append(s)
        own.append(np.full(len(s), i))
    return np.concatenate(pts), np.concatenate(own)


def brute_inside(m: UrbanMap, q: np.ndarray) -> np.ndarray:
    """(n, B) inside footprints by independent shape formulas."""
    out = np.zeros((len(q), m.n_buildings), dtype=bool)
    b0 = m.buildings[0]
    c, s = np.cos(b0.yaw), np.sin(b0.yaw)
    rel = q - b0.center_ne
    x = rel @ np.array([c, s])
    y = rel @ np.array([-s, c])
    out[:, 0] = (np.abs(x) < b0.half_size[0]) & (np.abs(y) < b0.half_size[1])
    r = q - [100.0, -40.0]
    in_a = (r[:, 0] > 0) & (r[:, 0] < 20) & (r[:, 1] > 0) & (r[:, 1] < 60)
    in_b = (r[:, 0] > 0) & (r[:, 0] < 60) & (r[:, 1] > 0) & (r[:, 1] < 20)
    out[:, 1] = in_a | in_b
    out[:, 2] = np.linalg.norm(q - [-80.0, 60.0], axis=1) < 12.0
    return out


@pytest.fixture(scope="module")
def m():
    return small_map()


@pytest.fixture(scope="module")
def samples(m):
    return wall_samples(m)


def random_points(n, seed=0, lo=-150.0, hi=200.0):
    rng = np.random.default_rng(seed)
    p = rng.uniform(lo, hi, size=(n, 3))
    p[:, 2] = -rng.uniform(10.0, 150.0, size=n)
    return p


def test_closest_point_matches_dense_sampling(m, samples):
    pts, own = samples
    p = random_points(300)
    r = m.closest_building_points(p)
    d_all = np.linalg.norm(p[:, None, :2] - pts[None], axis=-1)
    d_ref = d_all.min(axis=1)
    assert np.allclose(r.distance, d_ref, atol=0.03)
    assert np.all(r.distance <= d_ref + 1e-9)
    # the point lies on the wall of the reported building, at the aircraft's altitude
    assert np.allclose(np.linalg.norm(r.p_o_n[:, :2] - p[:, :2], axis=1), r.distance)
    assert np.array_equal(r.p_o_n[:, 2], p[:, 2])
    d_own = np.where(
        own[None] == r.index[:, None],
        np.linalg.norm(r.p_o_n[:, None, :2] - pts[None], axis=-1),
        np.inf,
    ).min(axis=1)
    assert np.all(d_own < 0.05)


def test_roof_margin_filters_low_buildings(m):
    p = np.array([[0.0, 0.0, -100.0], [0.0, 0.0, -60.0]])  # above / below box top 80
    r = m.closest_building_points(p, roof_margin=0.0)
    assert r.index[0] != 0 and r.index[1] == 0
    r10 = m.closest_building_points(p, roof_margin=25.0)
    assert r10.index[0] == 0


def test_inside_matches_shape_formulas(m):
    rng = np.random.default_rng(1)
    q = rng.uniform(-120, 180, size=(4000, 2))
    h = rng.uniform(0, 150, size=4000)
    p = np.column_stack([q, -h])
    ref = brute_inside(m, q) & (h[:, None] < m.tops)
    assert np.array_equal(m.inside_building(p), ref.any(axis=1))
    assert np.array_equal(m.closest_building_points(p).inside, ref.any(axis=1))
    wc = m.wall_clearance(p)
    assert np.all(wc[ref.any(axis=1)] <= 0)


def fd_closest(m, q0, v, h=1e-4):
    p = np.array(
        [
            [q0[0] - h * v[0], q0[1] - h * v[1], -50.0],
            [q0[0] + h * v[0], q0[1] + h * v[1], -50.0],
        ]
    )
    r = m.closest_building_points(p)
    return (r.p_o_n[1] - r.p_o_n[0]) / (2 * h)


@pytest.mark.parametrize(
    "q0, v, kind",
    [
        ([130.0, -60.0], [3.0, 40.0], "edge"),  # south of the L's west wall... an edge
        ([115.0, 0.0], [10.0, 30.0], "edge"),  # inside the L's notch (reflex corner)
        ([-40.0, -40.0], [25.0, -5.0], "vertex-or-edge"),
        ([170.0, 40.0], [0.0, 30.0], "vertex"),  # beyond the L's far corner
        ([-80.0, 90.0], [20.0, 35.0], "circle"),
        ([-75.0, 61.0], [20.0, -35.0], "circle"),  # inside the cylinder
    ],
)
def test_sliding_velocity_finite_differences(m, q0, v, kind):
    p = np.array([[q0[0], q0[1], -50.0]])
    vv = np.array([[v[0], v[1], -3.0]])
    r = m.closest_building_points(p, vv)
    fd = fd_closest(m, q0, v)
    assert np.allclose(r.p_o_dot_n[0, :2], fd[:2], atol=1e-4)
    assert r.p_o_dot_n[0, 2] == -3.0  # c_dot has zero down component (Remark 2)
    if kind == "vertex":
        assert np.allclose(r.p_o_dot_n[0, :2], 0.0)


def test_sliding_velocity_along_trajectory(m):
    """Integrated p_o_dot along a straight pass follows the closest point itself."""
    t = np.linspace(0.0, 4.0, 4001)
    v = np.array([5.0, 40.0, 0.0])
    p = np.array([40.0, -90.0, -50.0]) + t[:, None] * v
    r = m.closest_building_points(p, np.broadcast_to(v, p.shape))
    pd = r.p_o_dot_n[:, :2]
    same = r.index[1:] == r.index[:-1]
    jump = np.linalg.norm(np.diff(r.p_o_n[:, :2], axis=0), axis=1) < 1.0
    smooth = np.linalg.norm(np.diff(pd, axis=0), axis=1) < 0.5  # no regime switch
    ok = same & jump & smooth
    assert ok.sum() > 3500 and np.abs(pd).max() > 10.0  # mostly sliding
    integ = 0.5 * (pd[1:] + pd[:-1]) * np.diff(t)[:, None]
    diff = np.diff(r.p_o_n[:, :2], axis=0)
    assert np.allclose(integ[ok], diff[ok], atol=2e-3)


@given(
    st.floats(-150, 200),
    st.floats(-150, 200),
    st.floats(1, 200),
    st.floats(-60, 60),
    st.floats(-60, 60),
)
def test_property_closest_not_beaten_by_samples(n, e, h, vn, ve):
    m = _MAP
    pts, _ = _SAMPLES
    p = np.array([[n, e, -h]])
    r = m.closest_building_points(p, np.array([[vn, ve, 1.0]]))
    d = np.linalg.norm(pts - p[0, :2], axis=1)
    assert r.distance[0] <= d.min() + 1e-9
    assert r.distance[0] >= d.min() - 0.03
    for a in r[:3]:
        assert np.all(np.isfinite(a))
    spd = np.hypot(vn, ve)
    # sliding speed: at most |v| on walls, (R/d)|v| on the cylinder
    if r.index[0] != 2:
        assert np.linalg.norm(r.p_o_dot_n[0, :2]) <= spd + 1e-9
    d3, _ = m.building_distance_3d(p)
    assert np.isfinite(d3[0]) and d3[0] >= 0


_MAP = small_map()
_SAMPLES = wall_samples(_MAP, step=0.1)


def test_batch_shapes(m):
    p = random_points(24).reshape(2, 3, 4, 3)
    v = np.ones_like(p)
    r = m.closest_building_points(p, v)
    rf = m.closest_building_points(p.reshape(-1, 3), v.reshape(-1, 3))
    assert r.p_o_n.shape == (2, 3, 4, 3) and r.distance.shape == (2, 3, 4)
    assert np.array_equal(r.p_o_n.reshape(-1, 3), rf.p_o_n)
    r1 = m.closest_building_points(p[0, 0, 0])
    assert r1.p_o_n.shape == (3,) and r1.distance.shape == ()
    assert m.inside_building(p).shape == (2, 3, 4)
    d = m.detect(p, v, k=3)
    assert d.p_o_n.shape == (2, 3, 4, 3, 3) and d.index.shape == (2, 3, 4, 3)


def test_building_distance_3d_roofs():
    m = UrbanMap([Box([0.0, 0.0], [10.0, 10.0], 50.0)])
    p = np.array(
        [[0.0, 0.0, -60.0], [0.0, 13.0, -54.0], [0.0, 13.0, -20.0], [0.0, 0.0, -20.0]]
    )
    d3, idx = m.building_distance_3d(p)
    assert np.allclose(d3, [10.0, 5.0, 3.0, 0.0])
    assert np.all(idx == 0)
    assert np.allclose(m.wall_clearance(p), [np.inf, np.inf, 3.0, -10.0])


# ----------------------------------------------------------------- detection


def rect_samples(p, u, box, step=1.0):
    w = np.array([-u[1], u[0]])
    xs = np.arange(0.0, box.length + 1e-9, step)
    ys = np.arange(-box.half_width, box.half_width + 1e-9, step)
    X, Y = np.meshgrid(xs, ys)
    return p[:2] + X.reshape(-1, 1) * u + Y.reshape(-1, 1) * w


def test_sat_detection_vs_box_sampling():
    boxes = [
        Box([0.0, 0.0], [20.0, 8.0], 60.0, yaw=0.3),
        Box([50.0, 120.0], [10.0, 30.0], 60.0, yaw=-0.8),
        Cylinder([-60.0, 80.0], 9.0, 60.0),
    ]
    m = UrbanMap(boxes)
    pts, own = wall_samples(m, step=0.5)
    singles = [UrbanMap([b]) for b in boxes]
    box = DetectionBox(length=120.0)
    rng = np.random.default_rng(3)
    n = 150
    p = np.column_stack([rng.uniform(-200, 200, (n, 2)), np.full(n, -30.0)])
    ang = rng.uniform(-np.pi, np.pi, n)
    xw = np.column_stack([np.cos(ang), np.sin(ang), rng.uniform(-0.2, 0.2, n)])
    det = m.detect(p, xw, box=box, k=3)
    r = box.inflate
    for i in range(n):
        u = xw[i, :2] / np.linalg.norm(xw[i, :2])
        s = rect_samples(p[i], u, box, step=2.0)
        s3 = np.column_stack([s, np.full(len(s), -30.0)])
        dmin = np.full(m.n_buildings, np.inf)
        for b in range(m.n_buildings):
            wp = pts[own == b]
            near = np.linalg.norm(wp - p[i, :2], axis=1).min() < box.length + 60
            if not near:
                continue
            if singles[b].inside_building(s3).any():
                dmin[b] = 0.0
            else:
                dmin[b] = np.linalg.norm(s[:, None] - wp[None], axis=-1).min()
        found = set(det.index[i][det.valid[i]].tolist())
        truth_tight = {b for b in range(m.n_buildings) if dmin[b] <= r - 0.5}
        truth_loose = {b for b in range(m.n_buildings) if dmin[b] <= r * np.sqrt(2) + 2}
        assert truth_tight <= found <= truth_loose, (i, found, dmin)
        assert det.count[i] == len(found)
        d_ok = det.distance[i][det.valid[i]]
        assert np.all(np.diff(d_ok) >= 0)


def test_detect_roof_margin_and_padding():
    m = paper_layout()
    box = DetectionBox()
    # flying east at N = -200 toward building A1 (top 160 m)
    p = np.array(
        [
            [-200.0, 700.0, -100.0],
            [-200.0, 700.0, -165.0],
            [-200.0, 700.0, -175.0],
            [0.0, 0.0, -100.0],
        ]
    )
    xw = np.tile([0.0, 1.0, 0.0], (4, 1))
    v = np.tile([0.0, 50.0, 0.0], (4, 1))
    d = m.detect(p, xw, box, v_n=v, k=2)
    assert d.index[:, 0].tolist() == [1, 1, -1, -1]
    assert np.allclose(d.distance[:2, 0], 200.0)
    assert np.allclose(d.p_o_n[0, 0], [-200.0, 900.0, -100.0])
    assert np.allclose(d.p_o_dot_n[0, 0], [0.0, 0.0, 0.0])  # normal approach
    assert not d.valid[2:].any() and np.all(d.index[2:] == -1)
    assert np.all(np.isinf(d.distance[2:])) and np.allclose(d.p_o_n[3], p[3])


def test_detect_uavs_masks():
    p = np.array(
        [
            [0.0, 0.0, -100.0],
            [0.0, 200.0, -100.0],
            [40.0, 0.0, -100.0],
            [0.0, 240.0, -140.0],
            [0.0, -30.0, -100.0],
            [0.0, 100.0, -100.0],
        ]
    )
    v = np.tile([0.0, 50.0, 0.0], (6, 1))
    xw = v / 50.0
    alive = np.array([True, True, True, True, True, False])
    d = UrbanMap.detect_uavs(p, v, xw, alive, r_uav=10.0, proximity=60.0)
    assert d.valid.shape == (6, 6) and not d.valid.diagonal().any()
    assert d.valid[0, 1] and d.in_box[0, 1]  # straight ahead
    assert d.valid[0, 2] and not d.in_box[0, 2]  # 40 m abeam: proximity only
    assert not d.valid[0, 3]  # 40 m above, beyond H + r
    assert d.valid[0, 4] and not d.in_box[0, 4]  # behind, within 60 m
    assert not d.valid[0, 5] and not d.valid[5].any()  # dead
    assert np.allclose(d.p_o_n[0, 1], [0.0, 190.0, -100.0])
    assert np.allclose(d.distance[0, 1], 190.0)
    assert np.allclose(d.p_o_dot_n[0, 1], v[1])
    # batched envs: (E, U, 3) -> (E, U, U)
    dd = UrbanMap.detect_uavs(np.stack([p, p]), v, xw, np.stack([alive, alive]))
    assert dd.valid.shape == (2, 6, 6) and np.array_equal(dd.valid[1], d.valid)


def test_min_uav_distance():
    p = np.array([[0.0, 0.0, 0.0], [3.0, 4.0, 0.0], [0.0, 10.0, 0.0]])
    assert np.allclose(UrbanMap.min_uav_distance(p), [5.0, 5.0, np.sqrt(9 + 36)])
    d = UrbanMap.min_uav_distance(p, np.array([True, False, True]))
    assert np.allclose(d, [10.0, np.inf, 10.0])


# ----------------------------------------------------------------- collisions


def test_swept_collision_catches_thin_wall():
    m = UrbanMap(
        [
            Box([0.0, 100.0], [50.0, 0.25], 80.0),  # 0.5 m thick wall
            Cylinder([200.0, 100.0], 0.3, 80.0),
        ]
    )
    dt = 0.01
    v = 80.0  # 0.8 m per substep
    p0 = np.array(
        [
            [0.0, 99.6, -40.0],
            [200.0, 99.6, -40.0],
            [0.0, 99.6, -90.0],
            [30.0, 99.6, -85.0],
        ]
    )
    p1 = p0 + [0.0, v * dt, 0.0]
    p1[3, 2] = -75.0  # dives below the roof while crossing
    assert not m.inside_building(p0).any() and not m.inside_building(p1).any()
    c = m.collisions(p0, p1, uavs=False)
    assert c.kind.tolist() == [
        COLLISION_BUILDING,
        COLLISION_BUILDING,
        COLLISION_NONE,
        COLLISION_BUILDING,
    ]
    assert c.other.tolist() == [0, 1, -1, 0]
    assert np.isclose(c.p_hit_n[0, 1], 99.75)
    assert np.isclose(c.p_hit_n[1, 1], 99.7)
    assert np.isclose(c.p_hit_n[3, 2], -80.0)  # entered through the roof


def test_collision_through_roof_and_ground():
    m = UrbanMap([Box([0.0, 0.0], [20.0, 20.0], 50.0)])
    p0 = np.array([[0.0, 0.0, -52.0], [0.0, 100.0, -1.0], [50.0, 100.0, -1.0]])
    p1 = np.array([[0.0, 0.5, -48.0], [0.0, 100.5, 0.5], [50.0, 100.5, -0.5]])
    c = m.collisions(p0, p1)
    assert c.kind.tolist() == [COLLISION_BUILDING, COLLISION_GROUND, COLLISION_NONE]
    assert np.isclose(c.t[0], 0.5) and np.isclose(c.t[1], 1.0 / 1.5)
    alive = np.array([False, True, True])
    assert m.collisions(p0, p1, alive).kind[0] == COLLISION_NONE


def test_uav_swept_closest_approach():
    m = UrbanMap()
    # head-on at 100 m/s closing, 0.01 s step: 1 m apart ... they swap sides mid-step
    p0 = np.array(
        [
            [0.0, -0.6, -100.0],
            [0.0, 0.6, -100.0],
            [50.0, 0.0, -100.0],
            [54.0, 0.0, -100.0],
        ]
    )
    p1 = np.array(
        [
            [0.0, 0.6, -100.0],
            [0.0, -0.6, -100.0],
            [50.0, 0.5, -100.0],
            [54.0, -0.5, -100.0],
        ]
    )
    p0[:2, 1] *= 5.0
    p1[:2, 1] *= 5.0  # 6 m apart at both ends, crossing between
    end_d = np.linalg.norm(p1[0] - p1[1])
    assert end_d > 3.0 and np.linalg.norm(p0[0] - p0[1]) > 3.0
    c = m.collisions(p0, p1, r_uav_collision=1.5)
    assert c.kind.tolist() == [
        COLLISION_UAV,
        COLLISION_UAV,
        COLLISION_NONE,
        COLLISION_NONE,
    ]
    assert c.other[:2].tolist() == [1, 0]
    assert np.isclose(c.t[0], 0.25)  # 6 m -> 3 m of 12 m closing
    c = m.collisions(p0, p1, np.array([True, False, True, True]))
    assert np.all(c.kind == COLLISION_NONE)


def _uav_contacts_reference(p0, p1, alive, dmin):
    """Earliest contact of each UAV with another by brute force over ordered pairs:
    the smallest t in [0, 1] with |r + t d| <= dmin (numpy's quadratic roots), the
    lowest other index on ties; (inf, -1) if none."""
    U = len(p0)
    t_best, j_best = np.full(U, np.inf), np.full(U, -1)
    for i in range(U):
        for j in range(U):
            if i == j or not (alive[i] and alive[j]):
                continue
            r = p0[i] - p0[j]
            d = (p1[i] - p1[j]) - r
            if r @ r < dmin * dmin:
                t = 0.0
            else:
                roots = np.roots([d @ d, 2 * r @ d, r @ r - dmin * dmin])
                real = roots[np.isreal(roots)].real
                t = real.min() if d @ d > 0 and real.size else np.inf
                t = t if 0.0 <= t <= 1.0 else np.inf
            if t < t_best[i]:
                t_best[i], j_best[i] = t, j
    return t_best, j_best


def test_uav_contacts_match_a_brute_force_over_ordered_pairs():
    """Each pair solved once (symmetric) gives every UAV the contact that solving
    each ordered pair gives: earliest time, lowest index on ties, dead ones out."""
    rng = np.random.default_rng(7)
    m = UrbanMap()
    hits = 0
    for trial in range(200):
        U = int(rng.integers(2, 9))
        p0 = rng.uniform(-6.0, 6.0, (U, 3)) + [0.0, 0.0, -100.0]
        p1 = p0 + rng.uniform(-2.0, 2.0, (U, 3))
        if trial % 10 == 0:
            p1[1] = p0[1] + (p1[0] - p0[0])  # a pair that moves together
        alive = rng.random(U) > 0.15
        c = m.collisions(p0, p1, alive, r_uav_collision=1.5)
        t_ref, j_ref = _uav_contacts_reference(p0, p1, alive, 3.0)
        uav = c.kind == COLLISION_UAV
        hits += int(uav.sum())
        assert np.array_equal(uav, np.isfinite(t_ref)), trial
        assert np.array_equal(c.other[uav], j_ref[uav]), trial
        np.testing.assert_allclose(c.t[uav], t_ref[uav], rtol=1e-9, atol=1e-12)
        assert np.all(c.kind[~alive] == COLLISION_NONE)
    assert hits > 100  # the test exercises contacts, not only misses


# ----------------------------------------------------------------- ground


def test_flat_ground():
    m = UrbanMap()
    p = np.array([[1.0, 2.0, -30.0], [0.0, 0.0, 5.0]])
    v = np.array([[3.0, 4.0, 5.0], [0.0, 0.0, 0.0]])
    g = m.ground(p, v)
    assert np.allclose(g.h_agl, [30.0, -5.0])
    assert np.allclose(m.height_above_ground(p), [30.0, -5.0])
    assert np.allclose(g.p_g_n, [[1.0, 2.0, 0.0], [0.0, 0.0, 0.0]])
    assert np.allclose(g.p_g_dot_n - v, [[0, 0, -5.0], [0, 0, 0]])  # h_dot = -v_D
    assert np.allclose(g.normal_n, [0, 0, -1.0])


def test_height_field_bilinear_and_velocity():
    zz = np.array([[0.0, 10.0, 20.0], [5.0, 15.0, 40.0]])
    hf = HeightField([0.0, 0.0], [100.0, 50.0], zz)
    m = UrbanMap([Box([50.0, 50.0], [5.0, 5.0], 30.0)], ground=hf)
    assert np.isclose(hf.height(np.array([50.0, 25.0])), 0.25 * (0 + 10 + 5 + 15))
    assert np.isclose(hf.height(np.array([-10.0, 500.0])), 20.0)  # clamped
    assert np.isclose(m.tops[0], hf.height(np.array([50.0, 50.0])) + 30.0)
    p = np.array([[30.0, 70.0, -100.0]])
    v = np.array([[20.0, -10.0, 2.0]])
    g = m.ground(p, v)
    h = 1e-4
    gp = m.ground(p + h * v).p_g_n
    gm = m.ground(p - h * v).p_g_n
    assert np.allclose(g.p_g_dot_n, (gp - gm) / (2 * h), atol=1e-6)
    nrm = m.ground_normal(p[:, :2])[0]
    t1 = np.array([1e-3, 0.0, 0.0])
    t1[2] = -(hf.height(p[0, :2] + [1e-3, 0]) - hf.height(p[0, :2]))
    assert abs(np.dot(nrm, t1)) < 1e-9 and nrm[2] < 0
    gc = m.ground(p, v, closest=True)
    assert np.linalg.norm(gc.p_g_n - p) <= np.linalg.norm(g.p_g_n - p) + 1e-9


def test_empty_map():
    m = UrbanMap()
    p = random_points(5)
    r = m.closest_building_points(p, np.ones_like(p))
    assert np.all(r.index == -1) and np.all(np.isinf(r.distance))
    assert np.array_equal(r.p_o_n, p)
    assert not m.inside_building(p).any()
    assert np.all(np.isinf(m.wall_clearance(p)))
    d = m.detect(p, np.ones_like(p))
    assert not d.valid.any()


def test_bad_inputs():
    with pytest.raises(ValueError, match="self-intersects"):
        Polygon([[0, 0], [10, 0], [10, 10], [4, -5]], 10.0)
    with pytest.raises(ValueError, match="height"):
        Polygon([[0, 0], [10, 0], [0, 10]], -1.0)
    with pytest.raises(ValueError, match="p_n"):
        UrbanMap().inside_building(np.zeros((3, 2)))
    with pytest.raises(ValueError, match="non-finite vertex"):
        Polygon([[0, 0], [10, np.nan], [0, 10]], 10.0)
    for h in (0.0, -1.0, np.nan, np.inf):
        with pytest.raises(ValueError, match="Box 'b': height must be > 0"):
            Box([0, 0], [5, 5], h, name="b")
    with pytest.raises(ValueError, match="center_ne must be an \\(N, E\\) pair"):
        Box([0, 0, 0], [5, 5], 10.0)
    with pytest.raises(ValueError, match="yaw must be finite"):
        Box([0, 0], [5, 5], 10.0, yaw=np.nan)
    with pytest.raises(ValueError, match="radius and height must be finite"):
        Cylinder([0, 0], np.inf, 10.0)
    with pytest.raises(ValueError, match="center_ne must be finite"):
        Cylinder([np.nan, 0], 5.0, 10.0)
    with pytest.raises(ValueError, match="elevation has non-finite"):
        HeightField([0, 0], [10, 10], [[0, 0], [0, np.nan]])
    with pytest.raises(TypeError, match="buildings must be a sequence"):
        UrbanMap(5)
    m = small_map()
    with pytest.raises(ValueError, match="p_n has non-finite"):
        m.wall_clearance([0.0, np.nan, -10.0])
    with pytest.raises(ValueError, match="ne has non-finite"):
        m.ground_height([[0.0, np.inf]])
    with pytest.raises(ValueError, match="must be finite"):
        m.collisions(np.zeros(3), [np.nan, 0.0, -10.0])
    with pytest.raises(ValueError):
        m.tops[0] = 1.0  # read-only
