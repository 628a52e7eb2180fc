"""Display meshes: the baked polygons in world space and the field each pixel evaluates.

A :class:`DisplayMesh` comes from a bake layer (:func:`from_layer`: as its interpolation
says, ``legendre:K`` bakes from their per-face coefficients), from a uniform bake's textured
prims at texel resolution (:func:`textured_from_layer`), from a field in memory
(:func:`from_field`) or from a bake projected onto a coarser level (:func:`coarsened`).
Every face gets its reference frame (:func:`face_frames`), so that the field is evaluated
at each pixel's exact (s, t) as the basis defines it.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from .. import bakelayer, mesh
from ..bases import legendre
from ..bases.field import nodal_field
from ..bases.transfer import MeshField, project_reference, transfer
from ..errors import UsdradError
from ..scene import QUAD
from ..texture import BF_THRESHOLD, patch_st
from ..usd.read import read_stage


@dataclass
class Frames:
    """Reference frame of every polygon of a mesh.

    Attributes
    ----------
    start : (F,) int64
        Offset of each face's first face-vertex.
    corners : (F, 4) int64
        Face-vertex slot (0-based within the face) of corners 0..3; -1 where absent.
    n_corners : (F,) int64
        3 (triangle), 4 (quad), anything else: no (s, t) frame.
    st : (K, 2) float64
        Reference coordinates of every face-vertex in its face's frame.
    """

    start: np.ndarray
    corners: np.ndarray
    n_corners: np.ndarray
    st: np.ndarray


# (start, direction) of each edge of the reference square and triangle in (s, t)
_QUAD_EDGES = (np.array([[0, 0], [1, 0], [1, 1], [0, 1]], float),
               np.array([[1, 0], [0, 1], [-1, 0], [0, -1]], float))
_TRI_EDGES = (np.array([[0, 0], [1, 0], [0, 1]], float),
              np.array([[1, 0], [-1, 1], [0, -1]], float))


def face_frames(points: np.ndarray, counts: np.ndarray, indices: np.ndarray) -> Frames:
    """Find the geometric corners of each face and place every face-vertex in (s, t).

    A face-vertex is a corner where the boundary turns; the others (T-junction points of a
    refined mesh) lie on an edge between two corners, at the fraction of its length they
    sit at. Corner 0 is the first corner in face order, so a face written by usdrad gets
    the element's own reference frame.

    Parameters
    ----------
    points : (n, 3) float64
    counts : (F,) int64
    indices : (K,) int64
    """
    counts = np.asarray(counts, np.int64)
    f = counts.size
    start = np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.int64)
    face = np.repeat(np.arange(f), counts)
    local = np.arange(indices.size) - start[face]
    c = counts[face]
    prev = start[face] + (local - 1) % c
    nxt = start[face] + (local + 1) % c
    p = points[indices]
    e_in = p - p[prev]
    e_out = p[nxt] - p
    cross = np.linalg.norm(np.cross(e_in, e_out), axis=1)
    scale = np.linalg.norm(e_in, axis=1) * np.linalg.norm(e_out, axis=1)
    is_corner = cross > 1e-6 * np.maximum(scale, 1e-300)
    n_corners = np.bincount(face, weights=is_corner, minlength=f).astype(np.int64)
    cum = np.cumsum(is_corner)
    before = np.concatenate([[0], cum])[start]
    rank = cum - before[face] - 1
    framed = np.isin(n_corners, (3, 4))
    nc = np.maximum(n_corners[face], 1)
    edge = rank % nc
    corners = np.full((f, 4), -1, np.int64)
    sel = is_corner & framed[face]
    corners[face[sel], rank[sel]] = local[sel]
    st = np.zeros((indices.size, 2))
    ok = framed[face]
    a_slot = corners[face, np.minimum(edge, 3)]
    b_slot = corners[face, np.where(edge + 1 >= nc, 0, np.minimum(edge + 1, 3))]
    a = p[np.where(ok, start[face] + a_slot, 0)]
    b = p[np.where(ok, start[face] + b_slot, 0)]
    lam = np.linalg.norm(p - a, axis=1) / np.maximum(np.linalg.norm(b - a, axis=1), 1e-300)
    lam = np.clip(lam, 0.0, 1.0)
    quad = n_corners[face] == 4
    e = np.minimum(edge, 3)
    origin = np.where(quad[:, None], _QUAD_EDGES[0][e], _TRI_EDGES[0][np.minimum(e, 2)])
    step = np.where(quad[:, None], _QUAD_EDGES[1][e], _TRI_EDGES[1][np.minimum(e, 2)])
    st[ok] = (origin + lam[:, None] * step)[ok]
    return Frames(start, corners, n_corners, st)


def fan(counts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Fan triangulation of convex polygons.

    Returns
    -------
    tris : (T, 3) int64
        Global face-vertex slots of each triangle.
    tri_face : (T,) int64
    """
    counts = np.asarray(counts, np.int64)
    start = np.concatenate([[0], np.cumsum(counts)[:-1]])
    k = np.maximum(counts - 2, 0)
    tri_face = np.repeat(np.arange(counts.size), k)
    i = np.arange(int(k.sum())) - np.repeat(np.cumsum(k) - k, k) + 1
    s = start[tri_face]
    return np.stack([s, s + i, s + i + 1], 1), tri_face


