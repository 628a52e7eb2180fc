"""What downstream tools see: typed bundled stages, the compose step (API, CLI, bake
--compose), inspect and render of a wrapper, and the preview variant for every basis.
Bakes are tiny (level <= 1, a few samples)."""

from __future__ import annotations

import glob
import hashlib
import os
import re
import shutil

import numpy as np
import pytest
from support.stages import STAGES, square, write_stage

import usdrad
from usdrad import UsdradError, bakeinfo, bakelayer, cli
from usdrad.render import render_files
from usdrad.writer import preview, wrapper

CORNELL = os.path.join(STAGES, "cornell_box.usda")
FAST = dict(level=0, samples=2, seed=1, progress=False)


def _sha(path):
    return hashlib.sha256(open(path, "rb").read()).hexdigest()


# ----------------------------------------------------------------------------- stages

def untyped_groups(path: str) -> list[str]:
    """Typeless prims (classes and overs included) that have a transformable child."""
    from pxr import Usd, UsdGeom

    stage = Usd.Stage.Open(path)
    return [f"{p.GetPath()} ({', '.join(c.GetName() for c in p.GetChildren() if c.IsA(UsdGeom.Xformable))})"
            for p in Usd.PrimRange.Stage(stage, Usd.PrimAllPrimsPredicate)
            if not p.GetTypeName() and any(c.IsA(UsdGeom.Xformable) for c in p.GetChildren())]


def test_bundled_stages_type_every_prim_above_a_transformable_one():
    """An untyped ``def "Geom"`` makes Blender import its meshes unparented, without unit or
    up-axis conversion: every grouping prim of the bundled stages is an Xform or a Scope."""
    stages = sorted(glob.glob(os.path.join(STAGES, "*.usda")))
    assert len(stages) >= 10
    bad = {os.path.basename(s): untyped_groups(s) for s in stages}
    assert not any(bad.values()), bad


def test_untyped_group_is_found(tmp_path):
    from pxr import Sdf, Usd, UsdGeom

    stage = Usd.Stage.CreateNew(str(tmp_path / "bad.usda"))
    UsdGeom.Mesh.Define(stage, "/World/Geom/m")        # Define leaves /World and /World/Geom typeless
    UsdGeom.Xform.Define(stage, "/World")
    stage.GetRootLayer().Save()
    assert untyped_groups(str(tmp_path / "bad.usda")) == ["/World/Geom (m)"]
    stage.GetPrimAtPath("/World/Geom").SetTypeName("Xform")
    stage.GetRootLayer().Save()
    assert untyped_groups(str(tmp_path / "bad.usda")) == []
    assert Sdf.Layer.FindOrOpen(str(tmp_path / "bad.usda"))


# ----------------------------------------------------------------------------- compose

@pytest.fixture(scope="module")
def cornell(tmp_path_factory):
    """A copy of the Cornell box with time metadata, baked with --preview."""
    from pxr import Sdf

    d = tmp_path_factory.mktemp("compose")
    src = d / "cornell_box.usda"
    shutil.copy(CORNELL, src)
    layer = Sdf.Layer.FindOrOpen(str(src))
    for key, value in (("startTimeCode", 1.0), ("endTimeCode", 48.0),
                       ("timeCodesPerSecond", 24.0), ("framesPerSecond", 24.0)):
        layer.pseudoRoot.SetInfo(key, value)
    layer.Save()
    bake = d / "cornell_box.radiosity.usda"
    usdrad.bake(str(src), str(bake), preview=True, **FAST)
    return d, src, bake


