"""Prototype (issue 26, lever 2): the coarse solution as a control variate, unbiased.

    python benchmarks/control_variate.py [--level 4] [--coarse-level 2] [--coarse-samples 64]
        [--gather 256 1024] [--correct 32 64] [--pathtrace 256 1024] [--repeats 3]
        [--ref-cache /work/notes/peer_ref.npz]

``--method gather`` estimates ``B(x) = E + rho [D + int (B_c - E)(y) cos / pi]`` with ``B_c``
a coarse path-traced solution looked up where the gather ray lands: cheap per sample, but
``P_c B`` and the coarse noise are frozen in as bias. Here the fine estimate is

    B_cv = G + C,   G = gather over B_c (N_g samples),   C = mean of (B_pt - B_g) (N_c samples)

where each correction sample path-traces B at a point and subtracts the gather estimate at
the same point with the same random stream (the gather's light and bounce dimensions are the
path tracer's first vertex's). Given the coarse solution, ``E[G] = E[B_g]`` and ``E[C] =
B - E[B_g]``: ``B_cv`` is unbiased whatever ``B_c`` is, and its variance is
``Var(B_g) / N_g + Var(B_pt - B_g) / N_c`` (the coarse noise adds none: the conditional mean
is B for every coarse solution). It wins where ``B_pt - B_g`` is small per sample
(the two share the first vertex) and a gather sample is much cheaper than a path.

Scored like :mod:`peer` (the Cornell box's 1024 wall cells, RMS relative error per channel
against the independent reference, cells darker than 1 % of the mean left out), timed as the
estimation passes alone (coarse + gather + correction; the path tracer's the same way, its
default allocation by ``--allocation``), time to 1 % = ``t (rms / 1 %)^2``, medians over
interleaved repeats. Also prints the per-sample variance ratio ``Var(B_pt - B_g) / Var(B_pt)``.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)

import peer  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--level", type=int, default=4)
    ap.add_argument("--coarse-level", type=int, default=2)
    ap.add_argument("--coarse-samples", type=int, default=64)
    ap.add_argument("--gather", type=int, nargs="+", default=[256, 1024])
    ap.add_argument("--correct", type=int, nargs="+", default=[32, 64])
    ap.add_argument("--pathtrace", type=int, nargs="+", default=[256, 1024])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--ref-cache", default="/work/notes/peer_ref.npz")
    args = ap.parse_args(argv)

    from usdrad import mesh
    from usdrad.methods.gather import GatherEstimator
    from usdrad.methods.pathtrace import sampled_field
    from usdrad.trace import Engine, radiosity_at
    from usdrad.usd.read import read_stage

    tmp = tempfile.mkdtemp()
    stage = peer.wrapper_stage(peer.STAGE, peer.CELLS, tmp)
    ref, _ = peer.reference(stage, args.level, 1 << 15, args.threads, args.ref_cache)
    scene = read_stage(stage)
    engine = Engine.build(scene, args.threads)
    baked = np.flatnonzero([p.bake for p in scene.prims])
    el = mesh.uniform(scene, args.level, np.flatnonzero(np.isin(scene.prim, baked)))
    cel = mesh.uniform(scene, args.coarse_level)
    cvt = mesh.vertices(scene, cel)
    print(f"# control variate over a coarse solution, {len(el)} cells; {peer.load()}\n")

    def coarse(seed):
        return sampled_field(engine, cel, cvt, "constant", args.coarse_samples, seed ^ 0xC0A25E)

    from usdrad.methods.gather import direct_and_bounce
    from usdrad.sampling import combine

    def naive_estimator(gest):
        """B_pt - B_g at the same point and stream (the compiled path tracer's first vertex
        does not reuse the gather's random dimensions: nearly uncorrelated)."""
        def diff(engine, x, normal, patch, stream, progress=None):
            return (radiosity_at(engine, x, normal, patch, stream)
                    - gest(engine, x, normal, patch, stream))
        return diff

    def correction_estimator(gest):
        """rho(x) (B_pt(y) - B_c(y)) at the gather ray's own hit y: the first vertex (light
        sample, bounce) is the gather's, only the tail differs. (Its light sample is traced
        and thrown away: a prototype's cost, one shadow ray per sample.)"""
        tracer = engine.tracer

        def corr(engine, x, normal, patch, stream, progress=None):
            out = np.zeros((x.shape[0], 3))
            rho = engine.surface.at_points(patch, None, x)[0]
            _, front, tri, y = direct_and_bounce(engine, x, normal, stream, patch)
            if front.size == 0:
                return out
            rows, st = gest.lookup(tri, y)
            ok = rows >= 0
            f, tri, rows, st = front[ok], tri[ok], rows[ok], st[ok]
            py = tracer.patch[tri]
            # the hit re-evaluated on its patch (a ray's hit point lies off the surface by
            # its rounding, and a path started under the surface sees nothing)
            pts = mesh.evaluate(scene, gest.cel.take(rows), st[:, None, :])
            by = radiosity_at(engine, pts.x[:, 0], pts.normal[:, 0], py,
                              combine(stream[f], np.uint64(0x7A11)))
            bc = gest.coarse.evaluate(scene, gest.cel, gest.cvt, rows, st)
            out[f] = rho[f] * (by - bc)
            return out
        return corr

    # per-sample variance of B_pt against that of B_pt - B_g (same points, same streams)
    bc = coarse(5)
    gest = GatherEstimator(engine, bc, cel, cvt)
    from usdrad.methods.pathtrace import sample_points
    from usdrad.trace import element_streams
    streams = element_streams(77, el.patch, el.code)
    _, x, nrm, _, paths = sample_points(scene, el, streams, 64)
    args_ = (x.reshape(-1, 3), nrm.reshape(-1, 3), np.repeat(el.patch, 64), paths.ravel())
    bpt = radiosity_at(engine, *args_)
    bg = gest(engine, *args_)
    bcv = bg + correction_estimator(gest)(engine, *args_)
    lum = np.array([0.2126, 0.7152, 0.0722])
    lit = (ref @ lum) > peer.DARK * (ref @ lum).mean()
    vp = (bpt @ lum).reshape(len(el), 64).var(1)[lit]
    vd = ((bpt - bg) @ lum).reshape(len(el), 64).var(1)[lit]
    vg = (bg @ lum).reshape(len(el), 64).var(1)[lit]
    vc = ((bcv - bg) @ lum).reshape(len(el), 64).var(1)[lit]
    mean_dev = ((bcv.reshape(len(el), 64, 3).mean(1) - bpt.reshape(len(el), 64, 3).mean(1))
                @ lum)[lit].mean() / (bpt @ lum).mean()
    print(f"Var(rho (B_pt(y) - B_c(y))) / Var(B_pt) = {np.median(vc / vp):.3f} "
          f"({vc.sum() / vp.sum():.3f}); mean of (B_g + correction) - B_pt over the sampled "
          f"cells: {100 * mean_dev:+.2f} % of the mean")
    print(f"per-sample variance over the lit cells (median of cell ratios; of the sums): "
          f"Var(B_pt - B_g), same stream / Var(B_pt) = {np.median(vd / vp):.3f} "
          f"({vd.sum() / vp.sum():.3f}), "
          f"Var(B_g) / Var(B_pt) = {np.median(vg / vp):.3f} ({vg.sum() / vp.sum():.3f})\n")
    # warm: every kernel compiled
    sampled_field(engine, el, None, "constant", 8, 1)
    sampled_field(engine, el, None, "constant", 8, 1, estimator=correction_estimator(gest))

    rows = []
    for rep in range(args.repeats):
        for n in args.pathtrace:
            t0 = time.perf_counter()
            f = sampled_field(engine, el, None, "constant", n, 1000 * rep + n)
            t = time.perf_counter() - t0
            rows.append(("pathtrace", n, t, peer.rms_error(f.values, ref)[0]))
        for ng in args.gather:
            for nc in args.correct:
                s = 1000 * rep + ng + 7 * nc
                t0 = time.perf_counter()
                bc = coarse(s)
                gest = GatherEstimator(engine, bc, cel, cvt)
                g = sampled_field(engine, el, None, "constant", ng, s, estimator=gest)
                tg = time.perf_counter() - t0
                c = sampled_field(engine, el, None, "constant", nc, s ^ 0x5EED,
                                  estimator=correction_estimator(gest))
                t = time.perf_counter() - t0
                rows.append((f"gather {ng} (biased)", ng, tg, peer.rms_error(g.values, ref)[0]))
                rows.append((f"cv {ng}+{nc}", ng, t, peer.rms_error(g.values + c.values, ref)[0]))
                # the unbiasedness check: mean relative deviation over cells against its s.e.
                v = g.values + c.values
                se = np.sqrt(g.stderr**2 + c.stderr**2)
                zb = np.sum(((v - ref) / ref)[lit]) / np.sqrt(np.sum((se / ref)[lit] ** 2))
                print(f"repeat {rep + 1}: cv {ng}+{nc}: {t:.2f} s, RMS {100 * rows[-1][3]:.2f} %, "
                      f"common bias z {zb:+.2f}; gather alone {100 * rows[-2][3]:.2f} %; "
                      f"{peer.load()}", file=sys.stderr, flush=True)
    print("| who | wall s (median) | RMS error | time to 1 % (s) |\n|---|---:|---:|---:|")
    for who in dict.fromkeys((r[0], r[1]) for r in rows):
        sel = [r for r in rows if (r[0], r[1]) == who]
        t = float(np.median([r[2] for r in sel]))
        e = float(np.sqrt(np.mean([r[3] ** 2 for r in sel])))
        t1 = float(np.median([r[2] * (r[3] / 0.01) ** 2 for r in sel]))
        label = who[0] if who[0] != "pathtrace" else f"pathtrace {who[1]}"
        print(f"| {label} | {t:.2f} | {100 * e:.2f} % | {t1:.1f} |")
    print(f"\n{peer.load()} at the end")
    engine.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
