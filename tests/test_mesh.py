"""Quadtree elements in (u,v): coverage, areas with |J|, shared vertices, hanging nodes."""

from __future__ import annotations

import numpy as np
import pytest
from support.scenes import UNIT, one_patch_scene

from usdrad import mesh
from usdrad.mesh import topology
from usdrad.scene import QUAD, TRI

FOLDED = [(0, 0, 0), (2, 0, 0), (2.3, 1.7, 0.9), (-0.2, 1.1, -0.4)]  # non-planar bilinear quad


def fine_area(scene, order=40):
    return mesh.areas(scene, mesh.roots(scene), order=order)[0]


@pytest.mark.parametrize("corners,kind", [(UNIT, QUAD), (FOLDED, QUAD),
                                          ([(0, 0, 0), (3, 0, 1), (1, 2, 0)], TRI)])
@pytest.mark.parametrize("level", [0, 1, 3])
def test_element_areas_sum_to_patch_area(corners, kind, level):
    s = one_patch_scene(corners, kind)
    el = mesh.uniform(s, level)
    assert len(el) == 4**level
    a = mesh.areas(s, el)
    assert np.all(a > 0)
    assert a.sum() == pytest.approx(fine_area(s), rel=1e-9)


def test_folded_quad_area_differs_from_its_two_triangles():
    s = one_patch_scene(FOLDED)
    c = np.asarray(FOLDED, float)
    tri = 0.5 * (np.linalg.norm(np.cross(c[1] - c[0], c[2] - c[0]))
                 + np.linalg.norm(np.cross(c[2] - c[0], c[3] - c[0])))
    assert abs(fine_area(s) - tri) > 1e-3  # the bilinear surface is not the triangle pair


def test_uniform_quad_vertices_are_shared():
    s = one_patch_scene(UNIT)
    for level in range(4):
        vt = mesh.vertices(s, mesh.uniform(s, level))
        assert vt.n == (2**level + 1) ** 2
        assert vt.hanging.size == 0


def test_uniform_triangle_vertices_are_shared():
    s = one_patch_scene([(0, 0, 0), (1, 0, 0), (0, 1, 0)], TRI)
    for level in range(4):
        k = 2**level
        vt = mesh.vertices(s, mesh.uniform(s, level))
        assert vt.n == (k + 1) * (k + 2) // 2


def test_children_keep_winding_and_normal():
    s = one_patch_scene([(0, 0, 0), (1, 0, 0), (0, 1, 0)], TRI)
    el = mesh.uniform(s, 2)
    n = mesh.centroids(s, el).normal[:, 0]
    np.testing.assert_allclose(n, np.tile([0, 0, 1.0], (len(el), 1)), atol=1e-12)
    pos = mesh.evaluate(s, el, mesh.corner_reference(s, el)[0][None].repeat(len(el), 0)).x
    e1, e2 = pos[:, 1] - pos[:, 0], pos[:, 2] - pos[:, 0]
    assert np.all(np.cross(e1, e2)[:, 2] > 0)


def test_hanging_nodes_found_and_faces_closed():
    s = one_patch_scene(UNIT)
    el = mesh.refine(s, mesh.uniform(s, 1), np.array([True, False, False, False]))
    vt = mesh.vertices(s, el)
    # the refined quadrant puts one vertex on each of the two edges it shares with coarse
    # neighbours: both hanging, constrained to the mean of their coarse edge's ends
    assert vt.hanging.size == 2
    pos = mesh.vertex_points(s, el, vt).x[:, 0]
    for h, (a, b) in zip(vt.hanging, vt.hang_ends):
        np.testing.assert_allclose(pos[h], 0.5 * (pos[a] + pos[b]), atol=1e-12)
    # coarse neighbours get a 5th corner so the output mesh has no T-junction cracks
    assert len(el) == 7
    assert sorted(vt.face_counts.tolist()) == [4, 4, 4, 4, 4, 5, 5]
    c = vt.constraint_matrix()
    assert c.shape == (vt.n, vt.n - 2)
    np.testing.assert_allclose(np.asarray(c.sum(axis=1)).ravel(), 1.0)


def _two_unit_squares():
    """Two unit quads of one mesh sharing the edge x = 1 (source points 1 and 2)."""
    from usdrad.scene import PrimInfo, Scene

    c = np.array([[(0, 0, 0), (1, 0, 0), (1, 1, 0), (0, 1, 0)],
                  [(1, 0, 0), (2, 0, 0), (2, 1, 0), (1, 1, 0)]], float)
    pts = np.array([[0, 1, 2, 3], [1, 4, 5, 2]])
    return Scene(kind=np.full(2, QUAD, np.int8), corners=c, corners_local=c, sign=np.ones(2),
                 albedo=np.full((2, 3), .5), emission=np.zeros((2, 3)), prim=np.zeros(2, np.int32),
                 face=np.arange(2, dtype=np.int32), points=pts, fvert=pts,
                 group=np.zeros(2, np.int64), prims=[PrimInfo("/p")])


