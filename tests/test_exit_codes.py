"""Exit codes and messages that tell the truth.

- a signal once the output is in place: the bake has succeeded, exit 0 (and a note);
- ``usdrad report`` interrupted while writing: nothing of the new set is in place, the
  previous set is intact, and the message says so;
- ``sourceHash`` is the hash of the bytes the bake read, not of the file at the end;
- composition problems (missing sublayer, reference, payload; cycles) are named by the
  input file, the prim and the asset, before anything is traced;
- every refusal names what is wrong in the user's terms (no C++ names, no empty reason).
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys

import pytest
from support.hostile import FAST, GEO, good_stage, main, one_error, snapshot, write

from usdrad import bakelayer, files

# ------------------------------------------------------------------- signals after the rename

@pytest.mark.parametrize("signum,name", [(signal.SIGINT, "SIGINT"), (signal.SIGTERM, "SIGTERM")])
def test_signal_after_the_rename_is_a_success(tmp_path, capfd, monkeypatch, signum, name):
    src = good_stage(str(tmp_path))
    out = tmp_path / "out.usda"
    real = os.replace

    def replace_then_signal(a, b):
        real(a, b)
        os.kill(os.getpid(), signum)      # lands while the command finishes

    monkeypatch.setattr(files.os, "replace", replace_then_signal)
    rc, lines = main(capfd, ["bake", src, "-o", out, *FAST])
    assert rc == 0, lines
    assert out.exists() and bakelayer.read_settings(str(out))["samples"] == 2
    assert lines[-1] == f"usdrad: {name} came after {out} was complete and in place; " \
        "nothing was lost"


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
@pytest.mark.slow
def test_signal_as_the_process_ends_is_a_success(tmp_path, signum):
    """The real window: the signal comes as soon as ``usdrad: wrote`` is printed, while the
    summary prints and Python shuts down (about 0.2 s): exit 0, the output complete."""
    src = good_stage(str(tmp_path))
    out = tmp_path / "out.usda"
    proc = subprocess.Popen([sys.executable, "-m", "usdrad.cli", "bake", src, "-o", str(out),
                             *FAST], stderr=subprocess.PIPE, text=True)
    sent = False
    for line in proc.stderr:
        if line.startswith("usdrad: wrote") and not sent:
            proc.send_signal(signum)
            sent = True
    assert proc.wait(60) == 0 and sent
    assert bakelayer.read_settings(str(out))["samples"] == 2


def test_report_interrupted_while_writing_leaves_the_previous_set(tmp_path, capfd,
                                                                 monkeypatch):
    from usdrad import report

    src = good_stage(str(tmp_path))
    args = ["report", src, "--methods", "pathtrace", "--bases", "constant", "--levels", "0",
            "--samples", "2,4"]
    assert main(capfd, args)[0] == 0
    before = snapshot(tmp_path)
    real = report.write_markdown

    def interrupted(*a, **k):
        real(*a, **k)
        os.kill(os.getpid(), signal.SIGTERM)

    monkeypatch.setattr(report, "write_markdown", interrupted)
    rc, lines = main(capfd, args)
    assert rc == 143, lines
    assert lines[-1] == "usdrad: interrupted by SIGTERM; nothing written, previous output " \
        "left intact"
    assert snapshot(tmp_path) == before


def test_report_interrupted_after_its_saved_reference_says_what_it_wrote(tmp_path, capfd,
                                                                        monkeypatch):
    from usdrad import report

    src = good_stage(str(tmp_path))
    ref = tmp_path / "ref.usda"
    real = report.measure

    def interrupted(*a, **k):
        os.kill(os.getpid(), signal.SIGINT)
        return real(*a, **k)

    monkeypatch.setattr(report, "measure", interrupted)
    rc, lines = main(capfd, ["report", src, "--methods", "pathtrace", "--bases", "constant",
                             "--levels", "0", "--samples", "2", "--save-reference", ref])
    assert rc == 130, lines
    assert lines[-1] == f"usdrad: interrupted by SIGINT; wrote only {ref}, nothing else"
    assert not (tmp_path / "scene.report.csv").exists()


# ------------------------------------------------------------------- provenance of the source

def test_source_hash_is_of_the_bytes_that_were_read(tmp_path, capfd, monkeypatch):
    from usdrad.files import file_hash
    from usdrad.usd import read as usdread

    src = good_stage(str(tmp_path))
    read_hash = file_hash(src)
    real = usdread.read_stage

    def edit_after_reading(*a, **k):
        scene = real(*a, **k)
        os.rename(src, src + ".old")             # an editor saving a new version
        write(src, GEO)
        return scene

    monkeypatch.setattr(usdread, "read_stage", edit_after_reading)
    out = tmp_path / "out.usda"
    rc, lines = main(capfd, ["bake", src, "-o", out, *FAST, "-q"])
    if rc == 0:      # baked from the old bytes: the hash must be theirs
        assert bakelayer.read_settings(str(out))["sourceHash"] == read_hash
        monkeypatch.undo()
        rc, lines = main(capfd, ["inspect", out])
        assert "CHANGED since the bake" in capfd.readouterr().out + "".join(lines)
    else:            # or refused, saying why
        one_error(rc, lines, r"changed while it was being read")


# ------------------------------------------------------------------- composition problems

def _shot(d, text):
    write(os.path.join(d, "geo.usda"), GEO)
    return write(os.path.join(d, "shot.usda"), '#usda 1.0\n(\n    defaultPrim = "World"\n'
                 '    metersPerUnit = 1\n    upAxis = "Y"\n' + text)


COMPOSITION = [
    ("missing sublayer", '    subLayers = [@geo.usda@, @gone.usda@]\n)\n',
     r"{src}: missing or unreadable asset: Could not load sublayer @gone\.usda@"),
    ("missing reference", ')\ndef "World" (prepend references = @geo.usda@</World>) {\n'
     '    def "Chair" (prepend references = @chair.usda@) {}\n}\n',
     r"{src}:/World/Chair: missing or unreadable asset: Could not open asset @chair\.usda@ "
     r"for reference"),
    ("missing payload", ')\ndef "World" (prepend references = @geo.usda@</World>) {\n'
     '    def "Car" (prepend payload = @car.usdc@) {}\n}\n',
     r"{src}:/World/Car: missing or unreadable asset: Could not open asset @car\.usdc@ for "
     r"payload"),
    ("reference cycle", ')\ndef "World" (prepend references = @geo.usda@</World>) {\n'
     '    def "A" (prepend references = </World/B>) {}\n'
     '    def "B" (prepend references = </World/A>) {}\n}\n',
     r"{src}:/World/A: composition cycle: </World/A> references: </World/B>"),
    ("sublayer cycle", '    subLayers = [@geo.usda@, @shot.usda@]\n)\n',
     r"{src}: sublayer cycle: .*shot\.usda"),
]


@pytest.mark.parametrize("validate", [True, False], ids=["validate", "no-validate"])
@pytest.mark.parametrize("name,text,pattern", COMPOSITION, ids=[c[0] for c in COMPOSITION])
def test_composition_problems_name_the_input_prim_and_asset(tmp_path, capfd, monkeypatch,
                                                            name, text, pattern, validate):
    from usdrad import trace

    src = _shot(str(tmp_path), text)
    traced = []
    real = trace.Engine.build.__func__

    def build(cls, *a, **k):
        traced.append(1)
        return real(cls, *a, **k)

    monkeypatch.setattr(trace.Engine, "build", classmethod(build))
    before = snapshot(tmp_path)
    rc, lines = main(capfd, ["bake", src, "-o", tmp_path / "out.usda", *FAST,
                             *([] if validate else ["--no-validate"])])
    pat = pattern.replace("{src}", re.escape(src))
    if validate:
        one_error(rc, lines, "^usdrad: error: " + pat)
        assert not traced and snapshot(tmp_path) == before
    else:   # baked as the user asked, with a warning that names the problem
        assert rc == 0, lines
        assert any(re.search("^usdrad: warning: " + pat, ln) for ln in lines), lines


# ------------------------------------------------------------------- messages

def _negative_counts(d):
    return write(os.path.join(d, "neg.usda"), GEO.replace(
        "int[] faceVertexCounts = [4]", "int[] faceVertexCounts = [8, -4]"))


def _bad_basis(d):
    return write(os.path.join(d, "basis.usda"), GEO.replace(
        'uniform token subdivisionScheme = "none"',
        'uniform token subdivisionScheme = "none"\n        string usdrad:basis = "cubic"'
    ).replace('def Mesh "floor"', 'def Mesh "floor" (prepend apiSchemas = ["RadiosityAPI"])'))


def _none_baked(d):
    return write(os.path.join(d, "off.usda"), GEO.replace(
        'uniform token subdivisionScheme = "none"',
        'uniform token subdivisionScheme = "none"\n        bool usdrad:bake = false'
    ).replace('def Mesh "floor"', 'def Mesh "floor" (prepend apiSchemas = ["RadiosityAPI"])'))


def _no_default_prim(d):
    return write(os.path.join(d, "nodef.usda"), GEO.replace('    defaultPrim = "World"\n', ""))


def _trailing_slash(d):
    return good_stage(d) + "/"


MESSAGES = [
    ("output is a directory", good_stage, ["-o", "{dir}"], r"{dir}: is a directory"),
    ("input with a trailing slash", _trailing_slash, [],
     r"{src}: names a file but ends in '/'; drop the slash"),
    ("negative faceVertexCounts", _negative_counts, [],
     r"{src}:/World/floor: faceVertexCounts\[1\] is -4: a face cannot have a negative number"),
    ("invalid RadiosityAPI basis", _bad_basis, [],
     r"{src}:/World/floor: usdrad:basis unknown basis 'cubic'"),
    ("every mesh opted out", _none_baked, [],
     r"{src}: no mesh to bake: every mesh sets usdrad:bake = false \(e\.g\. /World/floor\)"),
    ("samples 10^12", good_stage, ["--samples", "1000000000000"],
     r"^usdrad: error: --samples must be an integer in 1\.\.\d+, got 1000000000000$"),
]


@pytest.mark.parametrize("name,build,extra,pattern", MESSAGES, ids=[m[0] for m in MESSAGES])
def test_refusals_name_the_right_thing(tmp_path, capfd, name, build, extra, pattern):
    src = build(str(tmp_path))
    fill = dict(src=src, dir=str(tmp_path))
    args = [a.format(**fill) for a in extra]
    if "-o" not in args:
        args += ["-o", str(tmp_path / "out.usda")]
    before = snapshot(tmp_path)
    rc, lines = main(capfd, ["bake", src, *FAST, *args])
    one_error(rc, lines, pattern.replace("{src}", re.escape(src)).replace(
        "{dir}", re.escape(str(tmp_path))))
    assert snapshot(tmp_path) == before


def test_a_validation_error_of_the_input_itself_is_the_inputs(tmp_path, capfd):
    """The source's own UsdValidation error is said once, blamed on the source file (not on
    an anonymous layer or the output), and the bake goes on."""
    src = _no_default_prim(str(tmp_path))
    out = tmp_path / "out.usda"
    rc, lines = main(capfd, ["bake", src, *FAST, "-o", str(out)])
    assert rc == 0 and out.exists(), lines
    warn = [ln for ln in lines if "UsdValidation" in ln]
    assert len(warn) == 1 and "anon:" not in warn[0], lines
    assert re.match(f"^usdrad: warning: {re.escape(src)}: 1 UsdValidation error pre-existing in "
                    f"{re.escape(src)} \\(first: MissingDefaultPrim: Stage with root layer "
                    f"<{re.escape(src)}>", warn[0]), warn[0]


@pytest.mark.parametrize("flag,value,hint", [("--levels", "abc", "1,2,3"),
                                              ("--samples", "abc", "16,64,256"),
                                              ("--levels", "99", None),
                                              ("--reference-samples", "0", None)])
def test_report_flags_are_blamed_by_name(tmp_path, capfd, flag, value, hint):
    src = good_stage(str(tmp_path))
    rc, lines = main(capfd, ["report", src, "--no-files", "--levels", "0", "--samples", "2",
                             flag, value])
    line = one_error(rc, lines, re.escape(flag) + r" ")
    if hint:
        assert line.endswith(f"e.g. {flag} {hint}"), line


def _truncations(path, n=60):
    data = open(path, "rb").read()
    return [data[:k] for k in sorted({int(len(data) * i / n) for i in range(n)})]


@pytest.mark.parametrize("fmt", [".usda", ".usdc"])
def test_inspect_of_garbage_and_truncated_bakes_speaks_plainly(tmp_path, capfd, fmt):
    src = good_stage(str(tmp_path))
    good = tmp_path / f"good{fmt}"
    assert main(capfd, ["bake", src, "-o", good, *FAST, "-q"])[0] == 0
    cases = _truncations(good) + [os.urandom(3000), b"PXR-USDC", b"#usda 1.0\n(\n",
                                  b'#usda 1.0\n(\n customLayerData = {\n dictionary usdrad = '
                                  b'{\n string basis = "']
    bad = tmp_path / f"bad{fmt}"
    for data in cases:
        bad.write_bytes(data)
        rc, lines = main(capfd, ["inspect", bad])
        if rc == 0:
            continue
        line = one_error(rc, lines)
        where = re.match(f"^usdrad: error: {re.escape(str(bad))}(:/[^:]+)?: (.*)$", line)
        assert where, line   # the file (and the prim the parser names), then the reason
        reason = where.group(2)
        assert "::" not in reason and "pxrInternal" not in reason and ".cpp" not in reason, line
        assert "Error in" not in reason, line
        assert len(reason.strip(" '\":")) > 12 and not reason.endswith(": '"), line


# ------------------------------------------------------------------ round 3: misleading messages

def _lamp_textured(d, image):
    """A floor under a lamp whose only emission is the texture ``image`` (a path)."""
    from support.stages import square, write_stage

    return write_stage(os.path.join(d, "scene.usda"), [
        {"name": "floor", "faces": [square(0, 0, 0, 2, "y")], "albedo": (0.5, 0.5, 0.5)},
        {"name": "lamp", "faces": [square(0, 1, 0, 0.5, "y", flip=True)], "albedo": (0, 0, 0),
         "emission": (1, 1, 1), "st": [(0, 0), (1, 0), (1, 1), (0, 1)],
         "textures": {"emissiveColor": {"file": image}}}])


def _stage_of(d, lamp):
    from support.stages import square, write_stage

    return write_stage(os.path.join(d, "scene.usda"), [
        {"name": "floor", "faces": [square(0, 0, 0, 2, "y")], "albedo": (0.5, 0.5, 0.5)}, lamp])


def _lit_by_light(d, light_text):
    """A floor and one UsdLux light prim (usda text inside /World)."""
    src = write(os.path.join(d, "geo.usda"), GEO.replace('    def DomeLight "sky"\n    {\n    }\n',
                                                          light_text))
    return src


def _image(d, name, value):
    import numpy as np
    from support.stages import write_image

    path = os.path.join(d, name)
    if value == "corrupt":
        with open(path, "wb") as f:
            f.write(b"\x89PNG\r\n\x1a\n" + b"not a png" * 20)
    else:
        write_image(path, np.full((2, 2, 3), value), bits=32)
    return path


EMITTERS = [
    ("missing texture", lambda d: _lamp_textured(d, "nothere.png"),
     r"texture file nothere\.png not found"),
    ("corrupt texture", lambda d: _lamp_textured(d, _image(d, "bad.png", "corrupt")),
     r"bad\.png: not a readable image \(PNG read error"),
    ("all-NaN texture", lambda d: _lamp_textured(d, _image(d, "nan.exr", float("nan"))),
     r"nan\.exr has 4 NaN or infinite texels"),
    ("negative texture", lambda d: _lamp_textured(d, _image(d, "neg.exr", -1.0)),
     r"100 % of texels give a negative emission; clamped to 0"),
    ("degenerate emitter", lambda d: _stage_of(d, {
        "name": "lamp", "faces": [[(0, 1, 0), (1, 1, 0), (2, 1, 0), (3, 1, 0)]],
        "albedo": (0, 0, 0), "emission": (4, 4, 4)}),
     r"/World/lamp: all 1 faces are degenerate or zero-area; mesh skipped"),
    ("point light", lambda d: _lit_by_light(d, '    def SphereLight "pt"\n    {\n'
                                               '        bool treatAsPoint = 1\n    }\n'),
     r"/World/pt: SphereLight with treatAsPoint is a point light"),
]


@pytest.mark.parametrize("name,build,pattern", EMITTERS, ids=[e[0] for e in EMITTERS])
def test_no_emitters_names_what_was_skipped(tmp_path, capfd, name, build, pattern):
    """The only emission came from something skipped: the refusal said only "no emitters:
    add an emissive material" (and libpng's own error line leaked for a corrupt PNG)."""
    src = build(str(tmp_path))
    before = snapshot(tmp_path)
    rc, lines = main(capfd, ["bake", src, "-o", tmp_path / "out.usda", *FAST])
    one_error(rc, lines, re.escape(src) + r": no emitters: .*; skipped on the way: .*" + pattern)
    assert snapshot(tmp_path) == before


