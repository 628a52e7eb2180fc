"""Meshes as patches: triangles and convex quads directly, other polygons triangulated
(:mod:`usdrad.usd.polygons`); smoothing groups, topology checks and per-face materials."""

from __future__ import annotations

import ctypes
from collections import defaultdict

import numpy as np
from pxr import UsdGeom, UsdShade
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from ..errors import UsdradError
from ..scene import QUAD, TRI, Curved, PrimInfo, Scene
from ..surface.evaluate import SharedLeaves
from .materials import FALLBACK_ALBEDO, check_colors, display_color
from .polygons import triangulate
from .primvars import check_primvars
from .shading import Shading, face_vertex_st
from .skinning import skinned_points
from .subdivision import read_loop, read_subdivision, scheme
from .values import array_of
from .warnings import Warnings
from .xform import finite_transform_message, matrix, xform_points, xform_varying

CREASE_DEGREES = 30.0


class Builder:
    """Accumulates patches of all prims (and the control data of curved ones)."""

    def __init__(self):
        self.cols = defaultdict(list)
        self.prims: list[PrimInfo] = []
        self.skipped = 0
        self.group_base = 0
        self.shading: Shading | None = None
        self.curved = defaultdict(list)   # node_child, node_leaf, ctrl, ctrl_local, shape, ...
        self.stencils: dict = {}
        self.refined: dict = {}           # prim index -> Refined (Loop meshes)
        self.n_patches = 0
        self.keyed = []                   # (first patch, corner_key, edge_key) given by prims

    def add(self, **arrays):
        n = len(arrays["kind"])
        arrays.setdefault("surface", np.zeros(n, np.int8))
        arrays.setdefault("surface_ref", np.zeros(n, np.int64))
        arrays.setdefault("texture", np.full((n, 3), -1, np.int64))
        arrays.setdefault("st", np.zeros((n, 4, 2)))
        if "corner_key" in arrays:
            self.keyed.append((self.n_patches, arrays.pop("corner_key"),
                               arrays.pop("edge_key")))
        for k, v in arrays.items():
            self.cols[k].append(v)
        self.n_patches += n

    @property
    def n_nodes(self) -> int:
        return sum(len(a) for a in self.curved["node_leaf"])

    @property
    def n_leaves(self) -> int:
        return sum(len(a) for a in self.curved["ctrl"])

    @property
    def n_shapes(self) -> int:
        return sum(len(a) for a in self.curved["shape"])

    def _curved(self) -> Curved | None:
        """The curved patches' tables, each list joined and then dropped (never all lists
        and all joined arrays at once); local control points repeated by the instances of
        a prototype are kept once (:class:`~usdrad.surface.evaluate.SharedLeaves`)."""
        c = self.curved
        if not c["node_leaf"] and not c["shape"]:
            return None

        def cat(k, shape, dtype=np.float64):
            return _join(c.pop(k, None) or [], shape, dtype)

        local = c.pop("ctrl_local", None) or []
        return Curved(node_child=cat("node_child", (0, 4), np.int64),
                      node_leaf=cat("node_leaf", (0,), np.int64),
                      ctrl=cat("ctrl", (0, 16, 3)), ctrl_local=shared_leaves(local),
                      shape=cat("shape", (0, 16)), shape_xform=cat("shape_xform", (0, 4, 4)),
                      hull=cat("hull", (0, 3)), stencils=self.stencils)

    def scene(self, **kw) -> Scene:
        """The Scene of everything added. Each column's list is dropped as it is joined (the
        builder is spent afterwards)."""
        def cat(k, shape, dtype):
            return _join(self.cols.pop(k, None) or [], shape, dtype)

        release_free_memory()
        curved = self._curved()
        col = {k: cat(k, shape, dtype) for k, shape, dtype in _COLUMNS}
        extra = {}
        if curved is not None:
            extra = dict(surface=cat("surface", (0,), np.int8),
                         surface_ref=cat("surface_ref", (0,), np.int64), curved=curved)
        if self.keyed:
            top = max([int(col["points"].max(initial=0))]
                      + [int(max(c.max(initial=0), e.max(initial=0))) for _, c, e in self.keyed])
            # memory: ids fit int32 on any mesh that fits in memory (half of 2 x 32 B a patch)
            kd = np.int32 if top < np.iinfo(np.int32).max else np.int64
            ck, ek = default_keys(col["kind"], col["points"], kd)
            while self.keyed:
                at, c, e = self.keyed.pop()
                ck[at:at + len(c)], ek[at:at + len(e)] = c, e
            extra.update(corner_key=ck, edge_key=ek)
        shading, self.shading = self.shading, None
        release_free_memory()
        table = shading.table() if shading is not None else None
        shading = None
        release_free_memory()
        return Scene(**col, prims=self.prims, skipped_faces=self.skipped, textures=table,
                     refined=self.refined, **extra, **kw)


