"""Property tests: random meshes never crash the reader or the writer; random command lines
and small random stages never end in an internal error (exit 1) or a traceback.

A random mesh (any point count, NaN / inf coordinates, repeated and out-of-range indices,
faces of 0 to 7 corners, holes, either orientation, odd albedo and emission) sits beside a
valid emitter. Reading it either gives a scene whose arrays are sane or raises UsdradError;
a scene that reads always bakes and writes a layer that validates and composes."""

from __future__ import annotations

import os
import tempfile

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import usdrad
from usdrad import cli
from usdrad.errors import UsdradError
from usdrad.usd.read import read_stage
from usdrad.writer import validate as usdvalidate

coord = st.one_of(st.sampled_from([0.0, 1.0, -1.0, 0.5, 1e-9, 1e6]),
                  st.floats(-2, 2, allow_nan=False, width=32),
                  st.sampled_from([float("nan"), float("inf"), -float("inf")]))


#: Points in general position (faces on them are rarely degenerate).
POOL = [tuple(p) for p in np.random.default_rng(1).uniform(-1, 1, (12, 3)).round(3)]


@st.composite
def meshes(draw):
    n = draw(st.integers(0, 9))
    finite = draw(st.integers(0, 3)) > 0
    c = st.floats(-2, 2, allow_nan=False, width=32) if finite else coord
    points = [draw(st.sampled_from(POOL)) if draw(st.booleans()) else
              tuple(draw(c) for _ in range(3)) for _ in range(n)]
    face = st.lists(st.integers(-1, n), min_size=0, max_size=7)
    if n >= 3:                               # plus many plain triangles and quads
        face = st.one_of(st.lists(st.integers(0, n - 1), min_size=3, max_size=min(4, n),
                                  unique=True), face)
    faces = draw(st.lists(face, min_size=draw(st.sampled_from([0, 1, 1, 1])), max_size=6))
    if draw(st.integers(0, 3)) > 0:          # mostly valid indices
        faces = [[i % n for i in f] if n else f for f in faces]
    counts = [len(f) for f in faces]
    if faces and draw(st.integers(0, 19)) == 0:
        counts[0] += draw(st.sampled_from([-1, 1]))
    return dict(
        points=points, counts=counts, indices=[i for f in faces for i in f],
        holes=draw(st.lists(st.integers(-1, len(faces)), max_size=2)),
        left=draw(st.booleans()), double=draw(st.booleans()),
        albedo=tuple(draw(st.sampled_from([0.0, 0.3, 0.99] * 4 + [1.0, -0.1]))
                     for _ in range(3)),
        emission=tuple(draw(st.sampled_from([0.0] * 8 + [2.0] * 3 + [-1.0])) for _ in range(3)),
        basis=draw(st.sampled_from(["constant", "bilinear", "bilinear-nodal"])),
        level=draw(st.integers(0, 1)))


def _write(path, m):
    from pxr import Gf, Sdf, Usd, UsdGeom, UsdShade

    stage = Usd.Stage.CreateNew(path)
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    UsdGeom.SetStageUpAxis(stage, "Y")
    stage.SetDefaultPrim(UsdGeom.Xform.Define(stage, "/World").GetPrim())

    def material(name, albedo, emission):
        mat = UsdShade.Material.Define(stage, f"/World/Looks/{name}")
        sh = UsdShade.Shader.Define(stage, f"/World/Looks/{name}/s")
        sh.CreateIdAttr("UsdPreviewSurface")
        sh.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).Set(Gf.Vec3f(*albedo))
        sh.CreateInput("emissiveColor", Sdf.ValueTypeNames.Color3f).Set(Gf.Vec3f(*emission))
        mat.CreateSurfaceOutput().ConnectToSource(sh.ConnectableAPI(), "surface")
        return mat

    lamp = UsdGeom.Mesh.Define(stage, "/World/lamp")
    lamp.CreatePointsAttr([(-0.5, 3, -0.5), (0.5, 3, -0.5), (0.5, 3, 0.5), (-0.5, 3, 0.5)])
    lamp.CreateFaceVertexCountsAttr([4])
    lamp.CreateFaceVertexIndicesAttr([0, 1, 2, 3])
    UsdShade.MaterialBindingAPI.Apply(lamp.GetPrim()).Bind(material("lamp", (0, 0, 0), (5, 5, 5)))
    mesh = UsdGeom.Mesh.Define(stage, "/World/fuzz")
    mesh.CreatePointsAttr([Gf.Vec3f(*p) for p in m["points"]])
    mesh.CreateFaceVertexCountsAttr(m["counts"])
    mesh.CreateFaceVertexIndicesAttr(m["indices"])
    mesh.CreateHoleIndicesAttr(m["holes"])
    mesh.CreateOrientationAttr("leftHanded" if m["left"] else "rightHanded")
    mesh.CreateDoubleSidedAttr(m["double"])
    UsdShade.MaterialBindingAPI.Apply(mesh.GetPrim()).Bind(
        material("fuzz", m["albedo"], m["emission"]))
    stage.GetRootLayer().Save()


