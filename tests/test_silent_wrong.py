"""Silently wrong results: each of these once gave exit 0 and a plausible bake, picture or
report that was wrong. Scenes of any size float32 can hold bake the same radiosity (the
unit of length does not matter to it) or are refused naming their extent; lights with no
power are treated like an emissive colour of 0; NaN is never recorded; bad flags are
refused; render and inspect say when a bake holds NaN or broken topology."""

from __future__ import annotations

import json
import os
import re
import shutil
import warnings

import numpy as np
import pytest
from support.hostile import FAST, FLOOR, GEO, LAMP, good_stage, main, one_error, snapshot, write
from support.stages import STAGES, square, write_image, write_stage

import usdrad
from usdrad import bakelayer


def _scaled(d, scale):
    shutil.copy(os.path.join(STAGES, "cornell_box.usda"), os.path.join(d, "cornell_box.usda"))
    return write(os.path.join(d, f"scaled_{scale:g}.usda"), f"""#usda 1.0
(
    defaultPrim = "S"
    metersPerUnit = 1
    upAxis = "Y"
)
def Xform "S" (
    prepend references = @cornell_box.usda@
)
{{
    double3 xformOp:scale = ({scale!r}, {scale!r}, {scale!r})
    uniform token[] xformOpOrder = ["xformOp:scale"]
}}
""")


def _bake_values(path):
    r = usdrad.bake(path, write=False, level=1, samples=16, seed=3, progress=False)
    return r.field.values, r.field.stderr


@pytest.fixture(scope="module")
def unit_box(tmp_path_factory):
    return _bake_values(_scaled(str(tmp_path_factory.mktemp("unit")), 1.0))


@pytest.mark.parametrize("scale", [1e20, 1e30, 1e-20, 1e-30])
def test_scaled_scenes_bake_the_same_radiosity(tmp_path, unit_box, scale):
    """z-test of the scene-wide mean and per element against the unit-size box (radiosity
    has no unit of length)."""
    v1, s1 = unit_box
    v, s = _bake_values(_scaled(str(tmp_path), scale))
    assert v.shape == v1.shape and np.all(np.isfinite(v))
    se = np.sqrt(s**2 + s1**2)
    lit = se > 0
    z = (v - v1)[lit] / se[lit]
    assert np.sqrt(np.mean(z**2)) < 1.5, np.sqrt(np.mean(z**2))
    mean_se = np.sqrt(np.sum(se**2)) / se.size
    assert abs(np.mean(v - v1)) < 4 * mean_se + 1e-9
    assert np.all(np.abs(v - v1)[~lit] < 1e-6 * np.abs(v1).max())   # exact ones stay exact


def test_a_scene_beyond_what_can_be_traced_is_refused_naming_its_extent(tmp_path, capfd):
    src = _scaled(str(tmp_path), 1e70)
    rc, lines = main(capfd, ["bake", src, "-o", tmp_path / "out.usda", *FAST])
    one_error(rc, lines, re.escape(src) + r": scene extent [\d.e+]+ \(from .* to .*\) lies "
              r"outside what usdrad can trace")


# ------------------------------------------------------------------- lights without power

def _lit_by(d, light):
    return write(os.path.join(d, "lit.usda"), GEO.replace(
        '    def DomeLight "sky"\n    {\n    }\n', light))


ZERO = [
    ("intensity 0", 'def RectLight "L" {\n float inputs:intensity = 0\n }\n'),
    ("0 x 0 rect, normalize", 'def RectLight "L" {\n float inputs:width = 0\n float '
     'inputs:height = 0\n bool inputs:normalize = 1\n }\n'),
    ("radius-0 sphere", 'def SphereLight "L" {\n float inputs:radius = 0\n }\n'),
    ("exposure -2000", 'def DomeLight "L" {\n float inputs:exposure = -2000\n }\n'),
]


@pytest.mark.parametrize("name,light", ZERO, ids=[z[0] for z in ZERO])
def test_lights_without_power_are_no_emitters(tmp_path, capfd, name, light):
    src = _lit_by(str(tmp_path), light)
    with warnings.catch_warnings():
        warnings.simplefilter("error")            # no numpy RuntimeWarning either
        rc, lines = main(capfd, ["bake", src, "-o", tmp_path / "out.usda", *FAST])
    one_error(rc, lines, re.escape(src) + r": no emitters: .*\(1 light emit nothing, e\.g\. "
              r"/World/L\)")


