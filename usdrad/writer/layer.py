"""Writing a bake as a pure delta layer over the input (pxr stays here).

Each baked mesh is overridden at its own path with the refined topology and
``primvars:radiosity`` (+ ``:stderr``, ``usdrad:sourceFace``). Face subsets are remapped,
stale primvars resampled onto the new topology (or blocked when they cannot be), and stage
metadata copied. The layer is exported to a temporary file beside the output and renamed,
so a crash never leaves a half-written layer and the input is never touched
(:mod:`usdrad.files`: short temporary names, stale ones of killed runs removed).
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from pxr import Gf, Sdf, Usd, UsdGeom, Vt

from .. import files, mesh
from ..errors import UsdradError, raise_if_interrupted
from ..scene import QUAD, Scene
from ..usd.implicit import TYPES as IMPLICIT_TYPES
from .preview import author_preview
from .resample import (
    blend,
    corner_matrix,
    fv_to_points,
    fvar_matrix,
    point_matrix,
    skin,
    weld_fvar,
)

# Attributes whose meaning is tied to the source topology and that cannot be resampled.
_TOPOLOGY_ARRAYS = ("cornerIndices", "cornerSharpnesses", "creaseIndices", "creaseLengths",
                    "creaseSharpnesses", "holeIndices")


_PER_POINT = ("velocities", "accelerations")

#: Colour primvars beside radiosity, written for prims with textured albedo only:
#: ``B = E + rho * irradiance`` (docs/materials.md).
IRRADIANCE = ("irradiance", "irradiance:stderr")
#: ... and of a textured double-sided prim's back (``B_back = E + rho * irradiance:back``).
IRRADIANCE_BACK = ("irradiance:back", "irradiance:back:stderr")
#: Prefix of the per-light radiosity primvars (``--per-light``, docs/lights.md): RGB like
#: ``primvars:radiosity``.
PER_LIGHT = "radiosity:light:"


@dataclass
class PrimOutput:
    """What the writer authors for one prim (all arrays already in the prim's local space)."""

    path: str
    instance_root: str | None
    points: np.ndarray          # (n, 3)
    counts: np.ndarray          # (F,)
    indices: np.ndarray         # (sum counts,)
    radiosity: np.ndarray       # (F or n, 3)
    stderr: np.ndarray          # (F or n, 3)
    interpolation: str          # "uniform" | "vertex" | "faceVarying"
    source_face: np.ndarray     # (F,)
    point_weights: tuple        # (patch (n,), uv (n, 2)) for resampling per-point data
    corner_weights: tuple       # (patch (sum counts,), uv (sum counts, 2)) per face corner
    extra: dict                 # name -> (values, interpolation) further primvars
    prim_index: int = -1        # index into scene.prims
    normals: np.ndarray | None = None   # (n, 3) local limit normals of curved surfaces
    back: tuple | None = None   # (values, stderr) of a double-sided prim's back, as radiosity
    back_extra: dict | None = None   # name -> (values, interpolation): irradiance:back ...
    #: face clusters on the source's own topology: the layer authors no topology, only the
    #: primvars, per source point (vertex) or per source face (uniform); ``points`` and
    #: ``counts`` are then empty and the arrays are padded to the source's counts.
    own_topology: bool = False
    #: curved prims tessellated for display (:func:`display_output`): for each written
    #: value, the row of the bake's values it is a copy of (-1: evaluated inside an
    #: element), so a layer can be read back as its field; None: every value is a copy
    #: (``radiosity`` holds the bake's values as they are laid out).
    value_source: np.ndarray | None = None


def prim_outputs(scene: Scene, el: mesh.Elements, vt: mesh.VertexTable, values: np.ndarray,
                 stderr: np.ndarray, interpolation: str, extra: dict | None = None,
                 clusters: str = "smooth", display: bool = True):
    """Split a bake into per-prim outputs.

    ``values``/``stderr`` are per element (uniform), per vertex (vertex) or per face corner
    (faceVarying, in ``vt.face_indices`` order). ``extra`` maps primvar names to
    ``(array, interpolation)``, each array laid out by its own interpolation.

    A prim whose elements are face clusters (``el.cluster``, whole source faces, some merged)
    keeps its own topology (:func:`cluster_output`): ``clusters`` ``smooth`` writes vertex
    values, ``faces`` one per source face.

    Curved prims (implicit prims, subdivision limit surfaces) are written tessellated to
    :data:`DISPLAY_TOLERANCE` whatever the element level (:func:`display_output`; with
    ``display`` false: the element mesh itself).
    """
    extra = extra or {}
    if el.cluster is not None and interpolation == "uniform":
        own = _own_topology_prims(scene, el)
        if own.size:
            rest = np.flatnonzero(~np.isin(scene.prim[el.patch], own))
            for p in own:
                yield cluster_output(scene, el, np.flatnonzero(scene.prim[el.patch] == p),
                                     values, stderr, extra,
                                     "vertex" if clusters == "smooth" else "uniform")
            if rest.size:
                yield from prim_outputs(scene, el.take(rest), mesh.vertices(scene, el.take(rest)),
                                        values[rest], stderr[rest], interpolation,
                                        {k: (v[rest], i) for k, (v, i) in extra.items()},
                                        display=display)
            return
    el_prim = scene.prim[el.patch]
    order = np.argsort(el_prim, kind="stable")
    starts = np.concatenate([[0], np.cumsum(vt.face_counts)])
    vpts = mesh.vertex_points(scene, el, vt, local=True)
    v_patch = el.patch[vt.home_element]
    v_uv = vpts.uv[:, 0]
    curved_prims = set(np.unique(scene.prim[scene.curved_patches(np.arange(scene.n_patches))])
                       .tolist())
    world_normal = mesh.vertex_points(scene, el, vt).normal[:, 0] if curved_prims else None
    bounds = np.searchsorted(el_prim[order], np.arange(len(scene.prims) + 1))
    for p, info in enumerate(scene.prims):
        if not info.bake:
            continue
        rows = order[bounds[p]:bounds[p + 1]]
        if rows.size == 0:
            continue
        corner_rows = np.concatenate([np.arange(starts[r], starts[r + 1]) for r in rows]) \
            if rows.size < 64 else _ranges(starts[rows], starts[rows + 1])
        fidx = vt.face_indices[corner_rows]
        used, local = np.unique(fidx, return_inverse=True)

        def pick(a, interp=interpolation, rows=rows, used=used, corner_rows=corner_rows):
            if interp == "uniform":
                return a[rows]
            if interp == "vertex":
                return a[used]
            return a[corner_rows]

        if p in curved_prims and display and interpolation in _DISPLAYED and \
                all(i in _DISPLAYED for _, i in extra.values()):
            yield display_output(scene, el, vt, rows, values, stderr, interpolation, extra, p)
            continue
        normals = None
        if p in curved_prims:
            m3 = np.eye(3) if info.xform is None else info.xform[:3, :3]
            normals = world_normal[used] @ m3.T
            normals /= np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-300)
        yield PrimOutput(
            path=info.path, instance_root=info.instance_root,
            points=vpts.x[used, 0], counts=vt.face_counts[rows], indices=local,
            radiosity=pick(values), stderr=pick(stderr), interpolation=interpolation,
            source_face=scene.face[el.patch[rows]],
            point_weights=(v_patch[used], v_uv[used]),
            corner_weights=(np.repeat(el.patch[rows], vt.face_counts[rows]), vt.face_uv[corner_rows]),
            extra={k: (pick(v, interp), interp) for k, (v, interp) in extra.items()
                   if info.textured or k not in IRRADIANCE},
            prim_index=p, normals=normals)


