"""UsdLux light linking (collection:lightLink) and shadow linking (collection:shadowLink)."""

from __future__ import annotations

import math

import pytest
from support.stages import prim_means as means
from support.stages import square, write_stage

import usdrad
from usdrad.errors import UsdradError
from usdrad.usd import read as usdread
from usdrad.usd.link_collections import read_links

Z = 4.0
RHO = 0.5
ANGLE = 0.53


def _sun_irradiance(intensity):
    """Irradiance of a DistantLight straight overhead on an upward plane: L pi sin^2(a)."""
    a = math.radians(ANGLE) / 2
    return intensity * math.pi * math.sin(a) ** 2


def _distant(name, intensity, lit=None, unshadowed=None):
    """A DistantLight shining straight down; ``lit``: the only prims it lights;
    ``unshadowed``: prims excluded from its shadow link."""
    from pxr import UsdGeom, UsdLux

    def make(stage):
        lt = UsdLux.DistantLight.Define(stage, f"/World/{name}")
        lt.CreateIntensityAttr(intensity)
        lt.CreateAngleAttr(ANGLE)
        UsdGeom.Xformable(lt).AddRotateXOp().Set(-90.0)
        api = UsdLux.LightAPI(lt)
        if lit is not None:
            col = api.GetLightLinkCollectionAPI()
            col.CreateIncludeRootAttr(False)
            for p in lit:
                col.GetIncludesRel().AddTarget(p)
        if unshadowed is not None:
            col = api.GetShadowLinkCollectionAPI()
            for p in unshadowed:
                col.GetExcludesRel().AddTarget(p)
    return make


def _dome(intensity, lit):
    from pxr import UsdLux

    def make(stage):
        d = UsdLux.DomeLight.Define(stage, "/World/sky")
        d.CreateIntensityAttr(intensity)
        col = UsdLux.LightAPI(d).GetLightLinkCollectionAPI()
        col.CreateIncludeRootAttr(False)
        for p in lit:
            col.GetIncludesRel().AddTarget(p)
    return make



def check(got, exact):
    for name, ref in exact.items():
        v, e = got[name]
        if ref == 0:
            assert abs(v) <= 1e-12, (name, v)
        else:
            assert abs(v - ref) < Z * e + 1e-6 * ref, (name, v, ref, e)  # float32 inputs


def _two_quads(tmp_path):
    meshes = [dict(name="a", faces=[square(0, 0, 0, 1.0)], albedo=(RHO,) * 3),
              dict(name="b", faces=[square(100, 0, 0, 1.0)], albedo=(RHO,) * 3)]
    return write_stage(tmp_path / "two.usda", meshes,
                       [_distant("sun", 1000.0, lit=["/World/a"]), _dome(0.2, ["/World/b"])])


@pytest.mark.parametrize("method", ["pathtrace", "gather", "galerkin", "auto"])
def test_linked_lights_light_only_their_prims(tmp_path, method):
    r = usdrad.bake(_two_quads(tmp_path), write=False, level=1, samples=64, seed=2,
                    progress=False, method=method)
    check(means(r, ("a", "b")), {"a": RHO * _sun_irradiance(1000.0),
                                 "b": RHO * math.pi * 0.2})


def test_shoot_refuses_linking_with_one_error(tmp_path):
    with pytest.raises(UsdradError, match="shoot does not honour UsdLux light or shadow"):
        usdrad.bake(_two_quads(tmp_path), write=False, level=1, samples=16, seed=2,
                    progress=False, method="shoot")


def _shadowed_floor(tmp_path, unshadowed):
    # a floor under a wide black roof facing down; sun "a" may ignore the roof as an occluder
    meshes = [dict(name="floor", faces=[square(0, 0, 0, 1.0)], albedo=(RHO,) * 3),
              dict(name="roof", faces=[square(0, 0.5, 0, 4.0, flip=True)], albedo=(0, 0, 0))]
    return write_stage(tmp_path / f"roof{len(unshadowed)}.usda", meshes,
                       [_distant("a", 1000.0, unshadowed=unshadowed),
                        _distant("b", 3000.0)])


