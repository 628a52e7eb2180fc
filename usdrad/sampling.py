"""Counter-based random numbers and the sample warps the estimators use.

Random numbers are a pure function of (seed, element key, sample index, dimension), so a
bake is bit-identical whatever the batching or thread count: every element owns its stream.

Every routine here has one implementation, compiled by numba and callable both from the
compiled kernels and from numpy code:

* single-valued routines (:func:`mix64`, :func:`combine`, :func:`uniform`,
  :func:`owen_sobol_1d`) are numba ufuncs: scalars inside kernels, uint64 arrays (any
  broadcast) from numpy;
* routines with several results are scalar ``njit`` functions (``*_1``: one point), with an
  array form of the same name without the suffix that loops over them in compiled code.

Integer arithmetic wraps modulo 2^64 as uint64 arithmetic does.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, vectorize

_JIT = dict(cache=True, nogil=True, error_model="numpy")
_UFUNC = dict(cache=True, nopython=True)
_M1 = np.uint64(0xBF58476D1CE4E5B9)
_M2 = np.uint64(0x94D049BB133111EB)
_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_UNIFORM = np.uint64(0x632BE59BD9B4E019)
_PAIRS = np.uint64(0x2545F4914F6CDD1D)
_S11, _S27, _S30, _S31, _S32 = (np.uint64(s) for s in (11, 27, 30, 31, 32))
_LOW32 = np.uint64(0xFFFFFFFF)
_SCALE32 = 1.0 / 4294967296.0
_SCALE53 = 1.0 / 9007199254740992.0
_U64 = ["uint64(uint64, uint64)"]


@vectorize(["uint64(uint64)"], **_UFUNC)
def mix64(x):
    """splitmix64 finaliser."""
    x = (x ^ (x >> _S30)) * _M1
    x = (x ^ (x >> _S27)) * _M2
    return x ^ (x >> _S31)


@vectorize(_U64, **_UFUNC)
def combine(a, b):
    """Hash two uint64 streams into one."""
    return mix64(a * _GOLDEN + mix64(b + _GOLDEN))


@vectorize(["float64(uint64, uint64)"], **_UFUNC)
def uniform(stream, dim):
    """A uniform float in [0, 1) (53 bits) for a stream key at dimension ``dim``."""
    return np.float64(combine(stream, dim + _UNIFORM) >> _S11) * _SCALE53


@njit(inline="always")
def search_right(cdf, u):
    """First index of the sorted ``cdf`` (n,) whose value exceeds ``u`` (bisection)."""
    lo, hi = 0, cdf.shape[0]
    while lo < hi:
        mid = (lo + hi) >> 1
        if cdf[mid] <= u:
            lo = mid + 1
        else:
            hi = mid
    return lo


@njit(inline="always")
def path_uniforms_1(key, dim):
    """Six uniforms in [0, 1) (32 bits each) of one path vertex from three hashes: emitter
    pick, emitter point (2), bounce direction (2), roulette. Cheaper than :func:`uniform`
    per dimension where 2^-32 resolution is plenty."""
    h = combine(key, dim + _PAIRS)
    u0 = np.float64(h >> _S32) * _SCALE32
    u1 = np.float64(h & _LOW32) * _SCALE32
    h = mix64(h + _GOLDEN)
    u2 = np.float64(h >> _S32) * _SCALE32
    u3 = np.float64(h & _LOW32) * _SCALE32
    h = mix64(h + _GOLDEN)
    return u0, u1, u2, u3, np.float64(h >> _S32) * _SCALE32, np.float64(h & _LOW32) * _SCALE32


@njit(**_JIT)
def path_uniforms(keys, dim):
    """:func:`path_uniforms_1` of every key: ``keys`` (n,) uint64 -> (n, 6) float64."""
    out = np.empty((keys.shape[0], 6))
    for i in range(keys.shape[0]):
        out[i, 0], out[i, 1], out[i, 2], out[i, 3], out[i, 4], out[i, 5] = \
            path_uniforms_1(keys[i], np.uint64(dim))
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


#: Salt of the per-sample path streams: sample i of an element with stream s traces the
#: path ``combine(s, i + PATH_SALT)``.
PATH_SALT = np.uint64(0x5A5A)


@njit(**_JIT)
def stratified_square_1(stream, cols, rows, n, out, keyed, order):
    """``n`` stratified points in [0,1)^2 of one stream into ``out`` (n, 2).

    A jittered ``cols x rows`` grid (sample ``j c + i`` in column i, row j), or with
    ``cols = 0`` Latin-hypercube strata (one sample in every 1/n slab along each axis,
    pairing shuffled by the stream). ``keyed`` (n,) float64 and ``order`` (n,) int64 are
    scratch space."""
    for i in range(n):
        key = combine(stream, np.uint64(i))
        out[i, 0] = uniform(key, np.uint64(0))
        out[i, 1] = uniform(key, np.uint64(1))
    if cols > 0:
        for i in range(n):
            out[i, 0] = (i % cols + out[i, 0]) / cols
            out[i, 1] = (i // cols + out[i, 1]) / rows
    else:
        for i in range(n):
            keyed[i] = uniform(combine(stream, np.uint64(i)), np.uint64(2))
        perm = np.argsort(keyed)
        for i in range(n):
            order[i] = perm[i]
        for i in range(n):
            out[i, 0] = (i + out[i, 0]) / n
            out[i, 1] = (order[i] + out[i, 1]) / n


@njit(**_JIT)
def _stratified_square(streams, n, cols, rows):
    out = np.empty((streams.shape[0], n, 2))
    keyed, order = np.empty(n), np.empty(n, np.int64)
    for e in range(streams.shape[0]):
        stratified_square_1(streams[e], cols, rows, n, out[e], keyed, order)
    return out


def stratified_square(stream: np.ndarray, n: int) -> np.ndarray:
    """``n`` stratified points in [0,1)^2 for each of ``m`` streams: (m,) -> (m, n, 2).

    A jittered ``c x r`` grid (:func:`grid_shape`), else Latin-hypercube strata
    (:func:`stratified_square_1`). Latin strata alone leave the 2-D variation unstratified:
    they used to serve every power of two with an odd exponent, where a 2:1 grid now does
    (Cornell box, level 2 x 8192, 6 seeds: RMS error 0.81 -> 0.77 %).
    """
    cols, rows = grid_shape(n)
    return _stratified_square(np.ascontiguousarray(stream, dtype=np.uint64), int(n), cols, rows)


def square_to_triangle(st: np.ndarray) -> np.ndarray:
    """Fold [0,1)^2 onto the reference triangle {s, t >= 0, s + t <= 1}, uniformly: (..., 2)."""
    s, t = st[..., 0], st[..., 1]
    flip = s + t > 1.0
    return np.stack([np.where(flip, 1.0 - s, s), np.where(flip, 1.0 - t, t)], axis=-1)


@njit(inline="always")
def tangent_frame_1(n0, n1, n2):
    """Tangents (t, b) completing a unit normal to a right-handed frame (Duff et al. 2017)."""
    sign = 1.0 if n2 >= 0.0 else -1.0
    a = -1.0 / (sign + n2)
    b = n0 * n1 * a
    return (1.0 + sign * n0 ** 2 * a, sign * b, -sign * n0), (b, sign + n1 ** 2 * a, -n1)


@njit(**_JIT)
def _frames(n):
    t, b = np.empty_like(n), np.empty_like(n)
    for i in range(n.shape[0]):
        ti, bi = tangent_frame_1(n[i, 0], n[i, 1], n[i, 2])
        t[i, 0], t[i, 1], t[i, 2] = ti
        b[i, 0], b[i, 1], b[i, 2] = bi
    return t, b


def orthonormal_frame(n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`tangent_frame_1` of unit normals ``n`` (m, 3): tangents t, b, each (m, 3)."""
    return _frames(np.ascontiguousarray(n, dtype=np.float64))


