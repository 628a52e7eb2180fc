"""The bake: stage -> scene -> elements -> radiosity samples -> projection -> delta layer."""

from __future__ import annotations

import functools
import os
import time as _time
from collections import deque
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field, replace

import numpy as np

from . import __version__, mesh, project, refine
from .errors import UsdradError
from .estimate import Engine, compiled_kernels, element_streams, radiosity_at, sample_streams
from .lights import LUMA
from .sampling import combine, grid_shape, stratified_square, vertex_uniforms
from .scene import Scene

#: Paths traced per chunk of elements (bounded memory whatever the mesh size; small enough
#: that chunks balance across threads).
PATHS_PER_CHUNK = 1 << 15
#: Path vertices whose emitter and bounce samples are stratified over an element's samples
#: (Cornell box, level 2 x 1024: variance / 1.5 with the first vertex; deeper ones add
#: nothing measurable and cost time).
STRATIFIED_DEPTHS = 1
#: Working memory a bake needs per element, all buffers together (measured, rounded up).
BYTES_PER_ELEMENT = 1400


@dataclass
class BakeResult:
    """Everything a bake produced.

    Attributes
    ----------
    output : str or None
        The layer written (None when ``write=False``).
    scene, elements, vertices : the inputs to the projection
    field : project.Field
        Coefficients and standard errors.
    rays : int
    seconds : float
    settings : dict
    """

    output: str | None
    scene: Scene
    elements: mesh.Elements
    vertices: mesh.VertexTable
    field: project.Field
    rays: int
    seconds: float
    settings: dict
    warnings: list[str] = field(default_factory=list)
    parts: list = field(default_factory=list)
    refinement: object = None

    @property
    def n_elements(self) -> int:
        return len(self.elements)

    @property
    def rays_per_second(self) -> float:
        return self.rays / max(self.seconds, 1e-9)

    @property
    def mean_relative_stderr(self) -> float:
        """Mean of stderr / value over coefficients with a positive luminance value."""
        lum = self.field.values @ LUMA
        err = self.field.stderr @ LUMA
        ok = lum > 1e-12 * max(float(lum.max(initial=0)), 1e-300)
        return float(np.mean(err[ok] / lum[ok])) if np.any(ok) else float("nan")

    def summary(self) -> str:
        return (f"{self.n_elements} elements, {self.rays:,} rays, "
                f"{self.rays_per_second / 1e6:.2f} M rays/s, {self.seconds:.2f} s wall, "
                f"mean relative stderr {100 * self.mean_relative_stderr:.2f} %")


def default_output(stage_path: str, ext: str = ".usda") -> str:
    stem = os.path.splitext(stage_path)[0]
    return stem + ".radiosity" + ext


def _available_memory() -> int:
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    return 8 << 30


def check_memory(n_elements: int, samples: int, stage_path: str) -> None:
    """Refuse, before allocating, a mesh whose buffers would not fit in memory."""
    need = n_elements * BYTES_PER_ELEMENT + PATHS_PER_CHUNK * 600
    have = _available_memory()
    if need > 0.8 * have:
        raise UsdradError(
            f"{n_elements:,} elements would need about {need / 2**30:.1f} GiB but only "
            f"{have / 2**30:.1f} GiB is available; lower --level", file=stage_path)


def _progress_bar(total: int, enabled: bool | None, desc: str):
    from tqdm import tqdm

    # disable=None lets tqdm decide (on when stderr is a terminal)
    return tqdm(total=total, unit="path", unit_scale=True, desc=desc,
                disable=None if enabled is None else not enabled, leave=False)


def make_projector(scene: Scene, el: mesh.Elements, vt: mesh.VertexTable, basis: str):
    """The projector for a basis name (anything with ``add(rows, st, w, values)`` and
    ``finish() -> Field``)."""
    if basis == "constant":
        return project.ConstantProjector(scene, el)
    if basis == "bilinear":
        return project.BilinearProjector(scene, el, vt)
    from . import bases

    return bases.make_projector(scene, el, vt, basis)   # legendre:K, haar[:EPS]


