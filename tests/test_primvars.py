"""Primvars on the refined mesh: elementSize channels, skinned meshes that skin as before,
the pose at --time, and the limit of vertex data on subdivision surfaces."""

from __future__ import annotations

import numpy as np
import pytest
from support.stages import composed

import usdrad
from usdrad.surface.evaluate import evaluate_splines
from usdrad.surface.halfedge import Mesh
from usdrad.surface.tree import build
from usdrad.usd.read import read_stage
from usdrad.writer.resample import fvar_matrix, weld_fvar

A = np.array([[0.3, -1.2, 2.0, 0.5], [1.1, 0.4, -0.7, 2.2], [-0.5, 0.9, 0.1, -1.3]])
B = np.array([0.25, -2.0, 1.5, 0.75])


def _stage(path, scheme="none", skinned=False, element_size=4, bad_size=False):
    """A bumpy 3 x 3 grid of quads (Z up) under a dome; ``primvars:lin`` holds, per point,
    ``element_size`` values linear in the point's position (p @ A + B); with ``skinned`` the
    grid is bound to a two-joint skeleton whose tip turns 40 degrees about x at time 10."""
    from pxr import Gf, Sdf, Usd, UsdGeom, UsdLux, UsdSkel, Vt

    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageUpAxis(stage, "Z")
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    stage.SetDefaultPrim(UsdGeom.Xform.Define(stage, "/World").GetPrim())
    root = UsdSkel.Root.Define(stage, "/World/Rig") if skinned else \
        UsdGeom.Xform.Define(stage, "/World/Rig")
    xs = np.arange(4, dtype=float)
    x, y = np.meshgrid(xs, xs, indexing="ij")
    pts = np.stack([x.ravel(), y.ravel(), 0.3 * np.sin(x.ravel() + 2 * y.ravel())], 1)
    faces = [[i * 4 + j, (i + 1) * 4 + j, (i + 1) * 4 + j + 1, i * 4 + j + 1]
             for i in range(3) for j in range(3)]
    m = UsdGeom.Mesh.Define(stage, "/World/Rig/grid")
    m.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(pts.astype(np.float32)))
    m.CreateFaceVertexCountsAttr([4] * 9)
    m.CreateFaceVertexIndicesAttr([k for f in faces for k in f])
    m.CreateSubdivisionSchemeAttr(scheme)
    m.CreateDoubleSidedAttr(False)
    lin = pts @ A + B
    if bad_size:
        lin = np.concatenate([lin.ravel(), [1.0]])
    pv = UsdGeom.PrimvarsAPI(m).CreatePrimvar("lin", Sdf.ValueTypeNames.FloatArray,
                                              UsdGeom.Tokens.vertex, element_size)
    pv.Set(Vt.FloatArray.FromNumpy(np.ascontiguousarray(lin, np.float32).ravel()))
    if skinned:
        skel = UsdSkel.Skeleton.Define(stage, "/World/Rig/Skel")
        skel.CreateJointsAttr(["root", "root/tip"])
        rest = [Gf.Matrix4d(1), Gf.Matrix4d(1).SetTranslate(Gf.Vec3d(1.5, 0, 0))]
        skel.CreateBindTransformsAttr([Gf.Matrix4d(1), Gf.Matrix4d(1).SetTranslate(
            Gf.Vec3d(1.5, 0, 0))])
        skel.CreateRestTransformsAttr(rest)
        anim = UsdSkel.Animation.Define(stage, "/World/Rig/Skel/Anim")
        anim.CreateJointsAttr(["root", "root/tip"])
        anim.CreateTranslationsAttr().Set([Gf.Vec3f(0), Gf.Vec3f(1.5, 0, 0)])
        anim.CreateScalesAttr().Set([Gf.Vec3h(1), Gf.Vec3h(1)])
        rot = anim.CreateRotationsAttr()
        rot.Set([Gf.Quatf(1), Gf.Quatf(1)], 0.0)
        q = Gf.Rotation(Gf.Vec3d(1, 0, 0), 40).GetQuat()
        rot.Set([Gf.Quatf(1), Gf.Quatf(float(q.GetReal()), *map(float, q.GetImaginary()))],
                10.0)
        UsdSkel.BindingAPI.Apply(skel.GetPrim()).CreateAnimationSourceRel().SetTargets(
            [anim.GetPath()])
        b = UsdSkel.BindingAPI.Apply(m.GetPrim())
        b.CreateSkeletonRel().SetTargets([skel.GetPath()])
        t = np.clip((pts[:, 0] - 0.5) / 2.0, 0, 1)          # influence of the tip joint
        b.CreateJointIndicesPrimvar(False, 2).Set(Vt.IntArray([0, 1] * len(pts)))
        b.CreateJointWeightsPrimvar(False, 2).Set(Vt.FloatArray.FromNumpy(
            np.stack([1 - t, t], 1).astype(np.float32).ravel()))
        b.CreateGeomBindTransformAttr(Gf.Matrix4d(1))
    UsdLux.DomeLight.Define(stage, "/World/Sky").CreateIntensityAttr(1.0)
    stage.GetRootLayer().Save()
    del root
    return str(path)


