"""The stability suite: one failure per test, each with a bound a regression would break."""

from __future__ import annotations

import os

import numpy as np
import pytest
from support import stability
from support.analytic import perpendicular_rectangles
from support.stages import STAGES, write_stage

import usdrad
from usdrad import bases, mesh
from usdrad.color import LUMA
from usdrad.errors import UsdradError
from usdrad.methods import galerkin
from usdrad.methods.allocation import sample_counts
from usdrad.methods.gather import GatherEstimator, direct_and_bounce
from usdrad.methods.pathtrace import sampled_field
from usdrad.sampling import combine
from usdrad.trace import Engine, radiosity_at
from usdrad.usd import read as usdread


def stage(name):
    return os.path.join(STAGES, name + ".usda")


# ----------------------------------------------------------------- shadow boundary (Gibbs)

@pytest.fixture(scope="module")
def shadow_reference():
    scene = usdread.read_stage(stage("shadow_edge"))
    floor = stability.patches_of(scene, "floor")[0]
    xs = np.linspace(0.2, 0.7, 60)
    uv = np.stack([(np.concatenate([xs, xs]) + 1) / 2,
                   (1 - np.repeat([-0.1, 0.15], xs.size)) / 2], 1)
    patch = np.full(uv.shape[0], floor)
    x, n = stability.surface_points(scene, patch, uv)
    eng = Engine.build(scene)
    ref, _ = stability.reference_at(eng, patch, x, n, 512)
    eng.close()
    return scene, floor, patch, uv, ref


@pytest.mark.parametrize("basis", ["constant", "bilinear", "bilinear-nodal", "legendre:2",
                                   "haar"])
def test_shadow_edge_overshoot_negatives_and_clamp(shadow_reference, basis):
    scene, floor, patch, uv, ref = shadow_reference
    r = usdrad.bake(stage("shadow_edge"), write=False, basis=basis, level=3, samples=128)
    rows = stability.value_rows(r.field, r.elements, r.vertices, [floor])
    neg, _ = stability.negative_count(r.field, rows)
    f = stability.evaluate_at(r.field, scene, r.elements, r.vertices, patch, uv)
    g = stability.gibbs(f, ref)
    if basis in ("constant", "haar", "bilinear-nodal"):
        # means and point values of a non-negative B cannot go negative or ring
        assert neg == 0 and g["undershoot"] < 0.01 and g["overshoot"] < 0.05
    else:
        # an L2 projection across the edge rings: it dips below zero next to the shadow
        assert neg > 0 and g["undershoot"] > 0.02
    c = r.field.clamped()
    fc = stability.evaluate_at(c, scene, r.elements, r.vertices, patch, uv)
    gc = stability.gibbs(fc, ref)
    assert stability.negative_count(c, rows)[0] == 0 and np.all(fc >= 0)
    # the remedy removes the undershoot below zero: what is left is the umbra's own level
    lum = ref @ LUMA
    assert gc["undershoot"] <= lum.min() / lum.max() + 1e-12
    if basis.startswith("legendre"):
        # clamped pointwise, a value only ever moves towards B >= 0 (bilinear clamps vertex
        # values, which also moves the interpolant between them)
        assert gc["rms"] <= g["rms"] + 1e-12


# ----------------------------------------------------------------- T-junctions

def test_t_junctions_constrained_field_is_continuous_unconstrained_cracks():
    scene = usdread.read_stage(stage("shadow_edge"))
    floor = stability.patches_of(scene, "floor")[0]
    el, vt = stability.corner_refined(scene, floor)
    assert vt.hanging.size > 0
    eng = Engine.build(scene)
    f = sampled_field(eng, el, vt, bases.BILINEAR, 32, 0)
    free = stability.without_constraints(vt)
    g = sampled_field(eng, el, free, bases.BILINEAR, 32, 0)
    eng.close()
    assert stability.edge_jumps(f, scene, el, vt) < 1e-12
    assert stability.hanging_cracks(f, vt) < 1e-12
    crack = stability.hanging_cracks(g, vt)
    assert crack > 1e-6
    # the unconstrained field's jump across edges is exactly its gap at hanging nodes
    assert stability.edge_jumps(g, scene, el, free) == pytest.approx(crack, rel=0.05)


# ----------------------------------------------------------------- concave corner

def test_concave_corner_variance_is_bounded_with_cosine_rays():
    scene = usdread.read_stage(stage("concave_corner"))
    walls = np.concatenate([stability.patches_of(scene, "floor"),
                            stability.patches_of(scene, "wall")])
    for method in ("pathtrace", "galerkin"):
        r = usdrad.bake(stage("concave_corner"), write=False, method=method, level=3, samples=64)
        el = r.elements
        cen = mesh.centroids(scene, el).x[:, 0]
        on = np.isin(el.patch, walls)
        edge = on & (np.hypot(cen[:, 1], cen[:, 2]) < 0.2)
        rel = (r.field.stderr @ LUMA) / (r.field.values @ LUMA)
        assert np.mean(rel[edge]) < 2.0 * np.mean(rel[on & ~edge]), method
    # the form factor across the shared edge: cosine rays are Bernoulli, point pairs are not
    eng = Engine.build(scene)
    el, fl, wl = stability.shared_edge_pair(scene)
    n = 20000
    f, err = galerkin.form_factors(eng, el.take(np.array([fl, wl])), n)
    pairs = stability.point_pair_form_factor(eng, el, fl, wl, n)
    eng.close()
    exact = perpendicular_rectangles(0.25, 0.25, 0.25)
    assert abs(f[0, 1] - exact) < 4 * err[0, 1]
    # one pair of points near the edge carries a large share of the whole estimate, where
    # a cosine-ray hit carries 1 / hits of it
    assert pairs.max() / pairs.sum() > 50 / (f[0, 1] * n)


