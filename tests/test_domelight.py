"""Textured DomeLights: latlong orientation, the light's transform, poleAxis, importance
sampling against a DistantLight, and clear errors for textures usdrad cannot read."""

from __future__ import annotations

import math

import numpy as np
import OpenImageIO as oiio
import pytest
from support.stages import prim_means as means
from support.stages import square, write_stage

import usdrad
from usdrad.errors import UsdradError
from usdrad.scene import DomeLight
from usdrad.usd import read as usdread

Z = 4.0
RHO = 0.5


def write_image(path, pix: np.ndarray, fmt=oiio.FLOAT) -> str:
    """Write ``pix`` (H, W, 3) with OpenImageIO (EXR, HDR or PNG by the name)."""
    h, w = pix.shape[:2]
    out = oiio.ImageOutput.create(str(path))
    assert out is not None, oiio.geterror()
    assert out.open(str(path), oiio.ImageSpec(w, h, 3, fmt))
    assert out.write_image(np.ascontiguousarray(pix, np.float32))
    out.close()
    return str(path)


def latlong(h: int, fn) -> np.ndarray:
    """A 2h x h map whose texel (i, j) is ``fn(theta, phi)`` at its centre (theta from the
    pole, phi the longitude: column 0 is +pi)."""
    w = 2 * h
    theta = (np.arange(h) + 0.5) * math.pi / h
    phi = math.pi - (np.arange(w) + 0.5) * 2 * math.pi / w
    t, p = np.meshgrid(theta, phi, indexing="ij")
    v = np.asarray(fn(t, p), np.float64)
    return np.repeat(v[..., None], 3, axis=2) if v.ndim == 2 else v


# three unit quads far apart (each sees the others under ~1e-4 sr): up, sideways (+X), down
FACES = {"up": square(0, 0, 0, 1.0, "y"), "side": square(100, 0, 0, 1.0, "x"),
         "down": square(0, 0, 100, 1.0, "y", flip=True), "west": square(-100, 0, 0, 1.0, "x", flip=True),
         "north": square(0, 0, -100, 1.0, "z")}


def dome_stage(tmp_path, image_path, name="s.usda", rotate=None, kind="DomeLight", pole=None,
               up="Y", intensity=1.0, exposure=0.0, color=(1.0, 1.0, 1.0), fmt=None,
               faces=("up", "side", "down"), extra=()):
    from pxr import Gf, Sdf, UsdGeom, UsdLux

    def dome(stage):
        cls = UsdLux.DomeLight_1 if kind == "DomeLight_1" else UsdLux.DomeLight
        lt = cls.Define(stage, "/World/sky")
        lt.CreateTextureFileAttr(Sdf.AssetPath(image_path))
        if fmt:
            lt.CreateTextureFormatAttr(fmt)
        if pole:
            lt.CreatePoleAxisAttr(pole)
        lt.CreateIntensityAttr(intensity)
        lt.CreateExposureAttr(exposure)
        lt.CreateColorAttr(Gf.Vec3f(*color))
        if rotate is not None:
            UsdGeom.Xformable(lt).AddRotateXYZOp().Set(Gf.Vec3f(*rotate))

    meshes = [dict(name=f, faces=[FACES[f]], albedo=(RHO, RHO, RHO)) for f in faces]
    return write_stage(tmp_path / name, meshes, [dome, *extra], up=up)



def check(got, exact, rel=0.05):
    for name, ref in exact.items():
        v, e = got[name]
        if ref == 0:
            assert abs(v) <= 1e-12, (name, v)
        else:
            assert e > 0 and abs(v - ref) < Z * e, (name, v, ref, e)
            assert e < rel * ref, (name, e)


@pytest.fixture(scope="module")
def upper(tmp_path_factory):
    """An EXR bright (L = 2) over its upper hemisphere (rows above the equator) only."""
    d = tmp_path_factory.mktemp("dome")
    return write_image(d / "upper.exr", latlong(32, lambda t, p: np.where(t < math.pi / 2, 2.0,
                                                                           0.0)))