def test_a_light_without_power_beside_one_with_power_is_named(tmp_path, capfd):
    src = _lit_by(str(tmp_path), 'def RectLight "L" {\n float inputs:intensity = 0\n }\n'
                  '    def DomeLight "sky" {\n }\n')
    rc, lines = main(capfd, ["bake", src, "-o", tmp_path / "out.usda", *FAST])
    assert rc == 0, lines
    assert f"usdrad: warning: {src}:/World/L: RectLight emits nothing (zero intensity, " \
        "colour, exposure or size); skipped" in lines


def test_nan_is_never_recorded(tmp_path, capfd):
    """Nothing baked is lit (a distant light shining on the floor's back): every value is 0
    and the mean relative stderr has no value; it is left out, not written as nan."""
    src = _lit_by(str(tmp_path), 'def DistantLight "sun" {\n float3 xformOp:rotateXYZ = '
                  '(90, 0, 0)\n uniform token[] xformOpOrder = ["xformOp:rotateXYZ"]\n }\n')
    out = tmp_path / "out.usda"
    rc, lines = main(capfd, ["bake", src, "-o", out, *FAST])
    assert rc == 0, lines
    assert "mean relative stderr n/a" in lines[-1]
    text = out.read_text()
    assert not re.search(r"\bnan\b|\binf\b", text, re.I)
    s = bakelayer.read_settings(str(out))
    assert "meanRelativeStderr" not in s and np.all(np.isfinite(
        [v for v in s.values() if isinstance(v, float)]))
    rc, lines = main(capfd, ["inspect", out, "--json"])
    assert rc == 0


@pytest.mark.parametrize("flag,value", [("--time", "nan"), ("--time", "inf"),
                                        ("--threads", "-1"), ("--tolerance", "-1"),
                                        ("--tolerance", "nan"), ("--max-elements", "0"),
                                        ("--max-elements", "-5"),
                                        ("--max-samples-factor", "0"),
                                        ("--max-samples-factor", "-1")])
def test_bad_flag_values_are_refused(tmp_path, capfd, flag, value):
    src = good_stage(str(tmp_path))
    before = snapshot(tmp_path)
    adaptive = ["--adaptive"] if flag in ("--tolerance", "--max-elements",
                                         "--max-samples-factor") else []
    rc, lines = main(capfd, ["bake", src, "-o", tmp_path / "out.usda", *FAST, *adaptive,
                             flag, value])
    one_error(rc, lines, "^usdrad: error: " + re.escape(flag) + " must be ")
    assert snapshot(tmp_path) == before


# ------------------------------------------------------------------- broken bakes, drawn

def _broken_bake(d, capfd, how):
    from pxr import Sdf, Vt

    src = good_stage(d)
    bake = os.path.join(d, "out.usda")
    assert main(capfd, ["bake", src, "-o", bake, "--level", "1", "--samples", "2", "-q"])[0] == 0
    layer = Sdf.Layer.FindOrOpen(bake)
    if how == "nan":
        attr = layer.GetAttributeAtPath("/World/floor.primvars:radiosity")
        vals = np.array(attr.default, np.float32)
        vals[:2] = np.nan
        attr.default = Vt.Vec3fArray.FromNumpy(vals)
    else:
        attr = layer.GetAttributeAtPath("/World/floor.faceVertexCounts")
        attr.default = Vt.IntArray(list(attr.default)[:-1])
    layer.Save()
    return src, bake


@pytest.mark.parametrize("how,pattern", [
    ("nan", r"/World/floor: 2 of 4 primvars:radiosity values are NaN or infinite"),
    ("topology", r"/World/floor: faceVertexCounts sum to \d+ but there are \d+ "
     r"faceVertexIndices; not drawn")])
def test_render_and_inspect_say_when_a_bake_is_broken(tmp_path, capfd, how, pattern):
    src, bake = _broken_bake(str(tmp_path), capfd, how)
    rc, lines = main(capfd, ["render", src, bake, "-o", tmp_path / "r.png", "--width", "32"])
    assert rc == 0, lines
    assert any(ln.startswith("usdrad: warning: ") and re.search(pattern, ln) for ln in lines), \
        lines
    capfd.readouterr()
    from usdrad import cli

    assert cli.main(["inspect", bake, "--json"]) == 0
    info = json.loads(capfd.readouterr().out)
    floor = next(p for p in info["prims"] if p["path"] == "/World/floor")
    assert floor["problems"], floor
    assert cli.main(["inspect", bake]) == 0
    assert "WARNING    /World/floor: " in capfd.readouterr().out


# ------------------------------------------------------------------ float32's range

