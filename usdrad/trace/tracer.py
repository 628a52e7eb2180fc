"""Embree behind one small interface: one BVH for the whole scene, batched queries.

Every patch is tessellated into triangles for the BVH. Planar patches need two (quads) or
one (triangles); a non-planar bilinear quad is tessellated finely enough that the
triangles stay within a small fraction of its geometric tolerance of the true surface, so
points sampled on the bilinear surface never start behind their own triangles. Curved
patches (subdivision surfaces, implicit prims) get the coarsest uniform grid whose triangles
stay within :data:`CURVED_TOLERANCE` of that tolerance from the exact surface.

Ray offsets (:mod:`usdrad.trace.offsets`) follow each point's floating-point magnitude; on
folded and curved patches they add the patch's geometric tolerance (:func:`tolerances`: a
fraction of the prim's own size, at most the old 10^-4 of the scene's diagonal).
"""

from __future__ import annotations

import threading
from concurrent.futures import ThreadPoolExecutor

import numpy as np
from embreex import rtcore_scene
from embreex.mesh_construction import TriangleMesh

from .. import mesh
from ..sampling import orthonormal_frame
from ..scene import QUAD, Scene
from . import offsets
from .frame import prim_boxes

#: Geometric tolerance of folded and curved patches: at most this fraction of the scene's
#: diagonal ...
OFFSET_FRACTION = 1e-4
#: ... and at most this fraction of the prim's own diagonal (an object on a ground plane
#: 10^4 times its size keeps a tolerance of its own size).
PRIM_FRACTION = 1e-3


#: Curved patches: how far the surface may lie *behind* the tessellation (on the side its
#: points are offset to), as a fraction of the ray offset, so that a sample point offset
#: along its normal stays in front of the triangles (concave regions).
CURVED_TOLERANCE = 0.25


#: ... and how far from it on either side, in ray offsets (what other surfaces see).
CURVED_VISIBILITY = 2.0


#: Finest grid of a curved patch (cells per side; a large, strongly curved patch, such as a
#: subdivided cube's face, needs 128).
CURVED_MAX_GRID = 256


def tolerances(scene: Scene) -> np.ndarray:
    """Geometric tolerance of every patch (P,): ``OFFSET_FRACTION`` of the scene's diagonal,
    or ``PRIM_FRACTION`` of its prim's diagonal where that is less."""
    lo, hi = prim_boxes(scene)
    with np.errstate(invalid="ignore"):
        prim = np.nan_to_num(np.linalg.norm(hi - lo, axis=1), nan=0.0, posinf=0.0)
    return np.minimum(OFFSET_FRACTION * scene.diagonal, PRIM_FRACTION * prim[scene.prim])


def _fold_grid(scene: Scene, tolerance) -> np.ndarray:
    """Cells per side (P,) of each flat patch's grid: 1, or more for a folded quad, so that
    its triangles stay within 5 % of ``tolerance`` (scalar or (P,)) of the bilinear surface."""
    c = scene.corners
    curved = scene.curved_patches(np.arange(scene.n_patches))
    quad = (scene.kind == QUAD) & ~curved
    # Distance of corner 3 from the plane of corners 0, 1, 2 bounds the bilinear fold.
    n = np.cross(c[:, 1] - c[:, 0], c[:, 2] - c[:, 0])
    nn = np.linalg.norm(n, axis=1)
    fold = np.abs(np.einsum("ij,ij->i", c[:, 3] - c[:, 0], n)) / np.maximum(nn, 1e-300)
    fold = np.where(quad, fold, 0.0)
    # A k x k grid of bilinear cells deviates from the surface by about fold / (4 k^2).
    with np.errstate(divide="ignore", invalid="ignore"):
        k = np.ceil(np.sqrt(fold / (4.0 * 0.05 * np.maximum(tolerance, 1e-300))))
    return np.clip(np.nan_to_num(k, nan=1.0), 1, 64).astype(np.int64)


