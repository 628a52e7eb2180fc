"""Quadtree elements in each patch's (u,v) domain.

An element is a node of a per-patch quadtree. Its corners are stored as exact dyadic
integers in the patch domain (``uv = uvi / RES``), so children, shared vertices and
hanging nodes are found by integer arithmetic, never by comparing floats:

* quad patches split an axis-aligned (u,v) rectangle into four;
* triangle patches split a (u,v) triangle at its edge midpoints into four (the middle child
  keeps the parent's winding).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..scene import QUAD, Scene
from ..settings import MAX_LEVEL

#: Bits of the dyadic corner coordinates: two levels of headroom below the deepest level
#: (children's midpoints of a level-MAX_LEVEL element stay exact integers).
DEPTH = MAX_LEVEL + 2
RES = 1 << DEPTH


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
    cluster : (E,) int64 or None
        Face cluster of each element (:mod:`~usdrad.mesh.clusters`): elements sharing an id
        are one element of the radiosity solution (their samples pooled, one value); None:
        every element is its own. Refinement drops it (children are elements of their own).
    """

    patch: np.ndarray
    level: np.ndarray
    code: np.ndarray
    uvi: np.ndarray
    cluster: np.ndarray | None = None

    def __len__(self) -> int:
        return int(self.patch.shape[0])

    def take(self, idx) -> Elements:
        return Elements(self.patch[idx], self.level[idx], self.code[idx], self.uvi[idx],
                        None if self.cluster is None else self.cluster[idx])

    @staticmethod
    def concat(parts: list[Elements]) -> Elements:
        # cluster ids name clusters of one element set: a concatenation has none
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
