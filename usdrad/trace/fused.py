"""Whole tracing jobs in compiled code: the path tracer's and the particles' loops with
Embree packets (:mod:`usdrad.trace.packets`) between the kernels' passes, no Python between
two Embree calls.

Each loop runs exactly the passes the Python loops run (:func:`usdrad.trace.paths.
trace_paths_compiled`, :meth:`usdrad.methods.shoot.Shooter._job`) on the same buffers, and
packets answer exactly as embreex does (checked when the scene is built), so a bake gives
the same numbers either way. The kernels' argument tuples are passed through whole.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from . import kernels, packets, particles

_JIT = dict(cache=True, nogil=True, error_model="numpy")
#: The hot loops' options: no reference counting (as :data:`usdrad.trace.kernels._HOT`).
_HOT = dict(_JIT, _nrt=False)


@njit(**_HOT)
def paths_loop(i16, o16, scene, pk, n, limit, rr_depth, points, vertex, lights, rays, occ,
               prim, tfar, hu, hv, shade, shade_tail):
    """The path tracer's vertex loop for points ``0..n-1``.

    ``points`` are :func:`~usdrad.trace.kernels.admit`'s arguments after ``(first, m)``;
    ``vertex`` = ``(depth, keys, strat, live, pos, nrm)`` and ``lights`` the rest of
    :func:`~usdrad.trace.kernels.begin_vertex`'s (ending with the textured dome's and the
    ShapingAPI tables; ``shade_tail`` ends with the dome's too); ``rays`` = ``(s_row, s_org, s_dir, s_dist,
    s_w, b_org, b_dir, b_dir32, b_far, cos_b, u_rr)`` (the buffers among ``lights``' tail);
    ``occ``, ``prim`` (W,) int32, ``tfar``, ``hu``, ``hv`` (W,) float32 Embree's answers
    (the hits' barycentrics for textures); :func:`~usdrad.trace.kernels.end_vertex` takes
    ``shade`` after the path state and ``shade_tail`` after the barycentrics. ``pk`` =
    packet scratch (:meth:`~usdrad.trace.packets.PacketScene.buffers`). Returns the rays
    traced.
    """
    hf, hi, rf, ri, valid = pk
    depth, keys, strat, live, pos, nrm = vertex
    s_row, s_org, s_dir, s_dist, s_w, b_org, b_dir, b_dir32, b_far, cos_b, u_rr = rays
    out, rr_scale, thr = points[-8], points[-4], points[-3]
    count = 0
    m, first = kernels.admit(0, 0, *points)
    while m > 0:
        k = kernels.begin_vertex(m, depth, keys, strat, live, pos, nrm, *lights)
        packets.occluded(o16, scene, k, s_org, s_dir, s_dist, occ, rf, ri, valid)
        packets.intersect(i16, scene, m, b_org, b_dir32, b_far, prim, tfar, hu, hv, hf, hi,
                          valid)
        count += k + m
        m = kernels.end_vertex(m, k, rr_depth, limit, occ, s_row, s_w, prim, tfar, b_dir,
                               cos_b, u_rr, live, depth, thr, rr_scale, keys, pos, nrm, out,
                               *shade, hu, hv, *shade_tail)
        if first < n:
            m, first = kernels.admit(first, m, *points)
    return count


@njit(**_HOT)
def particles_loop(i16, scene, pk, m, j, last, key, sobol, limit, spawn, state, emit_args,
                   org32, dir32, far32, prim, tfar, hu, hv, collide_args, hits, h):
    """One job's particles ``j..last-1`` (``m`` slots already in flight): emit into free
    slots, trace the slots' rays in packets, :func:`~usdrad.trace.particles.collide`, until
    all have ended.

    ``state`` = ``(depth, keys, org, dirs, weight, index)``; ``emit_args`` and
    ``collide_args`` the tails of :func:`~usdrad.trace.particles.emit`'s and ``collide``'s
    arguments; ``hits`` = ``(hit_row, hit_st, hit_w)``, filled from row ``h``: the loop
    returns early when the next step might not fit, to be resumed with larger buffers.

    Returns ``(h, rays, m, j)``: hits written, rays traced, slots still in flight (0: the
    job is done) and the next particle to emit.
    """
    hf, hi, rf, ri, valid = pk
    depth, keys, org, dirs, weight, index = state
    hit_row, hit_st, hit_w = hits
    cap = hit_row.shape[0]
    count = 0
    if j < last:
        m, j = particles.emit(j, last, m, key, sobol, depth, keys, org, dirs, weight, index,
                              *emit_args)
    while m > 0:
        if h + m > cap:
            return h, count, m, j
        particles.to_float32(m, org, dirs, org32, dir32, far32)
        packets.intersect(i16, scene, m, org32, dir32, far32, prim, tfar, hu, hv, hf, hi, valid)
        count += m
        m, h = particles.collide(m, prim, tfar, hu, hv, limit, spawn, depth, keys, org, dirs,
                                 weight, index, *collide_args, hit_row, hit_st, hit_w, h)
        if j < last:
            m, j = particles.emit(j, last, m, key, sobol, depth, keys, org, dirs, weight,
                                  index, *emit_args)
    return h, count, 0, j


def scratch_hits(cap: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Hit buffers of ``cap`` rows: rows (int64), reference points (2), power (3)."""
    return np.empty(cap, np.int64), np.empty((cap, 2)), np.empty((cap, 3))
