"""Bad input: every case gives exactly one line ``usdrad: error: FILE[:PRIM]: message`` and
exit status 2, writes nothing, and leaves the input's bytes alone. Geometry problems that a
bake survives (degenerate faces, non-manifold edges, inconsistent winding) give exactly one
warning line and a bake."""

from __future__ import annotations

import hashlib
import os
import re
import subprocess
import sys

import pytest
from support.hostile import without_root_powers
from support.stages import square, write_stage

from usdrad import cli

LAMP = {"name": "lamp", "faces": [square(0, 1, 0, 0.5, "y", flip=True)], "albedo": (0, 0, 0),
        "emission": (4, 4, 4)}
FLOOR = {"name": "floor", "faces": [square(0, 0, 0, 2, "y")], "albedo": (0.5, 0.5, 0.5)}
PTS = [(-1, 0, -1), (0, 0, -1), (0, 0, 1), (-1, 0, 1), (1, 0, -1), (1, 0, 1), (0, 1, -1),
       (0, 1, 1)]
FAST = ["--level", "0", "--samples", "2"]


def _good(d):
    return write_stage(d / "scene.usda", [FLOOR, LAMP])


def _edit_floor(path, fn):
    from pxr import Usd, UsdGeom

    stage = Usd.Stage.Open(str(path))
    fn(UsdGeom.Mesh(stage.GetPrimAtPath("/World/floor")))
    stage.GetRootLayer().Save()
    return str(path)


def _point(value):
    def build(d):
        from pxr import Gf

        def fn(m):
            pts = list(m.GetPointsAttr().Get())
            pts[2] = Gf.Vec3f(0, value, 0)
            m.GetPointsAttr().Set(pts)
        return _edit_floor(_good(d), fn)
    return build


def _welded(faces, pts=PTS, counts=None):
    """The floor replaced by a welded mesh of ``faces`` (point index lists)."""
    def build(d):
        from pxr import Gf

        def fn(m):
            m.GetPointsAttr().Set([Gf.Vec3f(*p) for p in pts])
            m.GetFaceVertexCountsAttr().Set(counts or [len(f) for f in faces])
            m.GetFaceVertexIndicesAttr().Set([i for f in faces for i in f])
        return _edit_floor(_good(d), fn)
    return build


def _text(name, text):
    def build(d):
        p = d / name
        p.write_bytes(text if isinstance(text, bytes) else text.encode())
        return str(p)
    return build


def _stage(meshes, lights=()):
    return lambda d: write_stage(d / "scene.usda", meshes, lights=lights)


def _no_meshes(d):
    from pxr import Usd, UsdGeom

    stage = Usd.Stage.CreateNew(str(d / "scene.usda"))
    UsdGeom.Xform.Define(stage, "/World")
    UsdGeom.BasisCurves.Define(stage, "/World/hair")
    stage.GetRootLayer().Save()
    return str(d / "scene.usda")


def _subdiv(**attrs):
    """The floor as a catmullClark mesh with extra attributes (creases, corners)."""
    def build(d):
        def fn(m):
            m.GetSubdivisionSchemeAttr().Set("catmullClark")
            for name, value in attrs.items():
                m.GetPrim().GetAttribute(name).Set(value)
        return _edit_floor(_good(d), fn)
    return build


def _ball(radius):
    def build(d):
        from pxr import Usd, UsdGeom

        src = _good(d)
        stage = Usd.Stage.Open(src)
        UsdGeom.Sphere.Define(stage, "/World/ball").GetRadiusAttr().Set(radius)
        stage.GetRootLayer().Save()
        return src
    return build


def _display_color(d):
    from pxr import Gf, Usd, UsdGeom, UsdShade

    p = _good(d)
    stage = Usd.Stage.Open(p)
    prim = stage.GetPrimAtPath("/World/floor")
    UsdShade.MaterialBindingAPI(prim).UnbindAllBindings()
    UsdGeom.Mesh(prim).CreateDisplayColorPrimvar().Set([Gf.Vec3f(0.5, 1.2, 0.5)])
    stage.GetRootLayer().Save()
    return p


def _neg_light(stage):
    from pxr import UsdLux

    UsdLux.RectLight.Define(stage, "/World/rect").CreateIntensityAttr(-5.0)


MALFORMED = ('#usda 1.0\ndef Xform "World" {\n    def Mesh "m" {\n'
             '        point3f[] points = [(0, 0, 0), (1, 0\n}\n')

