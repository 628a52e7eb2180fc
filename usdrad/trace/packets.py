"""Embree 4 packets called from the compiled kernels, on the library embreex ships.

embreex traces one ray at a time behind a Python call per batch. Here the tracer's own
buffers (:attr:`usdrad.trace.tracer.Tracer.buffers`) become a second Embree scene, built
through ctypes on the ``libembree4`` that embreex's extension module links (found through
that module, so no path is hard-coded), with ``RTC_SCENE_FLAG_ROBUST`` as embreex sets it.
Numba ``nogil`` functions fill SoA packets of 16 rays, or 8 where the CPU runs 8 but not 16
natively (AVX2), with ``valid`` masks for the tail, and call ``rtcIntersect16`` /
``rtcOccluded16`` (``...8``) directly, so a whole tracing job - every vertex of every path,
or every step of every particle - runs in compiled code with no Python between Embree calls.

Embree's structs beyond the documented fields depend on its build
(``RTC_MAX_INSTANCE_LEVEL_COUNT``, ``instPrimID``), so :func:`open_scene` checks the library
when the tracer is built: version 4.x from ``rtcGetDeviceProperty``; canary words after one
``RTCRayHit`` (96 bytes), one ``RTCRay`` (48), one ``RTCRayHitN`` (84 N) and one ``RTCRayN``
(48 N), none of which a hit may overwrite; and 4096 random closest-hit and occlusion rays
whose answers must equal embreex's bit for bit. When any check fails, or
``USDRAD_NO_PACKETS=1``, tracing stays on embreex (one warning says why).
``USDRAD_PACKET_WIDTH=8`` or ``16`` overrides the width (for measurements).
"""

from __future__ import annotations

import ctypes
import os
import warnings

import numpy as np
from embreex import (
    rtcore,  # the extension module that links libembree4
    rtcore_scene,
)
from embreex.mesh_construction import TriangleMesh
from numba import njit

from .offsets import spawn_distances

_JIT = dict(cache=True, nogil=True, error_model="numpy")
#: The hot loops' options: no reference counting (as :data:`usdrad.trace.kernels._HOT`).
_HOT = dict(_JIT, _nrt=False)

#: Packet widths Embree offers from 8 up (``rtcIntersect8``, ``rtcIntersect16``).
WIDTHS = (8, 16)
#: Fields (4-byte words per lane) of an RTCRayN and an RTCRayHitN: 12 ray fields, then 9
#: hit fields.
RAY_FIELDS, RAYHIT_FIELDS = 12, 21
#: Field offsets (SoA: lane j of field f at f * width + j).
F_ORG, F_TNEAR, F_DIR, F_TIME, F_TFAR, F_MASK, F_ID, F_FLAGS = 0, 3, 4, 7, 8, 9, 10, 11
F_U, F_V, F_PRIM, F_GEOM, F_INST = 15, 16, 17, 18, 19
INVALID = np.uint32(0xFFFFFFFF)

RTC_GEOMETRY_TYPE_TRIANGLE = 0
RTC_BUFFER_TYPE_INDEX, RTC_BUFFER_TYPE_VERTEX = 0, 1
RTC_FORMAT_UINT3, RTC_FORMAT_FLOAT3 = 0x5003, 0x9003
RTC_SCENE_FLAG_ROBUST = 1 << 2
RTC_DEVICE_PROPERTY_VERSION = 0
RTC_DEVICE_PROPERTY_NATIVE_RAY8_SUPPORTED = 33
RTC_DEVICE_PROPERTY_NATIVE_RAY16_SUPPORTED = 34

#: Rays of the build-time comparison with embreex.
CHECK_RAYS = 4096

_warned: set[str] = set()


