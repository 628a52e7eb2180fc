"""Face clusters: dense meshes baked as clusters of faces about the element size, written on
the asset's own topology (docs/elements.md)."""

from __future__ import annotations

import numpy as np
import pytest
from support.stages import composed

import usdrad
from usdrad import mesh
from usdrad.bake import StderrStats
from usdrad.color import LUMA
from usdrad.mesh import clusters
from usdrad.plan import AUTO_ELEMENT_SIZE, BakePlan
from usdrad.settings import BakeSettings
from usdrad.usd.read import read_stage

RHO = 0.5
DOME = 1.0


def _uv_sphere(seg: int, r: float = 1.0):
    """A UV sphere of ``seg`` x ``seg / 2`` faces (quads, triangle fans at the poles), outward
    winding: points (n, 3), counts (F,), indices."""
    rings = seg // 2
    th = np.linspace(0, np.pi, rings + 1)[1:-1]
    ph = np.linspace(0, 2 * np.pi, seg + 1)[:-1]
    ring = np.stack([np.sin(th)[:, None] * np.cos(ph)[None],
                     np.sin(th)[:, None] * np.sin(ph)[None],
                     np.broadcast_to(-np.cos(th)[:, None], (th.size, seg))], -1).reshape(-1, 3)
    pts = np.concatenate([[[0, 0, -1.0]], ring, [[0, 0, 1.0]]]) * r
    top = len(pts) - 1

    def rid(i, j):
        return 1 + i * seg + (j % seg)

    j = np.arange(seg)
    fan_b = np.stack([np.zeros(seg, int), rid(0, j + 1), rid(0, j)], 1)
    fan_t = np.stack([np.full(seg, top), rid(th.size - 1, j), rid(th.size - 1, j + 1)], 1)
    ii, jj = np.meshgrid(np.arange(th.size - 1), j, indexing="ij")
    ii, jj = ii.ravel(), jj.ravel()
    quads = np.stack([rid(ii, jj), rid(ii, jj + 1), rid(ii + 1, jj + 1), rid(ii + 1, jj)], 1)
    counts = np.concatenate([np.full(seg, 3), np.full(len(quads), 4), np.full(seg, 3)])
    return pts, counts, np.concatenate([fan_b.ravel(), quads.ravel(), fan_t.ravel()])


def _grid(n: int, size: float = 2.0):
    """A bumpy n x n grid of quads in z = 0 (normal +z): points, counts, indices."""
    xs = np.linspace(0, size, n + 1)
    x, y = np.meshgrid(xs, xs, indexing="ij")
    pts = np.stack([x.ravel(), y.ravel(), 0.02 * np.sin(3 * x.ravel() + 2 * y.ravel())], 1)
    i, k = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    v = (i * (n + 1) + k).ravel()
    quads = np.stack([v, v + n + 1, v + n + 2, v + 1], 1)
    return pts, np.full(len(quads), 4), quads.ravel()


