"""Loop subdivision: OpenSubdiv's masks worked by hand, exact limit points (closed
polyhedra, the regular lattice's box spline, boundary B-spline curves), the stated distance
bound against deeper refinement, and Loop stages that bake on their limit surface."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
from support.stages import composed, diffuse_material
from support.subdiv import mesh_of

from usdrad.surface import loop

OCTA_P = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], float)
OCTA_F = [[0, 2, 4], [2, 1, 4], [1, 3, 4], [3, 0, 4], [2, 0, 5], [1, 2, 5], [3, 1, 5],
          [0, 3, 5]]
TET_P = np.array([[1, 1, 1], [1, -1, -1], [-1, 1, -1], [-1, -1, 1]], float)
TET_F = [[0, 1, 2], [0, 3, 1], [0, 2, 3], [1, 3, 2]]


def _lattice(n, height=None, **kw):
    """An n x n square lattice cut along (1, 1) into 2 n^2 triangles, point (i, j) at
    i * (n + 1) + j and position (i, j, height(i, j))."""
    i, j = np.meshgrid(np.arange(n + 1), np.arange(n + 1), indexing="ij")
    i, j = i.ravel().astype(float), j.ravel().astype(float)
    z = np.zeros_like(i) if height is None else height(i, j)
    p = np.stack([i, j, z], 1)

    def k(a, b):
        return a * (n + 1) + b

    faces = []
    for a in range(n):
        for b in range(n):
            faces += [[k(a, b), k(a + 1, b), k(a + 1, b + 1)],
                      [k(a, b), k(a + 1, b + 1), k(a, b + 1)]]
    return mesh_of(faces, (n + 1) ** 2, **kw), p


def test_weights_are_opensubdivs():
    """beta(n) = (5/8 - (3/8 + cos(2 pi / n) / 4)^2) / n: 1/16 at 6, 3/16 at 3, 31/256 at 4;
    the limit's chi = 1 / (n + 3 / (8 beta)): 1/12, 1/5, 31/220."""
    np.testing.assert_allclose(loop.smooth_weight([6, 3, 4]), [1 / 16, 3 / 16, 31 / 256],
                               rtol=1e-15)
    np.testing.assert_allclose(loop.limit_weight([6, 3, 4]), [1 / 12, 1 / 5, 31 / 220],
                               rtol=1e-14)


def test_one_step_masks_worked_by_hand():
    """Interior edge point 3/8 (a + b) + 1/8 (c + d); regular vertex 5/8 v + 1/16 sum(e);
    boundary edge midpoint; boundary vertex 3/4 v + 1/8 (a + b); a semi-sharp edge of
    sharpness 1/2 blends edge masks half and half (7/16, 1/16); sharpness 1 is a crease for
    the first step (its vertices blend to the full crease mask: fractional weight 1)."""
    m, _ = _lattice(4)
    step = loop.refine(m)
    a = step.matrix.toarray()
    c = 2 * 5 + 2                                    # point (2, 2): interior, valence 6
    nb = [1 * 5 + 1, 1 * 5 + 2, 2 * 5 + 1, 2 * 5 + 3, 3 * 5 + 2, 3 * 5 + 3]
    want = np.zeros(m.n)
    want[c], want[nb] = 5 / 8, 1 / 16
    np.testing.assert_allclose(a[c], want, atol=1e-15)
    e = int(np.flatnonzero((m.edges[:, 0] == 1 * 5 + 1) & (m.edges[:, 1] == 2 * 5 + 2))[0])
    want = np.zeros(m.n)
    want[[6, 12]], want[[7, 11]] = 3 / 8, 1 / 8          # the diagonal's opposite corners
    np.testing.assert_allclose(a[m.n + e], want, atol=1e-15)
    e = int(np.flatnonzero((m.edges[:, 0] == 5) & (m.edges[:, 1] == 10))[0])   # boundary
    want = np.zeros(m.n)
    want[[5, 10]] = 0.5
    np.testing.assert_allclose(a[m.n + e], want, atol=1e-15)
    want = np.zeros(m.n)                                   # boundary point (1, 0)
    want[5], want[[0, 10]] = 3 / 4, 1 / 8
    np.testing.assert_allclose(a[5], want, atol=1e-15)

    half, _ = _lattice(4, edge_sharp={(6, 12): 0.5})
    e = int(np.flatnonzero((half.edges[:, 0] == 6) & (half.edges[:, 1] == 12))[0])
    row = loop.refine(half).matrix.toarray()[half.n + e]
    want = np.zeros(m.n)
    want[[6, 12]], want[[7, 11]] = 7 / 16, 1 / 16
    np.testing.assert_allclose(row, want, atol=1e-15)

    one, _ = _lattice(4, edge_sharp={(6, 12): 1.0, (12, 18): 1.0})
    s1 = loop.refine(one)
    want = np.zeros(m.n)
    want[12], want[[6, 18]] = 3 / 4, 1 / 8
    np.testing.assert_allclose(s1.matrix.toarray()[12], want, atol=1e-15)
    # one step later the edges are smooth: vertex 12 takes the smooth mask of valence 6
    row = loop.refine(s1.child).matrix.toarray()[12]
    assert row[12] == pytest.approx(5 / 8, abs=1e-15)
    nz = np.flatnonzero(row)
    assert nz.size == 7 and np.all(row[nz[nz != 12]] == 1 / 16)


