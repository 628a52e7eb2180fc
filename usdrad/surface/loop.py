"""Loop subdivision with OpenSubdiv's creasing rules, as sparse matrices.

Like :mod:`usdrad.surface.catmark`, every operation is linear in the vertex data: one Loop
step of a whole triangle mesh (:func:`refine`) and the limit positions of its vertices
(:func:`limit_rows`) are ``scipy.sparse`` matrices over the parent level's vertices. Rules,
as OpenSubdiv's Sdc defines them for the Loop scheme and uniform creasing:

* edge point: smooth ``3/8 (a + b) + 1/8 (c + d)`` (``c``, ``d``: the vertices opposite the
  edge), sharp (sharpness >= 1, boundaries) the midpoint, and ``s * sharp + (1 - s) *
  smooth`` in between;
* vertex point: Smooth/Dart (0 or 1 sharp edges) ``(1 - n beta) v + beta sum(e)`` with
  ``beta = (5/8 - (3/8 + cos(2 pi / n) / 4)^2) / n`` (1/16 at the regular valence 6),
  Crease (2 sharp edges) ``3/4 v + (a + b) / 8``, Corner (more, or a sharp vertex) ``v``;
  where the child's rule differs the two masks are blended by the fractional weight, as
  for Catmull-Clark;
* limits: smooth ``(1 - n chi) v + chi sum(e)`` with ``chi = 1 / (n + 3 / (8 beta))``
  (1/12 at valence 6), crease ``(a + 4 v + b) / 6``, corner ``v``.

Sharpness decays by one per step (infinitely sharp edges and boundaries stay).

:func:`surface` bakes a Loop mesh as flat triangles: ``k`` uniform steps, every vertex moved
to its limit position. ``k`` is the smallest level whose estimated distance to the limit
surface (:func:`flatness`) is within a tolerance of the mesh's extent, within a budget of
triangles; the estimate is twice the largest gap between an edge's midpoint and the limit
point of the next level's vertex on that edge. (On a quadratic surface the gap inside a flat
triangle is a quadratic in its barycentrics that vanishes at the corners, at most 4/3 of the
largest midpoint gap; the factor 2 covers coarse levels, where the surface is further from
quadratic: measured against three and four further levels, the octahedron's and the
tetrahedron's true gaps are at most 0.78 of the estimate, ``tests/test_loop.py``.)
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from .catmark import CORNER, CREASE, DART, SMOOTH, _coo, vertex_rule
from .halfedge import Mesh, decrement
from .tree import _crop, _ring

#: Distance to the limit surface aimed at, as a fraction of the mesh's extent (diagonal).
TOLERANCE = 1e-3

#: Most triangles of one baked Loop mesh (each becomes a patch): the level stops below it.
TRIANGLE_BUDGET = 100_000

#: Deepest uniform refinement.
MAX_LEVELS = 6


def smooth_weight(n: np.ndarray) -> np.ndarray:
    """Loop's edge weight ``beta`` of a smooth vertex of valence ``n`` (as OpenSubdiv computes
    it; exactly 1/16 at 6): (k,) float64."""
    n = np.asarray(n, np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        b = 0.375 + 0.25 * np.cos(2.0 * np.pi / n)
        w = (0.625 - b * b) / n
    return np.where(n == 6, 1.0 / 16.0, w)


def limit_weight(n: np.ndarray) -> np.ndarray:
    """Edge weight ``chi = 1 / (n + 3 / (8 beta))`` of Loop's smooth limit mask (1/12 at 6):
    (k,) float64."""
    n = np.asarray(n, np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        w = 1.0 / (n + 3.0 / (8.0 * smooth_weight(n)))
    return np.where(n == 6, 1.0 / 12.0, w)


def _edge_faces(mesh: Mesh) -> tuple[np.ndarray, np.ndarray]:
    """The two half-edges of every edge (the second -1 on a boundary): two (E,) int64."""
    ne = mesh.edges.shape[0]
    order = np.argsort(mesh.edge, kind="stable")
    first = np.searchsorted(mesh.edge[order], np.arange(ne))
    h0 = order[first]
    h1 = np.full(ne, -1, np.int64)
    two = mesh.edge_faces >= 2
    h1[two] = order[first[two] + 1]
    return h0, h1


def _vertex_terms(mesh: Mesh, rule: np.ndarray, ends: np.ndarray, scale: np.ndarray,
                  ev: np.ndarray, ew: np.ndarray, n_faces: np.ndarray):
    """Triplets (row, col, w) of Loop's refinement masks of every vertex under ``rule`` (n,),
    each scaled by ``scale`` (n,)."""
    rows, cols, ws = [], [], []
    smooth = (rule == SMOOTH) | (rule == DART)
    sm = np.flatnonzero(smooth)
    beta = smooth_weight(np.maximum(n_faces, 1))
    rows.append(sm)
    cols.append(sm)
    ws.append(scale[sm] * (1.0 - n_faces[sm] * beta[sm]))
    sel = np.flatnonzero(smooth[ev])
    rows.append(ev[sel])
    cols.append(ew[sel])
    ws.append(scale[ev[sel]] * beta[ev[sel]])
    cr = np.flatnonzero(rule == CREASE)
    rows += [cr, cr, cr]
    cols += [cr, ends[cr, 0], ends[cr, 1]]
    ws += [0.75 * scale[cr], 0.125 * scale[cr], 0.125 * scale[cr]]
    co = np.flatnonzero(rule == CORNER)
    rows.append(co)
    cols.append(co)
    ws.append(scale[co])
    return rows, cols, ws


@dataclass
class LoopStep:
    """One Loop step of a whole triangle mesh.

    Attributes
    ----------
    child : Mesh
        ``4 F`` triangles: face ``f``'s children are ``4 f + s``, ``s`` = 0, 1, 2 at its
        corners ``[V0, E0, E2]``, ``[E0, V1, E1]``, ``[E2, E1, V2]`` and 3 in the middle
        ``[E1, E2, E0]`` (``E_i`` the point on the edge from corner i to corner i + 1).
        Child vertices: the parent's vertex points (same numbers), then one edge point per
        parent edge (``n + edge``).
    matrix : (child.n, parent.n) csr_matrix
        Child vertices from parent vertices.
    """

    child: Mesh
    matrix: sp.csr_matrix


#: Corners of each child triangle among (V0, V1, V2, E0, E1, E2).
_CHILD = np.array([[0, 3, 5], [3, 1, 4], [5, 4, 2], [4, 5, 3]])


def refine(mesh: Mesh) -> LoopStep:
    """One Loop step of ``mesh`` (all faces triangles, manifold)."""
    n, ne = mesh.n, mesh.edges.shape[0]
    ids = np.arange(ne)
    ev = np.concatenate([mesh.edges[:, 0], mesh.edges[:, 1]])
    ew = np.concatenate([mesh.edges[:, 1], mesh.edges[:, 0]])
    ee = np.concatenate([ids, ids])
    n_faces = np.bincount(mesh.verts, minlength=n).astype(np.float64)
    rows, cols, ws = [], [], []

    # edge points
    h0, h1 = _edge_faces(mesh)
    a, b = mesh.edges[:, 0], mesh.edges[:, 1]
    s = np.clip(mesh.edge_sharp, 0.0, 1.0)
    smooth = (h1 >= 0) & (s < 1.0)
    vw = np.where(smooth, 0.5 * s + 0.375 * (1.0 - s), 0.5)
    r = n + ids
    rows += [r, r]
    cols += [a, b]
    ws += [vw, vw]
    se = np.flatnonzero(smooth)
    for h in (h0[se], h1[se]):
        rows.append(r[se])
        cols.append(mesh.verts[mesh.prev[h]])
        ws.append(0.125 * (1.0 - s[se]))

    # vertex points: parent rule, child rule, blended where they differ (as catmark)
    vs = mesh.vert_sharp
    p_cnt, p_ends = mesh.sharp_ends(mesh.edge_sharp)
    c_cnt, c_ends = mesh.sharp_ends(decrement(mesh.edge_sharp))
    p_rule = vertex_rule(p_cnt, vs)
    c_rule = vertex_rule(c_cnt, decrement(vs))
    unused = n_faces == 0
    p_rule = np.where(unused, CORNER, p_rule)
    c_rule = np.where(unused, CORNER, c_rule)
    differ = (p_rule != c_rule) & (p_rule != SMOOTH) & (p_rule != DART)
    frac = np.zeros(n)
    if np.any(differ):
        gone = (vs > 0) & (decrement(vs) <= 0)
        tsum = np.where(gone, vs, 0.0)
        tcnt = gone.astype(np.float64)
        es = mesh.edge_sharp[ee]
        trans = (es > 0) & (es <= 1.0)
        np.add.at(tsum, ev[trans], es[trans])
        np.add.at(tcnt, ev[trans], 1.0)
        frac = np.where(tcnt > 0, np.minimum(tsum / np.maximum(tcnt, 1), 1.0), 0.0)
    pw = np.where(differ, frac, 1.0)
    for rule, ends, scale in ((p_rule, p_ends, pw), (c_rule, c_ends, 1.0 - pw)):
        rule = np.where(scale != 0, rule, 0)
        rr, cc, ww = _vertex_terms(mesh, rule, ends, scale, ev, ew, n_faces)
        rows += rr
        cols += cc
        ws += ww
    matrix = _coo(rows, cols, ws, (n + ne, n))

    # child topology: corner k of a face is half-edge start + k, edge E_k its edge
    h = mesh.start[:, None] + np.arange(3)[None]                       # (F, 3)
    six = np.concatenate([mesh.verts[h], n + mesh.edge[h]], axis=1)     # V0..2, E0..2
    child_verts = six[:, _CHILD].reshape(-1)
    sk = decrement(mesh.he_sharp[h])                                   # (F, 3) half-edge k
    z = np.zeros(len(sk))
    child_sharp = np.stack([sk[:, 0], z, sk[:, 2], sk[:, 0], sk[:, 1], z,
                            z, sk[:, 1], sk[:, 2], z, z, z], 1).reshape(-1)
    vert_sharp = np.concatenate([decrement(vs), np.zeros(ne)])
    child = Mesh(np.full(4 * mesh.n_faces, 3, np.int64), child_verts, n + ne, child_sharp,
                 vert_sharp)
    return LoopStep(child, matrix)


def child_bary(bary: np.ndarray) -> np.ndarray:
    """Corners of the children of triangles, from the triangles' corners: ``bary`` (F, 3, C)
    (any coordinates, e.g. barycentrics in a control face) -> (4 F, 3, C), in
    :class:`LoopStep`'s order."""
    c = np.asarray(bary, np.float64)
    six = np.concatenate([c, 0.5 * (c + np.roll(c, -1, axis=1))], axis=1)
    return six[:, _CHILD].reshape(-1, 3, c.shape[2])


