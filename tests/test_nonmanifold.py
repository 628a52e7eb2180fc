"""Non-manifold subdivision meshes, refined as OpenSubdiv 3 refines them: edges of more than
two faces (or of two faces of opposite winding) are infinitely sharp, non-manifold points
are sharpened to corners except on an interior non-manifold crease (which keeps the crease
rule), and the limit points are worked by hand from the crease rules: a crease point's
limit is ``(a + 4 v + b) / 6``, a corner stays put."""

from __future__ import annotations

import numpy as np
import pytest
from support.subdiv import mesh_of, uniform_limit

from usdrad.surface.catmark import limit_rows, refine
from usdrad.surface.evaluate import evaluate_splines
from usdrad.surface.halfedge import INFINITE, Mesh
from usdrad.surface.tree import build


def _eval(tree, ctrl, patch, uv):
    uv = np.asarray(uv, float).reshape(-1, 2)
    return evaluate_splines(np.full(len(uv), tree.root[patch]), uv, tree.node_child,
                            tree.node_leaf, ctrl)[0]


def _tagged(faces, n):
    """A Mesh with OpenSubdiv's base-level sharpening (edgeAndCorner)."""
    m = mesh_of(faces, n)
    return Mesh(m.counts, m.verts, n, m.he_sharp, m.base_vertex_sharpness(np.zeros(n)))


def _fins(k=3):
    """``k`` fins of 3 x 2 quads sharing the chain of points 0-1-2-3 (a non-manifold crease:
    each chain edge has k faces). Fin f's points off the chain are 4 + 8 f + ...; the fins
    leave the chain at angles 2 pi f / k, bent a little so that nothing is planar."""
    pts = [[float(i), 0.1 * i * i, 0.0] for i in range(4)]
    faces = []
    for f in range(k):
        a = 2 * np.pi * f / k
        d = np.array([0.0, np.cos(a), np.sin(a)])
        base = len(pts)
        for r in (1, 2):
            for i in range(4):
                pts.append(list(np.array(pts[i]) + r * d + [0.05 * r * r, 0, 0.1 * f * (i - 1.5)]))

        def idx(i, r, base=base):
            return i if r == 0 else base + 4 * (r - 1) + i
        for r in range(2):
            for i in range(3):
                faces.append([idx(i, r), idx(i + 1, r), idx(i + 1, r + 1), idx(i, r + 1)])
    return faces, np.array(pts)


def test_topology_of_a_non_manifold_crease():
    """Three fins on one chain: the chain's edges are non-manifold and infinitely sharp with
    no twin, its inner points keep the crease rule (two non-manifold edges, no boundary
    edge, more faces than edges) and its ends are sharpened (OpenSubdiv's
    TopologyRefinerFactory)."""
    faces, p = _fins()
    m = mesh_of(faces, len(p))
    chain = {(0, 1), (1, 2), (2, 3)}
    on_chain = np.array([tuple(e) in chain for e in m.edges.tolist()])
    assert np.array_equal(m.edge_nonmanifold, on_chain)
    assert np.all(m.edge_sharp[on_chain] == INFINITE) and m.bad_edges == 3
    assert np.all(m.twin[on_chain[m.edge]] == -1)
    assert m.vertex_nonmanifold[:4].all() and not m.vertex_nonmanifold[4:].any()
    vs = m.base_vertex_sharpness(np.zeros(m.n))
    assert vs[0] == vs[3] == INFINITE and vs[1] == vs[2] == 0
    fan_f, fan_e, per_vertex = m.fans
    assert per_vertex[1] == 3 and per_vertex[5] == 1
    corner_at_1 = np.flatnonzero(m.verts == 1)
    assert np.all(fan_f[corner_at_1] == 2) and np.all(fan_e[corner_at_1] == 3)


