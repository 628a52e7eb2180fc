"""Pipeline integration: layering, preview variant, inspect, time, instancing, units,
validation and determinism. Bakes are tiny (level <= 2, few samples); stages that are not
bundled are written into tmp_path."""

from __future__ import annotations

import hashlib
import os
import shutil

import numpy as np
import pytest
from support.stages import STAGES, square, write_stage

import usdrad
from usdrad import bakeinfo, cli
from usdrad.color import LUMA
from usdrad.trace import Engine, radiosity_at
from usdrad.usd.read import read_stage
from usdrad.writer import preview
from usdrad.writer import validate as usdvalidate

CORNELL = os.path.join(STAGES, "cornell_box.usda")
INSTANCED = os.path.join(STAGES, "instanced.usda")
SHADOW = os.path.join(STAGES, "shadow_edge.usda")


def _sha(path):
    return hashlib.sha256(open(path, "rb").read()).hexdigest()


def _bake(src, out, **kw):
    args = dict(level=1, samples=8, seed=3, progress=False)
    args.update(kw)
    return usdrad.bake(str(src), str(out), **args)


def _compose(*sublayers, metadata_from=None):
    """A stage whose root layer sublayers ``sublayers`` (strongest first)."""
    from pxr import Sdf, Usd

    root = Sdf.Layer.CreateAnonymous("compose.usda")
    root.subLayerPaths = [str(s) for s in sublayers]
    if metadata_from:
        src = Sdf.Layer.FindOrOpen(str(metadata_from))
        for key in ("upAxis", "metersPerUnit"):
            if src.pseudoRoot.HasInfo(key):
                root.pseudoRoot.SetInfo(key, src.pseudoRoot.GetInfo(key))
        root.defaultPrim = src.defaultPrim
    return Usd.Stage.Open(root)


def _primvar(stage, path, name="radiosity"):
    from pxr import UsdGeom

    pv = UsdGeom.PrimvarsAPI(stage.GetPrimAtPath(path)).GetPrimvar(name)
    return None if not pv or pv.Get() is None else np.asarray(pv.Get(), np.float64)


def _layer_primvars(path):
    """primvars:radiosity of every prim spec in a layer (variants excluded): path -> (n, 3)."""
    from pxr import Sdf

    layer = Sdf.Layer.FindOrOpen(str(path))
    out = {}

    def visit(p):
        if p.IsPrimPath() and not p.ContainsPrimVariantSelection():
            spec = layer.GetPrimAtPath(p)
            attr = spec.attributes.get("primvars:radiosity") if spec else None
            if attr is not None:
                out[str(p)] = np.asarray(attr.default, np.float64)

    layer.Traverse(Sdf.Path.absoluteRootPath, visit)
    return out


def _validation_errors(stage):
    from pxr import UsdValidation

    ctx = UsdValidation.ValidationContext(
        UsdValidation.ValidationRegistry().GetOrLoadAllValidators())
    return [f"{e.GetName()}: {e.GetMessage()}" for e in ctx.Validate(stage)
            if e.GetType() == UsdValidation.ValidationErrorType.Error]


@pytest.fixture(scope="module")
def cornell_bake(tmp_path_factory):
    d = tmp_path_factory.mktemp("cornell")
    src = d / "cornell_box.usda"
    shutil.copy(CORNELL, src)
    before = _sha(src)
    res = _bake(src, d / "bake.usda", preview=True)
    assert _sha(src) == before
    return src, d / "bake.usda", res


@pytest.fixture(scope="module")
def instanced_bake(tmp_path_factory):
    d = tmp_path_factory.mktemp("instanced")
    res = _bake(INSTANCED, d / "bake.usda", samples=32, preview=True)
    return d / "bake.usda", res


# ----------------------------------------------------------------------------- layering

