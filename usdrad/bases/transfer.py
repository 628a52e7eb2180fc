"""A field carried from one mesh of a scene onto another: Gauss points of the fine mesh's
elements located in the coarse mesh's, then fed to the coarse basis' own projector."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .. import mesh
from ..errors import UsdradError
from ..scene import QUAD, Scene
from . import parse
from .basis import Basis
from .field import Field


@dataclass
class MeshField:
    """A field together with the mesh it lives on."""

    scene: Scene
    elements: mesh.Elements
    vertices: mesh.VertexTable
    field: Field


#: Gauss points per axis on reference elements when projecting the reference.
QUAD_ORDER = 4


def ancestors(fine: mesh.Elements, coarse: mesh.Elements) -> np.ndarray:
    """Index into ``coarse`` of the leaf that contains each ``fine`` element: (E_f,).

    Raises
    ------
    UsdradError
        Where a fine element is coarser than the coarse mesh there.
    """
    key = coarse.patch.astype(np.int64) * (1 << 50) + coarse.code
    order = np.argsort(key)
    sk = key[order]
    out = np.full(len(fine), -1, np.int64)
    code = fine.code.copy()
    for _ in range(mesh.MAX_LEVEL + 1):
        todo = np.flatnonzero(out < 0)
        if todo.size == 0:
            break
        q = fine.patch[todo].astype(np.int64) * (1 << 50) + code[todo]
        i = np.minimum(np.searchsorted(sk, q), sk.size - 1)
        hit = sk[i] == q
        out[todo[hit]] = order[i[hit]]
        code[todo] >>= 2
        if np.all(code[todo[~hit]] == 0):
            break
    if np.any(out < 0):
        raise UsdradError("the reference mesh is coarser than the bake it is compared with; "
                          "use a finer reference")
    return out


def _to_reference(el: mesh.Elements, uv: np.ndarray) -> np.ndarray:
    """Reference (s, t) in elements ``el`` of patch points ``uv``: (E, q, 2) -> (E, q, 2)."""
    c = el.uvi.astype(np.float64) / mesh.RES
    a = c[:, 1] - c[:, 0]
    b = c[:, 3] - c[:, 0]
    m = np.stack([a, b], -1)                       # (E, 2, 2): columns a, b
    rhs = (uv - c[:, None, 0]).transpose(0, 2, 1)  # (E, 2, q)
    return np.linalg.solve(m, rhs).transpose(0, 2, 1)


@dataclass
class Transfer:
    """Gauss points of the reference elements, located in a coarser mesh.

    Attributes
    ----------
    target : (E_r,) int64   coarse element containing each reference element
    st_ref, st_target : (E_r, q, 2)   the points in both elements' reference frames
    w : (E_r, q)   area weights
    values : (E_r, q, 3)   the reference field there
    """

    target: np.ndarray
    st_ref: np.ndarray
    st_target: np.ndarray
    w: np.ndarray
    values: np.ndarray


def transfer(ref: MeshField, el: mesh.Elements) -> Transfer:
    """Locate the Gauss points of ``ref``'s elements in the coarser (or equal) mesh ``el``."""
    scene, rel = ref.scene, ref.elements
    qp, qw, tp, tw = mesh.quadrature(QUAD_ORDER)
    tri = scene.kind[rel.patch] != QUAD
    st = np.where(tri[:, None, None], tp[None], qp[None])
    wq = np.where(tri[:, None], tw[None], qw[None])
    pts = mesh.evaluate(scene, rel, st)
    target = ancestors(rel, el)
    st_t = _to_reference(el.take(target), pts.uv)
    q = st.shape[1]
    rows = np.repeat(np.arange(len(rel)), q)
    vals = ref.field.evaluate(scene, rel, ref.vertices, rows, st.reshape(-1, 2))
    return Transfer(target, st, st_t, wq * pts.jac, vals.reshape(len(rel), q, 3))


def project_reference(ref: MeshField, tr: Transfer, el: mesh.Elements, vt: mesh.VertexTable,
                      basis: Basis | str) -> Field:
    """The reference projected onto ``basis`` on the mesh ``el`` (its Gauss points fed to the
    basis' own projector as if they were samples); a name, as a layer records it, is read
    by :func:`usdrad.bases.parse`."""
    proj = (parse(basis) if isinstance(basis, str) else basis).projector(ref.scene, el, vt)
    order = np.argsort(tr.target, kind="stable")
    counts = np.bincount(tr.target, minlength=len(el))
    q = tr.w.shape[1]
    # group target elements by how many reference elements they hold (one group when uniform)
    for m in np.unique(counts[counts > 0]):
        rows = np.flatnonzero(counts == m)
        starts = np.concatenate([[0], np.cumsum(counts)])[rows]
        idx = order[(starts[:, None] + np.arange(m)[None]).reshape(-1)]
        for lo in range(0, rows.size, max(1, 4096 // int(m))):
            sl = slice(lo, min(rows.size, lo + max(1, 4096 // int(m))))
            sub = idx.reshape(rows.size, m)[sl].reshape(-1)
            e = rows[sl].size
            proj.add(rows[sl], tr.st_target[sub].reshape(e, m * q, 2),
                     tr.w[sub].reshape(e, m * q), tr.values[sub].reshape(e, m * q, 3))
    return proj.finish()


def element_means(scene, el: mesh.Elements, vt: mesh.VertexTable,
                  fld: Field) -> np.ndarray:
    """Area averages of any field over its elements by Gauss quadrature: (E, 3)."""
    qp, qw, tp, tw = mesh.quadrature(QUAD_ORDER + 1)
    tri = scene.kind[el.patch] != QUAD
    st = np.where(tri[:, None, None], tp[None], qp[None])
    w = np.where(tri[:, None], tw[None], qw[None]) * mesh.evaluate(scene, el, st).jac
    q = st.shape[1]
    rows = np.repeat(np.arange(len(el)), q)
    v = fld.evaluate(scene, el, vt, rows, st.reshape(-1, 2)).reshape(len(el), q, 3)
    return np.einsum("eq,eqc->ec", w, v) / w.sum(1)[:, None]