def test_wrapper_carries_the_source_stage_metadata(cornell, tmp_path):
    from pxr import Sdf, Usd, UsdGeom

    d, src, bake = cornell
    before = _sha(src), _sha(bake)
    w = wrapper.write_wrapper(str(bake), str(d / "scene.usda"))
    assert (_sha(src), _sha(bake)) == before
    layer = Sdf.Layer.FindOrOpen(w.path)
    assert list(layer.subLayerPaths) == ["./cornell_box.radiosity.usda", "./cornell_box.usda"]
    assert layer.defaultPrim == "World"
    expect = dict(metersPerUnit=0.001, upAxis="Y", startTimeCode=1.0, endTimeCode=48.0,
                  timeCodesPerSecond=24.0, framesPerSecond=24.0)
    for key, value in expect.items():
        assert layer.pseudoRoot.GetInfo(key) == value, key
    assert w.metadata == dict(expect, defaultPrim="World") and w.missing == [] and not w.preview
    stage = Usd.Stage.Open(w.path)
    assert UsdGeom.GetStageMetersPerUnit(stage) == 0.001
    assert (stage.GetStartTimeCode(), stage.GetEndTimeCode()) == (1.0, 48.0)
    # the bug it fixes: a wrapper with only the sublayers has USD's fallback units
    bare = Sdf.Layer.CreateAnonymous("bare.usda")
    bare.subLayerPaths = [str(bake), str(src)]
    assert UsdGeom.GetStageMetersPerUnit(Usd.Stage.Open(bare)) == pytest.approx(0.01)
    # the three files move together (relative sublayers)
    moved = tmp_path / "moved"
    moved.mkdir()
    for f in (src, bake, w.path):
        shutil.copy(f, moved)
    a = bakelayer.read_bake(str(moved / "scene.usda"))
    b = bakelayer.read_bake(str(bake), str(src))
    assert a.source == str(moved / "cornell_box.usda")
    assert [p.path for p in a.baked] == [p.path for p in b.baked]
    for p, q in zip(a.baked, b.baked):
        np.testing.assert_array_equal(p.radiosity, q.radiosity)
        np.testing.assert_array_equal(p.points, q.points)


def test_wrapper_selects_the_preview_variant_when_asked(cornell):
    from pxr import Usd, UsdShade

    d, src, bake = cornell
    for ask in (False, True):
        w = wrapper.write_wrapper(str(bake), str(d / f"p{ask}.usda"), preview=ask)
        assert w.preview is ask
        stage = Usd.Stage.Open(w.path)
        sel = stage.GetPrimAtPath("/World").GetVariantSets().GetVariantSelection(
            preview.VARIANT_SET)
        assert sel == (preview.VARIANT_ON if ask else preview.VARIANT_OFF)
        mat = UsdShade.MaterialBindingAPI(stage.GetPrimAtPath("/World/Geom/floor")) \
            .ComputeBoundMaterial()[0]
        assert (str(mat.GetPath()) == "/World/UsdradPreview/Radiosity") is ask
    # rewritten in place within one process: read as it is now, not as first opened
    for ask in (True, False, True):
        assert wrapper.write_wrapper(str(bake), str(d / "same.usda"), preview=ask).preview is ask
        assert wrapper.read_wrapper(str(d / "same.usda")).preview is ask
    plain = d / "plain.radiosity.usda"
    usdrad.bake(str(src), str(plain), **FAST)
    with pytest.raises(UsdradError, match="no preview variant: bake it with --preview"):
        wrapper.write_wrapper(str(plain), str(d / "x.usda"), preview=True)
    assert not os.path.exists(d / "x.usda")


def _one_line_error(argv, capsys, *, match):
    assert cli.main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and match in err, err
    return err


def test_compose_command_refuses_bad_input_in_one_line(cornell, tmp_path, capsys):
    d, src, bake = cornell
    before = _sha(src), _sha(bake)
    cases = [
        (["compose", str(tmp_path / "none.usda")], "none.usda: no such file"),
        (["compose", str(src)], "not a usdrad bake layer"),
        (["compose", str(bake), "-o", str(bake)], "the wrapper would overwrite"),
        (["compose", str(bake), "-o", str(src)], "the wrapper would overwrite"),
        (["compose", str(bake), "-o", str(tmp_path / "w.txt")], "must end in .usda"),
        (["compose", str(bake), "-o", str(tmp_path / "nodir" / "w.usda")],
         "output directory does not exist"),
        (["compose", str(bake), str(tmp_path / "gone.usda"), "-o", str(tmp_path / "w.usda")],
         "gone.usda: no such file"),
    ]
    for argv, match in cases:
        _one_line_error(argv, capsys, match=match)
    # a bake whose recorded source has gone
    lone = tmp_path / "lone"
    lone.mkdir()
    s2 = lone / "s.usda"
    shutil.copy(src, s2)
    usdrad.bake(str(s2), str(lone / "b.usda"), **FAST)
    os.unlink(s2)
    _one_line_error(["compose", str(lone / "b.usda")], capsys,
                    match="s.usda does not exist; pass it")
    assert (_sha(src), _sha(bake)) == before
    assert not [f for f in os.listdir(tmp_path) if f.endswith(".usda")]
    # and the good case, with the default name
    assert cli.main(["compose", str(bake)]) == 0
    assert "wrote" in capsys.readouterr().err
    assert os.path.exists(d / "cornell_box.baked.usda")


