"""Command line: parses arguments and calls the importable API, nothing more.

Exit codes: 0 ok, 2 user error (one line, no traceback), 1 internal error,
130 / 143 interrupted by SIGINT / SIGTERM.
"""

from __future__ import annotations

import argparse
import os
import signal
import sys

from . import __version__
from .errors import BakeInterrupted, UsdradError, note_signal, raise_if_interrupted


def _bake_parser(sub):
    p = sub.add_parser("bake", help="bake radiosity into a delta layer over STAGE",
                       description="Bake diffuse global illumination of STAGE into a layer of "
                       "primvars:radiosity that composes over it (subLayers = [bake, STAGE]). "
                       "The input is never modified.")
    p.add_argument("stage", help="input USD stage (.usda, .usdc, .usd)")
    p.add_argument("-o", "--output", help="bake layer to write (default: "
                   "<stem>.radiosity.usda beside the input; .usdc accepted)")
    p.add_argument("--basis", default="constant", type=_basis_name, metavar="BASIS",
                   help="constant: one value per element (uniform primvar); bilinear: "
                   "continuous L2 projection (vertex primvar); bilinear-nodal: B evaluated at "
                   "the vertices (vertex primvar); legendre:K (K = 0..3): per-element "
                   "orthonormal polynomials (faceVarying primvar plus primvars:radiosity:coeffs); "
                   "haar or haar:EPS: quadtree averages, details below EPS times the brightest "
                   "value dropped (uniform primvar plus every level in primvars:radiosity:coeffs)."
                   " Default: %(default)s")
    p.add_argument("--method", default="pathtrace", choices=["pathtrace", "gather", "galerkin"],
                   help="pathtrace: path tracing at every sample; gather: a coarse path-traced "
                   "bake (--coarse-level), then direct light plus one bounce that looks the "
                   "coarse solution up; galerkin: element-to-element transport by cosine rays, "
                   "solved iteratively (bilinear-nodal: collocation). Default: %(default)s")
    p.add_argument("--coarse-level", type=int, default=None,
                   help="gather: depth of the coarse mesh (default: per patch, two levels above "
                   "its fine elements)")
    p.add_argument("--clamp", action="store_true",
                   help="clamp the field to non-negative values where it is evaluated (a "
                   "remedy for the overshoot of bilinear and Legendre projections)")
    p.add_argument("--allocation", default="element", choices=["element", "area", "area-aware"],
                   help="share of the sample budget per element: the same for each (element), "
                   "proportional to area (area), or by area above a floor (area-aware). "
                   "Default: %(default)s")
    p.add_argument("--level", type=_level, default="auto",
                   help="uniform quadtree depth, 4^L elements per patch, or 'auto': per patch, "
                   "elements about 1/32 of the scene diagonal across (default: %(default)s)")
    p.add_argument("--samples", type=int, default=256,
                   help="Monte Carlo samples per element (per vertex for bilinear-nodal; "
                   "default: %(default)s)")
    p.add_argument("--seed", type=int, default=0, help="random seed (default: %(default)s)")
    p.add_argument("--threads", type=int, default=None,
                   help="worker threads (default: all cores); results do not depend on it")
    p.add_argument("--time", type=float, default=None,
                   help="time code to bake at (default: the stage's default time)")
    p.add_argument("--no-validate", action="store_true",
                   help="skip UsdValidation of the composed result")
    p.add_argument("--preview", action="store_true",
                   help="add a variant set usdradPreview (off by default) whose 'radiosity' "
                   "variant binds a material showing the bake in any Hydra viewer")
    p.add_argument("--expand-instancers", action="store_true",
                   help="bake each PointInstancer instance as its own geometry (default: "
                   "instances only occlude and reflect light)")
    g = p.add_argument_group("adaptive refinement", "start at --min-level and split elements "
                             "whose projection error exceeds --tolerance, never for noise")
    g.add_argument("--adaptive", action="store_true",
                   help="refine where the lighting asks for it instead of to a uniform --level")
    g.add_argument("--tolerance", type=float, default=0.05,
                   help="relative projection error that triggers a split (default: %(default)s)")
    g.add_argument("--min-level", type=int, default=1, help="coarsest level (default: %(default)s)")
    g.add_argument("--max-level", type=int, default=6, help="finest level (default: %(default)s)")
    g.add_argument("--max-elements", type=int, default=None,
                   help="stop refining at this many elements (default: no budget)")
    g.add_argument("--max-samples-factor", type=int, default=8,
                   help="an element whose error is still uncertain is re-probed with doubled "
                   "samples, up to this multiple of --samples (default: %(default)s)")
    g.add_argument("--norm", choices=["local", "mean"], default="local",
                   help="errors relative to the local radiosity (floored at 5%% of the scene "
                   "mean) or to the scene mean (default: %(default)s)")
    g = p.add_argument_group("distributed", "trace chunks of elements on a Dask cluster "
                             "(pip install 'usdrad[dask]'); results identical to one process")
    d = g.add_mutually_exclusive_group()
    d.add_argument("--scheduler", metavar="ADDRESS",
                   help="a running Dask scheduler (tcp://host:8786); workers must see STAGE "
                   "at the same path")
    d.add_argument("--workers", type=int, metavar="N",
                   help="start a local cluster of N worker processes (--threads each, default 1)")
    p.add_argument("--progress", action=argparse.BooleanOptionalAction, default=None,
                   help="progress bar on stderr (default: when stderr is a terminal)")
    p.add_argument("-q", "--quiet", action="store_true", help="no summary, no warnings")
    p.set_defaults(func=_cmd_bake)