LIGHTS = [
    ("diffuse -1", 'def SphereLight "L" (\n    )\n    {\n        float inputs:diffuse = -1\n'
     '        double3 xformOp:translate = (0, 2, 0)\n'
     '        uniform token[] xformOpOrder = ["xformOp:translate"]\n    }\n',
     r"/World/L: inputs:diffuse must not be negative .*got -1"),
    ("colorTemperature 0", 'def SphereLight "L"\n    {\n'
     '        bool inputs:enableColorTemperature = 1\n        float inputs:colorTemperature = 0\n'
     '    }\n', r"/World/L: inputs:colorTemperature must be a temperature in kelvin .*got 0$"),
    ("colorTemperature -6500", 'def SphereLight "L"\n    {\n'
     '        bool inputs:enableColorTemperature = 1\n'
     '        float inputs:colorTemperature = -6500\n    }\n',
     r"/World/L: inputs:colorTemperature must be .*got -6500$"),
    ("NaN translate", 'def SphereLight "L"\n    {\n        double3 xformOp:translate = (0, nan, 0)\n'
     '        uniform token[] xformOpOrder = ["xformOp:translate"]\n    }\n',
     r"/World/L: the world transform is not finite: xformOp:translate \(0, nan, 0\) on /World/L"),
    ("inf scale", 'def RectLight "L"\n    {\n        float3 xformOp:scale = (inf, 1, 1)\n'
     '        uniform token[] xformOpOrder = ["xformOp:scale"]\n    }\n',
     r"/World/L: the world transform is not finite: xformOp:scale \(inf, 1, 1\) on /World/L"),
    ("NaN parent matrix", 'def Xform "rig"\n    {\n'
     '        matrix4d xformOp:transform = ( (1, 0, 0, 0), (0, 1, 0, 0), (0, 0, 1, 0), '
     '(nan, 0, 0, 1) )\n        uniform token[] xformOpOrder = ["xformOp:transform"]\n'
     '        def RectLight "L"\n        {\n        }\n    }\n',
     r"/World/rig/L: the world transform is not finite: xformOp:transform .*nan.* on /World/rig"),
]