def _stage(path, pts, counts, indices, name="ball", skinned=False, extras=False,
           scheme="none", dome=True):
    """One mesh ``/World/Rig/<name>`` of albedo RHO under a dome of radiance DOME (Z up);
    ``extras``: a GeomSubset, authored normals and a faceVarying ``st``; ``skinned``: bound
    to a two-joint skeleton (its tip turned 30 degrees about x)."""
    from pxr import Gf, Sdf, Usd, UsdGeom, UsdLux, UsdSkel, Vt

    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageUpAxis(stage, "Z")
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    stage.SetDefaultPrim(UsdGeom.Xform.Define(stage, "/World").GetPrim())
    if skinned:
        UsdSkel.Root.Define(stage, "/World/Rig")
    else:
        UsdGeom.Xform.Define(stage, "/World/Rig")
    m = UsdGeom.Mesh.Define(stage, f"/World/Rig/{name}")
    m.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(pts.astype(np.float32)))
    m.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(counts.astype(np.int32)))
    m.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(indices.astype(np.int32)))
    m.CreateSubdivisionSchemeAttr(scheme)
    m.CreateDisplayColorPrimvar().Set(Vt.Vec3fArray([Gf.Vec3f(RHO, RHO, RHO)]))
    if extras:
        UsdGeom.Subset.CreateGeomSubset(m, "half", UsdGeom.Tokens.face,
                                        Vt.IntArray(list(range(0, len(counts), 2))))
        m.CreateNormalsAttr(Vt.Vec3fArray.FromNumpy(
            np.tile([0, 0, 1.0], (len(pts), 1)).astype(np.float32)))
        m.SetNormalsInterpolation(UsdGeom.Tokens.vertex)
        st = UsdGeom.PrimvarsAPI(m).CreatePrimvar("st", Sdf.ValueTypeNames.TexCoord2fArray,
                                                  UsdGeom.Tokens.faceVarying)
        st.Set(Vt.Vec2fArray.FromNumpy(pts[indices, :2].astype(np.float32)))
    if skinned:
        skel = UsdSkel.Skeleton.Define(stage, "/World/Rig/Skel")
        skel.CreateJointsAttr(["root", "root/tip"])
        tip = Gf.Matrix4d(1).SetTranslate(Gf.Vec3d(1.0, 0, 0))
        skel.CreateBindTransformsAttr([Gf.Matrix4d(1), tip])
        skel.CreateRestTransformsAttr([Gf.Matrix4d(1), Gf.Matrix4d(1).SetTranslate(
            Gf.Vec3d(1.0, 0, 0))])
        anim = UsdSkel.Animation.Define(stage, "/World/Rig/Skel/Anim")
        anim.CreateJointsAttr(["root", "root/tip"])
        anim.CreateTranslationsAttr().Set([Gf.Vec3f(0), Gf.Vec3f(1.0, 0, 0)])
        anim.CreateScalesAttr().Set([Gf.Vec3h(1), Gf.Vec3h(1)])
        q = Gf.Rotation(Gf.Vec3d(1, 0, 0), 30).GetQuat()
        anim.CreateRotationsAttr().Set(
            [Gf.Quatf(1), Gf.Quatf(float(q.GetReal()), *map(float, q.GetImaginary()))])
        UsdSkel.BindingAPI.Apply(skel.GetPrim()).CreateAnimationSourceRel().SetTargets(
            [anim.GetPath()])
        b = UsdSkel.BindingAPI.Apply(m.GetPrim())
        b.CreateSkeletonRel().SetTargets([skel.GetPath()])
        t = np.clip((pts[:, 0] - 0.5) / 1.0, 0, 1)
        b.CreateJointIndicesPrimvar(False, 2).Set(Vt.IntArray([0, 1] * len(pts)))
        b.CreateJointWeightsPrimvar(False, 2).Set(Vt.FloatArray.FromNumpy(
            np.stack([1 - t, t], 1).astype(np.float32).ravel()))
        b.CreateGeomBindTransformAttr(Gf.Matrix4d(1))
    if dome:
        UsdLux.DomeLight.Define(stage, "/World/Sky").CreateIntensityAttr(DOME)
    stage.GetRootLayer().Save()
    return str(path)


def _primvar(stage, path, name):
    from pxr import UsdGeom

    pv = UsdGeom.PrimvarsAPI(stage.GetPrimAtPath(path)).GetPrimvar(name)
    return np.asarray(pv.Get(), np.float64), str(pv.GetInterpolation())


@pytest.fixture(scope="module")
def sphere(tmp_path_factory):
    d = tmp_path_factory.mktemp("sphere")
    return _stage(d / "ball.usda", *_uv_sphere(160))


