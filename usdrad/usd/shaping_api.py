"""UsdLux ShapingAPI on Rect, Disk and Sphere lights: cone, softness, focus, focus tint and
IES profiles.

The emission towards direction ``w`` (leaving the light) is multiplied, per channel, by
(the UsdLux clarification of ShapingAPI, OpenUSD proposal "usdlux-clarification"):

* focus: ``f = |w . n|^focus`` (``n`` the emitting surface's normal; focus < 0 is ignored),
  ``lerp(f, focusTint, 1) = focusTint + f (1 - focusTint)``;
* cone: with ``a = acos(w . axis)`` (``axis`` the light's -Z), ``c = radians(cone:angle)``
  and ``s = c (1 - softness)`` (softness clamped to [0, 1]), ``1 - smoothstep(a, s, c)``
  (0 past the cone; at softness 0 a hard cut).

* IES: ``shaping:ies:file`` (LM-63, :mod:`usdrad.usd.ies`), sampled at the emission
  direction in the light's space: vertical angle ``t`` from the light's -Z (the nadir),
  horizontal angle from its +X towards +Y; ``ies:angleScale`` ``s`` maps ``t`` to ``t / s``
  (s > 0), ``(t - pi) / -s + pi`` (s < 0), ``t`` (s = 0); ``ies:normalize`` divides the
  profile by its mean over the sphere. The candela value multiplies the radiance.
"""

from __future__ import annotations

import math

import numpy as np
from pxr import UsdLux

from ..errors import UsdradError
from .ies import read_ies

#: Columns of a light's shaping row: cone cut-off and smooth start (radians), focus, focus
#: tint (3), the cone's axis (3, world), the IES angle scale, the light's +X (3, world: the
#: IES horizontal angle's origin).
SHAPING_FIELDS = 13


def _authored(attr) -> bool:
    return bool(attr) and attr.HasAuthoredValue()


def read_shaping(prim, path: str, time, warn, axis: np.ndarray, x_axis: np.ndarray):
    """``(row (13,), ies (181, 361) or None)`` of a light prim, or ``(None, None)`` when it
    is unshaped (no ShapingAPI and no shaping input authored, or every input at a value that
    changes nothing).

    ``axis`` (3,) is the light's -Z in world space, ``x_axis`` its +X (unit)."""
    ppath = str(prim.GetPath())
    sh = UsdLux.ShapingAPI(prim)
    attrs = [sh.GetShapingConeAngleAttr(), sh.GetShapingConeSoftnessAttr(),
             sh.GetShapingFocusAttr(), sh.GetShapingFocusTintAttr()]
    ies = [sh.GetShapingIesFileAttr(), sh.GetShapingIesAngleScaleAttr(),
           sh.GetShapingIesNormalizeAttr()]
    applied = prim.HasAPI(UsdLux.ShapingAPI)
    if not applied and not any(_authored(a) for a in attrs + ies):
        return None, None
    grid = None
    asset = ies[0].Get(time) if ies[0] else None
    if asset is not None and asset.path:
        resolved = asset.resolvedPath
        if not resolved:
            raise UsdradError(f"IES file {asset.path!r} cannot be read (file not found)",
                              file=path, prim=ppath)
        try:
            grid = read_ies(resolved, asset.path, bool(ies[2].Get(time)), ppath)
        except UsdradError as exc:
            raise UsdradError(exc.message, file=path, prim=ppath) from None

    def get(attr, default):
        v = attr.Get(time) if attr else None
        return default if v is None else v

    angle = float(get(attrs[0], 90.0))
    soft = float(get(attrs[1], 0.0))
    focus = float(get(attrs[2], 0.0))
    tint = np.asarray(get(attrs[3], (0.0, 0.0, 0.0)), np.float64).reshape(-1)
    if not (math.isfinite(angle) and math.isfinite(soft) and math.isfinite(focus)
            and tint.shape == (3,) and np.all(np.isfinite(tint))):
        raise UsdradError("ShapingAPI inputs must be finite (cone:angle, cone:softness, focus, "
                          "focusTint)", file=path, prim=ppath)
    cut = math.radians(min(max(angle, 0.0), 180.0))
    soft = min(max(soft, 0.0), 1.0)
    focus = max(focus, 0.0)
    scale = float(ies[1].Get(time) or 0.0) if ies[1] else 0.0
    if not math.isfinite(scale):
        raise UsdradError("inputs:shaping:ies:angleScale must be finite", file=path,
                          prim=ppath)
    if cut >= math.pi and focus == 0.0 and grid is None:
        return None, None
    row = np.zeros(SHAPING_FIELDS)
    row[0], row[1], row[2] = cut, cut * (1.0 - soft), focus
    row[3:6] = tint
    row[6:9] = axis
    row[9] = scale
    row[10:13] = x_axis
    return row, grid
