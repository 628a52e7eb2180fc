"""Face clusters: faces below the element size grouped into elements of about that size.

A dense mesh (a modelled chess piece: tens of thousands of faces a few millimetres across)
would otherwise get one element, one estimate and one noise per face. A cluster is a set
of level-0 elements (whole faces) that are

* connected (faces sharing a source edge, or parts of one source face),
* of one prim, one smoothing group (creases and material changes start a new one), one side
  and one albedo / emission / texture binding,
* of bounded normal spread: their normals fall in one cell of a cube map split
  ``NORMAL_BINS`` x ``NORMAL_BINS`` per face (cells about 90 / NORMAL_BINS degrees across),
* inside one cell of a world grid of the element size,

so that the light on a cluster is alike across its faces. The radiosity of a cluster is one
estimate from sample points stratified over its faces by area (:func:`allocate`), pooled by
the constant projector; faces at or above the element size stay clusters of one, estimated
exactly as without clustering.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components

from ..sampling import combine, uniform
from ..scene import QUAD, SHAPE, Scene
from .geometry import areas, centroids
from .quadtree import Elements

#: Faces whose side (square root of the area) is below this fraction of the element size are
#: clustered; bigger ones are elements (or quadtrees) of their own.
BELOW = 0.5

#: Cube-map cells per face side for the normal bound (3: cells about 30 degrees across).
NORMAL_BINS = 3

#: A cluster of k faces takes ``samples * min(k, SAMPLE_GAIN)`` samples: more than one face
#: had (its one value stands for all of them), far fewer than k faces had together.
SAMPLE_GAIN = 8

#: Stream salt of the clusters' systematic allocation offsets.
_ALLOCATION_SALT = np.uint64(0xC1A5_7E25)


#: Gauss order of the areas that size and weigh faces here (a smooth patch's area to far
#: below the clusters' tolerances, 9x cheaper than the projector's 6 x 6 rule).
AREA_ORDER = 2


def whole_faces(scene: Scene, el: Elements) -> np.ndarray:
    """Whether each element is a whole source face that may be written on the source's own
    topology: level 0 of a flat patch or of a subdivision surface's limit patch (not an
    implicit prim, not a prim baked as refined Loop triangles): (E,) bool."""
    ok = el.level == 0
    if scene.surface is not None:
        ok &= scene.surface[el.patch] != SHAPE
    if scene.refined:
        ok &= ~np.isin(scene.prim[el.patch], np.array(sorted(scene.refined), np.int64))
    return ok


def face_areas(scene: Scene, el: Elements) -> np.ndarray:
    """Areas of elements for sizing and weighing faces (order :data:`AREA_ORDER`): (E,)."""
    return areas(scene, el, order=AREA_ORDER)


def eligible(scene: Scene, el: Elements, size: float, area: np.ndarray | None = None):
    """Whether each element may join a cluster: (E,) bool; :func:`whole_faces` whose side
    (square root of ``area``, default :func:`face_areas`) is below ``BELOW * size``."""
    ok = whole_faces(scene, el)
    area = face_areas(scene, el) if area is None else area
    return ok & (np.sqrt(np.maximum(area, 0.0)) < BELOW * size)


def _normal_cells(n: np.ndarray, bins: int) -> np.ndarray:
    """Cube-map cell of unit normals ``n`` (E, 3): (E,) int64 in [0, 6 * bins**2)."""
    a = np.abs(n)
    axis = np.argmax(a, axis=1)
    rows = np.arange(n.shape[0])
    major = n[rows, axis]
    face = 2 * axis + (major < 0)
    u_ax = (axis + 1) % 3
    v_ax = (axis + 2) % 3
    with np.errstate(invalid="ignore", divide="ignore"):
        u = np.nan_to_num(n[rows, u_ax] / np.abs(major))
        v = np.nan_to_num(n[rows, v_ax] / np.abs(major))
    # equal angles, not equal tangents: cells of about the same angular size
    iu = np.clip(((np.arctan(u) / (np.pi / 2) + 0.5) * bins).astype(np.int64), 0, bins - 1)
    iv = np.clip(((np.arctan(v) / (np.pi / 2) + 0.5) * bins).astype(np.int64), 0, bins - 1)
    return (face * bins + iu) * bins + iv


def _material_key(scene: Scene, patch: np.ndarray) -> np.ndarray:
    """One int64 per distinct (albedo, emission, texture binding) of ``patch``: (E,)."""
    rows = np.concatenate([scene.albedo[patch], scene.emission[patch],
                           scene.texture[patch].astype(np.float64)], axis=1)
    _, key = np.unique(rows, axis=0, return_inverse=True)
    return key.reshape(-1).astype(np.int64)


def build(scene: Scene, el: Elements, size: float, bins: int = NORMAL_BINS) -> np.ndarray:
    """Cluster of every element: (E,) int64 ids in ``0..C-1`` (elements that are not
    :func:`eligible` are clusters of their own), numbered by their first element."""
    e = len(el)
    if e == 0:
        return np.zeros(0, np.int64)
    ok = eligible(scene, el, size)
    rows = np.flatnonzero(ok)
    label = np.full(e, -1, np.int64)
    if rows.size:
        sub = el.take(rows)
        c = centroids(scene, sub)
        cell = np.floor((c.x[:, 0] - scene.bounds[0]) / size).astype(np.int64)
        key = np.stack([scene.prim[sub.patch].astype(np.int64), scene.group[sub.patch],
                        (scene.sign[sub.patch] > 0).astype(np.int64),
                        _material_key(scene, sub.patch), _normal_cells(c.normal[:, 0], bins),
                        cell[:, 0], cell[:, 1], cell[:, 2]], axis=1)
        _, kid = np.unique(key, axis=0, return_inverse=True)
        kid = kid.reshape(-1)
        a, b = _adjacent(scene, sub)
        same = kid[a] == kid[b]
        a, b = a[same], b[same]
        g = sp.coo_matrix((np.ones(a.size, np.int8), (a, b)), shape=(rows.size, rows.size))
        _, comp = connected_components(g, directed=False)
        label[rows] = comp
    single = np.flatnonzero(label < 0)
    label[single] = label.max(initial=-1) + 1 + np.arange(single.size)
    # number clusters by their first element: the ids follow the element order
    first = np.full(int(label.max()) + 1, e, np.int64)
    np.minimum.at(first, label, np.arange(e))
    rank = np.empty_like(first)
    rank[np.argsort(first, kind="stable")] = np.arange(first.size)
    return rank[label]


def _adjacent(scene: Scene, sub: Elements) -> tuple[np.ndarray, np.ndarray]:
    """Pairs of rows of ``sub`` (whole faces) that share a source edge or a source face:
    two (m,) int64."""
    pts = scene.points[sub.patch]
    nv = np.where(scene.kind[sub.patch] == QUAD, 4, 3)
    prim = scene.prim[sub.patch].astype(np.int64)
    rows, k = np.repeat(np.arange(len(sub)), 4), np.tile(np.arange(4), len(sub))
    keep = k < nv[rows]
    rows, k = rows[keep], k[keep]
    p0 = pts[rows, k]
    p1 = pts[rows, (k + 1) % nv[rows]]
    good = (p0 >= 0) & (p1 >= 0) & (p0 != p1)
    rows, p0, p1 = rows[good], p0[good], p1[good]
    edges = np.stack([prim[rows], np.minimum(p0, p1), np.maximum(p0, p1)], axis=1)
    order = np.lexsort(edges.T[::-1])
    es, rs = edges[order], rows[order]
    same = np.all(es[1:] == es[:-1], axis=1)
    a, b = [rs[:-1][same]], [rs[1:][same]]
    # the patches of one source face (an n-gon split into corner patches) belong together
    face = np.stack([prim, scene.face[sub.patch].astype(np.int64)], axis=1)
    fo = np.lexsort(face.T[::-1])
    fs = face[fo]
    fsame = np.all(fs[1:] == fs[:-1], axis=1)
    a.append(fo[:-1][fsame])
    b.append(fo[1:][fsame])
    return np.concatenate(a), np.concatenate(b)


def sizes(cluster: np.ndarray) -> np.ndarray:
    """Faces per cluster: (C,) int64."""
    return np.bincount(cluster).astype(np.int64)


def cluster_samples(cluster: np.ndarray, samples: np.ndarray) -> np.ndarray:
    """Samples of each cluster (``cluster`` (E,) compact ids): ``samples`` (E,) per
    element -> (C,) int64, the first
    element's count times ``min(faces, SAMPLE_GAIN)`` (clusters of one: unchanged)."""
    k = sizes(cluster)
    first = np.full(k.size, cluster.size, np.int64)
    np.minimum.at(first, cluster, np.arange(cluster.size))
    return samples[first] * np.minimum(k, SAMPLE_GAIN)