#: Taylor coefficients of sin (x^3 ... x^15) and cos (x^2 ... x^16): on |x| <= pi/4 the
#: truncation error is below 1e-16, so :func:`cos_sin_2pi_1` is as accurate as ``math.cos``.
_S1, _S2, _S3, _S4, _S5, _S6, _S7 = ((-1) ** k / math.factorial(2 * k + 1) for k in range(1, 8))
_C1, _C2, _C3, _C4, _C5, _C6, _C7, _C8 = ((-1) ** k / math.factorial(2 * k) for k in range(1, 9))


@njit(inline="always")
def cos_sin_2pi_1(u):
    """cos and sin of ``2 pi u`` for ``u`` in [0, 1].

    The quarter turn nearest ``u`` is taken off exactly (``u - q/4`` has no rounding), which
    leaves ``|x| <= pi/4`` for two short polynomials: about 3x cheaper than ``math.cos`` in
    the kernels, where the bounce's cosine was a quarter of a vertex's shading.
    """
    q = math.floor(4.0 * u + 0.5)
    x = (2.0 * math.pi) * (u - 0.25 * q)
    z = x * x
    s = x + x * (z * (_S1 + z * (_S2 + z * (_S3 + z * (_S4 + z * (_S5 + z * (_S6 + z * _S7)))))))
    c = 1.0 + z * (_C1 + z * (_C2 + z * (_C3 + z * (_C4 + z * (_C5 + z * (_C6 + z * (
        _C7 + z * _C8)))))))
    # the quarter turn rotates (c, s): k = 0 (c, s), 1 (-s, c), 2 (-c, -s), 3 (s, -c)
    k = int(q) & 3
    odd = (k & 1) == 1
    return ((1 - 2 * ((k ^ (k >> 1)) & 1)) * (s if odd else c),
            (1 - 2 * (k >> 1)) * (c if odd else s))


