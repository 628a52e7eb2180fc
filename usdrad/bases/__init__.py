"""Bases: the spaces radiosity is projected onto, their projectors and fields.

Names (checked by :func:`usdrad.settings.parse_basis`): ``constant``
(:mod:`~usdrad.bases.constant`), ``bilinear`` and ``bilinear-nodal``
(:mod:`~usdrad.bases.bilinear`), ``legendre:K`` with K = 0..3 (:mod:`~usdrad.bases.legendre`)
and ``haar`` or ``haar:EPS`` (:mod:`~usdrad.bases.haar`; EPS drops details below that
fraction of the brightest leaf). A projector consumes samples chunk by chunk with
``add(rows, st, w, values)`` (or ``add_partial`` of :func:`chunk_partial`'s reductions) and
``finish()`` returns a :class:`~usdrad.bases.field.Field`.
"""

from __future__ import annotations

import numpy as np

from .. import mesh
from ..errors import UsdradError
from ..scene import Scene
from ..settings import parse_basis
from .bilinear import BilinearProjector
from .constant import ConstantProjector
from .field import ElementField, Field, VertexField, nodal_field
from .haar import HaarField, HaarProjector
from .legendre import LegendreField, LegendreProjector

__all__ = ["BilinearProjector", "ConstantProjector", "ElementField", "Field", "HaarField",
           "HaarProjector", "LegendreField", "LegendreProjector", "VertexField", "chunk_partial",
           "make_projector", "nodal_field", "parse_basis"]


def make_projector(scene: Scene, el: mesh.Elements, vt: mesh.VertexTable, basis: str):
    """The projector of a basis name (anything with ``add(rows, st, w, values)`` and
    ``finish() -> Field``); ``bilinear-nodal`` evaluates at vertices and has none."""
    name, arg = parse_basis(basis)
    if name == "constant":
        return ConstantProjector(scene, el)
    if name == "bilinear":
        return BilinearProjector(scene, el, vt)
    if name == "legendre":
        return LegendreProjector(scene, el, vt, int(arg))
    if name == "haar":
        return HaarProjector(scene, el, float(arg))
    raise UsdradError(f"basis {basis!r} is evaluated at the vertices, not projected")


def chunk_partial(basis: str, scene: Scene, sub: mesh.Elements, st: np.ndarray,
                  w: np.ndarray, values: np.ndarray):
    """A chunk's samples reduced to what the basis' projector adds up per element (far
    smaller than the samples: where chunks are computed, e.g. on a Dask worker, only this
    travels), or None where the projector needs the samples themselves."""
    if basis == "constant":
        return ConstantProjector.partial(st, w, values)
    if basis == "bilinear":
        return BilinearProjector.partial(scene, sub, st, w, values)
    return None