def sample_chunk(engine: Engine, sub: mesh.Elements, streams: np.ndarray, n: int,
                 estimator=None, progress=None):
    """Samples of one chunk of elements, a function of their streams alone.

    Parameters
    ----------
    sub : mesh.Elements
        ``e`` elements.
    streams : (e,) uint64
        Their random streams (:func:`~usdrad.estimate.element_streams`).
    n : int
        Samples per element.

    Returns
    -------
    st : (e, n, 2) float64
        Reference points.
    w : (e, n) float64
        Area weights.
    b : (e, n, 3) float64
        One-sample estimates of B (``estimator``, default path tracing).
    """
    scene = engine.scene
    st, x, normal, jac, paths = sample_points(scene, sub, streams, n)
    w = mesh.reference_area(scene, sub)[:, None] * jac / n
    args = (engine, x.reshape(-1, 3), normal.reshape(-1, 3), np.repeat(sub.patch, n),
            paths.ravel())
    if estimator is None or estimator is radiosity_at:
        # path tracing: the first vertices' light and bounce samples stratified per element
        strat = stratified_uniforms(streams, n)
        b = radiosity_at(*args, progress=progress, strat=strat.reshape(len(sub) * n, -1, 5))
    else:
        b = estimator(*args, progress=progress)
    return st, w, b.reshape(len(sub), n, 3)


def stratified_uniforms(streams: np.ndarray, n: int) -> np.ndarray:
    """:func:`usdrad.sampling.vertex_uniforms` for ``STRATIFIED_DEPTHS`` vertices (compiled
    where available): (e, n, STRATIFIED_DEPTHS, 5)."""
    kernels = compiled_kernels()
    if kernels is None:
        return vertex_uniforms(streams, n, STRATIFIED_DEPTHS)
    out = np.empty((streams.shape[0], n, STRATIFIED_DEPTHS, 5))
    kernels.vertex_uniforms(np.ascontiguousarray(streams, dtype=np.uint64), n, out)
    return out


def chunk_result(engine: Engine, sub: mesh.Elements, streams: np.ndarray, n: int,
                 estimator=None, progress=None, basis: str = "constant"):
    """:func:`sample_chunk`, reduced where the basis allows: ``("partial", p)`` for the
    projector's ``add_partial`` (:func:`usdrad.project.chunk_partial`), else
    ``("samples", (st, w, b))`` for its ``add``."""
    st, w, b = sample_chunk(engine, sub, streams, n, estimator, progress)
    part = project.chunk_partial(basis, engine.scene, sub, st, w, b)
    return ("samples", (st, w, b)) if part is None else ("partial", part)


def sample_points(scene: Scene, sub: mesh.Elements, streams: np.ndarray, n: int):
    """Stratified points on elements and their path streams.

    Returns ``st`` (e, n, 2) reference points, ``x``, ``normal`` (e, n, 3), ``jac`` (e, n)
    and ``paths`` (e, n) uint64; compiled where numba is available, the same numbers either way.
    """
    kernels = compiled_kernels()
    if kernels is None:
        st = mesh.reference_samples(scene, sub, stratified_square(streams, n))
        pts = mesh.evaluate(scene, sub, st)
        return st, pts.x, pts.normal, pts.jac, sample_streams(streams, n)
    e = len(sub)
    st, x, normal = np.empty((e, n, 2)), np.empty((e, n, 3)), np.empty((e, n, 3))
    jac, paths = np.empty((e, n)), np.empty((e, n), np.uint64)
    kernels.element_samples(n, grid_shape(n), np.ascontiguousarray(streams, dtype=np.uint64),
                            np.ascontiguousarray(sub.patch), np.ascontiguousarray(sub.uvi),
                            mesh.RES, np.ascontiguousarray(scene.kind, dtype=np.int64),
                            np.ascontiguousarray(scene.corners, dtype=np.float64),
                            np.ascontiguousarray(scene.sign, dtype=np.float64),
                            st, x, normal, jac, paths)
    return st, x, normal, jac, paths


