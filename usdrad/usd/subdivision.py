"""Subdivision meshes read as patches of their limit surface (Catmull-Clark, Loop).

``subdivisionScheme`` falls back to ``catmullClark`` when unauthored, so a Mesh is a
subdivision surface unless it says ``none``. Its creasing tags (``creaseIndices``/
``creaseLengths``/``creaseSharpnesses``, ``cornerIndices``/``cornerSharpnesses``), holes,
``interpolateBoundary`` and ``triangleSubdivisionRule`` become the tags of a
:class:`~usdrad.surface.halfedge.Mesh`, whose patch trees (:mod:`usdrad.surface.tree`) give
every control face (every corner of an n-sided face) an exact (u,v) patch. Loop meshes
(``subdivisionScheme = "loop"``, triangles only) are flat triangles of uniform Loop
refinement with their corners on the limit surface (:mod:`usdrad.surface.loop`).
"""

from __future__ import annotations

import hashlib
import weakref
from dataclasses import dataclass

import numpy as np
from pxr import UsdGeom
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from ..errors import UsdradError
from ..scene import QUAD, SPLINE, TRI, PrimInfo, Refined
from ..surface import loop
from ..surface.evaluate import evaluate_splines
from ..surface.halfedge import INFINITE, Mesh
from ..surface.tree import DEPTH, build
from .warnings import Warnings

#: Most patch-tree leaves of one mesh (each about 3 KiB with its stencil): past it the
#: isolation depth is lowered, and past that the control cage is baked (see ``_depth``).
LEAF_BUDGET = 400_000

#: End caps lie within this fraction of the mesh's own extent (the diagonal of its local
#: points' bounding box) of the limit surface: an irregular node stops isolating once its
#: bilinear cap is that close (:func:`usdrad.surface.tree.build`), at DEPTH at the latest.
#: A tenth of the finest tolerance the tracer resolves a prim to (``tracer.PRIM_FRACTION``
#: times ``CURVED_TOLERANCE``: 2.5e-4 of its diagonal).
TOLERANCE = 1e-5

CORNERS_UV = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], float)

#: Patch trees already built during one read, per builder, by topology and tags: the
#: instances of a PointInstancer prototype (and any repeated mesh) share one tree.
_TREES: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


@dataclass
class SubdivisionTags:
    """What a subdivision mesh's face-varying data are refined with besides their own
    topology: the creases (per face-vertex), corners (per point), holes (per face) and the
    triangle rule."""

    he_sharp: np.ndarray
    vert_sharp: np.ndarray
    holes: np.ndarray
    tri_smooth: bool


def scheme(mesh: UsdGeom.Mesh, time) -> str:
    """The mesh's subdivision scheme (USD's fallback is catmullClark)."""
    return str(mesh.GetSubdivisionSchemeAttr().Get(time) or UsdGeom.Tokens.catmullClark)


def _array(attr, time, dtype):
    v = attr.Get(time) if attr else None
    return np.array(v if v is not None else [], dtype)


