"""Bakes past one process: chunks of elements traced on a Dask distributed cluster.

The client keeps everything but the tracing: it plans the chunks of elements exactly as a
single-process bake does (:func:`usdrad.methods.pathtrace.sampled_field`), sends each chunk's elements
and random streams to a worker, and projects the returned samples in chunk order. Randomness
is a function of (seed, element, sample) alone, and a worker computes a chunk with the same
code as the client would, so the coefficients are bit-identical to a single-process bake with
the same seed (on workers with the same numpy and embreex builds as the client).

Each worker process loads the stage and builds its :class:`~usdrad.trace.Engine` (the BVH)
once per stage and settings, cached at module level, and then traces one chunk at a time on
all its threads. The stage path must be readable on the workers (a shared file system); a
worker refuses a root layer whose bytes differ from the client's.

    from usdrad import distributed
    res = distributed.bake("scene.usda", workers=2)              # local cluster, 2 processes
    res = distributed.bake("scene.usda", scheduler="tcp://host:8786")

``dask[distributed]`` is the optional extra ``usdrad[dask]``.
"""

from __future__ import annotations

import collections
import os
import threading
from contextlib import contextmanager
from dataclasses import dataclass

from . import bases, methods
from .bake import BakeResult, bake_time, check_arguments
from .bake import bake as local_bake
from .errors import UsdradError
from .files import file_hash
from .methods.pathtrace import chunk_result
from .settings import BakeSettings
from .trace import Engine, radiosity_at
from .usd.read import read_stage

#: Tasks in flight per worker thread: enough to hide a round trip, few enough to bound memory.
IN_FLIGHT_PER_THREAD = 2
#: Paths per Dask task: consecutive chunks travel together, so a task's few milliseconds of
#: scheduling stay small against its tracing (the chunks themselves, and so the arithmetic,
#: are those of a single-process bake).
PATHS_PER_TASK = 1 << 18
#: Engines kept per worker process (older ones are closed).
CACHE_SIZE = 2

_cache: collections.OrderedDict = collections.OrderedDict()
_cache_lock = threading.Lock()
_builds = [0]   # engines this process has built (a check that the cache works)
_tuned = [False]


def _import_distributed():
    try:
        import distributed
    except ImportError as exc:
        raise UsdradError("--workers and --scheduler need Dask: pip install 'usdrad[dask]'") from exc
    return distributed


@dataclass(frozen=True)
class StageRecipe:
    """What a worker needs to rebuild the client's Engine: the cache key.

    Attributes
    ----------
    stage : str
        Absolute path of the root layer.
    source_hash : str
        SHA-256 of the root layer's bytes on the client.
    time : float or None
    expand_instancers : bool
    exact_lights : bool
        The engine's emitter sampling (:meth:`usdrad.trace.Engine.build`'s ``exact``).
    threads : int or None
        Tracing threads per worker process (None: the worker's own thread count).
    """

    stage: str
    source_hash: str
    time: float | None
    expand_instancers: bool
    threads: int | None
    exact_lights: bool


class _Cached:
    """A worker's engine and the lock that runs one chunk at a time on it."""

    def __init__(self, engine):
        self.engine = engine
        self.lock = threading.Lock()


def _tune_malloc() -> bool:
    """Undo what Dask's ``MALLOC_TRIM_THRESHOLD_`` does to numpy-heavy work, once per process.

    Dask's nanny starts workers with ``MALLOC_TRIM_THRESHOLD_=65536``; any such variable turns
    off glibc's dynamic mmap threshold, so every temporary array above 128 KiB is a fresh
    mmap (page faults on every touch): a chunk then takes about twice the CPU time (measured
    on the Cornell box). Raising the mmap and trim thresholds in the worker restores heap
    reuse. Returns whether it changed anything (only on glibc, only when the variable is set).
    """
    if not os.environ.get("MALLOC_TRIM_THRESHOLD_") or _tuned[0]:
        return False
    _tuned[0] = True
    try:
        import ctypes

        libc = ctypes.CDLL("libc.so.6")
        m_trim_threshold, m_mmap_threshold = -1, -3
        ok = libc.mallopt(m_mmap_threshold, 32 << 20) == 1   # glibc's maximum
        return bool(libc.mallopt(m_trim_threshold, 256 << 20) == 1 and ok)
    except (OSError, AttributeError):
        return False


