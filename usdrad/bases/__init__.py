"""Bases: the spaces radiosity is projected onto, their projectors and fields.

A basis is a value, :class:`~usdrad.bases.basis.Basis`, parsed once from its name by
:func:`parse`; each kind is a subclass in its own module and listed in :data:`KINDS`:
``constant`` (:mod:`~usdrad.bases.constant`), ``bilinear`` and ``bilinear-nodal``
(:mod:`~usdrad.bases.bilinear`), ``legendre:K`` with K = 0..3 (:mod:`~usdrad.bases.legendre`)
and ``haar`` or ``haar:EPS`` (:mod:`~usdrad.bases.haar`; EPS drops details below that
fraction of the brightest leaf). A basis' projector (``basis.projector(scene, el, vt)``)
consumes samples chunk by chunk with ``add(rows, st, w, values)`` (or ``add_partial`` of
``basis.partial``'s reductions) and ``finish()`` returns a :class:`~usdrad.bases.field.Field`.
"""

from __future__ import annotations

import functools

from ..errors import UsdradError
from .basis import Basis
from .bilinear import BILINEAR, BilinearBasis, BilinearProjector, NodalBasis
from .constant import CONSTANT, ConstantBasis, ConstantProjector
from .field import ElementField, Field, VertexField, nodal_field
from .haar import HaarBasis, HaarField, HaarProjector
from .legendre import LegendreBasis, LegendreField, LegendreProjector

__all__ = ["BILINEAR", "CONSTANT", "HELP", "KINDS", "Basis", "BilinearBasis",
           "BilinearProjector", "ConstantBasis", "ConstantProjector", "ElementField", "Field",
           "HaarBasis", "HaarField", "HaarProjector", "LegendreBasis", "LegendreField",
           "LegendreProjector", "NodalBasis", "VertexField", "SYNTAX", "nodal_field", "parse"]

#: Every kind of basis, in the order ``--basis`` help lists them.
KINDS = {k.name: k for k in (ConstantBasis, BilinearBasis, NodalBasis, LegendreBasis,
                             HaarBasis)}
#: The names ``--basis`` takes, and what each makes.
SYNTAX = ", ".join(k.syntax for k in KINDS.values())
HELP = "; ".join(k.help for k in KINDS.values())


@functools.cache
def parse(text: str) -> Basis:
    """The basis a name stands for: ``"legendre:2"`` -> ``LegendreBasis("legendre:2", 2)``.
    Raises UsdradError for a name no kind reads."""
    text = str(text)
    name, colon, arg = text.partition(":")
    kind = KINDS.get(name)
    basis = kind.read(text, arg if colon else None) if kind is not None else None
    if basis is None:
        raise UsdradError(f"unknown basis {text!r} ({SYNTAX})")
    return basis