def test_hanging_node_search_skips_only_elements_no_finer_one_can_touch(monkeypatch):
    """The search's prefilter (a finer element in the own patch or in a patch sharing a
    source point) prunes elements and changes nothing: the same table as searching every
    edge, on patches refined at random and far apart."""
    from support.stages import STAGES

    from usdrad.usd.read import read_stage

    search_all = lambda scene, el: np.ones(len(el), bool)  # noqa: E731
    pruned = 0
    for name in ("cornell_box", "instanced", "concave_corner"):
        scene = read_stage(f"{STAGES}/{name}.usda")
        rng = np.random.default_rng(5)
        el = mesh.roots(scene)
        for _ in range(3):
            el = mesh.refine(scene, el, rng.random(len(el)) < 0.15)
        near = topology._finer_nearby(scene, el)
        pruned += int(np.sum(~near & (el.level < el.level.max())))
        a = mesh.vertices(scene, el)
        monkeypatch.setattr(topology, "_finer_nearby", search_all)
        b = mesh.vertices(scene, el)
        monkeypatch.undo()
        assert a.hanging.size > 0
        for f in a.__dataclass_fields__:
            np.testing.assert_array_equal(getattr(a, f), getattr(b, f), err_msg=f)
    assert pruned > 0   # the prefilter did skip elements the old search walked


def test_vertices_shared_across_patches_of_one_group():
    s = _two_unit_squares()
    vt = mesh.vertices(s, mesh.uniform(s, 2))
    assert vt.n == 5 * 9  # 9 x 5 grid: the shared edge's 5 vertices counted once
    s.group[:] = [0, 1]
    assert mesh.vertices(s, mesh.uniform(s, 2)).n == 2 * 25  # a crease duplicates them


def test_vertex_key_sort_and_lookup_match_numpy_on_structured_keys():
    rng = np.random.default_rng(4)
    keys = np.zeros(5000, dtype=topology._KEY)
    for f in topology._KEY.names:   # few distinct values: many duplicates and near-misses
        keys[f] = rng.integers(-1, 4, keys.size)
    want = np.unique(keys, return_index=True, return_inverse=True)
    got = topology._unique_keys(keys)
    for w, g in zip(want, got):
        np.testing.assert_array_equal(g, w.reshape(g.shape))
    table = got[0]
    q = np.concatenate([keys[:300], keys[:300]])
    q["c"][300:] += 7   # absent keys
    expect = np.concatenate([got[2][:300], np.full(300, -1)])
    index = topology._KeyIndex(table)
    assert index.by_hash
    np.testing.assert_array_equal(index.find(q), expect)
    index.by_hash = False   # the path taken when two table keys share a hash
    np.testing.assert_array_equal(index.find(q), expect)


def test_every_vertex_inside_an_edge_is_in_that_face():
    """Hanging nodes of several generations, also across a shared patch edge, against a
    brute-force geometric search (every vertex strictly inside an element's edge must be a
    corner of that element's output face); the finest elements, which cannot have any,
    are not searched."""
    s = _two_unit_squares()
    el = mesh.uniform(s, 1)
    for _ in range(3):   # refine patch 0 towards the shared edge x = 1, and one corner of patch 1
        cen = mesh.centroids(s, el).x[:, 0]
        el = mesh.refine(s, el, ((el.patch == 0) & (cen[:, 0] > 0.6))
                         | ((el.patch == 1) & (cen[:, 0] > 1.8) & (cen[:, 1] > 0.8)))
    vt = mesh.vertices(s, el)
    assert vt.hang_depth.max() >= 2
    pos = mesh.vertex_points(s, el, vt).x[:, 0]
    nv = mesh.corner_count(s, el)
    for e in range(len(el)):
        ring = vt.corner_ids[e, :nv[e]]
        inside = 0
        for k in range(nv[e]):
            a, b = pos[ring[k]], pos[ring[(k + 1) % nv[e]]]
            t = (pos - a) @ (b - a) / ((b - a) @ (b - a))
            off = np.linalg.norm(pos - (a + t[:, None] * (b - a)), axis=1)
            inside += int(np.sum((off < 1e-12) & (t > 1e-12) & (t < 1 - 1e-12)))
        assert vt.face_counts[e] == nv[e] + inside, e
