"""Convergence reports: a sweep of bakes measured against a much better one.

For every method x basis x level x samples the sweep bakes in memory
(``bake(..., write=False)``) and compares with a *reference*: a supplied bake, or by
default a path-traced constant bake one level finer than the finest sweep level with
enough samples that, projected onto that sweep level, it has :data:`REF_FACTOR` times the
samples per element of the most expensive sweep point (so its own noise adds at most
``sqrt(1 + 1/REF_FACTOR) - 1``, under 2 %, to the finest point's error).

What is compared is what each bake estimates: the reference projected onto the sweep
point's own basis and mesh (the same projector, fed with the reference at Gauss points of
its elements instead of Monte Carlo samples). For a constant basis that is the element
average; for bilinear the L2 projection onto the same continuous space. Errors are then
pure estimation errors and their slope against log samples is the Monte Carlo rate
(-1/2 for an unbiased estimator). The column ``l2`` adds the discretisation error: the
relative L2 distance over the surfaces between the bake's field and the reference field.
"""

from __future__ import annotations

import csv
import math
import numbers
import os
import time as _time
from dataclasses import dataclass, field

import numpy as np

from . import bakelayer, mesh
from .bake import bake
from .bases import Field
from .bases.transfer import MeshField, Transfer, element_means, project_reference, transfer
from .color import LUMA
from .errors import UsdradError, intermediate_outputs
from .files import Outputs, check_output, path_arg
from .settings import MAX_SAMPLES, MAX_SEED, REF_FACTOR, REPORT_DEFAULTS, BakeSettings
from .usd import stage as usd_stage
from .usd.inputs import stage_inputs
from .usd.read import read_stage

#: Coefficients whose reference luminance is below this fraction of the median are left out
#: of relative errors (shadowed, unlit: relative error means nothing there).
DARK = 1e-2

DEFAULTS = REPORT_DEFAULTS


@dataclass
class Reference(MeshField):
    """The field errors are measured against."""

    description: str = ""
    settings: dict = field(default_factory=dict)
    seconds: float = 0.0


@dataclass
class Row:
    """One sweep point and its errors (relative quantities are fractions, not %)."""

    method: str
    basis: str
    level: int
    samples: int
    elements: int = 0
    rays: int = 0
    seconds: float = float("nan")
    rms: float = float("nan")
    max: float = float("nan")
    stderr: float = float("nan")
    z: float = float("nan")
    l2: float = float("nan")
    slope: float = float("nan")
    efficiency: float = float("nan")
    compared: str = ""
    status: str = "ok"

    @property
    def ok(self) -> bool:
        return self.status == "ok"


@dataclass
class Report:
    stage: str
    rows: list[Row]
    reference: Reference
    seconds: float
    settings: dict = field(default_factory=dict)

    def groups(self) -> dict:
        """Rows by (method, basis, level), in sweep order."""
        out: dict = {}
        for r in self.rows:
            out.setdefault((r.method, r.basis, r.level), []).append(r)
        return out















# --------------------------------------------------------------------------- errors

def _lum(a: np.ndarray) -> np.ndarray:
    return np.asarray(a, np.float64) @ LUMA


def coefficient_errors(values: np.ndarray, stderr: np.ndarray, ref: np.ndarray) -> dict:
    """RMS / max relative error (luminance), mean relative stderr and RMS z of coefficients.

    Parameters
    ----------
    values, stderr, ref : (M, 3)
        The bake's coefficients, their standard errors, the reference's.
    """
    r = _lum(ref)
    lit = r > DARK * max(float(np.median(np.abs(r))), 1e-300)
    d = np.abs(_lum(values) - r)[lit] / r[lit]
    se = _lum(stderr)[lit] / r[lit]
    with np.errstate(divide="ignore", invalid="ignore"):
        zc = (values - ref) / np.where(stderr > 0, stderr, np.nan)
    zc = zc[lit][np.isfinite(zc[lit])]
    return dict(rms=float(np.sqrt(np.mean(d**2))) if d.size else float("nan"),
                max=float(d.max()) if d.size else float("nan"),
                stderr=float(np.mean(se[np.isfinite(se)])) if d.size else float("nan"),
                z=float(np.sqrt(np.mean(zc**2))) if zc.size else float("nan"))