@settings(max_examples=100, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow])
@given(meshes())
def test_random_meshes_never_crash_reader_or_writer(m):
    with tempfile.TemporaryDirectory() as d:
        src = os.path.join(d, "fuzz.usda")
        _write(src, m)
        before = open(src, "rb").read()
        try:
            scene = read_stage(src)
        except UsdradError as exc:
            assert str(exc).startswith(src)           # names the file
            assert "\n" not in str(exc)
            return
        assert np.all(np.isfinite(scene.corners)) and np.all(np.isfinite(scene.corners_local))
        assert np.all((scene.albedo >= 0) & (scene.albedo < 1))
        assert np.all(scene.emission >= 0)
        assert np.all((scene.prim >= 0) & (scene.prim < len(scene.prims)))
        out = os.path.join(d, "fuzz.radiosity.usda")
        res = usdrad.bake(src, out, basis=m["basis"], level=m["level"], samples=2,
                          progress=False)
        assert np.all(np.isfinite(res.field.values))
        assert usdvalidate.validate(out, src) == []
        assert open(src, "rb").read() == before


# --------------------------------------------------------------------------- the command line

#: Hostile values for each flag; the valid ones among them are cheap (a bake stays < 1 s).
HOSTILE_INT = ["-1", "0", str(2**63), str(2**64), str(-2**70), "1e3", "nan", "abc", ""]
FLAG_VALUES = {
    "bake": {
        "--level": ["0", "1", "auto", *HOSTILE_INT], "--samples": ["1", "2", *HOSTILE_INT],
        "--seed": ["0", str(2**64 - 1), *HOSTILE_INT], "--threads": ["1", "2", *HOSTILE_INT],
        "--time": ["0", "nan", "inf", "-inf", "1e308", "x"],
        "--basis": ["constant", "bilinear", "legendre:1", "legendre:9", "haar:2", "haar:0.1",
                    "cubic", ""],
        "--method": ["pathtrace", "gather", "galerkin", "magic"],
        "--tolerance": ["0.1", "-1", "nan", "inf", "0"],
        "--min-level": ["0", "1", *HOSTILE_INT], "--max-level": ["1", "2", *HOSTILE_INT],
        "--max-elements": ["4", *HOSTILE_INT], "--max-samples-factor": ["2", *HOSTILE_INT],
        "--coarse-level": ["0", *HOSTILE_INT], "--allocation": ["element", "area", "x"],
        "--workers": ["0", "-1"], "--norm": ["local", "mean", "x"],
        "--solver": ["auto", "jacobi", "x"],
    },
    "report": {
        "--levels": ["0", "0,1", "-1", "99", "abc", "1,,x"],
        "--samples": ["2", "2,3", "0", str(2**63), "abc"],
        "--methods": ["pathtrace", "magic"], "--bases": ["constant", "cubic"],
        "--reference-level": ["1", "-3", "99", "x"], "--reference-samples": ["4", "0", "x"],
        "--seed": ["0", "-1", str(2**64)], "--threads": ["1", "-1"],
        "--time": ["0", "nan", "inf"],
    },
    "render": {
        "--width": ["16", "-1", "0", str(2**40), "x"], "--exposure": ["0", "nan", "inf",
                                                                      "5000", "-5000"],
        "--time": ["nan", "inf", "0"], "--coarse-level": ["0", "-1", "99"],
        "--camera": ["/nope", "not a path", ""], "--tonemap": ["clip", "x"],
    },
}
SWITCHES = {"bake": ["--adaptive", "--clamp", "--no-validate", "--preview",
                     "--expand-instancers"],
            "report": ["--no-files"], "render": ["--compare", "--edges", "--no-exr"]}


