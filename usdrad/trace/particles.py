"""Particles from the emitters, for shooting (the collision estimator of random-walk radiosity).

A particle leaves an emitter (chosen by power; a point uniform by area and a cosine
direction, or for distant and dome lights a direction in the light's cone and a point on a
disc beyond the scene's bounding sphere) carrying power. Every front-face hit deposits the
*reflected* power ``rho(y) w`` where it lands; the particle then survives with probability
``q = max(rho)`` and carries ``w rho / q`` on along a cosine direction. The expected reflected
power deposited on an element is ``int_e rho E_irr dA``, so ``B_e = E_e + deposit / A_e``:
each hit costs one closest-hit ray, no shadow rays. Back-face hits absorb (the back of a
surface is black), misses escape.

:class:`Sources` is the emission distribution as flat tables; :func:`emit` starts particles
in free slots, :func:`collide` scores one step's hits and moves survivors on; each hit's
element and reference point come from :func:`locate` (the compiled twin of
:class:`usdrad.mesh.lookup.HitLookup`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from .. import mesh
from ..color import LUMA
from ..sampling import (
    combine,
    concentric_disk_1,
    cos_sin_2pi_1,
    owen_sobol_1d,
    owen_sobol_2d_1,
    path_uniforms_1,
    search_right,
    tangent_frame_1,
)
from ..scene import QUAD, Scene
from .dome import dome_sample_1
from .lights import Emitters
from .offsets import on_plane_1, point_distance_1, spawn_distance_1
from .surface import MAX_LAYERS, TEX_ALBEDO, hit_value_1, passes_1

_JIT = dict(cache=True, nogil=True, error_model="numpy")
#: The hot loops' options: no reference counting (as :data:`usdrad.trace.kernels._HOT`).
_HOT = dict(_JIT, _nrt=False)
PI = math.pi

#: Source kinds (column ``kind`` of :class:`Sources`).
S_TRI, S_RECT, S_DISK, S_SPHERE, S_DISTANT, S_DOME = range(6)

#: Salts of the random streams: particle j of batch b has key ``combine(batch_key(b), j)``.
SHOOT_SALT = np.uint64(0x5400)
SOBOL_SALT = np.uint64(0x5B00)

#: Most Newton steps for the bilinear inverse (as :data:`usdrad.mesh.lookup.NEWTON_STEPS`).
NEWTON_STEPS = 8


@dataclass
class Sources:
    """Every emitter as a row of flat tables, chosen by power.

    Attributes
    ----------
    kind : (S,) int64
        ``S_*`` of each source.
    table : (S, 16) float64
        Columns 0:3 first vertex / centre / direction to the light, 3:6 and 6:9 the two
        axes or edges, 9:12 normal, 12:15 the source's RGB power (W, scene units), 15 radius
        or cos(half angle).
    cdf, prob : (S,) float64
        Selection by luminance power.
    power : (3,) float64
        Total emitted power.
    centre : (3,), radius : float
        The scene's bounding sphere (distant and dome particles start beyond it).
    """

    kind: np.ndarray
    table: np.ndarray
    cdf: np.ndarray
    prob: np.ndarray
    power: np.ndarray
    centre: np.ndarray
    radius: float

    @property
    def empty(self) -> bool:
        return self.kind.size == 0

    @classmethod
    def build(cls, scene: Scene, em: Emitters, triangles: np.ndarray, floor: float) -> Sources:
        """From the engine's emitters and BVH triangles (T, 3, 3) (the bounding sphere is the
        triangles' box's, grown by a millionth and by the smallest ray offset ``floor``)."""
        pts = triangles.reshape(-1, 3)
        if pts.size:
            lo, hi = pts.min(axis=0), pts.max(axis=0)
        else:
            lo = hi = np.zeros(3)
        centre = 0.5 * (lo + hi)
        radius = float(0.5 * np.linalg.norm(hi - lo) * (1 + 1e-6) + 10 * floor)
        disc = np.pi * radius**2
        rows, kinds = [], []

        def add(kind, origin, a, b, n, power, extra):
            row = np.zeros(16)
            row[0:3], row[3:6], row[6:9], row[9:12] = origin, a, b, n
            row[12:15], row[15] = power, extra
            rows.append(row)
            kinds.append(kind)

        for k in range(em.tri.size):
            add(S_TRI, em.tri_v0[k], em.tri_e1[k], em.tri_e2[k], em.tri_n[k],
                np.pi * em.tri_rad[k] * em.tri_area[k], 0.0)
        for lt in em.rect:
            add(S_RECT, lt.center, lt.axis_u, lt.axis_v, lt.normal,
                np.pi * np.asarray(lt.radiance) * lt.area, 0.0)
        for lt in em.disk:
            add(S_DISK, lt.center, lt.axis_u, lt.axis_v, lt.normal,
                np.pi * np.asarray(lt.radiance) * lt.area, 0.0)
        for lt in em.sphere:
            add(S_SPHERE, lt.center, np.zeros(3), np.zeros(3), np.zeros(3),
                np.pi * np.asarray(lt.radiance) * lt.area, lt.radius)
        for lt in em.distant:
            # directions uniform in the cone, points on a disc across each direction
            add(S_DISTANT, lt.to_light, np.zeros(3), np.zeros(3), np.zeros(3),
                np.asarray(lt.radiance) * lt.solid_angle * disc, lt.cos_half)
        if np.any(em.env > 0):
            add(S_DOME, np.zeros(3), np.zeros(3), np.zeros(3), np.zeros(3),
                em.env * 4 * np.pi * disc, 0.0)
        if em.dome.active:
            # a textured dome (column 15 = 1): directions from its texel distribution
            add(S_DOME, np.zeros(3), np.zeros(3), np.zeros(3), np.zeros(3),
                em.dome.integral * disc, 1.0)
        table = np.array(rows).reshape(-1, 16)
        kind = np.array(kinds, np.int64)
        lum = np.maximum(table[:, 12:15] @ LUMA, 0.0) if kind.size else np.zeros(0)
        keep = lum > 0
        table, kind, lum = table[keep], kind[keep], lum[keep]
        total = lum.sum()
        prob = lum / total if total > 0 else lum
        cdf = np.cumsum(prob)
        if cdf.size:
            cdf[-1] = 1.0
        return cls(kind, np.ascontiguousarray(table), cdf, prob,
                   table[:, 12:15].sum(axis=0) if kind.size else np.zeros(3), centre, radius)


def job_key(seed: int, job: int) -> np.uint64:
    """The random stream of one job of particles (each job is an independent replicate:
    its own streams and its own scrambled Sobol emission)."""
    return combine(combine(np.uint64(seed), SHOOT_SALT), np.uint64(job))


@njit(inline="always")
def _cosine_dir(n0, n1, n2, u1, u2):
    r = math.sqrt(u1)
    cp, sp = cos_sin_2pi_1(u2)
    hx, hy = r * cp, r * sp
    hz = math.sqrt(max(0.0, 1.0 - u1))
    t, b = tangent_frame_1(n0, n1, n2)
    return (t[0] * hx + b[0] * hy + n0 * hz, t[1] * hx + b[1] * hy + n1 * hz,
            t[2] * hx + b[2] * hy + n2 * hz)


@njit(inline="always")
def _disc_start(w0, w1, w2, centre, radius, a, b):
    """Origin on the disc of ``radius`` across direction ``-w`` beyond the bounding sphere,
    at disc point (a, b) of the unit disc; the particle travels along ``-w``."""
    t, s = tangent_frame_1(w0, w1, w2)
    return (centre[0] + radius * (w0 + a * t[0] + b * s[0]),
            centre[1] + radius * (w1 + a * t[1] + b * s[1]),
            centre[2] + radius * (w2 + a * t[2] + b * s[2]))


@njit(**_HOT)
def emit(first, last, m, key, sobol, depth, keys, org, dirs, weight, index,
         kind, table, cdf, prob, centre, radius, floor, dome):
    """Start particles ``first .. last - 1`` of one batch in the free slots ``m..W-1``.

    ``key`` is the batch's stream, ``sobol`` (3,) uint64 its scrambling seeds (emitter pick;
    point; direction: the emission is stratified over the batch's particles). Slot state:
    ``depth`` (W,) int64 (0), ``keys`` (W,) uint64, ``org``/``dirs`` (W, 3) float64,
    ``weight`` (W, 3) (RGB power), ``index`` (W,) int64 (the particle number). Sources as
    :class:`Sources`; ``dome`` the textured dome's tables
    (:meth:`usdrad.trace.lights.Emitters.dome_tables`).

    Returns ``(m, next)``: slots in use and the first particle not yet started.
    """
    cap = depth.shape[0]
    j = first
    count = cdf.shape[0]
    while j < last and m < cap:
        idx = np.uint64(j)
        u_pick = owen_sobol_1d(sobol[0], idx)
        u1, u2 = owen_sobol_2d_1(sobol[1], idx)
        u3, u4 = owen_sobol_2d_1(sobol[2], idx)
        pick = min(search_right(cdf, u_pick), count - 1)
        k = kind[pick]
        inv_p = 1.0 / prob[pick]
        p0, p1, p2 = table[pick, 12], table[pick, 13], table[pick, 14]
        if k <= S_DISK:
            if k == S_TRI:
                su = math.sqrt(u1)
                a, b = su * (1.0 - u2), su * u2
            elif k == S_RECT:
                a, b = 2 * u1 - 1, 2 * u2 - 1
            else:
                a, b = concentric_disk_1(u1, u2)
            n0, n1, n2 = table[pick, 9], table[pick, 10], table[pick, 11]
            x0 = table[pick, 0] + a * table[pick, 3] + b * table[pick, 6]
            x1 = table[pick, 1] + a * table[pick, 4] + b * table[pick, 7]
            x2 = table[pick, 2] + a * table[pick, 5] + b * table[pick, 8]
            off = point_distance_1(x0, x1, x2, n0, n1, n2, floor)
            x0, x1, x2 = x0 + off * n0, x1 + off * n1, x2 + off * n2
            d0, d1, d2 = _cosine_dir(n0, n1, n2, u3, u4)
        elif k == S_SPHERE:
            z = 1.0 - 2.0 * u1
            rz = math.sqrt(max(0.0, 1.0 - z * z))
            cp, sp = cos_sin_2pi_1(u2)
            n0, n1, n2 = rz * cp, rz * sp, z
            rad = table[pick, 15]
            x0 = table[pick, 0] + rad * n0
            x1 = table[pick, 1] + rad * n1
            x2 = table[pick, 2] + rad * n2
            off = point_distance_1(x0, x1, x2, n0, n1, n2, floor)
            x0, x1, x2 = x0 + off * n0, x1 + off * n1, x2 + off * n2
            d0, d1, d2 = _cosine_dir(n0, n1, n2, u3, u4)
        else:
            if k == S_DISTANT:
                # a direction towards the light, uniform in its cone
                cos_max = table[pick, 15]
                cos_t = 1.0 - u1 * (1.0 - cos_max)
                sin_t = math.sqrt(max(0.0, 1.0 - cos_t * cos_t))
                cp, sp = cos_sin_2pi_1(u2)
                ax0, ax1, ax2 = table[pick, 0], table[pick, 1], table[pick, 2]
                t, b = tangent_frame_1(ax0, ax1, ax2)
                w0 = t[0] * sin_t * cp + b[0] * sin_t * sp + ax0 * cos_t
                w1 = t[1] * sin_t * cp + b[1] * sin_t * sp + ax1 * cos_t
                w2 = t[2] * sin_t * cp + b[2] * sin_t * sp + ax2 * cos_t
            elif table[pick, 15] > 0:
                # a textured dome: power L(w) disc / pdf(w) along a direction from its map
                w0, w1, w2, pdf_d, e0, e1, e2 = dome_sample_1(dome, u1, u2)
                f = PI * radius * radius / pdf_d if pdf_d > 0 else 0.0
                p0, p1, p2 = e0 * f, e1 * f, e2 * f
                if not pdf_d > 0:
                    w0, w1, w2 = 0.0, 1.0, 0.0
            else:
                z = 1.0 - 2.0 * u1
                rz = math.sqrt(max(0.0, 1.0 - z * z))
                cp, sp = cos_sin_2pi_1(u2)
                w0, w1, w2 = rz * cp, rz * sp, z
            inv = 1.0 / math.sqrt(w0 * w0 + w1 * w1 + w2 * w2)
            w0, w1, w2 = w0 * inv, w1 * inv, w2 * inv
            a, b = concentric_disk_1(u3, u4)
            x0, x1, x2 = _disc_start(w0, w1, w2, centre, radius, a, b)
            d0, d1, d2 = -w0, -w1, -w2
        depth[m] = 0
        keys[m] = combine(key, idx)
        index[m] = j
        org[m, 0], org[m, 1], org[m, 2] = x0, x1, x2
        dirs[m, 0], dirs[m, 1], dirs[m, 2] = d0, d1, d2
        weight[m, 0], weight[m, 1], weight[m, 2] = p0 * inv_p, p1 * inv_p, p2 * inv_p
        m += 1
        j += 1
    return m, j


@njit(inline="always")
def _bilinear(c, p, k, u, v):
    """Coordinate ``k`` of the bilinear patch point at (u, v) and of its u and v tangents."""
    q0, q1, q2, q3 = c[p, 0, k], c[p, 1, k], c[p, 2, k], c[p, 3, k]
    return (((1 - u) * (1 - v) * q0 + u * (1 - v) * q1 + u * v * q2 + (1 - u) * v * q3),
            (1 - v) * (q1 - q0) + v * (q2 - q3), (1 - u) * (q3 - q0) + u * (q2 - q1))


@njit(inline="always")
def _inverse_bilinear_2d(inverse, p, r0, r1, r2):
    """(u, v) of a point ``r`` (from corner 0) on a planar bilinear quad, in closed form.

    In the quad's plane (axes in ``inverse[p, 0:6]``) ``h = e u + f v + g u v`` with
    ``e = c1 - c0``, ``f = c3 - c0``, ``g = c0 - c1 + c2 - c3`` (``inverse[p, 6:12]``); v is
    a root of ``k2 v^2 + k1 v + k0 = 0``, taken by the cancellation-free pair
    ``q = -(k1 + sign(k1) sqrt(disc)) / 2``, ``v = k0 / q`` or ``q / k2`` (the first is the
    one that stays in the quad as it tends to a parallelogram), then u by least squares.
    """
    h0 = inverse[p, 0] * r0 + inverse[p, 1] * r1 + inverse[p, 2] * r2
    h1 = inverse[p, 3] * r0 + inverse[p, 4] * r1 + inverse[p, 5] * r2
    e0, e1, f0, f1 = inverse[p, 6], inverse[p, 7], inverse[p, 8], inverse[p, 9]
    g0, g1 = inverse[p, 10], inverse[p, 11]
    k2 = g0 * f1 - g1 * f0
    k1 = (e0 * f1 - e1 * f0) + (h0 * g1 - h1 * g0)
    k0 = h0 * e1 - h1 * e0
    disc = max(k1 * k1 - 4.0 * k0 * k2, 0.0)
    q = -0.5 * (k1 + math.copysign(math.sqrt(disc), k1))
    v = k0 / q if q != 0.0 else 0.0
    if not -1e-9 <= v <= 1.0 + 1e-9 and k2 != 0.0:
        v = q / k2
    a0, a1 = e0 + g0 * v, e1 + g1 * v
    b0, b1 = h0 - f0 * v, h1 - f1 * v
    den = a0 * a0 + a1 * a1
    u = (a0 * b0 + a1 * b1) / den if den > 0 else 0.0
    return u, v


@njit(inline="always")
def _invert_patch(quad, corners, p, y0, y1, y2):
    """(u, v) of a world point on (or next to) patch ``p`` (as
    :func:`usdrad.mesh.lookup.invert_patch_map`)."""
    c = corners
    if not quad:
        e10, e11, e12 = c[p, 1, 0] - c[p, 0, 0], c[p, 1, 1] - c[p, 0, 1], c[p, 1, 2] - c[p, 0, 2]
        e20, e21, e22 = c[p, 2, 0] - c[p, 0, 0], c[p, 2, 1] - c[p, 0, 1], c[p, 2, 2] - c[p, 0, 2]
        r0, r1, r2 = y0 - c[p, 0, 0], y1 - c[p, 0, 1], y2 - c[p, 0, 2]
        a = e10 * e10 + e11 * e11 + e12 * e12
        b = e10 * e20 + e11 * e21 + e12 * e22
        d = e20 * e20 + e21 * e21 + e22 * e22
        ru = e10 * r0 + e11 * r1 + e12 * r2
        rv = e20 * r0 + e21 * r1 + e22 * r2
        det = a * d - b * b
        inv = 1.0 / det if det > 0 else 0.0
        u = min(max((d * ru - b * rv) * inv, 0.0), 1.0)
        v = min(max((a * rv - b * ru) * inv, 0.0), 1.0)
        if u + v > 1.0:
            s = u + v
            u, v = u / s, v / s
        return u, v
    u = 0.5
    v = 0.5
    for _ in range(NEWTON_STEPS):
        x0, xu0, xv0 = _bilinear(c, p, 0, u, v)
        x1, xu1, xv1 = _bilinear(c, p, 1, u, v)
        x2, xu2, xv2 = _bilinear(c, p, 2, u, v)
        r0, r1, r2 = y0 - x0, y1 - x1, y2 - x2
        a = xu0 * xu0 + xu1 * xu1 + xu2 * xu2
        b = xu0 * xv0 + xu1 * xv1 + xu2 * xv2
        d = xv0 * xv0 + xv1 * xv1 + xv2 * xv2
        ru = xu0 * r0 + xu1 * r1 + xu2 * r2
        rv = xv0 * r0 + xv1 * r1 + xv2 * r2
        det = a * d - b * b
        inv = 1.0 / det if det > 0 else 0.0
        du = (d * ru - b * rv) * inv
        dv = (a * rv - b * ru) * inv
        u += du
        v += dv
        if abs(du) + abs(dv) <= 1e-13:
            break
    return min(max(u, 0.0), 1.0), min(max(v, 0.0), 1.0)


@njit(inline="always")
def _find(codes, order, lo, hi, k):
    """Row of code ``k`` among ``codes[lo:hi]`` (sorted), -1 if absent."""
    end = hi
    while lo < hi:
        mid = (lo + hi) >> 1
        if codes[mid] < k:
            lo = mid + 1
        else:
            hi = mid
    if lo < end and codes[lo] == k:
        return order[lo]
    return -1


@njit(inline="always")
def _locate(p, y0, y1, y2, kind, corners, inverse, codes, order, start, lo_level, hi_level,
           grid_off, grid_rows, uvi, res):
    """Leaf of patch ``p`` under world point y and its reference point there.

    (u, v) of y by the patch's inverse (``inverse`` (P, 16), :func:`patch_inverses`:
    one linear map on affine patches, the roots of a quadratic on planar bilinear quads,
    Newton steps on folded ones). Then the leaf: a uniform quad patch (``grid_off[p] >= 0``) reads
    its row from ``grid_rows`` (its 4^L leaves as a 2^L x 2^L grid, row-major in v);
    other patches descend their quadtree from their shallowest leaf level (``codes`` (E,)
    the leaves' node codes sorted by (patch, code), ``order`` (E,) their rows, ``start``
    (P + 1,) where each patch's run begins, ``lo_level``/``hi_level`` (P,) its shallowest
    and deepest leaf). Returns ``(row, s, t)``; row -1 where no leaf covers the point.
    """
    quad = kind[p] == QUAD
    mode = inverse[p, 15]
    r0, r1, r2 = y0 - corners[p, 0, 0], y1 - corners[p, 0, 1], y2 - corners[p, 0, 2]
    if mode == 0.0:
        u = inverse[p, 0] * r0 + inverse[p, 1] * r1 + inverse[p, 2] * r2
        v = inverse[p, 3] * r0 + inverse[p, 4] * r1 + inverse[p, 5] * r2
    elif mode == 1.0:
        u, v = _inverse_bilinear_2d(inverse, p, r0, r1, r2)
    else:
        u, v = _invert_patch(quad, corners, p, y0, y1, y2)
    u = min(max(u, 0.0), 1.0)
    v = min(max(v, 0.0), 1.0)
    if not quad and u + v > 1.0:
        sv = u + v
        u, v = u / sv, v / sv
    g = grid_off[p]
    if g >= 0:
        n = 1 << hi_level[p]
        fu, fv = u * n, v * n
        i = min(int(fu), n - 1)
        j = min(int(fv), n - 1)
        return grid_rows[g + j * n + i], fu - i, fv - j
    s, t = u, v
    code = 1
    first, end = start[p], start[p + 1]
    row = -1
    for level in range(hi_level[p] + 1):
        if level >= lo_level[p]:
            row = _find(codes, order, first, end, code)
            if row >= 0:
                break
        if quad:
            hu, hv = s >= 0.5, t >= 0.5
            k = (2 if hu else 3) if hv else (1 if hu else 0)
            s = 2 * s - 1 if hu else 2 * s
            t = 2 * t - 1 if hv else 2 * t
        else:
            if s >= 0.5:
                k = 1
                s, t = 2 * s - 1, 2 * t
            elif t >= 0.5:
                k = 2
                s, t = 2 * s, 2 * t - 1
            elif s + t <= 0.5:
                k = 0
                s, t = 2 * s, 2 * t
            else:
                k = 3
                s, t = 1 - 2 * s, 1 - 2 * t
        code = 4 * code + k
    if row < 0:
        return -1, 0.0, 0.0
    c0u, c0v = uvi[row, 0, 0] / res, uvi[row, 0, 1] / res
    au, av = uvi[row, 1, 0] / res - c0u, uvi[row, 1, 1] / res - c0v
    bu, bv = uvi[row, 3, 0] / res - c0u, uvi[row, 3, 1] / res - c0v
    ru, rv = u - c0u, v - c0v
    det = au * bv - av * bu
    return row, (ru * bv - rv * bu) / det, (au * rv - av * ru) / det


@njit(**_HOT)
def locate(p, y0, y1, y2, kind, corners, inverse, codes, order, start, lo_level, hi_level,
           grid_off, grid_rows, uvi, res):
    """:func:`_locate` on its own (the kernels inline it)."""
    return _locate(p, y0, y1, y2, kind, corners, inverse, codes, order, start, lo_level,
                   hi_level, grid_off, grid_rows, uvi, res)


@njit(**_HOT)
def collide(m, prim, tfar, hu, hv, limit, spawn, depth, keys, org, dirs, weight, index,
            tri_normal, tri_albedo, tri_patch, tri_two_sided, surf, kind, corners, inverse, codes, order,
            start, lo_level, hi_level, grid_off, grid_rows, uvi, res, hit_row, hit_st, hit_w,
            h):
    """Score one step's hits and move the surviving particles on (compacted in place).

    ``prim`` (m,) int32, ``tfar``, ``hu``, ``hv`` (m,) float32 are Embree's answers for the
    slots' rays (the barycentrics read textured albedo through ``surf``,
    :meth:`usdrad.trace.surface.Surface.tables`). A hit on a cut-out (opacity below its
    threshold) passes: the particle goes on from just past it, unchanged (at most
    ``MAX_LAYERS`` times in a row, then the layer counts as opaque, as for rays). A
    front-face hit on patch p appends ``(row, (s, t), rho w)`` at ``h`` of the hit buffers
    ``hit_row`` (H,) int64, ``hit_st`` (H, 2), ``hit_w`` (H, 3) (capacity at least
    ``h + m``); a hit on the back of a double-sided triangle (``tri_two_sided`` (T,) bool)
    bounces without a deposit. Particles go on from the hit projected onto its triangle's
    plane, offset along its normal (to the side they leave to) by the triangle's ``spawn``
    row (T, 7) (:mod:`usdrad.trace.offsets`). Survival ``q = max(rho)``, weight
    ``w rho / q``, a cosine direction about the triangle's normal; a particle ends after
    ``limit`` hits. ``index`` carries the cut-out layers passed since the last collision in
    its high bits.

    Returns ``(alive, h)``.
    """
    tri_tex = surf[5]
    w = 0
    for i in range(m):
        tri = prim[i]
        if tri < 0:
            continue
        d0, d1, d2 = dirs[i, 0], dirs[i, 1], dirs[i, 2]
        t = np.float64(tfar[i])
        y0, y1, y2 = org[i, 0] + d0 * t, org[i, 1] + d1 * t, org[i, 2] + d2 * t
        g0, g1, g2 = tri_normal[tri, 0], tri_normal[tri, 1], tri_normal[tri, 2]
        y0, y1, y2 = on_plane_1(spawn, tri, y0, y1, y2, g0, g1, g2)
        off = spawn_distance_1(spawn, tri, g0, g1, g2)
        cos_y = -(g0 * d0 + g1 * d1 + g2 * d2)
        layers = index[i] >> 40
        if layers < MAX_LAYERS and passes_1(surf, tri, np.float64(hu[i]), np.float64(hv[i])):
            depth[w] = depth[i]
            keys[w] = keys[i]
            index[w] = (index[i] & ((1 << 40) - 1)) | ((layers + 1) << 40)
            weight[w, 0], weight[w, 1], weight[w, 2] = weight[i, 0], weight[i, 1], weight[i, 2]
            # on through the cut-out: to the far side of its plane
            off = -off if cos_y > 0 else off
            org[w, 0], org[w, 1], org[w, 2] = y0 + off * g0, y1 + off * g1, y2 + off * g2
            dirs[w, 0], dirs[w, 1], dirs[w, 2] = d0, d1, d2
            w += 1
            continue
        front = cos_y > 0
        if not front:
            if not (tri_two_sided[tri] and cos_y < 0):
                continue
            # the back of a double-sided surface reflects (its radiosity is the back side's,
            # path-traced apart): the particle bounces about the flipped normal, deposits
            # nothing on the front's elements
            g0, g1, g2 = -g0, -g1, -g2
        if tri_tex[tri] & TEX_ALBEDO:
            r0, r1, r2 = hit_value_1(surf, 0, tri, np.float64(hu[i]), np.float64(hv[i]))
        else:
            r0, r1, r2 = tri_albedo[tri, 0], tri_albedo[tri, 1], tri_albedo[tri, 2]
        a0, a1, a2 = weight[i, 0] * r0, weight[i, 1] * r1, weight[i, 2] * r2
        p = tri_patch[tri]
        row, s, tt = _locate(p, y0, y1, y2, kind, corners, inverse, codes, order, start,
                             lo_level, hi_level, grid_off, grid_rows, uvi, res)
        if row >= 0 and front:
            hit_row[h] = row
            hit_st[h, 0], hit_st[h, 1] = s, tt
            hit_w[h, 0], hit_w[h, 1], hit_w[h, 2] = a0, a1, a2
            h += 1
        q = min(1.0, max(max(r0, r1), r2))
        d_i = depth[i] + 1
        if d_i >= limit or not q > 0:
            continue
        u_b1, u_b2, u_rr, _, _, _ = path_uniforms_1(keys[i], np.uint64(d_i))
        if not u_rr < q:
            continue
        n0, n1, n2 = _cosine_dir(g0, g1, g2, u_b1, u_b2)
        depth[w] = d_i
        keys[w] = keys[i]
        index[w] = index[i] & ((1 << 40) - 1)
        weight[w, 0], weight[w, 1], weight[w, 2] = a0 / q, a1 / q, a2 / q
        org[w, 0], org[w, 1], org[w, 2] = y0 + off * g0, y1 + off * g1, y2 + off * g2
        dirs[w, 0], dirs[w, 1], dirs[w, 2] = n0, n1, n2
        w += 1
    return w, h


@njit(**_HOT)
def to_float32(m, org, dirs, org32, dir32, far32):
    """The slots' rays as Embree's float32 buffers (``far32`` reset: embreex writes hit
    distances into it)."""
    for i in range(m):
        for c in range(3):
            org32[i, c] = org[i, c]
            dir32[i, c] = dirs[i, c]
        far32[i] = 1e30


class LeafTables:
    """The compiled leaf lookup's tables for one mesh (:func:`locate`)."""

    def __init__(self, scene: Scene, el: mesh.Elements):
        p = scene.n_patches
        hi = np.full(p, -1, np.int64)
        lo = np.full(p, 1 << 30, np.int64)
        np.maximum.at(hi, el.patch, el.level)
        np.minimum.at(lo, el.patch, el.level)
        lo = np.where(hi >= 0, lo, 0)
        order = np.lexsort((el.code, el.patch))
        start = np.searchsorted(el.patch[order], np.arange(p + 1)).astype(np.int64)
        count = np.diff(start)
        quad = scene.kind == QUAD
        uniform = quad & (hi >= 0) & (lo == hi) & (count == 4 ** np.maximum(hi, 0))
        grid_off = np.full(p, -1, np.int64)
        grid_off[uniform] = np.concatenate([[0], np.cumsum(count[uniform])[:-1]]).astype(np.int64)
        grid_rows = np.zeros(max(int(count[uniform].sum()), 1), np.int64)
        rows = np.flatnonzero(uniform[el.patch])
        if rows.size:
            n = (1 << hi[el.patch[rows]]).astype(np.int64)
            i = el.uvi[rows, 0, 0] * n // mesh.RES
            j = el.uvi[rows, 0, 1] * n // mesh.RES
            grid_rows[grid_off[el.patch[rows]] + j * n + i] = rows
        self.tables = (np.ascontiguousarray(scene.kind, dtype=np.int64),
                       np.ascontiguousarray(scene.corners, dtype=np.float64),
                       patch_inverses(scene),
                       np.ascontiguousarray(el.code[order], dtype=np.int64),
                       np.ascontiguousarray(order, dtype=np.int64), start, lo, hi,
                       grid_off, grid_rows,
                       np.ascontiguousarray(el.uvi, dtype=np.int64), float(mesh.RES))