def _library():
    """``libembree4`` as ctypes sees it through embreex's extension module, prototypes set."""
    lib = ctypes.CDLL(rtcore.__file__)
    u64, u32, i32, sz = ctypes.c_uint64, ctypes.c_uint32, ctypes.c_int32, ctypes.c_size_t
    proto = {
        "rtcNewDevice": (u64, [ctypes.c_char_p]),
        "rtcGetDeviceProperty": (ctypes.c_ssize_t, [u64, i32]),
        "rtcGetDeviceError": (i32, [u64]),
        "rtcReleaseDevice": (None, [u64]),
        "rtcNewScene": (u64, [u64]),
        "rtcSetSceneFlags": (None, [u64, i32]),
        "rtcCommitScene": (None, [u64]),
        "rtcReleaseScene": (None, [u64]),
        "rtcNewGeometry": (u64, [u64, i32]),
        "rtcSetNewGeometryBuffer": (u64, [u64, i32, u32, i32, sz, sz]),
        "rtcCommitGeometry": (None, [u64]),
        "rtcAttachGeometry": (u32, [u64, u64]),
        "rtcReleaseGeometry": (None, [u64]),
        "rtcIntersect1": (None, [u64, u64, u64]),
        "rtcOccluded1": (None, [u64, u64, u64]),
        **{f"rtc{q}{w}": (None, [u64, u64, u64, u64])
           for q in ("Intersect", "Occluded") for w in WIDTHS},
    }
    for name, (res, args) in proto.items():
        f = getattr(lib, name)
        f.restype, f.argtypes = res, args
    return lib


class PacketScene:
    """One Embree scene of the tracer's triangles, queried from compiled code.

    Attributes
    ----------
    scene : int
        The RTCScene handle.
    width : int
        Rays per packet: 16 where the CPU runs 16-wide packets natively (AVX-512), else 8
        where it runs 8 (AVX2), else 16.
    intersect, occluded : ctypes functions
        ``rtcIntersect<width>``, ``rtcOccluded<width>``, passed to the compiled kernels as
        arguments (first-class functions: the kernels stay cacheable).
    version : int
        ``rtcGetDeviceProperty(device, VERSION)``, e.g. 40400.
    native : dict
        ``{8: bool, 16: bool}``: which widths this CPU runs natively; Embree traces the
        others lane by lane (see :meth:`buffers`).
    """

    def __init__(self, vertices: np.ndarray, indices: np.ndarray, width: int | None = None):
        lib = self.lib = _library()
        self.device = lib.rtcNewDevice(None)
        if not self.device:
            raise RuntimeError("rtcNewDevice failed")
        self.version = int(lib.rtcGetDeviceProperty(self.device, RTC_DEVICE_PROPERTY_VERSION))
        if not 40000 <= self.version < 50000:
            lib.rtcReleaseDevice(self.device)
            raise RuntimeError(f"Embree {self.version} is not version 4")
        self.native = {8: bool(lib.rtcGetDeviceProperty(
                           self.device, RTC_DEVICE_PROPERTY_NATIVE_RAY8_SUPPORTED)),
                       16: bool(lib.rtcGetDeviceProperty(
                           self.device, RTC_DEVICE_PROPERTY_NATIVE_RAY16_SUPPORTED))}
        self.width = width or (8 if self.native[8] and not self.native[16] else 16)
        self.scene = lib.rtcNewScene(self.device)
        lib.rtcSetSceneFlags(self.scene, RTC_SCENE_FLAG_ROBUST)
        v = np.ascontiguousarray(vertices, dtype=np.float32)
        t = np.ascontiguousarray(indices, dtype=np.uint32)
        if v.shape[0]:
            geom = lib.rtcNewGeometry(self.device, RTC_GEOMETRY_TYPE_TRIANGLE)
            vp = lib.rtcSetNewGeometryBuffer(geom, RTC_BUFFER_TYPE_VERTEX, 0,
                                             RTC_FORMAT_FLOAT3, 16, v.shape[0])
            ip = lib.rtcSetNewGeometryBuffer(geom, RTC_BUFFER_TYPE_INDEX, 0, RTC_FORMAT_UINT3,
                                             12, t.shape[0])
            if not vp or not ip:
                raise RuntimeError("rtcSetNewGeometryBuffer failed")
            v4 = np.zeros((v.shape[0], 4), np.float32)
            v4[:, :3] = v
            ctypes.memmove(vp, v4.ctypes.data, v4.nbytes)
            ctypes.memmove(ip, t.ctypes.data, t.nbytes)
            lib.rtcCommitGeometry(geom)
            lib.rtcAttachGeometry(self.scene, geom)
            lib.rtcReleaseGeometry(geom)
        lib.rtcCommitScene(self.scene)
        err = lib.rtcGetDeviceError(self.device)
        if err:
            self.close()
            raise RuntimeError(f"Embree error {err} building the scene")
        self.intersect = getattr(lib, f"rtcIntersect{self.width}")
        self.occluded = getattr(lib, f"rtcOccluded{self.width}")

    def buffers(self) -> tuple:
        """Scratch packets for one thread: RTCRayHitN and RTCRayN (N = :attr:`width`) as
        float32 and uint32 views of 64-byte aligned memory, and the ``valid`` mask (N,)
        int32, 64-byte aligned as Embree asks. The ray fields the compiled queries do not
        write are set here, once: tnear and time 0, mask all ones, id and flags 0 (so
        :func:`intersect` and :func:`occluded` take packets from here only).

        The RTCRayN view lies at the start of a whole RTCRayHitN: where the CPU has no
        native path of that width, Embree 4's ``rtcOccludedN`` reads each valid lane as a
        ray *with hit* and writes it back, so it rewrites the 36 N bytes after an RTCRayN
        with what they held when it read them. On memory of its own that is harmless; on a
        neighbour's heap memory another thread may have changed it in the meantime (heap
        corruption and wrong answers, seen under two threads on an AVX2 CPU).
        """
        def aligned(words):
            raw = np.zeros(words + 16, np.uint32)
            off = (-raw.ctypes.data % 64) // 4
            return raw[off:off + words]

        w = self.width
        hit = aligned(RAYHIT_FIELDS * w)
        ray = aligned(RAYHIT_FIELDS * w)[:RAY_FIELDS * w]
        for p in (hit, ray):   # the fields the kernels never write (zero: tnear, time, id, flags)
            p[F_MASK * w:(F_MASK + 1) * w] = INVALID
        valid = aligned(w).view(np.int32)
        return (hit.view(np.float32), hit, ray.view(np.float32), ray, valid)

    def __del__(self):
        self.close()

    def close(self) -> None:
        if getattr(self, "scene", 0):
            self.lib.rtcReleaseScene(self.scene)
            self.scene = 0
        if getattr(self, "device", 0):
            self.lib.rtcReleaseDevice(self.device)
            self.device = 0