#: Written faces of a curved prim lie within this fraction of the prim's size (half the
#: largest side of its bounding box: a sphere's radius) of its true surface.
DISPLAY_TOLERANCE = 1e-3
#: Display levels below an element at most (a cone's apex takes 9 at level 0).
DISPLAY_MAX_DEPTH = 10
#: Interpolations whose values can be carried onto display faces (per element, per vertex).
_DISPLAYED = ("uniform", "vertex")
#: Reference points where a face's sag is measured: its centre and edge midpoints, with the
#: corners whose mean is the flat face's point there: (centre, (quad corners), (tri corners)).
_QUAD_PROBES = ((0.5, 0.5), (0.5, 0.0), (1.0, 0.5), (0.5, 1.0), (0.0, 0.5))
_QUAD_MEANS = ((0, 1, 2, 3), (0, 1), (1, 2), (2, 3), (3, 0))
_TRI_PROBES = ((1 / 3, 1 / 3), (0.5, 0.0), (0.5, 0.5), (0.0, 0.5))
_TRI_MEANS = ((0, 1, 2), (0, 1), (1, 2), (2, 0))


def face_sag(scene: Scene, el: mesh.Elements) -> np.ndarray:
    """How far each element's flat written face lies from its surface: (E,) in the prims'
    local space.

    The largest of: at the face's centre, the distance of the flat face there (its
    corners' mean) from the tangent plane of the surface at that (u,v) (the flat face's
    distance to the surface, to second order in the offset along it); at each edge's
    midpoint, the distance of the surface's point from the written edge's line (the edge
    curve's sag, which a rim flat but round needs too). A degenerate point (a cone's apex,
    no normal) counts as on the surface."""
    out = np.zeros(len(el))
    quad = scene.kind[el.patch] == QUAD
    for sel, probes, means, nc in ((quad, _QUAD_PROBES, _QUAD_MEANS, 4),
                                   (~quad, _TRI_PROBES, _TRI_MEANS, 3)):
        idx = np.flatnonzero(sel)
        if not idx.size:
            continue
        sub = el.take(idx)
        st = np.concatenate([mesh.corner_reference(scene, sub)[0, :nc], np.array(probes)])
        pts = mesh.evaluate(scene, sub, st, local=True)
        corners, surf = pts.x[:, :nc], pts.x[:, nc:]                   # (k, ., 3)
        # the centre: across the surface only (a parametrisation that is not affine, a
        # cap's rings, moves the surface point along the surface, not off the flat face)
        centre = corners.mean(axis=1)
        out[idx] = np.abs(np.einsum("kc,kc->k", surf[:, 0] - centre,
                                    np.nan_to_num(pts.normal[:, nc])))
        # the edges: the surface's edge curve from the written segment (an arc of a cap's
        # rim is flat but not straight)
        for j, (a, b) in enumerate(means[1:], start=1):
            ca, cb = corners[:, a], corners[:, b]
            t = cb - ca
            t /= np.maximum(np.linalg.norm(t, axis=1, keepdims=True), 1e-300)
            d = surf[:, j] - ca
            off = d - np.einsum("kc,kc->k", d, t)[:, None] * t
            out[idx] = np.maximum(out[idx], np.linalg.norm(off, axis=1))
    return out