def test_closed_polyhedra_limit_points_are_the_analytic_masks():
    """Tetrahedron (valence 3): limit 2/5 v + 1/5 sum(e), so (1, 1, 1) -> (1/5, 1/5, 1/5);
    octahedron (valence 4): (1 - 4 chi) v = 24/55 v with chi = 31/220; and after k steps the
    original vertices keep those limits (the limit of a refined vertex is the same point)."""
    for faces, p, want in ((TET_F, TET_P, TET_P / 5), (OCTA_F, OCTA_P, OCTA_P * 24 / 55)):
        m = mesh_of(faces, len(p))
        np.testing.assert_allclose(loop.limit_rows(m) @ p, want, atol=1e-15)
        mk, s, _, _ = loop.uniform(m, 3)
        np.testing.assert_allclose((loop.limit_rows(mk) @ (s @ p))[:len(p)], want,
                                   atol=1e-14)


def test_a_planar_lattice_stays_planar_and_its_limit_is_the_box_spline():
    """Loop's regular patches are the three-direction quartic box spline, which reproduces
    quadratics: data z = i^2 on the lattice give the limit surface z = x^2 + 1/3 at every
    interior point (at a lattice vertex 1/2 v + 1/12 sum(e), sum of the six d_i^2 = 4,
    so 4/12), here checked at every vertex of two steps in [3, 5]^2 (control points within
    the box spline's reach of 2 are regular interior points), and
    a planar lattice's every limit point stays in its plane."""
    n = 8
    m, p = _lattice(n, height=lambda i, j: i * i)
    mk, s, _, _ = loop.uniform(m, 2)
    x = loop.limit_rows(mk) @ (s @ p)
    inner = np.all((x[:, :2] > 3 - 1e-9) & (x[:, :2] < n - 3 + 1e-9), axis=1)
    assert inner.sum() == 9 * 9                            # spacing 1/4 over [3, 5]^2
    np.testing.assert_allclose(x[inner, 2], x[inner, 0] ** 2 + 1 / 3, atol=1e-12)
    m, p = _lattice(n, height=lambda i, j: 0.3 * i - 0.7 * j + 2)
    for k in (0, 1, 3):
        mk, s, _, _ = loop.uniform(m, k)
        x = loop.limit_rows(mk) @ (s @ p)
        np.testing.assert_allclose(x[:, 2], 0.3 * x[:, 0] - 0.7 * x[:, 1] + 2, atol=1e-12)


def _bspline(ctrl, t):
    """Uniform cubic B-spline of control points ``ctrl`` (m, 3) at ``t`` in [1, m - 2]."""
    i = np.minimum(np.floor(t).astype(int), len(ctrl) - 3)
    s = t - i
    b = np.stack([(1 - s) ** 3, 3 * s ** 3 - 6 * s ** 2 + 4, -3 * s ** 3 + 3 * s ** 2 + 3 * s + 1,
                  s ** 3], 1) / 6
    return sum(b[:, k, None] * ctrl[i - 1 + k] for k in range(4))


