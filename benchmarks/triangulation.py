"""How far a renderer's per-triangle interpolation of a bilinear bake is from the bilinear field.

    python benchmarks/triangulation.py [--stage cornell_box] [--levels 2 3 4] [--samples 256]

Renderers (Blender's Cycles and EEVEE, Hydra Storm) split each quad face into two triangles
along the diagonal from its first to its third vertex and interpolate ``vertex`` primvars
linearly in each. For corner values f0..f3 the difference to the bilinear field is
``d * t * (1 - s)`` in the triangle (0, 1, 2) and ``d * s * (1 - t)`` in (0, 2, 3), with the
twist ``d = f0 - f1 + f2 - f3``: at most ``|d| / 4``, at the face centre. For every written
quad face of a bilinear and a bilinear-nodal bake this measures the relative luminance
difference at an 8 x 8 grid of points (s, t) of the face, weighted by face area (points
darker than 1 % of the median face left out), and the ``|d| / 4`` bound relative to each
face's mean. Prints a Markdown table.
"""

from __future__ import annotations

import argparse
import os

import numpy as np

import usdrad
from usdrad.color import LUMA
from usdrad.writer.layer import prim_outputs

HERE = os.path.dirname(os.path.abspath(__file__))
STAGES = os.path.join(os.path.dirname(HERE), "stages")


def face_differences(points, counts, indices, values, grid: int = 8):
    """Relative differences (triangles vs bilinear) of the quad faces of one mesh.

    Parameters
    ----------
    points : (n, 3) float; counts : (F,) int; indices : (sum counts,) int
    values : (n, 3) float
        Per-vertex radiosity.

    Returns
    -------
    rel : (Q, grid*grid) float
        |triangulated - bilinear| / |bilinear| (luminance) at the grid points of each quad.
    bil : (Q, grid*grid) float
        The bilinear luminance there.
    bound : (Q,) float
        |d| / 4 relative to the face's mean luminance.
    area : (Q,) float
    lum : (Q,) float
        Mean corner luminance.
    """
    counts = np.asarray(counts)
    start = np.concatenate([[0], np.cumsum(counts)[:-1]])
    quads = np.flatnonzero(counts == 4)
    corner = indices[start[quads][:, None] + np.arange(4)]           # (Q, 4)
    f = values[corner] @ LUMA                                          # (Q, 4)
    p = points[corner]
    area = 0.5 * (np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1) +
                  np.linalg.norm(np.cross(p[:, 2] - p[:, 0], p[:, 3] - p[:, 0]), axis=1))
    g = (np.arange(grid) + 0.5) / grid
    s, t = (a.ravel() for a in np.meshgrid(g, g, indexing="ij"))
    bil = (np.outer(f[:, 0], (1 - s) * (1 - t)) + np.outer(f[:, 1], s * (1 - t)) +
           np.outer(f[:, 2], s * t) + np.outer(f[:, 3], (1 - s) * t))
    d = (f[:, 0] - f[:, 1] + f[:, 2] - f[:, 3])[:, None]
    tri = bil + np.where(t <= s, d * t * (1 - s), d * s * (1 - t))
    lum = f.mean(1)
    rel = np.abs(tri - bil) / np.maximum(np.abs(bil), 1e-300)
    return rel, bil, np.abs(d[:, 0]) / 4 / np.maximum(np.abs(lum), 1e-300), area, lum


def _weighted_quantiles(x, w, qs):
    order = np.argsort(x)
    cw = np.cumsum(w[order]) / w.sum()
    return [float(x[order][np.searchsorted(cw, q)]) for q in qs]


def measure(stage: str, basis: str, level: int, samples: int) -> dict:
    res = usdrad.bake(stage, basis=basis, level=level, samples=samples, seed=0, write=False,
                      progress=False)
    rels, bils, weights, bounds, lums = [], [], [], [], []
    for part in res.parts:
        for out in prim_outputs(res.scene, part.elements, part.vertices, part.field.values,
                                part.field.stderr, part.field.interpolation):
            rel, bil, bound, area, lum = face_differences(out.points, out.counts, out.indices,
                                                          out.radiosity)
            rels.append(rel)
            bils.append(bil)
            weights.append(np.repeat(area[:, None] / rel.shape[1], rel.shape[1], 1))
            bounds.append(bound)
            lums.append(lum)
    rel, bil, w = np.concatenate(rels), np.concatenate(bils), np.concatenate(weights)
    bound, lum = np.concatenate(bounds), np.concatenate(lums)
    floor = 0.01 * np.median(np.abs(lum))
    bright = np.abs(lum) > floor
    ok = np.abs(bil) > floor          # points, not faces: a zero crossing has no relative error
    med, p90, p99 = _weighted_quantiles(rel[ok], w[ok], (0.5, 0.9, 0.99))
    return dict(basis=basis, level=level, faces=int(bright.sum()), median=med, p90=p90,
                p99=p99, worst=float(rel[ok].max()),
                bound_median=float(np.median(bound[bright])), bound_max=float(bound[bright].max()))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--stage", default="cornell_box")
    ap.add_argument("--levels", type=int, nargs="+", default=[2, 3, 4])
    ap.add_argument("--samples", type=int, default=256)
    ap.add_argument("--bases", nargs="+", default=["bilinear", "bilinear-nodal"])
    args = ap.parse_args()
    stage = os.path.join(STAGES, args.stage + ".usda")
    print(f"load average {os.getloadavg()[0]:.2f}; {args.stage}, {args.samples} samples, seed 0")
    print()
    print("| basis | level | faces | median | 90th pct | 99th pct | worst | |d|/4 median | |d|/4 max |")
    print("|---|---|---|---|---|---|---|---|---|")
    for basis in args.bases:
        for level in args.levels:
            m = measure(stage, basis, level, args.samples)
            print(f"| {basis} | {level} | {m['faces']} | {100 * m['median']:.2f} % | "
                  f"{100 * m['p90']:.2f} % | {100 * m['p99']:.1f} % | {100 * m['worst']:.0f} % | "
                  f"{100 * m['bound_median']:.2f} % | {100 * m['bound_max']:.0f} % |", flush=True)


if __name__ == "__main__":
    main()