def test_sublayer_composition_shows_the_bake(cornell_bake):
    from pxr import UsdGeom, UsdShade

    src, bake, res = cornell_bake
    stage = _compose(bake, src)
    baked = _layer_primvars(bake)
    assert set(baked) == {p.path for p in res.scene.prims}
    for path, values in baked.items():
        mesh = UsdGeom.Mesh(stage.GetPrimAtPath(path))
        counts = mesh.GetFaceVertexCountsAttr().Get()
        np.testing.assert_array_equal(_primvar(stage, path), values)
        assert len(values) == len(counts)                      # uniform: one value per face
        assert mesh.GetSubdivisionSchemeAttr().Get() == UsdGeom.Tokens.none
        # the scene's own material binding still resolves through the bake layer
        mat = UsdShade.MaterialBindingAPI(mesh.GetPrim()).ComputeBoundMaterial()[0]
        assert str(mat.GetPath()).startswith("/World/Looks/")
    assert UsdGeom.GetStageUpAxis(stage) == UsdGeom.GetStageUpAxis(_compose(src))
    # the scene alone has none of it
    alone = _compose(src)
    assert all(_primvar(alone, p) is None for p in baked)


def test_reference_into_a_set_with_several_baked_assets(cornell_bake, tmp_path):
    """Each baked asset is a wrapper ``subLayers = [bake, scene]``; a set references two
    copies of one and one of another, and every referenced path shows its bake."""
    from pxr import Gf, Sdf, Usd, UsdGeom

    src, bake, _ = cornell_bake
    shadow_bake = tmp_path / "shadow.radiosity.usda"
    _bake(SHADOW, shadow_bake)

    def asset(name, bake_path, scene_path):
        layer = Sdf.Layer.CreateNew(str(tmp_path / name))
        layer.subLayerPaths = [str(bake_path), str(scene_path)]
        layer.defaultPrim = "World"
        layer.Save()
        return layer.identifier

    room = asset("room_asset.usda", bake, src)
    yard = asset("yard_asset.usda", shadow_bake, SHADOW)
    set_stage = Usd.Stage.CreateNew(str(tmp_path / "set.usda"))
    UsdGeom.SetStageMetersPerUnit(set_stage, UsdGeom.GetStageMetersPerUnit(_compose(src)))
    for name, layer, x in (("RoomA", room, 0.0), ("RoomB", room, 1000.0), ("Yard", yard, -50.0)):
        xf = UsdGeom.Xform.Define(set_stage, f"/Set/{name}")
        xf.GetPrim().GetReferences().AddReference(layer)
        xf.AddTranslateOp().Set(Gf.Vec3d(x, 0, 0))
    set_stage.GetRootLayer().Save()
    stage = Usd.Stage.Open(str(tmp_path / "set.usda"))
    for prefix, bake_path in (("/Set/RoomA", bake), ("/Set/RoomB", bake), ("/Set/Yard", shadow_bake)):
        baked = _layer_primvars(bake_path)
        assert baked
        for path, values in baked.items():
            got = _primvar(stage, path.replace("/World", prefix, 1))
            assert got is not None, (prefix, path)
            np.testing.assert_array_equal(got, values)
    # two bakes compose side by side: different assets, different values
    assert not np.array_equal(_primvar(stage, "/Set/RoomA/Geom/floor"),
                              _primvar(stage, "/Set/Yard/Geom/floor"))


# ----------------------------------------------------------------------------- preview

def _bound(stage, path):
    from pxr import UsdShade

    return str(UsdShade.MaterialBindingAPI(stage.GetPrimAtPath(path))
               .ComputeBoundMaterial()[0].GetPath())


