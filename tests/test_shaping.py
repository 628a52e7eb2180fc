"""UsdLux ShapingAPI: cone, softness, focus and focus tint on Rect, Disk and Sphere lights."""

from __future__ import annotations

import math

import numpy as np
import pytest
from support.stages import square, write_stage

import usdrad
from usdrad import mesh
from usdrad.errors import UsdradError
from usdrad.trace.engine import Engine
from usdrad.trace.shaping import power_factor
from usdrad.usd import read as usdread

Z = 4.0
RHO = 0.5
CONE, SOFT, FOCUS, TINT = 30.0, 0.4, 3.0, (0.1, 0.3, 0.5)


def _shaped(kind="rect", cone=CONE, soft=SOFT, focus=FOCUS, tint=TINT, ies=None):
    from pxr import Gf, Sdf, UsdGeom, UsdLux

    def make(stage):
        if kind == "rect":
            lt = UsdLux.RectLight.Define(stage, "/World/lamp")
            lt.CreateWidthAttr(0.2)
            lt.CreateHeightAttr(0.2)
        elif kind == "disk":
            lt = UsdLux.DiskLight.Define(stage, "/World/lamp")
            lt.CreateRadiusAttr(0.1)
        else:
            lt = UsdLux.SphereLight.Define(stage, "/World/lamp")
            lt.CreateRadiusAttr(0.1)
        lt.CreateIntensityAttr(50.0)
        x = UsdGeom.Xformable(lt)
        x.AddTranslateOp().Set(Gf.Vec3d(0.3, 1.0, 0.0))
        x.AddRotateXOp().Set(-90.0)            # -Z turned down
        sh = UsdLux.ShapingAPI.Apply(lt.GetPrim())
        sh.CreateShapingConeAngleAttr(cone)
        sh.CreateShapingConeSoftnessAttr(soft)
        sh.CreateShapingFocusAttr(focus)
        sh.CreateShapingFocusTintAttr(Gf.Vec3f(*tint))
        if ies:
            sh.CreateShapingIesFileAttr(Sdf.AssetPath(ies))
    return make


def _stage(tmp_path, **kw):
    meshes = [dict(name="floor", faces=[square(0, 0, 0, 2.0)], albedo=(RHO,) * 3)]
    return write_stage(tmp_path / f"{kw.get('kind', 'rect')}.usda", meshes, [_shaped(**kw)])


def _factor(theta, focus_cos):
    """The UsdLux shaping factor (3,) per point: theta off the axis, cosine to the normal."""
    cut = math.radians(CONE)
    start = cut * (1 - SOFT)
    x = np.clip((theta - start) / (cut - start), 0, 1)
    cone = np.where(theta > cut, 0.0, np.where(theta > start, 1 - x * x * (3 - 2 * x), 1.0))
    f = np.abs(focus_cos) ** FOCUS
    tint = np.array(TINT)
    return cone[..., None] * (tint + f[..., None] * (1 - tint))


def _rect_irradiance(x, n, k=16):
    """Irradiance (m, 3) at floor points x (m, 3) from the shaped 0.2 x 0.2 RectLight at
    (0.3, 1, 0) facing down, by a k x k midpoint rule over the lamp."""
    g = (np.arange(k) + 0.5) / k * 0.2 - 0.1
    gx, gz = np.meshgrid(g, g, indexing="ij")
    y = np.stack([0.3 + gx.ravel(), np.ones(k * k), gz.ravel()], axis=1)       # (q, 3)
    d = y[None] - x[:, None]                                                    # (m, q, 3)
    r2 = np.sum(d * d, axis=2)
    w = d / np.sqrt(r2)[..., None]
    cos_x = np.clip(np.sum(w * n[:, None], axis=2), 0, None)
    cos_y = np.clip(w[..., 1], 0, None)                 # the lamp's normal is -Y: -(-w_y)
    s = _factor(np.arccos(np.clip(cos_y, -1, 1)), cos_y)
    dA = 0.04 / (k * k)
    return 50.0 * np.sum(s * (cos_x * cos_y / r2)[..., None], axis=1) * dA


def _element_means(r, fn, order=4):
    s, el = r.scene, r.elements
    qp, qw, tp, tw = mesh.quadrature(order)
    pts = mesh.evaluate(s, el, np.broadcast_to(qp, (len(el),) + qp.shape).copy())
    vals = fn(pts.x.reshape(-1, 3), pts.normal.reshape(-1, 3)).reshape(pts.jac.shape + (3,))
    w = pts.jac * qw[None]
    return (vals * w[..., None]).sum(1) / w.sum(1)[:, None]


