"""Source primvars resampled onto a bake's refined mesh, as sparse weight matrices.

Every written point (or face corner) is a linear combination of source data: bilinear
(quads) or linear (triangles) weights over its source face's corners for ``varying`` and
``faceVarying`` data and for ``vertex`` data of flat meshes; the limit stencil of the
subdivision surface for ``vertex`` data of a subdivision mesh (the limit of the primvar,
as a renderer would interpolate it). A Loop mesh's triangles are parts of their control
faces: face data are linear over the control face, vertex data the limit stencils of the
triangle's corners blended linearly. Each of a primvar's ``elementSize`` values per point is
a channel of its own; integers take the dominant source instead of a blend; skinning
influences (``skel:jointIndices``/``skel:jointWeights``) are blended per joint, the strongest
kept and renormalised (:func:`skin`).
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from ..scene import QUAD, SPLINE, Scene
from ..surface import loop
from ..surface.evaluate import stencil_weights
from ..surface.tree import build
from ..usd.subdivision import fvar_mesh


def corner_matrix(scene: Scene, patch: np.ndarray, uv: np.ndarray, start: np.ndarray,
                  counts: np.ndarray, n_fv: int) -> sp.csr_matrix:
    """Weights of patch points over the source's face-vertices: (m, n_fv).

    ``start``/``counts`` (F,) are the source faces' first face-vertex and size. A patch at
    corner k of an n-sided subdivision face (``fvert`` = (fv_k, -1, -1, -1)) spans v_k,
    the midpoints of its two edges and the face centre, as its first subdivision step does.
    """
    m = patch.size
    u, v = uv[:, 0], uv[:, 1]
    quad = scene.kind[patch] == QUAD
    wq = np.stack([(1 - u) * (1 - v), u * (1 - v), u * v, (1 - u) * v], 1)
    wt = np.stack([1 - u - v, u, v, np.zeros_like(u)], 1)
    w = np.where(quad[:, None], wq, wt)
    for prim, ref in scene.refined.items():
        # triangles of a refined control face: their corners' barycentrics in it
        sel = np.flatnonzero(scene.prim[patch] == prim)
        if sel.size:
            b = ref.bary[patch_index(scene, prim, patch[sel])]
            w[sel, :3] = np.einsum("mc,mcj->mj", wt[sel, :3], b)
    fv = scene.fvert[patch]
    whole = fv[:, 1] >= 0
    rows, cols, vals = [], [], []
    r = np.flatnonzero(whole)
    for k in range(4):
        ok = fv[r, k] >= 0
        rows.append(r[ok])
        cols.append(fv[r[ok], k])
        vals.append(w[r[ok], k])
    part = np.flatnonzero(~whole)
    if part.size:
        f = scene.face[patch[part]]
        s, c = start[f], counts[f]
        k = fv[part, 0] - s
        here, nxt, prv = fv[part, 0], s + (k + 1) % c, s + (k - 1) % c
        wp = w[part]
        for col, wgt in ((here, wp[:, 0] + 0.5 * wp[:, 1] + 0.5 * wp[:, 3]),
                         (nxt, 0.5 * wp[:, 1]), (prv, 0.5 * wp[:, 3])):
            rows.append(part)
            cols.append(col)
            vals.append(wgt)
        # the face centre: weight w2 spread over the face's corners
        rep = np.repeat(np.arange(part.size), c)
        off = np.arange(int(c.sum())) - np.repeat(np.cumsum(c) - c, c)
        rows.append(part[rep])
        cols.append(np.repeat(s, c) + off)
        vals.append(np.repeat(wp[:, 2] / c, c))
    return sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                         shape=(m, n_fv))


def fv_to_points(indices: np.ndarray, n_points: int) -> sp.csr_matrix:
    """Face-vertex -> point incidence: (len(indices), n_points)."""
    return sp.csr_matrix((np.ones(indices.size), (np.arange(indices.size), indices)),
                         shape=(indices.size, n_points))


def point_matrix(scene: Scene, prim: int, patch: np.ndarray, uv: np.ndarray,
                 start: np.ndarray, counts: np.ndarray, indices: np.ndarray,
                 n_points: int) -> sp.csr_matrix:
    """Weights of patch points over the source's points for ``vertex`` data: (m, n_points).

    A subdivision mesh's points carry the limit stencil (what a renderer does with vertex
    primvars); a flat mesh's the bilinear or linear weights of :func:`corner_matrix`; a
    prim baked as refined triangles (Loop) the linear blend of its corners' limit stencils."""
    if prim in scene.refined:
        ref = scene.refined[prim]
        corners = ref.tris[patch_index(scene, prim, patch)]            # (m, 3)
        u, v = uv[:, 0], uv[:, 1]
        w = np.stack([1 - u - v, u, v], 1)
        q = sp.csr_matrix((w.ravel(), (np.repeat(np.arange(patch.size), 3), corners.ravel())),
                          shape=(patch.size, ref.stencil.shape[0]))
        out = (q @ ref.stencil).tocsr()
        out.eliminate_zeros()
        return out
    if scene.curved is not None and prim in scene.curved.stencils and \
            np.all(scene.surfaces[patch] == SPLINE):
        offset, tree, _ = scene.curved.stencils[prim]
        leaf, w = stencil_weights(scene.surface_ref[patch], uv, scene.curved.node_child,
                                  scene.curved.node_leaf)
        local = leaf - offset
        rows = np.repeat(np.arange(patch.size), 16)
        cols = (16 * local[:, None] + np.arange(16)[None]).ravel()
        q = sp.csr_matrix((w.ravel(), (rows, cols)), shape=(patch.size, tree.stencil.shape[0]))
        out = (q @ tree.stencil).tocsr()
        out.eliminate_zeros()
        return out
    return (corner_matrix(scene, patch, uv, start, counts, indices.size) @
            fv_to_points(indices, n_points)).tocsr()