def test_the_boundary_is_the_cubic_bspline_of_its_points():
    """Boundary (and infinitely sharp crease) rules give the uniform cubic B-spline of the
    boundary polygon, whatever the interior: the limit (a + 4 v + b) / 6 at each boundary
    point and, after three steps, the B-spline at every dyadic parameter in between."""
    rng = np.random.default_rng(3)
    n = 6
    m, p = _lattice(n, height=lambda i, j: np.sin(i + 2 * j))
    p[:, 2] += rng.normal(size=len(p))
    bottom = np.arange(n + 1) * (n + 1)                      # points (i, 0)
    lim = loop.limit_rows(m) @ p
    np.testing.assert_allclose(lim[bottom[1:-1]],
                               (p[bottom[:-2]] + 4 * p[bottom[1:-1]] + p[bottom[2:]]) / 6,
                               atol=1e-14)
    mk, s, _, _ = loop.uniform(m, 3)
    x = loop.limit_rows(mk) @ (s @ p)
    on = np.flatnonzero((np.abs(x[:, 1]) < 1e-12) & (x[:, 0] >= 1) & (x[:, 0] <= n - 1))
    assert on.size == 8 * (n - 2) + 1
    # the curve's parameter at a refined boundary vertex: its position along the lattice
    t = (s @ p)[on, 0]
    np.testing.assert_allclose(x[on], _bspline(p[bottom], t), atol=1e-12)


@pytest.mark.parametrize("faces,p", [(OCTA_F, OCTA_P), (TET_F, TET_P)],
                         ids=["octahedron", "tetrahedron"])
def test_the_stated_distance_bound_holds_against_deeper_refinement(faces, p):
    """:func:`loop.flatness` (twice the largest edge-midpoint gap) bounds the distance
    between the level-k triangles (corners on the limit) and the limit points of three
    further levels inside them, at the same barycentrics, and is not slack: the measured
    distance is 0.45 to 1 of it at levels 0 to 3 (docs/geometry.md quotes the figures)."""
    m = mesh_of(faces, len(p))
    prev = np.inf
    for k in range(4):
        surf = loop.surface(m, p, levels=k)
        mk, sk, _, _ = loop.uniform(m, k)
        xk = loop.limit_rows(mk) @ (sk @ p)
        np.testing.assert_allclose(surf.stencil @ p, xk, atol=1e-14)
        mm, sm, _, _ = loop.uniform(mk, 3)
        xm = loop.limit_rows(mm) @ (sm @ (sk @ p))
        b = np.broadcast_to(np.eye(3), (mk.n_faces, 3, 3)).copy()
        for _ in range(3):
            b = loop.child_bary(b)
        t = np.repeat(np.arange(mk.n_faces), 64)
        flat = np.einsum("tcj,tjd->tcd", b, xk[mk.verts.reshape(-1, 3)[t]])
        gap = np.linalg.norm(flat - xm[mm.verts.reshape(-1, 3)], axis=2).max()
        assert 0.45 * surf.bound <= gap <= surf.bound, (k, gap, surf.bound)
        assert surf.bound < prev
        prev = surf.bound


def test_the_level_meets_the_tolerance_within_the_budget():
    """The automatic level is the first whose bound is within TOLERANCE of the extent (the
    octahedron: 5 steps, 8192 triangles); a smaller budget stops earlier; holes' triangles
    are not part of the surface; a mesh past the budget at once stays at level 0 with its
    points on the limit, its bound measured on a sample (here one triangle, whose gap is
    the largest: all are alike)."""
    m = mesh_of(OCTA_F, 6)
    extent = np.linalg.norm(np.ptp(OCTA_P, axis=0))
    surf = loop.surface(m, OCTA_P)
    assert surf.levels == 5 and surf.tris.shape == (8 * 4 ** 5, 3)
    assert surf.bound <= loop.TOLERANCE * extent < loop.surface(m, OCTA_P, levels=4).bound
    small = loop.surface(m, OCTA_P, budget=200)
    assert small.levels == 2 and np.isfinite(small.bound)
    holes = np.zeros(8, bool)
    holes[3] = True
    h = loop.surface(m, OCTA_P, holes, budget=200)
    assert h.tris.shape[0] == 7 * 16 and not np.any(h.face == 3)
    dense = loop.surface(m, OCTA_P, budget=1)
    assert dense.levels == 0 and dense.sampled == 1
    assert dense.bound == pytest.approx(loop.surface(m, OCTA_P, levels=0).bound, rel=1e-12)
    np.testing.assert_allclose(dense.stencil @ OCTA_P, OCTA_P * 24 / 55, atol=1e-15)


