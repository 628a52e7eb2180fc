"""The basis is a value read once (:func:`usdrad.bases.parse`): past the bases, no stage of
the bake tests a basis by its name."""

from __future__ import annotations

import os
import re

import pytest

from usdrad import bases
from usdrad.errors import UsdradError

ROOT = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "usdrad")
NAMES = "|".join(re.escape(n) for n in bases.KINDS)
#: A basis name compared, tested for membership or prefix-matched as a string.
BY_NAME = re.compile(rf"""(==|!=|\bin\b|startswith\()\s*\(?\s*["']({NAMES})["'"""
                     rf"""]|["']({NAMES})["']\s*(==|!=|\bin\b)|partition\(":"\)""")
#: The stages a basis walks through from the settings to a method's field.
WALK = ["bake.py", "plan.py", "refine.py", "distributed.py", "methods"]


def walk_sources():
    for entry in WALK:
        path = os.path.join(ROOT, entry)
        files = [path] if entry.endswith(".py") else [
            os.path.join(path, f) for f in sorted(os.listdir(path)) if f.endswith(".py")]
        for f in files:
            yield os.path.relpath(f, ROOT), open(f).read()


def test_no_stage_of_the_walk_tests_a_basis_by_its_name():
    """The base had 28 such tests (``name in ("constant", "haar")``, ``basis ==
    "bilinear-nodal"``, ``basis.partition(":")``) in bake, plan and the methods."""
    hits = [f"{name}:{src[:m.start()].count(chr(10)) + 1}: {m.group(0)}"
            for name, src in walk_sources() for m in BY_NAME.finditer(src)]
    assert hits == []


def test_the_checker_sees_a_name_test():
    assert BY_NAME.search('if name in ("constant", "haar"):')
    assert BY_NAME.search('    if basis == "bilinear-nodal":')
    assert BY_NAME.search('cbasis.startswith("haar")')
    assert not BY_NAME.search('basis.elementwise and method == "pathtrace"')


def test_a_name_is_read_once():
    assert bases.parse("legendre:2") is bases.parse("legendre:2")
    b = bases.parse("haar:0.25")
    assert (b.name, b.threshold, b.text, str(b)) == ("haar", 0.25, "haar:0.25", "haar:0.25")
    assert b.elementwise and b.coarse == bases.CONSTANT and b.interpolation == "uniform"


@pytest.mark.parametrize("text,kind", [("constant", bases.ConstantBasis),
                                       ("bilinear", bases.BilinearBasis),
                                       ("bilinear-nodal", bases.NodalBasis),
                                       ("legendre:0", bases.LegendreBasis),
                                       ("haar", bases.HaarBasis)])
def test_every_kind_reads_its_name(text, kind):
    b = bases.parse(text)
    assert type(b) is kind and bases.KINDS[b.name] is kind
    assert kind.syntax.split(" ")[0].rstrip(",").split(":")[0] == b.name
    assert b.help.startswith(b.name)


def test_what_is_not_a_basis_is_refused_with_the_names():
    with pytest.raises(UsdradError, match=re.escape(f"unknown basis 'cubic' ({bases.SYNTAX})")):
        bases.parse("cubic")
    assert bases.SYNTAX == ("constant, bilinear, bilinear-nodal, legendre:K (K = 0..3), haar, "
                            "haar:EPS (drop Haar details below EPS times the brightest value)")
