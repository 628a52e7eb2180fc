"""UsdLux light linking and shadow linking as per-prim masks.

Each light's ``collection:lightLink`` says which prims it illuminates and
``collection:shadowLink`` which prims cast its shadows. Both fall back to ``includeRoot =
true`` with nothing authored (every prim); otherwise UsdCollectionAPI's membership query
decides, with its includes, excludes, ``expansionRule`` (``expandPrims``,
``expandPrimsAndProperties``, ``explicitOnly``) and membership expressions, for every baked or
occluding prim's path (instance proxies included).
"""

from __future__ import annotations

import numpy as np
from pxr import Sdf, Usd, UsdLux

from ..errors import UsdradError


def _is_everything(col, time) -> bool:
    """Whether a collection holds every prim by its fallbacks (nothing authored against it)."""
    root = col.GetIncludeRootAttr().Get(time)
    if root is False:
        return False
    if col.GetIncludesRel().GetTargets() or col.GetExcludesRel().GetTargets():
        return False
    expr = col.GetMembershipExpressionAttr()
    if expr and expr.HasAuthoredValue():
        return False
    return True


def _mask(col, paths: list[str], time) -> np.ndarray | None:
    """(P,) bool membership of ``paths``, or None for a collection that holds everything."""
    if _is_everything(col, time):
        return None
    query = col.ComputeMembershipQuery()
    return np.array([query.IsPathIncluded(Sdf.Path(p)) for p in paths], bool)


def read_links(stage, prim_paths: list[str], light_paths: list[str], path: str,
               time=None) -> dict:
    """Light path -> ``(illuminates, shadows)``, each a (P,) bool mask over ``prim_paths`` or
    None (every prim); lights whose two collections hold everything are left out."""
    links = {}
    time = Usd.TimeCode.Default() if time is None else time
    for lp in light_paths:
        prim = stage.GetPrimAtPath(lp)
        if not prim:
            continue
        lt = UsdLux.LightAPI(prim)
        try:
            lit = _mask(lt.GetLightLinkCollectionAPI(), prim_paths, time)
            shadow = _mask(lt.GetShadowLinkCollectionAPI(), prim_paths, time)
        except Exception as exc:   # pxr raises Tf errors for malformed expressions
            raise UsdradError(f"cannot evaluate the light's link collections ({exc})",
                              file=path, prim=lp) from None
        if lit is not None or shadow is not None:
            links[lp] = (lit, shadow)
    return links
