"""Where a path vertex's time goes in the fused tracing loop, pass by pass.

    python benchmarks/vertex_profile.py [--stage stages/cornell_box.usda] [--level 4]
        [--samples 256] [--repeats 3]

Runs :func:`usdrad.methods.pathtrace.sampled_field` on one thread with
:func:`usdrad.trace.fused.paths_loop` replaced by a Python twin that makes exactly the same
compiled calls in the same order (so the bake's numbers do not change) and clocks each with
the thread's CPU time (``time.thread_time``: far steadier than wall time on a shared machine):

* ``admit``: starting new paths in the slots that ended paths freed (regeneration);
* ``begin_vertex``: the vertex's random numbers, the emitter sample (shadow ray) and the
  cosine bounce; timed a second time with no emitters (``cdf`` empty: the same uniforms and
  bounce, no next-event estimation) on the same state, which gives the split between
  emitter sampling and the rest (the second call writes only scratch rays that the real
  call then overwrites);
* Embree's occlusion (shadow) and closest-hit (bounce) packets, the SoA packing included;
* ``end_vertex``: scoring the light and the hits' shading (albedo, emission, textures, the
  hit's spawn point), Russian roulette and compaction.

With ``--particles`` the same for the shooting method's particle loop
(:func:`usdrad.trace.fused.particles_loop`: emission, float32 copies, Embree, ``collide``),
and the hit -> element lookup that ``collide`` makes for every front hit
(:func:`usdrad.trace.particles.locate`: patch inverse, quadtree leaf, reference point) timed
apart by a second pass over the same hits.

Each compiled call from Python costs the twin some microseconds of argument checks that the
real loop (one compiled function) does not pay: measured on empty calls and subtracted. When
the kernels load from numba's cache, the twin's ``admit`` and "outside the loop" figures
still come out several ns a vertex too high (measured: 5.2 / 41.5 against 1.5 / 15.4 with the
kernels compiled in the process, the real loop's cProfile agreeing with the latter); the
other parts do not move.
Everything else of the estimation (sample points, their albedo and emission, the projection
onto the basis) is reported as "outside the loop". Figures are ns per path vertex (one
bounce ray each) and per ray; medians of ``--repeats``. The twin mirrors ``paths_loop``
call for call: a change there must be copied here.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np
from numba import njit

from usdrad import bases, mesh
from usdrad.methods import shoot
from usdrad.methods.pathtrace import sampled_field
from usdrad.trace import Engine, fused, kernels, packets, particles
from usdrad.trace.offsets import on_plane_1
from usdrad.usd.read import read_stage

HERE = os.path.dirname(os.path.abspath(__file__))
STAGE = os.path.join(os.path.dirname(HERE), "stages", "cornell_box.usda")
PARTS = ("admit (regeneration)", "begin: uniforms + bounce", "begin: emitter sampling",
         "Embree occlusion packets", "Embree closest-hit packets", "end_vertex (shading)")


class Clock:
    def __init__(self):
        self.t = {}

    def add(self, name, t0):
        t1 = time.thread_time()
        self.t[name] = self.t.get(name, 0.0) + t1 - t0
        return t1


def timed_loop(clock):
    """A twin of :func:`usdrad.trace.fused.paths_loop` that clocks each compiled call."""
    def paths_loop(i16, o16, scene, pk, n, limit, rr_depth, points, vertex, lights, rays, occ,
                   prim, tfar, hu, hv, shade, shade_tail):
        hf, hi, rf, ri, valid = pk
        depth, keys, strat, live, pos, nrm = vertex
        s_row, s_org, s_dir, s_dist, s_w, b_org, b_dir, b_dir32, b_far, cos_b, u_rr = rays
        out, rr_scale, thr = points[-8], points[-4], points[-3]
        dark = (lights[0][:0],) + lights[1:]   # no emitter: uniforms and bounce only
        c = clock
        if "dispatch" not in c.t:
            # each compiled call's own cost from Python (argument checks), with nothing to do
            reps = 20
            t = time.thread_time()
            for _ in range(reps):
                kernels.begin_vertex(0, depth, keys, strat, live, pos, nrm, *lights)
                packets.occluded(o16, scene, 0, s_org, s_dir, s_dist, occ, rf, ri, valid)
                packets.intersect(i16, scene, 0, b_org, b_dir32, b_far, prim, tfar, hu, hv, hf,
                                  hi, valid)
                kernels.end_vertex(0, 0, rr_depth, limit, occ, s_row, s_w, prim, tfar, b_dir,
                                   cos_b, u_rr, live, depth, thr, rr_scale, keys, pos, nrm, out,
                                   *shade, hu, hv, *shade_tail)
                kernels.admit(n, 0, *points)
            c.t["dispatch"] = (time.thread_time() - t) / (5 * reps)
        count = 0
        t = time.thread_time()
        m, first = kernels.admit(0, 0, *points)
        t = c.add("admit (regeneration)", t)
        while m > 0:
            c.t["vertices"] = c.t.get("vertices", 0) + m
            c.t["batches"] = c.t.get("batches", 0) + 1
            kernels.begin_vertex(m, depth, keys, strat, live, pos, nrm, *dark)
            t = c.add("begin: uniforms + bounce", t)
            k = kernels.begin_vertex(m, depth, keys, strat, live, pos, nrm, *lights)
            t = c.add("begin: whole", t)
            c.t["shadow rays"] = c.t.get("shadow rays", 0) + k
            packets.occluded(o16, scene, k, s_org, s_dir, s_dist, occ, rf, ri, valid)
            t = c.add("Embree occlusion packets", t)
            packets.intersect(i16, scene, m, b_org, b_dir32, b_far, prim, tfar, hu, hv, hf, hi,
                              valid)
            t = c.add("Embree closest-hit packets", t)
            count += k + m
            m = kernels.end_vertex(m, k, rr_depth, limit, occ, s_row, s_w, prim, tfar, b_dir,
                                   cos_b, u_rr, live, depth, thr, rr_scale, keys, pos, nrm, out,
                                   *shade, hu, hv, *shade_tail)
            t = c.add("end_vertex (shading)", t)
            if first < n:
                m, first = kernels.admit(first, m, *points)
                t = c.add("admit (regeneration)", t)
        return count
    return paths_loop


@njit(nogil=True)
def locate_hits(m, prim, tfar, org, dirs, spawn, tri_normal, tri_patch, leaf):
    """The hit -> element lookup of :func:`usdrad.trace.particles.collide` for hits
    ``0..m-1`` (hit point on its triangle's plane, then ``locate``): the rows found."""
    kind, corners, inverse, codes, order, start, lo, hi, grid_off, grid_rows, uvi, res = leaf
    found = 0
    for i in range(m):
        tri = prim[i]
        if tri < 0:
            continue
        t = np.float64(tfar[i])
        g0, g1, g2 = tri_normal[tri, 0], tri_normal[tri, 1], tri_normal[tri, 2]
        if -(g0 * dirs[i, 0] + g1 * dirs[i, 1] + g2 * dirs[i, 2]) <= 0:
            continue
        y0, y1, y2 = on_plane_1(spawn, tri, org[i, 0] + dirs[i, 0] * t,
                                org[i, 1] + dirs[i, 1] * t, org[i, 2] + dirs[i, 2] * t,
                                g0, g1, g2)
        row, _, _ = particles.locate(tri_patch[tri], y0, y1, y2, kind, corners, inverse, codes,
                                     order, start, lo, hi, grid_off, grid_rows, uvi, res)
        found += row >= 0
    return found


PARTICLE_PARTS = ("emit", "float32 copies", "Embree closest-hit packets",
                  "collide (shading, lookup, bounce)", "of which the hit -> element lookup")


def timed_particles(clock):
    """A twin of :func:`usdrad.trace.fused.particles_loop` that clocks each compiled call."""
    def particles_loop(i16, scene, pk, m, j, last, key, sobol, limit, spawn, state, emit_args,
                       org32, dir32, far32, prim, tfar, hu, hv, collide_args, hits, h):
        hf, hi, rf, ri, valid = pk
        depth, keys, org, dirs, weight, index = state
        hit_row, hit_st, hit_w = hits
        cap = hit_row.shape[0]
        c = clock
        count = 0
        t = time.thread_time()
        if j < last:
            m, j = particles.emit(j, last, m, key, sobol, depth, keys, org, dirs, weight, index,
                                  *emit_args)
            t = c.add("emit", t)
        while m > 0:
            if h + m > cap:
                return h, count, m, j
            c.t["steps"] = c.t.get("steps", 0) + m
            particles.to_float32(m, org, dirs, org32, dir32, far32)
            t = c.add("float32 copies", t)
            packets.intersect(i16, scene, m, org32, dir32, far32, prim, tfar, hu, hv, hf, hi,
                              valid)
            t = c.add("Embree closest-hit packets", t)
            locate_hits(m, prim, tfar, org, dirs, spawn, collide_args[0], collide_args[2],
                        collide_args[5:])
            t = c.add("of which the hit -> element lookup", t)
            count += m
            m, h = particles.collide(m, prim, tfar, hu, hv, limit, spawn, depth, keys, org,
                                     dirs, weight, index, *collide_args, hit_row, hit_st, hit_w,
                                     h)
            t = c.add("collide (shading, lookup, bounce)", t)
            if j < last:
                m, j = particles.emit(j, last, m, key, sobol, depth, keys, org, dirs, weight,
                                      index, *emit_args)
                t = c.add("emit", t)
        return h, count, 0, j
    return particles_loop


def profile_particles(engine, el, samples, repeats) -> None:
    real = fused.particles_loop
    rows = []
    try:
        for _ in range(repeats):
            clock = Clock()
            fused.particles_loop = timed_particles(clock)
            sh = shoot.Shooter(engine, el, None, bases.CONSTANT, 0)
            sh.shoot(shoot.particle_count(el, 1))   # compiled, caches warm
            sh = shoot.Shooter(engine, el, None, bases.CONSTANT, 0)
            clock.t.clear()
            t0 = time.thread_time()
            sh.shoot(shoot.particle_count(el, samples))
            total = time.thread_time() - t0
            c = clock.t
            steps = c.pop("steps")
            loop = sum(c[k] for k in PARTICLE_PARTS[:4])
            rows.append([1e9 * c[k] / steps for k in PARTICLE_PARTS]
                        + [1e9 * loop / steps, 1e9 * (total - loop - c[PARTICLE_PARTS[4]]) / steps])
    finally:
        fused.particles_loop = real
    m = np.median(np.array(rows), axis=0)
    print(f"\n## Particles (`--method shoot`, {samples} particles an element): "
          f"{int(steps):,} steps (rays), thread CPU time, medians of {repeats}\n")
    print("| part | ns / step | % of the loop |\n|---|---:|---:|")
    for k, x in zip(PARTICLE_PARTS, m):
        print(f"| {k} | {x:.1f} | {100 * x / m[len(PARTICLE_PARTS)]:.1f} |")
    print(f"| **loop** | {m[len(PARTICLE_PARTS)]:.1f} | 100 |")
    print(f"| outside the loop (sources, deposits) | {m[-1]:.1f} | |")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--stage", default=STAGE)
    ap.add_argument("--level", type=int, default=4)
    ap.add_argument("--samples", type=int, default=256)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--particles", action="store_true",
                    help="also profile the shooting method's particle loop")
    args = ap.parse_args(argv)
    scene = read_stage(args.stage)
    engine = Engine.build(scene, 1)
    if engine.packets is None or engine.surface.cutouts:
        print("this stage does not trace through the fused loop (no packets, or cut-outs)")
        return 1
    el = mesh.uniform(scene, args.level)
    warm = el.take(np.arange(min(len(el), 64)))
    real = fused.paths_loop
    rows = []
    try:
        for _ in range(args.repeats):
            clock = Clock()
            fused.paths_loop = timed_loop(clock)
            sampled_field(engine, warm, None, bases.CONSTANT, 16, 0)   # compiled, caches warm
            clock.t.clear()
            t0 = time.thread_time()
            sampled_field(engine, el, None, bases.CONSTANT, args.samples, 0)
            total = time.thread_time() - t0
            c = clock.t
            v, s = c.pop("vertices"), c.pop("shadow rays")
            # the twin's Python calls: one dispatch per part and batch, not in the real loop
            batches, per = c.pop("batches"), c.pop("dispatch")
            c["begin: whole"] -= batches * per
            for k in PARTS:
                if k != "begin: emitter sampling":
                    c[k] -= batches * per
            c["begin: emitter sampling"] = c.pop("begin: whole") - c["begin: uniforms + bounce"]
            loop = sum(c[k] for k in PARTS)
            twin = 7 * batches * per
            rows.append([1e9 * c[k] / v for k in PARTS]
                        + [1e9 * loop / v,
                           1e9 * (total - c["begin: uniforms + bounce"] - loop - twin) / v,
                           1e9 * c["Embree occlusion packets"] / max(s, 1),
                           1e9 * c["Embree closest-hit packets"] / v])
    finally:
        fused.paths_loop = real
    m = np.median(np.array(rows), axis=0)
    print(f"# Per-vertex cost: {os.path.basename(args.stage)}, level {args.level} "
          f"({len(el)} elements) x {args.samples} samples, 1 thread\n")
    print(f"{int(v):,} vertices (bounce rays), {int(s):,} shadow rays "
          f"({s / v:.2f} a vertex); thread CPU time, medians of {args.repeats}; load average "
          f"{os.getloadavg()[0]:.2f} on {os.cpu_count()} cores\n")
    print("| part | ns / vertex | % of the loop |\n|---|---:|---:|")
    for k, x in zip(PARTS, m):
        print(f"| {k} | {x:.1f} | {100 * x / m[len(PARTS)]:.1f} |")
    print(f"| **loop** | {m[len(PARTS)]:.1f} | 100 |")
    print(f"| outside the loop (sample points, projection) | {m[len(PARTS) + 1]:.1f} | |")
    print(f"\n(The twin's own calls from Python, {1e6 * per:.1f} us each, {int(batches):,} batches "
          "x 7, are subtracted.)")
    shadow = f"{m[-2]:.1f} ns a shadow ray, " if s else "no shadow rays, "
    print(f"\nEmbree: {shadow}{m[-1]:.1f} ns a bounce ray (packing included)")
    if args.particles:
        profile_particles(engine, el, args.samples, args.repeats)
    engine.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
