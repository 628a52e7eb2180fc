"""Blender (bpy) as a real client: the steps of ``docs/consumers.md``, run as written.

The docs' ``usdrad bake ... --compose ... --compose-preview`` command bakes the Cornell box
(as written: constant, a uniform primvar; and with ``--basis bilinear`` and
``--basis legendre:1`` appended: vertex and faceVarying), and their Python snippet
imports each wrapper into Blender in a separate process (``tests/support/blender_client.py``
under the Python that has ``bpy``: bpy 5.0 pins numpy < 2, so it lives in its own virtual
environment, ``.venv-blender`` or ``$USDRAD_BLENDER_PYTHON``). Checked against pxr's reading
of the same wrapper: topology, attribute domains and values, world-space size in metres,
camera placement, the preview material, and a Cycles render (no bounces, under a white
world of radiance 1) of the preview equal to B/pi at the sampled pixels within 0.1 %.

Without bpy the module is skipped with the reason printed (pytest runs with ``-rs``); CI
sets ``USDRAD_REQUIRE_BLENDER=1`` (``.ci/run``), which turns the missing client into a
failure.
"""

from __future__ import annotations

import importlib.util
import json
import os
import re
import shlex
import shutil
import subprocess
import sys

import numpy as np
import pytest
from support.stages import STAGES

from usdrad import cli

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
DOC = os.path.join(REPO, "docs", "consumers.md")
CLIENT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "support", "blender_client.py")
#: One basis per interpolation: uniform, vertex, faceVarying.
BASES = ("constant", "bilinear", "legendre:1")
#: Render size of the Cycles check (pixels); each pixel is compared on its own.
RENDER = (48, 48)


def _blender_python() -> str:
    env = os.environ.get("USDRAD_BLENDER_PYTHON")
    if env:
        assert os.path.exists(env), f"USDRAD_BLENDER_PYTHON={env} does not exist"
        return env
    local = os.path.join(REPO, ".venv-blender", "bin", "python")
    if os.path.exists(local):
        return local
    if importlib.util.find_spec("bpy") is not None:
        return sys.executable
    message = ("bpy is not installed: python3.11 -m venv .venv-blender && "
               ".venv-blender/bin/pip install 'bpy==5.0.*' (or set USDRAD_BLENDER_PYTHON)")
    if os.environ.get("USDRAD_REQUIRE_BLENDER"):
        pytest.fail(message)
    pytest.skip(message)


def doc_blocks(kind: str) -> list[str]:
    """The fenced ``kind`` blocks of docs/consumers.md."""
    return re.findall(rf"```{kind}\n(.*?)```", open(DOC).read(), re.S)


@pytest.fixture(scope="module")
def client(tmp_path_factory):
    """Bake and compose as the docs say, import into Blender as the docs say."""
    python = _blender_python()
    (command,) = [line for block in doc_blocks("bash") for line in block.splitlines()
                  if line.startswith("usdrad bake")]
    (snippet,) = doc_blocks("python")
    root = tmp_path_factory.mktemp("blender")
    jobs, wrappers = [], {}
    for basis in BASES:
        d = root / basis.replace(":", "")
        (d / "stages").mkdir(parents=True)
        shutil.copy(os.path.join(STAGES, "cornell_box.usda"), d / "stages")
        argv = shlex.split(command)[1:] + (["--basis", basis] if basis != "constant" else [])
        here = os.getcwd()
        os.chdir(d)
        try:
            assert cli.main(argv + ["-q"]) == 0
        finally:
            os.chdir(here)
        wrapper = d / "stages" / "cornell_box.baked.usda"
        assert wrapper.exists()
        wrappers[basis] = str(wrapper)
        jobs.append({"name": basis.replace(":", ""), "cwd": str(d), "render": list(RENDER)})
    # the bake layer alone: only overs, nothing to import
    alone = root / "alone"
    alone.mkdir()
    shutil.copy(root / "constant" / "stages" / "cornell_box.radiosity.usda", alone)
    jobs.append({"name": "alone", "cwd": str(alone), "filepath": "cornell_box.radiosity.usda"})
    out = root / "out"
    out.mkdir()
    req = root / "request.json"
    req.write_text(json.dumps({"out": str(out), "import_code": snippet, "jobs": jobs}))
    run = subprocess.run([python, CLIENT, str(req)], capture_output=True, text=True,
                         timeout=600)
    assert run.returncode == 0, run.stdout[-3000:] + run.stderr[-3000:]
    got = {}
    for job in jobs:
        with open(out / f"{job['name']}.json") as f:
            info = json.load(f)
        key = next((b for b in BASES if b.replace(":", "") == job["name"]), job["name"])
        got[key] = (info, dict(np.load(out / f"{job['name']}.npz")),
                    str(out / f"{job['name']}.exr"))
    return wrappers, got


