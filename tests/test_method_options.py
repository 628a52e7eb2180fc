"""Method options are declared by their methods (:mod:`usdrad.methods`): the flags, the
checks and the refusal with another method come from the declarations, and every flag an
error names exists."""

from __future__ import annotations

import re

import pytest

from usdrad import cli, methods
from usdrad.errors import UsdradError
from usdrad.settings import BakeSettings

FLAG = re.compile(r"(?<![\w-])--[a-z][a-z-]*")


def bake_parser():
    sub = next(a for a in cli.build_parser()._actions if a.choices and "bake" in a.choices)
    return sub.choices["bake"].complete()


def bake_flags() -> set[str]:
    return {s for a in bake_parser()._actions for s in a.option_strings}


def refusals() -> list[str]:
    """The message of every refusal a method option can give: a value out of range, one
    given with another method, one no method declares."""
    out = []
    for name, (method, opt) in methods.OPTIONS.items():
        other = next(m for m in methods.REGISTRY if m != method)
        bad = "nonsense" if opt.kind is not str else 7
        for s in (BakeSettings(method=method, **{name: bad}),
                  BakeSettings(method=other, **{name: opt.choices[-1] if opt.choices else
                                                (opt.lo or 0) + 1})):
            with pytest.raises(UsdradError) as exc:
                methods.check(s)
            out.append(exc.value.message)
    with pytest.raises(UsdradError) as exc:
        methods.check(BakeSettings(solvr="jacobi"))
    out.append(exc.value.message)
    return out


def test_every_flag_an_option_error_names_exists():
    """``--coarse-samples``, ``--solver-tolerance`` and ``--max-iterations`` were named but do
    not exist: an option without a flag is named as the setting."""
    flags = bake_flags()
    messages = refusals()
    assert len(messages) == 2 * len(methods.OPTIONS) + 1
    named = {f for m in messages for f in FLAG.findall(m)}
    assert named - flags == set(), messages
    assert any("coarse_samples is an option of --method gather" in m for m in messages)


def test_flags_come_from_the_declarations():
    p = bake_parser()
    by_dest = {a.dest: a for a in p._actions}
    declared = [o for _, o in methods.OPTIONS.values() if o.flag]
    assert {o.name for o in declared} == {"coarse_level", "solver"}
    for o in declared:
        a = by_dest[o.name]
        assert a.option_strings == ["--" + o.name.replace("_", "-")]
        assert a.default == o.default and a.help == o.help
        assert tuple(a.choices or ()) == o.choices
    for _, o in methods.OPTIONS.values():
        if not o.flag:
            assert o.name not in by_dest


def test_the_command_line_passes_options_to_the_method():
    args = cli.build_parser().parse_args(["bake", "x.usda", "--method", "galerkin",
                                          "--solver", "jacobi"])
    s = cli.bake_command.settings_from(args)
    assert s.options == (("solver", "jacobi"),)
    assert methods.keywords(s) == dict(solver="jacobi", tol=1e-6, max_iter=10_000)
    plain = cli.bake_command.settings_from(cli.build_parser().parse_args(["bake", "x.usda"]))
    assert plain.options == ()


def test_keywords_are_the_declared_ones():
    s = BakeSettings(method="gather", coarse_samples=64, clamp=True)
    methods.check(s)
    assert methods.keywords(s) == dict(coarse_level=None, coarse_samples=64, clamp=True)
    assert methods.keywords(BakeSettings(method="shoot", target_error=0.1)) == dict(
        target_error=0.1, time_limit=None, max_samples=None)
    assert methods.keywords(BakeSettings()) == {}


@pytest.mark.parametrize("kw,msg", [
    (dict(method="galerkin", solver_tolerance=0.0), r"^solver_tolerance must lie in \(0, 1\)"),
    (dict(method="galerkin", max_iterations=0), r"^max_iterations must be an integer of 1"),
    (dict(method="gather", coarse_level=99), r"^--coarse-level must be an integer in 0\.\.22"),
    (dict(method="galerkin", solver="lu"), r"^--solver must be one of auto, gauss-seidel"),
    (dict(max_iterations=5), r"^max_iterations is an option of --method galerkin, not pathtrace"),
    (dict(coarse_level=1), r"^--coarse-level is an option of --method gather, not pathtrace"),
])
def test_values_and_owners_are_checked(kw, msg):
    with pytest.raises(UsdradError, match=msg):
        methods.check(BakeSettings(**kw))


def test_a_default_value_with_another_method_is_no_refusal():
    methods.check(BakeSettings(solver="auto", coarse_level=None))