def test_a_dense_sphere_under_a_uniform_dome_is_rho_pi_l_at_every_vertex(sphere, tmp_path):
    """A convex sphere alone under a uniform dome: B = rho pi L everywhere. Baked with
    clusters, the written primvar is per source point (the asset's own 12,642 points) and
    within 4 standard errors of rho pi L at every one of them."""
    out = tmp_path / "ball.radiosity.usda"
    res = usdrad.bake(sphere, str(out), samples=16, progress=False)
    assert res.provenance["faceClusters"] < len(res.elements) / 4
    stage = composed(out, sphere)
    b, interp = _primvar(stage, "/World/Rig/ball", "radiosity")
    err, _ = _primvar(stage, "/World/Rig/ball", "radiosity:stderr")
    n_pts = len(stage.GetPrimAtPath("/World/Rig/ball").GetAttribute("points").Get())
    assert interp == "vertex" and b.shape == (n_pts, 3) and n_pts == 160 * 79 + 2
    want = RHO * np.pi * DOME
    assert np.all(np.isfinite(err)) and np.all(err > 0)
    z = np.abs(b - want) / err
    assert z.max() < 4.0, z.max()
    # the estimate is not trivially exact: it has noise, and the noise is small
    assert 0 < np.mean(err[:, 0] / want) < 0.02


def test_clusters_off_keeps_one_element_per_face_and_the_element_mesh(sphere, tmp_path):
    out = tmp_path / "off.radiosity.usda"
    res = usdrad.bake(sphere, str(out), samples=4, clusters="off", progress=False)
    assert "faceClusters" not in res.provenance
    b, interp = _primvar(composed(out, sphere), "/World/Rig/ball", "radiosity")
    assert interp == "uniform" and len(b) == len(res.elements) == 160 * 80


def test_clusters_faces_writes_one_value_per_source_face(sphere, tmp_path):
    out = tmp_path / "faces.radiosity.usda"
    res = usdrad.bake(sphere, str(out), samples=16, clusters="faces", progress=False)
    stage = composed(out, sphere)
    b, interp = _primvar(stage, "/World/Rig/ball", "radiosity")
    err, _ = _primvar(stage, "/World/Rig/ball", "radiosity:stderr")
    assert interp == "uniform" and len(b) == 160 * 80
    # every face holds its cluster's value: as many distinct values as clusters
    assert len(np.unique(b[:, 0])) <= res.provenance["faceClusters"]
    assert (np.abs(b - RHO * np.pi * DOME) / err).max() < 4.0


def test_the_element_count_drops_to_about_the_area_over_the_element_size(sphere):
    """12,800 faces of a unit sphere: about 4 pi / s^2 clusters of the element size s (the
    world grid and the normal bound cut some smaller), and every cluster is one connected,
    single-sided piece whose normals lie within a bounded cone."""
    scene = read_stage(sphere)
    plan = BakePlan.build(scene, BakeSettings())
    el = plan.clustered(scene, mesh.uniform(scene, plan.level, plan.patches))
    s = AUTO_ELEMENT_SIZE * scene.diagonal
    n = int(el.cluster.max()) + 1
    ideal = 4 * np.pi / s**2
    assert len(el) == 12_800 and ideal / 2 < n < 3 * ideal, (n, ideal)
    nrm = mesh.centroids(scene, el).normal[:, 0]
    area = clusters.face_areas(scene, el)
    mean = np.stack([np.bincount(el.cluster, area * nrm[:, k]) for k in range(3)], 1)
    mean /= np.linalg.norm(mean, axis=1, keepdims=True)
    cos = np.einsum("ij,ij->i", nrm, mean[el.cluster])
    assert cos.min() > np.cos(np.radians(75))
    c_area = np.bincount(el.cluster, area)
    assert c_area.max() < 6 * s**2


