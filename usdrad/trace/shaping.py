"""ShapingAPI on the emitters: the per-direction factor and the power it leaves.

A shaped emitter's row of the kernels' table (:func:`tables`) is ``(on, cut, start, focus,
tint (3), axis (3), ies angle scale, +X (3), profile)`` (:mod:`usdrad.usd.shaping_api` defines
the fields); ``on`` 0: unshaped; ``profile`` the emitter's IES grid in ``grids`` (G, 181,
361) or -1. Analytic lights are reached by next-event estimation only, so scaling each
sample's radiance by the factor is exact; selection uses the shaped power
(:func:`power_factor`).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

_JIT = dict(cache=True, nogil=True, error_model="numpy")
#: Columns of a row of the kernels' shaping table.
COLUMNS = 15
PI = math.pi


def tables(rows: list, profiles: list) -> tuple[np.ndarray, np.ndarray]:
    """The kernels' ``(table (max(C, 1), 15), grids (max(G, 1), 181, 361))`` from each
    emitter's shaping row (13,) or None and IES grid or None, in selection order."""
    out = np.zeros((max(len(rows), 1), COLUMNS))
    out[:, 14] = -1.0
    grids = []
    for k, (r, g) in enumerate(zip(rows, profiles)):
        if r is not None:
            out[k, 0] = 1.0
            out[k, 1:14] = r
            if g is not None:
                out[k, 14] = len(grids)
                grids.append(np.asarray(g, np.float64))
    grid = np.stack(grids) if grids else np.zeros((1, 1, 1))
    return np.ascontiguousarray(out), np.ascontiguousarray(grid)


@njit(inline="always")
def _ies_1(grid, t, phi):
    """Bilinear lookup of a (181, 361) profile at vertical ``t`` and horizontal ``phi``
    (degrees; t outside [0, 180]: 0)."""
    if not (0.0 <= t <= 180.0):
        return 0.0
    phi = phi % 360.0
    i = min(int(t), 179)
    j = min(int(phi), 359)
    ft, fp = t - i, phi - j
    return ((1 - ft) * ((1 - fp) * grid[i, j] + fp * grid[i, j + 1])
            + ft * ((1 - fp) * grid[i + 1, j] + fp * grid[i + 1, j + 1]))


@njit(inline="always")
def shape_factor_1(shape, j, e0, e1, e2, cos_focus):
    """RGB factor of emitter ``j``'s shaping towards the unit direction ``e`` leaving it,
    ``cos_focus`` its cosine to the emitting surface's normal. ``shape`` = ``(table,
    grids)``."""
    tab, grids = shape
    cos_axis = e0 * tab[j, 7] + e1 * tab[j, 8] + e2 * tab[j, 9]
    a = math.acos(min(max(cos_axis, -1.0), 1.0))
    cut, start, focus = tab[j, 1], tab[j, 2], tab[j, 3]
    if a > cut:
        return 0.0, 0.0, 0.0
    cone = 1.0
    if start < cut and a > start:
        x = (a - start) / (cut - start)
        cone = 1.0 - x * x * (3.0 - 2.0 * x)
    g = int(tab[j, 14])
    if g >= 0:
        s = tab[j, 10]
        t = a / s if s > 0 else ((a - PI) / -s + PI if s < 0 else a)
        # light space: -Z = axis, +X = tab[11:14], +Y = Z x X = X x axis
        x0, x1, x2 = tab[j, 11], tab[j, 12], tab[j, 13]
        y0 = x1 * tab[j, 9] - x2 * tab[j, 8]
        y1 = x2 * tab[j, 7] - x0 * tab[j, 9]
        y2 = x0 * tab[j, 8] - x1 * tab[j, 7]
        phi = math.degrees(math.atan2(e0 * y0 + e1 * y1 + e2 * y2, e0 * x0 + e1 * x1 + e2 * x2))
        cone *= _ies_1(grids[g], math.degrees(t), phi)
    f = abs(cos_focus) ** focus if focus > 0 else 1.0
    return (cone * (tab[j, 4] + f * (1.0 - tab[j, 4])),
            cone * (tab[j, 5] + f * (1.0 - tab[j, 5])),
            cone * (tab[j, 6] + f * (1.0 - tab[j, 6])))


