"""``usdrad compose BAKE [SOURCE] -o PATH``: the wrapper stage to open (arguments only; the
work is in :mod:`usdrad.writer.wrapper`)."""

from __future__ import annotations

import sys
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from ..writer.wrapper import Wrapper


def register(sub) -> None:
    p = sub.add_parser(
        "compose", help="write the stage that shows a bake: subLayers = [BAKE, SOURCE] with "
        "SOURCE's units, up axis, default prim and time codes",
        description="Write the wrapper stage to open in a viewer or importer: subLayers = "
        "[BAKE, SOURCE] (strongest first, as paths relative to the wrapper) plus SOURCE's "
        "metersPerUnit, upAxis, defaultPrim, time codes and frames per second. Stage metadata "
        "is read from the root layer only, so a wrapper without them gets USD's fallbacks "
        "(0.01 m per unit, Y up) and importers scale the scene wrongly.")
    p.add_argument("bake", help="a layer written by usdrad bake")
    p.add_argument("source", nargs="?", default=None,
                   help="the stage it was baked from (default: the one the bake records)")
    p.add_argument("-o", "--output", help="wrapper to write (default: <stem>.baked.usda "
                   "beside the bake, <stem> without .radiosity)")
    p.add_argument("--preview", action="store_true",
                   help="select the bake's preview variant (bake made with --preview), so the "
                   "viewer shows the baked radiance B/pi as emission with no lights")
    p.add_argument("--force", action="store_true",
                   help="compose over a SOURCE that is not the stage the bake records (another "
                   "file with other bytes); refused otherwise")
    p.add_argument("-q", "--quiet", action="store_true", help="print nothing")
    p.set_defaults(func=_cmd, load=load)


def load():
    """The work (pxr): imported when the command runs."""
    from ..writer.wrapper import write_wrapper

    return write_wrapper


def compose_line(w: Wrapper) -> str:
    """``wrapper.usda (subLayers [bake, source], metersPerUnit 0.001, upAxis Y, ...)``."""
    meta = ", ".join(f"{k} {v:g}" if isinstance(v, float) else f"{k} {v}"
                     for k, v in w.metadata.items())
    return (f"{w.path} (subLayers [{w.bake}, {w.source}], {meta}"
            f"{', preview variant selected' if w.preview else ''})")


def _cmd(args) -> int:
    write_wrapper = load()
    w = write_wrapper(args.bake, args.output, args.source, preview=args.preview,
                      force=args.force)
    if not args.quiet:
        for line in w.warnings:
            print(f"usdrad: warning: {line}", file=sys.stderr)
        print(f"usdrad: wrote {compose_line(w)}", file=sys.stderr)
    return 0
