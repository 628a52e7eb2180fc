"""A scene ready for queries: the BVH, the emitter distribution and the compiled kernels' tables."""

from __future__ import annotations

import os
from dataclasses import dataclass, field

import numpy as np

from ..sampling import max3
from ..scene import Scene
from .frame import tracing_scene
from .lights import Emitters
from .tracer import Tracer


def use_compiled() -> bool:
    """Whether engines run the compiled kernels (the default) or the numpy reference
    (``USDRAD_NO_JIT=1``: the same random numbers and arithmetic, for checking the kernels)."""
    return os.environ.get("USDRAD_NO_JIT", "") in ("", "0")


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

    @classmethod
    def build(cls, scene: Scene, threads: int = 1) -> Engine:
        """The engine of ``scene`` in its tracing frame (:func:`usdrad.trace.frame.tracing_scene`:
        ``engine.scene`` is a moved and scaled copy for scenes float32 cannot trace as they are)."""
        scene = tracing_scene(scene)
        tracer = Tracer(scene, threads=1)
        emitters = Emitters(scene, tracer.triangles, tracer.patch, tracer.normal, tracer.area,
                            tracer.offset)
        tri_emission = np.ascontiguousarray(scene.emission[tracer.patch])
        tables = dict(
            emitters=emitters.tables(),
            tri=(np.ascontiguousarray(tracer.normal),
                 np.ascontiguousarray(scene.albedo[tracer.patch]), tri_emission,
                 np.ascontiguousarray(max3(tri_emission) > 0),
                 np.ascontiguousarray(emitters.sel_over_area)),
            env=np.ascontiguousarray(emitters.env, dtype=np.float64),
            patch=(np.ascontiguousarray(scene.albedo, dtype=np.float64),
                   np.ascontiguousarray(scene.emission, dtype=np.float64)))
        return cls(scene, tracer, emitters, max(1, int(threads)), tables=tables,
                   compiled=use_compiled())

    def close(self) -> None:
        self.tracer.close()
