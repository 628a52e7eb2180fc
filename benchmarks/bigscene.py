"""A big production-like scene baked with the defaults: a chess set of about 800k triangles.

    python benchmarks/bigscene.py [--repeats 2] [--threads 2] [--usda] [--scale 1.0]
        [--profile FILE] [--keep DIR]

The stage is generated deterministically in a temporary folder (``--keep`` keeps it): a
board (8 x 8 squares of alternating albedo 0.2 / 0.8 and a frame) on a table, and 32 lathed
pieces of revolution (pawns, rooks, knights, bishops, queens, kings; a knight's body is
lathed and bent) whose meshes are quads with triangle fans at the poles, 7k to 45k triangles
each as in a modelled set. Each piece type is one prototype in ``pieces.usdc`` that the
pieces reference (``references = @pieces.usdc@</Pawn>`` with their own transform and
albedo: white 0.8, black 0.2); lit by a DomeLight and a DistantLight (sun).
``subdivisionScheme = "none"`` as an exporter writes for a polygonal model.

Each bake is a fresh subprocess (``--child``) running ``usdrad.bake`` with the defaults as
``usdrad bake chess.usda`` does (output unnamed: ``.usdc`` above 100k elements; validation
on), reporting elements, rays, wall seconds, each phase's seconds (``BakeResult.phases``,
the summary's ``usdrad: phases:`` line), its peak resident set (``VmHWM``) and the size of
the layer written. ``--usda`` adds one bake that names a ``.usda`` output. ``--profile``
writes a cProfile of one extra bake. The load average is printed with every figure.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time

import numpy as np

#: (name, triangles per piece at scale 1, count per side)
PIECES = (("Pawn", 16500, 8), ("Rook", 22500, 2), ("Knight", 45500, 2), ("Bishop", 27000, 2),
          ("Queen", 35000, 1), ("King", 39000, 1))
SQUARE = 0.055          # metres


def profile(name: str, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Radius and height (metres) of a piece's outline at parameter ``t`` in [0, 1] (bottom
    centre to top centre): a base, a stem and a head, different per piece type."""
    size = {"Pawn": 0.05, "Rook": 0.058, "Knight": 0.062, "Bishop": 0.07, "Queen": 0.082,
            "King": 0.092}[name]
    base_r = {"Pawn": 0.016, "Rook": 0.018, "Knight": 0.018, "Bishop": 0.018, "Queen": 0.020,
              "King": 0.021}[name]
    # the outline runs out along the underside (t < 0.05), up the side and over the head
    s = np.clip((t - 0.05) / 0.95, 0, 1)
    r = base_r * (1.0 - 0.35 * np.sin(np.pi * np.minimum(s / 0.25, 1)) ** 2)   # base moulding
    stem = 0.45 + 0.25 * s
    r = np.where(s > 0.12, base_r * (stem + 0.12 * np.cos(9 * np.pi * s) * (s < 0.6)), r)
    head = {"Pawn": 0.9, "Rook": 1.0, "Knight": 0.85, "Bishop": 0.8, "Queen": 0.95,
            "King": 0.9}[name]
    hs = np.clip((s - 0.7) / 0.3, 0, 1)
    r = np.where(s > 0.7, base_r * head * np.sqrt(np.maximum(1 - (2 * hs - 1) ** 2, 0) * 0.8
                                                  + 0.2 * (1 - hs)), r)
    y = size * s
    bottom = t < 0.05
    r = np.where(bottom, base_r * t / 0.05, r)
    y = np.where(bottom, 0.0, y)
    return r, y