def test_limit_points_along_a_non_manifold_crease_worked_by_hand():
    """The chain is an infinitely sharp crease, a cubic B-spline of its points with corners
    at its sharpened ends: the limit of point 1 is (p0 + 4 p1 + p2) / 6, of the chain's
    midpoint between 1 and 2 (p0 + 23 p1 + 23 p2 + p3) / 48, the ends stay put; every fin's
    patch passes through them."""
    faces, p = _fins()
    m = _tagged(faces, len(p))
    tree = build(m)
    ctrl = tree.control_points(p)
    lim1 = (p[0] + 4 * p[1] + p[2]) / 6
    lim2 = (p[1] + 4 * p[2] + p[3]) / 6
    mid = (p[0] + 23 * p[1] + 23 * p[2] + p[3]) / 48
    for fin in range(3):
        first = 6 * fin               # the fin's face on chain edge (0, 1), then (1, 2), (2, 3)
        x = _eval(tree, ctrl, first, [[0, 0], [1, 0]])
        np.testing.assert_allclose(x, [p[0], lim1], atol=1e-14)
        x = _eval(tree, ctrl, first + 1, [[0, 0], [0.5, 0], [1, 0]])
        np.testing.assert_allclose(x, [lim1, mid, lim2], atol=1e-14)
        x = _eval(tree, ctrl, first + 2, [[1, 0]])
        np.testing.assert_allclose(x, [p[3]], atol=1e-14)
    # the same limits from the refinement rules alone (one step, then the limit masks)
    r = refine(m, np.arange(m.n_faces))
    lim = limit_rows(r.child, np.arange(r.child.n)) @ (r.matrix @ p)
    for want in (p[0], lim1, mid, lim2, p[3]):
        assert np.min(np.linalg.norm(lim - want, axis=1)) < 1e-14


def test_a_non_manifold_crease_decouples_its_fins():
    """An infinitely sharp edge decouples the faces on either side: moving a point of one
    fin leaves the other fins' limit surfaces exactly where they were."""
    faces, p = _fins()
    m = _tagged(faces, len(p))
    tree = build(m)
    uv = np.random.default_rng(1).random((50, 2))
    q = p.copy()
    q[4 + 8 * 2 + 1] += [0.3, -0.2, 0.5]         # a point of fin 2 next to the chain
    a, b = tree.control_points(p), tree.control_points(q)
    for patch in range(12):                      # fins 0 and 1
        np.testing.assert_array_equal(_eval(tree, a, patch, uv), _eval(tree, b, patch, uv))
    moved = max(np.abs(_eval(tree, a, patch, uv) - _eval(tree, b, patch, uv)).max()
                for patch in range(12, 18))
    assert moved > 1e-3


def _cube(o):
    """The unit cube at ``o`` as six outward quads: points (8, 3), faces."""
    pts = [np.add(o, [x, y, z]) for x in (0, 1) for y in (0, 1) for z in (0, 1)]

    def i(x, y, z):
        return x * 4 + y * 2 + z
    faces = [[i(0, 0, 0), i(0, 1, 0), i(1, 1, 0), i(1, 0, 0)],
             [i(0, 0, 1), i(1, 0, 1), i(1, 1, 1), i(0, 1, 1)],
             [i(0, 0, 0), i(1, 0, 0), i(1, 0, 1), i(0, 0, 1)],
             [i(0, 1, 0), i(0, 1, 1), i(1, 1, 1), i(1, 1, 0)],
             [i(0, 0, 0), i(0, 0, 1), i(0, 1, 1), i(0, 1, 0)],
             [i(1, 0, 0), i(1, 1, 0), i(1, 1, 1), i(1, 0, 1)]]
    return pts, faces


def _two_cubes(offset, shared):
    """Cube A at the origin and cube B at ``offset``, B's points ``shared`` (B's index ->
    A's) welded to A's: faces, points."""
    pa, fa = _cube([0, 0, 0])
    pb, fb = _cube(offset)
    remap = dict(shared)
    pts = list(pa)
    for k in range(8):
        if k not in remap:
            remap[k] = len(pts)
            pts.append(pb[k])
    return fa + [[remap[v] for v in f] for f in fb], np.array(pts, float)


def _cubes_sharing_an_edge():
    """Cubes [0,1]^3 and [1,2] x [1,2] x [0,1] sharing the edge from point 6 (1, 1, 0) to
    point 7 (1, 1, 1): that edge has four faces."""
    return _two_cubes([1, 1, 0], {0: 6, 1: 7})


