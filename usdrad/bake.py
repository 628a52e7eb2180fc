"""The bake: read -> plan -> mesh -> estimate -> project -> write.

Orchestration only: each step is a call into the module that owns it.
"""

from __future__ import annotations

import os
import time as _time
from dataclasses import dataclass, field
from dataclasses import replace as _replace

import numpy as np

from . import bases, mesh, methods, refine
from .bases import ElementField, Field
from .color import LUMA
from .errors import UsdradError
from .files import file_hash, path_arg
from .plan import BakePlan, check_memory
from .scene import Scene
from .settings import USDC_ELEMENTS, BakeSettings
from .trace import Engine
from .usd import inputs as usd_inputs
from .usd import read as usd_read
from .usd import stage as usd_stage
from .version import VERSION
from .writer import layer as usd_write
from .writer import validate as usd_validate
from .writer import wrapper as usd_compose


@dataclass
class BakePart:
    """One basis' share of a bake (prims may choose their basis through RadiosityAPI).

    ``basis`` is its name as written (the layer records it); ``kind`` the basis itself."""

    basis: str
    elements: mesh.Elements
    vertices: mesh.VertexTable
    field: Field
    kind: bases.Basis | None = None


@dataclass
class BakeResult:
    """Everything a bake produced.

    Attributes
    ----------
    output : str or None
        The layer written (None when ``write=False``).
    scene : Scene
    elements, vertices, field
        The first part's mesh and field (the whole bake unless prims chose other bases).
    rays : int
    seconds : float
        Wall time, writing included.
    settings : BakeSettings
        What was asked.
    provenance : dict
        What the layer records (settings, counts, method reports).
    parts : list of BakePart
        One per basis.
    wrapper : Wrapper or None
        The wrapper stage written for ``compose`` (:mod:`usdrad.writer.wrapper`).
    phases : dict
        Seconds of each phase: ``read``, ``plan``, ``bvh``, ``mesh``, ``estimate`` (tracing
        and projection), ``write``, ``validate``.
    """

    output: str | None
    scene: Scene
    elements: mesh.Elements
    vertices: mesh.VertexTable
    field: Field
    rays: int
    seconds: float
    settings: BakeSettings
    provenance: dict
    warnings: list[str] = field(default_factory=list)
    parts: list[BakePart] = field(default_factory=list)
    refinement: refine.AdaptiveReport | None = None
    wrapper: usd_compose.Wrapper | None = None
    phases: dict = field(default_factory=dict)
    #: the back sides of double-sided prims, one part per front part that has any
    back_parts: list[BakePart] = field(default_factory=list)
    _stats: tuple | None = field(default=None, repr=False, compare=False)

    @property
    def n_elements(self) -> int:
        return sum(len(p.elements) for p in self.parts)

    @property
    def rays_per_second(self) -> float:
        return self.rays / max(self.seconds, 1e-9)

    def stderr_stats(self) -> StderrStats:
        """Relative standard errors (luminance) of the bake's distinct values (a face
        cluster's value counted once): see :class:`StderrStats`. Computed once (the parts
        of a finished bake do not change)."""
        key = tuple(id(p.field) for p in self.parts)
        if self._stats is None or self._stats[0] != key:
            self._stats = (key, self._compute_stats())
        return self._stats[1]

    def _compute_stats(self) -> StderrStats:
        rel, wts, unlit, by_area = [], [], 0, True
        for p in self.parts:
            r = mesh.clusters.value_rows(p.elements, p.field)
            lum, err = p.field.values[r] @ LUMA, p.field.stderr[r] @ LUMA
            a = mesh.clusters.value_areas(self.scene, p.elements, p.field, r)
            lit = mesh.clusters.lit_values(lum, err)
            unlit += int(np.sum(~lit))
            with np.errstate(divide="ignore", invalid="ignore"):
                rel.append(err[lit] / lum[lit])
            wts.append(np.ones(int(lit.sum())) if a is None else a[lit])
            by_area &= a is not None
        return StderrStats(np.concatenate(rel) if rel else np.zeros(0),
                           np.concatenate(wts) if wts else np.zeros(0), unlit, by_area)

    @property
    def mean_relative_stderr(self) -> float:
        """The headline noise figure: :attr:`StderrStats.area_mean`."""
        return self.stderr_stats().area_mean

    def target_met(self) -> tuple[int, int] | None:
        """Elements whose relative standard error (luminance) meets ``--target-error``, and
        how many there are; None without a target."""
        t = self.settings.target_error
        if t is None:
            return None
        met = total = 0
        for p in self.parts:
            lum, err = p.field.values @ LUMA, p.field.stderr @ LUMA
            with np.errstate(divide="ignore", invalid="ignore"):
                rel = np.where(lum > 0, err / lum, np.where(err > 0, np.inf, 0.0))
            met += int(np.sum(rel <= t))
            total += rel.size
        return met, total

    def summary(self) -> str:
        n_cl = self.provenance.get("faceClusters")
        line = (f"{self.n_elements} elements"
                + (f" ({n_cl:,} face clusters)" if n_cl else "") + f", {self.rays:,} rays, "
                f"{self.rays_per_second / 1e6:.2f} M rays/s, {self.seconds:.2f} s wall, "
                + self.stderr_stats().words())
        met = self.target_met()
        if met is not None:
            line += (f"; target {100 * self.settings.target_error:g} % met by {met[0]} of "
                     f"{met[1]} values")
        return line

    def phase_line(self) -> str:
        """Seconds per phase, in order: ``read 0.12 s, plan 0.00 s, ...``."""
        return ", ".join(f"{k} {v:.2f} s" for k, v in self.phases.items())


