"""The projected radiosity field: the contract every basis provides.

A :class:`Field` holds what the writer authors (``values`` and ``stderr`` laid out by its
``interpolation``), what a method reports about how it was computed (``info``, recorded in
the bake layer's provenance) and further primvars (``extra``); it evaluates itself and its
standard error anywhere on its mesh. Each basis has its own subclass:

* :class:`ElementField` (``uniform``): one value per element (constant, Haar leaves);
* :class:`VertexField` (``vertex``): one value per welded vertex, (bi)linear in between;
* ``LegendreField`` (``faceVarying``, :mod:`usdrad.bases.legendre`): corner values for
  viewers plus the per-element polynomial coefficients.
"""

from __future__ import annotations

import copy
from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np

from .. import mesh
from ..scene import QUAD, Scene
from . import shape_functions


@dataclass
class Field(ABC):
    """A projected radiosity field.

    Attributes
    ----------
    values : (M, 3) float64
        What the writer authors: per element, per vertex or per face corner
        (:attr:`interpolation`).
    stderr : (M, 3) float64
        Monte Carlo standard error of each value.
    info : dict
        What the method reports (solver iterations and residual, coarse pass, allocation).
    extra : dict
        Further primvars for the writer: ``name -> (array, interpolation)``.
    clamp : bool
        Evaluate as ``max(0, field)`` (the Gibbs remedy ``--clamp``).
    """

    values: np.ndarray
    stderr: np.ndarray
    info: dict = field(default_factory=dict)
    extra: dict = field(default_factory=dict)
    clamp: bool = False
    #: USD interpolation of :attr:`values`: ``uniform``, ``vertex`` or ``faceVarying``.
    interpolation: ClassVar[str] = ""

    @property
    def coefficients(self) -> np.ndarray:
        """The basis coefficients (for nodal bases, the values themselves)."""
        return self.values

    @abstractmethod
    def evaluate(self, scene: Scene, el: mesh.Elements, vt: mesh.VertexTable,
                 rows: np.ndarray, st: np.ndarray) -> np.ndarray:
        """Field at reference points ``st`` (n, 2) of elements ``rows`` (n,): (n, 3)."""

    @abstractmethod
    def evaluate_stderr(self, scene: Scene, el: mesh.Elements, vt: mesh.VertexTable,
                        rows: np.ndarray, st: np.ndarray) -> np.ndarray:
        """Standard error at reference points ``st`` (n, 2) of elements ``rows``: (n, 3).

        Coefficients are taken as independent (an approximation for projections, whose
        coefficients are correlated through the Gram inverse)."""

    @abstractmethod
    def value_rows(self, el: mesh.Elements, vt: mesh.VertexTable,
                   on: np.ndarray) -> np.ndarray:
        """Indices into :attr:`values` that belong to the elements where ``on`` (E,) holds."""

    @abstractmethod
    def with_element_variance(self, el: mesh.Elements, vt: mesh.VertexTable,
                              var: np.ndarray) -> Field:
        """A copy with per-element variance ``var`` (E, 3) added in quadrature."""

    def clamped(self) -> Field:
        """A copy that is non-negative wherever it is evaluated (``--clamp``): the values are
        clamped (a (bi)linear interpolant of non-negative vertex values is non-negative
        everywhere) and later evaluations are too."""
        out = copy.copy(self)
        out.values = np.maximum(self.values, 0.0)
        out.info = dict(self.info)
        out.clamp = True
        return out

    def _finish(self, v: np.ndarray) -> np.ndarray:
        return np.maximum(v, 0.0) if self.clamp else v


@dataclass
class ElementField(Field):
    """One value per element (``uniform``)."""

    interpolation: ClassVar[str] = "uniform"

    def evaluate(self, scene, el, vt, rows, st):
        return self._finish(self.values[rows])

    def evaluate_stderr(self, scene, el, vt, rows, st):
        return self.stderr[rows]

    def value_rows(self, el, vt, on):
        return np.flatnonzero(on)

    def with_element_variance(self, el, vt, var):
        out = copy.copy(self)
        out.stderr = np.sqrt(self.stderr**2 + var)
        return out


@dataclass
class VertexField(Field):
    """One value per welded vertex (``vertex``), bilinear on quad elements and linear on
    triangles in between."""

    interpolation: ClassVar[str] = "vertex"

    def _corners(self, scene, el, vt, rows, st, a):
        is_quad = scene.kind[el.patch[rows]] == QUAD
        n = shape_functions.shape(is_quad, st[:, None, :])[:, 0, :]
        ids = vt.corner_ids[rows]
        return n, a[np.maximum(ids, 0)] * (ids >= 0)[..., None]

    def evaluate(self, scene, el, vt, rows, st):
        n, vals = self._corners(scene, el, vt, rows, st, self.values)
        return self._finish(np.einsum("na,nac->nc", n, vals))

    def evaluate_stderr(self, scene, el, vt, rows, st):
        n, err = self._corners(scene, el, vt, rows, st, self.stderr)
        return np.sqrt(np.einsum("na,nac->nc", n**2, err**2))

    def value_rows(self, el, vt, on):
        ids = vt.corner_ids[on]
        return np.unique(ids[ids >= 0])

    def with_element_variance(self, el, vt, var):
        # a vertex takes the mean variance of the sampled elements around it
        ids = vt.corner_ids
        ok = ids >= 0
        has = np.any(var > 0, axis=1)
        w = (ok & has[:, None]).astype(float)
        num = np.zeros((vt.n, 3))
        den = np.zeros(vt.n)
        np.add.at(num, ids[ok], np.repeat(var[:, None, :], 4, 1)[ok] * w[ok][:, None])
        np.add.at(den, ids[ok], w[ok])
        out = copy.copy(self)
        out.stderr = np.sqrt(self.stderr**2 + num / np.maximum(den, 1.0)[:, None])
        return out


def nodal_field(values: np.ndarray, stderr: np.ndarray, interpolation: str) -> Field:
    """An :class:`ElementField` or :class:`VertexField` from arrays read back from a layer."""
    kinds = {f.interpolation: f for f in (ElementField, VertexField)}
    return kinds[interpolation](values, stderr)