# name, build(dir) -> input, extra args, expected line (regex; {src} {out} are filled in)
ERRORS = [
    ("missing file", lambda d: str(d / "nope.usda"), [], r"{src}: no such file"),
    ("directory", lambda d: (os.mkdir(d / "dir.usda"), str(d / "dir.usda"))[1], [],
     r"{src}: is a directory, not a USD file"),
    ("malformed usda", _text("bad.usda", MALFORMED), [],
     r"{src}:/World/m: cannot parse USD: line 5, column 1: parse error at '\}' in "
     r"</World/m\.points>"),
    ("corrupt usdc", _text("bad.usdc", b"PXR-USDC\x00\x01garbage" * 10), [],
     r"{src}: cannot parse USD: Sdf crate file corrupt, possibly truncated: .*"),
    ("not USD at all", _text("notes.usda", "hello, world\n"), [],
     r"{src}: cannot parse USD: .*"),
    ("empty stage", _text("empty.usda", "#usda 1.0\n"), [],
     r"{src}: stage is empty \(it defines no prims\)"),
    ("no meshes", _no_meshes, [],
     r"{src}: no visible UsdGeom.Mesh or implicit prims to bake \(found only BasisCurves at "
     r"/World/hair: not supported\)"),
    ("no emitters", _stage([FLOOR]), [],
     r"{src}: no emitters: add an emissive material \(emissiveColor\) or a UsdLux .*light; "
     r"nothing would be lit"),
    ("NaN point", _point(float("nan")), [], r"{src}:/World/floor: point 2 is NaN or infinite"),
    ("inf point", _point(float("inf")), [], r"{src}:/World/floor: point 2 is NaN or infinite"),
    ("counts do not match indices", _welded([[0, 3, 2, 1]], counts=[4, 3]), [],
     r"{src}:/World/floor: faceVertexCounts sum to 7 but there are 4 faceVertexIndices"),
    ("index out of range", _welded([[0, 3, 2, 1], [1, 2, 9]], pts=PTS[:4]), [],
     r"{src}:/World/floor: faceVertexIndices reach point 9 but the mesh has 4 points"),
    ("negative index", _welded([[0, 3, 2, 1], [1, 2, -1]], pts=PTS[:4]), [],
     r"{src}:/World/floor: faceVertexIndices hold a negative index -1"),
    # exactly 1 is clamped to 0.99 with a warning (test_mtlx); above 1 is refused
    ("albedo above 1", _stage([dict(FLOOR, albedo=(1.01, 0.5, 0.5)), LAMP]), [],
     r"{src}:/World/floor: material /World/Looks/m0: albedo \(1.01, 0.5, 0.5\) lies outside "
     r"\[0, 1\) \(rho >= 1 never converges\)"),
    ("albedo < 0", _stage([dict(FLOOR, albedo=(-0.1, 0.5, 0.5)), LAMP]), [],
     r"{src}:/World/floor: material /World/Looks/m0: albedo \(-0.1, 0.5, 0.5\) lies outside "
     r"\[0, 1\) \(a negative reflectance\)"),
    ("displayColor > 1", _display_color, [],
     r"{src}:/World/floor: primvars:displayColor: albedo \(0.5, 1.2, 0.5\) lies outside "
     r"\[0, 1\) \(rho >= 1 never converges\)"),
    ("negative emission", _stage([FLOOR, dict(LAMP, emission=(4, -1, 4))]), [],
     r"{src}:/World/lamp: material /World/Looks/m1: negative emission \(4, -1, 4\)"),
    ("negative light", _stage([FLOOR], lights=[_neg_light]), [],
     r"{src}:/World/rect: negative light intensity or color"),
    ("output is the input", _good, ["-o", "{src}"], r"{src}: output would overwrite the input stage"),
    ("output is the input, spelt differently", _good, ["-o", "{dir}/./scene.usda"],
     r"{dir}/\./scene.usda: output would overwrite the input stage"),
    ("output is a link to the input", lambda d: (os.symlink(_good(d), d / "link.usda"),
                                                  str(d / "scene.usda"))[1],
     ["-o", "{dir}/link.usda"], r"{dir}/link.usda: output would overwrite the input stage"),
    ("output directory missing", _good, ["-o", "{dir}/no/such/out.usda"],
     r"{dir}/no/such/out.usda: output directory does not exist"),
    ("output extension", _good, ["-o", "{dir}/out.txt"],
     r"{dir}/out.txt: output must end in .usda, .usdc or .usd"),
    ("mesh too big for memory", _good, ["--level", "14"],
     r"{src}: 536,870,912 elements would need about [0-9.]+ GiB but only [0-9.]+ GiB is available; "
     r"lower --level"),
    ("samples < 1", _good, ["--samples", "0"], r"--samples must be an integer in 1\.\.\d+, got 0"),
    ("crease index out of range", _subdiv(creaseIndices=[0, 9], creaseLengths=[2],
                                          creaseSharpnesses=[2.0]), [],
     r"{src}:/World/floor: creaseIndices hold point 9 but the mesh has 4 points"),
    ("crease lengths", _subdiv(creaseIndices=[0, 1, 2], creaseLengths=[2],
                               creaseSharpnesses=[2.0]), [],
     r"{src}:/World/floor: creaseLengths \[2\] do not add up to the 3 creaseIndices \(each "
     r"crease needs 2 or more points\)"),
    ("crease sharpness NaN", _subdiv(creaseIndices=[0, 1], creaseLengths=[2],
                                     creaseSharpnesses=[float("nan")]), [],
     r"{src}:/World/floor: creaseSharpnesses must be finite and non-negative"),
    ("corner index out of range", _subdiv(cornerIndices=[7], cornerSharpnesses=[1.0]), [],
     r"{src}:/World/floor: cornerIndices hold point 7 but the mesh has 4 points"),
    ("sphere radius 0", _ball(0.0), [],
     r"{src}:/World/ball: radius must be a finite positive number, got 0\.0"),
    ("sphere radius NaN", _ball(float("nan")), [],
     r"{src}:/World/ball: radius must be a finite positive number, got nan"),
]