def test_bake_compose_writes_the_wrapper_and_checks_first(tmp_path, capsys):
    src = tmp_path / "cornell_box.usda"
    shutil.copy(CORNELL, src)
    out, wrap = tmp_path / "b.usda", tmp_path / "w.usda"
    assert cli.main(["bake", str(src), "-o", str(out), "--level", "0", "--samples", "2",
                     "--compose", str(wrap), "--compose-preview"]) == 0
    err = capsys.readouterr().err
    assert f"wrote {wrap}" in err and "preview variant selected" in err
    w = wrapper.read_wrapper(str(wrap))
    assert w.preview and w.bake == str(out) and w.source == str(src)
    # refused before any baking: nothing written
    for argv, match in ((["--compose", str(tmp_path / "w.txt")], "--compose must name a .usda"),
                        (["--compose", str(tmp_path / "c.usda")], "would overwrite"),
                        (["--compose", str(src)], "would overwrite"),
                        (["--compose", str(tmp_path / "no" / "w.usda")], "does not exist")):
        _one_line_error(["bake", str(src), "-o", str(tmp_path / "c.usda"), "--level", "0",
                         "--samples", "2", *argv], capsys, match=match)
        assert not os.path.exists(tmp_path / "c.usda")
    with pytest.raises(UsdradError, match="needs --compose PATH and --preview"):
        usdrad.BakeSettings(compose="w.usda", compose_preview=True)
    with pytest.raises(UsdradError, match="it needs write=True"):
        usdrad.bake(str(src), compose=str(wrap), write=False, **FAST)


@pytest.mark.slow
def test_inspect_and_render_take_the_wrapper(cornell, tmp_path):
    from pxr import Sdf

    d, src, bake = cornell
    w = wrapper.write_wrapper(str(bake), str(tmp_path / "w.usda"), str(src), preview=True)
    info = bakeinfo.inspect_bake(w.path)
    assert info.path == str(bake) and info.wrapper.path == w.path
    report = bakeinfo.format_report(info)
    assert f"wrapper    {w.path} (metersPerUnit 0.001, upAxis Y" in report
    assert "preview selected" in report and "WARNING" not in report
    # the README's old recipe: sublayers only
    hand = Sdf.Layer.CreateNew(str(tmp_path / "hand.usda"))
    hand.subLayerPaths = [str(bake), str(src)]
    hand.Save()
    info = bakeinfo.inspect_bake(str(tmp_path / "hand.usda"))
    assert "metersPerUnit is 0.01 (USD's fallback), the source's is 0.001" in info.wrapper.missing
    assert "defaultPrim is unset, the source's is World" in info.wrapper.missing
    assert "WARNING: metersPerUnit is 0.01" in bakeinfo.format_report(info)
    assert bakeinfo.to_json(info)["wrapper"]["missing"] == info.wrapper.missing
    assert wrapper.read_wrapper(str(bake)) is None and wrapper.read_wrapper(str(src)) is None
    # render: the wrapper alone is stage and bake
    pic = render_files(w.path, [], str(tmp_path / "w.png"), exr=False, width=32)
    ref = render_files(str(src), [str(bake)], str(tmp_path / "b.png"), exr=False, width=32)
    np.testing.assert_array_equal(pic.images[0].radiance, ref.images[0].radiance)


# ----------------------------------------------------------------------------- preview

def _box(tmp_path, display_color=False):
    """A floor and a wall under an emissive square; optionally the wall's albedo is a
    displayColor instead of a material."""
    from pxr import Gf, Sdf, Usd, UsdGeom, Vt

    path = write_stage(tmp_path / "box.usda", [
        {"name": "floor", "faces": [square(0, 0, 0, 2)], "albedo": (0.6, 0.6, 0.6)},
        {"name": "wall", "faces": [square(0, 1, -1, 2, axis="z")], "albedo": (0.5, 0.3, 0.2)},
        {"name": "lamp", "faces": [square(0, 1.5, 0, 0.5, flip=True)], "albedo": (0, 0, 0),
         "emission": (5, 5, 5)}])
    if display_color:
        layer = Sdf.Layer.FindOrOpen(path)
        stage = Usd.Stage.Open(layer)
        wall = stage.GetPrimAtPath("/World/wall")
        wall.RemoveProperty("material:binding")
        UsdGeom.PrimvarsAPI(wall).CreatePrimvar(
            "displayColor", Sdf.ValueTypeNames.Color3fArray, UsdGeom.Tokens.constant).Set(
            Vt.Vec3fArray([Gf.Vec3f(0.5, 0.3, 0.2)]))
        layer.Save()
    return path


