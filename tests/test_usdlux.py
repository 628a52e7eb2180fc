"""UsdLux radiance conversions and light frames."""

from __future__ import annotations

import math

import numpy as np
import pytest
from support.stages import STAGES, square, write_stage

from usdrad.color import LUMA, blackbody_rgb
from usdrad.scene import RectLight
from usdrad.usd import read as usdread
from usdrad.usd.lux_lights import usdlux_radiance


def test_radiance_is_intensity_exposure_color():
    r = usdlux_radiance(3.0, 2.0, (0.5, 1.0, 0.25), normalize=False, area=7.0)
    np.testing.assert_allclose(r, 3.0 * 4.0 * np.array([0.5, 1.0, 0.25]))


def test_normalize_divides_by_area_and_diffuse_scales():
    r = usdlux_radiance(3.0, 0.0, (1, 1, 1), normalize=True, area=0.25, diffuse=0.5)
    np.testing.assert_allclose(r, 3.0 / 0.25 * 0.5)


def test_blackbody_has_unit_luminance_and_warms_with_low_temperature():
    for k in (2000, 4000, 6500, 10000):
        assert LUMA @ blackbody_rgb(k) == pytest.approx(1.0)
    warm, d65, cool = blackbody_rgb(2500), blackbody_rgb(6500), blackbody_rgb(12000)
    assert warm[0] > warm[2] * 3
    assert cool[2] > cool[0]
    assert np.ptp(d65) < 0.15  # about white near 6500 K


def _rect_stage(tmp_path, mpu, size, normalize):
    from pxr import Gf, UsdGeom, UsdLux

    def rect(stage):
        lt = UsdLux.RectLight.Define(stage, "/World/rect")
        lt.CreateWidthAttr(2 * size)
        lt.CreateHeightAttr(size)
        lt.CreateIntensityAttr(10.0)
        lt.CreateNormalizeAttr(normalize)
        x = UsdGeom.Xformable(lt)
        x.AddTranslateOp().Set(Gf.Vec3d(0, size, 0))
        x.AddRotateXOp().Set(-90.0)
        x.AddScaleOp().Set(Gf.Vec3f(1.0, 3.0, 1.0))

    return write_stage(tmp_path / f"r{mpu}.usda",
                       [dict(name="floor", faces=[square(0, 0, 0, size)], albedo=(.5, .5, .5))],
                       [rect], mpu=mpu)


def test_rect_light_frame_follows_transform(tmp_path):
    s = usdread.read_stage(_rect_stage(tmp_path, 1.0, 1.0, False))
    (lt,) = s.lights
    assert isinstance(lt, RectLight)
    np.testing.assert_allclose(lt.normal, [0, -1, 0], atol=1e-12)  # local -Z turned down
    np.testing.assert_allclose(lt.center, [0, 1, 0], atol=1e-12)
    assert lt.area == pytest.approx(2.0 * 3.0)  # width 2, height 1 scaled by 3
    np.testing.assert_allclose(lt.radiance, 10.0)


def test_normalize_uses_square_metres_when_units_are_authored(tmp_path):
    m = usdread.read_stage(_rect_stage(tmp_path, 1.0, 1.0, True)).lights[0]
    cm = usdread.read_stage(_rect_stage(tmp_path, 0.01, 100.0, True)).lights[0]
    np.testing.assert_allclose(m.radiance, 10.0 / 6.0)
    np.testing.assert_allclose(cm.radiance, m.radiance, rtol=1e-9)


def test_cornell_rect_light_points_down_with_the_lamp_radiance():
    s = usdread.read_stage(f"{STAGES}/cornell_box_rectlight.usda")
    (lt,) = s.lights
    np.testing.assert_allclose(lt.normal, [0, -1, 0], atol=1e-9)
    np.testing.assert_allclose(lt.radiance, [18.387, 13.9873, 6.75357], rtol=1e-5)
    assert lt.area == pytest.approx(130 * 105, rel=1e-6)
    assert math.isclose(s.emission.max(), 0.0)