@pytest.mark.parametrize("name,light,pattern", LIGHTS, ids=[x[0] for x in LIGHTS])
def test_light_values_are_named_without_numpy_warnings(tmp_path, capfd, name, light, pattern):
    """colorTemperature 0 or -6500, a NaN translate, an inf scale: numpy warnings leaked and
    the message said "light radiance overflows"; inputs:diffuse -1 said "no emitters"."""
    import warnings

    src = _lit_by_light(str(tmp_path), "    " + light)
    before = snapshot(tmp_path)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        rc, lines = main(capfd, ["bake", src, "-o", tmp_path / "out.usda", *FAST])
    one_error(rc, lines, re.escape(src) + ":" + pattern)
    assert snapshot(tmp_path) == before


def test_a_nan_mesh_transform_names_the_prim_and_its_op(tmp_path, capfd):
    """Three numpy RuntimeWarning lines, then "the transform takes point 0 to infinity"."""
    import warnings

    src = write(tmp_path / "geo.usda", GEO.replace(
        '        uniform token subdivisionScheme = "none"\n',
        '        uniform token subdivisionScheme = "none"\n'
        '        matrix4d xformOp:transform = ( (1, 0, 0, 0), (0, 1, 0, 0), (0, 0, 1, 0), '
        '(nan, 0, 0, 1) )\n        uniform token[] xformOpOrder = ["xformOp:transform"]\n'))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        rc, lines = main(capfd, ["bake", src, "-o", tmp_path / "out.usda", *FAST])
    one_error(rc, lines, re.escape(src) + r":/World/floor: the world transform is not finite: "
              r"xformOp:transform .*nan.* on /World/floor$")