def creasing(mesh: UsdGeom.Mesh, time, n_points: int, halfedge_key: np.ndarray, path: str,
             prim: str, warn: Warnings) -> tuple[np.ndarray, np.ndarray]:
    """Sharpness per half-edge (H,) and per point (n,) from the creasing attributes.

    ``halfedge_key`` (H,) is ``min(a, b) * n + max(a, b)`` of each half-edge's points.
    Raises UsdradError for arrays that contradict each other or reach past the points.
    """
    ci = _array(mesh.GetCreaseIndicesAttr(), time, np.int64)
    cl = _array(mesh.GetCreaseLengthsAttr(), time, np.int64)
    cs = _array(mesh.GetCreaseSharpnessesAttr(), time, np.float64)
    he = np.zeros(halfedge_key.size)
    if ci.size or cl.size or cs.size:
        if np.any(cl < 2) or cl.sum() != ci.size:
            raise UsdradError(f"creaseLengths {cl.tolist()[:8]} do not add up to the "
                              f"{ci.size} creaseIndices (each crease needs 2 or more points)",
                              file=path, prim=prim)
        if ci.size and (ci.min() < 0 or ci.max() >= n_points):
            bad = int(ci[(ci < 0) | (ci >= n_points)][0])
            raise UsdradError(f"creaseIndices hold point {bad} but the mesh has {n_points} "
                              "points", file=path, prim=prim)
        per_edge = int((cl - 1).sum())
        if cs.size not in (cl.size, per_edge):
            raise UsdradError(f"creaseSharpnesses has {cs.size} values; expected one per "
                              f"crease ({cl.size}) or one per crease edge ({per_edge})",
                              file=path, prim=prim)
        if not np.all(np.isfinite(cs)) or np.any(cs < 0):
            raise UsdradError("creaseSharpnesses must be finite and non-negative",
                              file=path, prim=prim)
        start = np.concatenate([[0], np.cumsum(cl)[:-1]])
        a = np.concatenate([ci[s:s + n - 1] for s, n in zip(start, cl)])
        b = np.concatenate([ci[s + 1:s + n] for s, n in zip(start, cl)])
        sharp = cs if cs.size == per_edge else np.repeat(cs, cl - 1)
        key = np.minimum(a, b) * n_points + np.maximum(a, b)
        order = np.argsort(halfedge_key, kind="stable")
        sk = halfedge_key[order]
        pos = np.searchsorted(sk, key)
        found = (pos < sk.size) & (sk[np.minimum(pos, sk.size - 1)] == key)
        if not np.all(found):
            i = int(np.flatnonzero(~found)[0])
            warn.once("crease-edge", prim, f"{int((~found).sum())} crease edges are not edges "
                      f"of the mesh (first: points {int(a[i])}, {int(b[i])}); ignored")
        hit = np.zeros(halfedge_key.size)
        for k, s in zip(key[found], sharp[found]):
            lo = np.searchsorted(sk, k)
            hi = np.searchsorted(sk, k, side="right")
            hit[order[lo:hi]] = np.maximum(hit[order[lo:hi]], s)
        he = hit
    vi = _array(mesh.GetCornerIndicesAttr(), time, np.int64)
    vsh = _array(mesh.GetCornerSharpnessesAttr(), time, np.float64)
    vert = np.zeros(n_points)
    if vi.size or vsh.size:
        if vi.size != vsh.size:
            raise UsdradError(f"cornerIndices has {vi.size} values but cornerSharpnesses "
                              f"{vsh.size}", file=path, prim=prim)
        if vi.min() < 0 or vi.max() >= n_points:
            bad = int(vi[(vi < 0) | (vi >= n_points)][0])
            raise UsdradError(f"cornerIndices hold point {bad} but the mesh has {n_points} "
                              "points", file=path, prim=prim)
        if not np.all(np.isfinite(vsh)) or np.any(vsh < 0):
            raise UsdradError("cornerSharpnesses must be finite and non-negative",
                              file=path, prim=prim)
        np.maximum.at(vert, vi, vsh)
    return he, vert


