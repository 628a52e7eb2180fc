"""The real Open Chess Set under a dome, baked in a fresh process: wall, phases, peak, layer.

    python benchmarks/chess.py [--samples N] [--repeats 1] [--threads 2] [-- extra bake keywords]

Bakes ``../shared/assets/stages/chess_dome.usda`` (the asset referenced from
``shared/assets/OpenChessSet``; found in any parent folder of the repository, or
``$USDRAD_SHARED``) with the defaults (``--samples`` overrides the count, e.g. 4 to see the
set-up phases) and ``validate=False`` until its MaterialX materials are read. Each bake is a
fresh subprocess (``--child``) reporting elements, rays, wall seconds, each phase's seconds
(``BakeResult.phases``), its peak resident set (``VmHWM``), the size of the ``.usdc`` layer
written and the relative standard error (by area, plain mean, unlit values: the summary's
figures, ``BakeResult.stderr_stats``). The load average is printed with every figure.
This is a measurement, not a test: on a 2-core machine one bake takes minutes.

Memory (issue 22, defaults, ``/usr/bin/time -v``, loads 3.4-4.8): peak 4.90 GB at
``71e9597``, 4.29 GB after the read's measures (texture images let go as copied, RGB texels,
joins that drop their parts, ``malloc_trim``, int32 keys); ``read_stage`` alone 4.80 -> 2.91
GB. Phase by phase: docs/performance.md, "Memory of the read".
``--noise-report [NPZ]`` dumps every distinct value (a cluster's) and prints the distribution
of relative standard errors (black, unlit, percentiles, bands by area) and the budget each
allocation needs for 3 % (:func:`noise_report`); ``--noise-report NPZ --repeats 0`` reports
an earlier dump without baking. ``--face-error GAIN`` bakes two knights (the rest of the
set occludes and reflects) per face at GAIN x the samples as a reference and compares the
default clustered bake with it face by face, beside the per-face default's error
(:func:`face_error_report`); ``--clustered-from NPZ`` takes the clustered values from a
``--faces NPZ`` dump of a full bake instead of baking them again.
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
from pathlib import Path

STAGE = Path("assets") / "stages" / "chess_dome.usda"


def find_stage() -> Path | None:
    env = os.environ.get("USDRAD_SHARED")
    roots = [Path(env)] if env else []
    roots += [p / "shared" for p in Path(__file__).resolve().parents]
    for r in roots:
        if (r / STAGE).is_file():
            return r / STAGE
    return None


def peak_kib() -> int:
    with open("/proc/self/status") as fh:
        for line in fh:
            if line.startswith("VmHWM:"):
                return int(line.split()[1])
    return 0


def child(spec: dict) -> dict:
    """One bake in this fresh process."""
    import numpy as np

    import usdrad
    from usdrad.color import LUMA
    from usdrad.mesh.clusters import value_rows

    t0 = time.perf_counter()
    kw = dict(spec.get("keywords", {}))
    if spec.get("samples"):
        kw["samples"] = spec["samples"]
    res = usdrad.bake(spec["stage"], spec["output"], threads=spec.get("threads"),
                      progress=False, validate=False, **kw)
    wall = time.perf_counter() - t0
    size = os.path.getsize(res.output)
    os.remove(res.output)
    # the median beside the mean: a few hidden faces (a piece's base on the board) hold
    # values near zero whose relative error is near 1 and dominate the mean
    rel = []
    for p in res.parts:
        r = value_rows(p.elements, p.field)
        lum, err = p.field.values[r] @ LUMA, p.field.stderr[r] @ LUMA
        ok = lum > 1e-12 * max(float(lum.max(initial=0)), 1e-300)
        rel.append(err[ok] / lum[ok])
    rel = np.concatenate(rel)
    if spec.get("faces"):
        dump_faces(res, spec["faces"])
    if spec.get("dump"):
        dump_values(res, spec["dump"], spec.get("samples") or res.settings.samples)
    st = res.stderr_stats()
    return dict(wall=wall, elements=res.n_elements, rays=res.rays, phases=res.phases,
                peak_mib=peak_kib() / 1024, bytes=size, mrs=res.mean_relative_stderr,
                plain_rs=st.mean, unlit=st.unlit,
                median_rs=float(np.median(rel)) if rel.size else float("nan"),
                clusters=int(res.provenance.get("faceClusters", res.n_elements)),
                faces=int(res.scene.n_patches))


def dump_values(res, path: str, samples: int) -> None:
    """Per distinct value (a face cluster's, or an element's) of every part: luminance,
    standard error, area, faces and samples, as an ``.npz`` for :func:`noise_report`."""
    import numpy as np

    from usdrad import mesh
    from usdrad.color import LUMA

    out = {k: [] for k in ("lum", "err", "area", "faces", "samples")}
    for p in res.parts:
        el = p.elements
        r = mesh.clusters.value_rows(el, p.field)
        a = mesh.clusters.value_areas(res.scene, el, p.field, r)
        out["lum"].append(p.field.values[r] @ LUMA)
        out["err"].append(p.field.stderr[r] @ LUMA)
        out["area"].append(np.ones(r.size) if a is None else a)
        if el.cluster is not None and p.field.interpolation == "uniform":
            cid = mesh.clusters.compact(el.cluster)
            k = mesh.clusters.sizes(cid)[cid[r]]
        else:
            k = np.ones(r.size, np.int64)
        out["faces"].append(k)
        gain = np.where(k > 1, mesh.clusters.SAMPLE_GAIN, 1) if el.cluster is not None else 1
        out["samples"].append(samples * gain * np.ones(r.size, np.int64))
    np.savez(path, **{k: np.concatenate(v) for k, v in out.items()})


def noise_report(path: str, target: float = 0.03) -> str:
    """The distribution of per-value relative standard error of a dumped bake
    (:func:`dump_values`), and what allocations of the same samples would give.

    Black: value 0. Unlit: value <= its standard error (zero within it). The rest are lit.
    Predictions assume the per-sample standard deviation ``sigma_i = err_i sqrt(n_i)`` and
    equal cost per sample (not measured per cluster): the area-weighted mean relative error
    of lit values under counts n_i is ``sum A_i r_i / sqrt(n_i) / sum A_i`` with
    ``r_i = sigma_i / mu_i``; its minimum for a budget N is at ``n_i ~ (A_i r_i)^(2/3)``
    (Lagrange), the plain mean's at ``n_i ~ r_i^(2/3)``, the RMS's at ``n_i ~ r_i``
    (Neyman). Each is printed as the budget to reach ``target``, relative to today's."""
    import numpy as np

    from usdrad.mesh.clusters import lit_values

    d = np.load(path)
    lum, err, area, faces, n = (d[k] for k in ("lum", "err", "area", "faces", "samples"))
    lines = []
    black = lum <= 0
    lit = lit_values(lum, err)
    unlit = ~lit
    old = lum > 1e-12 * lum.max()      # the summary's old rule: every positive value
    rel_old = err[old] / lum[old]
    rel = err[lit] / lum[lit]
    a = area[lit]
    lines.append(f"values {lum.size:,} ({int(np.sum(faces > 1)):,} clusters of >= 2 faces, "
                 f"{int(faces.sum()):,} faces); black {int(black.sum()):,}, unlit (value <= "
                 f"stderr) {int(unlit.sum()):,}, lit {int(lit.sum()):,}; unlit area "
                 f"{100 * area[unlit].sum() / area.sum():.2f} % of the total")
    hi = rel_old >= 0.5
    lines.append(f"old mean (every positive value) {100 * rel_old.mean():.2f} % over "
                 f"{rel_old.size:,}; values with rel >= 0.5: {int(hi.sum()):,} carry "
                 f"{100 * rel_old[hi].sum() / rel_old.sum():.0f} % of that sum; without "
                 f"unlit: plain mean {100 * rel.mean():.2f} %, area-weighted "
                 f"{100 * np.sum(a * rel) / a.sum():.2f} %, RMS "
                 f"{100 * np.sqrt(np.mean(rel ** 2)):.2f} %")
    q = np.percentile(rel, [10, 50, 90, 99])
    lines.append("lit rel. stderr percentiles p10 / p50 / p90 / p99 / max: "
                 + " / ".join(f"{100 * v:.2f} %" for v in (*q, rel.max())))
    for lo, hi_ in ((0, 0.01), (0.01, 0.03), (0.03, 0.1), (0.1, 0.3), (0.3, 1.01)):
        m = (rel >= lo) & (rel < hi_)
        lines.append(f"  rel in [{lo:.2f}, {hi_:.2f}): {int(m.sum()):,} values, "
                     f"{100 * a[m].sum() / a.sum():.1f} % of lit area, faces/value median "
                     f"{np.median(faces[lit][m]) if m.any() else 0:.0f}")
    nl = n[lit].astype(float)
    r = rel * np.sqrt(nl)                           # sigma_i / mu_i, per sample
    budget = float(n.sum())
    lines.append(f"\nbudget to reach {100 * target:g} % (equal cost per sample; today's "
                 f"{budget:,.0f} samples = 1.00):")
    for name, w in (("area-weighted mean", a), ("plain mean", np.ones_like(a))):
        today = np.sum(w * r / np.sqrt(nl)) / w.sum()
        opt = np.sum((w * r) ** (2 / 3)) ** 1.5 / w.sum()       # times 1 / sqrt(N)
        eq = np.sum(w * r) / w.sum()                             # equal n per value
        ar = np.sum(w * r / np.sqrt(a / a.sum())) / w.sum()     # n ~ area
        need = lambda c: (c / target) ** 2                       # noqa: E731
        lines.append(f"  {name}: today {need(today):.2f}x (now "
                     f"{100 * today:.2f} %), equal per value "
                     f"{need(eq / np.sqrt(1 / nl.size)) / budget:.2f}x, "
                     f"by area {need(ar) / budget:.2f}x, optimal {need(opt) / budget:.2f}x")
    return "\n".join(lines)


