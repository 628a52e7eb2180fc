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

Exactly B / pi. Emission must be all a reader adds: the surface is black diffuse, black
specular in the specular workflow, ``ior = 1`` (no Fresnel reflection: Blender turns a black
``specularColor`` into a black specular *tint* and keeps the IOR, and an IOR of 1.5 made its
Cycles pictures 1.4-1.9 % too bright), ``metallic = 0``, ``clearcoat = 0``, ``opacity = 1``.
For viewers that only show colour attributes the variant also authors
``primvars:displayColor`` = radiance: per face corner (``faceVarying``) for a uniform bake,
because a per-face colour is not a colour attribute in Blender, the field's own
interpolation otherwise. A mesh whose source authors its own ``displayColor`` keeps it (a
variant opinion is weaker than the source's local one) and gets a warning; its preview
material still shows the bake.

Textures. When baked meshes carry ``primvars:irradiance`` (a bake of textured materials) and
their material's diffuse colour is a texture, a third variant ``textured`` binds them a
material that multiplies the texture by the irradiance at texel resolution for MaterialX
readers and shows B / pi for the others (:mod:`usdrad.writer.textured_preview`).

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

from . import textured_preview as textured

VARIANT_SET = "usdradPreview"
VARIANT_OFF = "off"
VARIANT_ON = "radiosity"
#: Offered when baked meshes carry ``primvars:irradiance`` (:mod:`.textured_preview`).
VARIANT_TEXTURED = "textured"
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


#: UsdPreviewSurface inputs of the preview material (beside ``emissiveColor``): emission is
#: all a reader adds (no diffuse, no specular lobe, no Fresnel at ior 1, opaque).
SURFACE_INPUTS = {
    "diffuseColor": (Sdf.ValueTypeNames.Color3f, Gf.Vec3f(0.0, 0.0, 0.0)),
    "useSpecularWorkflow": (Sdf.ValueTypeNames.Int, 1),
    "specularColor": (Sdf.ValueTypeNames.Color3f, Gf.Vec3f(0.0, 0.0, 0.0)),
    "metallic": (Sdf.ValueTypeNames.Float, 0.0),
    "roughness": (Sdf.ValueTypeNames.Float, 1.0),
    "ior": (Sdf.ValueTypeNames.Float, 1.0),
    "clearcoat": (Sdf.ValueTypeNames.Float, 0.0),
    "opacity": (Sdf.ValueTypeNames.Float, 1.0),
}


def _emission_surface(stage, mat) -> None:
    """The universal surface of ``mat``: the emission-only UsdPreviewSurface reading
    :data:`RADIANCE_PRIMVAR`."""
    path = str(mat.GetPath())
    surf = UsdShade.Shader.Define(stage, path + "/Surface")
    surf.CreateIdAttr("UsdPreviewSurface")
    for name, (type_name, value) in SURFACE_INPUTS.items():
        surf.CreateInput(name, type_name).Set(value)
    reader = UsdShade.Shader.Define(stage, path + "/Radiance")
    reader.CreateIdAttr("UsdPrimvarReader_float3")
    reader.CreateInput("varname", Sdf.ValueTypeNames.String).Set(RADIANCE_PRIMVAR)
    reader.CreateInput("fallback", Sdf.ValueTypeNames.Float3).Set(Gf.Vec3f(0.0, 0.0, 0.0))
    result = reader.CreateOutput("result", Sdf.ValueTypeNames.Float3)
    surf.CreateInput("emissiveColor", Sdf.ValueTypeNames.Color3f).ConnectToSource(result)
    mat.CreateSurfaceOutput().ConnectToSource(
        surf.CreateOutput("surface", Sdf.ValueTypeNames.Token))


def _material(stage, path: str):
    """The emissive-only preview material (B / pi)."""
    mat = UsdShade.Material.Define(stage, path)
    _emission_surface(stage, mat)
    return mat


def _textured_material(stage, path: str, tex: textured.DiffuseTexture):
    """B / pi for every reader, and the irradiance x texture form for MaterialX readers."""
    mat = UsdShade.Material.Define(stage, path)
    _emission_surface(stage, mat)
    textured.author_mtlx_surface(stage, mat, tex, SURFACE_INPUTS)
    return mat


def _bind(stage, prim, name: str, mat, meshes: list[str]) -> None:
    """Bind ``mat`` to ``meshes`` through the collection ``name`` on the root ``prim``,
    stronger than the meshes' own bindings."""
    coll = Usd.CollectionAPI.Apply(prim, name)
    coll.CreateExpansionRuleAttr(Usd.Tokens.expandPrims)
    coll.CreateIncludesRel().SetTargets(meshes)
    UsdShade.MaterialBindingAPI.Apply(prim).Bind(
        coll, mat, name, UsdShade.Tokens.strongerThanDescendants)


def _radiance(stage, path: str, display_color: bool) -> None:
    """Author ``primvars:usdradRadiance = primvars:radiosity / pi`` on one baked mesh, and
    ``primvars:displayColor`` of the same radiance (per face corner for a uniform field)."""
    prim = stage.GetPrimAtPath(path)
    api = UsdGeom.PrimvarsAPI(prim)
    rad = api.GetPrimvar("radiosity")
    interp = rad.GetInterpolation()
    values = (np.asarray(rad.Get(), dtype=np.float64).reshape(-1, 3) / np.pi).astype(np.float32)
    pv = api.CreatePrimvar(RADIANCE_PRIMVAR, Sdf.ValueTypeNames.Color3fArray, interp)
    pv.Set(Vt.Vec3fArray.FromNumpy(values))
    if not display_color:
        return
    if interp == UsdGeom.Tokens.uniform:
        counts = np.asarray(UsdGeom.Mesh(prim).GetFaceVertexCountsAttr().Get(), np.int64)
        values, interp = np.repeat(values, counts, axis=0), UsdGeom.Tokens.faceVarying
    dc = api.CreatePrimvar("displayColor", Sdf.ValueTypeNames.Color3fArray, interp)
    dc.Set(Vt.Vec3fArray.FromNumpy(np.ascontiguousarray(values)))


def _textured_groups(stage, meshes: list[str]) -> dict:
    """Meshes that carry irradiance and a textured diffuse colour, by texture."""
    groups: dict = {}
    for path in meshes:
        prim = stage.GetPrimAtPath(path)
        if textured.has_irradiance(prim):
            tex = textured.diffuse_texture(prim)
            if tex is not None:
                groups.setdefault(tex, []).append(path)
    return groups


def _author_variant(stage, prim, root: str, meshes: list[str], own_colour: list[str],
                    groups: dict) -> None:
    """One variant's opinions (inside its edit context): the B / pi material bound to the
    meshes outside ``groups``, one textured material per group of ``groups``, and the
    radiance primvars."""
    grouped = {p for g in groups.values() for p in g}
    plain = [p for p in meshes if p not in grouped]
    if plain:
        _bind(stage, prim, COLLECTION, _material(stage, f"{root}/{MATERIAL_SCOPE}/Radiosity"),
              plain)
    for k, (tex, paths) in enumerate(sorted(groups.items(), key=lambda g: g[1])):
        name = f"Textured{k}"
        _bind(stage, prim, f"{COLLECTION}{name}",
              _textured_material(stage, f"{root}/{MATERIAL_SCOPE}/{name}", tex), paths)
    for path in meshes:
        _radiance(stage, path, display_color=path not in own_colour)
        if textured.has_irradiance(stage.GetPrimAtPath(path)):
            textured.author_irradiance(stage.GetPrimAtPath(path))


def author_preview(stage, bake_layer, written: list[str],
                   warnings: list[str] | None = None) -> list[str]:
    """Add the ``usdradPreview`` variant set over the baked meshes ``written``.

    Parameters
    ----------
    stage : Usd.Stage
        The stage ``[bake_layer, source]`` with ``bake_layer`` as its edit target.
    bake_layer : Sdf.Layer
        The bake layer (receives the variant set).
    written : list of str
        Paths of the baked meshes (each carries ``primvars:radiosity``; those that also
        carry ``primvars:irradiance`` get the ``textured`` variant).
    warnings : list of str, optional
        Receives one line for meshes whose source authors ``primvars:displayColor``.

    Returns
    -------
    list of str
        The prims that carry the variant set.
    """
    stage.SetEditTarget(Usd.EditTarget(bake_layer))
    source = stage.GetRootLayer().identifier
    roots = []
    for root, meshes in sorted(_roots(written).items()):
        prim = stage.GetPrimAtPath(root)
        # decided before the variant exists: a local displayColor would beat the variant's
        own_colour = [p for p in meshes if UsdGeom.PrimvarsAPI(stage.GetPrimAtPath(p))
                      .GetPrimvar("displayColor").HasAuthoredValue()]
        groups = _textured_groups(stage, meshes)
        vset = prim.GetVariantSets().AddVariantSet(VARIANT_SET)
        vset.AddVariant(VARIANT_OFF)
        for variant, variant_groups in ((VARIANT_ON, {}), (VARIANT_TEXTURED, groups)):
            if variant == VARIANT_TEXTURED and not groups:
                continue
            vset.AddVariant(variant)
            vset.SetVariantSelection(variant)
            with vset.GetVariantEditContext():
                _author_variant(stage, prim, root, meshes, own_colour, variant_groups)
        vset.SetVariantSelection(VARIANT_OFF)
        roots.append(root)
        if own_colour and warnings is not None:
            more = f" (and {len(own_colour) - 1} more meshes)" if len(own_colour) > 1 else ""
            warnings.append(f"{source}:{own_colour[0]}: the source authors "
                            f"primvars:displayColor, which the preview variant cannot override"
                            f"{more}; its preview material still shows the bake")
    return roots