def compact(cluster: np.ndarray) -> np.ndarray:
    """Cluster ids renumbered ``0..C-1`` in order (a subset of elements has gaps): (E,)."""
    return np.unique(cluster, return_inverse=True)[1].reshape(-1).astype(np.int64)


def allocate(cluster: np.ndarray, area: np.ndarray, n_cluster: np.ndarray,
             key: np.ndarray) -> np.ndarray:
    """Samples of each element so that its cluster's ``n_cluster`` (C,) are stratified over
    its faces by area: (E,) int64 (``cluster`` (E,) compact ids, ``area`` (E,)).

    Systematic allocation: with the cluster's faces in element order and ``F`` the cumulative
    area fraction, face f takes ``floor(n F_f + U) - floor(n F_(f-1) + U)`` for one uniform
    ``U`` per cluster, so its expected count is exactly ``n A_f / A_c`` and the counts sum to
    ``n``. Given its count a face's samples are uniform over it, so the pooled sample mean is
    an unbiased estimate of the cluster's mean radiosity. A cluster of one face takes all
    ``n``. ``key`` (E,) uint64 names the elements (their random streams) for ``U``.
    """
    e = cluster.size
    if e == 0:
        return np.zeros(0, np.int64)
    order = np.argsort(cluster, kind="stable")
    c = cluster[order]
    a = np.maximum(area[order], 0.0)
    total = np.bincount(c, weights=a, minlength=n_cluster.size)
    cum = np.cumsum(a)
    start = np.searchsorted(c, np.arange(n_cluster.size))
    base = np.concatenate([[0.0], cum])[start]
    hi_frac = (cum - base[c]) / np.where(total > 0, total, 1.0)[c]
    first_key = key[order][np.minimum(start, e - 1)]
    u = uniform(combine(first_key, _ALLOCATION_SALT), np.uint64(0))
    n = n_cluster.astype(np.float64)
    hi = np.floor(n[c] * np.minimum(hi_frac, 1.0) + u[c])
    is_first = np.ones(e, bool)
    is_first[1:] = c[1:] != c[:-1]
    lo = np.where(is_first, np.floor(u[c]), np.concatenate([[0.0], hi[:-1]]))
    # the last face of a cluster closes it exactly at n (rounding of the cumulative sum)
    is_last = np.ones(e, bool)
    is_last[:-1] = c[1:] != c[:-1]
    hi = np.where(is_last, n[c] + np.floor(u[c]), hi)
    out = np.empty(e, np.int64)
    out[order] = (hi - lo).astype(np.int64)
    single = sizes(cluster)[cluster] == 1
    out[single] = n_cluster[cluster[single]]
    return out


