"""Internal errors for user mistakes: each of these once ended in exit 1 (an OverflowError,
a ValueError, a MemoryError from deep inside); each must be exit 2 with one clear line that
names the flag, or the file and prim, and leave every file as it was."""

from __future__ import annotations

import os
import re
import resource
import shutil
import signal
import subprocess
import sys
import tempfile
import time

import pytest
from support.hostile import (
    FAST,
    GEO,
    good_stage,
    main,
    one_error,
    read_only_package,
    run,
    snapshot,
    without_root_powers,
    write,
)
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


@pytest.mark.slow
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


# ------------------------------------------------------------------ round 3: the process itself

def _popen(args, **kw):
    return subprocess.Popen([sys.executable, "-m", "usdrad.cli", *map(str, args)],
                            stderr=subprocess.PIPE, text=True, **kw)


def _mapped(pid: int, name: str) -> bool:
    try:
        with open(f"/proc/{pid}/maps") as f:
            return name in f.read()
    except OSError:
        return False


@pytest.mark.skipif(not os.path.isdir("/proc/self"), reason="needs /proc to see the imports")
@pytest.mark.parametrize("library", ["_multiarray_umath", "llvmlite"])
@pytest.mark.slow
def test_sigint_while_the_libraries_load_is_one_line_and_exit_130(tmp_path, library):
    """Importing numba, pxr and embreex takes seconds: a SIGINT then (numpy's or LLVM's
    shared library just mapped) used to print numba's KeyboardInterrupt traceback."""
    src = good_stage(str(tmp_path))
    before = snapshot(tmp_path)
    p = _popen(["bake", src, "-o", tmp_path / "out.usda", *FAST])
    t0 = time.monotonic()
    while not _mapped(p.pid, library) and p.poll() is None and time.monotonic() - t0 < 60:
        time.sleep(0.002)
    p.send_signal(signal.SIGINT)
    lines = p.communicate(timeout=120)[1].strip().splitlines()
    assert p.returncode == 130, "\n".join(lines)
    assert lines == ["usdrad: interrupted by SIGINT while starting; nothing written"], lines
    assert snapshot(tmp_path) == before


@pytest.mark.parametrize("home", ["writable", "unusable"])
@pytest.mark.slow
def test_a_read_only_package_directory_runs_with_a_user_cache(tmp_path, home):
    """A system or shared install: numba cannot cache beside the package and, with nowhere
    else to go, every command died at import ("cannot cache function 'mix64': no locator
    available"). The cache moves to ~/.cache/usdrad/numba, else a private temporary
    directory; nothing is printed."""
    d = tempfile.mkdtemp(prefix="usdrad-ro-")
    try:
        pkg = read_only_package(d)
        work = os.path.join(d, "work")
        os.mkdir(work, 0o777)
        os.chmod(work, 0o777)
        src = good_stage(work)
        assert main_in_process(["bake", src, "-o", os.path.join(work, "b.usda"), *FAST, "-q"])
        env = {k: v for k, v in os.environ.items() if k != "NUMBA_CACHE_DIR"}
        env.update(PYTHONPATH=pkg, TMPDIR=work, HOME=os.path.join(d, "home"))
        os.mkdir(env["HOME"], 0o755 if home == "writable" else 0o555)
        os.chmod(env["HOME"], 0o755 if home == "writable" else 0o555)
        r = subprocess.run([*without_root_powers(), sys.executable, "-m", "usdrad.cli",
                            "inspect", os.path.join(work, "b.usda")], capture_output=True,
                           text=True, timeout=300, env=env, cwd=work)
        assert r.returncode == 0, r.stderr
        assert r.stderr.strip() == "", r.stderr
        assert "/World/floor" in r.stdout
        cache = os.path.join(env["HOME"], ".cache", "usdrad", "numba") if home == "writable" \
            else os.path.join(work, f"usdrad-numba-{os.getuid()}")
        assert os.path.isdir(cache)
    finally:
        for root, dirs, _ in os.walk(d):
            for x in dirs:
                os.chmod(os.path.join(root, x), 0o755)
        shutil.rmtree(d, ignore_errors=True)


def main_in_process(args) -> bool:
    from usdrad import cli

    return cli.main([str(a) for a in args]) == 0


@pytest.mark.parametrize("where", ["input", "output"])
def test_a_newline_in_a_path_is_one_line(tmp_path, capfd, where):
    """USD's resolver cannot hold a control character: ``ErrorException ... control
    character 0xa`` with C++ names, exit 1."""
    good = good_stage(str(tmp_path))
    src = str(tmp_path / "bad\nname.usda") if where == "input" else good
    if where == "input":
        shutil.copy(good, src)
    out = tmp_path / ("o\nut.usda" if where == "output" else "out.usda")
    before = snapshot(tmp_path)
    rc, lines = main(capfd, ["bake", src, "-o", out, *FAST])
    line = one_error(rc, lines, r"the path contains a control character \('\\n'\)")
    assert "ErrorException" not in line and "::" not in line
    assert snapshot(tmp_path) == before


