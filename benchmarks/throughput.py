"""How close a bake comes to raw Embree: rays per second, in one run, for 1 and 2 threads.

    python benchmarks/throughput.py [--stage stages/cornell_box.usda] [--level 4]
        [--samples 64] [--threads 1 2] [--rays 1048576] [--repeats 3] [--profile 25]

Raw rates trace prepared float32 rays straight through embreex on the scene's own triangles
(``Tracer.buffers``, a BVH built here, not the tracer's): no Python work per ray but the
array copies embreex itself makes. Three ray sets:

* ``volume``: closest hit from uniform points in the scene's bounding box, uniform directions
  (incoherent, many misses);
* ``surface``: closest hit from area-uniform points on the triangles, pushed off by the
  tracer's offset, cosine-distributed about the normal (the bake's bounce rays);
* ``shadow``: occlusion from the same points to area-uniform points on the emitters (the
  bake's next-event rays).

``raw mix`` is the rate raw Embree would reach on the bake's own mix of closest-hit and
occlusion rays (counted in a separate run): ``(n_hit + n_occ) / (n_hit/surface + n_occ/shadow)``.
The bake's effective rate is ``rays / seconds`` of :func:`usdrad.baker.sampled_field` on a
prepared Engine (reading, BVH build, meshing and writing timed apart). The ratio bake / raw
mix is the figure. ``--profile N`` adds a cProfile of one single-threaded estimation: the top
N functions by own time and the share of time inside embreex.
"""

from __future__ import annotations

import argparse
import cProfile
import os
import pstats
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor

import numpy as np

import usdrad
from usdrad import bases, mesh
from usdrad.methods.pathtrace import sampled_field
from usdrad.trace import Engine, packets
from usdrad.usd.read import read_stage

HERE = os.path.dirname(os.path.abspath(__file__))
STAGE = os.path.join(os.path.dirname(HERE), "stages", "cornell_box.usda")
BATCH = 1 << 16
#: The clock of the rates: wall time, or with ``--cpu-time`` the process's CPU time (rays per
#: CPU second: far steadier on a shared, loaded machine; the same clock for raw and bake).
CLOCK = [time.perf_counter]


class RawEmbree:
    """An embreex BVH over the tracer's own Embree buffers (vertices (V, 3) float32, corner
    indices (T, 3) int32: ``Tracer.buffers``) and a multi-threaded batched ``run``."""

    def __init__(self, buffers: tuple[np.ndarray, np.ndarray]):
        from embreex import rtcore_scene
        from embreex.mesh_construction import TriangleMesh

        self.scene = rtcore_scene.EmbreeScene()
        self.mesh = TriangleMesh(self.scene, *buffers)

    def run(self, o, d, t, occluded: bool, pool=None):
        """Trace float32 rays (n, 3), (n, 3), (n,) in batches of ``BATCH``."""
        def job(s):
            if occluded:
                return self.scene.run(o[s], d[s], dists=t[s], query="OCCLUDED")
            return self.scene.run(o[s], d[s], dists=t[s], output=1)["primID"]

        slices = [slice(i, i + BATCH) for i in range(0, o.shape[0], BATCH)]
        return list(pool.map(job, slices)) if pool is not None else [job(s) for s in slices]


def unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def ray_sets(tracer, scene, n: int, rng: np.random.Generator) -> dict:
    """The three raw ray sets as float32 (origins, directions, max distances)."""
    tri = tracer.triangles
    lo, hi = tri.reshape(-1, 3).min(0), tri.reshape(-1, 3).max(0)
    sets = {}
    o = lo + rng.random((n, 3)) * (hi - lo)
    sets["volume"] = (o, unit(rng.normal(size=(n, 3))), np.full(n, 1e30))

    def on_triangles(idx, k):
        a, b = rng.random(k), rng.random(k)
        flip = a + b > 1
        a, b = np.where(flip, 1 - a, a), np.where(flip, 1 - b, b)
        t = tri[idx]
        return t[:, 0] + a[:, None] * (t[:, 1] - t[:, 0]) + b[:, None] * (t[:, 2] - t[:, 0])

    p = tracer.area / tracer.area.sum()
    idx = rng.choice(len(tri), n, p=p)
    nrm = tracer.normal[idx]
    x = on_triangles(idx, n) + tracer.offsets_at(tracer.patch[idx], nrm)[:, None] * nrm
    # cosine-distributed directions: uniform on the sphere plus the normal, normalised
    d = unit(unit(rng.normal(size=(n, 3))) + nrm)
    sets["surface"] = (x, d, np.full(n, 1e30))
    glow = np.flatnonzero(scene.emission[tracer.patch].max(axis=1) > 0)
    if glow.size:
        q = on_triangles(rng.choice(glow, n, p=tracer.area[glow] / tracer.area[glow].sum()), n)
        v = q - x
        dist = np.linalg.norm(v, axis=1)
        sets["shadow"] = (x, v / dist[:, None], dist * (1 - 1e-4))
    return {k: tuple(np.ascontiguousarray(a, dtype=np.float32) for a in s) for k, s in sets.items()}


