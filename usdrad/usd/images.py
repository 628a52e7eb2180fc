"""Texture files into linear RGBA arrays: asset resolution (.usdz members, UDIM tiles) and
OpenImageIO reading.

Files resolve through the layer that authored the asset path (USD does this for every
``asset`` value: ``Sdf.AssetPath.resolvedPath``); a member of a .usdz package resolves to
``package.usdz[member]``, which is read through Ar (``ArAsset``) into a temporary file that
OpenImageIO opens. Images are read unassociated (the values the file stores, as
UsdUVTexture expects: OpenImageIO would otherwise premultiply PNG colour by alpha), brought
to four channels as the UsdUVTexture spec says (one channel: rgb repeat it, a = 1; two: rgb
repeat the first, a the second; three: a = 1), and decoded from sRGB with the exact IEC
61966-2-1 curve where the colour space asks (OpenImageIO's built-in ``sRGB`` conversion is
a fast approximation, 2.4e-5 high at white).
"""

from __future__ import annotations

import os
import re
import sys
import tempfile
from contextlib import contextmanager
from dataclasses import dataclass

import numpy as np
import OpenImageIO as oiio
from pxr import Ar

from ..texture import BF_FALLBACK, BI_UDIM_COUNT, BI_UDIM_FIRST, missing_tiles

#: Largest texture file read (texels); bigger ones are refused with a warning.
MAX_TEXELS = 1 << 27
#: Largest level 0 kept (texels): a bigger image is box-filtered down to fit (with a warning).
MAX_LOADED = 1 << 24
UDIM = "<UDIM>"


@dataclass
class Image:
    """A decoded texture: ``pixels`` (H, W, 4) float32 linear RGBA (row 0 = top),
    ``wrap`` the file's own wrap modes (``(s, t)`` or None), ``bits8`` (8-bit integer data)."""

    pixels: np.ndarray
    wrap: tuple[str, str] | None
    channels: int
    bits8: bool
    colorspace: str


def srgb_decode(x: np.ndarray) -> np.ndarray:
    """Inverse of the IEC 61966-2-1 transfer function (exact)."""
    x = np.asarray(x, np.float64)
    return np.where(x <= 0.04045, x / 12.92, np.power((np.maximum(x, 0.04045) + 0.055) / 1.055,
                                                       2.4))


def udim_tiles(authored: str, layer) -> dict[int, str]:
    """Resolved files of a ``<UDIM>`` pattern, anchored at the layer that authored it:
    tile number (1001..1100) -> resolved path."""
    out = {}
    resolver = Ar.GetResolver()
    for tile in range(1001, 1101):
        name = authored.replace(UDIM, str(tile))
        path = layer.ComputeAbsolutePath(name) if layer is not None else name
        resolved = str(resolver.Resolve(path)) if path else ""
        if resolved:
            out[tile] = resolved
    return out


def warn_udim_gaps(scene, warn) -> None:
    """One warning per UDIM texture whose patches' texture coordinates reach tiles the set
    lacks (or lie outside the UDIM grid): they read the texture's fallback there."""
    t, tex = scene.textures, scene.texture
    if t is None or tex is None or t.udim.size == 0 or scene.st is None:
        return
    for b in np.flatnonzero(t.bind_i[:, BI_UDIM_COUNT] > 0):
        rows = np.flatnonzero(np.any(tex == b, axis=1))
        if rows.size == 0:
            continue
        missing, outside = missing_tiles(t, int(b), scene.st[rows])
        if not missing and not outside:
            continue
        first, count = t.bind_i[b, BI_UDIM_FIRST], t.bind_i[b, BI_UDIM_COUNT]
        have = ", ".join(str(int(x)) for x in t.udim[first:first + count, 0])
        shown = ", ".join(map(str, missing[:8])) + (", ..." if len(missing) > 8 else "")
        where = []
        if missing:
            where.append(f"UDIM tile{'s' if len(missing) > 1 else ''} {shown}, which the set "
                         f"lacks (it has {have})")
        if outside:
            where.append("texture coordinates outside the UDIM grid (0 <= s < 10, t >= 0)")
        fb = ", ".join(f"{float(x):.4g}" for x in t.bind_f[b, BF_FALLBACK:BF_FALLBACK + 4])
        name = t.names[b] if b < len(t.names) else f"texture {b}"
        warn.once(f"udim-gap:{b}", scene.prims[scene.prim[rows[0]]].path,
                  f"{name} reads {' and '.join(where)}; using the texture's fallback ({fb}) "
                  "there")


def resolve_in_layer(authored: str, layer) -> str:
    """A path anchored at ``layer`` (as USD anchors asset paths) and resolved: "" if absent."""
    path = layer.ComputeAbsolutePath(authored) if layer is not None else authored
    return str(Ar.GetResolver().Resolve(path)) if path else ""


def _wrap_metadata(spec) -> tuple[str, str] | None:
    """OpenImageIO's ``wrapmodes`` attribute ("periodic,clamp", ...) as UsdUVTexture names."""
    w = spec.getattribute("wrapmodes")
    if not w:
        return None
    names = {"black": "black", "clamp": "clamp", "periodic": "repeat", "mirror": "mirror"}
    parts = [names.get(p.strip(), "") for p in str(w).split(",")]
    if len(parts) == 1:
        parts = parts * 2
    return (parts[0], parts[1]) if all(parts) else None


