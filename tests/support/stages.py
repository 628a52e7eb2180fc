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


def implicit_stage(path, type_name, albedo=0.5, dome=1.0, translate=(0.3, -0.2, 0.1),
                   **attrs):
    """One implicit prim ``/World/shape`` (``attrs``: its parameters) of diffuse ``albedo``
    under a white DomeLight of radiance ``dome`` (Z up, metres)."""
    from pxr import Gf, Sdf, Usd, UsdGeom, UsdLux, UsdShade

    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageUpAxis(stage, "Z")
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    world = UsdGeom.Xform.Define(stage, "/World")
    stage.SetDefaultPrim(world.GetPrim())
    prim = stage.DefinePrim("/World/shape", type_name)
    for k, v in attrs.items():
        prim.GetAttribute(k).Set(v)
    UsdGeom.Xformable(prim).AddTranslateOp().Set(Gf.Vec3d(*translate))
    mat = UsdShade.Material.Define(stage, "/World/Looks/m")
    sh = UsdShade.Shader.Define(stage, "/World/Looks/m/s")
    sh.CreateIdAttr("UsdPreviewSurface")
    sh.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).Set(Gf.Vec3f(albedo, albedo,
                                                                            albedo))
    mat.CreateSurfaceOutput().ConnectToSource(sh.ConnectableAPI(), "surface")
    UsdShade.MaterialBindingAPI.Apply(prim).Bind(mat)
    UsdLux.DomeLight.Define(stage, "/World/Sky").CreateIntensityAttr(float(dome))
    stage.GetRootLayer().Save()
    return str(path)


def composed(bake, source):
    """``subLayers = [bake, source]`` as a stage."""
    from pxr import Sdf, Usd

    root = Sdf.Layer.CreateAnonymous("compose.usda")
    root.subLayerPaths = [str(bake), str(source)]
    return Usd.Stage.Open(root)
