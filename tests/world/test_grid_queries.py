"""The nearest-building queries search the grid in rings around the aircraft (issue
14); they must give the very answer of the search over every building, ties and
far-away points included."""

from __future__ import annotations

import math

import numpy as np
import pytest
from numba import njit

from uav_subsume_env.world.layouts import paper_layout, procedural_city
from uav_subsume_env.world.urban import (
    Box,
    Cylinder,
    Polygon,
    UrbanMap,
    _bbox_d2,
    _building_point,
    _edge_point,
    _in_footprint,
    _nearest_wall,
    building_distance_3d_k,
    wall_clearance_k,
)


@njit(cache=False)
def _brute_wall(m, qN, qE, h_min):
    """The search over every building, in index order (the reference)."""
    best, bb, be, circ = math.inf, -1, -1, False
    for b in range(m.n_buildings):
        if not (m.tops[b] > h_min):
            continue
        if m.is_circle[b]:
            rN, rE = qN - m.circle[b, 0], qE - m.circle[b, 1]
            dd = (math.sqrt(rN * rN + rE * rE) - m.circle[b, 2]) ** 2
            if dd < best:
                best, bb, be, circ = dd, b, -1, True
        else:
            for e in range(m.edge_start[b], m.edge_start[b + 1]):
                _, d2 = _edge_point(m, e, qN, qE)
                if d2 < best or (d2 == best and circ):
                    best, bb, be, circ = d2, b, e, False
    return best, bb, be


@njit(cache=False)
def _brute_3d(m, p):
    best, bb = math.inf, -1
    for b in range(m.n_buildings):
        dz = max(-p[2] - m.tops[b], 0.0)
        if _in_footprint(m, b, p[0], p[1]):
            dh = 0.0
        else:
            dh = _building_point(m, b, p[0], p[1], 0.0, 0.0)[0]
        d3 = math.hypot(dh, dz)
        if d3 < best:
            best, bb = d3, b
    return best, max(bb, 0)


@njit(cache=False)
def _ring_wall(m, qN, qE, h_min):
    d2, b, e, _ = _nearest_wall(m, qN, qE, h_min, math.inf)
    return d2, b, e


def _maps():
    mixed = UrbanMap(
        [
            Box([0.0, 0.0], [20.0, 10.0], 60.0, yaw=0.3),
            Box([0.0, 60.0], [20.0, 10.0], 60.0),  # a twin: ties on the axis
            Cylinder([80.0, 30.0], 15.0, 90.0),
            Cylinder([-80.0, 30.0], 15.0, 90.0),
            Polygon([[150, 0], [250, 0], [250, 100], [200, 40], [150, 100]], 120.0),
            Box([600.0, -400.0], [300.0, 5.0], 30.0),  # long and thin: many cells
        ]
    )
    return {
        "paper": paper_layout(),
        "city": procedural_city(rng=3),
        "mixed": mixed,
    }


@pytest.mark.parametrize("name", ["paper", "city", "mixed"])
def test_ring_search_is_the_full_search(name):
    w = _maps()[name]
    m = w.arrays
    b = w.bounds()
    rng = np.random.default_rng(7)
    lo, hi = b[0] - 300.0, b[1] + 300.0
    pts = np.column_stack(
        [rng.uniform(lo[0], hi[0], 3000), rng.uniform(lo[1], hi[1], 3000)]
    )
    # far away, on cell corners, exactly between the twins
    g = m.grid_cell
    pts = np.vstack(
        [
            pts,
            [[1e5, -1e5], [-3e4, 2e3], [0.0, 30.0], [0.0, 30.000000001]],
            m.grid_origin + g * rng.integers(-3, 30, (200, 2)),
        ]
    )
    # the highest roof and just under it: the early exit above every roof
    assert m.top_max == m.tops.max()
    top = m.top_max
    heights = (-1.0, 25.0, 70.0, 100.0, 500.0, top, np.nextafter(top, -np.inf))
    for qN, qE in pts:
        for h in heights:
            assert _ring_wall(m, qN, qE, h) == _brute_wall(m, qN, qE, h)
            p = np.array([qN, qE, -h])
            assert building_distance_3d_k(m, p) == _brute_3d(m, p)
    # and the public query built on it
    p = np.column_stack([pts[:50], np.full(50, -40.0)])
    for k in range(50):
        d2, _, _ = _brute_wall(m, p[k, 0], p[k, 1], 40.0)
        ref = math.sqrt(d2)
        got = wall_clearance_k(m, p[k], math.inf)
        assert abs(got) == ref