def _open_path(resolved: str):
    """(path OpenImageIO can open, temporary file to delete or None)."""
    if not re.search(r"\.usdz\[", resolved, re.I) and os.path.exists(resolved):
        return resolved, None
    asset = Ar.GetResolver().OpenAsset(Ar.ResolvedPath(resolved))
    if asset is None:
        raise OSError("cannot open the asset")
    data = bytes(asset.GetBuffer())
    inner = re.sub(r"\]$", "", resolved.rsplit("[", 1)[-1])
    fd, tmp = tempfile.mkstemp(suffix=os.path.splitext(inner)[1] or ".img", prefix="usdrad-tex-")
    with os.fdopen(fd, "wb") as f:
        f.write(data)
    return tmp, tmp


@contextmanager
def _c_stderr_quiet():
    """Hold back what the image libraries print to file descriptor 2 themselves (libpng's
    ``libpng error: ...`` for a corrupt PNG): the reason reaches the user through
    OpenImageIO's error text, in the warning that names the file."""
    try:
        sys.stderr.flush()
        saved = os.dup(2)
    except (OSError, ValueError, AttributeError):
        yield
        return
    try:
        null = os.open(os.devnull, os.O_WRONLY)
        os.dup2(null, 2)
        os.close(null)
        yield
    finally:
        os.dup2(saved, 2)
        os.close(saved)


def read_image(resolved: str) -> tuple[Image | None, str]:
    """(decoded image without colour conversion, "") or (None, why it could not be read)."""
    with _c_stderr_quiet():
        return _read_image(resolved)


def _read_image(resolved: str) -> tuple[Image | None, str]:
    try:
        path, tmp = _open_path(resolved)
    except OSError as exc:
        return None, f"cannot open ({exc})"
    try:
        config = oiio.ImageSpec()
        config.attribute("oiio:UnassociatedAlpha", 1)
        inp = oiio.ImageInput.open(path, config)
        if inp is None:
            msg = oiio.geterror().strip().splitlines()
            return None, "not a readable image" + (f" ({msg[0][:160]})" if msg else "")
        try:
            spec = inp.spec()
            if spec.width * spec.height > MAX_TEXELS:
                return None, (f"{spec.width} x {spec.height} texels is more than the "
                              f"{MAX_TEXELS:,} usdrad reads")
            if spec.depth > 1:
                return None, "a volume texture, not a 2D image"
            pix = inp.read_image(0, 0, 0, spec.nchannels, oiio.FLOAT)
            if pix is None or getattr(pix, "size", 0) == 0:
                msg = inp.geterror().strip().splitlines()
                return None, "cannot read its pixels" + (f" ({msg[0][:160]})" if msg else "")
            bits8 = spec.format in (oiio.TypeDesc(oiio.UINT8), oiio.TypeDesc(oiio.INT8))
            cs = str(spec.getattribute("oiio:ColorSpace") or "")
            wrap = _wrap_metadata(spec)
            nch = int(spec.nchannels)
        finally:
            inp.close()
    finally:
        if tmp is not None and os.path.exists(tmp):
            os.unlink(tmp)
    pix = np.asarray(pix, np.float32).reshape(spec.height, spec.width, nch)
    rgba = np.empty((spec.height, spec.width, 4), np.float32)
    if nch == 1:
        rgba[..., :3] = pix[..., :1]
        rgba[..., 3] = 1.0
    elif nch == 2:
        rgba[..., :3] = pix[..., :1]
        rgba[..., 3] = pix[..., 1]
    else:
        rgba[..., :3] = pix[..., :3]
        rgba[..., 3] = pix[..., 3] if nch >= 4 else 1.0
    return Image(rgba, wrap, nch, bits8, cs), ""


def linearize(img: Image, colorspace: str) -> tuple[np.ndarray, bool]:
    """Level-0 pixels in linear values for a UsdUVTexture ``sourceColorSpace``.

    ``auto``: sRGB for 8-bit images of three or four channels (what Hydra's Storm assumes of
    JPEG and PNG), raw otherwise. Returns (pixels (H, W, 4) float32, whether sRGB was
    decoded). Alpha is never decoded.
    """
    srgb = colorspace == "sRGB" or (colorspace == "auto" and img.bits8 and img.channels >= 3)
    if not srgb:
        return img.pixels, False
    out = img.pixels.copy()
    out[..., :3] = _decode_srgb_rgb(out[..., :3], img.bits8)
    return out, True


def _decode_srgb_rgb(rgb: np.ndarray, bits8: bool) -> np.ndarray:
    """sRGB-decoded ``rgb`` (H, W, 3) float32. An 8-bit source holds at most 256 distinct
    values (about k/255, to the reader's rounding): they are decoded once, through a table
    of the values the texels actually hold, when each level k holds one value (the same
    numbers as a power per texel, far cheaper)."""
    if bits8:
        k = np.rint(rgb * np.float32(255.0)).clip(0, 255).astype(np.uint8)
        levels = np.zeros(256, np.float32)
        levels[k] = rgb
        if np.array_equal(levels[k], rgb):
            return srgb_decode(levels).astype(np.float32)[k]
    return srgb_decode(rgb).astype(np.float32)
