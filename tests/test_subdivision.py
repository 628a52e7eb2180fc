"""Subdivision surfaces: exact limit positions, agreement with uniform refinement, OpenSubdiv's
creasing rules worked by hand, the end caps' stated bound, and bakes that keep the shape."""

from __future__ import annotations

import numpy as np
import pytest
from support.stages import composed, diffuse_material
from support.subdiv import cube_mesh, mesh_of, uniform_limit

from usdrad.surface.catmark import limit_rows, refine
from usdrad.surface.evaluate import evaluate_splines
from usdrad.surface.halfedge import INFINITE
from usdrad.surface.tree import build


def _eval(tree, ctrl, patch, uv):
    uv = np.asarray(uv, float).reshape(-1, 2)
    return evaluate_splines(np.full(len(uv), tree.root[patch]), uv, tree.node_child,
                            tree.node_leaf, ctrl)


def _grid_mesh(n=4, sharp=None, corners=None, **kw):
    """An n x n grid of quads over a bumpy height field, points numbered i * (n+1) + j."""
    xs = np.arange(n + 1)
    x, y = np.meshgrid(xs, xs, indexing="ij")
    p = np.stack([x.ravel(), y.ravel(), np.sin(1.3 * x.ravel() + y.ravel())], 1).astype(float)
    faces = [[i * (n + 1) + j, (i + 1) * (n + 1) + j, (i + 1) * (n + 1) + j + 1,
              i * (n + 1) + j + 1] for i in range(n) for j in range(n)]
    m = mesh_of(faces, (n + 1) ** 2, edge_sharp=sharp, vert_sharp=corners)
    return m, p


def test_cube_limit_corners_and_face_centres_are_exact():
    """Catmull-Clark of the cube [-1, 1]^3: the corner limit is (1/2, 1/2, 1/2) (valence 3:
    (9 v + 4 sum e + sum d) / 24) and the face centre lies at 68/81 = 0.8395061...
    (the limit mask at the level-1 face point)."""
    m, p = cube_mesh()
    tree = build(m)
    ctrl = tree.control_points(p)
    for patch in range(6):
        x, _, _ = _eval(tree, ctrl, patch, [[0, 0], [1, 0], [1, 1], [0, 1], [0.5, 0.5]])
        np.testing.assert_allclose(np.abs(x[:4]), 0.5, atol=1e-14)
        np.testing.assert_allclose(np.sort(np.abs(x[4])), [0, 0, 68 / 81], atol=1e-14)
    assert abs(68 / 81 - 0.8395061728) < 1e-10


@pytest.mark.parametrize("name,depth", [("cube", 6), ("octahedron", 6), ("grid", 6),
                                        ("grid-edge-only", 6), ("crease", 6), ("dart", 4),
                                        ("semi-sharp", 6), ("corners", 6)])
def test_patch_trees_agree_with_uniform_refinement(name, depth):
    """Every dyadic point of level 4 evaluates to the limit of the vertex that four steps of
    uniform refinement put there (B-spline leaves and end-cap corners alike). A dart (a
    crease that ends inside) takes the smooth limit mask, as in OpenSubdiv, which is exact
    only at the level it is applied: that case isolates to depth 4."""
    if name == "cube":
        m, p = cube_mesh()
    elif name == "octahedron":
        p = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], float)
        m = mesh_of([[0, 2, 4], [2, 1, 4], [1, 3, 4], [3, 0, 4], [2, 0, 5], [1, 2, 5],
                     [3, 1, 5], [0, 3, 5]], 6)
    elif name == "grid":
        m, p = _grid_mesh(corners={0: INFINITE, 4: INFINITE, 20: INFINITE, 24: INFINITE})
    elif name == "grid-edge-only":
        m, p = _grid_mesh()
    elif name == "crease":
        m, p = _grid_mesh(sharp={(5, 6): INFINITE, (6, 7): INFINITE, (7, 8): INFINITE,
                                 (8, 9): INFINITE},
                          corners={0: INFINITE, 4: INFINITE, 20: INFINITE, 24: INFINITE})
    elif name == "dart":
        m, p = _grid_mesh(sharp={(5, 6): INFINITE, (6, 7): INFINITE, (7, 8): INFINITE})
    elif name == "semi-sharp":
        m, p = _grid_mesh(sharp={(6, 7): 2.5, (7, 8): 1.0, (7, 12): 0.5})
    else:
        m, p = _grid_mesh(corners={6: 3.0, 12: INFINITE, 18: 0.5})
    ref = uniform_limit(m, p, 4)
    tree = build(m, depth=depth)
    ctrl = tree.control_points(p)
    for patch in range(tree.n_patches):
        n = ref[patch].shape[0] - 1
        iu, iv = np.meshgrid(np.arange(n + 1), np.arange(n + 1), indexing="ij")
        x, _, _ = _eval(tree, ctrl, patch, np.stack([iu.ravel() / n, iv.ravel() / n], 1))
        assert np.all(np.isfinite(ref[patch]))
        np.testing.assert_allclose(x, ref[patch].reshape(-1, 3), atol=1e-12)


