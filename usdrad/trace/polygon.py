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

The path tracer's next-event estimation samples these emitters exactly in proportion to their
unoccluded light (:func:`exact_sample_1`): a triangle ``q`` with probability
``luma(L_q) Phi_q / sum``, then a direction on it with density ``cos+ / Phi_q`` (uniform in
solid angle by Arvo's map, "Stratified Sampling of Spherical Triangles", SIGGRAPH 1995, and
rejection on the cosine under a bound of it over the triangle). Every sample then carries the
same weight, the exact unoccluded light (for emitters of one colour), so the estimate is
``E_unoccluded * V``: no variance where the light is in full view nor where it is hidden, only
in penumbrae. Emitters are triangles here (a rectangle is two). Only a path's first
:data:`EXACT_DEPTH` vertices sample them so (deeper ones by area, shared with bounce hits:
their direct light is averaged over the bounce anyway). Engines use it only when asked
(``usdrad bake --exact-lights``, ``Engine.build(exact=True)``): on the Cornell box's cells
it still costs more time than the variance it saves (docs/lights.md).

Polygon rows (:meth:`usdrad.trace.lights.Emitters.exact_tables`), (Q, 20) float64: up to four
corners (0:12, in order around the polygon), the emitting side's unit normal (12:15), the
radiance (15:18), the number of corners (18: 3 or 4) and the radiance's luma (19).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

_JIT = dict(cache=True, nogil=True, error_model="numpy")

#: Columns of a polygon row.
CORNERS, NORMAL, RADIANCE, COUNT, LUMA = 0, 12, 15, 18, 19
WIDTH = 20
#: Most cosine rejections per sample (the sample's weight divides by the chance that one of
#: them is accepted, so a rare miss costs variance, never bias).
TRIES = 32
#: Path vertices ``0 .. EXACT_DEPTH - 1`` sample the exact emitters this way; deeper ones
#: sample them by area and share them with bounce hits (balance heuristic) as the other
#: emissive triangles: an element's own direct light is what its average sees, while a
#: deeper vertex's direct light is averaged over the bounce anyway, and costs the polygon
#: work at every vertex for little.
EXACT_DEPTH = 1
#: ``tri_glows`` of a triangle that emits nothing (no path gets this deep).
NEVER = 1 << 62
_SCALE32 = 1.0 / 4294967296.0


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
    if k == 3:
        # a triangle wholly in front of the tangent plane (the usual case): no clipping
        a0, a1, a2 = poly[q, 0] - x0, poly[q, 1] - x1, poly[q, 2] - x2
        b0, b1, b2 = poly[q, 3] - x0, poly[q, 4] - x1, poly[q, 5] - x2
        c0, c1, c2 = poly[q, 6] - x0, poly[q, 7] - x1, poly[q, 8] - x2
        if (a0 * n0 + a1 * n1 + a2 * n2 >= 0 and b0 * n0 + b1 * n1 + b2 * n2 >= 0
                and c0 * n0 + c1 * n1 + c2 * n2 >= 0):
            return 0.5 * abs(_edge(a0, a1, a2, b0, b1, b2, n0, n1, n2)
                             + _edge(b0, b1, b2, c0, c1, c2, n0, n1, n2)
                             + _edge(c0, c1, c2, a0, a1, a2, n0, n1, n2))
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


@njit(**_JIT)
def projected_solid_angles(poly, x, n, out):
    """``Phi`` of every polygon at every point: ``x``, ``n`` (m, 3) -> ``out`` (m, Q)."""
    for i in range(x.shape[0]):
        for q in range(poly.shape[0]):
            out[i, q] = projected_solid_angle_1(poly, q, x[i, 0], x[i, 1], x[i, 2],
                                                n[i, 0], n[i, 1], n[i, 2])


def polygon_rows(corners, normal, radiance, luma=(0.2126, 0.7152, 0.0722)) -> np.ndarray:
    """Polygon rows (Q, 20) from ``corners`` (Q, k, 3) (k = 3 or 4), ``normal`` and
    ``radiance`` (Q, 3)."""
    corners = np.asarray(corners, np.float64)
    q, k = corners.shape[0], corners.shape[1] if corners.ndim == 3 else 0
    rows = np.zeros((q, WIDTH))
    if q:
        rows[:, : 3 * k] = corners.reshape(q, 3 * k)
        rows[:, NORMAL:NORMAL + 3] = normal
        rows[:, RADIANCE:RADIANCE + 3] = radiance
        rows[:, COUNT] = k
        rows[:, LUMA] = np.asarray(radiance, np.float64) @ np.asarray(luma, np.float64)
    return rows


@njit(inline="always")
def _unit(a0, a1, a2):
    r = math.sqrt(a0 * a0 + a1 * a1 + a2 * a2)
    return a0 / r, a1 / r, a2 / r