def control_mesh(mesh: UsdGeom.Mesh, *, path: str, ppath: str, time, warn: Warnings, n: int,
                 counts: np.ndarray, indices: np.ndarray, active: np.ndarray,
                 repeats: bool = True):
    """The control mesh of a subdivision Mesh with its creasing tags and holes: (Mesh, holes
    (F,) bool), ``interpolateBoundary`` applied (``edgeAndCorner``: boundary points of one
    face are infinitely sharp; ``none``: faces at the boundary become holes, as in
    OpenSubdiv). Non-manifold edges (more than two faces, or two of opposite winding) are
    infinitely sharp and non-manifold points sharpened as OpenSubdiv does
    (:meth:`~usdrad.surface.halfedge.Mesh.base_vertex_sharpness`), and so are the edges of
    faces that use a point twice (their repeated or degenerate edges are edges of their
    own, as in OpenSubdiv). None (after a warning) when usdrad cannot refine the surface:
    faces of fewer than three points, or (``repeats`` False: Loop) using a point twice."""
    if np.any(counts < 3):
        warn.once("subdiv-cage", ppath, f"{int(np.sum(counts < 3))} faces have fewer than "
                  "three points: the subdivision surface is undefined; baked as its control "
                  "cage (written with subdivisionScheme none, so its shape changes)")
        return None
    me = Mesh(counts, indices, n, np.zeros(indices.size), np.zeros(n))
    repeated = 0 if repeats else _repeated_points(me)
    if repeated:
        warn.once("subdiv-cage", ppath, f"{repeated} faces use a point twice: usdrad's Loop "
                  "refinement cannot refine such faces; baked as its control cage (written "
                  "with subdivisionScheme none, so its shape changes)")
        return None
    key = np.minimum(me.verts, me.dest) * n + np.maximum(me.verts, me.dest)
    he_sharp, vert_sharp = creasing(mesh, time, n, key, path, ppath, warn)
    boundary = str(mesh.GetInterpolateBoundaryAttr().Get(time) or
                   UsdGeom.Tokens.edgeAndCorner)
    holes = ~active
    if boundary == UsdGeom.Tokens.none:
        # OpenSubdiv: faces at the boundary become holes (they still shape their neighbours)
        on_boundary = np.zeros(n, bool)
        on_boundary[me.edges[me.edge_faces == 1].ravel()] = True
        holes = holes | np.bincount(me.face, weights=on_boundary[me.verts],
                                    minlength=me.n_faces).astype(bool)
    vert_sharp = me.base_vertex_sharpness(vert_sharp,
                                          corners=boundary == UsdGeom.Tokens.edgeAndCorner)
    return Mesh(counts, indices, n, he_sharp, vert_sharp), holes


def read_subdivision(b, mesh: UsdGeom.Mesh, *, path: str, ppath: str, time, warn: Warnings,
                     pts: np.ndarray, pw: np.ndarray, counts: np.ndarray, indices: np.ndarray,
                     active: np.ndarray, albedo: np.ndarray, emission: np.ndarray, sign: float,
                     info: PrimInfo, textures=None) -> bool:
    """Add the limit-surface patches of a Catmull-Clark mesh to ``b``.

    ``textures(face, fvert, sub)`` gives the patches' texture bindings (P, 3) and corner st
    (P, 4, 2) (:func:`usdrad.usd.mesh_prims.material_textures`); None: untextured.

    Returns False (after a warning) when the mesh cannot be subdivided (faces of fewer than
    three points, a surface past the leaf budget): the caller bakes its control cage
    instead. Non-manifold edges and points are refined as OpenSubdiv
    refines them (infinitely sharp: :func:`control_mesh`).
    """
    tagged = control_mesh(mesh, path=path, ppath=ppath, time=time, warn=warn, n=len(pts),
                          counts=counts, indices=indices, active=active)
    if tagged is None:
        return False
    me, holes = tagged
    tri_smooth = str(mesh.GetTriangleSubdivisionRuleAttr().Get(time) or "") == "smooth"
    depth = _depth(me, holes, warn, ppath)
    if depth == 0:
        return False
    tree = _tree(b, me, holes, depth, tri_smooth, pts)
    if tree.n_patches == 0:
        warn.once("no-faces", ppath, "mesh has no usable faces; skipped")
        return False

    ctrl = tree.control_points(pw)
    ctrl_local = _local_points(b, tree, pts)
    node0, leaf0 = b.n_nodes, b.n_leaves
    node_child = np.where(tree.node_child >= 0, tree.node_child + node0, -1)
    node_leaf = np.where(tree.node_leaf >= 0, tree.node_leaf + leaf0, -1)
    root = tree.root + node0
    p_count = tree.n_patches
    cuv = np.tile(CORNERS_UV, (p_count, 1))
    roots4 = np.repeat(tree.root, 4)
    corners = evaluate_splines(roots4, cuv, tree.node_child, tree.node_leaf, ctrl)[0]
    corners_local = evaluate_splines(roots4, cuv, tree.node_child, tree.node_leaf,
                                     ctrl_local)[0]

    face = tree.patch_face
    sub = tree.patch_corner
    offsets = me.start
    is_quad = sub < 0
    fv = np.where(is_quad[:, None], offsets[face][:, None] + np.arange(4)[None],
                  np.where(np.arange(4)[None] == 0, (offsets[face] + np.maximum(sub, 0))[:, None],
                           -1))
    point_ids = np.where(fv >= 0, indices[np.maximum(fv, 0)], -1)
    corner_key, edge_key = None, None
    if not np.all(is_quad):
        corner_key, edge_key = _polygon_keys(me, face, sub, point_ids, len(pts))
    groups = _groups(me, albedo, emission)
    prim_index = len(b.prims)
    add = dict(kind=np.full(p_count, QUAD, np.int8), corners=corners.reshape(-1, 4, 3),
               corners_local=corners_local.reshape(-1, 4, 3), sign=np.full(p_count, sign),
               albedo=albedo[face], emission=emission[face],
               prim=np.full(p_count, prim_index), face=face, points=point_ids, fvert=fv,
               group=groups[face] + b.group_base,
               surface=np.full(p_count, SPLINE, np.int8), surface_ref=root)
    if corner_key is not None:
        add.update(corner_key=corner_key, edge_key=edge_key)
    if textures is not None:
        add["texture"], add["st"] = textures(face, fv, sub)
        info.textured = bool(np.any(add["texture"][:, 0] >= 0))
    b.add(**add)
    b.curved["node_child"].append(node_child)
    b.curved["node_leaf"].append(node_leaf)
    b.curved["ctrl"].append(ctrl)
    b.curved["ctrl_local"].append(ctrl_local)
    # the bounding box of the control points holds every leaf (a B-spline lies in the hull
    # of its control points): two points say as much as all of them
    flat = ctrl.reshape(-1, 3)
    b.curved["hull"].append(np.array([[flat[:, k].min() for k in range(3)],
                                      [flat[:, k].max() for k in range(3)]]))
    b.stencils[prim_index] = (leaf0, tree, SubdivisionTags(me.he_sharp, me.vert_sharp, holes,
                                                          tri_smooth))
    b.group_base += int(groups.max()) + 1
    info.settings["subdivision"] = {
        "scheme": "catmullClark", "endCaps": tree.end_caps,
        "faceVaryingLinearInterpolation": str(
            mesh.GetFaceVaryingLinearInterpolationAttr().Get(time) or "cornersPlus1")}
    b.prims.append(info)
    return True


