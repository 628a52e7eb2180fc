"""UsdGeom's implicit prims as exact (u,v) patches, without degenerate points.

* Sphere: six cube-map patches, ``c + r * p / |p|`` with ``p`` on a face of the cube
  [-1, 1]^3 (no poles).
* Cylinder (``Cylinder_1`` with two radii: a frustum): four side patches, a quarter turn
  each, ``c + v * h * axis + ((1 - v) r0 + v r1) * q / |q|`` with ``q`` on an edge of the
  square [-1, 1]^2; each cap a flat centre square and four ring patches out to the circle.
* Cone: four triangular side patches from the base circle to the apex (the apex is the
  cone's own singular point) and a base cap.
* Capsule: a cylinder side and two hemispheres (the top cube face and four half faces).
* Cube and Plane: flat quads.

Patches of one prim meet along edges whose parameters agree (the same ``q / |q|`` on both
sides), and their corners carry point ids shared with their neighbours, so the mesh of
elements welds as a mesh of polygons does. The parameter rows (``SHAPE_FIELDS`` floats) are
in the prim's local space: ``[kind, c(3), o(3), eu(3), ev(3), r0, r1, 0]``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from ..scene import QUAD, TRI

SHAPE_FIELDS = 16
SPHERE_FACE, FRUSTUM_SIDE, DISK_RING, CONE_SIDE = 1, 2, 3, 4

_JIT = dict(cache=True, nogil=True, error_model="numpy")

#: Inner square of a cap, as a fraction of its radius (half side).
CAP_SQUARE = 0.5

#: The unit square's edges counter-clockwise about +z: (origin, direction), in 2D.
_SQUARE_EDGES = (((1.0, -1.0), (0.0, 2.0)), ((1.0, 1.0), (-2.0, 0.0)),
                 ((-1.0, 1.0), (0.0, -2.0)), ((-1.0, -1.0), (2.0, 0.0)))


@njit(inline="always")
def _dir_derivative(q0, q1, q2, e0, e1, e2):
    """n = q / |q| and dn/dt for q(t) = q + t e: six floats and |q|."""
    ln = math.sqrt(q0 * q0 + q1 * q1 + q2 * q2)
    n0, n1, n2 = q0 / ln, q1 / ln, q2 / ln
    d = n0 * e0 + n1 * e1 + n2 * e2
    return n0, n1, n2, (e0 - n0 * d) / ln, (e1 - n1 * d) / ln, (e2 - n2 * d) / ln


@njit(inline="always")
def shape_point(row, u, v, shape):
    """Point and (u,v) tangents of implicit patch ``row`` in its prim's space: nine floats."""
    kind = int(shape[row, 0])
    c0, c1, c2 = shape[row, 1], shape[row, 2], shape[row, 3]
    o0, o1, o2 = shape[row, 4], shape[row, 5], shape[row, 6]
    u0, u1, u2 = shape[row, 7], shape[row, 8], shape[row, 9]
    v0, v1, v2 = shape[row, 10], shape[row, 11], shape[row, 12]
    r0, r1 = shape[row, 13], shape[row, 14]
    if kind == SPHERE_FACE:
        p0, p1, p2 = o0 + u * u0 + v * v0, o1 + u * u1 + v * v1, o2 + u * u2 + v * v2
        n0, n1, n2, a0, a1, a2 = _dir_derivative(p0, p1, p2, u0, u1, u2)
        _, _, _, b0, b1, b2 = _dir_derivative(p0, p1, p2, v0, v1, v2)
        return (c0 + r0 * n0, c1 + r0 * n1, c2 + r0 * n2, r0 * a0, r0 * a1, r0 * a2,
                r0 * b0, r0 * b1, r0 * b2)
    if kind == CONE_SIDE:
        w = 1.0 - v
        a = u / w if w > 0 else 0.0
        q0, q1, q2 = o0 + a * u0, o1 + a * u1, o2 + a * u2
        n0, n1, n2, d0, d1, d2 = _dir_derivative(q0, q1, q2, u0, u1, u2)
        return (c0 + v * v0 + w * r0 * n0, c1 + v * v1 + w * r0 * n1,
                c2 + v * v2 + w * r0 * n2, r0 * d0, r0 * d1, r0 * d2,
                v0 - r0 * n0 + r0 * a * d0, v1 - r0 * n1 + r0 * a * d1,
                v2 - r0 * n2 + r0 * a * d2)
    q0, q1, q2 = o0 + u * u0, o1 + u * u1, o2 + u * u2
    n0, n1, n2, d0, d1, d2 = _dir_derivative(q0, q1, q2, u0, u1, u2)
    if kind == FRUSTUM_SIDE:
        r = (1.0 - v) * r0 + v * r1
        return (c0 + v * v0 + r * n0, c1 + v * v1 + r * n1, c2 + v * v2 + r * n2,
                r * d0, r * d1, r * d2, v0 + (r1 - r0) * n0, v1 + (r1 - r0) * n1,
                v2 + (r1 - r0) * n2)
    # DISK_RING: from the inner square edge (r1 * q) out to the circle (r0 * n)
    w = 1.0 - v
    return (c0 + w * r1 * q0 + v * r0 * n0, c1 + w * r1 * q1 + v * r0 * n1,
            c2 + w * r1 * q2 + v * r0 * n2, w * r1 * u0 + v * r0 * d0,
            w * r1 * u1 + v * r0 * d1, w * r1 * u2 + v * r0 * d2, r0 * n0 - r1 * q0,
            r0 * n1 - r1 * q1, r0 * n2 - r1 * q2)


