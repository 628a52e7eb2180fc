"""Pictures of a bake: pyvista off-screen rasterisation, exact per-pixel field, tone mapping.

How a picture is made:

1. Every face of the baked meshes is fanned into triangles and drawn by pyvista (VTK,
   off-screen, no lighting, no anti-aliasing) from the camera with a flat colour that
   encodes the triangle's number: visibility and coverage, exact integers per pixel.
2. The pixel's barycentric coordinates in that triangle come from the camera ray through the
   pixel's centre, intersected with the triangle's plane in double precision (a colour pass
   with red/green/blue corners would quantise them to 1/255 of the triangle).
3. So each pixel knows its face and its reference coordinates (s, t) in that face (the
   face's own corners found geometrically, T-junction points placed on their edges), and the
   field is evaluated there *as the basis defines it*: one value per face for ``uniform``,
   bilinear (quads) or linear (triangles) in the corner values for ``vertex`` /
   ``faceVarying``, and the basis' own evaluation for in-memory fields (higher orders).
   No display subdivision is needed: every pixel is an exact evaluation.
4. The linear image is radiance ``L = B / pi`` (the radiosity primvar divided by pi). The
   EXR keeps it as float32; the PNG is tone-mapped: exposure (auto: the log-average
   luminance of the lit pixels maps to 0.18, an image of little contrast is brightened
   until its brightest pixel is white; times ``2**exposure``), then either a hard clip at 1
   (``clip``, the default) or Reinhard's ``L / (1 + L)`` on luminance (``reinhard``), then
   the sRGB transfer function (IEC 61966-2-1).
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from .. import bakelayer, mesh
from ..bake import default_output
from ..bases import legendre
from ..bases.field import nodal_field
from ..bases.transfer import MeshField, project_reference, transfer
from ..color import LUMA
from ..errors import UsdradError
from ..files import Outputs, check_output, path_arg
from ..scene import QUAD
from ..texture import BF_THRESHOLD, patch_st
from ..usd.inputs import stage_inputs
from ..usd.read import read_stage
from ..writer.wrapper import read_wrapper

#: Key value of the automatic exposure (Reinhard et al. 2002).
KEY = 0.18
TONEMAPS = ("clip", "reinhard")
#: ``--exposure`` range in stops (2^64 either way is beyond any display).
MAX_EXPOSURE = 64


# --------------------------------------------------------------------------- display meshes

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


# --------------------------------------------------------------------------- rasterising

def _offscreen():
    """pyvista, set for off-screen drawing (EGL when there is no display)."""
    if not os.environ.get("DISPLAY"):
        os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")
    import pyvista as pv

    pv.OFF_SCREEN = True
    return pv


@dataclass
class Raster:
    """What the rasteriser saw at each pixel.

    Attributes
    ----------
    tri : (H, W) int64
        Fan triangle drawn there, -1 for background.
    bary : (H, W, 3) float64
        Barycentric coordinates in that triangle (sum 1).
    """

    tri: np.ndarray
    bary: np.ndarray


def pixel_rays(camera, width: int, height: int) -> np.ndarray:
    """Unit directions of the camera rays through the pixel centres: (H, W, 3), row 0 at the
    top (the perspective VTK draws with: vertical angle ``vfov``, the film's aspect from the
    image, the view-up made orthogonal to the view direction)."""
    d = np.asarray(camera.direction, np.float64)
    d = d / np.linalg.norm(d)
    right = np.cross(d, np.asarray(camera.up, np.float64))
    right /= np.linalg.norm(right)
    up = np.cross(right, d)
    half = np.tan(np.radians(float(camera.vfov)) / 2)
    x = ((np.arange(width) + 0.5) / width * 2 - 1) * half * (width / height)
    y = (1 - (np.arange(height) + 0.5) / height * 2) * half
    rays = d + x[None, :, None] * right + y[:, None, None] * up
    return rays / np.linalg.norm(rays, axis=-1, keepdims=True)


def barycentrics(origin: np.ndarray, rays: np.ndarray, tri: np.ndarray) -> np.ndarray:
    """Barycentric coordinates where rays (m, 3) from ``origin`` (3,) meet the planes of
    triangles ``tri`` (m, 3, 3), clamped onto the triangle (a pixel centre the rasteriser
    gave to a triangle lies on it up to rounding at its edges): (m, 3)."""
    a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
    e1, e2 = b - a, c - a
    p = np.cross(rays, e2)
    det = np.einsum("mk,mk->m", e1, p)
    det = np.where(np.abs(det) > 1e-300, det, 1e-300)
    s = origin - a
    u = np.einsum("mk,mk->m", s, p) / det
    v = np.einsum("mk,mk->m", rays, np.cross(s, e1)) / det
    w = np.clip(np.stack([1 - u - v, u, v], 1), 0.0, None)
    return w / np.maximum(w.sum(1, keepdims=True), 1e-300)


def rasterize(points: np.ndarray, tris: np.ndarray, camera, width: int, height: int) -> Raster:
    """Draw triangles ``points[tris]`` ((T, 3) point ids) from ``camera``: one flat, unlit,
    un-antialiased pass of triangle ids as 24-bit colours, then each covered pixel's exact
    barycentrics from its camera ray (:func:`barycentrics`).
    """
    pv = _offscreen()
    t = len(tris)
    if t >= (1 << 24) - 1:
        raise UsdradError(f"{t:,} triangles are more than one picture can number")
    p3 = points[tris.reshape(-1)]
    cells = np.hstack([np.full((t, 1), 3), np.arange(3 * t).reshape(t, 3)]).ravel()
    poly = pv.PolyData(p3, cells)
    ids = np.arange(1, t + 1)
    poly.cell_data["id"] = np.stack([ids & 255, (ids >> 8) & 255, (ids >> 16) & 255],
                                    1).astype(np.uint8)
    pl = pv.Plotter(off_screen=True, window_size=(int(width), int(height)))
    try:
        pl.ren_win.SetMultiSamples(0)
        pl.disable_anti_aliasing()
        pl.set_background("black")
        pl.camera_position = [tuple(camera.position), tuple(camera.focal_point),
                              tuple(camera.up)]
        pl.camera.view_angle = float(camera.vfov)
        pl.camera.clipping_range = tuple(camera.clipping)
        pl.add_mesh(poly, scalars="id", rgb=True, lighting=False, preference="cell",
                    show_scalar_bar=False)
        img = pl.screenshot(return_img=True).astype(np.int64)
    finally:
        pl.close()
    tri = (img[..., 0] | (img[..., 1] << 8) | (img[..., 2] << 16)) - 1
    tri[tri >= t] = -1  # cannot happen with exact colours; guards a driver that dithers
    bary = np.full(tri.shape + (3,), 1.0 / 3.0)
    cov = tri >= 0
    rays = pixel_rays(camera, tri.shape[1], tri.shape[0])
    bary[cov] = barycentrics(np.asarray(camera.position, np.float64), rays[cov],
                             points[tris[tri[cov]]])
    return Raster(tri, bary)


@dataclass
class Image:
    """A rendered field.

    Attributes
    ----------
    radiance : (H, W, 3) float32
        Linear radiance ``B / pi``; 0 on the background.
    alpha : (H, W) float32
        1 where a surface was drawn.
    face : (H, W) int64
        Face under each pixel, -1 for background.
    """

    radiance: np.ndarray
    alpha: np.ndarray
    face: np.ndarray


def face_normals(points: np.ndarray, counts: np.ndarray, indices: np.ndarray) -> np.ndarray:
    """Newell normal of every face (unnormalised): (F, 3)."""
    counts = np.asarray(counts, np.int64)
    start = np.concatenate([[0], np.cumsum(counts)[:-1]])
    face = np.repeat(np.arange(counts.size), counts)
    nxt = start[face] + (np.arange(indices.size) - start[face] + 1) % counts[face]
    a, b = points[indices], points[indices[nxt]]
    terms = np.stack([(a[:, 1] - b[:, 1]) * (a[:, 2] + b[:, 2]),
                      (a[:, 2] - b[:, 2]) * (a[:, 0] + b[:, 0]),
                      (a[:, 0] - b[:, 0]) * (a[:, 1] + b[:, 1])], 1)
    out = np.zeros((counts.size, 3))
    np.add.at(out, face, terms)
    return out


def seen_from_behind(dm: DisplayMesh, camera) -> np.ndarray:
    """Faces whose back the camera sees: (F,) bool."""
    n = face_normals(dm.points, dm.counts, dm.indices)
    counts = np.asarray(dm.counts, np.int64)
    face = np.repeat(np.arange(counts.size), counts)
    centre = np.zeros((counts.size, 3))
    np.add.at(centre, face, dm.points[dm.indices])
    centre /= np.maximum(counts, 1)[:, None]
    return np.einsum("ij,ij->i", n, centre - np.asarray(camera.position)) > 0


def shade(dm: DisplayMesh, raster: Raster, tri_face: np.ndarray, tris: np.ndarray,
          camera=None) -> Image:
    """Evaluate the display mesh's field at every covered pixel (the back sides' field where
    the camera sees the back of a double-sided face)."""
    h, w = raster.tri.shape
    cov = raster.tri >= 0
    t = raster.tri[cov]
    face = tri_face[t]
    slots = tris[t]
    bary = raster.bary[cov]
    st = np.einsum("mk,mkd->md", bary, dm.frames.st[slots])
    vals = dm.evaluate(face, st, slots, bary)
    if dm.back_evaluate is not None and camera is not None:
        from_behind = (dm.back & seen_from_behind(dm, camera))[face]
        if np.any(from_behind):
            vals[from_behind] = dm.back_evaluate(face[from_behind], st[from_behind],
                                                 slots[from_behind], bary[from_behind])
    rad = np.zeros((h, w, 3), np.float32)
    rad[cov] = (vals / np.pi).astype(np.float32)
    face_img = np.full((h, w), -1, np.int64)
    face_img[cov] = face
    return Image(rad, cov.astype(np.float32), face_img)


def fit_clipping(camera, points: np.ndarray):
    """The camera with its clipping range widened so that no geometry in front is clipped.

    Stages often author USD's fallback range (1, 10^5 or 10^6) whatever their units; in a
    one-unit furnace a near plane at 1 would clip every wall.
    """
    from dataclasses import replace

    depth = (points - camera.position) @ camera.direction
    far_geo = float(depth.max(initial=0.0))
    if far_geo <= 0:
        return camera
    near = min(float(camera.clipping[0]), 1e-3 * far_geo)
    far = max(float(camera.clipping[1]), 1.01 * far_geo)
    return replace(camera, clipping=(near, far))


def render_mesh(dm: DisplayMesh, camera, width: int, height: int) -> Image:
    """Rasterise and shade one display mesh.

    Cut-out texels (``dm.cutout``) are transparent: those pixels show what a second pass
    without the faces that can be cut out finds behind them, or the background (a cut-out
    seen through another's holes is not drawn)."""
    tris, tri_face = fan(dm.counts)
    camera = fit_clipping(camera, dm.points)
    raster = rasterize(dm.points, dm.indices[tris], camera, width, height)
    img = shade(dm, raster, tri_face, tris, camera)
    if dm.cutout is None or dm.cut_faces is None:
        return img
    cov = img.face >= 0
    st = _pixel_st(dm, raster, tris, cov)
    holes = np.zeros(img.face.shape, bool)
    holes[cov] = dm.cutout(img.face[cov], st)
    if not holes.any():
        return img
    keep = ~dm.cut_faces[tri_face]
    img.radiance[holes] = 0.0
    img.alpha[holes] = 0.0
    img.face[holes] = -1
    if keep.any():
        kept = np.flatnonzero(keep)
        behind = rasterize(dm.points, dm.indices[tris[kept]], camera, width, height)
        behind.tri[behind.tri >= 0] = kept[behind.tri[behind.tri >= 0]]
        second = shade(dm, behind, tri_face, tris, camera)
        fill = holes & (second.face >= 0)
        img.radiance[fill] = second.radiance[fill]
        img.alpha[fill] = 1.0
        img.face[fill] = second.face[fill]
    return img


def _pixel_st(dm: DisplayMesh, raster, tris: np.ndarray, cov: np.ndarray) -> np.ndarray:
    """Face reference coordinates (s, t) of the covered pixels: (n, 2)."""
    t = raster.tri[cov]
    return np.einsum("mk,mkd->md", raster.bary[cov], dm.frames.st[tris[t]])


# --------------------------------------------------------------------------- tone mapping

#: Pixels darker than this fraction of the 99th percentile of the drawn surfaces
#: luminance are unlit (black albedo, deep shadow): they say nothing about the exposure.
LIT_FRACTION = 1e-3


def auto_exposure(radiance: np.ndarray, alpha: np.ndarray) -> float:
    """Scale for the lit surfaces of a picture: the log-average luminance of the lit
    pixels maps to :data:`KEY`; an image of little contrast (lamps alone, a furnace) is
    brightened until its brightest pixel is white, never further.

    Lit pixels are the drawn ones (``alpha > 0``) brighter than :data:`LIT_FRACTION` of
    the 99th percentile: black and unlit surfaces (a black ground under bright lamps) would
    pull the log-average down and blow every lit surface out."""
    y = radiance[alpha > 0] @ LUMA
    y = y[np.isfinite(y) & (y > 0)]
    if y.size == 0:
        return 1.0
    lit = y[y > LIT_FRACTION * float(np.percentile(y, 99.0))]
    avg = float(np.exp(np.mean(np.log(lit))))
    return max(KEY / avg, 1.0 / float(lit.max()))


def srgb_encode(x: np.ndarray) -> np.ndarray:
    """IEC 61966-2-1 transfer function of linear values in [0, 1]."""
    x = np.clip(x, 0.0, 1.0)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055)


