"""ShapingAPI on the emitters: the per-direction factor and the power it leaves.

A shaped emitter's row of :meth:`ShapingTable` is ``(on, cut, start, focus, tint (3), axis
(3))`` (:mod:`usdrad.usd.shaping` defines the fields); ``on`` 0: unshaped. Analytic lights are
reached by next-event estimation only, so scaling each sample's radiance by the factor is
exact; selection uses the shaped power (:func:`power_factor`).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

_JIT = dict(cache=True, nogil=True, error_model="numpy")
#: Columns of a row of the kernels' shaping table.
COLUMNS = 10


def table(rows: list) -> np.ndarray:
    """The kernels' shaping table (max(C, 1), 10) from each emitter's shaping row (9,) or
    None, in selection order."""
    out = np.zeros((max(len(rows), 1), COLUMNS))
    for k, r in enumerate(rows):
        if r is not None:
            out[k, 0] = 1.0
            out[k, 1:] = r
    return out


@njit(inline="always")
def shape_factor_1(shape, j, cos_axis, cos_focus):
    """RGB factor of emitter ``j``'s shaping towards a direction whose cosine to the cone's
    axis is ``cos_axis`` and to the emitting surface's normal ``cos_focus``."""
    a = math.acos(min(max(cos_axis, -1.0), 1.0))
    cut, start, focus = shape[j, 1], shape[j, 2], shape[j, 3]
    if a > cut:
        return 0.0, 0.0, 0.0
    cone = 1.0
    if start < cut and a > start:
        x = (a - start) / (cut - start)
        cone = 1.0 - x * x * (3.0 - 2.0 * x)
    f = abs(cos_focus) ** focus if focus > 0 else 1.0
    return (cone * (shape[j, 4] + f * (1.0 - shape[j, 4])),
            cone * (shape[j, 5] + f * (1.0 - shape[j, 5])),
            cone * (shape[j, 6] + f * (1.0 - shape[j, 6])))


@njit(**_JIT)
def shape_factors(shape, j, cos_axis, cos_focus, out):
    """:func:`shape_factor_1` for arrays: ``j``, ``cos_axis``, ``cos_focus`` (n,) -> ``out``
    (n, 3)."""
    for k in range(j.shape[0]):
        out[k, 0], out[k, 1], out[k, 2] = shape_factor_1(shape, j[k], cos_axis[k],
                                                         cos_focus[k])


def power_factor(row: np.ndarray | None, sphere: bool, steps: int = 1 << 14) -> np.ndarray:
    """Shaped over unshaped power, per channel (3,).

    Planar: ``2 int_0^{pi/2} S(t) cos t sin t dt``. Sphere (focus from each point's normal,
    cone from the light's axis): ``(tint + (1 - tint) 2 / (2 + focus)) *
    1/2 int_0^pi cone(t) sin t dt``.
    """
    if row is None:
        return np.ones(3)
    cut, start, focus, tint = row[0], row[1], row[2], np.asarray(row[3:6])
    top = math.pi if sphere else math.pi / 2
    # midpoint rules on [0, start] (cone 1) and [start, cut] (the smooth step), each smooth
    a, b = min(start, top), min(cut, top)
    parts = []
    for lo, hi, soft in ((0.0, a, False), (a, b, True)):
        if hi <= lo:
            continue
        dt = (hi - lo) / steps
        t = lo + (np.arange(steps) + 0.5) * dt
        if soft:
            x = (t - start) / (cut - start)
            cone = 1.0 - x * x * (3 - 2 * x)
        else:
            cone = np.ones_like(t)
        parts.append((t, cone * dt))
    if not parts:
        return np.zeros(3)
    t = np.concatenate([p[0] for p in parts])
    wc = np.concatenate([p[1] for p in parts])
    if sphere:
        return (tint + (1 - tint) * 2.0 / (2.0 + focus)) * (0.5 * np.sum(wc * np.sin(t)))
    f = np.cos(t) ** focus if focus > 0 else np.ones_like(t)
    base = 2 * np.sum(wc * np.cos(t) * np.sin(t))
    foc = 2 * np.sum(wc * f * np.cos(t) * np.sin(t))
    return tint * base + (1 - tint) * foc