@njit(inline="always")
def _cross(a0, a1, a2, b0, b1, b2):
    return a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0


@njit(inline="always")
def _side(a0, a1, a2, b0, b1, b2, n0, n1, n2):
    """``n . (a x b)``."""
    c0, c1, c2 = _cross(a0, a1, a2, b0, b1, b2)
    return n0 * c0 + n1 * c1 + n2 * c2


@njit(inline="always")
def _arc_top2(na, nb, ab, nc):
    """Largest ``n . w`` inside the great-circle arc from unit ``a`` to unit ``b`` (shorter
    than pi), or -1 where it lies at an end, from ``n . a``, ``n . b``, ``a . b`` and
    ``n . (a x b)``: the top is the unit projection ``t`` of ``n`` on the arc's plane, with
    ``n . t = sqrt(1 - (n . c)^2 / |a x b|^2)``; it lies inside where
    ``(a x t) . c >= 0`` and ``(t x b) . c >= 0``, that is (with ``c = a x b``)
    ``n.b - (a.b)(n.a) >= 0`` and ``n.a - (a.b)(n.b) >= 0``."""
    s2 = 1.0 - ab * ab
    if not s2 > 0:
        return -1.0
    if nb - ab * na >= 0 and na - ab * nb >= 0:
        return math.sqrt(max(0.0, 1.0 - nc * nc / s2))
    return -1.0


