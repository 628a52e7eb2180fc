"""Tracing: Embree behind one interface (:mod:`~usdrad.trace.tracer`), emitters
(:mod:`~usdrad.trace.lights`), the engine that holds both (:mod:`~usdrad.trace.engine`),
and radiosity at points by path tracing (:mod:`~usdrad.trace.paths`, compiled in
:mod:`~usdrad.trace.kernels`)."""

from . import kernels
from .engine import Engine, use_compiled
from .paths import element_streams, radiosity_at, sample_streams, trace_paths, vertex_streams
from .tracer import Tracer

__all__ = ["Engine", "Tracer", "kernels", "element_streams", "radiosity_at", "sample_streams",
           "trace_paths", "use_compiled", "vertex_streams"]
