"""The shared real assets baked with the defaults: elements, rays, wall seconds, peak memory.

    python benchmarks/assets.py [--assets tests/assets] [--repeats 3] [--samples 256]
        [--parts]

Every bake is a fresh subprocess (``--child``) running ``usdrad.bake`` exactly as
``usdrad bake WRAPPER`` does (validation on, layer written), reporting its wall time, rays,
elements and its own peak resident set (``VmHWM``). ``--parts`` adds, from one extra run,
the time of reading (subdivision patch trees included), building the BVH (curved patches'
tessellation included), estimating and writing. Medians of ``--repeats`` runs.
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

HERE = os.path.dirname(os.path.abspath(__file__))
DEFAULT_ASSETS = os.path.join(os.path.dirname(HERE), "tests", "assets")
NAMES = ("teapot", "vehicles", "roughness")


def _peak_kib() -> int:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmHWM:"):
                return int(line.split()[1])
    return 0


def child(stage: str, samples: int, parts: bool) -> None:
    import usdrad
    from usdrad.trace import engine as engine_mod
    from usdrad.usd import read as read_mod

    bake_mod = sys.modules["usdrad.bake"]     # (usdrad.bake is also the function's name)

    clock: dict = {}

    def timed(name, fn):
        def wrapper(*a, **kw):
            t = time.perf_counter()
            try:
                return fn(*a, **kw)
            finally:
                clock[name] = clock.get(name, 0.0) + time.perf_counter() - t
        return wrapper

    if parts:
        bake_mod.usd_read.read_stage = timed("read", read_mod.read_stage)
        bake_mod.Engine.build = classmethod(timed("bvh", engine_mod.Engine.build.__func__))
        bake_mod.usd_write.write_bake = timed("write", bake_mod.usd_write.write_bake)
    with tempfile.TemporaryDirectory() as d:
        t0 = time.perf_counter()
        res = usdrad.bake(stage, os.path.join(d, "out.usda"), samples=samples, progress=False)
        wall = time.perf_counter() - t0
    print(json.dumps(dict(wall=wall, rays=res.rays, elements=res.n_elements,
                          back=sum(len(p.elements) for p in res.back_parts),
                          triangles=int(res.provenance.get("triangles", 0)),
                          peak_mib=_peak_kib() / 1024, parts=clock)))


def run(stage: str, samples: int, parts: bool = False) -> dict:
    out = subprocess.run([sys.executable, __file__, "--child", stage, "--samples", str(samples)]
                         + (["--parts"] if parts else []), capture_output=True, text=True,
                         check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--assets", default=DEFAULT_ASSETS)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--samples", type=int, default=256)
    ap.add_argument("--parts", action="store_true")
    ap.add_argument("--child")
    a = ap.parse_args()
    if a.child:
        child(a.child, a.samples, a.parts)
        return
    print(f"load average {os.getloadavg()[0]:.2f} {os.getloadavg()[1]:.2f} "
          f"{os.getloadavg()[2]:.2f}; {os.cpu_count()} cores; --samples {a.samples}, "
          f"medians of {a.repeats}\n")
    print("| asset | elements (+ back sides) | rays | wall s | peak MiB |")
    print("|---|---:|---:|---:|---:|")
    for name in NAMES:
        stage = os.path.join(a.assets, "stages", f"{name}_dome.usda")
        runs = [run(stage, a.samples) for _ in range(a.repeats)]
        r = runs[0]
        back = f" (+ {r['back']:,})" if r["back"] else ""
        print(f"| {name} | {r['elements']:,}{back} | {r['rays']:,} | "
              f"{statistics.median(x['wall'] for x in runs):.1f} | "
              f"{statistics.median(x['peak_mib'] for x in runs):.0f} |", flush=True)
    if a.parts:
        print("\n| asset | read s | BVH s | write s | rest s |")
        print("|---|---:|---:|---:|---:|")
        for name in NAMES:
            stage = os.path.join(a.assets, "stages", f"{name}_dome.usda")
            r = run(stage, a.samples, parts=True)
            p = r["parts"]
            rest = r["wall"] - sum(p.values())
            print(f"| {name} | {p.get('read', 0):.1f} | {p.get('bvh', 0):.1f} | "
                  f"{p.get('write', 0):.1f} | {rest:.1f} |", flush=True)


if __name__ == "__main__":
    main()