@pytest.mark.parametrize("flag,value,valid", [
    ("--methods", "nonsense", r"unknown method 'nonsense'; valid: auto, pathtrace, gather"),
    ("--bases", "nonsense", r"--bases: unknown basis 'nonsense' \(constant, bilinear"),
    ("--methods", "pathtrace,bogus", r"unknown method 'bogus'"),
])
def test_report_refuses_unknown_methods_and_bases(tmp_path, capfd, flag, value, valid):
    """They gave exit 0 and rows "skipped: unknown method"."""
    src = good_stage(str(tmp_path))
    before = snapshot(tmp_path)
    args = {"--methods": "pathtrace", "--bases": "constant", flag: value}
    rc, lines = main(capfd, ["report", src, "--methods", args["--methods"], "--bases",
                             args["--bases"], "--levels", "0", "--samples", "2"])
    one_error(rc, lines, valid)
    assert snapshot(tmp_path) == before


@pytest.fixture
def two_stages(tmp_path, capfd):
    """(stage A, a bake of A, stage B whose prims are not A's, stage C with A's prim paths
    and other bytes)."""
    from support.stages import square, write_stage

    a = good_stage(str(tmp_path))
    bake = tmp_path / "a.radiosity.usda"
    assert main(capfd, ["bake", a, "-o", bake, *FAST, "-q"])[0] == 0
    (tmp_path / "b").mkdir()
    b = write_stage(tmp_path / "b" / "other.usda", [
        {"name": "ground", "faces": [square(0, 0, 0, 2, "y")], "albedo": (0.5, 0.5, 0.5)},
        {"name": "sun", "faces": [square(0, 1, 0, 0.5, "y", flip=True)], "albedo": (0, 0, 0),
         "emission": (4, 4, 4)}])
    (tmp_path / "c").mkdir()
    c = str(tmp_path / "c" / "scene.usda")
    with open(a) as f, open(c, "w") as g:
        g.write(f.read().replace("(0.5, 0.5, 0.5)", "(0.25, 0.25, 0.25)"))
    return a, str(bake), b, c


