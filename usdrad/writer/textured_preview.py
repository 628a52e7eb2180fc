"""The irradiance x texture form of the preview variant, for textured bakes (pxr stays here).

A bake of textured materials can carry ``primvars:irradiance``: the irradiance ``E_i`` (flux
per area arriving at the surface, W/m^2) laid out like ``primvars:radiosity``. A Lambertian
surface of albedo ``rho(x)`` and emitted radiosity ``E`` then has radiance
``L(x) = (E + rho(x) E_i(x)) / pi``: the albedo texture can be multiplied in by the viewer at
texel resolution, sharper than the bake's elements. When a baked mesh carries that primvar
and its material's ``diffuseColor`` comes from a ``UsdUVTexture``, the preview variant set
gets a third variant, ``textured``, in which the mesh's preview material computes

    emissiveColor = (texture(st) * scale + bias) * usdradIrradiance + the material's emissiveColor

with ``primvars:usdradIrradiance = primvars:irradiance / pi`` (``emissiveColor`` is already
radiance). UsdPreviewSurface has no
multiply, so that network is MaterialX (``outputs:mtlx:surface``, nodes
``ND_image_color3``, ``ND_multiply_color3``, ``ND_add_color3``, ``ND_geompropvalue_*`` and
``ND_UsdPreviewSurface_surfaceshader``), read by MaterialX-capable Hydra renderers. The same
material's universal ``outputs:surface`` is the exact B/pi emission of the ``radiosity``
variant, so readers without MaterialX (Blender 5.0 imports a MaterialX-only material empty)
still show the bake exactly.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass

import numpy as np
from pxr import Gf, Sdf, UsdGeom, UsdShade, Vt

#: The irradiance primvar of a textured bake.
IRRADIANCE_PRIMVAR = "irradiance"
#: What the textured form reads: irradiance / pi.
IRRADIANCE_RADIANCE_PRIMVAR = "usdradIrradiance"
#: UsdUVTexture ``sourceColorSpace`` -> MaterialX colour space of the image's file.
COLOR_SPACES = {"sRGB": "srgb_texture", "raw": "raw"}


@dataclass(frozen=True)
class DiffuseTexture:
    """The texture a material's ``diffuseColor`` reads.

    Attributes
    ----------
    file : str
        Resolved path of the image (the source layer's relative path would not resolve from
        the bake layer).
    st : str
        Primvar of its texture coordinates.
    scale, bias : (4,) tuple of float
        UsdUVTexture's ``scale`` and ``bias`` (the output is texel * scale + bias).
    color_space : str
        UsdUVTexture's ``sourceColorSpace`` (``auto``, ``sRGB``, ``raw``).
    emission : (3,) tuple of float
        The material's ``emissiveColor`` (radiance).
    """

    file: str
    st: str
    scale: tuple
    bias: tuple
    color_space: str
    emission: tuple


def _value(shader, name, default):
    inp = shader.GetInput(name)
    v = inp.Get() if inp else None
    return default if v is None else v


def diffuse_texture(mesh_prim) -> DiffuseTexture | None:
    """The texture behind the ``diffuseColor`` of the UsdPreviewSurface bound to the mesh
    itself (None when the colour is not a texture, the texture has no file, or the mesh has
    no such material)."""
    mat = UsdShade.MaterialBindingAPI(mesh_prim).ComputeBoundMaterial()[0]
    surf = mat.ComputeSurfaceSource()[0] if mat else None
    if not surf or surf.GetIdAttr().Get() != "UsdPreviewSurface":
        return None
    diffuse = surf.GetInput("diffuseColor")
    sources = diffuse.GetConnectedSources()[0] if diffuse else []
    tex = UsdShade.Shader(sources[0].source.GetPrim()) if sources else None
    if not tex or tex.GetIdAttr().Get() != "UsdUVTexture":
        return None
    asset = _value(tex, "file", None)
    path = asset.resolvedPath if asset is not None else ""
    if not path:
        return None
    st = "st"
    st_in = tex.GetInput("st")
    st_src = st_in.GetConnectedSources()[0] if st_in else []
    if st_src:
        reader = UsdShade.Shader(st_src[0].source.GetPrim())
        st = str(_value(reader, "varname", "st"))
    emission = _value(surf, "emissiveColor", Gf.Vec3f(0, 0, 0))
    return DiffuseTexture(os.path.abspath(path), st,
                          tuple(float(x) for x in _value(tex, "scale", Gf.Vec4f(1, 1, 1, 1))),
                          tuple(float(x) for x in _value(tex, "bias", Gf.Vec4f(0, 0, 0, 0))),
                          str(_value(tex, "sourceColorSpace", "auto")),
                          tuple(float(x) for x in emission))


def has_irradiance(prim) -> bool:
    pv = UsdGeom.PrimvarsAPI(prim).GetPrimvar(IRRADIANCE_PRIMVAR)
    return bool(pv) and pv.HasValue()


def author_irradiance(prim) -> None:
    """``primvars:usdradIrradiance = primvars:irradiance / pi`` (same interpolation; the
    irradiance may be a color3f[] or a float[] of element size 3)."""
    api = UsdGeom.PrimvarsAPI(prim)
    irr = api.GetPrimvar(IRRADIANCE_PRIMVAR)
    values = (np.asarray(irr.Get(), np.float64).reshape(-1, 3) / math.pi).astype(np.float32)
    api.CreatePrimvar(IRRADIANCE_RADIANCE_PRIMVAR, Sdf.ValueTypeNames.Color3fArray,
                      irr.GetInterpolation()).Set(Vt.Vec3fArray.FromNumpy(values))


def _node(stage, path: str, node_id: str, output_type):
    shader = UsdShade.Shader.Define(stage, path)
    shader.CreateIdAttr(node_id)
    return shader, shader.CreateOutput("out", output_type)


def author_mtlx_surface(stage, material, tex: DiffuseTexture, surface_inputs: dict) -> None:
    """The MaterialX network of the textured form on ``material`` (``outputs:mtlx:surface``).

    ``surface_inputs`` are the emission-only UsdPreviewSurface inputs (name -> (type,
    value)) the universal surface uses too."""
    t = Sdf.ValueTypeNames
    base = str(material.GetPath())
    st, st_out = _node(stage, base + "/MtlxSt", "ND_geompropvalue_vector2", t.Float2)
    st.CreateInput("geomprop", t.String).Set(tex.st)
    image, color = _node(stage, base + "/MtlxAlbedo", "ND_image_color3", t.Color3f)
    file_in = image.CreateInput("file", t.Asset)
    file_in.Set(Sdf.AssetPath(tex.file))
    if tex.color_space in COLOR_SPACES:
        file_in.GetAttr().SetColorSpace(COLOR_SPACES[tex.color_space])
    image.CreateInput("texcoord", t.Float2).ConnectToSource(st_out)
    if tex.scale[:3] != (1.0, 1.0, 1.0) or tex.bias[:3] != (0.0, 0.0, 0.0):
        mad, color_mad = _node(stage, base + "/MtlxScaleBias", "ND_multiply_color3", t.Color3f)
        mad.CreateInput("in1", t.Color3f).ConnectToSource(color)
        mad.CreateInput("in2", t.Color3f).Set(Gf.Vec3f(*tex.scale[:3]))
        bias, color = _node(stage, base + "/MtlxBias", "ND_add_color3", t.Color3f)
        bias.CreateInput("in1", t.Color3f).ConnectToSource(color_mad)
        bias.CreateInput("in2", t.Color3f).Set(Gf.Vec3f(*tex.bias[:3]))
    irr, irr_out = _node(stage, base + "/MtlxIrradiance", "ND_geompropvalue_color3", t.Color3f)
    irr.CreateInput("geomprop", t.String).Set(IRRADIANCE_RADIANCE_PRIMVAR)
    mul, product = _node(stage, base + "/MtlxReflected", "ND_multiply_color3", t.Color3f)
    mul.CreateInput("in1", t.Color3f).ConnectToSource(color)
    mul.CreateInput("in2", t.Color3f).ConnectToSource(irr_out)
    add, radiance = _node(stage, base + "/MtlxRadiance", "ND_add_color3", t.Color3f)
    add.CreateInput("in1", t.Color3f).ConnectToSource(product)
    add.CreateInput("in2", t.Color3f).Set(Gf.Vec3f(*tex.emission))   # emitted radiance
    surf = UsdShade.Shader.Define(stage, base + "/MtlxSurface")
    surf.CreateIdAttr("ND_UsdPreviewSurface_surfaceshader")
    for name, (type_name, value) in surface_inputs.items():
        surf.CreateInput(name, type_name).Set(value)
    surf.CreateInput("emissiveColor", t.Color3f).ConnectToSource(radiance)
    material.CreateSurfaceOutput("mtlx").ConnectToSource(
        surf.CreateOutput("out", t.Token))
