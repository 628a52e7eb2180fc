"""UsdLux DomeLight and DomeLight_1: their environment texture, its format, and their frame.

A textured dome becomes a :class:`usdrad.scene.DomeLight` holding a latlong radiance map
(H, W, 3) and the rotation from the light's space to the world's. UsdLux follows OpenEXR's
latlong convention: the top row is latitude +pi/2 (the light's +Y pole), the first column
longitude +pi, longitude 0 along +Z and +pi/2 along +X; the light's transform rotates the
dome. ``DomeLight_1``'s ``poleAxis`` turns the pole: ``Y`` keeps it, ``Z`` turns +Y to +Z
(a quarter turn about X, so the map's longitude 0 faces -Y), ``scene`` (the fallback) takes
the stage's up axis.
"""

from __future__ import annotations

import numpy as np
from pxr import Sdf, UsdGeom, UsdLux

from ..errors import UsdradError
from ..scene import DomeLight
from .images import linearize, read_image, resolve_in_layer
from .xform import matrix

#: Formats read as a latlong map (``automatic`` only where the image is 2:1).
LATLONG = "latlong"
#: Formats UsdLux names that usdrad refuses (with one error naming the light).
UNSUPPORTED_FORMATS = ("mirroredBall", "angular", "cubeMapVerticalCross")

#: Largest map kept (rows, columns): a bigger one is averaged down to fit (its power, the
#: integral of radiance over solid angle, unchanged), with a warning. 2048 x 1024 texels
#: resolve a 0.18 degree sun; its sampling tables stay under 100 MB.
MAX_MAP = (1024, 2048)

#: Light space to world for a pole along +Z (row vectors): +Y -> +Z, +Z -> -Y.
POLE_Z = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])


def is_dome(prim) -> bool:
    """Whether ``prim`` is a DomeLight or a DomeLight_1."""
    return prim.IsA(UsdLux.DomeLight) or prim.IsA(UsdLux.DomeLight_1)


def dome_frame(prim, time) -> np.ndarray:
    """Rotation (3, 3) from the dome's light space to world (row vectors), with the scale
    and shear of its transform removed (the nearest orthogonal matrix) and ``poleAxis``
    applied before it."""
    m = matrix(UsdGeom.Xformable(prim).ComputeLocalToWorldTransform(time))[:3, :3]
    if not np.all(np.isfinite(m)) or abs(np.linalg.det(m)) < 1e-300:
        m = np.eye(3)
    u, _, vt = np.linalg.svd(m)
    rot = u @ vt
    if prim.IsA(UsdLux.DomeLight_1):
        pole = UsdLux.DomeLight_1(prim).GetPoleAxisAttr().Get(time) or "scene"
        if pole == "scene":
            pole = UsdGeom.GetStageUpAxis(prim.GetStage())
        if pole == "Z":
            rot = POLE_Z @ rot
    return rot


def _texture_attr(prim):
    if prim.IsA(UsdLux.DomeLight_1):
        d = UsdLux.DomeLight_1(prim)
    else:
        d = UsdLux.DomeLight(prim)
    return d.GetTextureFileAttr(), d.GetTextureFormatAttr()


def _authoring_layer(attr):
    for spec in attr.GetPropertyStack():
        if spec.HasDefaultValue() or spec.layer.ListTimeSamplesForPath(spec.path):
            return spec.layer
    return None


def shrink_map(img: np.ndarray, rows: int, cols: int) -> np.ndarray:
    """A latlong map (H, W, 3) averaged down to (rows, cols, 3), exactly: each new texel is
    the integral of the piecewise-constant source over its own patch of the sphere divided by
    that patch's solid angle (columns by overlap length, rows by overlap in cos theta), so
    ``int L dw`` over any union of new texels is the source's."""
    h, w = img.shape[:2]

    def integrate(cum, vals, edges_src, edges_dst, axis):
        # cumulative integral at the destination edges: linear within a source cell
        n = vals.shape[axis]
        pos = np.clip(np.searchsorted(edges_src, edges_dst, side="right") - 1, 0, n - 1)
        frac = (edges_dst - edges_src[pos]) / (edges_src[pos + 1] - edges_src[pos])
        shape = [1] * vals.ndim
        shape[axis] = -1
        return np.take(cum, pos, axis=axis) + frac.reshape(shape) * np.take(vals, pos, axis=axis)

    # columns: overlap length (texel units)
    cum = np.concatenate([np.zeros((h, 1, 3)), np.cumsum(img, axis=1)], axis=1)
    xe = np.linspace(0.0, w, cols + 1)
    c = np.diff(integrate(cum, img, np.arange(w + 1.0), xe, 1), axis=1) / (w / cols)
    # rows: overlap in -cos(theta) (increasing from the pole), i.e. in solid angle
    ue = -np.cos(np.linspace(0.0, np.pi, h + 1))
    dw = np.diff(ue)
    cw = c * dw[:, None, None]
    cum = np.concatenate([np.zeros((1, cols, 3)), np.cumsum(cw, axis=0)], axis=0)
    te = -np.cos(np.linspace(0.0, np.pi, rows + 1))
    out = np.diff(integrate(cum, cw, ue, te, 0), axis=0) / np.diff(te)[:, None, None]
    return out