def test_upper_hemisphere_dome_lights_up_sideways_and_down(tmp_path, upper):
    r = usdrad.bake(dome_stage(tmp_path, upper), write=False, level=1, samples=256, seed=3,
                    progress=False)
    check(means(r, ("up", "side", "down")),
          {"up": RHO * math.pi * 2, "side": RHO * math.pi * 2 / 2, "down": 0.0})


def test_rotated_dome_rotates_the_sky(tmp_path, upper):
    # rotateZ 90: the pole +Y turns to -X, so the west-facing quad sees all of it
    path = dome_stage(tmp_path, upper, rotate=(0, 0, 90), faces=("up", "side", "west"))
    (lt,) = usdread.read_stage(path).lights
    np.testing.assert_allclose(np.array([0.0, 1.0, 0.0]) @ lt.frame, [-1, 0, 0], atol=1e-12)
    r = usdrad.bake(path, write=False, level=1, samples=256, seed=4, progress=False)
    check(means(r, ("up", "side", "west")),
          {"west": RHO * math.pi * 2, "up": RHO * math.pi * 2 / 2, "side": 0.0})


def test_longitude_half_pi_is_plus_x_and_zero_is_plus_z(tmp_path):
    # bright where sin(phi) > 0 (the map's left half): the +X half-space
    img = write_image(tmp_path / "east.hdr", latlong(16, lambda t, p: np.where(np.sin(p) > 0,
                                                                                1.0, 0.0)))
    r = usdrad.bake(dome_stage(tmp_path, img, faces=("side", "west", "up")), write=False,
                    level=1, samples=256, seed=5, progress=False)
    check(means(r, ("side", "west", "up")),
          {"side": RHO * math.pi, "west": 0.0, "up": RHO * math.pi / 2})
    # bright where cos(phi) > 0: the +Z half-space lights a quad facing +Z fully
    img = write_image(tmp_path / "front.exr", latlong(16, lambda t, p: np.where(np.cos(p) > 0,
                                                                                 1.0, 0.0)))
    path = dome_stage(tmp_path, img, name="z.usda", faces=("north", "up"))
    r = usdrad.bake(path, write=False, level=1, samples=256, seed=6, progress=False)
    check(means(r, ("north", "up")), {"north": RHO * math.pi, "up": RHO * math.pi / 2})


def test_intensity_exposure_color_scale_the_map(tmp_path, upper):
    path = dome_stage(tmp_path, upper, intensity=3.0, exposure=-1.0, color=(1.0, 0.5, 0.25))
    (lt,) = usdread.read_stage(path).lights
    assert isinstance(lt, DomeLight) and lt.textured
    np.testing.assert_allclose(lt.image[0, 0], 2.0 * 1.5 * np.array([1, .5, .25]), rtol=1e-6)
    np.testing.assert_allclose(lt.image[-1, 0], 0.0)
    np.testing.assert_allclose(lt.radiance, 1.5 * np.array([1, .5, .25]))


def test_pole_axis_z_turns_the_pole_to_z(tmp_path, upper):
    path = dome_stage(tmp_path, upper, kind="DomeLight_1", pole="Z", faces=("north", "up"))
    (lt,) = usdread.read_stage(path).lights
    np.testing.assert_allclose(np.array([0.0, 1.0, 0.0]) @ lt.frame, [0, 0, 1], atol=1e-12)
    r = usdrad.bake(path, write=False, level=1, samples=256, seed=7, progress=False)
    # the quad facing -Z ("north" here faces +Z: square(.., "z") has a +Z front)
    check(means(r, ("north", "up")), {"north": RHO * math.pi * 2, "up": RHO * math.pi})
    # poleAxis "scene" follows a Z-up stage; "Y" keeps +Y
    s = usdread.read_stage(dome_stage(tmp_path, upper, name="a.usda", kind="DomeLight_1",
                                      up="Z"))
    np.testing.assert_allclose(np.array([0.0, 1.0, 0.0]) @ s.lights[0].frame, [0, 0, 1],
                               atol=1e-12)
    s = usdread.read_stage(dome_stage(tmp_path, upper, name="b.usda", kind="DomeLight_1",
                                      up="Z", pole="Y"))
    np.testing.assert_allclose(np.array([0.0, 1.0, 0.0]) @ s.lights[0].frame, [0, 1, 0],
                               atol=1e-12)


