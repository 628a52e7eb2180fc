"""Path tracing at stratified points of every element, projected onto the basis.

The samples of an element are a function of its random stream alone, so a bake is
bit-identical whatever the chunking, the thread count or the machine a chunk runs on.
"""

from __future__ import annotations

from collections import deque
from concurrent.futures import ThreadPoolExecutor
from dataclasses import replace

import numpy as np

from .. import bases, mesh
from ..bases.bilinear import field_from_nodal, nodal_targets
from ..color import LUMA
from ..errors import UsdradError
from ..sampling import combine, grid_shape, stratified_square, vertex_uniforms
from ..scene import Scene
from ..surface.evaluate import kernel_tables
from ..trace import (
    Engine,
    element_streams,
    kernels,
    radiosity_at,
    sample_streams,
    use_compiled,
    vertex_streams,
)

#: Paths traced per chunk of elements (bounded memory whatever the mesh size; small enough
#: that chunks balance across threads).
PATHS_PER_CHUNK = 1 << 15


#: Path vertices whose emitter and bounce samples are stratified over an element's samples
#: (Cornell box, level 2 x 1024: variance / 1.5 with the first vertex; deeper ones add
#: nothing measurable and cost time).
STRATIFIED_DEPTHS = 1


def wants_irradiance(scene: Scene) -> bool:
    """Whether a bake writes ``primvars:irradiance``: some baked prim has textured albedo."""
    return any(p.bake and p.textured for p in scene.prims)


def sample_chunk(engine: Engine, sub: mesh.Elements, streams: np.ndarray, n: int,
                 estimator=None, progress=None, irradiance: bool = False):
    """Samples of one chunk of elements, a function of their streams alone.

    Parameters
    ----------
    sub : mesh.Elements
        ``e`` elements.
    streams : (e,) uint64
        Their random streams (:func:`~usdrad.trace.element_streams`).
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
    g : (e, n, 3) float64 or None
        With ``irradiance`` (path tracing only): the incident light each sample's B
        reflects, ``B = E + rho g``.
    """
    scene = engine.scene
    st, x, normal, jac, paths = sample_points(scene, sub, streams, n)
    w = mesh.reference_area(scene, sub)[:, None] * jac / n
    args = (engine, x.reshape(-1, 3), normal.reshape(-1, 3), np.repeat(sub.patch, n),
            paths.ravel())
    g = None
    if estimator is None or estimator is radiosity_at:
        # path tracing: the first vertices' light and bounce samples stratified per element
        strat = stratified_uniforms(streams, n)
        uv = mesh.element_uv(sub, st).reshape(-1, 2) if scene.textured else None
        g = np.zeros((len(sub) * n, 3)) if irradiance else None
        b = radiosity_at(*args, progress=progress, strat=strat.reshape(len(sub) * n, -1, 5),
                         uv=uv, irradiance=g)
        g = None if g is None else g.reshape(len(sub), n, 3)
    elif irradiance and getattr(estimator, "gives_irradiance", False):
        g = np.zeros((len(sub) * n, 3))
        uv = mesh.element_uv(sub, st).reshape(-1, 2) if scene.textured else None
        b = estimator(*args, progress=progress, irradiance=g, uv=uv)
        g = g.reshape(len(sub), n, 3)
    else:
        b = estimator(*args, progress=progress)
    return st, w, b.reshape(len(sub), n, 3), g


def stratified_uniforms(streams: np.ndarray, n: int) -> np.ndarray:
    """:func:`usdrad.sampling.vertex_uniforms` for ``STRATIFIED_DEPTHS`` vertices:
    (e, n, STRATIFIED_DEPTHS, 5)."""
    return vertex_uniforms(streams, n, STRATIFIED_DEPTHS)


def chunk_result(engine: Engine, sub: mesh.Elements, streams: np.ndarray, n: int,
                 estimator=None, progress=None, basis: bases.Basis = bases.CONSTANT,
                 irradiance: bool = False):
    """:func:`sample_chunk`, reduced where the basis allows: ``("partial", p)`` for the
    projector's ``add_partial`` (:meth:`usdrad.bases.Basis.partial`), else
    ``("samples", (st, w, b))`` for its ``add``; with ``irradiance`` a third item, the same
    for the incident light ``g``."""
    st, w, b, g = sample_chunk(engine, sub, streams, n, estimator, progress, irradiance)
    part = basis.partial(engine.scene, sub, st, w, b)
    out = ("samples", (st, w, b)) if part is None else ("partial", part)
    if g is None:
        return out
    gpart = basis.partial(engine.scene, sub, st, w, g)
    return (*out, (st, w, g) if gpart is None else gpart)


