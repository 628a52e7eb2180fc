"""Uniform levels against adaptive refinement: elements, wall time and error.

    python benchmarks/adaptive.py [--stages cornell_box shadow_edge] [--samples 64]

For each stage a reference is baked once on a fine uniform mesh with many samples; every
other bake is compared with it as the area-weighted RMS of (bake - reference) luminance over
the reference's elements, relative to the reference mean (each reference element looks up
the bake's element that contains it: an ancestor in the same quadtree), and the same with
the expected Monte Carlo noise of both bakes subtracted (the systematic, mesh-limited part). Writes a Markdown
table to stdout and ``benchmarks/out/adaptive_<stage>.png`` (element levels on the mesh).
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

import usdrad
from usdrad import mesh
from usdrad.color import LUMA

HERE = os.path.dirname(os.path.abspath(__file__))
STAGES = os.path.join(os.path.dirname(HERE), "stages")


def field_at(bake, ref) -> tuple[np.ndarray, np.ndarray]:
    """Luminance and its standard error of ``bake``'s constant field on each of ``ref``'s
    elements (the bake element containing it): two (E_ref,) arrays."""
    el = bake.elements
    table = {(int(p), int(c)): i for i, (p, c) in enumerate(zip(el.patch, el.code))}
    lum = bake.field.values @ LUMA
    err = bake.field.stderr @ LUMA
    idx = np.full(len(ref.elements), -1)
    for j, (p, c, lv) in enumerate(zip(ref.elements.patch, ref.elements.code,
                                       ref.elements.level)):
        code = int(c)
        for _ in range(int(lv) + 1):
            i = table.get((int(p), code))
            if i is not None:
                idx[j] = i
                break
            code //= 4
    return lum[idx], err[idx]


def errors(bake, ref, ref_area) -> tuple[float, float]:
    """Relative RMS error against the reference, and the same with the expected noise of
    both bakes subtracted (``E[(b - r)^2] = bias^2 + se_b^2 + se_r^2``): the systematic part."""
    r = ref.field.values @ LUMA
    se_r = ref.field.stderr @ LUMA
    b, se_b = field_at(bake, ref)
    w = ref_area / ref_area.sum()
    mean = np.sum(w * r)
    ms = np.sum(w * (b - r) ** 2)
    bias2 = ms - np.sum(w * (se_b**2 + se_r**2))
    return float(np.sqrt(ms) / mean), float(np.sqrt(max(bias2, 0.0)) / mean)


def timed(stage, **kw):
    t = time.perf_counter()
    r = usdrad.bake(stage, write=False, progress=False, **kw)
    return r, time.perf_counter() - t


def plot_levels(bake, path, title):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.collections import PolyCollection

    s, el = bake.scene, bake.elements
    prim = np.bincount(s.prim[el.patch]).argmax()  # the most refined prim
    rows = np.flatnonzero(s.prim[el.patch] == prim)
    sub = el.take(rows)
    x = mesh.evaluate(s, sub, mesh.corner_reference(s, sub)[0][None].repeat(len(sub), 0)).x
    axes = np.argsort(np.ptp(x.reshape(-1, 3), axis=0))[1:]  # the two widest axes
    fig, ax = plt.subplots(1, 2, figsize=(11, 5))
    for a, val, name in ((ax[0], bake.field.values[rows] @ LUMA, "radiosity (luminance)"),
                         (ax[1], sub.level.astype(float), "quadtree level")):
        pc = PolyCollection(x[:, :, axes], array=val, cmap="inferno" if a is ax[0] else "viridis",
                            edgecolors="white", linewidths=0.2)
        a.add_collection(pc)
        a.autoscale()
        a.set_aspect("equal")
        a.set_title(name)
        fig.colorbar(pc, ax=a, shrink=0.8)
    fig.suptitle(f"{title}: {s.prims[prim].path}, {len(sub)} elements")
    fig.savefig(path, dpi=90)
    plt.close(fig)


def run(stage_name, samples, ref_level, ref_samples, levels, tolerances, max_level):
    stage = os.path.join(STAGES, f"{stage_name}.usda")
    ref, t_ref = timed(stage, level=ref_level, samples=ref_samples, seed=101)
    ref_area = mesh.areas(ref.scene, ref.elements)
    rows = []
    for lv in levels:
        r, t = timed(stage, level=lv, samples=samples, seed=1)
        rows.append(("uniform", f"L{lv}", len(r.elements), t, *errors(r, ref, ref_area)))
    bakes = []
    for tol in tolerances:
        r, t = timed(stage, adaptive=True, tolerance=tol, samples=samples, max_level=max_level,
                     seed=1)
        rows.append(("adaptive", f"tol {tol:g}", len(r.elements), t, *errors(r, ref, ref_area)))
        bakes.append((r, rows[-1]))
    finest_err = [r for r in rows if r[0] == "uniform"][-1][4]
    good = [b for b in bakes if b[1][4] <= finest_err]
    shown = min(good, key=lambda b: b[1][2]) if good else min(bakes, key=lambda b: b[1][4])
    os.makedirs(os.path.join(HERE, "out"), exist_ok=True)
    png = os.path.join(HERE, "out", f"adaptive_{stage_name}.png")
    plot_levels(shown[0], png, f"{stage_name}, adaptive {shown[1][1]}")
    print(f"\n### {stage_name}: reference uniform L{ref_level}, {ref_samples} samples "
          f"({len(ref.elements)} elements, {t_ref:.1f} s); sweep at {samples} samples/element\n")
    print("| mesh | setting | elements | wall s | rel. RMS error | less expected noise |")
    print("|---|---|---:|---:|---:|---:|")
    for kind, setting, n, t, e, sys_e in rows:
        print(f"| {kind} | {setting} | {n} | {t:.2f} | {100 * e:.2f} % | {100 * sys_e:.2f} % |")
    finest = [r for r in rows if r[0] == "uniform"][-1]
    ok = [r for r in rows if r[0] == "adaptive" and r[4] <= finest[4]]
    if ok:
        cheapest = min(ok, key=lambda r: r[2])
        print(f"\nadaptive {cheapest[1]} reaches the finest uniform level's error "
              f"({100 * finest[4]:.2f} %) with {cheapest[2]} elements = "
              f"{cheapest[2] / finest[2]:.3f} of {finest[2]}")
    else:
        print("\nno adaptive setting reached the finest uniform level's error")
    print(f"element levels: {png}")


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--stages", nargs="+", default=["shadow_edge", "cornell_box"])
    ap.add_argument("--samples", type=int, default=64)
    args = ap.parse_args()
    cfg = {"shadow_edge": dict(ref_level=7, ref_samples=256, levels=[2, 3, 4, 5, 6],
                               tolerances=[0.2, 0.1, 0.05, 0.02], max_level=7),
           "cornell_box": dict(ref_level=6, ref_samples=256, levels=[2, 3, 4, 5, 6],
                               tolerances=[0.2, 0.1, 0.05, 0.02], max_level=6)}
    for name in args.stages:
        run(name, args.samples, **cfg[name])


if __name__ == "__main__":
    main()