def test_the_sampled_bound_refines_only_two_rings_and_agrees_with_the_whole():
    """Past the budget the bound is measured on every s-th triangle's two-ring, cropped:
    with every triangle sampled it equals the whole mesh's to the last bit (boundaries and
    a crease included, so the crop reads no point it lacks), and a sparse sample stays at or
    under it."""
    m, p = _lattice(24, height=lambda i, j: 3 * np.sin(0.3 * i) * np.cos(0.2 * j),
                    edge_sharp={(k * 25 + 12, (k + 1) * 25 + 12): 10.0 for k in range(24)})
    live = np.ones(m.n_faces, bool)
    step = loop.refine(m)
    whole = loop.flatness(m, step, loop.limit_rows(step.child) @ (step.matrix @ p), live)
    got, n = loop.sampled_flatness(m, p, live, 10 ** 9)
    assert n == m.n_faces and got == whole
    got, n = loop.sampled_flatness(m, p, live, 20_000)
    assert n < m.n_faces / 5 and 0 < got <= whole


def _loop_stage(path, faces, p, scheme="loop", st=None):
    from pxr import Gf, Sdf, Usd, UsdGeom, UsdLux

    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageUpAxis(stage, "Z")
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    stage.SetDefaultPrim(UsdGeom.Xform.Define(stage, "/World").GetPrim())
    m = UsdGeom.Mesh.Define(stage, "/World/shape")
    m.CreateSubdivisionSchemeAttr(scheme)
    m.CreatePointsAttr([Gf.Vec3f(*map(float, q)) for q in p])
    m.CreateFaceVertexCountsAttr([len(f) for f in faces])
    m.CreateFaceVertexIndicesAttr([int(k) for f in faces for k in f])
    api = UsdGeom.PrimvarsAPI(m)
    api.CreatePrimvar("height", Sdf.ValueTypeNames.FloatArray, UsdGeom.Tokens.vertex).Set(
        [float(q[2]) for q in p])
    if st is not None:
        api.CreatePrimvar("st", Sdf.ValueTypeNames.TexCoord2fArray,
                          UsdGeom.Tokens.faceVarying).Set([Gf.Vec2f(*map(float, s)) for s in st])
    diffuse_material(stage, m.GetPrim(), [0.6] * 3, "/World/m")
    UsdLux.DomeLight.Define(stage, "/World/Sky").CreateIntensityAttr(1.0)
    stage.GetRootLayer().Save()
    return str(path)


@pytest.mark.slow
def test_a_loop_stage_bakes_on_its_limit_surface(tmp_path):
    """`usdrad bake` of a Loop octahedron under a uniform dome: convex, so B = rho pi L on
    every element; the written mesh says subdivisionScheme none, every written point is a
    limit point of five uniform steps (to float32), the vertex primvar z is the limit of its
    data (Loop reproduces linear data, so it equals the written points' z) and the welded
    face-varying st = (x, y) of the points refines as the points do (st = written x, y)."""
    from pxr import UsdGeom
    from scipy.spatial import cKDTree

    from usdrad.bakelayer import read_bake

    st = [OCTA_P[k, :2] for f in OCTA_F for k in f]
    src = _loop_stage(tmp_path / "octa.usda", OCTA_F, OCTA_P, st=st)
    out = tmp_path / "octa.radiosity.usda"
    r = subprocess.run([sys.executable, "-m", "usdrad.cli", "bake", src, "-o", str(out),
                        "--samples", "4", "--basis", "constant"], capture_output=True,
                       text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert "warning" not in r.stderr, r.stderr
    c = composed(out, src)
    mesh = UsdGeom.Mesh(c.GetPrimAtPath("/World/shape"))
    assert mesh.GetSubdivisionSchemeAttr().Get() == "none"
    written = np.asarray(mesh.GetPointsAttr().Get(), np.float64)
    mk, s, _, _ = loop.uniform(mesh_of(OCTA_F, 6), 5)
    ref = loop.limit_rows(mk) @ (s @ OCTA_P)
    d, _ = cKDTree(ref).query(written)
    assert len(written) == mk.n and d.max() < 1e-6
    assert len(mesh.GetFaceVertexCountsAttr().Get()) == 8 * 4 ** 5
    api = UsdGeom.PrimvarsAPI(mesh)
    np.testing.assert_allclose(api.GetPrimvar("height").ComputeFlattened(), written[:, 2],
                               atol=1e-6)
    idx = np.asarray(mesh.GetFaceVertexIndicesAttr().Get())
    np.testing.assert_allclose(np.asarray(api.GetPrimvar("st").ComputeFlattened()),
                               written[idx, :2], atol=1e-6)
    baked = [p for p in read_bake(str(out), src).prims if p.radiosity is not None]
    b = np.concatenate([p.radiosity[:, 0] for p in baked])
    se = np.concatenate([p.stderr[:, 0] for p in baked])
    assert np.all(np.abs(b - 0.6 * np.pi) <= 4.5 * se + 1e-5)


def test_a_loop_mesh_of_quads_warns_once_and_bakes_its_cage(tmp_path):
    """OpenSubdiv refuses Loop meshes with faces that are not triangles: one warning naming
    the file and prim, and the control cage is baked (flat patches, one per face)."""
    from usdrad.usd.read import read_stage

    faces = [[0, 1, 2, 3], [0, 3, 4]]
    p = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [-1, 0.5, 0]], float)
    src = _loop_stage(tmp_path / "q.usda", faces, p)
    scene = read_stage(src)
    warn = [w for w in scene.warnings if "/World/shape" in w]
    assert warn == [f"{src}:/World/shape: 1 faces are not triangles but loop subdivision "
                    "needs triangles; baked as its control cage (written with "
                    "subdivisionScheme none, so its shape changes)"]
    assert scene.n_patches == 2 and not scene.refined


