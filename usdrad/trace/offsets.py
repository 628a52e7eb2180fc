"""Ray offsets that follow each point's own floating-point magnitude.

A ray that leaves a surface must start far enough in front of it that Embree, which tests in
float32, does not find the surface again at t ~ 0, and no farther: a point pushed past a
nearby wall starts on the wrong side of it (light leaks, a box on a ground sees the ground's
far side). An offset proportional to the scene (10^-4 of its diagonal) breaks every object
on a ground plane 10^4 times its size. The errors that matter scale with the coordinates
involved instead (Waechter & Binder, "A Fast and Robust Method for Avoiding
Self-Intersection", Ray Tracing Gems, 2019, ch. 6):

- the float32 rounding of the ray origin and of the triangle's vertices moves them by up to
  half a unit in the last place (ulp) of each coordinate, ``ulp(x) <= 2^-23 |x|``;
- Embree's triangle test works on the float32 differences of those coordinates, with an
  error of a few ulps of the same magnitudes.

Only the component along the normal matters, so the offset distance along the unit
geometric normal ``n`` is

    d = ULPS * 2^-23 * (|n_x| m_x + |n_y| m_y + |n_z| m_z) + extra

with ``m_c`` the largest ``|coordinate c|`` of the triangle (or patch) the point lies on (it
bounds the point's own ``|x_c|``), and ``extra`` a tiny absolute floor (``FLOOR`` of the
scene's diagonal, for coordinates at or near 0) plus, on curved and folded patches, the
tessellation's tolerance (:data:`usdrad.trace.tracer.CURVED_TOLERANCE`). A floor on the
plane y = 0 thus gets the floor only (its y coordinates are exact in float32), a box of
unit size an offset of about 4e-6, a 1 mm object 4e-9, wherever the scene's far edges are.

Hit points are computed from the ray as ``o + t d`` (``t`` from Embree, float32: an error of
about ``2^-24 t`` along the ray, which the offset above does not cover for long rays), then
projected onto the hit triangle's plane in float64 (:func:`on_plane_1`), which leaves only
the rounding errors above.

Shadow rays to a point ``y`` on an emitter end at ``y`` moved along the emitter's normal by
the offset at ``y`` plus the float32 precision of the ray's length ``r`` (Embree's hit
distance has a relative error of a few 2^-24, which a shadow ray 1 long to a floor at
y = 0.01 would otherwise exceed): in front of the emitter, so they find neither it nor a
surface it lies on, and on the same side as ``y`` of any surface that meets the emitter at
an edge (a shadow ray shortened along itself instead ends outside a closed box when ``y``
lies near its floor).

Tables: :attr:`usdrad.trace.tracer.Tracer.spawn` (T, 7) holds per BVH triangle ``m``
(0:3), ``extra`` (3) and the triangle's corner 0 (4:7, the plane the hits are projected
onto); :attr:`~usdrad.trace.tracer.Tracer.patch_spawn` (P, 4) ``m`` and ``extra`` per patch.
"""

from __future__ import annotations

import numpy as np
from numba import njit

#: Offset, in float32 units in the last place of the coordinates along the normal.
ULPS = 32.0
#: float32's relative spacing: ``ulp(x) <= UNIT * |x|``.
UNIT = 2.0 ** -23
#: Absolute floor of every offset, as a fraction of the scene's diagonal.
FLOOR = 2.0 ** -40


@njit(inline="always")
def distance_1(m0, m1, m2, n0, n1, n2, extra):
    """Offset distance along the unit normal (n0, n1, n2) of a point whose coordinates'
    magnitudes are bounded by (m0, m1, m2)."""
    return ULPS * UNIT * (abs(n0) * m0 + abs(n1) * m1 + abs(n2) * m2) + extra


@njit(inline="always")
def spawn_distance_1(table, i, n0, n1, n2):
    """:func:`distance_1` for row ``i`` of a spawn table ((T, 7) or (P, 4))."""
    return distance_1(table[i, 0], table[i, 1], table[i, 2], n0, n1, n2, table[i, 3])


@njit(inline="always")
def point_distance_1(x0, x1, x2, n0, n1, n2, floor):
    """:func:`distance_1` from a point's own coordinates (emitter points)."""
    return distance_1(abs(x0), abs(x1), abs(x2), n0, n1, n2, floor)


@njit(inline="always")
def end_distance_1(y0, y1, y2, n0, n1, n2, r, floor):
    """How far in front of an emitter point y (unit normal (n0, n1, n2)) a shadow ray of
    length about ``r`` ends: :func:`point_distance_1` plus the float32 precision of the ray's
    hit distance, ``ULPS * UNIT * r`` (Embree finds the emitter's plane at ``t ~ r`` to a few
    ulps of ``r``, however small ``y``'s coordinates)."""
    return point_distance_1(y0, y1, y2, n0, n1, n2, floor) + ULPS * UNIT * r


