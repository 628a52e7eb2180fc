"""Data loss: no command ever overwrites a file the input stage reads.

``usdrad bake shot.usda -o geo.usda`` where shot.usda sublayers, references or payloads
geo.usda used to replace the geometry with the delta layer (validation on or off). Every
output that is one of the stage's layers, by its own name, a ``..`` spelling, a symbolic or
a hard link, is refused before baking: exit 2, one line, every file byte-identical."""

from __future__ import annotations

import os

import pytest
from support.hostile import FAST, composed_stage, main, one_error, snapshot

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