def _snapshot(d):
    """Every file under ``d`` with its SHA-256."""
    out = {}
    for root, _, files in os.walk(d):
        for f in files:
            p = os.path.join(root, f)
            try:
                out[p] = hashlib.sha256(open(p, "rb").read()).hexdigest()
            except OSError:
                out[p] = None
    return out


def _check_error(rc, stderr, expected, before, d):
    lines = stderr.strip().splitlines()
    assert rc == 2, stderr
    assert len(lines) == 1, lines
    assert re.fullmatch("usdrad: error: " + expected, lines[0]), (lines[0], expected)
    assert _snapshot(d) == before            # nothing written, nothing changed


@pytest.mark.parametrize("name,build,extra,expected", ERRORS, ids=[e[0] for e in ERRORS])
def test_bad_input_is_one_line_exit_2_nothing_written(tmp_path, capfd, name, build, extra,
                                                      expected):
    src = build(tmp_path)
    fill = dict(src=src, dir=str(tmp_path))
    args = [a.format(**fill) for a in extra]
    if "-o" not in args:
        args += ["-o", str(tmp_path / "out.usda")]
    before = _snapshot(tmp_path)
    capfd.readouterr()
    rc = cli.main(["bake", src, *FAST, *args] if "--level" not in args else
                  ["bake", src, "--samples", "2", *args])
    expected = expected.replace("{src}", re.escape(src)).replace("{dir}", re.escape(str(tmp_path)))
    _check_error(rc, capfd.readouterr().err, expected, before, tmp_path)


def _cli(args):
    cmd = [*without_root_powers(), sys.executable, "-m", "usdrad.cli", *args]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=120)


@pytest.mark.slow
def test_unreadable_input(tmp_path):
    src = _good(tmp_path)
    os.chmod(src, 0)
    before = _snapshot(tmp_path)
    r = _cli(["bake", src, "-o", str(tmp_path / "out.usda"), *FAST])
    _check_error(r.returncode, r.stderr,
                 re.escape(src) + ": file is not readable \\(permission denied\\)", before, tmp_path)


@pytest.mark.slow
def test_unwritable_output_directory(tmp_path):
    src = _good(tmp_path)
    ro = tmp_path / "ro"
    ro.mkdir()
    os.chmod(ro, 0o555)
    before = _snapshot(tmp_path)
    out = str(ro / "out.usda")
    r = _cli(["bake", src, "-o", out, *FAST])
    _check_error(r.returncode, r.stderr, re.escape(out) + ": output directory is not writable",
                 before, tmp_path)


def _subdiv_scheme(name):
    def build(d):
        def fn(m):
            m.GetSubdivisionSchemeAttr().Set(name)
        return _edit_floor(_good(d), fn)
    return build


def _subdivided(build):
    def wrapped(d):
        src = build(d)

        def fn(m):
            m.GetSubdivisionSchemeAttr().Set("catmullClark")
        return _edit_floor(src, fn)
    return wrapped


