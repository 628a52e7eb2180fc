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

import numpy as np

from ..errors import UsdradError
from ..scene import DiskLight, RectLight, Scene, SphereLight

#: Scene diagonals traced without scaling (scene units).
PLAIN_SIZE = (2.0 ** -12, 2.0 ** 12)
#: A centre farther from the origin than this many diagonals is moved to the origin: float32
#: keeps 24 bits, and ray offsets follow the coordinates' magnitude (:mod:`.offsets`).
FAR_CENTRE = 64.0
#: Diagonals usdrad can trace at all: the reader's float64 geometry tests multiply up to four
#: lengths, which must stay far from float64's limits.
TRACEABLE = (1e-60, 1e60)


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


def tracing_scene(scene: Scene) -> Scene:
    """``scene`` itself when it can be traced as it is, else a copy moved to the origin
    and/or scaled by a power of two to about unit size (patch corners and light geometry)."""
    check_extent(scene)
    lo, hi = scene.bounds
    diag = float(np.linalg.norm(hi - lo))
    centre = 0.5 * (lo + hi)
    far = float(np.linalg.norm(centre)) > FAR_CENTRE * diag
    k = 0 if PLAIN_SIZE[0] <= diag <= PLAIN_SIZE[1] else -round(math.log2(diag))
    if not far and k == 0:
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
    return dataclasses.replace(scene, corners=place(scene.corners), lights=lights)
