"""The frame a scene is traced in: Embree works in float32, so a scene far outside unit size
(or far from the origin for its size) is moved and scaled before its BVH is built.

Embree's ray-triangle test multiplies up to three lengths in float32 (a scene 1e20 across
overflows, one 1e-20 across underflows), and a scene far from the origin loses the bits its
ray offsets need. Radiosity does not depend on the unit of length, so the tracing engine
works on a copy of the scene scaled by a power of two (exact: every float64 and float32
operation commutes with it) to about unit size, and translated to the origin when its centre
is far away for its size; scenes of ordinary size near the origin are traced as they are,
bit for bit. Emission, radiance and albedo are unchanged (radiance is per solid angle and
area, and a UsdLux ``normalize`` was applied when the light was read).
"""

from __future__ import annotations

import dataclasses
import math
import os

import numpy as np

from ..errors import UsdradError
from ..scene import DiskLight, DistantLight, RectLight, Scene, SphereLight
from .offsets import group_max

#: Scene diagonals traced without scaling (scene units).
PLAIN_SIZE = (2.0 ** -12, 2.0 ** 12)
#: A centre farther from the origin than this many diagonals is moved to the origin: float32
#: keeps 24 bits, and ray offsets follow the coordinates' magnitude (:mod:`.offsets`).
FAR_CENTRE = 64.0
#: Diagonals usdrad can trace at all: the reader's float64 geometry tests multiply up to four
#: lengths, which must stay far from float64's limits.
TRACEABLE = (1e-60, 1e60)
#: Smallest prim, as a fraction of the scene's diagonal, that float32 tracing resolves:
#: Embree's triangle test multiplies three lengths in float32 (a unit furnace box bakes
#: right on a ground 10^11 its size and black on one 10^13 its size).
MIN_PRIM_FRACTION = 2.0 ** -33
#: Fewest float32 steps of its own coordinates a prim must span (in the tracing frame).
MIN_PRIM_ULPS = 8.0


def check_extent(scene: Scene) -> None:
    """Refuse a scene whose extent float64 geometry cannot handle, naming the extent."""
    lo, hi = scene.bounds
    diag = float(np.linalg.norm(hi - lo))
    if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi)) and
            TRACEABLE[0] <= diag <= TRACEABLE[1]):
        raise UsdradError(
            f"scene extent {diag:.3g} (from {np.array2string(lo, precision=3)} to "
            f"{np.array2string(hi, precision=3)}) lies outside what usdrad can trace "
            f"({TRACEABLE[0]:g} .. {TRACEABLE[1]:g} scene units across): rescale the stage",
            file=scene.source or None)


def prim_boxes(scene: Scene) -> tuple[np.ndarray, np.ndarray]:
    """Bounding boxes of each prim's patch corners: lo, hi (n, 3), n = len(prims) (inf, -inf
    for prims without patches)."""
    n = max(len(scene.prims), int(scene.prim.max()) + 1 if scene.n_patches else 0)
    c = scene.corners
    hi = group_max(scene.prim, c.max(axis=1), n, -np.inf)
    lo = -group_max(scene.prim, -c.min(axis=1), n, -np.inf)
    return lo, hi


def check_resolution(scene: Scene) -> None:
    """Refuse a scene (in its tracing frame) with a prim that float32 tracing cannot resolve,
    naming it: smaller than :data:`MIN_PRIM_FRACTION` of the scene's diagonal, or spanning
    fewer than :data:`MIN_PRIM_ULPS` float32 steps of its own coordinates. Such a prim would
    bake black (or as if absent to others) with no other sign."""
    if scene.n_patches == 0:
        return
    lo, hi = prim_boxes(scene)
    used = np.all(np.isfinite(lo), axis=1)
    size = np.where(used, np.linalg.norm(np.where(used[:, None], hi - lo, 0.0), axis=1), np.inf)
    mag = np.where(used, np.abs(np.where(used[:, None], np.stack([lo, hi]), 0.0)).max(axis=(0, 2)),
                   0.0)
    diag = scene.diagonal
    small = size < MIN_PRIM_FRACTION * diag
    coarse = size < MIN_PRIM_ULPS * 2.0 ** -23 * mag
    bad = np.flatnonzero(small | coarse)
    if bad.size == 0:
        return
    i = int(bad[np.argmin((size / np.maximum(diag, 1e-300))[bad])])
    big = int(np.argmax(np.where(used, size, -1.0)))
    path = scene.prims[i].path if i < len(scene.prims) else f"prim {i}"
    big_path = scene.prims[big].path if big < len(scene.prims) else f"prim {big}"
    if small[i]:
        why = (f"is {size[i] / diag:.2g} of the scene's extent ({big_path} is "
               f"{size[big] / size[i]:.3g} times its size)")
    else:
        why = (f"spans only {size[i] / (2.0 ** -23 * mag[i]):.3g} float32 steps where it lies "
               f"({mag[i] / size[i]:.3g} times its size from the scene's centre)")
    more = f" ({bad.size} prims in all)" if bad.size > 1 else ""
    raise UsdradError(f"{why}: float32 tracing cannot resolve it{more}; rescale, move or "
                      f"remove the prims (or bake them apart)", file=scene.source or None,
                      prim=path)


