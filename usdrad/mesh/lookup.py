"""From a ray hit to the element (and its reference point) that the hit lands on.

Methods that look up a solution at hit points (final gather, Galerkin form factors) need,
for a hit on BVH triangle ``tri`` at world point ``p``:

1. the patch: ``Tracer.patch[tri]``;
2. the patch coordinates (u,v) of ``p``: the inverse of the patch map, exact for triangles
   (affine) and by Newton steps for bilinear quads (one step is exact on parallelograms);
3. the quadtree leaf containing (u,v), found by descending from the root;
4. the leaf's reference coordinates (s,t), by inverting its affine (u,v) frame.
"""

from __future__ import annotations

import numpy as np

from ..scene import QUAD, Scene
from .geometry import curved_map
from .quadtree import RES, Elements

#: Most Gauss-Newton steps for the bilinear inverse (quadratic convergence: a handful).
NEWTON_STEPS = 8


def _solve_tangent(xu, xv, r):
    """Least-squares (du, dv) with ``xu du + xv dv ~ r``: rows of (k, 3) -> two (k,)."""
    a = np.einsum("ij,ij->i", xu, xu)
    b = np.einsum("ij,ij->i", xu, xv)
    d = np.einsum("ij,ij->i", xv, xv)
    ru = np.einsum("ij,ij->i", xu, r)
    rv = np.einsum("ij,ij->i", xv, r)
    det = a * d - b * b
    ok = det > 0
    inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
    return (d * ru - b * rv) * inv, (a * rv - b * ru) * inv


