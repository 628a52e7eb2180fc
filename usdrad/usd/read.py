"""Reading a USD stage into a plain-numpy :class:`~usdrad.scene.Scene`.

Every visible, renderable ``UsdGeom.Mesh`` (instance proxies included, each instance with its
own transform) becomes patches (:mod:`usdrad.usd.mesh_prims`). Albedo and emission come from
the bound UsdPreviewSurface (per-face GeomSubsets too), else ``primvars:displayColor``, else
the spec fallback 0.18 (:mod:`usdrad.usd.materials`). UsdLux lights become analytic emitters
(:mod:`usdrad.usd.lux_lights`). Anything else that renders is named once in a warning.
"""

from __future__ import annotations

from pxr import Usd, UsdGeom, UsdLux

from ..errors import UsdradError
from ..scene import Scene
from ..settings import BakeSettings
from .images import warn_udim_gaps
from .implicit import is_implicit, read_implicit
from .instancers import prototype_roots, read_instancer
from .link_collections import read_links
from .lux_lights import read_light
from .mesh_prims import Builder, read_mesh
from .schema import prim_settings
from .stage import composition_warnings, open_stage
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
    for where, message in composition_warnings(stage, path):
        warn.once(f"compose:{message}", where, message)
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
    warn_udim_gaps(scene, warn)
    scene.links = read_links(stage, [p.path for p in scene.prims], [lt.path for lt in lights],
                             path, tc, warn)
    scene.warnings = warn.finish()
    if not stage.GetPseudoRoot().GetChildren():
        raise UsdradError("stage is empty (it defines no prims)", file=path)
    if not any(p.bake for p in scene.prims):
        raise UsdradError(_nothing_to_bake(scene, warn), file=path)
    if not scene.has_emitters():
        raise UsdradError(_no_emitters(warn), file=path)
    return scene


def viewer_time(stage) -> tuple[float | None, str | None, int, str | None]:
    """The time code a viewer shows first, for a bake that names none.

    Returns ``(time, why, n_animated, example)``: the root layer's ``startTimeCode`` when it
    authors one (``why = "startTimeCode"``), else the earliest time sample when some
    attribute has time samples (``"first time sample"``), else ``(None, None, 0, None)``:
    the default time. ``n_animated`` counts the time-sampled attributes (skeletal
    animations, points, transforms, shading inputs), ``example`` names the first one."""
    first, n, example = None, 0, None
    ranges = [Usd.PrimRange.Stage(stage)] + [Usd.PrimRange(p) for p in stage.GetPrototypes()]
    for rng in ranges:
        for prim in rng:
            for attr in prim.GetAttributes():
                if attr.GetNumTimeSamples() == 0:
                    continue
                t0 = attr.GetTimeSamples()[0]
                n += 1
                example = example or str(attr.GetPath())
                first = t0 if first is None else min(first, t0)
    if stage.GetRootLayer().HasStartTimeCode():
        return float(stage.GetStartTimeCode()), "startTimeCode", n, example
    if first is not None:
        return float(first), "first time sample", n, example
    return None, None, 0, None
#: Words of a warning about something that might have emitted.
_EMITTING = ("emissi", "light", "Light", "degenerate")


def _no_emitters(warn: Warnings) -> str:
    """Why nothing emits: the lights without power, and the warnings about what else was
    skipped on the way (a missing, unreadable, NaN or negative emission texture, a
    degenerate emitter, a point light), those about emission first."""
    dark = warn.seen.get("no-power", [])
    text = ("no emitters: add an emissive material (emissiveColor) or a UsdLux Rect, Disk, "
            "Sphere, Distant or Dome light; nothing would be lit" + (
                f" ({len(dark)} light{'s' if len(dark) > 1 else ''} emit nothing, "
                f"e.g. {dark[0]})" if dark else ""))
    lines = [ln[len(warn.path) + 1:] if ln.startswith(warn.path + ":") else ln
             for ln in warn.lines if " emits nothing (" not in ln]
    lines.sort(key=lambda ln: not any(w in ln for w in _EMITTING))
    if lines:
        more = f" (and {len(lines) - 2} more warnings)" if len(lines) > 2 else ""
        text += f"; skipped on the way: {' | '.join(lines[:2])}{more}"
    return text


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
