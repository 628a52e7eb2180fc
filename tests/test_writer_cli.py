"""The delta layer and the command line: composition, topology, subsets, provenance, exits."""

from __future__ import annotations

import hashlib
import shutil
import subprocess
import sys

import numpy as np
import pytest
from support.stages import STAGES, square, write_stage

import usdrad
from usdrad.writer import validate as usdvalidate


def sha(path):
    return hashlib.sha256(open(path, "rb").read()).hexdigest()


def composed(bake, src):
    from pxr import Sdf, Usd

    root = Sdf.Layer.CreateAnonymous("c.usda")
    root.subLayerPaths = [str(bake), str(src)]
    return Usd.Stage.Open(root)


@pytest.fixture(scope="module")
def cornell(tmp_path_factory):
    d = tmp_path_factory.mktemp("cb")
    src = shutil.copy(f"{STAGES}/cornell_box.usda", d / "cornell_box.usda")
    before = sha(src)
    r = usdrad.bake(str(src), level=1, samples=16, progress=False)
    return src, r, before


def test_default_output_beside_input_and_input_untouched(cornell):
    src, r, before = cornell
    assert r.output == str(src).replace(".usda", ".radiosity.usda")
    assert sha(src) == before


def test_bake_layer_is_a_pure_delta_that_composes(cornell):
    from pxr import Sdf, UsdGeom

    src, r, _ = cornell
    layer = Sdf.Layer.FindOrOpen(r.output)
    assert list(layer.subLayerPaths) == []
    for spec in layer.rootPrims:
        assert spec.specifier == Sdf.SpecifierOver
    st = composed(r.output, src)
    floor = UsdGeom.Mesh(st.GetPrimAtPath("/World/Geom/floor"))
    assert floor.GetSubdivisionSchemeAttr().Get() == "none"
    n_faces = len(floor.GetFaceVertexCountsAttr().Get())
    assert n_faces == 4  # level 1
    pv = UsdGeom.PrimvarsAPI(floor).GetPrimvar("radiosity")
    assert pv.GetInterpolation() == "uniform" and len(pv.Get()) == n_faces
    sf = UsdGeom.PrimvarsAPI(floor).GetPrimvar("usdrad:sourceFace").Get()
    assert list(sf) == [0, 0, 0, 0]
    assert usdvalidate.validate(r.output, str(src)) == []


def test_stage_metadata_and_provenance(cornell):
    from pxr import Sdf

    src, r, _ = cornell
    layer = Sdf.Layer.FindOrOpen(r.output)
    assert layer.pseudoRoot.GetInfo("metersPerUnit") == pytest.approx(0.001)
    assert layer.pseudoRoot.GetInfo("upAxis") == "Y"
    assert layer.defaultPrim == "World"
    info = layer.customLayerData["usdrad"]
    for key in ("version", "source", "basis", "level", "samples", "seed", "timeCode",
                "wallSeconds", "rays"):
        assert key in info
    assert info["rays"] == r.rays > 0 and info["level"] == 1


def test_bilinear_writes_vertex_primvars_and_usdc(tmp_path):
    from pxr import UsdGeom

    src = shutil.copy(f"{STAGES}/shadow_edge.usda", tmp_path / "s.usda")
    out = tmp_path / "s.bake.usdc"
    usdrad.bake(str(src), str(out), basis="bilinear", level=2, samples=16, progress=False)
    st = composed(out, src)  # keep the stage alive while its prims are used
    floor = UsdGeom.Mesh(st.GetPrimAtPath("/World/Geom/floor"))
    pv = UsdGeom.PrimvarsAPI(floor).GetPrimvar("radiosity")
    assert pv.GetInterpolation() == "vertex"
    assert len(pv.Get()) == len(floor.GetPointsAttr().Get()) == 25
    assert open(out, "rb").read(8) == b"PXR-USDC"


def test_instances_deinstanced_subsets_remapped(tmp_path):
    from pxr import Sdf, UsdGeom

    src = shutil.copy(f"{STAGES}/instanced.usda", tmp_path / "i.usda")
    r = usdrad.bake(str(src), level=1, samples=16, progress=False)
    layer = Sdf.Layer.FindOrOpen(r.output)
    assert layer.GetPrimAtPath("/World/Crates/crate_0").instanceable is False
    st = composed(r.output, src)
    means = []
    for i in range(3):
        box = st.GetPrimAtPath(f"/World/Crates/crate_{i}/box")
        assert not box.IsInstanceProxy()
        sf = np.array(UsdGeom.PrimvarsAPI(box).GetPrimvar("usdrad:sourceFace").Get())
        caps = UsdGeom.Subset(st.GetPrimAtPath(f"/World/Crates/crate_{i}/box/caps"))
        idx = np.array(caps.GetIndicesAttr().Get())
        assert sorted(idx.tolist()) == np.flatnonzero(np.isin(sf, [0, 1])).tolist()
        means.append(np.array(UsdGeom.PrimvarsAPI(box).GetPrimvar("radiosity").Get()).mean())
    assert len(set(np.round(means, 6))) == 3  # each instance lit where it stands
    assert usdvalidate.validate(r.output, str(src)) == []