def test_two_cubes_sharing_an_edge():
    """The shared edge's ends have one non-manifold edge each, so OpenSubdiv sharpens them
    to corners: their limits are the points themselves, the shared edge is a straight
    crease between them (its midpoint's limit is the midpoint), and the patch trees agree
    with uniform refinement at every dyadic point of level 4."""
    faces, p = _cubes_sharing_an_edge()
    m = _tagged(faces, len(p))
    assert m.bad_edges == 1 and np.count_nonzero(m.vert_sharp) == 2
    assert m.vert_sharp[6] == m.vert_sharp[7] == INFINITE
    tree = build(m)
    ctrl = tree.control_points(p)
    seen = 0
    for f, face in enumerate(faces):
        for j in range(4):
            a, b = face[j], face[(j + 1) % 4]
            if {a, b} == {6, 7}:
                uv = [[0, 0], [1, 0], [1, 1], [0, 1]][j], [[1, 0], [1, 1], [0, 1], [0, 0]][j]
                x = _eval(tree, ctrl, f, [uv[0], np.mean(uv, 0), uv[1]])
                np.testing.assert_allclose(x, [p[a], (p[a] + p[b]) / 2, p[b]], atol=1e-14)
                seen += 1
    assert seen == 4
    _assert_uniform_limit(m, p, tree, ctrl)


def test_fins_agree_with_uniform_refinement():
    """Each fin's B-spline patches along the non-manifold crease (a boundary of valence 3
    in its own fan) are the limit that uniform refinement gives at every dyadic point."""
    faces, p = _fins()
    m = _tagged(faces, len(p))
    tree = build(m)
    ctrl = tree.control_points(p)
    _assert_uniform_limit(m, p, tree, ctrl)
    # every face is one B-spline patch: each fan along the crease is a regular boundary of
    # valence 3, each face at a sharpened end a regular corner
    assert tree.end_caps == 0 and tree.n_leaves == 18


def test_a_bowtie_point_is_a_corner():
    """Two cubes touching at one point (two closed fans, no non-manifold edge): the point is
    non-manifold and sharpened, so every patch around it reaches it exactly."""
    faces, p = _two_cubes([1, 1, 1], {0: 7})
    m = _tagged(faces, len(p))
    assert m.bad_edges == 0 and m.fans[2][7] == 2
    assert m.vertex_nonmanifold[7] and m.vert_sharp[7] == INFINITE
    assert np.count_nonzero(m.vert_sharp) == 1
    tree = build(m)
    ctrl = tree.control_points(p)
    hits = 0
    for f, face in enumerate(faces):
        j = face.index(7) if 7 in face else -1
        if j >= 0:
            x = _eval(tree, ctrl, f, [[[0, 0], [1, 0], [1, 1], [0, 1]][j]])
            np.testing.assert_allclose(x[0], p[7], atol=1e-14)
            hits += 1
    assert hits == 6


def test_faces_of_opposite_winding_meet_at_a_sharp_edge():
    """Two quads sharing an edge but wound the opposite ways: OpenSubdiv tags the edge
    non-manifold, so it is infinitely sharp (the two faces do not blend) and its ends are
    sharpened."""
    p = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0.2], [0, 1, 0.1], [2, 0, 0.3], [2, 1, 0]],
                 float)
    m = _tagged([[0, 1, 2, 3], [1, 2, 5, 4]], 6)
    e = [k for k, ab in enumerate(m.edges.tolist()) if set(ab) == {1, 2}][0]
    assert m.flipped == 1 and m.edge_nonmanifold[e] and m.edge_sharp[e] == INFINITE
    assert np.all(m.twin == -1)
    tree = build(m)
    ctrl = tree.control_points(p)
    # each quad is a lone quad with sharp corners: its bilinear patch
    uv = np.random.default_rng(2).random((100, 2))
    for f, q in enumerate(([0, 1, 2, 3], [1, 2, 5, 4])):
        u, v = uv[:, :1], uv[:, 1:]
        bil = (1 - u) * (1 - v) * p[q[0]] + u * (1 - v) * p[q[1]] + u * v * p[q[2]] + \
            (1 - u) * v * p[q[3]]
        np.testing.assert_allclose(_eval(tree, ctrl, f, uv), bil, atol=1e-13)


