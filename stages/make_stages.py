"""Write the bundled stages. Run from anywhere: ``python stages/make_stages.py``.

* ``cornell_box.usda`` - the Cornell box (``shared/reference/cornell_box.json`` data, copied
  into ``cornell_box.json`` here), lit by its emissive light quad, with the classic camera.
* ``cornell_box_rectlight.usda`` - the same box lit by a UsdLux RectLight of equal radiance.
* ``furnace.usda`` - a closed cube, uniform albedo 0.75 and emission E = 1: B = 4 everywhere.
* ``shadow_edge.usda`` - a square occluder over a floor under a small area light.
* ``instanced.usda`` - transforms, instanceable references, per-face material subsets, an
  n-gon, a left-handed mesh, a DiskLight and a SphereLight.
"""

from __future__ import annotations

import json
import math
import os

from pxr import Gf, Sdf, Usd, UsdGeom, UsdLux, UsdShade, Vt

HERE = os.path.dirname(os.path.abspath(__file__))


def _typed_parents(stage, path, schema):
    """Define the untyped ancestors of ``path`` below the root as ``schema`` (Xform, Scope).

    ``Define`` makes missing ancestors typeless ``def``s, and importers (Blender) drop the
    parenting, unit and up-axis conversion of children under a typeless prim."""
    for parent in Sdf.Path(path).GetParentPath().GetPrefixes():
        prim = stage.GetPrimAtPath(parent)
        if not prim or not prim.GetTypeName():
            schema.Define(stage, parent)


def _material(stage, path, diffuse, emissive=(0.0, 0.0, 0.0)):
    _typed_parents(stage, path, UsdGeom.Scope)
    mat = UsdShade.Material.Define(stage, path)
    sh = UsdShade.Shader.Define(stage, path + "/Surface")
    sh.CreateIdAttr("UsdPreviewSurface")
    sh.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).Set(Gf.Vec3f(*diffuse))
    if any(emissive):
        sh.CreateInput("emissiveColor", Sdf.ValueTypeNames.Color3f).Set(Gf.Vec3f(*emissive))
    sh.CreateInput("roughness", Sdf.ValueTypeNames.Float).Set(1.0)
    mat.CreateSurfaceOutput().ConnectToSource(sh.ConnectableAPI(), "surface")
    return mat


def _mesh(stage, path, quads, material=None):
    """A mesh of quads given as lists of 4 corner points (counter-clockwise from the front)."""
    pts, idx = [], []
    for q in quads:
        for p in q:
            idx.append(len(pts))
            pts.append(Gf.Vec3f(*p))
    _typed_parents(stage, path, UsdGeom.Xform)
    m = UsdGeom.Mesh.Define(stage, path)
    m.CreatePointsAttr(Vt.Vec3fArray(pts))
    m.CreateFaceVertexCountsAttr(Vt.IntArray([len(q) for q in quads]))
    m.CreateFaceVertexIndicesAttr(Vt.IntArray(idx))
    m.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
    lo = [min(p[i] for p in pts) for i in range(3)]
    hi = [max(p[i] for p in pts) for i in range(3)]
    m.CreateExtentAttr(Vt.Vec3fArray([Gf.Vec3f(*lo), Gf.Vec3f(*hi)]))
    if material is not None:
        UsdShade.MaterialBindingAPI.Apply(m.GetPrim()).Bind(material)
    return m


def _new_stage(name, up="Y", mpu=1.0):
    path = os.path.join(HERE, name)
    stage = Usd.Stage.CreateNew(path)
    UsdGeom.SetStageUpAxis(stage, up)
    UsdGeom.SetStageMetersPerUnit(stage, mpu)
    world = UsdGeom.Xform.Define(stage, "/World")
    stage.SetDefaultPrim(world.GetPrim())
    return stage