def test_face_varying_primvars_are_resampled(tmp_path):
    from pxr import Sdf, Usd, UsdGeom

    path = write_stage(tmp_path / "uv.usda", [
        dict(name="floor", faces=[square(0, 0, 0, 1)], albedo=(.5, .5, .5)),
        dict(name="lamp", faces=[square(0, 1, 0, .2, flip=True)], albedo=(0, 0, 0),
             emission=(1, 1, 1))])
    st = Usd.Stage.Open(path)
    pv = UsdGeom.PrimvarsAPI(st.GetPrimAtPath("/World/floor")).CreatePrimvar(
        "st", Sdf.ValueTypeNames.TexCoord2fArray, UsdGeom.Tokens.faceVarying)
    pv.Set([(0, 0), (1, 0), (1, 1), (0, 1)])
    st.Save()
    r = usdrad.bake(path, level=2, samples=4, progress=False)
    st = composed(r.output, path)
    floor = st.GetPrimAtPath("/World/floor")
    uv = np.array(UsdGeom.PrimvarsAPI(floor).GetPrimvar("st").Get())
    assert uv.shape == (16 * 4, 2)
    assert set(np.round(uv.ravel(), 6)) == {0.0, 0.25, 0.5, 0.75, 1.0}


def run_cli(*args):
    return subprocess.run([sys.executable, "-m", "usdrad.cli", *args], capture_output=True,
                          text=True, timeout=300)


def test_cli_help_names_every_flag():
    out = run_cli("bake", "--help")
    assert out.returncode == 0
    for flag in ("--output", "--basis", "--level", "--samples", "--seed", "--threads", "--time"):
        assert flag in out.stdout


def test_cli_bake_prints_summary(tmp_path):
    src = shutil.copy(f"{STAGES}/furnace.usda", tmp_path / "f.usda")
    out = run_cli("bake", str(src), "--level", "1", "--samples", "16")
    assert out.returncode == 0, out.stderr
    assert "elements" in out.stderr and "rays/s" in out.stderr and "stderr" in out.stderr


@pytest.mark.parametrize("case", ["missing", "same", "malformed"])
@pytest.mark.slow
def test_cli_user_errors_are_one_line_exit_2(tmp_path, case):
    src = shutil.copy(f"{STAGES}/furnace.usda", tmp_path / "f.usda")
    before = sha(src)
    if case == "missing":
        args = ["bake", str(tmp_path / "nope.usda")]
    elif case == "same":
        args = ["bake", str(src), "-o", str(src)]
    else:
        bad = tmp_path / "bad.usda"
        bad.write_text("#usda 1.0\ndef Mesh \"m\" {\n  point3f[] points = [(0, 0\n")
        args = ["bake", str(bad)]
    out = run_cli(*args)
    assert out.returncode == 2
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("usdrad: error: ")
    assert "Traceback" not in out.stderr
    assert sha(src) == before
    assert not list(tmp_path.glob("*.radiosity.usda"))


def test_auto_level_follows_patch_size(tmp_path):
    from usdrad.plan import auto_levels
    from usdrad.usd import read as usdread

    path = write_stage(tmp_path / "a.usda", [
        dict(name="floor", faces=[square(0, 0, 0, 4.0)], albedo=(.5, .5, .5)),
        dict(name="pebble", faces=[square(1, 0.01, 1, 0.01)], albedo=(.5, .5, .5)),
        dict(name="lamp", faces=[square(0, 2, 0, 0.5, flip=True)], albedo=(0, 0, 0),
             emission=(1, 1, 1))])
    s = usdread.read_stage(path)
    lv = dict(zip([p.path for p in s.prims], auto_levels(s)[s.prim].tolist()))
    # diagonal 6, elements about 6/32 across: the 4 m floor splits 2^4 ways, the 1 cm pebble
    # stays whole, the 0.5 m lamp in between
    assert lv["/World/floor"] == 4 and lv["/World/pebble"] == 0 and 0 < lv["/World/lamp"] < 4
    r = usdrad.bake(path, write=False, samples=4, progress=False)
    assert len(r.elements) == sum(4 ** v for v in auto_levels(s).tolist())
