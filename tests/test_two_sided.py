"""Double-sided surfaces: both sides baked (the back into primvars:radiosity:back), a hit on
a back reflects from it, a thin card transmits nothing."""

from __future__ import annotations

import numpy as np
import pytest
from support.stages import diffuse_material

import usdrad
from usdrad import mesh
from usdrad.trace import Engine, radiosity_at
from usdrad.trace.paths import trace_paths_compiled, trace_paths_numpy

RHO_CARD, RHO_FLOOR = 0.8, 0.5


def _card_stage(path, card_up=True, light_below=0.0, double=True, floor=True):
    """A double-sided card (2 x 2, at height 1) over a single-sided floor (6 x 6), under a
    white dome; ``card_up``: the card's front faces +z; ``light_below``: a DistantLight
    shining straight up (use without the floor, which would block it)."""
    from pxr import Gf, Usd, UsdGeom, UsdLux

    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageUpAxis(stage, "Z")
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    stage.SetDefaultPrim(UsdGeom.Xform.Define(stage, "/World").GetPrim())

    def quad(name, z, s, up, double, albedo):
        m = UsdGeom.Mesh.Define(stage, f"/World/{name}")
        m.CreatePointsAttr([Gf.Vec3f(-s, -s, z), Gf.Vec3f(s, -s, z), Gf.Vec3f(s, s, z),
                            Gf.Vec3f(-s, s, z)])
        m.CreateFaceVertexCountsAttr([4])
        m.CreateFaceVertexIndicesAttr([0, 1, 2, 3] if up else [0, 3, 2, 1])
        m.CreateSubdivisionSchemeAttr("none")
        m.CreateDoubleSidedAttr(double)
        diffuse_material(stage, m.GetPrim(), [albedo] * 3, f"/World/Looks/{name}")

    quad("card", 1.0, 1.0, card_up, double, RHO_CARD)
    if floor:
        quad("floor", 0.0, 3.0, True, False, RHO_FLOOR)
    UsdLux.DomeLight.Define(stage, "/World/Sky").CreateIntensityAttr(1.0)
    if light_below:
        sun = UsdLux.DistantLight.Define(stage, "/World/Below")
        sun.CreateIntensityAttr(light_below)
        UsdGeom.Xformable(sun).AddRotateXOp().Set(180.0)     # shines towards +z
    stage.GetRootLayer().Save()
    return str(path)


def _sides(res, name):
    """(front, back) fields of one prim: values, stderr."""
    idx = [p.path for p in res.scene.prims].index(f"/World/{name}")
    out = []
    for part in (res.parts[0], res.back_parts[0] if res.back_parts else None):
        if part is None:
            out.append(None)
            continue
        m = res.scene.prim[part.elements.patch] == idx
        out.append((part.field.values[m, 0], part.field.stderr[m, 0]))
    return out


def _z(a, b):
    """z-score of the difference of two prims' mean values (0 for equal exact values)."""
    (va, sa), (vb, sb) = a, b
    se = np.hypot(np.sqrt((sa ** 2).sum()) / sa.size, np.sqrt((sb ** 2).sum()) / sb.size)
    d = np.abs(va.mean() - vb.mean())
    return d / se if se > 0 else (0.0 if d < 1e-6 else np.inf)


def test_a_double_sided_card_is_baked_on_both_sides(tmp_path):
    """The card's top sees the whole sky: B = rho pi L exactly (no noise: every bounce
    escapes). Its underside sees the floor; the written layer carries both sides with the
    same interpolation and length."""
    src = _card_stage(tmp_path / "card.usda")
    out = tmp_path / "card.radiosity.usda"
    res = usdrad.bake(src, str(out), level=2, samples=32, seed=1, progress=False)
    front, back = _sides(res, "card")
    np.testing.assert_allclose(front[0], RHO_CARD * np.pi, atol=1e-5)
    # the underside: lit by the floor only, which is dimmer than the sky
    assert 0 < back[0].mean() < RHO_CARD * np.pi * 0.8
    from pxr import Sdf

    layer = Sdf.Layer.FindOrOpen(str(out))
    spec = layer.GetPrimAtPath("/World/card")
    for name in ("primvars:radiosity:back", "primvars:radiosity:back:stderr"):
        attr = spec.attributes[name]
        assert attr.GetInfo("interpolation") == \
            spec.attributes["primvars:radiosity"].GetInfo("interpolation")
        assert len(attr.default) == len(spec.attributes["primvars:radiosity"].default)
    assert "primvars:radiosity:back" not in layer.GetPrimAtPath("/World/floor").attributes