def _pxr(wrapper: str) -> dict:
    """What pxr composes from the wrapper: per baked mesh, world points in metres (Blender's
    Z-up frame), counts, indices and primvars; the camera; the stage metadata."""
    from pxr import Gf, Usd, UsdGeom

    stage = Usd.Stage.Open(wrapper)
    mpu = UsdGeom.GetStageMetersPerUnit(stage)
    up = UsdGeom.GetStageUpAxis(stage)
    # Blender is Z-up: a Y-up stage turns +90 degrees about X, (x, y, z) -> (x, -z, y)
    axes = np.array([[1, 0, 0], [0, 0, -1], [0, 1, 0]], float) if up == "Y" else np.eye(3)
    cache = UsdGeom.XformCache()
    meshes = {}
    for prim in stage.Traverse():
        if not prim.IsA(UsdGeom.Mesh):
            continue
        m = UsdGeom.Mesh(prim)
        xf = np.array(cache.GetLocalToWorldTransform(prim), float).reshape(4, 4)
        pts = np.asarray(m.GetPointsAttr().Get(), float) @ xf[:3, :3] + xf[3, :3]
        api = UsdGeom.PrimvarsAPI(prim)
        pvs = {}
        for name in ("radiosity", "radiosity:stderr", "usdradRadiance", "displayColor",
                     "usdrad:sourceFace"):
            pv = api.GetPrimvar(name)
            if pv and pv.HasValue():
                pvs[name] = (np.asarray(pv.ComputeFlattened(), float), str(pv.GetInterpolation()))
        meshes[prim.GetName()] = {
            "points": (pts * mpu) @ axes.T,
            "counts": np.asarray(m.GetFaceVertexCountsAttr().Get(), np.int64),
            "indices": np.asarray(m.GetFaceVertexIndicesAttr().Get(), np.int64),
            "primvars": pvs}
    (cam_prim,) = [p for p in stage.Traverse() if p.IsA(UsdGeom.Camera)]
    gf = UsdGeom.Camera(cam_prim).GetCamera(Usd.TimeCode.Default())
    fr = gf.frustum
    return {"meshes": meshes, "mpu": mpu, "axes": axes,
            "camera": {"position": axes @ (np.array(fr.GetPosition()) * mpu),
                       "direction": axes @ np.array(fr.ComputeViewDirection()),
                       "up": axes @ np.array(fr.ComputeUpVector()),
                       "vfov": np.radians(gf.GetFieldOfView(Gf.Camera.FOVVertical))}}


DOMAIN = {"uniform": "FACE", "vertex": "POINT", "faceVarying": "CORNER"}


