"""Continuous piecewise (bi)linear fields.

* ``bilinear``: the true L2 projection ``G c = b`` with the exact |J|-weighted sparse Gram
  matrix, hanging nodes constrained to their edge's mean. Standard errors come from K
  independent batches of the samples (each solved exactly), so they include the Gram
  inverse's amplification of noise.
* ``bilinear-nodal``: B estimated at each vertex (interpolation instead of projection).
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from .. import mesh
from ..scene import QUAD, Scene
from . import shape_functions
from .basis import Basis, Functions
from .batches import batch_index, matched_weights
from .field import VertexField

BATCHES = 8


def assemble_gram(scene: Scene, el: mesh.Elements, vt: mesh.VertexTable,
                  mass: np.ndarray | None = None) -> sp.csr_matrix:
    """Global Gram matrix over all vertices (hanging ones included): (V, V) sparse.

    ``mass`` (E, 4, 4) are the element mass matrices when already computed."""
    m = shape_functions.element_mass(scene, el) if mass is None else mass
    ids = vt.corner_ids
    ok = ids >= 0
    rows = np.broadcast_to(ids[:, :, None], m.shape)
    cols = np.broadcast_to(ids[:, None, :], m.shape)
    keep = ok[:, :, None] & ok[:, None, :]
    return sp.csr_matrix((m[keep], (rows[keep], cols[keep])), shape=(vt.n, vt.n))


class BilinearProjector:
    """Continuous (bi)linear L2 projection, ``(C^T G C) c = C^T b``."""

    def __init__(self, scene: Scene, el: mesh.Elements, vt: mesh.VertexTable,
                 batches: int = BATCHES):
        self.scene, self.el, self.vt = scene, el, vt
        self.k = batches
        self.mass = shape_functions.element_mass(scene, el)   # (E, 4, 4), reused by finish()
        self.moments = self.mass.sum(axis=2)        # int N_a dA: the exact test-weight sums
        self.b = np.zeros((vt.n + 1, batches, 3))  # last row absorbs absent triangle corners

    def add(self, rows: np.ndarray, st: np.ndarray, w: np.ndarray, values: np.ndarray) -> None:
        """Samples as for :meth:`ConstantProjector.add`.

        Samples form ``k`` Latin batches of the stratified grid, each estimating ``b`` alone.
        Within a batch the test weights ``w N_a`` are shifted to integrate each ``N_a`` exactly
        (a control variate): a constant B is then projected without noise, and the spread of
        the batch solutions measures the error of the rest.
        """
        self.add_partial(rows, self.partial(self.scene, self.el.take(rows), st, w, values,
                                            self.k, self.moments[rows]))

    @staticmethod
    def partial(scene: Scene, sub: mesh.Elements, st: np.ndarray, w: np.ndarray,
                values: np.ndarray, batches: int = BATCHES,
                moments: np.ndarray | None = None) -> np.ndarray:
        """Each element's share of every batch's right-hand side, (e, 4, batches, 3), from
        its samples alone (``moments`` (e, 4): ``int N_a dA``, computed when not given)."""
        n = w.shape[1]
        if moments is None:
            moments = shape_functions.element_mass(scene, sub).sum(axis=2)
        is_quad = scene.kind[sub.patch] == QUAD
        raw = shape_functions.shape(is_quad, st) * w[..., None]
        batch = batch_index(n, batches)
        per = np.bincount(batch, minlength=batches).astype(float)
        tw = raw * np.where(per > 0, n / np.maximum(per, 1.0), 0.0)[batch][None, :, None]
        # weights that already integrate every N_a (a quadrature rule) stay as they are
        exact = np.all(np.abs(raw.sum(1) - moments) <= 1e-10 * np.abs(moments).max(), axis=1)
        if not np.all(exact):
            tw = np.where(exact[:, None, None], tw, matched_weights(raw, moments, batches))
        onehot = np.zeros((n, batches))
        onehot[np.arange(n), batch] = 1.0
        return np.einsum("ena,enc,nk->eakc", tw, values, onehot)

    def add_partial(self, rows: np.ndarray, be: np.ndarray) -> None:
        ids = self.vt.corner_ids[rows]
        ids = np.where(ids >= 0, ids, self.vt.n)
        np.add.at(self.b, ids.reshape(-1), be.reshape(-1, self.k, 3))

    def finish(self) -> VertexField:
        c = self.vt.constraint_matrix()
        g = assemble_gram(self.scene, self.el, self.vt, self.mass)
        gc = (c.T @ g @ c).tocsc()
        rhs = c.T @ self.b[:-1].reshape(self.vt.n, -1)
        lu = spla.splu(gc)
        sol = lu.solve(np.asarray(rhs))
        free = sol.reshape(-1, self.k, 3)
        allv = (c @ free.reshape(free.shape[0], -1)).reshape(-1, self.k, 3)
        valid = self.k > 1
        mean = allv.mean(axis=1)
        err = allv.std(axis=1, ddof=1) / np.sqrt(self.k) if valid else np.full_like(mean, np.inf)
        return VertexField(mean, err)


def nodal_targets(scene: Scene, el: mesh.Elements, vt: mesh.VertexTable):
    """Where ``bilinear-nodal`` evaluates B: every vertex, nudged a hair into its home element.

    The nudge keeps rays from a corner point from starting exactly on the adjacent surface.

    Returns
    -------
    x : (V, 3), normal : (V, 3), patch : (V,)
    """
    pts = mesh.vertex_points(scene, el, vt)
    cen = mesh.centroids(scene, el.take(vt.home_element)).x[:, 0]
    x = pts.x[:, 0]
    d = cen - x
    dn = np.linalg.norm(d, axis=1, keepdims=True)
    nudge = 1e-4 * scene.diagonal
    x = x + d / np.maximum(dn, 1e-300) * np.minimum(dn, nudge)
    return x, pts.normal[:, 0], el.patch[vt.home_element]


def field_from_nodal(samples: np.ndarray) -> VertexField:
    """Per-vertex field from point samples (V, n, 3)."""
    n = samples.shape[1]
    mean = samples.mean(axis=1)
    err = samples.std(axis=1, ddof=1) / np.sqrt(n) if n > 1 else np.full_like(mean, np.inf)
    return VertexField(mean, err)


class _VertexBasis(Basis):
    """What the vertex bases share: moments per welded vertex (``--method shoot``)."""

    interpolation = "vertex"

    def moment_size(self, el, vt) -> int:
        return vt.n + 1   # the last row absorbs absent triangle corners

    def moment_terms(self, scene, el, vt, rows, st):
        ids = vt.corner_ids[rows]
        phi = shape_functions.shape(scene.kind[el.patch[rows]] == QUAD, st[:, None, :])[:, 0]
        return np.where(ids >= 0, ids, vt.n), phi

    @staticmethod
    def _with_emission(scene, el, vt, per, emission):
        """A projector of ``per.shape[0]`` batches and the moments ``per`` with the
        emission's exact moments added, (K, V + 1, 3)."""
        proj = BilinearProjector(scene, el, vt, batches=per.shape[0])
        ids = np.where(vt.corner_ids >= 0, vt.corner_ids, vt.n)
        exact = np.zeros((vt.n + 1, 3))
        np.add.at(exact, ids.ravel(),
                  (proj.moments[..., None] * emission[:, None, :]).reshape(-1, 3))
        return proj, per + exact[None]