def test_a_lone_quad_with_sharp_corners_is_its_bilinear_patch():
    """interpolateBoundary edgeAndCorner on one quad: the boundary is sharp, the four
    corners are sharp, and the limit is exactly the bilinear patch of its points."""
    p = np.array([[0, 0, 0], [2, 0, 0.5], [2, 1, -0.3], [0, 1.5, 0.2]], float)
    m = mesh_of([[0, 1, 2, 3]], 4, vert_sharp={k: INFINITE for k in range(4)})
    tree = build(m)
    assert tree.end_caps == 0 and tree.n_leaves == 1          # one regular corner patch
    ctrl = tree.control_points(p)
    uv = np.random.default_rng(0).random((200, 2))
    x, _, _ = _eval(tree, ctrl, 0, uv)
    u, v = uv[:, :1], uv[:, 1:]
    bil = (1 - u) * (1 - v) * p[0] + u * (1 - v) * p[1] + u * v * p[2] + (1 - u) * v * p[3]
    np.testing.assert_allclose(x, bil, atol=1e-13)


def test_crease_rules_worked_by_hand():
    """OpenSubdiv's rules on a straight infinitely sharp crease through a planar grid
    lifted at one crease vertex: the crease vertex refines to 3/4 v + (a + b)/8, a crease
    edge to its midpoint, and the limit of a crease vertex is (a + 4 v + b) / 6."""
    m, p = _grid_mesh(sharp={(5, 6): INFINITE, (6, 7): INFINITE, (7, 8): INFINITE,
                             (8, 9): INFINITE})
    p[:, 2] = 0.0
    p[7, 2] = 1.0                                          # a bump on the crease
    r = refine(m, np.arange(m.n_faces))
    q = r.matrix @ p
    nf, ne = m.n_faces, m.edges.shape[0]
    # child vertices: face points, edge points, vertex points (each in order of first use)
    v_order = list(dict.fromkeys(m.verts.tolist()))
    e_order = list(dict.fromkeys(m.edge.tolist()))

    def vertex_point(v):
        return q[nf + ne + v_order.index(v)]

    np.testing.assert_allclose(vertex_point(7), 0.75 * p[7] + 0.125 * (p[6] + p[8]),
                               atol=1e-15)
    # a smooth vertex off the crease: (n-2)/n v + sum(e)/n^2 + sum(F)/n^2, n = 4
    faces12 = [f for f in range(nf) if 12 in m.verts[m.start[f]:m.start[f] + 4]]
    cen = sum(p[m.verts[m.start[f]:m.start[f] + 4]].mean(0) for f in faces12)
    np.testing.assert_allclose(vertex_point(12), 0.5 * p[12] + p[[7, 11, 13, 17]].sum(0) / 16
                               + cen / 16, atol=1e-15)
    # the crease edge (6, 7) refines to its midpoint
    e = [k for k in range(ne) if set(m.edges[k].tolist()) == {6, 7}][0]
    np.testing.assert_allclose(q[nf + e_order.index(e)], 0.5 * (p[6] + p[7]), atol=1e-15)
    # the limit at the crease vertex
    tree = build(m)
    ctrl = tree.control_points(p)
    lim = (p[6] + 4 * p[7] + p[8]) / 6
    # point 7 = (1, 2) is corner 3 of face (1, 1) (points 6, 11, 12, 7) and corner 0 of
    # face (1, 2)
    patch = 1 * 4 + 2
    x, _, _ = _eval(tree, ctrl, patch, [[0, 0]])
    np.testing.assert_allclose(x[0], lim, atol=1e-14)


