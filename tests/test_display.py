"""Display tessellation: curved prims are written within DISPLAY_TOLERANCE of their size of
the true surface whatever the element level, each element spanning several written faces
that carry its value (docs/elements.md, "What is written: display tessellation")."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree
from support.stages import composed, implicit_stage
from support.subdiv import cube_mesh, uniform_limit

import usdrad
from usdrad.writer import layer as write

TOL = write.DISPLAY_TOLERANCE


def _written(out, src, path="/World/shape"):
    """(points (n, 3), counts (F,), indices, face centres (F, 3), mesh) of the composed prim
    in its local space."""
    from pxr import UsdGeom

    stage = composed(out, src)
    m = UsdGeom.Mesh(stage.GetPrimAtPath(path))
    m.stage_ref = stage     # the composed stage lives as long as the schema object
    p = np.asarray(m.GetPointsAttr().Get(), np.float64)
    c = np.asarray(m.GetFaceVertexCountsAttr().Get(), np.int64)
    idx = np.asarray(m.GetFaceVertexIndicesAttr().Get(), np.int64)
    starts = np.concatenate([[0], np.cumsum(c)[:-1]])
    centres = np.add.reduceat(p[idx], starts) / c[:, None]
    return p, c, idx, centres, m


def _primvar(m, name):
    from pxr import UsdGeom

    return np.asarray(UsdGeom.PrimvarsAPI(m.GetPrim()).GetPrimvar(name).Get())


def test_a_sphere_baked_at_level_0_is_written_round(tmp_path):
    """Six elements, but the written faces' points and centres lie within 1e-3 r of the
    sphere; each written face carries its element's value (constant basis) and its source
    face (the cube-map patch whose axis its centre lies along)."""
    r = 1.5
    src = implicit_stage(tmp_path / "s.usda", "Sphere", radius=r, translate=(0, 0, 0))
    out = tmp_path / "s.radiosity.usda"
    res = usdrad.bake(src, str(out), level=0, samples=16, progress=False)
    el = res.parts[0].elements
    assert len(el) == 6
    p, c, _, centres, m = _written(out, src)
    sag = np.abs(np.linalg.norm(np.concatenate([p, centres]), axis=1) - r)
    assert sag.max() <= TOL * r
    assert c.size > 100 * len(el)                 # an element spans many written faces
    # before this tessellation, the level-0 faces sagged 0.42 r (centres of the cube map)
    source = _primvar(m, "primvars:usdrad:sourceFace")
    assert source.shape == c.shape
    rad = _primvar(m, "primvars:radiosity")
    face_value = np.zeros((6, 3))
    from usdrad.usd.read import read_stage

    scene = read_stage(src)
    face_value[scene.face[el.patch]] = res.parts[0].field.values
    np.testing.assert_allclose(rad, face_value[source].astype(np.float32), rtol=0, atol=0)
    # each source face is one cube-map patch: the written faces' centres lie along its axis
    cen = scene.corners[el.patch].mean(axis=1)[np.argsort(scene.face[el.patch])]
    axis = lambda x: np.argmax(np.abs(x), axis=1) * 2 + (np.take_along_axis(  # noqa: E731
        x, np.argmax(np.abs(x), axis=1)[:, None], 1)[:, 0] > 0)
    assert np.array_equal(axis(centres), axis(cen)[source])


def test_a_cylinder_at_level_0_is_written_round(tmp_path):
    """The side's written faces within 1e-3 r of the cylinder (the caps within it of their
    planes), whatever the element level."""
    r, h = 1.0, 2.0
    src = implicit_stage(tmp_path / "c.usda", "Cylinder", radius=r, height=h,
                         translate=(0, 0, 0))
    out = tmp_path / "c.radiosity.usda"
    usdrad.bake(src, str(out), level=0, samples=16, progress=False)
    p, c, idx, centres, _ = _written(out, src)
    q = np.concatenate([p, centres])
    side = np.abs(np.abs(q[:, 2]) - h / 2) > 1e-6
    assert np.abs(np.hypot(q[side, 0], q[side, 1]) - r).max() <= TOL * r
    assert np.all(np.hypot(q[~side, 0], q[~side, 1]) <= r * (1 + 1e-6))
    assert c.size > 24
    # the rims: the caps' written edges there follow the circle too (flat faces, round
    # outline), so the caps meet the side within the tolerance
    starts = np.concatenate([[0], np.cumsum(c)[:-1]])
    nxt = idx[np.concatenate([np.roll(np.arange(s, s + k), -1) for s, k in zip(starts, c)])]
    mid = 0.5 * (p[idx] + p[nxt])
    rim = (np.abs(np.abs(p[idx, 2]) - h / 2) < 1e-6) & (np.abs(np.abs(p[nxt, 2]) - h / 2) < 1e-6) \
        & (np.hypot(p[idx, 0], p[idx, 1]) > r * (1 - 1e-6)) & \
        (np.hypot(p[nxt, 0], p[nxt, 1]) > r * (1 - 1e-6))
    assert rim.sum() > 64
    assert np.abs(np.hypot(mid[rim, 0], mid[rim, 1]) - r).max() <= TOL * r


def test_a_cone_at_level_0_is_written_within_the_tolerance_to_its_apex(tmp_path):
    """The cone's side, apex included: written points and face centres within 1e-3 of its
    size (its radius) of the cone."""
    r, h = 1.0, 1.5
    src = implicit_stage(tmp_path / "k.usda", "Cone", radius=r, height=h, translate=(0, 0, 0))
    out = tmp_path / "k.radiosity.usda"
    usdrad.bake(src, str(out), level=0, samples=8, progress=False)
    p, _, _, centres, _ = _written(out, src)
    q = np.concatenate([p, centres])
    side = np.abs(q[:, 2] + h / 2) > 1e-6
    z = q[side, 2]
    # distance from the cone's side: (radius at z - rho) cos(half-angle)
    rho = np.hypot(q[side, 0], q[side, 1])
    d = np.abs(r * (h / 2 - z) / h - rho) * h / np.hypot(r, h)
    assert d.max() <= TOL * r


def _subdivision_cube(path):
    from pxr import Usd, UsdGeom, UsdLux

    mesh, pts = cube_mesh()
    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageUpAxis(stage, "Z")
    world = UsdGeom.Xform.Define(stage, "/World")
    stage.SetDefaultPrim(world.GetPrim())
    m = UsdGeom.Mesh.Define(stage, "/World/shape")     # catmullClark: USD's fallback
    m.CreatePointsAttr(pts.tolist())
    m.CreateFaceVertexCountsAttr(mesh.counts.tolist())
    m.CreateFaceVertexIndicesAttr(mesh.verts.tolist())
    UsdLux.DomeLight.Define(stage, "/World/Sky").CreateIntensityAttr(1.0)
    stage.GetRootLayer().Save()
    return str(path), mesh, pts


def test_a_subdivision_cube_at_level_0_is_written_on_its_limit(tmp_path):
    """The limit surface of a catmullClark cube (6 elements at level 0) written within 1e-3
    of its size (half its largest side) of the limit: the distance of every written point
    and face centre to the tangent plane of the nearest point of a uniform refinement 7
    levels deep (an independent reference, 98k limit points); with ``--clusters off`` (the
    default would keep the cube's own topology) and the vertex (bilinear) basis, whose
    written values at element corners are the bake's and elsewhere within its range."""
    src, mesh, pts = _subdivision_cube(tmp_path / "cube.usda")
    out = tmp_path / "cube.radiosity.usda"
    res = usdrad.bake(src, str(out), level=0, samples=16, basis="bilinear", clusters="off",
                      progress=False)
    p, c, _, centres, m = _written(out, src)
    grids = uniform_limit(mesh, pts, 7)
    ref, nrm = [], []
    for g in grids:
        du, dv = np.gradient(g, axis=0), np.gradient(g, axis=1)
        n = np.cross(du, dv)
        ref.append(g.reshape(-1, 3))
        nrm.append((n / np.linalg.norm(n, axis=-1, keepdims=True)).reshape(-1, 3))
    ref, nrm = np.concatenate(ref), np.concatenate(nrm)
    lo, hi = ref.min(axis=0), ref.max(axis=0)
    size = 0.5 * float(np.max(hi - lo))
    q = np.concatenate([p, centres])
    _, near = cKDTree(ref).query(q)
    sag = np.abs(np.einsum("ij,ij->i", q - ref[near], nrm[near]))
    assert sag.max() <= TOL * size
    assert c.size > 6 * 16
    # vertex basis: written values within the range of the bake's vertex values
    rad = _primvar(m, "primvars:radiosity")
    vals = res.parts[0].field.values
    assert rad.shape == (len(p), 3)
    assert np.all(rad >= vals.min(axis=0) - 1e-6) and np.all(rad <= vals.max(axis=0) + 1e-6)


def test_the_display_faces_can_be_read_back_as_the_field(tmp_path):
    """A level-0 bake of a sphere read back (``usdrad render``, ``report``) gives the bake's
    own elements and values, from the written copies among the display faces."""
    from pxr import Usd, UsdLux

    from usdrad import bakelayer
    from usdrad.usd.read import read_stage

    src = implicit_stage(tmp_path / "s.usda", "Sphere", radius=1.0)
    stage = Usd.Stage.Open(src)       # a sun: values that differ from element to element
    UsdLux.DistantLight.Define(stage, "/World/Sun").CreateIntensityAttr(5e4)
    stage.GetRootLayer().Save()
    for basis in ("constant", "bilinear"):
        out = tmp_path / f"s.{basis}.usda"
        res = usdrad.bake(src, str(out), level=0, samples=8, basis=basis, progress=False)
        layer = bakelayer.read_bake(str(out), src)
        el, vt, fld = bakelayer.field_from_layer(layer, read_stage(src))
        assert len(el) == len(res.parts[0].elements)
        want = res.parts[0].field.values
        assert np.ptp(want[:, 0]) > 0.1 * want[:, 0].max()
        np.testing.assert_allclose(fld.values, want, rtol=1e-6)


def test_flat_prims_are_written_as_their_elements(tmp_path):
    """A Cube (flat patches) needs no tessellation: one written face per element."""
    src = implicit_stage(tmp_path / "b.usda", "Cube", size=1.0)
    out = tmp_path / "b.radiosity.usda"
    res = usdrad.bake(src, str(out), level=1, samples=8, progress=False)
    _, c, _, _, _ = _written(out, src)
    assert c.size == len(res.parts[0].elements)


@pytest.mark.parametrize("level", [0, 2])
def test_face_sag_bounds_the_written_faces(tmp_path, level):
    """:func:`write.face_sag` of the display faces of a sphere is within the tolerance at
    every element level, and refining an element never leaves a face above it."""
    from usdrad import mesh
    from usdrad.usd.read import read_stage

    src = implicit_stage(tmp_path / "s.usda", "Sphere", radius=2.0)
    scene = read_stage(src)
    el = mesh.uniform(scene, level)
    tol = TOL * write.prim_size(scene, 0)
    assert write.prim_size(scene, 0) == pytest.approx(2.0, rel=1e-12)
    faces, parent = write.display_elements(scene, el, tol)
    assert write.face_sag(scene, faces).max() <= tol
    assert np.array_equal(np.unique(parent), np.arange(len(el)))
    assert np.all(faces.patch == el.patch[parent])