def _join(parts: list, shape: tuple, dtype) -> np.ndarray:
    """The arrays ``parts`` (n_i, ...) joined along their first axis as ``dtype`` (shape
    ``shape`` when there are none). The list is emptied part by part as each is copied, so
    the join and its parts are never all held at once (the world-space leaves of the chess
    set are 495 MiB)."""
    if not parts:
        return np.zeros(shape, dtype)
    out = np.empty((sum(len(a) for a in parts),) + np.shape(parts[0])[1:], dtype)
    at, freed = 0, 0
    for i in range(len(parts)):
        a, parts[i] = np.asarray(parts[i]), None
        out[at:at + len(a)] = a
        at += len(a)
        freed += a.nbytes
        a = None
        if freed > _TRIM_EVERY:
            release_free_memory()
            freed = 0
    parts.clear()
    if freed > _TRIM_EVERY // 8:
        release_free_memory()
    return out


#: Bytes of parts let go between two :func:`release_free_memory` calls in :func:`_join`.
_TRIM_EVERY = 128 << 20

try:
    _malloc_trim = ctypes.CDLL(None).malloc_trim
except (AttributeError, OSError):      # not glibc: nothing to do
    _malloc_trim = None


def release_free_memory() -> None:
    """Hands the C heap's free pages back to the system (glibc ``malloc_trim``). The parts
    of the per-prim columns are small enough to live in the heap, which keeps their pages
    after they are freed: on the chess set, trimming while joining lowers the read's peak
    by 0.5 GiB and what it holds afterwards by 0.9 GiB. Elsewhere a no-op."""
    if _malloc_trim is not None:
        _malloc_trim(0)


#: Per-patch columns of :meth:`Builder.scene`: name, empty shape, dtype.
_COLUMNS = (("kind", (0,), np.int8), ("corners", (0, 4, 3), np.float64),
            ("corners_local", (0, 4, 3), np.float64), ("sign", (0,), np.float64),
            ("albedo", (0, 3), np.float64), ("emission", (0, 3), np.float64),
            ("prim", (0,), np.int32), ("face", (0,), np.int32), ("points", (0, 4), np.int64),
            ("fvert", (0, 4), np.int64), ("group", (0,), np.int64),
            ("st", (0, 4, 2), np.float64), ("texture", (0, 3), np.int64))


def shared_leaves(blocks: list) -> SharedLeaves:
    """Local leaf control points of the curved prims in order, blocks (L_i, 16, 3) that are
    one object for the instances of one prototype: each distinct block stored once. The
    list is emptied."""
    first: dict[int, int] = {}
    data, rows, base = [], [], 0
    for a in blocks:
        at = first.get(id(a))
        if at is None:
            at = first[id(a)] = base
            data.append(a)
            base += len(a)
        rows.append(at + np.arange(len(a), dtype=np.int64))
    shared = SharedLeaves(np.concatenate(data) if data else np.zeros((0, 16, 3)),
                          np.concatenate(rows) if rows else np.zeros(0, np.int64))
    blocks.clear()
    return shared


def default_keys(kind: np.ndarray, points: np.ndarray,
                 dtype=np.int64) -> tuple[np.ndarray, np.ndarray]:
    """Canonical vertex keys of patches that are whole source faces (``Scene.corner_key``,
    ``Scene.edge_key``, both (P, 4, 4) of ``dtype``): corner k is source point
    ``points[k]``, edge k runs over the whole source edge from ``points[k]`` to the next
    corner (halves 0 to 2)."""
    n = len(kind)
    ck = np.zeros((n, 4, 4), dtype)
    ck[:, :, 1] = points
    nv = np.where(np.asarray(kind) == QUAD, 4, 3)
    ek = np.zeros((n, 4, 4), dtype)
    ek[:, :, 0] = points
    ek[:, :, 1] = points[np.arange(n)[:, None], (np.arange(4)[None] + 1) % nv[:, None]]
    ek[:, :, 3] = 2
    return ck, ek