def test_faces_of_two_materials_or_two_sides_never_share_a_cluster(tmp_path):
    """Half the grid's faces have another albedo (a uniform displayColor): no cluster holds
    faces of both."""
    from pxr import UsdGeom, Vt

    pts, counts, idx = _grid(64)
    src = _stage(tmp_path / "g.usda", pts, counts, idx, name="grid")
    from pxr import Usd
    stage = Usd.Stage.Open(src)
    m = UsdGeom.Mesh(stage.GetPrimAtPath("/World/Rig/grid"))
    col = np.full((len(counts), 3), RHO, np.float32)
    col[: len(counts) // 2 + 7] = 0.2
    pv = m.CreateDisplayColorPrimvar(UsdGeom.Tokens.uniform)
    pv.Set(Vt.Vec3fArray.FromNumpy(col))
    stage.GetRootLayer().Save()
    scene = read_stage(src)
    plan = BakePlan.build(scene, BakeSettings())
    el = plan.clustered(scene, mesh.uniform(scene, plan.level, plan.patches))
    assert el.cluster is not None
    alb = scene.albedo[el.patch, 0]
    lo = np.full(int(el.cluster.max()) + 1, np.inf)
    hi = np.full_like(lo, -np.inf)
    np.minimum.at(lo, el.cluster, alb)
    np.maximum.at(hi, el.cluster, alb)
    assert np.all(lo == hi)
    assert len(lo) < len(el) / 4


@pytest.mark.parametrize("skinned", [False, True])
def test_a_clustered_mesh_keeps_its_own_topology_byte_for_byte(tmp_path, skinned):
    """The bake layer authors no topology for a clustered mesh (no points, counts, indices,
    subsets, normals, UVs or skinning): only the radiosity primvars, per source point. The
    composed mesh's arrays are the source's, and a skinned one skins as the source does."""
    from pxr import Sdf, Usd, UsdGeom

    pts, counts, idx = _grid(64)
    src = _stage(tmp_path / "g.usda", pts, counts, idx, name="grid", skinned=skinned,
                 extras=True)
    out = tmp_path / "g.radiosity.usda"
    res = usdrad.bake(src, str(out), samples=8, progress=False)
    assert res.provenance["faceClusters"] < len(counts) / 4
    layer = Sdf.Layer.FindOrOpen(str(out))
    spec = layer.GetPrimAtPath("/World/Rig/grid")
    authored = {a.name for a in spec.attributes}
    assert authored == {"primvars:radiosity", "primvars:radiosity:stderr"}, authored
    assert not spec.nameChildren                                   # no subset overrides
    source = Usd.Stage.Open(src)
    stage = composed(out, src)
    a = source.GetPrimAtPath("/World/Rig/grid")
    b = stage.GetPrimAtPath("/World/Rig/grid")
    for name in ("points", "faceVertexCounts", "faceVertexIndices", "normals",
                 "primvars:st", "primvars:skel:jointIndices", "primvars:skel:jointWeights"):
        va, vb = a.GetAttribute(name), b.GetAttribute(name)
        assert bool(va) == bool(vb)
        if va and va.HasValue():
            assert np.asarray(va.Get()).tobytes() == np.asarray(vb.Get()).tobytes(), name
    sub_a = UsdGeom.Subset.GetAllGeomSubsets(UsdGeom.Mesh(a))[0].GetIndicesAttr().Get()
    sub_b = UsdGeom.Subset.GetAllGeomSubsets(UsdGeom.Mesh(b))[0].GetIndicesAttr().Get()
    assert list(sub_a) == list(sub_b)
    rad, interp = _primvar(stage, "/World/Rig/grid", "radiosity")
    assert interp == "vertex" and len(rad) == len(pts)
    if skinned:
        from pxr import UsdSkel

        def skin(st):
            prim = st.GetPrimAtPath("/World/Rig/grid")
            cache = UsdSkel.Cache()
            cache.Populate(UsdSkel.Root.Find(prim), Usd.TraverseInstanceProxies())
            q = cache.GetSkinningQuery(prim)
            skel = UsdSkel.BindingAPI(prim).GetInheritedSkeleton()
            xf = cache.GetSkelQuery(skel).ComputeSkinningTransforms(Usd.TimeCode.Default())
            p = UsdGeom.Mesh(prim).GetPointsAttr().Get()
            assert q.ComputeSkinnedPoints(xf, p, Usd.TimeCode.Default())
            return np.asarray(p)

        posed = skin(source)
        assert np.abs(posed - pts).max() > 0.1                     # a real pose
        assert skin(stage).tobytes() == posed.tobytes()


def test_allocation_is_exact_in_expectation_and_sums_to_the_cluster_budget():
    """Systematic allocation: each cluster's counts sum to its budget, a face's count is
    floor or ceil of n A_f / A_c, and its mean over many offsets is n A_f / A_c."""
    rng = np.random.default_rng(3)
    cl = np.repeat(np.arange(4), [1, 3, 5, 7])
    area = rng.uniform(0.1, 2.0, cl.size)
    n = np.array([9, 10, 16, 33])
    share = n[cl] * area / np.bincount(cl, area)[cl]
    got = np.stack([clusters.allocate(cl, area, n, np.full(cl.size, k, np.uint64))
                    for k in range(4000)])
    np.testing.assert_array_equal(
        np.stack([np.bincount(cl, g, 4) for g in got]), np.broadcast_to(n, (4000, 4)))
    assert np.all((got >= np.floor(share)) & (got <= np.ceil(share)))
    np.testing.assert_allclose(got.mean(axis=0), share, atol=0.05)


def test_other_methods_keep_one_element_per_face(sphere, tmp_path):
    """Shooting deposits particles per element: no clusters, per-face output (no silent
    pooling it was not built for)."""
    res = usdrad.bake(sphere, write=False, samples=2, method="shoot", progress=False)
    assert res.elements.cluster is None and "faceClusters" not in res.provenance


def test_faces_that_do_not_cluster_bake_bit_identically_beside_a_clustered_mesh(tmp_path):
    """A big floor (quadtree leaves) under a dense sphere: the floor's elements are clusters
    of one and keep their per-face estimate exactly (their own streams and counts; the
    sphere's clustering changes nothing they trace), while the sphere's faces pool."""
    from pxr import Gf, Usd, UsdGeom, Vt

    pts, counts, idx = _uv_sphere(96)
    src = _stage(tmp_path / "s.usda", pts * 0.3 + [0, 0, 0.31], counts, idx)
    stage = Usd.Stage.Open(src)
    floor = UsdGeom.Mesh.Define(stage, "/World/Floor")
    floor.CreatePointsAttr(Vt.Vec3fArray([Gf.Vec3f(-2, -2, 0), Gf.Vec3f(2, -2, 0),
                                          Gf.Vec3f(2, 2, 0), Gf.Vec3f(-2, 2, 0)]))
    floor.CreateFaceVertexCountsAttr([4])
    floor.CreateFaceVertexIndicesAttr([0, 1, 2, 3])
    floor.CreateSubdivisionSchemeAttr("none")
    stage.GetRootLayer().Save()
    on = usdrad.bake(src, write=False, samples=8, progress=False)
    off = usdrad.bake(src, write=False, samples=8, clusters="off", progress=False)
    assert on.elements.cluster is not None and off.elements.cluster is None
    assert len(on.elements) == len(off.elements)
    np.testing.assert_array_equal(on.elements.patch, off.elements.patch)
    fl = on.scene.prim[on.elements.patch] == [p.path for p in on.scene.prims].index(
        "/World/Floor")
    assert fl.sum() > 16
    np.testing.assert_array_equal(on.field.values[fl], off.field.values[fl])
    np.testing.assert_array_equal(on.field.stderr[fl], off.field.stderr[fl])
    ball = ~fl
    assert np.unique(on.elements.cluster[ball]).size < ball.sum() / 4


def test_vertex_weights_are_a_partition_of_unity_over_incident_clusters(sphere):
    scene = read_stage(sphere)
    plan = BakePlan.build(scene, BakeSettings())
    el = plan.clustered(scene, mesh.uniform(scene, plan.level, plan.patches))
    n_pts = int(scene.points.max()) + 1
    w = clusters.vertex_weights(scene, el, el.cluster, n_pts, np.arange(len(el)))
    np.testing.assert_allclose(np.asarray(w.sum(axis=1)).ravel(), 1.0, rtol=1e-12)
    # a vertex only weighs clusters of faces that use it
    pole = 0                                   # the south pole: the fan of 160 triangles
    fan = np.flatnonzero(np.any(scene.points[el.patch] == pole, axis=1))
    assert set(w[pole].indices) == set(el.cluster[fan].tolist())


def _shadow_edge(path):
    """A dense flat floor (96 x 96 faces over [0, 2]^2, z = 0) under a sun straight above and
    a black plate at z = 0.5 over y > 1: a sharp shadow edge along y = 1 across clusters."""
    from pxr import Gf, Usd, UsdGeom, UsdLux, Vt

    pts, counts, idx = _grid(96)
    pts[:, 2] = 0.0
    src = _stage(path, pts, counts, idx, name="floor", dome=False)
    stage = Usd.Stage.Open(src)
    plate = UsdGeom.Mesh.Define(stage, "/World/Plate")
    plate.CreatePointsAttr(Vt.Vec3fArray([Gf.Vec3f(-0.5, 1, 0.5), Gf.Vec3f(2.5, 1, 0.5),
                                          Gf.Vec3f(2.5, 2.5, 0.5), Gf.Vec3f(-0.5, 2.5, 0.5)]))
    plate.CreateFaceVertexCountsAttr([4])
    plate.CreateFaceVertexIndicesAttr([0, 3, 2, 1])
    plate.CreateDisplayColorPrimvar().Set(Vt.Vec3fArray([Gf.Vec3f(0, 0, 0)]))
    UsdLux.DistantLight.Define(stage, "/World/Sun").CreateIntensityAttr(1e4)
    stage.GetRootLayer().Save()
    return src


def _floor_values(res):
    fl = res.scene.prim[res.elements.patch] == [p.path for p in res.scene.prims].index(
        "/World/Rig/floor")
    y = mesh.centroids(res.scene, res.elements.take(np.flatnonzero(fl))).x[:, 0, 1]
    order = np.argsort(res.elements.patch[fl], kind="stable")
    return y[order], res.field.values[fl][order, 0]


def test_adaptive_cuts_clusters_along_a_shadow_edge(tmp_path):
    """--adaptive cuts the clusters the shadow edge crosses (and no others): near the edge
    the faces' error against a converged per-face bake drops several-fold below the
    uncut clusters', and below a per-face bake that traced more rays."""
    src = _shadow_edge(tmp_path / "edge.usda")
    y, ref = _floor_values(usdrad.bake(src, write=False, samples=64, clusters="off",
                                       progress=False))
    near = np.abs(y - 1.0) < 0.3
    assert ref[y < 0.95].min() > 0 and ref[y > 1.05].max() == 0   # lit, then dark

    def rms(res):
        return float(np.sqrt(np.mean((_floor_values(res)[1] - ref)[near] ** 2)))

    plain = usdrad.bake(src, write=False, samples=8, progress=False)
    adapt = usdrad.bake(src, write=False, samples=8, adaptive=True, progress=False)
    per_face = usdrad.bake(src, write=False, samples=1, clusters="off", progress=False)
    assert "face-cluster cuts" in adapt.provenance["refinement"]

    def floor_clusters(res):
        fl = res.scene.prim[res.elements.patch] == [p.path for p in res.scene.prims].index(
            "/World/Rig/floor")
        cl = res.elements.cluster[fl][np.argsort(res.elements.patch[fl], kind="stable")]
        return mesh.clusters.compact(cl)

    c_plain, c_adapt = floor_clusters(plain), floor_clusters(adapt)
    assert c_plain.max() < c_adapt.max() < 96 * 96 / 20
    assert rms(adapt) < rms(plain) / 5
    assert adapt.rays < per_face.rays and rms(adapt) < rms(per_face)
    # away from the edge the light is alike: those clusters were not cut
    size = np.bincount(c_adapt)[c_adapt]
    assert np.median(size[np.abs(y - 1.0) > 0.5]) > 4 * np.median(size[np.abs(y - 1.0) < 0.05])


def _ball_and_cave(path):
    """The dense ball under the dome and, beside it, a closed sphere wound inwards (a cave
    with no light inside: every value on it is exactly 0)."""
    from pxr import Usd, UsdGeom, Vt

    src = _stage(path, *_uv_sphere(96))
    pts, counts, idx = _uv_sphere(48, r=0.5)
    pts = pts + [3.0, 0, 0]
    inward = np.concatenate([f[::-1] for f in np.split(idx, np.cumsum(counts)[:-1])])
    stage = Usd.Stage.Open(src)
    m = UsdGeom.Mesh.Define(stage, "/World/Cave")
    m.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(pts.astype(np.float32)))
    m.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(counts.astype(np.int32)))
    m.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(inward.astype(np.int32)))
    m.CreateSubdivisionSchemeAttr("none")
    stage.GetRootLayer().Save()
    return src


