"""MaterialX documents referenced from USD, metals, white albedo and arcs to formats usd-core
cannot read (docs/materials.md)."""

from __future__ import annotations

import numpy as np
import pytest
from support.stages import square, write_image, write_stage

import usdrad
from usdrad.cli import main
from usdrad.errors import UsdradError
from usdrad.texture import BF_GAIN
from usdrad.usd.read import read_stage
from usdrad.usd.stage import composition_errors, open_stage

LAMP = [(-0.25, 1.0, 0.25), (0.25, 1.0, 0.25), (0.25, 1.0, -0.25), (-0.25, 1.0, -0.25)][::-1]
FLOOR_ST = [(0, 0), (1, 0), (1, 1), (0, 1)]

DOC = """<?xml version="1.0"?>
<materialx version="1.39" colorspace="lin_rec709">
  <nodegraph name="NG_floor">
    <image name="base_image" type="color3">
      <input name="file" type="filename" value="tex/grad.png" colorspace="srgb_texture" />
      <input name="uaddressmode" type="string" value="clamp" />
      <input name="vaddressmode" type="string" value="periodic" />
      <input name="texcoord" type="vector2" nodename="uv" />
    </image>
    <texcoord name="uv" type="vector2" />
    <multiply name="tint" type="color3">
      <input name="in1" type="color3" nodename="base_image" />
      <input name="in2" type="color3" value="0.5, 1.0, 0.25" />
    </multiply>
    <image name="rough" type="float">
      <input name="file" type="filename" value="tex/grad.png" />
    </image>
    <output name="base_color_out" type="color3" nodename="tint" />
    <output name="rough_out" type="float" nodename="rough" />
  </nodegraph>
  <standard_surface name="floor_surface" type="surfaceshader">
    <input name="base" type="float" value="0.8" />
    <input name="base_color" type="color3" nodegraph="NG_floor" output="base_color_out" />
    <input name="metalness" type="float" value="0.25" />
    <input name="specular_roughness" type="float" nodegraph="NG_floor" output="rough_out" />
  </standard_surface>
  <surfacematerial name="M_floor" type="material">
    <input name="surfaceshader" type="surfaceshader" nodename="floor_surface" />
  </surfacematerial>
  <standard_surface name="grey_surface" type="surfaceshader">
    <input name="base_color" type="color3" value="0.3, 0.4, 0.5" />
  </standard_surface>
  <surfacematerial name="M_grey" type="material">
    <input name="surfaceshader" type="surfaceshader" nodename="grey_surface" />
  </surfacematerial>
</materialx>
"""


def _gradient(path):
    h, w = 8, 16
    enc = np.zeros((h, w, 3))
    enc[..., 0] = 0.15 + 0.8 * ((np.arange(w) + 0.5) / w)[None, :]
    enc[..., 1] = 0.15 + 0.8 * (1 - (np.arange(h) + 0.5) / h)[:, None]
    enc[..., 2] = 0.5
    path.parent.mkdir(parents=True, exist_ok=True)
    write_image(path, enc)


def _base(tmp_path, name="scene.usda", albedo=(0.5, 0.5, 0.5)):
    """A floor (st 0..1) under an emissive lamp: the stage's path."""
    return write_stage(tmp_path / name, [
        dict(name="floor", faces=[square(0, 0, 0, 1.0)], albedo=albedo, st=FLOOR_ST),
        dict(name="lamp", faces=[LAMP], albedo=(0, 0, 0), emission=(2, 2, 2))])


def _mtlx_form(tmp_path):
    """The floor's material read from a .mtlx document (a reference in a sub-folder)."""
    from pxr import Usd, UsdShade

    (tmp_path / "look").mkdir()
    (tmp_path / "look" / "floor.mtlx").write_text(DOC)
    _gradient(tmp_path / "look" / "tex" / "grad.png")
    path = _base(tmp_path, "mtlx.usda")
    stage = Usd.Stage.Open(path)
    looks = stage.DefinePrim("/World/Materials", "Scope")
    looks.GetReferences().AddReference("look/floor.mtlx", "/MaterialX/Materials")
    floor = stage.GetPrimAtPath("/World/floor")
    UsdShade.MaterialBindingAPI(floor).GetDirectBindingRel().SetTargets(
        ["/World/Materials/M_floor"])
    stage.GetRootLayer().Save()
    return path


