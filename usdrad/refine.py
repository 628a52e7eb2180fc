"""Adaptive quadtree refinement: split where the radiosity asks for it, never for noise.

Every leaf is *probed* through its four children: each child gets its own stratified
samples, the leaf's value is their area-weighted mean (so the parent's samples are the
children's, reused), and the children say how far the leaf's constant is from the finer
one. With child means ``c_k``, areas ``w_k`` (fractions of the leaf), leaf mean
``p = sum w_k c_k`` and ``d_k = c_k - p``:

* projection error ``e^2 = sum w_k d_k^2`` minus its noise expectation
  ``sum w_k Var(d_k)``, so that the oracle estimates the *signal* only;
* significance ``chi^2 = sum d_k^2 / Var(d_k)``: a leaf is split only when the children
  differ beyond chance (chi^2, 3 degrees of freedom, p = 0.001), whatever the sample count.

A leaf splits when significant and ``sqrt(e^2) > tolerance * norm``. The norm is the leaf's
own radiosity (``local``; floored at 5 % of the scene mean so black regions do not refine on
crumbs) or the scene's mean radiosity (``mean``). After refinement, parents whose children
no longer pass the test with their better estimates are merged back. All quantities are
luminance (Rec. 709 weights) of RGB radiosity.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from . import bases, mesh
from .bases import ElementField
from .color import LUMA
from .methods.pathtrace import sampled_field

CHI2_3DOF_P001 = 16.27
LOCAL_FLOOR = 0.05


@dataclass
class Probe:
    """Estimates of each leaf from its four children.

    Attributes
    ----------
    child_value, child_var : (E, 4, 3)
    child_area : (E, 4)
    """

    child_value: np.ndarray
    child_var: np.ndarray
    child_area: np.ndarray

    @property
    def weights(self) -> np.ndarray:
        return self.child_area / self.child_area.sum(1, keepdims=True)

    @property
    def value(self) -> np.ndarray:
        """Leaf mean (E, 3)."""
        return np.einsum("ek,ekc->ec", self.weights, self.child_value)

    @property
    def var(self) -> np.ndarray:
        """Variance of the leaf mean (E, 3)."""
        return np.einsum("ek,ekc->ec", self.weights**2, self.child_var)

    def take(self, idx) -> Probe:
        return Probe(self.child_value[idx], self.child_var[idx], self.child_area[idx])

    @staticmethod
    def concat(parts: list[Probe]) -> Probe:
        return Probe(*(np.concatenate([getattr(p, f) for p in parts])
                       for f in ("child_value", "child_var", "child_area")))


@dataclass
class AdaptiveReport:
    """What adaptive refinement did."""

    rounds: int = 0
    splits: int = 0
    resampled: int = 0
    merges: int = 0
    levels: dict = field(default_factory=dict)
    stopped_by: str = "converged"
    #: face clusters cut in two where the light asks (:mod:`usdrad.mesh.clusters`)
    cluster_cuts: int = 0

    def line(self) -> str:
        lv = ", ".join(f"L{k}: {v}" for k, v in sorted(self.levels.items()))
        return (f"adaptive: {self.rounds} rounds, {self.splits} splits, {self.merges} merges, "
                f"{self.resampled} re-probes, "
                f"stopped: {self.stopped_by}; elements per level {lv}"
                + (f"; {self.cluster_cuts} face-cluster cuts" if self.cluster_cuts else ""))


def indicator(p: Probe, norm_value: np.ndarray, with_bound: bool = False):
    """Relative signal error (E,) and significance (E,) bool of each probed leaf.

    ``norm_value`` (E,) is the luminance the error is measured against. With
    ``with_bound`` also returns an upper bound (E,) on the relative error, signal plus two
    noise standard deviations: what the error could still be given the samples so far.
    """
    w = p.weights
    cl = p.child_value @ LUMA
    # channels come from the same paths: bound the luminance variance as if fully correlated
    cv = (np.sqrt(p.child_var) @ LUMA) ** 2
    pl = np.einsum("ek,ek->e", w, cl)
    d = cl - pl[:, None]
    var_d = (1 - 2 * w) * cv + np.einsum("ek,ek->e", w**2, cv)[:, None]
    e2 = np.einsum("ek,ek->e", w, d * d)
    noise = np.einsum("ek,ek->e", w, var_d)
    signal = np.sqrt(np.maximum(e2 - noise, 0.0))
    chi2 = np.sum(d * d / np.maximum(var_d, 1e-300), axis=1)
    significant = (chi2 > CHI2_3DOF_P001) & (e2 > 0)
    norm_value = np.maximum(norm_value, 1e-300)
    if with_bound:
        return signal / norm_value, significant, (signal + 2 * np.sqrt(noise)) / norm_value
    return signal / norm_value, significant


def probe(engine, el: mesh.Elements, samples: np.ndarray, seed: int, bar=None,
          executor=None) -> Probe:
    """Sample the four children of every element (``samples`` (E,) per child)."""
    scene = engine.scene
    kids = mesh.children(scene, el)
    f = sampled_field(engine, kids, None, bases.CONSTANT, np.repeat(samples, 4), seed, bar,
                      executor=executor)
    area = mesh.areas(scene, kids).reshape(-1, 4)
    return Probe(f.values.reshape(-1, 4, 3), (f.stderr**2).reshape(-1, 4, 3), area)


def _norms(p: Probe, area: np.ndarray, norm: str) -> np.ndarray:
    lum = p.value @ LUMA
    mean = float(np.sum(lum * area) / max(np.sum(area), 1e-300))
    if norm == "mean":
        return np.full(lum.shape, max(mean, 1e-300))
    return np.maximum(lum, LOCAL_FLOOR * mean)


def adaptive(engine, patches: np.ndarray, *, samples: np.ndarray, tolerance: np.ndarray,
             min_level: np.ndarray, max_level: np.ndarray, max_elements: int | None,
             seed: int, norm: str = "local", max_samples: np.ndarray | None = None,
             bar=None, executor=None):
    """Refine the quadtrees of ``patches`` until the oracle is satisfied or a budget is hit.

    Parameters
    ----------
    patches : (k,) int
        Patches to mesh.
    samples, tolerance, min_level, max_level : (P,) per patch
        Samples per probed child, relative tolerance, level bounds.
    max_samples : (P,) per patch, optional
        A leaf whose children neither differ significantly nor are known to agree within
        the tolerance (the error bound still exceeds it) is re-probed with twice the
        samples, up to this many per child (default: ``samples``, no re-probing).
    max_elements : int or None
        Budget on leaves.

    Returns
    -------
    el : mesh.Elements
        Final leaves, canonical order.
    field : ElementField
        Constant-basis estimate of every leaf (from its children's samples).
    report : AdaptiveReport
    """
    scene = engine.scene
    rep = AdaptiveReport()
    el = mesh.uniform(scene, min_level, patches)
    cap = samples if max_samples is None else np.maximum(max_samples, samples)
    ns = samples[el.patch].copy()
    pr = probe(engine, el, ns, seed, bar, executor)
    budget = max_elements or np.iinfo(np.int64).max
    for _ in range(4 * mesh.MAX_LEVEL):
        area = pr.child_area.sum(1)
        rel, sig, bound = indicator(pr, _norms(pr, area, norm), with_bound=True)
        tol = tolerance[el.patch]
        deeper = el.level < max_level[el.patch]
        want = sig & (rel > tol) & deeper
        more = ~want & ~sig & (bound > tol) & deeper & (2 * ns <= cap[el.patch])
        if np.any(more):  # undecided: look closer before deciding
            rep.resampled += int(more.sum())
            ns[more] *= 2
            sub = probe(engine, el.take(more), ns[more], seed, bar, executor)
            pr.child_value[more], pr.child_var[more] = sub.child_value, sub.child_var
        if not np.any(want):
            if np.any(more):
                continue
            break
        room = (budget - len(el)) // 3
        if room <= 0:
            rep.stopped_by = "max-elements"
            break
        if want.sum() > room:
            order = np.argsort(-np.where(want, rel, -np.inf), kind="stable")[:room]
            want = np.zeros(len(el), bool)
            want[order] = True
            rep.stopped_by = "max-elements"
        rep.rounds += 1
        rep.splits += int(want.sum())
        kids = mesh.children(scene, el.take(want))
        kid_ns = samples[kids.patch].copy()
        kid_probe = probe(engine, kids, kid_ns, seed, bar, executor)
        el = mesh.Elements.concat([el.take(~want), kids])
        pr = Probe.concat([pr.take(~want), kid_probe])
        ns = np.concatenate([ns[~want], kid_ns])
        if rep.stopped_by == "max-elements":
            break
    el, pr, rep.merges = coarsen(scene, el, pr, tolerance, min_level, norm)
    order = np.lexsort((el.code, el.patch))
    el, pr = el.take(order), pr.take(order)
    levels, counts = np.unique(el.level, return_counts=True)
    rep.levels = {int(a): int(b) for a, b in zip(levels, counts)}
    return el, ElementField(pr.value, np.sqrt(pr.var)), rep


def coarsen(scene, el: mesh.Elements, pr: Probe, tolerance, min_level, norm: str):
    """Merge sibling leaves whose parent no longer needs splitting; repeat bottom-up."""
    merges = 0
    for _ in range(mesh.MAX_LEVEL):
        parent = el.code // 4
        key = np.stack([el.patch, parent], 1)
        order = np.lexsort((el.code, parent, el.patch))
        k = key[order]
        # a complete family: four consecutive leaves with the same parent, above min level
        same = np.all(k[:-3] == k[3:], axis=1) if len(el) >= 4 else np.zeros(0, bool)
        start = np.flatnonzero(same)
        start = start[(el.code[order[start]] % 4 == 0)]
        start = start[el.level[order[start]] > min_level[el.patch[order[start]]]]
        if start.size == 0:
            break
        fam = order[start[:, None] + np.arange(4)[None]]  # (F, 4) leaf indices, child order
        fp = Probe(pr.value[fam], pr.var[fam], pr.child_area[fam].sum(2))
        area_all = pr.child_area.sum(1)
        lum = pr.value @ LUMA
        mean = float(np.sum(lum * area_all) / max(np.sum(area_all), 1e-300))
        fl = fp.value @ LUMA
        nv = np.full(fl.shape, max(mean, 1e-300)) if norm == "mean" else \
            np.maximum(fl, LOCAL_FLOOR * mean)
        rel, sig = indicator(fp, nv)
        first = fam[:, 0]
        merge = ~(sig & (rel > tolerance[el.patch[first]]))
        if not np.any(merge):
            break
        fam = fam[merge]
        merges += int(merge.sum())
        parents = mesh.Elements(el.patch[fam[:, 0]], el.level[fam[:, 0]] - 1,
                                el.code[fam[:, 0]] // 4, _parent_uvi(scene, el, fam))
        keep = np.ones(len(el), bool)
        keep[fam.ravel()] = False
        el = mesh.Elements.concat([el.take(keep), parents])
        pr = Probe.concat([pr.take(keep), Probe(pr.value[fam], pr.var[fam],
                                                pr.child_area[fam].sum(2))])
    return el, pr, merges


def _parent_uvi(scene, el: mesh.Elements, fam: np.ndarray) -> np.ndarray:
    """Corners of the parent of each family (F, 4) of children in child order."""
    u = el.uvi
    quad = scene.kind[el.patch[fam[:, 0]]] == 4
    # quads: child k keeps parent corner k; triangles: children 0, 1, 2 keep corners 0, 1, 2
    qc = np.stack([u[fam[:, 0], 0], u[fam[:, 1], 1], u[fam[:, 2], 2], u[fam[:, 3], 3]], 1)
    tc = np.stack([u[fam[:, 0], 0], u[fam[:, 1], 1], u[fam[:, 2], 2], u[fam[:, 2], 2]], 1)
    return np.where(quad[:, None, None], qc, tc)
