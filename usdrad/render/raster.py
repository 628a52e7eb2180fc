"""Rasterisation: pyvista draws each fan triangle's number, the camera ray gives each pixel's
exact barycentrics, and the display mesh's field is evaluated there (:func:`render_mesh`).
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np

from ..errors import UsdradError
from .display import DisplayMesh, fan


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
