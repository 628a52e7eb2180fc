"""A textured dome light as an importance-sampled emitter.

The latlong map (H, W, 3) is a piecewise-constant function of ``(u, v)`` in [0, 1]^2
(column ``floor(u W)``, row ``floor(v H)``); direction in the light's space from polar angle
``theta = pi v`` (from +Y) and longitude ``phi = pi - 2 pi u``:
``(sin theta sin phi, cos theta, sin theta cos phi)``. Texels are chosen with probability
proportional to luminance times ``sin theta`` (their solid angle), a point uniform within the
texel, so the solid-angle density at a direction is ``p_uv / (2 pi^2 sin theta)`` with
``p_uv = H W f_ij / sum f``. Sampling and lookup read the same texels (nearest, no filter), so
next-event samples and cosine rays that escape agree exactly and combine by the balance
heuristic.

:meth:`DomeMap.tables` is the kernels' tuple ``(image (H, W, 3), row_cdf (H,), col_cdf
(H, W), p_uv (H, W), frame (3, 3), inverse (3, 3), sel (1,))``; ``sel`` is the dome's
probability among the emitters (0: no textured dome, and every array empty).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from ..color import LUMA
from ..sampling import search_right

PI = math.pi
_JIT = dict(cache=True, nogil=True, error_model="numpy")


class DomeMap:
    """Sampling tables of one textured :class:`usdrad.scene.DomeLight` (or none).

    Next-event estimation samples the texels by ``max(luminance - mean, 0)`` times their
    solid angle (MIS compensation, Karlik et al. 2019): what the mean leaves over (a dim sky
    around a sun) is found by the cosine rays, which see every direction, so the texel
    samples go where the cosine rays are poor. A map with nothing above its mean (a constant
    one) is sampled by its luminance. Particles, which have no second strategy, take the
    uncompensated distribution (:meth:`tables` with ``compensated=False``).
    """

    def __init__(self, light=None):
        self.light = light
        self._sets = {}
        if light is None:
            self.image = np.zeros((0, 0, 3))
            self.frame = np.eye(3)
            self.inverse = np.eye(3)
            self.integral = np.zeros(3)
            self.sampled = 0.0
            return
        img = np.ascontiguousarray(light.image, np.float64)
        h, w = img.shape[:2]
        edges = np.cos(np.linspace(0.0, PI, h + 1))
        solid = (edges[:-1] - edges[1:]) * (2 * PI / w)          # (H,) solid angle of a texel
        lum = np.maximum(img @ LUMA, 0.0)                         # (H, W)
        self.image = img
        #: RGB ``int L dw`` over the sphere (3,)
        self.integral = np.einsum("hwc,h->c", img, solid)
        mean = float(np.sum(lum * solid[:, None]) / (4 * PI))
        full = lum * solid[:, None]
        excess = np.maximum(lum - mean, 0.0) * solid[:, None]
        if not excess.sum() > 0:
            excess = full
        self._sets = {False: self._distribution(full), True: self._distribution(excess)}
        #: luminance ``int f dw`` that next-event estimation samples (its selection power)
        self.sampled = float(excess.sum())
        self.frame = np.ascontiguousarray(light.frame, np.float64)
        self.inverse = np.ascontiguousarray(np.linalg.inv(self.frame))

    @staticmethod
    def _distribution(f: np.ndarray):
        """(row_cdf (H,), col_cdf (H, W), p_uv (H, W)) of texel weights ``f`` (H, W), or None
        when they sum to 0."""
        h, w = f.shape
        rows = f.sum(axis=1)
        total = rows.sum()
        if not total > 0:
            return None
        row_cdf = np.cumsum(rows) / total
        row_cdf[-1] = 1.0
        with np.errstate(invalid="ignore", divide="ignore"):
            col = np.cumsum(f, axis=1) / rows[:, None]
        col[rows <= 0] = 1.0
        col[:, -1] = 1.0
        # a texel is picked with probability f / total and (u, v) is uniform in it (area
        # 1 / (H W)); dw = 2 pi^2 sin(theta) du dv turns this into a solid-angle density
        return row_cdf, np.ascontiguousarray(col), np.ascontiguousarray(h * w * f / total)

    @property
    def active(self) -> bool:
        return self._sets.get(False) is not None

    def tables(self, sel: float, compensated: bool = True) -> tuple:
        if not self.active:
            return (np.zeros((0, 0, 3)), np.zeros(0), np.zeros((0, 0)), np.zeros((0, 0)),
                    self.frame, self.inverse, np.zeros(1))
        row_cdf, col_cdf, p_uv = self._sets[compensated]
        return (self.image, row_cdf, col_cdf, p_uv, self.frame, self.inverse,
                np.array([sel]))


@njit(inline="always")
def dome_sample_1(dome, u1, u2):
    """A world direction from the dome's distribution: ``(w0, w1, w2, pdf, L0, L1, L2)``,
    ``pdf`` per unit solid angle (not times the dome's selection probability), ``L`` the
    radiance there. ``pdf`` 0: nothing to sample."""
    image, row_cdf, col_cdf, p_uv, frame, inverse, sel = dome
    h, w = p_uv.shape[0], p_uv.shape[1]
    i = min(search_right(row_cdf, u1), h - 1)
    lo = row_cdf[i - 1] if i > 0 else 0.0
    span = row_cdf[i] - lo
    fv = (u1 - lo) / span if span > 0 else 0.5
    fv = min(max(fv, 0.0), 1.0)
    j = min(search_right(col_cdf[i], u2), w - 1)
    lo = col_cdf[i, j - 1] if j > 0 else 0.0
    span = col_cdf[i, j] - lo
    fu = (u2 - lo) / span if span > 0 else 0.5
    fu = min(max(fu, 0.0), 1.0)
    theta = PI * (i + fv) / h
    phi = PI - 2 * PI * (j + fu) / w
    st = math.sin(theta)
    a0, a1, a2 = st * math.sin(phi), math.cos(theta), st * math.cos(phi)
    w0 = a0 * frame[0, 0] + a1 * frame[1, 0] + a2 * frame[2, 0]
    w1 = a0 * frame[0, 1] + a1 * frame[1, 1] + a2 * frame[2, 1]
    w2 = a0 * frame[0, 2] + a1 * frame[1, 2] + a2 * frame[2, 2]
    pdf = p_uv[i, j] / (2 * PI * PI * st) if st > 0 else 0.0
    return w0, w1, w2, pdf, image[i, j, 0], image[i, j, 1], image[i, j, 2]


@njit(inline="always")
def dome_lookup_1(dome, d0, d1, d2):
    """Radiance the dome sends along world direction -d (a ray leaving along unit ``d``) and
    the solid-angle density of sampling d: ``(pdf, L0, L1, L2)``."""
    image, row_cdf, col_cdf, p_uv, frame, inverse, sel = dome
    h, w = p_uv.shape[0], p_uv.shape[1]
    a0 = d0 * inverse[0, 0] + d1 * inverse[1, 0] + d2 * inverse[2, 0]
    a1 = d0 * inverse[0, 1] + d1 * inverse[1, 1] + d2 * inverse[2, 1]
    a2 = d0 * inverse[0, 2] + d1 * inverse[1, 2] + d2 * inverse[2, 2]
    norm = math.sqrt(a0 * a0 + a1 * a1 + a2 * a2)
    if not norm > 0:
        return 0.0, 0.0, 0.0, 0.0
    ct = min(max(a1 / norm, -1.0), 1.0)
    theta = math.acos(ct)
    phi = math.atan2(a0, a2)
    u = (PI - phi) / (2 * PI)
    i = min(max(int(theta / PI * h), 0), h - 1)
    j = min(max(int(u * w), 0), w - 1)
    st = math.sin(theta)
    pdf = p_uv[i, j] / (2 * PI * PI * st) if st > 0 else 1e300
    return pdf, image[i, j, 0], image[i, j, 1], image[i, j, 2]


@njit(**_JIT)
def dome_sample(dome, u1, u2, w, pdf, rad):
    """:func:`dome_sample_1` for arrays: ``u1``, ``u2`` (n,) -> ``w`` (n, 3), ``pdf`` (n,),
    ``rad`` (n, 3) (filled in place)."""
    for k in range(u1.shape[0]):
        w[k, 0], w[k, 1], w[k, 2], pdf[k], rad[k, 0], rad[k, 1], rad[k, 2] = dome_sample_1(
            dome, u1[k], u2[k])


@njit(**_JIT)
def dome_lookup(dome, d, pdf, rad):
    """:func:`dome_lookup_1` for arrays: ``d`` (n, 3) -> ``pdf`` (n,), ``rad`` (n, 3)."""
    for k in range(d.shape[0]):
        pdf[k], rad[k, 0], rad[k, 1], rad[k, 2] = dome_lookup_1(dome, d[k, 0], d[k, 1], d[k, 2])
