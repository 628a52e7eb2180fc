"""Colour checks and per-face colour primvars (displayColor); shading networks are read by
:mod:`usdrad.usd.shading`."""

from __future__ import annotations

import numpy as np
from pxr import UsdGeom

from ..errors import UsdradError

FALLBACK_ALBEDO = 0.18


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


def display_color(mesh, nfaces, counts, time, name: str = "displayColor"):
    """Per-face albedo from a colour primvar (``primvars:displayColor``, or the one a
    UsdPrimvarReader_float3 names): (F, 3) or None."""
    pv = UsdGeom.PrimvarsAPI(mesh.GetPrim()).GetPrimvar(name)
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
