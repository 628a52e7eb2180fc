"""How a bake's sample budget is shared between elements (``--allocation``).

The budget is ``sum(samples)`` over the elements (``samples`` per element by default).

* ``neyman`` (default of path-traced constant bakes): a pilot, then samples in proportion
  to each element's relative spread per sample (:mod:`~usdrad.methods.neyman`); elsewhere
  it is ``element``.
* ``element``: every element gets its own count. The standard error of an element
  does not depend on its size, but a 1 cm^2 patch meshed to the same depth as a 1 m^2 one
  costs as many rays.
* ``area``: counts proportional to element area, what a sampler uniform over the scene's
  surface (or light tracing, or area-to-area form factors) does. A tiny element gets a tiny
  share (two samples at least) and its variance grows like ``1 / (N A)``: the failure
  this option exists to show.
* ``area-aware``: proportional to area above a floor of ``mean / FLOOR_DIVISOR`` samples
  (at least 2) per element, the rest of the budget shared by area. Large surfaces get
  almost the whole budget, and a tiny surface's standard error stays within
  ``sqrt(FLOOR_DIVISOR)`` of what ``element`` gives it.
"""

from __future__ import annotations

import numpy as np

from .. import bases, mesh
from ..errors import UsdradError
from ..scene import Scene

ALLOCATIONS = ("neyman", "element", "area", "area-aware")
#: The allocations shared out here before the method runs (``neyman`` needs a pilot:
#: :mod:`~usdrad.methods.neyman`).
BY_AREA = ("area", "area-aware")


def effective(settings, basis: bases.Basis) -> str:
    """The allocation a bake of ``settings`` (:class:`usdrad.settings.BakeSettings`) on
    ``basis`` uses: ``neyman`` (the default) applies to ``--method pathtrace`` on the
    constant basis without a noise target (whose rounds allocate by the same errors) or
    ``--per-light``; elsewhere it is ``element``."""
    a = settings.allocation
    if a == "neyman" and not (settings.method == "pathtrace" and basis == bases.CONSTANT
                              and settings.target_error is None and not settings.per_light):
        return "element"
    return a


FLOOR_DIVISOR = 8


def sample_counts(scene: Scene, el: mesh.Elements, samples, allocation: str = "element"
                  ) -> np.ndarray:
    """Samples per element: (E,) int64 summing to about ``sum(samples)``."""
    if allocation not in ALLOCATIONS:
        raise UsdradError(f"unknown allocation {allocation!r} ({', '.join(ALLOCATIONS)})")
    base = np.broadcast_to(np.asarray(samples, dtype=np.int64), (len(el),)).copy()
    if allocation in ("element", "neyman") or len(el) == 0:
        return base
    budget = float(base.sum())
    area = mesh.areas(scene, el)
    share = area / max(float(area.sum()), 1e-300)
    if allocation == "area":   # two samples at least, or no standard error can be given
        return np.maximum(2, np.round(budget * share)).astype(np.int64)
    floor = max(2, int(round(budget / len(el) / FLOOR_DIVISOR)))
    rest = max(budget - floor * len(el), 0.0)
    return (floor + np.round(rest * share)).astype(np.int64)