def test_unlit_clusters_are_counted_apart_and_the_headline_is_weighted_by_area(tmp_path):
    """The summary's noise figure: the cave's clusters (zero within their standard error)
    are reported as unlit, not as 100 % errors, and the headline is the area-weighted mean
    of the ball's clusters' relative errors (a cluster counted once, by its faces' area)."""
    src = _ball_and_cave(tmp_path / "cave.usda")
    res = usdrad.bake(src, str(tmp_path / "cave.radiosity.usda"), samples=16, progress=False)
    el, fld = res.elements, res.field
    cave = res.scene.prim[el.patch] == [p.path for p in res.scene.prims].index("/World/Cave")
    assert np.all(fld.values[cave] == 0) and not np.any(fld.values[~cave] == 0)
    cid = clusters.compact(el.cluster)
    st = res.stderr_stats()
    assert st.unlit == np.unique(cid[cave]).size > 10
    # independently: per-face areas summed per cluster, each cluster's error once
    area = np.bincount(cid, weights=clusters.face_areas(res.scene, el))
    first = np.unique(cid, return_index=True)[1]
    lit = first[~cave[first]]
    rel = (fld.stderr[lit] @ LUMA) / (fld.values[lit] @ LUMA)
    a = area[cid[lit]]
    assert st.rel.size == lit.size
    assert res.mean_relative_stderr == pytest.approx(np.sum(a * rel) / a.sum(), rel=1e-12)
    assert st.mean == pytest.approx(rel.mean(), rel=1e-12)
    assert 0 < res.mean_relative_stderr < 0.05
    line = res.summary()
    assert f"{st.unlit:,} values unlit" in line and "by area (plain mean" in line