@njit(inline="always")
def world_point(row, u, v, shape, xform):
    """:func:`shape_point` moved to world space by ``xform[row]`` (4, 4)."""
    p = shape_point(row, u, v, shape)
    out = np.empty(9)
    for k in range(3):
        for c in range(3):
            base = xform[row, 3, c] if k == 0 else 0.0
            out[3 * k + c] = base + p[3 * k] * xform[row, 0, c] + \
                p[3 * k + 1] * xform[row, 1, c] + p[3 * k + 2] * xform[row, 2, c]
    return (out[0], out[1], out[2], out[3], out[4], out[5], out[6], out[7], out[8])


@njit(**_JIT)
def shape_map(row, uv, shape, xform, world, x, xu, xv):
    """:func:`shape_point` at many points (``world``: in world space)."""
    for i in range(row.shape[0]):
        if world:
            p = world_point(row[i], uv[i, 0], uv[i, 1], shape, xform)
        else:
            p = shape_point(row[i], uv[i, 0], uv[i, 1], shape)
        x[i, 0], x[i, 1], x[i, 2] = p[0], p[1], p[2]
        xu[i, 0], xu[i, 1], xu[i, 2] = p[3], p[4], p[5]
        xv[i, 0], xv[i, 1], xv[i, 2] = p[6], p[7], p[8]


def evaluate_shapes(row: np.ndarray, uv: np.ndarray, shape: np.ndarray, xform: np.ndarray,
                    world: bool = True):
    """Points and tangents of implicit patches: ``row`` (m,), ``uv`` (m, 2) -> three (m, 3)."""
    m = row.shape[0]
    x, xu, xv = np.empty((m, 3)), np.empty((m, 3)), np.empty((m, 3))
    if m:
        shape_map(np.ascontiguousarray(row, np.int64), np.ascontiguousarray(uv, np.float64),
                  shape, xform, world, x, xu, xv)
    return x, xu, xv


# ----------------------------------------------------------------------------- building

@dataclass
class ShapePatches:
    """The patches of one implicit prim, in its local space.

    Attributes
    ----------
    kind : (P,) int8   QUAD or TRI
    curved : (P,) bool   False for flat patches (cube faces, a cap's centre square)
    params : (P, SHAPE_FIELDS) float64   rows for curved patches (zeros for flat ones)
    corners : (P, 4, 3) float64   exact corner points (triangles repeat corner 2)
    points : (P, 4) int64   corner point ids shared by neighbouring patches (-1: none)
    piece : (P,) int64   smooth pieces (a cylinder's side and caps meet at creases)
    """

    kind: np.ndarray
    curved: np.ndarray
    params: np.ndarray
    corners: np.ndarray
    points: np.ndarray
    piece: np.ndarray