def test_preview_variant_is_off_by_default_and_switches(cornell_bake):
    from pxr import UsdShade

    src, bake, res = cornell_bake
    stage = _compose(bake, src, metadata_from=src)
    world = stage.GetPrimAtPath("/World")
    vset = world.GetVariantSets().GetVariantSet(preview.VARIANT_SET)
    assert vset.GetVariantNames() == [preview.VARIANT_OFF, preview.VARIANT_ON]
    assert vset.GetVariantSelection() == preview.VARIANT_OFF
    paths = [p.path for p in res.scene.prims]
    original = {p: _bound(_compose(src), p) for p in paths}
    for p in paths:                        # off: the bake changes no look
        assert _bound(stage, p) == original[p]
        assert _primvar(stage, p, preview.RADIANCE_PRIMVAR) is None
    assert not stage.GetPrimAtPath("/World/UsdradPreview")

    stage.SetEditTarget(stage.GetSessionLayer())
    vset.SetVariantSelection(preview.VARIANT_ON)
    mat_path = "/World/UsdradPreview/Radiosity"
    for p in paths:
        assert _bound(stage, p) == mat_path
        # emissiveColor is radiance: L = B / pi for a Lambertian surface
        np.testing.assert_allclose(_primvar(stage, p, preview.RADIANCE_PRIMVAR),
                                   _primvar(stage, p) / np.pi, rtol=1e-6)
    surf = UsdShade.Shader(stage.GetPrimAtPath(mat_path + "/Surface"))
    assert tuple(surf.GetInput("diffuseColor").Get()) == (0, 0, 0)
    assert tuple(surf.GetInput("specularColor").Get()) == (0, 0, 0)
    src_shader = surf.GetInput("emissiveColor").GetConnectedSources()[0][0].source
    reader = UsdShade.Shader(src_shader.GetPrim())
    assert reader.GetIdAttr().Get() == "UsdPrimvarReader_float3"
    assert reader.GetInput("varname").Get() == preview.RADIANCE_PRIMVAR
    assert _validation_errors(stage) == []
    vset.SetVariantSelection(preview.VARIANT_OFF)    # and back
    assert all(_bound(stage, p) == original[p] for p in paths)


def test_preview_beats_subset_bindings_and_is_absent_without_the_flag(instanced_bake, tmp_path):
    from pxr import Sdf

    bake, _ = instanced_bake
    stage = _compose(bake, INSTANCED, metadata_from=INSTANCED)
    subset = "/World/Crates/crate_1/box/caps"
    assert _bound(stage, subset) == "/World/Looks/Blue"
    stage.SetEditTarget(stage.GetSessionLayer())
    stage.GetPrimAtPath("/World").GetVariantSets().GetVariantSet(
        preview.VARIANT_SET).SetVariantSelection(preview.VARIANT_ON)
    assert _bound(stage, subset) == "/World/UsdradPreview/Radiosity"
    assert _validation_errors(stage) == []
    plain = tmp_path / "plain.usda"
    _bake(CORNELL, plain, level=0, samples=2)
    layer = Sdf.Layer.FindOrOpen(str(plain))
    assert not layer.GetPrimAtPath("/World").variantSets
    assert "usdradPreview" not in layer.ExportToString()


# ----------------------------------------------------------------------------- inspect

def test_inspect_reports_settings_elements_and_source_changes(cornell_bake, tmp_path, capsys):
    src, bake, res = cornell_bake
    src2 = tmp_path / "scene.usda"
    shutil.copy(src, src2)
    out = tmp_path / "scene.radiosity.usda"
    res = _bake(src2, out, basis="bilinear", level=1, samples=4)
    info = bakeinfo.inspect_bake(str(out))
    assert info.source == str(src2) and info.source_state == "unchanged"
    assert info.settings["basis"] == "bilinear" and info.settings["samples"] == 4
    assert info.settings["level"] == 1 and info.settings["seed"] == 3
    assert {p.path for p in info.prims} == {p.path for p in res.scene.prims}
    assert info.elements == res.n_elements
    assert all(p.interpolation == "vertex" for p in info.prims)
    per_prim = np.bincount(res.scene.prim[res.elements.patch], minlength=len(res.scene.prims))
    expect = {p.path: int(n) for p, n in zip(res.scene.prims, per_prim)}
    assert {p.path: p.elements for p in info.prims} == expect
    lit = [p for p in info.prims if p.lum_max > 0]
    assert lit and all(0 < p.rel_err_mean <= p.rel_err_max for p in lit)

    assert cli.main(["inspect", str(out)]) == 0
    text = capsys.readouterr().out
    assert "unchanged since the bake" in text and "basis bilinear" in text
    assert "/World/Geom/floor" in text
    with open(src2, "a") as f:
        f.write("\n")                                  # any byte change counts
    assert bakeinfo.inspect_bake(str(out)).source_state == "changed"
    assert cli.main(["inspect", str(out), "--json"]) == 0
    assert '"sourceState": "changed"' in capsys.readouterr().out
    os.unlink(src2)
    assert bakeinfo.inspect_bake(str(out)).source_state == "missing"