#: The pieces ``--face-error`` bakes (every other prim occludes and reflects only).
FACE_ERROR_PIECES = ("White/KnightL", "Black/KnightR")


def subset_stage(stage: Path, folder: str, pieces=FACE_ERROR_PIECES) -> str:
    """A stage over ``stage`` baking only ``pieces`` (``usdrad:bake = false`` on the set,
    true on them): its path."""
    out = Path(folder) / "chess_subset.usda"
    inner = "\n".join(
        f'        over "{side}"\n        {{\n            over "{name}"\n            {{\n'
        f'                bool usdrad:bake = true\n            }}\n        }}'
        for side, name in (p.split("/") for p in pieces))
    out.write_text(f"""#usda 1.0
(
    defaultPrim = "World"
    metersPerUnit = 1
    upAxis = "Y"
    subLayers = [@{stage.resolve()}@]
)

over "World"
{{
    over "Chess"
    {{
        bool usdrad:bake = false
{inner}
    }}
}}
""")
    return str(out)


def dump_faces(res, path: str) -> None:
    """Per level-0 element (a whole face): patch, luminance and its standard error."""
    import numpy as np

    from usdrad.color import LUMA

    el, fld, sc = res.elements, res.field, res.scene
    whole = np.flatnonzero(el.level == 0)
    patch = el.patch[whole]
    prim = sc.prim[patch]
    # a face's key is (prim path, its patch's rank in the prim): patch ids shift between
    # stages that bake different prims, a prim's own patches do not
    first = np.full(len(sc.prims), np.iinfo(np.int64).max)
    np.minimum.at(first, sc.prim, np.arange(sc.prim.size))
    key = np.array([f"{sc.prims[i].path}#{k}" for i, k in zip(prim, patch - first[prim])])
    np.savez(path, key=key, lum=fld.values[whole] @ LUMA, err=fld.stderr[whole] @ LUMA)