class _Builder:
    def __init__(self):
        self.rows, self.ids, self.pieces = [], [], []
        self.piece = 0

    def add(self, kind, params, ids, flat_corners=None):
        self.rows.append((kind, params, flat_corners))
        self.ids.append(list(ids) + ([ids[-1]] if kind == TRI else []))
        self.pieces.append(self.piece)

    def finish(self) -> ShapePatches:
        p = len(self.rows)
        kind = np.array([k for k, _, _ in self.rows], np.int8)
        curved = np.array([c is None for _, _, c in self.rows], bool)
        params = np.zeros((p, SHAPE_FIELDS))
        corners = np.zeros((p, 4, 3))
        for i, (k, prm, flat) in enumerate(self.rows):
            if flat is None:
                params[i] = prm
                uv = [(0, 0), (1, 0), (1, 1), (0, 1)] if k == QUAD else \
                    [(0, 0), (1, 0), (0, 1), (0, 1)]
                x, _, _ = evaluate_shapes(np.zeros(4, np.int64), np.array(uv, float),
                                          prm[None], np.eye(4)[None], world=False)
                corners[i] = x
            else:
                corners[i] = flat
        pts = np.array(self.ids, np.int64)
        pts[kind == TRI, 3] = -1
        return ShapePatches(kind, curved, params, corners, pts, np.array(self.pieces, np.int64))


def _frame(axis: str) -> np.ndarray:
    """Rows a1, a2, a3 (the spine along a3) of a right-handed frame for ``axis``."""
    e = np.eye(3)
    return {"X": e[[1, 2, 0]], "Y": e[[2, 0, 1]], "Z": e}[axis]


def _row(kind, c, o, eu, ev, r0, r1):
    return np.concatenate([[kind], c, o, eu, ev, [r0, r1, 0.0]])


def _cube_faces(half: int = 0):
    """The cube [-1, 1]^3's faces as (origin, eu, ev), eu x ev outward; ``half`` +1/-1:
    only the half towards +-z (the z face on that side and the halves of the side faces)."""
    out = []
    for k in range(3):
        for s in (1.0, -1.0):
            i, j = (k + 1) % 3, (k + 2) % 3
            o, eu, ev = np.zeros(3), np.zeros(3), np.zeros(3)
            o[k], o[i], o[j] = s, -1.0, -1.0
            if s > 0:
                eu[i], ev[j] = 2.0, 2.0
            else:
                eu[j], ev[i] = 2.0, 2.0
            if half and k == 2 and s != half:
                continue
            if half and k != 2:
                vec = eu if eu[2] != 0 else ev
                vec[2] = 1.0
                if half > 0:
                    o[2] = 0.0
            out.append((o, eu, ev))
    return out


def sphere(radius: float) -> ShapePatches:
    """Six cube-map patches of a sphere centred at the origin."""
    b = _Builder()
    corner = {}
    for o, eu, ev in _cube_faces():
        loc = [o, o + eu, o + eu + ev, o + ev]
        ids = [corner.setdefault(tuple(int(round(x)) for x in p), len(corner)) for p in loc]
        b.add(QUAD, _row(SPHERE_FACE, np.zeros(3), o, eu, ev, radius, 0.0), ids)
    return b.finish()


def _circle_ids(base: int) -> list[int]:
    return [base + k for k in range(4)]


def _cap(b: _Builder, centre, frame, radius, outer_ids, inner_base, up: bool):
    """A flat disk: centre square (flat quad) and four rings to the circle whose corner
    points are ``outer_ids`` (at the square's corner directions, counter-clockwise)."""
    s = CAP_SQUARE * radius
    sq = [np.array(e[0]) for e in _SQUARE_EDGES]     # square corners (1,-1), (1,1), ...
    inner = [inner_base + k for k in range(4)]
    pts3 = [centre + s * (q[0] * frame[0] + q[1] * frame[1]) for q in sq]
    order = [0, 1, 2, 3] if up else [3, 2, 1, 0]
    b.add(QUAD, None, [inner[k] for k in order], np.array([pts3[k] for k in order]))
    for k, (o2, e2) in enumerate(_SQUARE_EDGES):
        o2, e2 = np.array(o2), np.array(e2)
        k1 = (k + 1) % 4
        if up:   # reversed along the edge: normal +a3
            o2, e2 = o2 + e2, -e2
            ids = [inner[k1], inner[k], outer_ids[k], outer_ids[k1]]
        else:
            ids = [inner[k], inner[k1], outer_ids[k1], outer_ids[k]]
        o3 = o2[0] * frame[0] + o2[1] * frame[1]
        e3 = e2[0] * frame[0] + e2[1] * frame[1]
        b.add(QUAD, _row(DISK_RING, centre, o3, e3, np.zeros(3), radius, s), ids)


