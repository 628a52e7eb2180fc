"""UsdLux lights as the scene's analytic emitters, and UsdLux's radiance conventions."""

from __future__ import annotations

import numpy as np
from pxr import UsdGeom, UsdLux

from ..color import blackbody_rgb
from ..errors import UsdradError
from ..scene import DiskLight, DistantLight, DomeLight, RectLight, SphereLight
from .warnings import Warnings
from .xform import matrix, xform_dirs, xform_points


def usdlux_radiance(intensity: float, exposure: float, color, normalize: bool, area: float,
                    temperature: float | None = None, diffuse: float = 1.0) -> np.ndarray:
    """Radiance (3,) of a UsdLux area light: ``intensity * 2^exposure * color [* blackbody]``.

    With ``normalize`` the radiance is divided by the light's world-space ``area``, so its power
    does not change with its size. ``diffuse`` is UsdLux's multiplier for diffuse response.
    """
    rad = float(intensity) * 2.0 ** float(exposure) * np.asarray(color, dtype=np.float64)
    if temperature is not None:
        rad = rad * blackbody_rgb(temperature)
    if normalize:
        rad = rad / max(area, 1e-300)
    return rad * float(diffuse)

def read_light(prim, path: str, time, warn: Warnings, area_scale: float):
    ppath = str(prim.GetPath())
    m = matrix(UsdGeom.Xformable(prim).ComputeLocalToWorldTransform(time))
    lt = UsdLux.LightAPI(prim)

    def get(attr, default):
        v = attr.Get(time) if attr else None
        return default if v is None else v

    intensity = float(get(lt.GetIntensityAttr(), 1.0))
    exposure = float(get(lt.GetExposureAttr(), 0.0))
    color = np.array(get(lt.GetColorAttr(), (1.0, 1.0, 1.0)), float)
    normalize = bool(get(lt.GetNormalizeAttr(), False))
    diffuse = float(get(lt.GetDiffuseAttr(), 1.0))
    temp = None
    if bool(get(lt.GetEnableColorTemperatureAttr(), False)):
        temp = float(get(lt.GetColorTemperatureAttr(), 6500.0))
    if not (np.isfinite(intensity) and np.isfinite(exposure) and np.all(np.isfinite(color))):
        raise UsdradError("light intensity, exposure or color is NaN or infinite", file=path,
                          prim=ppath)
    if intensity < 0 or np.any(color < 0):
        raise UsdradError("negative light intensity or color", file=path, prim=ppath)
    inv_t = np.linalg.inv(m[:3, :3]).T
    centre = xform_points(np.zeros((1, 3)), m)[0]

    def emit_normal():
        n = np.array([0.0, 0.0, -1.0]) @ inv_t  # normals transform by M^-T
        return n / np.linalg.norm(n)

    if prim.IsA(UsdLux.DistantLight):
        angle = float(get(UsdLux.DistantLight(prim).GetAngleAttr(), 0.53))
        cos_half = float(np.cos(np.radians(np.clip(angle, 1e-4, 360.0)) / 2))
        emit = xform_dirs(np.array([[0.0, 0.0, -1.0]]), m)[0]
        solid = 2 * np.pi * (1 - cos_half)
        # normalize divides by the disk's solid angle: intensity becomes normal irradiance
        rad = usdlux_radiance(intensity, exposure, color, normalize, solid, temp, diffuse)
        return DistantLight(ppath, -emit / np.linalg.norm(emit), cos_half, rad)
    if prim.IsA(UsdLux.DomeLight):
        if UsdLux.DomeLight(prim).GetTextureFileAttr().Get(time):
            warn.once("dome-texture", ppath, "DomeLight texture ignored: usdrad lights with its "
                      "constant colour and intensity")
        return DomeLight(ppath, usdlux_radiance(intensity, exposure, color, False, 1.0, temp,
                                                diffuse))
    if prim.IsA(UsdLux.RectLight):
        rl = UsdLux.RectLight(prim)
        w = float(get(rl.GetWidthAttr(), 1.0))
        h = float(get(rl.GetHeightAttr(), 1.0))
        au = xform_dirs(np.array([[w / 2, 0, 0]]), m)[0]
        av = xform_dirs(np.array([[0, h / 2, 0]]), m)[0]
        area = 4 * np.linalg.norm(np.cross(au, av))
        if rl.GetTextureFileAttr().Get(time):
            warn.once("light-texture", ppath, "RectLight texture ignored (uniform radiance used)")
        rad = usdlux_radiance(intensity, exposure, color, normalize, area * area_scale, temp, diffuse)
        return RectLight(ppath, centre, au, av, emit_normal(), rad)
    if prim.IsA(UsdLux.DiskLight):
        dl = UsdLux.DiskLight(prim)
        r = float(get(dl.GetRadiusAttr(), 0.5))
        au = xform_dirs(np.array([[r, 0, 0]]), m)[0]
        av = xform_dirs(np.array([[0, r, 0]]), m)[0]
        area = np.pi * np.linalg.norm(np.cross(au, av))
        rad = usdlux_radiance(intensity, exposure, color, normalize, area * area_scale, temp, diffuse)
        return DiskLight(ppath, centre, au, av, emit_normal(), rad)
    sl = UsdLux.SphereLight(prim)
    if bool(get(sl.GetTreatAsPointAttr(), False)):
        warn.once("point-light", ppath, "SphereLight with treatAsPoint is a point light, which "
                  "usdrad does not support; skipped")
        return None
    r = float(get(sl.GetRadiusAttr(), 0.5))
    scale = abs(np.linalg.det(m[:3, :3])) ** (1.0 / 3.0)
    radius = r * scale
    area = 4 * np.pi * radius**2
    rad = usdlux_radiance(intensity, exposure, color, normalize, area * area_scale, temp, diffuse)
    return SphereLight(ppath, centre, radius, rad)