def prim_size(scene: Scene, prim: int) -> float:
    """Half the largest side of a prim's local bounding box, from its patches' corners,
    edge midpoints and centres (a cube-mapped sphere's: its radius)."""
    roots = mesh.roots(scene, np.flatnonzero(scene.prim == prim))
    g = np.array([(u, v) for u in (0.0, 0.5, 1.0) for v in (0.0, 0.5, 1.0)])
    st = np.where((scene.kind[roots.patch] == QUAD)[:, None, None], g[None],
                  np.minimum(g, 1.0 - g[:, ::-1])[None])
    x = mesh.evaluate(scene, roots, st, local=True).x.reshape(-1, 3)
    return 0.5 * float(np.max(x.max(axis=0) - x.min(axis=0)))


def display_elements(scene: Scene, el: mesh.Elements, tol: float):
    """Display faces of elements ``el``: each refined in its quadtree until its flat face
    is within ``tol`` of the surface (:func:`face_sag`), at most
    :data:`DISPLAY_MAX_DEPTH` levels (and the quadtree's depth) below it.

    Returns ``(faces, parent)``: the display faces as Elements (F,) and the element of
    ``el`` each lies in (F,)."""
    done, done_parent = [], []
    cur, parent = el, np.arange(len(el))
    for depth in range(DISPLAY_MAX_DEPTH + 1):
        bad = face_sag(scene, cur) > tol
        bad &= cur.level < mesh.MAX_LEVEL
        if depth == DISPLAY_MAX_DEPTH or not bad.any():
            done.append(cur)
            done_parent.append(parent)
            break
        done.append(cur.take(~bad))
        done_parent.append(parent[~bad])
        cur = mesh.children(scene, cur.take(bad))
        parent = np.repeat(parent[bad], 4)
    faces = mesh.Elements.concat(done)
    parent = np.concatenate(done_parent)
    order = np.lexsort((faces.code, faces.patch))
    return faces.take(order), parent[order]


def _in_parent(child_uvi: np.ndarray, parent_uvi: np.ndarray) -> np.ndarray:
    """Reference (s,t) in the parent elements of dyadic points: (n, 2) from (n, 2) points
    and (n, 4, 2) parent corners (frames c1 - c0, c3 - c0 as :func:`mesh.element_uv`),
    solved in integers so that a parent corner gets exactly 0 or 1."""
    c0 = parent_uvi[:, 0]
    a, b = parent_uvi[:, 1] - c0, parent_uvi[:, 3] - c0
    d = child_uvi - c0
    det = (a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]).astype(np.float64)
    s = (d[:, 0] * b[:, 1] - d[:, 1] * b[:, 0]) / det
    t = (a[:, 0] * d[:, 1] - a[:, 1] * d[:, 0]) / det
    return np.stack([s, t], 1)


def display_output(scene: Scene, el: mesh.Elements, vt: mesh.VertexTable, rows: np.ndarray,
                   values: np.ndarray, stderr: np.ndarray, interpolation: str, extra: dict,
                   p: int) -> PrimOutput:
    """The output of curved prim ``p`` (its elements ``rows`` (k,)) on display faces
    within :data:`DISPLAY_TOLERANCE` of its size of the true surface, whatever the element
    level (:func:`display_elements`).

    ``uniform``: each display face holds its element's value; ``vertex``: each written
    point the element's bilinear (linear) interpolant of its corner values there, as
    :class:`usdrad.bases.field.VertexField` evaluates it (its standard error as
    ``evaluate_stderr``: the corner errors taken as independent). Source faces, subsets,
    resampled primvars and normals follow the display faces."""
    info = scene.prims[p]
    tol = DISPLAY_TOLERANCE * prim_size(scene, p)
    faces, parent = display_elements(scene, el.take(rows), tol)
    fvt = mesh.vertices(scene, faces)
    vpts = mesh.vertex_points(scene, faces, fvt, local=True)
    wn = mesh.vertex_points(scene, faces, fvt).normal[:, 0]
    m3 = np.eye(3) if info.xform is None else info.xform[:3, :3]
    normals = wn @ m3.T
    normals /= np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-300)
    if interpolation == "uniform":
        src = rows[parent]

        def carry(a, err=False):
            return a[src]
    else:
        home = fvt.home_element
        owner = rows[parent[home]]
        corner_uvi = faces.uvi[home, fvt.home_corner]
        st = _in_parent(corner_uvi, el.uvi[owner])
        quad = scene.kind[el.patch[owner]] == QUAD
        s, t = st[:, 0], st[:, 1]
        w = np.where(quad[:, None],
                     np.stack([(1 - s) * (1 - t), s * (1 - t), s * t, (1 - s) * t], 1),
                     np.stack([1 - s - t, s, t, np.zeros_like(s)], 1))
        ids = vt.corner_ids[owner]
        w = np.where(ids >= 0, w, 0.0)
        ids = np.maximum(ids, 0)
        exact = (w == 1.0).any(axis=1)   # a written point at an element corner
        src = np.where(exact, ids[np.arange(ids.shape[0]), np.argmax(w, axis=1)], -1)

        def carry(a, err=False):
            if err:
                return np.sqrt(np.einsum("na,nac->nc", w**2, a[ids] ** 2))
            return np.einsum("na,nac->nc", w, a[ids])

    def carry_any(a, name):
        a = np.asarray(a)
        got = carry(a.reshape(a.shape[0], -1), name.endswith("stderr"))
        return np.asarray(got).reshape((-1,) + a.shape[1:])

    return PrimOutput(
        path=info.path, instance_root=info.instance_root,
        points=vpts.x[:, 0], counts=fvt.face_counts, indices=fvt.face_indices,
        radiosity=carry(values), stderr=carry(stderr, True), interpolation=interpolation,
        source_face=scene.face[faces.patch],
        point_weights=(faces.patch[fvt.home_element], vpts.uv[:, 0]),
        corner_weights=(np.repeat(faces.patch, fvt.face_counts), fvt.face_uv),
        extra={k: (carry_any(v, k), interp) for k, (v, interp) in extra.items()
               if info.textured or k not in IRRADIANCE},
        prim_index=p, normals=normals,
        value_source=src.astype(np.int64))


