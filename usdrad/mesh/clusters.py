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

#: Cube-map cells per face side for the normal bound (2: cells about 45 degrees across).
NORMAL_BINS = 2

#: A cluster of two or more faces takes ``samples * SAMPLE_GAIN`` samples: its one value
#: stands for many faces (a face had ``samples``), and equal budgets per cluster give the
#: lowest mean relative error for the rays spent (a small cluster is as visible a value as
#: a big one). Clusters of one face keep ``samples``.
SAMPLE_GAIN = 8

#: Clusters of two or more faces are baked in two passes of the same total budget (their
#: ``samples * SAMPLE_GAIN``): a pilot of ``1 / PILOT_DIVISOR`` of it measures each
#: cluster's relative spread, and the main pass shares the rest by :func:`main_counts`
#: (the pilot's samples are used for nothing else, so the estimate stays unbiased).
#: 0 (the default) switches the pilot off: every cluster takes its budget in one pass. On
#: the chess set a pilot of 1/8 bought nothing (docs/elements.md, "The budget"): the mean is
#: carried by dim clusters a pilot sees no light on.
PILOT_DIVISOR = 0

#: No cluster's main pass takes fewer than ``1 / FLOOR_DIVISOR`` of its budget.
FLOOR_DIVISOR = 8

#: Relative rounding allowed in ``value <= stderr``: one path in n is exactly that
#: (mean x / n, stderr x / n) up to the sums' rounding.
UNLIT_ROUNDING = 1e-9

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


def _row_ids(cols: list[np.ndarray]) -> np.ndarray:
    """Ids of the distinct rows of int64 columns ``cols`` (each (n,)): (n,) int64 (a
    lexsort; ``np.unique(axis=0)`` sorts rows through generic comparisons, ~10x slower)."""
    n = cols[0].size
    if n == 0:
        return np.zeros(0, np.int64)
    order = np.lexsort(cols[::-1])
    new = np.zeros(n, bool)
    new[0] = True
    for c in cols:
        cs = c[order]
        new[1:] |= cs[1:] != cs[:-1]
    ids = np.empty(n, np.int64)
    ids[order] = np.cumsum(new) - 1
    return ids


def _material_key(scene: Scene, patch: np.ndarray) -> np.ndarray:
    """One id per distinct (albedo, emission, texture binding) of ``patch``: (E,) int64."""
    bits = [np.ascontiguousarray(a[:, k]).view(np.int64) for a in
            (scene.albedo[patch], scene.emission[patch]) for k in range(3)]
    return _row_ids(bits + [scene.texture[patch][:, k].astype(np.int64) for k in range(3)])


#: Clusters below this fraction of the element area join a neighbour of the same prim,
#: group, side and material whose mean normal is within ``MERGE_COS`` of theirs (the world
#: grid and the normal cells cut a surface into pieces of every size).
MERGE_BELOW = 0.5
MERGE_COS = float(np.cos(np.radians(60.0)))
#: Rounds of merging small clusters.
MERGE_ROUNDS = 4


def build(scene: Scene, el: Elements, size: float, bins: int = NORMAL_BINS) -> np.ndarray:
    """Cluster of every element: (E,) int64 ids in ``0..C-1`` (elements that are not
    :func:`eligible` are clusters of their own), numbered by their first element."""
    e = len(el)
    if e == 0:
        return np.zeros(0, np.int64)
    area = face_areas(scene, el)
    ok = eligible(scene, el, size, area)
    rows = np.flatnonzero(ok)
    label = np.full(e, -1, np.int64)
    if rows.size:
        sub = el.take(rows)
        c = centroids(scene, sub)
        normal = c.normal[:, 0]
        cell = np.floor((c.x[:, 0] - scene.bounds[0]) / size).astype(np.int64)
        like = _row_ids([scene.prim[sub.patch].astype(np.int64),
                         scene.group[sub.patch].astype(np.int64),
                         (scene.sign[sub.patch] > 0).astype(np.int64),
                         _material_key(scene, sub.patch)])
        kid = _row_ids([like, _normal_cells(normal, bins), cell[:, 0], cell[:, 1], cell[:, 2]])
        a, b = _adjacent(scene, sub)
        a, b = a[like[a] == like[b]], b[like[a] == like[b]]
        comp = _components(rows.size, a[kid[a] == kid[b]], b[kid[a] == kid[b]])
        for _ in range(MERGE_ROUNDS):
            comp = _merge_small(comp, a, b, area[rows], normal, MERGE_BELOW * size * size)
        label[rows] = comp
    single = np.flatnonzero(label < 0)
    label[single] = label.max(initial=-1) + 1 + np.arange(single.size)
    # number clusters by their first element: the ids follow the element order
    first = np.full(int(label.max()) + 1, e, np.int64)
    np.minimum.at(first, label, np.arange(e))
    rank = np.empty_like(first)
    rank[np.argsort(first, kind="stable")] = np.arange(first.size)
    return rank[label]