def smoothing_groups(points: np.ndarray, kind: np.ndarray, normal: np.ndarray,
                      albedo: np.ndarray, emission: np.ndarray) -> np.ndarray:
    """Connected components of patches joined across shared edges that are smooth.

    Two patches join when they share an edge (two source points), their normals differ by
    less than the crease angle and their materials match. Returns (P,) labels.
    """
    p = points.shape[0]
    if p == 0:
        return np.zeros(0, np.int64)
    nv = np.where(kind == QUAD, 4, 3)
    rows, ea, eb = [], [], []
    for k in range(4):
        m = k < nv
        r = np.flatnonzero(m)
        a = points[r, k]
        b = points[r, (k + 1) % nv[r]]
        rows.append(r)
        ea.append(np.minimum(a, b))
        eb.append(np.maximum(a, b))
    rows, ea, eb = np.concatenate(rows), np.concatenate(ea), np.concatenate(eb)
    order = np.lexsort((eb, ea))
    rows, ea, eb = rows[order], ea[order], eb[order]
    same = (ea[1:] == ea[:-1]) & (eb[1:] == eb[:-1])
    i, j = rows[:-1][same], rows[1:][same]
    cos_crease = np.cos(np.radians(CREASE_DEGREES))
    ok = (np.einsum("ij,ij->i", normal[i], normal[j]) > cos_crease)
    ok &= np.all(albedo[i] == albedo[j], axis=1) & np.all(emission[i] == emission[j], axis=1)
    adj = coo_matrix((np.ones(int(ok.sum())), (i[ok], j[ok])), shape=(p, p))
    return connected_components(adj, directed=False)[1].astype(np.int64)


def check_topology(counts, indices, offsets, active, warn: Warnings, prim: str) -> None:
    """Warn about non-manifold edges and inconsistent winding; both are baked as they are.

    Each face is a patch lit on its own front side, so neither breaks the bake: a flipped
    face is baked facing the other way (and its back is black to the rest of the scene)."""
    f = np.flatnonzero(active & (counts >= 3))
    if f.size == 0:
        return
    n = counts[f]
    start = np.repeat(offsets[f], n)
    k = np.arange(int(n.sum())) - np.repeat(np.cumsum(n) - n, n)
    a = indices[start + k]
    b = indices[start + (k + 1) % np.repeat(n, n)]
    keep = a != b
    a, b = a[keep], b[keep]
    lo, hi = np.minimum(a, b), np.maximum(a, b)
    key = lo * (int(indices.max()) + 1) + hi
    order = np.argsort(key, kind="stable")
    key, forward = key[order], (a < b)[order]
    uniq, first, uses = np.unique(key, return_index=True, return_counts=True)
    nonmanifold = int(np.sum(uses > 2))
    pair = first[uses == 2]
    flipped = int(np.sum(forward[pair] == forward[pair + 1]))
    if nonmanifold:
        warn.once("non-manifold", prim, f"{nonmanifold} edges are shared by more than two faces "
                  "(non-manifold); baked as is, each face on its own")
    if flipped:
        warn.once("winding", prim, f"{flipped} edges join faces of opposite winding (inconsistent "
                  "orientation); each face is baked on its own front side")