def _usd_form(tmp_path):
    """The same material authored as UsdShade prims in the stage itself."""
    from pxr import Gf, Sdf, Usd, UsdShade

    _gradient(tmp_path / "look" / "tex" / "grad.png")
    path = _base(tmp_path, "usd.usda")
    stage = Usd.Stage.Open(path)
    t = Sdf.ValueTypeNames
    mat = UsdShade.Material.Define(stage, "/World/Materials/M_floor")
    sh = UsdShade.Shader.Define(stage, "/World/Materials/M_floor/floor_surface")
    sh.CreateIdAttr("ND_standard_surface_surfaceshader")
    sh.CreateInput("base", t.Float).Set(0.8)
    sh.CreateInput("metalness", t.Float).Set(0.25)
    img = UsdShade.Shader.Define(stage, "/World/Materials/M_floor/img")
    img.CreateIdAttr("ND_image_color3")
    f = img.CreateInput("file", t.Asset)
    f.Set("look/tex/grad.png")
    f.GetAttr().SetColorSpace("srgb_texture")
    img.CreateInput("uaddressmode", t.String).Set("clamp")
    img.CreateInput("vaddressmode", t.String).Set("periodic")
    mul = UsdShade.Shader.Define(stage, "/World/Materials/M_floor/mul")
    mul.CreateIdAttr("ND_multiply_color3")
    mul.CreateInput("in1", t.Color3f).ConnectToSource(img.CreateOutput("out", t.Color3f))
    mul.CreateInput("in2", t.Color3f).Set(Gf.Vec3f(0.5, 1.0, 0.25))
    sh.CreateInput("base_color", t.Color3f).ConnectToSource(mul.CreateOutput("out", t.Color3f))
    mat.CreateSurfaceOutput("mtlx").ConnectToSource(sh.CreateOutput("out", t.Token))
    floor = stage.GetPrimAtPath("/World/floor")
    UsdShade.MaterialBindingAPI(floor).Bind(mat)
    stage.GetRootLayer().Save()
    return path


def test_a_mtlx_document_reads_as_the_same_material_authored_in_usd(tmp_path):
    """standard_surface <- nodegraph (image through a constant multiply) and a constant
    metalness, read from a .mtlx reference: the same material tables and the same bake as
    the network authored in USD."""
    a = read_stage(_mtlx_form(tmp_path))
    b = read_stage(_usd_form(tmp_path))
    assert a.textures is not None and b.textures is not None
    np.testing.assert_array_equal(a.albedo, b.albedo)
    np.testing.assert_array_equal(a.texture, b.texture)
    np.testing.assert_array_equal(a.textures.bind_i, b.textures.bind_i)
    np.testing.assert_array_equal(a.textures.bind_f, b.textures.bind_f)
    np.testing.assert_array_equal(a.textures.texels, b.textures.texels)
    # base x (1 - metalness) x the multiply's constant is the binding's gain
    bnd = a.texture[a.prim == 0][0, 0]
    np.testing.assert_allclose(a.textures.bind_f[bnd, BF_GAIN:BF_GAIN + 3],
                               0.8 * 0.75 * np.array([0.5, 1.0, 0.25]))
    ra = usdrad.bake(a.source, write=False, level=1, samples=16, progress=False)
    rb = usdrad.bake(b.source, write=False, level=1, samples=16, progress=False)
    np.testing.assert_array_equal(ra.field.values, rb.field.values)
    assert not [w for w in ra.warnings if "mtlx" in w or "USD" in w], ra.warnings


def test_a_mtlx_reference_composes_and_bakes_from_the_command_line(tmp_path, capsys):
    """No composition error, no raw USD line; the textured floor gets primvars:irradiance."""
    from pxr import Usd, UsdGeom

    path = _mtlx_form(tmp_path)
    assert composition_errors(open_stage(path), path) == []
    out = str(tmp_path / "out.radiosity.usda")
    assert main(["bake", path, "-o", out, "--samples", "4", "--level", "0"]) == 0
    err = capsys.readouterr().err
    assert "USD:" not in err and "error" not in err, err
    stage = Usd.Stage.Open(out)
    floor = stage.GetPrimAtPath("/World/floor")
    assert UsdGeom.PrimvarsAPI(floor).GetPrimvar("irradiance").HasValue()


def test_a_material_named_in_the_reference_is_the_referencing_prim(tmp_path):
    from pxr import Usd, UsdShade

    (tmp_path / "look").mkdir()
    (tmp_path / "look" / "floor.mtlx").write_text(DOC)
    _gradient(tmp_path / "look" / "tex" / "grad.png")
    path = _base(tmp_path)
    stage = Usd.Stage.Open(path)
    m = stage.DefinePrim("/World/grey")
    m.GetReferences().AddReference("look/floor.mtlx", "/MaterialX/Materials/M_grey")
    UsdShade.MaterialBindingAPI(stage.GetPrimAtPath("/World/floor")).GetDirectBindingRel() \
        .SetTargets(["/World/grey"])
    stage.GetRootLayer().Save()
    scene = read_stage(path)
    np.testing.assert_allclose(scene.albedo[scene.prim == 0][0], [0.3, 0.4, 0.5], rtol=1e-6)


