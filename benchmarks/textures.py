"""Texture lookups: OpenImageIO's TextureSystem from Python against usdrad's compiled
lookups, and default bakes of the shared real assets (elements, rays, wall time, peak
memory, lookups per second).

    python benchmarks/textures.py [--assets DIR] [--out DIR] [--repeat 3]

Each asset bakes in its own process (``usdrad bake`` with the defaults, ``-o`` into
``--out``) so its peak resident memory is its own. The lookup rate is that of the compiled
bilinear lookup on the asset's own texture table (random st over every binding, one
million lookups, median of ``--repeat``), the routine transport calls per sample point and
per textured path vertex.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time

import numpy as np

ASSETS = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "tests", "assets",
                      "stages")
STAGES = ("teapot_dome", "vehicles_dome", "roughness_dome")


def texture_system_rate(n: int = 20000, repeat: int = 3) -> dict:
    """Lookups per second of TextureSystem.texture() called from Python, and of the compiled
    lookups on the same 512 x 512 image (medians of ``repeat``)."""
    import OpenImageIO as oiio

    from usdrad.texture import build_table, default_binding_row

    rng = np.random.default_rng(0)
    img = rng.random((512, 512, 3)).astype(np.float32)
    with tempfile.TemporaryDirectory() as d:
        path = os.path.join(d, "noise.exr")
        out = oiio.ImageOutput.create(path)
        out.open(path, oiio.ImageSpec(512, 512, 3, oiio.FLOAT))
        out.write_image(img)
        out.close()
        ts = oiio.TextureSystem()
        opt = oiio.TextureOpt()
        opt.interpmode = oiio.InterpMode.Bilinear
        opt.mipmode = oiio.MipMode.OneLevel
        st = rng.random((n, 2))
        ts.texture(path, opt, 0.5, 0.5, 0, 0, 0, 0, 3)
        ts_times = []
        for _ in range(repeat):
            t0 = time.perf_counter()
            for s, t in st:
                ts.texture(path, opt, float(s), float(t), 0, 0, 0, 0, 3)
            ts_times.append(time.perf_counter() - t0)
    bi, bf = default_binding_row()
    bi[0] = 0
    rgba = np.concatenate([img, np.ones((512, 512, 1), np.float32)], -1)
    table = build_table([rgba], ["noise"], bi[None], bf[None], np.zeros((0, 2), np.int64), ["x"])
    big = rng.random((1_000_000, 2))
    table.lookup(np.zeros(10, np.int64), big[:10])
    ours = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        table.lookup(np.zeros(big.shape[0], np.int64), big)
        ours.append(time.perf_counter() - t0)
    return {"textureSystemPerSecond": n / float(np.median(ts_times)),
            "compiledPerSecond": big.shape[0] / float(np.median(ours))}


def lookup_rate(stage: str, repeat: int = 3) -> float:
    """Compiled lookups per second over the stage's own texture table."""
    from usdrad.usd.read import read_stage

    scene = read_stage(stage)
    if scene.textures is None:
        return 0.0
    t = scene.textures
    rng = np.random.default_rng(1)
    n = 1_000_000
    b = rng.integers(0, t.n_bindings, n)
    st = rng.random((n, 2))
    t.lookup(b[:10], st[:10])
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        t.lookup(b, st)
        times.append(time.perf_counter() - t0)
    return n / float(np.median(times))


_CHILD = """
import json, resource, sys, time
import usdrad
t0 = time.perf_counter()
r = usdrad.bake(sys.argv[1], sys.argv[2], progress=False, validate=sys.argv[3] == "1")
print(json.dumps(dict(elements=r.n_elements, rays=r.rays, seconds=time.perf_counter() - t0,
                      peakMiB=resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
                      warnings=len(r.warnings))))
"""


def bake_asset(stage: str, out: str, validate: bool = True) -> dict:
    """A default bake in a fresh process: its figures, or the error line."""
    p = subprocess.run([sys.executable, "-c", _CHILD, stage, out, "1" if validate else "0"],
                       capture_output=True, text=True)
    if p.returncode != 0:
        return {"error": (p.stderr.strip().splitlines() or ["?"])[-1][:300]}
    return json.loads(p.stdout.strip().splitlines()[-1])


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--assets", default=ASSETS)
    ap.add_argument("--out", default=tempfile.mkdtemp(prefix="usdrad-textures-"))
    ap.add_argument("--repeat", type=int, default=3)
    a = ap.parse_args(argv)
    print(f"load average {os.getloadavg()}")
    print(json.dumps(texture_system_rate(repeat=a.repeat)))
    for name in STAGES:
        stage = os.path.join(a.assets, name + ".usda")
        out = os.path.join(a.out, name + ".radiosity.usda")
        fig = bake_asset(stage, out)
        if "error" in fig:
            fig = dict(refused=fig["error"], **bake_asset(stage, out, validate=False))
        fig["lookupsPerSecond"] = lookup_rate(stage, a.repeat)
        print(name, json.dumps(fig), f"load average {os.getloadavg()}")


if __name__ == "__main__":
    main()
