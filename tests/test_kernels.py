"""The compiled kernels against the numpy reference, and the scrambled Sobol samples.

The kernels draw the same random numbers and do the same arithmetic as the numpy code, so
estimates agree to rounding path by path, not merely in distribution.
"""

from __future__ import annotations

import os
from dataclasses import replace

import numpy as np
import pytest
from support.stages import STAGES, square, write_stage

import usdrad
from usdrad import mesh, sampling
from usdrad.methods import pathtrace
from usdrad.trace import Engine, element_streams, sample_streams
from usdrad.trace.paths import trace_paths_compiled, trace_paths_numpy
from usdrad.usd.read import read_stage


def _every_light_stage(tmp_path):
    """A box corner lit by an emissive quad and every UsdLux light usdrad reads."""
    from pxr import Gf, UsdGeom, UsdLux

    def lights(stage):
        r = UsdLux.RectLight.Define(stage, "/World/rect")
        r.CreateWidthAttr(0.3)
        r.CreateHeightAttr(0.2)
        r.CreateIntensityAttr(3.0)
        UsdGeom.Xformable(r).AddTranslateOp().Set(Gf.Vec3d(0.3, 0.5, 0.2))
        UsdGeom.Xformable(r).AddRotateXOp().Set(-90.0)
        d = UsdLux.DiskLight.Define(stage, "/World/disk")
        d.CreateRadiusAttr(0.1)
        d.CreateIntensityAttr(2.0)
        UsdGeom.Xformable(d).AddTranslateOp().Set(Gf.Vec3d(-0.3, 0.6, -0.2))
        UsdGeom.Xformable(d).AddRotateXOp().Set(-90.0)
        s = UsdLux.SphereLight.Define(stage, "/World/ball")
        s.CreateRadiusAttr(0.05)
        s.CreateIntensityAttr(5.0)
        UsdGeom.Xformable(s).AddTranslateOp().Set(Gf.Vec3d(0.0, 0.3, 0.3))
        sun = UsdLux.DistantLight.Define(stage, "/World/sun")
        sun.CreateAngleAttr(5.0)
        sun.CreateIntensityAttr(1.5)
        UsdGeom.Xformable(sun).AddRotateXOp().Set(-70.0)
        UsdLux.DomeLight.Define(stage, "/World/sky").CreateIntensityAttr(0.2)

    meshes = [dict(name="floor", faces=[square(0, 0, 0, 1.0)], albedo=(0.7, 0.5, 0.3)),
              dict(name="wall", faces=[square(0, 0.5, -0.5, 1.0, axis="z")],
                   albedo=(0.2, 0.6, 0.4)),
              dict(name="dark", faces=[square(-0.5, 0.5, 0, 1.0, axis="x")], albedo=(0, 0, 0)),
              dict(name="lamp", faces=[square(0.2, 0.8, 0.1, 0.2, flip=True)],
                   albedo=(0.5, 0.5, 0.5), emission=(4.0, 3.0, 2.0))]
    return write_stage(tmp_path / "lights.usda", meshes, [lights])


def _stage_paths(tmp_path):
    return [os.path.join(STAGES, "cornell_box.usda"), os.path.join(STAGES, "instanced.usda"),
            os.path.join(STAGES, "furnace.usda"), _every_light_stage(tmp_path)]


def _points(scene, n):
    el = mesh.uniform(scene, 2)
    streams = element_streams(5, el.patch, el.code)
    st, x, normal, jac, paths = pathtrace.sample_points(scene, el, streams, n)
    strat = pathtrace.stratified_uniforms(streams, n)
    return (x.reshape(-1, 3), normal.reshape(-1, 3), np.repeat(el.patch, n), paths.ravel(),
            strat.reshape(-1, *strat.shape[2:]))


@pytest.mark.parametrize("exact", [False, True])
@pytest.mark.parametrize("truncate", [None, 0, 1, 2])
def test_compiled_paths_equal_the_numpy_reference(tmp_path, truncate, exact):
    """Path by path, with all paths in one batch and with a 97-slot batch that new paths
    refill as others end (paths at different depths share every Embree call); planar
    emitters sampled by area or by their exact unoccluded light."""
    used = []
    for path in _stage_paths(tmp_path):
        scene = read_stage(path)
        eng = Engine.build(scene, exact=exact)
        used.append(bool(eng.emitters.exact.any()))
        x, nrm, patch, streams, strat = _points(scene, 8)
        assert x.shape[0] > 5 * 97
        for f in (None, strat):
            a = trace_paths_numpy(eng, x, nrm, patch, streams, truncate, f)
            for e in (eng, replace(eng, chunk=97)):
                b = trace_paths_compiled(e, x, nrm, patch, streams, truncate, f)
                assert np.all(np.isfinite(b))
                np.testing.assert_allclose(b, a, rtol=1e-9, atol=1e-12, err_msg=path)
        again = trace_paths_compiled(eng, x, nrm, patch, streams, truncate)
        if exact and path.endswith("furnace.usda") and truncate in (0, 1):
            # every emitter in full view, paths of one vertex: its next-event sample (the only
            # one that samples them exactly, polygon.EXACT_DEPTH) weighs the exact
            # emitters' unoccluded light whatever its draw (to the cosine rejection's rare
            # misses, polygon.TRIES)
            np.testing.assert_allclose(again, b, rtol=1e-6)
        elif truncate != 0:   # the stratified first vertex is a different (equally valid) draw
            assert not np.allclose(again, b)
    # the Cornell box, the furnace and the every-light stage have exact emitters
    assert sum(used) == (3 if exact else 0), used


