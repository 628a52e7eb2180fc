"""Transforms of prims as numpy matrices (Gf's row-vector convention)."""

from __future__ import annotations

import numpy as np
from pxr import UsdGeom


def matrix(gf) -> np.ndarray:
    return np.array(gf, dtype=np.float64).reshape(4, 4)


def xform_points(p: np.ndarray, m: np.ndarray) -> np.ndarray:
    """Row-vector convention of Gf: ``[p, 1] @ M``."""
    return p @ m[:3, :3] + m[3, :3]


def xform_dirs(d: np.ndarray, m: np.ndarray) -> np.ndarray:
    return d @ m[:3, :3]


def xform_varying(prim) -> bool:
    """Whether the prim's world transform may change over time (its ancestors' included)."""
    while prim and not prim.IsPseudoRoot():
        xf = UsdGeom.Xformable(prim)
        if xf:
            if xf.TransformMightBeTimeVarying():
                return True
            if xf.GetResetXformStack():
                return False
        prim = prim.GetParent()
    return False


def instance_root(prim) -> str | None:
    """Path of the instance an instance proxy belongs to (None for ordinary prims)."""
    if not prim.IsInstanceProxy():
        return None
    anc = prim.GetParent()
    while anc and not anc.IsInstance():
        anc = anc.GetParent()
    return str(anc.GetPath()) if anc else None