def test_cone_shaped_rect_light_matches_the_integral_of_its_shaped_radiance(tmp_path):
    r = usdrad.bake(_stage(tmp_path), write=False, level=3, samples=256, seed=5, progress=False)
    ref = RHO * _element_means(r, _rect_irradiance)
    assert ref[:, 0].max() > 0 and np.any(ref[:, 0] == 0)   # both lit and cut-off elements
    for c in (0, 2):                                         # tint differs per channel
        v, e = r.field.values[:, c], r.field.stderr[:, c]
        lit = ref[:, c] > 0
        assert np.all(v[~lit] <= Z * e[~lit] + 1e-12)
        # an element whose lit sliver no sample found: its light must be negligible
        unseen = lit & (e == 0)
        assert np.all(ref[unseen, c] < 1e-3 * ref[:, c].max())
        lit &= e > 0
        z = (v[lit] - ref[lit, c]) / e[lit]
        assert np.max(np.abs(z)) < Z, np.max(np.abs(z))
        assert abs(np.sum(v - ref[:, c])) < Z * np.sqrt(np.sum(e**2))


def test_power_factor_is_exact_for_cones_and_focus():
    c = math.radians(30.0)
    hard = np.array([c, c, 0.0, 0, 0, 0, 0, 0, -1])
    np.testing.assert_allclose(power_factor(hard, False), math.sin(c) ** 2, rtol=1e-6)
    np.testing.assert_allclose(power_factor(hard, True), (1 - math.cos(c)) / 2, rtol=1e-6)
    focus = np.array([math.pi / 2, math.pi / 2, 3.0, 0.5, 0.5, 0.5, 0, 0, -1])
    np.testing.assert_allclose(power_factor(focus, False), 0.5 + 0.5 * 2 / 5, rtol=1e-6)


def test_emitter_selection_uses_the_shaped_power(tmp_path):
    s = usdread.read_stage(_stage(tmp_path, soft=0.0, focus=0.0))
    (lt,) = s.lights
    assert lt.shaping is not None
    np.testing.assert_allclose(lt.shaping[6:9], [0, -1, 0], atol=1e-12)
    s.lights.append(type(lt)("/World/plain", lt.center + 1, lt.axis_u, lt.axis_v, lt.normal,
                             lt.radiance))
    em = Engine.build(s).emitters
    np.testing.assert_allclose(em.prob[0] / em.prob[1], math.sin(math.radians(CONE)) ** 2,
                               rtol=1e-6)


@pytest.mark.parametrize("kind", ["rect", "disk", "sphere"])
def test_shaped_lights_agree_between_kernels_and_numpy_reference(tmp_path, kind, monkeypatch):
    path = _stage(tmp_path, kind=kind)
    kw = dict(write=False, level=1, samples=16, seed=6, progress=False)
    a = usdrad.bake(path, **kw)
    monkeypatch.setenv("USDRAD_NO_JIT", "1")
    b = usdrad.bake(path, **kw)
    np.testing.assert_allclose(a.field.values, b.field.values, rtol=1e-9, atol=1e-12)
    assert a.field.values.max() > 0


def test_shaped_sphere_light_is_dark_outside_its_cone(tmp_path):
    # a hard 30 degree cone 1 above the floor: nothing lands farther than tan 30 ~ 0.58 out
    r = usdrad.bake(_stage(tmp_path, kind="sphere", soft=0.0, focus=0.0), write=False,
                    level=3, samples=16, seed=7, progress=False)
    c = mesh.element_centroids(r.scene, r.elements) if hasattr(mesh, "element_centroids") \
        else None
    if c is None:
        pts = mesh.evaluate(r.scene, r.elements, np.full((len(r.elements), 1, 2), 0.5))
        c = pts.x[:, 0]
    far = np.hypot(c[:, 0] - 0.3, c[:, 2]) > 0.58 + 0.25 + 0.1   # element half-diagonal, radius
    assert np.any(far) and np.all(r.field.values[far] == 0)
    assert r.field.values[~far].max() > 0


VERT = np.arange(0, 100, 10.0)                        # 0 (nadir) .. 90 degrees
CANDELA = np.array([100, 98, 90, 75, 55, 35, 18, 7, 2, 0.0])


def write_ies(path, vert=VERT, cd=CANDELA, tilt="NONE"):
    """A type C, rotationally symmetric LM-63 file (one horizontal angle)."""
    lines = ["IESNA:LM-63-2002", "[TEST] usdrad", "[MANUFAC] none", f"TILT={tilt}"]
    if tilt == "INCLUDE":
        lines += ["1", "2", "0 90", "1 1"]
    lines += [f"1 1000 1 {vert.size} 1 1 2 0.1 0.1 0", "1 1 50",
              " ".join(f"{v:g}" for v in vert), "0", " ".join(f"{c:g}" for c in cd)]
    path.write_text("\n".join(lines) + "\n")
    return str(path)


