"""Basis names, their projectors beyond the core ones, and operations on any field.

Names: ``constant``, ``bilinear``, ``bilinear-nodal`` (core, :mod:`usdrad.project`),
``legendre:K`` with K = 0..3 (:mod:`usdrad.legendre`) and ``haar`` or ``haar:EPS``
(:mod:`usdrad.haar`; EPS drops details below that fraction of the brightest leaf).
"""

from __future__ import annotations

import numpy as np

from . import mesh, project
from .errors import UsdradError
from .sampling import grid_shape
from .scene import QUAD, Scene

CORE = ("constant", "bilinear", "bilinear-nodal")
HELP = ("constant, bilinear, bilinear-nodal, legendre:K (K = 0..3), haar, haar:EPS "
        "(drop Haar details below EPS times the brightest value)")


def parse(basis: str) -> tuple[str, float | int | None]:
    """``"legendre:2"`` -> ``("legendre", 2)``; ``"haar:0.01"`` -> ``("haar", 0.01)``."""
    from .legendre import MAX_DEGREE

    if basis in CORE:
        return basis, None
    name, _, arg = str(basis).partition(":")
    if name == "legendre":
        try:
            k = int(arg)
        except ValueError:
            k = -1
        if not 0 <= k <= MAX_DEGREE or arg.strip() != str(k):
            raise UsdradError(f"unknown basis {basis!r}: legendre needs a degree 0..{MAX_DEGREE}, "
                              "e.g. legendre:2")
        return "legendre", k
    if name == "haar":
        if not arg:
            return "haar", 0.0
        try:
            eps = float(arg)
        except ValueError:
            eps = -1.0
        if not 0.0 <= eps < 1.0:
            raise UsdradError(f"unknown basis {basis!r}: haar:EPS needs 0 <= EPS < 1")
        return "haar", eps
    raise UsdradError(f"unknown basis {basis!r} ({HELP})")


def make_projector(scene: Scene, el: mesh.Elements, vt: mesh.VertexTable, basis: str):
    """Projector for a non-core basis name (``legendre:K``, ``haar[:EPS]``)."""
    from .haar import HaarProjector
    from .legendre import LegendreProjector

    name, arg = parse(basis)
    if name == "legendre":
        return LegendreProjector(scene, el, vt, int(arg))
    if name == "haar":
        return HaarProjector(scene, el, float(arg))
    raise UsdradError(f"basis {basis!r} has no extended projector")


def clamp_field(fld: project.Field) -> project.Field:
    """The Gibbs remedy ``--clamp``: the field made non-negative wherever it is evaluated.

    Vertex and uniform values are clamped (a bilinear interpolant of non-negative vertex
    values is non-negative everywhere); a Legendre field clamps its corner values and every
    later evaluation, and keeps its coefficients untouched in ``radiosity:coeffs``.
    """
    import copy

    out = copy.copy(fld)
    out.values = np.maximum(fld.values, 0.0)
    if hasattr(out, "clamp"):
        out.clamp = True
    if hasattr(out, "info"):
        out.info = dict(fld.info)
    return out


def stderr_at(fld: project.Field, scene: Scene, el: mesh.Elements, vt: mesh.VertexTable,
              rows: np.ndarray, st: np.ndarray) -> np.ndarray:
    """Standard error of a field at reference points ``st`` (n, 2) of elements ``rows``: (n, 3).

    Coefficients are taken as independent (an approximation for the bilinear projection,
    whose coefficients are correlated through the Gram inverse).
    """
    if hasattr(fld, "evaluate_stderr"):
        return fld.evaluate_stderr(scene, el, rows, st)
    if fld.interpolation == "uniform":
        return fld.stderr[rows]
    from .basis import shape

    is_quad = scene.kind[el.patch[rows]] == QUAD
    n = shape(is_quad, st[:, None, :])[:, 0, :]
    ids = vt.corner_ids[rows]
    err = fld.stderr[np.maximum(ids, 0)] * (ids >= 0)[..., None]
    return np.sqrt(np.einsum("na,nac->nc", n**2, err**2))


def batch_index(n: int, batches: int) -> np.ndarray:
    """Batch of each of ``n`` stratified samples: (n,) int64.

    :func:`usdrad.sampling.stratified_square` lays ``n`` samples out as a jittered ``c x r``
    grid where it can, sample ``j c + i`` in column i and row j. ``index % batches`` would put
    whole columns in one batch (for ``c = batches`` every sample of a batch shares its s
    stratum, so a batch knows nothing about how B varies along s, and the matched weights of
    :func:`matched_weights` then bias the higher coefficients). Instead the cells are ordered
    along wrapped diagonals ``i + g j = d (mod c)`` of slope ``g = round(c / r)`` (1 on a
    square grid, 2 on a 2:1 one), each with one cell in every row and spanning the whole
    width, and cut into ``batches`` consecutive runs of equal size (within one): for
    ``batches = c = r`` each batch is one anti-diagonal, a Latin set. Latin-hypercube
    strata (no grid) use ``index % batches``: evenly spaced s strata, t shuffled.
    """
    idx = np.arange(n)
    c, r = grid_shape(n)
    if c:
        i, j = idx % c, idx // c
        order = ((i + round(c / r) * j) % c) * r + j
        return (order * batches) // n
    return idx % batches


def matched_weights(tw: np.ndarray, moments: np.ndarray, batches: int) -> np.ndarray:
    """Test weights of each batch, shifted so that they integrate every test function exactly.

    ``tw`` (e, n, m) are ``w psi_a(x_s)`` of n samples of e elements, ``moments`` (e, m) the
    exact ``int psi_a dA``. Sample s belongs to batch ``batch_index(n, batches)[s]``; each
    batch is scaled to estimate the whole integral alone, then shifted by
    ``(moment - sum) / n_b``, a control variate that makes ``sum_s tw'_a = int psi_a``
    exactly: the constant part of the integrand is then integrated without noise (in a
    projection, the higher coefficients stop carrying the noise of the weights; in Galerkin
    transport energy is conserved, ``K 1 = rho G 1`` wherever every ray hits, where raw
    weights let a high-albedo enclosure amplify their noise by ``1 / (1 - rho)``).
    Returns (e, n, m).
    """
    e, n, m = tw.shape
    b = batch_index(n, batches)
    per = np.bincount(b, minlength=batches).astype(float)
    scale = np.where(per > 0, n / np.maximum(per, 1.0), 0.0)
    out = tw * scale[b][None, :, None]
    sums = np.zeros((e, batches, m))
    np.add.at(sums, (slice(None), b), out)          # (e, batches, m)
    shift = (moments[:, None, :] - sums) / np.maximum(per, 1.0)[None, :, None]
    return out + shift[:, b]
