"""Welded vertices of a mesh of elements: shared corners, hanging nodes, output faces."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from ..sampling import combine
from ..scene import QUAD, Scene
from .geometry import Points, corner_count, corner_reference, evaluate
from .quadtree import MAX_LEVEL, RES, Elements, refine

_KEY = np.dtype([(n, np.int64) for n in ("group", "type", "a", "b", "c")])


def vertex_keys(scene: Scene, patch: np.ndarray, uvi: np.ndarray) -> np.ndarray:
    """Canonical identity of patch-domain points, shared by every patch that touches them.

    A patch corner is named by its source point, a point on a patch edge by the edge's two
    source points and its dyadic position from the lower-numbered one, an interior point by
    its patch and (u,v). Points of different smoothing groups never coincide.

    Parameters
    ----------
    patch : (n,) int64
    uvi : (n, 2) int64

    Returns
    -------
    (n,) structured array of dtype ``_KEY``.
    """
    iu, iv = uvi[:, 0], uvi[:, 1]
    quad = scene.kind[patch] == QUAD
    pts = scene.points[patch]
    out = np.zeros(len(patch), dtype=_KEY)
    out["group"] = scene.group[patch]
    out["type"] = 2
    out["a"], out["b"], out["c"] = patch, iu, iv

    # (edge index, start corner, end corner, parameter) per domain boundary, per kind
    edge_start = np.full(len(patch), -1)
    tpar = np.zeros(len(patch), np.int64)
    corner = np.full(len(patch), -1)

    def on(mask, e, t):
        sel = mask & (edge_start < 0) & (corner < 0)
        edge_start[sel] = e
        tpar[sel] = t[sel]

    # corners first
    for k, (cu, cv) in enumerate([(0, 0), (RES, 0), (RES, RES), (0, RES)]):
        corner[quad & (iu == cu) & (iv == cv)] = k
    for k, (cu, cv) in enumerate([(0, 0), (RES, 0), (0, RES)]):
        corner[~quad & (iu == cu) & (iv == cv)] = k
    on(quad & (iv == 0), 0, iu)
    on(quad & (iu == RES), 1, iv)
    on(quad & (iv == RES), 2, RES - iu)
    on(quad & (iu == 0), 3, RES - iv)
    on(~quad & (iv == 0), 0, iu)
    on(~quad & (iu + iv == RES), 1, iv)
    on(~quad & (iu == 0), 2, RES - iv)

    nv = np.where(quad, 4, 3)
    rows = np.arange(len(patch))
    is_corner = corner >= 0
    is_edge = (edge_start >= 0) & ~is_corner
    r = rows[is_edge]
    t = tpar[is_edge]
    if scene.corner_key is None:
        out["type"][is_corner] = 0
        out["a"][is_corner] = pts[rows[is_corner], corner[is_corner]]
        out["b"][is_corner] = 0
        out["c"][is_corner] = 0
        pa = pts[r, edge_start[is_edge]]
        pb = pts[r, (edge_start[is_edge] + 1) % nv[is_edge]]
    else:
        # canonical keys: a patch may be part of a source face (an n-gon's corner patch)
        ck = scene.corner_key[patch[is_corner], corner[is_corner]]
        out["type"][is_corner] = ck[:, 0]
        out["a"][is_corner] = ck[:, 1]
        out["b"][is_corner] = ck[:, 2]
        out["c"][is_corner] = np.where(ck[:, 0] == 1, ck[:, 3] * (RES // 2), 0)
        ek = scene.edge_key[patch[r], edge_start[is_edge]]
        pa, pb = ek[:, 0], ek[:, 1]
        t = (ek[:, 2] * RES + t * (ek[:, 3] - ek[:, 2])) // 2
    swap = pa > pb
    out["type"][is_edge] = 1
    out["a"][is_edge] = np.where(swap, pb, pa)
    out["b"][is_edge] = np.where(swap, pa, pb)
    out["c"][is_edge] = np.where(swap, RES - t, t)
    return out


@dataclass
class VertexTable:
    """Welded vertices of a mesh of elements, with hanging-node constraints.

    Attributes
    ----------
    keys : (V,) structured, sorted
    corner_ids : (E, 4) int64
        Vertex of each element corner (triangles: -1 at corner 3).
    home_element : (V,) int64
        One element that has the vertex as a corner.
    home_corner : (V,) int64
        Which corner of ``home_element``.
    hanging : (H,) int64
        Vertices that lie inside an element edge (T-junctions).
    hang_ends : (H, 2) int64
        The two vertices of the edge each hanging vertex is constrained to (mean).
    face_counts : (E,) int64
        Corners of each output face, hanging vertices inserted so the mesh has no cracks.
    face_indices : (sum(face_counts),) int64
        Vertex ids of each output face, in winding order.
    face_uv : (sum(face_counts), 2) float64
        Patch (u,v) of each face corner in the face's own patch (for faceVarying data).
    hang_depth : (E,) int64
        How many levels finer the finest neighbour along an edge is (0: conforming); a
        2:1 balanced tree has no element above 1.
    """

    keys: np.ndarray
    corner_ids: np.ndarray
    home_element: np.ndarray
    home_corner: np.ndarray
    hanging: np.ndarray
    hang_ends: np.ndarray
    face_counts: np.ndarray
    face_indices: np.ndarray
    face_uv: np.ndarray
    hang_depth: np.ndarray

    @property
    def n(self) -> int:
        return int(self.keys.shape[0])

    def constraint_matrix(self) -> sp.csr_matrix:
        """C (V, F): all vertex values from the free ones, ``values = C @ free``.

        A hanging vertex takes the mean of its edge's ends; chains of hanging vertices
        (unbalanced trees) resolve by fixed-point iteration, exact after tree-depth steps.
        """
        v = self.n
        is_free = np.ones(v, bool)
        is_free[self.hanging] = False
        free = np.flatnonzero(is_free)
        p = sp.csr_matrix((np.ones(free.size), (free, np.arange(free.size))), shape=(v, free.size))
        if self.hanging.size == 0:
            return p
        rows = np.repeat(self.hanging, 2)
        h = sp.csr_matrix((np.full(rows.size, 0.5), (rows, self.hang_ends.ravel())), shape=(v, v))
        c = p
        for _ in range(MAX_LEVEL + 1):
            nxt = (p + h @ c).tocsr()
            if (nxt != c).nnz == 0:
                break
            c = nxt
        return c


def _unique_keys(keys: np.ndarray):
    """``np.unique(keys, return_index=True, return_inverse=True)`` for ``_KEY`` arrays, by a
    stable lexsort of the int64 fields (numpy sorts structured arrays by generic comparisons,
    ~10x slower at a million elements). Same table order: lexicographic in field order."""
    n = keys.size
    if n == 0:
        return keys[:0], np.zeros(0, np.int64), np.zeros(0, np.int64)
    order = np.lexsort(tuple(keys[f] for f in reversed(_KEY.names)))
    sk = keys[order]
    new = np.ones(n, bool)
    new[1:] = sk[1:] != sk[:-1]
    inverse = np.empty(n, np.int64)
    inverse[order] = np.cumsum(new) - 1
    return sk[new], order[new], inverse


def _key_hash(keys: np.ndarray) -> np.ndarray:
    """One uint64 per ``_KEY`` (a hash of all fields): (n,)."""
    h = keys[_KEY.names[0]].astype(np.uint64)
    for f in _KEY.names[1:]:
        h = combine(h, keys[f].astype(np.uint64))
    return h


class _KeyIndex:
    """Positions of keys in a sorted ``_KEY`` table, looked up by hash and checked exactly."""

    def __init__(self, table: np.ndarray):
        self.table = table
        h = _key_hash(table)
        self.order = np.argsort(h, kind="stable")
        self.h = h[self.order]
        # two table keys with one hash would hide the second: then search the table itself
        self.by_hash = bool(np.all(self.h[1:] != self.h[:-1]))

    def find(self, q: np.ndarray) -> np.ndarray:
        """Index of each key of ``q`` in the table, -1 where absent: (n,) int64."""
        table = self.table
        if table.size == 0:
            return np.full(q.shape, -1)
        if not self.by_hash:
            i = np.minimum(np.searchsorted(table, q), table.size - 1)
            return np.where(_same_keys(table[i], q), i, -1)
        hq = _key_hash(q)
        j = np.minimum(np.searchsorted(self.h, hq), table.size - 1)
        i = self.order[j]
        return np.where((self.h[j] == hq) & _same_keys(table[i], q), i, -1)


def _same_keys(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a == b`` for ``_KEY`` arrays, field by field (numpy compares structured arrays
    element by element through generic code, ~30x slower): (n,) bool."""
    same = a[_KEY.names[0]] == b[_KEY.names[0]]
    for f in _KEY.names[1:]:
        same &= a[f] == b[f]
    return same