def limit_rows(mesh: Mesh) -> sp.csr_matrix:
    """Limit positions of every vertex as rows over ``mesh``'s vertices: (n, n)."""
    n = mesh.n
    cnt, ends = mesh.sharp_ends(mesh.edge_sharp)
    rule = vertex_rule(cnt, mesh.vert_sharp)
    n_faces = np.bincount(mesh.verts, minlength=n).astype(np.float64)
    sm = (rule == SMOOTH) | (rule == DART)
    rule = np.where(sm & (n_faces <= 2), CORNER, rule)
    sm = (rule == SMOOTH) | (rule == DART)
    chi = limit_weight(np.maximum(n_faces, 3))
    ev = np.concatenate([mesh.edges[:, 0], mesh.edges[:, 1]])
    ew = np.concatenate([mesh.edges[:, 1], mesh.edges[:, 0]])
    i = np.flatnonzero(sm)
    sel = np.flatnonzero(sm[ev])
    c = np.flatnonzero(rule == CREASE)
    k = np.flatnonzero(rule == CORNER)
    rows = [i, ev[sel], c, c, c, k]
    cols = [i, ew[sel], c, ends[c, 0], ends[c, 1], k]
    ws = [1.0 - n_faces[i] * chi[i], chi[ev[sel]], np.full(c.size, 2.0 / 3.0),
          np.full(c.size, 1.0 / 6.0), np.full(c.size, 1.0 / 6.0), np.ones(k.size)]
    return _coo(rows, cols, ws, (n, n))