def fvar_matrix(scene: Scene, prim: int, patch: np.ndarray, uv: np.ndarray,
                counts: np.ndarray, indices: np.ndarray, fvar: np.ndarray, mode: str):
    """Weights of patch points over a subdivision mesh's face-varying values (n_fvar
    columns, ``fvar`` (H,) numbering each face-vertex's value) as OpenSubdiv refines them in
    ``mode`` (``faceVaryingLinearInterpolation``): the limit of the face-varying mesh's own
    patch trees (of a Loop mesh: the limit of its own uniform Loop refinement, blended
    linearly over each triangle). None for ``all`` (linear: :func:`corner_matrix`) or a flat
    prim."""
    if mode != "all" and prim in scene.refined:
        ref = scene.refined[prim]
        n_fvar = int(fvar.max(initial=-1)) + 1
        fm, s_mat, _, _ = loop.uniform(fvar_mesh(counts, indices, fvar, n_fvar, ref.tags, mode),
                                       ref.levels)
        rows = loop.limit_rows(fm) @ s_mat
        corners = fm.verts[3 * ref.index[patch_index(scene, prim, patch)][:, None] +
                           np.arange(3)[None]]
        u, v = uv[:, 0], uv[:, 1]
        w = np.stack([1 - u - v, u, v], 1)
        q = sp.csr_matrix((w.ravel(), (np.repeat(np.arange(patch.size), 3), corners.ravel())),
                          shape=(patch.size, fm.n))
        return (q @ rows).tocsr()
    if mode == "all" or scene.curved is None or prim not in scene.curved.stencils:
        return None
    _, _, tags = scene.curved.stencils[prim]
    n_fvar = int(fvar.max(initial=-1)) + 1
    tree = build(fvar_mesh(counts, indices, fvar, n_fvar, tags, mode), tags.holes,
                 tri_smooth=tags.tri_smooth)
    leaf, w = stencil_weights(tree.root[patch_index(scene, prim, patch)], uv,
                              tree.node_child, tree.node_leaf)
    rows = np.repeat(np.arange(patch.size), 16)
    cols = (16 * leaf[:, None] + np.arange(16)[None]).ravel()
    q = sp.csr_matrix((w.ravel(), (rows, cols)), shape=(patch.size, tree.stencil.shape[0]))
    return (q @ tree.stencil).tocsr()


def patch_index(scene: Scene, prim: int, patch: np.ndarray) -> np.ndarray:
    """Index of scene patches (k,) among their prim's own patches (the patch trees' order)."""
    first = int(np.flatnonzero(scene.prim == prim)[0])
    return patch - first


def weld_fvar(indices: np.ndarray, values: np.ndarray) -> np.ndarray:
    """Number face-vertex values (H, ...) per point: equal values at one point share a
    number, so seams are where neighbouring faces disagree: (H,) int64."""
    rows = np.ascontiguousarray(values.reshape(len(values), -1))
    key = np.concatenate([indices[:, None].astype(np.float64).view(np.uint64),
                          rows.astype(np.float64).view(np.uint64)], axis=1)
    _, inverse = np.unique(key, axis=0, return_inverse=True)
    return inverse.ravel().astype(np.int64)


def blend(values: np.ndarray, weights: sp.csr_matrix) -> np.ndarray:
    """``values`` (n, ...) resampled by ``weights`` (m, n): floats blended, integers from the
    source of largest weight. Returns (m, ...) of the same dtype."""
    a = np.asarray(values)
    flat = a.reshape(a.shape[0], -1)
    if a.dtype.kind in "iu":
        dominant = np.asarray(weights.argmax(axis=1)).ravel()
        return a[dominant]
    out = np.asarray(weights @ flat.astype(np.float64))
    return out.reshape((weights.shape[0],) + a.shape[1:]).astype(a.dtype)


def skin(joint_indices: np.ndarray, joint_weights: np.ndarray,
         weights: sp.csr_matrix) -> tuple[np.ndarray, np.ndarray]:
    """Skinning influences (n, k) resampled by ``weights`` (m, n): each output point gets
    the blend of its sources' influences per joint, the ``k`` strongest kept and scaled to
    sum to 1 (a point that is a source point keeps that point's influences exactly)."""
    n, k = joint_indices.shape
    n_joints = int(joint_indices.max(initial=0)) + 1
    infl = sp.csr_matrix((joint_weights.ravel().astype(np.float64),
                          (np.repeat(np.arange(n), k), joint_indices.ravel())),
                         shape=(n, n_joints))
    t = (weights @ infl).tocoo()
    keep = t.data > 0
    row, col, val = t.row[keep], t.col[keep], t.data[keep]
    order = np.lexsort((col, -val, row))
    row, col, val = row[order], col[order], val[order]
    m = weights.shape[0]
    first = np.searchsorted(row, np.arange(m))
    rank = np.arange(row.size) - first[row]
    top = rank < k
    idx = np.zeros((m, k), joint_indices.dtype)
    wts = np.zeros((m, k))
    idx[row[top], rank[top]] = col[top]
    wts[row[top], rank[top]] = val[top]
    total = wts.sum(axis=1, keepdims=True)
    wts = np.where(total > 0, wts / np.where(total > 0, total, 1.0), 0.0)
    return idx, wts.astype(joint_weights.dtype)