@pytest.mark.parametrize("scheme", ["none", "catmullClark"])
def test_element_size_primvar_linear_in_position_is_resampled_exactly(tmp_path, scheme):
    """Four values per point, each linear in position: on the flat mesh every written point
    is a bilinear blend of its face's corners, on the subdivision surface a limit stencil
    (weights summing to 1, applied to positions and data alike): either way the resampled
    values are the same linear function of the written points."""
    from pxr import UsdGeom

    src = _stage(tmp_path / "g.usda", scheme)
    out = tmp_path / "g.radiosity.usda"
    usdrad.bake(src, str(out), level=2, samples=2, progress=False)
    stage = composed(out, src)
    m = UsdGeom.Mesh(stage.GetPrimAtPath("/World/Rig/grid"))
    pv = UsdGeom.PrimvarsAPI(m).GetPrimvar("lin")
    assert pv.GetElementSize() == 4
    p = np.asarray(m.GetPointsAttr().Get(), np.float64)
    lin = np.asarray(pv.Get(), np.float64).reshape(-1, 4)
    assert lin.shape[0] == len(p) > 16
    np.testing.assert_allclose(lin, p @ A + B, atol=2e-5)


def test_an_element_size_that_does_not_divide_its_array_is_blocked_with_a_warning(tmp_path):
    from pxr import UsdGeom

    src = _stage(tmp_path / "bad.usda", bad_size=True)
    out = tmp_path / "bad.radiosity.usda"
    res = usdrad.bake(src, str(out), level=1, samples=2, progress=False)
    warn = [w for w in res.warnings if "elementSize" in w]
    assert len(warn) == 1 and "/World/Rig/grid" in warn[0] and "primvars:lin" in warn[0]
    stage = composed(out, src)
    pv = UsdGeom.PrimvarsAPI(stage.GetPrimAtPath("/World/Rig/grid"))
    assert pv.GetPrimvar("lin").Get() is None                        # blocked, not garbage


def _skinned(stage, path, time):
    from pxr import Usd, UsdGeom, UsdSkel

    prim = stage.GetPrimAtPath(path)
    cache = UsdSkel.Cache()
    cache.Populate(UsdSkel.Root.Find(prim), Usd.TraverseInstanceProxies())
    query = cache.GetSkinningQuery(prim)
    skel = UsdSkel.BindingAPI(prim).GetInheritedSkeleton()
    xf = cache.GetSkelQuery(skel).ComputeSkinningTransforms(time)
    pts = UsdGeom.Mesh(prim).GetPointsAttr().Get(time)
    assert query.ComputeSkinnedPoints(xf, pts, time)
    return np.asarray(pts, np.float64), query


def test_a_skinned_mesh_skins_identically_after_the_bake_and_is_lit_in_its_pose(tmp_path):
    """The composed mesh still skins (its influences resampled, weights normalised) and at
    the source's own vertices agrees with the source's skinned points; the bake lit the
    pose at --time (the scene read holds the skinned, not the rest, points)."""
    from pxr import Usd, UsdGeom

    src = _stage(tmp_path / "s.usda", skinned=True)
    out = tmp_path / "s.radiosity.usda"
    res = usdrad.bake(src, str(out), level=2, samples=2, time=10.0, progress=False)
    source = Usd.Stage.Open(src)
    posed, _ = _skinned(source, "/World/Rig/grid", 10.0)
    rest = np.asarray(UsdGeom.Mesh(source.GetPrimAtPath("/World/Rig/grid")).GetPointsAttr()
                      .Get(), np.float64)
    assert np.abs(posed - rest).max() > 0.5                            # a real pose
    # lit in its pose: the patch corners are the skinned points
    corners = res.scene.corners.reshape(-1, 3)
    d = np.linalg.norm(corners[:, None] - posed[None], axis=2).min(axis=1)
    assert d.max() < 1e-5
    stage = composed(out, src)
    skinned, query = _skinned(stage, "/World/Rig/grid", 10.0)
    new_rest = np.asarray(UsdGeom.Mesh(stage.GetPrimAtPath("/World/Rig/grid"))
                          .GetPointsAttr().Get(), np.float64)
    assert len(new_rest) > len(rest)
    # the source's vertices are among the written ones and skin to the same places
    near = np.linalg.norm(new_rest[:, None] - rest[None], axis=2)
    at = near.argmin(axis=0)
    assert near.min(axis=0).max() < 1e-6
    np.testing.assert_allclose(skinned[at], posed, atol=1e-5)
    w = np.asarray(query.GetJointWeightsPrimvar().Get(), np.float64).reshape(-1, 2)
    np.testing.assert_allclose(w.sum(axis=1), 1.0, atol=1e-6)
    assert np.all(w >= 0)
    i = np.asarray(query.GetJointIndicesPrimvar().Get()).reshape(-1, 2)
    assert i.min() >= 0 and i.max() <= 1


