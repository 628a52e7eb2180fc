"""Data loss: no command ever overwrites a file the input stage reads.

``usdrad bake shot.usda -o geo.usda`` where shot.usda sublayers, references or payloads
geo.usda used to replace the geometry with the delta layer (validation on or off). Every
output that is one of the stage's layers, by its own name, a ``..`` spelling, a symbolic or
a hard link, is refused before baking: exit 2, one line, every file byte-identical."""

from __future__ import annotations

import os

import pytest
from support.hostile import (
    FAST,
    READS,
    composed_stage,
    good_stage,
    main,
    one_error,
    reads_stage,
    snapshot,
)

ARCS = ["sublayer", "reference", "payload"]


def _spellings(d, geo):
    os.symlink(geo, os.path.join(d, "soft.usda"))
    os.link(geo, os.path.join(d, "hard.usda"))
    os.mkdir(os.path.join(d, "sub"))
    return {"name": geo, "dotdot": os.path.join(d, "sub", "..", "geo.usda"),
            "symlink": os.path.join(d, "soft.usda"), "hardlink": os.path.join(d, "hard.usda")}


@pytest.mark.parametrize("validate", [True, False], ids=["validate", "no-validate"])
@pytest.mark.parametrize("spelling", ["name", "dotdot", "symlink", "hardlink"])
@pytest.mark.parametrize("arc", ARCS)
def test_bake_output_onto_a_layer_the_stage_uses_is_refused(tmp_path, capfd, arc, spelling,
                                                             validate):
    shot, geo = composed_stage(str(tmp_path), arc)
    out = _spellings(str(tmp_path), geo)[spelling]
    before = snapshot(tmp_path)
    rc, lines = main(capfd, ["bake", shot, "-o", out, *FAST,
                             *([] if validate else ["--no-validate"])])
    one_error(rc, lines, r"output would overwrite a layer that .*shot\.usda uses")
    assert snapshot(tmp_path) == before


def test_the_composed_stage_bakes_beside_its_layers(tmp_path, capfd):
    """The check refuses only the stage's own files: a fresh name beside them bakes."""
    shot, geo = composed_stage(str(tmp_path), "reference")
    rc, lines = main(capfd, ["bake", shot, "-o", tmp_path / "out.usda", *FAST, "-q"])
    assert rc == 0, lines
    assert (tmp_path / "out.usda").exists()


@pytest.mark.parametrize("flag", ["--csv", "--markdown", "--save-reference"])
def test_report_outputs_onto_the_stage_or_its_layers_are_refused(tmp_path, capfd, flag):
    shot, geo = composed_stage(str(tmp_path), "sublayer")
    target = geo if flag != "--markdown" else shot
    before = snapshot(tmp_path)
    rc, lines = main(capfd, ["report", shot, "--methods", "pathtrace", "--bases", "constant",
                             "--levels", "0", "--samples", "2", flag, target])
    one_error(rc, lines, r"output would overwrite")
    assert snapshot(tmp_path) == before


@pytest.mark.parametrize("target", ["stage", "bake", "layer"])
def test_render_exr_onto_an_input_is_refused(tmp_path, capfd, target):
    shot, geo = composed_stage(str(tmp_path), "sublayer")
    bake = str(tmp_path / "out.usda")
    assert main(capfd, ["bake", shot, "-o", bake, *FAST, "-q"])[0] == 0
    exr = {"stage": shot, "bake": bake, "layer": geo}[target]
    before = snapshot(tmp_path)
    rc, lines = main(capfd, ["render", shot, bake, "-o", tmp_path / "x.png", "--exr", exr,
                             "--width", "16"])
    one_error(rc, lines, r"the EXR must end in \.exr")
    assert snapshot(tmp_path) == before


# ------------------------------------------------------------------ every file a stage can read

#: Every command slot that writes a file: (name, extensions it takes or None for any, the
#: command line for target T given the stage S, a finished bake B and a fresh directory D).
SLOTS = {
    "bake -o": ((".usda",), lambda S, B, D, T: ["bake", S, "-o", T, *FAST]),
    "bake --compose": ((".usda",), lambda S, B, D, T: ["bake", S, "-o", f"{D}/fresh.usda",
                                                       "--compose", T, *FAST]),
    "compose -o": ((".usda",), lambda S, B, D, T: ["compose", B, "-o", T]),
    "render -o": ((".png",), lambda S, B, D, T: ["render", S, B, "-o", T, "--width", "16"]),
    "render --exr": ((".exr",), lambda S, B, D, T: ["render", S, B, "-o", f"{D}/x.png",
                                                    "--exr", T, "--width", "16"]),
    # the EXR render writes beside its PNG by default
    "render -o (EXR beside)": ((".exr",), lambda S, B, D, T: [
        "render", S, B, "-o", os.path.splitext(T)[0] + ".png", "--width", "16"]),
    **{f"report {flag}": (exts, lambda S, B, D, T, flag=flag: [
        "report", S, "--methods", "pathtrace", "--bases", "constant", "--levels", "0",
        "--samples", "2", flag, T])
       for flag, exts in (("--csv", None), ("--markdown", None), ("--chart", (".png",)))},
}

