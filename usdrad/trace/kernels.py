"""Compiled inner loops of the path tracer (numba): all the work of a path vertex between
two Embree calls, one pass over the paths instead of dozens of numpy temporaries.

:func:`begin_vertex` draws the vertex's random numbers, samples an emitter (writing the shadow
rays) and a cosine bounce (writing the bounce rays); Embree traces both sets; then
:func:`end_vertex` adds the visible light, the emission the bounce rays hit (balance heuristic)
and the dome, applies Russian roulette and compacts the surviving paths in place;
:func:`admit` refills the freed slots with new paths. Paths at different vertices share one
batch (each carries its own depth), so every Embree call sees a full batch instead of the
long tail of a few paths that roulette leaves behind.

The arithmetic mirrors the numpy reference (:func:`usdrad.trace.paths.trace_paths_numpy`)
operation for operation, random numbers included, so the two agree to rounding on every path
that Embree treats the same way. Kernels release the GIL, so worker threads run them and
Embree concurrently. Emitter data come as small tables (one row per emitter) from
:meth:`usdrad.trace.lights.Emitters.tables`.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from ..sampling import (
    PATH_SALT,
    combine,
    concentric_disk_1,
    cos_sin_2pi_1,
    path_uniforms_1,
    search_right,
    stratified_square_1,
    tangent_frame_1,
)
from ..surface.evaluate import spline_point
from ..surface.shapes import world_point
from .dome import dome_lookup_1, dome_sample_1
from .offsets import end_distance_1, on_plane_1, spawn_distance_1
from .polygon import EXACT_DEPTH, exact_sample_1
from .shaping import shape_factor_1
from .surface import hit_value_1

_SCALE32 = 1.0 / 4294967296.0
PI = math.pi

# Emitter kinds in selection order: ``bounds[K]`` is where kind K starts (Emitters.tables).
TRI, RECT, DISK, SPHERE, DISTANT, DOME = range(6)

_JIT = dict(cache=True, nogil=True, error_model="numpy")
#: The hot loops' options: no reference counting (``_nrt=False``). They allocate nothing, and
#: numba's counting of the arrays they hand to inlined helpers inside branches (table lookups,
#: textures, the dome) was not pruned: atomic increments and decrements on every iteration,
#: measured at 36-76 ns a hit in the particles' hit -> element lookup. Results are unchanged
#: (the same arithmetic). The option reaches the helpers they call (numba compiles callees
#: with the caller's setting), so a kernel that allocates, or calls a helper that does (e.g.
#: ``np.argsort`` in ``stratified_square_1``, ``np.empty`` in ``surface.shapes.world_point``),
#: fails to compile with it, loudly: such loops keep :data:`_JIT`.
_HOT = dict(_JIT, _nrt=False)


@njit(**_HOT)
def admit(first, m, x, normal, rho, emit, gather, stream, spawn, rr_threshold,
          out, live, depth, keys, rr_scale, thr, pos, nrm):
    """Start the paths of points ``first, first + 1, ...`` in the free slots ``m..W-1``.

    ``x``, ``normal`` (n, 3), ``stream`` (n,) uint64; each point's ``rho``, ``emit`` (n, 3)
    (:meth:`usdrad.trace.surface.Surface.at_points`) and ``gather`` (n,) bool. A point gets
    its emission in ``out`` (n, 3) and, with non-zero albedo, a slot (W = ``live.shape[0]``):
    ``live`` (its row in ``out``), ``depth`` (0), ``keys``, ``rr_scale`` (1 / (the
    receiver's albedo x ``rr_threshold``), the roulette's reference), ``thr``, ``pos``
    (offset along the normal by the point's ``spawn`` row (n, 4),
    :func:`usdrad.trace.offsets.spawn_distance_1`) and ``nrm``. A ``gather`` point (textured
    albedo) starts with unit throughput and zero in ``out`` instead: its path gathers the
    incident light ``G``, and the caller forms ``B = E + rho G`` (and writes ``G`` as
    irradiance).

    Returns ``(m, next)``: slots in use and the first point not yet admitted.
    """
    i = first
    n = x.shape[0]
    cap = live.shape[0]
    while i < n and m < cap:
        g = gather[i]
        for c in range(3):
            out[i, c] = 0.0 if g else emit[i, c]
        top = 1.0 if g else max(max(rho[i, 0], rho[i, 1]), rho[i, 2])
        if top > 0:
            off = spawn_distance_1(spawn, i, normal[i, 0], normal[i, 1], normal[i, 2])
            live[m] = i
            depth[m] = 0
            keys[m] = stream[i]
            rr_scale[m] = 1.0 / (top * rr_threshold)
            for c in range(3):
                thr[m, c] = 1.0 if g else rho[i, c]
                nrm[m, c] = normal[i, c]
                pos[m, c] = x[i, c] + off * normal[i, c]
            m += 1
        i += 1
    return m, i


@njit(**_HOT)
def begin_vertex(m, depth, keys, strat, live, pos, nrm, cdf, prob, bounds, planar, cone,
                 floor, far,
                 s_row, s_org, s_dir, s_dist, s_w, b_org, b_dir, b_dir32, b_far, cos_b, u_rr,
                 em_tri, surf, dome, shape, exact):
    """Random numbers, one emitter sample and one cosine bounce for paths ``0..m-1``.

    Parameters
    ----------
    depth : (m,) int64; keys : (m,) uint64; pos, nrm : (m, 3) float64
        Each path's vertex number (its random dimension is the reference's ``16 + depth``),
        stream, vertex position (already offset) and unit normal (the bounce's tangent frame
        is rebuilt from the normal: cheaper than carrying it along).
    strat : (n, D, 5) float64; live : (m,) int64
        Stratified uniforms (pick, light, bounce) of each sample's first ``D`` vertices, used
        instead of the hash while ``depth < D`` (``live``: each path's sample row).
    cdf, prob : (C,) float64; bounds : (7,) int64
        Emitter selection (cumulative, per emitter) and where each emitter kind starts.
    planar (triangles + rects + disks, 16), cone (spheres + distant lights, 7) float64
        Emitter tables; ``floor``: the smallest ray offset (shadow rays end in front of the
        emitter by the offset at the light's point, :mod:`usdrad.trace.offsets`); ``far``:
        the distant lights' shadow length.
    em_tri : (triangles,) int64; surf : tuple
        Each emissive triangle's BVH triangle where its emission is a texture (-1: the
        table's constant radiance), and the :meth:`usdrad.trace.surface.Surface.tables`.
    dome : tuple
        The textured dome (:meth:`usdrad.trace.lights.Emitters.dome_tables`; the last
        emitter of the selection when there is one).
    shape : tuple
        ShapingAPI of each emitter, ``(table (C, 15), IES grids)``
        (:mod:`usdrad.trace.shaping`; column 0 is 0 where unshaped).
    exact : tuple
        ``(poly (Q, 20), flags (C,) bool, exact_prob (1,), phi (>= Q,) scratch)``: the
        emitters sampled in proportion to their exact unoccluded light
        (:func:`usdrad.trace.polygon.exact_sample_1`,
        :meth:`usdrad.trace.lights.Emitters.exact_tables`). A pick of any of them samples
        them all (their shared selection probability ``exact_prob``), with the rest of
        ``u_pick`` choosing the triangle, at vertices ``depth < EXACT_DEPTH``
        (:data:`usdrad.trace.polygon.EXACT_DEPTH`); those samples are not shared with bounce
        hits (``tri_glows`` of exact triangles is ``EXACT_DEPTH``). Deeper vertices sample
        them by area as the others.

    Outputs (first ``k`` rows of the ``s_*`` arrays, first ``m`` of the others)
    -------
    s_row (k,) int64, s_org/s_dir (k, 3) float32, s_dist (k,) float32, s_w (k, 3) float64
        Shadow rays and their unoccluded contribution per unit throughput.
    b_org, b_dir32 (m, 3) float32; b_far (m,) float32; b_dir (m, 3) float64; cos_b (m,) float64
        Bounce rays (``b_far`` reset to 1e30 each time: embreex writes hit distances into the
        array it is given) and the cosine of each to its normal.
    u_rr : (m,) float64
        The roulette uniform of each path.

    Returns
    -------
    k : int
        Number of shadow rays.
    """
    count = cdf.shape[0]   # 0: no emitter with power
    poly, flags, exact_prob, phi = exact
    k = 0
    for i in range(m):
        d_i = depth[i]
        u_pick, u_l1, u_l2, u_b1, u_b2, u_rr[i] = path_uniforms_1(keys[i], np.uint64(16 + d_i))
        if d_i < strat.shape[1]:
            j = live[i]
            u_pick, u_l1, u_l2 = strat[j, d_i, 0], strat[j, d_i, 1], strat[j, d_i, 2]
            u_b1, u_b2 = strat[j, d_i, 3], strat[j, d_i, 4]
        x0, x1, x2 = pos[i, 0], pos[i, 1], pos[i, 2]
        n0, n1, n2 = nrm[i, 0], nrm[i, 1], nrm[i, 2]
        if count > 0:
            pick = min(search_right(cdf, u_pick), count - 1)
            ok = False
            dist = 0.0
            w0 = w1 = w2 = l0 = l1 = l2 = 0.0
            sd0 = sd1 = sd2 = 0.0
            if flags[pick] and d_i < EXACT_DEPTH:
                # the exact emitters, in proportion to their unoccluded light (first vertices)
                lo = cdf[pick - 1] if pick > 0 else 0.0
                u_x = min(max((u_pick - lo) / prob[pick], 0.0), 1.0)
                seed = ((np.uint64(u_l1 * 4294967296.0) << np.uint64(32))
                        ^ np.uint64(u_l2 * 4294967296.0))
                ok, q, w0, w1, w2, th, l0, l1, l2 = exact_sample_1(
                    poly, phi, x0, x1, x2, n0, n1, n2, u_x, u_l1, u_l2, seed)
                l0, l1, l2 = l0 / exact_prob[0], l1 / exact_prob[0], l2 / exact_prob[0]
                e0, e1, e2 = poly[q, 12], poly[q, 13], poly[q, 14]
                y0, y1, y2 = x0 + w0 * th, x1 + w1 * th, x2 + w2 * th
                off = end_distance_1(y0, y1, y2, e0, e1, e2, th, floor)
                e0, e1, e2 = y0 + off * e0 - x0, y1 + off * e1 - x1, y2 + off * e2 - x2
                dist = math.sqrt(e0 * e0 + e1 * e1 + e2 * e2)
                inv = max(dist, 1e-300)
                sd0, sd1, sd2 = e0 / inv, e1 / inv, e2 / inv
            elif pick >= bounds[DOME]:
                # the textured dome: a direction from its texel distribution, shared with the
                # cosine rays that escape (power heuristic)
                w0, w1, w2, pdf_d, e0, e1, e2 = dome_sample_1(dome, u_l1, u_l2)
                cos_x = w0 * n0 + w1 * n1 + w2 * n2
                if cos_x > 0 and pdf_d > 0:
                    p_l = prob[pick] * pdf_d
                    p_b = cos_x / PI
                    f = cos_x * p_l / (p_l * p_l + p_b * p_b)
                    l0, l1, l2 = e0 * f, e1 * f, e2 * f
                    dist = far
                    ok = True
                sd0, sd1, sd2 = w0, w1, w2
            elif pick < bounds[SPHERE]:
                # planar emitters: a point y on the emitter (tables indexed in place: no views)
                j = pick
                if pick < bounds[RECT]:
                    su = math.sqrt(u_l1)
                    a = su * (1.0 - u_l2)
                    b = su * u_l2
                elif pick < bounds[DISK]:
                    a = 2 * u_l1 - 1
                    b = 2 * u_l2 - 1
                else:
                    a, b = concentric_disk_1(u_l1, u_l2)
                y0 = planar[j, 0] + a * planar[j, 3] + b * planar[j, 6]
                y1 = planar[j, 1] + a * planar[j, 4] + b * planar[j, 7]
                y2 = planar[j, 2] + a * planar[j, 5] + b * planar[j, 8]
                d0, d1, d2 = y0 - x0, y1 - x1, y2 - x2
                r2 = d0 * d0 + d1 * d1 + d2 * d2
                r = math.sqrt(r2)
                inv = max(r, 1e-300)
                w0, w1, w2 = d0 / inv, d1 / inv, d2 / inv
                cos_x = w0 * n0 + w1 * n1 + w2 * n2
                cos_y = -(w0 * planar[j, 9] + w1 * planar[j, 10] + w2 * planar[j, 11])
                # computed whatever ``ok``, and the shadow ray written unconditionally (only
                # counted where ok): no branch on a coin flip, about 5 ns a vertex
                # the shadow ray ends at y offset along the emitter's normal: in front of
                # it, and on the same side as y of any surface meeting it at an edge
                e0, e1, e2 = planar[j, 9], planar[j, 10], planar[j, 11]
                off = end_distance_1(y0, y1, y2, e0, e1, e2, r, floor)
                e0, e1, e2 = y0 + off * e0 - x0, y1 + off * e1 - x1, y2 + off * e2 - x2
                dist = math.sqrt(e0 * e0 + e1 * e1 + e2 * e2)
                inv = max(dist, 1e-300)
                sd0, sd1, sd2 = e0 / inv, e1 / inv, e2 / inv
                ok = (cos_x > 0) & (cos_y > 0) & (r > 0)
                p_w = prob[pick] * planar[j, 15] * r2 / cos_y
                # emissive triangles share the estimate with bounce hits (balance heuristic)
                denom = p_w + cos_x / PI if pick < bounds[RECT] else p_w
                f = cos_x / denom
                if pick < bounds[RECT] and em_tri[j] >= 0:
                    # a textured emitter: its radiance at the sampled point (a, b)
                    e0, e1, e2 = hit_value_1(surf, 1, em_tri[j], a, b)
                    l0, l1, l2 = e0 / PI * f, e1 / PI * f, e2 / PI * f
                else:
                    l0, l1, l2 = planar[j, 12] * f, planar[j, 13] * f, planar[j, 14] * f
                    if pick >= bounds[RECT] and shape[0][pick, 0] > 0:
                        g0, g1, g2 = shape_factor_1(shape, pick, -w0, -w1, -w2, cos_y)
                        l0, l1, l2 = l0 * g0, l1 * g1, l2 * g2
            else:
                # cones: a sphere's visible cap or a distant light's disc
                j = pick - bounds[SPHERE]
                sphere = pick < bounds[DISTANT]
                if sphere:
                    c0, c1, c2 = cone[j, 0] - x0, cone[j, 1] - x1, cone[j, 2] - x2
                    dc = math.sqrt(c0 * c0 + c1 * c1 + c2 * c2)
                    rad = cone[j, 3]
                    outside = dc > rad * (1 + 1e-9)
                    if dc > 0:
                        ax0, ax1, ax2 = c0 / dc, c1 / dc, c2 / dc
                    else:
                        ax0, ax1, ax2 = 0.0, 0.0, 0.0
                    sin2 = min(max((rad / dc) ** 2, 0.0), 1.0) if dc > 0 else 1.0
                    cos_max = math.sqrt(1.0 - sin2)
                else:
                    ax0, ax1, ax2 = cone[j, 0], cone[j, 1], cone[j, 2]
                    cos_max = cone[j, 3]
                    outside = True
                    dc = 0.0
                    rad = 0.0
                cos_t = 1.0 - u_l1 * (1.0 - cos_max)
                sin_t = math.sqrt(max(0.0, 1.0 - cos_t ** 2))
                cp, sp = cos_sin_2pi_1(u_l2)
                t, b = tangent_frame_1(ax0, ax1, ax2)
                ct, st = sin_t * cp, sin_t * sp
                w0 = t[0] * ct + b[0] * st + ax0 * cos_t
                w1 = t[1] * ct + b[1] * st + ax1 * cos_t
                w2 = t[2] * ct + b[2] * st + ax2 * cos_t
                cos_x = w0 * n0 + w1 * n1 + w2 * n2
                if outside and cos_x > 0 and 1.0 - cos_max > 0:
                    pdf = prob[pick] / (2 * PI * (1.0 - cos_max))
                    f = cos_x / pdf
                    if sphere:
                        th = dc * cos_t - math.sqrt(max(0.0, rad ** 2 - (dc * sin_t) ** 2))
                        dist = th - end_distance_1(x0 + w0 * th, x1 + w1 * th, x2 + w2 * th,
                                                   w0, w1, w2, th, floor)
                    else:
                        dist = far
                    ok = True
                    l0, l1, l2 = cone[j, 4] * f, cone[j, 5] * f, cone[j, 6] * f
                    if sphere and shape[0][pick, 0] > 0:
                        # the emitting point's normal (focus), the light's axis (cone)
                        q0 = (x0 + w0 * th - cone[j, 0]) / rad
                        q1 = (x1 + w1 * th - cone[j, 1]) / rad
                        q2 = (x2 + w2 * th - cone[j, 2]) / rad
                        g0, g1, g2 = shape_factor_1(shape, pick, -w0, -w1, -w2,
                                                    -(w0 * q0 + w1 * q1 + w2 * q2))
                        l0, l1, l2 = l0 * g0, l1 * g1, l2 * g2
                sd0, sd1, sd2 = w0, w1, w2
            s_row[k] = i
            s_org[k, 0], s_org[k, 1], s_org[k, 2] = x0, x1, x2
            s_dir[k, 0], s_dir[k, 1], s_dir[k, 2] = sd0, sd1, sd2
            s_dist[k] = dist
            s_w[k, 0], s_w[k, 1], s_w[k, 2] = l0, l1, l2
            k += 1 if ok else 0
        # one cosine-distributed bounce
        r = math.sqrt(u_b1)
        cp, sp = cos_sin_2pi_1(u_b2)
        hx, hy = r * cp, r * sp
        hz = math.sqrt(max(0.0, 1.0 - u_b1))
        ft, fb = tangent_frame_1(n0, n1, n2)
        for c in range(3):
            d = ft[c] * hx + fb[c] * hy + nrm[i, c] * hz
            b_dir[i, c] = d
            b_dir32[i, c] = d
            b_org[i, c] = pos[i, c]
        cos_b[i] = hz
        b_far[i] = 1e30
    return k


@njit(**_HOT)
def end_vertex(m, k, rr_depth, limit, occluded, s_row, s_w, prim, tfar, b_dir, cos_b, u_rr,
               live, depth, thr, rr_scale, keys, pos, nrm, out,
               tri_normal, tri_albedo, tri_emission, tri_glows,
               sel_over_area, tri_two_sided, env, spawn, hit_u, hit_v, surf, dome):
    """Score one vertex's light and move the surviving paths to their next vertex.

    ``occluded`` (k,) int32 from Embree (>= 0: blocked); ``prim`` (m,) int32 and ``tfar``
    (m,) float32 the bounce hits. Path state (``live`` (m,) rows of ``out``, ``depth``,
    ``thr`` (m, 3), ``rr_scale``, ``keys``, ``pos``, ``nrm``) is compacted in place; per
    triangle: ``tri_normal``/``tri_albedo``/``tri_emission`` (T, 3),
    ``tri_glows`` (T,) int64 (the first vertex whose bounce hits count the triangle's
    emission: 0, :data:`usdrad.trace.polygon.EXACT_DEPTH` for exact emitters, ``NEVER`` for
    those that emit nothing), ``sel_over_area`` (T,), ``tri_two_sided`` (T,) bool (a hit on the
    back of a double-sided triangle reflects from its back, which emits nothing). ``env``
    (3,) constant dome radiance (zero: none); ``dome`` the textured dome's tables (as
    :func:`begin_vertex`), seen by escaping rays with the power-heuristic weight. A surviving
    path's next vertex is its hit projected onto the hit triangle's plane and offset along its
    normal by the triangle's ``spawn`` row (T, 7) (:mod:`usdrad.trace.offsets`). Triangles
    whose albedo or emission is a texture (``surf``'s ``tri_tex`` bits) read it at the hit's
    barycentrics ``hit_u``, ``hit_v`` (m,) float32.
    Roulette applies from vertex ``rr_depth`` on; a path ends after scoring vertex
    ``limit - 1``.

    Returns the number of paths still alive.
    """
    for j in range(k):
        if occluded[j] < 0:
            i = s_row[j]
            o = live[i]
            for c in range(3):
                out[o, c] += thr[i, c] * s_w[j, c]
    has_env = env[0] > 0 or env[1] > 0 or env[2] > 0
    sel_dome = dome[6][0]
    w = 0
    for i in range(m):
        tri = prim[i]
        o = live[i]
        if tri < 0:
            if has_env:
                for c in range(3):
                    out[o, c] += thr[i, c] * (PI * env[c])
            if sel_dome > 0:
                pdf_d, e0, e1, e2 = dome_lookup_1(dome, b_dir[i, 0], b_dir[i, 1], b_dir[i, 2])
                p_b = cos_b[i] / PI
                p_l = sel_dome * pdf_d
                den = p_b * p_b + p_l * p_l
                if den > 0:
                    f = PI * (p_b * p_b) / den
                    out[o, 0] += thr[i, 0] * e0 * f
                    out[o, 1] += thr[i, 1] * e1 * f
                    out[o, 2] += thr[i, 2] * e2 * f
            continue
        d0, d1, d2 = b_dir[i, 0], b_dir[i, 1], b_dir[i, 2]
        g0, g1, g2 = tri_normal[tri, 0], tri_normal[tri, 1], tri_normal[tri, 2]
        cos_y = -(g0 * d0 + g1 * d1 + g2 * d2)
        side = 1.0
        if not cos_y > 0:
            if not (tri_two_sided[tri] and cos_y < 0):
                continue
            side = -1.0          # the back of a double-sided surface
        t = np.float64(tfar[i])
        tex = surf[5][tri]
        d_i = depth[i]
        glow = d_i >= tri_glows[tri] and side > 0
        e0, e1, e2 = tri_emission[tri, 0], tri_emission[tri, 1], tri_emission[tri, 2]
        r0, r1, r2 = tri_albedo[tri, 0], tri_albedo[tri, 1], tri_albedo[tri, 2]
        read_e = glow and tex & 2 != 0
        read_r = tex & 1 != 0 and d_i < limit - 1
        # textured emission (col 1) and albedo (col 0) through one call site: the lookup is
        # inlined wherever it is called, and each copy costs seconds of compilation
        for col in range(1, -1, -1):
            if read_e if col == 1 else read_r:
                v0, v1, v2 = hit_value_1(surf, col, tri, np.float64(hit_u[i]),
                                         np.float64(hit_v[i]))
                if col == 1:
                    e0, e1, e2 = v0, v1, v2
                else:
                    r0, r1, r2 = v0, v1, v2
        if glow:
            p_b = cos_b[i] / PI
            p_l = sel_over_area[tri] * t * t / cos_y
            w_b = p_b / (p_b + p_l)
            out[o, 0] += thr[i, 0] * e0 * w_b
            out[o, 1] += thr[i, 1] * e1 * w_b
            out[o, 2] += thr[i, 2] * e2 * w_b
        if d_i >= limit - 1:
            continue
        a0 = thr[i, 0] * r0
        a1 = thr[i, 1] * r1
        a2 = thr[i, 2] * r2
        q = min(1.0, max(max(a0, a1), a2) * rr_scale[i]) if d_i >= rr_depth else 1.0
        if not u_rr[i] < q:
            continue
        thr[w, 0], thr[w, 1], thr[w, 2] = a0 / q, a1 / q, a2 / q
        rr_scale[w] = rr_scale[i]
        live[w] = o
        depth[w] = d_i + 1
        keys[w] = keys[i]
        p0, p1, p2 = on_plane_1(spawn, tri, pos[i, 0] + d0 * t, pos[i, 1] + d1 * t,
                                pos[i, 2] + d2 * t, g0, g1, g2)
        off = side * spawn_distance_1(spawn, tri, g0, g1, g2)
        pos[w, 0], pos[w, 1], pos[w, 2] = p0 + off * g0, p1 + off * g1, p2 + off * g2
        for c in range(3):
            nrm[w, c] = side * tri_normal[tri, c]
        w += 1
    return w


@njit(inline="always")
def _patch_point(quad, corners, p, c, u, v):
    """Coordinate ``c`` of a patch point and of its u and v tangents (as ``patch_map``)."""
    q0, q1, q2, q3 = corners[p, 0, c], corners[p, 1, c], corners[p, 2, c], corners[p, 3, c]
    if quad:
        d10, d32 = q1 - q0, q2 - q3
        return (q0 + u * d10 + v * ((q3 - q0) + u * (d32 - d10)), d10 + v * (d32 - d10),
                (q3 - q0) + u * (d32 - d10))
    e1, e2 = q1 - q0, q2 - q0
    return q0 + u * e1 + v * e2, e1, e2


@njit(inline="always")
def _curved_point(p, u, v, surface, surface_ref, node_child, node_leaf, ctrl, shape,
                  shape_xform):
    """Point and tangents of a curved patch (as ``mesh.geometry.curved_map``)."""
    if surface[p] == 1:
        return spline_point(surface_ref[p], u, v, node_child, node_leaf, ctrl)
    return world_point(surface_ref[p], u, v, shape, shape_xform)


@njit(**_JIT)
def element_samples(n, grid, streams, patch, uvi, res, kind, corners, sign, st, x, normal, jac,
                    paths, curved):
    """Stratified sample points on elements and their path streams, in one pass.

    The compiled twin of ``stratified_square`` + ``reference_samples`` + ``evaluate`` +
    ``sample_streams`` (same random numbers, same arithmetic).

    Parameters
    ----------
    n : int; grid : (int, int)
        Samples per element and their jittered grid's columns and rows
        (:func:`usdrad.sampling.grid_shape`; ``(0, 0)``: Latin-hypercube strata).
    streams : (E,) uint64; patch : (E,) int64; uvi : (E, 4, 2) int64; res : int
        Element streams, patches and dyadic corners (``uv = uvi / res``).
    kind : (P,) int64 (4: quad, 3: triangle); corners : (P, 4, 3) float64; sign : (P,) float64
    curved : tuple
        ``(surface (P,) int64, surface_ref (P,) int64, node_child, node_leaf, ctrl, shape,
        shape_xform)`` (:class:`usdrad.scene.Curved`); ``surface`` 0 is a flat patch.

    Outputs
    -------
    st : (E, n, 2) reference points; x, normal : (E, n, 3); jac : (E, n) area density;
    paths : (E, n) uint64 path streams.
    """
    cols, rows = grid
    surface, surface_ref, node_child, node_leaf, ctrl, shape, shape_xform = curved
    keyed = np.empty(n)
    order = np.empty(n, np.int64)
    for e in range(streams.shape[0]):
        stratified_square_1(streams[e], cols, rows, n, st[e], keyed, order)
        for i in range(n):
            paths[e, i] = combine(streams[e], np.uint64(i) + PATH_SALT)
        p = patch[e]
        quad = kind[p] == 4
        c0u, c0v = uvi[e, 0, 0] / res, uvi[e, 0, 1] / res
        au, av = uvi[e, 1, 0] / res - c0u, uvi[e, 1, 1] / res - c0v
        bu, bv = uvi[e, 3, 0] / res - c0u, uvi[e, 3, 1] / res - c0v
        for i in range(n):
            s, t = st[e, i, 0], st[e, i, 1]
            if not quad and s + t > 1.0:
                s, t = 1.0 - s, 1.0 - t
                st[e, i, 0], st[e, i, 1] = s, t
            u = c0u + s * au + t * bu
            v = c0v + s * av + t * bv
            if surface[p] != 0:
                x0, x1, x2, xu0, xu1, xu2, xv0, xv1, xv2 = _curved_point(
                    p, u, v, surface, surface_ref, node_child, node_leaf, ctrl, shape,
                    shape_xform)
            else:
                x0, xu0, xv0 = _patch_point(quad, corners, p, 0, u, v)
                x1, xu1, xv1 = _patch_point(quad, corners, p, 1, u, v)
                x2, xu2, xv2 = _patch_point(quad, corners, p, 2, u, v)
            x[e, i, 0], x[e, i, 1], x[e, i, 2] = x0, x1, x2
            xs = (xu0 * au + xv0 * av, xu1 * au + xv1 * av, xu2 * au + xv2 * av)
            xt = (xu0 * bu + xv0 * bv, xu1 * bu + xv1 * bv, xu2 * bu + xv2 * bv)
            cr0 = xs[1] * xt[2] - xs[2] * xt[1]
            cr1 = xs[2] * xt[0] - xs[0] * xt[2]
            cr2 = xs[0] * xt[1] - xs[1] * xt[0]
            j = math.sqrt(cr0 * cr0 + cr1 * cr1 + cr2 * cr2)
            jac[e, i] = j
            if j > 0:
                normal[e, i, 0] = cr0 / j * sign[p]
                normal[e, i, 1] = cr1 / j * sign[p]
                normal[e, i, 2] = cr2 / j * sign[p]
            else:
                normal[e, i, 0] = normal[e, i, 1] = normal[e, i, 2] = 0.0
