"""Counter-based random numbers and the sample warps the estimators use.

Random numbers are a pure function of (seed, element key, sample index, dimension), so a
bake is bit-identical whatever the batching or thread count: every element owns its stream.
"""

from __future__ import annotations

import math

import numpy as np

_M1 = np.uint64(0xBF58476D1CE4E5B9)
_M2 = np.uint64(0x94D049BB133111EB)
_GOLDEN = np.uint64(0x9E3779B97F4A7C15)


def mix64(x: np.ndarray) -> np.ndarray:
    """splitmix64 finaliser, elementwise on uint64 arrays (wrapping arithmetic)."""
    x = np.asarray(x, dtype=np.uint64)
    with np.errstate(over="ignore"):
        x = (x ^ (x >> np.uint64(30))) * _M1
        x = (x ^ (x >> np.uint64(27))) * _M2
    return x ^ (x >> np.uint64(31))


def combine(a: np.ndarray, b) -> np.ndarray:
    """Hash two uint64 streams into one: (n,) x (n,) or scalar -> (n,)."""
    a = np.asarray(a, dtype=np.uint64)
    b = np.asarray(b, dtype=np.uint64)
    with np.errstate(over="ignore"):
        return mix64(a * _GOLDEN + mix64(b + _GOLDEN))


def uniform(stream: np.ndarray, dim: int) -> np.ndarray:
    """Uniform floats in [0, 1) for each stream key at dimension ``dim``: (n,) -> (n,)."""
    bits = combine(stream, np.uint64(dim) + np.uint64(0x632BE59BD9B4E019))
    return (bits >> np.uint64(11)).astype(np.float64) * (1.0 / 9007199254740992.0)


def uniform_pairs(stream: np.ndarray, dim: int, pairs: int) -> list[np.ndarray]:
    """``2 * pairs`` uniforms in [0, 1) per stream from ``pairs`` hashes (32 bits each).

    Cheaper than :func:`uniform` per dimension where 2^-32 resolution is plenty (path
    directions, light picks, roulette): ``stream`` (n,) -> list of (n,) arrays.
    """
    out = []
    h = combine(stream, np.uint64(dim) + np.uint64(0x2545F4914F6CDD1D))
    scale = 1.0 / 4294967296.0
    for k in range(pairs):
        if k:
            with np.errstate(over="ignore"):
                h = mix64(h + _GOLDEN)
        out.append((h >> np.uint64(32)).astype(np.float64) * scale)
        out.append((h & np.uint64(0xFFFFFFFF)).astype(np.float64) * scale)
    return out


