"""What a user sees: ``usdrad bake`` against Mitsuba 3 and a Blender Cycles bake, scored alike.

    python benchmarks/peer.py [--level 4] [--samples 64 256] [--mitsuba-samples 256 1024]
        [--cycles-samples 128 512] [--blender-python PATH] [--cycles-check SPP]
        [--cycles-shifts] [--no-mitsuba] [--whole]
        [--threads 2] [--repeats 3] [--ref-cache /tmp/peer_ref.npz] [--ref-samples 32768]
        [--allocations neyman element] [--exact-lights off|on|both]

The job (the issue's): radiosity averaged over each 16 x 16 cell (``--level 4``) of the
Cornell box's floor, back, left and right walls, 1024 cells. usdrad bakes exactly those
cells: a wrapper stage sublayers the box and marks every other prim ``usdrad:bake = false``
(they still occlude and reflect), and the time is the wall time of ``usdrad.bake`` (reading,
BVH, meshing, estimation, writing and validating the layer; warm: kernels compiled by a
first bake), with its default method (``--allocations``: each of these ``--allocation``
values in turn; the reference is always ``element``; ``--exact-lights both``: each with
exact-light sampling off and on, interleaved; ``on``/``off``: that only, stated by the
settings; the default leaves the bake's own default). ``--whole`` also bakes the whole box as
a user would (every prim, ``usdrad bake cornell_box.usda``) and scales its wall time to the
scored cells (seconds x 1024 / all elements): the issue's other way of counting. Mitsuba
(``llvm_ad_rgb``, ``path`` integrator, ``max_depth = -1``) renders the same quantity: rays
from ``x + eps n`` along ``-n`` at stratified points of every cell, ``pi L_o`` per sample
(its warm time: point generation, ``integrator.sample``, ``dr.eval`` and the reduction,
compilation left out).

Cycles (``--blender-python``, default ``$USDRAD_BLENDER_PYTHON``: a Python with ``bpy``, an
optional extra kept in its own environment since bpy pins numpy < 2) bakes the same cells in
a subprocess (``benchmarks/cycles_bake.py``, started once and kept warm; arrays go through
.npz files in a temporary folder): ``bpy.ops.wm.usd_import`` of the wrapper stage, a pure
Diffuse BSDF with usdrad's albedos on every surface, a front-only Emission of strength 1 x
radiance (usdrad's emission / pi), a black world, max bounces 1024, no clamping, light
threshold 0, no adaptive sampling or denoising. Each measured wall is re-meshed as usdrad's
own element grid (:func:`cell_grid`: the corners of its level-``--level`` quadtree cells,
UV = their patch (u, v)) and baked (DIFFUSE, direct + indirect + colour, the outgoing
radiance B / pi) into a float image of ``--cycles-pixels`` (4) x 4 texels per cell; a cell's
B is pi times the area-weighted mean of its texels (:func:`cell_texels`). The time is the
``bpy.ops.object.bake`` call alone, warm (scene built, a first 1-sample bake done), per
1024 cells (both compute the same cells here; the time would be scaled per element if not).
``--cycles-check SPP`` first bakes once at SPP and prints, per wall, the ratio of Cycles'
mean to the reference's (the scale check). Without a Blender Python it says so in one line
and runs the rest.

All are scored the same way: the per-channel RMS relative error of the cell means against
a reference that no run shares (usdrad path tracing, ``--ref-samples`` per cell, its own
seed; cached in ``--ref-cache``), cells darker than 1 % of the mean left out (under the
blocks), and the time to 1 % is ``t (rms / 1 %)^2`` at each sample count (errors fall as
1/sqrt(work) there), medians over interleaved repeats. Each is scored twice: on all lit
cells, and on the *clear* ones, without the cells a block stands on (:func:`cut_cells`):
Blender's bake jitters a texel's samples over the central half of each side only, so
Cycles bakes those cells biased (up to -100 %, not falling with samples; 47 floor cells
here). ``--cycles-shifts`` bakes each Cycles measurement as four bakes of a quarter of the
samples with the UVs moved by (+-1/4, +-1/4) texel (the shifted central halves tile each
texel; the four calls are timed), which removes most of that bias. The load average is
printed with every table; progress goes to stderr.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
STAGE = os.path.join(os.path.dirname(HERE), "stages", "cornell_box.usda")
LLVM_GLOBS = ("/usr/lib/x86_64-linux-gnu/libLLVM-19.so*", "/usr/lib/x86_64-linux-gnu/libLLVM.so.19*",
              "/usr/lib/llvm-19/lib/libLLVM*.so*")
CELLS = ("floor", "back_wall", "left_wall", "right_wall")
REF_SEED = 90001
DARK = 0.01


def load() -> str:
    return f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores"


# ----------------------------------------------------------------------------- usdrad side

def wrapper_stage(stage: str, cells, tmp: str) -> str:
    """A stage over ``stage`` that bakes only the meshes named in ``cells`` (the others get
    ``usdrad:bake = false``: they occlude and reflect, nothing is written for them)."""
    from pxr import Sdf, Usd

    from usdrad.usd.read import read_stage

    scene = read_stage(stage)
    out = os.path.join(tmp, "cells.usda")
    st = Usd.Stage.CreateNew(out)
    st.GetRootLayer().subLayerPaths.append(os.path.abspath(stage))
    src = Sdf.Layer.FindOrOpen(stage)
    for key in ("defaultPrim", "metersPerUnit", "upAxis"):   # not inherited via sublayers
        if src.pseudoRoot.HasInfo(key):
            st.GetRootLayer().pseudoRoot.SetInfo(key, src.pseudoRoot.GetInfo(key))
    for p in scene.prims:
        if p.path.rsplit("/", 1)[-1] not in cells:
            prim = st.OverridePrim(p.path)
            prim.AddAppliedSchema("RadiosityAPI")
            prim.CreateAttribute("usdrad:bake", Sdf.ValueTypeNames.Bool).Set(False)
    st.GetRootLayer().Save()
    return out


def bake_keywords(level: int, n: int, seed: int, threads: int, method: str | None = None,
                  allocation: str | None = None, exact: bool | None = None) -> dict:
    """``usdrad.bake`` keywords: the given ones, every other setting at its default."""
    kw = dict(level=level, samples=n, seed=seed, threads=threads, progress=False,
              method=method, allocation=allocation, exact_lights=exact)
    return {k: v for k, v in kw.items() if v is not None}


def usdrad_bake(stage: str, tmp: str, *args, **keywords):
    """Cell means (E, 3) of a real bake, its wall seconds and its provenance
    (:func:`bake_keywords` takes the rest)."""
    import usdrad

    r = usdrad.bake(stage, os.path.join(tmp, "cells.radiosity.usda"),
                    **bake_keywords(*args, **keywords))
    return r.field.values, r.field.stderr, r.seconds, r


def usdrad_whole(stage: str, cells, el, tmp: str, *args, **keywords):
    """The whole box baked (every prim, as a user bakes it): the scored cells' means (E, 3)
    and the wall time scaled to them (seconds x scored / baked elements)."""
    import usdrad

    r = usdrad.bake(stage, os.path.join(tmp, "whole.radiosity.usda"),
                    **bake_keywords(*args, **keywords))
    names = [p.path.rsplit("/", 1)[-1] for p in r.scene.prims]
    rows = np.flatnonzero(np.isin([names[r.scene.prim[p]] for p in r.elements.patch], cells))
    got = r.elements.take(rows)
    if not (np.array_equal(got.patch, el.patch) and np.array_equal(got.code, el.code)):
        raise RuntimeError("the whole bake's scored elements are not the cells' elements")
    return r.field.values[rows], r.seconds * len(rows) / len(r.elements), r


def reference(stage: str, level: int, n: int, threads: int, cache: str | None):
    """Path-traced cell means at ``n`` samples per cell (cached)."""
    if cache and os.path.exists(cache):
        d = np.load(cache)
        if int(d["n"]) == n and int(d["level"]) == level:
            return d["values"], d["stderr"]
    with tempfile.TemporaryDirectory() as tmp:
        v, e, t, _ = usdrad_bake(stage, tmp, level, n, REF_SEED, threads, method="pathtrace",
                                 allocation="element")
    print(f"reference: {n} path samples per cell, {t:.0f} s ({load()})")
    if cache:
        np.savez(cache, values=v, stderr=e, n=n, level=level)
    return v, e


# ---------------------------------------------------------------------------- Mitsuba side

def find_llvm() -> str | None:
    """libLLVM 19 as Debian/Ubuntu's libllvm19 installs it (DrJit crashes on LLVM 15)."""
    import glob

    for pattern in LLVM_GLOBS:
        found = sorted(glob.glob(pattern))
        if found:
            return found[0]
    return None


