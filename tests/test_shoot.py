"""Shooting (``--method shoot``): the compiled hit lookup, exact answers, agreement with path
tracing, every emitter kind, every basis, determinism.

Standard errors of shooting come from independent jobs (at least 16), so z-scores follow a
t-distribution with that many degrees of freedom at worst: per-element bounds are set at
|z| < 5.5 and the pooled checks use the mean of z^2 and the mean difference.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from support.analytic import lambert_irradiance
from support.stages import STAGES, square, write_stage

import usdrad
from usdrad import mesh
from usdrad.color import LUMA
from usdrad.mesh.lookup import HitLookup
from usdrad.methods import shoot
from usdrad.trace import Engine, particles
from usdrad.usd.read import read_stage

Z = 5.5


def assert_agrees(est, err, ref, ref_err=0.0, z=Z):
    """Per value |z| < z, mean z^2 below 2.5 (t with >= 16 dof has variance <= 1.15), and no
    common bias (the mean difference within 4 of its standard errors)."""
    se = np.sqrt(np.asarray(err) ** 2 + np.asarray(ref_err) ** 2)
    zs = (est - ref) / se
    assert np.all(np.isfinite(zs))
    assert np.max(np.abs(zs)) < z, f"max |z| = {np.max(np.abs(zs)):.2f}"
    assert np.mean(zs**2) < 2.5, f"mean z^2 = {np.mean(zs ** 2):.2f}"
    assert abs(np.sum(est - ref)) < 4 * np.sqrt(np.sum(se**2))


def _random_surface_points(scene, el, n, rng):
    """Points on random elements (area-uniform in each) and the triangle they lie on."""
    eng = Engine.build(scene)
    rows = rng.integers(0, len(el), n)
    st = rng.random((n, 1, 2))
    tri = scene.kind[el.patch[rows]] == 3
    st = np.where(tri[:, None, None], np.where(st.sum(-1, keepdims=True) > 1, 1 - st, st), st)
    x = mesh.evaluate(scene, el.take(rows), st).x[:, 0]
    return eng, rows, st[:, 0], x


@pytest.mark.parametrize("stage,adaptive", [("cornell_box", False), ("cornell_box", True),
                                            ("instanced", False), ("shadow_edge", True)])
def test_compiled_lookup_finds_the_leaf_hitlookup_finds(stage, adaptive):
    """The kernels' lookup (closed-form inverse on planar quads, Newton on the folded wall,
    a grid on uniform patches, a descent elsewhere) agrees with the numpy HitLookup."""
    scene = read_stage(f"{STAGES}/{stage}.usda")
    el = mesh.uniform(scene, 3)
    if adaptive:   # refine a scattering of elements twice: patches of mixed depth
        el = mesh.refine(scene, el, np.arange(len(el)) % 3 == 0)
        el = mesh.refine(scene, el, np.arange(len(el)) % 5 == 0)
    rng = np.random.default_rng(5)
    eng, rows, st, x = _random_surface_points(scene, el, 4000, rng)
    lk = particles.LeafTables(scene, el)
    got = np.array([particles.locate(int(p), *xi, *lk.tables)
                    for p, xi in zip(el.patch[rows], x)])
    assert np.array_equal(got[:, 0].astype(int), rows)
    np.testing.assert_allclose(got[:, 1:], st, atol=1e-7)
    ref_rows, ref_st = HitLookup(scene, el, np.arange(scene.n_patches))(el.patch[rows], x)
    assert np.array_equal(ref_rows, rows)
    np.testing.assert_allclose(got[:, 1:], ref_st, atol=1e-7)
    eng.close()


def test_patch_inverses_cover_every_mode():
    scene = read_stage(f"{STAGES}/cornell_box.usda")
    modes = particles.patch_inverses(scene)[:, 15]
    # parallelograms (the lamp, block faces), planar bilinear walls, the folded left wall
    assert set(np.unique(modes)) == {0.0, 1.0, 2.0}
    left = [i.path for i in scene.prims].index("/World/Geom/left_wall")
    assert np.all(modes[scene.prim == left] == 2.0)


def test_white_furnace_is_exact_within_the_errors():
    """Closed, uniform rho = 0.75 and E = 1: B = 4 everywhere; particles never escape."""
    r = usdrad.bake(f"{STAGES}/furnace.usda", write=False, method="shoot", level=1,
                    samples=4096, seed=1, progress=False)
    v, e = r.field.values[:, 0], r.field.stderr[:, 0]
    assert np.all(e < 0.02 * v)
    assert_agrees(v, e, np.full_like(v, 4.0))
    assert r.provenance["elementsUnreached"] == 0


def test_shooting_agrees_with_path_tracing_on_the_cornell_box():
    kw = dict(write=False, level=2, progress=False)
    s = usdrad.bake(f"{STAGES}/cornell_box.usda", method="shoot", samples=2048, seed=3, **kw)
    p = usdrad.bake(f"{STAGES}/cornell_box.usda", method="pathtrace", samples=512, seed=4, **kw)
    lit = p.field.values @ LUMA > 0.05 * (p.field.values @ LUMA).mean()
    for c in range(3):
        assert_agrees(s.field.values[lit, c], s.field.stderr[lit, c], p.field.values[lit, c],
                      p.field.stderr[lit, c])


def test_bit_identical_whatever_the_threads():
    kw = dict(write=False, method="shoot", level=2, samples=256, seed=11, progress=False)
    a = usdrad.bake(f"{STAGES}/cornell_box.usda", threads=1, **kw)
    b = usdrad.bake(f"{STAGES}/cornell_box.usda", threads=2, **kw)
    assert np.array_equal(a.field.values, b.field.values)
    assert np.array_equal(a.field.stderr, b.field.stderr)
    c = usdrad.bake(f"{STAGES}/cornell_box.usda", threads=2, **dict(kw, seed=12))
    assert not np.array_equal(a.field.values, c.field.values)


def test_reported_errors_match_the_spread_over_seeds():
    vals, errs = [], []
    for seed in range(10):
        r = usdrad.bake(f"{STAGES}/cornell_box.usda", write=False, method="shoot", level=1,
                        samples=512, seed=seed, progress=False)
        vals.append(r.field.values @ LUMA)
        errs.append(r.field.stderr @ LUMA)
    ratio = np.std(vals, axis=0, ddof=1) / np.mean(errs, axis=0)
    assert 0.75 < np.median(ratio) < 1.3


def test_job_size_depends_on_the_count_alone():
    assert shoot.job_size(100) == 16
    assert shoot.job_size(32 * 1024) == 1024
    assert shoot.job_size(10**9) == shoot.JOB_PARTICLES
    assert all(shoot.job_size(n) & (shoot.job_size(n) - 1) == 0 for n in (17, 999, 123456))


# ------------------------------------------------------------------ emitters of every kind

def _floor_under(tmp_path, light=None, lamp=False):
    """A 1 x 1 floor (albedo 0.5), with a light or an emissive 0.4 x 0.4 quad over it."""
    meshes = [dict(name="floor", faces=[square(0, 0, 0, 1.0)], albedo=(0.5, 0.5, 0.5))]
    if lamp:
        meshes.append(dict(name="lamp", faces=[square(0.1, 0.5, 0.05, 0.4, flip=True)],
                           albedo=(0, 0, 0), emission=(2.0, 2.0, 2.0)))
    return write_stage(tmp_path / "lamp.usda", meshes, [light] if light else [])


def _floor_rows(r):
    p = [i.path for i in r.scene.prims].index("/World/floor")
    return np.flatnonzero(r.scene.prim[r.elements.patch] == p)


def _element_reference(r, f, order=6):
    s, el = r.scene, r.elements
    qp, qw, _, _ = mesh.quadrature(order)
    pts = mesh.evaluate(s, el, np.broadcast_to(qp, (len(el),) + qp.shape))
    vals = f(pts.x.reshape(-1, 3), pts.normal.reshape(-1, 3)).reshape(pts.jac.shape)
    return (vals * pts.jac * qw).sum(1) / (pts.jac * qw).sum(1)


def test_emissive_quad_over_a_floor_matches_lambert(tmp_path):
    r = usdrad.bake(_floor_under(tmp_path, lamp=True), write=False, method="shoot", level=2,
                    samples=4096, seed=2, progress=False)
    rows = _floor_rows(r)
    poly = np.array(square(0.1, 0.5, 0.05, 0.4, flip=True), float)
    ref = _element_reference(r, lambda x, n: 0.5 * lambert_irradiance(x, n, poly, 2.0))
    assert_agrees(r.field.values[rows, 0], r.field.stderr[rows, 0], ref[rows])


def _rect(stage):
    from pxr import Gf, UsdGeom, UsdLux

    lt = UsdLux.RectLight.Define(stage, "/World/rect")
    lt.CreateWidthAttr(0.4)
    lt.CreateHeightAttr(0.4)
    lt.CreateIntensityAttr(2.0)
    lt.CreateColorAttr(Gf.Vec3f(1.0, 0.5, 0.25))
    x = UsdGeom.Xformable(lt)
    x.AddTranslateOp().Set(Gf.Vec3d(0.1, 0.5, 0.05))
    x.AddRotateXOp().Set(-90.0)


def _sphere(stage):
    from pxr import Gf, UsdGeom, UsdLux

    lt = UsdLux.SphereLight.Define(stage, "/World/ball")
    lt.CreateRadiusAttr(0.1)
    lt.CreateIntensityAttr(5.0)
    UsdGeom.Xformable(lt).AddTranslateOp().Set(Gf.Vec3d(0.2, 0.3, 0.0))


def _sun(stage):
    from pxr import UsdGeom, UsdLux

    lt = UsdLux.DistantLight.Define(stage, "/World/sun")
    lt.CreateAngleAttr(10.0)
    lt.CreateIntensityAttr(3.0)
    lt.CreateNormalizeAttr(True)
    UsdGeom.Xformable(lt).AddRotateXOp().Set(-60.0)


def _dome(stage):
    from pxr import Gf, UsdLux

    lt = UsdLux.DomeLight.Define(stage, "/World/sky")
    lt.CreateIntensityAttr(2.0)
    lt.CreateColorAttr(Gf.Vec3f(1.0, 0.5, 0.25))


def test_rect_light_matches_lambert(tmp_path):
    r = usdrad.bake(_floor_under(tmp_path, _rect), write=False, method="shoot", level=2,
                    samples=4096, seed=3, progress=False)
    rows = _floor_rows(r)
    poly = np.array(square(0.1, 0.5, 0.05, 0.4), float)
    for ch, col in enumerate((1.0, 0.5, 0.25)):
        ref = _element_reference(r, lambda x, n, c=col: 0.5 * lambert_irradiance(x, n, poly,
                                                                                 2.0 * c))
        assert_agrees(r.field.values[rows, ch], r.field.stderr[rows, ch], ref[rows])


def test_sphere_light_matches_its_point_irradiance(tmp_path):
    r = usdrad.bake(_floor_under(tmp_path, _sphere), write=False, method="shoot", level=2,
                    samples=4096, seed=6, progress=False)
    rows = _floor_rows(r)
    c = np.array([0.2, 0.3, 0.0])

    def irr(x, n):   # wholly above the horizon: pi L (R/d)^2 cos
        d = c - x
        dist = np.linalg.norm(d, axis=1)
        return math.pi * 5.0 * (0.1 / dist) ** 2 * np.einsum("ij,ij->i", d / dist[:, None], n)

    ref = _element_reference(r, lambda x, n: 0.5 * irr(x, n))
    assert_agrees(r.field.values[rows, 0], r.field.stderr[rows, 0], ref[rows])


def test_distant_light_from_a_disc_beyond_the_scene(tmp_path):
    r = usdrad.bake(_floor_under(tmp_path, _sun), write=False, method="shoot", level=1,
                    samples=4096, seed=7, progress=False)
    rows = _floor_rows(r)
    half = math.radians(5.0)
    radiance = 3.0 / (2 * math.pi * (1 - math.cos(half)))
    exact = 0.5 * radiance * math.pi * math.sin(half) ** 2 * math.cos(math.radians(30.0))
    assert_agrees(r.field.values[rows, 0], r.field.stderr[rows, 0], np.full(rows.size, exact))


def test_dome_light_on_an_open_floor(tmp_path):
    """Most dome particles miss the floor (it covers a fraction of the disc they start
    from) and escape: still B = rho pi L, within the errors."""
    r = usdrad.bake(_floor_under(tmp_path, _dome), write=False, method="shoot", level=1,
                    samples=8192, seed=8, progress=False)
    rows = _floor_rows(r)
    exact = 0.5 * math.pi * 2.0 * np.array([1, .5, .25])
    for ch in range(3):
        assert_agrees(r.field.values[rows, ch], r.field.stderr[rows, ch],
                      np.full(rows.size, exact[ch]))


def test_many_lights_are_shot_by_power(tmp_path):
    """Two rect lights of very different power and a dome: each source's share of the
    particles follows its power, and the floor matches path tracing."""
    from pxr import Gf, UsdGeom, UsdLux

    def two(stage):
        for name, pos, k in (("a", 0.3, 8.0), ("b", -0.3, 0.5)):
            lt = UsdLux.RectLight.Define(stage, f"/World/{name}")
            lt.CreateWidthAttr(0.2)
            lt.CreateHeightAttr(0.2)
            lt.CreateIntensityAttr(k)
            x = UsdGeom.Xformable(lt)
            x.AddTranslateOp().Set(Gf.Vec3d(pos, 0.4, 0.0))
            x.AddRotateXOp().Set(-90.0)
        _dome(stage)

    path = _floor_under(tmp_path, two)
    scene = read_stage(path)
    eng = Engine.build(scene)
    src = particles.Sources.build(scene, eng.emitters, eng.tracer.triangles, eng.tracer.floor)
    assert list(src.kind) == [particles.S_RECT, particles.S_RECT, particles.S_DOME]
    lum = src.table[:, 12:15] @ LUMA
    np.testing.assert_allclose(src.prob, lum / lum.sum())
    assert src.prob[0] / src.prob[1] == pytest.approx(16.0)
    eng.close()
    kw = dict(write=False, level=1, progress=False)
    s = usdrad.bake(path, method="shoot", samples=8192, seed=9, **kw)
    p = usdrad.bake(path, method="pathtrace", samples=1024, seed=10, **kw)
    rows = _floor_rows(s)
    for ch in range(3):
        assert_agrees(s.field.values[rows, ch], s.field.stderr[rows, ch],
                      p.field.values[rows, ch], p.field.stderr[rows, ch])


# ------------------------------------------------------------------ every basis

@pytest.mark.parametrize("basis", ["bilinear", "legendre:1", "legendre:2", "haar", "haar:0.1",
                                   "bilinear-nodal"])
def test_every_basis_in_the_furnace(basis):
    """Every basis' projection of B = 4 is 4 (emission moments exact, deposits unbiased);
    the nodal lumped-mass projection too."""
    r = usdrad.bake(f"{STAGES}/furnace.usda", write=False, method="shoot", basis=basis,
                    level=1, samples=2048, seed=13, progress=False)
    v, e = r.field.values[:, 0], r.field.stderr[:, 0]
    assert np.all(e > 0) and np.all(e < 0.4)   # errors under 10 %: the check has teeth
    assert_agrees(v, e, np.full_like(v, 4.0))


def test_bilinear_matches_path_traced_projection_on_the_howell_box():
    howell = f"{STAGES}/howell_box.usda"
    kw = dict(write=False, basis="bilinear", level=1, progress=False)
    s = usdrad.bake(howell, method="shoot", samples=8192, seed=14, **kw)
    p = usdrad.bake(howell, method="pathtrace", samples=1024, seed=15, **kw)
    assert_agrees(s.field.values[:, 1], s.field.stderr[:, 1], p.field.values[:, 1],
                  p.field.stderr[:, 1])


def test_nodal_shooting_is_never_negative_at_a_shadow_edge():
    r = usdrad.bake(f"{STAGES}/shadow_edge.usda", write=False, method="shoot",
                    basis="bilinear-nodal", level=3, samples=256, seed=16, progress=False)
    assert np.all(r.field.values >= 0)
    b = usdrad.bake(f"{STAGES}/shadow_edge.usda", write=False, method="shoot",
                    basis="bilinear", level=3, samples=256, seed=16, progress=False)
    assert np.any(b.field.values < 0)   # the L2 projection overshoots where nodal does not


# ------------------------------------------------------------------ textures

def test_textured_albedo_is_read_at_every_hit(tmp_path):
    """A floor whose albedo is a texture under an emissive quad: shooting deposits rho(y) w
    with rho read at each hit, as path tracing reads it at each sample."""
    from test_textures import FLOOR_ST, LAMP, _gradient_png

    _gradient_png(tmp_path / "grad.png")
    meshes = [dict(name="floor", faces=[square(0, 0, 0, 1.0)], albedo=(0.5, 0.5, 0.5),
                   st=FLOOR_ST, textures={"diffuseColor": dict(
                       file="grad.png", wrapS="clamp", wrapT="clamp", sourceColorSpace="sRGB")}),
              dict(name="lamp", faces=[LAMP], albedo=(0, 0, 0), emission=(2.0, 2.0, 2.0))]
    path = write_stage(tmp_path / "floor.usda", meshes)
    kw = dict(write=False, level=2, progress=False)
    s = usdrad.bake(path, method="shoot", samples=4096, seed=1, **kw)
    p = usdrad.bake(path, method="pathtrace", samples=512, seed=2, **kw)
    rows = _floor_rows(s)
    for ch in range(3):
        assert_agrees(s.field.values[rows, ch], s.field.stderr[rows, ch],
                      p.field.values[rows, ch], p.field.stderr[rows, ch])
    b = s.field.values[rows]
    assert np.ptp(b[:, 0] / b[:, 2]) > 0.5   # the texture shows


def test_particles_pass_cut_outs(tmp_path):
    """A checkerboard cut-out card under a narrow sun: floor elements under opaque cells get
    nothing (but the odd particle of the sun's 0.01 degree penumbra, 20 um wide, next to
    their edge), the others rho E within the errors."""
    from pxr import UsdGeom, UsdLux
    from test_textures import FLOOR_ST, _checker_alpha

    a = _checker_alpha(tmp_path / "mask.png")

    def sun(stage):
        light = UsdLux.DistantLight.Define(stage, "/World/sun")
        light.CreateAngleAttr(0.01)
        light.CreateIntensityAttr(3.0)
        UsdGeom.Xformable(light).AddRotateXOp().Set(-90.0)

    card = [(-0.5, 0.2, 0.5), (0.5, 0.2, 0.5), (0.5, 0.2, -0.5), (-0.5, 0.2, -0.5)]
    meshes = [dict(name="floor", faces=[square(0, 0, 0, 1.0)], albedo=(0.5, 0.5, 0.5)),
              dict(name="card", faces=[card], albedo=(0, 0, 0), st=FLOOR_ST,
                   opacityThreshold=0.5,
                   textures={"opacity": dict(file="mask.png", output="a", wrapS="clamp",
                                             wrapT="clamp", sourceColorSpace="raw")})]
    path = write_stage(tmp_path / "card.usda", meshes, [sun])
    res = usdrad.bake(path, write=False, method="shoot", level=2, samples=4096, seed=4,
                      progress=False)
    scene, el, f = res.scene, res.elements, res.field
    rows = np.flatnonzero(scene.prim[el.patch] == 0)
    c = mesh.evaluate(scene, el.take(rows), np.full((rows.size, 1, 2), 0.5)).x[:, 0]
    opaque = a[np.clip(((c[:, 2] + 0.5) * 4).astype(int), 0, 3),
               np.clip(((c[:, 0] + 0.5) * 4).astype(int), 0, 3)] > 0.5
    light = scene.lights[0]
    e = light.radiance[0] * np.pi * (1 - light.cos_half**2)
    assert opaque.sum() == 8
    assert np.all(f.values[rows][opaque] < 1e-3 * 0.5 * e)   # a particle is ~1e-4 of it
    assert_agrees(f.values[rows][~opaque, 0], f.stderr[rows][~opaque, 0],
                  np.full((~opaque).sum(), 0.5 * e))