@njit(inline="always")
def on_plane_1(table, i, p0, p1, p2, g0, g1, g2):
    """The point (p0, p1, p2) projected onto the plane of triangle ``i`` (corner 0 in
    ``table[i, 4:7]``, unit normal (g0, g1, g2))."""
    h = ((p0 - table[i, 4]) * g0 + (p1 - table[i, 5]) * g1 + (p2 - table[i, 6]) * g2)
    return p0 - h * g0, p1 - h * g1, p2 - h * g2


_JIT = dict(cache=True, nogil=True, error_model="numpy")


@njit(**_JIT)
def _spawn_rows(table, rows, normal, out):
    for i in range(rows.shape[0]):
        out[i] = spawn_distance_1(table, rows[i], normal[i, 0], normal[i, 1], normal[i, 2])


@njit(**_JIT)
def _end_rows(y, normal, r, floor, out):
    for i in range(y.shape[0]):
        out[i] = end_distance_1(y[i, 0], y[i, 1], y[i, 2], normal[i, 0], normal[i, 1],
                                normal[i, 2], r[i], floor)


@njit(**_JIT)
def _on_plane_rows(table, tri, p, g, out):
    for i in range(tri.shape[0]):
        out[i, 0], out[i, 1], out[i, 2] = on_plane_1(table, tri[i], p[i, 0], p[i, 1], p[i, 2],
                                                     g[i, 0], g[i, 1], g[i, 2])


def _f64(a, shape=None) -> np.ndarray:
    a = np.ascontiguousarray(a, np.float64)
    return a if shape is None else np.ascontiguousarray(np.broadcast_to(a, shape))


# The array forms below run the scalar functions above themselves (compiled loops), so the
# numpy reference and the compiled kernels apply the very same arithmetic.

def spawn_distances(table: np.ndarray, rows: np.ndarray, normal: np.ndarray) -> np.ndarray:
    """:func:`spawn_distance_1` over ``rows`` (n,) of a spawn table and their unit normals
    ``normal`` (n, 3): (n,)."""
    rows = np.ascontiguousarray(rows, np.int64)
    out = np.empty(rows.shape[0])
    _spawn_rows(_f64(table), rows, _f64(normal), out)
    return out


def end_distances(y: np.ndarray, normal: np.ndarray, r: np.ndarray, floor: float) -> np.ndarray:
    """:func:`end_distance_1` over emitter points ``y`` (n, 3), their normals (n, 3) and
    the shadow rays' lengths ``r`` (n,): (n,)."""
    out = np.empty(y.shape[0])
    _end_rows(_f64(y), _f64(normal), _f64(r, (y.shape[0],)), float(floor), out)
    return out


def on_plane(table: np.ndarray, tri: np.ndarray, p: np.ndarray, g: np.ndarray) -> np.ndarray:
    """:func:`on_plane_1` over hits: triangles ``tri`` (n,), points ``p`` and unit normals
    ``g`` (n, 3); returns (n, 3)."""
    tri = np.ascontiguousarray(tri, np.int64)
    out = np.empty((tri.shape[0], 3))
    _on_plane_rows(_f64(table), tri, _f64(p), _f64(g), out)
    return out


def group_max(group: np.ndarray, values: np.ndarray, n: int, initial: float) -> np.ndarray:
    """Column-wise maxima of ``values`` (k, c) per ``group`` (k,) in ``0..n-1``: (n, c),
    ``initial`` for empty groups."""
    out = np.full((n, values.shape[1]), initial, np.float64)
    for c in range(values.shape[1]):
        np.maximum.at(out[:, c], group, values[:, c])   # (a view: fills ``out``)
    return out


def tables(triangles: np.ndarray, tri_patch: np.ndarray, geometric: np.ndarray,
           floor: float) -> tuple[np.ndarray, np.ndarray]:
    """Spawn tables of BVH ``triangles`` (T, 3, 3) owned by ``tri_patch`` (T,), given each
    patch's ``geometric`` tolerance (P,) (0 for flat patches) and the scene's ``floor``:
    per triangle (T, 7) (magnitudes, extra, corner 0) and per patch (P, 4) (the largest
    magnitudes over the patch's triangles, extra)."""
    extra = floor + np.asarray(geometric, np.float64)
    mag = np.abs(triangles).max(axis=1) if triangles.size else np.zeros((0, 3))
    tri = np.column_stack([mag, extra[tri_patch], triangles.reshape(-1, 3, 3)[:, 0]])
    patch = np.zeros((extra.shape[0], 4))
    patch[:, :3] = group_max(tri_patch, mag, extra.shape[0], 0.0)
    patch[:, 3] = extra
    return np.ascontiguousarray(tri, np.float64), np.ascontiguousarray(patch, np.float64)
