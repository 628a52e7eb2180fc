"""Batches of an element's stratified samples, and test weights matched to exact moments.

Standard errors of projected coefficients come from independent batches of the samples;
:func:`matched_weights` shifts each batch's weights so that it integrates every test
function exactly (a control variate).
"""

from __future__ import annotations

import numpy as np

from ..sampling import grid_shape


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