@dataclass
class DisplayMesh:
    """Polygons in world space and the field to show on them.

    Attributes
    ----------
    points : (n, 3) float64
    counts : (F,) int64
    indices : (K,) int64
    evaluate : callable
        ``evaluate(face (m,), st (m, 2), slots (m, 3), bary (m, 3)) -> (m, 3)`` radiosity:
        ``slots``/``bary`` are the pixel's fan triangle (global face-vertex slots) and its
        barycentric coordinates, for faces without an (s, t) frame.
    label : str
    settings : dict
        What made the field (bake settings), for image metadata.
    """

    points: np.ndarray
    counts: np.ndarray
    indices: np.ndarray
    evaluate: Callable
    label: str = ""
    settings: dict = field(default_factory=dict)
    frames: Frames | None = None
    #: (F,) bool: faces drawn flat and marked (PointInstancer instances that were not baked)
    flat: np.ndarray | None = None
    #: the back sides of double-sided faces: ``back_evaluate`` as ``evaluate``, for the faces
    #: where ``back`` (F,) is true and the camera sees their back
    back_evaluate: Callable | None = None
    back: np.ndarray | None = None
    #: cut-out texels: ``cutout(face, st)`` (n,) bool is true where the pixel's texel is
    #: transparent; only faces where ``cut_faces`` (F,) is true can be
    cut_faces: np.ndarray | None = None
    cutout: Callable | None = None

    def __post_init__(self):
        if self.frames is None:
            self.frames = face_frames(self.points, self.counts, self.indices)


def _corner_evaluator(values: np.ndarray, per: str, indices: np.ndarray, frames: Frames):
    """Bilinear/linear interpolation of per-vertex (``per='vertex'``) or per-face-corner
    (``'faceVarying'``) values, exact in each face's (s, t) frame."""

    def ev(face, st, slots, bary):
        def at(slot):
            return values[indices[slot]] if per == "vertex" else values[slot]

        out = np.einsum("mk,mkc->mc", bary, at(slots))
        framed = np.isin(frames.n_corners[face], (3, 4))
        if np.any(framed):
            f = face[framed]
            quad = frames.n_corners[f] == 4
            s, t = st[framed, 0], st[framed, 1]
            w = np.where(quad[:, None],
                         np.stack([(1 - s) * (1 - t), s * (1 - t), s * t, (1 - s) * t], 1),
                         np.stack([1 - s - t, s, t, np.zeros_like(s)], 1))
            cs = frames.corners[f]
            slot = frames.start[f][:, None] + np.maximum(cs, 0)
            vals = at(slot) * (cs >= 0)[..., None]
            out[framed] = np.einsum("mk,mkc->mc", w, vals)
        return out

    return ev


