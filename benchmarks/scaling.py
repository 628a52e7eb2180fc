"""Wall time and peak memory of bakes against element count and against triangle count.

    python benchmarks/scaling.py [--levels 2 3 4 5 6 7] [--samples 16] [--threads 2]
        [--triangles 1000 10000 100000 1000000] [--million] [--repeats 3]

Every point is a fresh subprocess (``--child``) running ``usdrad.bake`` with writing (a
``.usdc`` layer in a temporary folder; validation off, it is not what scales) and reporting
its own peak resident set (``VmHWM``), the peak after imports (the baseline),
and the time of each part: reading (``read_stage``: a fresh process pays USD's plugin
start-up here), estimation (``sampled_field``), writing (``prim_outputs`` + ``write_bake``),
and the whole bake. Bytes per element are the slope of peak memory against elements (least squares over
the largest levels), so the interpreter, USD and numpy baselines drop out.

* element count: the Cornell box at uniform levels 2..7 (4^L elements per patch);
* triangle count: the Cornell box plus a sphere of T triangles that occludes and reflects
  but is not baked (``usdrad:bake = false``), so the baked elements stay the same;
* ``--million``: one bake of about a million elements (the Cornell box at level 8 has
  1,245,184) and its peak memory, against the goal of 4 GiB;
* ``--workers 1 2``: past one process, the same bake on local Dask clusters of 1 and 2
  worker processes (1 thread each; cluster start and per-worker BVH build not timed, runs
  interleaved so both see the same load) and, as the baseline, in one process with 1 and 2
  threads (``--dask-level``, ``--dask-samples``).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
CORNELL = os.path.join(os.path.dirname(HERE), "stages", "cornell_box.usda")


def sphere_stage(path: str, triangles: int) -> int:
    """The Cornell box (sublayered) plus a latitude-longitude sphere of about ``triangles``
    triangles in the air, not baked. Returns the sphere's triangle count."""
    from pxr import Gf, Sdf, Usd, UsdGeom, Vt

    rings = max(2, int(round(np.sqrt(triangles / 4.0))))
    segs = 2 * rings
    th = np.linspace(0, np.pi, rings + 1)
    ph = np.linspace(0, 2 * np.pi, segs + 1)[:-1]
    centre, radius = np.array([278.0, 330.0, 280.0]), 70.0
    pts = [centre + radius * np.array([0, 1.0, 0])]
    for t in th[1:-1]:
        pts += [centre + radius * np.array([np.sin(t) * np.cos(p), np.cos(t), np.sin(t) * np.sin(p)])
                for p in ph]
    pts.append(centre - radius * np.array([0, 1.0, 0]))
    top, bottom = 0, len(pts) - 1

    def ring(i, j):   # ring i in 1..rings-1, segment j
        return 1 + (i - 1) * segs + j % segs

    faces = []
    for j in range(segs):   # outward winding (counter-clockwise seen from outside)
        faces.append((top, ring(1, j + 1), ring(1, j)))
        faces.append((bottom, ring(rings - 1, j), ring(rings - 1, j + 1)))
    for i in range(1, rings - 1):
        for j in range(segs):
            a, b, c, d = ring(i, j), ring(i, j + 1), ring(i + 1, j + 1), ring(i + 1, j)
            faces += [(a, b, c), (a, c, d)]
    stage = Usd.Stage.CreateNew(path)
    stage.GetRootLayer().subLayerPaths.append(CORNELL)
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    UsdGeom.SetStageMetersPerUnit(stage, UsdGeom.GetStageMetersPerUnit(Usd.Stage.Open(CORNELL)))
    stage.SetDefaultPrim(stage.GetPrimAtPath("/World"))
    m = UsdGeom.Mesh.Define(stage, "/World/Occluder")
    m.CreatePointsAttr(Vt.Vec3fArray([Gf.Vec3f(*map(float, p)) for p in pts]))
    m.CreateFaceVertexCountsAttr(Vt.IntArray([3] * len(faces)))
    m.CreateFaceVertexIndicesAttr(Vt.IntArray([int(k) for f in faces for k in f]))
    m.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
    m.CreateDisplayColorPrimvar().Set(Vt.Vec3fArray([Gf.Vec3f(0.6, 0.6, 0.6)]))
    m.GetPrim().CreateAttribute("usdrad:bake", Sdf.ValueTypeNames.Bool).Set(False)
    stage.GetRootLayer().Save()
    return len(faces)


def peak_rss() -> int:
    """This process's peak resident set in bytes: ``VmHWM`` (per address space, so reset by
    exec; ``ru_maxrss`` is not: it keeps the parent's size at fork)."""
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024