@pytest.mark.parametrize("basis", BASES)
@pytest.mark.slow
def test_topology_and_size_in_metres_equal_pxr(client, basis):
    wrappers, got = client
    info, arrays, _ = got[basis]
    ref = _pxr(wrappers[basis])
    assert sorted(info["meshes"]) == sorted(ref["meshes"])
    assert info["unit_scale"] == 1.0
    for name, m in ref["meshes"].items():
        np.testing.assert_array_equal(arrays[f"{name}/counts"], m["counts"], err_msg=name)
        np.testing.assert_array_equal(arrays[f"{name}/indices"], m["indices"], err_msg=name)
        # world space in metres, Blender's axes: same points (float32 coordinates in mm)
        np.testing.assert_allclose(arrays[f"{name}/points"], m["points"], atol=2e-7, rtol=0,
                                   err_msg=name)
    lo = np.min([arrays[f"{n}/points"].min(0) for n in ref["meshes"]], axis=0)
    hi = np.max([arrays[f"{n}/points"].max(0) for n in ref["meshes"]], axis=0)
    # the Cornell box is 0.56 m wide and deep, 0.55 m high (not 5.6 m: units were converted)
    np.testing.assert_allclose(hi - lo, [0.5560, 0.5592, 0.5488], atol=1e-3)


@pytest.mark.parametrize("basis", BASES)
@pytest.mark.slow
def test_attributes_arrive_on_their_domains_with_pxr_values(client, basis):
    wrappers, got = client
    info, arrays, _ = got[basis]
    ref = _pxr(wrappers[basis])
    for name, m in ref["meshes"].items():
        attrs = info["meshes"][name]["attributes"]
        for pv, (values, interp) in m["primvars"].items():
            domain = DOMAIN[interp]
            if pv == "usdrad:sourceFace":
                assert attrs[pv] == ["FACE", "INT"]
                np.testing.assert_array_equal(arrays[f"{name}/attr/{pv}"], values)
                continue
            assert attrs[pv] == [domain, "FLOAT_COLOR"], (name, pv)
            np.testing.assert_array_equal(arrays[f"{name}/attr/{pv}"][:, :3],
                                          values.reshape(-1, 3), err_msg=f"{name} {pv}")
        interp = m["primvars"]["radiosity"][1]
        assert interp == {"constant": "uniform", "bilinear": "vertex"}.get(basis, "faceVarying")
        assert attrs["radiosity"][0] == DOMAIN[interp]
        # displayColor is a colour attribute the viewport can show (corner or point domain)
        assert attrs["displayColor"][0] == ("CORNER" if basis == "constant" else DOMAIN[interp])
        assert "displayColor" in info["meshes"][name]["color_attributes"]
        np.testing.assert_allclose(m["primvars"]["usdradRadiance"][0],
                                   m["primvars"]["radiosity"][0] / np.pi, rtol=1e-6)


@pytest.mark.parametrize("basis", BASES)
@pytest.mark.slow
def test_camera_is_where_the_stage_puts_it(client, basis):
    wrappers, got = client
    cam = got[basis][0]["camera"]
    ref = _pxr(wrappers[basis])["camera"]
    mw = np.array(cam["matrix_world"], float)
    np.testing.assert_allclose(mw[:3, 3], ref["position"], atol=1e-6)
    # a Blender camera looks along its local -Z, up its local +Y (the matrix carries the
    # root's 0.001 scale: normalise the columns)
    cols = mw[:3, :3] / np.linalg.norm(mw[:3, :3], axis=0)
    np.testing.assert_allclose(-cols[:, 2], ref["direction"], atol=1e-6)
    np.testing.assert_allclose(cols[:, 1], ref["up"], atol=1e-6)
    assert cam["angle_y"] == pytest.approx(ref["vfov"], abs=1e-5)
    # the camera sits in front of the box's open side, 0.8 m out (USD: z = -800 mm)
    np.testing.assert_allclose(mw[:3, 3], [0.278, 0.8, 0.273], atol=1e-6)


