"""Albedo and emission of a mesh's faces from its bound materials (or displayColor)."""

from __future__ import annotations

import numpy as np
from pxr import UsdGeom, UsdShade

from ..errors import UsdradError
from .warnings import Warnings

FALLBACK_ALBEDO = 0.18


def input_value(shader, name, warn: Warnings, prim_path: str):
    """Constant value of a shader input; None when unauthored or driven by a texture."""
    inp = shader.GetInput(name)
    if not inp:
        return None
    if inp.HasConnectedSource():
        attrs = inp.GetValueProducingAttributes()
        for a in attrs:
            if UsdShade.Input.IsInput(a):
                v = a.Get()
                if v is not None:
                    return v
        warn.once("texture", prim_path,
                  f"{name} of {shader.GetPath()} is connected to a shading network; "
                  "usdrad bakes constant colours only and uses its constant value or fallback")
        return inp.Get()
    return inp.Get()


def material_colors(material, warn: Warnings, prim_path: str):
    """(albedo (3,), emitted radiance (3,)) of a bound material, or None without a surface.

    The scene stores exitance (pi times radiance); callers convert."""
    if not material:
        return None
    shader = None
    for ctx in ("", "mtlx", "ri"):
        src = material.ComputeSurfaceSource(ctx)
        if src and src[0]:
            shader = src[0]
            break
    if shader is None:
        return None
    shader = UsdShade.Shader(shader.GetPrim())
    sid = shader.GetIdAttr().Get() or ""
    if sid == "UsdPreviewSurface":
        diffuse = input_value(shader, "diffuseColor", warn, prim_path)
        emissive = input_value(shader, "emissiveColor", warn, prim_path)
        albedo = np.array(diffuse if diffuse is not None else (FALLBACK_ALBEDO,) * 3, float)
        emission = np.array(emissive if emissive is not None else (0.0, 0.0, 0.0), float)
        return albedo, emission
    if sid.startswith("ND_standard_surface"):
        base = input_value(shader, "base", warn, prim_path)
        color = input_value(shader, "base_color", warn, prim_path)
        em = input_value(shader, "emission", warn, prim_path)
        emc = input_value(shader, "emission_color", warn, prim_path)
        albedo = (1.0 if base is None else float(base)) * np.array(
            color if color is not None else (0.8, 0.8, 0.8), float)
        emission = (0.0 if em is None else float(em)) * np.array(
            emc if emc is not None else (1.0, 1.0, 1.0), float)
        return albedo, emission
    warn.once("shader", prim_path, f"surface shader {shader.GetPath()} ({sid or 'no id'}) is not "
              "UsdPreviewSurface; using displayColor or the 0.18 fallback")
    return None


def _rgb(values, bad) -> str:
    """The first offending colour of (3,) or (F, 3) ``values`` as ``(r, g, b)``."""
    v = np.atleast_2d(values)[np.flatnonzero(np.any(np.atleast_2d(bad), axis=1))[0]]
    return "(" + ", ".join(f"{float(x):.4g}" for x in v) + ")"


def check_colors(albedo, emission, where: str, path: str, prim: str):
    if not (np.all(np.isfinite(albedo)) and np.all(np.isfinite(emission))):
        raise UsdradError(f"{where}: colour is NaN or infinite", file=path, prim=prim)
    if np.any(albedo >= 1):
        raise UsdradError(f"{where}: albedo {_rgb(albedo, albedo >= 1)} lies outside [0, 1) "
                          "(rho >= 1 never converges)", file=path, prim=prim)
    if np.any(albedo < 0):
        raise UsdradError(f"{where}: albedo {_rgb(albedo, albedo < 0)} lies outside [0, 1) "
                          "(a negative reflectance)", file=path, prim=prim)
    if np.any(emission < 0):
        raise UsdradError(f"{where}: negative emission {_rgb(emission, emission < 0)}",
                          file=path, prim=prim)


def display_color(mesh, nfaces, counts, time):
    """Per-face albedo from primvars:displayColor: (F, 3) or None."""
    pv = UsdGeom.PrimvarsAPI(mesh.GetPrim()).GetPrimvar("displayColor")
    if not pv or not pv.HasAuthoredValue():
        return None
    val = pv.ComputeFlattened(time)
    if val is None or len(val) == 0:
        return None
    val = np.array(val, dtype=np.float64).reshape(-1, 3)
    interp = pv.GetInterpolation()
    if interp == UsdGeom.Tokens.constant or len(val) == 1:
        return np.repeat(val[:1], nfaces, axis=0)
    if interp == UsdGeom.Tokens.uniform and len(val) == nfaces:
        return val
    indices = np.array(mesh.GetFaceVertexIndicesAttr().Get(time), dtype=np.int64)
    offsets = np.concatenate([[0], np.cumsum(counts)])
    if interp == UsdGeom.Tokens.faceVarying and len(val) == len(indices):
        corner_vals = val
    elif len(val) > indices.max(initial=-1):
        corner_vals = val[indices]
    else:
        return None
    sums = np.add.reduceat(corner_vals, offsets[:-1], axis=0) if len(indices) else val[:0]
    return sums / np.maximum(counts, 1)[:, None]
