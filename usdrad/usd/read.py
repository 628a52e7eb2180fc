"""Reading a USD stage into a plain-numpy :class:`~usdrad.scene.Scene`.

Every visible, renderable ``UsdGeom.Mesh`` (instance proxies included, each instance with its
own transform) becomes patches (:mod:`usdrad.usd.geometry`). Albedo and emission come from
the bound UsdPreviewSurface (per-face GeomSubsets too), else ``primvars:displayColor``, else
the spec fallback 0.18 (:mod:`usdrad.usd.materials`). UsdLux lights become analytic emitters
(:mod:`usdrad.usd.lights`). Anything else that renders is named once in a warning.
"""

from __future__ import annotations

from pxr import Usd, UsdGeom, UsdLux

from ..errors import UsdradError
from ..scene import Scene
from ..settings import BakeSettings
from .geometry import Builder, read_mesh
from .implicit import is_implicit, read_implicit
from .instancers import prototype_roots, read_instancer
from .lights import read_light
from .linking import read_links
from .schema import prim_settings
from .stage import open_stage
from .warnings import Warnings
from .xform import instance_root


def read_stage(path: str, time: float | None = None, stage=None,
               expand_instancers: bool = False) -> Scene:
    """Read every mesh and light of a stage.

    Parameters
    ----------
    path : str
        The stage's root layer.
    time : float, optional
        Time code to read (default: the stage's default time).
    stage : Usd.Stage, optional
        An already opened stage for ``path``.
    expand_instancers : bool
        Bake every PointInstancer instance as its own geometry; by default instances are
        occluders only (they shadow and reflect light but nothing is written for them).

    Raises
    ------
    UsdradError
        For anything wrong with the input, naming the file and prim.
    """
    stage = stage or open_stage(path)
    tc = Usd.TimeCode.Default() if time is None else Usd.TimeCode(time)
    warn = Warnings(path)
    b = Builder()
    lights = []
    mpu = UsdGeom.GetStageMetersPerUnit(stage)
    # normalize divides by area in square metres when the stage states its units
    area_scale = mpu**2 if UsdGeom.StageHasAuthoredMetersPerUnit(stage) else 1.0
    up = UsdGeom.GetStageUpAxis(stage)
    proto_roots = prototype_roots(stage)
    instancers = []
    it = iter(Usd.PrimRange(stage.GetPseudoRoot(), Usd.TraverseInstanceProxies()))
    for prim in it:
        if not prim.IsA(UsdGeom.Imageable):
            continue
        img = UsdGeom.Imageable(prim)
        if img.ComputeVisibility(tc) == UsdGeom.Tokens.invisible:
            it.PruneChildren()
            continue
        purpose = img.ComputePurpose()
        if purpose in (UsdGeom.Tokens.guide, UsdGeom.Tokens.proxy):
            it.PruneChildren()
            continue
        spath = str(prim.GetPath())
        if any(spath == r or spath.startswith(r + "/") for r in proto_roots):
            it.PruneChildren()
            continue
        if prim.IsA(UsdGeom.PointInstancer):
            instancers.append(prim)
            it.PruneChildren()
        elif prim.IsA(UsdGeom.Mesh) or is_implicit(prim):
            settings = BakeSettings.prim_overrides(prim_settings(prim), path, spath)
            reader = read_mesh if prim.IsA(UsdGeom.Mesh) else read_implicit
            reader(b, prim, path, tc, warn, bool(settings.get("bake", True)),
                   instance_root(prim), settings=settings)
        elif any(prim.IsA(t) for t in (UsdLux.RectLight, UsdLux.DiskLight, UsdLux.SphereLight,
                                        UsdLux.DistantLight, UsdLux.DomeLight,
                                        UsdLux.DomeLight_1)):
            lt = read_light(prim, path, tc, warn, area_scale)
            if lt is not None:
                lights.append(lt)
        elif prim.HasAPI(UsdLux.LightAPI) or prim.IsA(UsdLux.BoundableLightBase) or \
                prim.IsA(UsdLux.NonboundableLightBase):
            warn.once(f"light:{prim.GetTypeName()}", spath,
                      f"{prim.GetTypeName()} is not supported (Rect, Disk, Sphere, Distant and "
                      "Dome lights are); "
                      "skipped")
        elif prim.IsA(UsdGeom.Gprim):
            warn.once(f"gprim:{prim.GetTypeName()}", spath,
                      f"{prim.GetTypeName()} is not supported (Mesh, Sphere, Cube, Cylinder, "
                      "Cone, Capsule and Plane are); skipped")
    for prim in instancers:
        read_instancer(b, prim, path, tc, warn, expand_instancers)
    scene = b.scene(lights=lights, source=path, time=time, meters_per_unit=mpu, up_axis=str(up))
    scene.links = read_links(stage, [p.path for p in scene.prims], [lt.path for lt in lights],
                             path, tc, warn)
    scene.warnings = warn.finish()
    if not stage.GetPseudoRoot().GetChildren():
        raise UsdradError("stage is empty (it defines no prims)", file=path)
    if not any(p.bake for p in scene.prims):
        raise UsdradError(_nothing_to_bake(scene, warn), file=path)
    if not scene.has_emitters():
        dark = warn.seen.get("no-power", [])
        raise UsdradError("no emitters: add an emissive material (emissiveColor) or a UsdLux "
                          "Rect, Disk, Sphere, Distant or Dome light; nothing would be lit" + (
                              f" ({len(dark)} light{'s' if len(dark) > 1 else ''} emit nothing, "
                              f"e.g. {dark[0]})" if dark else ""), file=path)
    return scene


def _nothing_to_bake(scene: Scene, warn: Warnings) -> str:
    """Why a stage has no mesh to bake, in the words that fit it."""
    opted_out = [p.path for p in scene.prims if p.settings.get("bake") is False]
    instanced = [p.path for p in scene.prims if p.bake is False and p.path not in opted_out]
    others = [f"{k[6:]} at {v[0]}" for k, v in warn.seen.items() if k.startswith("gprim:")]
    if opted_out and not instanced:
        return (f"no mesh to bake: every mesh sets usdrad:bake = false (e.g. {opted_out[0]})")
    if instanced:
        return ("no visible UsdGeom.Mesh or implicit prims to bake (PointInstancer instances "
                "are occluders only; --expand-instancers bakes them)")
    return "no visible UsdGeom.Mesh or implicit prims to bake" + (
        f" (found only {', '.join(others)}: not supported)" if others else "")