@njit(**_JIT)
def _cos_sin_2pi(u):
    c, s = np.empty_like(u), np.empty_like(u)
    for i in range(u.shape[0]):
        c[i], s[i] = cos_sin_2pi_1(u[i])
    return c, s


def cos_sin_2pi(u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`cos_sin_2pi_1` of every ``u`` (n,): cos (n,), sin (n,)."""
    return _cos_sin_2pi(np.ascontiguousarray(u, dtype=np.float64))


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


@njit(inline="always")
def concentric_disk_1(u1, u2):
    """Shirley-Chiu map of [0,1)^2 to the unit disk, area-preserving: (x, y)."""
    p = 2.0 * u1 - 1.0
    q = 2.0 * u2 - 1.0
    if p == 0.0 and q == 0.0:
        return 0.0, 0.0
    if abs(p) > abs(q):
        r, phi = p, (math.pi / 4) * (q / p)
    else:
        r, phi = q, math.pi / 2 - (math.pi / 4) * (p / q)
    return r * math.cos(phi), r * math.sin(phi)


@njit(**_JIT)
def _concentric_disk(u1, u2):
    x, y = np.empty_like(u1), np.empty_like(u1)
    for i in range(u1.shape[0]):
        x[i], y[i] = concentric_disk_1(u1[i], u2[i])
    return x, y


def concentric_disk(u1: np.ndarray, u2: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`concentric_disk_1` of every pair: ``u1``, ``u2`` (n,) -> x, y (n,)."""
    return _concentric_disk(np.ascontiguousarray(u1, dtype=np.float64),
                            np.ascontiguousarray(u2, dtype=np.float64))


# ------------------------------------------------------------- scrambled Sobol first vertex

_U32 = _LOW32
#: Laine-Karras style multipliers of Burley's hash-based Owen scrambling (JCGT 2020).
_LK0, _LK1, _LK2, _LK3 = (np.uint64(c) for c in (0x6C50B47C, 0xB82F1E52, 0xC7AFE638, 0x8D22F6E6))
_R1, _R2, _R4, _R8, _R16 = (np.uint64(c) for c in (0x55555555, 0x33333333, 0x0F0F0F0F,
                                                   0x00FF00FF, 0x0000FFFF))
_ONE, _TWO, _FOUR, _EIGHT, _SIXTEEN, _S24 = (np.uint64(c) for c in (1, 2, 4, 8, 16, 24))
_BYTE = np.uint64(0xFF)
#: Columns of a path vertex's stratified uniforms (:func:`vertex_uniforms`).
U_PICK, U_L1, U_L2, U_B1, U_B2 = range(5)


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


@njit(inline="always")
def _reverse32(x):
    """Bit reversal of a 32-bit value held in a uint64."""
    x = ((x >> _ONE) & _R1) | ((x & _R1) << _ONE)
    x = ((x >> _TWO) & _R2) | ((x & _R2) << _TWO)
    x = ((x >> _FOUR) & _R4) | ((x & _R4) << _FOUR)
    x = ((x >> _EIGHT) & _R8) | ((x & _R8) << _EIGHT)
    return ((x >> _SIXTEEN) & _R16) | ((x & _R16) << _SIXTEEN)


@njit(inline="always")
def _owen32(x, seed):
    """Nested uniform (Owen) scrambling of a 32-bit fraction, hashed per ``seed``."""
    x = (_reverse32(x) + seed) & _U32
    x ^= (x * _LK0) & _U32
    x ^= (x * _LK1) & _U32
    x ^= (x * _LK2) & _U32
    x ^= (x * _LK3) & _U32
    return _reverse32(x)


@njit(inline="always")
def owen_sobol_2d_1(seed, index):
    """Point ``index`` of a shuffled, Owen-scrambled 2-D Sobol sequence per ``seed``
    (uint64 holding 32-bit values): two uniforms in [0, 1).

    Every point is uniform on the square (unbiased), and the first ``2^k`` points of one
    seed stratify every dyadic box of area ``2^-k`` (a (0, 2)-net)."""
    i = _owen32(index & _U32, seed)
    x = _reverse32(i)
    y = (SOBOL1[0, i & _BYTE] ^ SOBOL1[1, (i >> _EIGHT) & _BYTE]
         ^ SOBOL1[2, (i >> _SIXTEEN) & _BYTE] ^ SOBOL1[3, (i >> _S24) & _BYTE])
    sx = mix64(seed + _ONE) & _U32
    sy = mix64(seed + _TWO) & _U32
    return (np.float64(_owen32(x, sx)) * _SCALE32, np.float64(_owen32(y, sy)) * _SCALE32)


@vectorize(["float64(uint64, uint64)"], **_UFUNC)
def owen_sobol_1d(seed, index):
    """The first coordinate of :func:`owen_sobol_2d_1` alone (an Owen-scrambled van der
    Corput sequence: the first ``2^k`` points stratify every interval of length ``2^-k``)."""
    x = _reverse32(_owen32(index & _U32, seed))
    return np.float64(_owen32(x, mix64(seed + _ONE) & _U32)) * _SCALE32


@njit(**_JIT)
def _owen_sobol_2d(seed, index):
    x, y = np.empty(seed.shape[0]), np.empty(seed.shape[0])
    for i in range(seed.shape[0]):
        x[i], y[i] = owen_sobol_2d_1(seed[i], index[i])
    return x, y


def owen_sobol_2d(seed, index) -> tuple[np.ndarray, np.ndarray]:
    """:func:`owen_sobol_2d_1` over broadcast ``seed`` and ``index`` (uint64): x, y."""
    s, i = np.broadcast_arrays(np.asarray(seed, np.uint64), np.asarray(index, np.uint64))
    x, y = _owen_sobol_2d(np.ascontiguousarray(s).ravel(), np.ascontiguousarray(i).ravel())
    return x.reshape(s.shape), y.reshape(s.shape)


@njit(**_JIT)
def fill_vertex_uniforms(streams, n, out):
    """Uniforms of the first ``D`` path vertices of ``n`` samples per element into ``out``
    (m, n, D, 5): see :func:`vertex_uniforms`."""
    for e in range(streams.shape[0]):
        for d in range(out.shape[2]):
            s0 = combine(streams[e], np.uint64(0x51D0 + 8 * d)) & _U32
            s1 = combine(streams[e], np.uint64(0x51D1 + 8 * d)) & _U32
            s2 = combine(streams[e], np.uint64(0x51D2 + 8 * d)) & _U32
            for i in range(n):
                idx = np.uint64(i)
                out[e, i, d, U_L1], out[e, i, d, U_L2] = owen_sobol_2d_1(s0, idx)
                out[e, i, d, U_B1], out[e, i, d, U_B2] = owen_sobol_2d_1(s1, idx)
                out[e, i, d, U_PICK] = owen_sobol_1d(s2, idx)


def vertex_uniforms(streams: np.ndarray, n: int, depths: int) -> np.ndarray:
    """Uniforms of the first ``depths`` path vertices of ``n`` samples per element:
    (m, n, depths, 5).

    Columns ``U_*``: emitter pick, emitter point (2), bounce direction (2); for each
    vertex depth, each pair is an independent scrambled Sobol sequence over the element's
    samples (the pick the first coordinate of a third), so an element's light and bounce
    samples are stratified as its points are. Deeper vertices use the per-path hash.
    """
    streams = np.ascontiguousarray(streams, dtype=np.uint64)
    out = np.empty((streams.shape[0], n, depths, 5))
    fill_vertex_uniforms(streams, n, out)
    return out