# ----------------------------------------------------------------------- compiled queries

@njit(inline="always")
def _load(f, i, base, org, dirs, far, valid, n):
    """Rays ``base..base+W-1`` (those below ``n``; ``W`` = ``valid.shape[0]``) into the SoA
    packet (``f`` float32 and ``i`` uint32 views of it), the other lanes masked off: how
    many are live. Only origin, direction and ``tfar`` are written: the packet's other ray
    fields (tnear, time, mask, id, flags), which Embree reads but never writes, were set
    once by :meth:`PacketScene.buffers`."""
    W = valid.shape[0]
    cnt = min(W, n - base)
    for j in range(W):
        if j < cnt:
            r = base + j
            valid[j] = -1
            f[F_ORG * W + j] = org[r, 0]
            f[(F_ORG + 1) * W + j] = org[r, 1]
            f[(F_ORG + 2) * W + j] = org[r, 2]
            f[F_DIR * W + j] = dirs[r, 0]
            f[(F_DIR + 1) * W + j] = dirs[r, 1]
            f[(F_DIR + 2) * W + j] = dirs[r, 2]
            f[F_TFAR * W + j] = far[r]
        else:
            valid[j] = 0
    return cnt


@njit(**_HOT)
def intersect(fn, scene, n, org, dirs, far, prim, tfar, u, v, hf, hi, valid):
    """Closest hits of rays ``0..n-1`` (float32 ``org``/``dirs`` (n, 3), ``far`` (n,)) in
    packets of ``valid.shape[0]``: ``prim`` (n,) int32 (-1: miss), ``tfar``, ``u``, ``v``
    (n,) float32, as embreex's ``run(output=1)`` gives them (``far`` where nothing was
    hit)."""
    W = valid.shape[0]
    for base in range(0, n, W):
        cnt = _load(hf, hi, base, org, dirs, far, valid, n)
        for j in range(W):
            hi[F_GEOM * W + j] = INVALID
            hi[F_PRIM * W + j] = INVALID
            hi[F_INST * W + j] = INVALID
        fn(valid.ctypes.data, scene, hf.ctypes.data, 0)
        for j in range(cnt):
            i = base + j
            g = hi[F_GEOM * W + j]
            prim[i] = -1 if g == INVALID else np.int32(hi[F_PRIM * W + j])
            tfar[i] = hf[F_TFAR * W + j]
            u[i] = hf[F_U * W + j]
            v[i] = hf[F_V * W + j]