@pytest.mark.parametrize("basis,interp", [("constant", "uniform"), ("bilinear", "vertex"),
                                          ("legendre:1", "faceVarying")])
def test_preview_shows_radiance_for_every_basis(tmp_path, basis, interp):
    from pxr import Usd, UsdGeom, UsdShade, UsdValidation

    src = _box(tmp_path)
    res = usdrad.bake(src, str(tmp_path / "b.usda"), basis=basis, level=1, samples=4, seed=0,
                      preview=True, compose=str(tmp_path / "w.usda"), compose_preview=True,
                      progress=False)
    assert res.wrapper.preview
    stage = Usd.Stage.Open(str(tmp_path / "w.usda"))
    for name in ("floor", "wall", "lamp"):
        prim = stage.GetPrimAtPath(f"/World/{name}")
        api = UsdGeom.PrimvarsAPI(prim)
        rad, radiance, dc = (api.GetPrimvar(n) for n in ("radiosity", preview.RADIANCE_PRIMVAR,
                                                          "displayColor"))
        assert rad.GetInterpolation() == radiance.GetInterpolation() == interp
        b = np.asarray(rad.Get(), float)
        np.testing.assert_allclose(np.asarray(radiance.Get(), float), b / np.pi, rtol=1e-6)
        counts = np.asarray(UsdGeom.Mesh(prim).GetFaceVertexCountsAttr().Get())
        if interp == "uniform":    # per face corner: a colour attribute for Blender
            assert dc.GetInterpolation() == "faceVarying"
            np.testing.assert_allclose(np.asarray(dc.Get(), float),
                                       np.repeat(b, counts, 0) / np.pi, rtol=1e-6)
        else:
            assert dc.GetInterpolation() == interp
            np.testing.assert_allclose(np.asarray(dc.Get(), float), b / np.pi, rtol=1e-6)
        mat = UsdShade.MaterialBindingAPI(prim).ComputeBoundMaterial()[0]
        surf = mat.ComputeSurfaceSource()[0]
        assert surf.GetIdAttr().Get() == "UsdPreviewSurface"
        for key, (_, value) in preview.SURFACE_INPUTS.items():
            assert surf.GetInput(key).Get() == value, key
        reader = surf.GetInput("emissiveColor").GetConnectedSources()[0][0].source
        assert UsdShade.Shader(reader.GetPrim()).GetInput("varname").Get() == \
            preview.RADIANCE_PRIMVAR
    ctx = UsdValidation.ValidationContext(
        UsdValidation.ValidationRegistry().GetOrLoadAllValidators())
    assert [e.GetMessage() for e in ctx.Validate(stage)
            if e.GetType() == UsdValidation.ValidationErrorType.Error] == []


def test_preview_keeps_a_source_display_color_and_says_so(tmp_path):
    from pxr import Usd, UsdGeom

    src = _box(tmp_path, display_color=True)
    res = usdrad.bake(src, str(tmp_path / "b.usda"), preview=True, compose=str(tmp_path / "w.usda"),
                      compose_preview=True, **FAST)
    (line,) = [w for w in res.warnings if "displayColor" in w]
    assert line.startswith(f"{src}:/World/wall: the source authors primvars:displayColor")
    stage = Usd.Stage.Open(str(tmp_path / "w.usda"))
    wall = UsdGeom.PrimvarsAPI(stage.GetPrimAtPath("/World/wall"))
    # the source's own albedo stays (a variant cannot beat it); the radiance shows
    np.testing.assert_allclose(np.asarray(wall.GetPrimvar("displayColor").Get(), float),
                               [[0.5, 0.3, 0.2]], rtol=1e-6)
    assert wall.GetPrimvar(preview.RADIANCE_PRIMVAR).HasValue()
    floor = UsdGeom.PrimvarsAPI(stage.GetPrimAtPath("/World/floor"))
    np.testing.assert_allclose(np.asarray(floor.GetPrimvar("displayColor").Get(), float),
                               np.repeat(np.asarray(floor.GetPrimvar("radiosity").Get(), float),
                                         4, 0) / np.pi, rtol=1e-6)


