"""The Blender side of ``peer.py``'s Cycles bake: run by a Python that has ``bpy``.

    <blender python> benchmarks/cycles_bake.py SETUP.json

``peer.py`` writes ``SETUP.json`` (and the arrays it names in ``SETUP.npz``), starts this
script once and keeps it running, so the scene is built and warm for every bake it asks for.
The scene: ``bpy.ops.wm.usd_import`` of the stage; every imported surface gets a pure Diffuse
BSDF with its albedo from usdrad's reading of the stage (the imported Principled BSDF keeps a
specular lobe); the emitters add an Emission (strength 1 x radiance) on their front faces
only (``Geometry.Backfacing`` picks the plain Diffuse behind); the world is black. Each
measured prim's mesh is replaced by usdrad's own element grid (the corners of its quadtree
cells, in the prim's local space, UV = the patch (u, v) of each corner) and baked into a float
image with ``pixels`` x ``pixels`` texels per element (the DIFFUSE pass with direct, indirect
and colour: outgoing radiance of the Lambertian surface; ``peer.py`` multiplies by pi).
Cycles: CPU, ``threads`` threads, max bounces 1024 of every kind, no clamping, light
threshold 0, no adaptive sampling, no denoising.

Then one request per stdin line, JSON ``{"samples": n, "seed": s, "out": path}`` (and
optionally ``"shift": [du, dv]``, the UVs moved by that many texels): one bake of every
measured prim at ``n`` samples per texel; ``path`` (.npz) gets each prim's image as
``(H, W, 3)`` float32 (row 0 is v = 0) and ``seconds``, the wall time of the
``bpy.ops.object.bake`` call alone. Each answer is one stdout line ``CYCLES {json}``; an
empty line or end of input stops the script.
"""

from __future__ import annotations

import json
import os
import sys
import time

import bpy
import numpy as np

#: Measured prim -> (its grid mesh, the loops' unshifted UVs (L, 2), image size (W, H)).
GRIDS: dict = {}


def log(msg: str) -> None:
    print(f"cycles_bake: {msg}", file=sys.stderr, flush=True)


def diffuse_material(name: str, albedo, radiance=None, image=None):
    """A material of a pure Diffuse BSDF; with ``radiance``, plus a front-only Emission;
    with ``image``, an (unconnected) active Image Texture node to bake into."""
    mat = bpy.data.materials.new(name)
    mat.use_nodes = True
    nt = mat.node_tree
    nt.nodes.clear()
    out = nt.nodes.new("ShaderNodeOutputMaterial")
    dif = nt.nodes.new("ShaderNodeBsdfDiffuse")
    dif.inputs["Color"].default_value = (*albedo, 1.0)
    dif.inputs["Roughness"].default_value = 0.0   # Lambert, not Oren-Nayar
    shader = dif.outputs["BSDF"]
    if radiance is not None and max(radiance) > 0:
        em = nt.nodes.new("ShaderNodeEmission")
        em.inputs["Color"].default_value = (*radiance, 1.0)
        em.inputs["Strength"].default_value = 1.0
        add = nt.nodes.new("ShaderNodeAddShader")
        nt.links.new(dif.outputs["BSDF"], add.inputs[0])
        nt.links.new(em.outputs["Emission"], add.inputs[1])
        dif_back = nt.nodes.new("ShaderNodeBsdfDiffuse")
        dif_back.inputs["Color"].default_value = (*albedo, 1.0)
        dif_back.inputs["Roughness"].default_value = 0.0
        geo = nt.nodes.new("ShaderNodeNewGeometry")
        mix = nt.nodes.new("ShaderNodeMixShader")
        nt.links.new(geo.outputs["Backfacing"], mix.inputs["Fac"])
        nt.links.new(add.outputs["Shader"], mix.inputs[1])        # front (Fac 0)
        nt.links.new(dif_back.outputs["BSDF"], mix.inputs[2])     # back (Fac 1)
        shader = mix.outputs["Shader"]
    nt.links.new(shader, out.inputs["Surface"])
    if image is not None:
        tex = nt.nodes.new("ShaderNodeTexImage")
        tex.image = image
        tex.interpolation = "Closest"
        nt.nodes.active = tex
        tex.select = True
    return mat


def grid_mesh(name: str, points, faces, uv):
    """A mesh of quads ``faces`` (F, 4) on ``points`` (V, 3) with per-corner UVs (F, 4, 2)."""
    me = bpy.data.meshes.new(name)
    me.from_pydata([tuple(map(float, p)) for p in points], [],
                   [tuple(map(int, f)) for f in faces])
    me.validate()
    if len(me.polygons) != len(faces):
        raise RuntimeError(f"{name}: {len(me.polygons)} polygons from {len(faces)} quads")
    layer = me.uv_layers.new(name="UVMap")
    loops = np.array([li for p in me.polygons for li in p.loop_indices])
    order = np.empty(len(loops), np.int64)
    order[:] = loops
    flat = np.zeros((len(me.loops), 2), np.float32)
    flat[order] = np.asarray(uv, np.float64).reshape(-1, 2)
    layer.data.foreach_set("uv", flat.ravel())
    return me


