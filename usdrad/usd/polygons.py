"""Triangulating polygons of any size: convex ones by halving their vertex ring (O(n)),
others with mapbox earcut (C++). Vectorised numpy throughout, so a face of 100,000 corners
reads in a fraction of a second.

A polygon is projected onto the plane of its Newell normal, counter-clockwise; repeated
points are dropped. A self-intersecting polygon (a bow-tie) keeps only the triangles of its
counter-clockwise lobes, as a renderer that fills by the non-zero rule facing the normal
would show it: the lobes wound the other way face away and are left out.
"""

from __future__ import annotations

import mapbox_earcut
import numpy as np

#: Winding numbers of earcut's triangles are checked (O(n^2)) up to this many corners: enough
#: for hand-made n-gons; larger polygons are taken to be simple.
WINDING_CHECK_MAX = 256


def newell_normal(pw: np.ndarray) -> np.ndarray:
    """Newell's (area-weighted) normal of a polygon of points (n, 3): (3,), not normalised."""
    a, b = pw, np.roll(pw, -1, axis=0)
    return np.array([np.sum((a[:, 1] - b[:, 1]) * (a[:, 2] + b[:, 2])),
                     np.sum((a[:, 2] - b[:, 2]) * (a[:, 0] + b[:, 0])),
                     np.sum((a[:, 0] - b[:, 0]) * (a[:, 1] + b[:, 1]))])


def _area2(p2: np.ndarray, t: np.ndarray) -> np.ndarray:
    a, b, c = p2[t[:, 0]], p2[t[:, 1]], p2[t[:, 2]]
    return (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (c[:, 0] - a[:, 0]) * (b[:, 1] - a[:, 1])


def is_convex(p2: np.ndarray) -> bool:
    """Whether a polygon (n, 2) is convex and counter-clockwise, winding once."""
    e = np.roll(p2, -1, axis=0) - p2
    f = np.roll(e, -1, axis=0)
    cross = e[:, 0] * f[:, 1] - e[:, 1] * f[:, 0]
    dot = np.einsum("ij,ij->i", e, f)
    if np.any(cross < 0):
        return False
    turn = float(np.sum(np.arctan2(cross, dot)))
    return abs(turn - 2 * np.pi) < 1e-6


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


def winding_numbers(p2: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Winding number of the polygon (n, 2) around each point (k, 2): (k,) int."""
    a = p2[None, :, :] - q[:, None, :]
    b = np.roll(p2, -1, axis=0)[None, :, :] - q[:, None, :]
    cross = a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]
    up = (a[..., 1] <= 0) & (b[..., 1] > 0) & (cross > 0)
    down = (a[..., 1] > 0) & (b[..., 1] <= 0) & (cross < 0)
    return np.sum(up, axis=1) - np.sum(down, axis=1)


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
    # repeated points are dropped (no triangle can use them)
    scale = max(float(np.ptp(p2, axis=0).max()), 1e-300)
    keep = np.flatnonzero(np.linalg.norm(p2 - np.roll(p2, -1, axis=0), axis=1) > 1e-12 * scale)
    if keep.size < 3:
        return none
    q = p2[keep]
    if is_convex(q):
        tris = ring_triangles(len(q))
    else:
        tris = mapbox_earcut.triangulate_float64(
            np.ascontiguousarray(q), np.array([len(q)], np.uint32)).astype(np.int64)
        tris = tris.reshape(-1, 3)
        if tris.size and len(q) <= WINDING_CHECK_MAX:
            centre = q[tris].mean(axis=1)
            tris = tris[winding_numbers(q, centre) > 0]
    a2 = _area2(q, tris)
    tris = np.where((a2 < 0)[:, None], tris[:, [0, 2, 1]], tris)
    tris = tris[np.abs(a2) > 0]
    return keep[tris]