@pytest.mark.parametrize("basis", BASES)
@pytest.mark.slow
def test_preview_material_needs_no_shader_editing(client, basis):
    info = client[1][basis][0]
    mats = {m for mesh in info["meshes"].values() for m in mesh["materials"]}
    assert mats == {"Radiosity"}
    mat = info["materials"]["Radiosity"]
    p = mat["principled"]
    assert p["Base Color"][:3] == [0, 0, 0] and p["Specular Tint"][:3] == [0, 0, 0]
    assert p["IOR"] == 1.0 and p["Metallic"] == 0.0 and p["Alpha"] == 1.0
    assert p["Coat Weight"] == 0.0 and p["Transmission Weight"] == 0.0
    assert p["Emission Strength"] == 1.0
    assert ["ATTRIBUTE", "Color", "BSDF_PRINCIPLED", "Emission Color"] in mat["links"]
    assert ["ATTRIBUTE", "Attribute", "usdradRadiance"] in mat["nodes"]


@pytest.mark.parametrize("basis", BASES)
@pytest.mark.slow
def test_cycles_render_of_the_preview_is_b_over_pi(client, basis):
    """Each sampled pixel against B/pi at the surface point its centre ray hits, interpolated
    as Blender hands the mesh to Cycles (per loop triangle): within 0.1 %. Sampled: pixels
    whose five rays (centre and a quarter pixel either way) hit one face and whose value varies
    by at most 5 % between them. Cycles' single sample lands within the pixel filter's
    half-width of the centre (0.005 px, a fiftieth of a quarter pixel), where such a pixel's
    value differs from the centre's by at most 0.1 %; the excluded pixels straddle edges or
    see a bilinear face edge-on or near a zero crossing of its overshoot."""
    import OpenImageIO as oiio

    wrappers, got = client
    info, arrays, exr = got[basis]
    ref = _pxr(wrappers[basis])
    img = oiio.ImageBuf(exr).get_pixels(oiio.FLOAT)[..., :3].astype(float)
    h, w = arrays["pixels/shape"]
    assert img.shape == (h, w, 3)
    names = list(arrays["pixels/names"])
    obj, face = arrays["pixels/object"], arrays["pixels/face"]
    loops, bary = arrays["pixels/loops"], arrays["pixels/bary"]
    expect = np.zeros(obj.shape + (3,))
    for j, name in enumerate(names):
        values, interp = ref["meshes"][name]["primvars"]["usdradRadiance"]
        idx = ref["meshes"][name]["indices"]
        sel = obj == j
        if interp == "uniform":
            expect[sel] = values[face[sel]]
        else:
            rows = idx[loops[sel]] if interp == "vertex" else loops[sel]
            expect[sel] = np.einsum("pk,pkc->pc", bary[sel], values[rows])
    hit = obj[:, 0] >= 0
    same = np.all(obj == obj[:, :1], 1) & np.all(face == face[:, :1], 1)
    scale = np.abs(expect[:, 0]).max(1)
    smooth = np.abs(expect[:, 1:] - expect[:, :1]).max((1, 2)) <= 0.05 * scale
    sampled = hit & same & smooth & (scale > 0)
    assert sampled.sum() >= 0.3 * hit.sum(), (sampled.sum(), hit.sum())
    pix = img.reshape(-1, 3)
    err = np.abs(pix[sampled] - expect[sampled, 0]).max(1) / scale[sampled]
    assert err.max() <= 1e-3, (basis, float(err.max()), float(np.median(err)))
    # and the whole picture: the mean ratio of rendered to expected radiance is 1
    ratio = pix[sampled].sum() / expect[sampled, 0].sum()
    assert ratio == pytest.approx(1.0, abs=1e-4)
    # pixels that see no mesh show the white world (radiance 1), which lights every surface
    # too: the preview material adds nothing of it
    assert (~hit).sum() > 0 and np.all(pix[~hit] == 1)


@pytest.mark.slow
def test_the_bake_layer_alone_imports_nothing(client):
    info = client[1]["alone"][0]
    assert info["meshes"] == {} and not [o for o in info["objects"].values() if o[0] == "MESH"]