def build(setup: dict, arrays) -> dict:
    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.ops.wm.usd_import(filepath=setup["stage"])
    scene = bpy.context.scene
    objs = {o.name: o for o in bpy.data.objects if o.type == "MESH"}
    images = {}
    for name, prim in setup["prims"].items():
        ob = objs.get(name)
        if ob is None:
            raise RuntimeError(f"no mesh object {name!r} after usd_import ({sorted(objs)})")
        image = None
        if name in setup["measured"]:
            res = setup["measured"][name]
            ob.data = grid_mesh(name + "_cells", arrays[f"{name}:points"],
                                arrays[f"{name}:faces"], arrays[f"{name}:uv"])
            base = np.empty(len(ob.data.loops) * 2, np.float32)
            ob.data.uv_layers["UVMap"].data.foreach_get("uv", base)
            GRIDS[name] = (ob.data, base.reshape(-1, 2).astype(np.float64), res)
            image = bpy.data.images.new(name + "_bake", res[0], res[1], alpha=False,
                                        float_buffer=True)
            image.colorspace_settings.name = "Non-Color"
            images[name] = image
        elif prim["flip"]:
            ob.data.flip_normals()
        mat = diffuse_material(name + "_diffuse", prim["albedo"], prim["radiance"], image)
        ob.data.materials.clear()
        ob.data.materials.append(mat)
        for poly in ob.data.polygons:
            poly.material_index = 0
    for name in set(objs) - set(setup["prims"]):
        bpy.data.objects.remove(objs[name])   # not in usdrad's scene (not renderable there)
    world = bpy.data.worlds.new("black")
    world.use_nodes = True
    world.node_tree.nodes["Background"].inputs["Strength"].default_value = 0.0
    scene.world = world

    scene.render.engine = "CYCLES"
    cy = scene.cycles
    cy.device = "CPU"
    cy.use_adaptive_sampling = False
    cy.use_denoising = False
    cy.max_bounces = cy.diffuse_bounces = cy.glossy_bounces = 1024
    cy.transmission_bounces = cy.volume_bounces = cy.transparent_max_bounces = 1024
    cy.sample_clamp_direct = 0.0
    cy.sample_clamp_indirect = 0.0
    cy.light_sampling_threshold = 0.0
    cy.caustics_reflective = cy.caustics_refractive = True
    cy.blur_glossy = 0.0
    scene.render.threads_mode = "FIXED"
    scene.render.threads = int(setup["threads"])
    bake = scene.render.bake
    bake.use_pass_direct = bake.use_pass_indirect = bake.use_pass_color = True
    bake.margin = 0
    bake.use_clear = True
    bake.target = "IMAGE_TEXTURES"

    bpy.ops.object.select_all(action="DESELECT")
    for name in setup["measured"]:
        objs[name].select_set(True)
    bpy.context.view_layer.objects.active = objs[next(iter(setup["measured"]))]
    return images


def shift_uv(shift) -> None:
    """Move every measured mesh's UVs by ``shift`` texels (from their (u, v))."""
    for me, base, res in GRIDS.values():
        uv = base + np.asarray(shift, np.float64) / np.asarray(res, np.float64)
        me.uv_layers["UVMap"].data.foreach_set("uv", uv.astype(np.float32).ravel())
        me.update()


def run_bake(images: dict, samples: int, seed: int) -> tuple[dict, float]:
    scene = bpy.context.scene
    scene.cycles.samples = int(samples)
    scene.cycles.seed = int(seed)
    t0 = time.perf_counter()
    bpy.ops.object.bake(type="DIFFUSE", pass_filter={"DIRECT", "INDIRECT", "COLOR"},
                        margin=0, use_clear=True, target="IMAGE_TEXTURES")
    seconds = time.perf_counter() - t0
    out = {}
    for name, img in images.items():
        w, h = img.size
        px = np.empty(w * h * 4, np.float32)
        img.pixels.foreach_get(px)
        out[name] = px.reshape(h, w, 4)[..., :3].copy()
    return out, seconds


def main(argv) -> int:
    with open(argv[1]) as f:
        setup = json.load(f)
    arrays = np.load(os.path.splitext(argv[1])[0] + ".npz")
    t0 = time.perf_counter()
    images = build(setup, arrays)
    run_bake(images, 1, 0)   # warm: the first bake syncs the scene and builds the BVH
    print("CYCLES " + json.dumps({"ready": True, "version": bpy.app.version_string,
                                  "setup_seconds": time.perf_counter() - t0}), flush=True)
    for line in sys.stdin:
        if not line.strip():
            break
        req = json.loads(line)
        shift_uv(req.get("shift", (0.0, 0.0)))
        imgs, seconds = run_bake(images, req["samples"], req["seed"])
        np.savez(req["out"], seconds=seconds, **imgs)
        print("CYCLES " + json.dumps({"out": req["out"], "seconds": seconds}), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