def raw_rates(raw: RawEmbree, sets: dict, pool) -> dict:
    """Rays/s of each ray set, one pass each (``pool`` None: the calling thread only)."""
    out = {}
    for name, (o, d, t) in sets.items():
        t = t.copy()   # embreex writes hit distances into ``dists``: every pass starts fresh
        t0 = CLOCK[0]()
        raw.run(o, d, t, name == "shadow", pool)
        out[name] = o.shape[0] / (CLOCK[0]() - t0)
    return out


def packet_rates(ps, sets: dict, threads: int) -> dict:
    """Rays/s of Embree's 16-wide packets called from compiled code on the same ray sets
    (the physical limit of the bake's loops), ``threads`` chunks at once."""
    out = {}
    for name, (o, d, t) in sets.items():
        n = o.shape[0]
        bounds = np.linspace(0, n, threads + 1).astype(int)

        def job(k, o=o, d=d, t=t, name=name, bounds=bounds):
            lo, hi = bounds[k], bounds[k + 1]
            pk = ps.buffers()
            m = hi - lo
            if name == "shadow":
                packets.occluded(ps.occluded, ps.scene, m, o[lo:hi], d[lo:hi], t[lo:hi],
                                 np.empty(m, np.int32), pk[2], pk[3], pk[4])
            else:
                packets.intersect(ps.intersect, ps.scene, m, o[lo:hi], d[lo:hi], t[lo:hi],
                                  np.empty(m, np.int32), np.empty(m, np.float32),
                                  np.empty(m, np.float32), np.empty(m, np.float32),
                                  pk[0], pk[1], pk[4])

        t0 = CLOCK[0]()
        with ThreadPoolExecutor(threads) as pool:
            list(pool.map(job, range(threads)))
        out[name] = n / (CLOCK[0]() - t0)
    return out


class EmbreeClock:
    """Stands in for a tracer's embreex scene and adds up the seconds spent in ``run``."""

    def __init__(self, scene):
        self.scene = scene
        self.seconds = []

    def run(self, *a, **k):
        t0 = CLOCK[0]()
        try:
            return self.scene.run(*a, **k)
        finally:
            self.seconds.append(CLOCK[0]() - t0)   # list.append is atomic


def bake_mix(engine, el, samples: int, seed: int) -> tuple[int, int]:
    """Closest-hit and occlusion rays of one estimation (counting wrappers, untimed)."""
    tr = engine.tracer
    counts = [0, 0]
    names = {"intersect": 0, "intersect32": 0, "intersect_uv": 0, "occluded": 1,
             "occluded32": 1}

    def counting(name):
        inner = getattr(tr, name)

        def call(o, *a, **k):
            counts[names[name]] += len(o)
            return inner(o, *a, **k)
        return call

    for name in names:
        setattr(tr, name, counting(name))
    try:
        sampled_field(engine, el, None, bases.CONSTANT, samples, seed)
    finally:
        for name in names:
            delattr(tr, name)
    return counts[0], counts[1]


