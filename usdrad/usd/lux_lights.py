"""UsdLux lights as the scene's analytic emitters, and UsdLux's radiance conventions."""

from __future__ import annotations

import numpy as np
from pxr import UsdGeom, UsdLux

from ..color import blackbody_rgb
from ..errors import UsdradError
from ..scene import DiskLight, DistantLight, DomeLight, RectLight, SphereLight
from .domelight import dome_power, is_dome, read_dome
from .shaping_api import read_shaping
from .values import array_of, number
from .warnings import Warnings
from .xform import finite_transform_message, matrix, xform_dirs, xform_points

#: Largest ``inputs:exposure`` accepted: 2^512 times any intensity stays far inside float64
#: (radiance times areas and sample weights must not overflow).
MAX_EXPOSURE = 512
#: ``inputs:colorTemperature`` accepted (kelvin): below, Planck's law overflows float64 at
#: visible wavelengths; above, the colour no longer changes.
MIN_KELVIN, MAX_KELVIN = 100.0, 1e9


def usdlux_radiance(intensity: float, exposure: float, color, normalize: bool, area: float,
                    temperature: float | None = None, diffuse: float = 1.0) -> np.ndarray:
    """Radiance (3,) of a UsdLux area light: ``intensity * 2^exposure * color [* blackbody]``.

    With ``normalize`` the radiance is divided by the light's world-space ``area``, so its power
    does not change with its size. ``diffuse`` is UsdLux's multiplier for diffuse response.
    """
    with np.errstate(over="ignore", invalid="ignore"):
        rad = float(intensity) * np.exp2(float(exposure)) * np.asarray(color, dtype=np.float64)
    if temperature is not None:
        rad = rad * blackbody_rgb(temperature)
    if normalize:
        with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
            rad = rad / area if area > 0 else np.zeros(3)
    return rad * float(diffuse)


def _power(light) -> float:
    """Luminance power of a light in scene units (0: it lights nothing)."""
    lum = float(np.max(light.radiance)) if np.all(np.isfinite(light.radiance)) else np.inf
    if isinstance(light, (RectLight, DiskLight, SphereLight)):
        return lum * light.area
    if isinstance(light, DistantLight):
        return lum * light.solid_angle
    if isinstance(light, DomeLight) and light.textured:
        return dome_power(light)
    return lum


def read_light(prim, path: str, time, warn: Warnings, area_scale: float):
    """The analytic emitter of a UsdLux light, None for one usdrad skips (a warning says why).

    A light that emits nothing (intensity 0, a 0 x 0 rect, a sphere of radius 0) is skipped
    with a warning, like a material whose emissiveColor is 0: a stage left with no emitter
    with power is refused by the reader."""
    light = _read_light(prim, path, time, warn, area_scale)
    if light is None:
        return None
    if isinstance(light, (RectLight, DiskLight, SphereLight)):
        light.shaping, light.ies = read_shaping(prim, path, time, warn,
                                                *_shaping_axes(prim, time, light))
    power = _power(light)
    if not np.isfinite(power) or not np.all(np.isfinite(light.radiance)):
        raise UsdradError("light radiance overflows (intensity x 2^exposure x color, divided "
                          "by its area with normalize, is beyond float64)", file=path,
                          prim=str(prim.GetPath()))
    if not power > 0:
        warn.once("no-power", str(prim.GetPath()), f"{prim.GetTypeName()} emits nothing "
                  "(zero intensity, colour, exposure or size); skipped")
        return None
    return light


