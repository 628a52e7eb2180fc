"""Element shape functions (bilinear on quads, linear on triangles), Gram matrices of
sampled basis functions and the elements' exact mass matrices; duals.

For a basis ``B_i`` with Gram matrix ``G_ij = <B_i, B_j>``, the duals ``~B_i = sum_j
(G^-1)_ij B_j`` span the same space and satisfy ``<~B_i, B_j> = delta_ij``; the coefficient
of ``f`` is ``c_i = <~B_i, f>``, i.e. ``c = G^-1 b`` with ``b_i = <B_i, f>``.
"""

from __future__ import annotations

import numpy as np

from .. import mesh
from ..scene import QUAD


def gram(phi: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Gram matrix of functions sampled at quadrature points.

    Parameters
    ----------
    phi : (q, k) float64
        Basis function values at the points.
    w : (q,) float64
        Quadrature weights (including any |J|).

    Returns
    -------
    (k, k) float64
    """
    return (phi * w[:, None]).T @ phi


def shape(is_quad: np.ndarray, st: np.ndarray) -> np.ndarray:
    """Element shape functions at reference points.

    Quads: bilinear ``(1-s)(1-t), s(1-t), st, (1-s)t`` for corners (0,0), (1,0), (1,1),
    (0,1). Triangles: linear ``1-s-t, s, t`` and zero for the absent corner 3.

    Parameters
    ----------
    is_quad : (E,) bool
    st : (E, q, 2) float64

    Returns
    -------
    (E, q, 4) float64
    """
    s, t = st[..., 0], st[..., 1]
    q = np.stack([(1 - s) * (1 - t), s * (1 - t), s * t, (1 - s) * t], -1)
    tr = np.stack([1 - s - t, s, t, np.zeros_like(s)], -1)
    return np.where(is_quad[:, None, None], q, tr)


def element_mass(scene, el, order: int = 4) -> np.ndarray:
    """Exact |J|-weighted local mass matrices ``int N_a N_b |J| ds dt``: (E, 4, 4).

    A Gauss rule of ``order`` points per axis integrates the bilinear products exactly on
    planar quads and triangles; on non-planar quads |J| is smooth and the rule converges fast.
    """
    qp, qw, tp, tw = mesh.quadrature(order)
    is_quad = scene.kind[el.patch] == QUAD
    st = np.where(is_quad[:, None, None], qp[None], tp[None])
    w = np.where(is_quad[:, None], qw[None], tw[None])
    jac = mesh.evaluate(scene, el, st).jac
    n = shape(is_quad, st)
    return np.einsum("eq,eqa,eqb->eab", w * jac, n, n)