def read_dome(prim, path: str, time, scale: np.ndarray, warn=None) -> DomeLight:
    """The dome light of ``prim``: constant ``scale`` (3,) radiance without a texture, else
    its latlong map times ``scale``.

    Raises
    ------
    UsdradError
        For a texture that cannot be read (naming the light and the file), or a format
        usdrad does not read.
    """
    ppath = str(prim.GetPath())
    file_attr, format_attr = _texture_attr(prim)
    asset = file_attr.Get(time) if file_attr else None
    authored = asset.path if isinstance(asset, Sdf.AssetPath) else str(asset or "")
    if not authored:
        return DomeLight(ppath, scale)
    fmt = str(format_attr.Get(time) or "automatic") if format_attr else "automatic"
    if fmt in UNSUPPORTED_FORMATS:
        raise UsdradError(f"DomeLight inputs:texture:format {fmt!r} is not supported (usdrad "
                          f"reads latlong maps; convert {authored!r} to a 2:1 latlong image)",
                          file=path, prim=ppath)
    if fmt not in ("automatic", LATLONG):
        raise UsdradError(f"DomeLight inputs:texture:format {fmt!r} is not a UsdLux format",
                          file=path, prim=ppath)
    resolved = asset.resolvedPath if isinstance(asset, Sdf.AssetPath) else ""
    if not resolved:
        resolved = resolve_in_layer(authored, _authoring_layer(file_attr))
    if not resolved:
        raise UsdradError(f"DomeLight texture {authored!r} cannot be read (file not found)",
                          file=path, prim=ppath)
    img, why = read_image(resolved)
    if img is None:
        raise UsdradError(f"DomeLight texture {authored!r} cannot be read: {why}", file=path,
                          prim=ppath)
    pixels, _ = linearize(img, "auto")
    h, w = pixels.shape[:2]
    if fmt == "automatic" and w != 2 * h:
        raise UsdradError(f"DomeLight texture {authored!r} is {w} x {h}: inputs:texture:format "
                          "'automatic' reads only 2:1 latlong maps (author 'latlong' to read "
                          "it as one anyway)", file=path, prim=ppath)
    rgb = np.asarray(pixels[..., :3], np.float64)
    if not np.all(np.isfinite(rgb)) or np.any(rgb < 0):
        raise UsdradError(f"DomeLight texture {authored!r} holds negative, infinite or NaN "
                          "texels", file=path, prim=ppath)
    if h > MAX_MAP[0] or w > MAX_MAP[1]:
        rows, cols = min(h, MAX_MAP[0]), min(w, MAX_MAP[1])
        rgb = shrink_map(rgb, rows, cols)
        if warn is not None:
            warn.once("dome-size", ppath, f"DomeLight texture {authored!r} is {w} x {h}: "
                      f"averaged down to {cols} x {rows} (its power unchanged)")
    image = np.ascontiguousarray(rgb * np.asarray(scale, np.float64))
    return DomeLight(ppath, np.asarray(scale, np.float64), image, dome_frame(prim, time),
                     authored)


def dome_power(light: DomeLight) -> float:
    """Luminance the dome sends through a unit area from all directions: max-channel
    ``int L dw`` (0: it lights nothing)."""
    if not light.textured:
        return float(np.max(light.radiance)) * 4 * np.pi
    h, w = light.image.shape[:2]
    edges = np.cos(np.linspace(0.0, np.pi, h + 1))
    solid = (edges[:-1] - edges[1:]) * (2 * np.pi / w)        # (H,) per texel of each row
    return float(np.max(np.einsum("hwc,h->c", light.image, solid)))
