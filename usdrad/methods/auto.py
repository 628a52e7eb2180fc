"""``--method auto``: shooting and path tracing, picked or mixed per element by
their measured efficiency.

Two short pilots (independent of the bake: their samples only inform the plan) measure, per
element, what each method's error costs:

* shooting (:mod:`~usdrad.methods.shoot`): a few jobs of particles give each element's hit
  count H and the spread of its deposits; its relative variance after N particles is
  ``c / N`` with ``c = N_pilot kappa / H`` (``kappa``, the relative second moment of one
  deposit, pooled over the patch: far steadier than the element's own spread);
* path tracing: ``PILOT_SAMPLES`` samples per element give the relative variance ``v`` of
  one sample (pooled over the patch);

and the rays each spent, weighted by :data:`RAY_COST` (their kernels' work per ray besides
Embree's), give the cost of a particle and of a sample. Each element e must reach a relative
variance ``T_e``: that of ``--samples`` path samples (``v / n``), or ``--target-error``
squared. Shooting N particles serves every element at once; an element it leaves short is
topped up with ``n_e = v_e (1 / T_e - N / c_e)`` path samples. The total cost
``cost_s N + cost_p sum_e n_e`` is convex and piecewise linear in N, so its minimum is found
exactly among the breakpoints ``N_e = c_e / T_e``: shooting for the bulk, path tracing only
where shooting is expensive (tiny, dark or occluded elements, a small opening onto a dome),
or path tracing alone when that is cheaper everywhere (then the bake is exactly
``--method pathtrace``'s). Where both serve an element they are mixed with weights fixed by
the plan before either runs, so the mix is unbiased.

Decisions use counted rays, never clocks: the same seed gives the same bake on any machine and
any thread count (a ``--time-limit`` is the one exception, by its nature).
"""

from __future__ import annotations

import numpy as np

from .. import bases, mesh
from ..color import LUMA
from ..trace import Engine, particles
from . import shoot
from .pathtrace import sampled_field
from .rounds import (
    MAX_GROWTH,
    MIN_ROUND_SAMPLES,
    Budget,
    ElementEstimate,
    mix,
    pathtrace_to_target,
    round_seed,
)

#: ``--method auto`` declares no option of its own (:class:`usdrad.settings.Option`) and
#: reads these settings of every bake.
OPTIONS = ()
READS = ("target_error", "time_limit", "max_samples")

#: Cost of one ray of each method relative to a path-tracing ray (Cornell box, level 4, one
#: thread, Embree packets, best of 7 interleaved runs: 1.38 M rays per CPU second shooting
#: against 2.24 M path tracing). A particle's rays are all closest hits, half of a path's are
#: cheaper occlusion rays, and its collision (inverse patch map, leaf lookup, deposit) costs
#: more than a vertex's shading.
RAY_COST = {"pathtrace": 1.0, "shoot": 1.6}

#: Path samples per element in the pilot.
PILOT_SAMPLES = 4

#: Share of the bake's path budget the shooting pilot spends (as particles), and its floor.
PILOT_SHARE = 0.03
MIN_PILOT_PARTICLES = 1 << 13

#: Bakes of fewer path samples than this are path-traced as asked: the pilots would cost a
#: good part of the bake, and a small bake is quick either way.
MIN_AUTO_PATHS = 1 << 18

#: Pilot rounds' seeds (:func:`usdrad.methods.rounds.round_seed`), apart from the bake's.
PILOT_ROUND = 1000

#: Hits an element needs in the pilot before its own spread enters its patch's pooled
#: second moment.
MIN_PILOT_HITS = 4


def _patch_pool(patch: np.ndarray, num: np.ndarray, den: np.ndarray, n_patches: int):
    """Per patch ``sum num / sum den`` (0 where ``sum den`` is 0), read back per element."""
    s_num = np.bincount(patch, weights=num, minlength=n_patches)
    s_den = np.bincount(patch, weights=den, minlength=n_patches)
    with np.errstate(divide="ignore", invalid="ignore"):
        out = np.where(s_den > 0, s_num / s_den, 0.0)
    return out[patch]