def l2_error(ref: Reference, tr: Transfer, el: mesh.Elements, vt: mesh.VertexTable,
             fld: Field) -> tuple[float, float]:
    """``int (B_h - B_ref)^2 dA`` and ``int B_ref^2 dA`` (luminance) over the surfaces that
    do not emit (an emitter's known exitance would swamp both)."""
    q = tr.w.shape[1]
    dark = ~np.any(ref.scene.emission[ref.elements.patch] > 0, axis=1)
    rows = np.repeat(tr.target[dark], q)
    got = fld.evaluate(ref.scene, el, vt, rows, tr.st_target[dark].reshape(-1, 2))
    want = _lum(tr.values[dark].reshape(-1, 3))
    w = tr.w[dark].reshape(-1)
    return float(np.sum(w * (_lum(got) - want) ** 2)), float(np.sum(w * want**2))


def measure(result, ref: Reference, basis: str) -> dict:
    """Errors of one in-memory bake against the reference (see the module docstring)."""
    vals, ses, refs, how = [], [], [], "projection"
    num = den = 0.0
    for b, el, vt, fld in ((p.basis, p.elements, p.vertices, p.field) for p in result.parts):
        tr = transfer(ref, el)
        try:
            target = project_reference(ref, tr, el, vt, b or basis)
            got, se = fld.values, fld.stderr
            if target.values.shape != got.shape:
                raise UsdradError("coefficient layouts differ")
        except UsdradError:
            # a basis without a projector: compare element averages instead
            how = "element-mean"
            target = project_reference(ref, tr, el, vt, "constant")
            got = element_means(ref.scene, el, vt, fld)
            se = np.full_like(got, np.nan)
        vals.append(got)
        ses.append(se)
        refs.append(target.values)
        n, d = l2_error(ref, tr, el, vt, fld)
        num, den = num + n, den + d
    out = coefficient_errors(np.concatenate(vals), np.concatenate(ses), np.concatenate(refs))
    out["l2"] = float(np.sqrt(num / den)) if den > 0 else float("nan")
    out["compared"] = how
    return out


# --------------------------------------------------------------------------- reference

def reference_settings(levels, samples, level: int | None = None,
                       ref_samples: int | None = None) -> tuple[int, int]:
    """(level, samples) of the automatic reference for a sweep."""
    lmax, smax = max(levels), max(samples)
    level = min(lmax + 1, mesh.MAX_LEVEL) if level is None else int(level)
    if level < lmax:
        raise UsdradError(f"--reference-level {level} is coarser than the sweep's level {lmax}")
    if level > mesh.MAX_LEVEL:
        raise UsdradError(f"--reference-level must be at most {mesh.MAX_LEVEL}, got {level}")
    if ref_samples is None:
        ref_samples = max(1, math.ceil(REF_FACTOR * smax / 4 ** (level - lmax)))
        if ref_samples > MAX_SAMPLES:
            raise UsdradError(f"the automatic reference would need {ref_samples:,} samples per "
                              f"element (more than {MAX_SAMPLES:,}): lower --samples, or set "
                              "--reference-level / --reference-samples")
    elif not 1 <= int(ref_samples) <= MAX_SAMPLES:
        raise UsdradError(f"--reference-samples must be an integer in 1..{MAX_SAMPLES}, "
                          f"got {ref_samples}")
    return level, int(ref_samples)