def test_render_of_a_bake_of_another_stage_says_so(two_stages, capfd, tmp_path):
    """It said "no mesh carries primvars:radiosity"."""
    a, bake, b, c = two_stages
    rc, lines = main(capfd, ["render", b, bake, "-o", tmp_path / "r.png", "--width", "16"])
    one_error(rc, lines, re.escape(bake) + r": no mesh carries primvars:radiosity: it is a bake "
              r"of " + re.escape(a) + r" \(its recorded source\), not of " + re.escape(b))
    # the same prim paths, other bytes: drawn, with a warning
    rc, lines = main(capfd, ["render", c, bake, "-o", tmp_path / "r.png", "--width", "16"])
    assert rc == 0, lines
    assert any("it is a bake of " + a in ln for ln in lines), lines


def test_report_against_a_reference_of_another_stage_is_refused(two_stages, capfd, tmp_path):
    a, bake, b, c = two_stages
    for stage in (b, c):
        rc, lines = main(capfd, ["report", stage, "--reference", bake, "--methods",
                                 "pathtrace", "--bases", "constant", "--levels", "0",
                                 "--samples", "2", "--no-files"])
        one_error(rc, lines, r"it is a bake of " + re.escape(a) + r" \(its recorded source\), "
                  r"not of " + re.escape(stage))