def _layer_values(prim, file: str | None = None) -> tuple[np.ndarray, str]:
    """(values, interpolation) of a baked prim, checked against its topology."""
    n, f, k = len(prim.points), len(prim.counts), len(prim.indices)
    want = {"uniform": f, "vertex": n, "varying": n, "faceVarying": k, "constant": 1}
    interp = prim.interpolation
    if interp not in want or len(prim.radiosity) != want[interp]:
        raise UsdradError(f"primvars:radiosity has {len(prim.radiosity)} values, which does not "
                          f"fit {interp} interpolation ({f} faces, {n} points)",
                          file=file, prim=prim.path)
    return prim.radiosity, interp


def _legendre_degree(basis) -> int | None:
    name, _, arg = str(basis or "").partition(":")
    return int(arg) if name == "legendre" and arg.isdigit() else None


def from_layer(layer) -> DisplayMesh:
    """Every visible mesh of a composed bake (:class:`~usdrad.bakelayer.BakeLayer`) as one
    display mesh; meshes the bake did not write show black.

    ``legendre:K`` bakes are drawn from their per-face coefficients
    (``primvars:radiosity:coeffs``), so the polynomial shows inside every face; every other
    layout from ``primvars:radiosity`` as its interpolation says.
    """
    pts, counts, idx, vals, coeffs, backs, has_back, flat = [], [], [], [], [], [], [], []
    offset = 0
    degree = _legendre_degree(layer.settings.get("basis"))
    for prim in layer.prims:
        n, f, k = len(prim.points), len(prim.counts), len(prim.indices)
        pts.append(prim.points)
        counts.append(prim.counts)
        idx.append(prim.indices + offset)
        offset += n
        flat.append(np.full(f, prim.instance_of is not None))
        back = prim.primvars.get("radiosity:back")
        back_values = back[0].reshape(-1, 3) if back is not None and back[0].size % 3 == 0 \
            else None
        if back_values is not None and prim.radiosity is not None and \
                back_values.shape == prim.radiosity.shape and back[1] == prim.interpolation:
            backs.append(_corner_values(back_values, back[1], prim))
            has_back.append(np.ones(f, bool))
        else:
            backs.append(None)
            has_back.append(np.zeros(f, bool))
        c = prim.primvars.get("radiosity:coeffs") if degree is not None else None
        if c is not None and c[1] == "uniform" and len(c[0]) == f and c[0].shape[1] % 3 == 0:
            coeffs.append(c[0].reshape(f, -1, 3))
        else:
            coeffs.append(None)
        if prim.radiosity is None:
            vals.append(np.zeros((k, 3)))
            continue
        v, interp = _layer_values(prim, layer.path)
        vals.append(_corner_values(v, interp, prim))
    # every layout is brought to one value per face corner; uniform faces have equal corners
    points = np.concatenate(pts)
    counts_all = np.concatenate(counts)
    indices = np.concatenate(idx)
    frames = face_frames(points, counts_all, indices)
    ev = _corner_evaluator(np.concatenate(vals), "faceVarying", indices, frames)
    if any(c is not None for c in coeffs):
        ev = _legendre_evaluator(ev, coeffs, counts, frames, degree,
                                 bool(layer.settings.get("clamp", False)))
    back_ev, back = None, None
    if any(b is not None for b in backs):
        corner = [b if b is not None else v for b, v in zip(backs, vals)]
        back_ev = _corner_evaluator(np.concatenate(corner), "faceVarying", indices, frames)
        back = np.concatenate(has_back)
    return DisplayMesh(points, counts_all, indices, ev, layer.label(), dict(layer.settings),
                       frames, flat=np.concatenate(flat), back_evaluate=back_ev, back=back)