def make_reference(stage: str, levels, samples, *, level: int | None = None,
                   ref_samples: int | None = None, seed: int = 0, threads: int | None = None,
                   time: float | None = None, save: str | None = None,
                   bar=None) -> Reference:
    """Bake the reference: path traced, constant basis (see :func:`reference_settings`)."""
    level, ref_samples = reference_settings(levels, samples, level, ref_samples)
    # a seed far from the sweep's, so the reference's noise is independent of it
    rseed = (int(seed) + 7919) % (MAX_SEED + 1)
    with intermediate_outputs():    # the saved reference is on the way to the report
        res = bake(stage, save, method="pathtrace", basis="constant", level=level,
                   samples=ref_samples, seed=rseed, threads=threads, time=time,
                   progress=False, write=save is not None, validate=False)
    if bar is not None:
        bar.update(len(res.elements) * ref_samples)
    desc = (f"pathtrace, constant, level {level}, {ref_samples} samples/element, seed {rseed} "
            f"({len(res.elements)} elements, {res.rays:,} rays, {res.seconds:.1f} s)")
    return Reference(res.scene, res.elements, res.vertices, res.field, desc,
                     dict(res.provenance), res.seconds)


def load_reference(bake_path: str, stage: str, time: float | None = None) -> Reference:
    """A bake on disk as the reference (a uniform constant or vertex bake of ``stage``)."""
    layer = bakelayer.read_bake(bake_path, stage, time)
    if layer.foreign:
        raise UsdradError(f"--reference: {layer.foreign}; measure against a bake of this stage",
                          file=bake_path)
    scene = read_stage(stage, time=layer.time)
    el, vt, fld = bakelayer.field_from_layer(layer, scene)
    s = layer.settings
    desc = (f"{os.path.basename(bake_path)}: {layer.label()} ({len(el)} elements"
            + (f", {s['rays']:,} rays" if isinstance(s.get("rays"), int) else "") + ")")
    return Reference(scene, el, vt, fld, desc, dict(s))


# --------------------------------------------------------------------------- the sweep

def _skip_reason(exc: UsdradError) -> str | None:
    msg = str(exc)
    for key in ("unknown method", "unknown basis", "not supported", "not implemented"):
        if key in msg:
            return msg
    return None


def pooled_slope(groups) -> float:
    """One slope for several (samples, errors) series, each with its own intercept."""
    sxy = sxx = 0.0
    for samples, errors in groups:
        x = np.log(np.asarray(samples, float))
        y = np.log(np.asarray(errors, float))
        ok = np.isfinite(x) & np.isfinite(y)
        if np.unique(x[ok]).size < 2:
            continue
        xc, yc = x[ok] - x[ok].mean(), y[ok] - y[ok].mean()
        sxy += float(xc @ yc)
        sxx += float(xc @ xc)
    return sxy / sxx if sxx > 0 else float("nan")


def method_slopes(report) -> dict:
    """Pooled slope per method over its bases and levels: {method: slope}."""
    out: dict = {}
    for (m, _, _), group in report.groups().items():
        ok = [r for r in group if r.ok]
        out.setdefault(m, []).append(([r.samples for r in ok], [r.rms for r in ok]))
    return {m: pooled_slope(g) for m, g in out.items()}


def fit_slope(samples, errors) -> float:
    """Least-squares slope of log(error) against log(samples); NaN with < 2 points."""
    x = np.log(np.asarray(samples, float))
    y = np.log(np.asarray(errors, float))
    ok = np.isfinite(x) & np.isfinite(y)
    if np.unique(x[ok]).size < 2:
        return float("nan")
    return float(np.polyfit(x[ok], y[ok], 1)[0])


def _names_of(values, what: str) -> list[str]:
    """Names given as a sequence, or as one string (``"pathtrace,shoot"``)."""
    if values is None:
        return []
    if isinstance(values, str):
        return [v.strip() for v in values.split(",") if v.strip()]
    if not isinstance(values, (list, tuple)) or not all(isinstance(v, str) for v in values):
        raise TypeError(f"{what} must be a list of names, not {type(values).__name__}")
    return list(values)