def test_inspect_rejects_a_layer_that_is_not_a_bake(capfd):
    assert cli.main(["inspect", CORNELL]) == 2
    err = capfd.readouterr().err.strip().splitlines()
    assert err == [f"usdrad: error: {CORNELL}: not a usdrad bake layer "
                   "(no customLayerData 'usdrad')"]


# ----------------------------------------------------------------------------- time

def _animated_stage(path, animate):
    """Floor under an emissive quad; ``animate`` = "points" | "xform" | "parent" |
    "topology" | None."""
    from pxr import Gf, Usd, UsdGeom

    write_stage(path, [
        {"name": "floor", "faces": [square(0, 0, 0, 2, "y")], "albedo": (0.5, 0.5, 0.5)},
        {"name": "lamp", "faces": [square(0, 1, 0, 0.5, "y", flip=True)],
         "albedo": (0, 0, 0), "emission": (4, 4, 4)}])
    stage = Usd.Stage.Open(str(path))
    floor = UsdGeom.Mesh(stage.GetPrimAtPath("/World/floor"))
    if animate == "points":
        pts = np.asarray(floor.GetPointsAttr().Get())
        for t, dy in ((1.0, 0.0), (2.0, 0.25)):
            floor.GetPointsAttr().Set([Gf.Vec3f(*p) for p in (pts + [0, dy, 0]).tolist()], t)
    elif animate in ("xform", "parent"):
        xf = floor if animate == "xform" else UsdGeom.Xform(stage.GetPrimAtPath("/World"))
        op = xf.AddTranslateOp()
        op.Set(Gf.Vec3d(0, 0, 0), 1.0)
        op.Set(Gf.Vec3d(0, 0.25, 0), 2.0)
    elif animate == "topology":
        floor.GetFaceVertexIndicesAttr().Set([0, 1, 2, 3], 1.0)
        floor.GetFaceVertexIndicesAttr().Set([1, 2, 3, 0], 2.0)
    stage.GetRootLayer().Save()
    return str(path)


@pytest.mark.parametrize("animate", ["points", "xform", "parent", "topology"])
def test_time_varying_input_warns_and_bakes_at_the_time_code(tmp_path, animate):
    from pxr import Sdf

    src = _animated_stage(tmp_path / "anim.usda", animate)
    out = tmp_path / "anim.radiosity.usda"
    res = _bake(src, out, level=0, samples=1024, time=2.0)
    warn = [w for w in res.warnings if "time-varying" in w]
    assert len(warn) == 1 and "/World/floor" in warn[0]
    layer = Sdf.Layer.FindOrOpen(str(out))
    assert layer.customLayerData["usdrad"]["timeCode"] == 2.0
    y = np.asarray(layer.GetAttributeAtPath("/World/floor.points").default)[:, 1]
    assert np.allclose(y, 0.25 if animate == "points" else 0.0)
    if animate not in ("points", "xform"):
        return
    # the floor moved 0.25 closer to the lamp at t = 2: brighter than at t = 1
    b1 = _bake(src, tmp_path / "t1.usda", level=0, samples=1024, time=1.0)
    lum = [r.field.values[r.scene.prim[r.elements.patch] == 0] @ LUMA for r in (b1, res)]
    err = [r.field.stderr[r.scene.prim[r.elements.patch] == 0] @ LUMA for r in (b1, res)]
    assert lum[1][0] - lum[0][0] > 4 * np.hypot(err[0][0], err[1][0])


def test_static_input_gives_no_time_warning(tmp_path):
    src = _animated_stage(tmp_path / "static.usda", None)
    res = _bake(src, None, level=0, samples=2, write=False)
    assert not [w for w in res.warnings if "time-varying" in w]


# ----------------------------------------------------------------------------- instancing

