"""``usdrad bake``: flags -> :class:`~usdrad.settings.BakeSettings` -> :func:`usdrad.bake`."""

from __future__ import annotations

import argparse
import sys
import threading
from contextlib import contextmanager

from ..errors import UsdradError
from ..settings import (
    ALLOCATIONS,
    CLUSTERS,
    METHODS,
    NORMS,
    USDC_ELEMENTS,
    BakeSettings,
)
from .compose_command import compose_line

DEFAULT = BakeSettings()


def _level(text: str):
    if text == "auto":
        return text
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected 'auto' or an integer, got {text!r}") from None


def register(sub) -> None:
    p = sub.add_parser("bake", help="bake radiosity into a delta layer over STAGE",
                       description="Bake diffuse global illumination of STAGE into a layer of "
                       "primvars:radiosity that composes over it (subLayers = [bake, STAGE]). "
                       "The input is never modified.")
    p.add_argument("stage", help="input USD stage (.usda, .usdc, .usd, .usdz)")
    p.add_argument("-o", "--output", help="bake layer to write (default: "
                   "<stem>.radiosity.usda beside the input, .usdc for bakes of more than "
                   f"{USDC_ELEMENTS:,} elements; .usdc accepted)")
    p.add_argument("--basis", default=DEFAULT.basis, metavar="BASIS",
                   help="(the kinds of basis, from usdrad.bases) Default: %(default)s")
    p.add_argument("--method", default=DEFAULT.method, choices=METHODS,
                   help="pathtrace: path tracing at every sample; auto: shooting and path "
                   "tracing, picked or mixed per element by the efficiency two short pilots "
                   "measure (faster in closed bright rooms, slower in open scenes and on "
                   "small elements: docs/methods.md); shoot: particles from the emitters, "
                   "deposited where they land (--samples particles per element); gather: "
                   "a coarse path-traced bake (--coarse-level), then direct light plus one "
                   "bounce that looks the coarse solution up; galerkin: element-to-element "
                   "transport by cosine rays, solved iteratively (bilinear-nodal: "
                   "collocation). Default: %(default)s")
    p.add_argument("--clamp", action="store_true",
                   help="clamp the field to non-negative values where it is evaluated (a "
                   "remedy for the overshoot of bilinear and Legendre projections)")
    p.add_argument("--allocation", default=DEFAULT.allocation, choices=ALLOCATIONS,
                   help="share of the sample budget per element: a pilot, then by each "
                   "element's relative spread (neyman; pathtrace on the constant basis without "
                   "--target-error, else element), the same for each (element), "
                   "proportional to area (area), or by area above a floor (area-aware). "
                   "Default: %(default)s")
    p.add_argument("--clusters", default=DEFAULT.clusters, choices=CLUSTERS,
                   help="faces below the element size (--level auto, pathtrace, constant; "
                   "cut where the light asks with --adaptive): grouped into face clusters "
                   "written on the asset's own topology, smoothly per vertex (smooth) or per "
                   "face (faces); off: one element per face. "
                   "Default: %(default)s")
    p.add_argument("--level", type=_level, default=DEFAULT.level,
                   help="uniform quadtree depth, 4^L elements per patch, or 'auto': per patch, "
                   "elements about 1/32 of the scene diagonal across (default: %(default)s)")
    p.add_argument("--samples", type=int, default=DEFAULT.samples,
                   help="Monte Carlo samples per element (per vertex for bilinear-nodal; "
                   "default: %(default)s)")
    p.add_argument("--target-error", type=float, default=None, metavar="E",
                   help="keep sampling, in rounds, the elements whose relative standard error "
                   "(luminance) is above E (e.g. 0.01), until all are below or a limit is "
                   "reached; the summary says how many met it (methods auto, shoot, pathtrace)")
    p.add_argument("--time-limit", type=float, default=None, metavar="S",
                   help="with --target-error: start no new round after S seconds")
    p.add_argument("--max-samples", type=int, default=None, metavar="N",
                   help="with --target-error: at most N samples per element (particles: N "
                   "times the elements)")
    p.add_argument("--seed", type=int, default=DEFAULT.seed,
                   help="random seed, 0 .. 2^64 - 1 (default: %(default)s)")
    p.add_argument("--threads", type=int, default=None,
                   help="worker threads (default: all cores); results do not depend on it")
    p.add_argument("--time", type=float, default=None,
                   help="time code to bake at (default: the stage's startTimeCode when "
                   "it states one or animates, else its default time)")
    p.add_argument("--no-validate", action="store_true",
                   help="skip UsdValidation of the composed result")
    p.add_argument("--preview", action="store_true",
                   help="add a variant set usdradPreview (off by default) whose 'radiosity' "
                   "variant binds a material showing the bake in any Hydra viewer")
    p.add_argument("--compose", metavar="PATH",
                   help="also write PATH, the stage to open: subLayers = [bake, STAGE] with "
                   "STAGE's metersPerUnit, upAxis, defaultPrim and time codes (as usdrad "
                   "compose does)")
    p.add_argument("--compose-preview", action="store_true",
                   help="select the preview variant in the --compose wrapper, so that a viewer "
                   "shows the bake at once (implies --preview)")
    p.add_argument("--per-light", action="store_true",
                   help="also write primvars:radiosity:light:<name> per light (and 'emission' "
                   "for emissive geometry), summing to the radiosity minus emission: relight "
                   "by scaling them (--method pathtrace; docs/lights.md)")
    p.add_argument("--exact-lights", action="store_true",
                   help="sample untextured planar emitters (at most 16 triangles) by their exact "
                   "unoccluded light at each path's first vertex: no direct-light noise there "
                   "outside penumbrae, about 1.3x the bake time; pays where direct light is "
                   "most of the noise (docs/lights.md)")
    p.add_argument("--expand-instancers", action="store_true",
                   help="bake each PointInstancer instance as its own geometry (default: "
                   "instances only occlude and reflect light)")
    g = p.add_argument_group("adaptive refinement", "start at --min-level and split elements "
                             "whose projection error exceeds --tolerance, never for noise")
    g.add_argument("--adaptive", action="store_true",
                   help="refine where the lighting asks for it instead of to a uniform --level")
    g.add_argument("--tolerance", type=float, default=DEFAULT.tolerance,
                   help="relative projection error that triggers a split (default: %(default)s)")
    g.add_argument("--min-level", type=int, default=DEFAULT.min_level,
                   help="coarsest level (default: %(default)s)")
    g.add_argument("--max-level", type=int, default=DEFAULT.max_level,
                   help="finest level (default: %(default)s)")
    g.add_argument("--max-elements", type=int, default=None,
                   help="stop refining at this many elements (default: no budget)")
    g.add_argument("--max-samples-factor", type=int, default=DEFAULT.max_samples_factor,
                   help="an element whose error is still uncertain is re-probed with doubled "
                   "samples, up to this multiple of --samples (default: %(default)s)")
    g.add_argument("--norm", choices=NORMS, default=DEFAULT.norm,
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
    p.set_defaults(func=run, load=load)
    p.defer(basis_help)
    p.defer(method_flags)


def basis_help(p) -> None:
    """``--basis`` help: what each kind of basis :mod:`usdrad.bases` has makes (deferred,
    as :func:`method_flags`)."""
    kinds = load()[5]
    action = next(a for a in p._actions if a.dest == "basis")
    action.help = f"{kinds.HELP}. One of {kinds.SYNTAX}. Default: %(default)s"


def method_flags(p) -> None:
    """A flag for each method option that has one, made from its method's declaration
    (:data:`usdrad.methods.OPTIONS`), in a group per method; deferred (:class:`~usdrad.cli.parser.Parser`):
    the declarations live with the methods, which import numba."""
    groups = {}
    defaults = {}
    for method, opt in load()[4].OPTIONS.values():
        if not opt.flag:
            continue
        if method not in groups:
            groups[method] = p.add_argument_group(f"--method {method}")
        kind = dict(choices=opt.choices) if opt.choices else dict(type=opt.kind)
        groups[method].add_argument("--" + opt.name.replace("_", "-"), dest=opt.name,
                                    default=opt.default, help=opt.help, **kind)
        defaults[opt.name] = opt.default
    p.set_defaults(method_options=defaults)


def load():
    """The work (numba, pxr, Embree: seconds to import): imported when the command runs."""
    from numba.core import event

    from .. import bases, distributed, methods
    from ..bake import bake
    from ..trace import fused

    return bake, distributed, fused, event, methods, bases


NOTICE = "usdrad: compiling kernels (first run after install, ~20 s)"


#: The compiled tracing loops a method runs (:mod:`usdrad.trace.fused`); compiling them and
#: the kernels they call is most of a first bake's compile time.
FUSED = {"shoot": ("particles_loop",), "auto": ("paths_loop", "particles_loop")}


def kernels_cold(loops) -> bool:
    """Whether numba must compile one of ``loops`` (its dispatchers) before this bake: the
    first bake after an install, after the kernels' source changed, on another CPU or
    numba version. It asks each loop's cache index as numba reads it (empty when the
    source or numba's version changed) for an entry compiled for this CPU; a fraction of a
    millisecond. Numba's cache internals are not public API: if they move, it says False
    (the notice is left out, nothing else changes)."""
    try:
        for loop in loops:
            index = loop._cache._cache_file._load_index()
            cpu = loop.targetctx.codegen().magic_tuple()
            if not any(key[1] == cpu for key in index):
                return True
    except Exception:  # noqa: BLE001 - a notice must never stop a bake
        return False
    return False


@contextmanager
def notice_on_first_compile(event, enabled: bool):
    """While the block runs, print :data:`NOTICE` to stderr once, when numba starts its first
    compilation (its ``numba:compile`` event, sent on a cache miss only): so not for a bake
    refused before any kernel runs. ``event`` is ``numba.core.event``."""
    if not enabled:
        yield
        return
    lock = threading.Lock()
    said = []

    class _Notice(event.Listener):
        def on_start(self, ev):
            with lock:
                if not said:
                    said.append(True)
                    print(NOTICE, file=sys.stderr, flush=True)

        def on_end(self, ev):
            pass

    with event.install_listener("numba:compile", _Notice()):
        yield


def settings_from(args) -> BakeSettings:
    """The flags as :class:`BakeSettings` (checked there, naming the flag)."""
    return BakeSettings(
        method=args.method, basis=args.basis, level=args.level, samples=args.samples,
        target_error=args.target_error, time_limit=args.time_limit, max_samples=args.max_samples,
        seed=args.seed, threads=args.threads, time=args.time, validate=not args.no_validate,
        preview=args.preview or args.compose_preview, compose=args.compose,
        compose_preview=args.compose_preview, expand_instancers=args.expand_instancers, clamp=args.clamp,
        per_light=args.per_light, exact_lights=args.exact_lights, allocation=args.allocation,
        clusters=args.clusters,
        adaptive=args.adaptive, tolerance=args.tolerance,
        min_level=args.min_level, max_level=args.max_level, max_elements=args.max_elements,
        norm=args.norm, max_samples_factor=args.max_samples_factor,
        **{name: getattr(args, name) for name, default in args.method_options.items()
           if getattr(args, name) != default})


def run(args) -> int:
    bake, distributed, fused, event, *_ = load()
    settings = settings_from(args)
    local = args.scheduler is None and args.workers is None
    loops = [getattr(fused, n) for n in FUSED.get(settings.method, ("paths_loop",))]
    cold = local and not args.quiet and kernels_cold(loops)
    if not local:
        if args.workers is not None and args.workers < 1:
            raise UsdradError(f"--workers must be at least 1, got {args.workers}")
        res = distributed.bake(args.stage, args.output, settings, scheduler=args.scheduler,
                               workers=args.workers, threads_per_worker=args.threads or 1,
                               progress=args.progress)
    else:
        with notice_on_first_compile(event, cold):
            res = bake(args.stage, args.output, settings, progress=args.progress)
    if not args.quiet:
        for w in res.warnings:
            print(f"usdrad: warning: {w}", file=sys.stderr)
        print(f"usdrad: wrote {res.output}", file=sys.stderr)
        if res.wrapper is not None:
            print(f"usdrad: wrote {compose_line(res.wrapper)}", file=sys.stderr)
        if "autoChoice" in res.provenance:
            s0 = res.provenance
            extra = (f", {s0['particles']:,} particles, {s0['elementsPathtraced']} elements "
                     "path-traced" if "particles" in s0 and "elementsPathtraced" in s0 else "")
            print(f"usdrad: auto: {s0['autoChoice']}{extra}", file=sys.stderr)
        if res.phases:
            print(f"usdrad: phases: {res.phase_line()}", file=sys.stderr)
        print(f"usdrad: {res.summary()}", file=sys.stderr)
        if res.refinement is not None:
            print(f"usdrad: {res.refinement.line()}", file=sys.stderr)
        s = res.provenance
        if "iterations" in s:
            print(f"usdrad: galerkin: {s['solver']}, {s['iterations']} iterations, relative "
                  f"residual {s['residual']:.2e} (tolerance {s['tolerance']:.0e})",
                  file=sys.stderr)
        if "coarseLevel" in s:
            print(f"usdrad: gather: coarse level {s['coarseLevel']} ({s['coarseBasis']}, "
                  f"{s['coarseElements']} elements, {s['coarseRays']:,} rays)", file=sys.stderr)
    return 0
