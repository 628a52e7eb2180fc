"""What a surface point reflects, emits and whether light passes it: constants or textures.

:class:`Surface` answers for sample points (patch, (u, v)) and for ray hits (BVH triangle and
its barycentrics): the albedo, the emission and, on cut-out materials, whether the hit lies
where opacity is below the material's ``opacityThreshold`` (the ray then goes on through).
A hit's patch (u, v) is the barycentric blend of its triangle's corner (u, v), its texture
coordinates the patch's st at that (u, v) (:func:`usdrad.texture.patch_st_1`), so hits and
sample points read a texture through the same map. The compiled kernels get the same
tables (:meth:`Surface.tables`) and call the same scalar routines as the numpy paths here.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from ..mesh.lookup import invert_patch_map
from ..scene import QUAD, Scene
from ..texture import BF_THRESHOLD, TextureTable, lookup_1, patch_st_1
from .offsets import spawn_distances

_JIT = dict(cache=True, nogil=True, error_model="numpy")
#: Loops over points and hits: no reference counting (as :data:`usdrad.trace.kernels._HOT`).
_HOT = dict(_JIT, _nrt=False)

#: Bits of :attr:`Surface.tri_tex`: the triangle's albedo, emission, opacity is textured.
TEX_ALBEDO, TEX_EMISSION, TEX_OPACITY = 1, 2, 4

#: Most cut-out layers one ray passes before the rest counts as opaque.
MAX_LAYERS = 64


@njit(inline="always")
def hit_value_1(surf, col, tri, hu, hv):
    """Channel ``col`` (0 albedo, 1 emission, 2 opacity) of the texture at a hit on BVH
    triangle ``tri`` with barycentrics ``hu``, ``hv`` (Embree's u, v): three floats."""
    quad, st, texture, tri_patch, tri_uv, tri_tex, texels, levels, images, bind_i, bind_f, \
        udim = surf
    p = tri_patch[tri]
    w0 = 1.0 - hu - hv
    u = w0 * tri_uv[tri, 0, 0] + hu * tri_uv[tri, 1, 0] + hv * tri_uv[tri, 2, 0]
    v = w0 * tri_uv[tri, 0, 1] + hu * tri_uv[tri, 1, 1] + hv * tri_uv[tri, 2, 1]
    s, t = patch_st_1(quad[p], st, p, u, v)
    return lookup_1(texels, levels, images, bind_i, bind_f, udim, texture[p, col], s, t, 0)


@njit(inline="always")
def passes_1(surf, tri, hu, hv):
    """Whether a hit lies on a cut-out (opacity below the threshold): light goes on."""
    quad, st, texture, tri_patch, tri_uv, tri_tex, texels, levels, images, bind_i, bind_f, \
        udim = surf
    if not (tri_tex[tri] & TEX_OPACITY):
        return False
    o, _, _ = hit_value_1(surf, 2, tri, hu, hv)
    return o < bind_f[texture[tri_patch[tri], 2], BF_THRESHOLD]


@njit(**_HOT)
def _hit_values(surf, col, tri, hu, hv, out):
    for k in range(tri.shape[0]):
        out[k, 0], out[k, 1], out[k, 2] = hit_value_1(surf, col, tri[k], np.float64(hu[k]),
                                                      np.float64(hv[k]))


@njit(**_HOT)
def _passes(surf, tri, hu, hv, out):
    for k in range(tri.shape[0]):
        out[k] = tri[k] >= 0 and passes_1(surf, tri[k], np.float64(hu[k]), np.float64(hv[k]))


@njit(**_HOT)
def _point_values(quad, st, texture, texels, levels, images, bind_i, bind_f, udim, col, patch,
                  uv, out):
    for k in range(patch.shape[0]):
        p = patch[k]
        b = texture[p, col]
        if b < 0:
            continue
        s, t = patch_st_1(quad[p], st, p, uv[k, 0], uv[k, 1])
        out[k, 0], out[k, 1], out[k, 2] = lookup_1(texels, levels, images, bind_i, bind_f,
                                                   udim, b, s, t, 0)


@dataclass
class Surface:
    """Albedo, emission and cut-outs of a scene's patches and BVH triangles.

    Attributes
    ----------
    scene : Scene
    tri_patch : (T,) int64
        The tracer's triangle -> patch map.
    tri_uv : (T, 3, 2) float64
        Patch (u, v) of each triangle's corners (textured patches only; zero elsewhere).
    tri_tex : (T,) int8
        :data:`TEX_ALBEDO` | :data:`TEX_EMISSION` | :data:`TEX_OPACITY` bits per triangle.
    table : TextureTable
    dark : (P,) bool or None
    """

    scene: Scene
    tri_patch: np.ndarray
    tri_uv: np.ndarray
    tri_tex: np.ndarray
    table: TextureTable
    #: (P,) bool or None: patches whose sample points emit nothing (the back sides of
    #: double-sided surfaces, which emit from the front only)
    dark: np.ndarray | None = None

    @classmethod
    def build(cls, scene: Scene, tri_patch: np.ndarray, corner_uv: np.ndarray) -> Surface:
        """``tri_patch`` (T,): the tracer's triangle -> patch map; ``corner_uv`` (T, 3, 2):
        its triangles' corners in patch coordinates (exact, from the tessellation's grids)."""
        t = tri_patch.shape[0]
        tri_uv = np.zeros((t, 3, 2))
        tri_tex = np.zeros(t, np.int8)
        table = scene.textures if scene.textured else TextureTable.empty()
        if scene.textured:
            tex = scene.texture[tri_patch] >= 0
            tri_tex = (tex[:, 0] * TEX_ALBEDO + tex[:, 1] * TEX_EMISSION
                       + tex[:, 2] * TEX_OPACITY).astype(np.int8)
            rows = np.flatnonzero(tri_tex)
            if rows.size:
                tri_uv[rows] = corner_uv[rows]
        return cls(scene, np.ascontiguousarray(tri_patch, np.int64), tri_uv, tri_tex, table)

    @property
    def textured(self) -> bool:
        return bool(np.any(self.tri_tex))

    @property
    def cutouts(self) -> bool:
        return bool(np.any(self.tri_tex & TEX_OPACITY))

    def tables(self) -> tuple:
        """The arrays :func:`hit_value_1` and :func:`passes_1` take, as one tuple."""
        s = self.scene
        return (np.ascontiguousarray(s.kind == QUAD), np.ascontiguousarray(s.st, np.float64),
                np.ascontiguousarray(s.texture, np.int64), self.tri_patch,
                np.ascontiguousarray(self.tri_uv), np.ascontiguousarray(self.tri_tex),
                *self.table.arrays)

    def at_points(self, patch: np.ndarray, uv: np.ndarray | None, x: np.ndarray | None = None):
        """Albedo and emission at sample points, and which points lie on textured albedo.

        ``patch`` (n,); ``uv`` (n, 2) patch coordinates (None: found from the world points
        ``x`` (n, 3)). Returns ``rho`` (n, 3), ``emit`` (n, 3) and ``textured`` (n,) bool.
        Untextured patches give their constants (exact copies).
        """
        s = self.scene
        rho = s.albedo[patch]
        emit = s.emission[patch]
        textured = s.texture[patch, 0] >= 0
        if self.textured and np.any(s.texture[patch, :2] >= 0):
            if uv is None:
                uv = invert_patch_map(s, patch, x)
            args = (np.ascontiguousarray(s.kind == QUAD), np.ascontiguousarray(s.st, np.float64),
                    np.ascontiguousarray(s.texture, np.int64), *self.table.arrays)
            p64 = np.ascontiguousarray(patch, np.int64)
            uv = np.ascontiguousarray(uv, np.float64)
            _point_values(*args, 0, p64, uv, rho)
            _point_values(*args, 1, p64, uv, emit)
        if self.dark is not None:
            emit[self.dark[patch]] = 0.0
        return rho, emit, textured

    def at_hits(self, col: int, tri: np.ndarray, hu: np.ndarray, hv: np.ndarray,
                const: np.ndarray) -> np.ndarray:
        """Channel ``col`` at hits (``tri`` (n,) >= 0, barycentrics ``hu``, ``hv`` (n,)):
        the per-patch constants ``const`` (P, 3) where the channel is not textured."""
        out = const[self.tri_patch[tri]]
        bit = (TEX_ALBEDO, TEX_EMISSION, TEX_OPACITY)[col]
        sel = np.flatnonzero(self.tri_tex[tri] & bit)
        if sel.size:
            vals = np.empty((sel.size, 3))
            _hit_values(self.tables(), col, np.ascontiguousarray(tri[sel], np.int64),
                        np.ascontiguousarray(hu[sel]), np.ascontiguousarray(hv[sel]), vals)
            out[sel] = vals
        return out

    def passes(self, tri: np.ndarray, hu: np.ndarray, hv: np.ndarray) -> np.ndarray:
        """Whether each hit (``tri`` (n,), -1: a miss) lies on a cut-out: (n,) bool."""
        out = np.zeros(tri.shape[0], np.bool_)
        if self.cutouts and tri.size:
            _passes(self.tables(), np.ascontiguousarray(tri, np.int64), np.ascontiguousarray(hu),
                    np.ascontiguousarray(hv), out)
        return out


def through_cutouts(tracer, surface: Surface, org32: np.ndarray, dir32: np.ndarray,
                    far: np.ndarray, prim: np.ndarray, t: np.ndarray, hu: np.ndarray,
                    hv: np.ndarray) -> None:
    """Carry rays on past the cut-out hits of a first intersection, in place.

    ``org32``, ``dir32`` (n, 3) float32 the rays as Embree saw them, ``far`` (n,) their
    length; ``prim`` (n,) int, ``t``, ``hu``, ``hv`` (n,) float32 their closest hits, updated
    to the first hit that is not cut out (``t`` from the original origin; a ray that leaves
    the scene behind cut-outs becomes a miss). Each step restarts past the cut-out, by the
    hit triangle's ray offset (:mod:`usdrad.trace.offsets`) over the ray's cosine there; a
    ray still cut out after :data:`MAX_LAYERS` layers stops there as if opaque.
    Both tracing paths call this with the same float32 rays, so they agree hit by hit.
    """
    todo = np.flatnonzero(surface.passes(prim, hu, hv))
    if todo.size == 0:
        return
    o = org32.astype(np.float64)
    d = dir32.astype(np.float64)
    acc = np.zeros(prim.shape[0])
    far = np.asarray(far, np.float64)
    for _ in range(MAX_LAYERS):
        if todo.size == 0:
            break
        tri = prim[todo]
        cos = np.abs(np.einsum("ij,ij->i", tracer.normal[tri], d[todo]))
        step = spawn_distances(tracer.spawn, tri, tracer.normal[tri]) / np.maximum(cos, 1e-3)
        acc[todo] += t[todo].astype(np.float64) + step
        left = far[todo] - acc[todo]
        go = left > 0
        gone = todo[~go]
        prim[gone] = -1
        todo = todo[go]
        if todo.size == 0:
            break
        p2, t2, u2, v2 = tracer.intersect_uv(o[todo] + d[todo] * acc[todo, None], d[todo],
                                             left[go])
        hit = p2 >= 0
        prim[todo] = np.where(hit, p2, -1)
        t[todo] = np.where(hit, (acc[todo] + t2).astype(np.float32), t[todo])
        hu[todo], hv[todo] = u2, v2
        todo = todo[hit & surface.passes(p2, u2, v2)]


def visible(tracer, surface: Surface, org32: np.ndarray, dir32: np.ndarray,
            dist: np.ndarray) -> np.ndarray:
    """Shadow rays through cut-outs: (k,) bool, True where nothing opaque lies within
    ``dist`` (the float32 rays of :func:`through_cutouts`)."""
    k = org32.shape[0]
    if k == 0:
        return np.zeros(0, bool)
    prim, t, hu, hv = tracer.intersect_uv(org32, dir32, dist)
    through_cutouts(tracer, surface, org32, dir32, dist, prim, t, hu, hv)
    return prim < 0