def read_loop(b, mesh: UsdGeom.Mesh, *, path: str, ppath: str, time, warn: Warnings,
              pts: np.ndarray, pw: np.ndarray, counts: np.ndarray, indices: np.ndarray,
              active: np.ndarray, albedo: np.ndarray, emission: np.ndarray, sign: float,
              info: PrimInfo, textures=None) -> bool:
    """Add a Loop mesh to ``b`` as flat triangles on its limit surface
    (:func:`usdrad.surface.loop.surface`: uniform Loop steps, every point moved to its limit,
    the level chosen within :data:`~usdrad.surface.loop.TOLERANCE` of the mesh's extent and
    :data:`~usdrad.surface.loop.TRIANGLE_BUDGET`).

    ``textures(face, fvert, sub)`` gives the texture bindings (P, 3) and corner st (P, 4, 2)
    of whole faces (:func:`usdrad.usd.mesh_prims.material_textures`); the triangles' st for
    texture lookups are linear in their control face (the written ``faceVarying`` primvars
    are refined by Loop's rules: :func:`usdrad.writer.resample.fvar_matrix`). Returns False
    (after one warning) when Loop cannot refine the mesh (faces that are not triangles, as
    OpenSubdiv refuses them, or an undefined surface): the caller bakes its control cage
    instead.
    """
    if np.any(counts != 3):
        warn.once("subdiv-cage", ppath, f"{int(np.sum(counts != 3))} faces are not triangles "
                  "but loop subdivision needs triangles; baked as its control cage (written "
                  "with subdivisionScheme none, so its shape changes)")
        return False
    tagged = control_mesh(mesh, path=path, ppath=ppath, time=time, warn=warn, n=len(pts),
                          counts=counts, indices=indices, active=active, repeats=False)
    if tagged is None:
        return False
    me, holes = tagged
    surf = loop.surface(me, pw, holes, budget=loop.TRIANGLE_BUDGET)
    if not surf.bound <= loop.TOLERANCE * _extent(pw):
        sample = "" if surf.sampled >= surf.tris.shape[0] else \
            f" (measured on {surf.sampled:,} of them)"
        warn.once("loop-budget", ppath, f"{me.n_faces:,} control faces: refined {surf.levels} "
                  f"Loop steps ({surf.tris.shape[0]:,} triangles; usdrad stops at "
                  f"{loop.MAX_LEVELS} steps or {loop.TRIANGLE_BUDGET:,} triangles); points "
                  "inside its triangles lie up to "
                  f"{surf.bound:.3g}{sample} from the limit surface (written corners are on "
                  "it)")
    x = np.asarray(surf.stencil @ pw)
    x_local = np.asarray(surf.stencil @ pts)
    tris = surf.tris
    keep = np.linalg.norm(np.cross(x[tris[:, 1]] - x[tris[:, 0]], x[tris[:, 2]] - x[tris[:, 0]]),
                          axis=1) > 1e-12 * max(_extent(pw), 1e-300) ** 2
    if not np.any(keep):
        warn.once("no-faces", ppath, "mesh has no usable faces; skipped")
        return False
    if not np.all(keep):
        warn.once("degenerate", ppath, f"{int(np.sum(~keep))} degenerate or zero-area faces "
                  "skipped")
    tris, face, bary = tris[keep], surf.face[keep], surf.bary[keep]
    t = tris.shape[0]
    corner = tris[:, [0, 1, 2, 2]]
    start = me.start[face]
    fvert = start[:, None] + np.array([0, 1, 2, 2])[None]
    groups = _groups(me, albedo, emission)
    prim_index = len(b.prims)
    add = dict(kind=np.full(t, TRI, np.int8), corners=x[corner], corners_local=x_local[corner],
               sign=np.full(t, sign), albedo=albedo[face], emission=emission[face],
               prim=np.full(t, prim_index), face=face,
               points=np.where(np.arange(4)[None] < 3, corner, -1),
               fvert=np.where(np.arange(4)[None] < 3, fvert, -1),
               group=groups[face] + b.group_base)
    if textures is not None:
        tex, st = textures(face, fvert, None)
        st3 = np.einsum("tcj,tjd->tcd", bary, st[:, :3])
        add["texture"], add["st"] = tex, st3[:, [0, 1, 2, 2]]
        info.textured = bool(np.any(tex[:, 0] >= 0))
    b.add(**add)
    b.refined[prim_index] = Refined(tris, bary, surf.stencil, surf.levels, surf.index[keep],
                                    SubdivisionTags(me.he_sharp, me.vert_sharp, holes, False))
    b.group_base += int(groups.max()) + 1
    info.settings["subdivision"] = {
        "scheme": "loop", "levels": surf.levels, "triangles": t,
        "limitDistance": float(surf.bound), "limitDistanceSampled": surf.sampled,
        "faceVaryingLinearInterpolation": str(
            mesh.GetFaceVaryingLinearInterpolationAttr().Get(time) or "cornersPlus1")}
    b.prims.append(info)
    return True


