"""Radiosity at surface points by path tracing.

``B(x) = E(x) + rho(x) * Int B(y(x, w)) / pi * cos(theta) dw``. Each path starts at a sample
point and, at every vertex, adds next-event estimation on all emitters and follows one
cosine-distributed bounce. Emissive patches are reached both ways and combined by the balance
heuristic (so a receiver touching an emitter has bounded variance); UsdLux lights are
reached by next-event estimation only. Russian roulette ends paths without bias, so nothing
is lost at high albedo. All arrays are RGB.
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor

import numpy as np

from ..errors import raise_if_interrupted
from ..sampling import PATH_SALT, combine, cosine_hemisphere, dot3, max3, orthonormal_frame, path_uniforms
from . import fused, kernels
from .engine import Engine
from .linking import triangle_prims, unshadowed
from .offsets import on_plane, spawn_distances
from .polygon import EXACT_DEPTH
from .surface import through_cutouts, visible

#: Russian roulette: from bounce ``RR_DEPTH`` on, a path whose throughput beyond the
#: receiver's albedo is ``t`` survives with probability ``min(1, t / RR_THRESHOLD)``.
#: Measured 1/(error^2 x time) with the compiled kernels (roulette's 1/q weights were the
#: largest variance): (5, 1.0) against the earlier (1, 1.0): Cornell box +12 %, pipeline stage
#: +28 %, furnace +70 %; (3, 0.25) against (5, 1.0): +21 %, +1 %, x3.7; a threshold of 0.1
#: costs the first two about 10 % (more rays) and gains only in the furnace.
RR_DEPTH = 3


RR_THRESHOLD = 0.25


#: Hard stop for pathological inputs; Russian roulette ends paths long before this.
MAX_BOUNCES = 4096


#: Most points in one compiled tracing job (its paths are in flight ``Engine.chunk`` at a
#: time); jobs are also the unit of progress reports and of interruption.
JOB_PATHS = 1 << 16


def trace_paths(engine: Engine, x: np.ndarray, normal: np.ndarray, patch: np.ndarray,
                stream: np.ndarray, max_bounces: int | None = None,
                strat: np.ndarray | None = None, uv: np.ndarray | None = None,
                irradiance: np.ndarray | None = None,
                groups: np.ndarray | None = None) -> np.ndarray:
    """Path-traced radiosity estimates, one path per point: (n, 3) float64.

    Runs the compiled kernels (:func:`trace_paths_compiled`), or with ``engine.compiled``
    off the numpy reference (:func:`trace_paths_numpy`); both take the same arguments and
    draw the same random numbers. ``groups`` (n, K, 3) (numpy reference only) receives each
    point's light split by the emitter group that sent it (``--per-light``).
    """
    if groups is not None:
        return trace_paths_numpy(engine, x, normal, patch, stream, max_bounces, strat, uv,
                                 irradiance, groups)
    if engine.compiled:
        return trace_paths_compiled(engine, x, normal, patch, stream, max_bounces, strat, uv,
                                    irradiance)
    return trace_paths_numpy(engine, x, normal, patch, stream, max_bounces, strat, uv,
                             irradiance)


def _finish_gather(out, rho, emit, gather, irradiance) -> None:
    """Points on textured albedo traced the incident ``G``: ``B = E + rho G`` in place (and
    ``G`` into ``irradiance``, (n, 3), where given; other points give ``(B - E) / rho``
    where their albedo is positive, 0 elsewhere)."""
    g = np.flatnonzero(gather)
    if irradiance is not None:
        irradiance[g] = out[g]
        o = np.flatnonzero(~gather)
        with np.errstate(divide="ignore", invalid="ignore"):
            irradiance[o] = np.where(rho[o] > 0, (out[o] - emit[o]) / rho[o], 0.0)
    if g.size:
        out[g] = emit[g] + rho[g] * out[g]


def trace_paths_compiled(engine: Engine, x: np.ndarray, normal: np.ndarray, patch: np.ndarray,
                         stream: np.ndarray, max_bounces: int | None = None,
                         strat: np.ndarray | None = None, uv: np.ndarray | None = None,
                         irradiance: np.ndarray | None = None) -> np.ndarray:
    """:func:`trace_paths_numpy` with each vertex's shading in one compiled pass
    (:mod:`usdrad.trace.kernels`) and Embree fed float32 buffers without copies.

    At most ``engine.chunk`` paths are in flight; a slot freed by a path that ends takes the
    next point's path, so batches stay full until the points run out. Each path's arithmetic
    and random numbers are those of the reference, whatever batch it shares.
    """
    limit = MAX_BOUNCES if max_bounces is None else max_bounces
    rho, emit, gather = engine.surface.at_points(patch, uv, x)
    if limit < 1:
        if irradiance is not None:
            irradiance[np.flatnonzero(gather)] = 0.0
        return emit.astype(np.float64)
    tracer = engine.tracer
    surface = engine.surface
    n = x.shape[0]
    w = max(1, min(n, engine.chunk))
    out = np.empty((n, 3))
    live, depth, keys = np.empty(w, np.int64), np.empty(w, np.int64), np.empty(w, np.uint64)
    rr_scale = np.empty(w)
    thr, pos, nrm = (np.empty((w, 3)) for _ in range(3))
    strat = np.zeros((n, 0, 5)) if strat is None else np.ascontiguousarray(strat, np.float64)
    points = (np.ascontiguousarray(x, dtype=np.float64),
              np.ascontiguousarray(normal, dtype=np.float64),
              np.ascontiguousarray(rho, dtype=np.float64),
              np.ascontiguousarray(emit, dtype=np.float64),
              np.ascontiguousarray(gather, dtype=np.bool_),
              np.ascontiguousarray(stream, dtype=np.uint64),
              np.ascontiguousarray(tracer.patch_spawn[patch]), RR_THRESHOLD,
              out, live, depth, keys, rr_scale, thr, pos, nrm)
    s_row = np.empty(w, np.int64)
    s_org, s_dir = np.empty((w, 3), np.float32), np.empty((w, 3), np.float32)
    s_dist, s_w = np.empty(w, np.float32), np.empty((w, 3))
    b_org, b_dir32 = np.empty((w, 3), np.float32), np.empty((w, 3), np.float32)
    b_dir, cos_b, u_rr = np.empty((w, 3)), np.empty(w), np.empty(w)
    b_far = np.empty(w, np.float32)
    surf = engine.tables["surf"]
    lights = (*engine.tables["emitters"], tracer.floor, engine.emitters.far,
              s_row, s_org, s_dir, s_dist, s_w, b_org, b_dir, b_dir32, b_far, cos_b, u_rr,
              engine.tables["em_tri"], surf, engine.tables["dome"], engine.tables["shape"],
              (*engine.tables["exact"], np.empty(max(1, engine.emitters.poly.shape[0]))))
    no_uv = np.zeros(w, np.float32)
    if engine.packets is not None and not surface.cutouts:
        # the whole loop compiled, Embree in packets (cut-outs trace on through Python)
        pk = engine.packets
        occ, prim, tfar = np.empty(w, np.int32), np.empty(w, np.int32), np.empty(w, np.float32)
        hu, hv = np.zeros(w, np.float32), np.zeros(w, np.float32)
        tracer.count(fused.paths_loop(
            pk.intersect, pk.occluded, pk.scene, pk.buffers(), n, limit, RR_DEPTH, points,
            (depth, keys, strat, live, pos, nrm), lights,
            (s_row, s_org, s_dir, s_dist, s_w, b_org, b_dir, b_dir32, b_far, cos_b, u_rr),
            occ, prim, tfar, hu, hv,
            (*engine.tables["tri"], engine.tables["env"], tracer.spawn),
            (surf, engine.tables["dome"])))
        _finish_gather(out, rho, emit, gather, irradiance)
        return out
    m, first = kernels.admit(0, 0, *points)
    while m > 0:
        k = kernels.begin_vertex(m, depth, keys, strat, live, pos, nrm, *lights)
        if surface.cutouts:
            occ = np.where(visible(tracer, surface, s_org[:k], s_dir[:k], s_dist[:k]), -1,
                           0).astype(np.int32)
        else:
            occ = tracer.occluded32(s_org[:k], s_dir[:k], s_dist[:k])
        if surface.textured:
            far = b_far[:m].copy()
            prim, tfar, hu, hv = tracer.intersect_uv(b_org[:m], b_dir32[:m], far)
            if surface.cutouts:
                through_cutouts(tracer, surface, b_org[:m], b_dir32[:m], far, prim, tfar, hu,
                                hv)
        else:
            prim, tfar = tracer.intersect32(b_org[:m], b_dir32[:m], b_far[:m])
            hu = hv = no_uv
        m = kernels.end_vertex(m, k, RR_DEPTH, limit, occ, s_row, s_w, prim, tfar, b_dir,
                               cos_b, u_rr, live, depth, thr, rr_scale, keys, pos, nrm, out,
                               *engine.tables["tri"], engine.tables["env"], tracer.spawn,
                               hu, hv, surf, engine.tables["dome"])
        if first < n:
            m, first = kernels.admit(first, m, *points)
    _finish_gather(out, rho, emit, gather, irradiance)
    return out


def trace_paths_numpy(engine: Engine, x: np.ndarray, normal: np.ndarray, patch: np.ndarray,
                      stream: np.ndarray, max_bounces: int | None = None,
                      strat: np.ndarray | None = None, uv: np.ndarray | None = None,
                      irradiance: np.ndarray | None = None,
                      groups: np.ndarray | None = None) -> np.ndarray:
    """Path-traced radiosity estimates, one path per point (the numpy reference).

    Parameters
    ----------
    x : (n, 3) float64
        Points on surfaces.
    normal : (n, 3) float64
        Unit front normals there.
    patch : (n,) int64
        Patch each point lies on (its albedo and emission).
    stream : (n,) uint64
        Random stream of each path.
    max_bounces : int, optional
        Truncate after this many bounces (biased; for tests of the truncation formula).
    strat : (n, D, 5) float64, optional
        Uniforms of the first ``D`` vertices (columns ``sampling.U_*``: emitter pick,
        emitter point, bounce direction), e.g. stratified over an element's samples; default
        and deeper: the per-path hash.
    uv : (n, 2) float64, optional
        Patch coordinates of the points (where textures are read; default: found from x).
    irradiance : (n, 3) float64, optional
        Receives the incident ``G`` (``B = E + rho G``) of points on textured albedo.
    groups : (n, K, 3) float64, optional
        Receives (zeroed by the caller) each point's ``B - E`` split by emitter group
        (:meth:`usdrad.trace.lights.Emitters._groups`): the groups sum to ``B - E``.

    Returns
    -------
    (n, 3) float64
        One-sample estimates of B at each point.
    """
    scene, tracer, em = engine.scene, engine.tracer, engine.emitters
    surface = engine.surface
    rho, emit, gather = surface.at_points(patch, uv, x)
    g_rows = gather[:, None]
    out = np.where(g_rows, 0.0, emit)
    thr = np.where(g_rows, 1.0, rho)
    pos = x + spawn_distances(tracer.patch_spawn, patch, normal)[:, None] * normal
    nrm = normal.copy()
    live = np.flatnonzero(max3(thr) > 0)
    thr, pos, nrm, keys = thr[live], pos[live], nrm[live], stream[live]
    linked = em.linked
    # each vertex's prim, for light linking
    vprim = scene.prim[patch[live]].astype(np.int64) if linked else None
    depths = 0 if strat is None else strat.shape[1]   # ``live`` is each path's sample row
    frame = orthonormal_frame(nrm)
    # Roulette on the throughput *beyond* the receiver's own albedo: that albedo scales the
    # whole estimate, so letting it into the survival probability would kill most paths of a
    # dark receiver at its first bounce (more variance, no saving worth having).
    rr_scale = 1.0 / (max3(thr) * RR_THRESHOLD)
    limit = MAX_BOUNCES if max_bounces is None else max_bounces
    tri_glows = engine.tables["tri"][3] if em.tri.size or np.any(em.tri_textured) else None
    two_sided = engine.tables["tri"][5]
    has_env = bool(np.any(em.env > 0))
    for depth in range(limit):
        if live.size == 0:
            break
        u_pick, u_l1, u_l2, u_b1, u_b2, u_rr = path_uniforms(keys, 16 + depth).T
        if depth < depths:
            u_pick, u_l1, u_l2, u_b1, u_b2 = strat[live, depth].T
        # next-event estimation
        ls = em.sample(pos, nrm, u_pick, u_l1, u_l2, vprim, exact=depth < EXACT_DEPTH)
        if ls.rows.size:
            lit = (unshadowed(engine, pos[ls.rows], ls) if linked else
                   engine.unoccluded(pos[ls.rows], ls.direction, ls.dist))
            vis = ls.rows[lit]
            out[live[vis]] += thr[vis] * ls.weight[lit]
            if groups is not None:   # each path has at most one sample: no repeated rows
                src = em.picks(u_pick[vis]) if ls.source is None else ls.source[lit]
                groups[live[vis], em.group[src]] += thr[vis] * ls.weight[lit]
        # one cosine-distributed bounce
        d, cos_x = cosine_hemisphere(nrm, u_b1, u_b2, frame)
        tri, t, hu, hv = engine.first_hits(pos, d)
        hit = tri >= 0
        tri_h = np.where(hit, tri, 0)
        ng = tracer.normal[tri_h]
        cos_y = -dot3(ng, d)
        front = hit & (cos_y > 0)
        # the back of a double-sided surface reflects (and emits nothing)
        back = hit & (cos_y < 0) & two_sided[tri_h]
        ng = np.where(back[:, None], -ng, ng)
        if has_env:  # rays that leave the scene see the dome: pi * L_env per unit throughput
            gone = ~hit
            if linked:   # each vertex sees the domes linked to its prim
                out[live[gone]] += thr[gone] * (np.pi * em.env_at(vprim[gone]))
            else:
                out[live[gone]] += thr[gone] * (np.pi * em.env)
            if groups is not None:
                gi = np.flatnonzero(gone)
                for grp, rad, lit_by in em.env_parts:
                    c = thr[gi] * (np.pi * rad)
                    if lit_by is not None:
                        c = c * lit_by[vprim[gi]][:, None]
                    groups[live[gi], grp] += c
        if em.dome.active:   # a textured dome, weighted against next-event samples
            gone = np.flatnonzero(~hit)
            if linked:
                gone = gone[em.dome_lights(vprim[gone])]
            c = thr[gone] * em.escaped(d[gone], cos_x[gone])
            out[live[gone]] += c
            if groups is not None:
                groups[live[gone], em.dome_group] += c
        if tri_glows is not None:
            g = np.flatnonzero(front & (depth >= tri_glows[tri_h]))
            if g.size:
                p_b = cos_x[g] / np.pi
                p_l = em.bounce_pdf(tri[g], t[g], cos_y[g])
                w_b = p_b / (p_b + p_l)
                e_hit = surface.at_hits(1, tri[g], hu[g], hv[g], scene.emission)
                out[live[g]] += thr[g] * e_hit * w_b[:, None]
                if groups is not None:
                    groups[live[g], em.emission_group] += thr[g] * e_hit * w_b[:, None]
        if max_bounces is not None and depth == limit - 1:
            break
        keep = np.flatnonzero(front | back)
        thr = thr[keep] * surface.at_hits(0, tri[keep], hu[keep], hv[keep], scene.albedo)
        q = np.minimum(1.0, max3(thr) * rr_scale[keep]) if depth >= RR_DEPTH else \
            np.ones(keep.size)
        go = u_rr[keep] < q
        keep, thr, q = keep[go], thr[go], q[go]
        rr_scale = rr_scale[keep]
        live = live[keep]
        thr /= q[:, None]
        hit_tri = tri[keep]
        if linked:
            vprim = triangle_prims(engine, hit_tri)
        nrm = ng[keep]
        frame = (tracer.tangent[hit_tri], tracer.bitangent[hit_tri])
        flipped = back[keep]
        if np.any(flipped):
            t_b, b_b = orthonormal_frame(nrm[flipped])
            frame[0][flipped], frame[1][flipped] = t_b, b_b
        # the hit on its triangle's plane, offset along the (sided) normal
        g = tracer.normal[hit_tri]
        pos = on_plane(tracer.spawn, hit_tri, pos[keep] + d[keep] * t[keep, None], g)
        pos = pos + spawn_distances(tracer.spawn, hit_tri, g)[:, None] * nrm
        keys = keys[keep]
    _finish_gather(out, rho, emit, gather, irradiance)
    if groups is not None and np.any(gather):   # gathered G: the groups reflect rho G
        gi = np.flatnonzero(gather)
        groups[gi] *= rho[gi][:, None, :]
    return out


def radiosity_at(engine: Engine, x: np.ndarray, normal: np.ndarray, patch: np.ndarray,
                 stream: np.ndarray, progress=None, max_bounces: int | None = None,
                 strat: np.ndarray | None = None, uv: np.ndarray | None = None,
                 irradiance: np.ndarray | None = None,
                 groups: np.ndarray | None = None) -> np.ndarray:
    """:func:`trace_paths` over large point sets, in chunks, on ``engine.threads`` threads.

    The result does not depend on the chunking or the thread count: randomness comes from
    ``stream`` alone. ``progress(k)`` is called with the number of points done per chunk.
    ``uv`` (n, 2) are the points' patch coordinates (for textures); ``irradiance`` (n, 3)
    receives the incident light of points on textured albedo.
    """
    n = x.shape[0]
    out = np.zeros((n, 3))
    span = engine.chunk
    if engine.compiled:
        # the compiled tracer keeps its batches full over a job: larger jobs, one per thread
        span = min(max(span, -(-n // engine.threads)), JOB_PATHS)
    bounds = [(i, min(n, i + span)) for i in range(0, n, span)]

    def job(b):
        raise_if_interrupted()   # a signal USD swallowed stops the bake at the next chunk
        s = slice(*b)
        irr = None if irradiance is None else irradiance[s]
        out[s] = trace_paths(engine, x[s], normal[s], patch[s], stream[s], max_bounces,
                             None if strat is None else strat[s],
                             None if uv is None else uv[s], irr,
                             None if groups is None else groups[s])
        if progress is not None:
            progress(b[1] - b[0])

    if engine.threads > 1 and len(bounds) > 1:
        with ThreadPoolExecutor(engine.threads) as pool:
            list(pool.map(job, bounds))
    else:
        for b in bounds:
            job(b)
    return out


def element_streams(seed: int, patch: np.ndarray, code: np.ndarray) -> np.ndarray:
    """One random stream per quadtree node: (E,) uint64, stable under refinement order."""
    return combine(combine(np.full(patch.shape, seed, np.uint64), patch.astype(np.uint64)),
                   code.astype(np.uint64))


def sample_streams(streams: np.ndarray, n: int) -> np.ndarray:
    """Per-sample path streams: (E,) -> (E, n) uint64."""
    e = streams.shape[0]
    idx = np.tile(np.arange(n, dtype=np.uint64), e)
    return combine(np.repeat(streams, n), idx + PATH_SALT).reshape(e, n)


def vertex_streams(seed: int, keys: np.ndarray) -> np.ndarray:
    """One random stream per welded vertex, from its canonical key: (V,) uint64."""
    ta = (keys["type"] * 7919 + keys["a"]).astype(np.uint64)
    bc = (keys["b"] * 104729 + keys["c"]).astype(np.uint64)
    return combine(combine(combine(np.full(keys.shape, seed, np.uint64),
                                   keys["group"].astype(np.uint64)), ta), bc)
