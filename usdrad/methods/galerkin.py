"""Classic radiosity (``--method galerkin``): transport matrix by cosine rays, then a solve.

The reflected radiosity ``B' = B - E`` satisfies ``B' = D + rho T B'``, where ``T B(x) =
int B(y(x, w)) cos / pi dw`` and ``D = rho T E`` is direct light. In a basis ``phi_j`` with
test functions ``psi_i`` (Galerkin: ``psi = phi``; ``bilinear-nodal``: point collocation at
the vertices, ``psi_i = delta(x_i)``) this is ``G c' = d + K c'`` with

* ``G_ij = <psi_i, phi_j>`` (element areas for ``constant``), exact;
* ``K_ij = <psi_i, rho T phi_j>``, estimated by cosine-distributed rays from stratified
  points of every element: each ray adds ``w psi_i(x) rho(x) phi_j(y)`` for the element its
  front-face hit y lands on (weights shifted to integrate each psi_i exactly, so the discrete
  transport conserves energy). For ``constant`` this is ``rho_i A_i F_ij`` with the form
  factor ``F_ij`` = fraction of element i's cosine rays that hit element j. Rays are never
  area-to-area point pairs, whose ``cos cos / (pi r^2)`` kernel has unbounded variance where
  two elements share an edge;
* ``d_i = <psi_i, rho D>``, direct light by next-event estimation on every emitter (UsdLux
  lights included), combined by the balance heuristic with the same cosine rays where they
  hit emissive patches. Emissive patches are also ordinary elements of K (their reflected
  light is transported), so emission is never counted twice.

The system is solved per colour channel by Gauss-Seidel or Jacobi sweeps (:func:`solve`) to
a relative residual ``max |G^-1 (d + K c') - c'| / max |c|`` below ``tol``; iterations and
residual are reported. Standard errors are jackknife estimates over batches of the rays
(each leave-one-batch-out system solved on its own).

With one constant element per face of a box this reproduces the exact one-element solution
from Howell's configuration factors (:func:`box_form_factors`, :func:`box_solution`).
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from .. import bases, mesh
from ..bases import legendre
from ..bases.batches import batch_index, matched_weights
from ..bases.bilinear import nodal_targets
from ..errors import UsdradError
from ..mesh.lookup import HitLookup
from ..sampling import stratified_square
from ..scene import QUAD, Scene
from ..settings import Option
from ..trace import Engine, element_streams, sample_streams, vertex_streams
from .gather import direct_and_bounce

BATCHES = 16

SOLVERS = ("auto", "gauss-seidel", "jacobi")

#: The settings ``--method galerkin`` takes (:class:`usdrad.settings.Option`).
OPTIONS = (
    Option("solver", "auto", "galerkin: iterative solver (auto: Gauss-Seidel where the Gram "
           "matrix is diagonal, else Jacobi; default: %(default)s)", kind=str, choices=SOLVERS),
    Option("solver_tolerance", 1e-6, "galerkin: relative residual the solver stops at",
           keyword="tol", kind=float, lo=0, hi=1, open=True, flag=False),
    Option("max_iterations", 10_000, "galerkin: most solver iterations", keyword="max_iter",
           lo=1, flag=False),
)
#: Settings of every bake it reads too.
READS = ()


#: Sparse entries per chunk (bounds memory for high-order bases).
ENTRIES_PER_CHUNK = 1 << 21


class _Accumulator:
    """Per-batch sparse K (3 channels), sampled Gram matrix and d, summed chunk by chunk."""

    def __init__(self, n_test: int, n_raw: int, batches: int):
        self.shape = (n_test, n_raw)
        self.batches = batches
        self.k = [[sp.csr_matrix(self.shape) for _ in range(3)] for _ in range(batches)]
        self.d = np.zeros((batches, n_test, 3))

    @staticmethod
    def _outer(a_ids, a_w, b_ids, b_vals, shape):
        mb = b_ids.shape[1]
        rows = np.repeat(a_ids, mb, axis=1).ravel()
        cols = np.tile(b_ids, (1, a_ids.shape[1])).ravel()
        data = (a_w[:, :, None] * b_vals[:, None, :]).ravel()
        return sp.csr_matrix((data, (rows, cols)), shape=shape)

    def add(self, batch, t_ids, t_w, rho, direct, hit_idx, r_ids, r_vals):
        """``t_ids`` (n, mt), ``t_w`` (n, mt) test weights (w * psi), ``rho`` (n, 3),
        ``direct`` (n, 3); hits ``hit_idx`` (h,) into n with trial ``r_ids``/``r_vals`` (h, mr)."""
        for b in range(self.batches):
            sel = batch == b
            if not np.any(sel):
                continue
            contrib = t_w[sel][:, :, None] * (rho[sel] * direct[sel])[:, None, :]
            for c in range(3):
                np.add.at(self.d[b, :, c], t_ids[sel].ravel(), contrib[..., c].ravel())
            hs = np.flatnonzero(sel[hit_idx])
            if hs.size == 0:
                continue
            src = hit_idx[hs]
            for c in range(3):
                self.k[b][c] = self.k[b][c] + self._outer(
                    t_ids[src], t_w[src] * rho[src, c, None], r_ids[hs], r_vals[hs], self.shape)


def _sample_galerkin(engine, el, space, counts, seed, acc, lookup, scene, bar):
    """Test functions = the trial basis on each element, stratified area samples."""
    streams = element_streams(seed, el.patch, el.code)
    ref_area = mesh.reference_area(scene, el)
    for n in np.unique(counts):
        n = int(n)
        idx = np.flatnonzero(counts == n)
        step = max(1, ENTRIES_PER_CHUNK // (n * space.m * space.m))
        for lo in range(0, idx.size, step):
            rows = idx[lo:lo + step]
            sub = el.take(rows)
            st = mesh.reference_samples(scene, sub, stratified_square(streams[rows], n))
            pts = mesh.evaluate(scene, sub, st)
            w = ref_area[rows, None] * pts.jac / n
            t_ids, t_vals = space.dofs(rows, st)
            paths = sample_streams(streams[rows], n).ravel()
            x = pts.x.reshape(-1, 3)
            direct, hit_idx, tri, y = direct_and_bounce(engine, x, pts.normal.reshape(-1, 3),
                                                         paths, np.repeat(sub.patch, n))
            batch = np.tile(batch_index(n, acc.batches), rows.size)
            tid = np.repeat(t_ids, n, axis=0)
            tw = matched_weights(t_vals * w[..., None], space.moments[rows], acc.batches)
            rho, _, _ = engine.surface.at_points(np.repeat(sub.patch, n),
                                                 mesh.element_uv(sub, st).reshape(-1, 2), x)
            r_rows, r_st = lookup(tri, y)
            ok = r_rows >= 0
            r_ids, r_vals = space.dofs(r_rows[ok], r_st[ok][:, None, :])
            acc.add(batch, tid, tw.reshape(-1, space.m), rho, direct, hit_idx[ok], r_ids,
                    r_vals[:, 0])
            if bar is not None:
                bar.update(rows.size * n)


def _sample_collocation(engine, el, vt, space, free, counts_v, seed, acc, lookup, scene, bar):
    """Test functions = point evaluation at the free vertices (``bilinear-nodal``)."""
    x, nrm, patch = nodal_targets(scene, el, vt)
    vs = vertex_streams(seed, vt.keys)
    for n in np.unique(counts_v[free]):
        n = int(n)
        idx = free[counts_v[free] == n]
        step = max(1, ENTRIES_PER_CHUNK // (n * space.m))
        for lo in range(0, idx.size, step):
            verts = idx[lo:lo + step]
            paths = sample_streams(vs[verts], n).ravel()
            direct, hit_idx, tri, y = direct_and_bounce(
                engine, np.repeat(x[verts], n, 0), np.repeat(nrm[verts], n, 0), paths,
                np.repeat(patch[verts], n))
            batch = np.tile(batch_index(n, acc.batches), verts.size)
            scale = _batch_scale(n, acc.batches)[batch]
            tid = np.repeat(np.searchsorted(free, verts), n)[:, None]
            tw = (scale / n)[:, None]
            rho, _, _ = engine.surface.at_points(np.repeat(patch[verts], n), None,
                                                 np.repeat(x[verts], n, 0))
            r_rows, r_st = lookup(tri, y)
            ok = r_rows >= 0
            r_ids, r_vals = space.dofs(r_rows[ok], r_st[ok][:, None, :])
            acc.add(batch, tid, tw, rho, direct, hit_idx[ok], r_ids, r_vals[:, 0])
            if bar is not None:
                bar.update(verts.size * n)


def _batch_scale(n: int, batches: int) -> np.ndarray:
    """Weight that makes each batch alone an estimate of the whole integral: (batches,)."""
    per = np.bincount(batch_index(n, batches), minlength=batches).astype(float)
    return np.where(per > 0, n / np.maximum(per, 1.0), 0.0)


def solve(g: sp.spmatrix, k: sp.spmatrix, d: np.ndarray, solver: str = "auto",
          tol: float = 1e-6, max_iter: int = 10_000, scale: float | None = None,
          x0: np.ndarray | None = None) -> tuple[np.ndarray, int, float, str]:
    """Solve ``(G - K) x = d`` iteratively.

    Jacobi: ``x <- G^-1 (d + K x)`` (for diagonal G the classic ``B <- E + rho F B``); it
    converges for any basis because ``G^-1 K`` is ``rho`` times the L2 projection of a
    transport operator of norm <= 1.
    Gauss-Seidel: sweeps on ``A = G - K`` with its lower triangle, ``(D + L) x <- d - U x``;
    guaranteed where A is diagonally dominant (diagonal G: constant, haar, affine legendre,
    collocation), not for the bilinear mass matrix. ``auto`` picks Gauss-Seidel for a
    diagonal G and Jacobi otherwise.
    Stops when ``max |G^-1 (d + K x) - x| <= tol * scale`` (scale: max |x| by default).

    Returns
    -------
    x : (n,), iterations, absolute residual ``max |G^-1 (d + K x) - x|``, the solver used
    """
    g = sp.csr_matrix(g)
    k = sp.csr_matrix(k)
    n = g.shape[0]
    gd = g.diagonal()
    off = (g - sp.diags(gd)).tocsr()
    diag = off.nnz == 0 or float(np.max(np.abs(off.data))) <= 1e-12 * float(np.max(np.abs(gd)))
    lu = None if diag else spla.splu(g.tocsc())

    def ginv(r):
        return r / gd if diag else lu.solve(r)

    if diag:
        g = sp.diags(gd).tocsr()   # drop round-off off the diagonal

    x = np.zeros(n) if x0 is None else x0.copy()
    if solver == "auto":
        solver = "gauss-seidel" if diag else "jacobi"
    if solver not in SOLVERS[1:]:
        raise UsdradError(f"unknown solver {solver!r} (auto, gauss-seidel, jacobi)")
    if solver == "gauss-seidel":
        a = (g - k).tocsr()
        upper = sp.triu(a, k=1, format="csr")
        # a triangular factorisation without pivoting or reordering is the triangle itself:
        # each sweep is then one compiled forward substitution
        lower = spla.splu(sp.tril(a, format="csc"), permc_spec="NATURAL",
                          diag_pivot_thresh=0.0, options={"SymmetricMode": True})
    res = np.inf
    it = 0
    y = ginv(d + k @ x)
    while it < max_iter:
        it += 1
        # y = G^-1 (d + K x): the Jacobi update and, against x, the residual
        x = y if solver == "jacobi" else lower.solve(d - upper @ x)
        y = ginv(d + k @ x)
        ref = scale if scale is not None else float(np.max(np.abs(x), initial=0.0))
        res = float(np.max(np.abs(y - x), initial=0.0))
        if res <= tol * max(ref, 1e-300) or not np.isfinite(res):
            break
    if not np.isfinite(res):
        raise UsdradError(f"the {solver} iteration diverged: the sampled transport has a "
                          "spectral radius above one; use more --samples or a lower order")
    return x, it, res, solver


def _system_mesh(scene: Scene, el: mesh.Elements) -> mesh.Elements:
    """``el`` plus one uniform layer on patches it leaves out (occluder-only prims, which
    still reflect light); ``el`` stays first, in its own order."""
    missing = np.setdiff1d(np.arange(scene.n_patches), np.unique(el.patch))
    if missing.size == 0:
        return el
    lev = int(np.median(el.level)) if len(el) else 0
    return mesh.Elements.concat([el, mesh.uniform(scene, lev, patches=missing)])


def transport(engine: Engine, el: mesh.Elements, vt: mesh.VertexTable, basis: bases.Basis,
              samples,
              seed: int, batches: int = BATCHES, bar=None):
    """Estimate per-batch G (exact), K and d, and the space.

    Test weights integrate each test function exactly (:func:`usdrad.bases.matched_weights`). Fewer than
    ``2 m`` samples per element (m functions each) are refused: K would be too noisy to
    have a spectral radius below one. Collocation has ``G = I``.

    Returns
    -------
    space : bases.Functions
    g : list over batches of (nf, nf) sparse
    k : list over batches of 3 (nf, nf) sparse matrices
    d : (batches, nf, 3)
    """
    scene = engine.scene
    # bilinear-nodal: collocation at the vertices, in the bilinear trial space
    space = (bases.BILINEAR if basis.nodal else basis).functions(scene, el, vt)
    counts = np.broadcast_to(np.asarray(samples, dtype=np.int64), (len(el),))
    # every batch needs samples of every element, or its estimate is biased low
    batches = int(max(1, min(batches, int(counts.min()) if counts.size else 1)))
    lookup = HitLookup(scene, el, engine.tracer.patch)
    c = space.c
    if basis.nodal:
        is_free = np.ones(vt.n, bool)
        is_free[vt.hanging] = False
        free = np.flatnonzero(is_free)
        acc = _Accumulator(free.size, space.n, batches)
        _sample_collocation(engine, el, vt, space, free, counts[vt.home_element], seed, acc,
                            lookup, scene, bar)
        g = [sp.identity(free.size, format="csr")] * batches
        k = [[(acc.k[b][ch] @ c).tocsr() for ch in range(3)] for b in range(batches)]
        return space, g, k, acc.d
    if counts.size and int(counts.min()) < 2 * space.m:
        raise UsdradError(f"galerkin with --basis {basis} needs at least {2 * space.m} samples "
                          f"per element (twice its {space.m} functions per element), got "
                          f"{int(counts.min())}")
    acc = _Accumulator(space.n, space.n, batches)
    _sample_galerkin(engine, el, space, counts, seed, acc, lookup, scene, bar)
    g = [(c.T @ space.gram @ c).tocsr()] * batches
    k = [[(c.T @ acc.k[b][ch] @ c).tocsr() for ch in range(3)] for b in range(batches)]
    d = np.stack([np.asarray(c.T @ acc.d[b]) for b in range(batches)])
    return space, g, k, d


def form_factors(engine: Engine, el: mesh.Elements, samples: int, seed: int = 0):
    """Element-to-element form factors from cosine rays: F (E, E) sparse, and its standard
    error (E, E) sparse (binomial, ``sqrt(F (1 - F) / n)``)."""
    scene = engine.scene
    counts = np.broadcast_to(np.asarray(samples, dtype=np.int64), (len(el),))
    lookup = HitLookup(scene, el, engine.tracer.patch)
    streams = element_streams(seed, el.patch, el.code)
    rows_all, cols_all = [], []
    for n in np.unique(counts):
        n = int(n)
        idx = np.flatnonzero(counts == n)
        step = max(1, (1 << 17) // n)
        for lo in range(0, idx.size, step):
            rows = idx[lo:lo + step]
            sub = el.take(rows)
            st = mesh.reference_samples(scene, sub, stratified_square(streams[rows], n))
            pts = mesh.evaluate(scene, sub, st)
            paths = sample_streams(streams[rows], n).ravel()
            _, hit_idx, tri, y = direct_and_bounce(engine, pts.x.reshape(-1, 3),
                                                    pts.normal.reshape(-1, 3), paths,
                                                    np.repeat(sub.patch, n))
            r_rows, _ = lookup(tri, y)
            ok = r_rows >= 0
            rows_all.append(np.repeat(rows, n)[hit_idx[ok]])
            cols_all.append(r_rows[ok])
    r = np.concatenate(rows_all) if rows_all else np.zeros(0, np.int64)
    cc = np.concatenate(cols_all) if cols_all else np.zeros(0, np.int64)
    e = len(el)
    f = sp.csr_matrix((1.0 / counts[r], (r, cc)), shape=(e, e))
    f.sum_duplicates()
    err = f.copy()
    err.data = np.sqrt(f.data * (1 - f.data) / counts[f.tocoo().row])
    return f, err


def estimate(engine: Engine, el: mesh.Elements, vt: mesh.VertexTable, *, basis: bases.Basis,
             samples: np.ndarray, seed: int, bar=None, solver: str = "auto", tol: float = 1e-6,
             max_iter: int = 10_000, batches: int = BATCHES) -> bases.Field:
    """Galerkin (or, for ``bilinear-nodal``, collocation) radiosity on ``basis`` over ``el``.

    Returns a field like the other methods', with ``info`` = solver, iterations, residual.
    """
    scene = engine.scene
    sys_el = _system_mesh(scene, el)
    sys_vt = vt if sys_el is el else mesh.vertices(scene, sys_el)
    space, g, k, d = transport(engine, sys_el, sys_vt, basis, samples, seed, batches, bar)
    c = space.c
    emission = space.of_constant(scene.emission[sys_el.patch])   # (n, 3) coefficients of E
    if basis.nodal:
        is_free = np.ones(sys_vt.n, bool)
        is_free[sys_vt.hanging] = False
        e_free = emission[is_free]
    else:
        # coefficients of E in the free dofs: exact, E is constant on each smoothing group
        e_free = emission[_free_rows(c)]
    nf = g[0].shape[0]
    batches = len(k)
    k_mean = [sum(k[b][ch] for b in range(batches)) / batches for ch in range(3)]
    g_mean = sum(g) / batches
    d_mean = d.mean(axis=0)
    sol = np.zeros((nf, 3))
    iters, resid = 0, 0.0
    for ch in range(3):
        x, it, r, used = solve(g_mean, k_mean[ch], d_mean[:, ch], solver, tol, max_iter)
        sol[:, ch] = x
        iters = max(iters, it)
        resid = max(resid, r)
    # jackknife: leave one batch out; each such system is nearly the full one, so it
    # converges like it and the spread honestly includes the solve's non-linearity
    batch_sol = np.zeros((batches, nf, 3))
    if batches > 1:
        for b in range(batches):
            g_loo = (g_mean * batches - g[b]) / (batches - 1)
            for ch in range(3):
                k_loo = (k_mean[ch] * batches - k[b][ch]) / (batches - 1)
                d_loo = (d_mean[:, ch] * batches - d[b, :, ch]) / (batches - 1)
                # to well below the noise it measures (which is >> 1e-5 in any bake)
                batch_sol[b, :, ch], *_ = solve(g_loo, k_loo, d_loo, solver, max(tol, 1e-5),
                                                max_iter, x0=sol[:, ch])
    total = sol + e_free
    # residual relative to the largest radiosity coefficient (emission included)
    resid = resid / max(float(np.max(np.abs(total), initial=0.0)), 1e-300)
    raw = np.asarray(c @ (total))
    raw_b = np.stack([np.asarray(c @ (batch_sol[b] + e_free)) for b in range(batches)])
    fld = _to_field(scene, sys_el, sys_vt, el, vt, basis, raw, raw_b, space)
    fld.info = {"solver": used, "iterations": int(iters), "residual": float(resid),
                "tolerance": float(tol), "batches": int(batches),
                "systemSize": int(nf)}
    return fld


def _free_rows(c: sp.csr_matrix) -> np.ndarray:
    """For each free dof (column of C), the raw dof that carries it with weight one."""
    coo = c.tocoo()
    order = np.lexsort((-coo.data, coo.col))
    col = coo.col[order]
    first = np.ones(col.size, bool)
    first[1:] = col[1:] != col[:-1]
    out = np.zeros(c.shape[1], np.int64)
    out[col[first]] = coo.row[order][first]
    return out


def _to_field(scene, sys_el, sys_vt, el, vt, basis, raw, raw_b, space) -> bases.Field:
    """Fields in the bake's own mesh from raw coefficients (n_raw, 3) and batch copies."""
    nb = raw_b.shape[0]

    def spread(a):
        """Jackknife standard error over leave-one-batch-out copies (axis 0)."""
        if nb < 2:
            return np.full(a.shape[1:], np.inf)
        return np.sqrt((nb - 1) / nb * np.sum((a - a.mean(axis=0)) ** 2, axis=0))

    e = len(el)
    if basis.elementwise:
        return basis.element_field(scene, el, raw[:e], spread(raw_b[:, :e]))
    if isinstance(basis, bases.LegendreBasis):
        m = space.m
        co = raw.reshape(-1, m, 3)[:e]
        co_b = raw_b.reshape(nb, -1, m, 3)[:, :e]
        rows, st = legendre.corner_reference(scene, el, vt)
        phi = legendre.values(scene.kind[el.patch[rows]] == QUAD, st[:, None, :],
                              basis.degree)[:, 0]
        corner_b = np.einsum("na,bnac->bnc", phi, co_b[:, rows])
        err_c = spread(co_b)
        return legendre.LegendreField(
            np.einsum("na,nac->nc", phi, co[rows]), spread(corner_b), "faceVarying",
            coeffs=co, coeff_stderr=err_c, degree=basis.degree,
            extra={"radiosity:coeffs": (co.reshape(e, -1), "uniform"),
                   "radiosity:coeffs:stderr": (err_c.reshape(e, -1), "uniform")})
    # vertex fields: map the bake's vertices into the system mesh's by their keys
    idx = np.arange(vt.n) if sys_vt is vt else np.searchsorted(sys_vt.keys, vt.keys)
    return bases.VertexField(raw[idx], spread(raw_b[:, idx]))
