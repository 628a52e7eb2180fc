"""Measurements for the stability suite (``benchmarks/stability.py`` and the tests).

Each function measures one way a method or basis fails: Gibbs overshoot at a shadow edge,
cracks at T-junctions, variance at a concave corner, light leaks under geometry, tiny
surfaces, high albedo. Pure numpy on top of the bake's results; no pxr.
"""

from __future__ import annotations

import copy

import numpy as np

from usdrad import bases, mesh
from usdrad.color import LUMA
from usdrad.mesh.lookup import LeafLookup, reference_coords
from usdrad.sampling import combine, cosine_hemisphere, uniform
from usdrad.scene import QUAD, Scene
from usdrad.trace import Engine, radiosity_at


def patches_of(scene: Scene, name: str) -> np.ndarray:
    """Patches of the prim(s) whose path ends in ``/name``: (k,) int64."""
    prims = [i for i, p in enumerate(scene.prims) if p.path.rsplit("/", 1)[-1] == name]
    return np.flatnonzero(np.isin(scene.prim, prims))


def floor_grid(half: float, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """An ``n x n`` grid over ``|x|, |z| <= half`` on the stability stages' 2 m floor, whose
    (u,v) is ``x = 2u - 1``, ``z = 1 - 2v``: returns x (n*n,), z (n*n,), uv (n*n, 2)."""
    g = np.linspace(-half, half, n)
    gx, gz = np.meshgrid(g, g)
    x, z = gx.ravel(), gz.ravel()
    return x, z, np.stack([(x + 1) / 2, (1 - z) / 2], 1)


def evaluate_at(fld: bases.Field, scene: Scene, el: mesh.Elements, vt: mesh.VertexTable,
                patch: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """A bake's field at patch points: ``patch`` (n,), ``uv`` (n, 2) -> (n, 3)."""
    rows, st = LeafLookup(scene, el).locate(patch, uv)
    if np.any(rows < 0):
        raise ValueError("points outside the mesh")
    return fld.evaluate(scene, el, vt, rows, st)


def surface_points(scene: Scene, patch: np.ndarray, uv: np.ndarray):
    """World position (n, 3) and front normal (n, 3) of patch points."""
    el = mesh.roots(scene, patch)
    pts = mesh.evaluate(scene, el, uv[:, None, :])
    return pts.x[:, 0], pts.normal[:, 0]


def reference_at(engine: Engine, patch: np.ndarray, x: np.ndarray, normal: np.ndarray,
                 samples: int, seed: int = 12345) -> tuple[np.ndarray, np.ndarray]:
    """Path-traced B and its standard error at points (n, 3) from ``samples`` paths each."""
    n = x.shape[0]
    keys = combine(np.full(n * samples, seed, np.uint64), np.arange(n * samples, dtype=np.uint64))
    b = radiosity_at(engine, np.repeat(x, samples, 0), np.repeat(normal, samples, 0),
                     np.repeat(patch, samples), keys).reshape(n, samples, 3)
    return b.mean(axis=1), b.std(axis=1, ddof=1) / np.sqrt(samples)


def gibbs(values: np.ndarray, ref: np.ndarray) -> dict:
    """Over/undershoot of a field against a reference along a profile, luminance, relative to
    the reference's maximum: overshoot = max(field) - max(ref), undershoot = min(ref) -
    min(field) (positive = ringing beyond the true range), rms = RMS difference."""
    f, r = values @ LUMA, ref @ LUMA
    top = max(float(r.max()), 1e-300)
    return {"overshoot": (float(f.max()) - float(r.max())) / top,
            "undershoot": (float(r.min()) - float(f.min())) / top,
            "rms": float(np.sqrt(np.mean((f - r) ** 2))) / top}


def negative_count(fld: bases.Field, rows: np.ndarray | None = None) -> tuple[int, int]:
    """(negative, total) output values (any channel below zero), optionally only at ``rows``
    of the field's value array."""
    v = fld.values if rows is None else fld.values[rows]
    return int(np.sum(np.any(v < 0, axis=1))), int(v.shape[0])


def value_rows(fld: bases.Field, el: mesh.Elements, vt: mesh.VertexTable,
               patches: np.ndarray) -> np.ndarray:
    """Indices into ``fld.values`` that belong to elements of ``patches``."""
    return fld.value_rows(el, vt, np.isin(el.patch, patches))


def edge_jumps(fld: bases.Field, scene: Scene, el: mesh.Elements, vt: mesh.VertexTable,
               ts=(0.13, 0.37, 0.5, 0.71, 0.93)) -> float:
    """Largest jump of the field across element edges inside patches, relative to the
    field's largest magnitude: each element evaluated at points of each of its edges against
    the neighbour on the other side of that point."""
    c = el.uvi.astype(np.float64) / mesh.RES
    nv = mesh.corner_count(scene, el)
    worst = 0.0
    lookup = LeafLookup(scene, el)
    for k in range(4):
        on = np.flatnonzero(k < nv)
        a = c[on, k]
        b = c[on, (k + 1) % nv[on]]
        centre = c[on, :3].mean(axis=1)   # inside the element (triangles and quads)
        for t in ts:
            p = a + t * (b - a)
            out = p + 1e-7 * (p - centre) / np.linalg.norm(p - centre, axis=1, keepdims=True)
            inside = np.all((out > 0) & (out < 1), axis=1)
            tri = scene.kind[el.patch[on]] != QUAD
            inside &= ~tri | (out.sum(axis=1) < 1)
            rows = on[inside]
            if rows.size == 0:
                continue
            nb, _ = lookup.locate(el.patch[rows], out[inside])
            keep = (nb >= 0) & (nb != rows)
            rows, nb, pt = rows[keep], nb[keep], p[inside][keep]
            st_self = reference_coords(el.take(rows), pt)
            st_nb = reference_coords(el.take(nb), pt)
            f1 = fld.evaluate(scene, el, vt, rows, st_self)
            f2 = fld.evaluate(scene, el, vt, nb, st_nb)
            worst = max(worst, float(np.max(np.abs(f1 - f2), initial=0.0)))
    return worst / max(float(np.max(np.abs(fld.values), initial=0.0)), 1e-300)


def corner_refined(scene: Scene, patch: int, level: int = 2) -> tuple[mesh.Elements,
                                                                       mesh.VertexTable]:
    """Elements at ``level`` with one quadrant of ``patch`` (centroid x < 0, z < 0) refined
    once more, so its boundary carries hanging nodes; and their vertex table."""
    el = mesh.uniform(scene, level)
    cen = mesh.centroids(scene, el).x[:, 0]
    el = mesh.refine(scene, el, (el.patch == patch) & (cen[:, 0] < 0) & (cen[:, 2] < 0))
    return el, mesh.vertices(scene, el)


def shared_edge_pair(scene: Scene, level: int = 3) -> tuple[mesh.Elements, int, int]:
    """Elements at ``level`` and the floor and wall elements (rows) whose centroids sit at
    x = 1.125 by the floor-wall edge of the ``concave_corner`` stage (elements 0.25 wide)."""
    el = mesh.uniform(scene, level)
    cen = mesh.centroids(scene, el).x[:, 0]
    at = np.isclose(cen[:, 0], 1.125)
    fl = np.flatnonzero(np.isin(el.patch, patches_of(scene, "floor")) & at
                        & np.isclose(cen[:, 2], 0.125))[0]
    wl = np.flatnonzero(np.isin(el.patch, patches_of(scene, "wall")) & at
                        & np.isclose(cen[:, 1], 0.125))[0]
    return el, int(fl), int(wl)


def without_constraints(vt: mesh.VertexTable) -> mesh.VertexTable:
    """The same vertices with every hanging node free (what an unconstrained bilinear fit
    uses): the field may then crack at T-junctions."""
    out = copy.copy(vt)
    out.hanging = np.zeros(0, np.int64)
    out.hang_ends = np.zeros((0, 2), np.int64)
    return out


def hanging_cracks(fld: bases.Field, vt: mesh.VertexTable) -> float:
    """Largest ``|value(hanging) - mean(value at its edge's ends)|``, relative to the field's
    largest magnitude: the crack an unconstrained field opens at each T-junction."""
    if vt.hanging.size == 0:
        return 0.0
    v = fld.values
    gap = np.abs(v[vt.hanging] - 0.5 * (v[vt.hang_ends[:, 0]] + v[vt.hang_ends[:, 1]]))
    return float(gap.max()) / max(float(np.max(np.abs(v), initial=0.0)), 1e-300)


def point_pair_form_factor(engine: Engine, el: mesh.Elements, i: int, j: int, n: int,
                           seed: int = 7) -> np.ndarray:
    """Area-to-area point-pair samples of the form factor F_ij (uniform points on both
    elements, kernel ``A_j cos cos / (pi r^2)``, visibility by shadow rays): (n,).

    Their mean estimates F_ij; where the elements share an edge the kernel's second moment
    diverges (the estimator the Galerkin method avoids)."""
    scene = engine.scene
    k = np.arange(n, dtype=np.uint64)
    s = combine(np.full(n, seed, np.uint64), k)
    st_i = np.stack([uniform(s, 0), uniform(s, 1)], 1)
    st_j = np.stack([uniform(s, 2), uniform(s, 3)], 1)
    pi = mesh.evaluate(scene, el.take(np.array([i])), st_i[None])
    pj = mesh.evaluate(scene, el.take(np.array([j])), st_j[None])
    aj = float(mesh.areas(scene, el.take(np.array([j])))[0])
    d = pj.x[0] - pi.x[0]
    r2 = np.einsum("ij,ij->i", d, d)
    w = d / np.sqrt(r2)[:, None]
    ci = np.einsum("ij,ij->i", w, pi.normal[0])
    cj = -np.einsum("ij,ij->i", w, pj.normal[0])
    ok = (ci > 0) & (cj > 0)
    off_i = engine.tracer.offsets_at(np.full(n, el.patch[i]), pi.normal[0])
    off_j = engine.tracer.offsets_at(np.full(n, el.patch[j]), pj.normal[0])
    o = pi.x[0] + off_i[:, None] * pi.normal[0]
    vis = np.zeros(n, bool)
    idx = np.flatnonzero(ok)
    # the shadow ray stops the target's offset in front of its plane
    vis[idx] = ~engine.tracer.occluded(o[idx], w[idx],
                                       np.sqrt(r2[idx]) - off_j[idx] / cj[idx])
    return np.where(vis, aj * ci * cj / (np.pi * r2), 0.0)


def back_face_fraction(engine: Engine, patch: np.ndarray, uv: np.ndarray, rays: int = 64,
                       seed: int = 3) -> np.ndarray:
    """Fraction of cosine rays from each patch point whose first hit is a back face: (n,).

    One means the point is enclosed by geometry (under a block resting on it): its samples
    see nothing, and a method that counted back-face hits as lit would leak light there."""
    scene, tracer = engine.scene, engine.tracer
    x, nrm = surface_points(scene, patch, uv)
    m = x.shape[0]
    s = combine(np.full(m * rays, seed, np.uint64), np.arange(m * rays, dtype=np.uint64))
    nn = np.repeat(nrm, rays, 0)
    xx = np.repeat(x, rays, 0) + tracer.offsets_at(np.repeat(patch, rays), nn)[:, None] * nn
    d, _ = cosine_hemisphere(np.repeat(nrm, rays, 0), uniform(s, 0), uniform(s, 1))
    tri, _ = tracer.intersect(xx, d)
    hit = tri >= 0
    back = hit & (np.einsum("ij,ij->i", tracer.normal[np.where(hit, tri, 0)], d) > 0)
    return back.reshape(m, rays).mean(axis=1)
