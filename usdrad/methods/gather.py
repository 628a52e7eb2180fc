"""Final gather (``--method gather``): a coarse path-traced solution, then one bounce.

Pass 1 bakes a coarse uniform mesh (``--coarse-level``) with the path tracer and projects it
onto the coarse basis. Pass 2 estimates B at every fine sample point as

    B(x) = E(x) + rho(x) [ D(x) + int (B_c(y) - E(y)) cos / pi dw ]

where D is direct light (next-event estimation on every emitter, combined by the balance
heuristic with the cosine ray when that ray hits an emissive patch) and the cosine ray's hit
point y looks up the coarse solution B_c, evaluated from its basis at y's (u,v), instead of
recursing. Back-face hits (the ray started inside or under geometry) contribute nothing.

Bias: the reflected radiosity seen by the gather ray is replaced by its coarse projection,
so ``E[B_gather(x)] - B(x) = rho(x) int (P_c B_r - B_r)(y(x, w)) cos / pi dw`` with
``B_r = B - E`` and ``P_c`` the coarse projection (the MC coarse solution is an unbiased
estimate of ``P_c B_r``). It is zero where B_r is representable on the coarse mesh (a
furnace), small where the hemisphere averages many coarse elements, and largest where the
hits concentrate on few coarse elements at short range (concave corners, contact shadows).
The coarse noise is frozen into every fine sample; its contribution to each fine
coefficient's standard error is propagated (coarse elements taken as independent) and
added in quadrature.
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor

import numpy as np

from .. import bases, mesh
from ..errors import UsdradError
from ..mesh.lookup import HitLookup, LeafLookup, invert_patch_map
from ..sampling import cosine_hemisphere, uniform
from ..scene import Scene
from ..settings import MAX_LEVEL, MAX_SAMPLES, Option
from ..trace import Engine
from ..trace.linking import unshadowed
from ..trace.offsets import spawn_distances
from .pathtrace import sampled_field

#: Random dimensions (same slots as the path tracer's first bounce).
_D_LIGHT, _D_BOUNCE = 16, 19


#: Salt that separates the coarse pass's random streams from the fine pass's.
COARSE_SALT = 0xC0A25E

#: The settings ``--method gather`` takes (:class:`usdrad.settings.Option`).
OPTIONS = (
    Option("coarse_level", None, "gather: depth of the coarse mesh (default: per patch, two "
           "levels above its fine elements)", lo=0, hi=MAX_LEVEL),
    Option("coarse_samples", None, "gather: samples per coarse element (default: the most "
           "samples of any fine element)", lo=1, hi=MAX_SAMPLES, flag=False),
)
#: Settings of every bake it reads too, passed by their names.
READS = ("clamp",)


def direct_and_bounce(engine: Engine, x: np.ndarray, normal: np.ndarray, stream: np.ndarray,
                      patch: np.ndarray):
    """Direct light and one cosine-distributed ray from surface points.

    Parameters
    ----------
    x, normal : (n, 3)
    stream : (n,) uint64
    patch : (n,) int64
        The patch each point lies on: its ray offset (:mod:`usdrad.trace.offsets`) and, under
        light linking, its prim.

    Returns
    -------
    direct : (n, 3)
        One-sample estimate of the irradiance-like term ``D = T E`` (radiosity units, before
        the albedo): next-event estimation on every emitter plus, where the cosine ray hits
        an emissive patch's front, its emission, both weighted by the balance heuristic.
    front : (h,) int64
        Points whose cosine ray hit a front face (back-face hits: the point lies inside or
        under geometry, and sees nothing).
    tri : (h,) int64
        The hit triangles.
    y : (h, 3)
        The hit points.
    """
    scene, tracer, em = engine.scene, engine.tracer, engine.emitters
    n = x.shape[0]
    pos = x + spawn_distances(tracer.patch_spawn, patch, normal)[:, None] * normal
    direct = np.zeros((n, 3))
    linked = em.linked
    prim = scene.prim[np.asarray(patch, np.int64)].astype(np.int64) if linked else None
    ls = em.sample(pos, normal, uniform(stream, _D_LIGHT), uniform(stream, _D_LIGHT + 1),
                   uniform(stream, _D_LIGHT + 2), prim)
    if ls.rows.size:                 # compact samples: only those that need a shadow ray
        lit = (unshadowed(engine, pos[ls.rows], ls) if linked else
               engine.unoccluded(pos[ls.rows], ls.direction, ls.dist))
        np.add.at(direct, ls.rows[lit], ls.weight[lit])
    d, cos_x = cosine_hemisphere(normal, uniform(stream, _D_BOUNCE),
                                 uniform(stream, _D_BOUNCE + 1))
    tri, t, hu, hv = engine.first_hits(pos, d)     # through cut-outs
    hit = tri >= 0
    th = np.where(hit, tri, 0)
    cos_y = -np.einsum("ij,ij->i", tracer.normal[th], d)
    front = np.flatnonzero(hit & (cos_y > 0))
    if np.any(em.env > 0):           # a dome light: escaping rays see its radiance
        if linked:
            gone = np.flatnonzero(~hit)
            direct[gone] += np.pi * em.env_at(prim[gone])
        else:
            direct[~hit] += np.pi * em.env
    if em.dome.active:               # a textured dome, weighted against next-event samples
        gone = np.flatnonzero(~hit)
        if linked:
            gone = gone[em.dome_lights(prim[gone])]
        direct[gone] += em.escaped(d[gone], cos_x[gone])
    if (em.tri.size or np.any(em.tri_textured)) and front.size:
        e_hit = engine.surface.at_hits(1, tri[front], hu[front], hv[front], scene.emission)
        glow = e_hit.max(axis=1) > 0
        if np.any(glow):
            g = front[glow]
            p_b = cos_x[g] / np.pi
            p_l = em.bounce_pdf(tri[g], t[g], cos_y[g])
            direct[g] += e_hit[glow] * (p_b / (p_b + p_l))[:, None]
    return direct, front, tri[front], pos[front] + d[front] * t[front, None]


class GatherEstimator:
    """One-bounce estimator over a coarse solution; call signature of
    :func:`usdrad.trace.radiosity_at`.

    Parameters
    ----------
    engine : Engine
    coarse : bases.Field
        The coarse solution on ``coarse_el`` / ``coarse_vt``.
    fine_el : mesh.Elements, optional
        The fine mesh, to attribute each sample's propagated coarse error to its element.
    clamp : bool
        Clamp coarse lookups at zero.
    """

    def __init__(self, engine: Engine, coarse: bases.Field, coarse_el: mesh.Elements,
                 coarse_vt: mesh.VertexTable, fine_el: mesh.Elements | None = None,
                 clamp: bool = False):
        self.scene = engine.scene
        self.coarse, self.cel, self.cvt = coarse, coarse_el, coarse_vt
        self.lookup = HitLookup(self.scene, coarse_el, engine.tracer.patch)
        self.fine = LeafLookup(self.scene, fine_el) if fine_el is not None else None
        self.n_fine = len(fine_el) if fine_el is not None else 0
        self.clamp = clamp
        self._records = []          # (fine rows, coarse rows, rho * coarse stderr) per chunk

    #: :func:`usdrad.methods.pathtrace.sample_chunk` may ask for the gathered light
    gives_irradiance = True

    def __call__(self, engine: Engine, x: np.ndarray, normal: np.ndarray, patch: np.ndarray,
                 stream: np.ndarray, progress=None, irradiance: np.ndarray | None = None,
                 uv: np.ndarray | None = None) -> np.ndarray:
        """One-sample B at points (n, 3); the gathered light ``B = E + rho G`` goes into
        ``irradiance`` (n, 3) where given."""
        n = x.shape[0]
        out = np.zeros((n, 3))
        bounds = [(i, min(n, i + engine.chunk)) for i in range(0, n, engine.chunk)]
        recs = [None] * len(bounds)

        def job(k):
            s = slice(*bounds[k])
            out[s], recs[k], g = self._chunk(engine, x[s], normal[s], patch[s], stream[s],
                                             None if uv is None else uv[s])
            if irradiance is not None:
                irradiance[s] = g
            if progress is not None:
                progress(bounds[k][1] - bounds[k][0])

        if engine.threads > 1 and len(bounds) > 1:
            with ThreadPoolExecutor(engine.threads) as pool:
                list(pool.map(job, range(len(bounds))))
        else:
            for k in range(len(bounds)):
                job(k)
        if self.fine is not None:
            self._records.extend(recs)
        return out

    def _chunk(self, engine, x, normal, patch, stream, uv=None):
        scene = self.scene
        n = x.shape[0]
        rho, emit, _ = engine.surface.at_points(patch, uv, x)
        gathered, front, tri, y = direct_and_bounce(engine, x, normal, stream, patch)
        crow = np.full(n, -1, np.int64)
        cerr = np.zeros((n, 3))
        if front.size:
            rows, st = self.lookup(tri, y)
            ok = rows >= 0
            f, r, s = front[ok], rows[ok], st[ok]
            bc = self.coarse.evaluate(scene, self.cel, self.cvt, r, s)
            if self.clamp:
                bc = np.maximum(bc, 0.0)
            # the coarse B includes the hit surface's emission, which D already counted
            gathered[f] += bc - scene.emission[engine.tracer.patch[tri[ok]]]
            if self.fine is not None:
                crow[f] = r
                cerr[f] = rho[f] * self.coarse.evaluate_stderr(scene, self.cel, self.cvt, r, s)
        out = emit + rho * gathered
        rec = None
        if self.fine is not None:
            frow, _ = self.fine.locate(patch, invert_patch_map(scene, patch, x))
            rec = (frow, crow, cerr)
        return out, rec, gathered

    def coarse_variance(self) -> np.ndarray:
        """Propagated coarse variance of each fine element's sample mean: (E_fine, 3).

        Within one coarse element the lookups share one error (summed, then squared);
        different coarse elements are independent.
        """
        var = np.zeros((self.n_fine, 3))
        if not self._records:
            return var
        frow = np.concatenate([r[0] for r in self._records])
        crow = np.concatenate([r[1] for r in self._records])
        cerr = np.concatenate([r[2] for r in self._records])
        ok = frow >= 0
        count = np.bincount(frow[ok], minlength=self.n_fine).astype(float)
        use = ok & (crow >= 0)
        nc = len(self.cel)
        key = frow[use] * nc + crow[use]
        uniq, inv = np.unique(key, return_inverse=True)
        owner = uniq // nc
        for c in range(3):
            s = np.bincount(inv, weights=cerr[use, c], minlength=uniq.size)
            s = s / np.maximum(count[owner], 1.0)
            var[:, c] = np.bincount(owner, weights=s * s, minlength=self.n_fine)
        return var




def coarse_depths(scene: Scene, el: mesh.Elements) -> np.ndarray:
    """Default coarse depth of every patch: two above its shallowest fine element (at least
    0); patches without fine elements (occluder-only) take the median of the others: (P,)."""
    depth = np.full(scene.n_patches, -1, np.int64)
    if len(el):
        big = np.iinfo(np.int64).max
        lo = np.full(scene.n_patches, big, np.int64)
        np.minimum.at(lo, el.patch, el.level)
        has = lo < big
        depth[has] = lo[has] - 2
        depth[~has] = int(np.median(el.level)) - 2
    return np.maximum(depth, 0)


def estimate(engine: Engine, el: mesh.Elements, vt: mesh.VertexTable, *, basis: bases.Basis,
             samples: np.ndarray, seed: int, bar=None, coarse_level: int | None = None,
             coarse_samples=None, coarse_basis: bases.Basis | None = None,
             clamp: bool = False) -> bases.Field:
    """Gather onto ``basis`` over ``el`` from a coarse path-traced bake.

    Parameters
    ----------
    coarse_level : int, optional
        Uniform depth of the coarse mesh over every patch. Default: per patch, two levels
        above the patch's shallowest fine element (at least 0). Must not exceed the fine
        mesh's depth.
    coarse_samples : int, optional
        Samples per coarse element (default: ``samples``).
    coarse_basis : bases.Basis, optional
        Basis of the coarse solution (default: ``basis``), as its ``coarse`` says
        (``constant`` for ``haar``).
    clamp : bool
        Clamp coarse lookups at zero.

    Returns
    -------
    bases.Field
        With ``info`` describing the coarse pass.
    """
    scene = engine.scene
    if coarse_level is None:
        depth = coarse_depths(scene, el)
        coarse_level = int(depth[0]) if np.all(depth == depth[0]) else "per patch, fine - 2"
    else:
        top = int(el.level.max(initial=0))
        if not 0 <= int(coarse_level) <= top:
            raise UsdradError(f"--coarse-level {coarse_level} must lie in 0..{top} "
                              "(not finer than the fine mesh)")
        coarse_level = depth = int(coarse_level)
    cbasis = (coarse_basis or basis).coarse
    csamples = int(np.max(samples)) if coarse_samples is None else int(coarse_samples)
    cel = mesh.uniform(scene, depth)      # every patch, occluder-only ones included
    cvt = mesh.vertices(scene, cel)
    rays0 = engine.tracer.rays
    coarse = sampled_field(engine, cel, cvt, cbasis, csamples, seed ^ COARSE_SALT, bar)
    if clamp:
        coarse = coarse.clamped()
    coarse_rays = engine.tracer.rays - rays0
    est = GatherEstimator(engine, coarse, cel, cvt, fine_el=el, clamp=clamp)
    fld = sampled_field(engine, el, vt, basis, samples, seed, bar, estimator=est)
    fld = fld.with_element_variance(el, vt, est.coarse_variance())
    fld.info = {"coarseLevel": coarse_level, "coarseSamples": csamples, "coarseBasis": cbasis.text,
                "coarseElements": len(cel), "coarseRays": int(coarse_rays)}
    return fld