def test_the_largest_documented_seed_is_recorded(tmp_path, capfd):
    """``--seed 18446744073709551615`` (2^64 - 1): USD dictionaries hold no uint64 from
    Python, and writing the layer failed ("Unrecognized value typename 'seed'")."""
    src = good_stage(str(tmp_path))
    out = tmp_path / "out.usda"
    rc, lines = main(capfd, ["bake", src, "-o", out, *FAST, "--seed", str(2**64 - 1), "-q"])
    assert rc == 0, lines
    from usdrad.bakeinfo import inspect_bake

    assert int(inspect_bake(str(out)).settings["seed"]) == 2**64 - 1


@pytest.mark.slow
def test_a_reader_that_leaves_does_not_fail_a_finished_bake(tmp_path):
    """``usdrad bake ... 2>&1 | head -c 0``: the layer was complete, then exit 1 on the
    broken pipe (and Python's own complaint at exit)."""
    src = good_stage(str(tmp_path))
    out = tmp_path / "out.usda"
    r, w = os.pipe()
    os.close(r)                        # the reader is gone before the first line
    p = subprocess.Popen([sys.executable, "-m", "usdrad.cli", "bake", src, "-o", str(out),
                          *FAST], stdout=w, stderr=w)
    os.close(w)
    assert p.wait(timeout=300) == 0
    from usdrad.bakeinfo import inspect_bake

    assert inspect_bake(str(out)).prims


@pytest.mark.parametrize("kib", [600_000, 1_500_000])
def test_an_address_space_too_small_to_load_is_one_line(tmp_path, kib):
    """``ulimit -v 600000``: a raw MemoryError importing pxr; ``ulimit -v 1500000``: a
    segmentation fault inside Sdf.Layer.FindOrOpen. Both are now refused at start."""
    def limit():
        resource.setrlimit(resource.RLIMIT_AS, (kib << 10, kib << 10))

    src = good_stage(str(tmp_path))
    before = snapshot(tmp_path)
    rc, lines, _ = run(["bake", src, "-o", tmp_path / "out.usda", *FAST], preexec_fn=limit)
    one_error(rc, lines, r"out of memory: the address-space limit \(ulimit -v\) is [\d.]+ GiB")
    assert snapshot(tmp_path) == before


# ------------------------------------------------------------------ the Python API's types

@pytest.mark.parametrize(("args", "name"), [
    ((123,), "stage_path"), ((None,), "stage_path"), ((b"scene.usda",), "stage_path"),
    (("STAGE", 123), "output"), (("STAGE", "OUT", "constant"), "settings"),
    (("STAGE", "OUT", {"samples": 16}), "settings"),
])
def test_wrong_argument_types_are_a_type_error_naming_the_argument(tmp_path, args, name):
    import usdrad

    src = good_stage(str(tmp_path))
    args = tuple(src if a == "STAGE" else str(tmp_path / "o.usda") if a == "OUT" else a
                 for a in args)
    with pytest.raises(TypeError, match=rf"^{name} must be"):
        usdrad.bake(*args)
    assert not (tmp_path / "o.usda").exists()


def test_every_api_takes_pathlib_paths(tmp_path):
    """os.PathLike wherever a path is taken: bake, compose, render, report, inspect."""
    import pathlib

    import usdrad
    from usdrad import bakeinfo, render, report
    from usdrad.writer import wrapper

    src = pathlib.Path(good_stage(str(tmp_path)))
    res = usdrad.bake(src, tmp_path / "b.usda", level=0, samples=2,
                      compose=tmp_path / "w.usda")
    assert res.output == str(tmp_path / "b.usda") and (tmp_path / "w.usda").exists()
    assert usdrad.bake(src, level=0, samples=2, write=False).output is None
    w = wrapper.write_wrapper(tmp_path / "b.usda", tmp_path / "w2.usda", src)
    assert w.path == str(tmp_path / "w2.usda")
    assert bakeinfo.inspect_bake(tmp_path / "w2.usda").prims
    pic = render.render_files(src, [tmp_path / "b.usda"], tmp_path / "r.png", width=16,
                              exr=tmp_path / "r.exr")
    assert os.path.exists(pic.png) and os.path.exists(pic.exr)
    report.check_outputs(src, {"csv": tmp_path / "r.csv"})
    rep = report.sweep(src, ["pathtrace"], ["constant"], [0], [2], reference=tmp_path / "b.usda",
                       progress=False)
    assert rep.rows


def test_sweep_takes_single_names_and_refuses_wrong_types(tmp_path):
    """``sweep(stage, "pathtrace")`` swept the methods "p", "a", "t", ... (each skipped)."""
    from usdrad import report

    src = good_stage(str(tmp_path))
    rep = report.sweep(src, "pathtrace", "constant", 0, 2, progress=False)
    assert [(r.method, r.basis, r.level, r.samples) for r in rep.rows] == \
        [("pathtrace", "constant", 0, 2)]
    assert all(r.ok for r in rep.rows)
    for kw, name in ((dict(levels=["0"]), "levels"), (dict(samples=2.5), "samples"),
                     (dict(methods=[1]), "methods")):
        with pytest.raises(TypeError, match=rf"^{name} must be"):
            report.sweep(src, **{"methods": ["pathtrace"], "bases": ["constant"], "levels": [0],
                                 "samples": [2], **kw}, progress=False)