def _ies_irradiance(scale):
    def fn(x, n, k=16):
        g = (np.arange(k) + 0.5) / k * 0.2 - 0.1
        gx, gz = np.meshgrid(g, g, indexing="ij")
        y = np.stack([0.3 + gx.ravel(), np.ones(k * k), gz.ravel()], axis=1)
        d = y[None] - x[:, None]
        r2 = np.sum(d * d, axis=2)
        w = d / np.sqrt(r2)[..., None]
        cos_x = np.clip(np.sum(w * n[:, None], axis=2), 0, None)
        cos_y = np.clip(w[..., 1], 0, None)
        t = np.degrees(np.arccos(np.clip(cos_y, -1, 1)))
        t = t / scale if scale > 0 else t
        prof = np.where(t <= 180, np.interp(t, VERT, CANDELA, right=0.0), 0.0)
        return 50.0 * np.sum((prof * cos_x * cos_y / r2)[..., None], axis=1) * (0.04 / (k * k)) \
            * np.ones(3)
    return fn


@pytest.mark.parametrize("scale,tilt", [(0.0, "NONE"), (0.5, "INCLUDE")])
def test_ies_rect_light_matches_the_integral_of_its_profile(tmp_path, scale, tilt):
    from pxr import Sdf, UsdLux

    ies = write_ies(tmp_path / "spot.ies", tilt=tilt)

    def lamp(stage):
        _shaped(cone=90.0, soft=0.0, focus=0.0, tint=(0, 0, 0))(stage)
        sh = UsdLux.ShapingAPI(stage.GetPrimAtPath("/World/lamp"))
        sh.CreateShapingIesFileAttr(Sdf.AssetPath(ies))
        sh.CreateShapingIesAngleScaleAttr(scale)

    path = write_stage(tmp_path / "ies.usda", [dict(name="floor", faces=[square(0, 0, 0, 2.0)],
                                                    albedo=(RHO,) * 3)], [lamp])
    (lt,) = usdread.read_stage(path).lights
    assert lt.ies is not None and lt.ies[0, 0] == 100 and lt.ies[45, 17] == pytest.approx(
        np.interp(45, VERT, CANDELA))
    r = usdrad.bake(path, write=False, level=3, samples=256, seed=8, progress=False)
    ref = RHO * _element_means(r, _ies_irradiance(scale))
    v, e = r.field.values[:, 0], r.field.stderr[:, 0]
    lit = (ref[:, 0] > 0) & (e > 0)
    assert lit.sum() > 10
    assert np.all(ref[(ref[:, 0] > 0) & (e == 0), 0] < 1e-3 * ref[:, 0].max())
    assert np.max(np.abs((v[lit] - ref[lit, 0]) / e[lit])) < Z
    assert abs(np.sum(v - ref[:, 0])) < Z * np.sqrt(np.sum(e**2))


def test_ies_power_factor_and_normalize(tmp_path):
    from usdrad.usd.ies import read_ies
    ies = write_ies(tmp_path / "spot.ies")
    grid = read_ies(ies, "spot.ies", False, "/l")
    row = np.zeros(13)
    row[0] = row[1] = math.pi
    t = np.radians(np.arange(0, 90.0, 0.01) + 0.005)
    exact = 2 * np.sum(np.interp(np.degrees(t), VERT, CANDELA) * np.cos(t) * np.sin(t)) \
        * np.radians(0.01)
    np.testing.assert_allclose(power_factor(row, False, grid), exact, rtol=1e-3)
    norm = read_ies(ies, "spot.ies", True, "/l")
    t = np.radians(np.arange(181.0))
    w = np.sin(t)
    assert np.sum(norm[:, 0] * w) / np.sum(w) == pytest.approx(1.0, rel=1e-9)


def test_unreadable_ies_is_one_error_and_shoot_refuses_shaping(tmp_path):
    path = _stage(tmp_path, ies="lamp.ies")
    with pytest.raises(UsdradError, match="/World/lamp.*lamp.ies"):
        usdread.read_stage(path)
    bad = tmp_path / "bad.ies"
    bad.write_text("IESNA:LM-63-2002\nno tilt here\n")
    with pytest.raises(UsdradError, match="/World/lamp.*TILT"):
        usdread.read_stage(_stage(tmp_path, kind="disk", ies=str(bad)))
    with pytest.raises(UsdradError, match="ShapingAPI"):
        usdrad.bake(_stage(tmp_path, kind="sphere"), write=False, level=1, samples=16, seed=1,
                    progress=False, method="shoot")