def timed_estimate(engine, el, samples: int, seed: int) -> tuple[float, int, float]:
    """Seconds of one :func:`sampled_field`, its rays and the seconds inside embreex
    (summed over threads; NaN where the tracer has no ``_scene`` to clock)."""
    tr = engine.tracer
    clock = EmbreeClock(tr._scene) if hasattr(tr, "_scene") else None
    if clock is not None:
        tr._scene = clock
    try:
        r0 = tr.rays
        t0 = CLOCK[0]()
        sampled_field(engine, el, None, bases.CONSTANT, samples, seed)
        sec = CLOCK[0]() - t0
    finally:
        if clock is not None:
            tr._scene = clock.scene
    return sec, tr.rays - r0, sum(clock.seconds) if clock is not None else float("nan")


def stages_of_bake(stage: str, level: int, samples: int, threads: int) -> tuple[dict, int]:
    """Wall time of each part of a bake: read, BVH, mesh, estimate (one run) and the whole
    ``usdrad.bake`` with writing and validation; and the rays that bake traced."""
    t = {}
    t0 = CLOCK[0]()
    scene = read_stage(stage)
    t["read"] = CLOCK[0]() - t0
    t0 = CLOCK[0]()
    engine = Engine.build(scene, threads)
    t["bvh+emitters"] = CLOCK[0]() - t0
    t0 = CLOCK[0]()
    el = mesh.uniform(scene, level)
    t["mesh"] = CLOCK[0]() - t0
    t0 = CLOCK[0]()
    sampled_field(engine, el, None, bases.CONSTANT, samples, 0)
    t["estimate"] = CLOCK[0]() - t0
    engine.close()
    with tempfile.TemporaryDirectory() as tmp:
        t0 = CLOCK[0]()
        res = usdrad.bake(stage, os.path.join(tmp, "b.usda"), level=level, samples=samples,
                          threads=threads, progress=False)
        t["whole bake (write, validate)"] = CLOCK[0]() - t0
    return t, res.rays