def _ints_of(values, what: str) -> list[int]:
    """Integers given as a sequence, or one integer."""
    if values is None:
        return []
    if isinstance(values, numbers.Integral) and not isinstance(values, bool):
        return [int(values)]
    if not isinstance(values, (list, tuple)) or not all(
            isinstance(v, numbers.Integral) and not isinstance(v, bool) for v in values):
        raise TypeError(f"{what} must be a list of integers, not {values!r}")
    return [int(v) for v in values]


def sweep(stage: str, methods=None, bases=None, levels=None, samples=None, *,
          reference: str | None = None, reference_level: int | None = None,
          reference_samples: int | None = None, save_reference: str | None = None,
          seed: int = 0, threads: int | None = None, time: float | None = None,
          progress: bool | None = None, **options) -> Report:
    """Run the sweep and measure every point (see the module docstring).

    Parameters
    ----------
    stage : str
    methods, bases : sequences of str
        Passed to :func:`usdrad.bake.bake` as they are; a name it does not know is
        reported as skipped.
    levels, samples : sequences of int
    reference : str, optional
        A bake layer to measure against instead of baking one.
    reference_level, reference_samples : int, optional
        Override the automatic reference.
    save_reference : str, optional
        Also write the automatic reference as a bake layer (reuse it with ``reference``).
    progress : bool, optional
        Progress bar on stderr (default: when stderr is a terminal).
    **options
        Passed to every sweep bake.
    """
    from tqdm import tqdm

    stage = path_arg(stage, "stage")
    reference = path_arg(reference, "reference", optional=True)
    save_reference = path_arg(save_reference, "save_reference", optional=True)
    methods = list(_names_of(methods, "methods") or DEFAULTS["methods"])
    bases = list(_names_of(bases, "bases") or DEFAULTS["bases"])
    levels = sorted(_ints_of(levels, "levels") or DEFAULTS["levels"])
    samples = sorted(_ints_of(samples, "samples") or DEFAULTS["samples"])
    for what, values, lo, hi in (("levels", levels, 0, mesh.MAX_LEVEL),
                                 ("samples", samples, 1, MAX_SAMPLES)):
        bad = [v for v in values if not lo <= v <= hi]
        if bad:
            raise UsdradError(f"--{what} must be integers in {lo}..{hi}, got {bad[0]}")
    BakeSettings(seed=seed, threads=threads, time=time)   # the shared flags' own checks
    t0 = _time.perf_counter()
    source = usd_stage.open_stage(stage)
    usd_stage.check_composition(source, stage)   # the sweep's bakes skip validation
    scene = read_stage(stage, time=time, stage=source)
    n_patches = int(sum(1 for p in scene.prim if scene.prims[p].bake))
    points = [(m, b, lv, s) for m in methods for b in bases for lv in levels for s in samples]
    work = sum(n_patches * 4**lv * s for _, _, lv, s in points)
    rlevel = rsamples = None
    if reference is None:
        rlevel, rsamples = reference_settings(levels, samples, reference_level,
                                              reference_samples)
        work += n_patches * 4**rlevel * rsamples
    bar = tqdm(total=work, unit="path", unit_scale=True, desc="report", leave=False,
               disable=None if progress is None else not progress)
    try:
        if reference is None:
            bar.set_description(f"reference L{rlevel} {rsamples}spp")
            ref = make_reference(stage, levels, samples, level=rlevel, ref_samples=rsamples,
                                 seed=seed, threads=threads, time=time, save=save_reference,
                                 bar=bar)
        else:
            ref = load_reference(reference, stage, time)
            if max(levels) > int(ref.settings.get("level", 0)):
                raise UsdradError(f"the reference bake (level {ref.settings.get('level')}) is "
                                  f"coarser than the sweep's level {max(levels)}",
                                  file=reference)
        rows = []
        dead: dict = {}
        for m, b, lv, s in points:
            row = Row(m, b, lv, s)
            rows.append(row)
            bar.set_description(f"{m} {b} L{lv} {s}spp")
            if (m, b) in dead:
                row.status = dead[(m, b)]
                bar.update(n_patches * 4**lv * s)
                continue
            try:
                res = bake(stage, method=m, basis=b, level=lv, samples=s, seed=seed,
                           threads=threads, time=time, progress=False, write=False,
                           validate=False, **options)
            except UsdradError as exc:
                why = _skip_reason(exc)
                if why is None:
                    raise
                row.status = dead[(m, b)] = f"skipped: {why}"
                bar.update(n_patches * 4**lv * s)
                continue
            bar.update(n_patches * 4**lv * s)
            row.elements, row.rays, row.seconds = res.n_elements, int(res.rays), res.seconds
            got = measure(res, ref, b)
            for k in ("rms", "max", "stderr", "z", "l2", "compared"):
                setattr(row, k, got[k])
            if row.rms > 0 and row.seconds > 0:
                row.efficiency = 1.0 / (row.rms**2 * row.seconds)
    finally:
        bar.close()
    report = Report(stage, rows, ref, _time.perf_counter() - t0,
                    dict(methods=methods, bases=bases, levels=levels, samples=samples,
                         seed=seed, reference=ref.description, refFactor=REF_FACTOR))
    for group in report.groups().values():
        ok = [r for r in group if r.ok]
        slope = fit_slope([r.samples for r in ok], [r.rms for r in ok])
        for r in ok:
            r.slope = slope
    return report