def test_semi_sharp_edge_of_sharpness_one_is_a_crease_for_one_step():
    """Sharpness 1 on the whole middle row: one crease step (the fractional weight of the
    transition is 1), then smooth; the limit at its vertex is the smooth limit of the
    level-1 points, which the hand-made level-1 mesh reproduces."""
    sharp = {(5, 6): 1.0, (6, 7): 1.0, (7, 8): 1.0, (8, 9): 1.0}
    m, p = _grid_mesh(sharp=sharp)
    m_inf, _ = _grid_mesh(sharp={k: INFINITE for k in sharp})
    r1, r_inf = refine(m, np.arange(m.n_faces)), refine(m_inf, np.arange(m.n_faces))
    # one step: the same points as an infinitely sharp crease
    np.testing.assert_allclose(r1.matrix @ p, r_inf.matrix @ p, atol=1e-15)
    # then smooth: every child edge along the row has sharpness 0
    assert np.all(r1.child.edge_sharp[r1.child.edge_faces == 2] == 0)
    lim_ref = limit_rows(r1.child, np.arange(r1.child.n)) @ (r1.matrix @ p)
    tree = build(m, depth=6)
    ctrl = tree.control_points(p)
    x, _, _ = _eval(tree, ctrl, 6, [[0, 0]])        # face (1, 2) starts at point 7
    assert np.min(np.linalg.norm(lim_ref - x[0], axis=1)) < 1e-13


def test_corner_sharpness_pins_the_limit_to_the_point():
    m, p = _grid_mesh(corners={12: INFINITE})
    tree = build(m)
    ctrl = tree.control_points(p)
    x, _, _ = _eval(tree, ctrl, 10, [[0, 0]])        # face (2, 2) starts at point 12
    np.testing.assert_allclose(x[0], p[12], atol=1e-14)


def _star(n, rings=3):
    """A disk of quads around one vertex of valence n (boundary outside)."""
    pts, idx = [[0, 0, 0.3]], {}
    for r in range(1, rings + 1):
        for k in range(2 * n):
            a = np.pi * k / n
            idx[(r, k)] = len(pts)
            pts.append([r * np.cos(a), r * np.sin(a), 0.3 * np.cos(3 * a) / r])
    faces = [[0, idx[(1, 2 * k)], idx[(1, 2 * k + 1)], idx[(1, (2 * k + 2) % (2 * n))]]
             for k in range(n)]
    for r in range(1, rings):
        for k in range(2 * n):
            faces.append([idx[(r, k)], idx[(r + 1, k)], idx[(r + 1, (k + 1) % (2 * n))],
                          idx[(r, (k + 1) % (2 * n))]])
    return mesh_of(faces, len(pts)), np.array(pts)


@pytest.mark.parametrize("valence,bound", [(3, 2e-6), (5, 3e-5), (6, 8e-5), (8, 2e-4)])
def test_end_caps_lie_within_the_stated_bound(valence, bound):
    """Near an extraordinary vertex the limit is no polynomial: at the isolation depth (10)
    the last nodes are bilinear patches through exact limit points. Against depth 16 their
    points lie within ``bound`` of the mesh's extent (docs/geometry.md states it)."""
    m, p = _star(valence)
    size = np.ptp(p, axis=0).max()
    fine = build(m, depth=16)
    coarse = build(m)
    cf, cc = fine.control_points(p), coarse.control_points(p)
    uv = np.random.default_rng(valence).random((4000, 2)) * 4 * 2.0 ** -10
    err = 0.0
    for patch in range(valence):
        a, _, _ = _eval(coarse, cc, patch, uv)
        b, _, _ = _eval(fine, cf, patch, uv)
        err = max(err, float(np.linalg.norm(a - b, axis=1).max()))
    assert err / size < bound
    assert err > 0                      # the caps are an approximation, and it is measured