@dataclass
class StderrStats:
    """Relative standard errors ``stderr / value`` (luminance) of a bake's lit values.

    A value is *unlit* when it is zero within its own standard error (``value <= stderr``,
    :func:`usdrad.mesh.clusters.lit_values`):
    nothing reaches it, or one lucky path in all its samples did (its relative error is then
    exactly 1 whatever the sample count). Unlit values are counted apart (:attr:`unlit`),
    not as 100 % errors: more samples do not make a hidden face's relative error small.

    rel : (k,) relative standard errors of the lit values.
    weight : (k,) the surface area each stands for (a face cluster's or an element's area;
        1 for vertex and Legendre coefficients, which have no area of their own).
    unlit : values left out as unlit.
    by_area : whether every weight is an area (else the summary does not say "by area").
    """

    rel: np.ndarray
    weight: np.ndarray
    unlit: int
    by_area: bool = True

    @property
    def area_mean(self) -> float:
        """sum(A_i rel_i) / sum(A_i) over the lit values: the expected relative error at a
        point drawn uniformly on the baked surface. NaN with no lit value; inf where a lit
        value has no standard error (one sample)."""
        if self.rel.size == 0:
            return float("nan")
        w = self.weight
        return float(np.sum(w * self.rel) / np.sum(w)) if np.sum(w) > 0 else float("nan")

    @property
    def mean(self) -> float:
        """Plain mean of rel over the lit values (every value counts once)."""
        return float(np.mean(self.rel)) if self.rel.size else float("nan")

    @property
    def median(self) -> float:
        return float(np.median(self.rel)) if self.rel.size else float("nan")

    def words(self) -> str:
        a = self.area_mean
        if np.isnan(a):
            return "mean relative stderr n/a (no value above zero)"
        if not np.isfinite(a):
            return "mean relative stderr unknown (too few samples per element to estimate it)"
        line = (f"mean relative stderr {100 * a:.2f} %{' by area' if self.by_area else ''} "
                f"(plain mean {100 * self.mean:.2f} %, median {100 * self.median:.2f} %)")
        if self.unlit:
            line += f", {self.unlit:,} values unlit"
        return line


def default_output(stage_path: str, ext: str = ".usda") -> str:
    """``<stem>.radiosity.usda`` beside the stage."""
    return os.path.splitext(stage_path)[0] + ".radiosity" + ext