def _textured_box(tmp_path):
    """The box with the floor's albedo from a 2 x 2 texture (sRGB PNG) through st."""
    import OpenImageIO as oiio
    from pxr import Sdf, Usd, UsdGeom, UsdShade, Vt

    src = _box(tmp_path)
    tex = tmp_path / "tex" / "albedo.png"
    tex.parent.mkdir()
    out = oiio.ImageOutput.create(str(tex))
    out.open(str(tex), oiio.ImageSpec(2, 2, 3, "uint8"))
    out.write_image(np.array([[[200, 100, 50], [50, 100, 200]],
                              [[100, 200, 50], [150, 150, 150]]], np.uint8))
    out.close()
    layer = Sdf.Layer.FindOrOpen(src)
    stage = Usd.Stage.Open(layer)
    floor = stage.GetPrimAtPath("/World/floor")
    UsdGeom.PrimvarsAPI(floor).CreatePrimvar(
        "uv", Sdf.ValueTypeNames.TexCoord2fArray, UsdGeom.Tokens.vertex).Set(
        Vt.Vec2fArray([(0, 0), (1, 0), (1, 1), (0, 1)]))
    mat = UsdShade.MaterialBindingAPI(floor).ComputeBoundMaterial()[0]
    surf = mat.ComputeSurfaceSource()[0]
    t = UsdShade.Shader.Define(stage, mat.GetPath().AppendChild("Albedo"))
    t.CreateIdAttr("UsdUVTexture")
    t.CreateInput("file", Sdf.ValueTypeNames.Asset).Set("./tex/albedo.png")
    t.CreateInput("sourceColorSpace", Sdf.ValueTypeNames.Token).Set("sRGB")
    t.CreateInput("scale", Sdf.ValueTypeNames.Float4).Set((0.5, 0.5, 0.5, 1))
    r = UsdShade.Shader.Define(stage, mat.GetPath().AppendChild("St"))
    r.CreateIdAttr("UsdPrimvarReader_float2")
    r.CreateInput("varname", Sdf.ValueTypeNames.String).Set("uv")
    t.CreateInput("st", Sdf.ValueTypeNames.Float2).ConnectToSource(
        r.CreateOutput("result", Sdf.ValueTypeNames.Float2))
    surf.GetInput("diffuseColor").ConnectToSource(
        t.CreateOutput("rgb", Sdf.ValueTypeNames.Float3))
    layer.Save()
    return src, str(tex)


