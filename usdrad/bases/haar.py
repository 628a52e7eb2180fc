"""Haar hierarchy over the quadtree (``--basis haar``, ``--basis haar:EPS``).

The leaves are estimated as element means (the piecewise-constant projection); *pull*
computes the area-weighted average of every internal node from its leaves, so every level
of the tree is available from one fine bake; a node's *details* are its children's averages
minus its own. *Push* rebuilds leaf values from the root averages plus the details along the
path. Dropping all the details of a node whose children differ from it by less than a
threshold is Haar compression: it keeps every node average (so energy) unchanged, and
reading the tree at a coarser level is dropping every detail below that level.

Triangle patches work the same way: their quadtree splits at edge midpoints into four
children of equal area.

Written as ``primvars:radiosity`` (uniform, the pushed leaf values) and
``primvars:radiosity:coeffs`` (uniform, ``3 (D + 1)`` floats per face: the RGB average of
the face's ancestor at depth 0, 1, ..., D, where D is the deepest leaf; a leaf shallower than
D repeats its own value).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .. import mesh
from ..color import LUMA
from ..errors import UsdradError
from ..scene import Scene
from .basis import Basis
from .constant import CONSTANT, ConstantProjector
from .field import ElementField


@dataclass
class HaarTree:
    """Every node of the leaves' quadtrees with its average.

    Attributes
    ----------
    patch, code, level : (N,) int64
        Node identity (root code 1, child ``4 * parent + k``).
    area : (N,) float64
    average : (N, 3) float64
    stderr : (N, 3) float64
        Of the average, leaf estimates taken as independent.
    parent : (N,) int64
        Index of the parent node, -1 at roots.
    leaf_node : (E,) int64
        Node of each leaf, in element order.
    ancestors : (E, D + 1) int64
        Node of each leaf's ancestor at every depth (the leaf itself below its own depth).
    """

    patch: np.ndarray
    code: np.ndarray
    level: np.ndarray
    area: np.ndarray
    average: np.ndarray
    stderr: np.ndarray
    parent: np.ndarray
    leaf_node: np.ndarray
    ancestors: np.ndarray

    @classmethod
    def pull(cls, el: mesh.Elements, area: np.ndarray, values: np.ndarray,
             stderr: np.ndarray) -> HaarTree:
        """Build the tree from leaf means ``values`` (E, 3) over leaves of ``area`` (E,)."""
        depth = int(el.level.max(initial=0))
        e = len(el)
        lev = np.arange(depth + 1)
        # ancestor code at depth d of a leaf at level l: code >> 2 (l - d), the leaf itself if d > l
        up = np.maximum(el.level[:, None] - lev[None], 0)
        codes = el.code[:, None] >> (2 * up)
        shift = 2 * (depth + 1)
        keys = (el.patch[:, None].astype(np.int64) << shift) | codes
        uniq, inv = np.unique(keys, return_inverse=True)
        inv = inv.reshape(e, depth + 1)
        n = uniq.size
        patch = uniq >> shift
        code = uniq & ((1 << shift) - 1)
        level = (np.floor(np.log2(code)) // 2).astype(np.int64)
        # each leaf contributes once to each distinct ancestor (not to repeated self entries)
        own = lev[None] <= el.level[:, None]
        node = inv[own]
        leaf = np.broadcast_to(np.arange(e)[:, None], inv.shape)[own]
        a = np.bincount(node, weights=area[leaf], minlength=n)
        avg = np.stack([np.bincount(node, weights=area[leaf] * values[leaf, c], minlength=n)
                        for c in range(3)], 1) / a[:, None]
        var = np.stack([np.bincount(node, weights=(area[leaf] * stderr[leaf, c]) ** 2,
                                    minlength=n) for c in range(3)], 1) / (a**2)[:, None]
        parent_key = (patch << shift) | (code >> 2)
        pi = np.searchsorted(uniq, parent_key)
        pi = np.minimum(pi, n - 1)
        parent = np.where((code > 1) & (uniq[pi] == parent_key), pi, -1)
        leaf_node = inv[np.arange(e), el.level]
        return cls(patch, code, level, a, avg, np.sqrt(var), parent, leaf_node, inv)

    @property
    def details(self) -> np.ndarray:
        """Average minus the parent's average, zero at roots: (N, 3)."""
        d = np.zeros_like(self.average)
        ok = self.parent >= 0
        d[ok] = self.average[ok] - self.average[self.parent[ok]]
        return d

    def push(self, keep: np.ndarray | None = None) -> np.ndarray:
        """Leaf values from root averages plus kept details: (E, 3).

        ``keep`` (N,) bool says which nodes keep their detail (default all: exact leaves).
        """
        d = self.details
        if keep is not None:
            d = d * keep[:, None]
        anc = self.ancestors
        # count each ancestor once (the padding repeats the leaf itself)
        first = np.ones(anc.shape, bool)
        first[:, 1:] = anc[:, 1:] != anc[:, :-1]
        roots = self.average[anc[:, 0]]
        return roots + np.einsum("ed,edc->ec", first.astype(float), d[anc])

    def at_level(self, level: int) -> np.ndarray:
        """Leaf values read at depth ``level`` (a coarser bake from a finer one): (E, 3)."""
        col = min(max(int(level), 0), self.ancestors.shape[1] - 1)
        return self.average[self.ancestors[:, col]]

    def stderr_at_level(self, level: int) -> np.ndarray:
        col = min(max(int(level), 0), self.ancestors.shape[1] - 1)
        return self.stderr[self.ancestors[:, col]]

    def compress(self, threshold: float) -> np.ndarray:
        """Which nodes keep their detail when a node's detail set is dropped because every
        child differs from the node by less than ``threshold`` in luminance: (N,) bool."""
        mag = np.abs(self.details @ LUMA)
        ok = self.parent >= 0
        worst = np.zeros(self.area.shape[0])
        np.maximum.at(worst, self.parent[ok], mag[ok])
        keep = np.zeros(self.area.shape[0], bool)
        keep[ok] = worst[self.parent[ok]] >= threshold
        return keep

    def coefficient_count(self, keep: np.ndarray | None = None) -> int:
        """Stored numbers per channel: one average per root, three details per kept node set."""
        ok = self.parent >= 0
        kept = ok if keep is None else ok & keep
        return int(np.sum(self.parent < 0) + 3 * np.unique(self.parent[kept]).size)


