"""Exact unoccluded light of planar polygons of uniform radiance (Lambert's formula).

The irradiance at a point ``x`` with unit normal ``n`` from a polygon of radiance ``L``,
nothing in the way, is ``L * Phi`` with ``Phi = int cos(theta_x) dw`` over the polygon's solid
angle (the projected solid angle; ``Phi / pi`` is the differential configuration factor).
For a polygon lying wholly in front of ``x``'s tangent plane, with corners ``r_i`` relative to
``x``,

    Phi = 1/2 |sum_i gamma_i n . unit(r_i x r_(i+1))|,   gamma_i = angle(r_i, r_(i+1))

(Lambert 1760; Arvo, "Applications of Irradiance Tensors", SIGGRAPH 1995, eq. 11). A polygon
that crosses the tangent plane is clipped to ``n . r >= 0`` first (the part behind
contributes nothing to the cosine-weighted integral), and an emitter that only emits from its
front gives nothing to points on or behind its plane.

The path tracer uses it as a control variate for next-event estimation
(:func:`usdrad.trace.kernels.begin_vertex`): the exact unoccluded light of every such emitter,
plus a shadow-ray estimate of the part that is blocked, ``w (V - 1)``.

Polygon rows (:meth:`usdrad.trace.lights.Emitters.exact_tables`), (Q, 19) float64: up to four
corners (0:12, in order around the polygon), the emitting side's unit normal (12:15), the
radiance (15:18) and the number of corners (18: 3 or 4).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

_JIT = dict(cache=True, nogil=True, error_model="numpy")

#: Columns of a polygon row.
CORNERS, NORMAL, RADIANCE, COUNT = 0, 12, 15, 18
WIDTH = 19


@njit(inline="always")
def _edge(a0, a1, a2, b0, b1, b2, n0, n1, n2):
    """``gamma n . unit(a x b)`` of one edge seen from the origin (0 for a degenerate edge)."""
    c0 = a1 * b2 - a2 * b1
    c1 = a2 * b0 - a0 * b2
    c2 = a0 * b1 - a1 * b0
    s = math.sqrt(c0 * c0 + c1 * c1 + c2 * c2)
    if not s > 0:
        return 0.0
    gamma = math.atan2(s, a0 * b0 + a1 * b1 + a2 * b2)
    return gamma * (n0 * c0 + n1 * c1 + n2 * c2) / s


@njit(inline="always")
def projected_solid_angle_1(poly, q, x0, x1, x2, n0, n1, n2):
    """``Phi`` of polygon row ``q`` of ``poly`` (Q, 19) at point ``x`` with unit normal ``n``:
    the cosine-weighted solid angle of its part in front of ``x``'s tangent plane, 0 where
    ``x`` is not in front of the polygon's emitting side."""
    k = int(poly[q, COUNT])
    e0, e1, e2 = poly[q, NORMAL], poly[q, NORMAL + 1], poly[q, NORMAL + 2]
    if not ((x0 - poly[q, 0]) * e0 + (x1 - poly[q, 1]) * e1 + (x2 - poly[q, 2]) * e2) > 0:
        return 0.0
    # Sutherland-Hodgman against n . r >= 0, streamed: each kept or cut corner closes the
    # edge from the previous one, so no corner list is ever stored
    total = 0.0
    seen = 0
    f0 = f1 = f2 = p0 = p1 = p2 = 0.0
    for i in range(k):
        j = i + 1 if i + 1 < k else 0
        a0, a1, a2 = poly[q, 3 * i] - x0, poly[q, 3 * i + 1] - x1, poly[q, 3 * i + 2] - x2
        b0, b1, b2 = poly[q, 3 * j] - x0, poly[q, 3 * j + 1] - x1, poly[q, 3 * j + 2] - x2
        ha = a0 * n0 + a1 * n1 + a2 * n2
        hb = b0 * n0 + b1 * n1 + b2 * n2
        for step in range(2):
            if step == 0:
                if not ha >= 0:
                    continue
                v0, v1, v2 = a0, a1, a2
            else:
                if (ha >= 0) == (hb >= 0):
                    continue
                t = ha / (ha - hb)
                v0, v1, v2 = a0 + t * (b0 - a0), a1 + t * (b1 - a1), a2 + t * (b2 - a2)
            if seen == 0:
                f0, f1, f2 = v0, v1, v2
            else:
                total += _edge(p0, p1, p2, v0, v1, v2, n0, n1, n2)
            p0, p1, p2 = v0, v1, v2
            seen += 1
    if seen < 3:
        return 0.0
    total += _edge(p0, p1, p2, f0, f1, f2, n0, n1, n2)
    return 0.5 * abs(total)


@njit(inline="always")
def exact_light_1(poly, x0, x1, x2, n0, n1, n2):
    """Unoccluded irradiance ``sum_q L_q Phi_q`` at ``x`` from every row of ``poly``: 3 floats
    (rows added in order, so every caller gets the same rounding)."""
    s0 = s1 = s2 = 0.0
    for q in range(poly.shape[0]):
        phi = projected_solid_angle_1(poly, q, x0, x1, x2, n0, n1, n2)
        s0 += poly[q, RADIANCE] * phi
        s1 += poly[q, RADIANCE + 1] * phi
        s2 += poly[q, RADIANCE + 2] * phi
    return s0, s1, s2


@njit(**_JIT)
def projected_solid_angles(poly, x, n, out):
    """``Phi`` of every polygon at every point: ``x``, ``n`` (m, 3) -> ``out`` (m, Q)."""
    for i in range(x.shape[0]):
        for q in range(poly.shape[0]):
            out[i, q] = projected_solid_angle_1(poly, q, x[i, 0], x[i, 1], x[i, 2],
                                                n[i, 0], n[i, 1], n[i, 2])


@njit(**_JIT)
def exact_light(poly, x, n, out):
    """:func:`exact_light_1` at every point: ``x``, ``n`` (m, 3) -> ``out`` (m, 3)."""
    for i in range(x.shape[0]):
        out[i, 0], out[i, 1], out[i, 2] = exact_light_1(poly, x[i, 0], x[i, 1], x[i, 2],
                                                        n[i, 0], n[i, 1], n[i, 2])


def polygon_rows(corners, normal, radiance) -> np.ndarray:
    """Polygon rows (Q, 19) from ``corners`` (Q, k, 3) (k = 3 or 4), ``normal`` and
    ``radiance`` (Q, 3)."""
    corners = np.asarray(corners, np.float64)
    q, k = corners.shape[0], corners.shape[1] if corners.ndim == 3 else 0
    rows = np.zeros((q, WIDTH))
    if q:
        rows[:, : 3 * k] = corners.reshape(q, 3 * k)
        rows[:, NORMAL:NORMAL + 3] = normal
        rows[:, RADIANCE:RADIANCE + 3] = radiance
        rows[:, COUNT] = k
    return rows
