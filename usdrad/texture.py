"""Textures as plain arrays and their lookups, one numba implementation for kernels and numpy.

A :class:`TextureTable` holds every image a scene's materials read (linear RGBA float32, each
with its MIP pyramid) and every *binding*: what one material input (diffuseColor,
emissiveColor, opacity) reads from one image, with UsdUVTexture's scale, bias, fallback,
wrap modes and output channel, UsdTransform2d's affine map of st, a gain (MaterialX
``base``, ``emission``) and the clamp the input needs (albedo below one).

Conventions (UsdUVTexture): st (0, 0) is the image's lower-left corner and image row 0 its
top; texel (i, j) has its centre at ``s = (i + 0.5) / W``, ``t = 1 - (j + 0.5) / H``;
lookups are bilinear between texel centres (OpenImageIO's TextureSystem does the same with
``interpmode = bilinear`` at one MIP level, which ``tests/test_textures.py`` checks).
Transport reads level 0: each sample point sees the texture itself, not a blur of it
(the estimator averages over the element). Coarser levels serve means over large footprints
(a patch's mean albedo, an emissive triangle's power).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

_JIT = dict(cache=True, nogil=True, error_model="numpy")

#: Wrap modes (UsdUVTexture ``wrapS``/``wrapT``; ``useMetadata`` is resolved when loading).
BLACK, CLAMP, REPEAT, MIRROR = range(4)
WRAPS = {"black": BLACK, "clamp": CLAMP, "repeat": REPEAT, "mirror": MIRROR}
#: Output channels: ``rgb`` or one of r, g, b, a repeated three times.
RGB, R, G, B, A = range(5)
CHANNELS = {"rgb": RGB, "r": R, "g": G, "b": B, "a": A}

# bind_i columns
BI_IMAGE, BI_WRAP_S, BI_WRAP_T, BI_CHANNEL, BI_UDIM_FIRST, BI_UDIM_COUNT = range(6)
N_BI = 6
# bind_f columns
BF_SCALE, BF_BIAS, BF_FALLBACK, BF_XFORM, BF_GAIN, BF_LO, BF_HI, BF_THRESHOLD = (
    0, 4, 8, 12, 18, 21, 22, 23)
N_BF = 24


@dataclass
class TextureTable:
    """Every image and binding of a scene.

    Attributes
    ----------
    texels : (N, 4) or (N, 3) float32
        All levels of all images, row-major from each image's top row, linear RGBA; RGB
        only (alpha read as 1) when no binding reads the alpha channel (memory: a quarter of
        the table, 277 MiB on the chess set).
    levels : (L, 3) int64
        Per image level: first texel row, width, height.
    images : (I, 2) int64
        Per image: first row in ``levels``, number of levels.
    bind_i : (K, 6) int64
        Per binding: image (-1: the file could not be read, the fallback is used), wrap s,
        wrap t, channel, first row in ``udim`` and tile count (UDIM sets; 0: one image).
    bind_f : (K, 24) float64
        Per binding: scale (4), bias (4), fallback (4), st transform ``(a, b, c, d, e, f)``
        with ``s' = a s + b t + c``, ``t' = d s + e t + f`` (6), gain (3), clamp low, clamp
        high, cut-out threshold (opacity bindings).
    udim : (U, 2) int64
        UDIM tiles: tile number (1001...), image.
    names : list of str
        Per binding, ``"<material>.<input>"`` for messages.
    files : list of str
        Per image, the file it was read from.
    """

    texels: np.ndarray
    levels: np.ndarray
    images: np.ndarray
    bind_i: np.ndarray
    bind_f: np.ndarray
    udim: np.ndarray
    names: list
    files: list

    @staticmethod
    def empty() -> TextureTable:
        return TextureTable(np.zeros((1, 4), np.float32), np.zeros((0, 3), np.int64),
                            np.zeros((0, 2), np.int64), np.zeros((0, N_BI), np.int64),
                            np.zeros((0, N_BF)), np.zeros((0, 2), np.int64), [], [])

    @property
    def arrays(self) -> tuple:
        """The six arrays the compiled lookups take, in their order."""
        return (self.texels, self.levels, self.images, self.bind_i, self.bind_f, self.udim)

    @property
    def n_bindings(self) -> int:
        return int(self.bind_i.shape[0])

    def lookup(self, binding: np.ndarray, st: np.ndarray, level: int = 0) -> np.ndarray:
        """Values of bindings ``binding`` (n,) at texture coordinates ``st`` (n, 2): (n, 3)."""
        binding = np.ascontiguousarray(np.broadcast_to(binding, st.shape[:1]), np.int64)
        out = np.empty((st.shape[0], 3))
        _lookup_points(*self.arrays, binding, np.ascontiguousarray(st, np.float64),
                       int(level), out)
        return out

    def image_level(self, image: int, level: int) -> np.ndarray:
        """Level ``level`` of image ``image`` as (H, W, C) float32 (a view; C = 4, or 3
        when the table keeps no alpha)."""
        first, count = self.images[image]
        off, w, h = self.levels[first + min(level, count - 1)]
        return self.texels[off:off + w * h].reshape(h, w, self.texels.shape[1])

    def peak(self, binding: int) -> float:
        """An upper bound of the largest value binding ``binding`` gives anywhere (its
        images' texels and its fallback, after scale, bias, gain and clamp), float64."""
        bf = self.bind_f[binding]
        first, count = self.bind_i[binding, BI_UDIM_FIRST], self.bind_i[binding, BI_UDIM_COUNT]
        imgs = [int(i) for i in self.udim[first:first + count, 1]] if count else \
            [int(self.bind_i[binding, BI_IMAGE])]
        vals = [np.asarray(bf[BF_FALLBACK:BF_FALLBACK + 4], np.float64)]
        for i in imgs:
            if i >= 0:
                c = self.texels.shape[1]    # 3: no binding reads alpha
                lv = self.image_level(i, 0).reshape(-1, c).astype(np.float64)
                with np.errstate(over="ignore", invalid="ignore"):
                    vals.append(np.nanmax(np.abs(lv), axis=0) * np.abs(bf[BF_SCALE:BF_SCALE + c])
                                + np.abs(bf[BF_BIAS:BF_BIAS + c]))
        with np.errstate(over="ignore", invalid="ignore"):
            top = float(np.max(np.concatenate(vals))) * \
                float(np.max(np.abs(bf[BF_GAIN:BF_GAIN + 3])))
        return min(top, float(bf[BF_HI])) if np.isfinite(bf[BF_HI]) else top

    def size(self, image: int) -> tuple[int, int]:
        """(width, height) of an image's level 0."""
        _, w, h = self.levels[self.images[image, 0]]
        return int(w), int(h)


def missing_tiles(table: TextureTable, binding: int, st: np.ndarray) -> tuple[list[int], bool]:
    """UDIM tiles that patches with corner texture coordinates ``st`` (k, 4, 2) reach (through
    the binding's st transform) but binding ``binding``'s set lacks: (sorted tile numbers,
    whether some st lies outside the UDIM grid, 0 <= s < 10, t >= 0). Texture coordinates
    are bilinear over a patch, so its corners bound the tiles it reaches."""
    bi, bf = table.bind_i[binding], table.bind_f[binding]
    first, count = bi[BI_UDIM_FIRST], bi[BI_UDIM_COUNT]
    have = {int(t) for t in table.udim[first:first + count, 0]}
    a, b, c, d, e, f = bf[BF_XFORM:BF_XFORM + 6]
    s2 = a * st[..., 0] + b * st[..., 1] + c
    t2 = d * st[..., 0] + e * st[..., 1] + f
    ok = np.all(np.isfinite(s2) & np.isfinite(t2), axis=1)
    s2, t2 = s2[ok], t2[ok]
    lo_s, lo_t = np.floor(s2.min(axis=1)), np.floor(t2.min(axis=1))
    # a patch ending exactly on a tile's edge does not reach the next tile
    hi_s = np.maximum(np.ceil(s2.max(axis=1)) - 1, lo_s)
    hi_t = np.maximum(np.ceil(t2.max(axis=1)) - 1, lo_t)
    outside = bool(np.any((lo_s < 0) | (hi_s > 9) | (lo_t < 0)))
    need = set()
    for i0, i1, j0, j1 in np.unique(np.stack([np.clip(lo_s, 0, 9), np.clip(hi_s, 0, 9),
                                              np.clip(lo_t, 0, 99), np.clip(hi_t, 0, 99)], 1),
                                     axis=0).astype(np.int64):
        need.update(1001 + i + 10 * j for i in range(i0, i1 + 1) for j in range(j0, j1 + 1))
    return sorted(need - have), outside


def mip_pyramid(img: np.ndarray) -> list[np.ndarray]:
    """2x2 box-filtered levels of ``img`` (H, W, 4) down to 1x1 (odd sizes repeat their last
    row or column before averaging): a list of (h, w, 4) float32."""
    return list(mip_levels(img))


def mip_levels(img: np.ndarray):
    """The levels of :func:`mip_pyramid` one at a time, level 0 first (each (h, w, 4)
    float32): only the level in hand and its float64 sum are held."""
    lv = np.ascontiguousarray(img, np.float32)
    yield lv
    while lv.shape[0] > 1 or lv.shape[1] > 1:
        a = lv.astype(np.float64)
        if a.shape[0] % 2 and a.shape[0] > 1:
            a = np.concatenate([a, a[-1:]], 0)
        if a.shape[1] % 2 and a.shape[1] > 1:
            a = np.concatenate([a, a[:, -1:]], 1)
        if a.shape[0] > 1:
            a = 0.5 * (a[0::2] + a[1::2])
        if a.shape[1] > 1:
            a = 0.5 * (a[:, 0::2] + a[:, 1::2])
        lv = a.astype(np.float32)
        del a
        yield lv


def _level_sizes(h: int, w: int) -> list[tuple[int, int]]:
    """(h, w) of each level :func:`mip_pyramid` makes of an (h, w) image, level 0 first."""
    out = [(h, w)]
    while h > 1 or w > 1:
        h, w = (h + 1) // 2 if h > 1 else 1, (w + 1) // 2 if w > 1 else 1
        out.append((h, w))
    return out


def build_table(images: list[np.ndarray], files: list[str], bind_i: np.ndarray,
                bind_f: np.ndarray, udim: np.ndarray, names: list[str]) -> TextureTable:
    """A :class:`TextureTable` from level-0 images (H, W, 4) and binding rows. The list
    ``images`` is consumed: each entry is set to None once its levels are in the table (a
    caller holding no other reference lets each decoded image go as soon as it is copied)."""
    levels, heads = [], []
    at = 0
    for img in images:
        sizes = _level_sizes(*img.shape[:2])
        heads.append((len(levels), len(sizes)))
        for h, w in sizes:
            levels.append((at, w, h))
            at += w * h
    # one array filled level by level: the pyramids are never held beside their join (the
    # chess set's 13 textures of 2048^2 are 1.1 GiB of texels)
    bind_i = np.ascontiguousarray(bind_i, np.int64).reshape(-1, N_BI)
    nch = 4 if np.any(bind_i[:, BI_CHANNEL] == A) else 3
    texels = np.zeros((max(at, 1), nch), np.float32)
    for i, (first, _) in enumerate(heads):
        img, images[i] = images[i], None
        for k, lv in enumerate(mip_levels(img)):
            off, w, h = levels[first + k]
            texels[off:off + w * h] = lv.reshape(-1, 4)[:, :nch]
            img = lv = None
    return TextureTable(
        texels,
        np.array(levels, np.int64).reshape(-1, 3), np.array(heads, np.int64).reshape(-1, 2),
        bind_i,
        np.ascontiguousarray(bind_f, np.float64).reshape(-1, N_BF),
        np.ascontiguousarray(udim, np.int64).reshape(-1, 2), list(names), list(files))


def default_binding_row() -> tuple[np.ndarray, np.ndarray]:
    """(bind_i (6,), bind_f (24,)) of an identity binding: no image, black wrap, rgb,
    scale 1, bias 0, fallback (0, 0, 0, 1), identity transform, gain 1, no clamp."""
    bi = np.array([-1, BLACK, BLACK, RGB, 0, 0], np.int64)
    bf = np.zeros(N_BF)
    bf[BF_SCALE:BF_SCALE + 4] = 1.0
    bf[BF_FALLBACK + 3] = 1.0
    bf[BF_XFORM:BF_XFORM + 6] = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0)
    bf[BF_GAIN:BF_GAIN + 3] = 1.0
    bf[BF_LO], bf[BF_HI] = -np.inf, np.inf
    return bi, bf