def _worker_threads() -> int:
    try:
        from distributed import get_worker

        w = get_worker()
        return int(getattr(w, "nthreads", None) or w.state.nthreads)
    except (ImportError, ValueError, AttributeError):
        return 1


def worker_engine(recipe: StageRecipe) -> _Cached:
    """The engine for ``recipe`` in this process, loaded and built on first use."""
    with _cache_lock:
        hit = _cache.get(recipe)
        if hit is not None:
            _cache.move_to_end(recipe)
            return hit
        _tune_malloc()
        if not os.path.exists(recipe.stage):
            raise UsdradError("stage not found on this worker (workers need a shared file "
                              "system)", file=recipe.stage)
        if file_hash(recipe.stage) != recipe.source_hash:
            raise UsdradError("the stage on this worker differs from the client's",
                              file=recipe.stage)
        scene = read_stage(recipe.stage, time=recipe.time,
                           expand_instancers=recipe.expand_instancers)
        hit = _Cached(Engine.build(scene, recipe.threads or _worker_threads(),
                                   exact=recipe.exact_lights))
        _builds[0] += 1
        _cache[recipe] = hit
        while len(_cache) > CACHE_SIZE:
            _, old = _cache.popitem(last=False)
            with old.lock:   # not while a chunk still traces on it
                old.engine.close()
        return hit


def _engine_or_error(recipe: StageRecipe) -> _Cached:
    try:
        return worker_engine(recipe)
    except UsdradError as exc:   # pickling keeps only the message: fold the file into it
        raise UsdradError(str(exc)) from None


def _chunk_task(recipe: StageRecipe, items: list, estimator, basis: bases.Basis):
    """Worker side of consecutive chunks ``[(n, sub, streams), ...]``: each one's
    :func:`usdrad.methods.pathtrace.chunk_result` (reduced per element where the basis allows, so little
    travels back), and the rays they took."""
    cached = _engine_or_error(recipe)
    with cached.lock:   # exact ray counts; the engine's own threads do the parallel work
        r0 = cached.engine.tracer.rays
        out = [chunk_result(cached.engine, sub, streams, n, estimator, None, basis)
               for n, sub, streams in items]
        return out, cached.engine.tracer.rays - r0


def _warm(recipe: StageRecipe) -> int:
    """Build this worker's engine now (so the first chunk's time is tracing only)."""
    return len(_engine_or_error(recipe).engine.tracer.triangles)


def worker_builds() -> int:
    """Engines built in this process so far."""
    return _builds[0]


def worker_rays(recipe: StageRecipe) -> int:
    """Rays this worker process has traced for ``recipe`` (0 if it never built it)."""
    hit = _cache.get(recipe)
    return 0 if hit is None else int(hit.engine.tracer.rays)


class DaskExecutor:
    """The ``executor`` of :func:`usdrad.methods.pathtrace.sampled_field` on a Dask client.

    Parameters
    ----------
    client : distributed.Client
    recipe : StageRecipe
        The stage the client's bake reads, with the same settings.
    """

    def __init__(self, client, recipe: StageRecipe):
        self.client = client
        self.recipe = recipe

    def warm(self) -> None:
        """Load the stage and build the BVH on every worker now (in its task threads, so
        the worker's event loop stays responsive)."""
        futs = [self.client.submit(_warm, self.recipe, workers=[addr], allow_other_workers=False,
                                   pure=False) for addr in self.client.scheduler_info()["workers"]]
        self.client.gather(futs)

    def __call__(self, engine, chunks, estimator=None, progress=None, basis=bases.CONSTANT):
        """Yield :func:`usdrad.methods.pathtrace.chunk_result` for each ``(n, sub, streams)`` of
        ``chunks``, in order."""
        src = os.path.abspath(engine.scene.source) if engine.scene.source else None
        if src is not None and src != self.recipe.stage:
            raise UsdradError(f"executor is bound to {self.recipe.stage}", file=src)
        if estimator is radiosity_at:
            estimator = None   # the workers' own default; a closure would not travel
        threads = sum(self.client.nthreads().values()) or 1
        window = collections.deque()
        chunks = iter(chunks)

        def submit():
            items, paths = [], 0
            while paths < PATHS_PER_TASK:
                item = next(chunks, None)
                if item is None:
                    break
                items.append(item)
                paths += item[0] * len(item[1])
            if not items:
                return False
            window.append((paths, self.client.submit(
                _chunk_task, self.recipe, items, estimator, basis, pure=False)))
            return True

        while len(window) < IN_FLIGHT_PER_THREAD * threads and submit():
            pass
        try:
            while window:
                paths, fut = window.popleft()
                results, rays = fut.result()
                engine.tracer.rays += rays
                if progress is not None:
                    progress(paths)
                submit()
                yield from results
        finally:
            for _, fut in window:   # an error or an interrupt: drop the rest
                fut.cancel()