def mitsuba_import(variant: str, threads: int):
    llvm = find_llvm()
    if variant.startswith("llvm") and llvm:
        os.environ.setdefault("DRJIT_LIBLLVM_PATH", llvm)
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


# ----------------------------------------------------------------------------- Cycles side

CYCLES_SCRIPT = os.path.join(HERE, "cycles_bake.py")


def cell_grid(scene, el):
    """usdrad's element grid of one patch as a quad mesh: points (V, 3) in the prim's local
    space (the shared corners of ``el``, all on that patch), faces (E, 4) into them in
    element order, wound so their normal is usdrad's front normal, and the UV of each face
    corner (E, 4, 2): the patch (u, v) of that corner."""
    from usdrad import mesh

    patch = int(el.patch[0])
    assert np.all(el.patch == patch), "one patch per grid"
    keys, inv = np.unique(el.uvi.reshape(-1, 2), axis=0, return_inverse=True)
    uv = keys.astype(np.float64) / mesh.RES
    x, _, _ = mesh.surface_map(scene, np.array([patch]), uv[None], local=True)
    faces = inv.reshape(-1, 4)
    face_uv = el.uvi.astype(np.float64) / mesh.RES
    if scene.sign[patch] < 0:      # left-handed: the front is x_v x x_u
        faces, face_uv = faces[:, ::-1], face_uv[:, ::-1]
    return x[0], faces, face_uv