# --------------------------------------------------------------------------- output

COLUMNS = [
    ("method", "method", "{}"), ("basis", "basis", "{}"), ("level", "level", "{}"),
    ("elements", "elements", "{:,}"), ("samples", "spp", "{}"), ("rays", "rays", "{:,}"),
    ("seconds", "wall s", "{:.2f}"), ("rms", "RMS rel err", "{:.2%}"),
    ("max", "max rel err", "{:.1%}"), ("stderr", "mean rel stderr", "{:.2%}"),
    ("z", "RMS z", "{:.2f}"), ("l2", "L2 vs ref", "{:.2%}"), ("slope", "slope", "{:+.3f}"),
    ("efficiency", "efficiency", "{:.3g}"),
]


def _cell(row: Row, key: str, fmt: str) -> str:
    v = getattr(row, key)
    if not row.ok and key not in ("method", "basis", "level", "samples"):
        return "-"
    if isinstance(v, float) and not math.isfinite(v):
        return "-"
    return fmt.format(v)


def table(report: Report) -> str:
    """The terminal table (plain text, right-aligned numbers)."""
    heads = [h for _, h, _ in COLUMNS]
    body = [[_cell(r, k, f) for k, _, f in COLUMNS] for r in report.rows if r.ok]
    widths = [max(len(h), *(len(b[i]) for b in body)) if body else len(h)
              for i, h in enumerate(heads)]
    left = {"method", "basis"}

    def line(cells):
        return "  ".join(c.ljust(w) if k in left else c.rjust(w)
                         for c, w, (k, _, _) in zip(cells, widths, COLUMNS))

    out = [line(heads), "  ".join("-" * w for w in widths)]
    out += [line(b) for b in body]
    skipped = [r for r in report.rows if not r.ok]
    for (m, b), why in sorted({(r.method, r.basis): r.status for r in skipped}.items()):
        out.append(f"{m} / {b}: {why}")
    return "\n".join(out)


def summary(report: Report) -> str:
    """Reference, slopes per group and the total time, a few lines."""
    lines = [f"reference: {report.reference.description}"]
    for (m, b, lv), group in report.groups().items():
        ok = [r for r in group if r.ok]
        if len(ok) >= 2:
            lines.append(f"slope {m}/{b}/L{lv}: {ok[0].slope:+.3f} "
                         f"(RMS rel err {ok[0].rms:.2%} at {ok[0].samples} spp -> "
                         f"{ok[-1].rms:.2%} at {ok[-1].samples} spp)")
    for m, slope in method_slopes(report).items():
        if math.isfinite(slope):
            lines.append(f"slope {m} (pooled over bases and levels): {slope:+.3f}")
    lines.append(f"total {report.seconds:.1f} s")
    return "\n".join(lines)


