"""Compiled inner loops of the path tracer (numba): all the work of a path vertex between
two Embree calls, one pass over the paths instead of dozens of numpy temporaries.

:func:`begin_vertex` draws the vertex's random numbers, samples an emitter (writing the shadow
rays) and a cosine bounce (writing the bounce rays); Embree traces both sets; then
:func:`end_vertex` adds the visible light, the emission the bounce rays hit (balance heuristic)
and the dome, applies Russian roulette and compacts the surviving paths in place;
:func:`admit` refills the freed slots with new paths. Paths at different vertices share one
batch (each carries its own depth), so every Embree call sees a full batch instead of the
long tail of a few paths that roulette leaves behind.

The arithmetic mirrors the numpy reference (:func:`usdrad.estimate.trace_paths_numpy`)
operation for operation, random numbers included, so the two agree to rounding on every path
that Embree treats the same way. Kernels release the GIL, so worker threads run them and
Embree concurrently. Emitter data come as small tables (one row per emitter) from
:meth:`usdrad.lights.Emitters.tables`.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .sampling import COS_TAYLOR, SIN_TAYLOR, _sobol1_tables

_M1 = np.uint64(0xBF58476D1CE4E5B9)
_M2 = np.uint64(0x94D049BB133111EB)
_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_PAIRS = np.uint64(0x2545F4914F6CDD1D)
_LOW32 = np.uint64(0xFFFFFFFF)
_S30, _S27, _S31, _S32 = np.uint64(30), np.uint64(27), np.uint64(31), np.uint64(32)
_SCALE32 = 1.0 / 4294967296.0
PI = math.pi

# Emitter kinds in selection order: ``bounds[K]`` is where kind K starts (Emitters.tables).
TRI, RECT, DISK, SPHERE, DISTANT = range(5)

_JIT = dict(cache=True, nogil=True, error_model="numpy")


@njit(inline="always")
def _mix64(x):
    x = (x ^ (x >> _S30)) * _M1
    x = (x ^ (x >> _S27)) * _M2
    return x ^ (x >> _S31)


@njit(inline="always")
def _combine(a, b):
    return _mix64(a * _GOLDEN + _mix64(b + _GOLDEN))


@njit(inline="always")
def _frame(n0, n1, n2):
    """Duff et al. tangents of a unit normal (as :func:`usdrad.sampling.orthonormal_frame`)."""
    sign = 1.0 if n2 >= 0.0 else -1.0
    a = -1.0 / (sign + n2)
    b = n0 * n1 * a
    return (1.0 + sign * n0 ** 2 * a, sign * b, -sign * n0), (b, sign + n1 ** 2 * a, -n1)


_S1, _S2, _S3, _S4, _S5, _S6, _S7 = SIN_TAYLOR
_C1, _C2, _C3, _C4, _C5, _C6, _C7, _C8 = COS_TAYLOR


@njit(inline="always")
def _cos_sin_2pi(u):
    """Scalar twin of :func:`usdrad.sampling.cos_sin_2pi` (same operations, same bits)."""
    q = math.floor(4.0 * u + 0.5)
    x = (2.0 * PI) * (u - 0.25 * q)
    z = x * x
    s = x + x * (z * (_S1 + z * (_S2 + z * (_S3 + z * (_S4 + z * (_S5 + z * (_S6 + z * _S7)))))))
    c = 1.0 + z * (_C1 + z * (_C2 + z * (_C3 + z * (_C4 + z * (_C5 + z * (_C6 + z * (
        _C7 + z * _C8)))))))
    k = int(q) & 3
    odd = (k & 1) == 1
    return ((1 - 2 * ((k ^ (k >> 1)) & 1)) * (s if odd else c),
            (1 - 2 * (k >> 1)) * (c if odd else s))


@njit(inline="always")
def _search_right(cdf, u):
    lo, hi = 0, cdf.shape[0]
    while lo < hi:
        mid = (lo + hi) >> 1
        if cdf[mid] <= u:
            lo = mid + 1
        else:
            hi = mid
    return lo


@njit(**_JIT)
def admit(first, m, x, normal, patch, stream, albedo, emission, offset, rr_threshold,
          out, live, depth, keys, rr_scale, thr, pos, nrm):
    """Start the paths of points ``first, first + 1, ...`` in the free slots ``m..W-1``.

    ``x``, ``normal`` (n, 3), ``patch`` (n,), ``stream`` (n,) uint64; per patch ``albedo``,
    ``emission`` (P, 3). Each point admitted gets its emission in ``out`` (n, 3); those with
    non-zero albedo take a slot (W = ``live.shape[0]``): ``live`` (their rows in ``out``),
    ``depth`` (0), ``keys``, ``rr_scale`` (1 / (the receiver's albedo x ``rr_threshold``),
    the roulette's reference), ``thr``, ``pos`` (offset along the normal) and ``nrm``.

    Returns ``(m, next)``: slots in use and the first point not yet admitted.
    """
    i = first
    n = x.shape[0]
    cap = live.shape[0]
    while i < n and m < cap:
        p = patch[i]
        for c in range(3):
            out[i, c] = emission[p, c]
        top = max(max(albedo[p, 0], albedo[p, 1]), albedo[p, 2])
        if top > 0:
            live[m] = i
            depth[m] = 0
            keys[m] = stream[i]
            rr_scale[m] = 1.0 / (top * rr_threshold)
            for c in range(3):
                thr[m, c] = albedo[p, c]
                nrm[m, c] = normal[i, c]
                pos[m, c] = x[i, c] + offset * normal[i, c]
            m += 1
        i += 1
    return m, i


@njit(**_JIT)
def begin_vertex(m, depth, keys, strat, live, pos, nrm, cdf, prob, bounds, planar, cone,
                 offset, far,
                 s_row, s_org, s_dir, s_dist, s_w, b_org, b_dir, b_dir32, b_far, cos_b, u_rr):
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
    cdf, prob : (C,) float64; bounds : (6,) int64
        Emitter selection (cumulative, per emitter) and where each emitter kind starts.
    planar (triangles + rects + disks, 16), cone (spheres + distant lights, 7) float64
        Emitter tables; ``offset``, ``far``: ray offset and the distant lights' shadow length.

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
    k = 0
    for i in range(m):
        d_i = depth[i]
        h = _combine(keys[i], np.uint64(16 + d_i) + _PAIRS)
        u_pick = np.float64(h >> _S32) * _SCALE32
        u_l1 = np.float64(h & _LOW32) * _SCALE32
        h = _mix64(h + _GOLDEN)
        u_l2 = np.float64(h >> _S32) * _SCALE32
        u_b1 = np.float64(h & _LOW32) * _SCALE32
        h = _mix64(h + _GOLDEN)
        u_b2 = np.float64(h >> _S32) * _SCALE32
        u_rr[i] = np.float64(h & _LOW32) * _SCALE32
        if d_i < strat.shape[1]:
            j = live[i]
            u_pick, u_l1, u_l2 = strat[j, d_i, 0], strat[j, d_i, 1], strat[j, d_i, 2]
            u_b1, u_b2 = strat[j, d_i, 3], strat[j, d_i, 4]
        x0, x1, x2 = pos[i, 0], pos[i, 1], pos[i, 2]
        n0, n1, n2 = nrm[i, 0], nrm[i, 1], nrm[i, 2]
        if count > 0:
            pick = min(_search_right(cdf, u_pick), count - 1)
            ok = False
            dist = 0.0
            w0 = w1 = w2 = l0 = l1 = l2 = 0.0
            if pick < bounds[SPHERE]:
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
                    p = 2.0 * u_l1 - 1.0
                    q = 2.0 * u_l2 - 1.0
                    if p == 0.0 and q == 0.0:
                        a = 0.0
                        b = 0.0
                    else:
                        if abs(p) > abs(q):
                            r, phi = p, (PI / 4) * (q / p)
                        else:
                            r, phi = q, PI / 2 - (PI / 4) * (p / q)
                        a = r * math.cos(phi)
                        b = r * math.sin(phi)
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
                ok = (cos_x > 0) & (cos_y > 0) & (r > 2 * offset)
                p_w = prob[pick] * planar[j, 15] * r2 / cos_y
                # emissive triangles share the estimate with bounce hits (balance heuristic)
                denom = p_w + cos_x / PI if pick < bounds[RECT] else p_w
                f = cos_x / denom
                dist = r - offset
                l0, l1, l2 = planar[j, 12] * f, planar[j, 13] * f, planar[j, 14] * f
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
                cp, sp = _cos_sin_2pi(u_l2)
                t, b = _frame(ax0, ax1, ax2)
                ct, st = sin_t * cp, sin_t * sp
                w0 = t[0] * ct + b[0] * st + ax0 * cos_t
                w1 = t[1] * ct + b[1] * st + ax1 * cos_t
                w2 = t[2] * ct + b[2] * st + ax2 * cos_t
                cos_x = w0 * n0 + w1 * n1 + w2 * n2
                if outside and cos_x > 0 and 1.0 - cos_max > 0:
                    pdf = prob[pick] / (2 * PI * (1.0 - cos_max))
                    f = cos_x / pdf
                    if sphere:
                        dist = dc * cos_t - math.sqrt(max(0.0, rad ** 2 - (dc * sin_t) ** 2)) - offset
                    else:
                        dist = far
                    ok = True
                    l0, l1, l2 = cone[j, 4] * f, cone[j, 5] * f, cone[j, 6] * f
            s_row[k] = i
            s_org[k, 0], s_org[k, 1], s_org[k, 2] = x0, x1, x2
            s_dir[k, 0], s_dir[k, 1], s_dir[k, 2] = w0, w1, w2
            s_dist[k] = dist
            s_w[k, 0], s_w[k, 1], s_w[k, 2] = l0, l1, l2
            k += 1 if ok else 0
        # one cosine-distributed bounce
        r = math.sqrt(u_b1)
        cp, sp = _cos_sin_2pi(u_b2)
        hx, hy = r * cp, r * sp
        hz = math.sqrt(max(0.0, 1.0 - u_b1))
        ft, fb = _frame(n0, n1, n2)
        for c in range(3):
            d = ft[c] * hx + fb[c] * hy + nrm[i, c] * hz
            b_dir[i, c] = d
            b_dir32[i, c] = d
            b_org[i, c] = pos[i, c]
        cos_b[i] = hz
        b_far[i] = 1e30
    return k


@njit(**_JIT)
def end_vertex(m, k, rr_depth, limit, occluded, s_row, s_w, prim, tfar, b_dir, cos_b, u_rr,
               live, depth, thr, rr_scale, keys, pos, nrm, out,
               tri_normal, tri_albedo, tri_emission, tri_glows,
               sel_over_area, env, offset):
    """Score one vertex's light and move the surviving paths to their next vertex.

    ``occluded`` (k,) int32 from Embree (>= 0: blocked); ``prim`` (m,) int32 and ``tfar``
    (m,) float32 the bounce hits. Path state (``live`` (m,) rows of ``out``, ``depth``,
    ``thr`` (m, 3), ``rr_scale``, ``keys``, ``pos``, ``nrm``) is compacted in place; per
    triangle: ``tri_normal``/``tri_albedo``/``tri_emission`` (T, 3),
    ``tri_glows`` (T,) bool, ``sel_over_area`` (T,). ``env`` (3,) dome radiance (zero: none).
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
    w = 0
    for i in range(m):
        tri = prim[i]
        o = live[i]
        if tri < 0:
            if has_env:
                for c in range(3):
                    out[o, c] += thr[i, c] * (PI * env[c])
            continue
        d0, d1, d2 = b_dir[i, 0], b_dir[i, 1], b_dir[i, 2]
        g0, g1, g2 = tri_normal[tri, 0], tri_normal[tri, 1], tri_normal[tri, 2]
        cos_y = -(g0 * d0 + g1 * d1 + g2 * d2)
        if not cos_y > 0:
            continue
        t = np.float64(tfar[i])
        if tri_glows[tri]:
            p_b = cos_b[i] / PI
            p_l = sel_over_area[tri] * t * t / cos_y
            w_b = p_b / (p_b + p_l)
            for c in range(3):
                out[o, c] += thr[i, c] * tri_emission[tri, c] * w_b
        d_i = depth[i]
        if d_i >= limit - 1:
            continue
        a0 = thr[i, 0] * tri_albedo[tri, 0]
        a1 = thr[i, 1] * tri_albedo[tri, 1]
        a2 = thr[i, 2] * tri_albedo[tri, 2]
        q = min(1.0, max(max(a0, a1), a2) * rr_scale[i]) if d_i >= rr_depth else 1.0
        if not u_rr[i] < q:
            continue
        thr[w, 0], thr[w, 1], thr[w, 2] = a0 / q, a1 / q, a2 / q
        rr_scale[w] = rr_scale[i]
        live[w] = o
        depth[w] = d_i + 1
        keys[w] = keys[i]
        for c in range(3):
            nc = tri_normal[tri, c]
            pos[w, c] = pos[i, c] + b_dir[i, c] * t + offset * nc
            nrm[w, c] = nc
        w += 1
    return w


_UNIFORM = np.uint64(0x632BE59BD9B4E019)
_PATH = np.uint64(0x5A5A)
_S11 = np.uint64(11)
_SCALE53 = 1.0 / 9007199254740992.0


@njit(inline="always")
def _uniform53(key, dim):
    return np.float64(_combine(key, np.uint64(dim) + _UNIFORM) >> _S11) * _SCALE53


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


@njit(**_JIT)
def element_samples(n, grid, streams, patch, uvi, res, kind, corners, sign, st, x, normal, jac,
                    paths):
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

    Outputs
    -------
    st : (E, n, 2) reference points; x, normal : (E, n, 3); jac : (E, n) area density;
    paths : (E, n) uint64 path streams.
    """
    cols, rows = grid
    ju = np.empty(n)
    jv = np.empty(n)
    order = np.empty(n, np.int64)
    for e in range(streams.shape[0]):
        for i in range(n):
            key = _combine(streams[e], np.uint64(i))
            ju[i] = _uniform53(key, 0)
            jv[i] = _uniform53(key, 1)
            paths[e, i] = _combine(streams[e], np.uint64(i) + _PATH)
        if cols > 0:
            for i in range(n):
                st[e, i, 0] = (i % cols + ju[i]) / cols
                st[e, i, 1] = (i // cols + jv[i]) / rows
        else:
            keyed = np.empty(n)
            for i in range(n):
                keyed[i] = _uniform53(_combine(streams[e], np.uint64(i)), 2)
            perm = np.argsort(keyed)
            for i in range(n):
                order[i] = perm[i]
            for i in range(n):
                st[e, i, 0] = (i + ju[i]) / n
                st[e, i, 1] = (order[i] + jv[i]) / n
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


_U32 = np.uint64(0xFFFFFFFF)
_LK0, _LK1, _LK2, _LK3 = (np.uint64(c) for c in (0x6C50B47C, 0xB82F1E52, 0xC7AFE638, 0x8D22F6E6))
_R1, _R2, _R4, _R8, _R16 = (np.uint64(c) for c in (0x55555555, 0x33333333, 0x0F0F0F0F,
                                                   0x00FF00FF, 0x0000FFFF))
_ONE, _TWO, _FOUR, _EIGHT, _SIXTEEN = (np.uint64(c) for c in (1, 2, 4, 8, 16))
_BYTE, _S24 = np.uint64(0xFF), np.uint64(24)
SOBOL1 = _sobol1_tables()


@njit(inline="always")
def _owen_sobol_1d(seed, index):
    x = _reverse32(_owen32(index & _U32, seed))
    return np.float64(_owen32(x, _mix64(seed + _ONE) & _U32)) * _SCALE32


@njit(inline="always")
def _reverse32(x):
    x = ((x >> _ONE) & _R1) | ((x & _R1) << _ONE)
    x = ((x >> _TWO) & _R2) | ((x & _R2) << _TWO)
    x = ((x >> _FOUR) & _R4) | ((x & _R4) << _FOUR)
    x = ((x >> _EIGHT) & _R8) | ((x & _R8) << _EIGHT)
    return ((x >> _SIXTEEN) & _R16) | ((x & _R16) << _SIXTEEN)


@njit(inline="always")
def _owen32(x, seed):
    x = (_reverse32(x) + seed) & _U32
    x ^= (x * _LK0) & _U32
    x ^= (x * _LK1) & _U32
    x ^= (x * _LK2) & _U32
    x ^= (x * _LK3) & _U32
    return _reverse32(x)


@njit(inline="always")
def _owen_sobol_2d(seed, index):
    """Scalar twin of :func:`usdrad.sampling.owen_sobol_2d`."""
    i = _owen32(index & _U32, seed)
    x = _reverse32(i)
    y = (SOBOL1[0, i & _BYTE] ^ SOBOL1[1, (i >> _EIGHT) & _BYTE]
         ^ SOBOL1[2, (i >> _SIXTEEN) & _BYTE] ^ SOBOL1[3, (i >> _S24) & _BYTE])
    sx = _mix64(seed + _ONE) & _U32
    sy = _mix64(seed + _TWO) & _U32
    return (np.float64(_owen32(x, sx)) * _SCALE32, np.float64(_owen32(y, sy)) * _SCALE32)


@njit(**_JIT)
def vertex_uniforms(streams, n, out):
    """Scalar twin of :func:`usdrad.sampling.vertex_uniforms`: fills ``out`` (m, n, D, 5)."""
    for e in range(streams.shape[0]):
        for d in range(out.shape[2]):
            s0 = _combine(streams[e], np.uint64(0x51D0 + 8 * d)) & _U32
            s1 = _combine(streams[e], np.uint64(0x51D1 + 8 * d)) & _U32
            s2 = _combine(streams[e], np.uint64(0x51D2 + 8 * d)) & _U32
            for i in range(n):
                idx = np.uint64(i)
                out[e, i, d, 1], out[e, i, d, 2] = _owen_sobol_2d(s0, idx)
                out[e, i, d, 3], out[e, i, d, 4] = _owen_sobol_2d(s1, idx)
                out[e, i, d, 0] = _owen_sobol_1d(s2, idx)