@dataclass
class HaarField(ElementField):
    """A Haar field: uniform leaf values plus the whole tree.

    Attributes
    ----------
    tree : HaarTree
    keep : (N,) bool
        Details kept after thresholding.
    threshold : float
        Absolute luminance threshold used (0: lossless).
    relative_threshold : float
        The same as a fraction of the brightest leaf.
    extra : dict
        ``radiosity:coeffs`` for the writer.
    """

    tree: HaarTree = None
    keep: np.ndarray = None
    threshold: float = 0.0
    relative_threshold: float = 0.0

    @property
    def coefficients(self) -> np.ndarray:
        """Node averages of the whole tree: (N, 3)."""
        return self.tree.average

    @property
    def kept_coefficients(self) -> int:
        return self.tree.coefficient_count(self.keep)

    def with_element_variance(self, el: mesh.Elements, vt: mesh.VertexTable,
                              var: np.ndarray) -> HaarField:
        """The leaves' standard errors grown, and the tree rebuilt from them."""
        tr = self.tree
        out = haar_field(el, tr.area[tr.leaf_node], tr.average[tr.leaf_node],
                         np.sqrt(self.stderr**2 + var), self.relative_threshold)
        out.info = dict(self.info)
        return out


class HaarProjector:
    """Leaf means by :class:`bases.ConstantProjector`, then pull (and optional compression).

    Parameters
    ----------
    relative_threshold : float
        Drop a node's details when all are below this fraction of the brightest leaf's
        luminance (0 keeps everything).
    """

    def __init__(self, scene: Scene, el: mesh.Elements, relative_threshold: float = 0.0):
        self.el = el
        self.leaves = ConstantProjector(scene, el)
        self.relative_threshold = float(relative_threshold)

    def add(self, rows, st, w, values) -> None:
        self.leaves.add(rows, st, w, values)

    def finish(self) -> HaarField:
        f = self.leaves.finish()
        return haar_field(self.el, self.leaves.area, f.values, f.stderr, self.relative_threshold)


def haar_field(el: mesh.Elements, area: np.ndarray, values: np.ndarray, stderr: np.ndarray,
               relative_threshold: float = 0.0) -> HaarField:
    """A :class:`HaarField` from leaf means (E, 3) and their standard errors (E, 3)."""
    tree = HaarTree.pull(el, area, values, stderr)
    thr = relative_threshold * float(np.max(values @ LUMA, initial=0.0))
    keep = tree.compress(thr) if thr > 0 else np.ones(tree.area.shape[0], bool)
    leaf = tree.push(keep)
    coeffs = tree.average[tree.ancestors].reshape(len(el), -1)
    return HaarField(leaf, stderr.copy(), extra={"radiosity:coeffs": (coeffs, "uniform")},
                     tree=tree, keep=keep, threshold=thr,
                     relative_threshold=float(relative_threshold))


@dataclass(frozen=True)
class HaarBasis(Basis):
    """``haar`` / ``haar:EPS``: leaf means and the averages of every quadtree node, details
    below ``threshold`` times the brightest leaf dropped."""

    threshold: float = 0.0
    name = "haar"
    syntax = "haar, haar:EPS (drop Haar details below EPS times the brightest value)"
    help = ("haar or haar:EPS: quadtree averages, details below EPS times the brightest value "
            "dropped (uniform primvar plus every level in primvars:radiosity:coeffs)")
    elementwise = True

    @classmethod
    def read(cls, text: str, arg: str | None) -> HaarBasis:
        if not arg:
            return cls(text, 0.0)
        try:
            eps = float(arg)
        except ValueError:
            eps = -1.0
        if not 0.0 <= eps < 1.0:
            raise UsdradError(f"unknown basis {text!r}: haar:EPS needs 0 <= EPS < 1")
        return cls(text, eps)

    @property
    def coarse(self) -> Basis:
        return CONSTANT

    def projector(self, scene, el, vt):
        return HaarProjector(scene, el, self.threshold)

    def element_field(self, scene, el, values, stderr):
        return haar_field(el, mesh.areas(scene, el), values, stderr, self.threshold)
