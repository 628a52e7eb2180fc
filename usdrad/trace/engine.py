"""A scene ready for queries: the BVH, the emitter distribution and the compiled kernels' tables."""

from __future__ import annotations

import os
from dataclasses import dataclass, field, replace

import numpy as np

from ..sampling import max3
from ..scene import Scene
from . import packets
from .frame import tracing_scene
from .lights import Emitters
from .polygon import EXACT_DEPTH, NEVER
from .surface import TEX_EMISSION, Surface, through_cutouts, visible
from .tracer import Tracer


def use_compiled() -> bool:
    """Whether engines run the compiled kernels (the default) or the numpy reference
    (``USDRAD_NO_JIT=1``: the same random numbers and arithmetic, for checking the kernels)."""
    return os.environ.get("USDRAD_NO_JIT", "") in ("", "0")


def two_sided_triangles(scene: Scene, patch: np.ndarray) -> np.ndarray:
    """Whether each BVH triangle (owned by ``patch`` (T,)) belongs to a double-sided prim."""
    sided = np.array([p.double_sided for p in scene.prims] + [False], bool)
    return sided[scene.prim[patch]] if patch.size else np.zeros(0, bool)


@dataclass
class Engine:
    """A scene ready for queries: the BVH and the emitter distribution, built once."""

    scene: Scene
    tracer: Tracer
    emitters: Emitters
    threads: int = 1
    #: paths in flight at once in a compiled tracing job (points per job on the numpy path):
    #: their buffers stay in cache
    chunk: int = 1 << 13
    #: per-triangle and emitter tables for the compiled kernels
    tables: dict = field(default_factory=dict, repr=False)
    #: trace with the compiled kernels (False: the numpy reference, :func:`use_compiled`)
    compiled: bool = True
    #: albedo, emission and cut-outs at points and hits (textures)
    surface: Surface | None = None
    #: the same triangles as an Embree scene the compiled loops query in packets (None:
    #: embreex only; :func:`usdrad.trace.packets.open_scene`)
    packets: packets.PacketScene | None = None
    #: split each path's light by the emitter that sent it (``--per-light``; the numpy
    #: reference traces: ``trace_paths(groups=...)``)
    per_light: bool = False

    @classmethod
    def build(cls, scene: Scene, threads: int = 1, exact: bool = False) -> Engine:
        """The engine of ``scene`` in its tracing frame (:func:`usdrad.trace.frame.tracing_scene`:
        ``engine.scene`` is a moved and scaled copy for scenes float32 cannot trace as they are).
        ``exact``: the path tracer samples planar emitters at each path's first vertex in
        proportion to their exact unoccluded light (:meth:`usdrad.trace.lights.Emitters._exact`,
        :data:`usdrad.trace.polygon.EXACT_DEPTH`; ``--exact-lights``, off by default: on the
        Cornell box's cells it removes a few per cent of the variance for about 1.26x the
        bake time; docs/lights.md); else, and at deeper vertices, by area, shared with
        bounce hits."""
        scene = tracing_scene(scene)
        tracer = Tracer(scene, threads=1)
        surface = Surface.build(scene, tracer.patch, tracer.uv)
        emitters = Emitters(scene, tracer.triangles, tracer.patch, tracer.normal, tracer.area,
                            tracer.floor, surface, exact)
        tri_emission = np.ascontiguousarray(scene.emission[tracer.patch])
        glows = (max3(tri_emission) > 0) | ((surface.tri_tex & TEX_EMISSION) > 0)
        # the first vertex whose bounce hits count a triangle's emission: next-event
        # estimation counts all the light of exact emitters at the first vertices
        glows = np.where(glows, 0, NEVER).astype(np.int64)
        glows[emitters.exact_tri] = EXACT_DEPTH
        tables = dict(
            emitters=emitters.tables(),
            em_tri=np.ascontiguousarray(emitters.textured_rows(), np.int64),
            tri=(np.ascontiguousarray(tracer.normal),
                 np.ascontiguousarray(scene.albedo[tracer.patch]), tri_emission,
                 np.ascontiguousarray(glows),
                 np.ascontiguousarray(emitters.sel_over_area),
                 np.ascontiguousarray(two_sided_triangles(scene, tracer.patch))),
            env=np.ascontiguousarray(emitters.env, dtype=np.float64),
            dome=emitters.dome_tables(),
            shape=emitters.shape,
            exact=emitters.exact_tables(),
            surf=surface.tables())
        # light linking is traced by the numpy reference (the kernels do not carry it)
        compiled = use_compiled() and not emitters.linked
        return cls(scene, tracer, emitters, max(1, int(threads)), tables=tables,
                   compiled=compiled, surface=surface,
                   packets=packets.open_scene(tracer) if compiled else None)

    def first_hits(self, origins: np.ndarray, directions: np.ndarray):
        """Closest opaque hits of rays (n, 3) through cut-outs: ``tri`` (n,) int64 (-1: a
        miss), ``t`` (n,) float64 and the barycentrics ``u``, ``v`` (n,) float32."""
        if not self.surface.textured:
            tri, t = self.tracer.intersect(origins, directions)
            z = np.zeros(tri.shape[0], np.float32)
            return tri, t, z, z
        o32 = np.ascontiguousarray(origins, np.float32)
        d32 = np.ascontiguousarray(directions, np.float32)
        far = np.full(o32.shape[0], 1e30, np.float32)
        tri, t, u, v = self.tracer.intersect_uv(o32, d32, far)
        if self.surface.cutouts:
            through_cutouts(self.tracer, self.surface, o32, d32, far, tri, t, u, v)
        return tri, t.astype(np.float64), u, v

    def unoccluded(self, origins: np.ndarray, directions: np.ndarray,
                   dist: np.ndarray) -> np.ndarray:
        """Shadow rays (k, 3), lengths (k,): True where nothing opaque is in the way."""
        if not self.surface.cutouts:
            return ~self.tracer.occluded(origins, directions, dist)
        return visible(self.tracer, self.surface, np.ascontiguousarray(origins, np.float32),
                       np.ascontiguousarray(directions, np.float32),
                       np.ascontiguousarray(dist, np.float32))

    def back_sides(self) -> Engine:
        """The same BVH and emitters seen from the back of every double-sided patch: their
        normals flipped and their emission zero (double-sided surfaces emit from the front
        only), for estimating the back sides' radiosity."""
        scene = self.scene
        ds = two_sided_triangles(scene, np.arange(scene.n_patches))
        back = replace(scene, sign=np.where(ds, -scene.sign, scene.sign))
        # only the back sides' own points are dark: hits on the front of another
        # double-sided emitter still see its emission (constant or textured)
        surface = replace(self.surface, dark=ds)
        return Engine(back, self.tracer, self.emitters, self.threads, self.chunk, self.tables,
                      self.compiled, surface, packets=self.packets)

    def close(self) -> None:
        self.tracer.close()
        # the packet scene is released when the last tracing job lets go of it (a job still
        # running on another thread, e.g. after an interrupt, keeps it alive)
        self.packets = None
