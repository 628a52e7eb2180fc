"""The bake's plan: per-patch settings (defaults overridden per prim), quadtree depths, and
the memory a mesh of that size needs, checked before anything is allocated."""

from __future__ import annotations

import os
import resource
from dataclasses import dataclass

import numpy as np

from . import bases, mesh
from .errors import UsdradError
from .methods.pathtrace import PATHS_PER_CHUNK
from .scene import Scene
from .settings import BakeSettings

#: Working memory a bake needs per element, all buffers together (measured, rounded up).
BYTES_PER_ELEMENT = 1400


def available_memory() -> int | None:
    """Bytes a bake may still allocate: the smaller of the memory the system has available
    and what the address-space limit (``ulimit -v``) leaves; None when neither is known."""
    have = []
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    have.append(int(line.split()[1]) * 1024)
    except OSError:
        try:
            have.append(os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE"))
        except (ValueError, OSError, AttributeError):
            pass
    soft, _ = resource.getrlimit(resource.RLIMIT_AS)
    if soft != resource.RLIM_INFINITY:
        try:
            with open("/proc/self/statm") as f:
                used = int(f.read().split()[0]) * os.sysconf("SC_PAGE_SIZE")
        except (OSError, ValueError):
            used = 0
        have.append(max(soft - used, 0))
    return min(have) if have else None


def check_memory(n_elements: int, stage_path: str) -> None:
    """Refuse, before allocating, a mesh whose buffers would not fit in memory."""
    need = n_elements * BYTES_PER_ELEMENT + PATHS_PER_CHUNK * 600
    have = available_memory()
    if have is not None and need > 0.8 * have:
        raise UsdradError(
            f"{n_elements:,} elements would need about {need / 2**30:.1f} GiB but only "
            f"{have / 2**30:.1f} GiB is available; lower --level", file=stage_path)


#: ``--level auto`` aims at elements this fraction of the scene diagonal across.
AUTO_ELEMENT_SIZE = 1.0 / 32.0


AUTO_MAX_LEVEL = 6

#: Gauss order of the patch areas that choose the auto levels.
AREA_ORDER = 2


def cluster_size(scene: Scene, settings: BakeSettings) -> float | None:
    """The face clusters' size for these settings, or None where clusters do not apply: they
    need ``--level auto`` (the element size), ``pathtrace`` (its samples pool per cluster),
    no noise target (its rounds resample per element), the ``element`` or ``neyman``
    allocation (multi-face clusters keep their own budgets), and
    ``clusters`` not ``off``, and no ``--per-light`` split (it projects per element on the
    reference tracer); ``--adaptive`` cuts clusters where the light asks. Other methods keep
    one element per face (their solvers and pilots are per element)."""
    if (settings.clusters == "off" or settings.level != "auto"
            or settings.method != "pathtrace" or settings.target_error is not None
            or settings.allocation not in ("element", "neyman") or settings.per_light):
        return None
    return AUTO_ELEMENT_SIZE * scene.diagonal


def auto_levels(scene: Scene, patches: np.ndarray | None = None) -> np.ndarray:
    """Per-patch depth giving elements about ``AUTO_ELEMENT_SIZE`` of the scene across: (P,)
    (computed for ``patches`` (k,) only when given, 0 elsewhere: occluders get no elements).

    Big walls get deep trees, small faces of dense meshes stay whole (level 0), so the
    default mesh follows the scene's scale instead of multiplying every face by 4^L.
    """
    # a 2 x 2 Gauss rule: a curved patch's area to far below what rounding a log2 notices
    # (the 6 x 6 default costs 9x on dense subdivision meshes)
    side = np.sqrt(mesh.areas(scene, mesh.roots(scene, patches), order=AREA_ORDER))
    target = AUTO_ELEMENT_SIZE * scene.diagonal
    with np.errstate(divide="ignore"):
        lv = np.round(np.log2(np.maximum(side, 1e-300) / target))
    lv = np.clip(lv, 0, AUTO_MAX_LEVEL).astype(np.int64)
    if patches is None:
        return lv
    out = np.zeros(scene.n_patches, np.int64)
    out[patches] = lv
    return out


def read_bases(scene: Scene, default: str) -> dict:
    """Every basis name the bake uses (``default`` and the prims' ``usdrad:basis``) -> its
    :class:`~usdrad.bases.Basis`; a prim's unknown name is refused naming the prim."""
    out = {str(default): bases.parse(default)}
    for p in scene.prims:
        text = p.settings.get("basis")
        if text is not None and text not in out:
            try:
                out[text] = bases.parse(text)
            except UsdradError as exc:
                raise UsdradError(f"usdrad:basis {exc.message}", file=scene.source,
                                  prim=p.path) from None
    return out


@dataclass
class BakePlan:
    """Per-patch settings: command-line defaults overridden per prim by RadiosityAPI.

    Attributes
    ----------
    patches : (k,) int64   patches that get elements (baked prims only)
    basis : (P,) str   basis name per patch
    samples, level, min_level, max_level : (P,) int64
    tolerance : (P,) float64
    cluster_size : float or None
        Face clusters of about this size (world units) for faces below it, on the
        patches whose basis pools per cluster (None: no clusters; :meth:`clustered`).
    kinds : dict
        Every basis name of :attr:`basis` -> its :class:`~usdrad.bases.Basis` (read once).
    """

    patches: np.ndarray
    basis: np.ndarray
    samples: np.ndarray
    level: np.ndarray
    min_level: np.ndarray
    max_level: np.ndarray
    tolerance: np.ndarray
    cluster_size: float | None = None
    kinds: dict | None = None

    @classmethod
    def build(cls, scene: Scene, settings: BakeSettings) -> BakePlan:
        """The settings per patch: each prim's RadiosityAPI overrides (already checked by the
        reader) over ``settings``."""
        def per_prim(key, default):
            return np.array([p.settings.get(key, default) for p in scene.prims], dtype=object)

        prim = scene.prim
        adaptive = settings.adaptive
        baked = np.array([p.bake for p in scene.prims], bool)[prim]
        smp = per_prim("samples", settings.samples).astype(np.int64)[prim]
        lo = per_prim("min_level", settings.min_level if adaptive else 0).astype(np.int64)[prim]
        hi = per_prim("max_level", settings.max_level if adaptive else mesh.MAX_LEVEL
                      ).astype(np.int64)[prim]
        tol = per_prim("tolerance", settings.tolerance).astype(np.float64)[prim]
        bas = per_prim("basis", settings.basis)[prim].astype(str)
        if np.any(lo > hi):   # a prim's minLevel over the command line's --max-level
            bad = scene.prims[int(prim[np.argmax(lo > hi)])].path
            raise UsdradError(f"usdrad:minLevel {int(lo[np.argmax(lo > hi)])} exceeds the "
                              f"finest level {int(hi[np.argmax(lo > hi)])}",
                              file=scene.source, prim=bad)
        depth = auto_levels(scene, np.flatnonzero(baked)) if settings.level == "auto" else \
            settings.level
        return cls(np.flatnonzero(baked), bas, smp, np.clip(depth, lo, hi), lo, hi, tol,
                   cluster_size(scene, settings), read_bases(scene, settings.basis))

    def pools(self, patch: np.ndarray) -> np.ndarray:
        """Whether each patch's basis pools samples per face cluster: (k,) bool."""
        return np.isin(self.basis[patch], [t for t, b in self.kinds.items() if b.clusters])

    def split_clustered(self, scene: Scene) -> tuple[np.ndarray, np.ndarray]:
        """``(trees, faces)``: the baked patches that get quadtrees and those that may join
        face clusters (whole constant-basis faces below the element size), (k,) each."""
        if self.cluster_size is None:
            return self.patches, self.patches[:0]
        ok = mesh.clusters.eligible(scene, mesh.roots(scene, self.patches), self.cluster_size)
        ok &= self.pools(self.patches)
        return self.patches[~ok], self.patches[ok]

    def clustered(self, scene: Scene, el: mesh.Elements, force: bool = False) -> mesh.Elements:
        """``el`` with face clusters (:mod:`usdrad.mesh.clusters`) where the plan has them:
        constant-basis faces below the element size grouped, every other element a cluster
        of its own; ``el`` unchanged without them (and, unless ``force``, where no two faces
        merged)."""
        if self.cluster_size is None or len(el) == 0:
            return el
        cl = mesh.clusters.build(scene, el, self.cluster_size)
        other = ~self.pools(el.patch)
        if np.any(other):   # other bases: elements of their own
            cl = np.where(other, cl.max(initial=-1) + 1 + np.arange(len(el)), cl)
            cl = mesh.clusters.compact(cl)
        if cl.max(initial=-1) + 1 == len(el) and not force:
            return el    # no two faces merged: the bake is exactly the per-face one
        return mesh.Elements(el.patch, el.level, el.code, el.uvi, cl)

    def bases(self) -> list[bases.Basis]:
        """The bases of the baked patches, by name."""
        return [self.kinds[t] for t in sorted(set(self.basis[self.patches].tolist()))]

    def element_bound(self, max_elements: int | None) -> int:
        n = int(np.sum(4 ** self.level[self.patches].astype(np.float64)))
        return min(n, max_elements) if max_elements else n

    def path_count(self) -> int:
        lv = self.level[self.patches].astype(np.float64)
        return int(np.sum(4**lv * self.samples[self.patches]))