def uniform(mesh: Mesh, levels: int):
    """``levels`` Loop steps of a whole mesh: (level mesh, (n_k, n) csr_matrix of its vertices
    from the control points, root control face (F_k,), corners of each triangle in the
    barycentrics of its root face (F_k, 3, 3))."""
    f = mesh.n_faces
    face = np.arange(f)
    bary = np.broadcast_to(np.eye(3), (f, 3, 3)).copy()
    s_mat = sp.identity(mesh.n, format="csr")
    for _ in range(levels):
        step = refine(mesh)
        s_mat = (step.matrix @ s_mat).tocsr()
        mesh = step.child
        face = np.repeat(face, 4)
        bary = child_bary(bary)
    return mesh, s_mat, face, bary


def flatness(mesh: Mesh, step: LoopStep, limit: np.ndarray, live: np.ndarray) -> float:
    """Estimated largest distance between ``mesh``'s triangles with their corners at the
    limit and the limit surface: twice the largest gap between the midpoint of an edge of a
    ``live`` (F,) triangle and the limit point ``limit`` (child.n, 3) of ``step``'s vertex on
    that edge (child vertex ``n + edge``; vertex points keep their numbers and limits)."""
    e = np.unique(mesh.edge[np.repeat(live, 3)])
    if e.size == 0:
        return 0.0
    a, b = mesh.edges[e, 0], mesh.edges[e, 1]
    gap = np.linalg.norm(limit[mesh.n + e] - 0.5 * (limit[a] + limit[b]), axis=1)
    return float(2.0 * gap.max())