@pytest.mark.parametrize("n", [16, 24, 7])
def test_compiled_sample_points_equal_the_numpy_reference(monkeypatch, n):
    scene = read_stage(os.path.join(STAGES, "instanced.usda"))   # quads, triangles, n-gons
    el = mesh.uniform(scene, 1)
    streams = element_streams(9, el.patch, el.code)
    got = pathtrace.sample_points(scene, el, streams, n)
    strat = pathtrace.stratified_uniforms(streams, n)
    monkeypatch.setenv("USDRAD_NO_JIT", "1")
    ref = pathtrace.sample_points(scene, el, streams, n)
    np.testing.assert_array_equal(pathtrace.stratified_uniforms(streams, n), strat)
    for g, r in zip(got, ref):
        np.testing.assert_array_equal(g, r)
    np.testing.assert_array_equal(got[4], sample_streams(streams, n))


def test_bake_is_the_same_without_the_compiler(monkeypatch):
    stage = os.path.join(STAGES, "cornell_box.usda")
    kw = dict(write=False, level=1, samples=16, seed=3, progress=False, threads=2)
    fast = usdrad.bake(stage, **kw)
    monkeypatch.setenv("USDRAD_NO_JIT", "1")
    slow = usdrad.bake(stage, **kw)
    np.testing.assert_allclose(fast.field.values, slow.field.values, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(fast.field.stderr, slow.field.stderr, rtol=1e-7, atol=1e-12)


def test_scrambled_sobol_is_a_02_net_for_every_power_of_two():
    for seed in (0, 1, 0xDEADBEEF):
        for k in range(1, 9):
            n = 1 << k
            x, y = sampling.owen_sobol_2d(np.uint64(seed), np.arange(n, dtype=np.uint64))
            for a in range(k + 1):   # every dyadic box of area 1/n holds exactly one point
                cells = np.floor(x * (1 << a)).astype(int) * n + np.floor(y * (n >> a)).astype(int)
                assert np.unique(cells).size == n, (seed, k, a)
            u = sampling.owen_sobol_1d(np.uint64(seed), np.arange(n, dtype=np.uint64))
            assert np.unique(np.floor(u * n)).size == n


def test_scrambled_sobol_points_are_uniform_over_seeds():
    """Each point, over random seeds, is uniform on the square (what makes it unbiased):
    a chi-square test on an 8 x 8 grid for a few fixed indices."""
    seeds = (sampling.combine(np.arange(20000, dtype=np.uint64), np.uint64(3))
             & np.uint64(0xFFFFFFFF))
    for index in (0, 1, 5, 200):
        x, y = sampling.owen_sobol_2d(seeds, np.uint64(index))
        counts = np.bincount((np.floor(x * 8) * 8 + np.floor(y * 8)).astype(int), minlength=64)
        expected = seeds.size / 64
        chi2 = float(np.sum((counts - expected) ** 2 / expected))
        assert chi2 < 110.0, (index, chi2)   # 63 dof: p ~ 2e-4


def test_vertex_uniforms_compile_as_written_and_stratify():
    """The compiled routine gives the bits its Python source gives when interpreted (no
    reassociation by the compiler), and each element's samples fill every stratum."""
    streams = np.arange(50, dtype=np.uint64) * np.uint64(7919)
    ref = sampling.vertex_uniforms(streams, 64, 3)
    out = np.empty_like(ref)
    sampling.fill_vertex_uniforms.py_func(streams[:3], 64, out[:3])
    np.testing.assert_array_equal(out[:3], ref[:3])
    assert np.all((ref >= 0) & (ref < 1))
    for d in range(3):   # 64 samples of one element fill 64 strata in every dimension
        for col in range(5):
            assert all(np.unique(np.floor(ref[e, :, d, col] * 64)).size == 64 for e in range(50))
    # the pairs and depths are independent sequences, not copies of each other
    assert not np.allclose(ref[..., 0, 1], ref[..., 0, 3])
    assert not np.allclose(ref[..., 0, :], ref[..., 1, :])


def test_tracer_leaves_the_callers_distances_alone():
    """embreex writes hit distances into the array it is given: the tracer must copy."""
    scene = read_stage(os.path.join(STAGES, "cornell_box.usda"))
    eng = Engine.build(scene)
    tr = eng.tracer
    o = np.tile(tr.triangles.reshape(-1, 3).mean(0), (8, 1))
    d = np.tile([0.0, 1.0, 0.0], (8, 1))
    far = np.full(8, 1e30)
    tri, t = tr.intersect(o, d, far)
    assert np.all(tri >= 0) and np.all(t < 1e29)
    assert np.all(far == 1e30)
    blocked = tr.occluded(o, d, far)
    assert np.all(blocked) and np.all(far == 1e30)


def test_cos_sin_2pi_is_exact_to_rounding_and_compiles_as_written():
    u = np.concatenate([np.random.default_rng(4).random(200000), np.arange(17) / 16,
                        [np.nextafter(1.0, 0.0), 1e-300, 0.125 - 1e-17]])
    c, s = sampling.cos_sin_2pi(u)
    np.testing.assert_allclose(c, np.cos(2 * np.pi * u), rtol=0, atol=2e-15)
    np.testing.assert_allclose(s, np.sin(2 * np.pi * u), rtol=0, atol=2e-15)
    assert np.abs(c * c + s * s - 1).max() < 1e-15
    np.testing.assert_array_equal(c[200000 + np.arange(0, 17, 4)], [1, 0, -1, 0, 1])
    np.testing.assert_array_equal(s[200000 + np.arange(0, 17, 4)], [0, 1, 0, -1, 0])
    twin = np.array([sampling.cos_sin_2pi_1.py_func(v) for v in u[:2000]])
    np.testing.assert_array_equal(twin[:, 0], c[:2000])
    np.testing.assert_array_equal(twin[:, 1], s[:2000])