@pytest.mark.parametrize("name", ["paper", "city", "mixed"])
def test_wall_clearance_within_a_bound_is_exact_for_the_margin(name):
    """The reward's margin term max(0, 1 - d / d_max) needs the wall only within
    d_max: the bounded query gives the exact clearance where it is below d_max
    (inside buildings too, where it is negative) and at least d_max elsewhere."""
    w = _maps()[name]
    m = w.arrays
    b = w.bounds()
    rng = np.random.default_rng(11)
    lo, hi = b[0] - 100.0, b[1] + 100.0
    n = 2000
    p = np.column_stack(
        [rng.uniform(lo[0], hi[0], n), rng.uniform(lo[1], hi[1], n),
         -rng.uniform(0.0, 1.2 * m.top_max, n)]
    )  # fmt: skip
    inside = np.array([m.bbox[k % m.n_buildings] for k in range(50)])
    centres = 0.5 * (inside[:, 0:2] + inside[:, 2:4])  # in or near each footprint
    p = np.vstack([p, np.column_stack([centres, np.full(50, -20.0)])])
    n_near = n_in = 0
    for q in p:
        exact = wall_clearance_k(m, q, math.inf)
        for d_max in (5.0, 20.0, 60.0, 150.0):
            got = wall_clearance_k(m, q, d_max)
            if exact < d_max:
                assert got == exact
                n_near += 1
                n_in += exact < 0
            else:
                assert got >= d_max
            assert max(0.0, 1.0 - got / d_max) == max(0.0, 1.0 - exact / d_max)
    assert n_near > 100 and n_in > 0


@pytest.mark.parametrize("name", ["paper", "city", "mixed"])
def test_bounded_wall_query_beyond_every_footprint_is_inf(name):
    """``bbox_all`` is the union of the buildings' boxes. Farther than d_max from it
    the bounded query gives inf (what the ring search gives too: it prunes every
    building on its box); 5 m outside the footprint that reaches the box's south
    edge it finds that wall exactly."""
    m = _maps()[name].arrays
    bb = m.bbox
    assert list(m.bbox_all) == [
        bb[:, 0].min(),
        bb[:, 1].min(),
        bb[:, 2].max(),
        bb[:, 3].max(),
    ]
    d_max = 20.0
    N_mid = 0.5 * (m.bbox_all[0] + m.bbox_all[2])
    E_mid = 0.5 * (m.bbox_all[1] + m.bbox_all[3])
    for qN, qE in (
        (m.bbox_all[0] - 20.5, E_mid), (m.bbox_all[2] + 21.0, E_mid),
        (N_mid, m.bbox_all[1] - 30.0), (N_mid, m.bbox_all[3] + 1e4),
        (m.bbox_all[0] - 15.0, m.bbox_all[1] - 15.0),  # 21.2 m from the corner
    ):  # fmt: skip
        p = np.array([qN, qE, -1.0])
        assert wall_clearance_k(m, p, d_max) == math.inf
        assert wall_clearance_k(m, p, math.inf) > d_max
    b = int(np.argmin(bb[:, 0]))  # a footprint on the box's south edge, at E_b
    if m.is_circle[b]:
        E_b = m.circle[b, 1]
    else:
        v = m.ea[m.edge_start[b] : m.edge_start[b + 1]]
        E_b = v[np.argmin(v[:, 0]), 1]
    p = np.array([bb[b, 0] - 5.0, E_b, -1.0])
    exact = wall_clearance_k(m, p, math.inf)
    assert abs(exact - 5.0) < 1e-9
    assert wall_clearance_k(m, p, d_max) == exact


def test_bbox_helper_is_a_lower_bound():
    w = _maps()["mixed"]
    m = w.arrays
    for b in range(w.n_buildings):
        d = _building_point(m, b, 500.0, 500.0, 0.0, 0.0)[0]
        assert math.sqrt(_bbox_d2(m, b, 500.0, 500.0)) <= d + 1e-9
