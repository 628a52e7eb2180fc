"""UsdValidation of a bake composed over its source."""

from __future__ import annotations

import os

from pxr import Sdf, Usd, UsdValidation


def validate(output: str, source: str) -> list[str]:
    """UsdValidation errors (one line each) on ``subLayers = [output, source]``."""
    root = Sdf.Layer.CreateAnonymous("compose.usda")
    root.subLayerPaths = [os.path.abspath(output), os.path.abspath(source)]
    bake_layer = Sdf.Layer.FindOrOpen(output)
    for key in ("upAxis", "metersPerUnit"):
        if bake_layer.pseudoRoot.HasInfo(key):
            root.pseudoRoot.SetInfo(key, bake_layer.pseudoRoot.GetInfo(key))
    if bake_layer.defaultPrim:
        root.defaultPrim = bake_layer.defaultPrim
    names = {root.identifier: "the bake composed over its source",
             os.path.abspath(output): "the bake", output: "the bake"}
    return stage_errors(Usd.Stage.Open(root), names)


def source_errors(source: str) -> list[str]:
    """UsdValidation errors of the input stage on its own (one line each)."""
    return stage_errors(Usd.Stage.Open(source))


def stage_errors(stage, names: dict | None = None) -> list[str]:
    """UsdValidation errors of a stage, one line each; ``names`` replaces layer identifiers
    in the messages (the anonymous composition root, a temporary file) with what they are."""
    ctx = UsdValidation.ValidationContext(
        UsdValidation.ValidationRegistry().GetOrLoadAllValidators())
    errors = []
    for e in ctx.Validate(stage):
        if e.GetType() == UsdValidation.ValidationErrorType.Error:
            sites = ", ".join(str(s.GetPrim().GetPath()) for s in e.GetSites() if s.GetPrim())
            msg = f"{e.GetName()}: {e.GetMessage()} {sites}".strip()
            for ident, name in sorted((names or {}).items(), key=lambda kv: -len(kv[0])):
                msg = msg.replace(f"<{ident}>", name).replace(f"@{ident}@", name).replace(
                    ident, name)
            errors.append(msg)
    return errors