def _tessellation(scene: Scene, tolerance) -> tuple[np.ndarray, ...]:
    """Triangles of all patches: vertices (T, 3, 3), owning patch (T,), the scene-wide
    source point of each triangle corner (T, 3) (-1 for points a folded quad's or a curved
    patch's grid adds) and each corner's patch coordinates (T, 3, 2). ``tolerance``
    (scalar or (P,)): the patches' geometric tolerance (:func:`tolerances`)."""
    c = scene.corners
    curved = scene.curved_patches(np.arange(scene.n_patches))
    quad = (scene.kind == QUAD) & ~curved
    tol = np.broadcast_to(np.asarray(tolerance, np.float64), (scene.n_patches,))
    k = _fold_grid(scene, tol)
    pid = _scene_points(scene)
    tris, owner, ids, uvs = [], [], [], []
    unit = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    planar_quad = quad & (k == 1)
    pq = np.flatnonzero(planar_quad)
    if pq.size:
        tris.append(np.stack([c[pq][:, [0, 1, 2]], c[pq][:, [0, 2, 3]]], 1).reshape(-1, 3, 3))
        owner.append(np.repeat(pq, 2))
        ids.append(np.stack([pid[pq][:, [0, 1, 2]], pid[pq][:, [0, 2, 3]]], 1).reshape(-1, 3))
        uvs.append(np.tile(unit[[0, 1, 2, 0, 2, 3]].reshape(2, 3, 2), (pq.size, 1, 1)))
    tr = np.flatnonzero(~quad & ~curved)
    if tr.size:
        tris.append(c[tr][:, [0, 1, 2]])
        owner.append(tr)
        ids.append(pid[tr][:, :3])
        uvs.append(np.tile(unit[[0, 1, 3]], (tr.size, 1, 1)))
    for p in np.flatnonzero(quad & (k > 1)):
        kk = int(k[p])
        g = np.linspace(0.0, 1.0, kk + 1)
        u, v = np.meshgrid(g, g, indexing="ij")
        w = np.stack([u, v], -1)
        uvs.append(np.concatenate([
            np.stack([w[:-1, :-1], w[1:, :-1], w[1:, 1:]], -2).reshape(-1, 3, 2),
            np.stack([w[:-1, :-1], w[1:, 1:], w[:-1, 1:]], -2).reshape(-1, 3, 2)]))
        u, v = u[..., None], v[..., None]
        x = ((1 - u) * (1 - v) * c[p, 0] + u * (1 - v) * c[p, 1] + u * v * c[p, 2]
             + (1 - u) * v * c[p, 3])
        a, b, cc, d = x[:-1, :-1], x[1:, :-1], x[1:, 1:], x[:-1, 1:]
        t = np.concatenate([np.stack([a, b, cc], -2).reshape(-1, 3, 3),
                            np.stack([a, cc, d], -2).reshape(-1, 3, 3)])
        tris.append(t)
        owner.append(np.full(t.shape[0], p))
        ids.append(np.full((t.shape[0], 3), -1, np.int64))
    if np.any(curved):
        t, o, w = _curved_tessellation(scene, np.flatnonzero(curved),
                                       CURVED_TOLERANCE * tol, CURVED_VISIBILITY * tol)
        tris.append(t)
        uvs.append(w)
        owner.append(o)
        ids.append(np.full((t.shape[0], 3), -1, np.int64))
    if not tris:
        return (np.zeros((0, 3, 3)), np.zeros(0, np.int64), np.zeros((0, 3), np.int64),
                np.zeros((0, 3, 2)))
    return (np.concatenate(tris), np.concatenate(owner).astype(np.int64),
            np.concatenate(ids).astype(np.int64), np.concatenate(uvs))


def _grid(k: int, quad: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A uniform (u,v) grid of ``k`` cells a side: points (m, 2), triangles (t, 3) into them
    (counter-clockwise in (u,v)), and each triangle's centroid (t, 2)."""
    g = np.arange(k + 1) / k
    if quad:
        u, v = np.meshgrid(g, g, indexing="ij")
        pts = np.stack([u.ravel(), v.ravel()], 1)
        i, j = np.meshgrid(np.arange(k), np.arange(k), indexing="ij")
        a = (i * (k + 1) + j).ravel()
        b, c, d = a + (k + 1), a + (k + 1) + 1, a + 1
        tri = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])
    else:
        ii, jj = np.meshgrid(np.arange(k + 1), np.arange(k + 1), indexing="ij")
        keep = (ii + jj) <= k
        index = -np.ones((k + 1, k + 1), np.int64)
        index[keep] = np.arange(int(keep.sum()))
        pts = np.stack([ii[keep] / k, jj[keep] / k], 1)
        up = [(index[i, j], index[i + 1, j], index[i, j + 1])
              for i in range(k) for j in range(k - i)]
        down = [(index[i + 1, j], index[i + 1, j + 1], index[i, j + 1])
                for i in range(k) for j in range(k - i - 1)]
        tri = np.array(up + down, np.int64).reshape(-1, 3)
    return pts, tri, pts[tri].mean(axis=1)


