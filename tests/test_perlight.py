"""Relightable bakes (``--per-light``): one radiosity primvar per light that sum to the total
minus emission."""

from __future__ import annotations

import numpy as np
import pytest
from support.stages import square, write_stage

import usdrad
from usdrad.errors import UsdradError

RHO = 0.5


def _lights():
    from pxr import Gf, UsdGeom, UsdLux

    def rect(stage):
        lt = UsdLux.RectLight.Define(stage, "/World/key")
        lt.CreateWidthAttr(0.3)
        lt.CreateHeightAttr(0.3)
        lt.CreateIntensityAttr(20.0)
        x = UsdGeom.Xformable(lt)
        x.AddTranslateOp().Set(Gf.Vec3d(0.2, 0.8, 0.1))
        x.AddRotateXOp().Set(-90.0)

    def sun(stage):
        lt = UsdLux.DistantLight.Define(stage, "/World/sun")
        lt.CreateIntensityAttr(500.0)
        UsdGeom.Xformable(lt).AddRotateXYZOp().Set(Gf.Vec3f(-60, 20, 0))

    def sky(stage):
        d = UsdLux.DomeLight.Define(stage, "/World/sky")
        d.CreateIntensityAttr(0.3)
        d.CreateColorAttr(Gf.Vec3f(0.6, 0.8, 1.0))

    return [rect, sun, sky]


def _stage(tmp_path):
    meshes = [dict(name="floor", faces=[square(0, 0, 0, 1.0)], albedo=(0.6, 0.5, 0.4)),
              dict(name="wall", faces=[square(-0.5, 0.5, 0, 1.0, "x")], albedo=(RHO,) * 3),
              dict(name="lamp", faces=[square(0.3, 0.5, -0.3, 0.2, "z")], albedo=(0.2,) * 3,
                   emission=(3.0, 2.0, 1.0))]
    return write_stage(tmp_path / "relight.usda", meshes, _lights())


def test_per_light_primvars_sum_to_the_radiosity_minus_emission(tmp_path):
    from pxr import Usd, UsdGeom

    src = _stage(tmp_path)
    out = str(tmp_path / "relight.radiosity.usda")
    r = usdrad.bake(src, out, level=2, samples=32, seed=3, progress=False, per_light=True)
    names = ["key", "sun", "sky", "emission"]
    extra = r.field.extra
    total = sum(extra[f"radiosity:light:{n}"][0] for n in names)
    emission = np.zeros_like(total)
    lamp = [i.path for i in r.scene.prims].index("/World/lamp")
    rows = r.scene.prim[r.elements.patch] == lamp
    emission[rows] = np.pi * np.array([3.0, 2.0, 1.0])
    np.testing.assert_allclose(total, r.field.values - emission, rtol=0, atol=1e-9)
    for n in names:   # every group lights something, and has its own standard error
        assert extra[f"radiosity:light:{n}"][0].max() > 0
        assert extra[f"radiosity:light:{n}:stderr"][0].max() > 0
    # the written layer: color3f primvars, per prim, summing within 1e-6 (float32)
    stage = Usd.Stage.Open(out)
    checked = 0
    for path in ("/World/floor", "/World/wall", "/World/lamp"):
        api = UsdGeom.PrimvarsAPI(stage.GetPrimAtPath(path))
        b = np.asarray(api.GetPrimvar("radiosity").Get(), np.float64)
        parts = [np.asarray(api.GetPrimvar(f"radiosity:light:{n}").Get(), np.float64)
                 for n in names]
        assert api.GetPrimvar("radiosity:light:key:stderr").Get() is not None
        e = np.pi * np.array([3.0, 2.0, 1.0]) if path == "/World/lamp" else 0.0
        np.testing.assert_allclose(sum(parts), b - e, rtol=0, atol=1e-6 * max(b.max(), 1.0))
        checked += 1
    assert checked == 3


def test_relighting_by_scaling_matches_a_bake_with_the_light_scaled(tmp_path):
    """Scaling one group is the bake with that light's intensity scaled (same seed: the
    same paths, whose weights are linear in each light's radiance)."""
    from pxr import Usd, UsdLux

    src = _stage(tmp_path)
    kw = dict(write=False, level=1, samples=16, seed=4, progress=False, per_light=True)
    a = usdrad.bake(src, **kw)
    stage = Usd.Stage.Open(src)
    UsdLux.DomeLight(stage.GetPrimAtPath("/World/sky")).GetIntensityAttr().Set(0.6)
    stage.GetRootLayer().Save()
    b = usdrad.bake(src, **kw)
    ea, eb = a.field.extra, b.field.extra
    np.testing.assert_allclose(eb["radiosity:light:sky"][0], 2 * ea["radiosity:light:sky"][0],
                               rtol=1e-6, atol=1e-12)
    np.testing.assert_allclose(eb["radiosity:light:key"][0], ea["radiosity:light:key"][0],
                               rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("kw,flag", [(dict(method="shoot"), "--method shoot"),
                                     (dict(adaptive=True), "--adaptive")])
def test_per_light_refuses_what_it_does_not_cover(tmp_path, kw, flag):
    with pytest.raises(UsdradError, match=f"--per-light does not combine with {flag}"):
        usdrad.bake(_stage(tmp_path), write=False, level=1, samples=8, progress=False,
                    per_light=True, **kw)


def test_per_light_with_linking_splits_by_the_linked_lights(tmp_path):
    from test_linking import _distant, _dome

    meshes = [dict(name="a", faces=[square(0, 0, 0, 1.0)], albedo=(RHO,) * 3),
              dict(name="b", faces=[square(100, 0, 0, 1.0)], albedo=(RHO,) * 3)]
    path = write_stage(tmp_path / "two.usda", meshes,
                       [_distant("sun", 1000.0, lit=["/World/a"]), _dome(0.2, ["/World/b"])])
    r = usdrad.bake(path, write=False, level=1, samples=16, seed=2, progress=False,
                    per_light=True)
    sun, sky = r.field.extra["radiosity:light:sun"][0], r.field.extra["radiosity:light:sky"][0]
    np.testing.assert_allclose(sun + sky, r.field.values, rtol=0, atol=1e-12)
    prims = [i.path for i in r.scene.prims]
    on_b = r.scene.prim[r.elements.patch] == prims.index("/World/b")
    assert np.all(sun[on_b] == 0) and np.all(sky[~on_b] == 0) and sun[~on_b].min() > 0