class Pilot:
    """The two pilots' error and cost models for one mesh.

    Attributes
    ----------
    v : (E,)   relative variance of one path sample (luminance)
    c : (E,)   shooting's relative variance times particles (inf: not reached)
    cost_s, cost_p : float   weighted rays per particle and per path sample
    rays : int   rays the pilots traced
    """

    def __init__(self, engine: Engine, el: mesh.Elements, seed: int, particles_: int,
                 bar=None):
        scene = engine.scene
        e = len(el)
        r0 = engine.tracer.rays
        f = sampled_field(engine, el, None, bases.CONSTANT, PILOT_SAMPLES,
                          round_seed(seed, PILOT_ROUND), bar)
        rays_p = engine.tracer.rays - r0
        lum = f.values @ LUMA
        var = (f.stderr @ LUMA) ** 2 * PILOT_SAMPLES
        mean_p = _patch_pool(el.patch, lum, np.ones(e), scene.n_patches)
        var_p = _patch_pool(el.patch, var, np.ones(e), scene.n_patches)
        with np.errstate(divide="ignore", invalid="ignore"):
            v = np.where(mean_p > 0, var_p / mean_p**2, 0.0)
        # a patch that looked noiseless in 4 samples keeps a floor: rare paths exist
        floor = 1e-3 * float(np.median(v[v > 0])) if np.any(v > 0) else 1e-6
        self.v = np.maximum(v, floor)
        job = shoot.job_size(particles_)
        sh = shoot.Shooter(engine, el, None, bases.CONSTANT, round_seed(seed, PILOT_ROUND + 1),
                           job=job)
        r1 = engine.tracer.rays
        sh.shoot(particles_, bar)
        rays_s = engine.tracer.rays - r1
        fs = sh.field()
        n = sh.particles
        h = sh.dep.hits.astype(float)
        lum_s = fs.values @ LUMA
        with np.errstate(divide="ignore", invalid="ignore"):
            rel = np.where(lum_s > 0, (fs.stderr @ LUMA) ** 2 / lum_s**2, np.nan)
        good = (h >= MIN_PILOT_HITS) & np.isfinite(rel)
        kappa = _patch_pool(el.patch, np.where(good, rel * h, 0.0), good.astype(float),
                            scene.n_patches)
        top = float(np.median(rel[good] * h[good])) if np.any(good) else 1.0
        kappa = np.where(kappa > 0, kappa, top)
        with np.errstate(divide="ignore"):
            self.c = np.where(h > 0, n * kappa / np.maximum(h, 1.0), np.inf)
        dark = (lum_s <= 0) & (lum <= 0)   # neither pilot saw light: path tracing's 0 is exact
        self.c[dark] = np.inf
        self.cost_p = RAY_COST["pathtrace"] * rays_p / (PILOT_SAMPLES * e)
        self.cost_s = RAY_COST["shoot"] * rays_s / max(n, 1)
        self.rays = rays_p + rays_s
        self.particles = n


def plan(pilot: Pilot, target_var: np.ndarray, max_particles: float = np.inf):
    """Particles N and path samples (E,) that reach ``target_var`` (E,) at least cost.

    ``cost(N) = cost_s N + cost_p sum_e max(0, v_e / T_e - N v_e / c_e)`` is convex and
    piecewise linear: its minimum lies at N = 0 or at a breakpoint ``c_e / T_e``."""
    v, c = pilot.v, pilot.c
    need_alone = v / target_var                       # path samples without shooting
    with np.errstate(divide="ignore", invalid="ignore"):
        gain = np.where(np.isfinite(c), v / c, 0.0)   # path samples one particle replaces
        brk = np.where(np.isfinite(c), c / target_var, np.inf)
    order = np.argsort(brk)
    b = brk[order]
    s1 = np.concatenate([np.cumsum(need_alone[order][::-1])[::-1], [0.0]])
    s2 = np.concatenate([np.cumsum(gain[order][::-1])[::-1], [0.0]])
    cand = np.concatenate([[0.0], np.minimum(b[np.isfinite(b)], max_particles)])
    # elements with breakpoint above N still need path samples
    k = np.searchsorted(b, cand, side="right")
    cost = pilot.cost_s * cand + pilot.cost_p * (s1[k] - cand * s2[k])
    best = int(np.argmin(cost))
    n_part = float(cand[best])
    samples = np.maximum(0.0, need_alone - n_part * gain)
    return n_part, samples, float(cost[best]), float(pilot.cost_p * need_alone.sum())