def _skinned_floor(d, joint_indices):
    """A lamp over a floor bound to a one-joint skeleton with the given joint indices."""
    from pxr import Gf, Usd, UsdGeom, UsdSkel

    src = write_stage(d / "scene.usda", [LAMP])
    stage = Usd.Stage.Open(src)
    UsdSkel.Root.Define(stage, "/World/Rig")
    m = UsdGeom.Mesh.Define(stage, "/World/Rig/floor")
    m.CreatePointsAttr([Gf.Vec3f(*p) for p in square(0, 0, 0, 2, "y")])
    m.CreateFaceVertexCountsAttr([4])
    m.CreateFaceVertexIndicesAttr([0, 1, 2, 3])
    m.CreateSubdivisionSchemeAttr("none")
    skel = UsdSkel.Skeleton.Define(stage, "/World/Rig/Skel")
    skel.CreateJointsAttr(["root"])
    skel.CreateBindTransformsAttr([Gf.Matrix4d(1)])
    skel.CreateRestTransformsAttr([Gf.Matrix4d(1)])
    b = UsdSkel.BindingAPI.Apply(m.GetPrim())
    b.CreateSkeletonRel().SetTargets([skel.GetPath()])
    b.CreateJointIndicesPrimvar(False, 1).Set(joint_indices)
    b.CreateJointWeightsPrimvar(False, 1).Set([1.0] * len(joint_indices))
    stage.GetRootLayer().Save()
    return src


# --------------------------------------------------------------- survivable geometry problems

WARNINGS = [
    ("degenerate faces", _stage([dict(FLOOR, faces=[
        square(0, 0, 0, 2, "y"), [(0, 0, 0), (1, 0, 0), (2, 0, 0)],
        [(0, 0, 0)] * 4]), LAMP]),
     r"{src}:/World/floor: 2 degenerate or zero-area faces skipped", 2),
    ("all faces degenerate", _stage([dict(FLOOR, faces=[[(0, 0, 0), (1, 0, 0), (2, 0, 0)]]),
                                     LAMP]),
     r"{src}:/World/floor: all 1 faces are degenerate or zero-area; mesh skipped", 1),
    ("non-manifold edge", _welded([[0, 3, 2, 1], [1, 2, 5, 4], [1, 6, 7, 2]]),
     r"{src}:/World/floor: 1 edges are shared by more than two faces \(non-manifold\); "
     r"baked as is, each face on its own", 0),
    ("inconsistent winding", _welded([[0, 3, 2, 1], [1, 4, 5, 2]], pts=PTS[:6]),
     r"{src}:/World/floor: 1 edges join faces of opposite winding \(inconsistent "
     r"orientation\); each face is baked on its own front side", 0),
    # non-manifold subdivision meshes and faces using a point twice are refined as OpenSubdiv
    # refines them, with no warning; what is still baked as a cage: tests/test_nonmanifold.py
    ("crease edge that is no edge", _subdiv(creaseIndices=[0, 2], creaseLengths=[2],
                                            creaseSharpnesses=[3.0]),
     r"{src}:/World/floor: 1 crease edges are not edges of the mesh \(first: points 0, 2\); "
     r"ignored", 0),
    ("loop subdivision of quads", _subdiv_scheme("loop"),
     r"{src}:/World/floor: 1 faces are not triangles but loop subdivision needs triangles; "
     r"baked as its control cage \(written with subdivisionScheme none, so its shape "
     r"changes\)", 0),
    ("joint indices out of range", lambda d: _skinned_floor(d, [5] * 4),
     r"{src}:/World/Rig/floor: skel:jointIndices reach joint 5 but the skeleton has 1 "
     r"joints; baked at its rest points", 0),
]



@pytest.mark.parametrize("name,build,expected,skipped", WARNINGS, ids=[w[0] for w in WARNINGS])
def test_survivable_geometry_warns_once_and_bakes(tmp_path, capfd, name, build, expected,
                                                  skipped):
    import usdrad

    src = build(tmp_path)
    before = open(src, "rb").read()
    out = tmp_path / "out.usda"
    capfd.readouterr()
    assert cli.main(["bake", src, "-o", str(out), *FAST]) == 0
    err = capfd.readouterr().err.strip().splitlines()
    warnings = [e for e in err if e.startswith("usdrad: warning: ")]
    assert len(warnings) == 1, err
    assert re.fullmatch("usdrad: warning: " + expected.replace("{src}", re.escape(src)),
                        warnings[0]), warnings[0]
    assert out.exists() and open(src, "rb").read() == before
    res = usdrad.bake(src, None, level=0, samples=2, write=False, progress=False)
    assert res.scene.skipped_faces == skipped


def test_degenerate_faces_are_left_out_of_the_bake(tmp_path):
    from pxr import Sdf

    src = WARNINGS[0][1](tmp_path)
    out = tmp_path / "out.usda"
    assert cli.main(["bake", src, "-o", str(out), *FAST, "-q"]) == 0
    layer = Sdf.Layer.FindOrOpen(str(out))
    faces = list(layer.GetAttributeAtPath("/World/floor.primvars:usdrad:sourceFace").default)
    assert faces == [0]                     # faces 1 and 2 were degenerate