def sampled_flatness(mesh: Mesh, x: np.ndarray, live: np.ndarray, budget: int):
    """:func:`flatness` of a mesh too big to refine whole, on every s-th live triangle:
    only their two-ring (every point a step of theirs reads) is cropped and refined, to
    about ``budget`` triangles. ``x`` (n, 3) positions, ``live`` (F,) bool. Returns (bound,
    number of triangles sampled)."""
    faces = np.flatnonzero(live)
    if faces.size == 0:
        return 0.0, 0
    # a two-ring holds about 40 triangles; its step, 4 times that
    stride = max(1, int(np.ceil(faces.size * 160 / max(budget, 1))))
    sample = faces[::stride]
    sub, kept, face_map = _crop(mesh, _ring(mesh, _ring(mesh, sample)))
    step = refine(sub)
    xc = step.matrix @ x[kept]
    mine = np.zeros(sub.n_faces, bool)
    mine[face_map[sample]] = True
    return flatness(sub, step, limit_rows(step.child) @ xc, mine), int(sample.size)


@dataclass
class LoopSurface:
    """A Loop mesh baked as flat triangles whose corners lie on its limit surface.

    Attributes
    ----------
    levels : int
        Uniform Loop steps taken.
    tris : (T, 3) int64
        Corners of the live (not hole) triangles of that level, as rows of ``stencil``.
    face : (T,) int64
        Control face each triangle lies in.
    bary : (T, 3, 3) float64
        Each corner in barycentric coordinates of its control face's corners (for data that
        are linear over a face: ``varying`` and ``faceVarying`` primvars, texture st).
    stencil : (n_k, n) csr_matrix
        Limit positions of the level's vertices from the control points (applied to points
        and ``vertex`` primvars alike).
    bound : float
        Estimated distance of the triangles from the limit surface (:func:`flatness`), in the
        units of the points the level was chosen with; past the budget (the next level over 4
        times it) measured on a sample of the triangles (:func:`sampled_flatness`).
    index : (T,) int64
        Each triangle's index among the level's faces (``4^k f + ...``, :class:`LoopStep`).
    sampled : int
        Live triangles whose edges ``bound`` was measured on (all of them within the budget).
    """

    levels: int
    tris: np.ndarray
    face: np.ndarray
    bary: np.ndarray
    stencil: sp.csr_matrix
    bound: float
    index: np.ndarray
    sampled: int


def surface(mesh: Mesh, points: np.ndarray, holes: np.ndarray | None = None, *,
            tolerance: float | None = None, budget: int | None = None,
            max_levels: int | None = None, levels: int | None = None) -> LoopSurface:
    """Flat triangles on the limit of a Loop mesh (all faces triangles, manifold).

    ``points`` (n, 3) choose the level: the smallest whose :func:`flatness` is within
    ``tolerance`` of the points' extent, stopping at ``max_levels`` or before the live
    triangles would pass ``budget`` (None: :data:`TOLERANCE`, :data:`MAX_LEVELS`,
    :data:`TRIANGLE_BUDGET`). ``levels`` fixes it instead. ``holes`` (F,) bool: faces that
    shape their neighbours but are not part of the surface.
    """
    tolerance = TOLERANCE if tolerance is None else tolerance
    budget = TRIANGLE_BUDGET if budget is None else budget
    max_levels = MAX_LEVELS if max_levels is None else max_levels
    f0 = mesh.n_faces
    holes = np.zeros(f0, bool) if holes is None else np.asarray(holes, bool)
    live0 = int(np.count_nonzero(~holes))
    pts = np.asarray(points, np.float64)
    extent = float(np.linalg.norm(np.ptp(pts, axis=0))) if len(pts) else 0.0
    face = np.arange(f0)
    bary = np.broadcast_to(np.eye(3), (f0, 3, 3)).copy()
    s_mat = sp.identity(mesh.n, format="csr")
    x = pts
    k = 0
    bound = float("nan")
    while True:
        live = ~holes[face]
        last = levels is not None and k >= levels
        if live0 * 4 ** (k + 1) <= 4 * budget:
            step = refine(mesh)
            xc = step.matrix @ x
            bound = flatness(mesh, step, limit_rows(step.child) @ xc, live)
            sampled = int(np.count_nonzero(live))
        else:
            step = None
            bound, sampled = sampled_flatness(mesh, x, live, budget)
        done = last if levels is not None else (
            k >= max_levels or live0 * 4 ** (k + 1) > budget or bound <= tolerance * extent)
        if done:
            break
        s_mat = (step.matrix @ s_mat).tocsr()
        x = xc
        mesh = step.child
        face = np.repeat(face, 4)
        bary = child_bary(bary)
        k += 1
    live = np.flatnonzero(~holes[face])
    h = mesh.start[live][:, None] + np.arange(3)[None]
    stencil = (limit_rows(mesh) @ s_mat).tocsr()
    stencil.eliminate_zeros()
    return LoopSurface(k, mesh.verts[h], face[live], bary[live], stencil, bound, live,
                       sampled)
