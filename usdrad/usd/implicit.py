"""UsdGeom's implicit prims (Sphere, Cube, Cylinder, Cone, Capsule, their ``_1`` variants,
Plane) read as exact (u,v) patches (:mod:`usdrad.surface.shapes`).

The parameters are checked (a radius, height, size, width or length must be finite and
positive) and honoured with ``axis``; the authored ``extent`` is compared with the shape's
own bounds. The writer authors each as a Mesh (a stronger ``def Mesh`` wins the prim's type)
with points on the exact surface.
"""

from __future__ import annotations

import math

import numpy as np
from pxr import UsdGeom, UsdShade

from ..errors import UsdradError
from ..scene import QUAD, SHAPE, PrimInfo
from ..surface import shapes
from .materials import FALLBACK_ALBEDO, check_colors
from .mesh_prims import Builder
from .shading import Shading
from .warnings import Warnings
from .xform import matrix, xform_points, xform_varying

#: The implicit prim types usdrad bakes.
TYPES = ("Sphere", "Cube", "Cylinder", "Cylinder_1", "Cone", "Capsule", "Capsule_1", "Plane")


def is_implicit(prim) -> bool:
    return prim.GetTypeName() in TYPES


def _param(prim, name: str, time, path: str, ppath: str, allow_zero: bool = False) -> float:
    attr = prim.GetAttribute(name)
    v = attr.Get(time) if attr else None
    if v is None:
        raise UsdradError(f"{name} has no value", file=path, prim=ppath)
    v = float(v)
    if not math.isfinite(v) or v < 0 or (v == 0 and not allow_zero):
        raise UsdradError(f"{name} must be a finite positive number, got {v!r}", file=path,
                          prim=ppath)
    return v


def _axis(prim, time, path: str, ppath: str) -> str:
    attr = prim.GetAttribute("axis")
    a = str(attr.Get(time)) if attr and attr.Get(time) is not None else "Z"
    if a not in ("X", "Y", "Z"):
        raise UsdradError(f"axis must be X, Y or Z, got {a!r}", file=path, prim=ppath)
    return a


def shape_patches(prim, time, path: str, ppath: str) -> shapes.ShapePatches:
    """The prim's patches in its own space."""
    t = prim.GetTypeName()

    def p(name, allow_zero=False):
        return _param(prim, name, time, path, ppath, allow_zero)

    if t == "Sphere":
        return shapes.sphere(p("radius"))
    if t == "Cube":
        return shapes.box_patches(p("size"))
    if t == "Plane":
        return shapes.plane_patches(p("width"), p("length"), _axis(prim, time, path, ppath))
    axis = _axis(prim, time, path, ppath)
    if t == "Cylinder":
        r = p("radius")
        return shapes.cylinder(r, r, p("height"), axis)
    if t == "Cylinder_1":
        r0, r1 = p("radiusBottom", True), p("radiusTop", True)
        if r0 == 0 and r1 == 0:
            raise UsdradError("radiusBottom and radiusTop are both 0", file=path, prim=ppath)
        return shapes.cylinder(r0, r1, p("height"), axis)
    if t == "Cone":
        return shapes.cylinder(p("radius"), 0.0, p("height"), axis)
    if t == "Capsule":
        return shapes.capsule(p("radius"), p("height"), axis)
    r0, r1 = p("radiusBottom"), p("radiusTop")
    if r0 != r1:
        raise _Unsupported("Capsule_1 with radiusTop != radiusBottom (caps that are not "
                           "hemispheres) is not supported")
    return shapes.capsule(r0, p("height"), axis)


class _Unsupported(Exception):
    pass