def read_mesh(b: Builder, prim, path: str, time, warn: Warnings, bake: bool,
               instance_root: str | None, xform: np.ndarray | None = None,
               out_path: str | None = None, settings: dict | None = None):
    """Patches of one mesh. ``xform`` (4, 4) replaces its local-to-world transform and
    ``out_path`` its path in the output (PointInstancer instances)."""
    mesh = UsdGeom.Mesh(prim)
    ppath = out_path or str(prim.GetPath())
    pts = mesh.GetPointsAttr().Get(time)
    counts = mesh.GetFaceVertexCountsAttr().Get(time)
    indices = mesh.GetFaceVertexIndicesAttr().Get(time)
    if pts is None or counts is None or indices is None or len(counts) == 0:
        warn.once("empty-mesh", ppath, "mesh has no points or faces; skipped")
        return
    pts = array_of(pts, np.float64, "points", path, ppath, width=3)
    counts = array_of(counts, np.int64, "faceVertexCounts", path, ppath)
    indices = array_of(indices, np.int64, "faceVertexIndices", path, ppath)
    if not np.all(np.isfinite(pts)):
        bad = int(np.flatnonzero(~np.all(np.isfinite(pts), axis=1))[0])
        raise UsdradError(f"point {bad} is NaN or infinite", file=path, prim=ppath)
    if np.any(counts < 0):
        bad = int(np.flatnonzero(counts < 0)[0])
        raise UsdradError(f"faceVertexCounts[{bad}] is {int(counts[bad])}: a face cannot have "
                          "a negative number of corners", file=path, prim=ppath)
    if counts.sum() != len(indices):
        raise UsdradError(f"faceVertexCounts sum to {int(counts.sum())} but there are "
                          f"{len(indices)} faceVertexIndices", file=path, prim=ppath)
    if len(indices) and indices.min() < 0:
        raise UsdradError(f"faceVertexIndices hold a negative index {int(indices.min())}",
                          file=path, prim=ppath)
    if len(indices) and indices.max() >= len(pts):
        raise UsdradError(f"faceVertexIndices reach point {int(indices.max())} but the mesh has "
                          f"{len(pts)} points", file=path, prim=ppath)
    if any(a.ValueMightBeTimeVarying() for a in (
            mesh.GetPointsAttr(), mesh.GetFaceVertexCountsAttr(),
            mesh.GetFaceVertexIndicesAttr())) or (xform is None and xform_varying(prim)):
        warn.once("animated", ppath, "topology, points or transform are time-varying; baking "
                  "at one time code (the bake layer's values win over the animation)")
    nfaces = len(counts)
    if bake:
        check_primvars(mesh, time, len(pts), nfaces, len(indices), warn, ppath)
    holes = np.array(mesh.GetHoleIndicesAttr().Get(time) or [], dtype=np.int64)
    left = mesh.GetOrientationAttr().Get(time) == UsdGeom.Tokens.leftHanded
    double_sided = bool(mesh.GetDoubleSidedAttr().Get(time))
    m = matrix(UsdGeom.Xformable(prim).ComputeLocalToWorldTransform(time)) if xform is None \
        else xform
    if not np.all(np.isfinite(m)):
        raise UsdradError(finite_transform_message(prim, time) if xform is None else
                          "the instance's transform is not finite", file=path, prim=ppath)
    sign = -1.0 if left else 1.0
    if np.linalg.det(m[:3, :3]) < 0:
        sign = -sign
    pw = xform_points(pts, m)
    if not np.all(np.isfinite(pw)):
        bad = int(np.flatnonzero(~np.all(np.isfinite(pw), axis=1))[0])
        raise UsdradError(f"the transform takes point {bad} to infinity (world coordinates "
                          "beyond float64)", file=path, prim=ppath)
    posed = skinned_points(prim, pts, time, ppath, warn) if xform is None else None
    if posed is not None:     # lit where the skeleton puts it; the writer keeps rest points
        pw = posed

    # materials per face
    albedo = np.full((nfaces, 3), FALLBACK_ALBEDO)
    emission = np.zeros((nfaces, 3))
    disp = display_color(mesh, nfaces, counts, time)
    if disp is not None:
        albedo[:] = disp
    binding = UsdShade.MaterialBindingAPI(prim)
    shading = b.shading if b.shading is not None else Shading(path)
    b.shading = shading
    face_mat = np.full(nfaces, -1, np.int64)
    mats = []

    def assign(m, faces, where):
        # checked as authored (radiance); the scene keeps exitance
        check_colors(m.albedo.constant, m.emission.constant / np.pi, f"material {m.path}", path,
                     where)
        albedo[faces], emission[faces] = m.albedo.constant, m.emission.constant
        if m.albedo.primvar:
            pc = display_color(mesh, nfaces, counts, time, m.albedo.primvar)
            if pc is not None:
                albedo[faces] = pc[faces]
                check_colors(albedo[faces], emission[faces], f"primvars:{m.albedo.primvar} "
                             f"(read by material {m.path})", path, where)
        face_mat[faces] = len(mats)
        mats.append(m)

    colors = shading.material(binding.ComputeBoundMaterial()[0], warn, ppath)
    if colors is not None:
        assign(colors, slice(None), ppath)
    for subset in binding.GetMaterialBindSubsets():
        smat = UsdShade.MaterialBindingAPI(subset.GetPrim()).ComputeBoundMaterial()[0]
        scol = shading.material(smat, warn, ppath)
        if scol is None:
            continue
        faces = np.array(subset.GetIndicesAttr().Get(time) or [], dtype=np.int64)
        assign(scol, faces[(faces >= 0) & (faces < nfaces)], str(subset.GetPath()))
    if disp is not None and colors is None:
        check_colors(albedo, emission, "primvars:displayColor", path, ppath)

    offsets = np.concatenate([[0], np.cumsum(counts)])
    active = np.ones(nfaces, bool)
    active[holes[(holes >= 0) & (holes < nfaces)]] = False
    subdiv = scheme(mesh, time)
    cage_warned = False
    if subdiv in (UsdGeom.Tokens.catmullClark, UsdGeom.Tokens.loop):
        info = PrimInfo(ppath, bake=bake, instance_root=instance_root,
                        double_sided=double_sided, settings=dict(settings or {}), xform=m)

        def textures(face, fvert, sub):
            return material_textures(mesh, mats, face_mat, face, fvert, indices, counts, time,
                                     warn, sub)

        read = read_subdivision if subdiv == UsdGeom.Tokens.catmullClark else read_loop
        if read(b, mesh, path=path, ppath=ppath, time=time, warn=warn, pts=pts, pw=pw,
                counts=counts, indices=indices, active=active, albedo=albedo,
                emission=emission, sign=sign, info=info, textures=textures):
            return
        cage_warned = True       # the fallback's warning already named the topology
    if not cage_warned:
        check_topology(counts, indices, offsets, active, warn, ppath)
    prim_index = len(b.prims)

    kinds, corner_fv = [], []   # per patch: kind, 4 face-vertex offsets (absolute)
    faces_of = []
    # triangles
    tri_f = np.flatnonzero(active & (counts == 3))
    if tri_f.size:
        fv = offsets[tri_f][:, None] + np.array([0, 1, 2, 2])
        kinds.append(np.full(tri_f.size, TRI))
        corner_fv.append(fv)
        faces_of.append(tri_f)
    # quads that are convex (the bilinear map keeps its orientation at every corner)
    quad_f = np.flatnonzero(active & (counts == 4))
    poly_f = list(np.flatnonzero(active & (counts > 4)))
    if quad_f.size:
        fv = offsets[quad_f][:, None] + np.arange(4)
        q = pw[indices[fv]]
        nrm = np.cross(q[:, 2] - q[:, 0], q[:, 3] - q[:, 1])
        good = np.ones(quad_f.size, bool)
        nn = np.linalg.norm(nrm, axis=1)
        for k in range(4):
            ea, eb = q[:, (k + 1) % 4] - q[:, k], q[:, (k - 1) % 4] - q[:, k]
            cn = np.cross(ea, eb)
            # convex at corner k: the sine of its angle, not the quad's size, decides (a
            # valid quad with one corner at 3e38 stays a quad)
            good &= np.einsum("ij,ij->i", cn, nrm) > \
                1e-12 * np.linalg.norm(ea, axis=1) * np.linalg.norm(eb, axis=1) * nn
        kinds.append(np.full(int(good.sum()), QUAD))
        corner_fv.append(fv[good])
        faces_of.append(quad_f[good])
        poly_f += list(quad_f[~good])
    # everything else triangulated (convex: ring halving; others: earcut); quads with one
    # collapsed edge (a repeated corner) are their triangle, without the per-face loop
    extra_fv, extra_faces = [], []
    poly_f = np.array(sorted(poly_f), np.int64)
    collapsed = _collapsed_quads(pw, indices, offsets, counts, poly_f)
    if collapsed is not None:
        extra_faces.append(poly_f[collapsed[0]])
        extra_fv.append(offsets[poly_f[collapsed[0]]][:, None] + collapsed[1][:, [0, 1, 2, 2]])
        poly_f = np.delete(poly_f, collapsed[0])
    for f in poly_f:
        base = offsets[f]
        t = triangulate(pw[indices[base: base + counts[f]]])
        if t.size:
            extra_fv.append(base + t[:, [0, 1, 2, 2]])
            extra_faces.append(np.full(len(t), f, np.int64))
    if extra_fv:
        ef = np.concatenate(extra_faces)
        order = np.argsort(ef, kind="stable")   # in face order, as one loop would give them
        kinds.append(np.full(ef.size, TRI))
        corner_fv.append(np.concatenate(extra_fv)[order])
        faces_of.append(ef[order])
    if not kinds:
        warn.once("no-faces", ppath, "mesh has no usable faces; skipped")
        return
    kind = np.concatenate(kinds).astype(np.int8)
    fvert = np.concatenate(corner_fv).astype(np.int64)
    face = np.concatenate(faces_of).astype(np.int64)
    point_ids = indices[fvert]
    corners_local = pts[point_ids]
    corners = pw[point_ids]

    # degenerate patches (zero area) are dropped and counted
    is_q = (kind == QUAD)[:, None]
    da = np.where(is_q, corners[:, 2] - corners[:, 0], corners[:, 1] - corners[:, 0])
    db = np.where(is_q, corners[:, 3] - corners[:, 1], corners[:, 2] - corners[:, 0])
    pnrm = np.cross(da, db)
    area2 = np.linalg.norm(pnrm, axis=1)
    # zero area for its own size (the sine between its diagonals or edges): a valid face
    # far out in a prim (a corner at 3e38) is not degenerate
    ok = area2 > 1e-12 * np.linalg.norm(da, axis=1) * np.linalg.norm(db, axis=1)
    kept = np.zeros(active.size, bool)
    kept[face[ok]] = True   # (a mask, not setdiff1d: 1.2 s of sorting at a million faces)
    n_bad_faces = int(np.count_nonzero(active & ~kept))
    b.skipped += n_bad_faces
    if not np.any(ok):
        warn.once("no-faces", ppath, f"all {n_bad_faces} faces are degenerate or zero-area; "
                  "mesh skipped")
        return
    if n_bad_faces:
        warn.once("degenerate", ppath, f"{n_bad_faces} degenerate or zero-area faces skipped")
    kind, fvert, face, point_ids, corners_local, corners = (
        x[ok] for x in (kind, fvert, face, point_ids, corners_local, corners))
    pnrm = pnrm[ok] * sign
    pnrm /= np.linalg.norm(pnrm, axis=1, keepdims=True)
    groups = smoothing_groups(point_ids, kind, pnrm, albedo[face], emission[face])
    point_ids = np.where((kind == TRI)[:, None] & (np.arange(4) == 3)[None], -1, point_ids)
    fv_rel = fvert.copy()
    fv_rel[kind == TRI, 3] = -1
    tex, st = material_textures(mesh, mats, face_mat, face, fvert, indices, counts, time, warn)
    b.add(kind=kind, corners=corners, corners_local=corners_local,
          sign=np.full(kind.size, sign), albedo=albedo[face], emission=emission[face],
          prim=np.full(kind.size, prim_index), face=face, points=point_ids, fvert=fv_rel,
          group=groups + b.group_base, texture=tex, st=st)
    b.group_base += int(groups.max()) + 1
    b.prims.append(PrimInfo(ppath, bake=bake, instance_root=instance_root,
                            double_sided=double_sided, settings=dict(settings or {}), xform=m,
                            textured=bool(np.any(tex[:, 0] >= 0))))