# --------------------------------------------------------------------------- compiled lookups

@njit(inline="always")
def _wrap(i, n, mode):
    """Texel index ``i`` of a row of ``n`` under a wrap mode; -1 for black outside."""
    if 0 <= i < n:
        return i
    if mode == REPEAT:
        return i % n
    if mode == MIRROR:
        m = i % (2 * n)
        return m if m < n else 2 * n - 1 - m
    if mode == CLAMP:
        return 0 if i < 0 else n - 1
    return -1


@njit(inline="always")
def _bilinear(texels, off, w, h, s, t, ws, wt):
    """A bilinear RGBA lookup in one level (texel centres at (i + 0.5) / w): four floats
    (alpha 1 where the table keeps RGB only)."""
    x = s * w - 0.5
    y = (1.0 - t) * h - 0.5
    fx0 = math.floor(x)
    fy0 = math.floor(y)
    fx = x - fx0
    fy = y - fy0
    i0, j0 = int(fx0), int(fy0)
    alpha = texels.shape[1] > 3
    a0 = a1 = a2 = a3 = 0.0
    for dj in range(2):
        j = _wrap(j0 + dj, h, wt)
        if j < 0:
            continue
        wy = fy if dj else 1.0 - fy
        for di in range(2):
            i = _wrap(i0 + di, w, ws)
            if i < 0:
                continue
            wgt = (fx if di else 1.0 - fx) * wy
            k = off + j * w + i
            a0 += wgt * texels[k, 0]
            a1 += wgt * texels[k, 1]
            a2 += wgt * texels[k, 2]
            a3 += wgt * texels[k, 3] if alpha else wgt
    return a0, a1, a2, a3


