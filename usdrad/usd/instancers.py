"""PointInstancer instances: occluders by default, baked geometry with ``--expand-instancers``."""

from __future__ import annotations

import numpy as np
from pxr import Sdf, Usd, UsdGeom

from .implicit import is_implicit, read_implicit
from .mesh_prims import Builder, read_mesh
from .warnings import Warnings
from .xform import instance_root, matrix, xform_varying


def prototype_roots(stage) -> list[str]:
    """Prototype paths of every PointInstancer: read through their instancer, not as prims."""
    roots = []
    for prim in Usd.PrimRange(stage.GetPseudoRoot(), Usd.TraverseInstanceProxies()):
        if prim.IsA(UsdGeom.PointInstancer):
            roots += [str(t) for t in UsdGeom.PointInstancer(prim).GetPrototypesRel()
                      .GetForwardedTargets()]
    return roots


def prototype_meshes(root, tc) -> list:
    """Renderable meshes of a prototype (class and over prims included, as instancers use
    them); visibility and purpose are taken relative to the prototype root."""
    out = []
    it = iter(Usd.PrimRange(root, Usd.TraverseInstanceProxies(Usd.PrimIsActive & Usd.PrimIsLoaded)))
    for p in it:
        img = UsdGeom.Imageable(p)
        if img and (img.GetVisibilityAttr().Get(tc) == UsdGeom.Tokens.invisible or
                    img.GetPurposeAttr().Get() in (UsdGeom.Tokens.guide, UsdGeom.Tokens.proxy)):
            it.PruneChildren()
            continue
        if p.IsA(UsdGeom.PointInstancer):
            it.PruneChildren()   # nested instancers are not read
        elif p.IsA(UsdGeom.Mesh) or is_implicit(p):
            out.append(p)
    return out


def read_instancer(b: Builder, prim, path: str, tc, warn: Warnings, expand: bool) -> None:
    """Every instance of a PointInstancer: occluders (traced, not written) unless ``expand``.

    An expanded instance is baked at ``<instancer>_usdradExpanded/<prototype>_<index>``: the
    writer defines that prim as a reference to the prototype with the instance's transform
    and hides the instancer, so the baked copies replace the instances."""
    pi = UsdGeom.PointInstancer(prim)
    ppath = str(prim.GetPath())
    stage = prim.GetStage()
    targets = [str(t) for t in pi.GetPrototypesRel().GetForwardedTargets()]
    xfs = pi.ComputeInstanceTransformsAtTime(tc, tc, UsdGeom.PointInstancer.IncludeProtoXform,
                                             UsdGeom.PointInstancer.IgnoreMask) or []
    proto = np.array(pi.GetProtoIndicesAttr().Get(tc) or [], np.int64)[:len(xfs)]
    mask = np.array(pi.ComputeMaskAtTime(tc) or [True] * len(proto), bool)
    varying = any(a.ValueMightBeTimeVarying() for a in (
        pi.GetPositionsAttr(), pi.GetOrientationsAttr(), pi.GetScalesAttr(),
        pi.GetProtoIndicesAttr())) or xform_varying(prim)
    if varying:
        warn.once("animated", ppath, "instance transforms are time-varying; baking at one time "
                  "code (the bake layer's values win over the animation)")
    if not expand:
        warn.once("pointinstancer", ppath, f"{int(mask.sum())} PointInstancer instances are "
                  "occluders only (traced, not baked); --expand-instancers bakes them")
    pi_world = matrix(UsdGeom.Xformable(prim).ComputeLocalToWorldTransform(tc))
    # the copies' container is the instancer's sibling: its transform is the instancer's
    # world transform relative to their parent (no !resetXformStack!: Blender 5.0 ignores it)
    pi_local = pi_world @ np.linalg.inv(
        matrix(UsdGeom.Xformable(prim).ComputeParentToWorldTransform(tc)))
    container = str(Sdf.Path(ppath).GetParentPath().AppendChild(prim.GetName() + "_usdradExpanded"))
    for k, target in enumerate(targets):
        root = stage.GetPrimAtPath(target)
        if not root:
            warn.once("prototype", ppath, f"prototype {target} does not exist; skipped")
            continue
        meshes = prototype_meshes(root, tc)
        inv_root = np.linalg.inv(matrix(UsdGeom.XformCache(tc).GetLocalToWorldTransform(root)))
        rel = [matrix(UsdGeom.Xformable(m).ComputeLocalToWorldTransform(tc)) @ inv_root
               for m in meshes]
        for i in np.flatnonzero((proto == k) & mask):
            mi = matrix(xfs[int(i)])
            inst = f"{container}/{root.GetName()}_{i}"
            for m, r in zip(meshes, rel):
                out = inst + str(m.GetPath())[len(target):]
                settings = {"expand": {"instancer": ppath, "container": container,
                                       "instancer_xform": pi_local, "instance": inst,
                                       "prototype": target, "xform": mi,
                                       "xformable": root.IsA(UsdGeom.Xformable)}} \
                    if expand else None
                reader = read_mesh if m.IsA(UsdGeom.Mesh) else read_implicit
                reader(b, m, path, tc, warn, expand, instance_root(prim) if expand else None,
                       xform=r @ mi @ pi_world, out_path=out if expand else None,
                       settings=settings)
