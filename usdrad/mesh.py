"""Quadtree elements in each patch's (u,v) domain, and their map back to 3D.

An element is a node of a per-patch quadtree. Its corners are stored as exact dyadic
integers in the patch domain (``uv = uvi / RES``), so children, shared vertices and
hanging nodes are found by integer arithmetic, never by comparing floats:

* quad patches split an axis-aligned (u,v) rectangle into four;
* triangle patches split a (u,v) triangle at its edge midpoints into four (the middle child
  keeps the parent's winding).

Within an element a reference coordinate (s,t) (unit square, or the unit right triangle)
maps affinely to (u,v), which maps to 3D bilinearly (quad) or affinely (triangle).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from .scene import QUAD, TRI, Scene

DEPTH = 24
RES = 1 << DEPTH
MAX_LEVEL = DEPTH - 2
#: Quadrature points evaluated at once by :func:`areas` (bounds its working memory).
AREA_BLOCK_POINTS = 1 << 18


@dataclass
class Elements:
    """Leaves of the per-patch quadtrees.

    Attributes
    ----------
    patch : (E,) int64
        Patch index.
    level : (E,) int64
        Depth in the patch's quadtree (root 0).
    code : (E,) int64
        Node code: root 1, child ``4 * parent + k``; unique within a patch.
    uvi : (E, 4, 2) int64
        Dyadic corners in the patch domain; triangles repeat corner 2 as corner 3.
    """

    patch: np.ndarray
    level: np.ndarray
    code: np.ndarray
    uvi: np.ndarray

    def __len__(self) -> int:
        return int(self.patch.shape[0])

    def take(self, idx) -> Elements:
        return Elements(self.patch[idx], self.level[idx], self.code[idx], self.uvi[idx])

    @staticmethod
    def concat(parts: list[Elements]) -> Elements:
        return Elements(*(np.concatenate([getattr(p, f) for p in parts])
                          for f in ("patch", "level", "code", "uvi")))

    def order(self) -> Elements:
        """Canonical order (patch, then code), independent of how the tree was built."""
        return self.take(np.lexsort((self.code, self.patch)))


def roots(scene: Scene, patches: np.ndarray | None = None) -> Elements:
    """One element per patch (all, or the indices ``patches``), covering its whole domain."""
    idx = np.arange(scene.n_patches, dtype=np.int64) if patches is None else \
        np.asarray(patches, dtype=np.int64)
    p = idx.size
    quad = np.array([[0, 0], [RES, 0], [RES, RES], [0, RES]], dtype=np.int64)
    tri = np.array([[0, 0], [RES, 0], [0, RES], [0, RES]], dtype=np.int64)
    uvi = np.where((scene.kind[idx] == QUAD)[:, None, None], quad[None], tri[None])
    return Elements(idx, np.zeros(p, np.int64), np.ones(p, np.int64), uvi.astype(np.int64))


def children(scene: Scene, el: Elements) -> Elements:
    """The four children of every element, child k of element i at index ``4*i + k``."""
    c = el.uvi
    is_quad = scene.kind[el.patch] == QUAD
    m01 = (c[:, 0] + c[:, 1]) // 2
    m12 = (c[:, 1] + c[:, 2]) // 2
    m20 = (c[:, 2] + c[:, 0]) // 2
    centre = (c[:, 0] + c[:, 2]) // 2
    m23 = (c[:, 2] + c[:, 3]) // 2
    m30 = (c[:, 3] + c[:, 0]) // 2
    quad_kids = np.stack([
        np.stack([c[:, 0], m01, centre, m30], 1),
        np.stack([m01, c[:, 1], m12, centre], 1),
        np.stack([centre, m12, c[:, 2], m23], 1),
        np.stack([m30, centre, m23, c[:, 3]], 1),
    ], 1)
    tri_kids = np.stack([
        np.stack([c[:, 0], m01, m20, m20], 1),
        np.stack([m01, c[:, 1], m12, m12], 1),
        np.stack([m20, m12, c[:, 2], c[:, 2]], 1),
        np.stack([m12, m20, m01, m01], 1),
    ], 1)
    kids = np.where(is_quad[:, None, None, None], quad_kids, tri_kids).reshape(-1, 4, 2)
    return Elements(np.repeat(el.patch, 4), np.repeat(el.level + 1, 4),
                    (4 * el.code[:, None] + np.arange(4)[None]).reshape(-1), kids)


def refine(scene: Scene, el: Elements, mask: np.ndarray) -> Elements:
    """Replace the elements where ``mask`` (E,) is true by their children."""
    if not np.any(mask):
        return el
    if np.any(el.level[mask] >= MAX_LEVEL):
        raise ValueError(f"quadtree depth is limited to {MAX_LEVEL}")
    return Elements.concat([el.take(~mask), children(scene, el.take(mask))]).order()


def uniform(scene: Scene, level, patches: np.ndarray | None = None) -> Elements:
    """Patches refined to a uniform depth: 4**level elements per patch.

    ``level`` is one depth for all, or (P,) depths per patch; ``patches`` selects which
    patches get elements (default all).
    """
    depth = np.broadcast_to(np.asarray(level, dtype=np.int64), (scene.n_patches,))
    if np.any(depth < 0) or np.any(depth > MAX_LEVEL):
        raise ValueError(f"level must lie in 0..{MAX_LEVEL}")
    el = roots(scene, patches)
    while True:
        mask = el.level < depth[el.patch]
        if not np.any(mask):
            return el.order()
        el = Elements.concat([el.take(~mask), children(scene, el.take(mask))])


# --------------------------------------------------------------------------- geometry

def quadrature(order: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Gauss rules on both reference domains with the same point count ``order**2``.

    Returns
    -------
    quad_pts, quad_w : (q, 2), (q,)
        Tensor Gauss-Legendre on the unit square (weights sum to 1).
    tri_pts, tri_w : (q, 2), (q,)
        Collapsed (Duffy) Gauss on the unit right triangle (weights sum to 1/2).
    """
    x, w = np.polynomial.legendre.leggauss(order)
    x = 0.5 * (x + 1.0)
    w = 0.5 * w
    a, b = np.meshgrid(x, x, indexing="ij")
    wa, wb = np.meshgrid(w, w, indexing="ij")
    qp = np.stack([a.ravel(), b.ravel()], 1)
    qw = (wa * wb).ravel()
    tp = np.stack([a.ravel(), b.ravel() * (1.0 - a.ravel())], 1)
    tw = qw * (1.0 - a.ravel())
    return qp, qw, tp, tw


