"""Polygon meshes as half-edges, with the creasing tags subdivision needs (plain numpy).

A half-edge is a face corner: half-edge ``h`` of face ``f`` runs from ``verts[h]`` to the
next corner's vertex. ``twin[h]`` is the half-edge of the neighbouring face that runs the
other way (-1 on a boundary). Sharpness follows OpenSubdiv: 0 smooth, ``INFINITE`` (10) or
more infinitely sharp; boundary edges are infinitely sharp.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: OpenSubdiv's SHARPNESS_INFINITE: edges and vertices this sharp never soften.
INFINITE = 10.0


class TopologyError(ValueError):
    """A mesh that subdivision cannot refine (non-manifold edges, inconsistent winding)."""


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
    """

    counts: np.ndarray
    verts: np.ndarray
    n: int
    he_sharp: np.ndarray
    vert_sharp: np.ndarray

    def __post_init__(self):
        self.counts = np.asarray(self.counts, np.int64)
        self.verts = np.asarray(self.verts, np.int64)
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
        order = np.argsort(key, kind="stable")
        k = key[order]
        first = np.ones(k.size, bool)
        first[1:] = k[1:] != k[:-1]
        edge_of_sorted = np.cumsum(first) - 1
        self.edge = np.empty(k.size, np.int64)
        self.edge[order] = edge_of_sorted
        ne = int(edge_of_sorted[-1]) + 1 if k.size else 0
        uses = np.bincount(self.edge, minlength=ne)
        self.edge_faces = uses
        self.twin = np.full(k.size, -1, np.int64)
        pair = np.flatnonzero(uses[edge_of_sorted] == 2)
        # within a sorted run of two, each is the other's twin
        pos = np.flatnonzero(first)
        run = pos[edge_of_sorted[pair]]
        other = np.where(pair == run, run + 1, run)
        self.twin[order[pair]] = order[other]
        self.bad_edges = int(np.count_nonzero(uses > 2))
        twinned = self.twin >= 0
        self.flipped = int(np.count_nonzero(twinned & (self.verts == self.verts[np.where(
            twinned, self.twin, 0)]))) // 2
        ea = np.zeros(ne, np.int64)
        eb = np.zeros(ne, np.int64)
        ea[self.edge], eb[self.edge] = lo, hi
        self.edges = np.stack([ea, eb], 1)
        sharp = np.zeros(ne)
        np.maximum.at(sharp, self.edge, self.he_sharp)
        sharp[uses == 1] = INFINITE
        self.edge_sharp = sharp
        self.he_sharp = sharp[self.edge]

    def check_manifold(self) -> None:
        if self.bad_edges:
            raise TopologyError(f"{self.bad_edges} edges are shared by more than two faces "
                                "(non-manifold)")
        if self.flipped:
            raise TopologyError(f"{self.flipped} edges join faces of opposite winding")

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
