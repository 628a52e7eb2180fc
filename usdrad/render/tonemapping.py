"""Tone mapping: linear radiance to display values (exposure, clip or Reinhard, the sRGB
transfer function), and the marks drawn over them (faces not baked, element edges).
"""

from __future__ import annotations

import numpy as np

from ..color import LUMA
from ..errors import UsdradError

#: Key value of the automatic exposure (Reinhard et al. 2002).
KEY = 0.18
TONEMAPS = ("clip", "reinhard")
#: ``--exposure`` range in stops (2^64 either way is beyond any display).
MAX_EXPOSURE = 64

#: Pixels darker than this fraction of the 99th percentile of the drawn surfaces
#: luminance are unlit (black albedo, deep shadow): they say nothing about the exposure.
LIT_FRACTION = 1e-3


def auto_exposure(radiance: np.ndarray, alpha: np.ndarray) -> float:
    """Scale for the lit surfaces of a picture: the log-average luminance of the lit
    pixels maps to :data:`KEY`; an image of little contrast (lamps alone, a furnace) is
    brightened until its brightest pixel is white, never further.

    Lit pixels are the drawn ones (``alpha > 0``) brighter than :data:`LIT_FRACTION` of
    the 99th percentile: black and unlit surfaces (a black ground under bright lamps) would
    pull the log-average down and blow every lit surface out."""
    y = radiance[alpha > 0] @ LUMA
    y = y[np.isfinite(y) & (y > 0)]
    if y.size == 0:
        return 1.0
    lit = y[y > LIT_FRACTION * float(np.percentile(y, 99.0))]
    avg = float(np.exp(np.mean(np.log(lit))))
    return max(KEY / avg, 1.0 / float(lit.max()))


def srgb_encode(x: np.ndarray) -> np.ndarray:
    """IEC 61966-2-1 transfer function of linear values in [0, 1]."""
    x = np.clip(x, 0.0, 1.0)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055)


def tonemap(radiance: np.ndarray, scale: float, operator: str = "clip") -> np.ndarray:
    """Display values in [0, 1] (sRGB-encoded) of linear radiance times ``scale``."""
    x = np.maximum(np.nan_to_num(radiance.astype(np.float64)), 0.0) * scale
    if operator == "reinhard":
        y = x @ LUMA
        x = x * (1.0 / (1.0 + y))[..., None]
    elif operator != "clip":
        raise UsdradError(f"unknown tone map {operator!r} ({', '.join(TONEMAPS)})")
    return srgb_encode(x)


#: Grey of the faces drawn flat (not baked), and of the stripes that mark them.
FLAT_GREY, FLAT_STRIPE = 0.55, 0.3


def mark_flat(rgb: np.ndarray, face: np.ndarray, flat: np.ndarray | None) -> np.ndarray:
    """Faces that were not baked (``flat`` (F,) bool) drawn flat grey with diagonal stripes,
    so no one mistakes them for a bake: ``rgb`` (H, W, 3) display values."""
    if flat is None or not np.any(flat):
        return rgb
    m = (face >= 0) & flat[np.maximum(face, 0)]
    h, w = face.shape
    ii, jj = np.meshgrid(np.arange(h), np.arange(w), indexing="ij")
    stripe = ((ii + jj) // 4) % 3 == 0
    out = rgb.copy()
    out[m] = FLAT_GREY
    out[m & stripe] = FLAT_STRIPE
    return out


def edge_mask(face: np.ndarray) -> np.ndarray:
    """Pixels where the face changes to the right or below: (H, W) bool."""
    m = np.zeros(face.shape, bool)
    m[:, :-1] |= face[:, :-1] != face[:, 1:]
    m[:-1, :] |= face[:-1, :] != face[1:, :]
    return m & ((face >= 0) | np.roll(face >= 0, -1, 1) | np.roll(face >= 0, -1, 0))


def overlay_edges(rgb: np.ndarray, face: np.ndarray, colour=(0.1, 0.9, 1.0),
                  opacity: float = 0.45) -> np.ndarray:
    """Element edges drawn over display values ``rgb`` (H, W, 3) in [0, 1]."""
    out = rgb.copy()
    m = edge_mask(face)
    out[m] = (1 - opacity) * out[m] + opacity * np.asarray(colour)
    return out
