"""Stages written on the fly: quad/triangle meshes with UsdPreviewSurface materials."""

from __future__ import annotations

import math
import os

import numpy as np

STAGES = os.path.join(os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))),
                      "stages")


def diffuse_material(stage, prim, albedo, path="/World/Looks/m"):
    """A UsdPreviewSurface of diffuse ``albedo`` (3,) at ``path``, bound to ``prim``: its
    shader, for more inputs."""
    from pxr import Gf, Sdf, UsdShade

    mat = UsdShade.Material.Define(stage, path)
    sh = UsdShade.Shader.Define(stage, f"{path}/s")
    sh.CreateIdAttr("UsdPreviewSurface")
    sh.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).Set(
        Gf.Vec3f(*map(float, albedo)))
    mat.CreateSurfaceOutput().ConnectToSource(sh.ConnectableAPI(), "surface")
    UsdShade.MaterialBindingAPI.Apply(prim).Bind(mat)
    return sh


def write_stage(path, meshes, lights=(), mpu=1.0, up="Y"):
    """Write a stage of quad/triangle meshes with UsdPreviewSurface materials.

    Parameters
    ----------
    meshes : list of dict
        ``name``, ``faces`` (list of corner lists), ``albedo`` (3,), optional ``emission``
        (radiance, 3), ``orientation``; textures: ``st`` (one (s, t) per face corner, a
        faceVarying ``primvars:st``) and ``textures``, a dict from the input name
        (``diffuseColor``, ``emissiveColor``, ``opacity``) to the UsdUVTexture's settings
        (``file``, optional ``output`` (default rgb, or r for opacity), ``wrapS``,
        ``wrapT``, ``sourceColorSpace``, ``scale``, ``bias``, ``fallback``, ``varname``,
        ``transform`` (rotation, scale (2,), translation (2,))); ``opacityThreshold``.
    lights : list of callables ``f(stage)`` authoring UsdLux prims.
    """
    from pxr import Gf, Sdf, Usd, UsdGeom, Vt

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
        sh = diffuse_material(stage, mesh.GetPrim(), m["albedo"], f"/World/Looks/m{i}")
        if "emission" in m:
            sh.CreateInput("emissiveColor", Sdf.ValueTypeNames.Color3f).Set(
                Gf.Vec3f(*m["emission"]))
        if "st" in m:
            pv = UsdGeom.PrimvarsAPI(mesh.GetPrim()).CreatePrimvar(
                "st", Sdf.ValueTypeNames.TexCoord2fArray, UsdGeom.Tokens.faceVarying)
            pv.Set(Vt.Vec2fArray([Gf.Vec2f(*map(float, v)) for v in m["st"]]))
        if "opacityThreshold" in m:
            sh.CreateInput("opacityThreshold", Sdf.ValueTypeNames.Float).Set(
                float(m["opacityThreshold"]))
        for name, tex in m.get("textures", {}).items():
            _texture(stage, sh, f"/World/Looks/m{i}", name, tex)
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