def patch_inverses(scene: Scene) -> np.ndarray:
    """How :func:`_locate` inverts each patch's map: (P, 16), the mode in column 15.

    * 0, affine (triangles, parallelograms): the pseudo-inverse of ``[x_u x_v]``, rows in
      columns 0:3 and 3:6;
    * 1, planar bilinear quads: two orthonormal in-plane axes (0:3, 3:6) and the quad's
      ``e, f, g`` in them (6:12) for :func:`_inverse_bilinear_2d`;
    * 2, folded (non-planar) quads: Newton steps on the corners.
    """
    c = scene.corners
    quad = scene.kind == QUAD
    e1 = c[:, 1] - c[:, 0]
    e2 = np.where(quad[:, None], c[:, 3] - c[:, 0], c[:, 2] - c[:, 0])
    g = c[:, 0] - c[:, 1] + c[:, 2] - c[:, 3]
    size = np.linalg.norm(e1, axis=1) + np.linalg.norm(e2, axis=1)
    twisted = quad & ~(np.linalg.norm(g, axis=1) <= 1e-12 * size)
    nrm = np.cross(e1, e2)
    nn = np.linalg.norm(nrm, axis=1)
    fold = np.abs(np.einsum("ij,ij->i", c[:, 2] - c[:, 0], nrm)) / np.maximum(nn, 1e-300)
    folded = twisted & ~(fold <= 1e-9 * size)
    a = np.stack([e1, e2], axis=2)                       # (P, 3, 2)
    ata = np.einsum("pki,pkj->pij", a, a)
    det = ata[:, 0, 0] * ata[:, 1, 1] - ata[:, 0, 1] ** 2
    ok = det > 0
    d = np.where(ok, det, 1.0)
    inv = np.zeros_like(ata)
    inv[:, 0, 0], inv[:, 1, 1] = ata[:, 1, 1] / d, ata[:, 0, 0] / d
    inv[:, 0, 1] = inv[:, 1, 0] = -ata[:, 0, 1] / d
    pinv = np.einsum("pij,pkj->pik", inv, a) * ok[:, None, None]      # (P, 2, 3)
    out = np.zeros((c.shape[0], 16))
    out[:, 0:3], out[:, 3:6] = pinv[:, 0], pinv[:, 1]
    planar = np.flatnonzero(twisted & ~folded)
    if planar.size:
        t1 = e1[planar] / np.maximum(np.linalg.norm(e1[planar], axis=1), 1e-300)[:, None]
        n = nrm[planar] / np.maximum(nn[planar], 1e-300)[:, None]
        t2 = np.cross(n, t1)
        out[planar, 0:3], out[planar, 3:6] = t1, t2
        for col, vec in ((6, e1), (8, e2), (10, g)):
            out[planar, col] = np.einsum("ij,ij->i", vec[planar], t1)
            out[planar, col + 1] = np.einsum("ij,ij->i", vec[planar], t2)
        out[planar, 15] = 1.0
    out[folded, 15] = 2.0
    return np.ascontiguousarray(out)


