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


def nonfinite_op(prim, time) -> str | None:
    """The authored xformOp, of ``prim`` or an ancestor, holding a NaN or an infinity, as
    ``"xformOp:translate (0, nan, 0) on /World/lamp"``; None when every op is finite (their
    product overflowed)."""
    p = prim
    while p and not p.IsPseudoRoot():
        xf = UsdGeom.Xformable(p)
        if xf:
            for op in xf.GetOrderedXformOps():
                v = op.Get(time)
                text = str(v).lower()
                if v is not None and ("nan" in text or "inf" in text):
                    return f"{op.GetOpName()} {v} on {p.GetPath()}"
        p = p.GetParent()
    return None


def finite_transform_message(prim, time) -> str:
    """Why a prim's world transform is not finite, naming the op (see :func:`nonfinite_op`)."""
    op = nonfinite_op(prim, time)
    return ("the world transform is not finite: " + op if op else
            "the world transform overflows (its ops' product is beyond float64)")