def vertex_weights(scene: Scene, el: Elements, cluster: np.ndarray, n_points: int,
                   rows: np.ndarray) -> sp.csr_matrix:
    """W (n_points, C): a vertex value as the area-weighted mean of the clusters of its
    incident faces, ``vertex = W @ cluster_values``; rows sum to 1 (a partition of unity).

    ``rows`` (k,) are the elements of one prim (whole faces); their patches' source points
    index the prim's ``points``."""
    pts = scene.points[el.patch[rows]]
    area = face_areas(scene, el.take(rows))
    nv = np.where(scene.kind[el.patch[rows]] == QUAD, 4, 3)
    ok = (pts >= 0) & (np.arange(4)[None] < nv[:, None])
    r = np.repeat(np.arange(rows.size), 4).reshape(-1, 4)[ok]
    v = pts[ok]
    w = sp.csr_matrix((area[r], (v, cluster[rows][r])),
                      shape=(n_points, int(cluster.max(initial=-1)) + 1))
    w.sum_duplicates()
    tot = np.asarray(w.sum(axis=1)).ravel()
    inv = np.where(tot > 0, 1.0 / np.where(tot > 0, tot, 1.0), 0.0)
    return sp.diags(inv) @ w


def value_rows(el: Elements, field) -> np.ndarray:
    """Rows of ``field.values`` that are distinct estimates: for a uniform field on
    clustered elements one face per cluster, else every row."""
    n = len(field.values)
    if el.cluster is None or field.interpolation != "uniform" or n != len(el):
        return np.arange(n)
    return np.unique(el.cluster, return_index=True)[1]
