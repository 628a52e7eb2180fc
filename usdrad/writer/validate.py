"""UsdValidation of a bake composed over its source, and of the source on its own.

Both stages compose the ``.mtlx`` documents they reference (:mod:`usdrad.usd.mtlx`), as the
bake read them. Real assets often fail validation before usdrad touches them (a ``UsdPrimvarReader``'s
``inputs:varname`` authored as a token, a ``float3`` colour input, a binding without
``MaterialBindingAPI``). Those errors belong to the source: :func:`source_errors` finds them
before a single ray is traced, and the bake is refused only for the errors its layer
*introduces* (:func:`introduced`), i.e. errors of ``[bake, source]`` that ``[source]`` alone
does not have.
"""

from __future__ import annotations

import os
import re
from collections import Counter

from pxr import Sdf, Usd, UsdValidation

from ..usd import mtlx

_NO_FORMAT = re.compile(r"Could not (?:open asset|load sublayer) @(?P<file>[^@]+)@ .*?"
                        r"Cannot determine file format for @", re.S)


def _errors(stage) -> list[str]:
    """UsdValidation errors, one line each, less what usd-core's missing plugins alone cause
    (usdrad.usd.stage reports those): arcs to existing files of a format it cannot read, and
    MaterialX node ids its shader registry lacks on the prims composed from .mtlx files."""
    ctx = UsdValidation.ValidationContext(
        UsdValidation.ValidationRegistry().GetOrLoadAllValidators())
    composed = tuple(p + "/" for p, _ in mtlx.read_arcs(stage))
    errors = []
    for e in ctx.Validate(stage):
        if e.GetType() == UsdValidation.ValidationErrorType.Error:
            prims = [str(s.GetPrim().GetPath()) for s in e.GetSites() if s.GetPrim()]
            msg = e.GetMessage()
            m = _NO_FORMAT.search(msg)
            if m and os.path.isfile(m.group("file")):
                continue
            named = re.search(r"shader prim <(/[^>]*)>", msg)
            if e.GetName() == "MissingShaderIdInRegistry" and composed and named and \
                    named.group(1).startswith(composed):
                continue
            errors.append(f"{e.GetName()}: {msg} {', '.join(prims)}".strip())
    return errors


def _wrapper(layers: list[str], meta_from) -> Usd.Stage:
    """An anonymous root sublayering ``layers`` (strongest first), with the stage metadata
    of ``meta_from`` (a root layer's metadata is not inherited through sublayers)."""
    root = Sdf.Layer.CreateAnonymous("compose.usda")
    root.subLayerPaths = [os.path.abspath(p) for p in layers]
    for key in ("upAxis", "metersPerUnit"):
        if meta_from.pseudoRoot.HasInfo(key):
            root.pseudoRoot.SetInfo(key, meta_from.pseudoRoot.GetInfo(key))
    if meta_from.defaultPrim:
        root.defaultPrim = meta_from.defaultPrim
    stage = Usd.Stage.Open(root, Usd.Stage.LoadAll)
    mtlx.compose(stage)     # the materials of .mtlx references, as the bake read them
    return stage


def validate(output: str, source: str) -> list[str]:
    """UsdValidation errors (one line each) on ``subLayers = [output, source]``."""
    return _errors(_wrapper([output, source], Sdf.Layer.FindOrOpen(output)))


def source_errors(source: str) -> list[str]:
    """UsdValidation errors of the source alone, seen the way :func:`validate` sees the
    composed result (through the same kind of wrapper, with the source's own metadata, which
    the bake layer copies)."""
    return _errors(_wrapper([source], Sdf.Layer.FindOrOpen(source)))


def readable(error: str, name: str) -> str:
    """An error line for people: the anonymous wrapper's identifier replaced by ``name``
    (the source, or what the composed stage is)."""
    return re.sub(r"anon:0x[0-9a-fA-F]+:compose\.usda", name, error)


def _key(error: str) -> str:
    """An error with the names of anonymous and temporary layers taken out, so that the same
    problem seen through two wrappers compares equal."""
    key = re.sub(r"anon:0x[0-9a-fA-F]+:[^\s'\"@>]*", "anon", error)
    return re.sub(r"[^\s'\"@]*\.radiosity[^\s'\"@]*|[^\s'\"@/]*/\.[^\s'\"@]*\.usd[ac]?", "LAYER", key)


def introduced(composed: list[str], source: list[str]) -> list[str]:
    """The errors of ``composed`` that ``source`` does not have (as a multiset: an error the
    source has once and the composed stage twice is one new error)."""
    have = Counter(_key(e) for e in source)
    out = []
    for e in composed:
        k = _key(e)
        if have[k] > 0:
            have[k] -= 1
        else:
            out.append(e)
    return out


def error_prim(error: str) -> str | None:
    """The prim an error line names (its last site), if any."""
    m = re.search(r"(/[^\s,]*)$", error)
    return m.group(1) if m else None


def pre_existing_warning(source: str, errors: list[str]) -> str:
    """The one warning line for a source's own validation errors (count, first error)."""
    n = len(errors)
    return (f"{source}: {n} UsdValidation error{'s' if n != 1 else ''} pre-existing in "
            f"{source} (first: {readable(errors[0], source)}); the bake is checked only for "
            "errors its layer adds")
