"""``usdrad inspect BAKE``: the command-line face of :mod:`usdrad.bakeinfo`."""

from __future__ import annotations

import json
import math


def register(sub) -> None:
    p = sub.add_parser(
        "inspect", help="what a bake layer holds: settings, source, elements, error",
        description="Report what BAKE holds: the settings it was baked with, its source file "
        "and whether that changed since (SHA-256), elements per prim and the relative "
        "standard error of the radiosity. Reads the layer alone; the source need not exist.")
    p.add_argument("bake", help="a layer written by usdrad bake")
    p.add_argument("--json", action="store_true", help="print the report as JSON")
    p.set_defaults(func=_cmd_inspect, load=load)


def load():
    """The work (pxr, numpy): imported when the command runs."""
    from .. import bakeinfo

    return bakeinfo


def _clean(x):
    """JSON has no NaN: write null."""
    if isinstance(x, float) and not math.isfinite(x):
        return None
    if isinstance(x, dict):
        return {k: _clean(v) for k, v in x.items()}
    if isinstance(x, list):
        return [_clean(v) for v in x]
    return x


def _cmd_inspect(args) -> int:
    bakeinfo = load()
    info = bakeinfo.inspect_bake(args.bake)
    if args.json:
        print(json.dumps(_clean(bakeinfo.to_json(info)), indent=2))
    else:
        print(bakeinfo.format_report(info))
    return 0