def _with_big_quad(d, name, faces, scale=None):
    """The floor under the lamp (:func:`good_stage`) plus a quad ``/World/big`` (its
    ``faces``, optionally scaled)."""
    from pxr import Gf, Usd, UsdGeom

    path = write_stage(os.path.join(d, f"{name}.usda"),
                       [FLOOR, LAMP, {"name": "big", "faces": faces, "albedo": (0.5,) * 3}])
    if scale is not None:
        st = Usd.Stage.Open(path)
        UsdGeom.Xformable(st.GetPrimAtPath("/World/big")).AddScaleOp(
            UsdGeom.XformOp.PrecisionDouble).Set(Gf.Vec3d(*scale))
        st.GetRootLayer().Save()
    return path


def _floor_values(path):
    r = usdrad.bake(path, write=False, level=1, samples=32, seed=3, progress=False)
    prim = r.scene.prim[r.elements.patch]
    floor = [i for i, p in enumerate(r.scene.prims) if p.path == "/World/floor"][0]
    return r.field.values[prim == floor][:, 0], r.field.stderr[prim == floor][:, 0]


BELOW = [square(0, -3, 0, 1, "y")]     # under the floor: hidden from it and from the lamp


def test_a_thin_huge_quad_leaves_the_rest_of_the_scene_as_it_was(tmp_path):
    """A quad scaled (1e6, 1, 1e-6) below the floor once made the whole scene black (its
    1e6 extent set a ray offset larger than the room)."""
    ref, ref_se = _floor_values(_with_big_quad(str(tmp_path), "ref", BELOW))
    v, se = _floor_values(_with_big_quad(str(tmp_path), "thin", BELOW, (1e6, 1, 1e-6)))
    assert np.all(ref > 0.1)
    z = (v - ref) / np.hypot(se, ref_se)
    assert np.max(np.abs(z)) < 4, (v, ref)


@pytest.mark.parametrize("scale", [1e30, 3e38])
def test_a_quad_that_dwarfs_the_scene_beyond_float32_is_refused_naming_a_prim(
        tmp_path, capfd, scale):
    """Scaled 1e30 or 3e38, the quad once made every value 0 with exit 0."""
    src = _with_big_quad(str(tmp_path), f"s{scale:g}", BELOW, (scale,) * 3)
    rc, lines = main(capfd, ["bake", src, "-o", tmp_path / "out.usda", *FAST])
    one_error(rc, lines, re.escape(src) + r":/World/(floor|lamp): is [\d.e+-]+ of the "
              r"scene's extent \(/World/big is [\d.e+]+ times its size\): float32 tracing "
              r"cannot resolve it")
    assert not os.path.exists(tmp_path / "out.usda")


def test_a_valid_quad_with_a_corner_at_3e38_is_not_called_degenerate(tmp_path, capfd):
    """It once was skipped as "degenerate" and the floor under it baked as if it were
    absent; it is a valid face (float64 holds it), so the bake is refused for what float32
    tracing cannot resolve, naming a prim, and says nothing of degenerate faces."""
    src = _with_big_quad(str(tmp_path), "corner", [[(-0.5, 0.5, 0.5), (0.5, 0.5, 0.5),
                                                    (3e38, 0.5, -3e38), (-0.5, 0.5, -0.5)]])
    from usdrad.usd import read as usdread

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        scene = usdread.read_stage(src)
    assert [p.path for p in scene.prims] == ["/World/floor", "/World/lamp", "/World/big"]
    rc, lines = main(capfd, ["bake", src, "-o", tmp_path / "out.usda", *FAST])
    one_error(rc, lines, r":/World/(floor|lamp): is [\d.e+-]+ of the scene's extent")
    assert not any("degenerate" in ln for ln in lines)


# ------------------------------------------------------------------ radiance overflow

_LAMP_QUAD = [(-0.5, 1.0, -0.5), (0.5, 1.0, -0.5), (0.5, 1.0, 0.5), (-0.5, 1.0, 0.5)]


def _hot_emission(d, how):
    if how == "emissiveColor":
        return write_stage(os.path.join(d, "e.usda"), [FLOOR, dict(LAMP, emission=(3e38,) * 3)])
    if how == "texture":
        write_image(os.path.join(d, "hot.exr"), np.full((2, 2, 3), 3e38, np.float32), bits=32)
        return write_stage(os.path.join(d, "t.usda"), [FLOOR, dict(
            name="lamp", faces=[_LAMP_QUAD], albedo=(0, 0, 0), emission=(1, 1, 1),
            st=[(0, 1), (1, 1), (1, 0), (0, 0)],
            textures={"emissiveColor": dict(file="hot.exr", sourceColorSpace="raw")})])
    return _lit_by(d, 'def RectLight "lamp" {\n float inputs:intensity = 5\n float '
                   'inputs:exposure = 512\n double3 xformOp:translate = (0, 1, 0)\n float3 '
                   'xformOp:rotateXYZ = (-90, 0, 0)\n uniform token[] xformOpOrder = '
                   '["xformOp:translate", "xformOp:rotateXYZ"]\n }\n')