@pytest.mark.parametrize("method", ["pathtrace", "gather"])
def test_shadow_linked_occluder_casts_no_shadow_of_that_light_only(tmp_path, method):
    kw = dict(write=False, level=1, samples=64, seed=3, progress=False, method=method)
    r = usdrad.bake(_shadowed_floor(tmp_path, ["/World/roof"]), **kw)
    check(means(r, ("floor",)), {"floor": RHO * _sun_irradiance(1000.0)})
    # without the link the roof shadows both lights
    r = usdrad.bake(_shadowed_floor(tmp_path, []), **kw)
    check(means(r, ("floor",)), {"floor": 0.0})


def test_membership_follows_includes_excludes_and_expansion():
    from pxr import Usd, UsdGeom, UsdLux

    stage = Usd.Stage.CreateInMemory()
    for p in ("/W/g/a", "/W/g/b", "/W/c"):
        UsdGeom.Mesh.Define(stage, p)
    paths = ["/W/g/a", "/W/g/b", "/W/c"]
    plain = UsdLux.RectLight.Define(stage, "/W/plain")
    grp = UsdLux.RectLight.Define(stage, "/W/grp")
    col = UsdLux.LightAPI(grp).GetLightLinkCollectionAPI()
    col.CreateIncludeRootAttr(False)
    col.GetIncludesRel().AddTarget("/W/g")          # expandPrims: a and b
    col.GetExcludesRel().AddTarget("/W/g/b")
    only = UsdLux.RectLight.Define(stage, "/W/only")
    col = UsdLux.LightAPI(only).GetShadowLinkCollectionAPI()
    col.CreateIncludeRootAttr(False)
    col.CreateExpansionRuleAttr("explicitOnly")
    col.GetIncludesRel().AddTarget("/W/g")           # the Xform itself, none of its meshes
    col.GetIncludesRel().AddTarget("/W/c")
    links = read_links(stage, paths, ["/W/plain", "/W/grp", "/W/only"], "mem.usda")
    assert "/W/plain" not in links
    lit, shadow = links["/W/grp"]
    assert shadow is None and lit.tolist() == [True, False, False]
    lit, shadow = links["/W/only"]
    assert lit is None and shadow.tolist() == [False, False, True]
    del plain


def test_linking_reads_through_the_stage_reader(tmp_path):
    s = usdread.read_stage(_two_quads(tmp_path))
    names = [p.path for p in s.prims]
    lit, shadow = s.links["/World/sun"]
    assert shadow is None
    assert lit[names.index("/World/a")] and not lit[names.index("/World/b")]


def test_shadow_enable_false_casts_no_shadow_and_unread_shadow_inputs_warn(tmp_path):
    from pxr import Gf, UsdLux

    def no_shadow(stage):
        _distant("a", 1000.0)(stage)
        sh = UsdLux.ShadowAPI.Apply(stage.GetPrimAtPath("/World/a"))
        sh.CreateShadowEnableAttr(False)
        sh.CreateShadowColorAttr(Gf.Vec3f(0.2, 0.0, 0.0))

    meshes = [dict(name="floor", faces=[square(0, 0, 0, 1.0)], albedo=(RHO,) * 3),
              dict(name="roof", faces=[square(0, 0.5, 0, 4.0, flip=True)], albedo=(0, 0, 0))]
    path = write_stage(tmp_path / "noshadow.usda", meshes, [no_shadow, _distant("b", 3000.0)])
    s = usdread.read_stage(path)
    assert any("/World/a" in w and "shadow:color" in w for w in s.warnings)
    r = usdrad.bake(path, write=False, level=1, samples=64, seed=4, progress=False)
    check(means(r, ("floor",)), {"floor": RHO * _sun_irradiance(1000.0)})