def cell_texels(scene, el, res: int, pixels: int):
    """Where each element's ``pixels`` x ``pixels`` texels lie in a ``res`` x ``res`` image of
    its patch's (u, v) square (row 0 is v = 0): flat texel indices (E, pixels**2) and weights
    (E, pixels**2) summing to 1 per element (the area density at each texel centre, so the
    weighted mean of the texels is the midpoint rule of the element's area mean)."""
    from usdrad import mesh

    c = (np.arange(pixels) + 0.5) / pixels
    st = np.stack(np.meshgrid(c, c, indexing="ij"), -1).reshape(-1, 2)
    pts = mesh.evaluate(scene, el, st)
    ij = np.floor(pts.uv * res).astype(np.int64)
    if ij.min() < 0 or ij.max() >= res:
        raise ValueError("texel outside the image: elements do not tile the (u, v) square")
    w = pts.jac / pts.jac.sum(axis=1, keepdims=True)
    return ij[..., 1] * res + ij[..., 0], w


def cycles_cell_means(images: dict, cells: dict):
    """Cell means (E, 3) of usdrad's B from the baked images (the DIFFUSE pass with direct,
    indirect and colour is the outgoing radiance B / pi of a Lambertian surface)."""
    parts = []
    for name, (rows, idx, w) in cells.items():
        img = images[name].reshape(-1, 3).astype(np.float64)
        parts.append((rows, np.pi * np.einsum("et,etc->ec", w, img[idx])))
    n = sum(len(r) for r, _ in parts)
    out = np.empty((n, 3))
    for rows, v in parts:
        out[rows] = v
    return out


