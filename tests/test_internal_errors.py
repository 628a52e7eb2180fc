"""Internal errors for user mistakes: each of these once ended in exit 1 (an OverflowError,
a ValueError, a MemoryError from deep inside); each must be exit 2 with one clear line that
names the flag, or the file and prim, and leave every file as it was."""

from __future__ import annotations

import os
import re
import resource
import shutil

import pytest
from support.hostile import FAST, GEO, good_stage, main, one_error, run, snapshot, write
from support.stages import STAGES


def _edit(d, old, new):
    return write(os.path.join(d, "edited.usda"), GEO.replace(old, new))


def _string_points(d):
    return _edit(d, "point3f[] points = [(-1, 0, 1), (1, 0, 1), (1, 0, -1), (-1, 0, -1)]",
                 'string points = "hello"')


def _exposure(d):
    return _edit(d, 'def DomeLight "sky"\n    {\n', 'def DomeLight "sky"\n    {\n'
                 '        float inputs:exposure = 2000\n')


def _string_intensity(d):
    return _edit(d, 'def DomeLight "sky"\n    {\n', 'def DomeLight "sky"\n    {\n'
                 '        string inputs:intensity = "bright"\n')


BAKE = [
    ("seed -1", good_stage, ["--seed", "-1"], r"--seed must be an integer in 0\.\."),
    ("seed 2^64", good_stage, ["--seed", str(2**64)], r"--seed must be an integer in 0\.\."),
    ("samples 2^63", good_stage, ["--samples", str(2**63)], r"--samples must be an integer"),
    ("level 2^70", good_stage, ["--level", str(2**70)], r"--level must be an integer"),
    ("string points", _string_points, [],
     r"{src}:/World/floor: points must be an array, got str 'hello'"),
    ("light exposure 2000", _exposure, [],
     r"{src}:/World/sky: inputs:exposure 2000 overflows the light's radiance"),
    ("string light intensity", _string_intensity, [],
     r"{src}:/World/sky: inputs:intensity must be a number, got str 'bright'"),
]


@pytest.mark.parametrize("name,build,extra,pattern", BAKE, ids=[b[0] for b in BAKE])
def test_bake_mistakes_are_exit_2(tmp_path, capfd, name, build, extra, pattern):
    src = build(str(tmp_path))
    before = snapshot(tmp_path)
    args = ["bake", src, "-o", tmp_path / "out.usda", *FAST, *extra]
    if "--level" in extra:
        args.remove("--level"), args.remove("0")
    rc, lines = main(capfd, args)
    one_error(rc, lines, pattern.replace("{src}", re.escape(src)))
    assert snapshot(tmp_path) == before


def _short_reference(d, capfd):
    """A bake whose radiosity arrays lost their last value."""
    from pxr import Sdf, Vt

    src = good_stage(d)
    ref = os.path.join(d, "ref.usda")
    assert main(capfd, ["bake", src, "-o", ref, "--level", "1", "--samples", "2", "-q"])[0] == 0
    layer = Sdf.Layer.FindOrOpen(ref)
    attr = layer.GetAttributeAtPath("/World/floor.primvars:radiosity")
    attr.default = Vt.Vec3fArray(list(attr.default)[:-1])
    layer.Save()
    return src, ref


def test_report_against_a_short_reference_is_exit_2(tmp_path, capfd):
    src, ref = _short_reference(str(tmp_path), capfd)
    rc, lines = main(capfd, ["report", src, "--no-files", "--methods", "pathtrace", "--bases",
                             "constant", "--levels", "0", "--samples", "2", "--reference", ref])
    one_error(rc, lines, re.escape(ref) + r":/World/floor: primvars:radiosity has 3 values but "
              r"its uniform topology needs 4")


@pytest.mark.parametrize("flag", ["--chart", "--csv", "--markdown"])
def test_report_output_at_a_directory_is_exit_2_and_writes_nothing(tmp_path, capfd, flag):
    src = good_stage(str(tmp_path))
    os.mkdir(tmp_path / "adir")
    before = snapshot(tmp_path)
    rc, lines = main(capfd, ["report", src, "--methods", "pathtrace", "--bases", "constant",
                             "--levels", "0", "--samples", "2", flag, tmp_path / "adir"])
    one_error(rc, lines, re.escape(str(tmp_path / "adir")) + ": is a directory")
    assert snapshot(tmp_path) == before


@pytest.mark.parametrize("extra,pattern", [
    (["--exposure", "5000"], r"--exposure must be a number of stops"),
    (["--exposure", "nan"], r"--exposure must be a number of stops"),
    (["--time", "nan"], r"--time must be a finite time code"),
    (["--coarse-level", "-1", "--compare"], r"--coarse-level must lie in"),
])
def test_render_flag_mistakes_are_exit_2(tmp_path, capfd, extra, pattern):
    src = good_stage(str(tmp_path))
    bake = tmp_path / "out.usda"
    assert main(capfd, ["bake", src, "-o", bake, "--level", "1", "--samples", "2", "-q"])[0] == 0
    before = snapshot(tmp_path)
    rc, lines = main(capfd, ["render", src, bake, "-o", tmp_path / "r.png", "--width", "16",
                             *extra])
    one_error(rc, lines, pattern)
    assert snapshot(tmp_path) == before


def _limit_address_space(gib):
    def apply():
        resource.setrlimit(resource.RLIMIT_AS, (gib << 30, gib << 30))
    return apply


def test_level_9_under_an_address_space_limit_is_a_clean_exit_2(tmp_path):
    """``ulimit -v``: the memory guard reads RLIMIT_AS, so the bake is refused before it
    allocates (a MemoryError anywhere would also be a clean exit 2)."""
    src = str(tmp_path / "cornell_box.usda")
    shutil.copy(os.path.join(STAGES, "cornell_box.usda"), src)
    before = snapshot(tmp_path)
    rc, lines, _ = run(["bake", src, "-o", tmp_path / "out.usda", "--level", "9", "--samples",
                        "2"], preexec_fn=_limit_address_space(4))
    one_error(rc, lines, r"elements would need about [\d.]+ GiB but only [\d.]+ GiB is "
              r"available; lower --level|out of memory")
    assert snapshot(tmp_path) == before


def test_running_out_of_memory_anywhere_is_a_clean_exit_2(tmp_path, capfd, monkeypatch):
    """What the memory guard cannot foresee (another process taking the memory meanwhile)
    still ends in one line, not an internal error."""
    from usdrad import mesh

    def exhausted(*a, **k):
        raise MemoryError

    monkeypatch.setattr(mesh, "uniform", exhausted)
    src = good_stage(str(tmp_path))
    before = snapshot(tmp_path)
    rc, lines = main(capfd, ["bake", src, "-o", tmp_path / "out.usda", *FAST])
    one_error(rc, lines, r"out of memory")
    assert snapshot(tmp_path) == before
