"""What the reliability tests share: small stages a careless or hostile user might hand
over, a way to run a command and read back its exit status and stderr lines, and snapshots
of a directory's bytes (a failure must leave every file as it was)."""

from __future__ import annotations

import hashlib
import os
import subprocess
import sys

from .stages import square, write_stage

LAMP = {"name": "lamp", "faces": [square(0, 1, 0, 0.5, "y", flip=True)], "albedo": (0, 0, 0),
        "emission": (4, 4, 4)}
FLOOR = {"name": "floor", "faces": [square(0, 0, 0, 2, "y")], "albedo": (0.5, 0.5, 0.5)}
#: The cheapest bake that still traces: one element per face, two samples.
FAST = ["--level", "0", "--samples", "2"]

GEO = """#usda 1.0
(
    defaultPrim = "World"
    metersPerUnit = 1
    upAxis = "Y"
)
def Xform "World"
{
    def Mesh "floor"
    {
        int[] faceVertexCounts = [4]
        int[] faceVertexIndices = [0, 1, 2, 3]
        point3f[] points = [(-1, 0, 1), (1, 0, 1), (1, 0, -1), (-1, 0, -1)]
        uniform token subdivisionScheme = "none"
        color3f[] primvars:displayColor = [(0.5, 0.5, 0.5)]
    }
    def DomeLight "sky"
    {
    }
}
"""


def good_stage(d) -> str:
    """A floor under an emissive lamp: ``d/scene.usda``."""
    return write_stage(os.path.join(d, "scene.usda"), [FLOOR, LAMP])


def write(path, text: str) -> str:
    with open(path, "w") as f:
        f.write(text)
    return str(path)


def composed_stage(d, arc: str) -> tuple[str, str]:
    """``shot.usda`` that uses ``geo.usda`` through ``arc`` (sublayer, reference, payload):
    returns (shot, geo)."""
    geo = write(os.path.join(d, "geo.usda"), GEO)
    head = '#usda 1.0\n(\n    defaultPrim = "World"\n    metersPerUnit = 1\n    upAxis = "Y"\n'
    if arc == "sublayer":
        text = head + '    subLayers = [@geo.usda@]\n)\n'
    else:
        key = "references" if arc == "reference" else "payload"
        text = head + f')\ndef "World" (\n    prepend {key} = @geo.usda@</World>\n)\n{{\n}}\n'
    return write(os.path.join(d, "shot.usda"), text), geo


def snapshot(d) -> dict:
    """Every file under ``d`` with its SHA-256 (None where unreadable)."""
    out = {}
    for root, _, files in os.walk(d):
        for f in files:
            p = os.path.join(root, f)
            try:
                with open(p, "rb") as fh:
                    out[p] = hashlib.sha256(fh.read()).hexdigest()
            except OSError:
                out[p] = None
    return out


def run(args, timeout=300, preexec_fn=None, env=None, cwd=None) -> tuple[int, list[str], str]:
    """``usdrad ARGS`` in a fresh process: (exit status, stderr lines, stdout)."""
    r = subprocess.run([sys.executable, "-m", "usdrad.cli", *map(str, args)],
                       capture_output=True, text=True, timeout=timeout, preexec_fn=preexec_fn,
                       env=env, cwd=cwd)
    return r.returncode, r.stderr.strip().splitlines(), r.stdout


def main(capfd, args) -> tuple[int, list[str]]:
    """``usdrad ARGS`` in this process: (exit status, stderr lines)."""
    from usdrad import cli

    capfd.readouterr()
    rc = cli.main([str(a) for a in args])
    return rc, capfd.readouterr().err.strip().splitlines()


def one_error(rc, lines, pattern=None) -> str:
    """The single ``usdrad: error:`` line of a refused command (exit 2, no traceback)."""
    import re

    assert rc == 2, lines
    assert len(lines) == 1, lines
    assert lines[0].startswith("usdrad: error: "), lines
    assert "Traceback" not in lines[0] and "internal error" not in lines[0], lines
    if pattern is not None:
        assert re.search(pattern, lines[0]), (pattern, lines[0])
    return lines[0]


#: ``reads.usda``: a stage that reads a file through every kind of arc and asset a stage can
#: hold (names relative to its directory -> what it is). The selected variant is ``a``.
READS = {"sub.usda": "sublayer", "geo_a.usda": "selected variant's reference",
         "geo_b.usda": "unselected variant's reference", "pay.usda": "payload",
         "clip.usda": "value clip", "manifest.usda": "clip manifest",
         "tex/albedo.png": "texture", "sky.exr": "DomeLight texture", "lamp.ies": "IES profile",
         "look.mtlx": "MaterialX document", "tex/mtlx_base.png": "MaterialX document's texture"}