def face_error_report(ref_path: str, bake_path: str, gain: int) -> str:
    """Per-face RMS error (luminance) of the clustered default bake against a per-face
    reference of ``gain`` times the default samples, beside what the per-face default bake
    would give: its error is its own standard error, ``sqrt(gain)`` times the reference's
    (unbiased per face), so it needs no bake of its own. The reference's own variance is
    subtracted from the clustered bake's mean squared difference."""
    import numpy as np

    ref, got = np.load(ref_path), np.load(bake_path)
    common, ir, ig = np.intersect1d(ref["key"], got["key"], return_indices=True)
    r_lum, r_err = ref["lum"][ir], ref["err"][ir]
    g_lum = got["lum"][ig]
    ok = np.isfinite(r_err)
    d2 = (g_lum - r_lum)[ok] ** 2
    ms_cl = max(float(np.mean(d2) - np.mean(r_err[ok] ** 2)), 0.0)
    ms_pf = float(gain * np.mean(r_err[ok] ** 2))
    scale = float(np.mean(r_lum[ok]))
    lit = r_lum[ok] > 0
    rel = np.abs(g_lum - r_lum)[ok][lit] / r_lum[ok][lit]
    return (f"{common.size:,} faces ({int(ok.sum()):,} with a reference stderr); mean "
            f"reference luminance {scale:.4g}, reference's own RMS stderr "
            f"{np.sqrt(np.mean(r_err[ok] ** 2)):.3g}\n"
            f"per-face RMS error: clustered defaults {np.sqrt(ms_cl):.4g} "
            f"({100 * np.sqrt(ms_cl) / scale:.2f} % of the mean), per-face defaults "
            f"{np.sqrt(ms_pf):.4g} ({100 * np.sqrt(ms_pf) / scale:.2f} %); ratio "
            f"{np.sqrt(ms_cl / ms_pf) if ms_pf > 0 else float('nan'):.3f}\n"
            f"clustered: median |error| / reference over lit faces "
            f"{100 * np.median(rel):.2f} % (includes the reference's noise)")