def _curved_tessellation(scene: Scene, patches: np.ndarray, behind: np.ndarray,
                         apart: np.ndarray):
    """Triangles of curved patches (T, 3, 3), their owners (T,) and their corners' (u,v)
    (T, 3, 2), patch by patch: per patch
    the coarsest grid (1, 2, 4, ... cells a side) whose triangles the surface lies at most
    ``behind`` (P,) behind (on the side sample points are offset to: both for double-sided
    prims) and at most ``apart`` (P,) from on either side, measured along each triangle's
    normal at its (u,v) centroid and edge midpoints (a tangential slide of the
    parametrisation moves no point off the surface)."""
    sided = np.array([p.double_sided for p in scene.prims] + [False], bool)
    out_t: dict[int, np.ndarray] = {}
    out_uv: dict[int, np.ndarray] = {}
    todo = patches
    k = 1
    while todo.size:
        left = []
        for quad in (True, False):
            sel = todo[(scene.kind[todo] == QUAD) == quad]
            if sel.size == 0:
                continue
            pts, tri, cen = _grid(k, quad)
            probe = np.concatenate([cen, 0.5 * (pts[tri[:, 0]] + pts[tri[:, 1]]),
                                    0.5 * (pts[tri[:, 1]] + pts[tri[:, 2]]),
                                    0.5 * (pts[tri[:, 2]] + pts[tri[:, 0]])])
            step = max(1, (1 << 20) // (len(pts) + len(probe)))
            for lo in range(0, sel.size, step):
                part = sel[lo:lo + step]
                x = mesh.curved_map(scene, np.repeat(part, len(pts)),
                                    np.tile(pts, (part.size, 1)))[0].reshape(part.size, -1, 3)
                y = mesh.curved_map(scene, np.repeat(part, len(probe)),
                                    np.tile(probe, (part.size, 1)))[0].reshape(part.size, -1, 3)
                tv = x[:, tri]                                   # (p, t, 3, 3)
                nrm = np.cross(tv[:, :, 1] - tv[:, :, 0], tv[:, :, 2] - tv[:, :, 0])
                nrm /= np.maximum(np.linalg.norm(nrm, axis=-1, keepdims=True), 1e-300)
                nrm = np.tile(nrm, (1, 4, 1)) * scene.sign[part][:, None, None]
                base = np.tile(tv[:, :, 0], (1, 4, 1))
                h = np.einsum("ptc,ptc->pt", y - base, nrm)     # > 0: surface in front
                back = np.where(sided[scene.prim[part]][:, None], np.abs(h), -h).max(axis=1)
                done = ((back <= behind[part]) & (np.abs(h).max(axis=1) <= apart[part])) | \
                    (k >= CURVED_MAX_GRID)
                for p, xs in zip(part[done], x[done]):
                    out_t[int(p)] = xs[tri]
                    out_uv[int(p)] = pts[tri]
                left.append(part[~done])
        todo = np.concatenate(left) if left else np.zeros(0, np.int64)
        k *= 2
    keys = sorted(out_t)
    return (np.concatenate([out_t[p] for p in keys]),
            np.concatenate([np.full(len(out_t[p]), p, np.int64) for p in keys]),
            np.concatenate([out_uv[p] for p in keys]))




def _scene_points(scene: Scene) -> np.ndarray:
    """Patch corners' source points numbered across the scene (prim by prim): (P, 4) int64,
    -1 where absent."""
    pts = scene.points
    if pts.size == 0:
        return pts.astype(np.int64)
    top = np.zeros(int(scene.prim.max()) + 1, np.int64)
    np.maximum.at(top, scene.prim, pts.max(axis=1) + 1)
    base = np.concatenate([[0], np.cumsum(top)[:-1]])
    return np.where(pts >= 0, base[scene.prim][:, None] + pts, -1)


def embree_buffers(triangles: np.ndarray, ids: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Float32 vertices (V, 3) and int32 corner indices (T, 3) for Embree.

    Corners with a source point share one vertex (a mesh's triangles are given once, not
    three vertices each: Embree's buffers, and the copy embreex makes of them, shrink about
    6x), provided every use of a point has bit-identical coordinates; otherwise, and for the
    points a folded quad's grid adds, each corner is its own vertex. Same triangles in the
    same order either way (primID = triangle index).
    """
    t = triangles.shape[0]
    tri32 = triangles.astype(np.float32)
    unwelded = tri32.reshape(-1, 3), np.arange(3 * t, dtype=np.int32).reshape(t, 3)
    shared = np.all(ids >= 0, axis=1)
    if not np.any(shared):
        return unwelded
    sid, sv = ids[shared].ravel(), tri32[shared].reshape(-1, 3)
    g = int(sid.max()) + 1
    rest = np.flatnonzero(~shared)
    if g + 3 * rest.size >= 2 ** 31:
        return unwelded
    verts = np.zeros((g, 3), np.float32)
    verts[sid] = sv
    if not np.array_equal(verts[sid], sv):   # a point placed twice differently: no welding
        return unwelded
    idx = np.empty((t, 3), np.int64)
    idx[shared] = ids[shared]
    idx[rest] = g + np.arange(3 * rest.size).reshape(-1, 3)
    return np.concatenate([verts, tri32[rest].reshape(-1, 3)]), idx.astype(np.int32)


class Tracer:
    """Closest-hit and occlusion queries over all of a scene's patches.

    Attributes
    ----------
    triangles : (T, 3, 3) float64
        BVH triangles in world space.
    patch : (T,) int64
        Patch that owns each triangle.
    uv : (T, 3, 2) float64
        Patch coordinates (u,v) of each triangle corner (exact: the grids are made in (u,v)).
    normal : (T, 3) float64
        Unit front normal of each triangle (the owning patch's orientation).
    tangent, bitangent : (T, 3) float64
        Tangent frame completing ``normal`` (for hemisphere sampling at hits).
    area : (T,) float64
    buffers : ((V, 3) float32, (T, 3) int32)
        What Embree was given: :func:`embree_buffers` (shared vertices where exact).
    tolerance : (P,) float64
        Geometric tolerance of each patch (:func:`tolerances`), scene units.
    floor : float
        Smallest ray offset (:data:`usdrad.trace.offsets.FLOOR` of the scene's diagonal).
    spawn : (T, 7) float64; patch_spawn : (P, 4) float64
        Ray-offset tables (:mod:`usdrad.trace.offsets`): per triangle its coordinates'
        magnitudes, the offset's floor plus the patch's tolerance where it is folded or
        curved, and its corner 0; per patch the same without the corner.
    rays : int
        Rays traced so far (all threads).
    """

    def __init__(self, scene: Scene, threads: int | None = None, batch: int = 1 << 16):
        self.tolerance = tolerances(scene)
        self.floor = offsets.FLOOR * scene.diagonal
        self.triangles, self.patch, ids, self.uv = _tessellation(scene, self.tolerance)
        e1 = self.triangles[:, 1] - self.triangles[:, 0]
        e2 = self.triangles[:, 2] - self.triangles[:, 0]
        cr = np.cross(e1, e2)
        self.area = 0.5 * np.linalg.norm(cr, axis=1)
        with np.errstate(invalid="ignore", divide="ignore"):
            self.normal = np.nan_to_num(cr / (2.0 * self.area[:, None]))
        self.normal *= scene.sign[self.patch][:, None]
        self.tangent, self.bitangent = orthonormal_frame(self.normal)
        approx = scene.curved_patches(np.arange(scene.n_patches)) | \
            (_fold_grid(scene, self.tolerance) > 1)
        self.spawn, self.patch_spawn = offsets.tables(
            self.triangles, self.patch, np.where(approx, self.tolerance, 0.0), self.floor)
        self.buffers = embree_buffers(self.triangles, ids)
        self._embree = None
        self._embree_lock = threading.Lock()
        self.threads = max(1, int(threads or 1))
        self.batch = batch
        self.rays = 0
        self._lock = threading.Lock()
        self._pool = ThreadPoolExecutor(self.threads) if self.threads > 1 else None

    def offsets_at(self, patch: np.ndarray, normal: np.ndarray) -> np.ndarray:
        """Ray offsets (n,) of points on ``patch`` (n,) with unit normals ``normal`` (n, 3):
        the distance a ray leaving such a point starts in front of it."""
        return offsets.spawn_distances(self.patch_spawn, np.asarray(patch, np.int64), normal)

    @property
    def _scene(self):
        """embreex's scene of :attr:`buffers`, built on first use: embreex copies buffers one
        element at a time through Python indexing (about 25 us a triangle, 8 s for 300k), and
        a bake that traces with Embree packets never needs it."""
        if self._embree is None:
            with self._embree_lock:
                if self._embree is None:
                    scene = rtcore_scene.EmbreeScene()
                    self._mesh = TriangleMesh(scene, *self.buffers)
                    self._embree = scene
        return self._embree

    @_scene.setter
    def _scene(self, scene) -> None:
        self._embree = scene

    def _run(self, origins, directions, dists, query):
        o = np.array(origins, dtype=np.float32, order="C")
        d = np.array(directions, dtype=np.float32, order="C")
        t = np.array(dists, dtype=np.float32, order="C")
        n = o.shape[0]
        with self._lock:
            self.rays += n
        if query == "OCCLUDED":
            def job(s):
                return self._scene.run(o[s], d[s], dists=t[s], query="OCCLUDED")
        else:
            def job(s):
                r = self._scene.run(o[s], d[s], dists=t[s], output=1)
                return r["primID"], r["tfar"]
        if n <= self.batch or self._pool is None:
            return job(slice(0, n))
        parts = list(self._pool.map(job, [slice(i, i + self.batch) for i in range(0, n, self.batch)]))
        if query == "OCCLUDED":
            return np.concatenate(parts)
        return np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts])

    def intersect(self, origins: np.ndarray, directions: np.ndarray,
                  max_dist: np.ndarray | float = 1e30) -> tuple[np.ndarray, np.ndarray]:
        """Closest hits of rays (n, 3), (n, 3).

        Returns
        -------
        tri : (n,) int64
            Hit triangle, -1 for a miss.
        t : (n,) float64
            Hit distance (meaningless where ``tri < 0``).
        """
        n = origins.shape[0]
        if n == 0:
            return np.zeros(0, np.int64), np.zeros(0)
        dist = np.broadcast_to(np.asarray(max_dist, np.float32), (n,))
        prim, tfar = self._run(origins, directions, dist, "INTERSECT")
        return prim.astype(np.int64), tfar.astype(np.float64)

    def occluded(self, origins: np.ndarray, directions: np.ndarray,
                 max_dist: np.ndarray) -> np.ndarray:
        """Whether anything lies within ``max_dist`` (n,) along each ray: (n,) bool."""
        n = origins.shape[0]
        if n == 0:
            return np.zeros(0, bool)
        hit = self._run(origins, directions, np.broadcast_to(max_dist, (n,)), "OCCLUDED")
        return np.asarray(hit) >= 0

    def intersect32(self, origins: np.ndarray, directions: np.ndarray,
                    max_dist: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`intersect` on C-contiguous float32 arrays, no copies, on the calling thread.

        Returns Embree's own ``primID`` (n,) int32 (-1: miss) and ``tfar`` (n,) float32.
        embreex writes the hit distances into ``max_dist`` itself: pass a scratch array.
        """
        n = origins.shape[0]
        if n == 0:
            return np.zeros(0, np.int32), np.zeros(0, np.float32)
        with self._lock:
            self.rays += n
        r = self._scene.run(origins, directions, dists=max_dist, output=1)
        return r["primID"], r["tfar"]

    def occluded32(self, origins: np.ndarray, directions: np.ndarray,
                   max_dist: np.ndarray) -> np.ndarray:
        """:meth:`occluded` on C-contiguous float32 arrays: (n,) int32, >= 0 where blocked
        (``max_dist`` may be overwritten, as for :meth:`intersect32`)."""
        n = origins.shape[0]
        if n == 0:
            return np.zeros(0, np.int32)
        with self._lock:
            self.rays += n
        return self._scene.run(origins, directions, dists=max_dist, query="OCCLUDED")

    def count(self, n: int) -> None:
        """Add ``n`` rays traced elsewhere (Embree packets from compiled code)."""
        with self._lock:
            self.rays += int(n)

    def intersect_uv(self, origins: np.ndarray, directions: np.ndarray,
                     max_dist: np.ndarray | float = 1e30):
        """Closest hits with their barycentrics, on the calling thread (textured scenes).

        Returns ``tri`` (n,) int64 (-1: a miss), ``t``, ``u``, ``v`` (n,) float32 (Embree's
        hit distance and the weights of the triangle's corners 1 and 2)."""
        n = origins.shape[0]
        if n == 0:
            z = np.zeros(0, np.float32)
            return np.zeros(0, np.int64), z, z.copy(), z.copy()
        o = np.ascontiguousarray(origins, np.float32)
        d = np.ascontiguousarray(directions, np.float32)
        far = np.array(np.broadcast_to(np.asarray(max_dist, np.float32), (n,)), np.float32)
        with self._lock:
            self.rays += n
        r = self._scene.run(o, d, dists=far, output=1)
        return r["primID"].astype(np.int64), r["tfar"], r["u"], r["v"]

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True)
            self._pool = None