def read_implicit(b: Builder, prim, path: str, time, warn: Warnings, bake: bool,
                  instance_root: str | None, xform: np.ndarray | None = None,
                  out_path: str | None = None, settings: dict | None = None) -> None:
    """Patches of one implicit prim (``xform``/``out_path`` as for ``read_mesh``)."""
    ppath = out_path or str(prim.GetPath())
    try:
        sp = shape_patches(prim, time, path, ppath)
    except _Unsupported as exc:
        warn.once(f"gprim:{prim.GetTypeName()}", ppath, f"{exc}; skipped")
        return
    m = matrix(UsdGeom.Xformable(prim).ComputeLocalToWorldTransform(time)) if xform is None \
        else xform
    if xform is None and xform_varying(prim):
        warn.once("animated", ppath, "transform is time-varying; baking at one time code (the "
                  "bake layer's values win over the animation)")
    _check_extent(prim, time, sp, warn, ppath)
    n = sp.kind.size
    albedo = np.full((n, 3), FALLBACK_ALBEDO)
    emission = np.zeros((n, 3))
    gprim = UsdGeom.Gprim(prim)
    disp = _display_color(gprim, time)
    if disp is not None:
        albedo[:] = disp
    mat = UsdShade.MaterialBindingAPI(prim).ComputeBoundMaterial()[0]
    if b.shading is None:
        b.shading = Shading(path)
    colors = b.shading.material(mat, warn, ppath)
    if colors is not None:
        check_colors(colors.albedo.constant, colors.emission.constant / np.pi,
                     f"material {mat.GetPath()}", path, ppath)
        albedo[:], emission[:] = colors.albedo.constant, colors.emission.constant
        if colors.textured:
            warn.once("implicit-texture", ppath, f"material {mat.GetPath()} reads a texture; "
                      "implicit prims have no texture coordinates, so its mean is used")
    elif disp is not None:
        check_colors(albedo, emission, "primvars:displayColor", path, ppath)
    sign = 1.0 if gprim.GetOrientationAttr().Get(time) != UsdGeom.Tokens.leftHanded else -1.0
    if np.linalg.det(m[:3, :3]) < 0:
        sign = -sign
    if sign < 0:
        warn.once("implicit-inside", ppath, "the prim faces inwards (leftHanded or mirrored); "
                  "baked on its inner side")
    corners_w = xform_points(sp.corners.reshape(-1, 3), m).reshape(-1, 4, 3)
    prim_index = len(b.prims)
    s0 = b.n_shapes
    rows = np.where(sp.curved, s0 + np.cumsum(sp.curved) - 1, 0)
    b.add(kind=sp.kind.astype(np.int8), corners=corners_w, corners_local=sp.corners,
          sign=np.full(n, sign), albedo=albedo, emission=emission,
          prim=np.full(n, prim_index), face=np.arange(n), points=sp.points,
          fvert=np.full((n, 4), -1, np.int64), group=sp.piece + b.group_base,
          surface=np.where(sp.curved, SHAPE, 0).astype(np.int8),
          surface_ref=rows.astype(np.int64))
    b.group_base += int(sp.piece.max()) + 1
    k = int(sp.curved.sum())
    b.curved["shape"].append(sp.params[sp.curved])
    b.curved["shape_xform"].append(np.repeat(m[None], k, axis=0))
    b.curved["hull"].append(xform_points(_bounds_points(sp), m))
    double_sided = bool(gprim.GetDoubleSidedAttr().Get(time))
    b.prims.append(PrimInfo(ppath, bake=bake, instance_root=instance_root,
                            double_sided=double_sided,
                            settings=dict(settings or {}, implicit=prim.GetTypeName()), xform=m))


def _display_color(gprim, time) -> np.ndarray | None:
    """An implicit prim's displayColor: its first value (it has no faces to vary over)."""
    pv = gprim.GetDisplayColorPrimvar()
    if not pv or not pv.HasAuthoredValue():
        return None
    val = pv.ComputeFlattened(time)
    return np.array(val[0], np.float64) if val is not None and len(val) else None


def _bounds_points(sp: shapes.ShapePatches) -> np.ndarray:
    """Corners of the shape's exact bounding box in its own space (8, 3)."""
    lo, hi = _exact_bounds(sp)
    return np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1])
                     for z in (lo[2], hi[2])])


def _exact_bounds(sp: shapes.ShapePatches):
    """The shape's bounds from a dense sampling of its patches (the exact extremes of a
    sphere, cylinder or cone lie on its patches' edges or centres, which the grid holds)."""
    g = np.linspace(0.0, 1.0, 9)
    u, v = np.meshgrid(g, g, indexing="ij")
    uv = np.stack([u.ravel(), v.ravel()], 1)
    pts = [sp.corners.reshape(-1, 3)]
    curved = np.flatnonzero(sp.curved)
    for i in curved:
        q = uv if sp.kind[i] == QUAD else uv[uv.sum(axis=1) <= 1.0]
        x, _, _ = shapes.evaluate_shapes(np.zeros(len(q), np.int64), q, sp.params[i:i + 1],
                                         np.eye(4)[None], world=False)
        pts.append(x)
    pts = np.concatenate(pts)
    return pts.min(axis=0), pts.max(axis=0)


def _check_extent(prim, time, sp: shapes.ShapePatches, warn: Warnings, ppath: str) -> None:
    attr = UsdGeom.Boundable(prim).GetExtentAttr()
    if not attr or not attr.HasAuthoredValue():
        return
    ext = np.array(attr.Get(time) or [], np.float64).reshape(-1, 3)
    if ext.shape[0] != 2:
        return
    lo, hi = _exact_bounds(sp)
    size = max(float(np.max(hi - lo)), 1e-300)
    if np.any(ext[0] > lo + 1e-3 * size) or np.any(ext[1] < hi - 1e-3 * size):
        warn.once("extent", ppath, f"authored extent {ext.tolist()} does not hold the "
                  f"{prim.GetTypeName()} its parameters define ({lo.tolist()} to "
                  f"{hi.tolist()}); the parameters are baked and the extent rewritten")