@njit(**_JIT)
def shape_factors(shape, j, e, cos_focus, out):
    """:func:`shape_factor_1` for arrays: ``j`` (n,), ``e`` (n, 3), ``cos_focus`` (n,) ->
    ``out`` (n, 3)."""
    for k in range(j.shape[0]):
        out[k, 0], out[k, 1], out[k, 2] = shape_factor_1(shape, j[k], e[k, 0], e[k, 1],
                                                         e[k, 2], cos_focus[k])


def _cone_integral(row, top, steps):
    """Midpoint nodes ``t`` and weights (cone value x dt) on [0, min(start, top)] and
    [start, min(cut, top)] (each piece smooth)."""
    cut, start = row[0], row[1]
    a, b = min(start, top), min(cut, top)
    ts, ws = [], []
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
        ts.append(t)
        ws.append(cone * dt)
    if not ts:
        return np.zeros(0), np.zeros(0)
    return np.concatenate(ts), np.concatenate(ws)


def power_factor(row: np.ndarray | None, sphere: bool, ies: np.ndarray | None = None,
                 steps: int = 1 << 14) -> np.ndarray:
    """Shaped over unshaped power, per channel (3,).

    Planar: ``1/pi int_hemisphere S(w) cos dw``. Sphere (focus from each point's normal,
    cone and profile from the light's axis): ``(tint + (1 - tint) 2 / (2 + focus)) *
    1/(4 pi) int cone(w) ies(w) dw``.
    """
    if row is None:
        return np.ones(3)
    focus, tint = row[2], np.asarray(row[3:6])
    top = math.pi if sphere else math.pi / 2
    if ies is not None:
        return _power_factor_ies(row, sphere, ies)
    t, wc = _cone_integral(row, top, steps)
    if t.size == 0:
        return np.zeros(3)
    if sphere:
        return (tint + (1 - tint) * 2.0 / (2.0 + focus)) * (0.5 * np.sum(wc * np.sin(t)))
    f = np.cos(t) ** focus if focus > 0 else np.ones_like(t)
    base = 2 * np.sum(wc * np.cos(t) * np.sin(t))
    foc = 2 * np.sum(wc * f * np.cos(t) * np.sin(t))
    return tint * base + (1 - tint) * foc


def _power_factor_ies(row, sphere, ies, nt=720, nphi=720) -> np.ndarray:
    """:func:`power_factor` with a profile: a midpoint rule over (t, phi) in the light's
    space, through the kernels' own factor (so selection matches what is sampled)."""
    top = math.pi if sphere else math.pi / 2
    dt, dp = top / nt, 2 * math.pi / nphi
    t = (np.arange(nt) + 0.5) * dt
    p = (np.arange(nphi) + 0.5) * dp
    tt, pp = np.meshgrid(t, p, indexing="ij")
    tt, pp = tt.ravel(), pp.ravel()
    # light space: axis = -Z, X = +X; the table row's axis (0, 0, -1), X (1, 0, 0)
    local = np.array(row, np.float64).copy()
    local[6:9] = (0.0, 0.0, -1.0)
    local[10:13] = (1.0, 0.0, 0.0)
    tab, grids = tables([local], [ies])
    e = np.stack([np.sin(tt) * np.cos(pp), np.sin(tt) * np.sin(pp), -np.cos(tt)], axis=1)
    out = np.empty((tt.size, 3))
    if sphere:
        shape_factors((tab, grids), np.zeros(tt.size, np.int64), e, np.ones(tt.size), out)
        focus, tint = row[2], np.asarray(row[3:6])
        # the focus colour is 1 at cos_focus 1: ``out`` holds cone x profile
        return (tint + (1 - tint) * 2.0 / (2.0 + focus)) * (
            np.sum(out * (np.sin(tt) * dt * dp)[:, None], axis=0) / (4 * math.pi))
    shape_factors((tab, grids), np.zeros(tt.size, np.int64), e, np.cos(tt), out)
    return np.sum(out * (np.cos(tt) * np.sin(tt) * dt * dp)[:, None], axis=0) / math.pi
