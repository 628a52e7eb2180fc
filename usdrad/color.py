"""Colour: luminance weights and the colour of a black body (linear Rec. 709 RGB)."""

from __future__ import annotations

import numpy as np

LUMA = np.array([0.2126, 0.7152, 0.0722])


# XYZ (CIE 1931) -> linear Rec.709 / sRGB primaries, D65 white.
_XYZ_TO_RGB = np.array([
    [3.2404542, -1.5371385, -0.4985314],
    [-0.9692660, 1.8760108, 0.0415560],
    [0.0556434, -0.2040259, 1.0572252],
])


def _cie_xyz(lam_nm: np.ndarray) -> np.ndarray:
    """CIE 1931 colour matching functions, multi-lobe Gaussian fit (Wyman, Sloan, Shirley 2013)."""
    def g(x, mu, s1, s2):
        return np.exp(-0.5 * ((x - mu) / np.where(x < mu, s1, s2)) ** 2)

    x = (1.056 * g(lam_nm, 599.8, 37.9, 31.0) + 0.362 * g(lam_nm, 442.0, 16.0, 26.7)
         - 0.065 * g(lam_nm, 501.1, 20.4, 26.2))
    y = 0.821 * g(lam_nm, 568.8, 46.9, 40.5) + 0.286 * g(lam_nm, 530.9, 16.3, 31.1)
    z = 1.217 * g(lam_nm, 437.0, 11.8, 36.0) + 0.681 * g(lam_nm, 459.0, 26.0, 13.8)
    return np.stack([x, y, z], -1)


def blackbody_rgb(kelvin: float) -> np.ndarray:
    """Linear-sRGB colour of a black body at ``kelvin``, scaled to unit luminance: (3,)."""
    lam = np.linspace(360.0, 830.0, 471)
    m = lam * 1e-9
    h, c, k = 6.62607015e-34, 2.99792458e8, 1.380649e-23
    planck = 1.0 / (m**5 * (np.exp(h * c / (m * k * max(kelvin, 1.0))) - 1.0))
    xyz = (planck[:, None] * _cie_xyz(lam)).sum(0)
    rgb = _XYZ_TO_RGB @ (xyz / xyz[1])
    rgb = np.maximum(rgb, 0.0)
    return rgb / float(LUMA @ rgb)