def _collapsed_quads(pw, indices, offsets, counts, faces):
    """Among ``faces`` (k,), the quads with exactly one edge of zero length (a repeated
    corner) whose other three corners make a clear triangle: (rows into ``faces``, their
    three kept corners (r, 3) in order), as :func:`triangulate` would cut them; None if
    there are none. Exported models have thousands (a sphere's poles as quads), and the
    per-face loop costs about a millisecond each."""
    quad = np.flatnonzero(counts[faces] == 4)
    if quad.size == 0:
        return None
    q = pw[indices[offsets[faces[quad]][:, None] + np.arange(4)]]       # (r, 4, 3)
    nxt = np.roll(q, -1, axis=1)
    same = np.all(q == nxt, axis=2)                                     # edge k collapsed
    one = np.flatnonzero(same.sum(axis=1) == 1)
    if one.size == 0:
        return None
    drop = np.argmax(same[one], axis=1)
    keep = np.sort(np.where(np.arange(4)[None] == drop[:, None], 9,
                            np.arange(4)[None]), axis=1)[:, :3]
    t = q[one[:, None], keep]                                           # (r, 3, 3)
    size = np.max(np.linalg.norm(t - np.roll(t, 1, axis=1), axis=2), axis=1)
    short = np.min(np.linalg.norm(t - np.roll(t, 1, axis=1), axis=2), axis=1)
    area = np.linalg.norm(np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]), axis=1)
    clear = (short > 1e-6 * size) & (area > 1e-6 * size * size)
    if not np.any(clear):
        return None
    return quad[one[clear]], keep[clear].astype(np.int64)