def cylinder(radius_bottom: float, radius_top: float, height: float, axis: str = "Z",
             side_only: bool = False) -> ShapePatches:
    """A cylinder (a frustum when the radii differ; a cone where one is zero), centred."""
    f = _frame(axis)
    b = _Builder()
    lo = -0.5 * height * f[2]
    bottom, top = _circle_ids(0), _circle_ids(4)
    cone_top, cone_bottom = radius_top <= 0, radius_bottom <= 0
    apex = 8
    for k, (o2, e2) in enumerate(_SQUARE_EDGES):
        o3 = o2[0] * f[0] + o2[1] * f[1]
        e3 = e2[0] * f[0] + e2[1] * f[1]
        k1 = (k + 1) % 4
        if cone_top:
            b.add(TRI, _row(CONE_SIDE, lo, o3, e3, height * f[2], radius_bottom, 0.0),
                  [bottom[k], bottom[k1], apex])
        elif cone_bottom:   # apex at the bottom: the triangle grows upwards, reversed
            hi = -lo
            b.add(TRI, _row(CONE_SIDE, hi, o3 + e3, -e3, -height * f[2], radius_top, 0.0),
                  [top[k1], top[k], apex])
        else:
            b.add(QUAD, _row(FRUSTUM_SIDE, lo, o3, e3, height * f[2], radius_bottom,
                             radius_top), [bottom[k], bottom[k1], top[k1], top[k]])
    if not side_only:
        if radius_bottom > 0:
            b.piece = 1
            _cap(b, lo, f, radius_bottom, bottom, 9, up=False)
        if radius_top > 0:
            b.piece = 2
            _cap(b, -lo, f, radius_top, top, 13, up=True)
    return b.finish()


def capsule(radius: float, height: float, axis: str = "Z") -> ShapePatches:
    """A cylinder of ``height`` between two hemispheres of ``radius``."""
    f = _frame(axis)
    side = cylinder(radius, radius, height, axis, side_only=True)
    b = _Builder()
    for i in range(side.kind.size):
        b.add(QUAD, side.params[i], list(side.points[i]))
    # circle points: bottom 0..3, top 4..7 (at the square's corners (1,-1), (1,1), ...);
    # the hemispheres' pole-side cube corners: top 8..11, bottom 12..15
    for half in (1, -1):
        centre = 0.5 * height * half * f[2]
        for o, eu, ev in _cube_faces(half):
            ids = []
            for p in (o, o + eu, o + eu + ev, o + ev):
                k = _SQUARE_CORNER.index((int(round(p[0])), int(round(p[1]))))
                on_equator = abs(p[2]) < 1e-12
                ids.append((4 if half > 0 else 0) + k if on_equator else
                           (8 if half > 0 else 12) + k)
            b.add(QUAD, _row(SPHERE_FACE, centre, o @ f, eu @ f, ev @ f, radius, 0.0), ids)
    return b.finish()


_SQUARE_CORNER = [(1, -1), (1, 1), (-1, 1), (-1, -1)]


def box_patches(size: float) -> ShapePatches:
    """The six faces of a cube of edge ``size``, outward, as flat quads."""
    b = _Builder()
    h = 0.5 * size
    corner = {}
    for k in range(3):
        for s in (1.0, -1.0):
            i, j = (k + 1) % 3, (k + 2) % 3
            o = np.zeros(3)
            o[k] = s
            eu, ev = np.zeros(3), np.zeros(3)
            o[i], o[j] = -1, -1
            if s > 0:
                eu[i], ev[j] = 2, 2
            else:
                eu[j], ev[i] = 2, 2
            loc = [o, o + eu, o + eu + ev, o + ev]
            ids = [corner.setdefault(tuple(int(x) for x in p), len(corner)) for p in loc]
            b.add(QUAD, None, ids, h * np.array(loc))
            b.piece += 1
    return b.finish()


def plane_patches(width: float, length: float, axis: str = "Z") -> ShapePatches:
    """One flat quad facing +axis: ``width`` along x (z for axis X), ``length`` along y
    (z for axis Y), as UsdGeomPlane specifies."""
    ax = {"X": 0, "Y": 1, "Z": 2}[axis]
    wdir = 2 if axis == "X" else 0
    ldir = 2 if axis == "Y" else 1
    w, ln = np.zeros(3), np.zeros(3)
    w[wdir], ln[ldir] = 0.5 * width, 0.5 * length
    n = np.cross(w, ln)
    if n[ax] < 0:
        w = -w
    pts = np.array([-w - ln, w - ln, w + ln, -w + ln])
    b = _Builder()
    b.add(QUAD, None, [0, 1, 2, 3], pts)
    return b.finish()
