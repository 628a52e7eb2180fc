"""The wrapper stage that shows a bake: ``subLayers = [bake, source]`` plus the source's stage
metadata (pxr stays here).

Stage metadata (``metersPerUnit``, ``upAxis``, ``defaultPrim``, time codes, frames per
second) is read from a stage's *root layer only*: a wrapper that only sublayers
``[bake, source]`` gets USD's fallbacks (0.01 m per unit, Y up), whatever the source and the
bake layer say, and importers then scale and orient the scene wrongly (Blender draws the
Cornell box, authored in millimetres, ten times too big). :func:`write_wrapper` therefore
copies them from the source into the wrapper, and can select the bake's preview variant
(:mod:`usdrad.writer.preview`) there, so that a viewer opening the wrapper shows the bake with
no further editing. :func:`read_wrapper` recognises a wrapper (written here or by hand) and
says which of the source's metadata it lacks.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field

from pxr import Sdf, Tf, UsdGeom

from ..errors import UsdradError
from ..files import file_hash, path_arg
from ..settings import COMPOSE_EXTENSIONS
from ..usd.inputs import stage_inputs
from ..usd.stage import open_layer, open_stage
from ..version import VERSION
from .layer import check_output_dir, export_atomically
from .preview import VARIANT_ON, VARIANT_SET

#: ``customLayerData`` key of a wrapper written by :func:`write_wrapper`.
WRAPPER_KEY = "usdradCompose"
#: Root-layer metadata copied verbatim from the source when it authors them.
COPIED_KEYS = ("startTimeCode", "endTimeCode", "timeCodesPerSecond", "framesPerSecond")


@dataclass
class Wrapper:
    """A stage whose root layer sublayers a bake over its source.

    Attributes
    ----------
    path, bake, source : str
        Absolute paths of the wrapper, the bake layer and the source stage.
    preview : bool
        Whether the wrapper selects the bake's preview variant.
    metadata : dict
        Stage metadata the wrapper's root layer authors (``metersPerUnit``, ``upAxis``, ...).
    missing : list of str
        The source's stage metadata the wrapper lacks or contradicts, one phrase each
        (``"metersPerUnit is 0.01 (fallback), the source's 0.001"``).
    warnings : list of str
        Other things worth saying (the source changed since the bake).
    """

    path: str
    bake: str
    source: str
    preview: bool
    metadata: dict
    missing: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)


def default_output(bake: str) -> str:
    """``<stem>.baked.usda`` beside the bake (``scene.radiosity.usda`` -> ``scene.baked.usda``)."""
    stem = os.path.splitext(bake)[0]
    return stem.removesuffix(".radiosity") + ".baked.usda"


def _bake_settings(layer) -> dict:
    return dict(layer.customLayerData.get("usdrad") or {})


def stage_metadata(layer) -> dict:
    """The stage metadata of the stage whose root layer is ``layer``.

    ``metersPerUnit`` and ``upAxis`` always (USD's fallbacks where the layer authors none),
    ``defaultPrim`` and the :data:`COPIED_KEYS` where authored."""
    root = layer.pseudoRoot
    out = {"metersPerUnit": float(root.GetInfo("metersPerUnit"))
           if root.HasInfo("metersPerUnit") else float(UsdGeom.LinearUnits.centimeters),
           "upAxis": str(root.GetInfo("upAxis")) if root.HasInfo("upAxis")
           else str(UsdGeom.GetFallbackUpAxis())}
    if layer.defaultPrim:
        out["defaultPrim"] = str(layer.defaultPrim)
    for key in COPIED_KEYS:
        if root.HasInfo(key):
            out[key] = float(root.GetInfo(key))
    return out


def preview_roots(bake_layer) -> list[str]:
    """Prims of a bake layer that carry the preview variant set."""
    roots = []

    def visit(p):
        if p.IsPrimPath() and not p.ContainsPrimVariantSelection():
            spec = bake_layer.GetPrimAtPath(p)
            if spec and VARIANT_SET in spec.variantSets:
                roots.append(str(p))

    bake_layer.Traverse(Sdf.Path.absoluteRootPath, visit)
    return sorted(roots)


def check_output(output: str, *others: str) -> str:
    """Refuse a wrapper path that is not USD, would overwrite one of ``others`` (the bake,
    the source) or lies in a missing or read-only directory. Returns it absolute."""
    if os.path.splitext(output)[1] not in COMPOSE_EXTENSIONS:
        raise UsdradError("the wrapper must end in .usda, .usdc or .usd", file=output)
    out = os.path.abspath(output)
    for other in others:
        if other and (out == os.path.abspath(other) or (
                os.path.exists(out) and os.path.exists(other) and os.path.samefile(out, other))):
            raise UsdradError(f"the wrapper would overwrite {other}", file=output)
    check_output_dir(output)
    return out


def _relative(target: str, output: str) -> str:
    """``target`` as an asset path relative to the wrapper's folder (``./scene.usda``), so
    that the three files can move together."""
    rel = os.path.relpath(os.path.abspath(target), os.path.dirname(os.path.abspath(output)))
    rel = rel.replace(os.sep, "/")
    return rel if rel.startswith("../") else "./" + rel


def _missing(layer, wanted: dict) -> list[str]:
    """The stage metadata ``wanted`` (the source's) that the root layer ``layer`` lacks."""
    have = stage_metadata(layer)
    out = []
    for key, value in wanted.items():
        if have.get(key) == value:
            continue
        if key not in have:
            said = "unset"
        elif not layer.pseudoRoot.HasInfo(key) and key != "defaultPrim":
            said = f"{have[key]} (USD's fallback)"
        else:
            said = str(have[key])
        out.append(f"{key} is {said}, the source's is {value}")
    return out


def write_wrapper(bake: str, output: str | None = None, source: str | None = None,
                  preview: bool = False, force: bool = False) -> Wrapper:
    """Write the wrapper stage that shows ``bake`` over ``source``.

    Parameters
    ----------
    bake : str
        A bake layer written by ``usdrad bake``.
    output : str, optional
        The wrapper to write (default :func:`default_output`); ``.usda``, ``.usdc``, ``.usd``.
    source : str, optional
        The stage it was baked from (default: the one the bake records).
    preview : bool
        Select the bake's ``usdradPreview`` variant (``radiosity``) in the wrapper; the bake
        must have been made with ``--preview``.
    force : bool
        Compose over a ``source`` that is not the one the bake records (another path and
        other bytes); refused otherwise.

    Returns
    -------
    Wrapper

    Raises
    ------
    UsdradError
        One line naming the file: the bake is missing or not a bake layer, the source is
        missing or broken, or not the bake's (unless ``force``), the output is not USD,
        would overwrite a file the bake or the source reads or cannot be written, or
        ``preview`` is asked of a bake without the variant.
    """
    bake, output = path_arg(bake, "bake"), path_arg(output, "output", optional=True)
    source = path_arg(source, "source", optional=True)
    bake_layer = open_layer(bake, fresh=True)
    settings = _bake_settings(bake_layer)
    if not settings:
        raise UsdradError("not a usdrad bake layer (no customLayerData 'usdrad'); compose "
                          "takes the layer usdrad bake wrote", file=bake)
    if source is None:
        source = settings.get("source")
        if not source:
            raise UsdradError("the bake does not name its source stage; pass it", file=bake)
        if not os.path.exists(source):
            raise UsdradError(f"the source stage {source} does not exist; pass it", file=bake)
    else:
        _check_source(bake, source, settings, force)
    open_stage(source)   # one clear line for a missing or broken source
    output = check_output(output or default_output(bake), bake, source)
    inputs = stage_inputs(source)
    inputs.add(stage_inputs(bake))
    inputs.check(output, "the wrapper")
    roots = preview_roots(bake_layer)
    if preview and not roots:
        raise UsdradError("the bake has no preview variant: bake it with --preview", file=bake)
    metadata = _metadata_of(source)
    layer = Sdf.Layer.CreateAnonymous("wrapper" + os.path.splitext(output)[1])
    subs = [_relative(bake, output), _relative(source, output)]
    layer.subLayerPaths = subs
    root = layer.pseudoRoot
    for key, value in metadata.items():
        if key == "defaultPrim":
            layer.defaultPrim = value
        else:
            root.SetInfo(key, value)
    layer.documentation = (f"The bake {subs[0]} over its source {subs[1]}, with the source's "
                           "stage metadata; written by usdrad compose")
    layer.customLayerData = {WRAPPER_KEY: {"bake": subs[0], "source": subs[1],
                                           "preview": bool(preview), "version": VERSION}}
    if preview:
        for path in roots:
            Sdf.CreatePrimInLayer(layer, path).variantSelections[VARIANT_SET] = VARIANT_ON

    def check(tmp: str) -> None:
        found = read_wrapper(tmp)
        if found is None or os.path.abspath(found.bake) != os.path.abspath(bake):
            raise UsdradError("the written wrapper does not resolve its bake layer", file=output)

    export_atomically(layer, output, check)
    out = read_wrapper(output)
    if settings.get("sourceHash") and file_hash(source) != settings["sourceHash"]:
        out.warnings.append(f"{source}: the source changed since the bake (SHA-256 differs); "
                            "the bake's topology may not fit it: re-bake")
    return out


def _check_source(bake: str, source: str, settings: dict, force: bool) -> None:
    """Refuse a ``source`` that is another file than the one the bake records, with other
    bytes: the bake's prims and topology would be laid over a stage they do not fit."""
    recorded, digest = settings.get("source"), settings.get("sourceHash")
    if force or not recorded or not os.path.isfile(source):
        return
    same_path = os.path.exists(recorded) and os.path.samefile(recorded, source)
    if same_path or not digest or file_hash(source) == digest:
        return
    raise UsdradError(f"{source} is not the stage this bake was made from (it records "
                      f"{recorded}, and the bytes differ: SHA-256); compose --force lays it "
                      "over anyway", file=bake)


def _resolve(path: str, asset: str) -> str:
    """An asset path of the layer at ``path``, as a file path."""
    return os.path.abspath(asset if os.path.isabs(asset)
                           else os.path.join(os.path.dirname(os.path.abspath(path)), asset))


def _metadata_of(path: str) -> dict:
    """:func:`stage_metadata` of the file at ``path``, or {} when it cannot be read."""
    try:
        return stage_metadata(Sdf.Layer.OpenAsAnonymous(path, True)) if os.path.isfile(path) \
            else {}
    except Tf.ErrorException:
        return {}


def read_wrapper(path: str) -> Wrapper | None:
    """The wrapper at ``path``, or None when ``path`` is not one (a bake layer itself, or a
    stage none of whose sublayers is a bake).

    A wrapper's bake is its first sublayer that is a usdrad bake layer; its source is the
    sublayer after it, else the source the bake records. Only layer metadata is read, but
    for the wrapper's own prim specs (the preview selection).

    Raises
    ------
    UsdradError
        When ``path`` is missing or not USD.
    """
    head = open_layer(path, metadata_only=True)
    if _bake_settings(head):
        return None
    subs = list(head.subLayerPaths)
    mark = head.customLayerData.get(WRAPPER_KEY)
    named = [_resolve(path, str(mark["bake"]))] if mark and mark.get("bake") else []
    # a wrapper written by hand: a missing sublayer named as usdrad names its bakes
    named += [_resolve(path, a) for a in subs if ".radiosity." in os.path.basename(a)]
    for bake in named:
        if not os.path.isfile(bake):
            raise UsdradError(f"the wrapper's bake layer {bake} does not exist (deleted or "
                              "moved); bake again, or compose the bake where it is now",
                              file=path)
    for i, asset in enumerate(subs):
        sub = _resolve(path, asset)
        try:
            settings = _bake_settings(Sdf.Layer.OpenAsAnonymous(sub, True)) \
                if os.path.isfile(sub) else {}
        except Tf.ErrorException:
            settings = {}
        if not settings:
            continue
        source = _resolve(path, subs[i + 1]) if i + 1 < len(subs) else \
            os.path.abspath(str(settings.get("source", "")))
        wanted = _metadata_of(source)
        full = Sdf.Layer.OpenAsAnonymous(path)
        preview = any(spec.variantSelections.get(VARIANT_SET) == VARIANT_ON
                      for spec in full.rootPrims)
        return Wrapper(os.path.abspath(path), sub, source, preview, stage_metadata(head),
                       _missing(head, wanted) if wanted else [])
    return None