def material_textures(mesh, mats, face_mat, face, fvert, indices, counts, time, warn,
                      sub=None):
    """Per patch: texture bindings (P, 3) (albedo, emission, opacity; -1: constant) and corner
    texture coordinates (P, 4, 2), from the materials ``mats`` of the faces (``face_mat``
    (F,) indexes them) and the st primvar each material's textures read. A patch with
    ``sub`` (P,) >= 0 is the part at corner ``sub`` of its n-sided face (a subdivision
    surface's quad about that corner: the corner, the midpoint of its outgoing edge, the face
    centre, the midpoint of its incoming edge); -1 or None: the patch's own corners
    ``fvert``."""
    p = face.size
    tex = np.full((p, 3), -1, np.int64)
    st = np.zeros((p, 4, 2))
    fm = face_mat[face]
    for k, m in enumerate(mats):
        if not m.textured:
            continue
        rows = np.flatnonzero(fm == k)
        chans = [m.albedo, m.emission, m.opacity]
        tex[rows] = [c.binding if c is not None else -1 for c in chans]
        lead = next(c for c in chans if c is not None and c.binding >= 0)
        if len({c.st for c in chans if c is not None and c.binding >= 0}) > 1:
            warn.once("st-sets", str(mesh.GetPath()), f"material {m.path} reads textures through "
                      f"different primvars; usdrad uses {lead.st!r} for all of them")
        if lead.st is None:
            st[rows] = lead.st_value
            continue
        fv_st = face_vertex_st(mesh, lead.st, lead.st_value, indices, counts, time, warn,
                               f"material {m.path}")
        st[rows] = corner_st(fv_st, fvert[rows], face[rows],
                             None if sub is None else sub[rows], counts)
    return tex, st