def test_instances_are_deinstanced_and_lit_individually(instanced_bake):
    from pxr import Sdf, UsdGeom

    bake, res = instanced_bake
    layer = Sdf.Layer.FindOrOpen(str(bake))
    stage = _compose(bake, INSTANCED)
    src = _compose(INSTANCED)
    means = {}
    for i in range(3):
        root = f"/World/Crates/crate_{i}"
        assert src.GetPrimAtPath(root).IsInstance()
        assert layer.GetPrimAtPath(root).instanceable is False
        assert not stage.GetPrimAtPath(root).IsInstance()
        box = stage.GetPrimAtPath(root + "/box")
        assert not box.IsInstanceProxy()
        rad = _primvar(stage, root + "/box")
        err = np.asarray(UsdGeom.PrimvarsAPI(box).GetPrimvar("radiosity:stderr").Get(), float)
        face = np.asarray(UsdGeom.PrimvarsAPI(box).GetPrimvar("usdrad:sourceFace").Get())
        top = face == 1                                    # the cap at z = 1
        means[i] = ((rad[top] @ LUMA).mean(), np.sqrt(((err[top] @ LUMA) ** 2).sum()) / top.sum())
    # same prototype, different placements: different light on the same face
    for a, b in ((0, 1), (0, 2), (1, 2)):
        (ma, sa), (mb, sb) = means[a], means[b]
        assert abs(ma - mb) > 4 * np.hypot(sa, sb), (a, b, means)


def _instancer_stage(path, hide=None, with_instancer=True):
    """Ground, an emissive ceiling quad and a PointInstancer of three boxes (Z up)."""
    from pxr import Gf, Sdf, Usd, UsdGeom, UsdShade

    write_stage(path, [
        {"name": "ground", "faces": [square(0, 0, 0, 6, "z")], "albedo": (0.5, 0.5, 0.5)},
        {"name": "lamp", "faces": [square(0, 0, 3, 2, "z", flip=True)], "albedo": (0, 0, 0),
         "emission": (5, 5, 5)}], up="Z")
    stage = Usd.Stage.Open(str(path))
    if with_instancer:
        pi = UsdGeom.PointInstancer.Define(stage, "/World/PI")
        box = UsdGeom.Mesh.Define(stage, "/World/PI/Protos/Box/mesh")
        c = [(-.5, -.5, 0), (.5, -.5, 0), (.5, .5, 0), (-.5, .5, 0),
             (-.5, -.5, 1), (.5, -.5, 1), (.5, .5, 1), (-.5, .5, 1)]
        box.CreatePointsAttr([Gf.Vec3f(*p) for p in c])
        box.CreateFaceVertexCountsAttr([4] * 5)
        box.CreateFaceVertexIndicesAttr([4, 5, 6, 7, 0, 1, 5, 4, 1, 2, 6, 5, 2, 3, 7, 6,
                                         3, 0, 4, 7])
        box.CreateSubdivisionSchemeAttr("none")     # a box, not its limit surface
        UsdShade.MaterialBindingAPI.Apply(box.GetPrim()).Bind(
            UsdShade.Material(stage.GetPrimAtPath("/World/Looks/m0")))
        pi.CreatePrototypesRel().SetTargets([Sdf.Path("/World/PI/Protos/Box")])
        pi.CreateProtoIndicesAttr([0, 0, 0])
        pi.CreatePositionsAttr([Gf.Vec3f(-1.5, 0, 0), Gf.Vec3f(0, 0, 0), Gf.Vec3f(1.5, 0.5, 0)])
        pi.CreateScalesAttr([Gf.Vec3f(1, 1, 1), Gf.Vec3f(1, 1, 2), Gf.Vec3f(.5, .5, .5)])
        if hide is not None:
            pi.CreateInvisibleIdsAttr([hide])
    stage.GetRootLayer().Save()
    return str(path)


def test_pointinstancer_prototypes_are_occluders_only(tmp_path):
    src = _instancer_stage(tmp_path / "pi.usda")
    out = tmp_path / "pi.radiosity.usda"
    res = _bake(src, out, level=2, samples=16)
    assert [w for w in res.warnings if "occluders only" in w]
    baked = _layer_primvars(out)
    assert set(baked) == {"/World/ground", "/World/lamp"}
    assert sum(not p.bake for p in res.scene.prims) == 3          # traced, not written
    bare = _bake(_instancer_stage(tmp_path / "bare.usda", with_instancer=False),
                 tmp_path / "bare.radiosity.usda", level=2, samples=16)
    # the boxes shadow the ground: its mean luminance drops by far more than the noise
    def ground(r):
        m = r.scene.prim[r.elements.patch] == 0
        lum, err = r.field.values[m] @ LUMA, r.field.stderr[m] @ LUMA
        return lum.mean(), np.sqrt((err**2).sum()) / m.sum()
    (a, sa), (b, sb) = ground(res), ground(bare)
    assert b - a > 5 * np.hypot(sa, sb)


