"""Shooting (``--method shoot``): particles from the emitters, the collision estimator of
random-walk radiosity.

Particles leave the emitters by power (:mod:`usdrad.trace.particles`); every front-face hit
deposits the reflected power ``rho(y) w`` it brings. For a basis ``phi_i`` with Gram matrix
G the deposits estimate the moments of the reflected radiosity ``b_i = int phi_i (B - E) dA``
(a hit adds ``phi_i(y) rho(y) w`` to each basis function it lands in), the known emission's
moments are added exactly, and ``c = G^-1 b``: for ``constant`` that is
``B_e = E_e + deposit_e / A_e``. ``bilinear-nodal`` becomes the lumped-mass projection
``sum phi_v B / int phi_v`` at each vertex (a hat-weighted mean of its neighbourhood: a
particle never lands on a point, and this keeps nodal's guarantee of no negative value).

Each hit costs one closest-hit ray and no shadow ray, and every particle lights every
element it reaches, so where light arrives after several bounces (a closed room) shooting
reaches an error with several times fewer rays than gathering at each element. It starves
what particles rarely reach (tiny, far or occluded elements, a small opening onto a dome):
:mod:`usdrad.methods.auto` measures both and mixes them.

Particles come in ``BATCHES`` independent batches (own random streams, own scrambled Sobol
emission); each batch is a complete estimate and the standard errors are the spread of the
batch estimates. Particle ``j`` of batch ``b`` is a function of (seed, b, j) alone, and jobs
of ``JOB_PARTICLES`` consecutive particles are added up in a fixed order, so a bake is
bit-identical whatever the thread count.
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field

import numpy as np

from .. import bases, mesh
from ..color import LUMA
from ..errors import UsdradError, raise_if_interrupted
from ..trace import Engine, fused, particles
from ..trace.engine import two_sided_triangles
from ..trace.paths import MAX_BOUNCES
from .rounds import Budget

#: ``--method shoot`` declares no option of its own (:class:`usdrad.settings.Option`) and
#: reads these settings of every bake.
OPTIONS = ()
READS = ("target_error", "time_limit", "max_samples")

#: Independent batches the moments of non-constant bases are kept in (each solved on its
#: own: the spread of the solutions is the standard error, Gram inverse included).
BATCHES = 16

#: Most particles per job (jobs are the independent replicates and the unit of threading,
#: progress and interruption; see :func:`job_size`).
JOB_PARTICLES = 1 << 14

#: Fewest jobs a bake is split into (the degrees of freedom of its standard errors).
MIN_JOBS = 32


def job_size(particles: int) -> int:
    """Particles per job for a bake of about ``particles``: a power of two between 16 and
    :data:`JOB_PARTICLES`, at least :data:`MIN_JOBS` jobs where that allows (a function of
    the count asked for, never of the threads)."""
    j = 1 << max(0, int(particles // MIN_JOBS).bit_length() - 1)
    return int(min(JOB_PARTICLES, max(16, j)))


@dataclass
class Deposits:
    """What the particles left on a mesh.

    Attributes
    ----------
    jobs : int
        Jobs shot (each ``job`` particles, an independent replicate).
    hits : (E,) int64
        Deposits on each element: how well shooting reaches it.
    s1, s2 : (E, 3) float64 or None
        Sum over jobs of each job's deposited reflected power per element, and of its
        square (``constant``, ``haar``).
    moments : (K, R, 3) float64 or None
        Per batch (job ``k`` in batch ``k % K``) the sum of ``phi_r(y) rho w`` per basis
        function r (other bases).
    rays : int
    """

    jobs: int
    hits: np.ndarray
    s1: np.ndarray | None = None
    s2: np.ndarray | None = None
    moments: np.ndarray | None = None
    rays: int = 0
    seconds: float = field(default=0.0)


class Shooter:
    """Particles shot into one mesh, in rounds of whole jobs; deposits projected onto a basis.

    Parameters
    ----------
    engine : Engine
    el : mesh.Elements
    vt : mesh.VertexTable or None
        Needed by the vertex bases.
    basis : bases.Basis
    seed : int
    job : int
        Particles per job (:func:`job_size`).
    """

    def __init__(self, engine: Engine, el: mesh.Elements, vt: mesh.VertexTable | None,
                 basis: bases.Basis, seed: int, job: int = JOB_PARTICLES,
                 batches: int = BATCHES):
        self.engine, self.el, self.vt = engine, el, vt
        self.scene = engine.scene
        self.basis = basis
        self.seed = int(seed)
        self.job = int(job)
        self.k = batches
        self.sources = particles.Sources.build(self.scene, engine.emitters,
                                               engine.tracer.triangles, engine.tracer.floor)
        self.leaf = particles.LeafTables(self.scene, el)
        e = len(el)
        self.dep = Deposits(0, np.zeros(e, np.int64))
        if basis.elementwise:
            self.dep.s1, self.dep.s2 = np.zeros((e, 3)), np.zeros((e, 3))
            self._work = (np.zeros((e, 3)), np.zeros(e, np.int64), np.zeros(e, bool))
        elif basis.moment_size(el, vt) is not None:
            self.dep.moments = np.zeros((batches, basis.moment_size(el, vt), 3))
        else:
            raise UsdradError(f"--method shoot does not take --basis {basis} yet; use "
                              "--method pathtrace")
        tr = engine.tracer
        if engine.surface is not None and np.any(engine.emitters.textured_rows() >= 0):
            raise UsdradError("--method shoot does not emit from textured emission yet; use "
                              "--method pathtrace", file=self.scene.source)
        if engine.emitters.linked:
            raise UsdradError("--method shoot does not honour UsdLux light or shadow linking "
                              f"(authored on {', '.join(sorted(self.scene.links))}); use "
                              "--method pathtrace, gather, galerkin or auto",
                              file=self.scene.source)
        if engine.emitters.shaped:
            raise UsdradError("--method shoot does not emit from lights with UsdLux ShapingAPI "
                              "(cone, focus) yet; use --method pathtrace, gather, galerkin or "
                              "auto", file=self.scene.source)
        if np.any(self.scene.curved_patches(np.arange(self.scene.n_patches))):
            raise UsdradError("--method shoot does not locate hits on curved (subdivision or "
                              "implicit) patches yet; use --method pathtrace",
                              file=self.scene.source)
        self.tri = (np.ascontiguousarray(tr.normal),
                    np.ascontiguousarray(self.scene.albedo[tr.patch]),
                    np.ascontiguousarray(tr.patch),
                    np.ascontiguousarray(two_sided_triangles(self.scene, tr.patch)),
                    engine.tables["surf"])

    @property
    def particles(self) -> int:
        return self.dep.jobs * self.job

    # ------------------------------------------------------------------ tracing

    def _job(self, k: int):
        """Trace job ``k``'s particles: hit rows (h,), reference points (h, 2), deposited
        power (h, 3)."""
        raise_if_interrupted()
        eng, src = self.engine, self.sources
        tracer = eng.tracer
        key = particles.job_key(self.seed, k)
        sobol = particles.sobol_seeds(key)
        first, last = 0, self.job
        w = max(1, min(eng.chunk, last))
        depth, keys, index = np.empty(w, np.int64), np.empty(w, np.uint64), np.empty(w, np.int64)
        org, dirs, weight = np.empty((w, 3)), np.empty((w, 3)), np.empty((w, 3))
        org32, dir32, far32 = np.empty((w, 3), np.float32), np.empty((w, 3), np.float32), \
            np.empty(w, np.float32)
        cap = 4 * last   # a particle hits 1 / (1 - albedo) times on average: rarely more
        hit_row, hit_st, hit_w = np.empty(cap, np.int64), np.empty((cap, 2)), np.empty((cap, 3))
        h = 0
        state = (depth, keys, org, dirs, weight, index)
        emit_args = (src.kind, src.table, src.cdf, src.prob, src.centre, src.radius,
                     tracer.floor, eng.emitters.dome_tables(compensated=False))
        if eng.packets is not None:   # the whole job compiled, Embree in packets
            pk = eng.packets
            scratch = pk.buffers()
            prim, tfar = np.empty(w, np.int32), np.empty(w, np.float32)
            hu, hv = np.empty(w, np.float32), np.empty(w, np.float32)
            m, j = 0, first
            while True:
                h, rays, m, j = fused.particles_loop(
                    pk.intersect, pk.scene, scratch, m, j, last, key, sobol, MAX_BOUNCES,
                    tracer.spawn, state, emit_args, org32, dir32, far32, prim, tfar, hu, hv,
                    (*self.tri, *self.leaf.tables), (hit_row, hit_st, hit_w), h)
                tracer.count(rays)
                if m == 0 and j >= last:
                    break
                hit_row, hit_st, hit_w = _grown(hit_row, hit_st, hit_w, h, 2 * (h + w))
            return hit_row[:h], hit_st[:h], hit_w[:h]
        m, j = particles.emit(first, last, 0, key, sobol, *state, *emit_args)
        while m > 0:
            particles.to_float32(m, org, dirs, org32, dir32, far32)
            prim, tfar, hu, hv = tracer.intersect_uv(org32[:m], dir32[:m], far32[:m])
            prim = prim.astype(np.int32)
            if h + m > cap:
                cap = 2 * (h + m)
                hit_row, hit_st, hit_w = _grown(hit_row, hit_st, hit_w, h, cap)
            m, h = particles.collide(m, prim, tfar, hu, hv, MAX_BOUNCES, tracer.spawn, *state,
                                     *self.tri, *self.leaf.tables, hit_row, hit_st, hit_w, h)
            if j < last:
                m, j = particles.emit(j, last, m, key, sobol, *state, *emit_args)
        return hit_row[:h], hit_st[:h], hit_w[:h]

    def shoot(self, count: int, bar=None) -> None:
        """Shoot ``count`` more particles (rounded up to whole jobs, continuing the job
        sequence) on ``engine.threads`` threads; deposits are added in job order."""
        jobs = list(range(self.dep.jobs, self.dep.jobs + max(0, -(-int(count) // self.job))))
        if not jobs:
            return
        if self.sources.empty:
            self.dep.jobs += len(jobs)
            return
        r0 = self.engine.tracer.rays

        def run(k):
            out = self._job(k)
            if bar is not None:
                bar.update(self.job)
            return out

        if self.engine.threads > 1 and len(jobs) > 1:
            with ThreadPoolExecutor(self.engine.threads) as pool:
                for k, hits in zip(jobs, pool.map(run, jobs)):
                    self._add(k, *hits)
        else:
            for k in jobs:
                self._add(k, *run(k))
        self.dep.jobs += len(jobs)
        self.dep.rays += self.engine.tracer.rays - r0

    def _add(self, k: int, rows: np.ndarray, st: np.ndarray, w: np.ndarray) -> None:
        d = self.dep
        d.hits += np.bincount(rows, minlength=d.hits.size)
        if d.s1 is not None:
            particles.fold_job(rows, w, *self._work, d.s1, d.s2)
            return
        ids, phi = self.basis.moment_terms(self.scene, self.el, self.vt, rows, st)   # (h, m)
        particles.deposit(ids.ravel(), (phi[..., None] * w[:, None, :]).reshape(-1, 3),
                          d.moments[k % self.k])

    # ------------------------------------------------------------------ results

    def field(self) -> bases.Field:
        """The projected field and its standard errors (from the spread of the jobs for
        ``constant``, of the batches' solutions otherwise)."""
        scene, el = self.scene, self.el
        emission = scene.emission[el.patch]
        d = self.dep
        if d.s1 is not None:
            area = mesh.areas(scene, el)[:, None]
            kj = max(d.jobs, 1)
            n = float(kj * self.job)
            mean = emission + d.s1 / n / area
            var_t = np.maximum(d.s2 - d.s1**2 / kj, 0.0) / max(kj - 1, 1)   # of a job's sum
            err = np.sqrt(var_t * kj) / n / area if kj > 1 else np.full_like(mean, np.inf)
            f = self.basis.element_field(scene, el, mean, err)
        else:
            per_batch = np.bincount(np.arange(d.jobs) % self.k, minlength=self.k) * self.job
            if np.any(per_batch == 0):
                raise UsdradError(f"--method shoot with --basis {self.basis} needs at least "
                                  f"{self.k} jobs of particles; raise --samples")
            f = self.basis.from_moments(scene, el, self.vt, d.moments / per_batch[:, None, None],
                                        emission)
        f.info = self.info()
        return f

    def info(self) -> dict:
        d = self.dep
        return dict(particles=self.particles, particlesPerJob=self.job, shootRays=int(d.rays),
                    elementsUnreached=int(np.sum(d.hits == 0)))


def _grown(rows, st, w, h, cap):
    """The hit buffers with room for ``cap`` hits, the first ``h`` kept."""
    out = (np.empty(cap, np.int64), np.empty((cap, 2)), np.empty((cap, 3)))
    for new, old in zip(out, (rows, st, w)):
        new[:h] = old[:h]
    return out


def particle_count(el: mesh.Elements, samples) -> int:
    """Particles of a bake asked for ``samples`` per element (one count or (E,) counts):
    their sum, so ``--samples`` keeps meaning the budget per element."""
    return int(np.sum(np.broadcast_to(np.asarray(samples, np.int64), (len(el),))))


def relative_errors(f: bases.Field) -> np.ndarray:
    """Relative standard error of each value's luminance (0 where value and error are 0)."""
    lum, err = f.values @ LUMA, f.stderr @ LUMA
    with np.errstate(divide="ignore", invalid="ignore"):
        rel = np.where(lum > 0, err / lum, np.where(err > 0, np.inf, 0.0))
    return np.where(np.isfinite(err), rel, np.inf)


#: Most a round may multiply the particles shot so far by.
MAX_ROUND_GROWTH = 4.0


def rounds_to_target(sh: Shooter, budget, bar=None) -> int:
    """Shoot more particles until every value that particles reach meets ``budget.target``
    (relative standard error), the time limit passes or ``budget.max_samples`` particles
    per element are spent. A round asks for what the worst value reached needs (errors fall
    as one over the square root of the particles), at most :data:`MAX_ROUND_GROWTH` times
    what was shot. Returns the rounds shot."""
    if budget.target is None:
        return 0
    cap = np.inf if budget.max_samples is None else float(budget.max_samples) * len(sh.el)
    r = 0
    while budget.left() > 0 and sh.particles < cap:
        rel = relative_errors(sh.field())
        todo = rel > budget.target
        if not np.any(todo):
            break
        worst = float(np.max(np.where(np.isfinite(rel), rel, 0.0)))
        if worst <= budget.target:
            break   # only values no particle reached are left
        grow = min((worst / budget.target) ** 2 * 1.15, MAX_ROUND_GROWTH)
        more = min(sh.particles * (grow - 1.0), cap - sh.particles)
        if more < sh.job:
            break
        sh.shoot(more, bar)
        r += 1
    return r


def estimate(engine: Engine, el: mesh.Elements, vt: mesh.VertexTable, *, basis: bases.Basis,
             samples: np.ndarray, seed: int, bar=None, target_error: float | None = None,
             time_limit: float | None = None, max_samples: int | None = None) -> bases.Field:
    """``--method shoot``: ``samples`` particles per element (their sum, shared by power
    among the emitters), in jobs of :func:`job_size`; then, with ``target_error``, rounds
    of more particles (:func:`rounds_to_target`)."""
    total = particle_count(el, samples)
    sh = Shooter(engine, el, vt, basis, seed, job=job_size(total))
    sh.shoot(total, bar)
    rounds = rounds_to_target(sh, Budget(target_error, time_limit, max_samples), bar)
    f = sh.field()
    if rounds:
        f.info["targetRounds"] = rounds
    return f