def _sun_map(h, rows, cols, sun, sky):
    img = np.full((h, 2 * h, 3), sky)
    img[rows[0]:rows[1], cols[0]:cols[1]] = sun
    return img


def test_hdri_sun_matches_a_distant_light_with_as_little_noise(tmp_path):
    """A 2 x 2-texel sun (0.7 degrees a texel) over a dim sky against a DistantLight of the
    sun's power and solid angle in the patch's centre direction under a constant dome of the
    sky's radiance:
    the same floor radiosity within 4 sigma (plus the difference of the two exact integrals,
    ~1e-5), with a standard error at most twice the DistantLight's."""
    from pxr import UsdGeom, UsdLux

    h, sun, sky = 256, 2.0e4, 0.05
    rows, cols = (80, 82), (255, 257)       # theta around 81 pi / 256, longitude around 0
    img = write_image(tmp_path / "sun.exr", _sun_map(h, rows, cols, sun, sky))
    w = 2 * h
    e0 = np.cos(np.arange(h + 1) * math.pi / h)
    dphi = 2 * math.pi / w
    solid = (e0[rows[0]] - e0[rows[1]]) * dphi * 2                   # the patch's solid angle
    s2 = np.sin(np.arange(h + 1) * math.pi / h) ** 2
    # int cos(theta) dw over the patch (exact: an upward normal sees cos theta)
    sun_cos = (s2[rows[1]] - s2[rows[0]]) / 2 * dphi * 2
    exact_dome = RHO * (math.pi * sky + (sun - sky) * sun_cos)
    theta_c = 81 * math.pi / h
    # a disc of the patch's solid angle (about 1.45 degrees across)
    a = math.acos(1 - solid / (2 * math.pi))
    angle = math.degrees(2 * a)
    omega = 2 * math.pi * (1 - math.cos(a))
    l_dist = (sun - sky) * solid / omega
    exact_dist = RHO * (math.pi * sky + l_dist * math.pi * math.sin(a) ** 2 * math.cos(theta_c))
    assert exact_dist == pytest.approx(exact_dome, rel=1e-4)

    def distant(stage):
        lt = UsdLux.DistantLight.Define(stage, "/World/sun")
        lt.CreateIntensityAttr(l_dist)
        lt.CreateAngleAttr(angle)
        UsdGeom.Xformable(lt).AddRotateXOp().Set(math.degrees(theta_c) - 90.0)
        d = UsdLux.DomeLight.Define(stage, "/World/sky")
        d.CreateIntensityAttr(sky)

    p_dist = write_stage(tmp_path / "dist.usda", [dict(name="up", faces=[FACES["up"]],
                                                       albedo=(RHO,) * 3)], [distant])
    lts = usdread.read_stage(p_dist).lights
    np.testing.assert_allclose(lts[0].to_light, [0, math.cos(theta_c), math.sin(theta_c)],
                               atol=1e-9)
    kw = dict(write=False, level=1, samples=64, seed=9, progress=False)
    rd = means(usdrad.bake(dome_stage(tmp_path, img, faces=("up",)), **kw), ("up",))["up"]
    rl = means(usdrad.bake(p_dist, **kw), ("up",))["up"]
    assert abs(rd[0] - exact_dome) < Z * rd[1]
    assert abs(rl[0] - exact_dist) < Z * rl[1]
    assert abs(rd[0] - rl[0]) < Z * math.hypot(rd[1], rl[1]) + abs(exact_dome - exact_dist)
    assert rd[1] < 2 * rl[1], (rd[1], rl[1])


