"""UsdLux light linking and shadow linking as per-prim masks.

Each light's ``collection:lightLink`` says which prims it illuminates and
``collection:shadowLink`` which prims cast its shadows. Both fall back to ``includeRoot =
true`` with nothing authored (every prim); otherwise UsdCollectionAPI's membership query
decides, with its includes, excludes, ``expansionRule`` (``expandPrims``,
``expandPrimsAndProperties``, ``explicitOnly``) and membership expressions, for every baked or
occluding prim's path (instance proxies included).

``ShadowAPI``'s ``inputs:shadow:enable = false`` is read as a shadow link that holds no
prim (nothing blocks the light); its colour, distance and falloff, and light filters
(``light:filters``), are not read: one warning names the light.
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


def _unread_shadow_inputs(prim, time) -> list[str]:
    """ShadowAPI inputs authored away from their fallbacks that usdrad does not read."""
    sh = UsdLux.ShadowAPI(prim)
    out = []
    for attr, default in ((sh.GetShadowColorAttr(), (0.0, 0.0, 0.0)),
                          (sh.GetShadowDistanceAttr(), -1.0), (sh.GetShadowFalloffAttr(), -1.0),
                          (sh.GetShadowFalloffGammaAttr(), 1.0)):
        if attr and attr.HasAuthoredValue():
            v = attr.Get(time)
            if v is not None and tuple(np.atleast_1d(np.asarray(v, float))) != \
                    tuple(np.atleast_1d(np.asarray(default, float))):
                out.append(attr.GetName())
    return out


def read_links(stage, prim_paths: list[str], light_paths: list[str], path: str,
               time=None, warn=None) -> dict:
    """Light path -> ``(illuminates, shadows)``, each a (P,) bool mask over ``prim_paths`` or
    None (every prim); lights whose two collections hold everything (and whose shadows are
    enabled) are left out. ``warn`` (:class:`usdrad.usd.warnings.Warnings`) names what is
    not read."""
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
        sh = UsdLux.ShadowAPI(prim)
        enable = sh.GetShadowEnableAttr()
        if enable and enable.HasAuthoredValue() and enable.Get(time) is False:
            shadow = np.zeros(len(prim_paths), bool)      # casts no shadows at all
        if warn is not None:
            unread = _unread_shadow_inputs(prim, time)
            if unread:
                warn.once("shadow-inputs", lp, f"{', '.join(unread)} not read (usdrad "
                          "reads only inputs:shadow:enable): shadows stay black and unbounded")
            if lt.GetFiltersRel().GetTargets():
                warn.once("light-filters", lp, "light:filters not read (light filters are "
                          "not supported): the light is baked unfiltered")
        if lit is not None or shadow is not None:
            links[lp] = (lit, shadow)
    return links