def sample_points(scene: Scene, sub: mesh.Elements, streams: np.ndarray, n: int,
                  compiled: bool | None = None):
    """Stratified points on elements and their path streams.

    Returns ``st`` (e, n, 2) reference points, ``x``, ``normal`` (e, n, 3), ``jac`` (e, n)
    and ``paths`` (e, n) uint64; by one compiled pass (:func:`usdrad.trace.kernels.element_samples`)
    or, with ``compiled`` off (default: :func:`~usdrad.trace.use_compiled`), by the numpy
    geometry it mirrors: the same numbers either way.
    """
    if not (use_compiled() if compiled is None else compiled):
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
                            st, x, normal, jac, paths, kernel_tables(scene))
    return st, x, normal, jac, paths


def sampled_field(engine: Engine, el: mesh.Elements, vt: mesh.VertexTable | None,
                  basis: bases.Basis, samples, seed: int, bar=None, estimator=None,
                   executor=None, cluster_counts: np.ndarray | None = None,
                   cluster_pilot: bool = True, chunk_paths: int | None = None,
                   cluster_pilot_divisor: int | None = None) -> bases.Field:
    """Monte Carlo estimate of the radiosity projected onto ``basis``.

    ``samples`` is one count for every element or (E,) counts per element (per-prim
    settings, area-aware budgets). ``estimator(engine, x, normal, patch, stream, progress)``
    returns one-sample estimates of B at points (default: :func:`~usdrad.trace.radiosity_at`,
    full path tracing); other methods (final gather) plug in here and reuse the sampling and
    projection unchanged. ``executor(engine, chunks, estimator, progress, basis)``, given an
    iterable of ``(n, sub, streams)``, yields :func:`chunk_result`'s results in the same order,
    computed elsewhere (:mod:`usdrad.distributed`); the projection's sums stay here, in chunk
    order, so the result is bit-identical to the default in-process loop.
    ``cluster_counts`` (C,): samples of each (compact) face cluster, in place of the pilot
    and budgets of :func:`cluster_allocation`; ``cluster_pilot=False``: the budgets without
    a pilot (``--adaptive``'s probes, whose quarters compare like with like);
    ``cluster_pilot_divisor``: that pilot's share of a cluster's budget (default
    ``clusters.PILOT_DIVISOR``, 0: none; ``--allocation neyman`` asks for one).
    ``chunk_paths``: paths per chunk (default ``PATHS_PER_CHUNK``; smaller for short passes,
    so they fill the threads).
    """
    scene = engine.scene
    estimator = estimator or radiosity_at
    progress = bar.update if bar is not None else None
    per_el = np.broadcast_to(np.asarray(samples, dtype=np.int64), (len(el),))
    if basis.nodal:
        if executor is not None:
            raise UsdradError("bilinear-nodal bakes are not distributed; use constant or bilinear")
        x, nrm, patch = nodal_targets(scene, el, vt)
        vs = vertex_streams(seed, vt.keys)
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
                f = field_from_nodal(b.reshape(rows.size, int(n), 3))
                mean[rows], err[rows] = f.values, f.stderr
        if vt.hanging.size:
            c = vt.constraint_matrix()
            free = np.setdiff1d(np.arange(vt.n), vt.hanging)
            mean, err = c @ mean[free], np.sqrt(c @ err[free] ** 2)
        return bases.VertexField(mean, err)
    proj = basis.projector(scene, el, vt)
    irr = wants_irradiance(scene) and executor is None and (
        estimator is radiosity_at or getattr(estimator, "gives_irradiance", False))
    proj_g = basis.projector(scene, el, vt) if irr else None
    streams = element_streams(seed, el.patch, el.code)
    if el.cluster is not None and basis.clusters:
        def pilot(sub, counts):
            return sampled_field(engine, sub, None, bases.CONSTANT, 1, pilot_seed(seed), bar,
                                 estimator, executor, cluster_counts=counts)
        per_el = cluster_allocation(scene, el, per_el, streams,
                                    pilot=pilot if cluster_pilot else None,
                                    counts=cluster_counts, divisor=cluster_pilot_divisor)
    if engine.per_light and estimator is radiosity_at and executor is None:
        return _per_light_field(engine, el, vt, basis, per_el, streams, proj, proj_g, progress)
    chunks = []
    for n in np.unique(per_el):
        if n == 0:   # faces of a cluster that its samples did not reach
            continue
        idx = np.flatnonzero(per_el == n)
        step = max(1, (chunk_paths or PATHS_PER_CHUNK) // int(n))
        chunks += [(int(n), idx[lo:lo + step]) for lo in range(0, idx.size, step)]
    work = ((n, el.take(rows), streams[rows]) for n, rows in chunks)
    if executor is None:
        done = _in_threads(engine, work, len(chunks), estimator, progress, basis, irr)
    else:
        done = executor(engine, work, estimator, progress, basis)
    for (_, rows), (kind, data, *g) in zip(chunks, done):
        for pr, d in ((proj, data), (proj_g, g[0] if g else None)):
            if d is None:
                continue
            if kind == "partial":
                pr.add_partial(rows, d)
            else:
                pr.add(rows, *d)
    fld = proj.finish()
    if proj_g is not None:
        g = proj_g.finish()
        fld.extra = dict(fld.extra, irradiance=(g.values, g.interpolation),
                         **{"irradiance:stderr": (g.stderr, g.interpolation)})
    return fld


def _per_light_field(engine: Engine, el: mesh.Elements, vt, basis: bases.Basis,
                     per_el: np.ndarray,
                     streams: np.ndarray, proj, proj_g, progress) -> bases.Field:
    """:func:`sampled_field` by path tracing with each sample's ``B - E`` also split by the
    emitter group that sent it (``--per-light``), each group projected like the radiosity
    (the same samples, so the groups' fields sum to the radiosity minus emission): the
    field's ``extra`` gets ``radiosity:light:<name>`` and ``radiosity:light:<name>:stderr``.
    One chunk at a time, on the numpy reference tracer."""
    scene = engine.scene
    names = engine.emitters.group_names
    projs = [basis.projector(scene, el, vt) for _ in names]
    for n in np.unique(per_el):
        n = int(n)
        idx = np.flatnonzero(per_el == n)
        step = max(1, PATHS_PER_CHUNK // n)
        for lo in range(0, idx.size, step):
            rows = idx[lo:lo + step]
            sub = el.take(rows)
            st, x, normal, jac, paths = sample_points(scene, sub, streams[rows], n)
            w = mesh.reference_area(scene, sub)[:, None] * jac / n
            strat = stratified_uniforms(streams[rows], n)
            uv = mesh.element_uv(sub, st).reshape(-1, 2) if scene.textured else None
            m = len(sub) * n
            g = np.zeros((m, 3)) if proj_g is not None else None
            grp = np.zeros((m, len(names), 3))
            b = radiosity_at(engine, x.reshape(-1, 3), normal.reshape(-1, 3),
                             np.repeat(sub.patch, n), paths.ravel(), progress=progress,
                             strat=strat.reshape(m, -1, 5), uv=uv, irradiance=g, groups=grp)
            data = [(proj, b)] + ([(proj_g, g)] if g is not None else []) + \
                [(pr, grp[:, k]) for k, pr in enumerate(projs)]
            for pr, d in data:
                d = d.reshape(len(sub), n, 3)
                part = basis.partial(scene, sub, st, w, d)
                if part is None:
                    pr.add(rows, st, w, d)
                else:
                    pr.add_partial(rows, part)
    fld = proj.finish()
    extra = dict(fld.extra)
    if proj_g is not None:
        g = proj_g.finish()
        extra.update(irradiance=(g.values, g.interpolation),
                     **{"irradiance:stderr": (g.stderr, g.interpolation)})
    for name, pr in zip(names, projs):
        f = pr.finish()
        extra[f"radiosity:light:{name}"] = (f.values, f.interpolation)
        extra[f"radiosity:light:{name}:stderr"] = (f.stderr, f.interpolation)
    fld.extra = extra
    return fld


#: Stream salt of the face clusters' pilot pass (its samples are independent of the main's).
_PILOT_SALT = np.uint64(0x9170_7A55)


def pilot_seed(seed: int) -> int:
    """The seed of the clusters' pilot pass of a bake of ``seed``."""
    return int(combine(np.uint64(seed), _PILOT_SALT))


def cluster_allocation(scene: Scene, el: mesh.Elements, per_el: np.ndarray,
                       streams: np.ndarray, pilot=None, counts: np.ndarray | None = None,
                       divisor: int | None = None) -> np.ndarray:
    """Samples per element (E,) of clustered elements, each cluster's count stratified over
    its faces by area (:func:`usdrad.mesh.clusters.allocate`).

    A cluster's budget is :func:`usdrad.mesh.clusters.cluster_samples`; clusters of one face
    keep ``per_el``. With ``pilot(sub, counts) -> Field`` (a constant-basis estimate of the
    elements ``sub`` with ``counts`` per cluster), clusters of two or more faces spend
    ``1 / divisor`` (default ``clusters.PILOT_DIVISOR``; 0: no pilot) of their budget on it
    and share the rest by its relative errors (:func:`usdrad.mesh.clusters.main_counts`).
    ``counts`` (C,) overrides it all."""
    cl = mesh.clusters
    cid = cl.compact(el.cluster)
    area = cl.face_areas(scene, el)
    if counts is not None:
        return cl.allocate(cid, area, np.asarray(counts, np.int64), streams)
    n_c = cl.cluster_samples(cid, per_el)
    multi = cl.sizes(cid) > 1
    divisor = cl.PILOT_DIVISOR if divisor is None else divisor
    if pilot is not None and divisor and np.any(multi):
        rows = np.flatnonzero(multi[cid])
        n_p = np.maximum(2, n_c[multi] // divisor)
        sub_cid = cl.compact(cid[rows])            # j-th multi-face cluster in id order
        f = pilot(el.take(rows), n_p)
        first = np.unique(sub_cid, return_index=True)[1]
        n_c = n_c.copy()
        n_c[multi] = cl.main_counts(n_c[multi], n_p, f.values[first] @ LUMA,
                                    f.stderr[first] @ LUMA)
    return cl.allocate(cid, area, n_c, streams)


#: ``--adaptive`` on face clusters: rounds of probing (a cluster is cut at most this many
#: times less one: into up to 2**(rounds - 1) pieces, never below a face).
CLUSTER_ROUNDS = 4
#: Significance of the difference of a cluster's two halves (chi^2, 1 degree of freedom,
#: p = 0.001), as the quadtree oracle asks of its children (:mod:`usdrad.refine`).
CHI2_1DOF_P001 = 10.83
#: The local norm's floor: this fraction of the mean radiosity (as :mod:`usdrad.refine`).
CLUSTER_FLOOR = 0.05
#: Seed salt of each probing round (fresh samples per round).
_ROUND_SALT = 0x632BE59BD9B4E019


def adaptive_clusters(engine: Engine, el: mesh.Elements, *, samples, tolerance: np.ndarray,
                      seed: int, bar=None, executor=None):
    """``--adaptive`` on face clusters: cut a cluster in two where the light asks.

    Each round probes every open cluster through its quarters
    (:func:`usdrad.mesh.clusters.quarters`: its halves across its two longest extents, each
    quarter estimated as a cluster of its own with a quarter of the cluster's samples) and
    cuts it across the extent whose halves differ the most beyond chance (chi^2 of their
    luminance difference over its variance above ``CHI2_1DOF_P001``) and by more than
    ``tolerance`` (E,) of the cluster's own luminance (floored at ``CLUSTER_FLOOR`` of the
    mean): the constant's error ``|m0 - m1| / 2``. A cluster that is not cut takes the
    area-weighted mean of its quarters; the halves of a cut one are probed in the next
    round, up to ``CLUSTER_ROUNDS``.

    Parameters
    ----------
    el : mesh.Elements
        Whole faces with their first clusters (``el.cluster``).
    samples : int or (E,) int64

    Returns
    -------
    el : mesh.Elements
        The same faces with their final clusters.
    field : ElementField
        Per face: its cluster's value and standard error.
    cuts : int
        Clusters cut.
    """
    e = len(el)
    per_el = np.broadcast_to(np.asarray(samples, dtype=np.int64), (e,))
    probe_n = np.maximum(per_el // 4, 1)
    cid = mesh.clusters.compact(el.cluster)
    area = mesh.clusters.face_areas(engine.scene, el)
    value, err = np.zeros((e, 3)), np.full((e, 3), np.inf)
    open_ = np.ones(e, bool)
    cuts = 0
    mean_lum = None
    for r in range(CLUSTER_ROUNDS):
        rows = np.flatnonzero(open_)
        if rows.size == 0:
            break
        sub = el.take(rows)
        local = mesh.clusters.compact(cid[rows])
        quarter = mesh.clusters.quarters(engine.scene, sub, local)       # 4 c + 2 s1 + s2
        probe = mesh.Elements(sub.patch, sub.level, sub.code, sub.uvi,
                              mesh.clusters.compact(quarter))
        s_r = (seed + (r + 1) * _ROUND_SALT) % (1 << 64)
        fld = sampled_field(engine, probe, None, bases.CONSTANT, probe_n[rows], s_r, bar,
                            executor=executor, cluster_pilot=False)
        nc = int(local.max()) + 1
        qa = np.bincount(quarter, area[rows], 4 * nc).reshape(nc, 4)
        first = np.full(4 * nc, -1, np.int64)
        first[quarter[::-1]] = np.arange(rows.size)[::-1]
        has = first >= 0
        qv = np.zeros((4 * nc, 3))
        qe = np.zeros((4 * nc, 3))
        qv[has], qe[has] = fld.values[first[has]], fld.stderr[first[has]]
        qv, qe = qv.reshape(nc, 4, 3), qe.reshape(nc, 4, 3)
        a_c = qa.sum(axis=1)
        w = qa / a_c[:, None]
        pv = np.einsum("cq,cqk->ck", w, qv)
        pe = np.sqrt(np.einsum("cq,cqk->ck", w**2, qe**2))
        lum = pv @ LUMA
        if mean_lum is None:
            mean_lum = float(np.sum(lum * a_c) / max(np.sum(a_c), 1e-300))
        ql, qvar = qv @ LUMA, (qe**2) @ (LUMA**2)
        best_chi2 = np.zeros(nc)
        best_d = np.zeros(nc)
        best_bit = np.zeros(nc, np.int64)
        for bit, (lo, hi) in ((2, ((0, 1), (2, 3))), (1, ((0, 2), (1, 3)))):
            a0, a1 = qa[:, list(lo)].sum(1), qa[:, list(hi)].sum(1)
            ok = (a0 > 0) & (a1 > 0)
            with np.errstate(divide="ignore", invalid="ignore"):
                m0 = (qa[:, list(lo)] * ql[:, list(lo)]).sum(1) / a0
                m1 = (qa[:, list(hi)] * ql[:, list(hi)]).sum(1) / a1
                v = ((qa[:, list(lo)] ** 2 * qvar[:, list(lo)]).sum(1) / a0**2
                     + (qa[:, list(hi)] ** 2 * qvar[:, list(hi)]).sum(1) / a1**2)
                chi2 = np.where(ok & (v > 0) & np.isfinite(v), (m0 - m1) ** 2 / v, 0.0)
            better = chi2 > best_chi2
            best_chi2 = np.where(better, chi2, best_chi2)
            best_d = np.where(better, np.nan_to_num(m0 - m1), best_d)
            best_bit = np.where(better, bit, best_bit)
        tol = np.zeros(nc)
        np.maximum.at(tol, local, tolerance[rows])
        norm = np.maximum(lum, CLUSTER_FLOOR * mean_lum)
        cut = (best_chi2 > CHI2_1DOF_P001) & (0.5 * np.abs(best_d) > tol * norm)
        if r == CLUSTER_ROUNDS - 1:
            cut[:] = False
        keep = ~cut[local]
        value[rows[keep]] = pv[local[keep]]
        err[rows[keep]] = pe[local[keep]]
        open_[rows[keep]] = False
        cuts += int(cut.sum())
        # a cut cluster's two halves (across the chosen extent) become clusters of their own
        cr = np.flatnonzero(~keep)
        side = (quarter[cr] & best_bit[local[cr]]) > 0
        cid[rows[cr]] = int(cid.max(initial=-1)) + 1 + 2 * local[cr] + side
    cid = mesh.clusters.compact(cid)
    out = mesh.Elements(el.patch, el.level, el.code, el.uvi, cid)
    return out, bases.ElementField(value, err), cuts


def _in_threads(engine: Engine, chunks, count: int, estimator, progress, basis: bases.Basis,
                irradiance: bool = False):
    """:func:`chunk_result` of each of ``count`` ``(n, sub, streams)`` in order, whole
    chunks (points, paths, reduction) on ``engine.threads`` threads, a bounded number in
    flight."""
    if engine.threads <= 1 or count <= 1:
        for n, sub, streams in chunks:
            yield chunk_result(engine, sub, streams, n, estimator, progress, basis, irradiance)
        return
    single = replace(engine, threads=1)
    with ThreadPoolExecutor(engine.threads) as pool:
        ahead = deque()
        for n, sub, streams in chunks:
            ahead.append(pool.submit(chunk_result, single, sub, streams, n, estimator,
                                     progress, basis, irradiance))
            if len(ahead) > 2 * engine.threads:
                yield ahead.popleft().result()
        while ahead:
            yield ahead.popleft().result()


#: ``--method pathtrace`` declares no option (:class:`usdrad.settings.Option`) and reads no
#: other setting (its noise target is :mod:`usdrad.methods`' rounds).
OPTIONS = ()
READS = ()


def estimate(engine: Engine, el: mesh.Elements, vt: mesh.VertexTable, *, basis: bases.Basis,
             samples: np.ndarray, seed: int, bar=None, executor=None) -> bases.Field:
    """``--method pathtrace``: :func:`sampled_field` with full path tracing at every sample."""
    return sampled_field(engine, el, vt, basis, samples, seed, bar, executor=executor)