@pytest.mark.parametrize("how,what", [
    ("emissiveColor", r":/World/lamp: its emission"),
    ("texture", r":/World/lamp: emission texture /World/Looks/m1\.emissiveColor \(hot\.exr\)"),
    ("exposure", r":/World/lamp: RectLight radiance 6\.7e\+154")])
def test_emission_beyond_float32_is_refused_not_written_as_inf(tmp_path, capfd, how, what):
    """emissiveColor 3e38, an emission texture of 3e38 and a RectLight of intensity 5 at
    exposure 512 (the largest accepted) once wrote ``inf`` into the bake, with numpy's
    overflow warnings on stderr."""
    src = _hot_emission(str(tmp_path), how)
    out = tmp_path / "out.usda"
    with warnings.catch_warnings():
        warnings.simplefilter("error")            # no numpy RuntimeWarning either
        rc, lines = main(capfd, ["bake", src, "-o", out, *FAST])
    one_error(rc, lines, re.escape(src) + what + r".* gives a radiosity of [\d.e+]+, beyond "
              r"what the bake's float32 primvars hold")
    assert not out.exists()


# ------------------------------------------------------------------ texture coordinates

def _textured_floor(d, tex, st=((0, 0), (1, 0), (1, 1), (0, 1))):
    write_image(os.path.join(d, "grad.png"), np.linspace(0, 1, 12).reshape(2, 2, 3))
    return write_stage(os.path.join(d, "tex.usda"), [
        dict(FLOOR, st=list(st), textures={"diffuseColor": dict(file="grad.png", **tex)}),
        LAMP])


@pytest.mark.parametrize("key,value,shown", [("scale", (float("nan"), 1.0), r"\(nan, 1\)"),
                                             ("rotation", float("inf"), r"\(inf\)"),
                                             ("translation", (0.0, float("-inf")),
                                              r"\(0, -inf\)")])
def test_a_non_finite_st_transform_is_refused_naming_the_shader(tmp_path, capfd, key, value,
                                                                shown):
    """A UsdTransform2d scale of NaN once baked the floor black with no warning (NaN st
    values are refused), a rotation of inf raised ``ValueError: math domain error``."""
    xf = {"scale": (1.0, 1.0), "rotation": 0.0, "translation": (0.0, 0.0), key: value}
    src = _textured_floor(str(tmp_path), dict(transform=(xf["rotation"], xf["scale"],
                                                         xf["translation"])))
    rc, lines = main(capfd, ["bake", src, "-o", tmp_path / "out.usda", *FAST])
    one_error(rc, lines, re.escape(src) + r":/World/floor: /World/Looks/m0/diffuseColorTransform"
              rf": UsdTransform2d inputs:{key} {shown} is not finite")


def test_st_in_a_missing_udim_tile_warns_and_reads_the_fallback(tmp_path, capfd):
    """Tiles 1001 and 1003 exist, the floor's st lies in 1002: it once baked black with no
    warning."""
    write_image(tmp_path / "t.1001.png", np.full((2, 2, 3), 0.2))
    write_image(tmp_path / "t.1003.png", np.full((2, 2, 3), 0.6))
    st = [(1, 0), (2, 0), (2, 1), (1, 1)]
    src = write_stage(tmp_path / "udim.usda", [
        dict(FLOOR, st=st, textures={"diffuseColor": dict(
            file="t.<UDIM>.png", sourceColorSpace="raw", fallback=(0.3, 0.3, 0.3, 1))}),
        LAMP])
    rc, lines = main(capfd, ["bake", src, "-o", tmp_path / "out.usda", *FAST])
    assert rc == 0, lines
    warned = [ln for ln in lines if "UDIM tile" in ln]
    assert warned == [f"usdrad: warning: {src}:/World/floor: /World/Looks/m0.diffuseColor "
                      "reads UDIM tile 1002, which the set lacks (it has 1001, 1003); using "
                      "the texture's fallback (0.3, 0.3, 0.3, 1) there"], lines
    from usdrad.usd import read as usdread

    scene = usdread.read_stage(src)
    got = scene.textures.lookup(np.array([scene.texture[0, 0]]), np.array([[1.5, 0.5]]))
    np.testing.assert_allclose(got, [[0.3, 0.3, 0.3]], atol=1e-6)