def lathe(name: str, triangles: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A surface of revolution of about ``triangles`` triangles: points (n, 3), counts,
    indices; quads between rings and triangle fans at both poles, outward winding."""
    seg = int(max(16, round(np.sqrt(triangles / 2.0) * 1.4)))
    rings = int(max(8, round(triangles / (2.0 * seg)))) + 1
    t = np.linspace(0, 1, rings + 2)[1:-1]            # interior rings (poles excluded)
    r, y = profile(name, t)
    phi = np.linspace(0, 2 * np.pi, seg + 1)[:-1]
    ring_pts = np.stack([r[:, None] * np.cos(phi)[None], np.broadcast_to(y[:, None], (rings, seg)),
                         r[:, None] * np.sin(phi)[None]], -1).reshape(-1, 3)
    _, top_y = profile(name, np.array([1.0]))
    pts = np.concatenate([[[0.0, 0.0, 0.0]], ring_pts, [[0.0, float(top_y[0]), 0.0]]])
    bottom, top = 0, len(pts) - 1

    def rid(i, j):
        return 1 + i * seg + (j % seg)

    j = np.arange(seg)
    # going around phi from +x to +z is clockwise seen from +y: (j+1, j) ordering is outward
    fan_b = np.stack([np.full(seg, bottom), rid(0, j), rid(0, j + 1)], 1)
    fan_t = np.stack([np.full(seg, top), rid(rings - 1, j + 1), rid(rings - 1, j)], 1)
    ii, jj = np.meshgrid(np.arange(rings - 1), j, indexing="ij")
    ii, jj = ii.ravel(), jj.ravel()
    quads = np.stack([rid(ii, jj), rid(ii + 1, jj), rid(ii + 1, jj + 1), rid(ii, jj + 1)], 1)
    # orient outward: check one side quad's normal against its radial direction
    q = pts[quads[len(quads) // 2]]
    n = np.cross(q[2] - q[0], q[3] - q[1])
    if np.dot(n, q.mean(0) * [1, 0, 1]) < 0:
        quads = quads[:, ::-1]
        fan_b, fan_t = fan_b[:, ::-1], fan_t[:, ::-1]
    if name == "Knight":   # bend the upper half forward: not a solid of revolution any more
        h = pts[:, 1] / max(float(pts[:, 1].max()), 1e-9)
        pts[:, 0] += 0.02 * np.clip(h - 0.4, 0, None) ** 2 * 6
        pts[:, 2] *= 1.0 - 0.3 * np.clip(h - 0.5, 0, None)
    counts = np.concatenate([np.full(seg, 3), np.full(len(quads), 4), np.full(seg, 3)])
    indices = np.concatenate([fan_b.ravel(), quads.ravel(), fan_t.ravel()])
    return pts, counts, indices


def triangle_count(counts: np.ndarray) -> int:
    return int(np.sum(counts - 2))


def write_stage(folder: str, scale: float = 1.0) -> dict:
    """The chess set in ``folder``: ``pieces.usdc`` (one prototype per piece type) and
    ``chess.usda`` (board, table, 32 referencing pieces, lights). Returns counts."""
    from pxr import Gf, Usd, UsdGeom, UsdLux, Vt

    def mesh(stage, path, pts, counts, indices, color=None, uniform=None):
        m = UsdGeom.Mesh.Define(stage, path)
        m.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(np.asarray(pts, np.float32)))
        m.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(np.asarray(counts, np.int32)))
        m.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(np.asarray(indices, np.int32)))
        m.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
        lo, hi = np.min(pts, 0), np.max(pts, 0)
        m.CreateExtentAttr(Vt.Vec3fArray([Gf.Vec3f(*map(float, lo)), Gf.Vec3f(*map(float, hi))]))
        if uniform is not None:
            pv = m.CreateDisplayColorPrimvar(UsdGeom.Tokens.uniform)
            pv.Set(Vt.Vec3fArray.FromNumpy(np.asarray(uniform, np.float32)))
        elif color is not None:
            m.CreateDisplayColorPrimvar().Set(Vt.Vec3fArray([Gf.Vec3f(*color)]))
        return m

    lib = Usd.Stage.CreateNew(os.path.join(folder, "pieces.usdc"))
    UsdGeom.SetStageUpAxis(lib, UsdGeom.Tokens.y)
    UsdGeom.SetStageMetersPerUnit(lib, 1.0)
    proto_tris = {}
    for name, tris, _ in PIECES:
        UsdGeom.Xform.Define(lib, f"/{name}")
        pts, counts, indices = lathe(name, int(tris * scale))
        mesh(lib, f"/{name}/Body", pts, counts, indices)
        proto_tris[name] = (triangle_count(counts), len(counts))
    lib.GetRootLayer().Save()

    stage = Usd.Stage.CreateNew(os.path.join(folder, "chess.usda"))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    world = UsdGeom.Xform.Define(stage, "/World")
    stage.SetDefaultPrim(world.GetPrim())
    # the board: 8 x 8 squares (2 x 2 quads each) and a frame, per-face albedo
    n = 16
    half = 4 * SQUARE
    xs = np.linspace(-half, half, n + 1)
    gx, gz = np.meshgrid(xs, xs, indexing="ij")
    top = np.stack([gx.ravel(), np.full(gx.size, 0.02), gz.ravel()], 1)
    i, k = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    i, k = i.ravel(), k.ravel()
    v = i * (n + 1) + k
    quads = np.stack([v, v + 1, v + n + 2, v + n + 1], 1)     # normal +y
    dark = ((i // 2 + k // 2) % 2 == 0)
    colors = np.where(dark[:, None], 0.2, 0.8) * np.ones((1, 3))
    mesh(stage, "/World/Board/Squares", top, np.full(len(quads), 4), quads.ravel(),
         uniform=colors)
    # frame: a box around the squares (outward faces), albedo 0.45
    f, h = half + 0.03, 0.02
    box = np.array([[-f, 0, -f], [f, 0, -f], [f, 0, f], [-f, 0, f],
                    [-f, h, -f], [f, h, -f], [f, h, f], [-f, h, f]])
    faces = np.array([[0, 1, 5, 4], [1, 2, 6, 5], [2, 3, 7, 6], [3, 0, 4, 7]])
    inner = np.array([[-half, h + 1e-4, -half], [half, h + 1e-4, -half], [half, h + 1e-4, half],
                      [-half, h + 1e-4, half]])
    pts = np.concatenate([box, inner])
    rim = np.array([[4, 8, 9, 5], [5, 9, 10, 6], [6, 10, 11, 7], [7, 11, 8, 4]])
    mesh(stage, "/World/Board/Frame", pts, np.full(8, 4),
         np.concatenate([faces[:, ::-1], rim[:, ::-1]]).ravel(), color=(0.45, 0.3, 0.2))
    # the table
    t = 0.6
    mesh(stage, "/World/Table", np.array([[-t, 0, -t], [-t, 0, t], [t, 0, t], [t, 0, -t]]),
         [4], [0, 1, 2, 3], color=(0.5, 0.5, 0.5))
    # the pieces: references to the prototypes, own transform and albedo
    back = ["Rook", "Knight", "Bishop", "Queen", "King", "Bishop", "Knight", "Rook"]
    n_tris = 2 * n * n + 8 * 2 + 2
    n_faces = n * n + 9
    count = 0
    for side, (row_back, row_pawn, albedo) in enumerate(((0, 1, 0.8), (7, 6, 0.2))):
        for col in range(8):
            for row, name in ((row_back, back[col]), (row_pawn, "Pawn")):
                x = -half + (col + 0.5) * SQUARE
                z = -half + (row + 0.5) * SQUARE
                p = stage.DefinePrim(f"/World/Pieces/{name}_{count:02d}", "Xform")
                p.GetReferences().AddReference("./pieces.usdc", f"/{name}")
                xf = UsdGeom.Xformable(p)
                xf.AddTranslateOp().Set(Gf.Vec3d(x, 0.02, z))
                xf.AddRotateYOp().Set(float(180 * side + 7 * ((count * 37) % 11 - 5)))
                body = UsdGeom.Mesh(stage.GetPrimAtPath(p.GetPath().AppendChild("Body")))
                body.CreateDisplayColorPrimvar().Set(Vt.Vec3fArray([Gf.Vec3f(albedo, albedo,
                                                                             albedo)]))
                n_tris += proto_tris[name][0]
                n_faces += proto_tris[name][1]
                count += 1
    dome = UsdLux.DomeLight.Define(stage, "/World/Sky")
    dome.CreateIntensityAttr(0.6)
    dome.CreateColorAttr(Gf.Vec3f(0.8, 0.9, 1.0))
    sun = UsdLux.DistantLight.Define(stage, "/World/Sun")
    sun.CreateIntensityAttr(3.0)
    sun.CreateAngleAttr(0.53)
    UsdGeom.Xformable(sun).AddRotateXYZOp().Set(Gf.Vec3f(-50.0, 30.0, 0.0))
    stage.GetRootLayer().Save()
    return dict(stage=os.path.join(folder, "chess.usda"), triangles=n_tris, faces=n_faces,
                pieces=count, meshes=count + 3)


def peak_kib() -> int:
    with open("/proc/self/status") as fh:
        for line in fh:
            if line.startswith("VmHWM:"):
                return int(line.split()[1])
    return 0


def child(spec: dict) -> dict:
    """One bake with the defaults in this fresh process."""
    import usdrad

    out = spec.get("output")
    prof = None
    if spec.get("profile"):
        import cProfile
        prof = cProfile.Profile()
        prof.enable()
    t0 = time.perf_counter()
    kw = {"samples": spec["samples"]} if spec.get("samples") else {}
    res = usdrad.bake(spec["stage"], out, threads=spec.get("threads"), progress=False, **kw)
    wall = time.perf_counter() - t0
    if prof is not None:
        prof.disable()
        prof.dump_stats(spec["profile"])
    size = os.path.getsize(res.output)
    written = res.output
    os.remove(written)
    return dict(wall=wall, elements=res.n_elements, rays=res.rays, phases=res.phases,
                peak_mib=peak_kib() / 1024, bytes=size, output=os.path.basename(written),
                method=str(res.provenance.get("method")), info={k: v for k, v in
                                                                res.provenance.items()
                                                                if k.startswith(("auto", "shoot",
                                                                                 "pilot"))})


def run_child(spec: dict) -> dict:
    load = os.getloadavg()[0]
    out = subprocess.run([sys.executable, os.path.abspath(__file__), "--child", json.dumps(spec)],
                         capture_output=True, text=True)
    if out.returncode:
        raise RuntimeError(out.stderr[-3000:])
    r = json.loads(out.stdout.strip().splitlines()[-1])
    r["load"] = load
    return r


def row(label: str, r: dict) -> str:
    ph = ", ".join(f"{k} {v:.1f}" for k, v in r["phases"].items())
    return (f"| {label} | {r['elements']:,} | {r['rays'] / 1e6:.1f} M | {r['wall']:.1f} | {ph} | "
            f"{r['rays'] / max(r['phases'].get('estimate', 1e-9), 1e-9) / 1e6:.2f} M | "
            f"{r['peak_mib']:.0f} | {r['bytes'] / 1e6:.1f} ({r['output'].rsplit('.', 1)[1]}) | "
            f"{r['load']:.2f} |")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--threads", type=int, default=None)
    ap.add_argument("--scale", type=float, default=1.0, help="triangles per piece x this")
    ap.add_argument("--usda", action="store_true", help="also one bake named .usda")
    ap.add_argument("--samples", type=int, default=None,
                    help="not the defaults: --samples N (e.g. 1 to time the other phases)")
    ap.add_argument("--profile", help="cProfile of one extra bake into this file")
    ap.add_argument("--keep", help="generate the stage in this folder and keep it")
    ap.add_argument("--child", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.child:
        print(json.dumps(child(json.loads(args.child))))
        return 0
    with tempfile.TemporaryDirectory() as tmp:
        folder = args.keep or tmp
        os.makedirs(folder, exist_ok=True)
        t0 = time.perf_counter()
        info = write_stage(folder, args.scale)
        gen = time.perf_counter() - t0
        what = f"samples {args.samples}" if args.samples else "defaults"
        print(f"# Big scene: a chess set ({info['triangles']:,} triangles, {info['faces']:,} "
              f"faces, {info['meshes']} meshes, {info['pieces']} referencing pieces; generated "
              f"in {gen:.1f} s); {what}, threads {args.threads or os.cpu_count()}; load "
              f"average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores\n")
        print("| run | elements | rays | wall s | phases s | rays/s (estimate) | peak MiB | "
              "output MB | load |\n|---|---:|---:|---:|---|---:|---:|---:|---:|")
        base = dict(stage=info["stage"], threads=args.threads, samples=args.samples)
        runs = []
        for k in range(args.repeats):
            r = run_child(base)
            runs.append(r)
            print(row(f"{what} #{k + 1}", r))
            sys.stdout.flush()
        if args.usda:
            r = run_child(dict(base, output=os.path.join(folder, "chess.bake.usda")))
            print(row(f"{what}, -o .usda", r))
        if args.profile:
            r = run_child(dict(base, profile=os.path.abspath(args.profile)))
            print(row("profiled (cProfile)", r))
        med = {k: statistics.median(r[k] for r in runs) for k in ("wall", "peak_mib", "bytes")}
        phases = {k: statistics.median(r["phases"].get(k, 0.0) for r in runs)
                  for k in runs[0]["phases"]}
        print(f"\nmedians of {len(runs)}: wall {med['wall']:.1f} s (target 20 s), peak "
              f"{med['peak_mib']:.0f} MiB (target 1024), written {med['bytes'] / 1e6:.1f} MB "
              f"(target 30); phases " + ", ".join(f"{k} {v:.2f}" for k, v in phases.items()))
        print(f"method: {runs[0]['method']} {runs[0]['info']}")
        print(f"\nload average at end {os.getloadavg()[0]:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