def _own_topology_prims(scene: Scene, el: mesh.Elements) -> np.ndarray:
    """Baked prims written on their own topology: every element a whole source face
    (:func:`usdrad.mesh.clusters.whole_faces`) and some faces merged: (k,)."""
    prim = scene.prim[el.patch].astype(np.int64)
    whole = mesh.clusters.whole_faces(scene, el)
    n_p = len(scene.prims)
    all_whole = np.bincount(prim, ~whole, n_p) == 0
    pairs = np.unique(np.stack([prim, el.cluster], 1), axis=0)
    merged = np.bincount(pairs[:, 0], minlength=n_p) < np.bincount(prim, minlength=n_p)
    baked = np.array([p.bake for p in scene.prims], bool)
    return np.flatnonzero(all_whole & merged & baked & (np.bincount(prim, minlength=n_p) > 0))


def cluster_output(scene: Scene, el: mesh.Elements, rows: np.ndarray, values: np.ndarray,
                   stderr: np.ndarray, extra: dict, interpolation: str) -> PrimOutput:
    """The output of one prim of face clusters on its own topology.

    ``rows`` (k,) are its elements (whole faces), ``values``/``stderr`` (E, 3) per element
    (each face holding its cluster's value). ``vertex``: each source point takes the
    area-weighted mean of the clusters of its incident faces (a partition of unity,
    :func:`usdrad.mesh.clusters.vertex_weights`), its standard error from the clusters'
    (independent) errors; ``uniform``: each source face the area-weighted mean of its
    patches. Arrays cover points (faces) ``0..max``; the writer pads them to the source's."""
    p = int(scene.prim[el.patch[rows[0]]])
    info = scene.prims[p]
    sub = el.take(rows)
    cid = mesh.clusters.compact(sub.cluster)
    first = np.unique(cid, return_index=True)[1]
    if interpolation == "vertex":
        pts = scene.points[sub.patch]
        w = mesh.clusters.vertex_weights(scene, sub, cid, int(pts.max()) + 1,
                                         np.arange(len(sub)))
    else:
        face = scene.face[sub.patch].astype(np.int64)
        area = mesh.clusters.face_areas(scene, sub)
        w = sp.csr_matrix((area, (face, cid)), shape=(int(face.max()) + 1, first.size))
        tot = np.asarray(w.sum(axis=1)).ravel()
        w = sp.diags(np.where(tot > 0, 1.0 / np.where(tot > 0, tot, 1.0), 0.0)) @ w
    w2 = w.multiply(w).tocsr()

    def spread(v):
        return w @ v[rows][first]

    def spread_err(e):
        return np.sqrt(w2 @ (e[rows][first] ** 2))

    ex = {}
    for k, (v, _) in extra.items():
        if not info.textured and k in IRRADIANCE:
            continue
        ex[k] = (spread_err(v) if k.endswith("stderr") else spread(v), interpolation)
    empty = np.zeros(0, np.int64)
    return PrimOutput(
        path=info.path, instance_root=info.instance_root, points=np.zeros((0, 3)),
        counts=empty, indices=empty, radiosity=spread(values), stderr=spread_err(stderr),
        interpolation=interpolation, source_face=empty, point_weights=(empty, empty),
        corner_weights=(empty, empty), extra=ex, prim_index=p, own_topology=True)


