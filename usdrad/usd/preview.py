"""``--preview``: a variant set in the bake layer that shows the bake in any Hydra viewer.

The root prim of every baked hierarchy gets a variant set ``usdradPreview`` with variants
``off`` (selected: the bake layer changes no look) and ``radiosity``. The ``radiosity``
variant defines ``<root>/UsdradPreview/Radiosity``, a UsdPreviewSurface with black diffuse
and black specular whose ``emissiveColor`` reads the primvar ``usdradRadiance`` through a
``UsdPrimvarReader_float3``, and binds it to exactly the baked meshes.

Units. ``emissiveColor`` is emitted *radiance* (what a camera pixel shows), while
``primvars:radiosity`` is radiosity ``B`` (exitance, W/m^2 in the scene's units). A
Lambertian surface of radiosity ``B`` has radiance ``L = B / pi`` in every direction, so the
variant authors ``primvars:usdradRadiance = primvars:radiosity / pi`` (same interpolation)
and the viewer, with no lights needed, draws the baked image a path tracer would.

Binding. The scene usually binds materials directly on its meshes, and a variant opinion is
weaker than any local opinion of the same layer stack, so a direct binding authored in the
variant would lose. The variant instead applies a collection ``usdradPreview`` (the baked
meshes) to the root and binds the material to it with ``bindMaterialAs =
strongerThanDescendants``: an ancestor's stronger binding wins over the meshes' own and
their GeomSubsets' bindings, for every material purpose. Switching the variant back to
``off`` removes the material, the collection, the binding and the primvar together.
"""

from __future__ import annotations

import numpy as np
from pxr import Gf, Sdf, Usd, UsdGeom, UsdShade, Vt

VARIANT_SET = "usdradPreview"
VARIANT_OFF = "off"
VARIANT_ON = "radiosity"
#: Primvar the preview material reads (radiance, B / pi).
RADIANCE_PRIMVAR = "usdradRadiance"
COLLECTION = "usdradPreview"
MATERIAL_SCOPE = "UsdradPreview"


def _roots(paths: list[str]) -> dict[str, list[str]]:
    """Baked mesh paths grouped by their top-level ancestor."""
    groups: dict[str, list[str]] = {}
    for p in paths:
        root = str(Sdf.Path(p).GetPrefixes()[0])
        groups.setdefault(root, []).append(p)
    return groups


def _material(stage, path: str):
    """The emissive-only UsdPreviewSurface reading :data:`RADIANCE_PRIMVAR`."""
    mat = UsdShade.Material.Define(stage, path)
    surf = UsdShade.Shader.Define(stage, path + "/Surface")
    surf.CreateIdAttr("UsdPreviewSurface")
    black = Gf.Vec3f(0.0, 0.0, 0.0)
    surf.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).Set(black)
    # specular workflow with black specular: no highlight from scene lights on top of the bake
    surf.CreateInput("useSpecularWorkflow", Sdf.ValueTypeNames.Int).Set(1)
    surf.CreateInput("specularColor", Sdf.ValueTypeNames.Color3f).Set(black)
    surf.CreateInput("roughness", Sdf.ValueTypeNames.Float).Set(1.0)
    reader = UsdShade.Shader.Define(stage, path + "/Radiance")
    reader.CreateIdAttr("UsdPrimvarReader_float3")
    reader.CreateInput("varname", Sdf.ValueTypeNames.String).Set(RADIANCE_PRIMVAR)
    reader.CreateInput("fallback", Sdf.ValueTypeNames.Float3).Set(Gf.Vec3f(0.0, 0.0, 0.0))
    result = reader.CreateOutput("result", Sdf.ValueTypeNames.Float3)
    surf.CreateInput("emissiveColor", Sdf.ValueTypeNames.Color3f).ConnectToSource(result)
    mat.CreateSurfaceOutput().ConnectToSource(
        surf.CreateOutput("surface", Sdf.ValueTypeNames.Token))
    return mat


def _radiance(stage, path: str) -> None:
    """Author ``primvars:usdradRadiance = primvars:radiosity / pi`` on one baked mesh."""
    api = UsdGeom.PrimvarsAPI(stage.GetPrimAtPath(path))
    rad = api.GetPrimvar("radiosity")
    values = np.asarray(rad.Get(), dtype=np.float64).reshape(-1, 3) / np.pi
    pv = api.CreatePrimvar(RADIANCE_PRIMVAR, Sdf.ValueTypeNames.Color3fArray,
                           rad.GetInterpolation())
    pv.Set(Vt.Vec3fArray.FromNumpy(values.astype(np.float32)))


def author_preview(stage, bake_layer, written: list[str]) -> list[str]:
    """Add the ``usdradPreview`` variant set over the baked meshes ``written``.

    Parameters
    ----------
    stage : Usd.Stage
        The stage ``[bake_layer, source]`` with ``bake_layer`` as its edit target.
    bake_layer : Sdf.Layer
        The bake layer (receives the variant set).
    written : list of str
        Paths of the baked meshes (each carries ``primvars:radiosity``).

    Returns
    -------
    list of str
        The prims that carry the variant set.
    """
    stage.SetEditTarget(Usd.EditTarget(bake_layer))
    roots = []
    for root, meshes in sorted(_roots(written).items()):
        prim = stage.GetPrimAtPath(root)
        vset = prim.GetVariantSets().AddVariantSet(VARIANT_SET)
        vset.AddVariant(VARIANT_OFF)
        vset.AddVariant(VARIANT_ON)
        vset.SetVariantSelection(VARIANT_ON)
        with vset.GetVariantEditContext():
            mat = _material(stage, f"{root}/{MATERIAL_SCOPE}/Radiosity")
            coll = Usd.CollectionAPI.Apply(prim, COLLECTION)
            coll.CreateExpansionRuleAttr(Usd.Tokens.expandPrims)
            coll.CreateIncludesRel().SetTargets(meshes)
            UsdShade.MaterialBindingAPI.Apply(prim).Bind(
                coll, mat, COLLECTION, UsdShade.Tokens.strongerThanDescendants)
            for path in meshes:
                _radiance(stage, path)
        vset.SetVariantSelection(VARIANT_OFF)
        roots.append(root)
    return roots
