"""The real Open Chess Set under a dome, baked in a fresh process: wall, phases, peak, layer.

    python benchmarks/chess.py [--samples N] [--repeats 1] [--threads 2] [-- extra bake keywords]

Bakes ``../shared/assets/stages/chess_dome.usda`` (the asset referenced from
``shared/assets/OpenChessSet``; found in any parent folder of the repository, or
``$USDRAD_SHARED``) with the defaults (``--samples`` overrides the count, e.g. 4 to see the
set-up phases) and ``validate=False`` until its MaterialX materials are read. Each bake is a
fresh subprocess (``--child``) reporting elements, rays, wall seconds, each phase's seconds
(``BakeResult.phases``), its peak resident set (``VmHWM``), the size of the ``.usdc`` layer
written and the mean relative standard error. The load average is printed with every figure.
This is a measurement, not a test: on a 2-core machine one bake takes minutes.

Memory (issue 22, defaults, ``/usr/bin/time -v``, loads 3.4-4.8): peak 4.90 GB at
``71e9597``, 4.29 GB after the read's measures (texture images let go as copied, RGB texels,
joins that drop their parts, ``malloc_trim``, int32 keys); ``read_stage`` alone 4.80 -> 2.91
GB. Phase by phase: docs/performance.md, "Memory of the read".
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
    return dict(wall=wall, elements=res.n_elements, rays=res.rays, phases=res.phases,
                peak_mib=peak_kib() / 1024, bytes=size, mrs=res.mean_relative_stderr,
                median_rs=float(np.median(rel)) if rel.size else float("nan"),
                clusters=int(res.provenance.get("faceClusters", res.n_elements)),
                faces=int(res.scene.n_patches))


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
            f"{r['bytes'] / 1e6:.1f} | {100 * r['mrs']:.2f} % | {100 * r['median_rs']:.2f} % | "
            f"{r['load'][0]:.2f} -> {r['load'][1]:.2f} |")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--repeats", type=int, default=1)
    ap.add_argument("--threads", type=int, default=None)
    ap.add_argument("--samples", type=int, default=None)
    ap.add_argument("--keywords", default="{}",
                    help="further bake() keywords as JSON, e.g. '{\"clusters\": false}'")
    ap.add_argument("--stage", help="another stage (default: the chess set)")
    ap.add_argument("--child", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.child:
        print(json.dumps(child(json.loads(args.child))))
        return 0
    stage = Path(args.stage) if args.stage else find_stage()
    if stage is None:
        print("chess_dome.usda not found (shared/ beside the repository or $USDRAD_SHARED)")
        return 1
    what = f"samples {args.samples}" if args.samples else "defaults"
    print(f"# Open Chess Set under a dome ({stage}); {what} {args.keywords}, threads "
          f"{args.threads or os.cpu_count()}; load average {os.getloadavg()[0]:.2f} on "
          f"{os.cpu_count()} cores\n")
    print("| run | patches | elements | unknowns (clusters) | rays | wall s | phases s | "
          "peak MiB | .usdc MB | mean rel. stderr | median | load |\n"
          "|---|---:|---:|---:|---:|---:|---|---:|---:|---:|---:|---|")
    runs = []
    with tempfile.TemporaryDirectory() as tmp:
        for k in range(args.repeats):
            spec = dict(stage=str(stage), output=os.path.join(tmp, "chess.bake.usdc"),
                        threads=args.threads, samples=args.samples,
                        keywords=json.loads(args.keywords))
            r = run_child(spec)
            runs.append(r)
            print(row(f"{what} #{k + 1}", r))
            sys.stdout.flush()
    med = {k: statistics.median(r[k] for r in runs) for k in ("wall", "peak_mib", "bytes", "mrs")}
    print(f"\nmedians of {len(runs)}: wall {med['wall']:.1f} s (target 30), peak "
          f"{med['peak_mib']:.0f} MiB (target 1024), written {med['bytes'] / 1e6:.1f} MB "
          f"(target 30), mean rel. stderr {100 * med['mrs']:.2f} % (target 3)")
    print(f"load average at end {os.getloadavg()[0]:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
