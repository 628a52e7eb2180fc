"""RadiosityAPI: generated files in sync, per-prim overrides, and the unregistered path."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys

import numpy as np
from support.stages import square, write_stage

import usdrad

SCHEMAS = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "schemas")


def plug_info(path):
    """plugInfo.json allows '#' comment lines, which json does not."""
    with open(path) as f:
        text = "".join(line for line in f if not line.lstrip().startswith("#"))
    return json.loads(text)["Plugins"][0]


def test_generated_files_match_schema_usda(tmp_path):
    shutil.copy(os.path.join(SCHEMAS, "schema.usda"), tmp_path / "schema.usda")
    out = subprocess.run([sys.executable, "-m", "pxr.Usd.usdGenSchema",
                          str(tmp_path / "schema.usda"), str(tmp_path)],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    with open(tmp_path / "generatedSchema.usda") as a, \
            open(os.path.join(SCHEMAS, "generatedSchema.usda")) as b:
        assert a.read() == b.read(), "run: python -m pxr.Usd.usdGenSchema schemas/schema.usda schemas"
    fresh = plug_info(tmp_path / "plugInfo.json")
    ours = plug_info(os.path.join(SCHEMAS, "plugInfo.json"))
    assert fresh["Info"]["Types"] == ours["Info"]["Types"]
    assert ours["Root"] == "." and ours["ResourcePath"] == "."


def _stage(tmp_path, plain=False):
    from pxr import Sdf, Usd

    path = write_stage(tmp_path / "s.usda", [
        dict(name="floor", faces=[square(0, 0, 0, 1)], albedo=(.5, .5, .5)),
        dict(name="prop", faces=[square(0.3, 0.1, 0.3, 0.1)], albedo=(.5, .5, .5)),
        dict(name="wall", faces=[square(0, 0.5, -0.5, 1, axis="z")], albedo=(.5, .5, .5)),
        dict(name="lamp", faces=[square(0, 1, 0, 0.2, flip=True)], albedo=(0, 0, 0),
             emission=(5, 5, 5))])
    st = Usd.Stage.Open(path)
    for name, attrs in (("prop", {"usdrad:bake": (Sdf.ValueTypeNames.Bool, False)}),
                        ("wall", {"usdrad:basis": (Sdf.ValueTypeNames.Token, "bilinear"),
                                  "usdrad:samples": (Sdf.ValueTypeNames.Int, 4)}),
                        ("floor", {"usdrad:maxLevel": (Sdf.ValueTypeNames.Int, 1)})):
        prim = st.GetPrimAtPath(f"/World/{name}")
        if not plain:
            prim.AddAppliedSchema("RadiosityAPI")
        for attr, (tn, v) in attrs.items():
            prim.CreateAttribute(attr, tn).Set(v)
    st.Save()
    return path


def _check(out, src):
    from pxr import Sdf, Usd, UsdGeom

    root = Sdf.Layer.CreateAnonymous("c.usda")
    root.subLayerPaths = [out, src]
    st = Usd.Stage.Open(root)
    layer = Sdf.Layer.FindOrOpen(out)
    assert not layer.GetPrimAtPath("/World/prop")  # bake off: occluder only
    wall = UsdGeom.PrimvarsAPI(st.GetPrimAtPath("/World/wall")).GetPrimvar("radiosity")
    assert wall.GetInterpolation() == "vertex"
    floor = UsdGeom.Mesh(st.GetPrimAtPath("/World/floor"))
    assert len(floor.GetFaceVertexCountsAttr().Get()) == 4  # level 3 clamped to maxLevel 1
    lamp = UsdGeom.Mesh(st.GetPrimAtPath("/World/lamp"))
    assert len(lamp.GetFaceVertexCountsAttr().Get()) == 64


def test_per_prim_settings_override_the_command_line(tmp_path):
    src = _stage(tmp_path)
    r = usdrad.bake(src, level=3, samples=16, progress=False)
    _check(r.output, src)
    wall = [p.basis for p in r.parts]
    assert wall == ["bilinear", "constant"]
    assert r.provenance["bases"] == "bilinear, constant"


def test_plain_attributes_work_without_the_schema(tmp_path):
    src = _stage(tmp_path, plain=True)
    out = str(tmp_path / "o.usda")
    env = dict(os.environ, USDRAD_NO_SCHEMA="1")
    run = subprocess.run([sys.executable, "-m", "usdrad.cli", "bake", src, "-o", out,
                          "--level", "3", "--samples", "16"], env=env, capture_output=True,
                         text=True, timeout=300)
    assert run.returncode == 0, run.stderr
    _check(out, src)


def test_adaptive_respects_per_prim_tolerance(tmp_path):
    src = _stage(tmp_path)
    r = usdrad.bake(src, write=False, adaptive=True, samples=16, max_level=5, progress=False)
    s = r.scene
    floor = [p.path for p in s.prims].index("/World/floor")
    levels = np.concatenate([p.elements.level[s.prim[p.elements.patch] == floor] for p in r.parts])
    assert levels.max() <= 1