#: Chart formats (matplotlib's, by extension).
CHART_FORMATS = (".png", ".svg", ".pdf")


def check_outputs(stage: str, files: dict, save_reference: str | None = None,
                  reference: str | None = None) -> None:
    """Refuse, before the sweep, outputs that cannot be written or that would overwrite a
    file the stage (or the ``reference`` bake) can read: ``files`` maps ``csv``,
    ``markdown``, ``chart`` to paths."""
    stage = path_arg(stage, "stage")
    files = {k: path_arg(v, k) for k, v in files.items()}
    save_reference = path_arg(save_reference, "save_reference", optional=True)
    reference = path_arg(reference, "reference", optional=True)
    paths = list(files.values()) + ([save_reference] if save_reference else [])
    for path in paths:
        check_output(path)
    if "chart" in files and os.path.splitext(files["chart"])[1].lower() not in CHART_FORMATS:
        raise UsdradError(f"the chart must end in {', '.join(CHART_FORMATS)}",
                          file=files["chart"])
    real = [os.path.realpath(p) for p in paths]
    for i, p in enumerate(real):
        if p in real[:i]:
            raise UsdradError("named for two outputs", file=paths[i])
    inputs = stage_inputs(stage, usd_stage.open_stage(stage))
    if reference is not None and os.path.isfile(reference):
        inputs.add(stage_inputs(reference))
    for path in paths:
        inputs.check(path)


def write_files(report: Report, files: dict) -> list[str]:
    """CSV, Markdown and chart, written beside their places and moved in together: an
    interrupted or failed report leaves the previous set as it was. Returns the paths."""
    with Outputs() as outs:
        tmp = {k: outs.temporary(p) for k, p in files.items()}
        for key, fn in (("csv", write_csv), ("chart", write_chart)):
            if key in files:
                _guarded(files[key], fn, report, tmp[key])
        if "markdown" in files:
            _guarded(files["markdown"], write_markdown, report, tmp["markdown"],
                     files.get("chart"))
        return outs.commit()


def _guarded(path: str, fn, *args) -> None:
    try:
        fn(*args)
    except OSError as exc:
        raise UsdradError(f"cannot write: {exc.strerror or exc}", file=path) from None


def write_csv(report: Report, path: str) -> None:
    fields = [k for k, _, _ in COLUMNS] + ["compared", "status"]
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(fields)
        for r in report.rows:
            w.writerow([getattr(r, k) for k in fields])


def write_markdown(report: Report, path: str, chart: str | None = None) -> None:
    heads = [h for _, h, _ in COLUMNS]
    lines = [f"# usdrad report: {os.path.basename(report.stage)}", "",
             f"- sweep: methods {', '.join(report.settings['methods'])}; bases "
             f"{', '.join(report.settings['bases'])}; levels "
             f"{', '.join(map(str, report.settings['levels']))}; samples/element "
             f"{', '.join(map(str, report.settings['samples']))}; seed {report.settings['seed']}",
             f"- reference: {report.reference.description}",
             "- errors: luminance of each coefficient against the reference projected onto the "
             "same basis and mesh (RMS and max of |error| / reference, elements darker than "
             f"{DARK:g} x median left out); RMS z = RMS of error / reported stderr per channel "
             "(1 when the stderr is honest); L2 vs ref adds the discretisation error; slope = "
             "least-squares slope of log RMS error against log samples per method/basis/level; "
             "efficiency = 1 / (RMS error^2 x wall seconds)", "",
             "| " + " | ".join(heads) + " |",
             "|" + "|".join("---" if k in ("method", "basis") else "---:"
                            for k, _, _ in COLUMNS) + "|"]
    for r in report.rows:
        if r.ok:
            lines.append("| " + " | ".join(_cell(r, k, f) for k, _, f in COLUMNS) + " |")
    skipped = sorted({(r.method, r.basis): r.status for r in report.rows if not r.ok}.items())
    if skipped:
        lines += [""] + [f"- {m} / {b}: {why}" for (m, b), why in skipped]
    lines += ["", "```", summary(report), "```"]
    if chart:
        rel = os.path.relpath(chart, os.path.dirname(os.path.abspath(path)) or ".")
        lines += ["", f"![error against wall time and elements]({rel})"]
    with open(path, "w") as f:
        f.write("\n".join(lines) + "\n")



