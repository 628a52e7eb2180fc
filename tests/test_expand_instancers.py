"""``--expand-instancers`` on instanceable prototypes (the usd-wg simpleAssetScene pattern):
the bake is written, composes, and places every copy without ``!resetXformStack!``."""

from __future__ import annotations

import numpy as np
import pytest

from usdrad import cli
from usdrad.errors import UsdradError
from usdrad.scene import PrimInfo, Scene
from usdrad.writer import layer as usd_write

POSITIONS = [(-1.5, 0, 0), (0, 0, 0), (1.5, 0.5, 0)]
SCALES = [(1, 1, 1), (1, 1, 2), (.5, .5, .5)]


def _asset(path):
    """A box asset whose geometry is itself an instanceable (nested) reference."""
    from pxr import Gf, Sdf, Usd, UsdGeom

    s = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageUpAxis(s, "Z")
    cls = s.CreateClassPrim("/_BoxGeom")
    m = UsdGeom.Mesh.Define(s, "/_BoxGeom/mesh")
    c = [(-.5, -.5, 0), (.5, -.5, 0), (.5, .5, 0), (-.5, .5, 0),
         (-.5, -.5, 1), (.5, -.5, 1), (.5, .5, 1), (-.5, .5, 1)]
    m.CreatePointsAttr([Gf.Vec3f(*p) for p in c])
    m.CreateFaceVertexCountsAttr([4] * 5)
    m.CreateFaceVertexIndicesAttr([4, 5, 6, 7, 0, 1, 5, 4, 1, 2, 6, 5, 2, 3, 7, 6, 3, 0, 4, 7])
    m.CreateSubdivisionSchemeAttr("none")
    m.CreateDisplayColorAttr([(0.6, 0.5, 0.4)])
    # a uniform primvar: the writer resamples it onto the refined mesh (an edit of the mesh)
    UsdGeom.PrimvarsAPI(m).CreatePrimvar("faceId", Sdf.ValueTypeNames.FloatArray,
                                         "uniform").Set([0, 1, 2, 3, 4])
    root = UsdGeom.Xform.Define(s, "/Box")
    geom = s.DefinePrim("/Box/Geom", "Xform")
    geom.GetInherits().AddInherit(cls.GetPath())
    geom.SetInstanceable(True)
    s.SetDefaultPrim(root.GetPrim())
    s.GetRootLayer().Save()


def _scene(tmp_path):
    """World (moved, so that a reset transform stack shows) > ground, PointInstancer of three
    instanceable boxes; a wrapper sublayers it and adds a DomeLight."""
    from pxr import Gf, Usd, UsdGeom, UsdLux

    _asset(tmp_path / "box.usda")
    s = Usd.Stage.CreateNew(str(tmp_path / "scene.usda"))
    UsdGeom.SetStageUpAxis(s, "Z")
    UsdGeom.SetStageMetersPerUnit(s, 1.0)
    w = UsdGeom.Xform.Define(s, "/World")
    s.SetDefaultPrim(w.GetPrim())
    w.AddTranslateOp().Set(Gf.Vec3d(0.25, 0, 0.1))
    g = UsdGeom.Mesh.Define(s, "/World/ground")
    g.CreatePointsAttr([(-3, -3, 0), (3, -3, 0), (3, 3, 0), (-3, 3, 0)])
    g.CreateFaceVertexCountsAttr([4])
    g.CreateFaceVertexIndicesAttr([0, 1, 2, 3])
    g.CreateSubdivisionSchemeAttr("none")
    pi = UsdGeom.PointInstancer.Define(s, "/World/PI")
    pi.AddTranslateOp().Set(Gf.Vec3d(0, 0.5, 0))
    pi.AddRotateZOp().Set(30)
    proto = s.DefinePrim("/World/PI/Protos/Box", "Xform")
    proto.GetReferences().AddReference("box.usda")
    proto.SetInstanceable(True)
    UsdGeom.Xformable(proto).AddTranslateOp().Set(Gf.Vec3d(0, 0, 0.05))   # a proto xform
    pi.CreatePrototypesRel().SetTargets([proto.GetPath()])
    pi.CreateProtoIndicesAttr([0, 0, 0])
    pi.CreatePositionsAttr([Gf.Vec3f(*p) for p in POSITIONS])
    pi.CreateScalesAttr([Gf.Vec3f(*p) for p in SCALES])
    s.GetRootLayer().Save()
    wrap = Usd.Stage.CreateNew(str(tmp_path / "scene_dome.usda"))
    UsdGeom.SetStageUpAxis(wrap, "Z")
    UsdGeom.SetStageMetersPerUnit(wrap, 1.0)
    wrap.GetRootLayer().subLayerPaths.append("scene.usda")
    UsdLux.DomeLight.Define(wrap, "/Dome").CreateIntensityAttr(1.0)
    wrap.SetDefaultPrim(wrap.GetPrimAtPath("/World"))
    wrap.GetRootLayer().Save()
    return str(tmp_path / "scene_dome.usda")