@njit(inline="always")
def lookup_1(texels, levels, images, bind_i, bind_f, udim, b, s, t, level):
    """One binding at one st: three floats (after scale, bias, channel, gain and clamp)."""
    a0, a1, a2 = bind_f[b, BF_XFORM], bind_f[b, BF_XFORM + 1], bind_f[b, BF_XFORM + 2]
    d0, d1, d2 = bind_f[b, BF_XFORM + 3], bind_f[b, BF_XFORM + 4], bind_f[b, BF_XFORM + 5]
    s2 = a0 * s + a1 * t + a2
    t2 = d0 * s + d1 * t + d2
    img = bind_i[b, BI_IMAGE]
    ntiles = bind_i[b, BI_UDIM_COUNT]
    if ntiles > 0:
        if not (math.isfinite(s2) and math.isfinite(t2)):
            img = -2
        else:
            fs, ft = math.floor(s2), math.floor(t2)
            tile = 1001 + int(fs) + 10 * int(ft)
            img = -1    # a tile the set lacks reads the fallback (as a missing file does)
            if 0 <= fs < 10 and ft >= 0:
                first = bind_i[b, BI_UDIM_FIRST]
                for k in range(first, first + ntiles):
                    if udim[k, 0] == tile:
                        img = udim[k, 1]
                        break
            s2, t2 = s2 - fs, t2 - ft
    v0 = v1 = v2 = v3 = 0.0
    if img == -1:
        v0, v1 = bind_f[b, BF_FALLBACK], bind_f[b, BF_FALLBACK + 1]
        v2, v3 = bind_f[b, BF_FALLBACK + 2], bind_f[b, BF_FALLBACK + 3]
    elif img >= 0:
        first, count = images[img, 0], images[img, 1]
        row = first + min(max(level, 0), count - 1)
        off, w, h = levels[row, 0], levels[row, 1], levels[row, 2]
        ws = bind_i[b, BI_WRAP_S]
        wt = bind_i[b, BI_WRAP_T] if ntiles == 0 else CLAMP
        if ntiles > 0:
            ws = CLAMP
        v0, v1, v2, v3 = _bilinear(texels, off, w, h, s2, t2, ws, wt)
        v0 = v0 * bind_f[b, BF_SCALE] + bind_f[b, BF_BIAS]
        v1 = v1 * bind_f[b, BF_SCALE + 1] + bind_f[b, BF_BIAS + 1]
        v2 = v2 * bind_f[b, BF_SCALE + 2] + bind_f[b, BF_BIAS + 2]
        v3 = v3 * bind_f[b, BF_SCALE + 3] + bind_f[b, BF_BIAS + 3]
    ch = bind_i[b, BI_CHANNEL]
    if ch == R:
        v1 = v2 = v0
    elif ch == G:
        v0 = v2 = v1
    elif ch == B:
        v0 = v1 = v2
    elif ch == A:
        v0 = v1 = v2 = v3
    lo, hi = bind_f[b, BF_LO], bind_f[b, BF_HI]
    r0 = min(max(v0 * bind_f[b, BF_GAIN], lo), hi)
    r1 = min(max(v1 * bind_f[b, BF_GAIN + 1], lo), hi)
    r2 = min(max(v2 * bind_f[b, BF_GAIN + 2], lo), hi)
    return r0, r1, r2


