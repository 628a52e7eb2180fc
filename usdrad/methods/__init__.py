"""Estimation methods: each turns an engine and a mesh into a projected field.

A method is a function ``estimate(engine, el, vt, *, basis, samples, seed, bar, **options)
-> Field`` registered under its name in :data:`REGISTRY` (the names are
:data:`usdrad.settings.METHODS`); its options come from
:meth:`usdrad.settings.BakeSettings.method_options`.

* ``auto`` (:mod:`~usdrad.methods.auto`): shooting and path tracing picked or
  mixed per element by the efficiency two short pilots measure;
* ``pathtrace`` (:mod:`~usdrad.methods.pathtrace`, the default): path-traced B at stratified
  points;
* ``gather`` (:mod:`~usdrad.methods.gather`): one bounce over a coarse path-traced solution;
* ``galerkin`` (:mod:`~usdrad.methods.galerkin`): transport matrix by cosine rays, solved;
* ``shoot`` (:mod:`~usdrad.methods.shoot`): particles from the emitters, deposited where
  they land.
"""

from __future__ import annotations

import numpy as np

from .. import mesh
from ..bases import Field
from ..errors import UsdradError
from ..settings import METHODS, BakeSettings
from ..trace import Engine
from . import allocation, auto, galerkin, gather, neyman, pathtrace, rounds, shoot

REGISTRY = {"auto": auto.estimate, "pathtrace": pathtrace.estimate, "gather": gather.estimate,
            "galerkin": galerkin.estimate, "shoot": shoot.estimate}
assert tuple(REGISTRY) == METHODS, "every method name has one estimator"


def estimate(engine: Engine, el: mesh.Elements, vt: mesh.VertexTable, settings: BakeSettings,
             samples, bar=None, executor=None) -> Field:
    """Radiosity over ``el`` on ``settings.basis`` by ``settings.method``.

    ``samples`` is one count for every element or (E,) counts (per-prim settings); the
    ``allocation`` setting then shares their sum out (:mod:`~usdrad.methods.allocation`).
    ``executor`` computes path-tracing chunks elsewhere (:mod:`usdrad.distributed`).
    """
    if executor is not None and settings.method not in ("pathtrace", "auto"):
        raise UsdradError(f"distributed bakes run --method pathtrace, not {settings.method!r}")
    method = "pathtrace" if executor is not None else settings.method
    alloc = allocation.effective(settings)
    if alloc in allocation.BY_AREA:
        samples = allocation.sample_counts(engine.scene, el, samples, alloc)
    options = settings.method_options()
    if executor is not None:
        options = {"executor": executor}
    done = None
    if alloc == "neyman":
        def run(sub, counts, seed, chunk_paths=None, cluster_pilot_divisor=None):
            return pathtrace.sampled_field(engine, sub, None, "constant", counts, seed, bar,
                                           executor=executor, chunk_paths=chunk_paths,
                                           cluster_pilot_divisor=cluster_pilot_divisor)
        done = neyman.estimate(run, engine, el, samples, settings.seed, bar, executor)
    if done is not None:
        fld, samples = done
    else:
        fld = REGISTRY[method](engine, el, vt, basis=settings.basis, samples=samples,
                               seed=settings.seed, bar=bar, **options)
    if executor is not None and settings.method == "auto":
        small = int(np.sum(np.broadcast_to(samples, (len(el),)))) < auto.MIN_AUTO_PATHS
        fld.info = dict(fld.info, autoChoice="pathtrace",
                        autoReason="small bake" if small else "distributed")
    if method == "pathtrace" and settings.target_error is not None:
        fld = rounds.pathtrace_to_target(engine, el, fld, samples, settings.seed, settings.basis,
                                         rounds.Budget(settings.target_error, settings.time_limit,
                                                       settings.max_samples), bar)
    if alloc in allocation.BY_AREA:
        fld.info = dict(fld.info, allocation=alloc, samplesMin=int(np.min(samples)),
                        samplesMax=int(np.max(samples)))
    return fld.clamped() if settings.clamp else fld