def child(spec: dict) -> dict:
    """One bake in this (fresh) process; parts timed by wrapping the modules' functions."""
    import usdrad
    from usdrad.methods import pathtrace
    from usdrad.usd import read as usdread
    from usdrad.writer import layer as usdwrite

    base = peak_rss()
    parts = {"read": 0.0, "estimate": 0.0, "write": 0.0}

    def timed(mod, name, key):
        fn = getattr(mod, name)

        def wrapper(*a, **k):
            t0 = time.perf_counter()
            try:
                return fn(*a, **k)
            finally:
                parts[key] += time.perf_counter() - t0
        setattr(mod, name, wrapper)

    timed(usdread, "read_stage", "read")
    timed(pathtrace, "sampled_field", "estimate")
    timed(usdwrite, "write_bake", "write")
    timed(usdwrite, "prim_outputs", "write")   # the refined topology and primvar arrays
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        res = usdrad.bake(spec["stage"], os.path.join(tmp, "bake.usdc"), level=spec["level"],
                          samples=spec["samples"], threads=spec["threads"], progress=False,
                          validate=False)
        wall = time.perf_counter() - t0
    peak = peak_rss()
    return dict(parts, wall=wall, peak=peak, base=base, elements=res.n_elements, rays=res.rays,
                patches=int(res.scene.n_patches))


def run_child(spec: dict) -> dict:
    out = subprocess.run([sys.executable, __file__, "--child", json.dumps(spec)],
                         capture_output=True, text=True)
    if out.returncode:
        raise RuntimeError(out.stderr[-2000:])
    return json.loads(out.stdout.strip().splitlines()[-1])


def median_runs(spec: dict, repeats: int) -> dict:
    runs = [run_child(spec) for _ in range(repeats)]
    return {k: statistics.median(r[k] for r in runs) if isinstance(runs[0][k], float) else
            runs[0][k] for k in runs[0]}