def default_format(n_elements: int) -> str:
    """The layer format of an unnamed output: text up to ``USDC_ELEMENTS`` elements, binary
    crate above (five times smaller, and far quicker to write and read)."""
    return ".usdc" if n_elements > USDC_ELEMENTS else ".usda"


class _Phases:
    """Seconds per phase of a bake, and the phase shown on the progress bar."""

    def __init__(self, bar=None):
        self.seconds: dict[str, float] = {}
        self.bar = bar
        self._t = _time.perf_counter()

    def done(self, name: str) -> None:
        now = _time.perf_counter()
        self.seconds[name] = self.seconds.get(name, 0.0) + now - self._t
        self._t = now

    def show(self, name: str) -> None:
        if self.bar is not None:
            self.bar.set_description(name, refresh=True)


def _progress_bar(total: int | None, enabled: bool | None, desc: str):
    from tqdm import tqdm  # imported late: only bakes with a progress bar pay for it

    # disable=None lets tqdm decide (on when stderr is a terminal)
    return tqdm(total=total, unit="path", unit_scale=True, desc=desc,
                disable=None if enabled is None else not enabled, leave=False)


def _check_output(stage_path: str, output: str, inputs: usd_inputs.Inputs) -> None:
    """Refuse, before baking, an output that cannot be written or that is a file the stage
    can read (the input, a layer of any variant, a payload, a texture, ..., by any name or
    link: :mod:`usdrad.usd.inputs`)."""
    if output.endswith(("/", os.sep)) or os.path.isdir(output):
        raise UsdradError("is a directory; name the bake layer to write", file=output)
    if os.path.splitext(output)[1] not in (".usda", ".usdc", ".usd"):
        raise UsdradError("output must end in .usda, .usdc or .usd", file=output)
    if os.path.exists(stage_path) and os.path.exists(output) and \
            os.path.samefile(stage_path, output):
        raise UsdradError("output would overwrite the input stage", file=output)
    inputs.check(output)
    usd_write.check_output_dir(output)   # fail before baking, not after


def _file_state(path: str) -> tuple:
    st = os.stat(path)
    return st.st_size, st.st_mtime_ns, st.st_ino


def _check_unchanged(path: str, state: tuple, digest: str) -> None:
    """The root layer still has the bytes that were hashed (USD maps .usdc files and reads
    them as it goes): otherwise the recorded hash would not describe what was baked."""
    try:
        same = _file_state(path) == state or file_hash(path) == digest
    except OSError:
        same = False
    if not same:
        raise UsdradError("the file changed while it was being read; bake again", file=path)


def _open_source(stage_path: str, settings: BakeSettings) -> tuple:
    """The stage, the root layer's file state and SHA-256 before it was read, and composition
    warnings (composition errors are refused unless validation is off)."""
    usd_stage.open_layer(stage_path)      # clear errors for a missing or unreadable file first
    state, digest = _file_state(stage_path), file_hash(stage_path)
    stage = usd_stage.open_stage(stage_path)
    problems = usd_stage.composition_errors(stage, stage_path)
    if problems and settings.validate:
        usd_stage.check_composition(stage, stage_path)
    return stage, (state, digest), [f"{p} (baked without it: --no-validate)"
                                    for p in problems]


def bake_time(stage_path: str, settings: BakeSettings, stage=None) -> tuple:
    """``(time, record, note)``: the time code to bake at, what the layer records about it
    (``timeCodeFrom``, ``animatedAttributes``) and a warning line for an animated stage baked
    at a time it chose (None otherwise).

    ``settings.time`` wins; without it, the time a viewer shows first: the stage's
    ``startTimeCode`` (or its first time sample) when it animates or states a start, else
    the default time (:func:`usdrad.usd.read.viewer_time`)."""
    stage = stage or usd_stage.open_stage(stage_path)
    t, why, n, example = usd_read.viewer_time(stage)
    record = {"animatedAttributes": n} if n else {}
    if settings.time is not None:
        return settings.time, dict(record, timeCodeFrom="--time"), None
    if t is None:
        return None, dict(record, timeCodeFrom="default"), None
    note = None
    if n:
        note = (f"{stage_path}: the stage animates ({n} time-sampled attribute"
                f"{'s' if n > 1 else ''}, e.g. {example}); baked at time code {t:g}, its {why}"
                f" (the frame a viewer shows first; --time bakes another)")
    return t, dict(record, timeCodeFrom=why), note