def _corner_values(v: np.ndarray, interp: str, prim) -> np.ndarray:
    """Values of any layout as one per face corner (uniform faces have equal corners)."""
    k = len(prim.indices)
    if interp == "uniform":
        return np.repeat(v, prim.counts, axis=0)
    if interp in ("vertex", "varying"):
        return v[prim.indices]
    if interp == "constant":
        return np.repeat(v, k, axis=0)
    return v


def _legendre_evaluator(fallback, coeffs, counts, frames: Frames, degree: int, clamp: bool):
    """Per-face polynomial evaluation where coefficients exist, ``fallback`` elsewhere."""
    m = legendre.n_functions(degree)
    total = int(sum(len(c) for c in counts))
    table = np.zeros((total, m, 3))
    has = np.zeros(total, bool)
    at = 0
    for c, cnt in zip(coeffs, counts):
        if c is not None and c.shape[1] == m:
            table[at:at + len(cnt)] = c
            has[at:at + len(cnt)] = True
        at += len(cnt)
    has &= np.isin(frames.n_corners, (3, 4))

    def ev(face, st, slots, bary):
        out = fallback(face, st, slots, bary)
        sel = has[face]
        if np.any(sel):
            f = face[sel]
            phi = legendre.values(frames.n_corners[f] == 4, st[sel][:, None, :], degree)[:, 0]
            v = np.einsum("na,nac->nc", phi, table[f])
            out[sel] = np.maximum(v, 0.0) if clamp else v
        return out

    return ev


def textured_from_layer(layer) -> DisplayMesh | None:
    """A uniform bake whose textured prims carry ``primvars:irradiance``, drawn at texel
    resolution: ``B = E(x) + rho(x) * irradiance`` per pixel, with ``rho`` and ``E`` looked
    up in the source's textures at the pixel's st; the back of a double-sided prim from its
    own values (``E + rho * irradiance:back`` where the back is textured, else
    ``radiosity:back``); cut-out texels (opacity below ``opacityThreshold``) transparent.
    None when the layer has no irradiance or is not a uniform bake
    (:func:`~usdrad.bakelayer.field_from_layer`)."""
    if not any("irradiance" in p.primvars for p in layer.baked):
        return None
    scene = read_stage(layer.source, time=layer.time)
    if not scene.textured:
        return None
    try:
        el, vt, fld = bakelayer.field_from_layer(layer, scene)
    except UsdradError:
        return None
    irr = bakelayer.irradiance_from_layer(layer, scene, el, vt)
    if irr is None:
        return None
    quad = scene.kind == QUAD

    def nodal(a):
        return nodal_field(np.nan_to_num(a), np.zeros_like(a), fld.interpolation), \
            ~np.isnan(a).any(axis=1)

    def texel_st(face, st):
        uv = mesh.element_uv(el.take(face), st[:, None, :])[:, 0]
        return patch_st(quad, scene.st, el.patch[face], uv)

    def textured(face, st, base, irradiance):
        """``base`` (n, 3) where no texture or irradiance holds, else E + rho * irradiance."""
        g, has = irradiance
        out = base
        patch = el.patch[face]
        rows = np.flatnonzero((scene.texture[patch, 0] >= 0) &
                              (has[face] if fld.interpolation == "uniform" else True))
        if rows.size:
            f, p = face[rows], patch[rows]
            tst = texel_st(f, st[rows])
            rho = scene.textures.lookup(scene.texture[p, 0], tst)
            emit = scene.emission[p].copy()
            te = scene.texture[p, 1] >= 0
            if np.any(te):
                emit[te] = scene.textures.lookup(scene.texture[p[te], 1], tst[te])
            out[rows] = emit + rho * g.evaluate(scene, el, vt, f, st[rows])
        return out

    front = nodal(irr)

    def ev(face, st, slots, bary):
        out = np.zeros((face.size, 3))
        if not face.size:
            return out
        out[:] = fld.evaluate(scene, el, vt, face, st)
        return textured(face, st, out, front)

    back_ev, back = None, None
    back_rad = bakelayer.irradiance_from_layer(layer, scene, el, vt, "radiosity:back")
    if back_rad is not None:
        back_irr = bakelayer.irradiance_from_layer(layer, scene, el, vt, "irradiance:back")
        b_field, b_has = nodal(back_rad)
        b_tex = nodal(back_irr) if back_irr is not None else None
        # a face has a back where its prim wrote one (uniform: per element)
        if fld.interpolation == "uniform":
            back = b_has
        else:   # vertex: where every corner has one
            starts = np.concatenate([[0], np.cumsum(vt.face_counts)[:-1]]).astype(np.int64)
            back = np.minimum.reduceat(b_has[vt.face_indices].astype(np.int8), starts) > 0 \
                if len(el) else np.zeros(0, bool)

        def back_ev(face, st, slots, bary):
            out = np.zeros((face.size, 3))
            if not face.size:
                return out
            out[:] = b_field.evaluate(scene, el, vt, face, st)
            return textured(face, st, out, b_tex) if b_tex is not None else out

    cut_faces, cutout = None, None
    opaque = scene.texture[el.patch, 2] < 0
    if not np.all(opaque):
        cut_faces = ~opaque
        thresholds = scene.textures.bind_f[:, BF_THRESHOLD]

        def cutout(face, st):
            """Whether each pixel's texel is cut out: (n,) bool."""
            out = np.zeros(face.size, bool)
            rows = np.flatnonzero(cut_faces[face])
            if rows.size:
                b = scene.texture[el.patch[face[rows]], 2]
                o = scene.textures.lookup(b, texel_st(face[rows], st[rows]))[:, 0]
                out[rows] = o < thresholds[b]
            return out

    points = mesh.vertex_points(scene, el, vt).x[:, 0]
    return DisplayMesh(points, vt.face_counts, vt.face_indices, ev,
                       layer.label() + ", texel resolution (E + rho x irradiance)",
                       dict(layer.settings), back_evaluate=back_ev, back=back,
                       cut_faces=cut_faces, cutout=cutout)


