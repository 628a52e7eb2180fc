"""``usdrad render``: pictures of a bake (arguments only; the work is in :mod:`usdrad.render`)."""

from __future__ import annotations

import sys


def register(sub) -> None:
    p = sub.add_parser(
        "render", help="draw a bake (or a coarse/fine comparison) to PNG + linear EXR",
        description="Render baked radiosity off-screen (pyvista) from the stage's camera: a "
        "PNG for people (exposure, then clip or Reinhard, then sRGB) and a linear EXR of "
        "radiance B/pi with the bake settings in its metadata. Two bakes, or --compare, give "
        "coarse | fine | |difference| side by side.")
    p.add_argument("stage", help="the source stage (cameras come from it), or the wrapper "
                   "usdrad compose wrote")
    p.add_argument("bakes", nargs="*", metavar="BAKE",
                   help="bake layer(s) or wrappers; none: STAGE itself when it is a wrapper, "
                   "else <stem>.radiosity.usda beside the stage; two: compare them (fewer "
                   "elements = coarse)")
    p.add_argument("-o", "--output", help="PNG to write (default: beside the bake, "
                   "<stem>.png or <stem>.compare.png)")
    p.add_argument("--exr", help="EXR to write (default: the PNG's path with .exr)")
    p.add_argument("--no-exr", action="store_true", help="write no EXR")
    p.add_argument("--camera", help="UsdGeom.Camera prim path (default: the stage's first "
                   "camera, else a three-quarter view of the bounding box)")
    p.add_argument("--width", type=int, default=512,
                   help="image width in pixels; height from the camera aperture (default: "
                   "%(default)s; per panel with --compare)")
    p.add_argument("--exposure", type=float, default=0.0,
                   help="stops over the automatic exposure (log-average luminance -> 0.18; "
                   "default: %(default)s)")
    p.add_argument("--tonemap", choices=["clip", "reinhard"], default="clip",
                   help="clip: hard clip at 1; reinhard: L/(1+L) on luminance; then sRGB "
                   "(default: %(default)s)")
    p.add_argument("--compare", action="store_true",
                   help="coarse | fine | |difference|; with one bake the coarse side is the "
                   "bake projected onto --coarse-level")
    p.add_argument("--coarse-level", type=int, default=None,
                   help="level of the coarse side for one bake (default: two levels coarser)")
    p.add_argument("--edges", action="store_true", help="overlay the element edges")
    p.add_argument("--time", type=float, default=None,
                   help="time code (default: the one the bake recorded)")
    p.add_argument("--no-textures", action="store_true",
                   help="draw textured prims element by element (default: at texel resolution, "
                   "B = E + albedo x primvars:irradiance, where the bake wrote irradiance)")
    p.add_argument("-q", "--quiet", action="store_true", help="print nothing")
    p.set_defaults(func=_cmd, load=load)


def load():
    """The work (pxr, pyvista, OpenImageIO): imported when the command runs."""
    from ..render import render_files

    return render_files


def _cmd(args) -> int:
    render_files = load()
    exr = False if args.no_exr else (args.exr or True)
    pic = render_files(args.stage, args.bakes, args.output, exr=exr, camera=args.camera,
                       width=args.width, exposure=args.exposure, operator=args.tonemap,
                       compare=args.compare, coarse_level=args.coarse_level, edges=args.edges,
                       time=args.time, textures=not args.no_textures)
    if not args.quiet:
        for w in pic.warnings:
            print(f"usdrad: warning: {w}", file=sys.stderr)
        h, w = pic.images[0].alpha.shape
        wrote = pic.png + (f" and {pic.exr}" if pic.exr else "")
        print(f"usdrad: wrote {wrote} ({w}x{h}{' per panel' if len(pic.images) > 1 else ''}, "
              f"exposure x{pic.scale:.3g}, {args.tonemap})", file=sys.stderr)
        if pic.flat_instances:
            print(f"usdrad: {pic.flat_instances} PointInstancer instances drawn flat and striped "
                  "(not baked; usdrad bake --expand-instancers bakes them)", file=sys.stderr)
    return 0
