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

from usdrad import files
from usdrad.usd import bakelayer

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