def _shaping_axes(prim, time, light) -> tuple[np.ndarray, np.ndarray]:
    """The axis (3,) ShapingAPI's cone is measured from (a planar light's emitting normal, a
    sphere light's -Z in world space) and the light's +X (3,) (IES horizontal angles),
    made orthogonal to it."""
    m = matrix(UsdGeom.Xformable(prim).ComputeLocalToWorldTransform(time))
    d = xform_dirs(np.array([[0.0, 0.0, -1.0], [1.0, 0.0, 0.0]]), m)
    if isinstance(light, SphereLight):
        n = float(np.linalg.norm(d[0]))
        axis = d[0] / n if n > 0 else np.array([0.0, 0.0, -1.0])
    else:
        axis = np.asarray(light.normal, np.float64)
    x = d[1] - axis * float(d[1] @ axis)
    n = float(np.linalg.norm(x))
    if not n > 0:
        x = np.array([1.0, 0.0, 0.0]) if abs(axis[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
        x = x - axis * float(x @ axis)
        n = float(np.linalg.norm(x))
    return axis, x / n


def _read_light(prim, path: str, time, warn: Warnings, area_scale: float):
    ppath = str(prim.GetPath())
    m = matrix(UsdGeom.Xformable(prim).ComputeLocalToWorldTransform(time))
    if not np.all(np.isfinite(m)):
        raise UsdradError(finite_transform_message(prim, time), file=path, prim=ppath)
    lt = UsdLux.LightAPI(prim)

    def get(attr, default):
        v = attr.Get(time) if attr else None
        return default if v is None else v

    def num(attr, default):
        v = get(attr, default)
        return v if v is default else number(v, attr.GetName(), path, ppath)

    intensity = num(lt.GetIntensityAttr(), 1.0)
    exposure = num(lt.GetExposureAttr(), 0.0)
    color = array_of(get(lt.GetColorAttr(), (1.0, 1.0, 1.0)), np.float64, "inputs:color", path,
                     ppath).reshape(-1)
    if color.shape != (3,) or not np.all(np.isfinite(color)):
        raise UsdradError(f"inputs:color must be one finite RGB colour, got {color.tolist()}",
                          file=path, prim=ppath)
    normalize = bool(get(lt.GetNormalizeAttr(), False))
    diffuse = num(lt.GetDiffuseAttr(), 1.0)
    temp = None
    if bool(get(lt.GetEnableColorTemperatureAttr(), False)):
        temp = num(lt.GetColorTemperatureAttr(), 6500.0)
        if not MIN_KELVIN <= temp <= MAX_KELVIN:
            raise UsdradError(f"inputs:colorTemperature must be a temperature in kelvin in "
                              f"{MIN_KELVIN:g} .. {MAX_KELVIN:g}, got {temp:g}", file=path,
                              prim=ppath)
    if not diffuse >= 0:
        raise UsdradError(f"inputs:diffuse must not be negative (it scales the light's "
                          f"diffuse response), got {diffuse:g}", file=path, prim=ppath)
    if intensity < 0 or np.any(color < 0):
        raise UsdradError("negative light intensity or color", file=path, prim=ppath)
    if exposure > MAX_EXPOSURE:
        raise UsdradError(f"inputs:exposure {exposure:g} overflows the light's radiance "
                          f"(2^{exposure:g}; at most {MAX_EXPOSURE} stops)", file=path, prim=ppath)
    centre = xform_points(np.zeros((1, 3)), m)[0]

    def size(attr, default):
        v = num(attr, default)
        if v < 0:
            raise UsdradError(f"{attr.GetName()} is negative ({v:g})", file=path, prim=ppath)
        return v

    def emit_normal():
        if np.linalg.det(m[:3, :3]) == 0:      # a light flattened to nothing: no power
            return np.array([0.0, 0.0, -1.0])
        n = np.array([0.0, 0.0, -1.0]) @ np.linalg.inv(m[:3, :3]).T  # normals go by M^-T
        return n / np.linalg.norm(n)

    if prim.IsA(UsdLux.DistantLight):
        angle = size(UsdLux.DistantLight(prim).GetAngleAttr(), 0.53)
        cos_half = float(np.cos(np.radians(np.clip(angle, 1e-4, 360.0)) / 2))
        emit = xform_dirs(np.array([[0.0, 0.0, -1.0]]), m)[0]
        solid = 2 * np.pi * (1 - cos_half)
        # normalize divides by the disk's solid angle: intensity becomes normal irradiance
        rad = usdlux_radiance(intensity, exposure, color, normalize, solid, temp, diffuse)
        ln = float(np.linalg.norm(emit))
        if not ln > 0:
            rad = np.zeros(3)                   # a transform that collapses its direction
        return DistantLight(ppath, -emit / (ln if ln > 0 else 1.0), cos_half, rad)
    if is_dome(prim):
        return read_dome(prim, path, time, usdlux_radiance(intensity, exposure, color, False,
                                                           1.0, temp, diffuse), warn)
    if prim.IsA(UsdLux.RectLight):
        rl = UsdLux.RectLight(prim)
        w = size(rl.GetWidthAttr(), 1.0)
        h = size(rl.GetHeightAttr(), 1.0)
        au = xform_dirs(np.array([[w / 2, 0, 0]]), m)[0]
        av = xform_dirs(np.array([[0, h / 2, 0]]), m)[0]
        area = 4 * np.linalg.norm(np.cross(au, av))
        if rl.GetTextureFileAttr().Get(time):
            warn.once("light-texture", ppath, "RectLight texture ignored (uniform radiance used)")
        rad = usdlux_radiance(intensity, exposure, color, normalize, area * area_scale, temp, diffuse)
        return RectLight(ppath, centre, au, av, emit_normal(), rad)
    if prim.IsA(UsdLux.DiskLight):
        dl = UsdLux.DiskLight(prim)
        r = size(dl.GetRadiusAttr(), 0.5)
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
    r = size(sl.GetRadiusAttr(), 0.5)
    scale = abs(np.linalg.det(m[:3, :3])) ** (1.0 / 3.0)
    radius = r * scale
    area = 4 * np.pi * radius**2
    rad = usdlux_radiance(intensity, exposure, color, normalize, area * area_scale, temp, diffuse)
    return SphereLight(ppath, centre, radius, rad)
