"""Piecewise constant: element means ``c_e = (1/A_e) int_e B dA``; the standard error
comes from the samples."""

from __future__ import annotations

import numpy as np

from .. import mesh
from ..scene import Scene
from .basis import Basis
from .field import ElementField


class ConstantProjector:
    """Element means ``(1/A) int B dA`` from area-weighted samples.

    Elements with face clusters (``el.cluster``) pool their samples per cluster: each sample
    contributes ``B`` at a point uniform over its face, and the faces' sample counts are
    proportional to their areas in expectation (:func:`usdrad.mesh.clusters.allocate`), so
    the pooled mean estimates the cluster's mean; every face of a cluster gets its value and
    standard error."""

    def __init__(self, scene: Scene, el: mesh.Elements):
        # clustered faces: the areas that allocated their samples (a cluster's mean pools
        # them, so 6 x 6 Gauss points per face would buy nothing measurable)
        self.area = mesh.areas(scene, el) if el.cluster is None else \
            mesh.clusters.face_areas(scene, el)
        self.cluster = el.cluster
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
        s1, s2, count = self.s1, self.s2, self.count
        if self.cluster is not None:
            ids, inv = np.unique(self.cluster, return_inverse=True)
            inv = inv.reshape(-1)
            s1 = np.stack([np.bincount(inv, s1[:, c], ids.size) for c in range(3)], 1)
            s2 = np.stack([np.bincount(inv, s2[:, c], ids.size) for c in range(3)], 1)
            count = np.bincount(inv, count, ids.size)
        n = np.maximum(count, 1)[:, None]
        mean = s1 / n
        var = np.maximum(s2 / n - mean**2, 0.0) * n / np.maximum(n - 1, 1)
        err = np.where(n > 1, np.sqrt(var / n), np.inf)   # one sample gives no spread
        if self.cluster is not None:
            mean, err = mean[inv], err[inv]
        return ElementField(mean, err)


class ConstantBasis(Basis):
    """``constant``: one value per element, its mean (faces below the element size may
    pool theirs per face cluster)."""

    name = syntax = "constant"
    help = "constant: one value per element (uniform primvar)"
    elementwise = means = clusters = True
    balanced = False

    def projector(self, scene, el, vt):
        return ConstantProjector(scene, el)

    def partial(self, scene, sub, st, w, values):
        return ConstantProjector.partial(st, w, values)

    def element_field(self, scene, el, values, stderr):
        return ElementField(values, stderr)


CONSTANT = ConstantBasis("constant")
