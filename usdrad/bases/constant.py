"""Piecewise constant: element means ``c_e = (1/A_e) int_e B dA``; the standard error
comes from the samples."""

from __future__ import annotations

import numpy as np

from .. import mesh
from ..scene import Scene
from .field import ElementField


class ConstantProjector:
    """Element means ``(1/A) int B dA`` from area-weighted samples."""

    def __init__(self, scene: Scene, el: mesh.Elements):
        self.area = mesh.areas(scene, el)
        e = len(el)
        self.s1 = np.zeros((e, 3))
        self.s2 = np.zeros((e, 3))
        self.count = np.zeros(e)

    def add(self, rows: np.ndarray, st: np.ndarray, w: np.ndarray, values: np.ndarray) -> None:
        """Samples of elements ``rows`` (e,): ``st`` (e, n, 2), ``w`` (e, n) area weights
        (summing to about the element area), ``values`` (e, n, 3)."""
        self.add_partial(rows, self.partial(st, w, values))

    @staticmethod
    def partial(st: np.ndarray, w: np.ndarray, values: np.ndarray) -> tuple:
        """What :meth:`add_partial` needs of a chunk's samples, per element: sums of
        ``w n B`` and of its square, (e, 3) each, and the sample count ``n``."""
        n = w.shape[1]
        y = values * (w * n)[..., None]
        # einsum: 5x quicker than .sum(axis=1) over the short last axis of (e, n, 3)
        return np.einsum("enc->ec", y), np.einsum("enc,enc->ec", y, y), n

    def add_partial(self, rows: np.ndarray, part: tuple) -> None:
        s1, s2, n = part
        a = self.area[rows, None]
        self.s1[rows] += s1 / a
        self.s2[rows] += s2 / (a * a)
        self.count[rows] += n

    def finish(self) -> ElementField:
        n = np.maximum(self.count, 1)[:, None]
        mean = self.s1 / n
        var = np.maximum(self.s2 / n - mean**2, 0.0) * n / np.maximum(n - 1, 1)
        err = np.where(n > 1, np.sqrt(var / n), np.inf)   # one sample gives no spread
        return ElementField(mean, err)
