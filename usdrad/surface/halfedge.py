"""Polygon meshes as half-edges, with the creasing tags subdivision needs (plain numpy).

A half-edge is a face corner: half-edge ``h`` of face ``f`` runs from ``verts[h]`` to the
next corner's vertex. ``twin[h]`` is the half-edge of the neighbouring face that runs the
other way (-1 on a boundary and on a non-manifold edge). Sharpness follows OpenSubdiv: 0
smooth, ``INFINITE`` (10) or more infinitely sharp; boundary edges are infinitely sharp.

Non-manifold topology is refined as OpenSubdiv 3 refines it (``Vtr::Level`` and
``Far::TopologyRefinerFactory``): an edge shared by more than two faces, or by two faces of
opposite winding, is *non-manifold* and infinitely sharp, and has no twin, so every face
around it sees a boundary there; the faces around a vertex form *fans* (the faces joined
through twins), and a vertex with more than one fan or on a non-manifold edge is
non-manifold. :meth:`Mesh.base_vertex_sharpness` sharpens the control mesh's vertices as
OpenSubdiv does (boundary corners of one face, non-manifold vertices except those on an
interior non-manifold crease); refined levels inherit the sharpness and never sharpen again.
Since an infinitely sharp edge decouples the faces on either side (its points are the
crease's, its edge points midpoints), each fan refines like a boundary of its own. A face
that uses a point twice has, as in ``Vtr``, edges of its own where the point repeats: a
degenerate edge (both ends one point) and the repeat of an edge within the face are
separate non-manifold edges (``he_instance`` keeps a degenerate edge's two child edges
apart on the next level).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

#: OpenSubdiv's SHARPNESS_INFINITE: edges and vertices this sharp never soften.
INFINITE = 10.0


def decrement(s: np.ndarray) -> np.ndarray:
    """Sharpness one level down (OpenSubdiv's uniform creasing): infinite stays, above 1
    loses 1, the rest becomes smooth."""
    s = np.asarray(s, np.float64)
    return np.where(s >= INFINITE, INFINITE, np.where(s > 1.0, s - 1.0, 0.0))


@dataclass
class Mesh:
    """A polygon mesh with creasing tags.

    Attributes
    ----------
    counts : (F,) int64
    verts : (H,) int64
        Face-vertex indices, face by face.
    n : int
        Number of vertices (some may be unused).
    he_sharp : (H,) float64
        Sharpness of the edge each half-edge starts (both half-edges of an edge agree).
    vert_sharp : (n,) float64
    he_instance : (H,) int64, optional
        Half-edges of one pair of points pair up only within one instance number: a
        refined level keeps apart the two child edges of a degenerate edge (both ends one
        point), which join the same two child points (:func:`usdrad.surface.catmark.refine`).
    """

    counts: np.ndarray
    verts: np.ndarray
    n: int
    he_sharp: np.ndarray
    vert_sharp: np.ndarray
    he_instance: np.ndarray | None = None

    def __post_init__(self):
        self.counts = np.asarray(self.counts, np.int64)
        self.verts = np.asarray(self.verts, np.int64)
        self.he_instance = np.zeros(self.verts.size, np.int64) if self.he_instance is None \
            else np.asarray(self.he_instance, np.int64)
        self.start = np.concatenate([[0], np.cumsum(self.counts)[:-1]]).astype(np.int64)
        nh = self.verts.size
        self.face = np.repeat(np.arange(self.counts.size, dtype=np.int64), self.counts)
        local = np.arange(nh) - self.start[self.face]
        c = self.counts[self.face]
        self.next = self.start[self.face] + (local + 1) % c
        self.prev = self.start[self.face] + (local - 1) % c
        self.dest = self.verts[self.next]
        self._pair()

    @property
    def n_faces(self) -> int:
        return int(self.counts.size)

    def _pair(self) -> None:
        a, b = self.verts, self.dest
        lo, hi = np.minimum(a, b), np.maximum(a, b)
        key = lo * max(self.n, 1) + hi
        # as OpenSubdiv's Vtr: a degenerate half-edge (both ends one point) and a repeat of
        # an edge within one face (a face using a point twice) are edges of their own
        # (instances), non-manifold, as is the edge whose use the face repeats
        nh = key.size
        by_face = np.lexsort((np.arange(nh), key, self.face))
        again = np.zeros(nh, bool)
        again[by_face[1:]] = (key[by_face[1:]] == key[by_face[:-1]]) & \
            (self.face[by_face[1:]] == self.face[by_face[:-1]])
        own = again | (a == b)
        repeated = np.isin(key, key[again]) & ~own
        key = np.where(own, -1 - np.arange(nh), key)
        order = np.lexsort((np.arange(nh), self.he_instance, key))
        k, ins = key[order], self.he_instance[order]
        first = np.ones(k.size, bool)
        first[1:] = (k[1:] != k[:-1]) | (ins[1:] != ins[:-1])
        edge_of_sorted = np.cumsum(first) - 1
        self.edge = np.empty(k.size, np.int64)
        self.edge[order] = edge_of_sorted
        ne = int(edge_of_sorted[-1]) + 1 if k.size else 0
        uses = np.bincount(self.edge, minlength=ne)
        self.edge_faces = uses
        nonmanifold = uses > 2
        nonmanifold[self.edge[own | repeated]] = True
        self.twin = np.full(k.size, -1, np.int64)
        # an edge of two uses pairs them as twins when they run opposite ways in two faces
        run = np.flatnonzero(first & (uses[edge_of_sorted] == 2))
        h0, h1 = order[run], order[run + 1]
        same_way = self.verts[h0] == self.verts[h1]
        ok = ~same_way & (self.face[h0] != self.face[h1]) & ~nonmanifold[edge_of_sorted[run]]
        self.twin[h0[ok]], self.twin[h1[ok]] = h1[ok], h0[ok]
        self.bad_edges = int(np.count_nonzero(uses > 2))
        self.flipped = int(np.count_nonzero(same_way))
        nonmanifold[edge_of_sorted[run[~ok]]] = True
        self.edge_nonmanifold = nonmanifold
        ea = np.zeros(ne, np.int64)
        eb = np.zeros(ne, np.int64)
        ea[self.edge], eb[self.edge] = lo, hi
        self.edges = np.stack([ea, eb], 1)
        sharp = np.zeros(ne)
        np.maximum.at(sharp, self.edge, self.he_sharp)
        sharp[(uses == 1) | nonmanifold] = INFINITE
        self.edge_sharp = sharp
        self.he_sharp = sharp[self.edge]

    # ------------------------------------------------------------------ fans

    @cached_property
    def fans(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The fan of every corner: faces of its fan and edges of its fan (one more than the
        faces where the fan is open), both (H,) int64, and the number of fans at each vertex
        (n,) int64.

        A corner's fan is the set of corners at its vertex reached through twins: corner
        ``h`` and corner ``next[twin[h]]`` (the twin's face at the same vertex) are joined.
        """
        nh = self.verts.size
        h = np.flatnonzero(self.twin >= 0)
        g = coo_matrix((np.ones(h.size), (h, self.next[self.twin[h]])), shape=(nh, nh))
        count, label = connected_components(g, directed=False)
        size = np.bincount(label, minlength=count)
        links = np.bincount(label[h], minlength=count)
        edges = size + (links < size)
        per_vertex = np.bincount(self.verts[np.unique(label, return_index=True)[1]],
                                 minlength=self.n)
        return size[label], edges[label], per_vertex

    @cached_property
    def vertex_nonmanifold(self) -> np.ndarray:
        """Vertices with more than one fan, on a non-manifold edge or at two corners of one
        face: (n,) bool."""
        bad = self.fans[2] > 1
        bad[self.edges[self.edge_nonmanifold].ravel()] = True
        # a point at two corners of one face
        fv = np.lexsort((self.verts, self.face))
        twice = (self.verts[fv[1:]] == self.verts[fv[:-1]]) & \
            (self.face[fv[1:]] == self.face[fv[:-1]])
        bad[self.verts[fv[1:][twice]]] = True
        return bad

    def base_vertex_sharpness(self, vert_sharp: np.ndarray, corners: bool = True
                              ) -> np.ndarray:
        """The vertex sharpness OpenSubdiv gives a control mesh (``Far::
        TopologyRefinerFactory``): ``vert_sharp`` (n,) with infinitely sharp boundary corners
        of one face (``corners``: ``interpolateBoundary = edgeAndCorner``) and non-manifold
        vertices, except those on an interior non-manifold crease (two non-manifold edges,
        no boundary edge, more faces than edges), which keep the crease rule: (n,)."""
        n_e, n_f = self.vertex_valence()
        n_bound = np.bincount(self.edges[self.edge_faces == 1].ravel(), minlength=self.n)
        n_nm = np.bincount(self.edges[self.edge_nonmanifold].ravel(), minlength=self.n)
        vs = np.asarray(vert_sharp, np.float64).copy()
        corner = (n_f == 1) & (n_e == 2)
        if corners:
            vs[corner] = INFINITE
        crease = (n_nm == 2) & (n_bound == 0) & (n_f > n_e)
        vs[self.vertex_nonmanifold & ~(corners & corner) & ~crease] = INFINITE
        return vs

    # ------------------------------------------------------------------ per vertex

    def vertex_valence(self) -> tuple[np.ndarray, np.ndarray]:
        """Incident edges and incident faces of every vertex: two (n,) int64."""
        ne = np.bincount(self.edges.ravel(), minlength=self.n)
        nf = np.bincount(self.verts, minlength=self.n)
        return ne, nf

    def sharp_ends(self, edge_sharp: np.ndarray, verts: np.ndarray | None = None
                   ) -> tuple[np.ndarray, np.ndarray]:
        """Per vertex (of ``verts`` (k,), all when None): the number of incident edges with
        ``edge_sharp`` (e,) > 0 and the other ends of its first two (-1 where fewer):
        (k,), (k, 2)."""
        sharp = np.flatnonzero(edge_sharp > 0)
        v = np.concatenate([self.edges[sharp, 0], self.edges[sharp, 1]])
        w = np.concatenate([self.edges[sharp, 1], self.edges[sharp, 0]])
        cnt = np.bincount(v, minlength=self.n)
        order = np.argsort(v, kind="stable")
        v, w = v[order], w[order]
        first = np.concatenate([[0], np.cumsum(cnt)[:-1]])
        rank = np.arange(v.size) - first[v]
        ends = np.full((self.n, 2), -1, np.int64)
        keep = rank < 2
        ends[v[keep], rank[keep]] = w[keep]
        return (cnt, ends) if verts is None else (cnt[verts], ends[verts])

    def vertex_sharp_edges(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Per vertex: the number of incident sharp edges (sharpness > 0), of infinitely sharp
        ones, of semi-sharp ones, and the other ends of its first two sharp edges (-1 where
        fewer): (n,), (n,), (n,), (n, 2)."""
        cnt, ends = self.sharp_ends(self.edge_sharp)
        inf = np.bincount(self.edges[self.edge_sharp >= INFINITE].ravel(), minlength=self.n)
        return cnt, inf, cnt - inf, ends