@njit(**_HOT)
def occluded(fn, scene, n, org, dirs, far, out, rf, ri, valid):
    """Occlusion of rays ``0..n-1`` within ``far`` in packets of ``valid.shape[0]``:
    ``out`` (n,) int32, 0 where blocked and -1 where free (embreex's
    ``run(query="OCCLUDED")``)."""
    W = valid.shape[0]
    for base in range(0, n, W):
        cnt = _load(rf, ri, base, org, dirs, far, valid, n)
        fn(valid.ctypes.data, scene, rf.ctypes.data, 0)
        for j in range(cnt):
            out[base + j] = 0 if rf[F_TFAR * W + j] < 0 else -1


# ----------------------------------------------------------------------- build-time checks

def struct_sizes(width: int) -> tuple:
    """The struct sizes assumed, in words: RTCRayHit, RTCRay, RTCRayHitN, RTCRayN."""
    return (24, 12, RAYHIT_FIELDS * width, RAY_FIELDS * width)


def _canary_check(ps: PacketScene, o: np.ndarray, d: np.ndarray,
                  sizes: tuple | None = None) -> str | None:
    """Trace one ray that hits (origin ``o``, direction ``d``) as a single ray and as a
    packet of ``ps.width``, each struct (``sizes`` words, default :func:`struct_sizes`)
    followed by canary words: None if none was touched."""
    W = ps.width
    sizes = struct_sizes(W) if sizes is None else sizes
    canary = np.uint32(0xA5C3E1F7)
    lib = ps.lib
    for words, packet, hit in zip(sizes, (False, False, True, True), (True, False, True, False)):
        buf = np.full(words + 160, canary, np.uint32)
        off = (-buf.ctypes.data % 64) // 4
        b = buf[off:off + words + 128]
        f = b.view(np.float32)
        lanes = W if packet else 1
        for j in range(lanes):
            for k in range(3):
                f[(F_ORG + k) * lanes + j] = o[k]
                f[(F_DIR + k) * lanes + j] = d[k]
            f[F_TNEAR * lanes + j] = 0.0
            f[F_TIME * lanes + j] = 0.0
            f[F_TFAR * lanes + j] = 1e30
            b[F_MASK * lanes + j] = INVALID
            b[F_ID * lanes + j] = 0
            b[F_FLAGS * lanes + j] = 0
            if hit:
                # hit fields after the ray: geomID, instID[0] invalid (single ray: 12 words
                # of ray, then Ng (3), u, v, primID, geomID, instID, instPrimID)
                for k in range(12, 21):
                    if k * lanes + j < words:
                        b[k * lanes + j] = INVALID if k >= 17 else 0
        if packet:
            valid = np.full(W, -1, np.int32)
            fn = ps.intersect if hit else ps.occluded
            fn(valid.ctypes.data, ps.scene, b.ctypes.data, 0)
        else:
            fn = lib.rtcIntersect1 if hit else lib.rtcOccluded1
            fn(ps.scene, b.ctypes.data, 0)
        if not np.all(b[words:] == canary):
            what = ("RTCRayHit" if hit else "RTCRay") + (str(W) if packet else "")
            return f"Embree wrote past the {4 * words} bytes assumed for {what}"
        if hit and b[F_GEOM * lanes] == INVALID:
            return "the canary ray missed"
    return None


#: Most triangles of the scene the build-time comparison traces (embreex builds its scene
#: one element at a time through Python: the whole scene would cost seconds).
CHECK_TRIANGLES = 4096


