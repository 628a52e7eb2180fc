"""Property test: random meshes never crash the reader or the writer.

A random mesh (any point count, NaN / inf coordinates, repeated and out-of-range indices,
faces of 0 to 7 corners, holes, either orientation, odd albedo and emission) sits beside a
valid emitter. Reading it either gives a scene whose arrays are sane or raises UsdradError;
a scene that reads always bakes and writes a layer that validates and composes."""

from __future__ import annotations

import os
import tempfile

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import usdrad
from usdrad.errors import UsdradError
from usdrad.usd import validate as usdvalidate
from usdrad.usd.read import read_stage

coord = st.one_of(st.sampled_from([0.0, 1.0, -1.0, 0.5, 1e-9, 1e6]),
                  st.floats(-2, 2, allow_nan=False, width=32),
                  st.sampled_from([float("nan"), float("inf"), -float("inf")]))


#: Points in general position (faces on them are rarely degenerate).
POOL = [tuple(p) for p in np.random.default_rng(1).uniform(-1, 1, (12, 3)).round(3)]


@st.composite
def meshes(draw):
    n = draw(st.integers(0, 9))
    finite = draw(st.integers(0, 3)) > 0
    c = st.floats(-2, 2, allow_nan=False, width=32) if finite else coord
    points = [draw(st.sampled_from(POOL)) if draw(st.booleans()) else
              tuple(draw(c) for _ in range(3)) for _ in range(n)]
    face = st.lists(st.integers(-1, n), min_size=0, max_size=7)
    if n >= 3:                               # plus many plain triangles and quads
        face = st.one_of(st.lists(st.integers(0, n - 1), min_size=3, max_size=min(4, n),
                                  unique=True), face)
    faces = draw(st.lists(face, min_size=draw(st.sampled_from([0, 1, 1, 1])), max_size=6))
    if draw(st.integers(0, 3)) > 0:          # mostly valid indices
        faces = [[i % n for i in f] if n else f for f in faces]
    counts = [len(f) for f in faces]
    if faces and draw(st.integers(0, 19)) == 0:
        counts[0] += draw(st.sampled_from([-1, 1]))
    return dict(
        points=points, counts=counts, indices=[i for f in faces for i in f],
        holes=draw(st.lists(st.integers(-1, len(faces)), max_size=2)),
        left=draw(st.booleans()), double=draw(st.booleans()),
        albedo=tuple(draw(st.sampled_from([0.0, 0.3, 0.99] * 4 + [1.0, -0.1]))
                     for _ in range(3)),
        emission=tuple(draw(st.sampled_from([0.0] * 8 + [2.0] * 3 + [-1.0])) for _ in range(3)),
        basis=draw(st.sampled_from(["constant", "bilinear", "bilinear-nodal"])),
        level=draw(st.integers(0, 1)))


def _write(path, m):
    from pxr import Gf, Sdf, Usd, UsdGeom, UsdShade

    stage = Usd.Stage.CreateNew(path)
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    UsdGeom.SetStageUpAxis(stage, "Y")
    stage.SetDefaultPrim(UsdGeom.Xform.Define(stage, "/World").GetPrim())

    def material(name, albedo, emission):
        mat = UsdShade.Material.Define(stage, f"/World/Looks/{name}")
        sh = UsdShade.Shader.Define(stage, f"/World/Looks/{name}/s")
        sh.CreateIdAttr("UsdPreviewSurface")
        sh.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).Set(Gf.Vec3f(*albedo))
        sh.CreateInput("emissiveColor", Sdf.ValueTypeNames.Color3f).Set(Gf.Vec3f(*emission))
        mat.CreateSurfaceOutput().ConnectToSource(sh.ConnectableAPI(), "surface")
        return mat

    lamp = UsdGeom.Mesh.Define(stage, "/World/lamp")
    lamp.CreatePointsAttr([(-0.5, 3, -0.5), (0.5, 3, -0.5), (0.5, 3, 0.5), (-0.5, 3, 0.5)])
    lamp.CreateFaceVertexCountsAttr([4])
    lamp.CreateFaceVertexIndicesAttr([0, 1, 2, 3])
    UsdShade.MaterialBindingAPI.Apply(lamp.GetPrim()).Bind(material("lamp", (0, 0, 0), (5, 5, 5)))
    mesh = UsdGeom.Mesh.Define(stage, "/World/fuzz")
    mesh.CreatePointsAttr([Gf.Vec3f(*p) for p in m["points"]])
    mesh.CreateFaceVertexCountsAttr(m["counts"])
    mesh.CreateFaceVertexIndicesAttr(m["indices"])
    mesh.CreateHoleIndicesAttr(m["holes"])
    mesh.CreateOrientationAttr("leftHanded" if m["left"] else "rightHanded")
    mesh.CreateDoubleSidedAttr(m["double"])
    UsdShade.MaterialBindingAPI.Apply(mesh.GetPrim()).Bind(
        material("fuzz", m["albedo"], m["emission"]))
    stage.GetRootLayer().Save()


@settings(max_examples=100, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow])
@given(meshes())
def test_random_meshes_never_crash_reader_or_writer(m):
    with tempfile.TemporaryDirectory() as d:
        src = os.path.join(d, "fuzz.usda")
        _write(src, m)
        before = open(src, "rb").read()
        try:
            scene = read_stage(src)
        except UsdradError as exc:
            assert str(exc).startswith(src)           # names the file
            assert "\n" not in str(exc)
            return
        assert np.all(np.isfinite(scene.corners)) and np.all(np.isfinite(scene.corners_local))
        assert np.all((scene.albedo >= 0) & (scene.albedo < 1))
        assert np.all(scene.emission >= 0)
        assert np.all((scene.prim >= 0) & (scene.prim < len(scene.prims)))
        out = os.path.join(d, "fuzz.radiosity.usda")
        res = usdrad.bake(src, out, basis=m["basis"], level=m["level"], samples=2,
                          progress=False)
        assert np.all(np.isfinite(res.field.values))
        assert usdvalidate.validate(out, src) == []
        assert open(src, "rb").read() == before