def sobol_seeds(key: int | np.uint64) -> np.ndarray:
    """Scrambling seeds of a batch's emission (pick, point, direction): (3,) uint64."""
    k = np.uint64(key)
    return np.array([combine(k, SOBOL_SALT + np.uint64(i)) & np.uint64(0xFFFFFFFF)
                     for i in range(3)], np.uint64)


@njit(**_JIT)
def fold_job(rows, w, scratch, touched, mark, s1, s2):
    """Add one job's deposits to per-element sums ``s1`` and squared job sums ``s2`` (E, 3):
    ``rows`` (h,) int64, ``w`` (h, 3); ``scratch`` (E, 3) zeros, ``touched`` (E,) int64 and
    ``mark`` (E,) bool False are workspace (left as found). Returns the number of elements
    the job reached."""
    k = 0
    for i in range(rows.shape[0]):
        r = rows[i]
        if not mark[r]:
            mark[r] = True
            touched[k] = r
            k += 1
        for c in range(3):
            scratch[r, c] += w[i, c]
    for i in range(k):
        r = touched[i]
        mark[r] = False
        for c in range(3):
            v = scratch[r, c]
            s1[r, c] += v
            s2[r, c] += v * v
            scratch[r, c] = 0.0
    return k


@njit(**_JIT)
def deposit(rows, w, acc):
    """``acc[rows[i]] += w[i]`` in order: ``rows`` (h,) int64, ``w`` (h, 3), ``acc`` (E, 3)."""
    for i in range(rows.shape[0]):
        r = rows[i]
        for c in range(3):
            acc[r, c] += w[i, c]