def _stage(tmp_path, faces, p, scheme="catmullClark"):
    from pxr import Gf, Usd, UsdGeom, UsdLux

    path = str(tmp_path / "nm.usda")
    stage = Usd.Stage.CreateNew(path)
    m = UsdGeom.Mesh.Define(stage, "/fins")
    m.CreatePointsAttr([Gf.Vec3f(*q) for q in p])
    m.CreateFaceVertexCountsAttr([len(f) for f in faces])
    m.CreateFaceVertexIndicesAttr([int(v) for f in faces for v in f])
    m.CreateSubdivisionSchemeAttr(scheme)
    UsdLux.DomeLight.Define(stage, "/sky")
    stage.GetRootLayer().Save()
    return path


def test_a_non_manifold_stage_reads_as_its_limit_surface(tmp_path):
    """Read from USD: no warning, every patch curved, the written corners on the limit
    (the crease points worked by hand above)."""
    from usdrad.usd.read import read_stage

    faces, p = _fins()
    scene = read_stage(_stage(tmp_path, faces, p))
    assert not [w for w in scene.warnings if "/fins" in w], scene.warnings
    assert np.all(scene.curved_patches(np.arange(scene.n_patches)))
    corners = scene.corners.reshape(-1, 3)
    lim1 = (p[0] + 4 * p[1] + p[2]) / 6
    assert np.min(np.linalg.norm(corners - lim1, axis=1)) < 1e-6


def test_a_loop_non_manifold_mesh_takes_the_same_rules(tmp_path):
    """Loop (triangles) follows the same tags: three triangle fins on one edge read with no
    warning, the shared edge's ends (sharpened: one non-manifold edge each) stay put."""
    from usdrad.usd.read import read_stage

    p = np.array([[0, 0, 0], [1, 0, 0], [0.5, 1, 0], [0.5, -0.5, 0.9], [0.5, -0.5, -0.9]])
    faces = [[0, 1, 2], [1, 0, 3], [0, 1, 4]]
    scene = read_stage(_stage(tmp_path, faces, p, scheme="loop"))
    assert not [w for w in scene.warnings if "/fins" in w], scene.warnings
    corners = scene.corners.reshape(-1, 3)
    for k in (0, 1):
        assert np.min(np.linalg.norm(corners - p[k], axis=1)) < 1e-6


@pytest.mark.parametrize("faces,scheme,expect", [
    ([[0, 1, 2, 3], [3, 2]], "catmullClark", "1 faces have fewer than three points"),
    ([[0, 1, 2], [1, 4, 1]], "loop", "1 faces use a point twice")])
def test_what_usdrad_cannot_refine_is_its_cage_with_one_warning(tmp_path, faces, scheme,
                                                                expect):
    from usdrad.usd.read import read_stage

    p = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [0.5, -1, 0.2]], float)
    scene = read_stage(_stage(tmp_path, faces, p, scheme=scheme))
    warn = [w for w in scene.warnings if "/fins" in w and "control cage" in w]
    assert len(warn) == 1 and expect in warn[0], scene.warnings
    assert not np.any(scene.curved_patches(np.arange(scene.n_patches)))