def _tree(b, me: Mesh, holes: np.ndarray, depth: int, tri_smooth: bool, pts: np.ndarray):
    """The patch trees of ``me``, built once per builder ``b`` for each topology, set of tags
    and local points ``pts`` (n, 3) (the isolation stops within :data:`TOLERANCE` of their
    extent; the instances of a prototype share one tree, whose stencil applies to any
    points)."""
    h = hashlib.blake2b(digest_size=16)
    for a in (me.counts, me.verts, me.he_sharp, me.vert_sharp, holes, pts):
        h.update(np.ascontiguousarray(a).tobytes())
        h.update(b"|")
    key = (h.hexdigest(), me.n, depth, tri_smooth)
    cache = _TREES.setdefault(b, {})
    if key not in cache:
        cache[key] = build(me, holes, depth=depth, tri_smooth=tri_smooth, points=pts,
                           tolerance=TOLERANCE * _extent(pts))
    return cache[key]


def _local_points(b, tree, pts: np.ndarray) -> np.ndarray:
    """``tree.control_points(pts)``, computed once per builder for one tree and one set of
    local points (the instances of a prototype share them): (L, 16, 3)."""
    key = (id(tree), hashlib.blake2b(np.ascontiguousarray(pts).tobytes(),
                                     digest_size=16).hexdigest())
    cache = _TREES.setdefault(b, {})
    if key not in cache:
        cache[key] = tree.control_points(pts)
    return cache[key]


