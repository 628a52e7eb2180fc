"""Catmull-Clark refinement with OpenSubdiv's creasing rules, as sparse matrices.

Every operation is linear in the vertex data, so each is a ``scipy.sparse`` matrix over the
parent level's vertices: :func:`refine` (one subdivision step of a chosen set of faces, with
the child topology and its sharpness), :func:`limit_rows` (limit positions), and
:func:`regular_rows` (the 16 B-spline control points of a face whose neighbourhood is
regular, phantom points across infinitely sharp edges included). Rules, as OpenSubdiv's Sdc
defines them for the uniform creasing method:

* face point: the centroid;
* edge point: smooth ``(a + b + F0 + F1) / 4`` (the ``smooth`` triangle rule weights a
  triangle's centre 0.47 at level 0), sharp (sharpness >= 1) the midpoint, and the blend
  ``s * sharp + (1 - s) * smooth`` in between;
* vertex point: Smooth/Dart (0 or 1 sharp edges) ``(n-2)/n v + sum(e)/n^2 + sum(F)/n^2``,
  Crease (2 sharp edges) ``3/4 v + (a + b)/8``, Corner (more, or a sharp vertex) ``v``; when
  the child's rule differs the two masks are blended by the fractional weight (the mean of
  the sharpnesses that decay to zero);
* limits: smooth ``(n^2 v + 4 sum(e) + sum(d)) / (n (n + 5))`` (``d``: the quads' opposite
  corners), crease ``(a + 4 v + b) / 6``, corner ``v``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from .halfedge import INFINITE, Mesh, decrement

#: OpenSubdiv's edge weight of a triangle's centre under ``triangleSubdivisionRule = smooth``.
SMOOTH_TRI_WEIGHT = 0.47

SMOOTH, DART, CREASE, CORNER = 1, 2, 4, 8


def _coo(rows, cols, w, shape) -> sp.csr_matrix:
    if rows:
        r, c, v = (np.concatenate(x) for x in (rows, cols, w))
    else:
        r = c = np.zeros(0, np.int64)
        v = np.zeros(0)
    return sp.csr_matrix((v, (r, c)), shape=shape)


def vertex_rule(count: np.ndarray, vert_sharp: np.ndarray) -> np.ndarray:
    """OpenSubdiv's vertex rule from the number of sharp incident edges and the vertex's own
    sharpness: (n,) of SMOOTH, DART, CREASE, CORNER."""
    rule = np.select([count == 0, count == 1, count == 2], [SMOOTH, DART, CREASE], CORNER)
    return np.where(vert_sharp > 0, CORNER, rule)


@dataclass
class Adjacency:
    """Per-vertex incidence of a mesh as flat lists.

    ``ev``/``ew``: each edge seen from both ends (vertex, other end, edge id); ``fv``/``ff``:
    each face corner (vertex, face)."""

    ev: np.ndarray
    ew: np.ndarray
    ee: np.ndarray
    fv: np.ndarray
    ff: np.ndarray
    n_edges: np.ndarray
    n_faces: np.ndarray

    @classmethod
    def of(cls, mesh: Mesh) -> Adjacency:
        ids = np.arange(mesh.edges.shape[0])
        ev = np.concatenate([mesh.edges[:, 0], mesh.edges[:, 1]])
        ew = np.concatenate([mesh.edges[:, 1], mesh.edges[:, 0]])
        ee = np.concatenate([ids, ids])
        return cls(ev, ew, ee, mesh.verts, mesh.face, np.bincount(ev, minlength=mesh.n),
                   np.bincount(mesh.verts, minlength=mesh.n))


def _face_centre_terms(mesh: Mesh, faces: np.ndarray, weight: np.ndarray):
    """(face-row index, vertex, weight * 1/count) terms of the centroids of ``faces`` (k,)."""
    cnt = mesh.counts[faces]
    row = np.repeat(np.arange(faces.size), cnt)
    h = np.repeat(mesh.start[faces], cnt) + (np.arange(int(cnt.sum())) -
                                              np.repeat(np.cumsum(cnt) - cnt, cnt))
    return row, mesh.verts[h], np.repeat(weight / cnt, cnt)


def _vertex_masks(mesh: Mesh, adj: Adjacency, verts: np.ndarray, rule: np.ndarray,
                  ends: np.ndarray, scale: np.ndarray):
    """Triplets (row, col, w) of the refinement masks of ``verts`` under ``rule``, each
    scaled by ``scale`` (rows index ``verts``)."""
    rows, cols, ws = [], [], []
    pos = np.full(mesh.n, -1, np.int64)
    pos[verts] = np.arange(verts.size)
    smooth = (rule == SMOOTH) | (rule == DART)
    crease = rule == CREASE
    corner = rule == CORNER
    n = adj.n_faces[verts].astype(np.float64)
    # smooth: centre, edge neighbours, face centroids
    sm = np.flatnonzero(smooth)
    if sm.size:
        k = n[sm]
        rows.append(sm)
        cols.append(verts[sm])
        ws.append(scale[sm] * (k - 2) / k)
        sel = np.flatnonzero(smooth[np.maximum(pos[adj.ev], 0)] & (pos[adj.ev] >= 0))
        r = pos[adj.ev[sel]]
        rows.append(r)
        cols.append(adj.ew[sel])
        ws.append(scale[r] / n[r] ** 2)
        sel = np.flatnonzero(smooth[np.maximum(pos[adj.fv], 0)] & (pos[adj.fv] >= 0))
        r = pos[adj.fv[sel]]
        fr, fc, fw = _face_centre_terms(mesh, adj.ff[sel], scale[r] / n[r] ** 2)
        rows.append(r[fr])
        cols.append(fc)
        ws.append(fw)
    cr = np.flatnonzero(crease)
    if cr.size:
        rows += [cr, cr, cr]
        cols += [verts[cr], ends[cr, 0], ends[cr, 1]]
        ws += [0.75 * scale[cr], 0.125 * scale[cr], 0.125 * scale[cr]]
    co = np.flatnonzero(corner)
    if co.size:
        rows.append(co)
        cols.append(verts[co])
        ws.append(scale[co])
    return rows, cols, ws


@dataclass
class Refinement:
    """One subdivision step of some faces.

    Attributes
    ----------
    child : Mesh
        The child faces (every refined face of n sides gives n quads, child ``k`` starting at
        the parent's corner ``k``: ``[V(v_k), E(e_k), F, E(e_{k-1})]``).
    matrix : (child.n, parent.n) csr_matrix
        Child vertices from parent vertices.
    parent : (C,) int64
        Parent face of each child face.
    slot : (C,) int64
        Which corner of its parent each child face starts at.
    """

    child: Mesh
    matrix: sp.csr_matrix
    parent: np.ndarray
    slot: np.ndarray


def refine(mesh: Mesh, faces: np.ndarray, tri_smooth: bool = False) -> Refinement:
    """Catmull-Clark step of ``faces`` (k,) of ``mesh``.

    The parent mesh must hold every face that touches a vertex of ``faces`` (their refined
    points need it); child vertices are numbered face points, then edge points (edges of
    ``faces`` in order of first use), then vertex points (vertices of ``faces``).
    """
    faces = np.asarray(faces, np.int64)
    adj = Adjacency.of(mesh)
    cnt = mesh.counts[faces]
    hs = np.repeat(mesh.start[faces], cnt) + (np.arange(int(cnt.sum())) -
                                               np.repeat(np.cumsum(cnt) - cnt, cnt))
    hface = np.repeat(np.arange(faces.size), cnt)
    e_used, e_first = np.unique(mesh.edge[hs], return_index=True)
    e_used = e_used[np.argsort(e_first, kind="stable")]
    v_used, v_first = np.unique(mesh.verts[hs], return_index=True)
    v_used = v_used[np.argsort(v_first, kind="stable")]
    nf, ne, nv = faces.size, e_used.size, v_used.size
    e_pos = np.full(mesh.edges.shape[0], -1, np.int64)
    e_pos[e_used] = np.arange(ne)
    v_pos = np.full(mesh.n, -1, np.int64)
    v_pos[v_used] = np.arange(nv)
    rows, cols, ws = [], [], []

    # face points
    fr, fc, fw = _face_centre_terms(mesh, faces, np.ones(nf))
    rows.append(fr)
    cols.append(fc)
    ws.append(fw)

    # edge points: each edge's faces through its two half-edges
    he_of_edge = np.full((mesh.edges.shape[0], 2), -1, np.int64)
    order = np.argsort(mesh.edge, kind="stable")
    first = np.searchsorted(mesh.edge[order], np.arange(mesh.edges.shape[0]))
    he_of_edge[:, 0] = order[first]
    two = mesh.edge_faces >= 2
    he_of_edge[two, 1] = order[first[two] + 1]
    s = mesh.edge_sharp[e_used]
    a, b = mesh.edges[e_used, 0], mesh.edges[e_used, 1]
    r = nf + np.arange(ne)
    sharp_w = np.clip(s, 0.0, 1.0)            # 1: midpoint, 0: smooth, between: blend
    nfaces = np.minimum(mesh.edge_faces[e_used], 2)
    f0 = mesh.face[he_of_edge[e_used, 0]]
    f1 = mesh.face[np.maximum(he_of_edge[e_used, 1], 0)]
    if tri_smooth:
        w0 = np.where(mesh.counts[f0] == 3, SMOOTH_TRI_WEIGHT, 0.25)
        w1 = np.where(mesh.counts[f1] == 3, SMOOTH_TRI_WEIGHT, 0.25)
        fwt = 0.5 * (w0 + w1)
        fwt = np.where(nfaces == 2, fwt, 0.25)
    else:
        fwt = np.full(ne, 0.25)
    vwt = 0.5 * (1.0 - 2.0 * fwt)
    smooth_edge = (nfaces == 2) & (sharp_w < 1.0)
    vw = np.where(smooth_edge, sharp_w * 0.5 + (1 - sharp_w) * vwt, 0.5)
    rows += [r, r]
    cols += [a, b]
    ws += [vw, vw]
    se = np.flatnonzero(smooth_edge)
    if se.size:
        cw = (1 - sharp_w[se]) * fwt[se]
        for ff in (f0[se], f1[se]):
            tr, tc, tw = _face_centre_terms(mesh, ff, cw)
            rows.append(r[se][tr])
            cols.append(tc)
            ws.append(tw)

    # vertex points: parent rule, child rule, blended where they differ
    vs = mesh.vert_sharp[v_used]
    p_cnt, p_ends = mesh.sharp_ends(mesh.edge_sharp, v_used)
    child_edge_sharp = decrement(mesh.edge_sharp)
    c_cnt, c_ends = mesh.sharp_ends(child_edge_sharp, v_used)
    p_rule = vertex_rule(p_cnt, vs)
    c_rule = vertex_rule(c_cnt, decrement(vs))
    # a smooth/dart parent keeps the smooth mask (OpenSubdiv returns at once)
    differ = (p_rule != c_rule) & (p_rule != SMOOTH) & (p_rule != DART)
    frac = np.zeros(nv)
    if np.any(differ):
        tsum = np.where((vs > 0) & (decrement(vs) <= 0), vs, 0.0)
        tcnt = ((vs > 0) & (decrement(vs) <= 0)).astype(np.float64)
        es = mesh.edge_sharp[adj.ee]
        trans = (es > 0) & (es <= 1.0) & (v_pos[adj.ev] >= 0)
        np.add.at(tsum, v_pos[adj.ev[trans]], es[trans])
        np.add.at(tcnt, v_pos[adj.ev[trans]], 1.0)
        frac = np.where(tcnt > 0, np.minimum(tsum / np.maximum(tcnt, 1), 1.0), 0.0)
    pw = np.where(differ, frac, 1.0)
    vrow0 = nf + ne
    for rule, ends, scale in ((p_rule, p_ends, pw), (c_rule, c_ends, 1.0 - pw)):
        keep = scale != 0
        if not np.any(keep):
            continue
        rr, cc, ww = _vertex_masks(mesh, adj, v_used, np.where(keep, rule, 0), ends,
                                   np.where(keep, scale, 0.0))
        rows += [x + vrow0 for x in rr]
        cols += cc
        ws += ww
    matrix = _coo(rows, cols, ws, (nf + ne + nv, mesh.n))

    # child topology
    loc = np.arange(hs.size) - np.repeat(np.cumsum(cnt) - cnt, cnt)
    prev_h = mesh.prev[hs]
    vk = vrow0 + v_pos[mesh.verts[hs]]
    ek = nf + e_pos[mesh.edge[hs]]
    ekm = nf + e_pos[mesh.edge[prev_h]]
    fk = hface
    child_verts = np.stack([vk, ek, fk, ekm], 1).ravel()
    sk = decrement(mesh.he_sharp[hs])
    skm = decrement(mesh.he_sharp[prev_h])
    child_sharp = np.stack([sk, np.zeros_like(sk), np.zeros_like(sk), skm], 1).ravel()
    vert_sharp = np.zeros(nf + ne + nv)
    vert_sharp[vrow0:] = decrement(vs)
    # a degenerate edge's two child edges join the same two points (its end's child and
    # its edge point) in two child faces: they stay two edges, as in OpenSubdiv
    degenerate = mesh.edges[:, 0] == mesh.edges[:, 1]
    d_out = degenerate[mesh.edge[hs]].astype(np.int64)
    d_in = 2 * degenerate[mesh.edge[prev_h]].astype(np.int64)
    z = np.zeros_like(d_out)
    instance = np.stack([d_out, z, z, d_in], 1).ravel()
    child = Mesh(np.full(hs.size, 4, np.int64), child_verts, nf + ne + nv, child_sharp,
                 vert_sharp, instance)
    return Refinement(child, matrix, faces[hface], loc.astype(np.int64))


def limit_rows(mesh: Mesh, verts: np.ndarray) -> sp.csr_matrix:
    """Limit positions of ``verts`` (k,) as rows over ``mesh``'s vertices (all faces around
    them must be quads: true after one step)."""
    verts, back = np.unique(np.asarray(verts, np.int64), return_inverse=True)
    return _limit_unique(mesh, verts)[back]


def _limit_unique(mesh: Mesh, verts: np.ndarray) -> sp.csr_matrix:
    adj = Adjacency.of(mesh)
    cnt, ends = mesh.sharp_ends(mesh.edge_sharp, verts)
    rule = vertex_rule(cnt, mesh.vert_sharp[verts])
    nfc = adj.n_faces[verts]
    rule = np.where(((rule == SMOOTH) | (rule == DART)) & (nfc == 2), CORNER, rule)
    pos = np.full(mesh.n, -1, np.int64)
    pos[verts] = np.arange(verts.size)
    rows, cols, ws = [], [], []
    sm = (rule == SMOOTH) | (rule == DART)
    n = nfc.astype(np.float64)
    fw = 1.0 / np.maximum(n * (n + 5.0), 1.0)
    ew = 4.0 * fw
    vw = 1.0 - n * (ew + fw)
    i = np.flatnonzero(sm)
    rows.append(i)
    cols.append(verts[i])
    ws.append(vw[i])
    sel = np.flatnonzero((pos[adj.ev] >= 0) & sm[np.maximum(pos[adj.ev], 0)])
    r = pos[adj.ev[sel]]
    rows.append(r)
    cols.append(adj.ew[sel])
    ws.append(ew[r])
    # the opposite corner of each incident quad
    sel = np.flatnonzero((pos[adj.fv] >= 0) & sm[np.maximum(pos[adj.fv], 0)])
    h = sel  # adj.fv is mesh.verts: index == half-edge
    r = pos[adj.fv[sel]]
    rows.append(r)
    cols.append(mesh.verts[mesh.next[mesh.next[h]]])
    ws.append(fw[r])
    c = np.flatnonzero(rule == CREASE)
    rows += [c, c, c]
    cols += [verts[c], ends[c, 0], ends[c, 1]]
    ws += [np.full(c.size, 2.0 / 3.0), np.full(c.size, 1.0 / 6.0), np.full(c.size, 1.0 / 6.0)]
    k = np.flatnonzero(rule == CORNER)
    rows.append(k)
    cols.append(verts[k])
    ws.append(np.ones(k.size))
    return _coo(rows, cols, ws, (verts.size, mesh.n))


# ----------------------------------------------------------------------------- regular faces

#: grid position (i, j) of each local corner of a face; ctrl point (i, j) is row 4 * j + i
_CORNER_IJ = ((1, 1), (2, 1), (2, 2), (1, 2))
#: the two grid points across each local edge k (from corner k to k + 1): a', b'
_ACROSS_IJ = (((1, 0), (2, 0)), ((3, 1), (3, 2)), ((2, 3), (1, 3)), ((0, 2), (0, 1)))
#: diagonal grid point at each local corner
_DIAG_IJ = ((0, 0), (3, 0), (3, 3), (0, 3))


def face_halfedges(mesh: Mesh, faces: np.ndarray, rot: np.ndarray) -> np.ndarray:
    """Half-edges of quad ``faces`` (k,) in local order (local corner j is slot ``rot + j``):
    (k, 4)."""
    return mesh.start[faces][:, None] + (rot[:, None] + np.arange(4)[None]) % 4


def regular_faces(mesh: Mesh, faces: np.ndarray, rot: np.ndarray) -> np.ndarray:
    """Which quads have a neighbourhood whose limit is one bicubic B-spline patch: (k,) bool.

    Each corner must be regular, counted in its fan (the faces around its vertex joined
    through twins; a manifold vertex has one): interior valence 4 with no sharp edge (and a
    manifold vertex); on a straight infinitely sharp crease (interior valence 4, the two
    sharp edges opposite) or a boundary of valence 3 (the fan's two boundary edges the
    vertex's only sharp edges: a non-manifold crease too, whose fans each see a boundary);
    or a boundary corner of one face whose vertex is infinitely sharp. No semi-sharp edge
    or vertex may touch the face, and the faces across its smooth edges and at its smooth
    corners must be quads.
    """
    k = faces.size
    if k == 0:
        return np.zeros(0, bool)
    h = face_halfedges(mesh, faces, rot)
    ok = mesh.counts[faces] == 4
    fan_f, fan_e, _ = mesh.fans
    manifold = ~mesh.vertex_nonmanifold
    cnt, inf, semi, ends = mesh.vertex_sharp_edges()
    es = mesh.he_sharp
    for j in range(4):
        hj = h[:, j]
        hin = h[:, (j - 1) % 4]
        v = mesh.verts[hj]
        vs = mesh.vert_sharp[v]
        n_f, n_e = fan_f[hj], fan_e[hj]
        s_out, s_in = es[hj] >= INFINITE, es[hin] >= INFINITE
        base = (semi[v] == 0) & ((vs <= 0) | (vs >= INFINITE))
        interior = (inf[v] == 0) & (vs <= 0) & (n_e == 4) & (n_f == 4) & manifold[v]
        # the other sharp edge of the fan (across the face's smooth edge at v) must be the
        # vertex's other sharp edge: on a crease it continues the face's sharp edge
        along = np.where(s_out, mesh.verts[mesh.prev[np.maximum(mesh.twin[hin], 0)]],
                         mesh.dest[mesh.next[np.maximum(mesh.twin[hj], 0)]])
        twins_ok = np.where(s_out, mesh.twin[hin] >= 0, mesh.twin[hj] >= 0)
        other = np.where(s_out, mesh.dest[hj], mesh.verts[hin])
        straight = twins_ok & (((ends[v, 0] == other) & (ends[v, 1] == along)) |
                               ((ends[v, 1] == other) & (ends[v, 0] == along)))
        boundary = (inf[v] == 2) & (vs <= 0) & (n_e == 3) & (n_f == 2) & (s_out ^ s_in) \
            & straight
        crease = (inf[v] == 2) & (vs <= 0) & (n_e == 4) & (n_f == 4) & (s_out ^ s_in) \
            & straight
        corner = (n_f == 1) & (n_e == 2) & s_out & s_in & (vs >= INFINITE)
        ok &= base & (interior | boundary | crease | corner)
    # neighbours that the gather reads must be quads
    for j in range(4):
        hj = h[:, j]
        t = mesh.twin[hj]
        smooth = es[hj] < INFINITE
        ok &= ~smooth | ((t >= 0) & (mesh.counts[mesh.face[np.maximum(t, 0)]] == 4))
        hin = h[:, (j - 1) % 4]
        both = smooth & (es[hin] < INFINITE) & (t >= 0)
        d = mesh.twin[mesh.next[np.maximum(t, 0)]]
        ok &= ~both | ((d >= 0) & (mesh.counts[mesh.face[np.maximum(d, 0)]] == 4))
    return ok


def regular_rows(mesh: Mesh, faces: np.ndarray, rot: np.ndarray) -> sp.csr_matrix:
    """The 16 B-spline control points of regular quads (see :func:`regular_faces`) as rows
    over ``mesh``'s vertices: (16 k, n), face by face, point (i, j) at row ``16 f + 4 j + i``.

    Points across an infinitely sharp edge are phantoms, ``2 * (edge row) - (inner row)``,
    which makes the B-spline reproduce the crease's (or boundary's) cubic B-spline curve
    exactly as Catmull-Clark's crease rules do.
    """
    k = faces.size
    h = face_halfedges(mesh, faces, rot)
    es = mesh.he_sharp
    # terms: (k, 4, 4, T) vertex ids and weights
    T = 8
    idx = np.zeros((k, 4, 4, T), np.int64)
    wt = np.zeros((k, 4, 4, T))

    def put(i, j, v, mask=None):
        m = np.ones(k, bool) if mask is None else mask
        idx[m, i, j, 0] = v[m]
        wt[m, i, j, 0] = 1.0
        wt[m, i, j, 1:] = 0.0

    for j, (ci, cj) in enumerate(_CORNER_IJ):
        put(ci, cj, mesh.verts[h[:, j]])
    sharp = es[h] >= INFINITE    # (k, 4) per local edge
    for j in range(4):
        t = np.maximum(mesh.twin[h[:, j]], 0)
        m = ~sharp[:, j]
        (ai, aj), (bi, bj) = _ACROSS_IJ[j]
        put(ai, aj, mesh.dest[mesh.next[t]], m)
        put(bi, bj, mesh.verts[mesh.prev[t]], m)
        both = m & ~sharp[:, (j - 1) % 4]
        d = np.maximum(mesh.twin[mesh.next[t]], 0)
        di, dj = _DIAG_IJ[j]
        put(di, dj, mesh.verts[mesh.prev[d]], both)

    def extrapolate(dst, a, b, mask):
        """grid point dst = 2 a - b where mask (terms concatenated, truncated to T)."""
        if not np.any(mask):
            return
        ti = np.concatenate([idx[mask, a[0], a[1]], idx[mask, b[0], b[1]]], axis=1)
        tw = np.concatenate([2 * wt[mask, a[0], a[1]], -wt[mask, b[0], b[1]]], axis=1)
        keep = np.argsort(tw == 0, axis=1, kind="stable")[:, :T]
        idx[mask, dst[0], dst[1]] = np.take_along_axis(ti, keep, 1)
        wt[mask, dst[0], dst[1]] = np.take_along_axis(tw, keep, 1)

    # edges are local 0 bottom (j = 0 row), 1 right (i = 3), 2 top (j = 3), 3 left (i = 0)
    for j in (1, 2):
        extrapolate((0, j), (1, j), (2, j), sharp[:, 3])
        extrapolate((3, j), (2, j), (1, j), sharp[:, 1])
    for i in range(4):
        extrapolate((i, 0), (i, 1), (i, 2), sharp[:, 0])
        extrapolate((i, 3), (i, 2), (i, 1), sharp[:, 2])
    for j in (0, 3):
        extrapolate((0, j), (1, j), (2, j), sharp[:, 3] & ~sharp[:, 0 if j == 0 else 2])
        extrapolate((3, j), (2, j), (1, j), sharp[:, 1] & ~sharp[:, 0 if j == 0 else 2])
    # rows: 16 f + 4 j + i
    jj, ii = np.meshgrid(np.arange(4), np.arange(4), indexing="ij")
    local = (4 * jj + ii).ravel()
    row = (16 * np.arange(k)[:, None] + local[None]).ravel()
    ii, jj = ii.ravel(), jj.ravel()
    ti = idx[:, ii, jj].reshape(-1, T)
    tw = wt[:, ii, jj].reshape(-1, T)
    rr = np.repeat(row, T)
    return sp.csr_matrix((tw.ravel(), (rr, ti.ravel())), shape=(16 * k, mesh.n))


def bilinear_rows(corner_rows: sp.csr_matrix) -> sp.csr_matrix:
    """B-spline control points (16 per face) of the bilinear patches through given corners:
    ``corner_rows`` (4 k, n), local corners 0..3 of each face; point (i, j) is the bilinear
    extrapolation at (i - 1, j - 1) (a cubic B-spline reproduces linear functions from their
    values at the Greville abscissae)."""
    k = corner_rows.shape[0] // 4
    m = np.zeros((16, 4))
    for j in range(4):
        for i in range(4):
            s, t = i - 1.0, j - 1.0
            m[4 * j + i] = [(1 - s) * (1 - t), s * (1 - t), s * t, (1 - s) * t]
    return sp.kron(sp.identity(k, format="csr"), sp.csr_matrix(m)) @ corner_rows