def run_child(spec: dict) -> dict:
    load = os.getloadavg()[0]
    out = subprocess.run([sys.executable, os.path.abspath(__file__), "--child", json.dumps(spec)],
                         capture_output=True, text=True)
    if out.returncode:
        raise RuntimeError(out.stderr[-3000:])
    r = json.loads(out.stdout.strip().splitlines()[-1])
    r["load"] = (load, os.getloadavg()[0])
    return r


def row(label: str, r: dict) -> str:
    ph = ", ".join(f"{k} {v:.1f}" for k, v in r["phases"].items())
    return (f"| {label} | {r['faces']:,} | {r['elements']:,} | {r['clusters']:,} | "
            f"{r['rays'] / 1e6:.1f} M | {r['wall']:.1f} | {ph} | {r['peak_mib']:.0f} | "
            f"{r['bytes'] / 1e6:.1f} | {100 * r['mrs']:.2f} % | {100 * r['plain_rs']:.2f} % | "
            f"{r['unlit']:,} | {100 * r['median_rs']:.2f} % | "
            f"{r['load'][0]:.2f} -> {r['load'][1]:.2f} |")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--repeats", type=int, default=1)
    ap.add_argument("--threads", type=int, default=None)
    ap.add_argument("--samples", type=int, default=None)
    ap.add_argument("--keywords", default="{}",
                    help="further bake() keywords as JSON, e.g. '{\"clusters\": false}'")
    ap.add_argument("--stage", help="another stage (default: the chess set)")
    ap.add_argument("--noise-report", metavar="NPZ", nargs="?", const="",
                    help="dump every value's stderr (to NPZ, default a temporary file) and "
                    "print their distribution; with an existing NPZ and --repeats 0, only "
                    "the report")
    ap.add_argument("--face-error", type=int, metavar="GAIN", default=0,
                    help="per-face RMS error of the default (clustered) bake of two knights "
                    "against a per-face reference of GAIN x the samples (two bakes)")
    ap.add_argument("--faces", metavar="NPZ", help="dump every whole face's value to NPZ "
                    "(for --face-error --clustered-from)")
    ap.add_argument("--clustered-from", metavar="NPZ", help="with --face-error: take the "
                    "clustered values from a --faces dump of a full bake (one bake fewer)")
    ap.add_argument("--child", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.child:
        print(json.dumps(child(json.loads(args.child))))
        return 0
    if args.noise_report and args.repeats == 0:
        print(noise_report(args.noise_report))
        return 0
    stage = Path(args.stage) if args.stage else find_stage()
    if stage is None:
        print("chess_dome.usda not found (shared/ beside the repository or $USDRAD_SHARED)")
        return 1
    if args.face_error:
        return face_error(stage, args)
    what = f"samples {args.samples}" if args.samples else "defaults"
    print(f"# Open Chess Set under a dome ({stage}); {what} {args.keywords}, threads "
          f"{args.threads or os.cpu_count()}; load average {os.getloadavg()[0]:.2f} on "
          f"{os.cpu_count()} cores\n")
    print("| run | patches | elements | unknowns (clusters) | rays | wall s | phases s | "
          "peak MiB | .usdc MB | rel. stderr by area | plain mean | unlit | median (old rule) "
          "| load |\n|---|---:|---:|---:|---:|---:|---|---:|---:|---:|---:|---:|---:|---|")
    runs = []
    with tempfile.TemporaryDirectory() as tmp:
        for k in range(args.repeats):
            spec = dict(stage=str(stage), output=os.path.join(tmp, "chess.bake.usdc"),
                        threads=args.threads, samples=args.samples,
                        keywords=json.loads(args.keywords))
            if args.faces:
                spec["faces"] = args.faces
            if args.noise_report is not None:
                spec["dump"] = args.noise_report or os.path.join(tmp, f"values{k}.npz")
            r = run_child(spec)
            runs.append(r)
            print(row(f"{what} #{k + 1}", r))
            if "dump" in spec:
                print(f"\n{noise_report(spec['dump'])}\n")
            sys.stdout.flush()
    med = {k: statistics.median(r[k] for r in runs) for k in ("wall", "peak_mib", "bytes", "mrs")}
    print(f"\nmedians of {len(runs)}: wall {med['wall']:.1f} s (target 30), peak "
          f"{med['peak_mib']:.0f} MiB (target 1024), written {med['bytes'] / 1e6:.1f} MB "
          f"(target 30), mean rel. stderr {100 * med['mrs']:.2f} % (target 3)")
    print(f"load average at end {os.getloadavg()[0]:.2f}")
    return 0


def face_error(stage: Path, args) -> int:
    from usdrad.settings import BakeSettings

    base = args.samples or BakeSettings().samples
    print(f"# per-face error on {', '.join(FACE_ERROR_PIECES)} of {stage}: clustered "
          f"defaults against a per-face reference of {args.face_error} x {base} samples; "
          f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores\n")
    with tempfile.TemporaryDirectory() as tmp:
        sub = subset_stage(stage, tmp)
        runs = {}
        todo = [("reference", {"clusters": "off"}, base * args.face_error)]
        if args.clustered_from:
            runs["clustered"] = args.clustered_from
        else:
            todo.append(("clustered", {}, args.samples))
        for name, kw, n in todo:
            spec = dict(stage=sub, output=os.path.join(tmp, f"{name}.usdc"),
                        threads=args.threads, samples=n, keywords=kw,
                        faces=os.path.join(tmp, f"{name}.npz"))
            r = run_child(spec)
            runs[name] = spec["faces"]
            print(f"{name}: {r['elements']:,} elements, {r['rays'] / 1e6:.1f} M rays, "
                  f"{r['wall']:.1f} s ({', '.join(f'{k} {v:.1f}' for k, v in r['phases'].items())}), "
                  f"load {r['load'][0]:.2f} -> {r['load'][1]:.2f}")
            sys.stdout.flush()
        print(face_error_report(runs["reference"], runs["clustered"], args.face_error))
    return 0


if __name__ == "__main__":
    sys.exit(main())