def _texture(stage, surface, root, name, tex):
    """A UsdUVTexture (reading st through a UsdPrimvarReader_float2) feeding ``name``."""
    from pxr import Gf, Sdf, UsdShade

    t = Sdf.ValueTypeNames
    node = UsdShade.Shader.Define(stage, f"{root}/{name}Texture")
    node.CreateIdAttr("UsdUVTexture")
    node.CreateInput("file", t.Asset).Set(tex["file"])
    for key, typ in (("wrapS", t.Token), ("wrapT", t.Token), ("sourceColorSpace", t.Token)):
        if key in tex:
            node.CreateInput(key, typ).Set(tex[key])
    for key in ("scale", "bias", "fallback"):
        if key in tex:
            node.CreateInput(key, t.Float4).Set(Gf.Vec4f(*map(float, tex[key])))
    if tex.get("st", True):
        reader = UsdShade.Shader.Define(stage, f"{root}/{name}Reader")
        reader.CreateIdAttr("UsdPrimvarReader_float2")
        reader.CreateInput("varname", t.Token if tex.get("token") else t.String).Set(
            tex.get("varname", "st"))
        st_out = reader.CreateOutput("result", t.Float2)
        if "transform" in tex:
            rot, sc, tr = tex["transform"]
            x = UsdShade.Shader.Define(stage, f"{root}/{name}Transform")
            x.CreateIdAttr("UsdTransform2d")
            x.CreateInput("in", t.Float2).ConnectToSource(st_out)
            x.CreateInput("rotation", t.Float).Set(float(rot))
            x.CreateInput("scale", t.Float2).Set(Gf.Vec2f(*map(float, sc)))
            x.CreateInput("translation", t.Float2).Set(Gf.Vec2f(*map(float, tr)))
            st_out = x.CreateOutput("result", t.Float2)
        node.CreateInput("st", t.Float2).ConnectToSource(st_out)
    output = tex.get("output", "r" if name == "opacity" else "rgb")
    out = node.CreateOutput(output, t.Float if output in "rgba" and len(output) == 1
                            else t.Float3)
    typ = t.Float if name == "opacity" else t.Color3f
    surface.CreateInput(name, typ).ConnectToSource(out)


def write_image(path, pixels, bits=8):
    """Write ``pixels`` (H, W, C) in [0, 1] (row 0 = top) with OpenImageIO: 8-bit PNG by
    default, float for ``bits=32`` (EXR)."""
    import OpenImageIO as oiio

    pixels = np.asarray(pixels, np.float32)
    if pixels.ndim == 2:
        pixels = pixels[..., None]
    h, w, c = pixels.shape
    fmt = oiio.UINT8 if bits == 8 else oiio.FLOAT
    spec = oiio.ImageSpec(w, h, c, fmt)
    out = oiio.ImageOutput.create(str(path))
    out.open(str(path), spec)
    out.write_image(pixels if bits != 8 else np.round(np.clip(pixels, 0, 1) * 255).astype(
        np.uint8))
    out.close()
    return str(path)


def implicit_stage(path, type_name, albedo=0.5, dome=1.0, translate=(0.3, -0.2, 0.1),
                   **attrs):
    """One implicit prim ``/World/shape`` (``attrs``: its parameters) of diffuse ``albedo``
    under a white DomeLight of radiance ``dome`` (Z up, metres)."""
    from pxr import Gf, Usd, UsdGeom, UsdLux

    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageUpAxis(stage, "Z")
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    world = UsdGeom.Xform.Define(stage, "/World")
    stage.SetDefaultPrim(world.GetPrim())
    prim = stage.DefinePrim("/World/shape", type_name)
    for k, v in attrs.items():
        prim.GetAttribute(k).Set(v)
    UsdGeom.Xformable(prim).AddTranslateOp().Set(Gf.Vec3d(*translate))
    diffuse_material(stage, prim, [albedo] * 3)
    UsdLux.DomeLight.Define(stage, "/World/Sky").CreateIntensityAttr(float(dome))
    stage.GetRootLayer().Save()
    return str(path)


def composed(bake, source):
    """``subLayers = [bake, source]`` as a stage."""
    from pxr import Sdf, Usd

    root = Sdf.Layer.CreateAnonymous("compose.usda")
    root.subLayerPaths = [str(bake), str(source)]
    return Usd.Stage.Open(root)


def prim_means(r, names, root="/World"):
    """Plain (unweighted) mean B (channel 0) of each named prim's elements in a bake result ``r``, with
    the standard error of that mean: ``{name: (mean, stderr)}``."""
    out = {}
    prims = [i.path for i in r.scene.prims]
    for n in names:
        rows = np.flatnonzero(r.scene.prim[r.elements.patch] == prims.index(f"{root}/{n}"))
        v, e = r.field.values[rows, 0], r.field.stderr[rows, 0]
        out[n] = (v.mean(), math.sqrt(np.sum(e**2)) / rows.size)
    return out