def corner_st(fv_st: np.ndarray, fvert: np.ndarray, face: np.ndarray, sub, counts: np.ndarray):
    """Texture coordinates (k, 4, 2) at the corners of ``k`` patches from the face-vertex
    values ``fv_st`` (K, 2): at their face-vertices ``fvert`` (k, 4), or for patches about
    corner ``sub`` (k,) of an n-sided face, at that corner, its edges' midpoints and the face
    centre (the means of the face-vertex values: st is bilinear over each part)."""
    st = fv_st[np.maximum(fvert, 0)]
    poly = np.flatnonzero(sub >= 0) if sub is not None else np.zeros(0, np.int64)
    if poly.size:
        start = np.concatenate([[0], np.cumsum(counts)])
        f, c = face[poly], counts[face[poly]]
        k = sub[poly]
        here = fv_st[start[f] + k]
        nxt = fv_st[start[f] + (k + 1) % c]
        prev = fv_st[start[f] + (k - 1) % c]
        sums = np.add.reduceat(fv_st, start[:-1][counts > 0], axis=0)
        centre = np.zeros((counts.size, 2))
        centre[counts > 0] = sums / counts[counts > 0, None]
        st[poly] = np.stack([here, 0.5 * (here + nxt), centre[f], 0.5 * (prev + here)], 1)
    return st