def test_textured_variant_appears_with_irradiance_and_multiplies_the_texture(tmp_path):
    """A textured bake writes ``primvars:irradiance`` on its textured prim, and its preview
    gets the ``textured`` variant; given known irradiance values, the floor material of that
    variant multiplies the floor's texture (its file, st primvar, colour space, scale) by
    ``irradiance / pi`` in MaterialX and keeps the exact B / pi emission as its universal
    surface, while untextured prims show B / pi."""
    from pxr import Sdf, Usd, UsdGeom, UsdShade, UsdValidation, Vt

    src, tex = _textured_box(tmp_path)
    bake = tmp_path / "b.usda"
    usdrad.bake(src, str(bake), preview=True, **FAST)
    baked = Usd.Stage.Open(wrapper.write_wrapper(str(bake)).path)
    vset = baked.GetPrimAtPath("/World").GetVariantSets().GetVariantSet(preview.VARIANT_SET)
    assert vset.GetVariantNames() == [preview.VARIANT_OFF, preview.VARIANT_ON,
                                      preview.VARIANT_TEXTURED]
    assert UsdGeom.PrimvarsAPI(baked.GetPrimAtPath("/World/floor")).HasPrimvar("irradiance")
    assert not UsdGeom.PrimvarsAPI(baked.GetPrimAtPath("/World/wall")).HasPrimvar("irradiance")
    plain = tmp_path / "plain.usda"
    usdrad.bake(src, str(plain), **FAST)
    layer = Sdf.Layer.FindOrOpen(str(plain))
    irradiance = {}
    for path in ("/World/floor", "/World/wall"):
        spec = layer.GetPrimAtPath(path)
        n = len(spec.attributes["primvars:radiosity"].default)
        irradiance[path] = np.arange(3 * n, dtype=np.float32).reshape(n, 3) + 1
        attr = spec.attributes.get("primvars:irradiance") or \
            Sdf.AttributeSpec(spec, "primvars:irradiance", Sdf.ValueTypeNames.Color3fArray)
        attr.default = Vt.Vec3fArray.FromNumpy(irradiance[path])
        attr.SetInfo("interpolation", "uniform")
    stage = Usd.Stage.Open(Sdf.Layer.FindOrOpen(src), layer)
    roots = preview.author_preview(stage, layer, ["/World/floor", "/World/wall", "/World/lamp"])
    assert roots == ["/World"]
    stage.SetEditTarget(stage.GetSessionLayer())
    vset = stage.GetPrimAtPath("/World").GetVariantSets().GetVariantSet(preview.VARIANT_SET)
    assert vset.GetVariantNames() == [preview.VARIANT_OFF, preview.VARIANT_ON,
                                      preview.VARIANT_TEXTURED]
    vset.SetVariantSelection(preview.VARIANT_TEXTURED)

    def bound(path):
        return UsdShade.MaterialBindingAPI(stage.GetPrimAtPath(path)).ComputeBoundMaterial()[0]

    mat = bound("/World/floor")
    assert str(mat.GetPath()) == "/World/UsdradPreview/Textured0"
    # the wall has irradiance but no texture, the lamp neither: both show B / pi
    assert str(bound("/World/wall").GetPath()) == str(bound("/World/lamp").GetPath()) == \
        "/World/UsdradPreview/Radiosity"
    for path, irr in irradiance.items():
        pv = UsdGeom.PrimvarsAPI(stage.GetPrimAtPath(path)).GetPrimvar("usdradIrradiance")
        np.testing.assert_allclose(np.asarray(pv.Get(), float), irr / np.pi, rtol=1e-6)
    universal = mat.ComputeSurfaceSource()[0]
    assert universal.GetIdAttr().Get() == "UsdPreviewSurface"
    assert universal.GetInput("emissiveColor").GetConnectedSources()[0][0].source.GetPrim() \
        .GetAttribute("inputs:varname").Get() == preview.RADIANCE_PRIMVAR
    mtlx = mat.ComputeSurfaceSource("mtlx")[0]
    assert mtlx.GetIdAttr().Get() == "ND_UsdPreviewSurface_surfaceshader"
    for key, (_, value) in preview.SURFACE_INPUTS.items():
        assert mtlx.GetInput(key).Get() == value, key

    def upstream(shader, name):
        src_ = shader.GetInput(name).GetConnectedSources()[0][0].source
        return UsdShade.Shader(src_.GetPrim())

    add = upstream(mtlx, "emissiveColor")
    assert add.GetIdAttr().Get() == "ND_add_color3"
    assert tuple(add.GetInput("in2").Get()) == (0, 0, 0)         # the floor emits nothing
    mul = upstream(add, "in1")
    assert mul.GetIdAttr().Get() == "ND_multiply_color3"
    irr_node = upstream(mul, "in2")
    assert (irr_node.GetIdAttr().Get(), irr_node.GetInput("geomprop").Get()) == \
        ("ND_geompropvalue_color3", "usdradIrradiance")
    scaled = upstream(upstream(mul, "in1"), "in1")   # bias <- scale <- image
    assert upstream(mul, "in1").GetIdAttr().Get() == "ND_add_color3"
    assert tuple(scaled.GetInput("in2").Get()) == (0.5, 0.5, 0.5)
    image = upstream(scaled, "in1")
    assert image.GetIdAttr().Get() == "ND_image_color3"
    assert image.GetInput("file").Get().path == tex
    assert image.GetInput("file").GetAttr().GetColorSpace() == "srgb_texture"
    st = upstream(image, "texcoord")
    assert (st.GetIdAttr().Get(), st.GetInput("geomprop").Get()) == \
        ("ND_geompropvalue_vector2", "uv")
    # usd-core has no MaterialX plugin: its shader registry knows no ND_ node, and that is all
    # UsdValidation has to say
    ctx = UsdValidation.ValidationContext(
        UsdValidation.ValidationRegistry().GetOrLoadAllValidators())
    errors = [e.GetMessage() for e in ctx.Validate(stage)
              if e.GetType() == UsdValidation.ValidationErrorType.Error]
    assert errors and all(re.fullmatch(r"shaderId 'ND_\w+' specified on shader prim "
                                       r"</World/UsdradPreview/Textured0/Mtlx\w+> not found "
                                       r"in sdrRegistry\.", e) for e in errors), errors
