"""Patch trees: a subdivision surface as a quadtree of bicubic B-spline patches per control
face (OpenSubdiv's feature-adaptive scheme, in numpy).

Every quad control face is a patch with (u,v) in the unit square (local corner 0 at its
first vertex, u towards its second); an n-sided face (n != 4) is n patches, one per corner,
the quads of its first subdivision step. A patch's tree follows the subdivision hierarchy:
a node whose neighbourhood is regular (:func:`~usdrad.surface.catmark.regular_faces`) is a
leaf holding the 16 control points of its exact bicubic B-spline; any other node is
subdivided one step and its four children (in quadtree order: lower-left, lower-right,
upper-right, upper-left) examined in turn. Irregularity is isolated at the corners that
cause it (extraordinary vertices, crease ends, semi-sharp features until they decay), so
each level adds a handful of nodes around each. At the isolation depth ``depth`` the last
irregular nodes become *end caps*: the bilinear patch through their four exact limit
points. A level-``depth`` node spans ``2**-depth`` of its control face, so an end cap lies
within about ``kappa h^2 / 8`` (``h`` its size, ``kappa`` the curvature) of the limit
surface; :func:`usdrad.surface.tree` tests measure the bound against deeper isolation.

Only the faces around the irregular nodes are refined at each level (their two-ring,
which every refined point needs), so the cost is linear in the number of irregular
features times the depth. All the work is linear in the control points: the result is a
sparse *stencil* matrix from control points to leaf control points, applied to positions
and to any vertex primvar alike.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from .catmark import bilinear_rows, limit_rows, refine, regular_faces, regular_rows
from .halfedge import INFINITE, Mesh

#: Isolation depth: irregular nodes finer than this are end caps (see the module notes).
DEPTH = 10

#: With a ``tolerance`` (:func:`build`), an irregular node of at least this level becomes an
#: end cap as soon as its bilinear cap is within the tolerance of the limit surface.
MIN_CAP_LEVEL = 1

#: The cap's deviation is measured at the limit points of its children's corners (nine
#: points: corners, edge midpoints, centre); the estimate is taken this many times over.
CAP_SAFETY = 2.0

_UNIT = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])


@dataclass
class PatchTrees:
    """The patch trees of one subdivision mesh.

    Attributes
    ----------
    patch_face : (P,) int64
        Control face of each patch.
    patch_corner : (P,) int64
        Corner of an n-sided face (n != 4) the patch starts at; -1 for a quad's own patch.
    root : (P,) int64
        Root node of each patch.
    node_child : (N, 4) int64
        Children of each node in quadtree order; -1 for leaves.
    node_leaf : (N,) int64
        Leaf index of each leaf node, -1 for inner nodes.
    stencil : (16 L, n) csr_matrix
        Control points of every leaf (point (i, j) of leaf k at row ``16 k + 4 j + i``) from
        the mesh's control points.
    end_caps : int
        Leaves that are end caps (bilinear, within the stated bound of the limit).
    """

    patch_face: np.ndarray
    patch_corner: np.ndarray
    root: np.ndarray
    node_child: np.ndarray
    node_leaf: np.ndarray
    stencil: sp.csr_matrix
    end_caps: int

    @property
    def n_patches(self) -> int:
        return int(self.root.size)

    @property
    def n_leaves(self) -> int:
        return self.stencil.shape[0] // 16

    def control_points(self, values: np.ndarray) -> np.ndarray:
        """Leaf control points of vertex data ``values`` (n, C): (L, 16, C)."""
        v = np.asarray(values, np.float64).reshape(values.shape[0], -1)
        return np.asarray(self.stencil @ v).reshape(self.n_leaves, 16, v.shape[1])


def _ring(mesh: Mesh, faces: np.ndarray) -> np.ndarray:
    """Faces sharing a vertex with ``faces``: (k,) sorted."""
    mark = np.zeros(mesh.n, bool)
    cnt = mesh.counts[faces]
    h = np.repeat(mesh.start[faces], cnt) + (np.arange(int(cnt.sum())) -
                                              np.repeat(np.cumsum(cnt) - cnt, cnt))
    mark[mesh.verts[h]] = True
    return np.flatnonzero(np.bincount(mesh.face, weights=mark[mesh.verts],
                                      minlength=mesh.n_faces) > 0)


def _crop(mesh: Mesh, faces: np.ndarray):
    """The sub-mesh of ``faces`` (sorted): (Mesh, kept vertex ids (m,), new index of each old
    face (-1 if dropped))."""
    cnt = mesh.counts[faces]
    h = np.repeat(mesh.start[faces], cnt) + (np.arange(int(cnt.sum())) -
                                              np.repeat(np.cumsum(cnt) - cnt, cnt))
    used = np.unique(mesh.verts[h])
    remap = np.full(mesh.n, -1, np.int64)
    remap[used] = np.arange(used.size)
    sub = Mesh(cnt, remap[mesh.verts[h]], used.size, mesh.he_sharp[h], mesh.vert_sharp[used],
               mesh.he_instance[h])
    face_map = np.full(mesh.n_faces, -1, np.int64)
    face_map[faces] = np.arange(faces.size)
    return sub, used, face_map


def build(mesh: Mesh, holes: np.ndarray | None = None, depth: int = DEPTH,
          tri_smooth: bool = False, points: np.ndarray | None = None,
          tolerance: float = 0.0) -> PatchTrees:
    """Patch trees of a Catmull-Clark mesh (non-manifold edges and points tagged as
    :meth:`Mesh.base_vertex_sharpness` says).

    Parameters
    ----------
    mesh : Mesh
        Control mesh with its creasing tags (boundary edges are infinitely sharp).
    holes : (F,) bool, optional
        Faces that are not part of the surface (they still shape their neighbours).
    depth : int
        Isolation depth (>= 1).
    tri_smooth : bool
        ``triangleSubdivisionRule = smooth``.
    points : (n, 3) float64, optional
        Control points the isolation is measured on (with ``tolerance``).
    tolerance : float
        With ``points``: an irregular node of level >= :data:`MIN_CAP_LEVEL` becomes an end
        cap once its bilinear cap lies within ``tolerance`` of the limit surface (estimated
        as :data:`CAP_SAFETY` times the largest distance of the limit points of its
        children's corners from the cap); ``depth`` stays the deepest level. 0: every
        irregular node is isolated to ``depth``.
    """
    nf = mesh.n_faces
    holes = np.zeros(nf, bool) if holes is None else np.asarray(holes, bool)
    live = ~holes
    quad = (mesh.counts == 4) & live
    poly = (mesh.counts != 4) & live
    per_face = np.where(quad, 1, np.where(poly, mesh.counts, 0))
    patch_base = np.concatenate([[0], np.cumsum(per_face)[:-1]])
    n_patch = int(per_face.sum())
    patch_face = np.repeat(np.arange(nf), per_face)
    patch_corner = np.where(quad[patch_face], -1,
                            np.arange(n_patch) - patch_base[patch_face])
    root = np.full(n_patch, -1, np.int64)

    children: list[np.ndarray] = []     # per node, filled as the tree grows
    leaf_of: list[int] = []
    n_nodes = 0

    def new_nodes(k):
        nonlocal n_nodes
        ids = np.arange(n_nodes, n_nodes + k)
        n_nodes += k
        children.append(np.full((k, 4), -1, np.int64))
        leaf_of.extend([-1] * k)
        return ids

    qf = np.flatnonzero(quad)
    act_face = qf
    act_node = new_nodes(qf.size)
    act_rot = np.zeros(qf.size, np.int64)
    root[patch_base[qf]] = act_node
    forced = np.flatnonzero(poly)               # n-gons: split at once, children are roots
    stencil_parts = []
    n_leaves = 0
    end_caps = 0
    s_mat = sp.identity(mesh.n, format="csr")
    level_mesh = mesh
    for level in range(depth + 1):
        reg = regular_faces(level_mesh, act_face, act_rot) if act_face.size else \
            np.zeros(0, bool)
        if level == 0 and np.any(reg):
            # a level-0 regular face also needs an all-quad one-ring for its corner rules
            reg &= _quad_ring(level_mesh, act_face)
        if np.any(reg):
            rows = regular_rows(level_mesh, act_face[reg], act_rot[reg]) @ s_mat
            stencil_parts.append(rows)
            k = int(reg.sum())
            for node, leaf in zip(act_node[reg], range(n_leaves, n_leaves + k)):
                leaf_of[node] = leaf
            n_leaves += k
        rest = ~reg
        if level == depth:
            if np.any(rest):
                f = act_face[rest]
                h = level_mesh.start[f][:, None] + (act_rot[rest][:, None] + np.arange(4)) % 4
                corners = limit_rows(level_mesh, level_mesh.verts[h].ravel())
                stencil_parts.append(bilinear_rows(corners) @ s_mat)
                k = int(rest.sum())
                for node, leaf in zip(act_node[rest], range(n_leaves, n_leaves + k)):
                    leaf_of[node] = leaf
                n_leaves += k
                end_caps += k
            break
        split = act_face[rest]
        split_node, split_rot = act_node[rest], act_rot[rest]
        if level == 0:
            split = np.concatenate([split, forced])
            split_node = np.concatenate([split_node, np.full(forced.size, -1)])
            split_rot = np.concatenate([split_rot, np.zeros(forced.size, np.int64)])
        if split.size == 0:
            break
        order = np.argsort(split, kind="stable")
        split, split_node, split_rot = split[order], split_node[order], split_rot[order]
        region = _ring(level_mesh, _ring(level_mesh, split))
        sub, kept, face_map = _crop(level_mesh, region)
        s_sub = s_mat[kept]
        split_sub = face_map[split]
        ring1 = _ring(sub, split_sub)
        step = refine(sub, ring1, tri_smooth=tri_smooth and level == 0)
        # children of the split faces become the next level's active nodes
        pos = np.full(sub.n_faces, -1, np.int64)
        pos[split_sub] = np.arange(split.size)
        c = np.flatnonzero(pos[step.parent] >= 0)
        which = pos[step.parent[c]]
        slot = step.slot[c]
        p_node, p_rot = split_node[which], split_rot[which]
        is_root = p_node < 0
        q = np.where(is_root, 0, (slot - p_rot) % 4)
        s_next = (step.matrix @ s_sub).tocsr()
        if points is not None and tolerance > 0 and level >= MIN_CAP_LEVEL:
            capped, rows = _early_caps(step.child, s_next, points, tolerance, c, which,
                                       is_root, q, split.size)
            if capped.size:
                stencil_parts.append(rows)
                k = capped.size
                for node, leaf in zip(split_node[capped], range(n_leaves, n_leaves + k)):
                    leaf_of[node] = leaf
                n_leaves += k
                end_caps += k
                keep = ~np.isin(which, capped)
                c, which, slot = c[keep], which[keep], slot[keep]
                p_node, p_rot, is_root, q = p_node[keep], p_rot[keep], is_root[keep], q[keep]
                if c.size == 0:
                    break
        nodes = new_nodes(c.size)
        node_children = np.concatenate(children)   # flat view for assignment
        inner = ~is_root
        node_children[p_node[inner], q[inner]] = nodes[inner]
        children[:] = [node_children]
        orig_face = split[which]
        root_patch = patch_base[orig_face[is_root]] + slot[is_root]
        root[root_patch] = nodes[is_root]
        act_face = c
        act_node = nodes
        act_rot = np.where(is_root, 0, (4 - q) % 4)
        level_mesh = step.child
        s_mat = s_next
    node_child = np.concatenate(children) if children else np.zeros((0, 4), np.int64)
    stencil = sp.vstack(stencil_parts).tocsr() if stencil_parts else \
        sp.csr_matrix((0, mesh.n))
    stencil.eliminate_zeros()
    return PatchTrees(patch_face, patch_corner, root, node_child,
                      np.asarray(leaf_of, np.int64), stencil, end_caps)


def _early_caps(child: Mesh, s_next: sp.csr_matrix, points: np.ndarray, tolerance: float,
                c: np.ndarray, which: np.ndarray, is_root: np.ndarray, q: np.ndarray,
                n_split: int):
    """Split nodes whose bilinear cap is within ``tolerance`` of the limit surface, judged
    from their children ``c`` (k,) (faces of ``child``; ``which`` (k,) their parent among
    the ``n_split`` split nodes, ``q`` (k,) their quadrant, ``is_root`` (k,) children that
    start a patch and have no parent node): (parents (m,) sorted, their end caps' stencil
    rows (16 m, n))."""
    inner = np.flatnonzero(~is_root)
    if inner.size == 0:
        return np.zeros(0, np.int64), None
    cc, wh, qq = c[inner], which[inner], q[inner]
    rot = (4 - qq) % 4
    verts = child.verts[child.start[cc][:, None] + (rot[:, None] + np.arange(4)) % 4]
    x = np.asarray(s_next @ points)
    lim = np.asarray(limit_rows(child, verts.ravel()) @ x).reshape(-1, 4, 3)
    # parent corner i is corner i of its child in quadrant i
    corner = np.zeros((n_split, 4, 3))
    corner_v = np.full((n_split, 4), -1, np.int64)
    for i in range(4):
        sel = qq == i
        corner[wh[sel], i] = lim[sel, i]
        corner_v[wh[sel], i] = verts[sel, i]
    uv = 0.5 * (_UNIT[qq][:, None, :] + _UNIT[None])          # (k, 4, 2) in the parent
    u, v = uv[..., 0:1], uv[..., 1:2]
    pc = corner[wh]
    a, b, e, d = (pc[:, None, i] for i in range(4))
    cap = (1 - u) * (1 - v) * a + u * (1 - v) * b + u * v * e + (1 - u) * v * d
    nrm = np.cross((1 - v) * (b - a) + v * (e - d), (1 - u) * (d - a) + u * (e - b))
    nn = np.linalg.norm(nrm, axis=2, keepdims=True)
    # distance off the cap along its normal: the limit surface's own parametrisation slides
    # along it by O(h) near an extraordinary point, which moves no point off the surface
    off = np.abs(np.sum((lim - cap) * nrm, axis=2, keepdims=True)) / np.maximum(nn, 1e-300)
    off = np.where(nn > 0, off, np.linalg.norm(lim - cap, axis=2, keepdims=True))
    dev = np.zeros(n_split)
    np.maximum.at(dev, wh, off[..., 0].max(axis=1))
    whole = np.bincount(wh, minlength=n_split) == 4
    # a semi-sharp feature still decaying narrows to a fillet between the sample points:
    # nodes around one keep isolating until it has decayed (then the rules are smooth)
    semi = (child.he_sharp > 0) & (child.he_sharp < INFINITE)
    near = (child.vert_sharp > 0) & (child.vert_sharp < INFINITE)
    near[child.verts[semi]] = True
    near[child.dest[semi]] = True
    touched = np.zeros(n_split, bool)
    touched[wh[np.any(near[verts], axis=1)]] = True
    whole &= ~touched
    ok = np.flatnonzero(whole & (CAP_SAFETY * dev <= tolerance))
    if ok.size == 0:
        return ok, None
    rows = bilinear_rows(limit_rows(child, corner_v[ok].ravel())) @ s_next
    return ok, rows


def _quad_ring(mesh: Mesh, faces: np.ndarray) -> np.ndarray:
    """Whether every face around each vertex of ``faces`` (k,) (quads) is a quad: (k,)."""
    bad = np.zeros(mesh.n, bool)
    bad[mesh.verts[mesh.counts[mesh.face] != 4]] = True
    h = mesh.start[faces][:, None] + np.arange(4)
    return ~np.any(bad[mesh.verts[h]], axis=1)
