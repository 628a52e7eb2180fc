"""``usdrad inspect BAKE``: what a bake layer holds, read from the layer alone.

The layer is read with Sdf (no composition), so a bake can be inspected when its source has
moved or changed. Reported: the settings the baker stored in ``customLayerData['usdrad']``,
the source file and whether it changed since the bake (``sourceHash`` is the SHA-256 of the
source's bytes at bake time), stage metadata, the preview variant, and per baked prim the
element count, interpolation, radiosity range and relative standard error statistics.
Given a wrapper stage (``usdrad compose``), it reports the bake the wrapper sublayers, and
the stage metadata of the source that the wrapper lacks (a hand-written wrapper without
``metersPerUnit`` shows the scene at USD's fallback 0.01 m per unit).
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field

import numpy as np

from .bakelayer import read_contents
from .color import LUMA
from .files import file_hash, path_arg
from .writer.wrapper import Wrapper, read_wrapper


@dataclass
class PrimStats:
    """One baked mesh.

    Attributes
    ----------
    path : str
    elements : int
        Faces of the refined topology (one quadtree element each).
    points : int
    source_faces : int
        Distinct source faces the elements came from.
    interpolation : str
    mean : (3,) float
        Mean radiosity over the values (RGB).
    lum_min, lum_max : float
        Range of the luminance of the values.
    rel_err_mean, rel_err_max : float
        Mean and largest ``stderr / value`` of the luminance, over values with positive
        luminance (NaN when there are none).
    """

    path: str
    elements: int
    points: int
    source_faces: int
    interpolation: str
    mean: np.ndarray
    lum_min: float
    lum_max: float
    rel_err_mean: float
    rel_err_max: float
    #: Radiosity values that are NaN or infinite (usdrad never writes any).
    bad_values: int = 0
    #: Broken topology, or values that do not fit it; None when the prim is sound.
    problem: str | None = None

    def warnings(self) -> list[str]:
        out = []
        if self.bad_values:
            out.append(f"{self.bad_values} radiosity values are NaN or infinite")
        if self.problem:
            out.append(self.problem)
        return out


@dataclass
class BakeInfo:
    """Everything :func:`inspect_bake` found.

    ``source_state`` is ``unchanged``, ``changed``, ``missing`` or ``unknown`` (no hash).
    """

    path: str
    settings: dict
    source: str | None
    source_state: str
    up_axis: str | None
    meters_per_unit: float | None
    preview_variants: list[str]
    prims: list[PrimStats] = field(default_factory=list)
    wrapper: Wrapper | None = None

    @property
    def elements(self) -> int:
        return sum(p.elements for p in self.prims)


def source_state(source: str | None, stored_hash: str | None) -> str:
    """Whether the source still has the bytes it had at bake time."""
    if not source or not os.path.isfile(source):
        return "missing"
    if not stored_hash:
        return "unknown"
    return "unchanged" if file_hash(source) == stored_hash else "changed"


def _stats(path: str, values: np.ndarray, stderr: np.ndarray | None, interpolation: str,
           faces: int, points: int, source_faces: int, problem: str | None = None) -> PrimStats:
    finite = np.all(np.isfinite(values), axis=1)
    bad = int(np.count_nonzero(~finite))
    values = values[finite]
    stderr = stderr[finite] if stderr is not None and len(stderr) == len(finite) else None
    lum = values @ LUMA
    rel = np.full(0, np.nan)
    if stderr is not None:
        ok = lum > 0
        rel = (stderr[ok] @ LUMA) / lum[ok]
    return PrimStats(path, faces, points, source_faces, interpolation,
                     values.mean(axis=0) if len(values) else np.zeros(3),
                     float(lum.min(initial=np.inf)) if len(lum) else float("nan"),
                     float(lum.max(initial=-np.inf)) if len(lum) else float("nan"),
                     float(rel.mean()) if rel.size else float("nan"),
                     float(rel.max()) if rel.size else float("nan"), bad, problem)


def inspect_bake(path: str) -> BakeInfo:
    """Read a bake layer's provenance and per-prim statistics.

    Raises
    ------
    UsdradError
        When ``path`` is missing, unreadable, not USD, or not a usdrad bake layer.
    """
    path = path_arg(path, "path")
    wrapper = read_wrapper(path)
    c = read_contents(wrapper.bake if wrapper else path)
    s = c.settings
    return BakeInfo(path=c.path, settings=s, wrapper=wrapper, source=s.get("source"),
                    source_state=source_state(s.get("source"), s.get("sourceHash")),
                    up_axis=c.up_axis, meters_per_unit=c.meters_per_unit,
                    preview_variants=list(c.preview_prims),
                    prims=[_stats(p.path, p.radiosity, p.stderr, p.interpolation, p.faces,
                                  p.points, p.source_faces, p.problem) for p in c.prims])


def _yes(v) -> str:
    return "yes" if v else "no"


def format_report(info: BakeInfo) -> str:
    """The human-readable report ``usdrad inspect`` prints."""
    s = info.settings
    state = {"unchanged": "unchanged since the bake",
             "changed": "CHANGED since the bake: re-bake it",
             "missing": "not found",
             "unknown": "no hash stored"}[info.source_state]
    lines = [f"bake       {info.path}",
             f"source     {info.source or '?'} ({state})"]
    if info.wrapper is not None:
        w = info.wrapper
        meta = ", ".join(f"{k} {v:g}" if isinstance(v, float) else f"{k} {v}"
                         for k, v in w.metadata.items())
        lines.append(f"wrapper    {w.path} ({meta}; preview "
                     f"{'selected' if w.preview else 'not selected'})")
        lines.extend(f"           WARNING: {m}: viewers will get it wrong; write the wrapper "
                     "with usdrad compose" for m in w.missing)
    keys = [("method", "method"), ("basis", "basis"), ("level", "level"),
            ("samples", "samples"), ("seed", "seed"), ("timeCode", "time"),
            ("threads", "threads"), ("version", "usdrad")]
    lines.append("settings   " + ", ".join(f"{label} {s[k]}" for k, label in keys if k in s))
    extra = {k: v for k, v in s.items() if k not in {k for k, _ in keys} | {
        "source", "sourceHash", "elements", "vertices", "rays", "wallSeconds",
        "meanRelativeStderr", "meanRelativeStderrWeight", "plainMeanRelativeStderr",
        "unlitValues", "preview", "expandInstancers"}}
    if extra:
        lines.append("           " + ", ".join(
            f"{k} {_yes(v) if isinstance(v, bool) else v}" for k, v in sorted(extra.items())))
    lines.append(f"options    preview {_yes(s.get('preview'))} "
                 f"({', '.join(info.preview_variants) or 'no variant set'}), "
                 f"expand-instancers {_yes(s.get('expandInstancers'))}")
    lines.append(f"stage      upAxis {info.up_axis}, metersPerUnit {info.meters_per_unit}")
    tot = [f"{info.elements:,} elements in {len(info.prims)} prims"]
    if "rays" in s:
        tot.append(f"{int(s['rays']):,} rays")
    if "wallSeconds" in s:
        tot.append(f"{float(s['wallSeconds']):.2f} s wall")
    if "meanRelativeStderr" in s:
        by = " by area" if s.get("meanRelativeStderrWeight") == "area" else ""
        more = [f"plain mean {100 * float(s['plainMeanRelativeStderr']):.2f} %"] \
            if "plainMeanRelativeStderr" in s else []
        more += [f"{int(s['unlitValues']):,} values unlit"] if s.get("unlitValues") else []
        tot.append(f"mean relative stderr {100 * float(s['meanRelativeStderr']):.2f} %{by}"
                   + (f" ({', '.join(more)})" if more else ""))
    lines.append("totals     " + ", ".join(tot))
    if info.prims:
        w = max(len("prim"), *(len(p.path) for p in info.prims))
        lines.append("")
        lines.append(f"{'prim':<{w}}  {'elements':>8}  {'from':>5}  {'interp':<8}  "
                     f"{'mean B (R, G, B)':<24}  {'luminance min..max':<21}  "
                     f"{'rel.err mean':>12}  {'max':>8}")
        for p in info.prims:
            rgb = ", ".join(f"{v:.4g}" for v in p.mean)
            rng = f"{p.lum_min:.4g}..{p.lum_max:.4g}"
            lines.append(f"{p.path:<{w}}  {p.elements:>8,}  {p.source_faces:>5}  "
                         f"{p.interpolation:<8}  {rgb:<24}  {rng:<21}  "
                         f"{100 * p.rel_err_mean:>11.2f}%  {100 * p.rel_err_max:>7.2f}%")
    broken = [(p.path, w) for p in info.prims for w in p.warnings()]
    if broken:
        lines.append("")
        lines += [f"WARNING    {path}: {w}" for path, w in broken]
    return "\n".join(lines)


def to_json(info: BakeInfo) -> dict:
    """The report as plain JSON-serialisable values."""
    return {"bake": info.path, "source": info.source, "sourceState": info.source_state,
            "settings": {k: (v if isinstance(v, (int, float, str, bool)) else str(v))
                         for k, v in info.settings.items()},
            "upAxis": info.up_axis, "metersPerUnit": info.meters_per_unit,
            "previewVariants": info.preview_variants, "elements": info.elements,
            "wrapper": None if info.wrapper is None else {
                "path": info.wrapper.path, "source": info.wrapper.source,
                "preview": info.wrapper.preview, "metadata": info.wrapper.metadata,
                "missing": info.wrapper.missing},
            "prims": [{"path": p.path, "elements": p.elements, "points": p.points,
                       "sourceFaces": p.source_faces, "interpolation": p.interpolation,
                       "mean": [float(x) for x in p.mean], "luminanceMin": p.lum_min,
                       "luminanceMax": p.lum_max, "relErrMean": p.rel_err_mean,
                       "relErrMax": p.rel_err_max, "problems": p.warnings()}
                      for p in info.prims]}