def test_animated_instancer_warns(tmp_path):
    from pxr import Gf, Usd, UsdGeom

    src = _instancer_stage(tmp_path / "pi.usda")
    stage = Usd.Stage.Open(src)
    pos = UsdGeom.PointInstancer(stage.GetPrimAtPath("/World/PI")).GetPositionsAttr()
    pos.Set([Gf.Vec3f(-1.5, 0, 0), Gf.Vec3f(0, 0, 0), Gf.Vec3f(1.5, 0.5, 0)], 1.0)
    pos.Set([Gf.Vec3f(-1.5, 0, 1), Gf.Vec3f(0, 0, 1), Gf.Vec3f(1.5, 0.5, 1)], 2.0)
    stage.GetRootLayer().Save()
    res = _bake(src, None, level=0, samples=2, write=False, time=2.0)
    assert [w for w in res.warnings if "/World/PI" in w and "time-varying" in w]
    z = res.scene.corners[[not res.scene.prims[p].bake for p in res.scene.prim]][..., 2]
    assert z.min() == pytest.approx(1.0)              # the instances as placed at t = 2


def test_expand_instancers_bakes_each_instance(tmp_path):
    from pxr import Usd, UsdGeom

    src = _instancer_stage(tmp_path / "pi.usda", hide=2)
    occ = _bake(src, tmp_path / "occ.usda", level=1, samples=16)
    out = tmp_path / "exp.usda"
    res = _bake(src, out, level=1, samples=16, expand_instancers=True)
    assert not [w for w in res.warnings if "occluders only" in w]
    baked = _layer_primvars(out)
    boxes = {"/World/PI_usdradExpanded/Box_0/mesh", "/World/PI_usdradExpanded/Box_1/mesh"}
    assert set(baked) == {"/World/ground", "/World/lamp"} | boxes        # id 2 is invisible
    stage = _compose(out, src)
    assert UsdGeom.Imageable(stage.GetPrimAtPath("/World/PI")).ComputeVisibility() == "invisible"
    cache = UsdGeom.BBoxCache(Usd.TimeCode.Default(), ["default"])
    box = cache.ComputeWorldBound(stage.GetPrimAtPath("/World/PI_usdradExpanded/Box_1/mesh"))
    lo, hi = box.ComputeAlignedRange().GetMin(), box.ComputeAlignedRange().GetMax()
    np.testing.assert_allclose([*lo, *hi], [-.5, -.5, 0, .5, .5, 2], atol=1e-6)  # scale (1,1,2)
    for p in boxes:
        assert UsdGeom.Imageable(stage.GetPrimAtPath(p)).ComputeVisibility() == "inherited"
        assert _bound(stage, p) == "/World/Looks/m0"                # material came along
        assert _primvar(stage, p).max() > 0
    # occluder or baked, the boxes cast the same shadows: the ground is the same bake
    np.testing.assert_array_equal(_layer_primvars(tmp_path / "occ.usda")["/World/ground"],
                                  baked["/World/ground"])
    assert occ.n_elements < res.n_elements


# ----------------------------------------------------------------------------- units

def _box_stage(path, scale, mpu):
    """An open box lit by an emissive quad and a normalized RectLight, in any units."""
    from pxr import Gf, UsdGeom, UsdLux

    s = scale

    def rect(stage):
        light = UsdLux.RectLight.Define(stage, "/World/Rect")
        light.CreateWidthAttr(0.4 * s)
        light.CreateHeightAttr(0.4 * s)
        light.CreateIntensityAttr(3.0)
        light.CreateNormalizeAttr(True)
        xf = UsdGeom.Xformable(light.GetPrim())
        xf.AddTranslateOp().Set(Gf.Vec3d(0.3 * s, 0.9 * s, 0))
        xf.AddRotateXOp().Set(-90.0)                       # emits along -Y, down onto the floor

    return write_stage(path, [
        {"name": "floor", "faces": [square(0, 0, 0, 2 * s, "y")], "albedo": (0.6, 0.5, 0.4)},
        {"name": "back", "faces": [square(0, s, -s, 2 * s, "z")], "albedo": (0.5, 0.5, 0.5)},
        {"name": "lamp", "faces": [square(-0.3 * s, 1.0 * s, 0, 0.5 * s, "y", flip=True)],
         "albedo": (0, 0, 0), "emission": (2, 2, 2)}], lights=[rect], mpu=mpu)


