"""Curved patches evaluated at (u,v): one numba implementation, called from the compiled
samplers (:mod:`usdrad.trace.kernels`) and, through the loops here, from numpy.

Two families: *splines* (subdivision surfaces as patch trees of bicubic B-spline leaves,
:mod:`usdrad.surface.tree`) and *shapes* (UsdGeom's implicit prims,
:mod:`usdrad.surface.shapes`). Each returns the point and its two tangents with respect to
the patch's (u,v).
"""

from __future__ import annotations

import numpy as np
from numba import njit

_JIT = dict(cache=True, nogil=True, error_model="numpy")

#: Deepest descent of a patch tree (far more than any tree built).
MAX_DESCENT = 40


@njit(inline="always")
def _basis(s):
    """Uniform cubic B-spline basis at s in [0, 1] and its derivative."""
    r = 1.0 - s
    s2 = s * s
    s3 = s2 * s
    b0 = r * r * r / 6.0
    b1 = (3.0 * s3 - 6.0 * s2 + 4.0) / 6.0
    b2 = (-3.0 * s3 + 3.0 * s2 + 3.0 * s + 1.0) / 6.0
    b3 = s3 / 6.0
    d0 = -0.5 * r * r
    d1 = 1.5 * s2 - 2.0 * s
    d2 = -1.5 * s2 + s + 0.5
    d3 = 0.5 * s2
    return (b0, b1, b2, b3), (d0, d1, d2, d3)


@njit(inline="always")
def descend(root, u, v, node_child, node_leaf):
    """Leaf of a patch tree containing (u,v), the local coordinates there and the scale
    (2**depth) from local to patch coordinates."""
    node = root
    s, t, scale = u, v, 1.0
    for _ in range(MAX_DESCENT):
        if node_leaf[node] >= 0:
            break
        hu = s >= 0.5
        hv = t >= 0.5
        q = (2 if hu else 3) if hv else (1 if hu else 0)
        s = 2.0 * s - (1.0 if hu else 0.0)
        t = 2.0 * t - (1.0 if hv else 0.0)
        scale *= 2.0
        nxt = node_child[node, q]
        if nxt < 0:
            break
        node = nxt
    return node_leaf[node], min(max(s, 0.0), 1.0), min(max(t, 0.0), 1.0), scale


@njit(inline="always")
def spline_point(root, u, v, node_child, node_leaf, ctrl):
    """Point and (u,v) tangents of a spline patch: nine floats (x, xu, xv)."""
    leaf, s, t, scale = descend(root, u, v, node_child, node_leaf)
    return _leaf_point(leaf, s, t, scale, ctrl)


@njit(inline="always")
def _leaf_point(leaf, s, t, scale, ctrl):
    """Point and tangents at local (s, t) of leaf ``leaf`` of ``ctrl`` (L, 16, 3), the
    tangents times ``scale``."""
    bu, du = _basis(s)
    bv, dv = _basis(t)
    x0 = x1 = x2 = 0.0
    a0 = a1 = a2 = 0.0
    b0 = b1 = b2 = 0.0
    for j in range(4):
        for i in range(4):
            k = 4 * j + i
            w = bu[i] * bv[j]
            wu = du[i] * bv[j]
            wv = bu[i] * dv[j]
            c0, c1, c2 = ctrl[leaf, k, 0], ctrl[leaf, k, 1], ctrl[leaf, k, 2]
            x0 += w * c0
            x1 += w * c1
            x2 += w * c2
            a0 += wu * c0
            a1 += wu * c1
            a2 += wu * c2
            b0 += wv * c0
            b1 += wv * c1
            b2 += wv * c2
    return x0, x1, x2, a0 * scale, a1 * scale, a2 * scale, b0 * scale, b1 * scale, b2 * scale


@njit(**_JIT)
def spline_map(root, uv, node_child, node_leaf, ctrl, x, xu, xv):
    """:func:`spline_point` at many points: ``root`` (m,), ``uv`` (m, 2) -> ``x``, ``xu``,
    ``xv`` (m, 3)."""
    for i in range(root.shape[0]):
        p = spline_point(root[i], uv[i, 0], uv[i, 1], node_child, node_leaf, ctrl)
        x[i, 0], x[i, 1], x[i, 2] = p[0], p[1], p[2]
        xu[i, 0], xu[i, 1], xu[i, 2] = p[3], p[4], p[5]
        xv[i, 0], xv[i, 1], xv[i, 2] = p[6], p[7], p[8]