_READS = """#usda 1.0
(
    defaultPrim = "World"
    metersPerUnit = 1
    upAxis = "Y"
    subLayers = [@./sub.usda@]
)
def Xform "World" (
    variantSets = ["look"]
    variants = { string look = "a" }
    prepend payload = @./pay.usda@</P>
)
{
    variantSet "look" = {
        "a" {
            def "A" (
                prepend references = @./geo_a.usda@</G>
            )
            {
            }
        }
        "b" {
            def "B" (
                prepend references = @./geo_b.usda@</G>
            )
            {
            }
        }
    }
    def Mesh "floor"
    {
        int[] faceVertexCounts = [4]
        int[] faceVertexIndices = [0, 1, 2, 3]
        point3f[] points = [(-1, 0, 1), (1, 0, 1), (1, 0, -1), (-1, 0, -1)]
        uniform token subdivisionScheme = "none"
    }
    def Xform "clipped" (
        clips = {
            dictionary default = {
                double2[] active = [(0, 0)]
                asset[] assetPaths = [@./clip.usda@]
                asset manifestAssetPath = @./manifest.usda@
                string primPath = "/C"
                double2[] times = [(0, 0)]
            }
        }
    )
    {
    }
    def Shader "unbound_texture"
    {
        uniform token info:id = "UsdUVTexture"
        asset inputs:file = @./tex/albedo.png@
    }
    def DomeLight "sky"
    {
        asset inputs:texture:file = @./sky.exr@
    }
    def SphereLight "spot" (
        prepend apiSchemas = ["ShapingAPI"]
    )
    {
        float inputs:intensity = 0
        asset inputs:shaping:ies:file = @./lamp.ies@
    }
    def Shader "mtlx_surface"
    {
        uniform token info:implementationSource = "sourceAsset"
        uniform asset info:mtlx:sourceAsset = @./look.mtlx@
    }
}
"""

_MTLX = """<?xml version="1.0"?>
<materialx version="1.38" fileprefix="tex/">
  <image name="base_tex" type="color3">
    <input name="file" type="filename" value="mtlx_base.png" />
  </image>
  <standard_surface name="sr" type="surfaceshader">
    <input name="base_color" type="color3" nodename="base_tex" />
  </standard_surface>
  <surfacematerial name="m" type="material">
    <input name="surfaceshader" type="surfaceshader" nodename="sr" />
  </surfacematerial>
</materialx>
"""


def reads_stage(d) -> str:
    """``d/reads.usda`` and every file of :data:`READS` (tiny but valid images)."""
    import numpy as np
    import OpenImageIO as oiio

    os.makedirs(os.path.join(d, "tex"), exist_ok=True)
    for name in ("sub", "geo_a", "geo_b", "pay", "clip", "manifest"):
        prim = {"pay": "P", "clip": "C", "manifest": "C"}.get(name, "G")
        write(os.path.join(d, f"{name}.usda"), f'#usda 1.0\ndef Xform "{prim}"\n{{\n}}\n'
              if name != "sub" else "#usda 1.0\n")
    for name in ("tex/albedo.png", "tex/mtlx_base.png", "sky.exr"):
        exr = name.endswith(".exr")
        w = 4 if exr else 2          # a dome's 'automatic' format reads 2:1 latlong maps
        out = oiio.ImageOutput.create(os.path.join(d, name))
        out.open(os.path.join(d, name), oiio.ImageSpec(w, 2, 3, "half" if exr else "uint8"))
        out.write_image(np.full((2, w, 3), 0.5 if exr else 128,
                                np.float32 if exr else np.uint8))
        out.close()
    write(os.path.join(d, "lamp.ies"), "IESNA:LM-63-2002\nTILT=NONE\n1 1000 1 1 1 1 2 0 0 0\n"
          "1 1 100\n0\n0\n100\n")
    write(os.path.join(d, "look.mtlx"), _MTLX)
    return write(os.path.join(d, "reads.usda"), _READS)


def without_root_powers() -> list[str]:
    """Command prefix that runs a child without root's override of file permissions (as a
    user of a system-wide install is); [] when not root."""
    import shutil

    import pytest

    if os.geteuid() != 0:
        return []
    setpriv = shutil.which("setpriv")
    if setpriv is None:
        pytest.skip("running as root without setpriv: permissions cannot be tested")
    return [setpriv, "--bounding-set=-dac_override,-dac_read_search"]


def read_only_package(d) -> str:
    """A copy of the usdrad package under ``d/pkg`` (no compiled caches), read-only, and
    every directory up to it traversable by anyone: the directory to put on PYTHONPATH."""
    import shutil

    import usdrad

    src = os.path.dirname(usdrad.__file__)
    pkg = os.path.join(d, "pkg")
    shutil.copytree(src, os.path.join(pkg, "usdrad"),
                    ignore=shutil.ignore_patterns("__pycache__"))
    for root, _dirs, files in os.walk(pkg):
        for f in files:
            os.chmod(os.path.join(root, f), 0o444)
        os.chmod(root, 0o555)
    os.chmod(d, 0o755)
    return pkg