def _naive_world(prim):
    """A consumer's world transform that ignores ``!resetXformStack!`` (Blender 5.0 does):
    the product of every local transform up to the root, (4, 4) row-vector convention."""
    from pxr import UsdGeom

    m = np.eye(4)
    while prim and not prim.IsPseudoRoot():
        xf = UsdGeom.Xformable(prim)
        if xf:
            m = m @ np.array(xf.GetLocalTransformation(), float).reshape(4, 4)
        prim = prim.GetParent()
    return m


def test_instanceable_prototypes_expanded_and_written(tmp_path, capfd):
    from pxr import Sdf, Usd, UsdGeom

    src = _scene(tmp_path)
    out = str(tmp_path / "out.usda")
    assert cli.main(["bake", src, "-o", out, "--expand-instancers", "--samples", "4",
                     "--max-level", "1"]) == 0
    assert "instance proxy" not in capfd.readouterr().err
    layer = Sdf.Layer.FindOrOpen(out)
    text = layer.ExportToString()
    assert "!resetXformStack!" not in text
    root = Sdf.Layer.CreateAnonymous("c.usda")
    root.subLayerPaths = [out, src]
    stage = Usd.Stage.Open(root)
    tc = Usd.TimeCode.Default()
    pi = UsdGeom.PointInstancer(stage.GetPrimAtPath("/World/PI"))
    assert UsdGeom.Imageable(pi).ComputeVisibility() == UsdGeom.Tokens.invisible
    xfs = pi.ComputeInstanceTransformsAtTime(tc, tc)        # the prototype's xform included
    pi_world = np.array(pi.ComputeLocalToWorldTransform(tc), float).reshape(4, 4)
    for i in range(3):
        inst = stage.GetPrimAtPath(f"/World/PI_usdradExpanded/Box_{i}")
        mesh = stage.GetPrimAtPath(f"/World/PI_usdradExpanded/Box_{i}/Geom/mesh")
        assert mesh and not mesh.IsInstanceProxy()
        rad = np.asarray(mesh.GetAttribute("primvars:radiosity").Get(), float)
        assert rad.shape[0] > 5 and rad.max() > 0
        assert len(mesh.GetAttribute("primvars:faceId").Get()) == rad.shape[0]
        want = np.array(xfs[i], float).reshape(4, 4) @ pi_world
        np.testing.assert_allclose(
            np.array(UsdGeom.Xformable(inst).ComputeLocalToWorldTransform(tc)).reshape(4, 4),
            want, atol=1e-9)
        # placed right by a consumer that ignores resetXformStack, too
        np.testing.assert_allclose(_naive_world(inst), want, atol=1e-9)
        np.testing.assert_allclose(_naive_world(mesh), want, atol=1e-9)


def test_unwritable_prim_refused_before_the_bake(tmp_path):
    """A baked prim that would not compose in the layer is refused before a ray is traced."""
    src = _scene(tmp_path)
    expand = {"instancer": "/World/PI", "container": "/World/PI_usdradExpanded",
              "instancer_xform": np.eye(4), "instance": "/World/PI_usdradExpanded/Box_0",
              "prototype": "/World/PI/Protos/Box", "xform": np.eye(4), "xformable": True}
    scene = Scene.__new__(Scene)
    scene.prims = [PrimInfo(path="/World/PI_usdradExpanded/Box_0/Geom/nothing",
                            settings={"expand": expand})]
    with pytest.raises(UsdradError, match="does not compose"):
        usd_write.check_writable(src, scene)
    scene.prims = [PrimInfo(path="/World/PI_usdradExpanded/Box_0/Geom/mesh",
                            settings={"expand": expand})]
    usd_write.check_writable(src, scene)      # de-instanced: writable