def _camera(stage, path, position, look_at, vfov_deg, aperture=24.0):
    cam = UsdGeom.Camera.Define(stage, path)
    cam.CreateVerticalApertureAttr(aperture)
    cam.CreateHorizontalApertureAttr(aperture)
    cam.CreateFocalLengthAttr(aperture / 2 / math.tan(math.radians(vfov_deg) / 2))
    eye, target = Gf.Vec3d(*position), Gf.Vec3d(*look_at)
    reach = (target - eye).GetLength()  # clip planes scaled to the scene, not to one unit
    cam.CreateClippingRangeAttr(Gf.Vec2f(1e-3 * reach, 1e3 * reach))
    view = Gf.Matrix4d().SetLookAt(eye, target, Gf.Vec3d(0, 1, 0))
    cam.AddTransformOp().Set(view.GetInverse())
    return cam


def cornell(rect_light: bool) -> None:
    with open(os.path.join(HERE, "cornell_box.json")) as f:
        data = json.load(f)
    name = "cornell_box_rectlight.usda" if rect_light else "cornell_box.usda"
    stage = _new_stage(name, "Y", 0.001)
    stage.GetRootLayer().documentation = (
        "Cornell box (Cornell Program of Computer Graphics data, mm, +y up), written by "
        "stages/make_stages.py" + (", lit by a RectLight" if rect_light else ""))
    mats = {}
    for key, surf in data["surfaces"].items():
        is_light = any(surf["emitted_radiance_rgb"])
        if is_light and rect_light:
            surf = dict(surf, emitted_radiance_rgb=[0, 0, 0])
        tag = tuple(surf["reflectance_rgb"]) + tuple(surf["emitted_radiance_rgb"])
        if tag not in mats:
            mname = {"light": "Light", "left_wall": "Red", "right_wall": "Green"}.get(key, "White")
            if rect_light and key == "light":
                mname = "White"
            mats[tag] = _material(stage, f"/World/Looks/{mname}", surf["reflectance_rgb"],
                                  surf["emitted_radiance_rgb"])
        prim_name = "lamp_housing" if (rect_light and key == "light") else key
        _mesh(stage, f"/World/Geom/{prim_name}", surf["quads"], mats[tag])
    if rect_light:
        light = data["surfaces"]["light"]["quads"][0]
        xs = [p[0] for p in light]
        zs = [p[2] for p in light]
        y = light[0][1]
        _typed_parents(stage, "/World/Lights/ceiling_light", UsdGeom.Xform)
        rl = UsdLux.RectLight.Define(stage, "/World/Lights/ceiling_light")
        lrad = data["surfaces"]["light"]["emitted_radiance_rgb"]
        rl.CreateWidthAttr(max(xs) - min(xs))
        rl.CreateHeightAttr(max(zs) - min(zs))
        rl.CreateIntensityAttr(lrad[0])
        rl.CreateColorAttr(Gf.Vec3f(1.0, lrad[1] / lrad[0], lrad[2] / lrad[0]))
        rl.CreateNormalizeAttr(False)
        xf = UsdGeom.Xformable(rl)
        xf.AddTranslateOp().Set(Gf.Vec3d((max(xs) + min(xs)) / 2, y - 0.01, (max(zs) + min(zs)) / 2))
        xf.AddRotateXOp().Set(-90.0)  # local -Z (the emitting side) to world -Y
    c = data["camera"]
    _camera(stage, "/World/Camera", c["position"], c["look_at"], c["vertical_fov_deg"])
    stage.GetRootLayer().Save()


def furnace() -> None:
    stage = _new_stage("furnace.usda", "Y", 1.0)
    stage.GetRootLayer().documentation = (
        "White furnace: a closed unit cube, albedo 0.75, emitted radiance 1/pi (E = 1), so "
        "B = E / (1 - rho) = 4 everywhere. Written by stages/make_stages.py")
    mat = _material(stage, "/World/Looks/Furnace", (0.75, 0.75, 0.75), (1 / math.pi,) * 3)
    p = [(x, y, z) for z in (0, 1) for y in (0, 1) for x in (0, 1)]
    # faces listed counter-clockwise as seen from inside the cube (inward normals)
    faces = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    _mesh(stage, "/World/Geom/box", [[p[i] for i in f] for f in faces], mat)
    _camera(stage, "/World/Camera", (0.5, 0.5, 0.05), (0.5, 0.5, 1.0), 90.0)
    stage.GetRootLayer().Save()