def _compare_check(tracer, rng: np.random.Generator, width: int) -> str | None:
    """CHECK_RAYS random rays from points on up to CHECK_TRIANGLES of the tracer's triangles,
    traced in a packet scene of packets ``width`` wide (the bake's) and an embreex scene of
    those triangles: closest hits and occlusion must agree bit for bit (the same code builds
    the bake's packet scene)."""
    tri = tracer.triangles
    if tri.shape[0] == 0:
        return None
    m = min(CHECK_TRIANGLES, tri.shape[0])
    keep = np.sort(rng.choice(tri.shape[0], m, replace=False))
    sub = np.ascontiguousarray(tri[keep], np.float32)
    ref = rtcore_scene.EmbreeScene()
    ref_mesh = TriangleMesh(ref, sub.reshape(-1, 3), np.arange(3 * m, dtype=np.int32).reshape(m, 3))
    ps = PacketScene(sub.reshape(-1, 3), np.arange(3 * m, dtype=np.uint32).reshape(m, 3), width)
    try:
        n = CHECK_RAYS
        idx = rng.integers(0, m, n)
        a, b = rng.random(n), rng.random(n)
        flip = a + b > 1
        a, b = np.where(flip, 1 - a, a), np.where(flip, 1 - b, b)
        t = tri[keep[idx]]
        x = t[:, 0] + a[:, None] * (t[:, 1] - t[:, 0]) + b[:, None] * (t[:, 2] - t[:, 0])
        g = tracer.normal[keep[idx]]
        x = x + spawn_distances(tracer.spawn, keep[idx], g)[:, None] * g
        d = rng.normal(size=(n, 3))
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        o32 = np.ascontiguousarray(x, np.float32)
        d32 = np.ascontiguousarray(d, np.float32)
        far = np.full(n, 1e30, np.float32)
        r = ref.run(o32, d32, dists=far.copy(), output=1)
        ref_prim, ref_t, ref_u, ref_v = r["primID"], r["tfar"], r["u"], r["v"]
        hf, hi, rf, ri, valid = ps.buffers()
        prim, tf = np.empty(n, np.int32), np.empty(n, np.float32)
        u, v = np.empty(n, np.float32), np.empty(n, np.float32)
        intersect(ps.intersect, ps.scene, n, o32, d32, far, prim, tf, u, v, hf, hi, valid)
        hit = ref_prim >= 0
        same = (np.array_equal(prim, ref_prim) and np.array_equal(tf, ref_t)
                and np.array_equal(u[hit], ref_u[hit]) and np.array_equal(v[hit], ref_v[hit]))
        if not same:
            bad = int(np.sum((prim != ref_prim) | (tf != ref_t)))
            return f"{bad} of {n} closest hits differ from embreex's"
        dist = (np.where(hit, ref_t, 1.0) * rng.uniform(0.5, 1.5, n)).astype(np.float32)
        ref_occ = np.asarray(ref.run(o32, d32, dists=dist.copy(), query="OCCLUDED")) >= 0
        occ = np.empty(n, np.int32)
        occluded(ps.occluded, ps.scene, n, o32, d32, dist, occ, rf, ri, valid)
        if not np.array_equal(occ >= 0, ref_occ):
            return f"{int(np.sum((occ >= 0) != ref_occ))} of {n} occlusion answers differ " \
                   "from embreex's"
        return None
    finally:
        ps.close()
        del ref_mesh


def open_scene(tracer, seed: int = 0) -> PacketScene | None:
    """A checked :class:`PacketScene` of the tracer's buffers, or None (tracing stays on
    embreex) with one warning per reason and process."""
    if os.environ.get("USDRAD_NO_PACKETS", "") not in ("", "0"):
        return None
    try:
        ps = PacketScene(*tracer.buffers, width=_width())
    except (OSError, AttributeError, RuntimeError, ValueError) as exc:
        _warn(f"Embree packets unavailable ({exc}); tracing with embreex")
        return None
    rng = np.random.default_rng(seed)
    why = None
    tri = tracer.triangles
    if tri.shape[0]:
        k = int(np.argmax(tracer.area))
        o = tri[k].mean(axis=0) + np.sqrt(tracer.area[k]) * tracer.normal[k]
        d = -tracer.normal[k]
        why = _canary_check(ps, o, d) or _compare_check(tracer, rng, ps.width)
    if why is not None:
        ps.close()
        _warn(f"Embree packets failed a check ({why}); tracing with embreex")
        return None
    return ps


def _width() -> int | None:
    """``USDRAD_PACKET_WIDTH`` (8 or 16), or None: the CPU's native width."""
    w = os.environ.get("USDRAD_PACKET_WIDTH", "")
    if w in ("", "0"):
        return None
    if w not in ("8", "16"):
        raise ValueError(f"USDRAD_PACKET_WIDTH must be 8 or 16, not {w!r}")
    return int(w)


def _warn(message: str) -> None:
    if message not in _warned:
        _warned.add(message)
        warnings.warn(message, RuntimeWarning, stacklevel=3)
