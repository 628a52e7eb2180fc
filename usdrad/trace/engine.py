"""A scene ready for queries: the BVH, the emitter distribution and the compiled kernels' tables."""

from __future__ import annotations

import os
from dataclasses import dataclass, field

import numpy as np

from ..sampling import max3
from ..scene import Scene
from . import packets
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
    #: the same triangles as an Embree scene the compiled loops query in packets (None:
    #: embreex only; :func:`usdrad.trace.packets.open_scene`)
    packets: packets.PacketScene | None = None

    @classmethod
    def build(cls, scene: Scene, threads: int = 1) -> Engine:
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
        compiled = use_compiled()
        return cls(scene, tracer, emitters, max(1, int(threads)), tables=tables,
                   compiled=compiled, packets=packets.open_scene(tracer) if compiled else None)

    def close(self) -> None:
        self.tracer.close()
        if self.packets is not None:
            self.packets.close()
            self.packets = None