def element_uv(el: Elements, st: np.ndarray) -> np.ndarray:
    """Patch (u,v) of reference points: ``st`` (E, q, 2) -> (E, q, 2).

    The element's reference frame is affine: ``uv = c0 + s (c1 - c0) + t (c_last - c0)``,
    with ``c_last`` corner 3 for quads and corner 2 for triangles (stored equal to 3).
    """
    c = el.uvi.astype(np.float64) / RES
    a = c[:, 1] - c[:, 0]
    b = c[:, 3] - c[:, 0]
    return c[:, None, 0] + st[..., :1] * a[:, None] + st[..., 1:] * b[:, None]


def patch_map(kind: np.ndarray, corners: np.ndarray, uv: np.ndarray):
    """Position and tangents on patches.

    Parameters
    ----------
    kind : (E,) int
    corners : (E, 4, 3) float64
    uv : (E, q, 2) float64

    Returns
    -------
    x, xu, xv : (E, q, 3) float64
    """
    quad = kind == QUAD
    if np.all(quad) or not np.any(quad):  # one kind (the usual case): evaluate it alone
        return _patch_map_kind(bool(quad.all()) if quad.size else True, corners, uv)
    out = [np.empty(uv.shape[:-1] + (3,)) for _ in range(3)]
    for mask, is_quad in ((quad, True), (~quad, False)):
        for o, part in zip(out, _patch_map_kind(is_quad, corners[mask], uv[mask])):
            o[mask] = part
    return tuple(out)


def _patch_map_kind(is_quad: bool, corners: np.ndarray, uv: np.ndarray):
    u = uv[..., 0:1]
    v = uv[..., 1:2]
    c0, c1, c2, c3 = (corners[:, None, i] for i in range(4))
    if not is_quad:
        e1, e2 = c1 - c0, c2 - c0
        shape = np.broadcast_shapes(u.shape[:-1] + (3,), e1.shape)
        return c0 + u * e1 + v * e2, np.broadcast_to(e1, shape), np.broadcast_to(e2, shape)
    d10, d32 = c1 - c0, c2 - c3
    x = c0 + u * d10 + v * ((c3 - c0) + u * (d32 - d10))
    xu = d10 + v * (d32 - d10)
    xv = (c3 - c0) + u * (d32 - d10)
    return x, xu, xv


@dataclass
class Points:
    """Points on elements.

    Attributes
    ----------
    x : (E, q, 3) float64   world position
    normal : (E, q, 3) float64   unit front normal
    jac : (E, q) float64   area density with respect to the reference (s,t) measure
    uv : (E, q, 2) float64   patch coordinates
    """

    x: np.ndarray
    normal: np.ndarray
    jac: np.ndarray
    uv: np.ndarray