def _ranges(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Concatenation of ``arange(a[i], b[i])``, vectorised."""
    lens = b - a
    out = np.repeat(a - np.concatenate([[0], np.cumsum(lens)[:-1]]), lens)
    return out + np.arange(int(lens.sum()))


def _vt_array(type_name, arr):
    """A Vt array of the primvar's own type from numpy, or None if there is no such bridge."""
    cls = type_name.type.pythonClass
    if cls is None or not hasattr(cls, "FromNumpy"):
        return None
    try:
        return cls.FromNumpy(np.ascontiguousarray(arr))
    except Exception:  # noqa: BLE001 - a type without a numpy bridge is blocked instead
        return None


#: UsdSkel's influences: resampled together (:func:`usdrad.writer.resample.skin`).
_SKIN = ("skel:jointIndices", "skel:jointWeights")


def _resample(scene: Scene, src_mesh, out: PrimOutput, prim, time):
    """Re-author (or block) every source primvar and per-point attribute on the new topology.

    Each of a primvar's ``elementSize`` values is resampled as a channel of its own; a
    primvar whose array does not fit its interpolation and element size is blocked (the
    reader has warned)."""
    counts = np.array(src_mesh.GetFaceVertexCountsAttr().Get(time) or [], np.int64)
    indices = np.array(src_mesh.GetFaceVertexIndicesAttr().Get(time) or [], np.int64)
    n_points = len(src_mesh.GetPointsAttr().Get(time) or [])
    start = np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.int64)
    api = UsdGeom.PrimvarsAPI(src_mesh.GetPrim())
    dst_api = UsdGeom.PrimvarsAPI(prim)
    ours = {"radiosity", "radiosity:stderr", "radiosity:coeffs", "radiosity:coeffs:stderr",
            "radiosity:back", "radiosity:back:stderr", "usdrad:sourceFace", *IRRADIANCE,
            *IRRADIANCE_BACK}
    cache: dict = {}

    def matrix(interp):
        if interp not in cache:
            pp, puv = out.point_weights
            if interp == UsdGeom.Tokens.vertex:
                cache[interp] = point_matrix(scene, out.prim_index, pp, puv, start, counts,
                                             indices, n_points)
            elif interp == UsdGeom.Tokens.varying:
                f2p = fv_to_points(indices, n_points)
                cache[interp] = (corner_matrix(scene, pp, puv, start, counts, indices.size)
                                 @ f2p).tocsr()
            else:
                cp, cuv = out.corner_weights
                cache[interp] = corner_matrix(scene, cp, cuv, start, counts, indices.size)
        return cache[interp]

    expected = {UsdGeom.Tokens.vertex: n_points, UsdGeom.Tokens.varying: n_points,
                UsdGeom.Tokens.faceVarying: indices.size, UsdGeom.Tokens.uniform: counts.size}

    def elements(val, interp, k):
        """The values as (count, k, ...) rows, or None when they do not fit."""
        a = np.asarray(val)
        if a.dtype.kind not in "fiu" or a.ndim == 0 or interp not in expected:
            return None
        if len(a) % k or len(a) // k != expected[interp]:
            return None
        return a.reshape((len(a) // k, k) + a.shape[1:])

    def resampled(rows, interp):
        if interp == UsdGeom.Tokens.uniform:
            return rows[out.source_face]
        return blend(rows, matrix(interp))

    info = scene.prims[out.prim_index] if out.prim_index >= 0 else None
    fvar_mode = (info.settings.get("subdivision") or {}).get(
        "faceVaryingLinearInterpolation") if info is not None else None

    def face_varying(pv, rows):
        """A subdivision mesh's face-varying data as OpenSubdiv interpolates them (None:
        linear, as the other layouts)."""
        if fvar_mode in (None, "all"):
            return None
        ids = np.asarray(pv.GetIndices(time), np.int64) if pv.IsIndexed() else \
            weld_fvar(indices, rows)
        if ids.size != indices.size:
            return None
        cp, cuv = out.corner_weights
        w = fvar_matrix(scene, out.prim_index, cp, cuv, counts, indices, ids, fvar_mode)
        if w is None:
            return None
        first = np.full(int(ids.max(initial=-1)) + 1, -1, np.int64)
        first[ids[::-1]] = np.arange(ids.size)[::-1]
        return blend(rows[first], w)

    skin_src = {}
    for pv in api.GetPrimvars():
        name = pv.GetPrimvarName()
        if name in ours or not pv.HasAuthoredValue():
            continue
        interp = pv.GetInterpolation()
        if interp == UsdGeom.Tokens.constant:
            continue
        k = max(int(pv.GetElementSize()), 1)
        dst = dst_api.CreatePrimvar(name, pv.GetTypeName(), interp)
        if pv.IsIndexed():
            dst.BlockIndices()
        rows = elements(pv.ComputeFlattened(time), interp, k)
        if name in _SKIN and rows is not None:
            skin_src[name] = (dst, rows, interp, k)
            continue
        got = None
        if rows is not None and interp == UsdGeom.Tokens.faceVarying:
            got = face_varying(pv, rows)
        if got is None and rows is not None:
            got = resampled(rows, interp)
        arr = _vt_array(pv.GetTypeName(), got.reshape((-1,) + got.shape[2:])) \
            if got is not None else None
        if arr is None:
            dst.GetAttr().Block()
        else:
            dst.GetAttr().Set(arr)
            if k > 1:
                dst.SetElementSize(k)
    _resample_skin(skin_src, matrix)
    if out.normals is not None:
        # curved surfaces: normals of the limit (exact) surface, whatever the source had
        dst = UsdGeom.Mesh(prim).CreateNormalsAttr()
        dst.Set(_vt_array(Sdf.ValueTypeNames.Normal3fArray, out.normals.astype(np.float32)))
        UsdGeom.Mesh(prim).SetNormalsInterpolation(UsdGeom.Tokens.vertex)
        _block_normal_primvar(api, dst_api)
    else:
        normals = src_mesh.GetNormalsAttr()
        if normals.HasAuthoredValue():
            ninterp = src_mesh.GetNormalsInterpolation()
            rows = elements(normals.Get(time), ninterp, 1)
            got = resampled(rows, ninterp)[:, 0] if rows is not None else None
            dst = UsdGeom.Mesh(prim).CreateNormalsAttr()
            if got is None:
                dst.Block()
            else:
                n = np.asarray(got, np.float64)
                n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-30)
                dst.Set(_vt_array(Sdf.ValueTypeNames.Normal3fArray, n.astype(np.float32)))
    for name in _PER_POINT:
        a = src_mesh.GetPrim().GetAttribute(name)
        if a and a.HasAuthoredValue():
            prim.GetAttribute(name).Block()


def _block_normal_primvar(api, dst_api) -> None:
    """``primvars:normals`` wins over ``normals``: block a source one under authored limit
    normals."""
    pv = api.GetPrimvar("normals")
    if pv and pv.HasAuthoredValue():
        dst_api.GetPrimvar("normals").GetAttr().Block()


def _resample_skin(found: dict, matrix) -> None:
    """Joint influences resampled together so that weights stay normalised."""
    if set(found) != set(_SKIN):
        for dst, *_ in found.values():   # one without the other: blocked
            dst.GetAttr().Block()
        return
    (di, ri, ii, ki), (dw, rw, iw, kw) = found[_SKIN[0]], found[_SKIN[1]]
    if ii != iw or ki != kw or ii == UsdGeom.Tokens.uniform:
        di.GetAttr().Block()
        dw.GetAttr().Block()
        return
    idx, wts = skin(ri.reshape(len(ri), -1), rw.reshape(len(rw), -1), matrix(ii))
    di.GetAttr().Set(Vt.IntArray.FromNumpy(np.ascontiguousarray(idx.ravel(), np.int32)))
    dw.GetAttr().Set(Vt.FloatArray.FromNumpy(np.ascontiguousarray(wts.ravel(), np.float32)))
    di.SetElementSize(ki)
    dw.SetElementSize(kw)


def write_bake(source: str, output: str, scene: Scene, outputs, provenance: dict,
               time: float | None = None, preview: bool = False, check=None,
               warnings: list[str] | None = None) -> list[str]:
    """Author the delta layer and move it into place atomically.

    ``check(tmp_path)`` runs on the finished temporary file before the rename and may raise
    to abandon the write (the previous output, if any, stays). ``warnings`` receives what
    the preview variant has to say. Returns the prim paths written.
    """
    outputs = list(outputs)
    src_layer, src_stage, bake_layer = _base_layer(
        source, scene, [o.path for o in outputs], [o.instance_root for o in outputs],
        os.path.splitext(output)[1])
    tc = Usd.TimeCode.Default() if time is None else Usd.TimeCode(time)
    # Big arrays go in as Sdf specs in one change block: no recomposition per attribute.
    with Sdf.ChangeBlock():
        for out in outputs:
            _author_topology(bake_layer, src_stage, out, tc)
    # Resampling reads the composed result through the Usd API, outside the change block.
    stage = Usd.Stage.Open(src_layer, bake_layer)
    stage.SetEditTarget(Usd.EditTarget(bake_layer))
    written = []
    for out in outputs:
        if not out.own_topology:   # the source's own topology keeps its own primvars
            src_prim = src_stage.GetPrimAtPath(out.path)
            _resample(scene, UsdGeom.Mesh(src_prim), out, stage.GetPrimAtPath(out.path), tc)
        written.append(out.path)
    if preview:
        author_preview(stage, bake_layer, written, warnings)
    _copy_metadata(src_layer, src_stage, bake_layer)
    data = dict(bake_layer.customLayerData)
    data["usdrad"] = _plain(provenance)
    bake_layer.customLayerData = data
    _export_atomically(bake_layer, output, check)
    return written


def _base_layer(source: str, scene: Scene, paths, roots, ext: str = ".usda"):
    """``(src_layer, src_stage, bake_layer)``: the bake layer before any primvar, holding the
    expanded instancers' prims and ``instanceable = false`` on the instances ``roots`` and on
    every instance above a prim in ``paths`` (an instance proxy cannot be edited: nested
    instances and instanceable prototypes of expanded instancers too); ``src_stage`` composes
    the source with the expanded prims and ``roots`` de-instanced."""
    src_layer = Sdf.Layer.FindOrOpen(source)
    expanded = _expansion_layer(scene)
    roots = set(r for r in roots if r)
    if roots:
        expanded = expanded or Sdf.Layer.CreateAnonymous("expand.usda")
        with Sdf.ChangeBlock():
            for root in roots:
                Sdf.CreatePrimInLayer(expanded, root).instanceable = False
    # expanded instancers are new prims: read them through the expansion layer too
    src_stage = Usd.Stage.Open(src_layer, expanded) if expanded else Usd.Stage.Open(src_layer)
    bake_layer = Sdf.Layer.CreateAnonymous("bake" + ext)
    if expanded:
        bake_layer.TransferContent(expanded)
    for path in paths:
        prim = src_stage.GetPrimAtPath(path)
        # every instance on the way up, nested ones and instanceable prototypes included
        while prim and prim.IsInstanceProxy():
            prim = prim.GetParent()
            if prim.IsInstance():
                roots.add(str(prim.GetPath()))
    with Sdf.ChangeBlock():
        for root in sorted(roots):
            Sdf.CreatePrimInLayer(bake_layer, root).instanceable = False
    return src_layer, src_stage, bake_layer


def check_writable(source: str, scene: Scene) -> None:
    """Raise :class:`UsdradError` before a ray is traced when a baked prim could not be
    authored (it would still be an instance proxy, or would not exist, in the composed
    bake): only for scenes with instance proxies or expanded instancers."""
    baked = [p for p in scene.prims if p.bake]
    if not any(p.instance_root or "expand" in p.settings for p in baked):
        return
    src_layer, _, bake_layer = _base_layer(source, scene, [p.path for p in baked],
                                           [p.instance_root for p in baked])
    stage = Usd.Stage.Open(src_layer, bake_layer)
    for p in baked:
        prim = stage.GetPrimAtPath(p.path)
        if not prim or prim.IsInstanceProxy():
            raise UsdradError(
                "cannot write the bake here: the prim " + (
                    "stays an instance proxy after de-instancing (authoring to an instance "
                    "proxy is not allowed)" if prim else "does not compose in the bake layer")
                + "; nothing baked", file=source, prim=p.path)


def _expansion_layer(scene: Scene):
    """Prims that replace PointInstancer instances (``--expand-instancers``), or None.

    Each expanded instance is a ``def`` referencing its prototype (so materials, subsets and
    primvars come along) with the instance transform; they sit under a sibling of the
    instancer that carries the instancer's world transform relative to their parent (no
    ``!resetXformStack!``), and the instancer is hidden."""
    expand = [p.settings["expand"] for p in scene.prims if p.bake and "expand" in p.settings]
    if not expand:
        return None
    t = Sdf.ValueTypeNames
    layer = Sdf.Layer.CreateAnonymous("expand.usda")

    def xform(spec, m):
        # relative to the parent, never !resetXformStack! (Blender 5.0 ignores it)
        _spec_attr(spec, "xformOp:transform", t.Matrix4d, Gf.Matrix4d(np.asarray(m).tolist()))
        _spec_attr(spec, "xformOpOrder", t.TokenArray, ["xformOp:transform"], uniform=True)

    with Sdf.ChangeBlock():
        for e in expand:
            if layer.GetPrimAtPath(e["instance"]):
                continue
            if not layer.GetPrimAtPath(e["container"]):
                spec = Sdf.CreatePrimInLayer(layer, e["container"])
                spec.specifier, spec.typeName = Sdf.SpecifierDef, "Xform"
                xform(spec, e["instancer_xform"])
                pi = Sdf.CreatePrimInLayer(layer, e["instancer"])
                _spec_attr(pi, "visibility", t.Token, UsdGeom.Tokens.invisible)
            spec = Sdf.CreatePrimInLayer(layer, e["instance"])
            spec.specifier = Sdf.SpecifierDef
            if not e.get("xformable", True):   # a typeless or Scope root would drop the xform
                spec.typeName = "Xform"
            spec.referenceList.Prepend(Sdf.Reference(primPath=e["prototype"]))
            xform(spec, e["xform"])
    return layer


def _spec_attr(spec, name, type_name, value, interpolation=None, uniform=False,
               element_size=None):
    var = Sdf.VariabilityUniform if uniform else Sdf.VariabilityVarying
    attr = spec.attributes.get(name) or Sdf.AttributeSpec(spec, name, type_name, var)
    attr.default = value
    if interpolation:
        attr.SetInfo("interpolation", interpolation)
    if element_size and element_size > 1:
        attr.SetInfo("elementSize", int(element_size))
    return attr


def _author_topology(layer, src_stage, out: PrimOutput, tc) -> None:
    """Refined topology, radiosity primvars, cleared topology arrays and remapped subsets
    (face clusters on the source's topology: the primvars alone, :func:`_author_primvars`)."""
    t = Sdf.ValueTypeNames
    spec = Sdf.CreatePrimInLayer(layer, out.path)
    src = src_stage.GetPrimAtPath(out.path)
    if out.own_topology:
        _author_primvars(spec, _padded(out, UsdGeom.Mesh(src), tc))
        return
    if src and src.GetTypeName() in IMPLICIT_TYPES:
        # a stronger def Mesh wins the prim's type: the implicit prim becomes its mesh
        spec.specifier, spec.typeName = Sdf.SpecifierDef, "Mesh"
    pts = out.points.astype(np.float32)
    _spec_attr(spec, "points", t.Point3fArray, Vt.Vec3fArray.FromNumpy(pts))
    _spec_attr(spec, "faceVertexCounts", t.IntArray,
               Vt.IntArray.FromNumpy(out.counts.astype(np.int32)))
    _spec_attr(spec, "faceVertexIndices", t.IntArray,
               Vt.IntArray.FromNumpy(out.indices.astype(np.int32)))
    _spec_attr(spec, "extent", t.Float3Array, Vt.Vec3fArray(
        [Gf.Vec3f(*pts.min(0).tolist()), Gf.Vec3f(*pts.max(0).tolist())]))
    _spec_attr(spec, "subdivisionScheme", t.Token, UsdGeom.Tokens.none, uniform=True)
    for name in _TOPOLOGY_ARRAYS:
        a = src.GetAttribute(name) if src else None
        if a and a.HasAuthoredValue():
            _spec_attr(spec, name, a.GetTypeName(), a.GetTypeName().type.pythonClass())
    _author_primvars(spec, out, source_face=True)
    if src:
        for subset in UsdGeom.Subset.GetAllGeomSubsets(UsdGeom.Mesh(src)):
            old = np.array(subset.GetIndicesAttr().Get(tc) or [], np.int64)
            new = np.flatnonzero(np.isin(out.source_face, old)).astype(np.int32)
            sub = Sdf.CreatePrimInLayer(layer, subset.GetPath())
            _spec_attr(sub, "indices", t.IntArray, Vt.IntArray.FromNumpy(new))


def _padded(out: PrimOutput, src_mesh, tc) -> PrimOutput:
    """A cluster output's arrays padded with zeros to the source's point (vertex) or face
    (uniform) count: points no face uses, faces the reader skipped (degenerate)."""
    if out.interpolation == "vertex":
        n = len(src_mesh.GetPointsAttr().Get(tc) or [])
    else:
        n = len(src_mesh.GetFaceVertexCountsAttr().Get(tc) or [])

    def pad(a):
        a = np.asarray(a, np.float64)
        if a.shape[0] >= n:
            return a[:n] if a.shape[0] > n else a
        return np.concatenate([a, np.zeros((n - a.shape[0],) + a.shape[1:])])

    new = PrimOutput(**{**out.__dict__})
    new.radiosity, new.stderr = pad(out.radiosity), pad(out.stderr)
    new.extra = {k: (pad(v), i) for k, (v, i) in out.extra.items()}
    if out.back is not None:
        new.back = (pad(out.back[0]), pad(out.back[1]))
    new.back_extra = {k: (pad(v), i) for k, (v, i) in (out.back_extra or {}).items()}
    return new


def _author_primvars(spec, out: PrimOutput, source_face: bool = False) -> None:
    """``primvars:radiosity`` (+ stderr, back, ``usdrad:sourceFace`` with ``source_face``,
    irradiance and further primvars) of ``out``."""
    t = Sdf.ValueTypeNames
    rad = Vt.Vec3fArray.FromNumpy(out.radiosity.astype(np.float32))
    err = Vt.Vec3fArray.FromNumpy(np.nan_to_num(out.stderr, posinf=3e38).astype(np.float32))
    _spec_attr(spec, "primvars:radiosity", t.Color3fArray, rad, out.interpolation)
    _spec_attr(spec, "primvars:radiosity:stderr", t.Color3fArray, err, out.interpolation)
    if out.back is not None:
        b_rad, b_err = out.back
        _spec_attr(spec, "primvars:radiosity:back", t.Color3fArray,
                   Vt.Vec3fArray.FromNumpy(b_rad.astype(np.float32)), out.interpolation)
        _spec_attr(spec, "primvars:radiosity:back:stderr", t.Color3fArray,
                   Vt.Vec3fArray.FromNumpy(np.nan_to_num(b_err, posinf=3e38).astype(np.float32)),
                   out.interpolation)
    if source_face:
        _spec_attr(spec, "primvars:usdrad:sourceFace", t.IntArray,
                   Vt.IntArray.FromNumpy(out.source_face.astype(np.int32)), "uniform")
    for name, (vals, interp) in [*out.extra.items(), *(out.back_extra or {}).items()]:
        if name in IRRADIANCE or name in IRRADIANCE_BACK or name.startswith(PER_LIGHT):
            arr = np.nan_to_num(np.asarray(vals, np.float64), posinf=3e38).astype(np.float32)
            _spec_attr(spec, f"primvars:{name}", t.Color3fArray, Vt.Vec3fArray.FromNumpy(arr),
                       interp)
            continue
        vals = np.ascontiguousarray(vals, np.float32)
        _spec_attr(spec, f"primvars:{name}", t.FloatArray, Vt.FloatArray.FromNumpy(vals.ravel()),
                   interp, element_size=int(np.prod(vals.shape[1:])) if vals.ndim > 1 else 1)


def _copy_metadata(src_layer, src_stage, bake_layer):
    bake_layer.pseudoRoot.SetInfo("upAxis", UsdGeom.GetStageUpAxis(src_stage))
    bake_layer.pseudoRoot.SetInfo("metersPerUnit", UsdGeom.GetStageMetersPerUnit(src_stage))
    if src_layer.defaultPrim:
        bake_layer.defaultPrim = src_layer.defaultPrim
    for key in ("startTimeCode", "endTimeCode", "timeCodesPerSecond", "framesPerSecond"):
        if src_layer.pseudoRoot.HasInfo(key):
            bake_layer.pseudoRoot.SetInfo(key, src_layer.pseudoRoot.GetInfo(key))


def _plain(d):
    """Provenance as USD dictionary values (no numpy scalars, no None, no NaN)."""
    out = {}
    for k, v in d.items():
        if v is None:
            continue
        if isinstance(v, dict):
            out[k] = _plain(v)
        elif isinstance(v, (np.integer, bool)):
            out[k] = int(v) if not isinstance(v, bool) else v
        elif isinstance(v, (np.floating, float)):
            if np.isfinite(v):      # NaN and inf are never recorded: readers take them as data
                out[k] = float(v)
        elif isinstance(v, (list, tuple)):
            out[k] = [str(x) for x in v]
        else:
            out[k] = v if isinstance(v, (int, str)) else str(v)
    return out


def check_output_dir(output: str) -> str:
    """The output's directory, or UsdradError when the output cannot be written there
    (:func:`usdrad.files.check_output`)."""
    return files.check_output(output)


def _export_atomically(layer, output: str, check=None) -> None:
    check_output_dir(output)
    with files.Outputs() as outs:
        tmp = outs.temporary(output)
        raise_if_interrupted()
        try:
            ok = layer.Export(tmp)
        except Exception:  # noqa: BLE001 - Tf.ErrorException from a full or read-only disk
            ok = False
        if not ok:
            raise UsdradError("could not write the layer", file=output)
        if check is not None:
            check(tmp)
        outs.commit()


#: The atomic export (a checked temporary file beside ``output``, renamed) for other writers.
export_atomically = _export_atomically
