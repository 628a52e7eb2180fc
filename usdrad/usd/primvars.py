"""Checks of a mesh's primvars before the bake: arrays that do not fit their interpolation
and element size are named once (the writer blocks them instead of writing garbage)."""

from __future__ import annotations

from pxr import UsdGeom

from .warnings import Warnings


def check_primvars(mesh: UsdGeom.Mesh, time, n_points: int, n_faces: int, n_corners: int,
                   warn: Warnings, prim: str) -> None:
    """Warn about each primvar whose array does not hold ``elementSize`` values per point,
    face or face corner (as its interpolation says)."""
    expected = {UsdGeom.Tokens.vertex: (n_points, "points"),
                UsdGeom.Tokens.varying: (n_points, "points"),
                UsdGeom.Tokens.faceVarying: (n_corners, "face corners"),
                UsdGeom.Tokens.uniform: (n_faces, "faces")}
    for pv in UsdGeom.PrimvarsAPI(mesh.GetPrim()).GetPrimvars():
        interp = pv.GetInterpolation()
        if interp not in expected or not pv.HasAuthoredValue():
            continue
        val = pv.ComputeFlattened(time)
        if val is None:
            continue
        k = max(int(pv.GetElementSize()), 1)
        count, what = expected[interp]
        if len(val) != k * count:
            odd = f", not a multiple of {k}" if len(val) % k else ""
            warn.once(f"primvar-size:{pv.GetPrimvarName()}", prim,
                      f"primvars:{pv.GetPrimvarName()} has {len(val)} values{odd} but "
                      f"elementSize {k} over {count} {what} ({interp}) needs {k * count}; "
                      "blocked in the bake layer")