CASES = [(slot, name) for slot, (exts, _) in SLOTS.items() for name in READS
         if exts is None or name.endswith(exts)]


@pytest.fixture(scope="module")
def reads(tmp_path_factory):
    """(directory, stage, bake) with every file of READS beside the stage."""
    from usdrad import cli

    d = tmp_path_factory.mktemp("reads")
    stage = reads_stage(str(d))
    bake = str(d / "baked.usda")
    assert cli.main(["bake", stage, "-o", bake, *FAST, "-q"]) == 0
    return d, stage, bake


@pytest.mark.parametrize(("slot", "name"), CASES, ids=[f"{s}:{n}" for s, n in CASES])
def test_no_output_replaces_a_file_the_stage_can_read(reads, capfd, slot, name):
    """One check for every output: layers of every variant (selected or not), payloads,
    clips and their manifest, textures, a DomeLight's texture, an IES profile, a MaterialX
    document and the texture it names."""
    d, stage, bake = reads
    target = str(d / name)
    before = snapshot(d)
    rc, lines = main(capfd, SLOTS[slot][1](stage, bake, str(d), target))
    one_error(rc, lines, r"would overwrite a (layer|file) that .*reads\.usda")
    assert snapshot(d) == before


def test_every_read_file_is_one_of_the_stage_inputs(reads):
    from usdrad.usd.inputs import stage_inputs

    d, stage, _ = reads
    found = stage_inputs(stage)
    missing = [n for n in READS if os.path.realpath(d / n) not in found.layers + found.assets]
    assert missing == []
    assert os.path.realpath(d / "sub.usda") in found.layers
    assert os.path.realpath(d / "tex/albedo.png") in found.assets


def test_a_fresh_name_beside_the_read_files_is_written(reads, capfd, tmp_path):
    """The check refuses only the stage's files: render and report outputs elsewhere in the
    same directory are fine."""
    d, stage, bake = reads
    rc, lines = main(capfd, ["render", stage, bake, "-o", d / "picture.png", "--width", "16",
                             "-q"])
    assert rc == 0, lines
    assert (d / "picture.png").exists() and (d / "picture.exr").exists()


def _shared() -> str | None:
    """``shared/`` beside the repository (or beside one of its parents), if there."""
    here = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    while True:
        cand = os.path.join(os.path.dirname(here), "shared")
        if os.path.isdir(os.path.join(cand, "assets")):
            return cand
        if os.path.dirname(here) == here:
            return None
        here = os.path.dirname(here)


def test_the_chess_sets_materialx_textures_are_inputs():
    """The Open Chess Set names its textures only inside MaterialX documents (which usd-core
    cannot compose): they are files the stage reads all the same (read-only check)."""
    from usdrad.usd.inputs import stage_inputs

    shared = _shared()
    stage = shared and os.path.join(shared, "assets", "stages", "chess_dome.usda")
    if not stage or not os.path.isfile(stage):
        pytest.skip("shared/assets/stages/chess_dome.usda is not here")
    found = stage_inputs(stage)
    pawn = os.path.realpath(os.path.join(shared, "assets", "OpenChessSet", "assets", "Pawn",
                                         "tex", "pawn_black_base_color.jpg"))
    assert os.path.isfile(pawn) and pawn in found.assets
    assert any(f.endswith("Pawn_mat.mtlx") for f in found.layers + found.assets)


@pytest.mark.parametrize("slot", ["bake -o", "report --chart"])
def test_an_output_where_the_stage_names_a_missing_file_is_refused(tmp_path, capfd, slot):
    """A sublayer or texture the stage names but that is not there yet: written there, the
    output would become one of the stage's own inputs (a bake as the source's sublayer)."""
    from pxr import Sdf

    src = good_stage(str(tmp_path))
    layer = Sdf.Layer.FindOrOpen(src)
    layer.subLayerPaths.append("./later.usda")
    shader = Sdf.CreatePrimInLayer(layer, "/World/unbound")
    shader.specifier = Sdf.SpecifierDef
    shader.typeName = "Shader"
    Sdf.AttributeSpec(shader, "inputs:file", Sdf.ValueTypeNames.Asset).default = \
        Sdf.AssetPath("./tex/later.png")
    layer.Save()
    os.mkdir(tmp_path / "tex")
    target = {"bake -o": "later.usda", "report --chart": "tex/later.png"}[slot]
    args = ["bake", src, "-o", tmp_path / target, *FAST, "--no-validate"] \
        if slot == "bake -o" else ["report", src, "--methods", "pathtrace", "--bases",
                                   "constant", "--levels", "0", "--samples", "2", "--chart",
                                   tmp_path / target]
    before = snapshot(tmp_path)
    rc, lines = main(capfd, args)
    one_error(rc, lines, r"would become a file that .*scene\.usda names but cannot find")
    assert snapshot(tmp_path) == before