class Cycles:
    """A Blender Python running ``cycles_bake.py``: the scene built once, bakes on request."""

    def __init__(self, python: str, stage: str, scene, el, threads: int, pixels: int, tmp: str):
        import json
        import subprocess

        names = [p.path.rsplit("/", 1)[-1] for p in scene.prims]
        if len(set(names)) != len(names):
            raise ValueError("prim names are not unique (Blender objects are named by them)")
        prims = {}
        for i, name in enumerate(names):
            pp = np.flatnonzero(scene.prim == i)
            alb, emi = scene.albedo[pp], scene.emission[pp]
            if np.ptp(alb, axis=0).max() > 0 or np.ptp(emi, axis=0).max() > 0 or \
                    np.ptp(scene.sign[pp]) > 0:
                raise ValueError(f"{name}: one albedo, emission and handedness per prim only")
            prims[name] = {"albedo": alb[0].tolist(), "radiance": (emi[0] / np.pi).tolist(),
                           "flip": bool(scene.sign[pp[0]] < 0)}
        arrays, measured, self.cells = {}, {}, {}
        for p in np.unique(el.patch):
            rows = np.flatnonzero(el.patch == p)
            name = names[scene.prim[p]]
            if np.count_nonzero(scene.prim == scene.prim[p]) != 1:
                raise ValueError(f"{name}: a measured prim must be one patch (its UV square)")
            sub = el.take(rows)
            if np.ptp(sub.level) > 0:
                raise ValueError(f"{name}: uniform levels only")
            res = pixels << int(sub.level[0])
            pts, faces, uv = cell_grid(scene, sub)
            arrays[f"{name}:points"], arrays[f"{name}:faces"], arrays[f"{name}:uv"] = pts, faces, uv
            measured[name] = [res, res]
            idx, w = cell_texels(scene, sub, res, pixels)
            self.cells[name] = (rows, idx, w)
        base = os.path.join(tmp, "cycles_setup")
        np.savez(base + ".npz", **arrays)
        with open(base + ".json", "w") as f:
            json.dump({"stage": os.path.abspath(stage), "threads": threads, "prims": prims,
                       "measured": measured}, f)
        self.tmp, self.count = tmp, 0
        self.log = open(os.path.join(tmp, "cycles.log"), "w")
        self.proc = subprocess.Popen([python, CYCLES_SCRIPT, base + ".json"], text=True,
                                     stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                     stderr=self.log)
        self.info = self._answer()

    def _answer(self) -> dict:
        import json

        tail = []
        for line in self.proc.stdout:
            if line.startswith("CYCLES "):
                return json.loads(line[7:])
            tail = (tail + [line.rstrip()])[-5:]
        self.log.flush()
        err = open(self.log.name).read().strip().splitlines()[-5:]
        raise RuntimeError("the Blender side stopped: " + " | ".join(tail + err))

    def bake(self, samples: int, seed: int, shifts: bool = False):
        """Cell means (E, 3) of one bake at ``samples`` per texel and its wall seconds.

        ``shifts``: four bakes of ``samples / 4`` instead, the UVs moved by (+-1/4, +-1/4)
        texel, averaged: Blender's bake jitters over the central half of each texel side,
        and the four shifted halves tile the texel (seconds: the four bake calls)."""
        import json

        offsets = [(a, b) for a in (-0.25, 0.25) for b in (-0.25, 0.25)] if shifts else [(0, 0)]
        n = max(1, samples // len(offsets))
        acc, seconds = None, 0.0
        for k, off in enumerate(offsets):
            self.count += 1
            out = os.path.join(self.tmp, f"cycles{self.count}.npz")
            req = {"samples": n, "seed": seed + 7919 * k, "out": out, "shift": off}
            self.proc.stdin.write(json.dumps(req) + "\n")
            self.proc.stdin.flush()
            ans = self._answer()
            d = np.load(ans["out"])
            v = cycles_cell_means({key: d[key] for key in self.cells}, self.cells)
            acc = v if acc is None else acc + v
            seconds += float(ans["seconds"])
        return acc / len(offsets), seconds

    def close(self):
        if self.proc.poll() is None:
            self.proc.stdin.close()
            self.proc.wait(timeout=60)
        self.log.close()


def start_cycles(python: str | None, stage: str, scene, el, threads: int, pixels: int, tmp: str):
    """The Cycles peer, or None with one line saying why not."""
    if not python:
        print("Cycles: left out (no Blender Python: --blender-python or $USDRAD_BLENDER_PYTHON)")
        return None
    if not os.path.exists(python):
        print(f"Cycles: left out ({python} does not exist)")
        return None
    try:
        return Cycles(python, stage, scene, el, threads, pixels, tmp)
    except Exception as exc:  # noqa: BLE001 - the peer is optional: say why and run the rest
        print(f"Cycles: left out ({type(exc).__name__}: {exc})")
        return None


# ------------------------------------------------------------------------------- analysis

def cycles_check(cy, spp: int, scene, el, ref, ref_err, cut, shifts=False):
    """One long Cycles bake against the reference: per prim, the ratio of the area-weighted
    means (noise averages out over a wall) with its standard error, and the cell RMS."""
    from usdrad import mesh

    t0 = time.perf_counter()
    v, t = cy.bake(spp, 77, shifts)
    a = mesh.areas(scene, el)
    print(f"Cycles scale check: {spp} samples per texel, bake {t:.1f} s "
          f"({time.perf_counter() - t0:.1f} s with the exchange; {load()})\n")
    print("| prim | Cycles / reference, R | G | B |\n|---|---:|---:|---:|")
    for p in np.unique(el.patch):
        m = el.patch == p
        w = a[m] / a[m].sum()
        r = w @ ref[m]
        q = (w @ v[m]) / r
        se = np.sqrt((w ** 2) @ (ref_err[m] ** 2)) / r    # the reference's part of the noise
        name = scene.prims[scene.prim[p]].path.rsplit("/", 1)[-1]
        print(f"| {name} | " + " | ".join(f"{x:.4f} ± {s:.4f}" for x, s in zip(q, se)) + " |")
    lum = ref @ np.array([0.2126, 0.7152, 0.0722])
    lit = lum > DARK * lum.mean()
    for label, keep in (("all lit cells", lit), (f"without the {int(cut.sum())} cut cells",
                                                  lit & ~cut)):
        e, _ = rms_error(v, ref, keep)
        floor = np.sqrt(np.mean((ref_err[keep] / ref[keep]) ** 2))
        print(f"cell RMS against the reference, {label}: {100 * e:.2f} % (the reference's own "
              f"noise: {100 * floor:.2f} %)")
    print()
    sys.stdout.flush()


def rms_error(values, ref, keep=None):
    """Per-channel RMS relative error over lit cells (ref luminance above DARK x mean), and
    only those where ``keep`` (E,) is true when given; also the count of dark cells."""
    lum = ref @ np.array([0.2126, 0.7152, 0.0722])
    lit = lum > DARK * lum.mean()
    m = lit if keep is None else lit & keep
    return float(np.sqrt(np.mean(((values[m] - ref[m]) / ref[m]) ** 2))), int((~lit).sum())


def cut_cells(scene, el, tracer, k: int = 32):
    """Cells that an occluder stands on (the blocks' footprints on the floor): of k x k points
    on the cell, some but not all see a back face along their normal (they lie inside a
    closed object). Cycles bakes such cells biased: its bake jitters each texel's sample
    over the central half of the texel only (Blender's bake differentials are half a texel),
    so a texel's lit sliver at a block's foot is missed or over-weighted."""
    from usdrad import mesh

    c = (np.arange(k) + 0.5) / k
    st = np.stack(np.meshgrid(c, c, indexing="ij"), -1).reshape(-1, 2)
    pts = mesh.evaluate(scene, el, st)
    x, n = pts.x.reshape(-1, 3), pts.normal.reshape(-1, 3)
    p = np.repeat(el.patch, st.shape[0])
    tri, _ = tracer.intersect(x + tracer.offsets_at(p, n)[:, None] * n, n)
    back = (tri >= 0) & (np.einsum("ij,ij->i", n, tracer.normal[np.maximum(tri, 0)]) > 0)
    frac = back.reshape(len(el), -1).mean(axis=1)
    return (frac > 0) & (frac < 1)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--stage", default=STAGE)
    ap.add_argument("--level", type=int, default=4)
    ap.add_argument("--samples", type=int, nargs="+", default=[64, 256],
                    help="usdrad --samples per cell")
    ap.add_argument("--mitsuba-samples", type=int, nargs="+", default=[256, 1024])
    ap.add_argument("--ref-samples", type=int, default=1 << 15)
    ap.add_argument("--ref-cache", default=None)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--variant", default="llvm_ad_rgb")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--methods", nargs="+", default=["auto", "pathtrace"],
                    help="usdrad methods to time (pathtrace is the default)")
    ap.add_argument("--blender-python", default=os.environ.get("USDRAD_BLENDER_PYTHON"),
                    help="a Python with bpy for the Cycles bake (default $USDRAD_BLENDER_PYTHON)")
    ap.add_argument("--cycles-samples", type=int, nargs="+", default=[128, 512],
                    help="Cycles samples per texel")
    ap.add_argument("--cycles-pixels", type=int, default=4, help="texels per element side")
    ap.add_argument("--cycles-check", type=int, default=0, metavar="SPP",
                    help="first check Cycles' scale: one bake at SPP against the reference")
    ap.add_argument("--cycles-shifts", action="store_true",
                    help="each Cycles bake as four of a quarter of the samples, UVs moved by "
                         "+-1/4 texel (covers whole texels; see cut_cells)")
    ap.add_argument("--allocations", nargs="+", default=[None],
                    help="usdrad --allocation of each timed method (default: its default; "
                    "several: each one, interleaved)")
    ap.add_argument("--exact-lights", choices=["default", "off", "on", "both"], default="default",
                    help="usdrad's exact-light sampling (both: off and on, interleaved)")
    ap.add_argument("--no-mitsuba", action="store_true")
    ap.add_argument("--whole", action="store_true",
                    help="also time usdrad baking the whole box, its wall time scaled to the "
                         "scored cells (seconds x 1024 / all elements)")
    args = ap.parse_args(argv)
    from usdrad import mesh
    from usdrad.trace import Engine
    from usdrad.usd.read import read_stage

    tmp = tempfile.mkdtemp()
    stage = wrapper_stage(args.stage, CELLS, tmp)
    print(f"# usdrad against Mitsuba and Cycles on the {', '.join(CELLS)} cells at level {args.level}\n")
    print(load() + "\n")
    ref, ref_err = reference(stage, args.level, args.ref_samples, args.threads, args.ref_cache)
    scene = read_stage(stage)
    engine = Engine.build(scene, 1)
    baked = np.flatnonzero([p.bake for p in scene.prims])
    el = mesh.uniform(scene, args.level, np.flatnonzero(np.isin(scene.prim, baked)))
    assert len(el) == ref.shape[0]
    if args.no_mitsuba:
        args.mitsuba_samples = []
        peers = "no Mitsuba"
    else:
        try:
            mi, dr = mitsuba_import(args.variant, args.threads)
        except Exception as exc:  # noqa: BLE001 - fall back to the scalar variant and say so
            print(f"{args.variant} failed ({exc}); falling back to scalar_rgb")
            args.variant = "scalar_rgb"
            mi, dr = mitsuba_import(args.variant, args.threads)
        ms = mitsuba_scene(mi, scene, engine.tracer, tmp)
        eps = 1e-4 * engine.scene.diagonal   # Mitsuba's probe rays start this far out
        peers = f"Mitsuba {mi.__version__} ({args.variant})"
    cy = start_cycles(args.blender_python, stage, scene, el, args.threads, args.cycles_pixels,
                      tmp)
    if cy is None:
        args.cycles_samples = []
    else:
        peers += (f"; Blender {cy.info['version']} Cycles bake, {args.cycles_pixels}x"
                  f"{args.cycles_pixels} texels per cell")
    print(f"{len(el)} cells; {peers}; {args.threads} threads each; reference median relative "
          f"stderr {100 * np.median(ref_err[ref > 0] / ref[ref > 0]):.2f} %\n")
    cut = cut_cells(scene, el, engine.tracer)
    if cy is not None and args.cycles_check:
        cycles_check(cy, args.cycles_check, scene, el, ref, ref_err, cut, args.cycles_shifts)
    # warm all: usdrad's kernels compile (and cache) in the first bake, DrJit per size;
    # Cycles' scene was synced and its BVH built by a first 1-sample bake
    exacts = {"default": [None], "off": [False], "on": [True],
              "both": [False, True]}[args.exact_lights]
    runs = [(m, a, x) for m in args.methods for a in args.allocations for x in exacts]
    for m, a, x in runs:
        usdrad_bake(stage, tmp, args.level, 64, 1, args.threads, method=m, allocation=a,
                    exact=x)
        if args.whole:
            usdrad_whole(args.stage, CELLS, el, tmp, args.level, 64, 1, args.threads, method=m,
                         allocation=a, exact=x)
    for n in args.mitsuba_samples:
        mitsuba_run(mi, dr, ms, scene, el, eps, n, 1)
    rows = []
    for rep in range(args.repeats):   # interleaved: each repeat runs everything once
        for m, a, x in runs:
            for n in args.samples:
                v, _, t, r = usdrad_bake(stage, tmp, args.level, n, 1000 * rep + n,
                                         args.threads, method=m, allocation=a, exact=x)
                e, dark = rms_error(v, ref)
                who = f"usdrad {m}" + (f" {a}" if a else "") + (
                    "" if x is None else " exact" if x else " area")
                note = r.provenance.get("autoChoice", m)
                if r.provenance.get("allocation"):
                    note += f", {r.provenance['allocation']}"
                rows.append((who, n, t, e, note, rms_error(v, ref, ~cut)[0]))
                if args.whole:
                    v, t, r = usdrad_whole(args.stage, CELLS, el, tmp, args.level, n,
                                           1000 * rep + n, args.threads, method=m,
                                           allocation=a, exact=x)
                    rows.append((f"{who} whole", n, t, rms_error(v, ref)[0],
                                 note + ", whole box, time scaled", rms_error(v, ref, ~cut)[0]))
        for n in args.mitsuba_samples:
            v, _, t = mitsuba_run(mi, dr, ms, scene, el, eps, n, 1000 * rep + n + 7)
            e, dark = rms_error(v, ref)
            rows.append(("Mitsuba", n, t, e, args.variant, rms_error(v, ref, ~cut)[0]))
        for n in args.cycles_samples:
            v, t = cy.bake(n, 1000 * rep + n + 13, args.cycles_shifts)
            e, dark = rms_error(v, ref)
            rows.append(("Cycles", n, t * len(el) / len(v), e,
                         "4 shifted bake calls" if args.cycles_shifts else "bake call",
                         rms_error(v, ref, ~cut)[0]))
        for r in rows[-(len(rows) // (rep + 1)):]:     # progress, on stderr
            print(f"repeat {rep + 1}: {r[0]} {r[1]}: {r[2]:.2f} s, RMS {100 * r[3]:.2f} % "
                  f"({100 * r[5]:.2f} % clear); {load()}", file=sys.stderr, flush=True)
        sys.stdout.flush()
    print(f"{dark} dark cells left out; 'clear': also without the {int(cut.sum())} cells a "
          f"block stands on; {load()}\n")
    print("| who | samples | wall s (median) | RMS error | time to 1 % (s) | RMS, clear cells "
          "| time to 1 %, clear (s) | note |\n|---|---:|---:|---:|---:|---:|---:|---|")
    best, best_clear = {}, {}
    for who, n in dict.fromkeys((r[0], r[1]) for r in rows):
        sel = [r for r in rows if r[0] == who and r[1] == n]
        t = float(np.median([r[2] for r in sel]))
        e = float(np.sqrt(np.mean([r[3] ** 2 for r in sel])))
        ec = float(np.sqrt(np.mean([r[5] ** 2 for r in sel])))
        t1 = float(np.median([r[2] * (r[3] / 0.01) ** 2 for r in sel]))
        tc = float(np.median([r[2] * (r[5] / 0.01) ** 2 for r in sel]))
        best[who] = min(best.get(who, np.inf), t1)
        best_clear[who] = min(best_clear.get(who, np.inf), tc)
        print(f"| {who} | {n} | {t:.2f} | {100 * e:.2f} % | {t1:.1f} | {100 * ec:.2f} % | "
              f"{tc:.1f} | {sel[0][4]} |")
    for label, b in (("all lit cells", best), ("clear cells", best_clear)):
        print(f"\ntime to 1 % RMS ({label}), best sample count each: " + ", ".join(
            f"{k} {v:.1f} s" for k, v in b.items()))
        for peer in ("Mitsuba", "Cycles"):
            if peer in b:
                print(", ".join(f"{peer} / {k} = {b[peer] / v:.2f}" for k, v in b.items()
                                if k.startswith("usdrad")))
    print(f"\n{load()} at the end")
    if cy is not None:
        cy.close()
    engine.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