def _components(n: int, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Connected components of ``n`` nodes joined by edges ``a``-``b``: (n,) int64 ids."""
    g = sp.coo_matrix((np.ones(a.size, np.int8), (a, b)), shape=(n, n))
    return connected_components(g, directed=False)[1].astype(np.int64)


def _merge_small(comp: np.ndarray, a: np.ndarray, b: np.ndarray, area: np.ndarray,
                 normal: np.ndarray, small: float) -> np.ndarray:
    """One round of small clusters joining their biggest alike neighbour.

    ``comp`` (n,) cluster ids, ``a``-``b`` (m,) edges between faces of one prim, group, side
    and material, ``area`` (n,), ``normal`` (n, 3) per face; a cluster of area below
    ``small`` joins the biggest neighbouring cluster whose mean normal is within
    ``MERGE_COS`` of its own. Returns the new ids (n,)."""
    nc = int(comp.max(initial=-1)) + 1
    c_area = np.bincount(comp, area, nc)
    c_n = np.stack([np.bincount(comp, area * normal[:, k], nc) for k in range(3)], 1)
    c_n /= np.maximum(np.linalg.norm(c_n, axis=1, keepdims=True), 1e-300)
    ca, cb = np.concatenate([comp[a], comp[b]]), np.concatenate([comp[b], comp[a]])
    go = (ca != cb) & (c_area[ca] < small) & (np.einsum("ij,ij->i", c_n[ca], c_n[cb]) >= MERGE_COS)
    ca, cb = ca[go], cb[go]
    if ca.size == 0:
        return comp
    # per small cluster, its biggest partner (ties: the lower id)
    order = np.lexsort((cb, -c_area[cb], ca))
    ca, cb = ca[order], cb[order]
    head = np.ones(ca.size, bool)
    head[1:] = ca[1:] != ca[:-1]
    return _components(nc, ca[head], cb[head])[comp]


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
    r2, q0, q1 = _corner_patch_edges(scene, sub, pts, prim)
    rows, p0, p1 = np.concatenate([rows, r2]), np.concatenate([p0, q0]), np.concatenate([p1, q1])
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


def _corner_patch_edges(scene: Scene, sub: Elements, pts: np.ndarray,
                        prim: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The source edges of n-gons cut into corner patches (a subdivision surface's triangles
    and n-gons, n != 4: each patch keeps only its corner as a source point). Without them
    such patches meet their neighbours at no source edge, and every triangle of a mesh
    clustered alone with its own corners. The patches of one face follow its corners in
    order, so the face's edge i runs from corner i to corner i + 1 (assigned to patch i).
    Returns rows (k,) and the edges' two source points (k,), (k,)."""
    part = np.flatnonzero((pts[:, 0] >= 0) & np.all(pts[:, 1:] < 0, axis=1))
    none = np.zeros(0, np.int64)
    if part.size == 0:
        return none, none, none
    face = scene.face[sub.patch[part]].astype(np.int64)
    key = np.stack([prim[part], face], axis=1)
    order = np.lexsort((part, face, prim[part]))
    part, key = part[order], key[order]
    start = np.ones(part.size, bool)
    start[1:] = np.any(key[1:] != key[:-1], axis=1)
    first = np.maximum.accumulate(np.where(start, np.arange(part.size), 0))
    last = np.r_[np.flatnonzero(start)[1:], part.size] - 1
    nxt = np.arange(1, part.size + 1)
    end = np.zeros(part.size, bool)
    end[last] = True
    nxt[end] = first[end]        # the last corner closes the face onto its first
    a, b = pts[part, 0], pts[part[nxt], 0]
    ok = a != b
    return part[ok], a[ok], b[ok]


def sizes(cluster: np.ndarray) -> np.ndarray:
    """Faces per cluster: (C,) int64."""
    return np.bincount(cluster).astype(np.int64)


def cluster_samples(cluster: np.ndarray, samples: np.ndarray) -> np.ndarray:
    """Samples of each cluster (``cluster`` (E,) compact ids): ``samples`` (E,) per
    element -> (C,) int64, the first element's count, times ``SAMPLE_GAIN`` for clusters of
    two or more faces."""
    k = sizes(cluster)
    first = np.full(k.size, cluster.size, np.int64)
    np.minimum.at(first, cluster, np.arange(cluster.size))
    return samples[first] * np.where(k > 1, SAMPLE_GAIN, 1)


def lit_values(lum: np.ndarray, err: np.ndarray) -> np.ndarray:
    """Whether each value (luminance ``lum`` (k,), standard error ``err`` (k,)) is lit: above
    zero by more than its standard error, or positive with an unknown one (one sample).
    A value zero within its standard error is *unlit*: nothing reaches it, or one path in
    all its samples did (relative error exactly 1 whatever the count)."""
    return (lum > err * (1 + UNLIT_ROUNDING)) | ((lum > 0) & ~np.isfinite(err))


def main_counts(budget: np.ndarray, pilot: np.ndarray, lum: np.ndarray,
                err: np.ndarray) -> np.ndarray:
    """Samples of each cluster's main pass (C,) int64 from its pilot: ``budget`` (C,) the
    clusters' whole budgets, ``pilot`` (C,) the pilot's counts, ``lum`` / ``err`` (C,) the
    pilot's luminance and standard error.

    With r_i = sigma_i / mu_i the relative spread of one sample (``err sqrt(n) / lum``), the
    mean over clusters of the relative standard error ``r_i / sqrt(n_i)`` for a total of N
    samples (equal cost per sample) is least at ``n_i ~ r_i^(2/3)`` (Lagrange: d/dn_i of
    ``r_i n_i^(-1/2)`` equal for all i). A cluster the pilot finds unlit
    (:func:`lit_values`: zero within its standard error) has no spread to measure and may be
    dim rather than black: it keeps its whole budget less the pilot, as without a pilot.
    The lit clusters share the rest of theirs: each first gets its floor
    (``budget / FLOOR_DIVISOR``), the remainder goes by ``r^(2/3)``. The counts sum to the
    budget less the pilot, up to rounding."""
    out = np.maximum(budget - pilot, 0).astype(np.int64)
    lit = lit_values(lum, err) & np.isfinite(err)
    floor = np.maximum(2, budget // FLOOR_DIVISOR)
    rest = float(np.sum(out[lit]) - np.sum(floor[lit]))
    if rest <= 0 or not np.any(lit):
        return out
    r = err[lit] * np.sqrt(pilot[lit]) / lum[lit]
    w = r ** (2 / 3)
    out[lit] = floor[lit] + np.floor(rest * w / w.sum() + 0.5).astype(np.int64)
    return out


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


def value_areas(scene: Scene, el: Elements, field, rows: np.ndarray) -> np.ndarray | None:
    """Surface area each of ``field``'s value rows ``rows`` (k,) (from :func:`value_rows`)
    stands for: a cluster's summed face areas, an element's area; (k,) float64. None where
    the values are not per element or cluster (vertex, Legendre coefficients)."""
    n = len(field.values)
    if field.interpolation != "uniform" or n != len(el):
        return None
    area = face_areas(scene, el)
    if el.cluster is None:
        return area[rows]
    cid = compact(el.cluster)
    return np.bincount(cid, weights=area)[cid[rows]]


def quarters(scene: Scene, el: Elements, cluster: np.ndarray) -> np.ndarray:
    """Each cluster cut in two across each of its two longest extents: (E,) int64 ids
    ``4 c + 2 s1 + s2``.

    ``s1`` (``s2``) says on which side of the cluster's area median along the first (second)
    principal axis of its area-weighted face centroids a face lies (``cluster`` (E,) compact
    ids); a cluster of one face keeps 0, and a cut that would leave a side empty puts the last
    face along the axis on the other side."""
    e = len(el)
    if e == 0:
        return np.zeros(0, np.int64)
    x = centroids(scene, el).x[:, 0]
    a = np.maximum(face_areas(scene, el), 1e-300)
    nc = int(cluster.max()) + 1
    tot = np.bincount(cluster, a, nc)
    mean = np.stack([np.bincount(cluster, a * x[:, k], nc) for k in range(3)], 1) / tot[:, None]
    d = x - mean[cluster]
    cov = np.zeros((nc, 3, 3))
    np.add.at(cov, cluster, a[:, None, None] * d[:, :, None] * d[:, None, :])
    vec = np.linalg.eigh(cov)[1]                         # eigenvalues ascending
    k = sizes(cluster)
    out = 4 * cluster
    for bit, col in ((2, 2), (1, 1)):
        t = np.einsum("ij,ij->i", d, vec[cluster][:, :, col])
        out += bit * _median_side(t, a, cluster, tot, k)
    return out


def _median_side(t: np.ndarray, a: np.ndarray, cluster: np.ndarray, tot: np.ndarray,
                 k: np.ndarray) -> np.ndarray:
    """0/1 per face: past its cluster's area median along ``t`` (E,): (E,) int64."""
    e = t.size
    nc = tot.size
    order = np.lexsort((t, cluster))
    c = cluster[order]
    cum = np.cumsum(a[order])
    start = np.searchsorted(c, np.arange(nc))
    before = np.concatenate([[0.0], cum])[start][c]
    side = np.empty(e, np.int64)
    side[order] = (cum - 0.5 * a[order] - before) >= 0.5 * tot[c]
    side[k[cluster] == 1] = 0
    n1 = np.bincount(cluster, side, nc)
    fix = (k > 1) & ((n1 == 0) | (n1 == k))
    if np.any(fix):
        last = order[np.concatenate([start[1:], [e]]) - 1]   # the last face along t
        side[np.isin(cluster, np.flatnonzero(fix))] = 0
        side[last[fix]] = 1
    return side