class BilinearBasis(_VertexBasis):
    """``bilinear``: the continuous (bi)linear L2 projection."""

    name = syntax = "bilinear"
    help = "bilinear: continuous L2 projection (vertex primvar)"

    def projector(self, scene, el, vt):
        return BilinearProjector(scene, el, vt)

    def partial(self, scene, sub, st, w, values):
        return BilinearProjector.partial(scene, sub, st, w, values)

    def from_moments(self, scene, el, vt, per, emission):
        proj, b = self._with_emission(scene, el, vt, per, emission)
        proj.b = b.transpose(1, 0, 2).copy()
        return proj.finish()

    def functions(self, scene, el, vt) -> Functions:
        """One hat function per welded vertex (raw dof: the vertex), hanging ones
        constrained to their edge's mean; an absent triangle corner is dof 0 with value 0."""
        home = vt.home_element

        def dofs(rows, st):
            is_quad = scene.kind[el.patch[rows]] == QUAD
            ids = vt.corner_ids[rows]
            return np.where(ids >= 0, ids, 0), shape_functions.shape(is_quad, st) * \
                (ids >= 0)[:, None, :]

        return Functions(vt.n, vt.constraint_matrix().tocsr(), assemble_gram(scene, el, vt), 4,
                         shape_functions.element_mass(scene, el).sum(axis=2),  # they sum to 1
                         dofs, lambda values: values[home])


class NodalBasis(_VertexBasis):
    """``bilinear-nodal``: B estimated at each vertex (:func:`nodal_targets`), no
    projection."""

    name = syntax = "bilinear-nodal"
    help = "bilinear-nodal: B evaluated at the vertices (vertex primvar)"
    nodal = True

    def from_moments(self, scene, el, vt, per, emission):
        """Lumped mass, ``sum_v phi_v B / int phi_v`` on the free vertices (a hat-weighted
        mean of the vertex's neighbourhood: never negative, as nodal values are not)."""
        proj, b = self._with_emission(scene, el, vt, per, emission)
        k = per.shape[0]
        c = vt.constraint_matrix()
        g = (c.T @ assemble_gram(scene, el, vt, proj.mass) @ c).tocsr()
        lumped = np.asarray(g.sum(axis=1)).ravel()
        rhs = np.asarray(c.T @ b[:, :-1].transpose(1, 0, 2).reshape(vt.n, -1))
        free = rhs / np.maximum(lumped, 1e-300)[:, None]
        allv = np.asarray(c @ free).reshape(vt.n, k, 3)
        return VertexField(allv.mean(axis=1), allv.std(axis=1, ddof=1) / np.sqrt(k))


BILINEAR = BilinearBasis("bilinear")