def _level(text: str):
    if text == "auto":
        return text
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected 'auto' or an integer, got {text!r}") from None


def _cmd_bake(args) -> int:
    from .baker import bake

    if args.scheduler is not None or args.workers is not None:
        from functools import partial

        from . import distributed

        bake = partial(distributed.bake, scheduler=args.scheduler, workers=args.workers,
                       threads_per_worker=args.threads or 1)
    res = bake(args.stage, args.output, method=args.method, basis=args.basis, level=args.level,
               samples=args.samples, seed=args.seed, threads=args.threads, time=args.time,
               progress=args.progress, validate=not args.no_validate, preview=args.preview,
               expand_instancers=args.expand_instancers, adaptive=args.adaptive,
               tolerance=args.tolerance, min_level=args.min_level, max_level=args.max_level,
               max_elements=args.max_elements, norm=args.norm,
               max_samples_factor=args.max_samples_factor, **_method_options(args))
    if not args.quiet:
        for w in res.warnings:
            print(f"usdrad: warning: {w}", file=sys.stderr)
        print(f"usdrad: wrote {res.output}", file=sys.stderr)
        print(f"usdrad: {res.summary()}", file=sys.stderr)
        if res.refinement is not None:
            print(f"usdrad: {res.refinement.line()}", file=sys.stderr)
        s = res.settings
        if "iterations" in s:
            print(f"usdrad: galerkin: {s['solver']}, {s['iterations']} iterations, relative "
                  f"residual {s['residual']:.2e} (tolerance {s['tolerance']:.0e})",
                  file=sys.stderr)
        if "coarseLevel" in s:
            print(f"usdrad: gather: coarse level {s['coarseLevel']} ({s['coarseBasis']}, "
                  f"{s['coarseElements']} elements, {s['coarseRays']:,} rays)", file=sys.stderr)
    return 0


def _basis_name(text: str) -> str:
    from .bases import parse

    try:
        parse(text)
    except UsdradError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    return text


def _method_options(args) -> dict:
    opts = {}
    if args.clamp:
        opts["clamp"] = True
    if args.allocation != "element":
        opts["allocation"] = args.allocation
    if args.coarse_level is not None:
        if args.method != "gather":
            raise UsdradError("--coarse-level needs --method gather")
        opts["coarse_level"] = args.coarse_level
    return opts


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="usdrad", description="USD-native Monte Carlo radiosity baker.")
    parser.add_argument("--version", action="version", version=f"usdrad {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    _bake_parser(sub)
    for name in ("render", "report", "inspect"):
        try:
            mod = __import__(f"usdrad.cli_{name}", fromlist=["register"])
        except ImportError:
            continue
        mod.register(sub)
    return parser


def _on_signal(signum, frame):
    note_signal(signum)
    raise BakeInterrupted(signum)


def _close_progress_bars() -> None:
    """Clear a progress bar the interruption left open, so the message starts its own line."""
    tqdm = sys.modules.get("tqdm")
    for bar in list(getattr(getattr(tqdm, "tqdm", None), "_instances", ()) or ()):
        bar.close()


def _run(args) -> int:
    """Run a command with USD's own diagnostics held back, so that a failure is one line.

    After a success they are shown as warnings (unless ``--quiet``); ``USDRAD_DEBUG=1``
    lets USD print them as it goes."""
    if os.environ.get("USDRAD_DEBUG"):
        rc = int(args.func(args) or 0)
        raise_if_interrupted()
        return rc
    from pxr import Tf

    with Tf.DiagnosticTrap() as trap:
        try:
            rc = int(args.func(args) or 0)
        except BaseException:
            trap.Clear()
            raise
        notes = [d.commentary for d in (*trap.GetErrors(), *trap.GetWarnings())]
        trap.Clear()
    raise_if_interrupted()   # a signal USD swallowed still counts
    if not getattr(args, "quiet", False):
        for note in dict.fromkeys(notes):
            print(f"usdrad: warning: USD: {note}", file=sys.stderr)
    return rc


def main(argv=None) -> int:
    note_signal(None)
    previous = {s: signal.signal(s, _on_signal) for s in (signal.SIGTERM, signal.SIGINT)}
    try:
        args = build_parser().parse_args(argv)
        return _run(args)
    except UsdradError as exc:
        print(f"usdrad: error: {exc}", file=sys.stderr)
        return 2
    except BakeInterrupted as exc:
        _close_progress_bars()
        name = "SIGINT" if exc.signum == signal.SIGINT else "SIGTERM"
        print(f"usdrad: interrupted by {name}; nothing written, previous output left intact",
              file=sys.stderr)
        return 128 + exc.signum
    except BrokenPipeError:
        return 1
    except Exception as exc:  # noqa: BLE001 - an internal error, not the user's
        if os.environ.get("USDRAD_DEBUG"):
            raise
        print(f"usdrad: internal error: {type(exc).__name__}: {exc} "
              "(set USDRAD_DEBUG=1 for a traceback)", file=sys.stderr)
        return 1
    finally:
        for s, handler in previous.items():   # main() may run inside a longer-lived process
            signal.signal(s, handler)
        note_signal(None)


if __name__ == "__main__":
    sys.exit(main())