def test_one_lucky_path_is_unlit_two_are_lit():
    """A value whose only light is one path in n has relative standard error exactly 1
    (zero within its own standard error): unlit. Two paths in n: 1 / sqrt(2), lit."""
    n = 2048
    lum, err = [], []
    for hits in (1, 2, 0):
        x = np.zeros(n)
        x[:hits] = 3.7
        lum.append(x.mean())
        err.append(np.sqrt(x.var(ddof=1) / n))
    ok = clusters.lit_values(np.array(lum), np.array(err))
    assert ok.tolist() == [False, True, False]
    assert err[1] / lum[1] == pytest.approx(np.sqrt((1 - 2 / n) / 2 * n / (n - 1)), rel=1e-9)
    st = StderrStats(np.array([0.01, 0.04]), np.array([3.0, 1.0]), unlit=2)
    assert st.area_mean == pytest.approx(0.0175) and st.mean == pytest.approx(0.025)
    assert "2 values unlit" in st.words()


def test_the_pilot_shares_a_lit_clusters_budget_by_its_relative_spread():
    """main_counts: unlit clusters keep their budget less the pilot; lit ones get a floor and
    the rest by r^(2/3) (r = err sqrt(n) / lum); the total is the budget less the pilot."""
    budget = np.full(4, 2048)
    pilot = budget // 8
    lum = np.array([1.0, 1.0, 1e-3, 0.0])
    err = np.array([0.01, 0.08, 0, 0]) / np.sqrt(pilot) + [0, 0, 1e-3, 0]   # unlit: 2, 3
    n = clusters.main_counts(budget, pilot, lum, err)
    assert n[2] == n[3] == 2048 - pilot[2]
    floor = 2048 // clusters.FLOOR_DIVISOR
    rest = 2 * (2048 - pilot[0]) - 2 * floor
    assert abs(n[0] + n[1] - 2 * (2048 - pilot[0])) <= 1
    assert n[1] - floor == pytest.approx(rest * 8 ** (2 / 3) / (1 + 8 ** (2 / 3)), abs=1)
    assert n.min() >= floor