@pytest.mark.parametrize("boundary", ["edgeAndCorner", "edgeOnly", "none"])
def test_interpolate_boundary_as_for_catmull_clark(tmp_path, boundary):
    """``edgeAndCorner``: a boundary point of one face is a sharp corner (its limit is
    itself); ``edgeOnly``: it is a crease point, (a + 4 v + b) / 6; ``none``: faces at the
    boundary are holes (the 4 x 4 lattice keeps its inner 2 x 2 squares' 8 triangles, each
    refined to 4^k)."""
    from pxr import Usd, UsdGeom

    from usdrad.usd.read import read_stage

    n = 4
    m, p = _lattice(n, height=lambda i, j: np.cos(i) * np.sin(j))
    faces = m.verts.reshape(-1, 3).tolist()
    src = _loop_stage(tmp_path / "lat.usda", faces, p)
    stage = Usd.Stage.Open(src)
    UsdGeom.Mesh(stage.GetPrimAtPath("/World/shape")).CreateInterpolateBoundaryAttr(boundary)
    stage.Save()
    scene = read_stage(src)
    ref = scene.refined[0]
    lim = np.asarray(ref.stencil @ p)       # refined vertices keep the control points' ids
    corner = n * (n + 1)                    # point (n, 0): one face
    a, b = (n - 1) * (n + 1), n * (n + 1) + 1
    if boundary == "edgeAndCorner":
        np.testing.assert_allclose(lim[corner], p[corner], atol=1e-15)
    elif boundary == "edgeOnly":
        np.testing.assert_allclose(lim[corner], (p[a] + 4 * p[corner] + p[b]) / 6, atol=1e-15)
    else:
        inner = [2 * (a_ * n + b_) + t for a_ in (1, 2) for b_ in (1, 2) for t in (0, 1)]
        assert sorted(set(scene.face.tolist())) == inner
        assert scene.n_patches == 8 * 4 ** ref.levels


def test_a_loop_mesh_past_the_triangle_budget_warns_once(tmp_path, monkeypatch):
    """Past the triangle budget the level stops short of the tolerance, with one warning
    that states the (measured) bound; the octahedron at a budget of 200: 2 steps, 128
    triangles, bound 0.0341 (twice the largest midpoint gap, 0.01707...)."""
    from usdrad.usd.read import read_stage

    monkeypatch.setattr(loop, "TRIANGLE_BUDGET", 200)
    src = _loop_stage(tmp_path / "o.usda", OCTA_F, OCTA_P)
    scene = read_stage(src)
    warn = [w for w in scene.warnings if "/World/shape" in w]
    assert warn == [f"{src}:/World/shape: 8 control faces: refined 2 Loop steps (128 "
                    "triangles; usdrad stops at 6 steps or 200 triangles); points inside its "
                    "triangles lie up to 0.0341 from the limit surface (written corners are "
                    "on it)"]
    assert scene.n_patches == 128
    assert scene.prims[0].settings["subdivision"]["levels"] == 2