def _extent(points: np.ndarray) -> float:
    """Diagonal of the points' bounding box."""
    return float(np.linalg.norm(np.ptp(points, axis=0))) if len(points) else 0.0


#: faceVaryingLinearInterpolation values (UsdGeom tokens, OpenSubdiv's FVAR_LINEAR_*).
FVAR_MODES = ("none", "cornersOnly", "cornersPlus1", "cornersPlus2", "boundaries", "all")


def fvar_mesh(counts: np.ndarray, indices: np.ndarray, fvar: np.ndarray, n_fvar: int,
              tags: SubdivisionTags, mode: str) -> Mesh:
    """The face-varying topology of data over a subdivision mesh, tagged for its linear
    interpolation ``mode`` as OpenSubdiv does.

    ``fvar`` (H,) numbers each face-vertex's value (an indexed primvar's indices, or values
    welded per point): the faces stay, values that differ across an edge make a seam, which
    refines as a boundary. Creases and corners are the mesh's. ``mode`` sharpens values:
    ``cornersOnly`` those used by one face on a seam, ``cornersPlus1`` also every value of a
    point split into more than two, ``cornersPlus2`` also both values of a point split in two
    where one is such a corner, ``boundaries`` every value on a seam or boundary; ``none``
    none (smooth along seams). ``all`` is linear and needs no mesh.
    """
    vs = np.zeros(n_fvar)
    np.maximum.at(vs, fvar, tags.vert_sharp[indices])
    me = Mesh(counts, fvar, n_fvar, tags.he_sharp, vs)
    seam = np.zeros(n_fvar, bool)
    seam[me.edges[me.edge_faces == 1].ravel()] = True
    span = np.bincount(fvar, minlength=n_fvar)               # faces using each value
    point = np.zeros(n_fvar, np.int64)
    point[fvar] = indices
    per_point = np.bincount(point[np.unique(fvar)], minlength=int(indices.max(initial=0)) + 1)
    corner = seam & (span == 1)
    sharpen = np.zeros(n_fvar, bool)
    if mode in ("cornersOnly", "cornersPlus1", "cornersPlus2"):
        sharpen |= corner
    if mode in ("cornersPlus1", "cornersPlus2"):
        sharpen |= seam & (per_point[point] > 2)
    if mode == "cornersPlus2":
        two = seam & (per_point[point] == 2)
        has_corner = np.zeros(per_point.size, bool)
        has_corner[point[corner & two]] = True
        sharpen |= two & has_corner[point]
    if mode == "boundaries":
        sharpen |= seam
    if np.any(sharpen):
        vs = np.where(sharpen, INFINITE, vs)
        me = Mesh(counts, fvar, n_fvar, tags.he_sharp, vs)
    return me


def estimated_leaves(me: Mesh, holes: np.ndarray, depth: int) -> int:
    """Patch-tree leaves a mesh will need, about: one per patch, plus three a level (and the
    last end cap) for every patch corner at an irregular point (valence other than 4, on a
    boundary, sharp or at a sharp edge) and every centre of an n-sided face."""
    live = ~holes
    n_e, n_f = me.vertex_valence()
    cnt, _, _, _ = me.vertex_sharp_edges()
    irregular = (n_e != 4) | (n_f != 4) | (cnt > 0) | (me.vert_sharp > 0)
    corners = int(np.count_nonzero(irregular[me.verts] & live[me.face]))
    poly = live & (me.counts != 4)
    patches = int(np.count_nonzero(live & (me.counts == 4)) + me.counts[poly].sum())
    return patches + (3 * depth + 1) * (corners + int(me.counts[poly].sum()))


