"""Triangulating polygons of any size. Small ones (up to :data:`EAR_CLIP_MAX` corners) are
ear-clipped as usdrad always did: only ears wound like the normal are cut, which covers
concave faces and keeps a bow-tie's lobe that faces the normal. Bigger convex ones are cut by
halving their corner ring (O(n), well-shaped triangles), other big ones by mapbox earcut
(C++): a face of 100,000 corners reads in a fraction of a second (pure-Python ear clipping
took hours).

A polygon is projected onto the plane of its Newell normal, counter-clockwise; repeated
points are dropped.
"""

from __future__ import annotations

import mapbox_earcut
import numpy as np
from scipy.spatial import ConvexHull, QhullError

#: Polygons up to this many corners are ear-clipped exactly as usdrad always did (so existing
#: bakes keep their meshes, bow-ties included); larger ones by ring halving or earcut.
EAR_CLIP_MAX = 32


def newell_normal(pw: np.ndarray) -> np.ndarray:
    """Newell's (area-weighted) normal of a polygon of points (n, 3): (3,), not normalised."""
    a, b = pw, np.roll(pw, -1, axis=0)
    return np.array([np.sum((a[:, 1] - b[:, 1]) * (a[:, 2] + b[:, 2])),
                     np.sum((a[:, 2] - b[:, 2]) * (a[:, 0] + b[:, 0])),
                     np.sum((a[:, 0] - b[:, 0]) * (a[:, 1] + b[:, 1]))])


def _area2(p2: np.ndarray, t: np.ndarray) -> np.ndarray:
    a, b, c = p2[t[:, 0]], p2[t[:, 1]], p2[t[:, 2]]
    return (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (c[:, 0] - a[:, 0]) * (b[:, 1] - a[:, 1])


#: A polygon whose area is within this fraction of its convex hull's counts as convex (a
#: float32 circle's corners wobble by float32 rounding; a 1e-6 share of area is far below
#: anything a bake resolves).
CONVEX_SLACK = 1e-6


def is_convex(p2: np.ndarray) -> bool:
    """Whether a polygon (n, 2) is convex (to :data:`CONVEX_SLACK` of its area) and
    counter-clockwise, winding once."""
    e = np.roll(p2, -1, axis=0) - p2
    f = np.roll(e, -1, axis=0)
    turn = float(np.sum(np.arctan2(e[:, 0] * f[:, 1] - e[:, 1] * f[:, 0],
                                   np.einsum("ij,ij->i", e, f))))
    if abs(turn - 2 * np.pi) > 1e-6:
        return False
    x, y = p2[:, 0], p2[:, 1]
    area = 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))
    try:
        hull = float(ConvexHull(p2).volume)
    except QhullError:
        return False
    return area >= hull * (1 - CONVEX_SLACK)


def ring_triangles(m: int) -> np.ndarray:
    """Triangles (m - 2, 3) of a convex polygon 0..m-1: every other corner is cut off with
    its two neighbours, then the same on what is left, so triangles stay well shaped."""
    idx = np.arange(m)
    out = []
    while idx.size > 3:
        k = idx.size
        r = min(k // 2, k - 3)
        odd = np.arange(1, 2 * r, 2)
        out.append(np.stack([idx[odd - 1], idx[odd], idx[(odd + 1) % k]], axis=1))
        idx = np.delete(idx, odd)
    out.append(idx[None, :])
    return np.concatenate(out).astype(np.int64)


def ear_clip(p2: np.ndarray) -> np.ndarray:
    """Triangles (k, 3) cut from a polygon (n, 2) as counter-clockwise ears holding no other
    corner, until none is left: lobes wound clockwise are never cut."""
    idx = list(range(len(p2)))
    tris = []

    def area2(a, b, c):
        return (p2[b, 0] - p2[a, 0]) * (p2[c, 1] - p2[a, 1]) - (p2[c, 0] - p2[a, 0]) * (
            p2[b, 1] - p2[a, 1])

    while len(idx) > 3:
        n = len(idx)
        for i in range(n):
            a, b, c = idx[(i - 1) % n], idx[i], idx[(i + 1) % n]
            if area2(a, b, c) <= 0:
                continue
            if not any(area2(a, b, j) >= 0 and area2(b, c, j) >= 0 and area2(c, a, j) >= 0
                       for j in idx if j not in (a, b, c)):
                tris.append((a, b, c))
                idx.pop(i)
                break
        else:
            break
    if len(idx) == 3 and area2(*idx) > 0:
        tris.append(tuple(idx))
    return np.array(tris, np.int64).reshape(-1, 3)


def triangulate(pw: np.ndarray) -> np.ndarray:
    """Triangles (k, 3) of corner indices covering a polygon of world points (n, 3), each
    wound like the polygon; (0, 3) when it has no area."""
    pw = np.asarray(pw, np.float64)
    n = len(pw)
    none = np.zeros((0, 3), np.int64)
    if n < 3:
        return none
    nrm = newell_normal(pw)
    ln = float(np.linalg.norm(nrm))
    if not ln > 0:
        return none
    nrm /= ln
    t = np.cross(nrm, [1.0, 0, 0] if abs(nrm[0]) < 0.9 else [0, 1.0, 0])
    t /= np.linalg.norm(t)
    b = np.cross(nrm, t)
    p2 = np.stack([(pw - pw[0]) @ t, (pw - pw[0]) @ b], 1)
    # repeated points (equal to rounding of their own size, not the polygon's: a corner
    # at 3e38 leaves the others distinct) are dropped (no triangle can use them)
    size = np.maximum(np.linalg.norm(p2, axis=1), np.linalg.norm(np.roll(p2, -1, axis=0), axis=1))
    keep = np.flatnonzero(np.linalg.norm(p2 - np.roll(p2, -1, axis=0), axis=1) >
                          1e-12 * np.maximum(size, 1e-300))
    if keep.size < 3:
        return none
    q = p2[keep]
    if len(q) <= EAR_CLIP_MAX:
        tris = ear_clip(q)
    elif is_convex(q):
        tris = ring_triangles(len(q))
    else:
        tris = mapbox_earcut.triangulate_float64(
            np.ascontiguousarray(q), np.array([len(q)], np.uint32)).astype(np.int64)
        tris = tris.reshape(-1, 3)
    a2 = _area2(q, tris)
    # the triangulator's winding is the sign of the total; a triangle against it is a fold
    # (a near-collinear run of float32-rounded corners on a nearly convex ring) that covers
    # nothing, and is dropped rather than flipped onto area already covered
    if np.sum(a2) < 0:
        tris, a2 = tris[:, [0, 2, 1]], -a2
    return keep[tris[a2 > 0]]