def _preview(tmp_path, name, **inputs):
    """The floor's UsdPreviewSurface with extra inputs: the stage's path."""
    from pxr import Gf, Sdf, Usd, UsdShade

    path = _base(tmp_path, name)
    stage = Usd.Stage.Open(path)
    sh = UsdShade.Shader(stage.GetPrimAtPath("/World/Looks/m0/s"))
    for k, v in inputs.items():
        if isinstance(v, tuple):
            sh.CreateInput(k, Sdf.ValueTypeNames.Color3f).Set(Gf.Vec3f(*v))
        else:
            sh.CreateInput(k, Sdf.ValueTypeNames.Float).Set(float(v))
    stage.GetRootLayer().Save()
    return path


def test_metallic_one_has_no_diffuse_light_and_one_half_has_half(tmp_path):
    """Diffuse albedo (1 - metallic) x diffuseColor: B = 0 at metallic 1, half at 0.5 (the
    lamp reflects nothing, so B is the albedo times the same direct light estimate)."""
    kw = dict(write=False, level=1, samples=16, progress=False)
    b0 = usdrad.bake(_preview(tmp_path, "m0.usda", metallic=0.0), **kw)
    b5 = usdrad.bake(_preview(tmp_path, "m5.usda", metallic=0.5), **kw)
    b1 = usdrad.bake(_preview(tmp_path, "m1.usda", metallic=1.0), **kw)
    v0, v5, v1 = (np.asarray(r.field.values) for r in (b0, b5, b1))
    assert b1.scene.albedo[b1.scene.prim == 0].max() == 0.0
    np.testing.assert_allclose(b5.scene.albedo[b5.scene.prim == 0], 0.25)
    floor = b0.scene.prim[b0.elements.patch] == 0
    assert floor.any() and np.all(v0[floor] > 0)
    np.testing.assert_allclose(v5[floor], 0.5 * v0[floor], rtol=1e-9)
    assert np.all(v1[floor] == 0.0)
    np.testing.assert_array_equal(v1[~floor], v0[~floor])     # the lamp's own emission


def test_a_textured_metalness_multiplies_the_base_colour_texel_by_texel(tmp_path):
    """standard_surface base_color and metalness both from images (raw): the albedo texture
    is base x (1 - metalness) at every texel."""
    from pxr import Sdf, Usd, UsdShade

    rng = np.random.default_rng(3)
    base = rng.uniform(0.1, 0.9, (4, 8, 3))
    metal = (rng.uniform(0, 1, (4, 8, 1)) > 0.5) * np.ones((1, 1, 3))
    write_image(tmp_path / "base.png", base)
    write_image(tmp_path / "metal.png", metal)
    path = _base(tmp_path)
    stage = Usd.Stage.Open(path)
    t = Sdf.ValueTypeNames
    mat = UsdShade.Material.Define(stage, "/World/M")
    sh = UsdShade.Shader.Define(stage, "/World/M/s")
    sh.CreateIdAttr("ND_standard_surface_surfaceshader")
    for name, file, typ in (("base_color", "base.png", "color3"), ("metalness", "metal.png",
                                                                   "float")):
        img = UsdShade.Shader.Define(stage, f"/World/M/{name}")
        img.CreateIdAttr(f"ND_image_{typ}")
        img.CreateInput("file", t.Asset).Set(file)
        vt = t.Color3f if typ == "color3" else t.Float
        sh.CreateInput(name, vt).ConnectToSource(img.CreateOutput("out", vt))
    mat.CreateSurfaceOutput("mtlx").ConnectToSource(sh.CreateOutput("out", t.Token))
    UsdShade.MaterialBindingAPI(stage.GetPrimAtPath("/World/floor")).Bind(mat)
    stage.GetRootLayer().Save()
    scene = read_stage(path)
    bnd = scene.texture[scene.prim == 0][0, 0]
    i, j = np.meshgrid(np.arange(8), np.arange(4))
    st = np.stack([(i.ravel() + 0.5) / 8, 1 - (j.ravel() + 0.5) / 4], 1)
    got = scene.textures.lookup(np.full(len(st), bnd), st)
    codes = np.round(base * 255) / 255, np.round(metal * 255) / 255
    want = (codes[0] * (1 - codes[1])).reshape(-1, 3)
    np.testing.assert_allclose(got, np.minimum(want, 0.99), atol=1e-6)
    assert len(scene.textures.files) == 1       # the product replaces both images