def _depth(me: Mesh, holes: np.ndarray, warn: Warnings, ppath: str) -> int:
    """The isolation depth within :data:`LEAF_BUDGET` (0: bake the cage, after a warning)."""
    if estimated_leaves(me, holes, DEPTH) <= LEAF_BUDGET:
        return DEPTH
    for depth in range(DEPTH - 1, 0, -1):
        if estimated_leaves(me, holes, depth) <= LEAF_BUDGET:
            warn.once("subdiv-depth", ppath, f"{me.n_faces} control faces with many "
                      f"irregular points: isolated to depth {depth} instead of {DEPTH} (points "
                      f"inside its end caps, 2^-{depth} of a face at each, lie further from "
                      "the limit surface; written points of levels up to "
                      f"{depth} stay exact)")
            return depth
    warn.once("subdiv-cage", ppath, f"the limit surface of {me.n_faces} control faces needs "
              f"about {estimated_leaves(me, holes, 1):,} patches, past usdrad's budget of "
              f"{LEAF_BUDGET:,}; baked as its control cage (written with subdivisionScheme "
              "none, so its shape changes; author subdivisionScheme none on dense meshes)")
    return 0


def _repeated_points(me: Mesh) -> int:
    """Faces that use one point at two corners."""
    key = me.face * me.n + me.verts
    return int(np.unique(me.face[np.flatnonzero(np.diff(np.sort(key)) == 0)]).size)


def _groups(me: Mesh, albedo: np.ndarray, emission: np.ndarray) -> np.ndarray:
    """Smoothing groups of control faces: joined across edges that are not infinitely sharp
    between faces of one material: (F,)."""
    h = np.flatnonzero((me.twin >= 0) & (me.he_sharp < INFINITE))
    i, j = me.face[h], me.face[me.twin[h]]
    ok = np.all(albedo[i] == albedo[j], axis=1) & np.all(emission[i] == emission[j], axis=1)
    f = me.n_faces
    adj = coo_matrix((np.ones(int(ok.sum())), (i[ok], j[ok])), shape=(f, f))
    return connected_components(adj, directed=False)[1].astype(np.int64)


def _polygon_keys(me: Mesh, face: np.ndarray, sub: np.ndarray, point_ids: np.ndarray,
                  n_points: int):
    """Canonical vertex keys (``Scene.corner_key``/``edge_key``) of the patches: whole faces
    as usual; the patch at corner k of an n-sided face has corners v_k, the midpoint of edge
    (v_k, v_k+1), the face centre and the midpoint of edge (v_k-1, v_k). Face centres and
    the face's inner edges get ids past the points (point ids, then faces, then edges)."""
    p = face.size
    nxt = np.roll(point_ids, -1, axis=1)
    ck = np.zeros((p, 4, 4), np.int64)
    ck[:, :, 1] = point_ids
    ek = np.stack([point_ids, nxt, np.zeros_like(point_ids), np.full_like(point_ids, 2)], -1)
    poly = np.flatnonzero(sub >= 0)
    f, k = face[poly], sub[poly]
    cnt = me.counts[f]
    h = me.start[f] + k
    hp = me.start[f] + (k - 1) % cnt
    v, vn, vp = me.verts[h], me.dest[h], me.verts[hp]
    centre = n_points + f
    e_out = n_points + me.n_faces + me.edge[h]
    e_in = n_points + me.n_faces + me.edge[hp]
    ck[poly, 0] = np.stack([np.zeros_like(v), v, np.zeros_like(v), np.zeros_like(v)], 1)
    ck[poly, 1] = np.stack([np.ones_like(v), np.minimum(v, vn), np.maximum(v, vn),
                            np.ones_like(v)], 1)
    ck[poly, 2] = np.stack([np.zeros_like(v), centre, np.zeros_like(v), np.zeros_like(v)], 1)
    ck[poly, 3] = np.stack([np.ones_like(v), np.minimum(vp, v), np.maximum(vp, v),
                            np.ones_like(v)], 1)
    z, two, one = np.zeros_like(v), np.full_like(v, 2), np.ones_like(v)
    ek[poly, 0] = np.stack([v, vn, z, one], 1)
    ek[poly, 1] = np.stack([e_out, centre, z, two], 1)
    ek[poly, 2] = np.stack([centre, e_in, z, two], 1)
    ek[poly, 3] = np.stack([vp, v, one, two], 1)
    return ck, ek