def estimate_field(engine: Engine, el: mesh.Elements, vt: mesh.VertexTable | None, basis: str,
                   samples, seed: int, bar=None, estimator=None,
                   executor=None) -> project.Field:
    """Monte Carlo estimate of the radiosity projected onto ``basis``.

    ``samples`` is one count for every element or (E,) counts per element (per-prim
    settings, area-aware budgets). ``estimator(engine, x, normal, patch, stream, progress)``
    returns one-sample estimates of B at points (default: :func:`~usdrad.estimate.radiosity_at`,
    full path tracing); other methods (final gather) plug in here and reuse the sampling and
    projection unchanged. ``executor(engine, chunks, estimator, progress, basis)``, given an
    iterable of ``(n, sub, streams)``, yields :func:`chunk_result`'s results in the same order,
    computed elsewhere (:mod:`usdrad.distributed`); the projection's sums stay here, in chunk
    order, so the result is bit-identical to the default in-process loop.
    """
    scene = engine.scene
    estimator = estimator or radiosity_at
    progress = bar.update if bar is not None else None
    per_el = np.broadcast_to(np.asarray(samples, dtype=np.int64), (len(el),))
    if basis == "bilinear-nodal":
        if executor is not None:
            raise UsdradError("bilinear-nodal bakes are not distributed; use constant or bilinear")
        x, nrm, patch = project.nodal_targets(scene, el, vt)
        keys = vt.keys
        vs = combine(combine(combine(np.full(vt.n, seed, np.uint64), keys["group"]),
                             keys["type"] * 7919 + keys["a"]), keys["b"] * 104729 + keys["c"])
        per_v = per_el[vt.home_element]
        mean, err = np.zeros((vt.n, 3)), np.zeros((vt.n, 3))
        for n in np.unique(per_v):
            idx = np.flatnonzero(per_v == n)
            step = max(1, PATHS_PER_CHUNK // int(n))
            for lo in range(0, idx.size, step):
                rows = idx[lo:lo + step]
                streams = sample_streams(vs[rows], int(n)).ravel()
                b = estimator(engine, np.repeat(x[rows], n, 0), np.repeat(nrm[rows], n, 0),
                              np.repeat(patch[rows], n), streams, progress=progress)
                f = project.field_from_nodal(b.reshape(rows.size, int(n), 3))
                mean[rows], err[rows] = f.values, f.stderr
        if vt.hanging.size:
            c = vt.constraint_matrix()
            free = np.setdiff1d(np.arange(vt.n), vt.hanging)
            mean, err = c @ mean[free], np.sqrt(c @ err[free] ** 2)
        return project.Field(mean, err, "vertex")
    proj = make_projector(scene, el, vt, basis)
    streams = element_streams(seed, el.patch, el.code)
    chunks = []
    for n in np.unique(per_el):
        idx = np.flatnonzero(per_el == n)
        step = max(1, PATHS_PER_CHUNK // int(n))
        chunks += [(int(n), idx[lo:lo + step]) for lo in range(0, idx.size, step)]
    work = ((n, el.take(rows), streams[rows]) for n, rows in chunks)
    if executor is None:
        done = _in_threads(engine, work, len(chunks), estimator, progress, basis)
    else:
        done = executor(engine, work, estimator, progress, basis)
    for (_, rows), (kind, data) in zip(chunks, done):
        if kind == "partial":
            proj.add_partial(rows, data)
        else:
            proj.add(rows, *data)
    return proj.finish()


def _in_threads(engine: Engine, chunks, count: int, estimator, progress, basis: str):
    """:func:`chunk_result` of each of ``count`` ``(n, sub, streams)`` in order, whole
    chunks (points, paths, reduction) on ``engine.threads`` threads, a bounded number in
    flight."""
    if engine.threads <= 1 or count <= 1:
        for n, sub, streams in chunks:
            yield chunk_result(engine, sub, streams, n, estimator, progress, basis)
        return
    single = replace(engine, threads=1)
    with ThreadPoolExecutor(engine.threads) as pool:
        ahead = deque()
        for n, sub, streams in chunks:
            ahead.append(pool.submit(chunk_result, single, sub, streams, n, estimator,
                                     progress, basis))
            if len(ahead) > 2 * engine.threads:
                yield ahead.popleft().result()
        while ahead:
            yield ahead.popleft().result()


def estimate(engine: Engine, el: mesh.Elements, vt: mesh.VertexTable, *, method: str,
             basis: str, samples: int, seed: int, bar=None, **options) -> project.Field:
    """Dispatch on the method: ``pathtrace`` (per-sample path tracing, projected),
    ``gather`` (:mod:`usdrad.gather`), ``galerkin`` (:mod:`usdrad.galerkin`).

    Options for every method: ``clamp`` (non-negative at evaluation, :func:`bases.clamp_field`)
    and ``allocation`` (:mod:`usdrad.allocation`); ``executor`` (``pathtrace`` only) computes
    the samples elsewhere (:func:`estimate_field`, :mod:`usdrad.distributed`); the rest go to
    the method.
    """
    from . import allocation, bases, galerkin, gather

    check_method(method, basis)
    clamp = bool(options.pop("clamp", False))
    alloc = options.pop("allocation", "element")
    executor = options.pop("executor", None)
    if executor is not None and method != "pathtrace":
        raise UsdradError(f"distributed bakes run --method pathtrace, not {method!r}")
    samples = allocation.sample_counts(engine.scene, el, samples, alloc) \
        if alloc != "element" else samples
    if method == "pathtrace":
        if options:
            raise UsdradError(f"pathtrace takes no option {sorted(options)[0]!r}")
        fld = estimate_field(engine, el, vt, basis, samples, seed, bar, executor=executor)
    elif method == "gather":
        fld = gather.estimate(engine, el, vt, basis=basis, samples=samples, seed=seed, bar=bar,
                              clamp=clamp, **options)
    else:
        fld = galerkin.estimate(engine, el, vt, basis=basis, samples=samples, seed=seed,
                                bar=bar, **options)
    if alloc != "element":
        fld.info = dict(getattr(fld, "info", {}), allocation=alloc,
                        samplesMin=int(np.min(samples)), samplesMax=int(np.max(samples)))
    return bases.clamp_field(fld) if clamp else fld


METHODS = ("pathtrace", "gather", "galerkin")


def check_method(method: str, basis: str) -> None:
    """Refuse an unknown method or basis name before any work."""
    from . import bases

    if method not in METHODS:
        raise UsdradError(f"unknown method {method!r} ({', '.join(METHODS)})")
    bases.parse(basis)


def bake(stage_path: str, output: str | None = None, *, method: str = "pathtrace",
         basis: str = "constant", level: int | str = "auto", samples: int = 256, seed: int = 0,
         threads: int | None = None, time: float | None = None, progress: bool | None = None,
         write: bool = True, validate: bool = True, preview: bool = False,
         adaptive: bool = False, tolerance: float = 0.05, min_level: int = 1,
         max_level: int = 6, max_elements: int | None = None, norm: str = "local",
         max_samples_factor: int = 8,
         expand_instancers: bool = False, **options) -> BakeResult:
    """Bake diffuse global illumination into a delta layer over ``stage_path``.

    Parameters
    ----------
    stage_path : str
        Input stage (never modified).
    output : str, optional
        Layer to write (``.usda``/``.usdc``); default ``<stem>.radiosity.usda`` beside the input.
    method : {"pathtrace", "gather", "galerkin"}
        ``pathtrace``: path-traced B at stratified points, projected onto the basis;
        ``gather``: one bounce over a coarse path-traced solution (``coarse_level=``);
        ``galerkin``: transport matrix by cosine rays, solved iteratively (``solver=``, ``tol=``).
    basis : str
        ``constant``, ``bilinear``, ``bilinear-nodal``, ``legendre:K`` (K = 0..3), ``haar[:EPS]``.
    level : int or "auto"
        Uniform quadtree depth, 4**level elements per patch; ``"auto"`` (default) picks each
        patch's depth so elements are about 1/32 of the scene diagonal across
        (:func:`auto_levels`).
    samples : int
        Samples per element (per vertex for ``bilinear-nodal``).
    seed : int
        Random seed; the same seed gives bit-identical results for any ``threads``.
    threads : int, optional
        Worker threads (default: all cores).
    time : float, optional
        Time code to bake at (default: the stage's default time).
    progress : bool, optional
        Progress bar on stderr (default: when stderr is a terminal).
    write, validate, preview : bool
        Write the layer; run UsdValidation on ``[bake, input]``; add a preview-material variant.
    expand_instancers : bool
        Bake PointInstancer instances as geometry (default: they are occluders only).
    adaptive : bool
        Refine each quadtree where the radiosity asks for it (see :mod:`usdrad.refine`)
        instead of to a uniform ``level``; ``samples`` then counts samples per probed child.
    tolerance, min_level, max_level, max_elements, norm, max_samples_factor
        Adaptive settings: relative error to reach (against the ``norm``: ``local`` radiosity
        or the scene ``mean``), level bounds, a budget on elements, and how many times
        ``samples`` an undecided element may be re-probed with (doubling each time).
    **options
        Passed through to :func:`estimate`: ``clamp`` (bool), ``allocation`` (``element``,
        ``area``, ``area-aware``) and the method's own settings.
    """
    from . import usdread, usdwrite

    t0 = _time.perf_counter()
    if samples < 1:
        raise UsdradError("--samples must be at least 1")
    check_method(method, basis)
    if options.get("executor") is not None and method != "pathtrace":
        raise UsdradError(f"distributed bakes (--workers, --scheduler) run --method pathtrace, "
                          f"not {method!r}")
    if level != "auto" and not (isinstance(level, (int, np.integer))
                                and 0 <= level <= mesh.MAX_LEVEL):
        raise UsdradError(f"--level must be 'auto' or lie in 0..{mesh.MAX_LEVEL}")
    output = output or default_output(stage_path)
    if write:
        if os.path.splitext(output)[1] not in (".usda", ".usdc", ".usd"):
            raise UsdradError("output must end in .usda, .usdc or .usd", file=output)
        if os.path.exists(stage_path) and os.path.exists(output) and \
                os.path.samefile(stage_path, output):
            raise UsdradError("output would overwrite the input stage", file=output)
        usdwrite.check_output_dir(output)   # fail before baking, not after
    scene = usdread.read_stage(stage_path, time=time, expand_instancers=expand_instancers)
    plan = BakePlan.build(scene, basis=basis, level=level, samples=samples,
                          adaptive=adaptive, min_level=min_level, max_level=max_level,
                          tolerance=tolerance)
    check_memory(plan.element_bound(max_elements), int(plan.samples.max(initial=1)), stage_path)
    threads = threads or os.cpu_count() or 1
    engine = Engine.build(scene, threads)
    bar = _progress_bar(None if adaptive else plan.path_count(), progress, "bake")
    report = None
    parts = []
    try:
        if adaptive:
            el, probe_field, report = refine.adaptive(
                engine, plan.patches, samples=plan.samples, tolerance=plan.tolerance,
                min_level=plan.min_level, max_level=plan.max_level, max_elements=max_elements,
                seed=seed, norm=norm, bar=bar, estimate_field=estimate_field if
                options.get("executor") is None else functools.partial(
                    estimate_field, executor=options["executor"]),
                max_samples=plan.samples * max_samples_factor)
        else:
            el = mesh.uniform(scene, plan.level, plan.patches)
        for b in plan.bases():
            rows = np.flatnonzero(plan.basis[el.patch] == b)
            sub = el.take(rows)
            if adaptive and b != "constant":
                sub = mesh.balance(scene, sub)   # continuous bases want 2:1 trees
            vt = mesh.vertices(scene, sub)
            if adaptive and b == "constant" and method == "pathtrace":
                fld = project.Field(probe_field.values[rows], probe_field.stderr[rows], "uniform")
            else:
                n = plan.samples[sub.patch]
                fld = estimate(engine, sub, vt, method=method, basis=b, seed=seed, bar=bar,
                               samples=int(n[0]) if np.all(n == n[0]) else n, **options)
            parts.append(BakePart(b, sub, vt, fld))
    finally:
        bar.close()
        engine.close()
    seconds = _time.perf_counter() - t0
    n_el = sum(len(p.elements) for p in parts)
    settings = dict(version=__version__, source=os.path.abspath(stage_path), basis=basis,
                    level=level, samples=samples, seed=seed, timeCode=time if time is not None
                    else "default", method=method, elements=n_el,
                    vertices=sum(p.vertices.n for p in parts),
                    elementsMaxLevel=max(int(p.elements.level.max(initial=0)) for p in parts),
                    rays=engine.tracer.rays, threads=threads, preview=bool(preview),
                    expandInstancers=bool(expand_instancers), adaptive=bool(adaptive))
    if adaptive:
        settings.update(tolerance=tolerance, minLevel=min_level, maxLevel=max_level, norm=norm,
                        maxElements=max_elements, maxSamplesFactor=max_samples_factor,
                        refinement=report.line())
    if len(parts) > 1:
        settings["bases"] = ", ".join(p.basis for p in parts)
    for p in parts:   # method reports: solver iterations and residual, coarse pass, ...
        settings.update(getattr(p.field, "info", {}))
    if options.get("clamp"):
        settings["clamp"] = True
    first = parts[0]
    result = BakeResult(output if write else None, scene, first.elements, first.vertices,
                        first.field, engine.tracer.rays, seconds, settings,
                        list(scene.warnings), parts=parts, refinement=report)
    if write:
        settings["wallSeconds"] = round(seconds, 3)
        settings["meanRelativeStderr"] = result.mean_relative_stderr
        settings["sourceHash"] = file_hash(stage_path)
        outs = [o for p in parts for o in usdwrite.prim_outputs(
            scene, p.elements, p.vertices, p.field.values, p.field.stderr, p.field.interpolation,
            extra=getattr(p.field, "extra", None))]
        check = (lambda tmp: _check_valid(tmp, stage_path, output)) if validate else None
        usdwrite.write_bake(stage_path, output, scene, outs, settings, time, preview=preview,
                            check=check)
        result.seconds = _time.perf_counter() - t0
    return result


#: ``--level auto`` aims at elements this fraction of the scene diagonal across.
AUTO_ELEMENT_SIZE = 1.0 / 32.0
AUTO_MAX_LEVEL = 6


def auto_levels(scene: Scene) -> np.ndarray:
    """Per-patch depth giving elements about ``AUTO_ELEMENT_SIZE`` of the scene across: (P,).

    Big walls get deep trees, small faces of dense meshes stay whole (level 0), so the
    default mesh follows the scene's scale instead of multiplying every face by 4^L.
    """
    side = np.sqrt(mesh.areas(scene, mesh.roots(scene)))
    target = AUTO_ELEMENT_SIZE * scene.diagonal
    with np.errstate(divide="ignore"):
        lv = np.round(np.log2(np.maximum(side, 1e-300) / target))
    return np.clip(lv, 0, AUTO_MAX_LEVEL).astype(np.int64)


@dataclass
class BakePart:
    """One basis' share of a bake (prims may choose their basis through RadiosityAPI)."""

    basis: str
    elements: mesh.Elements
    vertices: mesh.VertexTable
    field: project.Field


@dataclass
class BakePlan:
    """Per-patch settings: command-line defaults overridden per prim by RadiosityAPI.

    Attributes
    ----------
    patches : (k,) int64   patches that get elements (baked prims only)
    basis : (P,) object   basis name per patch
    samples, level, min_level, max_level : (P,) int64
    tolerance : (P,) float64
    """

    patches: np.ndarray
    basis: np.ndarray
    samples: np.ndarray
    level: np.ndarray
    min_level: np.ndarray
    max_level: np.ndarray
    tolerance: np.ndarray

    @classmethod
    def build(cls, scene: Scene, *, basis: str, level: int | str, samples: int, adaptive: bool,
              min_level: int, max_level: int, tolerance: float) -> BakePlan:
        def per_prim(key, default):
            return np.array([p.settings.get(key, default) for p in scene.prims], dtype=object)

        prim = scene.prim
        baked = np.array([p.bake for p in scene.prims], bool)[prim]
        smp = per_prim("samples", samples).astype(np.int64)[prim]
        lo = per_prim("min_level", min_level if adaptive else 0).astype(np.int64)[prim]
        hi = per_prim("max_level", max_level if adaptive else mesh.MAX_LEVEL).astype(np.int64)[prim]
        tol = per_prim("tolerance", tolerance).astype(np.float64)[prim]
        bas = per_prim("basis", basis)[prim].astype(str)
        for name, arr in (("samples", smp), ("minLevel", lo), ("maxLevel", hi)):
            if np.any(arr < (1 if name == "samples" else 0)) or np.any(arr > (
                    1 << 20 if name == "samples" else mesh.MAX_LEVEL)):
                bad = scene.prims[int(prim[np.argmax((arr < 0) | (arr > mesh.MAX_LEVEL))])].path
                raise UsdradError(f"usdrad:{name} out of range", file=scene.source, prim=bad)
        if np.any(lo > hi):
            bad = scene.prims[int(prim[np.argmax(lo > hi)])].path
            raise UsdradError("minLevel exceeds maxLevel", file=scene.source, prim=bad)
        depth = auto_levels(scene) if level == "auto" else level
        return cls(np.flatnonzero(baked), bas, smp, np.clip(depth, lo, hi), lo, hi, tol)

    def bases(self) -> list[str]:
        return sorted(set(self.basis[self.patches].tolist()))

    def element_bound(self, max_elements: int | None) -> int:
        n = int(np.sum(4 ** self.level[self.patches].astype(np.float64)))
        return min(n, max_elements) if max_elements else n

    def path_count(self) -> int:
        lv = self.level[self.patches].astype(np.float64)
        return int(np.sum(4**lv * self.samples[self.patches]))


def _check_valid(tmp: str, source: str, output: str) -> None:
    from . import usdwrite

    errors = usdwrite.validate(tmp, source)
    if errors:
        more = f" (and {len(errors) - 1} more)" if len(errors) > 1 else ""
        raise UsdradError(f"UsdValidation failed on the bake: {errors[0]}{more}", file=output)


def file_hash(path: str) -> str:
    import hashlib

    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()