def test_centimetres_and_metres_bake_the_same(tmp_path):
    m = _bake(_box_stage(tmp_path / "m.usda", 1.0, 1.0), None, level=1, samples=64, write=False)
    cm = _bake(_box_stage(tmp_path / "cm.usda", 100.0, 0.01), None, level=1, samples=64,
               write=False)
    assert cm.scene.meters_per_unit == 0.01
    # normalize divides by the area in m^2, so the RectLight has the same radiance
    np.testing.assert_allclose(cm.scene.lights[0].radiance, m.scene.lights[0].radiance)
    # ray offsets follow the coordinates' size, so they are the same in metres
    e_m, e_cm = Engine.build(m.scene), Engine.build(cm.scene)
    np.testing.assert_allclose(e_cm.tracer.spawn * 0.01, e_m.tracer.spawn, rtol=1e-6)  # float32 points
    e_m.close()
    e_cm.close()
    assert m.field.values.max() > 0
    tol = 4 * np.hypot(m.field.stderr, cm.field.stderr) + 1e-9
    assert np.all(np.abs(m.field.values - cm.field.values) <= tol)
    # same streams, same paths: the bakes agree far better than the noise
    np.testing.assert_allclose(cm.field.values, m.field.values, rtol=1e-3, atol=1e-6)


# ----------------------------------------------------------------------------- validation

def _unbound_source(tmp_path):
    """A source whose binding lacks MaterialBindingAPI: it fails UsdValidation on its own."""
    from pxr import Usd, UsdShade

    src = _animated_stage(tmp_path / "bad.usda", None)
    stage = Usd.Stage.Open(src)
    stage.GetPrimAtPath("/World/floor").RemoveAPI(UsdShade.MaterialBindingAPI)
    stage.GetRootLayer().Save()
    return src


def test_a_source_with_its_own_validation_error_bakes_with_one_warning(tmp_path, capfd):
    src = _unbound_source(tmp_path)
    assert usdvalidate.source_errors(src)                   # the source alone is invalid
    out = tmp_path / "bad.radiosity.usda"
    rc = cli.main(["bake", src, "-o", str(out), "--level", "0", "--samples", "2"])
    err = capfd.readouterr().err.strip().splitlines()
    assert rc == 0 and out.exists()
    warn = [e for e in err if "UsdValidation" in e]
    assert len(warn) == 1, err
    assert warn[0].startswith(f"usdrad: warning: {src}: 1 UsdValidation error pre-existing "
                              f"in {src} (first: ")
    assert "MaterialBinding" in warn[0] and "--no-validate" not in warn[0]
    # the composed result has exactly the source's error and none of its own
    assert usdvalidate.introduced(usdvalidate.validate(str(out), src),
                                  usdvalidate.source_errors(src)) == []
    assert len(usdvalidate.validate(str(out), src)) == 1


def test_an_error_the_bake_layer_introduces_is_refused(tmp_path, capfd, monkeypatch):
    """A bake layer that binds a material without MaterialBindingAPI (a writer bug made on
    purpose): refused with one line naming the source and the prim, nothing written;
    --no-validate writes it anyway."""
    from pxr import Sdf

    from usdrad.writer import layer as usdwrite

    src = _animated_stage(tmp_path / "good.usda", None)
    assert usdvalidate.source_errors(src) == []
    copy = usdwrite._copy_metadata

    def buggy(src_layer, src_stage, bake_layer):
        copy(src_layer, src_stage, bake_layer)
        spec = Sdf.CreatePrimInLayer(bake_layer, "/World")
        rel = Sdf.RelationshipSpec(spec, "material:binding")
        rel.targetPathList.Prepend("/World/Looks/m0")

    monkeypatch.setattr(usdwrite, "_copy_metadata", buggy)
    out = tmp_path / "good.radiosity.usda"
    rc = cli.main(["bake", src, "-o", str(out), "--level", "0", "--samples", "2"])
    err = capfd.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1, err
    assert err[0].startswith(f"usdrad: error: {src}:/World: UsdValidation: the bake layer "
                             "would introduce an error the source does not have: ")
    assert "MaterialBinding" in err[0] and "--no-validate" in err[0]
    assert not out.exists() and sorted(os.listdir(tmp_path)) == ["good.usda"]
    assert cli.main(["bake", src, "-o", str(out), "--level", "0", "--samples", "2",
                     "--no-validate", "-q"]) == 0
    assert out.exists() and usdvalidate.validate(str(out), src)      # still invalid