@njit(**_JIT)
def _spline_map_rows(root, uv, node_child, node_leaf, rows, data, x, xu, xv):
    """:func:`spline_map` with the leaves' control points at ``data[rows[leaf]]``."""
    for i in range(root.shape[0]):
        leaf, s, t, scale = descend(root[i], uv[i, 0], uv[i, 1], node_child, node_leaf)
        p = _leaf_point(rows[leaf], s, t, scale, data)
        x[i, 0], x[i, 1], x[i, 2] = p[0], p[1], p[2]
        xu[i, 0], xu[i, 1], xu[i, 2] = p[3], p[4], p[5]
        xv[i, 0], xv[i, 1], xv[i, 2] = p[6], p[7], p[8]


class SharedLeaves:
    """Leaf control points (L, 16, 3) stored once per distinct block: leaf ``k`` is
    ``data[rows[k]]``. The instances of a prototype repeat one block of local control
    points; this keeps one copy and an index (8 bytes a leaf instead of 384).

    Attributes
    ----------
    data : (U, 16, 3) float64
    rows : (L,) int64
    """

    def __init__(self, data: np.ndarray, rows: np.ndarray):
        self.data = np.ascontiguousarray(data, np.float64)
        self.rows = np.ascontiguousarray(rows, np.int64)

    @property
    def shape(self) -> tuple:
        return (self.rows.shape[0],) + self.data.shape[1:]

    def __len__(self) -> int:
        return int(self.rows.shape[0])

    def __getitem__(self, k):
        return self.data[self.rows[k]]

    def __array__(self, dtype=None, copy=None):
        a = self.data[self.rows]
        return a if dtype is None else a.astype(dtype)

    @property
    def nbytes(self) -> int:
        return int(self.data.nbytes + self.rows.nbytes)


@njit(**_JIT)
def spline_weights(root, uv, node_child, node_leaf, leaf, w):
    """Leaf and the 16 B-spline weights of many points (for resampling vertex data):
    ``root`` (m,), ``uv`` (m, 2) -> ``leaf`` (m,), ``w`` (m, 16)."""
    for i in range(root.shape[0]):
        lf, s, t, _ = descend(root[i], uv[i, 0], uv[i, 1], node_child, node_leaf)
        bu, _ = _basis(s)
        bv, _ = _basis(t)
        leaf[i] = lf
        for j in range(4):
            for k in range(4):
                w[i, 4 * j + k] = bu[k] * bv[j]


def evaluate_splines(root: np.ndarray, uv: np.ndarray, node_child: np.ndarray,
                     node_leaf: np.ndarray, ctrl: np.ndarray):
    """Points and tangents of spline patches: ``root`` (m,), ``uv`` (m, 2) -> three (m, 3);
    ``ctrl`` (L, 16, 3) or :class:`SharedLeaves`."""
    m = root.shape[0]
    x, xu, xv = np.empty((m, 3)), np.empty((m, 3)), np.empty((m, 3))
    if m and isinstance(ctrl, SharedLeaves):
        _spline_map_rows(np.ascontiguousarray(root, np.int64),
                         np.ascontiguousarray(uv, np.float64), node_child, node_leaf,
                         ctrl.rows, ctrl.data, x, xu, xv)
    elif m:
        spline_map(np.ascontiguousarray(root, np.int64), np.ascontiguousarray(uv, np.float64),
                   node_child, node_leaf, ctrl, x, xu, xv)
    return x, xu, xv


def stencil_weights(root: np.ndarray, uv: np.ndarray, node_child: np.ndarray,
                    node_leaf: np.ndarray):
    """Leaf (m,) and B-spline weights (m, 16) of spline patch points."""
    m = root.shape[0]
    leaf, w = np.empty(m, np.int64), np.empty((m, 16))
    if m:
        spline_weights(np.ascontiguousarray(root, np.int64),
                       np.ascontiguousarray(uv, np.float64), node_child, node_leaf, leaf, w)
    return leaf, w




def kernel_tables(scene) -> tuple:
    """A scene's curved-patch data as the compiled samplers take it:
    ``(surface, surface_ref, node_child, node_leaf, ctrl, shape, shape_xform)`` (empty
    tables and all-zero ``surface`` for a scene of flat patches)."""
    p = scene.n_patches
    cv = scene.curved
    if scene.surface is None or cv is None:
        return (np.zeros(p, np.int64), np.zeros(p, np.int64), np.zeros((1, 4), np.int64),
                np.zeros(1, np.int64), np.zeros((1, 16, 3)), np.zeros((1, 16)),
                np.zeros((1, 4, 4)))

    def table(a, shape):
        a = np.ascontiguousarray(a, dtype=np.int64 if a.dtype.kind in "iu" else np.float64)
        return a if a.shape[0] else np.zeros(shape, a.dtype)

    return (np.ascontiguousarray(scene.surface, np.int64),
            np.ascontiguousarray(scene.surface_ref, np.int64),
            table(cv.node_child, (1, 4)), table(cv.node_leaf, (1,)), table(cv.ctrl, (1, 16, 3)),
            table(cv.shape, (1, 16)), table(cv.shape_xform, (1, 4, 4)))