def check_arguments(stage_path, output, settings, keywords: dict) -> tuple:
    """The Python API's arguments with the right types, paths as ``str``: a wrong type is a
    TypeError naming the argument (not an AttributeError from deep inside)."""
    stage_path = path_arg(stage_path, "stage_path")
    output = path_arg(output, "output", optional=True)
    if isinstance(settings, dict):
        raise TypeError("settings must be a BakeSettings or None, not dict: pass "
                        "BakeSettings(**d) or the settings as keywords, bake(stage, out, **d)")
    if settings is not None and not isinstance(settings, BakeSettings):
        raise TypeError(f"settings must be a BakeSettings or None, not "
                        f"{type(settings).__name__} (single settings go as keywords, e.g. "
                        "bake(stage, out, basis='constant'))")
    if keywords.get("compose") is not None:
        keywords = dict(keywords, compose=path_arg(keywords["compose"], "compose"))
    if settings is not None and settings.compose is not None and \
            not isinstance(settings.compose, str):
        settings = settings.replace(compose=path_arg(settings.compose, "settings.compose"))
    return stage_path, output, settings, keywords


def bake(stage_path: str, output: str | None = None, settings: BakeSettings | None = None, *,
         write: bool = True, progress: bool | None = None, executor=None,
         **keywords) -> BakeResult:
    """Bake diffuse global illumination into a delta layer over ``stage_path``.

    Parameters
    ----------
    stage_path : str or os.PathLike
        Input stage (never modified).
    output : str or os.PathLike, optional
        Layer to write (``.usda``/``.usdc``); default ``<stem>.radiosity.usda`` beside it
        (``.usdc`` when the bake has more than ``USDC_ELEMENTS`` elements).
    settings : BakeSettings, optional
        What to bake (default: the defaults); ``keywords`` override single settings, e.g.
        ``bake("scene.usda", samples=64, basis="bilinear")`` (see :class:`BakeSettings`).
    write : bool
        Write the layer (False: compute in memory only).
    progress : bool, optional
        Progress bar on stderr (default: when stderr is a terminal).
    executor : optional
        Computes path-tracing chunks elsewhere (:mod:`usdrad.distributed`).
    """
    t0 = _time.perf_counter()
    stage_path, output, settings, keywords = check_arguments(stage_path, output, settings,
                                                             keywords)
    if not isinstance(write, bool):
        raise TypeError(f"write must be True or False, not {type(write).__name__}")
    if progress is not None and not isinstance(progress, bool):
        raise TypeError(f"progress must be True, False or None, not {type(progress).__name__}")
    settings = BakeSettings.from_keywords(settings, **keywords)
    methods.check(settings)
    basis = bases.parse(settings.basis)   # a bad name is refused before the stage is read
    if executor is not None and settings.method not in ("pathtrace", "auto"):
        raise UsdradError(f"distributed bakes (--workers, --scheduler) run --method pathtrace, "
                          f"not {settings.method!r}")
    if settings.per_light:
        _check_per_light(settings, basis, executor)
    phases = _Phases()
    stage, (source_state, source_hash), notes = _open_source(stage_path, settings)
    time, time_record, note = bake_time(stage_path, settings, stage)
    settings = settings.replace(time=time)
    notes += [note] if note else []
    inputs = usd_inputs.stage_inputs(stage_path, stage) if write else None

    def check_output(out):
        if write:
            _check_output(stage_path, out, inputs)
            if settings.compose:
                usd_compose.check_output(settings.compose, stage_path, out)
                inputs.check(settings.compose, "the --compose wrapper")
        elif settings.compose:
            raise UsdradError("compose writes a wrapper around the written bake: it needs "
                              "write=True")

    if output is not None:
        check_output(output)
    scene = usd_read.read_stage(stage_path, time=settings.time, stage=stage,
                            expand_instancers=settings.expand_instancers)
    scene.warnings = notes + list(scene.warnings)
    _check_unchanged(stage_path, source_state, source_hash)
    if write:   # what the writer could not author is refused before a ray is traced
        usd_write.check_writable(stage_path, scene)
    phases.done("read")
    plan = BakePlan.build(scene, settings)
    bound = plan.element_bound(settings.max_elements)
    check_memory(bound, stage_path)
    if output is None:   # the format follows the bake's size
        output = default_output(stage_path, default_format(bound))
        check_output(output)
    # the source's own validation errors, found before a single ray is traced
    source_errors = usd_validate.source_errors(stage_path) if write and settings.validate \
        else []
    if source_errors:
        scene.warnings.append(usd_validate.pre_existing_warning(stage_path, source_errors))
    phases.done("plan")
    threads = settings.threads or os.cpu_count() or 1
    engine = Engine.build(scene, threads, exact=settings.exact_lights)
    if settings.per_light:   # the numpy reference tracer splits paths by emitter
        engine = _replace(engine, per_light=True, compiled=False, packets=None)
    phases.done("bvh")
    bar = _progress_bar(None if settings.adaptive else plan.path_count(), progress, "bake")
    phases.bar = bar
    report = None
    try:
        if settings.adaptive:
            phases.show("adaptive")
            el, probe_field, report = _adaptive(engine, plan, settings, bar, executor)
        else:
            el = plan.clustered(scene, mesh.uniform(scene, plan.level, plan.patches))
        phases.done("adaptive" if settings.adaptive else "mesh")
        phases.show("estimate")
        parts = [_estimate_part(engine, el, plan, settings, basis, bar, executor,
                                probe_field if settings.adaptive else None)
                 for basis in plan.bases()]
        back_parts = _back_parts(engine, parts, plan, settings, bar, executor)
        phases.done("estimate")
    finally:
        bar.close()
        engine.close()
    result = BakeResult(output if write else None, scene, parts[0].elements,
                        parts[0].vertices, parts[0].field, engine.tracer.rays,
                        _time.perf_counter() - t0, settings, {}, list(scene.warnings),
                        parts=parts, refinement=report, back_parts=back_parts,
                        phases=phases.seconds)
    result.provenance = _provenance(result, stage_path, threads)
    result.provenance.update(time_record)
    result.provenance["sourceHash"] = source_hash
    if write:
        _write(result, stage_path, output, phases, source_errors)
        if settings.compose:
            try:
                result.wrapper = usd_compose.write_wrapper(output, settings.compose, stage_path,
                                                           preview=settings.compose_preview)
            except UsdradError as exc:
                raise UsdradError(f"{exc.message}; the bake {output} was written, the wrapper "
                                  f"{settings.compose} was not (usdrad compose {output} -o "
                                  f"{settings.compose} writes it)", file=exc.file,
                                  prim=exc.prim) from None
        result.seconds = _time.perf_counter() - t0
    return result