def test_triangle_subdivision_rule_smooth_weights_a_triangles_centre():
    """OpenSubdiv's ``smooth`` triangle rule at level 0: an edge between a triangle and a
    quad refines to 0.14 (a + b) + 0.36 (F_tri + F_quad) (face weight (0.47 + 0.25) / 2)."""
    p = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0.5], [0, 1, 0], [0.5, -1, 0.3]], float)
    m = mesh_of([[0, 1, 2, 3], [1, 0, 4]], 5)
    e = [k for k in range(m.edges.shape[0]) if set(m.edges[k].tolist()) == {0, 1}][0]
    order = list(dict.fromkeys(m.edge.tolist()))
    f_quad, f_tri = p[[0, 1, 2, 3]].mean(0), p[[1, 0, 4]].mean(0)
    smooth = refine(m, np.arange(2), tri_smooth=True).matrix @ p
    plain = refine(m, np.arange(2)).matrix @ p
    # the edge (0, 1) is interior: both faces share it
    np.testing.assert_allclose(smooth[2 + order.index(e)],
                               0.14 * (p[0] + p[1]) + 0.36 * (f_quad + f_tri), atol=1e-15)
    np.testing.assert_allclose(plain[2 + order.index(e)],
                               0.25 * (p[0] + p[1] + f_quad + f_tri), atol=1e-15)


def test_holes_shape_their_neighbours_but_are_not_patches():
    m, p = _grid_mesh()
    holes = np.zeros(16, bool)
    holes[5] = True
    tree = build(m, holes)
    assert tree.n_patches == 15 and 5 not in tree.patch_face.tolist()
    full = build(m)
    a, b = tree.control_points(p), full.control_points(p)
    uv = np.random.default_rng(1).random((50, 2))
    # a face next to the hole evaluates as in the full mesh: the hole still shapes it
    x, _, _ = _eval(tree, a, int(np.flatnonzero(tree.patch_face == 6)[0]), uv)
    y, _, _ = _eval(full, b, 6, uv)
    np.testing.assert_allclose(x, y, atol=1e-13)


def test_interpolate_boundary_none_makes_boundary_faces_holes(tmp_path):
    """OpenSubdiv with interpolateBoundary none: faces at the boundary are holes (they shape
    the others and are not surface); a 4 x 4 grid keeps its inner 2 x 2 faces."""
    from pxr import Usd, UsdGeom, UsdLux, Vt

    from usdrad.usd.read import read_stage

    path = str(tmp_path / "g.usda")
    stage = Usd.Stage.CreateNew(path)
    m_, p = _grid_mesh()
    mesh = UsdGeom.Mesh.Define(stage, "/grid")
    mesh.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(p.astype(np.float32)))
    mesh.CreateFaceVertexCountsAttr([4] * 16)
    mesh.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(m_.verts.astype(np.int32)))
    mesh.CreateInterpolateBoundaryAttr("none")
    UsdLux.DomeLight.Define(stage, "/sky")
    stage.GetRootLayer().Save()
    scene = read_stage(path)
    assert sorted(scene.face.tolist()) == [5, 6, 9, 10]


