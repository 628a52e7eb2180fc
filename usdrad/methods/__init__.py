"""Estimation methods: each turns an engine and a mesh into a projected field.

A method is a module with ``estimate(engine, el, vt, *, basis, samples, seed, bar,
**options) -> Field`` (``basis`` a :class:`usdrad.bases.Basis`, ``samples`` (E,) int64
counts), ``OPTIONS`` (the :class:`usdrad.settings.Option` settings it takes, named as the
settings are) and ``READS`` (settings of every bake it takes too, by name). :data:`REGISTRY`
collects them under the names :data:`usdrad.settings.METHODS`; :func:`check` checks a
bake's method options against the declarations, :func:`keywords` turns them into the
method's keyword arguments, and the command line makes its flags from :data:`OPTIONS`.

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

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from .. import mesh
from ..bases import Basis, Field
from ..errors import UsdradError
from ..settings import METHODS, BakeSettings, Option
from ..trace import Engine
from . import allocation, auto, galerkin, gather, neyman, pathtrace, rounds, shoot


@dataclass(frozen=True)
class Method:
    """One registered method: its estimator and what it declares."""

    name: str
    estimate: Callable[..., Field]
    options: tuple[Option, ...]
    reads: tuple[str, ...]

    @classmethod
    def of(cls, name: str, module) -> Method:
        return cls(name, module.estimate, tuple(module.OPTIONS), tuple(module.READS))


REGISTRY = {name: Method.of(name, module) for name, module in (
    ("auto", auto), ("pathtrace", pathtrace), ("gather", gather), ("galerkin", galerkin),
    ("shoot", shoot))}
assert tuple(REGISTRY) == METHODS, "every method name has one estimator"

#: Every declared method option: setting name -> (method, option).
OPTIONS = {o.name: (m.name, o) for m in REGISTRY.values() for o in m.options}
assert len(OPTIONS) == sum(len(m.options) for m in REGISTRY.values()), "one owner per option"
assert not set(OPTIONS) & set(BakeSettings.general()), "options are not general settings"


def check(settings: BakeSettings) -> None:
    """Refuse, naming the flag (or the setting where it has none), a method option no method
    declares, a value its declaration does not take, and a non-default one given with
    another method."""
    given = dict(settings.options)
    unknown = sorted(set(given) - set(OPTIONS))
    if unknown:
        known = sorted([*BakeSettings.general(), *OPTIONS])
        raise UsdradError(f"unknown bake setting {unknown[0]!r} (known: {', '.join(known)})")
    for name, value in given.items():
        OPTIONS[name][1].check(value)
    for name, value in given.items():
        method, opt = OPTIONS[name]
        if value != opt.default and settings.method != method:
            raise UsdradError(f"{opt.label} is an option of --method {method}, "
                              f"not {settings.method}")


def keywords(settings: BakeSettings, method: str | None = None) -> dict:
    """The keyword arguments of ``method``'s estimator (default ``settings.method``): its
    options (given, else their defaults) and the settings it reads."""
    m = REGISTRY[method or settings.method]
    out = {o.target: settings.option(o.name, o.default) for o in m.options}
    out.update({name: getattr(settings, name) for name in m.reads})
    return out


def estimate(engine: Engine, el: mesh.Elements, vt: mesh.VertexTable, settings: BakeSettings,
             basis: Basis, samples: np.ndarray, bar=None, executor=None) -> Field:
    """Radiosity over ``el`` on ``basis`` by ``settings.method``.

    ``samples`` (E,) int64 are the counts per element (per-prim settings); the
    ``allocation`` setting then shares their sum out (:mod:`~usdrad.methods.allocation`).
    ``executor`` computes path-tracing chunks elsewhere (:mod:`usdrad.distributed`).
    """
    if executor is not None and settings.method not in ("pathtrace", "auto"):
        raise UsdradError(f"distributed bakes run --method pathtrace, not {settings.method!r}")
    method = "pathtrace" if executor is not None else settings.method
    alloc = allocation.effective(settings, basis)
    if alloc in allocation.BY_AREA:
        samples = allocation.sample_counts(engine.scene, el, samples, alloc)
    options = keywords(settings)
    if executor is not None:
        options = {"executor": executor}
    done = None
    if alloc == "neyman":
        def run(sub, counts, seed, chunk_paths=None, cluster_pilot_divisor=None):
            return pathtrace.sampled_field(engine, sub, None, basis, counts, seed, bar,
                                           executor=executor, chunk_paths=chunk_paths,
                                           cluster_pilot_divisor=cluster_pilot_divisor)
        done = neyman.estimate(run, engine, el, samples, settings.seed, bar, executor)
    if done is not None:
        fld, samples = done
    else:
        fld = REGISTRY[method].estimate(engine, el, vt, basis=basis, samples=samples,
                                        seed=settings.seed, bar=bar, **options)
    if executor is not None and settings.method == "auto":
        small = int(np.sum(samples)) < auto.MIN_AUTO_PATHS
        fld.info = dict(fld.info, autoChoice="pathtrace",
                        autoReason="small bake" if small else "distributed")
    if method == "pathtrace" and settings.target_error is not None:
        fld = rounds.pathtrace_to_target(engine, el, fld, samples, settings.seed, basis,
                                         rounds.Budget(settings.target_error, settings.time_limit,
                                                       settings.max_samples), bar)
    if alloc in allocation.BY_AREA:
        fld.info = dict(fld.info, allocation=alloc, samplesMin=int(np.min(samples)),
                        samplesMax=int(np.max(samples)))
    return fld.clamped() if settings.clamp else fld