def dot3(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise dot products of (n, 3) arrays (faster than einsum for 3 columns)."""
    return a[:, 0] * b[:, 0] + a[:, 1] * b[:, 1] + a[:, 2] * b[:, 2]


def max3(a: np.ndarray) -> np.ndarray:
    """Row-wise maximum of an (n, 3) array (``a.max(axis=1)`` is several times slower)."""
    return np.maximum(np.maximum(a[:, 0], a[:, 1]), a[:, 2])


def grid_shape(n: int) -> tuple[int, int]:
    """Columns and rows ``(c, r)`` of the jittered grid that lays out ``n`` samples: the most
    nearly square ``c x r = n`` with ``r <= c <= 2 r`` (``k x k`` for ``n = k^2``, ``2k x k``
    for ``2 k^2``: every power of two), or ``(0, 0)`` where there is none (primes, 2, 3)."""
    r = math.isqrt(n)
    while r > 1 and n % r:
        r -= 1
    return (n // r, r) if r > 1 and n // r <= 2 * r else (0, 0)


def stratified_square(stream: np.ndarray, n: int) -> np.ndarray:
    """``n`` stratified points in [0,1)^2 for each of ``m`` streams: (m,) -> (m, n, 2).

    A jittered ``c x r`` grid (:func:`grid_shape`; sample ``j c + i`` in column i, row j),
    else Latin-hypercube strata (one sample in every 1/n slab along each axis, pairing
    shuffled per stream). Latin strata alone leave the 2-D variation unstratified: they used
    to serve every power of two with an odd exponent, where a 2:1 grid now does (Cornell
    box, level 2 x 8192, 6 seeds: RMS error 0.81 -> 0.77 %, and 8 % less time without the
    Latin pairing's sort).
    """
    stream = np.asarray(stream, dtype=np.uint64)
    m = stream.shape[0]
    idx = np.arange(n, dtype=np.uint64)
    keys = combine(np.repeat(stream, n), np.tile(idx, m)).reshape(m, n)
    ju = uniform(keys.ravel(), 0).reshape(m, n)
    jv = uniform(keys.ravel(), 1).reshape(m, n)
    c, r = grid_shape(n)
    if c:
        i = np.arange(n) % c
        j = np.arange(n) // c
        return np.stack([(i + ju) / c, (j + jv) / r], axis=-1)
    perm = np.argsort(uniform(keys.ravel(), 2).reshape(m, n), axis=1)
    strata = np.arange(n)
    return np.stack([(strata + ju) / n, (perm + jv) / n], axis=-1)


def square_to_triangle(st: np.ndarray) -> np.ndarray:
    """Fold [0,1)^2 onto the reference triangle {s, t >= 0, s + t <= 1}, uniformly: (..., 2)."""
    s, t = st[..., 0], st[..., 1]
    flip = s + t > 1.0
    return np.stack([np.where(flip, 1.0 - s, s), np.where(flip, 1.0 - t, t)], axis=-1)


def orthonormal_frame(n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Tangents (t, b) completing unit normals ``n`` (m, 3) to right-handed frames (Duff et al.)."""
    sign = np.where(n[:, 2] >= 0.0, 1.0, -1.0)
    a = -1.0 / (sign + n[:, 2])
    b = n[:, 0] * n[:, 1] * a
    t = np.stack([1.0 + sign * n[:, 0] ** 2 * a, sign * b, -sign * n[:, 0]], axis=1)
    bt = np.stack([b, sign + n[:, 1] ** 2 * a, -n[:, 1]], axis=1)
    return t, bt


#: Taylor coefficients of sin (x^3 ... x^15) and cos (x^2 ... x^16): on |x| <= pi/4 the
#: truncation error is below 1e-16, so :func:`cos_sin_2pi` is as accurate as ``np.cos``.
SIN_TAYLOR = tuple((-1) ** k / math.factorial(2 * k + 1) for k in range(1, 8))
COS_TAYLOR = tuple((-1) ** k / math.factorial(2 * k) for k in range(1, 9))


def cos_sin_2pi(u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """cos and sin of ``2 pi u`` for ``u`` (n,) in [0, 1]: (n,), (n,).

    The quarter turn nearest ``u`` is taken off exactly (``u - q/4`` has no rounding), which
    leaves ``|x| <= pi/4`` for two short polynomials. About 3x cheaper than ``math.cos`` in
    the compiled kernels (where the bounce's cosine was a quarter of a vertex's shading), and
    this numpy twin uses the same operations, so both agree to the last bit.
    """
    q = np.floor(4.0 * u + 0.5)
    x = (2.0 * np.pi) * (u - 0.25 * q)
    z = x * x
    s = np.full_like(z, SIN_TAYLOR[-1])
    for c in SIN_TAYLOR[-2::-1]:
        s = c + z * s
    s = x + x * (z * s)
    c = np.full_like(z, COS_TAYLOR[-1])
    for k in COS_TAYLOR[-2::-1]:
        c = k + z * c
    c = 1.0 + z * c
    # the quarter turn rotates (c, s): k = 0 (c, s), 1 (-s, c), 2 (-c, -s), 3 (s, -c)
    k = q.astype(np.int64) & 3
    odd = (k & 1) == 1
    return ((1 - 2 * ((k ^ (k >> 1)) & 1)) * np.where(odd, s, c),
            (1 - 2 * (k >> 1)) * np.where(odd, c, s))


def cosine_hemisphere(n: np.ndarray, u1: np.ndarray, u2: np.ndarray,
                      frame: tuple[np.ndarray, np.ndarray] | None = None,
                      ) -> tuple[np.ndarray, np.ndarray]:
    """Cosine-distributed directions about unit normals ``n`` (m, 3).

    ``frame`` optionally gives precomputed tangents (t, b), each (m, 3), for ``n``.

    Returns
    -------
    d : (m, 3) float64
        Unit directions.
    cos : (m,) float64
        Cosine to the normal (the pdf is cos / pi).
    """
    r = np.sqrt(u1)
    c, s = cos_sin_2pi(u2)
    x, y = r * c, r * s
    z = np.sqrt(np.maximum(0.0, 1.0 - u1))
    t, b = orthonormal_frame(n) if frame is None else frame
    d = t * x[:, None] + b * y[:, None] + n * z[:, None]
    return d, z


def concentric_disk(u1: np.ndarray, u2: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Shirley-Chiu map of [0,1)^2 to the unit disk, area-preserving: returns (x, y)."""
    a = 2.0 * u1 - 1.0
    b = 2.0 * u2 - 1.0
    big = np.abs(a) > np.abs(b)
    with np.errstate(divide="ignore", invalid="ignore"):
        r = np.where(big, a, b)
        phi = np.where(big, (np.pi / 4) * (b / a), np.pi / 2 - (np.pi / 4) * (a / b))
    phi = np.where((a == 0) & (b == 0), 0.0, phi)
    return r * np.cos(phi), r * np.sin(phi)


# ------------------------------------------------------------- scrambled Sobol first vertex

_U32 = np.uint64(0xFFFFFFFF)
#: Laine-Karras style multipliers of Burley's hash-based Owen scrambling (JCGT 2020).
_LK = tuple(np.uint64(c) for c in (0x6C50B47C, 0xB82F1E52, 0xC7AFE638, 0x8D22F6E6))
#: Columns of a path vertex's stratified uniforms (:func:`vertex_uniforms`).
U_PICK, U_L1, U_L2, U_B1, U_B2 = range(5)


def _reverse32(x: np.ndarray) -> np.ndarray:
    """Bit reversal of 32-bit values held in uint64 arrays."""
    for shift, mask in ((1, 0x55555555), (2, 0x33333333), (4, 0x0F0F0F0F), (8, 0x00FF00FF),
                        (16, 0x0000FFFF)):
        s, m = np.uint64(shift), np.uint64(mask)
        x = ((x >> s) & m) | ((x & m) << s)
    return x


def _owen32(x: np.ndarray, seed: np.ndarray) -> np.ndarray:
    """Nested uniform (Owen) scrambling of 32-bit fractions, hashed per ``seed``."""
    x = _reverse32(x)
    with np.errstate(over="ignore"):
        x = (x + seed) & _U32
        for c in _LK:
            x ^= (x * c) & _U32
    return _reverse32(x)


def _sobol1_tables() -> np.ndarray:
    """Second Sobol dimension by bytes: (4, 256) uint64, ``y(i) = XOR_p T[p, byte_p(i)]``."""
    v = [1 << 31]
    for _ in range(31):
        v.append(v[-1] ^ (v[-1] >> 1))
    t = np.zeros((4, 256), np.uint64)
    for p in range(4):
        for b in range(256):
            acc = 0
            for j in range(8):
                if b >> j & 1:
                    acc ^= v[8 * p + j]
            t[p, b] = acc
    return t


SOBOL1 = _sobol1_tables()


def owen_sobol_2d(seed: np.ndarray, index: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Point ``index`` of a shuffled, Owen-scrambled 2-D Sobol sequence per ``seed``.

    ``seed`` and ``index`` broadcast (uint64 holding 32-bit values); returns two arrays of
    uniforms in [0, 1). Every point is uniform on the square (unbiased), and the first
    ``2^k`` points of one seed stratify every dyadic box of area ``2^-k`` (a (0, 2)-net).
    """
    seed = np.asarray(seed, np.uint64)
    i = _owen32(np.asarray(index, np.uint64) & _U32, seed)
    x = _reverse32(i)
    byte = np.uint64(0xFF)
    y = SOBOL1[0][i & byte]
    for p in (1, 2, 3):
        y = y ^ SOBOL1[p][(i >> np.uint64(8 * p)) & byte]
    with np.errstate(over="ignore"):
        sx = mix64(seed + np.uint64(1)) & _U32
        sy = mix64(seed + np.uint64(2)) & _U32
    scale = 1.0 / 4294967296.0
    return _owen32(x, sx).astype(np.float64) * scale, _owen32(y, sy).astype(np.float64) * scale


def owen_sobol_1d(seed: np.ndarray, index: np.ndarray) -> np.ndarray:
    """The first coordinate of :func:`owen_sobol_2d` alone (an Owen-scrambled van der Corput
    sequence: the first ``2^k`` points stratify every interval of length ``2^-k``)."""
    seed = np.asarray(seed, np.uint64)
    x = _reverse32(_owen32(np.asarray(index, np.uint64) & _U32, seed))
    with np.errstate(over="ignore"):
        sx = mix64(seed + np.uint64(1)) & _U32
    return _owen32(x, sx).astype(np.float64) * (1.0 / 4294967296.0)


def vertex_uniforms(streams: np.ndarray, n: int, depths: int) -> np.ndarray:
    """Uniforms of the first ``depths`` path vertices of ``n`` samples per element:
    (m, n, depths, 5).

    Columns ``U_*``: emitter pick, emitter point (2), bounce direction (2); for each
    vertex depth, each pair is an independent scrambled Sobol sequence over the element's
    samples (the pick the first coordinate of a third), so an element's light and bounce
    samples are stratified as its points are. Deeper vertices use the per-path hash.
    """
    streams = np.asarray(streams, np.uint64)
    idx = np.arange(n, dtype=np.uint64)[None, :]
    out = np.empty((streams.shape[0], n, depths, 5))
    for d in range(depths):
        seeds = [(combine(streams, np.uint64(0x51D0 + 8 * d + k)) & _U32)[:, None]
                 for k in range(3)]
        out[..., d, U_L1], out[..., d, U_L2] = owen_sobol_2d(seeds[0], idx)
        out[..., d, U_B1], out[..., d, U_B2] = owen_sobol_2d(seeds[1], idx)
        out[..., d, U_PICK] = owen_sobol_1d(seeds[2], idx)
    return out