def shadow_edge() -> None:
    stage = _new_stage("shadow_edge.usda", "Y", 1.0)
    stage.GetRootLayer().documentation = (
        "Shadow boundary: a 0.6 m square occluder 0.5 m over a 2 m floor, lit by a 0.1 m "
        "emissive square 2 m up (penumbra about 3 cm wide). Written by stages/make_stages.py")
    white = _material(stage, "/World/Looks/White", (0.7, 0.7, 0.7))
    grey = _material(stage, "/World/Looks/Grey", (0.5, 0.5, 0.5))
    lamp = _material(stage, "/World/Looks/Lamp", (0.0, 0.0, 0.0), (50.0, 50.0, 50.0))
    _mesh(stage, "/World/Geom/floor", [[(-1, 0, 1), (1, 0, 1), (1, 0, -1), (-1, 0, -1)]], white)
    s = 0.3
    _mesh(stage, "/World/Geom/occluder", [
        [(-s, 0.5, s), (s, 0.5, s), (s, 0.5, -s), (-s, 0.5, -s)],       # top, facing up
        [(-s, 0.5, -s), (s, 0.5, -s), (s, 0.5, s), (-s, 0.5, s)],       # bottom, facing down
    ], grey)
    h = 0.05
    _mesh(stage, "/World/Geom/lamp", [[(-h, 2, -h), (h, 2, -h), (h, 2, h), (-h, 2, h)]], lamp)
    _camera(stage, "/World/Camera", (0, 3.2, 2.2), (0, 0, 0), 40.0)
    stage.GetRootLayer().Save()