def test_a_convex_limit_surface_under_a_dome_and_its_written_points(tmp_path):
    """The catmullClark cube [-1, 1]^3 is convex: under a uniform dome B = rho pi L on every
    element (z-test; only |J| varies), its written mesh says subdivisionScheme none, and
    every written point is a limit point (the elements' corners of the level-2 uniform
    refinement, the display faces' of level 6, to float32)."""
    from pxr import Gf, Usd, UsdGeom, UsdLux
    from scipy.spatial import cKDTree

    import usdrad

    path = str(tmp_path / "cube.usda")
    stage = Usd.Stage.CreateNew(path)
    UsdGeom.SetStageUpAxis(stage, "Z")
    stage.SetDefaultPrim(UsdGeom.Xform.Define(stage, "/World").GetPrim())
    me, p = cube_mesh()
    m = UsdGeom.Mesh.Define(stage, "/World/cube")          # subdivisionScheme unauthored
    m.CreatePointsAttr([Gf.Vec3f(*q) for q in p])
    m.CreateFaceVertexCountsAttr([4] * 6)
    m.CreateFaceVertexIndicesAttr([int(k) for k in me.verts])
    diffuse_material(stage, m.GetPrim(), [0.6] * 3, "/World/m")
    UsdLux.DomeLight.Define(stage, "/World/Sky").CreateIntensityAttr(1.0)
    stage.GetRootLayer().Save()
    out = tmp_path / "cube.radiosity.usda"
    res = usdrad.bake(path, str(out), level=2, samples=16, progress=False)
    b, se = res.field.values[:, 0], res.field.stderr[:, 0]
    assert np.all(np.abs(b - 0.6 * np.pi) <= 4.5 * se + 1e-5)
    c = composed(out, path)
    mesh = UsdGeom.Mesh(c.GetPrimAtPath("/World/cube"))
    assert mesh.GetSubdivisionSchemeAttr().Get() == "none"
    written = np.asarray(mesh.GetPointsAttr().Get(), np.float64)
    ref = np.concatenate([g.reshape(-1, 3) for g in uniform_limit(me, p, 2)])
    d, _ = cKDTree(ref).query(written)
    # the 98 element corners, and display faces below them (docs/elements.md) whose points
    # are the limit points of deeper dyadic levels
    assert np.count_nonzero(d < 1e-6) == 98
    fine = np.concatenate([g.reshape(-1, 3) for g in uniform_limit(me, p, 6)])
    d, _ = cKDTree(fine).query(written)
    assert len(written) > 98 and d.max() < 1e-6
    assert abs(np.abs(written).max() - 68 / 81) < 1e-6             # the face centres


@pytest.mark.parametrize("budget,expect", [(200, "isolated to depth 2 instead of 10"),
                                           (100, "baked as its control cage")])
def test_a_mesh_past_the_leaf_budget_is_isolated_less_or_baked_as_its_cage(
        tmp_path, monkeypatch, budget, expect):
    """Dense subdivision meshes (a triangle mesh without subdivisionScheme none is
    catmullClark) must not blow up: past the budget the depth drops, then the cage is baked,
    each with one warning."""
    from pxr import Gf, Usd, UsdGeom, UsdLux

    from usdrad.usd import subdivision
    from usdrad.usd.read import read_stage

    monkeypatch.setattr(subdivision, "LEAF_BUDGET", budget)
    path = str(tmp_path / "c.usda")
    stage = Usd.Stage.CreateNew(path)
    me, p = cube_mesh()
    m = UsdGeom.Mesh.Define(stage, "/cube")
    m.CreatePointsAttr([Gf.Vec3f(*q) for q in p])
    m.CreateFaceVertexCountsAttr([4] * 6)
    m.CreateFaceVertexIndicesAttr([int(k) for k in me.verts])
    UsdLux.DomeLight.Define(stage, "/sky")
    stage.GetRootLayer().Save()
    scene = read_stage(path)
    warn = [w for w in scene.warnings if "/cube" in w]
    assert len(warn) == 1 and expect in warn[0], warn
    curved = scene.curved_patches(np.arange(scene.n_patches))
    assert np.all(curved) if budget == 200 else not np.any(curved)


def _off_surface(fine, cf, patch, uv, x):
    """Distance of points ``x`` (m, 3), found at ``uv`` (m, 2) of a coarser tree's patch,
    from the fine tree's surface of that patch: Gauss-Newton projection from the same (u,v)
    (an end cap's (u,v) slides along the surface near an extraordinary point)."""
    w = np.array(uv, float)
    for _ in range(8):
        y, yu, yv = _eval(fine, cf, patch, w)
        jac = np.stack([yu, yv], -1)                                   # (m, 3, 2)
        jtj = np.einsum("mki,mkj->mij", jac, jac)
        jtr = np.einsum("mki,mk->mi", jac, x - y)
        w = np.clip(w + np.linalg.solve(jtj, jtr[..., None])[..., 0], 0.0, 1.0)
    y, _, _ = _eval(fine, cf, patch, w)
    return np.linalg.norm(x - y, axis=1)