def _adaptive(engine: Engine, plan: BakePlan, settings: BakeSettings, bar, executor):
    """``--adaptive``: quadtrees refined where the light asks (:func:`usdrad.refine.adaptive`)
    and, for faces below the element size, face clusters cut where it asks
    (:func:`usdrad.methods.pathtrace.adaptive_clusters`). Returns the elements, their
    probed field and the refinement report."""
    trees, faces = plan.split_clustered(engine.scene)
    if trees.size:
        el, fld, report = refine.adaptive(
            engine, trees, samples=plan.samples, tolerance=plan.tolerance,
            min_level=plan.min_level, max_level=plan.max_level,
            max_elements=settings.max_elements, seed=settings.seed, norm=settings.norm,
            bar=bar, executor=executor, max_samples=plan.samples * settings.max_samples_factor)
    else:
        el, fld, report = None, None, refine.AdaptiveReport(stopped_by="face clusters only")
    if faces.size == 0:
        return el, fld, report
    cl = plan.clustered(engine.scene, mesh.roots(engine.scene, faces), force=True)
    cl, cfld, cuts = methods.pathtrace.adaptive_clusters(
        engine, cl, samples=plan.samples[cl.patch], tolerance=plan.tolerance[cl.patch],
        seed=settings.seed, bar=bar, executor=executor)
    report.cluster_cuts = cuts
    if el is None:
        return cl, cfld, report
    merged = mesh.Elements.concat([el, cl])
    merged.cluster = np.concatenate([np.arange(len(el)), len(el) + cl.cluster])
    return merged, ElementField(np.concatenate([fld.values, cfld.values]),
                                np.concatenate([fld.stderr, cfld.stderr])), report