def instanced() -> None:
    stage = _new_stage("instanced.usda", "Z", 1.0)
    stage.GetRootLayer().documentation = (
        "Pipeline features: transforms, instanceable references to one asset, per-face "
        "material GeomSubsets, an n-gon, a left-handed mesh, Disk and Sphere lights. Written by "
        "stages/make_stages.py")
    white = _material(stage, "/World/Looks/White", (0.75, 0.75, 0.75))
    red = _material(stage, "/World/Looks/Red", (0.7, 0.1, 0.1))
    blue = _material(stage, "/World/Looks/Blue", (0.1, 0.2, 0.7))
    _mesh(stage, "/World/Geom/ground", [[(-3, -3, 0), (3, -3, 0), (3, 3, 0), (-3, 3, 0)]], white)
    # hexagonal pad, one 6-gon
    hexagon = [(1.5 + 0.6 * math.cos(a), -1.5 + 0.6 * math.sin(a), 0.01)
               for a in (k * math.pi / 3 for k in range(6))]
    _mesh(stage, "/World/Geom/pad", [hexagon], white)
    # a wall authored left-handed: clockwise winding, front still facing +x
    wall = _mesh(stage, "/World/Geom/wall", [[(-2.5, -2, 0), (-2.5, -2, 1.5), (-2.5, 2, 1.5),
                                              (-2.5, 2, 0)]], white)
    wall.CreateOrientationAttr(UsdGeom.Tokens.leftHanded)
    # the asset: a unit crate with red sides and a blue top/bottom, bound per face
    _typed_parents(stage, "/Prototypes/Crate", UsdGeom.Scope)
    UsdGeom.Xform.Define(stage, "/Prototypes/Crate")
    p = [(x - 0.5, y - 0.5, z) for z in (0, 1) for y in (0, 1) for x in (0, 1)]
    faces = [(0, 2, 3, 1), (4, 5, 7, 6), (0, 1, 5, 4), (2, 6, 7, 3), (0, 4, 6, 2), (1, 3, 7, 5)]
    crate = _mesh(stage, "/Prototypes/Crate/box", [[p[i] for i in f] for f in faces])
    api = UsdShade.MaterialBindingAPI.Apply(crate.GetPrim())
    api.Bind(red)
    sides = api.CreateMaterialBindSubset("caps", Vt.IntArray([0, 1]), UsdGeom.Tokens.face)
    UsdShade.MaterialBindingAPI.Apply(sides.GetPrim()).Bind(blue)
    stage.GetPrimAtPath("/Prototypes").SetSpecifier(Sdf.SpecifierClass)
    for i, (pos, rot, scale) in enumerate([((0, 0, 0), 0, 1.0), ((1.2, 0.8, 0), 30, 0.6),
                                           ((-1.0, 1.2, 0), 60, 0.8)]):
        _typed_parents(stage, f"/World/Crates/crate_{i}", UsdGeom.Xform)
        inst = UsdGeom.Xform.Define(stage, f"/World/Crates/crate_{i}")
        inst.GetPrim().GetReferences().AddInternalReference("/Prototypes/Crate")
        inst.GetPrim().SetInstanceable(True)
        inst.AddTranslateOp().Set(Gf.Vec3d(*pos))
        inst.AddRotateZOp().Set(float(rot))
        inst.AddScaleOp().Set(Gf.Vec3f(scale, scale, scale))
    _typed_parents(stage, "/World/Lights/key", UsdGeom.Xform)
    disk = UsdLux.DiskLight.Define(stage, "/World/Lights/key")
    disk.CreateRadiusAttr(0.4)
    disk.CreateIntensityAttr(30.0)
    disk.CreateColorAttr(Gf.Vec3f(1.0, 0.95, 0.85))
    UsdGeom.Xformable(disk).AddTranslateOp().Set(Gf.Vec3d(0.5, -0.5, 3.0))  # -Z faces down
    sph = UsdLux.SphereLight.Define(stage, "/World/Lights/fill")
    sph.CreateRadiusAttr(0.15)
    sph.CreateIntensityAttr(40.0)
    sph.CreateEnableColorTemperatureAttr(True)
    sph.CreateColorTemperatureAttr(4000.0)
    UsdGeom.Xformable(sph).AddTranslateOp().Set(Gf.Vec3d(-1.5, -1.5, 1.2))
    cam = _camera(stage, "/World/Camera", (4.5, -4.5, 3.5), (0, 0, 0.3), 45.0)
    cam.GetPrim().GetAttribute("xformOp:transform").Set(
        Gf.Matrix4d().SetLookAt(Gf.Vec3d(4.5, -4.5, 3.5), Gf.Vec3d(0, 0, 0.3),
                                Gf.Vec3d(0, 0, 1)).GetInverse())
    stage.GetRootLayer().Save()


# ---------------------------------------------------------------- stability suite (issue 3)

def _box_faces(lo, hi, inward=True):
    """The six faces of an axis-aligned box, in the order -x, +x, -y, +y, -z, +z, wound
    counter-clockwise seen from inside (normals inward) or from outside."""
    (x0, y0, z0), (x1, y1, z1) = lo, hi
    faces = {
        "-x": [(x0, y0, z0), (x0, y0, z1), (x0, y1, z1), (x0, y1, z0)],
        "+x": [(x1, y0, z0), (x1, y1, z0), (x1, y1, z1), (x1, y0, z1)],
        "-y": [(x0, y0, z0), (x1, y0, z0), (x1, y0, z1), (x0, y0, z1)],
        "+y": [(x0, y1, z0), (x0, y1, z1), (x1, y1, z1), (x1, y1, z0)],
        "-z": [(x0, y0, z0), (x0, y1, z0), (x1, y1, z0), (x1, y0, z0)],
        "+z": [(x0, y0, z1), (x1, y0, z1), (x1, y1, z1), (x0, y1, z1)],
    }
    if inward:   # as listed, each face is counter-clockwise seen from outside
        faces = {k: list(reversed(v)) for k, v in faces.items()}
    return faces


