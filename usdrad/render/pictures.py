"""Pictures: one bake, or coarse | fine | difference, from the stage's camera, written as a
tone-mapped PNG and a linear EXR (:func:`render_files`, ``usdrad render``).
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass, field

import numpy as np

from .. import bakelayer, mesh
from ..bake import default_output
from ..color import LUMA
from ..errors import UsdradError
from ..files import Outputs, check_output, path_arg
from ..usd.inputs import stage_inputs
from ..writer.wrapper import read_wrapper
from .display import DisplayMesh, coarsened, from_layer, textured_from_layer
from .raster import Image, render_mesh
from .tonemapping import (
    MAX_EXPOSURE,
    TONEMAPS,
    auto_exposure,
    edge_mask,
    mark_flat,
    overlay_edges,
    tonemap,
)

# --------------------------------------------------------------------------- files

def _metadata(settings: dict, extra: dict) -> dict:
    meta = {"Software": "usdrad"}
    meta.update({f"usdrad:{k}": v for k, v in extra.items()})
    meta["usdrad:bake"] = json.dumps(settings, sort_keys=True, default=str)
    for k, v in settings.items():
        if isinstance(v, (int, float, str)) and not isinstance(v, bool):
            meta[f"usdrad:bake:{k}"] = v
    return meta


def write_image(path: str, pixels: np.ndarray, meta: dict, channels: list[str] | None = None,
                half: bool = False, name: str | None = None) -> None:
    """Write ``pixels`` (H, W, C) with OpenImageIO: uint8 for PNG, float for EXR.
    ``name`` is the path errors name (the output a temporary ``path`` stands for)."""
    import OpenImageIO as oiio

    d = os.path.dirname(os.path.abspath(path))
    if not os.path.isdir(d):
        raise UsdradError("output directory does not exist", file=name or path)
    h, w, c = pixels.shape
    is_png = path.lower().endswith(".png")
    fmt = oiio.UINT8 if is_png else (oiio.HALF if half else oiio.FLOAT)
    spec = oiio.ImageSpec(w, h, c, fmt)
    if channels:
        spec.channelnames = tuple(channels)
    if c == 4 or (channels and "A" in channels):
        spec.alpha_channel = (channels or ["R", "G", "B", "A"]).index("A")
    for k, v in meta.items():
        spec.attribute(k, v if isinstance(v, (int, float, str)) else str(v))
    out = oiio.ImageOutput.create(path)
    if out is None:
        raise UsdradError(f"cannot write this image format: {oiio.geterror()}",
                          file=name or path)
    if not out.open(path, spec):
        raise UsdradError(f"cannot write image: {out.geterror()}", file=name or path)
    data = np.ascontiguousarray(pixels)
    if is_png:
        data = np.clip(np.round(data * 255.0), 0, 255).astype(np.uint8)
    else:
        data = data.astype(np.float32)
    ok = out.write_image(data)
    out.close()
    if not ok:
        raise UsdradError(f"cannot write image: {out.geterror()}", file=name or path)


def read_image(path: str) -> tuple[np.ndarray, dict, list[str]]:
    """Pixels (H, W, C) float32, metadata and channel names of an image."""
    import OpenImageIO as oiio

    inp = oiio.ImageInput.open(path)
    if inp is None:
        raise UsdradError(f"cannot read image: {oiio.geterror()}", file=path)
    spec = inp.spec()
    pix = inp.read_image(format="float")
    inp.close()
    meta = {a.name: a.value for a in spec.extra_attribs}
    return np.asarray(pix, np.float32), meta, list(spec.channelnames)


# --------------------------------------------------------------------------- pictures

@dataclass
class Picture:
    """What :func:`picture` or :func:`comparison` produced."""

    png: str
    exr: str | None
    images: list[Image]
    scale: float
    difference: np.ndarray | None = None
    #: What the bakes hold that could not be drawn as it is (NaN values, broken topology).
    warnings: list[str] = field(default_factory=list)
    #: PointInstancer instances drawn flat and marked (not baked)
    flat_instances: int = 0


def picture(dm: DisplayMesh, camera, png: str, exr: str | None = None, width: int = 512,
            exposure: float = 0.0, operator: str = "clip", edges: bool = False) -> Picture:
    """One bake from one camera: PNG (tone-mapped) and linear EXR (radiance, RGBA)."""
    height = max(1, int(round(width / camera.aspect)))
    img = render_mesh(dm, camera, width, height)
    scale = auto_exposure(img.radiance, img.alpha) * 2.0**exposure
    rgb = mark_flat(tonemap(img.radiance, scale, operator), img.face, dm.flat)
    if edges:
        rgb = overlay_edges(rgb, img.face)
    extra = dict(camera=camera.path or "auto", vfov=float(camera.vfov), tonemap=operator,
                 exposureScale=float(scale), exposure=float(exposure), label=dm.label,
                 units="radiance = radiosity / pi (linear, scene units)")
    with Outputs() as outs:
        write_image(outs.temporary(png), rgb, _metadata(dm.settings, extra), name=png)
        if exr:
            pix = np.concatenate([img.radiance, img.alpha[..., None]], -1)
            write_image(outs.temporary(exr), pix, _metadata(dm.settings, extra),
                        ["R", "G", "B", "A"], name=exr)
        outs.commit()
    return Picture(png, exr, [img], scale)


def comparison(coarse: DisplayMesh, fine: DisplayMesh, camera, png: str, exr: str | None = None,
               width: int = 384, exposure: float = 0.0, operator: str = "clip",
               edges: bool = False, titles: tuple[str, str] | None = None) -> Picture:
    """Coarse | fine | |fine - coarse| side by side, with labels and a colour bar.

    The two renders share one exposure (the fine one's); the difference is the absolute
    luminance difference of the linear radiance, per pixel, shown on a perceptual colour
    map whose bar is labelled in radiance units.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    height = max(1, int(round(width / camera.aspect)))
    ic = render_mesh(coarse, camera, width, height)
    fi = render_mesh(fine, camera, width, height)
    scale = auto_exposure(fi.radiance, fi.alpha) * 2.0**exposure
    both = (ic.alpha > 0) & (fi.alpha > 0)
    diff = np.where(both, np.abs((fi.radiance - ic.radiance) @ LUMA), np.nan).astype(np.float32)
    panels = []
    for img, dm in ((ic, coarse), (fi, fine)):
        rgb = mark_flat(tonemap(img.radiance, scale, operator), img.face, dm.flat)
        panels.append(overlay_edges(rgb, img.face) if edges else rgb)
    titles = titles or (f"coarse: {coarse.label}", f"fine: {fine.label}")
    finite = diff[np.isfinite(diff)]
    top = float(np.percentile(finite, 99.5)) if finite.size else 1.0
    top = top if top > 0 else 1.0
    dpi = 100
    fig_w = (3 * width + 160) / dpi
    fig_h = (height + 90) / dpi
    fig = plt.figure(figsize=(fig_w, fig_h), dpi=dpi, facecolor="white")
    gs = fig.add_gridspec(1, 4, width_ratios=[1, 1, 1, 0.05], left=0.01, right=0.93,
                          bottom=0.02, top=1 - 60 / (height + 90), wspace=0.03)
    for i, (pix, title) in enumerate(zip(panels, titles)):
        ax = fig.add_subplot(gs[0, i])
        ax.imshow(pix, interpolation="nearest")
        ax.set_title(title, fontsize=9)
        ax.set_axis_off()
    ax = fig.add_subplot(gs[0, 2])
    cmap = matplotlib.colormaps["magma"].with_extremes(bad="#404040")
    im = ax.imshow(diff, cmap=cmap, vmin=0.0, vmax=top, interpolation="nearest")
    if edges:
        ax.imshow(np.ma.masked_where(~edge_mask(fi.face), np.ones(fi.face.shape)),
                  cmap="cool", alpha=0.35, interpolation="nearest")
    rel = float(np.nansum(diff) / max(float(np.sum((fi.radiance @ LUMA)[both])), 1e-30))
    ax.set_title(f"|fine - coarse|  (mean {100 * rel:.1f} % of fine)", fontsize=9)
    ax.set_axis_off()
    cax = fig.add_subplot(gs[0, 3])
    bar = fig.colorbar(im, cax=cax)
    bar.set_label("|difference| of luminance (radiance, B/pi)", fontsize=8)
    bar.ax.tick_params(labelsize=7)
    fig.suptitle(f"usdrad compare, camera {camera.path or 'auto'}, exposure x{scale:.3g} "
                 f"({operator})", fontsize=10, y=0.995)
    fig.canvas.draw()
    rgba = np.asarray(fig.canvas.buffer_rgba(), np.float64) / 255.0
    plt.close(fig)
    extra = dict(camera=camera.path or "auto", tonemap=operator, exposureScale=float(scale),
                 coarse=coarse.label, fine=fine.label, meanRelativeDifference=rel,
                 units="radiance = radiosity / pi (linear, scene units)")
    meta = _metadata(fine.settings, extra)
    meta["usdrad:coarseBake"] = json.dumps(coarse.settings, sort_keys=True, default=str)
    with Outputs() as outs:
        write_image(outs.temporary(png), rgba[..., :3], meta, name=png)
        if exr:
            pix = np.concatenate([ic.radiance, fi.radiance, np.nan_to_num(diff)[..., None],
                                  fi.alpha[..., None]], -1)
            chans = ["coarse.R", "coarse.G", "coarse.B", "R", "G", "B", "difference.Y", "A"]
            write_image(outs.temporary(exr), pix, meta, chans, name=exr)
        outs.commit()
    return Picture(png, exr, [ic, fi], scale, diff)


# --------------------------------------------------------------------------- from files

def default_outputs(stage: str, bakes: list[str], compare: bool) -> str:
    """``<bake stem>.png`` beside the (fine) bake, ``.compare.png`` for comparisons."""
    base = bakes[-1] if bakes else stage
    stem = os.path.splitext(base)[0]
    return stem + (".compare.png" if compare else ".png")


def _camera(stage: str, camera: str | None, time, meshes, up_axis: str, aspect=None):
    cam = bakelayer.read_camera(stage, camera, time)
    if cam is None:
        pts = np.concatenate([m.points for m in meshes])
        cam = bakelayer.auto_camera(pts.min(0), pts.max(0), up_axis, aspect=aspect or 1.0)
    return cam


def render_files(stage: str, bakes: list[str], output: str | None = None, *,
                 exr: str | bool | None = True, camera: str | None = None, width: int = 512,
                 exposure: float = 0.0, operator: str = "clip", compare: bool = False,
                 coarse_level: int | None = None, edges: bool = False,
                 time: float | None = None, textures: bool = True) -> Picture:
    """``usdrad render``: one bake, or a coarse | fine | difference comparison.

    Parameters
    ----------
    stage : str
        The source stage (cameras come from it), or a wrapper stage (``usdrad compose``).
    bakes : list of str
        Bake layers or wrappers. No bake: the wrapper ``stage`` itself, else
        ``<stem>.radiosity.usda`` beside the stage. One: a picture of it (with
        ``compare``, against itself projected to ``coarse_level``, default two levels
        coarser). Two: a comparison (the one with fewer elements is "coarse").
    exr : str, bool or None
        EXR path; True for the PNG's path with ``.exr``; False/None for none.
    textures : bool
        Draw prims that carry ``primvars:irradiance`` at texel resolution
        (:func:`textured_from_layer`; single uniform bakes), else element by element.
    """
    stage, output = path_arg(stage, "stage"), path_arg(output, "output", optional=True)
    if isinstance(bakes, (str, os.PathLike)):
        bakes = [bakes]
    if bakes is not None and not isinstance(bakes, (list, tuple)):
        raise TypeError(f"bakes must be a list of paths, not {type(bakes).__name__}")
    bakes = [path_arg(b, "bakes") for b in bakes or []]
    if not isinstance(exr, bool) and exr is not None:
        exr = path_arg(exr, "exr")
    if operator not in TONEMAPS:
        raise UsdradError(f"unknown tone map {operator!r} ({', '.join(TONEMAPS)})")
    if width < 8 or width > 8192:
        raise UsdradError("--width must lie in 8..8192")
    if not (math.isfinite(exposure) and abs(exposure) <= MAX_EXPOSURE):
        raise UsdradError(f"--exposure must be a number of stops in -{MAX_EXPOSURE}.."
                          f"{MAX_EXPOSURE}, got {exposure}")
    if time is not None and not math.isfinite(time):
        raise UsdradError(f"--time must be a finite time code, got {time}")
    if coarse_level is not None and not 0 <= coarse_level <= mesh.MAX_LEVEL:
        raise UsdradError(f"--coarse-level must lie in 0..{mesh.MAX_LEVEL}, got {coarse_level}")
    bakes = list(bakes)
    if not bakes and os.path.isfile(stage) and read_wrapper(stage) is not None:
        bakes = [stage]   # a wrapper stage is its own bake
    if not bakes:
        guess = default_output(stage)
        if not os.path.exists(guess):
            raise UsdradError(f"no bake given and {guess} does not exist; run usdrad bake "
                              "first or name the bake", file=stage)
        bakes = [guess]
    if len(bakes) > 2:
        raise UsdradError("give at most two bakes (coarse and fine)")
    compare = compare or len(bakes) == 2
    png = output or default_outputs(stage, bakes, compare)
    if not png.lower().endswith(".png"):
        raise UsdradError("output must end in .png (the EXR goes beside it)", file=png)
    exr_path = os.path.splitext(png)[0] + ".exr" if exr is True else (exr or None)
    if exr_path and not exr_path.lower().endswith(".exr"):
        raise UsdradError("the EXR must end in .exr", file=exr_path)
    for path in [png] + ([exr_path] if exr_path else []):
        check_output(path)
    if exr_path and os.path.realpath(exr_path) == os.path.realpath(png):
        raise UsdradError("the PNG and the EXR are the same file", file=png)
    inputs = stage_inputs(stage)
    for b in bakes:
        inputs.add(stage_inputs(b))
    for path in [png] + ([exr_path] if exr_path else []):
        inputs.check(path, "the EXR" if path == exr_path else "output")
    layers = [bakelayer.read_bake(b, stage, time) for b in bakes]
    problems = [p for L in layers for p in L.problems]
    if not compare:
        dm = (textured_from_layer(layers[0]) if textures else None) or from_layer(layers[0])
        cam = _camera(stage, camera, layers[0].time, [dm], layers[0].up_axis)
        pic = picture(dm, cam, png, exr_path, width, exposure, operator, edges)
        pic.warnings = problems
        pic.flat_instances = layers[0].unbaked_instances
        return pic
    if len(layers) == 2:
        layers.sort(key=lambda L: int(L.settings.get("elements", 0) or 0))
        coarse, fine = from_layer(layers[0]), from_layer(layers[1])
    else:
        fine = from_layer(layers[0])
        lv = layers[0].settings.get("level", 0)
        lv = int(layers[0].settings.get("elementsMaxLevel", 6)) if lv == "auto" else int(lv)
        coarse = coarsened(layers[0], max(lv - 2, 0) if coarse_level is None else coarse_level)
    cam = _camera(stage, camera, layers[-1].time, [fine], layers[-1].up_axis)
    pic = comparison(coarse, fine, cam, png, exr_path, min(width, 4096), exposure, operator,
                     edges)
    pic.warnings = problems
    return pic