@st.composite
def command_lines(draw):
    cmd = draw(st.sampled_from(sorted(FLAG_VALUES)))
    flags = draw(st.lists(st.sampled_from(sorted(FLAG_VALUES[cmd])), max_size=4, unique=True))
    args = [x for f in flags for x in (f, draw(st.sampled_from(FLAG_VALUES[cmd][f])))]
    args += draw(st.lists(st.sampled_from(SWITCHES[cmd]), max_size=2, unique=True))
    return cmd, args


@pytest.fixture(scope="module")
def fuzz_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("fuzz_cli")
    src = _stage_text(d, 'def RectLight "L" {\n float inputs:intensity = 5\n'
                      ' float3 xformOp:translate = (0, 2, 0)\n'
                      ' float3 xformOp:rotateXYZ = (-90, 0, 0)\n'
                      ' uniform token[] xformOpOrder = ["xformOp:translate", '
                      '"xformOp:rotateXYZ"]\n }\n')
    assert cli.main(["bake", src, "--level", "1", "--samples", "2", "-q"]) == 0
    return d, src


def _stage_text(d, light, floor_extra="", scale=1.0):
    text = f"""#usda 1.0
(
    defaultPrim = "World"
    metersPerUnit = 1
    upAxis = "Y"
)
def Xform "World"
{{
    double3 xformOp:scale = ({scale!r}, {scale!r}, {scale!r})
    uniform token[] xformOpOrder = ["xformOp:scale"]
    def Mesh "floor"
    {{
        int[] faceVertexCounts = [4]
        int[] faceVertexIndices = [0, 1, 2, 3]
        point3f[] points = [(-1, 0, 1), (1, 0, 1), (1, 0, -1), (-1, 0, -1)]
        uniform token subdivisionScheme = "none"
        color3f[] primvars:displayColor = [(0.5, 0.5, 0.5)]
        {floor_extra}
    }}
    {light}
}}
"""
    path = os.path.join(str(d), "scene.usda")
    with open(path, "w") as f:
        f.write(text)
    return path


def _exit(argv) -> int:
    try:
        return cli.main(argv)
    except SystemExit as exc:        # argparse refusing a flag: its own exit 2 and usage
        return int(exc.code or 0)


