"""Animated assets are baked at the frame a viewer shows first (the stage's startTimeCode, or
its first time sample), and the bake says so; ``--time`` still picks any other."""

from __future__ import annotations

import numpy as np
from support.stages import square, write_stage

import usdrad
from usdrad.usd.read import read_stage

LIFT = {1.0: 0.3, 3.0: 0.5, 5.0: 0.8}     # time code -> the card's skinned height


def _skinned_card(path, start=1.0, times=(1.0, 5.0)):
    """A floor, a lamp at y = 1 and a card skinned to a one-joint skeleton whose animation
    lifts it to ``LIFT[t]`` at the time codes ``times`` (rest pose: on the floor, y = 0.1).
    ``start``: the root layer's startTimeCode (None: not authored)."""
    from pxr import Gf, Sdf, Usd, UsdGeom, UsdSkel, Vt

    src = write_stage(path, [
        {"name": "floor", "faces": [square(0, 0, 0, 2, "y")], "albedo": (0.5, 0.5, 0.5)},
        {"name": "lamp", "faces": [square(0, 1, 0, 0.5, "y", flip=True)], "albedo": (0, 0, 0),
         "emission": (4, 4, 4)}])
    stage = Usd.Stage.Open(src)
    if start is not None:
        stage.SetStartTimeCode(start)
        stage.SetEndTimeCode(max(times))
    UsdSkel.Root.Define(stage, "/World/Rig")
    m = UsdGeom.Mesh.Define(stage, "/World/Rig/card")
    m.CreatePointsAttr([Gf.Vec3f(*p) for p in square(0, 0.1, 0, 0.6, "y")])
    m.CreateFaceVertexCountsAttr([4])
    m.CreateFaceVertexIndicesAttr([0, 1, 2, 3])
    m.CreateSubdivisionSchemeAttr("none")
    skel = UsdSkel.Skeleton.Define(stage, "/World/Rig/Skel")
    skel.CreateJointsAttr(["root"])
    skel.CreateBindTransformsAttr([Gf.Matrix4d(1)])
    skel.CreateRestTransformsAttr([Gf.Matrix4d(1)])
    anim = UsdSkel.Animation.Define(stage, "/World/Rig/Skel/Anim")
    anim.CreateJointsAttr(["root"])
    anim.CreateRotationsAttr(Vt.QuatfArray([Gf.Quatf(1)]))
    anim.CreateScalesAttr(Vt.Vec3hArray([Gf.Vec3h(1, 1, 1)]))
    tr = anim.CreateTranslationsAttr()
    for t in times:
        tr.Set(Vt.Vec3fArray([Gf.Vec3f(0, LIFT[t] - 0.1, 0)]), t)
    UsdSkel.BindingAPI.Apply(skel.GetPrim()).CreateAnimationSourceRel().SetTargets(
        [anim.GetPath()])
    b = UsdSkel.BindingAPI.Apply(m.GetPrim())
    b.CreateSkeletonRel().SetTargets([skel.GetPath()])
    b.CreateJointIndicesPrimvar(True, 1).Set([0])
    b.CreateJointWeightsPrimvar(True, 1).Set([1.0])
    stage.GetRootLayer().Save()
    assert Sdf.Layer.FindOrOpen(src)
    return src


def _card_y(res) -> np.ndarray:
    """Heights (y) of the card's patch corners as baked, (n,)."""
    p = [i for i, info in enumerate(res.scene.prims) if info.path == "/World/Rig/card"][0]
    return res.scene.corners[res.scene.prim == p][..., 1].ravel()