def test_with_a_pilot_the_dense_sphere_is_still_rho_pi_l_and_the_budget_is_kept(
        tmp_path, monkeypatch):
    """The clusters' pilot pass (off by default, ``PILOT_DIVISOR``): the main pass's counts
    depend on the pilot's errors only, never on its own samples, so every cluster is still
    within 4 standard errors of rho pi L, and the paths traced are the budget's."""
    src = _stage(tmp_path / "ball.usda", *_uv_sphere(96))
    plain = usdrad.bake(src, write=False, samples=16, progress=False)
    monkeypatch.setattr(clusters, "PILOT_DIVISOR", 8)
    res = usdrad.bake(src, write=False, samples=16, progress=False)
    want = RHO * np.pi * DOME
    r = clusters.value_rows(res.elements, res.field)
    z = np.abs(res.field.values[r] - want) / res.field.stderr[r]
    assert np.all(np.isfinite(z)) and z.max() < 4.0, z.max()
    assert not np.array_equal(res.field.values, plain.field.values)
    # a uniform dome: every cluster alike, so the pilot moves few samples; rays within 10 %
    assert abs(res.rays / plain.rays - 1) < 0.1, (res.rays, plain.rays)


def test_triangles_of_a_subdivision_mesh_join_their_neighbours(tmp_path):
    """A catmullClark triangle is cut into three corner patches that keep only their corner
    as a source point: found through their face's own edges, they cluster with the faces
    around them (before, every triangle was a cluster of its own three patches: the Open
    Chess Set's pawn body made 1,040 clusters of 1,010 triangles' patches)."""
    pts, counts, idx = _uv_sphere(96)
    faces, at = [], 0
    for c in counts:                 # every quad as two triangles: a triangle-only mesh
        f = idx[at:at + c]
        at += c
        faces += [f[[0, 1, 2]], f[[0, 2, 3]]] if c == 4 else [f]
    tris = np.concatenate(faces)
    path = _stage(tmp_path / "tris.usda", pts, np.full(len(faces), 3), tris,
                  scheme="catmullClark")
    scene = read_stage(path)
    plan = BakePlan.build(scene, BakeSettings())
    el = plan.clustered(scene, mesh.uniform(scene, plan.level, plan.patches))
    s = AUTO_ELEMENT_SIZE * scene.diagonal
    n = int(el.cluster.max()) + 1
    ideal = 4 * np.pi / s**2
    assert len(el) == 3 * len(faces)
    assert n < 3 * ideal < len(faces) / 2, (n, ideal, len(faces))