def test_faces_using_a_point_twice_are_refined_as_opensubdiv_does():
    """A face with a degenerate edge (one point at two consecutive corners) and a folded face
    (an edge repeated within it) hang off a grid. As in OpenSubdiv's Vtr, a degenerate edge
    and an edge's repeat within its face are edges of their own, non-manifold, and the
    points on them sharpened; a degenerate edge's two child edges stay two edges. With all
    its corners and edges sharp, each such face is the bilinear patch of its four corners,
    and the patch trees agree with uniform refinement at every dyadic point of level 4."""
    n = 3
    x, y = np.meshgrid(np.arange(n + 1), np.arange(n + 1), indexing="ij")
    p = np.stack([x.ravel(), y.ravel(), np.sin(1.3 * x.ravel() + y.ravel())], 1).astype(float)
    faces = [[i * (n + 1) + j, (i + 1) * (n + 1) + j, (i + 1) * (n + 1) + j + 1,
              i * (n + 1) + j + 1] for i in range(n) for j in range(n)]
    faces += [[5, 5, 10, 15], [1, 2, 1, 0]]
    m = _tagged(faces, len(p))
    nm = sorted(map(tuple, m.edges[m.edge_nonmanifold].tolist()))
    assert nm == [(0, 1), (0, 1), (1, 2), (1, 2), (5, 5)]
    assert np.flatnonzero(m.vert_sharp).tolist() == [0, 1, 2, 3, 5, 10, 12, 15]
    tree = build(m)
    ctrl = tree.control_points(p)
    uv = np.random.default_rng(3).random((100, 2))
    u, v = uv[:, :1], uv[:, 1:]
    for f in (9, 10):
        q = p[faces[f]]
        bil = (1 - u) * (1 - v) * q[0] + u * (1 - v) * q[1] + u * v * q[2] + (1 - u) * v * q[3]
        np.testing.assert_allclose(_eval(tree, ctrl, f, uv), bil, atol=1e-13)
    _assert_uniform_limit(m, p, tree, ctrl)


def test_a_non_manifold_stage_bakes_and_writes_its_limit_points(tmp_path):
    """End to end under a dome: the fins bake (finite values, no cage warning) and the
    written mesh, subdivisionScheme none, holds the crease's hand-worked limit points at
    the chain's points and midpoints (level 1 elements)."""
    from pxr import UsdGeom
    from support.stages import composed

    import usdrad

    faces, p = _fins()
    path = _stage(tmp_path, faces, p)
    out = tmp_path / "nm.radiosity.usda"
    res = usdrad.bake(path, str(out), level=1, samples=4, progress=False)
    assert np.all(np.isfinite(res.field.values))
    assert not [w for w in res.scene.warnings if "/fins" in w]
    stage = composed(out, path)
    mesh = UsdGeom.Mesh(stage.GetPrimAtPath("/fins"))
    assert mesh.GetSubdivisionSchemeAttr().Get() == "none"
    written = np.asarray(mesh.GetPointsAttr().Get(), np.float64)
    want = [p[0], (p[0] + 4 * p[1] + p[2]) / 6, (p[0] + 23 * p[1] + 23 * p[2] + p[3]) / 48,
            (p[1] + 4 * p[2] + p[3]) / 6, p[3]]
    for w in want:
        assert np.min(np.linalg.norm(written - w, axis=1)) < 1e-6


def test_a_fan_that_leaves_and_returns_along_one_non_manifold_edge_is_isolated():
    """Two fins on the chain 0-1-2-3 and a 'pillow' of two quads at point 1 whose fan starts
    and ends on the chain edge (1, 2): point 1 keeps the crease rule (two non-manifold edges,
    no boundary, more faces than edges), but the pillow's fan does not run along the crease
    (its two boundary edges are one edge), so its faces are no boundary B-spline patches
    there: isolated, they agree with uniform refinement."""
    faces, p = _fins(k=2)
    y, q1, q2 = len(p), len(p) + 1, len(p) + 2
    p = np.vstack([p, [[1.2, -0.4, 0.9], [2.1, -0.3, 1.1], [1.6, -0.9, 0.5]]])
    faces = faces + [[1, 2, q1, y], [1, y, q2, 2]]
    m = _tagged(faces, len(p))
    assert m.vert_sharp[1] == 0 and m.edge_faces[m.edge[m.verts == 1]].max() == 4
    tree = build(m)
    ctrl = tree.control_points(p)
    _assert_uniform_limit(m, p, tree, ctrl)


def _assert_uniform_limit(m, p, tree, ctrl):
    """Every patch of ``tree`` equals uniform refinement's limit (depth 4) at the 17 x 17
    dyadic points of its domain."""
    ref = uniform_limit(m, p, 4)
    iu, iv = np.meshgrid(np.arange(17), np.arange(17), indexing="ij")
    uv = np.stack([iu.ravel() / 16, iv.ravel() / 16], 1)
    for patch in range(tree.n_patches):
        np.testing.assert_allclose(_eval(tree, ctrl, patch, uv), ref[patch].reshape(-1, 3),
                                   atol=1e-12)