def _estimate_part(engine: Engine, el: mesh.Elements, plan: BakePlan, settings: BakeSettings,
                   basis: bases.Basis, bar, executor, probe_field: Field | None) -> BakePart:
    """The elements of the patches that chose ``basis``, their vertices and field."""
    scene = engine.scene
    rows = np.flatnonzero(plan.basis[el.patch] == basis.text)
    sub = el.take(rows)
    if settings.adaptive and basis.balanced:
        sub = mesh.balance(scene, sub)   # continuous bases want 2:1 trees
    vt = mesh.vertices(scene, sub)
    if (probe_field is not None and basis.means and settings.method in ("pathtrace", "auto")
            and settings.target_error is None):
        # the adaptive probes already estimated every leaf's mean
        return BakePart(basis.text, sub, vt, ElementField(probe_field.values[rows],
                                                          probe_field.stderr[rows]), basis)
    fld = methods.estimate(engine, sub, vt, settings, basis, plan.samples[sub.patch], bar=bar,
                           executor=executor)
    return BakePart(basis.text, sub, vt, fld, basis)


def _check_per_light(settings: BakeSettings, basis: bases.Basis, executor) -> None:
    """Refuse ``--per-light`` with what it does not cover (one error naming the flag)."""
    why = None
    if settings.method != "pathtrace":
        why = f"--method {settings.method} (use --method pathtrace)"
    elif settings.adaptive:
        why = "--adaptive"
    elif settings.target_error is not None:
        why = "--target-error"
    elif executor is not None:
        why = "distributed bakes"
    elif basis.nodal:
        why = f"--basis {basis}"
    if why:
        raise UsdradError(f"--per-light does not combine with {why}")


#: Added to the seed for the back sides of double-sided prims.
BACK_SEED = 0x9E3779B97F4A7C15


def _back_parts(engine: Engine, parts: list[BakePart], plan: BakePlan, settings: BakeSettings,
                bar, executor) -> list[BakePart]:
    """The back sides of double-sided prims: the front parts' own elements (so the values
    lay out as the front's), estimated from the flipped side by path tracing, whatever
    ``settings.method`` (gather and Galerkin look front sides up)."""
    scene = engine.scene
    sided = np.array([p.double_sided and p.bake for p in scene.prims] + [False], bool)
    if not np.any(sided):
        return []
    back = engine.back_sides()
    # a seed of their own: the back's noise is not the front's
    traced = settings.without_options().replace(method="pathtrace",
                                                seed=(settings.seed + BACK_SEED) % (1 << 64))
    out = []
    for part in parts:
        rows = np.flatnonzero(sided[scene.prim[part.elements.patch]])
        if rows.size == 0:
            continue
        sub = part.elements.take(rows)
        vt = mesh.vertices(back.scene, sub)
        s = traced
        if s.target_error is not None and not part.kind.elementwise:
            # path-traced rounds need element bases: these back sides keep --samples
            s = s.replace(target_error=None, time_limit=None, max_samples=None)
        fld = methods.estimate(back, sub, vt, s, part.kind, plan.samples[sub.patch], bar=bar,
                               executor=executor)
        out.append(BakePart(part.basis, sub, vt, fld, part.kind))
    return out