def recipe_for(stage_path: str, settings: BakeSettings | None = None,
               threads: int | None = None) -> StageRecipe:
    """The recipe of ``stage_path`` read and traced as ``settings`` (default: the defaults)
    ask: its time, instancers and emitter sampling."""
    if not os.path.exists(stage_path):
        raise UsdradError("no such file", file=stage_path)
    s = settings or BakeSettings()
    return StageRecipe(os.path.abspath(stage_path), file_hash(stage_path), s.time,
                       s.expand_instancers, threads, s.exact_lights)


@contextmanager
def cluster(scheduler: str | None = None, workers: int | None = None,
            threads_per_worker: int = 1):
    """A Dask client: connected to ``scheduler``, or on a new local cluster of ``workers``
    processes (loopback only) that is shut down on exit."""
    distributed = _import_distributed()
    if (scheduler is None) == (workers is None):
        raise UsdradError("give exactly one of --scheduler ADDRESS and --workers N")
    if scheduler is not None:
        try:
            client = distributed.Client(scheduler, timeout=30)
        except OSError as exc:
            raise UsdradError(f"cannot reach the Dask scheduler {scheduler}: {exc}") from exc
        try:
            yield client
        finally:
            client.close()
        return
    if workers < 1:
        raise UsdradError("--workers must be at least 1")
    with distributed.LocalCluster(n_workers=workers, threads_per_worker=threads_per_worker,
                                  processes=True, host="127.0.0.1", dashboard_address=":0",
                                  silence_logs=40) as lc, distributed.Client(lc) as client:
        yield client


def bake(stage_path: str, output: str | None = None, settings: BakeSettings | None = None, *,
         scheduler: str | None = None, workers: int | None = None, threads_per_worker: int = 1,
         write: bool = True, progress: bool | None = None, **keywords) -> BakeResult:
    """:func:`usdrad.bake` with the tracing on a Dask cluster.

    Parameters
    ----------
    scheduler : str, optional
        Address of a running scheduler (``tcp://host:8786``).
    workers : int, optional
        Start a local cluster of this many worker processes instead.
    threads_per_worker : int
        Threads of each local worker process (its tracing threads).
    settings, write, progress, **keywords
        As for :func:`usdrad.bake` (``method="pathtrace"``, or the default ``auto``, which
        path-traces when distributed; ``threads`` has no effect on the workers).
    """
    stage_path, output, settings, keywords = check_arguments(stage_path, output, settings,
                                                             keywords)
    settings = BakeSettings.from_keywords(settings, **keywords)
    methods.check(settings)
    if settings.method not in ("pathtrace", "auto"):   # auto: the workers path-trace
        raise UsdradError(f"distributed bakes (--workers, --scheduler) run --method pathtrace, "
                          f"not {settings.method!r}")
    # the workers read the stage at the time the bake chooses (an animated stage's start)
    settings = settings.replace(time=bake_time(stage_path, settings)[0])
    recipe = recipe_for(stage_path, settings)
    with cluster(scheduler, workers, threads_per_worker) as client:
        ex = DaskExecutor(client, recipe)
        ex.warm()
        return local_bake(stage_path, output, settings, write=write, progress=progress,
                          executor=ex)