def howell_box() -> None:
    """``howell_box.usda``: a closed unit cube, one mesh per face, the ceiling (+y) emitting
    E = 1 and every face its own albedo. With one element per face, classic radiosity must
    reproduce ``(I - rho F) B = E`` with Howell's closed-form configuration factors."""
    stage = _new_stage("howell_box.usda", "Y", 1.0)
    stage.GetRootLayer().documentation = (
        "Closed unit cube, inward faces, ceiling emitting E = 1 (radiance 1/pi), per-face "
        "albedo: the exact one-element radiosity follows from Howell's configuration factors "
        "(opposite 0.199825, adjacent 0.200044). Written by stages/make_stages.py")
    albedo = {"-x": (0.6, 0.2, 0.2), "+x": (0.2, 0.6, 0.2), "-y": (0.8, 0.8, 0.8),
              "+y": (0.5, 0.5, 0.5), "-z": (0.7, 0.7, 0.7), "+z": (0.4, 0.4, 0.4)}
    names = {"-x": "wall_x0", "+x": "wall_x1", "-y": "floor", "+y": "ceiling",
             "-z": "wall_z0", "+z": "wall_z1"}
    for key, quad in _box_faces((0, 0, 0), (1, 1, 1)).items():
        em = (1 / math.pi,) * 3 if key == "+y" else (0.0, 0.0, 0.0)
        mat = _material(stage, f"/World/Looks/{names[key]}", albedo[key], em)
        _mesh(stage, f"/World/Geom/{names[key]}", [quad], mat)
    _camera(stage, "/World/Camera", (0.5, 0.5, 0.98), (0.5, 0.5, 0.0), 90.0)
    stage.GetRootLayer().Save()


def furnace_high_albedo() -> None:
    """``furnace_095.usda``: the white furnace at rho = 0.95, E = 1, so B = 20 everywhere;
    paths average 20 bounces and a fixed depth of 8 would lose a third of the light."""
    stage = _new_stage("furnace_095.usda", "Y", 1.0)
    stage.GetRootLayer().documentation = (
        "White furnace at high albedo: a closed unit cube, albedo 0.95, emitted radiance 1/pi "
        "(E = 1), so B = E / (1 - rho) = 20 everywhere. Written by stages/make_stages.py")
    mat = _material(stage, "/World/Looks/Furnace", (0.95, 0.95, 0.95), (1 / math.pi,) * 3)
    _mesh(stage, "/World/Geom/box", list(_box_faces((0, 0, 0), (1, 1, 1)).values()), mat)
    _camera(stage, "/World/Camera", (0.5, 0.5, 0.05), (0.5, 0.5, 1.0), 90.0)
    stage.GetRootLayer().Save()


def concave_corner() -> None:
    """``concave_corner.usda``: a floor and a wall meeting at a right angle (the edge
    x in [0, 2], y = z = 0), lit by a 0.5 m emissive square above. The transport kernel is
    singular along the shared edge."""
    stage = _new_stage("concave_corner.usda", "Y", 1.0)
    stage.GetRootLayer().documentation = (
        "Concave corner: 2 m floor and 2 m wall sharing an edge, lit from above by a 0.5 m "
        "emissive square. Written by stages/make_stages.py")
    white = _material(stage, "/World/Looks/White", (0.7, 0.7, 0.7))
    lamp = _material(stage, "/World/Looks/Lamp", (0.0, 0.0, 0.0), (10.0, 10.0, 10.0))
    _mesh(stage, "/World/Geom/floor", [[(0, 0, 0), (0, 0, 2), (2, 0, 2), (2, 0, 0)]], white)
    _mesh(stage, "/World/Geom/wall", [[(0, 0, 0), (2, 0, 0), (2, 2, 0), (0, 2, 0)]], white)
    _mesh(stage, "/World/Geom/lamp", [[(0.75, 2, 0.95), (1.25, 2, 0.95), (1.25, 2, 1.45),
                                       (0.75, 2, 1.45)]], lamp)
    _camera(stage, "/World/Camera", (3.5, 2.0, 3.5), (1.0, 0.5, 0.5), 45.0)
    stage.GetRootLayer().Save()