def tonemap(radiance: np.ndarray, scale: float, operator: str = "clip") -> np.ndarray:
    """Display values in [0, 1] (sRGB-encoded) of linear radiance times ``scale``."""
    x = np.maximum(np.nan_to_num(radiance.astype(np.float64)), 0.0) * scale
    if operator == "reinhard":
        y = x @ LUMA
        x = x * (1.0 / (1.0 + y))[..., None]
    elif operator != "clip":
        raise UsdradError(f"unknown tone map {operator!r} ({', '.join(TONEMAPS)})")
    return srgb_encode(x)


#: Grey of the faces drawn flat (not baked), and of the stripes that mark them.
FLAT_GREY, FLAT_STRIPE = 0.55, 0.3


def mark_flat(rgb: np.ndarray, face: np.ndarray, flat: np.ndarray | None) -> np.ndarray:
    """Faces that were not baked (``flat`` (F,) bool) drawn flat grey with diagonal stripes,
    so no one mistakes them for a bake: ``rgb`` (H, W, 3) display values."""
    if flat is None or not np.any(flat):
        return rgb
    m = (face >= 0) & flat[np.maximum(face, 0)]
    h, w = face.shape
    ii, jj = np.meshgrid(np.arange(h), np.arange(w), indexing="ij")
    stripe = ((ii + jj) // 4) % 3 == 0
    out = rgb.copy()
    out[m] = FLAT_GREY
    out[m & stripe] = FLAT_STRIPE
    return out


def edge_mask(face: np.ndarray) -> np.ndarray:
    """Pixels where the face changes to the right or below: (H, W) bool."""
    m = np.zeros(face.shape, bool)
    m[:, :-1] |= face[:, :-1] != face[:, 1:]
    m[:-1, :] |= face[:-1, :] != face[1:, :]
    return m & ((face >= 0) | np.roll(face >= 0, -1, 1) | np.roll(face >= 0, -1, 0))


def overlay_edges(rgb: np.ndarray, face: np.ndarray, colour=(0.1, 0.9, 1.0),
                  opacity: float = 0.45) -> np.ndarray:
    """Element edges drawn over display values ``rgb`` (H, W, 3) in [0, 1]."""
    out = rgb.copy()
    m = edge_mask(face)
    out[m] = (1 - opacity) * out[m] + opacity * np.asarray(colour)
    return out


# --------------------------------------------------------------------------- files

def _metadata(settings: dict, extra: dict) -> dict:
    meta = {"Software": "usdrad"}
    meta.update({f"usdrad:{k}": v for k, v in extra.items()})
    meta["usdrad:bake"] = json.dumps(settings, sort_keys=True, default=str)
    for k, v in settings.items():
        if isinstance(v, (int, float, str)) and not isinstance(v, bool):
            meta[f"usdrad:bake:{k}"] = v
    return meta


def write_image(path: str, pixels: np.ndarray, meta: dict, channels: list[str] | None = None,
                half: bool = False, name: str | None = None) -> None:
    """Write ``pixels`` (H, W, C) with OpenImageIO: uint8 for PNG, float for EXR.
    ``name`` is the path errors name (the output a temporary ``path`` stands for)."""
    import OpenImageIO as oiio

    d = os.path.dirname(os.path.abspath(path))
    if not os.path.isdir(d):
        raise UsdradError("output directory does not exist", file=name or path)
    h, w, c = pixels.shape
    is_png = path.lower().endswith(".png")
    fmt = oiio.UINT8 if is_png else (oiio.HALF if half else oiio.FLOAT)
    spec = oiio.ImageSpec(w, h, c, fmt)
    if channels:
        spec.channelnames = tuple(channels)
    if c == 4 or (channels and "A" in channels):
        spec.alpha_channel = (channels or ["R", "G", "B", "A"]).index("A")
    for k, v in meta.items():
        spec.attribute(k, v if isinstance(v, (int, float, str)) else str(v))
    out = oiio.ImageOutput.create(path)
    if out is None:
        raise UsdradError(f"cannot write this image format: {oiio.geterror()}",
                          file=name or path)
    if not out.open(path, spec):
        raise UsdradError(f"cannot write image: {out.geterror()}", file=name or path)
    data = np.ascontiguousarray(pixels)
    if is_png:
        data = np.clip(np.round(data * 255.0), 0, 255).astype(np.uint8)
    else:
        data = data.astype(np.float32)
    ok = out.write_image(data)
    out.close()
    if not ok:
        raise UsdradError(f"cannot write image: {out.geterror()}", file=name or path)


def read_image(path: str) -> tuple[np.ndarray, dict, list[str]]:
    """Pixels (H, W, C) float32, metadata and channel names of an image."""
    import OpenImageIO as oiio

    inp = oiio.ImageInput.open(path)
    if inp is None:
        raise UsdradError(f"cannot read image: {oiio.geterror()}", file=path)
    spec = inp.spec()
    pix = inp.read_image(format="float")
    inp.close()
    meta = {a.name: a.value for a in spec.extra_attribs}
    return np.asarray(pix, np.float32), meta, list(spec.channelnames)


# --------------------------------------------------------------------------- pictures

@dataclass
class Picture:
    """What :func:`picture` or :func:`comparison` produced."""

    png: str
    exr: str | None
    images: list[Image]
    scale: float
    difference: np.ndarray | None = None
    #: What the bakes hold that could not be drawn as it is (NaN values, broken topology).
    warnings: list[str] = field(default_factory=list)
    #: PointInstancer instances drawn flat and marked (not baked)
    flat_instances: int = 0


def picture(dm: DisplayMesh, camera, png: str, exr: str | None = None, width: int = 512,
            exposure: float = 0.0, operator: str = "clip", edges: bool = False) -> Picture:
    """One bake from one camera: PNG (tone-mapped) and linear EXR (radiance, RGBA)."""
    height = max(1, int(round(width / camera.aspect)))
    img = render_mesh(dm, camera, width, height)
    scale = auto_exposure(img.radiance, img.alpha) * 2.0**exposure
    rgb = mark_flat(tonemap(img.radiance, scale, operator), img.face, dm.flat)
    if edges:
        rgb = overlay_edges(rgb, img.face)
    extra = dict(camera=camera.path or "auto", vfov=float(camera.vfov), tonemap=operator,
                 exposureScale=float(scale), exposure=float(exposure), label=dm.label,
                 units="radiance = radiosity / pi (linear, scene units)")
    with Outputs() as outs:
        write_image(outs.temporary(png), rgb, _metadata(dm.settings, extra), name=png)
        if exr:
            pix = np.concatenate([img.radiance, img.alpha[..., None]], -1)
            write_image(outs.temporary(exr), pix, _metadata(dm.settings, extra),
                        ["R", "G", "B", "A"], name=exr)
        outs.commit()
    return Picture(png, exr, [img], scale)


def comparison(coarse: DisplayMesh, fine: DisplayMesh, camera, png: str, exr: str | None = None,
               width: int = 384, exposure: float = 0.0, operator: str = "clip",
               edges: bool = False, titles: tuple[str, str] | None = None) -> Picture:
    """Coarse | fine | |fine - coarse| side by side, with labels and a colour bar.

    The two renders share one exposure (the fine one's); the difference is the absolute
    luminance difference of the linear radiance, per pixel, shown on a perceptual colour
    map whose bar is labelled in radiance units.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    height = max(1, int(round(width / camera.aspect)))
    ic = render_mesh(coarse, camera, width, height)
    fi = render_mesh(fine, camera, width, height)
    scale = auto_exposure(fi.radiance, fi.alpha) * 2.0**exposure
    both = (ic.alpha > 0) & (fi.alpha > 0)
    diff = np.where(both, np.abs((fi.radiance - ic.radiance) @ LUMA), np.nan).astype(np.float32)
    panels = []
    for img, dm in ((ic, coarse), (fi, fine)):
        rgb = mark_flat(tonemap(img.radiance, scale, operator), img.face, dm.flat)
        panels.append(overlay_edges(rgb, img.face) if edges else rgb)
    titles = titles or (f"coarse: {coarse.label}", f"fine: {fine.label}")
    finite = diff[np.isfinite(diff)]
    top = float(np.percentile(finite, 99.5)) if finite.size else 1.0
    top = top if top > 0 else 1.0
    dpi = 100
    fig_w = (3 * width + 160) / dpi
    fig_h = (height + 90) / dpi
    fig = plt.figure(figsize=(fig_w, fig_h), dpi=dpi, facecolor="white")
    gs = fig.add_gridspec(1, 4, width_ratios=[1, 1, 1, 0.05], left=0.01, right=0.93,
                          bottom=0.02, top=1 - 60 / (height + 90), wspace=0.03)
    for i, (pix, title) in enumerate(zip(panels, titles)):
        ax = fig.add_subplot(gs[0, i])
        ax.imshow(pix, interpolation="nearest")
        ax.set_title(title, fontsize=9)
        ax.set_axis_off()
    ax = fig.add_subplot(gs[0, 2])
    cmap = matplotlib.colormaps["magma"].with_extremes(bad="#404040")
    im = ax.imshow(diff, cmap=cmap, vmin=0.0, vmax=top, interpolation="nearest")
    if edges:
        ax.imshow(np.ma.masked_where(~edge_mask(fi.face), np.ones(fi.face.shape)),
                  cmap="cool", alpha=0.35, interpolation="nearest")
    rel = float(np.nansum(diff) / max(float(np.sum((fi.radiance @ LUMA)[both])), 1e-30))
    ax.set_title(f"|fine - coarse|  (mean {100 * rel:.1f} % of fine)", fontsize=9)
    ax.set_axis_off()
    cax = fig.add_subplot(gs[0, 3])
    bar = fig.colorbar(im, cax=cax)
    bar.set_label("|difference| of luminance (radiance, B/pi)", fontsize=8)
    bar.ax.tick_params(labelsize=7)
    fig.suptitle(f"usdrad compare, camera {camera.path or 'auto'}, exposure x{scale:.3g} "
                 f"({operator})", fontsize=10, y=0.995)
    fig.canvas.draw()
    rgba = np.asarray(fig.canvas.buffer_rgba(), np.float64) / 255.0
    plt.close(fig)
    extra = dict(camera=camera.path or "auto", tonemap=operator, exposureScale=float(scale),
                 coarse=coarse.label, fine=fine.label, meanRelativeDifference=rel,
                 units="radiance = radiosity / pi (linear, scene units)")
    meta = _metadata(fine.settings, extra)
    meta["usdrad:coarseBake"] = json.dumps(coarse.settings, sort_keys=True, default=str)
    with Outputs() as outs:
        write_image(outs.temporary(png), rgba[..., :3], meta, name=png)
        if exr:
            pix = np.concatenate([ic.radiance, fi.radiance, np.nan_to_num(diff)[..., None],
                                  fi.alpha[..., None]], -1)
            chans = ["coarse.R", "coarse.G", "coarse.B", "R", "G", "B", "difference.Y", "A"]
            write_image(outs.temporary(exr), pix, meta, chans, name=exr)
        outs.commit()
    return Picture(png, exr, [ic, fi], scale, diff)


# --------------------------------------------------------------------------- from files

def default_outputs(stage: str, bakes: list[str], compare: bool) -> str:
    """``<bake stem>.png`` beside the (fine) bake, ``.compare.png`` for comparisons."""
    base = bakes[-1] if bakes else stage
    stem = os.path.splitext(base)[0]
    return stem + (".compare.png" if compare else ".png")


def _camera(stage: str, camera: str | None, time, meshes, up_axis: str, aspect=None):
    cam = bakelayer.read_camera(stage, camera, time)
    if cam is None:
        pts = np.concatenate([m.points for m in meshes])
        cam = bakelayer.auto_camera(pts.min(0), pts.max(0), up_axis, aspect=aspect or 1.0)
    return cam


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


def render_files(stage: str, bakes: list[str], output: str | None = None, *,
                 exr: str | bool | None = True, camera: str | None = None, width: int = 512,
                 exposure: float = 0.0, operator: str = "clip", compare: bool = False,
                 coarse_level: int | None = None, edges: bool = False,
                 time: float | None = None, textures: bool = True) -> Picture:
    """``usdrad render``: one bake, or a coarse | fine | difference comparison.

    Parameters
    ----------
    stage : str
        The source stage (cameras come from it), or a wrapper stage (``usdrad compose``).
    bakes : list of str
        Bake layers or wrappers. No bake: the wrapper ``stage`` itself, else
        ``<stem>.radiosity.usda`` beside the stage. One: a picture of it (with
        ``compare``, against itself projected to ``coarse_level``, default two levels
        coarser). Two: a comparison (the one with fewer elements is "coarse").
    exr : str, bool or None
        EXR path; True for the PNG's path with ``.exr``; False/None for none.
    textures : bool
        Draw prims that carry ``primvars:irradiance`` at texel resolution
        (:func:`textured_from_layer`; single uniform bakes), else element by element.
    """
    stage, output = path_arg(stage, "stage"), path_arg(output, "output", optional=True)
    if isinstance(bakes, (str, os.PathLike)):
        bakes = [bakes]
    if bakes is not None and not isinstance(bakes, (list, tuple)):
        raise TypeError(f"bakes must be a list of paths, not {type(bakes).__name__}")
    bakes = [path_arg(b, "bakes") for b in bakes or []]
    if not isinstance(exr, bool) and exr is not None:
        exr = path_arg(exr, "exr")
    if operator not in TONEMAPS:
        raise UsdradError(f"unknown tone map {operator!r} ({', '.join(TONEMAPS)})")
    if width < 8 or width > 8192:
        raise UsdradError("--width must lie in 8..8192")
    if not (math.isfinite(exposure) and abs(exposure) <= MAX_EXPOSURE):
        raise UsdradError(f"--exposure must be a number of stops in -{MAX_EXPOSURE}.."
                          f"{MAX_EXPOSURE}, got {exposure}")
    if time is not None and not math.isfinite(time):
        raise UsdradError(f"--time must be a finite time code, got {time}")
    if coarse_level is not None and not 0 <= coarse_level <= mesh.MAX_LEVEL:
        raise UsdradError(f"--coarse-level must lie in 0..{mesh.MAX_LEVEL}, got {coarse_level}")
    bakes = list(bakes)
    if not bakes and os.path.isfile(stage) and read_wrapper(stage) is not None:
        bakes = [stage]   # a wrapper stage is its own bake
    if not bakes:
        guess = default_output(stage)
        if not os.path.exists(guess):
            raise UsdradError(f"no bake given and {guess} does not exist; run usdrad bake "
                              "first or name the bake", file=stage)
        bakes = [guess]
    if len(bakes) > 2:
        raise UsdradError("give at most two bakes (coarse and fine)")
    compare = compare or len(bakes) == 2
    png = output or default_outputs(stage, bakes, compare)
    if not png.lower().endswith(".png"):
        raise UsdradError("output must end in .png (the EXR goes beside it)", file=png)
    exr_path = os.path.splitext(png)[0] + ".exr" if exr is True else (exr or None)
    if exr_path and not exr_path.lower().endswith(".exr"):
        raise UsdradError("the EXR must end in .exr", file=exr_path)
    for path in [png] + ([exr_path] if exr_path else []):
        check_output(path)
    if exr_path and os.path.realpath(exr_path) == os.path.realpath(png):
        raise UsdradError("the PNG and the EXR are the same file", file=png)
    inputs = stage_inputs(stage)
    for b in bakes:
        inputs.add(stage_inputs(b))
    for path in [png] + ([exr_path] if exr_path else []):
        inputs.check(path, "the EXR" if path == exr_path else "output")
    layers = [bakelayer.read_bake(b, stage, time) for b in bakes]
    problems = [p for L in layers for p in L.problems]
    if not compare:
        dm = (textured_from_layer(layers[0]) if textures else None) or from_layer(layers[0])
        cam = _camera(stage, camera, layers[0].time, [dm], layers[0].up_axis)
        pic = picture(dm, cam, png, exr_path, width, exposure, operator, edges)
        pic.warnings = problems
        pic.flat_instances = layers[0].unbaked_instances
        return pic
    if len(layers) == 2:
        layers.sort(key=lambda L: int(L.settings.get("elements", 0) or 0))
        coarse, fine = from_layer(layers[0]), from_layer(layers[1])
    else:
        fine = from_layer(layers[0])
        lv = layers[0].settings.get("level", 0)
        lv = int(layers[0].settings.get("elementsMaxLevel", 6)) if lv == "auto" else int(lv)
        coarse = coarsened(layers[0], max(lv - 2, 0) if coarse_level is None else coarse_level)
    cam = _camera(stage, camera, layers[-1].time, [fine], layers[-1].up_axis)
    pic = comparison(coarse, fine, cam, png, exr_path, min(width, 4096), exposure, operator,
                     edges)
    pic.warnings = problems
    return pic
