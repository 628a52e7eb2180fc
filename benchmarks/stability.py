"""Where each method and basis fails: the stability suite, as Markdown tables.

    python benchmarks/stability.py [--quick] [--json benchmarks/out/stability.json]

Sections (each on its own bundled stage, see ``stages/make_stages.py``):

1. shadow boundary (``shadow_edge``): every method x basis at level 3, 256 samples, against a
   path-traced reference at 480 points on four profiles across the shadow edge: overshoot,
   undershoot and RMS (relative to the reference maximum), negative output values on the
   floor, without and with ``--clamp``;
2. T-junctions (``shadow_edge`` floor, one quadrant refined once): largest jump of the
   bilinear field across any element edge with hanging-node constraints and without;
3. concave corner (``concave_corner``): relative standard error of elements touching the
   shared edge against interior ones, and the form factor between two elements sharing the
   edge by cosine rays against area-to-area point pairs;
4. light leak (``light_leak``): the field under the block (must be black) and the partly
   covered floor elements against a fine reference;
5. tiny surfaces (``tiny_surface``): relative standard error of a 1 cm^2 tile and of the
   1 m^2 floor under each ``--allocation`` at one budget;
6. high albedo (``furnace_095``): furnace at rho = 0.95 against B = 20, and the refusal of
   rho >= 1 before any ray;
7. gather against pathtrace at equal time, and gather's bias (``cornell_box``);
8. Galerkin against the true face average as the mesh refines (``howell_box``).

``--quick`` lowers sample counts (a smoke run; its numbers are noisier).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))),
                                "tests"))
from support import stability  # noqa: E402  (the measurements the tests use too)
from support.analytic import box_form_factors, box_solution, perpendicular_rectangles  # noqa: E402

import usdrad  # noqa: E402
from usdrad import bases, mesh  # noqa: E402
from usdrad.color import LUMA  # noqa: E402
from usdrad.methods import galerkin  # noqa: E402
from usdrad.methods.pathtrace import sampled_field  # noqa: E402
from usdrad.trace import Engine, radiosity_at  # noqa: E402
from usdrad.usd import read as usdread  # noqa: E402

HERE = os.path.dirname(os.path.abspath(__file__))
STAGES = os.path.join(os.path.dirname(HERE), "stages")
METHODS = ("pathtrace", "gather", "galerkin")
BASES = ("constant", "bilinear", "bilinear-nodal", "legendre:1", "legendre:2", "legendre:3",
         "haar")


def stage(name):
    return os.path.join(STAGES, name + ".usda")


def timed_bake(name, **kw):
    t = time.perf_counter()
    r = usdrad.bake(stage(name), write=False, progress=False, **kw)
    return r, time.perf_counter() - t


def table(headers, rows):
    out = ["| " + " | ".join(headers) + " |", "|" + "|".join("---" for _ in headers) + "|"]
    out += ["| " + " | ".join(str(c) for c in r) + " |" for r in rows]
    return "\n".join(out)


def pct(x, digits=1):
    return "inf" if not np.isfinite(x) else f"{100 * x:.{digits}f} %"


# ---------------------------------------------------------------- 1. shadow boundary

def shadow_boundary(q):
    scene = usdread.read_stage(stage("shadow_edge"))
    floor = stability.patches_of(scene, "floor")[0]
    # floor (u,v): x = 2u - 1, z = 1 - 2v; the shadow edge lies near x = +0.4 for |z| < 0.4
    xs = np.linspace(0.2, 0.7, 120)
    zs = np.array([-0.25, -0.1, 0.05, 0.2])
    xx, zz = np.meshgrid(xs, zs)
    uv = np.stack([(xx.ravel() + 1) / 2, (1 - zz.ravel()) / 2], 1)
    patch = np.full(uv.shape[0], floor)
    x, n = stability.surface_points(scene, patch, uv)
    eng = Engine.build(scene, os.cpu_count() or 1)
    ref, ref_err = stability.reference_at(eng, patch, x, n, q["ref_samples"])
    eng.close()
    rows, raw = [], []
    for m in METHODS:
        for b in BASES:
            r, sec = timed_bake("shadow_edge", method=m, basis=b, level=3, samples=q["samples"])
            vr = stability.value_rows(r.field, r.elements, r.vertices, [floor])
            res = {"method": m, "basis": b, "seconds": sec}
            for tag, fld in (("", r.field), ("clamp_", r.field.clamped())):
                f = stability.evaluate_at(fld, scene, r.elements, r.vertices, patch, uv)
                g = stability.gibbs(f, ref)
                neg, tot = stability.negative_count(fld, vr)
                res.update({tag + k: v for k, v in g.items()})
                res[tag + "negative"] = neg
                res["values"] = tot
            raw.append(res)
            rows.append([m, b, pct(res["overshoot"]), pct(res["undershoot"]), pct(res["rms"]),
                         f"{res['negative']}/{res['values']}", pct(res["clamp_overshoot"]),
                         pct(res["clamp_undershoot"]), pct(res["clamp_rms"]),
                         res["clamp_negative"], f"{sec:.2f}"])
    noise = float(np.median(ref_err @ LUMA) / max(float(ref.max()), 1e-300))
    text = table(["method", "basis", "overshoot", "undershoot", "RMS", "neg/values",
                  "clamp over", "clamp under", "clamp RMS", "clamp neg", "s"], rows)
    return (f"Reference: {len(uv)} points x {q['ref_samples']} paths (median relative stderr "
            f"{pct(noise, 2)}); bakes at level 3, {q['samples']} samples.\n\n" + text), raw


# ---------------------------------------------------------------- 2. T-junctions

def t_junctions(q):
    scene = usdread.read_stage(stage("shadow_edge"))
    floor = stability.patches_of(scene, "floor")[0]
    el, vt = stability.corner_refined(scene, floor)
    free = stability.without_constraints(vt)
    eng = Engine.build(scene, os.cpu_count() or 1)
    rows, raw = [], []
    try:
        for name, table_vt in (("constrained", vt), ("unconstrained", free)):
            f = sampled_field(eng, el, table_vt, bases.BILINEAR, q["samples"], 0)
            jump = stability.edge_jumps(f, scene, el, table_vt)
            crack = stability.hanging_cracks(f, vt)
            raw.append({"field": name, "jump": jump, "hanging_gap": crack})
            rows.append([f"bilinear, {name}", f"{jump:.2e}", f"{crack:.2e}"])
        for b in ("constant", "legendre:1"):
            f = sampled_field(eng, el, vt, bases.parse(b), q["samples"], 0)
            jump = stability.edge_jumps(f, scene, el, vt)
            raw.append({"field": b, "jump": jump})
            rows.append([f"{b} (discontinuous by design)", f"{jump:.2e}", "-"])
    finally:
        eng.close()
    text = table(["field", "max jump across edges", "max gap at hanging nodes"], rows)
    return (f"{vt.hanging.size} hanging vertices; jumps relative to the field maximum.\n\n"
            + text), raw


# ---------------------------------------------------------------- 3. concave corner

def concave_corner(q):
    scene = usdread.read_stage(stage("concave_corner"))
    rows, raw = [], []
    for m in METHODS:
        r, sec = timed_bake("concave_corner", method=m, basis="constant", level=3,
                            samples=q["samples"])
        el = r.elements
        keep = np.isin(el.patch, np.concatenate([stability.patches_of(scene, "floor"),
                                                 stability.patches_of(scene, "wall")]))
        cen = mesh.centroids(scene, el).x[:, 0]
        edge = keep & (np.hypot(cen[:, 1], cen[:, 2]) < 0.2)
        inner = keep & ~edge
        rel = (r.field.stderr @ LUMA) / np.maximum(r.field.values @ LUMA, 1e-300)
        a, b = float(np.mean(rel[edge])), float(np.mean(rel[inner]))
        raw.append({"method": m, "edge": a, "interior": b})
        rows.append([m, pct(a, 2), pct(b, 2), f"{a / b:.2f}"])
    text = table(["method (constant)", "rel. stderr, edge elements", "interior", "ratio"], rows)
    # the form factor between two elements that share the edge, two ways
    eng = Engine.build(scene, os.cpu_count() or 1)
    el, fl, wl = stability.shared_edge_pair(scene)
    exact = perpendicular_rectangles(0.25, 0.25, 0.25)
    frows = []
    for n in q["pair_counts"]:
        ff, fe = galerkin.form_factors(eng, el.take(np.array([fl, wl])), n)
        cos_est, cos_err = ff[0, 1], fe[0, 1]
        pp = stability.point_pair_form_factor(eng, el, fl, wl, n)
        pp_err = pp.std(ddof=1) / np.sqrt(n)
        share = float(pp.max() / max(pp.sum(), 1e-300))
        raw.append({"n": n, "cosine": cos_est, "cosine_err": cos_err, "pairs": float(pp.mean()),
                    "pairs_err": float(pp_err), "max_share": share})
        frows.append([n, f"{cos_est:.4f} ± {cos_err:.4f}", f"{pp.mean():.4f} ± {pp_err:.4f}",
                      pct(share, 2)])
    eng.close()
    text2 = table(["samples", "cosine rays F", "point pairs F", "largest pair's share"], frows)
    return (text + f"\n\nForm factor between two 0.25 m elements sharing the edge (exact "
            f"{exact:.6f}):\n\n" + text2), raw


# ---------------------------------------------------------------- 4. light leak

def light_leak(q):
    scene = usdread.read_stage(stage("light_leak"))
    floor = stability.patches_of(scene, "floor")[0]
    # floor (u,v): x = 2u - 1, z = 1 - 2v; the block covers |x|, |z| < 0.3
    gx, gz, under_uv = stability.floor_grid(0.29, 24)
    under_p = np.full(under_uv.shape[0], floor)
    # at level 3 (0.25 m elements) |x|, |z| < 0.25 is in fully covered elements
    full = np.maximum(np.abs(gx), np.abs(gz)) < 0.25
    eng = Engine.build(scene, os.cpu_count() or 1)
    bf_under = stability.back_face_fraction(eng, under_p, under_uv)
    out_uv = np.stack([np.linspace(0.05, 0.95, 40), np.full(40, 0.1)], 1)
    bf_out = stability.back_face_fraction(eng, np.full(40, floor), out_uv)
    eng.close()
    ref, _ = timed_bake("light_leak", level=6, samples=q["ref_leak_samples"])
    lit = float(np.mean(ref.field.values[np.isin(ref.elements.patch, [floor])] @ LUMA))

    def coarse_mean(bake_el, fine, fine_vals):
        """Mean of fine leaves inside each element of ``bake_el`` (same patch, ancestor)."""
        out = np.zeros(len(bake_el))
        for i in range(len(bake_el)):
            lv = fine.level - bake_el.level[i]
            inside = (fine.patch == bake_el.patch[i]) & (lv >= 0) & \
                ((fine.code >> (2 * np.maximum(lv, 0))) == bake_el.code[i])
            out[i] = fine_vals[inside].mean()
        return out

    rows, raw = [], []
    for m in METHODS:
        for b in ("constant", "bilinear", "bilinear-nodal", "legendre:1", "legendre:2", "haar"):
            r, sec = timed_bake("light_leak", method=m, basis=b, level=3, samples=q["samples"])
            f = stability.evaluate_at(r.field, scene, r.elements, r.vertices, under_p,
                                      under_uv) @ LUMA
            res = {"method": m, "basis": b, "max_full": float(np.abs(f[full]).max()) / lit,
                   "mean_partial": float(f[~full].mean()) / lit,
                   "min_under": float(f.min()) / lit}
            cell = ""
            if b == "constant":
                el = r.elements
                c = el.uvi.astype(float) / mesh.RES
                xlo, xhi = 2 * c[:, 0, 0] - 1, 2 * c[:, 2, 0] - 1
                part = (el.patch == floor) & (np.abs(xlo + 0.3) < 0.2) & (xhi < 0.3) & \
                    (np.abs(1 - 2 * c[:, 2, 1]) < 0.3)
                part |= (el.patch == floor) & (np.abs(xhi - 0.3) < 0.2) & (xlo > -0.3) & \
                    (np.abs(1 - 2 * c[:, 2, 1]) < 0.3)
                fine_lum = ref.field.values @ LUMA
                want = coarse_mean(el.take(np.flatnonzero(part)), ref.elements, fine_lum)
                got = r.field.values[part] @ LUMA
                err = r.field.stderr[part] @ LUMA
                res["partial_z"] = float(np.max(np.abs(got - want) / np.maximum(err, 1e-300)))
                res["partial_rel"] = float(np.max(np.abs(got - want) / np.maximum(want, 1e-300)))
                cell = f"{res['partial_rel'] * 100:.1f} % ({res['partial_z']:.1f} σ)"
            raw.append(res)
            rows.append([m, b, pct(res["max_full"], 2), pct(res["mean_partial"], 1),
                         pct(res["min_under"], 1), cell])
    text = table(["method", "basis", "max abs, fully covered elements",
                  "mean under block, partly covered elements", "min under block",
                  "partly covered elements vs fine ref."], rows)
    return (f"Level 3, values relative to the mean floor radiosity; back-face first hits: "
            f"{pct(float(bf_under.mean()))} of rays from under the block, "
            f"{pct(float(bf_out.mean()), 2)} elsewhere on the floor.\n\n" + text), raw


# ---------------------------------------------------------------- 5. tiny surfaces

def tiny_surfaces(q):
    scene = usdread.read_stage(stage("tiny_surface"))
    tile = stability.patches_of(scene, "tile")
    floor = stability.patches_of(scene, "floor")
    rows, raw = [], []
    for m in METHODS:
        for alloc in ("element", "area", "area-aware"):
            r, sec = timed_bake("tiny_surface", method=m, level=2, samples=q["samples_tiny"],
                                allocation=alloc)
            el = r.elements
            rel = (r.field.stderr @ LUMA) / np.maximum(r.field.values @ LUMA, 1e-300)
            from usdrad.methods.allocation import sample_counts

            counts = sample_counts(scene, el, q["samples_tiny"], alloc)
            t_on, f_on = np.isin(el.patch, tile), np.isin(el.patch, floor)
            res = {"method": m, "allocation": alloc, "tile": float(np.mean(rel[t_on])),
                   "floor": float(np.mean(rel[f_on])), "tile_samples": int(counts[t_on].sum()),
                   "budget": int(counts.sum()), "rays": r.rays}
            raw.append(res)
            rows.append([m, alloc, pct(res["tile"]), pct(res["floor"]), res["tile_samples"],
                         res["budget"], f"{r.rays:,}"])
    text = table(["method", "allocation", "tile rel. stderr", "floor rel. stderr",
                  "tile samples", "budget", "rays"], rows)
    return text, raw


# ---------------------------------------------------------------- 6. high albedo

def high_albedo(q):
    rows, raw = [], []
    for m in METHODS:
        r, sec = timed_bake("furnace_095", method=m, level=1, samples=q["samples_furnace"])
        v, e = r.field.values @ LUMA, r.field.stderr @ LUMA
        # element errors are correlated for gather and galerkin (the coarse solution, the
        # solve): the mean's error is bounded by the mean stderr, not sqrt(sum e^2) / n
        mean, err = float(v.mean()), float(e.mean())
        z = (v - 20.0) / e
        res = {"method": m, "mean": mean, "z_mean": (mean - 20.0) / err,
               "max_abs_z": float(np.max(np.abs(z))), "seconds": sec}
        raw.append(res)
        rows.append([m, f"{mean:.3f} ± {err:.3f}", f"{res['z_mean']:+.2f}",
                     f"{res['max_abs_z']:.2f}", f"{sec:.2f}"])
    scene = usdread.read_stage(stage("furnace_095"))
    eng = Engine.build(scene, os.cpu_count() or 1)
    el = mesh.uniform(scene, 0)
    pts = mesh.centroids(scene, el)
    n = 4000
    keys = np.arange(6 * n, dtype=np.uint64)
    b8 = radiosity_at(eng, np.repeat(pts.x[:, 0], n, 0), np.repeat(pts.normal[:, 0], n, 0),
                      np.repeat(el.patch, n), keys, max_bounces=8)
    eng.close()
    trunc = float(np.mean(b8 @ LUMA))
    exact8 = 1.0 * (1 - 0.95**9) / (1 - 0.95)
    raw.append({"truncated_8": trunc, "formula_8": exact8})
    text = table(["method (constant, level 1)", "mean B (exact 20) ± mean stderr",
                  "z of mean", "max |z| of 24 elements", "s"], rows)
    refuse = rho_one_refusal()
    raw.append(refuse)
    return (text + f"\n\nFixed depth (8 bounces, no roulette): mean B = {trunc:.2f} (formula "
            f"E(1 - rho^9)/(1 - rho) = {exact8:.2f}), {pct(1 - trunc / 20.0)} of the light lost."
            f"\n\nrho >= 1: {refuse['summary']}"), raw


def rho_one_refusal():
    from pxr import Gf, Sdf, Usd, UsdGeom, UsdShade

    import usdrad.trace.tracer as trace_mod

    with tempfile.TemporaryDirectory() as d:
        path = os.path.join(d, "rho_one.usda")
        st = Usd.Stage.CreateNew(path)
        m = UsdGeom.Mesh.Define(st, "/World/wall")
        m.CreatePointsAttr([(0, 0, 0), (1, 0, 0), (1, 1, 0), (0, 1, 0)])
        m.CreateFaceVertexCountsAttr([4])
        m.CreateFaceVertexIndicesAttr([0, 1, 2, 3])
        mat = UsdShade.Material.Define(st, "/World/Looks/Mirrorish")
        sh = UsdShade.Shader.Define(st, "/World/Looks/Mirrorish/s")
        sh.CreateIdAttr("UsdPreviewSurface")
        sh.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).Set(Gf.Vec3f(1.0, 0.5, 0.5))
        mat.CreateSurfaceOutput().ConnectToSource(sh.ConnectableAPI(), "surface")
        UsdShade.MaterialBindingAPI.Apply(m.GetPrim()).Bind(mat)
        st.GetRootLayer().Save()
        built = []
        orig = trace_mod.Tracer.__init__

        def spy(self, *a, **k):
            built.append(1)
            orig(self, *a, **k)

        trace_mod.Tracer.__init__ = spy
        msgs = []
        try:
            for meth in METHODS:
                try:
                    usdrad.bake(path, write=False, method=meth, level=1, samples=4)
                    msgs.append(None)
                except usdrad.UsdradError as exc:
                    msgs.append(str(exc).replace(d, "<tmp>"))
        finally:
            trace_mod.Tracer.__init__ = orig
    ok = all(msgs) and not built
    return {"refused": ok, "tracers_built": len(built), "message": msgs[0],
            "summary": (f"refused by all three methods before any BVH was built "
                        f"(`{msgs[0]}`)" if ok else f"NOT refused: {msgs}")}


# ---------------------------------------------------------------- 7. gather vs pathtrace

def gather_vs_pathtrace(q):
    ref, ref_s = timed_bake("cornell_box", level=2, samples=q["ref_cornell"])
    rv = ref.field.values @ LUMA
    area = mesh.areas(ref.scene, ref.elements)
    w = area / area.sum()
    lit = rv > 1e-9 * rv.max()
    mean_ref = float(np.sum(w * rv))

    def err(r):
        v = r.field.values @ LUMA
        return float(np.sqrt(np.sum(w * (v - rv) ** 2)) / mean_ref)

    rows, raw = [], []

    def median_time(**kw):
        runs = [timed_bake("cornell_box", level=2, **kw) for _ in range(3)]
        return runs[0][0], float(np.median([t for _, t in runs]))

    # equal time: pathtrace at S samples, gather at the sample count that takes as long
    # (medians of three runs; the machine is shared)
    pt, pt_s = median_time(samples=q["samples_eq"])
    rows.append(["pathtrace", "-", q["samples_eq"], f"{pt_s:.2f}", pct(err(pt), 2), "-"])
    raw.append({"method": "pathtrace", "samples": q["samples_eq"], "seconds": pt_s,
                "rms": err(pt)})
    for cl in (0, 1, 2):
        n = q["samples_eq"]
        for _ in range(2):   # a fixed point of "as many samples as fit in pathtrace's time"
            ga, ga_s = median_time(method="gather", samples=n, coarse_level=cl, coarse_samples=n)
            n = max(4, int(round(n * pt_s / max(ga_s, 1e-9))))
        ga, ga_s = median_time(method="gather", samples=n, coarse_level=cl, coarse_samples=n)
        # bias: many samples in both passes against the reference
        big, _ = timed_bake("cornell_box", method="gather", level=2, samples=q["ref_gather"],
                            coarse_level=cl, coarse_samples=q["ref_gather"])
        bv = big.field.values @ LUMA
        be = np.sqrt((big.field.stderr @ LUMA) ** 2 + (ref.field.stderr @ LUMA) ** 2)
        bias = float(np.sum(w * (bv - rv)) / mean_ref)
        bias_rms = float(np.sqrt(np.sum(w * (bv - rv) ** 2)) / mean_ref)
        zmax = float(np.max(np.abs(bv - rv)[lit] / np.maximum(be[lit], 1e-300)))
        raw.append({"method": "gather", "coarse_level": cl, "samples": n, "seconds": ga_s,
                    "rms": err(ga), "bias_mean": bias, "bias_rms": bias_rms, "bias_zmax": zmax})
        rows.append(["gather", cl, n, f"{ga_s:.2f}", pct(err(ga), 2),
                     f"mean {pct(bias, 2)}, RMS {pct(bias_rms, 2)}, max {zmax:.1f} σ"])
    text = table(["method", "coarse level", "samples", "s", "RMS error vs reference",
                  f"bias ({q['ref_gather']} + {q['ref_gather']} samples)"], rows)
    return (f"Cornell box, level 2 (304 elements); reference: pathtrace, {q['ref_cornell']} "
            f"samples ({ref_s:.0f} s). Errors area-weighted, relative to the mean.\n\n" + text), raw


# ---------------------------------------------------------------- 8. Galerkin vs face average

def galerkin_vs_face_average(q):
    scene = usdread.read_stage(stage("howell_box"))
    exact1 = box_solution(box_form_factors(1, 1, 1), scene.albedo,
                                   scene.emission) @ LUMA
    true_avg, _ = timed_bake("howell_box", level=3, samples=4 * q["samples_howell"])
    el = true_avg.elements
    area = mesh.areas(scene, el)

    def face_average(r):
        a = mesh.areas(scene, r.elements)
        v = r.field.values @ LUMA
        return np.array([np.sum((a * v)[r.elements.patch == p]) / np.sum(a[r.elements.patch == p])
                         for p in range(6)])

    tv = face_average(true_avg)
    te = np.array([np.sqrt(np.sum(((area * (true_avg.field.stderr @ LUMA))[el.patch == p]) ** 2))
                   / np.sum(area[el.patch == p]) for p in range(6)])
    rows, raw = [], []
    names = ["wall -x", "wall +x", "floor", "ceiling (emits)", "wall -z", "wall +z"]
    for lv in (0, 1, 2, 3):
        r, sec = timed_bake("howell_box", method="galerkin", level=lv,
                            samples=max(16, q["samples_howell"] * 16 // 4**lv))
        fa = face_average(r)
        diff = (fa - tv) / tv
        raw.append({"level": lv, "diff": diff.tolist(), "iterations": r.provenance["iterations"],
                    "residual": r.provenance["residual"]})
        rows.append([lv, *(pct(d, 2) for d in diff), r.provenance["iterations"],
                     f"{r.provenance['residual']:.1e}"])
    gal0 = timed_bake("howell_box", method="galerkin", level=0,
                      samples=q["samples_howell"] * 4)[0]
    g0 = gal0.field.values @ LUMA
    z0 = (g0 - exact1) / (gal0.field.stderr @ LUMA)
    raw.append({"exact_one_element": exact1.tolist(), "galerkin_level0": g0.tolist(),
                "z": z0.tolist(), "true_face_average": tv.tolist()})
    head = ["level", *names, "iterations", "residual"]
    first = table(["face", "exact one-element (Howell)", "galerkin level 0", "z",
                   "true face average"],
                  [[nm, f"{a:.4f}", f"{b:.4f}", f"{z:+.2f}", f"{c:.4f} ± {e:.4f}"]
                   for nm, a, b, z, c, e in zip(names, exact1, g0, z0, tv, te)])
    return (first + "\n\nGalerkin face averages minus the true face averages (pathtrace, level "
            "3), relative:\n\n" + table(head, rows)), raw


SECTIONS = [("Shadow boundary (Gibbs)", shadow_boundary), ("T-junctions", t_junctions),
            ("Concave corner", concave_corner), ("Light leak", light_leak),
            ("Tiny surfaces", tiny_surfaces), ("High albedo", high_albedo),
            ("Gather against pathtrace", gather_vs_pathtrace),
            ("Galerkin against the face average", galerkin_vs_face_average)]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="fewer samples (a smoke run)")
    ap.add_argument("--json", help="also write the raw numbers here")
    ap.add_argument("--only", nargs="*", help="run only sections whose title contains these")
    args = ap.parse_args(argv)
    full = dict(samples=256, ref_samples=2048, pair_counts=(1000, 10000, 100000),
                ref_leak_samples=64, samples_tiny=64, samples_furnace=1024, ref_cornell=8192,
                samples_eq=256, ref_gather=4096, samples_howell=1024)
    quick = dict(samples=64, ref_samples=256, pair_counts=(1000, 10000), ref_leak_samples=16,
                 samples_tiny=16, samples_furnace=128, ref_cornell=1024, samples_eq=64,
                 ref_gather=512, samples_howell=256)
    q = quick if args.quick else full
    out, raw = [], {}
    t0 = time.perf_counter()
    for title, fn in SECTIONS:
        if args.only and not any(s.lower() in title.lower() for s in args.only):
            continue
        t = time.perf_counter()
        text, data = fn(q)
        out.append(f"### {title}\n\n{text}\n")
        raw[title] = data
        print(f"[{title}: {time.perf_counter() - t:.0f} s]", file=sys.stderr)
    print("\n".join(out))
    print(f"_Total {time.perf_counter() - t0:.0f} s on {os.cpu_count()} cores._")
    if args.json:
        os.makedirs(os.path.dirname(os.path.abspath(args.json)), exist_ok=True)
        with open(args.json, "w") as f:
            json.dump(raw, f, indent=1, default=float)
    return 0


if __name__ == "__main__":
    sys.exit(main())