def light_leak() -> None:
    """``light_leak.usda``: a closed 0.6 x 0.4 x 0.6 m block resting on a 2 m floor (its
    bottom face coincides with the floor). The floor under the block must stay black; the
    block's footprint (x, z in [-0.3, 0.3]) cuts through elements of every level >= 2."""
    stage = _new_stage("light_leak.usda", "Y", 1.0)
    stage.GetRootLayer().documentation = (
        "Light leak: a closed block resting on a floor under an area light; the floor under "
        "the block is black. Written by stages/make_stages.py")
    white = _material(stage, "/World/Looks/White", (0.7, 0.7, 0.7))
    grey = _material(stage, "/World/Looks/Grey", (0.5, 0.5, 0.5))
    lamp = _material(stage, "/World/Looks/Lamp", (0.0, 0.0, 0.0), (20.0, 20.0, 20.0))
    _mesh(stage, "/World/Geom/floor", [[(-1, 0, 1), (1, 0, 1), (1, 0, -1), (-1, 0, -1)]], white)
    block = _box_faces((-0.3, 0.0, -0.3), (0.3, 0.4, 0.3), inward=False)
    _mesh(stage, "/World/Geom/block", list(block.values()), grey)
    _mesh(stage, "/World/Geom/lamp", [[(0.1, 1.8, 0.0), (0.5, 1.8, 0.0), (0.5, 1.8, 0.4),
                                       (0.1, 1.8, 0.4)]], lamp)
    _camera(stage, "/World/Camera", (1.6, 2.2, 2.4), (0, 0, 0), 45.0)
    stage.GetRootLayer().Save()


def tiny_surface() -> None:
    """``tiny_surface.usda``: a 1 cm^2 tile beside a 1 m^2 floor, both under one light, to
    measure how the sample budget treats tiny surfaces."""
    stage = _new_stage("tiny_surface.usda", "Y", 1.0)
    stage.GetRootLayer().documentation = (
        "Tiny surface: a 1 cm x 1 cm tile beside a 1 m x 1 m floor under a 0.3 m emissive "
        "square. Written by stages/make_stages.py")
    white = _material(stage, "/World/Looks/White", (0.5, 0.5, 0.5))
    lamp = _material(stage, "/World/Looks/Lamp", (0.0, 0.0, 0.0), (10.0, 10.0, 10.0))
    _mesh(stage, "/World/Geom/floor", [[(0, 0, 1), (1, 0, 1), (1, 0, 0), (0, 0, 0)]], white)
    _mesh(stage, "/World/Geom/tile", [[(1.01, 0, 0.51), (1.02, 0, 0.51), (1.02, 0, 0.5),
                                       (1.01, 0, 0.5)]], white)
    _mesh(stage, "/World/Geom/lamp", [[(0.45, 1, 0.35), (0.75, 1, 0.35), (0.75, 1, 0.65),
                                       (0.45, 1, 0.65)]], lamp)
    _camera(stage, "/World/Camera", (0.5, 1.6, 2.0), (0.6, 0, 0.5), 45.0)
    stage.GetRootLayer().Save()


def main() -> None:
    cornell(False)
    cornell(True)
    furnace()
    shadow_edge()
    instanced()
    howell_box()
    furnace_high_albedo()
    concave_corner()
    light_leak()
    tiny_surface()


if __name__ == "__main__":
    main()