def _crease_pyramid():
    """The crease pyramids' stand-in as a Mesh (tests/support/subdiv.py: semi-sharp creases
    2.5 and 1.25, a semi-sharp apex corner, a quad base and four triangles)."""
    p = np.array([(-1, -1, 0), (1, -1, 0), (1, 1, 0), (-1, 1, 0), (0, 0, 1.5)], float)
    faces = [[0, 3, 2, 1], [0, 1, 4], [1, 2, 4], [2, 3, 4], [3, 0, 4]]
    sharp = {(0, 1): 2.5, (1, 2): 2.5, (2, 3): 2.5, (3, 0): 2.5,
             (0, 4): 1.25, (1, 4): 1.25, (2, 4): 1.25, (3, 4): 1.25}
    return mesh_of(faces, 5, edge_sharp=sharp, vert_sharp={4: 2.5}), p


@pytest.mark.parametrize("case", ["star3", "star5", "star8", "pyramid", "cube"])
def test_tolerance_driven_isolation_meets_its_bound(case):
    """With a tolerance, an irregular node stops isolating once its bilinear cap lies that
    close to the limit surface: points of the coarse tree at random (u,v) lie within the
    tolerance of the surface isolated to depth 16, with far fewer leaves than depth 10."""
    if case.startswith("star"):
        m, p = _star(int(case[4:]))
    elif case == "pyramid":
        m, p = _crease_pyramid()
    else:
        m, p = cube_mesh()
    size = float(np.linalg.norm(np.ptp(p, axis=0)))
    tol = 1e-5 * size
    coarse = build(m, points=p, tolerance=tol)
    fixed = build(m)
    fine = build(m, depth=16)
    cc, cf = coarse.control_points(p), fine.control_points(p)
    assert coarse.n_leaves < fixed.n_leaves
    rng = np.random.default_rng(7)
    err = 0.0
    for patch in range(coarse.n_patches):
        # uniform over the patch and concentrated at its corner 0 (the irregular point)
        uv = np.concatenate([rng.random((300, 2)), rng.random((300, 2)) ** 4])
        x, _, _ = _eval(coarse, cc, patch, uv)
        err = max(err, float(_off_surface(fine, cf, patch, uv, x).max()))
    assert err <= tol, (err / size, coarse.n_leaves, fixed.n_leaves)
    # without a tolerance the caps stop only at the depth (the tree as before)
    assert build(m, points=p).n_leaves == fixed.n_leaves


def test_crease_pyramids_read_within_their_memory_budget(tmp_path, monkeypatch):
    """The crease-pyramid stand-in (three semi-sharp pyramids, 40 patches): its patch trees
    stop isolating within the tolerance, so the curved tables stay within 1 MiB (0.73 MiB;
    1.15 MiB isolated to depth 10; ``benchmarks/curved_memory.py`` measures the process) and
    the three meshes, one topology and one set of local points, keep one copy of their local
    leaves."""
    from support.subdiv import crease_pyramids_stage

    from usdrad.usd import subdivision
    from usdrad.usd.read import read_stage

    scene = read_stage(crease_pyramids_stage(str(tmp_path / "p.usda")))
    cv = scene.curved
    size = sum(getattr(cv, k).nbytes for k in ("node_child", "node_leaf", "ctrl", "ctrl_local"))
    trees = {id(t): t for _, t, _ in cv.stencils.values()}
    assert len(trees) == 1 and cv.ctrl_local.data.shape[0] * 3 == cv.ctrl.shape[0]
    assert size < 2 ** 20, size
    assert subdivision.TOLERANCE == 1e-5
    monkeypatch.setattr(subdivision, "TOLERANCE", 0.0)            # isolated to depth 10
    fixed = read_stage(crease_pyramids_stage(str(tmp_path / "q.usda"))).curved
    assert cv.ctrl.shape[0] < 0.7 * fixed.ctrl.shape[0]