def test_compose_over_another_source_is_refused_unless_forced(two_stages, capfd, tmp_path):
    """It wrote the wrapper with only a note that "the source changed since the bake"."""
    a, bake, b, c = two_stages
    out = tmp_path / "w.usda"
    before = snapshot(tmp_path)
    rc, lines = main(capfd, ["compose", bake, c, "-o", out])
    one_error(rc, lines, re.escape(c) + r" is not the stage this bake was made from \(it "
              r"records " + re.escape(a) + r".*--force")
    assert snapshot(tmp_path) == before
    rc, lines = main(capfd, ["compose", bake, c, "-o", out, "--force", "-q"])
    assert rc == 0 and out.exists(), lines
    # a byte-identical copy elsewhere is the same source
    (tmp_path / "copy").mkdir()
    copy = str(tmp_path / "copy" / "scene.usda")
    with open(a, "rb") as f, open(copy, "wb") as g:
        g.write(f.read())
    rc, lines = main(capfd, ["compose", bake, copy, "-o", tmp_path / "w2.usda", "-q"])
    assert rc == 0, lines


def test_a_wrapper_that_cannot_be_written_says_the_bake_was(tmp_path, capfd, monkeypatch):
    """``bake -o fc.usda --compose FULL_DISK/w.usda``: "could not write the layer", exit 2,
    and fc.usda written without a word."""
    from usdrad.writer import wrapper

    def full(layer, output, check=None):
        raise files.UsdradError("could not write the layer (No space left on device)",
                                file=output)

    monkeypatch.setattr(wrapper, "export_atomically", full)
    src = good_stage(str(tmp_path))
    out, w = tmp_path / "fc.usda", tmp_path / "w.usda"
    rc, lines = main(capfd, ["bake", src, "-o", out, "--compose", w, *FAST])
    one_error(rc, lines, re.escape(str(w)) + r": could not write the layer .*; the bake "
              + re.escape(str(out)) + r" was written, the wrapper " + re.escape(str(w))
              + r" was not")
    assert out.exists() and not w.exists()