@pytest.mark.parametrize("method", ["shoot", "gather", "galerkin", "auto"])
def test_every_method_agrees_on_a_textured_dome(tmp_path, upper, method):
    # one quad (particles start on a disc around the scene: far-apart quads catch few)
    path = dome_stage(tmp_path, upper, rotate=(0, 0, 45), faces=("up",))
    r = usdrad.bake(path, write=False, level=1, samples=256, seed=11, progress=False,
                    method=method)
    # tilted 45 degrees: the quad sees the bright cap over (1 + cos 45) / 2 of its cosine
    check(means(r, ("up",)), {"up": RHO * math.pi * 2 * (1 + math.cos(math.pi / 4)) / 2},
          rel=0.1 if method == "shoot" else 0.05)


def test_numpy_reference_matches_the_kernels(tmp_path, upper, monkeypatch):
    path = dome_stage(tmp_path, upper, rotate=(20, 30, 40))
    a = usdrad.bake(path, write=False, level=1, samples=16, seed=12, progress=False)
    monkeypatch.setenv("USDRAD_NO_JIT", "1")
    b = usdrad.bake(path, write=False, level=1, samples=16, seed=12, progress=False)
    np.testing.assert_allclose(a.field.values, b.field.values, rtol=1e-9, atol=1e-12)


def test_png_dome_is_read_as_srgb(tmp_path):
    img = write_image(tmp_path / "grey.png", np.full((8, 16, 3), 0.5), oiio.UINT8)
    (lt,) = usdread.read_stage(dome_stage(tmp_path, img)).lights
    v = 128 / 255
    np.testing.assert_allclose(lt.image, ((v + 0.055) / 1.055) ** 2.4, rtol=1e-5)


@pytest.mark.parametrize("case", ["missing", "garbage", "format", "shape"])
def test_unreadable_or_unsupported_texture_is_one_error_naming_light_and_file(tmp_path, case,
                                                                              upper):
    img, fmt = upper, None
    if case == "missing":
        img = str(tmp_path / "nowhere.exr")
    elif case == "garbage":
        img = str(tmp_path / "bad.exr")
        (tmp_path / "bad.exr").write_bytes(b"not an image")
    elif case == "format":
        fmt = "mirroredBall"
    else:
        img = write_image(tmp_path / "square.exr", np.ones((8, 8, 3)))
    path = dome_stage(tmp_path, img, fmt=fmt)
    with pytest.raises(UsdradError) as e:
        usdread.read_stage(path)
    msg = str(e.value)
    assert "/World/sky" in msg and "DomeLight" in msg
    assert (fmt or img.rsplit("/", 1)[-1]) in msg or "mirroredBall" in msg


def test_big_map_is_averaged_down_keeping_its_power(tmp_path):
    from usdrad.trace.dome import DomeMap
    from usdrad.usd.domelight import MAX_MAP, shrink_map

    rng = np.random.default_rng(2)
    img = rng.random((48, 96, 3)) ** 8
    small = shrink_map(img, 20, 36)                  # uneven bins on both axes
    assert small.shape == (20, 36, 3)
    lt = DomeLight("/d", np.ones(3), img, np.eye(3))
    ls = DomeLight("/d", np.ones(3), small, np.eye(3))
    np.testing.assert_allclose(DomeMap(ls).integral, DomeMap(lt).integral, rtol=1e-12)
    big = write_image(tmp_path / "big.exr", np.ones((MAX_MAP[0] + 8, 2 * MAX_MAP[0] + 16, 3)))
    s = usdread.read_stage(dome_stage(tmp_path, big))
    assert s.lights[0].image.shape == (MAX_MAP[0], MAX_MAP[1], 3)
    np.testing.assert_allclose(s.lights[0].image, 1.0, rtol=1e-9)
    assert any("/World/sky" in w and "averaged down" in w for w in s.warnings)


def test_two_textured_domes_are_refused_naming_both(tmp_path, upper):
    from pxr import Sdf, UsdLux

    def second(stage):
        d = UsdLux.DomeLight.Define(stage, "/World/sky2")
        d.CreateTextureFileAttr(Sdf.AssetPath(upper))

    path = dome_stage(tmp_path, upper, extra=(second,))
    with pytest.raises(UsdradError, match="/World/sky.*/World/sky2"):
        usdrad.bake(path, write=False, level=1, samples=4, progress=False)