def from_field(scene, el, vt, fld, label: str = "", settings: dict | None = None) -> DisplayMesh:
    """A field in memory (elements + :class:`~usdrad.bases.Field`), evaluated per pixel by
    the field's own ``evaluate`` so any basis it knows is drawn exactly."""
    points = mesh.vertex_points(scene, el, vt).x[:, 0]
    counts, indices = vt.face_counts, vt.face_indices

    def ev(face, st, slots, bary):
        out = np.zeros((face.size, 3))
        if face.size:
            out[:] = fld.evaluate(scene, el, vt, face, st)
        return out

    return DisplayMesh(points, counts, indices, ev, label, dict(settings or {}))


def coarsened(layer, level: int):
    """A uniform bake projected onto a coarser uniform level of its own quadtree, with the
    bake's basis (element averages for constant, the L2 projection for bilinear)."""
    scene = read_stage(layer.source, time=layer.time)
    el, vt, fld = bakelayer.field_from_layer(layer, scene)
    fine_level = int(el.level.max())
    if not 0 <= level < fine_level:
        raise UsdradError(f"--coarse-level must lie in 0..{fine_level - 1} for a level-"
                          f"{fine_level} bake", file=layer.path)
    ref = MeshField(scene, el, vt, fld)
    cel = mesh.uniform(scene, np.minimum(el.level.max(), level), np.unique(el.patch))
    cvt = mesh.vertices(scene, cel)
    basis = str(layer.settings.get("basis", "constant"))
    tr = transfer(ref, cel)
    cfld = project_reference(ref, tr, cel, cvt, basis)
    settings = dict(layer.settings, level=level, elements=len(cel), projectedFrom=fine_level)
    label = f"{basis}, level {level} (projected from level {fine_level})"
    return from_field(scene, cel, cvt, cfld, label, settings)