@njit(inline="always")
def exact_sample_1(poly, phi, x0, x1, x2, n0, n1, n2, u_pick, u1, u2, seed):
    """One next-event sample of the exact emitters ``poly`` (Q, 20) (triangles) at ``x``
    with unit normal ``n``, drawn in proportion to their unoccluded light.

    ``u_pick``, ``u1``, ``u2``: uniforms of the triangle's pick and of the first direction;
    ``seed`` (uint64) hashes those of the cosine test and of later tries. ``phi`` (>= Q,)
    scratch. Returns ``(ok, q, w0, w1, w2, t, g0, g1, g2)``: whether there is a sample, its
    triangle, unit direction, distance to the triangle's plane along it and the weight per
    unit selection probability (``L_q * sum_j luma_j Phi_j / luma_q`` over the chance of an
    accepted try: the exact unoccluded light itself for emitters of one colour).
    """
    nq = poly.shape[0]
    total = 0.0
    for q in range(nq):
        phi[q] = projected_solid_angle_1(poly, q, x0, x1, x2, n0, n1, n2)
        total += poly[q, LUMA] * phi[q]
    if not total > 0:
        return False, -1, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
    target = u_pick * total
    acc = 0.0
    q = -1
    for j in range(nq):
        if phi[j] > 0:
            q = j
            acc += poly[j, LUMA] * phi[j]
            if target < acc:
                break
    a0, a1, a2 = _unit(poly[q, 0] - x0, poly[q, 1] - x1, poly[q, 2] - x2)
    b0, b1, b2 = _unit(poly[q, 3] - x0, poly[q, 4] - x1, poly[q, 5] - x2)
    c0, c1, c2 = _unit(poly[q, 6] - x0, poly[q, 7] - x1, poly[q, 8] - x2)
    ab = a0 * b0 + a1 * b1 + a2 * b2
    bc = b0 * c0 + b1 * c1 + b2 * c2
    ac = c0 * a0 + c1 * a1 + c2 * a2
    na = a0 * n0 + a1 * n1 + a2 * n2
    nb = b0 * n0 + b1 * n1 + b2 * n2
    nc = c0 * n0 + c1 * n1 + c2 * n2
    # the interior angle alpha at a, as its cosine ca and sine sa (the map needs no more): from
    # the planes (a, b) and (a, c), |a x b| |a x c| cos = b.c - (a.b)(a.c) and
    # |a x b| |a x c| sin = |a . (b x c)|
    e0, e1, e2 = _cross(b0, b1, b2, c0, c1, c2)
    vol = abs(a0 * e0 + a1 * e1 + a2 * e2)
    cs = bc - ab * ac
    hyp = math.sqrt(cs * cs + vol * vol)
    if not hyp > 0:
        return False, -1, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
    ca, sa = cs / hyp, vol / hyp
    # the solid angle by Van Oosterom and Strackee's formula (one arctangent, not the
    # angle sum's three): tan(area / 2) = |a . (b x c)| / (1 + a.b + b.c + c.a)
    area = 2.0 * math.atan2(vol, 1.0 + ab + bc + ac)
    # a bound of the cosine over the triangle: its corners, its edges' tops, 1 if n is inside
    top = max(max(na, nb), nc)
    s_ab = _side(a0, a1, a2, b0, b1, b2, n0, n1, n2)
    s_bc = _side(b0, b1, b2, c0, c1, c2, n0, n1, n2)
    s_ca = _side(c0, c1, c2, a0, a1, a2, n0, n1, n2)
    top = max(top, _arc_top2(na, nb, ab, s_ab))
    top = max(top, _arc_top2(nb, nc, bc, s_bc))
    top = max(top, _arc_top2(nc, na, ac, s_ca))
    if (s_ab >= 0 and s_bc >= 0 and s_ca >= 0) or (s_ab <= 0 and s_bc <= 0 and s_ca <= 0):
        top = 1.0
    top = min(top, 1.0)
    if not (area > 0 and top > 0):
        return False, -1, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
    # Arvo's map: C' on arc AC cuts a sub-triangle ABC' of area u1 * area; then a point on
    # arc BC' by the cosine u2 leaves uniform density over the triangle
    o0, o1, o2 = _unit(c0 - ac * a0, c1 - ac * a1, c2 - ac * a2)
    v1, v2 = u1, u2
    h = seed
    ok = False
    w0 = w1 = w2 = 0.0
    tries = 0
    while tries < TRIES:
        if tries > 0:
            h = (h ^ (h >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
            h = (h ^ (h >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
            h = h ^ (h >> np.uint64(31))
            v1 = np.float64(h >> np.uint64(32)) * _SCALE32
            v2 = np.float64(h & np.uint64(0xFFFFFFFF)) * _SCALE32
        h = (h + np.uint64(0x9E3779B97F4A7C15))
        h = (h ^ (h >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
        h = (h ^ (h >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
        h = h ^ (h >> np.uint64(31))
        v3 = np.float64(h >> np.uint64(32)) * _SCALE32
        tries += 1
        sub = v1 * area
        sn, cn = math.sin(sub), math.cos(sub)
        ss, ts = sn * ca - cn * sa, cn * ca + sn * sa
        uu = ts - ca
        vv = ss + sa * ab
        qq = ((vv * ts - uu * ss) * ca - vv) / ((vv * ss + uu * ts) * sa)
        qq = min(max(qq, -1.0), 1.0)
        rq = math.sqrt(max(0.0, 1.0 - qq * qq))
        k0, k1, k2 = qq * a0 + rq * o0, qq * a1 + rq * o1, qq * a2 + rq * o2
        d = k0 * b0 + k1 * b1 + k2 * b2
        z = min(max(1.0 - v2 * (1.0 - d), -1.0), 1.0)
        p0, p1, p2 = k0 - d * b0, k1 - d * b1, k2 - d * b2
        pl = math.sqrt(p0 * p0 + p1 * p1 + p2 * p2)
        rz = math.sqrt(max(0.0, 1.0 - z * z))
        if pl > 0:
            w0, w1, w2 = z * b0 + rz * p0 / pl, z * b1 + rz * p1 / pl, z * b2 + rz * p2 / pl
        else:
            w0, w1, w2 = b0, b1, b2
        cos_x = w0 * n0 + w1 * n1 + w2 * n2
        if cos_x > 0 and v3 * top < cos_x:
            ok = True
            break
    if not ok:
        return False, -1, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
    en0, en1, en2 = poly[q, NORMAL], poly[q, NORMAL + 1], poly[q, NORMAL + 2]
    den = w0 * en0 + w1 * en1 + w2 * en2
    if not den < 0:
        return False, -1, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
    t = ((poly[q, 0] - x0) * en0 + (poly[q, 1] - x1) * en1 + (poly[q, 2] - x2) * en2) / den
    # the chance that one of TRIES tries is accepted: P(accept) = Phi_q / (top * area)
    p_acc = min(phi[q] / (top * area), 1.0)
    got = 1.0 - (1.0 - p_acc) ** TRIES
    f = total / (poly[q, LUMA] * got)
    return (True, q, w0, w1, w2, t, poly[q, RADIANCE] * f, poly[q, RADIANCE + 1] * f,
            poly[q, RADIANCE + 2] * f)


@njit(**_JIT)
def exact_samples(poly, x, n, u_pick, u1, u2, seed, ok, q, w, t, g):
    """:func:`exact_sample_1` at every point (the numpy reference's twin): ``x``, ``n``
    (m, 3), uniforms (m,), ``seed`` (m,) uint64 -> ``ok`` (m,) bool, ``q`` (m,) int64,
    ``w`` (m, 3), ``t`` (m,), ``g`` (m, 3)."""
    phi = np.empty(max(poly.shape[0], 1))
    for i in range(x.shape[0]):
        (ok[i], q[i], w[i, 0], w[i, 1], w[i, 2], t[i], g[i, 0], g[i, 1],
         g[i, 2]) = exact_sample_1(poly, phi, x[i, 0], x[i, 1], x[i, 2], n[i, 0], n[i, 1],
                                   n[i, 2], u_pick[i], u1[i], u2[i], seed[i])