def _fvar_stage(path, mode, seam=False):
    """A perturbed 3 x 3 grid of quads (catmullClark, z = 0) whose faceVarying ``st`` is the
    points' (x, y); with ``seam`` the faces right of x index 2 get (x + 10, y) instead (a
    seam along the column of points 8..11)."""
    from pxr import Sdf, Usd, UsdGeom, UsdLux, Vt

    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageUpAxis(stage, "Z")
    stage.SetDefaultPrim(UsdGeom.Xform.Define(stage, "/World").GetPrim())
    xs = np.arange(4, dtype=float)
    x, y = np.meshgrid(xs, xs, indexing="ij")
    pts = np.stack([x.ravel() + 0.3 * np.sin(3 * y.ravel()), y.ravel() + 0.25 * np.cos(
        2 * x.ravel()), 0 * x.ravel()], 1)
    faces = [[i * 4 + j, (i + 1) * 4 + j, (i + 1) * 4 + j + 1, i * 4 + j + 1]
             for i in range(3) for j in range(3)]
    m = UsdGeom.Mesh.Define(stage, "/World/grid")
    m.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(pts.astype(np.float32)))
    m.CreateFaceVertexCountsAttr([4] * 9)
    m.CreateFaceVertexIndicesAttr([k for f in faces for k in f])
    m.CreateFaceVaryingLinearInterpolationAttr(mode)
    st = []
    for fi, f in enumerate(faces):
        shift = 10.0 if seam and fi // 3 >= 2 else 0.0
        st += [(pts[k, 0] + shift, pts[k, 1]) for k in f]
    pv = UsdGeom.PrimvarsAPI(m).CreatePrimvar("st", Sdf.ValueTypeNames.TexCoord2fArray,
                                              UsdGeom.Tokens.faceVarying)
    pv.Set(Vt.Vec2fArray.FromNumpy(np.array(st, np.float32)))
    UsdLux.DomeLight.Define(stage, "/World/Sky")
    stage.GetRootLayer().Save()
    return str(path), pts, faces


@pytest.mark.parametrize("mode", ["cornersPlus1", "none", "all"])
def test_face_varying_data_without_seams_follow_the_limit_or_stay_linear(tmp_path, mode):
    """No seam: the face-varying mesh is the mesh itself, so (smooth modes) st = (x, y) of the
    limit surface at every written point; linear interpolation (``all``) is bilinear in each
    face instead, which the perturbed grid tells apart."""
    from pxr import UsdGeom

    src, _, _ = _fvar_stage(tmp_path / "f.usda", mode)
    out = tmp_path / "f.radiosity.usda"
    usdrad.bake(src, str(out), level=2, samples=1, progress=False)
    stage = composed(out, src)
    m = UsdGeom.Mesh(stage.GetPrimAtPath("/World/grid"))
    p = np.asarray(m.GetPointsAttr().Get(), np.float64)
    idx = np.asarray(m.GetFaceVertexIndicesAttr().Get())
    st = np.asarray(UsdGeom.PrimvarsAPI(m).GetPrimvar("st").Get(), np.float64)
    err = np.abs(st - p[idx, :2]).max()
    if mode == "all":
        assert err > 1e-2
    else:
        assert err < 2e-5


def test_face_varying_seams_refine_by_the_mode(tmp_path):
    """Along a seam OpenSubdiv's modes differ: ``boundaries`` makes every seam value a
    corner, so st runs linearly between the seam's values; ``none`` refines the seam as a
    smooth boundary, as the left half cut off on its own (``interpolateBoundary edgeOnly``)
    refines its boundary."""
    t = np.linspace(0, 1, 9)
    got = {}
    for mode in ("boundaries", "none"):
        src, pts, faces = _fvar_stage(tmp_path / f"{mode}.usda", mode, seam=True)
        scene = read_stage(src)
        counts = np.full(9, 4)
        indices = np.array([k for f in faces for k in f])
        st = np.array([(pts[k, 0] + (10.0 if fi // 3 >= 2 else 0.0), pts[k, 1])
                       for fi, f in enumerate(faces) for k in f])
        ids = weld_fvar(indices, st)
        # face (1, 1) (patch 4): its edge u = 1 lies on the seam, from point 9 to point 10
        patch = np.full(t.size, 4)
        uv = np.stack([np.ones_like(t), t], 1)
        w = fvar_matrix(scene, 0, patch, uv, counts, indices, ids, mode)
        first = np.full(ids.max() + 1, -1)
        first[ids[::-1]] = np.arange(ids.size)[::-1]
        got[mode] = np.asarray(w @ st[first])
    lerp = (1 - t)[:, None] * pts[9, :2] + t[:, None] * pts[10, :2]
    np.testing.assert_allclose(got["boundaries"], lerp, atol=1e-12)
    left = Mesh(np.full(6, 4), np.array([k for f in faces[:6] for k in f]), 16,
                np.zeros(24), np.zeros(16))
    tree = build(left)
    ctrl = tree.control_points(pts)                       # z = 0: the (x, y) of the limit
    half, _, _ = evaluate_splines(np.full(t.size, tree.root[4]), uv, tree.node_child,
                                  tree.node_leaf, ctrl)
    np.testing.assert_allclose(got["none"], half[:, :2], atol=1e-12)
    assert np.abs(got["none"] - lerp).max() > 1e-3