def mib(b: float) -> str:
    return f"{b / 2**20:.0f}"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--levels", type=int, nargs="*", default=[2, 3, 4, 5, 6, 7])
    ap.add_argument("--samples", type=int, default=16)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--triangles", type=int, nargs="*", default=[1000, 10000, 100000, 1000000])
    ap.add_argument("--tri-level", type=int, default=4)
    ap.add_argument("--million", action="store_true")
    ap.add_argument("--million-samples", type=int, default=4)
    ap.add_argument("--workers", type=int, nargs="*", default=[])
    ap.add_argument("--dask-level", type=int, default=6)
    ap.add_argument("--dask-samples", type=int, default=256)
    ap.add_argument("--child", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.child:
        print(json.dumps(child(json.loads(args.child))))
        return 0

    print(f"# Scaling ({args.threads} threads, {args.samples} samples per element, medians of "
          f"{args.repeats} fresh processes; load average {os.getloadavg()[0]:.2f} on "
          f"{os.cpu_count()} cores)\n")
    if args.levels:
        element_section(args)

    if args.triangles:
        print(f"\n## Triangles (Cornell box at level {args.tri_level} plus an unbaked sphere)\n")
        print("| sphere triangles | patches | elements | wall s | read s | estimate s | write s "
              "| rays/s (estimate) | peak MiB |\n|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
        with tempfile.TemporaryDirectory() as tmp:
            for k in args.triangles:
                path = os.path.join(tmp, f"sphere_{k}.usda")
                n_tri = sphere_stage(path, k)
                r = median_runs(dict(stage=path, level=args.tri_level, samples=args.samples,
                                     threads=args.threads), args.repeats)
                print(f"| {n_tri:,} | {r['patches']:,} | {r['elements']:,} | {r['wall']:.2f} | "
                      f"{r['read']:.2f} | {r['estimate']:.2f} | {r['write']:.2f} | "
                      f"{r['rays'] / r['estimate'] / 1e6:.2f} M | {mib(r['peak'])} |")
                sys.stdout.flush()

    if args.million:
        r = run_child(dict(stage=CORNELL, level=8, samples=args.million_samples,
                           threads=args.threads))
        print(f"\n## A million elements\n\nCornell box level 8: {r['elements']:,} elements x "
              f"{args.million_samples} samples, {r['rays']:,} rays: wall {r['wall']:.1f} s "
              f"(read {r['read']:.1f}, estimate {r['estimate']:.1f}, write {r['write']:.1f}); "
              f"peak {r['peak'] / 2**30:.2f} GiB (baseline {r['base'] / 2**30:.2f} GiB), "
              f"{(r['peak'] - r['base']) / r['elements']:.0f} bytes per element above baseline; "
              f"goal 4 GiB: {'met' if r['peak'] < 4 * 2**30 else 'NOT met'}")
    if args.workers:
        dask_section(args)
    print(f"\nload average at end {os.getloadavg()[0]:.2f}")
    return 0


def element_section(args) -> None:
    print("## Elements (Cornell box, uniform levels)\n")
    print("| level | elements | rays | wall s | read s | estimate s | write s | estimate µs / "
          "element | peak MiB | baseline MiB |\n|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    rows = []
    for lv in args.levels:
        r = median_runs(dict(stage=CORNELL, level=lv, samples=args.samples,
                             threads=args.threads), args.repeats)
        rows.append(r)
        print(f"| {lv} | {r['elements']:,} | {r['rays']:,} | {r['wall']:.2f} | {r['read']:.2f} | "
              f"{r['estimate']:.2f} | {r['write']:.2f} | "
              f"{1e6 * r['estimate'] / r['elements']:.1f} | {mib(r['peak'])} | {mib(r['base'])} |")
        sys.stdout.flush()
    e = np.array([r["elements"] for r in rows], float)
    big = e >= np.sort(e)[-3] if len(e) >= 3 else np.ones_like(e, bool)
    for key in ("estimate", "wall"):
        t = np.array([r[key] for r in rows])
        slope = np.polyfit(np.log(e[big]), np.log(t[big]), 1)[0]
        print(f"\n{key} time ~ elements^{slope:.3f} over the {int(big.sum())} largest levels "
              f"(1 = linear); per element, largest / smallest of them: "
              f"{(t[big][-1] / e[big][-1]) / (t[big][0] / e[big][0]):.2f}")
    peak = np.array([r["peak"] for r in rows], float)
    bpe = np.polyfit(e[big], peak[big], 1)[0]
    print(f"\npeak memory slope: {bpe:.0f} bytes per element (at {args.samples} samples per "
          "element; the baker's chunking bounds per-sample buffers)")



def dask_section(args) -> None:
    import usdrad
    from usdrad import distributed as ud

    kw = dict(level=args.dask_level, samples=args.dask_samples, write=False, progress=False,
              validate=False)
    recipe = ud.recipe_for(CORNELL)
    times: dict[str, list[float]] = {}
    loads = []
    ref = None
    clusters = {w: ud.cluster(workers=w) for w in args.workers}
    clients = {w: c.__enter__() for w, c in clusters.items()}
    try:
        execs = {w: ud.DaskExecutor(clients[w], recipe) for w in args.workers}
        for ex in execs.values():
            ex.warm()
        for _ in range(args.repeats):
            for name in [f"{w} worker(s)" for w in args.workers] + ["1 process, 1 thread",
                                                                   "1 process, 2 threads"]:
                loads.append(os.getloadavg()[0])
                t0 = time.perf_counter()
                if "worker" in name:
                    res = usdrad.bake(CORNELL, executor=execs[int(name.split()[0])], **kw)
                else:
                    res = usdrad.bake(CORNELL, threads=int(name.split(", ")[1][0]), **kw)
                times.setdefault(name, []).append(time.perf_counter() - t0)
                if ref is None:
                    ref = res.field.values
                same = res.field.values.tobytes() == ref.tobytes()
                times.setdefault(name + " identical", []).append(float(same))
    finally:
        for c in clusters.values():
            c.__exit__(None, None, None)
    print(f"\n## Past one process (Dask, loopback)\n\nCornell box level {args.dask_level} x "
          f"{args.dask_samples} samples ({res.n_elements:,} elements, {res.rays:,} rays); "
          f"{args.repeats} interleaved runs, load average during {min(loads):.2f}..{max(loads):.2f} "
          f"on {os.cpu_count()} cores\n")
    print("| run | median s | runs s | identical to the first |\n|---|---:|---|---|")
    for name, t in times.items():
        if name.endswith("identical"):
            continue
        print(f"| {name} | {statistics.median(t):.1f} | {', '.join(f'{x:.1f}' for x in t)} | "
              f"{'yes' if all(times[name + ' identical']) else 'NO'} |")
    w1, w2 = (f"{w} worker(s)" for w in (1, 2))
    if w1 in times and w2 in times:
        print(f"\n2 workers vs 1: {statistics.median(times[w1]) / statistics.median(times[w2]):.2f}x "
              "(ratio of medians)")


if __name__ == "__main__":
    sys.exit(main())