def evaluate(scene: Scene, el: Elements, st: np.ndarray, local: bool = False) -> Points:
    """Map reference points ``st`` ((q, 2) or (E, q, 2)) on each element to 3D."""
    if st.ndim == 2:
        st = np.broadcast_to(st, (len(el),) + st.shape)
    uv = element_uv(el, st)
    kind = scene.kind[el.patch]
    corners = (scene.corners_local if local else scene.corners)[el.patch]
    x, xu, xv = patch_map(kind, corners, uv)
    c = el.uvi.astype(np.float64) / RES
    a = c[:, 1] - c[:, 0]
    b = c[:, 3] - c[:, 0]
    xs = xu * a[:, None, 0:1] + xv * a[:, None, 1:2]
    xt = xu * b[:, None, 0:1] + xv * b[:, None, 1:2]
    cr = np.cross(xs, xt)
    jac = np.linalg.norm(cr, axis=-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        normal = cr / jac[..., None] * scene.sign[el.patch][:, None, None]
    return Points(x, np.nan_to_num(normal), jac, uv)


def reference_samples(scene: Scene, el: Elements, st: np.ndarray) -> np.ndarray:
    """Fold unit-square samples onto the reference triangle for triangle elements.

    ``st`` (E, n, 2) in [0,1)^2 -> (E, n, 2) in each element's reference domain.
    """
    from .sampling import square_to_triangle

    tri = (scene.kind[el.patch] == TRI)[:, None, None]
    return np.where(tri, square_to_triangle(st), st)


def reference_area(scene: Scene, el: Elements) -> np.ndarray:
    """Area of each element's reference domain (1 for quads, 1/2 for triangles): (E,)."""
    return np.where(scene.kind[el.patch] == QUAD, 1.0, 0.5)


def areas(scene: Scene, el: Elements, order: int = 6) -> np.ndarray:
    """Element areas ``int |J| ds dt`` by Gauss quadrature: (E,) float64.

    On a planar patch |J| is affine in (s,t) (the cross product of two affine tangents
    along a fixed normal), so one midpoint evaluation is exact; on a non-planar bilinear quad
    |J| is not polynomial and a 6x6 rule is accurate to far below Monte Carlo noise.
    """
    qp, qw, tp, tw = quadrature(order)
    out = np.empty(len(el))
    used, which = np.unique(el.patch, return_inverse=True)
    flat = planar_patches(scene, used)[which]
    if np.any(flat):
        sub = el.take(np.flatnonzero(flat))
        out[flat] = centroids(scene, sub).jac[:, 0] * reference_area(scene, sub)
        if np.all(flat):
            return out
        el = el.take(np.flatnonzero(~flat))
        rest = np.flatnonzero(~flat)
    else:
        rest = np.arange(len(el))
    # in blocks: evaluate() holds about a dozen (E, order^2, 3) temporaries at once
    step = max(1, AREA_BLOCK_POINTS // qp.shape[0])
    for lo in range(0, len(el), step):
        sub = el.take(slice(lo, lo + step))
        tri = scene.kind[sub.patch] == TRI
        st = np.where(tri[:, None, None], tp[None], qp[None])
        w = np.where(tri[:, None], tw[None], qw[None])
        out[rest[lo:lo + step]] = np.sum(evaluate(scene, sub, st).jac * w, axis=1)
    return out


def planar_patches(scene: Scene, patches: np.ndarray | None = None) -> np.ndarray:
    """Whether each patch (all, or the indices ``patches`` (k,)) is planar enough for the
    midpoint area rule: (P,) or (k,) bool.

    Triangles always; quads whose 4th corner lies within 1e-6 of their extent of the plane of
    the other three (float32 input points): the rule's relative error is then O(1e-12).
    """
    c = scene.corners if patches is None else scene.corners[patches]
    kind = scene.kind if patches is None else scene.kind[patches]
    n = np.cross(c[:, 1] - c[:, 0], c[:, 2] - c[:, 0])
    fold = np.abs(np.einsum("ij,ij->i", c[:, 3] - c[:, 0], n))
    size = np.einsum("ij,ij->i", n, n) ** 0.5 * np.abs(c - c[:, :1]).max(axis=(1, 2))
    return (kind != QUAD) | (fold <= 1e-6 * np.maximum(size, 1e-300))


def centroids(scene: Scene, el: Elements) -> Points:
    """Centre of each element's reference domain mapped to 3D (q = 1)."""
    tri = scene.kind[el.patch] == TRI
    st = np.where(tri[:, None, None], 1.0 / 3.0, 0.5) * np.ones((len(el), 1, 2))
    return evaluate(scene, el, st)


def corner_count(scene: Scene, el: Elements) -> np.ndarray:
    """3 for triangle elements, 4 for quads: (E,)."""
    return np.where(scene.kind[el.patch] == QUAD, 4, 3)


# --------------------------------------------------------------------------- vertices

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
    out["type"][is_corner] = 0
    out["a"][is_corner] = pts[rows[is_corner], corner[is_corner]]
    out["b"][is_corner] = 0
    out["c"][is_corner] = 0
    is_edge = (edge_start >= 0) & ~is_corner
    r = rows[is_edge]
    pa = pts[r, edge_start[is_edge]]
    pb = pts[r, (edge_start[is_edge] + 1) % nv[is_edge]]
    t = tpar[is_edge]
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
    from .sampling import combine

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


def corner_reference(scene: Scene, el: Elements) -> np.ndarray:
    """Reference (s,t) of the element corners: (E, 4, 2)."""
    quad = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], float)
    tri = np.array([[0, 0], [1, 0], [0, 1], [0, 1]], float)
    return np.where((scene.kind[el.patch] == QUAD)[:, None, None], quad[None], tri[None])


def vertex_points(scene: Scene, el: Elements, vt: VertexTable, local: bool = False) -> Points:
    """Position, normal and patch (u,v) of every vertex, from its home element: (V, 1, ...)."""
    home = el.take(vt.home_element)
    st = corner_reference(scene, home)[np.arange(vt.n), vt.home_corner][:, None, :]
    return evaluate(scene, home, st, local=local)