# ----------------------------------------------------------------- light leak

def test_light_leak_floor_under_the_block_is_black():
    scene = usdread.read_stage(stage("light_leak"))
    floor = stability.patches_of(scene, "floor")[0]
    _, _, uv = stability.floor_grid(0.28, 12)
    patch = np.full(uv.shape[0], floor)
    x, nrm = stability.surface_points(scene, patch, uv)
    eng = Engine.build(scene)
    # every ray from under the block meets a back face, and no sample there gathers light
    assert np.all(stability.back_face_fraction(eng, patch, uv, rays=16) == 1.0)
    outside = np.stack([np.linspace(0.05, 0.95, 20), np.full(20, 0.1)], 1)
    assert np.all(stability.back_face_fraction(eng, np.full(20, floor), outside, 16) == 0.0)
    m = 64
    keys = combine(np.full(x.shape[0] * m, 9, np.uint64), np.arange(x.shape[0] * m,
                                                                     dtype=np.uint64))
    xx, nn, pp = np.repeat(x, m, 0), np.repeat(nrm, m, 0), np.repeat(patch, m)
    assert np.all(radiosity_at(eng, xx, nn, pp, keys) == 0.0)
    direct, front, _, _ = direct_and_bounce(eng, xx, nn, keys, pp)
    assert np.all(direct == 0.0) and front.size == 0       # galerkin's D and K rows
    cel = mesh.uniform(scene, 1)
    cvt = mesh.vertices(scene, cel)
    coarse = sampled_field(eng, cel, cvt, bases.CONSTANT, 16, 1)
    coarse.values[:] = 1.0                                 # every surface bright
    est = GatherEstimator(eng, coarse, cel, cvt)
    assert np.all(est(eng, xx, nn, pp, keys) == 0.0)
    eng.close()
    # whole bakes: elements entirely under the block are exactly black for every method
    for method in ("pathtrace", "gather", "galerkin"):
        for basis in ("constant", "legendre:1"):
            r = usdrad.bake(stage("light_leak"), write=False, method=method, basis=basis,
                            level=3, samples=32)
            c = r.elements.uvi.astype(float) / mesh.RES
            lo, hi = 2 * c[:, 0] - 1, 2 * c[:, 2] - 1           # x = 2u - 1, z = 1 - 2v
            full = (r.elements.patch == floor) & np.all(lo >= -0.3, 1) & np.all(hi <= 0.3, 1)
            assert full.sum() == 4
            vals = r.field.values if basis == "constant" else r.field.coeffs.reshape(
                len(r.elements), -1)
            assert np.all(vals[full] == 0.0), (method, basis)


# ----------------------------------------------------------------- tiny surfaces

def test_tiny_surface_keeps_its_error_under_area_aware_allocation():
    scene = usdread.read_stage(stage("tiny_surface"))
    tile = stability.patches_of(scene, "tile")
    rel = {}
    for alloc in ("element", "area", "area-aware"):
        r = usdrad.bake(stage("tiny_surface"), write=False, level=2, samples=64,
                        allocation=alloc)
        el = r.elements
        counts = sample_counts(scene, el, 64, alloc)
        assert abs(counts.sum() - 64 * len(el)) <= 0.01 * 64 * len(el) + 2 * len(el)
        on = np.isin(el.patch, tile)
        rel[alloc] = (float(np.mean((r.field.stderr @ LUMA)[on] / (r.field.values @ LUMA)[on])),
                      int(counts[on].sum()))
        if alloc != "element":
            assert r.provenance["allocation"] == alloc
    assert rel["area"][1] == 2 * 16                  # the area share starves the tile
    assert rel["area-aware"][1] >= 64 * 16 // 8      # the floor keeps mean / 8 per element
    assert rel["area-aware"][0] < 3.5 * rel["element"][0]


# ----------------------------------------------------------------- high albedo

@pytest.mark.parametrize("method", ["pathtrace", "gather", "galerkin"])
def test_furnace_at_rho_095_is_unbiased(method):
    r = usdrad.bake(stage("furnace_095"), write=False, method=method, level=1, samples=128)
    v, e = r.field.values @ LUMA, r.field.stderr @ LUMA
    assert np.all(np.abs(v - 20.0) < 4.5 * e)
    assert abs(v.mean() - 20.0) < 4 * e.mean()      # errors may be correlated: no sqrt(n)
    assert e.mean() < 0.15 * 20.0


def test_rho_one_is_refused_before_any_ray(tmp_path, monkeypatch):
    import usdrad.trace.tracer as trace_mod

    def no_bvh(*a, **k):
        raise AssertionError("a BVH was built")

    monkeypatch.setattr(trace_mod.Tracer, "__init__", no_bvh)
    for i, albedo in enumerate([(1.0, 1.0, 1.0), (0.2, 1.3, 0.2)]):
        path = write_stage(tmp_path / f"rho{i}.usda",
                           [{"name": "wall", "faces": [[(0, 0, 0), (1, 0, 0), (1, 1, 0),
                                                        (0, 1, 0)]], "albedo": albedo}])
        for method in ("pathtrace", "gather", "galerkin"):
            with pytest.raises(UsdradError, match="rho >= 1") as exc:
                usdrad.bake(path, write=False, method=method, level=1, samples=4)
            assert "/World/wall" in str(exc.value)
