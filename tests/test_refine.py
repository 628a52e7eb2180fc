"""Adaptive refinement: splits for signal, never for noise; deterministic; balanced."""

from __future__ import annotations

import numpy as np
import pytest
from support.stages import STAGES

import usdrad
from usdrad import mesh, refine


def probe_of(values, var, area=None):
    v = np.repeat(np.asarray(values, float)[:, :, None], 3, 2)
    s = np.repeat(np.asarray(var, float)[:, :, None], 3, 2)
    a = np.ones(v.shape[:2]) if area is None else np.asarray(area, float)
    return refine.Probe(v, s, a)


def test_indicator_ignores_noise_and_sees_steps():
    rng = np.random.default_rng(0)
    sigma = 0.05
    noisy = 1.0 + sigma * rng.standard_normal((2000, 4))
    rel, sig = refine.indicator(probe_of(noisy, np.full((2000, 4), sigma**2)), np.ones(2000))
    assert sig.mean() < 0.005  # chi-square test at p = 0.001, with some slack
    assert np.median(rel) < 0.5 * sigma  # the noise is subtracted from the error
    step = probe_of([[1.0, 1.0, 0.2, 0.2]], [[sigma**2] * 4])
    rel, sig = refine.indicator(step, np.array([0.6]))
    assert sig[0] and rel[0] == pytest.approx(0.4 / 0.6, rel=0.1)


def test_flat_radiosity_stays_coarse_at_any_sample_count():
    r = usdrad.bake(f"{STAGES}/furnace.usda", write=False, adaptive=True, min_level=1,
                    max_level=5, samples=256, max_samples_factor=4, tolerance=0.01,
                    progress=False)
    assert set(r.elements.level.tolist()) == {1}
    # the oracle looked closer (more samples) where it could not yet tell, and still kept
    # the mesh coarse: any chance split was merged back
    assert r.refinement.resampled > 0
    assert r.refinement.splits == r.refinement.merges
    assert abs(r.field.values[:, 0].mean() / 4.0 - 1) < 0.005


@pytest.fixture(scope="module")
def shadow():
    return usdrad.bake(f"{STAGES}/shadow_edge.usda", write=False, adaptive=True, samples=64,
                       tolerance=0.05, max_level=7, progress=False, seed=3)


def test_refined_elements_sit_at_the_shadow_edge(shadow):
    s, el = shadow.scene, shadow.elements
    floor = np.flatnonzero(s.prim[el.patch] == 0)
    c = mesh.centroids(s, el.take(floor)).x[:, 0]
    lv = el.level[floor]
    # the occluder's shadow is the square |x|, |z| <= 0.4 (light 2 m up, occluder 0.5 m)
    dist = np.abs(np.maximum(np.abs(c[:, 0]), np.abs(c[:, 2])) - 0.4)
    finest = lv == lv.max()
    assert lv.max() >= 6
    assert np.all(dist[finest] < 0.06)
    assert np.median(lv[dist > 0.3]) <= 4
    assert len(el) < 0.1 * 4**7  # far fewer than a uniform mesh at the finest level


def test_adaptive_is_deterministic_whatever_the_threads():
    kw = dict(write=False, adaptive=True, samples=16, tolerance=0.1, max_level=5,
              progress=False, seed=9)
    a = usdrad.bake(f"{STAGES}/shadow_edge.usda", threads=1, **kw)
    b = usdrad.bake(f"{STAGES}/shadow_edge.usda", threads=2, **kw)
    np.testing.assert_array_equal(a.elements.code, b.elements.code)
    np.testing.assert_array_equal(a.field.values, b.field.values)


def test_budget_caps_elements():
    r = usdrad.bake(f"{STAGES}/shadow_edge.usda", write=False, adaptive=True, samples=16,
                    tolerance=0.01, max_level=8, max_elements=300, progress=False)
    assert len(r.elements) <= 300
    assert r.refinement.stopped_by == "max-elements"


def test_coarsen_merges_families_that_agree():
    from support.scenes import UNIT, one_patch_scene

    s = one_patch_scene(UNIT)
    el = mesh.uniform(s, 2)  # 16 leaves = 4 complete families
    flat = probe_of(np.ones((16, 4)), np.full((16, 4), 1e-4))
    out, pr, merges = refine.coarsen(s, el, flat, np.full(1, 0.05), np.zeros(1, np.int64), "local")
    assert merges == 5 and len(out) == 1  # 4 families, then their parents
    assert pr.value[0, 0] == pytest.approx(1.0)


def test_bilinear_adaptive_is_balanced_and_continuous():
    r = usdrad.bake(f"{STAGES}/shadow_edge.usda", write=False, adaptive=True, basis="bilinear",
                    samples=16, tolerance=0.1, max_level=6, progress=False)
    vt = r.vertices
    assert vt.hang_depth.max() <= 1
    assert vt.hanging.size > 0
    v = r.field.values
    np.testing.assert_allclose(v[vt.hanging], 0.5 * (v[vt.hang_ends[:, 0]] + v[vt.hang_ends[:, 1]]),
                               atol=1e-9)