def _log_axes(ax, xlabel: str, ylabel: str, title: str) -> bool:
    """Log-log axes with labels, grid and a legend; returns whether anything was plotted."""
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.grid(True, which="both", alpha=0.3)
    for axis, (lo, hi) in ((ax.xaxis, ax.get_xlim()), (ax.yaxis, ax.get_ylim())):
        _decade_ticks(axis, lo, hi)
    plotted = bool(ax.get_legend_handles_labels()[0])
    if plotted:
        ax.legend(fontsize=7)
    return plotted


def _decade_ticks(axis, lo: float, hi: float) -> None:
    """Plain labels at 1, 2, 5 x 10^k on a log axis spanning under three decades (at 10^k
    only beyond), none on the minor ticks: matplotlib's own minor labels collide on an axis
    of one or two decades."""
    from matplotlib import ticker

    wide = lo > 0 and hi / lo >= 1e3
    axis.set_major_locator(ticker.LogLocator(base=10, subs=(1.0,) if wide else (1.0, 2.0, 5.0)))
    axis.set_major_formatter(ticker.FuncFormatter(lambda v, _: f"{v:g}"))
    axis.set_minor_formatter(ticker.NullFormatter())


def write_chart(report: Report, path: str) -> None:
    """Two log-log panels: RMS error against wall time (one line per method/basis and
    level, the speed-vs-accuracy chart) and L2 error against elements (the level sweep, one
    line per method/basis and sample count)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ok = [r for r in report.rows if r.ok and r.rms > 0]
    fig, (a, b) = plt.subplots(1, 2, figsize=(12, 5), dpi=100)
    pairs = sorted({(r.method, r.basis) for r in ok})
    colours = {p: plt.cm.tab10(i % 10) for i, p in enumerate(pairs)}
    levels = sorted({r.level for r in ok})
    styles = ["-", "--", ":", "-."]
    markers = ["o", "s", "^", "D", "v"]
    for (m, bs, lv), group in report.groups().items():
        g = [r for r in group if r.ok and r.rms > 0]
        if not g:
            continue
        li = levels.index(lv)
        a.plot([r.seconds for r in g], [r.rms for r in g], styles[li % 4],
               marker=markers[li % 5], color=colours[(m, bs)],
               label=f"{m} / {bs} / L{lv} (slope {g[0].slope:+.2f})")
    _log_axes(a, "wall time per bake (s)", "RMS relative error (vs reference projected)",
              "speed against accuracy")
    spp = sorted({r.samples for r in ok})
    for (m, bs) in pairs:
        for si, s in enumerate(spp):
            g = sorted((r for r in ok if (r.method, r.basis, r.samples) == (m, bs, s)
                        and math.isfinite(r.l2)), key=lambda r: r.elements)
            if len(g) < 1:
                continue
            b.plot([r.elements for r in g], [r.l2 for r in g], styles[si % 4],
                   marker=markers[si % 5], color=colours[(m, bs)], label=f"{m} / {bs} / {s} spp")
    if not _log_axes(b, "elements", "relative L2 error vs reference field",
                     "level sweep: discretisation + noise"):
        b.text(0.5, 0.5, "no non-emitting surface to measure", ha="center",
               transform=b.transAxes)
    fig.suptitle(f"usdrad report: {os.path.basename(report.stage)}  (reference: "
                 f"{report.reference.description.split(' (')[0]})", fontsize=9)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