def test_every_bundled_stage_bakes_valid(tmp_path):
    for name in ("cornell_box", "cornell_box_rectlight", "furnace", "shadow_edge", "instanced"):
        src = os.path.join(STAGES, name + ".usda")
        out = tmp_path / f"{name}.usda"
        _bake(src, out, level=0, samples=2, preview=True)
        assert usdvalidate.validate(str(out), src) == []


# ----------------------------------------------------------------------------- determinism

def test_same_seed_bit_identical_whatever_the_threads(tmp_path):
    # level 2 x 128 samples = 38,912 paths: two chunks, so two threads really split the work
    outs = []
    for threads in (1, 2):
        out = tmp_path / f"t{threads}.usda"
        res = _bake(CORNELL, out, level=2, samples=128, seed=11, threads=threads)
        assert res.n_elements * 128 > Engine.chunk
        outs.append(_layer_primvars(out))
    assert outs[0].keys() == outs[1].keys()
    for k in outs[0]:
        assert outs[0][k].tobytes() == outs[1][k].tobytes(), k
    other = _layer_primvars(_bake(CORNELL, tmp_path / "s12.usda", level=2, samples=128,
                                  seed=12).output)
    assert any(other[k].tobytes() != outs[0][k].tobytes() for k in other)


def test_radiosity_at_ignores_chunking_and_threads():
    scene = read_stage(CORNELL)
    rng = np.random.default_rng(0)
    patch = rng.integers(0, scene.n_patches, 3000)
    c = scene.corners[patch]
    x = c[:, :3].mean(axis=1)
    n = np.cross(c[:, 1] - c[:, 0], c[:, 2] - c[:, 0]) * scene.sign[patch, None]
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    stream = np.arange(3000, dtype=np.uint64) * np.uint64(7919)
    results = []
    for threads, chunk in ((1, 1 << 15), (2, 257), (3, 1000)):
        eng = Engine.build(scene, threads)
        eng.chunk = chunk
        results.append(radiosity_at(eng, x, n, patch, stream))
        eng.close()
    assert results[0].tobytes() == results[1].tobytes() == results[2].tobytes()


def test_render_draws_every_pointinstancer_instance(tmp_path, capfd):
    """Occluder instances are drawn flat and striped (counted on stderr); expanded ones lit."""
    from usdrad import bakelayer, render

    src = _instancer_stage(tmp_path / "pi.usda")
    for expand in (False, True):
        out = tmp_path / f"pi{int(expand)}.radiosity.usda"
        _bake(src, out, level=1, samples=4, expand_instancers=expand)
        layer = bakelayer.read_bake(str(out))
        assert layer.unbaked_instances == (0 if expand else 3)
        dm = render.from_layer(layer)
        cam = bakelayer.auto_camera(dm.points.min(0), dm.points.max(0), "Z")
        img = render.render_mesh(dm, cam, 96, 96)
        flat = dm.flat[np.maximum(img.face, 0)] & (img.face >= 0)
        if expand:
            assert not flat.any()
        else:
            assert flat.sum() > 50                        # the boxes are drawn
            png = str(tmp_path / "pi.png")
            capfd.readouterr()
            assert cli.main(["render", src, str(out), "-o", png, "--width", "64",
                             "--no-exr"]) == 0
            err = capfd.readouterr().err
            assert "3 PointInstancer instances drawn flat and striped (not baked; usdrad bake "\
                "--expand-instancers bakes them)" in err
