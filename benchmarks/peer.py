"""usdrad against a general-purpose path tracer (Mitsuba 3) on the same per-element quantity.

    python benchmarks/peer.py [--level 2] [--samples 16 64 ... 32768] [--ref-samples 262144]
        [--threads 2] [--variant llvm_ad_rgb] [--repeats 5]

Both see identical patches: the Mitsuba scene is built from usdrad's own reading of the stage
(``read_stage`` -> the tracer's triangles, wound so the geometric normal is usdrad's front
normal), diffuse BSDFs with the same albedos, emissive patches as area emitters of radiance
``emission / pi``. The quantity is each element's mean radiosity B: usdrad estimates it with
``sampled_field`` (constant basis); Mitsuba with its ``path`` integrator (``max_depth=-1``)
from rays that start at ``x + eps * n`` on stratified points x of the element and point along
``-n``, so each sample is the outgoing radiance L_o(x) and ``pi * L_o`` estimates B.

The reference is usdrad at ``--ref-samples`` per element (its own seed, independent of every
timed run), checked against Mitsuba at ``--check-samples`` on ``--check-elements`` elements
(z-scores of the luminance difference). Errors are the RMS over elements of the relative
luminance error of element means (elements darker than 1 % of the mean are left out), pooled
over repeats; ``rms`` subtracts the reference's own variance (its standard errors are known).
Times are warm (scene built, kernels compiled, medians over repeats): usdrad's estimation on
a prepared Engine, Mitsuba's point generation + ray set-up + ``integrator.sample`` +
``dr.eval`` + reduction, less the JIT compilation DrJit reports in its kernel history. The
time to 1 % is read off the log(time)-log(rms) line between the two measured points around
it (extrapolated from the last three when none bracket it). Cold times (fresh process,
imports, scene set-up and compilation included) are measured with ``--cold``.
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

HERE = os.path.dirname(os.path.abspath(__file__))
STAGE = os.path.join(os.path.dirname(HERE), "stages", "cornell_box.usda")
LLVM = "/usr/lib/x86_64-linux-gnu/libLLVM-19.so"
LUMA = np.array([0.2126, 0.7152, 0.0722])
REF_SEED = 90001
DARK = 0.01


# ----------------------------------------------------------------------------- usdrad side

def usdrad_setup(stage: str, level: int, threads: int):
    from usdrad import mesh
    from usdrad.trace import Engine
    from usdrad.usd.read import read_stage

    scene = read_stage(stage)
    if scene.lights:
        raise SystemExit("peer.py compares emissive geometry only; this stage has UsdLux lights")
    engine = Engine.build(scene, threads)
    return scene, engine, mesh.uniform(scene, level)


def usdrad_run(engine, el, n: int, seed: int):
    """Element means (E, 3) and their standard errors, and the seconds taken."""
    from usdrad.methods.pathtrace import sampled_field

    t0 = time.perf_counter()
    f = sampled_field(engine, el, None, "constant", n, seed)
    return f.values, f.stderr, time.perf_counter() - t0


# ---------------------------------------------------------------------------- Mitsuba side

def mitsuba_import(variant: str, threads: int):
    if variant.startswith("llvm") and os.path.exists(LLVM):
        os.environ.setdefault("DRJIT_LIBLLVM_PATH", LLVM)
    import drjit as dr
    import mitsuba as mi

    mi.set_variant(variant)
    dr.set_thread_count(threads)
    if variant.startswith(("llvm", "cuda")):
        dr.set_flag(dr.JitFlag.KernelHistory, True)   # to tell compilation from tracing
    return mi, dr


def jit_compile_seconds(dr) -> float:
    """Seconds DrJit spent compiling kernels since the last call (and clears the history)."""
    try:
        h = dr.kernel_history()
    except (AttributeError, RuntimeError):
        return 0.0
    return sum(k.get("codegen_time", 0.0) + k.get("backend_time", 0.0) for k in h) / 1000.0


def mitsuba_scene(mi, scene, tracer, tmp: str):
    """The Mitsuba scene of usdrad's triangles: one OBJ per (albedo, emission) group."""
    tri = tracer.triangles.copy()
    cr = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    flip = np.einsum("ij,ij->i", cr, tracer.normal) < 0
    tri[flip] = tri[flip][:, [0, 2, 1]]
    key = np.concatenate([scene.albedo[tracer.patch], scene.emission[tracer.patch]], 1)
    groups, inv = np.unique(key, axis=0, return_inverse=True)
    inv = inv.ravel()
    d = {"type": "scene", "integrator": {"type": "path", "max_depth": -1}}
    for g, k in enumerate(groups):
        t = tri[inv == g].reshape(-1, 3)
        fn = os.path.join(tmp, f"group{g}.obj")
        with open(fn, "w") as f:
            f.writelines(f"v {a:.9g} {b:.9g} {c:.9g}\n" for a, b, c in t)
            f.writelines(f"f {3 * i + 1} {3 * i + 2} {3 * i + 3}\n" for i in range(len(t) // 3))
        shape = {"type": "obj", "filename": fn, "face_normals": True,
                 "bsdf": {"type": "diffuse",
                          "reflectance": {"type": "rgb", "value": k[:3].tolist()}}}
        if k[3:].max() > 0:
            shape["emitter"] = {"type": "area",
                                "radiance": {"type": "rgb", "value": (k[3:] / np.pi).tolist()}}
        d[f"group{g}"] = shape
    return mi.load_dict(d)


def element_points(scene, el, n: int, seed: int):
    """Stratified points on every element: x, normal (E*n, 3) and weights (E, n) summing to 1."""
    from usdrad import mesh
    from usdrad.sampling import stratified_square
    from usdrad.trace import element_streams

    st = mesh.reference_samples(scene, el, stratified_square(element_streams(seed, el.patch, el.code), n))
    pts = mesh.evaluate(scene, el, st)
    w = pts.jac / pts.jac.sum(axis=1, keepdims=True)
    return pts.x.reshape(-1, 3), pts.normal.reshape(-1, 3), w


def mitsuba_run(mi, dr, ms, scene, el, eps: float, n: int, seed: int, max_paths: int = 1 << 20,
                integrator=None, parts=None):
    """Element means (E, 3) and standard errors from n Mitsuba paths per element, seconds.

    Wavefronts of at most ``max_paths`` paths, their points generated block by block (the
    same points as all at once: they depend on the element and sample alone). ``parts``
    (a dict) gets the seconds of point generation, of Mitsuba itself and of JIT compilation;
    the seconds returned leave compilation out (warm: DrJit recompiles now and then when the
    wavefront size changes, even for a size it has run before)."""
    jit_compile_seconds(dr)
    t0 = time.perf_counter()
    integ = integrator or ms.integrator()
    per = max(1, max_paths // n)
    mean, se = np.empty((len(el), 3)), np.empty((len(el), 3))
    t_pts = 0.0
    for lo in range(0, len(el), per):
        tp = time.perf_counter()
        blk = el.take(np.arange(lo, min(len(el), lo + per)))
        x, nrm, w = element_points(scene, blk, n, seed)
        o = x + eps * nrm
        d = -nrm
        t_pts += time.perf_counter() - tp
        ray = mi.Ray3f(mi.Point3f(o[:, 0], o[:, 1], o[:, 2]), mi.Vector3f(d[:, 0], d[:, 1], d[:, 2]))
        sampler = mi.load_dict({"type": "independent"})
        sampler.seed(dr.opaque(mi.UInt32, (seed * 7919 + lo) & 0x7FFFFFFF), o.shape[0])
        spec, _valid, _ = integ.sample(ms, sampler, ray)
        dr.eval(spec)   # one kernel launch, not one per channel
        vals = np.pi * np.array(spec).T.reshape(-1, n, 3)
        tp = time.perf_counter()
        m = np.einsum("en,enc->ec", w, vals)
        var = np.einsum("en,enc->ec", w, (vals - m[:, None]) ** 2) * n / max(n - 1, 1)
        mean[lo:lo + per], se[lo:lo + per] = m, np.sqrt(var / n)
        t_pts += time.perf_counter() - tp
    total = time.perf_counter() - t0
    jit = jit_compile_seconds(dr)
    if parts is not None:
        parts["points"] = parts.get("points", 0.0) + t_pts
        parts["mitsuba"] = parts.get("mitsuba", 0.0) + total - t_pts - jit
        parts["compile"] = parts.get("compile", 0.0) + jit
    return mean, se, total - jit


# ------------------------------------------------------------------------------- analysis

def rel_errors(values, ref, ref_err):
    """RMS relative luminance error (raw, reference-variance corrected) over lit elements."""
    lum, r, re = values @ LUMA, ref @ LUMA, ref_err @ LUMA
    lit = r > DARK * r.mean()
    e2 = np.mean(((lum[lit] - r[lit]) / r[lit]) ** 2)
    n2 = np.mean((re[lit] / r[lit]) ** 2)
    return e2, n2, int(np.sum(~lit))


def time_to(target: float, times, errs) -> tuple[float, float, str]:
    """Time at ``target`` RMS on the log-log line: between the two measured points that
    bracket it, else extrapolated from the line through the last three. Returns the time,
    the slope of log error against log time there, and how it was found."""
    lt, le = np.log(np.asarray(times)), np.log(np.asarray(errs))
    k = np.flatnonzero((le[:-1] >= np.log(target)) & (le[1:] <= np.log(target)))
    if k.size:
        i = int(k[0])
        b = (le[i + 1] - le[i]) / (lt[i + 1] - lt[i])
        how = "interpolated"
        a = le[i] - b * lt[i]
    else:
        b, a = np.polyfit(lt[-3:], le[-3:], 1)
        how = "extrapolated"
    return float(np.exp((np.log(target) - a) / b)), float(b), how


def cold(args) -> int:
    """One fresh-process run; prints a JSON line of its parts."""
    t0 = time.perf_counter()
    out = {}
    scene, engine, el = usdrad_setup(args.stage, args.level, args.threads)
    out["usdrad_import_setup"] = time.perf_counter() - t0
    if args.cold == "usdrad":
        out["run"] = usdrad_run(engine, el, args.samples[0], 5)[2]
    else:
        t1 = time.perf_counter()
        mi, dr = mitsuba_import(args.variant, args.threads)
        with tempfile.TemporaryDirectory() as tmp:
            ms = mitsuba_scene(mi, scene, engine.tracer, tmp)
        out["mitsuba_import_scene"] = time.perf_counter() - t1
        parts = {}
        t = mitsuba_run(mi, dr, ms, scene, el, engine.tracer.offset, args.samples[0], 5,
                        parts=parts)[2]
        out["run"], out["compile"] = t + parts["compile"], parts["compile"]
    out["total_in_process"] = time.perf_counter() - t0
    print(json.dumps(out))
    return 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--stage", default=STAGE)
    ap.add_argument("--level", type=int, default=2)
    ap.add_argument("--samples", type=int, nargs="+",
                    default=[16, 64, 256, 1024, 4096, 16384, 32768])
    ap.add_argument("--ref-samples", type=int, default=1 << 18)
    ap.add_argument("--check-elements", type=int, default=24)
    ap.add_argument("--check-samples", type=int, default=1 << 16)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--variant", default="llvm_ad_rgb")
    ap.add_argument("--repeats", type=int, default=5, help="(halved above 8192 samples)")
    ap.add_argument("--target", type=float, default=0.01)
    ap.add_argument("--cold", choices=["usdrad", "mitsuba"], help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.cold:
        return cold(args)

    scene, engine, el = usdrad_setup(args.stage, args.level, args.threads)
    try:
        mi, dr = mitsuba_import(args.variant, args.threads)
    except Exception as exc:  # noqa: BLE001 - fall back to the scalar variant and say so
        print(f"{args.variant} failed ({exc}); falling back to scalar_rgb")
        args.variant = "scalar_rgb"
        mi, dr = mitsuba_import(args.variant, args.threads)
    tmp = tempfile.mkdtemp()
    ms = mitsuba_scene(mi, scene, engine.tracer, tmp)
    eps = engine.tracer.offset
    print(f"# usdrad vs Mitsuba {mi.__version__} ({args.variant}), {os.path.basename(args.stage)}, "
          f"level {args.level}: {len(el)} elements, {args.threads} threads each\n")
    print(f"load average at start {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores\n")

    t0 = time.perf_counter()
    ref, ref_err, _ = usdrad_run(engine, el, args.ref_samples, REF_SEED)
    t_ref = time.perf_counter() - t0
    lum_r, lum_re = ref @ LUMA, ref_err @ LUMA
    lit = lum_r > DARK * lum_r.mean()
    print(f"reference: usdrad, {args.ref_samples} samples per element, {t_ref:.1f} s; median "
          f"relative stderr {100 * np.median(lum_re[lit] / lum_r[lit]):.2f} %, "
          f"{int(np.sum(~lit))} dark elements left out\n")

    # Check the reference against Mitsuba on a subset.
    sub_idx = np.unique(np.linspace(0, len(el) - 1, args.check_elements).astype(int))
    sub = el.take(sub_idx)
    mitsuba_run(mi, dr, ms, scene, sub, eps, 4, 1)   # compile
    m, me, t_chk = mitsuba_run(mi, dr, ms, scene, sub, eps, args.check_samples, 77)
    dz = (m @ LUMA - lum_r[sub_idx]) / np.sqrt((me @ LUMA) ** 2 + lum_re[sub_idx] ** 2)
    rel = (m @ LUMA) / lum_r[sub_idx] - 1
    ok = lit[sub_idx]
    print(f"check: Mitsuba at {args.check_samples} samples on {len(sub_idx)} elements "
          f"({t_chk:.1f} s): luminance z-scores mean {dz[ok].mean():+.2f}, rms "
          f"{np.sqrt(np.mean(dz[ok] ** 2)):.2f}, max |z| {np.abs(dz[ok]).max():.2f}; mean "
          f"relative difference {100 * rel[ok].mean():+.2f} % "
          f"(+- {100 * rel[ok].std() / np.sqrt(ok.sum()):.2f} %)\n")

    rows = {"usdrad": [], "mitsuba": []}
    for n in args.samples:
        usdrad_run(engine, el.take(np.arange(min(len(el), 8))), n, 1)
        mitsuba_run(mi, dr, ms, scene, el, eps, n, 1)   # compile this wavefront size
        for name in rows:
            ts, e2s, inner = [], [], []
            for rep in range(args.repeats if n < 8192 else max(1, args.repeats // 2)):
                seed = 1000 * n + rep + 2
                if name == "usdrad":
                    v, _, t = usdrad_run(engine, el, n, seed)
                    inner.append(t)
                else:
                    parts = {}
                    v, _, t = mitsuba_run(mi, dr, ms, scene, el, eps, n, seed, parts=parts)
                    inner.append(parts["mitsuba"])
                e2, n2, _ = rel_errors(v, ref, ref_err)
                ts.append(t)
                e2s.append(e2)
            e2 = float(np.mean(e2s))
            rows[name].append((n, float(np.median(ts)), np.sqrt(e2), np.sqrt(max(e2 - n2, 1e-30)),
                               float(np.median(inner))))
        sys.stdout.flush()
    print("| samples / element | usdrad s | usdrad rms (raw) | Mitsuba s (of which in Mitsuba) "
          "| Mitsuba rms (raw) | time ratio M/u |\n|---:|---:|---:|---:|---:|---:|")
    for (n, tu, ru, cu, _), (_, tm, rm, cm, im) in zip(rows["usdrad"], rows["mitsuba"]):
        print(f"| {n} | {tu:.3f} | {100 * cu:.2f} % ({100 * ru:.2f}) | {tm:.3f} ({im:.3f}) | "
              f"{100 * cm:.2f} % ({100 * rm:.2f}) | {tm / tu:.2f} |")
    fits, model = {}, {}
    for name, r in rows.items():
        a = np.array(r)
        fits[name] = time_to(args.target, a[:, 1], a[:, 3])
        # the same from two stable fits: rms = c / sqrt(n) over all counts, and the time per
        # sample of the two largest counts
        c = float(np.exp(np.mean(np.log(a[:, 3]) + 0.5 * np.log(a[:, 0]))))
        n_t = (c / args.target) ** 2
        model[name] = (n_t, n_t * float(np.mean(a[-2:, 1] / a[-2:, 0])), c)
    tu, tm = fits["usdrad"][0], fits["mitsuba"][0]
    print("\nerror at equal samples, Mitsuba / usdrad: "
          + ", ".join(f"{rm[3] / ru[3]:.2f}" for ru, rm in zip(rows["usdrad"], rows["mitsuba"])))
    print(f"\ntime to {100 * args.target:g} % RMS (log-log): usdrad {tu:.3f} s "
          f"({fits['usdrad'][2]}, slope {fits['usdrad'][1]:.2f}), Mitsuba {tm:.3f} s "
          f"({fits['mitsuba'][2]}, slope {fits['mitsuba'][1]:.2f}); Mitsuba / usdrad = {tm / tu:.2f}")
    mu, mm = model["usdrad"], model["mitsuba"]
    print(f"\nfrom rms = c / sqrt(n) (c: usdrad {mu[2]:.2f}, Mitsuba {mm[2]:.2f}) and the time per "
          f"sample at the two largest counts: {100 * args.target:g} % needs {mu[0]:.0f} vs "
          f"{mm[0]:.0f} samples per element, {mu[1]:.2f} s vs {mm[1]:.2f} s; Mitsuba / usdrad = "
          f"{mm[1] / mu[1]:.2f}")

    n0 = args.samples[min(3, len(args.samples) - 1)]
    colds = {}
    for name in ("usdrad", "mitsuba"):
        t0 = time.perf_counter()
        res = subprocess.run([sys.executable, __file__, "--cold", name, "--stage", args.stage,
                              "--level", str(args.level), "--samples", str(n0), "--threads",
                              str(args.threads), "--variant", args.variant],
                             capture_output=True, text=True, check=True)
        wall = time.perf_counter() - t0
        colds[name] = (wall, json.loads(res.stdout.strip().splitlines()[-1]))
    warm = {name: dict((r[0], r[1]) for r in rows[name])[n0] for name in rows}
    print(f"\ncold vs warm at {n0} samples per element (cold: fresh process, wall incl. "
          "interpreter, imports, stage, scene set-up and first run; 'run' is the first run):\n")
    print("| | cold wall s | cold first run s | warm run s |\n|---|---:|---:|---:|")
    for name, (wall, parts) in colds.items():
        print(f"| {name} | {wall:.2f} | {parts['run']:.3f} | {warm[name]:.3f} |")
    print(f"\nload average at end {os.getloadavg()[0]:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
