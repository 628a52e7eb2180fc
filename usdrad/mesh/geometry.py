"""Elements mapped back to 3D: positions, normals, area densities, areas, quadrature.

Within an element a reference coordinate (s,t) (unit square, or the unit right triangle)
maps affinely to (u,v), which maps to 3D bilinearly (quad) or affinely (triangle), or, on a
curved patch (a subdivision surface or an implicit prim), by its exact map
(:func:`curved_map`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..sampling import square_to_triangle
from ..scene import FLAT, QUAD, SHAPE, SPLINE, TRI, Scene
from ..surface.evaluate import evaluate_splines
from ..surface.shapes import evaluate_shapes
from .quadtree import RES, Elements

#: Quadrature points evaluated at once by :func:`areas` (bounds its working memory).
AREA_BLOCK_POINTS = 1 << 18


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


def curved_map(scene: Scene, patch: np.ndarray, uv: np.ndarray, local: bool = False):
    """Position and tangents on curved patches (``scene.surface`` not FLAT).

    Parameters
    ----------
    patch : (m,) int64
    uv : (m, 2) float64
    local : bool
        In the prim's own space (what the writer authors) instead of world space.

    Returns
    -------
    x, xu, xv : (m, 3) float64
    """
    cv = scene.curved
    sf = scene.surface[patch]
    ref = scene.surface_ref[patch]
    out = [np.zeros((patch.size, 3)) for _ in range(3)]
    spl = np.flatnonzero(sf == SPLINE)
    if spl.size:
        got = evaluate_splines(ref[spl], uv[spl], cv.node_child, cv.node_leaf,
                               cv.ctrl_local if local else cv.ctrl)
        for o, g in zip(out, got):
            o[spl] = g
    shp = np.flatnonzero(sf == SHAPE)
    if shp.size:
        got = evaluate_shapes(ref[shp], uv[shp], cv.shape, cv.shape_xform, world=not local)
        for o, g in zip(out, got):
            o[shp] = g
    return tuple(out)


def surface_map(scene: Scene, patch: np.ndarray, uv: np.ndarray, local: bool = False):
    """Position and tangents of patch points, flat and curved: ``patch`` (E,), ``uv``
    (E, q, 2) -> three (E, q, 3) (:func:`patch_map` where every patch is flat)."""
    corners = (scene.corners_local if local else scene.corners)[patch]
    kind = scene.kind[patch]
    curved = scene.curved_patches(patch)
    if not np.any(curved):
        return patch_map(kind, corners, uv)
    out = [np.empty(uv.shape[:-1] + (3,)) for _ in range(3)]
    flat = ~curved
    if np.any(flat):
        for o, part in zip(out, patch_map(kind[flat], corners[flat], uv[flat])):
            o[flat] = part
    q = uv.shape[1]
    got = curved_map(scene, np.repeat(patch[curved], q), uv[curved].reshape(-1, 2), local)
    for o, part in zip(out, got):
        o[curved] = part.reshape(-1, q, 3)
    return tuple(out)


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
    x, xu, xv = surface_map(scene, el.patch, uv, local)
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

    Flat triangles always; flat quads whose 4th corner lies within 1e-6 of their extent of
    the plane of the other three (float32 input points): the rule's relative error is then
    O(1e-12). Curved patches never.
    """
    c = scene.corners if patches is None else scene.corners[patches]
    kind = scene.kind if patches is None else scene.kind[patches]
    n = np.cross(c[:, 1] - c[:, 0], c[:, 2] - c[:, 0])
    fold = np.abs(np.einsum("ij,ij->i", c[:, 3] - c[:, 0], n))
    size = np.einsum("ij,ij->i", n, n) ** 0.5 * np.abs(c - c[:, :1]).max(axis=(1, 2))
    flat = (kind != QUAD) | (fold <= 1e-6 * np.maximum(size, 1e-300))
    if scene.surface is not None:
        flat &= scene.surfaces[slice(None) if patches is None else patches] == FLAT
    return flat


def centroids(scene: Scene, el: Elements) -> Points:
    """Centre of each element's reference domain mapped to 3D (q = 1)."""
    tri = scene.kind[el.patch] == TRI
    st = np.where(tri[:, None, None], 1.0 / 3.0, 0.5) * np.ones((len(el), 1, 2))
    return evaluate(scene, el, st)


def corner_count(scene: Scene, el: Elements) -> np.ndarray:
    """3 for triangle elements, 4 for quads: (E,)."""
    return np.where(scene.kind[el.patch] == QUAD, 4, 3)


def corner_reference(scene: Scene, el: Elements) -> np.ndarray:
    """Reference (s,t) of the element corners: (E, 4, 2)."""
    quad = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], float)
    tri = np.array([[0, 0], [1, 0], [0, 1], [0, 1]], float)
    return np.where((scene.kind[el.patch] == QUAD)[:, None, None], quad[None], tri[None])