def test_the_back_of_a_double_sided_card_reflects_like_its_front(tmp_path):
    """Mirror symmetry: flipping a double-sided card's winding changes nothing physical. The
    floor under it sees the card's back in one stage and its front in the other, and must
    get the same light (before the kernels reflected from backs it lost the card's share);
    the card's sides swap."""
    a = usdrad.bake(_card_stage(tmp_path / "up.usda", card_up=True), write=False, level=2,
                    samples=64, seed=2, progress=False)
    b = usdrad.bake(_card_stage(tmp_path / "down.usda", card_up=False), write=False, level=2,
                    samples=64, seed=3, progress=False)
    fa, fb = _sides(a, "floor")[0], _sides(b, "floor")[0]
    assert _z(fa, fb) < 4
    (ca_front, ca_back), (cb_front, cb_back) = _sides(a, "card"), _sides(b, "card")
    assert _z(ca_front, cb_back) < 4 and _z(ca_back, cb_front) < 4
    # what the floor sees of the card is its underside, whose light depends only on what
    # the underside sees: a single-sided card facing down gives the floor the same light
    c = usdrad.bake(_card_stage(tmp_path / "single.usda", card_up=False, double=False),
                    write=False, level=2, samples=64, seed=5, progress=False)
    assert not c.back_parts
    assert _z(fa, _sides(c, "floor")[0]) < 4


def test_a_thin_card_transmits_nothing(tmp_path):
    """A card alone in the sky: both sides see a full hemisphere, B = rho pi L. A light
    below shines on the underside only: the top does not change (exactly: it sees the sky
    and nothing else), the underside brightens by rho times the light's irradiance."""
    base = usdrad.bake(_card_stage(tmp_path / "a.usda", floor=False), write=False, level=1,
                       samples=64, seed=4, progress=False)
    lit = usdrad.bake(_card_stage(tmp_path / "b.usda", light_below=2000.0, floor=False),
                      write=False, level=1, samples=64, seed=4, progress=False)
    (f0, b0), (f1, b1) = _sides(base, "card"), _sides(lit, "card")
    np.testing.assert_allclose(f0[0], RHO_CARD * np.pi, atol=1e-5)
    np.testing.assert_allclose(b0[0], RHO_CARD * np.pi, atol=1e-5)
    np.testing.assert_allclose(f1[0], f0[0], atol=1e-5)        # top: exactly the sky
    sun = [light for light in lit.scene.lights if type(light).__name__ == "DistantLight"][0]
    # irradiance of a disk of angular radius a at normal incidence: L pi sin^2 a
    extra = RHO_CARD * sun.radiance[0] * np.pi * (1 - sun.cos_half ** 2)
    assert extra > 0.1
    assert np.all(np.abs(b1[0] - b0[0] - extra) <= 4.5 * b1[1] + 1e-9 * extra)


@pytest.mark.parametrize("compiled", [True, False])
def test_back_hits_agree_between_kernel_and_numpy(tmp_path, compiled):
    """The compiled end_vertex and the numpy reference treat back hits the same way: the
    same streams give the same estimates at points under the card."""
    from usdrad.usd.read import read_stage

    scene = read_stage(_card_stage(tmp_path / "k.usda"))
    eng = Engine.build(scene)
    floor = [p.path for p in scene.prims].index("/World/floor")
    el = mesh.uniform(scene, 2, np.flatnonzero(scene.prim == floor))
    pts = mesh.centroids(scene, el)
    x, n = pts.x[:, 0], pts.normal[:, 0]
    streams = np.arange(len(el), dtype=np.uint64) * np.uint64(7919) + np.uint64(11)
    got = (trace_paths_compiled if compiled else trace_paths_numpy)(
        eng, x, n, el.patch, streams)
    ref = trace_paths_numpy(eng, x, n, el.patch, streams)
    np.testing.assert_allclose(got, ref, rtol=1e-9, atol=1e-12)
    assert radiosity_at is not None


def test_render_shows_the_back_of_a_double_sided_card_from_behind(tmp_path):
    """Seen from above the card shows its top (rho pi L / pi), from below its underside."""
    from usdrad import bakelayer, render
    from usdrad.bakelayer import CameraView

    src = _card_stage(tmp_path / "c.usda", floor=False)
    out = tmp_path / "c.radiosity.usda"
    lit = _card_stage(tmp_path / "l.usda", light_below=2000.0, floor=False)
    out_lit = tmp_path / "l.radiosity.usda"
    usdrad.bake(src, str(out), level=1, samples=16, progress=False)
    res = usdrad.bake(lit, str(out_lit), level=1, samples=16, progress=False)
    front, back = _sides(res, "card")
    dm = render.from_layer(bakelayer.read_bake(str(out_lit)))
    for z, want in ((4.0, front[0].mean()), (-4.0, back[0].mean())):
        cam = CameraView(np.array([0.1, 0.2, z]), np.array([0, 0, -np.sign(z)]),
                         np.array([0, 1.0, 0]), 30.0)
        img = render.render_mesh(dm, cam, 48, 48)
        seen = img.radiance[img.alpha > 0][:, 0]
        assert seen.size > 200
        np.testing.assert_allclose(seen.mean(), want / np.pi, rtol=1e-4)
    assert back[0].mean() > 1.02 * front[0].mean()       # the two views differ
