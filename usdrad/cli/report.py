"""``usdrad report``: convergence sweep, table, CSV, Markdown and chart (arguments only; the
work is in :mod:`usdrad.report`)."""

from __future__ import annotations

import argparse
import os
import sys

from .. import report
from ..errors import UsdradError
from ..report import DEFAULTS, REF_FACTOR


def _names(values) -> list[str]:
    """``["a,b", "c"]`` -> ``["a", "b", "c"]``."""
    out = [v.strip() for item in values or [] for v in str(item).split(",") if v.strip()]
    return out


def _ints(values, what: str) -> list[int]:
    try:
        return [int(v) for v in _names(values)]
    except ValueError:
        raise UsdradError(f"--{what} takes integers, e.g. --{what} 16,64,256") from None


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
                   f"{','.join(DEFAULTS['methods'])}); any name usdrad bake accepts, unknown "
                   "ones are reported as skipped")
    p.add_argument("--bases", nargs="+", default=None,
                   help=f"bases (default: {','.join(DEFAULTS['bases'])})")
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
    p.set_defaults(func=_cmd)


def _write(path: str, fn, *args) -> None:
    try:
        fn(*args)
    except OSError as exc:
        raise UsdradError(f"cannot write: {exc.strerror or exc}", file=path) from None


def _cmd(args) -> int:
    stem = os.path.splitext(args.stage)[0] + ".report"
    files = {} if args.no_files else {
        "csv": args.csv or stem + ".csv", "markdown": args.markdown or stem + ".md",
        "chart": args.chart or stem + ".png"}
    for path in files.values():
        d = os.path.dirname(os.path.abspath(path))
        if not os.path.isdir(d):
            raise UsdradError("output directory does not exist", file=path)
    rep = report.sweep(args.stage, _names(args.methods), _names(args.bases),
                       _ints(args.levels, "levels"), _ints(args.samples, "samples"),
                       reference=args.reference, reference_level=args.reference_level,
                       reference_samples=args.reference_samples,
                       save_reference=args.save_reference, seed=args.seed,
                       threads=args.threads, time=args.time, progress=args.progress)
    print(report.table(rep))
    print()
    print(report.summary(rep))
    if files:
        _write(files["csv"], report.write_csv, rep, files["csv"])
        _write(files["chart"], report.write_chart, rep, files["chart"])
        _write(files["markdown"], report.write_markdown, rep, files["markdown"], files["chart"])
        print(f"usdrad: wrote {files['csv']}, {files['markdown']}, {files['chart']}",
              file=sys.stderr)
    return 0