def invert_patch_map(scene: Scene, patch: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Patch coordinates (u,v) of world points lying on (or next to) their patches.

    Triangles: the affine map solved in one step. Quads: Gauss-Newton on
    ``|x(u,v) - p|^2`` from the centre, each point stopping once its step is below 1e-13
    (one step on parallelograms, a few on folded quads).

    Parameters
    ----------
    patch : (n,) int64
    p : (n, 3) float64

    Returns
    -------
    (n, 2) float64
        Clipped to the patch domain (the unit square, or the unit right triangle).
    """
    n = patch.shape[0]
    curved = scene.curved_patches(patch)
    if np.any(curved):
        uv = np.zeros((n, 2))
        flat = np.flatnonzero(~curved)
        if flat.size:
            uv[flat] = invert_patch_map(scene, patch[flat], p[flat])
        cur = np.flatnonzero(curved)
        uv[cur] = _invert_curved(scene, patch[cur], p[cur])
        return uv
    c = scene.corners[patch]
    quad = scene.kind[patch] == QUAD
    uv = np.zeros((n, 2))
    t = np.flatnonzero(~quad)
    if t.size:
        ct = c[t]
        du, dv = _solve_tangent(ct[:, 1] - ct[:, 0], ct[:, 2] - ct[:, 0], p[t] - ct[:, 0])
        uv[t, 0], uv[t, 1] = du, dv
    q = np.flatnonzero(quad)
    u = np.full(q.size, 0.5)
    v = np.full(q.size, 0.5)
    live = np.arange(q.size)
    for _ in range(NEWTON_STEPS):
        if live.size == 0:
            break
        cq = c[q[live]]
        uu, vv = u[live, None], v[live, None]
        c0, c1, c2, c3 = cq[:, 0], cq[:, 1], cq[:, 2], cq[:, 3]
        x = (1 - uu) * (1 - vv) * c0 + uu * (1 - vv) * c1 + uu * vv * c2 + (1 - uu) * vv * c3
        xu = (1 - vv) * (c1 - c0) + vv * (c2 - c3)
        xv = (1 - uu) * (c3 - c0) + uu * (c2 - c1)
        du, dv = _solve_tangent(xu, xv, p[q[live]] - x)
        u[live] += du
        v[live] += dv
        live = live[np.abs(du) + np.abs(dv) > 1e-13]
    uv[q, 0], uv[q, 1] = u, v
    uv = np.clip(uv, 0.0, 1.0)
    # fold triangle points that fell just outside the hypotenuse back onto it
    over = ~quad & (uv.sum(axis=1) > 1.0)
    if np.any(over):
        uv[over] /= uv[over].sum(axis=1, keepdims=True)
    return uv


#: Seeds per side of the grid that starts the curved inverse.
CURVED_SEEDS = 5


def _clip_domain(uv: np.ndarray, tri: np.ndarray) -> np.ndarray:
    uv = np.clip(uv, 0.0, 1.0)
    over = tri & (uv.sum(axis=1) > 1.0)
    if np.any(over):
        uv[over] /= uv[over].sum(axis=1, keepdims=True)
    return uv


def _invert_curved(scene: Scene, patch: np.ndarray, p: np.ndarray) -> np.ndarray:
    """(u,v) of points on curved patches: the nearest of a small grid of seeds, then
    Gauss-Newton steps on ``|x(u,v) - p|^2`` kept inside the domain."""
    n = patch.size
    tri = scene.kind[patch] != QUAD
    g = (np.arange(CURVED_SEEDS) + 0.5) / CURVED_SEEDS
    su, sv = np.meshgrid(g, g, indexing="ij")
    seeds = np.stack([su.ravel(), sv.ravel()], 1)
    m = len(seeds)
    cand = np.tile(seeds, (n, 1))
    cand = _clip_domain(cand, np.repeat(tri, m))
    x = curved_map(scene, np.repeat(patch, m), cand)[0]
    d = np.linalg.norm(x.reshape(n, m, 3) - p[:, None], axis=2)
    uv = cand.reshape(n, m, 2)[np.arange(n), np.argmin(d, axis=1)]
    live = np.arange(n)
    for _ in range(2 * NEWTON_STEPS):
        if live.size == 0:
            break
        x, xu, xv = curved_map(scene, patch[live], uv[live])
        du, dv = _solve_tangent(xu, xv, p[live] - x)
        step = np.stack([du, dv], 1)
        uv[live] = _clip_domain(uv[live] + step, tri[live])
        live = live[np.abs(du) + np.abs(dv) > 1e-13]
    return uv


class LeafLookup:
    """Point location in a set of quadtree leaves.

    Parameters
    ----------
    scene : Scene
    el : Elements
        The leaves (any order; every patch must be fully covered).
    """

    def __init__(self, scene: Scene, el: Elements):
        self.scene = scene
        self.el = el
        self.max_level = int(el.level.max(initial=0))
        self.shift = 2 * (self.max_level + 1)
        if self.shift + int(np.ceil(np.log2(scene.n_patches + 1))) > 62:
            raise ValueError("mesh too deep for the leaf lookup key")
        key = (el.patch.astype(np.int64) << self.shift) | el.code.astype(np.int64)
        self.order = np.argsort(key)
        self.keys = key[self.order]

    def _find(self, patch: np.ndarray, code: np.ndarray) -> np.ndarray:
        k = (patch.astype(np.int64) << self.shift) | code
        i = np.minimum(np.searchsorted(self.keys, k), self.keys.size - 1)
        return np.where(self.keys[i] == k, self.order[i], -1)

    def locate(self, patch: np.ndarray, uv: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Leaf and reference point of patch points.

        Parameters
        ----------
        patch : (n,) int64
        uv : (n, 2) float64
            Points in the patch domains.

        Returns
        -------
        rows : (n,) int64
            Index into ``el`` (-1 if no leaf covers the point, which a complete mesh avoids).
        st : (n, 2) float64
            Reference coordinates in that leaf.
        """
        n = patch.shape[0]
        rows = np.full(n, -1, np.int64)
        code = np.ones(n, np.int64)
        # local coordinates inside the current node: the unit square or the unit triangle
        s = uv[:, 0].copy()
        t = uv[:, 1].copy()
        quad = self.scene.kind[patch] == QUAD
        todo = np.arange(n)
        for _ in range(self.max_level + 1):
            if todo.size == 0:
                break
            found = self._find(patch[todo], code[todo])
            hit = found >= 0
            rows[todo[hit]] = found[hit]
            todo = todo[~hit]
            if todo.size == 0:
                break
            ss, tt, q = s[todo], t[todo], quad[todo]
            # quads: children 0..3 are lower-left, lower-right, upper-right, upper-left
            hu, hv = ss >= 0.5, tt >= 0.5
            kq = np.where(hv, np.where(hu, 2, 3), np.where(hu, 1, 0))
            sq = np.where(hu, 2 * ss - 1, 2 * ss)
            tq = np.where(hv, 2 * tt - 1, 2 * tt)
            # triangles: corner children 0, 1, 2 and the flipped middle child 3 (mesh.children)
            kt = np.where(ss >= 0.5, 1, np.where(tt >= 0.5, 2, np.where(ss + tt <= 0.5, 0, 3)))
            st_t = np.select([kt == 0, kt == 1, kt == 2],
                             [2 * ss, 2 * ss - 1, 2 * ss], 1 - 2 * ss)
            tt_t = np.select([kt == 0, kt == 1, kt == 2],
                             [2 * tt, 2 * tt, 2 * tt - 1], 1 - 2 * tt)
            k = np.where(q, kq, kt)
            s[todo] = np.where(q, sq, st_t)
            t[todo] = np.where(q, tq, tt_t)
            code[todo] = 4 * code[todo] + k
        st = np.zeros((n, 2))
        ok = rows >= 0
        st[ok] = reference_coords(self.el.take(rows[ok]), uv[ok])
        return rows, st


def reference_coords(el: Elements, uv: np.ndarray) -> np.ndarray:
    """Invert each element's affine frame (:func:`~usdrad.mesh.geometry.element_uv`):
    uv (n, 2) -> st (n, 2)."""
    c = el.uvi.astype(np.float64) / RES
    a = c[:, 1] - c[:, 0]
    b = c[:, 3] - c[:, 0]
    r = uv - c[:, 0]
    det = a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]
    s = (r[:, 0] * b[:, 1] - r[:, 1] * b[:, 0]) / det
    t = (a[:, 0] * r[:, 1] - a[:, 1] * r[:, 0]) / det
    return np.stack([s, t], axis=1)


class HitLookup:
    """Ray hits -> (element row, reference point) for one mesh.

    Parameters
    ----------
    scene : Scene
    el : Elements
    tri_patch : (T,) int64
        The tracer's triangle -> patch map.
    """

    def __init__(self, scene: Scene, el: Elements, tri_patch: np.ndarray):
        self.scene = scene
        self.tri_patch = tri_patch
        self.leaves = LeafLookup(scene, el)

    def __call__(self, tri: np.ndarray, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``tri`` (n,) hit triangles (all >= 0), ``p`` (n, 3) hit points -> rows (n,), st (n, 2)."""
        patch = self.tri_patch[tri]
        uv = invert_patch_map(self.scene, patch, p)
        return self.leaves.locate(patch, uv)
