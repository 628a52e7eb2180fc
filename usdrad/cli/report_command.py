"""``usdrad report``: convergence sweep, table, CSV, Markdown and chart (arguments only; the
work is in :mod:`usdrad.report`)."""

from __future__ import annotations

import argparse
import os
import sys

from ..errors import UsdradError
from ..settings import METHODS, REF_FACTOR
from ..settings import REPORT_DEFAULTS as DEFAULTS


def _names(values) -> list[str]:
    """``["a,b", "c"]`` -> ``["a", "b", "c"]``."""
    out = [v.strip() for item in values or [] for v in str(item).split(",") if v.strip()]
    return out


def _ints(values, what: str, example: str) -> list[int]:
    try:
        return [int(v) for v in _names(values)]
    except ValueError:
        raise UsdradError(f"--{what} takes integers, e.g. --{what} {example}") from None


def register(sub) -> None:
    p = sub.add_parser(
        "report", help="convergence sweep over methods/bases/levels/samples",
        description="Bake STAGE in memory for every method x basis x level x samples, measure "
        "each against a reference (a supplied bake, or a path-traced constant bake one level "
        f"finer with {REF_FACTOR}x the samples per element of the finest sweep point), print "
        "the table and write CSV, Markdown and a log-log chart.")
    p.add_argument("stage", help="input USD stage")
    p.add_argument("--methods", nargs="+", default=None,
                   help=f"methods, comma or space separated (default: "
                   f"{','.join(DEFAULTS['methods'])}); any of {', '.join(METHODS)}")
    p.add_argument("--bases", nargs="+", default=None,
                   help=f"bases (default: {','.join(DEFAULTS['bases'])}); any of %s")
    p.add_argument("--levels", nargs="+", default=None,
                   help=f"uniform levels (default: {','.join(map(str, DEFAULTS['levels']))})")
    p.add_argument("--samples", nargs="+", default=None,
                   help="samples per element (default: "
                   f"{','.join(map(str, DEFAULTS['samples']))})")
    p.add_argument("--reference", metavar="BAKE",
                   help="measure against this uniform bake layer instead of baking a reference")
    p.add_argument("--reference-level", type=int, default=None,
                   help="level of the automatic reference (default: finest sweep level + 1)")
    p.add_argument("--reference-samples", type=int, default=None,
                   help="samples per element of the automatic reference (default: "
                   f"{REF_FACTOR} x max samples / 4^(reference level - finest level))")
    p.add_argument("--save-reference", metavar="BAKE",
                   help="also write the automatic reference as a bake layer (reuse it with "
                   "--reference)")
    p.add_argument("--seed", type=int, default=0, help="random seed (default: %(default)s)")
    p.add_argument("--threads", type=int, default=None, help="worker threads (default: all)")
    p.add_argument("--time", type=float, default=None, help="time code to bake at")
    p.add_argument("--csv", help="CSV to write (default: <stem>.report.csv beside the stage)")
    p.add_argument("--markdown", help="Markdown to write (default: <stem>.report.md)")
    p.add_argument("--chart", help="PNG chart to write (default: <stem>.report.png)")
    p.add_argument("--no-files", action="store_true", help="print the table only")
    p.add_argument("--progress", action=argparse.BooleanOptionalAction,
                   default=None, help="progress bar on stderr (default: when stderr is a "
                   "terminal)")
    p.set_defaults(func=_cmd, load=load)
    p.defer(basis_names)


def basis_names(p) -> None:
    """``--bases`` help lists the kinds :mod:`usdrad.bases` has (deferred: they import numba,
    :class:`~usdrad.cli.parser.Parser`)."""
    action = next(a for a in p._actions if a.dest == "bases")
    action.help = action.help.replace("%s", load()[1].SYNTAX)


def load():
    """The work (numba, pxr, Embree, matplotlib): imported when the command runs."""
    from .. import bases, report

    return report, bases


def _check_names(methods: list[str], bases: list[str], parse) -> None:
    """Refuse an unknown method or basis before the sweep (a typo would only show as skipped
    rows after it); ``parse`` reads a basis name (:func:`usdrad.bases.parse`)."""
    for m in methods:
        if m not in METHODS:
            raise UsdradError(f"--methods: unknown method {m!r}; valid: {', '.join(METHODS)}")
    for b in bases:
        try:
            parse(b)
        except UsdradError as exc:
            raise UsdradError(f"--bases: {exc}") from None


def _cmd(args) -> int:
    report, bases = load()
    stem = os.path.splitext(args.stage)[0] + ".report"
    files = {} if args.no_files else {
        "csv": args.csv or stem + ".csv", "markdown": args.markdown or stem + ".md",
        "chart": args.chart or stem + ".png"}
    levels = _ints(args.levels, "levels", "1,2,3")
    samples = _ints(args.samples, "samples", "16,64,256")
    _check_names(_names(args.methods), _names(args.bases), bases.parse)
    report.check_outputs(args.stage, files, args.save_reference, args.reference)
    rep = report.sweep(args.stage, _names(args.methods), _names(args.bases), levels, samples,
                       reference=args.reference, reference_level=args.reference_level,
                       reference_samples=args.reference_samples,
                       save_reference=args.save_reference, seed=args.seed,
                       threads=args.threads, time=args.time, progress=args.progress)
    print(report.table(rep))
    print()
    print(report.summary(rep))
    if files:
        wrote = report.write_files(rep, files)
        print(f"usdrad: wrote {', '.join(wrote)}", file=sys.stderr)
    return 0
