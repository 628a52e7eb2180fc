"""Skinned meshes (UsdSkel): the pose at the bake's time code, in world space.

A mesh bound to a skeleton is lit where the animation puts it, so its patches take the
skinned points; the writer still authors rest points (the composed stage skins them again,
with the resampled joint influences), so the bake deforms with the asset.
"""

from __future__ import annotations

import numpy as np
from pxr import Usd, UsdSkel, Vt

from .warnings import Warnings
from .xform import matrix


def skinned_points(prim, points: np.ndarray, time, ppath: str,
                   warn: Warnings) -> np.ndarray | None:
    """World-space points of a skinned mesh at ``time`` (n, 3), or None when the prim is not
    skinned (or cannot be: then a warning, and the caller bakes its rest points)."""
    binding = UsdSkel.BindingAPI(prim)
    if not binding or not prim.HasAPI(UsdSkel.BindingAPI):
        return None
    root = UsdSkel.Root.Find(prim)
    if not root:
        return None
    cache = UsdSkel.Cache()
    cache.Populate(root, Usd.TraverseInstanceProxies())
    query = cache.GetSkinningQuery(prim)
    if not query or not query.HasJointInfluences():
        return None
    skel = binding.GetInheritedSkeleton()
    if not skel:
        warn.once("skin", ppath, "mesh has joint influences but no skeleton; baked at its "
                  "rest points")
        return None
    skel_query = cache.GetSkelQuery(skel)
    n_joints = len(query.GetJointOrder() or skel_query.GetJointOrder())
    idx = query.GetJointIndicesPrimvar().Get(time) if query.GetJointIndicesPrimvar() else None
    if idx is not None and len(idx) and (max(idx) >= n_joints or min(idx) < 0):
        warn.once("skin", ppath, f"skel:jointIndices reach joint {int(max(idx))} but the "
                  f"skeleton has {n_joints} joints; baked at its rest points")
        return None
    xforms = skel_query.ComputeSkinningTransforms(time)
    if xforms is None:
        warn.once("skin", ppath, "the skeleton's pose cannot be computed; baked at its rest "
                  "points")
        return None
    pts = Vt.Vec3fArray.FromNumpy(np.ascontiguousarray(points, np.float32))
    if not query.ComputeSkinnedPoints(xforms, pts, time):
        warn.once("skin", ppath, "UsdSkel could not skin the mesh (influences do not match "
                  "its points); baked at its rest points")
        return None
    skinned = np.asarray(pts, np.float64)
    to_world = matrix(skel.ComputeLocalToWorldTransform(time))
    return skinned @ to_world[:3, :3] + to_world[3, :3]