def _finer_nearby(scene: Scene, el: Elements) -> np.ndarray:
    """Whether a finer element may touch each element: (E,) bool.

    A vertex inside an element's edge is a corner of a finer element of the same patch
    (a ``type 2`` key) or, on the patch's boundary, of one on a patch with the same source
    edge (a ``type 1`` key of its two source points). So only elements whose own patch, or
    a patch sharing a source point with it, holds a finer element need the hanging-node
    search: on dense meshes of one element per face that is almost none. Valid where patch
    corners are source points (``scene.corner_key`` is None)."""
    pmax = np.full(scene.n_patches, -1, np.int64)
    np.maximum.at(pmax, el.patch, el.level)
    pts = scene.points
    valid = pts >= 0
    ptmax = np.full(int(pts.max()) + 1 if valid.any() else 1, -1, np.int64)
    np.maximum.at(ptmax, pts[valid], np.broadcast_to(pmax[:, None], pts.shape)[valid])
    near = np.maximum(pmax, np.where(valid, ptmax[np.maximum(pts, 0)], -1).max(axis=1))
    return el.level < near[el.patch]


def vertices(scene: Scene, el: Elements) -> VertexTable:
    """Weld element corners into shared vertices and find hanging nodes."""
    ne = len(el)
    nv = corner_count(scene, el)
    flat_patch = np.repeat(el.patch, 4)
    keys = vertex_keys(scene, flat_patch, el.uvi.reshape(-1, 2))
    table, first, inverse = _unique_keys(keys)
    index = _KeyIndex(table)
    corner_ids = inverse.reshape(ne, 4).astype(np.int64)
    corner_ids[nv == 3, 3] = -1
    home_element = first // 4
    home_corner = first % 4

    # Walk every element edge, looking for existing vertices at dyadic midpoints.
    hang, ends, h_el, h_edge, h_t, h_uv = [], [], [], [], [], []
    e_idx = np.repeat(np.arange(ne), 4)
    k_idx = np.tile(np.arange(4), ne)
    # A vertex at the level-(l + g) midpoint of a level-l element's edge is the corner of an
    # element of level l + g or finer (dyadic positions): edges of the finest level have
    # none, and a uniform mesh skips the search.
    top = int(el.level.max()) if ne else 0
    keep = (k_idx < nv[e_idx]) & (el.level[e_idx] < top)
    if scene.corner_key is None and ne:
        keep &= _finer_nearby(scene, el)[e_idx]
    e_idx, k_idx = e_idx[keep], k_idx[keep]
    a_uv = el.uvi[e_idx, k_idx]
    b_uv = el.uvi[e_idx, (k_idx + 1) % nv[e_idx]]
    a_id = corner_ids[e_idx, k_idx]
    b_id = corner_ids[e_idx, (k_idx + 1) % nv[e_idx]]
    t0 = np.zeros(e_idx.size)
    t1 = np.ones(e_idx.size)
    hang_depth = np.zeros(ne, np.int64)
    generation = 0
    while e_idx.size:
        summ = a_uv + b_uv
        ok = np.all(summ % 2 == 0, axis=1) & (el.level[e_idx] + generation < top)
        e_idx, k_idx, a_uv, b_uv, a_id, b_id, t0, t1, summ = (
            x[ok] for x in (e_idx, k_idx, a_uv, b_uv, a_id, b_id, t0, t1, summ))
        m_uv = summ // 2
        m_id = index.find(vertex_keys(scene, el.patch[e_idx], m_uv))
        found = m_id >= 0
        if not np.any(found):
            break
        e_idx, k_idx, a_uv, b_uv, a_id, b_id, t0, t1, m_uv, m_id = (
            x[found] for x in (e_idx, k_idx, a_uv, b_uv, a_id, b_id, t0, t1, m_uv, m_id))
        tm = 0.5 * (t0 + t1)
        generation += 1
        hang_depth[e_idx] = generation
        hang.append(m_id)
        ends.append(np.stack([a_id, b_id], 1))
        h_el.append(e_idx)
        h_edge.append(k_idx)
        h_t.append(tm)
        h_uv.append(m_uv)
        e_idx = np.concatenate([e_idx, e_idx])
        k_idx = np.concatenate([k_idx, k_idx])
        a_uv, b_uv = np.concatenate([a_uv, m_uv]), np.concatenate([m_uv, b_uv])
        a_id, b_id = np.concatenate([a_id, m_id]), np.concatenate([m_id, b_id])
        t0, t1 = np.concatenate([t0, tm]), np.concatenate([tm, t1])

    if hang:
        hang_all = np.concatenate(hang)
        ends_all = np.concatenate(ends)
        uniq, first_h = np.unique(hang_all, return_index=True)
        hanging, hang_ends = uniq, ends_all[first_h]
        ins_el, ins_edge, ins_t = np.concatenate(h_el), np.concatenate(h_edge), np.concatenate(h_t)
        ins_id = hang_all
        ins_uv = np.concatenate(h_uv)
    else:
        hanging = np.zeros(0, np.int64)
        hang_ends = np.zeros((0, 2), np.int64)
        ins_el = ins_edge = ins_id = np.zeros(0, np.int64)
        ins_t = np.zeros(0)
        ins_uv = np.zeros((0, 2), np.int64)

    # Faces: corners (t = 0 on their outgoing edge) interleaved with hanging points.
    c_el = np.repeat(np.arange(ne), 4)
    c_k = np.tile(np.arange(4), ne)
    keepc = c_k < nv[c_el]
    all_el = np.concatenate([c_el[keepc], ins_el])
    all_edge = np.concatenate([c_k[keepc], ins_edge])
    all_t = np.concatenate([np.zeros(int(keepc.sum())), ins_t])
    all_id = np.concatenate([corner_ids[c_el[keepc], c_k[keepc]], ins_id])
    all_uv = np.concatenate([el.uvi[c_el[keepc], c_k[keepc]], ins_uv]).astype(np.float64) / RES
    order = np.lexsort((all_t, all_edge, all_el))
    face_counts = np.bincount(all_el, minlength=ne).astype(np.int64)
    return VertexTable(table, corner_ids, home_element.astype(np.int64),
                       home_corner.astype(np.int64), hanging.astype(np.int64),
                       hang_ends.astype(np.int64), face_counts, all_id[order].astype(np.int64),
                       all_uv[order], hang_depth)


def balance(scene: Scene, el: Elements) -> Elements:
    """Refine until no element has a neighbour more than one level finer (2:1 balance)."""
    for _ in range(MAX_LEVEL):
        bad = vertices(scene, el).hang_depth > 1
        if not np.any(bad):
            break
        el = refine(scene, el, bad)
    return el


def vertex_points(scene: Scene, el: Elements, vt: VertexTable, local: bool = False) -> Points:
    """Position, normal and patch (u,v) of every vertex, from its home element: (V, 1, ...)."""
    home = el.take(vt.home_element)
    st = corner_reference(scene, home)[np.arange(vt.n), vt.home_corner][:, None, :]
    return evaluate(scene, home, st, local=local)
