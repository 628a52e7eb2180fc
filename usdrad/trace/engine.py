"""A scene ready for queries: the BVH, the emitter distribution and the compiled kernels' tables."""

from __future__ import annotations

import os
from dataclasses import dataclass, field, replace

import numpy as np

from ..sampling import max3
from ..scene import Scene
from .lights import Emitters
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
                 np.ascontiguousarray(emitters.sel_over_area),
                 np.ascontiguousarray(two_sided_triangles(scene, tracer.patch))),
            env=np.ascontiguousarray(emitters.env, dtype=np.float64),
            patch=(np.ascontiguousarray(scene.albedo, dtype=np.float64),
                   np.ascontiguousarray(scene.emission, dtype=np.float64)))
        return cls(scene, tracer, emitters, max(1, int(threads)), tables=tables,
                   compiled=use_compiled())

    def back_sides(self) -> Engine:
        """The same BVH and emitters seen from the back of every double-sided patch: their
        normals flipped and their emission zero (double-sided surfaces emit from the front
        only), for estimating the back sides' radiosity."""
        scene = self.scene
        ds = two_sided_triangles(scene, np.arange(scene.n_patches))
        back = replace(scene, sign=np.where(ds, -scene.sign, scene.sign),
                       emission=np.where(ds[:, None], 0.0, scene.emission))
        tables = dict(self.tables, patch=(self.tables["patch"][0],
                                          np.ascontiguousarray(back.emission, np.float64)))
        return Engine(back, self.tracer, self.emitters, self.threads, self.chunk, tables,
                      self.compiled)

    def close(self) -> None:
        self.tracer.close()