#: Largest emitted radiosity (or irradiance a light gives) a bake accepts: 2^-20 of
#: float32's largest value, so that the bake's float32 primvars hold it with its bounces
#: (a furnace of albedo 0.999 multiplies it by 1000).
MAX_RADIOSITY = float(np.finfo(np.float32).max) * 2.0 ** -20


def check_radiance(scene: Scene) -> None:
    """Refuse an emitter whose emission would overflow the bake's float32 radiosity (it
    would write ``inf``), naming the prim and what is too strong: constant emission, the
    peak of an emission texture, a light's radiance (times pi, or its solid angle)."""
    worst = []
    if scene.n_patches:
        with np.errstate(invalid="ignore"):
            e = np.nan_to_num(np.abs(scene.emission).max(axis=1), nan=0.0, posinf=np.inf)
        textured = scene.texture[:, 1] >= 0 if scene.texture is not None else \
            np.zeros(scene.n_patches, bool)
        const = np.where(textured, 0.0, e)
        p = int(np.argmax(const))
        worst.append((float(const[p]), scene.prims[scene.prim[p]].path, "its emission"))
        if np.any(textured) and scene.textures is not None:
            for b in np.unique(scene.texture[textured, 1]):
                p = int(np.flatnonzero(scene.texture[:, 1] == b)[0])
                t = scene.textures
                what = f"emission texture {t.names[b]}" if b < len(t.names) else \
                    "emission texture"
                image = int(t.bind_i[b, 0])
                if 0 <= image < len(t.files):
                    what += f" ({os.path.basename(t.files[image])})"
                worst.append((scene.textures.peak(int(b)), scene.prims[scene.prim[p]].path,
                              what))
    for lt in scene.lights:
        rad = np.abs(np.asarray(lt.radiance, np.float64))
        rad = float(np.max(np.where(np.isnan(rad), 0.0, rad)))   # NaN: the reader's to name
        scale = lt.solid_angle if isinstance(lt, DistantLight) else math.pi
        worst.append((rad * scale, lt.path, f"{type(lt).__name__} radiance {rad:.3g}"))
    for value, path, what in worst:
        if not value <= MAX_RADIOSITY:
            raise UsdradError(f"{what} gives a radiosity of {value:.3g}, beyond what the bake's "
                              f"float32 primvars hold with its bounces (at most "
                              f"{MAX_RADIOSITY:.3g}); scale it down", file=scene.source or None,
                              prim=path)


def tracing_scene(scene: Scene) -> Scene:
    """``scene`` itself when it can be traced as it is, else a copy moved to the origin
    and/or scaled by a power of two to about unit size (patch corners and light geometry).
    Refuses scenes float64 (:func:`check_extent`) or float32 (:func:`check_resolution`)
    cannot trace, and emitters whose radiosity float32 cannot hold (:func:`check_radiance`)."""
    check_extent(scene)
    check_radiance(scene)
    lo, hi = scene.bounds
    diag = float(np.linalg.norm(hi - lo))
    centre = 0.5 * (lo + hi)
    far = float(np.linalg.norm(centre)) > FAR_CENTRE * diag
    k = 0 if PLAIN_SIZE[0] <= diag <= PLAIN_SIZE[1] else -round(math.log2(diag))
    if not far and k == 0:
        check_resolution(scene)
        return scene
    shift = centre if far else np.zeros(3)
    s = math.ldexp(1.0, k)

    def place(p):
        return (np.asarray(p, np.float64) - shift) * s

    lights = []
    for lt in scene.lights:
        if isinstance(lt, (RectLight, DiskLight)):
            lt = dataclasses.replace(lt, center=place(lt.center), axis_u=lt.axis_u * s,
                                     axis_v=lt.axis_v * s)
        elif isinstance(lt, SphereLight):
            lt = dataclasses.replace(lt, center=place(lt.center), radius=lt.radius * s)
        lights.append(lt)
    out = dataclasses.replace(scene, corners=place(scene.corners), lights=lights)
    check_resolution(out)
    return out
