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
    stage = Usd.Stage.Open(root)
    ctx = UsdValidation.ValidationContext(
        UsdValidation.ValidationRegistry().GetOrLoadAllValidators())
    errors = []
    for e in ctx.Validate(stage):
        if e.GetType() == UsdValidation.ValidationErrorType.Error:
            sites = ", ".join(str(s.GetPrim().GetPath()) for s in e.GetSites() if s.GetPrim())
            errors.append(f"{e.GetName()}: {e.GetMessage()} {sites}".strip())
    return errors