def test_skinned_mesh_baked_at_the_first_frame_by_default(tmp_path):
    from pxr import Sdf

    src = _skinned_card(tmp_path / "anim.usda")
    out = tmp_path / "anim.radiosity.usda"
    res = usdrad.bake(src, str(out), level=1, samples=4, seed=3, progress=False)
    at = usdrad.bake(src, str(tmp_path / "t1.usda"), level=1, samples=4, seed=3,
                     progress=False, time=1.0)
    np.testing.assert_array_equal(_card_y(res), _card_y(at))
    np.testing.assert_allclose(_card_y(res), LIFT[1.0], atol=1e-6)
    # the same bytes of radiosity as the explicit --time 1
    np.testing.assert_array_equal(res.field.values, at.field.values)
    # the rest pose (what the bake used to take) is elsewhere
    rest = read_stage(src, time=None)
    p = [i for i, info in enumerate(rest.prims) if info.path == "/World/Rig/card"][0]
    assert not np.allclose(rest.corners[rest.prim == p][..., 1], LIFT[1.0])
    note = [w for w in res.warnings if "animates" in w]
    assert len(note) == 1 and "baked at time code 1, its startTimeCode" in note[0], res.warnings
    rec = Sdf.Layer.FindOrOpen(str(out)).customLayerData["usdrad"]
    assert rec["timeCode"] == 1.0 and rec["timeCodeFrom"] == "startTimeCode"
    assert rec["animatedAttributes"] == 1
    # an explicit time still wins, and is recorded as such
    at5 = usdrad.bake(src, str(tmp_path / "t5.usda"), level=0, samples=2, progress=False,
                      time=5.0)
    np.testing.assert_allclose(_card_y(at5), LIFT[5.0], atol=1e-6)
    assert not [w for w in at5.warnings if "animates" in w]
    rec5 = Sdf.Layer.FindOrOpen(str(tmp_path / "t5.usda")).customLayerData["usdrad"]
    assert rec5["timeCode"] == 5.0 and rec5["timeCodeFrom"] == "--time"


def test_animation_without_a_start_time_code_takes_its_first_sample(tmp_path, capfd):
    from usdrad import cli

    src = _skinned_card(tmp_path / "anim.usda", start=None, times=(3.0, 5.0))
    res = usdrad.bake(src, None, level=0, samples=2, progress=False, write=False)
    np.testing.assert_allclose(_card_y(res), LIFT[3.0], atol=1e-6)
    assert [w for w in res.warnings if "baked at time code 3, its first time sample" in w]
    assert cli.main(["bake", src, "-o", str(tmp_path / "o.usda"), "--level", "0",
                     "--samples", "2"]) == 0
    assert "the stage animates (1 time-sampled attribute, e.g. " \
        "/World/Rig/Skel/Anim.translations)" in capfd.readouterr().err


def test_static_stage_keeps_the_default_time(tmp_path):
    from pxr import Sdf

    src = write_stage(tmp_path / "s.usda", [
        {"name": "floor", "faces": [square(0, 0, 0, 2, "y")], "albedo": (0.5, 0.5, 0.5)},
        {"name": "lamp", "faces": [square(0, 1, 0, 0.5, "y", flip=True)], "albedo": (0, 0, 0),
         "emission": (4, 4, 4)}])
    out = tmp_path / "s.radiosity.usda"
    res = usdrad.bake(src, str(out), level=0, samples=2, progress=False)
    assert not [w for w in res.warnings if "animates" in w]
    rec = Sdf.Layer.FindOrOpen(str(out)).customLayerData["usdrad"]
    assert rec["timeCode"] == "default" and rec["timeCodeFrom"] == "default"
    assert "animatedAttributes" not in rec


def test_stated_start_without_animation_is_baked_there_silently(tmp_path):
    from pxr import Sdf, Usd

    src = write_stage(tmp_path / "s.usda", [
        {"name": "floor", "faces": [square(0, 0, 0, 2, "y")], "albedo": (0.5, 0.5, 0.5)},
        {"name": "lamp", "faces": [square(0, 1, 0, 0.5, "y", flip=True)], "albedo": (0, 0, 0),
         "emission": (4, 4, 4)}])
    stage = Usd.Stage.Open(src)
    start = 2.0
    stage.SetStartTimeCode(start)
    stage.GetRootLayer().Save()
    out = tmp_path / "s.radiosity.usda"
    res = usdrad.bake(src, str(out), level=0, samples=2, progress=False)
    assert not [w for w in res.warnings if "animates" in w]
    rec = Sdf.Layer.FindOrOpen(str(out)).customLayerData["usdrad"]
    assert rec["timeCode"] == start and rec["timeCodeFrom"] == "startTimeCode"