def test_a_white_albedo_is_clamped_with_one_warning_and_above_one_is_refused(tmp_path):
    scene = read_stage(_preview(tmp_path, "white.usda", diffuseColor=(1.0, 1.0, 1.0)))
    np.testing.assert_allclose(scene.albedo[scene.prim == 0], 0.99)
    w = [x for x in scene.warnings if "clamped to 0.99" in x]
    assert len(w) == 1 and "/World/Looks/m0" in w[0] and "(1, 1, 1)" in w[0]
    with pytest.raises(UsdradError, match="outside"):
        read_stage(_preview(tmp_path, "bright.usda", diffuseColor=(1.2, 0.5, 0.5)))


def test_an_arc_to_a_format_usd_core_cannot_read_is_one_warning_a_missing_file_refused(
        tmp_path, capsys):
    from pxr import Usd

    (tmp_path / "anim.abc").write_bytes(b"not really alembic")
    path = _base(tmp_path)
    stage = Usd.Stage.Open(path)
    for name in ("a", "b"):
        stage.DefinePrim(f"/World/{name}").GetPayloads().AddPayload("anim.abc")
    stage.GetRootLayer().Save()
    out = str(tmp_path / "out.radiosity.usda")
    assert main(["bake", path, "-o", out, "--samples", "4", "--level", "0"]) == 0
    err = capsys.readouterr().err
    lines = [x for x in err.splitlines() if "anim.abc" in x]
    assert len(lines) == 1 and "usdAbc" in lines[0] and "warning" in lines[0], err
    assert "missing" not in err and "USD:" not in err
    stage.DefinePrim("/World/c").GetReferences().AddReference("gone.usda")
    stage.GetRootLayer().Save()
    assert main(["bake", path, "-o", out, "--samples", "4", "--level", "0"]) == 2
    err = capsys.readouterr().err
    assert "missing or unreadable" in err and "gone.usda" in err


def test_usd_diagnostics_are_one_counted_line_each():
    from usdrad.usd.diagnostics import condense

    ctx = " (instantiating stage on stage @/x/s.usda@ <0x55c92dd6e4b0>)"
    got = condense(["odd thing" + ctx, "odd thing (recomposing stage on stage @/x/s.usda@ "
                    "<0x1f>)", "In </A>: Could not open asset @/x/a.abc@ for reference "
                    "introduced by @/x/s.usda@</A> -- Cannot determine file format" + ctx,
                    "other\nthing"])
    assert got == ["odd thing (2 times)", "other thing"]


def test_chess_set_materials_are_read_when_the_assets_are_there():
    """The Open Chess Set's pieces and board: every MaterialX material composes and reads its
    base colour texture (skipped without the shared assets)."""
    from pathlib import Path

    from pxr import UsdGeom, UsdShade

    here = Path(__file__).resolve()
    chess = next((p / "shared" / "assets" / "OpenChessSet" / "chess_set.usda"
                  for p in here.parents if (p / "shared" / "assets" / "OpenChessSet").is_dir()),
                 None)
    if chess is None:
        pytest.skip("shared/assets/OpenChessSet is not there")
    stage = open_stage(str(chess))
    assert composition_errors(stage, str(chess)) == []
    bound = 0
    for prim in stage.Traverse():
        if prim.IsA(UsdGeom.Mesh):
            mat = UsdShade.MaterialBindingAPI(prim).ComputeBoundMaterial()[0]
            if mat:
                bound += 1
                assert mat.ComputeSurfaceSource("mtlx")[0], prim.GetPath()
    assert bound >= 20


def test_bake_help_lists_usdz_input(capsys):
    with pytest.raises(SystemExit):
        main(["bake", "--help"])
    assert ".usdz" in capsys.readouterr().out


def test_a_mtlx_reference_inside_an_instance_is_one_warning(tmp_path):
    """Session-layer prims cannot reach into an instance: a warning, and the fallback."""
    from pxr import Usd

    (tmp_path / "look").mkdir()
    (tmp_path / "look" / "floor.mtlx").write_text(DOC)
    _gradient(tmp_path / "look" / "tex" / "grad.png")
    path = _base(tmp_path)
    stage = Usd.Stage.Open(path)
    proto = stage.DefinePrim("/Proto")
    stage.DefinePrim("/Proto/Materials").GetReferences().AddReference(
        "look/floor.mtlx", "/MaterialX/Materials")
    inst = stage.DefinePrim("/World/inst")
    inst.GetReferences().AddInternalReference(proto.GetPath())
    inst.SetInstanceable(True)
    stage.GetRootLayer().Save()
    scene = read_stage(path)
    w = [x for x in scene.warnings if "inside an instance" in x]
    assert len(w) == 1 and "floor.mtlx" in w[0], scene.warnings
    # the /Proto copy itself (not an instance) was composed
    assert open_stage(path).GetPrimAtPath("/Proto/Materials/M_floor").IsValid()
