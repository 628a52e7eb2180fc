"""Stages written on the fly: quad/triangle meshes with UsdPreviewSurface materials."""

from __future__ import annotations

import os

STAGES = os.path.join(os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))),
                      "stages")


def write_stage(path, meshes, lights=(), mpu=1.0, up="Y"):
    """Write a stage of quad/triangle meshes with UsdPreviewSurface materials.

    Parameters
    ----------
    meshes : list of dict
        ``name``, ``faces`` (list of corner lists), ``albedo`` (3,), optional ``emission``
        (radiance, 3), ``orientation``.
    lights : list of callables ``f(stage)`` authoring UsdLux prims.
    """
    from pxr import Gf, Sdf, Usd, UsdGeom, UsdShade, Vt

    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageUpAxis(stage, up)
    UsdGeom.SetStageMetersPerUnit(stage, mpu)
    world = UsdGeom.Xform.Define(stage, "/World")
    stage.SetDefaultPrim(world.GetPrim())
    for i, m in enumerate(meshes):
        pts, idx = [], []
        for f in m["faces"]:
            for p in f:
                idx.append(len(pts))
                pts.append(Gf.Vec3f(*map(float, p)))
        mesh = UsdGeom.Mesh.Define(stage, f"/World/{m['name']}")
        mesh.CreatePointsAttr(Vt.Vec3fArray(pts))
        mesh.CreateFaceVertexCountsAttr(Vt.IntArray([len(f) for f in m["faces"]]))
        mesh.CreateFaceVertexIndicesAttr(Vt.IntArray(idx))
        mesh.CreateSubdivisionSchemeAttr("none")
        if "orientation" in m:
            mesh.CreateOrientationAttr(m["orientation"])
        mat = UsdShade.Material.Define(stage, f"/World/Looks/m{i}")
        sh = UsdShade.Shader.Define(stage, f"/World/Looks/m{i}/s")
        sh.CreateIdAttr("UsdPreviewSurface")
        sh.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).Set(Gf.Vec3f(*m["albedo"]))
        if "emission" in m:
            sh.CreateInput("emissiveColor", Sdf.ValueTypeNames.Color3f).Set(
                Gf.Vec3f(*m["emission"]))
        mat.CreateSurfaceOutput().ConnectToSource(sh.ConnectableAPI(), "surface")
        UsdShade.MaterialBindingAPI.Apply(mesh.GetPrim()).Bind(mat)
    for f in lights:
        f(stage)
    stage.GetRootLayer().Save()
    return str(path)


def square(cx, cy, cz, size, axis="y", flip=False):
    """A square of side ``size`` centred at (cx, cy, cz) normal to ``axis`` (+axis front)."""
    h = size / 2
    if axis == "y":
        f = [(cx - h, cy, cz + h), (cx + h, cy, cz + h), (cx + h, cy, cz - h), (cx - h, cy, cz - h)]
    elif axis == "z":
        f = [(cx - h, cy - h, cz), (cx + h, cy - h, cz), (cx + h, cy + h, cz), (cx - h, cy + h, cz)]
    else:
        f = [(cx, cy - h, cz - h), (cx, cy + h, cz - h), (cx, cy + h, cz + h), (cx, cy - h, cz + h)]
    return f[::-1] if flip else f