@pytest.mark.parametrize("by", ["compose", "hand"])
@pytest.mark.parametrize("command", ["inspect", "render"])
def test_a_wrapper_whose_bake_was_deleted_names_it(tmp_path, capfd, command, by):
    """It said "not a usdrad bake layer" (inspect) or "no bake given" (render)."""
    src = good_stage(str(tmp_path))
    bake, w = tmp_path / "scene.radiosity.usda", tmp_path / "w.usda"
    assert main(capfd, ["bake", src, "-o", bake, "--compose", w, *FAST, "-q"])[0] == 0
    if by == "hand":
        write(w, '#usda 1.0\n(\n    subLayers = [@./scene.radiosity.usda@, @./scene.usda@]\n)\n')
    os.unlink(bake)
    args = ["inspect", w] if command == "inspect" else ["render", w, "-o", tmp_path / "r.png",
                                                        "--width", "16"]
    rc, lines = main(capfd, args)
    one_error(rc, lines, re.escape(str(w)) + r": the wrapper's bake layer "
              + re.escape(str(bake)) + r" does not exist")


@pytest.mark.parametrize("command", ["bake", "render"])
@pytest.mark.parametrize("value,ok", [("-inf", False), ("-nan", False), ("-1e3", True),
                                      ("-2.5", True)])
def test_negative_time_codes_parse(tmp_path, capfd, command, value, ok):
    """``--time -inf``: argparse said "expected one argument"."""
    src = good_stage(str(tmp_path))
    bake = tmp_path / "b.usda"
    if command == "render":
        assert main(capfd, ["bake", src, "-o", bake, *FAST, "-q"])[0] == 0
    args = ["bake", src, "-o", tmp_path / "t.usda", *FAST] if command == "bake" else \
        ["render", src, bake, "-o", tmp_path / "r.png", "--width", "16"]
    rc, lines = main(capfd, [*args, "--time", value, "-q"])
    if ok:
        assert rc == 0, lines
    else:
        one_error(rc, lines, r"--time must be a finite time code, got -?(inf|nan)")