@njit(**_JIT)
def _lookup_points(texels, levels, images, bind_i, bind_f, udim, binding, st, level, out):
    for k in range(st.shape[0]):
        out[k, 0], out[k, 1], out[k, 2] = lookup_1(texels, levels, images, bind_i, bind_f,
                                                   udim, binding[k], st[k, 0], st[k, 1], level)


@njit(inline="always")
def patch_st_1(quad, st, p, u, v):
    """Texture coordinates at patch (u, v): bilinear in the corners' st (quads) or
    barycentric (triangles), the weights :func:`usdrad.writer.resample.corner_matrix`
    resamples with."""
    if quad:
        w0, w1, w2, w3 = (1 - u) * (1 - v), u * (1 - v), u * v, (1 - u) * v
        return (w0 * st[p, 0, 0] + w1 * st[p, 1, 0] + w2 * st[p, 2, 0] + w3 * st[p, 3, 0],
                w0 * st[p, 0, 1] + w1 * st[p, 1, 1] + w2 * st[p, 2, 1] + w3 * st[p, 3, 1])
    w0 = 1 - u - v
    return (w0 * st[p, 0, 0] + u * st[p, 1, 0] + v * st[p, 2, 0],
            w0 * st[p, 0, 1] + u * st[p, 1, 1] + v * st[p, 2, 1])


@njit(**_JIT)
def _patch_st(quad, st, patch, uv, out):
    for k in range(patch.shape[0]):
        p = patch[k]
        out[k, 0], out[k, 1] = patch_st_1(quad[p], st, p, uv[k, 0], uv[k, 1])


def patch_st(quad: np.ndarray, st: np.ndarray, patch: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Texture coordinates of patch points: ``quad`` (P,) bool, corner ``st`` (P, 4, 2),
    ``patch`` (n,), ``uv`` (n, 2) -> (n, 2)."""
    out = np.empty((patch.shape[0], 2))
    _patch_st(np.ascontiguousarray(quad), np.ascontiguousarray(st, np.float64),
              np.ascontiguousarray(patch, np.int64), np.ascontiguousarray(uv, np.float64), out)
    return out
