"""Per-element orthonormal polynomial bases of total degree <= K (``--basis legendre:K``).

Quads: tensor Legendre polynomials on the element's reference square,
``phi_(i,j)(s,t) = p_i(s) p_j(t)``, ``p_n(x) = sqrt(2n + 1) P_n(2x - 1)``, ``i + j <= K``.
Triangles: the polynomials of total degree <= K on the reference triangle, orthonormalised
(Gram-Schmidt of the monomials ``s^i t^j`` in the same order, done once by a Cholesky
factor of their exact Gram matrix). On the square that procedure gives exactly the tensor
Legendre products, so both domains share one convention: orthonormal under the normalised
reference measure ``ds dt / |reference domain|``, ``phi_0 = 1``.

Functions are numbered by total degree, then by decreasing power of s:
``(0,0), (1,0), (0,1), (2,0), (1,1), (0,2), (3,0), ...`` - the layout of
``primvars:radiosity:coeffs``.

Coefficients are ``c = G^-1 b`` with ``b_a = int phi_a B dA`` and the element Gram matrix
``G_ab = int phi_a phi_b |J| ds dt``. On an affine element |J| is constant and ``G = A I``:
the dual is the primal divided by the area, no solve needed; on a non-planar or
non-parallelogram quad |J| varies and the element's own Gram matrix is used.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass
from functools import cache
from typing import ClassVar

import numpy as np
import scipy.sparse as sp

from .. import mesh
from ..errors import UsdradError
from ..mesh.lookup import reference_coords
from ..scene import QUAD, Scene
from .basis import Basis, Functions
from .batches import batch_index, matched_weights
from .field import Field

MAX_DEGREE = 3


BATCHES = 8


def exponents(k: int) -> list[tuple[int, int]]:
    """The (i, j) powers of the basis functions, in coefficient order."""
    return [(d - j, j) for d in range(k + 1) for j in range(d + 1)]


def n_functions(k: int) -> int:
    return (k + 1) * (k + 2) // 2


def _legendre_1d(x: np.ndarray, k: int) -> np.ndarray:
    """``p_0..p_k`` at ``x`` in [0, 1]: (..., k + 1), orthonormal on [0, 1]."""
    y = 2.0 * x - 1.0
    out = [np.ones_like(y), y]
    for n in range(1, k):
        out.append(((2 * n + 1) * y * out[n] - n * out[n - 1]) / (n + 1))
    p = np.stack(out[: k + 1], axis=-1)
    return p * np.sqrt(2.0 * np.arange(k + 1) + 1.0)


@cache
def _triangle_transform(k: int) -> np.ndarray:
    """T (m, m) with ``phi_a = sum_b T_ab s^i_b t^j_b`` orthonormal on the unit triangle."""
    _, _, tp, tw = mesh.quadrature(k + 2)
    ex = exponents(k)
    mono = np.stack([tp[:, 0] ** i * tp[:, 1] ** j for i, j in ex], axis=1)
    g = (mono * (2.0 * tw)[:, None]).T @ mono
    low = np.linalg.cholesky(g)
    return np.linalg.inv(low)


def quad_values(st: np.ndarray, k: int) -> np.ndarray:
    """Tensor Legendre functions at reference points ``st`` (..., 2): (..., m)."""
    ps = _legendre_1d(st[..., 0], k)
    pt = _legendre_1d(st[..., 1], k)
    return np.stack([ps[..., i] * pt[..., j] for i, j in exponents(k)], axis=-1)


def triangle_values(st: np.ndarray, k: int) -> np.ndarray:
    """Orthonormal triangle polynomials at reference points ``st`` (..., 2): (..., m)."""
    mono = np.stack([st[..., 0] ** i * st[..., 1] ** j for i, j in exponents(k)], axis=-1)
    return mono @ _triangle_transform(k).T


def values(is_quad: np.ndarray, st: np.ndarray, k: int) -> np.ndarray:
    """Basis functions of elements at their reference points.

    Parameters
    ----------
    is_quad : (E,) bool
    st : (E, q, 2) float64

    Returns
    -------
    (E, q, m) float64
    """
    out = np.empty(st.shape[:-1] + (n_functions(k),))
    if np.any(is_quad):
        out[is_quad] = quad_values(st[is_quad], k)
    if not np.all(is_quad):
        out[~is_quad] = triangle_values(st[~is_quad], k)
    return out


def element_gram(scene: Scene, el: mesh.Elements, k: int) -> tuple[np.ndarray, np.ndarray]:
    """Element Gram matrices ``int phi_a phi_b |J| ds dt`` (E, m, m) and an affine mask (E,).

    The Gauss rule is exact for planar elements (|J| is then at most bilinear); on non-planar
    quads it converges fast because |J| is smooth.
    """
    qp, qw, tp, tw = mesh.quadrature(k + 3)
    is_quad = scene.kind[el.patch] == QUAD
    st = np.where(is_quad[:, None, None], qp[None], tp[None])
    w = np.where(is_quad[:, None], qw[None], tw[None])
    jac = mesh.evaluate(scene, el, st).jac
    phi = values(is_quad, st, k)
    g = np.einsum("eq,eqa,eqb->eab", w * jac, phi, phi)
    spread = jac.max(axis=1) - jac.min(axis=1)
    affine = spread <= 1e-10 * np.maximum(jac.max(axis=1), 1e-300)
    return g, affine


def check_gram(scene: Scene, el: mesh.Elements, area: np.ndarray, k: int) -> None:
    """Refuse elements of zero area (E,) (``area``: each element's ``G_00``): their Gram
    matrix is singular."""
    bad = np.flatnonzero(~(area > 1e-14 * max(float(area.max(initial=0.0)), 1e-300)))
    if bad.size:
        p = int(el.patch[bad[0]])
        prim = scene.prims[int(scene.prim[p])].path
        raise UsdradError(f"legendre:{k}: patch {p} (face {int(scene.face[p])}) has a "
                          "zero-area element, so its Gram matrix is singular; remove the "
                          "degenerate face or use --basis constant", prim=prim)


@dataclass
class LegendreField(Field):
    """A ``legendre:K`` field: faceVarying corner values plus the full coefficients.

    Attributes
    ----------
    values, stderr : (C, 3)
        At every output face corner, in ``VertexTable.face_indices`` order.
    coeffs, coeff_stderr : (E, m, 3)
        Coefficients of every element (order of :func:`exponents`).
    degree : int
    extra : dict
        ``radiosity:coeffs`` (uniform, 3m floats a face) for the writer.
    """

    coeffs: np.ndarray = None
    coeff_stderr: np.ndarray = None
    degree: int = 0
    interpolation: ClassVar[str] = "faceVarying"

    @property
    def coefficients(self) -> np.ndarray:
        return self.coeffs

    def evaluate(self, scene: Scene, el: mesh.Elements, vt: mesh.VertexTable,
                 rows: np.ndarray, st: np.ndarray) -> np.ndarray:
        """Field at reference points ``st`` (n, 2) of elements ``rows`` (n,): (n, 3)."""
        phi = values(scene.kind[el.patch[rows]] == QUAD, st[:, None, :], self.degree)[:, 0]
        return self._finish(np.einsum("na,nac->nc", phi, self.coeffs[rows]))

    def evaluate_stderr(self, scene: Scene, el: mesh.Elements, vt: mesh.VertexTable,
                        rows: np.ndarray, st: np.ndarray) -> np.ndarray:
        """Standard error at the points, coefficients taken as independent: (n, 3)."""
        phi = values(scene.kind[el.patch[rows]] == QUAD, st[:, None, :], self.degree)[:, 0]
        return np.sqrt(np.einsum("na,nac->nc", phi**2, self.coeff_stderr[rows] ** 2))

    def value_rows(self, el: mesh.Elements, vt: mesh.VertexTable, on: np.ndarray) -> np.ndarray:
        return np.flatnonzero(np.repeat(on, vt.face_counts))

    def with_element_variance(self, el: mesh.Elements, vt: mesh.VertexTable,
                              var: np.ndarray) -> LegendreField:
        """The variance goes to every corner of the element and to its mean coefficient."""
        out = copy.copy(self)
        rows = np.repeat(np.arange(len(el)), vt.face_counts)
        out.stderr = np.sqrt(self.stderr**2 + var[rows])
        out.coeff_stderr = self.coeff_stderr.copy()
        out.coeff_stderr[:, 0] = np.sqrt(self.coeff_stderr[:, 0] ** 2 + var)
        return out


def corner_reference(scene: Scene, el: mesh.Elements, vt: mesh.VertexTable):
    """Element and reference point of every output face corner: rows (C,), st (C, 2)."""
    rows = np.repeat(np.arange(len(el)), vt.face_counts)
    st = reference_coords(el.take(rows), vt.face_uv)
    return rows, np.clip(st, 0.0, 1.0)


class LegendreProjector:
    """Per-element L2 projection onto ``legendre:K``; standard errors from sample batches."""

    def __init__(self, scene: Scene, el: mesh.Elements, vt: mesh.VertexTable, k: int,
                 batches: int = BATCHES):
        if not 0 <= k <= MAX_DEGREE:
            raise UsdradError(f"legendre:K needs K in 0..{MAX_DEGREE}, got {k}")
        self.scene, self.el, self.vt, self.k = scene, el, vt, k
        self.m = n_functions(k)
        self.batches = batches
        self.gram, self.affine = element_gram(scene, el, k)
        self.area = self.gram[:, 0, 0].copy()
        check_gram(scene, el, self.area, k)
        self.b = np.zeros((len(el), self.m, batches, 3))

    def add(self, rows: np.ndarray, st: np.ndarray, w: np.ndarray, vals: np.ndarray) -> None:
        """Samples of elements ``rows`` (e,): ``st`` (e, n, 2), ``w`` (e, n) area weights,
        ``vals`` (e, n, 3).

        The sample weights are shifted to integrate every basis function exactly
        (:func:`usdrad.bases.matched_weights`), and the element's known constant emission is
        taken out of the samples and added back exactly in :meth:`finish`: without these
        control variates a lamp's or a bright wall's higher-order coefficients carry the noise
        of the sample weights times the whole radiosity."""
        n = w.shape[1]
        vals = vals - self.scene.emission[self.el.patch[rows]][:, None, :]
        phi = values(self.scene.kind[self.el.patch[rows]] == QUAD, st, self.k)
        tw = matched_weights(phi * w[..., None], self.gram[rows, :, 0], self.batches)
        onehot = np.zeros((n, self.batches))
        onehot[np.arange(n), batch_index(n, self.batches)] = 1.0
        self.b[rows] += np.einsum("ena,enc,nk->eakc", tw, vals, onehot)

    def solve(self, b: np.ndarray) -> np.ndarray:
        """Coefficients from moments ``b`` (E, m, ...): dual = primal / A on affine elements."""
        shape = b.shape
        flat = b.reshape(shape[0], self.m, -1)
        out = flat / self.area[:, None, None]
        na = np.flatnonzero(~self.affine)
        if na.size:
            out[na] = np.linalg.solve(self.gram[na], flat[na])
        return out.reshape(shape)

    def finish(self) -> LegendreField:
        c = self.solve(self.b)                       # (E, m, K, 3)
        c[:, 0] += self.scene.emission[self.el.patch][:, None, :]   # phi_0 = 1
        mean = c.mean(axis=2)
        err = c.std(axis=2, ddof=1) / np.sqrt(self.batches) if self.batches > 1 else \
            np.full_like(mean, np.inf)
        rows, st = corner_reference(self.scene, self.el, self.vt)
        is_quad = self.scene.kind[self.el.patch[rows]] == QUAD
        phi = values(is_quad, st[:, None, :], self.k)[:, 0]            # (C, m)
        per_batch = np.einsum("na,nakc->nkc", phi, c[rows])
        corner = per_batch.mean(axis=1)
        corner_err = per_batch.std(axis=1, ddof=1) / np.sqrt(self.batches) \
            if self.batches > 1 else np.full_like(corner, np.inf)
        extra = {"radiosity:coeffs": (mean.reshape(len(self.el), -1), "uniform"),
                 "radiosity:coeffs:stderr": (err.reshape(len(self.el), -1), "uniform")}
        return LegendreField(corner, corner_err, extra=extra, coeffs=mean, coeff_stderr=err,
                             degree=self.k)


@dataclass(frozen=True)
class LegendreBasis(Basis):
    """``legendre:K``: per-element orthonormal polynomials of total degree <= K."""

    degree: int = 0
    name = "legendre"
    syntax = f"legendre:K (K = 0..{MAX_DEGREE})"
    help = (f"legendre:K (K = 0..{MAX_DEGREE}): per-element orthonormal polynomials "
            "(faceVarying primvar plus primvars:radiosity:coeffs)")
    interpolation = "faceVarying"

    @classmethod
    def read(cls, text: str, arg: str | None) -> LegendreBasis:
        try:
            k = int(arg or "")
        except ValueError:
            k = -1
        if not 0 <= k <= MAX_DEGREE or (arg or "").strip() != str(k):
            raise UsdradError(f"unknown basis {text!r}: legendre needs a degree "
                              f"0..{MAX_DEGREE}, e.g. legendre:2")
        return cls(text, k)

    @property
    def per_element(self) -> int:
        """Basis functions per element."""
        return n_functions(self.degree)

    def projector(self, scene, el, vt):
        return LegendreProjector(scene, el, vt, self.degree)

    def moment_size(self, el, vt) -> int:
        return len(el) * self.per_element

    def moment_terms(self, scene, el, vt, rows, st):
        m = self.per_element
        phi = values(scene.kind[el.patch[rows]] == QUAD, st[:, None, :], self.degree)[:, 0]
        return rows[:, None] * m + np.arange(m)[None], phi

    def from_moments(self, scene, el, vt, per, emission):
        k = per.shape[0]
        proj = LegendreProjector(scene, el, vt, self.degree, batches=k)
        proj.b = per.reshape(k, len(el), proj.m, 3).transpose(1, 2, 0, 3).copy()
        return proj.finish()   # adds the emission to phi_0 = 1 exactly

    def functions(self, scene, el, vt) -> Functions:
        """Each element's ``m`` polynomials, raw dof ``m e + a``; the Gram matrix is block
        diagonal (each element's own, :func:`element_gram`)."""
        k, m, e = self.degree, self.per_element, len(el)
        g, _ = element_gram(scene, el, k)
        check_gram(scene, el, g[:, 0, 0], k)
        rr = np.repeat(np.arange(e), m * m) * m
        ii = np.tile(np.repeat(np.arange(m), m), e)
        jj = np.tile(np.tile(np.arange(m), m), e)
        gram = sp.csr_matrix((g.ravel(), (rr + ii, rr + jj)), shape=(e * m, e * m))

        def dofs(rows, st):
            is_quad = scene.kind[el.patch[rows]] == QUAD
            return rows[:, None] * m + np.arange(m)[None], values(is_quad, st, k)

        def of_constant(vals):
            out = np.zeros((len(vals), m, 3))
            out[:, 0] = vals       # phi_0 = 1
            return out.reshape(-1, 3)

        return Functions(e * m, sp.identity(e * m, format="csr"), gram, m, g[:, :, 0].copy(),
                         dofs, of_constant)