@settings(max_examples=150, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
@given(command_lines())
@pytest.mark.slow
def test_random_flags_never_crash(fuzz_dir, capfd, line):
    d, src = fuzz_dir
    cmd, args = line
    target = {"bake": [src, "-o", os.path.join(str(d), "out.usda")],
              "report": [src, "--csv", os.path.join(str(d), "r.csv"), "--markdown",
                         os.path.join(str(d), "r.md"), "--chart", os.path.join(str(d), "r.png")],
              "render": [src, os.path.join(str(d), "scene.radiosity.usda"), "-o",
                         os.path.join(str(d), "r.png")]}[cmd]
    if cmd == "render" and "--width" not in args:
        args = args + ["--width", "16"]
    if cmd == "bake" and "--level" not in args:
        args = args + ["--level", "0"]
    if cmd == "bake" and "--samples" not in args:
        args = args + ["--samples", "2"]
    if cmd == "report":
        args = (["--levels", "0"] if "--levels" not in args else []) + \
            (["--samples", "2"] if "--samples" not in args else []) + args
    before = open(src, "rb").read()
    capfd.readouterr()
    rc = _exit([cmd, *target, *args])
    err = capfd.readouterr().err
    assert rc in (0, 2), (cmd, args, err)
    assert "Traceback" not in err and "internal error" not in err, (cmd, args, err)
    assert open(src, "rb").read() == before


LIGHT_KINDS = ["RectLight", "DiskLight", "SphereLight", "DistantLight", "DomeLight"]
LIGHT_ATTRS = {
    "float inputs:intensity": ["0", "1", "-1", "1e38", "nan", "inf"],
    "float inputs:exposure": ["0", "2000", "-2000", "nan"],
    "string inputs:intensity": ['"bright"'],
    "color3f inputs:color": ["(1, 1, 1)", "(0, 0, 0)", "(-1, 0, 0)", "(nan, 1, 1)"],
    "float inputs:width": ["0", "1", "-1", "1e30"], "float inputs:height": ["0", "1"],
    "float inputs:radius": ["0", "0.5", "-1"], "bool inputs:normalize": ["0", "1"],
    "float inputs:angle": ["0", "0.5", "-5", "400"],
}
FLOOR_EXTRA = ["", 'bool usdrad:bake = false', 'string usdrad:basis = "cubic"',
               'int usdrad:samples = -3', 'int[] holeIndices = [0]',
               'uniform token orientation = "leftHanded"',
               'rel material:binding = </Nope>']


@st.composite
def light_stages(draw):
    kind = draw(st.sampled_from(LIGHT_KINDS))
    attrs = draw(st.lists(st.sampled_from(sorted(LIGHT_ATTRS)), max_size=3, unique=True))
    body = "\n".join(f" {a} = {draw(st.sampled_from(LIGHT_ATTRS[a]))}" for a in attrs)
    light = (f'def {kind} "L" {{\n{body}\n float3 xformOp:translate = (0, 2, 0)\n'
             f' float3 xformOp:rotateXYZ = (-90, 0, 0)\n uniform token[] xformOpOrder = '
             f'["xformOp:translate", "xformOp:rotateXYZ"]\n }}')
    scale = draw(st.sampled_from([1.0, 1e-30, 1e30, 1e-70, 1e70, 0.0, -1.0]))
    return light, draw(st.sampled_from(FLOOR_EXTRA)), scale


@settings(max_examples=40, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
@given(light_stages())
def test_random_small_stages_never_crash(tmp_path_factory, capfd, stage):
    light, extra, scale = stage
    d = tmp_path_factory.mktemp("fuzz_stage")
    src = _stage_text(d, light, extra, scale)
    if "usdrad:" in extra:      # RadiosityAPI attributes are read where the schema is applied
        text = open(src).read().replace('def Mesh "floor"',
                                        'def Mesh "floor" (prepend apiSchemas = '
                                        '["RadiosityAPI"])')
        open(src, "w").write(text)
    before = open(src, "rb").read()
    out = os.path.join(str(d), "out.usda")
    capfd.readouterr()
    rc = _exit(["bake", src, "-o", out, "--level", "0", "--samples", "2"])
    err = capfd.readouterr().err
    assert rc in (0, 2), (stage, err)
    assert "Traceback" not in err and "internal error" not in err, (stage, err)
    assert "RuntimeWarning" not in err, (stage, err)
    assert open(src, "rb").read() == before
    if rc == 0:
        assert "nan" not in open(out).read().lower().replace("nano", "")
    else:
        assert not os.path.exists(out) and len(err.strip().splitlines()) == 1, err


# --------------------------------------------------------------------------- the API's types

#: Values of the types a caller might pass by mistake for a path or for the settings.
WRONG = st.one_of(st.integers(), st.floats(), st.binary(max_size=6), st.booleans(),
                  st.lists(st.integers(), max_size=2), st.tuples(st.integers()),
                  st.dictionaries(st.text(max_size=3), st.integers(), max_size=2),
                  st.just(object()), st.just(1j), st.just(bytearray(b"x.usda")))


@pytest.fixture(scope="module")
def api_files(tmp_path_factory):
    from support.hostile import FAST, good_stage

    d = tmp_path_factory.mktemp("api")
    src = good_stage(str(d))
    bake = str(d / "b.usda")
    assert cli.main(["bake", src, "-o", bake, *FAST, "-q"]) == 0
    return d, src, bake


def _api_calls(d, src, bake):
    """(function, its keyword arguments with valid values, the arguments that are paths)."""
    from usdrad import bakeinfo, render, report
    from usdrad.writer import wrapper

    return {
        "bake": (usdrad.bake, dict(stage_path=src, output=str(d / "x.usda"), settings=None,
                                   write=False), ("stage_path", "output", "settings", "write",
                                                  "progress")),
        "write_wrapper": (wrapper.write_wrapper, dict(bake=bake, output=str(d / "w.usda"),
                                                      source=src), ("bake", "output", "source")),
        "inspect_bake": (bakeinfo.inspect_bake, dict(path=bake), ("path",)),
        "render_files": (render.render_files, dict(stage=src, bakes=[bake],
                                                   output=str(d / "r.png"), width=8),
                         ("stage", "bakes", "output")),
        "sweep": (report.sweep, dict(stage=src, methods=["pathtrace"], bases=["constant"],
                                     levels=[0], samples=[1], reference=bake,
                                     progress=False), ("stage", "reference")),
        "check_outputs": (report.check_outputs, dict(stage=src, files={}), ("stage",)),
    }


@settings(max_examples=150, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_wrong_argument_types_are_type_errors_naming_the_argument(api_files, data):
    """Any function of the Python API given a value of the wrong type where it takes a path
    (or the settings) raises a TypeError that names the argument, before any work: never an
    AttributeError from deep inside, never a file written."""
    d, src, bake = api_files
    calls = _api_calls(d, src, bake)
    name = data.draw(st.sampled_from(sorted(calls)))
    fn, kwargs, slots = calls[name]
    slot = data.draw(st.sampled_from(slots))
    value = data.draw(WRONG)
    if slot == "bakes" and isinstance(value, (list, tuple)) and not value:
        return                               # [] is a valid (empty) list of bakes
    if slot in ("write", "progress") and isinstance(value, bool):
        return                               # the valid values
    before = sorted(os.listdir(d))
    with pytest.raises(TypeError, match=rf"^{slot} must be"):
        fn(**dict(kwargs, **{slot: value}))
    assert sorted(os.listdir(d)) == before


@settings(max_examples=60, deadline=None, derandomize=True)
@given(st.one_of(st.text(max_size=12), st.text(max_size=12).map(lambda t: "/tmp/" + t)))
def test_any_text_as_a_stage_path_is_a_usdrad_error(text):
    """A random string as the stage: one UsdradError (no such file, a directory, a control
    character, not USD), never anything else."""
    import pathlib

    for arg in (text, pathlib.PurePosixPath(text) if text else text):
        if not isinstance(arg, str) and not isinstance(arg, os.PathLike):
            continue
        try:
            usdrad.bake(arg if isinstance(arg, str) else pathlib.Path(str(arg)), write=False,
                        level=0, samples=1)
        except UsdradError as exc:
            assert "\n" not in str(exc)


@settings(max_examples=200, deadline=None, derandomize=True)
@given(st.data())
def test_a_negative_number_after_a_numeric_flag_is_its_value(data):
    """``--time -inf``, ``--exposure -1e3``: a value that starts with '-' is the flag's value
    (argparse took it for an option: "expected one argument")."""
    parser = cli.build_parser()
    numeric = sorted(cli._numeric_options(parser))
    assert {"--time", "--exposure", "--seed", "--samples", "--width"} <= set(numeric)
    flag = data.draw(st.sampled_from([f for f in numeric if f.startswith("--")]))
    value = data.draw(st.one_of(st.floats(max_value=-1e-300), st.integers(max_value=-1),
                                st.sampled_from([float("-inf"), float("nan")])))
    text = "-nan" if value != value else repr(value)
    argv = cli.joined_negatives(["x", flag, text, "--other"], set(numeric))
    assert argv == ["x", f"{flag}={text}", "--other"]