def _shared_assets():
    here = __import__("pathlib").Path(__file__).resolve()
    for d in here.parents:
        if (d / "shared" / "assets" / "OpenChessSet").is_dir():
            return d / "shared" / "assets"
    return None


def _project(tree, ctrl, patch, uv, x):
    """Distance of ``x`` (m, 3) from ``tree``'s surface over ``patch``: Gauss-Newton from
    ``uv`` (m, 2), (u,v) kept in the patch."""
    w = np.array(uv, float)
    for _ in range(8):
        y, yu, yv = evaluate_splines(np.full(len(w), tree.root[patch]), w, tree.node_child,
                                     tree.node_leaf, ctrl)
        jac = np.stack([yu, yv], -1)
        jtj = np.einsum("mki,mkj->mij", jac, jac)
        jtr = np.einsum("mki,mk->mi", jac, x - y)
        w = np.clip(w + np.linalg.solve(jtj, jtr[..., None])[..., 0], 0.0, 1.0)
    return np.linalg.norm(x - _eval(tree, ctrl, patch, w), axis=1)


def test_the_pawn_body_isolated_to_its_tolerance_stays_on_its_limit_surface():
    """The Open Chess Set's Pawn body (21,951 control faces, 1,010 triangles, non-manifold
    points, 6,944 irregular corners): isolated to 1e-5 of its extent it needs about a quarter
    of depth 10's leaves, and points at random (u,v) of its patches (uniform, and
    concentrated at the irregular corner 0) lie within that tolerance of the depth-10
    surface (a cap's (u,v) slides along the surface: a point near a patch edge may have its
    nearest point on the neighbouring patch)."""
    assets = _shared_assets()
    if assets is None:
        pytest.skip("shared/assets (the Open Chess Set) not present")
    from pxr import Usd, UsdGeom

    from usdrad.surface.tree import _ring
    from usdrad.usd.subdivision import TOLERANCE, control_mesh
    from usdrad.usd.warnings import Warnings

    stage = Usd.Stage.Open(str(assets / "OpenChessSet" / "assets" / "Pawn" / "Pawn.usd"))
    prim = next(p for p in stage.Traverse() if p.IsA(UsdGeom.Mesh) and "Body" in str(p.GetPath()))
    m = UsdGeom.Mesh(prim)
    pts = np.asarray(m.GetPointsAttr().Get(), np.float64)
    counts = np.asarray(m.GetFaceVertexCountsAttr().Get(), np.int64)
    indices = np.asarray(m.GetFaceVertexIndicesAttr().Get(), np.int64)
    me, holes = control_mesh(m, path="pawn", ppath=str(prim.GetPath()),
                             time=Usd.TimeCode.Default(), warn=Warnings("pawn"), n=len(pts),
                             counts=counts, indices=indices, active=np.ones(counts.size, bool))
    size = float(np.linalg.norm(np.ptp(pts, axis=0)))
    tol = TOLERANCE * size
    coarse = build(me, holes, points=pts, tolerance=tol)
    fixed = build(me, holes)
    assert coarse.n_leaves < 0.3 * fixed.n_leaves
    cc, cf = coarse.control_points(pts), fixed.control_points(pts)
    rng = np.random.default_rng(5)
    g = np.arange(101) / 100.0
    grid = np.stack(np.meshgrid(g, g, indexing="ij"), -1).reshape(-1, 2)
    err = 0.0
    for patch in rng.choice(coarse.n_patches, 600, replace=False):
        uv = np.concatenate([rng.random((30, 2)), rng.random((30, 2)) ** 4])
        x = _eval(coarse, cc, patch, uv)
        d = _project(fixed, cf, patch, uv, x)
        for k in np.flatnonzero(d > tol):      # look on the neighbouring patches too
            near = np.flatnonzero(np.isin(coarse.patch_face,
                                          _ring(me, coarse.patch_face[[patch]])))
            for q in near:              # from the nearest grid point of each
                j = int(np.argmin(np.linalg.norm(_eval(fixed, cf, q, grid) - x[k], axis=1)))
                d[k] = min(d[k], _project(fixed, cf, q, grid[[j]], x[[k]])[0])
        err = max(err, float(d.max()))
    assert err <= tol, err / size