def _provenance(result: BakeResult, stage_path: str, threads: int) -> dict:
    s = result.settings
    out = dict(version=VERSION, source=os.path.abspath(stage_path), **s.provenance(),
               elements=result.n_elements, vertices=sum(p.vertices.n for p in result.parts),
               elementsMaxLevel=max(int(p.elements.level.max(initial=0)) for p in result.parts),
               rays=result.rays, threads=threads)
    if result.refinement is not None:
        out["refinement"] = result.refinement.line()
    clustered = [p.elements for p in result.parts if p.elements.cluster is not None]
    if clustered:   # face clusters: how many elements the solution had
        out["faceClusters"] = sum(int(np.unique(e.cluster).size) for e in clustered)
    if len(result.parts) > 1:
        out["bases"] = ", ".join(p.basis for p in result.parts)
    if result.back_parts:
        out["backElements"] = sum(len(p.elements) for p in result.back_parts)
    for p in result.parts:   # method reports: solver iterations and residual, coarse pass, ...
        out.update(p.field.info)
    return _layer_safe(out)


def _layer_safe(value):
    """A provenance value USD's dictionaries can hold: an integer beyond int64 (a seed up to
    2^64 - 1) is recorded as its decimal string."""
    if isinstance(value, dict):
        return {k: _layer_safe(v) for k, v in value.items()}
    if isinstance(value, int) and not isinstance(value, bool) and \
            not -(1 << 63) <= value < (1 << 63):
        return str(value)
    return value


def _write(result: BakeResult, stage_path: str, output: str, phases: _Phases,
           source_errors: list[str] | None = None) -> None:
    """The layer, validated over its source, moved into place: refused only for the
    UsdValidation errors it introduces (``source_errors``: those of the source alone)."""
    # the phases before writing (writing and validation happen after this is set)
    prov = dict(result.provenance, wallSeconds=round(result.seconds, 3),
                phaseSeconds={k: round(v, 3) for k, v in result.phases.items()})
    met = result.target_met()
    if met is not None:
        prov["targetMet"] = met[0]
        prov["targetValues"] = met[1]
    mrs = result.mean_relative_stderr
    if np.isfinite(mrs):       # NaN (nothing lit) is never recorded
        st = result.stderr_stats()
        prov["meanRelativeStderr"] = mrs
        # what the figure is (inspect says it): by area or per value, and the rest beside it
        prov["meanRelativeStderrWeight"] = "area" if st.by_area else "value"
        prov["plainMeanRelativeStderr"] = st.mean
        prov["unlitValues"] = st.unlit
    outs = [o for p in result.parts for o in usd_write.prim_outputs(
        result.scene, p.elements, p.vertices, p.field.values, p.field.stderr,
        p.field.interpolation, extra=p.field.extra, clusters=result.settings.clusters)]
    by_path = {o.path: o for o in outs}
    for p in result.back_parts:
        for o in usd_write.prim_outputs(result.scene, p.elements, p.vertices, p.field.values,
                                        p.field.stderr, p.field.interpolation,
                                        extra=p.field.extra,
                                        clusters=result.settings.clusters):
            by_path[o.path].back = (o.radiosity, o.stderr)
            # a textured back's irradiance: renderers draw it at texel resolution
            by_path[o.path].back_extra = {
                k.replace("irradiance", "irradiance:back", 1): v for k, v in o.extra.items()
                if k in usd_write.IRRADIANCE}

    def check(tmp: str) -> None:
        phases.done("write")
        errors = usd_validate.introduced(usd_validate.validate(tmp, stage_path),
                                         source_errors or [])
        phases.done("validate")
        if errors:
            more = f" (and {len(errors) - 1} more)" if len(errors) > 1 else ""
            first = usd_validate.readable(errors[0], f"the bake composed over {stage_path}")
            raise UsdradError(f"UsdValidation: the bake layer would introduce an error the "
                              f"source does not have: {first}{more}; nothing written "
                              f"(--no-validate writes it anyway)", file=stage_path,
                              prim=usd_validate.error_prim(errors[0]))

    usd_write.write_bake(stage_path, output, result.scene, outs, prov, result.settings.time,
                     preview=result.settings.preview,
                     check=check if result.settings.validate else None,
                     warnings=result.warnings)
    phases.done("write")   # (after validation: the rename into place)
    result.phases = phases.seconds
    result.provenance = prov