def estimate(engine: Engine, el: mesh.Elements, vt: mesh.VertexTable, *, basis: bases.Basis,
             samples: np.ndarray, seed: int, bar=None, target_error: float | None = None,
             time_limit: float | None = None, max_samples: int | None = None) -> bases.Field:
    """``--method auto``: the cheapest mix of shooting and path tracing that reaches the
    quality of ``samples`` path samples per element (or ``target_error``)."""
    budget = Budget(target_error, time_limit, max_samples)
    e = len(el)
    per_el = np.broadcast_to(np.asarray(samples, np.int64), (e,)).astype(float)
    src = particles.Sources.build(engine.scene, engine.emitters, engine.tracer.triangles,
                                  engine.tracer.floor)
    elementwise = basis.elementwise
    if src.empty or e == 0:
        return _pathtrace_only(engine, el, vt, basis, samples, seed, bar, budget, elementwise,
                               dict(autoChoice="pathtrace", autoReason="nothing emits"))
    if np.any(engine.scene.curved_patches(np.arange(engine.scene.n_patches))):
        return _pathtrace_only(engine, el, vt, basis, samples, seed, bar, budget, elementwise,
                               dict(autoChoice="pathtrace", autoReason="curved patches"))
    if engine.emitters.linked:   # particles do not carry light linking
        return _pathtrace_only(engine, el, vt, basis, samples, seed, bar, budget, elementwise,
                               dict(autoChoice="pathtrace", autoReason="light linking"))
    if engine.emitters.shaped:   # particles leave lights unshaped
        return _pathtrace_only(engine, el, vt, basis, samples, seed, bar, budget, elementwise,
                               dict(autoChoice="pathtrace", autoReason="shaped lights"))
    if np.any(engine.emitters.textured_rows() >= 0):
        return _pathtrace_only(engine, el, vt, basis, samples, seed, bar, budget, elementwise,
                               dict(autoChoice="pathtrace", autoReason="textured emission"))
    if per_el.sum() < MIN_AUTO_PATHS and target_error is None:
        return _pathtrace_only(engine, el, vt, basis, samples, seed, bar, budget, elementwise,
                               dict(autoChoice="pathtrace", autoReason="small bake"))
    pilot_n = int(max(MIN_PILOT_PARTICLES, PILOT_SHARE * per_el.sum()))
    pilot = Pilot(engine, el, seed, pilot_n, bar)
    if target_error is not None:
        target_var = np.full(e, float(target_error) ** 2)
    else:
        target_var = pilot.v / per_el
    cap = np.inf if max_samples is None else float(max_samples) * e
    n_part, topup, cost, cost_pt = plan(pilot, target_var, cap)
    info = dict(autoPilotRays=int(pilot.rays), autoCostRatio=round(cost / max(cost_pt, 1e-300), 4))
    if not elementwise:
        # one method for the whole field (its projection couples the elements): shooting
        # if particles enough for 90 % of the elements alone cost less than path tracing
        reached = np.isfinite(pilot.c)
        if np.any(reached):
            n_shoot = min(float(np.quantile(pilot.c[reached] / target_var[reached], 0.9)), cap)
            if pilot.cost_s * n_shoot < cost_pt:
                sh = shoot.Shooter(engine, el, vt, basis, seed, job=shoot.job_size(n_shoot))
                sh.shoot(n_shoot, bar)
                rounds = shoot.rounds_to_target(sh, budget, bar)
                f = sh.field()
                f.info = dict(f.info, autoChoice="shoot", **info)
                if rounds:
                    f.info["targetRounds"] = rounds
                return f
        return _pathtrace_only(engine, el, vt, basis, samples, seed, bar, budget, elementwise,
                               dict(autoChoice="pathtrace", **info))
    if n_part <= 0:
        return _pathtrace_only(engine, el, vt, basis, samples, seed, bar, budget, elementwise,
                               dict(autoChoice="pathtrace", **info))
    sh = shoot.Shooter(engine, el, None, bases.CONSTANT, seed, job=shoot.job_size(n_part))
    sh.shoot(n_part, bar)
    fs = sh.field()
    est_s = ElementEstimate(fs.values, fs.stderr, np.zeros(e))
    prec_s = np.where(np.isfinite(pilot.c), sh.particles / pilot.c, 0.0)
    n_p = np.where(topup > 0, np.maximum(np.ceil(topup), MIN_ROUND_SAMPLES), 0).astype(np.int64)
    est_p = ElementEstimate.empty(e)
    rows = np.flatnonzero(n_p > 0)
    if rows.size:
        fp = sampled_field(engine, el.take(rows), None, bases.CONSTANT, n_p[rows], seed, bar)
        est_p.mean[rows], est_p.stderr[rows], est_p.n[rows] = fp.values, fp.stderr, n_p[rows]

    def mixed():
        prec_p = est_p.n / pilot.v
        wa = np.where(prec_s + prec_p > 0, prec_s / np.maximum(prec_s + prec_p, 1e-300), 1.0)
        return mix(est_s, est_p, wa)

    est = mixed()
    rounds = 0
    if target_error is not None:
        # top up with path samples where the mix is still above the target; the pooled path
        # estimate is re-mixed with weights from the sample counts and the pilot's model
        while True:
            rel = est.relative_error()
            todo = np.flatnonzero(rel > target_error)
            if todo.size == 0 or budget.left() <= 0:
                break
            # one sample's relative variance: measured where the element has path samples
            lum, err = est_p.mean[todo] @ LUMA, est_p.stderr[todo] @ LUMA
            with np.errstate(divide="ignore", invalid="ignore"):
                meas = err**2 * est_p.n[todo] / lum**2
            v = np.where((est_p.n[todo] > 1) & np.isfinite(meas) & (lum > 0), meas,
                         pilot.v[todo])
            need = v * (1.0 / target_var[todo] - prec_s[todo]) * 1.15 - est_p.n[todo]
            # at least doubling: a model that is wrong costs a few rounds, not hundreds
            need = np.maximum(np.ceil(need), np.maximum(est_p.n[todo], MIN_ROUND_SAMPLES))
            need = np.minimum(need, np.maximum(MAX_GROWTH * est_p.n[todo], 4 * MIN_ROUND_SAMPLES))
            if max_samples is not None:
                need = np.minimum(need, max_samples - est_p.n[todo])
            keep = need > 0
            todo, need = todo[keep], need[keep].astype(np.int64)
            if todo.size == 0:
                break
            rounds += 1
            fp = sampled_field(engine, el.take(todo), None, bases.CONSTANT, need,
                               round_seed(seed, rounds), bar)
            _pool_or_set(est_p, todo, ElementEstimate.of(fp, need))
            est = mixed()
    info.update(autoChoice="shoot+pathtrace" if rows.size or rounds else "shoot",
                particles=sh.particles, shootRays=int(sh.dep.rays),
                elementsPathtraced=int(np.sum(est_p.n > 0)),
                elementsUnreached=int(np.sum(sh.dep.hits == 0)))
    if rounds:
        info["targetRounds"] = rounds
    return _element_field(engine.scene, el, basis, est, info)


def _pool_or_set(est: ElementEstimate, rows: np.ndarray, other: ElementEstimate) -> None:
    """:meth:`ElementEstimate.pool` where ``rows`` have samples, else take ``other``."""
    has = est.n[rows] > 0
    if np.any(has):
        est.pool(rows[has], ElementEstimate(other.mean[has], other.stderr[has], other.n[has]))
    new = rows[~has]
    est.mean[new], est.stderr[new], est.n[new] = (other.mean[~has], other.stderr[~has],
                                                  other.n[~has])


def _element_field(scene, el, basis: bases.Basis, est: ElementEstimate,
                   info: dict) -> bases.Field:
    f = basis.element_field(scene, el, est.mean, est.stderr)
    f.info = info
    return f


def _pathtrace_only(engine, el, vt, basis, samples, seed, bar, budget: Budget, elementwise,
                    info) -> bases.Field:
    """Exactly ``--method pathtrace`` (its seed and samples), then rounds to the target."""
    f = sampled_field(engine, el, vt, basis, samples, seed, bar)
    if budget.target is not None:
        f = pathtrace_to_target(engine, el, f, samples, seed, basis, budget, bar)
    f.info = dict(f.info, **info)
    return f