def profile(engine, el, samples: int, seed: int, top: int) -> None:
    tr = engine.tracer
    clock = EmbreeClock(tr._scene) if hasattr(tr, "_scene") else None
    if clock is not None:
        tr._scene = clock
    prof = cProfile.Profile()
    prof.enable()
    t0 = time.perf_counter()
    sampled_field(engine, el, None, bases.CONSTANT, samples, seed)
    wall = time.perf_counter() - t0
    prof.disable()
    if clock is not None:
        tr._scene = clock.scene
    st = pstats.Stats(prof)
    embree = sum(clock.seconds) if clock is not None else float("nan")
    by_file: dict[str, float] = {}
    for (fname, _line, func), (_cc, _nc, tt, _ct, _callers) in st.stats.items():
        key = os.path.basename(fname) if fname != "~" else func
        by_file[key] = by_file.get(key, 0.0) + tt
    if clock is not None:   # embreex is Cython: its time shows as the caller's own time
        caller = [k for k in st.stats if k[2] == "run" and k[0] == __file__]
        for k in caller:
            by_file[os.path.basename(__file__)] -= st.stats[k][2]
        by_file["embreex run (clocked)"] = embree
    print(f"\n### Profile (cProfile, 1 thread, {wall:.2f} s wall under the profiler)\n")
    print(f"inside embreex run: {embree:.2f} s = {100 * embree / wall:.1f} % of the wall time\n")
    print("| where (own time by file or builtin) | s | % |\n|---|---:|---:|")
    for k, v in sorted(by_file.items(), key=lambda kv: -kv[1])[:14]:
        print(f"| {k} | {v:.3f} | {100 * v / wall:.1f} |")
    print(f"\nTop {top} functions by own time (embreex shows as the clock's `run`):\n```")
    st.sort_stats("tottime").print_stats(top)
    print("```")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--stage", default=STAGE)
    ap.add_argument("--level", type=int, default=4)
    ap.add_argument("--samples", type=int, default=64)
    ap.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--rays", type=int, default=1 << 20)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--cpu-time", action="store_true",
                    help="rates per CPU second of the process instead of per wall second")
    ap.add_argument("--profile", type=int, default=25, metavar="N",
                    help="profile one estimation and print the top N lines (0: no profile)")
    args = ap.parse_args(argv)
    if args.cpu_time:
        CLOCK[0] = time.process_time

    scene = read_stage(args.stage)
    probe = Engine.build(scene, 1)
    raw = RawEmbree(probe.tracer.buffers)
    sets = ray_sets(probe.tracer, scene, args.rays, np.random.default_rng(args.seed))
    el = mesh.uniform(scene, args.level)
    probe.packets = None   # the mix is counted at the embreex calls (the same rays)
    n_hit, n_occ = bake_mix(probe, el, args.samples, args.seed)
    probe.close()
    load = os.getloadavg()[0]
    print(f"# Throughput: {os.path.basename(args.stage)}, {len(probe.tracer.triangles)} triangles, "
          f"level {args.level} ({len(el)} elements) x {args.samples} samples\n")
    print(f"clock: {'process CPU time' if args.cpu_time else 'wall time'}; "
          f"load average at start {load:.2f} on {os.cpu_count()} cores; medians of "
          f"{args.repeats}; bake rays: {n_hit:,} closest-hit + {n_occ:,} occlusion\n")
    print("| threads | raw volume | raw surface | raw shadow | raw mix | bake | bake / raw mix "
          "| bake / raw volume | in embreex | packets mix | bake / packets mix |\n"
          "|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    medians = {}
    for th in args.threads:
        engine = Engine.build(scene, th)
        sampled_field(engine, el.take(np.arange(min(len(el), 64))), None, bases.CONSTANT,
                       args.samples, args.seed)   # warm-up
        rows = []
        with ThreadPoolExecutor(th) as pool:
            raw_rates(raw, {k: tuple(a[:BATCH] for a in v) for k, v in sets.items()}, pool)
            for _ in range(args.repeats):   # interleaved, so all see the same load
                r = raw_rates(raw, sets, pool if th > 1 else None)
                pr = packet_rates(engine.packets, sets, th) if engine.packets else r
                sec, rays, emb = timed_estimate(engine, el, args.samples, args.seed)
                mix = (n_hit + n_occ) / (n_hit / r["surface"]
                                         + n_occ / r.get("shadow", r["surface"]))
                pmix = (n_hit + n_occ) / (n_hit / pr["surface"]
                                          + n_occ / pr.get("shadow", pr["surface"]))
                rows.append((r["volume"], r["surface"], r.get("shadow", np.nan), mix,
                             rays / sec, sec, rays / sec / mix, rays / sec / r["volume"],
                             emb / (th * sec), pmix, rays / sec / pmix))
        engine.close()
        m = np.median(np.array(rows), axis=0)
        medians[th] = m
        print(f"| {th} | {m[0] / 1e6:.2f} M | {m[1] / 1e6:.2f} M | {m[2] / 1e6:.2f} M | "
              f"{m[3] / 1e6:.2f} M | {m[4] / 1e6:.2f} M ({m[5]:.2f} s) | {100 * m[6]:.1f} % | "
              f"{100 * m[7]:.1f} % | {100 * m[8]:.0f} % | {m[9] / 1e6:.2f} M | "
              f"{100 * m[10]:.1f} % |")
        sys.stdout.flush()
    print("\nRates are medians over repeats of per-repeat figures (ratios too); 'in embreex' "
          "is the time inside embreex run calls over threads x wall of the estimation (the "
          "bake traces in packets from compiled code now, so little of it is left there; "
          "USDRAD_NO_PACKETS=1 measures the embreex loops).")
    print(f"\n### Parts of a bake ({'CPU' if args.cpu_time else 'wall'} seconds, one run each, "
          "threads "
          f"{max(args.threads)})\n\n| part | s |\n|---|---:|")
    th = max(args.threads)
    parts, bake_rays = stages_of_bake(args.stage, args.level, args.samples, th)
    for k, v in parts.items():
        print(f"| {k} | {v:.3f} |")
    whole = bake_rays / parts["whole bake (write, validate)"]
    m = medians[th]
    print(f"\nCounted over the whole `usdrad.bake` (reading, BVH, meshing, writing and "
          f"validation included; one run, {th} threads): {bake_rays:,} rays, "
          f"{whole / 1e6:.2f} M rays/s = {100 * whole / m[3]:.1f} % of the raw mix, "
          f"{100 * whole / m[0]:.1f} % of raw volume rays (the medians above)")
    if args.profile:
        engine = Engine.build(scene, 1)
        profile(engine, el, args.samples, args.seed, args.profile)
        engine.close()
    print(f"\nload average at end {os.getloadavg()[0]:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
